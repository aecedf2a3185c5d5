/*
 * fuzz_mdraco.c - libFuzzer target for the Draco shim's decoder (mdraco.h).
 *
 * Feeds arbitrary bytes to mdraco_decode under tight limits and, when a
 * buffer decodes, checks the output contract (finite positions, indices in
 * range, non-negative ids), runs the pure-C correspondence code on it
 * (mdraco_match_reference against its own connectivity, which must succeed
 * when it has no ids; mdraco_apply_point_ids), and re-encodes it with the
 * sequential encoders: the round trip must keep order, faces and ids exactly
 * and positions within mdraco_error_bound. A violation aborts, which
 * libFuzzer reports as a crash. The first byte picks lim.expect so that the
 * kind checks are exercised too. Built and run by tests/integration/fuzz_mdraco.sh.
 */
#include "mdraco.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	char err[256];
	mdraco_limits lim = {1u << 20, 1u << 16, 1u << 17, 0, 0};
	if (size > 0 && data[0] < 3) /* a Draco buffer starts with 'D': only our prefix tweaks */
		lim.expect = data[0], data++, size--;
	mdraco_geometry g;
	int rc = mdraco_decode(data, size, &lim, &g, err, sizeof err);
	if (rc != MDRACO_OK) {
		if (rc >= 0 || err[0] == '\0' || g.positions || g.triangles || g.point_ids)
			abort();
		return 0;
	}
	if (g.num_points == 0 || g.num_points > lim.max_points || g.num_faces > lim.max_faces || !g.positions)
		abort();
	if (g.is_mesh != (g.num_faces > 0))
		abort();
	for (size_t i = 0; i < (size_t)g.num_points * 3; i++)
		if (!isfinite(g.positions[i]))
			abort();
	for (size_t i = 0; i < (size_t)g.num_faces * 3; i++)
		if (g.triangles[i] >= g.num_points)
			abort();
	if (g.point_ids)
		for (uint32_t i = 0; i < g.num_points; i++)
			if (g.point_ids[i] < 0)
				abort();
	if (g.is_mesh) {
		float *out = malloc((size_t)g.num_points * 3 * sizeof(float));
		if (!out)
			abort();
		rc = mdraco_match_reference(&g, g.triangles, g.num_faces, g.num_points, 0, out, err, sizeof err);
		if (!g.point_ids && rc != MDRACO_OK) /* its own connectivity must match */
			abort();
		free(out);
	}
	/* Re-encode what decoded (sequential) and decode again: order, faces and
	 * ids must survive exactly, positions within the bound of the new bits. */
	{
		int bits = 1 + (int)(size % 30);
		void *buf = NULL;
		size_t len = 0;
		rc = g.is_mesh ? mdraco_encode_mesh(g.positions, g.num_points, g.triangles, g.num_faces, g.point_ids, bits,
						    &buf, &len, err, sizeof err)
			       : mdraco_encode_point_cloud(g.positions, g.num_points, g.point_ids, bits, &buf, &len, err,
							   sizeof err);
		if (rc == MDRACO_E_ARG && (strstr(err, "range too large") || strstr(err, "too large to quantize"))) {
			/* documented refusals (mdraco.h) */
			mdraco_geometry_free(&g);
			return 0;
		}
		if (rc != MDRACO_OK)
			abort();
		mdraco_geometry h;
		mdraco_limits big = {0, 0, 0, 0, 0};
		rc = mdraco_decode(buf, len, &big, &h, err, sizeof err);
		if (rc != MDRACO_OK || h.num_points != g.num_points || h.num_faces != g.num_faces || h.is_mesh != g.is_mesh ||
		    !h.point_ids != !g.point_ids)
			abort();
		if (g.num_faces && memcmp(h.triangles, g.triangles, (size_t)g.num_faces * 3 * sizeof(uint32_t)))
			abort();
		if (g.point_ids && memcmp(h.point_ids, g.point_ids, (size_t)g.num_points * sizeof(int32_t)))
			abort();
		double bound = mdraco_error_bound(g.positions, g.num_points, bits);
		for (size_t i = 0; i < (size_t)g.num_points * 3; i++)
			if (fabs((double)h.positions[i] - g.positions[i]) > bound)
				abort();
		mdraco_geometry_free(&h);
		mdraco_free(buf);
	}
	rc = mdraco_apply_point_ids(&g, 0, 0, err, sizeof err);
	if (rc == MDRACO_OK && g.point_ids)
		abort();
	mdraco_geometry_free(&g);
	return 0;
}
