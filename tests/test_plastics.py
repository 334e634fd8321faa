"""The plastics (cl/render/bsdf.h): pbrt-v3's plastic against a numpy reference (with its
FresnelDielectric(1.5, 1), total reflection past 41.8 degrees), Mitsuba 3's plastic and
roughplastic against Mitsuba 3's own BSDF evaluation where mitsuba is installed and against
this module's numpy model everywhere, energy in the furnace, both loaders, and an image of
each against Mitsuba 3's path tracer on the same file. Sampling against the pdf (chi-square)
is tests/test_bsdf.py's, whose cases include these kinds."""
import math

import numpy as np
import pytest

from clcache import Pipeline, RenderSettings, load_scene
from clcache.render.microfacet import coating_tables, fresnel_dielectric, smith_g1
from clcache.scene.model import Material
from test_bsdf import Bsdf, furnace, integrate, np_d, np_lambda, sph

ETA = 1.49 / 1.000277
CASES = {
    "pbrt": Material("p", "plastic", params=dict(Kd=(0.5, 0.4, 0.3), Ks=(0.3, 0.2, 0.1),
                                                 uroughness=0.2)),
    "ggx": Material("r", "roughplastic", params=dict(Kd=(0.6, 0.5, 0.4), Ks=(1, 1, 1), eta=ETA,
                                                     alpha=0.2, distribution="ggx")),
    "beckmann": Material("r", "roughplastic", params=dict(
        Kd=(0.3, 0.5, 0.7), Ks=(0.8, 0.8, 0.8), eta=1.6, alpha=0.35, distribution="beckmann",
        nonlinear=True)),
    "smooth": Material("r", "roughplastic", params=dict(Kd=(0.6, 0.5, 0.4), Ks=(1, 1, 1),
                                                        eta=ETA, alpha=0.0)),
    "white-smooth": Material("r", "roughplastic", params=dict(Kd=(1, 1, 1), Ks=(1, 1, 1),
                                                              eta=ETA, alpha=0.0)),
    "white-ggx": Material("r", "roughplastic", params=dict(Kd=(1, 1, 1), Ks=(1, 1, 1),
                                                           eta=ETA, alpha=0.3,
                                                           distribution="ggx")),
    "white-pbrt": Material("p", "plastic", params=dict(Kd=(1, 1, 1), Ks=(1, 1, 1),
                                                       uroughness=0.1)),
}
NAMES = list(CASES)


@pytest.fixture(scope="module")
def plastics(device):
    return Bsdf(device, list(CASES.values()))


def directions(n, seed):
    rng = np.random.default_rng(seed)
    wo = sph(np.arccos(rng.uniform(0.05, 1, n)), rng.uniform(0, 2 * np.pi, n))
    wi = sph(np.arccos(rng.uniform(0.05, 1, n)), rng.uniform(0, 2 * np.pi, n))
    return wo, wi


def half(wo, wi):
    h = wo + wi
    return h / np.linalg.norm(h, axis=-1, keepdims=True)


def np_pbrt_plastic(wo, wi, kd, ks, a):
    h = half(wo, wi)
    fr = fresnel_dielectric(np.sum(wo * h, -1), 1 / 1.5)  # light leaving the 1.5 side
    g = 1 / (1 + np_lambda(wo, a, a, False) + np_lambda(wi, a, a, False))
    spec = fr * np_d(h, a, a, False) * g / (4 * wo[:, 2] * wi[:, 2])
    return np.asarray(kd) / np.pi + np.asarray(ks) * spec[:, None]


def np_roughplastic(wo, wi, p):
    """Mitsuba 3's roughplastic (and plastic, alpha 0: its diffuse part) in numpy."""
    eta, a = p["eta"], p["alpha"]
    bk = p.get("distribution") == "beckmann"
    kd = np.asarray(p["Kd"], float)
    if a == 0:
        t = lambda c: 1 - fresnel_dielectric(c, eta)  # noqa: E731
        mu = (np.arange(4096) + 0.5) / 4096
        internal = 2 * np.mean(fresnel_dielectric(mu, 1 / eta) * mu)
    else:
        table, internal = coating_tables(a, eta, bk)
        t = lambda c: np.interp(c, np.linspace(0, 1, len(table)), table)  # noqa: E731
    inner = kd * internal if p.get("nonlinear") else internal
    f = (kd / (1 - inner))[None, :] * (t(wo[:, 2]) * t(wi[:, 2]) / (np.pi * eta ** 2))[:, None]
    if a > 0:
        h = half(wo, wi)
        fr = fresnel_dielectric(np.sum(wo * h, -1), eta)
        g = smith_g1(wo, h, a, bk) * smith_g1(wi, h, a, bk)
        f += np.asarray(p["Ks"]) * (fr * np_d(h, a, a, bk) * g /
                                    (4 * wo[:, 2] * wi[:, 2]))[:, None]
    return f


