/*
 * mreq.c - the JSON bodies of the HTTP requests (API and contracts in
 * mreq.h).
 *
 * Design: like mmsg.c, input goes through cJSON (a tree, validated member
 * by member with messages that name the offending element). Each decoder
 * checks in the order the endpoints always did, so that a body with
 * several faults gets the same first error as before the decoding moved
 * out of the daemon; the messages are kept word for word. Output arrays
 * are allocated only after their size is known and checked against the
 * caller's caps (counts come from the tree, never from a number in the
 * body), and every failure path frees what was built so far: the caller
 * gets either a complete struct or a zeroed one.
 */
#include "mreq.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

static int set_err(mreq_error *e, const char *code, int status, const char *fmt, ...)
{
	va_list ap;
	if (!e)
		return -1;
	e->code = code;
	e->status = status;
	va_start(ap, fmt);
	vsnprintf(e->message, sizeof e->message, fmt, ap);
	va_end(ap);
	return -1;
}

#define INVALID_JSON(e) set_err((e), "invalid_json", 400, "the body is not valid JSON")
#define BAD_REQUEST(e, ...) set_err((e), "bad_request", 400, __VA_ARGS__)
#define NO_MEMORY(e) set_err((e), "too_many", 503, "out of memory")

static char *copy_string(const char *s)
{
	size_t n = strlen(s) + 1;
	char *c = malloc(n);
	if (c)
		memcpy(c, s, n);
	return c;
}

/* ------------------------------------------------------------------------ */
/* POST /v1/models                                                          */
/* ------------------------------------------------------------------------ */

/* A JSON array of numbers -> 3 * *n doubles: the count a positive multiple
 * of 3, at most max_vertices vertices, every value finite. `what` names the
 * array in messages. */
static int parse_positions(const cJSON *arr, size_t max_vertices, const char *what, double **out,
                           size_t *n, mreq_error *err)
{
	*out = NULL;
	if (!cJSON_IsArray(arr))
		return BAD_REQUEST(err, "%s must be an array of numbers", what);
	size_t count = (size_t)cJSON_GetArraySize(arr);
	if (count == 0 || count % 3)
		return BAD_REQUEST(err, "%s must hold a positive multiple of %zu numbers (has %zu)", what,
		                   (size_t)3, count);
	if (count / 3 > max_vertices)
		return set_err(err, "limit_exceeded", 422, "%s: %zu vertices is over the cap of %zu",
		               what, count / 3, max_vertices);
	double *v = malloc(count * sizeof *v);
	if (!v)
		return NO_MEMORY(err);
	size_t i = 0;
	for (const cJSON *e = arr->child; e; e = e->next, i++) {
		if (!cJSON_IsNumber(e)) {
			free(v);
			return BAD_REQUEST(err, "%s[%zu] is not a number", what, i);
		}
		if (!isfinite(e->valuedouble)) {
			free(v);
			return set_err(err, "invalid_mesh", 422, "%s[%zu] is not finite", what, i);
		}
		v[i] = e->valuedouble;
	}
	*out = v;
	*n = count / 3;
	return 0;
}

/* reference.triangles -> out->triangles, indices below out->vertex_count. */
static int parse_triangles(const cJSON *jt, size_t max_triangles, mreq_model *out,
                           mreq_error *err)
{
	if (!cJSON_IsArray(jt) || cJSON_GetArraySize(jt) == 0 || cJSON_GetArraySize(jt) % 3)
		return BAD_REQUEST(err, "reference.triangles must hold a positive multiple of 3 integers");
	size_t nt = (size_t)cJSON_GetArraySize(jt) / 3;
	if (nt > max_triangles)
		return set_err(err, "limit_exceeded", 422, "%zu triangles is over the cap of %zu", nt,
		               max_triangles);
	out->triangles = malloc(3 * nt * sizeof *out->triangles);
	if (!out->triangles)
		return NO_MEMORY(err);
	out->triangle_count = nt;
	size_t i = 0;
	for (const cJSON *e = jt->child; e; e = e->next, i++) {
		double v = cJSON_IsNumber(e) ? e->valuedouble : -1;
		if (!cJSON_IsNumber(e) || v != floor(v) || v < 0)
			return BAD_REQUEST(err, "reference.triangles[%zu] is not a non-negative integer", i);
		/* +inf passes the integer test above and fails here */
		if (v >= (double)out->vertex_count)
			return set_err(err, "invalid_mesh", 422,
			               "triangle %zu: vertex %.0f is out of range (%zu vertices)", i / 3, v,
			               out->vertex_count);
		out->triangles[i] = (uint32_t)v;
	}
	return 0;
}

