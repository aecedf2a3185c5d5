/*
 * testregions.h - the check that test_regions.c and test_region_rest.c
 * share: the regions' blended features' Jacobian against central
 * differences (static inline, as testmesh.h: each test is its own program).
 */
#ifndef MESHIK_TESTREGIONS_H
#define MESHIK_TESTREGIONS_H
#include "regions.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The largest |central difference - jac| over every feature and weight
 * of rg at W (jac: mk_regions_features' Jacobian at W, 9 nt per weight),
 * with *scale the largest |jac|. Step 1e-6: the differences' truncation
 * error is about 1e-12 of the features' curvature, far below the 1e-7
 * relative the tests allow. Returns INFINITY when out of memory. */
static inline double tr_jacobian_fd_error(const meshik_model *m, const mk_regions *rg, const double *W,
                                          const double *jac, double *scale)
{
	const size_t nt = m->nt, nw = rg->K * m->ne;
	double *Wp = malloc(nw * sizeof *Wp), *fp = malloc(9 * nt * sizeof *fp), *fm = malloc(9 * nt * sizeof *fm);
	double worst = 0, h = 1e-6;
	*scale = 0;
	if (!Wp || !fp || !fm) worst = INFINITY;
	for (size_t c = 0; c < nw && worst < INFINITY; c++) {
		memcpy(Wp, W, nw * sizeof *W);
		Wp[c] += h;
		mk_regions_features(m, rg, Wp, fp, NULL);
		Wp[c] -= 2 * h;
		mk_regions_features(m, rg, Wp, fm, NULL);
		for (size_t q = 0; q < 9 * nt; q++) {
			worst = fmax(worst, fabs((fp[q] - fm[q]) / (2 * h) - jac[c * 9 * nt + q]));
			*scale = fmax(*scale, fabs(jac[c * 9 * nt + q]));
		}
	}
	free(Wp); free(fp); free(fm);
	return worst;
}

#endif
