/*
 * test_proto_ws.c - proto/mws: handshake (RFC 6455's own example), the
 * frame parser (masking, every length form, fragmentation, control frames,
 * arbitrary input splits, every violation and its close code, UTF-8, the
 * size cap) and the frame builders (round trips through the parser).
 */
#include "check.h"
#include "mws.h"
#include "ref_utf8.h"

#include <stdint.h>
#include <string.h>

/* ---- helpers ------------------------------------------------------------ */

typedef struct got {
	int n;                /* events */
	int op[16];
	size_t size[16];
	uint8_t data[16][80000];
	unsigned close_code[16];
	int result;           /* MWS_NEED_MORE, or MWS_ERROR */
	unsigned error_code;
} got;

static got G;

/* Feeds data in chunks of `chunk` bytes (0 = all at once), collecting events. */
static got *feed(mws_parser *p, const uint8_t *data, size_t len, size_t chunk)
{
	memset(&G, 0, sizeof G);
	G.result = MWS_NEED_MORE;
	size_t off = 0;
	while (off < len) {
		size_t n = chunk ? (len - off < chunk ? len - off : chunk) : len - off;
		const uint8_t *d = data + off;
		size_t left = n;
		off += n;
		while (left > 0) {
			size_t used = 0;
			mws_event ev;
			int r = mws_parser_feed(p, d, left, &used, &ev);
			if (r == MWS_ERROR) {
				G.result = MWS_ERROR;
				G.error_code = mws_parser_close_code(p);
				return &G;
			}
			if (used > left) {
				G.result = -99;
				return &G;
			}
			d += used;
			left -= used;
			if (r == MWS_EVENT && G.n < 16) {
				G.op[G.n] = ev.opcode;
				G.size[G.n] = ev.size;
				if (ev.size <= sizeof G.data[0])
					memcpy(G.data[G.n], ev.data, ev.size);
				G.close_code[G.n] = ev.close_code;
				G.n++;
			} else if (r == MWS_NEED_MORE && left != 0) {
				G.result = -98; /* NEED_MORE must mean all consumed */
				return &G;
			}
		}
	}
	return &G;
}

/* Writes a raw frame with full control of every header field: lenform 7,
 * 16 or 64 selects the length encoding; mask NULL = unmasked. */
static size_t raw_frame(uint8_t *out, uint8_t b0, uint64_t len, int lenform,
                        const uint8_t *mask, const uint8_t *payload, size_t payload_len)
{
	size_t at = 0;
	out[at++] = b0;
	uint8_t mbit = mask ? 0x80 : 0;
	if (lenform == 7) {
		out[at++] = mbit | (uint8_t)len;
	} else if (lenform == 16) {
		out[at++] = mbit | 126;
		out[at++] = (uint8_t)(len >> 8);
		out[at++] = (uint8_t)len;
	} else {
		out[at++] = mbit | 127;
		for (int i = 0; i < 8; i++)
			out[at++] = (uint8_t)(len >> (56 - 8 * i));
	}
	if (mask) {
		memcpy(out + at, mask, 4);
		at += 4;
	}
	for (size_t i = 0; i < payload_len; i++)
		out[at + i] = payload[i] ^ (mask ? mask[i & 3] : 0);
	return at + payload_len;
}

static const uint8_t MASK[4] = {0x37, 0xfa, 0x21, 0x3d};

/* Runs one frame sequence through a fresh parser; returns the close code of
 * the violation (0 if none). */
static unsigned violation(mws_role role, const uint8_t *data, size_t len, size_t max)
{
	mws_parser *p = mws_parser_new(role, max);
	got *g = feed(p, data, len, 0);
	unsigned code = g->result == MWS_ERROR ? g->error_code : 0;
	/* a failed parser stays failed */
	if (code) {
		size_t used = 7;
		mws_event ev;
		uint8_t more[2] = {0x81, 0x80};
		if (mws_parser_feed(p, more, 2, &used, &ev) != MWS_ERROR || used != 0 ||
		    mws_parser_close_code(p) != code || mws_parser_error(p)[0] == '\0')
			code = 1; /* reported as a mismatch */
	}
	mws_parser_free(p);
	return code;
}

/* ---- tests -------------------------------------------------------------- */

