/*
 * store.c - the durable store under --data-dir: model blobs and records, session
 * journals, pose caches and histories, as plain records (store.h). Layout,
 * durability, the journal format and replicas: DESIGN.md, "The store".
 */
#include <dirent.h>
#include <signal.h>
#include <stdarg.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cjson/cJSON.h>
#include <nettle/sha2.h>

#include "store.h"
#include "mmsg.h"

#if __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "store.c writes doubles and integers in host order, which must be little-endian"
#endif

#define JOURNAL_MAGIC "MKJ1"
#define POSE_MAGIC "MKP1"
#define BLOB_MAGIC "MKMODEL1"
#define JOURNAL_COMPACT_RECORDS 64
#define JOURNAL_COMPACT_BYTES (1u << 20)
#define RECORD_MAX (64u << 20)

/* A file found corrupt, as it was then: it is reported once, and not read
 * again until it changes. */
typedef struct bad_file {
	char path[1200];
	mkd_file_version version;
} bad_file;

struct mkd_store {
	char dir[1024];
	int fsync;
	atomic_ullong tmp_serial;
	pthread_mutex_t bad_lock;
	bad_file *bad;
	size_t bad_count, bad_cap;
};

/* ------------------------------------------------------------------------ */
/* Small helpers                                                            */
/* ------------------------------------------------------------------------ */

static uint32_t crc_table[256];
static pthread_once_t crc_once = PTHREAD_ONCE_INIT;

static void crc_init(void)
{
	for (uint32_t i = 0; i < 256; i++) {
		uint32_t c = i;
		for (int k = 0; k < 8; k++)
			c = c & 1 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
		crc_table[i] = c;
	}
}

static uint32_t crc32_of(const void *data, size_t n)
{
	pthread_once(&crc_once, crc_init);
	const unsigned char *p = data;
	uint32_t c = 0xFFFFFFFFu;
	for (size_t i = 0; i < n; i++)
		c = crc_table[(c ^ p[i]) & 0xFF] ^ (c >> 8);
	return c ^ 0xFFFFFFFFu;
}

static void put_u32(unsigned char *p, uint32_t v)
{
	for (int i = 0; i < 4; i++)
		p[i] = (unsigned char)(v >> (8 * i));
}

static void put_u64(unsigned char *p, uint64_t v)
{
	for (int i = 0; i < 8; i++)
		p[i] = (unsigned char)(v >> (8 * i));
}

static uint32_t get_u32(const unsigned char *p)
{
	return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint64_t get_u64(const unsigned char *p)
{
	uint64_t v = 0;
	for (int i = 7; i >= 0; i--)
		v = v << 8 | p[i];
	return v;
}

void mkd_store_token_hash(const char *token, unsigned char out[32])
{
	struct sha256_ctx c;
	sha256_init(&c);
	sha256_update(&c, strlen(token), (const uint8_t *)token);
	sha256_digest(&c, 32, out);
}

static mkd_file_version version_of(const struct stat *sb)
{
	mkd_file_version v = {(uint64_t)sb->st_ino, (uint64_t)sb->st_size,
	                      (int64_t)sb->st_mtim.tv_sec * 1000000000 + sb->st_mtim.tv_nsec};
	return v;
}

static int same_version(mkd_file_version a, mkd_file_version b)
{
	return a.ino == b.ino && a.size == b.size && a.mtime_ns == b.mtime_ns;
}

static int stat_key(const char *path, bad_file *k)
{
	struct stat sb;
	if (stat(path, &sb))
		return -1;
	snprintf(k->path, sizeof k->path, "%s", path);
	k->version = version_of(&sb);
	return 0;
}

/* The entry of path in st->bad, or NULL. Call with bad_lock. */
static bad_file *find_bad(mkd_store *st, const char *path)
{
	for (size_t i = 0; i < st->bad_count; i++)
		if (!strcmp(st->bad[i].path, path))
			return &st->bad[i];
	return NULL;
}

/* 1 if path was found corrupt before and has not changed since. */
static int known_bad(mkd_store *st, const char *path)
{
	bad_file k;
	if (stat_key(path, &k))
		return 0;
	pthread_mutex_lock(&st->bad_lock);
	bad_file *b = find_bad(st, path);
	int hit = b && same_version(b->version, k.version);
	pthread_mutex_unlock(&st->bad_lock);
	return hit;
}

/*
 * Reports a corrupt or partial file (path may be NULL: not remembered):
 * one "store: skipped" log line and one count per file and version, however
 * often it is looked up.
 */
static void skipped(mkd_daemon *d, const char *path, const char *fmt, ...) MKD_PRINTF(3, 4);
static void skipped(mkd_daemon *d, const char *path, const char *fmt, ...)
{
	mkd_store *st = d->store;
	bad_file k;
	if (st && path && stat_key(path, &k) == 0) {
		pthread_mutex_lock(&st->bad_lock);
		bad_file *b = find_bad(st, path);
		int seen = b ? (same_version(b->version, k.version) ? 1 : 2) : 0;
		if (b)
			*b = k;
		if (!seen && st->bad_count == st->bad_cap) {
			size_t nc = st->bad_cap ? 2 * st->bad_cap : 16;
			bad_file *nb = realloc(st->bad, nc * sizeof *nb);
			if (nb) {
				st->bad = nb;
				st->bad_cap = nc;
			}
		}
		if (!seen && st->bad_count < st->bad_cap)
			st->bad[st->bad_count++] = k;
		pthread_mutex_unlock(&st->bad_lock);
		if (seen == 1)
			return;
	}
	char msg[1024];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(msg, sizeof msg, fmt, ap);
	va_end(ap);
	atomic_fetch_add(&d->metrics.store_skipped, 1);
	mkd_log("store: skipped %s", msg);
}

static int write_all(int fd, const void *data, size_t len)
{
	const char *p = data;
	while (len) {
		ssize_t n = write(fd, p, len);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			return -1;
		}
		p += n;
		len -= (size_t)n;
	}
	return 0;
}

static int fsync_dir(const char *dir)
{
	int fd = open(dir, O_RDONLY | O_DIRECTORY);
	if (fd < 0)
		return -1;
	int rc = fsync(fd);
	close(fd);
	return rc;
}

/*
 * Writes data as `dir/sub/name` atomically: tmp file, fsync, rename,
 * fsync of the directory. Returns 0, or -1 with msg.
 */
