#!/bin/bash
# tests/bench/bench_wss.sh - WSS against plain ws in one run: meshikd's own
# TLS, TLS at nginx, and the plain paths (see tests/bench/bench_wss.py).
# Run by tests/bench/run.sh; needs nginx and openssl (make deps), no
# ../shared/data.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
export MESHIK_ROOT=$ROOT
export MESHIK_BUILD=${MESHIK_BUILD:-$ROOT/build}
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
exec /usr/bin/python3 "$ROOT/tests/bench/bench_wss.py"
