"""Helpers for the meshikd integration tests (not a test itself: run.sh
only runs files directly in tests/integration/).

start(): runs build/meshikd on an ephemeral loopback port (--port 0
--port-file), waits for the port file, and returns a Daemon whose stop()
sends SIGTERM, waits (bounded), and kills if needed. Daemons are also
stopped at interpreter exit, so a failing test never leaves one behind.
kill9() ends one with SIGKILL (no shutdown path runs: a crash);
restart() starts a new one with the same arguments (same --data-dir) on a
new ephemeral port. listen_s is the time from exec to the port file.
"""
import atexit
import http.client
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid

BUILD = os.environ.get("MESHIK_BUILD") or os.path.abspath(
    os.path.join(os.path.dirname(__file__), "..", "..", "..", "build"))
ROOT = os.environ.get("MESHIK_ROOT") or os.path.abspath(
    os.path.join(os.path.dirname(__file__), "..", "..", ".."))
DATA = os.environ.get("MESHIK_DATA") or os.path.join(ROOT, "..", "shared", "data")
MESHIKD = os.environ.get("MESHIKD") or os.path.join(BUILD, "meshikd")

_live = []
failures = 0


def report(ok, name, why=""):
    global failures
    if ok:
        print("PASS " + name, flush=True)
    else:
        failures += 1
        print("FAIL %s: %s" % (name, why), flush=True)
    return ok


def skip(name, why):
    print("SKIP %s: %s" % (name, why), flush=True)


def skip_no_data(name, path):
    """The one skip CI allows (tests/run.sh): real meshes from ../shared/data
    that are not there. path must be the missing file: the runner counts a
    FAIL if it exists."""
    skip(name, "no ../shared/data: %s is absent" % path)


def run_main(name, main, needs_websockets=False):
    """The entry point of a daemon test: SKIP (saying why) when build/meshikd
    or python3-websockets is missing, a FAIL line for an uncaught exception
    (with its traceback on stderr), and exit status 1 if any check failed."""
    if not os.path.exists(MESHIKD):
        skip(name, "build/meshikd missing")
        sys.exit(0)
    if needs_websockets:
        try:
            import websockets  # noqa: F401
        except ImportError:
            skip(name, "python3-websockets is not installed")
            sys.exit(0)
    try:
        main()
    except Exception as e:  # noqa: BLE001
        import traceback
        traceback.print_exc()
        report(False, name, "exception: %r" % e)
    sys.exit(1 if failures else 0)


class Daemon:
    def __init__(self, proc, port, log_path, tmp, args=(), listen_s=None):
        self.proc, self.port, self.log_path, self.tmp = proc, port, log_path, tmp
        self.args, self.listen_s = tuple(args), listen_s

    def conn(self, timeout=30):
        return http.client.HTTPConnection("127.0.0.1", self.port, timeout=timeout)

    def request(self, method, path, body=None, headers=None, conn=None, timeout=30):
        """Returns (status, headers dict lowercased, body bytes)."""
        own = conn is None
        c = conn or self.conn(timeout)
        h = dict(headers or {})
        if isinstance(body, (dict, list)):
            body = json.dumps(body).encode()
            h.setdefault("Content-Type", "application/json")
        elif isinstance(body, str):
            body = body.encode()
        try:
            c.request(method, path, body=body, headers=h)
            r = c.getresponse()
            data = r.read()
            return r.status, {k.lower(): v for k, v in r.getheaders()}, data
        finally:
            if own:
                c.close()

    def json(self, method, path, body=None, headers=None, conn=None):
        st, h, data = self.request(method, path, body, headers, conn)
        try:
            obj = json.loads(data) if data else None
        except ValueError:
            obj = None
        return st, obj

    def raw(self, head, body=b"", timeout=10):
        """Sends raw bytes (a request head and part of a body) and reads the
        answer until the server closes or sends a complete response.
        Returns (status, json or None)."""
        import socket
        sk = socket.create_connection(("127.0.0.1", self.port), timeout=timeout)
        try:
            sk.sendall(head + body)
            data = b""
            while True:
                try:
                    chunk = sk.recv(65536)
                except (ConnectionResetError, socket.timeout):
                    break
                if not chunk:
                    break
                data += chunk
                if b"\r\n\r\n" in data:
                    hd, _, rest = data.partition(b"\r\n\r\n")
                    cl = [l for l in hd.split(b"\r\n") if l.lower().startswith(b"content-length:")]
                    if cl and len(rest) >= int(cl[0].split(b":")[1]):
                        break
        finally:
            sk.close()
        if not data:
            return None, None
        hd, _, rest = data.partition(b"\r\n\r\n")
        status = int(hd.split(b" ")[1])
        try:
            return status, json.loads(rest)
        except ValueError:
            return status, None

    def metrics(self):
        st, h, data = self.request("GET", "/metrics")
        out = {}
        for line in data.decode().splitlines():
            if not line or line.startswith("#"):
                continue
            k, v = line.rsplit(" ", 1)
            out[k] = float(v)
        return out

    def alive(self):
        return self.proc.poll() is None

    def healthy(self):
        try:
            st, obj = self.json("GET", "/healthz")
            return st == 200 and obj == {"status": "ok"}
        except OSError:
            return False

    def log(self):
        try:
            with open(self.log_path) as f:
                return f.read()
        except OSError:
            return ""

    def stop(self, timeout=10):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self in _live:
            _live.remove(self)
        return self.proc.returncode

    def kill9(self):
        """SIGKILL, as a crash: no shutdown code runs. Returns once it is gone."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        if self in _live:
            _live.remove(self)

    def restart(self, timeout=20):
        """A new daemon with this one's arguments (stop or kill9 this one first)."""
        return start(*self.args, timeout=timeout)


