"""pbrt-v4's coated materials (cl/render/layered.h) against references that share none of
their random walk: the index-matched limits (a diffuse or conductor base under a clear slab:
the base times the slab's transmittance, exactly), the smooth coating over a Lambertian base
against Mitsuba's plastic with `nonlinear` (its closed form, tested against Mitsuba 3 in
test_plastics.py), two independent estimators of the albedo (one walk's f / pdf against the
quadrature of the joined estimator coated_f), energy bounds, the MIS pdf's determinism, and
whole renders of pbrt-v4 files against the materials they reduce to."""
import numpy as np
import pytest

from test_bsdf import (PERFECT, SPECULAR, REFLECTION, Bsdf, furnace, integrate,
                       np_fresnel_dielectric, sph)
from clcache import Pipeline, RenderSettings, load_scene
from clcache.scene.model import Material

CU_ETA, CU_K = (0.200438, 0.924033, 1.10221), (3.91295, 2.45285, 2.14219)


def coated(kind="coateddiffuse", **kw):
    return Material("c", kind, params=kw)


CASES = {
    "clear-diffuse": coated(reflectance=(0.8, 0.5, 0.2), eta=1.0, thickness=0.1),
    "clear-metal": coated("coatedconductor", eta=1.0, thickness=0.05, conductor_alpha=0.3,
                          conductor_eta=CU_ETA, conductor_k=CU_K),
    "metal": Material("m", "conductor", params=dict(eta=CU_ETA, k=CU_K, uroughness=0.3,
                                                    vroughness=0.3)),
    "smooth-diffuse": coated(reflectance=(0.8, 0.5, 0.2), eta=1.5, thickness=1e-6,
                             maxdepth=200),
    "mitsuba-plastic": Material("r", "roughplastic", params=dict(
        Kd=(0.8, 0.5, 0.2), Ks=(1, 1, 1), eta=1.5, alpha=0.0, nonlinear=True)),
    "rough-diffuse": coated(reflectance=(0.7, 0.7, 0.7), eta=1.5, uroughness=0.3),
    "rough-medium": coated(reflectance=(0.7, 0.7, 0.7), eta=1.5, thickness=0.05,
                           uroughness=0.3, albedo=(0.8, 0.5, 0.3), g=0.4),
    "smooth-medium": coated(reflectance=(0.7, 0.7, 0.7), eta=1.33, thickness=0.3,
                            albedo=(0.9, 0.9, 0.5), g=-0.3),
    "rough-metal": coated("coatedconductor", eta=1.5, uroughness=0.2, conductor_alpha=0.3),
    "smooth-rough-metal": coated("coatedconductor", eta=1.5, conductor_alpha=0.3),
    **{f"furnace-{a}": coated("coatedconductor", eta=1.5, thickness=0.0, uroughness=a,
                              conductor_alpha=a, maxdepth=100, conductor_eta=PERFECT["eta"],
                              conductor_k=PERFECT["k"]) for a in (0.0, 0.05, 0.2)},
}
IDS = {k: i for i, k in enumerate(CASES)}


@pytest.fixture(scope="module")
def bsdf(device):
    return Bsdf(device, list(CASES.values()))


def upper(n, seed):
    rng = np.random.default_rng(seed)
    return sph(np.arccos(rng.uniform(0.05, 1, n)), rng.uniform(0, 2 * np.pi, n))


@pytest.mark.parametrize("theta", [0.2, 0.9, 1.3])
def test_clear_slab_is_the_base_times_its_transmittance(bsdf, theta):
    """eta 1: the interface neither reflects nor bends, so f is the base's f times
    exp(-t / cos) both ways (sigma_t 1), with no noise at all; below, the same mirrored."""
    wo, wi = sph(theta, 0.3), upper(500, 1)
    tr = np.exp(-0.1 / wo[2]) * np.exp(-0.1 / wi[:, 2:3])
    f, _ = bsdf.eval(IDS["clear-diffuse"], wo, wi)
    np.testing.assert_allclose(f, np.array([0.8, 0.5, 0.2]) / np.pi * tr, rtol=2e-5)
    fb, _ = bsdf.eval(IDS["clear-diffuse"], -wo, -wi)
    np.testing.assert_allclose(fb, f, rtol=1e-6)
    f, _ = bsdf.eval(IDS["clear-metal"], wo, wi)
    fm, _ = bsdf.eval(IDS["metal"], wo, wi)
    tr = np.exp(-0.05 / wo[2]) * np.exp(-0.05 / wi[:, 2:3])
    np.testing.assert_allclose(f, fm * tr, rtol=2e-4, atol=1e-7)


