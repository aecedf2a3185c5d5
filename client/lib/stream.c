/*
 * stream.c - a WebSocket stream to one session, owned by a background
 * thread.
 *
 * Design. The caller's thread never touches the socket after
 * mkc_stream_open: mkc_stream_update merges an edit into a per-vertex
 * handle table under the stream's mutex (latest wins per vertex, so there
 * is never a queue) and wakes the thread through an eventfd; the thread
 * sends one "update" message carrying every pending edit, reads frames
 * (proto/mws.h parser, client role: our frames masked with getrandom
 * masks), decodes positions frames (proto/mframe.h; Draco payloads with
 * proto/mdraco.h) into the latest-pose
 * buffer, and calls the callbacks. quant16 frames without their own box
 * are quantized over the session box the welcome announced ("quant_box"),
 * kept per connection. Keeping the socket on one thread makes
 * the send path lock-free with respect to the network and the reconnection
 * logic sequential.
 *
 * Handle table: for each vertex, OWNED (this client's handle, position in
 * hpos) and PENDING (changed since last sent; listed in `pending`). At send
 * time a pending vertex goes in "set" if OWNED, else in "remove". Solved
 * messages keep OWNED true to the shared set (sync_owned): a handle another
 * client removed or took over stops being ours.
 *
 * Transport: a libcurl easy handle per connection with
 * CURLOPT_CONNECT_ONLY, so ws:// and wss:// differ only in the URL: curl
 * makes the TCP connection, the TLS handshake with the client's checks
 * (ca_file, insecure) and any proxy tunnel (https_proxy: CONNECT), then
 * carries raw bytes (curl_easy_send / curl_easy_recv). Over it go the
 * upgrade request and the frames, both proto/mws's; the answer head is
 * delimited and checked by proto/mws too. The thread polls the socket
 * (CURLINFO_ACTIVESOCKET) and, since TLS may hold decrypted bytes the
 * socket no longer shows, reads until curl says "again" before polling.
 *
 * Reconnection: any transport failure, protocol error, close frame, or a
 * ping unanswered for pong_timeout_ms drops the connection and enters
 * RECONNECTING; the thread retries with exponential backoff (backoff_min_ms
 * doubling up to backoff_max_ms). After a successful reconnection (a new
 * welcome) every OWNED vertex is marked PENDING again, so the server gets
 * this client's whole latest handle state (plus removals made while
 * disconnected). 401, 403 and 404 answers (wrong token, a refused
 * upgrade, session deleted) are permanent: the stream goes FAILED, as it
 * does after max_attempts.
 *
 * Roles: each welcome says the token's role and the serving replica
 * (kept in `info`, under mu, refreshed on every reconnection). A viewer's
 * stream is watch-only: mkc_stream_update refuses edits at once
 * (MKC_EFORBIDDEN) instead of queueing ones the server would answer with
 * "forbidden" errors and that a reconnection would resend.
 */
#include "mkc_internal.h"
#include "mws.h"
#include "mframe.h"
#include "mmsg.h"
#include "mdraco.h"

#include <errno.h>
#include <float.h>
#include <math.h>
#include <poll.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#include <cjson/cJSON.h>
#include <curl/curl.h>

enum { H_OWNED = 1, H_PENDING = 2 };

struct mkc_stream {
	/* fixed after open */
	mkc_url url;
	mkc_tls tls;
	char path[2048];           /* request target with the query */
	int timeout_ms;
	uint32_t vertex_count;
	mkc_stream_options opt;
	char name[MKC_NAME_MAX];
	pthread_t thread;
	int thread_started;
	int wake_fd;

	/* shared, under mu */
	pthread_mutex_t mu;
	pthread_cond_t cond;
	uint8_t *hflags;           /* vertex_count */
	float *hpos;               /* 3 * vertex_count */
	uint32_t *pending;         /* vertices with H_PENDING */
	size_t pending_count;
	uint32_t seq_last;         /* last seq handed out by update */
	float *latest;             /* 3 * vertex_count: the latest positions */
	mkc_frame_info latest_info;
	uint64_t frames, frames_polled;
	mkc_stream_state state;
	mkc_error why;
	unsigned reconnects;
	int stop;
	mkc_error server_error;     /* the latest {"type":"error"} message */
	uint32_t server_error_seq;
	int server_error_new;
	mkc_stream_info info;       /* from the latest welcome */

	/* stream thread only (and open, before the thread starts) */
	CURL *curl;                /* the connection (CONNECT_ONLY), NULL when none */
	int fd;                    /* its socket, -1 when none; set under mu (close may shut it down) */
	char errbuf[CURL_ERROR_SIZE];
	mws_parser *parser;
	int got_welcome, got_first_frame;
	mkc_frame_info next_info;  /* from the text message before a binary frame */
	double *dbuf;              /* 3 * vertex_count decode buffer */
	float *fbuf;
	int64_t last_rx_ms, ping_sent_ms;
	char client_id[MKC_ID_MAX]; /* ours on this connection (from the welcome) */
	mframe_box quant_box;      /* the welcome's "quant_box", if has_quant_box */
	int has_quant_box;
	uint32_t last_sent_seq;    /* of the last update sent on this connection */
	uint8_t *seen;             /* vertex_count scratch for sync_owned */
	int close_received;
	uint16_t close_code;
};

void mkc_stream_options_default(mkc_stream_options *o)
{
	memset(o, 0, sizeof *o);
	o->format = MKC_FORMAT_FLOAT32;
	o->reconnect = 1;
	o->backoff_min_ms = 50;
	o->backoff_max_ms = 2000;
	o->ping_interval_ms = 15000;
	o->pong_timeout_ms = 10000;
}

