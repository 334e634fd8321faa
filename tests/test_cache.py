"""The ambient light cache: counting sort, lookup and furnace oracles."""
import numpy as np
import pyopencl.array as cla
import pytest

from clcache import Pipeline, RenderSettings
from clcache.cache import grid
from clcache.cache import sort as sort_mod
from clcache.core.layouts import CACHE_FLOATS, CACHE_ROW_PAD
from clcache.cache.photon_cache import SLOT_BYTES
from clcache.cache.settings import CacheSettings
from clcache.cache.sort import (BLOCK_KEYS, LOCAL_BITS, PART_MAX, SCAN_CHUNK, count_sort,
                                exclusive_scan, partition_keys, partition_shift, sort_photons)
from clcache.scene import load_scene
from clcache.scene.builtin import furnace_box
from oracles import (cache_radiance_reference, cell_id_reference, count_sort_reference,
                     grid_bucket_reference, oct_decode_reference, truncated_kernel_mass)

EMPTY = 0xFFFFFFFF


def run_sort(device, keys, nb):
    perm, start, count = count_sort(device, cla.to_device(device.queue, keys), nb)
    return perm.get(), start.get(), count.get()


@pytest.mark.parametrize("n,nb,kind", [(0, 8, "random"), (1, 8, "random"),
                                       (100_000, 1 << 17, "random"),
                                       (1_000_000, 1 << 21, "random"),
                                       (200_000, 4096, "one bucket"), (50_000, 1, "random"),
                                       (100_000, 1000, "with empties")])
def test_count_sort_equals_stable_argsort(device, n, nb, kind):
    rng = np.random.default_rng(n + nb)
    keys = rng.integers(0, nb, max(n, 0), dtype=np.uint32)
    if kind == "one bucket":
        keys[:] = 17
    if kind == "with empties":
        keys[rng.random(n) < 0.3] = EMPTY
    if n == 0:
        keys = np.full(1, EMPTY, np.uint32)  # a grid with no photon stored
    perm, start, count = run_sort(device, keys, nb)
    rp, rs, rc = count_sort_reference(keys, nb)
    np.testing.assert_array_equal(perm, rp)
    np.testing.assert_array_equal(start, rs)
    np.testing.assert_array_equal(count, rc)


def test_count_sort_many_partitions_and_partial_last(device, monkeypatch):
    """PART_MAX partitions of 16 buckets (the most the pre-pass supports), and a bucket count
    that leaves the last partition partial."""
    monkeypatch.setattr(sort_mod, "LOCAL_BITS", 4)
    for nb in (PART_MAX * 16, PART_MAX * 16 - 5, 3 * 16 + 1):
        rng = np.random.default_rng(nb)
        keys = rng.integers(0, nb, 300_000, dtype=np.uint32)
        keys[::7] = nb - 1  # the last bucket, of the last partition
        perm, start, count = run_sort(device, keys, nb)
        rp, rs, rc = count_sort_reference(keys, nb)
        np.testing.assert_array_equal(perm, rp)
        np.testing.assert_array_equal(start, rs)
        np.testing.assert_array_equal(count, rc)


@pytest.mark.parametrize("n,nb,local_bits", [(0, 8, 15), (1, 8, 15), (200_000, 1000, 15),
                                             (300_000, 1 << 19, 15), (300_000, 16 * PART_MAX, 4),
                                             (100_000, 12345, 15)])
