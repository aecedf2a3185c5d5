/*
 * regions.c - the regions of spatially varying example weights: centres,
 * smooth blending functions, adjacency, and the small dense algebra on
 * the K x ne weights (mean, least-squares transfer, regularisation).
 *
 * Centres: the handle vertices first (a handle pins its own region), then
 * geodesic farthest-point sampling along the edge graph of the reference
 * (Dijkstra with Euclidean edge lengths) up to K. One Dijkstra per centre
 * gives its distance to every vertex; a triangle's distance d_k(t) is the
 * mean over its corners. Two passes over the centres: the first picks
 * them and records min_k d_k(t), the nearest-centre labels of the vertices
 * and the distance between centres (s, the blending width); the second
 * keeps, per triangle, the centres whose phi is not below 1e-6 (no K
 * doubles per triangle while collecting; but with that cut most survive:
 * 8.7 of 12 on the horse with the floor bench's handles). The values are
 * then laid out a second time by block of four triangles, the sweeps'
 * unit (regions.h: bptr, breg, bphi). Everything depends on the model and
 * the sorted handle set only: the regions are derived, never stored.
 */
#include "regions.h"

#include <math.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>

#define PHI_DROP 1e-6

/* --- the edge graph and Dijkstra ----------------------------------------- */

typedef struct graph {
	size_t nv;
	uint32_t *ptr, *nbr; /* CSR adjacency (each triangle edge both ways, duplicates kept) */
	double *len;
} graph;

static void graph_free(graph *g)
{
	free(g->ptr); free(g->nbr); free(g->len);
}

static int graph_build(const meshik_model *m, graph *g)
{
	size_t nv = m->nv, nt = m->nt;
	g->nv = nv;
	g->ptr = calloc(nv + 1, sizeof *g->ptr);
	g->nbr = malloc(6 * nt * sizeof *g->nbr);
	g->len = malloc(6 * nt * sizeof *g->len);
	if (!g->ptr || !g->nbr || !g->len) return -1;
	for (size_t j = 0; j < nt; j++)
		for (int c = 0; c < 3; c++) g->ptr[m->tri[3 * j + c] + 1] += 2;
	for (size_t v = 0; v < nv; v++) g->ptr[v + 1] += g->ptr[v];
	uint32_t *fill = malloc(nv * sizeof *fill);
	if (!fill) return -1;
	memcpy(fill, g->ptr, nv * sizeof *fill);
	for (size_t j = 0; j < nt; j++)
		for (int c = 0; c < 3; c++) {
			uint32_t a = m->tri[3 * j + c], b = m->tri[3 * j + (c + 1) % 3];
			double l = 0;
			for (int r = 0; r < 3; r++) {
				double d = m->ref[3 * a + r] - m->ref[3 * b + r];
				l += d * d;
			}
			l = sqrt(l);
			g->nbr[fill[a]] = b; g->len[fill[a]++] = l;
			g->nbr[fill[b]] = a; g->len[fill[b]++] = l;
		}
	free(fill);
	return 0;
}

/* Binary heap of (distance, vertex) with lazy deletion. */
typedef struct heap {
	double *key;
	uint32_t *val;
	size_t n, cap;
} heap;

static int heap_push(heap *h, double k, uint32_t v)
{
	if (h->n == h->cap) {
		size_t cap = h->cap ? 2 * h->cap : 1024;
		double *nk = realloc(h->key, cap * sizeof *nk);
		if (!nk) return -1;
		h->key = nk;
		uint32_t *nv = realloc(h->val, cap * sizeof *nv);
		if (!nv) return -1;
		h->val = nv;
		h->cap = cap;
	}
	size_t i = h->n++;
	while (i > 0 && h->key[(i - 1) / 2] > k) {
		h->key[i] = h->key[(i - 1) / 2];
		h->val[i] = h->val[(i - 1) / 2];
		i = (i - 1) / 2;
	}
	h->key[i] = k;
	h->val[i] = v;
	return 0;
}

static void heap_pop(heap *h, double *k, uint32_t *v)
{
	*k = h->key[0];
	*v = h->val[0];
	double lk = h->key[--h->n];
	uint32_t lv = h->val[h->n];
	size_t i = 0;
	for (;;) {
		size_t c = 2 * i + 1;
		if (c >= h->n) break;
		if (c + 1 < h->n && h->key[c + 1] < h->key[c]) c++;
		if (h->key[c] >= lk) break;
		h->key[i] = h->key[c];
		h->val[i] = h->val[c];
		i = c;
	}
	if (h->n > 0 || i == 0) {
		h->key[i] = lk;
		h->val[i] = lv;
	}
}

