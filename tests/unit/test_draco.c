/*
 * test_draco.c - the Draco shim (proto/mdraco.h): round trips, vertex order,
 * the reference-matching rule, interop with the real draco_encoder /
 * draco_decoder commands (Debian package "draco"; SKIP if absent), and
 * hostile input. Tolerances are mdraco_error_bound(), i.e. half a
 * quantization step of the box's largest extent plus float rounding.
 */
#include "check.h"
#include "mdraco.h"

#include <stdint.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>

/* ---------------------------------------------------------------- helpers */

typedef struct {
	uint32_t n, nf;
	float *P;
	uint32_t *T;
} mesh_t;

static uint64_t rng_state = 0x9e3779b97f4a7c15ull;
static uint32_t rnd(void)
{
	rng_state ^= rng_state << 13;
	rng_state ^= rng_state >> 7;
	rng_state ^= rng_state << 17;
	return (uint32_t)(rng_state >> 11);
}

/* nx x ny grid over [0, sx] x [0, sy], wavy z; vertex j*nx+i; 2 triangles per cell. */
static mesh_t grid(int nx, int ny, float sx, float sy, float amp)
{
	mesh_t m;
	m.n = (uint32_t)(nx * ny);
	m.nf = (uint32_t)(2 * (nx - 1) * (ny - 1));
	m.P = malloc((size_t)m.n * 3 * sizeof(float));
	m.T = malloc((size_t)m.nf * 3 * sizeof(uint32_t));
	for (int j = 0; j < ny; j++)
		for (int i = 0; i < nx; i++) {
			size_t v = (size_t)j * nx + i;
			m.P[3 * v] = sx * i / (nx - 1);
			m.P[3 * v + 1] = sy * j / (ny - 1);
			m.P[3 * v + 2] = amp * sinf(0.7f * i) * cosf(0.45f * j);
		}
	size_t f = 0;
	for (int j = 0; j < ny - 1; j++)
		for (int i = 0; i < nx - 1; i++) {
			uint32_t a = (uint32_t)(j * nx + i), b = a + 1, c = a + (uint32_t)nx, d = c + 1;
			uint32_t *t = m.T + 3 * f;
			t[0] = a, t[1] = b, t[2] = d, t[3] = a, t[4] = d, t[5] = c;
			f += 2;
		}
	return m;
}

static void mesh_free(mesh_t *m)
{
	free(m->P);
	free(m->T);
}

static double max_err(const float *a, const float *b, size_t n)
{
	double e = 0;
	for (size_t i = 0; i < 3 * n; i++)
		if (fabs((double)a[i] - b[i]) > e)
			e = fabs((double)a[i] - b[i]);
	return e;
}

static void canon(const uint32_t *t, uint32_t *o)
{
	int m = 0;
	if (t[1] < t[m])
		m = 1;
	if (t[2] < t[m])
		m = 2;
	o[0] = t[m], o[1] = t[(m + 1) % 3], o[2] = t[(m + 2) % 3];
}
static int cmp3(const void *a, const void *b)
{
	const uint32_t *x = a, *y = b;
	for (int k = 0; k < 3; k++)
		if (x[k] != y[k])
			return x[k] < y[k] ? -1 : 1;
	return 0;
}
/* Same faces up to face order and corner rotation. */
static int same_face_set(const uint32_t *a, uint32_t na, const uint32_t *b, uint32_t nb)
{
	if (na != nb)
		return 0;
	uint32_t *x = malloc((size_t)na * 12), *y = malloc((size_t)na * 12);
	for (uint32_t f = 0; f < na; f++)
		canon(a + 3 * f, x + 3 * f), canon(b + 3 * f, y + 3 * f);
	qsort(x, na, 12, cmp3);
	qsort(y, na, 12, cmp3);
	int s = memcmp(x, y, (size_t)na * 12) == 0;
	free(x);
	free(y);
	return s;
}

static double now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

static char tmpdir[64];

static void write_obj(const char *path, const float *P, uint32_t n, const uint32_t *T, uint32_t nf)
{
	FILE *f = fopen(path, "w");
	for (uint32_t i = 0; i < n; i++)
		fprintf(f, "v %.9g %.9g %.9g\n", P[3 * i], P[3 * i + 1], P[3 * i + 2]);
	for (uint32_t i = 0; i < nf; i++)
		fprintf(f, "f %u %u %u\n", T[3 * i] + 1, T[3 * i + 1] + 1, T[3 * i + 2] + 1);
	fclose(f);
}

/* Minimal OBJ reader for draco_decoder's output ("v x y z", "f a b c" or a/b/c). */
static int read_obj(const char *path, mesh_t *m)
{
	FILE *f = fopen(path, "r");
	if (!f)
		return -1;
	size_t cap_v = 1024, cap_f = 1024;
	m->n = m->nf = 0;
	m->P = malloc(cap_v * 12);
	m->T = malloc(cap_f * 12);
	char line[512];
	while (fgets(line, sizeof line, f)) {
		if (line[0] == 'v' && line[1] == ' ') {
			if (m->n == cap_v)
				m->P = realloc(m->P, (cap_v *= 2) * 12);
			float *p = m->P + 3 * (size_t)m->n++;
			if (sscanf(line + 2, "%f %f %f", p, p + 1, p + 2) != 3)
				return -1;
		} else if (line[0] == 'f' && line[1] == ' ') {
			if (m->nf == cap_f)
				m->T = realloc(m->T, (cap_f *= 2) * 12);
			uint32_t *t = m->T + 3 * (size_t)m->nf++;
			char *s = line + 2;
			for (int k = 0; k < 3; k++) {
				char *e;
				long v = strtol(s, &e, 10);
				if (e == s || v < 1)
					return -1;
				t[k] = (uint32_t)(v - 1);
				while (*e && *e != ' ' && *e != '\n')
					e++;
				s = e;
			}
		}
	}
	fclose(f);
	return 0;
}

static unsigned char *read_file(const char *path, size_t *len)
{
	FILE *f = fopen(path, "rb");
	if (!f)
		return NULL;
	fseek(f, 0, SEEK_END);
	long l = ftell(f);
	fseek(f, 0, SEEK_SET);
	unsigned char *b = malloc(l ? (size_t)l : 1);
	*len = fread(b, 1, (size_t)l, f);
	fclose(f);
	return b;
}

static void write_file(const char *path, const void *b, size_t len)
{
	FILE *f = fopen(path, "wb");
	fwrite(b, 1, len, f);
	fclose(f);
}

static int run(const char *cmd)
{
	char full[2048];
	snprintf(full, sizeof full, "(%s) >/dev/null 2>&1", cmd);
	return system(full);
}

/* Decodes expecting failure; checks the contract (negative status, message, nothing to free). */
static int decode_fails(const void *b, size_t len, const mdraco_limits *lim, int *status, char *err, size_t errlen)
{
	mdraco_geometry g;
	int rc = mdraco_decode(b, len, lim, &g, err, errlen);
	if (status)
		*status = rc;
	if (rc == MDRACO_OK) {
		mdraco_geometry_free(&g);
		return 0;
	}
	return rc < 0 && err[0] && !g.positions && !g.triangles && !g.point_ids && g.num_points == 0;
}

/* ------------------------------------------------------------------ tests */

static void test_roundtrip(void)
{
	mesh_t m = grid(41, 23, 2.0f, 1.0f, 0.3f);
	static const int bits[] = {1, 8, 11, 14, 16, 20, 30};
	for (size_t b = 0; b < sizeof bits / sizeof bits[0]; b++) {
		char name[64], err[256];
		void *buf;
		size_t len;
		mdraco_geometry g;
		snprintf(name, sizeof name, "draco_roundtrip_seq_%dbits", bits[b]);
		int rc = mdraco_encode_mesh(m.P, m.n, m.T, m.nf, NULL, bits[b], &buf, &len, err, sizeof err);
		if (rc) {
			CHECK(name, 0, "encode: %s", err);
			continue;
		}
		rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
		if (rc) {
			CHECK(name, 0, "decode: %s", err);
			mdraco_free(buf);
			continue;
		}
		double bound = mdraco_error_bound(m.P, m.n, bits[b]);
		double e = max_err(g.positions, m.P, m.n);
		int order = g.is_mesh && g.num_points == m.n && g.num_faces == m.nf &&
			    memcmp(g.triangles, m.T, (size_t)m.nf * 12) == 0 && !g.point_ids;
		CHECK(name, order && e <= bound,
		      "mesh %d points %u/%u faces %u/%u same triangles %d, max error %.3g vs bound %.3g", g.is_mesh,
		      g.num_points, m.n, g.num_faces, m.nf, order, e, bound);
		/* The bound is tight: the error reaches at least a third of half a step
		 * (else the quantizer is not the one we think). */
		double half = 0.5 * 2.0 / ((1u << bits[b]) - 1);
		if (bits[b] <= 20) {
			snprintf(name, sizeof name, "draco_bound_tight_%dbits", bits[b]);
			CHECK(name, e >= half / 3, "max error %.3g, half step %.3g", e, half);
		}
		snprintf(name, sizeof name, "draco_reports_quantization_%dbits", bits[b]);
		CHECK(name, g.position_bits == bits[b] && fabs(g.position_range - 2.0) <= 1e-6,
		      "position_bits %d, position_range %.9g (want 2)", g.position_bits, (double)g.position_range);
		printf("# %2d bits: %zu bytes, max error %.3g, half step %.3g, bound %.3g\n", bits[b], len, e, half,
		       bound);
		mdraco_geometry_free(&g);
		mdraco_free(buf);
	}
	mesh_free(&m);
}