static void set_state(mkc_stream *st, mkc_stream_state s, const mkc_error *why)
{
	mkc_error ok = { .code = MKC_OK };
	pthread_mutex_lock(&st->mu);
	st->state = s;
	st->why = why ? *why : ok;
	pthread_cond_broadcast(&st->cond);
	pthread_mutex_unlock(&st->mu);
	if (st->opt.on_state)
		st->opt.on_state(st->opt.user, s, why ? why : &ok);
}

/* ---- sending ---- */

static int send_frame(mkc_stream *st, mws_opcode op, const void *data, size_t len, mkc_error *err)
{
	uint8_t mask[4];
	mws_buf b = {0};
	mkc_random(mask, sizeof mask);
	if (mws_buf_frame(&b, op, data, len, mask))
		return mkc_fail(err, MKC_ENOMEM, "out of memory building a frame");
	int rc = mkc_net_send_all(st->curl, st->fd, b.data, b.size, mkc_now_ms() + st->timeout_ms, err);
	mws_buf_free(&b);
	return rc;
}

/* Sends the pending edits as one update message (nothing if none). */
static int flush_pending(mkc_stream *st, mkc_error *err)
{
	mmsg_buf set = {0}, rem = {0}, msg = {0};
	char num[128];
	size_t nset = 0, nrem = 0;
	uint32_t seq;
	pthread_mutex_lock(&st->mu);
	if (!st->pending_count) {
		pthread_mutex_unlock(&st->mu);
		return MKC_OK;
	}
	for (size_t i = 0; i < st->pending_count; i++) {
		uint32_t v = st->pending[i];
		if (st->hflags[v] & H_OWNED) {
			const float *p = st->hpos + 3 * (size_t)v;
			int k = snprintf(num, sizeof num, "%s{\"vertex\":%u,\"position\":[%.9g,%.9g,%.9g]}",
			                 nset ? "," : "", v, (double)p[0], (double)p[1], (double)p[2]);
			mmsg_buf_append(&set, num, (size_t)k);
			nset++;
		} else {
			int k = snprintf(num, sizeof num, "%s%u", nrem ? "," : "", v);
			mmsg_buf_append(&rem, num, (size_t)k);
			nrem++;
		}
		st->hflags[v] &= (uint8_t)~H_PENDING;
	}
	st->pending_count = 0;
	seq = st->seq_last;
	pthread_mutex_unlock(&st->mu);
	int k = snprintf(num, sizeof num, "{\"type\":\"update\",\"seq\":%u,\"set\":[", seq);
	mmsg_buf_append(&msg, num, (size_t)k);
	if (nset)
		mmsg_buf_append(&msg, set.data, set.len);
	mmsg_buf_append_lit(&msg, "],\"remove\":[");
	if (nrem)
		mmsg_buf_append(&msg, rem.data, rem.len);
	mmsg_buf_append_lit(&msg, "]}");
	int rc = (set.failed || rem.failed || msg.failed) ? mkc_fail(err, MKC_ENOMEM, "out of memory")
	                                                  : send_frame(st, MWS_OP_TEXT, msg.data, msg.len, err);
	if (!rc)
		st->last_sent_seq = seq;
	mmsg_buf_free(&set);
	mmsg_buf_free(&rem);
	mmsg_buf_free(&msg);
	return rc;
}

/* After a reconnection: everything this client owns is sent again. */
static void mark_all_owned_pending(mkc_stream *st)
{
	pthread_mutex_lock(&st->mu);
	for (uint32_t v = 0; v < st->vertex_count; v++)
		if ((st->hflags[v] & H_OWNED) && !(st->hflags[v] & H_PENDING)) {
			st->hflags[v] |= H_PENDING;
			st->pending[st->pending_count++] = v;
		}
	pthread_mutex_unlock(&st->mu);
}

/* ---- receiving ---- */

static void read_weights(const cJSON *j, mkc_frame_info *fi)
{
	const cJSON *w = cJSON_GetObjectItemCaseSensitive(j, "weights"), *v;
	fi->weight_count = 0;
	cJSON_ArrayForEach(v, w) {
		if (fi->weight_count < MKC_MAX_WEIGHTS)
			fi->weights[fi->weight_count] = cJSON_IsNumber(v) ? v->valuedouble : NAN;
		fi->weight_count++;
	}
}

static double num_or(const cJSON *j, const char *name, double d)
{
	const cJSON *v = cJSON_GetObjectItemCaseSensitive(j, name);
	return cJSON_IsNumber(v) ? v->valuedouble : d;
}

/*
 * Keeps H_OWNED true to the server: a handle of ours that another client
 * removed or took over (it now has their owner) is no longer ours, so a
 * reconnection does not resurrect or overwrite it. Only a "solved" that
 * includes everything this connection sent is authoritative (an older one
 * may predate our latest edits; and handles from before a reconnection
 * carry our previous client id until the resend is answered).
 */
static void sync_owned(mkc_stream *st, const cJSON *j, uint32_t seq)
{
	if (!st->last_sent_seq || seq < st->last_sent_seq || !st->client_id[0])
		return;
	const cJSON *hs = cJSON_GetObjectItemCaseSensitive(j, "handles"), *h;
	if (!cJSON_IsArray(hs))
		return;
	cJSON_ArrayForEach(h, hs) {
		const cJSON *v = cJSON_GetObjectItemCaseSensitive(h, "vertex");
		const cJSON *o = cJSON_GetObjectItemCaseSensitive(h, "owner");
		if (cJSON_IsNumber(v) && v->valuedouble >= 0 && v->valuedouble < st->vertex_count && cJSON_IsString(o) &&
		    !strcmp(o->valuestring, st->client_id))
			st->seen[(uint32_t)v->valuedouble] = 1;
	}
	pthread_mutex_lock(&st->mu);
	for (uint32_t v = 0; v < st->vertex_count; v++) {
		if ((st->hflags[v] & (H_OWNED | H_PENDING)) == H_OWNED && !st->seen[v])
			st->hflags[v] &= (uint8_t)~H_OWNED;
		st->seen[v] = 0;
	}
	pthread_mutex_unlock(&st->mu);
}

