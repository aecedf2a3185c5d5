/*
 * meshik_solve.c - meshik-solve, the offline MeshIK solver.
 *
 *   meshik-solve --reference R.obj --example E1.obj [--example E2.obj ...]
 *                --handles H.json [--mode nonlinear|linear|reduced] [--bones B] [--soft-weight W]
 *                [--regions K] [--region-beta B] [--region-rest 0|1] [--rest-example]
 *                [--out OUT.obj] [--stats]
 *
 * Loads the meshes (OBJ or OFF), builds the model, factorizes the system
 * for the handle set, solves once from the reference, writes the pose as
 * OBJ and, with --stats, prints one JSON object on stdout.
 *
 * Design: a thin driver over the public API of libmeshik. Everything the
 * library does not check because it takes raw arrays is checked here before
 * the arrays reach it: every example must have the reference's vertex count
 * and triangles (meshik_model_desc carries no per-example sizes), and the
 * handles file is validated against the reference's vertex count. The
 * factor is made explicitly with meshik_factor_create and handed to the
 * solver, so that the timings separate preprocessing (model + factor) from
 * the solve itself. Any failure ends in exactly one line on stderr,
 * "meshik-solve: <message>", and a non-zero exit status (2 for a usage
 * error, 1 for everything else); nothing is written to --out then.
 */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <cjson/cJSON.h>

#include "meshik.h"

#define HANDLES_MAX_BYTES ((size_t)256 << 20)

static const char USAGE[] =
	"usage: meshik-solve --reference R.obj --example E.obj [--example E2.obj ...]\n"
	"                    --handles H.json [--mode nonlinear|linear|reduced] [--bones B] [--soft-weight W]\n"
	"                    [--regions K] [--region-beta B] [--region-alpha A]\n"
	"                    [--region-rest 0|1] [--rest-example]\n"
	"                    [--out OUT.obj] [--stats]\n"
	"\n"
	"Mesh-based inverse kinematics (Sumner et al. 2005): poses the reference mesh\n"
	"so that the handle vertices reach their targets while its deformation stays\n"
	"in the space spanned by the examples.\n"
	"\n"
	"  --reference R     rest pose, OBJ or OFF\n"
	"  --example E       an example pose with the reference's vertices and\n"
	"                    triangles; repeatable, in order (at least one)\n"
	"  --handles H.json  {\"handles\":[{\"vertex\":I,\"position\":[X,Y,Z]}, ...]},\n"
	"                    0-based vertex indices\n"
	"  --mode M          nonlinear (default) or linear feature space, or reduced\n"
	"                    (the nonlinear space in a skinning subspace of B bones)\n"
	"  --bones B         reduced: bones (1 to 128; default 60)\n"
	"  --soft-weight W   soft handle constraints with weight W > 0 (default: hard)\n"
	"  --regions K       spatially varying weights: K regions (2 to 256, at least\n"
	"                    the handle count), each with its own blend (0 or 1: the\n"
	"                    paper's single weight vector; default 12 in the\n"
	"                    nonlinear mode)\n"
	"  --region-beta B   the regions' smoothness weight (default 0.5)\n"
	"  --region-alpha A  the regions' pull towards their mean (default 1e-3)\n"
	"  --region-rest R   regions: 1 (default) blends the rest pose into every\n"
	"                    region with weight 1 - the sum of the others; 0: not\n"
	"  --rest-example    add the reference itself as one more example\n"
	"  --out OUT.obj     write the solved pose\n"
	"  --stats           print one JSON object of figures on stdout\n"
	"  --help            this text\n";

static double now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

/* Prints "meshik-solve: <message>" as one line (newlines flattened) and exits. */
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
	fflush(stdout);
	fprintf(stderr, "meshik-solve: %s\n", msg);
	exit(status);
}

/* Reads a whole file (at most `limit` bytes). */
static char *read_file(const char *path, size_t limit, size_t *size)
{
	FILE *f = fopen(path, "rb");
	if (!f)
		die(1, "%s: %s", path, strerror(errno));
	size_t cap = 65536, n = 0;
	char *buf = malloc(cap);
	if (!buf)
		die(1, "%s: out of memory", path);
	for (;;) {
		if (n == cap) {
			if (cap >= limit)
				die(1, "%s: larger than %zu MB", path, limit >> 20);
			cap *= 2;
			char *p = realloc(buf, cap);
			if (!p)
				die(1, "%s: out of memory", path);
			buf = p;
		}
		size_t got = fread(buf + n, 1, cap - n, f);
		n += got;
		if (got == 0) {
			if (ferror(f))
				die(1, "%s: read error: %s", path, strerror(errno));
			break;
		}
	}
	fclose(f);
	*size = n;
	return buf;
}

