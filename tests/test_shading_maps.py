"""Bump and normal maps (pbrt "bumpmap"/"displacement", pbrt-v4 "normalmap", Mitsuba bumpmap
and normalmap): a white diffuse plane under a distant light shows pi L = E cos(l, n') for the
bent normal n', which these maps set analytically: a height ramp h = u of scale s over a plane
whose dp/du has length D tilts it by atan(s / D) (in the scene's units, whatever the device's
scale), a normal map by its encoded angle; and Mitsuba 3 renders the same files alike."""
import math

import numpy as np
import pytest

from clcache import Pipeline, RenderSettings, load_scene
from clcache.core.images import write_exr

XML = """<scene version="3.0.0">
<sensor type="perspective"><float name="fov" value="10"/><transform name="to_world">
<lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
<film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/>
<rfilter type="box"/></film></sensor>
<emitter type="directional"><vector name="direction" x="{dx}" y="0" z="{dz}"/>
<rgb name="irradiance" value="1"/></emitter>
<shape type="rectangle"><transform name="to_world"><scale value="{size}"/></transform>
{bsdf}</shape></scene>"""
DIFFUSE = '<bsdf type="diffuse"><rgb name="reflectance" value="1"/></bsdf>'
PBRT = """LookAt 0 0 5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 10 ]
WorldBegin
LightSource "distant" "point from" [ 0 0 0 ] "point to" [ {dx} 0 {dz} ] "rgb L" [ 1 1 1 ]
Texture "h" "float" "imagemap" "string filename" [ "ramp.exr" ]
{material}
Shape "trianglemesh" "point P" [ -{size} -{size} 0  {size} -{size} 0  {size} {size} 0  -{size} {size} 0 ]
  "point2 uv" [ 0 0 1 0 1 1 0 1 ] "integer indices" [ 0 1 2 0 2 3 ] {normals}
"""


def ramp(tmp_path, n=64):
    h = np.repeat(((np.arange(n) + 0.5) / n)[None, :], n, 0).astype(np.float32)
    write_exr(tmp_path / "ramp.exr", np.repeat(h[..., None], 3, 2))


def tilted_normals(tmp_path, deg):
    """A normal map of one normal tilted by deg towards -x (rgb = (n + 1) / 2)."""
    t = math.radians(deg)
    n = np.array([-math.sin(t), 0.0, math.cos(t)])
    write_exr(tmp_path / "n.exr", np.tile((0.5 * n + 0.5).astype(np.float32), (4, 4, 1)))


def shade(tmp_path, text, name, light_angle):
    """pi x the image mean with the light arriving from angle t towards -x in the xz plane."""
    path = tmp_path / name
    dx, dz = math.sin(light_angle), -math.cos(light_angle)
    path.write_text(text.format(dx=dx, dz=dz))
    p = Pipeline(load_scene(str(path)))
    return p, math.pi * p.render(RenderSettings(16, 1, (8, 8), 1)).image().mean()


@pytest.mark.parametrize("size, s", [(1.5, 1.0), (40.0, 30.0)])  # (the second: unit != 1)
def test_mitsuba_bump_ramp_tilts_the_normal(tmp_path, size, s):
    ramp(tmp_path)
    bsdf = ('<bsdf type="bumpmap"><texture type="bitmap" name="h"><string name="filename" '
            'value="ramp.exr"/><boolean name="raw" value="true"/></texture>'
            f'<float name="scale" value="{s}"/>{DIFFUSE}</bsdf>')
    tilt = math.atan(s / (2 * size))  # dp/du of the rectangle: its side, 2 size
    for t in (-0.5, 0.0, 0.6):
        p, got = shade(tmp_path, XML.replace("{bsdf}", bsdf).replace("{size}", str(size)),
                       "b.xml", t)
        assert "MAT_BUMP" in p.dscene.defines
        assert got == pytest.approx(math.cos(t - tilt), abs=3e-3), t


@pytest.mark.parametrize("normals", ["", '"normal N" [ 0 0 1  0 0 1  0 0 1  0 0 1 ]'])
def test_pbrt_bumpmap_ramp(tmp_path, normals):
    """pbrt: the height's derivative added to dp/du (its length 2 size here), or to a unit
    tangent where the mesh has normals (pbrt-v3's shading frame)."""
    ramp(tmp_path)
    size, s = 2.0, 1.0
    mat = f'Material "matte" "rgb Kd" [ 1 1 1 ] "texture bumpmap" "h"'
    text = PBRT.replace("{material}", mat).replace("{size}", str(size)).replace(
        "{normals}", normals).replace('"ramp.exr" ]', f'"ramp.exr" ] "float scale" [ {s} ]')
    tilt = math.atan(s / (2 * size) if not normals else s)
    for t in (-0.5, 0.6):
        _, got = shade(tmp_path, text, "b.pbrt", t)
        # pbrt's ramp: +u raises the surface, so the normal leans towards -x
        assert got == pytest.approx(math.cos(t - tilt), abs=3e-3), t


