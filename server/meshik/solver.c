/*
 * solver.c - Gauss-Newton on (x, w) with one reused sparse factorization.
 *
 * The energy is E(x, w) = sum_r |G x_r - f_r(w)|^2 (+ the soft-handle terms
 * and the linear space's penalty lambda |w|^2), r = x, y, z. Each iteration
 * linearizes f around w: f(w + d) ~ f(w) + J d. For a fixed d the optimal
 * free x solves K x_r = G^T (f_r + J_r d - G c_r) (c: the fixed handle
 * positions), with K the factored matrix (factor.c). By linearity
 * x_r(d) = U_r + Z_r d, where U_r = K^{-1} b_r and Z_r = K^{-1} G^T J_r:
 * one CHOLMOD solve with 3 (m + 1) right-hand sides per iteration. With
 * a_r = G (U_r + c_r) - f_r and D_r = G Z_r - J_r the reduced problem in d
 * is min sum_r |a_r + D_r d|^2 + lambda |w + d|^2, an m x m system: this is
 * the Schur complement of the (x, w) normal equations, formed from the
 * residuals rather than from K^{-1} explicitly, which keeps it accurate.
 *
 * Stopping: the step d moves no vertex by more than the position
 * tolerance (relative to the model's size: what a viewer could see), or
 * max |d_i| is below the step tolerance, or the decrease the linearized
 * model predicts for the step is below the energy tolerance (relative to
 * the energy), or the iteration cap. The last two matter when the handles
 * ask for a pose far outside the examples' space: there the residual is
 * large, Gauss-Newton converges only linearly, and the energy is flat. An iteration
 * that increases the true energy halves the previous step instead (the
 * exact energy at w is |a|^2 + lambda |w|^2, available every iteration for
 * free). The linear space is exactly linear, so it converges in one
 * iteration. The last w is kept as the warm start: during a drag the next
 * solve starts next to its answer and needs one or two iterations.
 */
#include "core.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

struct meshik_solver {
	meshik_model *model;
	meshik_solver_options opt;
	cholmod_common c;
	meshik_factor *factor;
	uint32_t *hv;      /* handles as given */
	double *hp;        /* 3 per handle */
	uint32_t *hsorted;
	size_t nh;
	double *pos;       /* 3 nv: last pose */
	double *w;         /* ne: last weights (warm start) */
	double lambda;     /* penalty weight on |w|^2 (linear space only) */
	/* work buffers, allocated on first solve */
	double *f, *J, *cfix, *gc, *y, *gy, *a, *D, *tmp; /* gc: G c_r, 3 x 3 nt */
	unsigned char *fixed;
	cholmod_dense *B;
	/* cholmod_solve2's solution and workspace, kept between solves: a new
	 * allocation per iteration would cost page faults (tens of MB on a
	 * large mesh), which on a virtual machine are not cheap */
	cholmod_dense *X, *Y, *E;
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
}

static void initial_weights(meshik_solver *s)
{
	size_t ne = s->model->ne;
	for (size_t i = 0; i < ne; i++)
		s->w[i] = s->opt.mode == MESHIK_NONLINEAR ? 1.0 / (double)ne : 0.0;
}

meshik_solver *meshik_solver_create(meshik_model *m, const meshik_solver_options *opt, meshik_error *err)
{
	if (!m) { meshik_fail(err, MESHIK_EINVAL, "meshik_solver_create: NULL model"); return NULL; }
	meshik_solver_options o;
	if (opt) o = *opt; else meshik_solver_options_default(&o);
	if ((o.mode != MESHIK_LINEAR && o.mode != MESHIK_NONLINEAR) || !(o.soft_weight >= 0) || !isfinite(o.soft_weight) ||
	    !(o.weight_penalty >= 0) || !isfinite(o.weight_penalty) || o.max_iterations < 1 || o.max_iterations > 1000 ||
	    !(o.step_tolerance >= 0) || !(o.energy_tolerance >= 0) || !(o.position_tolerance >= 0)) {
		meshik_fail(err, MESHIK_EINVAL, "invalid solver options");
		return NULL;
	}
	meshik_solver *s = calloc(1, sizeof *s);
	if (!s) { meshik_fail(err, MESHIK_ENOMEM, "out of memory"); return NULL; }
	s->opt = o;
	s->model = meshik_model_retain(m);
	s->pos = malloc(3 * m->nv * sizeof(double));
	s->w = malloc(m->ne * sizeof(double));
	if (!s->pos || !s->w) {
		meshik_solver_destroy(s);
		meshik_fail(err, MESHIK_ENOMEM, "out of memory");
		return NULL;
	}
	memcpy(s->pos, m->ref, 3 * m->nv * sizeof(double));
	initial_weights(s);
	s->lambda = o.mode == MESHIK_LINEAR ? o.weight_penalty * m->lin_scale : 0.0;
	mk_cholmod_start(&s->c);
	meshik_ok(err);
	return s;
}

