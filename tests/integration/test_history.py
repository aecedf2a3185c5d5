#!/usr/bin/python3
"""Review sessions (issue 12): pose history, past poses, restore, notes.

1. --data-dir. A generated bar, one session, 50 updates (HTTP PUTs with
   float32 answers, the handle set growing and shrinking on the way, and
   WebSocket updates from a named client). GET .../history pages through
   poses 1..50 (pose, client, what changed, weights = the answers');
   GET .../poses/{n} gives every pose's float32 and JSON bytes equal to the
   live answers. Notes: a viewer and an editor add notes (201), a WebSocket
   client receives each as a "note" message, GET .../notes pages them. A
   viewer's restore is 403; an editor's restore of pose 10 makes pose 51
   with pose 10's handles. Hostile from/limit/n/bodies get clear 4xx.
   Then kill -9 and a restart: every pose 1..51 comes back bit for bit
   (float32 and JSON bytes), the notes too (and a second replica on the
   same directory serves the same history before that). With the positions file
   (<id>.hpos) removed, a past pose is rebuilt by a solve: within 2e-4 x
   the bounding-box diagonal of the live pose (the nonlinear solver stops
   at position_tolerance 1e-4 x diagonal; warm and cold solves each lie
   within that of the minimizer, as in test_persistence.py).
   300 random requests on the new endpoints get 2xx or 4xx with an error
   body; DELETE of the session removes its history files.
2. No --data-dir, --history-poses 5: after 8 updates the history keeps
   poses 4..8 (GET .../poses/3 and a restore of pose 2 are 410 gone, 4..8
   are the live bytes) and
   GET /v1/sessions/{id} says "history": {"storage": "memory", "keep": 5}.
"""
import asyncio
import json
import os
import random
import struct
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402

try:
    import websockets
except ImportError:  # pragma: no cover
    websockets = None

NAME = "test_history"
F32 = {"Accept": "application/octet-stream"}
JSN = {"Accept": "application/json"}


def bearer(tok, extra=None):
    h = {"Authorization": "Bearer " + tok}
    h.update(extra or {})
    return h


def make_bar(root):
    d = os.path.join(root, "bar")
    mkd.genbar(d, "--segments", "8", "--ring", "6", "--bends", "0,60,120")
    ref = os.path.join(d, "reference.obj")
    poses = sorted(os.listdir(os.path.join(d, "poses")))
    fields = [("name", None, None, b"hist-bar"), ("reference", "reference.obj", "text/plain", open(ref, "rb").read())]
    fields += [("example", p, "text/plain", open(os.path.join(d, "poses", p), "rb").read()) for p in poses]
    handles = json.load(open(os.path.join(d, "handles.json")))["handles"]
    pos = mkd.read_obj_positions(ref)
    lo = [min(pos[k::3]) for k in range(3)]
    hi = [max(pos[k::3]) for k in range(3)]
    diag = sum((hi[k] - lo[k]) ** 2 for k in range(3)) ** 0.5
    return fields, handles, len(pos) // 3, diag


def drag(handles, k, extra=None):
    out = []
    for h in handles:
        p = list(h["position"])
        if p[0] > 1:
            p = [p[0], p[1] + 0.011 * k, p[2] + 0.004 * k]
        out.append({"vertex": h["vertex"], "position": p})
    if extra is not None:
        out.append(extra)
    return out


def new_session(d, fields):
    body, ctype = mkd.multipart(fields)
    st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    assert st == 201, (st, m)
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    assert st == 201, (st, s)
    return m, s


def put(d, s, hs, conn=None):
    st, h, body = d.request("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": hs},
                            bearer(s["tokens"]["editor"], F32), conn=conn)
    assert st == 200, (st, body[:200])
    return int(h["x-meshik-pose"]), body, h["x-meshik-weights"]


def get_pose(d, s, n, accept=F32, tok=None):
    return d.request("GET", "/v1/sessions/%s/poses/%d" % (s["id"], n),
                     headers=bearer(tok or s["tokens"]["viewer"], accept))


