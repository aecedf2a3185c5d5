#!/usr/bin/python3
"""meshikd --data-dir: nothing acknowledged is lost on kill -9, and corrupt
files in the store are reported and skipped, never loaded half (issue 6).

1. Steady state. Models (generated bars of several sizes, uploaded as
   multipart OBJ and as JSON) and sessions (nonlinear, linear, one soft)
   posed through HTTP PUT and WebSocket updates. Everything is recorded:
   GET /v1/models, each model's summary and GET .../mesh bytes, each
   session's GET state (without the live "clients" list) and GET .../mesh
   as float32 (bytes + X-Meshik-Pose/-Weights) and as JSON (bytes).
2. Mid-load crash. Threads keep uploading models, creating sessions,
   PUTting handles (two sessions) and streaming WebSocket updates (one
   session); once each has been answered a few times the daemon gets
   SIGKILL while requests are in flight. After a restart on the same dir:
   every acknowledged model and session is back byte for byte (what was
   recorded, or what the last answer said: handles, weights, mode, soft
   weight, pose number, positions); work that was in flight is either all
   there or absent: a restored pose newer than the last answer has exactly
   the handle set of a request that was sent, and its positions are the
   solve of those handles; a model listed that was never acknowledged has
   exactly the content sent. Tokens keep their roles (owner / editor /
   viewer, 401 / 403 as PROTOCOL.md says); a WebSocket reconnect with the
   session id and a token gets a welcome with the same pose, handles and
   weights, and a frame equal to the float32 mesh recorded.
3. Corrupt store. A journal truncated mid-record, a byte flipped in a model
   blob, garbage in a model record, a partial file in tmp/, and (not a
   corruption) a deleted pose cache. Restart: the daemon starts, logs
   "store: skipped ..." naming each bad file, counts them in
   meshikd_store_skipped_total, and serves everything else exactly; the
   damaged model is never served, the truncated session is absent or at an
   earlier acknowledged state (complete), the session without its pose
   cache is re-solved.

Tolerances: acknowledged poses with a surviving pose cache are compared
byte for byte. A re-solved nonlinear pose stops when a Gauss-Newton step
moves no vertex by more than position_tolerance (1e-4) x the bounding-box
diagonal, so two solves of the same handles (warm and cold) each lie within
about that of the minimizer: 2e-4 x diagonal is asserted (linear and soft
linear solves are exact up to rounding, 1e-9 relative). float32 answers
are the doubles rounded, so equal bytes are expected where doubles are.
"""
import asyncio
import json
import os
import random
import struct
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402

try:
    import websockets
except ImportError:  # pragma: no cover
    websockets = None

TIME_LIMIT_S = 600          # a hang guard, not a time goal (it takes 2-10 s); below run.sh's limit so it cleans up
POSITION_TOL = 2e-4         # x bounding-box diagonal, re-solved nonlinear poses (see above)
STABLE_MODEL_KEYS = ("id", "name", "vertices", "triangles", "examples", "components", "bounds")


def journal_records(path):
    """A session journal's records (store.c: "MKJ1", u32 length, u32 CRC,
    JSON payload) as (offset, payload length, parsed payload)."""
    data, out, off = open(path, "rb").read(), [], 0
    while off + 12 <= len(data) and data[off:off + 4] == b"MKJ1":
        n = struct.unpack("<I", data[off + 4:off + 8])[0]
        out.append((off, n, json.loads(data[off + 12:off + 12 + n])))
        off += 12 + n
    return out


def watchdog():
    time.sleep(TIME_LIMIT_S)
    print("FAIL test_persistence: over %d s, stopped" % TIME_LIMIT_S, flush=True)
    for d in list(mkd._live):
        d.proc.kill()
    os._exit(1)


# ------------------------------------------------------------------ meshes
def parse_obj(path):
    pos, tri = [], []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                pos.extend(float(x) for x in line.split()[1:4])
            elif line.startswith("f "):
                tri.extend(int(x.split("/")[0]) - 1 for x in line.split()[1:4])
    return pos, tri


class Bar:
    """A generated bar: files, parsed arrays, handles.json, and an upload body."""

    def __init__(self, root, name, segments, ring, bends="0,90", as_json=False):
        self.name, self.dir, self.as_json = name, os.path.join(root, name), as_json
        mkd.genbar(self.dir, "--segments", str(segments), "--ring", str(ring), "--bends", bends)
        self.ref = os.path.join(self.dir, "reference.obj")
        self.examples = [os.path.join(self.dir, "poses", p) for p in sorted(os.listdir(os.path.join(self.dir, "poses")))]
        self.pos, self.tri = parse_obj(self.ref)
        self.nv = len(self.pos) // 3
        self.handles = json.load(open(os.path.join(self.dir, "handles.json")))["handles"]
        lo = [min(self.pos[k::3]) for k in range(3)]
        hi = [max(self.pos[k::3]) for k in range(3)]
        self.diag = sum((hi[k] - lo[k]) ** 2 for k in range(3)) ** 0.5

    def upload(self, d, conn=None):
        if self.as_json:
            body = {"name": self.name, "reference": {"positions": self.pos, "triangles": self.tri},
                    "examples": [{"positions": parse_obj(e)[0]} for e in self.examples]}
            return d.json("POST", "/v1/models", body, conn=conn)
        fields = [("name", None, None, self.name.encode()),
                  ("reference", "reference.obj", "text/plain", open(self.ref, "rb").read())]
        fields += [("example", os.path.basename(e), "text/plain", open(e, "rb").read()) for e in self.examples]
        body, ctype = mkd.multipart(fields)
        return d.json("POST", "/v1/models", body, {"Content-Type": ctype}, conn=conn)

    def drag(self, k, dy=0.01, dz=0.003):
        """The full handle set with the tip ring moved by step k (base fixed)."""
        out = []
        for h in self.handles:
            p = h["position"]
            if p[0] > 1:
                p = [p[0], p[1] + dy * k, p[2] + dz * k]
            out.append({"vertex": h["vertex"], "position": list(p)})
        return out


