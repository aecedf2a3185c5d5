# fuzz_common.sh - sourced by tests/integration/fuzz_*.sh: the pieces every
# libFuzzer script shares, so that each target is built, run, bounded and
# reported the same way.
#
#   fuzz_init NAME         sets ROOT, B, ART (tests/artifacts/fuzz), CLANG,
#                          FUZZ_CFLAGS; prints "SKIP NAME: ..." and returns 1
#                          when clang or its libFuzzer runtime is missing
#   fuzz_run LABEL BIN SECS CORPUS [DIR...]
#                          regression pass first (the seeds and every DIR,
#                          e.g. tests/fuzz/regress/<target>, each input run
#                          once), then fuzzing for SECS seconds into CORPUS
#                          (kept in $B/fuzz/<target>/corpus between runs, so
#                          `make fuzz` builds on what `make test` found).
#                          Prints one PASS/FAIL line with the inputs run,
#                          exec/s and coverage (libFuzzer's cov: edges and
#                          ft: features); a crash, leak, OOM or timeout
#                          input is saved as ART/LABEL/<kind>-<sha1> and
#                          named in the FAIL line (add it to
#                          tests/fuzz/regress/<target>/ once fixed).
#
# FUZZ_SECONDS overrides every target's time (make fuzz sets 300);
# FUZZ_MAX_LEN the longest input (default 4096).
fuzz_init() {
	local name=$1
	ROOT=${MESHIK_ROOT:-$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)}
	B=${MESHIK_BUILD:-$ROOT/build}
	ART=$ROOT/tests/artifacts/fuzz
	mkdir -p "$ART" "$B/fuzz"
	CLANG=$(command -v clang || command -v clang-14)
	if [ -z "$CLANG" ]; then
		echo "SKIP $name: clang not installed (Debian clang, libclang-rt-14-dev)"
		return 1
	fi
	local probe=$B/fuzz/probe_$$
	printf 'int LLVMFuzzerTestOneInput(const unsigned char *d, unsigned long n) { (void)d; (void)n; return 0; }\n' >"$probe.c"
	if ! "$CLANG" -fsanitize=fuzzer "$probe.c" -o "$probe" 2>"$probe.log"; then
		echo "SKIP $name: clang has no libFuzzer runtime (install libclang-rt-14-dev): $(head -c 200 "$probe.log" | tr '\n' ' ')"
		rm -f "$probe" "$probe.c" "$probe.log"
		return 1
	fi
	rm -f "$probe" "$probe.c" "$probe.log"
	FUZZ_CFLAGS="-std=c11 -D_GNU_SOURCE -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
	return 0
}

fuzz_run() {
	local label=$1 bin=$2 secs=$3 corpus=$4
	shift 4
	local crashdir=$ART/$label log=$B/fuzz/$label.log
	local dirs=()
	for d in "$@"; do [ -d "$d" ] && dirs+=("$d"); done
	mkdir -p "$corpus" "$crashdir"
	# 1. every seed and regression input once (a deterministic check)
	if ! "$bin" -runs=0 -rss_limit_mb=2048 -timeout=10 -artifact_prefix="$crashdir/" \
		"$corpus" "${dirs[@]}" >"$log.regress" 2>&1; then
		echo "FAIL $label: a seed or regression input fails: $(grep -m1 -E 'ERROR|SUMMARY|deadly|Running' "$log.regress"); artifact $(ls -t "$crashdir" | head -1)"
		return 1
	fi
	local nreg
	nreg=$(grep -o 'INITED.* corp: [0-9]*' "$log.regress" | head -1 | grep -o '[0-9]*$')
	# 2. fuzzing, bounded by -max_total_time (timeout is the safety net for a hang)
	timeout $((secs + 60)) "$bin" -max_total_time="$secs" -max_len="${FUZZ_MAX_LEN:-4096}" -rss_limit_mb=2048 \
		-timeout=10 -print_final_stats=1 -artifact_prefix="$crashdir/" "$corpus" "${dirs[@]}" \
		>"$log" 2>&1
	local rc=$? runs eps cov ft crash
	runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$')
	eps=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$')
	cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*')
	ft=$(grep -o 'ft: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*')
	cp "$log" "$ART/$label.log" 2>/dev/null
	if [ "$rc" = 0 ]; then
		echo "PASS $label: ${runs:-?} inputs in ${secs}s (${eps:-?} exec/s), cov ${cov:-?} edges, ft ${ft:-?}, corpus $(ls "$corpus" | wc -l), no crash/leak/timeout (seeds, regressions and kept corpus replayed first: ${nreg:-?} of them add coverage)"
		return 0
	fi
	crash=$(ls -t "$crashdir" 2>/dev/null | grep -E '^(crash|leak|oom|timeout|slow-unit)-' | head -1)
	echo "FAIL $label: fuzzer exited $rc after ${runs:-?} inputs; artifact ${crash:+$crashdir/$crash}; $(grep -m1 -E 'ERROR|runtime error|SUMMARY|deadly' "$log")"
	return 1
}
