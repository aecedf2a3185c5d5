/*
 * test_meshio.c - the OBJ/OFF readers, the validator and the OBJ writer.
 *
 * Every parse goes through an exactly-sized heap copy of the text (no NUL
 * after it), so that under ASan any read past `size` is caught.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <sys/stat.h>

#include "meshik.h"
#include "check.h"

static int parse_fmt(int off, const char *text, size_t size, const meshik_parse_options *opt,
                     meshik_mesh *m, meshik_error *err)
{
	char *copy = malloc(size ? size : 1);
	memcpy(copy, text, size);
	int rc = off ? meshik_mesh_parse_off(copy, size, opt, m, err)
	             : meshik_mesh_parse_obj(copy, size, opt, m, err);
	free(copy);
	return rc;
}

static int obj(const char *text, const meshik_parse_options *opt, meshik_mesh *m, meshik_error *err)
{
	return parse_fmt(0, text, strlen(text), opt, m, err);
}

static int off(const char *text, const meshik_parse_options *opt, meshik_mesh *m, meshik_error *err)
{
	return parse_fmt(1, text, strlen(text), opt, m, err);
}

static int tris_equal(const meshik_mesh *m, const uint32_t *t, size_t n)
{
	if (m->triangle_count != n)
		return 0;
	return memcmp(m->triangles, t, n * 3 * sizeof(uint32_t)) == 0;
}

static int is_zeroed(const meshik_mesh *m)
{
	return m->vertex_count == 0 && m->triangle_count == 0 && !m->positions && !m->triangles &&
	       m->polygons_triangulated == 0;
}

/* A failing parse: expected code, zeroed output, one-line message containing `needle`. */
static void expect_fail(const char *name, int is_off, const char *text, const meshik_parse_options *opt,
                        int code, const char *needle)
{
	meshik_mesh m;
	meshik_error e = { 0, "" };
	int rc = parse_fmt(is_off, text, strlen(text), opt, &m, &e);
	int ok = rc == code && e.code == code && is_zeroed(&m) && e.message[0] &&
	         !strchr(e.message, '\n') && (!needle || strstr(e.message, needle));
	CHECK(name, ok, "rc %d (%s) want %d (%s), message '%s' (want '%s')", rc,
	      meshik_status_name(rc), code, meshik_status_name(code), e.message, needle ? needle : "");
	if (rc == 0)
		meshik_mesh_free(&m);
}

static const char *TET =
	"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
	"f 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n";
static const uint32_t TET_T[] = { 0, 2, 1, 0, 1, 3, 1, 2, 3, 0, 3, 2 };
static const double TET_V[] = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1 };

