#!/bin/bash
# tests/bench/bench_floor.sh BUILD_DIR - meshikd against the CHOLMOD floor
# (the acceptance of "Solves at the CHOLMOD floor"). Run by tests/bench/run.sh.
#
# The floor is ../shared/bench/floor.c: CHOLMOD alone, factoring the
# vertex-only normal matrix of the same mesh with the same handles removed,
# and timing solves with 3 and 3(ne+1) right-hand sides. It is not ours to
# commit, so it is built from where it lies into BUILD_DIR/bench/floor.
# meshikd is timed from outside, as a client sees it, by
# ../shared/bench/drag.py (server solve_ms of a cold first pose and of the
# frames of a drag). Both run in this one script, one after the other, never
# at once, with one BLAS thread, so each ratio compares figures from the
# same machine state (see bench_floor.py for the cases, targets and the
# per-session memory figure). Writes tests/artifacts/bench/floor.json.
# Needs ../shared/data (MESHIK_DATA) and ../shared/bench; says so and exits
# 0 without them.
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
B=$(cd "$ROOT" && cd "$B" 2>/dev/null && pwd) || { echo "floor bench: build dir $1 not found, skipped"; exit 0; }
DATA=${MESHIK_DATA:-$ROOT/../shared/data}
SHARED=$ROOT/../shared/bench
PY=/usr/bin/python3
[ -x $PY ] || PY=python3
if [ ! -d "$DATA" ]; then
	echo "floor bench: $DATA is absent (MESHIK_DATA); it needs the horse, lion and elephant pose sets. Skipped."
	exit 0
fi
for f in floor.c drag.py; do
	if [ ! -f "$SHARED/$f" ]; then
		echo "floor bench: $SHARED/$f is absent; it is the reference this bench measures against. Skipped."
		exit 0
	fi
done
if [ ! -x "$B/meshikd" ]; then
	echo "floor bench: $B/meshikd not built, skipped"
	exit 0
fi
mkdir -p "$B/bench"
# The build line from floor.c's header.
if ! cc -O2 -I/usr/include/suitesparse "$SHARED/floor.c" -lcholmod -lm -o "$B/bench/floor"; then
	echo "floor bench: building $SHARED/floor.c failed, skipped"
	exit 0
fi
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
T=$(mktemp -d /tmp/meshik_bench_floor.XXXXXX)
DPID=
trap '[ -n "$DPID" ] && kill $DPID 2>/dev/null; rm -rf "$T"' EXIT
"$B/meshikd" --port 0 --port-file "$T/port" --quiet >"$T/log" 2>&1 &
DPID=$!
for _ in $(seq 100); do [ -s "$T/port" ] && break; sleep 0.1; done
if [ ! -s "$T/port" ]; then
	echo "floor bench: meshikd did not start:"; cat "$T/log"
	exit 1
fi
URL=http://127.0.0.1:$(cat "$T/port")
mkdir -p "$ROOT/tests/artifacts/bench"
# The memory part starts its own fresh daemons (through mkd.py) from $MESHIKD.
MESHIKD=$B/meshikd MESHIK_BUILD=$B MESHIK_ROOT=$ROOT MESHIK_DATA=$DATA \
	$PY "$ROOT/tests/bench/bench_floor.py" "$URL" "$B/bench/floor" "$SHARED/drag.py" "$DATA" \
	"$ROOT/tests/artifacts/bench/floor.json"