@pytest.mark.parametrize("theta", [0.2, 0.8, 1.2])
def test_smooth_coating_is_mitsubas_nonlinear_plastic(bsdf, theta):
    """A smooth coating over a Lambertian base with a negligible slab sums the same
    inter-reflections as Mitsuba's plastic with `nonlinear` (Kd / (1 - Kd Fdr), the
    coating's transmittance both ways, 1 / eta^2) in closed form: f agrees within 1.5 % and
    the sampled albedos (delta reflection included) within 1 %."""
    wo, wi = sph(theta, 0.3), upper(4000, 2)
    f, _ = bsdf.eval(IDS["smooth-diffuse"], wo, wi)
    ref, _ = bsdf.eval(IDS["mitsuba-plastic"], wo, wi)
    np.testing.assert_allclose(f.mean(axis=0), ref.mean(axis=0), rtol=0.015)
    a, se, _ = furnace(bsdf, IDS["smooth-diffuse"], wo, n=200_000)
    b, _, _ = furnace(bsdf, IDS["mitsuba-plastic"], wo, n=200_000)
    np.testing.assert_allclose(a, b, rtol=0.01, atol=4 * se.max())


@pytest.mark.parametrize("name", ["rough-diffuse", "rough-medium", "smooth-medium",
                                  "rough-metal", "smooth-rough-metal"])
@pytest.mark.parametrize("theta", [0.2, 0.9, 1.3])
def test_sampled_albedo_matches_the_quadrature_of_f(bsdf, name, theta):
    """Two estimators that share no code path beyond the interfaces: the mean weight of
    coated_sample's walks against the quadrature of coated_f (walks joined to wi with MIS),
    plus the smooth interface's delta reflection F where it has one. (pbrt-v4 weighs its
    joins out through a rough interface by the pdf of the reverse direction; that version
    came out 7 % above the walks at alpha 0.3.)"""
    wo = sph(theta, 0.7)
    mean, se, s = furnace(bsdf, IDS[name], wo, n=300_000)
    _, alb = integrate(bsdf, IDS[name], wo)
    if name.startswith("smooth"):
        eta = CASES[name].params["eta"]
        alb = alb + np_fresnel_dielectric(np.cos(theta), eta)[0]
        delta = s["flags"] == SPECULAR | REFLECTION
        assert abs(delta.mean() - np_fresnel_dielectric(np.cos(theta), eta)[0]) < 0.005
    np.testing.assert_allclose(mean, alb, rtol=0.012, atol=5 * se.max())
    assert (mean < 1).all()


@pytest.mark.parametrize("theta", [0.3, 1.0, 1.4])
def test_furnace_lossless_coating_over_a_perfect_mirror(bsdf, theta):
    """No absorption anywhere (F = 1 metal, thickness 0). Smooth: every walk leaves, as a
    delta reflection of weight exactly 1. Rough: only the lobes' masking loses energy, so
    the albedo stays below 1 and falls as the roughness grows."""
    wo = sph(theta, 0.2)
    _, _, s = furnace(bsdf, IDS["furnace-0.0"], wo, n=20_000)
    np.testing.assert_allclose(s["w"], 1.0, rtol=1e-5)
    assert (s["flags"] == SPECULAR | REFLECTION).all()
    np.testing.assert_allclose(s["wi"], np.broadcast_to(wo * [-1, -1, 1], s["wi"].shape),
                               atol=2e-5)
    means = []
    for a in ("0.05", "0.2"):
        mean, se, _ = furnace(bsdf, IDS[f"furnace-{a}"], wo, n=200_000)
        assert (mean <= 1 + 4 * se).all(), mean
        means.append(mean[0])
    assert means[0] > means[1] + 0.01 and means[0] > 0.85, means


def test_the_mis_pdf_is_a_function_of_the_directions(bsdf):
    """coated_pdf draws its random numbers from a hash of (wo, wi): the pdf bsdf_sample
    reports for a direction is the one bsdf_eval gives it, so MIS weights still sum to 1."""
    for name in ("rough-diffuse", "rough-medium", "rough-metal"):
        wo = sph(0.7, 0.4)
        s = bsdf.sample(IDS[name], wo, np.random.default_rng(3).random((5000, 3)))
        ok = s["pdf"] > 0
        assert ok.mean() > 0.5
        np.testing.assert_array_equal(s["pdf"][ok], s["pdf_eval"][ok])
        f1, p1 = bsdf.eval(IDS[name], wo, s["wi"][ok])
        f2, p2 = bsdf.eval(IDS[name], wo, s["wi"][ok])
        np.testing.assert_array_equal(f1, f2)
        np.testing.assert_array_equal(p1, p2)
        # (an estimate for MIS alone, not normalised: pbrt-v4's, about 2 over the sphere
        # here), mixed with 1 / 4 pi so that no direction has pdf 0
        _, p = bsdf.eval(IDS[name], wo, sph(np.arccos(np.linspace(-1, 1, 999)), 0.3))
        assert (p >= 0.1 / (4 * np.pi) * (1 - 1e-6)).all()


