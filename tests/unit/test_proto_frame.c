/*
 * test_proto_frame.c - proto/mframe: header round trip, float32 and quant16
 * round trips, the quant16 error bound (half a step, extent / 131070 per
 * axis) over random data and boxes, degenerate axes, and hostile or
 * truncated frames rejected without touching the output. The session box
 * layout (MFRAME_FLAG_SESSION_BOX): mframe_session_box, boxless delta-coded
 * round trips and their bound, the fallback to a frame with its own box for
 * a pose that leaves the session box or a vertex order without locality,
 * hand-made and hostile delta payloads, and boxless frames refused without
 * a box.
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
	memcpy(t, b, 16); t[6] = MFRAME_FLAG_SESSION_BOX; /* b is quant16 */
	int r_q = mframe_header_decode(t, 16, &g);
	int r_q_flags = g.flags;
	t[6] = MFRAME_FLAG_SESSION_BOX | 2;
	int r_q3 = mframe_header_decode(t, 16, &g);
	t[6] = MFRAME_FLAG_SESSION_BOX; t[5] = MFRAME_FLOAT32;
	int r_f = mframe_header_decode(t, 16, &g);
	t[5] = MFRAME_DRACO;
	int r_d = mframe_header_decode(t, 16, &g);
	CHECK("frame.header.session_box_flag", r_q == 0 && r_q_flags == MFRAME_FLAG_SESSION_BOX &&
	      r_q3 == MFRAME_EFLAGS && r_f == MFRAME_EFLAGS && r_d == MFRAME_EFLAGS,
	      "quant16 %d, quant16+2 %d, float32 %d, draco %d", r_q, r_q3, r_f, r_d);
	mframe_header hq = {MFRAME_VERSION, MFRAME_QUANT16, 0, 0, 10}, hs = hq, hf = hq;
	hs.flags = MFRAME_FLAG_SESSION_BOX;
	hf.format = MFRAME_FLOAT32;
	CHECK("frame.header_payload_size", mframe_header_payload_size(&hq) == 84 &&
	      mframe_header_payload_size(&hs) == 0 && mframe_header_payload_size(&hf) == 120, "wrong sizes");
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
	int r = n > 0 ? mframe_decode(buf, (size_t)n, &h, dec, NV, NULL) : -100;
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
	      mframe_decode(buf, 16, &h, NULL, 0, NULL) == 0 && h.vertex_count == 0, "wrong");

	/* hostile float32 frames */
	n = mframe_encode_float32(buf, sizeof buf, 1, pos, 10);
	CHECK("frame.decode.trailing_byte", mframe_decode(buf, (size_t)n + 1, &h, dec, NV, NULL) == MFRAME_ESIZE, "accepted");
	int trunc_ok = 1;
	for (long long k = 16; k < n; k++)
		if (mframe_decode(buf, (size_t)k, &h, dec, NV, NULL) != MFRAME_ESIZE) trunc_ok = 0;
	CHECK("frame.decode.truncated_payload", trunc_ok, "a truncated frame was accepted");
	for (int i = 0; i < 30; i++) dec[i] = -7.0;
	CHECK("frame.decode.capacity", mframe_decode(buf, (size_t)n, &h, dec, 9, NULL) == MFRAME_ESPACE && dec[0] == -7.0 &&
	      dec[29] == -7.0, "wrote or accepted");
	buf[12] = buf[13] = buf[14] = buf[15] = 0xFF; /* vertex count 2^32-1 */
	CHECK("frame.decode.huge_count", mframe_decode(buf, (size_t)n, &h, dec, NV, NULL) == MFRAME_ESIZE, "accepted");
	n = mframe_encode_float32(buf, sizeof buf, 1, pos, 10);
	uint32_t nanbits = 0x7FC00000u;
	memcpy(buf + 16 + 4 * 13, &nanbits, 4); /* host is little-endian (x86) */
	CHECK("frame.decode.nan_payload", mframe_decode(buf, (size_t)n, &h, dec, NV, NULL) == MFRAME_EVALUE, "accepted");
	n = mframe_encode_float32(buf, sizeof buf, 1, pos, 10);
	buf[5] = MFRAME_DRACO;
	CHECK("frame.decode.draco_refused", mframe_decode(buf, (size_t)n, &h, dec, NV, NULL) == MFRAME_EFORMAT &&
	      h.format == MFRAME_DRACO, "accepted");
}

