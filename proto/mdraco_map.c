/*
 * mdraco_map.c - vertex correspondence for decoded Draco geometry (pure C).
 *
 * Draco's edgebreaker encoder renumbers vertices, drops unreferenced ones
 * and splits non-manifold ones into several points; its sequential encoder
 * keeps the order. An example pose only means something if vertex i is the
 * reference's vertex i, so the rule (mdraco.h, issue 4 item 3) is:
 *   - a point-id attribute says which reference vertex each point is: remap
 *     through it, demanding full coverage, agreeing split copies and (for an
 *     example) the reference's connectivity after the remap;
 *   - without ids, only an exact connectivity match proves correspondence;
 *   - anything else is refused with a message saying how to encode it.
 * Faces are compared as a multiset of corner triples brought to a canonical
 * rotation (smallest index first, orientation kept), sorted with qsort.
 * Also here: the quantization error bound and the status names.
 */
#include "mdraco.h"
#include "mdraco_internal.h"

#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int mdraco_fail(char *err, size_t errlen, int status, const char *fmt, ...)
{
	if (err && errlen) {
		va_list ap;
		va_start(ap, fmt);
		vsnprintf(err, errlen, fmt, ap);
		va_end(ap);
	}
	return status;
}

double mdraco_error_bound(const float *positions, uint32_t n, int bits)
{
	if (!positions || n == 0 || bits < 1 || bits > 30)
		return 0;
	/* the range as Draco computes it: in float */
	float lo[3], hi[3];
	double amax = 0;
	for (int k = 0; k < 3; k++)
		lo[k] = hi[k] = positions[k];
	for (size_t i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			float v = positions[3 * i + k];
			if (v < lo[k])
				lo[k] = v;
			if (v > hi[k])
				hi[k] = v;
			if (fabs((double)v) > amax)
				amax = fabs((double)v);
		}
	float rf = 0.0f;
	for (int k = 0; k < 3; k++)
		if (hi[k] - lo[k] > rf)
			rf = hi[k] - lo[k];
	double range = rf; /* below 2^-60 the encoders store floats losslessly: the bound still holds */
	/* Half a quantization step, plus Draco's float arithmetic: the quantizer
	 * and dequantizer each round a product of magnitude <= range and the
	 * min offset adds/subtracts values of magnitude <= amax + range, each
	 * rounding costing <= FLT_EPSILON/2 relative; 8 such roundings is a
	 * generous cover (the test checks 30 bits, where this term dominates). */
	return 0.5 * range / (double)((1u << bits) - 1) + 4.0 * FLT_EPSILON * (amax + range);
}

const char *mdraco_status_name(int status)
{
	switch (status) {
	case MDRACO_OK: return "ok";
	case MDRACO_E_ARG: return "bad argument";
	case MDRACO_E_INVALID: return "invalid";
	case MDRACO_E_LIMIT: return "limit exceeded";
	case MDRACO_E_TOO_LARGE: return "too large";
	case MDRACO_E_KIND: return "wrong geometry kind";
	case MDRACO_E_ORDER: return "vertex order";
	case MDRACO_E_MISMATCH: return "mismatch";
	case MDRACO_E_NOMEM: return "out of memory";
	case MDRACO_E_INTERNAL: return "internal";
	default: return "unknown";
	}
}

/*
 * The core of the id remap: fills pos_out (count x 3) and map (num_points,
 * old point -> new index) from g's ids; count = max id + 1 (or expect).
 * Returns MDRACO_OK or MDRACO_E_ORDER with a message.
 */
static int remap_by_ids(const mdraco_geometry *g, uint32_t count, float tol, float *pos_out,
			char *err, size_t errlen)
{
	unsigned char *seen = calloc(count ? count : 1, 1);
	if (!seen)
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory remapping point ids");
	for (uint32_t i = 0; i < g->num_points; i++) {
		uint32_t id = (uint32_t)g->point_ids[i];
		if (id >= count) {
			free(seen);
			return mdraco_fail(err, errlen, MDRACO_E_ORDER,
					"Draco point %u has point id %u, out of range (the reference has %u vertices)", i,
					id, count);
		}
		const float *p = g->positions + 3 * (size_t)i;
		float *q = pos_out + 3 * (size_t)id;
		if (!seen[id]) {
			seen[id] = 1;
			memcpy(q, p, 3 * sizeof(float));
		} else if (fabsf(p[0] - q[0]) > tol || fabsf(p[1] - q[1]) > tol || fabsf(p[2] - q[2]) > tol) {
			free(seen);
			return mdraco_fail(err, errlen, MDRACO_E_ORDER,
					"Draco points with point id %u have different positions "
					"(%g %g %g vs %g %g %g): a split vertex must keep one position",
					id, p[0], p[1], p[2], q[0], q[1], q[2]);
		}
	}
	for (uint32_t v = 0; v < count; v++)
		if (!seen[v]) {
			free(seen);
			return mdraco_fail(err, errlen, MDRACO_E_ORDER,
					"no Draco point has point id %u, but every reference vertex needs one "
					"(Draco drops vertices that no triangle uses)",
					v);
		}
	free(seen);
	return MDRACO_OK;
}

