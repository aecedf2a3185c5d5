/*
 * skinning.c - building a reduced model: bones, skinning weights and
 * proxies from a model's examples (Der, Sumner, Popovic 2006, with the
 * bone fit of James and Twigg 2005).
 *
 * Steps, all deterministic (a restored session rebuilds the same model):
 *  1. The examples' poses, recovered from the model's features: one sparse
 *     solve per example with one anchor vertex per component (the
 *     features are the examples' exact gradients, so this is the example
 *     up to a translation per component, which the subspace contains).
 *  2. Bones: k-means over the triangles' feature sequences (log R and S of
 *     every example, plus a little of the centroid so that a bone is one
 *     region), on a sample, farthest-point seeded.
 *  3. Transforms and weights, alternated: each bone's affine transform per
 *     example by least squares (first from its triangles' tetrahedra, then
 *     jointly from all vertices given the weights), each vertex's weights
 *     by least squares over the examples among the bones around it,
 *     non-negative, summing to 1, at most 4 (an active set).
 *  4. Proxies: triangles whose vertices have the same influences and whose
 *     features agree across the examples form one proxy, with the averaged
 *     feature data (on a large mesh: one per influence set, then the one
 *     whose features spread most split in two, up to MK_PROXY_BUDGET); K =
 *     sum H^T H, C_g and Q_g are summed over the triangles (reduced.h).
 *  5. The projected solve's operators (reduced.h): the anchored factor,
 *     kept, and per proxy the projection of L^-1 applied to its features.
 * Between 3 and 4, the examples' detail x_e - M q_e, split by parts of the
 * bones, becomes extra columns of the energy's subspace only, and the
 * energy's features are the examples' own, per triangle (reduced.h): the
 * energy then picks w nearer the exact solve's (elephant, 4 examples:
 * 0.0098 -> 0.0064 of the diagonal along drag.py's drag, library).
 */
#include "reduced.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MK_SAMPLE 8192      /* triangles k-means runs on */
#define MK_LLOYD 10         /* its iterations */
#define MK_CANDIDATES 8     /* bones a vertex's weights are fitted over */
#define MK_PROXY_TOL 0.02   /* first RMS feature difference (per example) tried within a proxy */
#define MK_PROXY_SPLIT 64   /* proxies per influence set at most (leader grouping) */
#define MK_PROXY_POWER 6    /* power iterations of a proxy's split */
#define MK_SPATIAL 30.0     /* weight of the centroid in the clustering feature (x sqrt(ne) / diagonal) */
#define MK_REG 1e-8         /* relative regulariser of K towards the identity transforms */

int mk_dense_spd_solve(double *A, size_t n, double *B, size_t nrhs)
{
	if (n == 0) return 0;
	int in = (int)n, ir = (int)nrhs, info = 0;
	dpotrf_("L", &in, A, &in, &info);
	if (info != 0) return -1;
	if (nrhs) dpotrs_("L", &in, &ir, A, &in, B, &in, &info);
	return info == 0 ? 0 : -1;
}

/* phi_v's non-zero entries: cols[4s + k] = 4 b + k, vals = w p~_k. Returns 4 x influences. */
static int vertex_phi(const meshik_reduced *r, const double *ref, size_t v, size_t *cols, double *vals)
{
	int n = 0;
	const double *p = ref + 3 * v;
	for (int s = 0; s < 4; s++) {
		uint32_t b = r->ib[4 * v + s];
		if (b == UINT32_MAX) continue;
		double wv = r->iw[4 * v + s];
		for (int k = 0; k < 4; k++) {
			cols[n] = 4 * (size_t)b + (size_t)k;
			vals[n++] = wv * (k < 3 ? p[k] : 1.0);
		}
	}
	return n;
}

void mk_reduced_pose(const meshik_reduced *r, const double *q, double *pos)
{
	mk_reduced_pose_range(r, q, 0, r->model->nv, pos, NULL);
}

void mk_reduced_pose_range(const meshik_reduced *r, const double *q, size_t v0, size_t v1, double *pos, double *pos2)
{
	const meshik_model *m = r->model;
	for (size_t v = v0; v < v1; v++) {
		const double *p = m->ref + 3 * v;
		double x = 0, y = 0, z = 0;
		for (int s = 0; s < 4; s++) {
			uint32_t b = r->ib[4 * v + s];
			if (b == UINT32_MAX) continue;
			double wv = r->iw[4 * v + s];
			const double *a = q + 4 * (size_t)b, *bb = a + r->nq, *c = bb + r->nq;
			x += wv * (a[0] * p[0] + a[1] * p[1] + a[2] * p[2] + a[3]);
			y += wv * (bb[0] * p[0] + bb[1] * p[1] + bb[2] * p[2] + bb[3]);
			z += wv * (c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3]);
		}
		pos[3 * v] = x; pos[3 * v + 1] = y; pos[3 * v + 2] = z;
		if (pos2) { pos2[3 * v] = x; pos2[3 * v + 1] = y; pos2[3 * v + 2] = z; }
	}
}

/* A[c][a]: triangle j's condensed gradient row c on corner a (features.c). */
static void corner_rows(const mk_tri_op *op, double A[3][3])
{
	for (int c = 0; c < 3; c++) {
		A[c][1] = op->g[2 * c];
		A[c][2] = op->g[2 * c + 1];
		A[c][0] = -(A[c][1] + A[c][2]);
	}
}

