#!/bin/bash
# test_demo.sh - what `make demo` prints works when pasted (issue 13).
#
# Runs tests/demo.sh (as `make demo` does, on a free port), takes the shell
# lines it prints between "Paste these lines:" and "Ctrl-C", runs them with
# bash exactly as printed, and checks their answers against the daemon:
# the session was created on the demo model, the pose answers are seq 1 and
# 2, converged, with the handles where the last line put them (hard constraints:
# to the 17 digits of the JSON), and weights that bend both joints by 60
# degrees: with the examples straight, +90 at both joints, -90 at joint 1,
# -90 at joint 2, the rotations blend in the log domain, so joint 1 turns
# by 90 (w1 - w2) degrees and joint 2 by 90 (w1 - w3); 10
# degrees of slack (the tip target is rounded to 2 decimals, three base
# vertices are held, and the stretches blend too). The printed browser and
# metrics URLs answer 200 with a page and the metrics, and the printed
# browser link names a session its token opens. Ctrl-C (SIGINT, as a
# terminal sends it) stops the demo and its daemon.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
PY=/usr/bin/python3
if [ ! -x "$B/meshikd" ]; then echo "SKIP demo_lines: $B/meshikd is not built"; exit 0; fi
if ! command -v curl >/dev/null; then echo "SKIP demo_lines: curl is not installed (make deps)"; exit 0; fi
T=$(mktemp -d)
fails=0
pass() { echo "PASS demo_$1"; }
fail() { echo "FAIL demo_$1: $2"; fails=$((fails + 1)); }

# job control: a background job then keeps SIGINT, as the demo in a terminal does
set -m
MESHIK_PORT=0 bash "$ROOT/tests/demo.sh" "$B" >"$T/out" 2>"$T/err" &
DEMO=$!
cleanup() { kill -TERM "$DEMO" 2>/dev/null; wait "$DEMO" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
for _ in $(seq 200); do grep -q "Ctrl-C stops" "$T/out" && break; sleep 0.05; done
if ! grep -q "Ctrl-C stops" "$T/out"; then
	fail starts "the demo printed no instructions: $(head -c 400 "$T/out" "$T/err")"
	exit 1
fi
pass starts
URL=$(sed -n 's/^ *Browser front-end: *\(http[^ ]*\).*/\1/p' "$T/out")
MURL=$(sed -n 's/^ *Metrics: *\(http[^ ]*\).*/\1/p' "$T/out")
awk '/Paste these lines:/ { on = 1; next } /Ctrl-C stops/ { on = 0 } on && /^    / { sub(/^    /, ""); print }' \
	"$T/out" >"$T/lines.sh"
NL=$(grep -c . "$T/lines.sh")

st=$(curl -s -o "$T/page" -w '%{http_code}' "$URL")
if [ "$st" = 200 ] && grep -qi '<html' "$T/page"; then pass browser_url; else fail browser_url "GET $URL: $st"; fi
st=$(curl -s -o "$T/metrics" -w '%{http_code}' "$MURL")
if [ "$st" = 200 ] && grep -q '^meshikd_models 1' "$T/metrics"; then pass metrics_url; else fail metrics_url "GET $MURL: $st"; fi

if [ "$NL" -ge 3 ] && timeout 60 bash "$T/lines.sh" >"$T/answers" 2>"$T/lines.err"; then
	pass lines_run
else
	fail lines_run "$NL lines, status $?: $(head -c 300 "$T/lines.err")"
fi
if $PY - "$T/answers" "$T/lines.sh" "$URL" <<'PYEOF'; then
import json, re, sys, urllib.request
answers, lines, url = open(sys.argv[1]).read().splitlines(), open(sys.argv[2]).read(), sys.argv[3].rstrip("/")
created, pinned, posed, link = answers[0], answers[1], answers[2], answers[3]
assert re.match(r'^\{"id":"s[0-9a-f]{16}","token":"[0-9a-f]{32}"', created), "session line: " + created
assert '"model":"mdemobar"' in lines, "the lines do not name the demo model"
assert pinned.startswith('{"seq":1,"pose":1,') and '"converged":true' in pinned, "first pose answer: " + pinned[:300]
assert posed.startswith('{"seq":2,"pose":2,') and '"converged":true' in posed, "second pose answer: " + posed[:300]
m = re.search(r"#session=(s[0-9a-f]{16})&token=([0-9a-f]{32})$", link)
assert link.startswith("the same session in the browser: " + url + "/#session=") and m, "browser link: " + link
sid, tok = m.groups()
get = lambda p: json.load(urllib.request.urlopen(urllib.request.Request(url + p, headers={"Authorization": "Bearer " + tok}), timeout=10))
sess, mesh = get("/v1/sessions/" + sid), get("/v1/sessions/%s/mesh" % sid)
base = re.search(r"^B='(.*)'$", lines, re.M).group(1)
tip = re.search(r"-d '\{\"seq\":2,\"handles\":\['\"\$B\"',(\{.*?\})\]\}' ", lines).group(1)
sent = json.loads("[" + base + "," + tip + "]")
assert sess["model"] == "mdemobar" and sess["pose"] == 2, "session %s" % sess
assert sorted(h["vertex"] for h in sess["handles"]) == sorted(h["vertex"] for h in sent), "handles %s" % sess["handles"]
for h in sent:
    p = mesh["positions"][3 * h["vertex"]:3 * h["vertex"] + 3]
    d = max(abs(a - b) for a, b in zip(p, h["position"]))
    assert d <= 1e-12, "handle %d is %g from its target" % (h["vertex"], d)
w = mesh["weights"]
j1, j2 = (90 * (w[1] - w[2]), 90 * (w[1] - w[3])) if len(w) == 4 else (None, None)
assert len(w) == 4 and abs(j1 - 60) <= 10 and abs(j2 - 60) <= 10, "weights %s: joints at %s, %s degrees, not 60" % (w, j1, j2)
print("# demo pose: weights %s: joints at %.1f and %.1f degrees" % (", ".join("%.3f" % x for x in w), j1, j2))
PYEOF
	pass lines_answers
else
	fail lines_answers "see above; answers: $(head -c 300 "$T/answers")"
fi

# Ctrl-C: the demo and its daemon stop
PORT=${URL##*:}; PORT=${PORT%/}
kill -INT "$DEMO"
for _ in $(seq 100); do kill -0 "$DEMO" 2>/dev/null || break; sleep 0.05; done
if ! kill -0 "$DEMO" 2>/dev/null && ! curl -s -o /dev/null --max-time 2 "http://127.0.0.1:$PORT/healthz"; then
	pass ctrl_c_stops
else
	fail ctrl_c_stops "the demo or its daemon is still running after SIGINT"
fi
[ "$fails" = 0 ]
