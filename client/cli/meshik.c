/*
 * meshik.c - the command-line client of meshikd, on the client library.
 *
 *   meshik [--url URL] [--timeout MS] [--api-key KEY] [--ca-file CA.pem] [--insecure]
 *          COMMAND [options]
 *     upload --name N --reference R.obj [--example E.obj ...]   prints the model id
 *     models                                                    one line per model
 *     delete-model --model ID
 *     session --model ID [--mode linear|nonlinear]              prints the id and tokens
 *     delete-session --session ID --token T                     (the owner token)
 *     pose --session ID --token T --handles H.json [--out OUT.obj]
 *     stream --session ID --token T --vertex V --from x,y,z --to x,y,z
 *            [--frames N] [--hz H]
 *     watch --session ID --token T [--count N]                  prints solved events
 *
 * `session` prints "ID OWNER_TOKEN" on its first line (so `read -r ID TOK`
 * gets the owner's), then one "ROLE TOKEN" line for each of owner, editor
 * and viewer: hand the editor token to people who pose with you, the
 * viewer token to people who only watch. `watch` says on stderr which role
 * its token has and which replica serves it.
 * The API key (meshikd --api-key-file; needed by upload and delete-model)
 * comes from --api-key or, better (a command line is visible to other
 * users), the environment variable MESHIK_API_KEY; --api-key wins.
 * An https:// URL is checked against the system's CAs, or only those of
 * --ca-file; --insecure skips the check (testing only). A refused
 * certificate is one line naming the reason, exit status 1. https_proxy is
 * honoured (libcurl's rules, no_proxy too).
 *
 * Errors: one line on stderr "meshik: ...", exit status 1; 2 for usage
 * errors; 3 when the token's role may not do it (forbidden: a viewer token
 * posing, an editor token deleting the session); 4 for a missing or wrong
 * token or API key (unauthorized). --help prints the usage on stdout.
 * Each command is a thin wrapper over one or two library calls, so the
 * tests of the CLI also exercise the library.
 */
#include "meshik_client.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static const char *url = "http://127.0.0.1:8080";
static int timeout_ms = 10000;
static const char *api_key = NULL;
static const char *ca_file = NULL;
static int insecure = 0;

static void usage(void)
{
	fprintf(stdout,
	        "usage: meshik [--url URL] [--timeout MS] [--api-key KEY] [--ca-file CA.pem] [--insecure]\n"
	        "              COMMAND [options]\n"
	        "  upload --name N --reference R.obj [--example E.obj ...]\n"
	        "  models\n"
	        "  delete-model --model ID\n"
	        "  session --model ID [--mode linear|nonlinear]   (prints ID OWNER_TOKEN, then ROLE TOKEN lines)\n"
	        "  delete-session --session ID --token OWNER_TOKEN\n"
	        "  pose --session ID --token T --handles H.json [--out OUT.obj]\n"
	        "  stream --session ID --token T --vertex V --from x,y,z --to x,y,z [--frames N] [--hz H]\n"
	        "  watch --session ID --token T [--count N]\n"
	        "The API key (meshikd --api-key-file) may come from the environment: MESHIK_API_KEY.\n"
	        "https URLs: the certificate is checked against the system's CAs, or those of --ca-file;\n"
	        "--insecure skips the check (testing only). https_proxy is honoured.\n"
	        "Exit status: 0 ok, 1 error, 2 usage, 3 forbidden (the token's role may not), 4 unauthorized.\n");
	exit(0);
}

/* A usage error: one line on stderr, exit status 2. */
static int die_usage(const char *what)
{
	fprintf(stderr, "meshik: %s (meshik --help shows the usage)\n", what);
	exit(2);
}

static int fail(const mkc_error *e)
{
	if (e->http_status)
		fprintf(stderr, "meshik: %s (HTTP %d %s)\n", e->message, e->http_status, e->server_code);
	else
		fprintf(stderr, "meshik: %s (%s)\n", e->message, mkc_status_name(e->code));
	return e->code == MKC_EFORBIDDEN ? 3 : e->code == MKC_EUNAUTHORIZED ? 4 : 1;
}