/* Odd boxes: an origin far from 0 that 6 decimals cannot hold (Draco's
 * explicit-quantization options would round it), ranges too small for
 * Draco's float quantizer (meshik stores those losslessly), identical points. */
static void test_odd_boxes(void)
{
	char err[256], name[80];
	mesh_t m = grid(21, 11, 1e-3f, 5e-4f, 1e-4f);
	for (uint32_t i = 0; i < m.n; i++)
		m.P[3 * i] += 123.4567891f, m.P[3 * i + 1] -= 0.0001234567f;
	static const int bits[] = {14, 24};
	for (int b = 0; b < 2; b++) {
		void *buf;
		size_t len;
		mdraco_geometry g;
		int rc = mdraco_encode_mesh(m.P, m.n, m.T, m.nf, NULL, bits[b], &buf, &len, err, sizeof err);
		if (rc == 0)
			rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
		double e = rc ? -1 : max_err(g.positions, m.P, m.n), bound = mdraco_error_bound(m.P, m.n, bits[b]);
		snprintf(name, sizeof name, "draco_offset_origin_%dbits", bits[b]);
		CHECK(name, rc == 0 && e <= bound, "rc %d (%s), error %.3g vs bound %.3g", rc, err, e, bound);
		if (rc == 0)
			mdraco_geometry_free(&g), mdraco_free(buf);
	}
	mesh_free(&m);
	static const float tiny[6][3] = {{1e-25f, 0, 0}, {2e-25f, 1e-26f, 0}, {3e-25f, 0, 5e-27f},
					 {1e-10f, 1e-10f, 1e-10f}, {1e-10f, 1e-10f, 1e-10f}, {1e-10f, 1e-10f, 1e-10f}};
	for (int c = 0; c < 2; c++) {
		void *buf;
		size_t len;
		mdraco_geometry g;
		int rc = mdraco_encode_point_cloud(&tiny[3 * c][0], 3, NULL, 14, &buf, &len, err, sizeof err);
		if (rc == 0)
			rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
		CHECK(c ? "draco_identical_points_exact" : "draco_tiny_range_lossless",
		      rc == 0 && g.num_points == 3 && max_err(g.positions, &tiny[3 * c][0], 3) == 0 && g.position_bits == 0,
		      "rc %d (%s), error %.3g", rc, err, rc ? -1.0 : max_err(g.positions, &tiny[3 * c][0], 3));
		if (rc == 0)
			mdraco_geometry_free(&g), mdraco_free(buf);
	}
	/* ids near 2^31: Draco's entropy coder would ask for a 4 GiB table */
	{
		float hp[9] = {0, 0, 0, 1, 1, 1, 2, 0, 1};
		int32_t hid[3] = {2147483647, 5, 1 << 30};
		void *hb;
		size_t hl;
		mdraco_geometry g;
		/* memory, not time, tells a 4 GiB table: the peak RSS barely moves */
		struct rusage ru0, ru1;
		getrusage(RUSAGE_SELF, &ru0);
		int rc = mdraco_encode_point_cloud(hp, 3, hid, 14, &hb, &hl, err, sizeof err);
		if (rc == 0)
			rc = mdraco_decode(hb, hl, NULL, &g, err, sizeof err);
		getrusage(RUSAGE_SELF, &ru1);
		double grew_mb = (double)(ru1.ru_maxrss - ru0.ru_maxrss) / 1024.0;
		CHECK("draco_huge_point_ids", rc == 0 && memcmp(g.point_ids, hid, sizeof hid) == 0 && grew_mb < 256,
		      "rc %d (%s), peak RSS grew by %.1f MB", rc, err, grew_mb);
		if (rc == 0)
			mdraco_geometry_free(&g), mdraco_free(hb);
	}
	float huge[6] = {-3e38f, 0, 0, 3e38f, 0, 0};
	void *buf;
	size_t len;
	CHECK("draco_encode_rejects_overflowing_box",
	      mdraco_encode_point_cloud(huge, 2, NULL, 14, &buf, &len, err, sizeof err) == MDRACO_E_ARG, "accepted");
	/* near FLT_MAX dequantization would round to infinity: refused, while
	 * identical huge points (lossless path) and 1e37 still work */
	float big[6] = {-3.4e38f, 0, 0, 1e29f, 0, 0};
	CHECK("draco_encode_rejects_near_flt_max",
	      mdraco_encode_point_cloud(big, 2, NULL, 11, &buf, &len, err, sizeof err) == MDRACO_E_ARG, "accepted");
	float ok37[6] = {-1e37f, 0, 0, 1e37f, 2e36f, 0};
	int rc37 = mdraco_encode_point_cloud(ok37, 2, NULL, 11, &buf, &len, err, sizeof err);
	mdraco_geometry g37;
	if (rc37 == 0)
		rc37 = mdraco_decode(buf, len, NULL, &g37, err, sizeof err), mdraco_free(buf);
	CHECK("draco_encode_1e37_box", rc37 == 0 && max_err(g37.positions, ok37, 2) <= mdraco_error_bound(ok37, 2, 11),
	      "rc %d (%s)", rc37, err);
	if (rc37 == 0)
		mdraco_geometry_free(&g37);
}

static void test_point_cloud(void)
{
	mesh_t m = grid(30, 30, 1.0f, 1.0f, 0.2f);
	float P[3 * 50];
	int32_t ids[50];
	for (int i = 0; i < 50; i++) {
		ids[i] = (int32_t)((i * 37 + 11) % m.n);
		memcpy(P + 3 * i, m.P + 3 * ids[i], 12);
	}
	void *buf;
	size_t len;
	char err[256];
	mdraco_geometry g;
	int rc = mdraco_encode_point_cloud(P, 50, ids, 14, &buf, &len, err, sizeof err);
	CHECK("draco_pointcloud_encode", rc == 0, "%s", err);
	if (rc)
		goto out;
	mdraco_limits lim = {0, 0, 0, 0, MDRACO_EXPECT_POINT_CLOUD};
	rc = mdraco_decode(buf, len, &lim, &g, err, sizeof err);
	CHECK("draco_pointcloud_decode", rc == 0 && !g.is_mesh && g.num_points == 50 && g.num_faces == 0 && g.point_ids,
	      "rc %d (%s) mesh %d points %u ids %p", rc, err, g.is_mesh, g.num_points, (void *)g.point_ids);
	if (rc == 0 && g.point_ids) {
		CHECK("draco_pointcloud_ids_exact_in_order", memcmp(g.point_ids, ids, sizeof ids) == 0, "ids differ");
		double e = max_err(g.positions, P, 50), bound = mdraco_error_bound(P, 50, 14);
		CHECK("draco_pointcloud_positions", e <= bound, "max error %.3g vs bound %.3g", e, bound);
	}
	mdraco_geometry_free(&g);
	lim.expect = MDRACO_EXPECT_MESH;
	int st = 0;
	CHECK("draco_pointcloud_where_mesh_needed", decode_fails(buf, len, &lim, &st, err, sizeof err) && st == MDRACO_E_KIND,
	      "status %d (%s)", st, err);
	printf("# point cloud of 50 handles with ids: %zu bytes\n", len);
	mdraco_free(buf);
out:
	mesh_free(&m);
}

