/*
 * mdraco_export.c - the C half of tests/integration/test_draco_js.sh.
 *
 *   mdraco_export export DIR   writes Draco buffers made by meshik's shim
 *                              (proto/mdraco.h) and expected.json (the exact
 *                              inputs and the error bound of each file) for
 *                              tests/js/check_draco3d.mjs to decode with draco3d;
 *   mdraco_export check DIR    decodes the buffers draco3d's encoder wrote
 *                              (js_*.drc) with the shim and compares them with
 *                              the same deterministic grid (prints PASS/FAIL).
 *
 * Both sides build the grid from one formula (grid_point below and gridPoint
 * in check_draco3d.mjs), rounded to float32.
 */
#include "mdraco.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { NX = 23, NY = 13, N = NX * NY, NF = 2 * (NX - 1) * (NY - 1), NH = 40 };

static float P[3 * N];
static uint32_t T[3 * NF];
static int32_t IDS[N];
static float HP[3 * NH];
static int32_t HID[NH];
static int failures;

static void build(void)
{
	for (int j = 0; j < NY; j++)
		for (int i = 0; i < NX; i++) {
			int v = j * NX + i;
			P[3 * v] = (float)(i * 0.05);
			P[3 * v + 1] = (float)(j * 0.07);
			P[3 * v + 2] = (float)(0.2 * sin(0.5 * i) * cos(0.3 * j));
			IDS[v] = v;
		}
	for (int j = 0, f = 0; j < NY - 1; j++)
		for (int i = 0; i < NX - 1; i++, f += 2) {
			uint32_t a = (uint32_t)(j * NX + i), b = a + 1, c = a + NX, d = c + 1;
			T[3 * f] = a, T[3 * f + 1] = b, T[3 * f + 2] = d;
			T[3 * f + 3] = a, T[3 * f + 4] = d, T[3 * f + 5] = c;
		}
	for (int k = 0; k < NH; k++) {
		HID[k] = (k * 37 + 5) % N;
		for (int c = 0; c < 3; c++)
			HP[3 * k + c] = (float)(P[3 * HID[k] + c] + 0.01 * k);
	}
}

static void report(const char *name, int ok, const char *why)
{
	if (ok)
		printf("PASS %s\n", name);
	else {
		printf("FAIL %s: %s\n", name, why);
		failures++;
	}
}

static void put_floats(FILE *f, const float *a, size_t n)
{
	fputc('[', f);
	for (size_t i = 0; i < n; i++)
		fprintf(f, "%s%.9g", i ? "," : "", a[i]);
	fputc(']', f);
}
static void put_u32(FILE *f, const uint32_t *a, size_t n)
{
	fputc('[', f);
	for (size_t i = 0; i < n; i++)
		fprintf(f, "%s%u", i ? "," : "", a[i]);
	fputc(']', f);
}
static void put_i32(FILE *f, const int32_t *a, size_t n)
{
	fputc('[', f);
	for (size_t i = 0; i < n; i++)
		fprintf(f, "%s%d", i ? "," : "", a[i]);
	fputc(']', f);
}

static int export_one(const char *dir, FILE *js, int *first, const char *file, const char *kind, int bits, int rc,
		      void *buf, size_t len, const float *pos, uint32_t n, const uint32_t *tri, uint32_t nf,
		      const int32_t *ids)
{
	char path[512], err[64];
	if (rc) {
		snprintf(err, sizeof err, "encoder status %d", rc);
		report(file, 0, err);
		return 1;
	}
	snprintf(path, sizeof path, "%s/%s", dir, file);
	FILE *f = fopen(path, "wb");
	if (!f || fwrite(buf, 1, len, f) != len) {
		report(file, 0, "cannot write");
		return 1;
	}
	fclose(f);
	mdraco_free(buf);
	fprintf(js, "%s{\"file\":\"%s\",\"kind\":\"%s\",\"bits\":%d,\"bound\":%.9g,\"positions\":", *first ? "" : ",\n",
		file, kind, bits, mdraco_error_bound(pos, n, bits));
	put_floats(js, pos, 3 * (size_t)n);
	fprintf(js, ",\"triangles\":");
	put_u32(js, tri, tri ? 3 * (size_t)nf : 0);
	fprintf(js, ",\"ids\":");
	put_i32(js, ids, ids ? n : 0);
	fputc('}', js);
	*first = 0;
	return 0;
}

static int do_export(const char *dir)
{
	char path[512];
	snprintf(path, sizeof path, "%s/expected.json", dir);
	FILE *js = fopen(path, "w");
	if (!js)
		return 1;
	int first = 1, bad = 0, rc;
	void *b;
	size_t l;
	fprintf(js, "[");
	static const int bits[] = {11, 14, 16, 24}; /* 24: raw attribute storage */
	for (int k = 0; k < 4; k++) {
		char name[64];
		snprintf(name, sizeof name, "meshik_mesh_seq%d.drc", bits[k]);
		rc = mdraco_encode_mesh(P, N, T, NF, NULL, bits[k], &b, &l, NULL, 0);
		bad |= export_one(dir, js, &first, name, "mesh_seq", bits[k], rc, b, l, P, N, T, NF, NULL);
		snprintf(name, sizeof name, "meshik_points%d.drc", bits[k]);
		rc = mdraco_encode_point_cloud(P, N, NULL, bits[k], &b, &l, NULL, 0);
		bad |= export_one(dir, js, &first, name, "points", bits[k], rc, b, l, P, N, NULL, 0, NULL);
	}
	rc = mdraco_encode_point_cloud(HP, NH, HID, 14, &b, &l, NULL, 0);
	bad |= export_one(dir, js, &first, "meshik_handles14.drc", "points_ids", 14, rc, b, l, HP, NH, NULL, 0, HID);
	rc = mdraco_encode_mesh_edgebreaker(P, N, T, NF, IDS, 14, &b, &l, NULL, 0);
	bad |= export_one(dir, js, &first, "meshik_mesh_eb_ids14.drc", "mesh_eb_ids", 14, rc, b, l, P, N, T, NF, IDS);
	fprintf(js, "]\n");
	fclose(js);
	return bad;
}

