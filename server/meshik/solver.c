/*
 * solver.c - MeshIK's solve: Gauss-Newton in the weights w, each pose an
 * exact sparse solve with one reused factorization.
 *
 * The energy is E(x, w) = sum_r |Gh x_r - P f_r(w)|^2 (+ the soft-handle
 * terms and the linear space's penalty lambda |w|^2), r = x, y, z, over
 * the vertices alone (features.c eliminates the fourth vertices). For
 * fixed w the optimal pose is one solve with 3 right-hand sides,
 * K x*_r = Gh^T f_r(w) (- the fixed handles' part). The reduced energy
 * E(w) = E(x*(w), w) has the exact gradient -sum_r J_r^T res_r at x*(w)
 * alone (the optimality of x* removes the x terms), so
 *
 *   a quasi-Newton iteration is one 3-column solve and two sweeps:
 *   the gradient at the current w, then the step d = -N^{-1} g with the
 *   m x m Gauss-Newton matrix N kept from the last full iteration, then
 *   the exact pose x*(w + d).
 *
 * A full iteration also solves for Z = K^{-1} Gh^T J (3 m more columns)
 * and forms N = sum_r D_r^T D_r with D_r = Gh Z_r - P J_r: the Schur
 * complement of the (x, w) normal equations (formed as such, sum_r
 * J_r^T P^T P J_r - Z_r^T C_r, in the nonlinear space with hard handles:
 * schur_form; from the residuals otherwise). N
 * depends on w and on the handle vertex set only (not on where the
 * handles are), so a drag keeps it. A frame predicts the gradient at (w,
 * the new handles) without a solve (the pose is linear in the handles at
 * fixed w; predicted_step), steps, and solves once at the new weights;
 * more steps follow only if the stopping rule asks. That solve has a
 * fourth column, the pose's response to the frame's handle move, and the
 * gradient pass after it the gradient's change along it, which keeps the
 * prediction exact along the drag (update_handle_rows). N is refreshed by a full
 * iteration when the handle set changes, when w has moved far from where
 * N was formed (not within a cold solve, which forms N once and goes on
 * with secant-updated steps: cold_keeps_N), or when a step's actual
 * decrease falls short of the predicted one; a step with a fresh N that increases the energy is
 * halved instead (up to 12 times). In the linear space N is exact for the
 * handle set, so one step lands on the optimum.
 *
 * Regions (regions.h: W, K x ne, blended per triangle) run the same frame
 * on the K ne unknowns: A and N (with the regions' penalty) are kept from
 * the region full iteration, a frame predicts, steps and solves once at
 * the new W. As the Gauss-Newton model is further from E(W) there, a
 * region drag frame may stop before the usual rule does, leaving at most
 * a fraction of its handle move for the next frame (region_drag_lag); a
 * solve whose handles did not move converges as before.
 *
 * Stopping (the rule of the earlier solver, on exact poses): after a step
 * d, stop when d moved no vertex by more than the position tolerance
 * (relative to the model's size: what a viewer could see), or max |d_i|
 * is below the step tolerance, or the decrease predicted for d was below
 * the energy tolerance (relative to the energy), or at the iteration cap.
 * Before a step, stop if it would move no vertex visibly: after a full
 * iteration the move Z d is known; otherwise it is estimated from the rows
 * of Z kept from the last full iteration (those of the vertices that move
 * most, and a bound for the others). The
 * pose returned is always the exact optimum for the weights returned (or,
 * after a full iteration whose step is below the step tolerance, that
 * step's linear update, exact to second order in it).
 */
#include "core.h"
#include "reduced.h"
#include "regions.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MK_TOP 32
#define MK_REGION_LAG 0.75 /* the default region_drag_lag (region_drag_lag below) */
#define MK_REGION_FIRST_LAG 0.4 /* of it, for the first frame after a cold or converged solve */


struct meshik_solver {
	meshik_model *model;
	meshik_solver_options opt;
	meshik_factor *factor;
	uint32_t *hv;      /* handles as given */
	double *hp;        /* 3 per handle */
	uint32_t *hsorted;
	size_t nh;
	double *pos;       /* 3 nv: last pose */
	double *w;         /* ne: last weights (warm start) */
	double lambda;     /* penalty weight on |w|^2 (linear space only) */
	/* the Gauss-Newton matrix in w of the last full iteration */
	double *N;         /* ne x ne, row-major */
	double *w_N;       /* the weights it was formed at */
	/* to predict how far a step d moves the pose: the rows Z_v (3 x ne) of
	 * the MK_TOP vertices with the largest |Z_v|_F there, and the largest
	 * |Z_v|_F^2 of the others */
	double *ztop;      /* MK_TOP x 3 ne */
	size_t ntop;
	double zrest;
	int n_valid;       /* 0: the next solve starts with a full iteration */
	/* the one-solve frame (predicted_step): where the last solve ended,
	 * and from the last full iteration (at w_N) the gradient's change per
	 * unit of handle displacement, A = -C_h^T + Z^T K_fh (C = Gh^T J) */
	double *g_last;    /* ne: the exact half gradient at (w, pos) for hp_last */
	double *hp_last;   /* 3 nh_last */
	uint32_t *hv_last; /* nh_last */
	size_t nh_last;
	int g_last_valid;
	uint32_t *hv_N;    /* nh_N: the handles (in hv's order) A belongs to */
	size_t nh_N;
	double *dgdh;      /* A: nh_N x 3 ne, handle k's coordinate r at (3 k + r) ne */
	int dgdh_valid;
	double step_scale; /* the next predicted step's scale (predicted_step); */
	int step_scale_valid; /* 0: none (1), as after a full iteration */
	meshik_workspace *own_ws; /* meshik_solver_solve's, created on first use */
	/* regions (regions.h, opt.regions >= 2): the unknowns are W (nw = K ne)
	 * and w is their area-weighted mean; N, w_N and ztop are sized nw */
	size_t nw;         /* ne, or K ne */
	mk_regions *rg;    /* for the handle set of the last solve; NULL: none yet */
	double *W;         /* K ne */
	double reg_scale;  /* the regularisation's unit; 0: set by the next full iteration */
	int region_dragging; /* the last solve was a region frame (it began
	                        with a kept N): the next may lag (region_drag_lag) */
	/* MESHIK_REDUCED: the reduced model (given or built on the first solve)
	 * and the state of the handle set in it (reduced.c) */
	meshik_reduced *reduced;
	mk_reduced_handles *rh;
};

void meshik_solver_options_default(meshik_solver_options *o)
{
	o->mode = MESHIK_NONLINEAR;
	o->soft_weight = 0;
	o->weight_penalty = 1e-3;
	o->max_iterations = 30;
	o->step_tolerance = 1e-7;
	o->position_tolerance = 1e-4;
	o->energy_tolerance = 1e-5;
	o->threads = 1;
	o->regions = 0;
	o->region_beta = 0.5;
	o->region_alpha = 1e-3;
	o->region_drag_lag = MK_REGION_LAG;
	o->region_rest = MK_REGION_REST;
	o->bones = 0;
}

static void initial_weights(meshik_solver *s)
{
	size_t ne = s->model->ne;
	for (size_t i = 0; i < ne; i++)
		s->w[i] = s->opt.mode != MESHIK_LINEAR ? 1.0 / (double)ne : 0.0;
}

meshik_solver *meshik_solver_create(meshik_model *m, const meshik_solver_options *opt, meshik_error *err)
{
	if (!m) { meshik_fail(err, MESHIK_EINVAL, "meshik_solver_create: NULL model"); return NULL; }
	meshik_solver_options o;
	if (opt) o = *opt; else meshik_solver_options_default(&o);
	if (o.mode == MESHIK_REDUCED && (o.soft_weight != 0 || o.bones > MESHIK_REDUCED_MAX_BONES)) {
		meshik_fail(err, MESHIK_EINVAL, o.soft_weight != 0 ? "the reduced mode takes hard handles only"
		                                                   : "bones: at most %d", MESHIK_REDUCED_MAX_BONES);
		return NULL;
	}
	if ((o.mode != MESHIK_LINEAR && o.mode != MESHIK_NONLINEAR && o.mode != MESHIK_REDUCED) ||
	    !(o.soft_weight >= 0) || !isfinite(o.soft_weight) ||
	    !(o.weight_penalty >= 0) || !isfinite(o.weight_penalty) || o.max_iterations < 1 || o.max_iterations > 1000 ||
	    !(o.step_tolerance >= 0) || !(o.energy_tolerance >= 0) || !(o.position_tolerance >= 0) ||
	    o.threads < 0 || o.threads > 256) {
		meshik_fail(err, MESHIK_EINVAL, "invalid solver options");
		return NULL;
	}
	if (o.regions < 0 || o.regions > MK_REGIONS_MAX || !(o.region_beta >= 0) || !isfinite(o.region_beta) ||
	    !(o.region_alpha >= 0) || !isfinite(o.region_alpha) ||
	    !(o.region_drag_lag >= 0) || !isfinite(o.region_drag_lag) || (o.regions >= 2 && o.mode != MESHIK_NONLINEAR) ||
	    (o.region_rest != 0 && o.region_rest != 1)) {
		meshik_fail(err, MESHIK_EINVAL, "invalid region options (regions 0 to %d, nonlinear mode only; beta, alpha >= 0; "
		            "region_rest 0 or 1)",
		            MK_REGIONS_MAX);
		return NULL;
	}
	meshik_solver *s = calloc(1, sizeof *s);
	if (!s) { meshik_fail(err, MESHIK_ENOMEM, "out of memory"); return NULL; }
	s->opt = o;
	s->model = meshik_model_retain(m);
	s->pos = malloc(3 * m->nv * sizeof(double));
	s->w = malloc(m->ne * sizeof(double));
	s->N = malloc(m->ne * m->ne * sizeof(double));
	s->w_N = malloc(m->ne * sizeof(double));
	s->ztop = malloc(MK_TOP * 3 * m->ne * sizeof(double));
	s->g_last = malloc(m->ne * sizeof(double));
	s->nw = m->ne;
	if (!s->pos || !s->w || !s->N || !s->w_N || !s->ztop || !s->g_last) {
		meshik_solver_destroy(s);
		meshik_fail(err, MESHIK_ENOMEM, "out of memory");
		return NULL;
	}
	memcpy(s->pos, m->ref, 3 * m->nv * sizeof(double));
	initial_weights(s);
	s->lambda = o.mode == MESHIK_LINEAR ? o.weight_penalty * m->lin_scale : 0.0;
	meshik_ok(err);
	return s;
}