# ------------------------------------------------------------------ recording
def bearer(tok):
    return {"Authorization": "Bearer " + tok}


def model_state(d, mid):
    st, h, body = d.request("GET", "/v1/models/" + mid)
    summary = json.loads(body) if st == 200 else None
    st2, h2, mesh = d.request("GET", "/v1/models/%s/mesh" % mid)
    return {"status": (st, st2),
            "summary": {k: summary.get(k) for k in STABLE_MODEL_KEYS} if summary else None,
            "mesh": mesh if st2 == 200 else None}


def session_state(d, sid, tok):
    st, h, body = d.request("GET", "/v1/sessions/" + sid, headers=bearer(tok))
    info = json.loads(body) if st == 200 else None
    if info:
        info.pop("clients", None)
    st2, h2, f32 = d.request("GET", "/v1/sessions/%s/mesh" % sid, headers=dict(bearer(tok), Accept="application/octet-stream"))
    st3, h3, js = d.request("GET", "/v1/sessions/%s/mesh" % sid, headers=dict(bearer(tok), Accept="application/json"))
    return {"status": (st, st2, st3), "info": info,
            "f32": f32 if st2 == 200 else None,
            "f32_headers": {k: h2.get(k) for k in ("x-meshik-pose", "x-meshik-weights", "x-meshik-vertices")},
            "json": js if st3 == 200 else None}


def diff_session(a, b):
    """'' when equal, else what differs."""
    out = []
    if a["status"] != b["status"]:
        out.append("status %s vs %s" % (a["status"], b["status"]))
    ia, ib = a["info"] or {}, b["info"] or {}
    for k in sorted(set(ia) | set(ib)):
        if k == "handles":
            ha = [(h["vertex"], h["position"]) for h in ia.get(k, [])]
            hb = [(h["vertex"], h["position"]) for h in ib.get(k, [])]
            if ha != hb:
                out.append("handles differ (%d vs %d)" % (len(ha), len(hb)))
        elif ia.get(k) != ib.get(k):
            out.append("%s: %s vs %s" % (k, json.dumps(ia.get(k))[:80], json.dumps(ib.get(k))[:80]))
    if a["f32"] != b["f32"]:
        out.append("float32 mesh bytes differ")
    if a["f32_headers"] != b["f32_headers"]:
        out.append("float32 headers %s vs %s" % (a["f32_headers"], b["f32_headers"]))
    if a["json"] != b["json"]:
        out.append("JSON mesh bytes differ")
    return "; ".join(out)


def handle_pairs(hs):
    return sorted((h["vertex"], tuple(h["position"])) for h in hs)


def f32_of(doubles):
    return struct.pack("<%df" % len(doubles), *doubles)


def max_abs(a, b):
    if len(a) != len(b):
        return float("inf")
    return max(abs(x - y) for x, y in zip(a, b))


# ------------------------------------------------------------------ load threads
class Rec:
    def __init__(self):
        self.acks, self.sent, self.inflight, self.errors = [], {}, None, []


def http_pose_loop(d, s, bar, rec, stop):
    c = d.conn(10)
    k = 0
    while not stop.is_set():
        k += 1
        hs = bar.drag(k, dy=0.0137)
        rec.inflight = (k, hs)
        try:
            st, obj = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": k, "handles": hs}, bearer(s["token"]), conn=c)
        except Exception as e:  # noqa: BLE001 - the kill ends this loop
            rec.errors.append(repr(e))
            return
        if st == 200:
            rec.acks.append((k, hs, obj))
            rec.inflight = None
        else:
            rec.errors.append((st, obj))
            return


def model_upload_loop(d, bars, rec, stop):
    c = d.conn(10)
    i = 0
    while not stop.is_set():
        b = bars[i % len(bars)]
        i += 1
        rec.inflight = b
        try:
            st, obj = b.upload(d, conn=c)
        except Exception as e:  # noqa: BLE001
            rec.errors.append(repr(e))
            return
        if st == 201:
            rec.acks.append((obj["id"], b))
            rec.inflight = None
        else:
            rec.errors.append((st, obj))
            return
        time.sleep(0.005)


