#!/usr/bin/python3
"""meshikd security: the API key, TLS (HTTPS and WSS with a self-signed
certificate made here), CORS (allowed and refused origins, preflight, the
WebSocket Origin check), per-client rate limits (429 + Retry-After, then
recovery), X-Meshik-Replica on every kind of answer, every configured limit
of the daemon (each hit once, expecting its documented error), and the
session roles (missing, wrong, viewer, editor and owner tokens on every
session endpoint and on the WebSocket).

Every daemon runs on an ephemeral loopback port (daemon_util/mkd.py) and is
stopped at exit, even on failure. No check passes or fails on the wall
clock alone: the idle timeouts (2 s each) are checked as "not before",
with windows of 5x their setting; the rate limit's counts are bounded by
the time the requests took.
"""
import asyncio
import base64
import http.client
import json
import os
import shutil
import socket
import ssl
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report, skip  # noqa: E402

try:
    import websockets
    import websockets.exceptions
except ImportError:  # pragma: no cover
    websockets = None


def err_ok(st, obj, want_status, want_code):
    return (st == want_status and isinstance(obj, dict) and isinstance(obj.get("error"), dict)
            and obj["error"].get("code") == want_code and isinstance(obj["error"].get("message"), str)
            and obj["error"]["message"] != "")


def check_err(name, st, obj, want_status, want_code, extra=True, why=""):
    return report(err_ok(st, obj, want_status, want_code) and extra, name,
                  "got %s %s, want %s %s %s" % (st, json.dumps(obj)[:300], want_status, want_code, why))


def parse(data):
    try:
        return json.loads(data) if data else None
    except ValueError:
        return None


def bar_fields(bar_dir, name="bar", examples=None):
    fields = [("name", None, None, name.encode()),
              ("reference", "reference.obj", "text/plain",
               open(os.path.join(bar_dir, "reference.obj"), "rb").read())]
    poses = sorted(os.listdir(os.path.join(bar_dir, "poses")))
    if examples is not None:
        poses = [poses[i % len(poses)] for i in range(examples)]
    for p in poses:
        fields.append(("example", p, "text/plain", open(os.path.join(bar_dir, "poses", p), "rb").read()))
    return fields


def upload(d, bar_dir, headers=None, name="bar", examples=None):
    body, ctype = mkd.multipart(bar_fields(bar_dir, name, examples))
    h = {"Content-Type": ctype}
    h.update(headers or {})
    st, hd, data = d.request("POST", "/v1/models", body, h)
    return st, hd, parse(data)


def stop(d, name):
    """Stops a daemon and checks it ended cleanly: exit status 0 (SIGTERM is
    a graceful stop) and no sanitizer report in its log (make san builds)."""
    t0 = time.time()
    rc = d.stop()
    log = d.log()
    bad = [l for l in log.splitlines() if "Sanitizer" in l or "runtime error" in l]
    report(rc == 0 and not bad, name + "_clean_exit", "exit %s after %.1fs; %s" % (rc, time.time() - t0, bad[:3]))


def run_daemon(args, timeout=10):
    """Runs meshikd expecting it to refuse to start: (exit code, output)."""
    tmp = tempfile.mkdtemp(prefix="meshikd-sec-")
    try:
        p = subprocess.run([mkd.MESHIKD, "--port", "0", "--port-file", os.path.join(tmp, "port")] + args,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=timeout)
        return p.returncode, p.stdout.decode(errors="replace")
    except subprocess.TimeoutExpired:
        return None, "still running after %ss" % timeout
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------- raw WebSocket handshakes
def ws_handshake(port, path, headers=None, tls_ctx=None, timeout=10):
    """Sends a WebSocket upgrade request; returns (status, headers lowercased,
    body bytes or leftover bytes after a 101, the socket). The caller closes it."""
    sk = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    if tls_ctx:
        sk = tls_ctx.wrap_socket(sk, server_hostname="127.0.0.1")
    key = base64.b64encode(os.urandom(16)).decode()
    h = {"Host": "127.0.0.1:%d" % port, "Upgrade": "websocket", "Connection": "Upgrade",
         "Sec-WebSocket-Key": key, "Sec-WebSocket-Version": "13"}
    h.update(headers or {})
    req = "GET %s HTTP/1.1\r\n" % path + "".join("%s: %s\r\n" % kv for kv in h.items() if kv[1] is not None)
    sk.sendall((req + "\r\n").encode())
    data = b""
    while b"\r\n\r\n" not in data:
        c = sk.recv(4096)
        if not c:
            break
        data += c
    head, _, rest = data.partition(b"\r\n\r\n")
    lines = head.decode(errors="replace").split("\r\n")
    try:
        status = int(lines[0].split(" ")[1])
    except (IndexError, ValueError):
        return None, {}, b"", sk
    hd = {}
    for line in lines[1:]:
        k, _, v = line.partition(":")
        hd[k.strip().lower()] = v.strip()
    if status != 101:
        n = int(hd.get("content-length", "0"))
        while len(rest) < n:
            c = sk.recv(65536)
            if not c:
                break
            rest += c
    return status, hd, rest, sk


def ws_status(port, path, headers=None, tls_ctx=None):
    st, hd, body, sk = ws_handshake(port, path, headers, tls_ctx)
    sk.close()
    return st, hd, parse(body) if st != 101 else None


def read_server_frames(sk, buf, seconds):
    """Reads unmasked server frames for up to `seconds` (or until EOF).
    Returns [(t, opcode, payload)] with t seconds since the call, and
    whether the server closed the TCP connection."""
    t0 = time.time()
    out = []
    eof = False
    while time.time() - t0 < seconds:
        while len(buf) >= 2:
            n = buf[1] & 0x7F
            off = 2
            if n == 126:
                if len(buf) < 4:
                    break
                n, off = int.from_bytes(buf[2:4], "big"), 4
            elif n == 127:
                if len(buf) < 10:
                    break
                n, off = int.from_bytes(buf[2:10], "big"), 10
            if len(buf) < off + n:
                break
            out.append((time.time() - t0, buf[0] & 0x0F, buf[off:off + n]))
            buf = buf[off + n:]
        sk.settimeout(max(0.05, seconds - (time.time() - t0)))
        try:
            c = sk.recv(65536)
        except socket.timeout:
            break
        except OSError:
            eof = True
            break
        if not c:
            eof = True
            break
        buf += c
    return out, eof