void meshik_solver_destroy(meshik_solver *s)
{
	if (!s) return;
	meshik_factor_release(s->factor);
	meshik_reduced_release(s->reduced);
	mk_reduced_handles_free(s->rh);
	meshik_model_release(s->model);
	meshik_workspace_destroy(s->own_ws);
	free(s->hv); free(s->hp); free(s->hsorted);
	free(s->pos); free(s->w); free(s->N); free(s->w_N); free(s->ztop);
	free(s->g_last); free(s->hp_last); free(s->hv_last); free(s->hv_N); free(s->dgdh);
	mk_regions_free(s->rg); free(s->W);
	free(s);
}

const meshik_solver_options *meshik_solver_get_options(const meshik_solver *s) { return s ? &s->opt : NULL; }
const meshik_model *meshik_solver_model(const meshik_solver *s) { return s ? s->model : NULL; }
meshik_factor *meshik_solver_factor(const meshik_solver *s) { return s ? s->factor : NULL; }
const double *meshik_solver_positions(const meshik_solver *s) { return s ? s->pos : NULL; }
const double *meshik_solver_weights(const meshik_solver *s) { return s ? s->w : NULL; }
size_t meshik_solver_region_count(const meshik_solver *s) { return s && s->rg ? s->rg->K : 0; }
const double *meshik_solver_region_weights(const meshik_solver *s) { return s && s->rg ? s->W : NULL; }
const double *meshik_solver_region_areas(const meshik_solver *s) { return s && s->rg ? s->rg->omega : NULL; }
const uint32_t *meshik_solver_region_centres(const meshik_solver *s) { return s && s->rg ? s->rg->centre : NULL; }

int meshik_solver_region_labels(const meshik_solver *s, uint32_t *labels, meshik_error *err)
{
	if (!s || !labels) return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_region_labels: NULL argument");
	if (!s->rg) return meshik_fail(err, MESHIK_EINVAL, "the solver has no regions (yet)");
	mk_regions_vertex_labels(s->rg, s->model, labels);
	return meshik_ok(err);
}

/* Forgets the regions and their weights (the next solve builds them again
 * and starts them from a solve of the paper). */
static void drop_regions(meshik_solver *s)
{
	mk_regions_free(s->rg);
	s->rg = NULL;
}

void meshik_solver_reset(meshik_solver *s)
{
	if (!s) return;
	initial_weights(s);
	drop_regions(s);
	s->n_valid = 0;
	s->g_last_valid = 0;
}

int meshik_solver_set_warm_start(meshik_solver *s, const double *positions, const double *weights,
                                 meshik_error *err)
{
	if (!s || !positions || !weights)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_set_warm_start: NULL argument");
	size_t nv = s->model->nv, ne = s->model->ne;
	for (size_t i = 0; i < 3 * nv; i++)
		if (!isfinite(positions[i]))
			return meshik_fail(err, MESHIK_EINVAL, "warm start: position %zu is not finite", i / 3);
	for (size_t i = 0; i < ne; i++)
		if (!isfinite(weights[i]))
			return meshik_fail(err, MESHIK_EINVAL, "warm start: weight %zu is not finite", i);
	memcpy(s->pos, positions, 3 * nv * sizeof *s->pos);
	memcpy(s->w, weights, ne * sizeof *s->w);
	drop_regions(s);
	s->n_valid = 0;
	s->g_last_valid = 0;
	return meshik_ok(err);
}

int meshik_solver_set_handles(meshik_solver *s, const uint32_t *vertices, const double *positions, size_t count,
                              meshik_error *err)
{
	if (!s || (count && (!vertices || !positions)))
		return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_set_handles: NULL argument");
	for (size_t i = 0; i < 3 * count; i++)
		if (!isfinite(positions[i]))
			return meshik_fail(err, MESHIK_EHANDLES, "handle %zu (vertex %u): position is not finite", i / 3,
			                   vertices[i / 3]);
	uint32_t *sorted;
	int rc = mk_check_handles(s->model, vertices, count, &sorted, err);
	if (rc != MESHIK_OK) return rc;
	uint32_t *hv = malloc(count * sizeof *hv);
	double *hp = malloc(3 * count * sizeof *hp);
	if (!hv || !hp) {
		free(hv); free(hp); free(sorted);
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	}
	memcpy(hv, vertices, count * sizeof *hv);
	memcpy(hp, positions, 3 * count * sizeof *hp);
	free(s->hv); free(s->hp); free(s->hsorted);
	s->hv = hv; s->hp = hp; s->hsorted = sorted; s->nh = count;
	return meshik_ok(err);
}

int meshik_solver_needs_factor(const meshik_solver *s)
{
	if (!s || !s->nh || s->opt.mode == MESHIK_REDUCED) return 0;
	if (!s->factor || s->factor->nh != s->nh) return 1;
	return memcmp(s->factor->handles, s->hsorted, s->nh * sizeof(uint32_t)) != 0;
}

int meshik_solver_use_factor(meshik_solver *s, meshik_factor *f, meshik_error *err)
{
	if (!s || !f) return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_use_factor: NULL argument");
	if (s->opt.mode == MESHIK_REDUCED) return meshik_fail(err, MESHIK_EINVAL, "a reduced solver uses no sparse factor");
	if (f->model != s->model) return meshik_fail(err, MESHIK_EINVAL, "the factor belongs to another model");
	if (f->soft_weight != s->opt.soft_weight)
		return meshik_fail(err, MESHIK_EINVAL, "the factor is for soft weight %g, the solver uses %g", f->soft_weight,
		                   s->opt.soft_weight);
	if (f->nh != s->nh || memcmp(f->handles, s->hsorted, s->nh * sizeof(uint32_t)) != 0)
		return meshik_fail(err, MESHIK_EINVAL, "the factor is for another handle set");
	meshik_factor_retain(f);
	meshik_factor_release(s->factor);
	s->factor = f;
	s->n_valid = 0; /* N belongs to the handle set it was formed for */
	return meshik_ok(err);
}

static size_t handle_set_difference(const meshik_factor *f, const uint32_t *h, size_t nh)
{
	size_t i = 0, k = 0, d = 0;
	while (i < nh || k < f->nh) {
		if (k >= f->nh || (i < nh && h[i] < f->handles[k])) { d++; i++; }
		else if (i >= nh || f->handles[k] < h[i]) { d++; k++; }
		else { i++; k++; }
	}
	return d;
}

static int obtain_factor(meshik_solver *s, meshik_solve_stats *st, meshik_error *err)
{
	double t0 = mk_now_ms();
	meshik_factor *nf = NULL;
	if (s->factor) {
		size_t diff = handle_set_difference(s->factor, s->hsorted, s->nh);
		if (diff <= 64 && atomic_load(&s->factor->refcount) == 1) {
			/* nobody else holds it (no cache, no other session): no copy */
			if (mk_factor_modify_in_place(s->factor, s->hsorted, s->nh, err) == MESHIK_OK) {
				st->factor_action = MESHIK_ACTION_MODIFIED;
				st->factor_ms = mk_now_ms() - t0;
				return MESHIK_OK;
			}
			meshik_factor_release(s->factor);
			s->factor = NULL;
		} else if (diff <= 64) {
			nf = meshik_factor_modify(s->factor, s->hsorted, s->nh, err);
			if (nf) st->factor_action = MESHIK_ACTION_MODIFIED;
		}
	}
	if (!nf) {
		nf = meshik_factor_create(s->model, s->hsorted, s->nh, s->opt.soft_weight, err);
		if (!nf) return err ? err->code : MESHIK_ENUMERIC;
		st->factor_action = MESHIK_ACTION_FULL;
	}
	meshik_factor_release(s->factor);
	s->factor = nf;
	st->factor_ms = mk_now_ms() - t0;
	return MESHIK_OK;
}

/* Dense m x m Cholesky solve of N d = -g (N symmetric positive semidefinite):
 * a tiny ridge keeps it defined when an example direction has no effect. */
static int small_spd_solve(double *N, const double *g, double *d, size_t m)
{
	double tr = 0;
	for (size_t i = 0; i < m; i++) tr += N[i * m + i];
	double ridge = 1e-14 * (tr > 0 ? tr / (double)m : 1.0);
	for (size_t i = 0; i < m; i++) N[i * m + i] += ridge;
	for (size_t j = 0; j < m; j++) {
		double s = N[j * m + j];
		for (size_t k = 0; k < j; k++) s -= N[j * m + k] * N[j * m + k];
		if (!(s > 0)) return -1;
		N[j * m + j] = sqrt(s);
		for (size_t i = j + 1; i < m; i++) {
			double t = N[i * m + j];
			for (size_t k = 0; k < j; k++) t -= N[i * m + k] * N[j * m + k];
			N[i * m + j] = t / N[j * m + j];
		}
	}
	for (size_t i = 0; i < m; i++) {
		double t = -g[i];
		for (size_t k = 0; k < i; k++) t -= N[i * m + k] * d[k];
		d[i] = t / N[i * m + i];
	}
	for (size_t i = m; i-- > 0;) {
		double t = d[i];
		for (size_t k = i + 1; k < m; k++) t -= N[k * m + i] * d[k];
		d[i] = t / N[i * m + i];
	}
	return 0;
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}


/* --- one solve ------------------------------------------------------------ */

