#!/usr/bin/python3
"""meshikd over WebSocket with a real third-party client (Debian's
python3-websockets) and with hand-made frames on a raw socket:
handshake, updates, positions equal to the library's solve, coalescing,
shared sessions (join / leave / late joiner / two people moving different
handles), ping/pong, fragmentation, broken frames and their close codes,
idle timeout, a client that stops reading, and close 1001 on SIGTERM.

Tolerances: float32 frames agree with the library's doubles to float32
rounding (1e-6 of the mesh size asserted); quant16 within its stated bound
(box extent / 131070 per axis, plus float32 rounding), over the welcome's
session box ("quant_box", no box in the frame) and, for a pose that leaves
that box, over the frame's own box.
"""
import asyncio
import base64
import json
import os
import socket
import struct
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402

try:
    import websockets
except ImportError:  # pragma: no cover
    websockets = None


def frame_positions(b, quant_box=None):
    """seq, positions (and for quant16 the 6-float box used and the flags).
    quant_box: the welcome's {"min", "max"}, for quant16 frames with flag 1
    (no box of their own)."""
    magic, ver, fmt, flags, seq, n = struct.unpack("<4sBBHII", b[:16])
    assert magic == b"MIKP" and ver == 1, (magic, ver)
    if fmt == 0:
        assert flags == 0 and len(b) == 16 + 12 * n, (flags, len(b))
        return seq, list(struct.unpack("<%df" % (3 * n), b[16:16 + 12 * n]))
    if fmt == 1:
        if flags == 1:
            assert quant_box is not None, "boxless quant16 frame without a session box"
            box = tuple(quant_box["min"]) + tuple(quant_box["max"])
            q = delta_decode(b[16:], 3 * n)
        else:
            assert flags == 0 and len(b) == 40 + 6 * n, (flags, len(b), n)
            box = struct.unpack("<6f", b[16:40])
            q = struct.unpack("<%dH" % (3 * n), b[40:40 + 6 * n])
        return seq, [box[i % 3] + q[i] * (box[3 + i % 3] - box[i % 3]) / 65535.0 for i in range(3 * n)], box, flags
    raise ValueError("format %d" % fmt)


def delta_decode(p, count):
    """PROTOCOL.md's session-box payload: per coordinate a zigzag LEB128
    delta from the same axis of the previous vertex; all bytes consumed."""
    q, prev, at = [], [0, 0, 0], 0
    for i in range(count):
        z, shift = 0, 0
        while True:
            assert shift < 21 and at < len(p), "bad varint"
            z |= (p[at] & 0x7F) << shift
            at, shift = at + 1, shift + 7
            if not p[at - 1] & 0x80:
                break
        v = prev[i % 3] + ((z >> 1) if not z & 1 else -(z >> 1) - 1)
        assert 0 <= v <= 65535, v
        prev[i % 3] = v
        q.append(v)
    assert at == len(p), "%d bytes left over" % (len(p) - at)
    return q


def is_float32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0] == x


async def recv_json(ws, timeout=10):
    while True:
        m = await asyncio.wait_for(ws.recv(), timeout)
        if isinstance(m, str):
            return json.loads(m)


async def recv_until(ws, pred, timeout=15):
    """Receives until a JSON message satisfies pred; returns (msg, following binary frame)."""
    deadline = time.time() + timeout
    while True:
        m = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.time()))
        if isinstance(m, str):
            j = json.loads(m)
            if pred(j):
                b = None
                if j["type"] in ("solved", "welcome"):
                    b = await asyncio.wait_for(ws.recv(), 10)
                return j, b


