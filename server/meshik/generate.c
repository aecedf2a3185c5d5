/*
 * generate.c - generated example meshes, for tests and the built-in demo.
 *
 * The bar is a closed tube whose centre line is either straight or bent
 * into a circular arc of the same length. Every ring stays perpendicular to
 * the centre line, so the bent bar's edges along the tube keep their length
 * on the centre line and stretch/compress by at most radius * curvature on
 * the outside/inside: a model made of several bends is a clean test of the
 * nonlinear feature space (rotations interpolated, lengths kept) against the
 * linear one (which averages the gradients and so shrinks the bar).
 * The jointed bar (the demo's "finger") bends only at a few joints, each
 * an arc over a short stretch, and is straight between them: an example
 * space with more than one degree of freedom. Both share write_bar, so
 * they have one vertex order and one set of triangles.
 */
#include "meshik.h"

#include <math.h>

size_t meshik_bar_vertex_count(size_t segments, size_t ring)
{
	return (segments + 1) * ring + 2;
}

size_t meshik_bar_triangle_count(size_t segments, size_t ring)
{
	return 2 * segments * ring + 2 * ring;
}

/* The centre-line point and frame at arc length s: point c, tangent t,
 * and the in-plane normal n (the y-like axis); z stays (0,0,1). */
static void bar_frame(double s, double length, double bend, double c[3], double t[3], double n[3])
{
	if (fabs(bend) < 1e-12) {
		c[0] = s; c[1] = 0; c[2] = 0;
		t[0] = 1; t[1] = 0; t[2] = 0;
		n[0] = 0; n[1] = 1; n[2] = 0;
		return;
	}
	double radius = length / bend; /* arc of angle `bend` and length `length` */
	double a = s / radius;
	c[0] = radius * sin(a);
	c[1] = radius * (1 - cos(a));
	c[2] = 0;
	t[0] = cos(a); t[1] = sin(a); t[2] = 0;
	n[0] = -sin(a); n[1] = cos(a); n[2] = 0;
}

typedef void (*frame_fn)(double s, const void *ctx, double c[3], double t[3], double n[3]);

typedef struct arc_bar {
	double length, bend;
} arc_bar;

static void arc_frame(double s, const void *ctx, double c[3], double t[3], double n[3])
{
	const arc_bar *a = ctx;
	bar_frame(s, a->length, a->bend, c, t, n);
}

/* Rings perpendicular to the centre line given by `frame`, the end caps,
 * and (if triangles is not NULL) the connectivity shared by every bar. */
static void write_bar(size_t segments, size_t ring, double length, double radius, frame_fn frame, const void *ctx,
                      double *positions, uint32_t *triangles)
{
	const double pi = 3.14159265358979323846;
	for (size_t k = 0; k <= segments; k++) {
		double c[3], t[3], n[3];
		frame(length * (double)k / (double)segments, ctx, c, t, n);
		for (size_t i = 0; i < ring; i++) {
			double phi = 2 * pi * (double)i / (double)ring;
			double cy = radius * cos(phi), cz = radius * sin(phi);
			double *p = positions + 3 * (k * ring + i);
			p[0] = c[0] + cy * n[0];
			p[1] = c[1] + cy * n[1];
			p[2] = c[2] + cz;
		}
	}
	double c[3], t[3], n[3];
	size_t cap0 = (segments + 1) * ring, cap1 = cap0 + 1;
	frame(0, ctx, c, t, n);
	for (int d = 0; d < 3; d++) positions[3 * cap0 + d] = c[d];
	frame(length, ctx, c, t, n);
	for (int d = 0; d < 3; d++) positions[3 * cap1 + d] = c[d];
	if (!triangles)
		return;
	uint32_t *f = triangles;
	for (size_t k = 0; k < segments; k++) {
		for (size_t i = 0; i < ring; i++) {
			uint32_t a = (uint32_t)(k * ring + i), b = (uint32_t)(k * ring + (i + 1) % ring);
			uint32_t a2 = (uint32_t)(a + ring), b2 = (uint32_t)(b + ring);
			/* outward-facing: the ring runs counter-clockwise seen from -x */
			*f++ = a; *f++ = a2; *f++ = b2;
			*f++ = a; *f++ = b2; *f++ = b;
		}
	}
	for (size_t i = 0; i < ring; i++) {
		uint32_t a = (uint32_t)i, b = (uint32_t)((i + 1) % ring);
		*f++ = (uint32_t)cap0; *f++ = a; *f++ = b;
		uint32_t a2 = (uint32_t)(segments * ring + i), b2 = (uint32_t)(segments * ring + (i + 1) % ring);
		*f++ = (uint32_t)cap1; *f++ = b2; *f++ = a2;
	}
}

void meshik_bar_generate(size_t segments, size_t ring, double length, double radius,
                         double bend_angle, double *positions, uint32_t *triangles)
{
	arc_bar a = {length, bend_angle};
	write_bar(segments, ring, length, radius, arc_frame, &a, positions, triangles);
}

/* A centre line whose heading turns by angle[i] evenly over
 * [at[i] - width/2, at[i] + width/2] and is straight elsewhere: the heading
 * is piecewise linear in s, so the line is made of exact arcs and
 * straight pieces, integrated piece by piece. */
typedef struct jointed_bar {
	size_t joints;
	const double *at, *angle;
	double width;
} jointed_bar;

static double joint_heading(const jointed_bar *b, double s)
{
	double h = 0;
	for (size_t i = 0; i < b->joints; i++) {
		double u = (s - (b->at[i] - b->width / 2)) / b->width;
		h += b->angle[i] * fmin(1, fmax(0, u));
	}
	return h;
}

static void jointed_frame(double s, const void *ctx, double c[3], double t[3], double n[3])
{
	const jointed_bar *b = ctx;
	double x = 0, y = 0, s0 = 0;
	while (s0 < s) {
		/* the next breakpoint (a joint's start or end) after s0, or s */
		double s1 = s;
		for (size_t i = 0; i < b->joints; i++) {
			double e[2] = {b->at[i] - b->width / 2, b->at[i] + b->width / 2};
			for (int k = 0; k < 2; k++)
				if (e[k] > s0 && e[k] < s1) s1 = e[k];
		}
		double h0 = joint_heading(b, s0), h1 = joint_heading(b, s1);
		if (fabs(h1 - h0) < 1e-12) {
			x += (s1 - s0) * cos(h0);
			y += (s1 - s0) * sin(h0);
		} else { /* an arc of curvature (h1 - h0) / (s1 - s0) */
			double k = (h1 - h0) / (s1 - s0);
			x += (sin(h1) - sin(h0)) / k;
			y += (cos(h0) - cos(h1)) / k;
		}
		s0 = s1;
	}
	double h = joint_heading(b, s);
	c[0] = x; c[1] = y; c[2] = 0;
	t[0] = cos(h); t[1] = sin(h); t[2] = 0;
	n[0] = -sin(h); n[1] = cos(h); n[2] = 0;
}

void meshik_jointed_bar_generate(size_t segments, size_t ring, double length, double radius, size_t joints,
                                 const double *joint_at, const double *joint_angle, double joint_width,
                                 double *positions, uint32_t *triangles)
{
	jointed_bar b = {joints, joint_at, joint_angle, joint_width};
	write_bar(segments, ring, length, radius, jointed_frame, &b, positions, triangles);
}
