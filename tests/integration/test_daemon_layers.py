#!/usr/bin/env python3
"""test_daemon_layers.py - meshikd is a one-way stack of layers.

Reads the declared order (server/meshikd/layers.txt: names or patterns
such as ep_*.c), then from `nm` of every daemon object which file calls
(or reads) which: a reference to a higher layer fails, and so does a cycle
among the files of one layer, so the files form no cycle. Also checks that
each file includes only its own layer's header or lower ones, that every
daemon source is in a layer, and that the check itself reports an upward
call and a cycle.
"""
import fnmatch
import glob
import os
import re
import subprocess
import sys

ROOT = os.environ.get("MESHIK_ROOT") or os.path.join(os.path.dirname(__file__), "..", "..")
BUILD = os.environ.get("MESHIK_BUILD") or os.path.join(ROOT, "build")
SRC = os.path.join(ROOT, "server", "meshikd")
HEADERS = {"util": "util.h", "store": "store.h", "model": "model.h", "session": "session.h",
           "registry": "registry.h", "endpoints": "endpoints.h", "http": "http.h"}


def report(ok, name, why=""):
    print(("PASS %s" % name) if ok else ("FAIL %s: %s" % (name, why)))
    return ok


def read_layers():
    layers = []  # [(layer, [files])], lowest first
    with open(os.path.join(SRC, "layers.txt")) as f:
        for line in f:
            line = line.split("#", 1)[0].strip()
            if line:
                name, files = line.split(":", 1)
                layers.append((name.strip(), files.split()))
    return layers


def assign(layers, sources):
    """file -> layer index: the first entry (name or pattern) that matches."""
    out = {}
    for f in sources:
        for i, (_, pats) in enumerate(layers):
            if any(fnmatch.fnmatch(f, p) for p in pats):
                out[f] = i
                break
    return out


def violations(rank, edges):
    """The references (caller, callee, symbol) that run to a higher layer,
    and those on a cycle among the files of one layer."""
    bad = [(a, b, s) for a, b, s in edges if rank[b] > rank[a]]
    same = {}
    for a, b, _ in edges:
        if rank[a] == rank[b]:
            same.setdefault(a, set()).add(b)

    def reaches(x, target, seen):
        for y in same.get(x, ()):
            if y == target or (y not in seen and not seen.add(y) and reaches(y, target, seen)):
                return True
        return False
    return bad + [(a, b, s) for a, b, s in edges if rank[a] == rank[b] and reaches(b, a, set())]


def nm_edges(files):
    defs, uses = {}, {}
    for f in files:
        obj = os.path.join(BUILD, "obj", "server", "meshikd", f[:-2] + ".o")
        out = subprocess.run(["nm", obj], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            p = line.split()
            if len(p) == 3 and p[1] in "TDBRCVWG":
                defs[p[2]] = f
            elif len(p) == 2 and p[0] == "U":
                uses.setdefault(f, set()).add(p[1])
    return [(a, defs[s], s) for a, syms in uses.items() for s in sorted(syms)
            if s in defs and defs[s] != a]


def main():
    layers = read_layers()
    sources = sorted(os.path.basename(p) for p in glob.glob(os.path.join(SRC, "*.c")))
    rank = assign(layers, sources)
    layer_of = {f: layers[i][0] for f, i in rank.items()}
    missing = sorted(set(sources) - set(rank))
    names = [p for _, ps in layers for p in ps if not any(c in p for c in "*?[")]
    extra = sorted(set(names) - set(sources))
    report(not missing and not extra, "daemon_layers_list_complete",
           "in no layer: %s; listed but absent: %s" % (missing, extra))

    # The check reports a call to a higher layer, and a cycle within one.
    probe = violations({"util.c": 0, "store.c": 1, "a.c": 2, "b.c": 2, "c.c": 2},
                       [("store.c", "util.c", "mkd_log"), ("util.c", "store.c", "mkd_store_open"),
                        ("a.c", "b.c", "f"), ("b.c", "c.c", "g"), ("c.c", "a.c", "h"), ("a.c", "c.c", "k")])
    report(sorted(probe) == sorted([("util.c", "store.c", "mkd_store_open"), ("a.c", "b.c", "f"),
                                    ("b.c", "c.c", "g"), ("c.c", "a.c", "h"), ("a.c", "c.c", "k")]),
           "daemon_layers_check_reports_upward_call_and_cycle", "the probe gave %s" % probe)

    try:
        edges = nm_edges([f for f in sources if f in rank])
    except (OSError, subprocess.CalledProcessError) as e:
        report(False, "daemon_layers_no_upward_call", "cannot read the objects in %s: %s" % (BUILD, e))
        return
    bad = violations(rank, edges)
    pairs = {(a, b) for a, b, _ in edges}
    report(not bad and len(edges) > 50, "daemon_layers_no_upward_call",
           "%d references run upward or on a cycle: %s" % (len(bad), "; ".join(
               "%s (%s) -> %s (%s): %s" % (a, layer_of[a], b, layer_of[b], s) for a, b, s in bad[:20]))
           if bad else "only %d references found (objects not built?)" % len(edges))
    if not bad:
        print("# %d references between %d pairs of files, all downward through %s" %
              (len(edges), len(pairs), " < ".join(l for l, _ in layers)))

    lrank = {l: i for i, (l, _) in enumerate(layers)}
    hdr_layer = {h: l for l, h in HEADERS.items()}
    wrong = []
    for f in sorted(glob.glob(os.path.join(SRC, "*.[ch]"))):
        name = os.path.basename(f)
        own = layer_of.get(name) if name.endswith(".c") else hdr_layer.get(name)
        if own is None:
            wrong.append("%s: no layer" % name)
            continue
        with open(f) as fh:
            for inc in re.findall(r'^#include "([^"]+)"', fh.read(), re.M):
                l = hdr_layer.get(os.path.basename(inc)) if os.path.dirname(inc) == "" else None
                if os.path.basename(inc) in hdr_layer and (l is None or lrank[l] > lrank[own] or
                                                           (name.endswith(".h") and l == own)):
                    wrong.append("%s (%s) includes %s" % (name, own, inc))
                elif os.path.exists(os.path.join(SRC, inc)) and inc not in HEADERS.values():
                    wrong.append("%s includes %s, which is no layer header" % (name, inc))
    report(not wrong, "daemon_layers_includes_downward", "; ".join(wrong))


if __name__ == "__main__":
    main()
