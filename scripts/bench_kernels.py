#!/usr/bin/env python
"""Benchmarks of clcache's BVH build, traversal kernels and path tracer, side by side with
Embree (through ``embreex``, single-threaded) and Mitsuba 3 (``llvm_ad_rgb``), validating
while it times: where two implementations answer the same question, their answers are
compared and the script exits with status 1 if they disagree on more than 1% of the rays (or
the two renders' channel means differ by more than 3%). Timings are reported, never asserted.

    python scripts/bench_kernels.py [--quick]

``--quick`` shrinks every size so the run finishes in under a minute.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
BEDROOM = REPO / "scenes" / "bedroom"
sys.path.insert(0, str(HERE))

FAILURES: list[str] = []
AGREE_MIN = 0.99
LOCALS = (16, 64, 256)
OTHERS_NOTE = ("other CPU % = share of the machine's CPUs used by other processes during the "
               "best run (worst over a row's timings; /proc/stat minus this process); clcache (2 threads) loses "
               "more to outside load than embreex (1 thread), so compare rows near 0")
MEAN_TOL = 0.03


# ----------------------------------------------------------------------------- output

def fmt(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return f"{int(x):,}"
    if not np.isfinite(x):
        return str(x)
    return f"{x:.{nd}f}"


def table(title, headers, rows, notes=()):
    """Print an aligned plain-text table: text columns left-aligned, numbers right-aligned."""
    cells = [[fmt(c) for c in r] for r in rows]
    w = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    numeric = [all(_isnum(r[i]) for r in rows) and rows for i in range(len(headers))]

    def line(vals):
        return "  ".join(v.rjust(w[i]) if numeric[i] else v.ljust(w[i])
                         for i, v in enumerate(vals)).rstrip()

    print(f"\n== {title}")
    print(line(headers))
    print("  ".join("-" * x for x in w))
    for r in cells:
        print(line(r))
    for n in notes:
        print(f"  note: {n}")
    sys.stdout.flush()


def _isnum(v):
    return v is None or isinstance(v, (int, float, np.integer, np.floating))


def check(what, frac, minimum=AGREE_MIN):
    ok = frac >= minimum
    if not ok:
        FAILURES.append(f"{what}: agreement {frac:.4%} < {minimum:.0%}")
    return ok


def peak_rss_mib():
    """(VmHWM from /proc/self/status, ru_maxrss), both MiB."""
    hwm = None
    try:
        for ln in open("/proc/self/status"):
            if ln.startswith("VmHWM:"):
                hwm = int(ln.split()[1]) / 1024
    except OSError:
        pass
    return hwm, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


QUIET_PCT = 10.0
EXTRA_REPS = 4
RENDER_PAIRS = 5  # alternating (clcache, Mitsuba) render pairs for the target's ratio: with 3,
# one noisy stretch read 0.967, 1.132, 0.811 (median 0.967) where calm runs agree within 2%
FRESH_BUILDS = 3  # first BVH builds in fresh processes, for the build target


def timed(fn, reps, extra=EXTRA_REPS):
    """Run ``fn`` ``reps`` times (and up to ``extra`` more while no run was quiet, i.e. had
    other processes below QUIET_PCT % of the CPUs); returns (best wall time, other CPU % of
    that run, fn's first result)."""
    best, best_pct, res, quiet = np.inf, None, None, False
    for i in range(reps + extra):
        if i >= reps and quiet:
            break
        with Others() as o:
            t0 = time.perf_counter()
            r = fn()
            dt = time.perf_counter() - t0
        if i == 0:
            res = r
        quiet = quiet or (o.pct is not None and o.pct < QUIET_PCT)
        if dt < best:
            best, best_pct = dt, o.pct
    return best, best_pct, res


def worst(*pcts):
    v = [p for p in pcts if p is not None]
    return max(v) if v else None


class Others:
    """CPU share used by *other* processes while the block ran: (system busy time from
    /proc/stat - this process's and its children's CPU time) / (wall time x CPUs).
    Timings are only comparable when it is near 0 (this is a shared 2-core machine)."""

    @staticmethod
    def _busy():
        try:
            with open("/proc/stat") as fh:
                v = [int(x) for x in fh.readline().split()[1:]]
            return (sum(v[:8]) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError):
            return None

    @staticmethod
    def _mine():
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    def __enter__(self):
        self.t0, self.b0, self.m0 = time.perf_counter(), self._busy(), self._mine()
        return self

    def __exit__(self, *exc):
        dt = time.perf_counter() - self.t0
        b1 = self._busy()
        if self.b0 is None or b1 is None or dt <= 0:
            self.pct = None
        else:
            other = (b1 - self.b0) - (self._mine() - self.m0)
            self.pct = max(0.0, 100 * other / (dt * (os.cpu_count() or 1)))
        return False


# ----------------------------------------------------------------------------- meshes, rays

def synthetic_mesh(subdiv):
    import trimesh
    t0 = time.perf_counter()
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    return (np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64),
            time.perf_counter() - t0)


def bedroom_meshes():
    """Concatenated vertices/faces of every models/*.ply, or (None, None, why)."""
    paths = sorted(glob.glob(str(BEDROOM / "models" / "*.ply")))
    if not paths:
        return None, None, f"{BEDROOM / 'models'} has no *.ply (folder absent: " \
                           f"{not (BEDROOM / 'models').is_dir()})"
    import trimesh
    vs, fs, off = [], [], 0
    for p in paths:
        m = trimesh.load(p, process=False)
        vs.append(np.asarray(m.vertices, np.float64))
        fs.append(np.asarray(m.faces, np.int64) + off)
        off += len(m.vertices)
    return np.concatenate(vs), np.concatenate(fs), f"{len(paths)} PLY files"


def bedroom_camera():
    """(camera-to-world, fov) from scene.pbrt's Transform/Camera lines, or None."""
    import re
    try:
        txt = (BEDROOM / "scene.pbrt").read_text()
        m = re.search(r"^\s*Transform\s*\[([^\]]*)\]", txt, re.M)
        f = re.search(r'Camera\s+"perspective"\s+"float fov"\s*\[\s*([-0-9.eE+]+)', txt)
        w2c = np.array([float(x) for x in m.group(1).split()]).reshape(4, 4).T  # column-major
        return np.linalg.inv(w2c), float(f.group(1))
    except Exception:  # noqa: BLE001 - any parse problem: fall back to a generic camera
        return None


def camera_rays(to_world, fov, w, h):
    from clcache.scene.model import screen_scale
    sx, sy = screen_scale(fov, w, h)
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    x = (2 * px / w - 1) * sx
    y = (1 - 2 * py / h) * sy
    c = np.asarray(to_world, np.float64)
    d = x.reshape(-1, 1) * c[:3, 0] + y.reshape(-1, 1) * c[:3, 1] + c[:3, 2]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(c[:3, 3], d.shape)
    return np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)


