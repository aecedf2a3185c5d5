#!/usr/bin/python3
"""GET /v1/models/{id}/mirror (issue 12): the mirror map across the
reference's symmetry plane.

1. A generated height-field sheet, symmetric about x = 0 on a grid with
   distinct principal moments (x in [-1, 1], y in [-2, 2]), rotated and
   moved off the origin: the map must be exact (vertex (i, j) <-> (n-1-i, j),
   the centre column on itself), nothing unmatched, the plane's normal the
   rotated x axis (to 1e-9), max_error at rounding level (1e-12 x diagonal).
2. The same sheet with one vertex pushed 5 % of the diagonal off: that
   vertex and its partner are reported unmatched (-1), every other vertex
   keeps its exact mirror.
3. Hostile tolerance values get 400, an unknown model 404.
   The generated demo model (--demo, a bar symmetric about z = 0): every
   vertex maps onto its exact reflection (1e-12 x diagonal), an involution.
4. ../shared/data horse and elephant (skipped, saying so, when absent): at
   least 95 % of vertices have a mirror within 1 % of the diagonal; on the
   horse a mirrored pair of hard handles (a target and its reflection
   across the plane) is held by the solved pose to 1e-9 x diagonal.
"""
import json
import math
import os
import random
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402

NAME = "test_mirror"
NX, NY = 11, 17


