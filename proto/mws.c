/*
 * mws.c - RFC 6455 WebSocket: handshake helpers, the incremental frame
 * parser and the frame builders (API and contracts in mws.h).
 *
 * Design of the parser. The caller feeds arbitrary chunks; the parser is a
 * two-state machine (collecting a frame header / copying a frame payload)
 * that never looks further than the bytes it has, so every split of the
 * input gives the same events. The header is gathered byte by byte into a
 * 14-byte array (at most 2 + 8 + 4 bytes), and each rule is checked as soon
 * as the bytes it needs are there: the first two bytes already decide RSV,
 * opcode, FIN-on-control, mask and fragmentation order, and the declared
 * length is checked against the message cap before any payload is stored,
 * so a hostile length can neither allocate nor overflow (lengths are
 * uint64_t and compared by subtraction). Payload bytes are unmasked while
 * they are copied: data frames into the growable message buffer (where
 * fragments are reassembled), control frames into a fixed 125-byte buffer
 * of their own, so a ping arriving between two fragments leaves the
 * message being assembled untouched. Text is validated as UTF-8
 * incrementally (a tiny state machine carried across fragments), so an
 * invalid text message fails at its first bad byte. feed() returns after
 * each complete event, which keeps event payloads valid without copying
 * until the next call.
 */
#include "mws.h"

#include <ctype.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <nettle/base64.h>
#include <nettle/sha1.h>

/* ------------------------------------------------------------------------ */
/* small helpers                                                            */
/* ------------------------------------------------------------------------ */

static void set_msg(char *msg, size_t msg_size, const char *fmt, ...)
{
	va_list ap;
	if (!msg || msg_size == 0)
		return;
	va_start(ap, fmt);
	vsnprintf(msg, msg_size, fmt, ap);
	va_end(ap);
}

static int is_ows(char c) { return c == ' ' || c == '\t'; }

/* Trims optional whitespace from both ends of s[0..*n). */
static const char *trim(const char *s, size_t *n)
{
	while (*n > 0 && is_ows(s[0])) {
		s++;
		(*n)--;
	}
	while (*n > 0 && is_ows(s[*n - 1]))
		(*n)--;
	return s;
}

static int ieq(const char *a, size_t an, const char *b)
{
	size_t bn = strlen(b);
	if (an != bn)
		return 0;
	for (size_t i = 0; i < an; i++)
		if (tolower((unsigned char)a[i]) != tolower((unsigned char)b[i]))
			return 0;
	return 1;
}

/* 1 if the comma-separated list s[0..n) contains `token` (case-insensitive). */
static int has_token(const char *s, size_t n, const char *token)
{
	size_t i = 0;
	while (i <= n) {
		size_t j = i;
		while (j < n && s[j] != ',')
			j++;
		size_t len = j - i;
		const char *t = trim(s + i, &len);
		if (ieq(t, len, token))
			return 1;
		i = j + 1;
	}
	return 0;
}

static int has_token_z(const char *s, const char *token)
{
	return s && has_token(s, strlen(s), token);
}

/* ------------------------------------------------------------------------ */
/* handshake                                                                */
/* ------------------------------------------------------------------------ */

int mws_accept_key(const char *client_key, char out[MWS_ACCEPT_LEN + 1])
{
	struct sha1_ctx ctx;
	uint8_t digest[SHA1_DIGEST_SIZE];
	size_t n;

	out[0] = '\0';
	if (!client_key)
		return -1;
	n = strlen(client_key);
	if (n > 256)
		return -1;
	sha1_init(&ctx);
	sha1_update(&ctx, n, (const uint8_t *)client_key);
	sha1_update(&ctx, strlen(MWS_GUID), (const uint8_t *)MWS_GUID);
	sha1_digest(&ctx, SHA1_DIGEST_SIZE, digest);
	base64_encode_raw(out, SHA1_DIGEST_SIZE, digest);
	out[MWS_ACCEPT_LEN] = '\0';
	return 0;
}

