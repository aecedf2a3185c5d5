/*
 * client.c - the client object and the synchronous calls: health, models,
 * sessions, posing over HTTP.
 *
 * Request bodies are written with proto/mmsg.h's buffer (floats as "%.9g",
 * which round-trips float32); answers are parsed with cJSON and every
 * field is type-checked, so a malformed answer is MKC_EPROTOCOL. Binary
 * answers (positions as little-endian float32) are size-checked against
 * the caller's vertex count before anything is written.
 */
#include "mkc_internal.h"
#include "mmsg.h"
#include "mdraco.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <cjson/cJSON.h>
#include <curl/curl.h>

int mkc_token_valid(const char *s)
{
	size_t n = 0;
	for (; s[n]; n++)
		if ((unsigned char)s[n] <= ' ' || (unsigned char)s[n] >= 0x7f)
			return 0;
	return n < MKC_TOKEN_MAX;
}

const char *mkc_role_name(mkc_role role)
{
	switch (role) {
	case MKC_ROLE_OWNER: return "owner";
	case MKC_ROLE_EDITOR: return "editor";
	case MKC_ROLE_VIEWER: return "viewer";
	default: return "unknown";
	}
}

mkc_role mkc_role_parse(const char *s)
{
	if (!s)
		return MKC_ROLE_UNKNOWN;
	if (!strcmp(s, "owner"))
		return MKC_ROLE_OWNER;
	if (!strcmp(s, "editor"))
		return MKC_ROLE_EDITOR;
	if (!strcmp(s, "viewer"))
		return MKC_ROLE_VIEWER;
	return MKC_ROLE_UNKNOWN;
}

const char *mkc_session_token(const mkc_session *s, mkc_role role)
{
	if (!s)
		return "";
	switch (role) {
	case MKC_ROLE_OWNER: return s->owner_token;
	case MKC_ROLE_EDITOR: return s->editor_token;
	case MKC_ROLE_VIEWER: return s->viewer_token;
	default: return "";
	}
}

/* The field of s that holds role's token, NULL for MKC_ROLE_UNKNOWN. */
static char *role_token_field(mkc_session *s, mkc_role role)
{
	switch (role) {
	case MKC_ROLE_OWNER: return s->owner_token;
	case MKC_ROLE_EDITOR: return s->editor_token;
	case MKC_ROLE_VIEWER: return s->viewer_token;
	default: return NULL;
	}
}

mkc_client *mkc_client_new(const char *url, const char *token, mkc_error *err)
{
	mkc_client *c = calloc(1, sizeof *c);
	if (!c) {
		mkc_fail(err, MKC_ENOMEM, "out of memory");
		return NULL;
	}
	if (mkc_url_parse(url, &c->url, err)) {
		free(c);
		return NULL;
	}
	if (token && token[0]) {
		if (!mkc_token_valid(token)) {
			mkc_fail(err, MKC_EINVAL, "token has spaces, control characters or is too long");
			free(c);
			return NULL;
		}
		strcpy(c->token, token);
	}
	c->timeout_ms = 10000;
	if (err)
		mkc_fail(err, MKC_OK, "ok");
	return c;
}

void mkc_client_free(mkc_client *c)
{
	if (!c)
		return;
	if (c->curl)
		curl_easy_cleanup(c->curl);
	free(c);
}

int mkc_client_set_api_key(mkc_client *c, const char *key, mkc_error *err)
{
	if (!c)
		return mkc_fail(err, MKC_EINVAL, "NULL client");
	if (!key || !key[0]) {
		c->api_key[0] = '\0';
		return MKC_OK;
	}
	size_t n = 0;
	for (; key[n]; n++)
		if ((unsigned char)key[n] <= ' ' || (unsigned char)key[n] >= 0x7f)
			return mkc_fail(err, MKC_EINVAL, "API key: byte %zu is a space, a control character or not ASCII", n);
	if (n >= sizeof c->api_key)
		return mkc_fail(err, MKC_EINVAL, "API key: %zu bytes, at most %zu", n, sizeof c->api_key - 1);
	memcpy(c->api_key, key, n + 1);
	return MKC_OK;
}

void mkc_client_set_timeout(mkc_client *c, int ms)
{
	if (c)
		c->timeout_ms = ms > 0 ? ms : 10000;
}

int mkc_client_set_tls(mkc_client *c, const char *ca_file, int insecure, mkc_error *err)
{
	if (!c)
		return mkc_fail(err, MKC_EINVAL, "NULL client");
	if (ca_file && strlen(ca_file) >= sizeof c->tls.ca_file)
		return mkc_fail(err, MKC_EINVAL, "CA file path of %zu bytes, at most %zu", strlen(ca_file),
		                sizeof c->tls.ca_file - 1);
	snprintf(c->tls.ca_file, sizeof c->tls.ca_file, "%s", ca_file ? ca_file : "");
	c->tls.insecure = insecure != 0;
	return MKC_OK;
}

