/*
 * meshin.c - meshes in (OBJ, OFF, Draco) and positions out (float32, Draco,
 * positions frames), on untrusted bytes with the daemon's caps
 * (DESIGN.md, "Meshes in").
 */
#include <ctype.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "model.h"
#include "mdraco.h"
#include "mframe.h"

void mkd_meshbuf_free(mkd_meshbuf *m)
{
	free(m->positions);
	free(m->triangles);
	free(m->point_ids);
	memset(m, 0, sizeof *m);
}

static int ends_with(const char *s, const char *suffix)
{
	size_t n = strlen(s), k = strlen(suffix);
	return n >= k && !strcasecmp(s + n - k, suffix);
}

const char *mkd_meshin_kind(const char *content_type, const char *filename, const char *data,
                            size_t len)
{
	if (content_type && !strcasecmp(content_type, "application/x-draco"))
		return "draco";
	if (filename && (ends_with(filename, ".drc") || ends_with(filename, ".draco")))
		return "draco";
	if (len >= 5 && !memcmp(data, "DRACO", 5))
		return "draco";
	if (filename && ends_with(filename, ".off"))
		return "off";
	if (content_type && (!strcasecmp(content_type, "model/off") ||
	                     !strcasecmp(content_type, "application/off")))
		return "off";
	size_t i = 0;
	while (i < len && isspace((unsigned char)data[i]))
		i++;
	if (len - i >= 3 && !memcmp(data + i, "OFF", 3))
		return "off";
	return "obj";
}

static void draco_status(int rc, unsigned *status, const char **code)
{
	switch (rc) {
	case MDRACO_E_LIMIT: *status = 422; *code = "limit_exceeded"; break;
	case MDRACO_E_TOO_LARGE: *status = 413; *code = "payload_too_large"; break;
	case MDRACO_E_ORDER: *status = 422; *code = "vertex_order"; break;
	case MDRACO_E_MISMATCH: *status = 422; *code = "mismatch"; break;
	case MDRACO_E_NOMEM: *status = 503; *code = "too_many"; break;
	case MDRACO_E_INTERNAL: *status = 500; *code = "internal"; break;
	case MDRACO_E_ARG: *status = 400; *code = "bad_request"; break;
	default: *status = 422; *code = "invalid_mesh"; break;
	}
}

/* A refusal: the status and code of an mdraco error, the message. */
static int meshin_fail(int rc, unsigned *status, const char **code, char *msg, size_t msg_size,
                       const char *fmt, ...)
{
	va_list ap;
	draco_status(rc, status, code);
	va_start(ap, fmt);
	vsnprintf(msg, msg_size, fmt, ap);
	va_end(ap);
	return -1;
}

static void draco_limits(mkd_daemon *d, mdraco_limits *lim, int expect)
{
	memset(lim, 0, sizeof *lim);
	lim->max_bytes = d->cfg.max_body_mb * 1024 * 1024;
	lim->max_points = d->cfg.max_vertices > UINT32_MAX ? UINT32_MAX : (uint32_t)d->cfg.max_vertices;
	lim->max_faces = d->cfg.max_triangles > UINT32_MAX ? UINT32_MAX : (uint32_t)d->cfg.max_triangles;
	lim->expect = expect;
}

