/*
 * workspace.c - a solve's work space, and the threads that share a solve.
 *
 * A posing session keeps only what defines it (handles, weights, pose, the
 * factor and the small Gauss-Newton matrix in w); everything a solve needs
 * while it runs lives here, so a daemon holds one work space per worker
 * thread instead of one per session. Buffers grow to the largest model
 * served and are kept: a fresh allocation per solve would cost page
 * faults, which on a virtual machine are not cheap.
 *
 * Threads: a work space may start up to `threads - 1` helper threads, on
 * the first solve that is allowed more than one (meshik_workspace_set_threads).
 * mk_ws_parallel splits a job into n parts; the sweeps split triangles and
 * vertices by part index, and each part sums into its own buffer, so no two
 * parts write the same memory. Parts are claimed, not assigned: the calling
 * thread runs every part that no helper has taken, so a helper the kernel
 * has descheduled (a loaded machine) delays nobody. Each part's output
 * depends on its index only, so the answer is the same bit for bit
 * whichever thread ran it.
 */
#include "core.h"
#include "regions.h"

#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef struct helper_arg {
	meshik_workspace *ws;
	int tid;
} helper_arg;

/* A job is a few hundred microseconds, and a frame hands out about ten:
 * waking a thread blocked on a condition variable costs tens of
 * microseconds on a virtual machine, so both sides spin for a while first
 * (about 100 us), then block. */
#define MK_SPINS 20000

static inline void cpu_relax(void)
{
#if defined(__x86_64__) || defined(__i386__)
	__builtin_ia32_pause();
#endif
}

/* The claim word: generation, part count, next part. */
#define CLAIM_GEN(v) ((unsigned long)(v) >> 32)
#define CLAIM_PARTS(v) ((int)(((v) >> 16) & 0xffff))
#define CLAIM_NEXT(v) ((int)((v) & 0xffff))

static double thread_cpu_ms(void)
{
	struct timespec t;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
	return 1e3 * (double)t.tv_sec + 1e-6 * (double)t.tv_nsec;
}

/* Runs parts of the job of generation gen until none is left unclaimed;
 * returns how many it ran. The job's fields are read after a successful
 * claim: the job cannot be replaced while one of its parts is outstanding.
 * A helper notes when its part took clearly longer in wall time than in
 * CPU time: the kernel took the core away (a loaded machine). */
static int run_parts(meshik_workspace *ws, unsigned long gen, int helper)
{
	for (int ran = 0;; ran++) {
		unsigned long v = atomic_load(&ws->claim);
		if (CLAIM_GEN(v) != gen || CLAIM_NEXT(v) >= CLAIM_PARTS(v))
			return ran;
		if (!atomic_compare_exchange_weak(&ws->claim, &v, v + 1)) {
			ran--;
			continue;
		}
		mk_thread_job job = ws->job;
		double wall0 = helper ? mk_now_ms() : 0, cpu0 = helper ? thread_cpu_ms() : 0;
		job.fn(job.ctx, CLAIM_NEXT(v), CLAIM_PARTS(v));
		if (helper) {
			double cpu = thread_cpu_ms() - cpu0, wall = mk_now_ms() - wall0;
			if (wall > 1.5 * cpu + 0.05) atomic_store(&ws->descheduled, 1);
		}
		if (atomic_fetch_sub(&ws->pending, 1) == 1) {
			pthread_mutex_lock(&ws->lock);
			pthread_cond_signal(&ws->done);
			pthread_mutex_unlock(&ws->lock);
		}
	}
}

static void *helper_main(void *arg)
{
	helper_arg *h = arg;
	meshik_workspace *ws = h->ws;
	free(h);
	unsigned long seen = 0;
	for (;;) {
		for (int spin = 0; spin < MK_SPINS && CLAIM_GEN(atomic_load(&ws->claim)) == seen; spin++)
			cpu_relax();
		if (CLAIM_GEN(atomic_load(&ws->claim)) == seen) {
			pthread_mutex_lock(&ws->lock);
			atomic_fetch_add(&ws->sleepers, 1);
			while (CLAIM_GEN(atomic_load(&ws->claim)) == seen && !ws->stopping)
				pthread_cond_wait(&ws->go, &ws->lock);
			atomic_fetch_sub(&ws->sleepers, 1);
			int stop = ws->stopping;
			pthread_mutex_unlock(&ws->lock);
			if (stop) break;
		}
		seen = CLAIM_GEN(atomic_load(&ws->claim));
		run_parts(ws, seen, 1);
	}
	return NULL;
}