static mkc_client *connect_client(mkc_error *e)
{
	mkc_client *c = mkc_client_new(url, NULL, e);
	if (c)
		mkc_client_set_timeout(c, timeout_ms);
	if (c && (mkc_client_set_tls(c, ca_file, insecure, e) || (api_key && mkc_client_set_api_key(c, api_key, e)))) {
		mkc_client_free(c);
		return NULL;
	}
	return c;
}

/* Option lookup: argv holds "--key value" pairs after the command. */
static const char *opt(int argc, char **argv, const char *key)
{
	for (int i = 0; i + 1 < argc; i++)
		if (!strcmp(argv[i], key))
			return argv[i + 1];
	return NULL;
}

static const char *need(int argc, char **argv, const char *key)
{
	const char *v = opt(argc, argv, key);
	if (!v) {
		char m[64];
		snprintf(m, sizeof m, "missing %s", key);
		die_usage(m);
	}
	return v;
}

static void check_known(int argc, char **argv, const char *const *keys)
{
	for (int i = 0; i < argc; i++) {
		int ok = 0;
		for (const char *const *k = keys; *k; k++)
			if (!strcmp(argv[i], *k))
				ok = 1;
		if (!ok) {
			char m[160];
			snprintf(m, sizeof m, "unknown option %.100s", argv[i]);
			die_usage(m);
		}
		if (i + 1 >= argc) {
			char m[160];
			snprintf(m, sizeof m, "%.100s needs a value", argv[i]);
			die_usage(m);
		}
		i++;
		/* --example takes one or more values */
		if (!strcmp(argv[i - 1], "--example"))
			while (i + 1 < argc && strncmp(argv[i + 1], "--", 2))
				i++;
	}
}

static int parse_vec3(const char *s, float out[3])
{
	char *end;
	for (int k = 0; k < 3; k++) {
		errno = 0;
		double v = strtod(s, &end);
		if (end == s || errno || !isfinite(v))
			return -1;
		out[k] = (float)v;
		s = end;
		if (k < 2) {
			if (*s != ',')
				return -1;
			s++;
		}
	}
	return *s ? -1 : 0;
}

static long parse_long(const char *s, long lo, long hi, const char *what)
{
	char *end;
	errno = 0;
	long v = strtol(s, &end, 10);
	if (end == s || *end || errno || v < lo || v > hi) {
		fprintf(stderr, "meshik: %s must be an integer in %ld..%ld, not %s\n", what, lo, hi, s);
		exit(2);
	}
	return v;
}

static int join(mkc_client *c, int argc, char **argv, mkc_session *s, mkc_error *e)
{
	return mkc_session_join(c, need(argc, argv, "--session"), need(argc, argv, "--token"), s, e);
}

static int cmd_upload(int argc, char **argv)
{
	static const char *const keys[] = { "--name", "--reference", "--example", NULL };
	check_known(argc, argv, keys);
	const char *ref = need(argc, argv, "--reference");
	const char **ex = calloc((size_t)argc + 1, sizeof *ex);
	uint32_t n = 0;
	for (int i = 0; i < argc; i++)
		if (!strcmp(argv[i], "--example"))
			while (i + 1 < argc && strncmp(argv[i + 1], "--", 2))
				ex[n++] = argv[++i];
	mkc_error e;
	mkc_model_info m;
	mkc_client *c = connect_client(&e);
	int rc = c ? mkc_model_upload_files(c, opt(argc, argv, "--name"), ref, ex, n, &m, &e) : e.code;
	mkc_client_free(c);
	free(ex);
	if (rc)
		return fail(&e);
	printf("%s\n", m.id);
	fprintf(stderr, "meshik: model %s \"%s\": %u vertices, %u triangles, %u examples, preprocessed in %.1f ms\n",
	        m.id, m.name, m.vertex_count, m.triangle_count, m.example_count, m.preprocess_ms);
	return 0;
}

