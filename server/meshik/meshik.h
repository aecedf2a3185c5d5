/*
 * meshik.h - Mesh-Based Inverse Kinematics (Sumner, Zwicker, Gotsman,
 * Popovic, SIGGRAPH 2005) as a C library.
 *
 * One public header. The library knows nothing of HTTP or files other than
 * the mesh readers below. Objects:
 *
 *   meshik_mesh    a triangle mesh read from OBJ or OFF (plain arrays).
 *   meshik_model   a reference mesh and its example poses, preprocessed once
 *                  (deformation gradients, the sparse operator G, the polar
 *                  decompositions and rotation logs). Immutable after
 *                  creation and safe to share read-only between threads.
 *                  Reference counted.
 *   meshik_factor  a sparse Cholesky factorization of the free-vertex system
 *                  for one handle set of one model. Immutable after creation
 *                  and safe to share read-only between threads (a cache can
 *                  hand one factor to many solvers). Reference counted.
 *   meshik_solver  one posing session: mode, handle set and positions, the
 *                  factor in use and the warm-start state (weights, pose,
 *                  the m x m Gauss-Newton matrix in w). Not thread-safe;
 *                  distinct solvers are safe on distinct threads.
 *   meshik_workspace  the work space of a solve (buffers sized by the
 *                  largest model served, and the threads a solve may
 *                  use). Owned by a thread, not by a session: a daemon
 *                  keeps one per worker. Not thread-safe.
 *
 * Conventions:
 *   - Positions are double, xyz interleaved: 3 * vertex_count values.
 *   - Triangles are uint32_t, 3 * triangle_count 0-based vertex indices.
 *   - Output buffers are owned by the caller; sizes are stated per function.
 *   - Functions that can fail take a meshik_error * (may be NULL) and return
 *     MESHIK_OK (0) or a negative meshik_status; object constructors return
 *     NULL on failure and fill *err.
 *   - There is no global state. Every function is reentrant.
 */
#ifndef MESHIK_H
#define MESHIK_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MESHIK_VERSION_STRING "0.1.0"

/* ------------------------------------------------------------------------ */
/* Errors                                                                   */
/* ------------------------------------------------------------------------ */

typedef enum meshik_status {
	MESHIK_OK = 0,
	MESHIK_EINVAL = -1,    /* a bad argument (NULL pointer, zero size, bad option) */
	MESHIK_ENOMEM = -2,    /* an allocation failed */
	MESHIK_EPARSE = -3,    /* a mesh file is malformed or truncated */
	MESHIK_EMESH = -4,     /* a mesh is invalid: index out of range, NaN/Inf,
	                          degenerate triangle, no triangles */
	MESHIK_EMISMATCH = -5, /* an example's vertex count or triangles differ
	                          from the reference's */
	MESHIK_EHANDLES = -6,  /* a bad handle set: vertex out of range,
	                          duplicate, NaN/Inf position, empty, or a
	                          connected component with no handle */
	MESHIK_ENUMERIC = -7,  /* factorization or solve failed numerically */
	MESHIK_ELIMIT = -8,    /* a size limit was exceeded */
	MESHIK_EIO = -9        /* a file could not be read or written */
} meshik_status;

/* A status and a one-line human-readable message (no trailing newline). */
typedef struct meshik_error {
	int code;
	char message[256];
} meshik_error;

/* Short stable name of a status: "ok", "invalid_argument", "out_of_memory",
 * "parse_error", "invalid_mesh", "mismatch", "invalid_handles", "numeric",
 * "limit", "io". Never NULL; unknown codes give "unknown". */
const char *meshik_status_name(int code);

/* ------------------------------------------------------------------------ */
/* Mesh input (meshio.c)                                                    */
/* ------------------------------------------------------------------------ */

typedef struct meshik_mesh {
	size_t vertex_count;
	size_t triangle_count;
	double *positions;   /* 3 * vertex_count, owned by the mesh */
	uint32_t *triangles; /* 3 * triangle_count, owned by the mesh */
	size_t polygons_triangulated; /* faces with more than 3 corners that
	                                 were fan-triangulated (0 if none) */
} meshik_mesh;

typedef struct meshik_parse_options {
	size_t max_vertices;       /* 0: no limit; else MESHIK_ELIMIT beyond */
	size_t max_triangles;      /* 0: no limit */
	int triangulate_polygons;  /* 1: fan-triangulate n-gons (counted in
	                              polygons_triangulated); 0: reject them
	                              with MESHIK_EPARSE */
} meshik_parse_options;

