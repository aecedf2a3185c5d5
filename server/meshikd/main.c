/*
 * main.c - meshikd's entry point: flags, the config file, signals, start
 * and graceful stop (DESIGN.md, "Start and stop").
 */
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <time.h>
#include <unistd.h>

#include "http.h"

static int mkd_signal_pipe[2] = {-1, -1};

static void on_signal(int sig)
{
	unsigned char b = (unsigned char)sig;
	int saved = errno;
	if (write(mkd_signal_pipe[1], &b, 1) < 0) {
		/* nothing to do in a signal handler */
	}
	errno = saved;
}

/* ------------------------------------------------------------------------ */
/* Options                                                                  */
/* ------------------------------------------------------------------------ */

typedef enum { OPT_STR, OPT_INT, OPT_SIZE, OPT_FLAG } opt_kind;

typedef struct mkd_option {
	const char *name;
	opt_kind kind;
	size_t offset;
	size_t size;      /* for strings */
	const char *help;
	const char *def;  /* the default, as a config file would set it, or NULL */
} mkd_option;

#define O(field) offsetof(mkd_config, field)
static const mkd_option mkd_options[] = {
	{"bind", OPT_STR, O(bind), sizeof(((mkd_config *)0)->bind), "address to listen on (127.0.0.1)", "127.0.0.1"},
	{"port", OPT_INT, O(port), 0, "TCP port (8080); 0 picks a free one", "8080"},
	{"port-file", OPT_STR, O(port_file), sizeof(((mkd_config *)0)->port_file), "write the bound port here once listening", NULL},
	{"threads", OPT_INT, O(threads), 0, "solver workers: solves run at once (number of cores)", NULL},
	{"solve-threads", OPT_INT, O(solve_threads), 0, "cores one solve may share when other workers are idle (0 = all cores)", NULL},
	{"cache-mb", OPT_SIZE, O(cache_mb), 0, "factor cache cap in MiB (512)", "512"},
	{"max-body-mb", OPT_SIZE, O(max_body_mb), 0, "request body cap in MiB (64)", "64"},
	{"max-vertices", OPT_SIZE, O(max_vertices), 0, "vertices per model (2000000)", "2000000"},
	{"max-triangles", OPT_SIZE, O(max_triangles), 0, "triangles per model (4000000)", "4000000"},
	{"max-examples", OPT_SIZE, O(max_examples), 0, "examples per model (64)", "64"},
	{"max-sessions", OPT_SIZE, O(max_sessions), 0, "sessions held at once (4096)", "4096"},
	{"max-connections", OPT_SIZE, O(max_connections), 0, "HTTP + WebSocket connections (512)", "512"},
	{"max-models", OPT_SIZE, O(max_models), 0, "models held at once (64)", "64"},
	{"max-handles", OPT_SIZE, O(max_handles), 0, "handles per update (100000)", "100000"},
	{"ws-max-message-mb", OPT_SIZE, O(ws_max_message_mb), 0, "WebSocket message cap in MiB (16)", "16"},
	{"ws-idle-s", OPT_INT, O(ws_idle_s), 0, "WebSocket idle timeout in seconds (120)", "120"},
	{"http-timeout-s", OPT_INT, O(http_timeout_s), 0, "idle HTTP connection timeout (60)", "60"},
	{"web-root", OPT_STR, O(web_root), sizeof(((mkd_config *)0)->web_root), "browser front-end directory (<dir of binary>/web)", NULL},
	{"demo", OPT_FLAG, O(demo), 0, "load the generated model \"demo-bar\" (a finger with two joints) at start", NULL},
	{"quiet", OPT_FLAG, O(quiet), 0, "no request log lines", NULL},
	{"data-dir", OPT_STR, O(data_dir), sizeof(((mkd_config *)0)->data_dir), "durable store for models and sessions (none: nothing persisted)", NULL},
	{"replica", OPT_STR, O(replica), sizeof(((mkd_config *)0)->replica), "this replica's name, in X-Meshik-Replica (<hostname>:<port>)", NULL},
	{"fsync", OPT_STR, O(fsync), sizeof(((mkd_config *)0)->fsync), "always|never: fsync store writes before answering (always)", "always"},
	{"api-key-file", OPT_STR, O(api_key_file), sizeof(((mkd_config *)0)->api_key_file), "file holding the key needed to create or delete models", NULL},
	{"tls-cert", OPT_STR, O(tls_cert), sizeof(((mkd_config *)0)->tls_cert), "PEM certificate: serve HTTPS/WSS (with --tls-key)", NULL},
	{"tls-key", OPT_STR, O(tls_key), sizeof(((mkd_config *)0)->tls_key), "PEM private key for --tls-cert", NULL},
	{"cors-origin", OPT_STR, O(cors_origin), sizeof(((mkd_config *)0)->cors_origin), "allowed browser Origins, comma-separated, repeatable; * = any (none)", NULL},
	{"rate-limit", OPT_INT, O(rate_limit), 0, "HTTP requests per second per client (0 = off)", NULL},
	{"rate-burst", OPT_INT, O(rate_burst), 0, "rate-limit bucket size (2 x rate)", NULL},
	{"trust-proxy", OPT_FLAG, O(trust_proxy), 0, "take the client address from X-Forwarded-For (behind nginx)", NULL},
	{"history-poses", OPT_SIZE, O(history_poses), 0, "poses of a session kept in memory without --data-dir (256)", "256"},
	{"history-cache-mb", OPT_SIZE, O(history_cache_mb), 0, "past poses' positions cached per session, MiB (64); without --data-dir it also caps the poses kept", "64"},
	{"max-notes", OPT_SIZE, O(max_notes), 0, "notes per session (1000)", "1000"},
	{"note-max-bytes", OPT_SIZE, O(note_max_bytes), 0, "bytes of a note's text (4096)", "4096"},
	{"export-max-poses", OPT_SIZE, O(export_max_poses), 0, "poses in one export.glb (1000)", "1000"},
};
#undef O

