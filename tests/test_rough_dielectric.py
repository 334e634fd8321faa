"""The rough dielectric (cl/render/bsdf.h: Walter et al. 2007, as pbrt-v4's DielectricBxDF and
Mitsuba 3's roughdielectric) against Mitsuba 3's own evaluation where mitsuba is installed, a
numpy model everywhere, generalized reciprocity, energy in the furnace, both loaders, and an
image against Mitsuba 3's. Sampling against the pdf (chi-square) is tests/test_bsdf.py's."""
import numpy as np
import pytest

from clcache import Pipeline, RenderSettings, load_scene
from clcache.render.microfacet import fresnel_dielectric
from clcache.scene.model import Material
from test_bsdf import IMPORTANCE, Bsdf, furnace, integrate, np_d, np_lambda, sph

CASES = [("ggx", 0.3, 1.5, None), ("beckmann", 0.1, 1.5, None), ("ggx", 0.25, 1.33, "separable"),
         ("beckmann", 0.4, 1.7, "separable"), ("ggx", 0.05, 1.5, None)]


@pytest.fixture(scope="module")
def glass(device):
    return Bsdf(device, [Material("g", "dielectric", params=dict(
        eta=eta, roughness=a, distribution=dist, **({"masking": m} if m else {})))
        for dist, a, eta, m in CASES])


def pairs(n, seed):
    rng = np.random.default_rng(seed)
    wo = sph(np.arccos(rng.uniform(-0.98, 0.98, n)), rng.uniform(0, 2 * np.pi, n))
    wi = sph(np.arccos(rng.uniform(-0.98, 0.98, n)), rng.uniform(0, 2 * np.pi, n))
    return wo, wi


def np_rough_dielectric(wo, wi, a, eta, beckmann, separable):
    """f (radiance) of the model, from wo's side: etap the index beyond relative to it."""
    s = np.sign(wo[:, 2:3])
    wo, wi = wo * [1, 1, 1] * np.where(s < 0, [1, 1, -1], [1, 1, 1]), \
        wi * np.where(s < 0, [1, 1, -1], [1, 1, 1])
    etap = np.where(s[:, 0] > 0, eta, 1 / eta)
    refl = wi[:, 2] > 0
    h = np.where(refl[:, None], wo + wi, wo + etap[:, None] * wi)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    h *= np.sign(h[:, 2:3])
    co, ci = (wo * h).sum(1), (wi * h).sum(1)
    fr = np.array([fresnel_dielectric(np.array(c), e) for c, e in zip(co, etap)])
    lo, li = np_lambda(wo, a, a, beckmann), np_lambda(wi, a, a, beckmann)
    g = 1 / ((1 + lo) * (1 + li)) if separable else 1 / (1 + lo + li)
    d = np_d(h, a, a, beckmann)
    den = (ci + co / etap) ** 2
    f = np.where(refl, fr * d * g / (4 * wo[:, 2] * np.abs(wi[:, 2])),
                 (1 - fr) * d * g * np.abs(ci) * co / (wo[:, 2] * np.abs(wi[:, 2]) * den * etap ** 2))
    ok = (co > 0) & np.where(refl, ci > 0, ci < 0)
    return np.where(ok, f, 0.0)


@pytest.mark.parametrize("k", range(len(CASES)))
def test_eval_matches_numpy(glass, k):
    dist, a, eta, masking = CASES[k]
    wo, wi = pairs(4000, k)
    f, _ = glass.eval(k, wo, wi)
    ref = np_rough_dielectric(wo, wi, a, eta, dist == "beckmann", masking == "separable")
    np.testing.assert_allclose(f[:, 0], ref, rtol=3e-3, atol=1e-5)
    same = wo[:, 2] * wi[:, 2] > 0
    assert (f[same, 0] > 0).sum() > 50 and (f[~same, 0] > 0).sum() > 50  # both lobes


@pytest.mark.parametrize("k", [2, 3])
def test_eval_matches_mitsuba(glass, k):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    dist, a, eta, _ = CASES[k]
    b = mi.load_dict({"type": "roughdielectric", "alpha": a, "distribution": dist,
                      "int_ior": eta, "ext_ior": 1.0})
    wo, wi = pairs(500, 10 + k)
    ctx = mi.BSDFContext()
    ref = np.empty(len(wo))
    for j in range(len(wo)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wo[j])
        ref[j] = b.eval(ctx, si, mi.Vector3f(*wi[j]))[0] / abs(wi[j, 2])
    f, _ = glass.eval(k, wo, wi)
    np.testing.assert_allclose(f[:, 0], ref, rtol=3e-3, atol=1e-5)


@pytest.mark.parametrize("k", range(len(CASES)))
def test_generalized_reciprocity(glass, k):
    """f(wi, wo) eta_o^2 = f(wo, wi) eta_i^2, eta of each direction's side (radiance)."""
    _, _, eta, _ = CASES[k]
    wo, wi = pairs(3000, 20 + k)
    f, _ = glass.eval(k, wo, wi)
    b, _ = glass.eval(k, wi, wo)
    n_o, n_i = np.where(wo[:, 2] > 0, 1.0, eta), np.where(wi[:, 2] > 0, 1.0, eta)
    # (atol: float32 at the critical angle, where one side sees total reflection)
    np.testing.assert_allclose(b[:, 0] * n_o ** 2, f[:, 0] * n_i ** 2, rtol=3e-3, atol=1e-4)


