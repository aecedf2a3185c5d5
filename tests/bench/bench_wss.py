#!/usr/bin/python3
"""WSS against plain ws, measured in one run (issue 13, "WSS latency").

The client is the C library's engine-loop example (build/meshik-engine-loop:
60 Hz updates of one handle, latency = mkc_stream_update to the positions
frame whose seq reports it, on the stream thread), linear mode on the
generated demo bar (meshikd --demo, 494 vertices), so that the solve is a
small, equal share and the transport is what differs. Four paths, each run
ROUNDS times for SECONDS, interleaved (a slow moment of the shared machine
hits every path alike; meshikd's own TLS last in a round, as it keeps a
core busy for a while after its client is gone); a path's figure is the
median over its rounds:

  ws://  meshikd                       plain, the reference
  wss:// meshikd --tls-cert            libmicrohttpd's own TLS
  ws://  nginx -> meshikd              the proxy alone
  wss:// nginx (TLS) -> meshikd        TLS at nginx (README "TLS")

The goal: wss within 1 ms of plain ws at p50. The certificates are made
here with openssl; nginx is the configuration of docker/nginx.conf.template
(tests/integration/daemon_util/cluster.py, one replica). Needs nginx and
openssl (make deps); no ../shared/data.
"""
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration", "daemon_util"))
import cluster  # noqa: E402
import mkd  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration"))
from test_scaleout_tls import make_certs  # noqa: E402

LOOP = os.path.join(mkd.BUILD, "meshik-engine-loop")
ROUNDS = int(os.environ.get("BENCH_WSS_ROUNDS", "3"))
SECONDS = float(os.environ.get("BENCH_WSS_SECONDS", "3"))


def loop(url, ca):
    cmd = [LOOP, "--url", url, "--model", "demo-bar", "--mode", "linear", "--hz", "60", "--seconds", str(SECONDS)]
    if ca:
        cmd += ["--ca-file", ca]
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=SECONDS + 60)
    m = re.search(r"^engine-loop: (.*)$", r.stdout, re.M)
    if r.returncode or not m:
        raise RuntimeError("%s: status %d %s" % (url, r.returncode, r.stderr[-300:]))
    return {k: float(v) for k, v in re.findall(r"(\w+)=([0-9.]+)", m.group(1))}


def main():
    why = cluster.nginx_available()
    if why or not shutil.which("openssl") or not os.path.exists(LOOP):
        print("wss bench: skipped (%s)" % (why or "openssl or build/meshik-engine-loop missing"))
        return 0
    tmp = tempfile.mkdtemp(prefix="meshik-bench-wss-")
    try:
        ca, cert, key = make_certs(tmp)
        plain = mkd.start("--demo", "--quiet", "--threads", "1")
        own_tls = mkd.start("--demo", "--quiet", "--threads", "1", "--tls-cert", cert, "--tls-key", key)
        c = cluster.Cluster(1, daemon_args=["--demo", "--threads", "1"], tls=(cert, key), access_log=False)
        paths = [("ws://  meshikd", "http://127.0.0.1:%d" % plain.port, None),
                 ("wss:// meshikd --tls-cert (own TLS)", "https://127.0.0.1:%d" % own_tls.port, ca),
                 ("ws://  nginx -> meshikd", "http://127.0.0.1:%d" % c.lb.port, None),
                 ("wss:// nginx (TLS) -> meshikd", "https://127.0.0.1:%d" % c.tls_port, ca)]
        runs = {p[0]: [] for p in paths}
        # meshikd's own TLS last in each round, then a pause: its forwarding
        # thread may still be draining 4-byte records when the client is gone.
        order = [paths[0], paths[2], paths[3], paths[1]]
        for _ in range(ROUNDS):
            for name, url, cafile in order:
                runs[name].append(loop(url, cafile))
            time.sleep(1.0)
        c.close()
        plain.stop()
        own_tls.stop()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    med = {n: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for n, rs in runs.items()}
    # Paired: each round's p50 minus the plain ws p50 of the same round
    # (and of the same round through nginx), then the median over rounds.
    def paired(name, against):
        return statistics.median(a["p50_ms"] - b["p50_ms"] for a, b in zip(runs[name], runs[against]))
    ws, ws_lb = paths[0][0], paths[2][0]
    print("WSS against plain ws: update -> positions latency of meshik-engine-loop (C client, 60 Hz, linear,")
    print(" demo bar 494 vertices, one meshikd worker thread), median over %d interleaved rounds of %g s each"
          % (ROUNDS, SECONDS))
    print(" (p50 - ws: per round, this path's p50 minus plain ws's p50 of the same round; median over rounds)")
    print(f"{'path':38} | {'p50 ms':>7} {'p90 ms':>7} {'p99 ms':>7} | {'frames/s':>8} {'answered':>8} | {'p50 - ws':>8}")
    for name, _, _ in paths:
        m = med[name]
        print(f"{name:38} | {m['p50_ms']:7.2f} {m['p90_ms']:7.2f} {m['p99_ms']:7.2f} | {m['frames_hz']:8.1f} "
              f"{m['answered']:8.0f} | {paired(name, ws):+8.2f}")
    own, lb, tls_lb = paired(paths[1][0], ws), paired(paths[3][0], ws), paired(paths[3][0], ws_lb)
    verdict = lambda d: "met" if d <= 1 else "missed"  # noqa: E731
    print("goal: wss within 1 ms of plain ws at p50. meshikd's own TLS: %+.2f ms (%s); TLS at nginx: %+.2f ms (%s);"
          % (own, verdict(own), lb, verdict(lb)))
    print("      TLS at nginx against ws through the same nginx (the cost of TLS alone): %+.2f ms (%s)"
          % (tls_lb, verdict(tls_lb)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