/* 1 if key[0..n) is base64 that decodes to exactly 16 bytes. */
static int key_valid(const char *key, size_t n)
{
	struct base64_decode_ctx ctx;
	uint8_t raw[BASE64_DECODE_LENGTH(MWS_KEY_LEN)];
	size_t raw_len = sizeof raw;

	if (n != MWS_KEY_LEN || key[22] != '=' || key[23] != '=')
		return 0;
	/* nettle's decoder skips whitespace; a key has none. */
	for (size_t i = 0; i < 22; i++) {
		unsigned char c = (unsigned char)key[i];
		if (!(isalnum(c) || c == '+' || c == '/'))
			return 0;
	}
	base64_decode_init(&ctx);
	if (!base64_decode_update(&ctx, &raw_len, raw, n, key))
		return 0;
	if (!base64_decode_final(&ctx))
		return 0;
	return raw_len == 16;
}

int mws_check_upgrade(const char *method, const char *upgrade,
                      const char *connection, const char *version,
                      const char *key, char *msg, size_t msg_size)
{
	size_t n;
	const char *t;

	if (msg && msg_size)
		msg[0] = '\0';
	if (!method || strcmp(method, "GET") != 0) {
		set_msg(msg, msg_size, "a WebSocket upgrade must use GET");
		return 405;
	}
	if (!has_token_z(upgrade, "websocket")) {
		set_msg(msg, msg_size, "this endpoint needs a WebSocket upgrade (Upgrade: websocket)");
		return 426;
	}
	if (!has_token_z(connection, "upgrade")) {
		set_msg(msg, msg_size, "the Connection header must contain \"Upgrade\"");
		return 400;
	}
	n = version ? strlen(version) : 0;
	t = version ? trim(version, &n) : NULL;
	if (!t || n != 2 || memcmp(t, "13", 2) != 0) {
		set_msg(msg, msg_size, "unsupported Sec-WebSocket-Version (only 13 is supported)");
		return 426;
	}
	n = key ? strlen(key) : 0;
	t = key ? trim(key, &n) : NULL;
	if (!t || !key_valid(t, n)) {
		set_msg(msg, msg_size, "Sec-WebSocket-Key must be base64 of 16 bytes");
		return 400;
	}
	return 0;
}

void mws_client_key(const uint8_t random16[16], char out[MWS_KEY_LEN + 1])
{
	base64_encode_raw(out, 16, random16);
	out[MWS_KEY_LEN] = '\0';
}

static int has_crlf(const char *s)
{
	return strchr(s, '\r') != NULL || strchr(s, '\n') != NULL;
}

int mws_client_request(char *buf, size_t size, const char *host,
                       const char *path, const char *key,
                       const char *extra_headers)
{
	int n;
	if (!buf || size == 0 || !host || !path || !key)
		return -1;
	if (has_crlf(host) || has_crlf(path) || has_crlf(key) || path[0] == '\0')
		return -1;
	n = snprintf(buf, size,
	             "GET %s HTTP/1.1\r\n"
	             "Host: %s\r\n"
	             "Upgrade: websocket\r\n"
	             "Connection: Upgrade\r\n"
	             "Sec-WebSocket-Key: %s\r\n"
	             "Sec-WebSocket-Version: 13\r\n"
	             "%s"
	             "\r\n",
	             path, host, key, extra_headers ? extra_headers : "");
	if (n < 0 || (size_t)n >= size) {
		buf[0] = '\0';
		return -1;
	}
	return n;
}

size_t mws_http_head_length(const char *buf, size_t len)
{
	if (!buf)
		return 0;
	for (size_t i = 3; i < len; i++)
		if (buf[i] == '\n' && buf[i - 1] == '\r' && buf[i - 2] == '\n' && buf[i - 3] == '\r')
			return i + 1;
	return 0;
}

