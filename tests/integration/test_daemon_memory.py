#!/usr/bin/python3
"""meshikd's memory accounting, and the threads a solve may use.

Starts the real daemon on a generated bar (mkd.py). A session keeps only
its own state between solves: its handles, weights, pose and the small
matrix in w. The factor is shared through the cache, and the work space
belongs to the worker that ran the solve. So, checked through /metrics
and the model summary:
  - after the first solve, model, factor, session and work-space bytes
    are reported and non-zero, and the summary's factor_bytes equals one
    cache entry's;
  - twelve more sessions with distinct handle sets grow the sessions'
    bytes by twelve times one session's (to 1 %), and grow the cache by
    twelve factors; the work spaces grow by at most one more worker's
    (there are only --threads of them, whatever the session count);
  - a drag through a daemon whose solves may use two cores and one whose
    solves may use one (--solve-threads 1) give the same poses to 1e-6
    (the contract: only the order of the sums differs).
"""
import os
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402


def upload_bar(d, bar_dir):
    st, m = mkd.upload_bar(d, bar_dir)
    assert st == 201, (st, m)
    return m


def session(d, model):
    st, s = d.json("POST", "/v1/sessions", {"model": model})
    assert st == 201, (st, s)
    return s


def put(d, s, handles, seq=1):
    st, r = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": seq, "handles": handles},
                   {"Authorization": "Bearer " + s["token"]})
    assert st == 200, (st, r)
    return r


def main():
    tmp = tempfile.mkdtemp(prefix="meshikd-memory-")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar, "--segments", "40", "--ring", "12")
    handles = __import__("json").load(open(os.path.join(bar, "handles.json")))["handles"]

    d = mkd.start("--threads", "2", "--quiet")
    m = upload_bar(d, bar)
    s0 = session(d, m["id"])
    put(d, s0, handles)
    met = d.metrics()
    st, summary = d.json("GET", "/v1/models/%s" % m["id"])
    names = ["meshikd_model_bytes", "meshikd_session_bytes", "meshikd_workspace_bytes", "meshikd_cache_bytes"]
    report(all(met.get(k, 0) > 0 for k in names), "memory_gauges_reported",
           str({k: met.get(k) for k in names}))
    report(st == 200 and summary.get("factor_bytes", 0) > 0 and summary.get("session_bytes", 0) > 0
           and summary["factor_bytes"] == met["meshikd_cache_bytes"],
           "memory_model_summary_has_factor_and_session_bytes",
           "summary %s, cache %s" % ({k: summary.get(k) for k in ("memory_bytes", "factor_bytes", "session_bytes")},
                                      met.get("meshikd_cache_bytes")))
    one = summary.get("session_bytes", 0)

    # twelve more sessions, each with its own handle set (one more vertex)
    nv = m["vertices"]
    for k in range(12):
        s = session(d, m["id"])
        extra = {"vertex": (nv // 2 + 7 * k) % nv, "position": None}
        st, mesh = d.json("GET", "/v1/sessions/%s/mesh?token=%s" % (s["id"], s["token"]))
        v = extra["vertex"]
        extra["position"] = mesh["positions"][3 * v:3 * v + 3]
        put(d, s, handles + [extra])
    after = d.metrics()
    grew = after["meshikd_session_bytes"] - met["meshikd_session_bytes"]
    # each new session keeps one more handle than s0 (a few dozen bytes)
    report(abs(grew - 12 * one) <= 0.01 * 12 * one, "memory_sessions_grow_by_their_own_state",
           "grew %d bytes for 12 sessions of %d" % (grew, one))
    cache_grew = after["meshikd_cache_bytes"] - met["meshikd_cache_bytes"]
    report(cache_grew >= 11 * summary["factor_bytes"], "memory_each_handle_set_its_factor",
           "cache grew %d, one factor %d" % (cache_grew, summary["factor_bytes"]))
    ws_grew = after["meshikd_workspace_bytes"] - met["meshikd_workspace_bytes"]
    report(ws_grew <= met["meshikd_workspace_bytes"], "memory_work_spaces_do_not_grow_with_sessions",
           "work spaces %d -> %d bytes" % (met["meshikd_workspace_bytes"], after["meshikd_workspace_bytes"]))
    d.stop()

    # the same drag with solves on two cores and on one
    poses = []
    for flags in (("--threads", "1", "--solve-threads", "2"), ("--threads", "1", "--solve-threads", "1")):
        d = mkd.start(*flags, "--quiet")
        m = upload_bar(d, bar)
        s = session(d, m["id"])
        seq, got = 0, []
        for step in range(6):
            moved = [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1] + 0.02 * step,
                                                          h["position"][2]]} for h in handles]
            seq += 1
            got.append(put(d, s, moved, seq)["positions"])
        poses.append(got)
        d.stop()
    diff = max(mkd.max_rel_diff(a, b) for a, b in zip(poses[0], poses[1]))
    report(diff <= 1e-6, "memory_solve_threads_same_answers", "max relative difference %g" % diff)


if __name__ == "__main__":
    mkd.run_main("test_daemon_memory", main)