def page_history(d, s, limit):
    out, frm = [], 1
    while frm is not None:
        st, j = d.json("GET", "/v1/sessions/%s/history?from=%d&limit=%d" % (s["id"], frm, limit),
                       headers=bearer(s["tokens"]["viewer"]))
        assert st == 200, (st, j)
        out += j["poses"]
        frm = j["next"]
    return out


async def ws_updates(d, s, handles, start_k, count, live):
    """count WebSocket updates, one at a time, from a client named 'ws-anim';
    records each solved pose's float32 frame into live[pose]."""
    url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&name=ws-anim" % (d.port, s["id"], s["tokens"]["editor"])
    async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
        await asyncio.wait_for(ws.recv(), 10)
        await asyncio.wait_for(ws.recv(), 10)
        for i in range(count):
            k = start_k + i
            await ws.send(json.dumps({"type": "update", "seq": k, "set": drag(handles, k)}))
            while True:
                m = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(m, str) and json.loads(m)["type"] == "solved":
                    j = json.loads(m)
                    frame = await asyncio.wait_for(ws.recv(), 10)
                    live[j["pose"]] = ("ws", j["weights"], frame)
                    break


async def ws_watch_notes(url, got, ready, stop):
    async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
        await asyncio.wait_for(ws.recv(), 10)
        await asyncio.wait_for(ws.recv(), 10)
        ready.set()
        while not stop.is_set():
            try:
                m = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                continue
            if isinstance(m, str) and json.loads(m).get("type") == "note":
                got.append(json.loads(m)["note"])


def f32_frame_positions(frame):
    """The float32 positions of a WebSocket float32 frame (16-byte header)."""
    return frame[16:]


def check_hostile(d, s):
    sid, v, e = s["id"], s["tokens"]["viewer"], s["tokens"]["editor"]
    cases = [
        ("GET", "/v1/sessions/%s/history?from=-1" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/history?from=abc" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/history?limit=0" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/history?limit=100000" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/history?from=99999999999999999999999" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/poses/0" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/poses/abc" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/poses/-3" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/poses/1e5" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/poses/99999999999999999999" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/poses/9999" % sid, None, v, 404),
        ("GET", "/v1/sessions/%s/poses/1" % sid, None, None, 401),
        ("POST", "/v1/sessions/%s/restore" % sid, {"pose": 0}, e, 400),
        ("POST", "/v1/sessions/%s/restore" % sid, {"pose": 1.5}, e, 400),
        ("POST", "/v1/sessions/%s/restore" % sid, {"pose": "3"}, e, 400),
        ("POST", "/v1/sessions/%s/restore" % sid, {"pose": 1e300}, e, 400),
        ("POST", "/v1/sessions/%s/restore" % sid, [1], e, 400),
        ("POST", "/v1/sessions/%s/restore" % sid, b"{not json", e, 400),
        ("POST", "/v1/sessions/%s/restore" % sid, {"pose": 9999}, e, 404),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1, "text": ""}, v, 422),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1, "text": "x" * 5000}, v, 422),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1}, v, 400),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1, "text": 7}, v, 400),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": -1, "text": "a"}, v, 400),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1e20, "text": "a"}, v, 400),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 99999, "text": "a"}, v, 422),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1, "vertex": 10 ** 9, "text": "a"}, v, 422),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1, "vertex": -2, "text": "a"}, v, 400),
        ("POST", "/v1/sessions/%s/notes" % sid, {"pose": 1, "text": "a", "author": "x" * 100}, v, 400),
        ("POST", "/v1/sessions/%s/notes" % sid, b'{"pose": 1, "text": "bad \xff\xfe utf-8"}', v, 422),
        ("POST", "/v1/sessions/%s/notes" % sid, b'{"pose": 1, "text": "\xc0\xaf overlong"}', v, 422),
        ("POST", "/v1/sessions/%s/notes" % sid, b"[", v, 400),
        ("GET", "/v1/sessions/%s/notes?limit=0" % sid, None, v, 400),
        ("GET", "/v1/sessions/%s/notes?from=x" % sid, None, v, 400),
        ("DELETE", "/v1/sessions/%s/notes" % sid, None, v, 405),
    ]
    bad = []
    for method, path, body, tok, want in cases:
        hdr = {"Content-Type": "application/json"} if body is not None else {}
        if tok:
            hdr["Authorization"] = "Bearer " + tok
        st, h, data = d.request(method, path, body, hdr)
        try:
            err = json.loads(data).get("error", {})
        except ValueError:
            err = {}
        if st != want or not err.get("code") or not err.get("message"):
            bad.append("%s %s %r: %d %s (want %d)" % (method, path.split(sid)[1], body if not isinstance(body, bytes) else body[:20], st, data[:100], want))
    report(not bad, NAME + ": hostile from/limit/n/bodies get 4xx with an error body (%d cases)" % len(cases),
           "; ".join(bad))


