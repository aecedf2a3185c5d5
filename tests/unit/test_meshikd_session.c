/*
 * test_meshikd_session.c - the session layer (session.c) against
 * libmeshikd.a, with no HTTP server: WebSocket edits queued while no
 * worker runs coalesce into one operation, latest wins per vertex (a
 * later set moves a handle, a remove drops it), the one "solved" pose
 * answers the latest seq; a replace starts from an empty set; an HTTP
 * replace is solved alone, with exactly its handle set; a closed session
 * refuses edits and closes its subscribers. The subscriber is a fake
 * that records what the session publishes.
 */
#include <pthread.h>
#include <string.h>
#include <time.h>

#include <cjson/cJSON.h>

#include "check.h"
#include "../../server/meshikd/session.h"

typedef struct fake_sub {
	mkd_subscriber sub;      /* first: the session hands this pointer back */
	pthread_mutex_t lock;
	pthread_cond_t cond;
	int poses;               /* coalescable poses ("solved"), the welcome aside */
	int welcomes, texts, closed;
	uint64_t last_seq;
} fake_sub;

static void fake_text(mkd_subscriber *sub, const char *json, size_t len)
{
	fake_sub *f = (fake_sub *)sub;
	(void)json, (void)len;
	pthread_mutex_lock(&f->lock);
	f->texts++;
	pthread_mutex_unlock(&f->lock);
}

static void fake_pose(mkd_subscriber *sub, const char *json, size_t len, const double *positions,
                      uint64_t seq, int coalescable)
{
	fake_sub *f = (fake_sub *)sub;
	(void)json, (void)len, (void)positions;
	pthread_mutex_lock(&f->lock);
	if (coalescable) {
		f->poses++;
		f->last_seq = seq;
	} else {
		f->welcomes++;
	}
	pthread_cond_broadcast(&f->cond);
	pthread_mutex_unlock(&f->lock);
}

static void fake_close(mkd_subscriber *sub, unsigned code, const char *reason)
{
	fake_sub *f = (fake_sub *)sub;
	(void)code, (void)reason;
	pthread_mutex_lock(&f->lock);
	f->closed++;
	pthread_mutex_unlock(&f->lock);
}

static const mkd_subscriber_ops fake_ops = {fake_text, fake_pose, fake_close};

/* Waits (at most 30 s) until f has seen n solved poses and the pool is idle. */
static int wait_poses(mkd_daemon *d, fake_sub *f, int n)
{
	struct timespec until;
	clock_gettime(CLOCK_REALTIME, &until);
	until.tv_sec += 30;
	pthread_mutex_lock(&f->lock);
	while (f->poses < n && pthread_cond_timedwait(&f->cond, &f->lock, &until) == 0) {
	}
	int got = f->poses;
	pthread_mutex_unlock(&f->lock);
	for (int i = 0; i < 3000; i++) {
		int busy;
		size_t queued;
		mkd_pool_load(d, &busy, &queued);
		if (!busy && !queued)
			break;
		nanosleep(&(struct timespec){0, 10000000}, NULL);
	}
	return got;
}

static mkd_handle handle(uint32_t v, double x, double y, double z, int remove)
{
	mkd_handle h = {.vertex = v, .remove = remove, .pos = {x, y, z}};
	snprintf(h.owner, sizeof h.owner, "c1");
	return h;
}

/* The committed handles, from the session's own JSON: "v:x,y,z;" each. */
static void committed(mkd_session *s, char *out, size_t size)
{
	mmsg_buf b = {0};
	mkd_session_json(s, MKD_ROLE_OWNER, &b);
	cJSON *o = b.failed ? NULL : cJSON_ParseWithLength(b.data, b.len);
	const cJSON *h;
	size_t k = 0;
	out[0] = 0;
	cJSON_ArrayForEach(h, cJSON_GetObjectItemCaseSensitive(o, "handles")) {
		const cJSON *p = cJSON_GetObjectItemCaseSensitive(h, "position");
		k += (size_t)snprintf(out + k, size - k, "%d:%g,%g,%g;",
		                      cJSON_GetObjectItemCaseSensitive(h, "vertex")->valueint,
		                      cJSON_GetArrayItem(p, 0)->valuedouble, cJSON_GetArrayItem(p, 1)->valuedouble,
		                      cJSON_GetArrayItem(p, 2)->valuedouble);
	}
	cJSON_Delete(o);
	mmsg_buf_free(&b);
}

static mkd_model *bar_model(mkd_daemon *d)
{
	size_t seg = 4, ring = 6, nv = meshik_bar_vertex_count(seg, ring), nt = meshik_bar_triangle_count(seg, ring);
	double *ref = malloc(3 * nv * sizeof *ref), *ex = malloc(3 * nv * sizeof *ex);
	uint32_t *tri = malloc(3 * nt * sizeof *tri);
	meshik_bar_generate(seg, ring, 4.0, 0.3, 0.0, ref, tri);
	meshik_bar_generate(seg, ring, 4.0, 0.3, 0.6, ex, NULL);
	const double *exs[2] = {ref, ex};
	meshik_model_desc desc = {nv, nt, 2, ref, tri, exs};
	meshik_error err = {0, ""};
	meshik_model *mm = meshik_model_create(&desc, &err);
	free(ref);
	free(ex);
	free(tri);
	return mm ? mkd_model_new(d, mm, "bar") : NULL;
}

