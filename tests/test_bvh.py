"""Tests for clcache.accel.bvh: structure, bounds, leaf rule, SAH quality, degenerate input."""

import os

import numpy as np
import pytest

from clcache.accel.bvh import (
    BVH,
    NODE_DTYPE,
    SAH_LEAF_CAP,
    build_bvh,
    build_bvh_triangles,
    node_bins,
)


# --------------------------------------------------------------------- meshes


def soup(n, seed=0, size=0.02):
    rng = np.random.default_rng(seed)
    centre = rng.random((n, 1, 3))
    v = (centre + rng.normal(scale=size, size=(n, 3, 3))).reshape(-1, 3)
    return v, np.arange(3 * n).reshape(n, 3)


def grid(nx, ny, z=None, seed=1):
    """A tessellated height field (flat when z is a constant)."""
    x, y = np.meshgrid(np.linspace(-1, 1, nx + 1), np.linspace(-1, 1, ny + 1), indexing="ij")
    if z is None:
        noise = np.random.default_rng(seed).random(x.shape)
        z = 0.1 * np.sin(3 * x) * np.cos(2 * y) + 1e-3 * noise
    v = np.stack([x, y, np.broadcast_to(z, x.shape)], -1).reshape(-1, 3)
    i = np.arange(nx)[:, None] * (ny + 1) + np.arange(ny)[None, :]
    a, b, c, d = i, i + 1, i + ny + 1, i + ny + 2
    f = np.concatenate([np.stack([a, b, c], -1), np.stack([b, d, c], -1)]).reshape(-1, 3)
    return v, f


def boxes(v, f):
    p = v[f]
    return p.min(axis=1), p.max(axis=1), p.mean(axis=1)


# --------------------------------------------------------------------- checks


def node_ranges(bvh):
    """Walk the tree from the root: (parent, depth, first slot, triangle count) per node."""
    nodes = bvh.nodes
    n = len(nodes)
    parent = np.full(n, -2)
    depth = np.zeros(n, int)
    start = np.zeros(n, int)
    count = np.zeros(n, int)
    parent[0] = -1
    depth[0] = 1
    stack = [0]
    order = []
    while stack:
        i = stack.pop()
        order.append(i)
        a, b = int(nodes["a"][i]), int(nodes["b"][i])
        if b >= 0:
            continue
        assert b == -1
        assert 0 < a and a + 1 < n, f"children of node {i} out of range"
        for c in (a, a + 1):
            assert parent[c] == -2, f"node {c} has two parents"
            parent[c] = i
            depth[c] = depth[i] + 1
            stack.append(c)
    assert (parent != -2).all(), "unreachable nodes"
    for i in reversed(order):  # children before parents
        a, b = int(nodes["a"][i]), int(nodes["b"][i])
        if b >= 0:
            start[i], count[i] = a, b
        else:
            assert start[a] + count[a] == start[a + 1], "children's slot ranges are not adjacent"
            start[i], count[i] = start[a], count[a] + count[a + 1]
    return parent, depth, start, count