#define FAIL(...) return (snprintf(msg, msz, __VA_ARGS__), -1)

static int set_option(mkd_config *c, const char *name, const char *value, char *msg, size_t msz)
{
	for (size_t i = 0; i < sizeof mkd_options / sizeof mkd_options[0]; i++) {
		const mkd_option *o = &mkd_options[i];
		if (strcmp(o->name, name) != 0)
			continue;
		char *field = (char *)c + o->offset;
		if (o->kind == OPT_FLAG) {
			int v = 1;
			if (value) {
				if (!strcmp(value, "1") || !strcmp(value, "true") || !strcmp(value, "yes"))
					v = 1;
				else if (!strcmp(value, "0") || !strcmp(value, "false") || !strcmp(value, "no"))
					v = 0;
				else
					FAIL("%s: expected true/false, got '%s'", name, value);
			}
			*(int *)field = v;
			return 0;
		}
		if (!value)
			FAIL("%s needs a value", name);
		if (o->kind == OPT_STR) {
			/* --cors-origin is repeatable: each one adds to the list. */
			int append = !strcmp(name, "cors-origin") && field[0];
			if (strlen(value) + (append ? strlen(field) + 1 : 0) >= o->size)
				FAIL("%s: value too long", name);
			size_t n = append ? strlen(field) : 0;
			snprintf(field + n, o->size - n, "%s%s", append ? "," : "", value);
			return 0;
		}
		char *end;
		errno = 0;
		long long v = strtoll(value, &end, 10);
		if (errno || end == value || *end || v < 0 || v > (long long)INT32_MAX * 1024)
			FAIL("%s: expected a non-negative integer, got '%s'", name, value);
		if (o->kind == OPT_INT) {
			if (v > INT32_MAX)
				FAIL("%s: too large", name);
			*(int *)field = (int)v;
		} else {
			*(size_t *)field = (size_t)v;
		}
		return 0;
	}
	FAIL("unknown option '%s'", name);
}
#undef FAIL

