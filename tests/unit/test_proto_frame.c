/*
 * test_proto_frame.c - proto/mframe: header round trip, float32 and quant16
 * round trips, the quant16 error bound (half a step, extent / 131070 per
 * axis) over random data and boxes, degenerate axes, and hostile or
 * truncated frames rejected without touching the output.
 */
#include "check.h"
#include "mframe.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* xorshift64*: deterministic test data, no global state in the library */
static uint64_t rng_state = 0x9E3779B97F4A7C15ull;
static uint64_t rng(void)
{
	rng_state ^= rng_state >> 12;
	rng_state ^= rng_state << 25;
	rng_state ^= rng_state >> 27;
	return rng_state * 2685821657736338717ull;
}
static double urand(double lo, double hi)
{
	return lo + (hi - lo) * ((double)(rng() >> 11) / 9007199254740992.0);
}

#define NV 5000
static double pos[3 * NV], dec[3 * NV];
static uint8_t buf[16 + 24 + 12 * NV + 64];

static void test_header(void)
{
	mframe_header h = {MFRAME_VERSION, MFRAME_QUANT16, 0, 0xA1B2C3D4u, 123456u}, g;
	uint8_t b[MFRAME_HEADER_SIZE];
	mframe_header_encode(b, &h);
	int r = mframe_header_decode(b, sizeof b, &g);
	CHECK("frame.header.roundtrip", r == 0 && g.version == 1 && g.format == 1 && g.flags == 0 &&
	      g.seq == 0xA1B2C3D4u && g.vertex_count == 123456u, "r=%d", r);
	CHECK("frame.header.little_endian", memcmp(b, "MIKP\x01\x01\x00\x00\xd4\xc3\xb2\xa1\x40\xe2\x01\x00", 16) == 0,
	      "bytes differ");
	int short_ok = 1;
	for (size_t n = 0; n < 16; n++)
		if (mframe_header_decode(b, n, &g) != MFRAME_ESHORT) short_ok = 0;
	CHECK("frame.header.truncated", short_ok && mframe_header_decode(NULL, 0, &g) == MFRAME_ESHORT, "accepted");
	uint8_t t[16];
	memcpy(t, b, 16); t[0] = 'm';
	CHECK("frame.header.bad_magic", mframe_header_decode(t, 16, &g) == MFRAME_EMAGIC, "accepted");
	memcpy(t, b, 16); t[4] = 2;
	CHECK("frame.header.version_2", mframe_header_decode(t, 16, &g) == MFRAME_EVERSION, "accepted");
	memcpy(t, b, 16); t[4] = 0;
	CHECK("frame.header.version_0", mframe_header_decode(t, 16, &g) == MFRAME_EVERSION, "accepted");
	memcpy(t, b, 16); t[5] = 3;
	CHECK("frame.header.format_3", mframe_header_decode(t, 16, &g) == MFRAME_EFORMAT, "accepted");
	memcpy(t, b, 16); t[5] = 2;
	CHECK("frame.header.format_draco_ok", mframe_header_decode(t, 16, &g) == 0 && g.format == MFRAME_DRACO,
	      "rejected");
	memcpy(t, b, 16); t[7] = 0x80;
	CHECK("frame.header.flags", mframe_header_decode(t, 16, &g) == MFRAME_EFLAGS, "accepted");
	CHECK("frame.payload_size", mframe_payload_size(MFRAME_FLOAT32, 10) == 120 &&
	      mframe_payload_size(MFRAME_QUANT16, 10) == 84 && mframe_payload_size(MFRAME_DRACO, 10) == 0 &&
	      mframe_payload_size(7, 10) == 0 && mframe_payload_size(MFRAME_FLOAT32, 1ull << 33) == SIZE_MAX &&
	      mframe_payload_size(MFRAME_FLOAT32, UINT32_MAX) == 12ull * UINT32_MAX, "wrong sizes");
	CHECK("frame.strerror", strcmp(mframe_strerror(MFRAME_ESIZE), mframe_strerror(MFRAME_ESHORT)) != 0 &&
	      mframe_strerror(-100) != NULL, "wrong");
}

