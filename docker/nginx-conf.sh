#!/bin/sh
# docker/nginx-conf.sh - renders docker/nginx.conf.template to stdout.
#
#   nginx-conf.sh [--template FILE] [--listen ADDR] [--prefix DIR]
#                 [--max-body-mb N] [--workers N|auto] [--user NAME]
#                 [--access-log PATH|off] [--error-log PATH]
#                 [--tls-listen ADDR --tls-cert PEM --tls-key PEM]
#                 REPLICA...            (host:port of each meshikd)
#
# The one renderer of the one template: the compose file's nginx entrypoint
# and the scale-out test / benchmark (tests/integration/daemon_util/
# cluster.py) both call it, so they run the same configuration. POSIX sh
# and awk only (both in every Debian image).
#   --listen      what nginx listens on (8080; the test gives 127.0.0.1:PORT)
#   --prefix      directory for the pid file and the temp paths (/run/nginx-meshik)
#   --max-body-mb client_max_body_size; give the replicas' --max-body-mb (64)
#   --workers     worker_processes (auto)
#   --user        worker user, when nginx starts as root (none: nginx's default)
#   --access-log  a path, "off", or "/dev/stdout" (the default, with the meshik format)
#   --error-log   a path or /dev/stderr (the default)
#   --tls-listen  also listen here with TLS (https:// and wss://), with the
#                 certificate chain --tls-cert and its key --tls-key; the
#                 replicas stay plain HTTP behind (README "TLS": meshikd's
#                 own --tls-cert is slow for WebSockets)
set -eu
here=$(cd "$(dirname "$0")" && pwd)
template=$here/nginx.conf.template
listen=8080 prefix=/run/nginx-meshik max_body=64 workers=auto user="" access=/dev/stdout errlog=/dev/stderr
tls_listen="" tls_cert="" tls_key=""
while [ $# -gt 0 ]; do
	case "$1" in
	--template) template=$2; shift 2 ;;
	--listen) listen=$2; shift 2 ;;
	--prefix) prefix=$2; shift 2 ;;
	--max-body-mb) max_body=$2; shift 2 ;;
	--workers) workers=$2; shift 2 ;;
	--user) user=$2; shift 2 ;;
	--access-log) access=$2; shift 2 ;;
	--error-log) errlog=$2; shift 2 ;;
	--tls-listen) tls_listen=$2; shift 2 ;;
	--tls-cert) tls_cert=$2; shift 2 ;;
	--tls-key) tls_key=$2; shift 2 ;;
	--) shift; break ;;
	-*) echo "nginx-conf.sh: unknown option $1" >&2; exit 2 ;;
	*) break ;;
	esac
done
[ $# -gt 0 ] || { echo "nginx-conf.sh: no replicas (give host:port ...)" >&2; exit 2; }
case "$max_body" in ''|*[!0-9]*) echo "nginx-conf.sh: --max-body-mb must be a number" >&2; exit 2 ;; esac

if [ -n "$tls_listen$tls_cert$tls_key" ] && { [ -z "$tls_listen" ] || [ -z "$tls_cert" ] || [ -z "$tls_key" ]; }; then
	echo "nginx-conf.sh: --tls-listen, --tls-cert and --tls-key go together" >&2; exit 2
fi
if [ -n "$tls_listen" ]; then
	tls_lines="listen $tls_listen ssl; ssl_certificate $tls_cert; ssl_certificate_key $tls_key;"
else
	tls_lines="# no TLS listener (nginx-conf.sh --tls-listen)"
fi

servers=""
for r in "$@"; do
	# max_fails=1: one refused connection takes a dead replica out of the
	# ring for fail_timeout; its sessions go to the next replica meanwhile.
	servers="$servers        server $r max_fails=1 fail_timeout=10s;
"
done
if [ "$access" = off ]; then access_line=off; else access_line="$access meshik"; fi
if [ -n "$user" ]; then user_line="user $user;"; else user_line=""; fi

M_LISTEN=$listen M_PREFIX=$prefix M_MAX_BODY=$max_body M_WORKERS=$workers M_USER=$user_line \
M_ACCESS=$access_line M_ERROR=$errlog M_SERVERS=$servers M_TLS=$tls_lines \
awk '
function put(s, name, val) { gsub("@" name "@", val, s); return s }
{
	line = $0
	if (line == "@SERVERS@") { printf "%s", ENVIRON["M_SERVERS"]; next }
	line = put(line, "LISTEN", ENVIRON["M_LISTEN"])
	line = put(line, "PREFIX", ENVIRON["M_PREFIX"])
	line = put(line, "MAX_BODY_MB", ENVIRON["M_MAX_BODY"])
	line = put(line, "WORKERS", ENVIRON["M_WORKERS"])
	line = put(line, "USER", ENVIRON["M_USER"])
	line = put(line, "ACCESS_LOG", ENVIRON["M_ACCESS"])
	line = put(line, "ERROR_LOG", ENVIRON["M_ERROR"])
	line = put(line, "TLS", ENVIRON["M_TLS"])
	if (line ~ /@[A-Z_]+@/) { print "nginx-conf.sh: unfilled placeholder: " line > "/dev/stderr"; exit 3 }
	print line
}' "$template"
