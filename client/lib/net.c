/*
 * net.c - TCP sockets with deadlines.
 *
 * Every socket is non-blocking and every wait is a poll() bounded by an
 * absolute deadline on the monotonic clock, so that no call of the library
 * can hang longer than the caller's timeout, whatever the server does
 * (accepts and never answers, trickles bytes, vanishes). Writes use
 * MSG_NOSIGNAL so that a dropped connection is an error code, not SIGPIPE.
 */
#include "mkc_internal.h"

#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <string.h>
#include <sys/random.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

int64_t mkc_now_ms(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

void mkc_random(void *buf, size_t n)
{
	uint8_t *p = buf;
	while (n > 0) {
		ssize_t r = getrandom(p, n, 0);
		if (r < 0) {
			if (errno == EINTR)
				continue;
			/* getrandom cannot fail on Linux >= 3.17 short of EINTR;
			 * fall back to a clock mix rather than leave zeros. */
			uint64_t t = (uint64_t)mkc_now_ms() * 6364136223846793005ull + (uintptr_t)p;
			for (; n > 0; n--, p++) {
				t = t * 6364136223846793005ull + 1442695040888963407ull;
				*p = (uint8_t)(t >> 56);
			}
			return;
		}
		p += r;
		n -= (size_t)r;
	}
}

/* Waits for `events` on fd until the deadline: 1 ready, 0 timed out. */
static int wait_fd(int fd, short events, int64_t deadline_ms)
{
	for (;;) {
		int64_t left = deadline_ms - mkc_now_ms();
		if (left <= 0)
			return 0;
		struct pollfd p = { .fd = fd, .events = events };
		int r = poll(&p, 1, left > 1000000 ? 1000000 : (int)left);
		if (r > 0)
			return 1;
		if (r < 0 && errno != EINTR)
			return 1; /* let the following syscall report the error */
	}
}

int mkc_net_connect(const char *host, const char *port, int64_t deadline_ms, mkc_error *err)
{
	struct addrinfo hints, *res = NULL;
	memset(&hints, 0, sizeof hints);
	hints.ai_family = AF_UNSPEC;
	hints.ai_socktype = SOCK_STREAM;
	int g = getaddrinfo(host, port, &hints, &res);
	if (g != 0)
		return mkc_fail(err, MKC_ECONNECT, "cannot resolve %s: %s", host, gai_strerror(g));
	int last_errno = 0, timed_out = 0;
	for (struct addrinfo *a = res; a; a = a->ai_next) {
		int fd = socket(a->ai_family, a->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC, a->ai_protocol);
		if (fd < 0) {
			last_errno = errno;
			continue;
		}
		int one = 1;
		setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
		if (connect(fd, a->ai_addr, a->ai_addrlen) == 0) {
			freeaddrinfo(res);
			return fd;
		}
		if (errno == EINPROGRESS) {
			if (!wait_fd(fd, POLLOUT, deadline_ms)) {
				timed_out = 1;
				close(fd);
				break;
			}
			int soerr = 0;
			socklen_t sl = sizeof soerr;
			getsockopt(fd, SOL_SOCKET, SO_ERROR, &soerr, &sl);
			if (soerr == 0) {
				freeaddrinfo(res);
				return fd;
			}
			last_errno = soerr;
		} else {
			last_errno = errno;
		}
		close(fd);
	}
	freeaddrinfo(res);
	if (timed_out)
		return mkc_fail(err, MKC_ETIMEOUT, "connecting to %s:%s timed out", host, port);
	if (last_errno == ECONNREFUSED)
		return mkc_fail(err, MKC_ECONNECT, "connection to %s:%s refused (is meshikd running?)", host, port);
	return mkc_fail(err, MKC_ECONNECT, "cannot connect to %s:%s: %s", host, port, strerror(last_errno));
}

int mkc_net_write_all(int fd, const void *data, size_t n, int64_t deadline_ms, mkc_error *err)
{
	const char *p = data;
	while (n > 0) {
		ssize_t w = send(fd, p, n, MSG_NOSIGNAL);
		if (w > 0) {
			p += w;
			n -= (size_t)w;
			continue;
		}
		if (w < 0 && errno == EINTR)
			continue;
		if (w < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
			if (!wait_fd(fd, POLLOUT, deadline_ms))
				return mkc_fail(err, MKC_ETIMEOUT, "sending to the server timed out");
			continue;
		}
		return mkc_fail(err, MKC_ECLOSED, "connection lost while sending: %s",
		                w < 0 ? strerror(errno) : "closed");
	}
	return MKC_OK;
}

long mkc_net_read(int fd, void *buf, size_t n, int64_t deadline_ms, mkc_error *err)
{
	for (;;) {
		ssize_t r = recv(fd, buf, n, 0);
		if (r >= 0)
			return (long)r;
		if (errno == EINTR)
			continue;
		if (errno == EAGAIN || errno == EWOULDBLOCK) {
			if (!wait_fd(fd, POLLIN, deadline_ms))
				return mkc_fail(err, MKC_ETIMEOUT, "the server did not answer in time");
			continue;
		}
		return mkc_fail(err, MKC_ECLOSED, "connection lost while receiving: %s", strerror(errno));
	}
}
