#!/bin/bash
# tests/bench/bench_journal.sh - what --data-dir costs per update (see
# tests/bench/bench_journal.py). Run by tests/bench/run.sh.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
export MESHIK_BUILD=${MESHIK_BUILD:-$ROOT/build}
exec /usr/bin/python3 "$ROOT/tests/bench/bench_journal.py"
