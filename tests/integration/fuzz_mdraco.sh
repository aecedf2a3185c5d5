#!/bin/bash
# fuzz_mdraco.sh - builds tests/fuzz/fuzz_mdraco.c (libFuzzer + ASan + UBSan,
# clang 14) against the Draco shim and runs it for a bounded time.
#
# The shim (proto/mdraco.cc, proto/mdraco_map.c) is compiled with coverage
# and sanitizers; libdraco itself is Debian's uninstrumented build (its
# memory errors would still be caught by ASan's malloc checks only in part;
# what we fuzz is our pre-parse, budget and copy-out). Seeds: meshik's own
# encoder (tests/fuzz/fuzz_mdraco_seeds.c), the real draco_encoder, and
# tests/fuzz/regress/ (inputs that once failed: keep every crash found there).
# Prints PASS/FAIL lines; SKIP only when clang or its fuzzer runtime is missing.
# FUZZ_SECONDS (default 25) bounds the run.
# (libFuzzer reads corpus directories recursively, so the other targets'
# tests/fuzz/regress/<target>/ inputs are replayed here too: harmless.)
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
SECS=${FUZZ_SECONDS:-25}
NAME="fuzz_mdraco"
T=$(mktemp -d /tmp/meshik_fuzz.XXXXXX)
trap 'rm -rf "$T"' EXIT
ART=$ROOT/tests/artifacts/fuzz
mkdir -p "$ART"

if ! command -v clang >/dev/null 2>&1 || ! command -v clang++ >/dev/null 2>&1; then
	echo "SKIP $NAME: clang/clang++ not installed (Debian clang, libclang-rt-14-dev)"
	exit 0
fi
printf 'int LLVMFuzzerTestOneInput(const unsigned char *d, unsigned long n) { (void)d; (void)n; return 0; }\n' >"$T/probe.c"
if ! clang -fsanitize=fuzzer "$T/probe.c" -o "$T/probe" 2>"$T/probe.err"; then
	echo "SKIP $NAME: clang has no libFuzzer runtime (install libclang-rt-14-dev): $(head -c 200 "$T/probe.err")"
	exit 0
fi

SAN="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
INC="-I$ROOT/proto -I/usr/include/draco -D_GNU_SOURCE"
build() {
	clang++ -O1 -g -std=c++17 $SAN -fsanitize=fuzzer-no-link $INC -c "$ROOT/proto/mdraco.cc" -o "$T/mdraco.o" &&
		clang -O1 -g -std=c11 $SAN -fsanitize=fuzzer-no-link $INC -c "$ROOT/proto/mdraco_map.c" -o "$T/mdraco_map.o" &&
		clang -O1 -g -std=c11 $SAN -fsanitize=fuzzer-no-link $INC -c "$ROOT/tests/fuzz/fuzz_mdraco.c" -o "$T/fuzz.o" &&
		clang++ $SAN -fsanitize=fuzzer "$T/fuzz.o" "$T/mdraco.o" "$T/mdraco_map.o" -ldraco -lm -o "$T/fuzz_mdraco" &&
		build_seeds
}
# The seed writer needs no instrumentation: reuse the build's objects if there.
build_seeds() {
	local objs=("$B/obj/proto/mdraco.o" "$B/obj/proto/mdraco_map.o")
	if [ ! -f "${objs[0]}" ] || [ ! -f "${objs[1]}" ] || [ "$ROOT/proto/mdraco.cc" -nt "${objs[0]}" ] ||
		[ "$ROOT/proto/mdraco_map.c" -nt "${objs[1]}" ]; then
		clang++ -O1 -g -std=c++17 $INC -c "$ROOT/proto/mdraco.cc" -o "$T/mdraco_plain.o" &&
			clang -O1 -g -std=c11 $INC -c "$ROOT/proto/mdraco_map.c" -o "$T/mdraco_map_plain.o" || return 1
		objs=("$T/mdraco_plain.o" "$T/mdraco_map_plain.o")
	fi
	clang -O1 -g -std=c11 $INC "$ROOT/tests/fuzz/fuzz_mdraco_seeds.c" "${objs[@]}" -ldraco -lstdc++ -lm -o "$T/seeds"
}
if ! build 2>"$T/build.err"; then
	echo "FAIL $NAME build: $(tail -c 600 "$T/build.err" | tr '\n' ' ')"
	exit 1
fi
echo "PASS $NAME builds (clang, -fsanitize=fuzzer,address,undefined)"

mkdir -p "$T/seeds_dir" "$T/corpus"
if ! "$T/seeds" "$T/seeds_dir" 2>"$T/seeds.err"; then
	echo "FAIL $NAME seeds: $(cat "$T/seeds.err")"
	exit 1
fi
if command -v draco_encoder >/dev/null 2>&1; then
	{
		for j in 0 1 2 3; do for i in 0 1 2 3; do echo "v $i $j $(( (i * j) % 3 ))"; done; done
		for j in 0 1 2; do for i in 0 1 2; do
			a=$((j * 4 + i + 1)); b=$((a + 1)); c=$((a + 4)); d=$((c + 1))
			echo "f $a $b $d"; echo "f $a $d $c"
		done; done
	} >"$T/grid.obj"
	for cl in 0 7 10; do
		draco_encoder -i "$T/grid.obj" -o "$T/seeds_dir/cli_cl$cl.drc" -cl $cl >/dev/null 2>&1
	done
	draco_encoder -point_cloud -i "$T/grid.obj" -o "$T/seeds_dir/cli_pc.drc" >/dev/null 2>&1
fi
nseeds=$(ls "$T/seeds_dir" | wc -l)

# First: the seeds alone (valid buffers; test_draco checks that such buffers decode).
"$T/fuzz_mdraco" -runs=0 "$T/seeds_dir" "$ROOT/tests/fuzz/regress" >"$T/seedrun.log" 2>&1
if [ $? = 0 ] && [ "$nseeds" -ge 6 ]; then
	echo "PASS $NAME runs its $nseeds seeds and the regression inputs (tests/fuzz/regress)"
else
	echo "FAIL $NAME seeds run: $(tail -c 400 "$T/seedrun.log" | tr '\n' ' ')"
	exit 1
fi

# Fuzzing (tests/fuzz/fuzz_common.sh: the corpus is kept in
# $MESHIK_BUILD/fuzz/fuzz_mdraco/corpus, failing inputs go to
# tests/artifacts/fuzz/fuzz_mdraco/).
. "$ROOT/tests/fuzz/fuzz_common.sh"
fuzz_init "$NAME" >/dev/null || exit 0
FUZZ_MAX_LEN=8192 fuzz_run "$NAME" "$T/fuzz_mdraco" "$SECS" "$B/fuzz/fuzz_mdraco/corpus" "$T/seeds_dir" "$ROOT/tests/fuzz/regress"
