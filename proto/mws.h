/*
 * mws.h - RFC 6455 WebSocket for both roles (server in meshikd, client in
 * the C client library): the opening handshake, an incremental frame
 * parser and frame builders. No sockets and no HTTP server here: the caller
 * moves bytes, this module only computes and checks them.
 *
 * What is supported: protocol version 13, no extensions (RSV bits must be
 * 0), no subprotocols. Text messages are validated as UTF-8.
 *
 * Conventions:
 *   - Functions returning int return 0 on success and a negative value (or,
 *     where documented, an HTTP status) on failure.
 *   - Message buffers `msg` of `msg_size` bytes receive a one-line
 *     NUL-terminated explanation (truncated to fit); msg may be NULL.
 *   - No global state; every function is reentrant. A parser is not
 *     thread-safe; distinct parsers are independent.
 *   - Decoding functions are safe on untrusted input of any length.
 */
#ifndef MWS_H
#define MWS_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------------ */
/* Constants                                                                */
/* ------------------------------------------------------------------------ */

#define MWS_GUID "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
#define MWS_KEY_LEN 24          /* Sec-WebSocket-Key: base64 of 16 bytes */
#define MWS_ACCEPT_LEN 28       /* Sec-WebSocket-Accept: base64 of SHA-1 (20 bytes) */
#define MWS_MAX_HEADER 14       /* largest frame header: 2 + 8 length + 4 mask */
#define MWS_MAX_CONTROL 125     /* largest control frame payload */
#define MWS_MAX_CLOSE_REASON 123 /* largest close reason (125 - 2 code bytes) */
#define MWS_DEFAULT_MAX_MESSAGE (16u * 1024u * 1024u) /* 16 MiB */

typedef enum mws_role {
	MWS_SERVER = 0, /* receives masked frames, sends unmasked ones */
	MWS_CLIENT = 1  /* receives unmasked frames, sends masked ones */
} mws_role;

typedef enum mws_opcode {
	MWS_OP_CONTINUATION = 0x0,
	MWS_OP_TEXT = 0x1,
	MWS_OP_BINARY = 0x2,
	MWS_OP_CLOSE = 0x8,
	MWS_OP_PING = 0x9,
	MWS_OP_PONG = 0xA
} mws_opcode;

/* Close codes (RFC 6455 section 7.4.1). */
#define MWS_CLOSE_NORMAL         1000
#define MWS_CLOSE_GOING_AWAY     1001 /* server shutting down, session deleted */
#define MWS_CLOSE_PROTOCOL       1002 /* protocol violation */
#define MWS_CLOSE_UNSUPPORTED    1003 /* a data type the endpoint does not accept */
#define MWS_CLOSE_NO_STATUS      1005 /* never on the wire: close frame had no code */
#define MWS_CLOSE_ABNORMAL       1006 /* never on the wire: connection dropped */
#define MWS_CLOSE_INVALID_DATA   1007 /* invalid UTF-8 in a text message or close reason */
#define MWS_CLOSE_POLICY         1008 /* policy violation (e.g. bad token) */
#define MWS_CLOSE_TOO_BIG        1009 /* message over the size cap */
#define MWS_CLOSE_EXTENSION      1010 /* client: expected extension missing */
#define MWS_CLOSE_INTERNAL       1011 /* unexpected server condition */

/* ------------------------------------------------------------------------ */
/* Opening handshake (mws_handshake in mws.c)                               */
/* ------------------------------------------------------------------------ */

/*
 * Computes the Sec-WebSocket-Accept value for a client's Sec-WebSocket-Key:
 * base64(SHA-1(key + MWS_GUID)). The key is used as given (the caller trims
 * surrounding whitespace); it must be non-NULL and at most 256 bytes.
 * Writes MWS_ACCEPT_LEN characters and a NUL to out.
 * Returns 0, or -1 on a NULL or over-long key (out is then "").
 * Example: "dGhlIHNhbXBsZSBub25jZQ==" -> "s3pPLMBiTxaQ9kVdBk1rp+xOo2s=".
 */
int mws_accept_key(const char *client_key, char out[MWS_ACCEPT_LEN + 1]);