/* Parses resp's body as JSON (freeing resp). NULL with MKC_EPROTOCOL. */
static cJSON *parse_body(mkc_http_response *resp, const char *what, mkc_error *err)
{
	cJSON *j = cJSON_ParseWithLength(resp->body, resp->body_len);
	mkc_http_response_free(resp);
	if (!j)
		mkc_fail(err, MKC_EPROTOCOL, "%s: the answer is not JSON", what);
	return j;
}

static int get_string(const cJSON *o, const char *name, char *out, size_t size, int required)
{
	const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, name);
	if (!cJSON_IsString(v)) {
		out[0] = '\0';
		return required ? -1 : 0;
	}
	size_t n = strlen(v->valuestring);
	if (n >= size)
		return -1;
	memcpy(out, v->valuestring, n + 1);
	return 0;
}

static int get_u32(const cJSON *o, const char *name, uint32_t *out)
{
	const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, name);
	if (!cJSON_IsNumber(v) || !(v->valuedouble >= 0) || v->valuedouble > 4294967295.0)
		return -1;
	*out = (uint32_t)v->valuedouble;
	return 0;
}

static double get_num(const cJSON *o, const char *name, double dflt)
{
	const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, name);
	return cJSON_IsNumber(v) ? v->valuedouble : dflt;
}

static void get_vec3(const cJSON *o, const char *name, float out[3])
{
	const cJSON *a = cJSON_GetObjectItemCaseSensitive(o, name);
	for (int k = 0; k < 3; k++) {
		const cJSON *v = cJSON_GetArrayItem(a, k);
		out[k] = cJSON_IsNumber(v) ? (float)v->valuedouble : 0.0f;
	}
}

static int parse_model(const cJSON *j, mkc_model_info *out, mkc_error *err)
{
	mkc_model_info m;
	memset(&m, 0, sizeof m);
	if (!cJSON_IsObject(j) || get_string(j, "id", m.id, sizeof m.id, 1) ||
	    get_string(j, "name", m.name, sizeof m.name, 0) ||
	    get_u32(j, "vertices", &m.vertex_count) || get_u32(j, "triangles", &m.triangle_count))
		return mkc_fail(err, MKC_EPROTOCOL, "malformed model summary");
	get_u32(j, "examples", &m.example_count);
	get_u32(j, "components", &m.component_count);
	m.preprocess_ms = get_num(j, "preprocess_ms", 0);
	const cJSON *b = cJSON_GetObjectItemCaseSensitive(j, "bounds");
	get_vec3(b, "min", m.bounds_min);
	get_vec3(b, "max", m.bounds_max);
	if (out)
		*out = m;
	return MKC_OK;
}

/* "/v1/PART/ID[SUFFIX]" with ID percent-encoded. */
static int make_path(char *out, size_t size, const char *part, const char *id, const char *suffix, mkc_error *err)
{
	char esc[3 * MKC_ID_MAX + 1];
	if (!id || !id[0] || strlen(id) >= MKC_ID_MAX || mkc_url_escape(id, esc, sizeof esc))
		return mkc_fail(err, MKC_EINVAL, "missing or over-long %s id", part);
	snprintf(out, size, "/v1/%s/%s%s", part, esc, suffix ? suffix : "");
	return MKC_OK;
}

/* GET path, wanting 200 with Content-Type accept; token NULL: the client's. */
static int get_expect(mkc_client *c, const char *path, const char *accept, const char *token, mkc_http_response *r,
                      mkc_error *err)
{
	return mkc_http_expect(c, &(mkc_http_req){ .method = "GET", .path = path, .accept = accept, .token = token,
	                                           .expect = 200 }, r, err);
}

int mkc_health(mkc_client *c, mkc_error *err)
{
	mkc_http_response r;
	if (!c)
		return mkc_fail(err, MKC_EINVAL, "NULL client");
	int rc = get_expect(c, "/healthz", "application/json", NULL, &r, err);
	if (rc)
		return rc;
	cJSON *j = parse_body(&r, "GET /healthz", err);
	if (!j)
		return MKC_EPROTOCOL;
	const cJSON *s = cJSON_GetObjectItemCaseSensitive(j, "status");
	rc = cJSON_IsString(s) && !strcmp(s->valuestring, "ok") ? MKC_OK
	     : mkc_fail(err, MKC_EPROTOCOL, "GET /healthz: status is not \"ok\"");
	cJSON_Delete(j);
	if (!rc)
		mkc_fail(err, MKC_OK, "ok");
	return rc;
}