/* Fills *opt with: no limits, triangulate_polygons = 1. */
void meshik_parse_options_default(meshik_parse_options *opt);

/*
 * Parses an OBJ text of `size` bytes (need not be NUL-terminated).
 * Reads `v x y z [w]` (further numbers, e.g. vertex colours, are ignored)
 * and `f` with corners `a`, `a/b`, `a/b/c`, `a//c`, 1-based indices (which
 * may refer to vertices defined later in the file) or negative ones
 * (relative to the vertices read so far); faces of fewer than 3 corners
 * are MESHIK_EPARSE. CRLF, comments, blank lines and all other statements
 * (vn, vt, o, g, s, usemtl, mtllib, ...) are accepted and ignored. Safe on
 * untrusted input.
 * Errors: MESHIK_EPARSE (bad syntax, with the line number in the message),
 * MESHIK_EMESH (index out of range or 0, NaN/Inf, no vertices or no faces,
 * an empty file), MESHIK_EINVAL (out NULL, or data NULL with size > 0),
 * MESHIK_ELIMIT, MESHIK_ENOMEM. Degenerate triangles are NOT rejected here
 * (see meshik_mesh_validate). On error *out is left zeroed.
 * opt may be NULL (defaults). Free the result with meshik_mesh_free.
 */
int meshik_mesh_parse_obj(const char *data, size_t size,
                          const meshik_parse_options *opt,
                          meshik_mesh *out, meshik_error *err);

/* Parses an OFF text (optional "OFF" header line, counts line, vertices,
 * faces `n i0 i1 ...` with 0-based indices; comments with '#'), one vertex
 * or face per line; extra values on a line (the COFF/NOFF variants'
 * colours and normals) are ignored. Fewer vertex or face lines than the
 * counts declare is MESHIK_EPARSE ("truncated"); declared counts are not
 * trusted for allocation. Same contract as meshik_mesh_parse_obj. */
int meshik_mesh_parse_off(const char *data, size_t size,
                          const meshik_parse_options *opt,
                          meshik_mesh *out, meshik_error *err);

/* Reads a file and parses it by extension (.obj or .off, case-insensitive;
 * anything else is tried as OBJ). MESHIK_EIO if it cannot be read. */
int meshik_mesh_load(const char *path, const meshik_parse_options *opt,
                     meshik_mesh *out, meshik_error *err);

/* Frees the arrays of *m and zeroes it. NULL and zeroed meshes are fine. */
void meshik_mesh_free(meshik_mesh *m);

/*
 * Checks a mesh given as arrays: every index < vertex_count, every
 * coordinate finite, every triangle of non-zero area (its three corners
 * distinct and not collinear: |cross| > 1e-12 * (longest edge)^2),
 * at least one triangle. Returns MESHIK_OK or MESHIK_EMESH naming the
 * first offending triangle or vertex (MESHIK_EINVAL if an array is NULL).
 */
int meshik_mesh_validate(const double *positions, size_t vertex_count,
                         const uint32_t *triangles, size_t triangle_count,
                         meshik_error *err);

/* Writes `v` and `f` lines (1-based) to f. MESHIK_EIO on a write error. */
int meshik_mesh_write_obj(FILE *f, const double *positions, size_t vertex_count,
                          const uint32_t *triangles, size_t triangle_count,
                          meshik_error *err);

/* ------------------------------------------------------------------------ */
/* 3x3 rotation math (rotation.c). Matrices are row-major double[9].        */
/* ------------------------------------------------------------------------ */

/* Polar decomposition A = R S with R a proper rotation (det +1) and S
 * symmetric. Robust to reflections (det A < 0: S then has one negative
 * eigenvalue) and to singular or near-singular A (R stays orthonormal).
 * Uses a Jacobi SVD. R and S must not alias A. */
void meshik_polar(const double A[9], double R[9], double S[9]);

/* Principal logarithm of a rotation: the rotation vector v (axis * angle,
 * angle in [0, pi]) with exp(v) = R. Stable near 0 and near pi (via the
 * quaternion of R). R must be orthonormal with det +1. */
void meshik_rotation_log(const double R[9], double v[3]);

/* Rodrigues' formula: the rotation exp([v]x). Stable near 0. */
void meshik_rotation_exp(const double v[3], double R[9]);

/* ------------------------------------------------------------------------ */
/* Model (model.c, features.c, featspace.c)                                 */
/* ------------------------------------------------------------------------ */