static int cmd_models(int argc, char **argv)
{
	static const char *const keys[] = { NULL };
	check_known(argc, argv, keys);
	mkc_error e;
	size_t n = 0;
	mkc_client *c = connect_client(&e);
	int rc = c ? mkc_model_list(c, NULL, 0, &n, &e) : e.code;
	mkc_model_info *m = rc ? NULL : calloc(n + 1, sizeof *m);
	if (!rc)
		rc = mkc_model_list(c, m, n, &n, &e);
	mkc_client_free(c);
	if (rc) {
		free(m);
		return fail(&e);
	}
	for (size_t i = 0; i < n; i++)
		printf("%s\t%s\t%u vertices\t%u triangles\t%u examples\n", m[i].id, m[i].name,
		       m[i].vertex_count, m[i].triangle_count, m[i].example_count);
	free(m);
	return 0;
}

static int cmd_session(int argc, char **argv)
{
	static const char *const keys[] = { "--model", "--mode", NULL };
	check_known(argc, argv, keys);
	const char *mode = opt(argc, argv, "--mode");
	if (mode && strcmp(mode, "linear") && strcmp(mode, "nonlinear"))
		return die_usage("--mode is linear or nonlinear");
	mkc_error e;
	mkc_session s;
	mkc_client *c = connect_client(&e);
	int rc = c ? mkc_session_create(c, need(argc, argv, "--model"),
	                                mode && !strcmp(mode, "linear") ? MKC_MODE_LINEAR : MKC_MODE_NONLINEAR, &s, &e)
	           : e.code;
	mkc_client_free(c);
	if (rc)
		return fail(&e);
	printf("%s %s\n", s.id, s.token);
	static const mkc_role roles[] = { MKC_ROLE_OWNER, MKC_ROLE_EDITOR, MKC_ROLE_VIEWER };
	for (int k = 0; k < 3; k++)
		if (mkc_session_token(&s, roles[k])[0])
			printf("%s %s\n", mkc_role_name(roles[k]), mkc_session_token(&s, roles[k]));
	return 0;
}

static int cmd_delete_session(int argc, char **argv)
{
	static const char *const keys[] = { "--session", "--token", NULL };
	check_known(argc, argv, keys);
	mkc_error e;
	mkc_session s;
	memset(&s, 0, sizeof s);
	snprintf(s.id, sizeof s.id, "%s", need(argc, argv, "--session"));
	snprintf(s.token, sizeof s.token, "%s", need(argc, argv, "--token"));
	mkc_client *c = connect_client(&e);
	int rc = c ? mkc_session_delete(c, &s, &e) : e.code;
	mkc_client_free(c);
	if (rc)
		return fail(&e);
	fprintf(stderr, "meshik: session %s deleted\n", s.id);
	return 0;
}

static int cmd_delete_model(int argc, char **argv)
{
	static const char *const keys[] = { "--model", NULL };
	check_known(argc, argv, keys);
	mkc_error e;
	const char *id = need(argc, argv, "--model");
	mkc_client *c = connect_client(&e);
	int rc = c ? mkc_model_delete(c, id, &e) : e.code;
	mkc_client_free(c);
	if (rc)
		return fail(&e);
	fprintf(stderr, "meshik: model %s deleted\n", id);
	return 0;
}

/* Reads {"handles":[{"vertex":I,"position":[X,Y,Z]},...]}. */
static int read_handles(const char *path, mkc_handle **out, size_t *count)
{
	FILE *f = fopen(path, "rb");
	if (!f) {
		fprintf(stderr, "meshik: cannot open %s: %s\n", path, strerror(errno));
		return -1;
	}
	size_t cap = 1 << 16, n = 0;
	char *buf = malloc(cap);
	for (size_t r; buf && (r = fread(buf + n, 1, cap - n, f)) > 0;) {
		n += r;
		if (n == cap) {
			char *nb = realloc(buf, cap *= 2);
			if (!nb) {
				free(buf);
				buf = NULL;
			}
			buf = nb;
		}
	}
	fclose(f);
	cJSON *j = buf ? cJSON_ParseWithLength(buf, n) : NULL;
	free(buf);
	const cJSON *a = cJSON_GetObjectItemCaseSensitive(j, "handles"), *h;
	if (!cJSON_IsArray(a)) {
		fprintf(stderr, "meshik: %s: expected {\"handles\":[{\"vertex\":I,\"position\":[X,Y,Z]},...]}\n", path);
		cJSON_Delete(j);
		return -1;
	}
	*out = calloc((size_t)cJSON_GetArraySize(a) + 1, sizeof **out);
	*count = 0;
	cJSON_ArrayForEach(h, a) {
		const cJSON *v = cJSON_GetObjectItemCaseSensitive(h, "vertex");
		const cJSON *p = cJSON_GetObjectItemCaseSensitive(h, "position");
		if (!cJSON_IsNumber(v) || v->valuedouble < 0 || v->valuedouble > 4294967295.0 ||
		    v->valuedouble != floor(v->valuedouble) || !cJSON_IsArray(p) || cJSON_GetArraySize(p) != 3) {
			fprintf(stderr, "meshik: %s: handles[%zu] needs an integer vertex and a 3-number position\n", path, *count);
			cJSON_Delete(j);
			free(*out);
			return -1;
		}
		mkc_handle *o = &(*out)[(*count)++];
		o->vertex = (uint32_t)v->valuedouble;
		for (int k = 0; k < 3; k++) {
			const cJSON *x = cJSON_GetArrayItem(p, k);
			o->position[k] = cJSON_IsNumber(x) ? (float)x->valuedouble : NAN;
		}
	}
	cJSON_Delete(j);
	return 0;
}

