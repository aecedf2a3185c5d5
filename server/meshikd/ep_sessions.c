/*
 * ep_sessions.c - /v1/sessions: create a posing session on a model, read
 * its state, delete it.
 *
 * A session's token (128 bits from getrandom) is returned once, at
 * creation; every other session endpoint checks it (mkd_ep_session)
 * in constant time. The session list is not exposed: ids are random (64
 * bits), and a list would hand them out.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

#include "endpoints.h"
#include "mmsg.h"
#include "mreq.h"

mkd_session *mkd_ep_session(mkd_request *r, int *role_out, enum MHD_Result *rv)
{
	int need = r->route->role;
	if (need < 0) { /* a handler asked on a line of the route table without a role */
		*rv = mkd_reply_error(r, 500, "internal", "%s %s has no session role", r->method, r->url);
		return NULL;
	}
	int no_ready = need & MKD_AUTH_NO_READY;
	need &= ~MKD_AUTH_NO_READY;
	mkd_session *s = mkd_registry_find_session(r->d, r->id);
	if (!s) {
		*rv = mkd_reply_error(r, 404, "not_found", "no session '%s'", r->id);
		return NULL;
	}
	const char *tok = mkd_req_token(r);
	int role = mkd_session_role(s, tok);
	if (role < 0) {
		mkd_session_release(s);
		*rv = mkd_reply_error(r, 401, "unauthorized",
		                      tok ? "wrong token for session '%s'"
		                          : "session '%s' needs its token (Authorization: Bearer TOKEN "
		                            "or ?token=)",
		                      r->id);
		return NULL;
	}
	if (role > need) {
		mkd_session_release(s);
		*rv = mkd_reply_error(r, 403, "forbidden", "%s %s needs the %s token of session '%s' "
		                      "(this one is the %s's)", r->method, r->url, mkd_role_name(need),
		                      r->id, mkd_role_name(role));
		return NULL;
	}
	unsigned st;
	const char *code;
	char msg[512];
	if (!no_ready && mkd_session_ready(s, &st, &code, msg, sizeof msg)) {
		mkd_session_release(s);
		*rv = mkd_reply_error(r, st, code, "%s", msg);
		return NULL;
	}
	if (role_out)
		*role_out = role;
	return s;
}

/* A POST /v1/sessions body's session (model found, under the cap), or NULL and *rv. */
static mkd_session *new_session(mkd_request *r, const mreq_session *req, char tokens[][40],
                                enum MHD_Result *rv)
{
	mkd_daemon *d = r->d;
	int mode = req->mode == MREQ_MODE_LINEAR ? MESHIK_LINEAR
	           : req->mode == MREQ_MODE_REDUCED ? MESHIK_REDUCED : MESHIK_NONLINEAR;
	mkd_model *m = mkd_registry_find_model(d, req->model);
	if (!m) {
		*rv = mkd_reply_error(r, 404, "not_found", "no model '%s'", req->model);
		return NULL;
	}
	if (mkd_registry_session_count(d) >= d->cfg.max_sessions) {
		mkd_model_release(m);
		*rv = mkd_reply_error(r, 503, "too_many", "over the session cap (%zu, --max-sessions)",
		                      d->cfg.max_sessions);
		return NULL;
	}
	meshik_error err = {0, ""};
	mkd_session *s = mkd_session_new(d, m, (meshik_mode)mode, req->soft_weight, req->regions, req->bones,
	                                 tokens, &err);
	mkd_model_release(m);
	if (!s) {
		unsigned st;
		const char *code;
		mkd_status_of_meshik(err.code, &st, &code);
		*rv = mkd_reply_error(r, st, code, "%s", err.message);
	}
	return s;
}