/* Mesh with ids; edgebreaker; the matching rule. */
static void test_matching(void)
{
	mesh_t m = grid(25, 17, 1.5f, 1.0f, 0.25f);
	char err[512];
	void *buf;
	size_t len;
	mdraco_geometry g;
	float *out = malloc((size_t)m.n * 12);
	int32_t *ids = malloc((size_t)m.n * 4);
	for (uint32_t i = 0; i < m.n; i++)
		ids[i] = (int32_t)i;
	double bound = mdraco_error_bound(m.P, m.n, 14);

	/* 1. sequential, no ids: identity connectivity accepted, order kept. */
	mdraco_encode_mesh(m.P, m.n, m.T, m.nf, NULL, 14, &buf, &len, err, sizeof err);
	int rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
	if (rc == 0)
		rc = mdraco_match_reference(&g, m.T, m.nf, m.n, 0, out, err, sizeof err);
	CHECK("draco_match_sequential_identity", rc == 0 && max_err(out, m.P, m.n) <= bound, "rc %d: %s", rc, err);
	mdraco_geometry_free(&g);
	mdraco_free(buf);

	/* 2. a vertex-permuted copy without ids: refused with the how-to. */
	uint32_t *perm = malloc((size_t)m.n * 4), *inv = malloc((size_t)m.n * 4);
	for (uint32_t i = 0; i < m.n; i++)
		perm[i] = i;
	for (uint32_t i = m.n - 1; i > 0; i--) {
		uint32_t j = rnd() % (i + 1), t = perm[i];
		perm[i] = perm[j], perm[j] = t;
	}
	/* new vertex k is old vertex perm[k] */
	float *PP = malloc((size_t)m.n * 12);
	uint32_t *TP = malloc((size_t)m.nf * 12);
	int32_t *IP = malloc((size_t)m.n * 4);
	for (uint32_t k = 0; k < m.n; k++) {
		inv[perm[k]] = k;
		memcpy(PP + 3 * k, m.P + 3 * perm[k], 12);
		IP[k] = (int32_t)perm[k];
	}
	for (size_t c = 0; c < (size_t)m.nf * 3; c++)
		TP[c] = inv[m.T[c]];
	mdraco_encode_mesh(PP, m.n, TP, m.nf, NULL, 14, &buf, &len, err, sizeof err);
	rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
	if (rc == 0)
		rc = mdraco_match_reference(&g, m.T, m.nf, m.n, 0, out, err, sizeof err);
	CHECK("draco_match_permuted_without_ids_refused",
	      rc == MDRACO_E_ORDER && strstr(err, "SEQUENTIAL") && strstr(err, "point_id") && strlen(err) <= 240,
	      "rc %d: %s (%zu chars)", rc, err, strlen(err));
	mdraco_geometry_free(&g);
	mdraco_free(buf);

	/* 3. the permuted copy with ids: remapped into reference order. */
	mdraco_encode_mesh(PP, m.n, TP, m.nf, IP, 14, &buf, &len, err, sizeof err);
	rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
	if (rc == 0)
		rc = mdraco_match_reference(&g, m.T, m.nf, m.n, 0, out, err, sizeof err);
	CHECK("draco_match_permuted_with_ids_remapped", rc == 0 && max_err(out, m.P, m.n) <= bound,
	      "rc %d: %s (error %.3g)", rc, err, rc ? 0 : max_err(out, m.P, m.n));
	mdraco_geometry_free(&g);
	mdraco_free(buf);

	/* 4. edgebreaker with ids: the order really changes, ids restore it. */
	rc = mdraco_encode_mesh_edgebreaker(m.P, m.n, m.T, m.nf, ids, 14, &buf, &len, err, sizeof err);
	if (rc == 0)
		rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
	if (rc == 0) {
		uint32_t moved = 0;
		for (uint32_t i = 0; i < g.num_points; i++)
			moved += g.point_ids[i] != (int32_t)i;
		CHECK("draco_edgebreaker_reorders", moved > g.num_points / 2, "only %u of %u points moved", moved,
		      g.num_points);
		rc = mdraco_match_reference(&g, m.T, m.nf, m.n, 0, out, err, sizeof err);
		CHECK("draco_match_edgebreaker_with_ids", rc == 0 && max_err(out, m.P, m.n) <= bound, "rc %d: %s", rc, err);
		/* the same buffer as a reference: apply_point_ids gives back our order and faces */
		rc = mdraco_apply_point_ids(&g, 0, 0, err, sizeof err);
		CHECK("draco_apply_point_ids_reference",
		      rc == 0 && g.num_points == m.n && !g.point_ids && max_err(g.positions, m.P, m.n) <= bound &&
			      same_face_set(g.triangles, g.num_faces, m.T, m.nf),
		      "rc %d: %s", rc, err);
		mdraco_geometry_free(&g);
		mdraco_free(buf);
	} else {
		CHECK("draco_match_edgebreaker_with_ids", 0, "%s", err);
	}

	/* 5. edgebreaker without ids: refused. */
	rc = mdraco_encode_mesh_edgebreaker(m.P, m.n, m.T, m.nf, NULL, 14, &buf, &len, err, sizeof err);
	if (rc == 0)
		rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
	if (rc == 0)
		rc = mdraco_match_reference(&g, m.T, m.nf, m.n, 0, out, err, sizeof err);
	CHECK("draco_match_edgebreaker_without_ids_refused", rc == MDRACO_E_ORDER, "rc %d: %s", rc, err);
	mdraco_geometry_free(&g);
	mdraco_free(buf);

	/* 6. ids right but a face flipped: mismatch. */
	uint32_t t = TP[0];
	TP[0] = TP[1], TP[1] = t;
	mdraco_encode_mesh(PP, m.n, TP, m.nf, IP, 14, &buf, &len, err, sizeof err);
	rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
	if (rc == 0)
		rc = mdraco_match_reference(&g, m.T, m.nf, m.n, 0, out, err, sizeof err);
	CHECK("draco_match_flipped_face_mismatch", rc == MDRACO_E_MISMATCH, "rc %d: %s", rc, err);
	mdraco_geometry_free(&g);
	mdraco_free(buf);

	free(perm), free(inv), free(PP), free(TP), free(IP), free(ids), free(out);
	mesh_free(&m);
}

/* Hand-made geometries for the id rules (what a foreign encoder could send). */
static void test_id_rules(void)
{
	static const uint32_t ref_T[6] = {0, 1, 2, 0, 2, 3};
	static const float ref_P[12] = {0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0};
	char err[512];
	float out[12];
	struct {
		const char *name;
		uint32_t np;
		int32_t ids[6];
		float dz; /* z offset of the last point */
		int want;
	} cases[] = {
		/* vertex 0 split into points 0 and 4 (faces 0,1,2 and 4,2,3): fine */
		{"draco_ids_split_vertex_ok", 5, {0, 1, 2, 3, 0}, 0.0f, MDRACO_OK},
		{"draco_ids_split_vertex_disagree", 5, {0, 1, 2, 3, 0}, 0.5f, MDRACO_E_ORDER},
		{"draco_ids_out_of_range", 5, {0, 1, 2, 3, 4}, 0.0f, MDRACO_E_ORDER},
		{"draco_ids_vertex_missing", 5, {0, 1, 2, 1, 0}, 0.0f, MDRACO_E_ORDER},
	};
	for (size_t c = 0; c < sizeof cases / sizeof cases[0]; c++) {
		mdraco_geometry g = {0};
		g.is_mesh = 1;
		g.num_points = cases[c].np;
		g.num_faces = 2;
		g.positions = malloc(cases[c].np * 12);
		g.triangles = malloc(24);
		g.point_ids = malloc(cases[c].np * 4);
		memcpy(g.positions, ref_P, 48);
		memcpy(g.positions + 12, ref_P, 12);
		g.positions[14] += cases[c].dz;
		static const uint32_t T[6] = {0, 1, 2, 4, 2, 3};
		memcpy(g.triangles, T, 24);
		memcpy(g.point_ids, cases[c].ids, cases[c].np * 4);
		int rc = mdraco_match_reference(&g, ref_T, 2, 4, 1e-6f, out, err, sizeof err);
		CHECK(cases[c].name, rc == cases[c].want && (rc || max_err(out, ref_P, 4) == 0), "rc %d, want %d: %s", rc,
		      cases[c].want, err);
		mdraco_geometry_free(&g);
	}
	mdraco_geometry pcg = {0};
	pcg.num_points = 4;
	pcg.positions = malloc(48);
	memcpy(pcg.positions, ref_P, 48);
	int rc = mdraco_match_reference(&pcg, ref_T, 2, 4, 0, out, err, sizeof err);
	CHECK("draco_match_point_cloud_refused", rc == MDRACO_E_KIND, "rc %d: %s", rc, err);
	mdraco_geometry_free(&pcg);
}