/* A JSON array of exactly 3 numbers, each a float32 value (the server
 * writes the box's floats exactly) -> out. Returns 0, or -1. */
static int read_f32x3(const cJSON *arr, float out[3])
{
	if (!cJSON_IsArray(arr) || cJSON_GetArraySize(arr) != 3)
		return -1;
	for (int a = 0; a < 3; a++) {
		const cJSON *x = cJSON_GetArrayItem(arr, a);
		if (!cJSON_IsNumber(x) || !isfinite(x->valuedouble) || fabs(x->valuedouble) > FLT_MAX)
			return -1;
		out[a] = (float)x->valuedouble;
		if ((double)out[a] != x->valuedouble)
			return -1;
	}
	return 0;
}

/* The welcome's "quant_box" (absent: none, boxless quant16 frames are then
 * a protocol error). Returns 0, or -1 if present but malformed. */
static int read_quant_box(mkc_stream *st, const cJSON *j)
{
	const cJSON *qb = cJSON_GetObjectItemCaseSensitive(j, "quant_box");
	mframe_box b;
	st->has_quant_box = 0;
	if (!qb || cJSON_IsNull(qb))
		return 0;
	if (read_f32x3(cJSON_GetObjectItemCaseSensitive(qb, "min"), b.min) ||
	    read_f32x3(cJSON_GetObjectItemCaseSensitive(qb, "max"), b.max))
		return -1;
	for (int a = 0; a < 3; a++)
		if (b.min[a] > b.max[a])
			return -1;
	st->quant_box = b;
	st->has_quant_box = 1;
	return 0;
}

static int on_text(mkc_stream *st, const uint8_t *data, size_t len, mkc_error *err)
{
	/* The parser's buffer is not NUL-terminated: copy for the callback. */
	char *text = malloc(len + 1);
	if (!text)
		return mkc_fail(err, MKC_ENOMEM, "out of memory");
	memcpy(text, data, len);
	text[len] = '\0';
	cJSON *j = cJSON_ParseWithLength(text, len);
	const cJSON *type = cJSON_GetObjectItemCaseSensitive(j, "type");
	if (!cJSON_IsString(type)) {
		cJSON_Delete(j);
		free(text);
		return mkc_fail(err, MKC_EPROTOCOL, "a text message from the server is not a typed JSON object");
	}
	if (!strcmp(type->valuestring, "welcome") || !strcmp(type->valuestring, "solved")) {
		mkc_frame_info *fi = &st->next_info;
		memset(fi, 0, sizeof *fi);
		fi->welcome = type->valuestring[0] == 'w';
		fi->pose = (uint64_t)num_or(j, "pose", 0);
		fi->seq = (uint32_t)num_or(j, "seq", 0);
		fi->iterations = (int)num_or(j, "iterations", 0);
		fi->solve_ms = num_or(j, "solve_ms", 0);
		read_weights(j, fi);
		if (fi->welcome) {
			const cJSON *id = cJSON_GetObjectItemCaseSensitive(j, "client");
			const cJSON *role = cJSON_GetObjectItemCaseSensitive(j, "role");
			const cJSON *replica = cJSON_GetObjectItemCaseSensitive(j, "replica");
			snprintf(st->client_id, sizeof st->client_id, "%s", cJSON_IsString(id) ? id->valuestring : "");
			pthread_mutex_lock(&st->mu);
			snprintf(st->info.client, sizeof st->info.client, "%s", st->client_id);
			st->info.role = mkc_role_parse(cJSON_IsString(role) ? role->valuestring : NULL);
			snprintf(st->info.replica, sizeof st->info.replica, "%s",
			         cJSON_IsString(replica) ? replica->valuestring : "");
			pthread_mutex_unlock(&st->mu);
			if (read_quant_box(st, j)) {
				cJSON_Delete(j);
				free(text);
				return mkc_fail(err, MKC_EPROTOCOL, "the welcome's \"quant_box\" is not "
				                "{\"min\": [x,y,z], \"max\": [x,y,z]} of float32 values with min <= max");
			}
			st->got_welcome = 1;
		} else {
			sync_owned(st, j, fi->seq);
		}
	} else if (!strcmp(type->valuestring, "error")) {
		const cJSON *eo = cJSON_GetObjectItemCaseSensitive(j, "error");
		const cJSON *code = cJSON_GetObjectItemCaseSensitive(eo, "code");
		const cJSON *msg = cJSON_GetObjectItemCaseSensitive(eo, "message");
		mkc_error se;
		memset(&se, 0, sizeof se);
		snprintf(se.server_code, sizeof se.server_code, "%s", cJSON_IsString(code) ? code->valuestring : "");
		snprintf(se.message, sizeof se.message, "%s", cJSON_IsString(msg) ? msg->valuestring : "error without a message");
		se.code = mkc_status_from_http(0, se.server_code);
		pthread_mutex_lock(&st->mu);
		st->server_error = se;
		st->server_error_seq = (uint32_t)num_or(j, "seq", 0);
		st->server_error_new = 1;
		pthread_mutex_unlock(&st->mu);
	}
	cJSON_Delete(j);
	if (st->opt.on_message)
		st->opt.on_message(st->opt.user, text, len);
	free(text);
	return MKC_OK;
}

static int deliver(mkc_stream *st, const mframe_header *hp);

