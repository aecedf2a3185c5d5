#!/usr/bin/env python3
"""test_daemon_layers.py - meshikd is a one-way stack of layers.

Reads the declared order (server/meshikd/layers.txt), then from `nm` of
every daemon object which file calls (or reads) which: every reference
must go to a lower layer, or to a file listed earlier in the same layer,
so the files form no cycle. Also checks that each file includes only its
own layer's header or lower ones, that every daemon source is listed, and
that the check itself reports a call that runs upward.
"""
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


def upward(order, edges):
    """The references (caller, callee, symbol) that do not go strictly down
    the total order."""
    rank = {f: i for i, f in enumerate(order)}
    return [(a, b, s) for a, b, s in edges if rank[b] >= rank[a]]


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
    order = [f for _, fs in layers for f in fs]
    layer_of = {f: l for l, fs in layers for f in fs}
    sources = sorted(os.path.basename(p) for p in glob.glob(os.path.join(SRC, "*.c")))
    missing = sorted(set(sources) - set(order))
    extra = sorted(set(order) - set(sources))
    dup = sorted({f for f in order if order.count(f) > 1})
    report(not missing and not extra and not dup, "daemon_layers_list_complete",
           "not listed: %s; listed but absent: %s; twice: %s" % (missing, extra, dup))

    # The check reports a call that runs upward (util -> store) or across (a cycle).
    probe = upward(["util.c", "store.c", "session.c"],
                   [("store.c", "util.c", "mkd_log"), ("util.c", "store.c", "mkd_store_open"),
                    ("session.c", "session.c", "x")])
    report(probe == [("util.c", "store.c", "mkd_store_open"), ("session.c", "session.c", "x")],
           "daemon_layers_check_reports_upward_call", "the probe gave %s" % probe)

    try:
        edges = nm_edges([f for f in order if f in sources])
    except (OSError, subprocess.CalledProcessError) as e:
        report(False, "daemon_layers_no_upward_call", "cannot read the objects in %s: %s" % (BUILD, e))
        return
    bad = upward(order, edges)
    pairs = {(a, b) for a, b, _ in edges}
    report(not bad and len(edges) > 50, "daemon_layers_no_upward_call",
           "%d references run upward or across: %s" % (len(bad), "; ".join(
               "%s (%s) -> %s (%s): %s" % (a, layer_of[a], b, layer_of[b], s) for a, b, s in bad[:20]))
           if bad else "only %d references found (objects not built?)" % len(edges))
    if not bad:
        print("# %d references between %d pairs of files, all downward through %s" %
              (len(edges), len(pairs), " < ".join(l for l, _ in layers)))

    rank = {l: i for i, (l, _) in enumerate(layers)}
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
                if os.path.basename(inc) in hdr_layer and (l is None or rank[l] > rank[own] or
                                                           (name.endswith(".h") and l == own)):
                    wrong.append("%s (%s) includes %s" % (name, own, inc))
                elif os.path.exists(os.path.join(SRC, inc)) and inc not in HEADERS.values():
                    wrong.append("%s includes %s, which is no layer header" % (name, inc))
    report(not wrong, "daemon_layers_includes_downward", "; ".join(wrong))


if __name__ == "__main__":
    main()