/* dist (nv) = geodesic distance from src along the edge graph (INFINITY
 * where unreachable). */
static int dijkstra(const graph *g, uint32_t src, double *dist, heap *h)
{
	for (size_t v = 0; v < g->nv; v++) dist[v] = INFINITY;
	h->n = 0;
	dist[src] = 0;
	if (heap_push(h, 0, src)) return -1;
	while (h->n) {
		double d;
		uint32_t v;
		heap_pop(h, &d, &v);
		if (d > dist[v]) continue;
		for (uint32_t q = g->ptr[v]; q < g->ptr[v + 1]; q++) {
			uint32_t u = g->nbr[q];
			double nd = d + g->len[q];
			if (nd < dist[u]) {
				dist[u] = nd;
				if (heap_push(h, nd, u)) return -1;
			}
		}
	}
	return 0;
}

static double tri_distance(const meshik_model *m, const double *dist, size_t j)
{
	const uint32_t *t = m->tri + 3 * j;
	return (dist[t[0]] + dist[t[1]] + dist[t[2]]) / 3.0;
}

/* --- building ------------------------------------------------------------- */

typedef struct build {
	const meshik_model *m;
	mk_regions *rg;
	graph g;
	heap h;
	double *dist, *vmin, *tmin, *nearest;
	uint32_t *label;
	/* candidate phi values: (triangle, region, value) */
	uint32_t *ct, *ck;
	double *cv;
	size_t cn, ccap;
} build;

/* Pass 1: the centres (handles, then farthest points), min_k d_k(t), the
 * vertex labels and each centre's distance to its nearest other centre. */
static int pick_centres(build *b, const uint32_t *handles, size_t nh, size_t K)
{
	const meshik_model *m = b->m;
	mk_regions *rg = b->rg;
	for (size_t v = 0; v < m->nv; v++) { b->vmin[v] = INFINITY; b->label[v] = 0; }
	for (size_t j = 0; j < m->nt; j++) b->tmin[j] = INFINITY;
	size_t k = 0;
	for (; k < K; k++) {
		uint32_t c;
		if (k < nh) {
			c = handles[k];
		} else {
			/* the referenced vertex farthest from every centre so far */
			double best = -1;
			c = UINT32_MAX;
			for (size_t v = 0; v < m->nv; v++)
				if (m->comp[v] != UINT32_MAX && b->vmin[v] > best) { best = b->vmin[v]; c = (uint32_t)v; }
			if (c == UINT32_MAX || best <= 0) break; /* every vertex is a centre */
		}
		rg->centre[k] = c;
		if (dijkstra(&b->g, c, b->dist, &b->h)) return -1;
		b->nearest[k] = INFINITY;
		for (size_t l = 0; l < k; l++) {
			double d = b->dist[rg->centre[l]];
			if (d < b->nearest[k]) b->nearest[k] = d;
			if (d < b->nearest[l]) b->nearest[l] = d;
		}
		for (size_t v = 0; v < m->nv; v++)
			if (b->dist[v] < b->vmin[v]) { b->vmin[v] = b->dist[v]; b->label[v] = (uint32_t)k; }
		for (size_t j = 0; j < m->nt; j++) {
			double d = tri_distance(m, b->dist, j);
			if (d < b->tmin[j]) b->tmin[j] = d;
		}
	}
	rg->K = k;
	double s = 0;
	size_t ns = 0;
	for (size_t l = 0; l < k; l++)
		if (isfinite(b->nearest[l]) && b->nearest[l] > 0) { s += b->nearest[l]; ns++; }
	rg->width = ns ? s / (double)ns : m->diag;
	return 0;
}

static int add_candidate(build *b, uint32_t t, uint32_t k, double v)
{
	if (b->cn == b->ccap) {
		size_t cap = b->ccap ? 2 * b->ccap : 4096;
		uint32_t *nt = realloc(b->ct, cap * sizeof *nt);
		if (!nt) return -1;
		b->ct = nt;
		uint32_t *nk = realloc(b->ck, cap * sizeof *nk);
		if (!nk) return -1;
		b->ck = nk;
		double *nv = realloc(b->cv, cap * sizeof *nv);
		if (!nv) return -1;
		b->cv = nv;
		b->ccap = cap;
	}
	b->ct[b->cn] = t; b->ck[b->cn] = k; b->cv[b->cn++] = v;
	return 0;
}