/* The 201 answer: id, the owner's token, every role's token, the settings. */
static cJSON *created_json(mkd_session *s, char tokens[][40])
{
	cJSON *o = cJSON_CreateObject();
	cJSON_AddStringToObject(o, "id", mkd_session_id(s));
	cJSON_AddStringToObject(o, "token", tokens[MKD_ROLE_OWNER]);
	cJSON_AddStringToObject(o, "role", "owner");
	cJSON *toks = cJSON_AddObjectToObject(o, "tokens");
	for (int k = 0; k < MKD_ROLE_COUNT; k++)
		cJSON_AddStringToObject(toks, mkd_role_name(k), tokens[k]);
	mkd_session_record rec;
	mkd_session_record_of(s, &rec);
	cJSON_AddStringToObject(o, "model", rec.model);
	cJSON_AddStringToObject(o, "mode", meshik_mode_name(rec.mode));
	cJSON_AddNumberToObject(o, "soft_weight", rec.soft_weight);
	cJSON_AddNumberToObject(o, "regions", rec.regions);
	if (rec.mode == MESHIK_REDUCED)
		cJSON_AddNumberToObject(o, "bones", (double)(rec.bones ? rec.bones : MESHIK_REDUCED_DEFAULT_BONES));
	cJSON_AddNumberToObject(o, "vertices", (double)mkd_session_model(s)->vertex_count);
	return o;
}

static enum MHD_Result create_session(mkd_request *r)
{
	mkd_daemon *d = r->d;
	char ct[128], tokens[MKD_ROLE_COUNT][40], smsg[512];
	mkd_req_content_type(r, ct, sizeof ct);
	if (ct[0] && strcmp(ct, "application/json") && strcmp(ct, "application/x-www-form-urlencoded"))
		return mkd_reply_error(r, 415, "unsupported_media_type",
		                       "Content-Type '%s': use application/json", ct);
	mreq_session req;
	mreq_error e;
	if (mreq_parse_session(r->body, r->body_len, &req, &e))
		return mkd_reply_error(r, (unsigned)e.status, e.code, "%s", e.message);
	enum MHD_Result rv;
	mkd_session *s = new_session(r, &req, tokens, &rv);
	mreq_session_free(&req);
	if (!s)
		return rv;
	/* Journaled before it is registered or answered: a session a client
	 * was told about survives a crash. */
	if (mkd_session_store(s, smsg, sizeof smsg)) {
		atomic_fetch_add(&d->metrics.store_errors, 1);
		mkd_log("session %s: not created: %s", mkd_session_id(s), smsg);
		rv = mkd_reply_error(r, 503, "storage", "the session could not be stored: %s", smsg);
	} else if (mkd_registry_add_session(d, s)) {
		mkd_session_unstore(s);
		rv = mkd_reply_error(r, 503, "too_many", "over the session cap (%zu, --max-sessions)",
		                     d->cfg.max_sessions);
	} else {
		rv = mkd_reply_cjson(r, 201, created_json(s, tokens));
	}
	mkd_session_release(s);
	return rv;
}

static enum MHD_Result session_state(mkd_request *r, mkd_session *s, int role)
{
	mmsg_buf b = {0};
	mkd_session_json(s, role, &b);
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkd_reply_error(r, 503, "too_many", "out of memory");
	}
	return mkd_reply_bytes(r, 200, "application/json", b.data, b.len);
}

enum MHD_Result mkd_ep_sessions(mkd_request *r)
{
	if (!strcmp(r->route->family, "sessions")) {
		if (!strcmp(r->method, "POST"))
			return create_session(r);
		return mkd_reply_error(r, 405, "method_not_allowed", "%s /v1/sessions: use POST",
		                       r->method);
	}
	if (strcmp(r->method, "GET") && strcmp(r->method, "DELETE"))
		return mkd_reply_error(r, 405, "method_not_allowed", "%s %s: use GET or DELETE",
		                       r->method, r->url);
	enum MHD_Result rv;
	int get = !strcmp(r->method, "GET"), role;
	mkd_session *s = mkd_ep_session(r, &role, &rv);
	if (!s)
		return rv;
	if (get) {
		rv = session_state(r, s, role);
	} else {
		rv = mkd_registry_delete_session(r->d, mkd_session_id(s)) == 0
		         ? mkd_reply_empty(r, 204)
		         : mkd_reply_error(r, 404, "not_found", "no session '%s'", r->id);
	}
	mkd_session_release(s);
	return rv;
}