async def recv_until(ws, pred, timeout=10):
    deadline = time.time() + timeout
    while True:
        m = await asyncio.wait_for(ws.recv(), max(0.05, deadline - time.time()))
        if isinstance(m, str):
            j = json.loads(m)
            if pred(j):
                return j


def ws_err_code(msg):
    """The code of a WebSocket `error` message ({"type":"error","seq":n,"error":{"code":...}})."""
    e = msg.get("error") if isinstance(msg, dict) else None
    return e.get("code") if isinstance(e, dict) else None


def handles_for(nv, tip_dx=1.0):
    """Two handles on the bar: vertex 0 fixed, the last vertex moved."""
    return [{"vertex": 0, "position": [0.0, 0.0, 0.0]}, {"vertex": nv - 1, "position": [tip_dx, 0.5, 0.0]}]


# ============================================================================ API key
def test_api_key(tmp, bar):
    keyf = os.path.join(tmp, "api.key")
    with open(keyf, "w") as f:
        f.write("s3cret-Key_42\n")  # the trailing newline is not part of the key
    d = mkd.start("--api-key-file", keyf, "--quiet")
    st, hd, obj = upload(d, bar)
    check_err("apikey_missing_401", st, obj, 401, "unauthorized",
              "X-Meshik-Api-Key" in (obj or {}).get("error", {}).get("message", "")
              and "Authorization: Bearer" in obj["error"]["message"], "message names both headers")
    report(hd.get("www-authenticate", "").startswith("Bearer"), "apikey_www_authenticate", str(hd))
    st, hd, obj = upload(d, bar, {"Authorization": "Bearer wrong"})
    check_err("apikey_wrong_bearer_401", st, obj, 401, "unauthorized")
    st, hd, obj = upload(d, bar, {"X-Meshik-Api-Key": "s3cret-Key_4"})
    check_err("apikey_wrong_header_401", st, obj, 401, "unauthorized", why="(a prefix of the key)")
    st, hd, obj = upload(d, bar, {"X-Meshik-Api-Key": "s3cret-Key_42\n".strip() + "x"})
    check_err("apikey_longer_401", st, obj, 401, "unauthorized", why="(the key plus a byte)")
    st, hd, obj = upload(d, bar, {"Authorization": "Bearer s3cret-Key_42"})
    report(st == 201 and obj and obj.get("id"), "apikey_right_bearer_201", "%s %s" % (st, obj))
    mid1 = (obj or {}).get("id")
    st, hd, obj = upload(d, bar, {"X-Meshik-Api-Key": "s3cret-Key_42"})
    report(st == 201 and obj and obj.get("id"), "apikey_right_header_201", "%s %s" % (st, obj))
    mid2 = (obj or {}).get("id")
    st, lst = d.json("GET", "/v1/models")
    report(st == 200 and {mid1, mid2} <= {m["id"] for m in lst["models"]}, "apikey_reads_open",
           "%s %s" % (st, lst))
    st, obj = d.json("POST", "/v1/sessions", {"model": mid1})
    report(st == 201, "apikey_sessions_open", "%s %s" % (st, obj))
    st, hd, data = d.request("DELETE", "/v1/models/" + str(mid2))
    check_err("apikey_delete_missing_401", st, parse(data), 401, "unauthorized")
    st, hd, data = d.request("DELETE", "/v1/models/" + str(mid2), headers={"X-Meshik-Api-Key": "nope"})
    check_err("apikey_delete_wrong_401", st, parse(data), 401, "unauthorized")
    st, hd, data = d.request("DELETE", "/v1/models/" + str(mid2), headers={"Authorization": "Bearer s3cret-Key_42"})
    report(st == 204, "apikey_delete_right_204", "%s %s" % (st, data[:200]))

    # A refused upload is answered on its headers: the client that waits
    # (Expect: 100-continue style) never sends its 50 MB.
    # The 401 arriving before any body byte was sent shows it; the socket
    # timeout is only a hang guard, under the daemon's 60 s HTTP timeout.
    sk = socket.create_connection(("127.0.0.1", d.port), timeout=30)
    t0 = time.time()
    sk.sendall(b"POST /v1/models HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
               b"Content-Length: 50000000\r\n\r\n")
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            c = sk.recv(4096)
            if not c:
                break
            data += c
    except socket.timeout:
        pass
    sk.close()
    report(data.startswith(b"HTTP/1.1 401"), "apikey_refused_before_body",
           "%r after %.2fs" % (data[:40], time.time() - t0))
    stop(d, "apikey_daemon1")

    # Start-up refusals: empty key, unreadable key file.
    empty = os.path.join(tmp, "empty.key")
    with open(empty, "w") as f:
        f.write("\n")
    rc, out = run_daemon(["--api-key-file", empty])
    report(rc not in (0, None) and "empty" in out, "apikey_empty_refuses_start", "%s %s" % (rc, out[-300:]))
    rc, out = run_daemon(["--api-key-file", os.path.join(tmp, "no-such.key")])
    report(rc not in (0, None) and "cannot read" in out, "apikey_unreadable_refuses_start",
           "%s %s" % (rc, out[-300:]))


# ============================================================================ TLS
def make_cert(tmp):
    crt, key = os.path.join(tmp, "tls.crt"), os.path.join(tmp, "tls.key")
    p = subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
                        "-nodes", "-keyout", key, "-out", crt, "-days", "2", "-subj", "/CN=localhost",
                        "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"],
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=30)
    if p.returncode != 0:
        raise RuntimeError(p.stdout.decode(errors="replace"))
    return crt, key


def median_ms(fn, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)