static int write_atomic(mkd_store *st, const char *sub, const char *name, const void *data,
                        size_t len, char *msg, size_t msz)
{
	char tmp[1200], fin[1200], dir[1100];
	snprintf(tmp, sizeof tmp, "%s/tmp/%d.%llu.%s.tmp", st->dir, (int)getpid(),
	         (unsigned long long)atomic_fetch_add(&st->tmp_serial, 1), name);
	snprintf(dir, sizeof dir, "%s/%s", st->dir, sub);
	snprintf(fin, sizeof fin, "%s/%s", dir, name);
	int fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
	if (fd < 0) {
		snprintf(msg, msz, "cannot create %s: %s", tmp, strerror(errno));
		return -1;
	}
	if (write_all(fd, data, len) || (st->fsync && fsync(fd))) {
		snprintf(msg, msz, "cannot write %s: %s", tmp, strerror(errno));
		close(fd);
		unlink(tmp);
		return -1;
	}
	close(fd);
	if (rename(tmp, fin)) {
		snprintf(msg, msz, "cannot rename %s to %s: %s", tmp, fin, strerror(errno));
		unlink(tmp);
		return -1;
	}
	if (st->fsync && fsync_dir(dir)) {
		snprintf(msg, msz, "cannot fsync %s: %s", dir, strerror(errno));
		return -1;
	}
	return 0;
}

/* dir/sub/name.ext: every file of the store but those in tmp/. */
static void store_path(const mkd_store *st, const char *sub, const char *name, const char *ext,
                       char *out, size_t n)
{
	snprintf(out, n, "%s/%s/%s.%s", st->dir, sub, name, ext);
}

void mkd_store_skipped(mkd_daemon *d, const char *session_id, const char *fmt, ...)
{
	char msg[1024], path[1200];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(msg, sizeof msg, fmt, ap);
	va_end(ap);
	if (session_id && d->store)
		store_path(d->store, "sessions", session_id, "mkj", path, sizeof path);
	skipped(d, session_id && d->store ? path : NULL, "%s", msg);
}

static int valid_name(const char *id)
{
	size_t n = strlen(id);
	if (n == 0 || n > 64)
		return 0;
	for (size_t i = 0; i < n; i++) {
		char c = id[i];
		if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9')))
			return 0;
	}
	return 1;
}

/* ------------------------------------------------------------------------ */
/* Open                                                                     */
/* ------------------------------------------------------------------------ */

int mkd_store_open(mkd_daemon *d)
{
	if (!d->cfg.data_dir[0])
		return 0;
	mkd_store *st = calloc(1, sizeof *st);
	if (!st)
		return -1;
	snprintf(st->dir, sizeof st->dir, "%s", d->cfg.data_dir);
	pthread_mutex_init(&st->bad_lock, NULL);
	if (!strcmp(d->cfg.fsync, "always"))
		st->fsync = 1;
	else if (!strcmp(d->cfg.fsync, "never"))
		st->fsync = 0;
	else {
		fprintf(stderr, "meshikd: --fsync: expected always or never, got '%s'\n", d->cfg.fsync);
		free(st);
		return -1;
	}
	static const char *subs[] = {"", "/blobs", "/models", "/sessions", "/tmp"};
	for (size_t i = 0; i < sizeof subs / sizeof subs[0]; i++) {
		char p[1100];
		snprintf(p, sizeof p, "%s%s", st->dir, subs[i]);
		if (mkdir(p, 0700) && errno != EEXIST) {
			fprintf(stderr, "meshikd: --data-dir: cannot create %s: %s\n", p, strerror(errno));
			free(st);
			return -1;
		}
	}
	/* Our own leftovers in tmp/ are from a crash: never loaded, removed. */
	char tdir[1100];
	snprintf(tdir, sizeof tdir, "%s/tmp", st->dir);
	DIR *dh = opendir(tdir);
	if (!dh) {
		fprintf(stderr, "meshikd: --data-dir: cannot read %s: %s\n", tdir, strerror(errno));
		free(st);
		return -1;
	}
	char probe[1200];
	snprintf(probe, sizeof probe, "%s/probe.%d", tdir, (int)getpid());
	int fd = open(probe, O_WRONLY | O_CREAT | O_TRUNC, 0600);
	if (fd < 0) {
		fprintf(stderr, "meshikd: --data-dir: %s is not writable: %s\n", tdir, strerror(errno));
		closedir(dh);
		free(st);
		return -1;
	}
	close(fd);
	unlink(probe);
	struct dirent *e;
	while ((e = readdir(dh))) {
		if (e->d_name[0] == '.')
			continue;
		/* Another replica's file being written now has its live pid in
		 * the name: only files of dead writers are removed. */
		int pid = atoi(e->d_name); /* tmp names start with the writer's pid */
		if (pid > 0 && pid != (int)getpid() && kill(pid, 0) == 0)
			continue;
		char path[1400];
		snprintf(path, sizeof path, "%s/%s", tdir, e->d_name);
		if (unlink(path) == 0) {
			atomic_fetch_add(&d->metrics.store_skipped, 1);
			mkd_log("store: skipped tmp/%s: a partial write cut short by a crash (never "
			        "loaded; removed)", e->d_name);
		}
	}
	closedir(dh);
	d->store = st;
	mkd_log("store: %s (fsync %s)", st->dir, st->fsync ? "always" : "never");
	return 0;
}

void mkd_store_close(mkd_daemon *d)
{
	if (d->store) {
		pthread_mutex_destroy(&d->store->bad_lock);
		free(d->store->bad);
	}
	free(d->store);
	d->store = NULL;
}

/* ------------------------------------------------------------------------ */
/* Models                                                                   */
/* ------------------------------------------------------------------------ */

cJSON *mkd_model_record_json(const mkd_model_record *m)
{
	cJSON *o = cJSON_CreateObject();
	cJSON_AddStringToObject(o, "id", m->id);
	cJSON_AddStringToObject(o, "name", m->name);
	cJSON_AddNumberToObject(o, "vertices", (double)m->vertex_count);
	cJSON_AddNumberToObject(o, "triangles", (double)m->triangle_count);
	cJSON_AddNumberToObject(o, "examples", (double)m->example_count);
	cJSON_AddNumberToObject(o, "components", (double)m->component_count);
	/* triangles of zero area in the examples (a legitimate pose; PROTOCOL.md) */
	cJSON_AddNumberToObject(o, "collapsed_triangles", (double)m->collapsed_count);
	cJSON_AddNumberToObject(o, "preprocess_ms", m->preprocess_ms);
	cJSON_AddNumberToObject(o, "memory_bytes", (double)m->memory_bytes);
	cJSON *b = cJSON_AddObjectToObject(o, "bounds");
	cJSON_AddItemToObject(b, "min", cJSON_CreateDoubleArray(m->bmin, 3));
	cJSON_AddItemToObject(b, "max", cJSON_CreateDoubleArray(m->bmax, 3));
	return o;
}

