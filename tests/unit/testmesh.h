/*
 * testmesh.h - the generated bars and the solves that several C test
 * programs share (each tests/unit/test_*.c is a program of its own, so
 * everything here is static inline: a program pays only for what it uses).
 *
 *   - distances between poses and a model's bounding-box diagonal;
 *   - tm_bar: a generated bar's reference mesh (meshik_bar_generate);
 *   - the bar of length 4 and radius 0.5 bent and twisted into examples
 *     (test_vertex_only.c, test_cold.c, the drag tests);
 *   - the two-joint bar of length 6 (test_regions.c, test_region_drag.c);
 *   - the tip-ring drag (test_drag_frame.c, test_drag_response.c) and its
 *     reference solves: converged, and the exact pose at given weights.
 *
 * Arrays are malloc'd and owned by the caller (or freed by the *_free of
 * their struct). Nothing here checks: the programs' CHECKs do.
 */
#ifndef MESHIK_TESTMESH_H
#define MESHIK_TESTMESH_H
#include "meshik.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* --- distances -------------------------------------------------------------- */

/* The largest |a[i] - b[i]| over n values. */
static inline double tm_max_diff(const double *a, const double *b, size_t n)
{
	double e = 0;
	for (size_t i = 0; i < n; i++) e = fmax(e, fabs(a[i] - b[i]));
	return e;
}

/* The largest |a[i]| over n values. */
static inline double tm_max_abs(const double *a, size_t n)
{
	double e = 0;
	for (size_t i = 0; i < n; i++) e = fmax(e, fabs(a[i]));
	return e;
}

/* The largest distance between corresponding vertices of two poses of nv vertices. */
static inline double tm_max_dist(const double *a, const double *b, size_t nv)
{
	double m = 0;
	for (size_t v = 0; v < nv; v++) {
		double dx = a[3 * v] - b[3 * v], dy = a[3 * v + 1] - b[3 * v + 1], dz = a[3 * v + 2] - b[3 * v + 2];
		m = fmax(m, sqrt(dx * dx + dy * dy + dz * dz));
	}
	return m;
}

/* The diagonal of the model's reference bounding box (meshik_model_bounds). */
static inline double tm_model_diag(const meshik_model *m)
{
	double lo[3], hi[3];
	meshik_model_bounds(m, lo, hi);
	return sqrt((hi[0] - lo[0]) * (hi[0] - lo[0]) + (hi[1] - lo[1]) * (hi[1] - lo[1]) + (hi[2] - lo[2]) * (hi[2] - lo[2]));
}

/* --- a generated bar ------------------------------------------------------- */

/* A straight bar along x from 0 to length: seg segments of ring vertices. */
typedef struct tm_bar {
	size_t seg, ring, nv, nt;
	uint32_t *tri;
	double *ref;
} tm_bar;

static inline tm_bar tm_bar_make(size_t seg, size_t ring, double length, double radius)
{
	tm_bar b = {seg, ring, meshik_bar_vertex_count(seg, ring), meshik_bar_triangle_count(seg, ring), NULL, NULL};
	b.tri = malloc(3 * b.nt * sizeof(uint32_t));
	b.ref = malloc(3 * b.nv * sizeof(double));
	meshik_bar_generate(seg, ring, length, radius, 0, b.ref, b.tri);
	return b;
}

static inline void tm_bar_free(tm_bar *b)
{
	free(b->tri);
	free(b->ref);
}

/* A model of the bar with ne examples; NULL (and the reason printed as a
 * comment line) when the library refuses it. */
static inline meshik_model *tm_bar_model(const tm_bar *b, double **ex, size_t ne)
{
	meshik_model_desc d = {b->nv, b->nt, ne, b->ref, b->tri, (const double *const *)ex};
	meshik_error err;
	meshik_model *m = meshik_model_create(&d, &err);
	if (!m) printf("# model_create: %s\n", err.message);
	return m;
}

/* The first and the last ring (seg * ring + k) as handles at their places
 * in pose p: hv and hp hold 2 ring entries. Returns their count. */