# ---------------------------------------------------------------- raw socket client
def raw_connect(port, path):
    sk = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    sk.sendall(("GET %s HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                "Sec-WebSocket-Key: %s\r\nSec-WebSocket-Version: 13\r\n\r\n" % (path, port, key)).encode())
    data = b""
    while b"\r\n\r\n" not in data:
        c = sk.recv(4096)
        if not c:
            raise IOError("closed during handshake")
        data += c
    head, _, rest = data.partition(b"\r\n\r\n")
    if not head.startswith(b"HTTP/1.1 101"):
        raise IOError(head.decode(errors="replace"))
    return sk, rest


def raw_frame(opcode, payload, mask=True, fin=True, length=None):
    n = len(payload) if length is None else length
    b0 = (0x80 if fin else 0) | opcode
    mbit = 0x80 if mask else 0
    if n < 126:
        hdr = struct.pack("!BB", b0, mbit | n)
    elif n < 65536:
        hdr = struct.pack("!BBH", b0, mbit | 126, n)
    else:
        hdr = struct.pack("!BBQ", b0, mbit | 127, n)
    if mask:
        k = os.urandom(4)
        payload = bytes(c ^ k[i % 4] for i, c in enumerate(payload))
        hdr += k
    return hdr + payload


def raw_read_frames(sk, buf, until_close=True, timeout=10):
    """Yields (opcode, payload) of server frames until a close frame or EOF."""
    sk.settimeout(timeout)
    out = []
    while True:
        while len(buf) >= 2:
            b0, b1 = buf[0], buf[1]
            n = b1 & 0x7F
            off = 2
            if n == 126:
                if len(buf) < 4:
                    break
                n = struct.unpack("!H", buf[2:4])[0]
                off = 4
            elif n == 127:
                if len(buf) < 10:
                    break
                n = struct.unpack("!Q", buf[2:10])[0]
                off = 10
            if len(buf) < off + n:
                break
            out.append((b0 & 0x0F, buf[off:off + n]))
            buf = buf[off + n:]
            if out[-1][0] == 8 and until_close:
                return out
        try:
            c = sk.recv(65536)
        except (socket.timeout, ConnectionResetError):
            return out
        if not c:
            return out
        buf += c


def close_code(frames):
    for op, p in frames:
        if op == 8:
            return struct.unpack("!H", p[:2])[0] if len(p) >= 2 else 1005
    return None


# ---------------------------------------------------------------- the tests
async def run(d, bar, lib, handles, nv, scale):
    port = d.port
    st, m = d.json("GET", "/v1/models")
    mid = m["models"][0]["id"]

    def session():
        st, s = d.json("POST", "/v1/sessions", {"model": mid})
        assert st == 201
        return s

    def url(s, extra=""):
        return "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s%s" % (port, s["id"], s["token"], extra)

    ref_pos = mkd.read_obj_positions(os.path.join(bar, "reference.obj"))
    # 1. handshake, welcome, initial positions
    s = session()
    async with websockets.connect(url(s, "&name=alice"), ping_interval=None, max_size=2 ** 24) as ws:
        w = await recv_json(ws)
        b = await asyncio.wait_for(ws.recv(), 10)
        seq, pos = frame_positions(b)
        report(w["type"] == "welcome" and w["session"] == s["id"] and w["pose"] == 0 and w["handles"] == []
               and w["clients"] == [{"id": w["client"], "name": "alice"}] and len(pos) == 3 * nv
               and mkd.max_rel_diff(pos, ref_pos) < 1e-6, "ws_handshake_welcome_state", str(w)[:200])
        # 2. an update solves like the library
        await ws.send(json.dumps({"type": "update", "seq": 1, "set": handles["handles"]}))
        j, b = await recv_until(ws, lambda j: j["type"] == "solved")
        seq, pos = frame_positions(b)
        diff = max(abs(a - c) for a, c in zip(pos, lib)) / scale
        report(j["seq"] == 1 and seq == 1 and j["pose"] == 1 and j["answers"] == [{"client": w["client"], "seq": 1}]
               and diff < 1e-6 and len(j["handles"]) == len(handles["handles"]),
               "ws_update_equals_library", "seq %s diff %g" % (j.get("seq"), diff))
        # ping / pong
        t0 = time.time()
        pong = await ws.ping(b"hello")
        await asyncio.wait_for(pong, 5)
        report(True, "ws_ping_pong", "")
        print("# ws ping round trip %.3f ms" % ((time.time() - t0) * 1000))
        # round trip of a small drag (update -> solved + frame)
        tip = [h for h in handles["handles"] if h["position"][0] > 1]
        rts = []
        for i in range(30):
            moved = [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1] + 0.001 * i, h["position"][2]]} for h in tip]
            t0 = time.time()
            await ws.send(json.dumps({"type": "update", "seq": 100 + i, "set": moved}))
            j, b = await recv_until(ws, lambda j: j["type"] == "solved" and j["seq"] == 100 + i)
            rts.append((time.time() - t0) * 1000)
        rts.sort()
        print("# ws update round trip on the %d-vertex bar: p50 %.2f ms, p90 %.2f ms (solve_ms of the last %.2f)" %
              (nv, rts[len(rts) // 2], rts[int(len(rts) * 0.9)], j["solve_ms"]))
        # fragmented text message (3 fragments) is reassembled
        msg = json.dumps({"type": "update", "seq": 500, "set": handles["handles"]})
        k = len(msg) // 3
        await ws.send(iter([msg[:k], msg[k:2 * k], msg[2 * k:]]))
        j, b = await recv_until(ws, lambda j: j["type"] in ("solved", "error") and j["seq"] == 500)
        report(j["type"] == "solved", "ws_fragmented_message", str(j)[:200])
        # bad messages: error events, connection stays
        await ws.send("{not json")
        e1 = await recv_until(ws, lambda j: j["type"] == "error")
        await ws.send(json.dumps({"type": "update", "seq": 501, "set": [{"vertex": nv + 3, "position": [0, 0, 0]}]}))
        e2 = await recv_until(ws, lambda j: j["type"] == "error")
        await ws.send(json.dumps({"type": "dance", "seq": 502}))
        e3 = await recv_until(ws, lambda j: j["type"] == "error")
        await ws.send(json.dumps({"type": "update", "seq": 503, "remove": [h["vertex"] for h in handles["handles"]]}))
        e4 = await recv_until(ws, lambda j: j["type"] == "error")
        await ws.send(json.dumps({"type": "update", "seq": 504, "set": handles["handles"]}))
        j, b = await recv_until(ws, lambda j: j["type"] == "solved" and j["seq"] == 504)
        report(e1[0]["error"]["code"] == "invalid_json" and e2[0]["error"]["code"] == "invalid_handles"
               and e2[0]["seq"] == 501 and e3[0]["error"]["code"] == "bad_request"
               and e4[0]["error"]["code"] == "invalid_handles" and e4[0]["seq"] == 503 and j["type"] == "solved",
               "ws_bad_messages_get_error_events", "%s %s %s %s" % (e1[0], e2[0], e3[0], e4[0]))

    # 3. coalescing: 200 updates sent without waiting
    s = session()
    async with websockets.connect(url(s), ping_interval=None, max_size=2 ** 24) as ws:
        await recv_json(ws)
        await ws.recv()
        base = [h for h in handles["handles"] if h["position"][0] <= 1]
        tip = [h for h in handles["handles"] if h["position"][0] > 1]
        last = None
        for i in range(1, 201):
            moved = [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1] + 0.002 * i, h["position"][2]]} for h in tip]
            last = base + moved
            await ws.send(json.dumps({"type": "update", "seq": i, "set": last}))
        solved = 0
        seqs = []
        while True:
            j, b = await recv_until(ws, lambda j: j["type"] == "solved", timeout=30)
            solved += 1
            seqs.append(j["seq"])
            if j["seq"] == 200:
                break
        seq, pos = frame_positions(b)
        want = mkd.library_solve(os.path.join(bar, "reference.obj"),
                                 [os.path.join(bar, "poses", p) for p in sorted(os.listdir(os.path.join(bar, "poses")))],
                                 {"handles": last})
        diff = max(abs(a - c) for a, c in zip(pos, want)) / scale
        report(solved < 100 and seqs == sorted(seqs) and seq == 200 and diff < 1e-5, "ws_coalescing_200_updates",
               "%d solves for 200 updates, last seq %d, diff %g" % (solved, seq, diff))
        print("# coalescing: 200 updates -> %d solves" % solved)

    # 4. shared session: three clients, one moves, all see it; late joiner; leave
    s = session()
    async with websockets.connect(url(s, "&name=a"), ping_interval=None) as A, \
            websockets.connect(url(s, "&name=b"), ping_interval=None) as B, \
            websockets.connect(url(s, "&name=c"), ping_interval=None) as C:
        wa = await recv_json(A)
        await A.recv()
        wb = await recv_json(B)
        await B.recv()
        wc = await recv_json(C)
        await C.recv()
        ja, _ = await recv_until(A, lambda j: j["type"] == "join" and j["client"]["name"] == "c")
        jb, _ = await recv_until(B, lambda j: j["type"] == "join" and j["client"]["name"] == "c")
        report(len(wc["clients"]) == 3 and {c["name"] for c in wc["clients"]} == {"a", "b", "c"}
               and ja["client"]["id"] == wc["client"], "ws_shared_join_announced", str(wc["clients"]))
        await A.send(json.dumps({"type": "update", "seq": 5, "set": handles["handles"]}))
        got = []
        for X in (A, B, C):
            j, b = await recv_until(X, lambda j: j["type"] == "solved")
            got.append((j, frame_positions(b)[1]))
        same = all(g[0]["pose"] == got[0][0]["pose"] and g[1] == got[0][1] for g in got)
        report(same and got[0][0]["seq"] == 5 and got[1][0]["seq"] == 0 and got[2][0]["seq"] == 0
               and got[1][0]["answers"] == [{"client": wa["client"], "seq": 5}]
               and max(abs(a - c) for a, c in zip(got[1][1], lib)) / scale < 1e-6,
               "ws_shared_all_receive_pose", "%s" % [g[0]["seq"] for g in got])
        # two people moving different handles: A the tip, B the base; both honoured
        tip = [h for h in handles["handles"] if h["position"][0] > 1]
        base = [h for h in handles["handles"] if h["position"][0] <= 1]
        tip2 = [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1] + 0.5, h["position"][2]]} for h in tip]
        base2 = [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1], h["position"][2] + 0.25]} for h in base]
        await asyncio.gather(A.send(json.dumps({"type": "update", "seq": 6, "set": tip2})),
                             B.send(json.dumps({"type": "update", "seq": 1, "set": base2})))
        ja, _ = await recv_until(A, lambda j: j["type"] == "solved" and j["seq"] == 6)
        jb, _ = await recv_until(B, lambda j: j["type"] == "solved" and j["seq"] == 1)
        # the latest pose includes both edits
        st, state = d.json("GET", "/v1/sessions/%s?token=%s" % (s["id"], s["token"]))
        hs = {h["vertex"]: h for h in state["handles"]}
        ok = all(hs[h["vertex"]]["position"] == h["position"] and hs[h["vertex"]]["owner"] == wa["client"] for h in tip2) and \
            all(hs[h["vertex"]]["position"] == h["position"] and hs[h["vertex"]]["owner"] == wb["client"] for h in base2)
        want = mkd.library_solve(os.path.join(bar, "reference.obj"),
                                 [os.path.join(bar, "poses", p) for p in sorted(os.listdir(os.path.join(bar, "poses")))],
                                 {"handles": tip2 + base2})
        st, cur = d.json("GET", "/v1/sessions/%s/mesh?token=%s" % (s["id"], s["token"]))
        diff = max(abs(a - c) for a, c in zip(cur["positions"], want)) / scale
        report(ok and len(hs) == len(handles["handles"]) and diff < 1e-5, "ws_two_clients_different_handles",
               "handles ok %s, diff %g" % (ok, diff))
        # late joiner gets the full state
        async with websockets.connect(url(s, "&name=late"), ping_interval=None) as D:
            wd = await recv_json(D)
            bd = await D.recv()
            seq, pos = frame_positions(bd)
            st, state = d.json("GET", "/v1/sessions/%s?token=%s" % (s["id"], s["token"]))
            report(wd["pose"] == state["pose"] and wd["handles"] == state["handles"] and wd["weights"] == state["weights"]
                   and len(wd["clients"]) == 4 and max(abs(a - c) for a, c in zip(pos, cur["positions"])) / scale < 1e-6,
                   "ws_late_joiner_full_state", "pose %s vs %s" % (wd["pose"], state["pose"]))
        lv, _ = await recv_until(A, lambda j: j["type"] == "leave")
        report(lv["client"] == wd["client"], "ws_leave_announced", str(lv))

    # 5. quant16 format within its bound: the welcome announces the session
    # box (the model's bounds grown by 25% of the largest extent, float32
    # rounded outward); poses inside it come without a box, delta coded
    # (smaller than the frame with its own box, or the encoder sends that)
    s = session()
    st, mdl = d.json("GET", "/v1/models/%s" % mid)
    bmin, bmax = mdl["bounds"]["min"], mdl["bounds"]["max"]
    margin = 0.25 * max(bmax[k] - bmin[k] for k in range(3))
    async with websockets.connect(url(s, "&format=quant16"), ping_interval=None) as ws:
        w = await recv_json(ws)
        qb = w.get("quant_box") or {"min": [0] * 3, "max": [0] * 3}
        # outward to float32: within one float32 step (2^-23 relative) of the grown box
        grown_ok = all(is_float32(qb["min"][k]) and is_float32(qb["max"][k])
                       and bmin[k] - margin - 2 ** -22 * (abs(bmin[k]) + margin) <= qb["min"][k] <= bmin[k] - margin
                       and bmax[k] + margin <= qb["max"][k] <= bmax[k] + margin + 2 ** -22 * (abs(bmax[k]) + margin)
                       for k in range(3))
        report("quant_box" in w and grown_ok, "ws_welcome_quant_box", "%s vs bounds %s %s" % (w.get("quant_box"), bmin, bmax))
        st, state = d.json("GET", "/v1/sessions/%s?token=%s" % (s["id"], s["token"]))
        report(st == 200 and state.get("quant_box") == w.get("quant_box"), "http_session_quant_box",
               "%s %s" % (st, state.get("quant_box")))
        b = await ws.recv()
        seq, pos, box, flags = frame_positions(b, qb)
        report(flags == 1 and len(b) < 16 + 24 + 6 * nv and mkd.max_rel_diff(pos, ref_pos) < 1e-4,
               "ws_quant16_welcome_frame_boxless", "flags %d len %d" % (flags, len(b)))
        await ws.send(json.dumps({"type": "replace", "seq": 1, "handles": handles["handles"]}))
        j, b = await recv_until(ws, lambda j: j["type"] == "solved")
        seq, pos, box, flags = frame_positions(b, qb)
        bound = [(box[3 + k] - box[k]) / 131070 + 1e-6 * scale for k in range(3)]
        ok = all(abs(pos[i] - lib[i]) <= bound[i % 3] for i in range(3 * nv))
        report(ok and flags == 1 and len(b) < 16 + 24 + 6 * nv, "ws_quant16_within_bound",
               "flags %d len %d" % (flags, len(b)))
        # a handle dragged beyond the session box: the frame carries its own
        # box (the pose's bounds) and the bound holds over it
        far = json.loads(json.dumps(handles["handles"]))
        far[0]["position"] = [qb["max"][0] + margin, far[0]["position"][1], far[0]["position"][2]]
        await ws.send(json.dumps({"type": "replace", "seq": 2, "handles": far}))
        j, b = await recv_until(ws, lambda j: j["type"] == "solved" and j["seq"] == 2)
        seq, pos, box, flags = frame_positions(b, qb)
        st, cur = d.json("GET", "/v1/sessions/%s/mesh?token=%s" % (s["id"], s["token"]))
        exact = cur.get("positions", []) if st == 200 else []
        bound = [(box[3 + k] - box[k]) / 131070 + 1e-6 * scale for k in range(3)]
        ok = len(exact) == 3 * nv and all(abs(pos[i] - exact[i]) <= bound[i % 3] for i in range(3 * nv))
        report(ok and flags == 0 and len(b) == 16 + 24 + 6 * nv and box[3] >= far[0]["position"][0],
               "ws_quant16_outside_session_box_boxed", "flags %d len %d box %s" % (flags, len(b), box))

    # 6. wrong token: HTTP 401 before the upgrade; unknown session 404
    s = session()
    try:
        async with websockets.connect("ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % (port, s["id"], "0" * 32)):
            pass
        report(False, "ws_wrong_token_refused", "connected")
    except websockets.exceptions.InvalidStatusCode as e:
        report(e.status_code == 401, "ws_wrong_token_refused", str(e))
    st, obj = d.json("GET", "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
    report(st == 426 and obj["error"]["code"] == "upgrade_required", "ws_plain_get_upgrade_required", "%s %s" % (st, obj))

    # 7. broken frames on a raw socket: the right close code, daemon stays up
    cases = [("ws_close_unmasked_frame", raw_frame(1, b'{"type":"update"}', mask=False), 1002),
             ("ws_close_bad_opcode", raw_frame(3, b"xx"), 1002),
             ("ws_close_oversized_message", raw_frame(2, b"", length=2 * 1024 * 1024), 1009),
             ("ws_close_invalid_utf8", raw_frame(1, b"\xff\xfe{}"), 1007),
             ("ws_close_fragmented_control", raw_frame(9, b"p", fin=False), 1002),
             ("ws_close_continuation_without_start", raw_frame(0, b"abc"), 1002)]
    for name, data, want in cases:
        sk, rest = raw_connect(port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
        sk.sendall(data)
        frames = raw_read_frames(sk, rest)
        code = close_code(frames)
        sk.close()
        report(code == want, name, "close code %s, want %s" % (code, want))
    # random bytes after the handshake: some close code (or a dropped
    # connection), never a crash; valid frames with random payloads: error
    # events or a close
    rnd = __import__("random").Random(7)
    for i in range(40):
        sk, rest = raw_connect(port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
        if i % 2:
            sk.sendall(bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 300))))
        else:
            sk.sendall(raw_frame(rnd.choice([1, 2]), bytes(rnd.randrange(256) for _ in range(rnd.randrange(0, 300)))))
            sk.sendall(raw_frame(8, struct.pack("!H", 1000)))
        raw_read_frames(sk, rest, timeout=3)
        sk.close()
    report(d.healthy(), "ws_random_bytes_daemon_stays_up", "")
    # a peer close is echoed
    sk, rest = raw_connect(port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
    sk.sendall(raw_frame(8, struct.pack("!H", 1000) + b"bye"))
    code = close_code(raw_read_frames(sk, rest))
    sk.close()
    report(code == 1000, "ws_close_handshake_echo", "code %s" % code)
    # raw ping gets a pong with the same payload
    sk, rest = raw_connect(port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
    sk.sendall(raw_frame(9, b"abc123"))
    frames = []
    sk.settimeout(5)
    buf = rest
    deadline = time.time() + 5
    while time.time() < deadline and not any(op == 10 for op, _ in frames):
        frames = raw_read_frames(sk, buf, until_close=False, timeout=1)
    sk.close()
    report(any(op == 10 and p == b"abc123" for op, p in frames), "ws_raw_ping_pong", str([op for op, _ in frames]))

    # 8. idle timeout (--ws-idle-s 2): the server pings after 1 s of silence;
    # a client that answers (websockets does) stays, one that does not
    # (a raw socket) is closed with 1001
    async with websockets.connect(url(s), ping_interval=None) as ws:
        await recv_json(ws)
        await ws.recv()
        await asyncio.sleep(4.5)
        st, state = d.json("GET", "/v1/sessions/%s?token=%s" % (s["id"], s["token"]))
        report(len(state["clients"]) == 1 and not ws.closed, "ws_idle_pinged_client_stays",
               "clients %s closed %s" % (state["clients"], ws.closed))
    # not before the configured 2 s (from before the upgrade was sent, which
    # the server's clock cannot precede); no upper bound but the 5x read window
    t0 = time.time()
    sk, rest = raw_connect(port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
    frames = raw_read_frames(sk, rest, timeout=5 * 2)
    took = time.time() - t0
    sk.close()
    report(close_code(frames) == 1001 and any(op == 9 for op, _ in frames) and took >= 2 - 0.05,
           "ws_idle_timeout", "ops %s code %s after %.1fs" % ([op for op, _ in frames], close_code(frames), took))

    # 9. a client that stops reading does not hold anyone up
    s = session()
    sk, rest = raw_connect(port, "/v1/sessions/%s/ws?token=%s&name=sleepy" % (s["id"], s["token"]))
    sk.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    async with websockets.connect(url(s, "&name=busy"), ping_interval=None, max_size=2 ** 24) as ws:
        await recv_json(ws)
        await ws.recv()
        t0 = time.time()
        tip = [h for h in handles["handles"] if h["position"][0] > 1]
        base = [h for h in handles["handles"] if h["position"][0] <= 1]
        for i in range(1, 301):
            moved = [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1] + 0.001 * i, h["position"][2]]} for h in tip]
            await ws.send(json.dumps({"type": "update", "seq": i, "set": base + moved}))
            if i % 50 == 0:
                await recv_until(ws, lambda j: j["type"] == "solved" and j["seq"] == i, timeout=20)
        # every 50th answer came (recv_until's 20 s is a hang guard, not a time goal)
        elapsed = time.time() - t0
        healthy = d.healthy()
        report(healthy, "ws_slow_reader_does_not_block", "%.1fs, healthy %s" % (elapsed, healthy))
    sk.close()
    m = d.metrics()
    print("# slow reader: %d unsent poses replaced by newer ones" % m["meshikd_websocket_poses_dropped_total"])

    # 10. deleting the session closes its clients with 1001
    s = session()
    async with websockets.connect(url(s), ping_interval=None) as ws:
        await recv_json(ws)
        await ws.recv()
        d.request("DELETE", "/v1/sessions/" + s["id"], headers={"Authorization": "Bearer " + s["token"]})
        try:
            while True:
                await asyncio.wait_for(ws.recv(), 10)
        except websockets.exceptions.ConnectionClosed as e:
            report(e.code == 1001, "ws_session_delete_closes_1001", "code %s" % e.code)
    report(d.healthy(), "ws_daemon_healthy_after_all", "")
    time.sleep(0.3)
    m = d.metrics()
    report(m["meshikd_websocket_clients"] == 0, "ws_no_client_leak", "clients gauge %s" % m["meshikd_websocket_clients"])


async def sigterm_test(d, handles):
    st, m = d.json("GET", "/v1/models")
    st, s = d.json("POST", "/v1/sessions", {"model": m["models"][0]["id"]})
    async with websockets.connect("ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % (d.port, s["id"], s["token"]),
                                  ping_interval=None) as ws:
        await recv_json(ws)
        await ws.recv()
        await ws.send(json.dumps({"type": "update", "seq": 1, "set": handles["handles"]}))
        d.proc.send_signal(15)
        code = None
        got_solved = False
        try:
            while True:
                msg = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(msg, str) and json.loads(msg)["type"] == "solved":
                    got_solved = True
        except websockets.exceptions.ConnectionClosed as e:
            code = e.code
        rc = d.proc.wait(15)
        report(code == 1001 and rc == 0, "ws_sigterm_closes_1001",
               "close code %s, exit %s (in-flight solve answered: %s)" % (code, rc, got_solved))


def main():
    if websockets is None:
        mkd.skip("test_daemon_ws", "python3-websockets is not installed")
        return
    tmp = tempfile.mkdtemp(prefix="meshikd-ws-")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar)
    handles = json.load(open(os.path.join(bar, "handles.json")))
    ref_obj = os.path.join(bar, "reference.obj")
    examples = [os.path.join(bar, "poses", p) for p in sorted(os.listdir(os.path.join(bar, "poses")))]
    lib = mkd.library_solve(ref_obj, examples, handles)
    ref = mkd.read_obj_positions(ref_obj)
    nv = len(ref) // 3
    scale = max(abs(x) for x in ref)
    d = mkd.start("--ws-max-message-mb", "1", "--ws-idle-s", "2", "--quiet")
    fields = [("name", None, None, b"bar"), ("reference", "reference.obj", None, open(ref_obj, "rb").read())] + \
             [("example", os.path.basename(e), None, open(e, "rb").read()) for e in examples]
    body, ctype = mkd.multipart(fields)
    st, mm = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    assert st == 201, (st, mm)
    asyncio.run(run(d, bar, lib, handles, nv, scale))
    d.stop()
    d = mkd.start("--quiet")
    body, ctype = mkd.multipart(fields)
    d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    asyncio.run(sigterm_test(d, handles))
    d.stop()


if __name__ == "__main__":
    mkd.run_main("test_daemon_ws", main)