/* ---- models ---- */

static void append_floats(mmsg_buf *b, const float *v, size_t n)
{
	char num[40];
	mmsg_buf_append_lit(b, "[");
	for (size_t i = 0; i < n; i++) {
		int k = snprintf(num, sizeof num, i ? ",%.9g" : "%.9g", (double)v[i]);
		mmsg_buf_append(b, num, (size_t)k);
	}
	mmsg_buf_append_lit(b, "]");
}

static int finite_all(const float *v, size_t n)
{
	for (size_t i = 0; i < n; i++)
		if (!isfinite(v[i]))
			return 0;
	return 1;
}

/* Sends a model body and parses the 201 summary. */
/* POST /v1/models with a JSON body (ctype, body, len) or a form (ctype NULL). */
static int post_model(mkc_client *c, const char *ctype, const void *body, size_t len, const mkc_form *form,
                      mkc_model_info *out, mkc_error *err)
{
	mkc_http_response r;
	mkc_http_req req = { .flags = MKC_REQ_API_KEY, .method = "POST", .path = "/v1/models",
	                     .content_type = form ? NULL : ctype, .body = body, .body_len = len, .form = form,
	                     .accept = "application/json", .expect = 201 };
	int rc = mkc_http_expect(c, &req, &r, err);
	if (rc)
		return rc;
	cJSON *j = parse_body(&r, "POST /v1/models", err);
	if (!j)
		return MKC_EPROTOCOL;
	rc = parse_model(j, out, err);
	cJSON_Delete(j);
	return rc;
}

int mkc_model_upload_arrays(mkc_client *c, const char *name,
                            const float *positions, uint32_t vertex_count,
                            const uint32_t *triangles, uint32_t triangle_count,
                            const float *const *examples, uint32_t example_count,
                            mkc_model_info *out, mkc_error *err)
{
	if (!c || !positions || !triangles || !vertex_count || !triangle_count ||
	    (example_count && !examples))
		return mkc_fail(err, MKC_EINVAL, "upload: NULL array or zero count");
	if (example_count == 0)
		return mkc_fail(err, MKC_EINVAL, "upload: at least one example is needed");
	size_t n3 = 3 * (size_t)vertex_count;
	if (!finite_all(positions, n3))
		return mkc_fail(err, MKC_EINVAL, "upload: the reference has a non-finite coordinate");
	for (uint32_t k = 0; k < example_count; k++)
		if (!examples[k] || !finite_all(examples[k], n3))
			return mkc_fail(err, MKC_EINVAL, "upload: example %u is NULL or has a non-finite coordinate", k);
	mmsg_buf b = {0};
	char num[24];
	mmsg_buf_append_lit(&b, "{\"name\":");
	mmsg_json_string(&b, name ? name : "");
	mmsg_buf_append_lit(&b, ",\"reference\":{\"positions\":");
	append_floats(&b, positions, n3);
	mmsg_buf_append_lit(&b, ",\"triangles\":[");
	for (size_t i = 0; i < 3 * (size_t)triangle_count; i++) {
		int k = snprintf(num, sizeof num, i ? ",%u" : "%u", triangles[i]);
		mmsg_buf_append(&b, num, (size_t)k);
	}
	mmsg_buf_append_lit(&b, "]},\"examples\":[");
	for (uint32_t k = 0; k < example_count; k++) {
		if (k)
			mmsg_buf_append_lit(&b, ",");
		mmsg_buf_append_lit(&b, "{\"positions\":");
		append_floats(&b, examples[k], n3);
		mmsg_buf_append_lit(&b, "}");
	}
	mmsg_buf_append_lit(&b, "]}");
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkc_fail(err, MKC_ENOMEM, "out of memory building the upload");
	}
	int rc = post_model(c, "application/json", b.data, b.len, NULL, out, err);
	mmsg_buf_free(&b);
	return rc;
}

/* Reads a whole file (at most 1 GiB). */
static int read_file(const char *path, char **data, size_t *len, mkc_error *err)
{
	FILE *f = fopen(path, "rb");
	if (!f)
		return mkc_fail(err, MKC_EIO, "cannot open %s: %s", path, strerror(errno));
	size_t cap = 65536, n = 0;
	char *buf = malloc(cap);
	while (buf) {
		size_t r = fread(buf + n, 1, cap - n, f);
		n += r;
		if (n < cap)
			break;
		if (cap >= MKC_HTTP_MAX_BODY) {
			free(buf);
			fclose(f);
			return mkc_fail(err, MKC_EIO, "%s is over 1 GiB", path);
		}
		char *nb = realloc(buf, cap * 2);
		if (!nb) {
			free(buf);
			buf = NULL;
			break;
		}
		buf = nb;
		cap *= 2;
	}
	if (!buf) {
		fclose(f);
		return mkc_fail(err, MKC_ENOMEM, "out of memory reading %s", path);
	}
	int bad = ferror(f);
	fclose(f);
	if (bad) {
		free(buf);
		return mkc_fail(err, MKC_EIO, "error reading %s", path);
	}
	*data = buf;
	*len = n;
	return MKC_OK;
}