/* Starts the helpers once; on failure the work space runs single-threaded. */
static void start_helpers(meshik_workspace *ws)
{
	if (ws->helpers_started || ws->threads < 2)
		return;
	ws->helpers = calloc((size_t)ws->threads - 1, sizeof *ws->helpers);
	if (!ws->helpers) {
		ws->threads = 1;
		return;
	}
	int started = 0;
	for (int t = 1; t < ws->threads; t++) {
		helper_arg *h = malloc(sizeof *h);
		if (h) { h->ws = ws; h->tid = t; }
		if (!h || pthread_create(&ws->helpers[t - 1], NULL, helper_main, h) != 0) {
			free(h);
			break;
		}
		started++;
	}
	ws->helpers_started = started;
	ws->threads = started + 1;
	if (ws->use > ws->threads) ws->use = ws->threads;
}

void mk_split(size_t count, int tid, int n, size_t *lo, size_t *hi)
{
	*lo = count * (size_t)tid / (size_t)n;
	*hi = count * (size_t)(tid + 1) / (size_t)n;
}

/* A helper whose part was descheduled (run_parts) holds the whole job: on
 * a loaded machine the horse's drag frames took 4x longer with two threads
 * than with one beside two busy processes. After two such jobs in a row
 * the calling thread runs the next MK_SOLO_JOBS jobs alone, every part in
 * turn, then tries the helpers again. The parts are the same, so the
 * answer is too. */
#define MK_SOLO_JOBS 64

static void note_lateness(meshik_workspace *ws)
{
	if (atomic_load(&ws->descheduled)) {
		if (++ws->late >= 2) {
			ws->solo = MK_SOLO_JOBS;
			ws->late = 0;
		}
	} else {
		ws->late = 0;
	}
}

void mk_ws_parallel(meshik_workspace *ws, void (*fn)(void *, int, int), void *ctx)
{
	if (ws->use > 1) start_helpers(ws);
	int n = ws->use < ws->threads ? ws->use : ws->threads;
	if (n <= 1) {
		fn(ctx, 0, 1);
		return;
	}
	if (ws->solo > 0) {
		ws->solo--;
		for (int part = 0; part < n; part++) fn(ctx, part, n);
		return;
	}
	ws->job.fn = fn;
	ws->job.ctx = ctx;
	atomic_store(&ws->pending, n);
	atomic_store(&ws->descheduled, 0);
	unsigned long gen = CLAIM_GEN(atomic_load(&ws->claim)) + 1;
	atomic_store(&ws->claim, gen << 32 | (unsigned long)n << 16); /* publishes the job (seq_cst) */
	if (atomic_load(&ws->sleepers) > 0) {
		pthread_mutex_lock(&ws->lock);
		pthread_cond_broadcast(&ws->go);
		pthread_mutex_unlock(&ws->lock);
	}
	run_parts(ws, gen, 0);
	for (int spin = 0; spin < MK_SPINS && atomic_load(&ws->pending) > 0; spin++)
		cpu_relax();
	if (atomic_load(&ws->pending) > 0) {
		pthread_mutex_lock(&ws->lock);
		while (atomic_load(&ws->pending) > 0)
			pthread_cond_wait(&ws->done, &ws->lock);
		pthread_mutex_unlock(&ws->lock);
	}
	note_lateness(ws);
}

