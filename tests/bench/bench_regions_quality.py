#!/usr/bin/python3
"""Leave-one-out quality of spatially varying weights (issue: regions).

  bench_regions_quality.py BUILD DATA MESH[,MESH...] [CONFIGS]

For every pose k of MESH (../shared/data/MESH/poses/NN.obj): the other poses
are the examples, 12 handles are geodesic farthest points on the reference
(from vertex 0, along the edge graph, the same vertices for every k) placed
where pose k has them, and meshik-solve rebuilds the pose. Error: the mean
vertex distance to pose k over the reference's bounding-box diagonal (rms
also printed). CONFIGS: comma-separated NAME=ARGS, ARGS meshik-solve flags
joined by ':' (default below; the first is the baseline, "paper"). Prints one table per mesh, each row a
config: the mean error over the poses, the change against "paper", the
median solve time; writes JSON lines to stdout's last line per mesh.
"""
import heapq
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile

# meshik-solve's default is 12 regions (MESHIK_DEFAULT_REGIONS) with the
# rest pose in every region (region_rest): the paper is --regions 0
DEFAULT = ("paper=--regions:0,default (R12 b0.5 rest)=,R12 b0.5 no rest=--region-rest:0,"
           "R12 b0.3 rest=--region-beta:0.3,R12 b1 rest=--region-beta:1")


def read_obj(path):
    v, f = [], []
    for line in open(path):
        if line.startswith('v '):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith('f '):
            f.append([int(t.split('/')[0]) - 1 for t in line.split()[1:4]])
    return v, f


def farthest_points(ref, tri, count):
    n = len(ref)
    adj = [[] for _ in range(n)]
    for t in tri:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            l = math.dist(ref[a], ref[b])
            adj[a].append((b, l))
            adj[b].append((a, l))

    def dijkstra(s):
        d = [math.inf] * n
        d[s] = 0
        h = [(0, s)]
        while h:
            x, v = heapq.heappop(h)
            if x > d[v]:
                continue
            for u, l in adj[v]:
                if x + l < d[u]:
                    d[u] = x + l
                    heapq.heappush(h, (x + l, u))
        return d
    used = sorted(set(i for t in tri for i in t))
    c = [used[0]]
    dm = dijkstra(c[0])
    while len(c) < count:
        v = max(used, key=lambda i: dm[i])
        c.append(v)
        dm = [min(a, b) for a, b in zip(dm, dijkstra(v))]
    return c


def main():
    build, data, meshes = sys.argv[1], sys.argv[2], sys.argv[3].split(',')
    configs = [c.split('=', 1) for c in (sys.argv[4] if len(sys.argv) > 4 else DEFAULT).split(',')]
    solve = os.path.join(build, 'meshik-solve')
    for mesh in meshes:
        d = os.path.join(data, mesh)
        if not os.path.isfile(os.path.join(d, 'reference.obj')):
            print(f"regions quality: {d} is absent, skipped")
            continue
        ref, tri = read_obj(os.path.join(d, 'reference.obj'))
        lo = [min(p[i] for p in ref) for i in range(3)]
        hi = [max(p[i] for p in ref) for i in range(3)]
        diag = math.dist(lo, hi)
        poses = sorted(p for p in os.listdir(os.path.join(d, 'poses')) if p.endswith('.obj'))
        handles = farthest_points(ref, tri, 12)
        res = {name: {'mean': [], 'rms': [], 'ms': []} for name, _ in configs}
        with tempfile.TemporaryDirectory() as tmp:
            for k, pk in enumerate(poses):
                target, _ = read_obj(os.path.join(d, 'poses', pk))
                hfile = os.path.join(tmp, 'h.json')
                json.dump({'handles': [{'vertex': v, 'position': target[v]} for v in handles]}, open(hfile, 'w'))
                ex = []
                for p in poses:
                    if p != pk:
                        ex += ['--example', os.path.join(d, 'poses', p)]
                for name, args in configs:
                    out = os.path.join(tmp, 'out.obj')
                    cmd = [solve, '--reference', os.path.join(d, 'reference.obj')] + ex + \
                          ['--handles', hfile, '--out', out, '--stats'] + [a for a in args.split(':') if a]
                    st = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
                    x, _ = read_obj(out)
                    e = [math.dist(a, b) for a, b in zip(x, target)]
                    res[name]['mean'].append(sum(e) / len(e) / diag)
                    res[name]['rms'].append(math.sqrt(sum(q * q for q in e) / len(e)) / diag)
                    res[name]['ms'].append(st['solve_ms'])
                print(f"# {mesh} pose {pk}: " + ", ".join(f"{n} {res[n]['mean'][-1]:.4f}" for n, _ in configs),
                      file=sys.stderr, flush=True)
        base = statistics.mean(res[configs[0][0]]['mean'])
        print()
        print(f"Leave-one-out on {mesh} ({len(poses)} poses, {len(poses) - 1} examples, 12 farthest-point handles;")
        print(" error: mean vertex distance to the held-out pose / bounding-box diagonal, mean over the poses)")
        print(f"{'config':16} | {'mean err':>8} {'vs paper':>8} | {'rms err':>8} | {'worst pose':>10} | {'solve ms':>8}")
        for name, _ in configs:
            r = res[name]
            m = statistics.mean(r['mean'])
            print(f"{name:16} | {m:8.4f} {100 * (m / base - 1):+7.1f}% | {statistics.mean(r['rms']):8.4f} | "
                  f"{max(r['mean']):10.4f} | {statistics.median(r['ms']):8.0f}")
        print(json.dumps({'mesh': mesh, 'results': res}))


if __name__ == '__main__':
    main()
