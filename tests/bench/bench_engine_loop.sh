#!/bin/bash
# tests/bench/bench_engine_loop.sh BUILD_DIR [MODEL [SECONDS]] - the engine-loop
# benchmark of issue 5 (MODEL: horse, then elephant, when not given): starts meshikd on an ephemeral loopback port,
# uploads MESHIK_DATA/MODEL (reference + its first 4 poses, as in the
# paper's horse row) with the meshik CLI, then runs meshik-engine-loop at
# 60 Hz in both modes and prints its summary lines (sustained frame rate,
# latency percentiles). Needs ../shared/data; says so and exits 0 without it.
B=${1:-build}
SECS=${3:-10}
if [ -z "$2" ]; then
	for m in horse elephant; do bash "$0" "$B" "$m" "$SECS"; done
	exit 0
fi
MODEL=$2
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
DATA=${MESHIK_DATA:-$ROOT/../shared/data}
D=$DATA/$MODEL
if [ ! -f "$D/reference.obj" ]; then
	echo "engine-loop bench: $D/reference.obj not found (MESHIK_DATA), skipped"
	exit 0
fi
T=$(mktemp -d /tmp/meshik_bench_loop.XXXXXX)
DPID=
trap '[ -n "$DPID" ] && kill $DPID 2>/dev/null; rm -rf "$T"' EXIT
"$B/meshikd" --port 0 --port-file "$T/port" --quiet >"$T/log" 2>&1 &
DPID=$!
for _ in $(seq 100); do [ -s "$T/port" ] && break; sleep 0.1; done
URL=http://127.0.0.1:$(cat "$T/port")
EX=$(ls "$D"/poses/*.obj | head -4)
t0=$(date +%s.%N)
ID=$(timeout 300 "$B/meshik" --url "$URL" --timeout 300000 upload --name "$MODEL" --reference "$D/reference.obj" --example $EX) || exit 1
t1=$(date +%s.%N)
echo "engine-loop bench: $MODEL uploaded as $ID in $(awk "BEGIN{printf \"%.2f\", $t1 - $t0}") s (4 examples)"
for mode in nonlinear linear; do
	timeout $((SECS + 60)) "$B/meshik-engine-loop" --url "$URL" --model "$ID" --seconds "$SECS" --hz 60 --mode $mode
done