@pytest.mark.parametrize("numbered", [True, False])
def test_sort_photons_equals_buckets_and_stable_gather(device, monkeypatch, n, nb, local_bits,
                                                       numbered):
    """sort_photons assigns each stored slot its bucket (numpy twin of the hash) and moves the
    photons where a gather by the stable argsort puts them: the cache's flux rgb and rows (x
    y z, unit normal decoded from pos.w), padded for the lookup's four-wide loads with zeros
    where the lookup multiplies (the flux) and NaN positions, which no lookup counts, in a
    buffer full of NaN bits (flux) or of 7.0 (rows) before; an infinite
    flux is stored as FLT_MAX (a lookup multiplies uncounted photons' flux by 0). Numbered:
    cell ids (the bucket keys) in a box of cells smaller than the photons' spread, so ids
    wrap; else packed keys."""
    monkeypatch.setattr(sort_mod, "LOCAL_BITS", local_bits)
    rng = np.random.default_rng(n + nb)
    slots = max(n, 1)
    pos = rng.uniform(-6, 6, (slots, 4)).astype(np.float32)
    flux = rng.random((slots, 4), np.float32)
    flux[::7, 1] = np.inf
    marks = np.where(rng.random(slots) < 0.4, EMPTY, 0).astype(np.uint32)
    if n == 0:
        marks[:] = EMPTY
    inv_w = 3.7
    box = grid.grid_box([[-3, -4, -2], [2, 3, 4]], inv_w) if numbered else None
    keys = np.where(marks == EMPTY, marks, grid_bucket_reference(pos, inv_w, nb, box))
    rp, rs, rc = count_sort_reference(keys, nb)
    q = device.queue
    dk = cla.to_device(q, marks)
    m = len(rp)
    stride = m + CACHE_ROW_PAD
    fill = np.full(CACHE_FLOATS * stride, 7.0, np.float32)
    fill[:4 * stride] = np.nan
    out = cla.to_device(q, fill)
    start, count = sort_photons(device, dk, device.to_device(pos), device.to_device(flux), inv_w,
                                nb, out.data, stride, box)
    np.testing.assert_array_equal(dk.get(), keys)
    np.testing.assert_array_equal(start.get(), rs)
    np.testing.assert_array_equal(count.get(), rc)
    fl, rows = grid.unpack(out.get(), stride)
    np.testing.assert_array_equal(rows[0:3, :m].T, pos[rp, :3])
    np.testing.assert_allclose(rows[3:6, :m].T, oct_decode_reference(pos[rp, 3].view(np.uint32)),
                               atol=1e-6)  # a few float32 ulps
    if numbered:
        ids = rows[6, :m].view(np.uint32)
        np.testing.assert_array_equal(ids, cell_id_reference(pos[rp], inv_w, box))
    np.testing.assert_array_equal(fl[:m, :3], np.minimum(flux[rp, :3], np.finfo(np.float32).max))
    assert not fl[:m, 3].any() and not fl[m:].any()  # w and the padding: zero
    assert np.isnan(rows[0:3, m:]).all() and (rows[3:, m:] == 7.0).all()  # others left alone


def test_grid_box_numbers_the_scene_cells_or_declines():
    """The box spans the bounds' cells plus the margin, as int4 lo and uint4 dims (w = x * y);
    no box where positions get coarser than w/32 or the cells pass 32-bit ids."""
    lo, dims = grid.grid_box([[-1, 0, -1], [1, 2, 1]], 8.0)
    m = grid.CELL_MARGIN
    np.testing.assert_array_equal(lo, [-8 - m, -m, -8 - m, 0])
    np.testing.assert_array_equal(dims, [16 + 2 * m + 1] * 3 + [(16 + 2 * m + 1) ** 2])
    thin = [[0, 0, 0], [1, 1e-6, 1e-6]]  # few cells, far reach
    assert grid.grid_box(thin, 2.0 ** 22) is None    # float cells coarser than 1/2
    assert grid.grid_box(thin, 2.0 ** 21) is not None
    assert grid.grid_box([[0, 0, 0], [1, 1, 1]], 2.0 ** 11) is None    # cells >= 2^32
    assert grid.grid_box([[0, 0, 0], [1, 1, 1]], 1500.0) is not None
    assert grid.grid_box([[1e5, 0, 0], [1e5 + 1, 1, 1]], 64.0) is None  # far off
    assert grid.grid_box([[1e5, 0, 0], [1e5 + 1, 1, 1]], 32.0) is not None


def test_partition_shift_bounds():
    for nb in (1, 2, 15, 16, 17, 1000, 1 << 21, (1 << 21) + 1, 1 << 25, (1 << 25) + 1, 1 << 30):
        s = partition_shift(nb)
        parts = ((nb - 1) >> s) + 1
        assert parts <= PART_MAX and (parts >= 16 or nb < 32 or s == 0)
        assert s <= LOCAL_BITS or parts > PART_MAX // 2


