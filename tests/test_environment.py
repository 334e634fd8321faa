"""Image environments (pbrt-v3 infinite "mapname", Mitsuba envmap): the map's lookup in each
format's convention and orientation, next-event estimation by the map's luminance (a diffuse
floor's analytic irradiance, and the noise a small sun leaves), photons emitted from it, the
light selection's share, and the loaders' errors. The reference lookup is
clcache/render/environment.py's numpy env_radiance."""
import math

import numpy as np
import pytest

from clcache import CacheSettings, Pipeline, RenderSettings, load_scene
from clcache.core.images import write_exr
from clcache.render.environment import env_radiance, equal_area_to_square, square_to_equal_area
from clcache.scene.errors import SceneError
from clcache.scene.model import screen_scale

RHO = 0.5
FLOOR = """LookAt 0 0 5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 30 ]
WorldBegin
{light}
Material "diffuse" "rgb reflectance" [ {rho} {rho} {rho} ]
Shape "trianglemesh" "point P" [ -50 -50 0  50 -50 0  50 50 0  -50 50 0 ] "integer indices" [ 0 1 2 0 2 3 ]
"""


def sky(h=32, w=64, sun=True):
    img = np.full((h, w, 3), 0.2, np.float32)
    img[h * 5 // 8:, :, 2] = 0.8          # a blue lower half (map frame)
    img[:, w // 4:w // 4 + 2, 1] = 0.6    # a green meridian
    if sun:
        img[3:5, 10:12] = (400.0, 360.0, 300.0)
    return img


def write_scene(tmp_path, light, img, name="s.pbrt", body=FLOOR):
    write_exr(tmp_path / "sky.exr", img)
    path = tmp_path / name
    path.write_text(body.format(light=light, rho=RHO))
    return path


def upper_irradiance(buf, n=600):
    """E on a surface facing +z from the environment buffer, by quadrature of env_radiance."""
    t = (np.arange(n) + 0.5) / n * np.pi / 2
    ph = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * np.pi
    tt, pp = np.meshgrid(t, ph, indexing="ij")
    d = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], -1)
    L = env_radiance(buf, np.zeros(3), d.reshape(-1, 3))
    w = (np.cos(tt) * np.sin(tt)).reshape(-1, 1) * (np.pi / 2 / n) * (2 * np.pi / (2 * n))
    return (L * w).sum(axis=0)


@pytest.mark.parametrize("rotate, param", [("", "mapname"), ("Rotate -90 1 0 0\n", "mapname"),
                                           ("Rotate 70 0 0 1\n", "mapname"),
                                           ("Rotate 30 1 1 0\n", "filename")])
def test_floor_irradiance_and_sun_noise(tmp_path, rotate, param):
    """The floor's radiance is rho / pi E (NEE by the map with MIS against the BSDF), and a
    sun of 4 texels in 2048 leaves little noise (uniform directions gave a relative spread of
    about 1.5 per pixel at these samples, the map's sampling 0.1)."""
    light = f'AttributeBegin\n{rotate}LightSource "infinite" "string {param}" [ "sky.exr" ]' \
            f'\nAttributeEnd'
    img = sky() if param == "mapname" else sky(32, 32)  # (pbrt-v4: an equal-area square)
    p = Pipeline(load_scene(str(write_scene(tmp_path, light, img))))
    assert "LIGHT_ENVMAP" in p.dscene.defines
    want = RHO / math.pi * upper_irradiance(p.dscene.lights.env)
    imgs = [p.render(RenderSettings(256, 1, (16, 16), s)).image() for s in (1, 2, 3)]
    got = np.mean([i.reshape(-1, 3).mean(axis=0) for i in imgs], axis=0)
    np.testing.assert_allclose(got, want, rtol=6e-3)
    spread = np.mean([i[..., 0].std() / i[..., 0].mean() for i in imgs])
    assert spread < 0.12, spread


def test_photons_from_the_environment_give_its_irradiance(tmp_path):
    """Photons enter through the bounding sphere's disk facing a direction drawn from the map,
    with flux L pi R^2 / pdf: a floor's photon irradiance is the map's E (a 20 x 20 floor:
    2,000 photons in a kernel, 2 % noise)."""
    light = 'LightSource "infinite" "string mapname" [ "sky.exr" ]'
    body = FLOOR.replace("-50 -50 0  50 -50 0  50 50 0  -50 50 0", "-10 -10 0  10 -10 0  10 10 0  -10 10 0")
    p = Pipeline(load_scene(str(write_scene(tmp_path, light, sky(), body=body))))
    c = p.build_cache(CacheSettings(cutoff=0, photons=1000000, photon_depth=1, voxel=1.0,
                                    gather="neighbours"), seed=3)
    g = np.linspace(-6, 6, 4)
    pts = np.array([[x, y, 0.0] for x in g for y in g])
    got = c.lookup(pts, np.tile([0.0, 0, 1], (len(pts), 1)), (RHO,) * 3)
    want = RHO / math.pi * upper_irradiance(p.dscene.lights.env)
    np.testing.assert_allclose(got.mean(axis=0), want, rtol=0.025)
    np.testing.assert_allclose(got, np.tile(want, (len(pts), 1)), rtol=0.12)


