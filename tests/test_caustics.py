"""The caustic cache (light -> mirrors, dielectrics or conductors -> diffuse photons, read at
every diffuse hit below the cut-off, and the emission and NEE the camera path finds through
such a chain from there left out): no light counts twice or goes missing (the image mean of a
glass sphere's, a rough metal's and a curtain-crossing caustic stays the path tracer's within
noise), and the caustic's noise falls."""
import numpy as np
import pytest

from clcache import CacheSettings, Pipeline, RenderSettings, load_scene

SCENE = """LookAt 0 -4 3  0 0 0.3  0 0 1
Camera "perspective" "float fov" [ 40 ]
WorldBegin
AttributeBegin
AreaLightSource "diffuse" "rgb L" [ 40 40 40 ]
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
Shape "trianglemesh" "point P" [ -0.3 -0.3 4  0.3 -0.3 4  0.3 0.3 4  -0.3 0.3 4 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
AttributeBegin
{material}
Translate 0 0 1
Shape "sphere" "float radius" [ 0.6 ]
AttributeEnd
{extra}
Material "diffuse" "rgb reflectance" [ 0.6 0.6 0.6 ]
Shape "trianglemesh" "point P" [ -5 -5 0  5 -5 0  5 5 0  -5 5 0 ] "integer indices" [ 0 1 2 0 2 3 ]
"""
CURTAIN = """AttributeBegin
Material "uber" "rgb Kd" [ 0.2 0.2 0.2 ] "rgb Ks" [ 0 0 0 ] "rgb opacity" [ 0.5 0.5 0.5 ]
Shape "trianglemesh" "point P" [ -2 -2 2.5  2 -2 2.5  2 2 2.5  -2 2 2.5 ] "integer indices" [ 0 1 2 0 2 3 ]
AttributeEnd"""
RES, DEPTH = (32, 24), 8


def pipeline(tmp_path, material, extra=""):
    path = tmp_path / "c.pbrt"
    path.write_text(SCENE.format(material=material, extra=extra))
    return Pipeline(load_scene(str(path)))


def caustic_settings(photons, schedule="fixed", glossy=True):
    # cut-off beyond the depth: the main cache is never read, only the caustic one
    return CacheSettings(cutoff=99, photons=0, photon_depth=1, gather="neighbours",
                         mode="full", schedule=schedule, pass_spp=16,
                         caustic_photons=photons, caustic_glossy=glossy)


@pytest.mark.parametrize("material, extra, glossy", [
    ('Material "dielectric" "float eta" [ 1.5 ]', "", False),
    ('Material "dielectric" "float eta" [ 1.5 ]', "", True),
    ('Material "conductor" "float roughness" [ 0.1 ]', "", True),
    ('Material "conductor" "float roughness" [ 0.1 ]', "", False),
    ('Material "dielectric" "float eta" [ 1.5 ]', CURTAIN, False)])
def test_no_light_counts_twice(tmp_path, material, extra, glossy):
    """(With delta chains alone the rough metal sphere has no caustic photons, and its light is
    the path tracer's.)"""
    p = pipeline(tmp_path, material, extra)
    pt = np.mean([p.render(RenderSettings(64, DEPTH, RES, s)).image().mean()
                  for s in range(1, 9)])
    cs = caustic_settings(200000, glossy=glossy)
    means = []
    for s in range(1, 5):
        cc = p.build_caustic_cache(cs, seed=s)
        rough = "conductor" in material and not glossy
        assert cc.caustic and (cc.photons_stored == 0 if rough else cc.photons_stored > 1000)
        means.append(p.render(RenderSettings(128, DEPTH, RES, 100 + s), caustic=cc)
                     .image().mean())
    assert np.mean(means) == pytest.approx(pt, rel=0.02)


CEILING = """LookAt 0 -6 3  0 0 0  0 0 1
Camera "perspective" "float fov" [ 50 ]
WorldBegin
AttributeBegin
AreaLightSource "diffuse" "rgb L" [ 20 20 20 ]
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
Shape "trianglemesh" "point P" [ -0.5 -0.5 3  0.5 -0.5 3  0.5 0.5 3  -0.5 0.5 3 ] "integer indices" [ 0 1 2 0 2 3 ]
AttributeEnd
AttributeBegin
Material "conductor" "float roughness" [ 0.2 ] "spectrum eta" "metal-Ag-eta" "spectrum k" "metal-Ag-k"
Shape "trianglemesh" "point P" [ -6 -6 5  6 -6 5  6 6 5  -6 6 5 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
Material "diffuse" "rgb reflectance" [ 0.6 0.6 0.6 ]
Shape "trianglemesh" "point P" [ -6 -6 0  6 -6 0  6 6 0  -6 6 0 ] "integer indices" [ 0 1 2 0 2 3 ]
"""


def test_a_glossy_ceilings_light_counts_once(tmp_path):
    """A light facing up at a rough silver ceiling: the floor sees only what the ceiling
    reflects, a glossy caustic; the chain's NEE at the ceiling is the caustic photons' (left
    out, it would count that light twice)."""
    path = tmp_path / "g.pbrt"
    path.write_text(CEILING)
    p = Pipeline(load_scene(str(path)))
    pt = np.mean([p.render(RenderSettings(64, 4, RES, s)).image().mean() for s in range(1, 5)])
    cc = p.build_caustic_cache(caustic_settings(400000, glossy=True), seed=2)
    got = p.render(RenderSettings(64, 4, RES, 9), caustic=cc).image().mean()
    assert got == pytest.approx(pt, rel=0.03)


def test_the_caustic_is_far_less_noisy(tmp_path):
    p = pipeline(tmp_path, 'Material "dielectric" "float eta" [ 1.5 ]')
    ref = np.mean([p.render(RenderSettings(512, DEPTH, RES, 50 + s)).image()
                   for s in range(2)], axis=0)
    cc = p.build_caustic_cache(caustic_settings(200000), seed=1)

    def rel(a):
        return float(((a - ref) ** 2 / (ref ** 2 + 1e-2)).mean())
    pt = rel(p.render(RenderSettings(32, DEPTH, RES, 7)).image())
    ca = rel(p.render(RenderSettings(32, DEPTH, RES, 7), caustic=cc).image())
    assert ca < pt / 4, (ca, pt)


def test_progressive_caustics_through_the_pipeline(tmp_path):
    from clcache.render.film import Film
    p = pipeline(tmp_path, 'Material "dielectric" "float eta" [ 1.5 ]')
    film = Film(*RES)
    log = p.render_passes(RenderSettings(64, DEPTH, RES, 3), caustic_settings(40000,
                                                                              "progressive"),
                          film)
    assert log.passes == 4 and log.caustic is not None and log.caustic.caustic
    pt = np.mean([p.render(RenderSettings(64, DEPTH, RES, s)).image().mean()
                  for s in range(1, 5)])
    assert film.image().mean() == pytest.approx(pt, rel=0.03)


def test_without_specular_surfaces_no_caustic_photon_is_traced(tmp_path):
    p = pipeline(tmp_path, 'Material "diffuse" "rgb reflectance" [ 0.5 0.5 0.5 ]')
    cc = p.build_caustic_cache(caustic_settings(10000), seed=1)
    assert cc.photons_stored == 0
