/*
 * mframe.c - the binary positions frame "MIKP" (API and layout in mframe.h).
 *
 * Design: every multi-byte number is written and read byte by byte in
 * little-endian order, so the code is independent of the host's byte order
 * and alignment (a frame can start at any address). Decoding checks the
 * header, then the exact frame length computed in 64-bit arithmetic, then
 * the caller's capacity, and only then touches the output, so a hostile
 * vertex count can neither overflow a size nor write out of bounds.
 *
 * quant16: the box is stored as float32 and the encoder quantizes against
 * the float32 box (rounded outward), exactly the numbers the decoder will
 * read, so encoder and decoder agree on every step and the error bound
 * (extent / 131070 per axis) holds for every position inside the box.
 *
 * Session box: 16 bits a coordinate can never make a frame half of
 * float32's, since both share the 16-byte header (16 + 6n > (16 + 12n) / 2),
 * and the 24-byte box adds to that. A stream instead announces one box for
 * the whole session (mframe_session_box: the model's bounds with a margin)
 * and sends frames flagged MFRAME_FLAG_SESSION_BOX without a box, their q
 * delta coded along the vertex order (zigzag LEB128): mesh files list
 * vertices mostly along the surface, so neighbours in the file are close
 * in space and most deltas take 1 or 2 bytes instead of 2 (measured on the
 * horse and the elephant: 0.44 of float32). The quantization grid, so the
 * error bound, is the plain layout's. A pose that leaves that box would be
 * clamped, and a vertex order without locality would make the deltas
 * longer: in both cases the encoder sends the frame with its own box, so
 * the bound holds for every frame and none is larger than before. The flag
 * is set on the new layout (not on the old one) so that decoders written
 * before it refuse boxless frames as "unknown flags".
 */
#include "mframe.h"

#include <float.h>
#include <math.h>
#include <string.h>

const char *mframe_strerror(int code)
{
	switch (code) {
	case MFRAME_OK: return "ok";
	case MFRAME_EINVAL: return "invalid argument";
	case MFRAME_ESHORT: return "truncated header (a positions frame starts with 16 bytes)";
	case MFRAME_EMAGIC: return "bad magic (not a MIKP positions frame)";
	case MFRAME_EVERSION: return "unsupported positions frame version";
	case MFRAME_EFORMAT: return "unsupported positions format";
	case MFRAME_EFLAGS: return "unknown flags in positions frame";
	case MFRAME_ESIZE: return "positions frame length does not match its header";
	case MFRAME_ESPACE: return "output buffer too small";
	case MFRAME_EVALUE: return "positions frame holds NaN or Inf";
	case MFRAME_ENOBOX: return "quant16 frame over the session box, but no session box was announced (welcome \"quant_box\")";
	default: return "unknown error";
	}
}

static void put_u16(uint8_t *p, uint16_t v)
{
	p[0] = (uint8_t)v;
	p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
	p[0] = (uint8_t)v;
	p[1] = (uint8_t)(v >> 8);
	p[2] = (uint8_t)(v >> 16);
	p[3] = (uint8_t)(v >> 24);
}

