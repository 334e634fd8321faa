"""Shadow rays through surfaces that let light straight through in part (pbrt-v3 uber's
opacity): a light above a floor with a black sheet of opacity op between them lights the floor
with exactly (1 - op) of its light, which next-event estimation now finds through the sheet
(before, only a BSDF sample could, and the floor was noisy); the sheet counts as a scattering
event, as the BSDF's pass-through lobe does, so depth 1 leaves the floor dark."""
import numpy as np
import pytest

from clcache import Pipeline, RenderSettings, load_scene

FLOOR = """LookAt 0 0 -0.5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 90 ]
PixelFilter "box"
WorldBegin
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
AreaLightSource "diffuse" "rgb L" [ 1 1 1 ]
Shape "trianglemesh" "point P" [ -1 -1 -2  1 -1 -2  1 1 -2  -1 1 -2 ] "integer indices" [ 0 1 2 0 2 3 ]
AttributeEnd
{sheet}
Material "diffuse" "rgb reflectance" [ 0.5 0.5 0.5 ]
Shape "trianglemesh" "point P" [ -5 -5 0  5 -5 0  5 5 0  -5 5 0 ] "integer indices" [ 0 2 1 0 3 2 ]
"""
SHEET = """AttributeBegin
Material "uber" "rgb Kd" [ 0 0 0 ] "rgb Ks" [ 0 0 0 ] "rgb opacity" [ {op} ]
Shape "trianglemesh" "point P" [ -5 -5 -1  5 -5 -1  5 5 -1  -5 5 -1 ] "integer indices" [ 0 1 2 0 2 3 ]
AttributeEnd"""


def render(tmp_path, sheet, spp, depth=4, name="s"):
    path = tmp_path / f"{name}.pbrt"
    path.write_text(FLOOR.format(sheet=sheet))
    p = Pipeline(load_scene(str(path)))
    return p, p.render(RenderSettings(spp, depth, (24, 24), 1)).image()


def test_shadow_rays_pass_through_with_the_transmittance(tmp_path):
    _, clear = render(tmp_path, "", 16, name="clear")
    p, img = render(tmp_path, SHEET.format(op="0.25 0.5 0.75"), 16)
    assert "MAT_PASS_THROUGH" in p.dscene.defines
    ratio = (img / clear).reshape(-1, 3)
    # the mean: no double counting between NEE through the sheet and the BSDF's path
    # through it (their MIS goes on past it), and the transmittance per channel
    assert ratio.mean(axis=0) == pytest.approx([0.75, 0.5, 0.25], rel=0.01)
    # the noise: NEE reaches the light (only BSDF samples did: 0.47 of the mean per pixel)
    assert (ratio.std(axis=0) / ratio.mean(axis=0)).max() < 0.05


def test_the_sheet_is_a_scattering_event(tmp_path):
    _, img = render(tmp_path, SHEET.format(op="0.5 0.5 0.5"), 4, depth=1)
    assert img.max() == 0.0  # depth 1: the light passed the sheet, one event more
    _, img = render(tmp_path, SHEET.format(op="0.5 0.5 0.5"), 4, depth=2)
    assert img.min() > 0.0


def test_only_scenes_with_pass_through_compile_it(tmp_path):
    p, _ = render(tmp_path, SHEET.format(op="1 1 1"), 1)
    assert "MAT_PASS_THROUGH" not in p.dscene.defines


SLAB = """AttributeBegin
{material}
Shape "trianglemesh" "point P" [ -5 -5 -1  5 -5 -1  5 5 -1  -5 5 -1 ] "integer indices" [ 0 1 2 0 2 3 ]
Shape "trianglemesh" "point P" [ -5 -5 -1.3  5 -5 -1.3  5 5 -1.3  -5 5 -1.3 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd"""


def test_uber_with_kr_and_kt_one_is_glass(tmp_path):
    """pbrt-v3's uber with Kr = Kt = 1 and opacity 1 is its glass (FresnelSpecular is Kr F
    plus Kt (1 - F) with the same Fresnel): a slab of either lights the floor alike, with
    the light found through it by BSDF sampling alone (refraction bends: no shadow ray
    passes)."""
    glass = 'Material "glass" "float eta" [ 1.5 ]'
    uber = ('Material "uber" "rgb Kd" [ 0 0 0 ] "rgb Ks" [ 0 0 0 ] "rgb Kr" [ 1 1 1 ] '
            '"rgb Kt" [ 1 1 1 ] "float eta" [ 1.5 ]')
    half = ('Material "uber" "rgb Kd" [ 0 0 0 ] "rgb Ks" [ 0 0 0 ] "rgb Kr" [ 0 0 0 ] '
            '"rgb Kt" [ 0.5 0.5 0.5 ] "float eta" [ 1.5 ]')
    imgs = [render(tmp_path, SLAB.format(material=m), 256, depth=8, name=n)[1].mean()
            for n, m in (("glass", glass), ("uber", uber), ("half", half))]
    assert imgs[0] > 0.05
    assert imgs[1] == pytest.approx(imgs[0], rel=0.04)  # (1.2 % noise per image)
    # Kt 0.5, Kr 0: light crosses the slab's two faces once each: a quarter of glass's
    # straight-through part, and none of what glass reflects inside the slab
    assert 0.2 * imgs[0] < imgs[2] < 0.25 * imgs[0]
