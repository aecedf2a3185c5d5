/*
 * test_proto_msg.c - proto/mmsg: handle-list validation (every error class
 * with its code and status), the WebSocket client messages, the server
 * message builders (parsed back with cJSON), string escaping and number
 * precision.
 */
#include "check.h"
#include "mmsg.h"
#include "mws.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

static uint64_t rng_state = 0x243F6A8885A308D3ull;
static uint64_t rng(void)
{
	rng_state ^= rng_state >> 12;
	rng_state ^= rng_state << 25;
	rng_state ^= rng_state >> 27;
	return rng_state * 2685821657736338717ull;
}

/* Parses json as a handle list with the given limits; returns 0 or -1 and
 * the error in *e. */
static int handles(const char *json, size_t max, uint32_t nv, mmsg_handles *h, mmsg_error *e)
{
	cJSON *j = cJSON_Parse(json);
	mmsg_limits lim = {max, nv};
	memset(e, 0, sizeof *e);
	int r = mmsg_parse_handles(j, &lim, h, e);
	cJSON_Delete(j);
	return r;
}

static void expect_error(const char *name, const char *json, size_t max, uint32_t nv, const char *code,
                         int status, const char *needle)
{
	mmsg_handles h;
	mmsg_error e;
	int r = handles(json, max, nv, &h, &e);
	CHECK(name, r == -1 && e.code && strcmp(e.code, code) == 0 && e.status == status &&
	      (!needle || strstr(e.message, needle)) && h.count == 0 && h.vertices == NULL,
	      "r=%d code=%s status=%d message=%s", r, e.code ? e.code : "(null)", e.status, e.message);
}