static void config_defaults(mkd_config *c, const char *argv0)
{
	char msg[256], exe[PATH_MAX];
	memset(c, 0, sizeof *c);
	for (size_t i = 0; i < sizeof mkd_options / sizeof mkd_options[0]; i++)
		if (mkd_options[i].def)
			set_option(c, mkd_options[i].name, mkd_options[i].def, msg, sizeof msg);
	long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
	c->threads = ncpu > 0 ? (int)ncpu : 2;
	/* <dir of the binary>/web */
	ssize_t n = readlink("/proc/self/exe", exe, sizeof exe - 1);
	if (n > 0)
		exe[n] = 0;
	else
		snprintf(exe, sizeof exe, "%s", argv0);
	char *slash = strrchr(exe, '/');
	if (slash)
		*slash = 0;
	else
		snprintf(exe, sizeof exe, ".");
	if (snprintf(c->web_root, sizeof c->web_root, "%s/web", exe) >= (int)sizeof c->web_root - 1)
		snprintf(c->web_root, sizeof c->web_root, "web");
}

static char *trim(char *s)
{
	while (*s == ' ' || *s == '\t')
		s++;
	size_t n = strlen(s);
	while (n > 0 && (s[n - 1] == ' ' || s[n - 1] == '\t' || s[n - 1] == '\r' || s[n - 1] == '\n'))
		s[--n] = 0;
	return s;
}

static int load_config_file(mkd_config *c, const char *path)
{
	FILE *f = fopen(path, "r");
	if (!f) {
		fprintf(stderr, "meshikd: cannot read config file %s: %s\n", path, strerror(errno));
		return -1;
	}
	char line[2048];
	int lineno = 0, rc = 0;
	while (fgets(line, sizeof line, f)) {
		lineno++;
		char *hash = strchr(line, '#');
		if (hash)
			*hash = 0;
		char *s = trim(line);
		if (!*s)
			continue;
		char *eq = strchr(s, '=');
		char msg[256];
		if (!eq) {
			fprintf(stderr, "meshikd: %s:%d: expected 'key = value'\n", path, lineno);
			rc = -1;
			break;
		}
		*eq = 0;
		char *key = trim(s), *val = trim(eq + 1);
		if (set_option(c, key, val, msg, sizeof msg) != 0) {
			fprintf(stderr, "meshikd: %s:%d: %s\n", path, lineno, msg);
			rc = -1;
			break;
		}
	}
	fclose(f);
	return rc;
}

static void usage(FILE *f)
{
	fprintf(f, "usage: meshikd [--config FILE] [options]\n\noptions (also config file keys):\n");
	for (size_t i = 0; i < sizeof mkd_options / sizeof mkd_options[0]; i++)
		fprintf(f, "  --%-20s %s\n", mkd_options[i].name, mkd_options[i].help);
	fprintf(f, "  --%-20s %s\n", "config FILE", "read `key = value` lines first");
}

/* First pass over the flags: the config file, so that flags override it. */
static int load_config_args(mkd_config *c, int argc, char **argv)
{
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		if (!strncmp(a, "--config=", 9)) {
			if (load_config_file(c, a + 9))
				return -1;
		} else if (!strcmp(a, "--config")) {
			if (i + 1 >= argc) {
				fprintf(stderr, "meshikd: --config needs a file\n");
				return -1;
			}
			if (load_config_file(c, argv[++i]))
				return -1;
		}
	}
	return 0;
}

