/*
 * meshik_genmesh.c - meshik-genmesh, writes generated test models to disk.
 *
 *   meshik-genmesh bar --out-dir DIR [--segments N] [--ring R] [--length L]
 *                      [--radius r] [--bends 0,90] [--tip-bend D]
 *
 * writes DIR/reference.obj (the straight bar), DIR/poses/00.obj, 01.obj, ...
 * (one per bend angle, in degrees, in the order given) and DIR/handles.json:
 * the base ring (ring 0) fixed at its rest position and the tip ring (the
 * last one) at its position on a bar bent by --tip-bend degrees, by default
 * half of the largest |bend|, i.e. the tip moved half way along the bend.
 * This is the model the solver tests and the demo use, as files, so that
 * meshik-solve can be exercised end to end. The geometry comes from
 * meshik_bar_generate (generate.c); this file only does arguments and I/O.
 * Errors: one line "meshik-genmesh: <message>" on stderr, exit status 1
 * (2 for usage errors).
 */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>

#include "meshik.h"

#define MAX_BENDS 100

static const char USAGE[] =
	"usage: meshik-genmesh bar --out-dir DIR [--segments N] [--ring R] [--length L]\n"
	"                          [--radius r] [--bends 0,90] [--tip-bend D]\n"
	"\n"
	"Writes DIR/reference.obj (straight bar along +x), DIR/poses/NN.obj (one per\n"
	"bend angle in degrees, bent in the xy plane towards +y) and DIR/handles.json\n"
	"(base ring fixed, tip ring at its place on a bar bent by D degrees; default\n"
	"half the largest bend). Defaults: --segments 20 --ring 8 --length 10\n"
	"--radius 1 --bends 0,90.\n";

static void die(int status, const char *fmt, ...) __attribute__((noreturn, format(printf, 2, 3)));
static void die(int status, const char *fmt, ...)
{
	char msg[1024];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(msg, sizeof msg, fmt, ap);
	va_end(ap);
	for (char *p = msg; *p; p++)
		if (*p == '\n' || *p == '\r')
			*p = ' ';
	fprintf(stderr, "meshik-genmesh: %s\n", msg);
	exit(status);
}

static double parse_number(const char *opt, const char *v)
{
	char *end;
	errno = 0;
	double d = strtod(v, &end);
	if (end == v || *end || errno == ERANGE || !isfinite(d))
		die(2, "%s: '%s' is not a number", opt, v);
	return d;
}

static size_t parse_count(const char *opt, const char *v, size_t min, size_t max)
{
	char *end;
	errno = 0;
	long long n = strtoll(v, &end, 10);
	if (end == v || *end || errno || n < (long long)min || n > (long long)max)
		die(2, "%s must be an integer in [%zu, %zu], not '%s'", opt, min, max, v);
	return (size_t)n;
}

static void make_dir(const char *path)
{
	if (mkdir(path, 0777) != 0 && errno != EEXIST)
		die(1, "%s: %s", path, strerror(errno));
	struct stat sb;
	if (stat(path, &sb) != 0 || !S_ISDIR(sb.st_mode))
		die(1, "%s: not a directory", path);
}

static void write_mesh(const char *path, const double *pos, size_t nv, const uint32_t *tri, size_t nt)
{
	FILE *f = fopen(path, "w");
	if (!f)
		die(1, "%s: %s", path, strerror(errno));
	meshik_error err;
	int rc = meshik_mesh_write_obj(f, pos, nv, tri, nt, &err);
	if (fclose(f) != 0 || rc != MESHIK_OK)
		die(1, "%s: write error", path);
}