def check_bvh(bvh, lo, hi, max_leaf=4, bins=16):
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    n_tri = len(lo)
    nodes = bvh.nodes
    assert isinstance(bvh, BVH)
    assert nodes.dtype == NODE_DTYPE and NODE_DTYPE.itemsize == 32
    assert bvh.prim_order.dtype == np.int32 and bvh.prim_order.shape == (n_tri,)
    assert (bvh.max_leaf, bvh.bins) == (max_leaf, bins)
    assert np.array_equal(np.sort(bvh.prim_order), np.arange(n_tri)), "not a permutation"

    parent, depth, start, count = node_ranges(bvh)
    leaf = nodes["b"] >= 0
    assert (nodes["b"][~leaf] == -1).all()
    covered = np.zeros(n_tri, int)
    for i in np.flatnonzero(leaf):
        covered[nodes["a"][i]:nodes["a"][i] + nodes["b"][i]] += 1
    assert (covered == 1).all(), "leaves do not partition prim_order"
    assert start[0] == 0 and count[0] == n_tri
    assert len(nodes) == 2 * leaf.sum() - 1
    assert bvh.depth == depth.max()

    # Leaf sizes: at most max_leaf, or at most SAH_LEAF_CAP when the SAH said so.
    sizes = nodes["b"][leaf]
    assert (sizes <= max(max_leaf, SAH_LEAF_CAP)).all()

    # Children inside parents (float32), every triangle inside its node and
    # hence its leaf and all ancestors (true float64 bounds).
    nlo = nodes["lo"].astype(np.float64)
    nhi = nodes["hi"].astype(np.float64)
    child = np.flatnonzero(parent >= 0)
    assert (nodes["lo"][child] >= nodes["lo"][parent[child]]).all()
    assert (nodes["hi"][child] <= nodes["hi"][parent[child]]).all()
    slo = lo[bvh.prim_order]
    shi = hi[bvh.prim_order]
    for i in range(len(nodes)):
        s = slice(start[i], start[i] + count[i])
        true_lo, true_hi = slo[s].min(axis=0), shi[s].max(axis=0)
        assert (nlo[i] <= true_lo).all() and (nhi[i] >= true_hi).all(), f"node {i} misses a tri"
        # ... and tight: one float32 step further in would cut the triangles.
        assert (np.nextafter(nodes["lo"][i], np.float32(np.inf)) > true_lo).all(), i
        assert (np.nextafter(nodes["hi"][i], np.float32(-np.inf)) < true_hi).all(), i
    return start, count


def sah_cost(bvh):
    """SAH cost (traversal 1, intersection 1) relative to the root's area."""
    d = (bvh.nodes["hi"] - bvh.nodes["lo"]).astype(np.float64)
    area = d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0]
    leaf = bvh.nodes["b"] >= 0
    return (area[~leaf].sum() + (area[leaf] * bvh.nodes["b"][leaf]).sum()) / area[0]