static const char *file_type(const char *path)
{
	size_t n = strlen(path);
	if (n >= 4 && !strcasecmp(path + n - 4, ".drc"))
		return "application/x-draco";
	if (n >= 4 && !strcasecmp(path + n - 4, ".off"))
		return "model/off";
	return "model/obj";
}

/* Adds one form part named `field` with the file's contents. */
static int add_file_part(mkc_form *f, const char *field, const char *path, mkc_error *err)
{
	char *data = NULL;
	size_t len = 0;
	int rc = read_file(path, &data, &len, err);
	if (rc)
		return rc;
	const char *base = strrchr(path, '/');
	base = base ? base + 1 : path;
	char fname[200];
	size_t k = 0;
	for (; *base && k + 1 < sizeof fname; base++)
		fname[k++] = (*base == '"' || *base == '\\' || (unsigned char)*base < ' ') ? '_' : *base;
	fname[k] = '\0';
	rc = mkc_form_add(f, field, fname, file_type(path), data, len, err);
	free(data);
	return rc;
}

int mkc_model_upload_files(mkc_client *c, const char *name,
                           const char *reference_path,
                           const char *const *example_paths, uint32_t example_count,
                           mkc_model_info *out, mkc_error *err)
{
	if (!c || !reference_path || (example_count && !example_paths))
		return mkc_fail(err, MKC_EINVAL, "upload: NULL client or path");
	mkc_form *f = mkc_form_new(c, err);
	if (!f)
		return err ? err->code : MKC_ENOMEM;
	int rc = name ? mkc_form_add(f, "name", NULL, NULL, name, strlen(name), err) : MKC_OK;
	if (!rc)
		rc = add_file_part(f, "reference", reference_path, err);
	for (uint32_t k = 0; !rc && k < example_count; k++)
		rc = example_paths[k] ? add_file_part(f, "example", example_paths[k], err)
		                      : mkc_fail(err, MKC_EINVAL, "upload: example path %u is NULL", k);
	if (!rc)
		rc = post_model(c, NULL, NULL, 0, f, out, err);
	mkc_form_free(f);
	return rc;
}

/* Adds one form part holding a Draco encoding of one mesh. */
static int add_draco_part(mkc_form *f, const char *field, const char *fname,
                          const float *positions, uint32_t nv, const uint32_t *tri, uint32_t nt, int bits,
                          mkc_error *err)
{
	void *buf = NULL;
	size_t len = 0;
	char msg[200];
	int r = mdraco_encode_mesh(positions, nv, tri, nt, NULL, bits, &buf, &len, msg, sizeof msg);
	if (r == MDRACO_E_NOMEM)
		return mkc_fail(err, MKC_ENOMEM, "out of memory encoding %s as Draco", fname);
	if (r)
		return mkc_fail(err, MKC_EBADMODEL, "Draco cannot encode %s: %s", fname, msg);
	int rc = mkc_form_add(f, field, fname, "application/x-draco", buf, len, err);
	mdraco_free(buf);
	return rc;
}

