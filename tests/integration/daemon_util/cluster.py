"""The scale-out topology as plain processes on loopback: N meshikd
replicas sharing one --data-dir, behind nginx with the session-aware
configuration of docker/nginx.conf.template (rendered by
docker/nginx-conf.sh, the same renderer the compose file uses, so the tested
configuration is the deployed one). Not a test itself; used by
tests/integration/test_scaleout.py and tests/bench/bench_scaleout.py, and
by any test that needs several replicas.

    c = cluster.Cluster(3, daemon_args=["--threads", "1"])
    st, obj = c.lb.json("POST", "/v1/models", ...)   # through nginx
    c.replica("r2").metrics()                        # one replica directly
    c.kill("r2")                                     # kill -9
    c.restart("r2")                                  # same port, same store
    c.close()

Replicas are named r1..rN (--replica rK, --trust-proxy, --data-dir the
shared directory, --max-body-mb the same as nginx's client_max_body_size)
and listen on ephemeral loopback ports (--port 0 --port-file); nginx
listens on a free loopback port, runs in the foreground (daemon off) with
its pid, logs and temp paths in the cluster's temporary directory, in its
own process group. Every process started here is stopped at interpreter
exit (SIGTERM, then SIGKILL), also on SIGTERM/SIGINT/SIGALRM of the test
when install_signal_cleanup() was called, so a failing or timed-out test
leaves nothing behind. Stopping uses the processes' own ids only. The
temporary directory (replica logs, nginx.conf and its logs, the store) is
removed at close unless MESHIK_KEEP_TMP is set.

Cluster(tls=(CERT, KEY)) also has nginx listen with TLS on a second free
loopback port (tls_port; nginx-conf.sh --tls-listen), the replicas staying
plain HTTP behind it, as README "TLS" deploys it.
"""
import atexit
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mkd  # noqa: E402

NGINX = os.environ.get("NGINX") or shutil.which("nginx") or "/usr/sbin/nginx"
RENDER = os.path.join(mkd.ROOT, "docker", "nginx-conf.sh")

_clusters = []


def nginx_available():
    """None when nginx can be used, else why not (for a SKIP line)."""
    if not os.path.exists(NGINX):
        return "nginx is not installed (Debian package nginx; make deps)"
    if not os.path.exists(RENDER):
        return "docker/nginx-conf.sh is missing"
    return None


def free_port():
    """A loopback port that was free a moment ago (nginx binds it itself;
    Cluster retries on the rare race)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Replica(mkd.Daemon):
    """One meshikd: mkd.Daemon's helpers plus its name and launch args."""

    def __init__(self, name, args, tmp):
        super().__init__(None, 0, os.path.join(tmp, name + ".log"), tmp)
        self.name, self.launch_args = name, list(args)

    def spawn(self, port=0, timeout=20):
        port_file = os.path.join(self.tmp, self.name + ".port")
        if os.path.exists(port_file):
            os.unlink(port_file)
        log = open(self.log_path, "a")
        self.proc = subprocess.Popen([mkd.MESHIKD, "--port", str(port), "--port-file", port_file] + self.launch_args,
                                     stdout=log, stderr=subprocess.STDOUT)
        log.close()
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                with open(port_file) as f:
                    txt = f.read().strip()
                if txt:
                    self.port = int(txt)
                    return self
            except OSError:
                pass
            if self.proc.poll() is not None:
                raise RuntimeError("replica %s exited with %s: %s" % (self.name, self.proc.returncode, self.log()[-2000:]))
            time.sleep(0.02)
        self.proc.kill()
        self.proc.wait()
        raise RuntimeError("replica %s did not write its port file in %ss" % (self.name, timeout))

    def stop(self, timeout=10):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode if self.proc is not None else None

    def kill9(self):
        """SIGKILL, as a crash. Returns once it is gone."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()

    def restart(self, timeout=20):
        """Again on the same port (nginx's configuration names it) and store."""
        return self.spawn(self.port, timeout)


class Balancer(mkd.Daemon):
    """nginx in its own process group; request()/json()/raw() go through it."""

    def stop(self, timeout=10):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # fast shutdown, workers too
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        # workers left behind by a killed master share its process group
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError, AttributeError):
            pass
        return self.proc.returncode if self.proc is not None else None


