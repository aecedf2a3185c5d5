#!/usr/bin/python3
"""drag.py (../shared/bench) with spatially varying weights: the same drag,
on a session opened with "regions": K.

  drag_regions.py DRAG_PY K URL DATA_DIR MESH NE HANDLE_IDS [STEPS]

Runs DRAG_PY's own code (not ours to copy) with its request function
wrapped so that POST /v1/sessions carries "regions": K; prints its JSON line
with "regions" added.
"""
import json
import sys

drag_py, k = sys.argv[1], int(sys.argv[2])
sys.argv = [drag_py] + sys.argv[3:]
src = open(drag_py).read()
body, tail = src.rsplit("\nmain()", 1)
ns = {"__name__": "drag"}
exec(compile(body, drag_py, "exec"), ns)
plain = ns["req"]


def req(url, method="GET", body=None, token=None, accept=None):
    if method == "POST" and url.endswith("/v1/sessions") and isinstance(body, dict):
        body = dict(body, regions=k)
    return plain(url, method, body, token, accept)


ns["req"] = req
real_print = print


def print_with_regions(*a, **kw):
    if len(a) == 1 and isinstance(a[0], str) and a[0].startswith("{"):
        o = json.loads(a[0])
        o["regions"] = k
        a = (json.dumps(o),)
    real_print(*a, **kw)


ns["print"] = print_with_regions
ns["main"]()