def sah_prefers_leaf(tri_lo, tri_hi, cen, box_lo, box_hi, bins):
    """Replicates the builder's binned SAH (float32) for one node: True when
    no bin plane beats the leaf cost."""
    n = len(cen)
    c = cen.astype(np.float32)
    nb = int(node_bins(np.array([n]), bins)[0])
    lo32 = tri_lo.astype(np.float32)
    lo32 = np.where(lo32 > tri_lo, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    hi32 = tri_hi.astype(np.float32)
    hi32 = np.where(hi32 < tri_hi, np.nextafter(hi32, np.float32(np.inf)), hi32)

    def half_area(lo, hi):
        d = (hi - lo).astype(np.float32)
        return d[0] * (d[1] + d[2]) + d[1] * d[2]

    best = np.inf
    for a in range(3):
        c_lo, c_hi = c[:, a].min(), c[:, a].max()
        ext = float(c_hi) - float(c_lo)
        if ext <= 0:
            continue
        scale = np.float32(nb * (1.0 - 2.0**-12) / ext)
        b = ((c[:, a] - c_lo) * scale).astype(int)
        for s in range(1, nb):
            left = b < s
            if left.all() or not left.any():
                continue
            cost = half_area(lo32[left].min(0), hi32[left].max(0)) * np.float32(left.sum())
            cost += half_area(lo32[~left].min(0), hi32[~left].max(0)) * np.float32((~left).sum())
            best = min(best, float(cost))
    area = float(half_area(box_lo, box_hi))
    return not area + best < area * n * (1 - 1e-5)


# ---------------------------------------------------------------------- tests


@pytest.mark.parametrize("max_leaf,bins", [(4, 16), (1, 8), (8, 32), (2, 12), (64, 16)])
def test_random_soup(max_leaf, bins):
    v, f = soup(2000, seed=max_leaf + bins)
    lo, hi, _ = boxes(v, f)
    bvh = build_bvh_triangles(v, f, max_leaf=max_leaf, bins=bins)
    check_bvh(bvh, lo, hi, max_leaf, bins)


def test_soup_leaf_rule_matches_sah():
    v, f = soup(3000, seed=7, size=0.05)
    lo, hi, cen = boxes(v, f)
    bvh = build_bvh(lo, hi, cen, max_leaf=2)
    start, count = check_bvh(bvh, lo, hi, max_leaf=2)
    big = np.flatnonzero((bvh.nodes["b"] > 2))
    assert big.size, "expected some SAH leaves above max_leaf"
    for i in big:
        tris = bvh.prim_order[start[i]:start[i] + count[i]]
        node = bvh.nodes[i]
        assert sah_prefers_leaf(lo[tris], hi[tris], cen[tris], node["lo"], node["hi"], 16)


def test_grid_mesh():
    v, f = grid(40, 30)
    lo, hi, _ = boxes(v, f)
    bvh = build_bvh_triangles(v, f)
    check_bvh(bvh, lo, hi)
    assert bvh.depth <= 20


def test_flat_plane():
    v, f = grid(32, 32, z=0.25)
    lo, hi, _ = boxes(v, f)
    bvh = build_bvh_triangles(v, f)
    check_bvh(bvh, lo, hi)
    assert (bvh.nodes["lo"][:, 2] == 0.25).all() and (bvh.nodes["hi"][:, 2] == 0.25).all()


def test_all_triangles_at_one_point():
    n = 5000
    v = np.full((3, 3), 0.3)
    f = np.zeros((n, 3), int)
    bvh = build_bvh_triangles(v, f)
    lo, hi, _ = boxes(v, f)
    check_bvh(bvh, lo, hi)
    # Median splits down to the cap, then nothing is gained by splitting.
    leaf = bvh.nodes["b"][bvh.nodes["b"] >= 0]
    assert (leaf > 4).all() and (leaf <= SAH_LEAF_CAP).all()
    assert bvh.depth <= 12


def test_coincident_triangles_leaf_cap():
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    for n, leaves in ((SAH_LEAF_CAP, 1), (SAH_LEAF_CAP + 1, 2)):
        v = np.tile(tri, (n, 1))
        f = np.arange(3 * n).reshape(n, 3)
        bvh = build_bvh_triangles(v, f, max_leaf=1)
        check_bvh(bvh, *boxes(v, f)[:2], max_leaf=1)
        assert (bvh.nodes["b"] >= 0).sum() == leaves


def test_needles_and_duplicates():
    rng = np.random.default_rng(3)
    n = 1500
    p = rng.random((n, 3))
    d = rng.normal(size=(n, 3)) * 0.01
    needles = np.stack([p, p + d, p + 2 * d], 1)  # collinear: zero area
    dup = np.repeat(rng.random((50, 3, 3)), 20, axis=0)  # 50 triangles, 20 copies each
    v = np.concatenate([needles, dup]).reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    lo, hi, _ = boxes(v, f)
    bvh = build_bvh_triangles(v, f)
    check_bvh(bvh, lo, hi)


def test_axis_aligned_lines():
    # Every triangle is a point on the x axis: zero extent on y and z.
    x = np.repeat(np.linspace(0, 1, 400), 3)
    v = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    f = np.arange(len(v)).reshape(-1, 3)
    bvh = build_bvh_triangles(v, f, max_leaf=1)
    check_bvh(bvh, *boxes(v, f)[:2], max_leaf=1)


def test_bounds_conservative_for_float64_input():
    # Coordinates that float32 cannot represent, near 1e4 where its ulp is coarse.
    rng = np.random.default_rng(5)
    c = 1e4 + rng.random((600, 1, 3)) * 1e-2
    v = (c + rng.random((600, 3, 3)) * 1e-3).reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    lo, hi, _ = boxes(v, f)
    bvh = build_bvh_triangles(v, f, max_leaf=1)
    start, count = check_bvh(bvh, lo, hi, max_leaf=1)
    leaf = np.flatnonzero(bvh.nodes["b"] == 1)
    tri = bvh.prim_order[bvh.nodes["a"][leaf]]
    assert (bvh.nodes["lo"][leaf].astype(np.float64) <= lo[tri]).all()
    assert (bvh.nodes["hi"][leaf].astype(np.float64) >= hi[tri]).all()
    # ... and tight: within one float32 step of the float64 bounds.
    step = np.spacing(np.float32(1e4)).astype(np.float64)
    assert (lo[tri] - bvh.nodes["lo"][leaf] <= step).all()
    assert (bvh.nodes["hi"][leaf] - hi[tri] <= step).all()


@pytest.mark.parametrize("scale", [2.0**70, 2.0**-70])
def test_extreme_scales(scale):
    # Areas would overflow / underflow float32; the tree should not change much.
    v, f = soup(1000, seed=4)
    ref = build_bvh_triangles(v, f)
    bvh = build_bvh_triangles(v * scale, f)
    check_bvh(bvh, *boxes(v * scale, f)[:2])
    assert sah_cost(bvh) == pytest.approx(sah_cost(ref), rel=0.01)


def test_small_inputs():
    v, f = soup(5)
    for n in range(1, 6):
        lo, hi, cen = boxes(v, f[:n])
        bvh = build_bvh(lo, hi, cen, max_leaf=4)
        check_bvh(bvh, lo, hi)
        assert len(bvh.nodes) == (1 if n <= 4 else 3)


def test_empty_mesh():
    for bvh in (build_bvh_triangles(np.zeros((0, 3)), np.zeros((0, 3), int)),
                build_bvh(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))):
        assert bvh.nodes.shape == (1,) and bvh.nodes.dtype == NODE_DTYPE
        root = bvh.nodes[0]
        assert root["a"] == 0 and root["b"] == 0
        assert (root["lo"] == np.inf).all() and (root["hi"] == -np.inf).all()
        assert bvh.prim_order.shape == (0,) and bvh.prim_order.dtype == np.int32
        assert bvh.depth == 1


