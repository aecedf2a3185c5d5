/*
 * redpool.c - one helper thread per reduced model for the per-frame work
 * that grows with the mesh or the proxies (the pose x = M q, the sums over
 * the proxies, the products with S): "threaded if idle".
 *
 * A job is n chunks, claimed one at a time by the caller and the helper
 * through one atomic ticket (generation, chunk count, next chunk): whoever claims a
 * chunk runs it, and the caller returns when all are done. The caller never
 * waits for the helper to start: when the helper has no core (a loaded
 * machine) the caller just runs every chunk itself, and a caller that finds
 * the helper busy with another session's job (trylock) does the same. So
 * the helper only ever takes work that would otherwise wait. A claimed
 * chunk is the only thing waited for, so chunks are kept small.
 */
#include "reduced.h"

#include <pthread.h>
#include <sched.h>
#include <stdlib.h>

struct mk_redpool {
	pthread_t thread;
	pthread_mutex_t busy;    /* held by the caller of a job, for the job */
	pthread_mutex_t wm;      /* with wake: the helper's sleep */
	pthread_cond_t wake;
	int quit;                /* under wm */
	unsigned long long gen_seen; /* under wm: the last generation the helper was woken for */
	_Atomic unsigned long long ticket;
	atomic_size_t finished;  /* chunks the helper finished of the current job */
	/* the job of the ticket's generation (written before the ticket) */
	_Atomic(mk_redpool_fn) fn;
	_Atomic(void *) arg;
};

/* The ticket: generation (24 bits), the job's chunk count (20) and the next
 * chunk to claim (20). The count is in it so that a claim never compares a
 * job's next chunk with another job's count. */
#define T_BITS 20
#define T_MASK ((1ull << T_BITS) - 1)

/* Claims the next chunk of generation gen: its index, or T_MASK + 1 when
 * none is left (or the job is another generation's). */
static size_t claim(mk_redpool *p, unsigned long long gen)
{
	unsigned long long t = atomic_load(&p->ticket);
	for (;;) {
		const unsigned long long next = t & T_MASK, n = (t >> T_BITS) & T_MASK;
		if ((t >> (2 * T_BITS)) != gen || next >= n) return (size_t)T_MASK + 1;
		if (atomic_compare_exchange_weak(&p->ticket, &t, t + 1)) return (size_t)next;
	}
}

static void *helper(void *arg)
{
	mk_redpool *p = arg;
	pthread_mutex_lock(&p->wm);
	for (;;) {
		unsigned long long gen = atomic_load(&p->ticket) >> (2 * T_BITS);
		while (!p->quit && gen == p->gen_seen) {
			pthread_cond_wait(&p->wake, &p->wm);
			gen = atomic_load(&p->ticket) >> (2 * T_BITS);
		}
		if (p->quit) break;
		p->gen_seen = gen;
		pthread_mutex_unlock(&p->wm);
		/* fn and arg are read after a claim succeeded: while a chunk of
		 * gen is claimed and not finished, the caller cannot start
		 * another job */
		size_t c;
		while ((c = claim(p, gen)) <= T_MASK) {
			mk_redpool_fn fn = atomic_load(&p->fn);
			fn(atomic_load(&p->arg), c);
			atomic_fetch_add(&p->finished, 1);
		}
		pthread_mutex_lock(&p->wm);
	}
	pthread_mutex_unlock(&p->wm);
	return NULL;
}

mk_redpool *mk_redpool_create(void)
{
	mk_redpool *p = calloc(1, sizeof *p);
	if (!p) return NULL;
	pthread_mutex_init(&p->busy, NULL);
	pthread_mutex_init(&p->wm, NULL);
	pthread_cond_init(&p->wake, NULL);
	atomic_init(&p->ticket, 0);
	atomic_init(&p->finished, 0);
	if (pthread_create(&p->thread, NULL, helper, p) != 0) {
		pthread_mutex_destroy(&p->busy); pthread_mutex_destroy(&p->wm); pthread_cond_destroy(&p->wake);
		free(p);
		return NULL;
	}
	return p;
}

void mk_redpool_destroy(mk_redpool *p)
{
	if (!p) return;
	pthread_mutex_lock(&p->wm);
	p->quit = 1;
	pthread_cond_signal(&p->wake);
	pthread_mutex_unlock(&p->wm);
	pthread_join(p->thread, NULL);
	pthread_mutex_destroy(&p->busy); pthread_mutex_destroy(&p->wm); pthread_cond_destroy(&p->wake);
	free(p);
}

void mk_redpool_run(mk_redpool *p, size_t n, mk_redpool_fn fn, void *arg)
{
	if (!p || n < 2 || n > T_MASK || pthread_mutex_trylock(&p->busy) != 0) {
		for (size_t c = 0; c < n; c++) fn(arg, c);
		return;
	}
	atomic_store(&p->fn, fn);
	atomic_store(&p->arg, arg);
	atomic_store(&p->finished, 0);
	const unsigned long long gen = ((atomic_load(&p->ticket) >> (2 * T_BITS)) + 1) & 0xffffffull;
	atomic_store(&p->ticket, gen << (2 * T_BITS) | (unsigned long long)n << T_BITS); /* publishes fn and arg */
	pthread_mutex_lock(&p->wm);
	pthread_cond_signal(&p->wake);
	pthread_mutex_unlock(&p->wm);
	size_t c, mine = 0;
	while ((c = claim(p, gen)) <= T_MASK) {
		fn(arg, c);
		mine++;
	}
	/* the helper's claimed chunks, if any, finish soon (they are small) */
	while (atomic_load(&p->finished) + mine < n) sched_yield();
	pthread_mutex_unlock(&p->busy);
}
