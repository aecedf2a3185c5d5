#!/usr/bin/python3
"""Reduced models against the CHOLMOD floor and the exact solve, reported,
not asserted (the acceptance of "Reduced models"). Run by
tests/bench/bench_reduced.sh, which builds the floor and starts meshikd:

  bench_reduced.py URL FLOOR DRAG_PY DATA_DIR OUT_JSON

In one run, one thing at a time, with the 12 handles of bench_floor.py
(vertices spread evenly over the index range):
  - frame: ../shared/bench/drag.py ... 24 reduced on the horse and the
    elephant (4 examples; median server solve_ms of the drag frames), the
    same with nonlinear (the exact frame, as bench_floor.py times it), and
    floor.c's solve3 on the elephant. Targets: elephant frame <= 0.25 x
    elephant floor solve3, and <= 2 x the horse frame.
  - accuracy: drag.py's drag (the cold pose at pose 05's handles, then 24
    steps of handle 0) replayed in two sessions of one model, nonlinear and
    reduced (default B); per pose the mean vertex distance over the
    reference's bounding-box diagonal, then the mean and the worst over the
    poses. Target: mean <= 0.005 on the horse (4) and the elephant (4, 10).
  - build: the elephant with 10 examples, the reduced model's build_ms
    (model summary) over the model's preprocess_ms. Target <= 5.
  - the trade-off on the horse (4) and the elephant (4): B against fit
    error, pose difference,
    build time and the replay's median frame (server solve_ms).
Prints the date and load first, the tables at the end; raw figures to OUT_JSON.
"""
import json
import math
import os
import statistics
import subprocess
import sys
import time
import urllib.request

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration", "daemon_util"))
import mkd  # noqa: E402

DEFAULT_B = 60
STEPS = 24


def loadavg():
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "?"


def read_obj(path):
    v, f = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                v += [float(x) for x in line.split()[1:4]]
            elif line.startswith("f "):
                f += [int(t.split("/")[0]) - 1 for t in line.split()[1:4]]
    return v, f


