#!/bin/bash
# tests/bench/bench_web.sh BUILD_DIR [MODEL] - the browser page's benchmark
# (page load to first drawn pose, drag round trips); see bench_web.mjs.
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
exec node "$ROOT/tests/bench/bench_web.mjs" "$(cd "$ROOT" && cd "$B" && pwd)" "${2:-horse}"
