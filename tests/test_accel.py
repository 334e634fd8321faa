"""Accel (BVH upload + OpenCL traversal) against a float64 brute-force oracle."""
import numpy as np
import pytest
import trimesh

from clcache import Accel
from clcache.accel.accel import FLAT_MAX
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
            margin = np.minimum(np.minimum(u, v), 1 - u - v)
        bt = np.where(np.isfinite(best_t[a:a + 256]), best_t[a:a + 256], np.inf)[:, None]
        cand = (det != 0) & (t > 0) & (t <= bt * (1 + 1e-4) + 1e-6)
        out[a:a + 256] = (cand & (np.abs(margin) < eps)).any(axis=1)
    return out


def packets(orig, dirs, tmax=None, coherent=True):
    """With ``coherent``, the directions bent into bundles: each group of eight (the rays
    intersect_coherent takes together) turned to within ~3 degrees of its first ray, so that
    most groups pass the packet test (a shared dominant axis and directions within ~18
    degrees, cl/geometry.h) and are traced as one packet, although their origins and tmax are
    random; checks that it is so."""
    if not coherent:
        return orig, dirs, tmax
    d = np.array(dirs, np.float64)
    n = len(d)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    first = np.repeat(unit[::8], 8, axis=0)[:n]
    scale = np.linalg.norm(d, axis=1, keepdims=True)  # lengths kept: t is in units of |d|
    d = np.where((np.arange(n) % 8 == 0)[:, None], d, (first + 0.05 * unit) * scale)
    a = np.abs(d)
    kz = np.argmax(a, axis=1)
    g = n // 8 * 8
    kg, ug = kz[:g].reshape(-1, 8), (d / scale)[:g].reshape(-1, 8, 3)
    cos = (ug * ug[:, :1]).sum(-1) / np.linalg.norm(ug, axis=-1)
    passing = (kg == kg[:, :1]).all(1) & (cos >= 0.96).all(1)
    assert g == 0 or passing.mean() > 0.8, passing.mean()
    return orig, d, tmax


def compare(acc, orig, dirs, tris, tmax=np.inf, coherent=False, atol=1e-6):
    """Hits against the float64 oracle's. atol: float32 coordinates put an absolute error of
    ~1e-7 of the mesh's extent (here 2-4) on t, whatever t is (seen on hits at t ~ 2e-4)."""
    t, prim = acc.intersect(orig, dirs, tmax, coherent=coherent)
    bt, bp, second = brute_force_intersect(orig, dirs, tris, tmax)
    ambiguous = near_edge(orig, dirs, tris, bt) | (np.isfinite(bt) & (second <= bt * (1 + 1e-4)))
    ok = ~ambiguous
    assert ok.mean() > 0.9, "test rays are mostly ambiguous; the test would prove little"
    np.testing.assert_array_equal(prim[ok], bp[ok])
    hit = ok & (bp >= 0)
    np.testing.assert_allclose(t[hit], bt[hit], rtol=1e-4, atol=atol)
    assert np.all(np.isinf(t[ok & (bp < 0)]))
    return t, prim, bt, bp, ok


def make_small_mesh(rng, n=FLAT_MAX):
    """n triangles (up to FLAT_MAX: traced without the BVH, every triangle against eight
    rays): a closed icosahedron and a soup."""
    s = trimesh.creation.icosphere(subdivisions=0, radius=0.8)           # 20 closed tris
    soup = rng.uniform(-1.2, 1.2, (n - 20, 1, 3)) + rng.normal(0, 0.6, (n - 20, 3, 3))
    v = np.concatenate([s.vertices, soup.reshape(-1, 3)])
    f = np.concatenate([s.faces, len(s.vertices) + np.arange(3 * (n - 20)).reshape(-1, 3)])
    return v, f


@pytest.fixture(scope="module", params=["bvh", "flat"])
def scene(device, request):
    """A 1680-triangle mesh through its BVH, or one of FLAT_MAX triangles without."""
    rng = np.random.default_rng(1)
    v, f = (make_mesh if request.param == "bvh" else make_small_mesh)(rng)
    acc = Accel(v, f, device)
    assert acc.flat == (request.param == "flat") and len(f) == (FLAT_MAX if acc.flat else 1680)
    return v, f, v[f], acc


