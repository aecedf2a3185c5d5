/*
 * test_meshikd_parts.c - unit tests of two daemon subsystems that need no
 * HTTP server: the multipart/form-data parser (server/meshikd/multipart.c)
 * on valid and hostile bodies, and the factor cache (server/meshikd/cache.c):
 * hits, misses, key order independence, LRU eviction under the byte cap,
 * oversized entries, dropping a model. Linked against libmeshikd.a.
 */
#include <stdint.h>
#include <string.h>

#include "check.h"
#include "../../server/meshikd/model.h"

static void test_multipart(void)
{
	const char *ct = "multipart/form-data; boundary=XyZ";
	const char body[] = "preamble\r\n--XyZ\r\nContent-Disposition: form-data; name=\"name\"\r\n\r\nbar\r\n"
	                    "--XyZ\r\nContent-Disposition: form-data; name=\"reference\"; filename=\"r.obj\"\r\n"
	                    "Content-Type: Text/Plain\r\n\r\nv 0 0 0\r\n\0binary\r\n--XyZ--\r\n";
	mkd_part parts[4];
	char msg[256];
	int n = mkd_multipart_parse(ct, body, sizeof body - 1, parts, 4, msg, sizeof msg);
	CHECK("multipart_valid", n == 2 && !strcmp(parts[0].name, "name") && parts[0].len == 3 &&
	                             !memcmp(parts[0].data, "bar", 3) && !strcmp(parts[1].filename, "r.obj") &&
	                             !strcmp(parts[1].content_type, "text/plain") && parts[1].len == 16,
	      "n %d (%s)", n, n < 0 ? msg : "");
	/* quoted boundary, no preamble */
	const char b2[] = "--a b\r\nContent-Disposition: form-data; name=x\r\n\r\n1\r\n--a b--";
	n = mkd_multipart_parse("multipart/form-data; boundary=\"a b\"", b2, sizeof b2 - 1, parts, 4, msg,
	                        sizeof msg);
	CHECK("multipart_quoted_boundary", n == 1 && !strcmp(parts[0].name, "x") && parts[0].len == 1, "n %d %s", n, msg);
	/* every truncation of the valid body is either an error or a prefix-consistent parse */
	int crashes = 0, oks = 0;
	for (size_t len = 0; len < sizeof body - 1; len++) {
		char *copy = malloc(len + 1);
		memcpy(copy, body, len);
		n = mkd_multipart_parse(ct, copy, len, parts, 4, msg, sizeof msg);
		for (int i = 0; i < n; i++)
			if (parts[i].data < copy || parts[i].data + parts[i].len > copy + len)
				crashes++;
		oks += n >= 0;
		free(copy);
	}
	CHECK("multipart_truncations", crashes == 0 && oks <= 3, "%d out-of-bounds parts, %d accepted", crashes, oks);
	/* byte flips: parts always inside the body */
	uint32_t seed = 12345;
	int oob = 0;
	for (int it = 0; it < 20000; it++) {
		char copy[sizeof body];
		memcpy(copy, body, sizeof body);
		for (int k = 0; k < 4; k++) {
			seed = seed * 1103515245u + 12345u;
			copy[(seed >> 8) % (sizeof body - 1)] = (char)(seed >> 24);
		}
		n = mkd_multipart_parse(ct, copy, sizeof body - 1, parts, 4, msg, sizeof msg);
		for (int i = 0; i < n; i++)
			if (parts[i].data < copy || parts[i].data + parts[i].len > copy + sizeof body - 1)
				oob++;
	}
	CHECK("multipart_byte_flips", oob == 0, "%d parts outside the body", oob);
	CHECK("multipart_no_boundary", mkd_multipart_parse("multipart/form-data", body, sizeof body - 1, parts, 4,
	                                                   msg, sizeof msg) < 0, "accepted");
	char longb[120] = "multipart/form-data; boundary=";
	memset(longb + strlen(longb), 'b', 80);
	CHECK("multipart_boundary_too_long", mkd_multipart_parse(longb, body, sizeof body - 1, parts, 4, msg,
	                                                         sizeof msg) < 0, "accepted");
	CHECK("multipart_too_many_parts", mkd_multipart_parse(ct, body, sizeof body - 1, parts, 1, msg,
	                                                      sizeof msg) < 0, "accepted");
	const char b3[] = "--XyZ\r\nContent-Disposition: form-data; name=\"a\"\r\n\r\nno end";
	CHECK("multipart_unterminated_part", mkd_multipart_parse(ct, b3, sizeof b3 - 1, parts, 4, msg,
	                                                         sizeof msg) < 0, "accepted");
	const char b4[] = "--XyZ\r\nContent-Disposition: form-data; name=\"a\"";
	CHECK("multipart_unterminated_headers", mkd_multipart_parse(ct, b4, sizeof b4 - 1, parts, 4, msg,
	                                                            sizeof msg) < 0, "accepted");
	char big[1000];
	snprintf(big, sizeof big, "--XyZ\r\nContent-Disposition: form-data; name=\"%0300d\"; filename=\"%0400d\"\r\n\r\nx\r\n--XyZ--", 1, 2);
	n = mkd_multipart_parse(ct, big, strlen(big), parts, 4, msg, sizeof msg);
	CHECK("multipart_long_header_values_truncated", n == 1 && strlen(parts[0].name) < sizeof parts[0].name &&
	                                                    strlen(parts[0].filename) < sizeof parts[0].filename,
	      "n %d", n);
}

