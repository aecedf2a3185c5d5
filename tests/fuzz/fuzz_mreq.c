/*
 * fuzz_mreq.c - libFuzzer target for proto/mreq.c, the decoders of the
 * HTTP JSON bodies (POST /v1/models, POST /v1/sessions, PUT handles).
 *
 * Input: byte 0 chooses the decoder and its limits, the rest is the body:
 *   byte0 % 3       0: mreq_parse_model, 1: mreq_parse_session,
 *                   2: mreq_parse_handles_body
 *   (byte0 / 3) & 1 small limits (model: 4 vertices, 4 triangles,
 *                   2 examples; handles: 4 handles, 16 vertices) instead
 *                   of none (SIZE_MAX caps; NULL handle limits)
 *
 * Invariants checked (abort on failure), beyond ASan/UBSan/LSan:
 *   - an error has one of the documented code/status pairs and a
 *     non-empty, terminated message, and leaves *out zeroed;
 *   - a decoded model satisfies mreq.h: counts >= 1 and within the caps,
 *     every triangle index below the vertex count, every coordinate of the
 *     reference and of each example finite; a decoded session has a model
 *     string and a finite soft_weight >= 0; a decoded handle body has
 *     distinct vertices below the limit and finite positions;
 *   - writing what was decoded back as JSON (proto's own writers) and
 *     decoding that gives the same values, bit for bit.
 * Run by tests/integration/fuzz_mreq.sh.
 */
#include "mmsg.h"
#include "mreq.h"
#include "mws.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void check_error(const mreq_error *e)
{
	static const struct {
		const char *code;
		int status;
	} ok[] = {{"invalid_json", 400}, {"bad_request", 400},     {"invalid_mesh", 422},
	          {"mismatch", 422},     {"invalid_handles", 422}, {"limit_exceeded", 422},
	          {"too_many", 503},     {"internal", 500},        {"invalid_bones", 422},
	          {"invalid_regions", 422}};
	size_t i;
	for (i = 0; i < sizeof ok / sizeof ok[0]; i++)
		if (e->code && !strcmp(e->code, ok[i].code) && e->status == ok[i].status)
			break;
	if (i == sizeof ok / sizeof ok[0])
		abort();
	if (!e->message[0] || !memchr(e->message, '\0', sizeof e->message))
		abort();
}

static void check_zero(const void *p, size_t n)
{
	const unsigned char *b = p;
	for (size_t i = 0; i < n; i++)
		if (b[i])
			abort();
}

static void check_finite(const double *v, size_t n)
{
	for (size_t i = 0; i < n; i++)
		if (!isfinite(v[i]))
			abort();
}

static void write_model(mmsg_buf *b, const mreq_model *m)
{
	char num[32];
	mmsg_buf_append_lit(b, "{");
	if (m->name) {
		mmsg_buf_append_lit(b, "\"name\":");
		mmsg_json_string(b, m->name);
		mmsg_buf_append_lit(b, ",");
	}
	mmsg_buf_append_lit(b, "\"reference\":{\"positions\":");
	mmsg_json_doubles(b, m->positions, 3 * m->vertex_count, MMSG_PREC_DOUBLE);
	mmsg_buf_append_lit(b, ",\"triangles\":[");
	for (size_t i = 0; i < 3 * m->triangle_count; i++) {
		int k = snprintf(num, sizeof num, i ? ",%u" : "%u", m->triangles[i]);
		mmsg_buf_append(b, num, (size_t)k);
	}
	mmsg_buf_append_lit(b, "]},\"examples\":[");
	for (size_t e = 0; e < m->example_count; e++) {
		if (e)
			mmsg_buf_append_lit(b, ",");
		mmsg_buf_append_lit(b, "{\"positions\":");
		mmsg_json_doubles(b, m->examples[e], 3 * m->vertex_count, MMSG_PREC_DOUBLE);
		mmsg_buf_append_lit(b, "}");
	}
	mmsg_buf_append_lit(b, "]}");
	if (b->failed)
		abort();
}

