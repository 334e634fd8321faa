"""Point and spot lights (pbrt LightSource "point"/"spot", Mitsuba point/spot emitters):
next-event estimation and the photons they emit, against the analytic irradiance
E = I f(theta) cos / d^2 on a diffuse floor, for every falloff the formats define."""
import math

import numpy as np
import pytest

from clcache import CacheSettings, Pipeline, RenderSettings, load_scene
from clcache.scene.errors import SceneError

RHO, HEIGHT, I = 0.5, 2.0, 3.0
# a camera straight down at the floor; the light between them, facing down
FLOOR = """LookAt 0 0 6  0 0 0  0 1 0
Camera "perspective" "float fov" [ 60 ]
{head}WorldBegin
{light}
Material "diffuse" "rgb reflectance" [ {rho} {rho} {rho} ]
Shape "trianglemesh" "point P" [ -20 -20 0  20 -20 0  20 20 0  -20 20 0 ]
    "integer indices" [ 0 1 2 0 2 3 ]
"""
RES = 33


def floor_scene(tmp_path, light, head=""):
    path = tmp_path / "f.pbrt"
    path.write_text(FLOOR.format(light=light, rho=RHO, head=head))
    return load_scene(str(path))


def pixel_means(fn, sub=8):
    """fn averaged over each pixel's floor footprint (a box filter; the camera looks straight
    down from z 6 with pbrt's LookAt, whose image x runs along world -x here)."""
    t = math.tan(math.radians(30))
    c = (np.arange(RES * sub) + 0.5) / (RES * sub) * 2 - 1
    x, y = np.meshgrid(-c * t * 6, -c * t * 6)
    return fn(x, y).reshape(RES, sub, RES, sub).mean(axis=(1, 3))


def analytic(x, y, falloff):
    d2 = x ** 2 + y ** 2 + HEIGHT ** 2
    cos = HEIGHT / np.sqrt(d2)  # at the floor, and from the light's downward axis
    return RHO / math.pi * I * falloff(cos) * cos / d2


SPOT = 'AttributeBegin\nLightSource "spot" "rgb I" [ {i} {i} {i} ] "point from" [ 0 0 {h} ] ' \
       '"point to" [ 0 0 0 ] "float coneangle" [ 30 ] "float conedelta" [ 10 ]\nAttributeEnd'


def spot_falloff(v4):
    ct, cs = math.cos(math.radians(30)), math.cos(math.radians(20))

    def f(c):
        t = np.clip((c - ct) / (cs - ct), 0, 1)
        return t * t * (3 - 2 * t) if v4 else t ** 4
    return f


@pytest.mark.parametrize("kind", ["point", "spot-v3", "spot-v4"])
def test_point_and_spot_light_nee_matches_the_analytic_floor(tmp_path, kind):
    if kind == "point":
        light = f'LightSource "point" "rgb I" [ {I} {I} {I} ] "point from" [ 0 0 {HEIGHT} ]'
        f = lambda c: np.ones_like(c)  # noqa: E731
    else:
        light = SPOT.format(i=I, h=HEIGHT)
        if kind == "spot-v4":  # pbrt-v4's point3 marks the file as v4: its smoothstep falloff
            light = light.replace('"point from"', '"point3 from"').replace('"point to"',
                                                                           '"point3 to"')
        f = spot_falloff(kind == "spot-v4")
    scene = floor_scene(tmp_path, light, 'PixelFilter "box"\n')
    assert len(scene.point_lights) == 1 and scene.has_light
    p = Pipeline(scene)
    assert "LIGHT_POINTS" in p.features
    img = p.render(RenderSettings(1024, 1, (RES, RES), 1)).image()[:, :, 0]
    want = pixel_means(lambda x, y: analytic(x, y, f))
    # (pixels across the cone's edge vary steeply within: 1,024 jittered samples, 2 % noise)
    np.testing.assert_allclose(img, want, rtol=0.06, atol=3e-3 * want.max())
    assert img.sum() == pytest.approx(want.sum(), rel=0.005)