/* What a solve carries between its steps. */
typedef struct solve_run {
	meshik_solver *s;
	meshik_workspace *ws;
	const meshik_model *m;
	int linear;
	size_t nw;                               /* weight unknowns: s->nw */
	double *w, *w_new, *g, *g_new, *dw, *tmp, *Nc; /* nw each (Nc: nw x nw) */
	double *pos, *pos_new;                   /* exact poses at w and w_new */
	double *resp;                            /* nh: a frame's handle move (predicted_step) */
	double E;                                /* energy at w */
	int it, full_its, halvings;
	double move_per_step;                    /* last step's move / |d|, 0: none yet */
	int jumped;                              /* a step moved the pose by > 50 tolerances */
	int still;                               /* regions: the handles have not moved since the last solve */
	int cold;                                /* the solve began by forming N */
	int g_exact;                             /* g is the exact gradient at (w, pos) */
	double drag_lag;                         /* regions: what a drag frame may leave (region_drag_lag) */
	double *iter_ms;
	meshik_error *err;
} solve_run;

/* Fixed unknowns (hard handles, unreferenced vertices), their values, and
 * the constant part of the right-hand side they bring: -K(:, fixed) c for
 * hard handles, sw p for soft ones. */
static void set_fixed(meshik_solver *s, meshik_workspace *ws)
{
	const meshik_model *m = s->model;
	const int hard = s->opt.soft_weight == 0;
	const size_t nv = m->nv;
	memset(ws->fixed, 0, nv);
	memset(ws->bfix, 0, 3 * nv * sizeof(double));
	for (size_t v = 0; v < nv; v++)
		if (m->comp[v] == UINT32_MAX) {
			ws->fixed[v] = 1;
			memcpy(ws->cval + 3 * v, m->ref + 3 * v, 3 * sizeof(double));
		}
	for (size_t k = 0; k < s->nh; k++) {
		uint32_t v = s->hv[k];
		if (hard || m->comp[v] == UINT32_MAX) {
			ws->fixed[v] = 1;
			memcpy(ws->cval + 3 * v, s->hp + 3 * k, 3 * sizeof(double));
		}
	}
	const cholmod_sparse *M = m->Mfull;
	const int *Mp = M->p, *Mi = M->i;
	const double *Mx = M->x;
	for (size_t k = 0; k < s->nh; k++) {
		uint32_t h = s->hv[k];
		const double *p = s->hp + 3 * k;
		if (!hard) {
			for (int r = 0; r < 3; r++) ws->bfix[3 * h + r] += s->opt.soft_weight * p[r];
			continue;
		}
		for (int q = Mp[h]; q < Mp[h + 1]; q++)
			for (int r = 0; r < 3; r++) ws->bfix[3 * (size_t)Mi[q] + r] -= Mx[q] * p[r];
	}
}

/* Soft handles' energy at an exact pose (0 for hard handles). */
static double soft_energy(const meshik_solver *s, const meshik_workspace *ws, const double *pos)
{
	double E = 0;
	if (s->opt.soft_weight == 0) return 0;
	for (size_t k = 0; k < s->nh; k++) {
		uint32_t v = s->hv[k];
		if (ws->fixed[v]) continue;
		for (int r = 0; r < 3; r++) {
			double d = pos[3 * v + r] - s->hp[3 * k + r];
			E += s->opt.soft_weight * d * d;
		}
	}
	return E;
}

/* A multi-column solve, its columns split between up to 3 threads (the
 * columns are independent): thread t solves its share into X[t] with its
 * own CHOLMOD common; col[c] points at column c of the solution. */
typedef struct column_job {
	solve_run *R;
	cholmod_dense *B;
	cholmod_dense **X, **Y, **E; /* 3 each */
	const double **col;
	int failed[3];
} column_job;

static void solve_columns(void *arg, int tid, int n)
{
	column_job *job = arg;
	meshik_workspace *ws = job->R->ws;
	int n3 = n < 3 ? n : 3;
	if (tid >= n3) return;
	size_t lo, hi, nv = job->R->m->nv;
	mk_split(job->B->ncol, tid, n3, &lo, &hi);
	if (hi == lo) return;
	cholmod_dense B = *job->B;
	B.x = (double *)job->B->x + lo * nv;
	B.ncol = hi - lo;
	B.nzmax = (hi - lo) * nv;
	job->failed[tid] = !cholmod_solve2(CHOLMOD_A, job->R->s->factor->L, &B, NULL, &job->X[tid], NULL, &job->Y[tid],
	                                   &job->E[tid], &ws->tc[tid]);
	for (size_t c = lo; c < hi && !job->failed[tid]; c++)
		job->col[c] = (const double *)job->X[tid]->x + (c - lo) * nv;
}

static int solve_split(solve_run *R, cholmod_dense *B, cholmod_dense **X, cholmod_dense **Y, cholmod_dense **E,
                       const double **col)
{
	column_job job = {.R = R, .B = B, .X = X, .Y = Y, .E = E, .col = col};
	mk_ws_parallel(R->ws, solve_columns, &job);
	for (int t = 0; t < 3; t++)
		if (job.failed[t])
			return meshik_fail(R->err, R->ws->tc[t].status == CHOLMOD_OUT_OF_MEMORY ? MESHIK_ENOMEM : MESHIK_ENUMERIC,
			                   "CHOLMOD solve failed (status %d)", R->ws->tc[t].status);
	return MESHIK_OK;
}

/* The exact pose at w into pos (one 3-column solve); *move: its largest
 * vertex distance to prev. With resp (a value a handle, in s->hv's order),
 * a fourth column in the same solve: the pose's response at fixed w to
 * the handles moving by resp, into dx (nv; the handles' own rows resp). */
static int solve_pose_resp(solve_run *R, const double *w, double *pos, const double *prev, double *move,
                           const double *resp, double *dx)
{
	meshik_workspace *ws = R->ws;
	const meshik_solver *s = R->s;
	const size_t nv = R->m->nv;
	if (s->rg) mk_rsweep_rhs(ws, R->m, s->rg, w);
	else mk_sweep_rhs(ws, R->m, s->opt.mode, w);
	if (resp) {
		/* -K_fh resp, as set_fixed's constant part */
		double *b = (double *)ws->B3->x + 3 * nv;
		const cholmod_sparse *M = R->m->Mfull;
		const int *Mp = M->p, *Mi = M->i;
		const double *Mx = M->x;
		memset(b, 0, nv * sizeof(double));
		for (size_t h = 0; h < s->nh; h++)
			for (int q = Mp[s->hv[h]]; q < Mp[s->hv[h] + 1]; q++)
				if (!ws->fixed[Mi[q]]) b[Mi[q]] -= Mx[q] * resp[h];
		ws->B3->ncol = 4;
	}
	const double *col[4];
	int rc = solve_split(R, ws->B3, ws->X3, ws->Y3, ws->E3, col);
	ws->B3->ncol = 3;
	if (rc != MESHIK_OK) return rc;
	*move = mk_sweep_pose(ws, R->m, col, pos, prev);
	if (resp) {
		for (size_t v = 0; v < nv; v++) dx[v] = ws->fixed[v] ? 0 : col[3][v];
		for (size_t h = 0; h < s->nh; h++) dx[s->hv[h]] = resp[h];
	}
	return MESHIK_OK;
}

static int solve_pose(solve_run *R, const double *w, double *pos, const double *prev, double *move)
{
	return solve_pose_resp(R, w, pos, prev, move, NULL, NULL);
}

/* The regions' regularisation at W (regions.h), in units of reg_scale. */
static double region_penalty(const meshik_solver *s, const double *W, double *g, double *N)
{
	return mk_regions_penalty(s->rg, s->opt.region_beta * s->reg_scale, s->opt.region_alpha * s->reg_scale, W,
	                          s->model->ne, g, N);
}

/* The soft handles', the penalty's and the regions' part of the energy
 * and the half gradient at w (added to *E and g). */
static void extra_terms(const solve_run *R, const double *w, const double *pos, double *E, double *g)
{
	const meshik_solver *s = R->s;
	*E += soft_energy(s, R->ws, pos);
	for (size_t i = 0; i < R->nw; i++) {
		*E += s->lambda * w[i] * w[i];
		g[i] += s->lambda * w[i];
	}
	if (s->rg) *E += region_penalty(s, w, g, NULL);
}

/* Energy and half gradient at w with the exact pose pos. */
static double evaluate(solve_run *R, const double *w, const double *pos, double *g)
{
	const meshik_solver *s = R->s;
	double E = s->rg ? mk_rsweep_residual(R->ws, R->m, s->rg, w, pos, g) : mk_sweep_residual(R->ws, R->m, s->opt.mode, w, pos, g);
	extra_terms(R, w, pos, &E, g);
	return E;
}

/* The soft handles' and the penalty's part of a full iteration's system. */
static void full_extra_terms(solve_run *R, double *E, double *g, double *N)
{
	const meshik_solver *s = R->s;
	const size_t ne = R->nw, k = 3 * (ne + 1);
	const double ssw = sqrt(s->opt.soft_weight);
	if (s->opt.soft_weight > 0)
		for (size_t h = 0; h < s->nh; h++) {
			uint32_t v = s->hv[h];
			if (R->ws->fixed[v]) continue;
			const double *row = R->ws->rows + v * k;
			for (int r = 0; r < 3; r++) {
				double a = ssw * (row[r] - s->hp[3 * h + r]);
				const double *z = row + 3 + (size_t)r * ne;
				*E += a * a;
				for (size_t i = 0; i < ne; i++) {
					g[i] += ssw * z[i] * a;
					for (size_t i2 = 0; i2 < ne; i2++) N[i * ne + i2] += s->opt.soft_weight * z[i] * z[i2];
				}
			}
		}
	for (size_t i = 0; i < ne; i++) {
		*E += s->lambda * R->w[i] * R->w[i];
		g[i] += s->lambda * R->w[i];
		N[i * ne + i] += s->lambda;
	}
	if (s->rg) *E += region_penalty(s, R->w, g, N);
}

/* Keeps the rows of Z of the MK_TOP vertices that move most per unit of
 * w, and the largest squared norm of the rest (see step_move_estimate). */
