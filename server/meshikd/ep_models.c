/*
 * ep_models.c - /v1/models: upload (JSON, multipart with OBJ/OFF/Draco
 * parts, a raw Draco body), list, describe, delete (the reference mesh:
 * ep_model_mesh.c).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

#include "endpoints.h"
#include "mmsg.h"
#include "mreq.h"
#include "mws.h"

#define MAX_PARTS 80

/* The model's reduced models: B, bones kept, proxies, fit error (of the
 * examples in the subspace, over the bounding-box diagonal), build time. */
static void reduced_summary(cJSON *o, const mkd_model *m)
{
	meshik_reduced_info info[MKD_REDUCED_KINDS];
	size_t n = mkd_model_reduced_infos((mkd_model *)m, info, MKD_REDUCED_KINDS);
	cJSON *a = cJSON_AddArrayToObject(o, "reduced");
	for (size_t i = 0; a && i < n; i++) {
		cJSON *x = cJSON_CreateObject();
		cJSON_AddNumberToObject(x, "bones", (double)info[i].bones_requested);
		cJSON_AddNumberToObject(x, "bones_kept", (double)info[i].bones);
		cJSON_AddNumberToObject(x, "proxies", (double)info[i].proxies);
		cJSON_AddNumberToObject(x, "fit_error", info[i].fit_error);
		cJSON_AddNumberToObject(x, "fit_error_max", info[i].fit_error_max);
		cJSON_AddNumberToObject(x, "build_ms", info[i].build_ms);
		cJSON_AddNumberToObject(x, "memory_bytes", (double)info[i].memory_bytes);
		cJSON_AddItemToArray(a, x);
	}
}

/* The stored record's fields (a model restored and not used yet reports
 * what it had when it was made), what a session adds (one factor, shared by
 * the sessions with its handle set, and its own state; 0 until a first
 * solve), and the reduced models. */
static cJSON *model_summary(const mkd_model *m)
{
	mkd_model_record rec;
	mkd_model_record_of(m, &rec);
	cJSON *o = mkd_model_record_json(&rec);
	cJSON_AddNumberToObject(o, "factor_bytes", (double)atomic_load(&((mkd_model *)m)->factor_bytes));
	cJSON_AddNumberToObject(o, "session_bytes", (double)atomic_load(&((mkd_model *)m)->session_bytes));
	reduced_summary(o, m);
	return o;
}

static enum MHD_Result create_model(mkd_request *r, const char *name, const mkd_meshbuf *ref,
                                    mkd_meshbuf *ex, size_t nex)
{
	mkd_daemon *d = r->d;
	if (!mws_utf8_valid((const uint8_t *)name, strlen(name)) || strlen(name) > 200)
		return mkd_reply_error(r, 400, "bad_request", "the model name must be UTF-8 of at most 200 bytes");
	if (ref->vertex_count > d->cfg.max_vertices)
		return mkd_reply_error(r, 422, "limit_exceeded", "%zu vertices is over the cap of %zu",
		                       ref->vertex_count, d->cfg.max_vertices);
	if (ref->triangle_count > d->cfg.max_triangles)
		return mkd_reply_error(r, 422, "limit_exceeded", "%zu triangles is over the cap of %zu",
		                       ref->triangle_count, d->cfg.max_triangles);
	if (nex > d->cfg.max_examples)
		return mkd_reply_error(r, 422, "limit_exceeded", "%zu examples is over the cap of %zu",
		                       nex, d->cfg.max_examples);
	if (mkd_registry_model_count(d) >= d->cfg.max_models)
		return mkd_reply_error(r, 503, "too_many", "over the model cap (%zu, --max-models)",
		                       d->cfg.max_models);
	const double **exs = malloc((nex + 1) * sizeof *exs);
	if (!exs)
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	for (size_t i = 0; i < nex; i++)
		exs[i] = ex[i].positions;
	if (nex == 0)
		exs[0] = ref->positions;
	meshik_model_desc desc = {ref->vertex_count, ref->triangle_count, nex ? nex : 1,
	                          ref->positions, ref->triangles, exs};
	meshik_error err = {0, ""};
	meshik_model *mm = meshik_model_create(&desc, &err);
	if (!mm) {
		free(exs);
		unsigned st;
		const char *code;
		mkd_status_of_meshik(err.code, &st, &code);
		return mkd_reply_error(r, st, code, "%s", err.message);
	}
	/* Stored (durably) before it is registered or answered. */
	mkd_model *m = mkd_model_new(d, mm, name);
	char smsg[512];
	int stored = m ? mkd_model_store(d, m, &desc, smsg, sizeof smsg) : -1;
	free(exs);
	if (!m)
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	if (stored) {
		atomic_fetch_add(&d->metrics.store_errors, 1);
		mkd_log("model \"%s\": not created: %s", m->name, smsg);
		mkd_model_release(m);
		return mkd_reply_error(r, 503, "storage", "the model could not be stored: %s", smsg);
	}
	if (mkd_registry_insert_model(d, m)) {
		mkd_store_delete_model(d, m->id, m->blob);
		mkd_model_release(m);
		return mkd_reply_error(r, 503, "too_many", "over the model cap (%zu, --max-models)",
		                       d->cfg.max_models);
	}
	mkd_log("model %s \"%s\": %zu vertices, %zu triangles, %zu examples, preprocessed in %.1f ms",
	        m->id, m->name, m->vertex_count, m->triangle_count, m->example_count,
	        meshik_model_preprocess_ms(m->model));
	mkd_log_collapsed(m);
	cJSON *o = model_summary(m);
	mkd_model_release(m);
	return mkd_reply_cjson(r, 201, o);
}