def random_rays(lo, hi, n, seed):
    rng = np.random.default_rng(seed)
    o = rng.uniform(lo, hi, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o.astype(np.float32), d.astype(np.float32)


# ----------------------------------------------------------------------------- clcache side

class ClRays:
    """Rays uploaded once, so kernels can be timed alone."""

    def __init__(self, acc, o, d, tmax):
        dev = acc.device
        self.acc, self.n = acc, len(o)
        o4, d4 = acc.pack_rays(o, d, tmax)  # in the device units of acc.unit
        dev.queue.finish()
        t0 = time.perf_counter()
        self.ob, self.db = dev.to_device(o4), dev.to_device(d4)
        dev.queue.finish()
        self.upload_s = time.perf_counter() - t0
        self.tb, self.sb, self.ub = dev.empty(4 * self.n), dev.empty(4 * self.n), dev.empty(self.n)

    def args(self, kname):
        a = self.acc
        outs = (self.tb, self.sb) if kname.startswith("intersect") else (self.ub,)
        return (self.ob, self.db, a.nodes, a.tris, *outs, np.int32(self.n))

    def _launch(self, kname, local):
        from clcache.accel.accel import ray_pairs
        dev = self.acc.device
        k = dev.kernel("accel/accel.cl", kname, self.acc.defines)
        args = self.args(kname)
        items = (self.acc.work_items(self.n, kname.endswith("_coherent"))
                 if kname.startswith("intersect") else ray_pairs(self.n))

        def go():
            dev.queue.finish()
            dev.run(k, items, *args, local=local)  # two rays per work-item, or eight
            dev.queue.finish()
        return go

    def time_kernel(self, kname, local=None, reps=3):
        """(best wall time of one launch, other CPU % during it); see :func:`timed`. One
        untimed launch first (PoCL compiles a work-group function per local size)."""
        go = self._launch(kname, local)
        go()
        t, pct, _ = timed(go, reps)
        return t, pct

    def sweep(self, kname, locals_, reps=3):
        """(best time, other CPU %) per local size, the sizes interleaved rep by rep so that
        a burst of outside load hits them alike, plus extra rounds while any size has no
        quiet rep yet."""
        gos = [self._launch(kname, L) for L in locals_]
        for go in gos:  # untimed: PoCL compiles a work-group function per local size
            go()
        best = [(np.inf, None, False)] * len(gos)
        for r in range(reps + EXTRA_REPS):
            if r >= reps and all(q for _, _, q in best):
                break
            for i, go in enumerate(gos):
                t, pct, _ = timed(go, 1, extra=0)
                quiet = pct is not None and pct < QUIET_PCT
                bt, bp, bq = best[i]
                if t < bt:
                    bt, bp = t, pct
                best[i] = (bt, bp, bq or quiet)
        return [(t, p) for t, p, _ in best]

    def closest(self):
        import pyopencl as cl
        t = np.empty(self.n, np.float32)
        s = np.empty(self.n, np.int32)
        q = self.acc.device.queue
        cl.enqueue_copy(q, t, self.tb)
        cl.enqueue_copy(q, s, self.sb)
        return self.acc.scene_t(t), np.append(self.acc.prim_order, -1)[s]

    def any(self):
        import pyopencl as cl
        u = np.empty(self.n, np.uint8)
        cl.enqueue_copy(self.acc.device.queue, u, self.ub)
        return u.astype(bool)


COUNT_KERNEL = r"""
/* cl/traverse.h's visit step itself, built with COUNT_TESTS, used only by this benchmark to
 * report 8-wide node tests and triangle lanes per ray. */
__kernel void count_tests(__global const float4 *orig, __global const float4 *dir,
                          __global const float8 *nodes, __global const float *tris,
                          __global int2 *out, int n, int any_hit)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    Ray r = make_ray(orig[i].xyz, dir[i].xyz);
    Hit h;
    h.t = orig[i].w;
    h.slot = -1;
    Trav st;
    trav_begin(&st, tris, &r);
    while (!trav_step(&st, nodes, &r, &h, any_hit != 0))
        ;
    out[i] = (int2)(st.count[0], st.count[1]);
}
"""

_count_prg = {}


def count_tests(rays: ClRays, any_hit: bool, limit: int):
    """Mean (8-wide node tests, triangle lanes tested) per ray over the first ``limit`` rays."""
    import pyopencl as cl
    from clcache.core.device import assemble_source, define_options
    acc, dev = rays.acc, rays.acc.device
    opts = tuple(define_options({**acc.defines, "COUNT_TESTS": True}))
    if opts not in _count_prg:
        src = assemble_source("accel/traverse.h") + COUNT_KERNEL
        _count_prg[opts] = dev.build(src, opts, "the counting traversal")
    k = cl.Kernel(_count_prg[opts], "count_tests")
    n = min(rays.n, limit)
    out = dev.empty(8 * n)
    dev.run(k, n, rays.ob, rays.db, acc.nodes, acc.tris, out, np.int32(n), np.int32(any_hit))
    c = np.empty((n, 2), np.int32)
    cl.enqueue_copy(dev.queue, c, out)
    return c.mean(axis=0)


# ----------------------------------------------------------------------------- embree side

def embree_build(v, f):
    """(scene, build seconds incl. commit, threads alive after the build)."""
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh
    tris = np.ascontiguousarray(v[f], np.float32)  # the same float32 vertices clcache traces
    before = len(os.listdir("/proc/self/task"))
    t0 = time.perf_counter()
    s = rtcs.EmbreeScene()
    TriangleMesh(s, tris)
    s.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))  # first run commits
    dt = time.perf_counter() - t0
    return s, dt, f"{before} -> {len(os.listdir('/proc/self/task'))}"


def embree_closest(s, o, d):
    r = s.run(o, d, output=1)
    prim = r["primID"].astype(np.int64)
    return np.where(prim >= 0, r["tfar"], np.inf).astype(np.float32), prim