class Cluster:
    """n replicas r1..rn on one shared --data-dir, behind nginx (lb)."""

    def __init__(self, n=3, daemon_args=(), data_dir=None, max_body_mb=64, nginx=True,
                 workers="1", access_log=True, quiet=True, tls=None):
        self.tmp = tempfile.mkdtemp(prefix="meshik-cluster-")
        self.data_dir = data_dir or os.path.join(self.tmp, "data")
        os.makedirs(self.data_dir, exist_ok=True)
        self.max_body_mb, self.workers, self.access_log = max_body_mb, str(workers), access_log
        self.replicas, self.lb = [], None
        self.tls, self.tls_port = tls, None
        _clusters.append(self)
        for k in range(1, n + 1):
            name = "r%d" % k
            args = ["--data-dir", self.data_dir, "--replica", name, "--trust-proxy",
                    "--max-body-mb", str(max_body_mb)] + (["--quiet"] if quiet else []) + list(daemon_args)
            self.replicas.append(Replica(name, args, self.tmp).spawn())
        if nginx:
            self.start_nginx()

    # -- nginx --------------------------------------------------------------
    def nginx_conf(self, port):
        """Renders the shared template for this cluster (text of nginx.conf)."""
        prefix = os.path.join(self.tmp, "nginx")
        os.makedirs(prefix, exist_ok=True)
        cmd = ["sh", RENDER, "--listen", "127.0.0.1:%d" % port, "--prefix", prefix,
               *(["--tls-listen", "127.0.0.1:%d" % self.tls_port, "--tls-cert", self.tls[0], "--tls-key", self.tls[1]]
                 if self.tls else []),
               "--max-body-mb", str(self.max_body_mb), "--workers", self.workers,
               "--error-log", os.path.join(prefix, "error.log"),
               "--access-log", os.path.join(prefix, "access.log") if self.access_log else "off"]
        if os.geteuid() == 0:
            cmd += ["--user", "root"]  # workers must reach the 0700 temp directory
        cmd += ["127.0.0.1:%d" % r.port for r in self.replicas]
        return subprocess.run(cmd, check=True, stdout=subprocess.PIPE).stdout.decode()

    def start_nginx(self, timeout=15):
        prefix = os.path.join(self.tmp, "nginx")
        last = ""
        for attempt in range(3):
            port = free_port()
            if self.tls:
                self.tls_port = free_port()
            text = self.nginx_conf(port)
            conf = os.path.join(prefix, "nginx.conf")
            with open(conf, "w") as f:
                f.write(text)
            log_path = os.path.join(prefix, "stderr.log")
            log = open(log_path, "a")
            proc = subprocess.Popen([NGINX, "-p", prefix, "-c", conf, "-e", os.path.join(prefix, "error.log")],
                                    stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            log.close()
            lb = Balancer(proc, port, os.path.join(prefix, "error.log"), prefix)
            deadline = time.time() + timeout
            while time.time() < deadline and proc.poll() is None:
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=1).close()
                    if self.tls:
                        socket.create_connection(("127.0.0.1", self.tls_port), timeout=1).close()
                    self.lb = lb
                    return lb
                except OSError:
                    time.sleep(0.02)
            lb.stop(2)
            last = lb.log()[-2000:] + open(log_path).read()[-1000:]
        raise RuntimeError("nginx did not start: " + last)

    def reload_nginx(self):
        """Re-renders the configuration (replica ports changed) and reloads."""
        with open(os.path.join(self.tmp, "nginx", "nginx.conf"), "w") as f:
            f.write(self.nginx_conf(self.lb.port))
        self.lb.proc.send_signal(signal.SIGHUP)
        time.sleep(0.3)

    def access_lines(self):
        try:
            with open(os.path.join(self.tmp, "nginx", "access.log")) as f:
                return f.read().splitlines()
        except OSError:
            return []

    # -- replicas -----------------------------------------------------------
    def replica(self, name):
        for r in self.replicas:
            if r.name == name:
                return r
        raise KeyError(name)

    def by_port(self, port):
        for r in self.replicas:
            if r.port == port:
                return r
        return None

    def kill(self, name, sig=signal.SIGKILL):
        """kill -9 (by default) one replica and wait for it to be gone."""
        r = self.replica(name)
        if r.proc.poll() is None:
            r.proc.send_signal(sig)
        r.proc.wait(10)
        return r

    def restart(self, name):
        """Starts a stopped replica again on the same port and store, so
        nginx's configuration still names it."""
        r = self.replica(name)
        if r.proc.poll() is None:
            raise RuntimeError("replica %s is still running" % name)
        deadline = time.time() + 10
        while True:  # the old socket may linger a moment
            try:
                return r.restart()
            except (RuntimeError, OSError):  # port in TIME_WAIT; binary being relinked
                if time.time() > deadline:
                    raise
                time.sleep(0.2)

    def close(self):
        if self.lb is not None:
            try:
                self.lb.stop(5)
            except Exception:
                pass
        for r in self.replicas:
            try:
                r.stop(5)
            except Exception:
                if r.proc is not None:
                    r.proc.kill()
        if self in _clusters:
            _clusters.remove(self)
        if not os.environ.get("MESHIK_KEEP_TMP"):  # logs, nginx.conf, the store
            shutil.rmtree(self.tmp, ignore_errors=True)


@atexit.register
def _cleanup():
    for c in list(_clusters):
        c.close()


def install_signal_cleanup(deadline_s=None, on_timeout=None):
    """SIGTERM/SIGINT (and SIGALRM after deadline_s seconds, when given)
    stop every cluster before the interpreter exits: atexit alone does not
    run on a signal. on_timeout() is called first on the alarm (e.g. to
    print a FAIL line)."""
    def handler(signum, frame):
        if signum == signal.SIGALRM and on_timeout:
            on_timeout()
        _cleanup()
        os._exit(1 if signum == signal.SIGALRM else 128 + signum)
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, handler)
    if deadline_s:
        signal.signal(signal.SIGALRM, handler)
        signal.alarm(int(deadline_s))
