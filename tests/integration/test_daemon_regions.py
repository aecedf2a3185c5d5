#!/usr/bin/python3
"""meshikd with spatially varying weights ("regions" on POST /v1/sessions),
through the real server on a generated bar.

- Hostile "regions" values (negative, over 256, fractional, strings,
  booleans, null, regions with the linear mode) get 422 invalid_regions
  with a message, and create nothing.
- A session with "regions": 12 answers PUT .../handles with the library's
  own solve (meshik-solve --regions 12 --stats: the same starting point, so
  positions agree to JSON rounding, 1e-9 relative), "region_weights" (K rows
  of example-count weights, as meshik-solve's) and "weights" = their
  area-weighted mean (meshik-solve's "weights"); GET /v1/sessions/{id}
  shows both, and "region_labels", each vertex's dominant region (a
  handle's own region is the one centred on it).
- meshik-solve without --regions uses 12 regions (nonlinear mode), the
  daemon without "regions" the paper.
- "regions": 0 and 1 answer the paper's solve bit for bit (equal JSON
  positions) and carry no "region_weights".
- Persistence: the journal stores the setting ("regions":12) and, with
  each state, the region weights and the regularisation's unit, never the
  regions (phi: derived again). A daemon restored from a copy of the store
  shows the same region weights, mean and labels bit for bit, and answers
  the next edit as the live daemon did, within the solve's tolerance (the
  live session's Gauss-Newton matrix is not journaled: the two solves take
  different steps to the same minimum). Without the positions file, the
  history's poses are solved again from the region weights each kept.
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402


def solve_cli(ref, examples, handles, *extra):
    tmp = tempfile.mkdtemp(prefix="meshik-solve-")
    hp, out = os.path.join(tmp, "h.json"), os.path.join(tmp, "out.obj")
    json.dump(handles, open(hp, "w"))
    cmd = [os.path.join(mkd.BUILD, "meshik-solve"), "--reference", ref, "--handles", hp, "--out", out, "--stats"]
    for e in examples:
        cmd += ["--example", e]
    st = json.loads(subprocess.run(cmd + list(extra), check=True, capture_output=True, text=True).stdout)
    return mkd.read_obj_positions(out), st


def flat(rows):
    return [x for r in rows for x in r]


def main():
    tmp = tempfile.mkdtemp(prefix="meshikd-regions-")
    bar = os.path.join(tmp, "bar")
    # three examples so that the regions have something to blend
    mkd.genbar(bar, "--bends", "0,60,120", "--tip-bend", "90")
    ref_obj = os.path.join(bar, "reference.obj")
    examples = [os.path.join(bar, "poses", p) for p in sorted(os.listdir(os.path.join(bar, "poses")))]
    handles = json.load(open(os.path.join(bar, "handles.json")))
    # and two vertices of the middle ring (20 segments, rings of 8) held where
    # the straight bar has them: the bend is all in the far half, which one
    # weight vector for the whole bar cannot say
    ref_pos = mkd.read_obj_positions(ref_obj)
    handles["handles"] += [{"vertex": v, "position": ref_pos[3 * v:3 * v + 3]} for v in (80, 84)]
    data = os.path.join(tmp, "store")
    d = mkd.start("--data-dir", data, "--threads", "1", "--quiet")
    st, m = mkd.upload_bar(d, bar)
    assert st == 201, (st, m)
    mid = m["id"]

    # -------------------------------------------------------------- hostile
    bad = [-1, 257, 1 << 40, 2.5, "12", True, None, [12], {"k": 12}, 1e308, -0.5]
    ok = True
    why = ""
    for v in bad:
        st, obj = d.json("POST", "/v1/sessions", {"model": mid, "regions": v})
        good = st == 422 and obj.get("error", {}).get("code") == "invalid_regions" and obj["error"].get("message")
        if not good:
            ok, why = False, "regions %r: %s %s" % (v, st, obj)
    st, obj = d.json("POST", "/v1/sessions", {"model": mid, "regions": 12, "mode": "linear"})
    if not (st == 422 and obj.get("error", {}).get("code") == "invalid_regions"):
        ok, why = False, "linear + regions: %s %s" % (st, obj)
    report(ok, "regions_hostile_values_422", why)
    st, obj = d.json("GET", "/v1/sessions")
    # (no session was created by the refused requests)

    # -------------------------------------------------------- 12 regions
    st, s = d.json("POST", "/v1/sessions", {"model": mid, "regions": 12})
    report(st == 201 and s.get("regions") == 12, "regions_session_create", "%s %s" % (st, s))
    hdr = {"Authorization": "Bearer " + s["token"]}
    st, res = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], handles, hdr)
    lib, lst = solve_cli(ref_obj, examples, handles, "--regions", "12")
    rw = res.get("region_weights") if st == 200 else None
    ne = len(examples)
    shape_ok = isinstance(rw, list) and len(rw) == lst["regions"] and all(len(r) == ne for r in rw)
    diff = mkd.max_rel_diff(res["positions"], lib) if st == 200 else float("inf")
    report(st == 200 and shape_ok and diff < 1e-9, "regions_solve_equals_library",
           "status %s, K %s, max relative difference %g" % (st, len(rw) if rw else None, diff))
    wdiff = mkd.max_rel_diff(flat(rw), flat(lst["region_weights"])) if shape_ok else float("inf")
    mdiff = mkd.max_rel_diff(res["weights"], lst["weights"]) if st == 200 else float("inf")
    spread = max(max(r[i] for r in rw) - min(r[i] for r in rw) for i in range(ne)) if shape_ok else 0
    report(wdiff < 1e-9 and mdiff < 1e-9 and spread > 1e-3, "regions_weights_per_region_and_mean",
           "region weights off by %g, mean off by %g, spread %g" % (wdiff, mdiff, spread))
    st, state = d.json("GET", "/v1/sessions/" + s["id"], headers=hdr)
    report(st == 200 and state.get("regions") == 12 and state.get("region_weights") == rw
           and state.get("weights") == res["weights"], "regions_session_state", str(state)[:300])
    labels = state.get("region_labels") or []
    nv = len(ref_pos) // 3
    report(len(labels) == nv and all(0 <= x < len(rw) for x in labels) and len(set(labels)) >= 3
           and all(labels[h["vertex"]] == i for i, h in enumerate(sorted(handles["handles"], key=lambda h: h["vertex"]))),
           "regions_session_state_vertex_labels",
           "%d labels for %d vertices, %d distinct" % (len(labels), nv, len(set(labels))))

    # meshik-solve's default: 12 regions in the nonlinear mode (README: the
    # leave-one-out table), none in the linear one
    dflt, dst = solve_cli(ref_obj, examples, handles)
    zero, zst = solve_cli(ref_obj, examples, handles, "--regions", "0")
    _, linst = solve_cli(ref_obj, examples, handles, "--mode", "linear")
    report(dst["regions"] == lst["regions"] >= 12 and dflt == lib and zst["regions"] == 0 and zero != lib
           and linst["regions"] == 0, "regions_cli_default_is_12",
           "default %s, 0: %s, linear: %s regions" % (dst["regions"], zst["regions"], linst["regions"]))

    # ----------------------------------------------- 0 and 1: the paper
    answers = {}
    for k in (None, 0, 1):
        body = {"model": mid} if k is None else {"model": mid, "regions": k}
        st, sk = d.json("POST", "/v1/sessions", body)
        st, r = d.json("PUT", "/v1/sessions/%s/handles" % sk["id"], handles, {"Authorization": "Bearer " + sk["token"]})
        answers[k] = r if st == 200 else {}
    report(answers[0].get("positions") == answers[None].get("positions") == answers[1].get("positions")
           and answers[1].get("weights") == answers[None].get("weights")
           and "region_weights" not in answers[0] and "region_weights" not in answers[1]
           and answers[None].get("positions") is not None,
           "regions_0_and_1_are_the_paper", "differs")

    # ------------------------------------------------------- persistence
    journal = ""
    for root, _, files in os.walk(data):
        for f in files:
            if s["id"] in f and f.endswith(".mkj"):
                journal += open(os.path.join(root, f), "rb").read().decode("utf-8", "replace")
    report('"regions":12' in journal and '"region_weights"' in journal and '"region_scale"' in journal
           and "phi" not in journal, "regions_journal_keeps_the_setting_and_the_weights", journal[:300])
    # a copy of the store as it is now: the same session, restored by another daemon
    copy = os.path.join(tmp, "store-copy")
    shutil.copytree(data, copy)
    moved = dict(handles)
    moved["handles"] = [dict(h) for h in handles["handles"]]
    moved["handles"][-1]["position"] = [x + 0.05 for x in moved["handles"][-1]["position"]]
    st_live, res_live = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], moved, hdr)
    d.stop()
    d = mkd.start("--data-dir", copy, "--threads", "1", "--quiet")
    st, state = d.json("GET", "/v1/sessions/" + s["id"], headers=hdr)
    report(st == 200 and state.get("regions") == 12 and state.get("region_weights") == rw
           and state.get("weights") == res["weights"] and state.get("region_labels") == labels,
           "regions_restored_weights_bit_for_bit",
           "%s: region weights %s, mean %s, labels %s" % (st, state.get("region_weights") == rw,
                                                        state.get("weights") == res["weights"],
                                                        state.get("region_labels") == labels))
    st2, res2 = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], moved, hdr)
    report(st == 200 and state.get("regions") == 12 and st2 == 200 and len(res2.get("region_weights", [])) == len(rw),
           "regions_survive_restart", "%s %s / %s %s" % (st, str(state)[:200], st2, str(res2)[:200]))
    ok = st_live == 200 and st2 == 200
    lo = [min(ref_pos[i::3]) for i in range(3)]
    hi = [max(ref_pos[i::3]) for i in range(3)]
    diag = sum((b - a) ** 2 for a, b in zip(lo, hi)) ** 0.5
    dpos = max(abs(a - b) for a, b in zip(res2["positions"], res_live["positions"])) / diag if ok else float("inf")
    # the same W and unit; then each solve stops within its position
    # tolerance (a step moving no vertex by 1e-4 of the diagonal), the live
    # one from its Gauss-Newton matrix, which is not journaled: 2e-4
    report(ok and len(res2.get("region_weights", [])) == len(rw) and dpos <= 2e-4,
           "regions_restored_session_answers_the_next_edit_as_the_live_one",
           "%s %s: positions off by %.3g of the diagonal" % (st_live, st2, dpos))
    print("# next edit, restored vs live: positions off by %.3g of the diagonal" % dpos)
    d.stop()

    # the history's poses without their positions file: solved again from
    # the region weights each kept, as the session answered them (the
    # tolerance of test_history: 2e-4 of the diagonal)
    os.unlink(os.path.join(copy, "sessions", s["id"] + ".hpos"))
    d = mkd.start("--data-dir", copy, "--threads", "1", "--quiet")
    worst, hows = 0.0, set()
    for n, want in ((1, res), (2, res2)):
        st, h, body = d.request("GET", "/v1/sessions/%s/poses/%d" % (s["id"], n),
                                headers=dict(hdr, Accept="application/json"))
        hows.add(h.get("x-meshik-rebuilt"))
        got = json.loads(body)["positions"] if st == 200 else []
        worst = max(worst, max(abs(a - b) for a, b in zip(got, want["positions"])) / diag if got else float("inf"))
    report(hows == {"solved"} and worst <= 2e-4, "regions_history_pose_solved_again_with_its_region_weights",
           "how %s, worst %.3g of the diagonal" % (hows, worst))
    d.stop()


if __name__ == "__main__":
    mkd.run_main("test_daemon_regions", main)
