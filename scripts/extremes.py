"""Numerical stability at the extremes: each case gives a correct finite image or a clear
error, never NaN, Inf, a hang or silent garbage. Prints a table (case, outcome, figure).

    python scripts/extremes.py [--all]      # --all adds the slow cases (1e7 photons, ...)

The cases are plain functions, also run by tests/test_extremes.py (the quick ones), so the
table and the test suite check the same things. Each returns a short figure string and raises
AssertionError when its oracle fails.
"""
from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import numpy as np

from clcache import Accel, Pipeline, RenderSettings
from clcache.cache.settings import CacheSettings
from clcache.scene import load_scene
from clcache.scene.builtin import furnace_box
from clcache.scene.model import Emitter

SMALL = RenderSettings(spp=8, max_depth=5, resolution=(32, 32), seed=1)


def _finite(img) -> np.ndarray:
    assert np.isfinite(img).all(), "non-finite pixels"
    return img


def _se(a, b):
    """Standard error of mean(a) - mean(b) from per-pixel spread (pixels independent)."""
    return np.sqrt(a.mean(-1).var() / a[..., 0].size + b.mean(-1).var() / b[..., 0].size)


# --- oracles that need no reference image -------------------------------------------------
def scale_invariance(cache: bool):
    base = load_scene(None)
    means = {}
    imgs = {}
    for s in (1e-30, 1e-12, 1e-4, 1.0, 1e6, 1e12, 1e30):
        r = Pipeline(base.transformed(s), debug_nan=True)
        c = r.build_cache(CacheSettings(cutoff=2, photons=4000), seed=1) if cache else None
        imgs[s] = _finite(r.render(SMALL, cache=c).image())
        assert r.nan_report is None, r.nan_report
        means[s] = imgs[s].mean()
    worst = 0.0
    for s, img in imgs.items():
        d = abs(means[s] - means[1.0])
        assert d <= 4 * _se(img, imgs[1.0]) + 1e-6, (s, means[s], means[1.0])
        worst = max(worst, d / means[1.0])
    return f"means equal across 1e-30..1e30 (worst rel diff {worst:.1e})"


def power_of_two_scales():
    """Scaled by powers of two across float32's range, the Cornell box renders to the same
    bits with and without the cache, and its photons (positions, and flux, an area times
    radiance) scale exactly: the device works in Accel.unit's units, so only that unit
    changes (before it, the image was black from about 2^+-33 on)."""
    base = load_scene(None)
    ref = None
    for k in (-120, -60, -20, 0, 20, 60, 120):
        s = 2.0 ** k
        r = Pipeline(base.transformed(s))
        c = r.build_cache(CacheSettings(cutoff=2, photons=2000, voxel=0.125 * s), seed=1)
        pos, _, flux = c.photons()
        got = (_finite(r.render(SMALL).image()), _finite(r.render(SMALL, cache=c).image()),
               pos / s, flux / (s * s))
        ref = ref or got
        for a, b in zip(got, ref):
            np.testing.assert_array_equal(a, b)
    return "images and photons bit-identical for scales 2^-120 .. 2^120 (with and without cache)"


def far_from_origin():
    """The Cornell box (about 4 across) 1e7 from the origin, where float32 steps are 1: the
    device works about its centre (Accel.origin), so the image and the cache's photons are
    those at the origin, moved (means within noise; the photons' positions within float32
    steps of the box)."""
    from dataclasses import replace
    base = load_scene(None)
    off = np.array([1e7, -3e6, 5e6])
    cam = base.camera.to_world.copy()
    cam[:3, 3] += off
    far = replace(base, vertices=base.vertices + off,
                  camera=type(base.camera)(cam, base.camera.fov), warnings=[])
    out = {}
    for name, sc in (("origin", base), ("far", far)):
        r = Pipeline(sc, debug_nan=True)
        c = r.build_cache(CacheSettings(cutoff=2, photons=4000), seed=1)
        out[name] = (_finite(r.render(SMALL).image()), _finite(r.render(SMALL, cache=c).image()),
                     c.photons()[0])
        assert r.nan_report is None, r.nan_report
    worst = 0.0
    for k in (0, 1):
        a, b = out["far"][k], out["origin"][k]
        d = abs(a.mean() - b.mean())
        assert d <= 4 * _se(a, b) + 1e-6, (k, a.mean(), b.mean())
        worst = max(worst, d / b.mean())
    # the photons: as many, inside the box, with the same centroid (float rounding lets a
    # few paths part ways, so they are not compared one by one)
    moved, home = out["far"][2] - off, out["origin"][2]
    lo, hi = base.bounds()
    assert abs(len(moved) - len(home)) <= 0.02 * len(home), (len(moved), len(home))
    assert (moved >= lo - 1e-3).all() and (moved <= hi + 1e-3).all()
    np.testing.assert_allclose(moved.mean(0), home.mean(0), atol=0.02 * base.extent())
    return (f"offset 1e7: image means as at the origin (worst rel diff {worst:.1e}); "
            f"{len(moved)} vs {len(home)} photons, in the moved box")


