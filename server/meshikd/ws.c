/*
 * ws.c - WebSocket connections on libmicrohttpd's upgrade API, one thread
 * and poll loop each; a client is a session subscriber whose unsent pose
 * is replaced by a newer one (DESIGN.md, "WebSockets").
 */
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>
#include <unistd.h>

#include "endpoints.h"
#include "mmsg.h"
#include "mws.h"

#define OUT_CAP (8u * 1024 * 1024)
#define CLOSE_WAIT_MS 2000

typedef struct out_item {
	struct out_item *next;
	int pose;          /* 1: a coalescable pose */
	int started;       /* being written: never replaced */
	uint8_t *data;
	size_t len, off;
} out_item;

typedef struct mkd_ws mkd_ws;
struct mkd_ws {
	mkd_subscriber sub;      /* first: what the session sees of this client */
	mkd_daemon *d;
	mkd_session *s;
	int fd;
	int efd;
	pthread_mutex_t out_lock;
	out_item *head, *tail;
	size_t queued_bytes;
	int close_requested;
	unsigned close_code;
	char close_reason[MWS_MAX_CLOSE_REASON + 1];
	int format, bits;
};

static void poke(mkd_ws *ws)
{
	uint64_t one = 1;
	if (write(ws->efd, &one, sizeof one) < 0) {
		/* the counter saturating is fine: the loop is awake anyway */
	}
}

/* Appends an item (takes data). Call without out_lock. */
static void enqueue(mkd_ws *ws, uint8_t *data, size_t len, int pose)
{
	pthread_mutex_lock(&ws->out_lock);
	if (ws->close_requested) {
		pthread_mutex_unlock(&ws->out_lock);
		free(data);
		return;
	}
	if (pose) {
		for (out_item *it = ws->head; it; it = it->next)
			if (it->pose && !it->started) {
				/* Latest wins: replace the unsent pose in place. */
				ws->queued_bytes -= it->len;
				free(it->data);
				it->data = data;
				it->len = len;
				ws->queued_bytes += len;
				atomic_fetch_add(&ws->d->metrics.ws_dropped_frames, 1);
				pthread_mutex_unlock(&ws->out_lock);
				poke(ws);
				return;
			}
	} else if (ws->queued_bytes + len > OUT_CAP) {
		ws->close_requested = 1;
		ws->close_code = MWS_CLOSE_POLICY;
		snprintf(ws->close_reason, sizeof ws->close_reason, "client is not reading");
		pthread_mutex_unlock(&ws->out_lock);
		free(data);
		poke(ws);
		return;
	}
	out_item *it = calloc(1, sizeof *it);
	if (!it) {
		pthread_mutex_unlock(&ws->out_lock);
		free(data);
		return;
	}
	it->data = data;
	it->len = len;
	it->pose = pose;
	if (ws->tail)
		ws->tail->next = it;
	else
		ws->head = it;
	ws->tail = it;
	ws->queued_bytes += len;
	pthread_mutex_unlock(&ws->out_lock);
	poke(ws);
}

static uint8_t *frame(mws_opcode op, const void *payload, size_t len, size_t *out_len)
{
	size_t n = mws_frame_size(len, 0);
	uint8_t *buf = malloc(n);
	if (!buf)
		return NULL;
	*out_len = mws_frame_write(buf, n, op, payload, len, NULL);
	if (!*out_len) {
		free(buf);
		return NULL;
	}
	return buf;
}

static void send_text(mkd_subscriber *sub, const char *json, size_t len)
{
	mkd_ws *ws = (mkd_ws *)sub;
	size_t n;
	uint8_t *buf = frame(MWS_OP_TEXT, json, len, &n);
	if (buf) {
		enqueue(ws, buf, n, 0);
		atomic_fetch_add(&ws->d->metrics.ws_frames_out, 1);
	}
}