const char *mws_http_header(const char *head, size_t len, const char *name,
                            size_t *value_len)
{
	size_t i = 0, name_len;
	if (!head || !name)
		return NULL;
	name_len = strlen(name);
	/* skip the first line */
	while (i + 1 < len && !(head[i] == '\r' && head[i + 1] == '\n'))
		i++;
	i += 2;
	while (i < len) {
		size_t start = i, end, colon;
		while (i + 1 < len && !(head[i] == '\r' && head[i + 1] == '\n'))
			i++;
		end = (i + 1 < len) ? i : len;
		i = end + 2;
		if (end == start)
			break; /* blank line: end of head */
		colon = start;
		while (colon < end && head[colon] != ':')
			colon++;
		if (colon == end)
			continue;
		if (colon - start == name_len && ieq(head + start, name_len, name)) {
			size_t vn = end - colon - 1;
			const char *v = trim(head + colon + 1, &vn);
			if (value_len)
				*value_len = vn;
			return v;
		}
	}
	return NULL;
}

int mws_client_check_response(const char *head, size_t len, const char *key,
                              char *msg, size_t msg_size)
{
	char expect[MWS_ACCEPT_LEN + 1];
	const char *v;
	size_t vn, line_len = 0;
	int status;

	if (msg && msg_size)
		msg[0] = '\0';
	if (!head || !key) {
		set_msg(msg, msg_size, "no response");
		return -1;
	}
	while (line_len < len && head[line_len] != '\r' && head[line_len] != '\n')
		line_len++;
	if (line_len < 12 || memcmp(head, "HTTP/1.", 7) != 0 || head[8] != ' ' ||
	    !isdigit((unsigned char)head[9]) || !isdigit((unsigned char)head[10]) ||
	    !isdigit((unsigned char)head[11]) || (line_len > 12 && head[12] != ' ')) {
		set_msg(msg, msg_size, "malformed HTTP status line");
		return -1;
	}
	status = (head[9] - '0') * 100 + (head[10] - '0') * 10 + (head[11] - '0');
	if (status != 101) {
		set_msg(msg, msg_size, "server refused the upgrade: %.*s",
		        (int)(line_len > 80 ? 80 : line_len), head);
		return status < 100 ? -1 : status;
	}
	if (head[7] != '1') {
		set_msg(msg, msg_size, "101 response is not HTTP/1.1");
		return -1;
	}
	v = mws_http_header(head, len, "Upgrade", &vn);
	if (!v || !has_token(v, vn, "websocket")) {
		set_msg(msg, msg_size, "101 response without Upgrade: websocket");
		return -1;
	}
	v = mws_http_header(head, len, "Connection", &vn);
	if (!v || !has_token(v, vn, "upgrade")) {
		set_msg(msg, msg_size, "101 response without Connection: Upgrade");
		return -1;
	}
	if (mws_accept_key(key, expect) != 0) {
		set_msg(msg, msg_size, "bad key");
		return -1;
	}
	v = mws_http_header(head, len, "Sec-WebSocket-Accept", &vn);
	if (!v || vn != MWS_ACCEPT_LEN || memcmp(v, expect, MWS_ACCEPT_LEN) != 0) {
		set_msg(msg, msg_size, "wrong or missing Sec-WebSocket-Accept");
		return -1;
	}
	if (mws_http_header(head, len, "Sec-WebSocket-Extensions", &vn) && vn > 0) {
		set_msg(msg, msg_size, "server selected an extension that was not requested");
		return -1;
	}
	if (mws_http_header(head, len, "Sec-WebSocket-Protocol", &vn) && vn > 0) {
		set_msg(msg, msg_size, "server selected a subprotocol that was not requested");
		return -1;
	}
	return 0;
}

/* ------------------------------------------------------------------------ */
/* UTF-8                                                                    */
/* ------------------------------------------------------------------------ */

/* Incremental validator state: `need` continuation bytes still expected;
 * the next one must lie in [lo, hi] (the first continuation byte's range
 * is narrowed to exclude overlongs, surrogates and > U+10FFFF; later ones
 * are 80..BF). */
