/*
 * factor.c - the sparse Cholesky factorization of the free-vertex system,
 * and changing the handle set without refactorizing.
 *
 * The matrix factored is always V x V (the vertices: features.c eliminates
 * the fourth vertices): M = sum Gh^T Gh with the rows and columns of fixed
 * unknowns (hard handles, and vertices no triangle uses) replaced by
 * identity rows. Keeping the dimension fixed is what makes handle edits
 * cheap: fixing a vertex is a CHOLMOD rowdel (its row/column of L becomes
 * the identity's), freeing one is a rowadd of its column of M. Soft
 * handles add w e_h e_h^T to M, so adding or removing one is a rank-1
 * update or downdate (cholmod_updown).
 *
 * Every factor is simplicial LDL' (factor_numeric says why), with the
 * fill-reducing ordering CHOLMOD picks (AMD, or METIS when AMD fills
 * badly). The matrix passed to it keeps M's full pattern with explicit
 * zeros in fixed rows, so the symbolic factor already has room for every
 * row a later rowadd needs, and Modify works on it directly. The same
 * pattern for every handle set also means one analysis serves them all:
 * the model makes it once (model.c, analyze_M) and each factor starts from
 * a copy of it, the same ordering bit for bit.
 *
 * Factors are immutable once returned: modify works on a copy, so one
 * factor can be shared by every session with the same handle set.
 * cholmod_solve only reads L; each caller brings its own cholmod_common.
 */
#include "core.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

static int cmp_u32(const void *a, const void *b)
{
	uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
	return x < y ? -1 : x > y;
}

int mk_check_handles(const meshik_model *m, const uint32_t *v, size_t count, uint32_t **sorted,
                     meshik_error *err)
{
	*sorted = NULL;
	if (count == 0)
		return meshik_fail(err, MESHIK_EHANDLES, "no handles: at least one handle vertex per connected component is needed");
	if (!v)
		return meshik_fail(err, MESHIK_EINVAL, "NULL handle vertices");
	for (size_t i = 0; i < count; i++)
		if (v[i] >= m->nv)
			return meshik_fail(err, MESHIK_EHANDLES, "handle %zu: vertex %u is out of range (model has %zu vertices)",
			                   i, v[i], m->nv);
	uint32_t *s = malloc(count * sizeof *s);
	unsigned char *seen = m->ncomp ? calloc(m->ncomp, 1) : NULL;
	if (!s || (m->ncomp && !seen)) {
		free(s); free(seen);
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory");
	}
	memcpy(s, v, count * sizeof *s);
	qsort(s, count, sizeof *s, cmp_u32);
	for (size_t i = 1; i < count; i++)
		if (s[i] == s[i - 1]) {
			uint32_t dup = s[i];
			free(s); free(seen);
			return meshik_fail(err, MESHIK_EHANDLES, "vertex %u is given twice as a handle", dup);
		}
	size_t covered = 0;
	for (size_t i = 0; i < count; i++) {
		uint32_t c = m->comp[s[i]];
		if (c != UINT32_MAX && !seen[c]) { seen[c] = 1; covered++; }
	}
	if (covered < m->ncomp) {
		size_t missing = 0;
		while (seen[missing]) missing++;
		size_t example = 0;
		while (m->comp[example] != missing) example++;
		free(s); free(seen);
		return meshik_fail(err, MESHIK_EHANDLES,
		                   "%zu of %zu connected components have no handle (e.g. the one containing vertex %zu); "
		                   "each component needs at least one", m->ncomp - covered, m->ncomp, example);
	}
	free(seen);
	*sorted = s;
	return MESHIK_OK;
}

/* fixed[i] = 1 for unknowns whose rows are identity in the factored matrix. */
static unsigned char *fixed_flags(const meshik_model *m, const uint32_t *h, size_t nh, int hard)
{
	unsigned char *fixed = calloc(m->nv, 1);
	if (!fixed) return NULL;
	for (size_t v = 0; v < m->nv; v++)
		if (m->comp[v] == UINT32_MAX) fixed[v] = 1;
	if (hard)
		for (size_t i = 0; i < nh; i++) fixed[h[i]] = 1;
	return fixed;
}