static inline size_t tm_end_rings(size_t seg, size_t ring, const double *p, uint32_t *hv, double *hp)
{
	size_t nh = 0;
	for (size_t k = 0; k < ring; k++) hv[nh++] = (uint32_t)k;
	for (size_t k = 0; k < ring; k++) hv[nh++] = (uint32_t)(seg * ring + k);
	for (size_t k = 0; k < nh; k++) memcpy(hp + 3 * k, p + 3 * hv[k], 3 * sizeof(double));
	return nh;
}

/* --- the bar of length 4, radius 0.5, bent and twisted ------------------------ */

#define TM_BAR_LEN 4.0
#define TM_BAR_RAD 0.5

/* Its pose bent by bend (meshik_bar_generate's bend). */
static inline double *tm_bar_pose(size_t seg, size_t ring, double bend)
{
	double *p = malloc(3 * meshik_bar_vertex_count(seg, ring) * sizeof(double));
	meshik_bar_generate(seg, ring, TM_BAR_LEN, TM_BAR_RAD, bend, p, NULL);
	return p;
}

/* Bent by bend, then turned about x by twist * x / length: the tip by twist. */
static inline double *tm_bar_pose_twisted(size_t seg, size_t ring, double bend, double twist)
{
	size_t nv = meshik_bar_vertex_count(seg, ring);
	double *p = tm_bar_pose(seg, ring, bend);
	for (size_t v = 0; v < nv; v++) {
		double t = twist * p[3 * v] / TM_BAR_LEN, y = p[3 * v + 1], z = p[3 * v + 2];
		p[3 * v + 1] = cos(t) * y - sin(t) * z;
		p[3 * v + 2] = sin(t) * y + cos(t) * z;
	}
	return p;
}

/* --- the two-joint bar (regions) ---------------------------------------------- */

#define TM_JOINT_LEN 6.0
#define TM_JOINT_RAD 0.3

static inline tm_bar tm_joint_bar(size_t seg, size_t ring)
{
	return tm_bar_make(seg, ring, TM_JOINT_LEN, TM_JOINT_RAD);
}

/* Heading of the centre line at arclength s: the middle (s = LEN/2) keeps
 * its place; joint 1 (around s = 1.2) turns the first part by a1, joint 2
 * (around s = LEN - 1.2) the last part by a2, both about z, each over a
 * zone of half-width 0.4 (a circular arc). */
static inline double tm_joint_heading(double s, double a1, double a2)
{
	const double h = 0.4, j1 = 1.2, j2 = TM_JOINT_LEN - 1.2;
	double t1 = fmin(fmax((j1 + h - s) / (2 * h), 0), 1), t2 = fmin(fmax((s - (j2 - h)) / (2 * h), 0), 1);
	return -a1 * t1 + a2 * t2;
}

/* The straight bar bent at its joints: (x, y, z) -> c(x) + y n(x) + z e_z. */
static inline double *tm_joint_pose(const tm_bar *b, double a1, double a2)
{
	const double len = TM_JOINT_LEN;
	double *p = malloc(3 * b->nv * sizeof(double));
	for (size_t v = 0; v < b->nv; v++) {
		double x = b->ref[3 * v], cx = len / 2, cy = 0;
		const int n = 4000;
		double ds = (x - len / 2) / n;
		for (int i = 0; i < n; i++) { /* midpoint rule from the middle */
			double ph = tm_joint_heading(len / 2 + (i + 0.5) * ds, a1, a2);
			cx += cos(ph) * ds;
			cy += sin(ph) * ds;
		}
		double ph = tm_joint_heading(x, a1, a2);
		p[3 * v] = cx - sin(ph) * b->ref[3 * v + 1];
		p[3 * v + 1] = cy + cos(ph) * b->ref[3 * v + 1];
		p[3 * v + 2] = b->ref[3 * v + 2];
	}
	return p;
}

/* Handles: both cap centres, two vertices of each end ring, three of the
 * middle ring (9; hv holds them). Returns their count. */