/* Step 1: X (ne blocks of 3 nv) = the examples' poses. */
static int example_poses(meshik_model *m, double *X, meshik_error *err)
{
	const size_t nv = m->nv, nt = m->nt, ne = m->ne, F = 9 * nt;
	uint32_t *anchor = malloc((m->ncomp ? m->ncomp : 1) * sizeof *anchor);
	unsigned char *fixed = calloc(nv, 1);
	if (!anchor || !fixed) { free(anchor); free(fixed); return meshik_fail(err, MESHIK_ENOMEM, "out of memory"); }
	size_t na = 0;
	for (size_t v = 0; v < nv; v++) {
		uint32_t c = m->comp[v];
		if (c == UINT32_MAX) { fixed[v] = 1; continue; }
		if (c == na) { anchor[na++] = (uint32_t)v; fixed[v] = 1; }
	}
	meshik_factor *f = meshik_factor_create(m, anchor, na, 0, err);
	if (!f) { free(anchor); free(fixed); return err ? err->code : MESHIK_ENUMERIC; }
	cholmod_common c;
	mk_cholmod_start(&c);
	cholmod_dense *B = cholmod_zeros(nv, 3 * ne, CHOLMOD_REAL, &c), *S = NULL;
	int rc = MESHIK_OK;
	if (!B) { rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory"); goto done; }
	double *bx = B->x;
	for (size_t e = 0; e < ne; e++)
		for (size_t j = 0; j < nt; j++) {
			const uint32_t *t = m->tri + 3 * j;
			double A[3][3], fe[9];
			corner_rows(&m->op[j], A);
			for (int q = 0; q < 9; q++) fe[q] = m->mean[9 * j + q] + m->dfeat[e * F + 9 * j + q];
			for (int r = 0; r < 3; r++)
				for (int a = 0; a < 3; a++)
					bx[(3 * e + r) * nv + t[a]] +=
						A[0][a] * fe[3 * r] + A[1][a] * fe[3 * r + 1] + A[2][a] * fe[3 * r + 2];
		}
	const cholmod_sparse *M = m->Mfull;
	const int *Mp = M->p, *Mi = M->i;
	const double *Mx = M->x;
	for (size_t k = 0; k < na; k++) {
		uint32_t h = anchor[k];
		for (int q = Mp[h]; q < Mp[h + 1]; q++)
			for (size_t col = 0; col < 3 * ne; col++)
				bx[col * nv + (size_t)Mi[q]] -= Mx[q] * m->ref[3 * h + col % 3];
	}
	for (size_t v = 0; v < nv; v++)
		if (fixed[v])
			for (size_t col = 0; col < 3 * ne; col++) bx[col * nv + v] = 0;
	S = cholmod_solve(CHOLMOD_A, f->L, B, &c);
	if (!S) { rc = meshik_fail(err, MESHIK_ENUMERIC, "recovering the examples' poses failed"); goto done; }
	const double *sx = S->x;
	for (size_t e = 0; e < ne; e++)
		for (size_t v = 0; v < nv; v++)
			for (int r = 0; r < 3; r++)
				X[e * 3 * nv + 3 * v + r] = fixed[v] ? m->ref[3 * v + r] : sx[(3 * e + r) * nv + v];
done:
	cholmod_free_dense(&B, &c);
	cholmod_free_dense(&S, &c);
	cholmod_finish(&c);
	meshik_factor_release(f);
	free(anchor);
	free(fixed);
	return rc;
}

/* Step 2: triangle j's clustering feature (12 ne + 3 values). */
static void tri_feature(const meshik_model *m, size_t j, double alpha, double *out)
{
	const size_t ne = m->ne;
	for (size_t i = 0; i < ne; i++)
		for (size_t q = 0; q < 12; q++) out[12 * i + q] = m->rs[MK_RS(m, j, i, q)];
	const uint32_t *t = m->tri + 3 * j;
	for (int d = 0; d < 3; d++)
		out[12 * ne + d] = alpha * (m->ref[3 * t[0] + d] + m->ref[3 * t[1] + d] + m->ref[3 * t[2] + d]) / 3.0;
}

static double dist2(const double *a, const double *b, size_t n)
{
	double s = 0;
	for (size_t k = 0; k < n; k++) { double d = a[k] - b[k]; s += d * d; }
	return s;
}

static size_t nearest(const double *x, const double *C, size_t nc, size_t D, double *best_d)
{
	size_t best = 0;
	double bd = INFINITY;
	for (size_t k = 0; k < nc; k++) {
		double d = dist2(x, C + k * D, D);
		if (d < bd) { bd = d; best = k; }
	}
	if (best_d) *best_d = bd;
	return best;
}

/* Means of the clusters (C, nc x D) and their squared errors (sse) from asg. */
static void cluster_means(const double *Fs, size_t ns, size_t D, const size_t *asg, size_t nc, double *C,
                          size_t *cnt, double *sse)
{
	memset(C, 0, nc * D * sizeof(double));
	memset(cnt, 0, nc * sizeof(size_t));
	for (size_t s = 0; s < ns; s++) {
		cnt[asg[s]]++;
		for (size_t q = 0; q < D; q++) C[asg[s] * D + q] += Fs[s * D + q];
	}
	for (size_t k = 0; k < nc; k++)
		for (size_t q = 0; q < D; q++) C[k * D + q] /= (double)(cnt[k] ? cnt[k] : 1);
	memset(sse, 0, nc * sizeof(double));
	for (size_t s = 0; s < ns; s++) sse[asg[s]] += dist2(Fs + s * D, C + asg[s] * D, D);
}

/* Splits cluster c in two by the hyperplane through its mean normal to its
 * principal direction (power iteration): a split follows the bulk of the
 * cluster, not its outliers (farthest-point seeds would pick, say, the
 * stretched triangles at a joint). The new half gets label nc. */
static int split_cluster(const double *Fs, size_t ns, size_t D, size_t *asg, size_t c, size_t nc, const double *mu,
                         double *u, double *tmp)
{
	/* start: the direction to the member farthest from the mean */
	double fd = -1;
	for (size_t s = 0; s < ns; s++)
		if (asg[s] == c) {
			double d = dist2(Fs + s * D, mu, D);
			if (d > fd) { fd = d; for (size_t q = 0; q < D; q++) u[q] = Fs[s * D + q] - mu[q]; }
		}
	for (int it = 0; it < 20; it++) {
		memset(tmp, 0, D * sizeof(double));
		for (size_t s = 0; s < ns; s++) {
			if (asg[s] != c) continue;
			double pr = 0;
			for (size_t q = 0; q < D; q++) pr += (Fs[s * D + q] - mu[q]) * u[q];
			for (size_t q = 0; q < D; q++) tmp[q] += pr * (Fs[s * D + q] - mu[q]);
		}
		double nn = 0;
		for (size_t q = 0; q < D; q++) nn += tmp[q] * tmp[q];
		nn = sqrt(nn);
		if (!(nn > 0)) return -1;
		for (size_t q = 0; q < D; q++) u[q] = tmp[q] / nn;
	}
	size_t moved = 0, stay = 0;
	for (size_t s = 0; s < ns; s++) {
		if (asg[s] != c) continue;
		double pr = 0;
		for (size_t q = 0; q < D; q++) pr += (Fs[s * D + q] - mu[q]) * u[q];
		if (pr > 0) { asg[s] = nc; moved++; } else stay++;
	}
	if (!moved || !stay) {
		for (size_t s = 0; s < ns; s++) if (asg[s] == nc) asg[s] = c;
		return -1;
	}
	return 0;
}

/* Bisecting k-means on a sample (always the cluster of the largest squared
 * error), then Lloyd iterations; labels every triangle. Returns the number
 * of clusters (< nb when the examples move in fewer distinct ways). */
static size_t cluster_triangles(const meshik_model *m, size_t nb, uint32_t *label, int *fail)
{
	const size_t nt = m->nt, D = 12 * m->ne + 3;
	const size_t ns = nt < MK_SAMPLE ? nt : MK_SAMPLE;
	double alpha = MK_SPATIAL * sqrt((double)m->ne) / (m->diag > 0 ? m->diag : 1.0);
	double *Fs = malloc(ns * D * sizeof(double)), *C = calloc(nb * D, sizeof(double));
	double *sse = calloc(nb, sizeof(double)), *u = malloc(D * sizeof(double)), *tmp = malloc(D * sizeof(double));
	size_t *cnt = calloc(nb, sizeof(size_t)), *asg = calloc(ns, sizeof(size_t));
	unsigned char *stuck = calloc(nb, 1);
	double *x = malloc(D * sizeof(double));
	size_t nc = 1;
	if (!Fs || !C || !sse || !u || !tmp || !cnt || !asg || !stuck || !x) { *fail = 1; goto done; }
	for (size_t s = 0; s < ns; s++) tri_feature(m, s * nt / ns, alpha, Fs + s * D);
	cluster_means(Fs, ns, D, asg, nc, C, cnt, sse);
	while (nc < nb) {
		size_t c = nb;
		for (size_t k = 0; k < nc; k++)
			if (!stuck[k] && sse[k] > 1e-20 && (c == nb || sse[k] > sse[c])) c = k;
		if (c == nb) break;
		if (split_cluster(Fs, ns, D, asg, c, nc, C + c * D, u, tmp) != 0) { stuck[c] = 1; continue; }
		nc++;
		/* a few 2-means rounds between the halves */
		for (int it = 0; it < 3; it++) {
			cluster_means(Fs, ns, D, asg, nc, C, cnt, sse);
			for (size_t s = 0; s < ns; s++)
				if (asg[s] == c || asg[s] == nc - 1)
					asg[s] = dist2(Fs + s * D, C + c * D, D) <= dist2(Fs + s * D, C + (nc - 1) * D, D) ? c : nc - 1;
		}
		cluster_means(Fs, ns, D, asg, nc, C, cnt, sse);
	}
	for (int it = 0; it < MK_LLOYD; it++) {
		for (size_t s = 0; s < ns; s++) asg[s] = nearest(Fs + s * D, C, nc, D, NULL);
		cluster_means(Fs, ns, D, asg, nc, C, cnt, sse);
	}
	for (size_t j = 0; j < nt; j++) {
		tri_feature(m, j, alpha, x);
		label[j] = (uint32_t)nearest(x, C, nc, D, NULL);
	}
done:
	free(Fs); free(C); free(sse); free(u); free(tmp); free(cnt); free(asg); free(stuck); free(x);
	return nc;
}

/* Vertex -> triangles (CSR). */
static int vertex_triangles(const meshik_model *m, size_t **off_out, uint32_t **tri_out)
{
	size_t *off = calloc(m->nv + 1, sizeof *off);
	uint32_t *vt = malloc(3 * m->nt * sizeof *vt);
	if (!off || !vt) { free(off); free(vt); return -1; }
	for (size_t k = 0; k < 3 * m->nt; k++) off[m->tri[k] + 1]++;
	for (size_t v = 0; v < m->nv; v++) off[v + 1] += off[v];
	size_t *fill = malloc(m->nv * sizeof *fill);
	if (!fill) { free(off); free(vt); return -1; }
	memcpy(fill, off, m->nv * sizeof *fill);
	for (size_t k = 0; k < 3 * m->nt; k++) vt[fill[m->tri[k]]++] = (uint32_t)(k / 3);
	free(fill);
	*off_out = off; *tri_out = vt;
	return 0;
}

/* 1 if every triangle around triangle j's corners is in j's bone: the
 * triangles away from a bone's border, which move with it alone. */
static int core_triangle(const meshik_model *m, const size_t *voff, const uint32_t *vtri, const uint32_t *label,
                         size_t j)
{
	for (int a = 0; a < 3; a++) {
		uint32_t v = m->tri[3 * j + a];
		for (size_t k = voff[v]; k < voff[v + 1]; k++)
			if (label[vtri[k]] != label[j]) return 0;
	}
	return 1;
}

/* Step 3a: each bone's transforms from its core triangles' tetrahedra (all
 * its triangles when it has fewer than two core ones; the fourth vertex
 * makes even a single flat triangle's fit well posed). */
static int fit_bones_from_triangles(meshik_reduced *r, const double *X, const uint32_t *label, const size_t *voff,
                                    const uint32_t *vtri)
{
	const meshik_model *m = r->model;
	const size_t nb = r->nb, nq = r->nq, ne = m->ne, nv = m->nv;
	double *G = calloc(16 * nb, sizeof(double)), *R = calloc(12 * ne * nb, sizeof(double));
	size_t *ncore = calloc(nb, sizeof(size_t));
	unsigned char *core = malloc(m->nt);
	if (!G || !R || !ncore || !core) { free(G); free(R); free(ncore); free(core); return -1; }
	for (size_t j = 0; j < m->nt; j++) {
		core[j] = (unsigned char)core_triangle(m, voff, vtri, label, j);
		ncore[label[j]] += core[j];
	}
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		size_t b = label[j];
		if (!core[j] && ncore[b] >= 2) continue;
		double E[9], pts[4][4];
		mk_tet_edges(m->ref, t, E);
		for (int a = 0; a < 3; a++) {
			for (int d = 0; d < 3; d++) pts[a][d] = m->ref[3 * t[a] + d];
			pts[a][3] = 1;
		}
		for (int d = 0; d < 3; d++) pts[3][d] = pts[0][d] + E[3 * d + 2];
		pts[3][3] = 1;
		double *g = G + 16 * b, *rb = R + 12 * ne * b;
		for (int a = 0; a < 4; a++)
			for (int k = 0; k < 4; k++)
				for (int l = 0; l < 4; l++) g[4 * k + l] += pts[a][k] * pts[a][l];
		for (size_t e = 0; e < ne; e++) {
			const double *xe = X + e * 3 * nv;
			double Ee[9], tgt[4][3];
			int ok = mk_tet_edges(xe, t, Ee) == 0;
			for (int a = 0; a < 3; a++)
				for (int d = 0; d < 3; d++) tgt[a][d] = xe[3 * t[a] + d];
			for (int d = 0; d < 3; d++) tgt[3][d] = tgt[0][d] + (ok ? Ee[3 * d + 2] : 0);
			/* R column-major 4 x 3ne: entry (k, 3e + d) */
			for (int a = 0; a < 4; a++)
				for (int k = 0; k < 4; k++)
					for (int d = 0; d < 3; d++) rb[(3 * e + d) * 4 + k] += pts[a][k] * tgt[a][d];
		}
	}
	for (size_t b = 0; b < nb; b++) {
		double *g = G + 16 * b, *rb = R + 12 * ne * b;
		double tr = g[0] + g[5] + g[10] + g[15];
		for (int k = 0; k < 4; k++) g[5 * k] += 1e-12 * tr + 1e-300;
		if (tr == 0 || mk_dense_spd_solve(g, 4, rb, 3 * ne) != 0) {
			/* no triangle: the identity */
			memset(rb, 0, 12 * ne * sizeof(double));
			for (size_t e = 0; e < ne; e++)
				for (int d = 0; d < 3; d++) rb[(3 * e + d) * 4 + d] = 1;
		}
		for (size_t e = 0; e < ne; e++)
			for (int d = 0; d < 3; d++)
				for (int k = 0; k < 4; k++) r->qfit[(3 * e + d) * nq + 4 * b + k] = rb[(3 * e + d) * 4 + k];
	}
	free(G); free(R); free(ncore); free(core);
	return 0;
}