@pytest.mark.parametrize("coherent", [False, True])
def test_random_rays_match_brute_force(scene, coherent):
    v, f, tris, acc = scene
    rng = np.random.default_rng(2)
    o = rng.uniform(-2, 2, (10000, 3))
    d = rng.normal(size=(10000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o, d, _ = packets(o, d, None, coherent)
    t, prim, bt, bp, ok = compare(acc, o, d, tris, coherent=coherent)
    assert (bp[ok] >= 0).sum() > 2000 and (bp[ok] < 0).sum() > 1000  # both cases exercised


def test_any_mesh_size_across_float_range(scene, device):
    """The device works in Accel.unit's units, a power of two: a mesh scaled by 2^k (float
    products of three coordinates leave float32 past ~1e12 and below ~1e-13) gives the same
    prims and t times 2^k, to the bit; scaled by 1e30 or 1e-30 it matches the float64 oracle.
    Rays and tmax scale with it; directions are unit vectors. The unit follows the faces'
    vertices only: an unused one far away changes nothing."""
    v, f, tris, acc = scene
    rng = np.random.default_rng(12)
    o = rng.uniform(-2, 2, (4000, 3))
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tmax = rng.uniform(0.5, 3, 4000)
    t0, p0 = acc.intersect(o, d)
    occ0 = acc.occluded(o, d, tmax)
    for k in (-100, -45, 45, 120):  # (2^-120 would leave t itself float32 denormals)
        s = 2.0 ** k
        big = Accel(v * s, f, device)
        assert big.unit == acc.unit / s
        t, prim = big.intersect(o * s, d)
        np.testing.assert_array_equal(prim, p0)
        np.testing.assert_array_equal(t.astype(np.float64), t0.astype(np.float64) * s)
        np.testing.assert_array_equal(big.occluded(o * s, d, tmax * s), occ0)
    for s in (1e-30, 1e30):
        compare(Accel(v * s, f, device), o * s, d, tris * s)
    far = Accel(np.vstack([v, [[1e30, -1e30, 1e30]]]), f, device)  # an unused vertex
    assert far.unit == acc.unit and not far.origin.any()
    np.testing.assert_array_equal(far.intersect(o, d)[0], t0)


def test_bad_mesh_arrays_are_refused(device):
    v = np.eye(3)
    with pytest.raises(ValueError, match="integer vertex indices"):
        Accel(v, np.array([[0.0, 1.7, 2.0]]), device)  # was truncated to [0, 1, 2]
    with pytest.raises(ValueError, match=r"must be \(V, 3\) and \(F, 3\)"):
        Accel(v, np.array([[0, 1, 2, 0]]), device)
    assert Accel(v, np.array([[0.0, 1.0, 2.0]]), device).num_triangles == 1  # integral floats


def test_mesh_beyond_the_device_is_refused(scene, device, limit_device):
    """Triangle planes (36 bytes a triangle) or nodes past the largest allocation: a
    ValueError naming the triangles, before the build where the count tells."""
    from clcache.accel.accel import plane_stride
    v, f, tris, acc = scene
    planes = 4 * (4 + 9 * plane_stride(len(f)))
    limit_device(planes - 1, 1 << 40)
    with pytest.raises(ValueError, match=rf"{len(f)} triangles need {planes} bytes of triangle "
                                         r"planes.*at most about \d+ triangles fit"):
        Accel(v, f, device)
    from clcache.accel.accel import check_fits
    limit_device(planes, 1 << 40)  # the planes fit; nodes one byte past the limit do not
    check_fits(device, len(f), planes)
    with pytest.raises(ValueError, match=rf"{planes + 1} bytes of nodes, beyond"):
        check_fits(device, len(f), planes + 1)
    assert Accel(v, f, device).nbytes <= 2 * planes


def test_mesh_far_from_the_origin(scene, device):
    """A mesh ~3 across, 1e7 from the origin, where float32 steps are 1: the device works
    about its centre (Accel.origin), so hits match the float64 oracle as at the origin."""
    v, f, tris, acc = scene
    off = np.array([1e7, -3e6, 5e6])
    far = Accel(v + off, f, device)
    np.testing.assert_allclose(far.origin, off + 0.5 * (v.min(0) + v.max(0)))
    rng = np.random.default_rng(13)
    o = rng.uniform(-2, 2, (4000, 3))
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    compare(far, o + off, d, tris + off)  # its float32 coordinates are near the centre
    assert not acc.origin.any()  # near the origin: coordinates (and bits) kept


@pytest.mark.parametrize("coherent", [False, True])
def test_tmax_limits_hits(scene, coherent):
    v, f, tris, acc = scene
    rng = np.random.default_rng(3)
    o = rng.uniform(-2, 2, (4000, 3))
    o, d, _ = packets(o, rng.normal(size=(4000, 3)), None, coherent)
    compare(acc, o, d, tris, tmax=0.7, coherent=coherent)  # unnormalised: t in units of |d|


def test_camera_rays_in_packets_match_brute_force(scene):
    """Pinhole rays through neighbouring pixels, as the renderer's camera traces them: eight
    neighbours share a packet's traversal; hits equal the oracle's, and the pairs' t exactly."""
    v, f, tris, acc = scene
    n = 96
    y, x = np.mgrid[0:n, 0:n]
    d = np.stack([(x + 0.5) / n - 0.5, 0.5 - (y + 0.5) / n, -np.ones_like(x, float)], -1)
    d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)
    o = np.tile([0.1, -0.2, 2.5], (len(d), 1))
    t, prim, bt, bp, ok = compare(acc, o, d, tris, coherent=True)
    assert (bp[ok] >= 0).mean() > 0.3 and (bp[ok] < 0).mean() > 0.1
    t_pairs, _ = acc.intersect(o, d)
    np.testing.assert_array_equal(t, t_pairs)


@pytest.mark.parametrize("coherent", [False, True])
def test_axis_parallel_rays_with_signed_zeros(scene, coherent):
    v, f, tris, acc = scene
    rng = np.random.default_rng(4)
    n = 6000
    o = rng.uniform(-1.7, 1.7, (n, 3))
    axis = rng.integers(0, 3, n)
    d = np.zeros((n, 3))
    d[np.arange(n), axis] = rng.choice([-1.0, 1.0], n)
    d[rng.random((n, 3)) < 0.5] *= -1.0  # flips some zeros to -0.0
    assert np.signbit(d[d == 0]).any() and (~np.signbit(d[d == 0])).any()
    if coherent:  # eight rays along one axis and sense a group, zeros of either sign
        order = np.lexsort((np.sign(d[np.arange(n), axis]), axis))
        o, d = o[order], d[order]
    compare(acc, o, d, tris, coherent=coherent)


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


@pytest.mark.parametrize("flat", [False, True])
@pytest.mark.parametrize("coherent", [False, True])
def test_empty_and_degenerate_meshes(device, coherent, flat):
    acc = Accel(np.zeros((0, 3)), np.zeros((0, 3), int), device, flat=flat)
    t, prim = acc.intersect([[0, 0, 0]] * 9, [[0, 0, 1]] * 9, coherent=coherent)
    assert np.isinf(t).all() and (prim == -1).all()
    assert not acc.occluded([[0, 0, 0]] * 9, [[0, 0, 1]] * 9, 10).any()
    # zero-area and needle triangles next to one real one: only the real one is ever hit
    v = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 0, 0], [2, 0, 0],
                  [-1, -1, 1], [1, -1, 1], [0, 1, 1]], float)
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    acc = Accel(v, f, device, flat=flat)
    o = [[0, 0, 0], [0.5, 0, -1]] * 4
    t, prim = acc.intersect(o, [[0, 0, 1]] * 8, coherent=coherent)
    assert prim.tolist() == [2, 2] * 4 and np.allclose(t, [1, 2] * 4)