def ties(o, d, tris, prims, t_ref, rel=1e-5, eps=1e-6):
    """Per ray: does it also hit triangle ``prims`` (float64 Moller-Trumbore, barycentric
    slack ``eps``) at ``t_ref`` within ``rel``? True marks an exact tie (e.g. coincident
    coplanar triangles), where either prim is a correct closest hit."""
    if len(prims) == 0:
        return np.zeros(0, bool)
    oo, dd = o.astype(np.float64), d.astype(np.float64)
    v0, v1, v2 = (tris[prims, k].astype(np.float64) for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(dd, e2)
    det = np.einsum("ij,ij->i", e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = oo - v0
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        w = np.einsum("ij,ij->i", dd, q) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        return ((u >= -eps) & (w >= -eps) & (u + w <= 1 + eps) &
                (np.abs(t - t_ref) <= rel * np.abs(t_ref) + 1e-7))


def embree_any(s, o, d, tmax):
    dists = np.empty(len(o), np.float32)
    dists[:] = tmax  # a fresh writable array: embreex writes tfar into it
    return s.run(o, d, query="OCCLUDED", dists=dists) != -1


# ----------------------------------------------------------------------------- sections

def section_build(meshes):
    from clcache import Accel
    rows, accels, embrees = [], {}, {}
    for name, (v, f, src) in meshes.items():
        builds = []
        for _ in range(2):  # a second build only if the first shared the CPUs
            with Others() as oth:
                a = Accel(v, f)
            builds.append((a.build_s, oth.pct, a))
            if oth.pct is not None and oth.pct < QUIET_PCT:
                break
        _, pct, acc = min(builds, key=lambda b: b[0])
        del builds, a
        nodes = acc.bvh.nodes
        leaves = nodes["b"] >= 0
        es, edt, threads = embree_build(v, f)
        accels[name], embrees[name] = acc, es
        rows.append([name, len(f), acc.build_s, len(f) / acc.build_s / 1e6, len(nodes),
                     int(leaves.sum()), acc.bvh.depth, float(nodes["b"][leaves].mean()),
                     acc.nbytes / 2**20, edt, len(f) / edt / 1e6, threads, pct])
    table("1. BVH build (clcache: numpy binned SAH, 16 bins, max_leaf 4; Embree: embreex default)",
          ["mesh", "tris", "clcache s", "Mtris/s", "nodes", "leaves", "depth", "tris/leaf",
           "BVH+tris MiB", "embree s", "embree Mtris/s", "proc threads", "other CPU %"], rows,
          [f"{k}: {v[2]}" for k, v in meshes.items()] +
          ["clcache build = Accel.build_s (numpy; meshes of >= 0.5M triangles build subtrees "
           f"in this process and {os.cpu_count() - 1} worker process(es) started with the build, "
           "its start-up counted; host only, upload excluded); built twice if other "
           f"processes used >= {QUIET_PCT:.0f}% of the CPUs the first time; 'nodes' are the "
           "binary builder's, which the device traverses collapsed to 8-wide nodes",
           "embree s = scene creation + commit (its first run); Embree builds with its own "
           "task threads; 'proc threads' = this process's threads before -> after the Embree build",
           "leaf counts include empty leaves, if any; depth counts nodes root to deepest leaf"])
    return accels, embrees, {k: r[3] for k, r in zip(meshes, rows)}


def fresh_builds(v, f, n):
    """``Accel.build_s`` of the first build in each of ``n`` fresh Python processes (a user's
    render builds once, in a new process); the mesh travels as a .npz."""
    with tempfile.TemporaryDirectory() as tmp:
        mesh = Path(tmp) / "mesh.npz"
        np.savez(mesh, v=v, f=f)
        out = []
        for _ in range(n):
            p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--_build-child",
                                str(mesh)], capture_output=True, text=True)
            try:
                out.append(float(p.stdout.strip().splitlines()[-1]))
            except (ValueError, IndexError):
                raise SystemExit(f"build child failed (rc={p.returncode}): "
                                 f"{p.stderr.strip()[-300:]}")
        return out


def build_child(mesh):
    """One first build in this fresh process; prints its seconds."""
    from clcache import Accel
    m = np.load(mesh)
    print(Accel(m["v"], m["f"]).build_s)


