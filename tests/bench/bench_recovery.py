#!/usr/bin/python3
"""Recovery after kill -9 with 100 sessions (issue 6), reported, not asserted.
Run by tests/bench/bench_recovery.sh from `make bench`.

Per mesh (a generated bar, always; the horse when ../shared/data has it):
one model, 100 sessions each posed by one PUT (its own handle targets), on
a --data-dir with --fsync always. Then ROUNDS times: kill -9, restart on
the same dir, and measure
  - listen: exec to the port file (the store is opened, nothing rebuilt yet),
  - all GET mesh: exec until all 100 sessions answered GET .../mesh
    (float32), asked one after the other on one keep-alive connection: the
    first one loads the model from its blob and preprocesses it, each
    session is rebuilt from its journal (its pose from the pose cache),
  - first GET mesh per session: median, p90 and max (max = the one that
    paid for the model),
  - first PUT per session after that (the first solve: the factor is
    rebuilt, then shared through the cache): median and max,
and checks that every session's float32 mesh after the restart equals
the one before the kill, byte for byte. Figures are medians over the
rounds. Beside them, the cold figures of the first start: model upload
(preprocessing) and the first PUT of a fresh session.
Writes tests/artifacts/bench/recovery.json.
"""
import json
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration", "daemon_util"))
import mkd  # noqa: E402

SESSIONS = int(os.environ.get("MESHIK_BENCH_RECOVERY_SESSIONS", "100"))
ROUNDS = int(os.environ.get("MESHIK_BENCH_RECOVERY_ROUNDS", "3"))


def pct(v, p):
    v = sorted(v)
    return v[min(len(v) - 1, int(p / 100.0 * len(v)))] if v else float("nan")


def bar_case(tmp):
    b = os.path.join(tmp, "bar")
    mkd.genbar(b, "--segments", "60", "--ring", "16")
    ref = os.path.join(b, "reference.obj")
    ex = [os.path.join(b, "poses", p) for p in sorted(os.listdir(os.path.join(b, "poses")))]
    hs = json.load(open(os.path.join(b, "handles.json")))["handles"]

    def handles(k):
        return [{"vertex": h["vertex"], "position": [h["position"][0], h["position"][1] + (0.01 * k if h["position"][0] > 1 else 0),
                                                     h["position"][2]]} for h in hs]
    return "bar", ref, ex, handles


def horse_case():
    horse = os.path.join(mkd.DATA, "horse")
    ref = os.path.join(horse, "reference.obj")
    if not os.path.exists(ref):
        return None
    ex = [os.path.join(horse, "poses", "%02d.obj" % i) for i in range(1, 5)]
    refpos = mkd.read_obj_positions(ref)
    target = mkd.read_obj_positions(os.path.join(horse, "poses", "05.obj"))
    nv = len(refpos) // 3
    hv = [int(i * (nv - 1) / 11) for i in range(12)]

    def handles(k):
        t = 0.5 + 0.4 * ((k % 40) / 40.0)
        return [{"vertex": v, "position": [refpos[3 * v + c] + t * (target[3 * v + c] - refpos[3 * v + c]) for c in range(3)]}
                for v in hv]
    return "horse", ref, ex, handles


def dir_bytes(p):
    n = 0
    for root, _, files in os.walk(p):
        for f in files:
            try:
                n += os.path.getsize(os.path.join(root, f))
            except OSError:
                pass
    return n


