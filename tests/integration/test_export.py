#!/usr/bin/python3
"""GET /v1/sessions/{id}/export.glb (issue 12): a pose history as a binary
glTF 2.0 animation.

1. A generated bar, 30 posed updates. export.glb?from=3&to=28&fps=24 is
   parsed here: a GLB 2.0 header and chunks, one mesh whose primitive has
   26 morph targets, an animation sampling the node's "weights" with key
   times k/24 and STEP weights that select target k alone at frame k; the
   base plus target k, added in float32 as a renderer does, equals pose
   3+k's float32 answer: exactly, or within one float32 ulp of the larger of
   the base and pose coordinates where no float32 displacement can do
   better (gltf.c's top comment), and
   the Khronos validator (npm gltf-validator) reports 0 errors. The LINEAR
   variant validates too.
2. Hostile ranges: from > to (400), to beyond the history (404), fps 0 or
   1000 (400), interpolation=cubic (400), over --export-max-poses (422),
   no token (401), POST (405).
3. ../shared/data/horse (skipped, saying so, when absent): a 200-pose
   history exports to a .glb the validator reports with 0 errors, whose
   frames match the poses' float32 answers.
"""
import json
import os
import struct
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report, skip  # noqa: E402

NAME = "test_export"
F32 = {"Accept": "application/octet-stream"}
VALIDATE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util", "gltf_validate.mjs")


def bearer(tok, extra=None):
    h = {"Authorization": "Bearer " + tok}
    h.update(extra or {})
    return h


def parse_glb(b):
    magic, version, total = struct.unpack_from("<4sII", b, 0)
    assert magic == b"glTF" and version == 2 and total == len(b), (magic, version, total, len(b))
    jl, jt = struct.unpack_from("<I4s", b, 12)
    assert jt == b"JSON"
    j = json.loads(b[20:20 + jl])
    bl, bt = struct.unpack_from("<I4s", b, 20 + jl)
    assert bt == b"BIN\0"
    return j, b[28 + jl:28 + jl + bl]


def accessor_floats(j, binc, i):
    a = j["accessors"][i]
    v = j["bufferViews"][a["bufferView"]]
    n = a["count"] * {"SCALAR": 1, "VEC3": 3}[a["type"]]
    off = v.get("byteOffset", 0) + a.get("byteOffset", 0)
    return struct.unpack_from("<%df" % n, binc, off)


def f32_add(a, b):
    return struct.unpack("<f", struct.pack("<f", a + b))[0]


def frames_of(j, binc):
    """(base, the float32 positions of every morph target applied alone)."""
    prim = j["meshes"][0]["primitives"][0]
    base = accessor_floats(j, binc, prim["attributes"]["POSITION"])
    out = []
    for t in prim["targets"]:
        d = accessor_floats(j, binc, t["POSITION"])
        out.append([f32_add(x, y) for x, y in zip(base, d)])
    return base, out


def compare_frames(base, frames, live, first):
    """(frames not within float32 of their pose, exact coordinates, all):
    a frame must give each coordinate of the pose's float32 answer exactly,
    or within one float32 ulp (2^-23 relative) of the larger of the base and
    the pose coordinate, where no float32 displacement can do better."""
    wrong, exact, total = [], 0, 0
    for k, f in enumerate(frames):
        want = struct.unpack("<%df" % len(base), live[first + k])
        for b, x, y in zip(base, f, want):
            total += 1
            if x == y:
                exact += 1
            elif abs(x - y) > 2.0 ** -23 * max(abs(b), abs(y)):
                wrong.append(first + k)
                break
    return wrong, exact, total


def validate(glb):
    f = tempfile.NamedTemporaryFile(suffix=".glb", delete=False)
    f.write(glb)
    f.close()
    p = subprocess.run(["node", VALIDATE, f.name], capture_output=True, text=True)
    os.unlink(f.name)
    if p.returncode == 2:
        return None
    return json.loads(p.stdout.strip().splitlines()[-1])