static int cmd_pose(int argc, char **argv)
{
	static const char *const keys[] = { "--session", "--token", "--handles", "--out", NULL };
	check_known(argc, argv, keys);
	mkc_handle *h = NULL;
	size_t nh = 0;
	if (read_handles(need(argc, argv, "--handles"), &h, &nh))
		return 1;
	const char *outp = opt(argc, argv, "--out");
	mkc_error e;
	mkc_session s;
	mkc_pose_info info;
	float *pos = NULL;
	uint32_t *tri = NULL;
	mkc_client *c = connect_client(&e);
	int rc = c ? join(c, argc, argv, &s, &e) : e.code;
	if (!rc) {
		pos = malloc(12 * (size_t)s.vertex_count);
		tri = malloc(12 * (size_t)s.triangle_count + 12);
		rc = (pos && tri) ? mkc_session_pose(c, &s, h, nh, pos, s.vertex_count, &info, &e) : MKC_ENOMEM;
	}
	if (!rc && outp)
		rc = mkc_model_mesh(c, s.model, NULL, 0, tri, s.triangle_count, &e);
	mkc_client_free(c);
	free(h);
	if (rc) {
		free(pos);
		free(tri);
		return rc == MKC_ENOMEM && !e.message[0] ? 1 : fail(&e);
	}
	printf("pose %llu iterations %d solve_ms %.3f weights", (unsigned long long)info.pose, info.iterations, info.solve_ms);
	for (uint32_t k = 0; k < info.weight_count && k < MKC_MAX_WEIGHTS; k++)
		printf(" %.6g", info.weights[k]);
	printf("\n");
	if (outp) {
		FILE *f = fopen(outp, "w");
		if (!f) {
			fprintf(stderr, "meshik: cannot write %s: %s\n", outp, strerror(errno));
			free(pos);
			free(tri);
			return 1;
		}
		fprintf(f, "# meshik pose %llu of session %s\n", (unsigned long long)info.pose, s.id);
		for (uint32_t i = 0; i < s.vertex_count; i++)
			fprintf(f, "v %.9g %.9g %.9g\n", (double)pos[3 * i], (double)pos[3 * i + 1], (double)pos[3 * i + 2]);
		for (uint32_t t = 0; t < s.triangle_count; t++)
			fprintf(f, "f %u %u %u\n", tri[3 * t] + 1, tri[3 * t + 1] + 1, tri[3 * t + 2] + 1);
		if (fclose(f)) {
			fprintf(stderr, "meshik: error writing %s\n", outp);
			free(pos);
			free(tri);
			return 1;
		}
	}
	free(pos);
	free(tri);
	return 0;
}

static void sleep_until(struct timespec *t)
{
	while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, t, NULL) == EINTR) {
	}
}

static void state_note(void *user, mkc_stream_state st, const mkc_error *why)
{
	(void)user;
	static const char *names[] = { "connecting", "open", "reconnecting", "failed", "closed" };
	fprintf(stderr, "meshik: stream %s%s%s\n", names[st], why->code ? ": " : "", why->code ? why->message : "");
}

