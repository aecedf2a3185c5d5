/*
 * mframe.h - the binary positions frame of PROTOCOL.md ("MIKP"): a 16-byte
 * header followed by a payload of vertex positions, sent by the server in
 * WebSocket binary messages.
 *
 *   offset size field
 *   0      4    magic "MIKP"
 *   4      1    version = 1
 *   5      1    format: 0 float32, 1 quant16, 2 draco
 *   6      2    flags (u16): 0, or for quant16 MFRAME_FLAG_SESSION_BOX
 *   8      4    seq (u32)
 *   12     4    vertex count (u32)
 *   16     ...  payload
 *
 * All numbers little-endian. Payloads:
 *   float32 (0): vertex_count * 3 float32, xyz interleaved.
 *   quant16 (1), flags 0: 6 float32 (box min xyz, box max xyz), then
 *                vertex_count * 3 uint16 q; decoded
 *                x = min + q * (max - min) / 65535.
 *   quant16 (1), flags MFRAME_FLAG_SESSION_BOX: no box; the same q, over
 *                the session box (mframe_box) that the server announced
 *                once (the welcome message's "quant_box"), delta coded:
 *                for each vertex in order, for x, y, z, d = q - (q of that
 *                axis at the previous vertex; 0 before the first), zigzag
 *                z = 2d (d >= 0) or -2d - 1, as LEB128 (7 bits a byte, low
 *                bits first, bit 7 set when a byte follows; at most 3
 *                bytes). Payload 3 .. 9 bytes a vertex, exactly consumed.
 *                Decoded x = min + q * (max - min) / 65535 of that box.
 *                Error bound per axis for both: half a quantization step,
 *                (max - min) / 131070 of the box the frame used, for
 *                positions inside it; a zero-extent axis (min == max)
 *                decodes exactly to min.
 *   draco   (2): a Draco mesh buffer, produced and read by the Draco shim
 *                (proto/mdraco.h); this module only knows the format code.
 *
 * Positions are double on the caller's side (the solver's type); encoders
 * convert, decoders write doubles. Caller-owned buffers throughout; the
 * decoders are safe on untrusted input (every size is checked in 64-bit
 * arithmetic before anything is read or written, and every byte of a
 * delta-coded payload against its end).
 * No global state; every function is reentrant.
 */
#ifndef MFRAME_H
#define MFRAME_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MFRAME_MAGIC "MIKP"
#define MFRAME_VERSION 1
#define MFRAME_HEADER_SIZE 16
#define MFRAME_QUANT16_BOX_SIZE 24 /* 6 float32 before the quant16 data */

/* Header flag, quant16 only: the payload has no box of its own; it is
 * quantized over the session box given to the decoder, and delta coded.
 * Any other flag, or this one on another format, is MFRAME_EFLAGS. A
 * decoder that predates the flag rejects such a frame (unknown flags)
 * instead of misreading it. */
#define MFRAME_FLAG_SESSION_BOX 0x0001
/* Payload bounds of such a frame, bytes a vertex (1 .. 3 per coordinate). */
#define MFRAME_DELTA_MIN_BYTES 3
#define MFRAME_DELTA_MAX_BYTES 9

/*
 * A quantization box as it travels: float32 corners, min <= max per axis,
 * all finite. The session box is announced once (JSON, each value written
 * as the exact double of the float, so it reads back bit for bit) and then
 * used by every frame that carries MFRAME_FLAG_SESSION_BOX.
 */
typedef struct mframe_box {
	float min[3];
	float max[3];
} mframe_box;

typedef enum mframe_format {
	MFRAME_FLOAT32 = 0,
	MFRAME_QUANT16 = 1,
	MFRAME_DRACO = 2
} mframe_format;

/* Errors (negative return values). */
#define MFRAME_OK        0
#define MFRAME_EINVAL   -1 /* bad argument: NULL, non-finite position or box,
                              a value beyond float32 range, min > max */
