#!/usr/bin/python3
"""meshikd over HTTP: every endpoint, every error path, equality with the
library's own solve, the shared factor cache, eviction, and 16 concurrent
clients over 4 sessions.

Starts the real daemon on ephemeral loopback ports (tests/integration/
daemon_util/mkd.py); every daemon is stopped at exit, even on failure.
Tolerances: JSON positions carry 17 significant digits, so the daemon's
answer and meshik-solve's OBJ (also %.17g) of the same solve agree to
rounding (1e-9 relative is asserted; 1e-6 is the contract); float32
answers agree to float32 rounding (2^-24 relative to the coordinate, 1e-6
of the bounding size asserted).
"""
import json
import os
import random
import struct
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "daemon_util"))
import mkd  # noqa: E402
from mkd import report  # noqa: E402


def err_ok(st, obj, want_status, want_code):
    return (st == want_status and isinstance(obj, dict) and isinstance(obj.get("error"), dict)
            and obj["error"].get("code") == want_code and isinstance(obj["error"].get("message"), str)
            and obj["error"]["message"] != "")


def check_err(name, st, obj, want_status, want_code):
    report(err_ok(st, obj, want_status, want_code), name,
           "got %s %s, want %s %s" % (st, json.dumps(obj)[:200], want_status, want_code))


def new_session(d, model, mode="nonlinear"):
    st, s = d.json("POST", "/v1/sessions", {"model": model, "mode": mode})
    assert st == 201, (st, s)
    return s


def auth(s):
    return {"Authorization": "Bearer " + s["token"]}


