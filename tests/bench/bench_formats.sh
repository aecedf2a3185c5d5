#!/bin/bash
# tests/bench/bench_formats.sh BUILD_DIR - the pose-format benchmark of
# issue 4: bytes and encode time per frame (C, build/bench_formats) and
# decode time in Node (tests/bench/decode_formats.mjs, npm draco3d) for
# JSON, float32, quant16 and Draco at 11/14/16 bits, on the horse and the
# elephant, beside the solver's drag-frame time. Run by tests/bench/run.sh.
# Needs ../shared/data (MESHIK_DATA) and node; says so and exits 0 without.
# Frames, meta and formats.json go to tests/artifacts/bench/.
# REPS (default 30) sets the repetitions per median.
B=${1:-build}
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
BUILD=${MESHIK_BUILD:-$(cd "$ROOT" && cd "$B" && pwd)}
DATA=${MESHIK_DATA:-$ROOT/../shared/data}
OUT=$ROOT/tests/artifacts/bench
REPS=${REPS:-30}
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

if [ ! -f "$DATA/horse/reference.obj" ]; then
	echo "formats bench: skipped: $DATA/horse absent (MESHIK_DATA; the real pose sets)"
	exit 0
fi
if ! command -v node >/dev/null 2>&1; then
	echo "formats bench: skipped: node absent"
	exit 0
fi
if [ ! -f "$ROOT/tests/js/node_modules/draco3d/package.json" ]; then
	if ! timeout 180 npm ci --prefix "$ROOT/tests/js" --no-audit --no-fund >/dev/null 2>&1; then
		echo "formats bench: skipped: tests/js/node_modules/draco3d absent and npm ci failed"
		exit 0
	fi
fi
if [ ! -x "$BUILD/bench_formats" ]; then
	echo "formats bench: $BUILD/bench_formats absent: build it with make $B/bench_formats" >&2
	exit 1
fi
mkdir -p "$OUT"
MESHES=
for mesh in horse elephant; do
	if [ ! -f "$DATA/$mesh/reference.obj" ]; then
		echo "formats bench: $mesh skipped: $DATA/$mesh absent"
		continue
	fi
	echo "formats bench: $mesh ..." >&2
	timeout 120 "$BUILD/bench_formats" "$DATA" "$mesh" "$OUT" "$REPS" || { echo "formats bench: $mesh failed" >&2; exit 1; }
	MESHES="$MESHES $mesh"
done
echo
echo "Pose formats per frame (issue 4): encoded by meshik's C encoders, decoded in Node"
timeout 120 node "$ROOT/tests/bench/decode_formats.mjs" "$OUT" $MESHES