/* The work buffers of alloc_work (B is freed with the CHOLMOD objects). */
static void free_work(meshik_solver *s)
{
	free(s->f); free(s->J); free(s->cfix); free(s->gc); free(s->y); free(s->gy); free(s->a); free(s->D); free(s->tmp);
	free(s->fixed);
	s->f = s->J = s->cfix = s->gc = s->y = s->gy = s->a = s->D = s->tmp = NULL;
	s->fixed = NULL;
}

void meshik_solver_destroy(meshik_solver *s)
{
	if (!s) return;
	if (s->B) cholmod_free_dense(&s->B, &s->c);
	if (s->X) cholmod_free_dense(&s->X, &s->c);
	if (s->Y) cholmod_free_dense(&s->Y, &s->c);
	if (s->E) cholmod_free_dense(&s->E, &s->c);
	if (s->model) cholmod_finish(&s->c);
	meshik_factor_release(s->factor);
	meshik_model_release(s->model);
	free(s->hv); free(s->hp); free(s->hsorted);
	free(s->pos); free(s->w);
	free_work(s);
	free(s);
}

const meshik_solver_options *meshik_solver_get_options(const meshik_solver *s) { return s ? &s->opt : NULL; }
const meshik_model *meshik_solver_model(const meshik_solver *s) { return s ? s->model : NULL; }
meshik_factor *meshik_solver_factor(const meshik_solver *s) { return s ? s->factor : NULL; }
const double *meshik_solver_positions(const meshik_solver *s) { return s ? s->pos : NULL; }
const double *meshik_solver_weights(const meshik_solver *s) { return s ? s->w : NULL; }
void meshik_solver_reset(meshik_solver *s) { if (s) initial_weights(s); }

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
	if (!s || !s->nh) return 0;
	if (!s->factor || s->factor->nh != s->nh) return 1;
	return memcmp(s->factor->handles, s->hsorted, s->nh * sizeof(uint32_t)) != 0;
}

int meshik_solver_use_factor(meshik_solver *s, meshik_factor *f, meshik_error *err)
{
	if (!s || !f) return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_use_factor: NULL argument");
	if (f->model != s->model) return meshik_fail(err, MESHIK_EINVAL, "the factor belongs to another model");
	if (f->soft_weight != s->opt.soft_weight)
		return meshik_fail(err, MESHIK_EINVAL, "the factor is for soft weight %g, the solver uses %g", f->soft_weight,
		                   s->opt.soft_weight);
	if (f->nh != s->nh || memcmp(f->handles, s->hsorted, s->nh * sizeof(uint32_t)) != 0)
		return meshik_fail(err, MESHIK_EINVAL, "the factor is for another handle set");
	meshik_factor_retain(f);
	meshik_factor_release(s->factor);
	s->factor = f;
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
				st->factor_action = 1;
				st->factor_ms = mk_now_ms() - t0;
				return MESHIK_OK;
			}
			meshik_factor_release(s->factor);
			s->factor = NULL;
		} else if (diff <= 64) {
			nf = meshik_factor_modify(s->factor, s->hsorted, s->nh, err);
			if (nf) st->factor_action = 1;
		}
	}
	if (!nf) {
		nf = meshik_factor_create(s->model, s->hsorted, s->nh, s->opt.soft_weight, err);
		if (!nf) return err ? err->code : MESHIK_ENUMERIC;
		st->factor_action = 2;
	}
	meshik_factor_release(s->factor);
	s->factor = nf;
	st->factor_ms = mk_now_ms() - t0;
	return MESHIK_OK;
}

