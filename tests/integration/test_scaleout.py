#!/usr/bin/python3
"""Scale-out: three meshikd replicas sharing one --data-dir behind nginx
(docker/nginx.conf.template, rendered by docker/nginx-conf.sh: the
configuration the compose file deploys), all on loopback, started here by
tests/integration/daemon_util/cluster.py and killed at exit.

What must hold (issue 6, "More than one machine"):
- a model uploaded through nginx is on the shared store: every replica
  serves it, whichever one took the upload;
- session creation is spread (no session id yet), and after it every request
  of one session (GET, PUT handles, GET mesh, the WebSocket upgrade) lands
  on one replica: the X-Meshik-Replica header, nginx's own access log
  (which upstream it chose) and the replicas' /metrics all say so;
- kill -9 of that replica: the session's next request through nginx is
  served by another replica, which rebuilds the session from the shared
  store with the same id, tokens, handles, pose number and weights (JSON
  doubles compared exactly) and the same positions (byte-exact: the pose
  cache survives kill -9), and every later request stays there; sessions
  on the surviving replicas do not move (consistent hashing);
- a WebSocket reconnect through nginx gets the welcome from the new
  replica with that pose, and updates solve there;
- the dead replica restarted: its sessions come back to it and it serves
  the pose the other replica wrote meanwhile; once it has written, the
  other replica's copy is stale: an update on a WebSocket still open there
  is refused ("unavailable", close 1001) and the reconnect through nginx
  lands on the restarted replica with its pose;
- errors nginx makes itself (body over the cap) are the API's JSON errors.

Hang guard (not a time goal: timing is make bench's): an alarm stops
everything after 600 s with a FAIL line, below run.sh's limit, so the
nginx clusters are cleaned up.
"""
import asyncio
import atexit
import json
import os
import re
import shutil
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402
import cluster  # noqa: E402

try:
    import websockets
except ImportError:  # pragma: no cover
    websockets = None

N_SESSIONS = 12
MAX_BODY_MB = 4


def bar_upload_body(bar_dir, name="bar"):
    """A multipart model upload of the generated bar: (body, content type)."""
    fields = [("name", None, None, name.encode()),
              ("reference", "reference.obj", "text/plain", open(os.path.join(bar_dir, "reference.obj"), "rb").read())]
    for p in sorted(os.listdir(os.path.join(bar_dir, "poses"))):
        fields.append(("example", p, "text/plain", open(os.path.join(bar_dir, "poses", p), "rb").read()))
    return mkd.multipart(fields)


def auth(s):
    return {"Authorization": "Bearer " + s["token"]}


class Router:
    """Which replica served a request: the X-Meshik-Replica header, and
    independently nginx's access log (upstream=127.0.0.1:PORT, the last
    one tried when nginx retried)."""

    def __init__(self, c):
        self.c, self.seen = c, len(c.access_lines())
        self.header_missing = 0

    def upstream(self, method, path):
        """The replica nginx chose for the newest logged "METHOD PATH"
        (waits for nginx to write the line: it logs after answering; other
        lines, e.g. a WebSocket's when it closes, may come in between)."""
        want = '"%s %s ' % (method, path)
        deadline = time.time() + 2
        while True:
            lines = self.c.access_lines()
            mine = [i for i in range(self.seen, len(lines)) if want in lines[i]]
            if mine or time.time() > deadline:
                break
            time.sleep(0.005)
        if not mine:
            return None
        self.seen = mine[-1] + 1
        # "upstream=A:1, B:2 upstream_status=502, 200" when nginx retried:
        # the last address is the one that answered.
        m = re.search(r"upstream=(.*?) upstream_status=", lines[mine[-1]])
        ports = re.findall(r":(\d+)", m.group(1)) if m else []
        if not ports:
            return None
        r = self.c.by_port(int(ports[-1]))
        return r.name if r else None

    def request(self, method, path, body=None, headers=None):
        """(status, headers, body, header replica, log replica)."""
        st, h, data = self.c.lb.request(method, path, body, headers)
        name = h.get("x-meshik-replica")
        if name is None:
            self.header_missing += 1
        return st, h, data, name, self.upstream(method, path)

    def json(self, method, path, body=None, headers=None):
        st, h, data, name, up = self.request(method, path, body, headers)
        try:
            obj = json.loads(data) if data else None
        except ValueError:
            obj = None
        return st, obj, name, up


def solves(r):
    return r.metrics().get("meshikd_solve_duration_seconds_count", 0.0)