static void send_pose(mkd_subscriber *sub, const char *json, size_t len,
                      const double *positions, uint64_t seq, int coalescable)
{
	mkd_ws *ws = (mkd_ws *)sub;
	size_t plen;
	uint8_t *payload = mkd_positions_frame(mkd_session_model(ws->s), positions, ws->format, ws->bits,
	                                       (uint32_t)seq, &plen);
	if (!payload)
		return;
	size_t n1 = mws_frame_size(len, 0), n2 = mws_frame_size(plen, 0);
	uint8_t *buf = malloc(n1 + n2);
	if (!buf) {
		free(payload);
		return;
	}
	size_t a = mws_frame_write(buf, n1, MWS_OP_TEXT, json, len, NULL);
	size_t b = mws_frame_write(buf + a, n2, MWS_OP_BINARY, payload, plen, NULL);
	free(payload);
	if (!a || !b) {
		free(buf);
		return;
	}
	enqueue(ws, buf, a + b, coalescable);
	atomic_fetch_add(&ws->d->metrics.ws_frames_out, 2);
}

static void ws_close(mkd_ws *ws, unsigned code, const char *reason)
{
	pthread_mutex_lock(&ws->out_lock);
	if (!ws->close_requested) {
		ws->close_requested = 1;
		ws->close_code = code;
		snprintf(ws->close_reason, sizeof ws->close_reason, "%s", reason ? reason : "");
	}
	pthread_mutex_unlock(&ws->out_lock);
	poke(ws);
}

static void close_sub(mkd_subscriber *sub, unsigned code, const char *reason)
{
	ws_close((mkd_ws *)sub, code, reason);
}

static const mkd_subscriber_ops ws_ops = {send_text, send_pose, close_sub};

void mkd_ws_init(mkd_daemon *d)
{
	pthread_mutex_init(&d->ws_lock, NULL);
	pthread_cond_init(&d->ws_cond, NULL);
}

void mkd_ws_shutdown(mkd_daemon *d, int wait_ms)
{
	pthread_mutex_lock(&d->ws_lock);
	for (size_t i = 0; i < d->ws_count; i++)
		ws_close(d->ws_all[i], MWS_CLOSE_GOING_AWAY, "server shutting down");
	struct timespec ts;
	clock_gettime(CLOCK_REALTIME, &ts);
	ts.tv_sec += wait_ms / 1000;
	ts.tv_nsec += (long)(wait_ms % 1000) * 1000000L;
	if (ts.tv_nsec >= 1000000000L) {
		ts.tv_sec++;
		ts.tv_nsec -= 1000000000L;
	}
	while (d->ws_count > 0)
		if (pthread_cond_timedwait(&d->ws_cond, &d->ws_lock, &ts) != 0)
			break;
	pthread_mutex_unlock(&d->ws_lock);
}

/* ------------------------------------------------------------------------ */
/* Incoming messages                                                        */
/* ------------------------------------------------------------------------ */

static void send_error(mkd_ws *ws, uint32_t seq, const char *code, const char *msg)
{
	mmsg_buf b = {0};
	if (mmsg_build_ws_error(&b, seq, code, msg) == 0)
		send_text(&ws->sub, b.data, b.len);
	mmsg_buf_free(&b);
}

static void on_text(mkd_ws *ws, const uint8_t *data, size_t len)
{
	mkd_daemon *d = ws->d;
	mmsg_limits lim = {d->cfg.max_handles, (uint32_t)mkd_session_model(ws->s)->vertex_count};
	mmsg_client_msg m;
	mmsg_error e;
	if (mmsg_parse_client((const char *)data, len, &lim, &m, &e)) {
		send_error(ws, m.seq, e.code, e.message);
		return;
	}
	if (ws->sub.role == MKD_ROLE_VIEWER) {
		send_error(ws, m.seq, "forbidden", "a viewer token can watch but not move handles");
		mmsg_client_msg_free(&m);
		return;
	}
	size_t n = m.set.count + m.remove_count;
	mkd_handle *h = calloc(n + 1, sizeof *h);
	if (!h) {
		send_error(ws, m.seq, "internal", "out of memory");
		mmsg_client_msg_free(&m);
		return;
	}
	for (size_t i = 0; i < m.set.count; i++) {
		h[i].vertex = m.set.vertices[i];
		memcpy(h[i].pos, m.set.positions + 3 * i, sizeof h[i].pos);
		snprintf(h[i].owner, sizeof h[i].owner, "%s", ws->sub.id);
	}
	for (size_t i = 0; i < m.remove_count; i++) {
		h[m.set.count + i].vertex = m.remove[i];
		h[m.set.count + i].remove = 1;
	}
	if (mkd_session_edit(ws->s, &ws->sub, h, n, m.type == MMSG_REPLACE, m.seq))
		send_error(ws, m.seq, "not_found", "the session is closed");
	free(h);
	mmsg_client_msg_free(&m);
}

