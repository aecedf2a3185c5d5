/*
 * net.c - the libcurl transport shared by HTTP requests (http.c) and the
 * stream (stream.c): process-wide initialisation, the options every easy
 * handle gets, the mapping of curl's failures to mkc_status, and raw
 * send/receive with deadlines on a CURLOPT_CONNECT_ONLY connection.
 *
 * Every transfer is bounded by the caller's timeout (CURLOPT_TIMEOUT_MS;
 * the raw calls poll() up to an absolute deadline on the monotonic clock),
 * so that no call of the library hangs longer than that, whatever the
 * server does. TLS is verified (peer and host name) unless the client says
 * insecure; CURLOPT_CAINFO replaces the system store when a CA file is
 * given. Proxies come from the environment (libcurl's default), so
 * https_proxy reaches requests and streams alike.
 */
#include "mkc_internal.h"

#include <curl/curl.h>
#include <errno.h>
#include <poll.h>
#include <pthread.h>
#include <string.h>
#include <sys/random.h>
#include <time.h>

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

static pthread_once_t global_once = PTHREAD_ONCE_INIT;
static CURLcode global_rc = CURLE_FAILED_INIT;

static void global_init(void)
{
	global_rc = curl_global_init(CURL_GLOBAL_DEFAULT);
}

int mkc_net_global_init(mkc_error *err)
{
	pthread_once(&global_once, global_init);
	if (global_rc != CURLE_OK)
		return mkc_fail(err, MKC_ENOMEM, "libcurl initialisation failed: %s", curl_easy_strerror(global_rc));
	return MKC_OK;
}

int mkc_net_setup(void *curl, const char *url, const mkc_tls *tls, int timeout_ms, char *errbuf)
{
	CURLcode rc = CURLE_OK;
#define SET(opt, val) do { if (rc == CURLE_OK) rc = curl_easy_setopt(curl, opt, val); } while (0)
	errbuf[0] = '\0';
	SET(CURLOPT_ERRORBUFFER, errbuf);
	SET(CURLOPT_URL, url);
	SET(CURLOPT_PROTOCOLS_STR, "http,https");
	SET(CURLOPT_NOSIGNAL, 1L);
	SET(CURLOPT_TCP_NODELAY, 1L);
	SET(CURLOPT_TIMEOUT_MS, (long)timeout_ms);
	SET(CURLOPT_CONNECTTIMEOUT_MS, (long)timeout_ms);
	SET(CURLOPT_USERAGENT, "meshik-client/" MKC_VERSION_STRING);
	SET(CURLOPT_SSL_VERIFYPEER, tls->insecure ? 0L : 1L);
	SET(CURLOPT_SSL_VERIFYHOST, tls->insecure ? 0L : 2L);
	if (tls->ca_file[0])
		SET(CURLOPT_CAINFO, tls->ca_file);
#undef SET
	return rc;
}

/* curl's message, or its generic text for rc when the buffer is empty. */
static const char *curl_message(int rc, const char *errbuf)
{
	return errbuf && errbuf[0] ? errbuf : curl_easy_strerror((CURLcode)rc);
}