int mkd_store_put_model(mkd_daemon *d, mkd_model_record *m, const meshik_model_desc *desc,
                        char *msg, size_t msz)
{
	mkd_store *st = d->store;
	if (!st)
		return 0;
	size_t nv = desc->vertex_count, nt = desc->triangle_count, ne = desc->example_count;
	size_t len = 8 + 24 + 12 * nt + 24 * nv * (1 + ne) + 32;
	unsigned char *buf = malloc(len);
	if (!buf) {
		snprintf(msg, msz, "out of memory");
		return -1;
	}
	unsigned char *p = buf;
	memcpy(p, BLOB_MAGIC, 8);
	put_u64(p + 8, nv);
	put_u64(p + 16, nt);
	put_u64(p + 24, ne);
	p += 32;
	for (size_t i = 0; i < 3 * nt; i++, p += 4)
		put_u32(p, desc->triangles[i]);
	memcpy(p, desc->reference, 24 * nv); /* little-endian hosts (checked at build) */
	p += 24 * nv;
	for (size_t e = 0; e < ne; e++, p += 24 * nv)
		memcpy(p, desc->examples[e], 24 * nv);
	struct sha256_ctx c;
	sha256_init(&c);
	sha256_update(&c, (size_t)(p - buf), buf);
	sha256_digest(&c, 32, p);
	mkd_hex(p, 32, m->blob);
	char name[80];
	snprintf(name, sizeof name, "%s.mkm", m->blob);
	char path[1200];
	store_path(st, "blobs", m->blob, "mkm", path, sizeof path);
	struct stat sb;
	int rc = 0;
	/* Content-addressed: an existing blob of the same size is these bytes
	 * (checked when it is loaded). */
	if (stat(path, &sb) || (size_t)sb.st_size != len)
		rc = write_atomic(st, "blobs", name, buf, len, msg, msz);
	free(buf);
	if (rc)
		return -1;
	cJSON *o = mkd_model_record_json(m);
	cJSON_AddStringToObject(o, "blob", m->blob);
	char *json = cJSON_PrintUnformatted(o);
	cJSON_Delete(o);
	if (!json) {
		snprintf(msg, msz, "out of memory");
		return -1;
	}
	snprintf(name, sizeof name, "%s.json", m->id);
	rc = write_atomic(st, "models", name, json, strlen(json), msg, msz);
	free(json);
	return rc;
}

static int get_size(const cJSON *o, const char *k, size_t *out)
{
	const cJSON *j = cJSON_GetObjectItemCaseSensitive(o, k);
	if (!cJSON_IsNumber(j) || j->valuedouble < 0 || j->valuedouble > 4e9 ||
	    j->valuedouble != floor(j->valuedouble))
		return -1;
	*out = (size_t)j->valuedouble;
	return 0;
}

static int get_vec3(const cJSON *o, const char *k, double *out)
{
	const cJSON *a = cJSON_GetObjectItemCaseSensitive(o, k);
	if (!cJSON_IsArray(a) || cJSON_GetArraySize(a) != 3)
		return -1;
	for (int i = 0; i < 3; i++) {
		const cJSON *x = cJSON_GetArrayItem(a, i);
		if (!cJSON_IsNumber(x) || !isfinite(x->valuedouble))
			return -1;
		out[i] = x->valuedouble;
	}
	return 0;
}

/* Checks a blob's size and SHA-256 (name and trailer). Returns the bytes. */
static unsigned char *read_blob(mkd_store *st, const char *blob, size_t *len, char *why,
                                size_t wsz)
{
	char path[1200];
	store_path(st, "blobs", blob, "mkm", path, sizeof path);
	int err;
	unsigned char *buf = mkd_read_file(path, (size_t)1 << 40, len, &err);
	if (!buf) {
		snprintf(why, wsz, "blob %s: %s", blob, strerror(err));
		return NULL;
	}
	if (*len < 64 || memcmp(buf, BLOB_MAGIC, 8)) {
		snprintf(why, wsz, "blob %s: not a model blob", blob);
		free(buf);
		return NULL;
	}
	uint64_t nv = get_u64(buf + 8), nt = get_u64(buf + 16), ne = get_u64(buf + 24);
	if (nv > ((uint64_t)1 << 32) || nt > ((uint64_t)1 << 32) || ne > 4096 ||
	    *len != 8 + 24 + 12 * nt + 24 * nv * (1 + ne) + 32) {
		snprintf(why, wsz, "blob %s: its size does not match its counts (truncated?)", blob);
		free(buf);
		return NULL;
	}
	unsigned char dig[32];
	char hx[65];
	struct sha256_ctx c;
	sha256_init(&c);
	sha256_update(&c, *len - 32, buf);
	sha256_digest(&c, 32, dig);
	mkd_hex(dig, 32, hx);
	if (memcmp(dig, buf + *len - 32, 32) || strcmp(hx, blob)) {
		snprintf(why, wsz, "blob %s: SHA-256 mismatch (corrupt)", blob);
		free(buf);
		return NULL;
	}
	return buf;
}

/* The stored file <dir>/<id>.<ext> whole (at most max bytes, its name into
 * path), or NULL: no store, a bad id, a file known bad, or unreadable
 * (reported as a skip of `what`, unless it is missing and quiet_missing). */
static unsigned char *read_stored(mkd_daemon *d, const char *dir, const char *id, const char *ext,
                                  const char *what, size_t max, int quiet_missing, char path[1200],
                                  size_t *len)
{
	mkd_store *st = d->store;
	if (!st || !valid_name(id))
		return NULL;
	store_path(st, dir, id, ext, path, 1200);
	if (known_bad(st, path))
		return NULL;
	int err;
	unsigned char *buf = mkd_read_file(path, max, len, &err);
	if (!buf && !(quiet_missing && err == ENOENT))
		skipped(d, path, "%s %s: %s", what, id, strerror(err));
	return buf;
}

int mkd_store_load_model(mkd_daemon *d, const char *id, int quiet_missing, mkd_model_record *m)
{
	char path[1200];
	size_t len;
	char *text = (char *)read_stored(d, "models", id, "json", "model record", 1 << 20, quiet_missing,
	                                 path, &len);
	if (!text)
		return -1;
	cJSON *o = cJSON_ParseWithLength(text, len);
	free(text);
	const cJSON *jid = cJSON_GetObjectItemCaseSensitive(o, "id");
	const cJSON *jname = cJSON_GetObjectItemCaseSensitive(o, "name");
	const cJSON *jblob = cJSON_GetObjectItemCaseSensitive(o, "blob");
	const cJSON *jb = cJSON_GetObjectItemCaseSensitive(o, "bounds");
	const cJSON *jpp = cJSON_GetObjectItemCaseSensitive(o, "preprocess_ms");
	memset(m, 0, sizeof *m);
	size_t mem = 0;
	if (!cJSON_IsObject(o) || !cJSON_IsString(jid) || strcmp(jid->valuestring, id) ||
	    !cJSON_IsString(jname) || !cJSON_IsString(jblob) || strlen(jblob->valuestring) != 64 ||
	    !valid_name(jblob->valuestring) || get_size(o, "vertices", &m->vertex_count) ||
	    get_size(o, "triangles", &m->triangle_count) ||
	    get_size(o, "examples", &m->example_count) ||
	    get_size(o, "components", &m->component_count) || get_size(o, "memory_bytes", &mem) ||
	    !cJSON_IsNumber(jpp) || get_vec3(jb, "min", m->bmin) || get_vec3(jb, "max", m->bmax)) {
		skipped(d, path, "model record %s: not a valid record (bad JSON or missing fields)", id);
		cJSON_Delete(o);
		return -1;
	}
	char why[256];
	size_t blen;
	unsigned char *blob = read_blob(d->store, jblob->valuestring, &blen, why, sizeof why);
	if (!blob || get_u64(blob + 8) != m->vertex_count || get_u64(blob + 16) != m->triangle_count ||
	    get_u64(blob + 24) != m->example_count) {
		skipped(d, path, "model %s: %s", id, blob ? "blob counts differ from the record" : why);
		free(blob);
		cJSON_Delete(o);
		return -1;
	}
	free(blob);
	snprintf(m->id, sizeof m->id, "%s", id);
	snprintf(m->blob, sizeof m->blob, "%s", jblob->valuestring);
	m->name = strdup(jname->valuestring);
	m->preprocess_ms = jpp->valuedouble;
	m->memory_bytes = mem;
	/* records from before collapsed example triangles were accepted have
	 * no count: such a model had none */
	if (get_size(o, "collapsed_triangles", &m->collapsed_count))
		m->collapsed_count = 0;
	cJSON_Delete(o);
	return m->name ? 0 : -1;
}