def partition_reference(keys, shift):
    """(pairs, partition starts) of the MSD pre-pass, from a numpy stable argsort."""
    idx = np.nonzero(keys != EMPTY)[0]
    part = keys[idx] >> shift
    idx = idx[np.argsort(part, kind="stable")]
    return np.stack([keys[idx], idx], 1).astype(np.uint32), idx


@pytest.mark.parametrize("n", [0, 1, BLOCK_KEYS - 1, BLOCK_KEYS, BLOCK_KEYS + 1,
                               5 * BLOCK_KEYS + 3, 100 * BLOCK_KEYS + 1])
@pytest.mark.parametrize("kind", ["random", "one partition", "boundaries", "with empties"])
def test_partition_pass_equals_stable_reference(device, n, kind):
    nb = 1 << 12
    shift = partition_shift(nb)
    parts, w = nb >> shift, 1 << shift
    assert parts == 16
    rng = np.random.default_rng(n)
    keys = rng.integers(0, nb, n, dtype=np.uint32)
    if kind == "one partition":
        keys = (keys & (w - 1)) | (7 << shift)
    if kind == "boundaries":  # first and last bucket of partitions 0, 1, parts - 1
        keys = rng.choice(np.array([0, w - 1, w, 2 * w - 1, nb - w, nb - 1], np.uint32), n)
    if kind == "with empties":
        keys[rng.random(n) < 0.5] = EMPTY
    if n == 0:
        keys = np.full(1, EMPTY, np.uint32)
    pairs, offsets, blocks = partition_keys(device, cla.to_device(device.queue, keys), nb)
    ref, _ = partition_reference(keys, shift)
    m = len(ref)
    np.testing.assert_array_equal(pairs.get()[:m], ref)
    starts = offsets.get()[::blocks][:parts + 1]
    counts = np.bincount(ref[:, 0] >> shift, minlength=parts) if m else np.zeros(parts, int)
    np.testing.assert_array_equal(starts, np.concatenate([[0], np.cumsum(counts)]))


@pytest.mark.parametrize("n", [1, 2, SCAN_CHUNK - 1, SCAN_CHUNK, SCAN_CHUNK + 1,
                               3 * SCAN_CHUNK + 17, 1 << 22])
@pytest.mark.parametrize("values", ["small", "zeros", "large"])
def test_exclusive_scan_equals_cumsum(device, n, values):
    rng = np.random.default_rng(n)
    c = {"small": lambda: rng.integers(0, 4, n), "zeros": lambda: np.zeros(n),
         "large": lambda: rng.integers(0, 1 << 31, n)}[values]().astype(np.uint32)
    got = exclusive_scan(device, cla.to_device(device.queue, c)).get()
    np.testing.assert_array_equal(got, np.cumsum(c, dtype=np.uint32) - c)  # wraps like uint32


@pytest.fixture(scope="module")
def cornell(device):
    return Pipeline(load_scene(None), device)


def surface_points(scene, n, rng):
    """Random points on the scene's non-emissive faces, with unit normals towards +side."""
    v = scene.vertices[scene.faces]
    keep = np.nonzero(scene.face_emitter < 0)[0]
    f = rng.choice(keep, n)
    b = rng.dirichlet([1, 1, 1], n)
    x = np.einsum("rk,rkj->rj", b, v[f])
    nrm = np.cross(v[f, 1] - v[f, 0], v[f, 2] - v[f, 0])
    return x, nrm / np.linalg.norm(nrm, axis=1, keepdims=True), f