/* Real Draco edgebreaker behaviour: a non-manifold (bowtie) vertex is split
 * into two points, an unreferenced vertex is dropped. Ids must fix the first
 * and name the second. */
static void test_edgebreaker_topology(void)
{
	static const float P[27] = {0, 0, 0, 1, 0, 0, 0, 1, 0, -1, 0, 0, 0, -1, 0, 2, 2, 0, 3, 2, 0, 2, 3, 0, 9, 9, 9};
	static const uint32_t T[9] = {0, 1, 2, 0, 3, 4, 5, 6, 7};
	static const int32_t I[9] = {0, 1, 2, 3, 4, 5, 6, 7, 8};
	char err[512];
	void *b;
	size_t l;
	mdraco_geometry g;
	float out[27];
	double bound = mdraco_error_bound(P, 8, 14);
	int rc = mdraco_encode_mesh_edgebreaker(P, 8, T, 3, I, 14, &b, &l, err, sizeof err);
	if (rc == 0)
		rc = mdraco_decode(b, l, NULL, &g, err, sizeof err);
	if (rc == 0) {
		int split = g.num_points == 9;
		rc = mdraco_match_reference(&g, T, 3, 8, 0, out, err, sizeof err);
		CHECK("draco_edgebreaker_split_vertex_remapped", split && rc == 0 && max_err(out, P, 8) <= bound,
		      "%u points (9 = split), rc %d: %s", g.num_points, rc, err);
		mdraco_geometry_free(&g);
		mdraco_free(b);
	} else {
		CHECK("draco_edgebreaker_split_vertex_remapped", 0, "%s", err);
	}
	/* 9 vertices, vertex 8 in no triangle: edgebreaker drops it */
	rc = mdraco_encode_mesh_edgebreaker(P, 9, T, 3, I, 14, &b, &l, err, sizeof err);
	if (rc == 0)
		rc = mdraco_decode(b, l, NULL, &g, err, sizeof err);
	if (rc == 0) {
		rc = mdraco_match_reference(&g, T, 3, 9, 0, out, err, sizeof err);
		CHECK("draco_edgebreaker_dropped_vertex_named", rc == MDRACO_E_ORDER && strstr(err, "point id 8"), "rc %d: %s", rc,
		      err);
		mdraco_geometry_free(&g);
		mdraco_free(b);
	} else {
		CHECK("draco_edgebreaker_dropped_vertex_named", 0, "%s", err);
	}
	/* the sequential encoder keeps the unreferenced vertex */
	rc = mdraco_encode_mesh(P, 9, T, 3, NULL, 14, &b, &l, err, sizeof err);
	if (rc == 0)
		rc = mdraco_decode(b, l, NULL, &g, err, sizeof err);
	if (rc == 0) {
		rc = mdraco_match_reference(&g, T, 3, 9, 0, out, err, sizeof err);
		CHECK("draco_sequential_keeps_unreferenced_vertex", rc == 0 && max_err(out, P, 9) <= mdraco_error_bound(P, 9, 14),
		      "rc %d: %s", rc, err);
		mdraco_geometry_free(&g);
		mdraco_free(b);
	} else {
		CHECK("draco_sequential_keeps_unreferenced_vertex", 0, "%s", err);
	}
}