/* Least squares over the active set `set` (n bones), sum of weights 1:
 * w = u + v (1 - 1.u) / (1.v) with u = G^-1 Y^T t, v = G^-1 1. */
static int constrained_weights(const double *Y, const double *t, size_t rows, const size_t *set, size_t n,
                               double *w)
{
	double G[MK_CANDIDATES * MK_CANDIDATES], rhs[2 * MK_CANDIDATES];
	double tr = 0;
	for (size_t a = 0; a < n; a++) {
		const double *ya = Y + set[a] * rows;
		for (size_t b = 0; b < n; b++) {
			const double *yb = Y + set[b] * rows;
			double s = 0;
			for (size_t k = 0; k < rows; k++) s += ya[k] * yb[k];
			G[a + n * b] = s;
		}
		double s = 0;
		for (size_t k = 0; k < rows; k++) s += ya[k] * t[k];
		rhs[a] = s;
		rhs[n + a] = 1;
		tr += G[a + n * a];
	}
	for (size_t a = 0; a < n; a++) G[a + n * a] += 1e-14 * tr / (double)n + 1e-300;
	if (mk_dense_spd_solve(G, n, rhs, 2) != 0) return -1;
	double su = 0, sv = 0;
	for (size_t a = 0; a < n; a++) { su += rhs[a]; sv += rhs[n + a]; }
	for (size_t a = 0; a < n; a++) w[a] = rhs[a] + rhs[n + a] * (1 - su) / sv;
	return 0;
}

/* Step 3b: the weights of vertex v among the bones of the triangles around
 * it and its neighbours. Y: scratch of 32 * 3 ne. */
static void fit_vertex_weights(meshik_reduced *r, const double *X, const size_t *voff, const uint32_t *vtri,
                               const uint32_t *label, size_t v, double *Y, double *t)
{
	const meshik_model *m = r->model;
	const size_t ne = m->ne, nq = r->nq, rows = 3 * ne, nv = m->nv;
	uint32_t cand[32];
	size_t nc = 0;
	for (size_t a = voff[v]; a < voff[v + 1] && nc < 32; a++) {
		const uint32_t *tv = m->tri + 3 * (size_t)vtri[a];
		for (int k = 0; k < 3; k++)
			for (size_t b = voff[tv[k]]; b < voff[tv[k] + 1]; b++) {
				uint32_t bone = label[vtri[b]];
				size_t q = 0;
				while (q < nc && cand[q] != bone) q++;
				if (q == nc && nc < 32) cand[nc++] = bone;
			}
	}
	for (int s = 0; s < 4; s++) { r->ib[4 * v + s] = UINT32_MAX; r->iw[4 * v + s] = 0; }
	if (nc == 0) { r->ib[4 * v] = 0; r->iw[4 * v] = 1; return; }
	const double *p = m->ref + 3 * v;
	double errs[32];
	for (size_t e = 0; e < ne; e++)
		for (int d = 0; d < 3; d++) t[3 * e + d] = X[e * 3 * nv + 3 * v + d];
	for (size_t c = 0; c < nc; c++) {
		double s = 0;
		for (size_t row = 0; row < rows; row++) {
			const double *q = r->qfit + row * nq + 4 * (size_t)cand[c];
			double y = q[0] * p[0] + q[1] * p[1] + q[2] * p[2] + q[3];
			Y[c * rows + row] = y;
			s += (y - t[row]) * (y - t[row]);
		}
		errs[c] = s;
	}
	/* the MK_CANDIDATES best alone, as the starting active set */
	size_t set[MK_CANDIDATES], n = 0;
	unsigned char taken[32] = {0};
	while (n < MK_CANDIDATES && n < nc) {
		size_t best = 0;
		double bd = INFINITY;
		for (size_t c = 0; c < nc; c++)
			if (!taken[c] && errs[c] < bd) { bd = errs[c]; best = c; }
		taken[best] = 1;
		set[n++] = best;
	}
	double w[MK_CANDIDATES];
	size_t keep_best = set[0];
	for (;;) {
		if (constrained_weights(Y, t, rows, set, n, w) != 0) { n = 1; w[0] = 1; set[0] = keep_best; break; }
		size_t worst = 0;
		for (size_t a = 1; a < n; a++)
			if (w[a] < w[worst]) worst = a;
		if (n > 1 && (w[worst] < 0 || n > 4)) {
			set[worst] = set[--n];
			continue;
		}
		break;
	}
	double sum = 0;
	for (size_t a = 0; a < n; a++) { if (w[a] < 0) w[a] = 0; sum += w[a]; }
	for (size_t a = 0; a < n; a++) {
		r->ib[4 * v + a] = cand[set[a]];
		r->iw[4 * v + a] = sum > 0 ? w[a] / sum : 1.0 / (double)n;
	}
}