static void keep_top_rows(solve_run *R)
{
	meshik_solver *s = R->s;
	const size_t ne = R->nw, k = 3 * (ne + 1);
	size_t idx[MK_TOP];
	double nrm[MK_TOP];
	size_t n = 0;
	double rest = 0;
	for (size_t v = 0; v < R->m->nv; v++) {
		const double *z = R->ws->rows + v * k + 3;
		double q = 0;
		for (size_t c = 0; c < 3 * ne; c++) q += z[c] * z[c];
		if (n < MK_TOP) { idx[n] = v; nrm[n++] = q; continue; }
		size_t lo = 0; /* the smallest kept row */
		for (size_t t = 1; t < n; t++) if (nrm[t] < nrm[lo]) lo = t;
		if (q > nrm[lo]) { rest = fmax(rest, nrm[lo]); idx[lo] = v; nrm[lo] = q; }
		else rest = fmax(rest, q);
	}
	for (size_t t = 0; t < n; t++) memcpy(s->ztop + t * 3 * ne, R->ws->rows + idx[t] * k + 3, 3 * ne * sizeof(double));
	s->ntop = n;
	s->zrest = rest;
}

/* How far the step d would move the pose, from the kept rows of Z: exact
 * for them at the weights of the last full iteration, a bound for the rest
 * (loose: |Z_v|_F against the step's own direction; 5x on the horse).
 * After a step in this solve, the rest is estimated from how far that
 * step moved the pose per unit of |d| instead (the steps of one solve
 * point the same way; 0.7x to 1.5x the move on the horse's drag). */
static double top_rows_move2(const meshik_solver *s, const double *d, size_t ne)
{
	double move2 = 0;
	for (size_t t = 0; t < s->ntop; t++) {
		const double *z = s->ztop + t * 3 * ne;
		double m2 = 0;
		for (int r = 0; r < 3; r++) {
			double dx = 0;
			for (size_t i = 0; i < ne; i++) dx += z[(size_t)r * ne + i] * d[i];
			m2 += dx * dx;
		}
		move2 = fmax(move2, m2);
	}
	return move2;
}

static double step_move_estimate(const meshik_solver *s, const double *d, size_t ne, double move_per_step)
{
	double move2 = top_rows_move2(s, d, ne);
	double dd = 0;
	for (size_t i = 0; i < ne; i++) dd += d[i] * d[i];
	if (move_per_step > 0) return fmax(sqrt(move2), move_per_step * sqrt(dd));
	return sqrt(fmax(move2, s->zrest * dd));
}

/* Whether a frame can predict the gradient's change with the handle
 * positions (predicted_step): the nonlinear space (one weight vector or
 * regions), hard handles. */
static int can_predict(const meshik_solver *s)
{
	return s->opt.mode == MESHIK_NONLINEAR && s->opt.soft_weight == 0 && s->opt.max_iterations >= 2;
}

/*
 * After a full iteration: A = -C_h^T + Z^T K_fh, the change of the
 * gradient per unit of handle displacement at w_N (predicted_gradient).
 * C's rows at the handles come from the right-hand sides (before their
 * fixed rows were zeroed); K_fh is nonzero only at the handles' free
 * neighbours, so A reads only their rows of Z.
 */
static void keep_handle_rows(solve_run *R)
{
	meshik_solver *s = R->s;
	const size_t ne = R->nw, k = 3 * (ne + 1), nh = s->nh;
	s->dgdh_valid = 0;
	if (!can_predict(s)) return;
	double *A = realloc(s->dgdh, (nh * 3 * ne + 1) * sizeof *A);
	if (A) s->dgdh = A;
	uint32_t *hv = realloc(s->hv_N, (nh + 1) * sizeof *hv);
	if (hv) s->hv_N = hv;
	if (!A || !hv) return;
	if (s->rg) mk_rsweep_acc_rows(R->ws, R->m, s->rg, s->hv, nh, A);
	else mk_sweep_acc_rows(R->ws, R->m, s->hv, nh, 3, 3 * ne, A);
	for (size_t q = 0; q < nh * 3 * ne; q++) A[q] = -A[q];
	const cholmod_sparse *M = s->model->Mfull;
	const int *Mp = M->p, *Mi = M->i;
	const double *Mx = M->x;
	for (size_t h = 0; h < nh; h++)
		for (int q = Mp[s->hv[h]]; q < Mp[s->hv[h] + 1]; q++) {
			size_t v = (size_t)Mi[q];
			if (R->ws->fixed[v]) continue;
			const double *z = R->ws->rows + v * k + 3;
			for (size_t c = 0; c < 3 * ne; c++) A[h * 3 * ne + c] += Mx[q] * z[c];
		}
	memcpy(s->hv_N, s->hv, nh * sizeof *hv);
	s->nh_N = nh;
	s->dgdh_valid = 1;
}

/* The exact half gradient at (w_last, the new handles) predicted from the
 * last solve's, g_last, without a solve: moving the handles by D at fixed
 * w changes the pose by (D; -K_ff^{-1} K_fh D), so the gradient -C^T x
 * changes by A D = -C_h^T D + Z^T (K_fh D). Exact at w_N, where A was
 * formed, and along the last frame's handle move at its weights
 * (update_handle_rows). */
static void predicted_gradient(const solve_run *R, double *g)
{
	const meshik_solver *s = R->s;
	const size_t ne = R->nw;
	memcpy(g, s->g_last, ne * sizeof(double));
	for (size_t h = 0; h < s->nh; h++)
		for (int r = 0; r < 3; r++) {
			const double *a = s->dgdh + (3 * h + (size_t)r) * ne;
			double D = s->hp[3 * h + (size_t)r] - s->hp_last[3 * h + (size_t)r];
			for (size_t i = 0; i < ne; i++) g[i] += a[i] * D;
		}
}

/* Handle h's move since the last solve (hp - hp_last) into d; returns
 * its squared length. */
static double handle_move(const meshik_solver *s, size_t h, double d[3])
{
	const double *a = s->hp + 3 * h, *b = s->hp_last + 3 * h;
	for (int r = 0; r < 3; r++) d[r] = a[r] - b[r];
	return d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
}

/*
 * The handles' move since the last solve, D (nh x 3, hp - hp_last), as its
 * best rank-one part p dq^T: dq the unit top eigenvector of D^T D (power
 * iteration), p = D dq. Exact when one handle moves, or all move one
 * way. Returns |p|^2 (0: nothing moved).
 */
static double handle_move_direction(const meshik_solver *s, double *p, double dq[3])
{
	double M[9] = {0};
	size_t top = 0;
	double top2 = -1;
	for (size_t h = 0; h < s->nh; h++) {
		double d[3], d2 = handle_move(s, h, d);
		for (int r = 0; r < 3; r++)
			for (int c = 0; c < 3; c++) M[3 * r + c] += d[r] * d[c];
		if (d2 > top2) { top2 = d2; top = h; }
	}
	if (!(top2 > 0)) return 0;
	handle_move(s, top, dq);
	for (int it = 0; it < 40; it++) {
		double y[3], n = 0;
		for (int r = 0; r < 3; r++) {
			y[r] = M[3 * r] * dq[0] + M[3 * r + 1] * dq[1] + M[3 * r + 2] * dq[2];
			n += y[r] * y[r];
		}
		if (!(n > 0)) return 0;
		n = sqrt(n);
		for (int r = 0; r < 3; r++) dq[r] = y[r] / n;
	}
	double pp = 0;
	for (size_t h = 0; h < s->nh; h++) {
		double d[3];
		handle_move(s, h, d);
		p[h] = d[0] * dq[0] + d[1] * dq[1] + d[2] * dq[2];
		pp += p[h] * p[h];
	}
	return pp;
}

/*
 * A frame measured A's column along p dq^T exactly at the weights it
 * solved at (da: the gradient's change per unit of it, from the pose
 * response): the rank-one (Broyden) update makes A agree there, so that
 * the next frame's prediction along the same drag is exact from where it
 * starts, not only at w_N. A's other directions stay as they were.
 */
static void update_handle_rows(meshik_solver *s, const double *p, const double dq[3], double pp, const double *da,
                               double *u, size_t ne)
{
	for (size_t i = 0; i < ne; i++) u[i] = da[i];
	for (size_t h = 0; h < s->nh; h++)
		for (int r = 0; r < 3; r++) {
			const double *a = s->dgdh + (3 * h + (size_t)r) * ne;
			double c = p[h] * dq[r];
			for (size_t i = 0; i < ne; i++) u[i] -= a[i] * c;
		}
	for (size_t i = 0; i < ne; i++)
		if (!isfinite(u[i])) return;
	for (size_t h = 0; h < s->nh; h++)
		for (int r = 0; r < 3; r++) {
			double *a = s->dgdh + (3 * h + (size_t)r) * ne, c = p[h] * dq[r] / pp;
			for (size_t i = 0; i < ne; i++) a[i] += u[i] * c;
		}
}

/* The regularisation's unit: 1 % of the mean diagonal of the data's
 * Gauss-Newton matrix in W (the measure; scale-free, so one beta
 * serves every model), fixed for the handle set once formed. */
static double region_scale(const double *N, size_t nw)
{
	double tr = 0;
	for (size_t i = 0; i < nw; i++) tr += N[i * nw + i];
	double u = 0.01 * tr / (double)nw;
	return u > 0 && isfinite(u) ? u : 1e-300;
}

/*
 * Whether a full iteration forms N as the Schur complement itself, N =
 * sum_r J_r^T P^T P J_r - Z_r^T C_r (C = Gh^T J, the right-hand sides),
 * rather than from the residuals D_r = Gh Z_r - P J_r: the nonlinear
 * space with hard handles. The two are equal (Gh^T P = Gh^T, the fourth
 * vertex's direction being in Gh's null space, and K Z = C on the free
 * rows with Z = 0 on the fixed ones); the Gram part is summed in the
 * right-hand-side pass, where J is already at hand, which saves a second
 * pass computing J and D over every triangle and column (12 of the horse
 * full iteration's 30 ms). Its rounding: N is a difference of two terms
 * up to |J^T P J| in size, so its error is about eps |J^T P J| instead of
 * eps |N|; N only shapes the steps (the gradient and the energy stay
 * those of the residuals), and test_cold.c holds the two forms to 1e-10
 * of |N|.
 */
static int schur_form(const meshik_solver *s)
{
	return s->opt.mode == MESHIK_NONLINEAR && !s->rg && s->opt.soft_weight == 0;
}

