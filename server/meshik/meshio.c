/*
 * meshio.c - mesh input and output: OBJ and OFF readers, a validator and an
 * OBJ writer.
 *
 * Design. The readers take a byte range (data, size) that is not
 * NUL-terminated and may be hostile, so:
 *   - the text is walked as lines delimited by "\n", "\r\n" or a bare "\r",
 *     and every line is split into tokens by explicit lengths; nothing ever
 *     reads at or past data + size;
 *   - numbers go through strtod on a bounded NUL-terminated copy of the
 *     token (a token too long for the copy is a parse error), and the whole
 *     token must be consumed; indices go through a small integer parser that
 *     saturates instead of overflowing;
 *   - output arrays grow by doubling with overflow checks on every count and
 *     byte size, bounded by the caller's limits and by the uint32_t index
 *     type; memory stays linear in the input size because every vertex and
 *     every triangle costs at least two input bytes;
 *   - every error names the line (1-based) it was found on.
 * OBJ faces may reference vertices defined later in the file (the format
 * allows it) when indices are positive; negative indices are relative to
 * the vertices read so far. Positive indices are therefore range-checked at
 * the end, against the line of the largest one.
 * Degenerate triangles are left to meshik_mesh_validate, which also serves
 * meshes that arrive as arrays (the model and the daemon call it).
 */
#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "internal.h"

/* ------------------------------------------------------------------------ */
/* Growable arrays                                                          */
/* ------------------------------------------------------------------------ */

typedef struct vec {
	void *p;
	size_t n;   /* elements in use */
	size_t cap; /* elements allocated */
} vec;

/* Makes room for `extra` more elements of `elem` bytes, doubling. 0 or
 * MESHIK_ENOMEM/MESHIK_ELIMIT (the latter when a count or a byte size
 * would overflow). */
static int vec_reserve(vec *v, size_t extra, size_t elem)
{
	if (extra > SIZE_MAX - v->n)
		return MESHIK_ELIMIT;
	size_t need = v->n + extra;
	if (need <= v->cap)
		return 0;
	size_t cap = v->cap ? v->cap : 256;
	while (cap < need) {
		if (cap > SIZE_MAX / 2)
			return MESHIK_ELIMIT;
		cap *= 2;
	}
	if (cap > SIZE_MAX / elem)
		return MESHIK_ELIMIT;
	void *p = realloc(v->p, cap * elem);
	if (!p)
		return MESHIK_ENOMEM;
	v->p = p;
	v->cap = cap;
	return 0;
}

/* ------------------------------------------------------------------------ */
/* Lines and tokens                                                         */
/* ------------------------------------------------------------------------ */

typedef struct span {
	const char *s;
	size_t n;
} span;

typedef struct line_reader {
	const char *p, *end;
	size_t line; /* number of the line last returned, 1-based */
} line_reader;

/* Next line without its terminator; 0 at the end of the data. */
static int next_line(line_reader *r, span *out)
{
	if (r->p >= r->end)
		return 0;
	const char *s = r->p, *q = s;
	while (q < r->end && *q != '\n' && *q != '\r')
		q++;
	out->s = s;
	out->n = (size_t)(q - s);
	if (q < r->end) {
		if (*q == '\r' && q + 1 < r->end && q[1] == '\n')
			q += 2;
		else
			q++;
	}
	r->p = q;
	r->line++;
	return 1;
}

static int is_space(char c)
{
	return c == ' ' || c == '\t' || c == '\v' || c == '\f' || c == '\r';
}

/* Cuts the line at a '#' comment. */
static void strip_comment(span *l)
{
	const char *h = memchr(l->s, '#', l->n);
	if (h)
		l->n = (size_t)(h - l->s);
}

