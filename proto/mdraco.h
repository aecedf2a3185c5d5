/*
 * mdraco.h - meshik's C interface to Google Draco 1.5.5 (the only door to it).
 *
 * Draco is C++; everything Draco lives in proto/mdraco.cc, which catches every
 * exception and lets no C++ type cross this header. proto/mdraco_map.c holds
 * the pure-C vertex-correspondence logic (point ids, reference matching).
 *
 * Ownership: every buffer this API returns is malloc'd and owned by the
 * caller: mdraco_free() for encoded buffers, mdraco_geometry_free() for
 * decoded geometry. Nothing is kept between calls; all functions are
 * reentrant and thread-safe (the decoder's allocation guard is thread-local).
 *
 * Errors: functions return MDRACO_OK (0) or a negative mdraco_status, and,
 * when err != NULL && errlen > 0, write a NUL-terminated one-line message
 * meant for the client (e.g. "Draco buffer truncated or corrupt: ...");
 * messages fit in 240 bytes (Draco's own text aside), so a 256-byte buffer
 * with a short prefix keeps them whole.
 * On error, outputs are left zeroed / NULL (nothing to free).
 *
 * Quantization error bound. Draco quantizes positions over the axis-aligned
 * bounding box of the encoded points, with ONE range R = the largest box
 * extent (max over x, y, z of max - min, in float) and 2^bits - 1 steps.
 * meshik's encoders store positions unquantized (lossless float32) when
 * R < 2^-60 (below ~2^-98 Draco's float arithmetic overflows and garbles
 * values), and refuse to quantize coordinates over 2^125 (~4.2e37: near
 * FLT_MAX Draco's dequantization rounds to infinity).
 * The decoded value of every coordinate satisfies, per axis,
 *     |decoded - original| <= R / (2^bits - 1) / 2
 *                             + 4 * FLT_EPSILON * (max|coordinate| + R),
 * the second term covering Draco's float rounding; mdraco_error_bound()
 * computes it (checked at 1..30 bits by tests/unit/test_draco.c, also
 * through draco_decoder and draco3d, and by the fuzzer's re-encode round
 * trips). Integer attributes (point ids) are lossless.
 */
#ifndef MESHIK_MDRACO_H
#define MESHIK_MDRACO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef enum mdraco_status {
	MDRACO_OK = 0,
	MDRACO_E_ARG = -1,      /* caller error: NULL pointer, bad bits, n == 0 ... (HTTP: bad_request / internal) */
	MDRACO_E_INVALID = -2,  /* not a valid Draco buffer, or bad geometry in it  (HTTP 422 invalid_mesh) */
	MDRACO_E_LIMIT = -3,    /* a declared count or the memory budget is over a limit (HTTP 422 limit_exceeded) */
	MDRACO_E_TOO_LARGE = -4,/* input bytes over lim->max_bytes                  (HTTP 413 payload_too_large) */
	MDRACO_E_KIND = -5,     /* a point cloud where a mesh is expected or vice versa (HTTP 422 invalid_mesh) */
	MDRACO_E_ORDER = -6,    /* vertices cannot be matched to the reference       (HTTP 422 vertex_order) */
	MDRACO_E_MISMATCH = -7, /* remapped connectivity differs from the reference  (HTTP 422 mismatch) */
	MDRACO_E_NOMEM = -8,    /* out of memory                                     (HTTP 503/500) */
	MDRACO_E_INTERNAL = -9  /* Draco threw / failed unexpectedly (a bug)         (HTTP 500 internal) */
} mdraco_status;

/* What mdraco_decode() accepts. */
enum {
	MDRACO_EXPECT_ANY = 0,
	MDRACO_EXPECT_MESH = 1,        /* a Draco point cloud is MDRACO_E_KIND */
	MDRACO_EXPECT_POINT_CLOUD = 2  /* a Draco mesh is MDRACO_E_KIND (its faces would be ignored) */
};

/*
 * Decoder limits. A zero field means "the default" (in brackets).
 * Counts are checked against the counts DECLARED in the bitstream header,
 * before Draco allocates anything for them, and again after decoding.
 * While Draco runs, every C++ allocation on the calling thread is charged to a
 * memory budget (max_memory, or by default 16 MiB + 256 bytes per declared
 * point and face + 64 x input bytes; Draco needs ~25-55 bytes per item);
 * going over it fails the decode with MDRACO_E_LIMIT instead of allocating.
 * Declared points + faces above 1024 per input byte are MDRACO_E_INVALID
 * (real meshes stay under 2; a flat regular grid at 14 bits under 50).
 * The budget works by replacing the global C++ operator new/delete (plain
 * malloc/free whenever no decode is running on the thread): a C++ program
 * linking this library gets these replacements.
 */