def directions(n, camera, sub=4):
    """sub x sub world directions per pixel of a square image n x n from ``camera`` (its
    to_world's x to the image's right, y up, z forward, as the kernels' generate)."""
    sx, sy = screen_scale(camera.fov, n, n, camera.fov_axis)
    c = (np.arange(n * sub) + 0.5) / (n * sub) * 2 - 1
    x, y = np.meshgrid(c * sx, -c * sy)
    m = camera.to_world
    d = x[..., None] * m[:3, 0] + y[..., None] * m[:3, 1] + m[:3, 2]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_equal_area_mapping_round_trip_and_area():
    """pbrt-v4's square to sphere and back is the identity, and uniform square points are
    uniform directions (equal area: mean z 0, mean z^2 1/3, each octant 1/8)."""
    rng = np.random.default_rng(1)
    p = rng.random((200000, 2))
    d = square_to_equal_area(p)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(equal_area_to_square(d), p, atol=1e-9)
    assert abs(d[:, 2].mean()) < 0.005 and abs((d[:, 2] ** 2).mean() - 1 / 3) < 0.005
    octant = (d[:, 0] > 0) * 4 + (d[:, 1] > 0) * 2 + (d[:, 2] > 0)
    np.testing.assert_allclose(np.bincount(octant) / len(d), 1 / 8, atol=0.004)


@pytest.mark.parametrize("fmt", ["pbrt", "pbrt-rotated", "pbrt-v4", "mitsuba",
                                 "mitsuba-rotated"])
def test_the_map_seen_directly_in_each_format(tmp_path, fmt):
    """Camera rays that escape show the map as the format defines it: our image, pixel by
    pixel, against env_radiance averaged over each pixel (the loader's frame and layout)."""
    h, w = 16, 32  # red and blue turn with phi, green grows with theta: any turn shows
    u = 2 * np.pi * (np.arange(w) + 0.5)[None, :] / w
    img = np.zeros((h, w, 3), np.float32)
    img[..., 0] = 0.5 + 0.4 * np.cos(u)
    img[..., 1] = (np.arange(h) + 0.5)[:, None] / h
    img[..., 2] = 0.5 + 0.4 * np.sin(u)
    write_exr(tmp_path / "sky.exr", img)
    if fmt == "pbrt-v4":  # a square: the equal-area map (red, blue turn about its centre)
        c = np.linspace(-1, 1, w)
        img = np.zeros((w, w, 3), np.float32)
        img[..., 0], img[..., 1] = 0.5 + 0.4 * c[None, :], 0.5 + 0.4 * c[:, None]
        img[..., 2] = 0.5 + 0.4 * c[None, :] * c[:, None]
        write_exr(tmp_path / "sky.exr", img)
    if fmt.startswith("pbrt"):
        rot = "Rotate -90 1 0 0\n" if "rotated" in fmt else ""
        param = "filename" if fmt == "pbrt-v4" else "mapname"
        path = tmp_path / "d.pbrt"
        path.write_text('LookAt 0 0 0  0.3 1 0.4  0 0 1\nCamera "perspective" "float fov" [ 100 ]\n'
                        f'WorldBegin\nAttributeBegin\n{rot}LightSource "infinite" '
                        f'"string {param}" [ "sky.exr" ]\nAttributeEnd\n'
                        'Translate 0 0 -50\nShape "sphere" "float radius" [ 0.001 ]\n')
    else:
        rot = '<rotate x="1" angle="-90"/>' if "rotated" in fmt else ""
        path = tmp_path / "d.xml"
        path.write_text('<scene version="3.0.0"><sensor type="perspective">'
                        '<float name="fov" value="100"/><transform name="to_world">'
                        '<lookat origin="0, 0, 0" target="0.3, 1, 0.4" up="0, 0, 1"/></transform>'
                        '<film type="hdrfilm"><integer name="width" value="24"/>'
                        '<integer name="height" value="24"/><rfilter type="box"/></film>'
                        '</sensor><emitter type="envmap"><string name="filename" value="sky.exr"/>'
                        f'<transform name="to_world">{rot}</transform></emitter>'
                        '<shape type="sphere"><float name="radius" value="0.001"/>'
                        '<point name="center" x="0" y="0" z="-50"/></shape></scene>')
    s = load_scene(str(path))
    p = Pipeline(s)
    got = p.render(RenderSettings(64, 1, (24, 24), 1)).image()
    d = directions(24, s.camera)
    want = env_radiance(p.dscene.lights.env, np.zeros(3), d.reshape(-1, 3)
                        ).reshape(24, 4, 24, 4, 3).mean(axis=(1, 3))
    # (a pixel over the pole, where pbrt's rows wrap, or over a seam is a sample average of
    # a jump: let a few differ)
    off = np.abs(got - want) > 0.01 + 0.03 * want
    assert off.mean() < 0.01, np.argwhere(off)[:5]
    assert np.abs(got - want).mean() < 0.004
    assert np.ptp(got[..., 1]) > 0.3  # theta varies across the view