static void on_binary(mkd_ws *ws, const uint8_t *data, size_t len)
{
	mkd_handle *h = NULL;
	size_t n = 0;
	char msg[256];
	uint64_t seq = ws->sub.seq_latest + 1;
	if (ws->sub.role == MKD_ROLE_VIEWER) {
		send_error(ws, (uint32_t)seq, "forbidden", "a viewer token can watch but not move handles");
		return;
	}
	int rc = mkd_handles_from_draco(mkd_session_model(ws->s), data, len, &h, &n, msg, sizeof msg);
	if (rc) {
		send_error(ws, (uint32_t)seq, rc == -3 ? "invalid_handles" : "invalid_mesh", msg);
		return;
	}
	for (size_t i = 0; i < n; i++)
		snprintf(h[i].owner, sizeof h[i].owner, "%s", ws->sub.id);
	if (mkd_session_edit(ws->s, &ws->sub, h, n, 0, seq))
		send_error(ws, (uint32_t)seq, "not_found", "the session is closed");
	free(h);
}

/* ------------------------------------------------------------------------ */
/* The connection loop                                                      */
/* ------------------------------------------------------------------------ */

/* Writes what the socket takes. Returns -1 on a dead socket. Only this
 * thread removes items or advances `off`; an item being written is marked
 * `started` first (under the lock), so a newer pose never replaces it
 * while send() reads its bytes. */
static int flush_out(mkd_ws *ws)
{
	for (;;) {
		pthread_mutex_lock(&ws->out_lock);
		out_item *it = ws->head;
		if (!it) {
			pthread_mutex_unlock(&ws->out_lock);
			return 0;
		}
		it->started = 1;
		const uint8_t *p = it->data + it->off;
		size_t left = it->len - it->off;
		pthread_mutex_unlock(&ws->out_lock);
		ssize_t k = send(ws->fd, p, left, MSG_NOSIGNAL | MSG_DONTWAIT);
		if (k < 0) {
			if (errno == EINTR)
				continue;
			return errno == EAGAIN || errno == EWOULDBLOCK ? 0 : -1;
		}
		pthread_mutex_lock(&ws->out_lock);
		it->off += (size_t)k;
		if (it->off == it->len) {
			ws->head = it->next;
			if (!ws->head)
				ws->tail = NULL;
			ws->queued_bytes -= it->len;
			free(it->data);
			free(it);
		}
		pthread_mutex_unlock(&ws->out_lock);
		if ((size_t)k < left)
			return 0;
	}
}

static int has_out(mkd_ws *ws)
{
	pthread_mutex_lock(&ws->out_lock);
	int r = ws->head != NULL;
	pthread_mutex_unlock(&ws->out_lock);
	return r;
}

/* Queues a control frame at the FRONT of what is unsent (pong) or at the
 * end (close). Bypasses the close_requested check. */