static int alloc_work(meshik_solver *s)
{
	const meshik_model *m = s->model;
	if (s->B) return 0;
	size_t P = 3 * m->nt, F = 9 * m->nt, ne = m->ne, n = m->n;
	s->f = malloc(F * sizeof(double));
	s->J = s->opt.mode == MESHIK_NONLINEAR ? malloc(F * ne * sizeof(double)) : NULL;
	s->cfix = malloc(3 * n * sizeof(double));
	s->gc = malloc(3 * P * sizeof(double));
	s->y = malloc(P * sizeof(double));
	s->gy = malloc(n * sizeof(double));
	s->a = malloc(P * sizeof(double));
	s->D = malloc(P * ne * sizeof(double));
	s->tmp = malloc((n > P ? n : P) * sizeof(double));
	s->fixed = malloc(n);
	s->B = cholmod_allocate_dense(n, 3 * (ne + 1), n, CHOLMOD_REAL, &s->c);
	if (!s->f || (s->opt.mode == MESHIK_NONLINEAR && !s->J) || !s->cfix || !s->gc || !s->y || !s->gy ||
	    !s->a || !s->D || !s->tmp || !s->fixed || !s->B) {
		/* B marks the buffers as allocated: without it the next solve
		 * tries again instead of using a NULL buffer */
		if (s->B) cholmod_free_dense(&s->B, &s->c);
		free_work(s);
		return -1;
	}
	return 0;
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

/* BLAS (OpenBLAS, the one CHOLMOD uses), Fortran interface. */
void dsyrk_(const char *uplo, const char *trans, const int *n, const int *k, const double *alpha, const double *a,
            const int *lda, const double *beta, double *c, const int *ldc);
void dgemv_(const char *trans, const int *m, const int *n, const double *alpha, const double *a, const int *lda,
            const double *x, const int *incx, const double *beta, double *y, const int *incy);

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

int meshik_solver_solve(meshik_solver *s, double *positions_out, double *weights_out, meshik_solve_stats *stats,
                        meshik_error *err)
{
	double t_start = mk_now_ms();
	meshik_solve_stats st_local, *st = stats ? stats : &st_local;
	memset(st, 0, sizeof *st);
	if (!s) return meshik_fail(err, MESHIK_EINVAL, "meshik_solver_solve: NULL solver");
	if (!s->nh) return meshik_fail(err, MESHIK_EHANDLES, "no handles set");
	const meshik_model *m = s->model;
	const size_t nv = m->nv, nt = m->nt, ne = m->ne, n = m->n, P = 3 * nt, F = 9 * nt;
	const int hard = s->opt.soft_weight == 0, linear = s->opt.mode == MESHIK_LINEAR;
	const double sw = s->opt.soft_weight, ssw = sqrt(sw), lambda = s->lambda;
	if (alloc_work(s) != 0) return meshik_fail(err, MESHIK_ENOMEM, "out of memory for the solver's work buffers");
	if (meshik_solver_needs_factor(s)) {
		int rc = obtain_factor(s, st, err);
		if (rc != MESHIK_OK) return rc;
	}

	/* fixed unknowns and their values */
	memset(s->fixed, 0, n);
	memset(s->cfix, 0, 3 * n * sizeof(double));
	for (size_t v = 0; v < nv; v++)
		if (m->comp[v] == UINT32_MAX) {
			s->fixed[v] = 1;
			for (int r = 0; r < 3; r++) s->cfix[r * n + v] = m->ref[3 * v + r];
		}
	for (size_t k = 0; k < s->nh; k++) {
		uint32_t v = s->hv[k];
		if (hard || m->comp[v] == UINT32_MAX) {
			s->fixed[v] = 1;
			for (int r = 0; r < 3; r++) s->cfix[r * n + v] = s->hp[3 * k + r];
		}
	}

	/* the fixed positions do not change during the solve: G c_r once */
	for (int r = 0; r < 3; r++) mk_apply_G(m, s->cfix + r * n, s->gc + (size_t)r * P);

	double *w = malloc(4 * ne * sizeof(double) + 2 * ne * ne * sizeof(double) +
	                   (size_t)s->opt.max_iterations * sizeof(double));
	if (!w) return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	double *w_prev = w + ne, *dw = w_prev + ne, *g = dw + ne, *N = g + ne, *iter_ms = N + 2 * ne * ne;
	memcpy(w, s->w, ne * sizeof(double));
	double *newpos = malloc(3 * nv * sizeof(double));
	if (!newpos) { free(w); return meshik_fail(err, MESHIK_ENOMEM, "out of memory"); }

	double E_prev = INFINITY, E = 0, E_pred = 0;
	const double diag = sqrt((m->bounds[3] - m->bounds[0]) * (m->bounds[3] - m->bounds[0]) +
	                         (m->bounds[4] - m->bounds[1]) * (m->bounds[4] - m->bounds[1]) +
	                         (m->bounds[5] - m->bounds[2]) * (m->bounds[5] - m->bounds[2]));
	int it = 0, halvings = 0, converged = 0, have_pos = 0, rc = MESHIK_OK;
	double *Bx = s->B->x;
	while (it < s->opt.max_iterations) {
		double t_it = mk_now_ms();
		it++;
		const double *J = linear ? m->dfeat : s->J;
		rc = meshik_model_features(m, s->opt.mode, w, s->f, linear ? NULL : s->J, err);
		if (rc != MESHIK_OK) break;
		/* right-hand sides: column r = G^T (f_r - G c_r) (hard) or G^T f_r + sw p (soft);
		 * column 3 + r ne + i = G^T J_ri; fixed rows zero */
		for (int r = 0; r < 3; r++) {
			const double *gcr = s->gc + (size_t)r * P;
			for (size_t j = 0; j < nt; j++)
				for (int c = 0; c < 3; c++) s->y[3 * j + c] = s->f[9 * j + 3 * r + c] - gcr[3 * j + c];
			double *col = Bx + (size_t)r * n;
			mk_apply_GT(m, s->y, col);
			if (!hard)
				for (size_t k = 0; k < s->nh; k++) col[s->hv[k]] += sw * s->hp[3 * k + r];
			for (size_t i = 0; i < n; i++) if (s->fixed[i]) col[i] = 0;
			for (size_t e = 0; e < ne; e++) {
				const double *Je = J + e * F;
				for (size_t j = 0; j < nt; j++)
					for (int c = 0; c < 3; c++) s->y[3 * j + c] = Je[9 * j + 3 * r + c];
				double *colz = Bx + (3 + (size_t)r * ne + e) * n;
				mk_apply_GT(m, s->y, colz);
				for (size_t i = 0; i < n; i++) if (s->fixed[i]) colz[i] = 0;
			}
		}
		cholmod_dense *X = NULL;
		if (cholmod_solve2(CHOLMOD_A, s->factor->L, s->B, NULL, &s->X, NULL, &s->Y, &s->E, &s->c))
			X = s->X;
		if (!X) { rc = meshik_fail(err, MESHIK_ENUMERIC, "CHOLMOD solve failed (status %d)", s->c.status); break; }
		const double *Xx = X->x;
		/* energy at w, and the reduced system in dw */
		E = 0;
		memset(N, 0, ne * ne * sizeof(double));
		memset(g, 0, ne * sizeof(double));
		for (int r = 0; r < 3; r++) {
			double *xr = s->gy;
			for (size_t i = 0; i < n; i++) xr[i] = s->fixed[i] ? s->cfix[r * n + i] : Xx[(size_t)r * n + i];
			mk_apply_G(m, xr, s->a);
			for (size_t j = 0; j < nt; j++)
				for (int c = 0; c < 3; c++) s->a[3 * j + c] -= s->f[9 * j + 3 * r + c];
			for (size_t e = 0; e < ne; e++) {
				const double *Je = J + e * F;
				double *De = s->D + e * P;
				const double *Z = Xx + (3 + (size_t)r * ne + e) * n;
				for (size_t i = 0; i < n; i++) s->tmp[i] = s->fixed[i] ? 0 : Z[i];
				mk_apply_G(m, s->tmp, De);
				for (size_t j = 0; j < nt; j++)
					for (int c = 0; c < 3; c++) De[3 * j + c] -= Je[9 * j + 3 * r + c];
			}
			for (size_t k = 0; k < P; k++) E += s->a[k] * s->a[k];
			/* N += D^T D (its upper triangle in column-major order is the
			 * lower one of N's row-major e * ne + e2 layout) and g += D^T a,
			 * through BLAS: these dot products over every feature are the
			 * largest part of an iteration outside CHOLMOD */
			{
				const int bn = (int)ne, bk = (int)P, one_i = 1;
				const double one = 1.0;
				dsyrk_("U", "T", &bn, &bk, &one, s->D, &bk, &one, N, &bn);
				dgemv_("T", &bk, &bn, &one, s->D, &bk, s->a, &one_i, &one, g, &one_i);
			}
			if (!hard)
				for (size_t k = 0; k < s->nh; k++) {
					uint32_t v = s->hv[k];
					if (s->fixed[v]) continue;
					double ak = ssw * (Xx[(size_t)r * n + v] - s->hp[3 * k + r]);
					E += ak * ak;
					for (size_t e = 0; e < ne; e++) {
						double de = ssw * Xx[(3 + (size_t)r * ne + e) * n + v];
						g[e] += de * ak;
						for (size_t e2 = 0; e2 <= e; e2++)
							N[e * ne + e2] += de * ssw * Xx[(3 + (size_t)r * ne + e2) * n + v];
					}
				}
		}
		for (size_t e = 0; e < ne; e++) {
			E += lambda * w[e] * w[e];
			g[e] += lambda * w[e];
			N[e * ne + e] += lambda;
			for (size_t e2 = 0; e2 < e; e2++) N[e2 * ne + e] = N[e * ne + e2];
		}
		if (!isfinite(E)) {
			X = NULL;
			rc = meshik_fail(err, MESHIK_ENUMERIC, "the energy is not finite");
			break;
		}
		/* a step that made things worse: go back half way */
		if (it > 1 && E > E_prev * (1 + 1e-10) + 1e-300 && halvings < 12) {
			X = NULL;
			halvings++;
			for (size_t e = 0; e < ne; e++) w[e] = w_prev[e] + 0.5 * (w[e] - w_prev[e]);
			iter_ms[it - 1] = mk_now_ms() - t_it;
			continue;
		}
		double *Nc = N + ne * ne;
		memcpy(Nc, N, ne * ne * sizeof(double));
		if (small_spd_solve(Nc, g, dw, ne) != 0) memset(dw, 0, ne * sizeof(double));
		/* predicted energy at w + dw, and the pose x(dw) = U + Z dw + c */
		E_pred = E;
		for (size_t e = 0; e < ne; e++) {
			double t = 0;
			for (size_t e2 = 0; e2 < ne; e2++) t += N[e * ne + e2] * dw[e2];
			E_pred += 2 * g[e] * dw[e] + dw[e] * t;
		}
		double moved = 0; /* how far the step dw moves the pose */
		for (size_t v = 0; v < nv; v++) {
			double d2 = 0;
			for (int r = 0; r < 3; r++) {
				double x;
				if (s->fixed[v]) x = s->cfix[r * n + v];
				else {
					double dx = 0;
					for (size_t e = 0; e < ne; e++) dx += Xx[(3 + (size_t)r * ne + e) * n + v] * dw[e];
					x = Xx[(size_t)r * n + v] + dx;
					d2 += dx * dx;
				}
				newpos[3 * v + r] = x;
			}
			moved = fmax(moved, d2);
		}
		moved = sqrt(moved);
		have_pos = 1;
		X = NULL;
		double step = 0, wmax = 1;
		for (size_t e = 0; e < ne; e++) {
			step = fmax(step, fabs(dw[e]));
			wmax = fmax(wmax, fabs(w[e]));
		}
		memcpy(w_prev, w, ne * sizeof(double));
		for (size_t e = 0; e < ne; e++) w[e] += dw[e];
		/* what the next Gauss-Newton step can still gain, relative */
		int small_decrease = E - E_pred <= s->opt.energy_tolerance * E;
		E_prev = E;
		iter_ms[it - 1] = mk_now_ms() - t_it;
		if (linear || step <= s->opt.step_tolerance * wmax || small_decrease ||
		    moved <= s->opt.position_tolerance * diag) {
			converged = 1;
			break;
		}
	}
	if (rc == MESHIK_OK && !have_pos)
		rc = meshik_fail(err, MESHIK_ENUMERIC, "no iteration completed");
	if (rc == MESHIK_OK) {
		memcpy(s->pos, newpos, 3 * nv * sizeof(double));
		memcpy(s->w, w, ne * sizeof(double));
		if (positions_out) memcpy(positions_out, newpos, 3 * nv * sizeof(double));
		if (weights_out) memcpy(weights_out, w, ne * sizeof(double));
		qsort(iter_ms, (size_t)it, sizeof(double), cmp_double);
		st->iterations = it;
		st->converged = converged;
		st->energy = E_pred > 0 ? E_pred : 0;
		st->residual = sqrt(st->energy);
		st->iteration_ms = it % 2 ? iter_ms[it / 2] : 0.5 * (iter_ms[it / 2 - 1] + iter_ms[it / 2]);
		meshik_ok(err);
	}
	free(newpos);
	free(w);
	st->solve_ms = mk_now_ms() - t_start;
	return rc;
}
