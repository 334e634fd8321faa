"""Binned-SAH BVH builder, vectorised with numpy: ``build_bvh_triangles`` (called by
``clcache.accel.accel.Accel``) and ``build_bvh``, and the ``BVH`` they return; subtrees of
large meshes are built in the worker processes of ``bvh_workers``.

Why it is built this way (the measurements: docs/PERF.md, "BVH build"):

* **Binned SAH.**  A node is split at the best of the planes between equal
  bins laid over its *centroid* bounds, on each of the three axes, by the
  surface area heuristic (traversal cost 1, intersection cost 1 per triangle,
  relative to the node's area).  Binning needs no per-node sort.  A node of
  n triangles gets ``node_bins``: ``min(bins, max(4, 2**ceil(log2 n) / 4))``;
  more bins than about a quarter of its triangles built slower for no
  measurable gain.  A node is a leaf when it holds at most ``max_leaf``
  triangles, or at most ``SAH_LEAF_CAP`` and no plane beats the leaf cost; a
  larger node that no plane can separate (all centroids in one bin) is split
  at its median position, so every split makes two non-empty children and
  the build always terminates.
* **Level-synchronous vectorisation.**  Python cannot afford a loop over
  nodes or triangles, so the build loops over tree *levels* only.  The
  primitives of all nodes of a level live in one array, grouped by node (one
  contiguous segment each).  Centroid bounds come from segmented reductions,
  per-bin counts and boxes from ``np.bincount`` / ``ufunc.at`` keyed by
  ``bin * stride + node``, the SAH sweeps loop over the bins with all nodes
  at once, and one stable partition (a gather) applies the level's splits.
  Child boxes fall out of the sweeps; children that are leaves by count are
  written at once, so each triangle leaves the working set as soon as its
  leaf is known and the work is proportional to the sum of leaf depths.
* **Clusters for the upper levels.**  To cut that sum, triangles are grouped
  into clusters of at most ``_CLUSTER_SIZE`` neighbours along the Morton
  curve.  Nodes with more than ``_CLUSTER_NODE`` triangles are binned over
  cluster centroids and boxes, weighted by triangle counts; smaller nodes are
  expanded back into triangles, so the lower levels and every leaf are
  triangle-level binned SAH.  It builds much faster than binning triangles
  throughout, for a little more SAH cost (smaller clusters cost more and
  built slower).
* **Conservative float32 boxes.**  Triangle boxes are rounded outwards to
  float32 once, up front; every node box is an exact float32 min/max of
  those, so each triangle lies inside the box of its leaf and of every
  ancestor, and the boxes are tight to the float32 grid.
* **Subtrees in worker processes.**  On a mesh of at least
  ``_PARALLEL_MIN`` triangles the main process runs the levels only until
  nodes hold at most ``2 * _TASK_SHARE / workers`` of the triangles; their
  subtrees are tasks (a large node alone, small ones of a level together),
  each given to ``workers - 1`` worker processes (``bvh_workers``: a
  process pool, started as the build starts so that their start-up overlaps
  the per-triangle set-up) or, by the least load, kept for this one, which
  builds its own share once the levels above are done.  The triangle rows
  live in memory the workers share, so a task names its triangles.  A
  node's subtree depends only on its own primitives, so the tree is the one
  a single-process build makes; only the node numbering differs.  Threads
  do not serve for the subtrees: ``ufunc.at`` (the bin boxes: every
  alternative costs several times more), ``repeat``, ``bincount`` and the
  Python between calls hold the GIL.  The per-triangle set-up before the
  levels does run in threads, split by triangles (its large calls release
  the GIL).
* **Page faults.**  A fresh 4 KiB page costs a fault (microseconds on the
  VMs this was measured on), and malloc maps arrays over 32 MiB afresh each
  time.  So the per-triangle set-up runs in cache-sized chunks, the bin
  tables and sweeps live in buffers kept across levels
  (``_LevelBuilder._scratch``, shared by the tasks this process builds one
  after the other), a worker faults in the heap its task will need while it
  waits for it, and numpy's huge-page advice is off (``_small_pages``).
* **Node layout.**  32-byte ``NODE_DTYPE`` records; node 0 is the root and
  the children of a node are allocated as a pair, so an interior node stores
  its left child ``a`` (the right one is ``a + 1``) and ``b = -1``; a leaf
  stores its first slot ``a`` in ``prim_order`` and its triangle count
  ``b >= 0``.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from . import bvh_workers
from ..core.checks import MAX_COORD
from ..core.errors import UserError

NODE_DTYPE = np.dtype([("lo", "<f4", 3), ("a", "<i4"), ("hi", "<f4", 3), ("b", "<i4")])
assert NODE_DTYPE.itemsize == 32

#: Nodes with more triangles than this are always split, even when the SAH
#: prefers a leaf (unless they already fit in ``max_leaf``).
SAH_LEAF_CAP = 16

_CHUNK = 1 << 12  # triangles per chunk of the per-triangle set-up (_build_rows says why)
_CLUSTER_SIZE = 16  # at most this many triangles per cluster
_CLUSTER_NODE = 128  # nodes with more triangles than this are binned over clusters
assert _CLUSTER_NODE > max(SAH_LEAF_CAP, 64)  # so leaves are never made of clusters
#: Smaller meshes build in the calling process alone (see the module docstring).
_PARALLEL_MIN = 500_000
#: A node becomes a subtree task once it holds at most this share x 2 / workers
#: of the triangles: 0.5 makes a task per process when the top splits are even.
_TASK_SHARE = 0.5
#: Heap a worker process prepares per triangle of its share (with less, a task
#: still took many page faults).
_HEAP_PER_TRI = 500


@dataclass
class BVH:
    """A flattened BVH.

    ``nodes``: ``NODE_DTYPE`` records, root first.  ``prim_order``: int32
    original triangle index of each slot (leaf prims are
    ``prim_order[a:a + b]``).  ``depth``: nodes on the longest root-to-leaf
    path.  ``max_leaf`` and ``bins``: the build parameters.
    """

    nodes: np.ndarray
    prim_order: np.ndarray
    depth: int
    max_leaf: int
    bins: int


def _huge_page_switch():
    """numpy's private switch of its huge-page advice (it returns the previous setting), or
    None where it is absent."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    return getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)