int mkc_model_upload_draco(mkc_client *c, const char *name,
                           const float *positions, uint32_t vertex_count,
                           const uint32_t *triangles, uint32_t triangle_count,
                           const float *const *examples, uint32_t example_count,
                           int bits, mkc_model_info *out, mkc_error *err)
{
	if (!c || !positions || !triangles || !vertex_count || !triangle_count || !example_count || !examples)
		return mkc_fail(err, MKC_EINVAL, "upload: NULL array or zero count");
	if (bits < 0 || bits > 30)
		return mkc_fail(err, MKC_EINVAL, "upload: Draco bits %d out of 0..30", bits);
	size_t n3 = 3 * (size_t)vertex_count;
	if (!finite_all(positions, n3))
		return mkc_fail(err, MKC_EINVAL, "upload: the reference has a non-finite coordinate");
	for (uint32_t k = 0; k < example_count; k++)
		if (!examples[k] || !finite_all(examples[k], n3))
			return mkc_fail(err, MKC_EINVAL, "upload: example %u is NULL or has a non-finite coordinate", k);
	for (size_t i = 0; i < 3 * (size_t)triangle_count; i++)
		if (triangles[i] >= vertex_count)
			return mkc_fail(err, MKC_EINVAL, "upload: triangle %zu has vertex %u >= %u", i / 3, triangles[i], vertex_count);
	char fname[32];
	mkc_form *f = mkc_form_new(c, err);
	if (!f)
		return err ? err->code : MKC_ENOMEM;
	int rc = name ? mkc_form_add(f, "name", NULL, NULL, name, strlen(name), err) : MKC_OK;
	if (!rc)
		rc = add_draco_part(f, "reference", "reference.drc", positions, vertex_count, triangles, triangle_count,
		                    bits, err);
	for (uint32_t k = 0; !rc && k < example_count; k++) {
		snprintf(fname, sizeof fname, "example%u.drc", k);
		rc = add_draco_part(f, "example", fname, examples[k], vertex_count, triangles, triangle_count, bits, err);
	}
	if (!rc)
		rc = post_model(c, NULL, NULL, 0, f, out, err);
	mkc_form_free(f);
	return rc;
}

int mkc_model_list(mkc_client *c, mkc_model_info *out, size_t capacity, size_t *count, mkc_error *err)
{
	mkc_http_response r;
	if (!c || !count || (capacity && !out))
		return mkc_fail(err, MKC_EINVAL, "model list: NULL argument");
	int rc = get_expect(c, "/v1/models", "application/json", NULL, &r, err);
	if (rc)
		return rc;
	cJSON *j = parse_body(&r, "GET /v1/models", err);
	if (!j)
		return MKC_EPROTOCOL;
	const cJSON *a = cJSON_GetObjectItemCaseSensitive(j, "models");
	if (!cJSON_IsArray(a)) {
		cJSON_Delete(j);
		return mkc_fail(err, MKC_EPROTOCOL, "GET /v1/models: no \"models\" array");
	}
	size_t n = 0;
	const cJSON *m;
	cJSON_ArrayForEach(m, a) {
		if ((rc = parse_model(m, n < capacity ? &out[n] : NULL, err)))
			break;
		n++;
	}
	cJSON_Delete(j);
	*count = n;
	return rc;
}

int mkc_model_get(mkc_client *c, const char *id, mkc_model_info *out, mkc_error *err)
{
	char path[256];
	mkc_http_response r;
	if (!c)
		return mkc_fail(err, MKC_EINVAL, "NULL client");
	int rc = make_path(path, sizeof path, "models", id, NULL, err);
	if (rc || (rc = get_expect(c, path, "application/json", NULL, &r, err)))
		return rc;
	cJSON *j = parse_body(&r, path, err);
	if (!j)
		return MKC_EPROTOCOL;
	rc = parse_model(j, out, err);
	cJSON_Delete(j);
	return rc;
}

/* Reads a JSON number array of exactly n entries into floats or uint32. */
static int read_floats(const cJSON *a, float *out, size_t n)
{
	if (!cJSON_IsArray(a) || (size_t)cJSON_GetArraySize(a) != n)
		return -1;
	size_t i = 0;
	const cJSON *v;
	cJSON_ArrayForEach(v, a) {
		if (!cJSON_IsNumber(v))
			return -1;
		out[i++] = (float)v->valuedouble;
	}
	return 0;
}

static int read_indices(const cJSON *a, uint32_t *out, size_t n)
{
	if (!cJSON_IsArray(a) || (size_t)cJSON_GetArraySize(a) != n)
		return -1;
	size_t i = 0;
	const cJSON *v;
	cJSON_ArrayForEach(v, a) {
		if (!cJSON_IsNumber(v) || !(v->valuedouble >= 0) || v->valuedouble > 4294967295.0)
			return -1;
		out[i++] = (uint32_t)v->valuedouble;
	}
	return 0;
}