static void test_obj_forms(void)
{
	const char *forms[] = {
		TET,
		"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\n"
		"f 1/1 3/1 2/1\nf 1/1 2/1 4/1\nf 2/1 3/1 4/1\nf 1/1 4/1 3/1\n",
		"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvn 0 0 1\n"
		"f 1/1/1 3/1/1 2/1/1\nf 1/1/1 2/1/1 4/1/1\nf 2/1/1 3/1/1 4/1/1\nf 1/1/1 4/1/1 3/1/1\n",
		"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\n"
		"f 1//1 3//1 2//1\nf 1//1 2//1 4//1\nf 2//1 3//1 4//1\nf 1//1 4//1 3//1\n",
		/* negative indices, all relative to the four vertices */
		"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
		"f -4 -2 -3\nf -4/-1 -3/-1 -1/-1\nf -3//-1 -2//-1 -1//-1\nf -4 -1 -2\n",
		/* CRLF, comments, blank lines, other statements, w and colours, tabs */
		"# a tetrahedron\r\nmtllib x.mtl\r\no tet\r\ng g1\r\ns off\r\n\r\n"
		"v 0 0 0 1\r\nv 1 0 0 0.5 0.5 0.5\r\nv\t0 1 0   # inline comment\r\nv 0 0 1\r\n"
		"usemtl m\r\nf 1 3 2\r\nf 1 2 4\r\n   \r\nf 2 3 4\r\nl 1 2\r\np 1\r\nf 1 4 3",
		/* bare CR line ends (classic Mac) and no final newline */
		"v 0 0 0\rv 1 0 0\rv 0 1 0\rv 0 0 1\rf 1 3 2\rf 1 2 4\rf 2 3 4\rf 1 4 3",
		/* positive forward references: faces before vertices */
		"f 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n",
		/* exponent and signed forms of numbers */
		"v 0e0 -0 +0\nv 1.0 0. 0\nv .0 1e0 0\nv 0 0 10e-1\n"
		"f 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n",
	};
	const char *names[] = { "obj form a", "obj form a/b", "obj form a/b/c", "obj form a//c",
	                        "obj negative indices", "obj CRLF comments statements",
	                        "obj bare CR line ends", "obj forward references", "obj number forms" };
	for (size_t i = 0; i < sizeof forms / sizeof forms[0]; i++) {
		meshik_mesh m;
		meshik_error e;
		int rc = obj(forms[i], NULL, &m, &e);
		int ok = rc == 0 && e.code == 0 && m.vertex_count == 4 && tris_equal(&m, TET_T, 4) &&
		         m.polygons_triangulated == 0;
		for (int k = 0; ok && k < 12; k++)
			ok = m.positions[k] == TET_V[k]; /* value compare: -0 == 0 */
		CHECK(names[i], ok, "rc %d '%s', %zu vertices %zu triangles", rc, rc ? e.message : "",
		      m.vertex_count, m.triangle_count);
		meshik_mesh_free(&m);
	}

	/* Negative indices are relative to the vertices read SO FAR. */
	meshik_mesh m;
	meshik_error e;
	int rc = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 0 0 1\nf -4 -3 -1\nf -1 -2 -4\n", NULL, &m, &e);
	uint32_t want[] = { 0, 1, 2, 0, 1, 3, 3, 2, 0 };
	CHECK("obj negative indices relative to vertices so far", rc == 0 && tris_equal(&m, want, 3),
	      "rc %d '%s'", rc, e.message);
	meshik_mesh_free(&m);
}

static void test_obj_polygons(void)
{
	const char *quad = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 0.5 1\n"
	                   "f 1 2 3 4\nf 1 2 5\nf 5 4 3 2 1\n";
	meshik_mesh m;
	meshik_error e;
	int rc = obj(quad, NULL, &m, &e);
	uint32_t want[] = { 0, 1, 2, 0, 2, 3, 0, 1, 4, 4, 3, 2, 4, 2, 1, 4, 1, 0 };
	CHECK("obj polygons fan-triangulated and counted",
	      rc == 0 && tris_equal(&m, want, 6) && m.polygons_triangulated == 2,
	      "rc %d '%s' triangles %zu polygons %zu", rc, e.message, m.triangle_count,
	      m.polygons_triangulated);
	meshik_mesh_free(&m);

	meshik_parse_options opt;
	meshik_parse_options_default(&opt);
	CHECK("parse options default", opt.max_vertices == 0 && opt.max_triangles == 0 &&
	      opt.triangulate_polygons == 1, "defaults wrong");
	opt.triangulate_polygons = 0;
	expect_fail("obj polygons rejected when asked", 0, quad, &opt, MESHIK_EPARSE, "line 6");
	/* triangles alone still pass with triangulation off */
	rc = obj(TET, &opt, &m, &e);
	CHECK("obj triangles accepted with triangulation off", rc == 0 && m.triangle_count == 4,
	      "rc %d '%s'", rc, e.message);
	meshik_mesh_free(&m);
}