/* Step 3c: all transforms from all vertices given the weights:
 * (Phi^T Phi + ridge) q_e,r = Phi^T x_e,r, the ridge pulling to the last fit. */
static int refit_transforms(meshik_reduced *r, const double *X)
{
	const meshik_model *m = r->model;
	const size_t nq = r->nq, ne = m->ne, nv = m->nv, cols = 3 * ne;
	double *G = calloc(nq * nq, sizeof(double)), *B = calloc(nq * cols, sizeof(double));
	if (!G || !B) { free(G); free(B); return -1; }
	size_t ci[16];
	double cv[16];
	for (size_t v = 0; v < nv; v++) {
		if (m->comp[v] == UINT32_MAX) continue;
		int n = vertex_phi(r, m->ref, v, ci, cv);
		for (int a = 0; a < n; a++) {
			for (int b = 0; b < n; b++) G[ci[a] * nq + ci[b]] += cv[a] * cv[b];
			for (size_t col = 0; col < cols; col++)
				B[col * nq + ci[a]] += cv[a] * X[(col / 3) * 3 * nv + 3 * v + col % 3];
		}
	}
	double maxd = 0;
	for (size_t i = 0; i < nq; i++) maxd = fmax(maxd, G[i * nq + i]);
	for (size_t i = 0; i < nq; i++) {
		double ridge = 1e-12 * G[i * nq + i] + 1e-14 * maxd + 1e-300;
		G[i * nq + i] += ridge;
		for (size_t col = 0; col < cols; col++) B[col * nq + i] += ridge * r->qfit[col * nq + i];
	}
	int rc = mk_dense_spd_solve(G, nq, B, cols);
	if (rc == 0) memcpy(r->qfit, B, nq * cols * sizeof(double));
	free(G); free(B);
	return rc;
}

/* Drops the bones no vertex uses. */
static void compact_bones(meshik_reduced *r)
{
	const meshik_model *m = r->model;
	const size_t nb = r->nb, ne = m->ne;
	uint32_t *map = malloc(nb * sizeof *map);
	if (!map) return; /* keeping them is correct, only slower */
	for (size_t b = 0; b < nb; b++) map[b] = UINT32_MAX;
	for (size_t k = 0; k < 4 * m->nv; k++)
		if (r->ib[k] != UINT32_MAX && r->iw[k] > 0) map[r->ib[k]] = 0;
	size_t kept = 0;
	for (size_t b = 0; b < nb; b++)
		if (map[b] == 0) map[b] = (uint32_t)kept++;
	for (size_t v = 0; v < m->nv; v++) {
		int n = 0;
		for (int s = 0; s < 4; s++) {
			uint32_t b = r->ib[4 * v + s];
			double wv = r->iw[4 * v + s];
			if (b == UINT32_MAX || !(wv > 0)) continue;
			r->ib[4 * v + n] = map[b];
			r->iw[4 * v + n++] = wv;
		}
		for (int s = n; s < 4; s++) { r->ib[4 * v + s] = UINT32_MAX; r->iw[4 * v + s] = 0; }
	}
	const size_t nq = 4 * kept;
	for (size_t row = 0; row < 3 * ne; row++)
		for (size_t b = 0; b < nb; b++)
			if (map[b] != UINT32_MAX)
				memmove(r->qfit + row * nq + 4 * map[b], r->qfit + row * r->nq + 4 * b, 4 * sizeof(double));
	r->nb = kept;
	r->nq = nq;
	free(map);
}

static void measure_fit(meshik_reduced *r, const double *X)
{
	const meshik_model *m = r->model;
	const size_t nv = m->nv, ne = m->ne;
	double *pos = malloc(3 * nv * sizeof(double));
	if (!pos) return;
	double sum = 0, mx = 0;
	size_t n = 0;
	for (size_t e = 0; e < ne; e++) {
		mk_reduced_pose(r, r->qfit + e * 3 * r->nq, pos);
		for (size_t v = 0; v < nv; v++) {
			if (m->comp[v] == UINT32_MAX) continue;
			double d = sqrt(dist2(pos + 3 * v, X + e * 3 * nv + 3 * v, 3));
			sum += d * d;
			mx = fmax(mx, d);
			n++;
		}
	}
	double diag = m->diag > 0 ? m->diag : 1;
	r->info.fit_error = n ? sqrt(sum / (double)n) / diag : 0;
	r->info.fit_error_max = mx / diag;
	free(pos);
}

/* The examples' detail, x_e - M q_e, as the energy's nd = 3 ne extra
 * columns (reduced.h): dvec[v nd + 3 e + s] is coordinate s of example e's
 * detail at v (0 at unused vertices). */
/* Bones grouped in np parts by their centres (weighted by the skinning
 * weights): k-means, farthest-point seeded. A part's detail columns are
 * the examples' detail times its bones' weights: the energy can then take
 * each example's detail in a region in another amount, as the exact pose's
 * detail does, which a whole-mesh column cannot. */
static int bone_parts(const meshik_reduced *r, size_t np, uint32_t *part)
{
	const meshik_model *m = r->model;
	const size_t nb = r->nb;
	double *c = calloc(3 * nb, sizeof(double)), *wsum = calloc(nb, sizeof(double)), *pc = calloc(3 * np, sizeof(double));
	size_t *cnt = calloc(np, sizeof(size_t));
	if (!c || !wsum || !pc || !cnt) { free(c); free(wsum); free(pc); free(cnt); return -1; }
	for (size_t v = 0; v < m->nv; v++)
		for (int s = 0; s < 4; s++) {
			uint32_t b = r->ib[4 * v + s];
			if (b == UINT32_MAX) continue;
			for (int d = 0; d < 3; d++) c[3 * b + d] += r->iw[4 * v + s] * m->ref[3 * v + d];
			wsum[b] += r->iw[4 * v + s];
		}
	for (size_t b = 0; b < nb; b++) for (int d = 0; d < 3; d++) c[3 * b + d] /= wsum[b] > 0 ? wsum[b] : 1;
	memcpy(pc, c, 3 * sizeof(double));
	for (size_t k = 1; k < np; k++) {
		size_t far = 0; double fd = -1;
		for (size_t b = 0; b < nb; b++) {
			double dm = INFINITY;
			for (size_t q = 0; q < k; q++) dm = fmin(dm, dist2(c + 3 * b, pc + 3 * q, 3));
			if (dm > fd) { fd = dm; far = b; }
		}
		memcpy(pc + 3 * k, c + 3 * far, 3 * sizeof(double));
	}
	for (int it = 0; it < 20; it++) {
		for (size_t b = 0; b < nb; b++) { double d; part[b] = (uint32_t)nearest(c + 3 * b, pc, np, 3, &d); }
		memset(pc, 0, 3 * np * sizeof(double)); memset(cnt, 0, np * sizeof(size_t));
		for (size_t b = 0; b < nb; b++) { for (int d = 0; d < 3; d++) pc[3 * part[b] + d] += c[3 * b + d]; cnt[part[b]]++; }
		for (size_t k = 0; k < np; k++) for (int d = 0; d < 3; d++) pc[3 * k + d] /= cnt[k] ? (double)cnt[k] : 1;
	}
	free(c); free(wsum); free(pc); free(cnt);
	return 0;
}

/* The examples' detail x_e - M q_e (ddet, 3 ne per vertex) and the
 * bones' parts (bpart); nd = 3 ne parts detail columns (reduced.h). */
static int example_detail(meshik_reduced *r, const double *X)
{
	const meshik_model *m = r->model;
	const size_t nv = m->nv, ne = m->ne;
	size_t parts = MK_DETAIL_COLS / (3 * ne);
	parts = parts < MK_DETAIL_PARTS ? parts : MK_DETAIL_PARTS;
	parts = parts < r->nb ? parts : r->nb;
	r->nparts = ne <= MK_DETAIL_MAX_EXAMPLES && MK_DETAIL_PARTS > 0 ? (parts ? parts : 1) : 0;
	r->nd = 3 * ne * r->nparts;
	r->nqe = r->nq + r->nd;
	if (!r->nd) return 0;
	double *pos = malloc(3 * nv * sizeof(double));
	r->bpart = calloc(r->nb, sizeof(uint32_t));
	r->ddet = calloc(3 * ne * nv, sizeof(double));
	if (!pos || !r->bpart || !r->ddet) { free(pos); return -1; }
	if (r->nparts > 1 && bone_parts(r, r->nparts, r->bpart) != 0) { free(pos); return -1; }
	for (size_t e = 0; e < ne; e++) {
		mk_reduced_pose(r, r->qfit + e * 3 * r->nq, pos);
		for (size_t v = 0; v < nv; v++)
			for (int c = 0; c < 3 && m->comp[v] != UINT32_MAX; c++)
				r->ddet[3 * ne * v + 3 * e + (size_t)c] = X[e * 3 * nv + 3 * v + (size_t)c] - pos[3 * v + (size_t)c];
	}
	free(pos);
	return 0;
}

