/*
 * bench_solver.c - the solver library on the real pose sets, beside the
 * MeshIK paper's figures.
 *
 * usage: bench_solver DATA_DIR NAME EXAMPLES [FRAMES]
 * Loads DATA_DIR/NAME/reference.obj and the first EXAMPLES poses (poses/01.obj ...), picks
 * handles (the vertices extreme along +-x, +-y, +-z and a few spread by
 * farthest-point sampling), targets them half way to the last example's
 * positions, and measures: preprocessing, the full (simplicial LDL')
 * factorization, a cold solve, warm-started drag frames (median), a
 * handle added and one removed through CHOLMOD's Modify module against a
 * full refactorization, and solves on the modified (simplicial) factor.
 * Prints one JSON object per mesh on stdout.
 */
#include "meshik.h"
#include "bench_util.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static void die(const char *what, const meshik_error *e)
{
	fprintf(stderr, "bench_solver: %s: %s\n", what, e->message);
	exit(1);
}

int main(int argc, char **argv)
{
	if (argc < 4) {
		fprintf(stderr, "usage: bench_solver DATA_DIR NAME EXAMPLES [FRAMES]\n");
		return 2;
	}
	const char *dir = argv[1], *name = argv[2];
	int ne = atoi(argv[3]), frames = argc > 4 ? atoi(argv[4]) : 10;
	char path[4096];
	meshik_error err;
	meshik_mesh ref, ex[64];
	snprintf(path, sizeof path, "%s/%s/reference.obj", dir, name);
	double t0 = now_ms();
	if (meshik_mesh_load(path, NULL, &ref, &err)) die(path, &err);
	for (int i = 0; i < ne; i++) {
		snprintf(path, sizeof path, "%s/%s/poses/%02d.obj", dir, name, i + 1);
		if (meshik_mesh_load(path, NULL, &ex[i], &err)) die(path, &err);
	}
	double load_ms = now_ms() - t0;
	const double *exp_[64];
	for (int i = 0; i < ne; i++) exp_[i] = ex[i].positions;
	meshik_model_desc d = {ref.vertex_count, ref.triangle_count, (size_t)ne, ref.positions, ref.triangles, exp_};
	meshik_model *m = meshik_model_create(&d, &err);
	if (!m) die("model", &err);
	size_t nv = ref.vertex_count;

	/* handles: extremes along each axis, then farthest-point samples */
	uint32_t hv[32];
	size_t nh = 0;
	for (int ax = 0; ax < 3; ax++)
		for (int sgn = 0; sgn < 2; sgn++) {
			size_t best = 0;
			for (size_t v = 1; v < nv; v++) {
				double a = ref.positions[3 * v + ax], b = ref.positions[3 * best + ax];
				if (sgn ? a > b : a < b) best = v;
			}
			int dup = 0;
			for (size_t k = 0; k < nh; k++) dup |= hv[k] == best;
			if (!dup) hv[nh++] = (uint32_t)best;
		}
	while (nh < 10) {
		size_t best = 0;
		double bestd = -1;
		for (size_t v = 0; v < nv; v++) {
			double dmin = 1e300;
			for (size_t k = 0; k < nh; k++) {
				double dd = 0;
				for (int a = 0; a < 3; a++) {
					double t = ref.positions[3 * v + a] - ref.positions[3 * hv[k] + a];
					dd += t * t;
				}
				dmin = fmin(dmin, dd);
			}
			if (dmin > bestd) { bestd = dmin; best = v; }
		}
		hv[nh++] = (uint32_t)best;
	}
	const double *last = ex[ne - 1].positions;
	double hp[96];
	for (size_t k = 0; k < nh; k++)
		for (int a = 0; a < 3; a++)
			hp[3 * k + a] = 0.5 * (ref.positions[3 * hv[k] + a] + last[3 * hv[k] + a]);

	printf("{\"mesh\":\"%s\",\"vertices\":%zu,\"triangles\":%zu,\"examples\":%d,\"handles\":%zu,\"load_ms\":%.1f,"
	       "\"features_ms\":%.1f",
	       name, nv, ref.triangle_count, ne, nh, load_ms, meshik_model_preprocess_ms(m));
	for (int mode = 0; mode < 2; mode++) {
		meshik_solver_options o;
		meshik_solver_options_default(&o);
		o.mode = (meshik_mode)mode;
		meshik_solver *s = meshik_solver_create(m, &o, &err);
		meshik_solve_stats st;
		double *x = malloc(3 * nv * sizeof(double));
		if (meshik_solver_set_handles(s, hv, hp, nh, &err)) die("handles", &err);
		if (meshik_solver_solve(s, x, NULL, &st, &err)) die("solve", &err);
		meshik_factor_info fi;
		meshik_factor_get_info(meshik_solver_factor(s), &fi);
		double cold_ms = st.solve_ms - st.factor_ms, factor_ms = st.factor_ms, it_ms = st.iteration_ms;
		int cold_it = st.iterations;
		/* drag: move the first handle a little each frame */
		double *fms = malloc((size_t)frames * sizeof(double)), *fit = malloc((size_t)frames * sizeof(double));
		double span = 0;
		for (int a = 0; a < 3; a++) span = fmax(span, fabs(last[3 * hv[0] + a] - ref.positions[3 * hv[0] + a]));
		if (span == 0) span = 0.01;
		for (int f = 0; f < frames; f++) {
			hp[0] += 0.01 * span;
			meshik_solver_set_handles(s, hv, hp, nh, NULL);
			if (meshik_solver_solve(s, x, NULL, &st, &err)) die("drag", &err);
			fms[f] = st.solve_ms;
			fit[f] = st.iterations;
		}
		double drag_ms = median(fms, frames), drag_it = median(fit, frames);
		hp[0] -= 0.01 * span * frames;
		/* add one handle (rowdel) and remove it again (rowadd) via Modify:
		 * the first modification of a copy, then steady-state add/remove
		 * cycles */
		uint32_t hv2[33];
		double hp2[99];
		memcpy(hv2, hv, nh * sizeof *hv);
		memcpy(hp2, hp, 3 * nh * sizeof *hp);
		hv2[nh] = (uint32_t)(nv / 2);
		for (int a = 0; a < 3; a++) hp2[3 * nh + a] = ref.positions[3 * (nv / 2) + a];
		double t1 = now_ms();
		meshik_factor *fadd = meshik_factor_modify(meshik_solver_factor(s), hv2, nh + 1, &err);
		double first_ms = now_ms() - t1;
		if (!fadd) die("modify add", &err);
		enum { CYCLES = 8 };
		double add_v[CYCLES], rem_v[CYCLES];
		meshik_factor *cur = meshik_factor_retain(fadd);
		for (int k = 0; k < CYCLES; k++) {
			/* remove the extra handle (rowadd), then add another (rowdel) */
			t1 = now_ms();
			meshik_factor *g = meshik_factor_modify(cur, hv2, nh, &err);
			rem_v[k] = now_ms() - t1;
			if (!g) die("modify remove", &err);
			meshik_factor_release(cur);
			hv2[nh] = (uint32_t)((nv / 3 + (size_t)k * 997) % nv);
			int dup = 0;
			for (size_t q = 0; q < nh; q++) dup |= hv2[q] == hv2[nh];
			if (dup) hv2[nh] = (hv2[nh] + 1) % (uint32_t)nv;
			t1 = now_ms();
			cur = meshik_factor_modify(g, hv2, nh + 1, &err);
			add_v[k] = now_ms() - t1;
			if (!cur) die("modify add", &err);
			meshik_factor_release(g);
		}
		meshik_factor_release(cur);
		/* the same through a solver that owns its factor: in place, no copy */
		double ip_add[CYCLES], ip_rem[CYCLES];
		{
			meshik_solver *s2 = meshik_solver_create(m, &o, &err);
			meshik_solver_set_handles(s2, hv, hp, nh, NULL);
			meshik_solver_solve(s2, NULL, NULL, &st, NULL);
			for (int k = 0; k < CYCLES; k++) {
				hv2[nh] = (uint32_t)((nv / 5 + (size_t)k * 1009) % nv);
				int dup = 0;
				for (size_t q = 0; q < nh; q++) dup |= hv2[q] == hv2[nh];
				if (dup) hv2[nh] = (hv2[nh] + 1) % (uint32_t)nv;
				for (int a = 0; a < 3; a++) hp2[3 * nh + a] = ref.positions[3 * hv2[nh] + a];
				meshik_solver_set_handles(s2, hv2, hp2, nh + 1, NULL);
				if (meshik_solver_solve(s2, NULL, NULL, &st, &err)) die("in-place add", &err);
				ip_add[k] = st.factor_action == 1 ? st.factor_ms : NAN;
				meshik_solver_set_handles(s2, hv2, hp2, nh, NULL);
				if (meshik_solver_solve(s2, NULL, NULL, &st, &err)) die("in-place remove", &err);
				ip_rem[k] = st.factor_action == 1 ? st.factor_ms : NAN;
			}
			meshik_solver_destroy(s2);
		}
		/* the first in-place add, apart: it may grow L once */
		double ip_first = ip_add[0];
		double ip_add_ms = median(ip_add + 1, CYCLES - 1), ip_rem_ms = median(ip_rem, CYCLES);
		hv2[nh] = (uint32_t)(nv / 2);
		for (int a = 0; a < 3; a++) hp2[3 * nh + a] = ref.positions[3 * (nv / 2) + a];
		double add_ms = median(add_v, CYCLES), rem_ms = median(rem_v, CYCLES);
		t1 = now_ms();
		meshik_factor *ffull = meshik_factor_create(m, hv2, nh + 1, 0, &err);
		double full_ms = now_ms() - t1;
		if (!ffull) die("full", &err);
		/* solves on the modified factor */
		meshik_solver_set_handles(s, hv2, hp2, nh + 1, NULL);
		meshik_solver_use_factor(s, fadd, NULL);
		for (int f = 0; f < frames; f++) {
			hp2[0] += 0.01 * span;
			meshik_solver_set_handles(s, hv2, hp2, nh + 1, NULL);
			meshik_solver_solve(s, x, NULL, &st, NULL);
			fms[f] = st.iteration_ms;
		}
		double simp_it_ms = median(fms, frames);
		meshik_factor_info fa;
		meshik_factor_get_info(fadd, &fa);
		printf(",\"%s\":{\"factor_ms\":%.1f,\"factor_nnz\":%zu,\"factor_mb\":%.1f,\"cold_solve_ms\":%.1f,"
		       "\"cold_iterations\":%d,\"iteration_ms\":%.2f,\"drag_frame_ms\":%.2f,\"drag_iterations\":%.1f,"
		       "\"modify_first_ms\":%.2f,\"modify_add_ms\":%.2f,\"modify_remove_ms\":%.2f,\"refactor_ms\":%.1f,"
		       "\"inplace_first_ms\":%.2f,\"inplace_add_ms\":%.2f,\"inplace_remove_ms\":%.2f,"
		       "\"simplicial_iteration_ms\":%.2f,\"simplicial_mb\":%.1f}",
		       meshik_mode_name((meshik_mode)mode), factor_ms, fi.factor_nonzeros, fi.memory_bytes / 1e6, cold_ms,
		       cold_it, it_ms, drag_ms, drag_it, first_ms, add_ms, rem_ms, full_ms, ip_first, ip_add_ms, ip_rem_ms, simp_it_ms, fa.memory_bytes / 1e6);
		meshik_factor_release(fadd);
		meshik_factor_release(ffull);
		free(fms); free(fit); free(x);
		meshik_solver_destroy(s);
		fflush(stdout);
	}
	printf("}\n");
	meshik_model_release(m);
	meshik_mesh_free(&ref);
	for (int i = 0; i < ne; i++) meshik_mesh_free(&ex[i]);
	return 0;
}