def test_tls(tmp, bar, nv):
    if not shutil.which("openssl"):
        skip("tls", "openssl is not installed (Debian package openssl)")
        return
    crt, key = make_cert(tmp)
    ctx = ssl.create_default_context(cafile=crt)
    wss_rtt = [None, None]  # WSS median, the coroutine (rerun on plain ws below)
    d = mkd.start("--tls-cert", crt, "--tls-key", key, "--quiet")
    d.conn = lambda timeout=30: http.client.HTTPSConnection("127.0.0.1", d.port, timeout=timeout, context=ctx)
    st, obj = d.json("GET", "/healthz")
    report(st == 200 and obj == {"status": "ok"}, "tls_https_healthz", "%s %s" % (st, obj))
    st, hd, m = upload(d, bar)
    report(st == 201 and m and m.get("vertices") == nv, "tls_https_upload", "%s %s" % (st, m))
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    report(st == 201, "tls_https_session", "%s %s" % (st, s))
    st, res = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": 1, "handles": handles_for(nv)},
                     {"Authorization": "Bearer " + s["token"]})
    report(st == 200 and len(res.get("positions", [])) == 3 * nv and res["seq"] == 1, "tls_https_solve",
           "%s %s" % (st, str(res)[:200]))
    # Plain HTTP to the TLS port gets no HTTP answer.
    plain = None
    try:
        c = http.client.HTTPConnection("127.0.0.1", d.port, timeout=5)
        c.request("GET", "/healthz")
        plain = c.getresponse().status
    except (OSError, http.client.HTTPException):
        plain = None
    report(plain != 200, "tls_plain_http_refused", "got %s" % plain)
    # A client that does not trust the certificate fails the handshake.
    bad = None
    try:
        c = http.client.HTTPSConnection("127.0.0.1", d.port, timeout=5, context=ssl.create_default_context())
        c.request("GET", "/healthz")
        bad = c.getresponse().status
    except ssl.SSLError:
        bad = "ssl-error"
    except OSError as e:
        bad = "oserror %s" % e
    report(bad == "ssl-error", "tls_untrusted_cert_rejected_by_client", str(bad))

    # WSS: welcome, an update, its solved pose and frame.
    if websockets is None:
        skip("tls_wss", "python3-websockets is not installed")
    else:
        async def wss(port=d.port, sess=s, tls=True):
            uri = "%s://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % ("wss" if tls else "ws", port, sess["id"],
                                                                  sess["token"])
            async with websockets.connect(uri, ssl=ctx if tls else None, open_timeout=5, max_size=None) as ws:
                w = await recv_until(ws, lambda j: j.get("type") == "welcome")
                await ws.send(json.dumps({"type": "update", "seq": 7, "set": handles_for(nv, 2.0)}))
                j = await recv_until(ws, lambda j: j.get("type") == "solved")
                frame = await asyncio.wait_for(ws.recv(), 10)
                # round trip of update -> solved over WSS
                ts = []
                for i in range(20):
                    t0 = time.perf_counter()
                    await ws.send(json.dumps({"type": "update", "seq": 100 + i,
                                              "set": handles_for(nv, 2.0 + 0.01 * i)}))
                    await recv_until(ws, lambda j, i=i: j.get("type") == "solved" and
                                     any(a.get("seq") == 100 + i for a in j.get("answers", [])))
                    await asyncio.wait_for(ws.recv(), 10)
                    ts.append((time.perf_counter() - t0) * 1e3)
                return w, j, frame, statistics.median(ts)
        wss_rtt[1] = wss
        try:
            w, j, frame, rtt = asyncio.run(asyncio.wait_for(wss(), 30))
            report(w.get("session") == s["id"] and any(a.get("seq") == 7 for a in j.get("answers", []))
                   and isinstance(frame, bytes) and len(frame) >= 12 * nv,
                   "tls_wss_round_trip", "%s %s %s" % (w, j, type(frame)))
            wss_rtt[0] = rtt
        except Exception as e:  # noqa: BLE001
            report(False, "tls_wss_round_trip", repr(e))
    # The Origin check applies under TLS too.
    st, hd, obj = ws_status(d.port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]),
                            {"Origin": "https://evil.example"}, tls_ctx=ctx)
    check_err("tls_wss_cross_origin_403", st, obj, 403, "forbidden")

    # A TLS WebSocket (its own thread) open at shutdown: closed with 1001,
    # the daemon still stops cleanly.
    st, hd, rest, open_ws = ws_handshake(d.port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]),
                                         tls_ctx=ctx)
    report(st == 101, "tls_wss_raw_handshake", str(st))

    # Cost of TLS per new connection: handshake + one GET /healthz.
    def one(conn_fn):
        c = conn_fn()
        c.request("GET", "/healthz")
        c.getresponse().read()
        c.close()
    t_tls = median_ms(lambda: one(lambda: http.client.HTTPSConnection("127.0.0.1", d.port, timeout=5,
                                                                       context=ctx)), 30)
    stop(d, "tls_daemon1_with_wss_open")
    frames, eof = read_server_frames(open_ws, rest, 3)
    closes = [int.from_bytes(p[:2], "big") for t, op, p in frames if op == 0x8]
    report(1001 in closes, "tls_wss_closed_1001_on_shutdown", "frames %s eof %s" % ([(op, len(p)) for t, op, p in frames], eof))
    open_ws.close()
    p = mkd.start("--quiet")
    t_plain = median_ms(lambda: one(lambda: http.client.HTTPConnection("127.0.0.1", p.port, timeout=5)), 30)
    if wss_rtt[0] is not None:
        # The same update loop on plain ws, for comparison.
        st, hd, pm = upload(p, bar)
        st, ps = p.json("POST", "/v1/sessions", {"model": pm["id"]})
        try:
            ws_rtt = asyncio.run(asyncio.wait_for(wss_rtt[1](p.port, ps, False), 30))[3]
        except Exception as e:  # noqa: BLE001
            ws_rtt = float("nan")
            print("# plain ws comparison failed: %r" % e)
        print("# update -> solved + frame round trip (%d vertices, median of 20): wss %.2f ms, ws %.2f ms"
              % (nv, wss_rtt[0], ws_rtt))
    stop(p, "tls_daemon2")
    print("# new connection + GET /healthz: TLS (TLS 1.3, P-256) median %.2f ms, plain %.2f ms" % (t_tls, t_plain))

    # Start-up refusals.
    rc, out = run_daemon(["--tls-cert", crt])
    report(rc not in (0, None) and "--tls-key" in out, "tls_cert_without_key_refuses", "%s %s" % (rc, out[-300:]))
    junk = os.path.join(tmp, "junk.pem")
    with open(junk, "w") as f:
        f.write("not a certificate\n")
    rc, out = run_daemon(["--tls-cert", junk, "--tls-key", key])
    report(rc not in (0, None) and "PEM certificate" in out, "tls_bad_cert_refuses", "%s %s" % (rc, out[-300:]))
    other = os.path.join(tmp, "other")
    os.makedirs(other, exist_ok=True)
    _, other_key = make_cert(other)
    rc, out = run_daemon(["--tls-cert", crt, "--tls-key", other_key])
    report(rc not in (0, None) and "cannot start HTTPS" in out, "tls_mismatched_key_refuses",
           "%s %s" % (rc, out[-300:]))


