/*
 * engine_loop.c - what a game-engine plugin does with the client library:
 * a fixed-rate loop (60 Hz by default) that moves one handle along a path
 * through the streaming API while another handle pins the far end, and
 * measures what it sustained:
 *   - the update rate the loop kept (it sleeps to absolute deadlines, so a
 *     slow library call shows up as a lower rate);
 *   - the rate of solved positions frames received;
 *   - the round-trip latency of each update, from mkc_stream_update to the
 *     positions frame whose seq reports it (the on_positions callback
 *     stamps the arrival on the stream thread), as p50/p90/p99/max.
 * Updates the server coalesces (sent while it was still solving) are never
 * reported by seq and are counted separately, not guessed at.
 *
 *   meshik-engine-loop [--url URL] [--ca-file CA.pem] [--insecure] [--model ID] [--seconds S] [--hz H]
 *                      [--mode linear|nonlinear] [--format float32|quant16|draco]
 *
 * Without --model it uses "demo-bar" (meshikd --demo); --model takes an id
 * or a name. The moved handle is
 * the last vertex, circling its rest position with a radius of a fifth of
 * the model's bounding-box diagonal; the pinned one is vertex 0.
 * The last line is machine-readable:
 *   engine-loop: updates_hz=.. frames_hz=.. p50_ms=.. p90_ms=.. p99_ms=.. max_ms=.. answered=.. coalesced=.. reconnects=..
 */
#include "meshik_client.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now_s(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

struct loop_stats {
	double *sent;      /* sent[seq]: when update seq was handed to the library */
	double *answered;  /* answered[seq]: when a frame reporting seq arrived (0: none) */
	size_t cap;
	long frames;       /* solved frames received (welcomes excluded) */
};