static void test_obj_errors(void)
{
	const char *V3 = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
	char buf[512];
#define WITH(s) (snprintf(buf, sizeof buf, "%s%s", V3, (s)), buf)
	expect_fail("obj index out of range", 0, WITH("f 1 2 4\n"), NULL, MESHIK_EMESH, "line 4");
	expect_fail("obj index far out of range", 0, WITH("f 1 2 99999999999999999999999\n"), NULL,
	            MESHIK_EMESH, "line 4");
	expect_fail("obj index 0", 0, WITH("f 0 1 2\n"), NULL, MESHIK_EMESH, "line 4");
	expect_fail("obj negative index out of range", 0, WITH("f -1 -2 -4\n"), NULL, MESHIK_EMESH, "line 4");
	expect_fail("obj negative index before any vertex", 0, "f -1 -2 -3\nv 0 0 0\n", NULL, MESHIK_EMESH,
	            "line 1");
	expect_fail("obj NaN coordinate", 0, "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", NULL, MESHIK_EMESH,
	            "line 2");
	expect_fail("obj Inf coordinate", 0, "v 0 0 0\nv 1 0 0\nv 0 -inf 0\nf 1 2 3\n", NULL, MESHIK_EMESH,
	            "line 3");
	expect_fail("obj overflowing coordinate", 0, "v 1e400 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", NULL,
	            MESHIK_EMESH, "line 1");
	expect_fail("obj empty file", 0, "", NULL, MESHIK_EMESH, "empty");
	expect_fail("obj only comments", 0, "# nothing\n\n   \r\n", NULL, MESHIK_EMESH, "no vertices");
	expect_fail("obj no faces", 0, V3, NULL, MESHIK_EMESH, "no faces");
	expect_fail("obj truncated vertex line", 0, "v 0 0 0\nv 1 0", NULL, MESHIK_EPARSE, "line 2");
	expect_fail("obj truncated number", 0, WITH("v 1 2 3e"), NULL, MESHIK_EPARSE, "line 4");
	expect_fail("obj truncated face line", 0, WITH("f 1 2"), NULL, MESHIK_EPARSE, "line 4");
	expect_fail("obj face with one corner", 0, WITH("f 1\n"), NULL, MESHIK_EPARSE, "1 corner");
	expect_fail("obj face with no corners", 0, WITH("f\n"), NULL, MESHIK_EPARSE, "0 corners");
	expect_fail("obj bad corner text", 0, WITH("f 1 2 x\n"), NULL, MESHIK_EPARSE, "line 4");
	expect_fail("obj bad texture index", 0, WITH("f 1/a 2 3\n"), NULL, MESHIK_EPARSE, "line 4");
	expect_fail("obj four-part corner", 0, WITH("f 1/1/1/1 2 3\n"), NULL, MESHIK_EPARSE, "line 4");
	expect_fail("obj empty vertex index", 0, WITH("f /1 2 3\n"), NULL, MESHIK_EPARSE, "line 4");
	expect_fail("obj bad coordinate", 0, "v 0 0 0\nv 1 0x 0\n", NULL, MESHIK_EPARSE, "line 2");
	expect_fail("obj NUL inside a number", 0, "v 0 0 0\nv 1 0\0 0\n", NULL, MESHIK_EPARSE, NULL);
	/* the NUL above ends strlen: check an explicit NUL in the middle too */
	{
		const char t[] = "v 0 0 0\nv 1 0 0\nv 0 1\0000 0\nf 1 2 3\n";
		meshik_mesh m;
		meshik_error e;
		int rc = parse_fmt(0, t, sizeof t - 1, NULL, &m, &e);
		CHECK("obj embedded NUL byte", rc == MESHIK_EPARSE && strstr(e.message, "line 3"),
		      "rc %d '%s'", rc, e.message);
		if (rc == 0)
			meshik_mesh_free(&m);
	}
	char longnum[300];
	memset(longnum, '1', sizeof longnum);
	memcpy(longnum, "v 0 0 ", 6);
	longnum[sizeof longnum - 1] = '\0';
	expect_fail("obj overlong number token", 0, longnum, NULL, MESHIK_EPARSE, "line 1");
#undef WITH
	meshik_mesh m;
	meshik_error e;
	CHECK("obj NULL data with size", meshik_mesh_parse_obj(NULL, 5, NULL, &m, &e) == MESHIK_EINVAL &&
	      is_zeroed(&m), "want EINVAL");
	CHECK("obj NULL out", meshik_mesh_parse_obj("v", 1, NULL, NULL, &e) == MESHIK_EINVAL, "want EINVAL");
	CHECK("obj NULL err allowed", meshik_mesh_parse_obj("", 0, NULL, &m, NULL) == MESHIK_EMESH,
	      "want EMESH");
}