/* Pass 2: per triangle the unnormalised phi_k >= PHI_DROP (the nearest
 * centre's is 1, so the sum is >= 1 and nothing dropped here could
 * survive normalisation). A triangle no centre reaches (a component past
 * MK_REGIONS_MAX handles) belongs to region 0. */
static int collect_phi(build *b)
{
	const meshik_model *m = b->m;
	mk_regions *rg = b->rg;
	double s2 = rg->width * rg->width;
	for (size_t k = 0; k < rg->K; k++) {
		if (dijkstra(&b->g, rg->centre[k], b->dist, &b->h)) return -1;
		for (size_t j = 0; j < m->nt; j++) {
			double d = tri_distance(m, b->dist, j);
			if (!isfinite(d)) continue;
			double v = rg->K == 1 ? 1.0 : exp(-(d * d - b->tmin[j] * b->tmin[j]) / s2);
			if (v >= PHI_DROP && add_candidate(b, (uint32_t)j, (uint32_t)k, v)) return -1;
		}
	}
	for (size_t j = 0; j < m->nt; j++)
		if (!isfinite(b->tmin[j]) && add_candidate(b, (uint32_t)j, 0, 1.0)) return -1;
	return 0;
}

/* Sorts the candidates by triangle into rg's CSR arrays, normalising,
 * dropping what falls below PHI_DROP and normalising again. */
static int pack_phi(build *b)
{
	const size_t nt = b->m->nt;
	mk_regions *rg = b->rg;
	rg->ptr = calloc(nt + 1, sizeof *rg->ptr);
	rg->reg = malloc((b->cn ? b->cn : 1) * sizeof *rg->reg);
	rg->phi = malloc((b->cn ? b->cn : 1) * sizeof *rg->phi);
	if (!rg->ptr || !rg->reg || !rg->phi) return -1;
	for (size_t c = 0; c < b->cn; c++) rg->ptr[b->ct[c] + 1]++;
	for (size_t j = 0; j < nt; j++) rg->ptr[j + 1] += rg->ptr[j];
	uint32_t *fill = malloc((nt + 1) * sizeof *fill);
	if (!fill) return -1;
	memcpy(fill, rg->ptr, (nt + 1) * sizeof *fill);
	for (size_t c = 0; c < b->cn; c++) {
		uint32_t q = fill[b->ct[c]]++;
		rg->reg[q] = b->ck[c];
		rg->phi[q] = b->cv[c];
	}
	free(fill);
	/* normalise, drop, normalise, compacting in place */
	uint32_t out = 0;
	for (size_t j = 0; j < nt; j++) {
		uint32_t lo = rg->ptr[j], hi = rg->ptr[j + 1];
		double sum = 0;
		for (uint32_t q = lo; q < hi; q++) sum += rg->phi[q];
		rg->ptr[j] = out;
		double kept = 0;
		uint32_t start = out;
		for (uint32_t q = lo; q < hi; q++)
			if (rg->phi[q] / sum >= PHI_DROP) {
				rg->reg[out] = rg->reg[q];
				rg->phi[out] = rg->phi[q];
				kept += rg->phi[out++];
			}
		for (uint32_t q = start; q < out; q++) rg->phi[q] /= kept;
	}
	rg->ptr[nt] = out;
	return 0;
}

/* rg's phi again by block of MK_LANES triangles (regions.h: bptr, breg,
 * bphi): one vector of MK_LANES values per region a block touches, so the
 * sweeps blend and scatter four triangles at a time. */