static inline size_t tm_joint_handles(const tm_bar *b, uint32_t *hv)
{
	size_t n = 0, r = b->ring, mid = b->seg / 2;
	hv[n++] = (uint32_t)((b->seg + 1) * r);
	hv[n++] = (uint32_t)((b->seg + 1) * r + 1);
	hv[n++] = 0; hv[n++] = (uint32_t)(r / 2);
	hv[n++] = (uint32_t)(b->seg * r); hv[n++] = (uint32_t)(b->seg * r + r / 2);
	for (size_t k = 0; k < 3; k++) hv[n++] = (uint32_t)(mid * r + k * r / 3);
	return n;
}

/* --- reference solves ---------------------------------------------------------- */

/* The converged answer for the handles (hv, hp): a cold solve with every
 * tolerance but the step's off. w may be NULL. 0 or the library's error. */
static inline int tm_converged_solve(meshik_model *m, const uint32_t *hv, const double *hp, size_t nh, double *x,
                                     double *w)
{
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.position_tolerance = 0;
	o.energy_tolerance = 0;
	o.step_tolerance = 1e-13;
	o.max_iterations = 200;
	meshik_solver *c = meshik_solver_create(m, &o, NULL);
	int rc = meshik_solver_set_handles(c, hv, hp, nh, NULL) | meshik_solver_solve(c, x, w, NULL, NULL);
	meshik_solver_destroy(c);
	return rc;
}

/* How far the pose x is from the exact optimum at weights w: a solve
 * warm-started at (x, w) begins with a full iteration, whose pose is the
 * exact solve at w; with max_iterations 1 it stops there (the answer is
 * that pose, or its linear update by a step below the step tolerance).
 * The largest coordinate difference; a failure is or'ed into *rc. */
static inline double tm_distance_to_exact(meshik_model *m, size_t nv, const uint32_t *hv, const double *hp, size_t nh,
                                          const double *x, const double *w, int *rc)
{
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.max_iterations = 1;
	meshik_solver *e = meshik_solver_create(m, &o, NULL);
	double *xe = malloc(3 * nv * sizeof(double));
	*rc |= meshik_solver_set_handles(e, hv, hp, nh, NULL) | meshik_solver_set_warm_start(e, x, w, NULL) |
	       meshik_solver_solve(e, xe, NULL, NULL, NULL);
	double d = tm_max_diff(x, xe, 3 * nv);
	free(xe);
	meshik_solver_destroy(e);
	return d;
}

/* --- the tip-ring drag ------------------------------------------------------------ */

/* The drag of test_drag_frame.c and test_drag_response.c: the 4 x 0.5 bar
 * learnt from three bends (0, pi/2, -pi/3), started at a bend of pi/5 and
 * held by both end rings; a frame moves the tip ring. ring <= 8. */
typedef struct tm_drag {
	tm_bar b;
	double *ex[3], *start;
	meshik_model *m;
	uint32_t hv[16];
	double hp[48];
	size_t nh;
} tm_drag;

static inline void tm_drag_make(tm_drag *d, size_t seg, size_t ring)
{
	const double pi = 3.14159265358979323846;
	d->b = tm_bar_make(seg, ring, TM_BAR_LEN, TM_BAR_RAD);
	d->ex[0] = tm_bar_pose(seg, ring, 0);
	d->ex[1] = tm_bar_pose(seg, ring, pi / 2);
	d->ex[2] = tm_bar_pose(seg, ring, -pi / 3);
	d->start = tm_bar_pose(seg, ring, pi / 5);
	meshik_model_desc md = {d->b.nv, d->b.nt, 3, d->b.ref, d->b.tri, (const double *const *)d->ex};
	d->m = meshik_model_create(&md, NULL);
	d->nh = tm_end_rings(seg, ring, d->start, d->hv, d->hp);
}

/* The tip ring (the handles after the first ring) up by t and sideways
 * by t / 2 from its start. */
static inline void tm_drag_move(tm_drag *d, double t)
{
	for (size_t k = d->b.ring; k < d->nh; k++) {
		d->hp[3 * k + 1] = d->start[3 * d->hv[k] + 1] + t;
		d->hp[3 * k + 2] = d->start[3 * d->hv[k] + 2] + 0.5 * t;
	}
}

static inline void tm_drag_free(tm_drag *d)
{
	meshik_model_release(d->m);
	free(d->start);
	for (int i = 0; i < 3; i++) free(d->ex[i]);
	tm_bar_free(&d->b);
}

#endif
