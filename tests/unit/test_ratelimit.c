/*
 * test_ratelimit.c - unit tests of meshikd's per-client rate limiter
 * (server/meshikd/ratelimit.c, from libmeshikd.a): the token bucket's
 * arithmetic (burst, refill, Retry-After) on a clock the test controls,
 * client keys (IPv4, IPv6 per /64, v4-mapped), eviction under an address
 * flood with an exact count and the hot client kept, and thread safety
 * (4 threads on one bucket take exactly its tokens).
 */
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "check.h"
#include "../../server/meshikd/model.h"

/* A fixed byte stream for ratelimit.c's hash seed (overrides util.c's). */
int mkd_random_bytes(void *buf, size_t n)
{
	unsigned char *p = buf;
	for (size_t i = 0; i < n; i++)
		p[i] = (unsigned char)(0x5a ^ (i * 37));
	return 0;
}

static int allowed_in_a_row(mkd_ratelimit *rl, const char *client, double t, int max)
{
	unsigned ra;
	int n = 0;
	while (n < max && mkd_ratelimit_take(rl, client, t, &ra))
		n++;
	return n;
}

static void test_bucket(void)
{
	mkd_ratelimit *rl = mkd_ratelimit_new(10, 20, 64);
	CHECK("rl_new", rl != NULL, "NULL");
	if (!rl)
		return;
	int n = allowed_in_a_row(rl, "10.0.0.1", 1000, 100);
	CHECK("rl_burst", n == 20, "%d allowed at once, want the burst 20", n);
	unsigned ra = 0;
	int ok = mkd_ratelimit_take(rl, "10.0.0.1", 1000, &ra);
	/* 1 token at 10/s is 0.1 s away: Retry-After rounds up to 1 s. */
	CHECK("rl_retry_after_rounds_up", !ok && ra == 1, "ok %d retry %u", ok, ra);
	n = allowed_in_a_row(rl, "10.0.0.1", 1100, 100);
	CHECK("rl_refill_100ms_one_token", n == 1, "%d allowed after 100 ms at 10/s", n);
	n = allowed_in_a_row(rl, "10.0.0.1", 1150, 100);
	CHECK("rl_refill_half_token_none", n == 0, "%d allowed after 50 ms more", n);
	n = allowed_in_a_row(rl, "10.0.0.1", 1000 + 3100, 100);
	CHECK("rl_refill_caps_at_burst", n == 20, "%d allowed after 3 s (cap 20)", n);
	n = allowed_in_a_row(rl, "10.0.0.2", 1000, 100);
	CHECK("rl_clients_separate", n == 20, "another client got %d", n);
	/* A clock that goes backwards refunds nothing and breaks nothing. */
	n = allowed_in_a_row(rl, "10.0.0.2", 500, 100);
	CHECK("rl_clock_backwards", n == 0, "%d allowed at an earlier time", n);
	CHECK("rl_refused_count", mkd_ratelimit_refused(rl) == 7, "%llu refused (want 7)",
	      mkd_ratelimit_refused(rl));
	mkd_ratelimit_free(rl);

	rl = mkd_ratelimit_new(0.5, 1, 64);
	mkd_ratelimit_take(rl, "c", 0, &ra);
	ok = mkd_ratelimit_take(rl, "c", 0, &ra);
	CHECK("rl_retry_after_slow_rate", !ok && ra == 2, "ok %d retry %u (1 token at 0.5/s)", ok, ra);
	mkd_ratelimit_free(rl);
	CHECK("rl_bad_args", !mkd_ratelimit_new(0, 1, 64) && !mkd_ratelimit_new(1, 0.5, 64) &&
	                         !mkd_ratelimit_new(1, 1, 4),
	      "accepted rate 0, burst < 1 or fewer slots than one set");
}