@pytest.mark.parametrize("fmt", ["mitsuba", "pbrt-v4"])
def test_normal_maps_tilt_by_their_angle(tmp_path, fmt):
    tilted_normals(tmp_path, 25)
    ramp(tmp_path)  # (the pbrt template declares it)
    tilt = math.radians(25)
    if fmt == "mitsuba":
        bsdf = ('<bsdf type="normalmap"><texture type="bitmap" name="normalmap"><string '
                'name="filename" value="n.exr"/><boolean name="raw" value="true"/></texture>'
                f'{DIFFUSE}</bsdf>')
        text, name = XML.replace("{bsdf}", bsdf).replace("{size}", "1.5"), "n.xml"
    else:
        mat = 'Material "diffuse" "rgb reflectance" [ 1 1 1 ] "string normalmap" "n.exr"'
        text = PBRT.replace("{material}", mat).replace("{size}", "2").replace("{normals}", "")
        name = "n.pbrt"
    for t in (-0.5, 0.6):
        p, got = shade(tmp_path, text, name, t)
        assert "MAT_NORMALMAP" in p.dscene.defines
        assert got == pytest.approx(math.cos(t - tilt), abs=3e-3), t


def test_plain_materials_compile_no_shading_maps(tmp_path):
    p, got = shade(tmp_path, XML.replace("{bsdf}", DIFFUSE).replace("{size}", "1"), "p.xml", 0.3)
    assert not {"MAT_BUMP", "MAT_NORMALMAP"} & set(p.dscene.defines)
    assert got == pytest.approx(math.cos(0.3), abs=3e-3)


@pytest.mark.parametrize("kind", ["bumpmap", "normalmap"])
def test_mitsuba_shading_maps_match_mitsuba(tmp_path, kind):
    """A sine height field (or its normals) on a rough conductor lit by an area light."""
    n = 64
    x = (np.arange(n) + 0.5) / n
    h = 0.5 + 0.5 * np.sin(2 * np.pi * 4 * x)[None, :] * np.cos(2 * np.pi * 3 * x)[:, None]
    write_exr(tmp_path / "h.exr", np.repeat(h[..., None], 3, 2).astype(np.float32))
    g = np.cos(2 * np.pi * 4 * x)[None, :] * np.ones((n, 1))
    v = np.stack([0.5 * g, np.zeros((n, n)), np.ones((n, n))], -1)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    write_exr(tmp_path / "n.exr", (0.5 * v + 0.5).astype(np.float32))
    inner = '<bsdf type="roughconductor"><float name="alpha" value="0.2"/></bsdf>'
    tex = ('<texture type="bitmap" name="{n}"><string name="filename" value="{f}"/><boolean '
           'name="raw" value="true"/></texture>')  # (Mitsuba names a normal map's texture)
    bsdf = (f'<bsdf type="bumpmap">{tex.format(f="h.exr", n="h")}<float name="scale" '
            f'value="0.05"/>{inner}</bsdf>' if kind == "bumpmap" else
            f'<bsdf type="normalmap">{tex.format(f="n.exr", n="normalmap")}{inner}</bsdf>')
    path = tmp_path / "s.xml"
    path.write_text(
        '<scene version="3.0.0"><integrator type="path"><integer name="max_depth" value="2"/>'
        '</integrator><sensor type="perspective"><float name="fov" value="40"/><transform '
        'name="to_world"><lookat origin="0, -3, 3" target="0, 0, 0" up="0, 0, 1"/></transform>'
        '<film type="hdrfilm"><integer name="width" value="32"/><integer name="height" '
        'value="32"/><rfilter type="box"/></film></sensor><shape type="rectangle"><transform '
        'name="to_world"><rotate x="1" angle="180"/><translate x="1" z="3"/></transform>'
        '<emitter type="area"><rgb name="radiance" value="5"/></emitter></shape>'
        f'<shape type="rectangle"><transform name="to_world"><scale value="1.5"/></transform>'
        f'{bsdf}</shape></scene>')
    ours = Pipeline(load_scene(str(path))).render(RenderSettings(256, 1, (32, 32), 1)).image()
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    ref = np.array(mi.render(mi.load_file(str(path)), spp=256, seed=1))
    assert ours.mean() == pytest.approx(ref.mean(), rel=0.01)
    assert np.corrcoef(ours.ravel(), ref.ravel())[0, 1] > 0.99