static int cmd_stream(int argc, char **argv)
{
	static const char *const keys[] = { "--session", "--token", "--vertex", "--from", "--to", "--frames", "--hz", NULL };
	check_known(argc, argv, keys);
	float from[3], to[3];
	if (parse_vec3(need(argc, argv, "--from"), from) || parse_vec3(need(argc, argv, "--to"), to))
		return die_usage("--from and --to are x,y,z");
	long vertex = parse_long(need(argc, argv, "--vertex"), 0, 4294967295L, "--vertex");
	long frames = opt(argc, argv, "--frames") ? parse_long(opt(argc, argv, "--frames"), 1, 100000000, "--frames") : 60;
	long hz = opt(argc, argv, "--hz") ? parse_long(opt(argc, argv, "--hz"), 1, 10000, "--hz") : 60;
	mkc_error e;
	mkc_session s;
	mkc_client *c = connect_client(&e);
	int rc = c ? join(c, argc, argv, &s, &e) : e.code;
	mkc_stream_options o;
	mkc_stream_options_default(&o);
	o.name = "meshik-cli";
	o.on_state = state_note;
	mkc_stream *st = rc ? NULL : mkc_stream_open(c, &s, &o, &e);
	mkc_client_free(c);
	if (!st)
		return fail(&e);
	float *pos = malloc(12 * (size_t)s.vertex_count);
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	uint32_t last = 0;
	long received = 0;
	mkc_frame_info fi = { 0 };
	for (long i = 0; i < frames && !rc; i++) {
		double a = frames > 1 ? (double)i / (double)(frames - 1) : 1.0;
		mkc_handle h = { (uint32_t)vertex, { 0 } };
		for (int k = 0; k < 3; k++)
			h.position[k] = (float)(from[k] + a * (to[k] - from[k]));
		rc = mkc_stream_update(st, &h, 1, NULL, 0, &last, &e);
		if (mkc_stream_poll(st, pos, s.vertex_count, &fi, 0) == 1)
			received++;
		t.tv_nsec += 1000000000L / hz;
		while (t.tv_nsec >= 1000000000L) {
			t.tv_sec++;
			t.tv_nsec -= 1000000000L;
		}
		sleep_until(&t);
	}
	/* Wait for the final update's answer (bounded by the timeout). */
	struct timespec t0, t1;
	clock_gettime(CLOCK_MONOTONIC, &t0);
	while (!rc && fi.seq < last) {
		int r = mkc_stream_poll(st, pos, s.vertex_count, &fi, 200);
		if (r == 1)
			received++;
		clock_gettime(CLOCK_MONOTONIC, &t1);
		if (mkc_stream_state_get(st, &e, NULL) == MKC_STREAM_FAILED)
			rc = e.code ? e.code : MKC_ESTATE;
		else if ((t1.tv_sec - t0.tv_sec) * 1000 + (t1.tv_nsec - t0.tv_nsec) / 1000000 > timeout_ms)
			rc = MKC_ETIMEOUT, snprintf(e.message, sizeof e.message, "no answer to update %u within %d ms", last, timeout_ms),
			e.http_status = 0, e.code = rc;
	}
	unsigned reconnects = 0;
	mkc_stream_state_get(st, NULL, &reconnects);
	mkc_stream_close(st);
	if (rc) {
		free(pos);
		return fail(&e);
	}
	printf("sent %ld updates, received %ld frames, last seq %u answered by pose %llu, reconnects %u\n",
	       frames, received, fi.seq, (unsigned long long)fi.pose, reconnects);
	printf("vertex %ld at %.6g %.6g %.6g\n", vertex, (double)pos[3 * vertex], (double)pos[3 * vertex + 1],
	       (double)pos[3 * vertex + 2]);
	free(pos);
	return 0;
}

struct watch_state {
	long count, seen;
};