typedef struct mdraco_limits {
	size_t   max_bytes;   /* input size                        [256 MiB] */
	uint32_t max_points;  /* points (vertices)                 [16 Mi]   */
	uint32_t max_faces;   /* triangles                         [32 Mi]   */
	size_t   max_memory;  /* Draco working memory, see above   [derived] */
	int      expect;      /* MDRACO_EXPECT_*                   [ANY]     */
} mdraco_limits;

/* A decoded Draco geometry. All arrays are malloc'd; free with mdraco_geometry_free(). */
typedef struct mdraco_geometry {
	int       is_mesh;       /* 1: the buffer was a Draco mesh; 0: a point cloud */
	uint32_t  num_points;    /* >= 1 */
	uint32_t  num_faces;     /* 0 for a point cloud */
	float    *positions;     /* num_points x 3, all finite */
	uint32_t *triangles;     /* num_faces x 3, each < num_points; NULL if num_faces == 0 */
	int32_t  *point_ids;     /* num_points, each >= 0, or NULL: the point-id attribute, see below */
	int       position_bits; /* quantization bits of the positions (1..30), 0 if not quantized */
	float     position_range;/* the quantization range R (see the top), 0 if not quantized:
	                          * the buffer's bound is R / (2^bits - 1) / 2 + float rounding */
} mdraco_geometry;

/*
 * The point-id attribute. A GENERIC attribute with exactly 1 component of an
 * integer data type (int8..uint64). If several exist, the one whose
 * attribute metadata has "name" = "point_id" wins; otherwise the first
 * (lowest attribute id) one. Every value must lie in [0, 2^31 - 1], else
 * the decode fails with MDRACO_E_INVALID. mdraco_encode_*() write it as a
 * GENERIC int32 attribute with metadata name = "point_id".
 */
#define MDRACO_POINT_ID_NAME "point_id"

/*
 * mdraco_decode: decodes the Draco buffer buf[0..len) into *out.
 *   lim may be NULL (all defaults). out must not be NULL; it is zeroed first.
 * Rejects (never crashes, never allocates without bound): len == 0, len over
 * max_bytes (E_TOO_LARGE), bad magic or an unsupported bitstream version
 * (only 2.2, and 2.3 for point clouds, as written by Draco >= 1.3), truncated
 * or corrupt data, declared counts over the limits (E_LIMIT) or implausible
 * for the input size (E_INVALID), going over the memory budget (E_LIMIT),
 * no POSITION attribute, positions without exactly 3 components or of a
 * non-numeric type, bad quantization parameters, NaN/Inf positions, zero
 * points, a mesh with no faces, face indices out of range, a geometry of the
 * wrong kind for lim->expect (E_KIND), and a point-id attribute with a
 * negative / over-int32 value.
 * Returns MDRACO_OK or a negative mdraco_status.
 */
int mdraco_decode(const void *buf, size_t len, const mdraco_limits *lim,
                  mdraco_geometry *out, char *err, size_t errlen);

/* Frees the arrays of g (g itself is caller-owned) and zeroes it. NULL is fine. */
void mdraco_geometry_free(mdraco_geometry *g);

/*
 * mdraco_encode_mesh: encodes a triangle mesh with Draco's SEQUENTIAL mesh
 * encoding, which keeps point i of the input as point i of the decoded
 * output and the faces in their order (tests/unit/test_draco.c checks this,
 * also through the real draco_decoder).
 *   positions: num_points x 3 floats, finite; num_points >= 1.
 *   triangles: num_faces x 3 indices < num_points, num_faces >= 1 (for
 *              points without faces use mdraco_encode_point_cloud).
 *   point_ids: NULL, or num_points values >= 0, written as the point-id attribute.
 *   bits:      position quantization bits, 1..30 (0 means MDRACO_DEFAULT_BITS);
 *              above 20 bits, or with point ids over 2^20, the values are
 *              stored without entropy coding (Draco's coder would need a
 *              table as large as the largest value).
 * MDRACO_E_ARG for NULL/empty input, non-finite positions, a box extent over
 * FLT_MAX or a coordinate over 2^125 (see the top), indices out of range,
 * negative ids, bits outside 1..30.
 * On success *out is a malloc'd buffer of *out_len bytes: free with mdraco_free().
 */