/* A full iteration at R->w: the exact pose there, the energy, the gradient,
 * and N (stored in the solver with where it was formed). */
static int full_iteration(solve_run *R)
{
	meshik_solver *s = R->s;
	meshik_workspace *ws = R->ws;
	const size_t ne = R->nw;
	const int schur = schur_form(s);
	if (s->rg) mk_rsweep_full_rhs(ws, R->m, s->rg, R->w);
	else if (schur) mk_sweep_full_rhs_gram(ws, R->m, R->w);
	else mk_sweep_full_rhs(ws, R->m, s->opt.mode, R->w);
	int rc = solve_split(R, ws->Bk, ws->Xk, ws->Yk, ws->Ek, ws->kcol);
	if (rc != MESHIK_OK) return rc;
	if (s->rg) {
		R->E = mk_rsweep_full_reduce(ws, R->m, s->rg, R->w, ws->kcol, R->pos, s->N, R->g);
		if (s->reg_scale == 0) s->reg_scale = region_scale(s->N, ne);
	} else if (schur) {
		R->E = mk_sweep_full_schur(ws, R->m, R->w, ws->kcol, R->pos, s->N, R->g);
	} else {
		R->E = mk_sweep_full_reduce(ws, R->m, s->opt.mode, R->w, ws->kcol, R->pos, s->N, R->g);
	}
	full_extra_terms(R, &R->E, R->g, s->N);
	if (!isfinite(R->E)) return meshik_fail(R->err, MESHIK_ENUMERIC, "the energy is not finite");
	memcpy(s->w_N, R->w, ne * sizeof(double));
	keep_top_rows(R);
	keep_handle_rows(R);
	s->n_valid = 1;
	R->g_exact = 1;
	R->full_its++;
	return MESHIK_OK;
}

/* The pose move of a step d after a full iteration (exact: Z d), and the
 * update pos += Z d. */
static double full_step_move(const solve_run *R, const double *d, double *apply_to)
{
	const size_t ne = R->nw, k = 3 * (ne + 1);
	double move2 = 0;
	for (size_t v = 0; v < R->m->nv; v++) {
		const double *z = R->ws->rows + v * k + 3;
		double d2 = 0;
		for (int r = 0; r < 3; r++) {
			double dx = 0;
			for (size_t i = 0; i < ne; i++) dx += z[(size_t)r * ne + i] * d[i];
			if (apply_to) apply_to[3 * v + r] += dx;
			d2 += dx * dx;
		}
		move2 = fmax(move2, d2);
	}
	return sqrt(move2);
}

/* d = -N^{-1} g; returns the decrease the model predicts, g^T N^{-1} g. */
static double gn_step(solve_run *R)
{
	const size_t ne = R->nw;
	memcpy(R->Nc, R->s->N, ne * ne * sizeof(double));
	if (small_spd_solve(R->Nc, R->g, R->dw, ne) != 0) memset(R->dw, 0, ne * sizeof(double));
	double dec = 0;
	for (size_t i = 0; i < ne; i++) dec -= R->g[i] * R->dw[i];
	return dec;
}

/* Decrease predicted for an arbitrary step d: -(2 g.d + d^T N d). */
static double predicted_decrease(const solve_run *R, const double *d)
{
	const size_t ne = R->nw;
	double dec = 0;
	for (size_t i = 0; i < ne; i++) {
		double t = 0;
		for (size_t i2 = 0; i2 < ne; i2++) t += R->s->N[i * ne + i2] * d[i2];
		dec -= 2 * R->g[i] * d[i] + d[i] * t;
	}
	return dec;
}

static double max_abs(const double *v, size_t n, double floor)
{
	double x = floor;
	for (size_t i = 0; i < n; i++) x = fmax(x, fabs(v[i]));
	return x;
}

static double norm2(const double *v, size_t n)
{
	double x = 0;
	for (size_t i = 0; i < n; i++) x += v[i] * v[i];
	return sqrt(x);
}

static void swap_ptr(double **a, double **b)
{
	double *t = *a;
	*a = *b;
	*b = t;
}

/* After a step d = R->dw taken without the gradient at its end: g becomes
 * the model's, g + N d (for the next frame's prediction only: every stop
 * is decided on exact gradients). */
static void model_gradient(solve_run *R)
{
	const size_t ne = R->nw;
	for (size_t i = 0; i < ne; i++) {
		double t = 0;
		for (size_t i2 = 0; i2 < ne; i2++) t += R->s->N[i * ne + i2] * R->dw[i2];
		R->g[i] += t;
	}
	R->g_exact = 2;
}

enum { RUN_GO, RUN_DONE, RUN_CAP };

/* After a full iteration at w: stop here if its step is negligible (1% of
 * the position tolerance) or below the step tolerance (see the top
 * comment), RUN_GO to take it. */
static int after_full(solve_run *R, double dec, int *converged)
{
	const meshik_solver_options *o = &R->s->opt;
	const size_t ne = R->nw;
	double step = max_abs(R->dw, ne, 0), wmax = max_abs(R->w, ne, 1);
	if (R->linear || step <= o->step_tolerance * wmax) {
		full_step_move(R, R->dw, R->pos);
		for (size_t i = 0; i < ne; i++) R->w[i] += R->dw[i];
		model_gradient(R);
		*converged = 1;
		return RUN_DONE;
	}
	(void)dec;
	if (full_step_move(R, R->dw, NULL) <= 1e-2 * o->position_tolerance * R->m->diag) {
		*converged = 1;
		return RUN_DONE;
	}
	return RUN_GO;
}

/*
 * How far below the position tolerance a step's move must be to stop. 1 on
 * the hot path (a drag frame: N kept from an earlier solve). A solve that
 * began by forming N (a cold pose, a new handle set) goes on to 1e-4 of it
 * (a frame that forms N again on the way stays a frame): its
 * steps after the first converge superlinearly, not quadratically as
 * Gauss-Newton's with a fresh N each step would, and the answer should not
 * depend on where the solve started (a modified and a fresh factor agree to
 * 1e-8 of the model's size). A solve whose step moved the pose by more than
 * 50 tolerances is a jump, not a drag: it goes on to 1e-2 (the daemon's
 * tests hold such answers to a tenth of the tolerance of a cold solve's,
 * which Gauss-Newton's quadratic end gave for free).
 */
static double strictness(const solve_run *R)
{
	return R->cold ? 1e-4 : R->jumped || R->still ? 1e-2 : 1.0;
}

/*
 * How small the estimate of the next step's move must be, against the
 * position tolerance, to stop before taking it. Gauss-Newton with a fresh
 * N applied that step (as a linear update); here it would cost a solve, so
 * it is skipped only when it is clearly below what a viewer could see:
 * 1e-2 while no step has been taken in this solve (the first step answers
 * the new handles), else 0.1 (the daemon's tests hold warm answers to a
 * tenth of the tolerance of cold ones; on the bar's small drag in
 * test_solver.c the estimate was 1.7x the move the step then made), and
 * never looser than strictness().
 */
static double pre_step_strictness(const solve_run *R, int steps)
{
	double s = strictness(R), p = steps == 0 ? 1e-2 : 0.1;
	return s < p ? s : p;
}

/*
 * BFGS update of N with the step w_new - w and the change of the exact
 * gradient: N+ = N - (N s)(N s)^T / s^T N s + y y^T / y^T s. It makes N
 * agree with the energy's curvature along the step, which the Jacobian of
 * the last full iteration no longer does once w has moved (without it the
 * steps converge only linearly). Skipped when y^T s is not safely
 * positive (N stays positive definite).
 */
static void secant_update(solve_run *R)
{
	const size_t ne = R->nw;
	double *N = R->s->N, *Ns = R->Nc; /* Nc is free between steps */
	double sNs = 0, ys = 0, yy = 0, ss = 0;
	for (size_t i = 0; i < ne; i++) {
		double t = 0;
		for (size_t i2 = 0; i2 < ne; i2++) t += N[i * ne + i2] * R->dw[i2];
		Ns[i] = t;
	}
	for (size_t i = 0; i < ne; i++) {
		double y = R->g_new[i] - R->g[i];
		sNs += R->dw[i] * Ns[i];
		ys += y * R->dw[i];
		yy += y * y;
		ss += R->dw[i] * R->dw[i];
	}
	if (!(sNs > 0) || !(ys > 1e-10 * sqrt(yy * ss)))
		return;
	for (size_t i = 0; i < ne; i++)
		for (size_t i2 = 0; i2 < ne; i2++) {
			double yi = R->g_new[i] - R->g[i], yi2 = R->g_new[i2] - R->g[i2];
			N[i * ne + i2] += yi * yi2 / ys - Ns[i] * Ns[i2] / sNs;
		}
}

/* Takes the step R->dw from w (halving it while a fresh N's step increases
 * the energy), refreshing N when the step disappoints. */
