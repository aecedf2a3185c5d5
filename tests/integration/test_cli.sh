#!/bin/bash
# test_cli.sh - meshik-genmesh and meshik-solve end to end.
#
# Generates a bar model with meshik-genmesh, solves it with meshik-solve in
# both feature spaces and checks the outputs (stats JSON, output OBJ,
# handle vertices at their targets); then feeds every kind of bad input and
# checks for a non-zero exit below 128 (no crash), exactly one stderr line
# "meshik-solve: ..." and no output file. Finally a solve on the real horse
# from MESHIK_DATA (skipped when the data is absent).
B=${MESHIK_BUILD:-$(cd "$(dirname "$0")/../.." && pwd)/build}
DATA=${MESHIK_DATA:-$(cd "$(dirname "$0")/../.." && pwd)/../shared/data}
PY=/usr/bin/python3
SOLVE=$B/meshik-solve
GEN=$B/meshik-genmesh
T=$(mktemp -d /tmp/meshik_test_cli.XXXXXX)
trap 'rm -rf "$T"' EXIT
failures=0

pass() { echo "PASS $1"; }
fail() { echo "FAIL $1: $2"; failures=$((failures + 1)); }

for exe in "$SOLVE" "$GEN"; do
	if [ ! -x "$exe" ]; then
		fail "cli binaries" "$exe is missing (build it with make)"
		exit 1
	fi
done

# ---------------------------------------------------------------------------
# Generate the bar and solve it.
if timeout 60 "$GEN" bar --out-dir "$T/bar" --segments 16 --ring 8 --bends 0,90 >"$T/gen.out" 2>"$T/gen.err" &&
	[ -f "$T/bar/reference.obj" ] && [ -f "$T/bar/poses/00.obj" ] && [ -f "$T/bar/poses/01.obj" ] &&
	[ ! -e "$T/bar/poses/02.obj" ] && [ -f "$T/bar/handles.json" ] && [ ! -s "$T/gen.err" ]; then
	pass "genmesh bar writes reference, 2 poses, handles"
else
	fail "genmesh bar writes reference, 2 poses, handles" "$(cat "$T/gen.err")"
	exit 1
fi

gen_bad() {
	local name=$1; shift
	timeout 30 "$GEN" "$@" >/dev/null 2>"$T/gen.err"
	local rc=$?
	if [ $rc != 0 ] && [ $rc -lt 124 ] && [ "$(wc -l <"$T/gen.err")" = 1 ] && grep -q '^meshik-genmesh: ' "$T/gen.err"; then
		pass "$name"
	else
		fail "$name" "rc $rc: $(head -c 300 "$T/gen.err")"
	fi
}
gen_bad "genmesh bad: unknown shape" cube --out-dir "$T/g"
gen_bad "genmesh bad: no --out-dir" bar
gen_bad "genmesh bad: bends not numbers" bar --out-dir "$T/g" --bends 0,abc
gen_bad "genmesh bad: ring below 3" bar --out-dir "$T/g" --ring 2
gen_bad "genmesh bad: unwritable directory" bar --out-dir "$T/no/such/dir"

BAR=(--reference "$T/bar/reference.obj" --example "$T/bar/poses/00.obj" --example "$T/bar/poses/01.obj")