static int parse_examples(const cJSON *jex, const mreq_model_limits *lim, mreq_model *out,
                          mreq_error *err)
{
	size_t n = (size_t)cJSON_GetArraySize(jex);
	if (n > lim->max_examples)
		return set_err(err, "limit_exceeded", 422, "%zu examples is over the cap of %zu", n,
		               lim->max_examples);
	if (n == 0)
		return 0;
	out->examples = calloc(n, sizeof *out->examples);
	if (!out->examples)
		return NO_MEMORY(err);
	for (const cJSON *e = jex->child; e; e = e->next) {
		size_t k = out->example_count, nv = 0;
		char what[48];
		snprintf(what, sizeof what, "examples[%zu].positions", k);
		if (!cJSON_IsObject(e))
			return BAD_REQUEST(err, "examples[%zu] must be an object", k);
		if (parse_positions(cJSON_GetObjectItemCaseSensitive(e, "positions"), lim->max_vertices,
		                    what, &out->examples[k], &nv, err))
			return -1;
		out->example_count++;
		if (nv != out->vertex_count)
			return set_err(err, "mismatch", 422, "example %zu has %zu vertices, the reference %zu",
			               k, nv, out->vertex_count);
	}
	return 0;
}

static int model_from_tree(const cJSON *root, const mreq_model_limits *lim, mreq_model *out,
                           mreq_error *err)
{
	const cJSON *name = cJSON_GetObjectItemCaseSensitive(root, "name");
	const cJSON *jref = cJSON_GetObjectItemCaseSensitive(root, "reference");
	const cJSON *jex = cJSON_GetObjectItemCaseSensitive(root, "examples");
	if (!cJSON_IsObject(root))
		return BAD_REQUEST(err, "the body must be a JSON object");
	if (name && !cJSON_IsString(name))
		return BAD_REQUEST(err, "\"name\" must be a string");
	if (!cJSON_IsObject(jref))
		return BAD_REQUEST(err, "\"reference\" must be an object with \"positions\" and "
		                        "\"triangles\"");
	if (jex && !cJSON_IsArray(jex))
		return BAD_REQUEST(err, "\"examples\" must be an array");
	if (parse_positions(cJSON_GetObjectItemCaseSensitive(jref, "positions"), lim->max_vertices,
	                    "reference.positions", &out->positions, &out->vertex_count, err))
		return -1;
	if (parse_triangles(cJSON_GetObjectItemCaseSensitive(jref, "triangles"), lim->max_triangles,
	                    out, err))
		return -1;
	if (jex && parse_examples(jex, lim, out, err))
		return -1;
	if (name && !(out->name = copy_string(name->valuestring)))
		return NO_MEMORY(err);
	return 0;
}

int mreq_parse_model(const char *body, size_t len, const mreq_model_limits *lim,
                     mreq_model *out, mreq_error *err)
{
	memset(out, 0, sizeof *out);
	cJSON *root = body ? cJSON_ParseWithLength(body, len) : NULL;
	if (!root)
		return INVALID_JSON(err);
	int rc = model_from_tree(root, lim, out, err);
	cJSON_Delete(root);
	if (rc)
		mreq_model_free(out);
	return rc;
}

void mreq_model_free(mreq_model *m)
{
	if (!m)
		return;
	free(m->name);
	free(m->positions);
	free(m->triangles);
	for (size_t i = 0; m->examples && i < m->example_count; i++)
		free(m->examples[i]);
	free(m->examples);
	memset(m, 0, sizeof *m);
}

/* ------------------------------------------------------------------------ */
/* POST /v1/sessions                                                        */
/* ------------------------------------------------------------------------ */