def session_create_loop(d, mid, rec, stop):
    c = d.conn(10)
    modes = [("nonlinear", 0), ("linear", 0), ("nonlinear", 3.25)]
    i = 0
    while not stop.is_set():
        mode, sw = modes[i % 3]
        i += 1
        try:
            st, obj = d.json("POST", "/v1/sessions", {"model": mid, "mode": mode, "soft_weight": sw}, conn=c)
        except Exception as e:  # noqa: BLE001
            rec.errors.append(repr(e))
            return
        if st == 201:
            rec.acks.append(obj)
        else:
            rec.errors.append((st, obj))
            return
        time.sleep(0.02)


async def ws_pose_loop(d, s, bar, rec, stop):
    url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&name=loader" % (d.port, s["id"], s["token"])
    try:
        async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
            await ws.recv()
            await ws.recv()
            k = 0

            async def sender():
                nonlocal k
                while not stop.is_set():
                    k += 1
                    hs = bar.drag(k, dy=-0.0091, dz=0.0021)
                    rec.sent[k] = hs
                    await ws.send(json.dumps({"type": "update", "seq": k, "set": hs}))
                    await asyncio.sleep(0.015)

            async def receiver():
                while True:
                    m = await ws.recv()
                    if isinstance(m, str):
                        j = json.loads(m)
                        if j["type"] == "solved":
                            frame = await ws.recv()
                            rec.acks.append((j, frame))
                        elif j["type"] == "error":
                            rec.errors.append(j)
            await asyncio.gather(sender(), receiver())
    except Exception as e:  # noqa: BLE001 - the kill closes the connection
        rec.errors.append(repr(e))


# ------------------------------------------------------------------ WebSocket checks
async def ws_welcome(d, sid, tok, send_update=None):
    """(welcome, first frame, answer to send_update or None)."""
    url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&name=back" % (d.port, sid, tok)
    async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
        w = json.loads(await asyncio.wait_for(ws.recv(), 10))
        b = await asyncio.wait_for(ws.recv(), 10)
        ans = None
        if send_update is not None:
            await ws.send(json.dumps(send_update))
            while True:
                m = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(m, str):
                    j = json.loads(m)
                    if j["type"] in ("error", "solved"):
                        ans = j
                        break
        return w, b, ans


def check_welcome(d, name, sid, tok, want_state):
    try:
        w, b, _ = asyncio.run(ws_welcome(d, sid, tok))
    except Exception as e:  # noqa: BLE001
        report(False, name, "no welcome: %r" % e)
        return
    info = want_state["info"] or {}
    ok = (w.get("type") == "welcome" and w.get("session") == sid and w.get("pose") == info.get("pose")
          and handle_pairs(w.get("handles", [])) == handle_pairs(info.get("handles", []))
          and w.get("weights") == info.get("weights") and b[16:] == want_state["f32"])
    report(ok, name, "welcome pose %s (want %s), handles equal %s, weights equal %s, frame equal %s"
           % (w.get("pose"), info.get("pose"), handle_pairs(w.get("handles", [])) == handle_pairs(info.get("handles", [])),
              w.get("weights") == info.get("weights"), b[16:] == want_state["f32"]))