int mkc_model_mesh(mkc_client *c, const char *id, float *positions, uint32_t vertex_count,
                   uint32_t *triangles, uint32_t triangle_count, mkc_error *err)
{
	char path[256];
	mkc_http_response r;
	if (!c)
		return mkc_fail(err, MKC_EINVAL, "NULL client");
	int rc = make_path(path, sizeof path, "models", id, "/mesh", err);
	if (rc || (rc = get_expect(c, path, "application/json", NULL, &r, err)))
		return rc;
	cJSON *j = parse_body(&r, path, err);
	if (!j)
		return MKC_EPROTOCOL;
	const cJSON *p = cJSON_GetObjectItemCaseSensitive(j, "positions");
	const cJSON *t = cJSON_GetObjectItemCaseSensitive(j, "triangles");
	if (!cJSON_IsArray(p) || !cJSON_IsArray(t))
		rc = mkc_fail(err, MKC_EPROTOCOL, "%s: no positions or triangles", path);
	else if ((positions && (size_t)cJSON_GetArraySize(p) != 3 * (size_t)vertex_count) ||
	         (triangles && (size_t)cJSON_GetArraySize(t) != 3 * (size_t)triangle_count))
		rc = mkc_fail(err, MKC_ESIZE, "%s: the model has %d vertices and %d triangles, buffers are for %u and %u",
		              path, cJSON_GetArraySize(p) / 3, cJSON_GetArraySize(t) / 3, vertex_count, triangle_count);
	else if ((positions && read_floats(p, positions, 3 * (size_t)vertex_count)) ||
	         (triangles && read_indices(t, triangles, 3 * (size_t)triangle_count)))
		rc = mkc_fail(err, MKC_EPROTOCOL, "%s: a non-number in positions or triangles", path);
	cJSON_Delete(j);
	return rc;
}

int mkc_model_delete(mkc_client *c, const char *id, mkc_error *err)
{
	char path[256];
	mkc_http_response r;
	if (!c)
		return mkc_fail(err, MKC_EINVAL, "NULL client");
	int rc = make_path(path, sizeof path, "models", id, NULL, err);
	mkc_http_req req = { .flags = MKC_REQ_API_KEY, .method = "DELETE", .path = path, .accept = "application/json",
	                     .expect = 204 };
	if (rc || (rc = mkc_http_expect(c, &req, &r, err)))
		return rc;
	mkc_http_response_free(&r);
	return MKC_OK;
}

/* ---- sessions ---- */

static const char *mode_name(mkc_mode m)
{
	return m == MKC_MODE_LINEAR ? "linear" : "nonlinear";
}

/* Fills s's model fields from the session JSON and the model summary, and
 * its role ("role", absent from older daemons) with s->token put in that
 * role's field. */
static int fill_session(mkc_client *c, const cJSON *j, mkc_session *s, mkc_error *err)
{
	char mode[16], role[16];
	if (get_string(j, "model", s->model, sizeof s->model, 1))
		return mkc_fail(err, MKC_EPROTOCOL, "session: no model id in the answer");
	s->role = get_string(j, "role", role, sizeof role, 0) ? MKC_ROLE_UNKNOWN : mkc_role_parse(role);
	char *mine = role_token_field(s, s->role);
	if (mine)
		memcpy(mine, s->token, sizeof s->token);
	if (!get_string(j, "mode", mode, sizeof mode, 0))
		s->mode = !strcmp(mode, "linear") ? MKC_MODE_LINEAR : MKC_MODE_NONLINEAR;
	mkc_model_info m;
	int rc = mkc_model_get(c, s->model, &m, err);
	if (rc)
		return rc;
	s->vertex_count = m.vertex_count;
	s->triangle_count = m.triangle_count;
	s->example_count = m.example_count;
	return MKC_OK;
}

int mkc_session_create(mkc_client *c, const char *model_id, mkc_mode mode, mkc_session *out, mkc_error *err)
{
	mkc_http_response r;
	if (!c || !out || !model_id || !model_id[0])
		return mkc_fail(err, MKC_EINVAL, "session create: NULL argument");
	memset(out, 0, sizeof *out);
	mmsg_buf b = {0};
	mmsg_buf_append_lit(&b, "{\"model\":");
	mmsg_json_string(&b, model_id);
	mmsg_buf_append_lit(&b, ",\"mode\":\"");
	mmsg_buf_append(&b, mode_name(mode), strlen(mode_name(mode)));
	mmsg_buf_append_lit(&b, "\"}");
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkc_fail(err, MKC_ENOMEM, "out of memory");
	}
	mkc_http_req req = { .method = "POST", .path = "/v1/sessions", .content_type = "application/json",
	                     .body = b.data, .body_len = b.len, .accept = "application/json", .expect = 201 };
	int rc = mkc_http_expect(c, &req, &r, err);
	mmsg_buf_free(&b);
	if (rc)
		return rc;
	cJSON *j = parse_body(&r, "POST /v1/sessions", err);
	if (!j)
		return MKC_EPROTOCOL;
	const cJSON *toks = cJSON_GetObjectItemCaseSensitive(j, "tokens");
	if (get_string(j, "id", out->id, sizeof out->id, 1) ||
	    get_string(j, "token", out->token, sizeof out->token, 1) || !mkc_token_valid(out->token))
		rc = mkc_fail(err, MKC_EPROTOCOL, "POST /v1/sessions: missing or bad id or token");
	else if (toks && (!cJSON_IsObject(toks) ||
	                  get_string(toks, "owner", out->owner_token, sizeof out->owner_token, 1) ||
	                  get_string(toks, "editor", out->editor_token, sizeof out->editor_token, 1) ||
	                  get_string(toks, "viewer", out->viewer_token, sizeof out->viewer_token, 1) ||
	                  !out->editor_token[0] || !out->viewer_token[0] ||
	                  !mkc_token_valid(out->owner_token) || !mkc_token_valid(out->editor_token) ||
	                  !mkc_token_valid(out->viewer_token) || strcmp(out->owner_token, out->token)))
		rc = mkc_fail(err, MKC_EPROTOCOL, "POST /v1/sessions: \"tokens\" is not {\"owner\", \"editor\", \"viewer\"} "
		              "with the owner's equal to \"token\"");
	else
		rc = fill_session(c, j, out, err);
	cJSON_Delete(j);
	return rc;
}

