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
# demo bar). Roles: the three tokens `session` prints; a viewer token is
# refused for handles (exit 3, forbidden; the session's handles unchanged)
# and for stream updates but watches (its welcome says viewer and names the
# replica), an editor token poses but cannot delete the session, the owner
# deletes it. The API key: against a second daemon with --api-key-file,
# upload and delete-model need it (exit 4 without it or with a wrong one;
# --api-key or MESHIK_API_KEY), reads and sessions do not. Finally, with the
# daemon stopped, the CLI must report the refused connection. Every step
# runs under `timeout`; the daemons are killed on exit whatever happens.
#
# Then all of it runs a second time over TLS (MESHIK_CLIENT_TLS=1, test
# names prefixed "tls: "): the test makes a CA and a certificate for
# 127.0.0.1 with openssl, both daemons run with --tls-cert/--tls-key, every
# URL is https:// (streams: wss://), the CLI, the engine loop and the
# library trust that CA (--ca-file, MESHIK_TEST_CA_FILE) and the Python
# checks too. Over TLS only: a certificate from another CA, a wrong host
# name and the system store (which has not this CA) are refused with one
# line and exit 1 (the library: MKC_ETLS, by requests and by streams);
# --insecure accepts them; requests and streams go through an https_proxy
# (a CONNECT proxy here that records what it tunnels).
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
PY=/usr/bin/python3
CLI=$B/meshik
LOOP=$B/meshik-engine-loop
TLS=${MESHIK_CLIENT_TLS:-0}
T=$(mktemp -d /tmp/meshik_test_client.XXXXXX)
DPID=
KPID=
stop_pid() {
	[ -n "$1" ] || return 0
	kill "$1" 2>/dev/null
	for _ in $(seq 50); do kill -0 "$1" 2>/dev/null || break; sleep 0.1; done
	kill -9 "$1" 2>/dev/null
}
cleanup() {
	stop_pid "$DPID"
	stop_pid "$KPID"
	rm -rf "$T"
}
trap cleanup EXIT
if [ "$TLS" = 1 ]; then
	pass() { echo "PASS tls: $1"; }
	fail() { echo "FAIL tls: $1: $2"; }
else
	pass() { echo "PASS $1"; }
	fail() { echo "FAIL $1: $2"; }
fi

for exe in "$B/meshikd" "$CLI" "$LOOP" "$B/libmeshikclient.a"; do
	if [ ! -e "$exe" ]; then
		fail "client binaries" "$exe is missing (build it with make)"
		exit 1
	fi
done

# ---- build the library test program ----
LIBS="$(pkg-config --libs libcurl 2>/dev/null || echo -lcurl) $(pkg-config --libs libcjson nettle 2>/dev/null || echo -lcjson -lnettle)"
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