@pytest.mark.parametrize("gather", ["voxel", "neighbours"])
@pytest.mark.parametrize("buckets", [None, 1, 1000])
def test_lookup_equals_numpy_reimplementation(cornell, gather, buckets):
    """Random surface points; with one bucket every cell collides, so the stored cell ids
    (this voxel numbers the scene's cells) alone keep other cells' photons out; 1000 buckets
    take the modulo, not the power-of-two mask. Points off the scene's box of cells (ids
    wrapped) gather nothing."""
    c = cornell.build_cache(CacheSettings(photons=20000, gather=gather, voxel=0.25,
                                          buckets=buckets), seed=3)
    assert c.box is not None and c.defines()["CACHE_CELL_IDS"]
    assert c.defines()["CACHE_BUCKETS_POW2"] == (buckets != 1000)
    pos, nrm, flux = c.photons()
    rng = np.random.default_rng(4)
    x, n, _ = surface_points(cornell.scene, 300, rng)
    # the photons' normals face the side light came from: query from both sides
    n = np.where(rng.random((300, 1)) < 0.5, n, -n)
    rho = rng.uniform(0.2, 0.9, (300, 3))
    got = c.lookup(x, n, rho)
    ref = cache_radiance_reference(x.astype(np.float32), n, rho, pos, nrm, flux, c.voxel, c.h,
                                   0.1 * c.voxel, gather)
    assert (ref > 0).any(axis=1).mean() > 0.3
    np.testing.assert_allclose(got, ref, rtol=2e-4, atol=1e-6 * ref.max())
    off = np.array([[3.0, 5.0, -4.0], [-1.9, 1.0, 0.3], [0.0, 2.7, 0.0], [0.0, -1e9, 0.0]])
    assert not c.lookup(off, np.tile([0.0, 1.0, 0.0], (4, 1)), 0.5).any()


def check_lookup_at_photons(c, gather, seed):
    """The lookup at 200 stored photons' own positions and normals equals the numpy twin,
    and nearly every one gathers something (at least the photon itself)."""
    pos, nrm, flux = c.photons()
    pick = np.random.default_rng(seed).choice(len(pos), 200, replace=False)
    x, n = pos[pick], nrm[pick]
    rho = np.full((200, 3), 0.5)
    got = c.lookup(x, n, rho)
    ref = cache_radiance_reference(x, n, rho, pos, nrm, flux, c.voxel, c.h, 0.1 * c.voxel,
                                   gather)
    assert (ref > 0).all(axis=1).mean() > 0.9
    np.testing.assert_allclose(got, ref, rtol=2e-4, atol=1e-6 * ref.max())


@pytest.mark.parametrize("gather", ["voxel", "neighbours"])
def test_lookup_with_cells_finer_than_float_positions(cornell, gather):
    """Voxels of 1e-8 on a scene of size 2: cell coordinates reach 2e8, beyond float's 2^24
    integers, so a position's cell is a multiple of up to 16 and most neighbour cells name
    no float. The lookup's float cell test must still pick exactly the reference's photons
    (a rounded neighbour would count a cell twice); one bucket, so every cell collides."""
    c = cornell.build_cache(CacheSettings(photons=5000, gather=gather, voxel=1e-8, buckets=1),
                            seed=5)
    assert c.box is None  # 2e8 cells from the origin: too many to number
    check_lookup_at_photons(c, gather, seed=6)


@pytest.mark.parametrize("gather", ["voxel", "neighbours"])
def test_lookup_where_cells_saturate(cornell, gather):
    """Voxels of 1e-19 on the Cornell box: cell coordinates pass floor_sat's 9.2e18 limit, so
    the lookup's cell test must clamp as grid_cell does (CACHE_CELLS_SATURATE), or the photons
    of saturated cells are lost; the default voxel compiles the test without the clamp."""
    assert not cornell.build_cache(CacheSettings(photons=100)).cells_saturate
    c = cornell.build_cache(CacheSettings(photons=5000, gather=gather, voxel=1e-19), seed=7)
    assert c.cells_saturate
    pos = c.photons()[0]
    assert (np.abs(pos) * np.float32(1e19) > 9.2e18).any(axis=1).mean() > 0.2
    check_lookup_at_photons(c, gather, seed=8)


def test_stats_and_memory_bound(cornell):
    c = cornell.build_cache(CacheSettings(photons=5000, photon_depth=4))
    st = c.stats()
    assert st["photons_traced"] == 5000 and 0 < st["photons_stored"] <= 5000 * 4
    assert st["cache_buckets"] >= 2 * st["photons_stored"]
    assert st["cache_buckets"] & (st["cache_buckets"] - 1) == 0
    assert st["cache_bytes"] <= 48 * st["photons_stored"] + 8 * st["cache_buckets"]
    assert set(c.timings) == {"photon_trace", "photon_sort"}