static void test_keys(void)
{
	mkd_ratelimit *rl = mkd_ratelimit_new(1, 2, 64);
	unsigned ra;
	/* One IPv6 /64 shares a bucket; another /64 does not. */
	int a = allowed_in_a_row(rl, "2001:db8::1", 0, 10);
	int b = allowed_in_a_row(rl, "2001:db8::ffff:2", 0, 10);
	int c = allowed_in_a_row(rl, "2001:db8:0:1::1", 0, 10);
	CHECK("rl_ipv6_per_64", a == 2 && b == 0 && c == 2, "%d %d %d", a, b, c);
	/* A v4-mapped address is its IPv4 address. */
	a = allowed_in_a_row(rl, "192.0.2.7", 0, 10);
	b = allowed_in_a_row(rl, "::ffff:192.0.2.7", 0, 10);
	CHECK("rl_v4_mapped", a == 2 && b == 0, "%d %d", a, b);
	/* Text that is no address is a key as it is (cut to 47 bytes). */
	char longkey[200];
	memset(longkey, 'k', sizeof longkey - 1);
	longkey[sizeof longkey - 1] = 0;
	a = allowed_in_a_row(rl, longkey, 0, 10);
	longkey[100] = 'x'; /* beyond the cut: the same key */
	b = allowed_in_a_row(rl, longkey, 0, 10);
	CHECK("rl_long_key_cut", a == 2 && b == 0, "%d %d", a, b);
	CHECK("rl_null_client", mkd_ratelimit_take(rl, NULL, 0, &ra) == 1, "NULL client refused");
	mkd_ratelimit_free(rl);
}

static void test_flood(void)
{
	/* 64 slots (8 sets of 8); one hot client, empty, touched between
	 * every flood address; 100000 distinct addresses. Time stands still,
	 * so the hot client must stay refused: its entry is never the least
	 * recently seen of its set. Every insert beyond the 64 slots evicts. */
	mkd_ratelimit *rl = mkd_ratelimit_new(1, 1, 64);
	unsigned ra;
	mkd_ratelimit_take(rl, "198.51.100.1", 0, &ra);
	int hot_allowed = 0;
	char addr[64];
	const int flood = 100000;
	for (int i = 0; i < flood; i++) {
		snprintf(addr, sizeof addr, "10.%d.%d.%d", (i >> 16) & 255, (i >> 8) & 255, i & 255);
		mkd_ratelimit_take(rl, addr, 0, &ra);
		hot_allowed += mkd_ratelimit_take(rl, "198.51.100.1", 0, &ra);
	}
	CHECK("rl_flood_hot_client_kept", hot_allowed == 0, "the hot client got %d requests through",
	      hot_allowed);
	unsigned long long ev = mkd_ratelimit_evicted(rl);
	CHECK("rl_flood_evictions_exact", ev == (unsigned long long)(flood + 1 - 64),
	      "%llu evictions, want %d (inserts beyond 64 slots)", ev, flood + 1 - 64);
	mkd_ratelimit_free(rl);
}

typedef struct {
	mkd_ratelimit *rl;
	int allowed;
} worker_arg;

static void *worker(void *p)
{
	worker_arg *a = p;
	unsigned ra;
	for (int i = 0; i < 20000; i++)
		a->allowed += mkd_ratelimit_take(a->rl, "203.0.113.9", 0, &ra);
	return NULL;
}

static void test_threads(void)
{
	mkd_ratelimit *rl = mkd_ratelimit_new(1, 1000, 64);
	pthread_t t[4];
	worker_arg a[4];
	for (int i = 0; i < 4; i++) {
		a[i].rl = rl;
		a[i].allowed = 0;
		pthread_create(&t[i], NULL, worker, &a[i]);
	}
	int total = 0;
	for (int i = 0; i < 4; i++) {
		pthread_join(t[i], NULL);
		total += a[i].allowed;
	}
	CHECK("rl_threads_exact_tokens", total == 1000 && mkd_ratelimit_refused(rl) == 79000,
	      "%d allowed (want 1000), %llu refused", total, mkd_ratelimit_refused(rl));
	mkd_ratelimit_free(rl);
}

int main(void)
{
	test_bucket();
	test_keys();
	test_flood();
	test_threads();
	return CHECK_DONE();
}
