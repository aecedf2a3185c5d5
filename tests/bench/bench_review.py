"""bench_review.py - what review sessions cost, on the horse: a 200-pose
history made by HTTP updates (float32 answers) against --data-dir, then

  - GET .../poses/{n} (float32), medians over the same poses, in one run:
    from the history's cache ("memory"), from the store's copy (a daemon
    with --history-cache-mb 0: "stored"), and solved again (the positions
    file removed: "solved"), with how far the solved poses are from the
    live ones (max |x - x_live| / diagonal, and the share of float32
    coordinates that differ: why the store keeps the positions);
  - GET .../export.glb of the 200 poses: median time and size;
  - GET /v1/models/{id}/mirror: median time and matched share, horse and
    elephant.

Needs ../shared/data (skipped, saying so, without).
"""
import json
import os
import struct
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration", "daemon_util"))
import mkd  # noqa: E402

F32 = {"Accept": "application/octet-stream"}


def med(v):
    v = sorted(v)
    return v[len(v) // 2]


def upload(d, name, with_examples=True):
    ref = os.path.join(mkd.DATA, name, "reference.obj")
    pdir = os.path.join(mkd.DATA, name, "poses")
    fields = [("name", None, None, name.encode()), ("reference", "reference.obj", None, open(ref, "rb").read())]
    if with_examples:
        fields += [("example", p, None, open(os.path.join(pdir, p), "rb").read()) for p in sorted(os.listdir(pdir))[:4]]
    body, ctype = mkd.multipart(fields)
    st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    assert st == 201, (st, m)
    return m


def timed_get(d, path, tok, conn, headers=None):
    h = {"Authorization": "Bearer " + tok}
    h.update(headers or {})
    t0 = time.perf_counter()
    st, hd, b = d.request("GET", path, headers=h, conn=conn)
    return (time.perf_counter() - t0) * 1e3, st, hd, b


def main():
    ref = os.path.join(mkd.DATA, "horse", "reference.obj")
    if not os.path.exists(ref):
        print("bench_review: %s missing, skipped (the review benchmark uses the horse)" % ref)
        return
    pos = mkd.read_obj_positions(ref)
    nv = len(pos) // 3
    lo = [min(pos[k::3]) for k in range(3)]
    hi = [max(pos[k::3]) for k in range(3)]
    diag = sum((hi[k] - lo[k]) ** 2 for k in range(3)) ** 0.5
    data = tempfile.mkdtemp(prefix="meshik-bench-review-")
    args = ["--quiet", "--data-dir", data, "--fsync", "never", "--threads", "1", "--max-body-mb", "256"]
    d = mkd.start(*args)
    m = upload(d, "horse")
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    tok, sid = s["token"], s["id"]
    hv = [int(i * (nv - 1) / 11) for i in range(12)]
    live = {}
    conn = d.conn()
    for k in range(1, 201):
        hs = [{"vertex": v, "position": [pos[3 * v], pos[3 * v + 1] + (0.0008 * k if i == 5 else 0), pos[3 * v + 2] + (0.0005 * k if i == 9 else 0)]}
              for i, v in enumerate(hv)]
        st, h, b = d.request("PUT", "/v1/sessions/%s/handles" % sid, {"handles": hs}, {"Authorization": "Bearer " + tok, **F32}, conn=conn)
        live[int(h["x-meshik-pose"])] = b
    sample = list(range(5, 201, 13))
    t_mem = []
    for n in sample:  # read once into the cache, then time cached reads
        timed_get(d, "/v1/sessions/%s/poses/%d" % (sid, n), tok, conn, F32)
    for n in sample:
        ms, st, h, b = timed_get(d, "/v1/sessions/%s/poses/%d" % (sid, n), tok, conn, F32)
        assert h.get("x-meshik-rebuilt") == "memory" and b == live[n]
        t_mem.append(ms)
    t_exp, size = [], 0
    for _ in range(3):
        ms, st, h, b = timed_get(d, "/v1/sessions/%s/export.glb" % sid, tok, conn)
        assert st == 200
        t_exp.append(ms)
        size = len(b)
    conn.close()
    d.stop()

    d = mkd.start(*(args + ["--history-cache-mb", "0"]))
    conn = d.conn()
    t_disk = []
    timed_get(d, "/v1/sessions/%s/poses/1" % sid, tok, conn, F32)  # loads the session
    for n in sample:
        ms, st, h, b = timed_get(d, "/v1/sessions/%s/poses/%d" % (sid, n), tok, conn, F32)
        assert h.get("x-meshik-rebuilt") == "stored" and b == live[n], h.get("x-meshik-rebuilt")
        t_disk.append(ms)
    conn.close()
    d.stop()

    os.unlink(os.path.join(data, "sessions", sid + ".hpos"))
    d = mkd.start(*(args + ["--history-cache-mb", "0"]))
    conn = d.conn()
    timed_get(d, "/v1/sessions/%s/poses/1" % sid, tok, conn, F32)
    t_solve, worst, differ, total = [], 0.0, 0, 0
    for n in sample:
        ms, st, h, b = timed_get(d, "/v1/sessions/%s/poses/%d" % (sid, n), tok, conn, F32)
        assert h.get("x-meshik-rebuilt") == "solved"
        t_solve.append(ms)
        a = struct.unpack("<%df" % (3 * nv), b)
        w = struct.unpack("<%df" % (3 * nv), live[n])
        worst = max(worst, max(abs(x - y) for x, y in zip(a, w)) / diag)
        differ += sum(1 for x, y in zip(a, w) if x != y)
        total += len(a)
    # the mirror map
    t_mir = {}
    for name in ("horse", "elephant"):
        if not os.path.exists(os.path.join(mkd.DATA, name, "reference.obj")):
            continue
        mm = upload(d, name, with_examples=False) if name != "horse" else m
        times = []
        for _ in range(5):
            ms, st, h, b = timed_get(d, "/v1/models/%s/mirror" % mm["id"], "x", conn)
            times.append(ms)
        j = json.loads(b)
        t_mir[name] = (med(times[1:]), j["matched"] / j["vertices"], j["vertices"])
    conn.close()
    d.stop()

    print()
    print("Review sessions on the horse (%d vertices, 4 examples; 200 poses; medians over %d poses; %s)" % (nv, len(sample), time.strftime("%Y-%m-%d")))
    print("| GET .../poses/{n} (float32) | ms | vs cached |")
    print("|---|---|---|")
    print("| cached (memory) | %.2f | 1.0 |" % med(t_mem))
    print("| stored copy (<id>.hpos) | %.2f | %.1f |" % (med(t_disk), med(t_disk) / med(t_mem)))
    print("| solved again (copy lost) | %.2f | %.1f |" % (med(t_solve), med(t_solve) / med(t_mem)))
    print("solved again vs live: max %.2e x diagonal; %d of %d float32 coordinates differ (%.2f %%)"
          % (worst, differ, total, 100.0 * differ / total))
    print("export.glb of 200 poses: %.0f ms median, %.1f MB" % (med(t_exp), size / 1e6))
    for name, (ms, frac, n) in t_mir.items():
        print("mirror map, %s (%d vertices): %.1f ms median, %.1f %% matched within 1 %% of the diagonal" % (name, n, ms, 100 * frac))


if __name__ == "__main__":
    main()
