"""Accel (BVH upload + OpenCL traversal) against a float64 brute-force oracle."""
import numpy as np
import pytest
import trimesh

from clcache import Accel
from oracles import brute_force_intersect


def make_mesh(rng):
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.8)           # 1280 closed tris
    soup_c = rng.uniform(-1.5, 1.5, (400, 1, 3))
    soup = soup_c + rng.normal(0, 0.15, (400, 3, 3))
    v = np.concatenate([s.vertices, soup.reshape(-1, 3)])
    f = np.concatenate([s.faces, len(s.vertices) + np.arange(1200).reshape(-1, 3)])
    return v, f


def near_edge(orig, dirs, tris, best_t, eps=1e-5):
    """Rays with a candidate hit in front of (or at) the closest one that grazes an edge."""
    o, d = orig.astype(np.float64), dirs.astype(np.float64)
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    out = np.zeros(len(o), bool)
    for a in range(0, len(o), 256):
        oo, dd = o[a:a + 256, None], d[a:a + 256, None]
        p = np.cross(dd, e2[None])
        det = np.einsum("rfk,fk->rf", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1 / det
            s = oo - v0[None]
            u = np.einsum("rfk,rfk->rf", s, p) * inv
            q = np.cross(s, e1[None])
            v = np.einsum("rfk,rfk->rf", dd, q) * inv
            t = np.einsum("rfk,fk->rf", q, e2) * inv
        bt = np.where(np.isfinite(best_t[a:a + 256]), best_t[a:a + 256], np.inf)[:, None]
        margin = np.minimum(np.minimum(u, v), 1 - u - v)
        cand = (det != 0) & (t > 0) & (t <= bt * (1 + 1e-4) + 1e-6)
        out[a:a + 256] = (cand & (np.abs(margin) < eps)).any(axis=1)
    return out


def compare(acc, orig, dirs, tris, tmax=np.inf):
    t, prim = acc.intersect(orig, dirs, tmax)
    bt, bp, second = brute_force_intersect(orig, dirs, tris, tmax)
    ambiguous = near_edge(orig, dirs, tris, bt) | (np.isfinite(bt) & (second <= bt * (1 + 1e-4)))
    ok = ~ambiguous
    assert ok.mean() > 0.9, "test rays are mostly ambiguous; the test would prove little"
    np.testing.assert_array_equal(prim[ok], bp[ok])
    hit = ok & (bp >= 0)
    np.testing.assert_allclose(t[hit], bt[hit], rtol=1e-4)
    assert np.all(np.isinf(t[ok & (bp < 0)]))
    return t, prim, bt, bp, ok


@pytest.fixture(scope="module")
def scene(device):
    rng = np.random.default_rng(1)
    v, f = make_mesh(rng)
    return v, f, v[f], Accel(v, f, device)


def test_random_rays_match_brute_force(scene):
    v, f, tris, acc = scene
    rng = np.random.default_rng(2)
    o = rng.uniform(-2, 2, (10000, 3))
    d = rng.normal(size=(10000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, prim, bt, bp, ok = compare(acc, o, d, tris)
    assert (bp[ok] >= 0).sum() > 2000 and (bp[ok] < 0).sum() > 1000  # both cases exercised


def test_tmax_limits_hits(scene):
    v, f, tris, acc = scene
    rng = np.random.default_rng(3)
    o = rng.uniform(-2, 2, (4000, 3))
    d = rng.normal(size=(4000, 3))
    compare(acc, o, d, tris, tmax=0.7)  # unnormalised directions: t in units of |d|


def test_axis_parallel_rays_with_signed_zeros(scene):
    v, f, tris, acc = scene
    rng = np.random.default_rng(4)
    n = 6000
    o = rng.uniform(-1.7, 1.7, (n, 3))
    axis = rng.integers(0, 3, n)
    d = np.zeros((n, 3))
    d[np.arange(n), axis] = rng.choice([-1.0, 1.0], n)
    d[rng.random((n, 3)) < 0.5] *= -1.0  # flips some zeros to -0.0
    assert np.signbit(d[d == 0]).any() and (~np.signbit(d[d == 0])).any()
    compare(acc, o, d, tris)


def test_rays_starting_on_surfaces(scene):
    v, f, tris, acc = scene
    rng = np.random.default_rng(5)
    n = 5000
    start = rng.integers(0, len(f), n)
    b = rng.dirichlet([1, 1, 1], n)
    o = np.einsum("rk,rkj->rj", b, tris[start])
    d = rng.normal(size=(n, 3))
    t, prim = acc.intersect(o, d)
    # Both sides may see the start triangle at t ~ rounding: the oracle ignores t < eps and
    # the kernel may report such a self-hit (the renderer offsets its origins to avoid them).
    eps = 1e-5
    bt, bp, second = brute_force_intersect(o, d, tris, tmin=eps)
    far = ~np.isfinite(bt) | (second > bt * (1 + 1e-4))
    # A ray leaving a planar triangle cannot meet it again: prim == start is rounding.
    self_hit = prim == start
    clear = far & ~near_edge(o, d, tris, bt)
    # t near 0 is limited by float32 coordinates (~1e-7 absolute), hence the atol
    agree = (prim == bp) & (np.isclose(t, bt, rtol=1e-4, atol=1e-5) | (np.isinf(t) & np.isinf(bt)))
    assert (clear & ~self_hit).mean() > 0.4  # unoffset origins self-hit about half the time
    assert np.all(agree[clear] | self_hit[clear])


def test_occluded_matches_intersect(scene):
    v, f, tris, acc = scene
    rng = np.random.default_rng(6)
    o = rng.uniform(-2, 2, (8000, 3))
    d = rng.normal(size=(8000, 3))
    t, _ = acc.intersect(o, d)
    tmax = rng.uniform(0, 3, 8000)
    occ = acc.occluded(o, d, tmax)
    clear = np.abs(t - tmax) > 1e-4 * np.maximum(tmax, 1)
    np.testing.assert_array_equal(occ[clear], (t < tmax)[clear])


def test_empty_and_degenerate_meshes(device):
    acc = Accel(np.zeros((0, 3)), np.zeros((0, 3), int), device)
    t, prim = acc.intersect([[0, 0, 0]], [[0, 0, 1]])
    assert np.isinf(t[0]) and prim[0] == -1
    assert not acc.occluded([[0, 0, 0]], [[0, 0, 1]], 10)[0]
    # zero-area and needle triangles next to one real one: only the real one is ever hit
    v = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 0, 0], [2, 0, 0],
                  [-1, -1, 1], [1, -1, 1], [0, 1, 1]], float)
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    acc = Accel(v, f, device)
    t, prim = acc.intersect([[0, 0, 0], [0.5, 0, -1]], [[0, 0, 1], [0, 0, 1]])
    assert prim.tolist() == [2, 2] and np.allclose(t, [1, 2])