def test_non_finite_vertex_is_named(device):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]])
    with pytest.raises(ValueError, match="vertex 2"):
        Accel(v, [[0, 1, 2]], device)


@pytest.mark.parametrize("coherent", [False, True])
@pytest.mark.parametrize("n", [1, 2, 3, 5, 9, 1001])
def test_odd_ray_counts_pair_up(scene, n, coherent):
    """The kernels take rays i and i + (n + 1) / 2 per work-item, intersect_coherent 8i ..
    8i + 7 (a short last group repeats its last ray): every count answers each ray exactly as
    in a larger batch (t and occlusion; the prim too, away from exact ties)."""
    v, f, tris, acc = scene
    rng = np.random.default_rng(7)
    o, d, _ = packets(rng.uniform(-2, 2, (2000, 3)), rng.normal(size=(2000, 3)), None, coherent)
    t_all, p_all = acc.intersect(o, d)
    occ_all = acc.occluded(o, d, 1.0)
    t, p = acc.intersect(o[:n], d[:n], coherent=coherent)
    bt = brute_force_intersect(o[:n], d[:n], tris)[0]
    clear = ~near_edge(o[:n], d[:n], tris, bt)
    np.testing.assert_array_equal(p[clear], p_all[:n][clear])
    np.testing.assert_array_equal(t, t_all[:n])
    np.testing.assert_array_equal(acc.occluded(o[:n], d[:n], 1.0), occ_all[:n])