def fuzz_endpoints(d, s, rounds=300):
    """Random query strings and bodies on the new endpoints: every answer is
    a 2xx or a 4xx with an error body, and the daemon stays up."""
    rnd = random.Random(12)
    sid = s["id"]
    toks = [s["tokens"]["viewer"], s["tokens"]["editor"], "bad", ""]
    junk = ["", "-1", "0", "1", "7", "1e3", "abc", "9" * 30, "%00", "1.5", "+3", "%2B2", "0x10", "18446744073709551615", "%202"]
    vals = [None, True, -1, 0, 1, 2.5, 1e308, -1e308, "x", "", [], {}, [1], {"a": 1}, "\u0000", "\ud800", "é" * 3000]
    bad = []
    for i in range(rounds):
        kind = rnd.randrange(6)
        tok = rnd.choice(toks)
        hdr = {"Authorization": "Bearer " + tok} if tok else {}
        if kind == 0:
            path = "/v1/sessions/%s/history?from=%s&limit=%s" % (sid, rnd.choice(junk), rnd.choice(junk))
            method, body = "GET", None
        elif kind == 1:
            path, method, body = "/v1/sessions/%s/poses/%s" % (sid, rnd.choice(junk) or "x"), "GET", None
            hdr["Accept"] = rnd.choice(["application/octet-stream", "application/json", "application/x-draco", "text/html"])
        elif kind == 2:
            path = "/v1/sessions/%s/export.glb?from=%s&to=%s&fps=%s&interpolation=%s" % (
                sid, rnd.choice(junk), rnd.choice(junk), rnd.choice(junk), rnd.choice(["step", "linear", "", "x"]))
            method, body = "GET", None
        elif kind == 3:
            path, method = "/v1/sessions/%s/restore" % sid, "POST"
            body = {"pose": rnd.choice(vals)} if rnd.random() < 0.8 else bytes(rnd.randrange(256) for _ in range(rnd.randrange(40)))
        else:
            path, method = "/v1/sessions/%s/notes" % sid, rnd.choice(["POST", "POST", "GET"])
            body = {k: rnd.choice(vals) for k in rnd.sample(["pose", "vertex", "text", "author", "x"], rnd.randrange(6))}
            if rnd.random() < 0.2:
                body = bytes(rnd.randrange(256) for _ in range(rnd.randrange(60)))
            if method == "GET":
                path += "?from=%s&limit=%s" % (rnd.choice(junk), rnd.choice(junk))
                body = None
        if isinstance(body, bytes):
            hdr["Content-Type"] = "application/json"
        st, h, data = d.request(method, path, body, hdr)
        if st >= 500 or (st >= 400 and b'"error"' not in data):
            bad.append("%s %s %r: %d %s" % (method, path.split(sid)[1], body if not isinstance(body, bytes) else body[:16], st, data[:80]))
    report(not bad and d.healthy(), NAME + ": %d random requests on history/poses/export/restore/notes: 2xx or 4xx with an error body" % rounds,
           "; ".join(bad[:4]))


