#!/bin/bash
# tests/bench/bench_reduced.sh BUILD_DIR - reduced models (mode "reduced")
# against the CHOLMOD floor and the exact nonlinear solve: the acceptance of
# "Reduced models". Run by tests/bench/run.sh.
#
# As bench_floor.sh: ../shared/bench/floor.c is built from where it lies,
# meshikd is timed from outside by ../shared/bench/drag.py (mode reduced),
# one BLAS thread, everything one after the other in this one run. The
# accuracy and the B table replay drag.py's drag in two sessions of one
# daemon (nonlinear and reduced) and compare the poses (bench_reduced.py).
# Writes tests/artifacts/bench/reduced.json. Needs ../shared/data
# (MESHIK_DATA) and ../shared/bench; says so and exits 0 without them.
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
B=$(cd "$ROOT" && cd "$B" 2>/dev/null && pwd) || { echo "reduced bench: build dir $1 not found, skipped"; exit 0; }
DATA=${MESHIK_DATA:-$ROOT/../shared/data}
SHARED=$ROOT/../shared/bench
PY=/usr/bin/python3
[ -x $PY ] || PY=python3
if [ ! -d "$DATA" ]; then
	echo "reduced bench: $DATA is absent (MESHIK_DATA); it needs the horse and elephant pose sets. Skipped."
	exit 0
fi
for f in floor.c drag.py; do
	if [ ! -f "$SHARED/$f" ]; then
		echo "reduced bench: $SHARED/$f is absent; it is the reference this bench measures against. Skipped."
		exit 0
	fi
done
if [ ! -x "$B/meshikd" ]; then
	echo "reduced bench: $B/meshikd not built, skipped"
	exit 0
fi
mkdir -p "$B/bench"
if ! cc -O2 -I/usr/include/suitesparse "$SHARED/floor.c" -lcholmod -lm -o "$B/bench/floor"; then
	echo "reduced bench: building $SHARED/floor.c failed, skipped"
	exit 0
fi
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
T=$(mktemp -d /tmp/meshik_bench_reduced.XXXXXX)
DPID=
trap '[ -n "$DPID" ] && kill $DPID 2>/dev/null; rm -rf "$T"' EXIT
"$B/meshikd" --port 0 --port-file "$T/port" --quiet --max-body-mb 512 >"$T/log" 2>&1 &
DPID=$!
for _ in $(seq 100); do [ -s "$T/port" ] && break; sleep 0.1; done
if [ ! -s "$T/port" ]; then
	echo "reduced bench: meshikd did not start:"; cat "$T/log"
	exit 1
fi
URL=http://127.0.0.1:$(cat "$T/port")
mkdir -p "$ROOT/tests/artifacts/bench"
MESHIK_BUILD=$B MESHIK_ROOT=$ROOT MESHIK_DATA=$DATA \
	$PY "$ROOT/tests/bench/bench_reduced.py" "$URL" "$B/bench/floor" "$SHARED/drag.py" "$DATA" \
	"$ROOT/tests/artifacts/bench/reduced.json"