def test_sah_beats_median_split():
    # A dense cluster of tiny triangles plus a sparse scatter of others: the
    # median split cuts through the cluster, the SAH isolates it.
    rng = np.random.default_rng(11)
    dense = 0.5 + 0.01 * rng.random((1800, 1, 3)) + 0.0005 * rng.random((1800, 3, 3))
    sparse = rng.random((200, 1, 3)) * 10 + 0.02 * rng.random((200, 3, 3))
    v = np.concatenate([dense, sparse]).reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    lo, hi, cen = boxes(v, f)
    bvh = build_bvh(lo, hi, cen)
    check_bvh(bvh, lo, hi)
    assert sah_cost(bvh) < 0.8 * sah_cost(median_bvh(lo, hi, cen, 4))


def median_bvh(lo, hi, cen, max_leaf):
    """Reference: object-median split along the longest centroid axis."""
    nodes, order = [], []

    def build(idx):
        i = len(nodes)
        nodes.append(None)
        box = (lo[idx].min(0), hi[idx].max(0))
        if len(idx) <= max_leaf:
            nodes[i] = (box, len(order), len(idx))
            order.extend(idx)
            return i
        axis = np.argmax(cen[idx].max(0) - cen[idx].min(0))
        idx = idx[np.argsort(cen[idx, axis], kind="stable")]
        half = len(idx) // 2
        nodes[i] = (box, build(idx[:half]), -1)
        build(idx[half:])
        return i

    build(np.arange(len(lo)))
    out = np.zeros(len(nodes), NODE_DTYPE)
    for i, (box, a, b) in enumerate(nodes):
        out[i] = (box[0], a, box[1], b)
    return BVH(out, np.array(order, np.int32), 0, max_leaf, 16)


def test_deterministic_and_dtype_agnostic():
    v, f = soup(700, seed=2)
    a = build_bvh_triangles(v, f)
    b = build_bvh_triangles(v.astype(np.float32), f.astype(np.int32))
    c = build_bvh_triangles(v, f)
    assert np.array_equal(a.nodes, c.nodes) and np.array_equal(a.prim_order, c.prim_order)
    check_bvh(b, *boxes(v.astype(np.float32), f)[:2])


