#!/usr/bin/python3
"""meshikd's reduced mode ("mode": "reduced", Der, Sumner, Popovic 2006)
through the real daemon, on a bar the project generates (mkd.py):
  - a reduced session's answer is the library's own (meshik-solve --mode
    reduced with the same B) to 1e-9: the daemon adds nothing to the math;
  - its handles are met (hard constraints on the subspace: to 1e-9 of the
    size) during a drag, and the float32 answer is the JSON one rounded;
  - the reduced model is built once per (model, B), on the first solve, and
    shared: /metrics counts the builds, and the model summary and /metrics
    report its build time and fit error;
  - hostile "bones" get 422 invalid_bones, and the daemon stays healthy;
  - under --data-dir a killed daemon brings a reduced session back (mode,
    B, pose), and its next answer is an unkilled twin's, to the position
    tolerance.
"""
import json
import os
import struct
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402

BONES = 6


def upload_bar(d, bar_dir):
    st, m = mkd.upload_bar(d, bar_dir)
    assert st == 201, (st, m)
    return m


def put(d, s, handles, seq, accept=None):
    h = {"Authorization": "Bearer " + s["token"]}
    if accept:
        h["Accept"] = accept
        st, hd, body = d.request("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": seq, "handles": handles}, h)
        return st, hd, body
    return d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": seq, "handles": handles}, h)


def handle_error(pos, handles):
    return max(max(abs(pos[3 * h["vertex"] + c] - h["position"][c]) for c in range(3)) for h in handles)