int mkd_meshin_parse(mkd_daemon *d, const char *kind, const char *data, size_t len,
                     mkd_meshbuf *out, unsigned *status, const char **code, char *msg,
                     size_t msg_size)
{
	memset(out, 0, sizeof *out);
	if (!strcmp(kind, "draco")) {
		mdraco_limits lim;
		draco_limits(d, &lim, MDRACO_EXPECT_MESH);
		mdraco_geometry g;
		int rc = mdraco_decode(data, len, &lim, &g, msg, msg_size);
		if (rc != MDRACO_OK) {
			draco_status(rc, status, code);
			return -1;
		}
		out->from_draco = 1;
		out->draco_is_mesh = g.is_mesh;
		out->vertex_count = g.num_points;
		out->triangle_count = g.num_faces;
		out->positions = malloc(3 * (size_t)g.num_points * sizeof(double));
		if (g.point_ids) {
			out->point_ids = malloc((size_t)g.num_points * sizeof(int32_t));
			if (out->point_ids)
				memcpy(out->point_ids, g.point_ids, (size_t)g.num_points * sizeof(int32_t));
		}
		out->triangles = malloc(3 * (size_t)g.num_faces * sizeof(uint32_t) + 1);
		if (!out->positions || !out->triangles || (g.point_ids && !out->point_ids)) {
			mdraco_geometry_free(&g);
			mkd_meshbuf_free(out);
			return meshin_fail(MDRACO_E_NOMEM, status, code, msg, msg_size, "out of memory");
		}
		for (size_t i = 0; i < 3 * (size_t)g.num_points; i++)
			out->positions[i] = g.positions[i];
		memcpy(out->triangles, g.triangles, 3 * (size_t)g.num_faces * sizeof(uint32_t));
		mdraco_geometry_free(&g);
		return 0;
	}
	meshik_parse_options opt;
	meshik_parse_options_default(&opt);
	opt.max_vertices = d->cfg.max_vertices;
	opt.max_triangles = d->cfg.max_triangles;
	meshik_mesh m;
	meshik_error err;
	int rc = !strcmp(kind, "off") ? meshik_mesh_parse_off(data, len, &opt, &m, &err)
	                              : meshik_mesh_parse_obj(data, len, &opt, &m, &err);
	if (rc != MESHIK_OK) {
		mkd_status_of_meshik(rc, status, code);
		snprintf(msg, msg_size, "%s", err.message);
		return -1;
	}
	out->vertex_count = m.vertex_count;
	out->triangle_count = m.triangle_count;
	out->positions = m.positions;
	out->triangles = m.triangles;
	return 0;
}

/* An OBJ/OFF example: the reference's vertex count and triangles, as they are. */
static int align_plain(const mkd_meshbuf *ref, const mkd_meshbuf *ex, size_t index, unsigned *status,
                       const char **code, char *msg, size_t msg_size)
{
	if (ex->vertex_count != ref->vertex_count)
		return meshin_fail(MDRACO_E_MISMATCH, status, code, msg, msg_size,
		                   "example %zu has %zu vertices, the reference %zu", index, ex->vertex_count,
		                   ref->vertex_count);
	if (ex->triangle_count != ref->triangle_count ||
	    memcmp(ex->triangles, ref->triangles, 3 * ref->triangle_count * sizeof(uint32_t)))
		return meshin_fail(MDRACO_E_MISMATCH, status, code, msg, msg_size,
		                   "example %zu: its triangles differ from the reference's", index);
	return 0;
}

/* A Draco example's positions in the reference's vertex order (the decoded
 * geometry rebuilt for the shim's matcher), or NULL with the refusal. */
static double *align_draco(const mkd_meshbuf *ref, const mkd_meshbuf *ex, size_t index, unsigned *status,
                           const char **code, char *msg, size_t msg_size)
{
	mdraco_geometry g;
	memset(&g, 0, sizeof g);
	g.is_mesh = ex->draco_is_mesh;
	g.num_points = (uint32_t)ex->vertex_count;
	g.num_faces = (uint32_t)ex->triangle_count;
	g.positions = malloc(3 * ex->vertex_count * sizeof(float) + 1);
	float *outp = malloc(3 * ref->vertex_count * sizeof(float) + 1);
	if (!g.positions || !outp) {
		free(g.positions);
		free(outp);
		meshin_fail(MDRACO_E_NOMEM, status, code, msg, msg_size, "out of memory");
		return NULL;
	}
	for (size_t i = 0; i < 3 * ex->vertex_count; i++)
		g.positions[i] = (float)ex->positions[i];
	g.triangles = ex->triangles;
	g.point_ids = ex->point_ids;
	char em[256];
	int rc = mdraco_match_reference(&g, ref->triangles, (uint32_t)ref->triangle_count,
	                                (uint32_t)ref->vertex_count, 0.0f, outp, em, sizeof em);
	free(g.positions);
	double *np = rc == MDRACO_OK ? malloc(3 * ref->vertex_count * sizeof(double)) : NULL;
	for (size_t i = 0; np && i < 3 * ref->vertex_count; i++)
		np[i] = outp[i];
	free(outp);
	if (rc != MDRACO_OK)
		meshin_fail(rc, status, code, msg, msg_size, "example %zu: %s", index, em);
	else if (!np)
		meshin_fail(MDRACO_E_NOMEM, status, code, msg, msg_size, "out of memory");
	return np;
}

