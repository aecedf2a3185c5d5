/*
 * mirror.c - the mirror map of a mesh across its symmetry plane (DESIGN.md,
 * "Mirror map").
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "util.h"

typedef struct grid_entry {
	uint64_t key;
	uint32_t vertex;
} grid_entry;

typedef struct grid {
	grid_entry *e;
	size_t n;
	double lo[3], cell;
} grid;

static int64_t cell_of(const grid *g, const double *p, int r)
{
	return (int64_t)floor((p[r] - g->lo[r]) / g->cell);
}

static uint64_t key_of(int64_t x, int64_t y, int64_t z)
{
	/* 21 bits each, offset so that the neighbours of cell 0 stay positive */
	return ((uint64_t)(x + 2) & 0x1FFFFF) << 42 | ((uint64_t)(y + 2) & 0x1FFFFF) << 21 |
	       ((uint64_t)(z + 2) & 0x1FFFFF);
}

static int cmp_entry(const void *a, const void *b)
{
	uint64_t x = ((const grid_entry *)a)->key, y = ((const grid_entry *)b)->key;
	return x < y ? -1 : x > y;
}

static int grid_build(grid *g, const double *pos, size_t nv, double cell)
{
	g->e = malloc((nv + 1) * sizeof *g->e);
	if (!g->e)
		return -1;
	g->n = nv;
	g->cell = cell;
	for (int r = 0; r < 3; r++) {
		g->lo[r] = INFINITY;
		for (size_t v = 0; v < nv; v++)
			g->lo[r] = fmin(g->lo[r], pos[3 * v + r]);
	}
	for (size_t v = 0; v < nv; v++) {
		const double *p = pos + 3 * v;
		g->e[v].key = key_of(cell_of(g, p, 0), cell_of(g, p, 1), cell_of(g, p, 2));
		g->e[v].vertex = (uint32_t)v;
	}
	qsort(g->e, nv, sizeof *g->e, cmp_entry);
	return 0;
}

/* The vertex nearest to q within tol, or -1; *dist its distance. */
static long long grid_nearest(const grid *g, const double *pos, const double *q, double tol,
                              double *dist)
{
	long long best = -1;
	double bd = tol * tol;
	int64_t c[3] = {cell_of(g, q, 0), cell_of(g, q, 1), cell_of(g, q, 2)};
	for (int dx = -1; dx <= 1; dx++)
		for (int dy = -1; dy <= 1; dy++)
			for (int dz = -1; dz <= 1; dz++) {
				if (c[0] + dx < -2 || c[1] + dy < -2 || c[2] + dz < -2 ||
				    c[0] + dx > 0x1FFFF0 || c[1] + dy > 0x1FFFF0 || c[2] + dz > 0x1FFFF0)
					continue;
				uint64_t k = key_of(c[0] + dx, c[1] + dy, c[2] + dz);
				size_t lo = 0, hi = g->n;
				while (lo < hi) {
					size_t mid = lo + (hi - lo) / 2;
					if (g->e[mid].key < k)
						lo = mid + 1;
					else
						hi = mid;
				}
				for (size_t i = lo; i < g->n && g->e[i].key == k; i++) {
					const double *p = pos + 3 * (size_t)g->e[i].vertex;
					double d2 = 0;
					for (int r = 0; r < 3; r++)
						d2 += (p[r] - q[r]) * (p[r] - q[r]);
					if (d2 <= bd && (best < 0 || d2 < bd || g->e[i].vertex < best)) {
						bd = d2;
						best = g->e[i].vertex;
					}
				}
			}
	*dist = sqrt(bd);
	return best;
}

/* Eigenvectors of the symmetric 3 x 3 matrix A (columns of V), by Jacobi. */
static void eigen3(double A[3][3], double V[3][3])
{
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			V[i][j] = i == j;
	for (int sweep = 0; sweep < 50; sweep++) {
		double off = fabs(A[0][1]) + fabs(A[0][2]) + fabs(A[1][2]);
		if (off < 1e-300)
			break;
		for (int p = 0; p < 2; p++)
			for (int q = p + 1; q < 3; q++) {
				if (fabs(A[p][q]) < 1e-300)
					continue;
				double th = 0.5 * atan2(2 * A[p][q], A[q][q] - A[p][p]);
				double c = cos(th), s = sin(th);
				for (int k = 0; k < 3; k++) {
					double akp = A[k][p], akq = A[k][q];
					A[k][p] = c * akp - s * akq;
					A[k][q] = s * akp + c * akq;
				}
				for (int k = 0; k < 3; k++) {
					double apk = A[p][k], aqk = A[q][k];
					A[p][k] = c * apk - s * aqk;
					A[q][k] = s * apk + c * aqk;
				}
				for (int k = 0; k < 3; k++) {
					double vkp = V[k][p], vkq = V[k][q];
					V[k][p] = c * vkp - s * vkq;
					V[k][q] = s * vkp + c * vkq;
				}
			}
	}
}

