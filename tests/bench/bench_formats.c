/*
 * bench_formats.c - the pose formats of issue 4 on a real mesh: bytes per
 * frame and encode time per frame for JSON, float32, quant16 (the compact
 * streaming frame) and Draco at 11, 14 and 16 bits, beside the solver's
 * drag-frame time on the same mesh.
 *
 * usage: bench_formats DATA_DIR NAME OUT_DIR [REPS]
 *
 * The frame is a real solved pose, not the reference: the model is
 * DATA_DIR/NAME/reference.obj with poses/01..04.obj as examples (the
 * paper's horse row), ten handles spread over the mesh by farthest-point
 * sampling are put at their positions in poses/02.obj, and one nonlinear
 * meshik_solver_solve gives the positions. Each format is then encoded REPS
 * times (default 30) by the project's own encoders, the way meshikd builds
 * the message (server/meshikd/ep_mesh.c, meshin.c), allocation included:
 *   json     the PUT .../handles JSON answer ({"seq",...,"weights",
 *            "positions"}), built as ep_mesh.c does with mmsg_buf and
 *            mmsg_json_doubles(MMSG_PREC_DOUBLE): 17 significant digits;
 *   float32  mframe_encode_float32 (a whole MIKP frame);
 *   quant16  mframe_encode_quant16_session over the session box, as
 *            meshikd sends it: mframe_session_box of the model's bounds
 *            (meshik_model_bounds grown by 25% of the largest extent),
 *            announced once in the welcome; a pose inside it is sent
 *            without a box, delta coded (1..3 bytes a coordinate), one
 *            outside it (or whose deltas would be longer) with its own box
 *            and 6 bytes a vertex (meta "quant16_layout" says which);
 *   dracoB   doubles -> float32, mdraco_encode_point_cloud (a sequential cloud,
 *            point i = vertex i, B bits), wrapped in a MIKP frame of
 *            format 2, as meshikd's WebSocket draco frame.
 * The median encode time is reported, wall clock and thread CPU time. Then ten drag frames (the first
 * handle moved by 0.2% of the box diagonal each time, one warm-started
 * solve each) give the solver's frame time.
 *
 * Writes, for tests/bench/decode_formats.mjs (which decodes them in Node
 * and checks each against the original within the format's bound):
 *   OUT_DIR/NAME.<format>.bin    one encoded frame per format;
 *   OUT_DIR/NAME.positions.f64   the solved positions, float64 LE;
 *   OUT_DIR/NAME.meta.json       counts, sizes, encode and solve times,
 *                                each format's error bound, the session
 *                                box ("quant_box") a boxless quant16
 *                                frame is decoded with.
 * Prints a one-line summary on stderr. Exit status 0, or 1 on any failure.
 */
#include "meshik.h"
#include "bench_util.h"
#include "mdraco.h"
#include "mframe.h"
#include "mmsg.h"

#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { EXAMPLES = 4, HANDLES = 10, DRAG_FRAMES = 10, MAX_REPS = 1000 };

static void die(const char *what, const char *why)
{
	fprintf(stderr, "bench_formats: %s: %s\n", what, why);
	exit(1);
}

/* One encoded frame: a malloc'd buffer the caller frees. */
typedef struct frame {
	void *data;
	size_t size;
} frame;

/* What every encoder gets. */
typedef struct bench_input {
	const meshik_model *model;
	const double *positions;      /* 3 * vertex_count */
	const double *weights;
	const meshik_solve_stats *stats;
	size_t vertex_count, triangle_count, example_count;
	double box_min[3], box_max[3];
	mframe_box quant_box;         /* the session box (mframe_session_box) */
} bench_input;