# ---- TLS: a CA and a certificate for 127.0.0.1, another CA ----
TLSARGS=()
SCHEME=http
REAL_CLI=$CLI
REAL_LOOP=$LOOP
if [ "$TLS" = 1 ]; then
	mkcert() { # NAME CN [SAN] [SIGNING-CA]: NAME.pem and NAME.key in $T
		local name=$1 cn=$2 san=$3 ca=$4
		if [ -z "$ca" ]; then
			openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj "/CN=$cn" \
				-addext basicConstraints=critical,CA:TRUE -addext keyUsage=critical,keyCertSign,cRLSign \
				-keyout "$T/$name.key" -out "$T/$name.pem"
		else
			openssl req -newkey rsa:2048 -nodes -subj "/CN=$cn" -keyout "$T/$name.key" -out "$T/$name.csr" &&
				printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n' "$san" >"$T/$name.ext" &&
				openssl x509 -req -in "$T/$name.csr" -CA "$T/$ca.pem" -CAkey "$T/$ca.key" -CAcreateserial \
					-days 2 -extfile "$T/$name.ext" -out "$T/$name.pem"
		fi
	}
	if mkcert ca "meshik test CA" >"$T/openssl.log" 2>&1 && mkcert other-ca "another CA" >>"$T/openssl.log" 2>&1 &&
		mkcert server 127.0.0.1 IP:127.0.0.1 ca >>"$T/openssl.log" 2>&1; then
		pass "test CA and server certificate made (openssl)"
	else
		fail "test CA and server certificate made (openssl)" "$(tail -c 400 "$T/openssl.log")"
		exit 1
	fi
	TLSARGS=(--tls-cert "$T/server.pem" --tls-key "$T/server.key")
	SCHEME=https
	export MESHIK_TEST_CA_FILE=$T/ca.pem # the library test and the Python checks
	export MESHIK_TEST_OTHER_CA_FILE=$T/other-ca.pem # the library test: refused, then insecure
	# The CLI and the engine loop as every command below calls them: trusting the test CA.
	printf '#!/bin/sh\nexec "%s" --ca-file "%s" "$@"\n' "$REAL_CLI" "$T/ca.pem" >"$T/meshik"
	printf '#!/bin/sh\nexec "%s" --ca-file "%s" "$@"\n' "$REAL_LOOP" "$T/ca.pem" >"$T/meshik-engine-loop"
	chmod +x "$T/meshik" "$T/meshik-engine-loop"
	CLI=$T/meshik
	LOOP=$T/meshik-engine-loop
fi

# ---- start the daemon ----
REPLICA=client-test-replica
"$B/meshikd" --port 0 --port-file "$T/port" --demo --quiet --replica "$REPLICA" "${TLSARGS[@]}" >"$T/meshikd.log" 2>&1 &
DPID=$!
for _ in $(seq 100); do [ -s "$T/port" ] && break; sleep 0.1; done
if [ ! -s "$T/port" ]; then
	fail "meshikd starts" "no port file after 10 s: $(tail -c 300 "$T/meshikd.log")"
	exit 1
fi
PORT=$(cat "$T/port")
URL=$SCHEME://127.0.0.1:$PORT
export MESHIK_TEST_URL=$URL
if [ "$TLS" = 1 ]; then
	if grep -q "warning: WebSockets over meshikd's own TLS (--tls-cert) are slow" "$T/meshikd.log"; then
		pass "meshikd --tls-cert warns at start-up that its WSS is slow (use nginx)"
	else
		fail "meshikd --tls-cert warns at start-up that its WSS is slow (use nginx)" "$(head -c 400 "$T/meshikd.log")"
	fi
elif grep -q "warning: WebSockets over" "$T/meshikd.log"; then
	fail "meshikd without TLS does not warn about TLS" "$(head -c 400 "$T/meshikd.log")"
fi

# ---- the library, call by call ----
mkdir -p "$T/lib"
if [ "$TLS" = 1 ]; then
	timeout 120 "$T/test_client_lib" "$URL" "$T/lib" | sed -u 's/^\(PASS\|FAIL\|SKIP\) /\1 tls: /'
	rc=${PIPESTATUS[0]}
else
	timeout 120 "$T/test_client_lib" "$URL" "$T/lib"
	rc=$?
fi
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
# The role lines: owner (the first line's token), editor, viewer; three
# different tokens, as the server hands them out (32 hex digits each).
OWNER=$(awk '$1 == "owner" { print $2 }' "$T/sess")
EDITOR=$(awk '$1 == "editor" { print $2 }' "$T/sess")
VIEWER=$(awk '$1 == "viewer" { print $2 }' "$T/sess")
if [ "$(wc -l <"$T/sess")" = 4 ] && [ "$OWNER" = "$TOK" ] && [ -n "$EDITOR" ] && [ -n "$VIEWER" ] &&
	[ "$EDITOR" != "$OWNER" ] && [ "$VIEWER" != "$OWNER" ] && [ "$VIEWER" != "$EDITOR" ] &&
	[[ $SID =~ ^s[0-9a-f]{16}$ ]] && [[ $OWNER$EDITOR$VIEWER =~ ^[0-9a-f]{96}$ ]]; then
	pass "cli session prints the owner, editor and viewer tokens"