/*
 * Parses and validates the handles file against a mesh of nv vertices:
 * a non-empty "handles" array of {"vertex": integer in [0, nv),
 * "position": [3 finite numbers]}, no vertex twice.
 */
static size_t load_handles(const char *path, size_t nv, uint32_t **vertices_out, double **positions_out)
{
	size_t size;
	char *text = read_file(path, HANDLES_MAX_BYTES, &size);
	const char *errp = NULL;
	cJSON *root = cJSON_ParseWithLengthOpts(text, size, &errp, 0);
	if (!root) {
		size_t at = errp && errp >= text && errp <= text + size ? (size_t)(errp - text) : 0;
		size_t line = 1;
		for (size_t i = 0; i < at; i++)
			line += text[i] == '\n';
		die(1, "%s: malformed JSON near line %zu (byte %zu)", path, line, at);
	}
	/* cJSON stops after the first value: anything but blanks after it is an error. */
	for (const char *q = errp; q && q < text + size; q++)
		if (*q != ' ' && *q != '\t' && *q != '\n' && *q != '\r')
			die(1, "%s: unexpected text after the JSON object (byte %zu)", path, (size_t)(q - text));
	free(text);
	if (!cJSON_IsObject(root))
		die(1, "%s: expected a JSON object {\"handles\": [...]}", path);
	const cJSON *arr = cJSON_GetObjectItemCaseSensitive(root, "handles");
	if (!arr)
		die(1, "%s: no \"handles\" array", path);
	if (!cJSON_IsArray(arr))
		die(1, "%s: \"handles\" must be an array", path);
	size_t count = (size_t)cJSON_GetArraySize(arr);
	if (count == 0)
		die(1, "%s: no handles (the \"handles\" array is empty)", path);
	uint32_t *vertices = malloc(count * sizeof *vertices);
	double *positions = malloc(count * 3 * sizeof *positions);
	unsigned char *seen = calloc(nv, 1);
	size_t *first = malloc(nv * sizeof *first);
	if (!vertices || !positions || !seen || !first)
		die(1, "%s: out of memory", path);
	size_t i = 0;
	const cJSON *h;
	cJSON_ArrayForEach(h, arr) {
		if (!cJSON_IsObject(h))
			die(1, "%s: handle %zu: expected an object {\"vertex\": I, \"position\": [X, Y, Z]}", path, i);
		const cJSON *v = cJSON_GetObjectItemCaseSensitive(h, "vertex");
		const cJSON *p = cJSON_GetObjectItemCaseSensitive(h, "position");
		if (!v)
			die(1, "%s: handle %zu: no \"vertex\"", path, i);
		if (!cJSON_IsNumber(v) || !isfinite(v->valuedouble) || v->valuedouble != floor(v->valuedouble))
			die(1, "%s: handle %zu: \"vertex\" must be an integer", path, i);
		double vd = v->valuedouble;
		if (vd < 0 || vd >= (double)nv)
			die(1, "%s: handle %zu: vertex %.0f is out of range (the mesh has %zu vertices)", path, i, vd, nv);
		size_t vi = (size_t)vd;
		if (seen[vi])
			die(1, "%s: handle %zu: vertex %zu is already handle %zu (duplicate)", path, i, vi, first[vi]);
		seen[vi] = 1;
		first[vi] = i;
		if (!p)
			die(1, "%s: handle %zu: no \"position\"", path, i);
		if (!cJSON_IsArray(p) || cJSON_GetArraySize(p) != 3)
			die(1, "%s: handle %zu: \"position\" must be an array of 3 numbers", path, i);
		for (int k = 0; k < 3; k++) {
			const cJSON *c = cJSON_GetArrayItem(p, k);
			if (!cJSON_IsNumber(c))
				die(1, "%s: handle %zu: \"position\" must be an array of 3 numbers", path, i);
			if (!isfinite(c->valuedouble))
				die(1, "%s: handle %zu: position is not finite", path, i);
			positions[3 * i + k] = c->valuedouble;
		}
		vertices[i] = (uint32_t)vi;
		i++;
	}
	free(seen);
	free(first);
	cJSON_Delete(root);
	*vertices_out = vertices;
	*positions_out = positions;
	return count;
}

