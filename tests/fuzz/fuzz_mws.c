/*
 * fuzz_mws.c - libFuzzer target for the WebSocket frame parser (proto/mws.c).
 *
 * Input layout: byte 0 picks the role (bit 0), the size cap (bits 1-2:
 * 64 B, 1 KiB, 64 KiB, default) and byte 1 the chunk size used for the
 * split feed (1..256); the rest is the wire data. Beyond ASan/UBSan
 * finding memory errors, the target aborts when an invariant breaks:
 *   - feeding the data whole and in chunks gives the same events and the
 *     same outcome (the parser is split-independent);
 *   - *consumed never exceeds the input, NEED_MORE means all was consumed;
 *   - every text message and close reason is valid UTF-8, every control
 *     payload is <= 125 bytes, every message is within the cap, every close
 *     code is valid on the wire or 1005;
 *   - an error comes with close code 1002, 1007, 1009 or 1011 and a message.
 * Build and run: tests/integration/fuzz_mws.sh.
 */
#include "mws.h"
#include "../unit/ref_utf8.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef struct digest {
	uint64_t h;     /* FNV-1a over the events */
	int events;
	int error_code; /* 0 if no error */
} digest;

static void mix(digest *d, const void *p, size_t n)
{
	const uint8_t *b = p;
	for (size_t i = 0; i < n; i++)
		d->h = (d->h ^ b[i]) * 1099511628211ull;
}

static void check_event(const mws_event *ev, size_t cap)
{
	switch (ev->opcode) {
	case MWS_OP_TEXT:
		if (!ref_utf8_valid(ev->data, ev->size))
			abort();
		/* fall through */
	case MWS_OP_BINARY:
		if (ev->size > cap)
			abort();
		break;
	case MWS_OP_CLOSE:
		if (ev->close_code != MWS_CLOSE_NO_STATUS && !mws_close_code_valid(ev->close_code))
			abort();
		if (!ev->close_reason || !ref_utf8_valid((const uint8_t *)ev->close_reason, ev->close_reason_len))
			abort();
		/* fall through */
	case MWS_OP_PING:
	case MWS_OP_PONG:
		if (ev->size > MWS_MAX_CONTROL)
			abort();
		break;
	default:
		abort();
	}
	if (!ev->data)
		abort();
}

static digest run(mws_role role, size_t cap, const uint8_t *data, size_t len, size_t chunk)
{
	digest d = {1469598103934665603ull, 0, 0};
	mws_parser *p = mws_parser_new(role, cap);
	size_t off = 0;
	if (!p)
		abort();
	while (off < len && !d.error_code) {
		size_t n = len - off < chunk ? len - off : chunk;
		const uint8_t *c = data + off;
		off += n;
		while (n > 0) {
			size_t used = (size_t)-1;
			mws_event ev;
			int r = mws_parser_feed(p, c, n, &used, &ev);
			if (used > n)
				abort();
			if (r == MWS_ERROR) {
				unsigned code = mws_parser_close_code(p);
				if (code != 1002 && code != 1007 && code != 1009 && code != 1011)
					abort();
				if (mws_parser_error(p)[0] == '\0')
					abort();
				d.error_code = (int)code;
				break;
			}
			if (r == MWS_NEED_MORE && used != n)
				abort();
			if (r == MWS_EVENT) {
				check_event(&ev, cap);
				d.events++;
				mix(&d, &ev.opcode, sizeof ev.opcode);
				mix(&d, &ev.size, sizeof ev.size);
				mix(&d, ev.data, ev.size);
				mix(&d, &ev.close_code, sizeof ev.close_code);
			}
			c += used;
			n -= used;
		}
	}
	mws_parser_free(p);
	return d;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	static const size_t caps[4] = {64, 1024, 65536, 0};
	if (size < 2)
		return 0;
	mws_role role = (data[0] & 1) ? MWS_CLIENT : MWS_SERVER;
	size_t cap = caps[(data[0] >> 1) & 3];
	size_t chunk = (size_t)data[1] + 1;
	size_t real_cap = cap ? cap : MWS_DEFAULT_MAX_MESSAGE;
	digest whole = run(role, real_cap, data + 2, size - 2, size);
	digest split = run(role, real_cap, data + 2, size - 2, chunk);
	digest bytes = run(role, real_cap, data + 2, size - 2, 1);
	if (whole.h != split.h || whole.events != split.events || whole.error_code != split.error_code)
		abort();
	if (whole.h != bytes.h || whole.events != bytes.events || whole.error_code != bytes.error_code)
		abort();
	return 0;
}