def test_pbrt_plastic_matches_numpy(plastics):
    wo, wi = directions(3000, 1)
    f, _ = plastics.eval(NAMES.index("pbrt"), wo, wi)
    np.testing.assert_allclose(f, np_pbrt_plastic(wo, wi, (0.5, 0.4, 0.3), (0.3, 0.2, 0.1), 0.2),
                               rtol=2e-3, atol=1e-6)
    # pbrt-v3's index order: the highlight's Fresnel is 1 past the critical angle
    assert fresnel_dielectric(np.cos(np.radians(45)), 1 / 1.5) == 1.0


@pytest.mark.parametrize("name", ["ggx", "beckmann", "smooth"])
def test_roughplastic_matches_numpy(plastics, name):
    wo, wi = directions(3000, 2)
    f, _ = plastics.eval(NAMES.index(name), wo, wi)
    np.testing.assert_allclose(f, np_roughplastic(wo, wi, CASES[name].params), rtol=3e-3,
                               atol=1e-6)


@pytest.mark.parametrize("name", ["ggx", "beckmann", "smooth"])
def test_roughplastic_matches_mitsuba(plastics, name):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    p = CASES[name].params
    d = {"type": "plastic" if p["alpha"] == 0 else "roughplastic",
         "diffuse_reflectance": {"type": "rgb", "value": list(p["Kd"])},
         "specular_reflectance": {"type": "rgb", "value": list(p["Ks"])},
         "int_ior": p["eta"], "ext_ior": 1.0, "nonlinear": bool(p.get("nonlinear"))}
    if p["alpha"] > 0:
        d.update(alpha=p["alpha"], distribution=p["distribution"])
    b = mi.load_dict(d)
    wo, wi = directions(400, 3)
    ref, ref_pdf = np.empty((len(wo), 3)), np.empty(len(wo))
    ctx = mi.BSDFContext()
    for j in range(len(wo)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wo[j])
        ref[j] = np.array(b.eval(ctx, si, mi.Vector3f(*wi[j]))) / wi[j, 2]
        ref_pdf[j] = b.pdf(ctx, si, mi.Vector3f(*wi[j]))
    f, pdf = plastics.eval(NAMES.index(name), wo, wi)
    # Mitsuba's internal reflectance of the smooth coating is a fit (0.1 %), its tables'
    # quadrature Gauss-Legendre over its visible normals: the values agree within 0.5 %, 1 %
    # for Beckmann, whose rational Smith G1 leaves its visible normals 0.2 % off unit mass
    np.testing.assert_allclose(f, ref, rtol=1e-2 if name == "beckmann" else 5e-3, atol=1e-6)
    if name != "beckmann":  # (Mitsuba samples Beckmann's visible normals, we D cos)
        np.testing.assert_allclose(pdf, ref_pdf, rtol=5e-3, atol=1e-6)


@pytest.mark.parametrize("name", ["white-smooth", "white-ggx", "white-pbrt", "ggx", "pbrt"])
@pytest.mark.parametrize("theta", [0.2, 0.9, 1.4])
def test_furnace(plastics, name, theta):
    """Mean sample weight = the quadrature of f cos (plus the delta lobe's F), <= 1; a white
    smooth coating over a white base keeps all the light (its diffuse part gives back 1 - F
    exactly, by the internal reflectance's reciprocity)."""
    mid = NAMES.index(name)
    wo = sph(theta, 0.4)
    mean, se, s = furnace(plastics, mid, wo)
    limit = 1.0 if name != "white-pbrt" else 1.0 + 1e-9
    if name != "white-pbrt":  # pbrt-v3's plastic adds its lobes: Kd = Ks = 1 exceeds 1
        assert (mean <= limit + 4 * se + 1e-6).all(), mean
    _, alb = integrate(plastics, mid, wo)
    if name in ("white-smooth", "smooth"):
        alb = alb + fresnel_dielectric(np.cos(theta), ETA) * np.asarray(CASES[name].params["Ks"])
    np.testing.assert_allclose(mean, alb, rtol=0.01, atol=5 * se.max())
    if name == "white-smooth":
        np.testing.assert_allclose(mean, 1.0, rtol=3e-3)