/* Matches every vertex across the plane (point c, unit normal n). */
static size_t match(const grid *g, const double *pos, size_t nv, const double *c,
                    const double *n, double tol, int32_t *map, double *err_sum, double *err_max)
{
	size_t matched = 0;
	*err_sum = *err_max = 0;
	for (size_t v = 0; v < nv; v++) {
		const double *p = pos + 3 * v;
		double t = 0, q[3], dist;
		for (int r = 0; r < 3; r++)
			t += (p[r] - c[r]) * n[r];
		for (int r = 0; r < 3; r++)
			q[r] = p[r] - 2 * t * n[r];
		long long m = grid_nearest(g, pos, q, tol, &dist);
		map[v] = (int32_t)m;
		if (m >= 0) {
			matched++;
			*err_sum += dist;
			*err_max = fmax(*err_max, dist);
		}
	}
	return matched;
}

/* Centroid c, principal axes (columns of V) and bounding-box diagonal. */
static double principal_axes(const double *pos, size_t nv, double c[3], double V[3][3])
{
	double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
	double A[3][3] = {{0}};
	c[0] = c[1] = c[2] = 0;
	for (size_t v = 0; v < nv; v++)
		for (int r = 0; r < 3; r++) {
			lo[r] = fmin(lo[r], pos[3 * v + r]);
			hi[r] = fmax(hi[r], pos[3 * v + r]);
			c[r] += pos[3 * v + r] / (double)nv;
		}
	for (size_t v = 0; v < nv; v++)
		for (int i = 0; i < 3; i++)
			for (int j = 0; j < 3; j++)
				A[i][j] += (pos[3 * v + i] - c[i]) * (pos[3 * v + j] - c[j]);
	eigen3(A, V);
	double diag = 0;
	for (int r = 0; r < 3; r++)
		diag += (hi[r] - lo[r]) * (hi[r] - lo[r]);
	return sqrt(diag);
}

/* The candidate normal matching the most vertices (then the least total
 * error) into n, its map into best. */
static void best_normal(const grid *g, const double *pos, size_t nv, const double *c,
                        double V[3][3], double tol, int32_t *map, int32_t *best, double n[3])
{
	double cand[6][3];
	for (int k = 0; k < 3; k++)
		for (int r = 0; r < 3; r++) {
			cand[k][r] = V[r][k];
			cand[3 + k][r] = r == k;
		}
	size_t best_matched = 0;
	double best_err = INFINITY, esum, emax;
	n[0] = 1;
	n[1] = n[2] = 0;
	for (int k = 0; k < 6; k++) {
		size_t m = match(g, pos, nv, c, cand[k], tol, map, &esum, &emax);
		if (m > best_matched || (m == best_matched && esum < best_err)) {
			best_matched = m;
			best_err = esum;
			memcpy(n, cand[k], 3 * sizeof *n);
			memcpy(best, map, nv * sizeof *map);
		}
	}
}

/* Moves c along n to the mean of the matched pairs' midpoints. */
static void centre_plane(const double *pos, size_t nv, const int32_t *map, const double *n,
                         double c[3])
{
	double shift = 0;
	size_t pairs = 0;
	for (size_t v = 0; v < nv; v++)
		if (map[v] >= 0) {
			for (int r = 0; r < 3; r++)
				shift += (0.5 * (pos[3 * v + r] + pos[3 * (size_t)map[v] + r]) - c[r]) * n[r];
			pairs++;
		}
	if (pairs)
		for (int r = 0; r < 3; r++)
			c[r] += shift / (double)pairs * n[r];
}

int mkd_mirror_map(const double *pos, size_t nv, double rel_tol, mkd_mirror *out)
{
	memset(out, 0, sizeof *out);
	double c[3], V[3][3], n[3], esum;
	double diag = principal_axes(pos, nv, c, V);
	double tol = rel_tol * (diag > 0 ? diag : 1);
	grid g = {0};
	int32_t *map = malloc((nv + 1) * sizeof *map), *best = malloc((nv + 1) * sizeof *best);
	if (!map || !best || grid_build(&g, pos, nv, tol)) {
		free(map);
		free(best);
		free(g.e);
		return -1;
	}
	for (size_t v = 0; v < nv; v++)
		best[v] = -1;
	best_normal(&g, pos, nv, c, V, tol, map, best, n);
	centre_plane(pos, nv, best, n, c);
	out->matched = match(&g, pos, nv, c, n, tol, best, &esum, &out->max_error);
	out->map = best;
	memcpy(out->point, c, sizeof c);
	memcpy(out->normal, n, sizeof n);
	out->tolerance = tol;
	out->diagonal = diag;
	free(map);
	free(g.e);
	return 0;
}