def state_key(st):
    """What must survive a move, compared exactly."""
    return {k: st.get(k) for k in ("id", "model", "mode", "soft_weight", "pose", "handles", "weights")}


async def ws_open(port, s, replica_name_wanted=None):
    url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % (port, s["id"], s["token"])
    ws = await websockets.connect(url, ping_interval=None, max_size=2 ** 24, open_timeout=10)
    welcome = json.loads(await asyncio.wait_for(ws.recv(), 10))
    frame = await asyncio.wait_for(ws.recv(), 10)
    return ws, welcome, frame


async def ws_update(ws, seq, handles):
    await ws.send(json.dumps({"type": "update", "seq": seq, "set": handles}))
    deadline = time.time() + 15
    while time.time() < deadline:
        m = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.time()))
        if isinstance(m, str):
            j = json.loads(m)
            if j.get("type") in ("solved", "error") and j.get("seq") == seq:
                return j
    return None


def main():
    why = cluster.nginx_available()
    if why:
        mkd.skip("test_scaleout", why)
        return 0
    cluster.install_signal_cleanup(600, lambda: print("FAIL test_scaleout: hung, stopped after 600 s", flush=True))
    t_start = time.time()
    tmp = tempfile.mkdtemp(prefix="meshik-scaleout-")
    atexit.register(shutil.rmtree, tmp, True)
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar)
    handles = json.load(open(os.path.join(bar, "handles.json")))["handles"]

    # The compose file must deploy what is tested here: the same renderer,
    # and the replicas' body cap equal to nginx's.
    compose = open(os.path.join(mkd.ROOT, "docker", "compose.yaml")).read() \
        if os.path.exists(os.path.join(mkd.ROOT, "docker", "compose.yaml")) else ""
    caps = set(re.findall(r"--max-body-mb[\"',\s]+(\d+)", compose))
    report("nginx-conf.sh" in compose and len(caps) == 1 and compose.count("--replica") >= 3
           and compose.count("--trust-proxy") >= 3,
           "scaleout_compose_uses_the_tested_config",
           "docker/compose.yaml: renderer %s, --max-body-mb values %s" % ("nginx-conf.sh" in compose, sorted(caps)))

    # --fsync never: kill -9 is a process crash; the page cache keeps what
    # was written (power loss is the persistence test's business).
    c = cluster.Cluster(3, daemon_args=["--threads", "1", "--fsync", "never"], max_body_mb=MAX_BODY_MB)
    names = [r.name for r in c.replicas]
    rt = Router(c)

    # ---------------------------------------------------------------- model
    body, ctype = bar_upload_body(bar)
    st, m, up_name, up_log = rt.json("POST", "/v1/models", body, {"Content-Type": ctype})
    report(st == 201 and isinstance(m, dict) and "id" in m, "scaleout_model_upload_through_nginx", "%s %s" % (st, m))
    if st != 201:
        return 1
    mid = m["id"]
    seen = {}
    for r in c.replicas:
        rst, obj = r.json("GET", "/v1/models/" + mid)
        seen[r.name] = (rst, obj.get("vertices") if isinstance(obj, dict) else obj)
    report(all(v == (200, m["vertices"]) for v in seen.values()), "scaleout_model_on_every_replica",
           "uploaded through %s; GET /v1/models/%s per replica: %s" % (up_log, mid, seen))

    # ------------------------------------------------------------- sessions
    sessions, created_on = [], []
    for i in range(N_SESSIONS):
        st, s, name, up = rt.json("POST", "/v1/sessions", {"model": mid})
        if st != 201:
            report(False, "scaleout_session_create_through_nginx", "%s %s" % (st, s))
            return 1
        sessions.append(s)
        created_on.append(up)
    report(len(set(created_on)) >= 2, "scaleout_creation_spread",
           "%d creations landed on %s (no session id yet: spread by $request_id)" % (N_SESSIONS, created_on))

    # Every request of one session on one replica.
    home, mismatch, header_vs_log = {}, [], []
    for k, s in enumerate(sessions):
        sid = s["id"]
        reqs = [("GET", "/v1/sessions/" + sid, None),
                ("PUT", "/v1/sessions/%s/handles" % sid, {"seq": 1, "handles": handles}),
                ("GET", "/v1/sessions/%s/mesh" % sid, None),
                ("PUT", "/v1/sessions/%s/handles" % sid, {"seq": 2, "handles": handles}),
                ("GET", "/v1/sessions/" + sid, None)]
        got = []
        for method, path, b in reqs:
            st, obj, name, up = rt.json(method, path, b, auth(s))
            if st != 200:
                mismatch.append("%s %s -> %s %s" % (method, path, st, str(obj)[:120]))
            got.append(up)
            if name is not None and name != up:
                header_vs_log.append("%s %s: header %s, nginx upstream %s" % (method, path, name, up))
        if len(set(got)) != 1 or None in got:
            mismatch.append("session %s served by %s" % (sid, got))
        home[sid] = got[0]
    report(not mismatch, "scaleout_session_sticks_to_one_replica", "; ".join(mismatch[:4]))
    report(rt.header_missing == 0 and not header_vs_log, "scaleout_replica_header_names_nginx_upstream",
           "%d responses without X-Meshik-Replica; %s" % (rt.header_missing, "; ".join(header_vs_log[:3])))
    spread = {n: sum(1 for v in home.values() if v == n) for n in names}
    report(sum(1 for v in spread.values() if v) >= 2, "scaleout_sessions_spread_by_hash",
           "sessions per replica %s" % spread)

    # Metrics: only the home replica solves the session's updates.
    s = sessions[0]
    sid, R = s["id"], home[s["id"]]
    before = {r.name: solves(r) for r in c.replicas}
    for i in range(5):
        rt.json("PUT", "/v1/sessions/%s/handles" % sid, {"seq": 10 + i, "handles": handles}, auth(s))
    after = {r.name: solves(r) for r in c.replicas}
    delta = {n: after[n] - before[n] for n in names}
    report(delta[R] == 5 and all(delta[n] == 0 for n in names if n != R), "scaleout_metrics_home_replica_solves",
           "home %s; solves per replica %s" % (R, delta))
    info = c.replica(R).request("GET", "/metrics")[2].decode()
    report('meshikd_replica_info{replica="%s"} 1' % R in info, "scaleout_metrics_replica_info",
           "no meshikd_replica_info{replica=\"%s\"} 1 in %s's /metrics" % (R, R))

    # A moved pose: drag the tip so the pose is not the first one solved.
    tip = [dict(hh, position=[hh["position"][0], hh["position"][1] + 0.3, hh["position"][2]])
           if hh["position"][0] > 1 else hh for hh in handles]
    st, res, name, up = rt.json("PUT", "/v1/sessions/%s/handles" % sid, {"seq": 20, "handles": tip}, auth(s))
    report(st == 200 and up == R, "scaleout_update_before_kill", "%s on %s" % (st, up))

    loop = asyncio.new_event_loop()
    ws1 = None
    if websockets is None:
        mkd.skip("scaleout_websocket", "python3-websockets is not installed")
    else:
        async def ws_home():
            ws, w, _ = await ws_open(c.lb.port, s)
            j = await ws_update(ws, 30, tip)
            return ws, w, j, ws.response_headers.get("X-Meshik-Replica")
        mc0 = {r.name: r.metrics().get("meshikd_websocket_connections_total", 0) for r in c.replicas}
        try:
            ws1, w, j, hname = loop.run_until_complete(ws_home())
            mc1 = {r.name: r.metrics().get("meshikd_websocket_connections_total", 0) for r in c.replicas}
            dws = {n: mc1[n] - mc0[n] for n in names}
            report(w.get("type") == "welcome" and w.get("session") == sid and w.get("replica") == R
                   and hname == R and j is not None and j.get("type") == "solved"
                   and dws[R] == 1 and all(dws[n] == 0 for n in names if n != R),
                   "scaleout_websocket_on_home_replica",
                   "home %s; welcome replica %s, upgrade header %s, update %s, ws connections per replica %s"
                   % (R, w.get("replica"), hname, j and j.get("type"), dws))
        except Exception as e:  # noqa: BLE001
            report(False, "scaleout_websocket_on_home_replica", "%s: %s" % (type(e).__name__, e))

    st, st_before, _, _ = rt.json("GET", "/v1/sessions/" + sid, None, auth(s))
    st2, mesh_before, _, _ = rt.json("GET", "/v1/sessions/%s/mesh" % sid, None, auth(s))
    others_before = {x["id"]: home[x["id"]] for x in sessions}

    # ------------------------------------------------------------ kill -9
    c.kill(R)
    t_kill = time.time()
    if ws1 is not None:
        async def closed():
            try:
                await asyncio.wait_for(ws1.recv(), 10)
                while True:
                    await asyncio.wait_for(ws1.recv(), 10)
            except websockets.exceptions.ConnectionClosed:
                return True
            except asyncio.TimeoutError:
                return False
        report(loop.run_until_complete(closed()), "scaleout_websocket_closed_when_replica_dies",
               "the client's connection through nginx stayed open 10 s after %s died" % R)

    st, st_after, name, up = rt.json("GET", "/v1/sessions/" + sid, None, auth(s))
    t_first = time.time() - t_kill
    R2 = up
    report(st == 200 and R2 is not None and R2 != R and name == R2, "scaleout_moved_to_another_replica",
           "after kill -9 of %s: %s served by %s (header %s)" % (R, st, up, name))
    report(st == 200 and st_before is not None and state_key(st_after) == state_key(st_before)
           and st_after.get("pose", 0) >= 1 and len(st_after.get("handles") or []) == len(handles),
           "scaleout_same_state_after_move",
           "before %s\nafter %s" % (json.dumps(state_key(st_before or {}))[:300],
                                   json.dumps(state_key(st_after or {}))[:300]))
    st, mesh_after, name, up = rt.json("GET", "/v1/sessions/%s/mesh" % sid, None, auth(s))
    same = (st == 200 and mesh_before is not None and mesh_after.get("positions") == mesh_before.get("positions")
            and mesh_after.get("pose") == mesh_before.get("pose"))
    report(same and up == R2, "scaleout_same_positions_after_move",
           "status %s on %s; pose %s vs %s; positions equal: %s" % (
               st, up, (mesh_after or {}).get("pose"), (mesh_before or {}).get("pose"),
               st == 200 and mesh_after.get("positions") == (mesh_before or {}).get("positions")))
    print("# first request after kill -9 of %s answered by %s in %.1f ms" % (R, R2, t_first * 1000))

    stay = []
    for i in range(4):
        st, obj, name, up = rt.json("GET", "/v1/sessions/" + sid, None, auth(s))
        stay.append((st, up))
    st, res, name, up = rt.json("PUT", "/v1/sessions/%s/handles" % sid, {"seq": 40, "handles": handles}, auth(s))
    stay.append((st, up))
    report(all(x == (200, R2) for x in stay) and res is not None and res.get("pose") == st_before.get("pose", -9) + 1,
           "scaleout_later_requests_stay_on_new_replica",
           "%s; pose after update %s (before kill %s)" % (stay, res and res.get("pose"), st_before.get("pose")))
    pose_on_r2 = res.get("pose") if res else None
    st, mesh_r2, _, _ = rt.json("GET", "/v1/sessions/%s/mesh" % sid, None, auth(s))

    # Only the dead replica's sessions moved, and they all answer.
    moved, unmoved_wrong, failed = 0, [], []
    for x in sessions:
        st, obj, name, up = rt.json("GET", "/v1/sessions/" + x["id"], None, auth(x))
        if st != 200:
            failed.append("%s: %s" % (x["id"], st))
        elif others_before[x["id"]] == R:
            moved += 1
            if up == R:
                failed.append("%s still on the dead %s" % (x["id"], R))
        elif up != others_before[x["id"]]:
            unmoved_wrong.append("%s %s -> %s" % (x["id"], others_before[x["id"]], up))
    report(not failed and not unmoved_wrong, "scaleout_only_dead_replicas_sessions_move",
           "%d moved; %s %s" % (moved, failed[:3], unmoved_wrong[:3]))

    creates = [rt.json("POST", "/v1/sessions", {"model": mid})[0] for _ in range(6)]
    report(all(x == 201 for x in creates), "scaleout_create_with_a_replica_dead", str(creates))

    st, st_r2, _, _ = rt.json("GET", "/v1/sessions/" + sid, None, auth(s))
    if websockets is not None:
        async def reconnect():
            ws, w, frame = await ws_open(c.lb.port, s)
            j = await ws_update(ws, 50, tip)
            await ws.close()
            return w, j, ws.response_headers.get("X-Meshik-Replica")
        try:
            w, j, hname = loop.run_until_complete(reconnect())
            report(w.get("type") == "welcome" and w.get("session") == sid and w.get("replica") == R2
                   and w.get("pose") == pose_on_r2
                   and w.get("handles") == (st_r2 or {}).get("handles") and hname == R2
                   and j is not None and j.get("type") == "solved" and j.get("pose") == pose_on_r2 + 1,
                   "scaleout_websocket_reconnect_new_replica",
                   "welcome replica %s (want %s), pose %s (want %s), header %s, update %s" % (
                       w.get("replica"), R2, w.get("pose"), pose_on_r2, hname, j and (j.get("type"), j.get("pose"))))
            pose_on_r2 = j.get("pose") if j and j.get("type") == "solved" else pose_on_r2
        except Exception as e:  # noqa: BLE001
            report(False, "scaleout_websocket_reconnect_new_replica", "%s: %s" % (type(e).__name__, e))
    st, mesh_r2, _, _ = rt.json("GET", "/v1/sessions/%s/mesh" % sid, None, auth(s))

    # ------------------------------------------ the dead replica comes back
    # A WebSocket stays open on R2 across the move back (nginx keeps an
    # established connection where it is).
    ws2 = None
    if websockets is not None:
        try:
            ws2, w2, _ = loop.run_until_complete(ws_open(c.lb.port, s))
            if w2.get("replica") != R2:
                report(False, "scaleout_websocket_before_move_back", "welcome from %s, want %s" % (w2.get("replica"), R2))
        except Exception as e:  # noqa: BLE001
            report(False, "scaleout_websocket_before_move_back", "%s: %s" % (type(e).__name__, e))
            ws2 = None
    c.restart(R)
    c.reload_nginx()  # forget that R had failed (else: back after fail_timeout)
    deadline = time.time() + 10
    while True:
        st, obj, name, up = rt.json("GET", "/v1/sessions/" + sid, None, auth(s))
        if up == R or time.time() > deadline:
            break
        time.sleep(0.2)
    st, mesh_back, name2, up2 = rt.json("GET", "/v1/sessions/%s/mesh" % sid, None, auth(s))
    report(st == 200 and up == R and up2 == R and obj is not None and obj.get("pose") == pose_on_r2
           and mesh_back.get("positions") == (mesh_r2 or {}).get("positions"),
           "scaleout_back_on_restarted_replica_with_latest_pose",
           "served by %s/%s (want %s), pose %s (want %s, written by %s), positions equal %s" % (
               up, up2, R, obj and obj.get("pose"), pose_on_r2, R2,
               mesh_back is not None and mesh_back.get("positions") == (mesh_r2 or {}).get("positions")))

    # R now writes the session; R2's copy is stale: an update on the
    # WebSocket still open there is refused (error "unavailable", then
    # close 1001), and the reconnect through nginx lands on R with R's pose.
    st, res, name, up = rt.json("PUT", "/v1/sessions/%s/handles" % sid, {"seq": 60, "handles": tip}, auth(s))
    report(st == 200 and up == R and res.get("pose") == pose_on_r2 + 1, "scaleout_update_on_restarted_replica",
           "%s on %s, pose %s (want %s)" % (st, up, res and res.get("pose"), pose_on_r2 + 1))
    pose_on_r = res.get("pose") if st == 200 else None
    if ws2 is not None:
        async def stale():
            await ws2.send(json.dumps({"type": "update", "seq": 61, "set": handles}))
            err, code = None, None
            try:
                while True:
                    m = await asyncio.wait_for(ws2.recv(), 10)
                    if isinstance(m, str):
                        j = json.loads(m)
                        if j.get("type") == "error":
                            err = j.get("error", {}).get("code")
                        elif j.get("type") == "solved" and j.get("seq") == 61:
                            return "solved", None
            except websockets.exceptions.ConnectionClosed as e:
                code = e.code
            except asyncio.TimeoutError:
                code = "timeout"
            return err, code
        async def again():
            ws, w, _ = await ws_open(c.lb.port, s)
            await ws.close()
            return w
        try:
            err, code = loop.run_until_complete(stale())
            w = loop.run_until_complete(again())
            report(err == "unavailable" and code == 1001 and w.get("replica") == R and w.get("pose") == pose_on_r,
                   "scaleout_stale_websocket_sent_back",
                   "update on %s's stale copy: error %s, close %s; reconnect: welcome from %s (want %s), pose %s "
                   "(want %s)" % (R2, err, code, w.get("replica"), R, w.get("pose"), pose_on_r))
        except Exception as e:  # noqa: BLE001
            report(False, "scaleout_stale_websocket_sent_back", "%s: %s" % (type(e).__name__, e))

    # Errors nginx makes itself are JSON errors.
    big = b"x" * (MAX_BODY_MB * 1024 * 1024 + 1)
    st, obj, name, up = rt.json("POST", "/v1/models", big, {"Content-Type": "application/json"})
    report(st == 413 and isinstance(obj, dict) and obj.get("error", {}).get("code") == "payload_too_large",
           "scaleout_nginx_413_is_json", "%s %s" % (st, obj))

    loop.close()
    elapsed = time.time() - t_start
    print("# test_scaleout: %.1f s" % elapsed)
    c.close()
    return 0


if __name__ == "__main__":
    rc = main()
    sys.exit(1 if mkd.failures else rc)