static void factor_fill_info(meshik_factor *f)
{
	cholmod_factor *L = f->L;
	meshik_factor_info *in = &f->info;
	in->handle_count = f->nh;
	in->soft_weight = f->soft_weight;
	in->unknowns = L->n;
	in->supernodal = L->is_super;
	if (L->is_super) {
		in->factor_nonzeros = L->xsize;
		in->memory_bytes = L->xsize * sizeof(double) + (L->ssize + 2 * L->nsuper + L->n) * sizeof(int);
	} else {
		size_t nz = 0;
		const int *cnt = L->nz;
		for (size_t j = 0; j < L->n; j++) nz += (size_t)cnt[j];
		in->factor_nonzeros = nz;
		in->memory_bytes = L->nzmax * (sizeof(double) + sizeof(int)) + 6 * L->n * sizeof(int);
	}
	in->memory_bytes += sizeof *f + f->nh * sizeof(uint32_t) + L->n * sizeof(int);
}

static int factor_pinv(meshik_factor *f)
{
	f->pinv = malloc(f->L->n * sizeof(int));
	if (!f->pinv) return -1;
	const int *perm = f->L->Perm;
	for (size_t k = 0; k < f->L->n; k++) f->pinv[perm[k]] = (int)k;
	return 0;
}

static void factor_free(meshik_factor *f)
{
	if (!f) return;
	cholmod_common c;
	mk_cholmod_start(&c);
	cholmod_free_factor(&f->L, &c);
	cholmod_finish(&c);
	meshik_model_release(f->model);
	free(f->handles);
	free(f->pinv);
	free(f);
}

/*
 * The numeric factorization, and the kind of factor kept: simplicial LDL'.
 * A drag solves far more often than it factors, and CHOLMOD's Modify
 * module needs a simplicial LDL' factor anyway. Measured on this vertex-only
 * system (DESIGN.md): simplicial factors faster here too (the supernodes
 * of a surface mesh's matrix are small), and a 3-column solve on it is
 * 1.7x (horse) to 1.5x (elephant) faster than on a supernodal factor
 * converted to simplicial, whose relaxed supernodes leave 30-60% explicit
 * zeros in L. Leaves room to grow: a rowadd extends the columns on its
 * elimination-tree path, and growing L itself means copying all of it.
 * 1 on success.
 */
static int factor_numeric(cholmod_sparse *A, meshik_factor *f, cholmod_common *c)
{
	c->supernodal = CHOLMOD_SIMPLICIAL;
	f->L = cholmod_copy_factor(f->model->Lsym, c); /* the model's analysis: A has M's pattern */
	if (!f->L || !cholmod_factorize(A, f->L, c) || c->status == CHOLMOD_NOT_POSDEF || f->L->minor < f->L->n)
		return 0;
	if (f->L->is_super && !cholmod_change_factor(CHOLMOD_REAL, 0, 0, 0, 1, f->L, c))
		return 0;
	return cholmod_reallocate_factor(f->L->nzmax + f->L->nzmax / 8 + 4 * f->L->n, f->L, c);
}

meshik_factor *meshik_factor_create(meshik_model *m, const uint32_t *vertices, size_t count, double soft_weight,
                                    meshik_error *err)
{
	double t0 = mk_now_ms();
	if (!m) { meshik_fail(err, MESHIK_EINVAL, "meshik_factor_create: NULL model"); return NULL; }
	if (!(soft_weight >= 0) || !isfinite(soft_weight)) {
		meshik_fail(err, MESHIK_EINVAL, "soft weight must be finite and >= 0");
		return NULL;
	}
	uint32_t *sorted;
	if (mk_check_handles(m, vertices, count, &sorted, err) != MESHIK_OK)
		return NULL;
	int hard = soft_weight == 0;
	meshik_factor *f = calloc(1, sizeof *f);
	unsigned char *fixed = fixed_flags(m, sorted, count, hard);
	cholmod_common c;
	mk_cholmod_start(&c);
	cholmod_sparse *A = f && fixed ? cholmod_copy_sparse(m->M, &c) : NULL;
	if (!A) {
		free(sorted); free(fixed); free(f);
		cholmod_finish(&c);
		meshik_fail(err, MESHIK_ENOMEM, "out of memory for the factorization");
		return NULL;
	}
	atomic_init(&f->refcount, 1);
	f->model = meshik_model_retain(m);
	f->handles = sorted;
	f->nh = count;
	f->soft_weight = soft_weight;
	const int *Ap = A->p, *Ai = A->i;
	double *Ax = A->x;
	for (size_t j = 0; j < m->nv; j++)
		for (int p = Ap[j]; p < Ap[j + 1]; p++) {
			size_t i = (size_t)Ai[p];
			if (fixed[i] || fixed[j]) Ax[p] = i == j ? 1.0 : 0.0;
			else if (!hard && i == j && j < m->nv && bsearch(&(uint32_t){(uint32_t)j}, sorted, count, sizeof(uint32_t), cmp_u32))
				Ax[p] += soft_weight;
		}
	free(fixed);
	int ok = factor_numeric(A, f, &c);
	cholmod_free_sparse(&A, &c);
	if (!ok) {
		int nomem = c.status == CHOLMOD_OUT_OF_MEMORY;
		cholmod_finish(&c);
		factor_free(f);
		meshik_fail(err, nomem ? MESHIK_ENOMEM : MESHIK_ENUMERIC,
		            nomem ? "out of memory in the factorization" : "the system is not positive definite");
		return NULL;
	}
	cholmod_finish(&c);
	if (factor_pinv(f) != 0) {
		factor_free(f);
		meshik_fail(err, MESHIK_ENOMEM, "out of memory");
		return NULL;
	}
	f->info.origin = MESHIK_FACTOR_FULL;
	factor_fill_info(f);
	f->info.build_ms = mk_now_ms() - t0;
	meshik_ok(err);
	return f;
}