static void test_float32(void)
{
	for (int i = 0; i < 3 * NV; i++)
		pos[i] = urand(-1e3, 1e3);
	long long n = mframe_encode_float32(buf, sizeof buf, 77, pos, NV);
	mframe_header h;
	int r = n > 0 ? mframe_decode(buf, (size_t)n, &h, dec, NV) : -100;
	int exact = 1;
	for (int i = 0; i < 3 * NV; i++)
		if (dec[i] != (double)(float)pos[i]) exact = 0;
	CHECK("frame.float32.roundtrip", n == 16 + 12 * NV && r == 0 && h.seq == 77 && h.vertex_count == NV &&
	      h.format == MFRAME_FLOAT32 && exact, "n=%lld r=%d exact=%d", n, r, exact);
	CHECK("frame.float32.too_small", mframe_encode_float32(buf, (size_t)n - 1, 0, pos, NV) == MFRAME_ESPACE &&
	      mframe_encode_float32(buf, 15, 0, pos, NV) == MFRAME_ESPACE, "fit");
	double bad[3] = {0, NAN, 0};
	CHECK("frame.float32.nan", mframe_encode_float32(buf, sizeof buf, 0, bad, 1) == MFRAME_EINVAL, "accepted");
	bad[1] = 1e39;
	CHECK("frame.float32.beyond_float", mframe_encode_float32(buf, sizeof buf, 0, bad, 1) == MFRAME_EINVAL, "accepted");
	bad[1] = FLT_MAX;
	CHECK("frame.float32.flt_max_ok", mframe_encode_float32(buf, sizeof buf, 0, bad, 1) == 28, "rejected");
	CHECK("frame.float32.empty", mframe_encode_float32(buf, sizeof buf, 5, NULL, 0) == 16 &&
	      mframe_decode(buf, 16, &h, NULL, 0) == 0 && h.vertex_count == 0, "wrong");

	/* hostile float32 frames */
	n = mframe_encode_float32(buf, sizeof buf, 1, pos, 10);
	CHECK("frame.decode.trailing_byte", mframe_decode(buf, (size_t)n + 1, &h, dec, NV) == MFRAME_ESIZE, "accepted");
	int trunc_ok = 1;
	for (long long k = 16; k < n; k++)
		if (mframe_decode(buf, (size_t)k, &h, dec, NV) != MFRAME_ESIZE) trunc_ok = 0;
	CHECK("frame.decode.truncated_payload", trunc_ok, "a truncated frame was accepted");
	for (int i = 0; i < 30; i++) dec[i] = -7.0;
	CHECK("frame.decode.capacity", mframe_decode(buf, (size_t)n, &h, dec, 9) == MFRAME_ESPACE && dec[0] == -7.0 &&
	      dec[29] == -7.0, "wrote or accepted");
	buf[12] = buf[13] = buf[14] = buf[15] = 0xFF; /* vertex count 2^32-1 */
	CHECK("frame.decode.huge_count", mframe_decode(buf, (size_t)n, &h, dec, NV) == MFRAME_ESIZE, "accepted");
	n = mframe_encode_float32(buf, sizeof buf, 1, pos, 10);
	uint32_t nanbits = 0x7FC00000u;
	memcpy(buf + 16 + 4 * 13, &nanbits, 4); /* host is little-endian (x86) */
	CHECK("frame.decode.nan_payload", mframe_decode(buf, (size_t)n, &h, dec, NV) == MFRAME_EVALUE, "accepted");
	n = mframe_encode_float32(buf, sizeof buf, 1, pos, 10);
	buf[5] = MFRAME_DRACO;
	CHECK("frame.decode.draco_refused", mframe_decode(buf, (size_t)n, &h, dec, NV) == MFRAME_EFORMAT &&
	      h.format == MFRAME_DRACO, "accepted");
}

/* Max error of a quant16 round trip against the bound; returns the largest
 * ratio error / bound over all axes (an axis of zero extent must be exact). */
