#!/bin/bash
# test_sanitizers.sh - the suite's C code again under ASan + UBSan (+ LSan).
#
# Builds `make san` (build-san/, -O1 -fsanitize=address,undefined), then
# runs every unit test program and the daemon's HTTP and WebSocket tests
# against build-san/meshikd. Every sanitizer report goes to a log file
# (ASAN_OPTIONS/UBSAN_OPTIONS log_path); a program passes when its own
# checks pass AND no report was written. One PASS/FAIL line per program:
# the checks themselves are already counted by the normal run.
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
cd "$ROOT" || exit 1
ART=$ROOT/tests/artifacts/sanitizers
rm -rf "$ART"; mkdir -p "$ART"
if ! make --no-print-directory san > "$ART/build.log" 2>&1; then
	echo "FAIL sanitizer build: make san failed (tests/artifacts/sanitizers/build.log: $(grep -m1 -E 'error' "$ART/build.log"))"
	exit 1
fi
SAN=$ROOT/build-san
export ASAN_OPTIONS="log_path=$ART/asan:detect_leaks=1:halt_on_error=1"
export UBSAN_OPTIONS="log_path=$ART/ubsan:print_stacktrace=1:halt_on_error=1"
reports() { ls "$ART"/asan.* "$ART"/ubsan.* 2>/dev/null | wc -l; }
run() { # name, command...
	local name=$1; shift
	local before after out rc
	before=$(reports)
	out=$("$@" 2>"$ART/$name.stderr")
	rc=$?
	after=$(reports)
	printf '%s\n' "$out" > "$ART/$name.out"
	local fails=$(printf '%s\n' "$out" | grep -c '^FAIL ')
	local passes=$(printf '%s\n' "$out" | grep -c '^PASS ')
	if [ "$after" != "$before" ]; then
		local f=$(ls -t "$ART"/asan.* "$ART"/ubsan.* 2>/dev/null | head -1)
		echo "FAIL sanitizers: $name: a sanitizer report ($(basename "$f")): $(grep -m1 -E 'ERROR|runtime error|SUMMARY' "$f")"
	elif [ "$rc" != 0 ] || [ "$fails" != 0 ]; then
		echo "FAIL sanitizers: $name: exit $rc, $fails failed checks (tests/artifacts/sanitizers/$name.out)"
	else
		echo "PASS sanitizers: $name ($passes checks, no report)"
	fi
}
for t in "$SAN"/tests/test_*; do
	[ -x "$t" ] || continue
	run "$(basename "$t")" "$t"
done
for t in test_daemon_http.py test_daemon_ws.py; do
	[ -f "$ROOT/tests/integration/$t" ] || continue
	run "$t" env MESHIK_BUILD="$SAN" /usr/bin/python3 "$ROOT/tests/integration/$t"
done