static void test_handles(void)
{
	mmsg_handles h;
	mmsg_error e;
	int r = handles("[{\"vertex\":3,\"position\":[1,2.5,-3e-2]},{\"vertex\":0,\"position\":[0,0,0],\"owner\":\"c1\"}]",
	                10, 5, &h, &e);
	CHECK("msg.handles.valid", r == 0 && h.count == 2 && h.vertices[0] == 3 && h.vertices[1] == 0 &&
	      h.positions[0] == 1 && h.positions[1] == 2.5 && h.positions[2] == -3e-2 && h.positions[5] == 0,
	      "r=%d %s", r, e.message);
	mmsg_handles_free(&h);
	CHECK("msg.handles.freed", h.count == 0 && h.vertices == NULL && h.positions == NULL, "not zeroed");
	r = handles("[]", 10, 5, &h, &e);
	CHECK("msg.handles.empty", r == 0 && h.count == 0, "r=%d", r);
	r = handles("[{\"vertex\":4294967295,\"position\":[0,0,0]},{\"vertex\":1.0,\"position\":[0,0,0]}]", 0, 0, &h, &e);
	CHECK("msg.handles.max_u32_and_integral_float", r == 0 && h.vertices[0] == 4294967295u && h.vertices[1] == 1,
	      "r=%d %s", r, e.message);
	mmsg_handles_free(&h);
	CHECK("msg.handles.null_limits", mmsg_parse_handles(NULL, NULL, &h, &e) == -1 && strcmp(e.code, "bad_request") == 0,
	      "accepted NULL");

	expect_error("msg.handles.not_array", "{\"vertex\":1}", 0, 0, "bad_request", 400, "array");
	expect_error("msg.handles.entry_not_object", "[[1,2,3]]", 0, 0, "bad_request", 400, "handles[0]");
	expect_error("msg.handles.missing_vertex", "[{\"position\":[0,0,0]}]", 0, 0, "bad_request", 400, "missing");
	expect_error("msg.handles.vertex_string", "[{\"vertex\":\"1\",\"position\":[0,0,0]}]", 0, 0, "bad_request", 400,
	             "number");
	expect_error("msg.handles.negative", "[{\"vertex\":0,\"position\":[0,0,0]},{\"vertex\":-1,\"position\":[0,0,0]}]", 0,
	             0, "invalid_handles", 422, "handles[1]: vertex -1 is negative");
	expect_error("msg.handles.non_integer", "[{\"vertex\":1.5,\"position\":[0,0,0]}]", 0, 0, "invalid_handles", 422,
	             "not an integer");
	expect_error("msg.handles.huge", "[{\"vertex\":4294967296,\"position\":[0,0,0]}]", 0, 0, "invalid_handles", 422,
	             "too large");
	expect_error("msg.handles.huge_1e300", "[{\"vertex\":1e300,\"position\":[0,0,0]}]", 0, 0, "invalid_handles", 422,
	             NULL);
	expect_error("msg.handles.out_of_range", "[{\"vertex\":9001,\"position\":[0,0,0]}]", 0, 5000, "invalid_handles",
	             422, "vertex 9001 is out of range (model has 5000 vertices)");
	expect_error("msg.handles.at_range_end", "[{\"vertex\":5000,\"position\":[0,0,0]}]", 0, 5000, "invalid_handles",
	             422, "out of range");
	expect_error("msg.handles.position_missing", "[{\"vertex\":1}]", 0, 0, "bad_request", 400, "position");
	expect_error("msg.handles.position_2", "[{\"vertex\":1,\"position\":[0,0]}]", 0, 0, "bad_request", 400,
	             "3 numbers");
	expect_error("msg.handles.position_4", "[{\"vertex\":1,\"position\":[0,0,0,0]}]", 0, 0, "bad_request", 400,
	             "3 numbers");
	expect_error("msg.handles.position_string", "[{\"vertex\":1,\"position\":[0,\"0\",0]}]", 0, 0, "bad_request", 400,
	             "3 numbers");
	expect_error("msg.handles.position_object", "[{\"vertex\":1,\"position\":{\"x\":0}}]", 0, 0, "bad_request", 400,
	             NULL);
	expect_error("msg.handles.position_inf", "[{\"vertex\":1,\"position\":[0,1e999,0]}]", 0, 0, "invalid_handles",
	             422, "not finite");
	expect_error("msg.handles.duplicate",
	             "[{\"vertex\":7,\"position\":[0,0,0]},{\"vertex\":2,\"position\":[0,0,0]},{\"vertex\":7,\"position\":[1,1,1]}]",
	             0, 0, "invalid_handles", 422, "handles[2]: vertex 7 is already a handle (handles[0])");
	expect_error("msg.handles.too_many",
	             "[{\"vertex\":1,\"position\":[0,0,0]},{\"vertex\":2,\"position\":[0,0,0]},{\"vertex\":3,\"position\":[0,0,0]}]",
	             2, 0, "limit_exceeded", 422, "limit 2");

	/* duplicate detection on a big list: many distinct, then one repeat at the end */
	mmsg_buf b = {0};
	mmsg_buf_append_lit(&b, "[");
	for (int i = 0; i < 20000; i++) {
		char t[80];
		int n = snprintf(t, sizeof t, "%s{\"vertex\":%d,\"position\":[0,0,0]}", i ? "," : "", (i * 7919) % 20011);
		mmsg_buf_append(&b, t, (size_t)n);
	}
	mmsg_buf_append_lit(&b, ",{\"vertex\":7919,\"position\":[0,0,0]}]");
	expect_error("msg.handles.duplicate_in_large_list", b.data, 0, 0, "invalid_handles", 422,
	             "handles[20000]: vertex 7919 is already a handle (handles[1])");
	mmsg_buf_free(&b);
}