typedef struct utf8_state {
	uint8_t need, lo, hi;
} utf8_state;

/* Returns 1 if s[0..n) continues a valid sequence, 0 at the first bad byte. */
static int utf8_step(utf8_state *st, const uint8_t *s, size_t n)
{
	for (size_t i = 0; i < n; i++) {
		uint8_t c;
		/* ASCII fast path: 8 bytes without a high bit at once */
		while (!st->need && i + 8 <= n) {
			uint64_t x;
			memcpy(&x, s + i, 8);
			if (x & 0x8080808080808080ull)
				break;
			i += 8;
		}
		if (i >= n)
			break;
		c = s[i];
		if (st->need) {
			if (c < st->lo || c > st->hi)
				return 0;
			st->need--;
			st->lo = 0x80;
			st->hi = 0xBF;
			continue;
		}
		if (c < 0x80)
			continue;
		st->lo = 0x80;
		st->hi = 0xBF;
		if (c >= 0xC2 && c <= 0xDF) {
			st->need = 1;
		} else if (c >= 0xE0 && c <= 0xEF) {
			st->need = 2;
			if (c == 0xE0)
				st->lo = 0xA0; /* overlong */
			else if (c == 0xED)
				st->hi = 0x9F; /* surrogates */
		} else if (c >= 0xF0 && c <= 0xF4) {
			st->need = 3;
			if (c == 0xF0)
				st->lo = 0x90; /* overlong */
			else if (c == 0xF4)
				st->hi = 0x8F; /* > U+10FFFF */
		} else {
			return 0; /* 80..C1 (stray continuation, overlong 2-byte), F5..FF */
		}
	}
	return 1;
}

int mws_utf8_valid(const uint8_t *s, size_t n)
{
	utf8_state st = {0, 0x80, 0xBF};
	if (!s)
		return n == 0;
	return utf8_step(&st, s, n) && st.need == 0;
}

/* ------------------------------------------------------------------------ */
/* parser                                                                   */
/* ------------------------------------------------------------------------ */

enum { ST_HEADER, ST_PAYLOAD, ST_CLOSED, ST_FAILED };

struct mws_parser {
	mws_role role;
	size_t max_message;
	int state;

	/* the frame being read */
	uint8_t hdr[MWS_MAX_HEADER];
	size_t hdr_have, hdr_need;
	int fin, opcode, masked;
	uint8_t mask[4];
	uint64_t frame_len, frame_done;

	/* the data message being assembled */
	int msg_active;      /* a fragmented message is in progress */
	int msg_opcode;      /* TEXT or BINARY */
	uint8_t *msg;
	size_t msg_len, msg_cap;
	utf8_state utf8;

	/* the control frame being read */
	uint8_t ctl[MWS_MAX_CONTROL];
	size_t ctl_len;

	uint16_t close_code;
	char error[MWS_MAX_CLOSE_REASON + 1];
};

static const uint8_t empty_payload[1] = {0};

mws_parser *mws_parser_new(mws_role role, size_t max_message)
{
	mws_parser *p;
	if (role != MWS_SERVER && role != MWS_CLIENT)
		return NULL;
	p = calloc(1, sizeof *p);
	if (!p)
		return NULL;
	p->role = role;
	p->max_message = max_message ? max_message : MWS_DEFAULT_MAX_MESSAGE;
	p->state = ST_HEADER;
	p->hdr_need = 2;
	return p;
}

void mws_parser_free(mws_parser *p)
{
	if (!p)
		return;
	free(p->msg);
	free(p);
}

uint16_t mws_parser_close_code(const mws_parser *p)
{
	return p && p->state == ST_FAILED ? p->close_code : 0;
}

const char *mws_parser_error(const mws_parser *p)
{
	return p && p->state == ST_FAILED ? p->error : "";
}

