#!/bin/bash
# meshikd with Node's `ws` WebSocket client (tests/js/ws): one round trip on
# the demo model. Installs the locked npm package with `npm ci` when
# node_modules is missing; SKIPs only if node or npm cannot provide it.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
JS=$ROOT/tests/js/ws
if ! command -v node >/dev/null; then echo "SKIP ws_node_roundtrip: node is not installed"; exit 0; fi
if [ ! -x "$B/meshikd" ]; then echo "SKIP ws_node_roundtrip: $B/meshikd missing"; exit 0; fi
if [ ! -d "$JS/node_modules/ws" ]; then
	if ! (cd "$JS" && timeout 120 npm ci --no-audit --no-fund >/dev/null 2>&1); then
		echo "SKIP ws_node_roundtrip: npm ci could not install ws (offline?)"; exit 0
	fi
fi
TMP=$(mktemp -d)
"$B/meshikd" --demo --port 0 --port-file "$TMP/port" --quiet >"$TMP/log" 2>&1 &
PID=$!
trap 'kill $PID 2>/dev/null; wait $PID 2>/dev/null; rm -rf "$TMP"' EXIT
for _ in $(seq 100); do [ -s "$TMP/port" ] && break; sleep 0.05; done
if [ ! -s "$TMP/port" ]; then echo "FAIL ws_node_roundtrip: meshikd did not start: $(cat "$TMP/log")"; exit 1; fi
timeout 60 node "$JS/roundtrip.mjs" "$(cat "$TMP/port")"
