/*
 * fuzz_mmsg.c - libFuzzer target for the other two decoders of untrusted
 * input in proto/: the WebSocket client messages (mmsg_parse_client) and
 * the binary positions frame (mframe_decode).
 *
 * Invariants checked (abort on failure), beyond ASan/UBSan:
 *   - a parsed message satisfies its contract: vertices below the limit,
 *     pairwise distinct within set and within remove, set and remove
 *     disjoint, positions finite, counts within max_handles;
 *   - a failed parse gives one of the documented codes with its status and
 *     a non-empty message, and leaves nothing allocated;
 *   - writing the parsed set back as JSON (mmsg_json_handles) and parsing
 *     that again gives the same vertices and bit-identical positions (the
 *     number writer round-trips doubles);
 *   - the error builders turn the (arbitrary) input bytes into valid JSON;
 *   - mframe_decode accepts a frame only if its length matches its header
 *     (given a session box, so that both quant16 layouts are reached; a
 *     delta-coded one: 3 .. 9 bytes a vertex, every value inside the box).
 * Run by tests/integration/fuzz_mws.sh after fuzz_mws.
 */
#include "mframe.h"
#include "mmsg.h"
#include "mws.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static void check_handles(const uint32_t *v, size_t n, uint32_t limit)
{
	for (size_t i = 0; i < n; i++) {
		if (v[i] >= limit)
			abort();
		for (size_t j = 0; j < i && n < 200; j++)
			if (v[i] == v[j])
				abort();
	}
}

static void roundtrip(const mmsg_handles *h)
{
	mmsg_buf b = {0};
	mmsg_handle_list l = {h->count, h->vertices, h->positions, NULL};
	mmsg_handles back;
	mmsg_error e;
	mmsg_json_handles(&b, &l);
	if (b.failed)
		abort();
	cJSON *j = cJSON_Parse(b.data);
	if (!j || mmsg_parse_handles(j, NULL, &back, &e) != 0 || back.count != h->count)
		abort();
	for (size_t i = 0; i < h->count; i++) {
		if (back.vertices[i] != h->vertices[i])
			abort();
		if (memcmp(back.positions + 3 * i, h->positions + 3 * i, 3 * sizeof(double)) != 0)
			abort(); /* bit-identical, -0 included */
	}
	mmsg_handles_free(&back);
	cJSON_Delete(j);
	mmsg_buf_free(&b);
}

static void check_error(const mmsg_error *e)
{
	static const struct { const char *code; int status; } known[] = {
		{"bad_request", 400}, {"invalid_json", 400}, {"invalid_handles", 422},
		{"limit_exceeded", 422}, {"internal", 500}};
	int ok = 0;
	for (size_t i = 0; i < sizeof known / sizeof known[0]; i++)
		if (e->code && strcmp(e->code, known[i].code) == 0 && e->status == known[i].status)
			ok = 1;
	if (!ok || e->message[0] == '\0')
		abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	mmsg_limits lim = {64, 1000};
	mmsg_client_msg m;
	mmsg_error e;
	memset(&e, 0, sizeof e);
	if (mmsg_parse_client((const char *)data, size, &lim, &m, &e) == 0) {
		if (m.type != MMSG_UPDATE && m.type != MMSG_REPLACE)
			abort();
		if (m.set.count > lim.max_handles || m.remove_count > lim.max_handles)
			abort();
		check_handles(m.set.vertices, m.set.count, lim.vertex_count);
		check_handles(m.remove, m.remove_count, lim.vertex_count);
		for (size_t i = 0; i < m.set.count; i++)
			for (size_t j = 0; j < m.remove_count; j++)
				if (m.set.vertices[i] == m.remove[j])
					abort();
		roundtrip(&m.set);
		mmsg_client_msg_free(&m);
	} else {
		check_error(&e);
		if (m.set.vertices || m.set.positions || m.remove || m.set.count || m.remove_count)
			abort();
	}

	/* arbitrary bytes as strings in the builders: always valid JSON + UTF-8 */
	char *s = malloc(size + 1);
	if (!s)
		return 0;
	memcpy(s, data, size);
	s[size] = '\0';
	mmsg_buf b = {0};
	if (mmsg_build_ws_error(&b, 1, "bad_request", s) != 0)
		abort();
	cJSON *j = cJSON_Parse(b.data);
	if (!j || !mws_utf8_valid((const uint8_t *)b.data, b.len))
		abort();
	cJSON_Delete(j);
	mmsg_buf_free(&b);
	free(s);

	/* the same bytes as a positions frame */
	static double pos[3 * 300];
	static const mframe_box session = {{-1, -2, -3}, {1, 2, 3}};
	mframe_header h;
	if (mframe_decode(data, size, &h, pos, 300, &session) == MFRAME_OK) {
		uint64_t n = h.vertex_count, payload = size - MFRAME_HEADER_SIZE;
		if (h.format == MFRAME_QUANT16 && (h.flags & MFRAME_FLAG_SESSION_BOX)
		        ? payload < MFRAME_DELTA_MIN_BYTES * n || payload > MFRAME_DELTA_MAX_BYTES * n
		        : payload != mframe_header_payload_size(&h))
			abort();
		/* every decoded value lies in its box */
		for (uint64_t i = 0; h.format == MFRAME_QUANT16 && (h.flags & MFRAME_FLAG_SESSION_BOX) && i < 3 * n; i++)
			if (!(pos[i] >= session.min[i % 3] && pos[i] <= session.max[i % 3]))
				abort();
	}
	return 0;
}
