/*
 * test_proto_req.c - proto/mreq: the HTTP JSON bodies (model upload,
 * session creation, handle replacement). Every error class with its code,
 * status and exact message (the messages the endpoints gave before the
 * decoders moved to proto/, which clients may show to users), the order in
 * which faults are reported, the caps, and the decoded values bit for bit.
 */
#include "check.h"
#include "mreq.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

static const mreq_model_limits big = {1000, 1000, 8};

static void model_err(const char *name, const char *body, const mreq_model_limits *lim,
                      const char *code, int status, const char *message)
{
	mreq_model m;
	mreq_error e;
	memset(&e, 0, sizeof e);
	memset(&m, 0x55, sizeof m); /* must come back zeroed */
	int r = mreq_parse_model(body, body ? strlen(body) : 0, lim ? lim : &big, &m, &e);
	mreq_model empty;
	memset(&empty, 0, sizeof empty);
	CHECK(name, r == -1 && e.code && !strcmp(e.code, code) && e.status == status &&
	      !strcmp(e.message, message) && !memcmp(&m, &empty, sizeof m),
	      "r=%d code=%s status=%d message='%s'", r, e.code ? e.code : "(null)", e.status, e.message);
}

#define TRI "\"reference\":{\"positions\":[0,0,0, 1,0,0, 0,1,0],\"triangles\":[0,1,2]}"