/* The real draco_encoder / draco_decoder. */
static void test_cli(void)
{
	if (run("command -v draco_encoder") || run("command -v draco_decoder")) {
		SKIP("draco_cli", "draco_encoder/draco_decoder not installed (Debian package draco)");
		return;
	}
	mesh_t m = grid(31, 19, 1.0f, 0.6f, 0.2f);
	char path[256], path2[256], cmd[1024], err[512];
	float *out = malloc((size_t)m.n * 12);
	/* draco_encoder's -qp 14 quantizes like ours: same bound. */
	double bound = mdraco_error_bound(m.P, m.n, 14);

	/* (a) An OBJ whose faces use vertices in order of first use: draco_encoder's
	 * OBJ loader numbers points by first use, so -cl 0 (sequential) keeps it. */
	uint32_t *first = malloc((size_t)m.n * 4), *inv = malloc((size_t)m.n * 4), k = 0;
	for (uint32_t i = 0; i < m.n; i++)
		inv[i] = UINT32_MAX;
	for (size_t c = 0; c < (size_t)m.nf * 3; c++)
		if (inv[m.T[c]] == UINT32_MAX)
			inv[m.T[c]] = k, first[k++] = m.T[c];
	mesh_t r; /* the grid renumbered by first use */
	r.n = m.n, r.nf = m.nf;
	r.P = malloc((size_t)m.n * 12);
	r.T = malloc((size_t)m.nf * 12);
	for (uint32_t i = 0; i < m.n; i++)
		memcpy(r.P + 3 * i, m.P + 3 * first[i], 12);
	for (size_t c = 0; c < (size_t)m.nf * 3; c++)
		r.T[c] = inv[m.T[c]];
	snprintf(path, sizeof path, "%s/firstuse.obj", tmpdir);
	write_obj(path, r.P, r.n, r.T, r.nf);
	snprintf(cmd, sizeof cmd, "draco_encoder -i %s/firstuse.obj -o %s/firstuse_cl0.drc -cl 0 -qp 14", tmpdir, tmpdir);
	int ok = run(cmd) == 0;
	snprintf(path, sizeof path, "%s/firstuse_cl0.drc", tmpdir);
	size_t len;
	unsigned char *b = ok ? read_file(path, &len) : NULL;
	mdraco_geometry g;
	int rc = b ? mdraco_decode(b, len, NULL, &g, err, sizeof err) : -100;
	if (rc == 0) {
		CHECK("draco_cli_sequential_is_sequential", b[8] == 0 && b[7] == 1, "method %d type %d", b[8], b[7]);
		rc = mdraco_match_reference(&g, r.T, r.nf, r.n, 0, out, err, sizeof err);
		CHECK("draco_cli_sequential_first_use_obj_matches", rc == 0 && max_err(out, r.P, r.n) <= bound,
		      "rc %d: %s", rc, err);
		mdraco_geometry_free(&g);
	} else {
		CHECK("draco_cli_sequential_first_use_obj_matches", 0, "encode %d, decode rc %d: %s", ok, rc, err);
	}
	free(b);

	/* (b) The grid in its natural order, -cl 0 and -cl 7 (edgebreaker): both
	 * renumber, so against the OBJ reference they must be refused... */
	snprintf(path, sizeof path, "%s/grid.obj", tmpdir);
	write_obj(path, m.P, m.n, m.T, m.nf);
	/* ... and a deformed example with the same connectivity encoded the same way */
	mesh_t d = m;
	d.P = malloc((size_t)m.n * 12);
	for (uint32_t i = 0; i < m.n; i++) {
		d.P[3 * i] = m.P[3 * i] + 0.1f * m.P[3 * i + 1];
		d.P[3 * i + 1] = m.P[3 * i + 1];
		d.P[3 * i + 2] = m.P[3 * i + 2] + 0.3f * m.P[3 * i] * m.P[3 * i];
	}
	snprintf(path, sizeof path, "%s/grid_ex.obj", tmpdir);
	write_obj(path, d.P, d.n, d.T, d.nf);
	double dbound = mdraco_error_bound(d.P, d.n, 14);
	static const int levels[] = {0, 7};
	for (int li = 0; li < 2; li++) {
		int cl = levels[li];
		char name[96];
		snprintf(cmd, sizeof cmd, "draco_encoder -i %s/grid.obj -o %s/grid_cl%d.drc -cl %d -qp 14", tmpdir, tmpdir, cl, cl);
		int ok1 = run(cmd) == 0;
		snprintf(cmd, sizeof cmd, "draco_encoder -i %s/grid_ex.obj -o %s/grid_ex_cl%d.drc -cl %d -qp 14", tmpdir, tmpdir, cl,
			 cl);
		int ok2 = run(cmd) == 0;
		snprintf(path, sizeof path, "%s/grid_cl%d.drc", tmpdir, cl);
		snprintf(path2, sizeof path2, "%s/grid_ex_cl%d.drc", tmpdir, cl);
		size_t l1 = 0, l2 = 0;
		unsigned char *b1 = ok1 ? read_file(path, &l1) : NULL, *b2 = ok2 ? read_file(path2, &l2) : NULL;
		mdraco_geometry gr, ge;
		mdraco_limits lim = {0, 0, 0, 0, MDRACO_EXPECT_MESH};
		int r1 = b1 ? mdraco_decode(b1, l1, &lim, &gr, err, sizeof err) : -100;
		int r2 = b2 ? mdraco_decode(b2, l2, &lim, &ge, err, sizeof err) : -100;
		snprintf(name, sizeof name, "draco_cli_cl%d_decodes", cl);
		CHECK(name, r1 == 0 && r2 == 0 && b1[8] == (cl ? 1 : 0), "rc %d %d: %s", r1, r2, err);
		if (r1 || r2) {
			if (!r1)
				mdraco_geometry_free(&gr);
			if (!r2)
				mdraco_geometry_free(&ge);
			free(b1), free(b2);
			continue;
		}
		snprintf(name, sizeof name, "draco_cli_cl%d_vs_obj_reference_refused", cl);
		rc = mdraco_match_reference(&gr, m.T, m.nf, m.n, 0, out, err, sizeof err);
		CHECK(name, rc == MDRACO_E_ORDER && strstr(err, "point_id"), "rc %d: %s", rc, err);
		/* reference and example both from draco_encoder: same renumbering, accepted;
		 * and vertex i of both is the same original vertex. */
		snprintf(name, sizeof name, "draco_cli_cl%d_example_vs_draco_reference", cl);
		rc = mdraco_match_reference(&ge, gr.triangles, gr.num_faces, gr.num_points, 0, out, err, sizeof err);
		int corr = rc == 0 && gr.num_points == m.n, bad = -1;
		for (uint32_t i = 0; corr && i < gr.num_points; i++) {
			/* which original vertex is decoded reference vertex i? nearest within the bound */
			uint32_t orig = UINT32_MAX;
			for (uint32_t v = 0; v < m.n && orig == UINT32_MAX; v++)
				if (max_err(gr.positions + 3 * i, m.P + 3 * v, 1) <= bound)
					orig = v;
			if (orig == UINT32_MAX || max_err(out + 3 * i, d.P + 3 * orig, 1) > dbound)
				corr = 0, bad = (int)i;
		}
		CHECK(name, corr, "rc %d: %s; first bad vertex %d", rc, err, bad);
		mdraco_geometry_free(&gr);
		mdraco_geometry_free(&ge);
		free(b1), free(b2);
	}

	/* (b2) draco_encoder -point_cloud (kd-tree: reorders points): every decoded
	 * point is an input vertex within the bound, and the count is kept. */
	snprintf(cmd, sizeof cmd, "draco_encoder -point_cloud -i %s/grid.obj -o %s/grid_pc.drc -qp 14", tmpdir, tmpdir);
	if (run(cmd) == 0) {
		snprintf(path, sizeof path, "%s/grid_pc.drc", tmpdir);
		size_t pl;
		unsigned char *pb = read_file(path, &pl);
		mdraco_limits lpc = {0, 0, 0, 0, MDRACO_EXPECT_POINT_CLOUD};
		rc = pb ? mdraco_decode(pb, pl, &lpc, &g, err, sizeof err) : -100;
		int allnear = rc == 0 && g.num_points == m.n && pb[8] == 1 && g.position_bits == 14;
		for (uint32_t i = 0; allnear && i < g.num_points; i++) {
			int near = 0;
			for (uint32_t v = 0; v < m.n && !near; v++)
				near = max_err(g.positions + 3 * i, m.P + 3 * v, 1) <= bound;
			allnear = near;
		}
		CHECK("draco_cli_point_cloud_kdtree", allnear, "rc %d (%s), %u points, method %d, bits %d", rc, err,
		      rc ? 0 : g.num_points, pb ? pb[8] : -1, rc ? 0 : g.position_bits);
		if (rc == 0)
			mdraco_geometry_free(&g);
		free(pb);
	} else {
		CHECK("draco_cli_point_cloud_kdtree", 0, "draco_encoder -point_cloud failed");
	}

	/* (c) meshik's buffers through draco_decoder: same count, order, faces, bound. */
	static const int bitsv[] = {11, 14, 16, 24}; /* 24: raw attribute storage (no entropy coder) */
	for (int bi = 0; bi < 4; bi++) {
		void *eb;
		size_t el;
		char name[96];
		rc = mdraco_encode_mesh(m.P, m.n, m.T, m.nf, NULL, bitsv[bi], &eb, &el, err, sizeof err);
		snprintf(path, sizeof path, "%s/meshik%d.drc", tmpdir, bitsv[bi]);
		write_file(path, eb, el);
		mdraco_free(eb);
		snprintf(cmd, sizeof cmd, "draco_decoder -i %s/meshik%d.drc -o %s/meshik%d.obj", tmpdir, bitsv[bi], tmpdir,
			 bitsv[bi]);
		mesh_t o = {0, 0, NULL, NULL};
		snprintf(path, sizeof path, "%s/meshik%d.obj", tmpdir, bitsv[bi]);
		int dok = rc == 0 && run(cmd) == 0 && read_obj(path, &o) == 0;
		double bb = mdraco_error_bound(m.P, m.n, bitsv[bi]);
		/* draco_decoder prints %f (6 decimals): allow its rounding too */
		double e = dok && o.n == m.n ? max_err(o.P, m.P, m.n) : -1;
		snprintf(name, sizeof name, "draco_decoder_reads_meshik_%dbits", bitsv[bi]);
		CHECK(name,
		      dok && o.n == m.n && o.nf == m.nf && memcmp(o.T, m.T, (size_t)m.nf * 12) == 0 && e >= 0 &&
			      e <= bb + 5e-7,
		      "decoded %d, %u/%u vertices, %u/%u faces, error %.3g vs bound %.3g", dok, o.n, m.n, o.nf, m.nf, e, bb);
		free(o.P), free(o.T);
	}
	free(first), free(inv), mesh_free(&r), free(d.P), free(out);
	mesh_free(&m);
}

/* Builds a Draco header by hand: magic, version, type, method, flags. */
static size_t hdr(unsigned char *b, int type, int method, int flags)
{
	memcpy(b, "DRACO", 5);
	b[5] = 2, b[6] = 2, b[7] = (unsigned char)type, b[8] = (unsigned char)method;
	b[9] = (unsigned char)(flags & 0xff), b[10] = (unsigned char)(flags >> 8);
	return 11;
}
static size_t varint(unsigned char *b, uint64_t v)
{
	size_t n = 0;
	do {
		b[n] = (unsigned char)(v & 0x7f);
		v >>= 7;
		if (v)
			b[n] |= 0x80;
		n++;
	} while (v);
	return n;
}

