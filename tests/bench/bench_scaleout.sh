#!/bin/bash
# tests/bench/bench_scaleout.sh - three meshikd replicas behind nginx against
# one, under the same wrk load (see tests/bench/bench_scaleout.py). Run by
# tests/bench/run.sh; needs nginx and wrk (make deps); the horse rows need
# ../shared/data/horse.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
export MESHIK_ROOT=$ROOT
export MESHIK_BUILD=${MESHIK_BUILD:-$ROOT/build}
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
exec /usr/bin/python3 "$ROOT/tests/bench/bench_scaleout.py"