typedef struct meshik_model meshik_model;

typedef struct meshik_model_desc {
	size_t vertex_count;
	size_t triangle_count;
	size_t example_count;           /* >= 1 */
	const double *reference;        /* 3 * vertex_count */
	const uint32_t *triangles;      /* 3 * triangle_count */
	const double *const *examples;  /* example_count arrays of 3 * vertex_count */
} meshik_model_desc;

/*
 * Validates and preprocesses a model: checks the reference with
 * meshik_mesh_validate (a triangle of zero area there is MESHIK_EMESH: its
 * gradient operator needs the area), checks every example (finite), builds
 * G, the example features, and the polar decompositions and rotation logs for the nonlinear space. Copies what it
 * needs; desc's arrays may be freed afterwards. The caller holds one
 * reference. Errors: MESHIK_EINVAL, MESHIK_EMESH (reference),
 * MESHIK_EMISMATCH (an example: the message names it), MESHIK_ENOMEM.
 * A triangle may collapse to zero area in an example (Draco's default
 * 11-bit quantization does that to small triangles): that is a legitimate
 * pose, counted (meshik_model_collapsed_count). Its gradient is
 * rank-deficient; its fourth vertex is taken along the example's surface
 * normal around it, at the reference tetrahedron's height (features.c), so
 * its rotation is that of the surrounding surface and nothing is NaN.
 */
meshik_model *meshik_model_create(const meshik_model_desc *desc, meshik_error *err);

/* Reference counting (atomic; safe from any thread). release frees the
 * model when the last reference goes. NULL is ignored. */
meshik_model *meshik_model_retain(meshik_model *model);
void meshik_model_release(meshik_model *model);

size_t meshik_model_vertex_count(const meshik_model *model);
size_t meshik_model_triangle_count(const meshik_model *model);
size_t meshik_model_example_count(const meshik_model *model);
/* Number of connected components of the mesh (each needs a handle). */
size_t meshik_model_component_count(const meshik_model *model);
/* The reference positions (3 * vertex_count) and triangles, owned by the model. */
const double *meshik_model_reference(const meshik_model *model);
const uint32_t *meshik_model_triangles(const meshik_model *model);
/* Axis-aligned bounding box of the reference and all examples: min[3], max[3]. */
void meshik_model_bounds(const meshik_model *model, double min[3], double max[3]);
/* Bytes held by the model (features, G, decompositions). */
size_t meshik_model_memory_bytes(const meshik_model *model);
/* Wall time meshik_model_create spent, in milliseconds. */
double meshik_model_preprocess_ms(const meshik_model *model);
/* The number of triangles that collapse to zero area in example `example`
 * (0-based); *first (first may be NULL) gets the lowest such triangle, or
 * SIZE_MAX if there is none. 0 and SIZE_MAX for an example out of range. */
size_t meshik_model_collapsed_count(const meshik_model *model, size_t example, size_t *first);

/*
 * Deformation gradients of a pose of the model's mesh: for every triangle
 * j, T_j (row-major 3x3, out[9*j .. 9*j+8]) mapping the reference
 * tetrahedron (triangle plus fourth vertex along the normal, at distance
 * sqrt of twice the area) to the posed one. positions: 3 * vertex_count.
 * out: 9 * triangle_count. MESHIK_EMESH if a posed triangle is degenerate.
 */
int meshik_model_gradients(const meshik_model *model, const double *positions,
                           double *out, meshik_error *err);

typedef enum meshik_mode {
	MESHIK_NONLINEAR = 0, /* T(w) = exp(sum w_i log R_i) * sum w_i S_i */
	MESHIK_LINEAR = 1,    /* f(w) = mean + sum w_i (f_i - mean) */
	MESHIK_REDUCED = 2    /* the nonlinear space with the pose restricted to
	                         a skinning subspace x = M q (Der, Sumner,
	                         Popovic 2006): see meshik_reduced below */
} meshik_mode;

/* "nonlinear" / "linear" / "reduced"; parse returns -1 for anything else.
 * meshik_model_features takes the first two only. */
const char *meshik_mode_name(meshik_mode mode);
int meshik_mode_parse(const char *name);

/*
 * The feature space: f(w) and its Jacobian. w: example_count weights.
 * f_out (may be NULL): 9 * triangle_count, laid out T_j row-major per
 * triangle (same layout as meshik_model_gradients).
 * jac_out (may be NULL): 9 * triangle_count * example_count, column-major
 * (column i = df/dw_i, contiguous).
 */