static void test_cache(void)
{
	const size_t segs = 20, ring = 8;
	size_t nv = meshik_bar_vertex_count(segs, ring), nt = meshik_bar_triangle_count(segs, ring);
	double *a = malloc(3 * nv * sizeof(double)), *b = malloc(3 * nv * sizeof(double));
	uint32_t *t = malloc(3 * nt * sizeof(uint32_t));
	meshik_bar_generate(segs, ring, 10, 1, 0, a, t);
	meshik_bar_generate(segs, ring, 10, 1, 1.5, b, NULL);
	const double *ex[2] = {a, b};
	meshik_model_desc desc = {nv, nt, 2, a, t, ex};
	meshik_error err;
	meshik_model *m = meshik_model_create(&desc, &err);
	if (!m) {
		CHECK("cache_model", 0, "%s", err.message);
		return;
	}
	meshik_factor *f[4];
	uint32_t sets[4][2] = {{0, 100}, {0, 120}, {0, 140}, {0, 160}};
	for (int i = 0; i < 4; i++)
		f[i] = meshik_factor_create(m, sets[i], 2, 0, &err);
	meshik_factor_info info;
	meshik_factor_get_info(f[0], &info);
	mkd_metrics mt;
	mkd_metrics_init(&mt);
	/* room for two factors and a half */
	mkd_cache *c = mkd_cache_new(info.memory_bytes * 5 / 2, &mt);
	uint32_t rev[2] = {100, 0};
	CHECK("cache_miss_when_empty", mkd_cache_get(c, 1, sets[0], 2, 0) == NULL && mt.cache_misses == 1, "hit");
	mkd_cache_put(c, 1, f[0]);
	meshik_factor *g = mkd_cache_get(c, 1, rev, 2, 0);
	CHECK("cache_hit_any_vertex_order", g == f[0] && mt.cache_hits == 1, "got %p", (void *)g);
	meshik_factor_release(g);
	CHECK("cache_key_has_model_and_weight", mkd_cache_get(c, 2, sets[0], 2, 0) == NULL &&
	                                            mkd_cache_get(c, 1, sets[0], 2, 1.0) == NULL, "hit");
	mkd_cache_put(c, 1, f[1]);
	g = mkd_cache_get(c, 1, sets[0], 2, 0); /* f0 now most recent */
	meshik_factor_release(g);
	mkd_cache_put(c, 1, f[2]); /* evicts f1, the least recently used */
	size_t entries, bytes, cap;
	mkd_cache_stats(c, &entries, &bytes, &cap);
	meshik_factor *g0 = mkd_cache_get(c, 1, sets[0], 2, 0), *g1 = mkd_cache_get(c, 1, sets[1], 2, 0);
	CHECK("cache_lru_eviction", entries == 2 && bytes <= cap && mt.cache_evictions == 1 && g0 == f[0] && g1 == NULL,
	      "entries %zu bytes %zu cap %zu evictions %llu", entries, bytes, cap, (unsigned long long)mt.cache_evictions);
	meshik_factor_release(g0);
	mkd_cache_put(c, 1, f[0]); /* present: kept once */
	mkd_cache_stats(c, &entries, &bytes, &cap);
	CHECK("cache_put_existing_key", entries == 2, "entries %zu", entries);
	mkd_cache *tiny = mkd_cache_new(info.memory_bytes / 2, &mt);
	mkd_cache_put(tiny, 1, f[3]);
	mkd_cache_stats(tiny, &entries, &bytes, &cap);
	CHECK("cache_entry_over_cap_not_kept", entries == 0 && bytes == 0, "entries %zu", entries);
	mkd_cache_free(tiny);
	mkd_cache_drop_model(c, 1);
	mkd_cache_stats(c, &entries, &bytes, &cap);
	CHECK("cache_drop_model", entries == 0 && bytes == 0, "entries %zu", entries);
	mkd_cache_free(c);
	for (int i = 0; i < 4; i++)
		meshik_factor_release(f[i]);
	meshik_model_release(m);
	free(a);
	free(b);
	free(t);
}

int main(void)
{
	test_multipart();
	test_cache();
	return CHECK_DONE();
}
