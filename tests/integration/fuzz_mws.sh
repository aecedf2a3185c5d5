#!/bin/bash
# fuzz_mws.sh - builds tests/fuzz/fuzz_mws.c (the WebSocket frame parser)
# with libFuzzer + ASan + UBSan and runs it for a bounded time.
# Prints "PASS fuzz.mws: ...", "FAIL fuzz.mws: ..." or "SKIP fuzz.mws: ..."
# (SKIP when clang or its libFuzzer runtime is missing).
#
# Environment: MESHIK_ROOT (repo), MESHIK_BUILD (build dir; artifacts go in
# $MESHIK_BUILD/fuzz), FUZZ_SECONDS (default 20).
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
SECS=${FUZZ_SECONDS:-20}
OUT=$B/fuzz
NAME=fuzz.mws
mkdir -p "$OUT/corpus" "$OUT/crashes"

CLANG=$(command -v clang || command -v clang-14)
if [ -z "$CLANG" ]; then
	echo "SKIP $NAME: clang not installed"
	exit 0
fi
# Is the libFuzzer runtime there? (libclang-rt-14-dev)
probe=$OUT/probe.c
printf '#include <stdint.h>\n#include <stddef.h>\nint LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }\n' > "$probe"
if ! "$CLANG" -fsanitize=fuzzer "$probe" -o "$OUT/probe" 2>"$OUT/probe.log"; then
	echo "SKIP $NAME: clang's libFuzzer runtime is missing (libclang-rt-14-dev): $(head -c 200 "$OUT/probe.log" | tr '\n' ' ')"
	exit 0
fi

if ! "$CLANG" -std=c11 -D_GNU_SOURCE -g -O1 -fsanitize=fuzzer,address,undefined \
	-fno-sanitize-recover=undefined -I"$ROOT/proto" \
	"$ROOT/tests/fuzz/fuzz_mws.c" "$ROOT/proto/mws.c" -o "$OUT/fuzz_mws" -lnettle 2>"$OUT/build.log"; then
	echo "FAIL $NAME: build failed: $(head -c 400 "$OUT/build.log" | tr '\n' ' ')"
	exit 1
fi

# Seeds: RFC 6455 section 5.7 frames, for both roles (byte 0: role/cap, byte 1: chunk).
seed() { printf "$2" > "$OUT/corpus/seed_$1"; }
seed masked_hello  '\x00\x02\x81\x85\x37\xfa\x21\x3d\x7f\x9f\x4d\x51\x58'
seed hello         '\x01\x00\x81\x05\x48\x65\x6c\x6c\x6f'
seed fragmented    '\x01\x03\x01\x03\x48\x65\x6c\x89\x00\x80\x02\x6c\x6f'
seed len16         '\x07\x10\x82\x7e\x00\x7e'"$(printf '%0126d' 0)"
seed close         '\x00\x01\x88\x84\x01\x02\x03\x04\x02\xea\x60\x6b'
seed utf8          '\x03\x05\x81\x84\x00\x00\x00\x00\xf0\x9f\x98\x80'
seed utf8_3byte    '\x01\x02\x81\x06\xe2\x82\xac\xed\x9f\xbf'
seed ping16        '\x00\x11\x89\xfe\x00\x7e\x00\x00\x00\x00'"$(printf '%0126d' 0)"

# -max_total_time bounds the run; timeout is a safety net for a hang.
timeout $((SECS + 60)) "$OUT/fuzz_mws" -max_total_time="$SECS" -max_len=4096 -rss_limit_mb=2048 \
	-timeout=10 -print_final_stats=1 -artifact_prefix="$OUT/crashes/" "$OUT/corpus" >"$OUT/run.log" 2>&1
rc=$?
runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$OUT/run.log" | grep -o '[0-9]*$')
cov=$(grep -o 'cov: [0-9]*' "$OUT/run.log" | tail -1)
if [ "$rc" = 0 ]; then
	echo "PASS $NAME: ${runs:-?} inputs in ${SECS}s, no crash or invariant failure (${cov:-cov ?})"
	exit 0
fi
crash=$(ls -t "$OUT/crashes" 2>/dev/null | head -1)
echo "FAIL $NAME: fuzzer exited $rc after ${runs:-?} inputs; artifact $OUT/crashes/$crash; $(grep -m1 -E 'ERROR|SUMMARY|deadly' "$OUT/run.log")"
exit 1