def run_case(name, ref, ex, handles):
    tmp = tempfile.mkdtemp(prefix="meshikd-bench-recovery-")
    data = os.path.join(tmp, "data")
    d = mkd.start("--data-dir", data, "--fsync", "always", "--quiet", "--max-body-mb", "256", "--threads", "2")
    fields = [("name", None, None, name.encode()), ("reference", "reference.obj", None, open(ref, "rb").read())] + \
             [("example", os.path.basename(e), None, open(e, "rb").read()) for e in ex]
    body, ctype = mkd.multipart(fields)
    t0 = time.perf_counter()
    st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
    upload_ms = (time.perf_counter() - t0) * 1000
    assert st == 201, (st, m)
    c = d.conn(300)
    sess = []
    put_ms = []
    for k in range(SESSIONS):
        st, s = d.json("POST", "/v1/sessions", {"model": m["id"]}, conn=c)
        assert st == 201, (st, s)
        t0 = time.perf_counter()
        st, r = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": 1, "handles": handles(k)},
                       {"Authorization": "Bearer " + s["token"]}, conn=c)
        put_ms.append((time.perf_counter() - t0) * 1000)
        assert st == 200, (st, r)
        sess.append(s)
    c.close()

    def meshes(d, timing=None):
        out = []
        c = d.conn(300)
        for s in sess:
            t0 = time.perf_counter()
            st, h, b = d.request("GET", "/v1/sessions/%s/mesh" % s["id"],
                                 headers={"Authorization": "Bearer " + s["token"], "Accept": "application/octet-stream"}, conn=c)
            if timing is not None:
                timing.append((time.perf_counter() - t0) * 1000)
            out.append(b if st == 200 else None)
        c.close()
        return out
    want = meshes(d)
    rounds = []
    for rnd in range(ROUNDS):
        d.kill9()
        t_exec = time.perf_counter()
        d = d.restart(timeout=120)
        listen_ms = (time.perf_counter() - t_exec) * 1000
        first = []
        got = meshes(d, first)
        all_ms = (time.perf_counter() - t_exec) * 1000
        exact = sum(1 for a, b in zip(got, want) if a is not None and a == b)
        puts, kinds = [], {}
        c = d.conn(300)
        for k, s in enumerate(sess):
            t0 = time.perf_counter()
            st, r = d.json("PUT", "/v1/sessions/%s/handles" % s["id"], {"seq": 2 + rnd, "handles": handles(k + 1 + rnd)},
                           {"Authorization": "Bearer " + s["token"]}, conn=c)
            puts.append((time.perf_counter() - t0) * 1000)
            kinds[r.get("factor") if st == 200 else "status %d" % st] = kinds.get(r.get("factor") if st == 200 else "status %d" % st, 0) + 1
        c.close()
        want = meshes(d)
        rounds.append({"listen_ms": listen_ms, "all_mesh_ms": all_ms, "first_get_p50_ms": pct(first, 50),
                       "first_get_p90_ms": pct(first, 90), "first_get_max_ms": max(first),
                       "first_put_p50_ms": pct(puts, 50), "first_put_max_ms": max(puts), "byte_exact": exact,
                       "factor_kinds": kinds})
    store = dir_bytes(data)
    d.stop()
    med = {k: statistics.median(r[k] for r in rounds) for k in rounds[0] if k not in ("factor_kinds", "byte_exact")}
    med["byte_exact_min"] = min(r["byte_exact"] for r in rounds)
    med["factor_kinds"] = rounds[-1]["factor_kinds"]
    return {"mesh": name, "vertices": m["vertices"], "examples": m["examples"], "sessions": SESSIONS, "rounds": ROUNDS,
            "cold_upload_ms": upload_ms, "cold_first_put_ms": put_ms[0], "cold_put_p50_ms": pct(put_ms, 50),
            "store_mib": store / 2 ** 20, "median": med, "per_round": rounds}


def main():
    tmp = tempfile.mkdtemp(prefix="meshikd-bench-recovery-")
    cases = [bar_case(tmp)]
    h = horse_case()
    if h:
        cases.append(h)
    rows = []
    for case in cases:
        print("bench_recovery: %s ..." % case[0], file=sys.stderr)
        try:
            rows.append(run_case(*case))
        except Exception as e:  # noqa: BLE001 - a benchmark reports, it does not stop the others
            print("bench_recovery: %s failed: %r" % (case[0], e))
    out_dir = os.path.join(mkd.ROOT, "tests", "artifacts", "bench")
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "recovery.json"), "w") as f:
        json.dump(rows, f, indent=1)
    print("Recovery after kill -9, %d posed sessions on one model, --fsync always (medians over %d kill/restart rounds)"
          % (SESSIONS, ROUNDS))
    print("%-6s %6s | %8s %9s | %9s | %12s %9s %9s | %11s %9s | %10s | %7s" % (
        "mesh", "verts", "upload", "cold PUT", "listen", "all %d GET" % SESSIONS, "GET p50", "GET max",
        "1st PUT p50", "PUT max", "byte-exact", "store"))
    print("%-6s %6s | %8s %9s | %9s | %12s %9s %9s | %11s %9s | %10s | %7s" % (
        "", "", "ms", "ms", "ms", "ms", "ms", "ms", "ms", "ms", "", "MiB"))
    for r in rows:
        md = r["median"]
        print("%-6s %6d | %8.1f %9.1f | %9.1f | %12.1f %9.2f %9.1f | %11.2f %9.1f | %6d/%-3d | %7.1f" % (
            r["mesh"], r["vertices"], r["cold_upload_ms"], r["cold_first_put_ms"], md["listen_ms"], md["all_mesh_ms"],
            md["first_get_p50_ms"], md["first_get_max_ms"], md["first_put_p50_ms"], md["first_put_max_ms"],
            md["byte_exact_min"], r["sessions"], r["store_mib"]))
    if not h:
        print("horse: %s missing, horse rows skipped (the bar rows ran)" % os.path.join(mkd.DATA, "horse"))
    print("upload = model upload with preprocessing on the first start; cold PUT = the first solve of the first session "
          "(full factorization); listen = exec to listening; all N GET = exec until every session answered GET mesh "
          "(lazy rebuild: the model from its blob, each session from its journal); GET max = the request that paid for "
          "the model; 1st PUT = each session's first solve after the restart (factor kinds of the last round: %s); "
          "byte-exact = sessions whose float32 mesh equals the one before the kill (worst round)"
          % ", ".join("%s: %s" % (r["mesh"], r["median"]["factor_kinds"]) for r in rows))


if __name__ == "__main__":
    main()