def dfs_nodes(nodes):
    """The nodes in depth-first order with renumbered child links: equal for equal trees."""
    order, stack = [], [0]
    while stack:
        i = stack.pop()
        order.append(i)
        if nodes["b"][i] < 0:
            stack += [nodes["a"][i] + 1, nodes["a"][i]]
    new = np.empty(len(nodes), int)
    new[order] = np.arange(len(nodes))
    out = nodes[order]
    inner = out["b"] < 0
    out["a"][inner] = new[out["a"][inner]]
    return out


def far_clumps_soup():
    """A soup whose small far clumps make grouped subtree tasks."""
    v, f = soup(30000, seed=3)
    rng = np.random.default_rng(5)
    clumps = [soup(n, seed=10 + i, size=0.001)[0] * 0.01 + rng.normal(size=3) * 5
              for i, n in enumerate([40, 300, 90, 700, 25])]  # small far nodes: grouped tasks
    v = np.concatenate([v] + clumps)
    return v, np.arange(len(v)).reshape(-1, 3)


def ray_hits(orig, d, tri):
    """Möller-Trumbore: hit distance of one ray against triangles (n, 3, 3), inf on a miss."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = orig - tri[:, 0]
        u = (s * p).sum(1) * inv
        q = np.cross(s, e1)
        v = (q * d).sum(1) * inv
        t = (e2 * q).sum(1) * inv
    ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(ok, t, np.inf)


def test_traversal_matches_brute_force():
    # Walk the nodes the way the OpenCL kernel does (children a and a + 1,
    # leaves prim_order[a:a + b]) and compare closest hits with brute force.
    v, f = grid(30, 30)
    tri = v[f]
    bvh = build_bvh_triangles(v, f)
    nodes = bvh.nodes
    rng = np.random.default_rng(9)
    for _ in range(100):
        orig = np.array([*rng.uniform(-1, 1, 2), 2.0])
        d = np.array([*rng.normal(scale=0.3, size=2), -1.0])
        inv = 1.0 / d
        best, stack, visited = np.inf, [0], 0
        while stack:
            i = stack.pop()
            visited += 1
            t0 = (nodes["lo"][i] - orig) * inv
            t1 = (nodes["hi"][i] - orig) * inv
            if max(np.minimum(t0, t1).max(), 0.0) > min(np.maximum(t0, t1).min(), best):
                continue
            a, b = int(nodes["a"][i]), int(nodes["b"][i])
            if b < 0:
                stack += [a, a + 1]
            elif b:
                best = min(best, ray_hits(orig, d, tri[bvh.prim_order[a:a + b]]).min())
        assert best == ray_hits(orig, d, tri).min()
        assert visited < len(nodes) / 4  # the boxes actually cull


@pytest.mark.parametrize(
    "kwargs",
    [dict(max_leaf=0), dict(max_leaf=65), dict(max_leaf=2.0), dict(max_leaf=True),
     dict(bins=7), dict(bins=33), dict(bins="16"), dict(workers=0), dict(workers=1.0)],
)
def test_invalid_parameters(kwargs):
    v, f = soup(10)
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        build_bvh_triangles(v, f, **kwargs)
    with pytest.raises(ValueError, match=name):
        build_bvh(*boxes(v, f), **kwargs)


def test_invalid_input():
    v, f = soup(10)
    lo, hi, cen = boxes(v, f)
    bad = lo.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="triangle 7"):
        build_bvh(bad, hi, cen)
    bad = cen.copy()
    bad[3, 0] = np.inf
    with pytest.raises(ValueError, match="triangle 3"):
        build_bvh(lo, hi, bad)
    with pytest.raises(ValueError, match="triangle 4"):
        build_bvh(np.where(np.arange(10)[:, None] == 4, hi + 1, lo), hi, cen)
    with pytest.raises(ValueError, match="shape"):
        build_bvh(lo, hi[:5], cen)
    with pytest.raises(ValueError, match="shape"):
        build_bvh(lo[:, :2], hi, cen)
    with pytest.raises(ValueError):
        build_bvh_triangles(v, f + 1000)
    with pytest.raises(ValueError):
        build_bvh_triangles(v, f.astype(float))


def test_round_out_matches_nextafter():
    """_round_out's masked integer steps equal a cast plus np.nextafter outwards wherever
    the cast rounded inwards: signed zeros, float32 denormals and their float64 neighbours,
    exact float32 values, both signs, the largest accepted magnitudes."""
    from clcache.accel.bvh import _round_out

    tiny = float(np.finfo(np.float32).smallest_subnormal)
    base = np.array([0.0, -0.0, tiny, -tiny, tiny * 0.3, -tiny * 0.3, tiny * 1.7, 1.0, -1.0,
                     1 / 3, -1 / 3, 1e-40, -1e-40, 3e-39, 1e38, -1e38, 2.0**-126, 16777217.0])
    rng = np.random.default_rng(4)
    x = np.concatenate([base, rng.normal(size=3000) * 10.0 ** rng.integers(-40, 38, 3000)])
    x = x[np.abs(x) <= 1e38].reshape(-1, 3)
    lo, hi = _round_out(x, x)
    ref_lo = x.astype(np.float32)
    ref_lo = np.where(ref_lo > x, np.nextafter(ref_lo, np.float32(-np.inf)), ref_lo)
    ref_hi = x.astype(np.float32)
    ref_hi = np.where(ref_hi < x, np.nextafter(ref_hi, np.float32(np.inf)), ref_hi)
    assert (lo <= x).all() and (hi >= x).all()
    assert np.array_equal(lo.view(np.int32), ref_lo.view(np.int32))
    assert np.array_equal(hi.view(np.int32), ref_hi.view(np.int32))


# ------------------------------------------------------------ worker processes


@pytest.fixture
def pools(monkeypatch):
    """The ``bvh_workers.Workers`` made during the test, with workers on test-sized meshes."""
    from clcache.accel import bvh as bvh_module
    from clcache.accel import bvh_workers

    monkeypatch.setattr(bvh_module, "_PARALLEL_MIN", 1000)
    made = []

    class Recorded(bvh_workers.Workers):
        def __init__(self, *args):
            made.append(self)
            super().__init__(*args)

    monkeypatch.setattr(bvh_workers, "Workers", Recorded)
    before = shm_blocks()
    yield made
    assert shm_blocks() <= before, "shared memory left behind"


def shm_blocks():
    """The names of the SharedMemory blocks there are (Linux), or an empty set."""
    if not os.path.isdir("/dev/shm"):
        return set()
    return {name for name in os.listdir("/dev/shm") if name.startswith("psm_")}


def shm_exists(name):
    from multiprocessing import shared_memory
    try:
        shared_memory.SharedMemory(name).close()
    except FileNotFoundError:
        return False
    return True


def test_process_build_is_the_single_process_tree(pools):
    """Subtrees built in worker processes and here (lone and grouped tasks) stitch into
    exactly the tree of the one-process build: same prim_order, same nodes up to
    numbering, same 8-wide layout; the workers exit and the shared rows are freed."""
    from clcache.accel.bvh8 import collapse

    v, f = far_clumps_soup()
    ref = build_bvh_triangles(v, f, workers=1)
    assert not pools
    for workers in (2, 4):
        bvh = build_bvh_triangles(v, f, workers=workers)
        assert np.array_equal(bvh.prim_order, ref.prim_order)
        assert bvh.depth == ref.depth and len(bvh.nodes) == len(ref.nodes)
        assert dfs_nodes(bvh.nodes).tobytes() == dfs_nodes(ref.nodes).tobytes()
        wide, levels = collapse(bvh.nodes)
        wide_ref, levels_ref = collapse(ref.nodes)
        assert levels == levels_ref and wide.tobytes() == wide_ref.tobytes()
    check_bvh(bvh, *boxes(v, f)[:2])
    assert [pool.n_proc for pool in pools] == [1, 3]
    assert all(len(pool._futures) >= pool.n_proc for pool in pools)  # tasks went to workers
    assert all(p.exitcode == 0 for pool in pools for p in pool.processes)
    assert all(pool.rows is None and not shm_exists(pool._shm.name) for pool in pools)
    lo, hi, cen = boxes(v, f)
    assert build_bvh(lo, hi, cen, workers=2).prim_order.tobytes() == ref.prim_order.tobytes()
    assert len(pools) == 3


def test_process_build_without_shared_rows(pools, monkeypatch):
    """Where no shared memory can be made, tasks carry their triangles' rows: the same
    tree, and the workers exit."""
    from clcache.accel import bvh_workers

    v, f = far_clumps_soup()
    ref = build_bvh_triangles(v, f, workers=1)
    asked = []
    monkeypatch.setattr(bvh_workers, "_create_shared", lambda size: asked.append(size))
    bvh = build_bvh_triangles(v, f, workers=3)
    assert asked == [36 * len(f)] and [pool.n_proc for pool in pools] == [2]
    assert pools[0].rows is None and pools[0]._shm is None and len(pools[0]._futures) >= 2
    assert all(p.exitcode == 0 for p in pools[0].processes)
    assert bvh.prim_order.tobytes() == ref.prim_order.tobytes()
    assert dfs_nodes(bvh.nodes).tobytes() == dfs_nodes(ref.nodes).tobytes()


def test_no_interpreter_to_start_builds_here(pools, monkeypatch):
    """Where no worker process can be started, this process builds the whole tree."""
    from clcache.accel import bvh_workers

    def no_processes(*args, **kwargs):
        raise OSError("no interpreter")

    v, f = far_clumps_soup()
    ref = build_bvh_triangles(v, f, workers=1)
    monkeypatch.setattr(bvh_workers, "ProcessPoolExecutor", no_processes)
    bvh = build_bvh_triangles(v, f, workers=2)
    assert len(pools) == 1 and not pools[0].wait_started() and not pools[0].processes
    assert not shm_exists(pools[0]._shm.name)
    assert bvh.prim_order.tobytes() == ref.prim_order.tobytes()
    assert dfs_nodes(bvh.nodes).tobytes() == dfs_nodes(ref.nodes).tobytes()


def test_workers_are_fresh_interpreters():
    """A worker is spawned, not forked from this process (which may hold OpenCL threads):
    no pyopencl in it although this process imported it; Ctrl-C is left to this process;
    OpenBLAS on one thread; this process's environment as it was."""
    pytest.importorskip("pyopencl")
    import sys

    from clcache.accel import bvh_workers

    assert "pyopencl" in sys.modules
    blas = os.environ.get("OPENBLAS_NUM_THREADS")
    with bvh_workers.started(2, 1000, 0) as pool:
        assert pool.result(pool.submit(os.getpid)) in {p.pid for p in pool.processes}
        assert os.environ.get("OPENBLAS_NUM_THREADS") == blas  # (set while spawning only)
        probe = ("__import__('sys').modules.get('pyopencl'), __import__('os').getppid(), "
                 "__import__('signal').getsignal(2) == __import__('signal').SIG_IGN, "
                 "__import__('os').environ.get('OPENBLAS_NUM_THREADS')")
        for info in [pool.result(pool.submit(eval, probe)) for _ in range(4)]:
            assert info == (None, os.getpid(), True, "1")
        assert {f.result() for f in pool.ready} <= {p.pid for p in pool.processes}
    assert len(pool.processes) == 2 and all(p.exitcode == 0 for p in pool.processes)