/* Step 4. A triangle's influence set: the sorted bones of its vertices. */
typedef struct tri_key {
	uint32_t b[12];
	uint32_t tri;
} tri_key;

static int cmp_key(const void *pa, const void *pb)
{
	const tri_key *a = pa, *b = pb;
	for (int k = 0; k < 12; k++)
		if (a->b[k] != b->b[k]) return a->b[k] < b->b[k] ? -1 : 1;
	return a->tri < b->tri ? -1 : a->tri > b->tri;
}

static void make_key(const meshik_reduced *r, size_t j, tri_key *key)
{
	const uint32_t *t = r->model->tri + 3 * j;
	int n = 0;
	for (int a = 0; a < 3; a++)
		for (int s = 0; s < 4; s++) {
			uint32_t b = r->ib[4 * t[a] + s];
			if (b == UINT32_MAX) continue;
			int q = 0;
			while (q < n && key->b[q] != b) q++;
			if (q == n) key->b[n++] = b;
		}
	/* insertion sort, then pad */
	for (int i = 1; i < n; i++)
		for (int k = i; k > 0 && key->b[k - 1] > key->b[k]; k--) {
			uint32_t x = key->b[k]; key->b[k] = key->b[k - 1]; key->b[k - 1] = x;
		}
	for (int k = n; k < 12; k++) key->b[k] = UINT32_MAX;
	key->tri = (uint32_t)j;
}

static void tri_rs(const meshik_reduced *r, const double *srs, size_t j, double *out)
{
	memcpy(out, srs + 12 * r->model->ne * j, 12 * r->model->ne * sizeof(double));
}

/* The proxies' feature data come from the examples as the subspace fits
 * them (M q_e), not from the examples themselves, as in Der et al.: then
 * w = e_k, q = q_k has no residual at all, and the energy does not pull
 * the pose towards gradients the subspace cannot make. srs: 12 ne per
 * triangle (log R, S of each fitted example). */
static int subspace_features(const meshik_reduced *r, double *srs)
{
	const meshik_model *m = r->model;
	const size_t ne = m->ne;
	double *pos = malloc(3 * m->nv * sizeof(double));
	if (!pos) return -1;
	for (size_t e = 0; e < ne; e++) {
		mk_reduced_pose(r, r->qfit + e * 3 * r->nq, pos);
		for (size_t j = 0; j < m->nt; j++) {
			double E[9], T[9], R[9], S[9], v[3];
			double *o = srs + 12 * (ne * j + e);
			if (mk_tet_edges(pos, m->tri + 3 * j, E) != 0) {
				for (size_t q = 0; q < 12; q++) o[q] = m->rs[MK_RS(m, j, e, q)];
				continue;
			}
			mk_mat3_mul(E, m->vinv + 9 * j, T);
			meshik_polar(T, R, S);
			meshik_rotation_log(R, v);
			memcpy(o, v, sizeof v);
			memcpy(o + 3, S, sizeof S);
		}
	}
	free(pos);
	return 0;
}

/* One grouping pass over the key-sorted triangles: within an influence
 * set, a triangle joins the first proxy whose first triangle's features
 * are within tol (RMS per example), else starts one (at most `cap` per
 * set; then it joins the nearest). Returns the proxy count. */
static size_t group_pass(meshik_reduced *r, const double *srs, const tri_key *keys, double tol, size_t cap,
                         double *rep, double *x, uint32_t *ptri)
{
	const meshik_model *m = r->model;
	const size_t nt = m->nt, D = 12 * m->ne;
	const double tol2 = tol * tol * (double)m->ne;
	size_t np = 0, slots = 0;
	for (size_t a = 0; a < nt;) {
		size_t b = a + 1;
		while (b < nt && memcmp(keys[b].b, keys[a].b, sizeof keys[a].b) == 0) b++;
		int nk = 0;
		while (nk < 12 && keys[a].b[nk] != UINT32_MAX) nk++;
		size_t first = np, nrep = 0;
		for (size_t k = a; k < b; k++) {
			tri_rs(r, srs, keys[k].tri, x);
			double d = INFINITY;
			size_t near = nrep ? nearest(x, rep, nrep, D, &d) : 0;
			if (!nrep || (d > tol2 && nrep < cap)) {
				memcpy(rep + nrep * D, x, D * sizeof(double));
				near = nrep++;
				r->poff[np++] = slots;
				memcpy(r->pbone + slots, keys[a].b, (size_t)nk * sizeof(uint32_t));
				slots += (size_t)nk;
			}
			ptri[keys[k].tri] = (uint32_t)(first + near);
		}
		a = b;
	}
	r->poff[np] = slots;
	return np;
}

/* The mean (mu, D) of the features of keys[a..b) and their squared
 * distance to it, summed: what sharing one feature costs those triangles'
 * energy (each triangle weighs the same in MeshIK's). */
static double range_sse(const meshik_reduced *r, const double *srs, const tri_key *keys, size_t a, size_t b,
                        double *mu)
{
	const size_t D = 12 * r->model->ne;
	memset(mu, 0, D * sizeof(double));
	for (size_t k = a; k < b; k++) {
		const double *x = srs + D * keys[k].tri;
		for (size_t d = 0; d < D; d++) mu[d] += x[d];
	}
	for (size_t d = 0; d < D; d++) mu[d] /= (double)(b - a);
	double sse = 0;
	for (size_t k = a; k < b; k++) sse += dist2(srs + D * keys[k].tri, mu, D);
	return sse;
}

/* Splits keys[a..b) (one influence set) in two by the hyperplane through
 * their mean normal to their principal direction (power iteration, as the
 * bones' split). Returns where the second part starts. */
static size_t split_range(const meshik_reduced *r, const double *srs, tri_key *keys, size_t a, size_t b,
                          const double *mu, double *dir, double *nd)
{
	const size_t D = 12 * r->model->ne;
	size_t far = a;
	double fd = -1;
	for (size_t k = a; k < b; k++) {
		double d = dist2(srs + D * keys[k].tri, mu, D);
		if (d > fd) { fd = d; far = k; }
	}
	for (size_t d = 0; d < D; d++) dir[d] = srs[D * keys[far].tri + d] - mu[d];
	for (int it = 0; it < MK_PROXY_POWER; it++) {
		memset(nd, 0, D * sizeof(double));
		for (size_t k = a; k < b; k++) {
			const double *x = srs + D * keys[k].tri;
			double t = 0;
			for (size_t d = 0; d < D; d++) t += (x[d] - mu[d]) * dir[d];
			for (size_t d = 0; d < D; d++) nd[d] += t * (x[d] - mu[d]);
		}
		double n2 = 0;
		for (size_t d = 0; d < D; d++) n2 += nd[d] * nd[d];
		if (!(n2 > 0)) break;
		for (size_t d = 0; d < D; d++) dir[d] = nd[d] / sqrt(n2);
	}
	size_t lo = a, hi = b;
	while (lo < hi) {
		const double *x = srs + D * keys[lo].tri;
		double t = 0;
		for (size_t d = 0; d < D; d++) t += (x[d] - mu[d]) * dir[d];
		if (t < 0) lo++;
		else { tri_key tk = keys[lo]; keys[lo] = keys[--hi]; keys[hi] = tk; }
	}
	return lo == a || lo == b ? a + (b - a) / 2 : lo;
}

/* Proxies by splitting (meshes with more triangles than the budget): one
 * per influence set first, then the proxy whose triangles' features are
 * farthest from their mean (largest summed squared distance) is split in
 * two, until MK_PROXY_BUDGET. The leader grouping with one tolerance for
 * all (group_pass) spent its proxies on small spreads: on the elephant it
 * ended at a tolerance of 1.7 (RMS of log R and S per example). */
