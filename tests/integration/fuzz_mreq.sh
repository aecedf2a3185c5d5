#!/bin/bash
# fuzz_mreq.sh - builds tests/fuzz/fuzz_mreq.c (clang, libFuzzer + ASan +
# UBSan) against proto/mreq.c, the decoder of the HTTP JSON bodies (model
# upload, session creation, handle replacement), and runs it for a bounded
# time. Seeds are written here (the bodies of PROTOCOL.md and a few faulty
# ones, for each decoder; byte 0 picks the decoder, see fuzz_mreq.c);
# tests/fuzz/regress/mreq/ holds inputs that once failed.
# Prints "PASS fuzz.mreq: ..." / "FAIL fuzz.mreq: ..." ("SKIP" when clang or
# its libFuzzer runtime is missing). FUZZ_SECONDS (default 20) bounds it.
. "$(dirname "$0")/../fuzz/fuzz_common.sh"
NAME=fuzz.mreq
fuzz_init "$NAME" || exit 0
SECS=${FUZZ_SECONDS:-20}
DIR=$B/fuzz/fuzz_mreq
mkdir -p "$DIR/seeds"
if ! "$CLANG" $FUZZ_CFLAGS -I"$ROOT/proto" "$ROOT/tests/fuzz/fuzz_mreq.c" "$ROOT/proto/mreq.c" \
	"$ROOT/proto/mmsg.c" "$ROOT/proto/mws.c" -lcjson -lnettle -lm -o "$DIR/fuzz_mreq" 2>"$DIR/build.log"; then
	echo "FAIL $NAME: build failed: $(head -c 400 "$DIR/build.log" | tr '\n' ' ')"
	exit 1
fi

# seed NAME MODEBYTE BODY: mode 0/3 model (no caps / small caps), 1 session,
# 2/5 handles (no limits / small limits).
seed() { { printf "$2"; printf '%s' "$3"; } >"$DIR/seeds/$1"; }
ref='"reference":{"positions":[0,0,0,1,0,0,0,1,0,1,1,0.5],"triangles":[0,1,2,1,3,2]}'
seed model        '\x00' '{"name":"quad",'"$ref"',"examples":[{"positions":[0,0,0,1,0,0,0,1,0,1,1,1]},{"positions":[0,0,-0,2,0,0,0,2,0,2,2,5e-324]}]}'
seed model_small  '\x03' '{'"$ref"',"examples":[]}'
seed model_bad    '\x00' '{"name":"x","reference":{"positions":[0,0,0,1,0,0,0,1,1e999],"triangles":[0,1,3]},"examples":[{}]}'
seed model_mism   '\x03' '{'"$ref"',"examples":[{"positions":[0,0,0]},7]}'
seed session      '\x01' '{"model":"m0123456789abcdef","mode":"linear","soft_weight":0.25}'
seed session_red  '\x01' '{"model":"m0123456789abcdef","mode":"reduced","bones":40}'
seed session_reg  '\x01' '{"model":"m0123456789abcdef","mode":"nonlinear","regions":12}'
seed session_def  '\x01' '{"model":"m1"} '
seed session_bad  '\x01' '{"model":"m1","mode":"sideways","soft_weight":-1}'
seed handles      '\x02' '{"seq":7,"handles":[{"vertex":0,"position":[0.1,-2,3e-5]},{"vertex":15,"position":[1,2,3],"owner":"c1"}]}'
seed handles_small '\x05' '{"seq":4294967295,"handles":[{"vertex":3,"position":[0,0,0]},{"vertex":3,"position":[1,1,1]}]}'
seed handles_bad  '\x05' '{"seq":1.5,"handles":[{"vertex":99,"position":[0,0]}]}'

fuzz_run "$NAME" "$DIR/fuzz_mreq" "$SECS" "$DIR/corpus" "$DIR/seeds" "$ROOT/tests/fuzz/regress/mreq"
