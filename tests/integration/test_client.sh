#!/bin/bash
# test_client.sh - the C client library, the meshik CLI and the engine-loop
# example against a real meshikd.
#
# Builds tests/client/test_client_lib.c against build/libmeshikclient.a
# (with the same sanitizers when the library was built with them)
# (every library call, errors included, streaming through a proxy that
# drops and refuses connections; see that file), starts meshikd --demo on an
# ephemeral loopback port, runs it, then drives build/meshik (upload,
# models, session, pose, stream, watch, and their errors: one stderr line,
# non-zero exit) and build/meshik-engine-loop (must stream end to end on the
# demo bar). Finally, with the daemon stopped, the CLI must report the
# refused connection. Every step runs under `timeout`; the daemon is killed
# on exit whatever happens.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
PY=/usr/bin/python3
CLI=$B/meshik
LOOP=$B/meshik-engine-loop
T=$(mktemp -d /tmp/meshik_test_client.XXXXXX)
DPID=
cleanup() {
	if [ -n "$DPID" ]; then
		kill "$DPID" 2>/dev/null
		for _ in $(seq 50); do kill -0 "$DPID" 2>/dev/null || break; sleep 0.1; done
		kill -9 "$DPID" 2>/dev/null
	fi
	rm -rf "$T"
}
trap cleanup EXIT
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1: $2"; }

for exe in "$B/meshikd" "$CLI" "$LOOP" "$B/libmeshikclient.a"; do
	if [ ! -e "$exe" ]; then
		fail "client binaries" "$exe is missing (build it with make)"
		exit 1
	fi
done

# ---- build the library test program ----
LIBS=$(pkg-config --libs libcjson nettle 2>/dev/null || echo -lcjson -lnettle)
SAN=
syms=$(nm "$B/libmeshikclient.a" 2>/dev/null)
grep -q __asan_ <<<"$syms" && SAN="$SAN -fsanitize=address"
grep -q __ubsan_ <<<"$syms" && SAN="$SAN -fsanitize=undefined"
grep -q __tsan_ <<<"$syms" && SAN="$SAN -fsanitize=thread"
if ${CC:-cc} $SAN -D_GNU_SOURCE -I"$ROOT/client/lib" -I"$ROOT/tests/unit" -O1 -g -std=c11 -Wall -Wextra -Werror -pthread \
	"$ROOT/tests/client/test_client_lib.c" -o "$T/test_client_lib" "$B/libmeshikclient.a" \
	$LIBS -ldraco -lstdc++ -lm 2>"$T/cc.err"; then
	pass "client lib test builds"
else
	fail "client lib test builds" "$(head -c 400 "$T/cc.err")"
	exit 1
fi

# ---- start the daemon ----
"$B/meshikd" --port 0 --port-file "$T/port" --demo --quiet >"$T/meshikd.log" 2>&1 &
DPID=$!
for _ in $(seq 100); do [ -s "$T/port" ] && break; sleep 0.1; done
if [ ! -s "$T/port" ]; then
	fail "meshikd starts" "no port file after 10 s: $(tail -c 300 "$T/meshikd.log")"
	exit 1
fi
PORT=$(cat "$T/port")
URL=http://127.0.0.1:$PORT

# ---- the library, call by call ----
mkdir -p "$T/lib"
timeout 120 "$T/test_client_lib" "$URL" "$T/lib"
rc=$?
[ $rc = 0 ] || [ $rc = 1 ] || fail "client lib test exits" "status $rc (124 = timed out after 120 s)"

# ---- the CLI ----
# cli_err NAME EXPECT CMD...: non-zero exit below 124, one stderr line
# "meshik: ..." mentioning EXPECT.
cli_err() {
	local name=$1 want=$2; shift 2
	timeout 30 "$CLI" "$@" >"$T/out" 2>"$T/err"
	local r=$?
	if [ $r != 0 ] && [ $r -lt 124 ] && [ "$(wc -l <"$T/err")" = 1 ] && grep -q '^meshik: ' "$T/err" &&
		grep -qi -- "$want" "$T/err"; then
		pass "$name"
	else
		fail "$name" "status $r, stderr: $(head -c 300 "$T/err")"
	fi
}

if timeout 30 "$CLI" --url "$URL" models >"$T/models" 2>"$T/err" && grep -q $'\tdemo-bar\t' "$T/models"; then
	pass "cli models lists demo-bar"
else
	fail "cli models lists demo-bar" "$(cat "$T/models" "$T/err" | head -c 300)"
fi
DEMO=$(awk -F'\t' '$2 == "demo-bar" { print $1; exit }' "$T/models")
NV=$(awk -F'\t' '$2 == "demo-bar" { print $3 + 0; exit }' "$T/models")