def test_non_finite_vertex_is_named(device):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]])
    with pytest.raises(ValueError, match="vertex 2"):
        Accel(v, [[0, 1, 2]], device)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 1001])
def test_odd_ray_counts_pair_up(scene, n):
    """The kernels take rays i and i + (n + 1) / 2 per work-item: every count, odd ones
    included, answers each ray exactly as in a larger batch."""
    v, f, tris, acc = scene
    rng = np.random.default_rng(7)
    o = rng.uniform(-2, 2, (2000, 3))
    d = rng.normal(size=(2000, 3))
    t_all, p_all = acc.intersect(o, d)
    occ_all = acc.occluded(o, d, 1.0)
    t, p = acc.intersect(o[:n], d[:n])
    np.testing.assert_array_equal(p, p_all[:n])
    np.testing.assert_array_equal(t, t_all[:n])
    np.testing.assert_array_equal(acc.occluded(o[:n], d[:n], 1.0), occ_all[:n])


def test_rays_entering_every_child_fill_the_stack(device):
    """A stack of 32768 parallel cards: a ray through it enters every child of every node it
    visits, so the closest-hit stack (seven pushes a level, eight entries written at once)
    reaches its bound; hits still equal brute force, front and back."""
    k = 32768
    z = np.repeat(np.arange(k) * 1e-3, 3)
    xy = np.tile([[-1.0, -1.0], [3.0, -1.0], [-1.0, 3.0]], (k, 1))
    v = np.column_stack([xy, z])
    f = np.arange(3 * k).reshape(-1, 3)
    acc = Accel(v, f, device)
    assert acc.levels >= 4
    rng = np.random.default_rng(11)
    xy0 = rng.uniform(-0.5, 0.5, (64, 2))
    o = np.concatenate([np.column_stack([xy0, np.full(64, -1.0)]),
                        np.column_stack([xy0, np.full(64, 40.0)])])
    d = np.concatenate([np.tile([0.0, 0.0, 1.0], (64, 1)), np.tile([0.0, 0.0, -1.0], (64, 1))])
    d[::3, :2] += rng.normal(0, 0.05, (len(d[::3]), 2))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, prim = acc.intersect(o, d)
    bt, bp, _ = brute_force_intersect(o, d, v[f])
    np.testing.assert_array_equal(prim, bp)
    np.testing.assert_allclose(t, bt, rtol=1e-5)
    assert set(bp[:64]) == {0} and set(bp[64:]) == {k - 1}