/*
 * Server: validates a client's upgrade request, given the request method
 * and the values of its headers (NULL when the header is absent; values as
 * the HTTP server reports them, surrounding spaces and tabs are ignored).
 * Checks, in this order:
 *   method is "GET"                                      else 405
 *   Upgrade has the token "websocket" (case-insensitive) else 426
 *   Connection has the token "upgrade" (a comma-separated
 *     token list, case-insensitive)                      else 400
 *   Sec-WebSocket-Version is exactly "13"                else 426
 *   Sec-WebSocket-Key is base64 of exactly 16 bytes      else 400
 * Returns 0 when the request is a valid upgrade, else the HTTP status to
 * answer with (405, 426 or 400) and an explanation in msg. With 426 the
 * answer should carry `Sec-WebSocket-Version: 13` (RFC 6455 4.4); the
 * error codes of PROTOCOL.md are: 405 method_not_allowed, 426
 * upgrade_required, 400 bad_request.
 */
int mws_check_upgrade(const char *method, const char *upgrade,
                      const char *connection, const char *version,
                      const char *key, char *msg, size_t msg_size);

/* Client: encodes 16 caller-supplied random bytes as a Sec-WebSocket-Key
 * (MWS_KEY_LEN characters and a NUL). */
void mws_client_key(const uint8_t random16[16], char out[MWS_KEY_LEN + 1]);

/*
 * Client: writes the upgrade request
 *   GET <path> HTTP/1.1\r\n Host: <host>\r\n Upgrade: websocket\r\n
 *   Connection: Upgrade\r\n Sec-WebSocket-Key: <key>\r\n
 *   Sec-WebSocket-Version: 13\r\n <extra_headers> \r\n
 * into buf (capacity size, NUL-terminated). path is the request target
 * including any query ("/v1/sessions/s1/ws?token=T"), already
 * percent-encoded; host is "host:port". extra_headers may be NULL, else it
 * is copied verbatim and must be complete "Name: value\r\n" lines.
 * None of host, path, key may contain CR or LF; path must not be empty.
 * Returns the request length (excluding the NUL), or -1 if an argument is
 * NULL/invalid or the request does not fit.
 */
int mws_client_request(char *buf, size_t size, const char *host,
                       const char *path, const char *key,
                       const char *extra_headers);

/*
 * Finds the end of an HTTP head (status/request line plus headers) in the
 * first len bytes of buf: returns the number of bytes up to and including
 * the blank line "\r\n\r\n", or 0 if it has not been received yet.
 */
size_t mws_http_head_length(const char *buf, size_t len);

/*
 * Finds header `name` (case-insensitive) in an HTTP head of len bytes (as
 * delimited by mws_http_head_length; lines end with CRLF, the first line is
 * skipped). Returns a pointer to the value with surrounding spaces/tabs
 * removed and its length in *value_len, or NULL if absent. The value is not
 * NUL-terminated. The first occurrence wins.
 */
const char *mws_http_header(const char *head, size_t len, const char *name,
                            size_t *value_len);

/*
 * Client: validates the server's answer to the upgrade request. head/len is
 * the HTTP head (as delimited by mws_http_head_length), key the
 * Sec-WebSocket-Key that was sent. Checks: status line "HTTP/1.1 101",
 * Upgrade has "websocket", Connection has "upgrade",
 * Sec-WebSocket-Accept equals mws_accept_key(key), no
 * Sec-WebSocket-Extensions and no Sec-WebSocket-Protocol (none requested).
 * Returns 0 on success; the HTTP status (> 0, e.g. 401, 404) if the server
 * answered with a status other than 101 (the body after the head is then
 * usually a PROTOCOL.md error JSON); -1 if the head is malformed or a check
 * fails. msg explains any failure.
 */
int mws_client_check_response(const char *head, size_t len, const char *key,
                              char *msg, size_t msg_size);

/* ------------------------------------------------------------------------ */
/* UTF-8                                                                    */
/* ------------------------------------------------------------------------ */

/* Returns 1 if s[0..n) is well-formed UTF-8 (RFC 3629: no overlong forms,
 * no surrogates U+D800..U+DFFF, nothing above U+10FFFF), else 0. NUL bytes
 * are allowed (they are valid UTF-8). */