def linearity():
    base = None
    for k in (1e-20, 1e-6, 1.0, 1e6, 1e20):
        sc = load_scene(None)
        sc.emitters = [Emitter(tuple(k * np.array(e.radiance)), e.twosided) for e in sc.emitters]
        r = Pipeline(sc)
        c = r.build_cache(CacheSettings(cutoff=2, photons=2000), seed=1)
        img = np.concatenate([_finite(r.render(SMALL).image()),
                              _finite(r.render(SMALL, cache=c).image())])
        if base is None:
            base = img / k
        np.testing.assert_allclose(img / k, base, rtol=2e-5, atol=1e-7 * base.max())
    return "image(k)/k identical for k = 1e-20 .. 1e20 (with and without cache)"


def overflow_edge():
    """Emission near float32's limit: results are finite up to where the image itself would
    overflow float32 (L ~ 1e37 here); beyond, pixels may be Inf but never NaN."""
    out = []
    for k in (1e30, 1e34, 1e36):
        sc = load_scene(None)
        sc.emitters = [Emitter(tuple(k * np.array(e.radiance)), e.twosided) for e in sc.emitters]
        r = Pipeline(sc, debug_nan=True)
        img = r.render(SMALL).image()
        assert not np.isnan(img).any() and r.nan_report is None, r.nan_report
        assert np.isfinite(img).all(), f"Inf at emission x {k:g} although the image fits"
        out.append(f"{k:g}: max {img.max():.2g}")
    # the largest emission a scene may give (float32's max): a wave's sum of a light pixel
    # passes float32, and Inf is then the right answer; NaN never is
    sc = load_scene(None)
    top = float(np.finfo(np.float32).max) / max(max(e.radiance) for e in sc.emitters)
    sc.emitters = [Emitter(tuple(top * np.array(e.radiance)), e.twosided) for e in sc.emitters]
    r = Pipeline(sc, debug_nan=True)
    img = r.render(SMALL).image()
    assert not np.isnan(img).any() and r.nan_report is None, (np.isnan(img).sum(), r.nan_report)
    return "finite: " + ", ".join(out) + f"; at FLT_MAX no NaN ({int(np.isinf(img).sum())} Inf)"


def furnace_white_deep():
    r = Pipeline(furnace_box(le=1.0, rho=1.0))
    t = time.perf_counter()
    img = _finite(r.render(RenderSettings(spp=2, max_depth=10000, resolution=(8, 8))).image())
    expect = 10001.0
    assert abs(img.mean() - expect) <= 1e-3 * expect, img.mean()
    return f"albedo 1, depth 10000: mean {img.mean():.1f} (analytic {expect:.0f}), " \
           f"{time.perf_counter() - t:.1f} s"


def furnace_black():
    img = Pipeline(furnace_box(le=2.5, rho=0.0)).render(SMALL).image()
    assert np.all(img == 2.5)
    return "albedo 0: every pixel exactly Le"


def watertight():
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)       # 20480 closed triangles
    acc = Accel(m.vertices, m.faces)
    rng = np.random.default_rng(0)
    origins = np.concatenate([np.zeros((1, 3)), rng.uniform(-0.5, 0.5, (7, 3))])
    edges = m.edges_unique
    targets = np.concatenate([m.vertices, m.vertices[edges].mean(axis=1)])
    miss = 0
    for o in origins:
        t, prim = acc.intersect(np.broadcast_to(o, targets.shape), targets - o)
        miss += int((prim < 0).sum())
    assert miss == 0, f"{miss} rays through vertices/edges escaped"
    return f"{len(origins) * len(targets):,} rays at shared vertices and edges: all hit"


