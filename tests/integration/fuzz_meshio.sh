#!/bin/bash
# fuzz_meshio.sh - builds tests/fuzz/fuzz_meshio.c (clang, libFuzzer + ASan +
# UBSan) against server/meshik/meshio.c, the OBJ and OFF readers every
# uploaded mesh part goes through, and runs it for a bounded time.
# Seeds are written here (small OBJ and OFF texts for each option byte, see
# fuzz_meshio.c); tests/fuzz/regress/meshio/ holds inputs that once failed.
# Prints "PASS fuzz.meshio: ..." / "FAIL fuzz.meshio: ..." ("SKIP" when clang
# or its libFuzzer runtime is missing). FUZZ_SECONDS (default 20) bounds it.
. "$(dirname "$0")/../fuzz/fuzz_common.sh"
NAME=fuzz.meshio
fuzz_init "$NAME" || exit 0
SECS=${FUZZ_SECONDS:-20}
DIR=$B/fuzz/fuzz_meshio
mkdir -p "$DIR/seeds"
if ! "$CLANG" $FUZZ_CFLAGS -I"$ROOT/server/meshik" "$ROOT/tests/fuzz/fuzz_meshio.c" \
	"$ROOT/server/meshik/meshio.c" "$ROOT/server/meshik/status.c" -lm -o "$DIR/fuzz_meshio" 2>"$DIR/build.log"; then
	echo "FAIL $NAME: build failed: $(head -c 400 "$DIR/build.log" | tr '\n' ' ')"
	exit 1
fi

# seed NAME MODEBYTE TEXT (printf format): byte 0 picks reader/options.
seed() { { printf "$2"; printf "$3"; } >"$DIR/seeds/$1"; }
obj_quad='v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0.5\nvt 0 0\nvn 0 0 1\n# c\nf 1/1/1 2/1/1 3/1/1 4/1/1\n'
seed obj_tri        '\x02' 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n'
seed obj_quad       '\x02' "$obj_quad"
seed obj_quad_strict '\x00' "$obj_quad"
seed obj_negative   '\x02' 'v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf -3 -2 -1\r\no x\rg y\rs 1\n'
seed obj_forward    '\x02' 'f 1//1 2//1 3//1\nv 0 0 0 1\nv 1e-3 0 0\nv 0 -1.5e+2 0\n'
seed obj_limited    '\x06' 'v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 2 4 3\n'
seed obj_hexfloat   '\x0e' 'v 0x1p-3 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n'
seed off_tri        '\x03' 'OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n'
seed off_quad       '\x03' 'OFF\n# comment\n4 1 4\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3 255 0 0\n'
seed off_noheader   '\x01' '4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n'
seed coff           '\x07' 'COFF\n3 1 0\n0 0 0 1 1 1 1\n1 0 0 1 1 1 1\n0 1 0 1 1 1 1\n3 0 1 2\n'
seed off_truncated  '\x03' 'OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n'

fuzz_run "$NAME" "$DIR/fuzz_meshio" "$SECS" "$DIR/corpus" "$DIR/seeds" "$ROOT/tests/fuzz/regress/meshio"