/* Next whitespace-separated token of *l (consumed); 0 when none is left. */
static int next_token(span *l, span *tok)
{
	size_t i = 0;
	while (i < l->n && is_space(l->s[i]))
		i++;
	if (i == l->n) {
		l->s += l->n;
		l->n = 0;
		return 0;
	}
	size_t j = i;
	while (j < l->n && !is_space(l->s[j]))
		j++;
	tok->s = l->s + i;
	tok->n = j - i;
	l->s += j;
	l->n -= j;
	return 1;
}

static int token_is(span t, const char *word)
{
	size_t n = strlen(word);
	return t.n == n && memcmp(t.s, word, n) == 0;
}

/* Parses a whole token as a double (strtod on a bounded copy). 0 on
 * success; -1 if it is not a number. Non-finite values are returned as
 * such: the callers decide. */
static int parse_double(span t, double *out)
{
	char buf[128];
	if (t.n == 0 || t.n >= sizeof buf)
		return -1;
	memcpy(buf, t.s, t.n);
	buf[t.n] = '\0';
	if (memchr(buf, '\0', t.n))
		return -1;
	char *end;
	errno = 0;
	double v = strtod(buf, &end);
	if (end != buf + t.n)
		return -1;
	/* ERANGE on underflow gives a usable denormal or 0; on overflow the
	 * value is +-HUGE_VAL, which the finiteness check then rejects. */
	*out = v;
	return 0;
}

/* Parses [+-]digits (the whole span) as a signed integer, saturating at
 * +-INT64_MAX so that huge values stay huge instead of wrapping.
 * 0 on success, -1 on bad syntax. */
static int parse_int(span t, int64_t *out)
{
	size_t i = 0;
	int neg = 0;
	if (i < t.n && (t.s[i] == '+' || t.s[i] == '-')) {
		neg = t.s[i] == '-';
		i++;
	}
	if (i == t.n)
		return -1;
	int64_t v = 0;
	for (; i < t.n; i++) {
		char c = t.s[i];
		if (c < '0' || c > '9')
			return -1;
		int d = c - '0';
		if (v > (INT64_MAX - d) / 10)
			v = INT64_MAX;
		else
			v = v * 10 + d;
	}
	*out = neg ? -v : v;
	return 0;
}

/* Prints at most 24 characters of a token for an error message. */
#define TOKFMT "%.*s%s"
#define TOKARG(t) (int)((t).n > 24 ? 24 : (t).n), (t).s, ((t).n > 24 ? "..." : "")

/* ------------------------------------------------------------------------ */
/* Shared parse state                                                       */
/* ------------------------------------------------------------------------ */

typedef struct parse_state {
	meshik_parse_options opt;
	vec pos;     /* double[3] per vertex, stored as 3 doubles */
	vec tri;     /* uint32_t[3] per triangle */
	vec corners; /* int64_t per corner of the current face */
	size_t polygons;
	meshik_error *err;
} parse_state;

static void state_init(parse_state *st, const meshik_parse_options *opt, meshik_error *err)
{
	memset(st, 0, sizeof *st);
	if (opt)
		st->opt = *opt;
	else
		meshik_parse_options_default(&st->opt);
	st->err = err;
}

static void state_free(parse_state *st)
{
	free(st->pos.p);
	free(st->tri.p);
	free(st->corners.p);
}

/* The largest vertex count a mesh may have: the caller's limit and the
 * uint32_t index type. */
static size_t vertex_limit(const parse_state *st)
{
	size_t lim = (size_t)UINT32_MAX;
	if (st->opt.max_vertices && st->opt.max_vertices < lim)
		lim = st->opt.max_vertices;
	return lim;
}

static size_t triangle_limit(const parse_state *st)
{
	size_t lim = SIZE_MAX / (3 * sizeof(uint32_t));
	if (st->opt.max_triangles && st->opt.max_triangles < lim)
		lim = st->opt.max_triangles;
	return lim;
}

static int grow_fail(parse_state *st, int rc, size_t line, const char *what)
{
	if (rc == MESHIK_ENOMEM)
		return meshik_fail(st->err, rc, "line %zu: out of memory reading %s", line, what);
	return meshik_fail(st->err, MESHIK_ELIMIT, "line %zu: too many %s", line, what);
}

