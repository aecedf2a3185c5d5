/*
 * rotation.c - 3x3 polar decomposition, rotation log and exp.
 *
 * The nonlinear feature space blends rotations through their logarithms, so
 * these three functions must be right everywhere the data can take them:
 *
 *  - Polar decomposition A = R S goes through an SVD computed from the
 *    Jacobi eigen-decomposition of A^T A (V, sorted), B = A V, and a
 *    Gram-Schmidt basis of B's columns completed by a cross product. The
 *    cross product makes U a proper rotation, so R = U V^T always has
 *    det +1; a reflection in A shows up as a negative third singular value,
 *    i.e. in S, where linear blending handles it. Rank-deficient columns
 *    are completed with an arbitrary perpendicular, so R stays orthonormal
 *    for singular A. S is then R^T A, so R S reproduces A to rounding.
 *  - The log goes through the unit quaternion of R (Shepperd's method picks
 *    the largest of w, x, y, z to divide by), then angle = 2 atan2(|q_v|, w)
 *    with w >= 0: no acos/asin near their singular points, so it is stable
 *    near 0 and near pi.
 *  - exp is Rodrigues' formula with the half-angle form of 1 - cos and
 *    Taylor series near 0.
 */
#include "core.h"

#include <math.h>
#include <string.h>

void mk_mat3_mul(const double a[9], const double b[9], double out[9])
{
	double r[9];
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			r[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
	memcpy(out, r, sizeof r);
}

double mk_mat3_det(const double a[9])
{
	return a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6]) +
	       a[2] * (a[3] * a[7] - a[4] * a[6]);
}

int mk_mat3_inverse(const double a[9], double out[9])
{
	double det = mk_mat3_det(a);
	if (!(fabs(det) > 0) || !isfinite(det))
		return -1;
	double inv = 1.0 / det;
	double r[9] = {
		(a[4] * a[8] - a[5] * a[7]) * inv, (a[2] * a[7] - a[1] * a[8]) * inv, (a[1] * a[5] - a[2] * a[4]) * inv,
		(a[5] * a[6] - a[3] * a[8]) * inv, (a[0] * a[8] - a[2] * a[6]) * inv, (a[2] * a[3] - a[0] * a[5]) * inv,
		(a[3] * a[7] - a[4] * a[6]) * inv, (a[1] * a[6] - a[0] * a[7]) * inv, (a[0] * a[4] - a[1] * a[3]) * inv,
	};
	memcpy(out, r, sizeof r);
	return 0;
}

/* Cyclic Jacobi on a symmetric 3x3 S: on return S's diagonal holds the
 * eigenvalues and V (row-major, eigenvectors in columns) the vectors. */
static void jacobi_eigen3(double S[9], double V[9])
{
	static const double I[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
	memcpy(V, I, sizeof I);
	for (int sweep = 0; sweep < 60; sweep++) {
		double off = S[1] * S[1] + S[2] * S[2] + S[5] * S[5];
		double diag = S[0] * S[0] + S[4] * S[4] + S[8] * S[8];
		if (off <= 1e-34 * diag || off == 0)
			break;
		static const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
		for (int k = 0; k < 3; k++) {
			int p = pairs[k][0], q = pairs[k][1];
			double apq = S[3 * p + q];
			if (apq == 0)
				continue;
			double app = S[3 * p + p], aqq = S[3 * q + q];
			double theta = (aqq - app) / (2 * apq);
			double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1));
			double c = 1 / sqrt(t * t + 1), s = t * c;
			/* S <- J^T S J with J the rotation in the (p, q) plane */
			for (int r = 0; r < 3; r++) {
				double srp = S[3 * r + p], srq = S[3 * r + q];
				S[3 * r + p] = c * srp - s * srq;
				S[3 * r + q] = s * srp + c * srq;
			}
			for (int r = 0; r < 3; r++) {
				double spr = S[3 * p + r], sqr = S[3 * q + r];
				S[3 * p + r] = c * spr - s * sqr;
				S[3 * q + r] = s * spr + c * sqr;
			}
			for (int r = 0; r < 3; r++) {
				double vrp = V[3 * r + p], vrq = V[3 * r + q];
				V[3 * r + p] = c * vrp - s * vrq;
				V[3 * r + q] = s * vrp + c * vrq;
			}
		}
	}
}