static void test_model(void)
{
	/* one valid upload, values bit for bit (including -0 and a subnormal) */
	const char *ok = "{\"name\":\"tri\",\"reference\":{\"positions\":[0,-0,5e-324, 1,0.1,0, "
	                 "0,1,1e300],\"triangles\":[0,1,2, 2,1,0]},\"examples\":[{\"positions\":"
	                 "[0,0,0, 2,0,0, 0,2,0]},{\"positions\":[0,0,1, 1,0,1, 0,1,1]}],\"extra\":7}";
	mreq_model m;
	mreq_error e;
	int r = mreq_parse_model(ok, strlen(ok), &big, &m, &e);
	double want[9] = {0, -0.0, 5e-324, 1, 0.1, 0, 0, 1, 1e300};
	CHECK("req_model_ok", r == 0 && m.name && !strcmp(m.name, "tri") && m.vertex_count == 3 &&
	      m.triangle_count == 2 && m.example_count == 2 && m.triangles[3] == 2 &&
	      m.triangles[5] == 0 && !memcmp(m.positions, want, sizeof want) &&
	      m.examples[0][3] == 2 && m.examples[1][8] == 1,
	      "r=%d %s", r, r ? e.message : "");
	mreq_model_free(&m);
	CHECK("req_model_free_zeroes", m.positions == NULL && m.examples == NULL && m.name == NULL, "not zeroed");
	mreq_model_free(NULL);

	/* no name, no examples; bytes after the JSON value are ignored (as
	 * cJSON_ParseWithLength always did); the body need not be NUL-terminated */
	char buf[128];
	int n = snprintf(buf, sizeof buf, "{" TRI "}  trailing");
	buf[n] = 'X';
	r = mreq_parse_model(buf, (size_t)n, &big, &m, &e);
	CHECK("req_model_minimal", r == 0 && m.name == NULL && m.example_count == 0 &&
	      m.examples == NULL && m.vertex_count == 3 && m.triangle_count == 1,
	      "r=%d %s", r, r ? e.message : "");
	mreq_model_free(&m);
	r = mreq_parse_model("{" TRI ",\"examples\":[]}", strlen("{" TRI ",\"examples\":[]}"), &big, &m, &e);
	CHECK("req_model_empty_examples", r == 0 && m.example_count == 0 && m.examples == NULL, "r=%d", r);
	mreq_model_free(&m);

	model_err("req_model_not_json", "{\"reference\":", NULL, "invalid_json", 400,
	          "the body is not valid JSON");
	model_err("req_model_empty_body", NULL, NULL, "invalid_json", 400, "the body is not valid JSON");
	model_err("req_model_nan_literal", "{\"reference\":{\"positions\":[NaN]}}", NULL, "invalid_json",
	          400, "the body is not valid JSON");
	model_err("req_model_not_object", "[1,2]", NULL, "bad_request", 400,
	          "the body must be a JSON object");
	model_err("req_model_name_type", "{\"name\":5," TRI "}", NULL, "bad_request", 400,
	          "\"name\" must be a string");
	model_err("req_model_no_reference", "{\"name\":\"x\"}", NULL, "bad_request", 400,
	          "\"reference\" must be an object with \"positions\" and \"triangles\"");
	model_err("req_model_examples_type", "{" TRI ",\"examples\":{}}", NULL, "bad_request", 400,
	          "\"examples\" must be an array");
	model_err("req_model_examples_null", "{" TRI ",\"examples\":null}", NULL, "bad_request", 400,
	          "\"examples\" must be an array");
	/* the order: the name is checked before the reference */
	model_err("req_model_first_fault_reported", "{\"name\":[],\"reference\":1}", NULL, "bad_request",
	          400, "\"name\" must be a string");

	model_err("req_model_positions_type", "{\"reference\":{\"positions\":\"x\",\"triangles\":[0,1,2]}}",
	          NULL, "bad_request", 400, "reference.positions must be an array of numbers");
	model_err("req_model_positions_count", "{\"reference\":{\"positions\":[0,0,0,1],\"triangles\":[0,1,2]}}",
	          NULL, "bad_request", 400,
	          "reference.positions must hold a positive multiple of 3 numbers (has 4)");
	model_err("req_model_positions_empty", "{\"reference\":{\"positions\":[],\"triangles\":[0,1,2]}}",
	          NULL, "bad_request", 400,
	          "reference.positions must hold a positive multiple of 3 numbers (has 0)");
	model_err("req_model_positions_entry", "{\"reference\":{\"positions\":[0,0,0,1,\"a\",0],\"triangles\":[0,1,2]}}",
	          NULL, "bad_request", 400, "reference.positions[4] is not a number");
	model_err("req_model_positions_infinite", "{\"reference\":{\"positions\":[0,0,0,1,0,-1e999],\"triangles\":[0,1,2]}}",
	          NULL, "invalid_mesh", 422, "reference.positions[5] is not finite");
	mreq_model_limits two = {2, 1000, 8};
	model_err("req_model_vertex_cap", "{" TRI "}", &two, "limit_exceeded", 422,
	          "reference.positions: 3 vertices is over the cap of 2");
	two.max_vertices = 3;
	r = mreq_parse_model("{" TRI "}", strlen("{" TRI "}"), &two, &m, &e);
	CHECK("req_model_vertex_cap_inclusive", r == 0, "r=%d %s", r, e.message);
	mreq_model_free(&m);

	model_err("req_model_triangles_missing", "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0]}}",
	          NULL, "bad_request", 400, "reference.triangles must hold a positive multiple of 3 integers");
	model_err("req_model_triangles_count", "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[0,1]}}",
	          NULL, "bad_request", 400, "reference.triangles must hold a positive multiple of 3 integers");
	mreq_model_limits onet = {1000, 1, 8};
	model_err("req_model_triangle_cap",
	          "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[0,1,2,2,1,0]}}", &onet,
	          "limit_exceeded", 422, "2 triangles is over the cap of 1");
	model_err("req_model_triangle_fraction",
	          "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[0,1.5,2]}}", NULL,
	          "bad_request", 400, "reference.triangles[1] is not a non-negative integer");
	model_err("req_model_triangle_negative",
	          "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[0,1,2,0,-1,2]}}", NULL,
	          "bad_request", 400, "reference.triangles[4] is not a non-negative integer");
	model_err("req_model_triangle_string",
	          "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[\"0\",1,2]}}", NULL,
	          "bad_request", 400, "reference.triangles[0] is not a non-negative integer");
	model_err("req_model_triangle_range",
	          "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[0,1,2,0,1,3]}}", NULL,
	          "invalid_mesh", 422, "triangle 1: vertex 3 is out of range (3 vertices)");
	model_err("req_model_triangle_infinite",
	          "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[0,1,1e999]}}", NULL,
	          "invalid_mesh", 422, "triangle 0: vertex inf is out of range (3 vertices)");
	/* a huge index is printed in full ("%.0f"): 309 digits fit the message */
	{
		mreq_error e2;
		const char *b = "{\"reference\":{\"positions\":[0,0,0,1,0,0,0,1,0],\"triangles\":[0,1,1e308]}}";
		r = mreq_parse_model(b, strlen(b), &big, &m, &e2);
		CHECK("req_model_triangle_huge_message_whole", r == -1 && strlen(e2.message) > 330 &&
		      strstr(e2.message, " is out of range (3 vertices)"), "'%s'", e2.message);
	}

	mreq_model_limits onex = {1000, 1000, 1};
	model_err("req_model_example_cap", "{" TRI ",\"examples\":[{},{}]}", &onex, "limit_exceeded", 422,
	          "2 examples is over the cap of 1");
	model_err("req_model_example_type", "{" TRI ",\"examples\":[{\"positions\":[0,0,0,1,0,0,0,1,0]},3]}",
	          NULL, "bad_request", 400, "examples[1] must be an object");
	model_err("req_model_example_positions", "{" TRI ",\"examples\":[{\"positions\":[0,0,0,1,0,0,0,1,0]},{}]}",
	          NULL, "bad_request", 400, "examples[1].positions must be an array of numbers");
	model_err("req_model_example_infinite", "{" TRI ",\"examples\":[{\"positions\":[0,0,0,1,0,0,0,1e400,0]}]}",
	          NULL, "invalid_mesh", 422, "examples[0].positions[7] is not finite");
	model_err("req_model_example_mismatch", "{" TRI ",\"examples\":[{\"positions\":[0,0,0,1,0,0,0,1,0]},"
	          "{\"positions\":[0,0,0,1,0,0]}]}", NULL, "mismatch", 422,
	          "example 1 has 2 vertices, the reference 3");
	two.max_vertices = 2;
	two.max_triangles = 1000;
	/* the reference is checked against the cap first */
	model_err("req_model_example_vertex_cap", "{\"reference\":{\"positions\":[0,0,0,1,0,0],\"triangles\":[0,1,1]},"
	          "\"examples\":[{\"positions\":[0,0,0,1,0,0,0,1,0]}]}", &two, "limit_exceeded", 422,
	          "examples[0].positions: 3 vertices is over the cap of 2");
}

