#!/bin/bash
# tests/bench/run.sh BUILD_DIR - the benchmark tables (make bench).
#
# Speed lives here, not in timed tests: these machines are shared and
# noisy, so every figure is a median over repeated runs, and ratios are
# taken between figures measured in the same run. Needs ../shared/data
# (MESHIK_DATA); says so and exits 0 when it is absent. Other benchmark
# scripts tests/bench/bench_*.sh run after the solver table.
# (bench_wss.sh, WSS against plain ws, needs no ../shared/data: it runs
# with or without the pose sets.)
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
export MESHIK_BUILD=$(cd "$ROOT" && cd "$B" && pwd)
export MESHIK_ROOT=$ROOT
DATA=${MESHIK_DATA:-$ROOT/../shared/data}
export MESHIK_DATA=$DATA
PY=/usr/bin/python3
[ -x $PY ] || PY=python3
OUT=$ROOT/tests/artifacts/bench
mkdir -p "$OUT"
if [ ! -d "$DATA" ]; then
	echo "bench: $DATA is absent; the solver benchmarks need the real pose sets (lion, cat, horse, elephant). Skipped."
else
	# One BLAS thread: the daemon runs one solve per worker thread, and
	# single-threaded figures are what a session sees under load.
	export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
	: > "$OUT/solver.jsonl"
	# mesh, examples (the paper's count where we have that many poses), frames
	for spec in "lion 9 20" "cat 9 20" "horse 4 20" "elephant 4 8"; do
		set -- $spec
		[ -f "$DATA/$1/reference.obj" ] || { echo "bench: $DATA/$1 missing, skipped"; continue; }
		echo "bench: $1 ..." >&2
		"$MESHIK_BUILD/bench_solver" "$DATA" "$1" "$2" "$3" >> "$OUT/solver.jsonl" || echo "bench: $1 failed" >&2
	done
	$PY - "$OUT/solver.jsonl" <<'PYEOF'
import json, sys
paper = {  # MeshIK paper, Pentium IV 3.4 GHz: preprocess (factorization), one solve iteration, seconds
    "lion": (9996, 10, 0.0475, 0.210), "horse": (16846, 4, 0.610, 0.160), "elephant": (84638, 4, 13.249, 0.906)}
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print()
print("MeshIK solver, nonlinear feature space (medians; one BLAS thread; paper: Pentium IV 3.4 GHz;")
print(" GN iter: median iteration of the cold solve, full and quasi-Newton ones; a drag frame's its are its 3-column solves)")
print(f"{'mesh':9} {'tris':>7} {'ex':>3} | {'features':>8} {'factor':>7} {'paper':>7} | {'GN iter':>7} {'paper':>7} {'speedup':>7} | {'cold':>6} {'its':>3} | {'drag frame':>10} {'its':>4}")
print(f"{'':9} {'':>7} {'':>3} | {'s':>8} {'s':>7} {'s':>7} | {'s':>7} {'s':>7} {'x':>7} | {'s':>6} {'':>3} | {'ms':>10} {'':>4}")
for r in rows:
    n = r["nonlinear"]; p = paper.get(r["mesh"])
    pf = f"{p[2]:7.3f}" if p else f"{'-':>7}"; pi = f"{p[3]:7.3f}" if p else f"{'-':>7}"
    sp = f"{p[3] / (n['iteration_ms'] / 1e3):7.1f}" if p else f"{'-':>7}"
    print(f"{r['mesh']:9} {r['triangles']:7d} {r['examples']:3d} | {r['features_ms']/1e3:8.3f} {n['factor_ms']/1e3:7.3f} {pf} | "
          f"{n['iteration_ms']/1e3:7.3f} {pi} {sp} | {n['cold_solve_ms']/1e3:6.3f} {n['cold_iterations']:3d} | {n['drag_frame_ms']:10.1f} {n['drag_iterations']:4.1f}")
print()
print("Linear feature space (exactly linear: one iteration per solve)")
print(f"{'mesh':9} | {'factor s':>8} | {'solve ms':>8} | {'drag frame ms':>13}")
for r in rows:
    l = r["linear"]
    print(f"{r['mesh']:9} | {l['factor_ms']/1e3:8.3f} | {l['cold_solve_ms']:8.1f} | {l['drag_frame_ms']:13.1f}")
print()
print("Changing the handle set: one handle added / removed through CHOLMOD's Modify module vs a full factorization")
print("(in place: the session owns its factor; copy: the factor is shared through the cache and copied first;")
print(" first: the first change after a full factorization; every factor is simplicial LDL', so Modify works on it as it is)")
print(f"{'mesh':9} | {'add ms':>7} {'remove ms':>9} {'first ms':>8} | {'copy add':>8} {'copy rm':>8} | {'refactor ms':>11} | {'refactor/add':>12} | {'iter full':>10} {'iter mod':>10}")
for r in rows:
    n = r["nonlinear"]
    print(f"{r['mesh']:9} | {n['inplace_add_ms']:7.2f} {n['inplace_remove_ms']:9.2f} {n['inplace_first_ms']:8.1f} | {n['modify_add_ms']:8.1f} {n['modify_remove_ms']:8.1f} | "
          f"{n['refactor_ms']:11.1f} | {n['refactor_ms']/max(n['inplace_add_ms'],1e-9):11.0f}x | {n['iteration_ms']:10.1f} {n['simplicial_iteration_ms']:10.1f}")
PYEOF
fi
for b in "$ROOT"/tests/bench/bench_*.sh; do
	[ -f "$b" ] || continue
	echo
	bash "$b" "$B"
done
