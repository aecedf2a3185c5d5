#!/usr/bin/python3
"""Load and soak (issue 6): 50 WebSocket clients over 10 sessions for 60 s
(MESHIK_SOAK_S overrides; the sanitizer pass uses 20), each streaming
`update` messages with increasing seq at a steady rate (MESHIK_SOAK_HZ per
client, default 5), plus HTTP load from wrk: one wrk on GET endpoints (model, session, mesh as
JSON and float32, healthz), one on PUT handles of two other sessions, two
connections each, paced by their Lua scripts' delay() hook (10 ms between
a connection's requests), the scripts written into a temp dir.

Asserted:
  - no failed request: wrk reports 0 non-2xx answers and 0 socket errors
    (connect, read, write, timeout); no WebSocket closes during the run and
    no `error` message arrives;
  - no lost update: once the clients stop sending, every client receives,
    within 15 s, a `solved` whose seq is its own last seq (PROTOCOL.md:
    seq = the receiving client's latest seq that the pose includes);
  - resident memory flat: VmRSS of the daemon sampled every second; the
    mean of the last window at most 5% above the mean of the first, a
    window being 20 s, or a third of the run when it is shorter than 60 s.
    A warm-up (the same load for 5 s before the clock starts: sessions get
    their factors, threads their arenas, sockets their buffers) is not
    measured: memory that grows once and stays is not a leak. Against an
    AddressSanitizer build (the sanitizer pass) this is not judged, only
    printed (ASan keeps freed memory in its quarantine: +90% in 20 s here,
    +8% with a 16 MiB quarantine); LeakSanitizer checks for leaks at exit
    there, and the plain build's run judges it.
The daemon runs with --data-dir and --fsync always (every accepted update
journaled and fsynced before it is answered, as in production); after the
soak it is killed (-9) and restarted, and every session must come back
byte for byte.
Printed: updates sent, solves, update -> solved latency p50/p99 (from
sending a seq to receiving the `solved` that answers it: queueing,
coalescing, the solve, the journal if any, the broadcast), RSS, wrk figures.

The model is a generated bar of 978 vertices (60 segments x 16), whose drag
solve costs ~4 ms on this machine: 10 sessions x 25 updates/s keep the two
cores busy without saturating them. run_soak() is shared with
tests/bench/bench_soak.py (the same load on the horse, latencies reported).
"""
import asyncio
import json
import math
import os
import re
import shutil
import subprocess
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

N_SESSIONS = 10
CLIENTS_PER_SESSION = 5
WARMUP_S = 5.0
DRAIN_S = 15.0


def pct(v, p):
    v = sorted(v)
    return v[min(len(v) - 1, int(p / 100.0 * len(v)))] if v else float("nan")


class SoakModel:
    """What the load needs of a model: its upload, a complete starting
    handle set and a direction per handle to oscillate along."""

    def __init__(self, name, ref, examples, handles, dirs):
        self.name, self.ref, self.examples = name, ref, examples
        self.handles, self.dirs = handles, dirs  # [(vertex, [x,y,z])], [[dx,dy,dz]]
        self.nv = len(mkd.read_obj_positions(ref)) // 3

    def upload(self, d):
        fields = [("name", None, None, self.name.encode()),
                  ("reference", "reference.obj", "text/plain", open(self.ref, "rb").read())]
        fields += [("example", os.path.basename(e), "text/plain", open(e, "rb").read()) for e in self.examples]
        body, ctype = mkd.multipart(fields)
        st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
        assert st == 201, (st, m)
        return m

    def at(self, idx, phase):
        """Handle idx moved along its direction by sin(phase)."""
        v, p = self.handles[idx]
        s = math.sin(phase)
        return {"vertex": v, "position": [p[k] + s * self.dirs[idx][k] for k in range(3)]}

    def full(self, phase):
        return [self.at(i, phase) for i in range(len(self.handles))]