static void test_handshake(void)
{
	char acc[MWS_ACCEPT_LEN + 1], key[MWS_KEY_LEN + 1], msg[160];
	/* RFC 6455 section 1.3: base64(SHA-1(key + GUID)); SHA-1 is
	 * b37a4f2cc0624f1690f64606cf385945b2bec4ea (checked with sha1sum) */
	CHECK("ws.accept.rfc_example",
	      mws_accept_key("dGhlIHNhbXBsZSBub25jZQ==", acc) == 0 &&
	      strcmp(acc, "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=") == 0, "got %s", acc);
	CHECK("ws.accept.null", mws_accept_key(NULL, acc) == -1 && acc[0] == 0, "accepted NULL");

	mws_client_key((const uint8_t *)"the sample nonce", key);
	CHECK("ws.client_key.rfc_nonce", strcmp(key, "dGhlIHNhbXBsZSBub25jZQ==") == 0, "got %s", key);

	const char *K = "dGhlIHNhbXBsZSBub25jZQ==";
	struct { const char *name, *method, *upg, *conn, *ver, *key; int want; } cases[] = {
		{"ws.upgrade.ok", "GET", "websocket", "Upgrade", "13", K, 0},
		{"ws.upgrade.ok_case_and_lists", "GET", "WebSocket", "keep-alive, Upgrade", " 13 ", K, 0},
		{"ws.upgrade.ok_token_list_tabs", "GET", "foo,\twebsocket", "upgrade\t,keep-alive", "13", K, 0},
		{"ws.upgrade.post", "POST", "websocket", "Upgrade", "13", K, 405},
		{"ws.upgrade.no_method", NULL, "websocket", "Upgrade", "13", K, 405},
		{"ws.upgrade.no_upgrade", "GET", NULL, "Upgrade", "13", K, 426},
		{"ws.upgrade.upgrade_h2c", "GET", "h2c", "Upgrade", "13", K, 426},
		{"ws.upgrade.upgrade_substring", "GET", "websocketx", "Upgrade", "13", K, 426},
		{"ws.upgrade.no_connection", "GET", "websocket", NULL, "13", K, 400},
		{"ws.upgrade.connection_keepalive", "GET", "websocket", "keep-alive", "13", K, 400},
		{"ws.upgrade.connection_substring", "GET", "websocket", "upgraded", "13", K, 400},
		{"ws.upgrade.version_8", "GET", "websocket", "Upgrade", "8", K, 426},
		{"ws.upgrade.version_missing", "GET", "websocket", "Upgrade", NULL, K, 426},
		{"ws.upgrade.version_130", "GET", "websocket", "Upgrade", "130", K, 426},
		{"ws.upgrade.key_missing", "GET", "websocket", "Upgrade", "13", NULL, 400},
		{"ws.upgrade.key_short", "GET", "websocket", "Upgrade", "13", "dGhlIHNhbXBsZQ==", 400},
		{"ws.upgrade.key_17_bytes", "GET", "websocket", "Upgrade", "13", "dGhlIHNhbXBsZSBub25jZSE=", 400},
		{"ws.upgrade.key_bad_char", "GET", "websocket", "Upgrade", "13", "dGhlIHNhbXBsZSBub25j*Q==", 400},
		{"ws.upgrade.key_no_padding", "GET", "websocket", "Upgrade", "13", "dGhlIHNhbXBsZSBub25jZQAA", 400},
	};
	for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
		int r = mws_check_upgrade(cases[i].method, cases[i].upg, cases[i].conn, cases[i].ver,
		                          cases[i].key, msg, sizeof msg);
		CHECK(cases[i].name, r == cases[i].want && (r == 0) == (msg[0] == 0),
		      "got %d (%s), want %d", r, msg, cases[i].want);
	}

	/* client request, parsed back with the head helpers */
	char req[512];
	int n = mws_client_request(req, sizeof req, "127.0.0.1:8080", "/v1/sessions/s1/ws?token=T",
	                           K, "Origin: http://localhost\r\n");
	size_t hl = n > 0 ? mws_http_head_length(req, (size_t)n) : 0, vn = 0;
	const char *v = mws_http_header(req, hl, "sec-websocket-key", &vn);
	CHECK("ws.client_request.roundtrip",
	      n > 0 && hl == (size_t)n && strncmp(req, "GET /v1/sessions/s1/ws?token=T HTTP/1.1\r\n", 41) == 0 &&
	      v && vn == 24 && memcmp(v, K, 24) == 0 &&
	      (v = mws_http_header(req, hl, "ORIGIN", &vn)) && vn == 16 && memcmp(v, "http://localhost", 16) == 0 &&
	      mws_http_header(req, hl, "Cookie", &vn) == NULL,
	      "request: %s", req);
	CHECK("ws.client_request.too_small",
	      mws_client_request(req, 40, "h", "/", K, NULL) == -1, "did not fail");
	CHECK("ws.client_request.crlf_injection",
	      mws_client_request(req, sizeof req, "h\r\nX: y", "/", K, NULL) == -1 &&
	      mws_client_request(req, sizeof req, "h", "/\nX", K, NULL) == -1, "accepted CR/LF");
	CHECK("ws.head_length.incomplete",
	      mws_http_head_length("HTTP/1.1 101 OK\r\nA: b\r\n", 23) == 0 &&
	      mws_http_head_length("HTTP/1.1 101 OK\r\n\r\nbody", 23) == 19, "wrong");

	/* server responses */
	char resp[512];
	snprintf(resp, sizeof resp, "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
	         "Connection: Upgrade\r\nSec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\n\r\n");
	CHECK("ws.response.ok", mws_client_check_response(resp, strlen(resp), K, msg, sizeof msg) == 0,
	      "%s", msg);
	snprintf(resp, sizeof resp, "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
	         "Connection: Upgrade\r\nSec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOp=\r\n\r\n");
	CHECK("ws.response.wrong_accept", mws_client_check_response(resp, strlen(resp), K, msg, sizeof msg) == -1,
	      "accepted");
	snprintf(resp, sizeof resp, "HTTP/1.1 101 Switching Protocols\r\nConnection: Upgrade\r\n"
	         "Sec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\n\r\n");
	CHECK("ws.response.no_upgrade", mws_client_check_response(resp, strlen(resp), K, msg, sizeof msg) == -1,
	      "accepted");
	snprintf(resp, sizeof resp, "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
	         "Connection: Upgrade\r\nSec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\n"
	         "Sec-WebSocket-Extensions: permessage-deflate\r\n\r\n");
	CHECK("ws.response.unrequested_extension",
	      mws_client_check_response(resp, strlen(resp), K, msg, sizeof msg) == -1, "accepted");
	snprintf(resp, sizeof resp, "HTTP/1.1 401 Unauthorized\r\nContent-Type: application/json\r\n\r\n");
	CHECK("ws.response.refused_status",
	      mws_client_check_response(resp, strlen(resp), K, msg, sizeof msg) == 401 && strstr(msg, "401"),
	      "got %s", msg);
	CHECK("ws.response.garbage", mws_client_check_response("HTTP/1.1 1", 10, K, msg, sizeof msg) == -1 &&
	      mws_client_check_response("SMTP ready\r\n\r\n", 14, K, msg, sizeof msg) == -1, "accepted");
}

