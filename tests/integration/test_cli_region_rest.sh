#!/bin/bash
# test_cli_region_rest.sh - meshik-solve's --region-rest (the rest pose in
# every region, meshik_solver_options.region_rest) on a generated bar.
#
# - the default (12 regions) is --region-rest 1: the same output OBJ, byte
#   for byte;
# - --region-rest 0 answers another pose (the plain region space), and
#   both put the handle vertices at their targets (1e-9);
# - the paper (--regions 0) is the same with --region-rest 0 or 1, byte for
#   byte (the rest is a region option only);
# - a value other than 0 or 1 exits 2 with one "meshik-solve: ..." line on
#   stderr and no output file.
B=${MESHIK_BUILD:-$(cd "$(dirname "$0")/../.." && pwd)/build}
PY=/usr/bin/python3
[ -x $PY ] || PY=python3
SOLVE=$B/meshik-solve
GEN=$B/meshik-genmesh
T=$(mktemp -d /tmp/meshik_test_cli_rest.XXXXXX)
trap 'rm -rf "$T"' EXIT
failures=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1: $2"; failures=$((failures + 1)); }

if ! timeout 60 "$GEN" bar --out-dir "$T/bar" --segments 20 --ring 8 --bends 0,60,120 --tip-bend 90 >/dev/null 2>"$T/gen.err"; then
	fail "region rest: genmesh bar" "$(head -c 300 "$T/gen.err")"
	exit 1
fi
# and two vertices of the middle ring held where the straight bar has
# them (as test_daemon_regions.py does): a pose no example shows
"$PY" - "$T/bar" <<'EOF' || { fail "region rest: handles" "could not write them"; exit 1; }
import json, sys
d = sys.argv[1]
ref = [[float(x) for x in l.split()[1:4]] for l in open(d + '/reference.obj') if l.startswith('v ')]
h = json.load(open(d + '/handles.json'))
h['handles'] += [{'vertex': v, 'position': ref[v]} for v in (80, 84)]
json.dump(h, open(d + '/handles2.json', 'w'))
EOF
ARGS=(--reference "$T/bar/reference.obj" --handles "$T/bar/handles2.json")
for p in "$T"/bar/poses/*.obj; do ARGS+=(--example "$p"); done

solve() { # NAME OUT ARGS...
	local name=$1 out=$2; shift 2
	if ! timeout 120 "$SOLVE" "${ARGS[@]}" --out "$out" "$@" >/dev/null 2>"$T/err"; then
		fail "$name" "meshik-solve failed: $(head -c 300 "$T/err")"
		return 1
	fi
}

solve "region rest: default solve" "$T/default.obj" &&
	solve "region rest: --region-rest 1" "$T/rest1.obj" --region-rest 1 &&
	solve "region rest: --region-rest 0" "$T/rest0.obj" --region-rest 0 &&
	solve "region rest: paper" "$T/paper.obj" --regions 0 &&
	solve "region rest: paper, --region-rest 1" "$T/paper1.obj" --regions 0 --region-rest 1 &&
	solve "region rest: paper, --region-rest 0" "$T/paper0.obj" --regions 0 --region-rest 0 || exit 1

if cmp -s "$T/default.obj" "$T/rest1.obj"; then
	pass "region rest: the default is --region-rest 1 (same bytes)"
else
	fail "region rest: the default is --region-rest 1 (same bytes)" "the OBJ files differ"
fi
if cmp -s "$T/paper.obj" "$T/paper1.obj" && cmp -s "$T/paper.obj" "$T/paper0.obj"; then
	pass "region rest: the paper ignores --region-rest (same bytes)"
else
	fail "region rest: the paper ignores --region-rest (same bytes)" "the OBJ files differ"
fi
if out=$("$PY" - "$T" <<'EOF'
import json, math, sys
t = sys.argv[1]
def read(p):
    return [[float(x) for x in l.split()[1:4]] for l in open(p) if l.startswith('v ')]
h = json.load(open(t + '/bar/handles2.json'))['handles']
r1, r0 = read(t + '/rest1.obj'), read(t + '/rest0.obj')
ref = read(t + '/bar/reference.obj')
size = math.dist([min(p[i] for p in ref) for i in range(3)], [max(p[i] for p in ref) for i in range(3)])
apart = max(math.dist(a, b) for a, b in zip(r1, r0)) / size
off = max(math.dist(x[k['vertex']], k['position']) for x in (r1, r0) for k in h) / size
print('%g %g' % (apart, off))
sys.exit(0 if apart > 1e-6 and off <= 1e-9 else 1)
EOF
); then
	pass "region rest: 0 and 1 answer different poses, handles at their targets"
else
	fail "region rest: 0 and 1 answer different poses, handles at their targets" "apart / handle error (of the size): $out"
fi

rm -f "$T/bad.obj"
timeout 30 "$SOLVE" "${ARGS[@]}" --out "$T/bad.obj" --region-rest 2 >/dev/null 2>"$T/bad.err"
rc=$?
if [ $rc = 2 ] && [ "$(wc -l <"$T/bad.err")" = 1 ] && grep -q '^meshik-solve: --region-rest' "$T/bad.err" && [ ! -e "$T/bad.obj" ]; then
	pass "region rest: --region-rest 2 is a usage error"
else
	fail "region rest: --region-rest 2 is a usage error" "rc $rc: $(head -c 300 "$T/bad.err")"
fi
[ $failures = 0 ]