static size_t split_proxies(meshik_reduced *r, const double *srs, tri_key *keys, uint32_t *ptri)
{
	const meshik_model *m = r->model;
	const size_t nt = m->nt, D = 12 * m->ne;
	size_t *ra = malloc((MK_PROXY_BUDGET + 1) * sizeof(size_t)), *rb = malloc((MK_PROXY_BUDGET + 1) * sizeof(size_t));
	double *sse = malloc((MK_PROXY_BUDGET + 1) * sizeof(double)), *mu = malloc(3 * D * sizeof(double));
	size_t np = 0;
	if (!ra || !rb || !sse || !mu) goto done;
	for (size_t a = 0; a < nt;) {
		size_t b = a + 1;
		while (b < nt && memcmp(keys[b].b, keys[a].b, sizeof keys[a].b) == 0) b++;
		if (np == MK_PROXY_BUDGET) { np = 0; goto done; } /* more influence sets than the budget */
		ra[np] = a; rb[np] = b;
		sse[np] = range_sse(r, srs, keys, a, b, mu);
		np++;
		a = b;
	}
	while (np < MK_PROXY_BUDGET) {
		size_t worst = SIZE_MAX;
		for (size_t g = 0; g < np; g++)
			if (rb[g] - ra[g] >= 2 && sse[g] > 0 && (worst == SIZE_MAX || sse[g] > sse[worst])) worst = g;
		if (worst == SIZE_MAX) break;
		range_sse(r, srs, keys, ra[worst], rb[worst], mu);
		size_t mid = split_range(r, srs, keys, ra[worst], rb[worst], mu, mu + D, mu + 2 * D);
		ra[np] = mid; rb[np] = rb[worst];
		rb[worst] = mid;
		sse[worst] = range_sse(r, srs, keys, ra[worst], rb[worst], mu);
		sse[np] = range_sse(r, srs, keys, ra[np], rb[np], mu);
		np++;
	}
	size_t slots = 0;
	for (size_t g = 0; g < np; g++) {
		int nk = 0;
		while (nk < 12 && keys[ra[g]].b[nk] != UINT32_MAX) nk++;
		r->poff[g] = slots;
		memcpy(r->pbone + slots, keys[ra[g]].b, (size_t)nk * sizeof(uint32_t));
		slots += (size_t)nk;
		for (size_t k = ra[g]; k < rb[g]; k++) ptri[keys[k].tri] = (uint32_t)g;
	}
	r->poff[np] = slots;
done:
	free(ra); free(rb); free(sse); free(mu);
	return np;
}

/* Groups the triangles into at most MK_PROXY_BUDGET proxies (ptri[j]: the
 * proxy of triangle j; poff/pbone: each proxy's influence set). A mesh
 * with no more triangles than that keeps one proxy per distinct feature
 * (exact); otherwise the tolerance grows from MK_PROXY_TOL until the
 * proxies fit the budget, which is what makes a frame's cost independent
 * of the mesh. Returns the count, 0 on failure. */
static size_t group_proxies(meshik_reduced *r, const double *srs, uint32_t *ptri)
{
	const meshik_model *m = r->model;
	const size_t nt = m->nt, D = 12 * m->ne;
	const int exact = nt <= MK_PROXY_BUDGET;
	const size_t cap = exact ? nt : MK_PROXY_SPLIT;
	tri_key *keys = malloc(nt * sizeof *keys);
	double *rep = malloc(cap * D * sizeof(double)), *x = malloc(D * sizeof(double));
	r->poff = malloc((nt + 1) * sizeof *r->poff);
	r->pbone = malloc(12 * nt * sizeof *r->pbone);
	size_t np = 0;
	if (!keys || !rep || !x || !r->poff || !r->pbone) goto done;
	for (size_t j = 0; j < nt; j++) make_key(r, j, &keys[j]);
	qsort(keys, nt, sizeof *keys, cmp_key);
	if (!exact && (np = split_proxies(r, srs, keys, ptri)) != 0) goto done;
	double tol = exact ? 0 : MK_PROXY_TOL;
	for (int pass = 0; pass < 40; pass++, tol *= 1.5) {
		np = group_pass(r, srs, keys, tol, cap, rep, x, ptri);
		if (np <= MK_PROXY_BUDGET) break;
	}
done:
	free(keys); free(rep); free(x);
	return np;
}

/* Triangle j's gradient rows in the energy's unknowns (H, 3 x nu; col:
 * their columns): its bones' 4 ns, then 3 ne for each part of them (the
 * detail columns). A corner's detail in part p is the example's detail
 * times the weights of its bones in p. Returns nu. */
static size_t tri_rows(const meshik_reduced *r, size_t j, const uint32_t *bones, size_t ns,
                       double H[3][MK_TRI_COLS], size_t *col)
{
	const meshik_model *m = r->model;
	const uint32_t *t = m->tri + 3 * j;
	const size_t ne = m->ne, de = 3 * ne;
	double A[3][3];
	uint32_t parts[12];
	size_t np = 0;
	corner_rows(&m->op[j], A);
	for (size_t sl = 0; sl < ns && r->nd; sl++) {
		size_t q = 0;
		while (q < np && parts[q] != r->bpart[bones[sl]]) q++;
		if (q == np) parts[np++] = r->bpart[bones[sl]];
	}
	const size_t nu = 4 * ns + de * np;
	for (int c = 0; c < 3; c++) memset(H[c], 0, nu * sizeof(double));
	for (size_t u = 0; u < 4 * ns; u++) col[u] = 4 * (size_t)bones[u / 4] + u % 4;
	for (size_t q = 0; q < np; q++)
		for (size_t k = 0; k < de; k++) col[4 * ns + de * q + k] = r->nq + de * parts[q] + k;
	for (int a = 0; a < 3; a++) {
		const double *p = m->ref + 3 * t[a];
		for (int s = 0; s < 4; s++) {
			uint32_t b = r->ib[4 * t[a] + s];
			if (b == UINT32_MAX) continue;
			size_t sl = 0;
			while (bones[sl] != b) sl++;
			double wv = r->iw[4 * t[a] + s];
			for (int c = 0; c < 3; c++)
				for (int k = 0; k < 4; k++) H[c][4 * sl + k] += A[c][a] * wv * (k < 3 ? p[k] : 1.0);
			if (!r->nd) continue;
			size_t q = 0;
			while (parts[q] != r->bpart[b]) q++;
			const double *d = r->ddet + de * t[a];
			for (int c = 0; c < 3; c++)
				for (size_t k = 0; k < de; k++) H[c][4 * ns + de * q + k] += A[c][a] * wv * d[k];
		}
	}
	return nu;
}

/* The detail parts of each proxy (pdoff, pdpart: its bones' parts, in
 * the order tri_rows takes them) and pCd. */
static int proxy_parts(meshik_reduced *r)
{
	const size_t np = r->np;
	r->pdoff = calloc(np + 1, sizeof(size_t));
	r->pdpart = malloc((r->poff[np] ? r->poff[np] : 1) * sizeof(uint32_t));
	if (!r->pdoff || !r->pdpart) return -1;
	size_t n = 0;
	for (size_t g = 0; g < np; g++) {
		r->pdoff[g] = n;
		for (size_t sl = r->poff[g]; sl < r->poff[g + 1] && r->nd; sl++) {
			size_t q = r->pdoff[g];
			while (q < n && r->pdpart[q] != r->bpart[r->pbone[sl]]) q++;
			if (q == n) r->pdpart[n++] = r->bpart[r->pbone[sl]];
		}
	}
	r->pdoff[np] = n;
	r->pCd = calloc(n * 9 * r->model->ne + 1, sizeof(double));
	return r->pCd ? 0 : -1;
}