static void watch_message(void *user, const char *json, size_t len)
{
	struct watch_state *w = user;
	if (strstr(json, "\"type\":\"solved\"") || strstr(json, "\"type\": \"solved\"")) {
		/* --count N prints exactly N, even if more arrive before the stream closes */
		if (w->count && __atomic_load_n(&w->seen, __ATOMIC_SEQ_CST) >= w->count)
			return;
		fwrite(json, 1, len, stdout);
		fputc('\n', stdout);
		fflush(stdout);
		__atomic_add_fetch(&w->seen, 1, __ATOMIC_SEQ_CST);
	}
}

static int cmd_watch(int argc, char **argv)
{
	static const char *const keys[] = { "--session", "--token", "--count", NULL };
	check_known(argc, argv, keys);
	struct watch_state w = { 0, 0 };
	w.count = opt(argc, argv, "--count") ? parse_long(opt(argc, argv, "--count"), 1, 1000000000, "--count") : 0;
	mkc_error e;
	mkc_session s;
	mkc_client *c = connect_client(&e);
	int rc = c ? join(c, argc, argv, &s, &e) : e.code;
	mkc_stream_options o;
	mkc_stream_options_default(&o);
	o.name = "meshik-watch";
	o.on_message = watch_message;
	o.on_state = state_note;
	o.user = &w;
	mkc_stream *st = rc ? NULL : mkc_stream_open(c, &s, &o, &e);
	mkc_client_free(c);
	if (!st)
		return fail(&e);
	float *pos = malloc(12 * (size_t)s.vertex_count);
	mkc_stream_info si;
	mkc_stream_info_get(st, &si);
	fprintf(stderr, "meshik: watching session %s as %s on replica %s\n", s.id, mkc_role_name(si.role),
	        si.replica[0] ? si.replica : "(unnamed)");
	while (!w.count || __atomic_load_n(&w.seen, __ATOMIC_SEQ_CST) < w.count) {
		mkc_stream_poll(st, pos, s.vertex_count, NULL, 200);
		if (mkc_stream_state_get(st, &e, NULL) == MKC_STREAM_FAILED) {
			rc = 1;
			break;
		}
	}
	mkc_stream_close(st);
	free(pos);
	return rc ? fail(&e) : 0;
}

int main(int argc, char **argv)
{
	int i = 1;
	signal(SIGPIPE, SIG_IGN);
	for (; i < argc && !strncmp(argv[i], "--", 2); i += 2) {
		if (!strcmp(argv[i], "--help")) {
			usage();
		}
		if (!strcmp(argv[i], "--insecure")) {
			insecure = 1;
			i--; /* no value */
			continue;
		}
		if (i + 1 >= argc)
			die_usage("an option needs a value");
		if (!strcmp(argv[i], "--url"))
			url = argv[i + 1];
		else if (!strcmp(argv[i], "--timeout"))
			timeout_ms = (int)parse_long(argv[i + 1], 1, 3600000, "--timeout");
		else if (!strcmp(argv[i], "--api-key"))
			api_key = argv[i + 1];
		else if (!strcmp(argv[i], "--ca-file"))
			ca_file = argv[i + 1];
		else
			die_usage("unknown global option (--url URL, --timeout MS, --api-key KEY, --ca-file CA.pem, --insecure)");
	}
	if (!api_key && getenv("MESHIK_API_KEY") && getenv("MESHIK_API_KEY")[0])
		api_key = getenv("MESHIK_API_KEY");
	if (i >= argc)
		die_usage("no command");
	const char *cmd = argv[i];
	int n = argc - i - 1;
	char **rest = argv + i + 1;
	if (!strcmp(cmd, "upload"))
		return cmd_upload(n, rest);
	if (!strcmp(cmd, "models"))
		return cmd_models(n, rest);
	if (!strcmp(cmd, "session"))
		return cmd_session(n, rest);
	if (!strcmp(cmd, "delete-session"))
		return cmd_delete_session(n, rest);
	if (!strcmp(cmd, "delete-model"))
		return cmd_delete_model(n, rest);
	if (!strcmp(cmd, "pose"))
		return cmd_pose(n, rest);
	if (!strcmp(cmd, "stream"))
		return cmd_stream(n, rest);
	if (!strcmp(cmd, "watch"))
		return cmd_watch(n, rest);
	char m[160];
	snprintf(m, sizeof m, "unknown command %.100s", cmd);
	return die_usage(m);
}