# ============================================================================ CORS
def test_cors(tmp, bar, nv):
    allowed = "http://app.example:3000"
    d = mkd.start("--cors-origin", allowed, "--cors-origin", "https://b.example", "--quiet")  # repeatable
    st, hd, _ = d.request("GET", "/healthz", headers={"Origin": allowed})
    report(st == 200 and hd.get("access-control-allow-origin") == allowed and "Origin" in hd.get("vary", "")
           and "X-Meshik-Replica" in hd.get("access-control-expose-headers", ""), "cors_allowed_origin",
           str(hd))
    st, hd, _ = d.request("GET", "/v1/models", headers={"Origin": "HTTP://APP.EXAMPLE:3000"})
    report(hd.get("access-control-allow-origin") is not None, "cors_origin_case_insensitive", str(hd))
    for o in ("http://evil.example", "http://app.example:3001", "http://app.example:3000.evil.example", "null"):
        st, hd, _ = d.request("GET", "/v1/models", headers={"Origin": o})
        report(st == 200 and not any(k.startswith("access-control-") for k in hd),
               "cors_disallowed_origin_no_headers[%s]" % o, str(hd))
    st, hd, data = d.request("OPTIONS", "/v1/models", headers={
        "Origin": allowed, "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "content-type, x-meshik-api-key"})
    meth = hd.get("access-control-allow-methods", "")
    ahd = hd.get("access-control-allow-headers", "").lower()
    report(st == 204 and hd.get("access-control-allow-origin") == allowed
           and all(m in meth for m in ("GET", "POST", "PUT", "DELETE", "OPTIONS"))
           and all(x in ahd for x in ("authorization", "content-type", "x-meshik-api-key"))
           and hd.get("access-control-max-age") == "600", "cors_preflight_allowed", "%s %s" % (st, hd))
    # Preflight of a session path needs no token.
    st, hd, data = d.request("OPTIONS", "/v1/sessions/s0123456789abcdef/handles", headers={
        "Origin": "https://b.example", "Access-Control-Request-Method": "PUT"})
    report(st == 204 and hd.get("access-control-allow-origin") == "https://b.example", "cors_preflight_no_token",
           "%s %s" % (st, hd))
    st, hd, data = d.request("OPTIONS", "/v1/models", headers={
        "Origin": "http://evil.example", "Access-Control-Request-Method": "POST"})
    report(not any(k.startswith("access-control-") for k in hd), "cors_preflight_disallowed_no_headers",
           "%s %s" % (st, hd))
    # Error answers carry the CORS headers too (the page can read the error).
    st, hd, data = d.request("GET", "/v1/models/m_nope", headers={"Origin": allowed})
    report(st == 404 and hd.get("access-control-allow-origin") == allowed, "cors_on_errors", "%s %s" % (st, hd))

    st, hd, m = upload(d, bar)
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    path = "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"])
    st, hd, _ = ws_status(d.port, path, {"Origin": allowed})
    report(st == 101 and hd.get("access-control-allow-origin") == allowed, "cors_ws_allowed_origin_101",
           "%s %s" % (st, hd))
    st, hd, obj = ws_status(d.port, path, {"Origin": "http://evil.example"})
    check_err("cors_ws_disallowed_origin_403", st, obj, 403, "forbidden")
    st, hd, _ = ws_status(d.port, path, {"Origin": "http://127.0.0.1:%d" % d.port})
    report(st == 101, "cors_ws_same_origin_101", str(st))
    st, hd, _ = ws_status(d.port, path)
    report(st == 101, "cors_ws_no_origin_101", str(st))
    stop(d, "cors_daemon1")

    # Without --cors-origin: no CORS headers, same-origin WebSockets only.
    d = mkd.start("--quiet")
    st, hd, _ = d.request("GET", "/healthz", headers={"Origin": allowed})
    report(st == 200 and not any(k.startswith("access-control-") for k in hd), "cors_off_no_headers", str(hd))
    st, hd, m = upload(d, bar)
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    path = "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"])
    st, hd, obj = ws_status(d.port, path, {"Origin": allowed})
    check_err("cors_off_ws_cross_origin_403", st, obj, 403, "forbidden")
    st, hd, obj = ws_status(d.port, path, {"Origin": "http://127.0.0.1:%d" % (d.port + 1 if d.port < 65535 else 1)})
    check_err("cors_off_ws_other_port_403", st, obj, 403, "forbidden")
    st, hd, _ = ws_status(d.port, path, {"Origin": "http://127.0.0.1:%d" % d.port})
    report(st == 101, "cors_off_ws_same_origin_101", str(st))
    st, hd, _ = ws_status(d.port, path, {"Origin": "http://localhost:%d" % d.port,
                                         "Host": "localhost:%d" % d.port})
    report(st == 101, "cors_off_ws_same_origin_by_name_101", str(st))
    st, hd, _ = ws_status(d.port, path)
    report(st == 101, "cors_off_ws_no_origin_101", str(st))
    # A proxy that passes Host without its port (nginx's $host): only the
    # names can be compared, and only a trusted proxy (--trust-proxy) gets that.
    st, hd, obj = ws_status(d.port, path, {"Origin": "http://localhost:8080", "Host": "localhost"})
    check_err("cors_ws_portless_host_untrusted_403", st, obj, 403, "forbidden")
    stop(d, "cors_daemon2")
    d = mkd.start("--trust-proxy", "--quiet")
    st, hd, m = upload(d, bar)
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    path = "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"])
    st, hd, _ = ws_status(d.port, path, {"Origin": "http://localhost:8080", "Host": "localhost"})
    report(st == 101, "cors_ws_portless_host_behind_proxy_101", str(st))
    st, hd, obj = ws_status(d.port, path, {"Origin": "http://evil.example:8080", "Host": "localhost"})
    check_err("cors_ws_portless_host_other_name_403", st, obj, 403, "forbidden")
    st, hd, obj = ws_status(d.port, path, {"Origin": "http://localhost:8080", "Host": "localhost:9090"})
    check_err("cors_ws_proxy_host_other_port_403", st, obj, 403, "forbidden")
    st, hd, _ = ws_status(d.port, path, {"Origin": "https://[::1]:8443", "Host": "[::1]"})
    report(st == 101, "cors_ws_portless_ipv6_host_behind_proxy_101", str(st))
    stop(d, "cors_daemon3")
    rc, out = run_daemon(["--cors-origin", "http://app.example/"])
    report(rc not in (0, None) and "not an origin" in out, "cors_bad_origin_refuses_start", "%s %s" % (rc, out[-300:]))