#define MFRAME_ESHORT   -2 /* fewer than 16 bytes */
#define MFRAME_EMAGIC   -3 /* not "MIKP" */
#define MFRAME_EVERSION -4 /* version != 1 */
#define MFRAME_EFORMAT  -5 /* unknown format, or draco given to a function
                              that handles float32/quant16 only */
#define MFRAME_EFLAGS   -6 /* unknown flags (anything but 0, or
                              MFRAME_FLAG_SESSION_BOX on quant16) */
#define MFRAME_ESIZE    -7 /* the frame's length does not match its header
                              (truncated, or trailing bytes), or the box of a
                              quant16 frame is non-finite or inverted */
#define MFRAME_ESPACE   -8 /* the caller's output buffer is too small */
#define MFRAME_EVALUE   -9 /* a float32 payload holds NaN or Inf, or a
                              delta-coded quant16 value is out of 0..65535
                              or longer than 3 bytes */
#define MFRAME_ENOBOX  -10 /* a quant16 frame over the session box, and
                              the decoder was given no session box */

/* A short message for an error code ("truncated header", ...). Never NULL. */
const char *mframe_strerror(int code);

typedef struct mframe_header {
	uint8_t version;       /* MFRAME_VERSION */
	uint8_t format;        /* mframe_format */
	uint16_t flags;        /* 0 or MFRAME_FLAG_SESSION_BOX (quant16) */
	uint32_t seq;
	uint32_t vertex_count;
} mframe_header;

/* Writes the 16 header bytes (magic, then the fields of *h as given). */
void mframe_header_encode(uint8_t out[MFRAME_HEADER_SIZE], const mframe_header *h);

/*
 * Decodes and checks the header at data[0..size): size >= 16, magic,
 * version 1, format 0..2, flags 0 (or MFRAME_FLAG_SESSION_BOX for
 * quant16). Does not check the payload length (see mframe_decode).
 * Returns MFRAME_OK and fills *h, or a negative error.
 */
int mframe_header_decode(const uint8_t *data, size_t size, mframe_header *h);

/*
 * The session quantization box of a model whose positions (reference and
 * all examples: meshik_model_bounds) span model_min..model_max: that box
 * grown on every side by MFRAME_SESSION_MARGIN times its largest extent,
 * rounded outward to float32. The margin lets poses that bend or stretch
 * beyond the examples still use the boxless frame; a zero-size model gets
 * a zero-size box (its frames then carry their own). Returns MFRAME_OK, or
 * MFRAME_EINVAL for a NULL pointer, a non-finite value, min > max on an
 * axis, or a grown box beyond float32 range (*box untouched).
 */
#define MFRAME_SESSION_MARGIN 0.25
int mframe_session_box(const double model_min[3], const double model_max[3], mframe_box *box);

/*
 * The exact payload size (after the header) for format float32 (12 bytes a
 * vertex) or quant16 with flags 0 (24 + 6 bytes a vertex; see
 * mframe_header_payload_size for any header). Returns 0 for draco or an
 * unknown format (variable / undefined), and SIZE_MAX if vertex_count >
 * UINT32_MAX or the frame would not fit in a size_t. Add
 * MFRAME_HEADER_SIZE for the whole frame.
 */
size_t mframe_payload_size(int format, uint64_t vertex_count);

/* The exact payload size announced by a decoded header: as
 * mframe_payload_size, and 0 (variable: MFRAME_DELTA_MIN_BYTES ..
 * MFRAME_DELTA_MAX_BYTES a vertex, known only by decoding) for a quant16
 * frame with MFRAME_FLAG_SESSION_BOX. */
size_t mframe_header_payload_size(const mframe_header *h);

/*
 * Encodes a whole float32 frame (header + payload) for vertex_count
 * positions (3 * vertex_count doubles) into out (capacity out_size).
 * Each value is rounded to the nearest float32.
 * Returns the frame size (> 0), or MFRAME_ESPACE if out is too small,
 * MFRAME_EINVAL for a NULL pointer (positions may be NULL if vertex_count
 * is 0), vertex_count > UINT32_MAX, or a position that is not finite as a
 * float32 (NaN, Inf, |x| > FLT_MAX).
 */
