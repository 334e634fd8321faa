"""The progressive cache (clcache/cache/progressive.py) is consistent: against analytic answers
its bias and its variance both fall as passes grow while a fixed cache's bias stays, and on a
small scene its image converges to the full-depth path tracer's."""
import json
import math

import numpy as np
import pytest

from clcache import CacheSettings, Pipeline, RenderSettings, load_scene
from clcache.cache.progressive import ProgressiveCache, pass_seed, radius2_scale
from clcache.cache.settings import full_photon_depth, pass_photons, pass_spp
from clcache.core.errors import UserError
from clcache.render.film import Film
from clcache.scene.builtin import furnace_box

# A 20 x 20 diffuse floor (rho 0.5) under a 0.2 x 0.2 light facing down from height 1.
LE, RHO, SIDE, HEIGHT = 50.0, 0.5, 0.2, 1.0
FLOOR = f"""LookAt 0 -3 3  0 0 0  0 0 1
Camera "perspective" "float fov" [ 40 ]
WorldBegin
Material "diffuse" "rgb reflectance" [ {RHO} {RHO} {RHO} ]
Shape "trianglemesh" "point P" [ -10 -10 0  10 -10 0  10 10 0  -10 10 0 ]
    "integer indices" [ 0 1 2 0 2 3 ]
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
AreaLightSource "diffuse" "rgb L" [ {LE} {LE} {LE} ]
Shape "trianglemesh" "point P" [ -0.1 -0.1 1  0.1 -0.1 1  0.1 0.1 1  -0.1 0.1 1 ]
    "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
"""
POINTS = np.array([[0.0, 0.0, 0.0], [0.35, 0.0, 0.0], [0.0, 0.7, 0.0], [0.6, 0.6, 0.0]])


def floor_radiance(points) -> np.ndarray:
    """rho/pi E(x) on the floor, E = int Le d^2 / r^4 dA over the light (Gauss-Legendre)."""
    g, wg = np.polynomial.legendre.leggauss(48)
    u, wu = 0.5 * SIDE * g, 0.5 * SIDE * wg
    lx, ly = np.meshgrid(u, u, indexing="ij")
    wa = np.outer(wu, wu)
    out = []
    for p in points:
        r2 = (lx - p[0]) ** 2 + (ly - p[1]) ** 2 + HEIGHT ** 2
        out.append(RHO / math.pi * np.sum(wa * LE * HEIGHT ** 2 / r2 ** 2))
    return np.array(out)


@pytest.fixture(scope="module")
def floor(device, tmp_path_factory):
    path = tmp_path_factory.mktemp("floor") / "floor.pbrt"
    path.write_text(FLOOR)
    return Pipeline(load_scene(str(path)), device)


def test_radius_schedule_is_knaus_zwicker():
    """h_{k+1}^2 = h_k^2 (k + alpha) / (k + 1), so h_k^2 ~ k^(alpha - 1)."""
    for alpha in (0.3, 2 / 3, 0.9):
        r2 = 1.0
        for k in range(1, 200):
            assert radius2_scale(k, alpha) == pytest.approx(r2, rel=1e-9)
            r2 *= (k + alpha) / (k + 1)
        slope = math.log(radius2_scale(4000, alpha) / radius2_scale(1000, alpha)) / math.log(4)
        assert slope == pytest.approx(alpha - 1, abs=1e-3)
    assert len({pass_seed(s, k) for s in range(4) for k in range(1, 64)}) == 4 * 63


def test_defaults_follow_the_pass_and_the_depth():
    s = CacheSettings.chosen({"cutoff": 2}, max_depth=9, pixels=160 * 90)
    assert s.progressive and s.gather == "neighbours"
    assert s.photon_depth == full_photon_depth(9, 2) == 7 and s.alpha == 0.5
    assert s.photons == pass_photons(160 * 90, pass_spp(s, 160 * 90))
    paper = CacheSettings.chosen({}, max_depth=9, pixels=100, paper=True)
    assert (paper.schedule, paper.gather, paper.photons, paper.photon_depth) == \
        ("fixed", "voxel", 1000, 3)
    with pytest.raises(UserError, match="neighbours gather"):
        CacheSettings(schedule="progressive", gather="voxel").validate()
    with pytest.raises(UserError, match="alpha"):
        CacheSettings(schedule="progressive", gather="neighbours", alpha=1.0).validate()