static void test_limits(void)
{
	meshik_parse_options opt;
	meshik_parse_options_default(&opt);
	opt.max_vertices = 3;
	expect_fail("obj vertex limit", 0, TET, &opt, MESHIK_ELIMIT, "line 4");
	meshik_mesh m;
	meshik_error e;
	opt.max_vertices = 4;
	int rc = obj(TET, &opt, &m, &e);
	CHECK("obj vertex limit exactly met", rc == 0, "rc %d '%s'", rc, e.message);
	meshik_mesh_free(&m);
	meshik_parse_options_default(&opt);
	opt.max_triangles = 3;
	expect_fail("obj triangle limit", 0, TET, &opt, MESHIK_ELIMIT, "line 8");
	opt.max_triangles = 1;
	expect_fail("obj triangle limit on a polygon", 0, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
	            &opt, MESHIK_ELIMIT, "line 5");
	meshik_parse_options_default(&opt);
	opt.max_vertices = 1000;
	expect_fail("off declared vertex count over limit", 1, "OFF\n1001 1 0\n", &opt, MESHIK_ELIMIT, "1001");
	expect_fail("off huge declared count", 1, "OFF\n99999999999999999999999 1 0\n0 0 0\n", NULL,
	            MESHIK_ELIMIT, "line 2");
	/* Huge declared counts allocate nothing up front: the file is simply truncated. */
	expect_fail("off huge count is truncation, not allocation", 1, "OFF\n4000000000 1 0\n0 0 0\n",
	            NULL, MESHIK_EPARSE, "truncated");
}