static void fuzz_model(const char *body, size_t n, int small)
{
	mreq_model_limits lim = {SIZE_MAX, SIZE_MAX, SIZE_MAX};
	if (small)
		lim = (mreq_model_limits){4, 4, 2};
	mreq_model m;
	mreq_error e;
	memset(&m, 0x5a, sizeof m);
	if (mreq_parse_model(body, n, &lim, &m, &e)) {
		check_error(&e);
		check_zero(&m, sizeof m);
		return;
	}
	if (m.vertex_count < 1 || m.vertex_count > lim.max_vertices || m.triangle_count < 1 ||
	    m.triangle_count > lim.max_triangles || m.example_count > lim.max_examples ||
	    (m.example_count == 0) != (m.examples == NULL))
		abort();
	check_finite(m.positions, 3 * m.vertex_count);
	for (size_t i = 0; i < 3 * m.triangle_count; i++)
		if (m.triangles[i] >= m.vertex_count)
			abort();
	for (size_t k = 0; k < m.example_count; k++)
		check_finite(m.examples[k], 3 * m.vertex_count);

	/* The name goes back through the string writer, which replaces invalid
	 * UTF-8: compare it only when it is valid. */
	mmsg_buf b = {0};
	write_model(&b, &m);
	mreq_model back;
	if (mreq_parse_model(b.data, b.len, &lim, &back, &e))
		abort();
	if (back.vertex_count != m.vertex_count || back.triangle_count != m.triangle_count ||
	    back.example_count != m.example_count || !back.name != !m.name)
		abort();
	if (memcmp(back.positions, m.positions, 3 * m.vertex_count * sizeof(double)) ||
	    memcmp(back.triangles, m.triangles, 3 * m.triangle_count * sizeof(uint32_t)))
		abort();
	for (size_t k = 0; k < m.example_count; k++)
		if (memcmp(back.examples[k], m.examples[k], 3 * m.vertex_count * sizeof(double)))
			abort();
	if (m.name && mws_utf8_valid((const uint8_t *)m.name, strlen(m.name)) &&
	    strcmp(m.name, back.name))
		abort();
	mreq_model_free(&back);
	mmsg_buf_free(&b);
	mreq_model_free(&m);
	check_zero(&m, sizeof m);
}

static void fuzz_session(const char *body, size_t n)
{
	mreq_session s;
	mreq_error e;
	memset(&s, 0x5a, sizeof s);
	if (mreq_parse_session(body, n, &s, &e)) {
		check_error(&e);
		check_zero(&s, sizeof s);
		return;
	}
	if (!s.model || !isfinite(s.soft_weight) || s.soft_weight < 0 ||
	    (s.mode != MREQ_MODE_NONLINEAR && s.mode != MREQ_MODE_LINEAR && s.mode != MREQ_MODE_REDUCED) ||
	    s.regions < 0 || s.regions > 256 || (s.regions >= 2 && s.mode != MREQ_MODE_NONLINEAR) ||
	    s.bones > MREQ_MAX_BONES || (s.bones && s.mode != MREQ_MODE_REDUCED) ||
	    (s.mode == MREQ_MODE_REDUCED && s.soft_weight > 0))
		abort();
	const char *mode = s.mode == MREQ_MODE_LINEAR ? "linear" : s.mode == MREQ_MODE_REDUCED ? "reduced" : "nonlinear";
	mmsg_buf b = {0};
	char num[160];
	mmsg_buf_append_lit(&b, "{\"model\":");
	mmsg_json_string(&b, s.model);
	int k = snprintf(num, sizeof num, ",\"mode\":\"%s\",\"soft_weight\":", mode);
	mmsg_buf_append(&b, num, (size_t)k);
	mmsg_json_doubles(&b, &s.soft_weight, 1, MMSG_PREC_DOUBLE); /* [w] */
	mmsg_buf_append_lit(&b, "}");
	/* soft_weight was written as an array: [w] must be refused, then
	 * written as a number it must come back bit for bit */
	mreq_session back;
	if (b.failed || !mreq_parse_session(b.data, b.len, &back, &e))
		abort();
	if (strcmp(e.code, "bad_request"))
		abort();
	mmsg_buf_reset(&b);
	mmsg_buf_append_lit(&b, "{\"model\":");
	mmsg_json_string(&b, s.model);
	k = snprintf(num, sizeof num, ",\"mode\":\"%s\",\"soft_weight\":%.17g,\"regions\":%d", mode, s.soft_weight,
	             s.regions);
	mmsg_buf_append(&b, num, (size_t)k);
	if (s.bones) {
		k = snprintf(num, sizeof num, ",\"bones\":%zu", s.bones);
		mmsg_buf_append(&b, num, (size_t)k);
	}
	mmsg_buf_append_lit(&b, "}");
	if (b.failed || mreq_parse_session(b.data, b.len, &back, &e))
		abort();
	if (back.mode != s.mode || memcmp(&back.soft_weight, &s.soft_weight, sizeof(double)) ||
	    back.regions != s.regions || back.bones != s.bones ||
	    (mws_utf8_valid((const uint8_t *)s.model, strlen(s.model)) && strcmp(back.model, s.model)))
		abort();
	mreq_session_free(&back);
	mmsg_buf_free(&b);
	mreq_session_free(&s);
	check_zero(&s, sizeof s);
}