int meshik_model_features(const meshik_model *model, meshik_mode mode,
                          const double *w, double *f_out, double *jac_out,
                          meshik_error *err);

/* ------------------------------------------------------------------------ */
/* Factorization (factor.c)                                                 */
/* ------------------------------------------------------------------------ */

typedef struct meshik_factor meshik_factor;

/* How a factor was obtained. */
typedef enum meshik_factor_origin {
	MESHIK_FACTOR_FULL = 0,   /* analysis (METIS/AMD) + simplicial LDL' factorization */
	MESHIK_FACTOR_MODIFIED = 1 /* derived from another factor through CHOLMOD's
	                              Modify module (rowadd/rowdel, updown) */
} meshik_factor_origin;

/* What a solve did to have a factor: kept the one it had, or made one
 * (its meshik_factor_origin then says how). */
typedef enum meshik_factor_action {
	MESHIK_ACTION_REUSED = 0,
	MESHIK_ACTION_MODIFIED = 1, /* origin MESHIK_FACTOR_MODIFIED */
	MESHIK_ACTION_FULL = 2      /* origin MESHIK_FACTOR_FULL */
} meshik_factor_action;

typedef struct meshik_factor_info {
	meshik_factor_origin origin;
	size_t handle_count;
	double soft_weight;      /* 0 for hard handles */
	size_t unknowns;         /* the vertices (fourth vertices are eliminated) */
	size_t factor_nonzeros;  /* entries of L */
	size_t memory_bytes;
	double build_ms;         /* wall time of create or modify */
	size_t rows_added;       /* modify: handles removed (hard: rowadd; soft: downdate) */
	size_t rows_deleted;     /* modify: handles added (hard: rowdel; soft: update) */
	int supernodal;          /* 0: L is simplicial LDL' (always, once returned) */
} meshik_factor_info;

/*
 * Factorizes the free-vertex system of `model` for a handle set.
 * vertices: `count` distinct vertex indices (any order; the factor keeps a
 * sorted copy). soft_weight == 0: hard constraints (handle rows/columns
 * removed from G^T G). soft_weight > 0: soft constraints, the system is
 * G^T G + soft_weight * sum e_h e_h^T.
 * Errors: MESHIK_EHANDLES (empty, out of range, duplicate, or a connected
 * component with no handle), MESHIK_EINVAL (soft_weight < 0 or not finite),
 * MESHIK_ENUMERIC, MESHIK_ENOMEM. The caller holds one reference.
 */
meshik_factor *meshik_factor_create(meshik_model *model, const uint32_t *vertices,
                                    size_t count, double soft_weight,
                                    meshik_error *err);

/*
 * A factor for a new handle set derived from `base` without a new
 * factorization: a copy of base's factor, then one CHOLMOD rowdel per added
 * hard handle and one rowadd per removed one (soft handles: one rank-1
 * update or downdate each). base is not changed. The soft weight is base's.
 * Same errors as meshik_factor_create.
 */
meshik_factor *meshik_factor_modify(const meshik_factor *base, const uint32_t *vertices,
                                    size_t count, meshik_error *err);

meshik_factor *meshik_factor_retain(meshik_factor *factor);
void meshik_factor_release(meshik_factor *factor);

void meshik_factor_get_info(const meshik_factor *factor, meshik_factor_info *info);
/* The factor's sorted handle vertices (handle_count of them). */
const uint32_t *meshik_factor_handles(const meshik_factor *factor);
const meshik_model *meshik_factor_model(const meshik_factor *factor);
/* 1 if the factor is for exactly this (unsorted) vertex set, else 0. */
int meshik_factor_matches(const meshik_factor *factor, const uint32_t *vertices,
                          size_t count);

/* ------------------------------------------------------------------------ */
/* Solver (solver.c)                                                        */
/* ------------------------------------------------------------------------ */

typedef struct meshik_solver meshik_solver;
typedef struct meshik_workspace meshik_workspace;