def bar_model(tmp, segments=60, ring=16):
    b = os.path.join(tmp, "soak-bar")
    mkd.genbar(b, "--segments", str(segments), "--ring", str(ring))
    ex = [os.path.join(b, "poses", p) for p in sorted(os.listdir(os.path.join(b, "poses")))]
    hs = json.load(open(os.path.join(b, "handles.json")))["handles"]
    handles = [(h["vertex"], h["position"]) for h in hs]
    # the tip ring swings by 0.6 (bar length 10), the base ring creeps by 0.02
    dirs = [[0.0, 0.6, 0.15] if p[0] > 1 else [0.0, 0.0, 0.02] for v, p in handles]
    return SoakModel("soak-bar", os.path.join(b, "reference.obj"), ex, handles, dirs)


def horse_model(data):
    horse = os.path.join(data, "horse")
    ref = os.path.join(horse, "reference.obj")
    if not os.path.exists(ref):
        return None
    ex = [os.path.join(horse, "poses", "%02d.obj" % i) for i in range(1, 5)]
    refpos = mkd.read_obj_positions(ref)
    target = mkd.read_obj_positions(os.path.join(horse, "poses", "05.obj"))
    nv = len(refpos) // 3
    hv = [int(i * (nv - 1) / 11) for i in range(12)]  # as tests/bench/bench_daemon.py
    # halfway to pose 05, swinging +-20% of the way
    handles = [(v, [refpos[3 * v + k] + 0.5 * (target[3 * v + k] - refpos[3 * v + k]) for k in range(3)]) for v in hv]
    dirs = [[0.2 * (target[3 * v + k] - refpos[3 * v + k]) for k in range(3)] for v in hv]
    return SoakModel("horse", ref, ex, handles, dirs)


# ------------------------------------------------------------------ wrk
WRK_LUA = r"""
-- written by tests/integration/test_soak.py
local reqs = {
%(reqs)s
}
local i = 0
request = function()
  i = i + 1
  local r = reqs[(i %% #reqs) + 1]
  return wrk.format(r[1], r[2], r[3], r[4])
end
delay = function()
  return %(delay_ms)d
end
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format("WRK_RESULT {\"requests\": %%d, \"duration_us\": %%d, \"connect\": %%d, \"read\": %%d, " ..
    "\"write\": %%d, \"status\": %%d, \"timeout\": %%d, \"p50_us\": %%d, \"p90_us\": %%d, \"p99_us\": %%d, \"max_us\": %%d}\n",
    summary.requests, summary.duration, e.connect, e.read, e.write, e.status, e.timeout,
    latency:percentile(50), latency:percentile(90), latency:percentile(99), latency.max))
end
"""


def lua_str(s):
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def write_wrk_scripts(tmp, model, mid, get_sessions, put_sessions, delay_ms):
    """Two scripts: "get" (session state, mesh as float32 and JSON, model,
    healthz) and "put" (PUT handles on put_sessions, six handle sets each,
    float32 answers). Returns {kind: path}."""
    reqs = {"get": [], "put": []}

    def add(kind, method, path, headers, body=None):
        h = "{" + ", ".join("[%s] = %s" % (lua_str(k), lua_str(v)) for k, v in headers.items()) + "}"
        reqs[kind].append("  {%s, %s, %s, %s}," % (lua_str(method), lua_str(path), h, lua_str(body) if body else "nil"))
    for s in get_sessions:
        auth = {"Authorization": "Bearer " + s["token"]}
        add("get", "GET", "/v1/sessions/" + s["id"], auth)
        add("get", "GET", "/v1/sessions/%s/mesh" % s["id"], dict(auth, Accept="application/octet-stream"))
    add("get", "GET", "/v1/models/" + mid, {})
    add("get", "GET", "/healthz", {})
    add("get", "GET", "/v1/sessions/%s/mesh" % get_sessions[0]["id"],
        {"Authorization": "Bearer " + get_sessions[0]["token"], "Accept": "application/json"})
    for j, s in enumerate(put_sessions):
        for k in range(6):
            body = json.dumps({"seq": k + 1, "handles": model.full(0.7 * k + j)})
            add("put", "PUT", "/v1/sessions/%s/handles" % s["id"],
                {"Authorization": "Bearer " + s["token"], "Content-Type": "application/json",
                 "Accept": "application/octet-stream"}, body)
    out = {}
    for kind in reqs:
        out[kind] = os.path.join(tmp, "soak_%s.lua" % kind)
        with open(out[kind], "w") as f:
            f.write(WRK_LUA % {"reqs": "\n".join(reqs[kind]), "delay_ms": delay_ms})
    return out


