/*
 * cache.c - the factor cache: immutable, reference-counted factors shared
 * by sessions, keyed by (model, handle set, soft weight), LRU under
 * --cache-mb (DESIGN.md, "Factor cache").
 */
#include <stdlib.h>
#include <string.h>

#include "model.h"

typedef struct entry {
	uint64_t model;
	double soft_weight;
	size_t count;
	uint32_t *vertices; /* sorted */
	uint64_t hash;
	size_t bytes;
	meshik_factor *factor;
	struct entry *chain;
	struct entry *prev, *next; /* LRU: head = most recent */
} entry;

#define NBUCKETS 1024

struct mkd_cache {
	pthread_mutex_t lock;
	size_t cap, bytes, count;
	entry *buckets[NBUCKETS];
	entry *head, *tail;
	mkd_metrics *metrics;
};

static int cmp_u32(const void *a, const void *b)
{
	uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
	return x < y ? -1 : x > y;
}

static uint64_t key_hash(uint64_t model, double w, const uint32_t *v, size_t n)
{
	uint64_t h = 1469598103934665603ull;
	const unsigned char *p = (const unsigned char *)&model;
	for (size_t i = 0; i < sizeof model; i++)
		h = (h ^ p[i]) * 1099511628211ull;
	p = (const unsigned char *)&w;
	for (size_t i = 0; i < sizeof w; i++)
		h = (h ^ p[i]) * 1099511628211ull;
	p = (const unsigned char *)v;
	for (size_t i = 0; i < n * sizeof *v; i++)
		h = (h ^ p[i]) * 1099511628211ull;
	return h;
}

mkd_cache *mkd_cache_new(size_t cap_bytes, mkd_metrics *metrics)
{
	mkd_cache *c = calloc(1, sizeof *c);
	if (!c)
		return NULL;
	pthread_mutex_init(&c->lock, NULL);
	c->cap = cap_bytes;
	c->metrics = metrics;
	return c;
}

static void lru_unlink(mkd_cache *c, entry *e)
{
	if (e->prev)
		e->prev->next = e->next;
	else
		c->head = e->next;
	if (e->next)
		e->next->prev = e->prev;
	else
		c->tail = e->prev;
	e->prev = e->next = NULL;
}

static void lru_push_front(mkd_cache *c, entry *e)
{
	e->prev = NULL;
	e->next = c->head;
	if (c->head)
		c->head->prev = e;
	c->head = e;
	if (!c->tail)
		c->tail = e;
}

static void remove_entry(mkd_cache *c, entry *e)
{
	entry **pp = &c->buckets[e->hash % NBUCKETS];
	while (*pp && *pp != e)
		pp = &(*pp)->chain;
	if (*pp)
		*pp = e->chain;
	lru_unlink(c, e);
	c->bytes -= e->bytes;
	c->count--;
	meshik_factor_release(e->factor);
	free(e->vertices);
	free(e);
}

void mkd_cache_free(mkd_cache *c)
{
	if (!c)
		return;
	while (c->head)
		remove_entry(c, c->head);
	pthread_mutex_destroy(&c->lock);
	free(c);
}

static entry *find(mkd_cache *c, uint64_t model, double w, const uint32_t *sorted, size_t n,
                   uint64_t h)
{
	for (entry *e = c->buckets[h % NBUCKETS]; e; e = e->chain)
		if (e->hash == h && e->model == model && e->soft_weight == w && e->count == n &&
		    !memcmp(e->vertices, sorted, n * sizeof *sorted))
			return e;
	return NULL;
}

meshik_factor *mkd_cache_get(mkd_cache *c, uint64_t model_serial, const uint32_t *vertices,
                             size_t count, double soft_weight)
{
	uint32_t *sorted = malloc((count ? count : 1) * sizeof *sorted);
	if (!sorted)
		return NULL;
	memcpy(sorted, vertices, count * sizeof *sorted);
	qsort(sorted, count, sizeof *sorted, cmp_u32);
	uint64_t h = key_hash(model_serial, soft_weight, sorted, count);
	meshik_factor *f = NULL;
	pthread_mutex_lock(&c->lock);
	entry *e = find(c, model_serial, soft_weight, sorted, count, h);
	if (e) {
		lru_unlink(c, e);
		lru_push_front(c, e);
		f = meshik_factor_retain(e->factor);
	}
	pthread_mutex_unlock(&c->lock);
	free(sorted);
	atomic_fetch_add(f ? &c->metrics->cache_hits : &c->metrics->cache_misses, 1);
	return f;
}

void mkd_cache_put(mkd_cache *c, uint64_t model_serial, meshik_factor *factor)
{
	meshik_factor_info info;
	meshik_factor_get_info(factor, &info);
	if (info.memory_bytes > c->cap)
		return;
	entry *e = calloc(1, sizeof *e);
	if (!e)
		return;
	e->count = info.handle_count;
	e->vertices = malloc((e->count ? e->count : 1) * sizeof *e->vertices);
	if (!e->vertices) {
		free(e);
		return;
	}
	memcpy(e->vertices, meshik_factor_handles(factor), e->count * sizeof *e->vertices);
	e->model = model_serial;
	e->soft_weight = info.soft_weight;
	e->bytes = info.memory_bytes;
	e->hash = key_hash(model_serial, e->soft_weight, e->vertices, e->count);
	pthread_mutex_lock(&c->lock);
	entry *old = find(c, model_serial, e->soft_weight, e->vertices, e->count, e->hash);
	if (old) {
		lru_unlink(c, old);
		lru_push_front(c, old);
		pthread_mutex_unlock(&c->lock);
		free(e->vertices);
		free(e);
		return;
	}
	e->factor = meshik_factor_retain(factor);
	while (c->tail && c->bytes + e->bytes > c->cap) {
		remove_entry(c, c->tail);
		atomic_fetch_add(&c->metrics->cache_evictions, 1);
	}
	e->chain = c->buckets[e->hash % NBUCKETS];
	c->buckets[e->hash % NBUCKETS] = e;
	lru_push_front(c, e);
	c->bytes += e->bytes;
	c->count++;
	pthread_mutex_unlock(&c->lock);
	atomic_fetch_add(&c->metrics->cache_inserts, 1);
}

void mkd_cache_drop_model(mkd_cache *c, uint64_t model_serial)
{
	pthread_mutex_lock(&c->lock);
	entry *e = c->head;
	while (e) {
		entry *next = e->next;
		if (e->model == model_serial)
			remove_entry(c, e);
		e = next;
	}
	pthread_mutex_unlock(&c->lock);
}

void mkd_cache_stats(mkd_cache *c, size_t *entries, size_t *bytes, size_t *cap)
{
	pthread_mutex_lock(&c->lock);
	*entries = c->count;
	*bytes = c->bytes;
	*cap = c->cap;
	pthread_mutex_unlock(&c->lock);
}