static void queue_control(mkd_ws *ws, uint8_t *data, size_t len, int front)
{
	out_item *it = calloc(1, sizeof *it);
	if (!it) {
		free(data);
		return;
	}
	it->data = data;
	it->len = len;
	pthread_mutex_lock(&ws->out_lock);
	if (front && ws->head && !ws->head->started) {
		it->next = ws->head;
		ws->head = it;
	} else if (front && ws->head) {
		/* after the frame being written */
		it->next = ws->head->next;
		ws->head->next = it;
		if (ws->tail == ws->head)
			ws->tail = it;
	} else {
		if (ws->tail)
			ws->tail->next = it;
		else
			ws->head = it;
		ws->tail = it;
	}
	ws->queued_bytes += len;
	pthread_mutex_unlock(&ws->out_lock);
}

static void queue_close(mkd_ws *ws, unsigned code, const char *reason)
{
	uint8_t *buf = malloc(MWS_MAX_HEADER + 125);
	if (!buf)
		return;
	size_t n = mws_close_frame_write(buf, MWS_MAX_HEADER + 125, code, reason, NULL);
	if (!n) {
		free(buf);
		return;
	}
	queue_control(ws, buf, n, 0);
}

static void free_queue(mkd_ws *ws)
{
	out_item *it = ws->head;
	while (it) {
		out_item *next = it->next;
		free(it->data);
		free(it);
		it = next;
	}
	ws->head = ws->tail = NULL;
}

/* The connection loop's state (its thread's alone). */
typedef struct ws_loop {
	mws_parser *p;
	double idle_ms, last_rx, close_deadline;
	int close_sent, close_received, read_done, ping_sent;
	unsigned close_code_sent;
	const uint8_t *pending_in; /* bytes read, not parsed yet */
	size_t pending_len;
	uint8_t buf[65536];
} ws_loop;

/* Queues our close frame (once) and starts waiting for the peer's. */
static void send_close(mkd_ws *ws, ws_loop *L, unsigned code, const char *reason, double now)
{
	queue_close(ws, code, reason);
	L->close_sent = 1;
	L->close_code_sent = code;
	L->close_deadline = now + CLOSE_WAIT_MS;
}

/* One parsed message or control frame. */
static void on_event(mkd_ws *ws, ws_loop *L, const mws_event *ev)
{
	atomic_fetch_add(&ws->d->metrics.ws_messages_in, 1);
	if (ev->opcode == MWS_OP_TEXT && !L->close_sent) {
		on_text(ws, ev->data, ev->size);
	} else if (ev->opcode == MWS_OP_BINARY && !L->close_sent) {
		on_binary(ws, ev->data, ev->size);
	} else if (ev->opcode == MWS_OP_PING) {
		size_t n;
		uint8_t *f = frame(MWS_OP_PONG, ev->data, ev->size, &n);
		if (f)
			queue_control(ws, f, n, 1);
	} else if (ev->opcode == MWS_OP_CLOSE) {
		L->close_received = 1;
		if (!L->close_sent) {
			unsigned code = ev->close_code == MWS_CLOSE_NO_STATUS ? 0 : ev->close_code;
			send_close(ws, L, code, "", mkd_now_ms());
			L->close_code_sent = 0; /* (an echo: counted as none sent in the log) */
		}
		L->read_done = 1;
		L->pending_len = 0;
	}
}

/* Feeds the pending bytes (first those libmicrohttpd read before the
 * upgrade) to the parser; a protocol error is answered with its close code. */
static void parse_pending(mkd_ws *ws, ws_loop *L)
{
	while (L->pending_len > 0 && !L->read_done) {
		size_t used = 0;
		mws_event ev;
		int r = mws_parser_feed(L->p, L->pending_in, L->pending_len, &used, &ev);
		L->pending_in += used;
		L->pending_len -= used;
		if (r == MWS_ERROR) {
			if (!L->close_sent) {
				send_close(ws, L, mws_parser_close_code(L->p), mws_parser_error(L->p), mkd_now_ms());
				if (!ws->d->cfg.quiet)
					mkd_log("ws %s/%s protocol error %u: %s", mkd_session_id(ws->s), ws->sub.id,
					        L->close_code_sent, mws_parser_error(L->p));
			}
			L->read_done = 1;
			L->pending_len = 0;
			return;
		}
		if (r != MWS_EVENT)
			return;
		on_event(ws, L, &ev);
	}
}