@pytest.mark.parametrize("coherent", [False, True])
def test_rays_entering_every_child_fill_the_stack(device, coherent):
    """A stack of 32768 parallel cards: a ray through it enters every child of every node it
    visits, so the closest-hit stack (seven pushes a level, eight entries written at once)
    reaches its bound, a packet's too; hits still equal brute force, front and back."""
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
    t, prim = acc.intersect(o, d, coherent=coherent)
    bt, bp, _ = brute_force_intersect(o, d, v[f])
    np.testing.assert_array_equal(prim, bp)
    np.testing.assert_allclose(t, bt, rtol=1e-5)
    assert set(bp[:64]) == {0} and set(bp[64:]) == {k - 1}


def run_extend(device, acc, o, d, coherent):
    """The renderer's extend (or extend_coherent) over rays o, d queued in order: (n, 4) hits,
    t in scene units (the kernels work in the device units of Accel.unit, as the renderer's
    rays are)."""
    import pyopencl as cl
    n = len(o)
    o4, d4 = np.zeros((n, 4), np.float32), np.zeros((n, 4), np.float32)
    o4[:, :3], d4[:, :3] = np.asarray(o) * acc.unit, d
    hit = device.empty(16 * n)
    name = "extend_coherent" if coherent else "extend"
    from clcache.render.settings import Roulette
    k = device.kernel("render/wavefront.cl", name, {**acc.defines, **Roulette().defines()})
    device.run(k, acc.work_items(n, coherent), device.to_device(np.arange(n, dtype=np.int32)),
               np.int32(n),
               device.to_device(o4), device.to_device(d4), acc.nodes, acc.tris, hit)
    out = np.empty((n, 4), np.float32)
    cl.enqueue_copy(device.queue, out, hit)
    out[:, 0] /= acc.unit
    return out


@pytest.mark.parametrize("coherent", [False, True])
def test_extend_writes_the_hits_barycentrics(scene, device, coherent):
    """The renderer's extend kernels: slot, t and the barycentrics (b1, b2) of v1 and v2 that
    shading interpolates with: the point they give is the float64 oracle's hit point."""
    v, f, tris, acc = scene
    rng = np.random.default_rng(9)
    n = 8000
    o = rng.uniform(-2, 2, (n, 3))
    bary, target = rng.dirichlet([1, 1, 1], n), rng.integers(0, len(f), n)
    if coherent:  # each group of eight: one origin, aimed at points of one triangle
        o, target = np.repeat(o[::8], 8, axis=0), np.repeat(target[::8], 8)
    aim = np.einsum("rk,rkj->rj", bary, tris[target])
    d = (aim - o) / np.linalg.norm(aim - o, axis=1, keepdims=True)  # every ray hits something
    bt, bp, second = brute_force_intersect(o, d, tris)
    out = run_extend(device, acc, o, d, coherent)
    slot = out[:, 3].view(np.int32)
    prim = np.where(slot >= 0, np.append(acc.prim_order, -1)[slot], -1)
    ok = ~near_edge(o, d, tris, bt) & (~np.isfinite(bt) | (second > bt * (1 + 1e-4)))
    np.testing.assert_array_equal(prim[ok], bp[ok])
    hit_ok = ok & (bp >= 0)
    assert hit_ok.sum() > 6000
    np.testing.assert_allclose(out[hit_ok, 0], bt[hit_ok], rtol=1e-4, atol=1e-6)  # as compare
    t3 = tris[bp[hit_ok]].astype(np.float64)
    b1, b2 = out[hit_ok, 1:2].astype(np.float64), out[hit_ok, 2:3].astype(np.float64)
    at = t3[:, 0] + b1 * (t3[:, 1] - t3[:, 0]) + b2 * (t3[:, 2] - t3[:, 0])
    p = o[hit_ok] + bt[hit_ok, None] * d[hit_ok]
    # float32 rounding on small, grazed soup triangles moves the point by ~1e-5 of the mesh
    np.testing.assert_allclose(at, p, atol=1e-4)
    assert (b1 > 0.05).mean() > 0.5 and (b2 > 0.05).mean() > 0.5  # not all at vertex 0