meshik_workspace *meshik_workspace_create(int threads, meshik_error *err)
{
	if (threads < 1 || threads > 256) {
		meshik_fail(err, MESHIK_EINVAL, "a work space needs 1 to 256 threads, not %d", threads);
		return NULL;
	}
	meshik_workspace *ws = calloc(1, sizeof *ws);
	if (!ws) {
		meshik_fail(err, MESHIK_ENOMEM, "out of memory");
		return NULL;
	}
	ws->threads = ws->use = threads;
	pthread_mutex_init(&ws->lock, NULL);
	pthread_cond_init(&ws->go, NULL);
	pthread_cond_init(&ws->done, NULL);
	mk_cholmod_start(&ws->c);
	meshik_ok(err);
	return ws;
}

static void free_buffers(meshik_workspace *ws)
{
	cholmod_dense **d[] = {&ws->B3, &ws->Bk};
	for (size_t i = 0; i < sizeof d / sizeof d[0]; i++)
		if (*d[i]) cholmod_free_dense(d[i], &ws->c);
	for (int t = 0; t < 3; t++)
		if (ws->tc_started & (1 << t)) {
			cholmod_dense **e[] = {&ws->X3[t], &ws->Y3[t], &ws->E3[t], &ws->Xk[t], &ws->Yk[t], &ws->Ek[t]};
			for (int i = 0; i < 6; i++)
				if (*e[i]) cholmod_free_dense(e[i], &ws->tc[t]);
		}
	meshik_model_release(ws->cache_model);
	ws->cache_model = NULL;
	free(ws->cache_w); free(ws->tri_cache); free(ws->bres);
	ws->cache_w = ws->tri_cache = ws->bres = NULL;
	free(ws->acc); free(ws->rows); free(ws->pos[0]); free(ws->pos[1]); free(ws->bfix); free(ws->cval); free(ws->fixed);
	free(ws->tri_buf); free(ws->partial); free(ws->kcol);
	ws->kcol = NULL;
	ws->acc = ws->rows = ws->pos[0] = ws->pos[1] = ws->bfix = ws->cval = ws->tri_buf = ws->partial = NULL;
	ws->fixed = NULL;
	ws->cap_nv = ws->cap_nt = ws->cap_ne = ws->cap_k = 0;
	ws->bytes = 0;
}

void meshik_workspace_destroy(meshik_workspace *ws)
{
	if (!ws) return;
	if (ws->helpers_started) {
		pthread_mutex_lock(&ws->lock);
		ws->stopping = 1;
		pthread_cond_broadcast(&ws->go);
		pthread_mutex_unlock(&ws->lock);
		for (int t = 0; t < ws->helpers_started; t++) pthread_join(ws->helpers[t], NULL);
	}
	free(ws->helpers);
	free_buffers(ws);
	for (int t = 0; t < 3; t++)
		if (ws->tc_started & (1 << t)) cholmod_finish(&ws->tc[t]);
	cholmod_finish(&ws->c);
	pthread_mutex_destroy(&ws->lock);
	pthread_cond_destroy(&ws->go);
	pthread_cond_destroy(&ws->done);
	free(ws);
}

void meshik_workspace_set_threads(meshik_workspace *ws, int threads)
{
	if (!ws) return;
	if (threads < 1) threads = 1;
	ws->use = threads;
}

int meshik_workspace_threads(const meshik_workspace *ws) { return ws ? ws->threads : 0; }

size_t meshik_workspace_memory_bytes(const meshik_workspace *ws) { return ws ? ws->bytes : 0; }

/* Per-thread triangle scratch: one block's Jacobian (9 ne x 4 lanes) and
 * the full iteration's chunk of rows (MK_CHUNK triangles x 9 rows x
 * (ne + 1)); the gradient sweep's sums (4 ne) fit in it too. */
#define MK_CHUNK 256

/* The dense blocks are sized for the largest model; CHOLMOD wants this
 * model's exact shape (nzmax stays). */
static void shape_blocks(meshik_workspace *ws, const meshik_model *m, size_t nw)
{
	ws->B3->nrow = ws->B3->d = m->nv;
	ws->B3->ncol = 3; /* 4 while a frame solves for its pose response too */
	ws->Bk->nrow = ws->Bk->d = m->nv;
	ws->Bk->ncol = 3 * (nw + 1);
}

int mk_ws_reserve(meshik_workspace *ws, const meshik_model *m)
{
	return mk_ws_reserve_nw(ws, m, m->ne);
}