/* A close requested by another thread (delete, shutdown, cap), the ping
 * half-way through the idle time (browsers cannot send pings from
 * JavaScript, but every client answers one), and the idle timeout. */
static void check_close_and_idle(mkd_ws *ws, ws_loop *L, double now)
{
	pthread_mutex_lock(&ws->out_lock);
	int req = ws->close_requested;
	unsigned rcode = ws->close_code;
	char rreason[sizeof ws->close_reason];
	memcpy(rreason, ws->close_reason, sizeof rreason);
	pthread_mutex_unlock(&ws->out_lock);
	if (!L->close_sent && !req && !L->ping_sent && now - L->last_rx > L->idle_ms / 2) {
		size_t n;
		uint8_t *f = frame(MWS_OP_PING, "meshikd", 7, &n);
		if (f)
			queue_control(ws, f, n, 1);
		L->ping_sent = 1;
	}
	if (!L->close_sent && !req && now - L->last_rx > L->idle_ms) {
		req = 1;
		rcode = MWS_CLOSE_GOING_AWAY;
		snprintf(rreason, sizeof rreason, "idle timeout");
	}
	if (req && !L->close_sent)
		send_close(ws, L, rcode, rreason, now);
}

/* Waits for the socket, the eventfd or the next deadline, and reads what
 * came. 0 to go on, -1 when the connection is dead. */
static int wait_and_read(mkd_ws *ws, ws_loop *L, int out_left, double now)
{
	struct pollfd pf[2] = {{ws->fd, (short)((L->read_done ? 0 : POLLIN) | (out_left ? POLLOUT : 0)), 0},
	                       {ws->efd, POLLIN, 0}};
	int timeout = L->close_sent ? (int)(L->close_deadline - now) + 1
	                            : (int)(L->last_rx + (L->ping_sent ? L->idle_ms : L->idle_ms / 2) - now) + 1;
	timeout = timeout < 1 ? 1 : timeout > 1000 ? 1000 : timeout;
	int pr = poll(pf, 2, timeout);
	if (pr < 0)
		return errno == EINTR ? 0 : -1;
	uint64_t v;
	if ((pf[1].revents & POLLIN) && read(ws->efd, &v, sizeof v) < 0) {
		/* EAGAIN: already drained */
	}
	if (pf[0].revents & (POLLERR | POLLNVAL))
		return -1;
	if (!L->read_done && (pf[0].revents & (POLLIN | POLLHUP))) {
		ssize_t k = recv(ws->fd, L->buf, sizeof L->buf, MSG_DONTWAIT);
		if (k == 0)
			return -1; /* the peer went away without a close frame */
		if (k < 0)
			return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR ? 0 : -1;
		L->last_rx = mkd_now_ms();
		L->ping_sent = 0;
		L->pending_in = L->buf;
		L->pending_len = (size_t)k;
	}
	return 0;
}

/* Serves the connection until the close handshake ends, a deadline
 * passes or the peer is gone. */
static void serve(mkd_ws *ws, ws_loop *L)
{
	for (;;) {
		parse_pending(ws, L);
		double now = mkd_now_ms();
		check_close_and_idle(ws, L, now);
		if (flush_out(ws) < 0)
			return;
		int out_left = has_out(ws);
		if (L->close_sent && !out_left && (L->close_received || L->read_done))
			return; /* handshake complete (or the peer broke the protocol) */
		if (L->close_sent && now > L->close_deadline)
			return;
		if (wait_and_read(ws, L, out_left, now))
			return;
	}
}