/* The JSON body is decoded by proto (mreq_parse_model: every shape, cap
 * and index check); the arrays are lent to create_model as meshbufs. */
static enum MHD_Result upload_json(mkd_request *r)
{
	mkd_daemon *d = r->d;
	mreq_model_limits lim = {d->cfg.max_vertices, d->cfg.max_triangles, d->cfg.max_examples};
	mreq_model jm;
	mreq_error e;
	if (mreq_parse_model(r->body, r->body_len, &lim, &jm, &e))
		return mkd_reply_error(r, (unsigned)e.status, e.code, "%s", e.message);
	mkd_meshbuf ref = {0};
	ref.vertex_count = jm.vertex_count;
	ref.triangle_count = jm.triangle_count;
	ref.positions = jm.positions;
	ref.triangles = jm.triangles;
	mkd_meshbuf *ex = calloc(jm.example_count + 1, sizeof *ex);
	enum MHD_Result rv;
	if (!ex) {
		rv = mkd_reply_error(r, 503, "too_many", "out of memory");
	} else {
		for (size_t i = 0; i < jm.example_count; i++) {
			ex[i].vertex_count = jm.vertex_count;
			ex[i].positions = jm.examples[i];
		}
		rv = create_model(r, jm.name ? jm.name : "model", &ref, ex, jm.example_count);
	}
	free(ex); /* the arrays belong to jm */
	mreq_model_free(&jm);
	return rv;
}

/* A multipart (or raw Draco) upload on its way to create_model. A step that
 * fails returns -1 with the answer's status, code and message in st/code/err. */
typedef struct upload {
	mkd_part *parts;
	int np;
	mkd_meshbuf ref, *ex;
	size_t nex;
	char name[256], msg[300], err[400];
	unsigned st;
	const char *code;
} upload;

static int upload_fail(upload *u, unsigned st, const char *code, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(u->err, sizeof u->err, fmt, ap);
	va_end(ap);
	u->st = st;
	u->code = code;
	return -1;
}

static int is_example_part(const mkd_part *p)
{
	return !strcmp(p->name, "example") || !strcmp(p->name, "examples") || !strcmp(p->name, "example[]");
}

/* The parts: a raw Draco body is one "reference" part (name from ?name=). */
static int upload_split(mkd_request *r, int raw_draco, upload *u)
{
	if (!raw_draco) {
		u->np = mkd_multipart_parse(mkd_req_header(r, "Content-Type"), r->body, r->body_len, u->parts,
		                            MAX_PARTS, u->msg, sizeof u->msg);
		return u->np < 0 ? upload_fail(u, 400, "bad_request", "%s", u->msg) : 0;
	}
	mkd_part *p = &u->parts[0];
	snprintf(p->name, sizeof p->name, "reference");
	snprintf(p->content_type, sizeof p->content_type, "application/x-draco");
	p->data = r->body;
	p->len = r->body_len;
	u->np = 1;
	const char *qn = mkd_req_arg(r, "name");
	if (qn)
		snprintf(u->name, sizeof u->name, "%s", qn);
	return 0;
}

/* Reference and name first, whatever the order of the parts. */
static int upload_reference(mkd_daemon *d, upload *u)
{
	int have_ref = 0;
	for (int i = 0; i < u->np; i++) {
		mkd_part *p = &u->parts[i];
		if (!strcmp(p->name, "name")) {
			size_t n = p->len < sizeof u->name - 1 ? p->len : sizeof u->name - 1;
			memcpy(u->name, p->data, n);
			u->name[n] = 0;
		} else if (!strcmp(p->name, "reference")) {
			if (have_ref)
				return upload_fail(u, 400, "bad_request", "more than one \"reference\" part");
			const char *kind = mkd_meshin_kind(p->content_type, p->filename, p->data, p->len);
			if (mkd_meshin_parse(d, kind, p->data, p->len, &u->ref, &u->st, &u->code, u->msg, sizeof u->msg) ||
			    mkd_meshin_reference_order(&u->ref, &u->st, &u->code, u->msg, sizeof u->msg))
				return upload_fail(u, u->st, u->code, "reference: %s", u->msg);
			have_ref = 1;
		} else if (!is_example_part(p)) {
			return upload_fail(u, 400, "bad_request",
			                   "unknown part \"%s\" (expected name, reference, example)", p->name);
		}
	}
	return have_ref ? 0 : upload_fail(u, 400, "bad_request", "no \"reference\" part");
}

