"""The path tracer against analytic oracles, and the default render's basic guarantees."""
import numpy as np
import pytest

from clcache import Pipeline, RenderSettings
from clcache.scene import load_scene
from clcache.scene.builtin import furnace_box
from oracles import furnace_radiance


def mean_and_se(img):
    """Image mean and its standard error (pixels are independent estimates)."""
    px = img.reshape(-1, 3).mean(axis=1)
    return px.mean(), px.std(ddof=1) / np.sqrt(len(px))


@pytest.mark.parametrize("rho,depth", [(0.0, 3), (0.3, 0), (0.3, 1), (0.5, 2), (0.7, 5),
                                       (0.9, 9), (0.95, 3)])
def test_furnace_matches_analytic(device, rho, depth):
    scene = furnace_box(le=1.5, rho=rho)
    img = Pipeline(scene, device).render(
        RenderSettings(spp=16, max_depth=depth, resolution=(32, 32), seed=1)).image()
    expect = furnace_radiance(1.5, rho, depth)
    m, se = mean_and_se(img)
    assert np.isfinite(img).all()
    assert abs(m - expect) <= 5 * se + 1e-5 * expect, (m, expect, se)


def test_furnace_depth_changes_the_answer(device):
    """Guards the oracle test itself: depth 2 and depth 3 differ by far more than the noise."""
    scene = furnace_box(le=1.0, rho=0.5)
    r = Pipeline(scene, device)
    a = r.render(RenderSettings(spp=8, max_depth=2, resolution=(16, 16), seed=1)).image().mean()
    b = r.render(RenderSettings(spp=8, max_depth=3, resolution=(16, 16), seed=1)).image().mean()
    assert b - a == pytest.approx(0.5 ** 3, rel=0.2)


@pytest.fixture(scope="module")
def cornell(device):
    return Pipeline(load_scene(None), device)


def test_default_render_finite_and_deterministic(cornell):
    s = RenderSettings(spp=4, max_depth=5, resolution=(64, 48), seed=7)
    a = cornell.render(s).image()
    b = cornell.render(s).image()
    assert np.isfinite(a).all() and a.mean() > 0.05
    np.testing.assert_array_equal(a, b)
    c = cornell.render(RenderSettings(spp=4, max_depth=5, resolution=(64, 48), seed=8)).image()
    assert not np.array_equal(a, c)


def test_small_scene_renders_the_same_bits_through_its_bvh(device, monkeypatch):
    """The Cornell box (32 triangles) takes its closest hits without the BVH (Accel.flat, as
    the furnace box above does), photons' too; through the BVH it stores the same photons and
    renders the same image to the bit, with and without the cache: both give every ray the
    same t and triangle (test_accel)."""
    import clcache.accel.accel
    from clcache.cache.settings import CacheSettings
    s = RenderSettings(spp=4, max_depth=5, resolution=(64, 48), seed=7)
    flat = Pipeline(load_scene(None), device)
    monkeypatch.setattr(clcache.accel.accel, "FLAT_MAX", -1)
    bvh = Pipeline(load_scene(None), device)
    assert flat.accel.flat and not bvh.accel.flat
    assert "BVH_FLAT" in flat.features and "BVH_FLAT" not in bvh.features  # (EXR, stats)
    caches = [r.build_cache(CacheSettings(photons=2000, cutoff=2), seed=3) for r in (flat, bvh)]
    for x, y in zip(caches[0].photons(), caches[1].photons()):  # the photon pass's too
        np.testing.assert_array_equal(x, y)
    a, b = (r.render(s, cache=c).image() for r, c in zip((flat, bvh), caches))
    assert a.mean() > 0.05
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(flat.render(s).image(), bvh.render(s).image())


def test_wave_split_does_not_change_the_image(device):
    """Paths in flight bounded by max_paths: same seed gives the same image however split."""
    scene = load_scene(None)
    s = RenderSettings(spp=3, max_depth=3, resolution=(20, 10), seed=3)
    a = Pipeline(scene, device).render(s).image()
    b = Pipeline(scene, device, max_paths=77).render(s).image()  # pixel-range waves
    c = Pipeline(scene, device, max_paths=450).render(s).image()  # 2 spp, then 1 spp
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(a, c, rtol=1e-6, atol=1e-7)