/* Max error of a quant16 round trip against the bound; returns the largest
 * ratio error / bound over all axes (an axis of zero extent must be exact). */
static double quant_ratio(size_t nv, const double *bmin, const double *bmax, int *r_out)
{
	long long n = mframe_encode_quant16(buf, sizeof buf, 9, pos, nv, bmin, bmax);
	mframe_header h;
	*r_out = n > 0 ? mframe_decode(buf, (size_t)n, &h, dec, nv, NULL) : (int)n;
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
	r = mframe_decode(buf, (size_t)n, NULL, dec, 1, NULL);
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
	      mframe_decode(buf, 40, NULL, NULL, 0, NULL) == 0, "wrong");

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
	int r1 = mframe_decode(buf, (size_t)n, NULL, dec, NV, NULL);
	memcpy(buf + 16, saved, 24);
	memcpy(buf + 16, saved + 12, 4); /* min x := max x ... */
	memcpy(buf + 28, saved, 4);      /* ... and max x := min x: inverted */
	int r2 = mframe_decode(buf, (size_t)n, NULL, dec, NV, NULL);
	CHECK("frame.quant16.hostile_box", r1 == MFRAME_ESIZE && r2 == MFRAME_ESIZE, "r1=%d r2=%d", r1, r2);
}

/* Reads the float32 at p (little-endian host). */
static float f32_at(const uint8_t *p)
{
	float f;
	memcpy(&f, p, 4);
	return f;
}

/* Largest error / bound of dec against pos over the box lo..hi (as in
 * quant_ratio: the documented bound plus the double arithmetic's rounding). */
static double ratio_over(size_t nv, const float lo[3], const float hi[3])
{
	double worst = 0;
	for (int a = 0; a < 3; a++) {
		double bound = ((double)hi[a] - (double)lo[a]) / 131070.0;
		double slack = 8 * DBL_EPSILON * (fabs(lo[a]) + fabs(hi[a]));
		for (size_t v = 0; v < nv; v++) {
			double e = fabs(dec[3 * v + a] - pos[3 * v + a]);
			double ratio = bound > 0 ? (e - slack) / bound : (e > slack ? 1e300 : 0);
			if (ratio > worst) worst = ratio;
		}
	}
	return worst;
}

/* A pose inside box whose vertex order follows a path, as mesh files do:
 * a random walk with steps of about `step` of each extent, reflected at
 * the faces. The faces themselves are visited too. */
static void walk(const mframe_box *box, size_t nv, double step)
{
	for (int a = 0; a < 3; a++) {
		double lo = box->min[a], hi = box->max[a], x = urand(lo, hi);
		for (size_t v = 0; v < nv; v++) {
			x += (hi - lo) * step * urand(-1, 1);
			if (x < lo) x = lo + (lo - x);
			if (x > hi) x = hi - (x - hi);
			if (x < lo || x > hi) x = urand(lo, hi);
			pos[3 * v + a] = x;
		}
	}
	pos[0] = box->min[0];
	pos[1] = box->max[1];
}

/* Decodes a hand-made session-box frame of n vertices whose payload is
 * bytes[0..len); returns mframe_decode's answer. */
static int decode_raw_session(uint32_t n, const uint8_t *bytes, size_t len, const mframe_box *box)
{
	mframe_header h = {MFRAME_VERSION, MFRAME_QUANT16, MFRAME_FLAG_SESSION_BOX, 1, n};
	mframe_header_encode(buf, &h);
	memcpy(buf + 16, bytes, len);
	return mframe_decode(buf, 16 + len, NULL, dec, NV, box);
}

