#!/bin/bash
# tests/run.sh BUILD_DIR - runs the whole suite and counts its PASS/FAIL/SKIP lines.
#
# Runs, in order: every unit test program build/tests/test_*, then every
# tests/integration/*.sh, *.py (with Debian's /usr/bin/python3) and *.mjs
# (with node). Each prints "PASS name", "FAIL name: why" or "SKIP name: why"
# lines. The last line is "N passed, N failed, N skipped". The count can be
# trusted because the runner itself adds a FAIL line naming the program when:
#   - it exits non-zero without printing a FAIL line (a crash is never silent);
#   - it exits 0 but prints no PASS, FAIL or SKIP line at all;
#   - it outlives its kind's time limit (TIMEOUT_* below, generous: about ten
#     times what it takes on a loaded 2-core machine; MESHIK_TEST_TIMEOUT=S
#     overrides them all). The program's whole process group is killed;
#   - build/tests holds no test program, or tests/integration no test.
# Under CI (CI set, and not "", "0" or "false") every SKIP is a FAIL, except
# the one agreed skip for real meshes that are not there:
#   SKIP <name>: no ../shared/data: <path> is absent
# (check.h SKIP_NO_DATA, daemon_util/mkd.py skip_no_data). Such a line is a
# FAIL in any run when <path> does exist: a test may not call present data
# absent.
B=${1:-build}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
export MESHIK_BUILD=$(cd "$ROOT" && cd "$B" && pwd)
export MESHIK_ROOT=$ROOT
export MESHIK_DATA=${MESHIK_DATA:-$ROOT/../shared/data}
mkdir -p "$ROOT/tests/artifacts"
LOG=$ROOT/tests/artifacts/test.log
: > "$LOG"
: > "$LOG.stderr"
OUT=$(mktemp "${TMPDIR:-/tmp}/meshik-run.XXXXXX")
case "${CI:-}" in "" | 0 | false) STRICT=0 ;; *) STRICT=1 ;; esac
# Time limits by kind, in seconds (each about 10x its slowest member's time
# under load; the sanitizer pass runs the whole suite again).
TIMEOUT_UNIT=600
TIMEOUT_INTEGRATION=1200
TIMEOUT_SANITIZERS=3600
pass=0; fail=0; skip=0
child=
trap '[ -n "$child" ] && kill -TERM -- "-$child" 2>/dev/null; rm -f "$OUT"; exit 130' INT TERM

# judge NAME RC LIMIT TIMEDOUT < output: prints the counted lines (SKIPs
# rewritten under CI, the runner's own FAILs added) and sets p f s.
judge() {
	local name=$1 rc=$2 limit=$3 timedout=$4 line why path
	p=0; f=0; s=0
	while IFS= read -r line; do
		case "$line" in
		"PASS "*) p=$((p + 1)) ;;
		"FAIL "*) f=$((f + 1)) ;;
		"SKIP "*)
			why=${line#SKIP }
			if [[ "$why" =~ :\ no\ \.\./shared/data:\ (.*)\ is\ absent$ ]]; then
				path=${BASH_REMATCH[1]}
				if [ -e "$path" ]; then
					line="FAIL $why (but $path exists: the skip hides a failure)"
					f=$((f + 1))
				else
					s=$((s + 1))
				fi
			elif [ "$STRICT" = 1 ]; then
				line="FAIL $why (a SKIP under CI, where only a missing ../shared/data may skip)"
				f=$((f + 1))
			else
				s=$((s + 1))
			fi
			;;
		*) continue ;;
		esac
		printf '%s\n' "$line"
	done
	if [ "$timedout" = 1 ]; then
		echo "FAIL $name: timed out after ${limit} s, its kind's limit (killed with its process group; output so far in tests/artifacts/test.log)"
		f=$((f + 1))
	elif [ "$rc" != 0 ] && [ "$f" = 0 ]; then
		echo "FAIL $name: exited with status $rc (see tests/artifacts/test.log.stderr)"
		f=1
	elif [ "$rc" = 0 ] && [ $((p + f + s)) = 0 ]; then
		echo "FAIL $name: exited 0 but printed no PASS, FAIL or SKIP line"
		f=1
	fi
}

run_one() { # limit name command...
	local limit=${MESHIK_TEST_TIMEOUT:-$1} name=$2; shift 2
	local rc t0 t1 counted timedout
	t0=$(date +%s.%N)
	timeout --kill-after=10 "$limit" "$@" > "$OUT" 2>>"$LOG.stderr" &
	child=$!
	wait "$child"
	rc=$?
	child=
	t1=$(date +%s.%N)
	cat "$OUT" >> "$LOG"
	# timeout(1) exits 124 (137 after --kill-after); a program's own 124 is no timeout
	timedout=$(awk "BEGIN{print (($rc == 124 || $rc == 137) && $t1 - $t0 >= $limit) ? 1 : 0}")
	counted=$(judge "$name" "$rc" "$limit" "$timedout" < "$OUT"; echo "$p $f $s")
	printf '%s\n' "$counted" | sed '$d'
	printf '%s\n' "$counted" | sed '$d' | grep -vxF -f "$OUT" >> "$LOG" # the runner's own lines
	read -r p f s <<< "$(printf '%s\n' "$counted" | tail -1)"
	pass=$((pass + p)); fail=$((fail + f)); skip=$((skip + s))
	printf "# %s: %d passed, %d failed, %d skipped (%ss)\n" "$name" "$p" "$f" "$s" "$(awk "BEGIN{printf \"%.1f\", $t1 - $t0}")"
}

units=0
for t in "$MESHIK_BUILD"/tests/test_*; do
	[ -x "$t" ] || continue
	units=$((units + 1))
	run_one "$TIMEOUT_UNIT" "$(basename "$t")" "$t"
done
if [ "$units" = 0 ]; then
	echo "FAIL unit tests: $MESHIK_BUILD/tests holds no test_* program (build first: make)"
	fail=$((fail + 1))
fi
integrations=0
for t in "$ROOT"/tests/integration/*; do
	n=$(basename "$t")
	limit=$TIMEOUT_INTEGRATION
	[ "$n" = test_sanitizers.sh ] && limit=$TIMEOUT_SANITIZERS
	case "$t" in
	*.sh)  run_one "$limit" "$n" bash "$t" ;;
	*.py)  run_one "$limit" "$n" /usr/bin/python3 "$t" ;;
	*.mjs) run_one "$limit" "$n" node "$t" ;;
	*) continue ;;
	esac
	integrations=$((integrations + 1))
done
if [ "$integrations" = 0 ]; then
	echo "FAIL integration tests: $ROOT/tests/integration holds no *.sh, *.py or *.mjs test"
	fail=$((fail + 1))
fi
rm -f "$OUT"
echo "$pass passed, $fail failed, $skip skipped"
[ "$fail" = 0 ]