static uint16_t get_u16(const uint8_t *p)
{
	return (uint16_t)(p[0] | (p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p)
{
	return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
	       ((uint32_t)p[3] << 24);
}

static void put_f32(uint8_t *p, float f)
{
	uint32_t u;
	memcpy(&u, &f, 4);
	put_u32(p, u);
}

static float get_f32(const uint8_t *p)
{
	uint32_t u = get_u32(p);
	float f;
	memcpy(&f, &u, 4);
	return f;
}

void mframe_header_encode(uint8_t out[MFRAME_HEADER_SIZE], const mframe_header *h)
{
	memcpy(out, MFRAME_MAGIC, 4);
	out[4] = h->version;
	out[5] = h->format;
	put_u16(out + 6, h->flags);
	put_u32(out + 8, h->seq);
	put_u32(out + 12, h->vertex_count);
}

int mframe_header_decode(const uint8_t *data, size_t size, mframe_header *h)
{
	mframe_header t;
	if (!data || !h)
		return data ? MFRAME_EINVAL : MFRAME_ESHORT;
	if (size < MFRAME_HEADER_SIZE)
		return MFRAME_ESHORT;
	if (memcmp(data, MFRAME_MAGIC, 4) != 0)
		return MFRAME_EMAGIC;
	t.version = data[4];
	t.format = data[5];
	t.flags = get_u16(data + 6);
	t.seq = get_u32(data + 8);
	t.vertex_count = get_u32(data + 12);
	if (t.version != MFRAME_VERSION)
		return MFRAME_EVERSION;
	if (t.format > MFRAME_DRACO)
		return MFRAME_EFORMAT;
	if (t.flags != 0 && !(t.format == MFRAME_QUANT16 && t.flags == MFRAME_FLAG_SESSION_BOX))
		return MFRAME_EFLAGS;
	*h = t;
	return MFRAME_OK;
}

size_t mframe_payload_size(int format, uint64_t vertex_count)
{
	uint64_t n;
	if (vertex_count > UINT32_MAX)
		return SIZE_MAX;
	if (format == MFRAME_FLOAT32)
		n = 12 * vertex_count;
	else if (format == MFRAME_QUANT16)
		n = MFRAME_QUANT16_BOX_SIZE + 6 * vertex_count;
	else
		return 0;
	/* SIZE_MAX itself would also be "overflow": keep room for the header */
	return n > (uint64_t)(SIZE_MAX - MFRAME_HEADER_SIZE) ? SIZE_MAX : (size_t)n;
}

size_t mframe_header_payload_size(const mframe_header *h)
{
	if (h->format == MFRAME_QUANT16 && (h->flags & MFRAME_FLAG_SESSION_BOX))
		return 0; /* delta coded: 3 .. 9 bytes a vertex */
	return mframe_payload_size(h->format, h->vertex_count);
}

/* Space check shared by the encoders: returns the frame size or an error. */
static long long frame_space(int format, size_t vertex_count, size_t out_size)
{
	size_t payload;
	if ((uint64_t)vertex_count > UINT32_MAX)
		return MFRAME_EINVAL;
	payload = mframe_payload_size(format, vertex_count);
	if (payload == SIZE_MAX)
		return MFRAME_EINVAL;
	if (out_size < MFRAME_HEADER_SIZE || out_size - MFRAME_HEADER_SIZE < payload)
		return MFRAME_ESPACE;
	return (long long)(MFRAME_HEADER_SIZE + payload);
}

static int f32_finite(double x)
{
	return isfinite(x) && fabs(x) <= FLT_MAX;
}

static void write_header(uint8_t *out, int format, uint16_t flags, uint32_t seq, size_t n)
{
	mframe_header h = {MFRAME_VERSION, (uint8_t)format, flags, seq, (uint32_t)n};
	mframe_header_encode(out, &h);
}

long long mframe_encode_float32(uint8_t *out, size_t out_size, uint32_t seq,
                                const double *positions, size_t vertex_count)
{
	long long total;
	if (!out || (vertex_count && !positions))
		return MFRAME_EINVAL;
	total = frame_space(MFRAME_FLOAT32, vertex_count, out_size);
	if (total < 0)
		return total;
	for (size_t i = 0; i < 3 * vertex_count; i++) {
		/* (float)x of a double beyond FLT_MAX may round to FLT_MAX or
		 * to Inf; reject both the same way */
		float f = (float)positions[i];
		if (!f32_finite(positions[i]) || !isfinite(f))
			return MFRAME_EINVAL;
		put_f32(out + MFRAME_HEADER_SIZE + 4 * i, f);
	}
	write_header(out, MFRAME_FLOAT32, 0, seq, vertex_count);
	return total;
}

/* float32 at or below x (round toward -Inf). */
static float f32_down(double x)
{
	float f = (float)x;
	if ((double)f > x)
		f = nextafterf(f, -INFINITY);
	return f;
}

/* float32 at or above x (round toward +Inf). */
static float f32_up(double x)
{
	float f = (float)x;
	if ((double)f < x)
		f = nextafterf(f, INFINITY);
	return f;
}

/* q = round((x - lo) / extent * 65535) clamped to 0..65535 (0 on a
 * zero-extent axis): both quant16 layouts use this. */
static uint16_t quantize_one(double x, float lo, double extent)
{
	double t = 0.0;
	if (extent > 0.0)
		t = (x - (double)lo) / extent * 65535.0;
	return (uint16_t)lround(t < 0.0 ? 0.0 : t > 65535.0 ? 65535.0 : t);
}

/* The quantized positions as plain uint16, written at q. */
static void quantize(uint8_t *q, const double *positions, size_t vertex_count, const float lo[3],
                     const double extent[3])
{
	for (size_t v = 0; v < vertex_count; v++)
		for (int a = 0; a < 3; a++) {
			put_u16(q, quantize_one(positions[3 * v + a], lo[a], extent[a]));
			q += 2;
		}
}

/*
 * The session-box payload: per coordinate, d = q - (q of the same axis at
 * the previous vertex, 0 before the first), zigzag z = 2d (d >= 0) or
 * -2d - 1, as LEB128 (7 bits a byte, least significant first, bit 7 set
 * when another byte follows): 1..3 bytes, since z < 2^17. Writes at out
 * while the bytes fit in out_size, counts on beyond (one pass, whatever
 * the outcome); returns the whole payload size.
 */
static uint64_t quantize_delta(uint8_t *out, size_t out_size, const double *positions,
                               size_t vertex_count, const float lo[3], const double extent[3])
{
	uint64_t size = 0;
	long prev[3] = {0, 0, 0};
	for (size_t v = 0; v < vertex_count; v++)
		for (int a = 0; a < 3; a++) {
			long q = quantize_one(positions[3 * v + a], lo[a], extent[a]), d = q - prev[a];
			uint32_t z = d >= 0 ? (uint32_t)d << 1 : ((uint32_t)-d << 1) - 1;
			unsigned len = z < 0x80 ? 1 : z < 0x4000 ? 2 : 3;
			prev[a] = q;
			if (size + len <= out_size)
				for (unsigned k = 0; k < len; k++, z >>= 7)
					out[size + k] = (uint8_t)((z & 0x7F) | (k + 1 < len ? 0x80 : 0));
			size += len;
		}
	return size;
}

long long mframe_encode_quant16(uint8_t *out, size_t out_size, uint32_t seq,
                                const double *positions, size_t vertex_count,
                                const double box_min[3], const double box_max[3])
{
	double lo[3], hi[3], extent[3];
	float flo[3], fhi[3];
	long long total;

	if (!out || (vertex_count && !positions) || (!box_min != !box_max))
		return MFRAME_EINVAL;
	total = frame_space(MFRAME_QUANT16, vertex_count, out_size);
	if (total < 0)
		return total;
	for (size_t i = 0; i < 3 * vertex_count; i++)
		if (!isfinite(positions[i]))
			return MFRAME_EINVAL;
	if (box_min) {
		for (int a = 0; a < 3; a++) {
			lo[a] = box_min[a];
			hi[a] = box_max[a];
		}
	} else if (vertex_count == 0) {
		for (int a = 0; a < 3; a++)
			lo[a] = hi[a] = 0.0;
	} else {
		for (int a = 0; a < 3; a++)
			lo[a] = hi[a] = positions[a];
		for (size_t v = 1; v < vertex_count; v++)
			for (int a = 0; a < 3; a++) {
				double x = positions[3 * v + a];
				if (x < lo[a])
					lo[a] = x;
				if (x > hi[a])
					hi[a] = x;
			}
	}
	for (int a = 0; a < 3; a++) {
		if (!f32_finite(lo[a]) || !f32_finite(hi[a]) || lo[a] > hi[a])
			return MFRAME_EINVAL;
		flo[a] = f32_down(lo[a]);
		fhi[a] = f32_up(hi[a]);
		if (!isfinite(flo[a]) || !isfinite(fhi[a]))
			return MFRAME_EINVAL;
		extent[a] = (double)fhi[a] - (double)flo[a];
	}

	write_header(out, MFRAME_QUANT16, 0, seq, vertex_count);
	for (int a = 0; a < 3; a++) {
		put_f32(out + MFRAME_HEADER_SIZE + 4 * a, flo[a]);
		put_f32(out + MFRAME_HEADER_SIZE + 12 + 4 * a, fhi[a]);
	}
	quantize(out + MFRAME_HEADER_SIZE + MFRAME_QUANT16_BOX_SIZE, positions, vertex_count, flo,
	         extent);
	return total;
}

static int box_ok(const mframe_box *b)
{
	for (int a = 0; a < 3; a++)
		if (!isfinite(b->min[a]) || !isfinite(b->max[a]) || b->min[a] > b->max[a])
			return 0;
	return 1;
}

int mframe_session_box(const double model_min[3], const double model_max[3], mframe_box *box)
{
	double margin = 0.0;
	mframe_box b;
	if (!model_min || !model_max || !box)
		return MFRAME_EINVAL;
	for (int a = 0; a < 3; a++) {
		if (!isfinite(model_min[a]) || !isfinite(model_max[a]) || model_min[a] > model_max[a])
			return MFRAME_EINVAL;
		margin = fmax(margin, model_max[a] - model_min[a]);
	}
	margin *= MFRAME_SESSION_MARGIN;
	for (int a = 0; a < 3; a++) {
		double lo = model_min[a] - margin, hi = model_max[a] + margin;
		if (!f32_finite(lo) || !f32_finite(hi))
			return MFRAME_EINVAL;
		b.min[a] = f32_down(lo);
		b.max[a] = f32_up(hi);
	}
	if (!box_ok(&b))
		return MFRAME_EINVAL;
	*box = b;
	return MFRAME_OK;
}

long long mframe_encode_quant16_session(uint8_t *out, size_t out_size, uint32_t seq,
                                        const double *positions, size_t vertex_count,
                                        const mframe_box *session)
{
	double extent[3];
	uint64_t delta = 0;
	long long total;

	if (!out || (vertex_count && !positions))
		return MFRAME_EINVAL;
	if (session && !box_ok(session))
		return MFRAME_EINVAL;
	if (session)
		for (size_t i = 0; i < 3 * vertex_count; i++) {
			double x = positions[i];
			if (!isfinite(x))
				return MFRAME_EINVAL;
			if (x < (double)session->min[i % 3] || x > (double)session->max[i % 3]) {
				session = NULL; /* outside: this frame carries its own box */
				break;
			}
		}
	if (session && (uint64_t)vertex_count <= UINT32_MAX) {
		for (int a = 0; a < 3; a++)
			extent[a] = (double)session->max[a] - (double)session->min[a];
		/* the delta coding wins on meshes whose vertex order follows the
		 * surface; where it does not, the frame with its own box is
		 * smaller (and its box tighter), and overwrites what was written */
		size_t room = out_size < MFRAME_HEADER_SIZE ? 0 : out_size - MFRAME_HEADER_SIZE;
		delta = quantize_delta(room ? out + MFRAME_HEADER_SIZE : out, room, positions,
		                       vertex_count, session->min, extent);
		if (delta >= MFRAME_QUANT16_BOX_SIZE + 6 * (uint64_t)vertex_count)
			session = NULL;
	}
	if (!session)
		return mframe_encode_quant16(out, out_size, seq, positions, vertex_count, NULL, NULL);
	if ((uint64_t)vertex_count > UINT32_MAX)
		return MFRAME_EINVAL;
	if (out_size < MFRAME_HEADER_SIZE || out_size - MFRAME_HEADER_SIZE < delta)
		return MFRAME_ESPACE;
	total = (long long)(MFRAME_HEADER_SIZE + delta);
	write_header(out, MFRAME_QUANT16, MFRAME_FLAG_SESSION_BOX, seq, vertex_count);
	return total;
}

/* The delta-coded payload p..end (see quantize_delta): every byte read is
 * checked against end, a varint longer than 3 bytes or a q outside
 * 0..65535 is MFRAME_EVALUE, bytes left over or missing MFRAME_ESIZE. */
static int decode_delta(const uint8_t *p, const uint8_t *end, size_t vertex_count,
                        const double lo[3], const double step[3], double *positions)
{
	long prev[3] = {0, 0, 0};
	for (size_t v = 0; v < vertex_count; v++)
		for (int a = 0; a < 3; a++) {
			uint32_t z = 0;
			long q;
			for (int k = 0;; k++) {
				if (p == end)
					return MFRAME_ESIZE;
				if (k == 3)
					return MFRAME_EVALUE;
				z |= (uint32_t)(*p & 0x7F) << (7 * k);
				if (!(*p++ & 0x80))
					break;
			}
			q = prev[a] + ((z & 1) ? -(long)(z >> 1) - 1 : (long)(z >> 1));
			if (q < 0 || q > 65535)
				return MFRAME_EVALUE;
			prev[a] = q;
			positions[3 * v + a] = lo[a] + (double)q * step[a];
		}
	return p == end ? MFRAME_OK : MFRAME_ESIZE;
}

int mframe_decode(const uint8_t *data, size_t size, mframe_header *h,
                  double *positions, size_t capacity_vertices, const mframe_box *session)
{
	mframe_header t;
	size_t payload;
	const uint8_t *p;
	int r = mframe_header_decode(data, size, &t);

	if (r != MFRAME_OK)
		return r;
	if (h)
		*h = t;
	if (t.format == MFRAME_DRACO)
		return MFRAME_EFORMAT;
	if (t.flags & MFRAME_FLAG_SESSION_BOX) {
		/* variable: 1 .. 3 bytes a coordinate (checked again while read) */
		uint64_t have = size - MFRAME_HEADER_SIZE;
		if (have < MFRAME_DELTA_MIN_BYTES * (uint64_t)t.vertex_count ||
		    have > MFRAME_DELTA_MAX_BYTES * (uint64_t)t.vertex_count)
			return MFRAME_ESIZE;
	} else {
		payload = mframe_header_payload_size(&t);
		if (payload == SIZE_MAX || size - MFRAME_HEADER_SIZE != payload)
			return MFRAME_ESIZE;
	}
	if (t.vertex_count > capacity_vertices)
		return MFRAME_ESPACE;
	if (t.flags & MFRAME_FLAG_SESSION_BOX) {
		if (!session)
			return MFRAME_ENOBOX;
		if (!box_ok(session))
			return MFRAME_EINVAL;
	}
	if (t.vertex_count && !positions)
		return MFRAME_EINVAL;
	p = data + MFRAME_HEADER_SIZE;
	if (t.format == MFRAME_FLOAT32) {
		for (size_t i = 0; i < 3 * (size_t)t.vertex_count; i++) {
			float f = get_f32(p + 4 * i);
			if (!isfinite(f))
				return MFRAME_EVALUE;
			positions[i] = (double)f;
		}
		return MFRAME_OK;
	}
	{
		double lo[3], step[3];
		for (int a = 0; a < 3; a++) {
			float flo, fhi;
			if (t.flags & MFRAME_FLAG_SESSION_BOX) {
				flo = session->min[a];
				fhi = session->max[a];
			} else {
				flo = get_f32(p + 4 * a);
				fhi = get_f32(p + 12 + 4 * a);
			}
			if (!isfinite(flo) || !isfinite(fhi) || flo > fhi)
				return MFRAME_ESIZE;
			lo[a] = flo;
			step[a] = ((double)fhi - (double)flo) / 65535.0;
		}
		if (t.flags & MFRAME_FLAG_SESSION_BOX)
			return decode_delta(p, data + size, t.vertex_count, lo, step, positions);
		p += MFRAME_QUANT16_BOX_SIZE;
		for (size_t v = 0; v < t.vertex_count; v++)
			for (int a = 0; a < 3; a++) {
				positions[3 * v + a] = lo[a] + get_u16(p) * step[a];
				p += 2;
			}
	}
	return MFRAME_OK;
}