# ============================================================================ rate limit
def test_rate_limit(tmp, bar):
    rate, burst = 2, 5  # slow refill: a loaded machine cannot blur the counts
    d = mkd.start("--rate-limit", str(rate), "--rate-burst", str(burst), "--quiet")
    c = d.conn()
    got = []
    t0 = time.time()
    for i in range(burst + 3):
        st, hd, data = d.request("GET", "/v1/models", conn=c)
        got.append((st, hd, data))
    took = time.time() - t0
    first_429 = next((i for i, g in enumerate(got) if g[0] == 429), None)
    # Within `took` seconds the bucket refilled at most rate*took tokens.
    allowed_max = burst + int(rate * took) + 1
    report(first_429 is not None and burst <= first_429 <= allowed_max and all(g[0] == 200 for g in got[:burst]),
           "ratelimit_burst_then_429", "statuses %s in %.3fs" % ([g[0] for g in got], took))
    if first_429 is not None:
        st, hd, data = got[first_429]
        ra = hd.get("retry-after", "")
        check_err("ratelimit_429_body", st, parse(data), 429, "rate_limited",
                  ra.isdigit() and int(ra) == 1, "Retry-After %r (1 token at %d/s: 0.5 s, rounded up)" % (ra, rate))
        # /healthz and /metrics are exempt.
        st, _, _ = d.request("GET", "/healthz")
        report(st == 200, "ratelimit_healthz_exempt", str(st))
        m = d.metrics()
        report(m.get("meshikd_rate_limited_total", 0) >= 1
               and m.get('meshikd_requests_total{endpoint="models",status="429"}', 0) >= 1,
               "ratelimit_metrics", str({k: v for k, v in m.items() if "rate" in k or "429" in k}))
        time.sleep(int(ra) if ra.isdigit() else 1)
        st, hd, data = d.request("GET", "/v1/models")
        report(st == 200, "ratelimit_recovers_after_retry_after", "%s %s" % (st, data[:200]))
    # Without --trust-proxy, X-Forwarded-For is the client's to forge: ignored.
    sts = [d.request("GET", "/v1/models", headers={"X-Forwarded-For": "10.9.%d.1" % i})[0]
           for i in range(burst + 3)]
    report(429 in sts, "ratelimit_ignores_xff_untrusted", str(sts))
    stop(d, "ratelimit_daemon1")

    rate, burst = 1, 3
    d = mkd.start("--rate-limit", str(rate), "--rate-burst", str(burst), "--trust-proxy", "--quiet")
    sts = [d.request("GET", "/v1/models", headers={"X-Real-IP": "10.0.0.1"})[0] for _ in range(burst + 2)]
    other = d.request("GET", "/v1/models", headers={"X-Real-IP": "10.0.0.2"})[0]
    xff = d.request("GET", "/v1/models", headers={"X-Forwarded-For": "10.0.0.1, 10.0.0.3"})[0]
    xff_forged = d.request("GET", "/v1/models", headers={"X-Forwarded-For": "10.0.0.3, 10.0.0.1"})[0]
    report(429 in sts and other == 200 and xff == 200 and xff_forged == 429, "ratelimit_trust_proxy_per_client",
           "10.0.0.1: %s, 10.0.0.2: %s, XFF last 10.0.0.3: %s, XFF last 10.0.0.1: %s" % (sts, other, xff, xff_forged))
    stop(d, "ratelimit_daemon2")