int mws_utf8_valid(const uint8_t *s, size_t n);

/* ------------------------------------------------------------------------ */
/* Incremental frame parser (mws_parser in mws.c)                           */
/* ------------------------------------------------------------------------ */

typedef struct mws_parser mws_parser;

/*
 * Creates a parser for `role` (MWS_SERVER parses what clients send: frames
 * must be masked; MWS_CLIENT parses what servers send: frames must not be
 * masked). max_message caps the size of a reassembled text/binary message
 * in bytes (0 means MWS_DEFAULT_MAX_MESSAGE); it is checked against each
 * frame's declared length before its payload arrives, so a hostile length
 * never allocates. Returns NULL on a bad role or out of memory.
 */
mws_parser *mws_parser_new(mws_role role, size_t max_message);

/* Frees the parser and its buffers. NULL is fine. */
void mws_parser_free(mws_parser *p);

typedef struct mws_event {
	mws_opcode opcode;    /* MWS_OP_TEXT / MWS_OP_BINARY: one whole message
	                         (fragments already reassembled);
	                         MWS_OP_PING / PONG / CLOSE: one control frame */
	const uint8_t *data;  /* the (unmasked) payload; for CLOSE the whole
	                         payload including the 2 code bytes. Valid until
	                         the next mws_parser_feed or mws_parser_free.
	                         Never NULL (points to an empty buffer if size 0) */
	size_t size;
	uint16_t close_code;  /* CLOSE: the code, or MWS_CLOSE_NO_STATUS (1005)
	                         if the frame had no payload; 0 otherwise */
	const char *close_reason; /* CLOSE: the reason (valid UTF-8, not
	                             NUL-terminated), "" if none; else NULL */
	size_t close_reason_len;
} mws_event;

/* Return values of mws_parser_feed. */
#define MWS_NEED_MORE 0  /* all input consumed, no complete event yet */
#define MWS_EVENT     1  /* *ev holds one event; *consumed bytes were used */
#define MWS_ERROR    -1  /* protocol violation: see mws_parser_close_code */

/*
 * Feeds `len` bytes of received data (any chunking, down to one byte at a
 * time). Consumes input up to and including the end of the first complete
 * event and stops there: *consumed is set to the number of bytes used, and
 * the caller calls again with the rest (data + *consumed) until
 * MWS_NEED_MORE. Typical loop:
 *
 *     while (len > 0) {
 *         size_t used; mws_event ev;
 *         int r = mws_parser_feed(p, data, len, &used, &ev);
 *         data += used; len -= used;
 *         if (r == MWS_ERROR) { send close mws_parser_close_code(p); break; }
 *         if (r == MWS_EVENT) handle(&ev);
 *     }
 *
 * Violations (each reported once; the parser then stays failed and every
 * later call returns MWS_ERROR with *consumed = 0):
 *   1002 MWS_CLOSE_PROTOCOL: RSV bit set; unknown opcode (3-7, 0xB-0xF);
 *        mask bit wrong for the role; control frame with FIN = 0 or payload
 *        > 125; 64-bit length with the top bit set; a length not in its
 *        minimal form (16-bit form for < 126, 64-bit form for < 65536);
 *        continuation frame with no message in progress; a new text/binary
 *        frame while a fragmented message is in progress; a close payload of
 *        1 byte; a close code not allowed on the wire (< 1000, 1004, 1005,
 *        1006, 1015, 1016..2999, >= 5000; 1000-1003, 1007-1014 and
 *        3000-4999 are accepted).
 *   1007 MWS_CLOSE_INVALID_DATA: a text message (checked as its fragments
 *        arrive, so an invalid prefix fails early) or a close reason that is
 *        not valid UTF-8.
 *   1009 MWS_CLOSE_TOO_BIG: a message (sum of its fragments) longer than
 *        max_message.
 *   1011 MWS_CLOSE_INTERNAL: out of memory growing the message buffer.
 * After a CLOSE event the parser is closed: further input is consumed and
 * ignored (RFC 6455 5.5.1: nothing follows a close frame), returning
 * MWS_NEED_MORE.
 * ev, consumed and data (if len > 0) must not be NULL.
 */