meshik_model *mkd_store_model_data(mkd_daemon *d, const char *id, const char *blob,
                                   meshik_error *err)
{
	char why[256];
	size_t len;
	unsigned char *buf = d->store ? read_blob(d->store, blob, &len, why, sizeof why) : NULL;
	if (!buf) {
		err->code = MESHIK_EIO;
		snprintf(err->message, sizeof err->message, "the stored model cannot be read: %.180s",
		         d->store ? why : "no store");
		if (d->store) {
			char path[1200];
			store_path(d->store, "blobs", blob, "mkm", path, sizeof path);
			skipped(d, path, "model %s: %s", id, why);
		}
		return NULL;
	}
	size_t nv = get_u64(buf + 8), nt = get_u64(buf + 16), ne = get_u64(buf + 24);
	uint32_t *tri = malloc((3 * nt + 1) * sizeof *tri);
	double *pos = malloc((3 * nv * (1 + ne) + 1) * sizeof *pos);
	const double **ex = malloc((ne + 1) * sizeof *ex);
	meshik_model *mm = NULL;
	if (tri && pos && ex) {
		const unsigned char *p = buf + 32;
		for (size_t i = 0; i < 3 * nt; i++, p += 4)
			tri[i] = get_u32(p);
		memcpy(pos, p, 24 * nv * (1 + ne));
		for (size_t e = 0; e < ne; e++)
			ex[e] = pos + 3 * nv * (1 + e);
		meshik_model_desc desc = {nv, nt, ne, pos, tri, ex};
		mm = meshik_model_create(&desc, err);
	} else {
		err->code = MESHIK_ENOMEM;
		snprintf(err->message, sizeof err->message, "out of memory");
	}
	free(tri);
	free(pos);
	free(ex);
	free(buf);
	return mm;
}

int mkd_store_model_exists(mkd_daemon *d, const char *id)
{
	if (!d->store)
		return 1;
	char path[1200];
	store_path(d->store, "models", id, "json", path, sizeof path);
	return access(path, F_OK) == 0 || errno != ENOENT;
}

/* Removes a model's record, and its blob if no other record names it. */
void mkd_store_delete_model(mkd_daemon *d, const char *id, const char *blob)
{
	mkd_store *st = d->store;
	if (!st)
		return;
	char path[1400], dir[1100];
	store_path(st, "models", id, "json", path, sizeof path);
	unlink(path);
	snprintf(dir, sizeof dir, "%s/models", st->dir);
	if (st->fsync)
		fsync_dir(dir);
	if (!blob[0])
		return;
	DIR *dh = opendir(dir);
	int used = 0;
	struct dirent *e;
	while (dh && !used && (e = readdir(dh))) {
		if (e->d_name[0] == '.')
			continue;
		snprintf(path, sizeof path, "%s/%s", dir, e->d_name);
		size_t len;
		int err;
		char *text = (char *)mkd_read_file(path, 1 << 20, &len, &err);
		if (text && strstr(text, blob))
			used = 1;
		free(text);
	}
	if (dh)
		closedir(dh);
	if (!used) {
		store_path(st, "blobs", blob, "mkm", path, sizeof path);
		unlink(path);
	}
}

/* ------------------------------------------------------------------------ */
/* Session journals                                                         */
/* ------------------------------------------------------------------------ */


static void open_record(mmsg_buf *b, const mkd_session_record *s)
{
	char num[96];
	mmsg_buf_append_lit(b, "{\"t\":\"open\",\"id\":");
	mmsg_json_string(b, s->id);
	mmsg_buf_append_lit(b, ",\"model\":");
	mmsg_json_string(b, s->model);
	mmsg_buf_append_lit(b, ",\"mode\":");
	mmsg_json_string(b, meshik_mode_name(s->mode));
	int k = snprintf(num, sizeof num, ",\"soft_weight\":%.17g", s->soft_weight);
	mmsg_buf_append(b, num, (size_t)k);
	if (s->bones) {
		k = snprintf(num, sizeof num, ",\"bones\":%zu", s->bones);
		mmsg_buf_append(b, num, (size_t)k);
	}
	if (s->regions >= 2) { /* the setting only: the regions are derived again */
		k = snprintf(num, sizeof num, ",\"regions\":%d", s->regions);
		mmsg_buf_append(b, num, (size_t)k);
	}
	mmsg_buf_append_lit(b, ",\"tokens\":{");
	for (int r = 0; r < MKD_ROLE_COUNT; r++) {
		char hx[65];
		mkd_hex(s->token_hash[r], 32, hx);
		k = snprintf(num, sizeof num, "%s\"%s\":\"%s\"", r ? "," : "", mkd_role_name(r), hx);
		mmsg_buf_append(b, num, (size_t)k);
	}
	mmsg_buf_append_lit(b, "}}");
}

static void state_record(mmsg_buf *b, uint64_t pose, const mkd_handle *h, size_t n,
                         const double *w, size_t ne, const mkd_region_state *rs)
{
	mkd_handle_view hv;
	if (mkd_handle_view_init(&hv, h, n)) {
		b->failed = 1;
	} else {
		char num[64];
		int k = snprintf(num, sizeof num, "{\"t\":\"state\",\"pose\":%llu,\"handles\":",
		                 (unsigned long long)pose);
		mmsg_buf_append(b, num, (size_t)k);
		mmsg_json_handles(b, &hv.list);
		mmsg_buf_append_lit(b, ",\"weights\":");
		mmsg_json_doubles(b, w, ne, MMSG_PREC_DOUBLE);
		if (rs && rs->K) /* the solver's state, to resume exactly */
			mkd_region_state_json(b, rs->W, rs->K, ne, rs->scale);
		mmsg_buf_append_lit(b, "}");
	}
	mkd_handle_view_free(&hv);
}