int mkc_session_join(mkc_client *c, const char *session_id, const char *token, mkc_session *out, mkc_error *err)
{
	char path[256];
	mkc_http_response r;
	if (!c || !out || !session_id)
		return mkc_fail(err, MKC_EINVAL, "session join: NULL argument");
	memset(out, 0, sizeof *out);
	if (!token)
		token = c->token;
	if (!token[0] || !mkc_token_valid(token))
		return mkc_fail(err, MKC_EINVAL, "session join: missing or malformed token");
	int rc = make_path(path, sizeof path, "sessions", session_id, NULL, err);
	if (rc)
		return rc;
	strcpy(out->id, session_id);
	strcpy(out->token, token);
	if ((rc = get_expect(c, path, "application/json", out->token, &r, err)))
		return rc;
	cJSON *j = parse_body(&r, path, err);
	if (!j)
		return MKC_EPROTOCOL;
	rc = fill_session(c, j, out, err);
	cJSON_Delete(j);
	return rc;
}

int mkc_session_handles(mkc_client *c, const mkc_session *s, mkc_handle *out, size_t capacity,
                        size_t *count, mkc_error *err)
{
	char path[256];
	mkc_http_response r;
	if (!c || !s || !count || (capacity && !out))
		return mkc_fail(err, MKC_EINVAL, "session handles: NULL argument");
	int rc = make_path(path, sizeof path, "sessions", s->id, NULL, err);
	if (rc || (rc = get_expect(c, path, "application/json", s->token, &r, err)))
		return rc;
	cJSON *j = parse_body(&r, path, err);
	if (!j)
		return MKC_EPROTOCOL;
	const cJSON *hs = cJSON_GetObjectItemCaseSensitive(j, "handles"), *h;
	size_t n = 0;
	if (!cJSON_IsArray(hs))
		rc = mkc_fail(err, MKC_EPROTOCOL, "%s: no handles array", path);
	cJSON_ArrayForEach(h, hs) {
		const cJSON *v = cJSON_GetObjectItemCaseSensitive(h, "vertex");
		mkc_handle one;
		if (!cJSON_IsNumber(v) || v->valuedouble < 0 || v->valuedouble > 4294967295.0 ||
		    read_floats(cJSON_GetObjectItemCaseSensitive(h, "position"), one.position, 3)) {
			rc = mkc_fail(err, MKC_EPROTOCOL, "%s: malformed handle %zu", path, n);
			break;
		}
		one.vertex = (uint32_t)v->valuedouble;
		if (n < capacity)
			out[n] = one;
		n++;
	}
	cJSON_Delete(j);
	*count = n;
	return rc;
}

int mkc_session_delete(mkc_client *c, const mkc_session *s, mkc_error *err)
{
	char path[256];
	mkc_http_response r;
	if (!c || !s)
		return mkc_fail(err, MKC_EINVAL, "NULL argument");
	int rc = make_path(path, sizeof path, "sessions", s->id, NULL, err);
	mkc_http_req req = { .method = "DELETE", .path = path, .accept = "application/json", .token = s->token,
	                     .expect = 204 };
	if (rc || (rc = mkc_http_expect(c, &req, &r, err)))
		return rc;
	mkc_http_response_free(&r);
	return MKC_OK;
}