static void test_utf8(void)
{
	struct { const char *name; const char *s; int valid; } c[] = {
		{"ws.utf8.ascii", "hello", 1},
		{"ws.utf8.greek", "\xce\xba\xe1\xbd\xb9\xcf\x83\xce\xbc\xce\xb5", 1},
		{"ws.utf8.max_codepoint", "\xf4\x8f\xbf\xbf", 1},
		{"ws.utf8.before_surrogates", "\xed\x9f\xbf", 1},
		{"ws.utf8.after_surrogates", "\xee\x80\x80", 1},
		{"ws.utf8.overlong_nul", "\xc0\x80", 0},
		{"ws.utf8.overlong_2byte", "\xc1\xbf", 0},
		{"ws.utf8.overlong_3byte", "\xe0\x9f\xbf", 0},
		{"ws.utf8.overlong_4byte", "\xf0\x8f\xbf\xbf", 0},
		{"ws.utf8.surrogate_high", "\xed\xa0\x80", 0},
		{"ws.utf8.surrogate_low", "\xed\xbf\xbf", 0},
		{"ws.utf8.above_max", "\xf4\x90\x80\x80", 0},
		{"ws.utf8.f5", "\xf5\x80\x80\x80", 0},
		{"ws.utf8.ff", "a\xff", 0},
		{"ws.utf8.lone_continuation", "\x80", 0},
		{"ws.utf8.truncated", "\xe2\x82", 0},
		{"ws.utf8.bad_continuation", "\xe2\x28\xa1", 0},
	};
	for (size_t i = 0; i < sizeof c / sizeof c[0]; i++)
		CHECK(c[i].name, mws_utf8_valid((const uint8_t *)c[i].s, strlen(c[i].s)) == c[i].valid,
		      "want %d", c[i].valid);
	CHECK("ws.utf8.nul_allowed", mws_utf8_valid((const uint8_t *)"a\0b", 3) == 1, "rejected NUL");

	/* exhaustive over all 1-, 2- and 3-byte strings against the reference */
	long bad = 0;
	uint8_t s[3];
	for (uint32_t x = 0; x < (1u << 24); x++) {
		s[0] = (uint8_t)(x >> 16); s[1] = (uint8_t)(x >> 8); s[2] = (uint8_t)x;
		if (mws_utf8_valid(s, 3) != ref_utf8_valid(s, 3)) bad++;
		if (x < 65536 && mws_utf8_valid(s + 1, 2) != ref_utf8_valid(s + 1, 2)) bad++;
	}
	/* 4-byte strings: every lead byte F0..F7 with every second byte, fixed tails */
	for (uint32_t x = 0; x < 256 * 256; x++) {
		uint8_t t[4] = {(uint8_t)(x >> 8), (uint8_t)x, 0x80, 0xBF};
		if (mws_utf8_valid(t, 4) != ref_utf8_valid(t, 4)) bad++;
	}
	CHECK("ws.utf8.exhaustive_vs_reference", bad == 0, "%ld disagreements", bad);

	/* longer strings (the 8-byte ASCII fast path): ASCII runs of random
	 * length mixed with random bytes and valid multi-byte characters */
	static const char *pieces[] = {"\xc3\xa9", "\xe2\x82\xac", "\xf0\x9f\x98\x80", "\xed\xa0\x80", "\xc0\xaf", "\x80"};
	uint64_t st = 88172645463325252ull;
	bad = 0;
	for (int t = 0; t < 200000; t++) {
		uint8_t buf[64];
		size_t n = 0;
		while (n < 48) {
			st ^= st << 13; st ^= st >> 7; st ^= st << 17;
			unsigned k = (unsigned)(st % 10);
			if (k < 6) {
				size_t run = (size_t)(st >> 8) % 12;
				for (size_t i = 0; i < run && n < 64; i++) buf[n++] = (uint8_t)('a' + i);
			} else if (k < 9) {
				const char *pc = pieces[(st >> 16) % (t % 7 == 0 ? 6 : 3)];
				for (size_t i = 0; pc[i] && n < 64; i++) buf[n++] = (uint8_t)pc[i];
			} else if (t % 5 == 0) {
				buf[n++] = (uint8_t)(st >> 24);
			}
		}
		if (mws_utf8_valid(buf, n) != ref_utf8_valid(buf, n)) bad++;
	}
	CHECK("ws.utf8.long_strings_vs_reference", bad == 0, "%ld disagreements", bad);
}