# check_solution NAME OUT.obj STATS.json MODE EXAMPLES HANDLES.json TOL
# The output OBJ has the reference's vertex and face counts, the handle
# vertices are at their targets within TOL, the stats have every field.
check_solution() {
	"$PY" - "$@" <<'EOF'
import json, math, sys
name, out, stats, mode, nex, handles, ref, tol = sys.argv[1:9]
nex, tol = int(nex), float(tol)
def read_obj(p):
    v, f = [], 0
    for line in open(p):
        t = line.split()
        if t and t[0] == 'v': v.append([float(x) for x in t[1:4]])
        elif t and t[0] == 'f': f += 1
    return v, f
try:
    s = json.loads(open(stats).read())
    need = ['vertices', 'triangles', 'examples', 'handles', 'mode', 'iterations', 'weights', 'residual',
            'preprocess_ms', 'solve_ms', 'iteration_ms', 'converged', 'factor_ms', 'load_ms']
    missing = [k for k in need if k not in s]
    assert not missing, 'stats lack %s' % missing
    rv, rf = read_obj(ref)
    ov, of = read_obj(out)
    h = json.load(open(handles))['handles']
    assert s['vertices'] == len(rv) and s['triangles'] == rf, 'stats counts %s/%s vs reference %d/%d' % (s['vertices'], s['triangles'], len(rv), rf)
    assert len(ov) == len(rv) and of == rf, 'output has %d vertices %d faces, reference %d %d' % (len(ov), of, len(rv), rf)
    assert s['examples'] == nex and len(s['weights']) == nex, 'examples/weights %s' % s['weights']
    assert s['handles'] == len(h), 'handles %s vs %d' % (s['handles'], len(h))
    assert s['mode'] == mode, 'mode %s' % s['mode']
    assert isinstance(s['iterations'], int) and s['iterations'] >= 1, 'iterations %s' % s['iterations']
    assert isinstance(s['converged'], bool), 'converged not a bool'
    for k in ['residual', 'preprocess_ms', 'solve_ms', 'iteration_ms', 'factor_ms', 'load_ms']:
        assert isinstance(s[k], (int, float)) and math.isfinite(s[k]) and s[k] >= 0, '%s = %s' % (k, s[k])
    assert s['preprocess_ms'] >= s['factor_ms'], 'preprocess_ms < factor_ms'
    assert s['solve_ms'] >= s['iteration_ms'], 'solve_ms < iteration_ms'
    worst = max(max(abs(ov[e['vertex']][k] - e['position'][k]) for k in range(3)) for e in h)
    assert worst <= tol, 'a handle vertex is %.3g from its target (tol %g)' % (worst, tol)
    print('PASS ' + name)
except Exception as e:
    print('FAIL %s: %s' % (name, e))
    sys.exit(1)
EOF
}

for mode in nonlinear linear; do
	rm -f "$T/out.obj"
	timeout 60 "$SOLVE" "${BAR[@]}" --handles "$T/bar/handles.json" --mode $mode --out "$T/out.obj" --stats \
		>"$T/stats.json" 2>"$T/err"
	rc=$?
	if [ $rc = 0 ] && [ ! -s "$T/err" ] && [ "$(wc -l <"$T/stats.json")" = 1 ]; then
		pass "solve bar $mode exits 0, one stdout line, quiet stderr"
	else
		fail "solve bar $mode exits 0, one stdout line, quiet stderr" "rc $rc: $(head -c 300 "$T/err")"
	fi
	check_solution "solve bar $mode output and stats" "$T/out.obj" "$T/stats.json" $mode 2 \
		"$T/bar/handles.json" "$T/bar/reference.obj" 1e-9 || failures=$((failures + 1))
done

# Default mode is nonlinear; no --out and no --stats is a silent success.
out=$(timeout 60 "$SOLVE" "${BAR[@]}" --handles "$T/bar/handles.json" --stats 2>&1)
if [ $? = 0 ] && "$PY" -c 'import json,sys; assert json.loads(sys.argv[1])["mode"] == "nonlinear"' "$out" 2>/dev/null; then
	pass "solve default mode is nonlinear"
else
	fail "solve default mode is nonlinear" "$out"
fi
out=$(timeout 60 "$SOLVE" "${BAR[@]}" --handles "$T/bar/handles.json" 2>&1)
if [ $? = 0 ] && [ -z "$out" ]; then pass "solve without --out/--stats is silent"; else fail "solve without --out/--stats is silent" "$out"; fi

# Soft constraints: the handles are pulled towards, not onto, their targets.
timeout 60 "$SOLVE" "${BAR[@]}" --handles "$T/bar/handles.json" --soft-weight 1000 --out "$T/soft.obj" --stats \
	>"$T/soft.json" 2>"$T/err"