/* Adds ws to the daemon's list (for shutdown); 0, or -1 out of memory. */
static int ws_register(mkd_daemon *d, mkd_ws *ws)
{
	pthread_mutex_lock(&d->ws_lock);
	if (d->ws_count == d->ws_cap) {
		size_t nc = d->ws_cap ? d->ws_cap * 2 : 16;
		mkd_ws **na = realloc(d->ws_all, nc * sizeof *na);
		if (na) {
			d->ws_all = na;
			d->ws_cap = nc;
		}
	}
	int rc = d->ws_count < d->ws_cap ? 0 : -1;
	if (rc == 0)
		d->ws_all[d->ws_count++] = ws;
	pthread_mutex_unlock(&d->ws_lock);
	atomic_fetch_add(&d->metrics.ws_clients, 1);
	atomic_fetch_add(&d->metrics.ws_connections_total, 1);
	return rc;
}

static void ws_unregister(mkd_daemon *d, mkd_ws *ws)
{
	pthread_mutex_lock(&d->ws_lock);
	for (size_t i = 0; i < d->ws_count; i++)
		if (d->ws_all[i] == ws) {
			d->ws_all[i] = d->ws_all[--d->ws_count];
			break;
		}
	pthread_cond_broadcast(&d->ws_cond);
	pthread_mutex_unlock(&d->ws_lock);
	atomic_fetch_sub(&d->metrics.ws_clients, 1);
}