static void test_session_box(void)
{
	mframe_box box, untouched;
	/* the model box (0,0,0)..(4,2,1): margin 25% of 4 = 1 on every side */
	double mmin[3] = {0, 0, 0}, mmax[3] = {4, 2, 1};
	int r = mframe_session_box(mmin, mmax, &box);
	CHECK("frame.session_box.margin", r == 0 && box.min[0] == -1 && box.min[1] == -1 && box.min[2] == -1 &&
	      box.max[0] == 5 && box.max[1] == 3 && box.max[2] == 2, "r=%d box %g %g %g .. %g %g %g", r,
	      box.min[0], box.min[1], box.min[2], box.max[0], box.max[1], box.max[2]);
	/* not float32 values: rounded outward, still containing the grown box */
	double amin[3] = {0.1, -0.3, 1.7}, amax[3] = {0.2, 0.7, 1.9};
	r = mframe_session_box(amin, amax, &box);
	int outward = r == 0;
	for (int a = 0; a < 3; a++)
		outward = outward && (double)box.min[a] <= amin[a] - 0.25 && (double)box.max[a] >= amax[a] + 0.25 &&
		          (double)nextafterf(box.min[a], INFINITY) > amin[a] - 0.25 &&
		          (double)nextafterf(box.max[a], -INFINITY) < amax[a] + 0.25;
	CHECK("frame.session_box.rounded_outward", outward, "r=%d", r);
	memset(&untouched, 0x5A, sizeof untouched);
	box = untouched;
	double huge[3] = {0, 0, 3e38}, nan3[3] = {0, NAN, 0}, inv[3] = {5, 0, 0};
	int bad = mframe_session_box(mmin, huge, &box) == MFRAME_EINVAL &&
	          mframe_session_box(nan3, mmax, &box) == MFRAME_EINVAL &&
	          mframe_session_box(inv, mmax, &box) == MFRAME_EINVAL &&
	          mframe_session_box(NULL, mmax, &box) == MFRAME_EINVAL &&
	          mframe_session_box(mmin, mmax, NULL) == MFRAME_EINVAL;
	CHECK("frame.session_box.bad_args", bad && memcmp(&box, &untouched, sizeof box) == 0,
	      "accepted or wrote the box");

	/* boxless round trips over random session boxes, poses inside them
	 * with locality (steps from 1e-4 to 1e-2 of the extent) */
	double worst = 0, worst_size = 0;
	int layout_ok = 1;
	long long n = 0;
	for (int trial = 0; trial < 20; trial++) {
		double c = urand(-1e4, 1e4), s = pow(10, urand(-3, 3));
		for (int a = 0; a < 3; a++) {
			mmin[a] = c - s * urand(0.5, 1);
			mmax[a] = c + s * urand(0.5, 1);
		}
		if (mframe_session_box(mmin, mmax, &box)) { layout_ok = 0; break; }
		walk(&box, NV, pow(10, urand(-4, -2)));
		n = mframe_encode_quant16_session(buf, 16 + 24 + 6 * NV, 11, pos, NV, &box);
		mframe_header h;
		r = n > 0 ? mframe_decode(buf, (size_t)n, &h, dec, NV, &box) : (int)n;
		if (r != 0 || h.flags != MFRAME_FLAG_SESSION_BOX || h.seq != 11 || h.format != MFRAME_QUANT16 ||
		    n < 16 + 3 * NV || n > 16 + 6 * NV) { layout_ok = 0; break; }
		double q = ratio_over(NV, box.min, box.max);
		if (q > worst) worst = q;
		if ((double)n / (16 + 12 * NV) > worst_size) worst_size = (double)n / (16 + 12 * NV);
	}
	CHECK("frame.session.delta_layout", layout_ok && worst_size <= 0.5, "r=%d n=%lld, largest %.4f of float32",
	      r, n, worst_size);
	CHECK("frame.session.error_within_bound", worst <= 1.0, "worst error / bound = %.6f", worst);
	CHECK("frame.session.bound_is_tight", worst > 0.9, "worst error / bound = %.6f", worst);

	/* the session box frame decodes exactly as the boxed frame over the same box */
	{
		double bmin[3] = {box.min[0], box.min[1], box.min[2]}, bmax[3] = {box.max[0], box.max[1], box.max[2]};
		static double dec2[3 * NV];
		n = mframe_encode_quant16_session(buf, sizeof buf, 1, pos, NV, &box);
		r = mframe_decode(buf, (size_t)n, NULL, dec2, NV, &box);
		long long n2 = mframe_encode_quant16(buf, sizeof buf, 1, pos, NV, bmin, bmax);
		int r2 = mframe_decode(buf, (size_t)n2, NULL, dec, NV, NULL);
		CHECK("frame.session.same_as_boxed", r == 0 && r2 == 0 && n < n2 &&
		      memcmp(dec, dec2, sizeof dec) == 0, "r=%d r2=%d", r, r2);
	}

	/* a boxless frame without a session box: refused, output untouched */
	n = mframe_encode_quant16_session(buf, sizeof buf, 1, pos, 10, &box);
	for (int i = 0; i < 30; i++) dec[i] = -7.0;
	mframe_header h;
	r = mframe_decode(buf, (size_t)n, &h, dec, NV, NULL);
	CHECK("frame.session.no_box_refused", n > 0 && h.flags == MFRAME_FLAG_SESSION_BOX && r == MFRAME_ENOBOX &&
	      dec[0] == -7.0 && dec[29] == -7.0 && strstr(mframe_strerror(r), "quant_box") != NULL,
	      "n=%lld r=%d (%s)", n, r, mframe_strerror(r));

	/* no locality (each vertex anywhere in the box): the deltas are
	 * longer than plain uint16, so the frame with its own box is sent */
	for (int i = 0; i < 3 * NV; i++)
		pos[i] = urand(box.min[i % 3], box.max[i % 3]);
	n = mframe_encode_quant16_session(buf, sizeof buf, 3, pos, NV, &box);
	r = n > 0 ? mframe_decode(buf, (size_t)n, &h, dec, NV, NULL) : (int)n;
	CHECK("frame.session.no_locality_boxed", n == 16 + 24 + 6 * NV && r == 0 && h.flags == 0, "n=%lld r=%d", n, r);

	/* a pose leaving the session box: the frame carries its own box, the
	 * bound holds over that box, and it decodes without a session box */
	walk(&box, NV, 1e-3);
	pos[3 * 17 + 2] = box.max[2] + 1e-3 * ((double)box.max[2] - box.min[2]);
	n = mframe_encode_quant16_session(buf, sizeof buf, 2, pos, NV, &box);
	r = n > 0 ? mframe_decode(buf, (size_t)n, &h, dec, NV, NULL) : (int)n;
	float lo[3], hi[3];
	for (int a = 0; a < 3; a++) {
		lo[a] = f32_at(buf + 16 + 4 * a);
		hi[a] = f32_at(buf + 28 + 4 * a);
	}
	double q = ratio_over(NV, lo, hi);
	CHECK("frame.session.outside_falls_back", n == 16 + 24 + 6 * NV && r == 0 && h.flags == 0 && q <= 1.0 &&
	      hi[2] >= pos[3 * 17 + 2], "n=%lld r=%d ratio %.3f", n, r, q);
	/* NULL session: always the frame with its own box */
	n = mframe_encode_quant16_session(buf, sizeof buf, 2, pos, 3, NULL);
	CHECK("frame.session.null_box_boxed", n == 16 + 24 + 18 && mframe_decode(buf, (size_t)n, &h, dec, 3, NULL) == 0 &&
	      h.flags == 0, "n=%lld", n);

	/* argument errors and space */
	walk(&box, 10, 1e-3);
	long long exact = mframe_encode_quant16_session(buf, sizeof buf, 0, pos, 10, &box);
	mframe_box nanbox = box, invbox = box;
	nanbox.min[1] = NAN;
	invbox.min[0] = invbox.max[0] + 1;
	double nanpos[3] = {box.min[0], NAN, box.min[2]};
	CHECK("frame.session.bad_args", exact > 16 && exact < 16 + 60 &&
	      mframe_encode_quant16_session(buf, sizeof buf, 0, pos, 10, &nanbox) == MFRAME_EINVAL &&
	      mframe_encode_quant16_session(buf, sizeof buf, 0, pos, 10, &invbox) == MFRAME_EINVAL &&
	      mframe_encode_quant16_session(buf, sizeof buf, 0, nanpos, 1, &box) == MFRAME_EINVAL &&
	      mframe_encode_quant16_session(buf, sizeof buf, 0, nanpos, 1, NULL) == MFRAME_EINVAL &&
	      mframe_encode_quant16_session(NULL, sizeof buf, 0, pos, 10, &box) == MFRAME_EINVAL &&
	      mframe_encode_quant16_session(buf, sizeof buf, 0, NULL, 10, &box) == MFRAME_EINVAL &&
	      mframe_encode_quant16_session(buf, (size_t)exact - 1, 0, pos, 10, &box) == MFRAME_ESPACE &&
	      mframe_encode_quant16_session(buf, (size_t)exact, 0, pos, 10, &box) == exact &&
	      mframe_encode_quant16_session(buf, 15, 0, NULL, 0, &box) == MFRAME_ESPACE &&
	      mframe_encode_quant16_session(buf, 16, 0, NULL, 0, &box) == 16, "accepted or refused wrongly (exact %lld)",
	      exact);

	/* hostile boxless frames */
	n = mframe_encode_quant16_session(buf, sizeof buf, 1, pos, 10, &box);
	int trunc_ok = 1;
	for (long long k = 16; k < n; k++)
		if (mframe_decode(buf, (size_t)k, &h, dec, NV, &box) == 0) trunc_ok = 0;
	buf[n] = 0;
	CHECK("frame.session.truncated_or_trailing", trunc_ok && mframe_decode(buf, (size_t)n + 1, &h, dec, NV, &box) ==
	      MFRAME_ESIZE, "accepted");
	for (int i = 0; i < 30; i++) dec[i] = -7.0;
	int r_cap = mframe_decode(buf, (size_t)n, &h, dec, 9, &box);
	int r_nan = mframe_decode(buf, (size_t)n, &h, dec, NV, &nanbox);
	int r_inv = mframe_decode(buf, (size_t)n, &h, dec, NV, &invbox);
	CHECK("frame.session.hostile_box_or_capacity", r_cap == MFRAME_ESPACE && r_nan == MFRAME_EINVAL &&
	      r_inv == MFRAME_EINVAL && dec[0] == -7.0 && dec[29] == -7.0, "cap %d nan %d inv %d", r_cap, r_nan, r_inv);
	/* relabelled: a boxless frame as boxed is the wrong length; the flag on float32 is unknown */
	buf[6] = 0;
	int r_b = mframe_decode(buf, (size_t)n, &h, dec, NV, &box);
	buf[6] = MFRAME_FLAG_SESSION_BOX; buf[5] = MFRAME_FLOAT32;
	int r_c = mframe_decode(buf, (size_t)n, &h, dec, NV, &box);
	CHECK("frame.session.relabelled", r_b == MFRAME_ESIZE && r_c == MFRAME_EFLAGS, "%d %d", r_b, r_c);
	/* hand-made payloads: zeros decode to min; -1, 65536 and a 4-byte
	 * varint are refused as values; a varint running past the end, bytes
	 * left over and counts the size cannot hold as sizes */
	static const uint8_t zeros[9] = {0};
	static const uint8_t up[8] = {0xFE, 0xFF, 0x07, 0x00, 0x00, 0x00, 0x00, 0x00}; /* x: q = 65535, then +0 */
	static const uint8_t below[3] = {0x01, 0x00, 0x00};                    /* q = -1 */
	static const uint8_t above[5] = {0x80, 0x80, 0x08, 0x00, 0x00};        /* q = 65536 */
	static const uint8_t overlong[6] = {0x80, 0x80, 0x80, 0x00, 0x00, 0x00};
	static const uint8_t past_end[6] = {0x00, 0x00, 0x00, 0x00, 0x00, 0x81};
	int r_zero = decode_raw_session(3, zeros, 9, &box);
	int zero_ok = r_zero == 0 && dec[0] == box.min[0] && dec[4] == box.min[1] && dec[8] == box.min[2];
	int r_up = decode_raw_session(2, up, 8, &box);
	int up_ok = r_up == 0 && fabs(dec[0] - box.max[0]) <= 1e-6 * fabs(box.max[0]) && dec[3] == dec[0] &&
	            dec[1] == box.min[1] && dec[5] == box.min[2];
	for (int i = 0; i < 30; i++) dec[i] = -7.0;
	int r_few = decode_raw_session(4, zeros, 9, &box);       /* 9 < 3 * 4 */
	int untouched_ok = dec[0] == -7.0;
	int r_huge = decode_raw_session(0xFFFFFFFFu, zeros, 9, &box);
	CHECK("frame.session.hand_made", zero_ok && up_ok && decode_raw_session(1, below, 3, &box) == MFRAME_EVALUE &&
	      decode_raw_session(1, above, 5, &box) == MFRAME_EVALUE &&
	      decode_raw_session(1, overlong, 6, &box) == MFRAME_EVALUE &&
	      decode_raw_session(2, past_end, 6, &box) == MFRAME_ESIZE &&
	      decode_raw_session(1, zeros, 4, &box) == MFRAME_ESIZE && r_few == MFRAME_ESIZE && untouched_ok &&
	      r_huge == MFRAME_ESIZE && decode_raw_session(0, zeros, 0, &box) == 0 &&
	      decode_raw_session(0, zeros, 1, &box) == MFRAME_ESIZE,
	      "zero %d up %d few %d huge %d", r_zero, r_up, r_few, r_huge);
	/* a float32 frame ignores the session box */
	n = mframe_encode_float32(buf, sizeof buf, 1, pos, 10);
	CHECK("frame.session.float32_unaffected", mframe_decode(buf, (size_t)n, &h, dec, NV, &box) == 0 &&
	      dec[5] == (double)(float)pos[5], "wrong");
}