static void session_err(const char *name, const char *body, const char *message)
{
	mreq_session s;
	mreq_error e;
	memset(&e, 0, sizeof e);
	int r = mreq_parse_session(body, body ? strlen(body) : 0, &s, &e);
	int bad_json = !strcmp(message, "the body is not valid JSON");
	CHECK(name, r == -1 && e.code && !strcmp(e.code, bad_json ? "invalid_json" : "bad_request") &&
	      e.status == 400 && !strcmp(e.message, message) && s.model == NULL,
	      "r=%d code=%s status=%d message='%s'", r, e.code ? e.code : "(null)", e.status, e.message);
}

static void test_session(void)
{
	mreq_session s;
	mreq_error e;
	const char *b = "{\"model\":\"m0123456789abcdef\",\"mode\":\"linear\",\"soft_weight\":0.1}";
	int r = mreq_parse_session(b, strlen(b), &s, &e);
	CHECK("req_session_ok", r == 0 && !strcmp(s.model, "m0123456789abcdef") && s.mode == MREQ_MODE_LINEAR &&
	      s.soft_weight == 0.1, "r=%d %s", r, r ? e.message : "");
	mreq_session_free(&s);
	CHECK("req_session_free_zeroes", s.model == NULL, "not zeroed");
	b = "{\"model\":\"anything goes\"}";
	r = mreq_parse_session(b, strlen(b), &s, &e);
	CHECK("req_session_defaults", r == 0 && !strcmp(s.model, "anything goes") &&
	      s.mode == MREQ_MODE_NONLINEAR && s.soft_weight == 0, "r=%d", r);
	mreq_session_free(&s);
	b = "{\"model\":\"m\",\"mode\":\"nonlinear\",\"soft_weight\":-0}";
	r = mreq_parse_session(b, strlen(b), &s, &e);
	CHECK("req_session_negative_zero_weight", r == 0 && s.mode == MREQ_MODE_NONLINEAR && s.soft_weight == 0,
	      "r=%d", r);
	mreq_session_free(&s);

	session_err("req_session_not_json", "{\"model\"", "the body is not valid JSON");
	session_err("req_session_empty_body", NULL, "the body is not valid JSON");
	session_err("req_session_not_object", "\"m1\"", "\"model\" (a model id string) is required");
	session_err("req_session_no_model", "{\"mode\":\"linear\"}", "\"model\" (a model id string) is required");
	session_err("req_session_model_type", "{\"model\":1}", "\"model\" (a model id string) is required");
	session_err("req_session_mode", "{\"model\":\"m\",\"mode\":\"sideways\"}",
	            "\"mode\" must be \"nonlinear\" or \"linear\"");
	session_err("req_session_mode_type", "{\"model\":\"m\",\"mode\":1}",
	            "\"mode\" must be \"nonlinear\" or \"linear\"");
	session_err("req_session_mode_case", "{\"model\":\"m\",\"mode\":\"Linear\"}",
	            "\"mode\" must be \"nonlinear\" or \"linear\"");
	session_err("req_session_weight_negative", "{\"model\":\"m\",\"soft_weight\":-1}",
	            "\"soft_weight\" must be a finite number >= 0");
	session_err("req_session_weight_infinite", "{\"model\":\"m\",\"soft_weight\":1e999}",
	            "\"soft_weight\" must be a finite number >= 0");
	session_err("req_session_weight_type", "{\"model\":\"m\",\"soft_weight\":\"1\"}",
	            "\"soft_weight\" must be a finite number >= 0");
	/* mode is checked before soft_weight */
	session_err("req_session_first_fault_reported", "{\"model\":\"m\",\"soft_weight\":-1,\"mode\":0}",
	            "\"mode\" must be \"nonlinear\" or \"linear\"");
}

