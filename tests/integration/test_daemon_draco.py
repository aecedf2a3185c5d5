#!/usr/bin/python3
"""meshikd with Draco (issue 4): files made by the real draco_encoder
(sequential -cl 0 and edgebreaker -cl 7) and by the shim (point ids,
permuted vertices, point clouds) uploaded to the running daemon; Draco
answers decoded by the real draco_decoder; Draco handle updates over HTTP
and WebSocket; bad Draco input.

Error bound: Draco quantizes over the bounding box with one range R (the
largest extent) and 2^bits - 1 steps, so a coordinate moves by at most
R / (2^bits - 1) / 2 (plus float32 rounding). A model whose examples carry
that error solves to a pose whose error is of the same order; we assert
4 times the bound for solved poses and the plain bound (plus float32
rounding) for an encoded answer.
"""
import asyncio
import json
import os
import struct
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402


def main():
    for tool in ("draco_encoder", "draco_decoder", "cc"):
        if subprocess.run(["which", tool], stdout=subprocess.DEVNULL).returncode:
            mkd.skip("test_daemon_draco", "%s is not installed (Debian package draco)" % tool)
            return
    tmp = tempfile.mkdtemp(prefix="meshikd-draco-")
    tool = os.path.join(tmp, "draco_tool")
    lib = os.path.join(mkd.BUILD, "libmeshikproto.a")
    san = ["-fsanitize=address,undefined"] if "san" in os.path.basename(mkd.BUILD.rstrip("/")) else []
    r = subprocess.run(["cc", "-O1"] + san + ["-I" + os.path.join(mkd.ROOT, "proto"),
                        os.path.join(mkd.ROOT, "tests", "integration", "daemon_util", "draco_tool.c"), lib,
                        "-ldraco", "-lstdc++", "-lm", "-o", tool], stderr=subprocess.PIPE)
    if r.returncode:
        report(False, "draco_tool_build", r.stderr.decode()[-300:])
        return
    # the helper's own allocations are not the daemon's business
    tool_env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar)
    ref_obj = os.path.join(bar, "reference.obj")
    ex_objs = [os.path.join(bar, "poses", p) for p in sorted(os.listdir(os.path.join(bar, "poses")))]
    handles = json.load(open(os.path.join(bar, "handles.json")))
    ref = mkd.read_obj_positions(ref_obj)
    nv = len(ref) // 3
    lib_pos = mkd.library_solve(ref_obj, ex_objs, handles)
    bits = 14
    bound = max(mkd.q_bound(mkd.read_obj_positions(e), bits) for e in ex_objs + [ref_obj])

    def enc(src, dst, cl):
        subprocess.run(["draco_encoder", "-i", src, "-o", dst, "-cl", str(cl), "-qp", str(bits)],
                       check=True, stdout=subprocess.DEVNULL)
        return open(dst, "rb").read()

    seq_ex = [enc(e, os.path.join(tmp, "seq%d.drc" % i), 0) for i, e in enumerate(ex_objs)]
    eb_ex = [enc(e, os.path.join(tmp, "eb%d.drc" % i), 7) for i, e in enumerate(ex_objs)]
    seq_ref = enc(ref_obj, os.path.join(tmp, "ref_seq.drc"), 0)
    perm = []
    for i, e in enumerate(ex_objs + [ref_obj]):
        p = os.path.join(tmp, "perm%d.drc" % i)
        subprocess.run([tool, "permuted", e, p, str(bits)], check=True, env=tool_env)
        perm.append(open(p, "rb").read())
    cloud = os.path.join(tmp, "cloud.drc")
    subprocess.run([tool, "cloud", ref_obj, cloud], check=True, env=tool_env)

    d = mkd.start("--quiet")

    def upload(ref_part, ex_parts):
        fields = [("name", None, None, b"draco")] + [ref_part] + ex_parts
        body, ctype = mkd.multipart(fields)
        return d.json("POST", "/v1/models", body, {"Content-Type": ctype})

    def solve(model, body=None, headers=None, accept=None):
        st, s = d.json("POST", "/v1/sessions", {"model": model})
        h = {"Authorization": "Bearer " + s["token"]}
        if accept:
            h["Accept"] = accept
        h.update(headers or {})
        return s, d.request("PUT", "/v1/sessions/%s/handles" % s["id"], body if body is not None else handles, h)

    obj_ref_part = ("reference", "reference.obj", None, open(ref_obj, "rb").read())
    # draco_encoder's OBJ reader numbers points by first appearance in the
    # faces (faces keep their order), so a sequential (-cl 0) file matches
    # the reference only if the reference is such a file too: an all-Draco
    # upload, handles renumbered the same way.
    tri = [int(t) - 1 for line in open(ref_obj) if line.startswith("f ") for t in line.split()[1:4]]
    first = {}
    for v in tri:
        first.setdefault(v, len(first))
    dh = {"handles": [{"vertex": first[h["vertex"]], "position": h["position"]} for h in handles["handles"]]}
    st, ma = upload(("reference", "ref.drc", "application/x-draco", seq_ref),
                    [("example", "e%d.drc" % i, "application/x-draco", b) for i, b in enumerate(seq_ex)])
    diff = float("inf")
    if st == 201:
        s, (st2, h, body) = solve(ma["id"], dh)
        got = json.loads(body)["positions"] if st2 == 200 else []
        if got:
            diff = max(abs(got[3 * first[v] + k] - lib_pos[3 * v + k]) for v in range(nv) for k in range(3))
    report(st == 201 and diff < 4 * bound, "draco_all_sequential_upload",
           "status %s, pose differs from the OBJ model's by %g (bound %g)" % (st, diff, bound))
    print("# Draco %d-bit sequential model: pose error %.3g (quantization bound %.3g)" % (bits, diff, bound))
    # mixed, OBJ reference and draco_encoder examples without ids: vertex_order
    st, obj = upload(obj_ref_part, [("example", "e%d.drc" % i, "application/x-draco", b) for i, b in enumerate(seq_ex)])
    report(st == 422 and obj["error"]["code"] == "vertex_order", "draco_mixed_without_ids_vertex_order", "%s %s" % (st, obj))
    # edgebreaker examples without point ids: refused with vertex_order (unless the order happens to survive)
    st, obj = upload(obj_ref_part, [("example", "e%d.drc" % i, "application/x-draco", b) for i, b in enumerate(eb_ex)])
    if st == 201:
        s, (st2, h, body) = solve(obj["id"])
        diff = max(abs(a - b) for a, b in zip(json.loads(body)["positions"], lib_pos))
        report(diff < 4 * bound, "draco_edgebreaker_examples", "kept connectivity but pose differs by %g" % diff)
    else:
        report(st == 422 and obj["error"]["code"] == "vertex_order" and "sequential" in obj["error"]["message"].lower(),
               "draco_edgebreaker_examples_vertex_order", "%s %s" % (st, obj))
    # permuted vertices with point ids: remapped through the ids
    st, mp = upload(obj_ref_part, [("example", "p%d.drc" % i, "application/x-draco", b) for i, b in enumerate(perm[:-1])])
    diff = float("inf")
    if st == 201:
        s, (st2, h, body) = solve(mp["id"])
        diff = max(abs(a - b) for a, b in zip(json.loads(body)["positions"], lib_pos))
    mm = mp
    report(st == 201 and diff < 4 * bound, "draco_mixed_point_id_examples_remapped", "status %s %s diff %g" % (st, mp if st != 201 else "", diff))
    # a Draco reference with point ids (permuted) and OBJ examples
    st, mr = upload(("reference", "ref.drc", "application/x-draco", perm[-1]),
                    [("example", os.path.basename(e), None, open(e, "rb").read()) for e in ex_objs])
    report(st == 201 and mr["vertices"] == nv, "draco_point_id_reference_with_obj_examples", "%s %s" % (st, mr))
    if st == 201:
        st2, mesh = d.json("GET", "/v1/models/%s/mesh" % mr["id"])
        report(max(abs(a - b) for a, b in zip(mesh["positions"], ref)) <= bound, "draco_reference_in_point_id_order", "")
    # raw Draco body: reference and sole example
    st, mraw = d.json("POST", "/v1/models?name=raw", seq_ref, {"Content-Type": "application/x-draco"})
    report(st == 201 and mraw["vertices"] == nv and mraw["examples"] == 1 and mraw["name"] == "raw",
           "draco_raw_body_upload", "%s %s" % (st, mraw))

    # Accept: application/x-draco answers, decoded by the real draco_decoder
    s, (st, h, body) = solve(mm["id"])
    exact = json.loads(body)["positions"]
    for b in (11, 14, 16):
        st, hh, drc = d.request("GET", "/v1/sessions/%s/mesh?bits=%d" % (s["id"], b),
                                headers={"Authorization": "Bearer " + s["token"], "Accept": "application/x-draco"})
        path = os.path.join(tmp, "answer%d.drc" % b)
        open(path, "wb").write(drc)
        dec = mkd.draco_decode(path, tmp)
        bd = mkd.q_bound(exact, b)
        diff = max(abs(a - c) for a, c in zip(dec, exact)) if len(dec) == len(exact) else float("inf")
        report(st == 200 and hh.get("content-type") == "application/x-draco" and len(dec) == 3 * nv and diff <= bd,
               "draco_answer_%dbits_draco_decoder" % b, "status %s, %d values, error %g > bound %g" % (st, len(dec), diff, bd))
        print("# Draco answer %d bits: %d bytes (float32 %d), error %.3g <= %.3g" % (b, len(drc), 12 * nv, diff, bd))
    st, hh, drc = d.request("GET", "/v1/sessions/%s/mesh?bits=99" % s["id"],
                            headers={"Authorization": "Bearer " + s["token"], "Accept": "application/x-draco"})
    report(st == 400, "draco_answer_bad_bits", str(st))

    # a Draco handle update over HTTP equals the JSON update within quantization
    hp = os.path.join(tmp, "handles.drc")
    args = []
    for hd in handles["handles"]:
        args += [str(hd["vertex"])] + ["%.9g" % x for x in hd["position"]]
    subprocess.run([tool, "handles", hp, "16"] + args, check=True, env=tool_env)
    hbytes = open(hp, "rb").read()
    hb = mkd.q_bound([x for hd in handles["handles"] for x in hd["position"]], 16)
    s2, (st, h, body) = solve(mm["id"], hbytes, {"Content-Type": "application/x-draco"})
    diff = max(abs(a - b) for a, b in zip(json.loads(body)["positions"], exact)) if st == 200 else float("inf")
    report(st == 200 and diff < 10 * hb + 1e-9, "draco_handle_update_http", "status %s %s diff %g (handle bound %g)" % (st, body[:200] if st != 200 else "", diff, hb))

    # bad Draco input: clear errors, daemon stays up
    for name, data, want in [("draco_bad_truncated", seq_ex[0][: len(seq_ex[0]) // 2], 422),
                             ("draco_bad_garbage", b"DRACO" + os.urandom(300), 422),
                             ("draco_bad_empty", b"", 422),
                             ("draco_bad_point_cloud_as_mesh", open(cloud, "rb").read(), 422)]:
        st, obj = d.json("POST", "/v1/models", data, {"Content-Type": "application/x-draco"})
        report(st == want and isinstance(obj, dict) and "error" in obj, name, "%s %s" % (st, obj))
    st, obj = upload(obj_ref_part, [("example", "bad.drc", "application/x-draco", b"DRACO\x02\x02" + b"\xff" * 64)])
    report(st == 422 and "error" in obj, "draco_bad_example_part", "%s %s" % (st, obj))
    st, sx = d.json("POST", "/v1/sessions", {"model": mm["id"]})
    for name, data in [("draco_bad_handles_no_ids", open(cloud, "rb").read()), ("draco_bad_handles_garbage", b"\x00" * 50)]:
        st, obj = d.json("PUT", "/v1/sessions/%s/handles" % sx["id"], data,
                         {"Authorization": "Bearer " + sx["token"], "Content-Type": "application/x-draco"})
        report(st == 422 and "error" in obj, name, "%s %s" % (st, obj))
    subprocess.run([tool, "handles", hp, "14", str(nv + 10), "0", "0", "0"], check=True, env=tool_env)
    st, obj = d.json("PUT", "/v1/sessions/%s/handles" % sx["id"], open(hp, "rb").read(),
                     {"Authorization": "Bearer " + sx["token"], "Content-Type": "application/x-draco"})
    report(st == 422 and obj["error"]["code"] == "invalid_handles", "draco_bad_handle_vertex_range", "%s %s" % (st, obj))

    # WebSocket: format=draco frames and a binary Draco handle update
    try:
        import websockets
    except ImportError:
        mkd.skip("draco_ws", "python3-websockets missing")
        d.stop()
        return

    async def ws_part():
        st, s = d.json("POST", "/v1/sessions", {"model": mm["id"]})
        url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&format=draco&bits=14" % (d.port, s["id"], s["token"])
        async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
            await ws.recv()
            await ws.recv()
            await ws.send(hbytes)  # binary: a Draco point cloud of handles
            while True:
                m = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(m, str):
                    j = json.loads(m)
                    if j["type"] in ("solved", "error"):
                        break
            b = await asyncio.wait_for(ws.recv(), 10)
            magic, ver, fmt, flags, seq, n = struct.unpack("<4sBBHII", b[:16])
            path = os.path.join(tmp, "ws.drc")
            open(path, "wb").write(b[16:])
            dec = mkd.draco_decode(path, tmp)
            diff = max(abs(a - c) for a, c in zip(dec, exact)) if len(dec) == 3 * nv else float("inf")
            report(j["type"] == "solved" and j["seq"] == 1 and fmt == 2 and n == nv and diff < 10 * hb + mkd.q_bound(exact, 14),
                   "draco_ws_binary_update_and_draco_frames", "%s fmt %d n %d diff %g" % (j.get("type"), fmt, n, diff))
            await ws.send(b"not draco")
            while True:
                j = json.loads(await asyncio.wait_for(ws.recv(), 10)) if True else None
                if isinstance(j, dict) and j.get("type") == "error":
                    break
            report(j["error"]["code"] in ("invalid_mesh", "invalid_handles"), "draco_ws_bad_binary_error_event", str(j))
    asyncio.run(ws_part())
    report(d.healthy(), "draco_daemon_healthy_after_bad_input", "")
    d.stop()


if __name__ == "__main__":
    mkd.run_main("test_daemon_draco", main)