static int add_vertex(parse_state *st, const double xyz[3], size_t line)
{
	size_t nv = st->pos.n / 3;
	if (nv >= vertex_limit(st))
		return meshik_fail(st->err, MESHIK_ELIMIT,
		                   "line %zu: more than %zu vertices (limit)", line, vertex_limit(st));
	for (int k = 0; k < 3; k++)
		if (!isfinite(xyz[k]))
			return meshik_fail(st->err, MESHIK_EMESH,
			                   "line %zu: vertex %zu has a non-finite coordinate (NaN or Inf)",
			                   line, nv + 1);
	int rc = vec_reserve(&st->pos, 3, sizeof(double));
	if (rc)
		return grow_fail(st, rc, line, "vertices");
	double *p = (double *)st->pos.p + st->pos.n;
	p[0] = xyz[0];
	p[1] = xyz[1];
	p[2] = xyz[2];
	st->pos.n += 3;
	return 0;
}

/* Fan-triangulates the face in st->corners (0-based, already checked to be
 * in [0, UINT32_MAX]); counts or rejects polygons. */
static int emit_face(parse_state *st, size_t line)
{
	size_t nc = st->corners.n;
	const int64_t *c = st->corners.p;
	if (nc < 3)
		return meshik_fail(st->err, MESHIK_EPARSE,
		                   "line %zu: face with %zu corner%s (a face needs at least 3)",
		                   line, nc, nc == 1 ? "" : "s");
	if (nc > 3) {
		if (!st->opt.triangulate_polygons)
			return meshik_fail(st->err, MESHIK_EPARSE,
			                   "line %zu: face with %zu corners (polygons are rejected: "
			                   "only triangles are accepted)", line, nc);
		st->polygons++;
	}
	size_t nt = nc - 2;
	size_t have = st->tri.n / 3;
	if (nt > triangle_limit(st) || have > triangle_limit(st) - nt)
		return meshik_fail(st->err, MESHIK_ELIMIT,
		                   "line %zu: more than %zu triangles (limit)", line, triangle_limit(st));
	int rc = vec_reserve(&st->tri, 3 * nt, sizeof(uint32_t));
	if (rc)
		return grow_fail(st, rc, line, "triangles");
	uint32_t *t = (uint32_t *)st->tri.p + st->tri.n;
	for (size_t k = 0; k < nt; k++) {
		t[3 * k + 0] = (uint32_t)c[0];
		t[3 * k + 1] = (uint32_t)c[k + 1];
		t[3 * k + 2] = (uint32_t)c[k + 2];
	}
	st->tri.n += 3 * nt;
	return 0;
}

static int push_corner(parse_state *st, int64_t idx, size_t line)
{
	int rc = vec_reserve(&st->corners, 1, sizeof(int64_t));
	if (rc)
		return grow_fail(st, rc, line, "face corners");
	((int64_t *)st->corners.p)[st->corners.n++] = idx;
	return 0;
}

/* Hands the arrays to *out (shrunk to size). */
static int state_finish(parse_state *st, meshik_mesh *out)
{
	out->vertex_count = st->pos.n / 3;
	out->triangle_count = st->tri.n / 3;
	out->positions = st->pos.p;
	out->triangles = st->tri.p;
	out->polygons_triangulated = st->polygons;
	st->pos.p = st->tri.p = NULL;
	/* Both counts are > 0 here (checked by the callers), so realloc never
	 * sees a zero size. */
	double *p = realloc(out->positions, out->vertex_count * 3 * sizeof(double));
	if (p)
		out->positions = p;
	uint32_t *t = realloc(out->triangles, out->triangle_count * 3 * sizeof(uint32_t));
	if (t)
		out->triangles = t;
	state_free(st);
	return meshik_ok(st->err);
}

/* ------------------------------------------------------------------------ */
/* Public: options, free                                                    */
/* ------------------------------------------------------------------------ */