int mdraco_apply_point_ids(mdraco_geometry *g, uint32_t expect_points, float tol, char *err, size_t errlen)
{
	if (err && errlen)
		err[0] = '\0';
	if (!g || !g->positions || g->num_points == 0 || !(tol >= 0))
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_apply_point_ids: bad arguments");
	if (!g->point_ids)
		return MDRACO_OK;
	uint32_t count = expect_points;
	if (count == 0) {
		for (uint32_t i = 0; i < g->num_points; i++)
			if ((uint32_t)g->point_ids[i] + 1 > count)
				count = (uint32_t)g->point_ids[i] + 1;
		if (count > g->num_points)
			return mdraco_fail(err, errlen, MDRACO_E_ORDER,
					"Draco point ids go up to %u but there are only %u points: ids must number the "
					"vertices 0..n-1 without gaps",
					count - 1, g->num_points);
	}
	float *P = malloc((size_t)count * 3 * sizeof(float));
	if (!P)
		return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory remapping point ids");
	int rc = remap_by_ids(g, count, tol, P, err, errlen);
	if (rc) {
		free(P);
		return rc;
	}
	for (size_t c = 0; c < (size_t)g->num_faces * 3; c++)
		g->triangles[c] = (uint32_t)g->point_ids[g->triangles[c]];
	free(g->positions);
	free(g->point_ids);
	g->positions = P;
	g->point_ids = NULL;
	g->num_points = count;
	return MDRACO_OK;
}

/* Canonical rotation of a face: smallest index first, cyclic order kept. */
static void canon_face(const uint32_t *t, uint32_t *o)
{
	int m = 0;
	if (t[1] < t[m])
		m = 1;
	if (t[2] < t[m])
		m = 2;
	o[0] = t[m];
	o[1] = t[(m + 1) % 3];
	o[2] = t[(m + 2) % 3];
}

static int cmp_face(const void *a, const void *b)
{
	const uint32_t *x = a, *y = b;
	for (int k = 0; k < 3; k++)
		if (x[k] != y[k])
			return x[k] < y[k] ? -1 : 1;
	return 0;
}

/* 1 if the two face lists are the same multiset of canonically rotated faces; -1 on no memory. */
static int same_faces(const uint32_t *a, const uint32_t *b, uint32_t nf)
{
	uint32_t *ca = malloc((size_t)nf * 3 * sizeof(uint32_t));
	uint32_t *cb = malloc((size_t)nf * 3 * sizeof(uint32_t));
	if (!ca || !cb) {
		free(ca);
		free(cb);
		return -1;
	}
	for (size_t f = 0; f < nf; f++) {
		canon_face(a + 3 * f, ca + 3 * f);
		canon_face(b + 3 * f, cb + 3 * f);
	}
	qsort(ca, nf, 3 * sizeof(uint32_t), cmp_face);
	qsort(cb, nf, 3 * sizeof(uint32_t), cmp_face);
	int same = memcmp(ca, cb, (size_t)nf * 3 * sizeof(uint32_t)) == 0;
	free(ca);
	free(cb);
	return same;
}

int mdraco_match_reference(const mdraco_geometry *g, const uint32_t *ref_triangles, uint32_t ref_faces,
			   uint32_t ref_points, float tol, float *out_positions, char *err, size_t errlen)
{
	if (err && errlen)
		err[0] = '\0';
	if (!g || !g->positions || !ref_triangles || ref_faces == 0 || ref_points == 0 || !out_positions ||
	    !(tol >= 0))
		return mdraco_fail(err, errlen, MDRACO_E_ARG, "mdraco_match_reference: bad arguments");
	if (!g->is_mesh || g->num_faces == 0)
		return mdraco_fail(err, errlen, MDRACO_E_KIND,
				"a Draco point cloud was given where a mesh (with faces) is needed");
	if (g->point_ids) {
		float *P = malloc((size_t)ref_points * 3 * sizeof(float));
		uint32_t *T = malloc((size_t)g->num_faces * 3 * sizeof(uint32_t));
		if (!P || !T) {
			free(P);
			free(T);
			return mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory matching a Draco mesh");
		}
		int rc = remap_by_ids(g, ref_points, tol, P, err, errlen);
		if (rc == MDRACO_OK) {
			for (size_t c = 0; c < (size_t)g->num_faces * 3; c++)
				T[c] = (uint32_t)g->point_ids[g->triangles[c]];
			int same = g->num_faces == ref_faces ? same_faces(T, ref_triangles, ref_faces) : 0;
			if (same < 0)
				rc = mdraco_fail(err, errlen, MDRACO_E_NOMEM, "out of memory matching a Draco mesh");
			else if (!same)
				rc = mdraco_fail(err, errlen, MDRACO_E_MISMATCH,
					      "the Draco mesh's triangles, renumbered through its point ids, are not the "
					      "reference's (%u vs %u triangles)",
					      g->num_faces, ref_faces);
			else
				memcpy(out_positions, P, (size_t)ref_points * 3 * sizeof(float));
		}
		free(P);
		free(T);
		return rc;
	}
	if (g->num_points == ref_points && g->num_faces == ref_faces &&
	    memcmp(g->triangles, ref_triangles, (size_t)ref_faces * 3 * sizeof(uint32_t)) == 0) {
		memcpy(out_positions, g->positions, (size_t)ref_points * 3 * sizeof(float));
		return MDRACO_OK;
	}
	return mdraco_fail(err, errlen, MDRACO_E_ORDER,
			"no point ids, and the triangles (%u points, %u faces) are not the reference's (%u, %u) "
			"in order: edgebreaker and draco_encoder renumber vertices; encode with "
			"MESH_SEQUENTIAL_ENCODING from your arrays or add a point_id attribute",
			g->num_points, g->num_faces, ref_points, ref_faces);
}