static int pack_blocks(build *b)
{
	const meshik_model *m = b->m;
	mk_regions *rg = b->rg;
	const size_t nb = m->nblocks, K = rg->K;
	rg->nblocks = nb;
	rg->bptr = calloc(nb + 1, sizeof *rg->bptr);
	uint32_t *slot = malloc(K * sizeof *slot);
	if (!rg->bptr || !slot) { free(slot); return -1; }
	size_t n = 0; /* entries: the union of each block's regions */
	for (size_t pass = 0; pass < 2; pass++) {
		n = 0;
		for (size_t blk = 0; blk < nb; blk++) {
			size_t first = n;
			for (size_t k = 0; k < K; k++) slot[k] = UINT32_MAX;
			for (int l = 0; l < MK_LANES; l++) {
				size_t j = blk * MK_LANES + (size_t)l, jj = j < m->nt ? j : m->nt - 1;
				for (uint32_t q = rg->ptr[jj]; q < rg->ptr[jj + 1]; q++) {
					uint32_t k = rg->reg[q];
					if (slot[k] == UINT32_MAX) {
						slot[k] = (uint32_t)n++;
						if (pass) {
							rg->breg[slot[k]] = k;
							memset(rg->bphi + (size_t)slot[k] * MK_LANES, 0, MK_LANES * sizeof(double));
						}
					}
					if (pass) rg->bphi[(size_t)slot[k] * MK_LANES + (size_t)l] = rg->phi[q];
				}
			}
			if (!pass) rg->bptr[blk + 1] = (uint32_t)(n - first);
		}
		if (pass) break;
		for (size_t blk = 0; blk < nb; blk++) rg->bptr[blk + 1] += rg->bptr[blk];
		rg->breg = malloc((n ? n : 1) * sizeof *rg->breg);
		rg->bphi = malloc((n ? n : 1) * MK_LANES * sizeof *rg->bphi);
		if (!rg->breg || !rg->bphi) { free(slot); return -1; }
	}
	free(slot);
	return 0;
}

/* Areas, the regions' area shares, and the adjacency of the hard labels. */
static int finish(build *b)
{
	const meshik_model *m = b->m;
	mk_regions *rg = b->rg;
	const size_t K = rg->K;
	rg->area = malloc(m->nt * sizeof *rg->area);
	rg->omega = calloc(K, sizeof *rg->omega);
	unsigned char *adj = calloc(K * K, 1);
	if (!rg->area || !rg->omega || !adj) { free(adj); return -1; }
	double total = 0;
	for (size_t j = 0; j < m->nt; j++) {
		const uint32_t *t = m->tri + 3 * j;
		const double *p0 = m->ref + 3 * t[0], *p1 = m->ref + 3 * t[1], *p2 = m->ref + 3 * t[2];
		double e1[3], e2[3];
		for (int r = 0; r < 3; r++) { e1[r] = p1[r] - p0[r]; e2[r] = p2[r] - p0[r]; }
		double cx = e1[1] * e2[2] - e1[2] * e2[1], cy = e1[2] * e2[0] - e1[0] * e2[2], cz = e1[0] * e2[1] - e1[1] * e2[0];
		rg->area[j] = 0.5 * sqrt(cx * cx + cy * cy + cz * cz);
		total += rg->area[j];
		for (uint32_t q = rg->ptr[j]; q < rg->ptr[j + 1]; q++) rg->omega[rg->reg[q]] += rg->area[j] * rg->phi[q];
		for (int c = 0; c < 3; c++) {
			uint32_t la = b->label[t[c]], lb = b->label[t[(c + 1) % 3]];
			if (la != lb) adj[la * K + lb] = adj[lb * K + la] = 1;
		}
	}
	for (size_t k = 0; k < K; k++) rg->omega[k] /= total;
	size_t n = 0;
	for (size_t k = 0; k < K; k++)
		for (size_t l = k + 1; l < K; l++) n += adj[k * K + l];
	rg->adj = malloc((n ? n : 1) * 2 * sizeof *rg->adj);
	if (!rg->adj) { free(adj); return -1; }
	rg->nadj = 0;
	for (size_t k = 0; k < K; k++)
		for (size_t l = k + 1; l < K; l++)
			if (adj[k * K + l]) {
				rg->adj[2 * rg->nadj] = (uint32_t)k;
				rg->adj[2 * rg->nadj++ + 1] = (uint32_t)l;
			}
	free(adj);
	return 0;
}