def parse_wrk(out):
    m = re.search(r"^WRK_RESULT (\{.*\})$", out, re.M)
    return json.loads(m.group(1)) if m else None


# ------------------------------------------------------------------ WebSocket clients
class Client:
    def __init__(self, idx, session, model, group, hz):
        self.idx, self.s, self.model, self.group, self.hz = idx, session, model, group, hz
        self.seq = 0
        self.answered = 0
        self.sent_at = {}
        self.lat = []
        self.solves = 0
        self.frames = 0
        self.errors = []
        self.closed = None
        self.sending = True
        self.done = asyncio.Event()
        self.ws = None
        self.measure_from = float("inf")

    async def connect(self, port):
        url = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s&name=c%d" % (port, self.s["id"], self.s["token"], self.idx)
        self.ws = await websockets.connect(url, ping_interval=None, max_size=2 ** 26, open_timeout=20)
        w = json.loads(await asyncio.wait_for(self.ws.recv(), 20))
        await asyncio.wait_for(self.ws.recv(), 20)
        return w

    async def send_loop(self, t0, t_end):
        period = 1.0 / self.hz
        n = 0
        offset = (self.idx * 0.618) % 1.0 * period  # spread the clients over the period
        while True:
            at = t0 + offset + n * period
            if at >= t_end:
                break
            delay = at - time.time()
            if delay > 0:
                await asyncio.sleep(delay)
            n += 1
            self.seq += 1
            phase = 0.35 * n + self.idx
            msg = {"type": "update", "seq": self.seq, "set": [self.model.at(g, phase) for g in self.group]}
            self.sent_at[self.seq] = time.time()
            await self.ws.send(json.dumps(msg))
        self.sending = False
        if self.answered >= self.seq:
            self.done.set()

    async def recv_loop(self):
        try:
            while True:
                m = await self.ws.recv()
                now = time.time()
                if isinstance(m, bytes):
                    self.frames += 1
                    continue
                j = json.loads(m)
                if j["type"] == "solved":
                    self.solves += 1
                    q = j.get("seq", 0)
                    if q > self.answered:
                        if self.sent_at.get(q, 0) >= self.measure_from:
                            self.lat.append((now - self.sent_at[q]) * 1000.0)
                        for k in range(self.answered + 1, q + 1):
                            self.sent_at.pop(k, None)
                        self.answered = q
                    if not self.sending and self.answered >= self.seq:
                        self.done.set()
                elif j["type"] == "error":
                    self.errors.append(j)
        except websockets.exceptions.ConnectionClosed as e:
            self.closed = e.code
            self.done.set()


