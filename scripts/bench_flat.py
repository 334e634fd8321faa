#!/usr/bin/env python
"""Where small meshes stop being cheaper to trace without their BVH: closest hits of
incoherent rays through the BVH (two rays a work-item) and by testing every triangle (eight
rays in lanes, BVH_FLAT), on the same rays, for rooms of growing triangle counts. It sets
``clcache.accel.FLAT_MAX``, the size up to which the renderer and ``Accel`` take the flat
path. Both answers are compared (exit status 1 if they differ).

    python scripts/bench_flat.py [--quick]

The meshes are the default scene (the Cornell box: 32 triangles) and a closed room (12
triangles) holding k boxes (12 each) at random places and sizes; the rays start at random
points on the triangles, as bounce rays do, with cosine-distributed directions about the
normal.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from clcache.accel.accel import FLAT_MAX, Accel

BOX = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], np.float64)
BOX_FACES = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                      [3, 7, 6], [3, 6, 2], [0, 4, 7], [0, 7, 3], [1, 2, 6], [1, 6, 5]])


def room(boxes: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """A unit room (faces turned inwards) with ``boxes`` boxes inside."""
    vs, fs = [BOX], [BOX_FACES[:, ::-1]]
    for k in range(boxes):
        size = rng.uniform(0.05, 0.3, 3)
        lo = rng.uniform(0.0, 1.0 - size)
        vs.append(lo + BOX * size)
        fs.append(BOX_FACES + 8 * (k + 1))
    return np.concatenate(vs), np.concatenate(fs)


def bounce_rays(v, f, n, rng):
    """Origins on random triangles (offset along the normal), cosine directions."""
    tri = v[f[rng.integers(0, len(f), n)]]
    a, b = rng.random((2, n, 1))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    p = tri[:, 0] + a * (tri[:, 1] - tri[:, 0]) + b * (tri[:, 2] - tri[:, 0])
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = nrm + d  # cosine-distributed about the normal
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return (p + 1e-4 * nrm).astype(np.float32), d.astype(np.float32)


def cpu_ns(acc, ob, db, n, reps):
    """Best CPU-ns a ray of one intersect_rays launch (PoCL's threads count)."""
    dev = acc.device
    k = dev.kernel("accel/accel.cl", "intersect_rays", acc.defines)
    tb, sb = dev.empty(4 * n), dev.empty(4 * n)
    best = np.inf
    for _ in range(reps + 1):  # the first launch compiles
        dev.queue.finish()
        c = time.process_time()
        dev.run(k, acc.work_items(n), ob, db, acc.nodes, acc.tris, tb, sb, np.int32(n))
        dev.queue.finish()
        best = min(best, time.process_time() - c)
    return 1e9 * best / n


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer rays and sizes")
    args = ap.parse_args()
    n = 1 << (17 if args.quick else 20)
    reps = 3 if args.quick else 5
    sizes = (0, 2, 4, 8, 16) if args.quick else (0, 1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20)
    rng = np.random.default_rng(7)
    print(f"closest hits of {n:,} bounce rays, CPU-ns a ray (best of {reps}; both PoCL cores "
          f"counted); FLAT_MAX = {FLAT_MAX}")
    print(f"{'mesh':<16}  {'triangles':>9}  {'BVH pairs':>9}  {'flat':>7}  {'flat / BVH':>10}  "
          f"agree")
    from clcache.scene import load_scene
    default = load_scene(None)
    meshes = [("default scene", default.vertices, default.faces)]
    meshes += [(f"room + {k} boxes", *room(k, rng)) for k in sizes]
    failed = False
    for name, v, f in meshes:
        o, d = bounce_rays(v, f, n, rng)
        bvh, flat = Accel(v, f, flat=False), Accel(v, f, flat=True)
        o4, d4 = bvh.pack_rays(o, d)
        ob, db = bvh.device.to_device(o4), bvh.device.to_device(d4)
        a, b = [], []
        for _ in range(2):  # alternating, to share the machine's slow stretches
            a.append(cpu_ns(bvh, ob, db, n, reps))
            b.append(cpu_ns(flat, ob, db, n, reps))
        tb, pb = bvh.intersect(o, d)
        tf, pf = flat.intersect(o, d)
        agree = np.mean((tb == tf) & (pb == pf))
        failed |= agree < 0.999
        print(f"{name:<16}  {len(f):>9}  {min(a):>9.1f}  {min(b):>7.1f}  {min(b) / min(a):>10.2f}  "
              f"{100 * agree:.2f}%")
    print("note: flat tests every triangle against eight rays in float8 lanes; the BVH takes "
          "two rays a work-item through 8-wide nodes (cl/traverse.h)")
    print("note: 'agree' = same t and triangle; an exact tie between two triangles may name "
          "either")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