static int take_step(solve_run *R, double dec, int fresh, int *converged, int *rc)
{
	meshik_solver *s = R->s;
	const meshik_solver_options *o = &s->opt;
	const size_t ne = R->nw;
	const double diag = R->m->diag;
	double wmax = max_abs(R->w, ne, 1);
	for (;;) {
		double t0 = mk_now_ms(), move;
		for (size_t i = 0; i < ne; i++) R->w_new[i] = R->w[i] + R->dw[i];
		*rc = solve_pose(R, R->w_new, R->pos_new, R->pos, &move);
		if (*rc != MESHIK_OK) return RUN_DONE;
		R->it++;
		double dn = norm2(R->dw, ne);
		R->move_per_step = dn > 0 ? move / dn : 0;
		if (move > 50 * o->position_tolerance * diag) R->jumped = 1;
		double step = max_abs(R->dw, ne, 0);
		int small = R->linear || step <= o->step_tolerance * wmax || dec <= o->energy_tolerance * R->E ||
		            move <= strictness(R) * o->position_tolerance * diag;
		if (small || R->it >= o->max_iterations) {
			swap_ptr(&R->w, &R->w_new);
			swap_ptr(&R->pos, &R->pos_new);
			model_gradient(R);
			R->E = fmax(R->E - dec, 0);
			R->iter_ms[R->it - 1] = mk_now_ms() - t0;
			*converged = small;
			return small ? RUN_DONE : RUN_CAP;
		}
		double E_new = evaluate(R, R->w_new, R->pos_new, R->g_new);
		R->iter_ms[R->it - 1] = mk_now_ms() - t0;
		if (!isfinite(E_new)) {
			*rc = meshik_fail(R->err, MESHIK_ENUMERIC, "the energy is not finite");
			return RUN_DONE;
		}
		int worse = E_new > R->E * (1 + 1e-10) + 1e-300;
		int short_of_model = dec > 1e-12 * R->E && R->E - E_new < 0.25 * dec;
		if (!worse && (fresh || !short_of_model)) {
			secant_update(R);
			swap_ptr(&R->w, &R->w_new);
			swap_ptr(&R->pos, &R->pos_new);
			swap_ptr(&R->g, &R->g_new);
			R->E = E_new;
			return RUN_GO;
		}
		if (!fresh) {
			/* a stale N: refresh it, from the better of the two points */
			if (!worse) {
				swap_ptr(&R->w, &R->w_new);
				swap_ptr(&R->pos, &R->pos_new);
				R->g_exact = 0;
			}
			return RUN_GO | 0x100; /* the caller runs a full iteration */
		}
		if (R->halvings >= 12) {
			swap_ptr(&R->w, &R->w_new);
			swap_ptr(&R->pos, &R->pos_new);
			swap_ptr(&R->g, &R->g_new);
			R->E = E_new;
			return RUN_GO;
		}
		R->halvings++;
		for (size_t i = 0; i < ne; i++) R->dw[i] *= 0.5;
		dec = predicted_decrease(R, R->dw);
	}
}

/* w has moved far from where N was formed: its Jacobian is out of date. */
static int far_from_N(const solve_run *R)
{
	const size_t ne = R->nw;
	double scale = max_abs(R->s->w_N, ne, 1), d = 0;
	for (size_t i = 0; i < ne; i++) d = fmax(d, fabs(R->w[i] - R->s->w_N[i]));
	/* regions: W_k moves with its own part of the pose, and the secant
	 * updates keep N useful over a larger move (on the horse's drag 0.25
	 * refreshed N every other frame, 55 ms each, for the same answers) */
	return d > (R->s->rg ? 1.0 : 0.25) * scale;
}

/*
 * The one-solve frame: the step from the gradient at (w, the new handles)
 * predicted without a solve (predicted_gradient), then the exact pose and
 * gradient at w + d, the start of the usual steps. *taken = 0 (nothing
 * done: the caller solves at w first, as before) when the frame cannot
 * predict, or the predicted step would move nothing visibly. *disagree:
 * the model's decrease left at w + d is above a quarter of the step's
 * (the kept N, or the prediction, is off: the caller refreshes N).
 */
static int predicted_step(solve_run *R, int *taken, int *disagree)
{
	meshik_solver *s = R->s;
	const meshik_solver_options *o = &s->opt;
	const size_t ne = R->nw, nh = s->nh;
	const double tol = o->position_tolerance * R->m->diag;
	*taken = *disagree = 0;
	if (!can_predict(s) || !s->dgdh_valid || !s->g_last_valid || nh != s->nh_last || nh != s->nh_N ||
	    memcmp(s->hv, s->hv_last, nh * sizeof *s->hv) != 0 || memcmp(s->hv, s->hv_N, nh * sizeof *s->hv) != 0 ||
	    far_from_N(R))
		return MESHIK_OK;
	predicted_gradient(R, R->g);
	double dec = gn_step(R);
	if (step_move_estimate(s, R->dw, ne, 0) <= pre_step_strictness(R, 0) * tol || max_abs(R->dw, ne, 0) == 0)
		return MESHIK_OK;
	if (s->step_scale_valid) {
		for (size_t i = 0; i < ne; i++) R->dw[i] *= s->step_scale;
		dec = predicted_decrease(R, R->dw);
	}
	double t0 = mk_now_ms(), move, dq[3];
	for (size_t i = 0; i < ne; i++) R->w_new[i] = R->w[i] + R->dw[i];
	/* the pose's response to this frame's handle move, in the same solve
	 * (the paper's sweep has the directional gradient; regions do without) */
	double pp = s->rg ? 0 : handle_move_direction(s, R->resp, dq);
	int rc = solve_pose_resp(R, R->w_new, R->pos_new, s->pos, &move, pp > 0 ? R->resp : NULL, R->ws->rows);
	if (rc != MESHIK_OK) return rc;
	R->it++;
	*taken = 1;
	double E_new;
	if (pp > 0) {
		E_new = mk_sweep_residual_dir(R->ws, R->m, R->w_new, R->pos_new, R->ws->rows, dq, R->g_new, R->tmp);
		update_handle_rows(s, R->resp, dq, pp, R->tmp, R->Nc, ne);
		extra_terms(R, R->w_new, R->pos_new, &E_new, R->g_new);
	} else {
		E_new = evaluate(R, R->w_new, R->pos_new, R->g_new);
	}
	R->iter_ms[R->it - 1] = mk_now_ms() - t0;
	if (!isfinite(E_new)) return meshik_fail(R->err, MESHIK_ENUMERIC, "the energy is not finite");
	/* the step's own move (the pose also moved with the handles): exact at
	 * w_N for the kept rows of Z */
	double dn = norm2(R->dw, ne), mw = sqrt(top_rows_move2(s, R->dw, ne));
	R->move_per_step = dn > 0 ? mw / dn : 0;
	if (mw > 50 * tol) R->jumped = 1;
	memcpy(R->Nc, s->N, ne * ne * sizeof(double));
	double dec_next = 0;
	if (small_spd_solve(R->Nc, R->g_new, R->tmp, ne) == 0)
		for (size_t i = 0; i < ne; i++) dec_next -= R->g_new[i] * R->tmp[i];
	*disagree = !(dec_next <= 0.25 * dec);
	{
		/* along d the energy's curvature was 1/t of N's (the secant of the
		 * directional derivatives at both ends); the next frame's step is
		 * scaled by t (the curvature along a drag changes smoothly, and
		 * the secant update of N lags a frame behind it) */
		double gd = 0, dgd = 0;
		for (size_t i = 0; i < ne; i++) {
			gd += R->g[i] * R->dw[i];
			dgd += (R->g[i] - R->g_new[i]) * R->dw[i];
		}
		double t = gd / dgd, scale = (s->step_scale_valid ? s->step_scale : 1.0) * t;
		s->step_scale_valid = dgd < 0 && t > 0.8 && t < 1.25 && scale > 0.8 && scale < 1.25;
		s->step_scale = scale;
	}
	if (!*disagree) secant_update(R);
	swap_ptr(&R->w, &R->w_new);
	swap_ptr(&R->pos, &R->pos_new);
	swap_ptr(&R->g, &R->g_new);
	R->E = E_new;
	R->g_exact = 1;
	return MESHIK_OK;
}

/*
 * How far a region drag frame may leave W from its optimum: it stops when
 * the step it would take next moves no vertex by more than region_drag_lag
 * times the largest handle move since the last solve, and the next frame
 * (whose prediction starts from the exact gradient where this one ended)
 * takes that step. With K ne unknowns one step is not the optimum as it
 * is for the paper: on the horse's drag (tests/bench/drag_regions.py) the
 * step after a frame's first would still move the pose by 0.02 to 1.8 %
 * of the diagonal, and each step after it shrank that 3 to 10x only, so a
 * converged frame took 3 to 5 solves. (Neither the exact Hessian, N plus
 * the second-order part, checked against finite differences to 1e-8, nor
 * a Broyden update of A changed that: the steps are large, W follows the
 * dragged handle.) On that drag, against the same frames converged: 0.5
 * gave 11 of 20 frames one solve, a lag of 0.42 % of the diagonal on
 * average, 2.0 % at most; 0.75 14 of 20, 0.59 % and 2.2 %; 1.0 16 of 20,
 * 0.76 % and 2.6 %. The lag follows the drag: it is gone when the handles
 * stop (a solve whose handles did not move converges as any other), and a
 * slowing drag tightens it. The first frame after a cold or converged
 * solve (region_dragging 0) may be an edit on its own, the answer a
 * client keeps until the settle: it may leave MK_REGION_FIRST_LAG of
 * that (in test_daemon_regions.py's restored edit, a handle moved by 1.4 %
 * of the diagonal, the full lag left 2.0e-4 of the diagonal, the reduced
 * one converges in 2 solves; a drag pays it once).
 */

static double region_drag_lag(const meshik_solver *s)
{
	if (!s->rg || !s->g_last_valid || s->nh_last != s->nh || memcmp(s->hv, s->hv_last, s->nh * sizeof *s->hv) != 0)
		return 0;
	double d2 = 0;
	for (size_t h = 0; h < s->nh; h++) {
		double d[3];
		d2 = fmax(d2, handle_move(s, h, d));
	}
	return (s->region_dragging ? 1.0 : MK_REGION_FIRST_LAG) * s->opt.region_drag_lag * sqrt(d2);
}

/* A region solve whose handles are where the last solve's were (a settle,
 * meshikd's after a lagged frame): its answer is the one a client keeps,
 * so it converges as a jump does (strictness). */
static int handles_still(const meshik_solver *s)
{
	if (!s->rg || !s->g_last_valid || s->nh_last != s->nh || memcmp(s->hv, s->hv_last, s->nh * sizeof *s->hv) != 0)
		return 0;
	for (size_t h = 0; h < s->nh; h++) {
		double d[3];
		if (handle_move(s, h, d) != 0) return 0;
	}
	return 1;
}

/*
 * A cold solve of the paper's nonlinear space forms N once and goes on with
 * quasi-Newton steps (the secant updates keep N's curvature current), even
 * as w moves far: a full iteration costs 3 (ne + 1) columns against a
 * step's 3, 5x a step on the horse and 8x on the elephant with 10
 * examples, and refreshing N where w had moved far (three full iterations
 * and five steps from uniform weights on both) took longer than the
 * steps it saved (one full iteration and ten steps; README, "Solves at the
 * floor"). N is still refreshed when a step falls short of its predicted
 * decrease (take_step) or is twice as long as the one before (slow_ratio). With regions the
 * N of the K ne unknowns goes stale faster and keeps the old rule.
 */