static void test_client_messages(void)
{
	mmsg_client_msg m;
	mmsg_error e;
	mmsg_limits lim = {100, 1000};
	const char *u = "{\"type\":\"update\",\"seq\":42,\"set\":[{\"vertex\":5,\"position\":[1,2,3]}],\"remove\":[7,8],\"extra\":true}";
	int r = mmsg_parse_client(u, strlen(u), &lim, &m, &e);
	CHECK("msg.client.update", r == 0 && m.type == MMSG_UPDATE && m.seq == 42 && m.set.count == 1 &&
	      m.set.vertices[0] == 5 && m.set.positions[2] == 3 && m.remove_count == 2 && m.remove[0] == 7 &&
	      m.remove[1] == 8, "r=%d %s", r, e.message);
	mmsg_client_msg_free(&m);

	/* not NUL-terminated: the length is honoured */
	char nonul[64];
	const char *rp = "{\"type\":\"replace\",\"handles\":[]}";
	memcpy(nonul, rp, strlen(rp));
	memset(nonul + strlen(rp), 'x', 10);
	r = mmsg_parse_client(nonul, strlen(rp), NULL, &m, &e);
	CHECK("msg.client.replace_empty_length_bounded", r == 0 && m.type == MMSG_REPLACE && m.seq == 0 &&
	      m.set.count == 0, "r=%d %s", r, e.message);
	mmsg_client_msg_free(&m);

	const char *ws = " {\"type\":\"update\",\"seq\":1} \r\n\t ";
	r = mmsg_parse_client(ws, strlen(ws), NULL, &m, &e);
	CHECK("msg.client.surrounding_whitespace", r == 0 && m.seq == 1, "r=%d %s", r, e.message);
	mmsg_client_msg_free(&m);
	r = mmsg_parse_client("{\"type\":\"update\",\"seq\":1}", 25, NULL, &m, &e);
	CHECK("msg.client.update_noop", r == 0 && m.set.count == 0 && m.remove_count == 0 && m.seq == 1, "r=%d %s", r,
	      e.message);
	mmsg_client_msg_free(&m);

	struct { const char *name, *json, *code; uint32_t seq; const char *needle; } bad[] = {
		{"msg.client.invalid_json", "{\"type\":", "invalid_json", 0, NULL},
		{"msg.client.trailing_garbage", "{\"type\":\"replace\",\"handles\":[]} x", "invalid_json", 0, "after"},
		{"msg.client.two_values", "{\"type\":\"replace\",\"handles\":[]}{}", "invalid_json", 0, NULL},
		{"msg.client.not_object", "[1,2]", "bad_request", 0, "object"},
		{"msg.client.missing_type", "{\"seq\":3}", "bad_request", 3, "type"},
		{"msg.client.unknown_type", "{\"type\":\"dance\",\"seq\":4}", "bad_request", 4, "unknown"},
		{"msg.client.seq_negative", "{\"type\":\"update\",\"seq\":-1}", "bad_request", 0, "seq"},
		{"msg.client.seq_fraction", "{\"type\":\"update\",\"seq\":1.5}", "bad_request", 0, "seq"},
		{"msg.client.seq_string", "{\"type\":\"update\",\"seq\":\"1\"}", "bad_request", 0, "seq"},
		{"msg.client.seq_too_big", "{\"type\":\"update\",\"seq\":4294967296}", "bad_request", 0, "seq"},
		{"msg.client.replace_without_handles", "{\"type\":\"replace\",\"seq\":9}", "bad_request", 9, "handles"},
		{"msg.client.set_not_array", "{\"type\":\"update\",\"seq\":5,\"set\":{}}", "bad_request", 5, "\"set\""},
		{"msg.client.set_out_of_range", "{\"type\":\"update\",\"seq\":6,\"set\":[{\"vertex\":1000,\"position\":[0,0,0]}]}",
		 "invalid_handles", 6, "set[0]: vertex 1000 is out of range"},
		{"msg.client.remove_not_array", "{\"type\":\"update\",\"remove\":3}", "bad_request", 0, "remove"},
		{"msg.client.remove_negative", "{\"type\":\"update\",\"remove\":[1,-2]}", "invalid_handles", 0, "remove[1]"},
		{"msg.client.remove_duplicate", "{\"type\":\"update\",\"remove\":[4,1,4]}", "invalid_handles", 0,
		 "remove[2]: vertex 4 is listed twice (remove[0])"},
		{"msg.client.set_and_remove_overlap",
		 "{\"type\":\"update\",\"seq\":8,\"set\":[{\"vertex\":1,\"position\":[0,0,0]},{\"vertex\":2,\"position\":[0,0,0]}],\"remove\":[3,2]}",
		 "invalid_handles", 8, "set[1]: vertex 2 is also in remove[1]"},
		{"msg.client.replace_dup",
		 "{\"type\":\"replace\",\"seq\":2,\"handles\":[{\"vertex\":1,\"position\":[0,0,0]},{\"vertex\":1,\"position\":[0,0,0]}]}",
		 "invalid_handles", 2, "handles[1]"},
	};
	for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
		memset(&e, 0, sizeof e);
		r = mmsg_parse_client(bad[i].json, strlen(bad[i].json), &lim, &m, &e);
		CHECK(bad[i].name, r == -1 && e.code && strcmp(e.code, bad[i].code) == 0 && m.seq == bad[i].seq &&
		      m.set.vertices == NULL && m.remove == NULL && (!bad[i].needle || strstr(e.message, bad[i].needle)),
		      "r=%d code=%s seq=%u message=%s", r, e.code ? e.code : "(null)", m.seq, e.message);
	}
	char deep[3000];
	for (int i = 0; i < 1500; i++) deep[i] = '[';
	for (int i = 0; i < 1500; i++) deep[1500 + i] = ']';
	r = mmsg_parse_client(deep, sizeof deep, &lim, &m, &e);
	CHECK("msg.client.deep_nesting", r == -1 && e.status == 400, "r=%d", r);
	CHECK("msg.client.null_text", mmsg_parse_client(NULL, 0, &lim, &m, &e) == -1 &&
	      strcmp(e.code, "invalid_json") == 0, "accepted");
}