static void test_rfc_examples(void)
{
	mws_parser *srv = mws_parser_new(MWS_SERVER, 0), *cli = mws_parser_new(MWS_CLIENT, 0);
	got *g;
	/* RFC 6455 5.7 */
	static const uint8_t masked_hello[] = {0x81, 0x85, 0x37, 0xfa, 0x21, 0x3d, 0x7f, 0x9f, 0x4d, 0x51, 0x58};
	static const uint8_t hello[] = {0x81, 0x05, 0x48, 0x65, 0x6c, 0x6c, 0x6f};
	static const uint8_t frag[] = {0x01, 0x03, 0x48, 0x65, 0x6c, 0x80, 0x02, 0x6c, 0x6f};
	static const uint8_t ping[] = {0x89, 0x05, 0x48, 0x65, 0x6c, 0x6c, 0x6f};
	static const uint8_t pong_masked[] = {0x8a, 0x85, 0x37, 0xfa, 0x21, 0x3d, 0x7f, 0x9f, 0x4d, 0x51, 0x58};

	g = feed(srv, masked_hello, sizeof masked_hello, 0);
	CHECK("ws.rfc.masked_text", g->result == 0 && g->n == 1 && g->op[0] == MWS_OP_TEXT && g->size[0] == 5 &&
	      memcmp(g->data[0], "Hello", 5) == 0, "n=%d r=%d", g->n, g->result);
	g = feed(srv, pong_masked, sizeof pong_masked, 1);
	CHECK("ws.rfc.masked_pong_bytewise", g->n == 1 && g->op[0] == MWS_OP_PONG &&
	      memcmp(g->data[0], "Hello", 5) == 0, "n=%d", g->n);
	g = feed(cli, hello, sizeof hello, 0);
	CHECK("ws.rfc.unmasked_text", g->n == 1 && g->op[0] == MWS_OP_TEXT && memcmp(g->data[0], "Hello", 5) == 0,
	      "n=%d", g->n);
	g = feed(cli, frag, sizeof frag, 0);
	CHECK("ws.rfc.fragmented", g->n == 1 && g->size[0] == 5 && memcmp(g->data[0], "Hello", 5) == 0, "n=%d", g->n);
	g = feed(cli, ping, sizeof ping, 0);
	CHECK("ws.rfc.ping", g->n == 1 && g->op[0] == MWS_OP_PING && g->size[0] == 5, "n=%d", g->n);
	mws_parser_free(srv);
	mws_parser_free(cli);
}

/* Every length form, through the builder and the parser, fed whole, byte
 * by byte and in odd chunks. */
