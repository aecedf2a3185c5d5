#!/usr/bin/python3
"""TLS at nginx, the documented path for https:// and wss:// (README "TLS"):
two meshikd replicas on one shared --data-dir, plain HTTP, behind nginx
listening with TLS (docker/nginx-conf.sh --tls-listen, rendered from the
same template as the compose file's), all on loopback
(tests/integration/daemon_util/cluster.py). The test makes its own CA and a
certificate for 127.0.0.1 with openssl.

What must hold:
- the C CLI (build/meshik --url https://... --ca-file CA) uploads a model,
  lists it, opens a session and poses it through nginx's TLS listener;
  without --ca-file (the system store lacks the test CA) it is refused,
  exit 1 with one line;
- a wss:// stream through nginx (meshik stream) keeps going when the
  replica serving its session is killed (kill -9): the stream reports
  reconnecting, reconnects over TLS through nginx to the other replica
  (which loads the session from the shared store), and every update of
  the path is answered, the last one included;
- the engine-loop example streams over wss:// through nginx;
- the replicas behind nginx serve plain HTTP and print no TLS warning.
How fast wss through nginx is against plain ws is tests/bench/bench_wss.sh's
question (make bench), not asserted here.

Hang guard (not a time goal): an alarm stops everything after 600 s with a
FAIL line, below run.sh's limit, so the nginx clusters are cleaned up.
"""
import atexit
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import cluster  # noqa: E402
import mkd  # noqa: E402
from mkd import report  # noqa: E402

CLI = os.path.join(mkd.BUILD, "meshik")
LOOP = os.path.join(mkd.BUILD, "meshik-engine-loop")


def make_certs(tmp):
    """ca.pem, and server.pem/server.key for IP 127.0.0.1 signed by it."""
    p = lambda n: os.path.join(tmp, n)  # noqa: E731
    with open(p("server.ext"), "w") as f:
        f.write("subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n")
    for cmd in (["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=meshik test CA",
                 "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
                 "-keyout", p("ca.key"), "-out", p("ca.pem")],
                ["openssl", "req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1",
                 "-keyout", p("server.key"), "-out", p("server.csr")],
                ["openssl", "x509", "-req", "-in", p("server.csr"), "-CA", p("ca.pem"), "-CAkey", p("ca.key"),
                 "-CAcreateserial", "-days", "2", "-extfile", p("server.ext"), "-out", p("server.pem")]):
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return p("ca.pem"), p("server.pem"), p("server.key")


def run(cmd, timeout=30):
    return subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=timeout)


