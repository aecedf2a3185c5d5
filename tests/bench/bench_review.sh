#!/bin/bash
# tests/bench/bench_review.sh - review sessions: past poses, export, mirror
# (see tests/bench/bench_review.py). Run by tests/bench/run.sh.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
export MESHIK_BUILD=${MESHIK_BUILD:-$ROOT/build}
exec /usr/bin/python3 "$ROOT/tests/bench/bench_review.py"