/* K, C_g (pC, pCd), Q_g and the proxies' averaged feature data. */
static int sum_proxies(meshik_reduced *r, const double *srs, const uint32_t *ptri)
{
	const meshik_model *m = r->model;
	const size_t np = r->np, ne = m->ne, D = 12 * ne, nqe = r->nqe, de = 3 * ne;
	const size_t slots = r->poff[np];
	r->K = calloc(nqe * nqe, sizeof(double));
	r->pC = calloc(12 * slots, sizeof(double));
	r->pQ = calloc(9 * np, sizeof(double));
	r->prs = calloc(D * np, sizeof(double));
	r->prs_raw = calloc(D * np, sizeof(double));
	size_t *cnt = calloc(np, sizeof *cnt), *col = malloc(MK_TRI_COLS * sizeof(size_t));
	double *x = malloc(D * sizeof(double)), (*H)[MK_TRI_COLS] = malloc(3 * sizeof *H);
	if (!r->K || !r->pC || !r->pQ || !r->prs || !r->prs_raw || !cnt || !x || !col || !H || proxy_parts(r) != 0) {
		free(cnt); free(x); free(col); free(H);
		return -1;
	}
	for (size_t j = 0; j < m->nt; j++) {
		const size_t g = ptri[j], s0 = r->poff[g], ns = r->poff[g + 1] - s0;
		const size_t nu = tri_rows(r, j, r->pbone + s0, ns, H, col);
		for (size_t u = 0; u < nu; u++) {
			double *Ku = r->K + col[u] * nqe;
			for (size_t v = 0; v < nu; v++) Ku[col[v]] += H[0][u] * H[0][v] + H[1][u] * H[1][v] + H[2][u] * H[2][v];
			double *c = r->pC + (s0 + u / 4) * 12 + (u % 4) * 3;
			if (u >= 4 * ns) { /* the proxy's entry of this part */
				size_t q = r->pdoff[g], p = (col[u] - r->nq) / de;
				while (r->pdpart[q] != p) q++;
				c = r->pCd + 3 * (de * q + (col[u] - r->nq) % de);
			}
			for (int cc = 0; cc < 3; cc++) c[cc] += H[cc][u];
		}
		const double *d = m->op[j].d;
		for (int a = 0; a < 3; a++)
			for (int b = 0; b < 3; b++) r->pQ[9 * g + 3 * a + b] += (a == b) - d[a] * d[b];
		tri_rs(r, srs, j, x);
		for (size_t k = 0; k < D; k++) r->prs[g * D + k] += x[k];
		for (size_t e = 0; e < ne; e++)
			for (size_t q = 0; q < 12; q++) r->prs_raw[g * D + 12 * e + q] += m->rs[MK_RS(m, j, e, q)];
		cnt[g]++;
	}
	for (size_t g = 0; g < np; g++)
		for (size_t k = 0; k < D; k++) {
			r->prs[g * D + k] /= (double)(cnt[g] ? cnt[g] : 1);
			r->prs_raw[g * D + k] /= (double)(cnt[g] ? cnt[g] : 1);
		}
	/* with the detail, the energy's features are the examples' own (its
	 * subspace holds each example exactly) */
	if (r->nd) memcpy(r->prs, r->prs_raw, D * np * sizeof(double));
	free(cnt); free(x); free(col); free(H);
	return 0;
}

/* The triangles' own features in the energy (reduced.h, fdet): dlt_jk,
 * summed into fDel, fU and fW. After sum_proxies (the proxies' F_g(e_k)). */
static int feature_detail(meshik_reduced *r, const uint32_t *ptri)
{
	const meshik_model *m = r->model;
	const size_t np = r->np, ne = m->ne, D = 12 * ne, nqe = r->nqe;
	r->fDel = calloc(3 * nqe * ne, sizeof(double));
	r->fU = calloc(9 * ne * np, sizeof(double));
	r->fW = calloc(ne * ne, sizeof(double));
	double *dl = malloc(9 * ne * sizeof(double)), (*H)[MK_TRI_COLS] = malloc(3 * sizeof *H);
	size_t *col = malloc(MK_TRI_COLS * sizeof(size_t));
	if (!r->fDel || !r->fU || !r->fW || !dl || !H || !col) { free(dl); free(H); free(col); return -1; }
	for (size_t j = 0; j < m->nt; j++) {
		const size_t g = ptri[j], s0 = r->poff[g], ns = r->poff[g + 1] - s0;
		const size_t nu = tri_rows(r, j, r->pbone + s0, ns, H, col);
		double P[9];
		const double *d = m->op[j].d;
		for (int a = 0; a < 3; a++)
			for (int b = 0; b < 3; b++) P[3 * a + b] = (a == b) - d[a] * d[b];
		for (size_t e = 0; e < ne; e++) {
			double v[3], S[9], R[9], T[9], Rg[9], Tg[9];
			const double *pg = r->prs + g * D + 12 * e;
			for (int q = 0; q < 3; q++) v[q] = m->rs[MK_RS(m, j, e, q)];
			for (int q = 0; q < 9; q++) S[q] = m->rs[MK_RS(m, j, e, 3 + q)];
			mk_rotation_exp_jacobian(v, R, NULL);
			mk_mat3_mul(R, S, T);
			mk_rotation_exp_jacobian(pg, Rg, NULL);
			mk_mat3_mul(Rg, pg + 3, Tg);
			for (int q = 0; q < 9; q++) dl[9 * e + q] = T[q] - Tg[q];
		}
		for (size_t e = 0; e < ne; e++)
			for (int c = 0; c < 3; c++) {
				const double *x = dl + 9 * e + 3 * c;
				double *del = r->fDel + (3 * e + (size_t)c) * nqe, Px[3];
				for (size_t u = 0; u < nu; u++) del[col[u]] += H[0][u] * x[0] + H[1][u] * x[1] + H[2][u] * x[2];
				for (int a = 0; a < 3; a++) Px[a] = P[3 * a] * x[0] + P[3 * a + 1] * x[1] + P[3 * a + 2] * x[2];
				for (int a = 0; a < 3; a++) r->fU[g * 9 * ne + 9 * e + 3 * (size_t)c + (size_t)a] += Px[a];
				for (size_t l = 0; l < ne; l++) {
					const double *y = dl + 9 * l + 3 * c;
					r->fW[e * ne + l] += Px[0] * y[0] + Px[1] * y[1] + Px[2] * y[2];
				}
			}
	}
	free(dl); free(H); free(col);
	r->fdet = 1;
	return 0;
}

/* Step 5: the operators of the projected pose (reduced.h): the Cholesky
 * factor of Phi^T Phi and the anchored factor (a handle set's Green's
 * functions, reduced.c). Why: the energy's minimiser in the subspace is
 * the projection of the exact pose in the metric of the gradients, which
 * turns what the bones cannot follow at their borders into bending far
 * from them; the pose is the projection in positions. (The projection of
 * the exact pose's features through P L^-1 per proxy, 3 nq doubles a
 * proxy and nq solves of the build, gave way to the energy's own pose.) */

/* Phi^T Phi + ridge, factored in place (r->MtM). */
static int skinning_gram(meshik_reduced *r)
{
	const meshik_model *m = r->model;
	const size_t nq = r->nq;
	size_t ci[16];
	double cv[16];
	for (size_t v = 0; v < m->nv; v++) {
		if (m->comp[v] == UINT32_MAX) continue;
		int n = vertex_phi(r, m->ref, v, ci, cv);
		for (int a = 0; a < n; a++) {
			for (int b = 0; b < n; b++) r->MtM[ci[a] * nq + ci[b]] += cv[a] * cv[b];
		}
	}
	double maxd = 0;
	for (size_t i = 0; i < nq; i++) maxd = fmax(maxd, r->MtM[i * nq + i]);
	for (size_t i = 0; i < nq; i++) r->MtM[i * nq + i] += 1e-12 * r->MtM[i * nq + i] + 1e-14 * maxd + 1e-300;
	return mk_dense_spd_solve(r->MtM, nq, NULL, 0);
}

static int projected_operators(meshik_reduced *r, meshik_error *err)
{
	meshik_model *m = r->model;
	const size_t nv = m->nv, nq = r->nq;
	r->ncomp = m->ncomp;
	uint32_t *anchor = malloc((m->ncomp ? m->ncomp : 1) * sizeof *anchor);
	unsigned char *fixed = calloc(nv, 1);
	r->MtM = calloc(nq * nq, sizeof(double));
	if (!anchor || !fixed || !r->MtM) {
		free(anchor); free(fixed);
		return meshik_fail(err, MESHIK_ENOMEM, "out of memory for a reduced model");
	}
	size_t na = 0;
	for (size_t v = 0; v < nv; v++) {
		uint32_t c = m->comp[v];
		if (c == UINT32_MAX) { fixed[v] = 1; continue; }
		if (c == na) { anchor[na++] = (uint32_t)v; fixed[v] = 1; }
	}
	int rc = MESHIK_OK;
	if (skinning_gram(r) != 0) { rc = meshik_fail(err, MESHIK_ENUMERIC, "the skinning matrix is singular"); goto done; }
	if (!(r->fac = meshik_factor_create(m, anchor, na, 0, err))) { rc = err ? err->code : MESHIK_ENUMERIC; goto done; }
done:
	free(anchor); free(fixed);
	return rc;
}

/* K + eps D with D = diag K (+ a floor): defines q in directions the energy
 * does not see (a bone's flat region), pulled towards the identity. */
static int regularise(meshik_reduced *r)
{
	const size_t nq = r->nqe;
	r->regb = calloc(3 * nq, sizeof(double));
	if (!r->regb) return -1;
	double maxd = 0;
	for (size_t i = 0; i < nq; i++) maxd = fmax(maxd, r->K[i * nq + i]);
	r->regc = 0;
	for (size_t i = 0; i < nq; i++) {
		double e = MK_REG * (r->K[i * nq + i] + 1e-6 * maxd) + 1e-300;
		r->K[i * nq + i] += e;
		size_t k = i % 4;
		if (k < 3 && i < r->nq) { r->regb[k * nq + i] = e; r->regc += e; } /* (detail: pulled to 0) */
	}
	return 0;
}