long long mframe_encode_float32(uint8_t *out, size_t out_size, uint32_t seq,
                                const double *positions, size_t vertex_count);

/*
 * Encodes a whole quant16 frame. box_min/box_max (3 doubles each) give the
 * quantization box; if both are NULL, the positions' bounding box is used.
 * The box is stored as float32, rounded outward (min down, max up) so a
 * box computed from the data still contains every position exactly.
 * Positions outside the box are clamped to it (the error bound then does
 * not hold for them). Per axis, extent = max - min (float32 box):
 *   q = round((x - min) / extent * 65535) clamped to 0..65535, or 0 if
 *   extent is 0.
 * The frame has flags 0 (its box in the payload).
 * Returns the frame size (> 0) or MFRAME_ESPACE / MFRAME_EINVAL (NULL
 * pointer, only one box pointer given, non-finite position or box,
 * box_min > box_max on an axis, box beyond float32 range).
 */
long long mframe_encode_quant16(uint8_t *out, size_t out_size, uint32_t seq,
                                const double *positions, size_t vertex_count,
                                const double box_min[3], const double box_max[3]);

/*
 * Encodes a whole quant16 frame for a stream whose session box is
 * *session (announced to the receiver beforehand): if every position lies
 * inside it (min <= x <= max per axis, compared exactly) and the delta
 * coding is smaller than 24 + 6 * vertex_count bytes, the boxless frame
 * (flags MFRAME_FLAG_SESSION_BOX) quantized over *session; otherwise the
 * frame with its own box (flags 0, the positions' bounding box, as
 * mframe_encode_quant16 with NULL boxes): so the error bound holds for
 * every frame, and a frame is never larger than the boxed one. session
 * NULL: always the latter. 16 + mframe_payload_size(MFRAME_QUANT16,
 * vertex_count) bytes of out always suffice. One quantization pass (the
 * deltas are written while counted; the fallback rewrites out). Returns
 * the frame size (> 0), MFRAME_ESPACE if the chosen layout does not fit,
 * or MFRAME_EINVAL (NULL pointer, non-finite position, a session box that
 * is not finite or has min > max). On error out is unspecified.
 */
long long mframe_encode_quant16_session(uint8_t *out, size_t out_size, uint32_t seq,
                                        const double *positions, size_t vertex_count,
                                        const mframe_box *session);

/*
 * Decodes a whole float32 or quant16 frame data[0..size) (header included)
 * into positions (capacity: capacity_vertices vertices, i.e. 3 *
 * capacity_vertices doubles). session is the stream's session box (the
 * welcome's "quant_box"), or NULL if none was announced; it is only read
 * for a quant16 frame with MFRAME_FLAG_SESSION_BOX. Checks the header
 * (mframe_header_decode), that size is exactly 16 +
 * mframe_header_payload_size(header) (for a delta-coded frame: 16 + 3 ..
 * 9 bytes a vertex before decoding, then every varint against the end and
 * the payload consumed exactly), that vertex_count <=
 * capacity_vertices (before anything is written), for quant16 that the box
 * (the frame's own or *session) is finite with min <= max, and for float32
 * that every value is finite. Returns MFRAME_OK and fills *h (h may be
 * NULL), or a negative error: MFRAME_EFORMAT for a draco frame (decode its
 * payload with mdraco; *h is still filled), MFRAME_ESPACE if the frame has
 * more vertices than capacity_vertices, MFRAME_EVALUE for a NaN/Inf value
 * or a bad delta-coded value, MFRAME_ENOBOX for a boxless quant16 frame
 * with session NULL,
 * MFRAME_ESIZE for a bad box in the frame, MFRAME_EINVAL for a bad
 * *session. On error the contents of positions are unspecified.
 */
int mframe_decode(const uint8_t *data, size_t size, mframe_header *h,
                  double *positions, size_t capacity_vertices, const mframe_box *session);

#ifdef __cplusplus
}
#endif

#endif
