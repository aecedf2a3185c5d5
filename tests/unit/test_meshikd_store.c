/*
 * test_meshikd_store.c - the store (store.c) against libmeshikd.a, on a
 * temporary --data-dir: a journal replays to its last state, doubles
 * exact; a torn tail (a record cut short, a bad CRC) restores the last
 * complete record and marks the journal for compaction, which the next
 * commit does; a journal written by someone else since is stale (the
 * commit is refused), a deleted one too; the pose cache answers only for
 * its own pose; a model record comes back field for field.
 */
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "check.h"
#include "../../server/meshikd/store.h"

static mkd_daemon dd;
static char dir[256];

static void journal_path(const char *id, char *out, size_t n)
{
	snprintf(out, n, "%s/sessions/%s.mkj", dir, id);
}

static void state(mkd_handle *h, double *w, double *pos, int k)
{
	h[0] = (mkd_handle){.vertex = 0, .pos = {0.1 * k, 1.0 / 3, -2}, .owner = "c1"};
	h[1] = (mkd_handle){.vertex = 2, .pos = {1e-300, k, 0.7}, .owner = "http"};
	w[0] = 1.0 / (k + 3);
	w[1] = 1 - w[0];
	for (int i = 0; i < 9; i++)
		pos[i] = k + i / 7.0;
}

/* A journal with states 0..n-1: open + state 0, then n-1 commits; 0 or -1. */
static int write_journal(mkd_journal *j, const mkd_session_record *rec, int n)
{
	mkd_handle h[2];
	double w[2], pos[9];
	char msg[256];
	state(h, w, pos, 0);
	if (mkd_store_session_create(&dd, j, rec, 0, h, 2, w, msg, sizeof msg))
		return -1;
	for (int k = 1; k < n; k++) {
		state(h, w, pos, k);
		if (mkd_store_session_commit(&dd, j, rec, (uint64_t)k, h, 2, w, pos, msg, sizeof msg))
			return -1;
	}
	return 0;
}

/* The stored session matches state k exactly. */
static int is_state(const mkd_stored_session *ss, int k)
{
	mkd_handle h[2];
	double w[2], pos[9];
	state(h, w, pos, k);
	return ss->pose == (uint64_t)k && ss->handle_count == 2 && ss->weight_count == 2 &&
	       !memcmp(ss->weights, w, sizeof w) && ss->handles[0].vertex == 0 &&
	       ss->handles[1].vertex == 2 && !memcmp(ss->handles[0].pos, h[0].pos, sizeof h[0].pos) &&
	       !memcmp(ss->handles[1].pos, h[1].pos, sizeof h[1].pos) &&
	       !strcmp(ss->handles[1].owner, "http");
}

static void stored_free(mkd_stored_session *ss)
{
	free(ss->handles);
	free(ss->weights);
}