@pytest.mark.parametrize("k", range(len(CASES)))
@pytest.mark.parametrize("theta", [0.2, 1.0, 1.4, 2.0, 2.9])
def test_furnace(glass, k, theta):
    """Importance (no 1 / eta^2): the interface keeps at most all the light, and at low
    roughness near the normal loses little (only masking takes any); radiance: the mean
    sample weight is the quadrature of f |cos| from bsdf_eval over the whole sphere."""
    wo = sph(theta, 0.3)
    mean, se, _ = furnace(glass, k, wo, mode=IMPORTANCE)
    assert mean[0] <= 1 + 4 * se[0] + 1e-6, mean
    if CASES[k][1] <= 0.1 and (theta < 1.2 or theta > 2.5):
        assert mean[0] > 0.95, mean
    mean, se, _ = furnace(glass, k, wo)
    _, alb = integrate(glass, k, wo, 32)
    np.testing.assert_allclose(mean, alb, rtol=0.01, atol=5 * se.max())


PBRT = """LookAt 0 -4 3  0 0 0.5  0 0 1
Camera "perspective" "float fov" [ 40 ]
WorldBegin
AttributeBegin
AreaLightSource "diffuse" "rgb L" [ 5 5 5 ]
Shape "trianglemesh" "point P" [ -1 -1 4  1 -1 4  1 1 4  -1 1 4 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
Material "diffuse" "rgb reflectance" [ 0.6 0.6 0.6 ]
Shape "trianglemesh" "point P" [ -5 -5 0  5 -5 0  5 5 0  -5 5 0 ] "integer indices" [ 0 1 2 0 2 3 ]
{glass}
Shape "sphere" "float radius" [ 0.8 ]
"""


@pytest.mark.parametrize("glass, alpha", [
    ('Material "dielectric" "float roughness" [ 0.3 ]', 0.3 ** 0.5),  # v4: sqrt remap
    ('Material "dielectric" "float roughness" [ 0.2 ] "bool remaproughness" false', 0.2),
    ('Material "glass" "float uroughness" [ 0.1 ] "float vroughness" [ 0.1 ] '
     '"bool remaproughness" "false"', 0.1)])
def test_pbrt_rough_glass_loads_rough(tmp_path, glass, alpha):
    path = tmp_path / "g.pbrt"
    path.write_text(PBRT.format(glass=glass.replace('" [ 0.8 ]', '" [ 0.8 ]')).replace(
        "Shape \"sphere\"", "Translate 0 0 1\nShape \"sphere\""))
    s = load_scene(str(path))
    g = next(m for m in s.materials if m.kind == "dielectric")
    assert g.params["roughness"] == pytest.approx(alpha)
    p = Pipeline(s)
    assert "MAT_ROUGH_DIELECTRIC" in p.dscene.defines
    img = p.render(RenderSettings(4, 6, (24, 16), 1)).image()
    assert np.isfinite(img).all() and img.mean() > 0


XML = """<scene version="3.0.0">
<integrator type="path"><integer name="max_depth" value="9"/></integrator>
<sensor type="perspective"><float name="fov" value="40"/>
<transform name="to_world"><lookat origin="0, -4, 3" target="0, 0, 0.5" up="0, 0, 1"/></transform>
<film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="24"/>
<rfilter type="box"/></film></sensor>
<shape type="rectangle"><transform name="to_world"><rotate x="1" angle="180"/>
<translate z="4"/></transform><emitter type="area"><rgb name="radiance" value="5"/></emitter>
</shape>
<shape type="rectangle"><transform name="to_world"><scale value="5"/></transform>
<bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf></shape>
<shape type="cube"><transform name="to_world"><scale value="0.7"/><rotate z="1" angle="30"/>
<translate z="0.9"/></transform>
<bsdf type="roughdielectric"><float name="alpha" value="{alpha}"/>
<string name="distribution" value="{dist}"/></bsdf></shape>
</scene>"""


@pytest.mark.parametrize("dist, alpha", [("ggx", 0.3), ("beckmann", 0.15)])
def test_mitsuba_rough_glass_matches_mitsuba(tmp_path, dist, alpha):
    """A rough glass cube above a floor under a light: our image's mean within 2 % of Mitsuba
    3's on the file (its max_depth 9 is our depth 8)."""
    path = tmp_path / "g.xml"
    path.write_text(XML.format(alpha=alpha, dist=dist))
    s = load_scene(str(path))
    g = next(m for m in s.materials if m.kind == "dielectric")
    assert g.params["masking"] == "separable" and g.params["roughness"] == alpha
    ours = Pipeline(s).render(RenderSettings(256, 8, (32, 24), 1)).image()
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    ref = np.array(mi.render(mi.load_file(str(path)), spp=256, seed=1))
    assert ours.mean() == pytest.approx(ref.mean(), rel=0.02)