/* Frames a payload as a journal record, appended to out. */
static void frame_record(mmsg_buf *out, const mmsg_buf *payload)
{
	unsigned char h[12];
	memcpy(h, JOURNAL_MAGIC, 4);
	put_u32(h + 4, (uint32_t)payload->len);
	put_u32(h + 8, crc32_of(payload->data, payload->len));
	mmsg_buf_append(out, (const char *)h, 12);
	mmsg_buf_append(out, payload->data, payload->len);
}

static void remember_stat(mkd_journal *j, const struct stat *sb)
{
	j->ver = version_of(sb);
}

static int same_stat(const mkd_journal *j, const struct stat *sb)
{
	return same_version(j->ver, version_of(sb));
}

/* Rewrites the journal as open + one state record. Call with jlock. */
static int rewrite_journal(mkd_daemon *d, mkd_journal *j, const mkd_session_record *s,
                           uint64_t pose, const mkd_handle *h, size_t n, const double *w,
                           const mkd_region_state *rs, char *msg, size_t msz)
{
	mkd_store *st = d->store;
	mmsg_buf rec = {0}, out = {0};
	open_record(&rec, s);
	frame_record(&out, &rec);
	mmsg_buf_reset(&rec);
	state_record(&rec, pose, h, n, w, j->example_count, rs);
	frame_record(&out, &rec);
	int rc = -1;
	if (rec.failed || out.failed) {
		snprintf(msg, msz, "out of memory");
	} else {
		char name[80];
		snprintf(name, sizeof name, "%s.mkj", s->id);
		rc = write_atomic(st, "sessions", name, out.data, out.len, msg, msz);
	}
	mmsg_buf_free(&rec);
	mmsg_buf_free(&out);
	if (rc == 0) {
		char path[1200];
		struct stat sb;
		store_path(st, "sessions", s->id, "mkj", path, sizeof path);
		if (stat(path, &sb) == 0)
			remember_stat(j, &sb);
		j->records = 2;
	}
	return rc;
}

int mkd_store_session_create(mkd_daemon *d, mkd_journal *j, const mkd_session_record *rec,
                             uint64_t pose, const mkd_handle *h, size_t n, const double *w,
                             char *msg, size_t msz)
{
	if (!d->store)
		return 0;
	pthread_mutex_lock(&j->lock);
	int rc = rewrite_journal(d, j, rec, pose, h, n, w, NULL, msg, msz);
	pthread_mutex_unlock(&j->lock);
	return rc;
}

static void write_pose_file(mkd_store *st, const mkd_journal *j, uint64_t pose,
                            const double *positions)
{
	size_t nv = j->vertex_count;
	size_t len = 4 + 4 + 8 + 8 + 24 * nv + 4;
	unsigned char *buf = malloc(len);
	if (!buf)
		return;
	memcpy(buf, POSE_MAGIC, 4);
	put_u32(buf + 4, 1);
	put_u64(buf + 8, pose);
	put_u64(buf + 16, nv);
	memcpy(buf + 24, positions, 24 * nv);
	put_u32(buf + len - 4, crc32_of(buf, len - 4));
	char path[1200];
	store_path(st, "sessions", j->id, "pose", path, sizeof path);
	int fd = open(path, O_WRONLY | O_CREAT | O_CLOEXEC, 0600);
	if (fd >= 0) {
		size_t off = 0;
		while (off < len) {
			ssize_t w = pwrite(fd, buf + off, len - off, (off_t)off);
			if (w < 0 && errno == EINTR)
				continue;
			if (w <= 0)
				break;
			off += (size_t)w;
		}
		if (off == len && ftruncate(fd, (off_t)len)) {
			/* a longer old file is harmless: the CRC covers len bytes */
		}
		close(fd);
	}
	free(buf);
}

mkd_commit_status mkd_store_session_commit(mkd_daemon *d, mkd_journal *j,
                                           const mkd_session_record *s, uint64_t pose,
                                           const mkd_handle *h, size_t n, const double *w,
                                           const double *positions, char *msg, size_t msz)
{
	return mkd_store_session_commit_regions(d, j, s, pose, h, n, w, NULL, positions, msg, msz);
}

mkd_commit_status mkd_store_session_commit_regions(mkd_daemon *d, mkd_journal *j,
                                                   const mkd_session_record *s, uint64_t pose,
                                                   const mkd_handle *h, size_t n, const double *w,
                                                   const mkd_region_state *rs, const double *positions,
                                                   char *msg, size_t msz)
{
	mkd_store *st = d->store;
	if (!st)
		return MKD_COMMIT_OK;
	char path[1200];
	store_path(st, "sessions", s->id, "mkj", path, sizeof path);
	pthread_mutex_lock(&j->lock);
	/* The journal, locked (flock) against the other replicas sharing the
	 * store, must be exactly as this process last left it: otherwise
	 * another replica has served the session since (a failover, then the
	 * load balancer routing it back) and this copy is stale; writing
	 * would fork the session's history. No O_CREAT: a journal deleted
	 * meanwhile is not brought back. */
	int fd = open(path, O_WRONLY | O_APPEND | O_CLOEXEC);
	struct stat sb;
	mkd_commit_status rc = MKD_COMMIT_FAILED;
	if (fd < 0 && errno == ENOENT) {
		snprintf(msg, msz, "session %s was deleted by another replica", s->id);
		rc = MKD_COMMIT_STALE;
	} else if (fd < 0) {
		snprintf(msg, msz, "cannot open the journal %s: %s", path, strerror(errno));
	} else if (flock(fd, LOCK_EX) || fstat(fd, &sb)) {
		snprintf(msg, msz, "cannot lock the journal %s: %s", path, strerror(errno));
	} else if (!same_stat(j, &sb) || sb.st_nlink == 0) {
		snprintf(msg, msz, "session %s was taken over by another replica since this one "
		         "last wrote it", s->id);
		rc = MKD_COMMIT_STALE;
	} else {
		if (j->records + 1 >= JOURNAL_COMPACT_RECORDS || j->ver.size >= JOURNAL_COMPACT_BYTES) {
			rc = rewrite_journal(d, j, s, pose, h, n, w, rs, msg, msz) ? MKD_COMMIT_FAILED : MKD_COMMIT_OK;
		} else {
			mmsg_buf rec = {0}, out = {0};
			state_record(&rec, pose, h, n, w, j->example_count, rs);
			frame_record(&out, &rec);
			if (rec.failed || out.failed) {
				snprintf(msg, msz, "out of memory");
			} else if (write_all(fd, out.data, out.len) || (st->fsync && fdatasync(fd)) ||
			           fstat(fd, &sb)) {
				snprintf(msg, msz, "cannot append to the journal %s: %s", path,
				         strerror(errno));
			} else {
				remember_stat(j, &sb);
				j->records++;
				rc = MKD_COMMIT_OK;
			}
			mmsg_buf_free(&rec);
			mmsg_buf_free(&out);
		}
		/* The pose after the journal: a crash between the two leaves the
		 * journal a pose ahead of the cache, which restore then ignores
		 * (and solves again) for that one unanswered pose; every answered
		 * pose keeps a matching cache, so it comes back bit for bit. */
		if (rc == MKD_COMMIT_OK)
			write_pose_file(st, j, pose, positions);
	}
	if (fd >= 0)
		close(fd); /* releases the flock */
	pthread_mutex_unlock(&j->lock);
	return rc;
}

