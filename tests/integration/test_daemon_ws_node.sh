#!/bin/bash
# meshikd with Node's `ws` WebSocket client (tests/js/ws): one round trip on
# the demo model. Installs the locked npm package with `npm ci` when
# node_modules is missing; SKIPs only if node or npm is not installed, and
# FAILs when npm ci does not work.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
JS=$ROOT/tests/js/ws
if ! command -v node >/dev/null; then echo "SKIP ws_node_roundtrip: node is not installed"; exit 0; fi
if [ ! -x "$B/meshikd" ]; then echo "FAIL ws_node_roundtrip: $B/meshikd missing (build with make)"; exit 1; fi
if [ ! -d "$JS/node_modules/ws" ]; then
	if ! command -v npm >/dev/null; then echo "SKIP ws_node_roundtrip: npm is not installed"; exit 0; fi
	# npm is there (make deps installs it; CI reaches the npm registry): its failure is the test's
	NPMLOG=$(mktemp)
	if ! (cd "$JS" && timeout 120 npm ci --no-audit --no-fund >"$NPMLOG" 2>&1); then
		echo "FAIL ws_node_roundtrip: npm ci could not install ws: $(tail -c 300 "$NPMLOG" | tr '\n' ' ')"
		rm -f "$NPMLOG"; exit 1
	fi
	rm -f "$NPMLOG"
fi
TMP=$(mktemp -d)
"$B/meshikd" --demo --port 0 --port-file "$TMP/port" --quiet >"$TMP/log" 2>&1 &
PID=$!
trap 'kill $PID 2>/dev/null; wait $PID 2>/dev/null; rm -rf "$TMP"' EXIT
for _ in $(seq 100); do [ -s "$TMP/port" ] && break; sleep 0.05; done
if [ ! -s "$TMP/port" ]; then echo "FAIL ws_node_roundtrip: meshikd did not start: $(cat "$TMP/log")"; exit 1; fi
timeout 60 node "$JS/roundtrip.mjs" "$(cat "$TMP/port")"