static void test_journal(void)
{
	mkd_session_record rec = {.id = "s1a", .model = "m1", .mode = MESHIK_NONLINEAR, .soft_weight = 0.25,
	                          .regions = 3};
	for (int r = 0; r < MKD_ROLE_COUNT; r++)
		memset(rec.token_hash[r], 0x11 * (r + 1), 32);
	mkd_journal j = {.id = rec.id, .vertex_count = 3, .example_count = 2};
	pthread_mutex_init(&j.lock, NULL);
	CHECK("store_journal_written", write_journal(&j, &rec, 5) == 0, "a write failed");

	mkd_stored_session ss;
	int rc = mkd_store_load_session(&dd, rec.id, 0, &ss);
	CHECK("store_replay_last_state_exact", rc == 0 && is_state(&ss, 4) && ss.records == 6 && !ss.torn,
	      "rc %d pose %llu records %zu", rc, (unsigned long long)ss.pose, ss.records);
	CHECK("store_replay_settings", rc == 0 && !strcmp(ss.rec.model, "m1") && ss.rec.soft_weight == 0.25 &&
	                               ss.rec.regions == 3 && ss.rec.mode == MESHIK_NONLINEAR &&
	                               !memcmp(ss.rec.token_hash, rec.token_hash, sizeof rec.token_hash),
	      "model %s", ss.rec.model);
	stored_free(&ss);

	double pos[9], want[9];
	mkd_handle h[2];
	double w[2];
	state(h, w, want, 4);
	CHECK("store_pose_cache_own_pose", mkd_store_load_pose(&dd, &j, 4, pos) == 0 &&
	                                   !memcmp(pos, want, sizeof pos) &&
	                                   mkd_store_load_pose(&dd, &j, 3, pos) == -1, "pose cache");

	/* Torn tail: the last record cut short. */
	char path[512];
	journal_path(rec.id, path, sizeof path);
	struct stat sb;
	stat(path, &sb);
	if (truncate(path, sb.st_size - 5)) {
	}
	rc = mkd_store_load_session(&dd, rec.id, 0, &ss);
	CHECK("store_torn_tail_last_complete_record", rc == 0 && is_state(&ss, 3) && ss.torn &&
	                                              ss.good_records == 5,
	      "rc %d pose %llu torn %s", rc, (unsigned long long)ss.pose, ss.torn ? ss.torn : "-");
	/* this process reads the journal as it is now: the next commit may write */
	mkd_journal j2 = {.id = rec.id, .vertex_count = 3, .example_count = 2, .ver = ss.ver,
	                  .records = ss.records};
	pthread_mutex_init(&j2.lock, NULL);
	stored_free(&ss);
	char msg[256];
	state(h, w, pos, 9);
	int crc = mkd_store_session_commit(&dd, &j2, &rec, 9, h, 2, w, pos, msg, sizeof msg);
	rc = mkd_store_load_session(&dd, rec.id, 0, &ss);
	CHECK("store_torn_tail_compacted_at_next_commit", crc == MKD_COMMIT_OK && rc == 0 && is_state(&ss, 9) &&
	                                                  !ss.torn && ss.records == 2,
	      "commit %d (%s) load %d records %zu", crc, msg, rc, ss.records);
	stored_free(&ss);

	/* The old copy (j) is stale now: its commit is refused, nothing written. */
	crc = mkd_store_session_commit(&dd, &j, &rec, 5, h, 2, w, pos, msg, sizeof msg);
	rc = mkd_store_load_session(&dd, rec.id, 0, &ss);
	CHECK("store_stale_copy_refused", crc == MKD_COMMIT_STALE && mkd_store_session_changed(&dd, &j) == 1 &&
	                                  mkd_store_session_changed(&dd, &j2) == 0 && rc == 0 && is_state(&ss, 9),
	      "commit %d (%s) pose %llu", crc, msg, (unsigned long long)ss.pose);
	stored_free(&ss);

	/* A bad CRC in the middle: replay stops before it. */
	write_journal(&j2, &rec, 4);
	journal_path(rec.id, path, sizeof path);
	stat(path, &sb);
	int fd = open(path, O_RDWR);
	unsigned char c;
	/* the last byte of the third record's payload: 12-byte headers, then JSON */
	off_t at = sb.st_size / 4 * 3 - 30;
	if (fd >= 0 && pread(fd, &c, 1, at) == 1) {
		c ^= 0x20;
		if (pwrite(fd, &c, 1, at) != 1) {
		}
	}
	if (fd >= 0)
		close(fd);
	rc = mkd_store_load_session(&dd, rec.id, 0, &ss);
	CHECK("store_bad_crc_stops_replay", rc == 0 && ss.torn && ss.pose < 3 && is_state(&ss, (int)ss.pose),
	      "rc %d pose %llu torn %s", rc, (unsigned long long)ss.pose, ss.torn ? ss.torn : "-");
	stored_free(&ss);

	/* Deleted: gone for everyone, and a commit does not bring it back. */
	mkd_store_session_delete(&dd, rec.id, &j2);
	crc = mkd_store_session_commit(&dd, &j, &rec, 10, h, 2, w, pos, msg, sizeof msg);
	CHECK("store_deleted_journal_stays_gone", crc == MKD_COMMIT_STALE &&
	                                          mkd_store_session_changed(&dd, &j) == -1 &&
	                                          mkd_store_load_session(&dd, rec.id, 1, &ss) == -1 &&
	                                          access(path, F_OK) != 0, "commit %d", crc);
	/* Garbage: skipped, counted, never half loaded. */
	fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, 0600);
	if (fd >= 0 && write(fd, "MKJ1garbage", 11) != 11) {
	}
	if (fd >= 0)
		close(fd);
	unsigned long long skipped = atomic_load(&dd.metrics.store_skipped);
	CHECK("store_garbage_journal_skipped", mkd_store_load_session(&dd, rec.id, 0, &ss) == -1 &&
	                                       atomic_load(&dd.metrics.store_skipped) == skipped + 1,
	      "skipped %llu -> %llu", skipped, atomic_load(&dd.metrics.store_skipped));
}

/* A region session's state (mkd_store_session_commit_regions): the K x E
 * region weights and the unit come back bit for bit from the last record,
 * also after the compaction rewrite; a state without them has none. */
