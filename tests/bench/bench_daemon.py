#!/usr/bin/python3
"""meshikd benchmarks (issue 3), reported, not asserted. Run by
tests/bench/bench_daemon.sh from `make bench`; needs ../shared/data/horse.

Horse, poses 01..04 as examples, 12 handles (vertices spread over the
index range, targets taken from pose 05). A drag moves the targets a
little each update. Figures:
  - latency p50/p99 of a handle update answered with positions: HTTP
    keep-alive JSON, HTTP float32, WebSocket float32 and quant16;
  - beside it, the bare library solve of the same update (solve_ms, the
    wall time of meshik_solver_solve inside the daemon) and the transport
    overhead (round trip minus solve) per update;
  - solved frames per second one dragging client sustains over WebSocket;
  - sessions per second created on a cached model, memory per session.
Writes tests/artifacts/bench/daemon.json and prints a table.
"""
import asyncio
import http.client
import json
import os
import struct
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration", "daemon_util"))
import mkd  # noqa: E402


def pct(v, p):
    v = sorted(v)
    return v[min(len(v) - 1, int(p / 100.0 * len(v)))] if v else float("nan")


def main():
    horse = os.path.join(mkd.DATA, "horse")
    if not os.path.exists(os.path.join(horse, "reference.obj")):
        print("bench_daemon: %s missing, skipped" % horse)
        return
    try:
        import websockets
    except ImportError:
        websockets = None
    ref = os.path.join(horse, "reference.obj")
    ex = [os.path.join(horse, "poses", "%02d.obj" % i) for i in range(1, 5)]
    target_pose = mkd.read_obj_positions(os.path.join(horse, "poses", "05.obj"))
    refpos = mkd.read_obj_positions(ref)
    nv = len(refpos) // 3
    hv = [int(i * (nv - 1) / 11) for i in range(12)]
    d = mkd.start("--quiet", "--max-body-mb", "256")
    fields = [("name", None, None, b"horse"), ("reference", "reference.obj", None, open(ref, "rb").read())] + \
             [("example", os.path.basename(e), None, open(e, "rb").read()) for e in ex]
    body, ctype = mkd.multipart(fields)
    t0 = time.time()
    st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    upload_s = time.time() - t0
    assert st == 201, (st, m)

    def handles(k):
        # interpolate reference -> pose 05, a small step per update (a drag)
        t = 0.5 + 0.4 * ((k % 40) / 40.0)
        return [{"vertex": v, "position": [refpos[3 * v + c] + t * (target_pose[3 * v + c] - refpos[3 * v + c]) for c in range(3)]}
                for v in hv]

    res = {"mesh": "horse", "vertices": nv, "examples": len(ex), "handles": len(hv),
           "model_upload_s": upload_s, "preprocess_ms": m["preprocess_ms"]}
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    auth = {"Authorization": "Bearer " + s["token"]}
    c = d.conn(120)
    d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": handles(0)}, auth, conn=c)  # factorize once
    N = int(os.environ.get("MESHIK_BENCH_N", "100"))
    for label, accept in (("http_json", None), ("http_float32", "application/octet-stream")):
        rt, sv = [], []
        for k in range(1, N + 1):
            h = dict(auth)
            if accept:
                h["Accept"] = accept
            t0 = time.perf_counter()
            st, hh, data = d.request("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": k, "handles": handles(k)}, h, conn=c)
            rt.append((time.perf_counter() - t0) * 1000)
            sv.append(float(hh["x-meshik-solve-ms"]) if accept else json.loads(data)["solve_ms"])
        over = [a - b for a, b in zip(rt, sv)]
        res[label] = {"p50_ms": pct(rt, 50), "p99_ms": pct(rt, 99), "solve_p50_ms": pct(sv, 50),
                      "overhead_p50_ms": pct(over, 50), "overhead_p99_ms": pct(over, 99), "bytes": len(data)}
    c.close()

    async def ws_bench(fmt):
        url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&format=%s" % (d.port, s["id"], s["token"], fmt)
        async with websockets.connect(url, ping_interval=None, max_size=2 ** 26) as ws:
            await ws.recv()
            await ws.recv()
            rt, sv = [], []
            nbytes = 0
            for k in range(1, N + 1):
                t0 = time.perf_counter()
                await ws.send(json.dumps({"type": "update", "seq": k, "set": handles(k)}))
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, str):
                        j = json.loads(msg)
                        if j["type"] == "solved" and j["seq"] == k:
                            b = await ws.recv()
                            nbytes = len(b)
                            break
                rt.append((time.perf_counter() - t0) * 1000)
                sv.append(j["solve_ms"])
            over = [a - b for a, b in zip(rt, sv)]
            out = {"p50_ms": pct(rt, 50), "p99_ms": pct(rt, 99), "solve_p50_ms": pct(sv, 50),
                   "overhead_p50_ms": pct(over, 50), "overhead_p99_ms": pct(over, 99), "frame_bytes": nbytes}
            # throughput: keep two updates in flight for 5 s (coalescing absorbs the rest)
            frames = 0
            k = 10000
            t_end = time.time() + 5
            inflight = 0
            while time.time() < t_end:
                while inflight < 2:
                    k += 1
                    await ws.send(json.dumps({"type": "update", "seq": k, "set": handles(k)}))
                    inflight += 1
                msg = await ws.recv()
                if isinstance(msg, str) and json.loads(msg)["type"] == "solved":
                    frames += 1
                    inflight = max(0, k - json.loads(msg)["seq"])
            out["frames_per_s"] = frames / 5.0
            return out

    if websockets:
        for fmt in ("float32", "quant16"):
            res["ws_" + fmt] = asyncio.run(ws_bench(fmt))

    # the same drag with Node's ws client (tests/js/ws), if installed
    node_ws = os.path.join(mkd.ROOT, "tests", "js", "ws", "node_modules", "ws")
    if os.path.isdir(node_ws):
        import subprocess
        import tempfile
        uf = os.path.join(tempfile.mkdtemp(prefix="meshikd-bench-"), "updates.json")
        with open(uf, "w") as f:
            json.dump([handles(k) for k in range(1, N + 1)], f)
        r = subprocess.run(["node", os.path.join(mkd.ROOT, "tests", "js", "ws", "drag.mjs"), str(d.port), s["id"],
                            s["token"], uf], stdout=subprocess.PIPE, timeout=600)
        if r.returncode == 0:
            j = json.loads(r.stdout.decode().strip().splitlines()[-1])
            over = [a - b for a, b in zip(j["rt"], j["solve"])]
            res["ws_float32_node"] = {"p50_ms": pct(j["rt"], 50), "p99_ms": pct(j["rt"], 99),
                                      "solve_p50_ms": pct(j["solve"], 50), "overhead_p50_ms": pct(over, 50),
                                      "overhead_p99_ms": pct(over, 99)}

    # sessions per second on the cached model; memory per session
    before = d.metrics()
    c = d.conn(120)
    t0 = time.time()
    made = []
    for _ in range(500):
        st, x = d.json("POST", "/v1/sessions", {"model": m["id"]}, conn=c)
        if st != 201:
            break
        made.append(x)
    res["sessions_per_s"] = len(made) / (time.time() - t0)
    mid = d.metrics()
    for x in made[:100]:
        d.json("PUT", "/v1/sessions/%s/handles" % x["id"], {"handles": handles(1)}, {"Authorization": "Bearer " + x["token"]}, conn=c)
    after = d.metrics()
    c.close()
    res["idle_sessions_held"] = len(made)
    res["memory_per_idle_session_kb"] = (mid["meshikd_resident_memory_bytes"] - before["meshikd_resident_memory_bytes"]) / max(1, len(made)) / 1024
    res["memory_per_posed_session_kb"] = (after["meshikd_resident_memory_bytes"] - mid["meshikd_resident_memory_bytes"]) / 100 / 1024
    res["cache_hits_for_100_posed_sessions"] = after["meshikd_cache_hits_total"] - mid["meshikd_cache_hits_total"]
    res["healthy_after"] = d.healthy()
    d.stop()

    out_dir = os.path.join(mkd.ROOT, "tests", "artifacts", "bench")
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "daemon.json"), "w") as f:
        json.dump(res, f, indent=1)
    print("meshikd on the horse (%d vertices, %d examples, %d handles), %d updates per row" % (nv, len(ex), len(hv), N))
    print("%-16s %9s %9s %12s %14s %14s %9s" % ("transport", "p50 ms", "p99 ms", "solve p50", "overhead p50", "overhead p99", "frames/s"))
    for label in ("http_json", "http_float32", "ws_float32", "ws_quant16", "ws_float32_node"):
        r = res.get(label)
        if r:
            print("%-16s %9.2f %9.2f %12.2f %14.2f %14.2f %9s" % (label, r["p50_ms"], r["p99_ms"], r["solve_p50_ms"],
                                                                 r["overhead_p50_ms"], r["overhead_p99_ms"],
                                                                 "%.0f" % r["frames_per_s"] if "frames_per_s" in r else "-"))
    print("sessions created per second on a cached model: %.0f; %d idle sessions held; memory per idle session %.0f KiB, "
          "per posed session %.0f KiB; model upload + preprocessing %.2f s" %
          (res["sessions_per_s"], res["idle_sessions_held"], res["memory_per_idle_session_kb"],
           res["memory_per_posed_session_kb"], upload_s))
    print("overhead = round trip - the solver's own solve time (what the daemon and the transport add); "
          "frames/s = solved frames a client streaming updates as fast as it can receives")


if __name__ == "__main__":
    main()