if [ -f "$T/lib/ref.obj" ] && [ -f "$T/lib/bent.obj" ]; then
	if timeout 30 "$CLI" --url "$URL" upload --name cli-bar --reference "$T/lib/ref.obj" \
		--example "$T/lib/ref.obj" "$T/lib/bent.obj" >"$T/up" 2>"$T/err" && [ "$(wc -l <"$T/up")" = 1 ] &&
		timeout 30 "$CLI" --url "$URL" models | grep -q "^$(cat "$T/up")"$'\tcli-bar\t'"$NV vertices"; then
		pass "cli upload prints the new model id"
	else
		fail "cli upload prints the new model id" "$(cat "$T/up" "$T/err" | head -c 300)"
	fi
	cli_err "cli upload bad obj: invalid_mesh" invalid_mesh --url "$URL" upload --name junk --reference "$T/lib/junk.obj"
	cli_err "cli upload mismatch" mismatch --url "$URL" upload --reference "$T/lib/ref.obj" --example "$T/lib/short.obj"
else
	fail "cli upload" "the library test wrote no OBJ files to upload"
fi
cli_err "cli upload missing file" "cannot open" --url "$URL" upload --reference "$T/none.obj"

if timeout 30 "$CLI" --url "$URL" session --model "$DEMO" --mode nonlinear >"$T/sess" 2>"$T/err" &&
	read -r SID TOK <"$T/sess" && [ -n "$SID" ] && [ -n "$TOK" ]; then
	pass "cli session prints id and token"
else
	fail "cli session prints id and token" "$(cat "$T/sess" "$T/err" | head -c 300)"
fi
cli_err "cli session unknown model" not_found --url "$URL" session --model no-such-model
cli_err "cli session bad mode" "mode" --url "$URL" session --model "$DEMO" --mode sideways

# pose: pin vertex 0 where it is, lift the last vertex; check the OBJ and
# that it is the session's pose as GET /v1/sessions/{id}/mesh reports it.
if [ -f "$T/lib/ref.obj" ] && [ -n "$SID" ]; then
	$PY - "$T/lib/ref.obj" "$T/h.json" <<'PYEOF'
import json, sys
v = [list(map(float, l.split()[1:4])) for l in open(sys.argv[1]) if l.startswith("v ")]
last = len(v) - 1
json.dump({"handles": [{"vertex": 0, "position": v[0]},
                       {"vertex": last, "position": [v[last][0], v[last][1] + 0.5, v[last][2]]}]},
          open(sys.argv[2], "w"))
PYEOF
	if timeout 30 "$CLI" --url "$URL" pose --session "$SID" --token "$TOK" --handles "$T/h.json" --out "$T/pose.obj" \
		>"$T/pose.out" 2>"$T/err" && grep -q '^pose [0-9]* iterations' "$T/pose.out"; then
		pass "cli pose"
	else
		fail "cli pose" "$(cat "$T/pose.out" "$T/err" | head -c 300)"
	fi
	if $PY - "$T/pose.obj" "$T/h.json" "$T/lib/ref.obj" "$PORT" "$SID" "$TOK" <<'PYEOF'; then
import json, sys, urllib.request
obj, hj, ref, port, sid, tok = sys.argv[1:]
v = [list(map(float, l.split()[1:4])) for l in open(obj) if l.startswith("v ")]
f = [l for l in open(obj) if l.startswith("f ")]
rv = [l for l in open(ref) if l.startswith("v ")]
rf = [l for l in open(ref) if l.startswith("f ")]
assert len(v) == len(rv) and len(f) == len(rf), "pose OBJ has %d v / %d f, reference %d / %d" % (len(v), len(f), len(rv), len(rf))
assert f == rf, "pose OBJ faces differ from the reference's"
for h in json.load(open(hj))["handles"]:
    p = v[h["vertex"]]
    d = max(abs(a - b) for a, b in zip(p, h["position"]))
    assert d <= 1e-5 * (1 + max(map(abs, h["position"]))), "handle %d off by %g" % (h["vertex"], d)
req = urllib.request.Request("http://127.0.0.1:%s/v1/sessions/%s/mesh" % (port, sid),
                             headers={"Authorization": "Bearer " + tok, "Accept": "application/json"})