def progressive_lookups(floor, passes, seed, photons=20000):
    pc = ProgressiveCache(floor.dscene, CacheSettings(
        cutoff=0, photons=photons, photon_depth=2, voxel=1.0, gather="neighbours",
        schedule="progressive", alpha=2 / 3), seed)
    normals = np.tile([0.0, 0.0, 1.0], (len(POINTS), 1))
    out, total = {}, 0.0
    for k in range(1, max(passes) + 1):
        total = total + pc.cache(k).lookup(POINTS, normals, (RHO, RHO, RHO))[:, 0]
        if k in passes:
            out[k] = total / k
    return out


def test_progressive_bias_and_variance_fall_on_an_analytic_floor(floor):
    """Four seeds, 4 / 16 / 64 passes of 20,000 photons: the mean over seeds approaches
    rho/pi E, the spread between seeds shrinks; a fixed cache of the first pass's radius,
    given all 64 passes' photons, keeps its bias (the kernel blurs the light's peak)."""
    truth = floor_radiance(POINTS)
    passes = (4, 16, 64)
    runs = [progressive_lookups(floor, passes, seed) for seed in range(4)]
    bias = {k: np.abs(np.mean([r[k] for r in runs], 0) / truth - 1).max() for k in passes}
    spread = {k: np.std([r[k] / truth for r in runs], 0).max() for k in passes}
    fixed = floor.build_cache(CacheSettings(cutoff=0, photons=64 * 20000, photon_depth=2,
                                            voxel=1.0, gather="neighbours"), seed=9)
    fixed_bias = np.abs(fixed.lookup(POINTS, np.tile([0.0, 0, 1], (4, 1)), (RHO,) * 3)[:, 0]
                        / truth - 1).max()
    # (measured: bias 0.087, 0.066, 0.046, spread 0.018, 0.009, 0.007; fixed 0.106)
    assert bias[64] < bias[16] < bias[4] and bias[64] < 0.6 * bias[4], bias
    assert bias[64] < 0.5 * fixed_bias and fixed_bias > 0.08, (bias, fixed_bias)
    assert spread[64] < spread[16] < spread[4], spread


def furnace_passes(pipe, passes, seed):
    """The furnace box's image mean after each of ``passes``, one spp a pass."""
    cs = CacheSettings(cutoff=1, photons=2000, photon_depth=40, voxel=1.6, gather="neighbours",
                       schedule="progressive", pass_spp=1, alpha=2 / 3)
    film, means = Film(16, 16), {}
    pipe.render_passes(RenderSettings(max(passes), 50, (16, 16), seed), cs, film,
                       on_pass=lambda log: means.__setitem__(log.passes, film.image().mean()))
    return [means[k] for k in passes]


def test_progressive_furnace_converges_where_a_fixed_cache_stays_biased(device):
    """The furnace box (walls emit 1, reflect 0.5: radiance 2 everywhere): near its edges
    the kernel reaches past a wall's plane and loses mass, a bias that shrinks with the
    radius only; the fixed cache of the first pass's radius keeps it with all the photons."""
    p = Pipeline(furnace_box(le=1.0, rho=0.5, size=1.0), device)
    exact, passes = 2.0, (2, 16, 128)
    runs = np.array([furnace_passes(p, passes, seed) for seed in range(3)]) / exact - 1
    bias, spread = np.abs(runs.mean(0)), runs.std(0)
    fixed = p.build_cache(CacheSettings(cutoff=1, photons=128 * 2000, photon_depth=40,
                                        voxel=1.6, gather="neighbours"), seed=4)
    fixed_bias = abs(p.render(RenderSettings(128, 50, (16, 16), 1), cache=fixed).image().mean()
                     / exact - 1)
    # (measured: bias 0.042, 0.028, 0.021, spread 0.0024 to 0.0010; fixed 0.043)
    assert bias[0] > bias[1] > bias[2] and bias[2] < 0.6 * bias[0], bias
    assert bias[2] < 0.6 * fixed_bias and spread[2] < spread[0], (bias, spread, fixed_bias)


