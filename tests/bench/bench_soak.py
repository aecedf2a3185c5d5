#!/usr/bin/python3
"""Latency under the soak load (issue 6), reported, not asserted. Run by
tests/bench/bench_soak.sh from `make bench`.

The load of tests/integration/test_soak.py (run_soak(), shared): 50
WebSocket clients over 10 sessions streaming updates at 5/s each, plus two
wrk processes (GET endpoints; PUT handles on two other sessions), for
MESHIK_BENCH_SOAK_S seconds (default 60) after a 5 s warm-up, with
--data-dir and --fsync always as in the test; on the
generated bar of the test (978 vertices) and, when ../shared/data has it,
on the horse (8,431 vertices, 4 examples, 12 handles as bench_daemon).
Figures: WebSocket update -> solved latency (from sending a seq to the
`solved` answering it) p50/p90/p99/max, wrk latency distributions (GET and
PUT apart), requests per second, solves and coalesced updates, RSS growth
between the first and last windows. On the horse the load is more than two
cores can solve (10 sessions x 25 updates/s x ~20-40 ms a solve): updates
coalesce and the latency shows what a client then sees.
Writes tests/artifacts/bench/soak.json.
"""
import json
import os
import shutil
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "integration", "daemon_util"))
sys.path.insert(0, os.path.join(HERE, "..", "integration"))
import mkd  # noqa: E402
import test_soak  # noqa: E402


def main():
    if test_soak.websockets is None:
        print("bench_soak: python3-websockets is not installed, skipped")
        return
    duration = float(os.environ.get("MESHIK_BENCH_SOAK_S", "60"))
    tmp = tempfile.mkdtemp(prefix="meshikd-bench-soak-")
    models = [test_soak.bar_model(tmp)]
    horse = test_soak.horse_model(mkd.DATA)
    if horse:
        models.append(horse)
    if not shutil.which("wrk"):
        print("bench_soak: wrk is not installed (Debian package wrk, `make deps`): WebSocket figures only")
    rows = []
    for m in models:
        print("bench_soak: %s, %.0f s ..." % (m.name, duration), file=sys.stderr)
        d = mkd.start("--threads", "2", "--quiet", "--max-body-mb", "256",
                      "--data-dir", tempfile.mkdtemp(prefix="meshikd-bench-soak-data-"), "--fsync", "always")
        try:
            r = test_soak.run_soak(d, m, duration)
        except Exception as e:  # noqa: BLE001 - report, go on with the next mesh
            print("bench_soak: %s failed: %r" % (m.name, e))
            d.stop()
            continue
        r["healthy_after"] = d.healthy()
        d.stop()
        r.pop("wrk_raw", None)
        r.pop("session_list", None)
        rows.append(r)
    out_dir = os.path.join(mkd.ROOT, "tests", "artifacts", "bench")
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "soak.json"), "w") as f:
        json.dump(rows, f, indent=1)
    print("Latency under the soak load: 50 WebSocket clients over 10 sessions at 5 updates/s each + wrk "
          "(GET and PUT, 2 connections each, 10 ms apart), %.0f s after a 5 s warm-up, 2 solver threads, "
          "--data-dir with --fsync always" % duration)
    print("%-8s %6s %8s | %7s %7s %5s | %7s %7s %7s %8s | %13s %13s | %13s %13s | %6s" % (
        "mesh", "verts", "solve", "updates", "solves", "lost", "ws p50", "ws p90", "ws p99", "ws max",
        "GET p50/p99", "GET req/s", "PUT p50/p99", "PUT req/s", "RSS"))
    print("%-8s %6s %8s | %7s %7s %5s | %7s %7s %7s %8s | %13s %13s | %13s %13s | %6s" % (
        "", "", "ms", "", "", "", "ms", "ms", "ms", "ms", "ms", "", "ms", "", "growth"))
    for r in rows:
        def w(kind):
            x = (r.get("wrk_result") or {}).get(kind)
            if not x:
                return "-", "-"
            errs = x["connect"] + x["read"] + x["write"] + x["timeout"] + x["status"]
            return ("%.1f/%.1f" % (x["p50_us"] / 1e3, x["p99_us"] / 1e3),
                    "%.0f%s" % (x["requests"] / (x["duration_us"] / 1e6), " (%d err)" % errs if errs else ""))
        g, p = w("get"), w("put")
        print("%-8s %6d %8.2f | %7d %7d %5d | %7.1f %7.1f %7.1f %8.1f | %13s %13s | %13s %13s | %+5.1f%%" % (
            r["model"], r["vertices"], r["solve_mean_ms"], r["updates_sent"], r["solves"], len(r["lost"]),
            r["latency_p50_ms"], r["latency_p90_ms"], r["latency_p99_ms"], r["latency_max_ms"],
            g[0], g[1], p[0], p[1], 100 * r["rss_growth"]))
    if not horse:
        print("horse: %s missing, horse row skipped (the bar row ran)" % os.path.join(mkd.DATA, "horse"))
    print("solve = mean solve time in the daemon over the run (WebSocket and PUT solves); lost = clients whose last seq "
          "was not answered; ws = update -> solved latency of the answered seqs (coalesced ones are answered by a later "
          "solve); wrk latencies include the 2 connections' own queueing; RSS growth = mean of the last window over "
          "the first (20 s windows, thirds when shorter)")


if __name__ == "__main__":
    main()