/* rg->tied: which examples are not the rest pose itself (regions.h). */
static int find_tied(const meshik_model *m, mk_regions *rg)
{
	rg->tied = malloc(m->ne * sizeof *rg->tied);
	if (!rg->tied) return -1;
	for (size_t i = 0; i < m->ne; i++) {
		int at_rest = 1;
		for (size_t j = 0; at_rest && j < m->nt; j++)
			for (size_t q = 0; q < 12; q++) {
				double id = q == 3 || q == 7 || q == 11 ? 1.0 : 0.0; /* S (row-major) after log R */
				if (fabs(m->rs[MK_RS(m, j, i, q)] - id) > 1e-9) { at_rest = 0; break; }
			}
		rg->tied[i] = at_rest ? 0.0 : 1.0;
	}
	return 0;
}

mk_regions *mk_regions_build(const meshik_model *m, const uint32_t *handles, size_t nh, size_t K, meshik_error *err)
{
	if (K < nh) K = nh;
	if (K > MK_REGIONS_MAX) K = MK_REGIONS_MAX;
	if (K > MK_REGION_UNKNOWNS_MAX / m->ne) K = MK_REGION_UNKNOWNS_MAX / m->ne;
	if (K < 1) K = 1;
	size_t nhc = nh < K ? nh : K;
	build b = {.m = m};
	mk_regions *rg = calloc(1, sizeof *rg);
	int ok = rg != NULL;
	if (ok) {
		/* the only state shared between builds: a counter naming them */
		static atomic_uint next_id;
		rg->id = atomic_fetch_add(&next_id, 1) & ((1u << 30) - 1);
		b.rg = rg;
		rg->nt = m->nt;
		rg->nh = nh;
		rg->rest = MK_REGION_REST;
		rg->handles = malloc((nh ? nh : 1) * sizeof *rg->handles);
		rg->centre = malloc(K * sizeof *rg->centre);
		b.dist = malloc(m->nv * sizeof(double));
		b.vmin = malloc(m->nv * sizeof(double));
		b.tmin = malloc(m->nt * sizeof(double));
		b.nearest = malloc(K * sizeof(double));
		b.label = malloc(m->nv * sizeof(uint32_t));
		ok = rg->handles && rg->centre && b.dist && b.vmin && b.tmin && b.nearest && b.label && graph_build(m, &b.g) == 0;
	}
	if (ok) {
		memcpy(rg->handles, handles, nh * sizeof *handles);
		ok = pick_centres(&b, handles, nhc, K) == 0 && collect_phi(&b) == 0 && pack_phi(&b) == 0 && pack_blocks(&b) == 0 && finish(&b) == 0 &&
		     find_tied(m, rg) == 0;
	}
	graph_free(&b.g);
	free(b.h.key); free(b.h.val);
	free(b.dist); free(b.vmin); free(b.tmin); free(b.nearest); free(b.label);
	free(b.ct); free(b.ck); free(b.cv);
	if (!ok) {
		mk_regions_free(rg);
		meshik_fail(err, MESHIK_ENOMEM, "out of memory building the regions");
		return NULL;
	}
	return rg;
}

void mk_regions_free(mk_regions *rg)
{
	if (!rg) return;
	free(rg->handles); free(rg->centre); free(rg->ptr); free(rg->reg); free(rg->phi);
	free(rg->bptr); free(rg->breg); free(rg->bphi);
	free(rg->area); free(rg->omega); free(rg->adj); free(rg->tied);
	free(rg);
}

void mk_regions_vertex_labels(const mk_regions *rg, const meshik_model *m, uint32_t *labels)
{
	double *best = malloc(m->nv * sizeof *best);
	for (size_t v = 0; v < m->nv; v++) labels[v] = UINT32_MAX;
	for (size_t j = 0; j < m->nt; j++)
		for (uint32_t q = rg->ptr[j]; q < rg->ptr[j + 1]; q++)
			for (int c = 0; c < 3; c++) {
				uint32_t v = m->tri[3 * j + (size_t)c];
				if (labels[v] == UINT32_MAX || (best && rg->phi[q] > best[v])) {
					labels[v] = rg->reg[q];
					if (best) best[v] = rg->phi[q];
				}
			}
	free(best);
}

/* --- the weights ---------------------------------------------------------- */

void mk_regions_mean(const mk_regions *rg, const double *W, size_t ne, double *w)
{
	for (size_t i = 0; i < ne; i++) w[i] = 0;
	for (size_t k = 0; k < rg->K; k++)
		for (size_t i = 0; i < ne; i++) w[i] += rg->omega[k] * W[k * ne + i];
}