def _worker_setup():
    """A worker process's own set-up (bvh_workers runs it first): numpy's huge-page advice
    off for good (``_small_pages`` says why)."""
    switch = _huge_page_switch()
    if switch is not None:
        switch(False)


@contextmanager
def _small_pages():
    """numpy asks for transparent huge pages on arrays of >= 4 MiB; where the kernel
    compacts memory to serve such a fault (THP defrag "madvise", as on this project's
    machines) the builder's many short-lived temporaries paid for it in system time on a
    first build (at d7b1feb; not measurably on the present kernel). Off for the build,
    restored after (numpy's private switch; a no-op where it is absent)."""
    switch = _huge_page_switch()
    if switch is None:
        yield
        return
    previous = switch(False)
    try:
        yield
    finally:
        switch(previous)


@_small_pages()
def build_bvh(tri_lo, tri_hi, centroids, max_leaf=4, bins=16, workers=None) -> BVH:
    """Build a binned-SAH BVH from per-triangle boxes and centroids, each (F, 3).

    ``workers``: processes for subtrees, this one included (default
    ``os.cpu_count()``); the tree is the same for any value.  Raises
    ValueError for bad parameters or shapes, for a non-finite or huge
    (``|x| > MAX_COORD``) coordinate or a box with ``lo > hi`` (naming the
    first such triangle), RuntimeError if a worker process fails.
    """
    workers = _validate_params(max_leaf, bins, workers)
    with _workers(workers, len(tri_lo) if np.ndim(tri_lo) == 2 else 0) as pool:
        return _build(tri_lo, tri_hi, centroids, max_leaf, bins, workers, pool)