static void fuzz_handles(const char *body, size_t n, int small)
{
	mmsg_limits lim = {4, 16};
	mreq_handles_body h;
	mreq_error e;
	memset(&h, 0x5a, sizeof h);
	if (mreq_parse_handles_body(body, n, small ? &lim : NULL, &h, &e)) {
		check_error(&e);
		check_zero(&h, sizeof h);
		return;
	}
	size_t c = h.handles.count;
	if ((c == 0) != (h.handles.vertices == NULL) || (small && c > lim.max_handles))
		abort();
	check_finite(h.handles.positions, 3 * c);
	for (size_t i = 0; i < c; i++) {
		if (small && h.handles.vertices[i] >= lim.vertex_count)
			abort();
		for (size_t j = 0; j < i && c < 256; j++)
			if (h.handles.vertices[i] == h.handles.vertices[j])
				abort();
	}
	mmsg_buf b = {0};
	char num[32];
	int k = snprintf(num, sizeof num, "{\"seq\":%u,\"handles\":", h.seq);
	mmsg_buf_append(&b, num, (size_t)k);
	mmsg_handle_list l = {c, h.handles.vertices, h.handles.positions, NULL};
	mmsg_json_handles(&b, &l);
	mmsg_buf_append_lit(&b, "}");
	mreq_handles_body back;
	if (b.failed || mreq_parse_handles_body(b.data, b.len, small ? &lim : NULL, &back, &e))
		abort();
	if (back.seq != h.seq || back.handles.count != c ||
	    (c && (memcmp(back.handles.vertices, h.handles.vertices, c * sizeof(uint32_t)) ||
	           memcmp(back.handles.positions, h.handles.positions, 3 * c * sizeof(double)))))
		abort();
	mreq_handles_body_free(&back);
	mmsg_buf_free(&b);
	mreq_handles_body_free(&h);
	check_zero(&h, sizeof h);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	if (size < 1)
		return 0;
	/* a private copy of exactly the body bytes, so that ASan sees any read
	 * past its end (libFuzzer's buffer is exact too; this also covers the
	 * NULL body with size 0) */
	size_t n = size - 1;
	char *body = n ? malloc(n) : NULL;
	if (n)
		memcpy(body, data + 1, n);
	int small = (data[0] / 3) & 1;
	switch (data[0] % 3) {
	case 0: fuzz_model(body, n, small); break;
	case 1: fuzz_session(body, n); break;
	default: fuzz_handles(body, n, small); break;
	}
	free(body);
	return 0;
}
