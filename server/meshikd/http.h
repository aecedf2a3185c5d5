/*
 * http.h - libmicrohttpd glue (http.c): security set-up, request bodies,
 * the security checks, dispatch through the route table, logs. Called by
 * main.c only.
 */
#ifndef MESHIKD_HTTP_H
#define MESHIKD_HTTP_H

#include "endpoints.h"

/*
 * Security set-up, before mkd_http_start: reads --api-key-file and the
 * --tls-cert/--tls-key PEM files, parses --cors-origin, builds the rate
 * limiter. On any problem logs a clear message and returns -1 (the daemon
 * must not start). mkd_http_security_free releases it (after stop).
 */
int mkd_http_security_init(mkd_daemon *d);
void mkd_http_security_free(mkd_daemon *d);
int mkd_http_start(mkd_daemon *d, int *bound_port);
void mkd_http_quiesce(mkd_daemon *d);
void mkd_http_stop(mkd_daemon *d);

#endif /* MESHIKD_HTTP_H */