def main():
    tmp = tempfile.mkdtemp(prefix="meshikd-http-")
    bar = os.path.join(tmp, "bar")
    mkd.genbar(bar)
    ref_obj = os.path.join(bar, "reference.obj")
    examples = [os.path.join(bar, "poses", p) for p in sorted(os.listdir(os.path.join(bar, "poses")))]
    handles = json.load(open(os.path.join(bar, "handles.json")))
    ref_pos = mkd.read_obj_positions(ref_obj)
    nv = len(ref_pos) // 3

    d = mkd.start("--max-body-mb", "2", "--max-vertices", "5000", "--max-examples", "4",
                  "--max-sessions", "40", "--max-models", "8", "--threads", "2", "--quiet")
    # ------------------------------------------------------------------ basics
    st, obj = d.json("GET", "/healthz")
    report(st == 200 and obj == {"status": "ok"}, "http_healthz", "%s %s" % (st, obj))
    st, m = mkd.upload_bar(d, bar)
    report(st == 201 and m["vertices"] == nv and m["examples"] == len(examples) and m["components"] == 1
           and m["triangles"] > 0 and m["preprocess_ms"] >= 0, "http_upload_multipart_obj", "%s %s" % (st, m))
    mid = m["id"]
    st, lst = d.json("GET", "/v1/models")
    report(st == 200 and any(x["id"] == mid for x in lst["models"]), "http_models_list", "%s %s" % (st, lst))
    st, one = d.json("GET", "/v1/models/" + mid)
    report(st == 200 and one["id"] == mid and one["name"] == "bar", "http_model_get", "%s %s" % (st, one))
    st, mesh = d.json("GET", "/v1/models/%s/mesh" % mid)
    report(st == 200 and len(mesh["positions"]) == 3 * nv and mkd.max_rel_diff(mesh["positions"], ref_pos) < 1e-12
           and len(mesh["triangles"]) == 3 * m["triangles"], "http_model_mesh", "%s" % st)

    s = new_session(d, mid)
    report(len(s["token"]) >= 32 and s["model"] == mid and s["mode"] == "nonlinear", "http_session_create", str(s))
    before = d.metrics()
    st, res = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], dict(handles, seq=7), auth(s))
    lib = mkd.library_solve(ref_obj, examples, handles)
    diff = mkd.max_rel_diff(res["positions"], lib) if st == 200 else float("inf")
    report(st == 200 and res["seq"] == 7 and res["pose"] == 1 and diff < 1e-9 and res["factor"] == "full"
           and len(res["weights"]) == len(examples),
           "http_solve_equals_library", "status %s, max relative difference %g" % (st, diff))
    # float32
    st, h, raw = d.request("PUT", "/v1/sessions/%s/handles" % s["id"], dict(handles, seq=8),
                           dict(auth(s), Accept="application/octet-stream"))
    f32 = list(struct.unpack("<%df" % (len(raw) // 4), raw)) if st == 200 else []
    diff = mkd.max_rel_diff(f32, lib)
    report(st == 200 and len(raw) == 12 * nv and h.get("x-meshik-seq") == "8" and h.get("x-meshik-pose") == "2"
           and len(h.get("x-meshik-weights", "").split(",")) == len(examples) and diff < 1e-6,
           "http_solve_float32", "status %s len %d diff %g headers %s" % (st, len(raw), diff, h))
    st, cur = d.json("GET", "/v1/sessions/%s/mesh" % s["id"], headers=auth(s))
    report(st == 200 and cur["pose"] == 2 and mkd.max_rel_diff(cur["positions"], lib) < 1e-6,
           "http_session_mesh_json", "%s" % st)
    st, h, raw = d.request("GET", "/v1/sessions/%s/mesh?token=%s" % (s["id"], s["token"]),
                           headers={"Accept": "application/octet-stream"})
    report(st == 200 and len(raw) == 12 * nv, "http_session_mesh_float32_query_token", "%s %d" % (st, len(raw)))
    st, state = d.json("GET", "/v1/sessions/" + s["id"], headers=auth(s))
    report(st == 200 and state["pose"] == 2 and len(state["handles"]) == len(handles["handles"])
           and state["handles"][0]["owner"] == "http" and state["clients"] == [], "http_session_get", str(state)[:200])

    # A second session with the same handle set shares the factorization.
    s2 = new_session(d, mid)
    st, res2 = d.json("PUT", "/v1/sessions/%s/handles" % s2["id"], dict(handles, seq=1), auth(s2))
    after = d.metrics()
    dm = after["meshikd_cache_misses_total"] - before["meshikd_cache_misses_total"]
    dh = after["meshikd_cache_hits_total"] - before["meshikd_cache_hits_total"]
    full = after['meshikd_factorizations_total{kind="full"}'] - before['meshikd_factorizations_total{kind="full"}']
    report(st == 200 and res2["factor"] == "cached" and dm == 1 and dh == 1 and full == 1
           and mkd.max_rel_diff(res2["positions"], lib) < 1e-9,
           "http_two_sessions_share_factor", "factor %s, misses +%d hits +%d full +%d" % (res2.get("factor"), dm, dh, full))

    # JSON upload of the same model gives the same solve.
    tri = mesh["triangles"]
    exs = [{"positions": mkd.read_obj_positions(e)} for e in examples]
    st, mj = d.json("POST", "/v1/models", {"name": "bar-json", "reference": {"positions": ref_pos, "triangles": tri},
                                           "examples": exs})
    report(st == 201 and mj["vertices"] == nv, "http_upload_json", "%s %s" % (st, mj))
    sj = new_session(d, mj["id"])
    st, rj = d.json("PUT", "/v1/sessions/%s/handles" % sj["id"], handles, auth(sj))
    report(st == 200 and mkd.max_rel_diff(rj["positions"], lib) < 1e-9, "http_json_model_solve_equals_library", str(st))
    # OFF upload of the reference (OBJ examples) is the same model again.
    off = "OFF\n%d %d 0\n" % (nv, len(tri) // 3) + "".join("%.17g %.17g %.17g\n" % tuple(ref_pos[3 * i:3 * i + 3]) for i in range(nv)) \
        + "".join("3 %d %d %d\n" % tuple(tri[3 * i:3 * i + 3]) for i in range(len(tri) // 3))
    body, ctype = mkd.multipart([("reference", "ref.off", None, off.encode())] +
                                [("example", "e%d.obj" % i, None, open(e, "rb").read()) for i, e in enumerate(examples)])
    st, mo = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    report(st == 201 and mo["vertices"] == nv, "http_upload_off_reference", "%s %s" % (st, mo))
    if st == 201:
        d.request("DELETE", "/v1/models/" + mo["id"])

    # linear mode session works and differs from nonlinear
    sl = new_session(d, mid, "linear")
    st, rl = d.json("PUT", "/v1/sessions/%s/handles" % sl["id"], handles, auth(sl))
    libl = mkd.library_solve(ref_obj, examples, handles, mode="linear")
    report(st == 200 and mkd.max_rel_diff(rl["positions"], libl) < 1e-9, "http_linear_solve_equals_library", str(st))

    # soft handles: a session with soft_weight equals the library's --soft-weight solve
    st, ss = d.json("POST", "/v1/sessions", {"model": mid, "soft_weight": 50})
    st, rs = d.json("PUT", "/v1/sessions/%s/handles" % ss["id"], handles, auth(ss))
    libs = mkd.library_solve(ref_obj, examples, handles, soft_weight=50)
    report(st == 200 and ss["soft_weight"] == 50 and mkd.max_rel_diff(rs["positions"], libs) < 1e-9
           and mkd.max_rel_diff(rs["positions"], lib) > 1e-9, "http_soft_weight_solve_equals_library", str(st))

    # ------------------------------------------------------------------ errors
    sid = s["id"]
    hp = "/v1/sessions/%s/handles" % sid
    st, obj = d.json("POST", "/v1/models", "{not json", {"Content-Type": "application/json"})
    check_err("http_err_malformed_json", st, obj, 400, "invalid_json")
    st, obj = d.json("POST", "/v1/models", {"reference": {"positions": "abc", "triangles": [0, 1, 2]}})
    check_err("http_err_wrong_types", st, obj, 400, "bad_request")
    st, obj = d.json("POST", "/v1/models", {"reference": {"positions": [0, 0, 0, 1, 0, 0, 0, 1, 0], "triangles": [0, 1, 5]}})
    check_err("http_err_triangle_out_of_range", st, obj, 422, "invalid_mesh")
    st, obj = d.json("POST", "/v1/models", {"reference": {"positions": [0, 0, 0, 1, 0, 0, 2, 0, 0], "triangles": [0, 1, 2]}})
    check_err("http_err_degenerate_triangle", st, obj, 422, "invalid_mesh")
    st, obj = d.json("POST", "/v1/models", '{"reference":{"positions":[0,0,0,1e999,0,0,0,1,0],"triangles":[0,1,2]}}',
                     {"Content-Type": "application/json"})
    check_err("http_err_infinite_coordinate", st, obj, 422, "invalid_mesh")
    st, obj = d.json("POST", "/v1/models", '{"reference":{"positions":[0,0,0,NaN,0,0,0,1,0],"triangles":[0,1,2]}}',
                     {"Content-Type": "application/json"})
    check_err("http_err_nan_literal", st, obj, 400, "invalid_json")
    st, obj = d.json("POST", "/v1/models", {"reference": {"positions": [0, 0, 0, 1, 0, 0, 0, 1, 0], "triangles": [0, 1, 2]},
                                            "examples": [{"positions": [0, 0, 0, 1, 0, 0]}]})
    check_err("http_err_example_vertex_count", st, obj, 422, "mismatch")
    for nm, txt, code in [("http_err_bad_obj_syntax", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "invalid_mesh"),
                          ("http_err_obj_nan", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "invalid_mesh"),
                          ("http_err_obj_index_range", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "invalid_mesh"),
                          ("http_err_obj_no_faces", "v 0 0 0\n", "invalid_mesh"),
                          ("http_err_obj_degenerate", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 1 2\n", "invalid_mesh")]:
        body, ctype = mkd.multipart([("reference", "r.obj", None, txt.encode())])
        st, obj = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
        check_err(nm, st, obj, 422, code)
    body, ctype = mkd.multipart([("reference", "r.obj", None, open(ref_obj, "rb").read()),
                                 ("example", "e.obj", None, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")])
    st, obj = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    check_err("http_err_multipart_example_mismatch", st, obj, 422, "mismatch")
    st, obj = d.json("POST", "/v1/models", b"--x\r\nbroken", {"Content-Type": "multipart/form-data; boundary=x"})
    check_err("http_err_broken_multipart", st, obj, 400, "bad_request")
    st, obj = d.json("POST", "/v1/models", b"abc", {"Content-Type": "multipart/form-data"})
    check_err("http_err_multipart_no_boundary", st, obj, 400, "bad_request")
    st, obj = d.json("POST", "/v1/models", b"abc", {"Content-Type": "text/csv"})
    check_err("http_err_unsupported_media_type", st, obj, 415, "unsupported_media_type")
    # over --max-vertices 5000
    big = "".join("v %d 0 %d\n" % (i, i % 7) for i in range(5001)) + "f 1 2 8\n"
    body, ctype = mkd.multipart([("reference", "big.obj", None, big.encode())])
    st, obj = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    check_err("http_err_too_many_vertices", st, obj, 422, "limit_exceeded")
    st, obj = d.json("POST", "/v1/models", {"reference": {"positions": [0, 0, 0, 1, 0, 0, 0, 1, 0], "triangles": [0, 1, 2]},
                                            "examples": [{"positions": [0, 0, 0, 1, 0, 0, 0, 1, 0]}] * 5})
    check_err("http_err_too_many_examples", st, obj, 422, "limit_exceeded")
    # body over --max-body-mb 2: Content-Length refused up front
    # (raw sockets: the server answers before the body is sent, and closes)
    st, obj = d.raw(b"POST /v1/models HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                    b"Content-Length: %d\r\n\r\n" % (3 * 1024 * 1024), b"x" * 1000)
    check_err("http_err_body_too_large", st, obj, 413, "payload_too_large")
    # a chunked body that grows over the cap is cut off when it does
    chunk = b"x" * 65536
    body = b"".join(b"%x\r\n%s\r\n" % (len(chunk), chunk) for _ in range(40)) + b"0\r\n\r\n"
    st, obj = d.raw(("PUT %s HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer %s\r\nContent-Type: application/json\r\n"
                     "Transfer-Encoding: chunked\r\n\r\n" % (hp, s["token"])).encode(), body)
    check_err("http_err_chunked_body_too_large", st, obj, 413, "payload_too_large")
    # unknown ids and paths
    st, obj = d.json("GET", "/v1/models/m999")
    check_err("http_err_unknown_model", st, obj, 404, "not_found")
    st, obj = d.json("DELETE", "/v1/models/m999")
    check_err("http_err_delete_unknown_model", st, obj, 404, "not_found")
    st, obj = d.json("POST", "/v1/sessions", {"model": "m999"})
    check_err("http_err_session_unknown_model", st, obj, 404, "not_found")
    st, obj = d.json("POST", "/v1/sessions", {"model": mid, "mode": "sideways"})
    check_err("http_err_session_bad_mode", st, obj, 400, "bad_request")
    st, obj = d.json("POST", "/v1/sessions", {"model": mid, "soft_weight": -1})
    check_err("http_err_session_bad_soft_weight", st, obj, 400, "bad_request")
    st, obj = d.json("GET", "/v1/sessions/s999", headers=auth(s))
    check_err("http_err_unknown_session", st, obj, 404, "not_found")
    st, obj = d.json("GET", "/v1/nothing/here")
    check_err("http_err_unknown_path", st, obj, 404, "not_found")
    st, obj = d.json("GET", "/web/../../etc/passwd")
    report(st == 404, "http_err_static_traversal", str(st))
    # tokens
    st, obj = d.json("PUT", hp, handles, {"Authorization": "Bearer " + "0" * 32})
    check_err("http_err_wrong_token", st, obj, 401, "unauthorized")
    st, obj = d.json("GET", "/v1/sessions/" + sid)
    check_err("http_err_missing_token", st, obj, 401, "unauthorized")
    st, obj = d.json("GET", "/v1/sessions/%s?token=%s" % (sid, s2["token"]))
    check_err("http_err_other_sessions_token", st, obj, 401, "unauthorized")
    # bad handles
    st, obj = d.json("PUT", hp, {"handles": [{"vertex": nv + 5, "position": [0, 0, 0]}]}, auth(s))
    check_err("http_err_handle_out_of_range", st, obj, 422, "invalid_handles")
    st, obj = d.json("PUT", hp, {"handles": [{"vertex": 1, "position": [0, 0, 0]}, {"vertex": 1, "position": [1, 0, 0]}]}, auth(s))
    check_err("http_err_handle_duplicate", st, obj, 422, "invalid_handles")
    st, obj = d.json("PUT", hp, '{"handles":[{"vertex":1,"position":[1e999,0,0]}]}', dict(auth(s), **{"Content-Type": "application/json"}))
    check_err("http_err_handle_not_finite", st, obj, 422, "invalid_handles")
    st, obj = d.json("PUT", hp, {"handles": []}, auth(s))
    check_err("http_err_handles_empty", st, obj, 422, "invalid_handles")
    st, obj = d.json("PUT", hp, {"handles": {"vertex": 1}}, auth(s))
    check_err("http_err_handles_not_array", st, obj, 400, "bad_request")
    st, obj = d.json("PUT", hp, {"handles": [{"vertex": 1, "position": [0, 0]}]}, auth(s))
    check_err("http_err_handle_position_short", st, obj, 400, "bad_request")
    st, obj = d.json("PUT", hp, {"handles": [{"vertex": "1", "position": [0, 0, 0]}]}, auth(s))
    check_err("http_err_handle_vertex_type", st, obj, 400, "bad_request")
    st, obj = d.json("PUT", hp, {"seq": -1, "handles": handles["handles"]}, auth(s))
    check_err("http_err_handles_bad_seq", st, obj, 400, "bad_request")
    st, obj = d.json("PUT", hp, "[1,2", dict(auth(s), **{"Content-Type": "application/json"}))
    check_err("http_err_handles_malformed_json", st, obj, 400, "invalid_json")
    st, obj = d.json("PUT", hp, handles, dict(auth(s), Accept="text/html"))
    check_err("http_err_not_acceptable", st, obj, 406, "not_acceptable")
    st, obj = d.json("DELETE", "/v1/sessions")
    check_err("http_err_method_not_allowed", st, obj, 405, "method_not_allowed")
    st, obj = d.json("PATCH", "/v1/models/" + mid)
    check_err("http_err_method_not_allowed_model", st, obj, 405, "method_not_allowed")
    st, cur2 = d.json("GET", "/v1/sessions/%s/mesh" % sid, headers=auth(s))
    report(st == 200 and cur2["pose"] == 2 and cur2["positions"] == cur["positions"],
           "http_bad_requests_leave_session_pose", "pose %s" % cur2.get("pose"))

    # Hostile bodies: random truncations and byte flips of a valid multipart
    # upload and of a handle update; every answer is a status with the JSON
    # error body (or a success), and the daemon stays up.
    rnd = random.Random(1234)
    body, ctype = mkd.multipart([("name", None, None, b"fz"), ("reference", "r.obj", None, open(ref_obj, "rb").read()),
                                 ("example", "e.obj", None, open(examples[0], "rb").read())])
    hbody = json.dumps(dict(handles, seq=3)).encode()
    bad = []
    for i in range(150):
        src, path, hd = (body, "/v1/models", {"Content-Type": ctype}) if i % 2 == 0 else \
            (hbody, hp, dict(auth(s), **{"Content-Type": "application/json"}))
        b = bytearray(src)
        kind = rnd.randrange(3)
        if kind == 0:
            b = b[:rnd.randrange(len(b))]
        else:
            for _ in range(rnd.randrange(1, 8)):
                b[rnd.randrange(len(b))] = rnd.randrange(256)
        st, obj = d.json("PUT" if path == hp else "POST", path, bytes(b), hd)
        if st not in (200, 201) and not (isinstance(obj, dict) and "error" in obj and st in (400, 404, 413, 415, 422, 503)):
            bad.append((i, st, obj))
        if st == 201:
            d.request("DELETE", "/v1/models/" + obj["id"])
    report(not bad and d.healthy(), "http_hostile_bodies", "%d bad answers: %s" % (len(bad), bad[:3]))

    # A solve that fails inside the solver (a component without a handle)
    # leaves the previous pose: a model of two separate triangles.
    two = {"name": "two", "reference": {"positions": [0, 0, 0, 1, 0, 0, 0, 1, 0, 5, 0, 0, 6, 0, 0, 5, 1, 0],
                                        "triangles": [0, 1, 2, 3, 4, 5]}}
    st, m2 = d.json("POST", "/v1/models", two)
    report(st == 201 and m2["components"] == 2, "http_two_component_model", "%s %s" % (st, m2))
    s3 = new_session(d, m2["id"])
    good = {"handles": [{"vertex": 0, "position": [0, 0, 0.5]}, {"vertex": 3, "position": [5, 0, 0]}]}
    st, g = d.json("PUT", "/v1/sessions/%s/handles" % s3["id"], good, auth(s3))
    st2, obj = d.json("PUT", "/v1/sessions/%s/handles" % s3["id"], {"handles": [{"vertex": 0, "position": [9, 9, 9]}]}, auth(s3))
    st3, cur3 = d.json("GET", "/v1/sessions/%s/mesh" % s3["id"], headers=auth(s3))
    report(st == 200 and err_ok(st2, obj, 422, "invalid_handles") and cur3["pose"] == 1
           and cur3["positions"] == g["positions"], "http_failed_solve_keeps_previous_pose",
           "%s %s %s %s" % (st, st2, obj, cur3.get("pose")))
    # sessions cap (40): fill up, then 503
    made = []
    while True:
        st, x = d.json("POST", "/v1/sessions", {"model": mid})
        if st != 201:
            break
        made.append(x)
        if len(made) > 60:
            break
    check_err("http_err_session_cap", st, x, 503, "too_many")
    for x in made:
        d.request("DELETE", "/v1/sessions/" + x["id"], headers=auth(x))
    # delete: session, then model (its sessions go with it)
    st, h, _ = d.request("DELETE", "/v1/sessions/" + s2["id"], headers=auth(s2))
    st2, obj = d.json("GET", "/v1/sessions/" + s2["id"], headers=auth(s2))
    report(st == 204 and st2 == 404, "http_session_delete", "%s %s" % (st, st2))
    st, h, _ = d.request("DELETE", "/v1/models/" + mj["id"])
    st2, obj = d.json("GET", "/v1/sessions/" + sj["id"], headers=auth(sj))
    st3, obj3 = d.json("GET", "/v1/models/" + mj["id"])
    report(st == 204 and st2 == 404 and st3 == 404, "http_model_delete_closes_sessions", "%s %s %s" % (st, st2, st3))
    # still healthy, another session still solves correctly
    st, res = d.json("PUT", hp, handles, auth(s))
    report(d.alive() and d.healthy() and st == 200 and mkd.max_rel_diff(res["positions"], lib) < 1e-6,
           "http_daemon_healthy_after_errors", "alive %s status %s" % (d.alive(), st))
    log = d.log()
    # --quiet: no request lines, but the daemon still logs models
    report(("model %s " % mid) in log, "http_log_lines", log[-300:])
    rc = d.stop()
    report(rc == 0, "http_sigterm_clean_exit", "exit status %s" % rc)

    # ------------------------------------------------------------------ request log
    d = mkd.start("--demo")
    d.json("GET", "/v1/models")
    d.json("GET", "/v1/models/nope")
    time.sleep(0.1)
    log = d.log()
    report("GET /v1/models 200 " in log and "GET /v1/models/nope 404 " in log and "ms" in log,
           "http_request_log_lines", log[-400:])
    st, lst = d.json("GET", "/v1/models")
    report(st == 200 and lst["models"][0]["name"] == "demo-bar", "http_demo_model", str(lst)[:200])
    st, h, page = d.request("GET", "/")
    # make builds the front-end into <build>/web, the default web root: GET / is its index, byte for byte
    index = os.path.join(mkd.BUILD, "web", "index.html")
    want = open(index, "rb").read() if os.path.exists(index) else None
    report(st == 200 and want is not None and page == want, "http_static_index",
           "status %s, %d bytes; %s" % (st, len(page), "%d wanted" % len(want) if want else index + " was not built"))
    d.stop()

    # ------------------------------------------------------------------ config file, connection cap
    cfg = os.path.join(tmp, "meshikd.conf")
    with open(cfg, "w") as f:
        f.write("# meshikd test config\nthreads = 1\ncache-mb = 3   # MiB\nmax-sessions = 5\n\nmax-connections = 4\n")
    d = mkd.start("--config", cfg, "--max-sessions", "2", "--demo", "--quiet")
    made = [d.json("POST", "/v1/sessions", {"model": "mdemobar"}) for _ in range(3)]
    mt = d.metrics()
    report([st for st, _ in made] == [201, 201, 503] and mt["meshikd_cache_capacity_bytes"] == 3 * 2 ** 20,
           "http_config_file_and_flag_override", "statuses %s, cache cap %s" % ([st for st, _ in made],
                                                                             mt.get("meshikd_cache_capacity_bytes")))
    import socket
    idle = [socket.create_connection(("127.0.0.1", d.port)) for _ in range(4)]
    time.sleep(0.3)
    st, obj = d.json("GET", "/v1/models")
    for sk in idle:
        sk.close()
    check_err("http_err_connection_cap", st, obj, 503, "too_many")
    time.sleep(0.3)
    report(d.healthy(), "http_connection_cap_recovers", "")
    d.stop()
    d = mkd.start("--max-models", "1", "--demo", "--quiet")
    st, obj = d.json("POST", "/v1/models", {"reference": {"positions": [0, 0, 0, 1, 0, 0, 0, 1, 0], "triangles": [0, 1, 2]}})
    check_err("http_err_model_cap", st, obj, 503, "too_many")
    d.stop()
    bad = os.path.join(tmp, "bad.conf")
    with open(bad, "w") as f:
        f.write("threads = lots\n")
    import subprocess
    r = subprocess.run([mkd.MESHIKD, "--config", bad], stderr=subprocess.PIPE, timeout=10)
    report(r.returncode == 2 and b"bad.conf:1" in r.stderr, "http_bad_config_file_refused",
           "exit %s: %s" % (r.returncode, r.stderr[:200]))
    r = subprocess.run([mkd.MESHIKD, "--no-such-flag"], stderr=subprocess.PIPE, timeout=10)
    report(r.returncode == 2 and b"unknown option" in r.stderr, "http_unknown_flag_refused", str(r.returncode))

    # ------------------------------------------------------------------ eviction
    d = mkd.start("--cache-mb", "1", "--quiet")
    bigbar = os.path.join(tmp, "bigbar")
    mkd.genbar(bigbar, "--segments", "60", "--ring", "16")
    st, mb = mkd.upload_bar(d, bigbar)
    bh = json.load(open(os.path.join(bigbar, "handles.json")))
    ring = 16
    sets = []
    for k in range(6):
        hs = [h for h in bh["handles"] if h["vertex"] < ring]  # base ring
        hs = hs + [{"vertex": ring * (20 + 5 * k), "position": mb["bounds"]["max"][:1] + [1.0, 0.0]}]
        sets.append({"handles": hs})
    first = None
    for k, hs in enumerate(sets):
        sk = new_session(d, mb["id"])
        st, r = d.json("PUT", "/v1/sessions/%s/handles" % sk["id"], hs, auth(sk))
        if k == 0:
            first = r
        d.request("DELETE", "/v1/sessions/" + sk["id"], headers=auth(sk))
    m1 = d.metrics()
    sk = new_session(d, mb["id"])
    st, again = d.json("PUT", "/v1/sessions/%s/handles" % sk["id"], sets[0], auth(sk))
    m2 = d.metrics()
    report(m1["meshikd_cache_evictions_total"] > 0 and m1["meshikd_cache_bytes"] <= 1024 * 1024
           and m2["meshikd_cache_misses_total"] == m1["meshikd_cache_misses_total"] + 1
           and st == 200 and again["factor"] == "full" and again["positions"] == first["positions"],
           "http_cache_eviction_and_rebuild",
           "evictions %s bytes %s, status %s factor %s" % (m1.get("meshikd_cache_evictions_total"),
                                                            m1.get("meshikd_cache_bytes"), st, again.get("factor")))
    d.stop()

    # ------------------------------------------------------------------ SIGTERM during a solve
    # a long first solve (a 9,000-vertex bar: full factorization); SIGTERM
    # while it runs; the request still gets its pose and the daemon exits 0.
    # The solve is seen in flight through /metrics polled on a kept-alive
    # connection; a solve that ends unseen is tried again on a fresh model
    # (a new full factorization), and never seeing one is a failure.
    d = mkd.start("--quiet", "--max-body-mb", "64")
    longbar = os.path.join(tmp, "longbar")
    mkd.genbar(longbar, "--segments", "300", "--ring", "30")
    lh = json.load(open(os.path.join(longbar, "handles.json")))
    seen, tries, unseen = False, 0, []
    poll = d.conn(10)
    while not seen and tries < 8 and d.alive():
        tries += 1
        st, ml = mkd.upload_bar(d, longbar, "longbar%d" % tries)
        sl2 = new_session(d, ml["id"])
        out = {}

        def slow_put():
            try:
                out["r"] = d.json("PUT", "/v1/sessions/%s/handles" % sl2["id"], lh, auth(sl2))
            except OSError as e:
                out["e"] = e

        t = threading.Thread(target=slow_put)
        t.start()
        deadline = time.time() + 20
        while time.time() < deadline and t.is_alive():
            st, h, data = d.request("GET", "/metrics", conn=poll)
            busy = [l for l in data.split(b"\n") if l.startswith(b"meshikd_solves_in_progress ")]
            if busy and float(busy[0].split()[1]) >= 1:
                seen = True
                d.proc.send_signal(15)
                break
        t.join(60)
        if not seen:
            unseen.append(out.get("r", (None, {}))[1].get("solve_ms") if "r" in out else None)
    poll.close()
    try:
        rc = d.proc.wait(30 if seen else 0.5)
    except subprocess.TimeoutExpired:
        rc = None
    st, res = out.get("r", (None, None))
    print("# SIGTERM during a solve: seen in flight on try %d of 8" % tries if seen else "# no solve seen", flush=True)
    if seen:
        report(st == 200 and len(res["positions"]) == 3 * ml["vertices"] and rc == 0,
               "http_sigterm_finishes_in_flight_solve", "status %s exit %s (%s)" % (st, rc, out.get("e")))
    elif rc is not None:
        report(False, "http_sigterm_finishes_in_flight_solve",
               "the daemon died mid-solve (exit %s, try %d): %s; log: %s" % (rc, tries, out.get("e"), d.log()[-300:]))
    else:
        report(False, "http_sigterm_finishes_in_flight_solve",
               "no solve seen in flight in %d tries (solve_ms %s)" % (tries, unseen))
    d.stop()

    # ------------------------------------------------------------------ concurrency
    d = mkd.start("--threads", "2", "--quiet")
    st, m = mkd.upload_bar(d, bar)
    sessions = [new_session(d, m["id"]) for _ in range(4)]
    # two handle configurations per session: the tip ring moved by a per-session offset
    configs = []
    for k in range(4):
        per = []
        for j in range(2):
            hs = []
            for h in handles["handles"]:
                p = list(h["position"])
                if p[0] > 1:  # tip ring
                    p[1] += 0.3 * (k + 1) * (1 if j else -1)
                hs.append({"vertex": h["vertex"], "position": p})
            per.append({"handles": hs})
        configs.append(per)
    expected = [[mkd.library_solve(ref_obj, examples, c) for c in per] for per in configs]
    scale = max(abs(x) for x in ref_pos)
    errors = []
    counts = [0] * 16
    stop_at = time.time() + float(os.environ.get("MESHIKD_STRESS_S", "15"))
    warm = {}

    def client(i):
        k = i % 4
        s = sessions[k]
        c = d.conn(60)
        rnd = random.Random(i)
        seq = 0
        while time.time() < stop_at:
            j = rnd.randrange(2)
            seq += 1
            try:
                st, obj = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], dict(configs[k][j], seq=seq), auth(s), conn=c)
            except Exception as e:  # noqa: BLE001
                errors.append("client %d: %r" % (i, e))
                c.close()
                c = d.conn(60)
                continue
            if st != 200:
                errors.append("client %d: status %s %s" % (i, st, obj))
                continue
            diff = max(abs(a - b) for a, b in zip(obj["positions"], expected[k][j])) / scale
            if obj["seq"] != seq or diff > 1e-5:
                errors.append("client %d: seq %s/%s diff %g" % (i, obj["seq"], seq, diff))
            counts[i] += 1
            if i == 0 and "m" not in warm and counts[0] >= 20:
                warm["m"] = d.metrics()
        c.close()

    # warm-up: the first solves start the BLAS / OpenMP helper threads
    for k in range(4):
        for j in range(2):
            d.json("PUT", "/v1/sessions/%s/handles" % sessions[k]["id"], configs[k][j], auth(sessions[k]))
    def settled_metrics():
        # the warm-up's closed connections end their threads a moment later:
        # sample until fds and threads hold still for 0.2 s (at most 5 s)
        m = d.metrics()
        for _ in range(25):
            time.sleep(0.2)
            n = d.metrics()
            if (n["meshikd_open_fds"], n["meshikd_threads"]) == (m["meshikd_open_fds"], m["meshikd_threads"]):
                return n
            m = n
        return m
    base = settled_metrics()  # no client connection open yet
    threads = [threading.Thread(target=client, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    end = d.metrics()
    total = sum(counts)
    report(not errors and total > 0 and min(counts) > 0, "http_16_clients_4_sessions_correct",
           "%d answers, %d errors: %s" % (total, len(errors), errors[:3]))
    w = warm.get("m", end)
    rss_growth = end["meshikd_resident_memory_bytes"] - w["meshikd_resident_memory_bytes"]
    end = settled_metrics()  # the connection threads of the closed clients end
    # (an ASan build keeps freed memory in quarantine: no RSS bound there)
    sanitized = "san" in os.path.basename(mkd.BUILD.rstrip("/"))
    report(end["meshikd_open_fds"] <= base["meshikd_open_fds"] + 1
           and (sanitized or rss_growth < 16 * 1024 * 1024)
           and end["meshikd_threads"] <= base["meshikd_threads"] + 1,
           "http_16_clients_no_leak", "fds %s -> %s, threads %s -> %s, rss %+d bytes after warm-up over %d answers" %
           (base["meshikd_open_fds"], end["meshikd_open_fds"], base["meshikd_threads"], end["meshikd_threads"],
            rss_growth, total))
    print("# 16 clients x 4 sessions: %d answers in %.0f s (%.0f/s); "
          "rss %.1f MiB, fds %d" % (total, float(os.environ.get("MESHIKD_STRESS_S", "15")), total /
                                    float(os.environ.get("MESHIKD_STRESS_S", "15")),
                                    end["meshikd_resident_memory_bytes"] / 2 ** 20, end["meshikd_open_fds"]))
    report(d.healthy(), "http_healthy_after_stress", "")
    d.stop()
    return 0


if __name__ == "__main__":
    mkd.run_main("test_daemon_http", main)
