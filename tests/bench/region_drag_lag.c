/*
 * region_drag_lag.c - drag.py's horse drag in the library, with regions:
 * how many solves a frame takes and how far each frame's pose is from the
 * same frame converged (solver.c: region_drag_lag).
 *
 * usage: region_drag_lag DATA_DIR K [THREADS [FRAMES]]
 * build: cc -O2 -Iserver/meshik -Itests/bench -I/usr/include/suitesparse \
 *          tests/bench/region_drag_lag.c build/libmeshik.a -lcholmod -lopenblas -lm -pthread -o build/region_drag_lag
 * Loads DATA_DIR/horse with examples 01-04, the floor bench's 12 handles
 * (vertices 0, nv/12, ...) at their places in pose 05, and drags handle 0
 * as drag.py does (0.1 diag sin(2 pi f / 24), FRAMES frames, default 24).
 * A second solver runs the same drag and solves each frame's handles again
 * until a solve reports convergence: the converged frame. Prints per frame
 * the solves, the thread CPU time and the distance between the two poses
 * (largest vertex distance / bounding-box diagonal), then the median frame
 * time and solves over the frames after the first 4 (drag.py's), and the
 * mean and largest distance.
 */
#include "meshik.h"
#include "bench_util.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

static void load(const char *path, meshik_mesh *m)
{
	meshik_error err;
	if (meshik_mesh_load(path, NULL, m, &err)) {
		fprintf(stderr, "region_drag_lag: %s: %s\n", path, err.message);
		exit(1);
	}
}

static double max_dist(const double *a, const double *b, size_t nv)
{
	double m = 0;
	for (size_t v = 0; v < nv; v++) {
		double d = 0;
		for (int r = 0; r < 3; r++) d += (a[3 * v + r] - b[3 * v + r]) * (a[3 * v + r] - b[3 * v + r]);
		m = fmax(m, d);
	}
	return sqrt(m);
}

int main(int argc, char **argv)
{
	if (argc < 3) {
		fprintf(stderr, "usage: region_drag_lag DATA_DIR K [THREADS [FRAMES]]\n");
		return 2;
	}
	const int K = atoi(argv[2]), threads = argc > 3 ? atoi(argv[3]) : 1, frames = argc > 4 ? atoi(argv[4]) : 24;
	enum { NE = 4, NH = 12 };
	char path[4096];
	meshik_mesh ref, ex[NE], p5;
	snprintf(path, sizeof path, "%s/horse/reference.obj", argv[1]);
	load(path, &ref);
	for (int i = 0; i < NE; i++) {
		snprintf(path, sizeof path, "%s/horse/poses/%02d.obj", argv[1], i + 1);
		load(path, &ex[i]);
	}
	snprintf(path, sizeof path, "%s/horse/poses/05.obj", argv[1]);
	load(path, &p5);
	const double *exp_[NE];
	for (int i = 0; i < NE; i++) exp_[i] = ex[i].positions;
	meshik_model_desc d = {ref.vertex_count, ref.triangle_count, NE, ref.positions, ref.triangles, exp_};
	meshik_error err;
	meshik_model *m = meshik_model_create(&d, &err);
	if (!m) { fprintf(stderr, "region_drag_lag: %s\n", err.message); return 1; }
	const size_t nv = ref.vertex_count;
	uint32_t hv[NH];
	double hp[3 * NH], lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
	for (size_t k = 0; k < NH; k++) {
		hv[k] = (uint32_t)(k * (nv / NH));
		memcpy(hp + 3 * k, p5.positions + 3 * hv[k], 3 * sizeof(double));
	}
	for (size_t v = 0; v < nv; v++)
		for (int a = 0; a < 3; a++) {
			lo[a] = fmin(lo[a], ref.positions[3 * v + a]);
			hi[a] = fmax(hi[a], ref.positions[3 * v + a]);
		}
	const double diag = sqrt((hi[0] - lo[0]) * (hi[0] - lo[0]) + (hi[1] - lo[1]) * (hi[1] - lo[1]) +
	                         (hi[2] - lo[2]) * (hi[2] - lo[2]));
	meshik_solver_options o;
	meshik_solver_options_default(&o);
	o.regions = K;
	o.threads = threads;
	meshik_solver *s = meshik_solver_create(m, &o, &err), *c = meshik_solver_create(m, &o, &err);
	double *x = malloc(3 * nv * sizeof(double)), *xc = malloc(3 * nv * sizeof(double));
	double *fms = malloc((size_t)frames * sizeof(double)), *fit = malloc((size_t)frames * sizeof(double));
	meshik_solve_stats st, sc;
	int rc = meshik_solver_set_handles(s, hv, hp, NH, &err) | meshik_solver_solve(s, x, NULL, &st, &err) |
	         meshik_solver_set_handles(c, hv, hp, NH, &err) | meshik_solver_solve(c, xc, NULL, NULL, &err);
	if (rc) { fprintf(stderr, "region_drag_lag: %s\n", err.message); return 1; }
	printf("cold: %.1f ms, %d iterations (%d full)\n", st.solve_ms, st.iterations, st.full_iterations);
	const double start[3] = {hp[0], hp[1], hp[2]};
	double worst = 0, sum = 0;
	int n = 0;
	for (int f = 0; f < frames; f++) {
		double t = 0.1 * diag * sin(2 * M_PI * (f + 1) / 24);
		hp[0] = start[0] + t;
		hp[1] = start[1] + 0.5 * t;
		rc |= meshik_solver_set_handles(s, hv, hp, NH, &err);
		double c0 = cpu_ms();
		rc |= meshik_solver_solve(s, x, NULL, &st, &err);
		double ms = cpu_ms() - c0;
		rc |= meshik_solver_set_handles(c, hv, hp, NH, &err);
		for (int q = 0; q < 20; q++) {
			rc |= meshik_solver_solve(c, xc, NULL, &sc, &err);
			if (sc.converged) break;
		}
		if (rc) { fprintf(stderr, "region_drag_lag: %s\n", err.message); return 1; }
		double lag = max_dist(x, xc, nv) / diag;
		printf("frame %2d: %d solves (%d full), %.2f ms CPU, %.3g of the diagonal from the converged frame\n", f,
		       st.iterations, st.full_iterations, ms, lag);
		worst = fmax(worst, lag);
		sum += lag;
		if (f >= 4) { fms[n] = ms; fit[n++] = st.iterations; }
	}
	printf("K %d: median frame %.3f ms CPU, %.0f solves (frames 4 on); from the converged frames: mean %.3g, "
	       "worst %.3g of the diagonal\n", K, median(fms, n), median(fit, n), sum / frames, worst);
	return 0;
}
