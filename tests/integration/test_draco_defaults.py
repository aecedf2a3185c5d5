#!/usr/bin/python3
"""Examples exactly as Draco's defaults make them (issue 13): draco_encoder
quantizes positions to 11 bits by default, and small triangles of an example
collapse to zero area. Such an example is a legitimate pose: the upload is
accepted, the model summary counts the collapsed triangles, the log warns,
and a session poses the model. Only the reference refuses them.

1. Always (a generated bar; draco_encoder is in `make deps`): a bar of
   length 4 and radius 1 bent by 228 degrees, so that its inner side is
   compressed to 1 - 228 pi / 180 / 4 = 0.5% of its length: the inner edges
   (0.001) are below Draco's 11-bit step (the largest extent / 2047, here
   4 / 2047 = 0.002), so rings meet on the inner side. Reference, straight
   and bent examples all go through draco_encoder at its defaults. The
   count in the summary is bounded below by the triangles whose decoded
   vertices coincide exactly, above by those of (nearly) zero area. A
   yardstick model from the same files at 20 bits (the same connectivity,
   so the same vertex order) poses the same handles; the two poses differ
   by the examples' quantization error, which moves every vertex by at most
   half a step per coordinate, and by the collapsed triangles' own
   gradients. The bend is carried by the inner and outer edges' lengths: an
   inner edge off by up to one step turns its segment by up to step / (2 r),
   so the tip moves by at most segments * step / (2 r) * length (0.078);
   we allow twice that. A NaN, or a collapsed triangle turned at random, is
   far beyond it.
2. The lion from ../shared/data (SKIP when absent): its reference and nine
   poses at draco_encoder's defaults (8 triangles of pose 01 collapse)
   upload; handles on 16 vertices at their places in pose 05 (decoded by
   draco_decoder: the same vertex order) give back pose 05, which the
   example space holds exactly (w = e_5 has zero residual), to the solver's
   tolerance plus the decoded file's 6 printed digits: 1e-3 of the diagonal.
"""
import json
import math
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402


def encode(obj, out, *args):
    subprocess.run(["draco_encoder", "-i", obj, "-o", out] + list(args), check=True, stdout=subprocess.DEVNULL)
    return out


def decode_obj(drc, tmp):
    out = os.path.join(tmp, os.path.basename(drc) + ".obj")
    subprocess.run(["draco_decoder", "-i", drc, "-o", out], check=True, stdout=subprocess.DEVNULL)
    v, f = [], []
    for line in open(out):
        s = line.split()
        if s and s[0] == "v":
            v.append(tuple(float(x) for x in s[1:4]))
        elif s and s[0] == "f":
            f.append(tuple(int(x.split("/")[0]) - 1 for x in s[1:4]))
    return v, f


def area_counts(v, f):
    """(triangles with two decoded vertices at one point, triangles of
    nearly zero area: |e1 x e2| <= 1e-6 |longest edge|^2)."""
    same = small = 0
    for t in f:
        a, b, c = (v[i] for i in t)
        if a == b or b == c or a == c:
            same += 1
        e1 = [b[k] - a[k] for k in range(3)]
        e2 = [c[k] - a[k] for k in range(3)]
        n = (e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0])
        longest = max(sum(x * x for x in e1), sum(x * x for x in e2), sum((e2[k] - e1[k]) ** 2 for k in range(3)))
        if math.sqrt(sum(x * x for x in n)) <= 1e-6 * longest:
            small += 1
    return same, small


def daemon_order(v, f, tri):
    """The decoded OBJ's positions v in the daemon's vertex order: draco_decoder
    numbers an OBJ's vertices its own way, but keeps the triangles and their
    corners in the decoder's order, which is the daemon's (tri, flat)."""
    where = [None] * len(v)
    for j, t in enumerate(f):
        for k in range(3):
            dv = tri[3 * j + k]
            if where[t[k]] is None:
                where[t[k]] = dv
            elif where[t[k]] != dv:
                raise AssertionError("triangle %d corner %d: the decoded OBJ and the daemon disagree" % (j, k))
    out = [None] * len(v)
    for i, p in enumerate(v):
        out[where[i]] = p
    return out


