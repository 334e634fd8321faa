"""The thin-lens camera (pbrt lensradius / focaldistance, Mitsuba thinlens): the plane in focus
stays sharp, a point off it spreads into the disk of radius R |1/F - 1/D| that geometric
optics gives, and the light reaching the image is the pinhole's."""
import math

import numpy as np
import pytest

from clcache import Pipeline, RenderSettings, load_scene
from clcache.scene.errors import SceneError

RES, FOV, DEPTH = 64, 30.0, 4.0
POINT = """LookAt 0 0 0  0 0 1  0 1 0
Camera "perspective" "float fov" [ {fov} ] {lens}
WorldBegin
AttributeBegin
Material "diffuse" "rgb reflectance" [ 0 0 0 ]
AreaLightSource "diffuse" "rgb L" [ 1 1 1 ]
Shape "trianglemesh" "point P" [ -0.05 -0.05 {d}  0.05 -0.05 {d}  0.05 0.05 {d}  -0.05 0.05 {d} ]
    "integer indices" [ 0 2 1 0 3 2 ]
AttributeEnd
"""


def render_point(tmp_path, lens: str, spp: int = 512) -> np.ndarray:
    path = tmp_path / "point.pbrt"
    path.write_text(POINT.format(fov=FOV, lens=lens, d=DEPTH))
    p = Pipeline(load_scene(str(path)))
    return p.render(RenderSettings(spp, 1, (RES, RES), 3)).image()[:, :, 0]


def spread(img) -> tuple[float, float]:
    """The energy and the radius of the disk whose second moment the image has (r^2 / 2 of
    a uniform disk of radius r), in pixels about the image's centre."""
    y, x = np.mgrid[0:RES, 0:RES] + 0.5
    r2 = (x - RES / 2) ** 2 + (y - RES / 2) ** 2
    return float(img.sum()), math.sqrt(2 * float((img * r2).sum() / img.sum()))


def test_thin_lens_blurs_by_geometric_optics(tmp_path):
    pin_e, pin_r = spread(render_point(tmp_path, ""))
    sharp_e, sharp_r = spread(render_point(
        tmp_path, f'"float lensradius" [ 0.3 ] "float focaldistance" [ {DEPTH} ]'))
    blur_e, blur_r = spread(render_point(
        tmp_path, '"float lensradius" [ 0.3 ] "float focaldistance" [ 2 ]'))
    # screen radius R |1/F - 1/D| at unit distance, a pixel 2 tan(fov/2) / RES of it; the
    # second moments add: the disk's over the pinhole image (the light's square, the pixels)
    disk = 0.3 * abs(1 / 2 - 1 / DEPTH) * RES / (2 * math.tan(math.radians(FOV / 2)))
    assert sharp_r == pytest.approx(pin_r, rel=0.05) and pin_r < 2.5, (sharp_r, pin_r)
    assert blur_r == pytest.approx(math.hypot(disk, pin_r), rel=0.04), (blur_r, disk, pin_r)
    # the same light reaches the image (about 5,000 samples hit the light: 1.4 % noise)
    assert sharp_e == pytest.approx(pin_e, rel=0.04) and blur_e == pytest.approx(pin_e, rel=0.05)


def test_loaders_read_the_lens(tmp_path):
    path = tmp_path / "c.xml"
    path.write_text("""<scene version="3.0.0">
<sensor type="thinlens"><float name="fov" value="40"/><float name="aperture_radius" value="0.2"/>
<float name="focus_distance" value="3"/></sensor>
<shape type="rectangle"><emitter type="area"><rgb name="radiance" value="1"/></emitter></shape>
</scene>""")
    cam = load_scene(str(path)).camera
    assert (cam.lens_radius, cam.focal_distance) == (0.2, 3.0)
    path.write_text(path.read_text().replace('<float name="aperture_radius" value="0.2"/>', ""))
    with pytest.raises(SceneError, match="aperture_radius is required"):
        load_scene(str(path))
    bad = tmp_path / "bad.pbrt"
    bad.write_text(POINT.format(fov=FOV, lens='"float lensradius" [ -1 ]', d=DEPTH))
    with pytest.raises(SceneError, match=r"bad.pbrt:2: .*lens radius must be"):
        load_scene(str(bad))
    assert load_scene(None).camera.lens_radius == 0.0  # a pinhole compiles no lens code
