#!/usr/bin/python3
"""meshikd's reduced mode over WebSocket and with Draco answers, on a bar
the project generates (mkd.py), with Debian's python3-websockets and the
real draco_decoder:
  - a WebSocket update to a reduced session solves like the library
    (meshik-solve --mode reduced, same B): the float32 frame is its answer
    rounded (1e-6 of the mesh size);
  - a drag over WebSocket meets its handles in every frame (hard
    constraints on the subspace, to float32 rounding), and its last frame
    is the answer of a twin HTTP session that took the same handle sets;
  - Draco answers of a reduced session (GET .../mesh with Accept
    application/x-draco, and format=draco frames) decode within Draco's
    quantization bound (half a step of the box's extent over 2^bits - 1,
    plus float32 rounding) of the JSON answer.
"""
import asyncio
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402

try:
    import websockets
except ImportError:  # pragma: no cover
    websockets = None

BONES = 6


def library_reduced(bar, handles, tmp):
    hp, out = os.path.join(tmp, "h.json"), os.path.join(tmp, "lib.obj")
    json.dump({"handles": handles}, open(hp, "w"))
    cmd = [os.path.join(mkd.BUILD, "meshik-solve"), "--reference", os.path.join(bar, "reference.obj"),
           "--handles", hp, "--out", out, "--mode", "reduced", "--bones", str(BONES)]
    for p in sorted(os.listdir(os.path.join(bar, "poses"))):
        cmd += ["--example", os.path.join(bar, "poses", p)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return mkd.read_obj_positions(out)


def handle_error(pos, handles):
    return max(max(abs(pos[3 * h["vertex"] + c] - h["position"][c]) for c in range(3)) for h in handles)


def float32_frame(b):
    magic, ver, fmt, flags, seq, n = struct.unpack("<4sBBHII", b[:16])
    assert magic == b"MIKP" and ver == 1 and fmt == 0, (magic, ver, fmt)
    return seq, list(struct.unpack("<%df" % (3 * n), b[16:16 + 12 * n]))


async def solved_and_frame(ws, seq):
    """The 'solved' event of update seq and the binary frame after it."""
    j = None
    while True:
        m = await asyncio.wait_for(ws.recv(), 30)
        if isinstance(m, str):
            e = json.loads(m)
            if e.get("type") == "error":
                raise AssertionError("error event: %s" % m)
            if e.get("type") == "solved" and e.get("seq") == seq:
                j = e
        elif j is not None:
            return j, m


def drag_sets(handles, steps):
    """The handle sets of a small drag of the bar's tip ring, moved as one
    (a ring is flat: one bone can move it rigidly, not one vertex alone)."""
    return [[{"vertex": h["vertex"],
              "position": [h["position"][0] - 0.05 * k, h["position"][1] + 0.08 * k, h["position"][2]]
              if h["position"][0] > 5 else h["position"]} for h in handles] for k in range(1, steps + 1)]


async def ws_part(d, sid, token, handles, lib, scale, twin):
    url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % (d.port, sid, token)
    async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
        w = json.loads(await asyncio.wait_for(ws.recv(), 10))
        await asyncio.wait_for(ws.recv(), 10)  # the initial positions
        await ws.send(json.dumps({"type": "update", "seq": 1, "set": handles}))
        j, b = await solved_and_frame(ws, 1)
        seq, pos = float32_frame(b)
        diff = max(abs(a - c) for a, c in zip(pos, lib)) / scale
        report(w.get("type") == "welcome" and seq == 1 and len(pos) == len(lib) and diff < 1e-6,
               "reduced_ws_update_equals_library", "seq %s, %d values, diff %g of the size" % (seq, len(pos), diff))
        worst, last = 0.0, None
        for k, hs in enumerate(drag_sets(handles, 5)):
            await ws.send(json.dumps({"type": "update", "seq": 2 + k, "set": hs}))
            j, b = await solved_and_frame(ws, 2 + k)
            seq, last = float32_frame(b)
            worst = max(worst, handle_error(last, hs) / scale)
        report(worst < 1e-6, "reduced_ws_drag_handles_met", "off by %g of the size" % worst)
        diff = max(abs(a - c) for a, c in zip(last, twin)) / scale
        report(diff < 1e-6, "reduced_ws_drag_equals_http_twin", "last frame %g of the size from the twin's" % diff)


async def ws_draco_part(d, sid, token, handles, exact, tmp):
    url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&format=draco&bits=14" % (d.port, sid, token)
    async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
        await asyncio.wait_for(ws.recv(), 10)
        await asyncio.wait_for(ws.recv(), 10)
        await ws.send(json.dumps({"type": "update", "seq": 7, "set": handles}))
        j, b = await solved_and_frame(ws, 7)
        magic, ver, fmt, flags, seq, n = struct.unpack("<4sBBHII", b[:16])
        path = os.path.join(tmp, "ws.drc")
        open(path, "wb").write(b[16:])
        dec = mkd.draco_decode(path, tmp)
        bd = mkd.q_bound(exact, 14)
        diff = max(abs(a - c) for a, c in zip(dec, exact)) if len(dec) == len(exact) else float("inf")
        report(fmt == 2 and seq == 7 and diff <= bd, "reduced_ws_draco_frame",
               "fmt %d seq %d, error %g > bound %g" % (fmt, seq, diff, bd))


def main():
    tmp = tempfile.mkdtemp(prefix="meshikd-reduced-ws-")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar, "--segments", "24", "--ring", "8", "--bends", "0,60,-60,90")
    handles = json.load(open(os.path.join(bar, "handles.json")))["handles"]
    ref = mkd.read_obj_positions(os.path.join(bar, "reference.obj"))
    scale = max(abs(x) for x in ref)
    lib = library_reduced(bar, handles, tmp)

    d = mkd.start("--quiet")
    st, m = mkd.upload_bar(d, bar)
    assert st == 201, (st, m)

    def session():
        st, s = d.json("POST", "/v1/sessions", {"model": m["id"], "mode": "reduced", "bones": BONES})
        assert st == 201, (st, s)
        return s

    def put(s, hs, seq):
        st, r = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": seq, "handles": hs},
                       {"Authorization": "Bearer " + s["token"]})
        assert st == 200, (st, r)
        return r

    # the twin: the same handle sets over HTTP
    twin = session()
    put(twin, handles, 1)
    for k, hs in enumerate(drag_sets(handles, 5)):
        r = put(twin, hs, 2 + k)
    s = session()
    asyncio.run(ws_part(d, s["id"], s["token"], handles, lib, scale, r["positions"]))

    if shutil.which("draco_decoder") is None:
        mkd.skip("reduced_draco", "draco_decoder is not installed")
    else:
        s = session()
        exact = put(s, handles, 1)["positions"]
        for bits in (11, 14):
            st, hh, drc = d.request("GET", "/v1/sessions/%s/mesh?bits=%d" % (s["id"], bits),
                                    headers={"Authorization": "Bearer " + s["token"], "Accept": "application/x-draco"})
            path = os.path.join(tmp, "answer%d.drc" % bits)
            open(path, "wb").write(drc)
            dec = mkd.draco_decode(path, tmp)
            bd = mkd.q_bound(exact, bits)
            diff = max(abs(a - c) for a, c in zip(dec, exact)) if len(dec) == len(exact) else float("inf")
            report(st == 200 and hh.get("content-type") == "application/x-draco" and diff <= bd,
                   "reduced_draco_answer_%dbits" % bits, "status %s, error %g > bound %g" % (st, diff, bd))
        s = session()
        asyncio.run(ws_draco_part(d, s["id"], s["token"], handles, exact, tmp))
    d.stop()


if __name__ == "__main__":
    mkd.run_main("test_daemon_reduced_ws", main, needs_websockets=True)