/* A draco frame: the payload is a Draco buffer, point i = vertex i. */
static int on_draco(mkc_stream *st, const mframe_header *h, const uint8_t *payload, size_t len, mkc_error *err)
{
	mdraco_limits lim;
	mdraco_geometry g;
	char msg[200];
	memset(&lim, 0, sizeof lim);
	lim.max_points = st->vertex_count;
	lim.max_bytes = len + 1;
	if (h->vertex_count != st->vertex_count)
		return mkc_fail(err, MKC_EPROTOCOL, "positions frame for %u vertices, the model has %u",
		                h->vertex_count, st->vertex_count);
	int r = mdraco_decode(payload, len, &lim, &g, msg, sizeof msg);
	if (r)
		return mkc_fail(err, MKC_EPROTOCOL, "bad Draco positions frame (%zu-byte payload): %s", len, msg);
	if (g.num_points != st->vertex_count) {
		uint32_t n = g.num_points;
		mdraco_geometry_free(&g);
		return mkc_fail(err, MKC_EPROTOCOL, "Draco positions frame has %u points, the model has %u vertices",
		                n, st->vertex_count);
	}
	memcpy(st->fbuf, g.positions, 12 * (size_t)st->vertex_count);
	mdraco_geometry_free(&g);
	return deliver(st, h);
}

static int on_binary(mkc_stream *st, const uint8_t *data, size_t len, mkc_error *err)
{
	mframe_header h;
	int r = mframe_decode(data, len, &h, st->dbuf, st->vertex_count,
	                      st->has_quant_box ? &st->quant_box : NULL);
	if (r == MFRAME_EFORMAT && h.format == MFRAME_DRACO)
		return on_draco(st, &h, data + MFRAME_HEADER_SIZE, len - MFRAME_HEADER_SIZE, err);
	if (r == MFRAME_ESPACE || (r == MFRAME_OK && h.vertex_count != st->vertex_count))
		return mkc_fail(err, MKC_EPROTOCOL, "positions frame for %u vertices, the model has %u",
		                h.vertex_count, st->vertex_count);
	if (r)
		return mkc_fail(err, MKC_EPROTOCOL, "bad positions frame: %s", mframe_strerror(r));
	for (size_t i = 0; i < 3 * (size_t)st->vertex_count; i++)
		st->fbuf[i] = (float)st->dbuf[i];
	return deliver(st, &h);
}

/* Hands the decoded positions in fbuf to the poll buffer and the callback. */
static int deliver(mkc_stream *st, const mframe_header *hp)
{
	mframe_header h = *hp;
	mkc_frame_info fi = st->next_info;
	fi.seq = h.seq;
	fi.vertex_count = h.vertex_count;
	st->next_info.welcome = 0;
	pthread_mutex_lock(&st->mu);
	memcpy(st->latest, st->fbuf, 12 * (size_t)st->vertex_count);
	st->latest_info = fi;
	st->frames++;
	pthread_cond_broadcast(&st->cond);
	pthread_mutex_unlock(&st->mu);
	if (st->got_welcome)
		st->got_first_frame = 1;
	if (st->opt.on_positions)
		st->opt.on_positions(st->opt.user, st->fbuf, st->vertex_count, &fi);
	return MKC_OK;
}

/* Feeds received bytes to the parser and handles every event. */
static int feed(mkc_stream *st, const uint8_t *data, size_t len, mkc_error *err)
{
	while (len > 0 && !st->close_received) {
		size_t used = 0;
		mws_event ev;
		int r = mws_parser_feed(st->parser, data, len, &used, &ev);
		data += used;
		len -= used;
		if (r == MWS_ERROR)
			return mkc_fail(err, MKC_EPROTOCOL, "WebSocket protocol error: %s", mws_parser_error(st->parser));
		if (r != MWS_EVENT)
			break;
		st->last_rx_ms = mkc_now_ms();
		int rc = MKC_OK;
		switch (ev.opcode) {
		case MWS_OP_TEXT: rc = on_text(st, ev.data, ev.size, err); break;
		case MWS_OP_BINARY: rc = on_binary(st, ev.data, ev.size, err); break;
		case MWS_OP_PING: rc = send_frame(st, MWS_OP_PONG, ev.data, ev.size, err); break;
		case MWS_OP_PONG: st->ping_sent_ms = 0; break;
		case MWS_OP_CLOSE:
			st->close_received = 1;
			st->close_code = ev.close_code;
			return mkc_fail(err, ev.close_code == MWS_CLOSE_POLICY ? MKC_EUNAUTHORIZED : MKC_ECLOSED,
			                "the server closed the stream (code %u%s%.*s)", ev.close_code,
			                ev.close_reason_len ? ": " : "", (int)ev.close_reason_len,
			                ev.close_reason ? ev.close_reason : "");
		default: break;
		}
		if (rc)
			return rc;
	}
	return MKC_OK;
}

/* Reads what the connection has (waiting up to deadline for the first
 * bytes; deadline < 0: not at all), until curl has no more, and feeds it. */
static int receive_some(mkc_stream *st, int64_t deadline, mkc_error *err)
{
	uint8_t buf[65536];
	for (int first = 1;; first = 0) {
		long n = mkc_net_recv(st->curl, st->fd, buf, sizeof buf, first ? deadline : -1, err);
		if (n == MKC_NET_AGAIN)
			return MKC_OK;
		if (n < 0)
			return (int)n;
		if (n == 0)
			return mkc_fail(err, MKC_ECLOSED, "the server dropped the stream connection");
		int rc = feed(st, buf, (size_t)n, err);
		if (rc || st->close_received)
			return rc;
	}
}

static void disconnect(mkc_stream *st, int send_close)
{
	if (st->curl && st->fd >= 0 && send_close && !st->close_received) {
		uint8_t mask[4], fr[MWS_MAX_HEADER + 125];
		mkc_random(mask, sizeof mask);
		size_t n = mws_close_frame_write(fr, sizeof fr, MWS_CLOSE_NORMAL, "bye", mask);
		mkc_net_send_all(st->curl, st->fd, fr, n, mkc_now_ms() + 200, NULL);
	}
	/* under the lock: mkc_stream_close may shut this fd down */
	pthread_mutex_lock(&st->mu);
	if (st->curl)
		curl_easy_cleanup(st->curl);
	st->curl = NULL;
	st->fd = -1;
	pthread_mutex_unlock(&st->mu);
	mws_parser_free(st->parser);
	st->parser = NULL;
}