static void load_mesh(const char *what, const char *path, meshik_mesh *m)
{
	meshik_parse_options opt;
	meshik_parse_options_default(&opt);
	meshik_error err;
	int rc = meshik_mesh_load(path, &opt, m, &err);
	if (rc != MESHIK_OK)
		die(1, "%s: %s", what, err.message);
	if (m->polygons_triangulated)
		fprintf(stderr, "meshik-solve: note: %s: %zu polygons were fan-triangulated\n", path,
		        m->polygons_triangulated);
}

int main(int argc, char **argv)
{
	const char *reference = NULL, *handles = NULL, *out = NULL;
	const char **examples = calloc((size_t)argc + 1, sizeof *examples);
	size_t example_count = 0;
	int stats = 0;
	meshik_mode mode = MESHIK_NONLINEAR;
	meshik_solver_options sopt;
	meshik_solver_options_default(&sopt);
	double soft_weight = 0, region_beta = sopt.region_beta, region_alpha = sopt.region_alpha;
	int region_rest = sopt.region_rest;
	int regions = -1, rest_example = 0; /* -1: the default, MESHIK_DEFAULT_REGIONS in the nonlinear mode */
	size_t bones = 0;
	if (!examples)
		die(1, "out of memory");
	meshik_memory_use_huge_pages();

	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
			fputs(USAGE, stdout);
			free(examples);
			return 0;
		}
		if (!strcmp(a, "--stats")) {
			stats = 1;
			continue;
		}
		if (!strcmp(a, "--rest-example")) {
			rest_example = 1;
			continue;
		}
		int takes = !strcmp(a, "--reference") || !strcmp(a, "--example") || !strcmp(a, "--handles") ||
		            !strcmp(a, "--mode") || !strcmp(a, "--soft-weight") || !strcmp(a, "--out") ||
		            !strcmp(a, "--regions") || !strcmp(a, "--region-beta") || !strcmp(a, "--bones") ||
		            !strcmp(a, "--region-alpha") || !strcmp(a, "--region-rest");
		if (!takes)
			die(2, "unknown argument '%s' (see --help)", a);
		if (i + 1 >= argc)
			die(2, "%s needs a value (see --help)", a);
		const char *v = argv[++i];
		if (!strcmp(a, "--reference")) {
			reference = v;
		} else if (!strcmp(a, "--example")) {
			examples[example_count++] = v;
		} else if (!strcmp(a, "--handles")) {
			handles = v;
		} else if (!strcmp(a, "--out")) {
			out = v;
		} else if (!strcmp(a, "--mode")) {
			int m = meshik_mode_parse(v);
			if (m < 0)
				die(2, "--mode must be nonlinear, linear or reduced, not '%s'", v);
			mode = (meshik_mode)m;
		} else if (!strcmp(a, "--regions")) {
			char *end;
			errno = 0;
			long k = strtol(v, &end, 10);
			if (end == v || *end || errno == ERANGE || k < 0 || k > 256)
				die(2, "--regions must be an integer from 0 to 256, not '%s'", v);
			regions = (int)k;
		} else if (!strcmp(a, "--region-beta")) {
			char *end;
			errno = 0;
			region_beta = strtod(v, &end);
			if (end == v || *end || errno == ERANGE || !isfinite(region_beta) || region_beta < 0)
				die(2, "--region-beta must be a finite number >= 0, not '%s'", v);
		} else if (!strcmp(a, "--region-rest")) {
			if (strcmp(v, "0") && strcmp(v, "1"))
				die(2, "--region-rest must be 0 or 1, not '%s'", v);
			region_rest = v[0] == '1';
		} else if (!strcmp(a, "--region-alpha")) {
			char *end;
			errno = 0;
			region_alpha = strtod(v, &end);
			if (end == v || *end || errno == ERANGE || !isfinite(region_alpha) || region_alpha < 0)
				die(2, "--region-alpha must be a finite number >= 0, not '%s'", v);
		} else if (!strcmp(a, "--bones")) {
			char *end;
			errno = 0;
			unsigned long b = strtoul(v, &end, 10);
			if (end == v || *end || errno || b < 1 || b > MESHIK_REDUCED_MAX_BONES || v[0] == '-')
				die(2, "--bones must be an integer from 1 to %d, not '%s'", MESHIK_REDUCED_MAX_BONES, v);
			bones = (size_t)b;
		} else {
			char *end;
			errno = 0;
			soft_weight = strtod(v, &end);
			if (end == v || *end || errno == ERANGE || !isfinite(soft_weight) || soft_weight <= 0)
				die(2, "--soft-weight must be a finite number > 0, not '%s'", v);
		}
	}
	if (!reference)
		die(2, "--reference is required (see --help)");
	if (!example_count)
		die(2, "at least one --example is required (see --help)");
	if (!handles)
		die(2, "--handles is required (see --help)");

	/* Load and cross-check the meshes. */
	double t0 = now_ms();
	meshik_mesh ref;
	load_mesh("reference", reference, &ref);
	meshik_mesh *ex = calloc(example_count, sizeof *ex);
	const double **ex_pos = calloc(example_count + 1, sizeof *ex_pos);
	if (!ex || !ex_pos)
		die(1, "out of memory");
	for (size_t i = 0; i < example_count; i++) {
		char what[64];
		snprintf(what, sizeof what, "example %zu", i + 1);
		load_mesh(what, examples[i], &ex[i]);
		if (ex[i].vertex_count != ref.vertex_count)
			die(1, "example %zu: %s has %zu vertices, the reference has %zu", i + 1, examples[i],
			    ex[i].vertex_count, ref.vertex_count);
		if (ex[i].triangle_count != ref.triangle_count)
			die(1, "example %zu: %s has %zu triangles, the reference has %zu", i + 1, examples[i],
			    ex[i].triangle_count, ref.triangle_count);
		for (size_t t = 0; t < 3 * ref.triangle_count; t++)
			if (ex[i].triangles[t] != ref.triangles[t])
				die(1, "example %zu: %s: triangle %zu differs from the reference's", i + 1,
				    examples[i], t / 3);
		ex_pos[i] = ex[i].positions;
	}
	uint32_t *hv;
	double *hp;
	size_t hcount = load_handles(handles, ref.vertex_count, &hv, &hp);
	double load_ms = now_ms() - t0;
	size_t model_examples = example_count;
	if (rest_example)
		ex_pos[model_examples++] = ref.positions; /* log R = 0, S = I */

	/* Preprocess: the model, then the factor for the handle set. */
	meshik_error err;
	meshik_model_desc desc = {
		.vertex_count = ref.vertex_count,
		.triangle_count = ref.triangle_count,
		.example_count = model_examples,
		.reference = ref.positions,
		.triangles = ref.triangles,
		.examples = ex_pos,
	};
	double t1 = now_ms();
	meshik_model *model = meshik_model_create(&desc, &err);
	if (!model)
		die(1, "%s", err.message);
	double model_ms = now_ms() - t1;
	for (size_t i = 0; i < example_count; i++)
		meshik_mesh_free(&ex[i]);

	sopt.mode = mode;
	sopt.soft_weight = soft_weight;
	sopt.regions = regions >= 0 ? regions : mode == MESHIK_NONLINEAR ? MESHIK_DEFAULT_REGIONS : 0;
	sopt.region_beta = region_beta;
	sopt.region_alpha = region_alpha;
	sopt.region_rest = region_rest;
	sopt.bones = bones;
	if (bones && mode != MESHIK_REDUCED)
		die(2, "--bones applies to --mode reduced only");
	meshik_solver *solver = meshik_solver_create(model, &sopt, &err);
	if (!solver)
		die(1, "%s", err.message);
	if (meshik_solver_set_handles(solver, hv, hp, hcount, &err) != MESHIK_OK)
		die(1, "%s: %s", handles, err.message);
	double t2 = now_ms();
	meshik_factor_info finfo;
	memset(&finfo, 0, sizeof finfo);
	meshik_reduced_info rinfo;
	memset(&rinfo, 0, sizeof rinfo);
	if (mode == MESHIK_REDUCED) {
		/* the reduced model takes the factor's place in the preprocessing */
		meshik_reduced *red = meshik_reduced_create(model, bones, &err);
		if (!red || meshik_solver_use_reduced(solver, red, &err) != MESHIK_OK)
			die(1, "%s", err.message);
		meshik_reduced_get_info(red, &rinfo);
		meshik_reduced_release(red);
	} else {
		meshik_factor *factor = meshik_factor_create(model, hv, hcount, soft_weight, &err);
		if (!factor)
			die(1, "%s", err.message);
		if (meshik_solver_use_factor(solver, factor, &err) != MESHIK_OK)
			die(1, "%s", err.message);
		meshik_factor_get_info(factor, &finfo);
		meshik_factor_release(factor); /* the solver holds its own reference */
	}
	double factor_ms = now_ms() - t2;

	/* Solve. */
	size_t nv = ref.vertex_count;
	double *x = malloc(nv * 3 * sizeof *x);
	double *w = malloc(model_examples * sizeof *w);
	if (!x || !w)
		die(1, "out of memory");
	meshik_solve_stats st;
	memset(&st, 0, sizeof st);
	if (meshik_solver_solve(solver, x, w, &st, &err) != MESHIK_OK)
		die(1, "solve failed: %s", err.message);

	if (out) {
		FILE *f = fopen(out, "w");
		if (!f)
			die(1, "%s: %s", out, strerror(errno));
		int rc = meshik_mesh_write_obj(f, x, nv, ref.triangles, ref.triangle_count, &err);
		if (fclose(f) != 0 && rc == MESHIK_OK)
			die(1, "%s: write error: %s", out, strerror(errno));
		if (rc != MESHIK_OK)
			die(1, "%s: %s", out, err.message);
	}

	if (stats) {
		cJSON *o = cJSON_CreateObject();
		cJSON_AddNumberToObject(o, "vertices", (double)nv);
		cJSON_AddNumberToObject(o, "triangles", (double)ref.triangle_count);
		cJSON_AddNumberToObject(o, "examples", (double)example_count);
		cJSON_AddNumberToObject(o, "handles", (double)hcount);
		cJSON_AddNumberToObject(o, "components", (double)meshik_model_component_count(model));
		cJSON_AddStringToObject(o, "mode", meshik_mode_name(mode));
		cJSON_AddNumberToObject(o, "soft_weight", soft_weight);
		if (mode == MESHIK_REDUCED) {
			cJSON_AddNumberToObject(o, "bones", (double)rinfo.bones_requested);
			cJSON_AddNumberToObject(o, "bones_kept", (double)rinfo.bones);
			cJSON_AddNumberToObject(o, "proxies", (double)rinfo.proxies);
			cJSON_AddNumberToObject(o, "fit_error", rinfo.fit_error);
			cJSON_AddNumberToObject(o, "reduced_build_ms", rinfo.build_ms);
		}
		cJSON_AddNumberToObject(o, "iterations", st.iterations);
		cJSON_AddBoolToObject(o, "converged", st.converged);
		cJSON *wa = cJSON_AddArrayToObject(o, "weights");
		for (size_t i = 0; i < model_examples; i++)
			cJSON_AddItemToArray(wa, cJSON_CreateNumber(w[i]));
		size_t K = meshik_solver_region_count(solver);
		cJSON_AddNumberToObject(o, "regions", (double)K);
		if (K) {
			const double *W = meshik_solver_region_weights(solver);
			cJSON *ra = cJSON_AddArrayToObject(o, "region_weights");
			for (size_t k = 0; k < K; k++) {
				cJSON *row = cJSON_CreateArray();
				for (size_t i = 0; i < model_examples; i++)
					cJSON_AddItemToArray(row, cJSON_CreateNumber(W[k * model_examples + i]));
				cJSON_AddItemToArray(ra, row);
			}
		}
		cJSON_AddNumberToObject(o, "residual", st.residual);
		cJSON_AddNumberToObject(o, "energy", st.energy);
		cJSON_AddNumberToObject(o, "load_ms", load_ms);
		cJSON_AddNumberToObject(o, "model_ms", model_ms);
		cJSON_AddNumberToObject(o, "factor_ms", factor_ms);
		cJSON_AddNumberToObject(o, "preprocess_ms", model_ms + factor_ms);
		cJSON_AddNumberToObject(o, "solve_ms", st.solve_ms);
		cJSON_AddNumberToObject(o, "iteration_ms", st.iteration_ms);
		cJSON_AddNumberToObject(o, "factor_nonzeros", (double)finfo.factor_nonzeros);
		cJSON_AddNumberToObject(o, "model_bytes", (double)meshik_model_memory_bytes(model));
		cJSON_AddNumberToObject(o, "factor_bytes", (double)finfo.memory_bytes);
		cJSON_AddNumberToObject(o, "polygons_triangulated", (double)ref.polygons_triangulated);
		char *s = cJSON_PrintUnformatted(o);
		if (!s)
			die(1, "out of memory");
		printf("%s\n", s);
		cJSON_free(s);
		cJSON_Delete(o);
		if (fflush(stdout) != 0)
			die(1, "stdout: write error: %s", strerror(errno));
	}

	meshik_solver_destroy(solver);
	meshik_model_release(model);
	meshik_mesh_free(&ref);
	free(ex);
	free(ex_pos);
	free(examples);
	free(hv);
	free(hp);
	free(x);
	free(w);
	return 0;
}