/* nw weight unknowns: ne for the paper, K ne with regions (regions.h);
 * the "ne" below is nw (the per-example scratch is sized for nw >= ne). */
int mk_ws_reserve_nw(meshik_workspace *ws, const meshik_model *m, size_t nw)
{
	size_t nv = m->nv, nt = m->nt, ne = nw, k = 3 * (ne + 1);
	int T = ws->threads;
	if (nv <= ws->cap_nv && nt <= ws->cap_nt && ne <= ws->cap_ne && k <= ws->cap_k) {
		shape_blocks(ws, m, nw);
		return 0;
	}
	nv = nv > ws->cap_nv ? nv : ws->cap_nv;
	nt = nt > ws->cap_nt ? nt : ws->cap_nt;
	ne = ne > ws->cap_ne ? ne : ws->cap_ne;
	k = 3 * (ne + 1);
	free_buffers(ws);
	/* with regions (nw = K ne_model) this also holds regsweep.c's lane
	 * weights and dense phi of a block (4 ne_model + 4 K <= 4 nw + 4) */
	size_t each = 36 * ne + (size_t)MK_CHUNK * 9 * (ne + 1) + 4 * ne + 4;
	/* the largest blocks (acc, rows, tri_cache), touched first by a cold pose (memory.c) */
	ws->acc = mk_big_alloc((size_t)T * nv * k * sizeof(double));
	ws->rows = mk_big_alloc(nv * k * sizeof(double));
	ws->pos[0] = malloc(3 * nv * sizeof(double));
	ws->pos[1] = malloc(3 * nv * sizeof(double));
	ws->bfix = malloc(3 * nv * sizeof(double));
	ws->cval = malloc(3 * nv * sizeof(double));
	ws->fixed = malloc(nv);
	ws->tri_buf = malloc((size_t)T * each * sizeof(double));
	ws->partial = malloc((size_t)T * (2 + ne + ne * ne) * sizeof(double));
	ws->tri_buf_each = each;
	ws->cache_w = malloc(ne * sizeof(double));
	ws->kcol = malloc(k * sizeof *ws->kcol);
	/* linear: f (9 per triangle); nonlinear: v, the exp coefficients and
	 * S (sweep.c: 16 per lane of a block; regsweep.c: 7) */
	ws->tri_cache = mk_big_alloc(16 * (nt + MK_LANES) * sizeof(double));
	ws->bres = malloc(3 * nv * sizeof(double));
	for (int t = 0; t < 3; t++)
		if (!(ws->tc_started & (1 << t))) {
			mk_cholmod_start(&ws->tc[t]);
			ws->tc_started |= 1 << t;
		}
	ws->B3 = cholmod_allocate_dense(nv, 4, nv, CHOLMOD_REAL, &ws->c);
	ws->Bk = cholmod_allocate_dense(nv, k, nv, CHOLMOD_REAL, &ws->c);
	if (!ws->acc || !ws->rows || !ws->pos[0] || !ws->pos[1] || !ws->bfix || !ws->cval || !ws->fixed || !ws->tri_buf ||
	    !ws->partial || !ws->B3 || !ws->Bk || !ws->cache_w || !ws->tri_cache || !ws->bres || !ws->kcol) {
		free_buffers(ws);
		return -1;
	}
	ws->cap_nv = nv; ws->cap_nt = nt; ws->cap_ne = ne; ws->cap_k = k;
	shape_blocks(ws, m, nw);
	ws->bytes = sizeof *ws + ((size_t)T * nv * k + nv * k + 12 * nv + (size_t)T * each +
	                          (size_t)T * (2 + ne + ne * ne) + ne + 16 * (nt + MK_LANES) + 4 * nv) * sizeof(double) + nv +
	            2 * (size_t)(3 + k) * nv * sizeof(double) * 2;
	return 0;
}

int mk_ws_cache_holds(const meshik_workspace *ws, const meshik_model *m, int mode, const double *w)
{
	return ws->cache_model == m && ws->cache_mode == mode && memcmp(ws->cache_w, w, m->ne * sizeof(double)) == 0;
}