@pytest.mark.parametrize("flat", [False, True])
@pytest.mark.parametrize("coherent", [False, True])
def test_exact_ties_take_the_lowest_slot(device, coherent, flat):
    """Four overlapping triangles in one plane, in one leaf, all hit at exactly t = 1 (their
    edge functions and determinants are exact in float32): the hit is the leaf's first slot,
    with that triangle's own barycentrics, as a loop over the slots would report it."""
    z = 1.0
    v = np.array([[0, 0, z], [4, 0, z], [0, 4, z], [-2, -2, z], [2, 2, z], [-2, 6, z],
                  [0, -4, z], [4, 4, z], [-4, 4, z], [1, 1, z], [1, -3, z], [-3, 1, z]], float)
    f = np.arange(12).reshape(4, 3)
    acc = Accel(v, f, device, flat=flat)
    n = 64
    rng = np.random.default_rng(10)
    xy = rng.integers(1, 8, (n, 2)) / 16.0  # dyadic points inside all four triangles
    o = np.column_stack([xy, np.zeros(n)])
    out = run_extend(device, acc, o, np.tile([0.0, 0.0, 1.0], (n, 1)), coherent)
    np.testing.assert_array_equal(out[:, 0], 1.0)
    slot = out[:, 3].view(np.int32)
    np.testing.assert_array_equal(slot, 0)
    t3 = v[f[acc.prim_order[0]]]
    at = t3[0] + out[:, 1:2] * (t3[1] - t3[0]) + out[:, 2:3] * (t3[2] - t3[0])
    np.testing.assert_allclose(at[:, :2], xy, atol=1e-6)


def test_flat_and_bvh_give_the_same_hits(device):
    """The same small mesh with and without its BVH: the same t, to the bit, and the same
    triangle for every ray (the flat lanes run the watertight test's own arithmetic), and
    the same occlusion, so a scene renders the same image either way (test_render)."""
    rng = np.random.default_rng(12)
    v, f = make_small_mesh(rng)
    flat, bvh = Accel(v, f, device, flat=True), Accel(v, f, device, flat=False)
    assert not Accel(*make_small_mesh(rng, FLAT_MAX + 1), device).flat  # the BVH's from here
    o = rng.uniform(-2, 2, (20000, 3))
    d = rng.normal(size=(20000, 3))
    d[:2000, rng.integers(0, 3)] = 0.0  # axis-parallel in one plane, the others' signs random
    tb, pb = bvh.intersect(o, d)
    assert np.isfinite(tb).mean() > 0.2
    # intersect_rays sorts a work-group's rays by dominant axis, so that most groups of eight
    # share one (the packets' triangle test); intersect_coherent keeps their order, so that
    # random rays mix axes in a group (each lane permuted on its own)
    for coherent in (False, True):
        tf, pf = flat.intersect(o, d, coherent=coherent)
        np.testing.assert_array_equal(tf, tb)
        np.testing.assert_array_equal(pf, pb)
    # any hits: sorted groups of eight as one packet through the BVH, mixed ones in pairs
    tmax = rng.uniform(0, 3, len(o))
    occ = flat.occluded(o, d, tmax)
    assert 0.2 < occ.mean() < 0.8
    np.testing.assert_array_equal(occ, bvh.occluded(o, d, tmax))