static const char *str_of(const cJSON *o, const char *k)
{
	const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, k);
	return cJSON_IsString(v) ? v->valuestring : NULL;
}

static double num_of(const cJSON *o, const char *k)
{
	const cJSON *v = cJSON_GetObjectItemCaseSensitive(o, k);
	return cJSON_IsNumber(v) ? v->valuedouble : NAN;
}

static void test_escaping(void)
{
	mmsg_buf b = {0};
	/* quotes, backslash, control chars, valid 2- and 4-byte UTF-8, and
	 * invalid bytes (a lone continuation, an overlong, a truncated sequence) */
	const char *in = "a\"b\\c\n\r\t\b\f\x01\x1f \xc3\xa9 \xf0\x9f\x98\x80 \x80 \xc0\xaf \xe2\x82";
	mmsg_json_string(&b, in);
	cJSON *j = cJSON_Parse(b.data);
	const char *want = "a\"b\\c\n\r\t\b\f\x01\x1f \xc3\xa9 \xf0\x9f\x98\x80 \xef\xbf\xbd \xef\xbf\xbd\xef\xbf\xbd "
	                   "\xef\xbf\xbd\xef\xbf\xbd";
	CHECK("msg.escape.roundtrip", j && cJSON_IsString(j) && strcmp(j->valuestring, want) == 0 &&
	      mws_utf8_valid((const uint8_t *)b.data, b.len), "got %s", b.data);
	int ctl = 0;
	for (size_t i = 0; i < b.len; i++)
		if ((unsigned char)b.data[i] < 0x20) ctl = 1;
	CHECK("msg.escape.no_raw_control_chars", !ctl, "raw control char in %s", b.data);
	cJSON_Delete(j);
	mmsg_buf_reset(&b);
	mmsg_json_string(&b, NULL);
	CHECK("msg.escape.null", strcmp(b.data, "null") == 0, "got %s", b.data);

	/* random byte strings: always valid JSON strings, valid UTF-8 */
	int bad = 0;
	for (int t = 0; t < 2000; t++) {
		char s[40];
		size_t n = rng() % 39;
		for (size_t i = 0; i < n; i++) s[i] = (char)(1 + rng() % 255);
		s[n] = 0;
		mmsg_buf_reset(&b);
		mmsg_json_string(&b, s);
		cJSON *p = cJSON_Parse(b.data);
		if (!p || !cJSON_IsString(p) || !mws_utf8_valid((const uint8_t *)b.data, b.len)) bad++;
		/* valid input must come back unchanged */
		if (p && mws_utf8_valid((const uint8_t *)s, n) && strcmp(p->valuestring, s) != 0) bad++;
		cJSON_Delete(p);
	}
	CHECK("msg.escape.random_bytes", bad == 0, "%d bad", bad);
	mmsg_buf_free(&b);
}