else
	fail "cli session prints the owner, editor and viewer tokens" "$(head -c 400 "$T/sess")"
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
import json, os, ssl, sys, urllib.request
obj, hj, ref, port, sid, tok = sys.argv[1:]
ca = os.environ.get("MESHIK_TEST_CA_FILE")
ctx = ssl.create_default_context(cafile=ca) if ca else None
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
req = urllib.request.Request("%s/v1/sessions/%s/mesh" % (os.environ["MESHIK_TEST_URL"], sid),
                             headers={"Authorization": "Bearer " + tok, "Accept": "application/json"})
m = json.load(urllib.request.urlopen(req, timeout=10, context=ctx))["positions"]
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

	# stream a handle along a path while watch prints the solved events.
	# The streamed updates may coalesce into one solve (latest wins), so two
	# synchronous poses follow: three solved events are owed to the watch.
	# Its 120 s and the 60 s wait for its welcome are hang guards (meshikd's
	# own WSS under the sanitizers and load is slow), not time goals.
	timeout 120 "$CLI" --url "$URL" watch --session "$SID" --token "$TOK" --count 3 >"$T/watch" 2>"$T/watch.err" &
	WPID=$!
	for _ in $(seq 600); do grep -q watching "$T/watch.err" 2>/dev/null && break; sleep 0.1; done
	LASTV=$((NV - 1))
	if timeout 30 "$CLI" --url "$URL" stream --session "$SID" --token "$TOK" --vertex "$LASTV" \
		--from 0,0,0 --to 0,1,0 --frames 30 --hz 60 >"$T/stream" 2>"$T/err" &&
		grep -q '^sent 30 updates, received [0-9]* frames, last seq 30 answered' "$T/stream" &&
		grep -q "^vertex $LASTV at 0 1 0\$" "$T/stream"; then
		pass "cli stream moves a handle along a path"
	else
		fail "cli stream moves a handle along a path" "$(cat "$T/stream" "$T/err" | head -c 400)"
	fi
	for k in 1 2; do
		$PY -c 'import json, sys
h = json.load(open(sys.argv[1]))
for x in h["handles"]:
    x["position"][1] += 0.01 * int(sys.argv[3])
json.dump(h, open(sys.argv[2], "w"))' "$T/h.json" "$T/h$k.json" "$k"
		timeout 60 "$CLI" --url "$URL" pose --session "$SID" --token "$TOK" --handles "$T/h$k.json" >/dev/null 2>>"$T/watch.err"
	done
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
cli_err "cli bad url" "https" --url ftp://127.0.0.1:1 models

