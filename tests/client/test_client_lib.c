/*
 * test_client_lib.c - the client library against a real meshikd (started
 * by tests/integration/test_client.sh, which builds this program and
 * passes the daemon's URL). Every public call, errors included, with
 * outcomes checked against what the server itself reports:
 *   - server down (connection refused), unknown model / session, wrong
 *     token, rejected models (invalid_mesh, mismatch) and handles
 *     (invalid_handles) surface the server's code and message;
 *   - the synchronous pose equals GET /v1/sessions/{id}/mesh bit for bit,
 *     and holds the handles (hard constraints) to float32 rounding;
 *   - streaming: updates answered by seq, quant16 within its error bound
 *     (over the session box the welcome announces, "quant_box"),
 *     and a dropped and restored connection (an in-process TCP proxy that
 *     cuts every connection, then refuses new ones for a while): the stream
 *     reports RECONNECTING then OPEN, resends its handle state, delivers an
 *     edit made while disconnected, and positions resume; a deleted session
 *     makes it FAILED.
 * Each wait is bounded; the whole program is run under `timeout`.
 *
 *   test_client_lib URL TMPDIR
 */
#include "check.h"
#include "meshik_client.h"

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#include <cjson/cJSON.h>

static const char *url, *tmpdir;

static double now_s(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

/* ------------------------------------------------------------------------ */
/* A TCP proxy that can cut its connections and refuse new ones.            */
/* ------------------------------------------------------------------------ */

#define PROXY_MAX 32
struct proxy {
	int lfd, port, target_port, wake[2];
	pthread_t th;
	pthread_mutex_t mu;
	int refuse, drop, stop, hole; /* hole: accept and read, forward nothing */
	int a[PROXY_MAX], b[PROXY_MAX]; /* client side, server side; -1 unused */
	int accepted;
};

static int listen_loopback(int *port)
{
	struct sockaddr_in sa = { .sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK) };
	socklen_t sl = sizeof sa;
	int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0), one = 1;
	setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
	if (fd < 0 || bind(fd, (struct sockaddr *)&sa, sizeof sa) || listen(fd, 16) ||
	    getsockname(fd, (struct sockaddr *)&sa, &sl))
		return -1;
	*port = ntohs(sa.sin_port);
	return fd;
}

static void proxy_close_pair(struct proxy *p, int i)
{
	if (p->a[i] >= 0) {
		shutdown(p->a[i], SHUT_RDWR);
		close(p->a[i]);
	}
	if (p->b[i] >= 0) {
		shutdown(p->b[i], SHUT_RDWR);
		close(p->b[i]);
	}
	p->a[i] = p->b[i] = -1;
}

static void *proxy_main(void *arg)
{
	struct proxy *p = arg;
	for (;;) {
		struct pollfd fds[2 + 2 * PROXY_MAX];
		int idx[2 + 2 * PROXY_MAX], n = 0;
		fds[n].fd = p->lfd; fds[n].events = POLLIN; idx[n++] = -1;
		fds[n].fd = p->wake[0]; fds[n].events = POLLIN; idx[n++] = -2;
		for (int i = 0; i < PROXY_MAX; i++)
			if (p->a[i] >= 0) {
				fds[n].fd = p->a[i]; fds[n].events = POLLIN; idx[n++] = i;
				fds[n].fd = p->b[i]; fds[n].events = POLLIN; idx[n++] = i;
			}
		poll(fds, (nfds_t)n, 1000);
		pthread_mutex_lock(&p->mu);
		int stop = p->stop, drop = p->drop, refuse = p->refuse, hole = p->hole;
		p->drop = 0;
		pthread_mutex_unlock(&p->mu);
		if (fds[1].revents) {
			char junk[16];
			ssize_t r = read(p->wake[0], junk, sizeof junk);
			(void)r;
		}
		if (stop || drop)
			for (int i = 0; i < PROXY_MAX; i++)
				proxy_close_pair(p, i);
		if (stop)
			return NULL;
		if (drop)
			continue;
		if (fds[0].revents & POLLIN) {
			int c = accept4(p->lfd, NULL, NULL, SOCK_CLOEXEC);
			if (c >= 0) {
				int slot = -1;
				for (int i = 0; i < PROXY_MAX && slot < 0; i++)
					if (p->a[i] < 0)
						slot = i;
				struct sockaddr_in sa = { .sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK),
				                          .sin_port = htons((uint16_t)p->target_port) };
				int s = refuse || slot < 0 ? -1 : socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
				if (s >= 0 && connect(s, (struct sockaddr *)&sa, sizeof sa) == 0) {
					p->a[slot] = c;
					p->b[slot] = s;
					p->accepted++;
				} else {
					if (s >= 0)
						close(s);
					close(c);
				}
			}
		}
		for (int k = 2; k < n; k++) {
			int i = idx[k];
			if (i < 0 || p->a[i] < 0 || !(fds[k].revents & (POLLIN | POLLHUP | POLLERR)))
				continue;
			int from = fds[k].fd, to = from == p->a[i] ? p->b[i] : p->a[i];
			char buf[65536];
			ssize_t r = read(from, buf, sizeof buf);
			if (r <= 0) {
				proxy_close_pair(p, i);
				continue;
			}
			if (hole)
				continue;
			for (ssize_t off = 0; off < r;) {
				ssize_t w = write(to, buf + off, (size_t)(r - off));
				if (w <= 0) {
					proxy_close_pair(p, i);
					break;
				}
				off += w;
			}
		}
	}
}

static int proxy_start(struct proxy *p, int target_port)
{
	memset(p, 0, sizeof *p);
	for (int i = 0; i < PROXY_MAX; i++)
		p->a[i] = p->b[i] = -1;
	p->target_port = target_port;
	pthread_mutex_init(&p->mu, NULL);
	if (pipe(p->wake))
		return -1;
	p->lfd = listen_loopback(&p->port);
	if (p->lfd < 0)
		return -1;
	return pthread_create(&p->th, NULL, proxy_main, p);
}

static void proxy_ctl(struct proxy *p, int *field, int value)
{
	pthread_mutex_lock(&p->mu);
	*field = value;
	pthread_mutex_unlock(&p->mu);
	ssize_t w = write(p->wake[1], "x", 1);
	(void)w;
}

static void proxy_stop(struct proxy *p)
{
	proxy_ctl(p, &p->stop, 1);
	pthread_join(p->th, NULL);
	close(p->lfd);
	close(p->wake[0]);
	close(p->wake[1]);
}