static void test_numbers(void)
{
	mmsg_buf b = {0};
	double v[200];
	for (int i = 0; i < 200; i++) {
		uint64_t bits = rng();
		memcpy(&v[i], &bits, 8);
		if (!isfinite(v[i])) v[i] = (double)(int64_t)bits * 1e-7;
	}
	mmsg_json_doubles(&b, v, 200, MMSG_PREC_DOUBLE);
	cJSON *j = cJSON_Parse(b.data);
	int exact = j && cJSON_GetArraySize(j) == 200;
	for (int i = 0; exact && i < 200; i++)
		if (cJSON_GetArrayItem(j, i)->valuedouble != v[i]) exact = 0;
	CHECK("msg.numbers.double_roundtrip_17g", exact, "a double did not round-trip");
	cJSON_Delete(j);

	float f[200];
	for (int i = 0; i < 200; i++) {
		uint32_t bits = (uint32_t)rng();
		memcpy(&f[i], &bits, 4);
		if (!isfinite(f[i])) f[i] = (float)i * 0.37f;
		v[i] = f[i];
	}
	mmsg_buf_reset(&b);
	mmsg_json_doubles(&b, v, 200, MMSG_PREC_FLOAT);
	j = cJSON_Parse(b.data);
	exact = j && cJSON_GetArraySize(j) == 200;
	for (int i = 0; exact && i < 200; i++)
		if ((float)cJSON_GetArrayItem(j, i)->valuedouble != f[i]) exact = 0;
	CHECK("msg.numbers.float_roundtrip_9g", exact, "a float did not round-trip");
	cJSON_Delete(j);

	double special[4] = {NAN, INFINITY, -0.0, 1e-310};
	mmsg_buf_reset(&b);
	mmsg_json_doubles(&b, special, 4, MMSG_PREC_DOUBLE);
	j = cJSON_Parse(b.data);
	CHECK("msg.numbers.non_finite_null", j && cJSON_IsNull(cJSON_GetArrayItem(j, 0)) &&
	      cJSON_IsNull(cJSON_GetArrayItem(j, 1)) && cJSON_GetArrayItem(j, 3)->valuedouble == 1e-310, "got %s", b.data);
	cJSON_Delete(j);
	double shortv[3] = {0.1, 1.0 / 3.0, 0.3f};
	mmsg_buf_reset(&b);
	mmsg_json_doubles(&b, shortv, 3, MMSG_PREC_DOUBLE);
	CHECK("msg.numbers.shortest_double", strcmp(b.data, "[0.1,0.3333333333333333,0.30000001192092896]") == 0,
	      "got %s", b.data);
	mmsg_buf_reset(&b);
	mmsg_json_doubles(&b, shortv, 3, MMSG_PREC_FLOAT);
	CHECK("msg.numbers.shortest_float", strcmp(b.data, "[0.1,0.33333333,0.3]") == 0, "got %s", b.data);
	mmsg_buf_reset(&b);
	mmsg_json_doubles(&b, NULL, 0, 9);
	CHECK("msg.numbers.empty", strcmp(b.data, "[]") == 0, "got %s", b.data);
	mmsg_buf_free(&b);
}

/* The obvious, slow definition of the number output: the first of
 * %.15g, %.16g (%.6g .. %.8g for floats) that reads back, else full
 * precision. mmsg's fast path must write exactly the same text. */
static void ref_number(char *o, double v, int prec)
{
	for (int p = prec == MMSG_PREC_DOUBLE ? 15 : 6;; p++) {
		sprintf(o, "%.*g", p, v);
		if (p >= prec)
			break;
		double back = strtod(o, NULL);
		if (prec == MMSG_PREC_FLOAT ? (float)back == (float)v : back == v)
			break;
	}
}

static void test_numbers_vs_reference(void)
{
	mmsg_buf b = {0};
	int differ = 0;
	char first[160] = "";
	for (int k = 0; k < 2; k++) {
		int prec = k ? MMSG_PREC_FLOAT : MMSG_PREC_DOUBLE;
		for (int i = 0; i < 60000; i++) {
			double v;
			uint64_t u = rng();
			switch (i % 5) {
			case 0: v = (double)(u >> 11) / 9007199254740992.0; break;             /* [0, 1) */
			case 1: v = ((double)(int64_t)u / 9.2e18) * pow(10, (int)(u % 41) - 20); break;
			case 2: memcpy(&v, &u, 8); break;                                      /* any bits */
			case 3: v = (double)(int)(u % 200001 - 100000) / 1000.0; break;        /* decimals */
			default: v = (double)(u % 100000) * 1e15; break;                       /* trailing zeros */
			}
			if (prec == MMSG_PREC_FLOAT)
				v = (float)v;
			if (!isfinite(v))
				continue;
			char want[64];
			ref_number(want, v, prec);
			mmsg_buf_reset(&b);
			mmsg_json_doubles(&b, &v, 1, prec);
			b.data[b.len - 1] = '\0'; /* drop the brackets */
			if (strcmp(b.data + 1, want) != 0) {
				if (!differ++)
					snprintf(first, sizeof first, "%.17g (precision %d): %s, want %s", v, prec, b.data + 1, want);
			}
		}
	}
	CHECK("msg.numbers.fast_path_equals_reference", differ == 0, "%d differ, first %s", differ, first);
	mmsg_buf_free(&b);
}