def test_path_state_beyond_the_device_is_refused(device, limit_device):
    """A wave whose path state would not fit the device is a ValueError naming max_paths and
    the largest that fits; with it, the render gives the image of the default waves."""
    from clcache.render.integrator import PATH_BYTES
    scene = load_scene(None)
    s = RenderSettings(spp=2, max_depth=3, resolution=(20, 10), seed=3)
    ref = Pipeline(scene, device).render(s).image()
    limit_device(1 << 30, PATH_BYTES * 150)
    with pytest.raises(ValueError, match=r"max_paths 1048576: a wave of 400 paths.*"
                                         r"use max_paths <= 150$"):
        Pipeline(scene, device).render(s)
    limit_device(48 * 99, 1 << 30)  # the wave's pixel sums: one buffer of 48 bytes a path
    with pytest.raises(ValueError, match=r"use max_paths <= 99$"):
        Pipeline(scene, device, max_paths=100).render(s)
    np.testing.assert_allclose(Pipeline(scene, device, max_paths=99).render(s).image(), ref,
                               rtol=1e-6, atol=1e-7)


def test_direct_light_only_is_darker_and_ceiling_light_visible(cornell):
    s1 = RenderSettings(spp=8, max_depth=1, resolution=(64, 64), seed=0)
    s5 = RenderSettings(spp=8, max_depth=5, resolution=(64, 64), seed=0)
    a, b = cornell.render(s1).image(), cornell.render(s5).image()
    assert b.mean() > 1.2 * a.mean()
    assert a.max() >= 4.0  # the light (L = 17, 12, 4) is seen directly at depth 0


@pytest.mark.parametrize("bad", [dict(spp=0), dict(max_depth=-1), dict(resolution=(0, 4)),
                                 dict(seed=-1)])
def test_invalid_settings_name_the_parameter(cornell, bad):
    s = dict(spp=1, max_depth=1, resolution=(4, 4), seed=0) | bad
    with pytest.raises(ValueError, match=list(bad)[0].split("_")[0]):
        cornell.render(RenderSettings(**s))


COMPILE_THEN_RENDER = """
import sys
from pathlib import Path
from clcache import Pipeline, RenderSettings
from clcache.cache.settings import CacheSettings
from clcache.scene import load_scene
kc = Path(sys.argv[1])
def binaries():  # PoCL's compiled work-group functions, one per kernel and launch shape
    return sorted(str(p) for p in kc.rglob("*.so"))
r = Pipeline(load_scene(None))
s = RenderSettings(spp=2, max_depth=4, resolution=(256, 256))  # waves of 2^17 paths
cs = CacheSettings(cutoff=1, photons=200_000)  # more than compile_kernels' own cache traces
r.compile_kernels(s, cs)
first = binaries()
r.render(s, cache=r.build_cache(cs))
r.render(RenderSettings(spp=1, max_depth=4, resolution=(8, 8)))  # small launches only
print(len(first), len(binaries()))
assert first and binaries() == first, sorted(set(binaries()) - set(first))
"""


def test_compile_kernels_leaves_nothing_to_compile(device, tmp_path):
    """After compile_kernels, building that cache and rendering those settings (and smaller
    renders) make PoCL compile no further work-group function: none lands in their times."""
    import os
    import subprocess
    import sys
    if "portable computing language" not in device.device.platform.name.lower():
        pytest.skip("checks PoCL's kernel cache; the device is not PoCL")
    kc = tmp_path / "kc"
    env = dict(os.environ, POCL_CACHE_DIR=str(kc), POCL_KERNEL_CACHE="1", PYOPENCL_NO_CACHE="1")
    subprocess.run([sys.executable, "-c", COMPILE_THEN_RENDER, str(kc)], env=env, check=True)


def test_compile_kernels_changes_no_image(cornell):
    """compile_kernels' launches over no paths touch nothing a render reads."""
    from clcache.cache.settings import CacheSettings
    s = RenderSettings(spp=3, max_depth=4, resolution=(20, 12), seed=3)
    cs = CacheSettings(cutoff=2, photons=500)
    r = cornell
    before = r.render(s, cache=r.build_cache(cs)).image()
    assert r.compile_kernels(s, cs) > 0
    after = r.render(s, cache=r.build_cache(cs)).image()
    np.testing.assert_array_equal(before, after)