def section_traversal(meshes, accels, embrees, ray_sets, reps, count_limit):
    tris32 = {k: np.asarray(v[f], np.float32) for k, (v, f, _) in meshes.items()}
    rows, vrows, lrows, crows = [], [], [], []
    targets = {}
    breakdown = None

    def record(mname, rname, query, rays, kname, kernel, e2e, embree):
        """Throughput, local-size sweep and test-count rows of one query on one ray set;
        ``kname`` is the kernel timed (the coherent sets' packets), and the pairs kernel is
        timed beside it where that is another."""
        n = rays.n
        (k_s, k_p), (e2e_s, e2e_p), (em_s, em_p) = kernel, e2e, embree
        pairs = ("occluded" if query == "any" else "intersect") + "_rays"
        pr_s, pr_p = rays.time_kernel(pairs, reps=reps) if kname != pairs else (k_s, k_p)
        rows.append([mname, rname, query, n, n / k_s / 1e6, n / pr_s / 1e6, n / e2e_s / 1e6,
                     n / em_s / 1e6, em_s / k_s, em_s / e2e_s,
                     worst(k_p, pr_p, e2e_p, em_p)])
        targets[(mname, rname, query)] = (n / k_s / 1e6, n / e2e_s / 1e6, n / em_s / 1e6)
        sw = rays.sweep(kname, LOCALS, reps)
        lrows.append([mname, rname, query, *(n / t / 1e6 for t, _ in sw),
                      worst(*(p for _, p in sw))])
        nb, nt = count_tests(rays, query == "any", count_limit)
        crows.append([mname, rname, query, nb, nt, pr_s / n * 2 * 1e9,
                      pr_s * 2 * 1e9 / (n * (nb + nt))])

    for mname, sets in ray_sets.items():
        acc, es = accels[mname], embrees[mname]
        for rname, (o, d, tmax_any) in sets.items():
            n = len(o)
            coh = rname.startswith("coherent")  # camera rays: packets, as the renderer's
            kinds = "_coherent" if coh else "_rays"  # closest hit only: any hit is pairs
            # ---- closest hit
            rays = ClRays(acc, o, d, np.inf)
            k_s, k_p = rays.time_kernel("intersect" + kinds, reps=reps)
            t_cl, p_cl = rays.closest()
            e2e_s, e2e_p, (t_e2e, p_e2e) = timed(lambda: acc.intersect(o, d, coherent=coh),
                                                 reps)
            em_s, em_p, (t_em, p_em) = timed(lambda: embree_closest(es, o, d), reps)
            same_api = np.array_equal(p_e2e, p_cl) and np.array_equal(t_e2e, t_cl)
            if not same_api:
                FAILURES.append(f"{mname}/{rname}: Accel.intersect differs from the bare kernel")
            hit_cl, hit_em = p_cl >= 0, p_em >= 0
            hm = float(np.mean(hit_cl == hit_em))
            both = hit_cl & hit_em
            nboth = max(int(both.sum()), 1)
            pa = float(np.sum(p_cl[both] == p_em[both])) / nboth if both.any() else 1.0
            dis = np.flatnonzero(both & (p_cl != p_em))
            tie = ties(o[dis], d[dis], tris32[mname], p_em[dis], t_cl[dis])
            pat = pa + float(tie.sum()) / nboth
            rel = np.abs(t_cl[both] - t_em[both]) / np.maximum(t_em[both], 1e-6)
            ta = float(np.mean(rel <= 1e-4)) if both.any() else 1.0
            ok = all([check(f"{mname}/{rname} closest hit/miss", hm),
                      check(f"{mname}/{rname} closest prim (incl. exact ties)", pat),
                      check(f"{mname}/{rname} closest t (rel 1e-4)", ta)])
            vrows.append([mname, rname, "closest", n, float(hit_cl.mean() * 100),
                          float(hit_em.mean() * 100), hm * 100, pa * 100,
                          100 * float(tie.sum()) / nboth, pat * 100, ta * 100,
                          float(rel.max()) if both.any() else 0.0, "ok" if ok else "FAIL"])
            record(mname, rname, "closest", rays, "intersect" + kinds, (k_s, k_p),
                   (e2e_s, e2e_p), (em_s, em_p))
            if mname == "bedroom" and rname == "incoherent" or breakdown is None:
                breakdown = (mname, rname, e2e_breakdown(acc, o, d))
            del rays
            # ---- any hit
            rays = ClRays(acc, o, d, tmax_any)
            k_s, k_p = rays.time_kernel("occluded_rays", reps=reps)
            occ_cl = rays.any()
            e2e_s, e2e_p, occ_e2e = timed(lambda: acc.occluded(o, d, tmax_any), reps)
            em_s, em_p, occ_em = timed(lambda: embree_any(es, o, d, tmax_any), reps)
            if not np.array_equal(occ_e2e, occ_cl):
                FAILURES.append(f"{mname}/{rname}: Accel.occluded differs from the bare kernel")
            oa = float(np.mean(occ_cl == occ_em))
            ok = check(f"{mname}/{rname} any-hit occluded", oa)
            vrows.append([mname, rname, "any", n, float(occ_cl.mean() * 100),
                          float(occ_em.mean() * 100), oa * 100, None, None, None, None,
                          None, "ok" if ok else "FAIL"])
            record(mname, rname, "any", rays, "occluded_rays", (k_s, k_p), (e2e_s, e2e_p),
                   (em_s, em_p))
            del rays

    table("2a. Traversal throughput, Mrays/s (clcache: PoCL CPU, 2 compute units; "
          "Embree: embreex, 1 thread)",
          ["mesh", "rays", "query", "N", "cl kernel", "cl pairs", "cl end-to-end",
           "embreex 1T", "cl kernel / embree", "cl e2e / embree", "other CPU %"],
          rows,
          ["cl kernel = one launch (local size 64, the Device.run default) between "
           "queue.finish() calls, rays already on the device, outputs left there: coherent "
           "closest hits in packets of eight (intersect_coherent, Accel.intersect(..., "
           "coherent=True), as the renderer traces its camera rays), everything else in pairs "
           "(intersect_rays / occluded_rays); cl pairs = the pairs kernel on the same rays",
           f"every time is the best of {reps} runs, plus up to {EXTRA_REPS} more while no run "
           f"had other processes below {QUIET_PCT:.0f}% of the CPUs",
           "cl end-to-end = Accel.intersect / Accel.occluded on (N,3) float32 arrays: float4 "
           "packing (in device units, Accel.unit), upload, kernel, download, t to scene "
           "units, prim_order lookup",
           "embreex 1T = EmbreeScene.run (a serial Cython loop of rtcIntersect1 / "
           "rtcOccluded1 in the calling thread; closest with output=1, so tfar+primID+u,v,Ng "
           "are written, as clcache writes t+slot)",
           "coherent = pinhole camera rays, one per pixel centre; incoherent = uniform origins "
           "in the mesh bounds, uniform directions; any-hit: coherent tmax = inf, incoherent "
           "tmax = U(0, half the bounds diagonal) per ray",
           "the clcache/embree ratios compare 2 PoCL cores against 1 Embree thread",
           OTHERS_NOTE])
    table("2b. Validation: clcache vs Embree on the same rays (fails the run below 99%)",
          ["mesh", "rays", "query", "N", "cl hit/occl %", "embree %", "hit/miss agree %",
           "prim same %", "ties %", "prim agree %", "t agree %", "max rel dt", "status"],
          vrows,
          ["prim and t columns are over rays both hit; t agrees when |dt|/t <= 1e-4",
           "prim same = identical triangle; ties = different triangle, but the ray also hits "
           "Embree's triangle at clcache's t (rel 1e-5, float64 re-test): coincident coplanar "
           "triangles, where both answers are right; prim agree = same + ties (checked >= 99%)",
           "Embree scene is non-robust (embreex default); clcache's triangle test is "
           "watertight: rays through shared edges may pick either neighbour"])
    table("2c. Work-group size sweep, kernel-only Mrays/s (Device.run(..., local=N); the "
          "'cl kernel' of 2a)",
          ["mesh", "rays", "query", *(f"local {L}" for L in LOCALS), "other CPU %"], lrows,
          ["one untimed launch per local size first: PoCL JIT-compiles a work-group "
           f"function per local size; best of {reps}, local sizes interleaved per rep",
           OTHERS_NOTE])
    table("2d. Where traversal time goes (the traversal step itself, built with counters, first "
          f"{count_limit:,} rays of each set)",
          ["mesh", "rays", "query", "node tests/ray", "tri lanes/ray", "core-ns/ray",
           "core-ns/test"], crows,
          ["core-ns = kernel wall time x 2 cores; a node test tests the 8 children's boxes "
           "at once; tri lanes = triangles tested (up to 4 per float4 test); a 'test' in "
           "core-ns/test is one node test or one triangle lane",
           "counts and times are the per-ray step's (the pairs kernels), coherent rows too"])
    if breakdown:
        mname, rname, b = breakdown
        table(f"2e. Accel.intersect end-to-end breakdown ({mname}, {rname}, N={b['n']:,})",
              ["step", "ms", "% of total"],
              [[k, v * 1e3, 100 * v / b["total"]] for k, v in b.items()
               if k not in ("n", "total")] + [["total (sum)", b["total"] * 1e3, 100.0]],
              ["the same steps Accel.intersect performs, timed one by one with "
               "queue.finish() between them"])
    return targets


def e2e_breakdown(acc, o, d):
    import pyopencl as cl
    dev, q = acc.device, acc.device.queue
    n = len(o)
    out = {"n": n}
    q.finish()
    t0 = time.perf_counter()
    o4, d4 = acc.pack_rays(o, d)
    t1 = time.perf_counter()
    ob, db = dev.to_device(o4), dev.to_device(d4)
    tb, sb = dev.empty(4 * n), dev.empty(4 * n)
    q.finish()
    t2 = time.perf_counter()
    k = dev.kernel("accel/accel.cl", "intersect_rays", acc.defines)
    dev.run(k, acc.work_items(n), ob, db, acc.nodes, acc.tris, tb, sb, np.int32(n))
    q.finish()
    t3 = time.perf_counter()
    t = np.empty(n, np.float32)
    s = np.empty(n, np.int32)
    cl.enqueue_copy(q, t, tb)
    cl.enqueue_copy(q, s, sb)
    q.finish()
    t4 = time.perf_counter()
    acc.scene_t(t), np.append(acc.prim_order, -1)[s]
    t5 = time.perf_counter()
    out.update({"pack float4 (numpy)": t1 - t0, "upload (to_device x2 + alloc)": t2 - t1,
                "kernel": t3 - t2, "download (t, slot)": t4 - t3,
                "t to scene units, prim_order lookup": t5 - t4})
    out["total"] = t5 - t0
    return out