def test_photon_slots_beyond_the_device_are_refused_before_tracing(cornell, limit_device):
    """A slot buffer past the largest allocation, or slot indices past int32 (a device with
    more memory than int32 slots can index), is a ValueError naming photons and photon_depth
    with the largest count that fits, raised before any buffer is made; that count works."""
    limit_device(16 * 1000, 1 << 40)
    for photons, depth, fits in ((400, 3, 333), (2000, 1, 1000)):
        with pytest.raises(ValueError, match=rf"photons x photon_depth = {photons} x {depth}"
                                             rf".*use photons <= {fits} at photon_depth {depth}"):
            cornell.build_cache(CacheSettings(photons=photons, photon_depth=depth))
    limit_device(1 << 45, 1 << 46)  # int32 slot indices bind first
    with pytest.raises(ValueError, match=r"at most 2147483647.*use photons <= 33554431 at "
                                         r"photon_depth 64"):
        cornell.build_cache(CacheSettings(photons=1 << 27, photon_depth=64))
    limit_device(1 << 33, SLOT_BYTES * 999 + (1 << 20))
    c = cornell.build_cache(CacheSettings(photons=333, photon_depth=3))
    assert c.photons_stored > 0


def test_a_sort_beyond_the_device_is_refused(cornell, limit_device):
    """Traced photons whose sort (staging, cache rows, buckets) would pass the device's
    global memory, or whose rows or buckets pass its largest allocation: a ValueError saying
    what to lower, not an OpenCL error."""
    limit_device(1 << 33, SLOT_BYTES * 3000 + 1000)
    with pytest.raises(ValueError, match=r"stored photons of photons x photon_depth = 1000 x 3"
                                         r".*use fewer photons or a smaller photon_depth"):
        cornell.build_cache(CacheSettings(photons=1000))
    # the cache rows (44 bytes a stored photon) beyond the largest allocation; the 2700
    # slots (16 bytes each) still fit it
    limit_device(4 * CACHE_FLOATS * 1000, 1 << 40)
    with pytest.raises(ValueError, match=r"stored photons of photons x photon_depth = 900 x 3"
                                         r".*largest allocation 44000 bytes.*use fewer photons "
                                         r"or a smaller photon_depth$"):
        cornell.build_cache(CacheSettings(photons=900, buckets=16))
    limit_device(8 * 4096 - 1, 1 << 40)
    with pytest.raises(ValueError, match=r"hash_buckets 4096 needs 32768 bytes.*at most 4095"):
        cornell.build_cache(CacheSettings(photons=10, buckets=4096))


@pytest.mark.parametrize("voxel", [1e-25, 1e-38])
def test_voxels_below_float32_normalisation_add_nothing(cornell, voxel):
    """Voxels so small that 3/(pi^2 N h^2) and 1/w pass float32 (~1e-21 of the scene for
    1000 photons): no photon lies within h of a query, so the cache adds exactly what an
    empty one adds; the constant was inf, and 0 x inf made every pixel NaN."""
    s = RenderSettings(spp=2, max_depth=5, resolution=(16, 16), seed=4)
    empty = cornell.render(s, cache=cornell.build_cache(CacheSettings(cutoff=1, photons=0)))
    tiny = cornell.render(s, cache=cornell.build_cache(CacheSettings(cutoff=1, voxel=voxel)))
    np.testing.assert_array_equal(tiny.image(), empty.image())
    assert np.isfinite(tiny.image()).all()


def test_lookup_needs_a_normal_per_point(cornell):
    c = cornell.build_cache(CacheSettings(photons=100))
    with pytest.raises(ValueError, match=r"lookup: 3 points but 2 normals"):
        c.lookup(np.zeros((3, 3)), np.tile([0.0, 1.0, 0.0], (2, 1)), 0.5)
    with pytest.raises(ValueError):  # reflectance that does not broadcast to the points
        c.lookup(np.zeros((3, 3)), np.tile([0.0, 1.0, 0.0], (3, 1)), np.ones((2, 3)))
    assert c.lookup(np.zeros((0, 3)), np.zeros((0, 3)), 0.5).shape == (0, 3)