rc=$?
if [ $rc = 0 ] && "$PY" -c 'import json,sys; assert json.load(open(sys.argv[1]))["soft_weight"] == 1000' "$T/soft.json"; then
	pass "solve with --soft-weight"
else
	fail "solve with --soft-weight" "rc $rc $(head -c 300 "$T/err")"
fi
# A soft solve with a big weight lands near the targets (bar length 10: within 5 %).
check_solution "soft handles near their targets" "$T/soft.obj" "$T/soft.json" nonlinear 2 \
	"$T/bar/handles.json" "$T/bar/reference.obj" 0.5 || failures=$((failures + 1))

# OFF input works as well as OBJ.
"$PY" - "$T/bar/reference.obj" "$T/bar/reference.off" <<'EOF'
import sys
v, f = [], []
for line in open(sys.argv[1]):
    t = line.split()
    if t and t[0] == 'v': v.append(t[1:4])
    elif t and t[0] == 'f': f.append([str(int(x) - 1) for x in t[1:]])
with open(sys.argv[2], 'w') as o:
    o.write('OFF\n%d %d 0\n' % (len(v), len(f)))
    for x in v: o.write(' '.join(x) + '\n')
    for x in f: o.write('%d %s\n' % (len(x), ' '.join(x)))
EOF
timeout 60 "$SOLVE" --reference "$T/bar/reference.off" --example "$T/bar/poses/00.obj" --example "$T/bar/poses/01.obj" \
	--handles "$T/bar/handles.json" --out "$T/off.obj" --stats >"$T/off.json" 2>"$T/err"
rc=$?
if [ $rc = 0 ]; then
	check_solution "solve reads an OFF reference" "$T/off.obj" "$T/off.json" nonlinear 2 \
		"$T/bar/handles.json" "$T/bar/reference.obj" 1e-9 || failures=$((failures + 1))
else
	fail "solve reads an OFF reference" "rc $rc: $(head -c 300 "$T/err")"
fi

if timeout 10 "$SOLVE" --help | grep -q -- '--reference'; then pass "solve --help"; else fail "solve --help" "no usage text"; fi

# Vertex order must not matter: the bar with its vertices shuffled, handles
# on both end rings taken from the fully bent pose, must reproduce that pose
# (an exact zero-energy solution, w = (0, 1)).
timeout 60 "$GEN" bar --out-dir "$T/perm" --segments 12 --ring 8 --bends 0,90 --tip-bend 90 >/dev/null 2>&1
"$PY" - "$T/perm" <<'EOF2'
import json, random, sys
d = sys.argv[1] + '/'
def rd(p):
    v, f = [], []
    for l in open(p):
        t = l.split()
        if t and t[0] == 'v': v.append(t[1:4])
        elif t and t[0] == 'f': f.append([int(x) - 1 for x in t[1:4]])
    return v, f
v0, f = rd(d + 'reference.obj'); n = len(v0)
perm = list(range(n)); random.Random(7).shuffle(perm)   # old index -> new index
inv = [0] * n
for i, p in enumerate(perm): inv[p] = i
for name in ['reference.obj', 'poses/00.obj', 'poses/01.obj']:
    v, _ = rd(d + name)
    with open(d + 'p_' + name.replace('/', '_'), 'w') as o:
        for j in range(n): o.write('v %s\n' % ' '.join(v[inv[j]]))
        for t in f: o.write('f %d %d %d\n' % tuple(perm[x] + 1 for x in t))
h = json.load(open(d + 'handles.json'))
for e in h['handles']: e['vertex'] = perm[e['vertex']]
json.dump(h, open(d + 'p_handles.json', 'w'))
EOF2
timeout 60 "$SOLVE" --reference "$T/perm/p_reference.obj" --example "$T/perm/p_poses_00.obj" --example "$T/perm/p_poses_01.obj" \
	--handles "$T/perm/p_handles.json" --out "$T/perm/out.obj" --stats >"$T/perm/stats.json" 2>"$T/err"