static void test_bad_input(void)
{
	char err[512], name[96];
	int st = 0;
	mesh_t m = grid(12, 9, 1.0f, 1.0f, 0.2f);
	int32_t *ids = malloc((size_t)m.n * 4);
	for (uint32_t i = 0; i < m.n; i++)
		ids[i] = (int32_t)i;
	void *seq, *eb, *pc;
	size_t seq_len, eb_len, pc_len;
	mdraco_encode_mesh(m.P, m.n, m.T, m.nf, ids, 14, &seq, &seq_len, err, sizeof err);
	mdraco_encode_mesh_edgebreaker(m.P, m.n, m.T, m.nf, ids, 14, &eb, &eb_len, err, sizeof err);
	mdraco_encode_point_cloud(m.P, m.n, ids, 14, &pc, &pc_len, err, sizeof err);
	unsigned char *b = malloc(1 << 16);

	CHECK("draco_bad_empty", decode_fails("", 0, NULL, &st, err, sizeof err), "status %d", st);
	CHECK("draco_bad_null", decode_fails(NULL, 5, NULL, &st, err, sizeof err) && st == MDRACO_E_ARG, "status %d", st);
	CHECK("draco_bad_not_draco", decode_fails("hello world", 11, NULL, &st, err, sizeof err), "status %d", st);
	mdraco_limits small = {seq_len - 1, 0, 0, 0, 0};
	CHECK("draco_bad_oversized", decode_fails(seq, seq_len, &small, &st, err, sizeof err) && st == MDRACO_E_TOO_LARGE,
	      "status %d", st);
	mdraco_limits lp = {0, m.n - 1, 0, 0, 0};
	CHECK("draco_bad_over_max_points", decode_fails(seq, seq_len, &lp, &st, err, sizeof err) && st == MDRACO_E_LIMIT,
	      "status %d %s", st, err);
	mdraco_limits lf = {0, 0, m.nf - 1, 0, 0};
	CHECK("draco_bad_over_max_faces_edgebreaker", decode_fails(eb, eb_len, &lf, &st, err, sizeof err) && st == MDRACO_E_LIMIT,
	      "status %d %s", st, err);
	mdraco_limits lm = {0, 0, 0, 4096, 0};
	CHECK("draco_bad_memory_budget", decode_fails(eb, eb_len, &lm, &st, err, sizeof err) && st == MDRACO_E_LIMIT &&
					       strstr(err, "budget"),
	      "status %d %s", st, err);
	mdraco_limits lk = {0, 0, 0, 0, MDRACO_EXPECT_POINT_CLOUD};
	CHECK("draco_bad_mesh_where_point_cloud_needed", decode_fails(seq, seq_len, &lk, &st, err, sizeof err) && st == MDRACO_E_KIND,
	      "status %d", st);

	/* Truncations: at every length (all three kinds). */
	struct {
		const char *n;
		const unsigned char *p;
		size_t l;
	} valid[] = {{"seq", seq, seq_len}, {"edgebreaker", eb, eb_len}, {"pointcloud", pc, pc_len}};
	for (int v = 0; v < 3; v++) {
		int bad = -1;
		for (size_t l = 0; l < valid[v].l && bad < 0; l++) {
			memcpy(b, valid[v].p, l);
			if (!decode_fails(b, l, NULL, &st, err, sizeof err))
				bad = (int)l;
		}
		snprintf(name, sizeof name, "draco_bad_truncated_%s_every_length", valid[v].n);
		CHECK(name, bad < 0, "truncated at %d bytes of %zu: status %d", bad, valid[v].l, st);
	}
	/* Bit flips and byte noise: must never crash; when a decode succeeds its
	 * output must honour the contract (finite, indices in range). */
	int broken = 0, accepted = 0, total = 0;
	for (int v = 0; v < 3; v++)
		for (int it = 0; it < 1500; it++) {
			size_t l = valid[v].l;
			memcpy(b, valid[v].p, l);
			int nflip = 1 + (int)(rnd() % 4);
			for (int k = 0; k < nflip; k++) {
				size_t at = rnd() % l;
				if (rnd() & 1)
					b[at] ^= (unsigned char)(1u << (rnd() % 8));
				else
					b[at] = (unsigned char)rnd();
			}
			mdraco_geometry g;
			int rc = mdraco_decode(b, l, NULL, &g, err, sizeof err);
			total++;
			if (rc == 0) {
				accepted++;
				for (size_t i = 0; i < (size_t)g.num_points * 3; i++)
					if (!isfinite(g.positions[i]))
						broken++;
				for (size_t i = 0; i < (size_t)g.num_faces * 3; i++)
					if (g.triangles[i] >= g.num_points)
						broken++;
				mdraco_geometry_free(&g);
			} else if (rc >= 0 || !err[0] || g.positions) {
				broken++;
			}
		}
	CHECK("draco_bad_bit_flips", broken == 0, "%d contract violations in %d mutated buffers", broken, total);
	printf("# mutated buffers: %d, decoded anyway (harmless flips in payload bits): %d\n", total, accepted);
	int rbroken = 0;
	for (int it = 0; it < 2000; it++) {
		size_t l = 1 + rnd() % 400;
		for (size_t i = 0; i < l; i++)
			b[i] = (unsigned char)rnd();
		if (it & 1)
			hdr(b, (int)(rnd() % 2), (int)(rnd() % 2), (int)(rnd() & 0x8000));
		mdraco_geometry g;
		int rc = mdraco_decode(b, l, NULL, &g, err, sizeof err);
		if (rc == 0)
			mdraco_geometry_free(&g);
		else if (rc >= 0 || !err[0])
			rbroken++;
	}
	CHECK("draco_bad_random_bytes", rbroken == 0, "%d contract violations", rbroken);

	/* Hostile headers: huge declared counts, checked before Draco allocates. */
	size_t n;
	n = hdr(b, 0, 0, 0); /* point cloud, sequential, 2^31 - 1 points */
	b[n] = 0xff, b[n + 1] = 0xff, b[n + 2] = 0xff, b[n + 3] = 0x7f, n += 4;
	memset(b + n, 0, 64), n += 64;
	CHECK("draco_hostile_pointcloud_2e31_points", decode_fails(b, n, NULL, &st, err, sizeof err) && st == MDRACO_E_LIMIT,
	      "status %d %s", st, err);
	mdraco_limits big = {0, 0xffffffffu, 0xffffffffu, 0, 0};
	CHECK("draco_hostile_pointcloud_points_vs_bytes", decode_fails(b, n, &big, &st, err, sizeof err) && st == MDRACO_E_INVALID,
	      "status %d %s", st, err);
	n = hdr(b, 0, 1, 0); /* kd-tree */
	b[n] = 0x00, b[n + 1] = 0x00, b[n + 2] = 0x00, b[n + 3] = 0x40, n += 4;
	memset(b + n, 0, 64), n += 64;
	CHECK("draco_hostile_kdtree_points", decode_fails(b, n, NULL, &st, err, sizeof err), "status %d", st);
	n = hdr(b, 1, 0, 0); /* mesh sequential: 100 faces, 2^28 points */
	n += varint(b + n, 100);
	n += varint(b + n, 1u << 28);
	memset(b + n, 0, 400), n += 400;
	CHECK("draco_hostile_sequential_points", decode_fails(b, n, NULL, &st, err, sizeof err) && st == MDRACO_E_LIMIT,
	      "status %d %s", st, err);
	n = hdr(b, 1, 0, 0); /* mesh sequential: 2^30 faces in 400 bytes */
	n += varint(b + n, 1u << 30);
	n += varint(b + n, 3);
	memset(b + n, 0, 400), n += 400;
	CHECK("draco_hostile_sequential_faces", decode_fails(b, n, NULL, &st, err, sizeof err), "status %d", st);
	n = hdr(b, 1, 1, 0); /* edgebreaker: 2^31 vertices */
	b[n++] = 0;
	n += varint(b + n, 0x7fffffffu);
	n += varint(b + n, 1000);
	b[n++] = 0;
	n += varint(b + n, 1000);
	n += varint(b + n, 0);
	memset(b + n, 0, 200), n += 200;
	CHECK("draco_hostile_edgebreaker_vertices", decode_fails(b, n, NULL, &st, err, sizeof err) && st == MDRACO_E_LIMIT,
	      "status %d %s", st, err);
	n = hdr(b, 1, 1, 0); /* edgebreaker: 2^24 faces in ~200 bytes, under the count limits */
	b[n++] = 0;
	n += varint(b + n, 1000);
	n += varint(b + n, 1u << 24);
	b[n++] = 0;
	n += varint(b + n, 1u << 24);
	n += varint(b + n, 0);
	memset(b + n, 0, 200), n += 200;
	CHECK("draco_hostile_edgebreaker_faces_vs_bytes", decode_fails(b, n, NULL, &st, err, sizeof err) && st == MDRACO_E_INVALID,
	      "status %d %s", st, err);
	n = hdr(b, 1, 0, 0x8000); /* metadata: 2^32 - 1 attribute metadata entries */
	n += varint(b + n, 0xffffffffu);
	memset(b + n, 0, 100), n += 100;
	CHECK("draco_hostile_metadata_count", decode_fails(b, n, NULL, &st, err, sizeof err), "status %d", st);
	n = hdr(b, 1, 0, 0x8000); /* metadata nested 20000 deep */
	n += varint(b + n, 0);
	for (int d = 0; d < 20000; d++)
		b[n++] = 0 /* entries */, b[n++] = 1 /* one sub */, b[n++] = 0 /* name len */;
	memset(b + n, 0, 64), n += 64;
	CHECK("draco_hostile_metadata_depth", decode_fails(b, n, NULL, &st, err, sizeof err), "status %d", st);
	memcpy(b, seq, seq_len);
	b[5] = 1, b[6] = 3;
	CHECK("draco_bad_old_version", decode_fails(b, seq_len, NULL, &st, err, sizeof err) && strstr(err, "version"),
	      "status %d %s", st, err);

	/* Semantically bad geometry, made by patching valid buffers. */
	{
		/* a tiny sequential mesh, 4 points / 2 faces, no ids: counts at bytes 11, 12 */
		static const float P4[12] = {0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0};
		static const uint32_t T4[6] = {0, 1, 2, 0, 2, 3};
		void *t;
		size_t tl;
		mdraco_encode_mesh(P4, 4, T4, 2, NULL, 14, &t, &tl, err, sizeof err);
		memcpy(b, t, tl);
		int layout = b[11] == 2 && b[12] == 4;
		b[12] = 2; /* 2 points: face indices 2, 3 out of range */
		CHECK("draco_bad_face_index_out_of_range", layout && decode_fails(b, tl, NULL, &st, err, sizeof err),
		      "layout %d status %d", layout, st);
		/* positions' quantization minimum patched to NaN / range to Inf */
		static const float mins[3] = {0, 0, 0};
		int found = -1;
		for (size_t i = 13; i + 17 <= tl && found < 0; i++) {
			float r;
			memcpy(&r, (unsigned char *)t + i + 12, 4);
			if (memcmp((unsigned char *)t + i, mins, 12) == 0 && r == 1.0f && ((unsigned char *)t)[i + 16] == 14)
				found = (int)i;
		}
		if (found >= 0) {
			float nanv = NAN, infv = INFINITY;
			memcpy(b, t, tl);
			memcpy(b + found, &nanv, 4);
			CHECK("draco_bad_nan_positions", decode_fails(b, tl, NULL, &st, err, sizeof err) && strstr(err, "finite"),
			      "status %d %s", st, err);
			memcpy(b, t, tl);
			memcpy(b + found + 12, &infv, 4);
			CHECK("draco_bad_inf_positions", decode_fails(b, tl, NULL, &st, err, sizeof err), "status %d %s", st, err);
		} else {
			CHECK("draco_bad_nan_positions", 0, "quantization parameters not found in the buffer");
		}
		mdraco_free(t);
		/* point cloud: attribute header at 15 = #decoders, 16 = #attributes, 17 = type */
		float P1[3] = {1, 2, 3};
		mdraco_encode_point_cloud(P1, 1, NULL, 14, &t, &tl, err, sizeof err);
		memcpy(b, t, tl);
		layout = b[15] == 1 && b[16] == 1 && b[17] == 0 && b[19] == 3;
		b[17] = 4; /* POSITION -> GENERIC */
		CHECK("draco_bad_no_position_attribute",
		      layout && decode_fails(b, tl, NULL, &st, err, sizeof err) && strstr(err, "POSITION"), "layout %d status %d %s",
		      layout, st, err);
		memcpy(b, t, tl);
		b[19] = 2; /* 2 components */
		CHECK("draco_bad_two_component_positions", layout && decode_fails(b, tl, NULL, &st, err, sizeof err),
		      "layout %d status %d %s", layout, st, err);
		mdraco_free(t);
	}

	/* Encoder argument checks. */
	void *o;
	size_t ol;
	float nanp[9] = {0, 0, 0, 1, 0, 0, NAN, 1, 0};
	uint32_t tri[3] = {0, 1, 2}, badtri[3] = {0, 1, 3};
	CHECK("draco_encode_rejects_nan", mdraco_encode_mesh(nanp, 3, tri, 1, NULL, 14, &o, &ol, err, sizeof err) == MDRACO_E_ARG,
	      "accepted");
	CHECK("draco_encode_rejects_bad_index",
	      mdraco_encode_mesh(m.P, 3, badtri, 1, NULL, 14, &o, &ol, err, sizeof err) == MDRACO_E_ARG, "accepted");
	CHECK("draco_encode_rejects_bits_31", mdraco_encode_mesh(m.P, 3, tri, 1, NULL, 31, &o, &ol, err, sizeof err) == MDRACO_E_ARG,
	      "accepted");

	/* Inputs the fuzzer once broke (tests/fuzz/regress): contract holds. */
	{
		const char *root = getenv("MESHIK_ROOT");
		char cmd[600];
		snprintf(cmd, sizeof cmd, "ls %s/tests/fuzz/regress/*.drc 2>/dev/null", root ? root : ".");
		FILE *ls = popen(cmd, "r");
		char path[512];
		int nfiles = 0, viol = 0;
		while (ls && fgets(path, sizeof path, ls)) {
			path[strcspn(path, "\n")] = 0;
			size_t rl;
			unsigned char *rb = read_file(path, &rl);
			if (!rb)
				continue;
			nfiles++;
			mdraco_geometry g;
			int rc = mdraco_decode(rb, rl, NULL, &g, err, sizeof err);
			if (rc == 0) {
				for (size_t i = 0; i < (size_t)g.num_points * 3; i++)
					viol += !isfinite(g.positions[i]);
				mdraco_geometry_free(&g);
			} else if (rc >= 0 || !err[0]) {
				viol++;
			}
			free(rb);
		}
		if (ls)
			pclose(ls);
		if (nfiles)
			CHECK("draco_fuzz_regressions", viol == 0, "%d violations in %d files", viol, nfiles);
		else
			SKIP("draco_fuzz_regressions", "tests/fuzz/regress not found (set MESHIK_ROOT)");
	}

	free(b), free(ids), mdraco_free(seq), mdraco_free(eb), mdraco_free(pc);
	mesh_free(&m);
}