int mws_close_code_valid(unsigned code)
{
	return (code >= 1000 && code <= 1003) || (code >= 1007 && code <= 1014) ||
	       (code >= 3000 && code <= 4999);
}

static int fail(mws_parser *p, uint16_t code, const char *fmt, ...)
{
	va_list ap;
	p->state = ST_FAILED;
	p->close_code = code;
	va_start(ap, fmt);
	vsnprintf(p->error, sizeof p->error, fmt, ap);
	va_end(ap);
	return MWS_ERROR;
}

static int is_control(int op) { return op >= 0x8; }

/* Checks the first two header bytes; sets hdr_need. */
static int header_start(mws_parser *p)
{
	uint8_t b0 = p->hdr[0], b1 = p->hdr[1];
	int op = b0 & 0x0F;
	unsigned len7 = b1 & 0x7F;

	p->fin = (b0 & 0x80) != 0;
	p->opcode = op;
	p->masked = (b1 & 0x80) != 0;
	if (b0 & 0x70)
		return fail(p, MWS_CLOSE_PROTOCOL, "reserved bits set (no extension negotiated)");
	if (!(op <= 0x2 || (op >= 0x8 && op <= 0xA)))
		return fail(p, MWS_CLOSE_PROTOCOL, "unknown opcode 0x%X", (unsigned)op);
	if (p->role == MWS_SERVER && !p->masked)
		return fail(p, MWS_CLOSE_PROTOCOL, "client frame not masked");
	if (p->role == MWS_CLIENT && p->masked)
		return fail(p, MWS_CLOSE_PROTOCOL, "server frame masked");
	if (is_control(op)) {
		if (!p->fin)
			return fail(p, MWS_CLOSE_PROTOCOL, "fragmented control frame");
		if (len7 > MWS_MAX_CONTROL)
			return fail(p, MWS_CLOSE_PROTOCOL, "control frame payload over 125 bytes");
	} else if (op == MWS_OP_CONTINUATION) {
		if (!p->msg_active)
			return fail(p, MWS_CLOSE_PROTOCOL, "continuation frame without a message to continue");
	} else if (p->msg_active) {
		return fail(p, MWS_CLOSE_PROTOCOL, "new message while a fragmented message is in progress");
	}
	p->hdr_need = 2 + (len7 == 126 ? 2 : len7 == 127 ? 8 : 0) + (p->masked ? 4 : 0);
	return MWS_NEED_MORE;
}

/* All header bytes are in: decodes length and mask, checks the size cap. */
static int header_end(mws_parser *p)
{
	unsigned len7 = p->hdr[1] & 0x7F;
	size_t at = 2;
	uint64_t len = len7;

	if (len7 == 126) {
		len = ((uint64_t)p->hdr[2] << 8) | p->hdr[3];
		at = 4;
		if (len < 126)
			return fail(p, MWS_CLOSE_PROTOCOL, "non-minimal 16-bit length %u", (unsigned)len);
	} else if (len7 == 127) {
		len = 0;
		for (int i = 0; i < 8; i++)
			len = (len << 8) | p->hdr[2 + i];
		at = 10;
		if (len >> 63)
			return fail(p, MWS_CLOSE_PROTOCOL, "64-bit length with the top bit set");
		if (len < 65536)
			return fail(p, MWS_CLOSE_PROTOCOL, "non-minimal 64-bit length %llu",
			            (unsigned long long)len);
	}
	if (p->masked)
		memcpy(p->mask, p->hdr + at, 4);
	p->frame_len = len;
	p->frame_done = 0;

	if (is_control(p->opcode)) {
		p->ctl_len = 0;
	} else {
		size_t already = p->opcode == MWS_OP_CONTINUATION ? p->msg_len : 0;
		if (len > (uint64_t)(p->max_message - already))
			return fail(p, MWS_CLOSE_TOO_BIG, "message over the %zu-byte limit",
			            p->max_message);
		if (p->opcode != MWS_OP_CONTINUATION) {
			/* a new message: drop a big buffer left by an earlier one */
			if (p->msg_cap > (1u << 20)) {
				free(p->msg);
				p->msg = NULL;
				p->msg_cap = 0;
			}
			p->msg_active = 1;
			p->msg_opcode = p->opcode;
			p->msg_len = 0;
			p->utf8.need = 0;
			p->utf8.lo = 0x80;
			p->utf8.hi = 0xBF;
		}
	}
	p->state = ST_PAYLOAD;
	p->hdr_have = 0;
	p->hdr_need = 2;
	return MWS_NEED_MORE;
}

