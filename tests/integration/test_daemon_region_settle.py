#!/usr/bin/python3
"""A region drag settles when it stops, through the real server.

A region drag frame may stop short of the region weights' optimum (the
solver's region_drag_lag: one solve a frame) and answer "converged": false;
the next frame takes the rest. When no next frame comes, meshikd solves the
same handles once more, to convergence, and publishes that pose (pose + 1):
the pose a client keeps after a drag is the converged one.

- A 12-region session on a generated bent bar, dragged by its tip ring over
  HTTP until an answer says "converged": false; then nothing more is sent.
- Within 10 s the session's pose is one further, its positions are the
  cold library solve of the same handles (meshik-solve --regions 12) to
  1e-3 of the bar's diagonal (both are converged to the solver's position
  tolerance, 1e-4 of it, from different starts), and closer to it than the
  unconverged frame was. No second settle follows (the pose stays).
- A paper session dragged the same way never adds a pose by itself.
"""
import json
import math
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402


def cold_solve(bar, handles):
    tmp = tempfile.mkdtemp(prefix="meshik-settle-")
    hp, out = os.path.join(tmp, "h.json"), os.path.join(tmp, "out.obj")
    json.dump(handles, open(hp, "w"))
    cmd = [os.path.join(mkd.BUILD, "meshik-solve"), "--reference", os.path.join(bar, "reference.obj"),
           "--handles", hp, "--out", out, "--regions", "12"]
    for p in sorted(os.listdir(os.path.join(bar, "poses"))):
        cmd += ["--example", os.path.join(bar, "poses", p)]
    subprocess.run(cmd, check=True, capture_output=True)
    return mkd.read_obj_positions(out)


def max_dist(a, b):
    return max(math.dist(a[i:i + 3], b[i:i + 3]) for i in range(0, len(a), 3))


def drag(d, sid, hdr, handles, step):
    """Moves the tip ring up by step a frame until an answer is unconverged
    (at most 30 frames): (that answer, its handles), or (None, handles)."""
    tip = handles["handles"][8:]
    for _ in range(30):
        for h in tip:
            h["position"][1] += step
        st, res = d.json("PUT", "/v1/sessions/%s/handles" % sid, handles, hdr)
        if st != 200:
            raise RuntimeError("PUT handles: %s %s" % (st, res))
        if not res["converged"]:
            return res, handles
    return None, handles


def pose_after(d, sid, hdr, want, seconds):
    """The session's pose once it reaches want (or the last seen)."""
    end = time.time() + seconds
    while True:
        st, mesh = d.json("GET", "/v1/sessions/%s/mesh" % sid, headers=hdr)
        if st == 200 and mesh["pose"] >= want or time.time() > end:
            return mesh
        time.sleep(0.05)


def main():
    tmp = tempfile.mkdtemp(prefix="meshikd-settle-")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar, "--bends", "0,60,120", "--tip-bend", "90")
    ref = mkd.read_obj_positions(os.path.join(bar, "reference.obj"))
    lo = [min(ref[r::3]) for r in range(3)]
    hi = [max(ref[r::3]) for r in range(3)]
    diag = math.dist(lo, hi)
    d = mkd.start("--threads", "1", "--quiet")
    st, m = mkd.upload_bar(d, bar)
    assert st == 201, (st, m)

    st, s = d.json("POST", "/v1/sessions", {"model": m["id"], "regions": 12})
    hdr = {"Authorization": "Bearer " + s["token"]}
    handles = json.load(open(os.path.join(bar, "handles.json")))
    st, res = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], handles, hdr)
    lagged, handles = drag(d, s["id"], hdr, handles, 0.04 * diag)
    report(lagged is not None, "region_drag_has_an_unconverged_frame",
           "30 frames of 4 % of the diagonal, every one converged")
    if lagged is not None:
        settled = pose_after(d, s["id"], hdr, lagged["pose"] + 1, 10)
        cold = cold_solve(bar, handles)
        e_settled = max_dist(settled["positions"], cold) / diag
        e_lagged = max_dist(lagged["positions"], cold) / diag
        report(settled["pose"] == lagged["pose"] + 1 and e_settled <= 1e-3 and e_settled < e_lagged,
               "region_drag_settles_to_the_converged_pose",
               "pose %s after the unconverged %s; from the cold solve %.3g of the diagonal (unconverged %.3g)"
               % (settled["pose"], lagged["pose"], e_settled, e_lagged))
        time.sleep(0.5)
        st, again = d.json("GET", "/v1/sessions/%s/mesh" % s["id"], headers=hdr)
        report(st == 200 and again["pose"] == settled["pose"], "region_settle_happens_once",
               "pose %s, then %s" % (settled["pose"], again.get("pose")))

    st, p = d.json("POST", "/v1/sessions", {"model": m["id"]})
    phdr = {"Authorization": "Bearer " + p["token"]}
    handles = json.load(open(os.path.join(bar, "handles.json")))
    d.json("PUT", "/v1/sessions/%s/handles" % p["id"], handles, phdr)
    for h in handles["handles"][8:]:
        h["position"][1] += 0.04 * diag
    st, res = d.json("PUT", "/v1/sessions/%s/handles" % p["id"], handles, phdr)
    time.sleep(0.5)
    st, mesh = d.json("GET", "/v1/sessions/%s/mesh" % p["id"], headers=phdr)
    report(st == 200 and mesh["pose"] == res["pose"], "paper_session_adds_no_pose_by_itself",
           "answered pose %s, now %s" % (res.get("pose"), mesh.get("pose")))
    d.stop()


if __name__ == "__main__":
    mkd.run_main("test_daemon_region_settle", main)