rc=$?
if [ $rc = 0 ]; then
	"$PY" - "$T/perm/out.obj" "$T/perm/p_poses_01.obj" "$T/perm/stats.json" <<'EOF2'
import json, math, sys
rd = lambda p: [[float(x) for x in l.split()[1:4]] for l in open(p) if l.startswith('v ')]
a, b = rd(sys.argv[1]), rd(sys.argv[2])
w = json.load(open(sys.argv[3]))['weights']
err = max(math.dist(p, q) for p, q in zip(a, b))
# The solver stops once max |dw| < 1e-7 (default step tolerance): allow
# 10x that in w, and that times the bar's length (10) in the positions.
ok = err <= 1e-5 and abs(w[0]) <= 1e-6 and abs(w[1] - 1) <= 1e-6
print('%s permuted bar reproduces the bent pose: max vertex error %.3g, weights %s%s'
      % ('PASS' if ok else 'FAIL', err, w, '' if ok else ' (want <= 1e-5, w = (0, 1) +- 1e-6)'))
sys.exit(0 if ok else 1)
EOF2
	[ $? = 0 ] || failures=$((failures + 1))
else
	fail "permuted bar reproduces the bent pose" "rc $rc: $(head -c 300 "$T/err")"
fi

# ---------------------------------------------------------------------------
# Bad input: non-zero exit below 128, exactly one stderr line, no output.
expect_bad() {
	local name=$1; shift
	rm -f "$T/bad.obj"
	timeout 60 "$SOLVE" "$@" --out "$T/bad.obj" >"$T/bad.stdout" 2>"$T/bad.stderr"
	local rc=$?
	local lines
	lines=$(wc -l <"$T/bad.stderr")
	if [ $rc = 0 ]; then
		fail "$name" "exit status 0"
	elif [ $rc -ge 124 ]; then
		fail "$name" "exit status $rc (crash or timeout): $(head -c 300 "$T/bad.stderr")"
	elif [ "$lines" != 1 ] || ! grep -q '^meshik-solve: ..*' "$T/bad.stderr"; then
		fail "$name" "stderr has $lines lines: $(head -c 300 "$T/bad.stderr")"
	elif [ -e "$T/bad.obj" ]; then
		fail "$name" "an output file was written"
	elif [ -s "$T/bad.stdout" ]; then
		fail "$name" "stdout not empty"
	else
		pass "$name"
	fi
}
H=(--handles "$T/bar/handles.json")
E=(--example "$T/bar/poses/00.obj" --example "$T/bar/poses/01.obj")
R=(--reference "$T/bar/reference.obj")

expect_bad "bad: missing reference file" --reference "$T/nope.obj" "${E[@]}" "${H[@]}"
expect_bad "bad: missing example file" "${R[@]}" --example "$T/nope.obj" "${H[@]}"
expect_bad "bad: missing handles file" "${R[@]}" "${E[@]}" --handles "$T/nope.json"
expect_bad "bad: reference is a directory" --reference "$T" "${E[@]}" "${H[@]}"

printf 'v 0 0 0\nv 1 0\nf 1 2 3\n' >"$T/trunc.obj"
expect_bad "bad: malformed OBJ (truncated vertex)" --reference "$T/trunc.obj" "${E[@]}" "${H[@]}"
printf 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n' >"$T/range.obj"
expect_bad "bad: OBJ index out of range" --reference "$T/range.obj" "${E[@]}" "${H[@]}"
printf 'v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n' >"$T/nan.obj"
expect_bad "bad: OBJ NaN coordinate" --reference "$T/nan.obj" "${E[@]}" "${H[@]}"
: >"$T/empty.obj"
expect_bad "bad: empty OBJ" --reference "$T/empty.obj" "${E[@]}" "${H[@]}"
printf 'v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n' >"$T/degen.obj"
printf '{"handles":[{"vertex":3,"position":[0,1,0]}]}' >"$T/h3.json"
expect_bad "bad: degenerate reference triangle" --reference "$T/degen.obj" --example "$T/degen.obj" --handles "$T/h3.json"