/* Random bytes with a valid magic: the decoder must never accept a frame
 * whose length disagrees with its header, nor crash (run under ASan by
 * `make san`). */
static void test_random(void)
{
	static uint8_t junk[256];
	const mframe_box session_box = {{-1, -2, -3}, {1, 2, 3}};
	int bad = 0;
	for (int t = 0; t < 200000; t++) {
		size_t n = rng() % sizeof junk;
		for (size_t i = 0; i < n; i++) junk[i] = (uint8_t)rng();
		if (n >= 6) { memcpy(junk, "MIKP\x01", 5); junk[5] = (uint8_t)(rng() % 3); }
		if (n >= 8) { junk[6] = (uint8_t)(rng() & 1); junk[7] = 0; }
		if (n >= 16 && (rng() & 1)) { junk[13] = junk[14] = junk[15] = 0; junk[12] = (uint8_t)(rng() % 40); }
		mframe_header h;
		int r = mframe_decode(junk, n, &h, dec, 20, (rng() & 1) ? &session_box : NULL);
		int session = h.format == MFRAME_QUANT16 && (h.flags & MFRAME_FLAG_SESSION_BOX);
		if (r == 0 && (h.vertex_count > 20 ||
		               (session ? n < 16 + 3 * h.vertex_count || n > 16 + 9 * h.vertex_count
		                        : n != 16 + mframe_header_payload_size(&h))))
			bad++;
	}
	CHECK("frame.decode.random_bytes", bad == 0, "%d bad frames accepted", bad);
}

int main(void)
{
	test_header();
	test_float32();
	test_quant16();
	test_session_box();
	test_random();
	return CHECK_DONE();
}