static void test_lengths(void)
{
	static uint8_t payload[70000], wire[70100];
	size_t lens[] = {0, 1, 125, 126, 127, 65535, 65536, 70000};
	for (size_t i = 0; i < sizeof payload; i++)
		payload[i] = (uint8_t)(i * 7 + 3);
	int all_ok = 1, hdr_ok = 1;
	char why[200] = "";
	for (size_t li = 0; li < sizeof lens / sizeof lens[0]; li++) {
		size_t len = lens[li];
		for (int role = 0; role < 2; role++) {
			const uint8_t *mask = role == MWS_SERVER ? MASK : NULL; /* what the peer sends */
			size_t n = mws_frame_write(wire, sizeof wire, MWS_OP_BINARY, payload, len, mask);
			size_t hlen = (len < 126 ? 2 : len < 65536 ? 4 : 10) + (mask ? 4 : 0);
			if (n != hlen + len || n != mws_frame_size(len, mask != NULL)) {
				hdr_ok = 0;
				snprintf(why, sizeof why, "len %zu: frame %zu bytes, want %zu", len, n, hlen + len);
			}
			size_t chunks[] = {0, 1, 3, 1000};
			for (size_t c = 0; c < 4; c++) {
				if (len > 1000 && chunks[c] == 1 && li % 2) continue; /* keep it quick */
				mws_parser *p = mws_parser_new((mws_role)role, 0);
				got *g = feed(p, wire, n, chunks[c]);
				if (!(g->result == 0 && g->n == 1 && g->op[0] == MWS_OP_BINARY && g->size[0] == len &&
				      memcmp(g->data[0], payload, len) == 0)) {
					all_ok = 0;
					snprintf(why, sizeof why, "len %zu role %d chunk %zu: r=%d n=%d size=%zu", len, role,
					         chunks[c], g->result, g->n, g->size[0]);
				}
				mws_parser_free(p);
			}
		}
	}
	CHECK("ws.lengths.header_forms", hdr_ok, "%s", why);
	CHECK("ws.lengths.roundtrip_all_splits", all_ok, "%s", why);

	/* the 16-bit and 64-bit header bytes are exactly RFC's */
	uint8_t h[MWS_MAX_HEADER];
	size_t hn = mws_frame_header(h, MWS_OP_BINARY, 1, 256, NULL);
	CHECK("ws.lengths.rfc_256", hn == 4 && h[0] == 0x82 && h[1] == 0x7E && h[2] == 0x01 && h[3] == 0x00, "hn=%zu", hn);
	hn = mws_frame_header(h, MWS_OP_BINARY, 1, 65536, NULL);
	CHECK("ws.lengths.rfc_64k", hn == 10 && h[1] == 0x7F && h[2] == 0 && h[7] == 0x01 && h[8] == 0 && h[9] == 0,
	      "hn=%zu", hn);
	hn = mws_frame_header(h, MWS_OP_TEXT, 0, 5, MASK);
	CHECK("ws.lengths.masked_header", hn == 6 && h[0] == 0x01 && h[1] == 0x85 && memcmp(h + 2, MASK, 4) == 0,
	      "hn=%zu", hn);
	CHECK("ws.frame_header.bad_args", mws_frame_header(h, MWS_OP_PING, 0, 5, NULL) == 0 &&
	      mws_frame_header(h, MWS_OP_PING, 1, 126, NULL) == 0 &&
	      mws_frame_header(h, (mws_opcode)3, 1, 1, NULL) == 0 &&
	      mws_frame_header(h, MWS_OP_BINARY, 1, 1ull << 63, NULL) == 0, "accepted");
}

/* Fragmented messages with control frames interleaved, split at every
 * possible point. */
static void test_fragmentation(void)
{
	uint8_t wire[512];
	size_t n = 0;
	/* text "Hello, κόσμε!" in three fragments, the UTF-8 sequence of 'κ'
	 * split across fragments; a ping and a pong in between */
	const char *text = "Hello, \xce\xba\xe1\xbd\xb9\xcf\x83\xce\xbc\xce\xb5!";
	size_t tl = strlen(text);
	n += raw_frame(wire + n, 0x01, 8, 7, MASK, (const uint8_t *)text, 8);          /* "Hello, " + 0xce */
	n += raw_frame(wire + n, 0x89, 3, 7, MASK, (const uint8_t *)"abc", 3);         /* ping */
	n += raw_frame(wire + n, 0x00, 5, 7, MASK, (const uint8_t *)text + 8, 5);
	n += raw_frame(wire + n, 0x8A, 0, 7, MASK, NULL, 0);                            /* empty pong */
	n += raw_frame(wire + n, 0x80, tl - 13, 7, MASK, (const uint8_t *)text + 13, tl - 13);
	n += raw_frame(wire + n, 0x82, 2, 7, MASK, (const uint8_t *)"\x00\xff", 2);    /* binary */
	n += raw_frame(wire + n, 0x02, 0, 7, MASK, NULL, 0);                            /* empty fragments */
	n += raw_frame(wire + n, 0x80, 0, 7, MASK, NULL, 0);

	int ok = 1;
	char why[200] = "";
	for (size_t split = 0; split <= n; split++) {
		mws_parser *p = mws_parser_new(MWS_SERVER, 0);
		/* feed [0, split) then [split, n) */
		got a, *g = feed(p, wire, split, 0);
		a = *g;
		g = feed(p, wire + split, n - split, 0);
		int ops[6], k = 0;
		for (int i = 0; i < a.n; i++) ops[k++] = a.op[i];
		for (int i = 0; i < g->n && k < 6; i++) ops[k++] = g->op[i];
		int want[6] = {MWS_OP_PING, MWS_OP_PONG, MWS_OP_TEXT, MWS_OP_BINARY, MWS_OP_BINARY};
		if (a.result != 0 || g->result != 0 || k != 5 || memcmp(ops, want, sizeof(int) * 5) != 0) {
			ok = 0;
			snprintf(why, sizeof why, "split %zu: %d events", split, k);
		}
		mws_parser_free(p);
	}
	CHECK("ws.fragments.every_split_same_events", ok, "%s", why);

	mws_parser *p = mws_parser_new(MWS_SERVER, 0);
	got *g = feed(p, wire, n, 1);
	CHECK("ws.fragments.reassembled_bytewise",
	      g->result == 0 && g->n == 5 && g->op[2] == MWS_OP_TEXT && g->size[2] == tl &&
	      memcmp(g->data[2], text, tl) == 0 && g->size[0] == 3 && memcmp(g->data[0], "abc", 3) == 0 &&
	      g->size[1] == 0 && g->size[3] == 2 && g->size[4] == 0, "n=%d r=%d", g->n, g->result);
	mws_parser_free(p);
}