int main(void)
{
	static mkd_daemon dd;
	mkd_daemon *d = &dd;
	d->cfg.history_poses = 16;
	d->cfg.history_cache_mb = 1;
	d->cfg.max_notes = 10;
	d->cfg.solve_threads = 1;
	mkd_metrics_init(&d->metrics);
	d->cache = mkd_cache_new(64 << 20, &d->metrics);
	mkd_model *m = bar_model(d);
	CHECK("session_setup_model", m && d->cache, "no model or cache");
	if (!m || !d->cache || mkd_pool_start(d, 0))
		return 1;
	char tokens[MKD_ROLE_COUNT][40];
	meshik_error err = {0, ""};
	mkd_session *s = mkd_session_new(d, m, MESHIK_LINEAR, 0, 0, 0, tokens, &err);
	CHECK("session_new", s != NULL, "%s", err.message);
	if (!s)
		return 1;
	fake_sub f = {.sub = {.ops = &fake_ops, .role = MKD_ROLE_EDITOR, .name = "t"}};
	pthread_mutex_init(&f.lock, NULL);
	pthread_cond_init(&f.cond, NULL);
	CHECK("session_join_welcome", mkd_session_join(s, &f.sub) == 0 && f.welcomes == 1 &&
	                              !strcmp(f.sub.id, "c1"), "welcomes %d id %s", f.welcomes, f.sub.id);

	/* Five edits while no worker runs: one operation, latest wins per vertex. */
	mkd_handle e1[] = {handle(0, 1, 0, 0, 0), handle(1, 2, 0, 0, 0)}, e2[] = {handle(0, 3, 0, 0, 0)},
	           e3[] = {handle(2, 4, 0, 0, 0)}, e4[] = {handle(2, 0, 0, 0, 1)}, e5[] = {handle(1, 5, 0, 0, 0)};
	int rc = mkd_session_edit(s, &f.sub, e1, 2, 0, 1) | mkd_session_edit(s, &f.sub, e2, 1, 0, 2) |
	         mkd_session_edit(s, &f.sub, e3, 1, 0, 3) | mkd_session_edit(s, &f.sub, e4, 1, 0, 4) |
	         mkd_session_edit(s, &f.sub, e5, 1, 0, 5);
	CHECK("session_edits_queued", rc == 0 && f.sub.seq_latest == 5, "rc %d seq_latest %llu", rc,
	      (unsigned long long)f.sub.seq_latest);
	CHECK("session_edits_coalesced", atomic_load(&d->metrics.ws_coalesced) == 4,
	      "%llu merges", (unsigned long long)atomic_load(&d->metrics.ws_coalesced));
	mkd_pool_start(d, 1);
	int got = wait_poses(d, &f, 1);
	char set[256];
	committed(s, set, sizeof set);
	CHECK("session_one_solve_for_five_edits", got == 1 && atomic_load(&d->metrics.solves) == 1 &&
	                                          mkd_session_pose(s) == 1,
	      "%d poses, %llu solves, pose %llu", got, (unsigned long long)atomic_load(&d->metrics.solves),
	      (unsigned long long)mkd_session_pose(s));
	CHECK("session_solved_answers_latest_seq", f.last_seq == 5 && f.sub.seq_included == 5,
	      "seq %llu included %llu", (unsigned long long)f.last_seq,
	      (unsigned long long)f.sub.seq_included);
	CHECK("session_latest_wins_per_vertex", !strcmp(set, "0:3,0,0;1:5,0,0;"), "committed %s", set);

	/* A replace starts from an empty set. */
	mkd_handle r1[] = {handle(3, 0, 1, 0, 0)};
	mkd_session_edit(s, &f.sub, r1, 1, 1, 6);
	got = wait_poses(d, &f, 2);
	committed(s, set, sizeof set);
	CHECK("session_replace_from_empty", got == 2 && f.last_seq == 6 && !strcmp(set, "3:0,1,0;"),
	      "%d poses seq %llu committed %s", got, (unsigned long long)f.last_seq, set);

	/* HTTP: solved alone with exactly its set, and answered. */
	mkd_handle hs[] = {handle(0, 0, 0, 1, 0), handle(5, 0, 0, 2, 0)};
	mkd_result res = {0};
	mkd_session_replace_and_wait(s, hs, 2, 41, &res);
	committed(s, set, sizeof set);
	CHECK("session_http_replace_exact_set", res.done && res.status == 200 && res.seq == 41 &&
	                                        res.pose == 3 && !strcmp(set, "0:0,0,1;5:0,0,2;"),
	      "status %d seq %llu pose %llu committed %s (%s)", res.status, (unsigned long long)res.seq,
	      (unsigned long long)res.pose, set, res.message);
	uint64_t first = 0, last = 0;
	size_t count = 0;
	mkd_history_range(mkd_session_history(s), &first, &last, &count);
	CHECK("session_history_one_pose_per_commit", count == 3 && first == 1 && last == 3,
	      "%zu poses %llu..%llu", count, (unsigned long long)first, (unsigned long long)last);
	mkd_result_free(&res);

	/* Closed: subscribers are closed, edits refused. */
	mkd_session_close(s, 1001, "test");
	CHECK("session_closed_refuses_edits", f.closed == 1 && mkd_session_edit(s, &f.sub, e2, 1, 0, 7) == -1,
	      "closed %d", f.closed);
	mkd_session_leave(s, &f.sub);
	mkd_session_release(s);
	mkd_pool_stop(d);
	mkd_model_release(m);
	mkd_cache_free(d->cache);
	return CHECK_DONE();
}