def rotation(ax, ay, az):
    def rx(a): return [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
    def ry(a): return [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    def rz(a): return [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    def mul(a, b): return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return mul(rz(az), mul(ry(ay), rx(ax)))


def sheet():
    """positions, triangles, expected map, rotation."""
    R = rotation(0.7, -0.4, 1.1)
    t = [3.0, -1.5, 0.25]
    pos, idx = [], {}
    for j in range(NY):
        for i in range(NX):
            x = -1 + 2.0 * i / (NX - 1)
            y = -2 + 4.0 * j / (NY - 1)
            z = 0.3 * math.cos(1.3 * x) * (1 + 0.2 * y) + 0.1 * y * y
            p = [x, y, z]
            idx[(i, j)] = len(pos) // 3
            pos.extend(sum(R[r][k] * p[k] for k in range(3)) + t[r] for r in range(3))
    tri = []
    for j in range(NY - 1):
        for i in range(NX - 1):
            a, b, c, d = idx[(i, j)], idx[(i + 1, j)], idx[(i, j + 1)], idx[(i + 1, j + 1)]
            tri += [a, b, d, a, d, c]
    want = [idx[(NX - 1 - i, j)] for j in range(NY) for i in range(NX)]
    return pos, tri, want, R


def upload(d, pos, tri, name):
    st, m = d.json("POST", "/v1/models", {"name": name, "reference": {"positions": pos, "triangles": tri}})
    assert st == 201, (st, m)
    return m["id"]


def parse_obj(path):
    pos, tri = [], []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                pos.extend(float(x) for x in line.split()[1:4])
            elif line.startswith("f "):
                tri.extend(int(x.split("/")[0]) - 1 for x in line.split()[1:4])
    return pos, tri


def shared_part(d):
    for name in ("horse", "elephant"):
        ref = os.path.join(mkd.DATA, name, "reference.obj")
        if not os.path.exists(ref):
            mkd.skip_no_data(NAME + ": " + name, ref)
            continue
        pos, tri = parse_obj(ref)
        mid = upload(d, pos, tri, name)
        st, mm = d.json("GET", "/v1/models/%s/mirror" % mid)
        frac = mm["matched"] / mm["vertices"]
        report(st == 200 and frac >= 0.95, NAME + ": %s: %.1f %% of vertices have a mirror within 1 %% of the diagonal (>= 95 %%)" % (name, 100 * frac),
               "status %d" % st)
        if name != "horse":
            continue
        # a mirrored drag: vertex a to a target, its mirror to the reflected target
        nv = len(pos) // 3
        c, n = mm["plane"]["point"], mm["plane"]["normal"]
        def reflect(p):
            t = sum((p[r] - c[r]) * n[r] for r in range(3))
            return [p[r] - 2 * t * n[r] for r in range(3)]
        rnd = random.Random(5)
        pairs = []
        while len(pairs) < 2:
            a = rnd.randrange(nv)
            b = mm["map"][a]
            if b >= 0 and b != a and abs(sum((pos[3 * a + r] - c[r]) * n[r] for r in range(3))) > 0.05 * mm["diagonal"]:
                pairs.append((a, b))
        handles = []
        for k, (a, b) in enumerate(pairs):
            p = [pos[3 * a + r] + (0.03 * mm["diagonal"] if (r == 1 and k == 0) else 0) for r in range(3)]
            handles.append({"vertex": a, "position": p})
            handles.append({"vertex": b, "position": reflect(p)})
        st, s = d.json("POST", "/v1/sessions", {"model": mid})
        st2, ans = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": handles},
                          {"Authorization": "Bearer " + s["token"], "Content-Type": "application/json"})
        worst = 1.0
        if st2 == 200:
            P = ans["positions"]
            worst = 0
            for a, b in pairs:
                ra = reflect(P[3 * a:3 * a + 3])
                worst = max(worst, max(abs(ra[r] - P[3 * b + r]) for r in range(3)) / mm["diagonal"])
        report(st2 == 200 and worst <= 1e-9, NAME + ": horse: a mirrored drag holds the mirrored handles to %.1e x diagonal (<= 1e-9)" % worst,
               "status %d" % st2)


def main():
    d = mkd.start("--quiet", "--demo")
    pos, tri, want, R = sheet()
    mid = upload(d, pos, tri, "sym-sheet")
    st, mm = d.json("GET", "/v1/models/%s/mirror" % mid)
    xaxis = [R[r][0] for r in range(3)]
    dot = abs(sum(a * b for a, b in zip(xaxis, mm["plane"]["normal"]))) if st == 200 else 0
    ok = (st == 200 and mm["map"] == want and mm["unmatched"] == [] and mm["matched"] == len(want)
          and abs(dot - 1) < 1e-9 and mm["max_error"] <= 1e-12 * mm["diagonal"])
    report(ok, NAME + ": a rotated symmetric sheet's mirror map is exact (%d vertices, normal . x = %.12f)" % (len(want), dot),
           "status %d, wrong entries %d, unmatched %s, max_error %s" % (
               st, sum(1 for a, b in zip(mm.get("map", []), want) if a != b), mm.get("unmatched", [])[:10], mm.get("max_error")))

    bent = list(pos)
    v0 = NX * 3 + 2      # not on the plane
    for r in range(3):
        bent[3 * v0 + r] += 0.05 * mm["diagonal"] / math.sqrt(3)
    mid2 = upload(d, bent, tri, "bent-sheet")
    st, mb = d.json("GET", "/v1/models/%s/mirror" % mid2)
    others_ok = all(mb["map"][v] == want[v] for v in range(len(want)) if v not in (v0, want[v0]))
    ok = st == 200 and sorted(mb["unmatched"]) == sorted([v0, want[v0]]) and mb["map"][v0] == -1 and others_ok
    report(ok, NAME + ": a vertex without a mirror is reported unmatched (-1), the others keep theirs",
           "status %d, unmatched %s (want %s), others %s" % (st, mb.get("unmatched"), [v0, want[v0]], others_ok))

    # the model keeps its last answer, per tolerance: a wider tolerance
    # matches the moved vertex, and the default answer then comes back as it was
    st1, _, raw1 = d.request("GET", "/v1/models/%s/mirror" % mid2)
    st_w, mw = d.json("GET", "/v1/models/%s/mirror?tolerance=0.1" % mid2)
    st2, _, raw2 = d.request("GET", "/v1/models/%s/mirror" % mid2)
    ok = (st1 == 200 and st_w == 200 and st2 == 200 and raw1 == raw2 and json.loads(raw1) == mb
          and mw["unmatched"] == [] and mw["map"][v0] >= 0 and mw["relative_tolerance"] == 0.1)
    report(ok, NAME + ": the answer is the same when asked again, and a tolerance change is not answered from the cache",
           "status %d/%d/%d, same bytes %s, wide unmatched %s" % (st1, st_w, st2, raw1 == raw2, mw.get("unmatched")))

    bad = []
    for q in ("?tolerance=0", "?tolerance=-1", "?tolerance=abc", "?tolerance=1", "?tolerance=nan", "?tolerance=1e-9"):
        st, j = d.json("GET", "/v1/models/%s/mirror%s" % (mid, q))
        if st != 400 or not j.get("error", {}).get("message"):
            bad.append("%s: %d" % (q, st))
    st, j = d.json("GET", "/v1/models/nope/mirror")
    if st != 404:
        bad.append("unknown model %d" % st)
    st, j = d.json("POST", "/v1/models/%s/mirror" % mid, {})
    if st != 405:
        bad.append("POST %d" % st)
    report(not bad, NAME + ": hostile tolerance values 400, unknown model 404, POST 405", "; ".join(bad))

    # the generated demo model (--demo): every vertex has its exact mirror
    st, mesh = d.json("GET", "/v1/models/mdemobar/mesh")
    st2, md = d.json("GET", "/v1/models/mdemobar/mirror")
    P, m = mesh["positions"], md["map"]
    c, n = md["plane"]["point"], md["plane"]["normal"]
    worst = 0.0
    for v in range(len(m)):
        if m[v] < 0:
            worst = float("inf")
            break
        t = sum((P[3 * v + r] - c[r]) * n[r] for r in range(3))
        worst = max(worst, max(abs(P[3 * v + r] - 2 * t * n[r] - P[3 * m[v] + r]) for r in range(3)) / md["diagonal"])
    ok = st2 == 200 and md["unmatched"] == [] and all(m[m[v]] == v for v in range(len(m))) and worst <= 1e-12
    report(ok, NAME + ": demo-bar: every vertex's mirror is its exact reflection (%.1e x diagonal), the map an involution" % worst,
           "status %d/%d, unmatched %s" % (st, st2, md.get("unmatched", [])[:10]))
    shared_part(d)
    d.stop()


if __name__ == "__main__":
    mkd.run_main(NAME, main)