/* The column h of the matrix to factor, in L's permuted order, sorted:
 * M(:, h) without entries in fixed rows (those rows are identity). */
static cholmod_sparse *column_for_rowadd(const meshik_factor *f, const unsigned char *fixed, size_t h,
                                         cholmod_common *c)
{
	const cholmod_sparse *Mf = f->model->Mfull;
	const int *Mp = Mf->p, *Mi = Mf->i;
	const double *Mx = Mf->x;
	size_t cnt = 0;
	for (int p = Mp[h]; p < Mp[h + 1]; p++)
		if (!fixed[Mi[p]] || (size_t)Mi[p] == h) cnt++;
	cholmod_triplet *T = cholmod_allocate_triplet(Mf->nrow, 1, cnt, 0, CHOLMOD_REAL, c);
	if (!T) return NULL;
	int *ti = T->i, *tj = T->j;
	double *tx = T->x;
	size_t k = 0;
	for (int p = Mp[h]; p < Mp[h + 1]; p++) {
		size_t i = (size_t)Mi[p];
		if (fixed[i] && i != h) continue;
		ti[k] = f->pinv[i];
		tj[k] = 0;
		tx[k] = Mx[p];
		k++;
	}
	T->nnz = k;
	cholmod_sparse *R = cholmod_triplet_to_sparse(T, k, c); /* sorted, packed */
	cholmod_free_triplet(&T, c);
	return R;
}

/*
 * Turns f (its L, handles, counts) into the factor for the sorted handle
 * set `sorted` (count entries, ownership taken): rowdel/rowadd for hard
 * handles, update/downdate for soft ones. On failure f->L is unusable.
 */
static int factor_apply(meshik_factor *f, uint32_t *sorted, size_t count, cholmod_common *c, meshik_error *err)
{
	meshik_model *m = f->model;
	int hard = f->soft_weight == 0;
	/* the symmetric difference of the two sorted sets */
	size_t na = 0, nr = 0;
	uint32_t *added = malloc((count + f->nh + 1) * sizeof(uint32_t));
	uint32_t *removed = added ? added + count : NULL;
	int fail = !added;
	for (size_t i = 0, k = 0; !fail && (i < count || k < f->nh);) {
		if (k >= f->nh || (i < count && sorted[i] < f->handles[k])) added[na++] = sorted[i++];
		else if (i >= count || f->handles[k] < sorted[i]) removed[nr++] = f->handles[k++];
		else { i++; k++; }
	}
	if (!fail && hard) {
		for (size_t i = 0; i < na && !fail; i++)
			fail = !cholmod_rowdel((size_t)f->pinv[added[i]], NULL, f->L, c);
		unsigned char *fixed = fail ? NULL : fixed_flags(m, sorted, count, 1);
		fail = fail || !fixed;
		for (size_t i = 0; i < nr && !fail; i++) {
			cholmod_sparse *R = column_for_rowadd(f, fixed, removed[i], c);
			fail = !R || !cholmod_rowadd((size_t)f->pinv[removed[i]], R, f->L, c);
			cholmod_free_sparse(&R, c);
		}
		free(fixed);
	} else if (!fail) {
		double s = sqrt(f->soft_weight);
		for (int pass = 0; pass < 2 && !fail; pass++) {
			uint32_t *set = pass == 0 ? added : removed;
			size_t cnt = pass == 0 ? na : nr;
			if (!cnt) continue;
			/* one column per handle: s e_h, in permuted order */
			cholmod_sparse *C = cholmod_allocate_sparse(m->nv, cnt, cnt, 1, 1, 0, CHOLMOD_REAL, c);
			fail = !C;
			if (C) {
				int *Cp = C->p, *Ci = C->i;
				double *Cx = C->x;
				for (size_t k = 0; k < cnt; k++) {
					Cp[k] = (int)k;
					Ci[k] = f->pinv[set[k]];
					Cx[k] = s;
				}
				Cp[cnt] = (int)cnt;
				fail = !cholmod_updown(pass == 0, C, f->L, c);
				cholmod_free_sparse(&C, c);
			}
		}
	}
	free(added);
	free(f->handles);
	f->handles = sorted;
	f->nh = count;
	if (fail || c->status < 0 || f->L->minor < f->L->n)
		return meshik_fail(err, c->status == CHOLMOD_OUT_OF_MEMORY ? MESHIK_ENOMEM : MESHIK_ENUMERIC,
		                   "CHOLMOD could not modify the factorization (status %d)", c->status);
	f->info.origin = MESHIK_FACTOR_MODIFIED;
	f->info.rows_added = nr;
	f->info.rows_deleted = na;
	factor_fill_info(f);
	return MESHIK_OK;
}