void meshik_parse_options_default(meshik_parse_options *opt)
{
	if (!opt)
		return;
	memset(opt, 0, sizeof *opt);
	opt->max_vertices = 0;
	opt->max_triangles = 0;
	opt->triangulate_polygons = 1;
}

void meshik_mesh_free(meshik_mesh *m)
{
	if (!m)
		return;
	free(m->positions);
	free(m->triangles);
	memset(m, 0, sizeof *m);
}

/* ------------------------------------------------------------------------ */
/* OBJ                                                                      */
/* ------------------------------------------------------------------------ */

/* Reads the vertex index of one face corner `a`, `a/b`, `a/b/c` or `a//c`
 * (b and c must be integers or empty; they are not used). */
static int obj_corner(parse_state *st, span tok, size_t line, size_t nv_so_far,
                      int64_t *max_pos, size_t *max_pos_line)
{
	span part[3];
	size_t np = 0, start = 0;
	for (size_t i = 0; i <= tok.n; i++) {
		if (i == tok.n || tok.s[i] == '/') {
			if (np == 3)
				return meshik_fail(st->err, MESHIK_EPARSE,
				                   "line %zu: bad face corner '" TOKFMT "' (more than 3 parts)",
				                   line, TOKARG(tok));
			part[np].s = tok.s + start;
			part[np].n = i - start;
			np++;
			start = i + 1;
		}
	}
	int64_t idx, dummy;
	if (parse_int(part[0], &idx) != 0)
		return meshik_fail(st->err, MESHIK_EPARSE,
		                   "line %zu: bad face corner '" TOKFMT "' (expected a vertex index)",
		                   line, TOKARG(tok));
	for (size_t k = 1; k < np; k++)
		if (part[k].n && parse_int(part[k], &dummy) != 0)
			return meshik_fail(st->err, MESHIK_EPARSE,
			                   "line %zu: bad face corner '" TOKFMT "' (expected an index after '/')",
			                   line, TOKARG(tok));
	if (idx == 0)
		return meshik_fail(st->err, MESHIK_EMESH,
		                   "line %zu: vertex index 0 is invalid (OBJ indices start at 1)", line);
	int64_t zero_based;
	if (idx < 0) {
		/* -1 is the last vertex read so far. */
		if ((uint64_t)(-(idx + 1)) >= (uint64_t)nv_so_far)
			return meshik_fail(st->err, MESHIK_EMESH,
			                   "line %zu: relative vertex index %lld is out of range "
			                   "(%zu vertices read so far)", line, (long long)idx, nv_so_far);
		zero_based = (int64_t)nv_so_far + idx;
	} else {
		if (idx > (int64_t)UINT32_MAX)
			return meshik_fail(st->err, MESHIK_EMESH,
			                   "line %zu: vertex index %lld is out of range", line, (long long)idx);
		zero_based = idx - 1;
		if (zero_based > *max_pos) {
			*max_pos = zero_based;
			*max_pos_line = line;
		}
	}
	return push_corner(st, zero_based, line);
}