static void handles_err(const char *name, const char *body, const mmsg_limits *lim, const char *code,
                        int status, const char *message)
{
	mreq_handles_body h;
	mreq_error e;
	memset(&e, 0, sizeof e);
	int r = mreq_parse_handles_body(body, body ? strlen(body) : 0, lim, &h, &e);
	CHECK(name, r == -1 && e.code && !strcmp(e.code, code) && e.status == status &&
	      (!message || !strcmp(e.message, message)) && h.handles.count == 0 &&
	      h.handles.vertices == NULL && h.seq == 0,
	      "r=%d code=%s status=%d message='%s'", r, e.code ? e.code : "(null)", e.status, e.message);
}

static void test_handles(void)
{
	mreq_handles_body h;
	mreq_error e;
	mmsg_limits lim = {4, 10};
	const char *b = "{\"seq\":4294967295,\"handles\":[{\"vertex\":9,\"position\":[0.1,-0,1e-310]},"
	                "{\"vertex\":0,\"position\":[1,2,3],\"owner\":\"x\"}]}";
	int r = mreq_parse_handles_body(b, strlen(b), &lim, &h, &e);
	double p0[3] = {0.1, -0.0, 1e-310};
	CHECK("req_handles_ok", r == 0 && h.seq == 4294967295u && h.handles.count == 2 &&
	      h.handles.vertices[0] == 9 && h.handles.vertices[1] == 0 &&
	      !memcmp(h.handles.positions, p0, sizeof p0) && h.handles.positions[5] == 3,
	      "r=%d %s", r, r ? e.message : "");
	mreq_handles_body_free(&h);
	CHECK("req_handles_free_zeroes", h.handles.vertices == NULL && h.handles.count == 0, "not zeroed");
	b = "{\"handles\":[]}";
	r = mreq_parse_handles_body(b, strlen(b), &lim, &h, &e);
	CHECK("req_handles_empty_list_and_no_seq", r == 0 && h.seq == 0 && h.handles.count == 0, "r=%d", r);
	mreq_handles_body_free(&h);
	b = "{\"handles\":[{\"vertex\":3000000000,\"position\":[0,0,0]}]}";
	r = mreq_parse_handles_body(b, strlen(b), NULL, &h, &e);
	CHECK("req_handles_no_limits", r == 0 && h.handles.count == 1 && h.handles.vertices[0] == 3000000000u,
	      "r=%d", r);
	mreq_handles_body_free(&h);

	handles_err("req_handles_not_json", "{\"handles\":[", &lim, "invalid_json", 400,
	            "the body is not valid JSON");
	handles_err("req_handles_empty_body", NULL, &lim, "invalid_json", 400, "the body is not valid JSON");
	handles_err("req_handles_not_object", "[]", &lim, "bad_request", 400, "the body needs \"handles\": [...]");
	handles_err("req_handles_missing", "{\"seq\":1}", &lim, "bad_request", 400,
	            "the body needs \"handles\": [...]");
	handles_err("req_handles_seq_negative", "{\"seq\":-1,\"handles\":[]}", &lim, "bad_request", 400,
	            "\"seq\" must be an integer 0..4294967295");
	handles_err("req_handles_seq_fraction", "{\"seq\":1.5,\"handles\":[]}", &lim, "bad_request", 400,
	            "\"seq\" must be an integer 0..4294967295");
	handles_err("req_handles_seq_large", "{\"seq\":4294967296,\"handles\":[]}", &lim, "bad_request", 400,
	            "\"seq\" must be an integer 0..4294967295");
	handles_err("req_handles_seq_string", "{\"seq\":\"1\",\"handles\":[]}", &lim, "bad_request", 400,
	            "\"seq\" must be an integer 0..4294967295");
	/* null "handles" is present, so it reaches the list rules */
	handles_err("req_handles_null", "{\"handles\":null}", &lim, "bad_request", 400, NULL);
	handles_err("req_handles_vertex_range", "{\"handles\":[{\"vertex\":10,\"position\":[0,0,0]}]}", &lim,
	            "invalid_handles", 422, "handles[0]: vertex 10 is out of range (model has 10 vertices)");
	handles_err("req_handles_position_short", "{\"handles\":[{\"vertex\":1,\"position\":[0,0]}]}", &lim,
	            "bad_request", 400, NULL);
	handles_err("req_handles_duplicate", "{\"handles\":[{\"vertex\":1,\"position\":[0,0,0]},"
	            "{\"vertex\":1,\"position\":[0,0,0]}]}", &lim, "invalid_handles", 422, NULL);
	handles_err("req_handles_cap", "{\"handles\":[{\"vertex\":1,\"position\":[0,0,0]},{\"vertex\":2,\"position\":[0,0,0]},"
	            "{\"vertex\":3,\"position\":[0,0,0]},{\"vertex\":4,\"position\":[0,0,0]},{\"vertex\":5,\"position\":[0,0,0]}]}",
	            &lim, "limit_exceeded", 422, NULL);
	/* the mmsg message comes through unchanged */
	{
		cJSON *j = cJSON_Parse("[{\"vertex\":1,\"position\":[0,1e999,0]}]");
		mmsg_handles mh;
		mmsg_error me;
		mmsg_parse_handles(j, &lim, &mh, &me);
		cJSON_Delete(j);
		const char *bb = "{\"handles\":[{\"vertex\":1,\"position\":[0,1e999,0]}]}";
		r = mreq_parse_handles_body(bb, strlen(bb), &lim, &h, &e);
		CHECK("req_handles_mmsg_error_verbatim", r == -1 && !strcmp(e.code, me.code) && e.status == me.status &&
		      !strcmp(e.message, me.message), "'%s' vs '%s'", e.message, me.message);
	}
}

int main(void)
{
	test_model();
	test_session();
	test_handles();
	return CHECK_DONE();
}