/* The PUT .../handles JSON answer, as server/meshikd/ep_mesh.c builds it. */
static frame encode_json(const bench_input *in)
{
	mmsg_buf b = {0};
	char num[160];
	int k = snprintf(num, sizeof num,
	                 "{\"seq\":%llu,\"pose\":%llu,\"iterations\":%d,\"converged\":%s,"
	                 "\"residual\":%.17g,\"solve_ms\":%.3f,\"factor\":",
	                 1ull, 1ull, in->stats->iterations, in->stats->converged ? "true" : "false",
	                 in->stats->residual, in->stats->solve_ms);
	mmsg_buf_append(&b, num, (size_t)k);
	mmsg_json_string(&b, "reused");
	mmsg_buf_append(&b, ",\"weights\":", 11);
	mmsg_json_doubles(&b, in->weights, in->example_count, MMSG_PREC_DOUBLE);
	mmsg_buf_append(&b, ",\"positions\":", 13);
	mmsg_json_doubles(&b, in->positions, 3 * in->vertex_count, MMSG_PREC_DOUBLE);
	mmsg_buf_append(&b, "}", 1);
	if (b.failed)
		die("json", "out of memory");
	frame f = {b.data, b.len};
	return f;
}

static frame encode_float32(const bench_input *in)
{
	size_t size = MFRAME_HEADER_SIZE + mframe_payload_size(MFRAME_FLOAT32, in->vertex_count);
	uint8_t *buf = malloc(size);
	if (!buf)
		die("float32", "out of memory");
	long long n = mframe_encode_float32(buf, size, 1, in->positions, in->vertex_count);
	if (n <= 0)
		die("float32", mframe_strerror((int)n));
	frame f = {buf, (size_t)n};
	return f;
}

static frame encode_quant16(const bench_input *in)
{
	size_t size = MFRAME_HEADER_SIZE + mframe_payload_size(MFRAME_QUANT16, in->vertex_count);
	uint8_t *buf = malloc(size);
	if (!buf)
		die("quant16", "out of memory");
	long long n = mframe_encode_quant16_session(buf, size, 1, in->positions, in->vertex_count,
	                                            &in->quant_box);
	if (n <= 0)
		die("quant16", mframe_strerror((int)n));
	frame f = {buf, (size_t)n};
	return f;
}

static frame encode_draco(const bench_input *in, int bits)
{
	size_t nv = in->vertex_count;
	float *p = malloc(3 * nv * sizeof *p);
	if (!p)
		die("draco", "out of memory");
	for (size_t i = 0; i < 3 * nv; i++)
		p[i] = (float)in->positions[i];
	void *enc = NULL;
	size_t enc_len = 0;
	char msg[256];
	if (mdraco_encode_point_cloud(p, (uint32_t)nv, NULL, bits, &enc, &enc_len, msg, sizeof msg) != MDRACO_OK)
		die("draco", msg);
	free(p);
	uint8_t *buf = malloc(MFRAME_HEADER_SIZE + enc_len);
	if (!buf)
		die("draco", "out of memory");
	mframe_header h = {MFRAME_VERSION, MFRAME_DRACO, 0, 1, (uint32_t)nv};
	mframe_header_encode(buf, &h);
	memcpy(buf + MFRAME_HEADER_SIZE, enc, enc_len);
	mdraco_free(enc);
	frame f = {buf, MFRAME_HEADER_SIZE + enc_len};
	return f;
}

typedef struct format_def {
	const char *name;
	int bits; /* Draco only */
} format_def;

static const format_def FORMATS[] = {
	{"json", 0}, {"float32", 0}, {"quant16", 0}, {"draco11", 11}, {"draco14", 14}, {"draco16", 16},
};
enum { FORMAT_COUNT = sizeof FORMATS / sizeof FORMATS[0] };

static frame encode(const bench_input *in, const format_def *f)
{
	if (!strcmp(f->name, "json"))
		return encode_json(in);
	if (!strcmp(f->name, "float32"))
		return encode_float32(in);
	if (!strcmp(f->name, "quant16"))
		return encode_quant16(in);
	return encode_draco(in, f->bits);
}

static void write_file(const char *path, const void *data, size_t size)
{
	FILE *fp = fopen(path, "wb");
	if (!fp || fwrite(data, 1, size, fp) != size || fclose(fp))
		die(path, "cannot write");
}

static float rd_f32(const uint8_t *p)
{
	float f;
	memcpy(&f, p, 4); /* little-endian host */
	return f;
}