# ============================================================================ replica header
def test_replica(tmp, bar):
    web = os.path.join(tmp, "web")
    os.makedirs(web, exist_ok=True)
    with open(os.path.join(web, "index.html"), "w") as f:
        f.write("<!doctype html><title>t</title>\n")
    keyf = os.path.join(tmp, "rk.key")
    with open(keyf, "w") as f:
        f.write("k")
    d = mkd.start("--replica", "east-1", "--web-root", web, "--api-key-file", keyf, "--quiet")
    seen = {}
    seen["json 200"] = d.request("GET", "/healthz")
    seen["error 404"] = d.request("GET", "/v1/nope")
    seen["error 405"] = d.request("PATCH", "/v1/models")
    seen["static"] = d.request("GET", "/")
    seen["error 401"] = d.request("POST", "/v1/models", "{}")
    seen["preflight 204"] = d.request("OPTIONS", "/v1/models")
    seen["metrics"] = d.request("GET", "/metrics")
    for k, (st, hd, _) in seen.items():
        report(hd.get("x-meshik-replica") == "east-1", "replica_header[%s]" % k, "%s %s" % (st, hd))
    report('meshikd_replica_info{replica="east-1"} 1' in seen["metrics"][2].decode(), "replica_metrics_info",
           seen["metrics"][2].decode()[-400:])
    st, hd, m = upload(d, bar, {"X-Meshik-Api-Key": "k"})
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    st, hd, _ = ws_status(d.port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
    report(st == 101 and hd.get("x-meshik-replica") == "east-1", "replica_header[ws 101]", "%s %s" % (st, hd))
    stop(d, "replica_daemon1")
    d = mkd.start("--quiet")
    st, hd, _ = d.request("GET", "/healthz")
    want = "%s:%d" % (socket.gethostname(), d.port)
    report(hd.get("x-meshik-replica") == want, "replica_default_host_port", "%s, want %s" % (hd.get("x-meshik-replica"), want))
    stop(d, "replica_daemon2")


# ============================================================================ limits
WS_IDLE_S = 2    # --ws-idle-s of the limits daemon
HTTP_IDLE_S = 2  # --http-timeout-s of the limits daemon
TICK_S = 0.05    # the server's millisecond timers against this clock, rounded


def test_limits(tmp, bar, nv, nt):
    """Every cap of the daemon issue, each hit once with its documented error."""
    big_v = os.path.join(tmp, "bar_v")
    big_t = os.path.join(tmp, "bar_t")
    mkd.genbar(big_v, "--segments", "22")   # 16 more vertices, 32 more triangles than the default bar
    mkd.genbar(big_t, "--segments", "21")   # 8 more vertices, 16 more triangles
    d = mkd.start("--max-body-mb", "1", "--max-vertices", str(nv + 10), "--max-triangles", str(nt + 10),
                  "--max-examples", "2", "--max-sessions", "3", "--max-models", "2", "--max-handles", "5",
                  "--max-connections", "4", "--ws-max-message-mb", "1", "--ws-idle-s", str(WS_IDLE_S),
                  "--http-timeout-s", str(HTTP_IDLE_S), "--threads", "1", "--quiet")
    # --max-connections: 4 open connections, the 5th gets 503 too_many.
    held = [socket.create_connection(("127.0.0.1", d.port), timeout=5) for _ in range(4)]
    time.sleep(0.2)
    st, hd, data = d.request("GET", "/healthz")
    check_err("limit_connections_503", st, parse(data), 503, "too_many")
    for s in held:
        s.close()
    time.sleep(0.3)
    st, hd, data = d.request("GET", "/healthz")
    report(st == 200, "limit_connections_recover", str(st))

    # --max-body-mb: declared over the cap -> 413 at once; chunked over it -> 413 after.
    st, obj = d.raw(b"POST /v1/models HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                    b"Content-Length: %d\r\n\r\n" % (1024 * 1024 + 1))
    check_err("limit_body_content_length_413", st, obj, 413, "payload_too_large")
    chunk = b"x" * 65536
    body = b"".join(b"%x\r\n%s\r\n" % (len(chunk), chunk) for _ in range(17)) + b"0\r\n\r\n"
    st, obj = d.raw(b"POST /v1/models HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                    b"Transfer-Encoding: chunked\r\n\r\n", body)
    check_err("limit_body_chunked_413", st, obj, 413, "payload_too_large")

    st, hd, obj = upload(d, big_v)
    check_err("limit_vertices_422", st, obj, 422, "limit_exceeded", "vert" in json.dumps(obj))
    st, hd, obj = upload(d, big_t)
    check_err("limit_triangles_422", st, obj, 422, "limit_exceeded", "triangle" in json.dumps(obj))
    st, hd, obj = upload(d, bar, examples=3)
    check_err("limit_examples_422", st, obj, 422, "limit_exceeded", "example" in json.dumps(obj))
    st, hd, m1 = upload(d, bar, examples=2)
    st2, hd, m2 = upload(d, bar)
    report(st == 201 and st2 == 201, "limit_models_under_cap", "%s %s" % (st, st2))
    st, hd, obj = upload(d, bar)
    check_err("limit_models_503", st, obj, 503, "too_many")

    sess = []
    for i in range(3):
        st, s = d.json("POST", "/v1/sessions", {"model": m1["id"]})
        sess.append(s)
    st, obj = d.json("POST", "/v1/sessions", {"model": m1["id"]})
    check_err("limit_sessions_503", st, obj, 503, "too_many")
    s = sess[0]
    auth = {"Authorization": "Bearer " + s["token"]}
    six = [{"vertex": i, "position": [0.0, 0.0, 0.0]} for i in range(6)]
    st, obj = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": six}, auth)
    check_err("limit_handles_http_422", st, obj, 422, "limit_exceeded")

    if websockets is None:
        skip("limit_ws", "python3-websockets is not installed")
    else:
        async def ws_limits():
            uri = "ws://127.0.0.1:%d/v1/sessions/%s/ws?token=%s" % (d.port, s["id"], s["token"])
            out = {}
            ws = await websockets.connect(uri, open_timeout=5, max_size=None)
            try:
                await recv_until(ws, lambda j: j.get("type") == "welcome")
                await ws.send(json.dumps({"type": "update", "seq": 3, "set": six}))
                out["handles"] = await recv_until(ws, lambda j: j.get("type") == "error")
                # The server closes with 1009 as soon as it reads the frame's
                # declared length: the close may arrive while this send is
                # still writing the payload, so the send may raise it too.
                await ws.send("x" * (1024 * 1024 + 1))
                while True:
                    await asyncio.wait_for(ws.recv(), 5)
            except websockets.exceptions.ConnectionClosed as e:
                out["size_close"] = e.rcvd.code if e.rcvd is not None else e.code
            finally:
                await ws.close()
            return out
        try:
            out = asyncio.run(asyncio.wait_for(ws_limits(), 20))
            e = out.get("handles", {})
            report(ws_err_code(e) == "limit_exceeded" and e.get("seq") == 3, "limit_handles_ws_error", str(e))
            report(out.get("size_close") == 1009, "limit_ws_message_size_1009", str(out))
        except Exception as ex:  # noqa: BLE001
            report(False, "limit_ws", repr(ex))

    # --ws-idle-s 2 (WS_IDLE_S): a client that never answers gets a ping
    # once half of it has passed and a close 1001 once all of it has, never
    # earlier (times from before the upgrade request was sent, which the
    # server's clock cannot precede; TICK_S for rounding). Lateness is the
    # machine's load, not the protocol: the only upper bound is the read
    # window, 5x the timeout.
    sk = None
    try:
        th0 = time.time()
        st, hd, rest, sk = ws_handshake(d.port, "/v1/sessions/%s/ws?token=%s" % (s["id"], s["token"]))
        lag = time.time() - th0
        frames, eof = read_server_frames(sk, rest, 5 * WS_IDLE_S)
        pings = [t + lag for t, op, p in frames if op == 0x9]
        closes = [(t + lag, int.from_bytes(p[:2], "big")) for t, op, p in frames if op == 0x8]
        report(st == 101 and pings and closes and closes[0][1] == 1001 and pings[0] >= WS_IDLE_S / 2 - TICK_S
               and closes[0][0] >= WS_IDLE_S - TICK_S and pings[0] < closes[0][0], "limit_ws_idle_timeout",
               "pings at %s, closes %s (s since the upgrade request), eof %s; want a ping after %.1f s, "
               "a 1001 after %d s" % (pings, closes, eof, WS_IDLE_S / 2, WS_IDLE_S))
        print("# ws idle %d s: ping at %s s, close at %s s" % (
            WS_IDLE_S, ["%.3f" % t for t in pings[:1]], ["%.3f %d" % c for c in closes[:1]]), flush=True)
    finally:
        if sk:
            sk.close()
    # --http-timeout-s 2 (HTTP_IDLE_S): an idle HTTP connection is closed by
    # the server, not before the timeout less libmicrohttpd's one-second
    # clock (times from before connect); the read window is 5x the timeout.
    t0 = time.time()
    sk = socket.create_connection(("127.0.0.1", d.port), timeout=5 * HTTP_IDLE_S)
    try:
        closed = sk.recv(1) == b""
    except (socket.timeout, ConnectionResetError):
        closed = False
    took = time.time() - t0
    sk.close()
    report(closed and took >= HTTP_IDLE_S - 1, "limit_http_idle_timeout",
           "closed %s after %.2fs (timeout %d s)" % (closed, took, HTTP_IDLE_S))
    print("# http idle %d s: closed after %.2f s" % (HTTP_IDLE_S, took), flush=True)
    report(d.alive(), "limit_daemon_alive", "daemon died: " + d.log()[-500:])
    stop(d, "limit_daemon1")


# ============================================================================ roles
def test_roles(tmp, bar, nv):
    d = mkd.start("--quiet")
    st, hd, m = upload(d, bar)
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
    toks = s.get("tokens") if isinstance(s, dict) else None
    if st != 201 or not isinstance(toks, dict) or set(toks) != {"owner", "editor", "viewer"}:
        report(False, "roles_session_tokens", "%s %s" % (st, s))
        stop(d, "roles_daemon1")
        return
    report(s.get("role") == "owner" and s.get("token") == toks["owner"] and len(set(toks.values())) == 3,
           "roles_session_tokens", str(s))
    sid = s["id"]
    kinds = {"missing": None, "wrong": "0" * 32, "viewer": toks["viewer"], "editor": toks["editor"],
             "owner": toks["owner"]}

    def hdrs(tok):
        return {"Authorization": "Bearer " + tok} if tok else {}

    def pose():
        st, obj = d.json("GET", "/v1/sessions/" + sid, headers=hdrs(toks["owner"]))
        return obj.get("pose") if st == 200 else None

    # Seed a pose so that refused writes can be seen not to change it.
    st, obj = d.json("PUT", "/v1/sessions/%s/handles" % sid, {"handles": handles_for(nv)}, hdrs(toks["owner"]))
    p0 = pose()
    want = {  # endpoint -> statuses for missing, wrong, viewer, editor, owner
        ("GET", "/v1/sessions/%s" % sid): (401, 401, 200, 200, 200),
        ("GET", "/v1/sessions/%s/mesh" % sid): (401, 401, 200, 200, 200),
        ("PUT", "/v1/sessions/%s/handles" % sid): (401, 401, 403, 200, 200),
        ("POST", "/v1/sessions/%s/handles" % sid): (401, 401, 403, 200, 200),
    }
    codes = {401: "unauthorized", 403: "forbidden"}
    for (method, path), sts in want.items():
        for (kind, tok), wst in zip(kinds.items(), sts):
            body = {"handles": handles_for(nv, 1.5)} if method in ("PUT", "POST") else None
            pre = pose()
            st, hd, data = d.request(method, path, body, hdrs(tok))
            obj = parse(data)
            name = "roles_%s_%s_%s" % (method, path.replace(sid, "{id}"), kind)
            if wst in codes:
                check_err(name, st, obj, wst, codes[wst], pose() == pre, "(the pose must not change)")
            else:
                extra = True
                if method == "GET" and path.endswith(sid):
                    extra = obj.get("role") == kind
                report(st == wst and extra, name, "%s %s" % (st, str(obj)[:200]))
    # ?token= works like the header.
    st, obj = d.json("GET", "/v1/sessions/%s?token=%s" % (sid, toks["viewer"]))
    report(st == 200 and obj.get("role") == "viewer", "roles_query_token", "%s %s" % (st, obj))
    report(p0 is not None, "roles_pose_seeded", str(p0))
    p0 = pose()  # the HTTP checks above moved it (editor, owner)

    # WebSocket: missing/wrong token refused before the upgrade (401);
    # a viewer watches but its updates are refused (forbidden), an editor moves.
    path = "/v1/sessions/%s/ws" % sid
    for kind in ("missing", "wrong"):
        tok = kinds[kind]
        st, hd, obj = ws_status(d.port, path + ("?token=" + tok if tok else ""))
        check_err("roles_ws_%s_401" % kind, st, obj, 401, "unauthorized")
    if websockets is None:
        skip("roles_ws", "python3-websockets is not installed")
    else:
        async def ws_roles():
            out = {}
            base = "ws://127.0.0.1:%d%s?token=" % (d.port, path)
            async with websockets.connect(base + toks["viewer"], open_timeout=5, max_size=None) as v, \
                    websockets.connect(base + toks["editor"], open_timeout=5, max_size=None) as e:
                out["vw"] = await recv_until(v, lambda j: j.get("type") == "welcome")
                out["ew"] = await recv_until(e, lambda j: j.get("type") == "welcome")
                await v.send(json.dumps({"type": "update", "seq": 11, "set": handles_for(nv, 3.0)}))
                out["v_err"] = await recv_until(v, lambda j: j.get("type") == "error")
                await v.send(json.dumps({"type": "replace", "seq": 12, "handles": handles_for(nv, 3.0)}))
                out["v_err2"] = await recv_until(v, lambda j: j.get("type") == "error")
                await v.send(b"DRACO\x02\x02\x01\x01\x00\x00")
                out["v_err3"] = await recv_until(v, lambda j: j.get("type") == "error")
                out["pose_after_viewer"] = pose()
                await e.send(json.dumps({"type": "update", "seq": 21, "set": handles_for(nv, 2.5)}))
                out["e_solved"] = await recv_until(e, lambda j: j.get("type") == "solved")
                # the viewer sees the editor's pose
                out["v_solved"] = await recv_until(v, lambda j: j.get("type") == "solved")
            return out
        try:
            out = asyncio.run(asyncio.wait_for(ws_roles(), 30))
            report(out["vw"].get("role") == "viewer" and out["ew"].get("role") == "editor", "roles_ws_welcome_role",
                   "%s / %s" % (out["vw"].get("role"), out["ew"].get("role")))
            for k, seq in (("v_err", 11), ("v_err2", 12)):
                report(ws_err_code(out[k]) == "forbidden" and out[k].get("seq") == seq,
                       "roles_ws_viewer_%s_forbidden" % ("update" if seq == 11 else "replace"), str(out[k]))
            report(ws_err_code(out["v_err3"]) == "forbidden", "roles_ws_viewer_binary_forbidden", str(out["v_err3"]))
            report(out["pose_after_viewer"] == p0, "roles_ws_viewer_session_unchanged",
                   "pose %s, was %s" % (out["pose_after_viewer"], p0))
            report(any(a.get("seq") == 21 for a in out["e_solved"].get("answers", [])) and
                   out["v_solved"].get("pose") == out["e_solved"].get("pose"), "roles_ws_editor_moves_viewer_watches",
                   "%s / %s" % (out["e_solved"], out["v_solved"]))
        except Exception as ex:  # noqa: BLE001
            report(False, "roles_ws", repr(ex))

    # DELETE: missing/wrong 401, viewer/editor 403, owner 204 (last).
    for kind, wst in (("missing", 401), ("wrong", 401), ("viewer", 403), ("editor", 403)):
        st, hd, data = d.request("DELETE", "/v1/sessions/" + sid, headers=hdrs(kinds[kind]))
        check_err("roles_DELETE_%s" % kind, st, parse(data), wst, codes[wst])
    st, obj = d.json("GET", "/v1/sessions/" + sid, headers=hdrs(toks["viewer"]))
    report(st == 200, "roles_session_survives_refused_deletes", str(st))
    st, hd, data = d.request("DELETE", "/v1/sessions/" + sid, headers=hdrs(toks["owner"]))
    report(st == 204, "roles_DELETE_owner_204", "%s %s" % (st, data[:200]))
    st, hd, data = d.request("GET", "/v1/sessions/" + sid, headers=hdrs(toks["owner"]))
    report(st == 404, "roles_deleted_session_404", str(st))
    # Tokens of one session do not open another.
    st, s2 = d.json("POST", "/v1/sessions", {"model": m["id"]})
    st, hd, data = d.request("GET", "/v1/sessions/" + s2["id"], headers=hdrs(toks["owner"]))
    check_err("roles_other_sessions_token_401", st, parse(data), 401, "unauthorized")
    stop(d, "roles_daemon2")


def main():
    if not os.path.exists(mkd.MESHIKD):
        skip("security", "no %s (build it first)" % mkd.MESHIKD)
        return 0
    tmp = tempfile.mkdtemp(prefix="meshikd-security-")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar)
    nv = len(mkd.read_obj_positions(os.path.join(bar, "reference.obj"))) // 3
    nt = sum(1 for line in open(os.path.join(bar, "reference.obj")) if line.startswith("f "))
    only = set(sys.argv[1:])
    for name, fn in (("api_key", lambda: test_api_key(tmp, bar)), ("tls", lambda: test_tls(tmp, bar, nv)),
                     ("cors", lambda: test_cors(tmp, bar, nv)), ("rate_limit", lambda: test_rate_limit(tmp, bar)),
                     ("replica", lambda: test_replica(tmp, bar)), ("limits", lambda: test_limits(tmp, bar, nv, nt)),
                     ("roles", lambda: test_roles(tmp, bar, nv))):
        if only and name not in only:
            continue
        t0 = time.time()
        try:
            fn()
        except Exception as e:  # noqa: BLE001
            import traceback
            traceback.print_exc()
            report(False, "security_" + name, "exception: %r" % e)
        print("# %s: %.1f s" % (name, time.time() - t0), flush=True)
    shutil.rmtree(tmp, ignore_errors=True)
    return 1 if mkd.failures else 0


if __name__ == "__main__":
    sys.exit(main())