#define MDRACO_DEFAULT_BITS 14
int mdraco_encode_mesh(const float *positions, uint32_t num_points,
                       const uint32_t *triangles, uint32_t num_faces,
                       const int32_t *point_ids, int bits,
                       void **out, size_t *out_len, char *err, size_t errlen);

/*
 * mdraco_encode_mesh_edgebreaker: as mdraco_encode_mesh but with Draco's
 * EDGEBREAKER encoding (smaller, but it renumbers points, may split
 * non-manifold vertices and drops unreferenced ones: the decoded order is
 * NOT the input's). Pass point_ids (e.g. 0..n-1) so that a decoder can
 * restore the order (mdraco_apply_point_ids / mdraco_match_reference).
 * Same arguments and result as mdraco_encode_mesh.
 */
int mdraco_encode_mesh_edgebreaker(const float *positions, uint32_t num_points,
                                   const uint32_t *triangles, uint32_t num_faces,
                                   const int32_t *point_ids, int bits,
                                   void **out, size_t *out_len, char *err, size_t errlen);

/*
 * mdraco_encode_point_cloud: encodes points (positions + optional point ids)
 * as a Draco point cloud with SEQUENTIAL point-cloud encoding (point order
 * kept). This is the format of a Draco handle update: positions of the
 * handles, point ids = the reference vertex of each handle.
 * Same arguments and result as mdraco_encode_mesh without faces.
 */
int mdraco_encode_point_cloud(const float *positions, uint32_t num_points,
                              const int32_t *point_ids, int bits,
                              void **out, size_t *out_len, char *err, size_t errlen);

/* Frees a buffer returned by mdraco_encode_*(). NULL is fine. */
void mdraco_free(void *p);

/*
 * mdraco_error_bound: per-axis bound on |decoded - original| for the given
 * points encoded by mdraco_encode_* at the given bits (1..30): the formula
 * at the top of this file. positions: n x 3 floats, n >= 1.
 * Returns 0 for n == 0, a NULL pointer or bits outside 1..30.
 */
double mdraco_error_bound(const float *positions, uint32_t n, int bits);

/*
 * mdraco_apply_point_ids: rewrites a decoded geometry g (mesh or point cloud)
 * that has point ids into point-id order: afterwards point i is the point
 * with id i, triangles are renumbered, point_ids is freed and set to NULL.
 * Draco may split a vertex into several points carrying the same id; their
 * positions must agree within tol per axis (tol >= 0; split copies of one
 * quantized value decode identically, so 0 works for Draco's own splits).
 * Fails with MDRACO_E_ORDER (g unchanged) when the ids do not cover
 * 0..max_id without a gap, or split copies disagree; if expect_points > 0,
 * max_id + 1 must equal expect_points. A geometry without point ids is left
 * as is and MDRACO_OK returned. Use it for an uploaded reference.
 */
int mdraco_apply_point_ids(mdraco_geometry *g, uint32_t expect_points, float tol,
                           char *err, size_t errlen);

/*
 * mdraco_match_reference: gives the positions of a decoded example mesh g in
 * the reference's vertex order (the rule of issue 4 item 3):
 *   1. g has point ids: remap through them (as mdraco_apply_point_ids with
 *      expect_points = ref_points, tol), then the remapped triangles must be
 *      the reference's (same set of faces, in any order and any rotation of
 *      each face's corners; orientation must match), else MDRACO_E_MISMATCH;
 *   2. no point ids, and g's point count and triangles equal the
 *      reference's exactly (same order): used as is;
 *   3. otherwise MDRACO_E_ORDER, with a message telling the client to encode
 *      with sequential encoding from its own arrays
 *      (SetEncodingMethod(MESH_SEQUENTIAL_ENCODING)) or to add a point-id
 *      attribute. (draco_encoder -cl 0 is sequential, but its OBJ/PLY loader
 *      renumbers vertices by first use in the faces: see PROTOCOL.md.)
 * Never pairs vertices by buffer position when they may not correspond.
 *   g: a decoded mesh (a point cloud is MDRACO_E_KIND); not modified.
 *   ref_triangles: ref_faces x 3 indices < ref_points.
 *   out_positions: caller-owned, ref_points x 3 floats; written on success only.
 */
int mdraco_match_reference(const mdraco_geometry *g,
                           const uint32_t *ref_triangles, uint32_t ref_faces,
                           uint32_t ref_points, float tol, float *out_positions,
                           char *err, size_t errlen);

/* A static English name of an mdraco_status ("invalid", "limit", ...). */
const char *mdraco_status_name(int status);

#ifdef __cplusplus
}
#endif
#endif