typedef struct meshik_solver_options {
	meshik_mode mode;          /* default MESHIK_NONLINEAR */
	double soft_weight;        /* 0 (default): hard handles */
	double weight_penalty;     /* penalty lambda |w|^2 in the linear space,
	                              lambda = weight_penalty * the mean squared
	                              norm of the centred example features (so
	                              it is scale-free); default 1e-3. The
	                              nonlinear space uses none. */
	int max_iterations;        /* Gauss-Newton cap, default 30 */
	double step_tolerance;     /* stop when max |dw_i| < this * max(1, max |w_i|);
	                              default 1e-7 */
	double position_tolerance; /* or when the step moves no vertex by more
	                              than this * the model's bounding-box
	                              diagonal; default 1e-4 (0: off) */
	double energy_tolerance;   /* or when the energy decrease the step is
	                              predicted to bring is below this * the
	                              energy; default 1e-5 (0: off) */
	int threads;               /* threads of meshik_solver_solve's own work
	                              space (1 to 256); default 1. Solves through
	                              meshik_solver_solve_with use the work
	                              space's setting instead. */
	/* Spatially varying weights (Wampler 2016; regions.c). regions 0 or 1:
	 * the paper, one weight vector. K >= 2 (at most 256; nonlinear mode
	 * only): max(K, handle count) regions (at most 256 / example_count)
	 * centred on the handles, then on
	 * geodesic farthest points, each with its own weights, blended per
	 * triangle by smooth functions; default 0. The regularisation
	 * region_beta sum_{adjacent k,l} |W_k - W_l|^2 + region_alpha
	 * sum_k |W_k - mean W|^2 is in units of 1 % of the mean diagonal of
	 * the data's Gauss-Newton matrix in W (formed when the regions are
	 * built for a handle set), so one default serves every model;
	 * defaults 0.5 and 1e-3 (README: the leave-one-out table). */
	int regions;               /* (meshik-solve asks for
	                              MESHIK_DEFAULT_REGIONS in the nonlinear
	                              mode unless told otherwise) */
	double region_beta;
	double region_alpha;
	double region_drag_lag;    /* regions: a drag frame (same handle set,
	                              handles moved) may stop when its next step
	                              would move no vertex by more than this
	                              times the frame's largest handle move, and
	                              report converged 0; the next solve goes on
	                              from there. Default 0.75 (README: the lag
	                              table); 0: every frame converges. */
	int region_rest;           /* regions: 1 adds the rest pose as an
	                              implicit example of every region, weight 1
	                              minus the sum of the others (triangle t's
	                              stretch sum_i w_i S_i + (1 - sum_i w_i) I,
	                              its rotation exp(sum_i w_i log R_i): w = 0
	                              is the reference); no extra unknowns.
	                              0: the plain space. Default 1 (README:
	                              the leave-one-out table); regions 0 and 1
	                              (the paper) ignore it. */
	size_t bones;              /* MESHIK_REDUCED: bones of the reduced model
	                              the solver builds itself when it is given
	                              none (0: MESHIK_REDUCED_DEFAULT_BONES;
	                              at most MESHIK_REDUCED_MAX_BONES).
	                              Ignored by the other modes. */
} meshik_solver_options;

void meshik_solver_options_default(meshik_solver_options *opt);

/* The regions meshik-solve uses in the nonlinear mode when none are asked
 * for (README: chosen from the leave-one-out table). The library's own
 * default, and meshikd's, stay the paper (regions 0), answer for answer. */
#define MESHIK_DEFAULT_REGIONS 12

typedef struct meshik_solve_stats {
	int iterations;            /* iterations: sparse solves, full or 3-column */
	int full_iterations;       /* of which full ones (3 (m + 1) columns: the
	                              Gauss-Newton matrix in w was formed) */
	int converged;             /* 1: a tolerance was met; 0: max_iterations */
	double residual;           /* sqrt(|G x - f(w)|^2 + penalty) at the result */
	double energy;             /* the objective at the result (as the last
	                              step's model predicts it when the solve
	                              stopped right after that step) */
	double solve_ms;           /* the whole call */
	double iteration_ms;       /* median over this call's iterations */
	double factor_ms;          /* time spent in this call obtaining a factor */
	meshik_factor_action factor_action;
} meshik_solve_stats;

/*
 * Routes CHOLMOD's large allocations (factors, the full iteration's dense
 * blocks) to 2 MiB transparent huge pages where the kernel offers them
 * (memory.c: on a virtual machine a cold pose spent most of its time
 * faulting fresh 4 KiB pages in). Process-wide (SuiteSparse_config): call
 * it once, before any thread starts, from a program's main. The solver's
 * own work space uses huge pages without it. Answers do not change. A
 * long-running program that keeps many factors pays resident memory for
 * it (meshikd does not call it: 27 % more per elephant session).
 */
void meshik_memory_use_huge_pages(void);