static void test_off(void)
{
	const char *good[] = {
		"OFF\n4 4 6\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 1 2 3\n3 0 3 2\n",
		"# comment first\nOFF # header\n\n4 4 0\n# vertices\n0 0 0\n1 0 0\n0 1 0\n0 0 1 # last\n"
		"3 0 2 1\n3 0 1 3\n3 1 2 3\n3 0 3 2",
		"OFF 4 4 6\r\n0 0 0\r\n1 0 0\r\n0 1 0\r\n0 0 1\r\n3 0 2 1\r\n3 0 1 3\r\n3 1 2 3\r\n3 0 3 2\r\n",
		"4 4 6\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 1 2 3\n3 0 3 2\n",
		"COFF\n4 4\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 1 1 1 1\n0 0 1 1 1 1 1\n"
		"3 0 2 1 255 0 0\n3 0 1 3\n3 1 2 3\n3 0 3 2\ntrailing text ignored\n",
	};
	const char *names[] = { "off basic", "off comments blank lines no final newline",
	                        "off counts on header line CRLF", "off without header",
	                        "off colour variant and trailing text" };
	for (size_t i = 0; i < sizeof good / sizeof good[0]; i++) {
		meshik_mesh m;
		meshik_error e;
		int rc = off(good[i], NULL, &m, &e);
		int ok = rc == 0 && m.vertex_count == 4 && tris_equal(&m, TET_T, 4) &&
		         memcmp(m.positions, TET_V, sizeof TET_V) == 0;
		CHECK(names[i], ok, "rc %d '%s'", rc, rc ? e.message : "");
		meshik_mesh_free(&m);
	}
	meshik_mesh m;
	meshik_error e;
	int rc = off("OFF\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n.5 .5 1\n4 0 1 2 3\n3 0 1 4\n", NULL, &m, &e);
	uint32_t want[] = { 0, 1, 2, 0, 2, 3, 0, 1, 4 };
	CHECK("off polygon triangulated", rc == 0 && tris_equal(&m, want, 3) && m.polygons_triangulated == 1,
	      "rc %d '%s'", rc, e.message);
	meshik_mesh_free(&m);
	meshik_parse_options opt;
	meshik_parse_options_default(&opt);
	opt.triangulate_polygons = 0;
	expect_fail("off polygon rejected", 1, "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n", &opt,
	            MESHIK_EPARSE, "line 7");

	const char *H = "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n";
	char buf[256];
#define WITH(s) (snprintf(buf, sizeof buf, "%s%s", H, (s)), buf)
	expect_fail("off index out of range", 1, WITH("3 0 1 3\n"), NULL, MESHIK_EMESH, "line 6");
	expect_fail("off negative index", 1, WITH("3 0 -1 2\n"), NULL, MESHIK_EMESH, "line 6");
	expect_fail("off face with 2 corners", 1, WITH("2 0 1\n"), NULL, MESHIK_EPARSE, "line 6");
	expect_fail("off face shorter than declared", 1, WITH("3 0 1\n"), NULL, MESHIK_EPARSE, "line 6");
	expect_fail("off bad corner count", 1, WITH("x 0 1 2\n"), NULL, MESHIK_EPARSE, "line 6");
	expect_fail("off bad index", 1, WITH("3 0 1 2.5\n"), NULL, MESHIK_EPARSE, "line 6");
	expect_fail("off missing faces", 1, H, NULL, MESHIK_EPARSE, "truncated");
#undef WITH
	expect_fail("off missing vertices", 1, "OFF\n3 1 0\n0 0 0\n1 0 0\n", NULL, MESHIK_EPARSE, "truncated");
	expect_fail("off truncated vertex line", 1, "OFF\n3 1 0\n0 0 0\n1 0\n", NULL, MESHIK_EPARSE, "line 4");
	expect_fail("off NaN coordinate", 1, "OFF\n3 1 0\n0 0 0\n1 NaN 0\n0 1 0\n3 0 1 2\n", NULL,
	            MESHIK_EMESH, "line 4");
	expect_fail("off empty", 1, "", NULL, MESHIK_EMESH, "empty");
	expect_fail("off header only", 1, "OFF\n", NULL, MESHIK_EMESH, "empty");
	expect_fail("off bad counts", 1, "OFF\n3 x 0\n", NULL, MESHIK_EPARSE, "line 2");
	expect_fail("off one count", 1, "OFF\n3\n", NULL, MESHIK_EPARSE, "line 2");
	expect_fail("off too many counts", 1, "OFF\n3 1 0 7\n", NULL, MESHIK_EPARSE, "line 2");
	expect_fail("off negative count", 1, "OFF\n-3 1 0\n", NULL, MESHIK_EPARSE, "line 2");
	expect_fail("off zero vertices", 1, "OFF\n0 1 0\n", NULL, MESHIK_EMESH, "no vertices");
	expect_fail("off zero faces", 1, "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", NULL, MESHIK_EMESH, "no faces");
	expect_fail("off other dimension rejected", 1, "4OFF\n3 1 0\n", NULL, MESHIK_EPARSE, "variant");
}

