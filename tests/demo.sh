#!/bin/bash
# tests/demo.sh BUILD_DIR - `make demo`: starts meshikd with the built-in
# generated model "demo-bar" (id mdemobar, a finger with two joints) on
# localhost (port 8080, or $MESHIK_PORT; 0 = any free port), prints the
# browser front-end's URL and shell lines that create a session, pose the
# finger and give the session's link for the browser, and stays in the
# foreground until Ctrl-C. tests/integration/test_demo.sh pastes the printed
# lines and checks their answers: keep the two in step.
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

  meshikd is running with the model "demo-bar" (id mdemobar): a finger, a tube
  of 40 segments x 12 vertices with two joints; its examples are straight,
  bent 90 degrees at both joints, and bent back 90 degrees at one joint (each).

  Browser front-end:  $U/
                      (opens a session on it: click the tip, drag the arrows)
  Metrics:            $U/metrics

  Pose it from a shell: create a session, pin the base (vertices 492, 0, 6)
  and the tip (493) where they are, then move the tip to where both joints
  bend by 60 degrees (each update starts from the last pose, as a drag
  does); the answer's "weights" mix the examples. Paste these lines:

    S=\$(curl -s -X POST $U/v1/sessions -d '{"model":"mdemobar"}'); echo "\$S" | head -c 150; echo
    ID=\$(echo "\$S" | sed 's/.*"id":"\\([^"]*\\)".*/\\1/'); TOK=\$(echo "\$S" | sed 's/.*"token":"\\([^"]*\\)".*/\\1/')
    B='{"vertex":492,"position":[0,0,0]},{"vertex":0,"position":[0,0.2,0]},{"vertex":6,"position":[0,-0.2,0]}'
    curl -s -X PUT $U/v1/sessions/\$ID/handles -H "Authorization: Bearer \$TOK" -d '{"seq":1,"handles":['"\$B"',{"vertex":493,"position":[4,0,0]}]}' | head -c 120; echo
    curl -s -X PUT $U/v1/sessions/\$ID/handles -H "Authorization: Bearer \$TOK" -d '{"seq":2,"handles":['"\$B"',{"vertex":493,"position":[1.39,2.42,0]}]}' | head -c 300; echo
    echo "the same session in the browser: $U/#session=\$ID&token=\$TOK"

  Ctrl-C stops the daemon.

MSG
wait $PID