static void test_builders(void)
{
	mmsg_buf b = {0};
	uint32_t verts[2] = {4, 17};
	double hp[6] = {0.1, -2.5, 1e-20, 3, 4, 5};
	const char *owners[2] = {"c3", NULL};
	double weights[2] = {0.25, 0.75};
	mmsg_client_info clients[2] = {{"c3", "alice"}, {"c4", NULL}};
	mmsg_welcome w = {"c3", "s1", "m1", "nonlinear", 12, {2, verts, hp, owners}, weights, 2, clients, 2, NULL, NULL,
	                  "viewer", "r2"};
	int r = mmsg_build_welcome(&b, &w);
	cJSON *j = cJSON_Parse(b.data);
	const cJSON *hs = cJSON_GetObjectItemCaseSensitive(j, "handles");
	const cJSON *h0 = cJSON_GetArrayItem(hs, 0), *h1 = cJSON_GetArrayItem(hs, 1);
	const cJSON *cl = cJSON_GetObjectItemCaseSensitive(j, "clients");
	CHECK("msg.build.welcome_role_replica", r == 0 && j && str_of(j, "role") && str_of(j, "replica") &&
	      strcmp(str_of(j, "role"), "viewer") == 0 && strcmp(str_of(j, "replica"), "r2") == 0, "%s", b.data ? b.data : "(null)");
	CHECK("msg.build.welcome", r == 0 && j && strcmp(str_of(j, "type"), "welcome") == 0 &&
	      strcmp(str_of(j, "client"), "c3") == 0 && strcmp(str_of(j, "session"), "s1") == 0 &&
	      strcmp(str_of(j, "model"), "m1") == 0 && strcmp(str_of(j, "mode"), "nonlinear") == 0 &&
	      num_of(j, "pose") == 12 && cJSON_GetArraySize(hs) == 2 && num_of(h0, "vertex") == 4 &&
	      cJSON_GetArrayItem(cJSON_GetObjectItemCaseSensitive(h0, "position"), 0)->valuedouble == 0.1 &&
	      cJSON_GetArrayItem(cJSON_GetObjectItemCaseSensitive(h0, "position"), 2)->valuedouble == 1e-20 &&
	      strcmp(str_of(h0, "owner"), "c3") == 0 && !cJSON_GetObjectItemCaseSensitive(h1, "owner") &&
	      cJSON_GetArrayItem(cJSON_GetObjectItemCaseSensitive(j, "weights"), 1)->valuedouble == 0.75 &&
	      cJSON_GetArraySize(cl) == 2 && strcmp(str_of(cJSON_GetArrayItem(cl, 1), "name"), "") == 0 &&
	      !cJSON_GetObjectItemCaseSensitive(j, "quant_box"),
	      "r=%d %s", r, b.data);
	cJSON_Delete(j);

	/* the session quant16 box: each float read back bit for bit */
	float qmin[3] = {-0.1f, 1e-7f, -3.0f}, qmax[3] = {0.3f, 16777217.0f, 3.4e38f};
	w.quant_min = qmin;
	w.quant_max = qmax;
	r = mmsg_build_welcome(&b, &w);
	j = cJSON_Parse(b.data);
	const cJSON *qb = cJSON_GetObjectItemCaseSensitive(j, "quant_box");
	const cJSON *qlo = cJSON_GetObjectItemCaseSensitive(qb, "min"), *qhi = cJSON_GetObjectItemCaseSensitive(qb, "max");
	int exact = r == 0 && cJSON_GetArraySize(qlo) == 3 && cJSON_GetArraySize(qhi) == 3;
	for (int a = 0; exact && a < 3; a++)
		exact = cJSON_GetArrayItem(qlo, a)->valuedouble == (double)qmin[a] &&
		        cJSON_GetArrayItem(qhi, a)->valuedouble == (double)qmax[a];
	w.quant_max = NULL;
	CHECK("msg.build.welcome_quant_box", exact && strcmp(str_of(j, "type"), "welcome") == 0 &&
	      mmsg_build_welcome(&b, &w) == -1, "r=%d %s", r, b.data);
	cJSON_Delete(j);
	w.quant_min = NULL;

	mmsg_answer ans[2] = {{"c3", 7}, {"c4", 2}};
	mmsg_solved s = {13, 7, ans, 2, 5, 1, 1.5e-9, weights, 2, 2.71828, "reused", {2, verts, hp, NULL}};
	r = mmsg_build_solved(&b, &s);
	j = cJSON_Parse(b.data);
	const cJSON *an = cJSON_GetObjectItemCaseSensitive(j, "answers");
	CHECK("msg.build.solved", r == 0 && j && strcmp(str_of(j, "type"), "solved") == 0 && num_of(j, "pose") == 13 &&
	      num_of(j, "seq") == 7 && cJSON_GetArraySize(an) == 2 && num_of(cJSON_GetArrayItem(an, 1), "seq") == 2 &&
	      num_of(j, "iterations") == 5 && cJSON_IsTrue(cJSON_GetObjectItemCaseSensitive(j, "converged")) &&
	      num_of(j, "residual") == 1.5e-9 && num_of(j, "solve_ms") == 2.718 && strcmp(str_of(j, "factor"), "reused") == 0 &&
	      cJSON_GetArraySize(cJSON_GetObjectItemCaseSensitive(j, "handles")) == 2, "r=%d %s", r, b.data);
	cJSON_Delete(j);
	s.converged = -1;
	s.factor = NULL;
	s.answer_count = 0;
	s.handles.count = 0;
	r = mmsg_build_solved(&b, &s);
	j = cJSON_Parse(b.data);
	CHECK("msg.build.solved_optional_omitted", r == 0 && j && !cJSON_GetObjectItemCaseSensitive(j, "converged") &&
	      !cJSON_GetObjectItemCaseSensitive(j, "residual") && !cJSON_GetObjectItemCaseSensitive(j, "factor") &&
	      cJSON_GetArraySize(cJSON_GetObjectItemCaseSensitive(j, "answers")) == 0, "r=%d %s", r, b.data);
	cJSON_Delete(j);

	r = mmsg_build_join(&b, "c4", "bob \"the\" builder");
	j = cJSON_Parse(b.data);
	const cJSON *c = cJSON_GetObjectItemCaseSensitive(j, "client");
	CHECK("msg.build.join", r == 0 && strcmp(str_of(j, "type"), "join") == 0 && strcmp(str_of(c, "id"), "c4") == 0 &&
	      strcmp(str_of(c, "name"), "bob \"the\" builder") == 0, "%s", b.data);
	cJSON_Delete(j);
	r = mmsg_build_leave(&b, "c4");
	CHECK("msg.build.leave", r == 0 && strcmp(b.data, "{\"type\":\"leave\",\"client\":\"c4\"}") == 0, "%s", b.data);

	r = mmsg_build_ws_error(&b, 99, "invalid_handles", "handles[0]: vertex 5 is \"bad\"\n");
	j = cJSON_Parse(b.data);
	const cJSON *er = cJSON_GetObjectItemCaseSensitive(j, "error");
	CHECK("msg.build.ws_error", r == 0 && strcmp(str_of(j, "type"), "error") == 0 && num_of(j, "seq") == 99 &&
	      strcmp(str_of(er, "code"), "invalid_handles") == 0 &&
	      strcmp(str_of(er, "message"), "handles[0]: vertex 5 is \"bad\"\n") == 0, "%s", b.data);
	cJSON_Delete(j);
	r = mmsg_build_http_error(&b, "not_found", "no model \"m9\"");
	CHECK("msg.build.http_error", r == 0 &&
	      strcmp(b.data, "{\"error\":{\"code\":\"not_found\",\"message\":\"no model \\\"m9\\\"\"}}") == 0, "%s", b.data);
	CHECK("msg.build.bad_args", mmsg_build_welcome(&b, NULL) == -1 && mmsg_build_solved(NULL, &s) == -1 &&
	      (s.weights = NULL, mmsg_build_solved(&b, &s) == -1), "accepted");
	mmsg_buf_free(&b);
}

int main(void)
{
	test_handles();
	test_client_messages();
	test_escaping();
	test_numbers();
	test_numbers_vs_reference();
	test_builders();
	return CHECK_DONE();
}