m = json.load(urllib.request.urlopen(req, timeout=10))["positions"]
# both are the same float32 pose, printed with 9 significant digits
d = max(abs(m[3 * i + k] - v[i][k]) for i in range(len(v)) for k in range(3))
assert d <= 1e-6 * (1 + max(abs(x) for x in m)), "pose OBJ differs from GET mesh by %g" % d
PYEOF
		pass "cli pose OBJ holds the handles and equals GET mesh"
	else
		fail "cli pose OBJ holds the handles and equals GET mesh" "see above"
	fi
	cli_err "cli pose wrong token" unauthorized --url "$URL" pose --session "$SID" --token wrong --handles "$T/h.json"
	cli_err "cli pose unknown session" not_found --url "$URL" pose --session s999999 --token "$TOK" --handles "$T/h.json"
	echo '{"handles":[{"vertex":99999999,"position":[0,0,0]}]}' >"$T/bad.json"
	cli_err "cli pose bad handles" invalid_handles --url "$URL" pose --session "$SID" --token "$TOK" --handles "$T/bad.json"
	echo '{"handles": 3}' >"$T/notlist.json"
	cli_err "cli pose malformed handles file" "handles" --url "$URL" pose --session "$SID" --token "$TOK" --handles "$T/notlist.json"

	# stream a handle along a path while watch prints the solved events
	timeout 30 "$CLI" --url "$URL" watch --session "$SID" --token "$TOK" --count 3 >"$T/watch" 2>"$T/watch.err" &
	WPID=$!
	for _ in $(seq 50); do grep -q watching "$T/watch.err" 2>/dev/null && break; sleep 0.1; done
	LASTV=$((NV - 1))
	if timeout 30 "$CLI" --url "$URL" stream --session "$SID" --token "$TOK" --vertex "$LASTV" \
		--from 0,0,0 --to 0,1,0 --frames 30 --hz 60 >"$T/stream" 2>"$T/err" &&
		grep -q '^sent 30 updates, received [0-9]* frames, last seq 30 answered' "$T/stream" &&
		grep -q "^vertex $LASTV at 0 1 0\$" "$T/stream"; then
		pass "cli stream moves a handle along a path"
	else
		fail "cli stream moves a handle along a path" "$(cat "$T/stream" "$T/err" | head -c 400)"
	fi
	wait $WPID
	wr=$?
	if [ $wr = 0 ] && [ "$(grep -c '"type":"solved"' "$T/watch")" = 3 ]; then
		pass "cli watch prints solved events"
	else
		fail "cli watch prints solved events" "status $wr: $(head -c 300 "$T/watch" "$T/watch.err")"
	fi
	cli_err "cli stream wrong token" unauthorized --url "$URL" stream --session "$SID" --token wrong --vertex 0 \
		--from 0,0,0 --to 1,0,0 --frames 2
	cli_err "cli stream bad vector" "x,y,z" --url "$URL" stream --session "$SID" --token "$TOK" --vertex 0 \
		--from 0,0 --to 1,0,0
	cli_err "cli watch unknown session" not_found --url "$URL" watch --session s999999 --token "$TOK" --count 1
fi
timeout 10 "$CLI" --url "$URL" frobnicate >/dev/null 2>&1
r=$?
if [ $r = 2 ]; then pass "cli unknown command is a usage error"; else fail "cli unknown command is a usage error" "status $r"; fi
cli_err "cli bad url" "https" --url https://127.0.0.1:1 models

# ---- the engine loop on the demo bar ----
# It must run end to end: updates go out at its loop rate and solved frames
# come back, matched by seq. How fast is a benchmark question (the machine
# is shared and noisy), answered by tests/bench/bench_engine_loop.sh in
# make bench, not asserted here.
if timeout 30 "$LOOP" --url "$URL" --model demo-bar --seconds 3 --hz 60 >"$T/loop" 2>"$T/err"; then
	line=$(grep '^engine-loop: ' "$T/loop")
	uhz=$(sed -n 's/.*updates_hz=\([0-9.]*\).*/\1/p' <<<"$line")
	fhz=$(sed -n 's/.*frames_hz=\([0-9.]*\).*/\1/p' <<<"$line")
	sed 's/^/# /' "$T/loop"
	if [ -n "$fhz" ] && [ -n "$uhz" ] && awk "BEGIN { exit !($uhz > 0 && $fhz > 0) }"; then
		pass "engine loop streams updates and receives solved frames"
	else
		fail "engine loop streams updates and receives solved frames" "summary: ${line:-none}"
	fi
else
	fail "engine loop streams updates and receives solved frames" "exit: $(head -c 200 "$T/err")"
fi

# ---- server down ----
kill "$DPID"
wait "$DPID" 2>/dev/null
DPID=
cli_err "cli server down: connection refused" refused --url "$URL" models
cli_err "cli server down: session" refused --url "$URL" session --model "$DEMO"
exit 0