static void test_violations(void)
{
	uint8_t w[256];
	size_t n;
	uint8_t pl[130] = {0};
#define V(name, role, max, want) do { unsigned c_ = violation((role), w, n, (max)); \
	CHECK(name, c_ == (want), "close code %u, want %u", c_, (unsigned)(want)); } while (0)

	n = raw_frame(w, 0x81 | 0x40, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.rsv1", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x81 | 0x20, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.rsv2", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x81 | 0x10, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.rsv3", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x83, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.opcode_3", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x87, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.opcode_7", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x8B, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.opcode_B", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x8F, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.opcode_F", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x81, 1, 7, NULL, (const uint8_t *)"a", 1); V("ws.violation.server_unmasked", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x81, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.client_masked", MWS_CLIENT, 0, 1002);
	n = raw_frame(w, 0x81, 1, 7, NULL, (const uint8_t *)"a", 1); V("ws.violation.client_unmasked_ok", MWS_CLIENT, 0, 0);
	n = raw_frame(w, 0x09, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.ping_not_fin", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x89, 126, 16, MASK, pl, 126); V("ws.violation.ping_126", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x89, 125, 7, MASK, pl, 125); V("ws.violation.ping_125_ok", MWS_SERVER, 0, 0);
	n = raw_frame(w, 0x88, 126, 16, MASK, pl, 126); V("ws.violation.close_126", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x82, 100, 16, MASK, pl, 100); V("ws.violation.nonminimal_16", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x82, 125, 64, MASK, NULL, 0); V("ws.violation.nonminimal_64_small", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x82, 65535, 64, MASK, NULL, 0); V("ws.violation.nonminimal_64", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x82, 1ull << 63, 64, MASK, NULL, 0); V("ws.violation.length_top_bit", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x82, ~0ull, 64, MASK, NULL, 0); V("ws.violation.length_all_ones", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x80, 1, 7, MASK, (const uint8_t *)"a", 1); V("ws.violation.orphan_continuation", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x01, 1, 7, MASK, (const uint8_t *)"a", 1);
	n += raw_frame(w + n, 0x81, 1, 7, MASK, (const uint8_t *)"b", 1); V("ws.violation.text_inside_fragmented", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x02, 1, 7, MASK, (const uint8_t *)"a", 1);
	n += raw_frame(w + n, 0x02, 1, 7, MASK, (const uint8_t *)"b", 1); V("ws.violation.binary_inside_fragmented", MWS_SERVER, 0, 1002);
	n = raw_frame(w, 0x88, 1, 7, MASK, (const uint8_t *)"\x03", 1); V("ws.violation.close_1_byte", MWS_SERVER, 0, 1002);

	unsigned bad_codes[] = {0, 999, 1004, 1005, 1006, 1015, 1016, 2000, 2999, 5000, 65535};
	int bad_ok = 1;
	for (size_t i = 0; i < sizeof bad_codes / sizeof bad_codes[0]; i++) {
		uint8_t c[2] = {(uint8_t)(bad_codes[i] >> 8), (uint8_t)bad_codes[i]};
		n = raw_frame(w, 0x88, 2, 7, MASK, c, 2);
		if (violation(MWS_SERVER, w, n, 0) != 1002) bad_ok = 0;
	}
	CHECK("ws.violation.close_codes_not_on_wire", bad_ok, "a forbidden code was accepted");
	unsigned good_codes[] = {1000, 1001, 1002, 1003, 1007, 1008, 1009, 1010, 1011, 1012, 1013, 1014, 3000, 4999};
	int good_ok = 1;
	for (size_t i = 0; i < sizeof good_codes / sizeof good_codes[0]; i++) {
		uint8_t c[2] = {(uint8_t)(good_codes[i] >> 8), (uint8_t)good_codes[i]};
		n = raw_frame(w, 0x88, 2, 7, MASK, c, 2);
		mws_parser *p = mws_parser_new(MWS_SERVER, 0);
		got *g = feed(p, w, n, 0);
		if (!(g->result == 0 && g->n == 1 && g->op[0] == MWS_OP_CLOSE && g->close_code[0] == good_codes[i]))
			good_ok = 0;
		mws_parser_free(p);
	}
	CHECK("ws.close.valid_codes_accepted", good_ok, "a valid code was rejected");

	n = raw_frame(w, 0x88, 4, 7, MASK, (const uint8_t *)"\x03\xe8\xc0\x80", 4);
	V("ws.violation.close_reason_utf8", MWS_SERVER, 0, 1007);
	n = raw_frame(w, 0x81, 2, 7, MASK, (const uint8_t *)"\xc0\x80", 2); V("ws.violation.text_overlong", MWS_SERVER, 0, 1007);
	n = raw_frame(w, 0x81, 3, 7, MASK, (const uint8_t *)"\xed\xa0\x80", 3); V("ws.violation.text_surrogate", MWS_SERVER, 0, 1007);
	n = raw_frame(w, 0x81, 2, 7, MASK, (const uint8_t *)"\xe2\x82", 2); V("ws.violation.text_truncated", MWS_SERVER, 0, 1007);
	n = raw_frame(w, 0x01, 2, 7, MASK, (const uint8_t *)"\xe2\x82", 2);
	n += raw_frame(w + n, 0x80, 0, 7, MASK, NULL, 0); V("ws.violation.text_fragment_ends_mid_char", MWS_SERVER, 0, 1007);
	n = raw_frame(w, 0x01, 2, 7, MASK, (const uint8_t *)"\xe2\x82", 2);
	n += raw_frame(w + n, 0x80, 1, 7, MASK, (const uint8_t *)"\xac", 1); V("ws.utf8.split_across_fragments_ok", MWS_SERVER, 0, 0);
	n = raw_frame(w, 0x82, 2, 7, MASK, (const uint8_t *)"\xc0\x80", 2); V("ws.utf8.binary_not_checked", MWS_SERVER, 0, 0);

	/* fail-fast: an invalid text prefix fails before the frame is complete */
	n = raw_frame(w, 0x81, 100, 7, MASK, (const uint8_t *)"\xff", 1);
	{
		mws_parser *p = mws_parser_new(MWS_SERVER, 0);
		got *g = feed(p, w, 7, 0); /* header + the first payload byte only */
		CHECK("ws.utf8.fails_early", g->result == MWS_ERROR && g->error_code == 1007, "r=%d", g->result);
		mws_parser_free(p);
	}

	/* size cap: a declared length over the cap fails from the header alone */
	n = raw_frame(w, 0x82, 1001, 16, MASK, NULL, 0);
	V("ws.maxsize.single_frame_header_only", MWS_SERVER, 1000, 1009);
	n = raw_frame(w, 0x82, 1000, 16, MASK, NULL, 0);
	V("ws.maxsize.exactly_at_cap_ok", MWS_SERVER, 1000, 0);
	n = raw_frame(w, 0x82, 3ull << 40, 64, MASK, NULL, 0);
	V("ws.maxsize.huge_default_cap", MWS_SERVER, 0, 1009);
	{
		static uint8_t big[2100];
		static uint8_t junk[700];
		size_t m = raw_frame(big, 0x02, 700, 16, MASK, junk, 700);
		m += raw_frame(big + m, 0x89, 1, 7, MASK, (const uint8_t *)"x", 1);
		m += raw_frame(big + m, 0x00, 300, 16, MASK, junk, 300);
		size_t ok_len = m;
		m += raw_frame(big + m, 0x80, 1, 7, MASK, junk, 1);
		mws_parser *p = mws_parser_new(MWS_SERVER, 1000);
		got *g = feed(p, big, ok_len, 0);
		int first_ok = g->result == 0 && g->n == 1 && g->op[0] == MWS_OP_PING;
		g = feed(p, big + ok_len, m - ok_len, 0);
		CHECK("ws.maxsize.fragments_sum", first_ok && g->result == MWS_ERROR && g->error_code == 1009,
		      "first_ok=%d r=%d code=%u", first_ok, g->result, g->error_code);
		mws_parser_free(p);
	}
#undef V
}

