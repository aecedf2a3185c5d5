#!/bin/bash
# tests/demo.sh BUILD_DIR - `make demo`: starts meshikd with the built-in
# generated model "demo-bar" on localhost (port 8080, or $MESHIK_PORT),
# prints the browser front-end's URL and a curl line that creates a session
# and poses the bar, and stays in the foreground until Ctrl-C.
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
case "$B" in /*) ;; *) B=$ROOT/$B ;; esac
PORT=${MESHIK_PORT:-8080}
if [ ! -x "$B/meshikd" ]; then echo "demo: $B/meshikd is missing (run make)" >&2; exit 1; fi
TMP=$(mktemp -d)
"$B/meshikd" --demo --bind 127.0.0.1 --port "$PORT" --port-file "$TMP/port" &
PID=$!
stop() { kill -TERM $PID 2>/dev/null; wait $PID 2>/dev/null; rm -rf "$TMP"; }
trap 'stop; exit 0' INT TERM
trap 'stop' EXIT
for _ in $(seq 200); do [ -s "$TMP/port" ] && break; kill -0 $PID 2>/dev/null || break; sleep 0.05; done
if [ ! -s "$TMP/port" ]; then echo "demo: meshikd did not start (is port $PORT in use? set MESHIK_PORT)" >&2; exit 1; fi
P=$(cat "$TMP/port")
U=http://127.0.0.1:$P
cat <<MSG

  meshikd is running with the model "demo-bar" (a bar of 40 segments x 12
  vertices per ring; examples: straight and bent by 90 degrees).

  Browser front-end:  $U/
  Metrics:            $U/metrics

  Pose it from a shell (creates a session, holds one end, moves the other):

    S=\$(curl -s -X POST $U/v1/sessions -H 'Content-Type: application/json' -d '{"model":"m1"}'); \\
    ID=\$(echo "\$S" | sed 's/.*"id":"\\([^"]*\\)".*/\\1/'); TOK=\$(echo "\$S" | sed 's/.*"token":"\\([^"]*\\)".*/\\1/'); \\
    curl -s -X PUT $U/v1/sessions/\$ID/handles -H "Authorization: Bearer \$TOK" -H 'Content-Type: application/json' \\
      -d '{"seq":1,"handles":[{"vertex":0,"position":[0,0,0]},{"vertex":480,"position":[2.6,1.6,0]}]}' | head -c 300; echo

  Ctrl-C stops the daemon.

MSG
wait $PID
