"""The thin dielectric (pbrt-v4 thindielectric, Mitsuba thindielectric): a sheet whose internal
reflections sum to R' = R + T^2 R / (1 - R^2), 2R / (1 + R) for R = T - 1, with the rest passing
straight on: a light seen through it keeps its place and has 1 - R' of its radiance."""
import math

import numpy as np
import pytest

from clcache import Pipeline, RenderSettings, load_scene

SHEET = """LookAt 0 0 -10  0 0 0  0 1 0
Camera "perspective" "float fov" [ 5 ]
PixelFilter "box"
WorldBegin
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
AreaLightSource "diffuse" "rgb L" [ 1 1 1 ]
Shape "trianglemesh" "point P" [ -5 -5 2  5 -5 2  5 5 2  -5 5 2 ] "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
{sheet}
Shape "trianglemesh" "point P" [ -0.3 -5 0  5 -5 0  5 5 0  -0.3 5 0 ] "integer indices" [ 0 1 2 0 2 3 ]
"""


def fresnel(cos_i, eta):
    sin_t = math.sqrt(max(0.0, 1 - cos_i ** 2)) / eta
    cos_t = math.sqrt(1 - sin_t ** 2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs * rs + rp * rp)


@pytest.mark.parametrize("sheet", ['Material "thindielectric" "float eta" [ 1.5 ]',
                                   'Material "dielectric" "float eta" [ 1.5 ]'])
def test_a_light_through_a_thin_sheet(tmp_path, sheet):
    path = tmp_path / "s.pbrt"
    path.write_text(SHEET.format(sheet=sheet))
    p = Pipeline(load_scene(str(path)))
    img = p.render(RenderSettings(64, 4, (32, 16), 1)).image()[:, :, 0]
    # the sheet (world x > -0.3) covers the image's right part (image x is world x here)
    behind, clear = img[:, 20:].mean(), img[:, :8].mean()
    assert clear == pytest.approx(1.0, abs=1e-6)
    r = fresnel(math.cos(math.radians(1.0)), 1.5)  # the rays meet it within 2.5 degrees
    if "thin" in sheet:
        assert "MAT_THIN_DIELECTRIC" in p.dscene.defines
        assert behind == pytest.approx(1 - 2 * r / (1 + r), rel=5e-3)  # 0.923 (noise 0.2 %)
    else:  # one face of a solid: seen from inside, its radiance T L eta^2 (2.16)
        assert "MAT_THIN_DIELECTRIC" not in p.dscene.defines
        assert behind == pytest.approx((1 - r) * 1.5 ** 2, rel=5e-3)


def test_mitsuba_thindielectric_is_a_thin_dielectric(tmp_path):
    path = tmp_path / "t.xml"
    path.write_text("""<scene version="3.0.0"><bsdf type="thindielectric" id="g">
<float name="int_ior" value="1.5"/><float name="ext_ior" value="1"/></bsdf>
<shape type="rectangle"><ref id="g"/></shape>
<shape type="rectangle"><emitter type="area"><rgb name="radiance" value="1"/></emitter>
<transform name="to_world"><translate z="1"/></transform></shape></scene>""")
    s = load_scene(str(path))
    glass = next(m for m in s.materials if m.kind == "dielectric")
    assert glass.params == {"eta": 1.5, "thin": True}
    assert np.isfinite(Pipeline(s).render(RenderSettings(1, 3, (8, 8), 0)).image()).all()