int mkd_meshin_align(const mkd_meshbuf *ref, mkd_meshbuf *ex, size_t index, unsigned *status,
                     const char **code, char *msg, size_t msg_size)
{
	if (!ex->from_draco)
		return align_plain(ref, ex, index, status, code, msg, msg_size);
	double *np = align_draco(ref, ex, index, status, code, msg, msg_size);
	if (!np)
		return -1;
	free(ex->positions);
	ex->positions = np;
	ex->vertex_count = ref->vertex_count;
	free(ex->triangles);
	ex->triangles = NULL;
	ex->triangle_count = 0;
	free(ex->point_ids);
	ex->point_ids = NULL;
	ex->from_draco = 0;
	/* Connectivity now equals the reference's by construction. */
	ex->triangles = malloc(3 * ref->triangle_count * sizeof(uint32_t) + 1);
	if (ex->triangles) {
		memcpy(ex->triangles, ref->triangles, 3 * ref->triangle_count * sizeof(uint32_t));
		ex->triangle_count = ref->triangle_count;
	}
	return 0;
}

/* A Draco reference with point ids: put it in point-id order. */
int mkd_meshin_reference_order(mkd_meshbuf *ref, unsigned *status, const char **code, char *msg,
                               size_t msg_size)
{
	if (!ref->from_draco || !ref->point_ids)
		return 0;
	mdraco_geometry g;
	memset(&g, 0, sizeof g);
	g.is_mesh = ref->draco_is_mesh;
	g.num_points = (uint32_t)ref->vertex_count;
	g.num_faces = (uint32_t)ref->triangle_count;
	g.positions = malloc(3 * ref->vertex_count * sizeof(float) + 1);
	g.triangles = malloc(3 * ref->triangle_count * sizeof(uint32_t) + 1);
	g.point_ids = malloc(ref->vertex_count * sizeof(int32_t) + 1);
	if (!g.positions || !g.triangles || !g.point_ids) {
		mdraco_geometry_free(&g);
		return meshin_fail(MDRACO_E_NOMEM, status, code, msg, msg_size, "out of memory");
	}
	for (size_t i = 0; i < 3 * ref->vertex_count; i++)
		g.positions[i] = (float)ref->positions[i];
	memcpy(g.triangles, ref->triangles, 3 * ref->triangle_count * sizeof(uint32_t));
	memcpy(g.point_ids, ref->point_ids, ref->vertex_count * sizeof(int32_t));
	int rc = mdraco_apply_point_ids(&g, 0, 0.0f, msg, msg_size);
	if (rc != MDRACO_OK) {
		mdraco_geometry_free(&g);
		draco_status(rc, status, code);
		return -1;
	}
	double *np = malloc(3 * (size_t)g.num_points * sizeof(double) + 1);
	uint32_t *nt = malloc(3 * (size_t)g.num_faces * sizeof(uint32_t) + 1);
	if (!np || !nt) {
		free(np);
		free(nt);
		mdraco_geometry_free(&g);
		return meshin_fail(MDRACO_E_NOMEM, status, code, msg, msg_size, "out of memory");
	}
	for (size_t i = 0; i < 3 * (size_t)g.num_points; i++)
		np[i] = g.positions[i];
	memcpy(nt, g.triangles, 3 * (size_t)g.num_faces * sizeof(uint32_t));
	free(ref->positions);
	free(ref->triangles);
	free(ref->point_ids);
	ref->positions = np;
	ref->triangles = nt;
	ref->point_ids = NULL;
	ref->vertex_count = g.num_points;
	ref->triangle_count = g.num_faces;
	mdraco_geometry_free(&g);
	return 0;
}

void *mkd_positions_f32(const double *positions, size_t vertex_count, size_t *len)
{
	size_t n = 3 * vertex_count;
	float *f = malloc(n * sizeof(float) + 1);
	if (!f)
		return NULL;
	for (size_t i = 0; i < n; i++)
		f[i] = (float)positions[i]; /* little-endian host (x86-64, arm64) */
	*len = n * sizeof(float);
	return f;
}

void *mkd_positions_draco(const mkd_model *m, const double *positions, int bits, size_t *len,
                          char *msg, size_t msg_size)
{
	size_t fl;
	float *f = mkd_positions_f32(positions, m->vertex_count, &fl);
	if (!f) {
		snprintf(msg, msg_size, "out of memory");
		return NULL;
	}
	void *enc = NULL;
	size_t enc_len = 0;
	/* A point cloud, point i = vertex i: the client has the connectivity
	 * already, and a sequential Draco mesh stores the faces raw in every
	 * answer (larger than float32 on the elephant; the cloud is 4.5x smaller). */
	int rc = mdraco_encode_point_cloud(f, (uint32_t)m->vertex_count, NULL, bits, &enc, &enc_len, msg,
	                                   msg_size);
	free(f);
	if (rc != MDRACO_OK)
		return NULL;
	void *copy = malloc(enc_len + 1);
	if (copy)
		memcpy(copy, enc, enc_len);
	else
		snprintf(msg, msg_size, "out of memory");
	mdraco_free(enc);
	*len = enc_len;
	return copy;
}

