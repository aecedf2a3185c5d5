"""bench_journal.py - what durability costs: the same HTTP handle updates on
the horse (float32 answers) against a daemon without a store, with
--data-dir --fsync never (survives kill -9) and with --data-dir --fsync
always (survives a power cut), all in one run, interleaved in rounds so that
the machine's noise falls on every configuration alike. Also the store's
size per session. Needs ../shared/data/horse (skipped, saying so, without).
"""
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration", "daemon_util"))
import mkd  # noqa: E402


def pct(v, p):
    v = sorted(v)
    return v[min(len(v) - 1, int(round(p / 100.0 * (len(v) - 1))))]


def main():
    horse = os.path.join(mkd.DATA, "horse")
    if not os.path.exists(os.path.join(horse, "reference.obj")):
        print("bench_journal: %s missing, skipped (the durability benchmark uses the horse)" % horse)
        return
    ref = os.path.join(horse, "reference.obj")
    ex = [os.path.join(horse, "poses", "%02d.obj" % i) for i in range(1, 5)]
    target = mkd.read_obj_positions(os.path.join(horse, "poses", "05.obj"))
    refpos = mkd.read_obj_positions(ref)
    nv = len(refpos) // 3
    hv = [int(i * (nv - 1) / 11) for i in range(12)]
    fields = [("name", None, None, b"horse"), ("reference", "reference.obj", None, open(ref, "rb").read())] + \
             [("example", os.path.basename(e), None, open(e, "rb").read()) for e in ex]
    body, ctype = mkd.multipart(fields)

    def handles(k):
        t = 0.5 + 0.4 * ((k % 40) / 40.0)
        return [{"vertex": v, "position": [refpos[3 * v + c] + t * (target[3 * v + c] - refpos[3 * v + c]) for c in range(3)]}
                for v in hv]

    tmp = tempfile.mkdtemp(prefix="meshik-bench-journal-")
    configs = [("no store", []),
               ("--fsync never", ["--data-dir", os.path.join(tmp, "never"), "--fsync", "never"]),
               ("--fsync always", ["--data-dir", os.path.join(tmp, "always"), "--fsync", "always"])]
    live = []
    for label, args in configs:
        d = mkd.start("--quiet", "--max-body-mb", "256", *args)
        t0 = time.perf_counter()
        st, m = d.json("POST", "/v1/models", body, {"Content-Type": ctype})
        up = time.perf_counter() - t0
        assert st == 201, (st, m)
        st, s = d.json("POST", "/v1/sessions", {"model": m["id"]})
        auth = {"Authorization": "Bearer " + s["token"], "Accept": "application/octet-stream"}
        c = d.conn(120)
        d.request("PUT", "/v1/sessions/%s/handles" % s["id"], {"handles": handles(0)}, auth, conn=c)
        live.append({"label": label, "d": d, "s": s, "auth": auth, "c": c, "rt": [], "over": [], "upload_s": up,
                     "dir": args[1] if args else None})
    N = int(os.environ.get("MESHIK_BENCH_N", "100"))
    rounds = 5
    k = 1
    for _ in range(rounds):
        for x in live:
            for _ in range(N // rounds):
                t0 = time.perf_counter()
                st, hh, data = x["d"].request("PUT", "/v1/sessions/%s/handles" % x["s"]["id"],
                                              {"seq": k, "handles": handles(k)}, x["auth"], conn=x["c"])
                rt = (time.perf_counter() - t0) * 1000
                assert st == 200, (st, data[:200])
                x["rt"].append(rt)
                x["over"].append(rt - float(hh["x-meshik-solve-ms"]))
                k += 1
    rows = []
    for x in live:
        sizes = {}
        if x["dir"]:
            sd = os.path.join(x["dir"], "sessions")
            for f in os.listdir(sd):
                sizes[f.rsplit(".", 1)[1]] = os.path.getsize(os.path.join(sd, f))
        rows.append({"config": x["label"], "p50_ms": pct(x["rt"], 50), "p99_ms": pct(x["rt"], 99),
                     "overhead_p50_ms": pct(x["over"], 50), "overhead_p99_ms": pct(x["over"], 99),
                     "upload_s": x["upload_s"], "journal_bytes": sizes.get("mkj"), "pose_cache_bytes": sizes.get("pose")})
        x["c"].close()
        x["d"].stop()
    out = os.path.join(mkd.ROOT, "tests", "artifacts", "bench")
    os.makedirs(out, exist_ok=True)
    json.dump(rows, open(os.path.join(out, "journal.json"), "w"), indent=1)
    print()
    print("Durability on the horse (%d vertices, 12 handles): HTTP PUT handles, float32 answers, %d updates per row, "
          "interleaved in %d rounds" % (nv, N, rounds))
    print("%-15s %8s %8s %13s %13s %9s %12s %11s" % ("store", "p50 ms", "p99 ms", "overhead p50", "overhead p99",
                                                    "upload s", "journal B", "pose B"))
    base = rows[0]["overhead_p50_ms"]
    for r in rows:
        print("%-15s %8.2f %8.2f %13.2f %13.2f %9.2f %12s %11s" % (
            r["config"], r["p50_ms"], r["p99_ms"], r["overhead_p50_ms"], r["overhead_p99_ms"], r["upload_s"],
            r["journal_bytes"] if r["journal_bytes"] is not None else "-",
            r["pose_cache_bytes"] if r["pose_cache_bytes"] is not None else "-"))
    print("overhead = round trip - solve time; the journal (one record per accepted update, compacted past 64 records or 1 MiB) is "
          "what the store adds per update (%.2f ms over no store at p50 with fsync always)" % (rows[2]["overhead_p50_ms"] - base))


if __name__ == "__main__":
    main()