static void test_region_state(void)
{
	mkd_session_record rec = {.id = "s2r", .model = "m1", .mode = MESHIK_NONLINEAR, .regions = 12};
	mkd_journal j = {.id = rec.id, .vertex_count = 3, .example_count = 2};
	pthread_mutex_init(&j.lock, NULL);
	mkd_handle h[2];
	double w[2], pos[9], W[6] = {1.0 / 3, 2.0 / 3, -1e-17, 1 + 1e-15, 0.1, 0.9};
	char msg[256];
	int ok = write_journal(&j, &rec, 1) == 0;
	for (int k = 1; ok && k < 70; k++) { /* past JOURNAL_COMPACT_RECORDS: one rewrite */
		state(h, w, pos, k);
		W[0] = 1.0 / (k + 7);
		mkd_region_state rs = {W, 3, 0.0123456789 * k};
		ok = mkd_store_session_commit_regions(&dd, &j, &rec, (uint64_t)k, h, 2, w, &rs, pos, msg, sizeof msg) ==
		     MKD_COMMIT_OK;
	}
	mkd_stored_session ss;
	int rc = ok ? mkd_store_load_session(&dd, rec.id, 0, &ss) : -1;
	CHECK("store_region_state_exact", rc == 0 && is_state(&ss, 69) && ss.region_count == 3 &&
	                                  !memcmp(ss.region_weights, W, sizeof W) && ss.region_scale == 0.0123456789 * 69 &&
	                                  ss.records < 70,
	      "rc %d, K %zu, records %zu", rc, rc ? 0 : ss.region_count, rc ? 0 : ss.records);
	if (rc == 0) {
		stored_free(&ss);
		free(ss.region_weights);
	}
	state(h, w, pos, 70);
	ok = mkd_store_session_commit(&dd, &j, &rec, 70, h, 2, w, pos, msg, sizeof msg) == MKD_COMMIT_OK;
	rc = ok ? mkd_store_load_session(&dd, rec.id, 0, &ss) : -1;
	CHECK("store_state_without_region_state", rc == 0 && is_state(&ss, 70) && ss.region_count == 0 &&
	                                          !ss.region_weights, "rc %d", rc);
	if (rc == 0)
		stored_free(&ss);
	pthread_mutex_destroy(&j.lock);
}

static void test_model_record(void)
{
	double ref[9] = {0, 0, 0, 1, 0, 0, 0, 1, 0}, ex[9] = {0, 0, 0, 1, 0, 0, 0, 1, 0.5};
	uint32_t tri[3] = {0, 1, 2};
	const double *exs[2] = {ref, ex};
	meshik_model_desc desc = {3, 1, 2, ref, tri, exs};
	mkd_model_record rec = {.id = "m1", .name = "tri", .preprocess_ms = 1.5, .memory_bytes = 1234,
	                        .vertex_count = 3, .triangle_count = 1, .example_count = 2,
	                        .component_count = 1, .bmin = {0, 0, 0}, .bmax = {1, 1, 0.5}};
	char msg[256];
	int rc = mkd_store_put_model(&dd, &rec, &desc, msg, sizeof msg);
	mkd_model_record back;
	int lrc = mkd_store_load_model(&dd, "m1", 0, &back);
	CHECK("store_model_record_round_trip", rc == 0 && strlen(rec.blob) == 64 && lrc == 0 &&
	                                       !strcmp(back.name, "tri") && !strcmp(back.blob, rec.blob) &&
	                                       back.memory_bytes == 1234 && back.preprocess_ms == 1.5 &&
	                                       back.example_count == 2 && back.bmax[2] == 0.5,
	      "put %d (%s) load %d", rc, msg, lrc);
	if (lrc == 0)
		free(back.name);
	meshik_error err = {0, ""};
	meshik_model *mm = mkd_store_model_data(&dd, "m1", rec.blob, &err);
	CHECK("store_model_blob_loads", mm && meshik_model_vertex_count(mm) == 3, "%s", err.message);
	meshik_model_release(mm);
}

int main(void)
{
	snprintf(dir, sizeof dir, "/tmp/test_meshikd_store.XXXXXX");
	if (!mkdtemp(dir)) {
		CHECK("store_tmpdir", 0, "mkdtemp failed");
		return 1;
	}
	snprintf(dd.cfg.data_dir, sizeof dd.cfg.data_dir, "%s", dir);
	snprintf(dd.cfg.fsync, sizeof dd.cfg.fsync, "never");
	mkd_metrics_init(&dd.metrics);
	CHECK("store_open", mkd_store_open(&dd) == 0 && dd.store, "cannot open %s", dir);
	if (!dd.store)
		return 1;
	test_journal();
	test_region_state();
	test_model_record();
	mkd_store_close(&dd);
	char cmd[300];
	snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
	if (system(cmd)) {
	}
	return CHECK_DONE();
}