def data_dir_part(root):
    data = os.path.join(root, "data")
    fields, handles, nv, diag = make_bar(root)
    d = mkd.start("--data-dir", data, "--fsync", "never", "--quiet", "--threads", "1")
    m, s = new_session(d, fields)
    live = {}
    conn = d.conn()
    extra_v = nv // 2
    k = 0
    for i in range(40):   # HTTP: the set grows at pose 11 and shrinks at pose 21
        k += 1
        ex = {"vertex": extra_v, "position": [0.6, 0.05 * i, 0.0]} if 10 <= i < 20 else None
        pose, f32, w = put(d, s, drag(handles, k, ex), conn)
        live[pose] = ("http", w, f32)
    asyncio.run(ws_updates(d, s, handles, k + 1, 10, live))
    k += 10
    conn.close()
    ok = sorted(live) == list(range(1, 51))
    report(ok, NAME + ": 50 committed updates are poses 1..50", str(sorted(live)[:5]))

    # history, paged
    hist = page_history(d, s, 7)
    nums = [p["pose"] for p in hist]
    bad = []
    if nums != list(range(1, 51)):
        bad.append("poses %s" % nums[:10])
    else:
        if hist[0]["client"] != "http" or hist[45]["client"][:1] != "c" or hist[45]["client_name"] != "ws-anim":
            bad.append("clients %s / %s %s" % (hist[0]["client"], hist[45]["client"], hist[45]["client_name"]))
        ch11 = {c["vertex"]: c for c in hist[10]["changed"]}
        ch21 = {c["vertex"]: c for c in hist[20]["changed"]}
        if extra_v not in ch11 or "position" not in ch11[extra_v]:
            bad.append("pose 11 does not list vertex %d as set: %s" % (extra_v, hist[10]["changed"]))
        if not ch21.get(extra_v, {}).get("removed"):
            bad.append("pose 21 does not list vertex %d as removed: %s" % (extra_v, hist[20]["changed"]))
        if hist[11]["handle_count"] != len(handles) + 1 or hist[30]["handle_count"] != len(handles):
            bad.append("handle counts %d %d" % (hist[11]["handle_count"], hist[30]["handle_count"]))
        for p in hist[:40]:
            w = [float(x) for x in live[p["pose"]][1].split(",")]
            if p["weights"] != w:
                bad.append("pose %d weights %s vs answer %s" % (p["pose"], p["weights"], w))
                break
        if any(p["time"] < 1.6e12 for p in hist):
            bad.append("a time is not Unix ms")
    report(not bad, NAME + ": GET history (limit 7, paged by next) lists poses 1..50 with client, changes, weights", "; ".join(bad))

    # past poses: float32 bytes as live, JSON as GET mesh gave for the current pose
    def live_f32(n):
        kind, _, b = live[n]
        return b if kind == "http" else f32_frame_positions(b)
    bad = [n for n in range(1, 51) if get_pose(d, s, n)[2] != live_f32(n)]
    st, h, js_now = d.request("GET", "/v1/sessions/%s/mesh" % s["id"], headers=bearer(s["tokens"]["viewer"], JSN))
    st2, h2, js50 = get_pose(d, s, 50, JSN)
    st3, h3, dr = get_pose(d, s, 7, {"Accept": "application/x-draco"})
    if js50 != js_now:
        bad.append("JSON of pose 50 != GET mesh")
    if st3 != 200 or h3.get("content-type") != "application/x-draco" or h3.get("x-meshik-pose") != "7":
        bad.append("draco %d %s" % (st3, h3.get("content-type")))
    report(not bad, NAME + ": GET poses/{n} gives every pose's live float32 bytes (and JSON, Draco)", str(bad[:5]))
    json_before = {n: get_pose(d, s, n, JSN)[2] for n in (1, 11, 21, 33, 50)}

    # notes: every role may add; every WebSocket client gets them
    got, stop = [], None

    async def notes_round():
        nonlocal stop
        stop = asyncio.Event()
        ready = asyncio.Event()
        url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&name=watcher" % (d.port, s["id"], s["tokens"]["viewer"])
        task = asyncio.ensure_future(ws_watch_notes(url, got, ready, stop))
        await asyncio.wait_for(ready.wait(), 10)
        loop = asyncio.get_running_loop()
        r1 = await loop.run_in_executor(None, lambda: d.json("POST", "/v1/sessions/%s/notes" % s["id"],
                                        {"pose": 31, "vertex": 5, "text": "left knee: too bent \u00e9\u4e2d", "author": "lead"},
                                        bearer(s["tokens"]["viewer"])))
        r2 = await loop.run_in_executor(None, lambda: d.json("POST", "/v1/sessions/%s/notes" % s["id"],
                                        {"pose": 12, "text": "ok"}, bearer(s["tokens"]["editor"])))
        for _ in range(50):
            if len(got) >= 2:
                break
            await asyncio.sleep(0.05)
        stop.set()
        await task
        return r1, r2
    (st1, n1), (st2, n2) = asyncio.run(notes_round())
    bad = []
    if st1 != 201 or n1.get("author") != "lead" or n1.get("vertex") != 5 or n1.get("pose") != 31:
        bad.append("viewer note: %d %s" % (st1, n1))
    if st2 != 201 or n2.get("author") != "editor" or n2.get("vertex") is not None:
        bad.append("editor note: %d %s" % (st2, n2))
    if [g.get("id") for g in got] != [n1.get("id"), n2.get("id")] or (got and got[0]["text"] != "left knee: too bent \u00e9\u4e2d"):
        bad.append("WebSocket note messages: %s" % got)
    for i in range(3):
        d.json("POST", "/v1/sessions/%s/notes" % s["id"], {"pose": 40 + i, "text": "n%d" % i}, bearer(s["tokens"]["owner"]))
    notes, frm = [], 1
    while frm is not None:
        st, j = d.json("GET", "/v1/sessions/%s/notes?from=%d&limit=2" % (s["id"], frm), headers=bearer(s["tokens"]["viewer"]))
        notes += j["notes"]
        frm = j["next"]
        total = j["total"]
    if [n["text"] for n in notes] != ["left knee: too bent \u00e9\u4e2d", "ok", "n0", "n1", "n2"] or total != 5:
        bad.append("GET notes paged: %s" % [n["text"] for n in notes])
    report(not bad, NAME + ": notes from viewer and editor (201, author), sent as WebSocket 'note', paged by GET notes", "; ".join(bad))

    # another replica on the same --data-dir serves the same history
    r2 = mkd.start("--data-dir", data, "--fsync", "never", "--quiet", "--threads", "1")
    bad = [n for n in (1, 17, 42, 50) if get_pose(r2, s, n)[2] != live_f32(n)]
    st, j2 = r2.json("GET", "/v1/sessions/%s/history?limit=1000" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    st, nj = r2.json("GET", "/v1/sessions/%s/notes" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    ok = not bad and [p["pose"] for p in j2["poses"]] == list(range(1, 51)) and [n["text"] for n in nj["notes"]] == [n["text"] for n in notes]
    report(ok, NAME + ": a second replica on the same --data-dir serves the same history, poses and notes",
           "poses differing %s, history %d, notes %d" % (bad, len(j2["poses"]), len(nj["notes"])))
    r2.stop()

    # restore: viewer 403, editor makes a new pose with pose 10's handles
    st, j = d.json("POST", "/v1/sessions/%s/restore" % s["id"], {"pose": 10}, bearer(s["tokens"]["viewer"]))
    st2, h2, body2 = d.request("POST", "/v1/sessions/%s/restore" % s["id"], {"pose": 10}, bearer(s["tokens"]["editor"], F32))
    st3, info = d.json("GET", "/v1/sessions/" + s["id"], headers=bearer(s["tokens"]["viewer"]))
    h10 = sorted((h["vertex"], h["position"]) for h in drag(handles, 10))
    now = sorted((h["vertex"], h["position"]) for h in info["handles"])
    p10 = struct.unpack("<%df" % (3 * nv), get_pose(d, s, 10)[2])
    p51 = struct.unpack("<%df" % (3 * nv), body2) if st2 == 200 else []
    dev = max(abs(a - b) for a, b in zip(p10, p51)) / diag if p51 else 1
    hist = page_history(d, s, 100)
    ok = (st == 403 and st2 == 200 and h2.get("x-meshik-pose") == "51" and info["pose"] == 51 and now == h10
          and dev <= 2e-4 and [p["pose"] for p in hist] == list(range(1, 52)))
    report(ok, NAME + ": restore: viewer 403; editor's restore of pose 10 is pose 51 with its handles (pose within %.1e x diag)" % dev,
           "viewer %d, editor %d %s, pose %s, handles equal %s, history %d" % (st, st2, h2.get("x-meshik-pose"), info.get("pose"), now == h10, len(hist)))
    live[51] = ("http", None, body2)

    check_hostile(d, s)

    # kill -9: every pose comes back bit for bit, notes too
    d.kill9()
    d = d.restart()
    bad = []
    for n in range(1, 52):
        st, h, b = get_pose(d, s, n)
        if st != 200 or b != live_f32(n):
            bad.append("%d: %d %s" % (n, st, h.get("x-meshik-rebuilt")))
    for n, js in json_before.items():
        if get_pose(d, s, n, JSN)[2] != js:
            bad.append("JSON %d" % n)
    st, j = d.json("GET", "/v1/sessions/%s/notes" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    if st != 200 or [n["text"] for n in j["notes"]] != [n["text"] for n in notes] or j["notes"][0]["author"] != "lead":
        bad.append("notes after restart: %s" % j)
    st, j = d.json("GET", "/v1/sessions/%s/history?limit=1000" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    if [p["pose"] for p in j["poses"]] != list(range(1, 52)) or j["storage"] != "data-dir":
        bad.append("history after restart: %d poses" % len(j["poses"]))
    report(not bad, NAME + ": after kill -9, poses 1..51 come back bit for bit (float32, JSON) and the notes survive", "; ".join(bad[:6]))
    d.stop()

    # without the positions file a past pose is solved again
    os.unlink(os.path.join(data, "sessions", s["id"] + ".hpos"))
    d = d.restart()
    worst, hows = 0.0, set()
    for n in (5, 15, 25, 45):
        st, h, b = get_pose(d, s, n)
        hows.add(h.get("x-meshik-rebuilt"))
        a = struct.unpack("<%df" % (3 * nv), b)
        ref = struct.unpack("<%df" % (3 * nv), live_f32(n))
        worst = max(worst, max(abs(x - y) for x, y in zip(a, ref)) / diag)
    st, h, b = get_pose(d, s, 5)
    report(hows == {"solved"} and worst <= 2e-4 and h.get("x-meshik-rebuilt") == "memory",
           NAME + ": without <id>.hpos a pose is solved again (worst %.2e x diag <= 2e-4), then cached" % worst,
           "how %s, again %s" % (hows, h.get("x-meshik-rebuilt")))
    d.stop()

    # a torn history tail (the last note cut short) is skipped and said;
    # --history-cache-mb 0 keeps only the pose read last
    hist_path = os.path.join(data, "sessions", s["id"] + ".hist")
    with open(hist_path, "r+b") as f:
        f.truncate(os.path.getsize(hist_path) - 7)
    d = mkd.start("--data-dir", data, "--fsync", "never", "--threads", "1", "--history-cache-mb", "0")
    st, j = d.json("GET", "/v1/sessions/%s/notes" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    st2, hj = d.json("GET", "/v1/sessions/%s/history?limit=1000" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    hows = [get_pose(d, s, n)[1].get("x-meshik-rebuilt") for n in (5, 5, 6, 5)]
    log = d.log()
    # records appended behind the torn one are read back too
    pose52, f32_52, _ = put(d, s, drag(handles, 77))
    d.stop()
    d = d.restart()
    st3, hj2 = d.json("GET", "/v1/sessions/%s/history?limit=1000" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    after = [p["pose"] for p in hj2["poses"]]
    ok = ([n["text"] for n in j["notes"]] == [n["text"] for n in notes] and len(hj["poses"]) == 50
          and "store: skipped history %s" % s["id"] in log and hows == ["solved", "memory", "solved", "solved"]
          and pose52 == 52 and after == list(range(1, 51)) + [52] and get_pose(d, s, 52)[2] == f32_52)
    report(ok, NAME + ": a torn history record (pose 51) is logged and skipped, the records before and after it kept; --history-cache-mb 0 caches only the last pose read",
           "notes %s, poses %d, logged %s, hows %s, after %s" % ([n["text"] for n in j["notes"]], len(hj["poses"]), "store: skipped history" in log, hows, after[-3:]))
    fuzz_endpoints(d, s)
    # deleting the session removes its history with it
    st, h, b = d.request("DELETE", "/v1/sessions/" + s["id"], headers=bearer(s["tokens"]["owner"]))
    left = [f for f in os.listdir(os.path.join(data, "sessions")) if f.startswith(s["id"])]
    report(st == 204 and not left, NAME + ": DELETE /v1/sessions/{id} removes its .hist and .hpos", "status %d, left %s" % (st, left))
    d.stop()


def memory_part(root):
    os.makedirs(os.path.join(root, "mem"))
    fields, handles, nv, diag = make_bar(os.path.join(root, "mem"))
    d = mkd.start("--quiet", "--history-poses", "5")
    m, s = new_session(d, fields)
    live = {}
    for k in range(1, 9):
        pose, f32, w = put(d, s, drag(handles, k))
        live[pose] = f32
    st, info = d.json("GET", "/v1/sessions/" + s["id"], headers=bearer(s["tokens"]["viewer"]))
    st2, hist = d.json("GET", "/v1/sessions/%s/history" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    gone = get_pose(d, s, 3)
    rst, rj = d.json("POST", "/v1/sessions/%s/restore" % s["id"], {"pose": 2}, bearer(s["tokens"]["editor"]))
    same = all(get_pose(d, s, n)[2] == live[n] for n in range(4, 9))
    ok = (info.get("history") == {"storage": "memory", "keep": 5} and hist["storage"] == "memory"
          and [p["pose"] for p in hist["poses"]] == [4, 5, 6, 7, 8] and gone[0] == 410
          and json.loads(gone[2])["error"]["code"] == "gone" and same and rst == 410)
    d.stop()
    d = mkd.start("--quiet", "--history-poses", "5", "--history-cache-mb", "0")
    m, s = new_session(d, fields)
    for k in range(1, 4):
        put(d, s, drag(handles, k))
    st, info2 = d.json("GET", "/v1/sessions/" + s["id"], headers=bearer(s["tokens"]["viewer"]))
    st, hist2 = d.json("GET", "/v1/sessions/%s/history" % s["id"], headers=bearer(s["tokens"]["viewer"]))
    ok = ok and info2.get("history") == {"storage": "memory", "keep": 1} and [p["pose"] for p in hist2["poses"]] == [3]
    report(ok, NAME + ": without --data-dir the last 5 poses (--history-poses 5) are kept, older ones 410; --history-cache-mb 0 keeps one",
           "info %s, poses %s, pose 3 %d, live bytes %s, restore of pose 2 %d; capped %s %s" % (info.get("history"), [p["pose"] for p in hist["poses"]], gone[0], same, rst, info2.get("history"), [p["pose"] for p in hist2["poses"]]))
    d.stop()


def main():
    root = tempfile.mkdtemp(prefix="meshik-history-")
    data_dir_part(root)
    memory_part(root)


if __name__ == "__main__":
    mkd.run_main(NAME, main, needs_websockets=True)
