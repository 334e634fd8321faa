"""The 8-wide device nodes (clcache/bvh8.py) against the binary BVH they regroup."""
import numpy as np
import pytest

from clcache import Accel
from clcache.accel.bvh import build_bvh_triangles
from clcache.accel.bvh8 import collapse
from clcache.core.layouts import NODE_ROWS as ROWS, NODE_WIDTH as WIDTH
from oracles import brute_force_intersect
from test_accel import compare, make_mesh


def lanes(wide):
    """(lo (M,W,3), hi (M,W,3), ref (M,W), count (M,W)) of a collapsed node array."""
    w = wide.reshape(-1, ROWS, WIDTH)
    lo = np.stack([w[:, 0], w[:, 1], w[:, 2]], -1)
    hi = np.stack([w[:, 3], w[:, 4], w[:, 5]], -1)
    return lo, hi, w[:, 6].view(np.int32), w[:, 7].view(np.int32)


def check_wide(bvh, tri_lo, tri_hi):
    wide, levels = collapse(bvh.nodes)
    lo, hi, ref, cnt = lanes(wide)
    used = lo[..., 0] <= hi[..., 0]
    inner = used & (cnt < 0)
    leaf = used & (cnt >= 0)
    # every slot in exactly one leaf lane
    covered = np.zeros(len(bvh.prim_order), int)
    for s, c in zip(ref[leaf], cnt[leaf]):
        covered[s:s + c] += 1
    assert (covered == 1).all()
    # each interior lane's box holds its child node's boxes; each node is referenced once
    child = ref[inner]
    assert sorted(child.tolist()) == list(range(1, len(ref)))
    for (m, k), c in zip(np.argwhere(inner), child):
        u = lo[c, :, 0] <= hi[c, :, 0]
        assert (lo[c][u] >= lo[m, k]).all() and (hi[c][u] <= hi[m, k]).all()
    # each leaf lane's box holds its triangles' boxes
    for (m, k) in np.argwhere(leaf):
        prims = bvh.prim_order[ref[m, k]:ref[m, k] + cnt[m, k]]
        assert (tri_lo[prims] >= lo[m, k]).all() and (tri_hi[prims] <= hi[m, k]).all()
    # unused lanes are empty boxes no ray enters; regrouping divides the levels by ~3
    assert (lo[~used] == np.inf).all() and (hi[~used] == -np.inf).all()
    assert levels <= max(1, (bvh.depth + 2) // 3 + 1)
    return wide, levels, used


@pytest.mark.parametrize("max_leaf", [1, 4, 16])
def test_collapse_keeps_every_triangle_and_box(max_leaf):
    v, f = make_mesh(np.random.default_rng(3))
    bvh = build_bvh_triangles(v, f, max_leaf=max_leaf)
    tri = v[f].astype(np.float32)
    wide, _, used = check_wide(bvh, tri.min(1), tri.max(1))
    # a node stops short of WIDTH children only when no child is left to open
    cnt = lanes(wide)[3]
    short = used.sum(1) < WIDTH
    assert not (used & (cnt < 0))[short].any()
    assert used.sum(1).mean() > WIDTH / 2  # more than half the lanes used, on average


def test_single_leaf_and_empty_trees():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    for f in (np.array([[0, 1, 2]]), np.zeros((0, 3), int)):
        bvh = build_bvh_triangles(v, f)
        wide, levels = collapse(bvh.nodes)
        lo, hi, ref, cnt = lanes(wide)
        assert levels == 1 and len(ref) == 1 and cnt[0, 0] == len(f)
        assert (lo[0, 1:] == np.inf).all()


@pytest.mark.parametrize("max_leaf", [1, 16])
def test_traversal_with_small_and_large_leaves(device, max_leaf):
    """Leaves of one triangle, and of up to 16 (four float4 passes), against brute force."""
    v, f = make_mesh(np.random.default_rng(4))
    acc = Accel(v, f, device, max_leaf=max_leaf)
    rng = np.random.default_rng(5)
    o = rng.uniform(-2, 2, (4000, 3))
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    compare(acc, o, d, v[f])
    occ = acc.occluded(o, d, 1.0)
    bt = brute_force_intersect(o, d, v[f], 1.0)[0]
    near = np.abs(bt - 1.0) < 1e-4
    np.testing.assert_array_equal(occ[~near], np.isfinite(bt)[~near])