def rss_kb(pid):
    try:
        with open("/proc/%d/status" % pid) as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def run_soak(d, model, duration_s, hz=5.0, warmup_s=WARMUP_S, use_wrk=True, wrk_delay_ms=10, wrk_conns=2):
    """Runs the load against daemon d; returns a dict of figures (see the
    module docstring). The caller asserts."""
    tmp = tempfile.mkdtemp(prefix="meshikd-soak-")
    m = model.upload(d)
    mid = m["id"]
    sess = []
    for i in range(N_SESSIONS + 2):
        st, s = d.json("POST", "/v1/sessions", {"model": mid})
        assert st == 201, (st, s)
        st, r = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": model.full(0.0)},
                       {"Authorization": "Bearer " + s["token"]})
        assert st == 200, (st, r)
        sess.append(s)
    ws_sessions, put_sessions = sess[:N_SESSIONS], sess[N_SESSIONS:]
    res_sessions = sess
    nh = len(model.handles)
    clients = []
    for i in range(N_SESSIONS * CLIENTS_PER_SESSION):
        g = i % CLIENTS_PER_SESSION
        clients.append(Client(i, ws_sessions[i // CLIENTS_PER_SESSION], model,
                              list(range(g, nh, CLIENTS_PER_SESSION)), hz))
    res = {"session_list": res_sessions, "vertices": model.nv, "model": model.name, "duration_s": duration_s, "warmup_s": warmup_s, "hz": hz,
           "clients": len(clients), "sessions": N_SESSIONS}
    wrk = shutil.which("wrk") if use_wrk else None
    res["wrk"] = bool(wrk)
    wrk_procs = {}
    if wrk:
        scripts = write_wrk_scripts(tmp, model, mid, ws_sessions[:4], put_sessions, wrk_delay_ms)
        wrk_s = int(math.ceil(warmup_s + duration_s))
        for kind, script in scripts.items():
            wrk_procs[kind] = subprocess.Popen(
                [wrk, "-t1", "-c%d" % wrk_conns, "-d%ds" % wrk_s, "--timeout", "5s", "-s", script,
                 "http://127.0.0.1:%d" % d.port], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    samples = []
    stop_sampling = threading.Event()
    m0 = d.metrics()

    async def main():
        welcomes = await asyncio.gather(*(c.connect(d.port) for c in clients))
        res["welcomed"] = sum(1 for w in welcomes if w.get("type") == "welcome")
        recvs = [asyncio.ensure_future(c.recv_loop()) for c in clients]
        t0 = time.time()
        t_measure = t0 + warmup_s
        t_end = t_measure + duration_s
        for c in clients:
            c.measure_from = t_measure

        def sampler():
            while time.time() < t_measure:
                time.sleep(0.05)
            while not stop_sampling.is_set() and time.time() <= t_end + 0.01:
                samples.append((time.time() - t_measure, rss_kb(d.proc.pid)))
                time.sleep(max(0.0, 1.0 - (time.time() - t_measure) % 1.0))
        th = threading.Thread(target=sampler, daemon=True)
        th.start()
        await asyncio.gather(*(c.send_loop(t0, t_end) for c in clients))
        res["clients_gauge_at_end"] = d.metrics().get("meshikd_websocket_clients")
        t_stop = time.time()
        await asyncio.wait([asyncio.ensure_future(c.done.wait()) for c in clients], timeout=DRAIN_S)
        res["drain_s"] = time.time() - t_stop
        stop_sampling.set()
        th.join(5)
        for c in clients:
            try:
                await asyncio.wait_for(c.ws.close(), 5)
            except Exception:  # noqa: BLE001
                pass
        for r in recvs:
            r.cancel()
        await asyncio.gather(*recvs, return_exceptions=True)

    try:
        asyncio.run(main())
    finally:
        stop_sampling.set()
        if not d.alive() or sys.exc_info()[0]:
            for p in wrk_procs.values():
                p.kill()
    m1 = d.metrics()
    res["updates_sent"] = sum(c.seq for c in clients)
    res["updates_answered_last"] = sum(1 for c in clients if c.answered == c.seq and c.seq > 0)
    res["lost"] = [(c.idx, c.seq, c.answered) for c in clients if c.answered != c.seq]
    res["closed_early"] = [(c.idx, c.closed) for c in clients if c.closed not in (None, 1000)]
    res["ws_errors"] = [e for c in clients for e in c.errors][:5]
    res["ws_error_count"] = sum(len(c.errors) for c in clients)
    lat = [x for c in clients for x in c.lat]
    res["latency_n"] = len(lat)
    res["latency_p50_ms"], res["latency_p90_ms"], res["latency_p99_ms"] = pct(lat, 50), pct(lat, 90), pct(lat, 99)
    res["latency_max_ms"] = max(lat) if lat else float("nan")
    res["solved_messages"] = sum(c.solves for c in clients)

    def delta(k):
        return m1.get(k, 0) - m0.get(k, 0)
    res["solves"] = delta("meshikd_solve_duration_seconds_count")
    res["solve_errors"] = delta("meshikd_solve_errors_total")
    res["coalesced"] = delta("meshikd_websocket_updates_coalesced_total")
    res["solve_mean_ms"] = (delta("meshikd_solve_duration_seconds_sum") / res["solves"] * 1000) if res["solves"] else float("nan")
    rss = [(t, r) for t, r in samples if r]
    res["rss_samples"] = len(rss)
    res["rss_kb_series"] = [r for t, r in rss]
    win = min(20.0, duration_s / 3.0)
    first = [r for t, r in rss if t < win]
    last = [r for t, r in rss if t >= duration_s - win]
    res["rss_window_s"] = win
    res["rss_first_kb"] = sum(first) / len(first) if first else float("nan")
    res["rss_last_kb"] = sum(last) / len(last) if last else float("nan")
    res["rss_growth"] = res["rss_last_kb"] / res["rss_first_kb"] - 1 if first and last else float("nan")
    res["rss_max_kb"] = max(r for t, r in rss) if rss else float("nan")
    res["wrk_result"], res["wrk_raw"], res["wrk_rc"] = {}, {}, {}
    for kind, p in wrk_procs.items():
        try:
            out, _ = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        out = out.decode(errors="replace")
        res["wrk_raw"][kind] = out
        res["wrk_result"][kind] = parse_wrk(out)
        res["wrk_rc"][kind] = p.returncode
    return res


def print_figures(r, log=print):
    log("# soak: %d clients over %d sessions, %.0f s measured after a %.0f s warm-up, %.1f updates/s per client; %s (%d vertices)"
        % (r["clients"], r["sessions"], r["duration_s"], r["warmup_s"], r["hz"], r["model"], r["vertices"]))
    log("# soak: %d updates sent, %d solves (mean %.2f ms), %d updates coalesced, %d solved messages received; drain %.2f s"
        % (r["updates_sent"], r["solves"], r["solve_mean_ms"], r["coalesced"], r["solved_messages"], r["drain_s"]))
    log("# soak: update -> solved latency p50 %.1f ms, p90 %.1f ms, p99 %.1f ms, max %.1f ms (%d answered seqs)"
        % (r["latency_p50_ms"], r["latency_p90_ms"], r["latency_p99_ms"], r["latency_max_ms"], r["latency_n"]))
    log("# soak: RSS first %.0f s %.1f MiB, last %.0f s %.1f MiB, growth %+.2f%%, max %.1f MiB (%d samples)"
        % (r["rss_window_s"], r["rss_first_kb"] / 1024, r["rss_window_s"], r["rss_last_kb"] / 1024,
           100 * r["rss_growth"], r["rss_max_kb"] / 1024, r["rss_samples"]))
    for kind, w in sorted((r.get("wrk_result") or {}).items()):
        if w:
            log("# soak: wrk %s: %d requests (%.0f/s), latency p50 %.2f ms, p90 %.2f ms, p99 %.2f ms, max %.2f ms; "
                "errors connect %d read %d write %d timeout %d, non-2xx %d"
                % (kind.upper(), w["requests"], w["requests"] / (w["duration_us"] / 1e6), w["p50_us"] / 1e3,
                   w["p90_us"] / 1e3, w["p99_us"] / 1e3, w["max_us"] / 1e3, w["connect"], w["read"], w["write"],
                   w["timeout"], w["status"]))


def asan_build(path):
    with open(path, "rb") as f:
        return b"__asan_init" in f.read()


def main():
    duration = float(os.environ.get("MESHIK_SOAK_S", "60"))
    hz = float(os.environ.get("MESHIK_SOAK_HZ", "5"))
    tmp = tempfile.mkdtemp(prefix="meshikd-soak-")
    model = bar_model(tmp)
    if not shutil.which("wrk"):
        mkd.skip("soak_wrk_http_load", "wrk is not installed (Debian package wrk; `make deps` installs it): "
                 "the WebSocket part runs without the HTTP load")
    d = mkd.start("--threads", "2", "--quiet", "--max-connections", "512",
                  "--data-dir", os.path.join(tmp, "data"), "--fsync", "always")
    t0 = time.time()
    r = run_soak(d, model, duration, hz)
    print_figures(r)
    report(r["welcomed"] == r["clients"] and r["clients_gauge_at_end"] == r["clients"], "soak_all_clients_connected",
           "%d welcomed, gauge %s" % (r["welcomed"], r["clients_gauge_at_end"]))
    report(not r["closed_early"] and r["ws_error_count"] == 0, "soak_websockets_stay_open",
           "closed %s, %d error messages %s" % (r["closed_early"][:5], r["ws_error_count"], r["ws_errors"][:2]))
    report(not r["lost"] and r["updates_sent"] >= 0.9 * r["clients"] * r["hz"] * (r["duration_s"] + r["warmup_s"]),
           "soak_no_lost_update", "%d clients without their last seq answered within %.0f s: %s; %d updates sent"
           % (len(r["lost"]), DRAIN_S, r["lost"][:5], r["updates_sent"]))
    report(r["solve_errors"] == 0, "soak_no_solve_error", "%s solve errors" % r["solve_errors"])
    if asan_build(mkd.MESHIKD):
        # not a check here (nor a skip): the plain build's run is the one that measures it
        print("# soak_memory_flat not judged on an AddressSanitizer build (its quarantine and allocator keep "
              "freed memory, RSS %+.2f%% here); LeakSanitizer checks for leaks at exit" % (100 * r["rss_growth"]),
              flush=True)
    else:
        report(r["rss_samples"] >= duration - 2 and r["rss_growth"] <= 0.05, "soak_memory_flat",
               "growth %+.2f%% over %d samples" % (100 * r["rss_growth"], r["rss_samples"]))
    if r["wrk"]:
        for kind in ("get", "put"):
            w = r["wrk_result"].get(kind)
            report(w is not None and r["wrk_rc"][kind] == 0 and w["requests"] > 0 and w["connect"] == 0
                   and w["read"] == 0 and w["write"] == 0 and w["timeout"] == 0 and w["status"] == 0,
                   "soak_wrk_%s_no_failed_request" % kind,
                   "wrk rc %s: %s" % (r["wrk_rc"].get(kind), w if w else r["wrk_raw"].get(kind, "")[-400:]))
    report(d.healthy(), "soak_daemon_healthy_after", "")
    # what the soak left in the store comes back after kill -9, byte for
    # byte (the journals were compacted many times on the way)
    data = os.path.join(tmp, "data")
    print("# soak: data dir %.1f MiB after %d journaled solves" % (
        sum(os.path.getsize(os.path.join(dp, f)) for dp, _, fs in os.walk(data) for f in fs) / 2 ** 20, r["solves"]))

    def state(d, s):
        h = {"Authorization": "Bearer " + s["token"]}
        st, _, body = d.request("GET", "/v1/sessions/" + s["id"], headers=h)
        info = json.loads(body) if st == 200 else {}
        info.pop("clients", None)
        st2, _, f32 = d.request("GET", "/v1/sessions/%s/mesh" % s["id"], headers=dict(h, Accept="application/octet-stream"))
        return st, info, st2, f32
    before = [state(d, s) for s in r["session_list"]]
    d.kill9()
    d = d.restart()
    after = [state(d, s) for s in r["session_list"]]
    bad = [i for i, (a, b) in enumerate(zip(before, after)) if a != b or a[0] != 200 or a[2] != 200]
    report(not bad, "soak_store_restores_every_session",
           "%d of %d sessions differ after kill -9 and restart: %s" % (len(bad), len(before),
                                                                     [(before[i][1].get("pose"), after[i][1].get("pose")) for i in bad[:4]]))
    rc = d.stop()
    report(rc == 0, "soak_daemon_clean_exit", "exit status %s" % rc)
    print("# test_soak took %.1f s" % (time.time() - t0))


if __name__ == "__main__":
    mkd.run_main("test_soak", main, needs_websockets=True)