static void test_validate(void)
{
	meshik_error e;
	double p[] = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 2, 0, 0, 0, 0, 0 };
	uint32_t good[] = { 0, 1, 2 };
	CHECK("validate good triangle", meshik_mesh_validate(p, 5, good, 1, &e) == 0, "'%s'", e.message);
	uint32_t collinear[] = { 0, 1, 2, 0, 1, 3 };
	int rc = meshik_mesh_validate(p, 5, collinear, 2, &e);
	CHECK("validate collinear triangle", rc == MESHIK_EMESH && strstr(e.message, "triangle 1"),
	      "rc %d '%s'", rc, e.message);
	uint32_t repeated[] = { 0, 1, 1 };
	rc = meshik_mesh_validate(p, 5, repeated, 1, &e);
	CHECK("validate repeated corner", rc == MESHIK_EMESH && strstr(e.message, "triangle 0"),
	      "rc %d '%s'", rc, e.message);
	uint32_t coincident[] = { 0, 1, 4 }; /* vertices 0 and 4 are at the same place */
	rc = meshik_mesh_validate(p, 5, coincident, 1, &e);
	CHECK("validate coincident corners", rc == MESHIK_EMESH, "rc %d '%s'", rc, e.message);
	uint32_t range[] = { 0, 1, 5 };
	rc = meshik_mesh_validate(p, 5, range, 1, &e);
	CHECK("validate index out of range", rc == MESHIK_EMESH && strstr(e.message, "5"), "rc %d '%s'", rc,
	      e.message);
	CHECK("validate no triangles", meshik_mesh_validate(p, 5, good, 0, &e) == MESHIK_EMESH, "'%s'",
	      e.message);
	double q[9] = { 0, 0, 0, 1, 0, 0, 0, NAN, 0 };
	rc = meshik_mesh_validate(q, 3, good, 1, &e);
	CHECK("validate NaN vertex", rc == MESHIK_EMESH && strstr(e.message, "vertex 2"), "rc %d '%s'", rc,
	      e.message);
	/* The area test is relative: tiny and huge well-shaped triangles pass,
	 * a sliver whose height is 1e-13 of its length fails. */
	double tiny[9] = { 0, 0, 0, 1e-150, 0, 0, 0, 1e-150, 0 };
	double huge[9] = { 0, 0, 0, 1e150, 0, 0, 0, 1e150, 0 };
	double sliver[9] = { 0, 0, 0, 1, 0, 0, 0.5, 1e-13, 0 };
	double thin[9] = { 0, 0, 0, 1, 0, 0, 0.5, 1e-9, 0 };
	CHECK("validate tiny triangle is fine", meshik_mesh_validate(tiny, 3, good, 1, &e) == 0, "'%s'", e.message);
	CHECK("validate huge triangle is fine", meshik_mesh_validate(huge, 3, good, 1, &e) == 0, "'%s'", e.message);
	CHECK("validate sliver is degenerate", meshik_mesh_validate(sliver, 3, good, 1, &e) == MESHIK_EMESH,
	      "accepted");
	CHECK("validate thin but valid", meshik_mesh_validate(thin, 3, good, 1, &e) == 0, "'%s'", e.message);
	/* A degenerate triangle parses (the reader does not judge areas) and
	 * validate then rejects it. */
	meshik_mesh m;
	rc = obj("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", NULL, &m, &e);
	int vrc = rc == 0 ? meshik_mesh_validate(m.positions, m.vertex_count, m.triangles, m.triangle_count, &e)
	                  : rc;
	CHECK("degenerate triangle parses, validate rejects", rc == 0 && vrc == MESHIK_EMESH, "rc %d vrc %d", rc,
	      vrc);
	meshik_mesh_free(&m);
}