/* libcurl's progress callback during the connect: a close cuts it short. */
static int connect_progress(void *user, curl_off_t dt, curl_off_t dn, curl_off_t ut, curl_off_t un)
{
	(void)dt, (void)dn, (void)ut, (void)un;
	mkc_stream *st = user;
	pthread_mutex_lock(&st->mu);
	int stop = st->stop;
	pthread_mutex_unlock(&st->mu);
	return stop;
}

/* libcurl made the connection's socket: known at once, so that a close
 * can shut it down even in the middle of a TLS handshake with a silent
 * peer (curl looks at the progress callback only about once a second). */
static int on_socket(void *user, curl_socket_t fd, curlsocktype purpose)
{
	mkc_stream *st = user;
	(void)purpose;
	pthread_mutex_lock(&st->mu);
	st->fd = (int)fd;
	int stop = st->stop;
	pthread_mutex_unlock(&st->mu);
	return stop ? CURL_SOCKOPT_ERROR : CURL_SOCKOPT_OK;
}

/* TCP (and TLS, and any proxy tunnel) to the server through libcurl. */
static int transport_connect(mkc_stream *st, int64_t deadline, mkc_error *err)
{
	char url[4096];
	int rc = mkc_url_full(&st->url, "/", url, sizeof url, err); /* curl only connects: the path is ours */
	if (rc || (rc = mkc_net_global_init(err)))
		return rc;
	CURL *h = curl_easy_init();
	if (!h)
		return mkc_fail(err, MKC_ENOMEM, "cannot make a libcurl handle");
	int left = (int)(deadline - mkc_now_ms());
	CURLcode cr = (CURLcode)mkc_net_setup(h, url, &st->tls, left > 1 ? left : 1, st->errbuf);
#define SET(opt, val) do { if (cr == CURLE_OK) cr = curl_easy_setopt(h, opt, val); } while (0)
	SET(CURLOPT_CONNECT_ONLY, 1L);
	SET(CURLOPT_HTTPPROXYTUNNEL, 1L);
	SET(CURLOPT_XFERINFOFUNCTION, connect_progress);
	SET(CURLOPT_XFERINFODATA, st);
	SET(CURLOPT_NOPROGRESS, 0L);
	SET(CURLOPT_SOCKOPTFUNCTION, on_socket);
	SET(CURLOPT_SOCKOPTDATA, st);
#undef SET
	if (cr == CURLE_OK)
		cr = curl_easy_perform(h);
	curl_socket_t fd = CURL_SOCKET_BAD;
	if (cr == CURLE_OK)
		cr = curl_easy_getinfo(h, CURLINFO_ACTIVESOCKET, &fd);
	if (cr == CURLE_OK && fd == CURL_SOCKET_BAD)
		cr = CURLE_COULDNT_CONNECT;
	if (cr != CURLE_OK) {
		rc = mkc_net_fail(err, h, cr, st->errbuf, &st->url);
		pthread_mutex_lock(&st->mu);
		st->fd = -1; /* before curl closes it: a close must not shut down a reused number */
		pthread_mutex_unlock(&st->mu);
		curl_easy_cleanup(h);
		return rc;
	}
	pthread_mutex_lock(&st->mu);
	st->curl = h;
	st->fd = (int)fd;
	pthread_mutex_unlock(&st->mu);
	return MKC_OK;
}

#define HANDSHAKE_MAX (64 * 1024)

/* Reads the answer to the upgrade request: up to the end of its head
 * (proto/mws delimits it), into buf (HANDSHAKE_MAX bytes). *head_len and
 * *got (all bytes read so far) are set. */
static int read_handshake(mkc_stream *st, char *buf, size_t *head_len, size_t *got, int64_t deadline, mkc_error *err)
{
	*got = 0;
	for (;;) {
		long n = mkc_net_recv(st->curl, st->fd, buf + *got, HANDSHAKE_MAX - 1 - *got, deadline, err);
		if (n < 0)
			return (int)n;
		if (n == 0)
			return mkc_fail(err, MKC_ECLOSED, *got ? "connection closed in the middle of the upgrade answer"
			                                       : "the server closed the connection without answering");
		*got += (size_t)n;
		buf[*got] = '\0';
		if ((*head_len = mws_http_head_length(buf, *got)))
			return MKC_OK;
		if (*got >= HANDSHAKE_MAX - 1)
			return mkc_fail(err, MKC_EPROTOCOL, "the upgrade answer's head is over %d bytes", HANDSHAKE_MAX);
	}
}

/* The server refused the upgrade with HTTP `status`: its body (framed by
 * Content-Length, else by the connection's end; at most what fits in buf)
 * has the error code and message. */
static int refused_upgrade(mkc_stream *st, int status, char *buf, size_t head_len, size_t got, int64_t deadline,
                           mkc_error *err)
{
	size_t vn = 0, want = HANDSHAKE_MAX - 1;
	const char *v = mws_http_header(buf, head_len, "Content-Length", &vn);
	if (v && vn < 10) {
		char num[16];
		memcpy(num, v, vn);
		num[vn] = '\0';
		size_t cl = strtoul(num, NULL, 10);
		if (head_len + cl < want)
			want = head_len + cl;
	}
	while (got < want) {
		long n = mkc_net_recv(st->curl, st->fd, buf + got, want - got, deadline, NULL);
		if (n <= 0)
			break;
		got += (size_t)n;
	}
	return mkc_fail_http(err, status, buf + head_len, got > head_len ? got - head_len : 0);
}