def test_a_cache_renders_only_with_its_own_renderer(cornell, device):
    """Another renderer's cache (its photons in another scene) is refused, not read."""
    other = Pipeline(furnace_box(), device)
    c = other.build_cache(CacheSettings(cutoff=1, photons=100))
    with pytest.raises(ValueError, match=r"another scene on the device, not this renderer's \('cornell'\)"):
        cornell.render(RenderSettings(spp=1, max_depth=3, resolution=(8, 8)), cache=c)
    with pytest.raises(ValueError, match=r"another scene on the device"):
        cornell.render(RenderSettings(spp=1, max_depth=3, resolution=(8, 8)),
                       cache=c.at_cutoff(0))
    other.render(RenderSettings(spp=1, max_depth=3, resolution=(8, 8)), cache=c)


def test_zero_photons_or_no_light_adds_nothing(device, tmp_path):
    scene = load_scene(None)
    r = Pipeline(scene, device)
    s = RenderSettings(spp=2, max_depth=5, resolution=(24, 24), seed=1)
    c = r.build_cache(CacheSettings(photons=0, cutoff=1))
    assert c.photons_stored == 0
    import trimesh
    c.export_ply(tmp_path / "none.ply")  # a valid cloud of no points
    with open(tmp_path / "none.ply", "rb") as fh:
        ply = trimesh.exchange.ply.load_ply(fh)["metadata"]["_ply_raw"]["vertex"]
    assert ply["length"] == 0 and list(ply["properties"])[:3] == ["x", "y", "z"]
    img = r.render(s, cache=c).image()
    pt1 = r.render(RenderSettings(spp=2, max_depth=1, resolution=(24, 24), seed=1)).image()
    assert np.isfinite(img).all()
    np.testing.assert_allclose(img, pt1, rtol=1e-5, atol=1e-6)  # cache at c=1 adds zero
    scene.emitters[0] = type(scene.emitters[0])((0.0, 0.0, 0.0))  # a light emitting nothing
    r0 = Pipeline(scene, device)
    c0 = r0.build_cache(CacheSettings(photons=1000, cutoff=1))
    img0 = r0.render(s, cache=c0).image()
    assert c0.photons_stored == 0 and np.isfinite(img0).all() and img0.max() == 0


@pytest.mark.parametrize("photons", [0, 300])
def test_lookup_reads_nothing_past_the_padding(cornell, photons):
    """A lookup loads four photons from its bucket's start, which is m (the photons stored)
    for empty buckets after the last photon: with every byte the sort leaves alone set to
    NaN (a pooled buffer holds any bits), no lookup may turn them into NaN."""
    import pyopencl as cl
    c = cornell.build_cache(CacheSettings(photons=photons, cutoff=1), seed=2)
    q = cornell.device.queue
    rows = np.empty(CACHE_FLOATS * c.stride, np.float32)
    cl.enqueue_copy(q, rows, c.rows)
    rows.reshape(-1)[4 * c.stride:].reshape(-1, c.stride)[:, c.photons_stored:] = np.nan
    cl.enqueue_copy(q, c.rows, rows)
    x, n, _ = surface_points(cornell.scene, 2000, np.random.default_rng(9))
    got = c.lookup(x, n, 0.5)
    assert np.isfinite(got).all()
    assert (got.max(axis=1) > 0).any() == (photons > 0)


def test_photon_behind_thin_wall_is_not_gathered(cornell):
    """Photons lit from one side of a wall never count for a query on the other side."""
    c = cornell.build_cache(CacheSettings(photons=20000, voxel=0.3), seed=1)
    # the red wall (x = -1) is lit from inside (+x side); query it from outside (-x side)
    x = np.array([[-1.0, 1.0, 0.0], [-1.0, 0.7, 0.3]])
    inside = c.lookup(x, [[1, 0, 0]] * 2, [1, 1, 1])
    outside = c.lookup(x, [[-1, 0, 0]] * 2, [1, 1, 1])
    assert (inside > 0).all() and (outside == 0).all()


