#!/usr/bin/python3
"""Two meshikd sharing one --data-dir, talked to directly (no load
balancer): what keeps a session's history from forking when two replicas
both hold it (a failover, then the balancer routing it back; a WebSocket
that stayed on the old replica).

- a model uploaded to A is served by B (B loads it from the store), and
  B's model list shows it;
- a session created on A and updated through B: A's next read finds the
  journal changed and serves B's state, bit for bit;
- a WebSocket client on A while B updates the session: A's next update
  finds the journal written by B, is refused, and A closes its WebSocket
  clients with 1001 so that they reconnect; the journal keeps B's history
  (a fresh daemon on the same store serves B's pose);
- a session or model deleted through B is gone on A (404).
"""
import asyncio
import json
import os
import shutil
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402

try:
    import websockets
except ImportError:  # pragma: no cover
    websockets = None


def main():
    tmp = tempfile.mkdtemp(prefix="meshik-replicas-")
    store = os.path.join(tmp, "store")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar)
    fields = [("name", None, None, b"bar"),
              ("reference", "reference.obj", None, open(os.path.join(bar, "reference.obj"), "rb").read())]
    for p in sorted(os.listdir(os.path.join(bar, "poses"))):
        fields.append(("example", p, None, open(os.path.join(bar, "poses", p), "rb").read()))
    body, ctype = mkd.multipart(fields)
    a = mkd.start("--data-dir", store, "--replica", "A", "--quiet")
    b = mkd.start("--data-dir", store, "--replica", "B", "--quiet")
    st, m = a.json("POST", "/v1/models", body, {"Content-Type": ctype})
    st_b, mb = b.json("GET", "/v1/models/%s" % m.get("id"))
    st_l, lb = b.json("GET", "/v1/models")
    report(st == 201 and st_b == 200 and mb["vertices"] == m["vertices"] and
           any(x["id"] == m["id"] for x in lb["models"]),
           "replicas_model_shared", "upload %s, B get %s, B list %s" % (st, st_b, st_l))
    nv = m["vertices"]
    st, s = a.json("POST", "/v1/sessions", {"model": m["id"]})
    own = {"Authorization": "Bearer " + s["token"]}
    hp = "/v1/sessions/%s/handles" % s["id"]
    def hs(t):
        return {"handles": [{"vertex": 0, "position": [0, 0, 0]}, {"vertex": nv - 1, "position": [t, 1.0, 0.1]}]}
    st1, r1 = a.json("PUT", hp, hs(3.0), own)
    st2, r2 = b.json("PUT", hp, hs(2.5), own)
    st3, g = a.json("GET", "/v1/sessions/%s" % s["id"], None, own)
    _, _, pos_a = a.request("GET", "/v1/sessions/%s/mesh" % s["id"], None, dict(own, Accept="application/octet-stream"))
    _, _, pos_b = b.request("GET", "/v1/sessions/%s/mesh" % s["id"], None, dict(own, Accept="application/octet-stream"))
    report(st1 == 200 and st2 == 200 and st3 == 200 and g["pose"] == r2["pose"] == r1["pose"] + 1 and
           g["handles"][1]["position"] == [2.5, 1.0, 0.1] and g["weights"] == r2["weights"] and pos_a == pos_b,
           "replicas_reader_sees_other_replicas_write",
           "PUT A %s, PUT B %s, GET A %s pose %s (B answered %s), same bytes %s" %
           (st1, st2, st3, g.get("pose"), r2.get("pose"), pos_a == pos_b))

    async def ws_fork():
        uri = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % (a.port, s["id"], s["tokens"]["editor"])
        async with websockets.connect(uri, max_size=None) as ws:
            welcome = json.loads(await ws.recv())
            await ws.recv()  # its positions frame
            st, r = b.json("PUT", hp, hs(2.0), own)  # B moves the session on
            await ws.send(json.dumps({"type": "update", "seq": 1,
                                      "set": [{"vertex": nv - 1, "position": [9.0, 9.0, 9.0]}]}))
            msgs, code = [], None
            try:
                while True:
                    x = await asyncio.wait_for(ws.recv(), 10)
                    if isinstance(x, str):
                        msgs.append(json.loads(x))
            except websockets.ConnectionClosed as e:
                code = e.code if e.rcvd is None else e.rcvd.code
                reason = e.rcvd.reason if e.rcvd else ""
            return welcome, st, r, msgs, code, reason

    if websockets is None:
        mkd.skip("replicas_stale_websocket_refused", "python3-websockets is not installed")
    else:
        welcome, st, r, msgs, code, reason = asyncio.run(ws_fork())
        solved = [x for x in msgs if x.get("type") == "solved"]
        errs = [x for x in msgs if x.get("type") == "error"]
        report(welcome.get("replica") == "A" and st == 200 and code == 1001 and "moved" in reason and not solved and
               errs and errs[0]["error"]["code"] == "unavailable",
               "replicas_stale_websocket_refused",
               "welcome replica %s, B PUT %s, close %s %r, messages %s" % (welcome.get("replica"), st, code, reason, msgs))
        c = mkd.start("--data-dir", store, "--replica", "C", "--quiet")
        st, g = c.json("GET", "/v1/sessions/%s" % s["id"], None, own)
        _, _, pos_c = c.request("GET", "/v1/sessions/%s/mesh" % s["id"], None, dict(own, Accept="application/octet-stream"))
        _, _, pos_b = b.request("GET", "/v1/sessions/%s/mesh" % s["id"], None, dict(own, Accept="application/octet-stream"))
        report(st == 200 and g["pose"] == r["pose"] and g["handles"][1]["position"] == [2.0, 1.0, 0.1] and
               g["weights"] == r["weights"] and pos_c == pos_b,
               "replicas_history_not_forked", "fresh daemon: %s pose %s (B's last %s), handle %s, same bytes %s" %
               (st, g.get("pose"), r.get("pose"), g.get("handles"), pos_c == pos_b))
        c.stop()
    # compaction: 150 accepted updates leave a journal of at most 64 records,
    # and the state survives kill -9 bit for bit
    st, s2 = a.json("POST", "/v1/sessions", {"model": m["id"]})
    own2 = {"Authorization": "Bearer " + s2["token"]}
    c = a.conn()
    sizes, last = [], None
    for k in range(150):
        st, last = a.json("PUT", "/v1/sessions/%s/handles" % s2["id"], hs(2.0 + 0.01 * k), own2, conn=c)
        sizes.append(os.path.getsize(os.path.join(store, "sessions", s2["id"] + ".mkj")))
    c.close()
    with open(os.path.join(store, "sessions", s2["id"] + ".mkj"), "rb") as f:
        records = f.read().count(b"MKJ1")
    _, _, before = a.request("GET", "/v1/sessions/%s/mesh" % s2["id"], None, dict(own2, Accept="application/octet-stream"))
    a.kill9()
    a = a.restart()
    st, g = a.json("GET", "/v1/sessions/%s" % s2["id"], None, own2)
    _, _, after = a.request("GET", "/v1/sessions/%s/mesh" % s2["id"], None, dict(own2, Accept="application/octet-stream"))
    report(st == 200 and records <= 64 and g["pose"] == last["pose"] == 150 and
           g["weights"] == last["weights"] and g["handles"][1]["position"] == [2.0 + 0.01 * 149, 1.0, 0.1] and before == after,
           "replicas_journal_compacted_and_restored",
           "%d records left, journal %d..%d bytes, pose %s (last answer %s), same bytes %s" %
           (records, min(sizes), max(sizes), g.get("pose"), last.get("pose"), before == after))
    st_d = b.request("DELETE", "/v1/sessions/%s" % s["id"], None, own)[0]
    st_a = a.request("GET", "/v1/sessions/%s" % s["id"], None, own)[0]
    report(st_d == 204 and st_a == 404, "replicas_session_delete_seen", "delete on B %s, GET on A %s" % (st_d, st_a))
    st_d = b.request("DELETE", "/v1/models/%s" % m["id"])[0]
    st_a = a.request("GET", "/v1/models/%s" % m["id"])[0]
    report(st_d == 204 and st_a == 404, "replicas_model_delete_seen", "delete on B %s, GET on A %s" % (st_d, st_a))
    report(a.alive() and b.alive(), "replicas_alive_at_end", "")
    a.stop()
    b.stop()
    shutil.rmtree(tmp, ignore_errors=True)
    return 1 if mkd.failures else 0


if __name__ == "__main__":
    sys.exit(main())