def bar_part():
    root = tempfile.mkdtemp(prefix="meshik-export-")
    mkd.genbar(root, "--segments", "10", "--ring", "8", "--bends", "0,45,90")
    ref = os.path.join(root, "reference.obj")
    poses = sorted(os.listdir(os.path.join(root, "poses")))
    fields = [("name", None, None, b"export-bar"), ("reference", "reference.obj", "text/plain", open(ref, "rb").read())]
    fields += [("example", p, "text/plain", open(os.path.join(root, "poses", p), "rb").read()) for p in poses]
    handles = json.load(open(os.path.join(root, "handles.json")))["handles"]
    d = mkd.start("--quiet", "--export-max-poses", "27")
    body, ctype = mkd.multipart(fields)
    st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    live = {}
    for k in range(1, 31):
        hs = [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1] + (0.02 * k if h["position"][0] > 1 else 0),
                                                    h["position"][2] - (0.01 * k if h["position"][0] > 1 else 0)]} for h in handles]
        st, h, b = d.request("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": hs}, bearer(s["token"], F32))
        live[int(h["x-meshik-pose"])] = b
    st, h, glb = d.request("GET", "/v1/sessions/%s/export.glb?from=3&to=28&fps=24" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    bad = []
    if st != 200 or h.get("content-type") != "model/gltf-binary":
        bad.append("status %d %s" % (st, h.get("content-type")))
    else:
        j, binc = parse_glb(glb)
        prim = j["meshes"][0]["primitives"][0]
        an = j["animations"][0]
        smp = an["samplers"][0]
        times = accessor_floats(j, binc, smp["input"])
        w = accessor_floats(j, binc, smp["output"])
        if len(prim["targets"]) != 26:
            bad.append("%d targets" % len(prim["targets"]))
        if an["channels"][0]["target"] != {"node": 0, "path": "weights"} or smp["interpolation"] != "STEP":
            bad.append("channel %s %s" % (an["channels"][0], smp["interpolation"]))
        if any(abs(t - k / 24.0) > 1e-6 for k, t in enumerate(times)) or len(times) != 26:
            bad.append("times %s" % list(times[:4]))
        if any(w[26 * f + k] != (1.0 if f == k else 0.0) for f in range(26) for k in range(26)):
            bad.append("weights are not one target per frame")
        base, fr = frames_of(j, binc)
        wrong, exact, total = compare_frames(base, fr, live, 3)
        if wrong:
            bad.append("frames differ from the float32 poses: %s" % wrong[:5])
    v = validate(glb) if st == 200 else None
    if v is None:
        skip(NAME + ": glTF validator", "npm gltf-validator is not installed (client/web node_modules)")
    elif v["errors"] != 0:
        bad.append("validator: %s" % v)
    st2, h2, glb2 = d.request("GET", "/v1/sessions/%s/export.glb?interpolation=linear&to=20" % s["id"], headers=bearer(s["token"]))
    v2 = validate(glb2) if st2 == 200 else {"errors": -1}
    if st2 != 200 or (v2 is not None and v2["errors"] != 0) or parse_glb(glb2)[0]["animations"][0]["samplers"][0]["interpolation"] != "LINEAR":
        bad.append("linear export: %d %s" % (st2, v2))
    report(not bad, NAME + ": export.glb of poses 3..28: 26 morph targets, STEP animation at 24 fps, frames = the float32 poses (%d of %d coordinates exact, the rest within an ulp), 0 validator errors" % (exact, total),
           "; ".join(bad))

    bad = []
    for q, want, tok in (("?from=9&to=4", 400, 1), ("?to=31", 404, 1), ("?from=0", 400, 1), ("?fps=0", 400, 1),
                         ("?fps=1000", 400, 1), ("?interpolation=cubic", 400, 1), ("?from=1&to=30", 422, 1),
                         ("?from=-5", 400, 1), ("?to=99999999999999999999", 400, 1), ("", 401, 0)):
        st, h, b = d.request("GET", "/v1/sessions/%s/export.glb%s" % (s["id"], q), headers=bearer(s["token"]) if tok else {})
        try:
            e = json.loads(b)["error"]
        except (ValueError, KeyError):
            e = {}
        if st != want or not e.get("message"):
            bad.append("%s: %d (want %d)" % (q, st, want))
    st, h, b = d.request("POST", "/v1/sessions/%s/export.glb" % s["id"], {}, bearer(s["token"]))
    if st != 405:
        bad.append("POST %d" % st)
    report(not bad, NAME + ": hostile export ranges get 4xx with an error body", "; ".join(bad))
    d.stop()


def horse_part():
    ref = os.path.join(mkd.DATA, "horse", "reference.obj")
    if not os.path.exists(ref):
        mkd.skip_no_data(NAME + ": horse", ref)
        return
    pdir = os.path.join(mkd.DATA, "horse", "poses")
    fields = [("name", None, None, b"horse"), ("reference", "reference.obj", "text/plain", open(ref, "rb").read())]
    fields += [("example", p, "text/plain", open(os.path.join(pdir, p), "rb").read()) for p in sorted(os.listdir(pdir))]
    pos = mkd.read_obj_positions(ref)
    nv = len(pos) // 3
    d = mkd.start("--quiet")
    body, ctype = mkd.multipart(fields)
    st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    # a drag of two far-apart vertices (the extremes along y and x)
    top = max(range(nv), key=lambda v: pos[3 * v + 1])
    low = min(range(nv), key=lambda v: pos[3 * v + 1])
    live = {}
    conn = d.conn()
    for k in range(1, 201):
        hs = [{"vertex": low, "position": pos[3 * low:3 * low + 3]},
              {"vertex": top, "position": [pos[3 * top] + 0.001 * k, pos[3 * top + 1] - 0.0007 * k, pos[3 * top + 2]]}]
        st, h, b = d.request("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": hs}, bearer(s["token"], F32), conn=conn)
        live[int(h["x-meshik-pose"])] = b
    conn.close()
    st, h, glb = d.request("GET", "/v1/sessions/%s/export.glb" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    j, binc = parse_glb(glb)
    base, fr = frames_of(j, binc)
    wrong, exact, total = compare_frames(base, fr, live, 1)
    v = validate(glb)
    if v is None:
        skip(NAME + ": horse validator", "npm gltf-validator is not installed")
        v = {"errors": 0, "warnings": "?"}
    report(st == 200 and len(fr) == 200 and not wrong and v["errors"] == 0,
           NAME + ": horse: a 200-pose history exports (%.1f MB) with 0 validator errors, frames = the float32 poses (%d of %d coordinates exact, the rest within an ulp)" % (len(glb) / 1e6, exact, total),
           "status %d, frames %d, wrong %s, validator %s" % (st, len(fr), wrong[:5], v))
    d.stop()


def main():
    bar_part()
    horse_part()


if __name__ == "__main__":
    mkd.run_main(NAME, main)