int meshik_mesh_parse_obj(const char *data, size_t size, const meshik_parse_options *opt,
                          meshik_mesh *out, meshik_error *err)
{
	if (!out)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_parse_obj: out is NULL");
	memset(out, 0, sizeof *out);
	if (!data && size)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_parse_obj: data is NULL");
	if (size == 0)
		return meshik_fail(err, MESHIK_EMESH, "empty file: no vertices and no faces");

	parse_state st;
	state_init(&st, opt, err);
	line_reader r = { data, data + size, 0 };
	span l, tok;
	int64_t max_pos = -1;
	size_t max_pos_line = 0;
	int rc = 0;

	while (next_line(&r, &l)) {
		strip_comment(&l);
		if (!next_token(&l, &tok))
			continue;
		if (token_is(tok, "v")) {
			double xyz[3];
			int k = 0;
			while (next_token(&l, &tok)) {
				double v;
				if (parse_double(tok, &v) != 0) {
					rc = meshik_fail(err, MESHIK_EPARSE,
					                 "line %zu: bad vertex coordinate '" TOKFMT "'",
					                 r.line, TOKARG(tok));
					goto fail;
				}
				/* x y z; a w or vertex colours that follow are ignored. */
				if (k < 3)
					xyz[k] = v;
				k++;
			}
			if (k < 3) {
				rc = meshik_fail(err, MESHIK_EPARSE,
				                 "line %zu: vertex with %d coordinate%s (expected x y z)",
				                 r.line, k, k == 1 ? "" : "s");
				goto fail;
			}
			if ((rc = add_vertex(&st, xyz, r.line)) != 0)
				goto fail;
		} else if (token_is(tok, "f")) {
			size_t nv = st.pos.n / 3;
			st.corners.n = 0;
			while (next_token(&l, &tok))
				if ((rc = obj_corner(&st, tok, r.line, nv, &max_pos, &max_pos_line)) != 0)
					goto fail;
			if ((rc = emit_face(&st, r.line)) != 0)
				goto fail;
		}
		/* Every other statement (vn, vt, vp, o, g, s, usemtl, mtllib, l, p,
		 * ...) is accepted and ignored. */
	}

	size_t nv = st.pos.n / 3;
	if (max_pos >= 0 && (uint64_t)max_pos >= (uint64_t)nv) {
		rc = meshik_fail(err, MESHIK_EMESH,
		                 "line %zu: vertex index %lld is out of range (the file has %zu vertices)",
		                 max_pos_line, (long long)max_pos + 1, nv);
		goto fail;
	}
	if (nv == 0) {
		rc = meshik_fail(err, MESHIK_EMESH, "no vertices (no 'v' lines in %zu lines)", r.line);
		goto fail;
	}
	if (st.tri.n == 0) {
		rc = meshik_fail(err, MESHIK_EMESH, "no faces (no 'f' lines in %zu lines)", r.line);
		goto fail;
	}
	return state_finish(&st, out);

fail:
	state_free(&st);
	return rc;
}

/* ------------------------------------------------------------------------ */
/* OFF                                                                      */
/* ------------------------------------------------------------------------ */

/* "OFF" with optional prefixes ST, C, N (texture, colour, normal variants;
 * their extra per-vertex values are ignored). "4OFF" and "nOFF" (other
 * dimensions) are not accepted. */
static int off_header(span t)
{
	if (t.n < 3 || memcmp(t.s + t.n - 3, "OFF", 3) != 0)
		return 0;
	size_t i = 0, n = t.n - 3;
	if (i + 2 <= n && t.s[i] == 'S' && t.s[i + 1] == 'T')
		i += 2;
	if (i < n && t.s[i] == 'C')
		i++;
	if (i < n && t.s[i] == 'N')
		i++;
	return i == n;
}

/* A count token: a non-negative integer. */
static int off_count(span t, int64_t *v)
{
	return parse_int(t, v) == 0 && *v >= 0 && t.s[0] != '-' ? 0 : -1;
}