/* Connects, upgrades, and waits for the welcome and its positions frame. */
static int ws_connect(mkc_stream *st, mkc_error *err)
{
	int64_t deadline = mkc_now_ms() + st->timeout_ms;
	uint8_t rnd[16];
	char key[MWS_KEY_LEN + 1], req[3072], msg[256];
	size_t head_len = 0, got = 0;
	st->got_welcome = st->got_first_frame = 0;
	st->last_sent_seq = 0;
	st->client_id[0] = '\0';
	st->close_received = 0;
	st->ping_sent_ms = 0;
	memset(&st->next_info, 0, sizeof st->next_info);
	int rc = transport_connect(st, deadline, err);
	if (rc)
		return rc;
	mkc_random(rnd, sizeof rnd);
	mws_client_key(rnd, key);
	int n = mws_client_request(req, sizeof req, st->url.hostport, st->path, key,
	                           "User-Agent: meshik-client/" MKC_VERSION_STRING "\r\n");
	if (n < 0) {
		disconnect(st, 0);
		return mkc_fail(err, MKC_EINVAL, "WebSocket request does not fit");
	}
	char *buf = malloc(HANDSHAKE_MAX);
	if (!buf) {
		disconnect(st, 0);
		return mkc_fail(err, MKC_ENOMEM, "out of memory");
	}
	rc = mkc_net_send_all(st->curl, st->fd, req, (size_t)n, deadline, err);
	if (!rc)
		rc = read_handshake(st, buf, &head_len, &got, deadline, err);
	int chk = rc ? 0 : mws_client_check_response(buf, head_len, key, msg, sizeof msg);
	if (!rc && chk > 0)
		rc = refused_upgrade(st, chk, buf, head_len, got, deadline, err);
	else if (!rc && chk < 0)
		rc = mkc_fail(err, MKC_EPROTOCOL, "bad WebSocket handshake: %s", msg);
	size_t cap = 12 * (size_t)st->vertex_count + 4096;
	if (!rc && !(st->parser = mws_parser_new(MWS_CLIENT, cap > MWS_DEFAULT_MAX_MESSAGE ? cap : 0)))
		rc = mkc_fail(err, MKC_ENOMEM, "out of memory");
	st->last_rx_ms = mkc_now_ms();
	/* Bytes that came with the handshake answer belong to the stream. */
	if (!rc && got > head_len)
		rc = feed(st, (const uint8_t *)buf + head_len, got - head_len, err);
	free(buf);
	while (!rc && !st->got_first_frame)
		rc = receive_some(st, deadline, err);
	if (!rc)
		rc = receive_some(st, -1, err); /* nothing left in TLS's buffer before the thread polls */
	if (rc) {
		disconnect(st, 0);
		return rc;
	}
	return MKC_OK;
}

/* ---- the stream thread ---- */

static int should_stop(mkc_stream *st)
{
	pthread_mutex_lock(&st->mu);
	int s = st->stop;
	pthread_mutex_unlock(&st->mu);
	return s;
}

static void drain_wake(mkc_stream *st)
{
	uint64_t v;
	while (read(st->wake_fd, &v, sizeof v) > 0) {
	}
}

/* Serves one open connection until it drops (returns the error) or stop. */
static int serve(mkc_stream *st, mkc_error *err)
{
	for (;;) {
		if (should_stop(st))
			return MKC_OK;
		int rc = flush_pending(st, err);
		if (rc)
			return rc;
		int64_t now = mkc_now_ms(), wait;
		if (st->ping_sent_ms) {
			if (now - st->ping_sent_ms >= st->opt.pong_timeout_ms)
				return mkc_fail(err, MKC_ETIMEOUT, "no answer to a ping for %d ms", st->opt.pong_timeout_ms);
			wait = st->ping_sent_ms + st->opt.pong_timeout_ms - now;
		} else {
			if (now - st->last_rx_ms >= st->opt.ping_interval_ms) {
				if ((rc = send_frame(st, MWS_OP_PING, "mkc", 3, err)))
					return rc;
				st->ping_sent_ms = now;
				continue;
			}
			wait = st->last_rx_ms + st->opt.ping_interval_ms - now;
		}
		struct pollfd p[2] = { { .fd = st->fd, .events = POLLIN }, { .fd = st->wake_fd, .events = POLLIN } };
		int r = poll(p, 2, (int)(wait > 60000 ? 60000 : wait < 1 ? 1 : wait));
		if (r < 0 && errno != EINTR)
			return mkc_fail(err, MKC_ECLOSED, "poll: %s", strerror(errno));
		if (r > 0 && (p[1].revents & POLLIN))
			drain_wake(st);
		if (r > 0 && (p[0].revents & (POLLIN | POLLHUP | POLLERR)))
			if ((rc = receive_some(st, mkc_now_ms() + st->timeout_ms, err)))
				return rc;
	}
}

/* Sleeps ms or until woken for stop. */
static void backoff_sleep(mkc_stream *st, int ms)
{
	int64_t until = mkc_now_ms() + ms;
	while (!should_stop(st)) {
		int64_t left = until - mkc_now_ms();
		if (left <= 0)
			return;
		struct pollfd p = { .fd = st->wake_fd, .events = POLLIN };
		if (poll(&p, 1, (int)left) > 0)
			drain_wake(st);
	}
}

static int permanent(int code)
{
	return code == MKC_EUNAUTHORIZED || code == MKC_EFORBIDDEN || code == MKC_ENOTFOUND || code == MKC_EINVAL ||
	       code == MKC_ENOMEM;
}