timeout 60 "$GEN" bar --out-dir "$T/small" --segments 8 --ring 8 >/dev/null 2>&1
expect_bad "bad: example with wrong vertex count" "${R[@]}" --example "$T/small/poses/01.obj" "${H[@]}"
# Same vertex count, different triangles: flip the first face.
awk 'BEGIN{d=0} /^f /&&!d{print "f",$2,$4,$3; d=1; next} {print}' "$T/bar/poses/01.obj" >"$T/flip.obj"
expect_bad "bad: example with different triangles" "${R[@]}" --example "$T/flip.obj" "${H[@]}"
# An example with a NaN vertex.
sed '5s/^v .*/v nan 0 0/' "$T/bar/poses/01.obj" >"$T/exnan.obj"
expect_bad "bad: example with a NaN vertex" "${R[@]}" --example "$T/exnan.obj" "${H[@]}"

nv=$(grep -c '^v ' "$T/bar/reference.obj")
bad_handles() {
	printf '%s' "$2" >"$T/h.json"
	expect_bad "$1" "${R[@]}" "${E[@]}" --handles "$T/h.json"
}
bad_handles "bad handles: malformed JSON" '{"handles":[{"vertex":0,"position":[0,0,0]}'
bad_handles "bad handles: not an object" '[1,2,3]'
bad_handles "bad handles: trailing garbage" '{"handles":[{"vertex":0,"position":[0,1,0]}]} x'
bad_handles "bad handles: no handles key" '{"handle":[]}'
bad_handles "bad handles: empty" '{"handles":[]}'
bad_handles "bad handles: vertex out of range" "{\"handles\":[{\"vertex\":$nv,\"position\":[0,0,0]}]}"
bad_handles "bad handles: negative vertex" '{"handles":[{"vertex":-1,"position":[0,0,0]}]}'
bad_handles "bad handles: fractional vertex" '{"handles":[{"vertex":1.5,"position":[0,0,0]}]}'
bad_handles "bad handles: vertex as string" '{"handles":[{"vertex":"1","position":[0,0,0]}]}'
bad_handles "bad handles: duplicate vertex" '{"handles":[{"vertex":1,"position":[0,0,0]},{"vertex":1,"position":[1,0,0]}]}'
bad_handles "bad handles: NaN position" '{"handles":[{"vertex":1,"position":[NaN,0,0]}]}'
bad_handles "bad handles: infinite position" '{"handles":[{"vertex":1,"position":[1e999,0,0]}]}'
bad_handles "bad handles: position of 2 numbers" '{"handles":[{"vertex":1,"position":[0,0]}]}'
bad_handles "bad handles: no position" '{"handles":[{"vertex":1}]}'
# Two tetrahedra, a handle on only one: a component with no handle.
printf 'v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 5 0 0\nv 6 0 0\nv 5 1 0\nv 5 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\nf 5 7 6\nf 5 6 8\nf 6 7 8\nf 5 8 7\n' >"$T/two.obj"
printf '{"handles":[{"vertex":0,"position":[0,0,0]},{"vertex":1,"position":[1,0,0]}]}' >"$T/h2.json"
expect_bad "bad handles: a component with no handle" --reference "$T/two.obj" --example "$T/two.obj" --handles "$T/h2.json"