static void test_close_and_builders(void)
{
	uint8_t w[256];
	/* close with a reason, round trip client -> server */
	size_t n = mws_close_frame_write(w, sizeof w, 1001, "going away", MASK);
	mws_parser *p = mws_parser_new(MWS_SERVER, 0);
	mws_event ev;
	size_t used;
	int r = mws_parser_feed(p, w, n, &used, &ev);
	CHECK("ws.close.roundtrip", r == MWS_EVENT && used == n && ev.opcode == MWS_OP_CLOSE && ev.close_code == 1001 &&
	      ev.close_reason_len == 10 && memcmp(ev.close_reason, "going away", 10) == 0 && ev.size == 12,
	      "r=%d code=%u", r, ev.close_code);
	/* nothing after close: ignored and consumed */
	uint8_t junk[5] = {0xff, 0xff, 0xff, 0xff, 0xff};
	r = mws_parser_feed(p, junk, 5, &used, &ev);
	CHECK("ws.close.after_close_ignored", r == MWS_NEED_MORE && used == 5, "r=%d used=%zu", r, used);
	mws_parser_free(p);

	n = mws_close_frame_write(w, sizeof w, 0, NULL, NULL);
	p = mws_parser_new(MWS_CLIENT, 0);
	r = mws_parser_feed(p, w, n, &used, &ev);
	CHECK("ws.close.empty_is_1005", n == 2 && r == MWS_EVENT && ev.close_code == MWS_CLOSE_NO_STATUS &&
	      ev.close_reason && ev.close_reason_len == 0, "n=%zu r=%d code=%u", n, r, ev.close_code);
	mws_parser_free(p);

	/* a long reason is cut at a character boundary: 200 x U+00E9 (2 bytes) */
	char reason[401];
	for (int i = 0; i < 200; i++) { reason[2 * i] = (char)0xc3; reason[2 * i + 1] = (char)0xa9; }
	reason[400] = 0;
	n = mws_close_frame_write(w, sizeof w, 1000, reason, NULL);
	p = mws_parser_new(MWS_CLIENT, 0);
	r = mws_parser_feed(p, w, n, &used, &ev);
	CHECK("ws.close.reason_cut_at_char", r == MWS_EVENT && ev.close_reason_len == 122 && n == 2 + 2 + 122,
	      "r=%d len=%zu n=%zu", r, ev.close_reason_len, n);
	mws_parser_free(p);

	CHECK("ws.close.builder_rejects_1005", mws_close_frame_write(w, sizeof w, 1005, NULL, NULL) == 0 &&
	      mws_close_frame_write(w, sizeof w, 999, NULL, NULL) == 0, "accepted");
	CHECK("ws.frame_write.too_small", mws_frame_write(w, 6, MWS_OP_TEXT, "hello", 5, NULL) == 0 &&
	      mws_frame_write(w, 7, MWS_OP_TEXT, "hello", 5, NULL) == 7, "wrong");
	static uint8_t bigpl[200];
	CHECK("ws.frame_write.control_too_long",
	      mws_frame_write(w, sizeof w, MWS_OP_PING, bigpl, 126, NULL) == 0 &&
	      mws_frame_write(w, sizeof w, MWS_OP_CONTINUATION, "a", 1, NULL) == 0, "accepted");

	/* masking: the builder's bytes on the wire are payload XOR mask */
	n = mws_frame_write(w, sizeof w, MWS_OP_TEXT, "Hello", 5, MASK);
	static const uint8_t rfc[] = {0x81, 0x85, 0x37, 0xfa, 0x21, 0x3d, 0x7f, 0x9f, 0x4d, 0x51, 0x58};
	CHECK("ws.mask.builder_matches_rfc", n == sizeof rfc && memcmp(w, rfc, n) == 0, "n=%zu", n);
	uint8_t d[6] = {1, 2, 3, 4, 5, 6};
	mws_mask(d, 6, MASK, 2);
	CHECK("ws.mask.offset", d[0] == (1 ^ MASK[2]) && d[1] == (2 ^ MASK[3]) && d[2] == (3 ^ MASK[0]), "wrong");
	mws_mask(d, 6, MASK, 2);
	CHECK("ws.mask.involution", d[0] == 1 && d[5] == 6, "wrong");
	/* long buffers (the word-at-a-time path) at every offset and start,
	 * against the RFC's byte formula */
	int mask_ok = 1;
	for (size_t off = 0; off < 4; off++)
		for (size_t start = 0; start < 9; start++) {
			uint8_t x[120], y[120];
			for (int i = 0; i < 120; i++) x[i] = y[i] = (uint8_t)(i * 13 + 7);
			mws_mask(x + start, 100, MASK, off);
			for (size_t i = 0; i < 100; i++) y[start + i] ^= MASK[(off + i) % 4];
			if (memcmp(x, y, 120) != 0) mask_ok = 0;
		}
	CHECK("ws.mask.long_vs_rfc_formula", mask_ok, "word path differs");

	/* growable buffer: several frames, consumed in pieces, parsed back */
	mws_buf b = {0};
	int ok = mws_buf_frame(&b, MWS_OP_TEXT, "{\"a\":1}", 7, NULL) == 0 &&
	         mws_buf_frame(&b, MWS_OP_BINARY, bigpl, 200, NULL) == 0 &&
	         mws_buf_frame(&b, MWS_OP_PONG, "p", 1, NULL) == 0 &&
	         mws_buf_close(&b, 1000, "bye", NULL) == 0 &&
	         mws_buf_frame(&b, MWS_OP_PING, bigpl, 126, NULL) == -1 &&
	         mws_buf_close(&b, 1006, "x", NULL) == -1;
	size_t total = b.size;
	p = mws_parser_new(MWS_CLIENT, 0);
	got *g = feed(p, b.data, 9, 0); /* the text frame */
	int first = g->n == 1 && g->op[0] == MWS_OP_TEXT;
	mws_buf_consume(&b, 9);
	g = feed(p, b.data, b.size, 0);
	CHECK("ws.buf.frames_roundtrip", ok && first && total == 9 + 204 + 3 + 7 && g->n == 3 &&
	      g->op[0] == MWS_OP_BINARY && g->size[0] == 200 && g->op[1] == MWS_OP_PONG && g->op[2] == MWS_OP_CLOSE &&
	      g->close_code[2] == 1000, "ok=%d total=%zu n=%d", ok, total, g->n);
	mws_buf_consume(&b, 1000);
	CHECK("ws.buf.consume_all", b.size == 0, "size %zu", b.size);
	mws_parser_free(p);
	mws_buf_free(&b);
	CHECK("ws.parser.bad_role", mws_parser_new((mws_role)7, 0) == NULL, "created");
}

int main(void)
{
	test_handshake();
	test_utf8();
	test_rfc_examples();
	test_lengths();
	test_fragmentation();
	test_violations();
	test_close_and_builders();
	return CHECK_DONE();
}
