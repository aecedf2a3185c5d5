#!/usr/bin/python3
"""meshikd against the CHOLMOD floor, reported, not asserted (the acceptance
of "Solves at the CHOLMOD floor"). Run by tests/bench/bench_floor.sh, which
builds the floor program and starts the daemon:

  bench_floor.py URL FLOOR DRAG_PY DATA_DIR OUT_JSON

Every case runs ../shared/bench/drag.py against the daemon at URL and then
FLOOR (../shared/bench/floor.c) on the same mesh, the same number of
examples and the same 12 handles (vertices spread evenly over the index
range), one after the other, never at once, so the two figures of a ratio
come from the same machine state:
  - drag frame (nonlinear): median server solve_ms of a drag frame over
    floor solve3_ms (a solve with 3 right-hand sides, the least any exact
    solve of x, y and z needs). Target <= 3.
  - cold first pose (nonlinear): server solve_ms of the first PUT of a
    session (factorization and a converged solve) over floor factor_ms +
    10 x solve3_ms. Target <= 3.
  - the horse drag in linear mode, informational.
Then memory per session, in a fresh daemon each (started with mkd.py, so
the models and factors of the drag runs do not blur it): upload the mesh,
solve once in one session (model loaded, preprocessed, factored), read
meshikd_resident_memory_bytes from /metrics, open N more sessions, each
with its own handle set (the 12 handles shifted by k+1) and one PUT, read
it again: (after - before) / N. Target <= 4 MiB on the horse (4 examples,
20 sessions); the elephant (4 examples, 5 sessions) is informational.
Every /metrics line whose name contains "bytes" is printed before and
after. Prints the date and the load average first, a table at the end,
and writes every raw figure to OUT_JSON.
"""
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration", "daemon_util"))
import mkd  # noqa: E402

TARGET = 3.0
MEM_TARGET_MIB = 4.0
# (kind, mesh, examples, drag steps, mode); drag.py takes the frames after its first 4.
CASES = [
    ("drag", "horse", 4, 24, "nonlinear"),
    ("drag", "lion", 9, 24, "nonlinear"),
    ("drag", "elephant", 4, 24, "nonlinear"),
    ("cold", "horse", 10, 6, "nonlinear"),
    ("cold", "elephant", 10, 6, "nonlinear"),
    ("drag", "horse", 4, 24, "linear"),  # informational
]
MEMORY = [("horse", 4, 20, True), ("elephant", 4, 5, False)]  # mesh, examples, sessions, has a target


def loadavg():
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "?"


def vertex_count(data, mesh):
    with open(os.path.join(data, mesh, "reference.obj")) as f:
        return sum(1 for line in f if line.startswith("v "))