static void *stream_main(void *arg)
{
	mkc_stream *st = arg;
	for (;;) {
		mkc_error err = { .code = MKC_OK };
		serve(st, &err); /* returns when the connection drops (err says why) or on stop */
		if (should_stop(st))
			break;
		int policy = st->close_received && st->close_code == MWS_CLOSE_POLICY;
		disconnect(st, 0);
		if (!st->opt.reconnect || policy) {
			set_state(st, MKC_STREAM_FAILED, &err);
			return NULL;
		}
		set_state(st, MKC_STREAM_RECONNECTING, &err);
		int delay = st->opt.backoff_min_ms, attempts = 0;
		for (;;) {
			backoff_sleep(st, delay);
			if (should_stop(st))
				return NULL;
			int rc = ws_connect(st, &err);
			if (!rc)
				break;
			attempts++;
			if (permanent(rc) || (st->opt.max_attempts > 0 && attempts >= st->opt.max_attempts)) {
				set_state(st, MKC_STREAM_FAILED, &err);
				return NULL;
			}
			pthread_mutex_lock(&st->mu);
			st->why = err; /* the latest reason, for mkc_stream_state_get */
			pthread_mutex_unlock(&st->mu);
			delay = delay * 2 > st->opt.backoff_max_ms ? st->opt.backoff_max_ms : delay * 2;
		}
		pthread_mutex_lock(&st->mu);
		st->reconnects++;
		pthread_mutex_unlock(&st->mu);
		mark_all_owned_pending(st);
		set_state(st, MKC_STREAM_OPEN, NULL);
	}
	disconnect(st, 1);
	return NULL;
}

/* ---- public API ---- */

static void stream_free(mkc_stream *st)
{
	disconnect(st, 0);
	if (st->wake_fd >= 0)
		close(st->wake_fd);
	pthread_mutex_destroy(&st->mu);
	pthread_cond_destroy(&st->cond);
	free(st->hflags);
	free(st->hpos);
	free(st->pending);
	free(st->latest);
	free(st->dbuf);
	free(st->fbuf);
	free(st->seen);
	free(st);
}

mkc_stream *mkc_stream_open(const mkc_client *c, const mkc_session *s, const mkc_stream_options *opt, mkc_error *err)
{
	if (!c || !s || !s->vertex_count || !s->id[0] || !s->token[0]) {
		mkc_fail(err, MKC_EINVAL, "stream: NULL client, or a session without id, token or vertex count");
		return NULL;
	}
	if (!mkc_token_valid(s->token)) {
		mkc_fail(err, MKC_EINVAL, "stream: malformed token");
		return NULL;
	}
	mkc_stream *st = calloc(1, sizeof *st);
	if (!st) {
		mkc_fail(err, MKC_ENOMEM, "out of memory");
		return NULL;
	}
	pthread_mutex_init(&st->mu, NULL);
	pthread_condattr_t ca;
	pthread_condattr_init(&ca);
	pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
	pthread_cond_init(&st->cond, &ca);
	pthread_condattr_destroy(&ca);
	st->fd = -1;
	st->wake_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
	if (opt)
		st->opt = *opt;
	else
		mkc_stream_options_default(&st->opt);
	if (st->opt.backoff_min_ms <= 0)
		st->opt.backoff_min_ms = 50;
	if (st->opt.backoff_max_ms < st->opt.backoff_min_ms)
		st->opt.backoff_max_ms = st->opt.backoff_min_ms;
	if (st->opt.ping_interval_ms <= 0)
		st->opt.ping_interval_ms = 15000;
	if (st->opt.pong_timeout_ms <= 0)
		st->opt.pong_timeout_ms = 10000;
	st->url = c->url;
	st->tls = c->tls;
	st->timeout_ms = c->timeout_ms;
	st->vertex_count = s->vertex_count;
	size_t v = s->vertex_count;
	st->hflags = calloc(v, 1);
	st->hpos = calloc(3 * v, sizeof(float));
	st->pending = calloc(v, sizeof(uint32_t));
	st->latest = calloc(3 * v, sizeof(float));
	st->dbuf = calloc(3 * v, sizeof(double));
	st->fbuf = calloc(3 * v, sizeof(float));
	st->seen = calloc(v, 1);
	if (st->wake_fd < 0 || !st->seen || !st->hflags || !st->hpos || !st->pending || !st->latest || !st->dbuf || !st->fbuf) {
		mkc_fail(err, MKC_ENOMEM, "out of memory for a %u-vertex stream", s->vertex_count);
		stream_free(st);
		return NULL;
	}
	char id[3 * MKC_ID_MAX + 1], tok[3 * MKC_TOKEN_MAX + 1], name[3 * MKC_NAME_MAX + 1] = "";
	if (mkc_url_escape(s->id, id, sizeof id) || mkc_url_escape(s->token, tok, sizeof tok) ||
	    (st->opt.name && mkc_url_escape(st->opt.name, name, sizeof name))) {
		mkc_fail(err, MKC_EINVAL, "stream: id, token or name too long");
		stream_free(st);
		return NULL;
	}
	if (st->opt.format < MKC_FORMAT_FLOAT32 || st->opt.format > MKC_FORMAT_DRACO ||
	    st->opt.draco_bits < 0 || st->opt.draco_bits > 30) {
		mkc_fail(err, MKC_EINVAL, "stream: unknown format or draco_bits out of 0..30");
		stream_free(st);
		return NULL;
	}
	static const char *const formats[] = { "float32", "quant16", "draco" };
	char bits[16] = "";
	if (st->opt.format == MKC_FORMAT_DRACO && st->opt.draco_bits)
		snprintf(bits, sizeof bits, "&bits=%d", st->opt.draco_bits);
	snprintf(st->path, sizeof st->path, "%s/v1/sessions/%s/ws?token=%s%s%s&format=%s%s", st->url.prefix, id, tok,
	         name[0] ? "&name=" : "", name, formats[st->opt.format], bits);
	st->state = MKC_STREAM_CONNECTING;
	int rc = ws_connect(st, err);
	if (rc) {
		stream_free(st);
		return NULL;
	}
	st->state = MKC_STREAM_OPEN;
	if (pthread_create(&st->thread, NULL, stream_main, st)) {
		mkc_fail(err, MKC_ENOMEM, "cannot start the stream thread");
		stream_free(st);
		return NULL;
	}
	st->thread_started = 1;
	if (err)
		mkc_fail(err, MKC_OK, "ok");
	return st;
}

static void wake(mkc_stream *st)
{
	uint64_t one = 1;
	ssize_t w = write(st->wake_fd, &one, sizeof one);
	(void)w;
}