# --- parameter ends -------------------------------------------------------------------------
def voxel_extremes():
    """Bias (image mean against a deep path-traced reference) and variance (half the mean
    squared difference of two seeds) of the cache at both ends of the voxel width."""
    r = Pipeline(load_scene(None), debug_nan=True)
    ext = r.scene.extent()
    s = RenderSettings(spp=8, max_depth=6, resolution=(32, 32), seed=1)
    ref = r.render(RenderSettings(spp=256, max_depth=30, resolution=(32, 32), seed=9)).image()
    out = []
    for w in (1e-6 * ext, 0.05 * ext, ext, 10 * ext):
        imgs = []
        for seed in (1, 2):
            c = r.build_cache(CacheSettings(cutoff=1, photons=3000, voxel=w), seed=seed)
            imgs.append(_finite(r.render(RenderSettings(s.spp, s.max_depth, s.resolution, seed),
                                         cache=c).image()))
        bias = (imgs[0].mean() - ref.mean()) / ref.mean()
        var = ((imgs[0] - imgs[1]) ** 2).mean() / 2
        out.append(f"w={w / ext:.0e}x: bias {bias:+.1%}, var {var:.1e}")
    assert r.nan_report is None, r.nan_report
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        try:
            r.build_cache(CacheSettings(voxel=bad))
        except ValueError as e:
            assert "voxel" in str(e)
        else:
            raise AssertionError(f"voxel {bad} accepted")
    return "; ".join(out) + "; w <= 0/NaN/Inf refused"


def photon_counts(big: bool = False):
    r = Pipeline(load_scene(None))
    out = []
    for n in ((0, 1, 10_000_000) if big else (0, 1, 100)):
        c = r.build_cache(CacheSettings(cutoff=1, photons=n))
        _finite(r.render(SMALL, cache=c).image())
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        out.append(f"{n}: {c.photons_stored} stored, {c.nbytes / 2**20:.1f} MiB cache, peak RSS "
                   f"{rss:.0f} MiB")
        del c
    return "; ".join(out)


def hash_buckets(big: bool = False):
    r = Pipeline(load_scene(None))
    imgs = []
    for t in ((1, 1 << 28) if big else (1, 1 << 16)):
        imgs.append(_finite(r.render(SMALL, cache=r.build_cache(
            CacheSettings(cutoff=1, photons=2000, buckets=t), seed=3)).image()))
    np.testing.assert_allclose(imgs[0], imgs[1], rtol=1e-5, atol=1e-6)  # buckets never mix
    from unittest import mock
    from clcache.core.device import Device
    try:  # a device whose largest allocation is 1 MiB
        with mock.patch.object(Device, "max_alloc", new_callable=mock.PropertyMock,
                               return_value=1 << 20):
            r.build_cache(CacheSettings(photons=10, buckets=1 << 20))
    except ValueError as e:
        assert "hash_buckets" in str(e) and str(1 << 20) in str(e) and "largest" in str(e)
    else:
        raise AssertionError("bucket array beyond the device limit accepted")
    return "T=1 and T=2^16/2^28 give the same image; beyond device memory refused"


def cutoffs():
    r = Pipeline(load_scene(None))
    s = RenderSettings(spp=4, max_depth=4, resolution=(24, 24), seed=2)
    pt = r.render(s).image()
    for c in (0, 1):
        _finite(r.render(s, cache=r.build_cache(CacheSettings(cutoff=c, photons=2000))).image())
    same = r.render(s, cache=r.build_cache(CacheSettings(cutoff=4, photons=2000))).image()
    assert np.array_equal(same, pt)
    return "c = 0, 1 finite; c >= max depth equals --no-cache bit for bit"


def spp_ends():
    one = _finite(Pipeline(load_scene(None)).render(
        RenderSettings(spp=1, max_depth=3, resolution=(16, 16))).image())
    img = Pipeline(furnace_box(le=0.7, rho=0.0)).render(
        RenderSettings(spp=100_000, max_depth=3, resolution=(1, 1))).image()
    exact = np.float64(np.float32(0.7))  # each sample is Le in float32
    np.testing.assert_allclose(img, exact, rtol=1e-12, atol=0)
    return f"spp 1 finite (mean {one.mean():.3f}); spp 1e5 constant image: mean - Le = " \
           f"{abs(img.mean() - exact):.1e}"