def test_film_of_another_size_or_bad_sample_offset_is_refused(cornell):
    """A film of another resolution was filled as if it were the settings' (a bigger one
    silently, row-shifted); sample indices are 32-bit on the device."""
    from clcache.render.film import Film
    from clcache.render.settings import MAX_SAMPLE
    s = RenderSettings(spp=1, max_depth=2, resolution=(16, 16))
    for film in (Film(8, 8), Film(32, 32), Film(16, 8)):
        with pytest.raises(ValueError, match=r"the film is \d+x\d+, the settings' resolution"):
            cornell.render(s, film)
    for off in (-1, MAX_SAMPLE):
        with pytest.raises(ValueError, match=r"sample_offset must be an integer \[0, "):
            cornell.render(s, Film(16, 16), sample_offset=off)
    with pytest.raises(ValueError, match=r"spp must be an integer \[1, 2147483647\]"):
        cornell.render(RenderSettings(spp=MAX_SAMPLE + 1, max_depth=2, resolution=(4, 4)))
    cornell.render(s, Film(16, 16), sample_offset=MAX_SAMPLE - 1)


def test_film_beyond_host_memory_is_refused(monkeypatch, capsys, tmp_path):
    """A resolution whose film cannot fit the host's memory: a ValueError (exit 2 from the
    CLI, before the BVH is built) instead of the OS killing the render later."""
    from clcache import cli
    from clcache.render import film
    monkeypatch.setattr(film, "host_memory", lambda: film.PIXEL_BYTES * 1000)
    with pytest.raises(ValueError, match=r"resolution 40x30: the film needs .* GiB of host"):
        film.Film(40, 30)
    film.Film(40, 25)
    assert cli.main(["render", "--resolution", "40x30", "--quiet",
                     "-o", str(tmp_path / "x.exr")]) == 2
    assert "resolution 40x30" in capsys.readouterr().err and not list(tmp_path.iterdir())


GLASS_SLAB = """LookAt 0 0 5 0 0 0 0 1 0
Camera "perspective" "float fov" [ 20 ]
Film "rgb" "integer xresolution" [ 32 ] "integer yresolution" [ 32 ]
WorldBegin
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
AreaLightSource "diffuse" "rgb L" [ 1 1 1 ]
Shape "trianglemesh" "point3 P" [ -50 -50 -3  50 -50 -3  50 50 -3  -50 50 -3 ]
    "integer indices" [ 0 1 2 0 2 3 ]
AttributeEnd
Material "dielectric" "float eta" [ 1.5 ]
Shape "trianglemesh" "point3 P" [ -9 -9 -1  9 -9 -1  9 9 -1  -9 9 -1
                                  -9 -9  1  9 -9  1  9 9  1  -9 9  1 ]
    "integer indices" [ 0 2 1 0 3 2  4 5 6 4 6 7  0 1 5 0 5 4  1 2 6 1 6 5  2 3 7 2 7 6
                        3 0 4 3 4 7 ]
"""


def test_roulette_inside_glass_never_brightens_a_sample(device, tmp_path):
    """Through a glass slab onto a black light of radiance 1, every sample is 0 or 1 (the
    two refractions' eta^2 cancel, and roulette inside the glass rolls on beta x eta^2 = 1).
    Rolled on beta alone (pbrt's rule before etaScale) a surviving path left the glass with
    2.25: the fireflies of veach-bidir's egg."""
    from clcache.render.integrator import Renderer
    from clcache.render.settings import Roulette
    (tmp_path / "slab.pbrt").write_text(GLASS_SLAB)
    p = Pipeline(load_scene(str(tmp_path / "slab.pbrt")), device)
    r = Renderer(p.dscene, roulette=Roulette(start=1))
    imgs = np.stack([r.render(RenderSettings(1, 20, (32, 32), s)).image() for s in range(8)])
    assert imgs.max() <= 1.0 + 1e-4, imgs.max()
    assert imgs.mean() > 0.5  # most samples do pass


def test_roulette_threshold_trades_noise_and_stays_unbiased(device):
    """Paths survive with min(1, beta / threshold): in the furnace (beta = rho^k) a threshold
    of 4 ends paths from the first bounce, 0.25 lets them run 3 bounces untouched; both keep
    the analytic mean, and the lower threshold is the less noisy."""
    from clcache.render.integrator import Renderer
    from clcache.render.settings import Roulette
    p = Pipeline(furnace_box(le=1.5, rho=0.7), device)
    expect = furnace_radiance(1.5, 0.7, 9)
    sds = []
    for threshold in (0.25, 4.0):
        img = Renderer(p.dscene, roulette=Roulette(start=1, threshold=threshold)).render(
            RenderSettings(16, 9, (32, 32), 1)).image()
        m, se = mean_and_se(img)
        assert abs(m - expect) <= 5 * se, (threshold, m, expect, se)
        sds.append(se)
    assert sds[1] > 1.3 * sds[0], sds
    from clcache.core.errors import UserError
    with pytest.raises(UserError, match="threshold"):
        Roulette(threshold=0.0).defines()