@pytest.mark.parametrize("stdin", [False, True])
def test_workers_skip_the_main_script(tmp_path, stdin):
    """A script that builds at top level, with no ``if __name__ == "__main__"`` guard, runs
    once: the workers do not run it again (spawn's default), also when it came on stdin."""
    import subprocess
    import sys

    script = tmp_path / "build.py"
    script.write_text(
        "import os, sys\n"
        "import numpy as np\n"
        "from clcache.accel import bvh\n"
        "print('ran', os.getpid(), file=sys.stderr)\n"
        "bvh._PARALLEL_MIN = 1000\n"
        "c = np.random.default_rng(0).random((3000, 1, 3))\n"
        "v = (c + 0.01 * np.random.default_rng(1).random((3000, 3, 3))).reshape(-1, 3)\n"
        "tree = bvh.build_bvh_triangles(v, np.arange(9000).reshape(-1, 3), workers=2)\n"
        "print(len(tree.nodes))\n")
    if stdin:
        run = subprocess.run([sys.executable, "-"], input=script.read_text(),
                             capture_output=True, text=True, cwd=tmp_path)
    else:
        run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stderr.count("ran ") == 1, run.stderr
    assert int(run.stdout) > 1000


def _exit_mid_task(*args):
    os._exit(3)


def _raise_in_task(*args):
    raise ZeroDivisionError("from the worker")


