/*
 * mws_driver.c - a command-line face of proto/mws.c for the interop test
 * tests/integration/proto_interop.py, which checks it against an
 * independent implementation (Python's websockets library).
 *
 *   mws_driver accept KEY
 *       prints the Sec-WebSocket-Accept value for KEY.
 *   mws_driver parse server|client MAX_MESSAGE SEED < frames
 *       feeds stdin to a parser in pseudo-random chunks (SEED) and prints
 *       one line per event, "OPCODE HEX CLOSE_CODE" (HEX "-" if empty),
 *       then "ERROR CODE" or "END".
 *   mws_driver build < spec > frames
 *       spec lines: "OPCODE HEX MASK" (HEX "-" for empty, MASK 8 hex digits
 *       or "-" for unmasked) for data/ping/pong frames, written with
 *       mws_frame_write; "close CODE HEX MASK" with mws_close_frame_write
 *       (HEX is the reason, CODE 0 for an empty close).
 *   mws_driver request HOST PATH KEY
 *       prints the client's upgrade request (mws_client_request).
 *   mws_driver check KEY < response_head
 *       prints mws_client_check_response's result and message.
 *   mws_driver upgrade < 5 lines (method, Upgrade, Connection,
 *       Sec-WebSocket-Version, Sec-WebSocket-Key; "-" when absent)
 *       prints mws_check_upgrade's status and, if 0, the accept value.
 */
#include "mws.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static size_t unhex(const char *s, uint8_t *out, size_t cap)
{
	size_t n = 0;
	if (strcmp(s, "-") == 0)
		return 0;
	for (; s[0] && s[1] && n < cap; s += 2) {
		unsigned v;
		if (sscanf(s, "%2x", &v) != 1)
			break;
		out[n++] = (uint8_t)v;
	}
	return n;
}

static void print_hex(const uint8_t *d, size_t n)
{
	if (n == 0)
		fputs("-", stdout);
	for (size_t i = 0; i < n; i++)
		printf("%02x", d[i]);
}

static uint8_t *read_all(FILE *f, size_t *len)
{
	size_t cap = 1 << 16, n = 0;
	uint8_t *b = malloc(cap);
	size_t r;
	while (b && (r = fread(b + n, 1, cap - n, f)) > 0) {
		n += r;
		if (n == cap) {
			uint8_t *nb = realloc(b, cap *= 2);
			if (!nb) {
				free(b);
				return NULL;
			}
			b = nb;
		}
	}
	*len = n;
	return b;
}

static int parse(mws_role role, size_t max, unsigned seed)
{
	size_t len, off = 0;
	uint8_t *data = read_all(stdin, &len);
	mws_parser *p = mws_parser_new(role, max);
	if (!data || !p) {
		free(data);
		mws_parser_free(p);
		return 2;
	}
	srand(seed);
	while (off < len) {
		size_t chunk = (size_t)(rand() % 3 == 0 ? 1 + rand() % 4 : 1 + rand() % 3000);
		size_t n = len - off < chunk ? len - off : chunk;
		const uint8_t *c = data + off;
		off += n;
		while (n > 0) {
			size_t used;
			mws_event ev;
			int r = mws_parser_feed(p, c, n, &used, &ev);
			if (r == MWS_ERROR) {
				printf("ERROR %u\n", mws_parser_close_code(p));
				mws_parser_free(p);
				free(data);
				return 0;
			}
			if (r == MWS_EVENT) {
				printf("%d ", (int)ev.opcode);
				print_hex(ev.data, ev.size);
				printf(" %u\n", ev.close_code);
			}
			c += used;
			n -= used;
		}
	}
	puts("END");
	mws_parser_free(p);
	free(data);
	return 0;
}

static int build(void)
{
	static char line[400100];
	static uint8_t payload[200000], out[200100];
	while (fgets(line, sizeof line, stdin)) {
		static char hex[sizeof line];
		char op[16], mhex[16];
		uint8_t mask[4];
		size_t n;
		int masked;
		if (strncmp(line, "close ", 6) == 0) {
			unsigned code;
			char reason[300];
			if (sscanf(line, "close %u %599s %15s", &code, hex, mhex) != 3)
				return 2;
			masked = unhex(mhex, mask, 4) == 4;
			size_t rl = unhex(hex, (uint8_t *)reason, sizeof reason - 1);
			reason[rl] = 0;
			n = mws_close_frame_write(out, sizeof out, code, reason, masked ? mask : NULL);
		} else {
			if (sscanf(line, "%15s %s %15s", op, hex, mhex) != 3)
				return 2;
			masked = unhex(mhex, mask, 4) == 4;
			size_t pl = unhex(hex, payload, sizeof payload);
			n = mws_frame_write(out, sizeof out, (mws_opcode)atoi(op), payload, pl, masked ? mask : NULL);
		}
		if (n == 0)
			return 3;
		fwrite(out, 1, n, stdout);
	}
	return 0;
}

int main(int argc, char **argv)
{
	if (argc == 3 && strcmp(argv[1], "accept") == 0) {
		char acc[MWS_ACCEPT_LEN + 1];
		if (mws_accept_key(argv[2], acc) != 0)
			return 2;
		puts(acc);
		return 0;
	}
	if (argc == 5 && strcmp(argv[1], "parse") == 0)
		return parse(strcmp(argv[2], "client") == 0 ? MWS_CLIENT : MWS_SERVER,
		             (size_t)strtoull(argv[3], NULL, 10), (unsigned)atoi(argv[4]));
	if (argc == 2 && strcmp(argv[1], "build") == 0)
		return build();
	if (argc == 5 && strcmp(argv[1], "request") == 0) {
		char req[2048];
		if (mws_client_request(req, sizeof req, argv[2], argv[3], argv[4], NULL) < 0)
			return 2;
		fputs(req, stdout);
		return 0;
	}
	if (argc == 3 && strcmp(argv[1], "check") == 0) {
		size_t len;
		char msg[200];
		uint8_t *head = read_all(stdin, &len);
		if (!head)
			return 2;
		int r = mws_client_check_response((const char *)head, mws_http_head_length((const char *)head, len),
		                                  argv[2], msg, sizeof msg);
		printf("%d %s\n", r, msg);
		free(head);
		return 0;
	}
	if (argc == 2 && strcmp(argv[1], "upgrade") == 0) {
		static char h[5][512];
		const char *v[5];
		char msg[200], acc[MWS_ACCEPT_LEN + 1] = "";
		for (int i = 0; i < 5; i++) {
			if (!fgets(h[i], sizeof h[i], stdin))
				return 2;
			h[i][strcspn(h[i], "\r\n")] = '\0';
			v[i] = strcmp(h[i], "-") == 0 ? NULL : h[i];
		}
		int st = mws_check_upgrade(v[0], v[1], v[2], v[3], v[4], msg, sizeof msg);
		if (st == 0)
			mws_accept_key(v[4], acc);
		printf("%d %s\n", st, st ? msg : acc);
		return 0;
	}
	fprintf(stderr, "usage: see the comment at the top of mws_driver.c\n");
	return 2;
}