def section_render(res, spp, max_depth):
    from clcache import Pipeline, RenderSettings
    from clcache.scene import load_scene
    scene = load_scene(None)
    settings = dict(spp=spp, max_depth=max_depth, resolution=res)
    w, h = res
    nsamp = w * h * spp
    rows = []
    t0 = time.perf_counter()
    r = Pipeline(scene)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    r.render(RenderSettings(seed=1, **settings))
    warm = time.perf_counter() - t0
    cl_s, cl_p, img_cl = timed(lambda: r.render(RenderSettings(seed=0, **settings)).image(),
                               1, extra=2)
    dev = r.device.device
    rows.append(["clcache", f"PoCL {dev.max_compute_units} CU", setup, warm, cl_s,
                 nsamp / cl_s / 1e6, *img_cl.reshape(-1, 3).mean(axis=0), cl_p])
    notes = [f"{w}x{h}, {spp} spp, max depth {max_depth} (pbrt count; Mitsuba max_depth "
             f"{max_depth + 1}); timed = second render (the first compiles/JIT-s kernels), "
             f"repeated up to 2 more times while other processes used >= {QUIET_PCT:.0f}% "
             "of the CPUs",
             "setup = Pipeline(scene) (BVH + kernel build) / mi.load_dict; "
             "first = warm-up render incl. JIT"]
    out = {"clcache": nsamp / cl_s / 1e6, "mitsuba": None}

    import _mitsuba_ref as mr
    mi, dr, note = mr.import_mitsuba("llvm_ad_rgb")
    if mi is None:
        notes.append(f"Mitsuba skipped: {note}")
    else:
        notes.append(f"Mitsuba {mi.__version__} (drjit {dr.__version__}), variant "
                     f"{mi.variant()}, path integrator (rr_depth 5 default; clcache starts "
                     f"roulette at depth 3), independent sampler, box rfilter; {note}")
        t0 = time.perf_counter()
        ms = mi.load_dict(mr.scene_dict(mi, scene, res, spp, max_depth))
        msetup = time.perf_counter() - t0
        t0 = time.perf_counter()
        np.asarray(mi.render(ms, seed=1))
        mwarm = time.perf_counter() - t0
        mi_s, mi_p, img_mi = timed(lambda: np.asarray(mi.render(ms, seed=0), np.float64),
                                   1, extra=2)
        mean_mi = img_mi.reshape(-1, 3).mean(axis=0)
        rows.append(["mitsuba", f"drjit {dr.thread_count()} thr", msetup, mwarm, mi_s,
                     nsamp / mi_s / 1e6, *mean_mi, mi_p])
        mean_cl = img_cl.reshape(-1, 3).mean(axis=0)
        reld = mean_cl / mean_mi - 1
        rows.append(["cl/mitsuba - 1 (%)", "", None, None, None, None, *(100 * reld), None])
        for c, x in zip("RGB", reld):
            if abs(x) > MEAN_TOL:
                FAILURES.append(f"render mean {c}: clcache vs Mitsuba differ by {x:.2%} "
                                f"(> {MEAN_TOL:.0%})")
        b = 16 if w % 16 == 0 and h % 16 == 0 else 1
        blk = lambda im: im.reshape(h // b, b, w // b, b, 3).mean(axis=(1, 3))  # noqa: E731
        bl = float(np.abs(blk(img_cl) - blk(img_mi)).mean() / blk(img_mi).mean())
        notes.append(f"image structure: mean |clcache - Mitsuba| over {b}x{b}-pixel blocks = "
                     f"{bl:.2%} of the mean (catches flips / camera mismatches; noise-limited)")
        out["mitsuba"] = nsamp / mi_s / 1e6
        # both timed once more in alternating pairs: the machine's speed drifts by up to 25%
        # between the two timings above, and a pair's ratio is taken in one stretch of it.
        # Each pair renders new seeds, so with the timed images the pairs also give each
        # renderer's per-pixel variance: samples/s alone hides how noisy a sample is
        # CPU time (this process: PoCL's and drjit's threads) beside the wall time: a
        # stretch where the host lends the cores out slows the wall clock, not the CPU
        # clock, so the CPU ratio shows whether a pair's wall ratio is the code or the host
        pr, pc, imgs, times = [], [], {"cl": [img_cl], "mi": [img_mi]}, {"cl": [], "mi": []}
        for k in range(RENDER_PAIRS):
            t, c = {}, {}
            for who in (("cl", "mi") if k % 2 == 0 else ("mi", "cl")):
                fn = (lambda: r.render(RenderSettings(seed=k + 1, **settings)).image()) \
                    if who == "cl" else (lambda: np.asarray(mi.render(ms, seed=k + 1)))
                c0, t0 = time.process_time(), time.perf_counter()
                imgs[who].append(np.asarray(fn(), np.float64))
                t[who] = time.perf_counter() - t0
                c[who] = time.process_time() - c0
                times[who].append(t[who])
            pr.append(t["mi"] / t["cl"])
            pc.append(c["mi"] / c["cl"])
        out["pairs"], out["cpu_pairs"] = pr, pc
        notes.append(f"alternating pairs (clcache, Mitsuba), samples/s ratio of each: "
                     f"{', '.join(f'{x:.3f}' for x in pr)}; median {np.median(pr):.3f} "
                     "(the target's figure); the same pairs' CPU-time ratio (Mitsuba CPU s / "
                     f"clcache CPU s): {', '.join(f'{x:.3f}' for x in pc)}")
        out["efficiency"] = eff = render_efficiency(imgs, times)
        notes.append(f"efficiency = 1 / (MSE x time), MSE = the mean per-pixel variance of "
                     f"{len(imgs['cl'])} renders of different seeds (both renderers are "
                     f"unbiased and agree in mean, so it is each one's expected squared error); "
                     f"variance clcache {eff['var_cl']:.3e}, Mitsuba {eff['var_mi']:.3e} "
                     f"(clcache's roulette starts at depth 3, Mitsuba's at 5); at equal time "
                     f"clcache's error is {1 / eff['ratio']:.2f}x Mitsuba's")
    prof = profile_render(r, RenderSettings(seed=2, **settings))
    table("3. Render: default Cornell box", ["renderer", "threads", "setup s", "first s",
                                             "timed s", "Msamples/s", "mean R", "mean G",
                                             "mean B", "other CPU %"], rows,
          notes + [OTHERS_NOTE.replace("the row was", "the timed render was")])
    total, rows2 = prof
    extend_rays, shadow_rays = (
        (f"eight (a mesh of {r.accel.num_triangles} triangles: every triangle against eight "
         "rays in lanes, no BVH; scripts/bench_flat.py)",
         "eight (sorted by dominant axis; eight sharing it as one packet through the BVH)")
        if r.accel.flat else ("two", "two"))
    table("3b. clcache render time by kernel (one more render, queue.finish() after every "
          "launch)", ["kernel", "launches", "work-items", "s", "% of render",
                      "M items/s"], rows2,
          [f"render wall {total:.2f} s; 'host + sync' is the rest: Python, enqueue and the "
           "per-bounce counter read-backs",
           f"extend = closest hit per path, {extend_rays} a work-item; shadow = any hit per "
           f"NEE ray, {shadow_rays} a work-item; extend_coherent = the camera's rays "
           "(depth 0), eight a work-item as one packet; shade includes BSDF/light sampling "
           "and queue compaction, one path per work-item"])
    return out


def render_efficiency(imgs, times):
    """Equal-time comparison of two unbiased renderers from a few renders each of different
    seeds: the mean per-pixel variance (ddof 1) is one render's expected MSE, so
    var x median time compares them at equal time (ratio > 1: clcache ahead)."""
    var = {who: float(np.var(np.array(v), axis=0, ddof=1).mean()) for who, v in imgs.items()}
    t = {who: float(np.median(v)) for who, v in times.items()}
    return {"var_cl": var["cl"], "var_mi": var["mi"],
            "ratio": var["mi"] * t["mi"] / (var["cl"] * t["cl"])}


def profile_render(r, settings):
    """Render once with every Device.run wrapped: per kernel name launches, work-items
    and time between queue.finish() calls."""
    dev = r.device
    orig = dev.run
    stats = {}

    def run(kernel, n, *args, **kw):
        dev.queue.finish()
        t0 = time.perf_counter()
        ev = orig(kernel, n, *args, **kw)
        dev.queue.finish()
        st = stats.setdefault(kernel.function_name, [0, 0, 0.0])
        st[0] += 1
        st[1] += int(n)
        st[2] += time.perf_counter() - t0
        return ev

    dev.run = run
    try:
        t0 = time.perf_counter()
        r.render(settings)
        total = time.perf_counter() - t0
    finally:
        del dev.run
    rows = [[k, v[0], v[1], v[2], 100 * v[2] / total, v[1] / v[2] / 1e6 if v[2] else None]
            for k, v in sorted(stats.items(), key=lambda kv: -kv[1][2])]
    rest = total - sum(v[2] for v in stats.values())
    rows.append(["host + sync", None, None, rest, 100 * rest / total, None])
    return total, rows


def mem_child(what, quick):
    """Run one workload in this (fresh) process and print its peak RSS as JSON."""
    t0 = time.perf_counter()
    info = {}
    if what == "baseline":
        from clcache import get_device
        get_device().queue.finish()
    elif what == "render":
        from clcache import Pipeline, RenderSettings
        from clcache.scene import load_scene
        spp = 1 if quick else 4
        r = Pipeline(load_scene(None))
        r.render(RenderSettings(spp=spp, max_depth=7, resolution=(1280, 720), seed=0))
        info["spp"] = spp
    elif what == "bedroom":
        from clcache import Pipeline, RenderSettings
        from clcache.scene import load_scene
        spp = 1 if quick else 4
        scene = load_scene(str(BEDROOM / "scene.pbrt"), skip_missing=True)
        r = Pipeline(scene)
        r.render(RenderSettings(spp=spp, max_depth=scene.max_depth, resolution=(1280, 720),
                                seed=0))
        info["device MiB"] = r.accel.nbytes / 2**20
        info["tris"] = scene.num_triangles
        info["spp"] = spp
    hwm, maxrss = peak_rss_mib()
    info.update({"VmHWM": hwm, "ru_maxrss": maxrss, "s": time.perf_counter() - t0})
    print(json.dumps(info))


def section_memory(quick, have_bedroom):
    rows = []
    jobs = [("baseline", "import clcache + PoCL device/context")]
    jobs.append(("render", f"1280x720, {1 if quick else 4} spp, max depth 7, default scene"))
    if have_bedroom:
        jobs.append(("bedroom", f"bedroom scene, 1280x720, {1 if quick else 4} spp, its depth"))
    for what, desc in jobs:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--_mem-child", what]
        if quick:
            cmd.append("--quick")
        p = subprocess.run(cmd, capture_output=True, text=True)
        try:
            info = json.loads(p.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            rows.append([what, desc, None, None, None, f"failed rc={p.returncode}: "
                         f"{p.stderr.strip()[-200:]}"])
            continue
        extra = f"BVH+tris {info['device MiB']:.1f} MiB, {info['tris']:,} tris" \
            if "device MiB" in info else ""
        rows.append([what, desc, info["VmHWM"], None, info["s"], extra])
    hwm, maxrss = peak_rss_mib()
    rows.append(["this process", "whole benchmark so far", hwm, maxrss, None, ""])
    table("4. Peak resident memory (each workload in a fresh Python process)",
          ["workload", "what", "VmHWM MiB", "ru_maxrss MiB", "s", "notes"], rows,
          ["target: a 1280x720 bedroom render below 2 GiB peak resident memory; paths in "
           "flight are bounded by max_paths (2^20 by default)",
           "on PoCL's CPU device, device buffers are host memory and count in RSS",
           "ru_maxrss is shown for this process only: a child's ru_maxrss starts at the parent's "
           "peak (Linux keeps it across fork+exec), so VmHWM is the children's number"])


# ---------------------------------------------------------------------------------------------
# Ambient light cache (issue: photons/s, count sort vs numpy, lookups/s, preprocessing time)
# ---------------------------------------------------------------------------------------------
def _timeit(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def bench_cache(quick: bool) -> list[tuple[str, float, str, float]]:
    """Photon cache timings on the default scene; validates the sort against numpy."""
    import pyopencl.array as cla
    from clcache import Pipeline
    from clcache.cache.settings import CacheSettings
    from clcache.cache.sort import count_sort
    from clcache.scene import load_scene

    r = Pipeline(load_scene(None))
    d = r.device
    print("\n== Ambient light cache (default Cornell box scene, PoCL, 2 cores) ==")
    print(f"{'photons':>10} {'stored':>10} {'trace ms':>10} {'sort ms':>10} {'total ms':>10} "
          f"{'photons/s':>12}")
    pre = {}
    for n in ([1000, 100_000] if quick else [1000, 10_000, 100_000, 1_000_000]):
        r.build_cache(CacheSettings(photons=n))  # warm-up (kernels built, buffers touched)
        best = None
        for _ in range(5):  # best of 5: the machine's speed drifts between runs
            c = r.build_cache(CacheSettings(photons=n))
            t = (c.timings["photon_trace"], c.timings["photon_sort"])
            best = t if best is None or sum(t) < sum(best) else best
        pre[n] = sum(best)
        print(f"{n:>10} {c.photons_stored:>10} {1e3 * best[0]:>10.2f} {1e3 * best[1]:>10.2f} "
              f"{1e3 * sum(best):>10.2f} {n / best[0] / 1e6:>10.2f} M")

    print(f"\n{'keys':>10} {'buckets':>10} {'count sort ms':>14} {'numpy stable ms':>16} "
          f"{'speed-up':>9}  check")
    sort_speed = {}
    for n in ([1_000_000] if quick else [1_000_000, 10_000_000]):
        rng = np.random.default_rng(0)
        nb = 1 << int(np.ceil(np.log2(2 * n)))
        keys = rng.integers(0, nb, n, dtype=np.uint32)
        dk = cla.to_device(d.queue, keys)
        count_sort(d, dk, nb)
        d.queue.finish()
        t = time.perf_counter()
        perm, start, count = count_sort(d, dk, nb)
        d.queue.finish()
        t_cl = time.perf_counter() - t
        t = time.perf_counter()
        ref = np.argsort(keys, kind="stable")
        t_np = time.perf_counter() - t
        ok = np.array_equal(perm.get(), ref)
        if not ok:
            raise SystemExit("count sort disagrees with np.argsort(kind='stable')")
        sort_speed[n] = t_np / t_cl
        print(f"{n:>10} {nb:>10} {1e3 * t_cl:>14.1f} {1e3 * t_np:>16.1f} {t_np / t_cl:>8.1f}x  "
              f"equal")

    c = r.build_cache(CacheSettings(photons=100_000, voxel=0.125))
    pos, nrm, _ = c.photons()
    m = 1 << 20
    rng = np.random.default_rng(1)
    pick = rng.integers(0, len(pos), m)
    x = pos[pick] + rng.normal(0, 0.02, (m, 3)).astype(np.float32)
    # warm-up at full size: PoCL compiles a kernel again at its first launch of 2^16 or more
    # work-items (a 1000-query warm-up left that compile in the timing: 2.4 M lookups/s)
    vals = c.lookup(x, nrm[pick], (0.5, 0.5, 0.5))
    t_l = min(_timeit(lambda: c.lookup(x, nrm[pick], (0.5, 0.5, 0.5))) for _ in range(3))
    print(f"\nlookups (100k photons, 1M queries near stored photons, incl. transfers, best of "
          f"3): {m / t_l / 1e6:.2f} M lookups/s, {np.mean(vals.max(1) > 0) * 100:.0f}% non-zero")
    from clcache import RenderSettings
    print(f"\n{'cut-off c':>9} {'PT depth c s':>13} {'cache at c s':>13} {'ratio':>6} "
          f"{'PT CPU s':>9} {'cache CPU s':>11} {'ratio':>6} {'pair CPU ratios':>22}  "
          "(256x256, 16 spp; best of 9 alternating pairs; pair ratios: median [quartiles]; "
          "depth = scattering events, pbrt convention)")
    ratios = {}
    for c in (1, 2, 3):
        pt_s = RenderSettings(spp=16, max_depth=c, resolution=(256, 256), seed=0)
        cs = RenderSettings(spp=16, max_depth=7, resolution=(256, 256), seed=0)
        cache = r.build_cache(CacheSettings(cutoff=c, photons=1000))
        r.render(pt_s), r.render(cs, cache=cache)  # warm-up
        runs = {"pt": lambda: r.render(pt_s), "cache": lambda: r.render(cs, cache=cache)}
        wall, cpu = {"pt": [], "cache": []}, {"pt": [], "cache": []}
        for rep in range(9):  # pairs, in turn order flipped: a drift in speed hits both alike
            for key in (("pt", "cache") if rep % 2 == 0 else ("cache", "pt")):
                c0 = time.process_time()
                wall[key].append(_timeit(runs[key]))
                cpu[key].append(time.process_time() - c0)
        # CPU time (PoCL's threads and the host): wall time also counts whatever else the
        # machine runs (the same code gave wall ratios of 0.56 to 1.11 at c=3 with another
        # process benchmarking beside it, CPU ratios 1.01-1.02). The target takes the median
        # of the pairs' ratios: at c=1, best-of-7 on each side read 0.94 to 1.13 in six runs
        # of one commit, the pairs' median 1.07 and 1.08 in two
        pr = np.array(cpu["cache"]) / np.array(cpu["pt"])
        ratios[c] = float(np.median(pr))
        w_pt, w_c, c_pt, c_c = (min(wall["pt"]), min(wall["cache"]), min(cpu["pt"]),
                                min(cpu["cache"]))
        q1, q3 = np.percentile(pr, [25, 75])
        print(f"{c:>9} {w_pt:>13.3f} {w_c:>13.3f} {w_c / w_pt:>6.2f} {c_pt:>9.3f} {c_c:>11.3f} "
              f"{c_c / c_pt:>6.2f} {ratios[c]:>9.3f} [{q1:.3f}-{q3:.3f}]")
    rows = [("preprocess 1k photons (ms)", 1e3 * pre[1000], "<=", 5.0)]
    for c, v in ratios.items():
        rows.append((f"cache render cost at c={c} / PT depth {c} (median pair CPU ratio)", v,
                     "<=", 1.05))
    if 1_000_000 in pre:
        rows.append(("preprocess 1M photons (ms)", 1e3 * pre[1_000_000], "<=", 200.0))
    for n, sp in sort_speed.items():
        rows.append((f"count sort {n:.0e} keys vs numpy (x)", sp, ">=", 5.0))
    return rows


def section_cache(quick: bool) -> list[tuple[str, float, str, float]]:
    """bench_cache in a fresh process, as a user's preprocessing runs: after the earlier
    sections (Embree's and drjit's threads, the ray sets), the 1M-photon preprocessing read
    214 ms in this process against 200-203 ms in a fresh one."""
    with tempfile.TemporaryDirectory() as tmp:
        rows = Path(tmp) / "rows.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--_cache-child", str(rows)]
        subprocess.run(cmd + (["--quick"] if quick else []), check=True)
        return [tuple(r) for r in json.loads(rows.read_text())]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (< 1 minute)")
    ap.add_argument("--_mem-child", dest="mem_child", help=argparse.SUPPRESS)
    ap.add_argument("--_cache-child", dest="cache_child", help=argparse.SUPPRESS)
    ap.add_argument("--_build-child", dest="build_child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.mem_child:
        return mem_child(args.mem_child, args.quick)
    if args.build_child:
        return build_child(args.build_child)
    if args.cache_child:
        sys.stdout.flush()
        Path(args.cache_child).write_text(json.dumps(bench_cache(args.quick)))
        return 0

    T0 = time.perf_counter()
    quick = args.quick
    subdiv = 7 if quick else 8
    cam_res = 256 if quick else 1024
    n_inc = (1 << 18) if quick else (1 << 20)
    reps = 1 if quick else 3
    render_res, render_spp = ((128, 128), 16) if quick else ((256, 256), 64)

    from clcache import get_device
    dev = get_device()
    import platform
    print(f"clcache bench_kernels{' --quick' if quick else ''}: device {dev.name} "
          f"({dev.device.max_compute_units} compute units, {dev.device.version}); "
          f"host {os.cpu_count()} CPUs, Python {platform.python_version()}, numpy "
          f"{np.__version__}")
    import hashlib
    import clcache
    pkg = Path(clcache.__file__).resolve().parent
    from clcache.core.device import cl_dir
    srcs = [pkg / "accel" / "bvh.py", pkg / "accel" / "accel.py", cl_dir() / "accel" / "traverse.h",
            cl_dir() / "accel" / "geometry.h"]
    try:
        print("load average at start (1/5/15 min): " + " ".join(open("/proc/loadavg").read().split()[:3]))
    except OSError:
        pass
    print("sources (sha1[:10], other engineers edit these concurrently): " + ", ".join(
        f"{p.name} {hashlib.sha1(p.read_bytes()).hexdigest()[:10]}" for p in srcs if p.exists()))

    meshes = {}
    v, f, gen_s = synthetic_mesh(subdiv)
    meshes["icosphere"] = (v, f, f"trimesh.creation.icosphere(subdivisions={subdiv}), "
                           f"radius 1: {len(f):,} tris, generated in {gen_s:.2f} s")
    t0 = time.perf_counter()
    bv, bf, why = bedroom_meshes()
    if bv is None:
        print(f"\nbedroom meshes skipped: {why}")
    else:
        meshes["bedroom"] = (bv, bf, f"{why} under {BEDROOM / 'models'}, "
                             f"trimesh.load(process=False), concatenated: {len(bf):,} tris, "
                             f"loaded in {time.perf_counter() - t0:.2f} s; scene.pbrt "
                             "transforms are ignored (its only Transform is the camera's)")

    accels, embrees, build_rate = section_build(meshes)
    iv, i_f, _ = meshes["icosphere"]
    fresh = fresh_builds(iv, i_f, FRESH_BUILDS)
    fresh_best, fresh_med = (len(i_f) / t / 1e6 for t in (min(fresh), float(np.median(fresh))))
    print(f"  icosphere, first build in each of {FRESH_BUILDS} fresh processes: "
          + ", ".join(f"{t:.3f} s" for t in fresh)
          + f" -> best {fresh_best:.3f}, median {fresh_med:.3f} Mtris/s (the target takes the "
          "best, as for the other times here)")

    ray_sets = {}
    for name, (v, f, _) in meshes.items():
        lo, hi = v.min(axis=0), v.max(axis=0)
        diag = float(np.linalg.norm(hi - lo))
        cam = bedroom_camera() if name == "bedroom" else None
        if cam is None:
            from clcache.scene.model import look_at
            c = (lo + hi) / 2
            eye = c + np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0]) * diag
            cam = (look_at(eye, c, (0, 1, 0)), 40.0)
        o_c, d_c = camera_rays(cam[0], cam[1], cam_res, cam_res)
        o_i, d_i = random_rays(lo, hi, n_inc, seed=1)
        tmax = (np.random.default_rng(2).uniform(0, 0.5 * diag, n_inc)).astype(np.float32)
        ray_sets[name] = {f"coherent {cam_res}^2": (o_c, d_c, np.float32(np.inf)),
                          "incoherent": (o_i, d_i, tmax)}
    print("\ncameras: icosphere: pinhole (fov 40) at 1 bounds-diagonal from the centre, "
          "looking at it" + ("; bedroom: scene.pbrt camera (Transform + fov "
                             f"{bedroom_camera()[1]:.2f})" if "bedroom" in meshes and
                             bedroom_camera() else "") + ".")
    targets = section_traversal(meshes, accels, embrees, ray_sets, reps,
                                count_limit=1 << 16 if quick else 1 << 18)
    del embrees, accels

    render = section_render(render_res, render_spp, 7)
    section_memory(quick, "bedroom" in meshes)
    sys.stdout.flush()  # the child's tables follow this process's
    cache_rows = section_cache(quick)

    trows = []
    if "bedroom" in meshes:
        for q in ("closest", "any"):
            k, e2e, em = targets[("bedroom", "incoherent", q)]
            trows.append([f"bedroom incoherent {q}: cl kernel / embreex 1T", ">= 1x",
                          f"{k:.2f} / {em:.2f} Mrays/s", k / em])
        k, e2e, em = targets[("bedroom", "incoherent", "closest")]
        trows.append(["bedroom incoherent closest: cl end-to-end / embreex 1T", "(info)",
                      f"{e2e:.2f} / {em:.2f} Mrays/s", e2e / em])
    else:
        trows.append(["bedroom incoherent: cl / embreex 1T", ">= 1x", "skipped (no meshes)",
                      None])
    trows.append([f"BVH build, icosphere {len(i_f):,} tris (best first build of "
                  f"{FRESH_BUILDS} fresh processes)", ">= 1",
                  f"{fresh_best:.3f} Mtris/s (median {fresh_med:.3f}; in this process "
                  f"{build_rate['icosphere']:.3f})", fresh_best])
    if "bedroom" in build_rate:
        # (info): the target is for a 1M-triangle mesh; below _PARALLEL_MIN (0.5M)
        # the build stays in one process
        trows.append([f"BVH build, bedroom {len(meshes['bedroom'][1]):,} tris", "(info)",
                      f"{build_rate['bedroom']:.3f} Mtris/s", build_rate["bedroom"]])
    if render["mitsuba"]:
        med = float(np.median(render["pairs"]))
        trows.append(["render samples/s: clcache / Mitsuba (median of alternating pairs)",
                      ">= 1x", f"{med:.3f} (best times: {render['clcache']:.3f} / "
                      f"{render['mitsuba']:.3f} Msamples/s)", med])
        cpu = float(np.median(render["cpu_pairs"]))
        trows.append(["render CPU time: Mitsuba / clcache (median of the same pairs)",
                      "(info)", f"{cpu:.3f} (both use both cores)", cpu])
        eff = render["efficiency"]
        trows.append(["render efficiency 1 / (MSE x time): clcache / Mitsuba", "(info)",
                      f"{eff['ratio']:.3f} (per-pixel variance {eff['var_cl']:.2e} / "
                      f"{eff['var_mi']:.2e})", eff["ratio"]])
    else:
        trows.append(["render samples/s: clcache / Mitsuba", ">= 1x",
                      f"{render['clcache']:.3f} / (Mitsuba not available)", None])
    for name, value, op, bound in cache_rows:
        trows.append([name, f"{op} {bound:g}", f"{value:.2f}", value / bound])
    for r in trows:
        if r[3] is None or not r[1].startswith(("<=", ">=")):
            r.append("-")
        elif r[1].startswith("<="):
            r.append("met" if r[3] <= 1 else "NOT met")
        else:
            r.append("met" if r[3] >= 1 else "NOT met")
    table("targets (reported, not asserted)", ["metric", "target", "measured", "value", ""],
          trows, ["clcache uses both cores (PoCL), embreex 1 thread, Mitsuba "
                  "all cores (drjit)"])

    print(f"\ntotal {time.perf_counter() - T0:.1f} s")
    if FAILURES:
        print("\nVALIDATION FAILED:")
        for m in FAILURES:
            print(f"  {m}")
        return 1
    print("validation: all agreement checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
