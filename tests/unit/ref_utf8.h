/*
 * ref_utf8.h - a reference UTF-8 validator for the WebSocket tests and the
 * fuzz target: by bit patterns, independent of mws.c's state machine, so
 * a bug there cannot hide behind itself. Rejects overlongs, surrogates,
 * code points over U+10FFFF and truncated sequences.
 */
#ifndef MESHIK_REF_UTF8_H
#define MESHIK_REF_UTF8_H

#include <stddef.h>
#include <stdint.h>

static int ref_utf8_valid(const uint8_t *s, size_t n)
{
	size_t i = 0;
	while (i < n) {
		uint8_t c = s[i];
		size_t len;
		uint32_t cp, min;
		if (c < 0x80) { i++; continue; }
		else if ((c & 0xE0) == 0xC0) { len = 2; cp = c & 0x1F; min = 0x80; }
		else if ((c & 0xF0) == 0xE0) { len = 3; cp = c & 0x0F; min = 0x800; }
		else if ((c & 0xF8) == 0xF0) { len = 4; cp = c & 0x07; min = 0x10000; }
		else return 0;
		if (i + len > n) return 0;
		for (size_t k = 1; k < len; k++) {
			if ((s[i + k] & 0xC0) != 0x80) return 0;
			cp = (cp << 6) | (s[i + k] & 0x3F);
		}
		if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return 0;
		i += len;
	}
	return 1;
}

#endif
