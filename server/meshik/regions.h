/*
 * regions.h - spatially varying example weights (Wampler 2016 style):
 * K regions on the reference, each with its own weight vector W_k (ne
 * values); triangle t blends them as w_t = sum_k phi_k(t) W_k. Private to
 * libmeshik (regions.c builds them, regsweep.c sweeps with them, solver.c
 * solves for W). Derived from the model and the handle set only.
 */
#ifndef MESHIK_REGIONS_H
#define MESHIK_REGIONS_H

#include "core.h"

typedef struct mk_regions {
	unsigned id;         /* distinct for every build (below 2^30; it keys
	                        the work space's weights cache, regsweep.c) */
	size_t K;            /* regions */
	size_t nt;
	uint32_t *handles;   /* the sorted handle set they were built for */
	size_t nh;
	uint32_t *centre;    /* K vertices: the handles, then farthest points */
	uint32_t *ptr;       /* nt + 1: triangle t's phi at [ptr[t], ptr[t+1]), at least one
	                        (its nearest centre's phi is the largest) */
	uint32_t *reg;       /* region of each phi value */
	double *phi;         /* the values, summing to 1 per triangle */
	/* the same phi by block of MK_LANES triangles (the sweeps' unit): block
	 * b's regions (the union over its lanes) at [bptr[b], bptr[b+1]) of
	 * breg, their values lane-major in bphi (MK_LANES per entry, 0 in a lane
	 * the region does not reach; padded lanes repeat the last triangle) */
	size_t nblocks;
	uint32_t *bptr, *breg;
	double *bphi;
	double *area;        /* nt: reference triangle areas */
	double *omega;       /* K: sum_t area_t phi_k(t) / total area */
	uint32_t *adj;       /* nadj pairs (k < l) of adjacent hard regions */
	size_t nadj;
	double width;        /* s: mean geodesic distance centre -> nearest centre */
	int rest;            /* the rest pose as an implicit example: triangle t's
	                        stretch is sum_i w_t,i S_i + (1 - sum_i w_t,i) I
	                        (log R unchanged), so w_t = 0 is the reference;
	                        1 after mk_regions_build (the library's default,
	                        MK_REGION_REST); the solver sets it from
	                        meshik_solver_options.region_rest */
	double *tied;        /* ne: 1 where example i's weight is taken from the
	                        rest pose's (c = 1 - sum_i tied_i w_t,i), 0 where
	                        the example is the rest pose itself (log R = 0,
	                        S = I on every triangle, to 1e-9): its weight
	                        already is the rest's, and tied it would move
	                        nothing (a direction of W only the weight
	                        penalty holds) */
} mk_regions;

/* The most regions a solver builds, and the most weight unknowns K ne
 * (a full iteration solves 3 (K ne + 1) right-hand sides and keeps them
 * per thread: a handle set of thousands of vertices must not make K that
 * large; past the cap the later handles are not centres). */
#define MK_REGIONS_MAX 256
/* The default of meshik_solver_options.region_rest and of mk_regions.rest
 * (README: the leave-one-out table). */
#define MK_REGION_REST 1
#define MK_REGION_UNKNOWNS_MAX 256

/*
 * Builds K_eff = min(max(K, nh), MK_REGIONS_MAX, MK_REGION_UNKNOWNS_MAX / ne,
 * referenced vertices; at least 1)
 * regions: centres are the sorted handles, then geodesic farthest points
 * along the edge graph of the reference; phi_k(t) = exp(-(d_k^2 -
 * min_l d_l^2) / s^2) normalised, values below 1e-6 dropped (then
 * normalised again); adjacency from the nearest-centre labels of the
 * vertices at either end of an edge. handles: sorted, distinct.
 * NULL with MESHIK_ENOMEM on allocation failure.
 */
mk_regions *mk_regions_build(const meshik_model *m, const uint32_t *handles, size_t nh, size_t K, meshik_error *err);
void mk_regions_free(mk_regions *rg);

/* labels (nv) = per vertex, the region of the largest phi among its
 * triangles (UINT32_MAX: in no triangle). */
void mk_regions_vertex_labels(const mk_regions *rg, const meshik_model *m, uint32_t *labels);

/* w (ne) = sum_k omega_k W_k: the area-weighted mean of the blended weights. */
void mk_regions_mean(const mk_regions *rg, const double *W, size_t ne, double *w);

/* Wt (to->K x ne) = the least-squares fit, in area-weighted per-triangle
 * blends, of the blend of Wf on `from` (same model). 0 or -1 (no memory). */
int mk_regions_transfer(const mk_regions *from, const double *Wf, const mk_regions *to, double *Wt, size_t ne);

/*
 * The regularisation E = beta sum_{adjacent (k,l)} |W_k - W_l|^2 + alpha
 * sum_k |W_k - mean(W)|^2 = W^T Q W. Returns E; adds Q W (the half
 * gradient) to g and Q to N (K ne x K ne, row-major) when not NULL.
 */
double mk_regions_penalty(const mk_regions *rg, double beta, double alpha, const double *W, size_t ne, double *g,
                          double *N);

/* regsweep.c: the sweeps of sweep.c (same contracts, nonlinear space) with
 * weights W (K ne, region-major) blended per triangle. The weights cache
 * of the work space is not used across calls (see regsweep.c). */
void mk_rsweep_rhs(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W);
double mk_rsweep_residual(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W,
                          const double *pos, double *grad);
void mk_rsweep_full_rhs(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W);
double mk_rsweep_full_reduce(meshik_workspace *ws, const meshik_model *m, const mk_regions *rg, const double *W,
                             const double *const *X, double *pos, double *N, double *grad);
/* out (count x 3 nw) = the rows of verts in the Jacobian columns (3 ..
 * 3 nw + 2) of the last mk_rsweep_full_rhs, before the fixed rows were
 * zeroed: mk_sweep_acc_rows for the regions' row length 3 (nw + 1). */
void mk_rsweep_acc_rows(const meshik_workspace *ws, const meshik_model *m, const mk_regions *rg,
                        const uint32_t *verts, size_t count, double *out);
/* The blended feature f_t (9 per triangle, row-major T_t) at W, and with
 * jac non-NULL its Jacobian (9 nt x K ne, column-major) — the reference
 * the tests compare the sweeps and finite differences with; ne <= 64. */
void mk_regions_features(const meshik_model *m, const mk_regions *rg, const double *W, double *f, double *jac);

/* workspace.c: mk_ws_reserve for nw weight unknowns (>= m->ne). */
int mk_ws_reserve_nw(meshik_workspace *ws, const meshik_model *m, size_t nw);

#endif