/* ------------------------------------------------------------------------ */
/* Helpers                                                                  */
/* ------------------------------------------------------------------------ */

static float max_abs_diff(const float *a, const float *b, size_t n)
{
	float m = 0;
	for (size_t i = 0; i < n; i++) {
		float d = fabsf(a[i] - b[i]);
		if (!(d <= m))
			m = isnan(d) ? INFINITY : d;
	}
	return m;
}

static int write_obj(const char *path, const float *p, uint32_t nv, const uint32_t *t, uint32_t nt)
{
	FILE *f = fopen(path, "w");
	if (!f)
		return -1;
	for (uint32_t i = 0; i < nv; i++)
		fprintf(f, "v %.9g %.9g %.9g\n", (double)p[3 * i], (double)p[3 * i + 1], (double)p[3 * i + 2]);
	for (uint32_t i = 0; i < nt; i++)
		fprintf(f, "f %u %u %u\n", t[3 * i] + 1, t[3 * i + 1] + 1, t[3 * i + 2] + 1);
	return fclose(f);
}

/* PROTOCOL.md's Draco bound for points p at `bits`: R / (2^bits - 1) / 2 +
 * 4 FLT_EPSILON (max|x| + R), R the largest extent of p's box. */
static float draco_bound(const float *p, uint32_t n, int bits)
{
	float lo[3] = { INFINITY, INFINITY, INFINITY }, hi[3] = { -INFINITY, -INFINITY, -INFINITY }, amax = 0, r = 0;
	for (uint32_t i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			lo[k] = fminf(lo[k], p[3 * i + k]);
			hi[k] = fmaxf(hi[k], p[3 * i + k]);
			amax = fmaxf(amax, fabsf(p[3 * i + k]));
		}
	for (int k = 0; k < 3; k++)
		r = fmaxf(r, hi[k] - lo[k]);
	return r / (float)((1u << bits) - 1) / 2 + 4 * 1.1920929e-7f * (amax + r);
}

/* Stream observer: state changes and frames, written by the stream thread. */
struct observer {
	pthread_mutex_t mu;
	int states[64];
	int nstates;
	long frames, welcomes;
	uint32_t last_seq;
};

static void obs_state(void *user, mkc_stream_state s, const mkc_error *why)
{
	struct observer *o = user;
	(void)why;
	pthread_mutex_lock(&o->mu);
	if (o->nstates < 64)
		o->states[o->nstates++] = (int)s;
	pthread_mutex_unlock(&o->mu);
}

static void obs_positions(void *user, const float *p, uint32_t n, const mkc_frame_info *fi)
{
	struct observer *o = user;
	(void)p;
	(void)n;
	pthread_mutex_lock(&o->mu);
	o->frames++;
	o->welcomes += fi->welcome;
	o->last_seq = fi->seq;
	pthread_mutex_unlock(&o->mu);
}

static long obs_get(struct observer *o, const long *field)
{
	pthread_mutex_lock(&o->mu);
	long v = *field;
	pthread_mutex_unlock(&o->mu);
	return v;
}

static int saw_state(struct observer *o, int s)
{
	pthread_mutex_lock(&o->mu);
	int found = 0;
	for (int i = 0; i < o->nstates; i++)
		found |= o->states[i] == s;
	pthread_mutex_unlock(&o->mu);
	return found;
}

/* Polls until a non-welcome frame with seq >= want arrives, or timeout. */
static int wait_seq(mkc_stream *st, float *pos, uint32_t nv, uint32_t want, mkc_frame_info *fi, double timeout)
{
	double t0 = now_s();
	memset(fi, 0, sizeof *fi);
	while (now_s() - t0 < timeout) {
		if (mkc_stream_poll(st, pos, nv, fi, 100) == 1 && !fi->welcome && fi->seq >= want)
			return 1;
	}
	return 0;
}

static int wait_state(mkc_stream *st, mkc_stream_state want, double timeout)
{
	double t0 = now_s();
	while (now_s() - t0 < timeout) {
		if (mkc_stream_state_get(st, NULL, NULL) == want)
			return 1;
		usleep(10000);
	}
	return 0;
}

/* ------------------------------------------------------------------------ */

/* The welcome's "quant_box" (on_message callback of the quant16 stream). */
struct quant_box {
	int found;
	double min[3], max[3];
};
static struct quant_box qbox;

static void welcome_quant_box(void *user, const char *json, size_t length)
{
	struct quant_box *q = user;
	cJSON *j = cJSON_ParseWithLength(json, length);
	const cJSON *type = cJSON_GetObjectItemCaseSensitive(j, "type");
	const cJSON *box = cJSON_GetObjectItemCaseSensitive(j, "quant_box");
	const cJSON *lo = cJSON_GetObjectItemCaseSensitive(box, "min"), *hi = cJSON_GetObjectItemCaseSensitive(box, "max");
	if (cJSON_IsString(type) && !strcmp(type->valuestring, "welcome") && cJSON_GetArraySize(lo) == 3 &&
	    cJSON_GetArraySize(hi) == 3) {
		for (int k = 0; k < 3; k++) {
			q->min[k] = cJSON_GetArrayItem(lo, k)->valuedouble;
			q->max[k] = cJSON_GetArrayItem(hi, k)->valuedouble;
		}
		q->found = 1;
	}
	cJSON_Delete(j);
}

/* A client for URL u that trusts the CA of MESHIK_TEST_CA_FILE when the
 * environment names one (test_client.sh's TLS run). */
static mkc_client *client_new(const char *u, const char *token, mkc_error *e)
{
	mkc_client *c = mkc_client_new(u, token, e);
	if (c && mkc_client_set_tls(c, getenv("MESHIK_TEST_CA_FILE"), 0, e)) {
		mkc_client_free(c);
		return NULL;
	}
	return c;
}