PLANE_PBRT = """LookAt 0 -3 2  0 0 0  0 0 1
Camera "perspective" "float fov" [ 45 ]
Sampler "random" "integer pixelsamples" [ 16 ]
Film "rgb" "integer xresolution" [ 32 ] "integer yresolution" [ 32 ]
WorldBegin
AttributeBegin
AreaLightSource "diffuse" "rgb L" [ 4 4 4 ]
Shape "trianglemesh" "point P" [ -1 -1 3  1 -1 3  1 1 3  -1 1 3 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
Material "plastic" "rgb Kd" [ 0.5 0.3 0.2 ] "rgb Ks" [ 0.4 0.4 0.4 ] "float roughness" [ 0.05 ]
Shape "trianglemesh" "point P" [ -4 -4 0  4 -4 0  4 4 0  -4 4 0 ] "integer indices" [ 0 1 2 0 2 3 ]
"""

PLANE_XML = """<scene version="3.0.0">
<integrator type="path"><integer name="max_depth" value="3"/></integrator>
<sensor type="perspective"><float name="fov" value="45"/>
<transform name="to_world"><lookat origin="0, -3, 2" target="0, 0, 0" up="0, 0, 1"/></transform>
<sampler type="independent"><integer name="sample_count" value="64"/></sampler>
<film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/>
<rfilter type="box"/></film></sensor>
<shape type="rectangle"><transform name="to_world"><rotate x="1" angle="180"/>
<translate z="3"/></transform>
<emitter type="area"><rgb name="radiance" value="4"/></emitter></shape>
<shape type="rectangle"><transform name="to_world"><scale value="4"/></transform>
{bsdf}</shape>
</scene>"""
BSDFS = {
    "plastic": '<bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.5, 0.3, 0.2"/>'
               '</bsdf>',
    "roughplastic": '<bsdf type="roughplastic"><float name="alpha" value="0.15"/>'
                    '<string name="distribution" value="ggx"/>'
                    '<rgb name="diffuse_reflectance" value="0.5, 0.3, 0.2"/></bsdf>',
    "roughplastic-beckmann": '<bsdf type="roughplastic"><float name="alpha" value="0.3"/>'
                             '<boolean name="nonlinear" value="true"/>'
                             '<rgb name="diffuse_reflectance" value="0.2, 0.5, 0.8"/></bsdf>',
}


def test_pbrt_plastic_loads_and_renders(tmp_path):
    path = tmp_path / "p.pbrt"
    path.write_text(PLANE_PBRT)
    s = load_scene(str(path))
    m = next(m for m in s.materials if m.kind == "plastic")
    assert m.params["Kd"] == (0.5, 0.3, 0.2) and m.params["Ks"] == (0.4, 0.4, 0.4)
    # pbrt-v3 remaps the roughness (RoughnessToAlpha of 0.05)
    x = math.log(0.05)
    alpha = 1.62142 + 0.819955 * x + 0.1734 * x * x + 0.0171201 * x ** 3 + 0.000640711 * x ** 4
    assert m.params["uroughness"] == pytest.approx(alpha)
    p = Pipeline(s)
    assert "MAT_PLASTIC" in p.dscene.defines and "MAT_ROUGHPLASTIC" not in p.dscene.defines
    img = p.render(RenderSettings(16, 3, (32, 32), 1)).image()
    assert np.isfinite(img).all() and img.mean() > 0


@pytest.mark.parametrize("name", list(BSDFS))
def test_mitsuba_plastics_match_mitsuba(tmp_path, name):
    """Our image of the file against Mitsuba 3's (path tracer, max_depth 3 = our depth 2):
    means within 2 %, away from the light (which neither sees: it faces up, away)."""
    path = tmp_path / "p.xml"
    path.write_text(PLANE_XML.format(bsdf=BSDFS[name]))
    s = load_scene(str(path))
    m = next(m for m in s.materials if m.kind == "roughplastic")
    assert m.params["nonlinear"] == ("nonlinear" in BSDFS[name])
    p = Pipeline(s)
    assert "MAT_MASK" not in p.dscene.defines  # (its roughness alpha is no alpha mask)
    ours = p.render(RenderSettings(256, 2, (32, 32), 1)).image()
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    ref = np.array(mi.render(mi.load_file(str(path)), spp=256, seed=1))
    assert ours.mean() == pytest.approx(ref.mean(), rel=0.02)
