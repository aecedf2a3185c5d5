#!/bin/bash
# tests/bench/bench_soak.sh - p50/p99 latency under the soak load (see
# tests/bench/bench_soak.py). Run by tests/bench/run.sh.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
export MESHIK_BUILD=${MESHIK_BUILD:-$ROOT/build}
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
exec /usr/bin/python3 "$ROOT/tests/bench/bench_soak.py"