@pytest.mark.parametrize("rot", ["", '<rotate x="1" angle="-90"/><rotate y="1" angle="30"/>'])
def test_mitsuba_envmap_matches_mitsuba(tmp_path, rot):
    """The same file through Mitsuba 3: the map seen directly pixel by pixel (its frame and
    texel layout), and a diffuse plane lit by it (its sampling), means within 1 %."""
    h, w = 16, 32
    u = 2 * np.pi * (np.arange(w) + 0.5)[None, :] / w
    img = np.zeros((h, w, 3), np.float32)
    img[..., 0] = 0.5 + 0.4 * np.cos(u)
    img[..., 1] = (np.arange(h) + 0.5)[:, None] / h
    img[..., 2] = 0.5 + 0.4 * np.sin(u)
    img[2:4, 5:7] = (30.0, 25.0, 20.0)
    write_exr(tmp_path / "sky.exr", img)
    path = tmp_path / "e.xml"
    path.write_text(
        '<scene version="3.0.0"><integrator type="path"><integer name="max_depth" value="3"/>'
        '</integrator><sensor type="perspective"><float name="fov" value="90"/>'
        '<transform name="to_world"><lookat origin="0, 2, 0" target="0.5, 0, 1" up="0, 1, 0"/>'
        '</transform><film type="hdrfilm"><integer name="width" value="24"/>'
        '<integer name="height" value="24"/><rfilter type="box"/></film></sensor>'
        '<emitter type="envmap"><string name="filename" value="sky.exr"/><float name="scale" '
        f'value="1.5"/><transform name="to_world">{rot}</transform></emitter>'
        '<shape type="rectangle"><transform name="to_world"><scale value="3"/>'
        '<rotate x="1" angle="-90"/></transform><bsdf type="diffuse"/></shape></scene>')
    p = Pipeline(load_scene(str(path)))
    ours, seen = (p.render(RenderSettings(512, d, (24, 24), 1)).image() for d in (2, 0))
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    ref = np.array(mi.render(mi.load_file(str(path)), spp=512, seed=1))
    assert ours.mean() == pytest.approx(ref.mean(), rel=0.01)
    direct = mi.load_string(path.read_text().replace('name="max_depth" value="3"',
                                                     'name="max_depth" value="1"').replace(
        "sky.exr", str(tmp_path / "sky.exr")))
    ref_seen = np.array(mi.render(direct, spp=512, seed=1))
    sky_px = seen.mean(axis=2) > 0
    assert sky_px.mean() > 0.2
    # (pixels over the plane's edge or the sun's are averages of a jump: noise in both)
    off = np.abs(seen - ref_seen) > 0.01 + 0.03 * ref_seen
    assert off[sky_px].mean() < 0.05
    assert np.abs(seen - ref_seen)[sky_px].mean() < 0.01 * ref_seen[sky_px].mean()


def test_loader_errors_and_skips(tmp_path):
    path = tmp_path / "m.pbrt"
    path.write_text('WorldBegin\nLightSource "infinite" "string mapname" [ "none.exr" ]\n'
                    'Shape "sphere"\n')
    with pytest.raises(SceneError, match=rf"^{path}:2: .*none\.exr"):
        load_scene(str(path))
    s = load_scene(str(path), skip_missing=True)
    assert not s.infinite_lights and any("none.exr" in w for w in s.warnings)
    (tmp_path / "bad.exr").write_bytes(b"not an image")
    path.write_text('WorldBegin\nLightSource "infinite" "string mapname" [ "bad.exr" ]\n')
    with pytest.raises(SceneError, match=rf"^{path}:2: "):
        load_scene(str(path))
    write_exr(tmp_path / "neg.exr", np.full((4, 8, 3), -1.0, np.float32))
    path.write_text('WorldBegin\nLightSource "infinite" "string mapname" [ "neg.exr" ]\n')
    with pytest.raises(SceneError, match="negative"):
        load_scene(str(path))
    x = tmp_path / "e.xml"
    x.write_text('<scene version="3.0.0">\n<emitter type="envmap"/>\n</scene>')
    with pytest.raises(SceneError, match=rf"^{x}:2: .*filename"):
        load_scene(str(x))