/* Makes room for `extra` more message bytes (within max_message). */
static int msg_reserve(mws_parser *p, size_t extra)
{
	size_t want = p->msg_len + extra, cap;
	uint8_t *m;
	if (want <= p->msg_cap)
		return 0;
	cap = p->msg_cap ? p->msg_cap : 256;
	while (cap < want)
		cap = cap > p->max_message / 2 ? p->max_message : cap * 2;
	if (cap < want)
		cap = want;
	m = realloc(p->msg, cap);
	if (!m)
		return -1;
	p->msg = m;
	p->msg_cap = cap;
	return 0;
}

static void unmask(mws_parser *p, uint8_t *dst, size_t n)
{
	if (p->masked)
		mws_mask(dst, n, p->mask, (size_t)(p->frame_done & 3));
}

/* The current frame's payload is complete. */
static int frame_end(mws_parser *p, mws_event *ev)
{
	p->state = ST_HEADER;
	memset(ev, 0, sizeof *ev);
	if (is_control(p->opcode)) {
		ev->opcode = (mws_opcode)p->opcode;
		ev->data = p->ctl_len ? p->ctl : empty_payload;
		ev->size = p->ctl_len;
		if (p->opcode == MWS_OP_CLOSE) {
			if (p->ctl_len == 1)
				return fail(p, MWS_CLOSE_PROTOCOL, "close frame with a 1-byte payload");
			if (p->ctl_len == 0) {
				ev->close_code = MWS_CLOSE_NO_STATUS;
				ev->close_reason = "";
			} else {
				unsigned code = ((unsigned)p->ctl[0] << 8) | p->ctl[1];
				if (!mws_close_code_valid(code))
					return fail(p, MWS_CLOSE_PROTOCOL, "close code %u not allowed", code);
				if (!mws_utf8_valid(p->ctl + 2, p->ctl_len - 2))
					return fail(p, MWS_CLOSE_INVALID_DATA, "close reason is not valid UTF-8");
				ev->close_code = (uint16_t)code;
				ev->close_reason = (const char *)p->ctl + 2;
				ev->close_reason_len = p->ctl_len - 2;
			}
			p->state = ST_CLOSED;
		}
		return MWS_EVENT;
	}
	if (!p->fin)
		return MWS_NEED_MORE;
	if (p->msg_opcode == MWS_OP_TEXT && p->utf8.need)
		return fail(p, MWS_CLOSE_INVALID_DATA, "text message ends inside a UTF-8 sequence");
	p->msg_active = 0;
	ev->opcode = (mws_opcode)p->msg_opcode;
	ev->data = p->msg_len ? p->msg : empty_payload;
	ev->size = p->msg_len;
	return MWS_EVENT;
}