static int cold_keeps_N(const solve_run *R)
{
	return R->cold && !R->linear && !R->s->rg;
}

/* A cold solve refreshes N when a step is longer than this times the one
 * before: 0.1 (Gauss-Newton's own rate, quadratic near a zero residual)
 * where N is refreshed anyway, 2 (the secant model has clearly gone
 * wrong) where it is kept (cold_keeps_N). Secant steps do not shrink
 * every time: on the horse with 10 examples and the 12 handles shifted by
 * one, the fourth step was 1.3x the third; refreshing N there (at 1x)
 * cost a full iteration, 10x a step, and saved two steps. */
static double slow_ratio(const solve_run *R)
{
	return cold_keeps_N(R) ? 2.0 : 0.1;
}

/* The iteration from s->w; on success R->w / R->pos hold the answer. */
static int iterate(solve_run *R, int *converged)
{
	meshik_solver *s = R->s;
	const meshik_solver_options *o = &s->opt;
	const size_t ne = R->nw;
	int rc = MESHIK_OK, need_full = !s->n_valid;
	R->cold = need_full;
	int fresh = 0; /* N formed at the current w */
	double last_step = INFINITY; /* |d| of the step before, in this solve */
	int slow_refreshes = 0, steps = 0, taken = 0, disagree = 0;
	R->drag_lag = need_full ? 0 : region_drag_lag(s);
	R->still = !need_full && handles_still(s);
	if (!need_full) {
		rc = predicted_step(R, &taken, &disagree);
		if (rc != MESHIK_OK) return rc;
	}
	if (taken) {
		steps = 1;
		need_full = disagree || far_from_N(R);
	} else if (!need_full) {
		double t0 = mk_now_ms(), move;
		rc = solve_pose(R, R->w, R->pos, s->pos, &move);
		if (rc != MESHIK_OK) return rc;
		R->it++;
		R->E = evaluate(R, R->w, R->pos, R->g);
		R->g_exact = 1;
		R->iter_ms[R->it - 1] = mk_now_ms() - t0;
		if (!isfinite(R->E)) return meshik_fail(R->err, MESHIK_ENUMERIC, "the energy is not finite");
		need_full = !R->linear && far_from_N(R);
		fresh = R->linear;
	}
	for (;;) {
		int just_full = 0;
		if (need_full) {
			if (R->it >= o->max_iterations) return MESHIK_OK;
			double t0 = mk_now_ms();
			rc = full_iteration(R);
			if (rc != MESHIK_OK) return rc;
			s->step_scale_valid = 0; /* a fresh N: no lag to correct */
			R->it++;
			R->iter_ms[R->it - 1] = mk_now_ms() - t0;
			need_full = 0;
			fresh = just_full = 1;
		}
		double dec = gn_step(R);
		double step = norm2(R->dw, ne);
		if (!just_full && !R->linear && R->cold && step > slow_ratio(R) * last_step && slow_refreshes < 2) {
			/* contracting too slowly: the kept N no longer matches, and a
			 * Gauss-Newton step from here would be (twice at most: far
			 * from a zero residual Gauss-Newton itself converges linearly) */
			need_full = 1;
			slow_refreshes++;
			last_step = INFINITY;
			continue;
		}
		last_step = step;
		if (just_full) {
			if (after_full(R, dec, converged) == RUN_DONE) return MESHIK_OK;
		} else if (step_move_estimate(s, R->dw, ne, R->move_per_step) <= pre_step_strictness(R, steps) * o->position_tolerance * R->m->diag ||
		           max_abs(R->dw, ne, 0) == 0) {
			*converged = 1; /* the step cannot move any vertex visibly */
			return MESHIK_OK;
		} else if (step_move_estimate(s, R->dw, ne, R->move_per_step) <= R->drag_lag) {
			return MESHIK_OK; /* a region drag frame: the next frame takes that step (not converged) */
		}
		if (R->it >= o->max_iterations) return MESHIK_OK;
		int r = take_step(R, dec, fresh, converged, &rc);
		steps++;
		if (rc != MESHIK_OK || r == RUN_DONE || r == RUN_CAP) return rc;
		if (r & 0x100) need_full = 1;
		else if (!R->linear) need_full = !cold_keeps_N(R) && far_from_N(R);
		fresh = R->linear;
	}
}

/* --- regions ---------------------------------------------------------------- */

/* The paper's solve for the current handles from s->w, on a solver of its
 * own that shares the factor (the starting point of the regions: the
 * issue's experiment found lower energies from uniform weights that were
 * worse poses). s->w gets its weights; its iterations count in st. */
static int paper_solve(meshik_solver *s, meshik_workspace *ws, meshik_solve_stats *st, meshik_error *err)
{
	meshik_solver_options o = s->opt;
	o.regions = 0;
	meshik_solver *p = meshik_solver_create(s->model, &o, err);
	if (!p) return err ? err->code : MESHIK_ENOMEM;
	meshik_solve_stats ps;
	int rc = meshik_solver_set_handles(p, s->hv, s->hp, s->nh, err);
	if (rc == MESHIK_OK) rc = meshik_solver_use_factor(p, s->factor, err);
	if (rc == MESHIK_OK) rc = meshik_solver_set_warm_start(p, s->pos, s->w, err);
	if (rc == MESHIK_OK) rc = meshik_solver_solve_with(p, ws, NULL, s->w, &ps, err);
	if (rc == MESHIK_OK) {
		st->iterations += ps.iterations;
		st->full_iterations += ps.full_iterations;
	}
	meshik_solver_destroy(p);
	return rc;
}

/* Makes rg and its weights W (both taken over, freed on failure) the
 * solver's regions: the arrays sized K ne, N to be formed again, and the
 * regularisation's unit (0: formed by the next full iteration). */
static int install_regions(meshik_solver *s, mk_regions *rg, double *W, double scale, meshik_error *err)
{
	size_t nw = rg->K * s->model->ne;
	double *N = malloc(nw * nw * sizeof *N), *w_N = malloc(nw * sizeof *w_N);
	double *ztop = malloc(MK_TOP * 3 * nw * sizeof *ztop), *g_last = malloc(nw * sizeof *g_last);
	if (!W || !N || !w_N || !ztop || !g_last) {
		mk_regions_free(rg); free(W); free(N); free(w_N); free(ztop); free(g_last);
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	}
	mk_regions_free(s->rg); free(s->W); free(s->N); free(s->w_N); free(s->ztop); free(s->g_last);
	rg->rest = s->opt.region_rest;
	s->rg = rg; s->W = W; s->N = N; s->w_N = w_N; s->ztop = ztop; s->g_last = g_last;
	s->nw = nw;
	s->n_valid = 0;
	s->g_last_valid = s->dgdh_valid = 0; /* both were for ne (or other regions') unknowns */
	s->region_dragging = 0;
	s->reg_scale = scale;
	return MESHIK_OK;
}

/* Regions for the current handle set, built when it changed: W carried
 * over from the old regions by least squares, or (no regions yet) every
 * W_k = the paper's solution. Then the work space for K ne unknowns. */
static int prepare_regions(meshik_solver *s, meshik_workspace *ws, meshik_solve_stats *st, meshik_error *err)
{
	const meshik_model *m = s->model;
	const size_t ne = m->ne;
	if (!s->rg || s->rg->nh != s->nh || memcmp(s->rg->handles, s->hsorted, s->nh * sizeof(uint32_t)) != 0) {
		mk_regions *rg = mk_regions_build(m, s->hsorted, s->nh, (size_t)s->opt.regions, err);
		if (!rg) return MESHIK_ENOMEM;
		double *W = malloc(rg->K * ne * sizeof *W);
		int rc = MESHIK_OK;
		if (W && !(s->rg && mk_regions_transfer(s->rg, s->W, rg, W, ne) == 0)) {
			rc = paper_solve(s, ws, st, err);
			for (size_t k = 0; rc == MESHIK_OK && k < rg->K; k++) memcpy(W + k * ne, s->w, ne * sizeof *W);
		}
		if (rc != MESHIK_OK) {
			mk_regions_free(rg); free(W);
			return rc;
		}
		rc = install_regions(s, rg, W, 0, err);
		if (rc != MESHIK_OK) return rc;
	}
	if (mk_ws_reserve_nw(ws, m, s->nw) != 0)
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory for the solver's work space");
	return MESHIK_OK; /* the weights cache is keyed by the regions (regsweep.c) */
}

int meshik_solver_set_region_warm_start(meshik_solver *s, const double *positions, const double *W, size_t K,
                                        double scale, meshik_error *err)
{
	if (!s || !positions || !W)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_set_region_warm_start: NULL argument");
	const meshik_model *m = s->model;
	const size_t nv = m->nv, ne = m->ne;
	if (s->opt.regions < 2 || s->opt.mode != MESHIK_NONLINEAR)
		return meshik_fail(err, MESHIK_EINVAL, "region warm start: the solver has no regions");
	if (!s->nh) return meshik_fail(err, MESHIK_EINVAL, "region warm start: set the handles first");
	if (!(scale >= 0) || !isfinite(scale))
		return meshik_fail(err, MESHIK_EINVAL, "region warm start: the scale must be finite and >= 0");
	for (size_t i = 0; i < 3 * nv; i++)
		if (!isfinite(positions[i]))
			return meshik_fail(err, MESHIK_EINVAL, "warm start: position %zu is not finite", i / 3);
	if (K > MK_REGIONS_MAX) return meshik_fail(err, MESHIK_EINVAL, "region warm start: %zu regions", K);
	mk_regions *rg = mk_regions_build(m, s->hsorted, s->nh, (size_t)s->opt.regions, err);
	if (!rg) return MESHIK_ENOMEM;
	int bad = rg->K != K; /* (checked before W is read: W holds K rows) */
	for (size_t i = 0; !bad && i < K * ne; i++) bad = !isfinite(W[i]) ? 2 : 0;
	if (bad) {
		size_t want = rg->K;
		mk_regions_free(rg);
		return bad == 2 ? meshik_fail(err, MESHIK_EINVAL, "warm start: a region weight is not finite")
		                : meshik_fail(err, MESHIK_EINVAL, "region warm start: %zu regions given, the handle set has %zu",
		                              K, want);
	}
	double *Wc = malloc(K * ne * sizeof *Wc);
	if (Wc) memcpy(Wc, W, K * ne * sizeof *Wc);
	int rc = install_regions(s, rg, Wc, scale, err);
	if (rc != MESHIK_OK) return rc;
	memcpy(s->pos, positions, 3 * nv * sizeof *s->pos);
	mk_regions_mean(s->rg, s->W, ne, s->w);
	return meshik_ok(err);
}