int meshik_mesh_parse_off(const char *data, size_t size, const meshik_parse_options *opt,
                          meshik_mesh *out, meshik_error *err)
{
	if (!out)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_parse_off: out is NULL");
	memset(out, 0, sizeof *out);
	if (!data && size)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_parse_off: data is NULL");
	if (size == 0)
		return meshik_fail(err, MESHIK_EMESH, "empty file: no vertices and no faces");

	parse_state st;
	state_init(&st, opt, err);
	line_reader r = { data, data + size, 0 };
	span l, tok;
	int rc = 0;
	int64_t nv = -1, nf = -1;
	int64_t vi = 0, fi = 0;

	while (next_line(&r, &l)) {
		strip_comment(&l);
		if (!next_token(&l, &tok))
			continue;
		if (nv < 0) {
			/* Header and counts: "OFF", then "nv nf [ne]" on the same line
			 * or the next non-blank one. The header word is optional. */
			if (off_header(tok)) {
				if (!next_token(&l, &tok))
					continue;
			} else if (tok.n >= 3 && memcmp(tok.s + tok.n - 3, "OFF", 3) == 0) {
				rc = meshik_fail(err, MESHIK_EPARSE,
				                 "line %zu: unsupported OFF variant '" TOKFMT "'",
				                 r.line, TOKARG(tok));
				goto fail;
			}
			span t2, t3;
			int has2 = next_token(&l, &t2);
			int has3 = has2 && next_token(&l, &t3);
			int64_t ne = 0;
			if (!has2 || off_count(tok, &nv) != 0 || off_count(t2, &nf) != 0 ||
			    (has3 && off_count(t3, &ne) != 0) || next_token(&l, &t3)) {
				rc = meshik_fail(err, MESHIK_EPARSE,
				                 "line %zu: expected the counts 'vertices faces [edges]'",
				                 r.line);
				goto fail;
			}
			if (nv == 0) {
				rc = meshik_fail(err, MESHIK_EMESH, "line %zu: the file declares no vertices", r.line);
				goto fail;
			}
			if (nf == 0) {
				rc = meshik_fail(err, MESHIK_EMESH, "line %zu: the file declares no faces", r.line);
				goto fail;
			}
			if ((uint64_t)nv > (uint64_t)vertex_limit(&st)) {
				rc = meshik_fail(err, MESHIK_ELIMIT,
				                 "line %zu: %lld vertices declared, the limit is %zu",
				                 r.line, (long long)nv, vertex_limit(&st));
				goto fail;
			}
			if ((uint64_t)nf > (uint64_t)triangle_limit(&st)) {
				rc = meshik_fail(err, MESHIK_ELIMIT,
				                 "line %zu: %lld faces declared, the limit is %zu",
				                 r.line, (long long)nf, triangle_limit(&st));
				goto fail;
			}
			/* No preallocation from the declared counts: they are
			 * untrusted, and the arrays grow with what is really there. */
			continue;
		}
		if (vi < nv) {
			double xyz[3];
			int k = 0;
			do {
				double v;
				if (parse_double(tok, &v) != 0) {
					rc = meshik_fail(err, MESHIK_EPARSE,
					                 "line %zu: bad vertex coordinate '" TOKFMT "'",
					                 r.line, TOKARG(tok));
					goto fail;
				}
				if (k < 3)
					xyz[k] = v;
				k++;
			} while (next_token(&l, &tok));
			if (k < 3) {
				rc = meshik_fail(err, MESHIK_EPARSE,
				                 "line %zu: vertex with %d coordinate%s (expected x y z)",
				                 r.line, k, k == 1 ? "" : "s");
				goto fail;
			}
			if ((rc = add_vertex(&st, xyz, r.line)) != 0)
				goto fail;
			vi++;
			continue;
		}
		if (fi < nf) {
			int64_t n;
			if (off_count(tok, &n) != 0) {
				rc = meshik_fail(err, MESHIK_EPARSE,
				                 "line %zu: bad face corner count '" TOKFMT "'",
				                 r.line, TOKARG(tok));
				goto fail;
			}
			st.corners.n = 0;
			for (int64_t k = 0; k < n; k++) {
				int64_t idx;
				if (!next_token(&l, &tok)) {
					rc = meshik_fail(err, MESHIK_EPARSE,
					                 "line %zu: face declares %lld corners but has %lld",
					                 r.line, (long long)n, (long long)k);
					goto fail;
				}
				if (parse_int(tok, &idx) != 0) {
					rc = meshik_fail(err, MESHIK_EPARSE,
					                 "line %zu: bad vertex index '" TOKFMT "'",
					                 r.line, TOKARG(tok));
					goto fail;
				}
				if (idx < 0 || idx >= nv) {
					rc = meshik_fail(err, MESHIK_EMESH,
					                 "line %zu: vertex index %lld is out of range "
					                 "(the file declares %lld vertices)",
					                 r.line, (long long)idx, (long long)nv);
					goto fail;
				}
				if ((rc = push_corner(&st, idx, r.line)) != 0)
					goto fail;
			}
			/* Anything after the corners (a face colour) is ignored. */
			if ((rc = emit_face(&st, r.line)) != 0)
				goto fail;
			fi++;
			continue;
		}
		/* Trailing content after the declared faces is ignored. */
		break;
	}

	if (nv < 0) {
		rc = meshik_fail(err, MESHIK_EMESH, "empty file: no counts line, no vertices, no faces");
		goto fail;
	}
	if (vi < nv) {
		rc = meshik_fail(err, MESHIK_EPARSE,
		                 "truncated file: %lld of %lld vertices read by line %zu",
		                 (long long)vi, (long long)nv, r.line);
		goto fail;
	}
	if (fi < nf) {
		rc = meshik_fail(err, MESHIK_EPARSE,
		                 "truncated file: %lld of %lld faces read by line %zu",
		                 (long long)fi, (long long)nf, r.line);
		goto fail;
	}
	return state_finish(&st, out);

fail:
	state_free(&st);
	return rc;
}