static void test_write_and_load(void)
{
	char dir[] = "/tmp/test_meshio_XXXXXX";
	if (!mkdtemp(dir)) {
		CHECK("temp dir", 0, "mkdtemp failed");
		return;
	}
	char path[256], offpath[256];
	snprintf(path, sizeof path, "%s/m.obj", dir);
	snprintf(offpath, sizeof offpath, "%s/M.OFF", dir);
	double p[12] = { 0.1, 1.0 / 3.0, -2e-17, 1e300, 0, 0, 0, 3.14159265358979, 0, 0, 0, -7.5 };
	FILE *f = fopen(path, "w");
	meshik_error e;
	int rc = meshik_mesh_write_obj(f, p, 4, TET_T, 4, &e);
	fclose(f);
	meshik_mesh m;
	int lrc = meshik_mesh_load(path, NULL, &m, &e);
	CHECK("write then load round-trips exactly",
	      rc == 0 && lrc == 0 && m.vertex_count == 4 && memcmp(m.positions, p, sizeof p) == 0 &&
	      tris_equal(&m, TET_T, 4), "rc %d lrc %d '%s'", rc, lrc, e.message);
	meshik_mesh_free(&m);
	meshik_mesh_free(&m); /* twice is fine: zeroed */
	meshik_mesh_free(NULL);

	f = fopen(offpath, "w");
	fputs("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", f);
	fclose(f);
	lrc = meshik_mesh_load(offpath, NULL, &m, &e);
	CHECK("load picks OFF by extension, case-insensitive", lrc == 0 && m.triangle_count == 1, "lrc %d '%s'",
	      lrc, e.message);
	meshik_mesh_free(&m);

	f = fopen(path, "w");
	fputs("v 0 0 0\nv 1 0 0\nf 1 2 3\n", f);
	fclose(f);
	lrc = meshik_mesh_load(path, NULL, &m, &e);
	CHECK("load reports path and line", lrc == MESHIK_EMESH && strstr(e.message, path) &&
	      strstr(e.message, "line 3"), "lrc %d '%s'", lrc, e.message);
	char missing[300];
	snprintf(missing, sizeof missing, "%s/missing.obj", dir);
	lrc = meshik_mesh_load(missing, NULL, &m, &e);
	CHECK("load missing file", lrc == MESHIK_EIO && strstr(e.message, "missing.obj") && is_zeroed(&m),
	      "lrc %d '%s'", lrc, e.message);
	lrc = meshik_mesh_load(dir, NULL, &m, &e);
	CHECK("load a directory", lrc == MESHIK_EIO, "lrc %d '%s'", lrc, e.message);

	f = fopen("/dev/full", "w");
	if (f) {
		rc = meshik_mesh_write_obj(f, p, 4, TET_T, 4, &e);
		fclose(f);
		CHECK("write error reported", rc == MESHIK_EIO, "rc %d", rc);
	}
	unlink(path);
	unlink(offpath);
	rmdir(dir);
}

static void test_status_names(void)
{
	int codes[] = { MESHIK_OK, MESHIK_EINVAL, MESHIK_ENOMEM, MESHIK_EPARSE, MESHIK_EMESH,
	                MESHIK_EMISMATCH, MESHIK_EHANDLES, MESHIK_ENUMERIC, MESHIK_ELIMIT, MESHIK_EIO };
	const char *names[] = { "ok", "invalid_argument", "out_of_memory", "parse_error", "invalid_mesh",
	                        "mismatch", "invalid_handles", "numeric", "limit", "io" };
	int ok = 1;
	for (int i = 0; i < 10; i++)
		ok &= strcmp(meshik_status_name(codes[i]), names[i]) == 0;
	ok &= strcmp(meshik_status_name(-100), "unknown") == 0 && strcmp(meshik_status_name(1), "unknown") == 0;
	CHECK("status names", ok, "a name differs");
}

/* ------------------------------------------------------------------------ */
/* Fuzz-ish: prefixes and mutations must return cleanly                     */
/* ------------------------------------------------------------------------ */

static uint64_t rng_state = 0x9e3779b97f4a7c15ull;
static uint64_t rng(void)
{
	rng_state ^= rng_state << 13;
	rng_state ^= rng_state >> 7;
	rng_state ^= rng_state << 17;
	return rng_state;
}

