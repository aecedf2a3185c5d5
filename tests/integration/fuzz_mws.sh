#!/bin/bash
# fuzz_mws.sh - builds the libFuzzer targets of proto/ with libFuzzer +
# ASan + UBSan and runs each for a bounded time:
#   tests/fuzz/fuzz_mws.c   the WebSocket frame parser     (FUZZ_SECONDS, 20 s)
#   tests/fuzz/fuzz_mmsg.c  client JSON messages and the positions frame
#                           decoder                        (10 s)
# Prints "PASS fuzz.mws: ...", "FAIL fuzz.mws: ..." (same for fuzz.mmsg),
# or "SKIP fuzz.mws: ..." when clang or its libFuzzer runtime is missing.
#
# Environment: MESHIK_ROOT (repo), MESHIK_BUILD (build dir; binaries and the
# kept corpus in $MESHIK_BUILD/fuzz/<target>), FUZZ_SECONDS (every target's
# time; default 20 s for fuzz_mws, 10 s for fuzz_mmsg). Failing inputs go to
# tests/artifacts/fuzz/<name>/; tests/fuzz/regress/{mws,mmsg}/ are replayed
# first (see tests/fuzz/fuzz_common.sh).
. "$(dirname "$0")/../fuzz/fuzz_common.sh"
NAME=fuzz.mws
fuzz_init "$NAME" || exit 0
SECS=${FUZZ_SECONDS:-20}
MMSG_SECS=${FUZZ_SECONDS:-10}
OUT=$B/fuzz

# fuzz TARGET SECONDS SOURCES... : builds and runs one target, prints its line.
fuzz() {
	local t=$1 secs=$2; shift 2
	local dir=$OUT/$t name=fuzz.${t#fuzz_}
	mkdir -p "$dir/seeds"
	if ! "$CLANG" $FUZZ_CFLAGS -I"$ROOT/proto" \
		"$ROOT/tests/fuzz/$t.c" "$@" -o "$dir/$t" -lcjson -lnettle -lm 2>"$dir/build.log"; then
		echo "FAIL $name: build failed: $(head -c 400 "$dir/build.log" | tr '\n' ' ')"
		return 1
	fi
	seeds_$t "$dir/seeds"
	fuzz_run "$name" "$dir/$t" "$secs" "$dir/corpus" "$dir/seeds" "$ROOT/tests/fuzz/regress/${t#fuzz_}"
}

# Seeds for fuzz_mws: RFC 6455 section 5.7 frames and a few edge cases, for
# both roles (byte 0: role/cap, byte 1: chunk size; see fuzz_mws.c).
seeds_fuzz_mws() {
	local c=$1
	seed() { printf "$2" > "$c/seed_$1"; }
	seed masked_hello  '\x00\x02\x81\x85\x37\xfa\x21\x3d\x7f\x9f\x4d\x51\x58'
	seed hello         '\x01\x00\x81\x05\x48\x65\x6c\x6c\x6f'
	seed fragmented    '\x01\x03\x01\x03\x48\x65\x6c\x89\x00\x80\x02\x6c\x6f'
	seed len16         '\x07\x10\x82\x7e\x00\x7e'"$(printf '%0126d' 0)"
	seed close         '\x00\x01\x88\x84\x01\x02\x03\x04\x02\xea\x60\x6b'
	seed utf8          '\x03\x05\x81\x84\x00\x00\x00\x00\xf0\x9f\x98\x80'
	seed utf8_3byte    '\x01\x02\x81\x06\xe2\x82\xac\xed\x9f\xbf'
	seed ping16        '\x00\x11\x89\xfe\x00\x7e\x00\x00\x00\x00'"$(printf '%0126d' 0)"
}

# Seeds for fuzz_mmsg: the messages of PROTOCOL.md and three positions frames.
seeds_fuzz_mmsg() {
	local c=$1
	printf '%s' '{"type":"update","seq":3,"set":[{"vertex":5,"position":[0.1,-2,3e-5]}],"remove":[7,9]}' > "$c/update"
	printf '%s' '{"type":"replace","seq":1,"handles":[{"vertex":0,"position":[1,2,3]},{"vertex":999,"position":[-0,1e300,-1e-300]},{"vertex":3,"position":[0.30000001192092896,0.1234567890123456789,5e-324]}]}' > "$c/replace"
	printf '%s' '{"type":"update","set":[{"vertex":1,"position":[0,0,0]},{"vertex":1,"position":[1,1,1]}]}' > "$c/dup"
	printf 'MIKP\x01\x00\x00\x00\x07\x00\x00\x00\x01\x00\x00\x00\x00\x00\x80\x3e\xcd\xcc\xcc\x3d\x00\x00\x00\x40' > "$c/float32"
	printf 'MIKP\x01\x01\x00\x00\x07\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x80\x3e\xcd\xcc\xcc\x3d\x00\x00\x00\x40\xff\xff\x00\x80\x01\x00' > "$c/quant16"
	printf 'MIKP\x01\x01\x01\x00\x07\x00\x00\x00\x02\x00\x00\x00\xfe\xff\x07\x80\x01\x04\x01\x7f\x03' > "$c/quant16_session"
}

status=0
fuzz fuzz_mws "$SECS" "$ROOT/proto/mws.c" || status=1
fuzz fuzz_mmsg "$MMSG_SECS" "$ROOT/proto/mmsg.c" "$ROOT/proto/mframe.c" "$ROOT/proto/mws.c" || status=1
exit $status