int mws_parser_feed(mws_parser *p, const uint8_t *data, size_t len,
                    size_t *consumed, mws_event *ev)
{
	size_t i = 0;
	int r;

	*consumed = 0;
	if (!p || (!data && len))
		return MWS_ERROR;
	if (p->state == ST_FAILED)
		return MWS_ERROR;
	if (p->state == ST_CLOSED) {
		*consumed = len;
		return MWS_NEED_MORE;
	}
	while (i < len || (p->state == ST_PAYLOAD && p->frame_done == p->frame_len)) {
		if (p->state == ST_HEADER) {
			p->hdr[p->hdr_have++] = data[i++];
			if (p->hdr_have == 2) {
				r = header_start(p);
				if (r != MWS_NEED_MORE)
					goto out;
			}
			if (p->hdr_have == p->hdr_need) {
				r = header_end(p);
				if (r != MWS_NEED_MORE)
					goto out;
			}
			continue;
		}
		/* ST_PAYLOAD */
		{
			uint64_t left = p->frame_len - p->frame_done;
			size_t n = len - i;
			if ((uint64_t)n > left)
				n = (size_t)left;
			if (n > 0) {
				uint8_t *dst;
				if (is_control(p->opcode)) {
					dst = p->ctl + p->ctl_len;
					memcpy(dst, data + i, n);
					unmask(p, dst, n);
					p->ctl_len += n;
				} else {
					if (msg_reserve(p, n) != 0) {
						r = fail(p, MWS_CLOSE_INTERNAL, "out of memory");
						goto out;
					}
					dst = p->msg + p->msg_len;
					memcpy(dst, data + i, n);
					unmask(p, dst, n);
					p->msg_len += n;
					if (p->msg_opcode == MWS_OP_TEXT && !utf8_step(&p->utf8, dst, n)) {
						r = fail(p, MWS_CLOSE_INVALID_DATA, "text message is not valid UTF-8");
						i += n;
						goto out;
					}
				}
				i += n;
				p->frame_done += n;
			}
			if (p->frame_done == p->frame_len) {
				r = frame_end(p, ev);
				if (r != MWS_NEED_MORE)
					goto out;
			}
		}
	}
	r = MWS_NEED_MORE;
out:
	*consumed = r == MWS_ERROR ? 0 : i;
	return r;
}

/* ------------------------------------------------------------------------ */
/* frame builders                                                           */
/* ------------------------------------------------------------------------ */

static int opcode_known(int op)
{
	return op == MWS_OP_CONTINUATION || op == MWS_OP_TEXT || op == MWS_OP_BINARY ||
	       op == MWS_OP_CLOSE || op == MWS_OP_PING || op == MWS_OP_PONG;
}

size_t mws_frame_size(size_t payload_len, int masked)
{
	size_t h = payload_len < 126 ? 2 : payload_len < 65536 ? 4 : 10;
	return h + (masked ? 4 : 0) + payload_len;
}

size_t mws_frame_header(uint8_t out[MWS_MAX_HEADER], mws_opcode op, int fin,
                        uint64_t len, const uint8_t mask[4])
{
	size_t at;
	if (!out || !opcode_known((int)op) || (fin != 0 && fin != 1) || (len >> 63))
		return 0;
	if (is_control((int)op) && (!fin || len > MWS_MAX_CONTROL))
		return 0;
	out[0] = (uint8_t)((fin ? 0x80 : 0) | (int)op);
	if (len < 126) {
		out[1] = (uint8_t)len;
		at = 2;
	} else if (len < 65536) {
		out[1] = 126;
		out[2] = (uint8_t)(len >> 8);
		out[3] = (uint8_t)len;
		at = 4;
	} else {
		out[1] = 127;
		for (int i = 0; i < 8; i++)
			out[2 + i] = (uint8_t)(len >> (56 - 8 * i));
		at = 10;
	}
	if (mask) {
		out[1] |= 0x80;
		memcpy(out + at, mask, 4);
		at += 4;
	}
	return at;
}

void mws_mask(uint8_t *data, size_t n, const uint8_t mask[4], size_t offset)
{
	/* 8 bytes at a time: the mask pattern has period 4, so one 8-byte
	 * word of it (built byte by byte: endian-neutral) fits every step */
	uint8_t pattern[8];
	uint64_t w;
	size_t i = 0;
	for (int k = 0; k < 8; k++)
		pattern[k] = mask[(offset + (size_t)k) & 3];
	memcpy(&w, pattern, 8);
	for (; i + 8 <= n; i += 8) {
		uint64_t x;
		memcpy(&x, data + i, 8);
		x ^= w;
		memcpy(data + i, &x, 8);
	}
	for (; i < n; i++)
		data[i] ^= mask[(offset + i) & 3];
}