/* Stream thread: stamp the arrival of the frame answering info->seq. */
static void on_positions(void *user, const float *positions, uint32_t n, const mkc_frame_info *info)
{
	struct loop_stats *s = user;
	(void)positions;
	(void)n;
	if (info->welcome)
		return;
	s->frames++;
	if (info->seq > 0 && info->seq < s->cap && s->answered[info->seq] == 0)
		s->answered[info->seq] = now_s();
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

static double pct(const double *v, size_t n, double p)
{
	if (!n)
		return NAN;
	size_t i = (size_t)ceil(p / 100.0 * (double)n);
	return v[i ? i - 1 : 0];
}

static mkc_client *client; /* freed by fail(): an error exit leaks nothing */

static int fail(const char *what, const mkc_error *e)
{
	fprintf(stderr, "meshik-engine-loop: %s: %s (%s", what, e->message, mkc_status_name(e->code));
	if (e->http_status)
		fprintf(stderr, ", HTTP %d %s", e->http_status, e->server_code);
	fprintf(stderr, ")\n");
	mkc_client_free(client);
	client = NULL;
	return 1;
}

int main(int argc, char **argv)
{
	const char *url = "http://127.0.0.1:8080", *model = "demo-bar", *ca_file = NULL;
	int insecure = 0;
	double seconds = 5, hz = 60;
	mkc_mode mode = MKC_MODE_NONLINEAR;
	mkc_format format = MKC_FORMAT_FLOAT32;
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
		if (!strcmp(a, "--insecure")) { /* https without certificate checks: testing only */
			insecure = 1;
			continue;
		}
		if (!v) {
			fprintf(stderr, "meshik-engine-loop: %s needs a value\n", a);
			return 2;
		}
		i++;
		if (!strcmp(a, "--url")) url = v;
		else if (!strcmp(a, "--ca-file")) ca_file = v;
		else if (!strcmp(a, "--model")) model = v;
		else if (!strcmp(a, "--seconds")) seconds = atof(v);
		else if (!strcmp(a, "--hz")) hz = atof(v);
		else if (!strcmp(a, "--mode")) mode = !strcmp(v, "linear") ? MKC_MODE_LINEAR : MKC_MODE_NONLINEAR;
		else if (!strcmp(a, "--format"))
			format = !strcmp(v, "quant16") ? MKC_FORMAT_QUANT16 : !strcmp(v, "draco") ? MKC_FORMAT_DRACO : MKC_FORMAT_FLOAT32;
		else {
			fprintf(stderr, "usage: meshik-engine-loop [--url URL] [--ca-file CA.pem] [--insecure] [--model ID] "
			                "[--seconds S] [--hz H] "
			                "[--mode linear|nonlinear] [--format float32|quant16|draco]\n");
			return 2;
		}
	}
	if (!(seconds > 0 && seconds < 3600) || !(hz >= 1 && hz <= 1000)) {
		fprintf(stderr, "meshik-engine-loop: --seconds in (0, 3600), --hz in [1, 1000]\n");
		return 2;
	}

	mkc_error e;
	mkc_client *c = client = mkc_client_new(url, NULL, &e);
	if (!c || mkc_client_set_tls(c, ca_file, insecure, &e))
		return fail("client", &e);
	mkc_model_info m;
	mkc_session s;
	if (mkc_model_get(c, model, &m, &e)) {
		/* not an id: look it up by name */
		mkc_model_info all[64];
		size_t n = 0, k;
		if (e.code != MKC_ENOTFOUND || mkc_model_list(c, all, 64, &n, &e))
			return fail("model", &e);
		for (k = 0; k < n && k < 64 && strcmp(all[k].name, model); k++) {
		}
		if (k >= n || k >= 64) {
			fprintf(stderr, "meshik-engine-loop: no model with id or name '%s'\n", model);
			return 1;
		}
		m = all[k];
	}
	static char model_id[MKC_ID_MAX];
	memcpy(model_id, m.id, sizeof model_id);
	model = model_id;
	float *rest = malloc(12 * (size_t)m.vertex_count), *pos = malloc(12 * (size_t)m.vertex_count);
	if (!rest || !pos)
		return 1;
	if (mkc_model_mesh(c, model, rest, m.vertex_count, NULL, 0, &e))
		return fail("reference mesh", &e);
	if (mkc_session_create(c, model, mode, &s, &e))
		return fail("session", &e);

	struct loop_stats st = { 0 };
	st.cap = (size_t)(seconds * hz) + 16;
	st.sent = calloc(st.cap, sizeof(double));
	st.answered = calloc(st.cap, sizeof(double));
	mkc_stream_options o;
	mkc_stream_options_default(&o);
	o.name = "engine-loop";
	o.format = format;
	o.on_positions = on_positions;
	o.user = &st;
	mkc_stream *stream = mkc_stream_open(c, &s, &o, &e);
	if (!stream)
		return fail("stream", &e);

	float dx = m.bounds_max[0] - m.bounds_min[0], dy = m.bounds_max[1] - m.bounds_min[1],
	      dz = m.bounds_max[2] - m.bounds_min[2];
	double radius = 0.2 * sqrt((double)(dx * dx + dy * dy + dz * dz));
	uint32_t moved = m.vertex_count - 1;
	mkc_handle h[2] = { { 0, { rest[0], rest[1], rest[2] } }, { moved, { 0 } } };
	const float *c0 = rest + 3 * (size_t)moved;

	long ticks = (long)(seconds * hz), sent = 0;
	double t0 = now_s(), period = 1.0 / hz;
	struct timespec next;
	clock_gettime(CLOCK_MONOTONIC, &next);
	for (long i = 0; i < ticks; i++) {
		double a = 2 * M_PI * (double)i / (hz * 2); /* one circle every 2 s */
		h[1].position[0] = c0[0];
		h[1].position[1] = c0[1] + (float)(radius * sin(a));
		h[1].position[2] = c0[2] + (float)(radius * (1 - cos(a)));
		uint32_t seq;
		double ts = now_s();
		/* the first update also sets the pinned handle; later ones only move */
		if (mkc_stream_update(stream, i ? &h[1] : h, i ? 1 : 2, NULL, 0, &seq, &e)) {
			mkc_stream_close(stream);
			return fail("update", &e);
		}
		if (seq < st.cap)
			st.sent[seq] = ts;
		sent++;
		/* what an engine does each frame: take the latest pose, if any */
		mkc_stream_poll(stream, pos, m.vertex_count, NULL, 0);
		long ns = next.tv_nsec + (long)(period * 1e9);
		next.tv_sec += ns / 1000000000L;
		next.tv_nsec = ns % 1000000000L;
		while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR) {
		}
	}
	double t1 = now_s();
	/* let the last answers arrive (bounded) */
	mkc_frame_info fi = { 0 };
	while (now_s() - t1 < 2.0 && fi.seq < (uint32_t)sent)
		mkc_stream_poll(stream, pos, m.vertex_count, &fi, 100);
	unsigned reconnects = 0;
	mkc_stream_state_get(stream, NULL, &reconnects);
	mkc_stream_info si; /* who served the last connection, for the summary */
	mkc_stream_info_get(stream, &si);
	mkc_stream_close(stream); /* joins the stream thread: st is now stable */
	mkc_session_delete(c, &s, NULL);
	mkc_client_free(c);
	client = NULL;

	double *lat = malloc(st.cap * sizeof(double));
	size_t n = 0;
	for (size_t q = 1; q < st.cap; q++)
		if (st.sent[q] > 0 && st.answered[q] > 0)
			lat[n++] = (st.answered[q] - st.sent[q]) * 1e3;
	qsort(lat, n, sizeof *lat, cmp_double);
	double dur = t1 - t0;
	printf("model %s \"%s\": %u vertices, %s, %.1f s at %.0f Hz target\n", model, m.name, m.vertex_count,
	       mode == MKC_MODE_LINEAR ? "linear" : "nonlinear", dur, hz);
	printf("updates sent %ld (%.1f Hz), solved frames received %ld (%.1f Hz)\n", sent, (double)sent / dur, st.frames,
	       (double)st.frames / dur);
	printf("latency update->positions over %zu answered updates (%ld coalesced): p50 %.2f ms, p90 %.2f ms, p99 %.2f ms, max %.2f ms\n",
	       n, sent - (long)n, pct(lat, n, 50), pct(lat, n, 90), pct(lat, n, 99), n ? lat[n - 1] : NAN);
	printf("session %s as %s, served by replica %s\n", s.id, mkc_role_name(si.role),
	       si.replica[0] ? si.replica : "(unnamed)");
	printf("engine-loop: updates_hz=%.2f frames_hz=%.2f p50_ms=%.3f p90_ms=%.3f p99_ms=%.3f max_ms=%.3f answered=%zu coalesced=%ld reconnects=%u\n",
	       (double)sent / dur, (double)st.frames / dur, pct(lat, n, 50), pct(lat, n, 90), pct(lat, n, 99),
	       n ? lat[n - 1] : NAN, n, sent - (long)n, reconnects);
	free(lat);
	free(st.sent);
	free(st.answered);
	free(rest);
	free(pos);
	return 0;
}