# ---- roles: viewer, editor, owner ----
# cli_status NAME STATUS WANT CMD...: exit status exactly STATUS, and (when
# STATUS is not 0) one stderr line "meshik: ..." mentioning WANT.
cli_status() {
	local name=$1 st=$2 want=$3; shift 3
	timeout 30 "$CLI" "$@" >"$T/out" 2>"$T/err"
	local r=$?
	if [ $r = "$st" ] && { [ "$st" = 0 ] || { [ "$(wc -l <"$T/err")" = 1 ] && grep -q '^meshik: ' "$T/err" &&
		grep -qi -- "$want" "$T/err"; }; }; then
		pass "$name"
	else
		fail "$name" "status $r (want $st), stderr: $(head -c 300 "$T/err")"
	fi
}
# handles_json SID TOKEN: the session's handles as the server holds them
# (canonical JSON), or "ERROR <status>".
handles_json() {
	$PY - "$PORT" "$1" "$2" <<'PYEOF'
import json, os, ssl, sys, urllib.request, urllib.error
port, sid, tok = sys.argv[1:]
ca = os.environ.get("MESHIK_TEST_CA_FILE")
ctx = ssl.create_default_context(cafile=ca) if ca else None
req = urllib.request.Request("%s/v1/sessions/%s" % (os.environ["MESHIK_TEST_URL"], sid), headers={"Authorization": "Bearer " + tok})
try:
    j = json.load(urllib.request.urlopen(req, timeout=10, context=ctx))
    print(json.dumps({"role": j.get("role"), "handles": j["handles"], "pose": j["pose"]}, sort_keys=True))
except urllib.error.HTTPError as e:
    print("ERROR %d" % e.code)
PYEOF
}
if [ -f "$T/lib/ref.obj" ] && timeout 30 "$CLI" --url "$URL" session --model "$DEMO" >"$T/sess2" 2>"$T/err"; then
	read -r RS ROWN <"$T/sess2"
	REDIT=$(awk '$1 == "editor" { print $2 }' "$T/sess2")
	RVIEW=$(awk '$1 == "viewer" { print $2 }' "$T/sess2")
	# Viewer: GET works and says "viewer"; PUT handles is refused (exit 3,
	# forbidden) and leaves the session as it was.
	before=$(handles_json "$RS" "$RVIEW")
	cli_status "cli viewer pose refused: exit 3, forbidden" 3 forbidden \
		--url "$URL" pose --session "$RS" --token "$RVIEW" --handles "$T/h.json"
	after=$(handles_json "$RS" "$RVIEW")
	if [[ $before == *'"role": "viewer"'* ]] && [[ $before == *'"handles": []'* ]] && [ "$before" = "$after" ]; then
		pass "cli viewer refusal leaves the session unchanged"
	else
		fail "cli viewer refusal leaves the session unchanged" "before $before, after $after"
	fi
	# The viewer watches: its welcome says viewer and names the replica; it
	# sees the editor's pose. The editor token poses.
	# (120 s and 60 s: hang guards, as for the watch above)
	timeout 120 "$CLI" --url "$URL" watch --session "$RS" --token "$RVIEW" --count 1 >"$T/vwatch" 2>"$T/vwatch.err" &
	VPID=$!
	for _ in $(seq 600); do grep -q watching "$T/vwatch.err" 2>/dev/null && break; sleep 0.1; done
	if grep -q "^meshik: watching session $RS as viewer on replica $REPLICA\$" "$T/vwatch.err"; then
		pass "cli watch: the welcome's role (viewer) and replica"
	else
		fail "cli watch: the welcome's role (viewer) and replica" "$(head -c 300 "$T/vwatch.err")"
	fi
	cli_status "cli editor pose allowed" 0 "" --url "$URL" pose --session "$RS" --token "$REDIT" --handles "$T/h.json"
	wait $VPID
	vr=$?
	posed=$(handles_json "$RS" "$REDIT")
	if [ $vr = 0 ] && [ "$(grep -c '"type":"solved"' "$T/vwatch")" = 1 ] &&
		$PY - "$posed" "$T/h.json" <<'PYEOF'; then
import json, sys
got = json.loads(sys.argv[1]); want = json.load(open(sys.argv[2]))["handles"]
assert got["role"] == "editor" and got["pose"] >= 1, got
# The CLI sends float32 values ("%.9g"): the server holds those.
h = {x["vertex"]: x["position"] for x in got["handles"]}
assert sorted(h) == sorted(x["vertex"] for x in want), (h, want)
for x in want:
    d = max(abs(a - b) for a, b in zip(h[x["vertex"]], x["position"]))
    assert d <= 6e-8 * (1 + max(map(abs, x["position"]))), (x, h[x["vertex"]], d)