expect_bad "bad args: unknown option" "${R[@]}" "${E[@]}" "${H[@]}" --frobnicate
expect_bad "bad args: option without value" "${R[@]}" "${E[@]}" "${H[@]}" --mode
expect_bad "bad args: bad mode" "${R[@]}" "${E[@]}" "${H[@]}" --mode quadratic
expect_bad "bad args: bad soft weight" "${R[@]}" "${E[@]}" "${H[@]}" --soft-weight -1
expect_bad "bad args: NaN soft weight" "${R[@]}" "${E[@]}" "${H[@]}" --soft-weight nan
expect_bad "bad args: no reference" "${E[@]}" "${H[@]}"
expect_bad "bad args: no example" "${R[@]}" "${H[@]}"
expect_bad "bad args: no handles" "${R[@]}" "${E[@]}"
# An unwritable output path: the solve succeeds, the write fails.
timeout 60 "$SOLVE" "${R[@]}" "${E[@]}" "${H[@]}" --out "$T/no/such/dir/out.obj" >/dev/null 2>"$T/err"
rc=$?
if [ $rc != 0 ] && [ $rc -lt 124 ] && [ "$(wc -l <"$T/err")" = 1 ]; then pass "bad: unwritable --out"; else fail "bad: unwritable --out" "rc $rc $(cat "$T/err")"; fi

# ---------------------------------------------------------------------------
# Real data: the horse with poses 01 and 02 as examples and 8 handles taken
# from pose 02. Pose 02 itself (w = e2) is an exact zero-energy solution, so
# the solve must reproduce it: mean vertex error tiny against the bounding
# box diagonal, weights near (0, 1).
HORSE=$DATA/horse
MISSING=
for f in "$HORSE/reference.obj" "$HORSE/poses/01.obj" "$HORSE/poses/02.obj"; do
	[ -n "$MISSING" ] || [ -f "$f" ] || MISSING=$f
done
if [ -n "$MISSING" ]; then
	echo "SKIP horse solve: no ../shared/data: $MISSING is absent" # the one skip CI allows (tests/run.sh)
else
	"$PY" - "$HORSE/poses/02.obj" "$T/horse_handles.json" <<'EOF'
import json, sys
v = [[float(x) for x in l.split()[1:4]] for l in open(sys.argv[1]) if l.startswith('v ')]
idx = [int(i * (len(v) - 1) / 7) for i in range(8)]
json.dump({'handles': [{'vertex': i, 'position': v[i]} for i in idx]}, open(sys.argv[2], 'w'))
EOF
	timeout 120 "$SOLVE" --reference "$HORSE/reference.obj" --example "$HORSE/poses/01.obj" --example "$HORSE/poses/02.obj" \
		--handles "$T/horse_handles.json" --out "$T/horse.obj" --stats >"$T/horse.json" 2>"$T/err"
	rc=$?
	if [ $rc = 0 ]; then
		check_solution "horse solve output and stats" "$T/horse.obj" "$T/horse.json" nonlinear 2 \
			"$T/horse_handles.json" "$HORSE/reference.obj" 1e-9 || failures=$((failures + 1))
		"$PY" - "$T/horse.obj" "$HORSE/poses/02.obj" "$T/horse.json" <<'EOF'
import json, math, sys
rd = lambda p: [[float(x) for x in l.split()[1:4]] for l in open(p) if l.startswith('v ')]
a, b = rd(sys.argv[1]), rd(sys.argv[2])
s = json.load(open(sys.argv[3]))
lo = [min(p[k] for p in b) for k in range(3)]; hi = [max(p[k] for p in b) for k in range(3)]
diag = math.dist(lo, hi)
mean = sum(math.dist(p, q) for p, q in zip(a, b)) / len(a)
w = s['weights']
ok = mean <= 1e-4 * diag and abs(w[0]) <= 1e-3 and abs(w[1] - 1) <= 1e-3
print('%s horse reproduces the pose its handles come from: mean error %.3g of diagonal %.3g, weights %s, %d iterations%s'
      % ('PASS' if ok else 'FAIL', mean, diag, w, s['iterations'], '' if ok else ' (want <= 1e-4 diag, w ~ (0,1))'))
sys.exit(0 if ok else 1)
EOF
		[ $? = 0 ] || failures=$((failures + 1))
	else
		fail "horse solve" "rc $rc: $(head -c 300 "$T/err")"
	fi
fi

[ $failures = 0 ]
