/*
 * testsweep.h - the per-triangle reference that the block-pass tests
 * (test_sweep_blocks.c, test_regsweep_blocks.c) compare the passes with,
 * written out the plain way (static inline, as testmesh.h).
 */
#ifndef MESHIK_TESTSWEEP_H
#define MESHIK_TESTSWEEP_H
#include "core.h"

/* One feature row r (y: 3 values) of triangle j: adds Gh_j^T y to rhs
 * (3 per vertex) at the triangle's corners, writes the residual row
 * Gh_j e - P y at pos into res[3 r .. 3 r + 2] and returns its squared
 * length. */
static inline double ts_triangle_row(const meshik_model *m, size_t j, int r, const double *y, const double *pos,
                                     double *rhs, double res[9])
{
	const uint32_t *t = m->tri + 3 * j;
	const double *g = m->op[j].g, *d = m->op[j].d;
	double a1 = g[0] * y[0] + g[2] * y[1] + g[4] * y[2], a2 = g[1] * y[0] + g[3] * y[1] + g[5] * y[2];
	rhs[3 * t[1] + (size_t)r] += a1;
	rhs[3 * t[2] + (size_t)r] += a2;
	rhs[3 * t[0] + (size_t)r] -= a1 + a2;
	double e1 = pos[3 * t[1] + (size_t)r] - pos[3 * t[0] + (size_t)r];
	double e2 = pos[3 * t[2] + (size_t)r] - pos[3 * t[0] + (size_t)r];
	double dy = d[0] * y[0] + d[1] * y[1] + d[2] * y[2], E = 0;
	for (int c = 0; c < 3; c++) {
		res[3 * r + c] = g[2 * c] * e1 + g[2 * c + 1] * e2 - (y[c] - d[c] * dy);
		E += res[3 * r + c] * res[3 * r + c];
	}
	return E;
}

#endif