static double quant_ratio(size_t nv, const double *bmin, const double *bmax, int *r_out)
{
	long long n = mframe_encode_quant16(buf, sizeof buf, 9, pos, nv, bmin, bmax);
	mframe_header h;
	*r_out = n > 0 ? mframe_decode(buf, (size_t)n, &h, dec, nv) : (int)n;
	if (*r_out != 0 || n != (long long)(16 + 24 + 6 * nv))
		return 1e300;
	double worst = 0;
	for (int a = 0; a < 3; a++) {
		float lo, hi;
		uint32_t u;
		u = (uint32_t)buf[16 + 4 * a] | (uint32_t)buf[17 + 4 * a] << 8 | (uint32_t)buf[18 + 4 * a] << 16 |
		    (uint32_t)buf[19 + 4 * a] << 24;
		memcpy(&lo, &u, 4);
		u = (uint32_t)buf[28 + 4 * a] | (uint32_t)buf[29 + 4 * a] << 8 | (uint32_t)buf[30 + 4 * a] << 16 |
		    (uint32_t)buf[31 + 4 * a] << 24;
		memcpy(&hi, &u, 4);
		/* the documented bound, plus the rounding of the double arithmetic */
		double bound = ((double)hi - (double)lo) / 131070.0;
		double slack = 8 * DBL_EPSILON * (fabs(lo) + fabs(hi));
		for (size_t v = 0; v < nv; v++) {
			double e = fabs(dec[3 * v + a] - pos[3 * v + a]);
			double ratio = bound > 0 ? (e - slack) / bound : (e > slack ? 1e300 : 0);
			if (ratio > worst) worst = ratio;
		}
	}
	return worst;
}

