/*
 * core.h - private layout of the solver objects, shared by model.c,
 * features.c, featspace.c, factor.c and solver.c. Not part of the API.
 *
 * Unknowns: the n = V + T columns of G are the V mesh vertices followed by
 * one fourth vertex per triangle (index V + j for triangle j). G acts on
 * one coordinate at a time; G is never stored: each of its rows (triangle
 * j, column c of T_j) has four entries that follow from V_j^{-1}, the
 * inverse of the reference tetrahedron's edge matrix, so applying G or G^T
 * is a loop over triangles. M = G^T G is stored for CHOLMOD.
 */
#ifndef MESHIK_CORE_H
#define MESHIK_CORE_H

#include <stdatomic.h>
#include <cholmod.h>

#include "internal.h"

struct meshik_model {
	atomic_int refcount;
	size_t nv, nt, ne, n;   /* vertices, triangles, examples, unknowns (nv + nt) */
	size_t ncomp;           /* connected components (of referenced vertices) */
	double *ref;            /* 3 nv */
	uint32_t *tri;          /* 3 nt */
	uint32_t *comp;         /* nv: component id, UINT32_MAX if unreferenced */
	double *vinv;           /* 9 nt: V_j^{-1}, row-major */
	cholmod_sparse *M;      /* G^T G, n x n, upper triangle stored (stype 1) */
	cholmod_sparse *Mfull;  /* the same, both triangles (for column extraction) */
	/* linear space: mean (9 nt) and dfeat (ne columns of 9 nt: f_i - mean) */
	double *mean, *dfeat;
	double lin_scale;       /* mean of |f_i - mean|^2: the penalty's unit */
	/* nonlinear space: per example i and triangle j, log R_ij (3) and S_ij (9) */
	double *logr, *sym;
	double bounds[6];
	double preprocess_ms;
	size_t memory;
};

struct meshik_factor {
	atomic_int refcount;
	meshik_model *model;
	uint32_t *handles;      /* sorted */
	size_t nh;
	double soft_weight;
	cholmod_factor *L;
	int *pinv;              /* inverse of L->Perm */
	meshik_factor_info info;
};

/* 3x3 helpers (rotation.c), row-major. */
void mk_mat3_mul(const double a[9], const double b[9], double out[9]);
double mk_mat3_det(const double a[9]);
int mk_mat3_inverse(const double a[9], double out[9]);
/* exp(v + d) ~= exp(v) exp(J d) for small d. */
void mk_rotation_right_jacobian(const double v[3], double J[9]);

/* features.c */
/* Edge matrix [p1-p0, p2-p0, p3-p0] (columns) of triangle j's tetrahedron
 * for positions pos (3 nv); the fourth vertex is computed from the normal.
 * Returns -1 if the triangle is degenerate. */
int mk_tet_edges(const double *pos, const uint32_t *t, double E[9]);
/* out (3 nt) = G x for one coordinate; x has n entries. */
void mk_apply_G(const meshik_model *m, const double *x, double *out);
/* out (n) = G^T y for one coordinate; y has 3 nt entries. */
void mk_apply_GT(const meshik_model *m, const double *y, double *out);
/* Builds M = G^T G (upper). NULL on allocation failure. */
cholmod_sparse *mk_build_M(const meshik_model *m, cholmod_common *c);

/* featspace.c: nonlinear/linear preprocessing from the examples' gradients
 * (feat: ne blocks of 9 nt). 0 or MESHIK_ENOMEM. */
int mk_featspace_init(meshik_model *m, const double *feat, meshik_error *err);

double mk_now_ms(void);
void mk_cholmod_start(cholmod_common *c);


/* factor.c: validates a handle set and returns a sorted copy in *sorted
 * (malloc'd). MESHIK_EHANDLES names the offending handle. */
int mk_check_handles(const meshik_model *m, const uint32_t *v, size_t count, uint32_t **sorted,
                     meshik_error *err);

/* Modifies f itself when the caller holds its only reference (no copy of
 * L). On failure f is unusable and must be released. */
int mk_factor_modify_in_place(meshik_factor *f, const uint32_t *vertices, size_t count, meshik_error *err);

#endif