def upload(d, name, ref, examples):
    fields = [("name", None, None, name.encode()),
              ("reference", os.path.basename(ref), "application/x-draco", open(ref, "rb").read())]
    fields += [("example", os.path.basename(e), "application/x-draco", open(e, "rb").read()) for e in examples]
    body, ctype = mkd.multipart(fields)
    return d.json("POST", "/v1/models", body, {"Content-Type": ctype})


def pose(d, model, handles):
    st, s = d.json("POST", "/v1/sessions", {"model": model})
    if st != 201:
        return st, s, None
    st, r = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": 1, "handles": handles},
                   {"Authorization": "Bearer " + s["token"]})
    return st, r, s


def finite(xs):
    return all(math.isfinite(x) for x in xs)


def generated(d, tmp):
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar, "--segments", "20", "--ring", "8", "--length", "4", "--radius", "1", "--bends", "0,228")
    objs = [os.path.join(bar, "reference.obj"), os.path.join(bar, "poses", "00.obj"), os.path.join(bar, "poses", "01.obj")]
    dflt = [encode(o, os.path.join(tmp, "d%d.drc" % i)) for i, o in enumerate(objs)]
    fine = [encode(o, os.path.join(tmp, "f%d.drc" % i), "-qp", "20") for i, o in enumerate(objs)]
    v, f = decode_obj(dflt[2], tmp)
    same, small = area_counts(v, f)
    ov, of = decode_obj(fine[2], tmp)
    report(same > 0 and area_counts(ov, of)[1] == 0, "draco_defaults_collapse_triangles",
           "the bent bar at the defaults has %d triangles with coincident vertices, at 20 bits %d of zero area"
           % (same, area_counts(ov, of)[1]))

    st, m = upload(d, "bar-draco-defaults", dflt[0], dflt[1:])
    report(st == 201 and same <= m.get("collapsed_triangles", -1) <= small, "draco_defaults_upload_counts",
           "status %s %s; expected %d..%d collapsed" % (st, json.dumps(m)[:300], same, small))
    st2, mf = upload(d, "bar-draco-20bits", fine[0], fine[1:])
    report(st2 == 201 and mf.get("collapsed_triangles") == 0, "draco_20bits_upload_no_collapse",
           "status %s %s" % (st2, json.dumps(mf)[:200]))
    log = d.log()
    report(st == 201 and ('model %s "bar-draco-defaults": warning: example 1: %d triangles collapsed'
                          % (m["id"], m["collapsed_triangles"])) in log and "example 0:" not in log,
           "draco_defaults_log_warning", log[-400:])
    if st != 201 or st2 != 201:
        return
    st, mesh = d.json("GET", "/v1/models/%s/mesh" % m["id"])
    rest = mesh["positions"]
    xs = rest[0::3]
    lo, hi = min(xs), max(xs)
    handles = []
    for i in range(len(rest) // 3):
        p = rest[3 * i:3 * i + 3]
        if p[0] < lo + 1e-3:
            handles.append({"vertex": i, "position": p})
        elif p[0] > hi - 1e-3:
            handles.append({"vertex": i, "position": [p[0] - 1.5, p[1] + 2.0, p[2]]})
    st, a, _ = pose(d, m["id"], handles)
    st2, b, _ = pose(d, mf["id"], handles)
    ok = st == 200 and st2 == 200 and finite(a["positions"]) and finite(a["weights"])
    step = 4.0 / 2047
    bound = 2 * 20 * step / 2 * 4.0
    diff = max(abs(x - y) for x, y in zip(a["positions"], b["positions"])) if ok else float("inf")
    off = max(max(abs(a["positions"][3 * h["vertex"] + k] - h["position"][k]) for k in range(3)) for h in handles) if ok else 1
    report(ok and a["converged"] and off <= 1e-9 and diff <= bound, "draco_defaults_session_poses",
           "status %s/%s, handles off by %g, pose %g from the 20-bit model's (bound %g)" % (st, st2, off, diff, bound))
    if ok:
        print("# generated bar: %d collapsed triangles; pose %.3g from the 20-bit model's (bound %.3g)" %
              (m["collapsed_triangles"], diff, bound))


def lion(d, tmp):
    src = os.path.join(mkd.DATA, "lion")
    if not os.path.exists(os.path.join(src, "reference.obj")):
        mkd.skip_no_data("draco_defaults_lion", os.path.join(src, "reference.obj"))
        return
    poses = sorted(p for p in os.listdir(os.path.join(src, "poses")) if p.endswith(".obj"))
    ref = encode(os.path.join(src, "reference.obj"), os.path.join(tmp, "lion-ref.drc"))
    exs = [encode(os.path.join(src, "poses", p), os.path.join(tmp, "lion-" + p[:-4] + ".drc")) for p in poses]
    st, m = upload(d, "lion-draco-defaults", ref, exs)
    v01, f01 = decode_obj(exs[0], tmp)
    same01 = area_counts(v01, f01)[0]
    report(st == 201 and m["examples"] == len(poses) and m["collapsed_triangles"] >= same01 >= 8,
           "draco_defaults_lion_uploads", "status %s %s; pose 01 has %d triangles with coincident vertices"
           % (st, json.dumps(m)[:300], same01))
    if st != 201:
        return
    report(('"lion-draco-defaults": warning: example 0: %d triangles collapsed' % same01) in d.log(),
           "draco_defaults_lion_log_warning", d.log()[-300:])
    i05 = poses.index("05.obj") if "05.obj" in poses else len(poses) // 2
    st, mesh = d.json("GET", "/v1/models/%s/mesh" % m["id"])
    v05 = daemon_order(*decode_obj(exs[i05], tmp), mesh["triangles"])
    nv = len(v05)
    picks = [k * (nv // 16) for k in range(16)]
    handles = [{"vertex": i, "position": list(v05[i])} for i in picks]
    st, a, _ = pose(d, m["id"], handles)
    lo = [min(p[k] for p in v05) for k in range(3)]
    hi = [max(p[k] for p in v05) for k in range(3)]
    diag = math.sqrt(sum((hi[k] - lo[k]) ** 2 for k in range(3)))
    ok = st == 200 and finite(a["positions"]) and finite(a["weights"])
    diff = max(abs(a["positions"][3 * i + k] - v05[i][k]) for i in range(nv) for k in range(3)) if ok else float("inf")
    report(ok and diff <= 1e-3 * diag, "draco_defaults_lion_session_poses",
           "status %s, pose %g from pose %s (bound %g); weights %s" %
           (st, diff, poses[i05], 1e-3 * diag, a.get("weights") if ok else json.dumps(a)[:200]))
    if ok:
        print("# lion at Draco's defaults: %d collapsed triangles; 16 handles from pose %s give it back to %.2g of the "
              "diagonal (%d iterations)" % (m["collapsed_triangles"], poses[i05], diff / diag, a["iterations"]))


def main():
    for tool in ("draco_encoder", "draco_decoder"):
        if subprocess.run(["which", tool], stdout=subprocess.DEVNULL).returncode:
            mkd.skip("test_draco_defaults", "%s is not installed (Debian package draco)" % tool)
            return
    tmp = tempfile.mkdtemp(prefix="meshikd-dracodef-")
    d = mkd.start()
    generated(d, tmp)
    lion(d, tmp)
    d.stop()


if __name__ == "__main__":
    mkd.run_main("test_draco_defaults", main)