double meshik_solver_region_scale(const meshik_solver *s) { return s && s->rg ? s->reg_scale : 0; }

static size_t effective_bones(const meshik_solver *s)
{
	size_t b = s->opt.bones ? s->opt.bones : MESHIK_REDUCED_DEFAULT_BONES;
	return b < s->model->nt ? b : s->model->nt;
}

int meshik_solver_use_reduced(meshik_solver *s, meshik_reduced *r, meshik_error *err)
{
	if (!s || !r) return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_use_reduced: NULL argument");
	if (s->opt.mode != MESHIK_REDUCED) return meshik_fail(err, MESHIK_EINVAL, "the solver is not in reduced mode");
	if (r->model != s->model) return meshik_fail(err, MESHIK_EINVAL, "the reduced model belongs to another model");
	if (r->info.bones_requested != effective_bones(s))
		return meshik_fail(err, MESHIK_EINVAL, "the reduced model has %zu bones, the solver asks for %zu",
		                   r->info.bones_requested, effective_bones(s));
	if (r == s->reduced) return meshik_ok(err);
	meshik_reduced_retain(r);
	meshik_reduced_release(s->reduced);
	s->reduced = r;
	mk_reduced_handles_free(s->rh);
	s->rh = NULL;
	return meshik_ok(err);
}

meshik_reduced *meshik_solver_reduced(const meshik_solver *s) { return s ? s->reduced : NULL; }

/* The reduced mode's solve (reduced.c), building the reduced model first if
 * the solver was given none. */
static int solve_reduced(meshik_solver *s, double *positions_out, double *weights_out, meshik_solve_stats *st,
                         meshik_error *err)
{
	const size_t ne = s->model->ne;
	if (!s->reduced) {
		double t0 = mk_now_ms();
		s->reduced = meshik_reduced_create(s->model, effective_bones(s), err);
		if (!s->reduced) return err ? err->code : MESHIK_ENOMEM;
		st->factor_ms = mk_now_ms() - t0;
	}
	/* the pose is skinned once, into s->pos and the caller's copy in the same
	 * pass (written only on success); w is worked on in a copy, so that a
	 * failed solve leaves the session's as it was */
	double *w = malloc(ne * sizeof(double));
	if (!w) return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	memcpy(w, s->w, ne * sizeof(double));
	int rc = mk_reduced_solve(s->reduced, &s->rh, s->hv, s->hp, s->nh, &s->opt, w, s->pos, positions_out, st, err);
	if (rc == MESHIK_OK) {
		memcpy(s->w, w, ne * sizeof(double));
		if (weights_out) memcpy(weights_out, w, ne * sizeof(double));
		meshik_ok(err);
	}
	free(w);
	return rc;
}

/* Keeps where the solve ended, for the next frame's predicted_step: the
 * exact gradient there and the handles it was for (or nothing). */
static void keep_last_gradient(meshik_solver *s, const solve_run *R)
{
	s->g_last_valid = 0;
	if (!R->g_exact || !can_predict(s)) return;
	uint32_t *hv = realloc(s->hv_last, (s->nh + 1) * sizeof *hv);
	if (hv) s->hv_last = hv;
	double *hp = realloc(s->hp_last, (3 * s->nh + 1) * sizeof *hp);
	if (hp) s->hp_last = hp;
	if (!hv || !hp) return;
	memcpy(s->hv_last, s->hv, s->nh * sizeof *hv);
	memcpy(s->hp_last, s->hp, 3 * s->nh * sizeof *hp);
	memcpy(s->g_last, R->g, R->nw * sizeof(double));
	s->nh_last = s->nh;
	s->g_last_valid = 1;
}

int meshik_solver_solve_with(meshik_solver *s, meshik_workspace *ws, double *positions_out, double *weights_out,
                             meshik_solve_stats *stats, meshik_error *err)
{
	double t_start = mk_now_ms();
	meshik_solve_stats st_local, *st = stats ? stats : &st_local;
	memset(st, 0, sizeof *st);
	if (!s || !ws) return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_solve_with: NULL argument");
	if (!s->nh) return meshik_fail(err, MESHIK_EHANDLES, "no handles set");
	if (s->opt.mode == MESHIK_REDUCED) {
		int rrc = solve_reduced(s, positions_out, weights_out, st, err);
		st->solve_ms = mk_now_ms() - t_start;
		return rrc;
	}
	const meshik_model *m = s->model;
	const size_t nv = m->nv;
	size_t ne = m->ne; /* the weight unknowns: K ne with regions */
	if (mk_ws_reserve(ws, m) != 0)
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory for the solver's work space");
	if (meshik_solver_needs_factor(s)) {
		int rc = obtain_factor(s, st, err);
		if (rc != MESHIK_OK) return rc;
		s->n_valid = 0;
	}
	const size_t ne_m = ne;
	if (s->opt.regions >= 2) {
		int rc = prepare_regions(s, ws, st, err);
		if (rc != MESHIK_OK) return rc;
		ne = s->nw;
	}
	set_fixed(s, ws);
	size_t cap = (size_t)s->opt.max_iterations;
	double *buf = malloc((6 * ne + ne * ne + cap + s->nh) * sizeof(double));
	if (!buf) return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	solve_run R = {.s = s, .ws = ws, .m = m, .linear = s->opt.mode == MESHIK_LINEAR, .nw = ne, .err = err};
	R.w = buf; R.w_new = buf + ne; R.g = buf + 2 * ne; R.g_new = buf + 3 * ne; R.dw = buf + 4 * ne;
	R.tmp = buf + 5 * ne; R.Nc = buf + 6 * ne; R.iter_ms = R.Nc + ne * ne; R.resp = R.iter_ms + cap;
	R.pos = ws->pos[0]; R.pos_new = ws->pos[1];
	memcpy(R.w, s->rg ? s->W : s->w, ne * sizeof(double));
	int converged = 0;
	int rc = iterate(&R, &converged);
	if (rc == MESHIK_OK && R.it == 0)
		rc = meshik_fail(err, MESHIK_ENUMERIC, "no iteration completed");
	if (rc == MESHIK_OK) {
		memcpy(s->pos, R.pos, 3 * nv * sizeof(double));
		if (s->rg) {
			memcpy(s->W, R.w, ne * sizeof(double));
			mk_regions_mean(s->rg, s->W, ne_m, s->w);
		} else {
			memcpy(s->w, R.w, ne * sizeof(double));
		}
		if (positions_out) memcpy(positions_out, R.pos, 3 * nv * sizeof(double));
		if (weights_out) memcpy(weights_out, s->w, ne_m * sizeof(double));
		keep_last_gradient(s, &R);
		s->region_dragging = s->rg && !R.cold;
		qsort(R.iter_ms, (size_t)R.it, sizeof(double), cmp_double);
		st->iterations += R.it;
		st->full_iterations += R.full_its;
		st->converged = converged;
		st->energy = R.E > 0 ? R.E : 0;
		st->residual = sqrt(st->energy);
		st->iteration_ms = R.it % 2 ? R.iter_ms[R.it / 2] : 0.5 * (R.iter_ms[R.it / 2 - 1] + R.iter_ms[R.it / 2]);
		meshik_ok(err);
	} else {
		s->n_valid = 0; /* N may be half written */
		s->g_last_valid = 0;
		s->region_dragging = 0;
	}
	free(buf);
	st->solve_ms = mk_now_ms() - t_start;
	return rc;
}

int meshik_solver_solve(meshik_solver *s, double *positions_out, double *weights_out, meshik_solve_stats *stats,
                        meshik_error *err)
{
	if (!s) return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_solve: NULL solver");
	if (!s->own_ws) {
		s->own_ws = meshik_workspace_create(s->opt.threads > 0 ? s->opt.threads : 1, err);
		if (!s->own_ws) return err ? err->code : MESHIK_ENOMEM;
	}
	return meshik_solver_solve_with(s, s->own_ws, positions_out, weights_out, stats, err);
}

size_t meshik_solver_memory_bytes(const meshik_solver *s)
{
	if (!s) return 0;
	const size_t nv = s->model->nv, ne = s->model->ne, nw = s->nw;
	size_t rg = 0;
	if (s->rg)
		rg = (nw + s->rg->K * 2) * sizeof(double) + (2 * s->rg->K + s->nh + s->rg->nt + 1) * sizeof(uint32_t) +
		     (size_t)s->rg->ptr[s->rg->nt] * (sizeof(double) + sizeof(uint32_t)) + s->rg->nt * sizeof(double) +
		     (s->rg->nblocks + 1 + (size_t)s->rg->bptr[s->rg->nblocks]) * sizeof(uint32_t) +
		     (size_t)s->rg->bptr[s->rg->nblocks] * MK_LANES * sizeof(double) + /* phi by block */
		     ne * sizeof(double); /* tied */
	size_t predict = (nw + 3 * s->nh_last + s->nh_N * 3 * nw) * sizeof(double) + (s->nh_last + s->nh_N) * sizeof(uint32_t);
	return sizeof *s + (3 * nv + ne + nw * nw + nw + MK_TOP * 3 * nw + 3 * s->nh) * sizeof(double) +
	       2 * s->nh * sizeof(uint32_t) + rg + predict + mk_reduced_handles_bytes(s->rh);
}