# ---- whole renders of pbrt-v4 files ------------------------------------------------------

PLANE = """LookAt 0 3 3  0 0 0  0 1 0
Camera "perspective" "float fov" [ 50 ]
Film "rgb" "integer xresolution" [ 32 ] "integer yresolution" [ 32 ]
PixelFilter "box"
WorldBegin
AttributeBegin
AreaLightSource "diffuse" "rgb L" [ 4 4 4 ]
Shape "trianglemesh" "point3 P" [ -0.5 2 -1.5  0.5 2 -1.5  0.5 2 -0.5  -0.5 2 -0.5 ]
  "integer indices" [ 0 1 2 0 2 3 ]
AttributeEnd
{material}
Shape "trianglemesh" "point3 P" [ -3 0 -3  3 0 -3  3 0 3  -3 0 3 ]
  "integer indices" [ 0 2 1 0 3 2 ]
"""


def render(tmp_path, material, name, spp=256, swap=None):
    path = tmp_path / f"{name}.pbrt"
    path.write_text(PLANE.format(material=material))
    scene = load_scene(str(path))
    if swap is not None:
        scene.materials[-1] = swap
    p = Pipeline(scene)
    return p, p.render(RenderSettings(spp, 5, (32, 32), 1)).image()


def test_rough_coating_over_black_renders_as_rough_glass(tmp_path):
    """With a black base, all a coated plane shows is its interface's reflection, which is
    what a single rough dielectric surface over nothing shows: the same image (NEE and BSDF
    samples of the coating's glossy lobe, weighed by its hashed pdf)."""
    p, a = render(tmp_path, 'Material "coateddiffuse" "rgb reflectance" [ 0 0 0 ] '
                            '"float roughness" [ 0.3 ] "bool remaproughness" false', "coated")
    assert "MAT_COATEDDIFFUSE" in p.dscene.defines and "MAT_CONDUCTOR" not in p.dscene.defines
    _, b = render(tmp_path, 'Material "dielectric" "float roughness" [ 0.3 ] '
                            '"bool remaproughness" false', "glass")
    assert b.mean() > 0.002  # (the highlight: F is 4 % near normal incidence)
    assert a.mean() == pytest.approx(b.mean(), rel=0.02)
    blur = lambda x: x.reshape(8, 4, 8, 4, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(blur(a), blur(b), rtol=0.1, atol=0.02 * b.max())


def test_smooth_coating_renders_as_mitsubas_nonlinear_plastic(tmp_path):
    mat = ('Material "coateddiffuse" "rgb reflectance" [ 0.6 0.4 0.2 ] "float thickness" '
           '[ 1e-5 ] "integer maxdepth" [ 100 ]')
    _, a = render(tmp_path, mat, "coated", spp=1024)
    plastic = Material("p", "roughplastic", params=dict(Kd=(0.6, 0.4, 0.2), Ks=(1, 1, 1),
                                                        eta=1.5, alpha=0.0, nonlinear=True))
    _, b = render(tmp_path, mat, "plastic", spp=1024, swap=plastic)
    # (the light's mirror image, found by BSDF samples alone, leaves 1.7 % noise in blue)
    np.testing.assert_allclose(a.mean(axis=(0, 1)), b.mean(axis=(0, 1)), rtol=0.03)


def test_coated_conductor_loads_pbrt_v4_params(tmp_path):
    path = tmp_path / "cc.pbrt"
    path.write_text(PLANE.format(material=(
        'Material "coatedconductor" "float interface.roughness" [ 0.1 ] '
        '"float conductor.roughness" [ 0.04 ] "spectrum conductor.eta" "metal-Au-eta" '
        '"spectrum conductor.k" "metal-Au-k" "float thickness" [ 0.02 ] '
        '"rgb albedo" [ 0.5 0.5 0.5 ] "float g" [ 0.2 ] "integer nsamples" [ 2 ]')))
    m = load_scene(str(path)).materials[-1]
    assert m.kind == "coatedconductor"
    assert m.params["uroughness"] == pytest.approx(np.sqrt(0.1))   # remapped, as pbrt-v4
    assert m.params["conductor_alpha"] == pytest.approx(0.2)
    assert m.params["albedo"] == (0.5, 0.5, 0.5) and m.params["nsamples"] == 2
    path.write_text(PLANE.format(material=(
        'Material "coatedconductor" "rgb reflectance" [ 0.9 0.5 0.1 ]')))
    m = load_scene(str(path)).materials[-1]
    # pbrt-v4's artist reflectance: eta 1 and k whose normal-incidence Fresnel is r
    k = np.asarray(m.params["conductor_k"])
    np.testing.assert_allclose(k ** 2 / (4 + k ** 2), (0.9, 0.5, 0.1), rtol=1e-6)