static void ws_run(mkd_daemon *d, mkd_session *s, int role, const char *name, int format, int bits,
                   const char *extra_in, size_t extra_in_size, MHD_socket sock,
                   struct MHD_UpgradeResponseHandle *urh)
{
	mkd_ws *ws = calloc(1, sizeof *ws);
	ws_loop *L = calloc(1, sizeof *L);
	mws_parser *p = mws_parser_new(MWS_SERVER, d->cfg.ws_max_message_mb * 1024 * 1024);
	int efd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
	if (!ws || !L || !p || efd < 0) {
		free(ws);
		free(L);
		mws_parser_free(p);
		if (efd >= 0)
			close(efd);
		MHD_upgrade_action(urh, MHD_UPGRADE_ACTION_CLOSE);
		return;
	}
	*ws = (mkd_ws){.sub = {.ops = &ws_ops, .role = role}, .d = d, .s = s, .fd = sock, .efd = efd,
	               .format = format, .bits = bits};
	snprintf(ws->sub.name, sizeof ws->sub.name, "%s", name ? name : "");
	pthread_mutex_init(&ws->out_lock, NULL);
	/* Small frames must not wait for Nagle (a 40 ms stall behind the
	 * peer's delayed ACK shows up as the p99 of a drag). */
	int one = 1;
	setsockopt(sock, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
	int fl = fcntl(sock, F_GETFL);
	if (fl >= 0)
		fcntl(sock, F_SETFL, fl | O_NONBLOCK);
	int registered = ws_register(d, ws) == 0;
	int joined = registered && !atomic_load(&d->shutting_down) && mkd_session_join(s, &ws->sub) == 0;
	if (!joined)
		ws_close(ws, registered ? MWS_CLOSE_GOING_AWAY : MWS_CLOSE_INTERNAL, "session closed");
	if (!d->cfg.quiet)
		mkd_log("ws %s/%s connected (name \"%s\", format %d)", mkd_session_id(s), ws->sub.id, ws->sub.name, format);
	L->p = p;
	L->idle_ms = d->cfg.ws_idle_s * 1000.0;
	L->last_rx = mkd_now_ms();
	L->pending_in = (const uint8_t *)extra_in;
	L->pending_len = extra_in_size;
	serve(ws, L);
	mkd_session_leave(s, &ws->sub);
	if (!d->cfg.quiet)
		mkd_log("ws %s/%s closed (sent %u%s)", mkd_session_id(s), ws->sub.id, L->close_code_sent,
		        L->close_received ? ", peer closed" : "");
	ws_unregister(d, ws);
	shutdown(ws->fd, SHUT_RDWR);
	MHD_upgrade_action(urh, MHD_UPGRADE_ACTION_CLOSE);
	free_queue(ws);
	close(ws->efd);
	pthread_mutex_destroy(&ws->out_lock);
	mws_parser_free(p);
	free(L);
	free(ws);
}

/* ------------------------------------------------------------------------ */
/* The endpoint: GET /v1/sessions/{id}/ws                                   */
/* ------------------------------------------------------------------------ */

typedef struct upgrade_ctx {
	mkd_daemon *d;
	mkd_session *s;
	char name[64];
	int format, bits, role;
} upgrade_ctx;

static void serve_upgraded(void *cls, struct MHD_Connection *connection, void *con_cls,
                           const char *extra_in, size_t extra_in_size, MHD_socket sock,
                           struct MHD_UpgradeResponseHandle *urh)
{
	(void)connection;
	(void)con_cls;
	upgrade_ctx *u = cls;
	ws_run(u->d, u->s, u->role, u->name, u->format, u->bits, extra_in, extra_in_size, sock, urh);
	mkd_session_release(u->s);
	free(u);
}

/*
 * With TLS, libmicrohttpd hands the upgrade handler one end of a
 * socketpair and runs GnuTLS between it and the client in the connection's
 * thread, but only once the handler has returned. So under TLS the
 * WebSocket gets a thread of its own (the connection thread then
 * forwards until the socket is closed), and http.c counts these threads so
 * that mkd_http_stop waits for them. extra_in is libmicrohttpd's buffer,
 * copied before the handler returns.
 */
typedef struct upgraded_thread {
	void *cls;
	mkd_daemon *d;
	char *extra;
	size_t extra_size;
	MHD_socket sock;
	struct MHD_UpgradeResponseHandle *urh;
} upgraded_thread;

static void *upgraded_thread_main(void *arg)
{
	upgraded_thread *t = arg;
	mkd_daemon *d = t->d;
	serve_upgraded(t->cls, NULL, NULL, t->extra, t->extra_size, t->sock, t->urh);
	free(t->extra);
	free(t);
	atomic_fetch_sub(&d->upgraded_threads, 1);
	return NULL;
}

static void on_upgrade(void *cls, struct MHD_Connection *connection, void *con_cls,
                       const char *extra_in, size_t extra_in_size, MHD_socket sock,
                       struct MHD_UpgradeResponseHandle *urh)
{
	upgrade_ctx *u = cls;
	if (!u->d->tls) {
		serve_upgraded(cls, connection, con_cls, extra_in, extra_in_size, sock, urh);
		return;
	}
	/* No Nagle on the client's TCP socket either (ws_run's TCP_NODELAY
	 * lands on the socketpair here): measured, without it an update's
	 * answer waited ~40 ms for the peer's delayed ACK. */
	const union MHD_ConnectionInfo *ci =
	    MHD_get_connection_info(connection, MHD_CONNECTION_INFO_CONNECTION_FD);
	if (ci) {
		int one = 1;
		setsockopt(ci->connect_fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
	}
	upgraded_thread *t = calloc(1, sizeof *t);
	char *extra = malloc(extra_in_size + 1);
	pthread_t th;
	pthread_attr_t attr;
	pthread_attr_init(&attr);
	pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
	if (t && extra) {
		memcpy(extra, extra_in, extra_in_size);
		*t = (upgraded_thread){cls, u->d, extra, extra_in_size, sock, urh};
		atomic_fetch_add(&u->d->upgraded_threads, 1);
		if (pthread_create(&th, &attr, upgraded_thread_main, t) == 0) {
			pthread_attr_destroy(&attr);
			return;
		}
		atomic_fetch_sub(&u->d->upgraded_threads, 1);
	}
	pthread_attr_destroy(&attr);
	free(t);
	free(extra);
	mkd_log("ws: cannot start a thread for a TLS WebSocket");
	MHD_upgrade_action(urh, MHD_UPGRADE_ACTION_CLOSE);
	mkd_session_release(u->s);
	free(u);
}

/* The upgrade's headers (mws_check_upgrade): 0, or -1 with the refusal in *rv. */
static int ws_refuse_upgrade(mkd_request *r, enum MHD_Result *rv)
{
	char msg[256];
	int st = mws_check_upgrade(r->method, mkd_req_header(r, "Upgrade"), mkd_req_header(r, "Connection"),
	                           mkd_req_header(r, "Sec-WebSocket-Version"),
	                           mkd_req_header(r, "Sec-WebSocket-Key"), msg, sizeof msg);
	if (st == 405)
		*rv = mkd_reply_error(r, 405, "method_not_allowed", "%s", msg);
	else if (st == 426)
		*rv = (mkd_reply_header(r, "Sec-WebSocket-Version", "13"),
		       mkd_reply_error(r, 426, "upgrade_required", "%s", msg));
	else if (st)
		*rv = mkd_reply_error(r, 400, "bad_request", "%s", msg);
	return st ? -1 : 0;
}

/* ?format=, ?bits= and ?name=: NULL, or why they are refused. */
static const char *ws_options(mkd_request *r, int *format, int *bits, const char **name)
{
	const char *f = mkd_req_arg(r, "format"), *b = mkd_req_arg(r, "bits");
	*name = mkd_req_arg(r, "name");
	*format = MKD_FMT_FLOAT32;
	if (f && !strcmp(f, "quant16"))
		*format = MKD_FMT_QUANT16;
	else if (f && !strcmp(f, "draco"))
		*format = MKD_FMT_DRACO;
	else if (f && strcmp(f, "float32"))
		return "format must be float32, quant16 or draco";
	*bits = 14;
	if (b) {
		char *end;
		long v = strtol(b, &end, 10);
		if (end == b || *end || v < 1 || v > 30)
			return "bits must be an integer 1..30";
		*bits = (int)v;
	}
	return *name && strlen(*name) > 63 ? "name is longer than 63 bytes" : NULL;
}

/* 101 with the key's Sec-WebSocket-Accept; on failure u and its session go. */
static enum MHD_Result ws_switch(mkd_request *r, upgrade_ctx *u, const char *key)
{
	char accept[MWS_ACCEPT_LEN + 1], keybuf[257];
	size_t kl = 0;
	while (*key == ' ' || *key == '\t')
		key++;
	for (; key[kl] && key[kl] != ' ' && key[kl] != '\t' && kl < 256; kl++)
		keybuf[kl] = key[kl];
	keybuf[kl] = 0;
	mws_accept_key(keybuf, accept);
	struct MHD_Response *resp = MHD_create_response_for_upgrade(on_upgrade, u);
	enum MHD_Result rv = MHD_NO;
	if (resp) {
		mkd_reply_common_headers(r, resp); /* X-Meshik-Replica, CORS */
		MHD_add_response_header(resp, "Upgrade", "websocket");
		MHD_add_response_header(resp, "Connection", "Upgrade");
		MHD_add_response_header(resp, "Sec-WebSocket-Accept", accept);
		rv = MHD_queue_response(r->conn, MHD_HTTP_SWITCHING_PROTOCOLS, resp);
		MHD_destroy_response(resp);
	}
	if (rv == MHD_YES) {
		r->answered = 1;
		r->status = 101;
	} else {
		mkd_session_release(u->s);
		free(u);
	}
	return rv;
}

enum MHD_Result mkd_ep_ws(mkd_request *r)
{
	enum MHD_Result rv;
	int role, format, bits;
	const char *name, *why;
	if (ws_refuse_upgrade(r, &rv))
		return rv;
	mkd_session *s = mkd_ep_session(r, &role, &rv);
	if (!s)
		return rv;
	upgrade_ctx *u = NULL;
	if ((why = ws_options(r, &format, &bits, &name)) || !(u = calloc(1, sizeof *u))) {
		mkd_session_release(s);
		return why ? mkd_reply_error(r, 400, "bad_request", "%s", why)
		           : mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	*u = (upgrade_ctx){.d = r->d, .s = s, .format = format, .bits = bits, .role = role};
	snprintf(u->name, sizeof u->name, "%s", name ? name : "");
	return ws_switch(r, u, mkd_req_header(r, "Sec-WebSocket-Key")); /* u takes s's reference */
}