/* ------------------------------------------------------------------------ */
/* Files                                                                    */
/* ------------------------------------------------------------------------ */

static int ends_with_ci(const char *s, const char *suffix)
{
	size_t n = strlen(s), m = strlen(suffix);
	return n >= m && strcasecmp(s + n - m, suffix) == 0;
}

int meshik_mesh_load(const char *path, const meshik_parse_options *opt, meshik_mesh *out,
                     meshik_error *err)
{
	if (!out)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_load: out is NULL");
	memset(out, 0, sizeof *out);
	if (!path)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_load: path is NULL");
	FILE *f = fopen(path, "rb");
	if (!f)
		return meshik_fail(err, MESHIK_EIO, "%s: %s", path, strerror(errno));
	vec buf = { 0 };
	int rc = 0;
	for (;;) {
		if ((rc = vec_reserve(&buf, 65536, 1)) != 0) {
			rc = meshik_fail(err, rc == MESHIK_ENOMEM ? MESHIK_ENOMEM : MESHIK_ELIMIT,
			                 "%s: file too large to read into memory", path);
			break;
		}
		size_t got = fread((char *)buf.p + buf.n, 1, buf.cap - buf.n, f);
		buf.n += got;
		if (got == 0) {
			if (ferror(f))
				rc = meshik_fail(err, MESHIK_EIO, "%s: read error: %s", path, strerror(errno));
			break;
		}
	}
	fclose(f);
	if (rc == 0) {
		meshik_error e;
		if (ends_with_ci(path, ".off"))
			rc = meshik_mesh_parse_off(buf.p, buf.n, opt, out, &e);
		else
			rc = meshik_mesh_parse_obj(buf.p, buf.n, opt, out, &e);
		if (rc != 0)
			meshik_fail(err, rc, "%s: %s", path, e.message);
		else
			meshik_ok(err);
	}
	free(buf.p);
	return rc;
}

/* ------------------------------------------------------------------------ */
/* Validation and output                                                    */
/* ------------------------------------------------------------------------ */