def resolutions():
    r = Pipeline(load_scene(None))
    out = []
    for res in ((1, 1), (1, 4096), (4096, 1)):
        img = _finite(r.render(RenderSettings(2, 3, res, 0)).image())
        assert img.shape == (res[1], res[0], 3)
        out.append(f"{res[0]}x{res[1]}")
    return "finite at " + ", ".join(out)


def no_lights():
    sc = load_scene(None)
    sc.face_emitter[:] = -1
    r = Pipeline(sc)
    img = r.render(SMALL).image()
    assert np.all(img == 0) and any("no emitter" in w for w in sc.warnings)
    return "black image and a warning"


def unseen_light():
    sc = load_scene(None)
    light = sc.face_emitter >= 0
    sc.faces[light] = sc.faces[light][:, ::-1]          # the light now faces the ceiling
    sc.vertices = sc.vertices.copy()
    r = Pipeline(sc)
    img = _finite(r.render(SMALL, cache=r.build_cache(CacheSettings(cutoff=1))).image())
    return f"finite (mean {img.mean():.4f}: only light bounced off the ceiling)"


def camera_inside_object():
    sc = load_scene(None)
    cam = sc.camera.to_world.copy()
    cam[:3, 3] = (-0.35, 0.6, -0.38)                    # inside the tall block
    sc.camera = type(sc.camera)(cam, sc.camera.fov)
    r = Pipeline(sc)
    img = _finite(r.render(SMALL, cache=r.build_cache(CacheSettings(cutoff=1))).image())
    return f"finite (mean {img.mean():.2e}: the block's inside is unlit)"


# --- bad geometry and values --------------------------------------------------------------
def bad_triangles():
    sc = load_scene(None)
    v, f = sc.vertices, sc.faces
    k = len(v)
    extra_v = np.array([[0, 1, 0], [0, 1, 0], [0, 1, 0],            # point
                        [-1, 1, 0], [1, 1, 0], [0.5, 1, 0],          # zero area (collinear)
                        [-1, 1.5, 0], [1, 1.5, 0], [0, 1.5 + 1e-7, 0]])  # needle
    extra_f = np.arange(9).reshape(3, 3) + k
    sc.vertices = np.concatenate([v, extra_v])
    sc.faces = np.concatenate([f, extra_f, f[:4]])                  # + duplicates
    sc.face_material = np.concatenate([sc.face_material, np.zeros(7, np.int32)])
    sc.face_emitter = np.concatenate([sc.face_emitter, -np.ones(7, np.int32)])
    r = Pipeline(sc, debug_nan=True)
    img = _finite(r.render(SMALL).image())
    assert r.nan_report is None, r.nan_report
    return f"degenerate, zero-area, needle and duplicate triangles: finite (mean {img.mean():.3f})"


def many_at_one_point(n: int = 1_000_000):
    v = np.zeros((3 * n, 3))
    f = np.arange(3 * n).reshape(n, 3)
    t = time.perf_counter()
    acc = Accel(v, f)
    assert acc.defines["BVH_STACK"] >= 7 * acc.levels + 2  # see stack_size
    tt, prim = acc.intersect(np.array([[0.0, 0, -1], [1, 1, 1]]), np.array([[0.0, 0, 1], [1, 0, 0]]))
    assert (prim == -1).all()
    return f"{n:,} triangles at one point: built in {time.perf_counter() - t:.1f} s, depth " \
           f"{acc.bvh.depth} ({acc.levels} 8-wide levels, stack {acc.defines['BVH_STACK']}), " \
           "rays miss, no hang"


def non_finite_vertex():
    for bad in (np.nan, np.inf):
        sc = load_scene(None)
        sc.vertices = sc.vertices.copy()
        sc.vertices[5, 1] = bad
        try:
            Pipeline(sc)
        except ValueError as e:
            assert "vertex 5" in str(e), e
        else:
            raise AssertionError("non-finite vertex accepted")
    return "NaN/Inf vertex: error naming the first bad vertex"