static unsigned char *slurp(const char *dir, const char *file, size_t *len)
{
	char path[512];
	snprintf(path, sizeof path, "%s/%s", dir, file);
	FILE *f = fopen(path, "rb");
	if (!f)
		return NULL;
	fseek(f, 0, SEEK_END);
	long n = ftell(f);
	fseek(f, 0, SEEK_SET);
	unsigned char *b = malloc(n > 0 ? (size_t)n : 1);
	*len = fread(b, 1, (size_t)(n > 0 ? n : 0), f);
	fclose(f);
	return b;
}

static double max_err(const float *a, const float *b, size_t n)
{
	double e = 0;
	for (size_t i = 0; i < 3 * n; i++)
		if (fabs((double)a[i] - b[i]) > e)
			e = fabs((double)a[i] - b[i]);
	return e;
}

/* A buffer from draco3d's encoder, decoded by the shim. */
static void check_one(const char *dir, const char *file, const char *test)
{
	char err[512], why[700];
	size_t len;
	unsigned char *b = slurp(dir, file, &len);
	if (!b) {
		report(test, 0, "the JavaScript side wrote no file");
		return;
	}
	mdraco_geometry g;
	int rc = mdraco_decode(b, len, NULL, &g, err, sizeof err);
	free(b);
	if (rc) {
		snprintf(why, sizeof why, "decode: %s", err);
		report(test, 0, why);
		return;
	}
	int ok = 0;
	if (strstr(file, "handles")) { /* handle update: point ids name the vertices */
		double bound = mdraco_error_bound(HP, NH, 14);
		ok = !g.is_mesh && g.num_points == NH && g.point_ids;
		for (uint32_t i = 0; ok && i < NH; i++) {
			int k = -1;
			for (int h = 0; h < NH; h++)
				if (HID[h] == g.point_ids[i])
					k = h;
			ok = k >= 0 && max_err(g.positions + 3 * i, HP + 3 * k, 1) <= bound;
		}
		snprintf(why, sizeof why, "mesh %d, %u points, ids %s", g.is_mesh, g.num_points, g.point_ids ? "yes" : "no");
	} else { /* a mesh: the reference-matching rule must accept it in our order */
		float *out = malloc(sizeof P);
		double bound = mdraco_error_bound(P, N, 14);
		rc = mdraco_match_reference(&g, T, NF, N, 0, out, err, sizeof err);
		ok = rc == 0 && max_err(out, P, N) <= bound;
		snprintf(why, sizeof why, "match rc %d (%s), ids %s", rc, err, g.point_ids ? "yes" : "no");
		free(out);
	}
	report(test, ok, why);
	mdraco_geometry_free(&g);
}

/* draco3d merged the duplicate-position vertices 1 and 3 of this mesh when
 * it had no ids: the shim must refuse it (never pair by buffer position),
 * and accept the version with ids. */
static void check_dup(const char *dir)
{
	static const float DP[15] = {0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 0, 0, 1, 1, 0};
	static const uint32_t DT[6] = {0, 1, 2, 3, 4, 2};
	static const char *files[2] = {"js_dup_noids.drc", "js_dup_ids.drc"};
	static const char *tests[2] = {"draco_js_merged_duplicates_refused", "draco_js_duplicates_with_ids_accepted"};
	for (int k = 0; k < 2; k++) {
		char err[512], why[700];
		size_t len;
		unsigned char *b = slurp(dir, files[k], &len);
		mdraco_geometry g;
		int rc = b ? mdraco_decode(b, len, NULL, &g, err, sizeof err) : -100;
		free(b);
		if (rc) {
			snprintf(why, sizeof why, "decode rc %d", rc);
			report(tests[k], 0, why);
			continue;
		}
		float out[15];
		unsigned np = g.num_points;
		rc = mdraco_match_reference(&g, DT, 2, 5, 0, out, err, sizeof err);
		int ok = k == 0 ? rc == MDRACO_E_ORDER && np == 4 : rc == 0 && max_err(out, DP, 5) <= mdraco_error_bound(DP, 5, 14);
		snprintf(why, sizeof why, "%u points, match rc %d (%s)", np, rc, err);
		report(tests[k], ok, why);
		mdraco_geometry_free(&g);
	}
}

int main(int argc, char **argv)
{
	if (argc != 3 || (strcmp(argv[1], "export") && strcmp(argv[1], "check"))) {
		fprintf(stderr, "usage: mdraco_export export|check DIR\n");
		return 2;
	}
	build();
	if (!strcmp(argv[1], "export"))
		return do_export(argv[2]);
	check_one(argv[2], "js_handles_ids_meta.drc", "draco_js_encoder_handles_with_point_id_metadata");
	check_one(argv[2], "js_handles_ids_nometa.drc", "draco_js_encoder_handles_first_generic_int");
	check_one(argv[2], "js_mesh_seq.drc", "draco_js_encoder_sequential_mesh_keeps_order");
	check_one(argv[2], "js_mesh_eb_ids.drc", "draco_js_encoder_edgebreaker_mesh_with_ids");
	check_dup(argv[2]);
	return failures ? 1 : 0;
}