int mkc_stream_update(mkc_stream *st, const mkc_handle *set, size_t set_count,
                      const uint32_t *remove, size_t remove_count, uint32_t *seq, mkc_error *err)
{
	if (!st || (set_count && !set) || (remove_count && !remove))
		return mkc_fail(err, MKC_EINVAL, "update: NULL argument");
	for (size_t i = 0; i < set_count; i++) {
		if (set[i].vertex >= st->vertex_count)
			return mkc_fail(err, MKC_EINVAL, "update: set[%zu]: vertex %u out of range (model has %u vertices)",
			                i, set[i].vertex, st->vertex_count);
		for (int k = 0; k < 3; k++)
			if (!isfinite(set[i].position[k]))
				return mkc_fail(err, MKC_EINVAL, "update: set[%zu]: non-finite position", i);
	}
	for (size_t i = 0; i < remove_count; i++)
		if (remove[i] >= st->vertex_count)
			return mkc_fail(err, MKC_EINVAL, "update: remove[%zu]: vertex %u out of range", i, remove[i]);
	pthread_mutex_lock(&st->mu);
	if (st->state == MKC_STREAM_FAILED || st->state == MKC_STREAM_CLOSED || st->stop) {
		mkc_error why = st->why;
		pthread_mutex_unlock(&st->mu);
		return mkc_fail(err, MKC_ESTATE, "update: the stream has failed (%s)", why.message);
	}
	if (st->info.role == MKC_ROLE_VIEWER) {
		pthread_mutex_unlock(&st->mu);
		return mkc_fail(err, MKC_EFORBIDDEN, "update: this stream's token is the session's viewer token: "
		                "it can watch, not move handles (an editor or owner token can)");
	}
	for (size_t i = 0; i < set_count; i++) {
		uint32_t v = set[i].vertex;
		memcpy(st->hpos + 3 * (size_t)v, set[i].position, 3 * sizeof(float));
		st->hflags[v] |= H_OWNED;
		if (!(st->hflags[v] & H_PENDING)) {
			st->hflags[v] |= H_PENDING;
			st->pending[st->pending_count++] = v;
		}
	}
	for (size_t i = 0; i < remove_count; i++) {
		uint32_t v = remove[i];
		st->hflags[v] &= (uint8_t)~H_OWNED;
		if (!(st->hflags[v] & H_PENDING)) {
			st->hflags[v] |= H_PENDING;
			st->pending[st->pending_count++] = v;
		}
	}
	uint32_t s = ++st->seq_last;
	pthread_mutex_unlock(&st->mu);
	wake(st);
	if (seq)
		*seq = s;
	return MKC_OK;
}

int mkc_stream_poll(mkc_stream *st, float *positions, uint32_t vertex_count, mkc_frame_info *info, int timeout_ms)
{
	if (!st || !positions)
		return MKC_EINVAL;
	if (vertex_count != st->vertex_count)
		return MKC_ESIZE;
	struct timespec until;
	clock_gettime(CLOCK_MONOTONIC, &until);
	if (timeout_ms > 0) {
		until.tv_sec += timeout_ms / 1000;
		until.tv_nsec += (long)(timeout_ms % 1000) * 1000000L;
		if (until.tv_nsec >= 1000000000L) {
			until.tv_sec++;
			until.tv_nsec -= 1000000000L;
		}
	}
	pthread_mutex_lock(&st->mu);
	while (st->frames == st->frames_polled && timeout_ms != 0 &&
	       st->state != MKC_STREAM_FAILED && st->state != MKC_STREAM_CLOSED) {
		if (timeout_ms < 0)
			pthread_cond_wait(&st->cond, &st->mu);
		else if (pthread_cond_timedwait(&st->cond, &st->mu, &until) == ETIMEDOUT)
			break;
	}
	int got = st->frames != st->frames_polled;
	if (got) {
		memcpy(positions, st->latest, 12 * (size_t)vertex_count);
		if (info)
			*info = st->latest_info;
		st->frames_polled = st->frames;
	}
	pthread_mutex_unlock(&st->mu);
	return got;
}

int mkc_stream_server_error(mkc_stream *st, mkc_error *out, uint32_t *seq)
{
	if (!st)
		return 0;
	pthread_mutex_lock(&st->mu);
	int got = st->server_error_new;
	if (got) {
		if (out)
			*out = st->server_error;
		if (seq)
			*seq = st->server_error_seq;
		st->server_error_new = 0;
	}
	pthread_mutex_unlock(&st->mu);
	return got;
}

int mkc_stream_info_get(mkc_stream *st, mkc_stream_info *out)
{
	if (!st || !out)
		return MKC_EINVAL;
	pthread_mutex_lock(&st->mu);
	*out = st->info;
	pthread_mutex_unlock(&st->mu);
	return MKC_OK;
}

mkc_stream_state mkc_stream_state_get(mkc_stream *st, mkc_error *why, unsigned *reconnects)
{
	pthread_mutex_lock(&st->mu);
	mkc_stream_state s = st->state;
	if (why)
		*why = st->why;
	if (reconnects)
		*reconnects = st->reconnects;
	pthread_mutex_unlock(&st->mu);
	return s;
}

void mkc_stream_close(mkc_stream *st)
{
	if (!st)
		return;
	pthread_mutex_lock(&st->mu);
	st->stop = 1;
	/* A reconnection attempt may be waiting for a silent server for up to
	 * the timeout: cut it short (an open stream instead wakes through the
	 * eventfd and closes cleanly with a close frame). */
	if (st->thread_started && st->state != MKC_STREAM_OPEN && st->fd >= 0)
		shutdown(st->fd, SHUT_RDWR);
	pthread_mutex_unlock(&st->mu);
	wake(st);
	if (st->thread_started)
		pthread_join(st->thread, NULL);
	stream_free(st);
}