/*
 * A work space for solves on one thread at a time. threads (1 to 256): how
 * many threads a solve on it may use (helpers start on the first solve
 * that uses more than one). Buffers are allocated on the first solve and
 * grow with the model. Errors: MESHIK_EINVAL, MESHIK_ENOMEM.
 */
meshik_workspace *meshik_workspace_create(int threads, meshik_error *err);
void meshik_workspace_destroy(meshik_workspace *ws);
/* Threads the next solves may use: 1 .. the count given at creation
 * (larger values are capped). A daemon lowers it when it is busy. */
void meshik_workspace_set_threads(meshik_workspace *ws, int threads);
int meshik_workspace_threads(const meshik_workspace *ws);
/* Bytes the work space holds now. */
size_t meshik_workspace_memory_bytes(const meshik_workspace *ws);

/* A solver for one posing session. Holds a reference to model. */
meshik_solver *meshik_solver_create(meshik_model *model, const meshik_solver_options *opt,
                                    meshik_error *err);
void meshik_solver_destroy(meshik_solver *solver);

const meshik_solver_options *meshik_solver_get_options(const meshik_solver *solver);
const meshik_model *meshik_solver_model(const meshik_solver *solver);

/*
 * Sets the handles: `count` distinct vertices and their target positions
 * (3 * count doubles). Validates them (MESHIK_EHANDLES on out of range,
 * duplicate, non-finite, empty, or an unhandled component) and leaves the
 * solver unchanged on error. Does not solve and does not factor: the next
 * meshik_solver_solve obtains a factor for the new set if the vertex set
 * changed (see meshik_solver_use_factor).
 */
int meshik_solver_set_handles(meshik_solver *solver, const uint32_t *vertices,
                              const double *positions, size_t count, meshik_error *err);

/* 1 if the next solve needs a factor for a different vertex set than the
 * one it holds (or holds none). */
int meshik_solver_needs_factor(const meshik_solver *solver);

/*
 * Gives the solver a factor (e.g. from a cache) for its current handle
 * set; the solver retains it. MESHIK_EINVAL if the factor is of another
 * model, another soft weight, or another vertex set.
 */
int meshik_solver_use_factor(meshik_solver *solver, meshik_factor *factor, meshik_error *err);

/* The factor in use (borrowed; retain it to keep it), or NULL. */
meshik_factor *meshik_solver_factor(const meshik_solver *solver);

/*
 * Solves for the pose. If the handle vertex set changed since the factor
 * was made, first obtains a factor: when at most 64 vertices entered or
 * left the set, through CHOLMOD's Modify module (in place when the solver
 * holds the factor's only reference, else on a copy as
 * meshik_factor_modify does, so a factor shared through a cache is never
 * changed); otherwise, or when the modification fails, by
 * meshik_factor_create.
 * Gauss-Newton in w from the previous solution (warm start; see solver.c:
 * a drag frame is usually two 3-column solves), stopping on the options'
 * tolerances. The pose returned is the exact optimum for the weights
 * returned.
 * positions_out (may be NULL): 3 * vertex_count. weights_out (may be
 * NULL): example_count. stats (may be NULL).
 * Errors: MESHIK_EHANDLES (no handles set), MESHIK_ENUMERIC, MESHIK_ENOMEM.
 * On error the previous pose and warm start are kept.
 */
int meshik_solver_solve(meshik_solver *solver, double *positions_out, double *weights_out,
                        meshik_solve_stats *stats, meshik_error *err);

/*
 * meshik_solver_solve on a caller's work space (which must not be in use
 * by another thread). meshik_solver_solve itself uses a work space the
 * solver creates on first use and keeps.
 */
int meshik_solver_solve_with(meshik_solver *solver, meshik_workspace *ws, double *positions_out,
                             double *weights_out, meshik_solve_stats *stats, meshik_error *err);

/* Bytes a solver keeps between solves (handles, pose, weights, the
 * Gauss-Newton matrix), without its factor and without a work space. */
size_t meshik_solver_memory_bytes(const meshik_solver *solver);

/* The last solved pose (3 * vertex_count, the reference before any solve)
 * and weights (example_count). Borrowed, valid until the next solve. */
const double *meshik_solver_positions(const meshik_solver *solver);
const double *meshik_solver_weights(const meshik_solver *solver);

/* With regions: their count K (0 for the paper, or before the first
 * solve) and the weights W, K x example_count, region-major (borrowed,
 * valid until the next solve; NULL for the paper). meshik_solver_weights
 * and the solve's weights_out are then their area-weighted mean. */