# ------------------------------------------------------------------ the test
def main():
    threading.Thread(target=watchdog, daemon=True).start()
    t_start = time.time()
    tmp = tempfile.mkdtemp(prefix="meshikd-persist-")
    data = os.path.join(tmp, "data")
    bars = {"a": Bar(tmp, "bar-a", 20, 8),
            "b": Bar(tmp, "bar-b", 30, 10, as_json=True),
            "c": Bar(tmp, "bar-c", 12, 6, bends="0,45,90"),
            "vblob": Bar(tmp, "victim-blob", 16, 7, as_json=True),
            "vrec": Bar(tmp, "victim-record", 14, 5)}
    load_bars = [Bar(tmp, "load-%d" % i, 8 + 2 * i, 5 + i % 3, as_json=bool(i % 2)) for i in range(6)]

    d = mkd.start("--data-dir", data, "--fsync", "always", "--threads", "2", "--max-models", "400", "--quiet")
    # ---------------------------------------------------------- 1. steady state
    models = {}
    for key, b in bars.items():
        st, m = b.upload(d)
        assert st == 201, (key, st, m)
        models[key] = m["id"]
    ids_ok = all(len(m) == 17 and m[0] == "m" and all(ch in "0123456789abcdef" for ch in m[1:]) for m in models.values())
    report(ids_ok, "persist_model_ids_opaque", str(list(models.values())))

    def create(key, mode="nonlinear", soft=0):
        st, s = d.json("POST", "/v1/sessions", {"model": models[key], "mode": mode, "soft_weight": soft})
        assert st == 201, (st, s)
        return s

    sess = {"s1": create("a"), "s2": create("b", "linear"), "s3": create("c", "nonlinear", 12.5),
            "s4": create("a", "linear"), "s5": create("a"), "sT": create("b"), "sP": create("c"),
            "sD": create("a")}
    s0 = sess["s1"]
    toks = s0.get("tokens") or {}
    report(s0.get("role") == "owner" and toks.get("owner") == s0["token"] and len(set(toks.values())) == 3
           and all(isinstance(toks.get(r), str) and len(toks[r]) >= 32 for r in ("owner", "editor", "viewer"))
           and len(s0["id"]) == 17 and s0["id"][0] == "s",
           "persist_session_create_tokens", json.dumps(s0)[:300])
    bar_of = {"s1": "a", "s2": "b", "s3": "c", "s4": "a", "s5": "a", "sT": "b", "sP": "c", "sD": "a"}
    # HTTP poses
    history_T = []  # (pose, handles, positions, weights) of sT, from pose 0
    st, st0 = d.json("GET", "/v1/sessions/" + sess["sT"]["id"], headers=bearer(sess["sT"]["token"]))
    history_T.append((0, [], bars["b"].pos, st0["weights"]))
    for name, steps in (("s1", 3), ("s2", 2), ("sT", 3), ("sP", 2), ("sD", 1)):
        b = bars[bar_of[name]]
        for k in range(1, steps + 1):
            hs = b.drag(k, dy=0.021 * (1 + len(name)), dz=0.0043)
            st, res = d.json("PUT", "/v1/sessions/%s/handles" % sess[name]["id"], {"seq": k, "handles": hs},
                             bearer(sess[name]["token"]))
            assert st == 200, (name, st, res)
            if name == "sT":
                history_T.append((res["pose"], hs, res["positions"], res["weights"]))

    # WebSocket poses (s3 soft, s4 linear), each update answered before the next
    async def ws_pose(s, b, steps):
        url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % (d.port, s["id"], s["token"])
        async with websockets.connect(url, ping_interval=None, max_size=2 ** 24) as ws:
            await ws.recv()
            await ws.recv()
            for k in range(1, steps + 1):
                await ws.send(json.dumps({"type": "update", "seq": k, "set": b.drag(k, dy=-0.033, dz=0.0071)}))
                while True:
                    m = await asyncio.wait_for(ws.recv(), 10)
                    if isinstance(m, str) and json.loads(m)["type"] == "solved" and json.loads(m)["seq"] == k:
                        await ws.recv()
                        break
    asyncio.run(ws_pose(sess["s3"], bars["c"], 3))
    asyncio.run(ws_pose(sess["s4"], bars["a"], 2))

    snap = {name: session_state(d, s["id"], s["token"]) for name, s in sess.items()}
    msnap = {key: model_state(d, mid) for key, mid in models.items()}
    report(all(x["status"] == (200, 200, 200) for x in snap.values())
           and all(x["status"] == (200, 200) for x in msnap.values()), "persist_recorded_before_kill",
           str({k: v["status"] for k, v in snap.items()}))

    # ---------------------------------------------------------- 2. crash mid-load
    stop = threading.Event()
    recs = {"up": Rec(), "mk": Rec(), "h1": Rec(), "h2": Rec(), "ws": Rec()}
    threads = [threading.Thread(target=model_upload_loop, args=(d, load_bars, recs["up"], stop)),
               threading.Thread(target=session_create_loop, args=(d, models["a"], recs["mk"], stop)),
               threading.Thread(target=http_pose_loop, args=(d, sess["s1"], bars["a"], recs["h1"], stop)),
               threading.Thread(target=http_pose_loop, args=(d, sess["s2"], bars["b"], recs["h2"], stop)),
               threading.Thread(target=lambda: asyncio.run(ws_pose_loop(d, sess["s3"], bars["c"], recs["ws"], stop)))]
    for t in threads:
        t.start()
    t0 = time.time()
    while time.time() - t0 < 20 and not all(len(r.acks) >= 4 for r in recs.values()):
        if any(r.errors for r in recs.values()):
            break
        time.sleep(0.02)
    time.sleep(random.Random().uniform(0.1, 0.4))
    pre_errors = {k: r.errors[:] for k, r in recs.items() if r.errors}
    d.kill9()
    killed_at = {k: len(r.acks) for k, r in recs.items()}
    stop.set()
    for t in threads:
        t.join(15)
    report(not pre_errors and all(n >= 4 for n in killed_at.values()), "persist_load_running_at_kill",
           "acks %s, errors before the kill %s" % (killed_at, str(pre_errors)[:300]))
    print("# killed mid-load after %.2f s: acknowledged %s; in flight: upload %s, PUT s1 %s, PUT s2 %s" %
          (time.time() - t0, killed_at, recs["up"].inflight is not None, recs["h1"].inflight is not None,
           recs["h2"].inflight is not None))

    d = d.restart()
    print("# restarted: listening after %.3f s" % d.listen_s)
    report(d.healthy(), "persist_restart_after_kill9", d.log()[-300:])
    # models: every acknowledged one, with its content; nothing half
    st, lst = d.json("GET", "/v1/models")
    listed = [m["id"] for m in (lst or {}).get("models", [])]
    acked_models = dict((mid, b) for mid, b in recs["up"].acks)
    want_ids = set(models.values()) | set(acked_models)
    missing = want_ids - set(listed)
    extra = set(listed) - want_ids
    report(st == 200 and not missing and len(extra) <= 1 and len(listed) == len(set(listed)),
           "persist_models_listed_after_kill9", "missing %s, unacknowledged extra %s" % (sorted(missing), sorted(extra)))
    bad = []
    for key, mid in models.items():
        got = model_state(d, mid)
        if got != msnap[key]:
            bad.append("%s: status %s, summary equal %s, mesh equal %s" % (
                key, got["status"], got["summary"] == msnap[key]["summary"], got["mesh"] == msnap[key]["mesh"]))
    report(not bad, "persist_models_byte_exact", "; ".join(bad))

    def content_ok(mid, b):
        st, m = d.json("GET", "/v1/models/" + mid)
        st2, mesh = d.json("GET", "/v1/models/%s/mesh" % mid)
        return (st == 200 and st2 == 200 and m["name"] == b.name and m["vertices"] == b.nv
                and m["examples"] == len(b.examples) and mesh["positions"] == b.pos and mesh["triangles"] == b.tri)
    bad = [mid for mid, b in acked_models.items() if not content_ok(mid, b)]
    report(not bad, "persist_models_acked_mid_load", "%d of %d wrong: %s" % (len(bad), len(acked_models), bad[:5]))
    inflight_b = recs["up"].inflight
    ok = all(inflight_b is not None and content_ok(mid, inflight_b) for mid in extra)
    report(ok, "persist_model_in_flight_all_or_nothing",
           "extra %s (in flight: %s)" % (sorted(extra), inflight_b.name if inflight_b else None))
    print("# models acknowledged under load %d; the one in flight is %s" %
          (len(acked_models), "back, complete" if extra else "absent"))

    # sessions untouched by the load: byte for byte
    for name in ("s4", "s5", "sT", "sP", "sD"):
        got = session_state(d, sess[name]["id"], sess[name]["token"])
        why = diff_session(got, snap[name])
        report(not why, "persist_session_%s_byte_exact" % name, why)
        snap[name] = got

    # sessions under HTTP load: the last answer, or the request in flight, complete
    for name, rk in (("s1", "h1"), ("s2", "h2")):
        s, rec, b = sess[name], recs[rk], bars[bar_of[name]]
        k, hs, last = rec.acks[-1]
        got = session_state(d, s["id"], s["token"])
        info = got["info"] or {}
        pos = json.loads(got["json"])["positions"] if got["json"] else []
        if info.get("pose") == last["pose"]:
            ok = (handle_pairs(info["handles"]) == handle_pairs(hs) and info["weights"] == last["weights"]
                  and pos == last["positions"] and got["f32"] == f32_of(last["positions"]))
            why = "at the last answer (pose %d): handles %s, weights %s, positions %s" % (
                last["pose"], handle_pairs(info["handles"]) == handle_pairs(hs), info["weights"] == last["weights"],
                pos == last["positions"])
        elif info.get("pose") == last["pose"] + 1 and rec.inflight is not None:
            lib = mkd.library_solve(b.ref, b.examples, {"handles": rec.inflight[1]}, mode=info["mode"])
            dev = max_abs(pos, lib) / b.diag
            tol = POSITION_TOL if info["mode"] == "nonlinear" else 1e-9
            ok = handle_pairs(info["handles"]) == handle_pairs(rec.inflight[1]) and dev <= tol
            why = "the in-flight request (pose %d): handles %s, positions off by %.3g of the diagonal (tol %g)" % (
                info["pose"], handle_pairs(info["handles"]) == handle_pairs(rec.inflight[1]), dev, tol)
        else:
            ok, why = False, "pose %s, last answer %d, in flight %s" % (info.get("pose"), last["pose"], rec.inflight is not None)
        report(ok and got["status"] == (200, 200, 200) and info.get("mode") == snap[name]["info"]["mode"]
               and info.get("soft_weight") == snap[name]["info"]["soft_weight"],
               "persist_session_%s_after_kill_mid_put" % name, why)
        print("# %s: %d PUTs answered before the kill; restored at pose %s (%s)" % (
            name, len(rec.acks), info.get("pose"), "last answer" if info.get("pose") == last["pose"] else "in flight"))
        snap[name] = got

    # the session under WebSocket load (soft): the last solved, or a newer complete one
    rec, b = recs["ws"], bars["c"]
    j, frame = rec.acks[-1]
    got = session_state(d, sess["s3"]["id"], sess["s3"]["token"])
    info = got["info"] or {}
    if info.get("pose") == j["pose"]:
        ok = (handle_pairs(info["handles"]) == handle_pairs(j["handles"]) and info["weights"] == j["weights"]
              and got["f32"] == frame[16:])
        why = "at the last solved (pose %d): handles %s weights %s float32 %s" % (
            j["pose"], handle_pairs(info["handles"]) == handle_pairs(j["handles"]), info["weights"] == j["weights"],
            got["f32"] == frame[16:])
    elif (info.get("pose") or 0) > j["pose"]:
        cands = [q for q, hs in rec.sent.items() if q > j["seq"] and handle_pairs(hs) == handle_pairs(info["handles"])]
        if cands:
            pos = json.loads(got["json"])["positions"]
            lib = mkd.library_solve(b.ref, b.examples, {"handles": rec.sent[cands[0]]}, soft_weight=12.5)
            dev = max_abs(pos, lib) / b.diag
            ok = dev <= POSITION_TOL
            why = "newer than the last solved: seq %d's handles, positions off by %.3g of the diagonal" % (cands[0], dev)
        else:
            ok, why = False, "pose %s newer than the last solved %d but its handles are no update that was sent" % (
                info.get("pose"), j["pose"])
    else:
        ok, why = False, "pose %s older than the last solved %d" % (info.get("pose"), j["pose"])
    report(ok and info.get("soft_weight") == 12.5 and info.get("mode") == "nonlinear",
           "persist_session_s3_after_kill_mid_ws", why)
    print("# s3 (soft, WebSocket): %d updates sent, %d solved before the kill; restored at pose %s (last solved %d)" % (
        len(rec.sent), len(rec.acks), info.get("pose"), j["pose"]))
    snap["s3"] = got

    # sessions created under load: all back, with their tokens and settings
    bad = []
    for s in recs["mk"].acks:
        for role in ("owner", "editor", "viewer"):
            tok = (s.get("tokens") or {}).get(role)
            if not tok:
                bad.append((s["id"], role, "no %s token in the 201" % role))
                continue
            st, x = d.json("GET", "/v1/sessions/" + s["id"], headers=bearer(tok))
            if not (st == 200 and x.get("role") == role and x["mode"] == s["mode"] and x["soft_weight"] == s["soft_weight"]
                    and x["pose"] == 0 and x["model"] == models["a"]):
                bad.append((s["id"], role, st))
    report(not bad, "persist_sessions_created_mid_load", "%d created; wrong: %s" % (len(recs["mk"].acks), bad[:5]))

    # roles after the restart (s4): owner / editor / viewer, 401 and 403
    s4 = sess["s4"]
    T = dict({"owner": s4["token"], "editor": "", "viewer": ""}, **(s4.get("tokens") or {}))
    path = "/v1/sessions/" + s4["id"]
    roles = {r: d.json("GET", path, headers=bearer(T[r])) for r in ("owner", "editor", "viewer")}
    st_wrong, o_wrong = d.json("GET", path, headers=bearer("0" * 32))
    st_none, o_none = d.json("GET", path)
    report(all(roles[r][0] == 200 and roles[r][1]["role"] == r for r in roles)
           and st_wrong == 401 and (o_wrong or {}).get("error", {}).get("code") == "unauthorized"
           and st_none == 401, "persist_tokens_roles_after_restart",
           "%s wrong %s none %s" % ({r: (roles[r][0], (roles[r][1] or {}).get("role")) for r in roles}, st_wrong, st_none))
    st_v, o_v = d.json("PUT", path + "/handles", {"handles": bars["a"].drag(5)}, bearer(T["viewer"]))
    st_d, o_d = d.json("DELETE", path, headers=bearer(T["editor"]))
    unchanged = session_state(d, s4["id"], T["owner"])
    report(st_v == 403 and (o_v or {}).get("error", {}).get("code") == "forbidden" and st_d == 403
           and not diff_session(unchanged, snap["s4"]), "persist_viewer_editor_refused_after_restart",
           "viewer PUT %s %s, editor DELETE %s, state %s" % (st_v, o_v, st_d, diff_session(unchanged, snap["s4"]) or "unchanged"))
    # WebSocket reconnects: the same pose, handles, weights, frame
    check_welcome(d, "persist_ws_reconnect_owner_same_pose", sess["s1"]["id"], sess["s1"]["token"], snap["s1"])
    check_welcome(d, "persist_ws_reconnect_editor_same_pose", s4["id"], T["editor"], snap["s4"])
    check_welcome(d, "persist_ws_reconnect_soft_same_pose", sess["s3"]["id"], (sess["s3"].get("tokens") or {}).get("editor", ""), snap["s3"])
    p4 = (snap["s4"]["info"] or {}).get("pose", -1)
    try:
        w, fr, ans = asyncio.run(ws_welcome(d, s4["id"], T["viewer"], {"type": "update", "seq": 9, "set": bars["a"].drag(6)}))
        after = session_state(d, s4["id"], T["owner"])
        report(w.get("role") == "viewer" and w.get("pose") == p4 and ans and ans["type"] == "error"
               and ans["error"]["code"] == "forbidden" and not diff_session(after, snap["s4"]),
               "persist_ws_viewer_watch_only_after_restart", "welcome role %s, answer %s" % (w.get("role"), ans))
    except Exception as e:  # noqa: BLE001
        report(False, "persist_ws_viewer_watch_only_after_restart", repr(e))
    # the restored session works on: an editor's update is pose + 1
    p4 = (snap["s4"]["info"] or {}).get("pose", -1)
    st_e, o_e = d.json("PUT", path + "/handles", {"seq": 77, "handles": bars["a"].drag(7)}, bearer(T["editor"]))
    report(st_e == 200 and o_e["pose"] == p4 + 1 and o_e["seq"] == 77, "persist_restored_session_solves_on",
           "%s pose %s (was %s)" % (st_e, (o_e or {}).get("pose"), p4))
    st_o, _ = d.json("DELETE", "/v1/sessions/" + sess["sD"]["id"], headers=bearer(sess["sD"]["token"]))
    st_g, _ = d.json("GET", "/v1/sessions/" + sess["sD"]["id"], headers=bearer(sess["sD"]["token"]))
    report(st_o == 204 and st_g == 404, "persist_owner_delete_after_restart", "DELETE %s, GET after %s" % (st_o, st_g))
    m_after_kill = d.metrics()
    print("# store_skipped_total after the mid-load kill: %s" % m_after_kill.get("meshikd_store_skipped_total"))

    # ---------------------------------------------------------- 3. corrupt files
    live = {n: s for n, s in sess.items() if n != "sD"}
    snap = {n: session_state(d, s["id"], s["token"]) for n, s in live.items()}
    created = recs["mk"].acks
    csnap = {s["id"]: session_state(d, s["id"], s["token"]) for s in created}
    all_models = dict(models)
    all_models.update({"load-%s" % mid: mid for mid in acked_models})
    all_models.update({"extra-%s" % mid: mid for mid in extra})
    msnap = {k: model_state(d, mid) for k, mid in all_models.items()}
    d.kill9()

    sid_T = sess["sT"]["id"]
    journal = os.path.join(data, "sessions", sid_T + ".mkj")
    corrupt_ok = True
    names = {}
    leftovers = []
    try:
        size = os.path.getsize(journal)
        records = journal_records(journal)
        assert sum(12 + n for _, n, _ in records) == size, "the journal is not whole records"
        os.truncate(journal, size - 10)  # into its last record
        # what a restart must give: the state of the record before the torn one
        torn_expect = None if len(records) < 2 else records[-2][2].get("pose", 0)
        names["journal"] = [sid_T]
        rec_path = os.path.join(data, "models", models["vblob"] + ".json")
        rec_text = open(rec_path).read()
        blobs = [f[:-4] for f in os.listdir(os.path.join(data, "blobs")) if f.endswith(".mkm") and f[:-4] in rec_text]
        assert len(blobs) == 1, "the record of %s names %d blob files: %s" % (models["vblob"], len(blobs), rec_text[:200])
        blob = os.path.join(data, "blobs", blobs[0] + ".mkm")
        raw = bytearray(open(blob, "rb").read())
        raw[len(raw) // 2] ^= 0x5A
        open(blob, "wb").write(bytes(raw))
        names["blob"] = [blobs[0], models["vblob"]]
        with open(os.path.join(data, "models", models["vrec"] + ".json"), "wb") as f:
            f.write(b'{"id": "' + models["vrec"].encode() + b'", "name": \x00\xff\xfe garbage ]]]')
        names["record"] = [models["vrec"]]
        os.makedirs(os.path.join(data, "tmp"), exist_ok=True)
        leftovers = os.listdir(os.path.join(data, "tmp"))  # from the mid-load kill, if not cleaned up
        tmpname = "m0123456789abcdef.json.partial"
        with open(os.path.join(data, "tmp", tmpname), "wb") as f:
            f.write(rec_text[: len(rec_text) // 2].encode())
        names["tmp"] = [tmpname]
        os.unlink(os.path.join(data, "sessions", sess["sP"]["id"] + ".pose"))
    except (OSError, AssertionError) as e:
        corrupt_ok = False
        report(False, "persist_store_layout", "cannot corrupt the store as planned: %s" % e)
    if not corrupt_ok:
        return
    report(True, "persist_store_layout", "")
    d = d.restart()
    report(d.healthy(), "persist_restart_with_corrupt_files", d.log()[-300:])
    # touch everything (loading is lazy), then read the log and the counter
    st, lst = d.json("GET", "/v1/models")
    listed = {m["id"] for m in (lst or {}).get("models", [])}
    vb = model_state(d, models["vblob"])
    vr = model_state(d, models["vrec"])
    bad = []
    for k, mid in all_models.items():
        if mid in (models["vblob"], models["vrec"]):
            continue
        got = model_state(d, mid)
        if got != msnap[k] or got["status"] != (200, 200):
            bad.append("%s %s" % (k, got["status"]))
    report(not bad, "persist_corrupt_others_models_served", "; ".join(bad))
    st_list_after, lst2 = d.json("GET", "/v1/models")
    listed_after = {m["id"] for m in (lst2 or {}).get("models", [])}
    report(vr["status"][0] == 404 and vr["status"][1] == 404 and models["vrec"] not in listed,
           "persist_corrupt_model_record_skipped", "status %s, listed %s" % (vr["status"], models["vrec"] in listed))
    report(vb["mesh"] is None and vb["status"][1] != 200 and models["vblob"] not in listed_after,
           "persist_corrupt_blob_never_served", "status %s, listed after use %s" % (vb["status"], models["vblob"] in listed_after))
    bad = []
    for n, s in live.items():
        if n in ("sT", "sP"):
            continue
        why = diff_session(session_state(d, s["id"], s["token"]), snap[n])
        if not why and snap[n]["status"] != (200, 200, 200):
            why = "status %s" % (snap[n]["status"],)
        if why:
            bad.append("%s: %s" % (n, why))
    bad += ["%s: %s" % (sid, w) for sid, w in ((sid, diff_session(session_state(d, sid, s["token"]), csnap[sid]))
                                               for sid, s in ((x["id"], x) for x in created)) if w]
    report(not bad, "persist_corrupt_others_sessions_served", "; ".join(bad)[:500])
    # the truncated journal: the last complete record's state, complete (or
    # absent when the torn record was the open one)
    got = session_state(d, sid_T, sess["sT"]["token"])
    info = got["info"]
    if torn_expect is None:
        report(got["status"][0] == 404, "persist_truncated_journal_whole_or_absent",
               "the open record was torn, yet status %s" % (got["status"],))
    elif info:
        hist = [h for h in history_T if h[0] == info["pose"]]
        pos = json.loads(got["json"])["positions"] if got["json"] else []
        if hist and info["pose"] == torn_expect:
            p, hs, hpos, hw = hist[0]
            dev = max_abs(pos, hpos) / bars["b"].diag
            ok = (handle_pairs(info["handles"]) == handle_pairs(hs) and info["weights"] == hw
                  and (dev <= POSITION_TOL if p else pos == hpos) and p < history_T[-1][0])
            report(ok, "persist_truncated_journal_whole_or_absent",
                   "pose %d (last %d): handles %s, weights %s (max |dw| %.3g), positions off by %.3g of the diagonal" % (
                       p, history_T[-1][0], handle_pairs(info["handles"]) == handle_pairs(hs), info["weights"] == hw,
                       max_abs(info["weights"], hw), dev))
            print("# truncated journal: session back at pose %d (the journal held %d)" % (p, history_T[-1][0]))
        else:
            report(False, "persist_truncated_journal_whole_or_absent",
                   "pose %s, want %s, the last complete record's (acknowledged: %s)" % (
                       info["pose"], torn_expect, bool(hist)))
    else:
        report(False, "persist_truncated_journal_whole_or_absent",
               "status %s, want the session at pose %s (its last complete record)" % (got["status"], torn_expect))
    # the deleted pose cache: same state, positions re-solved
    got = session_state(d, sess["sP"]["id"], sess["sP"]["token"])
    info, want = got["info"] or {}, snap["sP"]["info"]
    pos = json.loads(got["json"])["positions"] if got["json"] else []
    dev = max_abs(pos, json.loads(snap["sP"]["json"] or b"{}").get("positions", [])) / bars["c"].diag
    report(got["status"] == (200, 200, 200) and info.get("pose") == want["pose"] and info.get("weights") == want["weights"]
           and handle_pairs(info.get("handles", [])) == handle_pairs(want["handles"]) and dev <= POSITION_TOL,
           "persist_pose_cache_lost_resolved",
           "pose %s/%s, handles %s, weights %s (max |dw| %.3g), positions off by %.3g of the diagonal" % (
               info.get("pose"), want["pose"], handle_pairs(info.get("handles", [])) == handle_pairs(want["handles"]),
               info.get("weights") == want["weights"], max_abs(info.get("weights", []), want["weights"]), dev))
    # reported: one "store: skipped" line naming each bad file, and the counter
    log = d.log()
    lines = [l for l in log.splitlines() if "store: skipped" in l]
    unnamed = [k for k, alts in names.items() if not any(any(a in l for a in alts) for l in lines)]
    report(len(lines) >= 4 and not unnamed, "persist_corrupt_files_logged",
           "%d 'store: skipped' lines, none naming %s: %s" % (len(lines), unnamed, lines[:6]))
    # touched twice (every model and session was asked for above, and again
    # here): a bad file is one skip, not one per lookup
    for mid in (models["vblob"], models["vrec"]):
        model_state(d, mid)
    session_state(d, sid_T, sess["sT"]["token"])
    d.json("GET", "/v1/models")
    m = d.metrics()
    skipped = m.get("meshikd_store_skipped_total")
    want = 4 + len(leftovers)
    report(skipped == want, "persist_corrupt_files_counted",
           "meshikd_store_skipped_total %s, want %d (4 bad files made + %d left in tmp/ by the kill); %d log lines"
           % (skipped, want, len(leftovers), len(lines)))
    for l in lines:
        print("# " + l)
    report(d.healthy(), "persist_daemon_healthy_at_end", "")
    d.stop()
    print("# test_persistence took %.1f s" % (time.time() - t_start))


if __name__ == "__main__":
    mkd.run_main("test_persistence", main, needs_websockets=True)