meshik_factor *meshik_factor_modify(const meshik_factor *base, const uint32_t *vertices, size_t count,
                                    meshik_error *err)
{
	double t0 = mk_now_ms();
	if (!base) { meshik_fail(err, MESHIK_EINVAL, "meshik_factor_modify: NULL base"); return NULL; }
	meshik_model *m = base->model;
	uint32_t *sorted;
	if (mk_check_handles(m, vertices, count, &sorted, err) != MESHIK_OK)
		return NULL;
	meshik_factor *f = calloc(1, sizeof *f);
	cholmod_common c;
	mk_cholmod_start(&c);
	if (f) f->L = cholmod_copy_factor(base->L, &c);
	if (f) f->pinv = malloc(m->nv * sizeof(int));
	if (f) f->handles = malloc((base->nh ? base->nh : 1) * sizeof(uint32_t));
	if (!f || !f->L || !f->pinv || !f->handles) {
		if (f) { cholmod_free_factor(&f->L, &c); free(f->pinv); free(f->handles); }
		free(f); free(sorted);
		cholmod_finish(&c);
		meshik_fail(err, MESHIK_ENOMEM, "out of memory copying the factor");
		return NULL;
	}
	memcpy(f->pinv, base->pinv, m->nv * sizeof(int));
	memcpy(f->handles, base->handles, base->nh * sizeof(uint32_t));
	atomic_init(&f->refcount, 1);
	f->model = meshik_model_retain(m);
	f->nh = base->nh;
	f->soft_weight = base->soft_weight;
	f->info = base->info;
	int rc = factor_apply(f, sorted, count, &c, err);
	cholmod_finish(&c);
	if (rc != MESHIK_OK) {
		factor_free(f);
		return NULL;
	}
	f->info.build_ms = mk_now_ms() - t0;
	meshik_ok(err);
	return f;
}

int mk_factor_modify_in_place(meshik_factor *f, const uint32_t *vertices, size_t count, meshik_error *err)
{
	double t0 = mk_now_ms();
	if (atomic_load(&f->refcount) != 1)
		return meshik_fail(err, MESHIK_EINVAL, "a shared factor cannot be modified in place");
	uint32_t *sorted;
	int rc = mk_check_handles(f->model, vertices, count, &sorted, err);
	if (rc != MESHIK_OK) return rc;
	cholmod_common c;
	mk_cholmod_start(&c);
	rc = factor_apply(f, sorted, count, &c, err);
	cholmod_finish(&c);
	f->info.build_ms = mk_now_ms() - t0;
	return rc;
}

meshik_factor *meshik_factor_retain(meshik_factor *f)
{
	if (f) atomic_fetch_add(&f->refcount, 1);
	return f;
}

void meshik_factor_release(meshik_factor *f)
{
	if (f && atomic_fetch_sub(&f->refcount, 1) == 1)
		factor_free(f);
}

void meshik_factor_get_info(const meshik_factor *f, meshik_factor_info *info)
{
	if (f && info) *info = f->info;
}

const uint32_t *meshik_factor_handles(const meshik_factor *f) { return f ? f->handles : NULL; }
const meshik_model *meshik_factor_model(const meshik_factor *f) { return f ? f->model : NULL; }

int meshik_factor_matches(const meshik_factor *f, const uint32_t *vertices, size_t count)
{
	if (!f || count != f->nh || (count && !vertices)) return 0;
	uint32_t *s = malloc((count ? count : 1) * sizeof *s);
	if (!s) return 0;
	memcpy(s, vertices, count * sizeof *s);
	qsort(s, count, sizeof *s, cmp_u32);
	int same = memcmp(s, f->handles, count * sizeof *s) == 0;
	free(s);
	return same;
}