PYEOF
		pass "cli editor's pose reaches the server and the viewer's watch"
	else
		fail "cli editor's pose reaches the server and the viewer's watch" "watch status $vr, $(head -c 200 "$T/vwatch"); server: $posed"
	fi
	cli_status "cli viewer stream update refused: exit 3" 3 forbidden \
		--url "$URL" stream --session "$RS" --token "$RVIEW" --vertex 0 --from 0,0,0 --to 0,1,0 --frames 2
	[ "$(handles_json "$RS" "$RVIEW")" = "${posed/\"role\": \"editor\"/\"role\": \"viewer\"}" ] &&
		pass "cli viewer stream leaves the session unchanged" ||
		fail "cli viewer stream leaves the session unchanged" "now $(handles_json "$RS" "$RVIEW"), was $posed"
	cli_status "cli editor cannot delete the session: exit 3" 3 forbidden \
		--url "$URL" delete-session --session "$RS" --token "$REDIT"
	cli_status "cli viewer cannot delete the session: exit 3" 3 forbidden \
		--url "$URL" delete-session --session "$RS" --token "$RVIEW"
	cli_status "cli wrong token cannot delete the session: exit 4" 4 unauthorized \
		--url "$URL" delete-session --session "$RS" --token 0123456789abcdef0123456789abcdef
	still=$(handles_json "$RS" "$ROWN")
	[[ $still == *'"role": "owner"'* ]] && pass "cli session survives the refused deletes" ||
		fail "cli session survives the refused deletes" "$still"
	cli_status "cli owner deletes the session" 0 "" --url "$URL" delete-session --session "$RS" --token "$ROWN"
	gone=$(handles_json "$RS" "$ROWN")
	[ "$gone" = "ERROR 404" ] && pass "cli deleted session is gone (404)" || fail "cli deleted session is gone (404)" "$gone"
else
	fail "cli roles" "no reference OBJ from the library test, or no session: $(head -c 300 "$T/err")"
fi

# ---- the API key (a second daemon with --api-key-file) ----
KEY=k-$(od -An -N12 -tx1 /dev/urandom | tr -d ' \n')
printf '%s\n' "$KEY" >"$T/api.key"
"$B/meshikd" --port 0 --port-file "$T/kport" --demo --quiet --api-key-file "$T/api.key" "${TLSARGS[@]}" \
	>"$T/kmeshikd.log" 2>&1 &
KPID=$!
for _ in $(seq 100); do [ -s "$T/kport" ] && break; sleep 0.1; done
if [ ! -s "$T/kport" ]; then
	fail "meshikd --api-key-file starts" "no port file after 10 s: $(tail -c 300 "$T/kmeshikd.log")"
elif [ ! -f "$T/lib/ref.obj" ]; then
	fail "cli api key" "the library test wrote no OBJ files to upload"