static void remove_session_files(mkd_store *st, const char *id)
{
	static const char *const exts[] = {"mkj", "pose", "hist", "hpos"};
	char path[1200];
	for (size_t i = 0; i < sizeof exts / sizeof *exts; i++) {
		store_path(st, "sessions", id, exts[i], path, sizeof path);
		unlink(path);
	}
}

void mkd_store_session_delete(mkd_daemon *d, const char *id, mkd_journal *j)
{
	mkd_store *st = d->store;
	if (!st)
		return;
	if (!j) { /* an orphan (registry.c): no journal state, no directory fsync */
		remove_session_files(st, id);
		return;
	}
	char dir[1100];
	pthread_mutex_lock(&j->lock);
	remove_session_files(st, id);
	memset(&j->ver, 0, sizeof j->ver);
	pthread_mutex_unlock(&j->lock);
	snprintf(dir, sizeof dir, "%s/sessions", st->dir);
	if (st->fsync)
		fsync_dir(dir);
}

int mkd_store_session_changed(mkd_daemon *d, mkd_journal *j)
{
	mkd_store *st = d->store;
	if (!st)
		return 0;
	char path[1200];
	store_path(st, "sessions", j->id, "mkj", path, sizeof path);
	struct stat sb;
	pthread_mutex_lock(&j->lock);
	int rc;
	if (stat(path, &sb))
		rc = errno == ENOENT ? -1 : 0;
	else
		rc = !same_stat(j, &sb);
	pthread_mutex_unlock(&j->lock);
	return rc;
}

/* Parses a state record's handles and weights. */
static int parse_state(const cJSON *o, uint64_t *pose, mkd_handle **hout, size_t *nout,
                       double **wout, size_t *neout)
{
	const cJSON *jp = cJSON_GetObjectItemCaseSensitive(o, "pose");
	const cJSON *jh = cJSON_GetObjectItemCaseSensitive(o, "handles");
	const cJSON *jw = cJSON_GetObjectItemCaseSensitive(o, "weights");
	if (!cJSON_IsNumber(jp) || jp->valuedouble < 0 || !cJSON_IsArray(jh) || !cJSON_IsArray(jw))
		return -1;
	size_t ne = (size_t)cJSON_GetArraySize(jw);
	double *w = malloc((ne + 1) * sizeof *w);
	size_t n = (size_t)cJSON_GetArraySize(jh);
	mkd_handle *h = calloc(n + 1, sizeof *h);
	if (!h || !w) {
		free(h);
		free(w);
		return -1;
	}
	size_t i = 0;
	const cJSON *e;
	cJSON_ArrayForEach(e, jh) {
		const cJSON *jv = cJSON_GetObjectItemCaseSensitive(e, "vertex");
		const cJSON *jo = cJSON_GetObjectItemCaseSensitive(e, "owner");
		if (!cJSON_IsNumber(jv) || jv->valuedouble < 0 || jv->valuedouble > (double)UINT32_MAX ||
		    get_vec3(e, "position", h[i].pos) || (i && jv->valuedouble <= h[i - 1].vertex)) {
			free(h);
			free(w);
			return -1;
		}
		h[i].vertex = (uint32_t)jv->valuedouble;
		snprintf(h[i].owner, sizeof h[i].owner, "%s", cJSON_IsString(jo) ? jo->valuestring : "");
		i++;
	}
	size_t k = 0;
	cJSON_ArrayForEach(e, jw) {
		if (!cJSON_IsNumber(e) || !isfinite(e->valuedouble)) {
			free(h);
			free(w);
			return -1;
		}
		w[k++] = e->valuedouble;
	}
	*pose = (uint64_t)jp->valuedouble;
	*hout = h;
	*nout = n;
	*wout = w;
	*neout = ne;
	return 0;
}

void mkd_region_state_json(mmsg_buf *b, const double *W, size_t count, size_t ne, double scale)
{
	char num[64];
	mmsg_buf_append_lit(b, ",\"region_weights\":");
	mmsg_json_doubles(b, W, count * ne, MMSG_PREC_DOUBLE);
	int k = snprintf(num, sizeof num, ",\"region_scale\":%.17g", scale);
	mmsg_buf_append(b, num, (size_t)k);
}

int mkd_region_state_parse(const cJSON *o, size_t ne, double **Wout, size_t *count, double *scale)
{
	const cJSON *jr = cJSON_GetObjectItemCaseSensitive(o, "region_weights");
	const cJSON *js = cJSON_GetObjectItemCaseSensitive(o, "region_scale");
	*Wout = NULL;
	*count = 0;
	if (!jr && !js)
		return 0;
	size_t n = cJSON_IsArray(jr) ? (size_t)cJSON_GetArraySize(jr) : 0;
	if (!n || !ne || n % ne || n / ne > 256 || !cJSON_IsNumber(js) || !isfinite(js->valuedouble) ||
	    js->valuedouble < 0)
		return -1;
	double *W = malloc(n * sizeof *W);
	if (!W)
		return -1;
	size_t k = 0;
	const cJSON *e;
	cJSON_ArrayForEach(e, jr) {
		if (!cJSON_IsNumber(e) || !isfinite(e->valuedouble)) {
			free(W);
			return -1;
		}
		W[k++] = e->valuedouble;
	}
	*Wout = W;
	*count = n / ne;
	*scale = js->valuedouble;
	return 0;
}

/* A journal's replay: its open record, its last good state record, and
 * where and why it stopped early (torn NULL: read to the end). */
typedef struct replay {
	cJSON *open, *last;
	size_t records, good;
	const char *torn;
} replay;

static void replay_journal(const unsigned char *buf, size_t len, replay *rp)
{
	size_t off = 0;
	while (off < len) {
		if (len - off < 12 || memcmp(buf + off, JOURNAL_MAGIC, 4)) {
			rp->torn = len - off < 12 ? "a record header cut short" : "bad record magic";
			return;
		}
		uint32_t n = get_u32(buf + off + 4), crc = get_u32(buf + off + 8);
		if (n > RECORD_MAX || n > len - off - 12) {
			rp->torn = "a record cut short";
			return;
		}
		if (crc32_of(buf + off + 12, n) != crc) {
			rp->torn = "a record with a bad CRC";
			return;
		}
		cJSON *o = cJSON_ParseWithLength((const char *)buf + off + 12, n);
		const cJSON *t = cJSON_GetObjectItemCaseSensitive(o, "t");
		if (!cJSON_IsString(t) || strcmp(t->valuestring, rp->records ? "state" : "open")) {
			cJSON_Delete(o);
			rp->torn = "a record that is not the expected JSON";
			return;
		}
		if (rp->records == 0) {
			rp->open = o;
		} else {
			cJSON_Delete(rp->last);
			rp->last = o;
		}
		rp->records++;
		off += 12 + n;
		rp->good = off;
	}
}