int main(int argc, char **argv)
{
	if (argc >= 2 && (!strcmp(argv[1], "--help") || !strcmp(argv[1], "-h"))) {
		fputs(USAGE, stdout);
		return 0;
	}
	if (argc < 2 || strcmp(argv[1], "bar") != 0)
		die(2, "the first argument must be the shape: bar (see --help)");
	const char *dir = NULL;
	size_t segments = 20, ring = 8;
	double length = 10, radius = 1, tip_bend = NAN;
	double bends[MAX_BENDS];
	size_t bend_count = 2;
	bends[0] = 0;
	bends[1] = 90;
	for (int i = 2; i < argc; i++) {
		const char *a = argv[i];
		if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
			fputs(USAGE, stdout);
			return 0;
		}
		if (i + 1 >= argc)
			die(2, "%s needs a value (see --help)", a);
		const char *v = argv[++i];
		if (!strcmp(a, "--out-dir")) {
			dir = v;
		} else if (!strcmp(a, "--segments")) {
			segments = parse_count(a, v, 1, 100000);
		} else if (!strcmp(a, "--ring")) {
			ring = parse_count(a, v, 3, 100000);
		} else if (!strcmp(a, "--length")) {
			length = parse_number(a, v);
			if (!(length > 0))
				die(2, "--length must be > 0");
		} else if (!strcmp(a, "--radius")) {
			radius = parse_number(a, v);
			if (!(radius > 0))
				die(2, "--radius must be > 0");
		} else if (!strcmp(a, "--tip-bend")) {
			tip_bend = parse_number(a, v);
		} else if (!strcmp(a, "--bends")) {
			bend_count = 0;
			const char *p = v;
			for (;;) {
				char *end;
				errno = 0;
				double d = strtod(p, &end);
				if (end == p || errno == ERANGE || !isfinite(d) || (*end && *end != ','))
					die(2, "--bends must be a comma-separated list of angles in degrees, not '%s'", v);
				if (bend_count == MAX_BENDS)
					die(2, "--bends: at most %d angles", MAX_BENDS);
				bends[bend_count++] = d;
				if (!*end)
					break;
				p = end + 1;
			}
		} else {
			die(2, "unknown argument '%s' (see --help)", a);
		}
	}
	if (!dir)
		die(2, "--out-dir is required (see --help)");
	if (segments * ring > 10000000)
		die(2, "--segments x --ring is too large (at most 10^7 vertices)");
	if (isnan(tip_bend)) {
		tip_bend = 0;
		for (size_t i = 0; i < bend_count; i++)
			if (fabs(bends[i]) > fabs(tip_bend))
				tip_bend = bends[i];
		tip_bend /= 2;
	}

	size_t nv = meshik_bar_vertex_count(segments, ring);
	size_t nt = meshik_bar_triangle_count(segments, ring);
	double *pos = malloc(nv * 3 * sizeof *pos);
	double *tip = malloc(nv * 3 * sizeof *tip);
	uint32_t *tri = malloc(nt * 3 * sizeof *tri);
	if (!pos || !tip || !tri)
		die(1, "out of memory");
	const double deg = M_PI / 180;

	char path[4096];
	make_dir(dir);
	snprintf(path, sizeof path, "%s/poses", dir);
	make_dir(path);
	meshik_bar_generate(segments, ring, length, radius, 0, pos, tri);
	snprintf(path, sizeof path, "%s/reference.obj", dir);
	write_mesh(path, pos, nv, tri, nt);
	for (size_t i = 0; i < bend_count; i++) {
		meshik_bar_generate(segments, ring, length, radius, bends[i] * deg, tip, NULL);
		snprintf(path, sizeof path, "%s/poses/%02zu.obj", dir, i);
		write_mesh(path, tip, nv, tri, nt);
	}

	/* Handles: ring 0 at rest (pos holds the straight bar), the last ring
	 * from the bar bent by tip_bend. */
	meshik_bar_generate(segments, ring, length, radius, tip_bend * deg, tip, NULL);
	snprintf(path, sizeof path, "%s/handles.json", dir);
	FILE *f = fopen(path, "w");
	if (!f)
		die(1, "%s: %s", path, strerror(errno));
	fprintf(f, "{\"handles\":[\n");
	for (size_t k = 0; k < 2 * ring; k++) {
		size_t v = k < ring ? k : segments * ring + (k - ring);
		const double *p = (k < ring ? pos : tip) + 3 * v;
		fprintf(f, "  {\"vertex\":%zu,\"position\":[%.17g,%.17g,%.17g]}%s\n", v, p[0], p[1], p[2],
		        k + 1 < 2 * ring ? "," : "");
	}
	fprintf(f, "]}\n");
	if (fclose(f) != 0)
		die(1, "%s: write error", path);
	printf("meshik-genmesh: %s: bar with %zu vertices, %zu triangles, %zu poses, %zu handles "
	       "(tip bent %g degrees)\n", dir, nv, nt, bend_count, 2 * ring, tip_bend);
	free(pos);
	free(tip);
	free(tri);
	return 0;
}