else
	KURL=$SCHEME://127.0.0.1:$(cat "$T/kport")
	cli_status "cli upload without the API key: exit 4" 4 unauthorized \
		--url "$KURL" upload --name keyed --reference "$T/lib/ref.obj"
	cli_status "cli upload with a wrong API key: exit 4" 4 unauthorized \
		--url "$KURL" --api-key "not-$KEY" upload --name keyed --reference "$T/lib/ref.obj"
	if MESHIK_API_KEY=$KEY timeout 30 "$CLI" --url "$KURL" upload --name keyed --reference "$T/lib/ref.obj" \
		>"$T/kup" 2>"$T/err" && KM=$(cat "$T/kup") && [[ $KM =~ ^m[0-9a-f]{16}$ ]]; then
		pass "cli upload with MESHIK_API_KEY"
	else
		fail "cli upload with MESHIK_API_KEY" "$(cat "$T/kup" "$T/err" | head -c 300)"
		KM=
	fi
	# --api-key wins over the environment.
	MESHIK_API_KEY=$KEY cli_status "cli --api-key overrides MESHIK_API_KEY" 4 unauthorized \
		--url "$KURL" --api-key "not-$KEY" delete-model --model "${KM:-mdemobar}"
	if [ -n "$KM" ] && timeout 30 "$CLI" --url "$KURL" models >"$T/kmodels" 2>"$T/err" &&
		grep -q "^$KM"$'\tkeyed\t' "$T/kmodels"; then
		pass "cli models (a read) needs no API key"
	else
		fail "cli models (a read) needs no API key" "$(cat "$T/kmodels" "$T/err" | head -c 300)"
	fi
	if timeout 30 "$CLI" --url "$KURL" session --model "${KM:-mdemobar}" >"$T/ksess" 2>"$T/err" &&
		[ "$(wc -l <"$T/ksess")" = 4 ]; then
		pass "cli session needs no API key"
	else
		fail "cli session needs no API key" "$(cat "$T/ksess" "$T/err" | head -c 300)"
	fi
	cli_status "cli delete-model without the API key: exit 4" 4 unauthorized \
		--url "$KURL" delete-model --model "${KM:-mdemobar}"
	cli_status "cli delete-model with --api-key" 0 "" --url "$KURL" --api-key "$KEY" delete-model --model "${KM:-none}"
	if timeout 30 "$CLI" --url "$KURL" models >"$T/kmodels" 2>"$T/err" && ! grep -q $'\tkeyed\t' "$T/kmodels" &&
		grep -q $'\tdemo-bar\t' "$T/kmodels"; then
		pass "cli deleted model is gone, the others stay"
	else
		fail "cli deleted model is gone, the others stay" "$(cat "$T/kmodels" "$T/err" | head -c 300)"
	fi
	cli_status "cli malformed API key refused before sending" 1 "API key" \
		--url "$KURL" --api-key "two words" models
fi
stop_pid "$KPID"
KPID=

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
	if grep -q "^session s[0-9a-f]\{16\} as owner, served by replica $REPLICA\$" "$T/loop"; then
		pass "engine loop: the welcome's role (owner) and replica"
	else
		fail "engine loop: the welcome's role (owner) and replica" "$(grep '^session' "$T/loop")"
	fi
else
	fail "engine loop streams updates and receives solved frames" "exit: $(head -c 200 "$T/err")"
fi

# ---- TLS only: refused certificates, --insecure, https_proxy ----
if [ "$TLS" = 1 ]; then
	# the real CLI (not the wrapper that trusts the test CA)
	cli_tls_refused() { # NAME ARGS...: exit 1, one line naming the certificate problem
		local name=$1; shift
		timeout 30 "$REAL_CLI" "$@" models >"$T/out" 2>"$T/err"
		local r=$?
		if [ $r = 1 ] && [ "$(wc -l <"$T/err")" = 1 ] && grep -q '^meshik: TLS: .*certificate.*(tls)$' "$T/err"; then
			pass "$name"
		else
			fail "$name" "status $r, stderr: $(head -c 300 "$T/err")"
		fi
	}
	cli_tls_refused "cli refuses a certificate from another CA: exit 1, one line" --url "$URL" --ca-file "$T/other-ca.pem"
	cli_tls_refused "cli refuses a wrong host name: exit 1, one line" --url "https://localhost:$PORT" --ca-file "$T/ca.pem"
	cli_tls_refused "cli refuses a CA the system store lacks: exit 1, one line" --url "$URL"
	sed 's/^/# /' "$T/err"
	for args in "--url $URL --ca-file $T/other-ca.pem --insecure" "--url https://localhost:$PORT --insecure"; do
		# shellcheck disable=SC2086
		if timeout 30 "$REAL_CLI" $args models >"$T/out" 2>"$T/err" && grep -q $'\tdemo-bar\t' "$T/out"; then
			pass "cli --insecure accepts ($args)"
		else
			fail "cli --insecure accepts ($args)" "$(head -c 300 "$T/err")"
		fi
	done
	if timeout 30 "$REAL_LOOP" --url "$URL" --ca-file "$T/other-ca.pem" --seconds 1 >"$T/out" 2>"$T/err"; then
		fail "engine loop refuses a certificate from another CA" "it ran"
	elif grep -qi "certificate" "$T/err"; then
		pass "engine loop refuses a certificate from another CA"
	else
		fail "engine loop refuses a certificate from another CA" "$(head -c 300 "$T/err")"
	fi
	# https_proxy: a CONNECT proxy that writes each tunnel's target to a log.
	$PY - "$T/proxy.port" "$T/proxy.log" <<'PYEOF' &