int mws_parser_feed(mws_parser *p, const uint8_t *data, size_t len,
                    size_t *consumed, mws_event *ev);

/* The close code to send after MWS_ERROR (1002, 1007, 1009 or 1011);
 * 0 while the parser has not failed. */
uint16_t mws_parser_close_code(const mws_parser *p);

/* A one-line explanation of the violation (suitable as close reason: at
 * most MWS_MAX_CLOSE_REASON bytes, ASCII); "" while the parser has not
 * failed. Valid for the parser's lifetime. */
const char *mws_parser_error(const mws_parser *p);

/* 1 if a valid close code may be sent/received on the wire (see above). */
int mws_close_code_valid(unsigned code);

/* ------------------------------------------------------------------------ */
/* Frame builders (mws_frame in mws.c)                                      */
/* ------------------------------------------------------------------------ */

/* The number of bytes of a frame with `payload_len` payload bytes:
 * header (2, 4 or 10 bytes) + 4 if masked + payload_len. */
size_t mws_frame_size(size_t payload_len, int masked);

/*
 * Writes a frame header into out (at most MWS_MAX_HEADER bytes) for a frame
 * of opcode op, FIN bit fin (0 or 1), payload length len, masked with the 4
 * bytes of mask (client role) or unmasked if mask is NULL (server role).
 * For sending a large payload without a copy (server role only: a masked
 * payload must be XORed with the mask, see mws_mask). Control opcodes need
 * fin = 1 and len <= 125. Returns the header length, or 0 on bad arguments.
 */
size_t mws_frame_header(uint8_t out[MWS_MAX_HEADER], mws_opcode op, int fin,
                        uint64_t len, const uint8_t mask[4]);

/* XORs data[0..n) in place with mask, starting at mask index `offset % 4`
 * (masking and unmasking are the same operation). */
void mws_mask(uint8_t *data, size_t n, const uint8_t mask[4], size_t offset);

/*
 * Writes one complete unfragmented frame (FIN = 1) with opcode op and
 * payload[0..len) into out (capacity out_size); mask as for
 * mws_frame_header (NULL: unmasked, server role). payload may be NULL if
 * len is 0. Control frames (PING/PONG/CLOSE) need len <= 125.
 * Returns the frame length, or 0 if it does not fit or an argument is bad
 * (op not TEXT/BINARY/CLOSE/PING/PONG, control payload too long).
 * out and payload may overlap (payload is moved, not copied).
 */
size_t mws_frame_write(uint8_t *out, size_t out_size, mws_opcode op,
                       const void *payload, size_t len, const uint8_t mask[4]);

/*
 * Writes a close frame with `code` and `reason` (NUL-terminated, may be
 * NULL or ""). code 0 writes an empty close frame (no code, no reason);
 * else code must satisfy mws_close_code_valid. A reason longer than
 * MWS_MAX_CLOSE_REASON bytes is cut at a UTF-8 character boundary.
 * Returns the frame length (at most MWS_MAX_HEADER + 125), or 0 if it does
 * not fit or the code is not allowed.
 */
size_t mws_close_frame_write(uint8_t *out, size_t out_size, unsigned code,
                             const char *reason, const uint8_t mask[4]);

/* A growable byte buffer, e.g. a connection's output queue. Zero-initialise
 * it ({0}); data is owned by the buffer. */
typedef struct mws_buf {
	uint8_t *data;
	size_t size;     /* bytes in use */
	size_t capacity; /* bytes allocated */
} mws_buf;

/* Appends one frame (as mws_frame_write). Returns 0, or -1 on bad arguments
 * or out of memory (the buffer is then unchanged). */
int mws_buf_frame(mws_buf *b, mws_opcode op, const void *payload, size_t len,
                  const uint8_t mask[4]);

/* Appends a close frame (as mws_close_frame_write). Returns 0 or -1. */
int mws_buf_close(mws_buf *b, unsigned code, const char *reason,
                  const uint8_t mask[4]);

/* Drops the first n bytes (n > size drops everything), e.g. once sent. */
void mws_buf_consume(mws_buf *b, size_t n);

/* Frees the buffer's memory and zeroes it. */
void mws_buf_free(mws_buf *b);

#ifdef __cplusplus
}
#endif

#endif