def test_photons_from_a_point_light_give_its_irradiance(tmp_path):
    scene = floor_scene(tmp_path, f'LightSource "point" "rgb I" [ {I} {I} {I} ] '
                                  f'"point from" [ 0 0 {HEIGHT} ]')
    p = Pipeline(scene)
    # h = 0.3: ~1,500 photons in a kernel at the peak (2.5 % noise), its blur ~1 % there
    c = p.build_cache(CacheSettings(cutoff=0, photons=1000000, photon_depth=1, voxel=0.6,
                                    gather="neighbours"), seed=2)
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0]])
    got = c.lookup(pts, np.tile([0.0, 0, 1], (3, 1)), (RHO,) * 3)[:, 0]
    want = analytic(pts[:, 0], pts[:, 1], lambda c: 1.0)
    np.testing.assert_allclose(got, want, rtol=0.06)
    spot = Pipeline(floor_scene(tmp_path, SPOT.format(i=I, h=HEIGHT)))
    cs = spot.build_cache(CacheSettings(cutoff=0, photons=300000, photon_depth=1, voxel=0.4,
                                        gather="neighbours"), seed=2)
    inner = np.array([[0.0, 0, 0], [0.5, 0, 0]])  # within the spot's full-intensity cone
    got = cs.lookup(inner, np.tile([0.0, 0, 1], (2, 1)), (RHO,) * 3)[:, 0]
    np.testing.assert_allclose(got, analytic(inner[:, 0], inner[:, 1], lambda c: 1.0),
                               rtol=0.06)
    # the photons whose direction meets the 40 x 40 floor: its solid angle from the light,
    # 4 asin(a^2 / (a^2 + d^2)) for half-side a at distance d, over the sphere's 4 pi
    omega = 4 * math.asin(20 ** 2 / (20 ** 2 + HEIGHT ** 2))
    assert c.photons_stored == pytest.approx(1000000 * omega / (4 * math.pi), rel=0.01)


def test_mitsuba_point_and_spot(tmp_path):
    path = tmp_path / "m.xml"
    path.write_text(f"""<scene version="3.0.0">
<emitter type="point"><point name="position" x="0" y="0" z="{HEIGHT}"/>
<rgb name="intensity" value="{I}"/></emitter>
<emitter type="spot"><transform name="to_world"><lookat origin="1,0,2" target="1,0,0"/>
</transform><float name="cutoff_angle" value="30"/><float name="beam_width" value="20"/></emitter>
<shape type="rectangle"><transform name="to_world"><scale value="20"/></transform></shape>
</scene>""")
    s = load_scene(str(path))
    pt, spot = s.point_lights
    assert pt.position == (0.0, 0.0, HEIGHT) and pt.intensity == (I, I, I)
    assert spot.falloff == "mitsuba" and np.allclose(spot.direction, (0, 0, -1))
    assert spot.cos_total == pytest.approx(math.cos(math.radians(30)))
    assert "LIGHT_POINTS" in Pipeline(s).features


def test_mitsuba_spot_falloff_is_linear_in_the_angle(tmp_path):
    from dataclasses import replace
    scene = floor_scene(tmp_path, SPOT.format(i=I, h=HEIGHT), 'PixelFilter "box"\n')
    scene.point_lights = [replace(scene.point_lights[0], falloff="mitsuba")]
    img = Pipeline(scene).render(RenderSettings(1024, 1, (RES, RES), 1)).image()[:, :, 0]
    at, a0 = math.radians(30), math.radians(20)
    want = pixel_means(lambda x, y: analytic(
        x, y, lambda c: np.clip((at - np.arccos(np.clip(c, -1, 1))) / (at - a0), 0, 1)))
    np.testing.assert_allclose(img, want, rtol=0.06, atol=3e-3 * want.max())


@pytest.mark.parametrize("light, message", [
    ('LightSource "point" "rgb I" [ -1 1 1 ]', "intensity must be"),
    ('LightSource "spot" "float coneangle" [ 30 ] "float conedelta" [ 40 ]', "conedelta"),
])
def test_bad_lights_name_file_and_line(tmp_path, light, message):
    with pytest.raises(SceneError, match=rf"f.pbrt:4: .*{message}"):
        floor_scene(tmp_path, light)


SUN = 'LightSource "distant" "rgb L" [ 2 2 2 ] "point from" [ 0 0 0 ] "point to" [ -1.7320508 0 -1 ]'
BLOCK = ('AttributeBegin\nMaterial "diffuse" "rgb reflectance" [ 0 0 0 ]\n'
         'Shape "trianglemesh" "point P" [ -0.5 -0.5 1  0.5 -0.5 1  0.5 0.5 1  -0.5 0.5 1 ]\n'
         '    "integer indices" [ 0 1 2 0 2 3 ]\nAttributeEnd')