int main(int argc, char **argv)
{
	if (argc < 4) {
		fprintf(stderr, "usage: bench_formats DATA_DIR NAME OUT_DIR [REPS]\n");
		return 2;
	}
	const char *dir = argv[1], *name = argv[2], *out = argv[3];
	int reps = argc > 4 ? atoi(argv[4]) : 30;
	if (reps < 1 || reps > MAX_REPS)
		die("REPS", "must be 1..1000");
	char path[4096];
	meshik_error err;
	meshik_mesh ref, ex[EXAMPLES];
	snprintf(path, sizeof path, "%s/%s/reference.obj", dir, name);
	if (meshik_mesh_load(path, NULL, &ref, &err))
		die(path, err.message);
	const double *exp_[EXAMPLES];
	for (int i = 0; i < EXAMPLES; i++) {
		snprintf(path, sizeof path, "%s/%s/poses/%02d.obj", dir, name, i + 1);
		if (meshik_mesh_load(path, NULL, &ex[i], &err))
			die(path, err.message);
		exp_[i] = ex[i].positions;
	}
	meshik_model_desc d = {ref.vertex_count, ref.triangle_count, EXAMPLES, ref.positions,
	                       ref.triangles, exp_};
	meshik_model *m = meshik_model_create(&d, &err);
	if (!m)
		die("model", err.message);
	size_t nv = ref.vertex_count;

	/* Ten handles by farthest-point sampling from vertex 0, at their
	 * positions in poses/02.obj (example 2 of the model). */
	uint32_t hv[HANDLES];
	double hp[3 * HANDLES];
	double *dist = malloc(nv * sizeof *dist);
	if (!dist)
		die("handles", "out of memory");
	for (size_t v = 0; v < nv; v++)
		dist[v] = INFINITY;
	hv[0] = 0;
	for (size_t k = 1; k < HANDLES; k++) {
		const double *last = ref.positions + 3 * hv[k - 1];
		size_t best = 0;
		for (size_t v = 0; v < nv; v++) {
			const double *q = ref.positions + 3 * v;
			double dd = (q[0] - last[0]) * (q[0] - last[0]) + (q[1] - last[1]) * (q[1] - last[1]) +
			            (q[2] - last[2]) * (q[2] - last[2]);
			if (dd < dist[v])
				dist[v] = dd;
			if (dist[v] > dist[best])
				best = v;
		}
		hv[k] = (uint32_t)best;
	}
	free(dist);
	const double *target = ex[1].positions;
	for (size_t k = 0; k < HANDLES; k++)
		for (int a = 0; a < 3; a++)
			hp[3 * k + a] = target[3 * hv[k] + a];

	meshik_solver_options o;
	meshik_solver_options_default(&o);
	meshik_solver *s = meshik_solver_create(m, &o, &err);
	if (!s)
		die("solver", err.message);
	double *x = malloc(3 * nv * sizeof *x), *w = malloc(EXAMPLES * sizeof *w);
	if (!x || !w)
		die("solve", "out of memory");
	meshik_solve_stats st;
	if (meshik_solver_set_handles(s, hv, hp, HANDLES, &err) ||
	    meshik_solver_solve(s, x, w, &st, &err))
		die("solve", err.message);
	meshik_solve_stats frame_stats = st;

	bench_input in;
	memset(&in, 0, sizeof in);
	in.model = m;
	in.positions = x;
	in.weights = w;
	in.stats = &frame_stats;
	in.vertex_count = nv;
	in.triangle_count = ref.triangle_count;
	in.example_count = EXAMPLES;
	meshik_model_bounds(m, in.box_min, in.box_max);
	if (mframe_session_box(in.box_min, in.box_max, &in.quant_box) != MFRAME_OK)
		die("quant16", "the model's session box is beyond float32 range");
	size_t outside = 0, outside_quant = 0;
	double maxabs[3] = {0, 0, 0};
	for (size_t v = 0; v < nv; v++) {
		int out_v = 0;
		for (int a = 0; a < 3; a++) {
			double c = x[3 * v + a];
			out_v |= c < in.box_min[a] || c > in.box_max[a];
			outside_quant += c < in.quant_box.min[a] || c > in.quant_box.max[a];
			if (fabs(c) > maxabs[a])
				maxabs[a] = fabs(c);
		}
		outside += (size_t)out_v;
	}
	double maxabs_all = fmax(maxabs[0], fmax(maxabs[1], maxabs[2]));

	snprintf(path, sizeof path, "%s/%s.positions.f64", out, name);
	write_file(path, x, 3 * nv * sizeof *x);

	/* Encode each format REPS times (one warm-up first). */
	double times[MAX_REPS], cpu_times[MAX_REPS];
	double enc_ms[FORMAT_COUNT], enc_cpu_ms[FORMAT_COUNT];
	size_t bytes[FORMAT_COUNT];
	double bound[FORMAT_COUNT][3];
	int quant16_boxless = 0;
	for (int fi = 0; fi < FORMAT_COUNT; fi++) {
		frame f = encode(&in, &FORMATS[fi]);
		bytes[fi] = f.size;
		snprintf(path, sizeof path, "%s/%s.%s.bin", out, name, FORMATS[fi].name);
		write_file(path, f.data, f.size);
		/* Error bounds per axis against the original doubles; the Node
		 * decoders end in a Float32Array (except JSON: JS numbers are
		 * doubles), which adds up to 2^-24 |x| of rounding. */
		const double f32_round = ldexp(1.0, -24);
		for (int a = 0; a < 3; a++) {
			if (!strcmp(FORMATS[fi].name, "json"))
				bound[fi][a] = 0; /* 17 significant digits round-trip a double */
			else if (!strcmp(FORMATS[fi].name, "float32"))
				bound[fi][a] = f32_round * maxabs[a];
			else if (!strcmp(FORMATS[fi].name, "quant16")) {
				/* half a step of the box the frame used: the session
				 * box, or the frame's own (float32, rounded outward) */
				const uint8_t *box = (const uint8_t *)f.data + MFRAME_HEADER_SIZE;
				double lo, hi;
				quant16_boxless = ((const uint8_t *)f.data)[6] & MFRAME_FLAG_SESSION_BOX;
				if (quant16_boxless) {
					lo = in.quant_box.min[a];
					hi = in.quant_box.max[a];
				} else {
					lo = rd_f32(box + 4 * a);
					hi = rd_f32(box + 12 + 4 * a);
				}
				bound[fi][a] = (hi - lo) / 131070.0 + f32_round * maxabs[a];
			}
		}
		if (FORMATS[fi].bits) {
			float *p = malloc(3 * nv * sizeof *p);
			if (!p)
				die("bound", "out of memory");
			for (size_t i = 0; i < 3 * nv; i++)
				p[i] = (float)x[i];
			/* the shim's bound for the float32 input, plus double -> float32 */
			double b = mdraco_error_bound(p, (uint32_t)nv, FORMATS[fi].bits) + f32_round * maxabs_all;
			free(p);
			for (int a = 0; a < 3; a++)
				bound[fi][a] = b;
		}
		free(f.data);
		for (int r = 0; r < reps; r++) {
			double t0 = now_ms(), c0 = cpu_ms();
			f = encode(&in, &FORMATS[fi]);
			times[r] = now_ms() - t0;
			cpu_times[r] = cpu_ms() - c0;
			if (f.size != bytes[fi])
				die(FORMATS[fi].name, "frame size changed between repetitions");
			free(f.data);
		}
		enc_ms[fi] = median(times, reps);
		enc_cpu_ms[fi] = median(cpu_times, reps);
	}

	/* Drag frames: move the first handle, one warm-started solve each. */
	double lo[3], hi[3], diag = 0;
	meshik_model_bounds(m, lo, hi);
	for (int a = 0; a < 3; a++)
		diag += (hi[a] - lo[a]) * (hi[a] - lo[a]);
	diag = sqrt(diag);
	double drag[DRAG_FRAMES], drag_cpu[DRAG_FRAMES], drag_it[DRAG_FRAMES];
	for (int k = 0; k < DRAG_FRAMES; k++) {
		hp[0] += 0.002 * diag;
		double t0 = now_ms(), c0 = cpu_ms();
		if (meshik_solver_set_handles(s, hv, hp, HANDLES, &err) ||
		    meshik_solver_solve(s, NULL, NULL, &st, &err))
			die("drag", err.message);
		drag[k] = now_ms() - t0;
		drag_cpu[k] = cpu_ms() - c0;
		drag_it[k] = st.iterations;
	}
	double drag_ms = median(drag, DRAG_FRAMES), drag_cpu_ms = median(drag_cpu, DRAG_FRAMES);
	double drag_iterations = median(drag_it, DRAG_FRAMES);

	snprintf(path, sizeof path, "%s/%s.meta.json", out, name);
	FILE *fp = fopen(path, "w");
	if (!fp)
		die(path, "cannot write");
	fprintf(fp,
	        "{\"mesh\":\"%s\",\"vertices\":%zu,\"triangles\":%zu,\"examples\":%d,\"handles\":%d,"
	        "\"reps\":%d,\"frame_solve\":{\"iterations\":%d,\"converged\":%s,\"solve_ms\":%.3f},"
	        "\"drag_frame_ms\":%.3f,\"drag_frame_cpu_ms\":%.3f,\"drag_iterations\":%.1f,\"drag_frames\":%d,"
	        "\"box_min\":[%.17g,%.17g,%.17g],\"box_max\":[%.17g,%.17g,%.17g],"
	        "\"vertices_outside_box\":%zu,\"quant_box\":{\"min\":[%.17g,%.17g,%.17g],"
	        "\"max\":[%.17g,%.17g,%.17g]},\"coordinates_outside_quant_box\":%zu,"
	        "\"quant16_layout\":\"%s\",\"formats\":[",
	        name, nv, ref.triangle_count, EXAMPLES, HANDLES, reps, frame_stats.iterations,
	        frame_stats.converged ? "true" : "false", frame_stats.solve_ms, drag_ms, drag_cpu_ms, drag_iterations,
	        DRAG_FRAMES, in.box_min[0], in.box_min[1], in.box_min[2], in.box_max[0], in.box_max[1],
	        in.box_max[2], outside, (double)in.quant_box.min[0], (double)in.quant_box.min[1],
	        (double)in.quant_box.min[2], (double)in.quant_box.max[0], (double)in.quant_box.max[1],
	        (double)in.quant_box.max[2], outside_quant, quant16_boxless ? "session_box" : "own_box");
	for (int fi = 0; fi < FORMAT_COUNT; fi++)
		fprintf(fp,
		        "%s{\"name\":\"%s\",\"bits\":%d,\"file\":\"%s.%s.bin\",\"bytes\":%zu,"
		        "\"encode_ms\":%.4f,\"encode_cpu_ms\":%.4f,\"bound\":[%.9g,%.9g,%.9g]}",
		        fi ? "," : "", FORMATS[fi].name, FORMATS[fi].bits, name, FORMATS[fi].name, bytes[fi],
		        enc_ms[fi], enc_cpu_ms[fi], bound[fi][0], bound[fi][1], bound[fi][2]);
	fprintf(fp, "]}\n");
	if (fclose(fp))
		die(path, "cannot write");
	fprintf(stderr,
	        "bench_formats: %s: %zu vertices, frame solved in %d iterations; float32 %zu B, "
	        "quant16 %zu B (%s), draco14 %zu B (%.2f ms); drag frame %.1f ms\n",
	        name, nv, frame_stats.iterations, bytes[1], bytes[2],
	        quant16_boxless ? "over the session box" : "own box", bytes[4], enc_ms[4], drag_ms);

	meshik_solver_destroy(s);
	meshik_model_release(m);
	free(x);
	free(w);
	meshik_mesh_free(&ref);
	for (int i = 0; i < EXAMPLES; i++)
		meshik_mesh_free(&ex[i]);
	return 0;
}