def _workers(workers, n_tri):
    """The worker processes for a build on ``workers`` processes (``bvh_workers.started``):
    ``workers - 1`` of them, none below ``_PARALLEL_MIN`` triangles."""
    n_proc = workers - 1 if n_tri >= _PARALLEL_MIN else 0
    return bvh_workers.started(n_proc, n_tri, n_tri // workers * _HEAP_PER_TRI, _worker_setup)


def _build(tri_lo, tri_hi, centroids, max_leaf, bins, workers, pool) -> BVH:
    """``build_bvh`` with its worker processes ``pool`` (a ``bvh_workers.Workers`` or None)
    being started."""
    lo64 = _as_rows("tri_lo", tri_lo)
    n_tri = lo64.shape[0]
    hi64 = _as_rows("tri_hi", tri_hi, n_tri)
    cen64 = _as_rows("centroids", centroids, n_tri)
    if np.any(lo64 > hi64):
        bad = int(np.argmax((lo64 > hi64).any(axis=1)))
        raise UserError(f"tri_lo > tri_hi at triangle {bad}")

    def boxes(s, e):
        return lo64[s:e], hi64[s:e], cen64[s:e]

    return _build_rows(n_tri, boxes, max_leaf, bins, workers, pool)


def _build_rows(n_tri, boxes, max_leaf, bins, workers, pool) -> BVH:
    """Build from ``boxes(s, e)``: float64 (lo, hi, centroid) of triangles s..e-1,
    valid, taken in chunks of ``_CHUNK``: below malloc's first mmap threshold, their
    temporaries stay in cache and malloc reuses them (whole-mesh temporaries cost page
    faults and memory traffic; larger chunks, more faults)."""
    if n_tri == 0:
        nodes = np.zeros(1, NODE_DTYPE)
        nodes["lo"] = np.inf
        nodes["hi"] = -np.inf
        return BVH(nodes, np.zeros(0, np.int32), 1, max_leaf, bins)

    # Triangle rows: 0-2 box lo, 3-5 negated box hi (so every reduction is a
    # minimum), 6-8 centroid; in the memory the workers share, if any.
    shared = None if pool is None else pool.rows
    tris = np.empty((9, n_tri), np.float32) if shared is None else shared

    def fill(s, e):
        for c in range(s, e, _CHUNK):
            d = min(c + _CHUNK, e)
            lo64, hi64, cen64 = boxes(c, d)
            lo32, hi32 = _round_out(lo64, hi64)
            tris[0:3, c:d] = lo32.T
            np.negative(hi32.T, out=tris[3:6, c:d])
            tris[6:9, c:d] = cen64.T

    _in_parts(fill, n_tri, workers)
    extent = float((-tris[3:6].min(axis=1) - tris[0:3].min(axis=1)).max())
    if n_tri > _CLUSTER_NODE:
        order, data, weight, first = _clusters(tris, workers)
    else:
        order, data, weight, first = None, tris, None, np.arange(n_tri, dtype=np.int32)

    # float32 areas serve unless squared extents could overflow or underflow.
    area_type = np.float32 if 1e-15 < extent < 1e15 else np.float64
    builder = _LevelBuilder(tris, order, max_leaf, bins, area_type,
                            np.empty(n_tri, np.int32), n_tri)
    root = dict(
        count=np.array([data.shape[1]]),
        tris=np.array([n_tri]),
        seg=np.array([0]),
        slot=np.array([0]),
        nid=np.array([0]),
        clus=np.array([weight is not None]),
        box=data[:6].min(axis=1, keepdims=True),
    )
    if pool is not None and pool.wait_started():
        nodes, depth = builder.run_parallel(data, weight, first, root, pool)
    else:
        builder.run(data, weight, first, root)
        nodes, depth = builder.nodes(), builder.depth
    return BVH(nodes, builder.prim_order, depth, max_leaf, bins)


@_small_pages()
def build_bvh_triangles(vertices, faces, max_leaf=4, bins=16, workers=None) -> BVH:
    """Build a BVH for a mesh: ``vertices`` (V, 3) floats, ``faces`` (F, 3) vertex indices."""
    workers = _validate_params(max_leaf, bins, workers)
    with _workers(workers, len(faces) if np.ndim(faces) == 2 else 0) as pool:  # first: they
        return _build_mesh(vertices, faces, max_leaf, bins, workers, pool)  # start meanwhile


def _build_mesh(vertices, faces, max_leaf, bins, workers, pool) -> BVH:
    """``build_bvh_triangles`` with its worker processes ``pool`` (or None) being started."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise UserError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not (f.size == 0 or np.issubdtype(f.dtype, np.integer)):
        raise UserError(f"faces must be an integer (F, 3) array, got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise UserError("faces reference vertices out of range")
    if v.size and not (v.max() <= MAX_COORD and v.min() >= -MAX_COORD):  # NaN fails both
        bad = int(np.argmax(~(np.abs(v) <= MAX_COORD).all(axis=1)))
        raise UserError(f"vertices are non-finite or beyond {MAX_COORD:g} at vertex {bad}")
    f = f.astype(np.intp, copy=False)

    def boxes(s, e):
        p0, p1, p2 = (np.take(v, f[s:e, i], axis=0) for i in range(3))  # faster than v[f]
        lo = np.minimum(np.minimum(p0, p1), p2)
        hi = np.maximum(np.maximum(p0, p1), p2)
        cen = np.add(p0, p1, out=p0)
        cen += p2
        cen /= 3.0
        return lo, hi, cen

    return _build_rows(len(f), boxes, max_leaf, bins, workers, pool)


def _in_parts(fn, n, workers):
    """``fn(start, end)`` over ``workers`` parts of ``range(n)``, in threads for large ``n``."""
    if workers == 1 or n < _PARALLEL_MIN:
        fn(0, n)
        return
    cuts = [n * i // workers for i in range(workers + 1)]
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(fn, cuts[:-1], cuts[1:]))


def _validate_params(max_leaf, bins, workers):
    """Check the parameters; returns the worker count."""
    cpus = os.cpu_count() or 1
    if workers is None:
        workers = cpus
    for name, value, low, high in (("max_leaf", max_leaf, 1, 64), ("bins", bins, 8, 32),
                                   ("workers", workers, 1, max(cpus, 64))):
        integer = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
        if not integer or not low <= value <= high:
            raise UserError(f"{name} must be an integer in {low}..{high}, got {value!r}")
    return int(workers)


def _as_rows(name, arr, count=None):
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or (count is not None and a.shape[0] != count):
        want = "(F, 3)" if count is None else f"({count}, 3)"
        raise UserError(f"{name} must have shape {want}, got {a.shape}")
    if a.size and not (a.max() <= MAX_COORD and a.min() >= -MAX_COORD):  # NaN fails both
        bad = int(np.argmax(~(np.abs(a) <= MAX_COORD).all(axis=1)))
        raise UserError(f"{name} is non-finite or beyond {MAX_COORD:g} at triangle {bad}")
    return a


def _round_out(lo64, hi64):
    """Cast boxes to float32, moving lo down / hi up by one ulp where the cast
    rounded inwards (as np.nextafter would, but several times faster).  Steps are
    masked by multiplying, not np.where, whose per-element branch is slow on a random
    mask."""
    lo = lo64.astype(np.float32)
    hi = hi64.astype(np.float32)
    lo_bits, hi_bits = lo.view(np.int32), hi.view(np.int32)
    # Adding (bits >> 31) | 1 (+1 for positive floats, -1 for negative ones)
    # grows the magnitude by one ulp.  Zeros never need a step: a cast keeps
    # the sign, so lo == +0.0 came from lo64 >= 0 and hi == -0.0 from hi64 <= 0.
    lo_step, hi_step = lo_bits >> 31, hi_bits >> 31
    lo_step |= 1
    hi_step |= 1
    lo_step *= lo > lo64
    hi_step *= hi < hi64
    lo_bits -= lo_step
    hi_bits += hi_step
    return lo, hi


def _spread_bits(q):
    """Insert two zero bits after each of the low 10 bits of ``q`` (uint32)."""
    q = (q | (q << 16)) & 0x030000FF
    q = (q | (q << 8)) & 0x0300F00F
    q = (q | (q << 4)) & 0x030C30C3
    return (q | (q << 2)) & 0x09249249


_MORTON_LUT = _spread_bits(np.arange(1024, dtype=np.uint32))


def _clusters(tris, workers):
    """Group triangles into clusters along the Morton curve of their centroids.

    A cluster is a run of at most ``_CLUSTER_SIZE`` consecutive triangles in
    one cell of the finest Morton level whose occupied cells hold
    ``_CLUSTER_SIZE`` triangles on average.  Returns (Morton order: original
    index of each Morton position, cluster rows, triangles per cluster, first
    Morton position of each cluster).
    """
    n_tri = tris.shape[1]
    cen = tris[6:9]
    c_lo = cen.min(axis=1).astype(np.float64)
    ext = cen.max(axis=1) - c_lo
    scale = np.where(ext > 0, 1023.99 / np.where(ext > 0, ext, 1.0), 0.0)
    code = np.zeros(n_tri, np.uint32)

    def morton(s, e):  # in chunks: whole-mesh float64 temporaries cost page faults
        for c in range(s, e, _CHUNK):
            d = min(c + _CHUNK, e)
            for a in range(3):
                q = ((cen[a, c:d] - c_lo[a]) * scale[a]).astype(np.intp)
                code[c:d] |= np.take(_MORTON_LUT, q) << a

    _in_parts(morton, n_tri, workers)
    # one sort of (code, index) pairs as uint64 values: numpy sorts values with SIMD, faster
    # than an argsort, and ties keep index order
    pair = code.astype(np.uint64)
    pair <<= np.uint64(32)
    pair |= np.arange(n_tri, dtype=np.uint64)
    pair.sort()
    order = (pair & np.uint64(0xFFFFFFFF)).astype(np.int32)
    code = (pair >> np.uint64(32)).astype(np.uint32)

    # Neighbours lie in different cells of level l (3 l bits) iff their XOR
    # is >= 2**(30 - 3 l); count the cells of each level to pick one.
    xor = np.zeros(n_tri, np.uint32)
    xor[1:] = code[1:] ^ code[:-1]
    limits = 2 ** (30 - 3 * np.arange(11, dtype=np.int64))
    cells = 1 + n_tri - np.searchsorted(np.sort(xor), limits)
    level = int(np.flatnonzero(cells <= max(1.0, n_tri / _CLUSTER_SIZE))[-1])
    idx = np.arange(n_tri, dtype=np.int32)
    cell_start = np.maximum.accumulate(idx * (xor >= limits[level]))
    starts = np.flatnonzero((idx - cell_start) % _CLUSTER_SIZE == 0).astype(np.int32)
    weight = np.diff(np.append(starts, n_tri)).astype(np.int32)
    cid = np.empty(n_tri, np.int32)  # cluster of each triangle, in original order
    cid[order] = np.repeat(np.arange(starts.size, dtype=np.int32), weight)

    data = np.full((9, starts.size), np.inf, np.float32)
    for r in range(6):
        np.minimum.at(data[r], cid, tris[r])
    row = np.empty(n_tri)  # one float64 copy of each row, not one per bincount call
    for r in range(6, 9):
        np.copyto(row, tris[r])
        data[r] = np.bincount(cid, weights=row) / weight
    return order, data, weight, starts


def node_bins(ntri, bins):
    """Bins of nodes of ``ntri`` (an integer array) triangles: ``min(bins, max(4,
    2**ceil(log2 n) / 4))`` (the module docstring says why)."""
    return np.minimum(bins, 1 << np.maximum(2, np.frexp(ntri - 1)[1] - 2))


def _half_area(d):
    """Half the surface area of boxes with extents ``d`` (3, ...); sign-blind."""
    return d[0] * (d[1] + d[2]) + d[1] * d[2]


def _half_area_into(box, area_type):
    """``_half_area`` of boxes (6, ...) as (lo, -hi), in place in one temporary: the
    same roundings as ``_half_area(box[:3] + box[3:])``, fewer passes."""
    d = np.add(box[:3], box[3:]).astype(area_type, copy=False)  # -extents
    area = np.add(d[1], d[2])
    area *= d[0]
    d[1] *= d[2]
    area += d[1]
    return area


def _best_split(box, counts, n_tot, area_type, scratch):
    """Best SAH split plane of each column of the bin tables of all three axes.

    ``box`` (6, 3, nb, kc): per-axis, per-bin (lo, -hi); ``counts`` (3, nb,
    kc): triangles per bin; ``n_tot`` (kc,).  Returns per axis and column
    (cost, plane i (between bins i and i + 1), left box (6, 3, kc), right
    box); cost is inf where no plane leaves both sides non-empty, the plane
    the first of equal costs.  The box unions are swept in a loop over the
    bins (far faster than ``ufunc.accumulate`` along a short axis); the
    costs of all planes and axes then take a few large calls, not a dozen
    small ones per plane (each numpy call costs microseconds of Python).
    """
    nb, kc = box.shape[2], box.shape[3]
    bwd = scratch("bwd", (6, 3, nb - 1, kc), np.float32)  # bwd[..., i, :]: union of bins i+1..
    prev = box[:, :, nb - 1]
    for i in range(nb - 2, -1, -1):
        prev = np.minimum(prev, box[:, :, i + 1], out=bwd[:, :, i])
    fwd = scratch("fwd", (6, 3, nb - 1, kc), np.float32)  # fwd[..., i, :]: union of bins ..i
    n_l = np.empty((3, nb - 1, kc), area_type)  # running sum, rounded at each step
    fwd[:, :, 0] = prev = box[:, :, 0]
    n_l[:, 0] = counts[:, 0]
    for i in range(1, nb - 1):
        prev = np.minimum(prev, box[:, :, i], out=fwd[:, :, i])
        np.add(n_l[:, i - 1], counts[:, i], out=n_l[:, i])
    with np.errstate(invalid="ignore", over="ignore"):
        cost = _half_area_into(fwd, area_type)
        cost *= n_l
        n_l = np.subtract(n_tot, n_l, out=n_l)
        right = _half_area_into(bwd, area_type)
        right *= n_l
        cost += right
    # NaN (an empty side: inf area times 0) never wins.
    best = np.fmin.reduce(cost, axis=1, initial=np.inf)
    plane = np.arange(nb - 1, dtype=np.int8)[:, None]
    arg = np.where(cost == best[:, None], plane, np.int8(nb - 1)).min(axis=1).astype(np.intp)
    arg %= nb - 1  # plane 0 where none is finite
    pick = (arg + np.arange(3)[:, None] * (nb - 1)) * kc + np.arange(kc)
    fwd = fwd.reshape(6, -1)
    bwd = bwd.reshape(6, -1)
    return best, arg, np.take(fwd, pick, axis=1), np.take(bwd, pick, axis=1)


def _segment_reduce(ufunc, rows, seg, node_t, k):
    """Per-segment ``ufunc`` (minimum or maximum) reduction (r, k) of ``rows`` (r, m):
    ``reduceat`` for long segments (it costs per segment), ``ufunc.at`` for short ones (it
    costs per element)."""
    if rows.shape[1] >= 32 * k:
        out = np.empty((rows.shape[0], k), rows.dtype)
        for r in range(rows.shape[0]):
            out[r] = ufunc.reduceat(rows[r], seg)
        return out
    out = np.full((rows.shape[0], k), np.inf if ufunc is np.minimum else -np.inf, rows.dtype)
    for r in range(rows.shape[0]):
        ufunc.at(out[r], node_t, rows[r])
    return out


def _drop_nodes(data, weight, first, nd, keep):
    """The level state of the nodes ``keep`` (a mask) alone, their primitives compacted."""
    nd = {key: val[..., keep] for key, val in nd.items()}
    count = nd["count"]
    new_seg = np.cumsum(count) - count
    pos = np.repeat(nd["seg"] - new_seg, count) + np.arange(int(count.sum()))
    nd["seg"] = new_seg
    data = np.take(data, pos, axis=1)
    weight = None if weight is None else np.take(weight, pos)
    return data, weight, np.take(first, pos), nd


@_small_pages()
def _run_task(rows, data, weight, first, nd, max_leaf, bins, area_type, slot_base, tri=None):
    """Build a task of ``_LevelBuilder._send`` in a worker process: ((nodes, triangle of
    each slot) for ``Workers.arrays``, depth), the leaves already at the caller's slots
    (each node's local slot plus ``slot_base``) and the triangles its own (``tri``: the
    caller's triangle of each local one).  ``rows``: its triangles' rows (9, n), or (n,)
    their indices in the shared rows (``bvh_workers.shared_rows``), which are ``tri``.
    The mapping is the worker's: the caller usually ends its own share later.

    Unpickled arrays carry fresh dtype instances, which take ``ufunc.at`` off its
    fast path (many times slower); views with numpy's own dtypes restore it."""
    def own(a):
        return None if a is None else a.view(np.dtype(a.dtype.str))

    rows, data, weight, first = own(rows), own(data), own(weight), own(first)
    if rows.ndim == 1:
        tri = rows.astype(np.intp)
        shared = bvh_workers.shared_rows()
        rows = np.empty((9, tri.size), np.float32)
        for r in range(9):  # random reads, row by row
            np.take(shared[r], tri, out=rows[r])
    tri = own(tri)
    nd = {key: own(val) for key, val in nd.items()}
    n = rows.shape[1]
    order = None if weight is None else np.arange(n, dtype=np.int32)
    b = _LevelBuilder(rows, order, max_leaf, bins, np.dtype(area_type).type,
                      np.empty(n, np.int32), n)
    b.n_nodes = nd["nid"].size
    b.run(rows if data is None else data, weight, first, nd)
    nodes = b.node_buf[:b.n_nodes]
    shift = np.repeat(own(slot_base), nd["tris"])  # of each local slot
    leaf = nodes["b"] >= 0
    a = nodes["a"][leaf]
    nodes["a"][leaf] = a + np.take(shift, a, mode="clip")
    return bvh_workers.to_parent(nodes, np.take(tri, b.prim_order).astype(np.int32)), b.depth


class _LevelBuilder:
    """State of one level-synchronous build (see the module docstring)."""

    def __init__(self, tris, order, max_leaf, bins, area_type, prim_order, n_tri):
        self.tris = tris  # triangle rows
        self.order = order  # original triangle of each Morton position (clusters only)
        self.max_leaf = max_leaf
        self.bins = bins
        self.area_type = area_type
        self.prim_order = prim_order  # shared by the builders of one tree
        self.level = 0  # current level, the root's is 1
        self.depth = 0  # deepest level holding a node
        self.node_buf = np.empty(2 * n_tri - 1, NODE_DTYPE)  # a full binary tree's size
        self.n_nodes = 1
        self._buffers = {}  # see _scratch

    def nodes(self):
        """The finished node array."""
        return self.node_buf[:self.n_nodes].copy()

    def run(self, data, weight, first, nd):
        """Build the subtrees of the nodes ``nd`` (their ids are slots of this builder).

        ``data`` (9, m) primitive rows.  For clusters, ``weight`` holds their
        triangle counts and ``first`` their first Morton position; for
        triangles ``weight`` may be None and ``first`` is the original index.
        ``nd`` per node of a level: primitives, triangles, segment start,
        first prim_order slot, node id, built over clusters?, box (6, k) as
        (lo, -hi).
        """
        while nd is not None:
            self.level += 1
            self.depth = self.level
            data, weight, first, nd = self._level(data, weight, first, nd)
        return self

    def run_parallel(self, data, weight, first, nd, pool):
        """Build like ``run``, handing nodes of few enough triangles on as
        subtree tasks (alone or grouped with small ones from the same level),
        each to the least loaded of the worker processes of ``pool`` (a
        ``bvh_workers.Workers``) and this one; returns (stitched nodes, depth)."""
        n_proc = pool.n_proc + 1
        limit = 2 * _TASK_SHARE / n_proc * self.tris.shape[1]
        load = [0] * n_proc  # triangles given to each process, this one last
        tasks = []  # (node ids, level, future of a worker's result or a builder here, args)
        while nd is not None:
            self.level += 1
            self.depth = self.level
            aside = nd["tris"] <= limit
            idx = np.flatnonzero(aside)
            idx = idx[np.argsort(-nd["tris"][idx], kind="stable")]
            n_t = nd["tris"][idx]
            group = (np.cumsum(n_t) - n_t) // (limit / 4)  # tasks of >= limit / 4 triangles
            for members in np.split(idx, np.flatnonzero(np.diff(group)) + 1) if idx.size else ():
                if members.size == 1:  # its primitives are one segment
                    j = members[0]
                    s, c = int(nd["seg"][j]), int(nd["count"][j])
                    g_nd = {key: val[..., j:j + 1] for key, val in nd.items()}
                    g_nd["seg"] = np.array([0])
                    g = (data[:, s:s + c], None if weight is None else weight[s:s + c],
                         first[s:s + c], g_nd)
                else:
                    mask = np.zeros(aside.size, bool)
                    mask[members] = True
                    g = _drop_nodes(data, weight, first, nd, mask)
                nids = g[3]["nid"].copy()
                g[3]["nid"] = np.arange(nids.size)
                p = int(np.argmin(load))  # a worker on ties: it is busy at once
                load[p] += int(g[3]["tris"].sum())
                if p < pool.n_proc:  # the pool's (any idle worker takes it)
                    tasks.append((nids, self.level, *self._send(pool, *g)))
                else:
                    sub = _LevelBuilder(self.tris, self.order, self.max_leaf, self.bins,
                                        self.area_type, self.prim_order,
                                        int(g[3]["tris"].sum()))
                    sub.n_nodes = nids.size
                    tasks.append((nids, self.level, sub, g))
            if aside.all():
                break
            if aside.any():
                data, weight, first, nd = _drop_nodes(data, weight, first, nd, ~aside)
            data, weight, first, nd = self._level(data, weight, first, nd)
        pool.done_submitting()
        for _, _, sub, g in tasks:
            if isinstance(sub, _LevelBuilder):
                sub._buffers = self._buffers  # one after the other: they can share
                sub.run(*g)
        self._buffers.clear()
        subs = []  # (node ids, level, nodes with global slots, depth)
        for nids, level, sub, g in tasks:
            if isinstance(sub, _LevelBuilder):
                subs.append((nids, level, sub.node_buf[:sub.n_nodes], sub.depth))
            else:
                subs.append((nids, level, *self._receive(pool, sub, *g)))

        # A task's first nodes are this builder's nodes ``nids``; the rest go
        # after this builder's, in task order, their interior links moved by
        # the same offset.
        base = np.cumsum([self.n_nodes] + [len(part) - nids.size for nids, _, part, _ in subs])
        out = np.empty(int(base[-1]), NODE_DTYPE)
        out[:self.n_nodes] = self.node_buf[:self.n_nodes]
        for i, (nids, _, part, _) in enumerate(subs):
            shift = int(base[i]) - nids.size
            g = nids.size
            rest = out[base[i]:base[i + 1]]
            rest[:] = part[g:]
            np.add(rest["a"], shift, out=rest["a"], where=rest["b"] < 0)
            top = part[:g].copy()
            np.add(top["a"], shift, out=top["a"], where=top["b"] < 0)
            out[nids] = top
        depth = max([self.depth] + [level - 1 + d for _, level, _, d in subs])
        return out, depth

    def _send(self, pool, data, weight, first, nd):
        """Submit the subtrees of ``nd`` to ``pool`` as a self-contained problem: its
        triangles' rows in a local array (clusters' triangles in their Morton order, so
        the local Morton order is the identity) and local prim_order slots from 0.
        Returns (future of the result, what ``_receive`` needs)."""
        w = np.ones(data.shape[1], np.int64) if weight is None else weight.astype(np.int64)
        local_first = np.cumsum(w) - w  # local index of each primitive's first triangle
        n_local = int(w.sum())
        pos = np.repeat(first - local_first, w) + np.arange(n_local)
        if weight is None:  # triangles: their rows are the data
            tri = pos
        else:  # a cluster's triangles are Morton positions, a triangle's its own index
            clus = np.repeat(np.repeat(nd["clus"], nd["count"]), w)
            tri = np.where(clus, np.take(self.order, pos, mode="clip"), pos)
        tri = tri.astype(np.int32)
        if pool.rows is not None:  # the worker gathers the rows from the shared ones
            rows = tri
        elif weight is None:
            rows = np.ascontiguousarray(data)
        else:
            rows = np.empty((9, n_local), np.float32)
            for r in range(9):  # random reads, row by row
                np.take(self.tris[r], tri, out=rows[r])
        local_nd = {key: np.ascontiguousarray(val) for key, val in nd.items()}
        local_nd["slot"] = np.cumsum(nd["tris"]) - nd["tris"]
        slot_base = nd["slot"] - local_nd["slot"]
        future = pool.submit(_run_task, rows,
                             None if weight is None else np.ascontiguousarray(data),
                             None if weight is None else np.ascontiguousarray(weight),
                             local_first.astype(np.int32), local_nd, self.max_leaf, self.bins,
                             np.dtype(self.area_type).str, slot_base,
                             None if pool.rows is not None else tri)
        if (slot_base == slot_base[0]).all():  # one run of slots (a lone node's, say)
            return future, (int(slot_base[0]),)
        return future, (np.repeat(slot_base, nd["tris"]),)

    def _receive(self, pool, future, slot_shift):
        """A worker's (nodes, depth), their triangles written into prim_order at the
        slots ``slot_shift`` (one offset, or one per local slot) places them."""
        arrays, depth = pool.result(future)
        part, order = pool.arrays(arrays)
        if isinstance(slot_shift, int):
            self.prim_order[slot_shift:slot_shift + order.size] = order
        else:
            self.prim_order[np.arange(order.size) + slot_shift] = order
        return part, depth

    def _scratch(self, name, shape, dtype):
        """An uninitialised array kept for the next levels: the bin tables and
        sweeps are large (over malloc's 32 MiB mmap limit at the bottom levels) and
        freshly mapped ones cost a page fault per 4 KiB at every level.  A buffer
        grows to at least twice its size (only the pages used are ever touched):
        grown just to fit, the last levels' buffers were each faulted in afresh."""
        n = int(np.prod(shape))
        buf = self._buffers.get(name)
        if buf is None or buf.size < n or buf.dtype != dtype:
            grown = 2 * buf.size if buf is not None and buf.dtype == dtype else 1
            buf = self._buffers[name] = np.empty(max(n, grown), dtype)
        return buf[:n].reshape(shape)

    def _write_nodes(self, nid, box, a, b):
        """Node records ``nid`` from boxes (6, k) as (lo, -hi) and fields a, b: rows
        made whole, then scattered at once (field by field cost several times more)."""
        rows = np.empty((nid.size, 8), np.float32)
        rows[:, 0:3] = box[0:3].T
        np.negative(box[3:6].T, out=rows[:, 4:7])
        ints = rows.view(np.int32)
        ints[:, 3] = a
        ints[:, 7] = b
        self.node_buf.view(np.float32).reshape(-1, 8)[nid] = rows

    def _level(self, data, weight, first, nd):
        """Make the records of one level and partition its primitives into the next."""
        count, ntri, seg, slot, nid, clus, box = (
            nd[k] for k in ("count", "tris", "seg", "slot", "nid", "clus", "box"))
        k, m = count.size, data.shape[1]
        node_t = np.repeat(np.arange(k), count)  # intp: take and ufunc.at convert other indices per call
        split, axis, thresh, keys, child_box = self._choose(
            data, weight, node_t, box, seg, count, ntri)
        n_split = int(split.sum())
        child = self.n_nodes + 2 * (np.cumsum(split) - 1)
        self._write_nodes(nid, box, np.where(split, child, slot), np.where(split, -1, ntri))
        self.n_nodes += 2 * n_split

        idx = np.flatnonzero(np.take(~split, node_t))  # primitives (triangles) of leaves
        if idx.size:
            self.prim_order[idx + np.take(slot - seg, node_t[idx])] = first[idx]
        if n_split == 0:
            return None, None, None, None

        # Side of each primitive: its bin key on the chosen axis against the
        # split key, or (axis 3, median fallback) its position against the median.
        # The key is picked with one take (nested np.where is slow on mixed axes).
        th_t = np.take(thresh, node_t)
        pick = np.take(np.minimum(axis, 2).astype(np.intp) * m, node_t)
        pick += np.arange(m)
        go_left = np.take(keys.reshape(-1), pick) < th_t
        del keys, pick
        if (axis == 3).any():
            med = np.flatnonzero(np.take(axis == 3, node_t))
            go_left[med] = med < th_t[med]

        itype = np.int32 if 2 * m < 2**31 else np.int64
        s_seg, s_count, s_tris = seg[split], count[split], ntri[split]
        cl0 = np.zeros(m + 1, itype)
        # add.accumulate into its own dtype releases the GIL; cumsum, casting, holds it.
        np.add.accumulate(go_left.astype(itype), out=cl0[1:])
        e_left = cl0[s_seg + s_count] - cl0[s_seg]
        if weight is None:
            t_left = e_left
        else:
            cw0 = np.zeros(m + 1, np.int64)
            np.add.accumulate(np.multiply(weight, go_left, dtype=np.int64), out=cw0[1:])
            t_left = cw0[s_seg + s_count] - cw0[s_seg]

        # Children, left/right interleaved, in three groups: "kept" ones form
        # the next level; "grown" ones (of clustered nodes, with at most
        # _CLUSTER_NODE triangles) too, after expansion into triangles; "done"
        # ones (with at most max_leaf triangles, boxes known) are leaves now.
        c_count = np.stack([e_left, s_count - e_left], axis=1).ravel()
        c_tris = np.stack([t_left, s_tris - t_left], axis=1).ravel()
        c_slot = np.stack([slot[split], slot[split] + t_left], axis=1).ravel()
        c_nid = child[split].repeat(2) + np.tile([0, 1], n_split)
        c_clus = clus[split].repeat(2) & (c_tris > _CLUSTER_NODE)
        c_box = child_box[:, :, split].reshape(6, -1, order="F")  # (6, 2 * n_split), interleaved
        median = (axis[split] == 3).repeat(2)
        expand = clus[split].repeat(2) & ~c_clus
        finished = (c_tris <= self.max_leaf) & ~expand & ~median
        kept = np.flatnonzero(~expand & ~finished)
        grown = np.flatnonzero(expand)
        done = np.flatnonzero(finished)
        layout = np.concatenate([kept, grown, done])
        c_seg = np.empty(2 * n_split, np.int64)
        c_seg[layout] = np.cumsum(c_count[layout]) - c_count[layout]
        m_kept = int(c_count[kept].sum())
        m_grown = m_kept + int(c_count[grown].sum())

        # Stable partition: destination of each primitive, leaves' ones beyond m_new.
        m_new = int(s_count.sum())
        off_l = np.full(k, m_new, itype)
        off_r = np.full(k, m_new, itype)
        off_l[split] = c_seg[0::2] - cl0[s_seg]
        off_r[split] = c_seg[1::2] - s_seg + cl0[s_seg]
        ar = np.arange(m, dtype=itype)
        rank = cl0[:-1]
        dest = ar - rank  # right side: rank among the right ones, plus offset
        dest += np.take(off_r, node_t)
        left = rank + np.take(off_l, node_t)
        left -= dest  # blended arithmetically: np.where is slower on a random mask
        left *= go_left
        dest += left
        del left
        src = np.empty(m_new + m + 1, itype)
        src[dest] = ar
        src_kept, src_grown, src_done = src[:m_kept], src[m_kept:m_grown], src[m_grown:m_new]

        if done.size:
            n_done = c_count[done]
            slots = np.repeat(c_slot[done] - c_seg[done], n_done) + np.arange(m_grown, m_new)
            self.prim_order[slots] = np.take(first, src_done)
            self._write_nodes(c_nid[done], c_box[:, done], c_slot[done], c_tris[done])
            self.depth = self.level + 1
        new_first = np.take(first, src_kept)
        new_weight = np.take(weight, src_kept) if c_clus.any() else None
        if grown.size == 0:
            new_data = np.take(data, src_kept, axis=1)
        else:
            w = np.take(weight, src_grown)
            tri = np.take(self.order, np.repeat(np.take(first, src_grown) - (np.cumsum(w) - w), w)
                          + np.arange(int(w.sum())))
            new_data = np.empty((9, m_kept + tri.size), np.float32)
            src_kept = src_kept.astype(np.intp)
            tri_p = tri.astype(np.intp)
            for r in range(9):  # row by row: a 2-D take into a slice is several times slower
                np.take(data[r], src_kept, out=new_data[r, :m_kept], mode="clip")
                np.take(self.tris[r], tri_p, out=new_data[r, m_kept:], mode="clip")
            new_first = np.concatenate([new_first, tri])
            if new_weight is not None:
                new_weight = np.concatenate([new_weight, np.ones(tri.size, np.int32)])
            c_count[grown] = c_tris[grown]
            c_seg[grown] = m_kept + np.cumsum(c_tris[grown]) - c_tris[grown]
        if median.any():  # boxes of median children are not known from the bins
            sel = np.flatnonzero(median)
            n_sel = c_count[sel]
            sub_seg = np.cumsum(n_sel) - n_sel
            pos = np.repeat(c_seg[sel] - sub_seg, n_sel) + np.arange(int(n_sel.sum()))
            sub_t = np.repeat(np.arange(sel.size, dtype=np.int32), n_sel)
            sub = np.take(new_data[:6], pos, axis=1)
            c_box[:, sel] = _segment_reduce(np.minimum, sub, sub_seg, sub_t, sel.size)
        order = np.concatenate([kept, grown])
        if order.size == 0:
            return None, None, None, None
        nd = dict(
            count=c_count[order],
            tris=c_tris[order],
            seg=c_seg[order],
            slot=c_slot[order],
            nid=c_nid[order],
            clus=c_clus[order],
            box=c_box[:, order],
        )
        return new_data, new_weight, new_first, nd

    def _choose(self, data, weight, node_t, box, seg, count, ntri):
        """Pick each node's split.

        Returns (split mask, axis, threshold, bin keys (3, m), child boxes
        (6, 2, k)).  Axis 0-2 means "bin key < threshold"; axis 3 a split by
        position at the median.  Only nodes with more than ``max_leaf``
        triangles are binned; the other primitives go to a scratch entry.
        Nodes are grouped by bin count, each group's tables laid out
        (bin, node) so the sweeps run along the long axis.
        """
        bins, max_leaf, area_type = self.bins, self.max_leaf, self.area_type
        k = count.size
        big = ntri > max_leaf
        n_bins = node_bins(ntri, bins)
        n_bins[~big] = 0
        groups = []  # (bin count, node indices, offset of its table)
        size = 0
        for nb in np.unique(n_bins[big]):
            members = np.flatnonzero(n_bins == nb)
            groups.append((int(nb), members, size))
            size += int(nb) * members.size
        key_type = np.intp  # as node_t
        base = np.full(k, size, key_type)  # node's column; scratch entry for small nodes
        stride = np.zeros(k, key_type)
        for nb, members, off in groups:
            base[members] = off + np.arange(members.size)
            stride[members] = members.size

        c_lo = _segment_reduce(np.minimum, data[6:9], seg, node_t, k)
        c_hi = _segment_reduce(np.maximum, data[6:9], seg, node_t, k)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            scale = n_bins * (1.0 - 2.0**-12) / (c_hi.astype(np.float64) - c_lo)
        scale[~(scale <= np.finfo(np.float32).max)] = 0.0  # zero or denormal extent: one bin
        scale[:, ~big] = 0.0
        t = data[6:9] - np.take(c_lo, node_t, axis=1)
        t *= np.take(scale.astype(np.float32), node_t, axis=1)
        keys = t.astype(key_type)
        del t
        keys *= np.take(stride, node_t)
        keys += np.take(base, node_t)

        best_cost = np.full(k, np.inf, area_type)
        best_axis = np.zeros(k, np.int8)
        best_key = np.zeros(k, key_type)
        child_box = np.zeros((6, 2, k), np.float32)
        counts = self._scratch("counts", (3, size + 1), np.float64)
        table = self._scratch("table", (6, 3, size + 1), np.float32)
        table.fill(np.inf)
        w = None if weight is None else weight.astype(np.float64)  # once, not per axis
        for a in range(3):
            key = keys[a]
            counts[a] = np.bincount(key, w, size + 1)
            for c in range(6):
                np.minimum.at(table[c, a], key, data[c])
        for nb, members, off in groups:
            kc = members.size
            cost, plane, left, right = _best_split(
                table[:, :, off:off + nb * kc].reshape(6, 3, nb, kc),
                counts[:, off:off + nb * kc].reshape(3, nb, kc),
                ntri[members].astype(area_type),
                area_type,
                self._scratch,
            )
            for a in range(3):
                better = cost[a] < best_cost[members]
                upd = members[better]
                best_cost[upd] = cost[a, better]
                best_axis[upd] = a
                best_key[upd] = (plane[a, better] + 1) * kc + off + np.flatnonzero(better)
                child_box[:, 0, upd] = left[:, a, better]
                child_box[:, 1, upd] = right[:, a, better]

        n_f = ntri.astype(area_type)
        node_area = _half_area((box[:3] + box[3:]).astype(area_type))
        valid = np.isfinite(best_cost)
        sah = valid & ((node_area + best_cost < node_area * n_f) | (ntri > SAH_LEAF_CAP))
        median = big & ~valid & (ntri > SAH_LEAF_CAP)
        split = big & (sah | median)
        axis = np.where(median, 3, best_axis).astype(np.int8)
        thresh = np.where(median, seg + count // 2, best_key).astype(key_type)
        return split, axis, thresh, keys, child_box