int mkc_net_fail(mkc_error *err, void *curl, int rc, const char *errbuf, const mkc_url *u)
{
	const char *m = curl_message(rc, errbuf);
	long os_errno = 0;
	switch ((CURLcode)rc) {
	case CURLE_COULDNT_CONNECT:
		if (curl)
			curl_easy_getinfo(curl, CURLINFO_OS_ERRNO, &os_errno);
		if (os_errno == ECONNREFUSED)
			return mkc_fail(err, MKC_ECONNECT, "connection to %s refused (is meshikd running?)", u->hostport);
		return mkc_fail(err, MKC_ECONNECT, "cannot connect to %s: %s", u->hostport, m);
	case CURLE_COULDNT_RESOLVE_HOST:
	case CURLE_COULDNT_RESOLVE_PROXY:
		return mkc_fail(err, MKC_ECONNECT, "cannot resolve: %s", m);
	case CURLE_OPERATION_TIMEDOUT:
		return mkc_fail(err, MKC_ETIMEOUT, "%s: the server did not answer in time (%s)", u->hostport, m);
	case CURLE_PEER_FAILED_VERIFICATION:
		return mkc_fail(err, MKC_ETLS, "TLS: the certificate of %s is refused: %s (a ca_file with the CA "
		                "that signed it, or insecure, changes that)", u->hostport, m);
	case CURLE_SSL_CONNECT_ERROR:
	case CURLE_SSL_CERTPROBLEM:
	case CURLE_SSL_CIPHER:
	case CURLE_SSL_CACERT_BADFILE:
	case CURLE_SSL_ISSUER_ERROR:
	case CURLE_SSL_CRL_BADFILE:
	case CURLE_SSL_PINNEDPUBKEYNOTMATCH:
	case CURLE_SSL_INVALIDCERTSTATUS:
	case CURLE_SSL_ENGINE_NOTFOUND:
	case CURLE_SSL_ENGINE_SETFAILED:
	case CURLE_SSL_ENGINE_INITFAILED:
	case CURLE_SSL_SHUTDOWN_FAILED:
	case CURLE_USE_SSL_FAILED:
		return mkc_fail(err, MKC_ETLS, "TLS with %s failed: %s", u->hostport, m);
	case CURLE_OUT_OF_MEMORY:
		return mkc_fail(err, MKC_ENOMEM, "out of memory (libcurl)");
	case CURLE_URL_MALFORMAT:
	case CURLE_UNSUPPORTED_PROTOCOL:
	case CURLE_BAD_FUNCTION_ARGUMENT:
		return mkc_fail(err, MKC_EINVAL, "%s", m);
	case CURLE_GOT_NOTHING:
		return mkc_fail(err, MKC_ECLOSED, "%s closed the connection without answering", u->hostport);
	case CURLE_SEND_ERROR:
	case CURLE_RECV_ERROR:
	case CURLE_PARTIAL_FILE:
	case CURLE_ABORTED_BY_CALLBACK:
		return mkc_fail(err, MKC_ECLOSED, "connection to %s lost: %s", u->hostport, m);
	default:
		return mkc_fail(err, MKC_EPROTOCOL, "bad answer from %s: %s", u->hostport, m);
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
			return 1; /* let the following call report the error */
	}
}

int mkc_net_send_all(void *curl, int fd, const void *data, size_t n, int64_t deadline_ms, mkc_error *err)
{
	const char *p = data;
	while (n > 0) {
		size_t sent = 0;
		CURLcode rc = curl_easy_send(curl, p, n, &sent);
		if (rc == CURLE_OK) {
			p += sent;
			n -= sent;
			continue;
		}
		if (rc == CURLE_AGAIN) {
			if (!wait_fd(fd, POLLOUT, deadline_ms))
				return mkc_fail(err, MKC_ETIMEOUT, "sending to the server timed out");
			continue;
		}
		return mkc_fail(err, MKC_ECLOSED, "connection lost while sending: %s", curl_easy_strerror(rc));
	}
	return MKC_OK;
}

long mkc_net_recv(void *curl, int fd, void *buf, size_t n, int64_t deadline_ms, mkc_error *err)
{
	for (;;) {
		size_t got = 0;
		CURLcode rc = curl_easy_recv(curl, buf, n, &got);
		if (rc == CURLE_OK)
			return (long)got;
		if (rc != CURLE_AGAIN)
			return mkc_fail(err, MKC_ECLOSED, "connection lost while receiving: %s", curl_easy_strerror(rc));
		if (deadline_ms < 0)
			return MKC_NET_AGAIN;
		if (!wait_fd(fd, POLLIN, deadline_ms))
			return mkc_fail(err, MKC_ETIMEOUT, "the server did not answer in time");
	}
}