/* Figures: encode/decode time per frame, and the items-per-byte margin. */
static void test_figures(void)
{
	mesh_t m = grid(205, 205, 1.0f, 1.0f, 0.2f); /* 42k vertices: elephant-sized */
	char err[256];
	void *buf = NULL;
	size_t len = 0;
	/* the minimum over repetitions: robust to other processes on the machine */
	int reps = 10, rc = 0;
	double enc = 1e9, dec = 1e9, enc_pc = 1e9;
	size_t pc_len = 0;
	for (int i = 0; i < reps && rc == 0; i++) {
		mdraco_free(buf);
		double t0 = now_ms();
		rc = mdraco_encode_mesh(m.P, m.n, m.T, m.nf, NULL, 14, &buf, &len, err, sizeof err);
		double t1 = now_ms();
		if (t1 - t0 < enc)
			enc = t1 - t0;
	}
	for (int i = 0; i < reps && rc == 0; i++) {
		void *pb;
		double t0 = now_ms();
		rc = mdraco_encode_point_cloud(m.P, m.n, NULL, 14, &pb, &pc_len, err, sizeof err);
		double t1 = now_ms();
		if (t1 - t0 < enc_pc)
			enc_pc = t1 - t0;
		if (rc == 0)
			mdraco_free(pb);
	}
	mdraco_geometry g;
	for (int i = 0; i < reps && rc == 0; i++) {
		double t0 = now_ms();
		rc = mdraco_decode(buf, len, NULL, &g, err, sizeof err);
		double t1 = now_ms();
		if (t1 - t0 < dec)
			dec = t1 - t0;
		if (rc == 0)
			mdraco_geometry_free(&g);
	}
	printf("# %u vertices, 14 bits: point cloud %zu bytes, encode %.2f ms (min of %d)\n", m.n, pc_len, enc_pc, reps);
	printf("# %u vertices, %u faces, 14 bits sequential: %zu bytes (float32 %zu), encode %.2f ms, decode %.2f ms\n", m.n,
	       m.nf, len, (size_t)m.n * 12, enc, dec);
	/* How fast is for make bench (tests/bench/bench_formats.sh sets the
	 * encode time beside the solve time); here: the frame encodes */
	CHECK("draco_encode_frame", rc == 0 && len > 0 && pc_len > 0, "encode failed: %s", err);
	mdraco_free(buf);
	/* 30 bits: Draco's entropy coder would allocate > 1 GiB here (see mdraco.cc) */
	/* judged by the peak resident size, not by time: a 1 GiB table would
	 * raise it by about that much */
	struct rusage ru0, ru1;
	getrusage(RUSAGE_SELF, &ru0);
	double t30 = now_ms();
	rc = mdraco_encode_mesh(m.P, m.n, m.T, m.nf, NULL, 30, &buf, &len, err, sizeof err);
	t30 = now_ms() - t30;
	getrusage(RUSAGE_SELF, &ru1);
	double grew_mb = (double)(ru1.ru_maxrss - ru0.ru_maxrss) / 1024.0;
	printf("# %u vertices, 30 bits sequential: %zu bytes, encode %.2f ms, peak RSS +%.1f MB\n", m.n, len, t30, grew_mb);
	CHECK("draco_encode_30bits_small_memory", rc == 0 && grew_mb < 256, "rc %d, peak RSS grew by %.1f MB", rc, grew_mb);
	if (rc == 0)
		mdraco_free(buf);
	mesh_free(&m);

	/* The decoder's cap of 1024 declared points + faces per input byte must
	 * admit the most compressible meshes we know: a flat regular grid through
	 * draco_encoder -cl 10 (valence edgebreaker), at 14 bits with a 10x margin,
	 * at 1 bit (degenerate, but real Draco output) at all. */
	if (run("command -v draco_encoder")) {
		SKIP("draco_items_per_byte_margin", "draco_encoder not installed");
		return;
	}
	m = grid(400, 400, 399.0f, 399.0f, 0.0f); /* integer coordinates: exact predictions */
	char path[256], cmd[768];
	snprintf(path, sizeof path, "%s/flat.obj", tmpdir);
	write_obj(path, m.P, m.n, m.T, m.nf);
	static const int qp[2] = {14, 1};
	for (int q = 0; q < 2; q++) {
		char name[64];
		snprintf(cmd, sizeof cmd, "draco_encoder -i %s/flat.obj -o %s/flat%d.drc -cl 10 -qp %d", tmpdir, tmpdir, qp[q],
			 qp[q]);
		snprintf(path, sizeof path, "%s/flat%d.drc", tmpdir, qp[q]);
		unsigned char *fb = run(cmd) == 0 ? read_file(path, &len) : NULL;
		rc = fb ? mdraco_decode(fb, len, NULL, &g, err, sizeof err) : -100;
		double ipb = fb ? (double)(m.n + m.nf) / (double)len : 0;
		printf("# flat %u-vertex grid, draco_encoder -cl 10 -qp %d: %zu bytes, %.1f points+faces per byte\n", m.n,
		       qp[q], fb ? len : 0, ipb);
		snprintf(name, sizeof name, "draco_items_per_byte_margin_%dbits", qp[q]);
		CHECK(name, rc == 0 && (qp[q] == 1 || ipb * 10 < 1024), "rc %d (%s), %.1f items per byte", rc, err, ipb);
		if (rc == 0)
			mdraco_geometry_free(&g);
		free(fb);
	}
	mesh_free(&m);
}