/* One flag, argv[*i] (and its value, argv[*i + 1], which *i then skips). */
static int parse_flag(mkd_config *c, int argc, char **argv, int *i)
{
	const char *a = argv[*i];
	if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
		usage(stdout);
		exit(0);
	}
	if (!strcmp(a, "--version")) {
		printf("meshikd %s\n", MESHIK_VERSION_STRING);
		exit(0);
	}
	if (!strncmp(a, "--config", 8)) {
		*i += !strcmp(a, "--config");
		return 0;
	}
	if (strncmp(a, "--", 2) != 0) {
		fprintf(stderr, "meshikd: unexpected argument '%s'\n", a);
		usage(stderr);
		return -1;
	}
	char name[64], msg[256];
	const char *value = NULL, *eq = strchr(a + 2, '=');
	size_t nlen = eq ? (size_t)(eq - (a + 2)) : strlen(a + 2);
	if (nlen >= sizeof name) {
		fprintf(stderr, "meshikd: unknown option '%s'\n", a);
		return -1;
	}
	memcpy(name, a + 2, nlen);
	name[nlen] = 0;
	int is_flag = 0;
	for (size_t k = 0; k < sizeof mkd_options / sizeof mkd_options[0]; k++)
		if (!strcmp(mkd_options[k].name, name) && mkd_options[k].kind == OPT_FLAG)
			is_flag = 1;
	if (eq)
		value = eq + 1;
	else if (!is_flag && *i + 1 < argc)
		value = argv[++*i];
	if (set_option(c, name, value, msg, sizeof msg)) {
		fprintf(stderr, "meshikd: %s\n", msg);
		return -1;
	}
	return 0;
}

#define AT_LEAST(v, lo) do { if ((v) < (lo)) (v) = (lo); } while (0)
#define AT_MOST(v, hi) do { if ((v) > (hi)) (v) = (hi); } while (0)

/* Values out of range are brought into it, except the port. */
static int clamp_config(mkd_config *c)
{
	AT_LEAST(c->threads, 1);
	AT_MOST(c->threads, 256);
	AT_LEAST(c->solve_threads, 0);
	AT_MOST(c->solve_threads, 256);
	AT_LEAST(c->max_body_mb, 1);
	AT_LEAST(c->max_connections, 4);
	AT_LEAST(c->ws_idle_s, 1);
	AT_LEAST(c->http_timeout_s, 1);
	AT_LEAST(c->ws_max_message_mb, 1);
	AT_LEAST(c->max_handles, 1);
	AT_LEAST(c->history_poses, 1);
	AT_LEAST(c->note_max_bytes, 1);
	if (c->port > 65535) {
		fprintf(stderr, "meshikd: --port out of range\n");
		return -1;
	}
	return 0;
}

static int parse_args(mkd_config *c, int argc, char **argv)
{
	if (load_config_args(c, argc, argv))
		return -1;
	for (int i = 1; i < argc; i++)
		if (parse_flag(c, argc, argv, &i))
			return -1;
	return clamp_config(c);
}

/* ------------------------------------------------------------------------ */
/* The demo model                                                           */
/* ------------------------------------------------------------------------ */

/* "demo-bar": a finger, a tube of 40 segments x 12 vertices (length 4,
 * radius 0.2) with two joints at a third and two thirds of its length;
 * examples straight, bent 90 degrees at both joints (towards +y), and bent
 * back 90 degrees at the first joint only and at the second only. The
 * example space has two degrees of freedom (joint 1 turns by 90 (w1 - w2)
 * degrees, joint 2 by 90 (w1 - w3)), so a drag of the tip bends both
 * joints in proportion, as a finger does. The bends back matter for the
 * first click: with one handle every example is an exact pose and the
 * solve from uniform weights goes to the nearest; with bends both ways the
 * nearest is the straight one (the rest pose: measured within 0.002 of
 * it), so a first click pins without moving the mesh (with straight, bent
 * at one joint and bent at both, it bent the finger). The name and id stay
 * those of the earlier one-bend bar, which clients know. */