static float le_float(const unsigned char *p)
{
	uint32_t u = (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
	float f;
	memcpy(&f, &u, 4);
	return f;
}

/* Fills info from the X-Meshik-* headers of a binary pose answer. */
static void pose_headers(const mkc_http_response *r, mkc_pose_info *info)
{
	char v[4096];
	memset(info, 0, sizeof *info);
	if (mkc_http_header(r, "X-Meshik-Seq", v, sizeof v))
		info->seq = strtoull(v, NULL, 10);
	if (mkc_http_header(r, "X-Meshik-Pose", v, sizeof v))
		info->pose = strtoull(v, NULL, 10);
	if (mkc_http_header(r, "X-Meshik-Iterations", v, sizeof v))
		info->iterations = atoi(v);
	if (mkc_http_header(r, "X-Meshik-Solve-Ms", v, sizeof v))
		info->solve_ms = strtod(v, NULL);
	if (mkc_http_header(r, "X-Meshik-Weights", v, sizeof v) && v[0]) {
		char *p = v, *end;
		for (;;) {
			double w = strtod(p, &end);
			if (end == p)
				break;
			if (info->weight_count < MKC_MAX_WEIGHTS)
				info->weights[info->weight_count] = w;
			info->weight_count++;
			p = end;
			while (*p == ',' || *p == ' ')
				p++;
		}
	}
}

/* Copies a binary positions body into the caller's buffer. */
static int take_positions(mkc_http_response *r, float *positions, uint32_t vertex_count, const char *what, mkc_error *err)
{
	size_t want = 12 * (size_t)vertex_count;
	if (r->body_len != want)
		return mkc_fail(err, MKC_EPROTOCOL, "%s: binary body of %zu bytes, expected %zu (%u vertices)",
		                what, r->body_len, want, vertex_count);
	const unsigned char *p = (const unsigned char *)r->body;
	for (size_t i = 0; i < 3 * (size_t)vertex_count; i++)
		positions[i] = le_float(p + 4 * i);
	return MKC_OK;
}

int mkc_session_pose(mkc_client *c, const mkc_session *s, const mkc_handle *handles, size_t handle_count,
                     float *positions, uint32_t vertex_count, mkc_pose_info *info, mkc_error *err)
{
	char path[256], num[96];
	mkc_http_response r;
	if (!c || !s || !positions || (handle_count && !handles))
		return mkc_fail(err, MKC_EINVAL, "pose: NULL argument");
	if (vertex_count != s->vertex_count)
		return mkc_fail(err, MKC_ESIZE, "pose: buffer for %u vertices, the model has %u", vertex_count, s->vertex_count);
	int rc = make_path(path, sizeof path, "sessions", s->id, "/handles", err);
	if (rc)
		return rc;
	uint64_t seq = ++c->seq;
	mmsg_buf b = {0};
	int k = snprintf(num, sizeof num, "{\"seq\":%llu,\"handles\":[", (unsigned long long)seq);
	mmsg_buf_append(&b, num, (size_t)k);
	for (size_t i = 0; i < handle_count; i++) {
		const float *p = handles[i].position;
		k = snprintf(num, sizeof num, "%s{\"vertex\":%u,\"position\":[%.9g,%.9g,%.9g]}", i ? "," : "",
		             handles[i].vertex, (double)p[0], (double)p[1], (double)p[2]);
		mmsg_buf_append(&b, num, (size_t)k);
	}
	mmsg_buf_append_lit(&b, "]}");
	if (b.failed) {
		mmsg_buf_free(&b);
		return mkc_fail(err, MKC_ENOMEM, "out of memory");
	}
	mkc_http_req req = { .method = "PUT", .path = path, .content_type = "application/json", .body = b.data,
	                     .body_len = b.len, .accept = "application/octet-stream", .token = s->token, .expect = 200 };
	rc = mkc_http_expect(c, &req, &r, err);
	mmsg_buf_free(&b);
	if (rc)
		return rc;
	rc = take_positions(&r, positions, vertex_count, path, err);
	if (!rc && info) {
		pose_headers(&r, info);
		if (!info->seq)
			info->seq = seq;
	}
	mkc_http_response_free(&r);
	return rc;
}

int mkc_session_mesh(mkc_client *c, const mkc_session *s, float *positions, uint32_t vertex_count,
                     mkc_pose_info *info, mkc_error *err)
{
	char path[256];
	mkc_http_response r;
	if (!c || !s || !positions)
		return mkc_fail(err, MKC_EINVAL, "mesh: NULL argument");
	if (vertex_count != s->vertex_count)
		return mkc_fail(err, MKC_ESIZE, "mesh: buffer for %u vertices, the model has %u", vertex_count, s->vertex_count);
	int rc = make_path(path, sizeof path, "sessions", s->id, "/mesh", err);
	if (rc || (rc = get_expect(c, path, "application/octet-stream", s->token, &r, err)))
		return rc;
	rc = take_positions(&r, positions, vertex_count, path, err);
	if (!rc && info) {
		pose_headers(&r, info);
		info->seq = 0;
	}
	mkc_http_response_free(&r);
	return rc;
}
