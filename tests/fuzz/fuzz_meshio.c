/*
 * fuzz_meshio.c - libFuzzer target for the mesh text readers of
 * server/meshik/meshio.c: meshik_mesh_parse_obj and meshik_mesh_parse_off
 * (what the daemon runs on every uploaded OBJ/OFF part).
 *
 * Input: byte 0 chooses the reader and its options, the rest is the text:
 *   bit 0      0: OBJ, 1: OFF
 *   bit 1      triangulate_polygons (0 rejects n-gons)
 *   bits 2..3  limits: 0 none, 1 max 8 vertices and 8 triangles,
 *              2 max 1 vertex, 3 max 3 vertices and 1 triangle
 *
 * Invariants checked (abort on failure), beyond ASan/UBSan/LSan:
 *   - the status is one of the documented ones (EPARSE, EMESH, ELIMIT,
 *     ENOMEM on error); an error leaves *out zeroed and a non-empty
 *     message;
 *   - a parsed mesh has at least one vertex and one triangle, within the
 *     limits, every index below the vertex count, every coordinate finite,
 *     no polygon triangulated when that was off, and memory linear in the
 *     input (a vertex or a triangle costs at least two input bytes);
 *   - writing the mesh back (meshik_mesh_write_obj, and an OFF text written
 *     here) and reading it again gives the same triangles and bit-identical
 *     positions (%.17g round-trips a double);
 *   - meshik_mesh_validate returns OK or EMESH on it;
 *   - line endings do not matter: the same text with every "\n" turned
 *     into "\r\n" gives the same status and, parsed, the same mesh.
 * Run by tests/integration/fuzz_meshio.sh.
 */
#include "meshik.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void check_zeroed(const meshik_mesh *m)
{
	if (m->vertex_count || m->triangle_count || m->positions || m->triangles ||
	    m->polygons_triangulated)
		abort();
}

static void same_mesh(const meshik_mesh *a, const meshik_mesh *b)
{
	if (a->vertex_count != b->vertex_count || a->triangle_count != b->triangle_count)
		abort();
	if (memcmp(a->positions, b->positions, 3 * a->vertex_count * sizeof(double)) != 0)
		abort();
	if (memcmp(a->triangles, b->triangles, 3 * a->triangle_count * sizeof(uint32_t)) != 0)
		abort();
}

/* Writes m as OFF text (0-based, %.17g) into a malloc'd buffer. */
static char *write_off(const meshik_mesh *m, size_t *len)
{
	char *buf = NULL;
	FILE *f = open_memstream(&buf, len);
	if (!f)
		abort();
	fprintf(f, "OFF\n%zu %zu 0\n", m->vertex_count, m->triangle_count);
	for (size_t i = 0; i < m->vertex_count; i++)
		fprintf(f, "%.17g %.17g %.17g\n", m->positions[3 * i], m->positions[3 * i + 1],
		        m->positions[3 * i + 2]);
	for (size_t t = 0; t < m->triangle_count; t++)
		fprintf(f, "3 %u %u %u\n", m->triangles[3 * t], m->triangles[3 * t + 1],
		        m->triangles[3 * t + 2]);
	if (fclose(f) != 0)
		abort();
	return buf;
}

/* The text with every \n replaced by \r\n: parsed, the same outcome. */
static void check_crlf(const char *text, size_t n, int off, const meshik_parse_options *opt,
                       int rc, const meshik_mesh *m)
{
	size_t lf = 0;
	for (size_t i = 0; i < n; i++)
		lf += text[i] == '\n';
	char *t = malloc(n + lf + 1);
	if (!t)
		abort();
	size_t k = 0;
	for (size_t i = 0; i < n; i++) {
		if (text[i] == '\n')
			t[k++] = '\r';
		t[k++] = text[i];
	}
	meshik_mesh m2;
	meshik_error err;
	int rc2 = off ? meshik_mesh_parse_off(t, k, opt, &m2, &err)
	              : meshik_mesh_parse_obj(t, k, opt, &m2, &err);
	if (rc2 != rc)
		abort();
	if (rc == MESHIK_OK) {
		same_mesh(m, &m2);
		if (m2.polygons_triangulated != m->polygons_triangulated)
			abort();
	}
	meshik_mesh_free(&m2);
	free(t);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	if (size < 1)
		return 0;
	uint8_t mode = data[0];
	const char *text = (const char *)data + 1;
	size_t n = size - 1;
	int off = mode & 1;
	meshik_parse_options opt;
	meshik_parse_options_default(&opt);
	opt.triangulate_polygons = (mode >> 1) & 1;
	switch ((mode >> 2) & 3) {
	case 1: opt.max_vertices = 8; opt.max_triangles = 8; break;
	case 2: opt.max_vertices = 1; break;
	case 3: opt.max_vertices = 3; opt.max_triangles = 1; break;
	default: break;
	}

	meshik_mesh m;
	meshik_error err = {0, ""};
	memset(&m, 0x5a, sizeof m); /* must be overwritten either way */
	int rc = off ? meshik_mesh_parse_off(text, n, &opt, &m, &err)
	             : meshik_mesh_parse_obj(text, n, &opt, &m, &err);
	if (rc != MESHIK_ENOMEM)
		check_crlf(text, n, off, &opt, rc, &m);
	if (rc != MESHIK_OK) {
		if (rc != MESHIK_EPARSE && rc != MESHIK_EMESH && rc != MESHIK_ELIMIT &&
		    rc != MESHIK_ENOMEM)
			abort();
		if (err.code != rc || err.message[0] == '\0' ||
		    !memchr(err.message, '\0', sizeof err.message))
			abort();
		check_zeroed(&m);
		return 0;
	}

	if (m.vertex_count < 1 || m.triangle_count < 1 || !m.positions || !m.triangles)
		abort();
	if (opt.max_vertices && m.vertex_count > opt.max_vertices)
		abort();
	if (opt.max_triangles && m.triangle_count > opt.max_triangles)
		abort();
	if (!opt.triangulate_polygons && m.polygons_triangulated)
		abort();
	if (m.vertex_count > n / 2 + 1 || m.triangle_count > n / 2 + 1)
		abort();
	for (size_t i = 0; i < 3 * m.vertex_count; i++)
		if (!isfinite(m.positions[i]))
			abort();
	for (size_t i = 0; i < 3 * m.triangle_count; i++)
		if (m.triangles[i] >= m.vertex_count)
			abort();

	int vrc = meshik_mesh_validate(m.positions, m.vertex_count, m.triangles, m.triangle_count,
	                               &err);
	if (vrc != MESHIK_OK && vrc != MESHIK_EMESH)
		abort();

	/* round trip through the OBJ writer */
	char *buf = NULL;
	size_t len = 0;
	FILE *f = open_memstream(&buf, &len);
	if (!f || meshik_mesh_write_obj(f, m.positions, m.vertex_count, m.triangles,
	                                m.triangle_count, &err) != MESHIK_OK)
		abort();
	fclose(f);
	meshik_mesh back;
	if (meshik_mesh_parse_obj(buf, len, NULL, &back, &err) != MESHIK_OK)
		abort();
	same_mesh(&m, &back);
	meshik_mesh_free(&back);
	free(buf);

	/* and through an OFF text */
	buf = write_off(&m, &len);
	if (meshik_mesh_parse_off(buf, len, NULL, &back, &err) != MESHIK_OK)
		abort();
	same_mesh(&m, &back);
	meshik_mesh_free(&back);
	free(buf);

	meshik_mesh_free(&m);
	check_zeroed(&m);
	return 0;
}