int meshik_mesh_validate(const double *positions, size_t vertex_count,
                         const uint32_t *triangles, size_t triangle_count, meshik_error *err)
{
	if (vertex_count == 0)
		return meshik_fail(err, MESHIK_EMESH, "the mesh has no vertices");
	if (triangle_count == 0)
		return meshik_fail(err, MESHIK_EMESH, "the mesh has no triangles");
	if (!positions || !triangles)
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_validate: NULL array");
	for (size_t i = 0; i < vertex_count; i++) {
		const double *p = positions + 3 * i;
		if (!isfinite(p[0]) || !isfinite(p[1]) || !isfinite(p[2]))
			return meshik_fail(err, MESHIK_EMESH,
			                   "vertex %zu has a non-finite coordinate (NaN or Inf)", i);
	}
	for (size_t t = 0; t < triangle_count; t++) {
		const uint32_t *c = triangles + 3 * t;
		for (int k = 0; k < 3; k++)
			if (c[k] >= vertex_count)
				return meshik_fail(err, MESHIK_EMESH,
				                   "triangle %zu: vertex index %u is out of range (%zu vertices)",
				                   t, c[k], vertex_count);
		if (c[0] == c[1] || c[1] == c[2] || c[0] == c[2])
			return meshik_fail(err, MESHIK_EMESH,
			                   "triangle %zu is degenerate: it repeats a vertex (%u %u %u)",
			                   t, c[0], c[1], c[2]);
		const double *a = positions + 3 * (size_t)c[0];
		const double *b = positions + 3 * (size_t)c[1];
		const double *d = positions + 3 * (size_t)c[2];
		double e1[3], e2[3], e3[3];
		double scale = 0;
		for (int k = 0; k < 3; k++) {
			e1[k] = b[k] - a[k];
			e2[k] = d[k] - a[k];
			e3[k] = d[k] - b[k];
			scale = fmax(scale, fmax(fabs(e1[k]), fmax(fabs(e2[k]), fabs(e3[k]))));
		}
		/* The test is scale-invariant; normalising the edges first keeps
		 * the squares below from under- or overflowing on tiny or huge
		 * (but finite) meshes. */
		if (!(scale > 0) || !isfinite(scale))
			return meshik_fail(err, MESHIK_EMESH,
			                   "triangle %zu (vertices %u %u %u) is degenerate: zero area",
			                   t, c[0], c[1], c[2]);
		for (int k = 0; k < 3; k++) {
			e1[k] /= scale;
			e2[k] /= scale;
			e3[k] /= scale;
		}
		double cx = e1[1] * e2[2] - e1[2] * e2[1];
		double cy = e1[2] * e2[0] - e1[0] * e2[2];
		double cz = e1[0] * e2[1] - e1[1] * e2[0];
		double cross = sqrt(cx * cx + cy * cy + cz * cz);
		double l1 = e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2];
		double l2 = e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2];
		double l3 = e3[0] * e3[0] + e3[1] * e3[1] + e3[2] * e3[2];
		double longest2 = fmax(l1, fmax(l2, l3));
		if (!(cross > 1e-12 * longest2))
			return meshik_fail(err, MESHIK_EMESH,
			                   "triangle %zu (vertices %u %u %u) is degenerate: zero area",
			                   t, c[0], c[1], c[2]);
	}
	return meshik_ok(err);
}

int meshik_mesh_write_obj(FILE *f, const double *positions, size_t vertex_count,
                          const uint32_t *triangles, size_t triangle_count, meshik_error *err)
{
	if (!f || (vertex_count && !positions) || (triangle_count && !triangles))
		return meshik_fail(err, MESHIK_EINVAL, "meshik_mesh_write_obj: NULL argument");
	/* %.17g round-trips every double exactly. */
	for (size_t i = 0; i < vertex_count; i++) {
		const double *p = positions + 3 * i;
		if (fprintf(f, "v %.17g %.17g %.17g\n", p[0], p[1], p[2]) < 0)
			return meshik_fail(err, MESHIK_EIO, "write error: %s", strerror(errno));
	}
	for (size_t t = 0; t < triangle_count; t++) {
		const uint32_t *c = triangles + 3 * t;
		if (fprintf(f, "f %lu %lu %lu\n", (unsigned long)c[0] + 1, (unsigned long)c[1] + 1,
		            (unsigned long)c[2] + 1) < 0)
			return meshik_fail(err, MESHIK_EIO, "write error: %s", strerror(errno));
	}
	if (fflush(f) != 0 || ferror(f))
		return meshik_fail(err, MESHIK_EIO, "write error: %s", strerror(errno));
	return meshik_ok(err);
}