def handle_ids(nv):
    return list(range(0, nv, nv // 12))[:12]


def req(url, method="GET", body=None, token=None):
    r = urllib.request.Request(url, method=method, data=None if body is None else json.dumps(body).encode())
    r.add_header("Content-Type", "application/json")
    if token:
        r.add_header("Authorization", "Bearer " + token)
    with urllib.request.urlopen(r, timeout=1200) as a:
        return json.loads(a.read())


def run_json(cmd, timeout):
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout, text=True)
    except subprocess.TimeoutExpired:
        print("reduced bench: %s timed out" % " ".join(cmd[:4]), file=sys.stderr)
        return None
    lines = [l for l in p.stdout.splitlines() if l.strip()]
    if p.returncode != 0 or not lines:
        print("reduced bench: %s failed: %s" % (" ".join(cmd[:4]), p.stderr.strip()[-800:]), file=sys.stderr)
        return None
    return json.loads(lines[-1])


def have(data, mesh, ne):
    return os.path.exists(os.path.join(data, mesh, "poses", "%02d.obj" % max(ne, 5)))


def upload(url, data, mesh, ne):
    rv, rf = read_obj(os.path.join(data, mesh, "reference.obj"))
    ex = [{"positions": read_obj(os.path.join(data, mesh, "poses", "%02d.obj" % i))[0]} for i in range(1, ne + 1)]
    m = req(url + "/v1/models", "POST", {"name": mesh, "reference": {"positions": rv, "triangles": rf}, "examples": ex})
    return m, rv


def replay(url, data, mesh, ne, bones_list):
    """drag.py's drag in a nonlinear session and one reduced session per B."""
    m, rv = upload(url, data, mesh, ne)
    nv = len(rv) // 3
    hids = handle_ids(nv)
    tv = read_obj(os.path.join(data, mesh, "poses", "05.obj"))[0]
    hp = {h: tv[3 * h:3 * h + 3] for h in hids}
    diag = math.dist([min(rv[i::3]) for i in range(3)], [max(rv[i::3]) for i in range(3)])
    sess = [("nonlinear", None)] + [("reduced", b) for b in bones_list]
    opened = []
    for mode, b in sess:
        body = {"model": m["id"], "mode": mode}
        if b:
            body["bones"] = b
        opened.append(req(url + "/v1/sessions", "POST", body))
    start = list(hp[hids[0]])
    poses = {i: [] for i in range(len(sess))}
    ms = {i: [] for i in range(len(sess))}
    for k in range(STEPS + 1):
        if k:
            t = 0.1 * diag * math.sin(2 * math.pi * k / STEPS)
            hp[hids[0]] = [start[0] + t, start[1] + 0.5 * t, start[2]]
        handles = [{"vertex": v, "position": hp[v]} for v in hids]
        for i, s in enumerate(opened):
            r = req(url + "/v1/sessions/%s/handles" % s["id"], "PUT", {"seq": k + 1, "handles": handles}, s["token"])
            poses[i].append(r["positions"])
            ms[i].append(r.get("stats", {}).get("solve_ms", r.get("solve_ms", float("nan"))))
    summary = req(url + "/v1/models/%s" % m["id"])
    red = {x["bones"]: x for x in summary.get("reduced", [])}
    rows = []
    for i, (mode, b) in enumerate(sess):
        if mode == "nonlinear":
            continue
        diffs = []
        for a, e in zip(poses[i], poses[0]):
            s = 0.0
            for v in range(nv):
                s += math.dist(a[3 * v:3 * v + 3], e[3 * v:3 * v + 3])
            diffs.append(s / nv / diag)
        info = red.get(b, {})
        rows.append({"mesh": mesh, "examples": ne, "bones": b, "diff_mean": statistics.mean(diffs),
                     "diff_max": max(diffs), "diffs": diffs, "fit_error": info.get("fit_error"),
                     "bones_kept": info.get("bones_kept"), "proxies": info.get("proxies"),
                     "build_ms": info.get("build_ms"), "preprocess_ms": summary.get("preprocess_ms"),
                     "frame_ms": statistics.median(ms[i][5:]), "nonlinear_frame_ms": statistics.median(ms[0][5:]),
                     "cold_ms": ms[i][0]})
    req(url + "/v1/models/%s" % m["id"], "DELETE") if False else None
    return rows


def main():
    url, floor, drag, data, out = sys.argv[1:6]
    t0 = time.time()
    res = {"date": time.strftime("%Y-%m-%d %H:%M:%S %z"), "loadavg_before": loadavg(), "cpus": os.cpu_count()}
    print("reduced bench: %s, load average %s before the run (%s CPUs, OPENBLAS_NUM_THREADS=%s)"
          % (res["date"], res["loadavg_before"], res["cpus"], os.environ.get("OPENBLAS_NUM_THREADS")), flush=True)
    # frames through drag.py, and the floor
    res["frames"] = {}
    for mesh in ("horse", "elephant"):
        if not have(data, mesh, 4):
            res["frames"][mesh] = {"skipped": "%s lacks %s" % (data, mesh)}
            continue
        nv = len(read_obj(os.path.join(data, mesh, "reference.obj"))[0]) // 3
        hs = ",".join(map(str, handle_ids(nv)))
        print("reduced bench: drag.py %s reduced ..." % mesh, file=sys.stderr, flush=True)
        dr = run_json([sys.executable, drag, url, data, mesh, "4", hs, str(STEPS), "reduced"], 1200)
        # the exact frame as bench_floor.py times it (drag.py, nonlinear), in this run: the replay's exact
        # frames below are the same drag and the same server solve_ms, but taken between the reduced
        # sessions' frames, so they are quoted against this one
        ex = run_json([sys.executable, drag, url, data, mesh, "4", hs, str(STEPS), "nonlinear"], 1200)
        fl = run_json([floor, os.path.join(data, mesh, "reference.obj"), "4", hs], 600)
        res["frames"][mesh] = {"drag": dr, "exact": ex, "floor": fl}
    # accuracy, build and the B table
    res["accuracy"] = []
    for mesh, ne, bl in (("horse", 4, [15, 30, 45, DEFAULT_B, 120]), ("elephant", 4, [30, 45, DEFAULT_B]),
                         ("elephant", 10, [DEFAULT_B])):
        if not have(data, mesh, ne):
            res["accuracy"].append({"mesh": mesh, "examples": ne, "skipped": True})
            continue
        print("reduced bench: replay %s ne=%d B=%s ..." % (mesh, ne, bl), file=sys.stderr, flush=True)
        res["accuracy"] += replay(url, data, mesh, ne, bl)
    res["loadavg_after"] = loadavg()
    res["seconds"] = round(time.time() - t0, 1)
    with open(out, "w") as f:
        json.dump(res, f, indent=1)
    report(res, out)


def report(res, out):
    print()
    print("reduced drag frames (drag.py ... 24 reduced, 4 examples, 12 handles; median server solve_ms) vs the floor")
    fr = res["frames"]
    ok = all("drag" in fr.get(m, {}) and fr[m]["drag"] and fr[m]["floor"] for m in ("horse", "elephant"))
    for m in ("horse", "elephant"):
        x = fr.get(m, {})
        if not x.get("drag") or not x.get("floor"):
            print(f"  {m:9} {x.get('skipped', 'failed (see above)')}")
            continue
        print(f"  {m:9} frame {x['drag']['frame_ms']:7.3f} ms ({x['drag']['frame_iterations']:g} iterations, cold "
              f"{x['drag']['cold_ms']:.1f} ms) | floor solve3 {x['floor']['solve3_ms']:7.3f} ms, factor "
              f"{x['floor']['factor_ms']:.1f} ms")
        if x.get("exact"):
            print(f"  {'':9} exact (drag.py ... 24 nonlinear) frame {x['exact']['frame_ms']:7.3f} ms "
                  f"({x['exact']['frame_iterations']:g} iterations) = {x['exact']['frame_ms'] / x['drag']['frame_ms']:.1f} x "
                  f"the reduced frame")
    if ok:
        e, h = fr["elephant"], fr["horse"]
        r1 = e["drag"]["frame_ms"] / e["floor"]["solve3_ms"]
        r2 = e["drag"]["frame_ms"] / h["drag"]["frame_ms"]
        print(f"  elephant frame / elephant floor solve3 = {r1:.3f} (target <= 0.25) {'ok' if r1 <= 0.25 else 'over'}")
        print(f"  elephant frame / horse frame           = {r2:.3f} (target <= 2)    {'ok' if r2 <= 2 else 'over'}")
    print()
    print("accuracy: reduced vs exact nonlinear pose for the same handles along drag.py's drag (25 poses),")
    print(" mean vertex distance / bounding-box diagonal; B = bones asked (kept), proxies, fit error of the examples")
    print(f"  {'mesh':9} {'ne':>3} {'B':>9} {'proxies':>7} {'fit err':>8} {'diff mean':>9} {'diff max':>9} "
          f"{'build ms':>9} {'prep ms':>8} {'frame ms':>8} {'exact ms':>8} | target")
    for r in res["accuracy"]:
        if r.get("skipped"):
            print(f"  {r['mesh']:9} {r['examples']:3d} skipped (data absent)")
            continue
        tgt = ""
        if r["bones"] == DEFAULT_B:
            tgt = "diff <= 0.005 %s" % ("ok" if r["diff_mean"] <= 0.005 else "over")
        if r["mesh"] == "elephant" and r["examples"] == 10:
            b = r["build_ms"] / r["preprocess_ms"] if r.get("preprocess_ms") else float("nan")
            tgt += "; build/preprocess %.2f (<= 5) %s" % (b, "ok" if b <= 5 else "over")
        print(f"  {r['mesh']:9} {r['examples']:3d} {r['bones']:4d} ({r['bones_kept']:3d}) {r['proxies']:7d} "
              f"{r['fit_error']:8.5f} {r['diff_mean']:9.5f} {r['diff_max']:9.5f} {r['build_ms']:9.1f} "
              f"{r['preprocess_ms']:8.1f} {r['frame_ms']:8.3f} {r['nonlinear_frame_ms']:8.3f} | {tgt}")
    print("(frame ms here: median server solve_ms of the replay's frames 5..24, JSON answers; exact ms: the nonlinear session's,")
    print(" taken between the reduced sessions' frames of the same daemon; the exact drag.py frame above is timed alone)")
    print()
    print("reduced bench: load average %s after the run, %.0f s; raw figures in %s" % (res["loadavg_after"], res["seconds"], out))


main()