/* Real meshes from MESHIK_DATA (horse, elephant): draco_encoder-made
 * reference and pose correspond by rule 2; an OBJ reference refuses them;
 * frame sizes for the record. SKIP when the data or the tools are absent. */
static void test_real_data(void)
{
	const char *data = getenv("MESHIK_DATA");
	char path[600], path2[600], cmd[1700], err[512];
	if (!data)
		data = "../shared/data";
	snprintf(path, sizeof path, "%s/horse/reference.obj", data);
	snprintf(path2, sizeof path2, "%s/horse/poses/01.obj", data);
	if (access(path, F_OK) != 0) {
		SKIP_NO_DATA("draco_real_horse", path);
		return;
	}
	/* the horse is there: from here on it must be read */
	mesh_t ref, pose;
	int rr = read_obj(path, &ref), rp = rr ? -1 : read_obj(path2, &pose);
	CHECK("draco_real_horse_reads", rr == 0 && rp == 0 && ref.n == pose.n && ref.n > 0,
	      "%s: %s", rr ? path : path2, rr || rp ? "not readable as OBJ" : "vertex counts differ or are 0");
	if (rr || rp || ref.n != pose.n || ref.n == 0) {
		if (!rr)
			mesh_free(&ref);
		if (!rp)
			mesh_free(&pose);
		return;
	}
	if (run("command -v draco_encoder")) {
		SKIP("draco_real_horse", "draco_encoder not installed");
	} else {
		snprintf(cmd, sizeof cmd, "draco_encoder -i %s -o %s/h_ref.drc -cl 7 -qp 14 && draco_encoder -i %s -o %s/h_pose.drc -cl 7 -qp 14",
			 path, tmpdir, path2, tmpdir);
		int ok = run(cmd) == 0;
		size_t l1 = 0, l2 = 0;
		snprintf(path, sizeof path, "%s/h_ref.drc", tmpdir);
		snprintf(path2, sizeof path2, "%s/h_pose.drc", tmpdir);
		unsigned char *b1 = ok ? read_file(path, &l1) : NULL, *b2 = ok ? read_file(path2, &l2) : NULL;
		mdraco_geometry gr, ge;
		int r1 = b1 ? mdraco_decode(b1, l1, NULL, &gr, err, sizeof err) : -100;
		int r2 = b2 ? mdraco_decode(b2, l2, NULL, &ge, err, sizeof err) : -100;
		CHECK("draco_real_horse_decodes", r1 == 0 && r2 == 0 && r1 == 0 && gr.num_points == ref.n,
		      "rc %d %d (%s)", r1, r2, err);
		if (r1 == 0 && r2 == 0) {
			float *out = malloc((size_t)ref.n * 12);
			int rc = mdraco_match_reference(&ge, ref.T, ref.nf, ref.n, 0, out, err, sizeof err);
			CHECK("draco_real_horse_vs_obj_reference_refused", rc == MDRACO_E_ORDER, "rc %d: %s", rc, err);
			rc = mdraco_match_reference(&ge, gr.triangles, gr.num_faces, gr.num_points, 0, out, err, sizeof err);
			double rb = mdraco_error_bound(ref.P, ref.n, 14), pb = mdraco_error_bound(pose.P, pose.n, 14);
			int corr = rc == 0 && gr.num_points == ref.n;
			long bad = -1;
			/* decoded reference vertex i is the OBJ vertex nearest to it (within the bound) */
			for (uint32_t i = 0; corr && i < gr.num_points; i++) {
				uint32_t best = 0;
				double bd = 1e30;
				for (uint32_t v = 0; v < ref.n; v++) {
					double d = max_err(gr.positions + 3 * i, ref.P + 3 * v, 1);
					if (d < bd)
						bd = d, best = v;
				}
				if (bd > rb || max_err(out + 3 * i, pose.P + 3 * best, 1) > pb)
					corr = 0, bad = i;
			}
			CHECK("draco_real_horse_pose_matches_draco_reference", corr, "rc %d (%s), first bad vertex %ld", rc, err,
			      bad);
			printf("# horse, draco_encoder -cl 7 -qp 14: %zu bytes, %.2f points+faces per byte\n", l1,
			       (double)(gr.num_points + gr.num_faces) / (double)l1);
			free(out);
		}
		if (r1 == 0)
			mdraco_geometry_free(&gr);
		if (r2 == 0)
			mdraco_geometry_free(&ge);
		free(b1), free(b2);
	}
	/* frame sizes and encode times: horse and elephant, point cloud vs mesh */
	static const char *names[2] = {"horse", "elephant"};
	for (int k = 0; k < 2; k++) {
		mesh_t m;
		snprintf(path, sizeof path, "%s/%s/reference.obj", data, names[k]);
		if (k == 0)
			m = ref, ref.P = NULL, ref.T = NULL;
		else if (read_obj(path, &m))
			continue;
		static const int bitsv[3] = {11, 14, 16};
		for (int b = 0; b < 3; b++) {
			void *buf;
			size_t lp = 0, lm = 0;
			double tp = 1e9, tm = 1e9;
			for (int r = 0; r < 5; r++) {
				double t0 = now_ms();
				if (mdraco_encode_point_cloud(m.P, m.n, NULL, bitsv[b], &buf, &lp, err, sizeof err) == 0)
					mdraco_free(buf);
				double t1 = now_ms();
				if (mdraco_encode_mesh(m.P, m.n, m.T, m.nf, NULL, bitsv[b], &buf, &lm, err, sizeof err) == 0)
					mdraco_free(buf);
				double t2 = now_ms();
				tp = t1 - t0 < tp ? t1 - t0 : tp;
				tm = t2 - t1 < tm ? t2 - t1 : tm;
			}
			printf("# %s %u vertices, %d bits: point cloud %zu bytes (%.2f ms), sequential mesh %zu bytes (%.2f ms), "
			       "float32 %zu\n",
			       names[k], m.n, bitsv[b], lp, tp, lm, tm, (size_t)m.n * 12);
		}
		mesh_free(&m);
	}
	free(ref.P), free(ref.T), mesh_free(&pose);
}

int main(void)
{
	snprintf(tmpdir, sizeof tmpdir, "/tmp/meshik-draco-XXXXXX");
	if (!mkdtemp(tmpdir)) {
		CHECK("draco_tmpdir", 0, "mkdtemp failed");
		return 1;
	}
	static const struct {
		const char *name;
		void (*fn)(void);
	} parts[] = {{"roundtrip", test_roundtrip}, {"odd_boxes", test_odd_boxes}, {"point_cloud", test_point_cloud},
		     {"matching", test_matching},
		     {"id_rules", test_id_rules},   {"edgebreaker_topology", test_edgebreaker_topology},
		     {"cli", test_cli},             {"bad_input", test_bad_input},
		     {"figures", test_figures},     {"real_data", test_real_data}};
	for (size_t i = 0; i < sizeof parts / sizeof parts[0]; i++) {
		double t0 = now_ms();
		parts[i].fn();
		printf("# part %s: %.0f ms\n", parts[i].name, now_ms() - t0);
	}
	char cmd[128];
	snprintf(cmd, sizeof cmd, "rm -rf %s", tmpdir);
	if (system(cmd) != 0)
		printf("# could not remove %s\n", tmpdir);
	return CHECK_DONE();
}
