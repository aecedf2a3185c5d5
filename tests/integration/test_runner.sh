#!/bin/bash
# test_runner.sh - tests/run.sh's count can be trusted: the runner itself is
# run on small fake trees (a copy of run.sh, fake build/tests programs and
# tests/integration scripts) and its last line and FAIL lines are checked:
#   - a program that hangs is killed at its time limit, with its children,
#     and named in a FAIL line;
#   - an empty build/tests is a failure;
#   - exit 0 with no PASS/FAIL/SKIP line is a failure; so is a non-zero exit
#     without a FAIL line;
#   - under CI=true a SKIP is a FAIL, except "no ../shared/data: P is absent"
#     when P is really absent; that form is a FAIL in any run when P exists;
#     CI=false and an unset CI keep SKIPs as skips.
# Takes about 5 s.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
fails=0
check() { # name ok why
	if [ "$2" = 1 ]; then echo "PASS runner_$1"; else echo "FAIL runner_$1: $3"; fails=$((fails + 1)); fi
}

# tree NAME UNIT_BODY INTEGRATION_BODY: a fake project; an empty body leaves
# that directory empty.
tree() {
	local r=$T/$1
	mkdir -p "$r/tests/integration" "$r/build/tests"
	cp "$ROOT/tests/run.sh" "$r/tests/run.sh"
	if [ -n "$2" ]; then printf '#!/bin/bash\n%s\n' "$2" > "$r/build/tests/test_fake"; chmod +x "$r/build/tests/test_fake"; fi
	if [ -n "$3" ]; then printf '%s\n' "$3" > "$r/tests/integration/fake.sh"; fi
}
# runs NAME [ENV...]: runs the tree's runner; sets out (stdout) and rc.
runs() {
	local r=$T/$1; shift
	out=$(cd "$r" && env -u CI MESHIK_DATA="$T/data" "$@" bash tests/run.sh build 2>&1)
	rc=$?
}
last() { printf '%s\n' "$out" | tail -1; }
has() { printf '%s\n' "$out" | grep -q -- "$1" && echo 1 || echo 0; }

tree ok 'echo "PASS a"' 'echo "PASS b"'
runs ok
check green "$([ "$(last)" = "2 passed, 0 failed, 0 skipped" ] && [ $rc = 0 ] && echo 1)" "rc $rc: $(last)"

tree hang 'echo "PASS before"; (sleep 60; touch '"$T"'/orphan) & echo $! > '"$T"'/child; sleep 60' 'echo "PASS b"'
t0=$(date +%s)
runs hang MESHIK_TEST_TIMEOUT=2
t1=$(date +%s)
sleep 0.3
alive=0 # (a zombie not yet reaped by its new parent is dead)
case "$(ps -o stat= -p "$(cat "$T/child" 2>/dev/null)" 2>/dev/null)" in "" | Z*) ;; *) alive=1 ;; esac
check timeout_named "$([ $rc != 0 ] && [ "$(has '^FAIL test_fake: timed out after 2 s')" = 1 ] && [ "$(last)" = "2 passed, 1 failed, 0 skipped" ] && echo 1)" \
	"rc $rc: $(printf '%s\n' "$out" | grep -v '^#' | tr '\n' '|')"
check timeout_kills_children "$([ $alive = 0 ] && [ $((t1 - t0)) -lt 30 ] && echo 1)" "child alive $alive after $((t1 - t0)) s"

tree nounit '' 'echo "PASS b"'
runs nounit
check no_unit_test_fails "$([ $rc != 0 ] && [ "$(has '^FAIL unit tests: .* holds no test_\* program')" = 1 ] && [ "$(last)" = "1 passed, 1 failed, 0 skipped" ] && echo 1)" "rc $rc: $(last)"

tree silent 'exit 0' 'echo "PASS b"'
runs silent
check silent_exit_0_fails "$([ $rc != 0 ] && [ "$(has '^FAIL test_fake: exited 0 but printed no PASS')" = 1 ] && [ "$(last)" = "1 passed, 1 failed, 0 skipped" ] && echo 1)" "rc $rc: $(last)"

tree crash 'echo "PASS a"; exit 3' 'echo "PASS b"'
runs crash
check crash_fails "$([ $rc != 0 ] && [ "$(has '^FAIL test_fake: exited with status 3')" = 1 ] && [ "$(last)" = "2 passed, 1 failed, 0 skipped" ] && echo 1)" "rc $rc: $(last)"

mkdir -p "$T/data/present"
tree skips 'echo "PASS a"; echo "SKIP tool: draco_encoder is not installed"; echo "SKIP lion: no ../shared/data: '"$T"'/data/lion is absent"' 'echo "PASS b"'
runs skips
check skip_counted_outside_ci "$([ $rc = 0 ] && [ "$(last)" = "2 passed, 0 failed, 2 skipped" ] && echo 1)" "rc $rc: $(last)"
runs skips CI=false
check skip_counted_ci_false "$([ $rc = 0 ] && [ "$(last)" = "2 passed, 0 failed, 2 skipped" ] && echo 1)" "rc $rc: $(last)"
runs skips CI=true
check ci_skip_is_fail "$([ $rc != 0 ] && [ "$(has '^FAIL tool: draco_encoder is not installed (a SKIP under CI')" = 1 ] && [ "$(last)" = "2 passed, 1 failed, 1 skipped" ] && echo 1)" "rc $rc: $(last)"

tree data 'echo "PASS a"; echo "SKIP horse: no ../shared/data: '"$T"'/data/present is absent"' 'echo "PASS b"'
runs data
check present_data_skip_fails "$([ $rc != 0 ] && [ "$(has "^FAIL horse: no ../shared/data: .* (but $T/data/present exists")" = 1 ] && [ "$(last)" = "2 passed, 1 failed, 0 skipped" ] && echo 1)" "rc $rc: $(last)"

[ $fails = 0 ]