/* 0 if the result is coherent: a valid status; on success, sane arrays. */
static int coherent(int rc, const meshik_mesh *m, const meshik_error *e)
{
	if (rc == 0) {
		if (!m->vertex_count || !m->triangle_count || !m->positions || !m->triangles)
			return 0;
		for (size_t i = 0; i < 3 * m->triangle_count; i++)
			if (m->triangles[i] >= m->vertex_count)
				return 0;
		for (size_t i = 0; i < 3 * m->vertex_count; i++)
			if (!isfinite(m->positions[i]))
				return 0;
		return 1;
	}
	return (rc == MESHIK_EPARSE || rc == MESHIK_EMESH || rc == MESHIK_ELIMIT) && is_zeroed(m) &&
	       e->code == rc && e->message[0] && !strchr(e->message, '\n') &&
	       strlen(e->message) < sizeof e->message;
}

static void fuzz(const char *name, int is_off, const char *text)
{
	size_t n = strlen(text);
	meshik_mesh m;
	meshik_error e;
	size_t bad = 0, okcount = 0, runs = 0;
	char first[400] = "";
	for (size_t k = 0; k <= n; k++) {
		int rc = parse_fmt(is_off, text, k, NULL, &m, &e);
		runs++;
		if (!coherent(rc, &m, &e) && !bad++)
			snprintf(first, sizeof first, "prefix %zu: rc %d '%s'", k, rc, e.message);
		if (rc == 0) {
			okcount++;
			meshik_mesh_free(&m);
		}
	}
	/* The full text parses; prefixes cut inside the first face line don't. */
	CHECK(name, bad == 0 && okcount >= 1, "%zu incoherent results, first %s", bad, first);

	static const char alphabet[] = "0123456789-+./ \n\r\t#vfeEnaiOF\0\xff";
	char *buf = malloc(n + 64);
	char nm[128];
	snprintf(nm, sizeof nm, "%s mutations", name);
	bad = 0;
	for (int it = 0; it < 4000; it++) {
		memcpy(buf, text, n);
		size_t len = n;
		int edits = 1 + (int)(rng() % 4);
		for (int j = 0; j < edits; j++) {
			size_t at = (size_t)(rng() % len);
			uint64_t r = rng();
			char c = (r & 1) ? alphabet[(r >> 8) % (sizeof alphabet)] : (char)(r >> 16);
			switch ((r >> 4) % 3) {
			case 0: buf[at] = c; break;                         /* replace */
			case 1: memmove(buf + at, buf + at + 1, len - at - 1); len--; break; /* delete */
			default:                                            /* insert */
				if (len < n + 60) { memmove(buf + at + 1, buf + at, len - at); buf[at] = c; len++; }
			}
			if (len == 0)
				break;
		}
		int rc = parse_fmt(is_off, buf, len, NULL, &m, &e);
		runs++;
		if (!coherent(rc, &m, &e) && !bad++)
			snprintf(first, sizeof first, "mutation %d: rc %d '%s'", it, rc, e.message);
		if (rc == 0)
			meshik_mesh_free(&m);
	}
	free(buf);
	CHECK(nm, bad == 0, "%zu incoherent results, first %s", bad, first);
}

int main(void)
{
	test_status_names();
	test_obj_forms();
	test_obj_polygons();
	test_obj_errors();
	test_limits();
	test_off();
	test_validate();
	test_write_and_load();
	fuzz("obj fuzz prefixes", 0,
	     "# fuzz\r\nv 0 0 0\nv 1.5 0 0\r\nv 0 1e0 0\nv 0 0 -1\nvt 0 0\nvn 0 0 1\n"
	     "f 1 2 3\nf 1/1 2/1 4/1\nf -3//1 -2//1 -1//1\nf 1/1/1 4/1/1 3/1/1 2/1/1\ng x\n");
	fuzz("off fuzz prefixes", 1,
	     "OFF\n# c\n4 3 0\n0 0 0\n1.5 0 0\n0 1e0 0\n0 0 -1\n3 0 1 2\n3 0 1 3\n4 0 3 2 1\n");
	return CHECK_DONE();
}