def test_distant_light_lights_the_floor_at_its_angle_and_casts_shadows(tmp_path):
    """The sun at 60 degrees from the zenith (irradiance 2 facing it: 2 cos 60 = 1 on the
    floor): rho/pi everywhere but in the shadow of a 1 x 1 square at height 1, which falls
    tan 60 = 1.73 beyond it, away from the sun (-x is towards where the light travels)."""
    scene = floor_scene(tmp_path, SUN + "\n" + BLOCK, 'PixelFilter "box"\n')
    assert len(scene.distant_lights) == 1
    p = Pipeline(scene)
    assert "LIGHT_DISTANT" in p.features and "LIGHT_POINTS" not in p.features
    img = p.render(RenderSettings(256, 1, (RES, RES), 1)).image()[:, :, 0]
    lit = pixel_means(lambda x, y: np.where((np.abs(x + math.sqrt(3)) < 0.5) &
                                            (np.abs(y) < 0.5), 0.0, RHO / math.pi * 1.0))
    block = pixel_means(lambda x, y: ((np.abs(x) < 0.5 * 6 / 5) &  # the block, seen from z 6
                                      (np.abs(y) < 0.5 * 6 / 5)).astype(float))
    clear = block == 0
    # (pixels the shadow's edge crosses: 256 jittered samples, noise <= 0.005)
    np.testing.assert_allclose(img[clear], lit[clear], rtol=0.03, atol=0.02)
    assert img[(lit == 0) & clear].max() == 0  # the shadow: the shadow rays reach the sun
    # the photons leave a disk of the scene's bounding radius (28.6 here): 2M of them put ~600
    # in a kernel of radius 0.5 on the floor (4 % noise)
    c = p.build_cache(CacheSettings(cutoff=0, photons=2000000, photon_depth=1, voxel=1.0,
                                    gather="neighbours"), seed=1)
    pts = np.array([[2.0, 1.0, 0.0], [-4.0, 3.0, 0.0]])  # lit floor, clear of the shadow
    got = c.lookup(pts, np.tile([0.0, 0, 1], (2, 1)), (RHO,) * 3)[:, 0]
    np.testing.assert_allclose(got, RHO / math.pi, rtol=0.08)  # photons carry E cos 60 too


def test_mitsuba_directional(tmp_path):
    path = tmp_path / "d.xml"
    path.write_text("""<scene version="3.0.0">
<emitter type="directional"><vector name="direction" x="0" y="0" z="-2"/>
<rgb name="irradiance" value="3"/></emitter>
<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>
<shape type="rectangle"/></scene>""")
    s = load_scene(str(path))
    (d,), (e,) = s.distant_lights, s.infinite_lights
    assert d.direction == (0.0, 0.0, -1.0) and d.irradiance == (3.0, 3.0, 3.0)
    assert e.radiance == (0.5, 0.5, 0.5)


def test_constant_environment_on_a_convex_object_is_rho_l(tmp_path):
    """A diffuse sphere (rho 0.5) under a constant environment L = 2: convex, so it sees only
    the environment: its irradiance is pi L and it leaves rho L = 1 everywhere; the background
    is L. NEE and the escaped BSDF rays share the light by MIS: both strategies are in play."""
    path = tmp_path / "env.pbrt"
    path.write_text("""LookAt 0 0 -4  0 0 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
WorldBegin
LightSource "infinite" "rgb L" [ 2 2 2 ]
Material "diffuse" "rgb reflectance" [ 0.5 0.5 0.5 ]
Shape "sphere" "float radius" [ 1 ]
""")
    scene = load_scene(str(path))
    p = Pipeline(scene)
    assert "LIGHT_INFINITE" in p.features and len(scene.infinite_lights) == 1
    img = p.render(RenderSettings(64, 3, (32, 32), 1)).image()[:, :, 0]
    assert img[0, 0] == pytest.approx(2.0) and img[16, 16] == pytest.approx(1.0, rel=0.1)
    y, x = np.mgrid[0:32, 0:32] + 0.5
    inner = np.hypot(x - 16, y - 16) < 9  # the sphere's disk is ~11 pixels in radius
    assert img[inner].mean() == pytest.approx(1.0, rel=0.01)
    c = p.build_cache(CacheSettings(cutoff=0, photons=400000, photon_depth=1, voxel=0.5,
                                    gather="neighbours"), seed=3)
    pts = np.array([[0.0, 0, -1], [1.0, 0, 0], [0, 1.0, 0]])  # on the sphere
    got = c.lookup(pts, pts, (0.5,) * 3)[:, 0]  # (the kernel blurs the curved surface a bit)
    np.testing.assert_allclose(got, 1.0, rtol=0.08)