int main(int argc, char **argv)
{
	if (argc < 3) {
		fprintf(stderr, "usage: test_client_lib URL TMPDIR\n");
		return 2;
	}
	url = argv[1];
	tmpdir = argv[2];
	mkc_error e;
	int rc;

	/* ---- server down ---- */
	{
		int port, fd = listen_loopback(&port);
		close(fd); /* nobody listens there now */
		char down[64];
		snprintf(down, sizeof down, "http://127.0.0.1:%d", port);
		mkc_client *d = client_new(down, NULL, &e);
		rc = mkc_health(d, &e);
		CHECK("lib_server_down_health", rc == MKC_ECONNECT && e.http_status == 0 && strstr(e.message, "refused"),
		      "rc %d (%s) %s", rc, mkc_status_name(rc), e.message);
		size_t n;
		rc = mkc_model_list(d, NULL, 0, &n, &e);
		CHECK("lib_server_down_list", rc == MKC_ECONNECT, "rc %d %s", rc, e.message);
		mkc_session ds = { .id = "s1", .token = "t", .vertex_count = 10 };
		mkc_stream *dst = mkc_stream_open(d, &ds, NULL, &e);
		CHECK("lib_server_down_stream", !dst && e.code == MKC_ECONNECT, "code %d %s", e.code, e.message);
		mkc_client_free(d);
	}

	mkc_client *c = client_new(url, NULL, &e);
	if (!c) {
		CHECK("lib_client_new", 0, "%s", e.message);
		return CHECK_DONE();
	}
	rc = mkc_health(c, &e);
	CHECK("lib_health", rc == MKC_OK, "rc %d %s", rc, e.message);

	/* ---- models ---- */
	size_t nmodels = 0;
	mkc_model_info models[16], demo;
	rc = mkc_model_list(c, models, 16, &nmodels, &e);
	int have_demo = 0;
	char demo_id[MKC_ID_MAX] = "";
	for (size_t i = 0; !rc && i < nmodels && i < 16; i++)
		if (!strcmp(models[i].id, "demo-bar") || !strcmp(models[i].name, "demo-bar")) {
			have_demo = 1;
			memcpy(demo_id, models[i].id, sizeof demo_id);
		}
	CHECK("lib_model_list", rc == MKC_OK && have_demo, "rc %d %s, %zu models, demo-bar %s", rc, e.message, nmodels,
	      have_demo ? "present" : "absent");
	rc = mkc_model_get(c, demo_id, &demo, &e);
	CHECK("lib_model_get", rc == MKC_OK && demo.vertex_count > 0 && demo.triangle_count > 0 && demo.example_count >= 1,
	      "rc %d %s", rc, e.message);
	if (rc) {
		mkc_client_free(c);
		return CHECK_DONE();
	}
	rc = mkc_model_get(c, "no-such-model", NULL, &e);
	CHECK("lib_model_get_unknown", rc == MKC_ENOTFOUND && e.http_status == 404 && !strcmp(e.server_code, "not_found") &&
	      e.message[0], "rc %d http %d code %s", rc, e.http_status, e.server_code);
	const uint32_t nv = demo.vertex_count, nt = demo.triangle_count;
	float *rest = malloc(12 * (size_t)nv), *pos = malloc(12 * (size_t)nv), *pos2 = malloc(12 * (size_t)nv);
	uint32_t *tri = malloc(12 * (size_t)nt);
	rc = mkc_model_mesh(c, demo_id, rest, nv, tri, nt, &e);
	int tri_ok = !rc;
	for (uint32_t i = 0; !rc && i < 3 * nt; i++)
		tri_ok &= tri[i] < nv;
	CHECK("lib_model_mesh", rc == MKC_OK && tri_ok, "rc %d %s", rc, e.message);
	rc = mkc_model_mesh(c, demo_id, rest, nv + 1, NULL, 0, &e);
	CHECK("lib_model_mesh_size", rc == MKC_ESIZE, "rc %d", rc);

	/* ---- uploads ---- */
	float *bent = malloc(12 * (size_t)nv);
	float lo = INFINITY, hi = -INFINITY;
	for (uint32_t i = 0; i < nv; i++) {
		lo = fminf(lo, rest[3 * i]);
		hi = fmaxf(hi, rest[3 * i]);
	}
	const float len = hi - lo;
	for (uint32_t i = 0; i < nv; i++) { /* a shear along y growing with x */
		float u = (rest[3 * i] - lo) / len;
		bent[3 * i] = rest[3 * i];
		bent[3 * i + 1] = rest[3 * i + 1] + 0.3f * len * u * u;
		bent[3 * i + 2] = rest[3 * i + 2];
	}
	const float *ex[2] = { rest, bent };
	mkc_model_info up;
	rc = mkc_model_upload_arrays(c, "arrays-bar", rest, nv, tri, nt, ex, 2, &up, &e);
	CHECK("lib_upload_arrays", rc == MKC_OK && up.vertex_count == nv && up.triangle_count == nt && up.example_count == 2 &&
	      !strcmp(up.name, "arrays-bar"), "rc %d %s (%u v, %u t, %u ex)", rc, e.message, up.vertex_count,
	      up.triangle_count, up.example_count);
	mkc_model_info got;
	rc = rc ? rc : mkc_model_get(c, up.id, &got, &e);
	CHECK("lib_upload_arrays_listed", rc == MKC_OK && got.vertex_count == nv, "rc %d %s", rc, e.message);
	if (!rc) {
		rc = mkc_model_delete(c, up.id, &e);
		int rc2 = mkc_model_get(c, up.id, NULL, &e);
		CHECK("lib_model_delete", rc == MKC_OK && rc2 == MKC_ENOTFOUND, "delete %d, get after %d", rc, rc2);
	}
	uint32_t save = tri[5];
	tri[5] = nv + 7; /* out of range */
	rc = mkc_model_upload_arrays(c, "broken", rest, nv, tri, nt, ex, 2, NULL, &e);
	tri[5] = save;
	CHECK("lib_upload_bad_index", rc == MKC_EBADMODEL && e.http_status == 422 && !strcmp(e.server_code, "invalid_mesh") &&
	      e.message[0], "rc %d http %d code '%s' msg '%s'", rc, e.http_status, e.server_code, e.message);
	float nanv[3] = { NAN, 0, 0 };
	rc = mkc_model_upload_arrays(c, "nan", nanv, 1, tri, 1, ex, 1, NULL, &e);
	CHECK("lib_upload_nan_local", rc == MKC_EINVAL, "rc %d", rc);

	char ref_obj[512], ex_obj[512], short_obj[512], junk_obj[512];
	snprintf(ref_obj, sizeof ref_obj, "%s/ref.obj", tmpdir);
	snprintf(ex_obj, sizeof ex_obj, "%s/bent.obj", tmpdir);
	snprintf(short_obj, sizeof short_obj, "%s/short.obj", tmpdir);
	snprintf(junk_obj, sizeof junk_obj, "%s/junk.obj", tmpdir);
	write_obj(ref_obj, rest, nv, tri, nt);
	write_obj(ex_obj, bent, nv, tri, nt);
	write_obj(short_obj, rest, nv - 1, tri, 1); /* fewer vertices: mismatch */
	FILE *jf = fopen(junk_obj, "w");
	fputs("v 1 2 3\nf 1 2 banana\n", jf);
	fclose(jf);
	const char *exs[2] = { ref_obj, ex_obj };
	rc = mkc_model_upload_files(c, "files-bar", ref_obj, exs, 2, &up, &e);
	CHECK("lib_upload_obj_files", rc == MKC_OK && up.vertex_count == nv && up.triangle_count == nt && up.example_count == 2,
	      "rc %d %s", rc, e.message);
	const char *exs_bad[1] = { short_obj };
	rc = mkc_model_upload_files(c, "mismatch", ref_obj, exs_bad, 1, NULL, &e);
	CHECK("lib_upload_mismatch", rc == MKC_EBADMODEL && e.http_status == 422 && !strcmp(e.server_code, "mismatch") &&
	      e.message[0], "rc %d http %d code '%s' msg '%s'", rc, e.http_status, e.server_code, e.message);
	rc = mkc_model_upload_files(c, "junk", junk_obj, NULL, 0, NULL, &e);
	CHECK("lib_upload_junk_obj", rc == MKC_EBADMODEL && e.http_status == 422 && !strcmp(e.server_code, "invalid_mesh") &&
	      e.message[0], "rc %d http %d code '%s' msg '%s'", rc, e.http_status, e.server_code, e.message);
	rc = mkc_model_upload_files(c, "missing", "/nonexistent/x.obj", NULL, 0, NULL, &e);
	CHECK("lib_upload_missing_file", rc == MKC_EIO && strstr(e.message, "/nonexistent/x.obj"), "rc %d %s", rc, e.message);

	/* Draco: encode the OBJs with draco_encoder when it is installed. */
	char drc_ref[600], drc_ex[600], cmd[4096];
	snprintf(drc_ref, sizeof drc_ref, "%s/ref.drc", tmpdir);
	snprintf(drc_ex, sizeof drc_ex, "%s/bent.drc", tmpdir);
	snprintf(cmd, sizeof cmd, "draco_encoder -i %s -o %s -qp 20 -cl 0 >/dev/null 2>&1 && "
	                          "draco_encoder -i %s -o %s -qp 20 -cl 0 >/dev/null 2>&1", ref_obj, drc_ref, ex_obj, drc_ex);
	int no_encoder = system("command -v draco_encoder >/dev/null 2>&1") != 0;
	int encoded = !no_encoder && system(cmd) == 0;
	if (!no_encoder) /* installed, it must work */
		CHECK("lib_draco_encoder_runs", encoded, "draco_encoder failed: %s", cmd);
	if (encoded) {
		const char *dex[2] = { drc_ref, drc_ex };
		rc = mkc_model_upload_files(c, "draco-bar", drc_ref, dex, 2, &up, &e);
		CHECK("lib_upload_draco_files", rc == MKC_OK && up.vertex_count == nv && up.triangle_count == nt &&
		      up.example_count == 2, "rc %d http %d %s: %s (%u vertices, want %u)", rc, e.http_status, e.server_code,
		      e.message, up.vertex_count, nv);
	} else if (no_encoder) {
		SKIP("lib_upload_draco_files", "draco_encoder is not installed (Debian package draco)");
	}

	/* Draco from arrays: sequential encoding keeps the vertex order */
	rc = mkc_model_upload_draco(c, "draco-arrays", rest, nv, tri, nt, ex, 2, 12, &up, &e);
	CHECK("lib_upload_draco_arrays", rc == MKC_OK && up.vertex_count == nv && up.triangle_count == nt &&
	      up.example_count == 2, "rc %d http %d %s: %s", rc, e.http_status, e.server_code, e.message);
	if (!rc) {
		uint32_t *tri2 = malloc(12 * (size_t)nt);
		rc = mkc_model_mesh(c, up.id, pos, nv, tri2, nt, &e);
		float bound = draco_bound(rest, nv, 12), d = max_abs_diff(pos, rest, 3 * (size_t)nv);
		CHECK("lib_upload_draco_arrays_bound", rc == MKC_OK && !memcmp(tri, tri2, 12 * (size_t)nt) && d <= bound &&
		      d > 0, "rc %d, max error %g, bound %g (12 bits)", rc, (double)d, (double)bound);
		free(tri2);
		mkc_model_delete(c, up.id, NULL);
	}
	rc = mkc_model_upload_draco(c, "x", rest, nv, tri, nt, ex, 2, 31, NULL, &e);
	CHECK("lib_upload_draco_bits", rc == MKC_EINVAL, "rc %d", rc);

	/* ---- sessions ---- */
	mkc_session s, j;
	rc = mkc_session_create(c, demo_id, MKC_MODE_NONLINEAR, &s, &e);
	CHECK("lib_session_create", rc == MKC_OK && s.id[0] && s.token[0] && s.vertex_count == nv &&
	      !strcmp(s.model, demo_id), "rc %d %s", rc, e.message);
	if (rc) {
		mkc_client_free(c);
		return CHECK_DONE();
	}
	rc = mkc_session_create(c, "no-such-model", MKC_MODE_LINEAR, &j, &e);
	CHECK("lib_session_create_unknown_model", rc == MKC_ENOTFOUND && !strcmp(e.server_code, "not_found"),
	      "rc %d %s %s", rc, e.server_code, e.message);
	rc = mkc_session_join(c, s.id, s.token, &j, &e);
	CHECK("lib_session_join", rc == MKC_OK && !strcmp(j.id, s.id) && j.vertex_count == nv && j.mode == MKC_MODE_NONLINEAR,
	      "rc %d %s", rc, e.message);
	rc = mkc_session_join(c, s.id, "wrong-token", &j, &e);
	CHECK("lib_session_join_wrong_token", rc == MKC_EUNAUTHORIZED && e.http_status == 401 &&
	      !strcmp(e.server_code, "unauthorized"), "rc %d http %d code %s", rc, e.http_status, e.server_code);
	rc = mkc_session_join(c, "s999999", s.token, &j, &e);
	CHECK("lib_session_join_unknown", rc == MKC_ENOTFOUND && e.http_status == 404 && !strcmp(e.server_code, "not_found"),
	      "rc %d http %d code %s", rc, e.http_status, e.server_code);

	/* ---- synchronous pose ---- */
	const uint32_t moved = nv - 1;
	mkc_handle h[2] = { { 0, { rest[0], rest[1], rest[2] } },
	                    { moved, { rest[3 * moved], rest[3 * moved + 1] + 0.25f * len, rest[3 * moved + 2] } } };
	mkc_pose_info pi;
	rc = mkc_session_pose(c, &s, h, 2, pos, nv, &pi, &e);
	float scale = len + 1;
	CHECK("lib_pose", rc == MKC_OK && pi.pose >= 1 && pi.weight_count == demo.example_count, "rc %d %s pose %llu", rc,
	      e.message, (unsigned long long)pi.pose);
	CHECK("lib_pose_holds_handles", rc == MKC_OK && max_abs_diff(pos, h[0].position, 3) <= 1e-5f * scale &&
	      max_abs_diff(pos + 3 * moved, h[1].position, 3) <= 1e-5f * scale, "pinned off by %g, moved off by %g",
	      (double)max_abs_diff(pos, h[0].position, 3), (double)max_abs_diff(pos + 3 * moved, h[1].position, 3));
	CHECK("lib_pose_deforms", rc == MKC_OK && max_abs_diff(pos, rest, 3 * (size_t)nv) > 0.01f * len, "mesh did not move");
	mkc_pose_info mi;
	rc = mkc_session_mesh(c, &s, pos2, nv, &mi, &e);
	CHECK("lib_pose_equals_mesh", rc == MKC_OK && mi.pose == pi.pose && !memcmp(pos, pos2, 12 * (size_t)nv),
	      "rc %d pose %llu vs %llu, max diff %g", rc, (unsigned long long)mi.pose, (unsigned long long)pi.pose,
	      (double)max_abs_diff(pos, pos2, 3 * (size_t)nv));
	mkc_handle badh = { nv + 100, { 0, 0, 0 } };
	rc = mkc_session_pose(c, &s, &badh, 1, pos2, nv, NULL, &e);
	CHECK("lib_pose_bad_handles", rc == MKC_EBADHANDLES && e.http_status == 422 && !strcmp(e.server_code, "invalid_handles") &&
	      e.message[0], "rc %d http %d code %s", rc, e.http_status, e.server_code);
	rc = mkc_session_mesh(c, &s, pos2, nv, &mi, &e);
	CHECK("lib_pose_bad_handles_keeps_session", rc == MKC_OK && mi.pose == pi.pose && !memcmp(pos, pos2, 12 * (size_t)nv),
	      "rc %d pose %llu vs %llu", rc, (unsigned long long)mi.pose, (unsigned long long)pi.pose);
	mkc_session wrong = s;
	snprintf(wrong.token, sizeof wrong.token, "not-the-token");
	rc = mkc_session_pose(c, &wrong, h, 2, pos2, nv, NULL, &e);
	CHECK("lib_pose_wrong_token", rc == MKC_EUNAUTHORIZED && e.http_status == 401, "rc %d http %d", rc, e.http_status);
	rc = mkc_session_pose(c, &s, h, 2, pos2, nv - 1, NULL, &e);
	CHECK("lib_pose_size", rc == MKC_ESIZE, "rc %d", rc);

	/* ---- streaming, direct ---- */
	mkc_stream *st = mkc_stream_open(c, &wrong, NULL, &e);
	CHECK("lib_stream_wrong_token", !st && e.code == MKC_EUNAUTHORIZED && e.http_status == 401, "code %d http %d %s",
	      e.code, e.http_status, e.message);
	mkc_session nosuch = s;
	snprintf(nosuch.id, sizeof nosuch.id, "s999999");
	st = mkc_stream_open(c, &nosuch, NULL, &e);
	CHECK("lib_stream_unknown_session", !st && e.code == MKC_ENOTFOUND && e.http_status == 404, "code %d http %d %s",
	      e.code, e.http_status, e.message);

	struct observer ob;
	memset(&ob, 0, sizeof ob);
	pthread_mutex_init(&ob.mu, NULL);
	mkc_stream_options o;
	mkc_stream_options_default(&o);
	o.name = "lib-test";
	o.on_state = obs_state;
	o.on_positions = obs_positions;
	o.user = &ob;
	st = mkc_stream_open(c, &s, &o, &e);
	mkc_frame_info fi;
	int r = st ? mkc_stream_poll(st, pos2, nv, &fi, 0) : -1;
	CHECK("lib_stream_welcome", st && r == 1 && fi.welcome && fi.pose == pi.pose && !memcmp(pos, pos2, 12 * (size_t)nv),
	      "open %s, poll %d, welcome %d, pose %llu vs %llu", st ? "ok" : e.message, r, fi.welcome,
	      (unsigned long long)fi.pose, (unsigned long long)pi.pose);
	if (st) {
		mkc_handle mv = { moved, { h[1].position[0], h[1].position[1], h[1].position[2] + 0.2f * len } };
		uint32_t seq = 0;
		rc = mkc_stream_update(st, &mv, 1, NULL, 0, &seq, &e);
		int ok = !rc && wait_seq(st, pos2, nv, seq, &fi, 10);
		CHECK("lib_stream_update_answered", ok && fi.seq == seq && fi.pose > pi.pose &&
		      max_abs_diff(pos2 + 3 * moved, mv.position, 3) <= 1e-5f * scale, "rc %d answered %d seq %u/%u, off %g",
		      rc, ok, fi.seq, seq, (double)max_abs_diff(pos2 + 3 * moved, mv.position, 3));
		rc = mkc_session_mesh(c, &s, pos, nv, &mi, &e);
		CHECK("lib_stream_equals_mesh", rc == MKC_OK && mi.pose == fi.pose && !memcmp(pos, pos2, 12 * (size_t)nv),
		      "pose %llu vs %llu, diff %g", (unsigned long long)mi.pose, (unsigned long long)fi.pose,
		      (double)max_abs_diff(pos, pos2, 3 * (size_t)nv));
		mkc_handle outside = { nv, { 0, 0, 0 } };
		rc = mkc_stream_update(st, &outside, 1, NULL, 0, NULL, &e);
		CHECK("lib_stream_update_range", rc == MKC_EINVAL, "rc %d", rc);
		CHECK("lib_stream_poll_size", mkc_stream_poll(st, pos2, nv + 1, NULL, 0) == MKC_ESIZE, "accepted");
		mkc_stream_close(st);
	}

	/* a shared session: a second client (joined by id and token) sees the
	 * first one's drag, with seq 0 (none of its own updates included) */
	{
		mkc_client *c2 = client_new(url, s.token, &e);
		mkc_session s2;
		rc = c2 ? mkc_session_join(c2, s.id, NULL, &s2, &e) : e.code;
		mkc_stream *a = rc ? NULL : mkc_stream_open(c, &s, NULL, &e);
		mkc_stream *b = a ? mkc_stream_open(c2, &s2, NULL, &e) : NULL;
		if (a && b) {
			mkc_stream_poll(b, pos2, nv, &fi, 0); /* b's welcome */
			mkc_handle mv = { moved, { h[1].position[0] + 0.05f * len, h[1].position[1], h[1].position[2] } };
			uint32_t seq = 0;
			mkc_stream_update(a, &mv, 1, NULL, 0, &seq, &e);
			double t0 = now_s();
			int seen = 0;
			while (!seen && now_s() - t0 < 10)
				seen = mkc_stream_poll(b, pos2, nv, &fi, 100) == 1 && !fi.welcome &&
				       max_abs_diff(pos2 + 3 * moved, mv.position, 3) <= 1e-5f * scale;
			CHECK("lib_stream_shared_session", seen && fi.seq == 0, "second client saw the drag: %d, seq %u", seen,
			      fi.seq);
		} else {
			CHECK("lib_stream_shared_session", 0, "join/open: %s", e.message);
		}
		mkc_stream_close(b);
		mkc_stream_close(a);
		mkc_client_free(c2);
		rc = mkc_session_mesh(c, &s, pos, nv, &mi, &e); /* the pose for the checks below */
	}

	/* quant16 stays within its error bound of the float32 pose */
	mkc_stream_options_default(&o);
	o.format = MKC_FORMAT_QUANT16;
	o.on_message = welcome_quant_box;
	o.user = &qbox;
	st = mkc_stream_open(c, &s, &o, &e);
	r = st ? mkc_stream_poll(st, pos2, nv, &fi, 0) : -1;
	if (st && r == 1) {
		rc = mkc_session_mesh(c, &s, pos, nv, &mi, &e);
		float bmin[3] = { INFINITY, INFINITY, INFINITY }, bmax[3] = { -INFINITY, -INFINITY, -INFINITY };
		for (uint32_t i = 0; i < nv; i++)
			for (int k = 0; k < 3; k++) {
				bmin[k] = fminf(bmin[k], pos[3 * i + k]);
				bmax[k] = fmaxf(bmax[k], pos[3 * i + k]);
			}
		/* a pose inside the session box is quantized over it (the
		 * daemon sends it without a box); otherwise over its own box */
		int inside = qbox.found;
		for (int k = 0; k < 3; k++)
			inside = inside && qbox.min[k] < bmin[k] && bmax[k] < qbox.max[k];
		CHECK("lib_stream_quant16_session_box", inside, "quant_box %s in the welcome, pose inside: %d",
		      qbox.found ? "announced" : "not", inside);
		if (inside)
			for (int k = 0; k < 3; k++) {
				bmin[k] = (float)qbox.min[k];
				bmax[k] = (float)qbox.max[k];
			}
		float worst = 0;
		for (uint32_t i = 0; i < nv; i++)
			for (int k = 0; k < 3; k++) {
				/* half a step, plus float32 rounding of the decode */
				float bound = (bmax[k] - bmin[k]) / 131070.0f * 1.01f + 4e-7f * scale;
				float d = fabsf(pos[3 * i + k] - pos2[3 * i + k]) / bound;
				if (!(d <= worst))
					worst = d;
			}
		CHECK("lib_stream_quant16_bound", rc == MKC_OK && mi.pose == fi.pose && worst <= 1.0f,
		      "worst error %.3f of the bound (pose %llu vs %llu)", (double)worst, (unsigned long long)mi.pose,
		      (unsigned long long)fi.pose);
	} else {
		CHECK("lib_stream_quant16_bound", 0, "open %s poll %d", st ? "ok" : e.message, r);
	}
	mkc_stream_close(st);

	/* draco frames stay within the Draco bound of the float32 pose */
	mkc_stream_options_default(&o);
	o.format = MKC_FORMAT_DRACO;
	o.draco_bits = 16;
	st = mkc_stream_open(c, &s, &o, &e);
	r = st ? mkc_stream_poll(st, pos2, nv, &fi, 0) : -1;
	if (st && r == 1) {
		rc = mkc_session_mesh(c, &s, pos, nv, &mi, &e);
		float bound = draco_bound(pos, nv, 16), d = max_abs_diff(pos, pos2, 3 * (size_t)nv);
		CHECK("lib_stream_draco_bound", rc == MKC_OK && mi.pose == fi.pose && d <= 1.01f * bound,
		      "max error %g, bound %g (16 bits), pose %llu vs %llu", (double)d, (double)bound,
		      (unsigned long long)mi.pose, (unsigned long long)fi.pose);
		mkc_handle mv = { moved, { h[1].position[0], h[1].position[1], h[1].position[2] - 0.1f * len } };
		uint32_t seq = 0;
		mkc_stream_update(st, &mv, 1, NULL, 0, &seq, &e);
		int ok = wait_seq(st, pos2, nv, seq, &fi, 10);
		CHECK("lib_stream_draco_update", ok && max_abs_diff(pos2 + 3 * moved, mv.position, 3) <= 1e-5f * scale + bound,
		      "answered %d, off %g", ok, (double)max_abs_diff(pos2 + 3 * moved, mv.position, 3));
	} else {
		CHECK("lib_stream_draco_bound", 0, "open %s poll %d", st ? "ok" : e.message, r);
	}
	mkc_stream_close(st);

	/* a rejected stream update: two disjoint bars, a handle on one only */
	{
		float *two = malloc(24 * (size_t)nv), *two_bent = malloc(24 * (size_t)nv);
		uint32_t *tri2 = malloc(24 * (size_t)nt);
		for (uint32_t i = 0; i < 3 * nv; i++) {
			two[i] = rest[i];
			two[3 * nv + i] = rest[i] + (i % 3 == 2 ? 2 * len : 0);
			two_bent[i] = bent[i];
			two_bent[3 * nv + i] = bent[i] + (i % 3 == 2 ? 2 * len : 0);
		}
		for (uint32_t i = 0; i < 3 * nt; i++) {
			tri2[i] = tri[i];
			tri2[3 * nt + i] = tri[i] + nv;
		}
		const float *ex2[2] = { two, two_bent };
		mkc_session s2;
		rc = mkc_model_upload_arrays(c, "two-bars", two, 2 * nv, tri2, 2 * nt, ex2, 2, &up, &e);
		CHECK("lib_upload_two_components", rc == MKC_OK && up.component_count == 2, "rc %d %s, %u components", rc,
		      e.message, up.component_count);
		if (!rc && !(rc = mkc_session_create(c, up.id, MKC_MODE_NONLINEAR, &s2, &e))) {
			mkc_stream *st2 = mkc_stream_open(c, &s2, NULL, &e);
			mkc_handle one = { 0, { rest[0], rest[1] + 0.1f, rest[2] } };
			uint32_t seq = 0, eseq = 0;
			int got = 0;
			if (st2 && !mkc_stream_update(st2, &one, 1, NULL, 0, &seq, &e)) {
				double t0 = now_s();
				while (!(got = mkc_stream_server_error(st2, &e, &eseq)) && now_s() - t0 < 10)
					usleep(10000);
			}
			CHECK("lib_stream_server_error", got && eseq == seq && e.code == MKC_EBADHANDLES &&
			      !strcmp(e.server_code, "invalid_handles") && e.message[0], "got %d seq %u/%u code %d %s: %s", got,
			      eseq, seq, e.code, e.server_code, e.message);
			CHECK("lib_stream_server_error_once", st2 && !mkc_stream_server_error(st2, &e, NULL), "reported twice");
			mkc_stream_close(st2);
		}
		mkc_model_delete(c, up.id, NULL);
		free(two);
		free(two_bent);
		free(tri2);
	}

	/* ---- TLS (test_client.sh's second run): a certificate from another CA
	 * is refused by requests and by streams alike, MKC_ETLS; insecure
	 * accepts it for both ---- */
	if (getenv("MESHIK_TEST_OTHER_CA_FILE") && !strncmp(url, "https:", 6)) {
		mkc_client *oc = mkc_client_new(url, NULL, &e);
		mkc_client_set_tls(oc, getenv("MESHIK_TEST_OTHER_CA_FILE"), 0, &e);
		rc = mkc_health(oc, &e);
		CHECK("lib_tls_other_ca_request", rc == MKC_ETLS && strstr(e.message, "certificate"), "rc %d %s", rc, e.message);
		mkc_stream *ts = mkc_stream_open(oc, &s, NULL, &e);
		CHECK("lib_tls_other_ca_stream", !ts && e.code == MKC_ETLS && strstr(e.message, "certificate"), "code %d %s",
		      e.code, e.message);
		mkc_stream_close(ts);
		mkc_client_set_tls(oc, getenv("MESHIK_TEST_OTHER_CA_FILE"), 1, &e);
		rc = mkc_health(oc, &e);
		ts = mkc_stream_open(oc, &s, NULL, &e);
		CHECK("lib_tls_insecure_accepts", rc == MKC_OK && ts, "health %d, stream %s", rc, ts ? "open" : e.message);
		mkc_stream_close(ts);
		mkc_client_free(oc);
	}

	/* ---- streaming through a proxy that drops and refuses ---- */
	int dport = 0;
	sscanf(strrchr(url, ':') + 1, "%d", &dport);
	struct proxy px;
	if (proxy_start(&px, dport)) {
		CHECK("lib_proxy", 0, "cannot start the proxy");
		return CHECK_DONE();
	}
	char purl[64];
	snprintf(purl, sizeof purl, "%s://127.0.0.1:%d", strncmp(url, "https:", 6) ? "http" : "https", px.port);
	mkc_client *pc = client_new(purl, NULL, &e);
	mkc_client_set_timeout(pc, 2000);
	memset(&ob, 0, sizeof ob);
	pthread_mutex_init(&ob.mu, NULL);
	mkc_stream_options_default(&o);
	o.on_state = obs_state;
	o.on_positions = obs_positions;
	o.user = &ob;
	o.backoff_min_ms = 20;
	o.backoff_max_ms = 200;
	st = mkc_stream_open(pc, &s, &o, &e);
	CHECK("lib_proxy_stream_open", st != NULL, "%s", e.message);
	if (st) {
		mkc_stream_poll(st, pos2, nv, &fi, 0);
		mkc_handle mv = { moved, { h[1].position[0], h[1].position[1] - 0.1f * len, h[1].position[2] } };
		uint32_t seq1 = 0, seq2 = 0;
		mkc_stream_update(st, &mv, 1, NULL, 0, &seq1, &e);
		int ok = wait_seq(st, pos2, nv, seq1, &fi, 10);
		CHECK("lib_proxy_stream_answered", ok && fi.seq == seq1, "answered %d seq %u/%u", ok, fi.seq, seq1);

		/* cut the connection: RECONNECTING, then OPEN; the handle state is resent */
		long frames_before = obs_get(&ob, &ob.frames);
		proxy_ctl(&px, &px.drop, 1);
		double t0 = now_s();
		unsigned rec = 0;
		while (now_s() - t0 < 10 && (mkc_stream_state_get(st, NULL, &rec), rec < 1))
			usleep(10000);
		CHECK("lib_proxy_drop_reported", saw_state(&ob, MKC_STREAM_RECONNECTING) && saw_state(&ob, MKC_STREAM_OPEN) &&
		      rec == 1, "states seen: reconnecting %d open %d, reconnects %u", saw_state(&ob, MKC_STREAM_RECONNECTING),
		      saw_state(&ob, MKC_STREAM_OPEN), rec);
		ok = wait_seq(st, pos2, nv, seq1, &fi, 10);
		long welcomes = obs_get(&ob, &ob.welcomes), frames_after = obs_get(&ob, &ob.frames);
		CHECK("lib_proxy_state_resent", ok && fi.seq == seq1 && welcomes >= 2 && frames_after > frames_before &&
		      max_abs_diff(pos2 + 3 * moved, mv.position, 3) <= 1e-5f * scale,
		      "resend answered %d (seq %u/%u), welcomes %ld", ok, fi.seq, seq1, welcomes);

		/* an outage: drop and refuse; edits made meanwhile arrive afterwards */
		proxy_ctl(&px, &px.refuse, 1);
		proxy_ctl(&px, &px.drop, 1);
		t0 = now_s();
		while (now_s() - t0 < 5 && mkc_stream_state_get(st, NULL, NULL) != MKC_STREAM_RECONNECTING)
			usleep(5000);
		mkc_stream_state sd = mkc_stream_state_get(st, &e, NULL);
		CHECK("lib_proxy_outage_reported", sd == MKC_STREAM_RECONNECTING && e.code != MKC_OK, "state %d why %d %s",
		      (int)sd, e.code, e.message);
		mv.position[2] += 0.15f * len;
		rc = mkc_stream_update(st, &mv, 1, NULL, 0, &seq2, &e);
		CHECK("lib_proxy_update_while_down", rc == MKC_OK && seq2 > seq1, "rc %d %s", rc, e.message);
		usleep(300000); /* a few refused attempts */
		proxy_ctl(&px, &px.refuse, 0);
		ok = wait_seq(st, pos2, nv, seq2, &fi, 10);
		mkc_stream_state_get(st, NULL, &rec);
		CHECK("lib_proxy_positions_resume", ok && fi.seq == seq2 && rec == 2 &&
		      max_abs_diff(pos2 + 3 * moved, mv.position, 3) <= 1e-5f * scale,
		      "answered %d seq %u/%u reconnects %u off %g", ok, fi.seq, seq2, rec,
		      (double)max_abs_diff(pos2 + 3 * moved, mv.position, 3));
		rc = mkc_session_mesh(c, &s, pos, nv, &mi, &e);
		CHECK("lib_proxy_resumed_equals_mesh", rc == MKC_OK && !memcmp(pos, pos2, 12 * (size_t)nv),
		      "diff %g", (double)max_abs_diff(pos, pos2, 3 * (size_t)nv));

		/* a handle of ours that another client removes is not resurrected by
		 * the resend after a reconnection */
		{
			mkc_stream *b = mkc_stream_open(c, &s, NULL, &e);
			uint32_t xv = nv / 2, sa = 0, sb = 0;
			mkc_handle x = { xv, { rest[3 * xv], rest[3 * xv + 1] + 0.05f * len, rest[3 * xv + 2] } };
			int ok = b && !mkc_stream_update(st, &x, 1, NULL, 0, &sa, &e) && wait_seq(st, pos2, nv, sa, &fi, 10);
			ok = ok && !mkc_stream_update(b, NULL, 0, &xv, 1, &sb, &e) && wait_seq(b, pos, nv, sb, &fi, 10);
			uint64_t removed_pose = fi.pose;
			double tw = now_s();
			while (ok && now_s() - tw < 10 && !(mkc_stream_poll(st, pos2, nv, &fi, 100) == 1 && fi.pose >= removed_pose)) {
			}
			unsigned r0 = 0, r1 = 0;
			mkc_stream_state_get(st, NULL, &r0);
			proxy_ctl(&px, &px.drop, 1);
			tw = now_s();
			while (now_s() - tw < 10 && (mkc_stream_state_get(st, NULL, &r1), r1 <= r0))
				usleep(10000);
			int resent = r1 > r0 && wait_seq(st, pos2, nv, sa, &fi, 10);
			mkc_handle hs[16];
			size_t nh = 0;
			int has_x = 0, has_moved = 0;
			rc = mkc_session_handles(c, &s, hs, 16, &nh, &e);
			for (size_t k = 0; !rc && k < nh && k < 16; k++) {
				has_x |= hs[k].vertex == xv;
				has_moved |= hs[k].vertex == moved &&
				             max_abs_diff(hs[k].position, mv.position, 3) <= 1e-6f * scale;
			}
			CHECK("lib_stream_no_resurrection", ok && resent && !rc && !has_x && has_moved,
			      "steps %d, resent %d, handles rc %d (%zu): removed one present %d, ours present %d", ok, resent,
			      rc, nh, has_x, has_moved);
			mkc_stream_close(b);
		}

		/* a dead link (nothing comes back, nothing is closed): the ping goes
		 * unanswered and the stream reconnects; closing during a
		 * reconnection attempt to a silent server is prompt */
		mkc_stream_options_default(&o);
		o.ping_interval_ms = 200;
		o.pong_timeout_ms = 300;
		o.backoff_min_ms = 20;
		mkc_stream *dl = mkc_stream_open(pc, &s, &o, &e);
		if (dl) {
			proxy_ctl(&px, &px.hole, 1);
			t0 = now_s();
			/* margins from the configured times: a window of 10x ping + pong */
			double window = 10 * (o.ping_interval_ms + o.pong_timeout_ms) / 1000.0;
			while (now_s() - t0 < window && mkc_stream_state_get(dl, NULL, NULL) == MKC_STREAM_OPEN)
				usleep(10000);
			double dt = now_s() - t0;
			mkc_stream_state ds = mkc_stream_state_get(dl, &e, NULL);
			CHECK("lib_stream_dead_link_detected", ds == MKC_STREAM_RECONNECTING && e.code == MKC_ETIMEOUT &&
			      dt < window, "state %d after %.2f s, why %d %s", (int)ds, dt, e.code, e.message);
			/* a synchronous call to a server that accepts and never answers */
			mkc_client_set_timeout(pc, 300);
			t0 = now_s();
			rc = mkc_health(pc, &e);
			dt = now_s() - t0;
			CHECK("lib_sync_timeout", rc == MKC_ETIMEOUT && dt >= 0.3 - 0.05 && dt < 10 * 0.3, "rc %d (%s) after %.2f s",
			      rc, e.message, dt); /* not before the 300 ms set, within 10x of it */
			mkc_client_set_timeout(pc, 2000);
			usleep(100000); /* now inside an attempt that waits for the silent proxy */
			t0 = now_s();
			mkc_stream_close(dl);
			dt = now_s() - t0;
			/* prompt: it does not wait out the attempt's 2 s timeout */
			CHECK("lib_stream_close_prompt", dt < 2.0 / 2, "close took %.2f s", dt);
			proxy_ctl(&px, &px.hole, 0);
			proxy_ctl(&px, &px.drop, 1);
		} else {
			CHECK("lib_stream_dead_link_detected", 0, "open: %s", e.message);
		}

		/* the session is deleted: the server closes, reconnecting finds 404: FAILED */
		rc = mkc_session_delete(c, &s, &e);
		CHECK("lib_session_delete", rc == MKC_OK, "rc %d %s", rc, e.message);
		int failed = wait_state(st, MKC_STREAM_FAILED, 10);
		mkc_stream_state_get(st, &e, NULL);
		CHECK("lib_stream_fails_after_delete", failed && e.code == MKC_ENOTFOUND, "failed %d why %d %s", failed, e.code,
		      e.message);
		rc = mkc_stream_update(st, &mv, 1, NULL, 0, NULL, &e);
		CHECK("lib_stream_update_after_fail", rc == MKC_ESTATE, "rc %d", rc);
		mkc_stream_close(st);
	}
	rc = mkc_session_join(c, s.id, s.token, &j, &e);
	CHECK("lib_session_gone", rc == MKC_ENOTFOUND, "rc %d", rc);
	mkc_client_free(pc);
	proxy_stop(&px);
	mkc_client_free(c);
	free(rest);
	free(pos);
	free(pos2);
	free(tri);
	free(bent);
	return CHECK_DONE();
}