size_t mws_frame_write(uint8_t *out, size_t out_size, mws_opcode op,
                       const void *payload, size_t len, const uint8_t mask[4])
{
	uint8_t hdr[MWS_MAX_HEADER];
	size_t h;
	if (!out || (len && !payload) || op == MWS_OP_CONTINUATION)
		return 0;
	h = mws_frame_header(hdr, op, 1, len, mask);
	if (h == 0 || out_size < h || out_size - h < len)
		return 0;
	if (len) {
		memmove(out + h, payload, len); /* first: payload may overlap out */
		if (mask)
			mws_mask(out + h, len, mask, 0);
	}
	memcpy(out, hdr, h);
	return h + len;
}

/* Builds a close payload into pl[125]; returns its length or -1. */
static int close_payload(uint8_t pl[MWS_MAX_CONTROL], unsigned code, const char *reason)
{
	size_t n;
	if (code == 0)
		return 0;
	if (!mws_close_code_valid(code))
		return -1;
	pl[0] = (uint8_t)(code >> 8);
	pl[1] = (uint8_t)code;
	n = reason ? strlen(reason) : 0;
	if (n > MWS_MAX_CLOSE_REASON) {
		n = MWS_MAX_CLOSE_REASON;
		/* back up to a character boundary */
		while (n > 0 && ((unsigned char)reason[n] & 0xC0) == 0x80)
			n--;
	}
	if (n)
		memcpy(pl + 2, reason, n);
	return (int)(2 + n);
}

size_t mws_close_frame_write(uint8_t *out, size_t out_size, unsigned code,
                             const char *reason, const uint8_t mask[4])
{
	uint8_t pl[MWS_MAX_CONTROL];
	int n = close_payload(pl, code, reason);
	if (n < 0)
		return 0;
	return mws_frame_write(out, out_size, MWS_OP_CLOSE, pl, (size_t)n, mask);
}

static int buf_reserve(mws_buf *b, size_t extra)
{
	size_t cap;
	uint8_t *d;
	if (extra > SIZE_MAX - b->size)
		return -1;
	if (b->size + extra <= b->capacity)
		return 0;
	cap = b->capacity ? b->capacity : 256;
	while (cap < b->size + extra)
		cap = cap > SIZE_MAX / 2 ? SIZE_MAX : cap * 2;
	d = realloc(b->data, cap);
	if (!d)
		return -1;
	b->data = d;
	b->capacity = cap;
	return 0;
}

int mws_buf_frame(mws_buf *b, mws_opcode op, const void *payload, size_t len,
                  const uint8_t mask[4])
{
	size_t need, n;
	if (!b || (len && !payload) || len > SIZE_MAX - MWS_MAX_HEADER)
		return -1;
	need = mws_frame_size(len, mask != NULL);
	if (buf_reserve(b, need) != 0)
		return -1;
	n = mws_frame_write(b->data + b->size, b->capacity - b->size, op, payload, len, mask);
	if (n == 0)
		return -1;
	b->size += n;
	return 0;
}

int mws_buf_close(mws_buf *b, unsigned code, const char *reason, const uint8_t mask[4])
{
	uint8_t pl[MWS_MAX_CONTROL];
	int n = close_payload(pl, code, reason);
	if (n < 0)
		return -1;
	return mws_buf_frame(b, MWS_OP_CLOSE, pl, (size_t)n, mask);
}

void mws_buf_consume(mws_buf *b, size_t n)
{
	if (!b)
		return;
	if (n >= b->size) {
		b->size = 0;
		return;
	}
	memmove(b->data, b->data + n, b->size - n);
	b->size -= n;
}

void mws_buf_free(mws_buf *b)
{
	if (!b)
		return;
	free(b->data);
	b->data = NULL;
	b->size = b->capacity = 0;
}