def non_finite_mesh_file():
    """A PLY with a NaN vertex, loaded through a pbrt scene: the error names file and line."""
    import tempfile
    import trimesh
    from clcache.scene import SceneError
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        box = trimesh.creation.box()
        v = box.vertices.copy()
        v[3, 0] = np.nan
        trimesh.Trimesh(v, box.faces, process=False).export(d / "bad.ply")
        (d / "s.pbrt").write_text('LookAt 0 0 5 0 0 0 0 1 0\nCamera "perspective"\nWorldBegin\n'
                                  'Shape "plymesh" "string filename" ["bad.ply"]\nWorldEnd\n')
        try:
            load_scene(str(d / "s.pbrt"))
        except SceneError as e:
            assert "s.pbrt:4" in str(e) and "vertex 3" in str(e), e
            return f"error: {str(e).split(tmp)[-1]}"
    raise AssertionError("a mesh with a NaN vertex loaded")


def zero_shading_normals():
    """Half the vertices without a shading normal (zero rows): the geometric normal is used."""
    sc = load_scene(None)
    v = sc.vertices[sc.faces].reshape(-1, 3)               # unshare vertices: per-face normals
    f = np.arange(len(v)).reshape(-1, 3)
    ng = np.cross(v[1::3] - v[0::3], v[2::3] - v[0::3])
    n = np.repeat(ng / np.linalg.norm(ng, axis=1, keepdims=True), 3, axis=0)
    n[::2] = 0.0
    flat = Pipeline(sc).render(SMALL).image()
    sc.vertices, sc.faces, sc.normals = v, f, n
    r = Pipeline(sc, debug_nan=True)
    img = _finite(r.render(SMALL).image())
    assert "HAS_NORMALS" in r.features and r.nan_report is None
    assert abs(img.mean() - flat.mean()) <= 4 * _se(img, flat) + 1e-6
    return "zero-length normals fall back to the geometric normal: image = flat-shaded image"


QUICK = [("scale invariance, path tracer", lambda: scale_invariance(False)),
         ("scale invariance, cache", lambda: scale_invariance(True)),
         ("power-of-two scales 2^-120 .. 2^120", power_of_two_scales),
         ("1e7 from the origin", far_from_origin),
         ("linearity in emission", linearity),
         ("emission near float32 overflow", overflow_edge),
         ("furnace albedo 1, depth 10000", furnace_white_deep),
         ("furnace albedo 0", furnace_black),
         ("watertight shared edges/vertices", watertight),
         ("voxel width ends", voxel_extremes),
         ("photons 0 / 1 / 100", photon_counts),
         ("hash buckets 1 / 2^16, device limit", hash_buckets),
         ("cut-off 0 / 1 / >= max depth", cutoffs),
         ("spp 1 / 1e5", spp_ends),
         ("resolution 1x1, 1x4096, 4096x1", resolutions),
         ("no lights", no_lights),
         ("light no surface sees", unseen_light),
         ("camera inside an object", camera_inside_object),
         ("bad triangles", bad_triangles),
         ("1e5 triangles at one point", lambda: many_at_one_point(100_000)),
         ("non-finite vertex", non_finite_vertex),
         ("non-finite vertex in a mesh file", non_finite_mesh_file),
         ("zero-length shading normals", zero_shading_normals)]
SLOW = [("photons 0 / 1 / 1e7 (memory)", lambda: photon_counts(True)),
        ("hash buckets 1 / 2^28", lambda: hash_buckets(True)),
        ("1e6 triangles at one point", many_at_one_point)]


def main() -> int:
    cases = QUICK + (SLOW if "--all" in sys.argv else [])
    width = max(len(n) for n, _ in cases)
    print(f"{'case':<{width}}  outcome  time s  figure")
    failed = 0
    for name, fn in cases:
        t = time.perf_counter()
        try:
            fig, ok = fn(), "ok"
        except Exception as e:  # report every case, then fail
            fig, ok = f"{type(e).__name__}: {e}", "FAILED"
            failed += 1
        print(f"{name:<{width}}  {ok:<7}  {time.perf_counter() - t:6.1f}  {fig}", flush=True)
    print(f"\n{len(cases) - failed} passed, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