/* Dense Cholesky solve of A X = B in place (A n x n, B n x c, row-major),
 * with a small ridge (a region no triangle reaches has a zero row). */
static int spd_solve_multi(double *A, double *B, size_t n, size_t c)
{
	double tr = 0;
	for (size_t i = 0; i < n; i++) tr += A[i * n + i];
	for (size_t i = 0; i < n; i++) A[i * n + i] += 1e-12 * (tr > 0 ? tr / (double)n : 1.0);
	for (size_t j = 0; j < n; j++) {
		double s = A[j * n + j];
		for (size_t k = 0; k < j; k++) s -= A[j * n + k] * A[j * n + k];
		if (!(s > 0)) return -1;
		A[j * n + j] = sqrt(s);
		for (size_t i = j + 1; i < n; i++) {
			double t = A[i * n + j];
			for (size_t k = 0; k < j; k++) t -= A[i * n + k] * A[j * n + k];
			A[i * n + j] = t / A[j * n + j];
		}
	}
	for (size_t q = 0; q < c; q++) {
		for (size_t i = 0; i < n; i++) {
			double t = B[i * c + q];
			for (size_t k = 0; k < i; k++) t -= A[i * n + k] * B[k * c + q];
			B[i * c + q] = t / A[i * n + i];
		}
		for (size_t i = n; i-- > 0;) {
			double t = B[i * c + q];
			for (size_t k = i + 1; k < n; k++) t -= A[k * n + i] * B[k * c + q];
			B[i * c + q] = t / A[i * n + i];
		}
	}
	return 0;
}

int mk_regions_transfer(const mk_regions *from, const double *Wf, const mk_regions *to, double *Wt, size_t ne)
{
	const size_t K = to->K;
	double *A = calloc(K * K, sizeof *A), *wt = malloc(ne * sizeof *wt);
	if (!A || !wt) { free(A); free(wt); return -1; }
	memset(Wt, 0, K * ne * sizeof *Wt);
	for (size_t j = 0; j < to->nt; j++) {
		double a = to->area[j];
		for (size_t i = 0; i < ne; i++) wt[i] = 0;
		for (uint32_t q = from->ptr[j]; q < from->ptr[j + 1]; q++)
			for (size_t i = 0; i < ne; i++) wt[i] += from->phi[q] * Wf[from->reg[q] * ne + i];
		for (uint32_t q = to->ptr[j]; q < to->ptr[j + 1]; q++) {
			size_t k = to->reg[q];
			double p = a * to->phi[q];
			for (uint32_t q2 = to->ptr[j]; q2 < to->ptr[j + 1]; q2++) A[k * K + to->reg[q2]] += p * to->phi[q2];
			for (size_t i = 0; i < ne; i++) Wt[k * ne + i] += p * wt[i];
		}
	}
	int rc = spd_solve_multi(A, Wt, K, ne);
	free(A); free(wt);
	return rc;
}

double mk_regions_penalty(const mk_regions *rg, double beta, double alpha, const double *W, size_t ne, double *g,
                          double *N)
{
	const size_t K = rg->K, nw = K * ne;
	double E = 0;
	for (size_t p = 0; p < rg->nadj; p++) {
		size_t k = rg->adj[2 * p], l = rg->adj[2 * p + 1];
		for (size_t i = 0; i < ne; i++) {
			double d = W[k * ne + i] - W[l * ne + i];
			E += beta * d * d;
			if (g) { g[k * ne + i] += beta * d; g[l * ne + i] -= beta * d; }
			if (N) {
				N[(k * ne + i) * nw + k * ne + i] += beta;
				N[(l * ne + i) * nw + l * ne + i] += beta;
				N[(k * ne + i) * nw + l * ne + i] -= beta;
				N[(l * ne + i) * nw + k * ne + i] -= beta;
			}
		}
	}
	for (size_t i = 0; i < ne; i++) {
		double mean = 0;
		for (size_t k = 0; k < K; k++) mean += W[k * ne + i];
		mean /= (double)K;
		for (size_t k = 0; k < K; k++) {
			double d = W[k * ne + i] - mean;
			E += alpha * d * d;
			if (g) g[k * ne + i] += alpha * d;
			if (N)
				for (size_t l = 0; l < K; l++)
					N[(k * ne + i) * nw + l * ne + i] += alpha * ((k == l) - 1.0 / (double)K);
		}
	}
	return E;
}
