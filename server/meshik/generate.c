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

void meshik_bar_generate(size_t segments, size_t ring, double length, double radius,
                         double bend_angle, double *positions, uint32_t *triangles)
{
	const double pi = 3.14159265358979323846;
	for (size_t k = 0; k <= segments; k++) {
		double c[3], t[3], n[3];
		bar_frame(length * (double)k / (double)segments, length, bend_angle, c, t, n);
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
	bar_frame(0, length, bend_angle, c, t, n);
	for (int d = 0; d < 3; d++) positions[3 * cap0 + d] = c[d];
	bar_frame(length, length, bend_angle, c, t, n);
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
