#!/bin/bash
# tests/bench/bench_regions.sh BUILD_DIR - spatially varying weights
# ("regions"), run by tests/bench/run.sh:
#   1. speed: a drag frame on the horse (4 examples, the floor bench's 12
#      handles) with 12 regions ("regions": 12, meshik-solve's default), against the same
#      drag with one weight vector ("regions": 0) and against ../shared/bench/floor.c's solve3 on the same
#      mesh and handles (target <= 5x). One daemon, one run after the
#      other, one BLAS thread; drag.py is ../shared/bench's, run through
#      tests/bench/drag_regions.py for the regions.
#   2. quality: leave-one-out on the horse (bench_regions_quality.py),
#      the paper against the default regions (K 12, beta 0.5, the rest
#      pose in every region).
# Needs ../shared/data and ../shared/bench; says so and exits 0 without them.
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
B=$(cd "$ROOT" && cd "$B" 2>/dev/null && pwd) || { echo "regions bench: build dir $1 not found, skipped"; exit 0; }
DATA=${MESHIK_DATA:-$ROOT/../shared/data}
SHARED=$ROOT/../shared/bench
PY=/usr/bin/python3
[ -x $PY ] || PY=python3
if [ ! -f "$DATA/horse/reference.obj" ] || [ ! -f "$SHARED/drag.py" ] || [ ! -f "$SHARED/floor.c" ]; then
	echo "regions bench: needs $DATA/horse and $SHARED/{drag.py,floor.c}; skipped"
	exit 0
fi
mkdir -p "$B/bench"
cc -O2 -I/usr/include/suitesparse "$SHARED/floor.c" -lcholmod -lm -o "$B/bench/floor" || { echo "regions bench: floor.c did not build, skipped"; exit 0; }
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
T=$(mktemp -d /tmp/meshik_bench_regions.XXXXXX)
DPID=
trap '[ -n "$DPID" ] && kill $DPID 2>/dev/null; rm -rf "$T"' EXIT
"$B/meshikd" --port 0 --port-file "$T/port" --quiet >"$T/log" 2>&1 &
DPID=$!
for _ in $(seq 100); do [ -s "$T/port" ] && break; sleep 0.1; done
[ -s "$T/port" ] || { echo "regions bench: meshikd did not start"; cat "$T/log"; exit 1; }
URL=http://127.0.0.1:$(cat "$T/port")
NV=$(grep -c '^v ' "$DATA/horse/reference.obj")
H=$($PY -c "print(','.join(map(str, list(range(0, $NV, $NV // 12))[:12])))")
echo "regions bench: $(date -u '+%Y-%m-%d %H:%M UTC'), load average $(cut -d' ' -f1-3 /proc/loadavg)"
$PY "$ROOT/tests/bench/drag_regions.py" "$SHARED/drag.py" 12 "$URL" "$DATA" horse 4 "$H" 24 > "$T/regions.json" || exit 1
$PY "$ROOT/tests/bench/drag_regions.py" "$SHARED/drag.py" 0 "$URL" "$DATA" horse 4 "$H" 24 > "$T/paper.json" || exit 1
"$B/bench/floor" "$DATA/horse/reference.obj" 4 "$H" > "$T/floor.json" || exit 1
$PY - "$T/regions.json" "$T/paper.json" "$T/floor.json" <<'PYEOF'
import json, sys
r, p, f = (json.loads(open(x).read().strip().splitlines()[-1]) for x in sys.argv[1:4])
s3 = f["solve3_ms"]
print()
print("Regions on the horse (4 examples, 12 handles, 12 regions; server solve_ms medians; floor: CHOLMOD solve3)")
print(f"{'case':26} | {'frame ms':>8} {'its':>4} | {'cold ms':>8} | {'/ solve3':>8} {'target':>6} | {'/ paper':>7}")
print(f"{'paper (one weight vector)':26} | {p['frame_ms']:8.2f} {p['frame_iterations']:4.0f} | {p['cold_ms']:8.1f} | {p['frame_ms'] / s3:7.1f}x {'':>6} | {1:6.2f}x")
print(f"{'12 regions':26} | {r['frame_ms']:8.2f} {r['frame_iterations']:4.0f} | {r['cold_ms']:8.1f} | {r['frame_ms'] / s3:7.1f}x {'5x':>6} | {r['frame_ms'] / p['frame_ms']:6.2f}x")
print(f"floor solve3 {s3:.3f} ms")
PYEOF
kill $DPID 2>/dev/null
DPID=
$PY "$ROOT/tests/bench/bench_regions_quality.py" "$B" "$DATA" horse "paper=--regions:0,regions (the default: K 12 beta 0.5 rest)=" 2>/dev/null | grep -v '^{'
