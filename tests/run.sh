#!/bin/bash
# tests/run.sh BUILD_DIR - runs the whole suite and counts its PASS/FAIL/SKIP lines.
#
# Runs, in order: every unit test program build/tests/test_*, then every
# tests/integration/*.sh, *.py (with Debian's /usr/bin/python3) and *.mjs
# (with node). Each prints "PASS name", "FAIL name: why" or "SKIP name: why"
# lines. A program that exits non-zero without printing a FAIL line counts as
# one failure (a crash is never silent). The last line is
# "N passed, N failed, N skipped".
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
export MESHIK_BUILD=$(cd "$ROOT" && cd "$B" && pwd)
export MESHIK_ROOT=$ROOT
export MESHIK_DATA=${MESHIK_DATA:-$ROOT/../shared/data}
mkdir -p "$ROOT/tests/artifacts"
LOG=$ROOT/tests/artifacts/test.log
: > "$LOG"
pass=0; fail=0; skip=0
run_one() {
	local name=$1; shift
	local out rc t0 t1
	t0=$(date +%s.%N)
	out=$("$@" 2>>"$LOG.stderr")
	rc=$?
	t1=$(date +%s.%N)
	printf '%s\n' "$out" >> "$LOG"
	printf '%s\n' "$out" | grep -E '^(PASS|FAIL|SKIP) '
	local p f s
	p=$(printf '%s\n' "$out" | grep -c '^PASS ')
	f=$(printf '%s\n' "$out" | grep -c '^FAIL ')
	s=$(printf '%s\n' "$out" | grep -c '^SKIP ')
	if [ "$rc" != 0 ] && [ "$f" = 0 ]; then
		echo "FAIL $name: exited with status $rc (see tests/artifacts/test.log.stderr)"
		f=1
	fi
	pass=$((pass + p)); fail=$((fail + f)); skip=$((skip + s))
	printf "# %s: %d passed, %d failed, %d skipped (%ss)\n" "$name" "$p" "$f" "$s" "$(awk "BEGIN{printf \"%.1f\", $t1 - $t0}")"
}
: > "$LOG.stderr"
for t in "$MESHIK_BUILD"/tests/test_*; do
	[ -x "$t" ] || continue
	run_one "$(basename "$t")" "$t"
done
for t in "$ROOT"/tests/integration/*; do
	case "$t" in
	*.sh)  run_one "$(basename "$t")" bash "$t" ;;
	*.py)  run_one "$(basename "$t")" /usr/bin/python3 "$t" ;;
	*.mjs) run_one "$(basename "$t")" node "$t" ;;
	esac
done
echo "$pass passed, $fail failed, $skip skipped"
[ "$fail" = 0 ]