import socket, sys, threading
ls = socket.socket(); ls.bind(("127.0.0.1", 0)); ls.listen(16)
open(sys.argv[1] + ".tmp", "w").write(str(ls.getsockname()[1]))
import os; os.rename(sys.argv[1] + ".tmp", sys.argv[1])
def pump(a, b):
    try:
        while True:
            d = a.recv(65536)
            if not d: break
            b.sendall(d)
    except OSError: pass
    for s in (a, b):
        try: s.shutdown(socket.SHUT_RDWR)
        except OSError: pass
def serve(c):
    head = b""
    while b"\r\n\r\n" not in head:
        d = c.recv(4096)
        if not d: return
        head += d
    line = head.split(b"\r\n")[0].decode()
    with open(sys.argv[2], "a") as f: f.write(line + "\n")
    m, target = line.split()[:2]
    if m != "CONNECT":
        c.sendall(b"HTTP/1.1 405 Method Not Allowed\r\nContent-Length: 0\r\n\r\n"); c.close(); return
    host, port = target.rsplit(":", 1)
    u = socket.create_connection((host, int(port)))
    c.sendall(b"HTTP/1.1 200 Connection established\r\n\r\n")
    threading.Thread(target=pump, args=(u, c), daemon=True).start()
    pump(c, u)
while True:
    c, _ = ls.accept()
    threading.Thread(target=serve, args=(c,), daemon=True).start()
PYEOF
	PXPID=$!
	for _ in $(seq 50); do [ -s "$T/proxy.port" ] && break; sleep 0.1; done
	PX=http://127.0.0.1:$(cat "$T/proxy.port" 2>/dev/null)
	if https_proxy=$PX no_proxy= timeout 30 "$CLI" --url "$URL" models >"$T/out" 2>"$T/err" &&
		grep -q $'\tdemo-bar\t' "$T/out" && grep -q "^CONNECT 127.0.0.1:$PORT " "$T/proxy.log"; then
		pass "cli requests go through https_proxy (CONNECT)"
	else
		fail "cli requests go through https_proxy (CONNECT)" "$(head -c 200 "$T/err"); proxy log: $(head -c 200 "$T/proxy.log" 2>/dev/null)"
	fi
	: >"$T/proxy.log"
	if https_proxy=$PX no_proxy= timeout 30 "$LOOP" --url "$URL" --seconds 1 --hz 30 >"$T/loop" 2>"$T/err" &&
		grep -q 'frames_hz=[1-9]' "$T/loop" && [ "$(grep -c "^CONNECT 127.0.0.1:$PORT " "$T/proxy.log")" -ge 2 ]; then
		pass "engine loop's requests and wss stream go through https_proxy"
	else
		fail "engine loop's requests and wss stream go through https_proxy" "$(grep engine-loop: "$T/loop") $(head -c 200 "$T/err"); proxy log: $(head -c 300 "$T/proxy.log" 2>/dev/null)"
	fi
	kill "$PXPID" 2>/dev/null
fi

# ---- server down ----
kill "$DPID"
wait "$DPID" 2>/dev/null
DPID=
cli_err "cli server down: connection refused" refused --url "$URL" models
cli_err "cli server down: session" refused --url "$URL" session --model "$DEMO"
if [ "$TLS" = 0 ]; then
	MESHIK_CLIENT_TLS=1 bash "${BASH_SOURCE[0]}"
fi
exit 0