/* The examples, each parsed and aligned to the reference. */
static int upload_examples(mkd_daemon *d, upload *u)
{
	for (int i = 0; i < u->np; i++) {
		mkd_part *p = &u->parts[i];
		if (!is_example_part(p))
			continue;
		if (u->nex >= d->cfg.max_examples)
			return upload_fail(u, 422, "limit_exceeded", "more than %zu examples", d->cfg.max_examples);
		const char *kind = mkd_meshin_kind(p->content_type, p->filename, p->data, p->len);
		if (mkd_meshin_parse(d, kind, p->data, p->len, &u->ex[u->nex], &u->st, &u->code, u->msg, sizeof u->msg))
			return upload_fail(u, u->st, u->code, "example %zu: %s", u->nex, u->msg);
		u->nex++;
		if (mkd_meshin_align(&u->ref, &u->ex[u->nex - 1], u->nex - 1, &u->st, &u->code, u->msg, sizeof u->msg))
			return upload_fail(u, u->st, u->code, "%s", u->msg);
	}
	return 0;
}

static enum MHD_Result upload_parts(mkd_request *r, int raw_draco)
{
	upload u = {.parts = calloc(MAX_PARTS, sizeof *u.parts), .ex = calloc(MAX_PARTS, sizeof *u.ex), .name = "model"};
	enum MHD_Result rv;
	if (!u.parts || !u.ex)
		rv = mkd_reply_error(r, 503, "too_many", "out of memory");
	else if (upload_split(r, raw_draco, &u) || upload_reference(r->d, &u) || upload_examples(r->d, &u))
		rv = mkd_reply_error(r, u.st, u.code, "%s", u.err);
	else
		rv = create_model(r, u.name, &u.ref, u.ex, u.nex);
	for (size_t i = 0; u.ex && i < u.nex; i++)
		mkd_meshbuf_free(&u.ex[i]);
	free(u.ex);
	free(u.parts);
	mkd_meshbuf_free(&u.ref);
	return rv;
}

enum MHD_Result mkd_ep_models(mkd_request *r)
{
	mkd_daemon *d = r->d;
	const char *method = r->method;
	if (!strcmp(r->route->family, "models")) {
		if (!strcmp(method, "GET")) {
			size_t n;
			mkd_registry_scan_models(d); /* other replicas' uploads */
			mkd_model **list = mkd_registry_models(d, &n);
			cJSON *o = cJSON_CreateObject();
			cJSON *arr = cJSON_AddArrayToObject(o, "models");
			for (size_t i = 0; i < n; i++)
				cJSON_AddItemToArray(arr, model_summary(list[i]));
			mkd_registry_models_free(list, n);
			return mkd_reply_cjson(r, 200, o);
		}
		if (strcmp(method, "POST"))
			return mkd_reply_error(r, 405, "method_not_allowed",
			                       "%s /v1/models: use GET or POST", method);
		char ct[128];
		mkd_req_content_type(r, ct, sizeof ct);
		if (!strcmp(ct, "application/json"))
			return upload_json(r);
		if (!strcmp(ct, "multipart/form-data"))
			return upload_parts(r, 0);
		if (!strcmp(ct, "application/x-draco"))
			return upload_parts(r, 1);
		return mkd_reply_error(r, 415, "unsupported_media_type",
		                       "Content-Type '%s': use application/json, multipart/form-data "
		                       "or application/x-draco", ct);
	}
	mkd_model *m = mkd_registry_find_model(d, r->id);
	if (!m)
		return mkd_reply_error(r, 404, "not_found", "no model '%s'", r->id);
	enum MHD_Result rv;
	if (!strcmp(method, "GET")) {
		rv = mkd_reply_cjson(r, 200, model_summary(m));
	} else if (!strcmp(method, "DELETE")) {
		rv = mkd_registry_delete_model(d, r->id) == 0
		         ? mkd_reply_empty(r, 204)
		         : mkd_reply_error(r, 404, "not_found", "no model '%s'", r->id);
	} else {
		rv = mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET or DELETE", method,
		                     r->url);
	}
	mkd_model_release(m);
	return rv;
}