/* The open record's settings: 0, or -1 when it is not a valid session. */
static int parse_open(const cJSON *open, const char *id, mkd_session_record *rec)
{
	const cJSON *jid = cJSON_GetObjectItemCaseSensitive(open, "id");
	const cJSON *jm = cJSON_GetObjectItemCaseSensitive(open, "model");
	const cJSON *jmode = cJSON_GetObjectItemCaseSensitive(open, "mode");
	const cJSON *jw = cJSON_GetObjectItemCaseSensitive(open, "soft_weight");
	const cJSON *jt = cJSON_GetObjectItemCaseSensitive(open, "tokens");
	const cJSON *jb = cJSON_GetObjectItemCaseSensitive(open, "bones");
	/* absent in journals of the other modes (and older ones) */
	int bones_ok = !jb || (cJSON_IsNumber(jb) && jb->valuedouble >= 1 && jb->valuedouble <= MESHIK_REDUCED_MAX_BONES &&
	                       jb->valuedouble == floor(jb->valuedouble));
	int tok_ok = cJSON_IsObject(jt);
	for (int r = 0; tok_ok && r < MKD_ROLE_COUNT; r++) {
		const cJSON *x = cJSON_GetObjectItemCaseSensitive(jt, mkd_role_name(r));
		tok_ok = cJSON_IsString(x) && mkd_unhex(x->valuestring, rec->token_hash[r], 32) == 0;
	}
	int mode = cJSON_IsString(jmode) ? meshik_mode_parse(jmode->valuestring) : -1;
	/* "regions" is optional (absent: one weight vector) */
	const cJSON *jr = cJSON_GetObjectItemCaseSensitive(open, "regions");
	int regions = cJSON_IsNumber(jr) && jr->valuedouble >= 2 && jr->valuedouble <= 256 &&
	              mode == MESHIK_NONLINEAR ? (int)jr->valuedouble : 0;
	if (!cJSON_IsString(jid) || strcmp(jid->valuestring, id) || !cJSON_IsString(jm) ||
	    strlen(jm->valuestring) >= sizeof rec->model || mode < 0 || !cJSON_IsNumber(jw) ||
	    !isfinite(jw->valuedouble) || jw->valuedouble < 0 || !tok_ok || (jr && !regions) ||
	    !bones_ok)
		return -1;
	snprintf(rec->id, sizeof rec->id, "%s", id);
	snprintf(rec->model, sizeof rec->model, "%s", jm->valuestring);
	rec->mode = (meshik_mode)mode;
	rec->soft_weight = jw->valuedouble;
	rec->regions = regions;
	rec->bones = jb ? (size_t)jb->valuedouble : 0;
	return 0;
}

int mkd_store_load_session(mkd_daemon *d, const char *id, int quiet_missing,
                           mkd_stored_session *out)
{
	memset(out, 0, sizeof *out);
	char path[1200];
	size_t len;
	unsigned char *buf = read_stored(d, "sessions", id, "mkj", "session journal", (size_t)1 << 32,
	                                 quiet_missing, path, &len);
	if (!buf)
		return -1;
	struct stat sb;
	if (stat(path, &sb) == 0)
		out->ver = version_of(&sb);
	replay rp = {0};
	replay_journal(buf, len, &rp);
	free(buf);
	int rc = -1;
	if (!rp.open || !rp.last || parse_open(rp.open, id, &out->rec)) {
		skipped(d, path, "session journal %s: %s", id,
		        !rp.open ? (rp.torn ? rp.torn : "empty") : "its first records are not a valid session");
	} else if (parse_state(rp.last, &out->pose, &out->handles, &out->handle_count, &out->weights,
	                       &out->weight_count) ||
	           mkd_region_state_parse(rp.last, out->weight_count, &out->region_weights, &out->region_count, &out->region_scale)) {
		free(out->handles);
		free(out->weights);
		out->handles = NULL;
		out->weights = NULL;
		skipped(d, path, "session journal %s: its last state record is not valid", id);
	} else {
		rc = 0;
		/* A torn tail: the journal is rewritten without it at this
		 * replica's next commit (compaction due), never by a load. */
		out->records = rp.torn ? JOURNAL_COMPACT_RECORDS : rp.records;
		out->torn = rp.torn;
		out->good_bytes = rp.good;
		out->good_records = rp.records;
	}
	cJSON_Delete(rp.open);
	cJSON_Delete(rp.last);
	return rc;
}

int mkd_store_load_pose(mkd_daemon *d, const mkd_journal *j, uint64_t pose, double *positions)
{
	mkd_store *st = d->store;
	if (!st)
		return -1;
	char path[1200];
	store_path(st, "sessions", j->id, "pose", path, sizeof path);
	size_t nv = j->vertex_count, len;
	int err;
	unsigned char *buf = mkd_read_file(path, 64 + 24 * nv, &len, &err);
	int rc = -1;
	if (buf && len == 28 + 24 * nv && !memcmp(buf, POSE_MAGIC, 4) && get_u32(buf + 4) == 1 &&
	    get_u64(buf + 8) == pose && get_u64(buf + 16) == nv &&
	    crc32_of(buf, len - 4) == get_u32(buf + len - 4)) {
		memcpy(positions, buf + 24, 24 * nv);
		rc = 0;
		for (size_t i = 0; i < 3 * nv; i++)
			if (!isfinite(positions[i]))
				rc = -1;
	}
	free(buf);
	return rc;
}

/* ------------------------------------------------------------------------ */
/* Start-up scan                                                            */
/* ------------------------------------------------------------------------ */

/* Calls fn(arg, id) for every `<id>.<ext>` in sub/ (id valid). */
static void scan_dir(mkd_daemon *d, const char *sub, const char *ext,
                     void (*fn)(void *, const char *), void *arg)
{
	char dir[1100];
	snprintf(dir, sizeof dir, "%s/%s", d->store->dir, sub);
	DIR *dh = opendir(dir);
	if (!dh)
		return;
	struct dirent *e;
	size_t el = strlen(ext);
	while ((e = readdir(dh))) {
		size_t n = strlen(e->d_name);
		if (e->d_name[0] == '.' || n <= el + 1 || n - el - 1 >= 64 ||
		    strcmp(e->d_name + n - el, ext) || e->d_name[n - el - 1] != '.')
			continue;
		char id[64];
		memcpy(id, e->d_name, n - el - 1);
		id[n - el - 1] = 0;
		if (!valid_name(id)) {
			char path[1400];
			snprintf(path, sizeof path, "%s/%s", dir, e->d_name);
			skipped(d, path, "%s/%s: not a name meshikd writes", sub, e->d_name);
			continue;
		}
		fn(arg, id);
	}
	closedir(dh);
}