/* Each bone's centre and radius over the vertices it influences. */
static int bone_extents(meshik_reduced *r)
{
	const meshik_model *m = r->model;
	const size_t nb = r->nb;
	r->bcen = calloc(3 * nb, sizeof(double));
	r->brad = calloc(nb, sizeof(double));
	size_t *cnt = calloc(nb, sizeof(size_t));
	if (!r->bcen || !r->brad || !cnt) { free(cnt); return -1; }
	for (int pass = 0; pass < 2; pass++)
		for (size_t v = 0; v < m->nv; v++)
			for (int s = 0; s < 4; s++) {
				uint32_t b = r->ib[4 * v + s];
				if (b == UINT32_MAX) continue;
				const double *p = m->ref + 3 * v;
				if (pass == 0) {
					for (int d = 0; d < 3; d++) r->bcen[3 * b + d] += p[d];
					cnt[b]++;
				} else {
					if (cnt[b]) {
						for (int d = 0; d < 3; d++) r->bcen[3 * b + d] /= (double)cnt[b];
						cnt[b] = 0; /* divided */
					}
					r->brad[b] = fmax(r->brad[b], sqrt(dist2(p, r->bcen + 3 * b, 3)));
				}
			}
	free(cnt);
	return 0;
}

static void reduced_free(meshik_reduced *r)
{
	if (!r) return;
	mk_redpool_destroy(r->pool);
	meshik_model_release(r->model);
	free(r->ib); free(r->iw); free(r->K); free(r->regb);
	free(r->poff); free(r->pbone); free(r->pC); free(r->pQ); free(r->prs); free(r->qfit);
	free(r->bcen); free(r->brad);
	meshik_factor_release(r->fac);
	free(r->ptri);
	free(r->MtM); free(r->prs_raw);
	free(r->ddet); free(r->bpart); free(r->pdoff); free(r->pdpart); free(r->pCd);
	free(r->fDel); free(r->fU); free(r->fW);
	free(r);
}

static int build(meshik_reduced *r, meshik_error *err)
{
	meshik_model *m = r->model;
	const size_t nv = m->nv, nt = m->nt, ne = m->ne;
	double *X = malloc(3 * nv * ne * sizeof(double)), *Y = malloc(32 * 3 * ne * sizeof(double));
	double *t = malloc(3 * ne * sizeof(double)), *srs = NULL;
	uint32_t *label = malloc(nt * sizeof *label), *vtri = NULL;
	size_t *voff = NULL;
	r->ib = malloc(4 * nv * sizeof *r->ib);
	r->iw = malloc(4 * nv * sizeof *r->iw);
	int rc = MESHIK_OK, fail = 0;
	if (!X || !Y || !t || !label || !r->ib || !r->iw || vertex_triangles(m, &voff, &vtri) != 0) {
		rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory for a reduced model");
		goto done;
	}
	if ((rc = example_poses(m, X, err)) != MESHIK_OK) goto done;
	r->nb = cluster_triangles(m, r->info.bones_requested, label, &fail);
	r->nq = 4 * r->nb;
	r->qfit = malloc(3 * ne * r->nq * sizeof(double));
	if (fail || !r->qfit || fit_bones_from_triangles(r, X, label, voff, vtri) != 0) {
		rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory for a reduced model");
		goto done;
	}
	for (int round = 0; round < 2; round++) {
		for (size_t v = 0; v < nv; v++) fit_vertex_weights(r, X, voff, vtri, label, v, Y, t);
		if (refit_transforms(r, X) != 0) {
			rc = meshik_fail(err, MESHIK_ENUMERIC, "fitting the bones' transforms failed");
			goto done;
		}
	}
	compact_bones(r);
	measure_fit(r, X);
	if (example_detail(r, X) != 0) { rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory for a reduced model"); goto done; }
	free(label);
	label = malloc(nt * sizeof *label); /* reused: the proxy of each triangle */
	srs = malloc(12 * ne * nt * sizeof(double));
	if (!label || !srs || subspace_features(r, srs) != 0 || (r->np = group_proxies(r, srs, label)) == 0 ||
	    sum_proxies(r, srs, label) != 0 || regularise(r) != 0) {
		rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory for a reduced model");
		goto done;
	}
	if (r->nd && feature_detail(r, label) != 0) { rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory for a reduced model"); goto done; }
	if (bone_extents(r) != 0) { rc = meshik_fail(err, MESHIK_ENOMEM, "out of memory for a reduced model"); goto done; }
	rc = projected_operators(r, err);
	r->ptri = label;
	label = NULL;
done:
	free(X); free(Y); free(t); free(srs); free(label); free(voff); free(vtri);
	return rc;
}

meshik_reduced *meshik_reduced_create(meshik_model *m, size_t bones, meshik_error *err)
{
	double t0 = mk_now_ms();
	if (!m) { meshik_fail(err, MESHIK_EINVAL, "meshik_reduced_create: NULL model"); return NULL; }
	if (bones == 0) bones = MESHIK_REDUCED_DEFAULT_BONES;
	if (bones > MESHIK_REDUCED_MAX_BONES) {
		meshik_fail(err, MESHIK_EINVAL, "%zu bones is over the maximum of %d", bones, MESHIK_REDUCED_MAX_BONES);
		return NULL;
	}
	if (bones > m->nt) bones = m->nt;
	meshik_reduced *r = calloc(1, sizeof *r);
	if (!r) { meshik_fail(err, MESHIK_ENOMEM, "out of memory"); return NULL; }
	atomic_init(&r->refcount, 1);
	r->model = meshik_model_retain(m);
	r->info.bones_requested = bones;
	if (build(r, err) != MESHIK_OK) { reduced_free(r); return NULL; }
	r->pool = mk_redpool_create(); /* (NULL: the frames run on the caller's thread alone) */
	r->info.bones = r->nb;
	r->info.proxies = r->np;
	r->info.memory_bytes = sizeof *r + 4 * m->nv * (sizeof(uint32_t) + sizeof(double)) +
	                       (r->nqe * r->nqe + 3 * r->nqe + 3 * m->ne * r->nq) * sizeof(double) +
	                       (r->np + 1) * sizeof(size_t) + r->poff[r->np] * (sizeof(uint32_t) + 12 * sizeof(double)) +
	                       r->np * (9 + 12 * m->ne) * sizeof(double);
	/* the projected solve's operators and the anchored factor */
	meshik_factor_info fi;
	meshik_factor_get_info(r->fac, &fi);
	r->info.memory_bytes += (r->nq * r->nq + r->np * 12 * m->ne) * sizeof(double) +
	                        m->nt * sizeof(uint32_t) + fi.memory_bytes;
	/* the detail columns (reduced.h) */
	if (r->nd)
		r->info.memory_bytes += (3 * m->ne * m->nv + 9 * m->ne * r->pdoff[r->np] + 3 * r->nqe * m->ne +
		                         9 * m->ne * r->np + m->ne * m->ne) * sizeof(double) +
		                        r->nb * sizeof(uint32_t) + (r->np + 1) * sizeof(size_t) + r->poff[r->np] * sizeof(uint32_t);
	r->info.build_ms = mk_now_ms() - t0;
	meshik_ok(err);
	return r;
}

meshik_reduced *meshik_reduced_retain(meshik_reduced *r)
{
	if (r) atomic_fetch_add(&r->refcount, 1);
	return r;
}

void meshik_reduced_release(meshik_reduced *r)
{
	if (r && atomic_fetch_sub(&r->refcount, 1) == 1) reduced_free(r);
}

void meshik_reduced_get_info(const meshik_reduced *r, meshik_reduced_info *info)
{
	if (r && info) *info = r->info;
	else if (info) memset(info, 0, sizeof *info);
}

const meshik_model *meshik_reduced_model(const meshik_reduced *r) { return r ? r->model : NULL; }

int meshik_reduced_example_fit(const meshik_reduced *r, size_t e, double *positions_out, meshik_error *err)
{
	if (!r || !positions_out) return meshik_fail(err, MESHIK_EINVAL, "meshik_reduced_example_fit: NULL argument");
	if (e >= r->model->ne)
		return meshik_fail(err, MESHIK_EINVAL, "example %zu is out of range (%zu examples)", e, r->model->ne);
	mk_reduced_pose(r, r->qfit + e * 3 * r->nq, positions_out);
	return meshik_ok(err);
}