def test_cutoff_at_or_beyond_max_depth_equals_no_cache(cornell):
    s = RenderSettings(spp=2, max_depth=3, resolution=(20, 20), seed=2)
    c = cornell.build_cache(CacheSettings(photons=2000, cutoff=3))
    np.testing.assert_array_equal(cornell.render(s, cache=c).image(), cornell.render(s).image())


def furnace_cache_mean(device, photons, voxel, gather, seed=0, mode="full"):
    le, rho = 1.0, 0.5
    r = Pipeline(furnace_box(le=le, rho=rho, size=1.0), device)
    c = r.build_cache(CacheSettings(cutoff=1, photons=photons, photon_depth=40, voxel=voxel,
                                    gather=gather, mode=mode), seed=seed)
    img = r.render(RenderSettings(spp=4, max_depth=50, resolution=(32, 32), seed=seed),
                   cache=c).image()
    return img.mean(), le / (1 - rho), le * (1 + rho)  # mean, infinite bounce, up to x1


def test_furnace_cache_converges_with_neighbours_gather(device):
    """Consistent estimator: error shrinks as N grows and w shrinks; matches within 3%."""
    errs = []
    for photons, voxel in [(2000, 0.6), (20000, 0.3), (200000, 0.15)]:
        m, exact, _ = furnace_cache_mean(device, photons, voxel * 0.97, "neighbours")
        errs.append(abs(m - exact) / exact)
    assert errs[2] < errs[0] and errs[2] < 0.03, errs


def test_furnace_seed_voxel_gather_bias_is_the_truncated_kernel(device):
    """The seed's voxel-only gather loses the kernel mass outside the voxel: on a plane the
    cached reflected radiance is the truncated-kernel fraction (~0.34) of the truth."""
    m, exact, direct = furnace_cache_mean(device, 200000, 0.3 * 0.97, "voxel")
    frac = (m - direct) / (exact - direct)  # cached part over its analytic value
    assert frac == pytest.approx(truncated_kernel_mass(), abs=0.03)


def test_indirect_mode_matches_full_mode_in_the_furnace(device):
    full, exact, _ = furnace_cache_mean(device, 100000, 0.3 * 0.97, "neighbours")
    ind, _, _ = furnace_cache_mean(device, 100000, 0.3 * 0.97, "neighbours", mode="indirect")
    assert ind == pytest.approx(exact, rel=0.04) and full == pytest.approx(exact, rel=0.04)


CONTACT = """LookAt 1 0.5 0.6  0 0.5 0  0 0 1
Camera "perspective" "float fov" [ 40 ]
WorldBegin
Material "diffuse" "rgb reflectance" [ 0.8 0.8 0.8 ]
Shape "trianglemesh" "point P" [ -5 -5 0  5 -5 0  5 5 0  -5 5 0 ] "integer indices" [ 0 1 2 0 2 3 ]
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
AreaLightSource "diffuse" "rgb L" [ 1 1 1 ] "bool twosided" true
Shape "trianglemesh" "point P" [ 0 0 0  0 1 0  0 1 1  0 0 1 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
"""


def test_indirect_mode_shares_direct_light_by_mis_at_the_cache(device, tmp_path):
    """A light standing on a diffuse floor (rho 0.8, L 1): at the cache vertex of the indirect
    mode, NEE carrying all the weight gave single samples of 41 beside the contact line (its
    1/d^2); shared by MIS with an emission-only BSDF ray, a sample is at most about
    1.5 rho L, and the image mean stays the path tracer's (no light counted twice)."""
    (tmp_path / "contact.pbrt").write_text(CONTACT)
    p = Pipeline(load_scene(str(tmp_path / "contact.pbrt")), device)
    c = p.build_cache(CacheSettings(cutoff=0, photons=20000, gather="neighbours",
                                    mode="indirect"), seed=3)
    imgs = np.stack([p.render(RenderSettings(1, 4, (48, 48), s), cache=c).image()
                     for s in range(16)])
    pt = p.render(RenderSettings(256, 4, (48, 48), 99)).image()
    assert imgs.max() <= 1.5 * 0.8 * 1.0 + 1e-3, imgs.max()
    assert imgs.mean() == pytest.approx(pt.mean(), rel=0.01)