static int session_from_tree(const cJSON *root, mreq_session *out, mreq_error *err)
{
	const cJSON *jm = cJSON_GetObjectItemCaseSensitive(root, "model");
	const cJSON *jmode = cJSON_GetObjectItemCaseSensitive(root, "mode");
	const cJSON *jw = cJSON_GetObjectItemCaseSensitive(root, "soft_weight");
	if (!cJSON_IsObject(root) || !cJSON_IsString(jm))
		return BAD_REQUEST(err, "\"model\" (a model id string) is required");
	if (jmode) {
		if (cJSON_IsString(jmode) && !strcmp(jmode->valuestring, "nonlinear"))
			out->mode = MREQ_MODE_NONLINEAR;
		else if (cJSON_IsString(jmode) && !strcmp(jmode->valuestring, "linear"))
			out->mode = MREQ_MODE_LINEAR;
		else if (cJSON_IsString(jmode) && !strcmp(jmode->valuestring, "reduced"))
			out->mode = MREQ_MODE_REDUCED;
		else
			/* (the wording predates "reduced"; test_proto_req pins it) */
			return BAD_REQUEST(err, "\"mode\" must be \"nonlinear\" or \"linear\"");
	}
	if (jw) {
		if (!cJSON_IsNumber(jw) || !isfinite(jw->valuedouble) || jw->valuedouble < 0)
			return BAD_REQUEST(err, "\"soft_weight\" must be a finite number >= 0");
		out->soft_weight = jw->valuedouble;
	}
	const cJSON *jr = cJSON_GetObjectItemCaseSensitive(root, "regions");
	if (jr) {
		if (!cJSON_IsNumber(jr) || !(jr->valuedouble >= 0 && jr->valuedouble <= 256) ||
		    jr->valuedouble != floor(jr->valuedouble))
			return set_err(err, "invalid_regions", 422,
			               "\"regions\" must be an integer from 0 to 256 (0 or 1: one weight vector)");
		out->regions = (int)jr->valuedouble;
		if (out->regions >= 2 && out->mode != MREQ_MODE_NONLINEAR)
			return set_err(err, "invalid_regions", 422,
			               "\"regions\" needs the nonlinear mode (the regions blend in its rotation space)");
	}
	const cJSON *jb = cJSON_GetObjectItemCaseSensitive(root, "bones");
	if (jb) {
		double b = cJSON_IsNumber(jb) ? jb->valuedouble : NAN;
		if (!(b >= 1 && b <= MREQ_MAX_BONES) || b != floor(b))
			return set_err(err, "invalid_bones", 422, "\"bones\" must be an integer from 1 to %d", MREQ_MAX_BONES);
		if (out->mode != MREQ_MODE_REDUCED)
			return set_err(err, "invalid_bones", 422, "\"bones\" applies to \"mode\": \"reduced\" only");
		out->bones = (size_t)b;
	}
	if (out->mode == MREQ_MODE_REDUCED && out->soft_weight > 0)
		return set_err(err, "invalid_bones", 422, "the reduced mode takes hard handles only (no \"soft_weight\")");
	if (!(out->model = copy_string(jm->valuestring)))
		return NO_MEMORY(err);
	return 0;
}

int mreq_parse_session(const char *body, size_t len, mreq_session *out, mreq_error *err)
{
	memset(out, 0, sizeof *out);
	cJSON *root = body ? cJSON_ParseWithLength(body, len) : NULL;
	if (!root)
		return INVALID_JSON(err);
	int rc = session_from_tree(root, out, err);
	cJSON_Delete(root);
	if (rc)
		mreq_session_free(out);
	return rc;
}

void mreq_session_free(mreq_session *s)
{
	if (!s)
		return;
	free(s->model);
	memset(s, 0, sizeof *s);
}

/* ------------------------------------------------------------------------ */
/* PUT /v1/sessions/{id}/handles                                            */
/* ------------------------------------------------------------------------ */

static int handles_from_tree(const cJSON *root, const mmsg_limits *lim, mreq_handles_body *out,
                             mreq_error *err)
{
	const cJSON *jseq = cJSON_GetObjectItemCaseSensitive(root, "seq");
	const cJSON *jh = cJSON_GetObjectItemCaseSensitive(root, "handles");
	if (!cJSON_IsObject(root) || !jh)
		return BAD_REQUEST(err, "the body needs \"handles\": [...]");
	if (jseq && (!cJSON_IsNumber(jseq) || jseq->valuedouble < 0 ||
	             jseq->valuedouble != floor(jseq->valuedouble) ||
	             jseq->valuedouble > 4294967295.0))
		return BAD_REQUEST(err, "\"seq\" must be an integer 0..4294967295");
	if (jseq)
		out->seq = (uint32_t)jseq->valuedouble;
	mmsg_error e;
	if (mmsg_parse_handles(jh, lim, &out->handles, &e))
		return set_err(err, e.code, e.status, "%s", e.message);
	return 0;
}

int mreq_parse_handles_body(const char *body, size_t len, const mmsg_limits *lim,
                            mreq_handles_body *out, mreq_error *err)
{
	memset(out, 0, sizeof *out);
	cJSON *root = body ? cJSON_ParseWithLength(body, len) : NULL;
	if (!root)
		return INVALID_JSON(err);
	int rc = handles_from_tree(root, lim, out, err);
	cJSON_Delete(root);
	if (rc)
		mreq_handles_body_free(out);
	return rc;
}

void mreq_handles_body_free(mreq_handles_body *b)
{
	if (!b)
		return;
	mmsg_handles_free(&b->handles);
	memset(b, 0, sizeof *b);
}
