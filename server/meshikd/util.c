/* util.c - the helpers every layer may call: log, clock, random ids, hex,
 * whole-file reads, roles, meshik status codes, the replica name. */
#include <errno.h>
#include <fcntl.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "util.h"

void mkd_log(const char *fmt, ...)
{
	char line[2048];
	struct timespec ts;
	struct tm tm;
	clock_gettime(CLOCK_REALTIME, &ts);
	gmtime_r(&ts.tv_sec, &tm);
	int n = snprintf(line, sizeof line, "%04d-%02d-%02dT%02d:%02d:%02d.%03ldZ ",
	                 tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min,
	                 tm.tm_sec, ts.tv_nsec / 1000000);
	va_list ap;
	va_start(ap, fmt);
	if (n > 0 && (size_t)n < sizeof line)
		vsnprintf(line + n, sizeof line - (size_t)n, fmt, ap);
	va_end(ap);
	size_t len = strlen(line);
	if (len + 1 < sizeof line) {
		line[len++] = '\n';
		line[len] = 0;
	}
	/* One write per line so that lines of concurrent threads never mix. */
	if (fwrite(line, 1, len, stderr) != len) {
		/* stderr gone: nothing sensible to do */
	}
}

double mkd_now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

int mkd_random_bytes(void *buf, size_t n)
{
	unsigned char *p = buf;
	while (n > 0) {
		ssize_t got = getrandom(p, n, 0);
		if (got < 0) {
			if (errno == EINTR)
				continue;
			return -1;
		}
		p += got;
		n -= (size_t)got;
	}
	return 0;
}

void mkd_hex(const unsigned char *in, size_t n, char *out)
{
	static const char digits[] = "0123456789abcdef";
	for (size_t i = 0; i < n; i++) {
		out[2 * i] = digits[in[i] >> 4];
		out[2 * i + 1] = digits[in[i] & 15];
	}
	out[2 * n] = 0;
}

int mkd_unhex(const char *s, unsigned char *out, size_t n)
{
	if (strlen(s) != 2 * n)
		return -1;
	for (size_t i = 0; i < 2 * n; i++) {
		char c = s[i];
		int v = c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1;
		if (v < 0)
			return -1;
		if (i % 2 == 0)
			out[i / 2] = (unsigned char)(v << 4);
		else
			out[i / 2] |= (unsigned char)v;
	}
	return 0;
}

int mkd_random_hex(char *out, size_t nbytes)
{
	unsigned char rnd[64];
	if (nbytes > sizeof rnd || mkd_random_bytes(rnd, nbytes))
		return -1;
	mkd_hex(rnd, nbytes, out);
	return 0;
}

unsigned char *mkd_read_file(const char *path, size_t max, size_t *len, int *err)
{
	int fd = open(path, O_RDONLY | O_CLOEXEC);
	*err = 0;
	if (fd < 0) {
		*err = errno;
		return NULL;
	}
	struct stat sb;
	if (fstat(fd, &sb) || sb.st_size < 0 || (size_t)sb.st_size > max) {
		*err = EFBIG;
		close(fd);
		return NULL;
	}
	size_t n = (size_t)sb.st_size, got = 0;
	unsigned char *buf = malloc(n + 1);
	while (buf && got < n) {
		ssize_t r = read(fd, buf + got, n - got);
		if (r < 0 && errno == EINTR)
			continue;
		if (r <= 0)
			break;
		got += (size_t)r;
	}
	close(fd);
	if (!buf || got != n) {
		*err = buf ? EIO : ENOMEM;
		free(buf);
		return NULL;
	}
	buf[n] = 0;
	*len = n;
	return buf;
}

int mkd_handle_view_init(mkd_handle_view *v, const mkd_handle *h, size_t n)
{
	memset(v, 0, sizeof *v);
	v->vertices = malloc((n + 1) * sizeof *v->vertices);
	v->positions = malloc((3 * n + 1) * sizeof *v->positions);
	v->owners = malloc((n + 1) * sizeof *v->owners);
	if (!v->vertices || !v->positions || !v->owners) {
		mkd_handle_view_free(v);
		return -1;
	}
	for (size_t i = 0; i < n; i++) {
		v->vertices[i] = h[i].vertex;
		memcpy(v->positions + 3 * i, h[i].pos, sizeof h[i].pos);
		v->owners[i] = h[i].owner;
	}
	v->list = (mmsg_handle_list){n, v->vertices, v->positions, (const char *const *)v->owners};
	return 0;
}

void mkd_handle_view_free(mkd_handle_view *v)
{
	free(v->vertices);
	free(v->positions);
	free(v->owners);
	memset(v, 0, sizeof *v);
}

static const char *const role_names[MKD_ROLE_COUNT] = {"owner", "editor", "viewer"};

const char *mkd_role_name(int role)
{
	return role >= 0 && role < MKD_ROLE_COUNT ? role_names[role] : "none";
}

void mkd_status_of_meshik(int meshik_code, unsigned *status, const char **code)
{
	switch (meshik_code) {
	case MESHIK_EINVAL: *status = 400; *code = "bad_request"; break;
	case MESHIK_ENOMEM: *status = 503; *code = "too_many"; break;
	case MESHIK_EPARSE: *status = 422; *code = "invalid_mesh"; break;
	case MESHIK_EMESH: *status = 422; *code = "invalid_mesh"; break;
	case MESHIK_EMISMATCH: *status = 422; *code = "mismatch"; break;
	case MESHIK_EHANDLES: *status = 422; *code = "invalid_handles"; break;
	case MESHIK_ENUMERIC: *status = 500; *code = "numeric"; break;
	case MESHIK_ELIMIT: *status = 422; *code = "limit_exceeded"; break;
	case MESHIK_EIO: *status = 503; *code = "storage"; break;
	default: *status = 500; *code = "internal"; break;
	}
}

void mkd_replica_publish(mkd_daemon *d)
{
	atomic_store(&d->replica_ready, 1);
}

const char *mkd_replica(const mkd_daemon *d)
{
	return atomic_load(&d->replica_ready) && d->cfg.replica[0] ? d->cfg.replica : NULL;
}