def handle_ids(nv):
    return list(range(0, nv, nv // 12))[:12]


def run_json(cmd, timeout):
    """Runs cmd, returns its last stdout line parsed as JSON, or None (saying why)."""
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout, text=True)
    except subprocess.TimeoutExpired:
        print("floor bench: %s timed out after %d s" % (" ".join(cmd[:4]), timeout), file=sys.stderr)
        return None
    lines = [l for l in p.stdout.splitlines() if l.strip()]
    if p.returncode != 0 or not lines:
        print("floor bench: %s failed (status %d): %s" % (" ".join(cmd[:4]), p.returncode, p.stderr.strip()[-800:]),
              file=sys.stderr)
        return None
    try:
        return json.loads(lines[-1])
    except ValueError:
        print("floor bench: %s printed no JSON: %s" % (" ".join(cmd[:4]), lines[-1][:200]), file=sys.stderr)
        return None


def run_case(url, floor, drag, data, kind, mesh, ne, steps, mode):
    row = {"kind": kind, "mesh": mesh, "examples": ne, "mode": mode, "steps": steps}
    ref = os.path.join(data, mesh, "reference.obj")
    if not os.path.exists(ref) or not os.path.exists(os.path.join(data, mesh, "poses", "%02d.obj" % max(ne, 5))):
        row["skipped"] = "%s/%s lacks the reference or %d poses" % (data, mesh, max(ne, 5))
        print("floor bench: " + row["skipped"] + ", skipped", file=sys.stderr)
        return row
    hids = handle_ids(vertex_count(data, mesh))
    hs = ",".join(map(str, hids))
    row["handles"] = hids
    print("floor bench: %s %s ne=%d %s ..." % (mesh, kind, ne, mode), file=sys.stderr, flush=True)
    row["meshikd"] = run_json([sys.executable, drag, url, data, mesh, str(ne), hs, str(steps), mode], 600)
    row["floor"] = run_json([floor, ref, str(ne), hs], 300)
    m, f = row["meshikd"], row["floor"]
    if m and f:
        if kind == "drag":
            row["meshikd_ms"], row["floor_ms"] = m["frame_ms"], f["solve3_ms"]
        else:
            row["meshikd_ms"], row["floor_ms"] = m["cold_ms"], f["factor_ms"] + 10 * f["solve3_ms"]
        row["ratio"] = row["meshikd_ms"] / row["floor_ms"] if row["floor_ms"] > 0 else float("inf")
        row["target"] = TARGET if mode == "nonlinear" else None
    return row


def bytes_lines(d):
    st, h, data = d.request("GET", "/metrics")
    out = {}
    for line in data.decode().splitlines():
        if not line or line.startswith("#"):
            continue
        k, v = line.rsplit(" ", 1)
        if "bytes" in k.split("{")[0]:
            out[k] = float(v)
    return out


def memory(data, mesh, ne, nsess):
    row = {"mesh": mesh, "examples": ne, "sessions": nsess}
    ref = os.path.join(data, mesh, "reference.obj")
    if not os.path.exists(ref) or not os.path.exists(os.path.join(data, mesh, "poses", "05.obj")):
        row["skipped"] = "%s/%s missing" % (data, mesh)
        return row
    print("floor bench: memory, %s ne=%d, %d sessions ..." % (mesh, ne, nsess), file=sys.stderr, flush=True)
    rv = mkd.read_obj_positions(ref)
    rf = []
    with open(ref) as fh:
        for line in fh:
            if line.startswith("f "):
                rf += [int(t.split("/")[0]) - 1 for t in line.split()[1:4]]
    nv = len(rv) // 3
    ex = [{"positions": mkd.read_obj_positions(os.path.join(data, mesh, "poses", "%02d.obj" % i))} for i in range(1, ne + 1)]
    pose = mkd.read_obj_positions(os.path.join(data, mesh, "poses", "05.obj"))
    d = mkd.start("--quiet", "--max-body-mb", "256")
    try:
        c = d.conn(600)
        st, m = d.json("POST", "/v1/models", {"name": mesh, "reference": {"positions": rv, "triangles": rf}, "examples": ex}, conn=c)
        assert st == 201, (st, m)
        del ex

        def session_solve(hids, seq=1):
            st, s = d.json("POST", "/v1/sessions", {"model": m["id"], "mode": "nonlinear"}, conn=c)
            assert st in (200, 201), (st, s)
            body = {"seq": seq, "handles": [{"vertex": v, "position": pose[3 * v:3 * v + 3]} for v in hids]}
            st, h, _ = d.request("PUT", "/v1/sessions/%s/handles" % s["id"], body,
                                 {"Authorization": "Bearer " + s["token"], "Accept": "application/octet-stream"}, conn=c)
            assert st == 200, ("PUT handles", st)
            return float(h.get("x-meshik-solve-ms", "nan"))

        base = handle_ids(nv)
        row["first_solve_ms"] = session_solve(base)
        before = bytes_lines(d)
        t0 = time.time()
        solves = [session_solve([v + k + 1 for v in base]) for k in range(nsess)]
        row["sessions_s"] = time.time() - t0
        row["session_solve_ms"] = solves
        after = bytes_lines(d)
        key = "meshikd_resident_memory_bytes"
        row["rss_before"], row["rss_after"] = before.get(key), after.get(key)
        if row["rss_before"] is not None and row["rss_after"] is not None:
            row["mib_per_session"] = (row["rss_after"] - row["rss_before"]) / nsess / 2 ** 20
        row["bytes_before"], row["bytes_after"] = before, after
    finally:
        d.stop()
    return row


def main():
    url, floor, drag, data, out = sys.argv[1:6]
    t_start = time.time()
    res = {"date": time.strftime("%Y-%m-%d %H:%M:%S %z"), "loadavg_before": loadavg(), "cpus": os.cpu_count(),
           "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    print("floor bench: %s, load average %s before the run (%s CPUs, OPENBLAS_NUM_THREADS=%s)"
          % (res["date"], res["loadavg_before"], res["cpus"], res["openblas_threads"]), flush=True)
    res["cases"] = [run_case(url, floor, drag, data, *c) for c in CASES]
    res["memory"] = [memory(data, mesh, ne, n) for mesh, ne, n, _ in MEMORY]
    res["loadavg_after"] = loadavg()
    res["seconds"] = round(time.time() - t_start, 1)
    with open(out, "w") as f:
        json.dump(res, f, indent=1)

    print()
    print("meshikd vs the CHOLMOD floor (floor.c: CHOLMOD alone, same mesh, examples and 12 handles; one BLAS thread;")
    print(" drag: ratio = frame / floor solve3; cold: ratio = first pose / (floor factor + 10 x floor solve3))")
    hdr = (f"{'case':30} | {'meshikd':>8} {'its':>4} | {'factor':>7} {'solve3':>7} {'GN iter':>7} {'floor':>8} | "
           f"{'ratio':>7} {'target':>6} {'':4}")
    print(hdr)
    print(f"{'':30} | {'ms':>8} {'':>4} | {'ms':>7} {'ms':>7} {'ms':>7} {'ms':>8} | {'x':>7} {'x':>6} {'':4}")
    for r in res["cases"]:
        name = "%s ne=%d %s" % (r["mesh"], r["examples"], "drag frame" if r["kind"] == "drag" else "cold first pose")
        if r["mode"] != "nonlinear":
            name += " (%s)" % r["mode"]
        if "ratio" not in r:
            print(f"{name:30} | {r.get('skipped', 'failed (see above)')}")
            continue
        m, f = r["meshikd"], r["floor"]
        its = m["frame_iterations"] if r["kind"] == "drag" else m["cold_iterations"]
        gn = f.get("solve%d_ms" % (3 * (r["examples"] + 1)), float("nan"))
        verdict = ("ok" if r["ratio"] <= r["target"] else "over") if r["target"] else "info"
        tgt = "<=%g" % r["target"] if r["target"] else "-"
        print(f"{name:30} | {r['meshikd_ms']:8.2f} {its:4g} | {f['factor_ms']:7.2f} {f['solve3_ms']:7.3f} {gn:7.3f} "
              f"{r['floor_ms']:8.3f} | {r['ratio']:7.1f} {tgt:>6} {verdict:4}")
    print("(GN iter: the floor of one Gauss-Newton iteration, a solve with 3(ne+1) right-hand sides; informational)")
    print()
    print("memory per session (fresh meshikd; one solved session first, then N sessions with distinct handle sets, one PUT each)")
    for r in res["memory"]:
        if "mib_per_session" not in r:
            print(f"{r['mesh']:9} ne={r['examples']}: {r.get('skipped', 'no meshikd_resident_memory_bytes in /metrics')}")
            continue
        has_target = any(mesh == r["mesh"] and t for mesh, _, _, t in MEMORY)
        verdict = ("ok" if r["mib_per_session"] <= MEM_TARGET_MIB else "over") if has_target else ""
        tgt = "target <= %g MiB" % MEM_TARGET_MIB if has_target else "informational"
        print(f"{r['mesh']:9} ne={r['examples']} {r['sessions']:3d} sessions: RSS {r['rss_before'] / 2**20:.1f} -> "
              f"{r['rss_after'] / 2**20:.1f} MiB, {r['mib_per_session']:.2f} MiB per session ({tgt}) {verdict}")
        # an idle session: what RSS grew by, less the work spaces the
        # workers grew meanwhile (those are per worker, not per session)
        wsb = r["bytes_after"].get("meshikd_workspace_bytes", 0) - r["bytes_before"].get("meshikd_workspace_bytes", 0)
        idle = (r["rss_after"] - r["rss_before"] - wsb) / r["sessions"] / 2**20
        fixed = (r["rss_before"] + max(wsb, 0)) / 2**20
        if idle > 0:
            print(f"    idle session {idle:.2f} MiB (work-space growth of {wsb / 2**20:.1f} MiB set apart): "
                  f"about {int((1024 - fixed) / idle)} idle sessions with distinct handle sets fit in 1 GiB "
                  f"beside the daemon, the model and the work spaces ({fixed:.0f} MiB)")
            r["idle_mib_per_session"] = idle
            r["sessions_per_gib"] = int((1024 - fixed) / idle)
        for k in sorted(set(r["bytes_before"]) | set(r["bytes_after"])):
            b, a = r["bytes_before"].get(k), r["bytes_after"].get(k)
            fb = "-" if b is None else "%.0f" % b
            fa = "-" if a is None else "%.0f" % a
            print(f"    {k:50} {fb:>12} -> {fa:>12}")
    print()
    print("floor bench: load average %s after the run, %.0f s; raw figures in %s" % (res["loadavg_after"], res["seconds"], out))


main()