static int load_demo(mkd_daemon *d)
{
	const size_t segs = 40, ring = 12;
	const double pi = 3.14159265358979323846, len = 4.0, radius = 0.2, width = 0.8;
	const double at[2] = {len / 3, 2 * len / 3};
	enum { NEX = 4 };
	const double bends[NEX][2] = {{0, 0}, {pi / 2, pi / 2}, {-pi / 2, 0}, {0, -pi / 2}};
	size_t nv = meshik_bar_vertex_count(segs, ring), nt = meshik_bar_triangle_count(segs, ring);
	double *pose[NEX];
	uint32_t *tri = malloc(3 * nt * sizeof(uint32_t));
	int rc = -1, ok = tri != NULL;
	for (int k = 0; k < NEX; k++)
		ok &= (pose[k] = malloc(3 * nv * sizeof(double))) != NULL;
	if (ok) {
		const double *ex[NEX];
		for (int k = 0; k < NEX; k++) {
			meshik_jointed_bar_generate(segs, ring, len, radius, 2, at, bends[k], width, pose[k], k ? NULL : tri);
			ex[k] = pose[k];
		}
		meshik_model_desc desc = {nv, nt, NEX, pose[0], tri, ex};
		meshik_error err;
		/* A fixed id, so that a restart on the same --data-dir finds the
		 * demo model (and its sessions) it stored before. */
		mkd_model *mm = mkd_registry_find_model(d, "mdemobar");
		meshik_model *m = mm ? NULL : meshik_model_create(&desc, &err);
		char msg[512];
		if (!mm && !m) {
			mkd_log("demo: model creation failed: %s", err.message);
		} else {
			if (!mm) {
				mm = mkd_model_new(d, m, "demo-bar");
				if (mm)
					snprintf(mm->id, sizeof mm->id, "mdemobar");
				if (mm && (mkd_model_store(d, mm, &desc, msg, sizeof msg) ||
				           mkd_registry_insert_model(d, mm))) {
					mkd_log("demo: %s", d->store ? msg : "cannot register the model");
					mkd_model_release(mm);
					mm = NULL;
				}
			}
			if (mm) {
				mkd_log("demo: model %s \"demo-bar\": %zu vertices, %zu triangles, %zu examples "
				        "(a finger: straight, bent at both joints, bent back at one); handles e.g. the base "
				        "centre %zu and the tip centre %zu",
				        mm->id, mm->vertex_count, mm->triangle_count, mm->example_count,
				        (segs + 1) * ring, (segs + 1) * ring + 1);
				mkd_model_release(mm);
				rc = 0;
			}
		}
	}
	for (int k = 0; k < NEX; k++)
		free(pose[k]); /* each was assigned, NULL or not */
	free(tri);
	return rc;
}

/* ------------------------------------------------------------------------ */

static double wall_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_REALTIME, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

/* OpenBLAS's own (process-wide) thread count. */
void openblas_set_num_threads(int num_threads);

/* SIGPIPE ignored; SIGTERM and SIGINT write to the pipe main waits on. */
static int install_signals(void)
{
	signal(SIGPIPE, SIG_IGN);
	if (pipe2(mkd_signal_pipe, O_CLOEXEC) != 0) {
		perror("meshikd: pipe");
		return -1;
	}
	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_signal;
	sigemptyset(&sa.sa_mask);
	sigaction(SIGTERM, &sa, NULL);
	sigaction(SIGINT, &sa, NULL);
	return 0;
}

/* The layers bottom up; main's exit code on a failure, else 0. */
static int start_layers(mkd_daemon *d)
{
	d->start_time = wall_ms();
	mkd_metrics_init(&d->metrics);
	d->cache = mkd_cache_new(d->cfg.cache_mb * 1024 * 1024, &d->metrics);
	if (!d->cache || mkd_registry_init(d)) {
		fprintf(stderr, "meshikd: out of memory\n");
		return 1;
	}
	mkd_ws_init(d);
	if (mkd_pool_start(d, d->cfg.threads)) {
		fprintf(stderr, "meshikd: cannot start worker threads\n");
		return 1;
	}
	/* The store: every stored model and session is registered now and
	 * rebuilt on first use, so a restart is ready at once. */
	if (mkd_store_open(d))
		return 2;
	mkd_registry_scan(d);
	if (d->cfg.demo && load_demo(d)) {
		fprintf(stderr, "meshikd: cannot build the demo model\n");
		return 1;
	}
	/* API key, TLS files, CORS list, rate limiter (http.c): any problem
	 * is logged and stops the start. */
	return mkd_http_security_init(d) ? 2 : 0;
}