def library_reduced(bar, handles, bones):
    """meshik-solve --mode reduced --bones B (mkd.library_solve has no --bones)."""
    import subprocess
    tmp = tempfile.mkdtemp(prefix="meshik-solve-")
    hp, out = os.path.join(tmp, "h.json"), os.path.join(tmp, "out.obj")
    json.dump({"handles": handles}, open(hp, "w"))
    cmd = [os.path.join(mkd.BUILD, "meshik-solve"), "--reference", os.path.join(bar, "reference.obj"),
           "--handles", hp, "--out", out, "--mode", "reduced", "--bones", str(bones)]
    for p in sorted(os.listdir(os.path.join(bar, "poses"))):
        cmd += ["--example", os.path.join(bar, "poses", p)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return mkd.read_obj_positions(out)


def hostile_bones(d, model):
    cases = [("zero", {"bones": 0}), ("negative", {"bones": -3}), ("fraction", {"bones": 2.5}),
             ("string", {"bones": "12"}), ("over_cap", {"bones": 129}), ("huge", {"bones": 1e308}),
             ("bool", {"bones": True}), ("null", {"bones": None}), ("array", {"bones": [4]}),
             ("with_linear", {"bones": 4, "mode": "linear"}), ("with_default_mode", {"bones": 4}),
             ("reduced_soft", {"soft_weight": 1.0})]
    for name, extra in cases:
        body = {"model": model, "mode": "reduced"}
        body.update(extra)
        if name in ("with_linear", "with_default_mode"):
            body.pop("mode")
            if "mode" in extra:
                body["mode"] = extra["mode"]
        st, r = d.json("POST", "/v1/sessions", body)
        err = r.get("error", {}) if isinstance(r, dict) else {}
        report(st == 422 and err.get("code") == "invalid_bones" and err.get("message"),
               "reduced_bones_" + name + "_422", "%s -> %s %s" % (json.dumps(body), st, r))


def main():
    tmp = tempfile.mkdtemp(prefix="meshikd-reduced-")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar, "--segments", "24", "--ring", "8", "--bends", "0,60,-60,90")
    handles = json.load(open(os.path.join(bar, "handles.json")))["handles"]
    diag = 10.0  # the bar's length bounds its size

    d = mkd.start("--threads", "2", "--quiet")
    m = upload_bar(d, bar)
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"], "mode": "reduced", "bones": BONES})
    report(st == 201 and s.get("mode") == "reduced" and s.get("bones") == BONES, "reduced_session_created",
           "%s %s" % (st, s))
    st, r = put(d, s, handles, 1)
    lib = library_reduced(bar, handles, BONES)
    report(st == 200 and mkd.max_rel_diff(r["positions"], lib) <= 1e-9, "reduced_daemon_equals_library",
           "%s, max relative difference %g" % (st, mkd.max_rel_diff(r.get("positions", []), lib)))
    report(st == 200 and handle_error(r["positions"], handles) <= 1e-9 * diag, "reduced_handles_met",
           "off by %g" % handle_error(r.get("positions", [0] * 3 * m["vertices"]), handles))

    # a drag: every frame meets its handles; float32 answers are the JSON ones rounded
    worst, seq, fr = 0.0, 1, None
    for k in range(1, 7):
        # the tip ring moves as one (a ring is flat: one bone's affine map can
        # move it rigidly, not one of its vertices alone, see PROTOCOL.md)
        moved = [{"vertex": h["vertex"], "position": [h["position"][0] - 0.05 * k, h["position"][1] + 0.08 * k,
                                                       h["position"][2]] if h["position"][0] > 5 else h["position"]}
                 for h in handles]
        seq += 1
        st, fr = put(d, s, moved, seq)
        if st != 200:
            worst = float("inf")
            break
        worst = max(worst, handle_error(fr["positions"], moved))
    report(worst <= 1e-9 * diag, "reduced_drag_handles_met", "off by %g" % worst)
    st, hd, body = put(d, s, moved, seq + 1, "application/octet-stream")
    f32 = struct.unpack("<%df" % (len(body) // 4), body) if st == 200 else []
    stm, mesh = d.json("GET", "/v1/sessions/%s/mesh?token=%s" % (s["id"], s["token"]))
    # float32 rounding: half an ulp, 2^-24 of the value
    off = max((abs(a - b) / max(abs(b), 1e-30) for a, b in zip(f32, mesh["positions"])), default=1) if stm == 200 else 1
    report(st == 200 and len(f32) == 3 * m["vertices"] and hd.get("x-meshik-factor") == "reused" and off <= 2 ** -24,
           "reduced_float32_answer", "%s %s %d values, relative rounding %g" % (st, hd.get("x-meshik-factor"),
                                                                               len(f32), off))

    # built once per (model, B), shared; reported in the summary and /metrics
    st2, s2 = d.json("POST", "/v1/sessions", {"model": m["id"], "mode": "reduced", "bones": BONES})
    put(d, s2, handles, 1)
    met = d.metrics()
    report(met.get("meshikd_reduced_builds_total") == 1, "reduced_built_once_per_model_and_b",
           "builds %s" % met.get("meshikd_reduced_builds_total"))
    st3, s3 = d.json("POST", "/v1/sessions", {"model": m["id"], "mode": "reduced"})
    put(d, s3, handles, 1)
    st, summary = d.json("GET", "/v1/models/%s" % m["id"])
    red = {x["bones"]: x for x in summary.get("reduced", [])}
    met = d.metrics()
    key = 'meshikd_reduced_build_ms{model="%s",bones="%d"}' % (m["id"], BONES)
    report(st == 200 and set(red) == {BONES, 60} and red[BONES]["build_ms"] > 0 and
           0 <= red[BONES]["fit_error"] < 0.05 and red[BONES]["bones_kept"] <= BONES and
           met.get("meshikd_reduced_builds_total") == 2 and met.get(key, 0) > 0 and
           ('meshikd_reduced_fit_error{model="%s",bones="60"}' % m["id"]) in met,
           "reduced_summary_and_metrics", "summary %s, metrics %s" % (summary.get("reduced"),
                                                                     {k: v for k, v in met.items() if "reduced" in k}))
    hostile_bones(d, m["id"])
    report(d.healthy(), "reduced_daemon_healthy_after_bad_bones", "")
    d.stop()

    # persistence: a killed daemon brings the reduced session back
    data = os.path.join(tmp, "data")
    d = mkd.start("--data-dir", data, "--quiet")
    m = upload_bar(d, bar)
    st, s = d.json("POST", "/v1/sessions", {"model": m["id"], "mode": "reduced", "bones": BONES})
    put(d, s, handles, 1)
    moved = [dict(h) for h in handles]
    moved[-1]["position"] = [moved[-1]["position"][0] - 0.2, moved[-1]["position"][1] + 0.3, moved[-1]["position"][2]]
    st, before = put(d, s, moved, 2)
    # a twin with the same history, not killed in between
    st, twin = d.json("POST", "/v1/sessions", {"model": m["id"], "mode": "reduced", "bones": BONES})
    put(d, twin, handles, 1)
    put(d, twin, moved, 2)
    again = [dict(h) for h in moved]
    again[-1]["position"] = [again[-1]["position"][0] - 0.1, again[-1]["position"][1] + 0.1, again[-1]["position"][2]]
    st, expect = put(d, twin, again, 3)
    d.kill9()
    d = d.restart()
    st, got = d.json("GET", "/v1/sessions/%s?token=%s" % (s["id"], s["token"]))
    st2, mesh = d.json("GET", "/v1/sessions/%s/mesh?token=%s" % (s["id"], s["token"]))
    report(st == 200 and got.get("mode") == "reduced" and got.get("bones") == BONES and st2 == 200 and
           mesh["positions"] == before["positions"], "reduced_restored_after_kill",
           "%s %s, mesh %s" % (st, {k: got.get(k) for k in ("mode", "bones")} if isinstance(got, dict) else got, st2))
    st, after = put(d, s, again, 3)
    diff = mkd.max_rel_diff(after.get("positions", []), expect["positions"]) if st == 200 else float("inf")
    # the restored solver starts from the journaled weights, as the twin's
    # from its own; it sets the handle set up anew, so it converges further
    # (a new handle set goes to 1e-3 of the tolerance): the two agree to the
    # position tolerance, 1e-4 of the size (max_rel_diff divides by ~10)
    report(st == 200 and diff * 10 <= 1e-4 * diag, "reduced_restored_session_answers_as_unkilled",
           "%s, max relative difference %g" % (st, diff))
    d.stop()


if __name__ == "__main__":
    mkd.run_main("test_daemon_reduced", main)