static void test_quant16(void)
{
	int r;
	double worst = 0;
	for (int trial = 0; trial < 20; trial++) {
		double c = urand(-1e4, 1e4), s = pow(10, urand(-3, 3));
		for (int i = 0; i < 3 * NV; i++)
			pos[i] = c + urand(-s, s);
		double q = quant_ratio(NV, NULL, NULL, &r);
		if (q > worst) worst = q;
	}
	/* the bound holds, and is tight: the worst case is close to half a step */
	CHECK("frame.quant16.error_within_bound", worst <= 1.0, "worst error / bound = %.6f (r=%d)", worst, r);
	CHECK("frame.quant16.bound_is_tight", worst > 0.9, "worst error / bound = %.6f: steps smaller than documented?",
	      worst);

	/* explicit box, positions inside it */
	double bmin[3] = {-2, -3, -4}, bmax[3] = {2, 3, 4};
	for (int v = 0; v < NV; v++)
		for (int a = 0; a < 3; a++)
			pos[3 * v + a] = urand(bmin[a], bmax[a]);
	double q = quant_ratio(NV, bmin, bmax, &r);
	CHECK("frame.quant16.explicit_box", q <= 1.0, "ratio %.6f r=%d", q, r);

	/* outside the box: clamped to its faces */
	pos[0] = -10; pos[1] = 10; pos[2] = 0;
	long long n = mframe_encode_quant16(buf, sizeof buf, 0, pos, 1, bmin, bmax);
	r = mframe_decode(buf, (size_t)n, NULL, dec, 1);
	CHECK("frame.quant16.clamped", r == 0 && dec[0] == -2 && dec[1] == 3 && fabs(dec[2]) <= 8.0 / 131070, "%g %g %g",
	      dec[0], dec[1], dec[2]);

	/* degenerate axes: a flat mesh, z = 0.5 exactly (a float) and z = 0.1 (not a float) */
	for (int v = 0; v < NV; v++) {
		pos[3 * v] = urand(0, 1);
		pos[3 * v + 1] = urand(0, 1);
		pos[3 * v + 2] = 0.5;
	}
	q = quant_ratio(NV, NULL, NULL, &r);
	int exact = r == 0;
	for (int v = 0; v < NV; v++)
		if (dec[3 * v + 2] != 0.5) exact = 0;
	CHECK("frame.quant16.zero_extent_axis_exact", exact && q <= 1.0, "r=%d ratio %.3f", r, q);
	for (int v = 0; v < NV; v++)
		pos[3 * v + 2] = 0.1;
	q = quant_ratio(NV, NULL, NULL, &r);
	CHECK("frame.quant16.near_zero_extent_axis", q <= 1.0 && fabs(dec[2] - 0.1) < 1e-8, "ratio %.3f, z %.17g", q,
	      dec[2]);
	pos[0] = pos[1] = pos[2] = 42.0;
	q = quant_ratio(1, NULL, NULL, &r);
	CHECK("frame.quant16.single_vertex", q <= 1.0 && dec[0] == 42.0 && dec[2] == 42.0, "ratio %.3f", q);
	CHECK("frame.quant16.empty", mframe_encode_quant16(buf, sizeof buf, 0, NULL, 0, NULL, NULL) == 40 &&
	      mframe_decode(buf, 40, NULL, NULL, 0) == 0, "wrong");

	/* argument errors */
	double inv_min[3] = {1, 0, 0}, inv_max[3] = {0, 1, 1}, nan3[3] = {0, NAN, 0};
	CHECK("frame.quant16.bad_args",
	      mframe_encode_quant16(buf, sizeof buf, 0, pos, 1, inv_min, inv_max) == MFRAME_EINVAL &&
	      mframe_encode_quant16(buf, sizeof buf, 0, pos, 1, bmin, NULL) == MFRAME_EINVAL &&
	      mframe_encode_quant16(buf, sizeof buf, 0, nan3, 1, NULL, NULL) == MFRAME_EINVAL &&
	      mframe_encode_quant16(buf, 39, 0, NULL, 0, NULL, NULL) == MFRAME_ESPACE, "accepted");

	/* hostile quant16 boxes */
	for (int i = 0; i < 30; i++) pos[i] = urand(0, 1);
	n = mframe_encode_quant16(buf, sizeof buf, 0, pos, 10, NULL, NULL);
	uint8_t saved[24];
	memcpy(saved, buf + 16, 24);
	uint32_t nanbits = 0x7FC00000u;
	memcpy(buf + 16 + 4, &nanbits, 4);
	int r1 = mframe_decode(buf, (size_t)n, NULL, dec, NV);
	memcpy(buf + 16, saved, 24);
	memcpy(buf + 16, saved + 12, 4); /* min x := max x ... */
	memcpy(buf + 28, saved, 4);      /* ... and max x := min x: inverted */
	int r2 = mframe_decode(buf, (size_t)n, NULL, dec, NV);
	CHECK("frame.quant16.hostile_box", r1 == MFRAME_ESIZE && r2 == MFRAME_ESIZE, "r1=%d r2=%d", r1, r2);
}

/* Random bytes with a valid magic: the decoder must never accept a frame
 * whose length disagrees with its header, nor crash (run under ASan by
 * `make san`). */
static void test_random(void)
{
	static uint8_t junk[256];
	int bad = 0;
	for (int t = 0; t < 200000; t++) {
		size_t n = rng() % sizeof junk;
		for (size_t i = 0; i < n; i++) junk[i] = (uint8_t)rng();
		if (n >= 6) { memcpy(junk, "MIKP\x01", 5); junk[5] = (uint8_t)(rng() % 3); }
		if (n >= 8) junk[6] = junk[7] = 0;
		if (n >= 16 && (rng() & 1)) { junk[13] = junk[14] = junk[15] = 0; junk[12] = (uint8_t)(rng() % 40); }
		mframe_header h;
		int r = mframe_decode(junk, n, &h, dec, 20);
		if (r == 0 && (n != 16 + mframe_payload_size(h.format, h.vertex_count) || h.vertex_count > 20)) bad++;
	}
	CHECK("frame.decode.random_bytes", bad == 0, "%d bad frames accepted", bad);
}

int main(void)
{
	test_header();
	test_float32();
	test_quant16();
	test_random();
	return CHECK_DONE();
}