def test_progressive_image_converges_to_the_full_depth_path_tracer(floor):
    """The floor's image with the cache read at the first hit (cut-off 0): 48 passes of 8,000
    photons from a voxel of 1 come ever closer to the path tracer's image of the same depth,
    and end far closer than a fixed cache of that voxel (whose kernel blurs the light's
    spot however many photons it holds)."""
    res = (16, 16)
    pt = floor.render(RenderSettings(512, 5, res, 11)).image()
    fixed = floor.render(RenderSettings(48, 5, res, 1), cache=floor.build_cache(CacheSettings(
        cutoff=0, photons=8 * 8000, photon_depth=5, voxel=1.0, gather="neighbours"), 1))
    cs = CacheSettings(cutoff=0, photons=8000, photon_depth=5, voxel=1.0, gather="neighbours",
                       schedule="progressive", pass_spp=1, alpha=2 / 3)
    film, mse = Film(*res), {}
    floor.render_passes(RenderSettings(48, 5, res, 1), cs, film, on_pass=lambda log:
                        mse.__setitem__(log.passes, np.mean((film.image() - pt) ** 2)))
    fixed_mse = np.mean((fixed.image() - pt) ** 2)
    # (measured over seeds 1-3: 8.6e-5, 3.0e-5, 1.6e-5 after 4, 16, 48 passes; fixed 5e-5)
    assert mse[48] < mse[16] < mse[4] and mse[48] < 0.5 * fixed_mse, (mse, fixed_mse)


def test_time_budget_ends_between_passes(device):
    p = Pipeline(load_scene(None), device)
    cs = CacheSettings(cutoff=2, photons=2000, photon_depth=5, gather="neighbours",
                       schedule="progressive", pass_spp=1)
    film = Film(32, 32)
    log = p.render_passes(RenderSettings(1 << 20, 7, (32, 32), 0), cs, film, budget_s=0.5)
    assert log.passes >= 2 and log.spp == log.passes == film.complete_spp
    assert 0.5 * 0.5 < log.elapsed_s <= 0.5 + 0.2  # within the last pass's length
    assert log.photons_traced == 2000 * log.passes and log.rebuild_s > 0


def render_stats(tmp_path, *flags) -> tuple[int, dict]:
    from clcache import cli
    out = tmp_path / "r.exr"
    rc = cli.main(["render", "--resolution", "24x16", "--max-depth", "4", "--quiet", "-o",
                   str(out), "--stats", str(tmp_path / "s.json"), *flags])
    return rc, (json.loads((tmp_path / "s.json").read_text()) if rc == 0 else {})


def test_cli_time_budget_reports_the_passes_that_fitted(tmp_path):
    rc, s = render_stats(tmp_path, "--time-budget", "0.6", "--pass-spp", "2")
    assert rc == 0 and s["time_budget_s"] == 0.6 and s["spp"] is None
    p = s["passes"]
    assert p["passes"] >= 2 and p["spp"] == 2 * p["passes"] == s["spp_completed"]
    assert p["render_s"] + p["rebuild_s"] <= 0.6 + 0.3 and s["cache"]["schedule"] == \
        "progressive"
    assert s["photons_traced"] == p["photons_traced"] == p["passes"] * s["cache"]["photons"]
    rc, s = render_stats(tmp_path, "--time-budget", "5", "--spp", "6", "--no-cache")
    assert rc == 0 and s["spp_completed"] == 6 and s["passes"]["spp"] == 6  # --spp caps it


def test_cli_default_cache_and_the_papers(tmp_path):
    rc, s = render_stats(tmp_path, "--spp", "4")
    assert rc == 0 and (s["cache"]["schedule"], s["cache"]["gather"]) == \
        ("progressive", "neighbours")
    assert s["cache"]["photon_depth"] == 4 - s["cache"]["cutoff"]
    rc, s = render_stats(tmp_path, "--spp", "4", "--paper-cache", "--photons", "500")
    c = s["cache"]
    assert rc == 0 and (c["schedule"], c["gather"], c["mode"], c["photons"],
                        c["photon_depth"]) == ("fixed", "voxel", "full", 500, 3)
    assert s["passes"]["passes"] == 1


@pytest.mark.parametrize("flags, message", [
    (["--cache-gather", "voxel"], "neighbours gather"),
    (["--alpha", "1"], "alpha must be in (0, 1)"),
    (["--time-budget", "1", "--scheduler", "local:1"], "--time-budget"),
])
def test_cli_refuses_a_progressive_cache_it_cannot_render(tmp_path, capsys, flags, message):
    rc, _ = render_stats(tmp_path, *flags)
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) <= 2, err


def test_cli_refuses_a_negative_budget(capsys):
    from clcache import cli
    with pytest.raises(SystemExit) as e:
        cli.main(["render", "--time-budget", "-1"])
    assert e.value.code == 2 and "--time-budget: must be seconds" in capsys.readouterr().err