@pytest.mark.parametrize("task, message", [
    (_exit_mid_task, "BVH worker process died"),
    (_raise_in_task, "ZeroDivisionError.*from the worker"),
    (lambda *args: None, "task failed.*pickle"),  # a task that cannot be sent
])
def test_worker_failure_raises_and_leaves_no_process(pools, monkeypatch, task, message):
    """A worker that dies or raises, or a task that cannot reach it, makes the build raise
    RuntimeError (with the worker's traceback) rather than hang; every worker is reaped."""
    from clcache.accel import bvh as bvh_module

    monkeypatch.setattr(bvh_module, "_run_task", task)
    v, f = far_clumps_soup()
    with pytest.raises(RuntimeError, match=f"(?s){message}"):
        build_bvh_triangles(v, f, workers=3)
    assert [pool.n_proc for pool in pools] == [2]
    assert all(p.exitcode is not None for p in pools[0].processes)
    assert not shm_exists(pools[0]._shm.name)


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
def test_interrupt_in_the_main_process_kills_the_workers(pools, monkeypatch):
    """Ctrl-C (or any exception) while this process builds its share: the workers are
    killed at once (mid-task) and reaped, the shared rows freed, the exception goes on."""
    import time

    from clcache.accel import bvh as bvh_module

    def interrupt(self, *args):
        time.sleep(0.5)  # the worker is busy with its task by now
        raise KeyboardInterrupt

    monkeypatch.setattr(bvh_module._LevelBuilder, "run", interrupt)
    monkeypatch.setattr(bvh_module, "_run_task", _sleep_in_task)
    v, f = far_clumps_soup()
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        build_bvh_triangles(v, f, workers=2)
    assert time.perf_counter() - t0 < 20
    assert [pool.n_proc for pool in pools] == [1]
    assert [p.exitcode for p in pools[0].processes] == [-9]  # SIGKILL, not an exit after the task
    assert not shm_exists(pools[0]._shm.name)


def test_interrupt_with_a_result_unread_frees_it(pools, monkeypatch):
    """Ctrl-C once a worker's result is waiting: its shared memory is freed too."""
    import time

    from clcache.accel import bvh as bvh_module

    def interrupt(self, *args):
        deadline = time.monotonic() + 60
        while not all(f.done() for f in pools[0]._futures) and time.monotonic() < deadline:
            time.sleep(0.01)
        raise KeyboardInterrupt

    monkeypatch.setattr(bvh_module._LevelBuilder, "run", interrupt)
    v, f = far_clumps_soup()
    with pytest.raises(KeyboardInterrupt):
        build_bvh_triangles(v, f, workers=2)
    assert pools[0]._futures and all(f.done() and not f.exception() for f in pools[0]._futures)


def _sleep_in_task(*args):
    import time
    time.sleep(60)
