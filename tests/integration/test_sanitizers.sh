#!/bin/bash
# test_sanitizers.sh - the whole suite again under ASan + UBSan (+ LSan).
#
# Builds `make san` (build-san/, -O1 -fsanitize=address,undefined), then
# runs every unit test program of build-san/tests/ and every integration
# test (tests/integration/*.sh, *.py, *.mjs, picked up by wildcard like
# tests/run.sh does) with MESHIK_BUILD=build-san, so every daemon, CLI and
# library they start is the instrumented one. Not run here: this script,
# the fuzz_*.sh scripts (their targets are built with ASan + UBSan
# already), and the tests listed in NOT_UNDER_SAN below (they run no C
# code, so the pass has nothing to say of them: a "#" line, not a check).
# Under CI a program that prints a SKIP line here, other than
# "no ../shared/data: P is absent", fails, as in tests/run.sh.
#
# Every sanitizer report goes to a log file (ASAN_OPTIONS/UBSAN_OPTIONS
# log_path=tests/artifacts/sanitizers/{asan,ubsan}.<pid>); a program passes
# when its own checks pass AND no report was written while it ran. One
# PASS/FAIL line per program (the checks themselves are already counted by
# the normal run), with its time.
#
# Programs the tests compile themselves against build-san's archives (the
# client library test, the Draco tools, the interop peer) must be
# instrumented too, or they would not link: a cc/gcc wrapper first on PATH
# adds the same -fsanitize flags.
#
# Long tests are shortened: MESHIK_SOAK_S=20 (the soak's duration; set it
# to override). MESHIK_SAN_PREBUILT=1 skips the build (CI's earlier step
# ran `make san`).
T0=$(date +%s)
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
cd "$ROOT" || exit 1
ART=$ROOT/tests/artifacts/sanitizers
rm -rf "$ART"; mkdir -p "$ART"
if [ "${MESHIK_SAN_PREBUILT:-0}" != 1 ]; then
	if ! make --no-print-directory san > "$ART/build.log" 2>&1; then
		echo "FAIL sanitizer build: make san failed (tests/artifacts/sanitizers/build.log: $(grep -m1 -E 'error' "$ART/build.log"))"
		exit 1
	fi
fi
SAN=$ROOT/build-san
if [ ! -x "$SAN/meshikd" ]; then
	echo "FAIL sanitizer build: $SAN/meshikd is missing"
	exit 1
fi

# Tests that cannot say anything under the sanitizers, and why.
declare -A NOT_UNDER_SAN=(
	[test_web_proto.mjs]="runs no C code (the page's JavaScript decoder alone in node)"
	[test_runner.sh]="runs no C code (tests/run.sh on fake trees)"
)
case "${CI:-}" in "" | 0 | false) STRICT=0 ;; *) STRICT=1 ;; esac

# cc/gcc wrapper: the flags of `make san`, so test programs linked against
# build-san's archives resolve the sanitizer runtime (and are checked too).
SANCC="-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined"
mkdir -p "$ART/bin"
for c in cc gcc c++ g++; do
	real=$(command -v "$c") || continue
	printf '#!/bin/sh\nexec %s "$@" %s\n' "$real" "$SANCC" > "$ART/bin/$c"
	chmod +x "$ART/bin/$c"
done
export PATH=$ART/bin:$PATH

export MESHIK_BUILD=$SAN MESHIK_ROOT=$ROOT
export MESHIK_DATA=${MESHIK_DATA:-$ROOT/../shared/data}
export MESHIK_SOAK_S=${MESHIK_SOAK_S:-20}
export ASAN_OPTIONS="log_path=$ART/asan:detect_leaks=1:halt_on_error=1"
export UBSAN_OPTIONS="log_path=$ART/ubsan:print_stacktrace=1:halt_on_error=1"
SAN_TIMEOUT=${MESHIK_SAN_TIMEOUT:-900} # per program: ~10x the slowest (test_client.sh, ~50 s) under load
reports() { ls "$ART"/asan.* "$ART"/ubsan.* 2>/dev/null | wc -l; }
run() { # name, command...
	local name=$1; shift
	local before after out rc t0 t1
	before=$(reports)
	t0=$(date +%s)
	out=$(timeout --kill-after=10 "$SAN_TIMEOUT" "$@" 2>"$ART/$name.stderr")
	rc=$?
	t1=$(date +%s)
	after=$(reports)
	printf '%s\n' "$out" > "$ART/$name.out"
	local fails passes skips
	fails=$(printf '%s\n' "$out" | grep -c '^FAIL ')
	passes=$(printf '%s\n' "$out" | grep -c '^PASS ')
	skips=$(printf '%s\n' "$out" | grep -c '^SKIP ')
	local strays
	strays=$(printf '%s\n' "$out" | grep '^SKIP ' | grep -v -E ': no \.\./shared/data: .* is absent$')
	if [ "$after" != "$before" ]; then
		local f
		f=$(ls -t "$ART"/asan.* "$ART"/ubsan.* 2>/dev/null | head -1)
		echo "FAIL sanitizers: $name: a sanitizer report (tests/artifacts/sanitizers/$(basename "$f")): $(grep -m1 -E 'ERROR|runtime error|SUMMARY' "$f")"
	elif { [ "$rc" = 124 ] || [ "$rc" = 137 ]; } && [ $((t1 - t0)) -ge "$SAN_TIMEOUT" ]; then
		echo "FAIL sanitizers: $name: timed out after $SAN_TIMEOUT s (killed with its process group)"
	elif [ "$rc" != 0 ] || [ "$fails" != 0 ]; then
		echo "FAIL sanitizers: $name: exit $rc, $fails failed checks (tests/artifacts/sanitizers/$name.out): $(printf '%s\n' "$out" | grep -m1 '^FAIL ' | head -c 300)"
	elif [ "$STRICT" = 1 ] && [ -n "$strays" ]; then
		echo "FAIL sanitizers: $name: a SKIP under CI, where only a missing ../shared/data may skip: $(printf '%s\n' "$strays" | head -1 | head -c 300)"
	else
		echo "PASS sanitizers: $name ($passes checks, $skips skipped, no report, $((t1 - t0)) s)"
	fi
}
for t in "$SAN"/tests/test_*; do
	[ -x "$t" ] || continue
	run "$(basename "$t")" "$t"
done
for t in "$ROOT"/tests/integration/*; do
	n=$(basename "$t")
	case "$n" in
	test_sanitizers.sh | fuzz_*) continue ;;
	esac
	if [ -n "${NOT_UNDER_SAN[$n]}" ]; then
		echo "# sanitizers: $n not run: ${NOT_UNDER_SAN[$n]}"
		continue
	fi
	case "$n" in
	*.sh)  run "$n" bash "$t" ;;
	*.py)  run "$n" /usr/bin/python3 "$t" ;;
	*.mjs) run "$n" node "$t" ;;
	esac
done
echo "# sanitizer pass: $(( $(date +%s) - T0 )) s (build included; MESHIK_SOAK_S=$MESHIK_SOAK_S)"