void mkd_store_each(mkd_daemon *d, int sessions, void (*fn)(void *arg, const char *id), void *arg)
{
	if (d->store)
		scan_dir(d, sessions ? "sessions" : "models", sessions ? "mkj" : "json", fn, arg);
}

/* ------------------------------------------------------------------------ */
/* History: <id>.hist (poses and notes) and <id>.hpos (their positions)     */
/* ------------------------------------------------------------------------ */

/*
 * The journal is compacted, so it cannot be the history. <id>.hist holds
 * one record per committed pose and per note, framed like the journal's
 * (magic, length, CRC), appended and fdatasynced under the journal's lock
 * before the update is answered, and never compacted. <id>.hpos holds
 * each pose's double positions as they were answered, in fixed-size
 * records ("MKH1", pose, positions, CRC): a past pose is served with the
 * very bytes it had live. It is written like the pose cache, without
 * fsync (it survives kill -9, the page cache does); a record that is
 * missing or fails its CRC is rebuilt by solving its journaled handles
 * (history.c). The cost is 24 bytes per vertex per pose on disk, which
 * the pose cache already writes today, in place.
 */
#define HIST_MAGIC "MKH1"

static size_t hpos_record_size(size_t nv)
{
	return 16 + 24 * nv + 8;
}

int mkd_store_history_append(mkd_daemon *d, const mkd_journal *s, const char *json, size_t len,
                             uint64_t pose, const double *positions, char *msg, size_t msz)
{
	mkd_store *st = d->store;
	if (!st)
		return 0;
	char path[1200];
	store_path(st, "sessions", s->id, "hist", path, sizeof path);
	mmsg_buf payload = {0}, out = {0};
	mmsg_buf_append(&payload, json, len);
	frame_record(&out, &payload);
	int rc = -1;
	int fd = open(path, O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC, 0600);
	if (payload.failed || out.failed)
		snprintf(msg, msz, "out of memory");
	else if (fd < 0)
		snprintf(msg, msz, "cannot open %s: %s", path, strerror(errno));
	else if (write_all(fd, out.data, out.len) || (st->fsync && fdatasync(fd)))
		snprintf(msg, msz, "cannot append to %s: %s", path, strerror(errno));
	else
		rc = 0;
	if (fd >= 0)
		close(fd);
	mmsg_buf_free(&payload);
	mmsg_buf_free(&out);
	if (rc || !positions)
		return rc;
	size_t nv = s->vertex_count, rs = hpos_record_size(nv);
	unsigned char *buf = malloc(rs);
	store_path(st, "sessions", s->id, "hpos", path, sizeof path);
	fd = buf ? open(path, O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC, 0600) : -1;
	struct stat sb;
	if (fd >= 0 && fstat(fd, &sb) == 0 && (size_t)sb.st_size % rs &&
	    ftruncate(fd, sb.st_size - (off_t)((size_t)sb.st_size % rs))) {
		/* (a record cut short stays: the CRC check skips it) */
	}
	if (fd >= 0) {
		memcpy(buf, HIST_MAGIC, 4);
		put_u32(buf + 4, 0);
		put_u64(buf + 8, pose);
		memcpy(buf + 16, positions, 24 * nv);
		put_u32(buf + rs - 8, crc32_of(buf, rs - 8));
		put_u32(buf + rs - 4, 0);
		/* (a failure here only costs a solve when the pose is asked for) */
		if (write_all(fd, buf, rs)) {
		}
		close(fd);
	}
	free(buf);
	return 0;
}

int mkd_store_history_read(mkd_daemon *d, const mkd_journal *s,
                           void (*fn)(void *arg, const char *json, size_t len), void *arg)
{
	mkd_store *st = d->store;
	if (!st)
		return 0;
	char path[1200];
	store_path(st, "sessions", s->id, "hist", path, sizeof path);
	size_t len;
	int err;
	unsigned char *buf = mkd_read_file(path, (size_t)1 << 34, &len, &err);
	if (!buf)
		return 0;
	size_t off = 0, dropped = 0, first_bad = 0, start;
	while (off + 12 <= len) {
		uint32_t n = get_u32(buf + off + 4), crc = get_u32(buf + off + 8);
		if (!memcmp(buf + off, JOURNAL_MAGIC, 4) && n <= RECORD_MAX && n <= len - off - 12 &&
		    crc32_of(buf + off + 12, n) == crc) {
			fn(arg, (const char *)buf + off + 12, n);
			off += 12 + n;
			continue;
		}
		/* A record cut short by a crash, with later appends behind it (the
		 * file is never rewritten): skip to the next good record. */
		if (!dropped)
			first_bad = off;
		start = off++;
		while (off + 12 <= len && memcmp(buf + off, JOURNAL_MAGIC, 4))
			off++;
		if (off + 12 > len)
			off = len;
		dropped += off - start;
	}
	if (off < len) {
		if (!dropped)
			first_bad = off;
		dropped += len - off;
	}
	if (dropped)
		skipped(d, NULL, "history %s: %zu bytes of torn or damaged records from byte %zu "
		        "(the records around them are kept)", s->id, dropped, first_bad);
	free(buf);
	return 0;
}

/* Reads record k of an open .hpos file into buf; its pose, or UINT64_MAX. */
static uint64_t hpos_pose_at(int fd, size_t k, unsigned char *buf, size_t rs)
{
	ssize_t got = pread(fd, buf, rs, (off_t)(k * rs));
	if (got != (ssize_t)rs || memcmp(buf, HIST_MAGIC, 4))
		return UINT64_MAX;
	return get_u64(buf + 8);
}

int mkd_store_history_pose(mkd_daemon *d, const mkd_journal *s, uint64_t pose,
                           double *positions)
{
	mkd_store *st = d->store;
	if (!st)
		return -1;
	char path[1200];
	store_path(st, "sessions", s->id, "hpos", path, sizeof path);
	int fd = open(path, O_RDONLY | O_CLOEXEC);
	struct stat sb;
	if (fd < 0)
		return -1;
	size_t nv = s->vertex_count, rs = hpos_record_size(nv);
	unsigned char *buf = fstat(fd, &sb) == 0 ? malloc(rs) : NULL;
	int rc = -1;
	if (buf) {
		/* Poses increase along the file: binary search on the records. */
		size_t lo = 0, hi = (size_t)sb.st_size / rs;
		while (lo < hi) {
			size_t mid = lo + (hi - lo) / 2;
			uint64_t p = hpos_pose_at(fd, mid, buf, rs);
			if (p == pose) {
				if (crc32_of(buf, rs - 8) == get_u32(buf + rs - 8)) {
					memcpy(positions, buf + 16, 24 * nv);
					rc = 0;
				}
				break;
			}
			if (p == UINT64_MAX)
				break;
			if (p < pose)
				lo = mid + 1;
			else
				hi = mid;
		}
	}
	free(buf);
	close(fd);
	for (size_t i = 0; rc == 0 && i < 3 * nv; i++)
		if (!isfinite(positions[i]))
			rc = -1;
	return rc;
}
