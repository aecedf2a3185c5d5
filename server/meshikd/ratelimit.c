/*
 * ratelimit.c - token buckets per client (--rate-limit, --rate-burst) in a
 * fixed 8-way set-associative table: an address flood costs no memory
 * (DESIGN.md, "Rate limits").
 */
#include <arpa/inet.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "util.h"

#define RL_WAYS 8
#define RL_KEY 48

typedef struct rl_entry {
	uint64_t hash;          /* 0: empty */
	double tokens;
	double last_ms;         /* last refill */
	uint64_t seen;          /* the set's tick when last used: the LRU order */
	char key[RL_KEY];
} rl_entry;

typedef struct rl_set {
	pthread_mutex_t lock;
	uint64_t tick;          /* counts the set's lookups (a clock without ties) */
	rl_entry way[RL_WAYS];
} rl_set;

struct mkd_ratelimit {
	double rate, burst;     /* tokens per ms, bucket size */
	size_t set_mask;        /* set count - 1 (a power of two) */
	uint64_t k0, k1;        /* SipHash key */
	atomic_ullong refused, evicted;
	rl_set *sets;
};

/* ------------------------------------------------------------------------ */
/* SipHash-2-4 (Aumasson, Bernstein 2012), 64-bit output.                    */
/* ------------------------------------------------------------------------ */

#define ROTL(x, b) (uint64_t)(((x) << (b)) | ((x) >> (64 - (b))))
#define SIPROUND                                                                 \
	do {                                                                         \
		v0 += v1; v1 = ROTL(v1, 13); v1 ^= v0; v0 = ROTL(v0, 32);                \
		v2 += v3; v3 = ROTL(v3, 16); v3 ^= v2;                                   \
		v0 += v3; v3 = ROTL(v3, 21); v3 ^= v0;                                   \
		v2 += v1; v1 = ROTL(v1, 17); v1 ^= v2; v2 = ROTL(v2, 32);                \
	} while (0)

static uint64_t siphash24(uint64_t k0, uint64_t k1, const uint8_t *in, size_t len)
{
	uint64_t v0 = 0x736f6d6570736575ULL ^ k0, v1 = 0x646f72616e646f6dULL ^ k1;
	uint64_t v2 = 0x6c7967656e657261ULL ^ k0, v3 = 0x7465646279746573ULL ^ k1;
	size_t full = len & ~(size_t)7;
	for (size_t i = 0; i < full; i += 8) {
		uint64_t m = 0;
		for (int j = 7; j >= 0; j--)
			m = (m << 8) | in[i + (size_t)j];
		v3 ^= m;
		SIPROUND;
		SIPROUND;
		v0 ^= m;
	}
	uint64_t b = (uint64_t)len << 56;
	for (size_t j = 0; j < (len & 7); j++)
		b |= (uint64_t)in[full + j] << (8 * j);
	v3 ^= b;
	SIPROUND;
	SIPROUND;
	v0 ^= b;
	v2 ^= 0xff;
	SIPROUND;
	SIPROUND;
	SIPROUND;
	SIPROUND;
	return v0 ^ v1 ^ v2 ^ v3;
}

/* ------------------------------------------------------------------------ */

mkd_ratelimit *mkd_ratelimit_new(double rate, double burst, size_t slots)
{
	if (!(rate > 0) || !(burst >= 1) || slots < RL_WAYS)
		return NULL;
	size_t sets = 1;
	while (sets * RL_WAYS < slots)
		sets *= 2;
	mkd_ratelimit *rl = calloc(1, sizeof *rl);
	if (!rl)
		return NULL;
	rl->sets = calloc(sets, sizeof *rl->sets);
	uint64_t key[2];
	if (!rl->sets || mkd_random_bytes(key, sizeof key) != 0) {
		free(rl->sets);
		free(rl);
		return NULL;
	}
	for (size_t i = 0; i < sets; i++)
		pthread_mutex_init(&rl->sets[i].lock, NULL);
	rl->rate = rate / 1000.0;
	rl->burst = burst;
	rl->set_mask = sets - 1;
	rl->k0 = key[0];
	rl->k1 = key[1];
	return rl;
}

void mkd_ratelimit_free(mkd_ratelimit *rl)
{
	if (!rl)
		return;
	for (size_t i = 0; i <= rl->set_mask; i++)
		pthread_mutex_destroy(&rl->sets[i].lock);
	free(rl->sets);
	free(rl);
}

/* The bucket key of a client string (see the top comment). */
static void client_key(const char *client, char out[RL_KEY])
{
	struct in6_addr a6;
	struct in_addr a4;
	if (inet_pton(AF_INET6, client, &a6) == 1) {
		if (IN6_IS_ADDR_V4MAPPED(&a6)) {
			memcpy(&a4, a6.s6_addr + 12, 4);
			inet_ntop(AF_INET, &a4, out, RL_KEY);
			return;
		}
		memset(a6.s6_addr + 8, 0, 8);
		inet_ntop(AF_INET6, &a6, out, RL_KEY - 3);
		strcat(out, "/64");
		return;
	}
	if (inet_pton(AF_INET, client, &a4) == 1) {
		inet_ntop(AF_INET, &a4, out, RL_KEY);
		return;
	}
	size_t n = strlen(client);
	if (n > RL_KEY - 1)
		n = RL_KEY - 1;
	memcpy(out, client, n);
	out[n] = 0;
}

int mkd_ratelimit_take(mkd_ratelimit *rl, const char *client, double now_ms,
                       unsigned *retry_after_s)
{
	char key[RL_KEY];
	client_key(client ? client : "", key);
	size_t klen = strlen(key);
	uint64_t h = siphash24(rl->k0, rl->k1, (const uint8_t *)key, klen) | 1; /* 0 = empty */
	rl_set *set = &rl->sets[(h >> 8) & rl->set_mask];
	pthread_mutex_lock(&set->lock);
	rl_entry *e = NULL, *victim = &set->way[0];
	for (int i = 0; i < RL_WAYS; i++) {
		rl_entry *w = &set->way[i];
		if (w->hash == h && !strcmp(w->key, key)) {
			e = w;
			break;
		}
		/* Empty entries first, then the least recently seen. */
		if (victim->hash && (!w->hash || w->seen < victim->seen))
			victim = w;
	}
	if (!e) {
		e = victim;
		if (e->hash)
			atomic_fetch_add(&rl->evicted, 1);
		e->hash = h;
		memcpy(e->key, key, klen + 1);
		e->tokens = rl->burst;
		e->last_ms = now_ms;
	}
	e->seen = ++set->tick;
	if (now_ms > e->last_ms) {
		e->tokens += (now_ms - e->last_ms) * rl->rate;
		if (e->tokens > rl->burst)
			e->tokens = rl->burst;
		e->last_ms = now_ms;
	}
	int ok = e->tokens >= 1.0;
	if (ok) {
		e->tokens -= 1.0;
	} else {
		double wait_s = (1.0 - e->tokens) / rl->rate / 1000.0;
		double up = ceil(wait_s);
		*retry_after_s = up < 1 ? 1 : up > 86400 ? 86400 : (unsigned)up;
	}
	pthread_mutex_unlock(&set->lock);
	if (!ok)
		atomic_fetch_add(&rl->refused, 1);
	return ok;
}

unsigned long long mkd_ratelimit_refused(mkd_ratelimit *rl)
{
	return rl ? atomic_load(&rl->refused) : 0;
}

unsigned long long mkd_ratelimit_evicted(mkd_ratelimit *rl)
{
	return rl ? atomic_load(&rl->evicted) : 0;
}