size_t meshik_solver_region_count(const meshik_solver *solver);
const double *meshik_solver_region_weights(const meshik_solver *solver);
/* With regions: the region's share of the surface area (K values summing
 * to 1, the mean's coefficients) and centre vertices (K); NULL otherwise. */
const double *meshik_solver_region_areas(const meshik_solver *solver);
const uint32_t *meshik_solver_region_centres(const meshik_solver *solver);
/* With regions: labels[v] (vertex_count values) = the region whose phi is
 * largest among the triangles of vertex v (UINT32_MAX for a vertex in no
 * triangle): what a viewer colours by. MESHIK_EINVAL without regions. */
int meshik_solver_region_labels(const meshik_solver *solver, uint32_t *labels, meshik_error *err);

/* Forgets the warm start: the next solve starts from uniform weights. */
void meshik_solver_reset(meshik_solver *solver);

/*
 * Sets the warm start, as if the last solve had ended at this pose (with
 * regions: every region starts from these weights, after a solve of the
 * paper from them):
 * meshik_solver_positions/weights return copies of these, and the next
 * solve starts from them (used to resume a session restored from disk).
 * positions: 3 * vertex_count; weights: example_count; all finite.
 * Errors: MESHIK_EINVAL (NULL or a non-finite value; nothing changed).
 */
int meshik_solver_set_warm_start(meshik_solver *solver, const double *positions,
                                 const double *weights, meshik_error *err);

/* With regions: the regularisation's unit (meshik_solver_options: 1 % of
 * the mean diagonal of the Gauss-Newton matrix in W), fixed for a handle
 * set at its first full iteration; 0 before it (or for the paper). A
 * journal keeps it with the region weights: it depends on the path. */
double meshik_solver_region_scale(const meshik_solver *solver);

/*
 * With regions (options.regions >= 2): sets the warm start as if the last
 * solve had ended at this pose with these region weights, for the handles
 * set now (set them first; a later meshik_solver_set_handles with another
 * vertex set carries W over as a solve would). positions: 3 *
 * vertex_count; W: K x example_count, region-major, and scale: what
 * meshik_solver_region_weights and meshik_solver_region_scale returned
 * after a solve for this handle set (scale 0: formed again by the next
 * solve). Builds the regions; K must be their count. Then
 * meshik_solver_weights is W's area-weighted mean, and the next solve
 * starts from W (a restored session answers as the live one would have,
 * up to the solve's tolerances: the live one's Gauss-Newton matrix is not
 * carried). Errors: MESHIK_EINVAL (NULL, a non-finite value, no regions in
 * the options, no handles, K not the region count; nothing changed),
 * MESHIK_ENOMEM.
 */
int meshik_solver_set_region_warm_start(meshik_solver *solver, const double *positions, const double *W,
                                        size_t K, double scale, meshik_error *err);

/* ------------------------------------------------------------------------ */
/* Reduced models (skinning.c, reduced.c)                                   */
/* ------------------------------------------------------------------------ */

/*
 * A reduced model (Der, Sumner, Popovic, "Inverse Kinematics for Reduced
 * Deformable Models", SIGGRAPH 2006) restricts the pose to a skinning
 * subspace learned from the examples: the triangles are clustered into B
 * bones that move alike across the examples, every vertex gets at most 4
 * non-negative skinning weights summing to 1, and x = M q with q the B
 * affine transforms (12 numbers each). MeshIK's nonlinear energy is then
 * minimised over (q, w), with the handles as constraints on M q. Triangles
 * whose vertices have the same influences and that move alike in the
 * examples are grouped into proxies, so that a solve costs O(proxies +
 * B^2) per iteration; only the final x = M q is O(vertices). Poses outside
 * the subspace are approximated (the fit error says how well the examples
 * themselves are). Immutable after creation, shareable between threads,
 * reference counted; it holds a reference to its model.
 */
typedef struct meshik_reduced meshik_reduced;

#define MESHIK_REDUCED_DEFAULT_BONES 60
#define MESHIK_REDUCED_MAX_BONES 128

typedef struct meshik_reduced_info {
	size_t bones_requested;  /* the B asked for (0 was replaced by the default) */
	size_t bones;            /* bones kept: fewer when the examples move in
	                            fewer distinct ways, or a bone got no vertex */
	size_t proxies;          /* groups of triangles the energy is summed over */
	double fit_error;        /* RMS distance of the examples' vertices to
	                            their best fit in the subspace, over the
	                            model's bounding-box diagonal */
	double fit_error_max;    /* the largest such distance, same unit */
	double build_ms;         /* wall time of meshik_reduced_create */
	size_t memory_bytes;
} meshik_reduced_info;