/* The replica name (host:port unless --replica), the start line, the port file. */
static int announce(mkd_daemon *d, int port)
{
	if (!d->cfg.replica[0]) {
		char host[64];
		if (gethostname(host, sizeof host) != 0)
			snprintf(host, sizeof host, "meshikd");
		host[sizeof host - 1] = 0;
		snprintf(d->cfg.replica, sizeof d->cfg.replica, "%s:%d", host, port);
	}
	mkd_replica_publish(d);
	mkd_log("meshikd %s listening on %s://%s:%d/ (replica %s, threads=%d cache-mb=%zu web-root=%s%s%s)",
	        MESHIK_VERSION_STRING, d->tls ? "https" : "http", d->cfg.bind, port,
	        d->cfg.replica, d->cfg.threads, d->cfg.cache_mb, d->cfg.web_root,
	        d->cfg.api_key_file[0] ? ", api key" : "", d->cfg.rate_limit > 0 ? ", rate limit" : "");
	/* libmicrohttpd 0.9.75 forwards an upgraded TLS connection through a
	 * socket pair with its 8-byte emergency buffer (the connection's memory
	 * pool is spent by then): 4 bytes per TLS record. HTTPS is fine. */
	if (d->tls)
		mkd_log("warning: WebSockets over meshikd's own TLS (--tls-cert) are slow: libmicrohttpd %s forwards "
		        "an upgraded TLS connection 4 bytes per record (tens of ms per update, against ~1 ms on ws://); "
		        "for wss:// put TLS at nginx in front (README \"TLS\", docker/nginx-conf.sh --tls-listen)",
		        MHD_get_version());
	if (!d->cfg.port_file[0])
		return 0;
	char tmp[sizeof d->cfg.port_file + 8];
	snprintf(tmp, sizeof tmp, "%s.tmp", d->cfg.port_file);
	FILE *f = fopen(tmp, "w");
	if (!f || fprintf(f, "%d\n", port) < 0 || fclose(f) != 0 || rename(tmp, d->cfg.port_file) != 0) {
		fprintf(stderr, "meshikd: cannot write %s\n", d->cfg.port_file);
		return -1;
	}
	return 0;
}

/* Top down; in-flight answers go out (bounded) before HTTP stops. */
static void stop_layers(mkd_daemon *d)
{
	atomic_store(&d->shutting_down, 1);
	mkd_http_quiesce(d);
	mkd_ws_shutdown(d, 3000);
	mkd_pool_stop(d);
	for (int i = 0; i < 1000 && atomic_load(&d->metrics.http_in_flight) > 0; i++) {
		struct timespec ts = {0, 5 * 1000 * 1000};
		nanosleep(&ts, NULL);
	}
	mkd_http_stop(d);
	mkd_http_security_free(d);
	mkd_registry_destroy(d);
	mkd_cache_free(d->cache);
	mkd_store_close(d);
}

int main(int argc, char **argv)
{
	static mkd_daemon daemon_ctx; /* large; lives for the whole run */
	mkd_daemon *d = &daemon_ctx;
	config_defaults(&d->cfg, argv[0]);
	if (parse_args(&d->cfg, argc, argv))
		return 2;
	/* Parallelism comes from the worker pool and from the solves' own
	 * sweeps (idle cores only, session.c): BLAS threads inside each solve
	 * would only fight the workers for the cores (measured: most of a
	 * busy solve's time went to spinning BLAS threads). */
	openblas_set_num_threads(1);
	/* CHOLMOD's allocations stay on small pages here (no
	 * meshik_memory_use_huge_pages): a session's factor lives as long as
	 * the session, and on huge pages an elephant session held 41.7 MiB
	 * against 31-33 MiB, with no cold-pose gain the bench could see
	 * (README, "Main with all of the fourth round merged"). */
	if (install_signals())
		return 1;
	int rc = start_layers(d), port = 0;
	if (rc)
		return rc;
	if (mkd_http_start(d, &port)) {
		fprintf(stderr, "meshikd: cannot listen on %s:%d\n", d->cfg.bind, d->cfg.port);
		return 1;
	}
	if (announce(d, port))
		return 1;
	unsigned char sig = 0;
	while (read(mkd_signal_pipe[0], &sig, 1) < 0 && errno == EINTR) {
	}
	mkd_log("signal %d: shutting down", sig);
	stop_layers(d);
	mkd_log("stopped");
	return 0;
}