static double dot3(const double a[3], const double b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static void cross3(const double a[3], const double b[3], double c[3])
{
	c[0] = a[1] * b[2] - a[2] * b[1];
	c[1] = a[2] * b[0] - a[0] * b[2];
	c[2] = a[0] * b[1] - a[1] * b[0];
}

/* A unit vector perpendicular to unit u. */
static void any_perpendicular(const double u[3], double out[3])
{
	double e[3] = {0, 0, 0};
	int m = fabs(u[0]) <= fabs(u[1]) ? (fabs(u[0]) <= fabs(u[2]) ? 0 : 2) : (fabs(u[1]) <= fabs(u[2]) ? 1 : 2);
	e[m] = 1;
	cross3(u, e, out);
	double n = sqrt(dot3(out, out));
	for (int i = 0; i < 3; i++) out[i] /= n;
}

void meshik_polar(const double A[9], double R[9], double S[9])
{
	double ata[9], V[9];
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			ata[3 * i + j] = A[i] * A[j] + A[3 + i] * A[3 + j] + A[6 + i] * A[6 + j];
	jacobi_eigen3(ata, V);
	/* sort eigenpairs by decreasing eigenvalue */
	int order[3] = {0, 1, 2};
	double ev[3] = {ata[0], ata[4], ata[8]};
	for (int i = 0; i < 2; i++)
		for (int j = i + 1; j < 3; j++)
			if (ev[order[j]] > ev[order[i]]) { int t = order[i]; order[i] = order[j]; order[j] = t; }
	double v[3][3]; /* v[k] = k-th eigenvector */
	for (int k = 0; k < 3; k++)
		for (int r = 0; r < 3; r++)
			v[k][r] = V[3 * r + order[k]];
	double c[3];
	cross3(v[0], v[1], c);
	if (dot3(c, v[2]) < 0)
		for (int r = 0; r < 3; r++) v[2][r] = -v[2][r];
	/* b_k = A v_k */
	double b[3][3], u[3][3];
	for (int k = 0; k < 3; k++)
		for (int r = 0; r < 3; r++)
			b[k][r] = A[3 * r] * v[k][0] + A[3 * r + 1] * v[k][1] + A[3 * r + 2] * v[k][2];
	double n0 = sqrt(dot3(b[0], b[0]));
	double scale = 0;
	for (int i = 0; i < 9; i++) scale = fmax(scale, fabs(A[i]));
	if (!(n0 > 1e-300) || !(n0 > 1e-14 * scale)) {
		static const double I[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
		memcpy(R, I, sizeof I);
		memcpy(S, A, 9 * sizeof(double));
		return;
	}
	for (int r = 0; r < 3; r++) u[0][r] = b[0][r] / n0;
	double p = dot3(u[0], b[1]);
	for (int r = 0; r < 3; r++) u[1][r] = b[1][r] - p * u[0][r];
	double n1 = sqrt(dot3(u[1], u[1]));
	if (n1 > 1e-13 * n0) {
		for (int r = 0; r < 3; r++) u[1][r] /= n1;
	} else {
		any_perpendicular(u[0], u[1]);
	}
	cross3(u[0], u[1], u[2]);
	/* R = U V^T = sum_k u_k v_k^T */
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			R[3 * i + j] = u[0][i] * v[0][j] + u[1][i] * v[1][j] + u[2][i] * v[2][j];
	/* S = R^T A */
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			S[3 * i + j] = R[i] * A[j] + R[3 + i] * A[3 + j] + R[6 + i] * A[6 + j];
}

void meshik_rotation_log(const double R[9], double v[3])
{
	double q[4]; /* w, x, y, z */
	double tr = R[0] + R[4] + R[8];
	if (tr >= R[0] && tr >= R[4] && tr >= R[8]) {
		double s = sqrt(fmax(1 + tr, 0)) * 2; /* 4w */
		q[0] = s / 4;
		q[1] = (R[7] - R[5]) / s;
		q[2] = (R[2] - R[6]) / s;
		q[3] = (R[3] - R[1]) / s;
	} else if (R[0] >= R[4] && R[0] >= R[8]) {
		double s = sqrt(fmax(1 + R[0] - R[4] - R[8], 0)) * 2; /* 4x */
		q[0] = (R[7] - R[5]) / s;
		q[1] = s / 4;
		q[2] = (R[1] + R[3]) / s;
		q[3] = (R[2] + R[6]) / s;
	} else if (R[4] >= R[8]) {
		double s = sqrt(fmax(1 + R[4] - R[0] - R[8], 0)) * 2; /* 4y */
		q[0] = (R[2] - R[6]) / s;
		q[1] = (R[1] + R[3]) / s;
		q[2] = s / 4;
		q[3] = (R[5] + R[7]) / s;
	} else {
		double s = sqrt(fmax(1 + R[8] - R[0] - R[4], 0)) * 2; /* 4z */
		q[0] = (R[3] - R[1]) / s;
		q[1] = (R[2] + R[6]) / s;
		q[2] = (R[5] + R[7]) / s;
		q[3] = s / 4;
	}
	double norm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
	for (int i = 0; i < 4; i++) q[i] /= norm;
	if (q[0] < 0)
		for (int i = 0; i < 4; i++) q[i] = -q[i];
	double s = sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
	double f;
	if (s < 1e-8)
		f = 2 / q[0] * (1 - s * s / (3 * q[0] * q[0])); /* angle / s, Taylor */
	else
		f = 2 * atan2(s, q[0]) / s;
	v[0] = q[1] * f;
	v[1] = q[2] * f;
	v[2] = q[3] * f;
}

void mk_rotation_exp_jacobian(const double v[3], double R[9], double J[9])
{
	/* Rodrigues' exp(v) = I + a [v]x + b [v]x^2 and J = I - c1 [v]x + c2 [v]x^2,
	 * with one sincos of the half angle (series for small angles) */
	double t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
	double t = sqrt(t2);
	double a, b, c1, c2;
	if (t < 1e-3) {
		if (t < 1e-4) {
			a = 1 - t2 / 6 * (1 - t2 / 20);
			b = 0.5 * (1 - t2 / 12 * (1 - t2 / 30));
		} else {
			a = sin(t) / t;
			double h = sin(t / 2) / t;
			b = 2 * h * h;
		}
		c1 = 0.5 - t2 / 24 * (1 - t2 / 30);
		c2 = 1.0 / 6 - t2 / 120 * (1 - t2 / 42);
	} else {
		/* one sincos of the half angle: sin t = 2 sin(t/2) cos(t/2) */
		double sh, ch;
		sincos(0.5 * t, &sh, &ch);
		double st = 2 * sh * ch, h = sh / t;
		a = st / t;
		b = 2 * h * h;
		c1 = b;
		c2 = (t - st) / (t2 * t);
	}
	double x = v[0], y = v[1], z = v[2];
	double xx = x * x - t2, yy = y * y - t2, zz = z * z - t2, xy = x * y, xz = x * z, yz = y * z;
	R[0] = 1 + b * xx;  R[1] = -a * z + b * xy; R[2] = a * y + b * xz;
	R[3] = a * z + b * xy; R[4] = 1 + b * yy;  R[5] = -a * x + b * yz;
	R[6] = -a * y + b * xz; R[7] = a * x + b * yz; R[8] = 1 + b * zz;
	if (!J) return;
	J[0] = 1 + c2 * xx;  J[1] = c1 * z + c2 * xy;  J[2] = -c1 * y + c2 * xz;
	J[3] = -c1 * z + c2 * xy; J[4] = 1 + c2 * yy;  J[5] = c1 * x + c2 * yz;
	J[6] = c1 * y + c2 * xz; J[7] = -c1 * x + c2 * yz; J[8] = 1 + c2 * zz;
}

void meshik_rotation_exp(const double v[3], double R[9])
{
	mk_rotation_exp_jacobian(v, R, NULL);
}