int mkd_handles_from_draco(const mkd_model *m, const void *data, size_t len, mkd_handle **out,
                           size_t *count, char *msg, size_t msg_size)
{
	mdraco_limits lim;
	memset(&lim, 0, sizeof lim);
	lim.max_bytes = 64u * 1024 * 1024;
	lim.max_points = (uint32_t)(m->vertex_count < 16u * 1024 * 1024 ? m->vertex_count : 16u * 1024 * 1024);
	lim.max_faces = 0;
	lim.expect = MDRACO_EXPECT_ANY;
	mdraco_geometry g;
	*out = NULL;
	*count = 0;
	int rc = mdraco_decode(data, len, &lim, &g, msg, msg_size);
	if (rc != MDRACO_OK)
		return rc == MDRACO_E_TOO_LARGE || rc == MDRACO_E_LIMIT ? -2 : -1;
	if (!g.point_ids) {
		snprintf(msg, msg_size,
		         "a Draco handle update needs a point-id attribute (a generic integer attribute "
		         "naming each point's vertex in the reference)");
		mdraco_geometry_free(&g);
		return -1;
	}
	mkd_handle *h = calloc(g.num_points + 1, sizeof *h);
	unsigned char *seen = calloc(m->vertex_count + 1, 1);
	if (!h || !seen) {
		free(h);
		free(seen);
		mdraco_geometry_free(&g);
		snprintf(msg, msg_size, "out of memory");
		return -1;
	}
	for (uint32_t i = 0; i < g.num_points; i++) {
		int32_t v = g.point_ids[i];
		if (v < 0 || (size_t)v >= m->vertex_count) {
			snprintf(msg, msg_size, "point %u: vertex %d is out of range (model has %zu vertices)",
			         i, v, m->vertex_count);
			goto bad;
		}
		if (seen[v]) {
			snprintf(msg, msg_size, "point %u: vertex %d appears twice", i, v);
			goto bad;
		}
		seen[v] = 1;
		h[i].vertex = (uint32_t)v;
		for (int k = 0; k < 3; k++)
			h[i].pos[k] = g.positions[3 * i + k];
		snprintf(h[i].owner, sizeof h[i].owner, "http");
	}
	free(seen);
	*out = h;
	*count = g.num_points;
	mdraco_geometry_free(&g);
	return 0;
bad:
	free(seen);
	free(h);
	mdraco_geometry_free(&g);
	return -3;
}

void *mkd_positions_frame(const mkd_model *m, const double *positions, int format, int bits,
                          uint32_t seq, size_t *len)
{
	size_t nv = m->vertex_count;
	if (format == MKD_FMT_DRACO) {
		char msg[256];
		size_t dl;
		void *dr = mkd_positions_draco(m, positions, bits, &dl, msg, sizeof msg);
		if (!dr)
			return NULL;
		uint8_t *buf = malloc(MFRAME_HEADER_SIZE + dl);
		if (!buf) {
			free(dr);
			return NULL;
		}
		mframe_header h = {MFRAME_VERSION, MFRAME_DRACO, 0, seq, (uint32_t)nv};
		mframe_header_encode(buf, &h);
		memcpy(buf + MFRAME_HEADER_SIZE, dr, dl);
		free(dr);
		*len = MFRAME_HEADER_SIZE + dl;
		return buf;
	}
	size_t size = MFRAME_HEADER_SIZE + mframe_payload_size(format, nv);
	uint8_t *buf = malloc(size);
	if (!buf)
		return NULL;
	long long n = format == MKD_FMT_QUANT16
	                  ? mframe_encode_quant16_session(buf, size, seq, positions, nv,
	                                                  m->has_qbox ? &m->qbox : NULL)
	                  : mframe_encode_float32(buf, size, seq, positions, nv);
	if (n <= 0) {
		free(buf);
		return NULL;
	}
	*len = (size_t)n;
	return buf;
}
