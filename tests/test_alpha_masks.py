"""Alpha masks (pbrt shape "alpha", Mitsuba's mask BSDF): a black sheet of opacity alpha
between a light and a floor, seen from above, leaves the floor (1 - alpha) of its light and
lets the camera see it through (1 - alpha) of the sheet: (1 - alpha)^2 of the clear image, at
depth 1 (a mask's hole is no scattering event, as in pbrt-v4); shadow rays pass it (little
noise), photons pass it, and Mitsuba 3 agrees on the same file."""
import math

import numpy as np
import pytest

from clcache import CacheSettings, Pipeline, RenderSettings, load_scene

SCENE = """LookAt 0 0 3  0 0 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
PixelFilter "box"
WorldBegin
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
AreaLightSource "diffuse" "rgb L" [ 4 4 4 ]
Shape "trianglemesh" "point P" [ -1 -1 4  1 -1 4  1 1 4  -1 1 4 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
{texture}
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
Shape "trianglemesh" "point P" [ -9 -9 1  9 -9 1  9 9 1  -9 9 1 ] "integer indices" [ 0 1 2 0 2 3 ]
  "point2 uv" [ 0 0 1 0 1 1 0 1 ] {alpha}
AttributeEnd
Material "diffuse" "rgb reflectance" [ 0.5 0.5 0.5 ]
Shape "trianglemesh" "point P" [ -9 -9 0  9 -9 0  9 9 0  -9 9 0 ] "integer indices" [ 0 1 2 0 2 3 ]
"""


def render(tmp_path, alpha, spp=64, depth=1, texture="", name="s"):
    path = tmp_path / f"{name}.pbrt"
    path.write_text(SCENE.format(alpha=alpha, texture=texture))
    p = Pipeline(load_scene(str(path)))
    return p, p.render(RenderSettings(spp, depth, (16, 16), 1)).image()


def clear_image(tmp_path, spp=64):
    path = tmp_path / "clear.pbrt"
    text = SCENE.format(alpha="", texture="")
    start = text.index("AttributeBegin\nMaterial \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\nShape")
    path.write_text(text[:start] + text[text.index("AttributeEnd", start) + 12:])
    return Pipeline(load_scene(str(path))).render(RenderSettings(spp, 1, (16, 16), 1)).image()


def test_a_constant_mask_passes_one_minus_alpha_both_ways_at_depth_one(tmp_path):
    clear = clear_image(tmp_path)
    p, img = render(tmp_path, '"float alpha" [ 0.3 ]')
    assert {"MAT_MASK", "MAT_PASS_THROUGH"} <= set(p.dscene.defines)
    ratio = img / clear
    assert ratio.mean() == pytest.approx(0.7 ** 2, rel=0.02)
    # the floor's NEE reaches the light through the sheet: the noise is the camera's own
    # pass-or-stop choice (a binomial 0.7 at 64 spp: 7 %), not a BSDF sample's luck
    assert ratio.std() / ratio.mean() < 0.12


def test_an_opaque_alpha_compiles_no_mask(tmp_path):
    p, img = render(tmp_path, '"float alpha" [ 1 ]', spp=1)
    assert "MAT_MASK" not in p.dscene.defines and img.max() == 0  # the black sheet


def test_a_textured_mask(tmp_path):
    """A fine checkerboard of alpha 0 and 1: half the light, half the view."""
    tex = ('Texture "holes" "float" "checkerboard" "float uscale" [ 64 ] "float vscale" [ 64 ]'
           ' "float tex1" [ 0 ] "float tex2" [ 1 ]')
    clear = clear_image(tmp_path, 256)
    _, img = render(tmp_path, '"texture alpha" "holes"', spp=256, texture=tex)
    assert (img / clear).mean() == pytest.approx(0.25, rel=0.05)


def test_photons_pass_the_mask(tmp_path):
    """The floor's photon irradiance below the sheet is 0.7 of the light's E there (E by
    quadrature over the square light: L h^2 / d^4 over its area)."""
    p, _ = render(tmp_path, '"float alpha" [ 0.3 ]', spp=1)
    c = p.build_cache(CacheSettings(cutoff=0, photons=1000000, photon_depth=2, voxel=0.6,
                                    gather="neighbours"), seed=1)
    pts = np.array([[0.0, 0, 0], [0.3, 0.2, 0], [-0.4, 0.1, 0]])
    got = c.lookup(pts, np.tile([0.0, 0, 1], (3, 1)), (0.5,) * 3)[:, 0]
    x = (np.arange(400) + 0.5) / 400 * 2 - 1
    X, Y = np.meshgrid(x, x)
    e = np.array([(4 * 16 / ((X - px) ** 2 + (Y - py) ** 2 + 16) ** 2).mean() * 4
                  for px, py, _ in pts])
    want = 0.7 * 0.5 / math.pi * e
    assert got.mean() == pytest.approx(want.mean(), rel=0.04)
    np.testing.assert_allclose(got, want, rtol=0.1)


XML = """<scene version="3.0.0">
<integrator type="path"><integer name="max_depth" value="4"/></integrator>
<sensor type="perspective"><float name="fov" value="40"/>
<transform name="to_world"><lookat origin="0, 0, 3" target="0, 0, 0" up="0, 1, 0"/></transform>
<film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
<rfilter type="box"/></film></sensor>
<shape type="rectangle"><transform name="to_world"><rotate x="1" angle="180"/>
<translate z="4"/></transform><emitter type="area"><rgb name="radiance" value="4"/></emitter>
</shape>
<shape type="rectangle"><transform name="to_world"><scale value="9"/><translate z="1"/>
</transform><bsdf type="mask"><float name="opacity" value="0.3"/>
<bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf></bsdf></shape>
<shape type="rectangle"><transform name="to_world"><scale value="9"/></transform>
<bsdf type="diffuse"/></shape>
</scene>"""


def test_mitsuba_mask_matches_mitsuba(tmp_path):
    path = tmp_path / "m.xml"
    path.write_text(XML)
    s = load_scene(str(path))
    sheet = next(m for m in s.materials if "mask" in m.params)
    assert sheet.params["mask"] == pytest.approx(0.3)
    ours = Pipeline(s).render(RenderSettings(512, 3, (16, 16), 1)).image()
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    ref = np.array(mi.render(mi.load_file(str(path)), spp=512, seed=1))
    assert ours.mean() == pytest.approx(ref.mean(), rel=0.02)