def start(*args, timeout=20):
    tmp = tempfile.mkdtemp(prefix="meshikd-test-")
    port_file = os.path.join(tmp, "port")
    log_path = os.path.join(tmp, "log")
    log = open(log_path, "w")
    t0 = time.time()
    proc = subprocess.Popen([MESHIKD, "--port", "0", "--port-file", port_file] + list(args),
                            stdout=log, stderr=subprocess.STDOUT)
    deadline = t0 + timeout
    while time.time() < deadline:
        if os.path.exists(port_file):
            with open(port_file) as f:
                txt = f.read().strip()
            if txt:
                d = Daemon(proc, int(txt), log_path, tmp, args, time.time() - t0)
                _live.append(d)
                return d
        if proc.poll() is not None:
            raise RuntimeError("meshikd exited with %s: %s" % (proc.returncode, open(log_path).read()))
        time.sleep(0.01)
    proc.kill()
    raise RuntimeError("meshikd did not write its port file in %ss" % timeout)


@atexit.register
def _cleanup():
    for d in list(_live):
        try:
            d.stop(5)
        except Exception:
            d.proc.kill()


def multipart(fields):
    """fields: list of (name, filename or None, content_type or None, bytes).
    Returns (body, content_type)."""
    boundary = "----meshik" + uuid.uuid4().hex
    out = []
    for name, filename, ctype, data in fields:
        out.append(("--" + boundary + "\r\n").encode())
        disp = 'Content-Disposition: form-data; name="%s"' % name
        if filename:
            disp += '; filename="%s"' % filename
        out.append((disp + "\r\n").encode())
        if ctype:
            out.append(("Content-Type: %s\r\n" % ctype).encode())
        out.append(b"\r\n")
        out.append(data if isinstance(data, bytes) else data.encode())
        out.append(b"\r\n")
    out.append(("--" + boundary + "--\r\n").encode())
    return b"".join(out), "multipart/form-data; boundary=" + boundary


def read_obj_positions(path):
    pos = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                pos.extend(float(x) for x in line.split()[1:4])
    return pos



def q_bound(pos, bits):
    """The largest error Draco's quantization to bits per coordinate may
    leave in pos (half a step of the widest axis), plus float slack."""
    ext = max(max(pos[k::3]) - min(pos[k::3]) for k in range(3))
    return ext / (2 ** bits - 1) / 2 + 1e-6 * max(1.0, max(abs(x) for x in pos))


def draco_decode(path, tmp):
    """The positions of the .drc file path, decoded by Debian's draco_decoder into tmp."""
    out = os.path.join(tmp, os.path.basename(path) + ".obj")
    subprocess.run(["draco_decoder", "-i", path, "-o", out], check=True, stdout=subprocess.DEVNULL)
    return read_obj_positions(out)

def genbar(out_dir, *args):
    subprocess.run([os.path.join(BUILD, "meshik-genmesh"), "bar", "--out-dir", out_dir] + list(args),
                   check=True, stdout=subprocess.DEVNULL)


def upload_bar(d, bar_dir, name="bar"):
    """POST /v1/models with genbar's out_dir (reference.obj, poses/*.obj as
    examples, in name order) as multipart: (status, reply)."""
    fields = [("name", None, None, name.encode()),
              ("reference", "reference.obj", "text/plain", open(os.path.join(bar_dir, "reference.obj"), "rb").read())]
    for p in sorted(os.listdir(os.path.join(bar_dir, "poses"))):
        fields.append(("example", p, "text/plain", open(os.path.join(bar_dir, "poses", p), "rb").read()))
    body, ctype = multipart(fields)
    return d.json("POST", "/v1/models", body, {"Content-Type": ctype})


def library_solve(ref, examples, handles_json, mode="nonlinear", soft_weight=None):
    """The library's own solve through build/meshik-solve: returns positions."""
    tmp = tempfile.mkdtemp(prefix="meshik-solve-")
    hp = os.path.join(tmp, "h.json")
    with open(hp, "w") as f:
        json.dump(handles_json, f)
    out = os.path.join(tmp, "out.obj")
    # meshikd's default is the paper; meshik-solve's is 12 regions (README)
    cmd = [os.path.join(BUILD, "meshik-solve"), "--reference", ref, "--handles", hp, "--out", out,
           "--mode", mode, "--regions", "0"]
    for e in examples:
        cmd += ["--example", e]
    if soft_weight:
        cmd += ["--soft-weight", str(soft_weight)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return read_obj_positions(out)


def max_rel_diff(a, b):
    """max |a-b| / max(1, scale of b) over all coordinates."""
    if len(a) != len(b):
        return float("inf")
    scale = max(1e-300, max(abs(x) for x in b))
    return max(abs(x - y) for x, y in zip(a, b)) / max(1.0, scale)