def main():
    why = cluster.nginx_available()
    if why:
        mkd.skip("test_scaleout_tls", why)
        return
    for exe in (CLI, LOOP):
        if not os.path.exists(exe):
            report(False, "scaleout_tls_binaries", "%s is missing (make)" % exe)
            return
    if not shutil.which("openssl"):
        report(False, "scaleout_tls_openssl", "openssl is not installed (make deps)")
        return
    cluster.install_signal_cleanup(600, lambda: print("FAIL test_scaleout_tls: hung, stopped after 600 s", flush=True))
    tmp = tempfile.mkdtemp(prefix="meshik-scaleout-tls-")
    atexit.register(shutil.rmtree, tmp, True)
    ca, cert, key = make_certs(tmp)
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar)
    poses = sorted(os.path.join(bar, "poses", f) for f in os.listdir(os.path.join(bar, "poses")))

    c = cluster.Cluster(2, daemon_args=["--threads", "1", "--fsync", "never"], tls=(cert, key))
    url = "https://127.0.0.1:%d" % c.tls_port
    cli = [CLI, "--url", url, "--ca-file", ca]

    r = run(cli + ["upload", "--name", "tls-bar", "--reference", os.path.join(bar, "reference.obj"),
                   "--example"] + poses)
    mid = r.stdout.strip()
    if not report(r.returncode == 0 and re.fullmatch(r"m[0-9a-f]{16}", mid), "scaleout_tls_cli_upload_through_nginx",
                  "status %d: %s %s" % (r.returncode, r.stdout[:200], r.stderr[:300])):
        return
    r = run(cli + ["models"])
    report(r.returncode == 0 and re.search("^%s\ttls-bar\t" % mid, r.stdout, re.M), "scaleout_tls_cli_models",
           "status %d: %s %s" % (r.returncode, r.stdout[:200], r.stderr[:200]))
    r = run([CLI, "--url", url, "models"])
    report(r.returncode == 1 and r.stderr.count("\n") == 1 and "certificate" in r.stderr and "(tls)" in r.stderr,
           "scaleout_tls_unknown_ca_refused", "status %d: %s" % (r.returncode, r.stderr[:300]))

    r = run(cli + ["session", "--model", mid])
    words = r.stdout.split()
    if not report(r.returncode == 0 and len(words) >= 2, "scaleout_tls_cli_session", r.stderr[:300]):
        return
    sid, tok = words[0], words[1]
    r = run(cli + ["pose", "--session", sid, "--token", tok, "--handles", os.path.join(bar, "handles.json"),
                   "--out", os.path.join(tmp, "pose.obj")])
    report(r.returncode == 0 and r.stdout.startswith("pose ") and os.path.getsize(os.path.join(tmp, "pose.obj")) > 0,
           "scaleout_tls_cli_pose", "status %d: %s %s" % (r.returncode, r.stdout[:200], r.stderr[:300]))

    # Which replica holds the session (asked through the plain listener).
    st, obj = c.lb.json("GET", "/v1/sessions/" + sid, headers={"Authorization": "Bearer " + tok})
    serving = [x for x in c.access_lines() if "/v1/sessions/%s " % sid in x]
    port = re.search(r"upstream=127\.0\.0\.1:(\d+)", serving[-1]) if serving else None
    victim = c.by_port(int(port.group(1))) if port else None
    if not report(st == 200 and victim is not None, "scaleout_tls_session_replica_known",
                  "GET %s; access log: %s" % (st, serving[-1:])):
        return

    # A wss:// stream through nginx; its replica dies in the middle.
    nv = len(mkd.read_obj_positions(os.path.join(bar, "reference.obj"))) // 3
    frames = 90
    sp = subprocess.Popen(cli + ["stream", "--session", sid, "--token", tok, "--vertex", str(nv - 1),
                                 "--from", "0,0,0", "--to", "0,1,0", "--frames", str(frames), "--hz", "30"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Kill once the stream is open on the victim and its updates flow
    # (opening may take a while on a loaded machine or under ASan).
    deadline, flowing = time.time() + 20, False
    while time.time() < deadline and sp.poll() is None and not flowing:
        try:
            m = victim.metrics()
            flowing = m.get("meshikd_websocket_clients", 0) >= 1 and m.get("meshikd_websocket_messages_received_total", 0) >= 5
        except OSError:
            pass
        time.sleep(0.05)
    report(flowing, "scaleout_tls_wss_stream_reaches_the_replica", "no WebSocket updates on %s within 20 s" % victim.name)
    c.kill(victim.name)
    try:
        out, err = sp.communicate(timeout=40)
    except subprocess.TimeoutExpired:
        sp.kill()
        out, err = sp.communicate()
    report(sp.returncode == 0 and re.search(r"^sent %d updates, received \d+ frames, last seq %d answered" % (frames, frames),
                                            out, re.M) and "stream reconnecting" in err and "stream open" in err,
           "scaleout_tls_wss_stream_survives_replica_kill",
           "status %s, killed %s: stdout %s stderr %s" % (sp.returncode, victim.name, out[-300:], err[-400:]))
    st, obj = c.lb.json("GET", "/v1/sessions/" + sid, headers={"Authorization": "Bearer " + tok})
    report(st == 200 and isinstance(obj, dict) and any(h.get("vertex") == nv - 1 and abs(h["position"][1] - 1) < 1e-6
                                                       for h in obj.get("handles", [])),
           "scaleout_tls_stream_state_on_the_other_replica", "%s %s" % (st, str(obj)[:300]))

    r = run([LOOP, "--url", url, "--ca-file", ca, "--model", mid, "--seconds", "1.5", "--hz", "30", "--mode", "linear"])
    line = re.search(r"^engine-loop: .*frames_hz=([0-9.]+).*$", r.stdout, re.M)
    report(r.returncode == 0 and line and float(line.group(1)) > 0, "scaleout_tls_engine_loop_wss_through_nginx",
           "status %d: %s %s" % (r.returncode, r.stdout[-300:], r.stderr[-300:]))
    if line:
        print("# " + line.group(0), flush=True)

    logs = "".join(x.log() for x in c.replicas)
    report("listening on http://" in logs and "warning: WebSockets over" not in logs, "scaleout_tls_replicas_plain_behind",
           logs[-300:])
    c.close()


if __name__ == "__main__":
    mkd.run_main("test_scaleout_tls", main)