/*
 * Builds the reduced model of `model` with `bones` bones (0: the default;
 * 1 .. MESHIK_REDUCED_MAX_BONES, and at most the triangle count). The
 * examples' poses are recovered from the model's features (up to a
 * translation per connected component, which the subspace contains). The
 * build is deterministic: the same model and B give the same reduced model.
 * Errors: MESHIK_EINVAL (NULL model, bones out of range), MESHIK_ENUMERIC,
 * MESHIK_ENOMEM. The caller holds one reference.
 */
meshik_reduced *meshik_reduced_create(meshik_model *model, size_t bones, meshik_error *err);
meshik_reduced *meshik_reduced_retain(meshik_reduced *reduced);
void meshik_reduced_release(meshik_reduced *reduced);
void meshik_reduced_get_info(const meshik_reduced *reduced, meshik_reduced_info *info);
const meshik_model *meshik_reduced_model(const meshik_reduced *reduced);

/*
 * Example `example` (0-based, < example_count) as the subspace fits it:
 * positions_out (3 * vertex_count) = M q_e with q_e the least-squares
 * transforms of that example (in the frame of the recovered poses: the
 * model's reference positions at one anchor vertex per component).
 * Errors: MESHIK_EINVAL.
 */
int meshik_reduced_example_fit(const meshik_reduced *reduced, size_t example, double *positions_out,
                               meshik_error *err);

/*
 * Gives a MESHIK_REDUCED solver a reduced model (e.g. from a cache) of its
 * own model built with the solver's `bones` option; the solver retains it.
 * Without one the solver builds its own on its first solve (that solve's
 * factor_ms counts the build, factor_action 2). MESHIK_EINVAL if the
 * solver is not in reduced mode, or the reduced model is of another model
 * or another B.
 */
int meshik_solver_use_reduced(meshik_solver *solver, meshik_reduced *reduced, meshik_error *err);
/* The reduced model in use (borrowed), or NULL. */
meshik_reduced *meshik_solver_reduced(const meshik_solver *solver);

/* ------------------------------------------------------------------------ */
/* Generated example meshes (generate.c): for tests and the built-in demo   */
/* ------------------------------------------------------------------------ */

/*
 * A closed tube ("bar") along +x: `segments` + 1 rings of `ring` vertices
 * (radius `radius`, in planes perpendicular to the centre line) plus one
 * centre vertex per end cap. The centre line has length `length`; with
 * bend_angle != 0 it is bent into a circular arc of that total angle in the
 * xy plane (towards +y), keeping its length and the rings perpendicular to
 * it, so a bent bar has (nearly) the edge lengths of the straight one.
 * Vertex order: ring k (k = 0..segments) has vertices k*ring .. k*ring+ring-1;
 * then the cap centres at x = 0 (index (segments+1)*ring) and at the far end.
 * Preconditions: segments >= 1, ring >= 3. positions: 3 * vertex count;
 * triangles (may be NULL): 3 * triangle count. Same connectivity for every
 * bend_angle, so bars of several angles form a model.
 */
size_t meshik_bar_vertex_count(size_t segments, size_t ring);
size_t meshik_bar_triangle_count(size_t segments, size_t ring);
void meshik_bar_generate(size_t segments, size_t ring, double length, double radius,
                         double bend_angle, double *positions, uint32_t *triangles);

/*
 * The same tube (same vertex order and triangles as meshik_bar_generate for
 * the same segments and ring) bent at joints, like a finger: the centre line
 * (length `length`) is straight except over [joint_at[i] - joint_width / 2,
 * joint_at[i] + joint_width / 2] (arc lengths from the base), where it turns
 * evenly by joint_angle[i] radians in the xy plane (towards +y for a
 * positive angle). Rings stay perpendicular to the centre line; keep
 * radius * |joint_angle[i]| / joint_width below 1 so the inner side does not
 * fold. All angles 0: the straight bar. Preconditions as for
 * meshik_bar_generate; joint_width > 0.
 */
void meshik_jointed_bar_generate(size_t segments, size_t ring, double length, double radius, size_t joints,
                                 const double *joint_at, const double *joint_angle, double joint_width,
                                 double *positions, uint32_t *triangles);

#ifdef __cplusplus
}
#endif

#endif /* MESHIK_H */
