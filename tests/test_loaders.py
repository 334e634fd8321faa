"""Scene loaders: pbrt-v3/v4 and Mitsuba 3 XML, on small synthetic files and the shared scenes."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from clcache.scene.model import screen_scale
from clcache.scene import SceneError, Texture, load_scene
from clcache.scene.meshes import rotate, scale, translate
from clcache.scene.model import look_at
from clcache.scene.pbrt import roughness_to_alpha_v3
from clcache.scene.pbrt_syntax import tokenize

from conftest import shared_scene

QUAD = ('Shape "trianglemesh" "integer indices" [0 1 2 0 2 3] '
        '"point P" [0 0 0  1 0 0  1 1 0  0 1 0]')           # winding normal +z


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def pbrt(tmp_path: Path, body: str, header: str = "", name: str = "scene.pbrt", **kw):
    p = write(tmp_path, name, header + "\nWorldBegin\n" + body + "\nWorldEnd\n")
    return load_scene(str(p), **kw)


def face_normals(s, mask=None):
    f = s.faces if mask is None else s.faces[mask]
    v = s.vertices
    g = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return g / np.linalg.norm(g, axis=1)[:, None]


def write_ply(path: Path, verts, faces, normals=None, uv=None):
    props = ["property float x", "property float y", "property float z"]
    if normals is not None:
        props += ["property float nx", "property float ny", "property float nz"]
    if uv is not None:
        props += ["property float u", "property float v"]
    lines = ["ply", "format ascii 1.0", f"element vertex {len(verts)}", *props,
             f"element face {len(faces)}", "property list uchar int vertex_indices",
             "end_header"]
    for i, v in enumerate(verts):
        row = list(v) + (list(normals[i]) if normals is not None else []) + \
            (list(uv[i]) if uv is not None else [])
        lines.append(" ".join(f"{x:g}" for x in row))
    for f in faces:
        lines.append(" ".join(str(x) for x in [len(f), *f]))
    path.write_text("\n".join(lines) + "\n")


def write_png(path: Path, rgb=(255, 0, 0)):
    import OpenImageIO as oiio
    px = np.zeros((2, 2, 3), np.uint8)
    px[:] = rgb
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(2, 2, 3, oiio.UINT8))
    out.write_image(px)
    out.close()


# ---------------------------------------------------------------------------------------------
# pbrt: tokenizer and errors

def test_tokenizer_keeps_file_and_line():
    text = ('# comment "not a string"\nLookAt 0 0 0\n  0 0 1 # tail\n0 1 0\n'
            'Shape "trianglemesh" "point P" [ 1 -2.5e-1\n 3 ]\n"a \\"quoted\\" name"')
    toks = tokenize(text, "f.pbrt")
    assert [(t.kind, t.line) for t in toks[:2]] == [("id", 2), ("num", 2)]
    assert toks[4].value == 0 and toks[4].line == 3
    shape = next(t for t in toks if t.value == "trianglemesh")
    assert shape.kind == "str" and shape.line == 5 and shape.where == "f.pbrt:5"
    br = [t for t in toks if t.kind in "[]"]
    assert [t.line for t in br] == [5, 6]
    nums = [t.value for t in toks if t.kind == "num"]
    assert nums[-3:] == [1.0, -0.25, 3.0]
    assert toks[-1].value == 'a "quoted" name' and toks[-1].line == 7


def test_unterminated_string_names_file_and_line():
    with pytest.raises(SceneError, match=r"^x\.pbrt:2: unterminated string"):
        tokenize('WorldBegin\nShape "trianglemesh\n', "x.pbrt")


@pytest.mark.parametrize("body, line, what", [
    ("WorldBegin\nFooBar 1 2\n", 2, "unknown directive 'FooBar'"),
    ("WorldBegin\n1 2 3\n", 2, "expected a directive"),
    ("WorldBegin\nShape \"trianglemesh\" \"point P\" [ 0 0 0\nAttributeEnd\n", 3,
     "unterminated value list"),
    ("WorldBegin\nTranslate 1 2\nShape", 3, "expected 3 numbers"),
    ("WorldBegin\n\nAttributeEnd\n", 3, "AttributeEnd without a matching AttributeBegin"),
    ("WorldBegin\n" + QUAD.replace("[0 1 2 0 2 3]", "[0 1 2 0 2 7]") + "\n", 2,
     "index out of range"),
    ("WorldBegin\nNamedMaterial \"nope\"\n", 2, "no material named 'nope'"),
])
def test_malformed_pbrt_errors_name_file_and_line(tmp_path, body, line, what):
    p = write(tmp_path, "bad.pbrt", body)
    with pytest.raises(SceneError) as e:
        load_scene(str(p))
    msg = str(e.value)
    assert msg.startswith(f"{p}:{line}: "), msg
    assert what in msg


LIGHT = 'AttributeBegin\nAreaLightSource "diffuse" "rgb L" [ {} ]\n' + QUAD + '\nAttributeEnd\n'


@pytest.mark.parametrize("body, line, what", [
    (LIGHT.format("nan 1 1"), 3, "'nan' is not a finite number"),
    (LIGHT.format("1 inf 1"), 3, "'inf' is not a finite number"),
    (LIGHT.format("1 1 1e999"), 3, "'1e999' is not a finite number"),
    (LIGHT.format("-1 1 1"), 3, "radiance must be three finite numbers >= 0"),
    (LIGHT.format("1e39 1 1"), 3, "below float32's 3.403e+38"),
    (LIGHT.replace('"rgb L" [ {} ]', '"rgb L" [ 1 1 1 ] "float scale" -2'), 3,
     "radiance must be three finite numbers >= 0"),
])
def test_nonfinite_or_negative_light_names_file_and_line(tmp_path, body, line, what):
    """NaN, Inf and negative light reached the image (NaN or negative pixels, with a
    misleading 'no emitter with positive power' warning): each is an error where it is set."""
    p = write(tmp_path, "light.pbrt", "WorldBegin\n" + body)
    with pytest.raises(SceneError) as e:
        load_scene(str(p))
    assert str(e.value).startswith(f"{p}:{line}: ") and what in str(e.value), str(e.value)


def test_zero_pixelsamples_names_file_and_line(tmp_path):
    p = write(tmp_path, "s.pbrt", 'Sampler "halton" "integer pixelsamples" [ 0 ]\nWorldBegin\n'
                                  + QUAD + "\n")
    with pytest.raises(SceneError, match=rf'^{p}:1: Sampler "halton": the sample count must be'):
        load_scene(str(p))


def test_negative_maxdepth_names_file_and_line(tmp_path):
    p = write(tmp_path, "d.pbrt", 'Integrator "path" "integer maxdepth" [ -3 ]\nWorldBegin\n'
                                  + QUAD + "\n")
    with pytest.raises(SceneError, match=rf'^{p}:1: Integrator "path": "maxdepth" must be in \[0, '):
        load_scene(str(p))


@pytest.mark.parametrize("fov", ["0", "180", "-10", "400"])
def test_camera_fov_outside_0_180_is_an_error(tmp_path, fov):
    p = write(tmp_path, "cam.pbrt", f'Camera "perspective" "float fov" [ {fov} ]\n'
                                    "WorldBegin\n" + QUAD + "\n")
    with pytest.raises(SceneError, match=rf"^{p}:1: .*fov must be in \(0, 180\) degrees"):
        load_scene(str(p))


@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")  # trimesh
def test_nonfinite_texture_coordinate_in_a_mesh_file_names_it(tmp_path):
    """An Inf uv made every texture lookup there NaN (its filter weights are inf - inf)."""
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    write_ply(tmp_path / "m.ply", verts, [[0, 1, 2]], uv=np.array([[0, 0], [1, 0], [0.5, np.inf]]))
    with pytest.raises(SceneError, match=r"scene\.pbrt:3: .*vertex 2 has a non-finite texture "
                                         r"coordinate \[0\.5, inf\]"):
        pbrt(tmp_path, 'Shape "plymesh" "string filename" "m.ply"')


def test_missing_mesh_is_an_error_unless_skipped(tmp_path):
    body = 'Material "matte"\n\nShape "plymesh" "string filename" "models/none.ply"\n' + QUAD
    with pytest.raises(SceneError) as e:
        pbrt(tmp_path, body)
    assert str(e.value).startswith(f"{tmp_path / 'scene.pbrt'}:5: ")
    assert "models/none.ply" in str(e.value)
    s = pbrt(tmp_path, body, skip_missing=True)
    assert s.num_triangles == 2
    skipped = [w for w in s.warnings if "skip_missing" in w]
    assert len(skipped) == 1 and "models/none.ply" in skipped[0] and "scene.pbrt:5" in skipped[0]


def test_unsupported_directive_and_parameter_listed_once(tmp_path):
    body = ('LightSource "goniometric" "rgb I" [1 1 1]\nLightSource "goniometric" "rgb I" [2 2 2]\n'
            'Material "matte" "float foo" 1\nMaterial "matte" "float foo" 2\n'
            'Shape "curve" "float width" 1\nShape "curve"\n' + QUAD)
    s = pbrt(tmp_path, body, header='PixelFilter "sinc"\n')
    light = [w for w in s.warnings if "LightSource" in w]
    assert len(light) == 1 and "scene.pbrt:4:" in light[0] and "2 occurrences" in light[0]
    foo = [w for w in s.warnings if "foo" in w]
    assert len(foo) == 1 and "scene.pbrt:6:" in foo[0]
    curve = [w for w in s.warnings if '"curve"' in w]
    assert len(curve) == 1 and "scene.pbrt:8:" in curve[0]
    assert any('PixelFilter "sinc" is not supported: a box filter' in w for w in s.warnings)
    assert s.num_triangles == 2


# ---------------------------------------------------------------------------------------------
# pbrt: transforms and camera

def test_transform_composition_matches_numpy(tmp_path):
    body = ("Translate 1 2 3\nRotate 30 0 1 1\nScale 2 3 4\n"
            "ConcatTransform [1 0 0 0  0 1 0 0  0 0 1 0  0.5 0 0 1]\n" + QUAD + "\n"
            "TransformBegin\nTransform [1 0 0 0  0 1 0 0  0 0 1 0  9 9 9 1]\n" + QUAD +
            "\nTransformEnd\n"
            "AttributeBegin\nIdentity\n" + QUAD + "\nAttributeEnd\n" + QUAD)
    s = pbrt(tmp_path, body)
    m = translate(1, 2, 3) @ rotate(30, (0, 1, 1)) @ scale(2, 3, 4) @ translate(0.5, 0, 0)
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    want = quad @ m[:3, :3].T + m[:3, 3]
    assert s.num_triangles == 8
    np.testing.assert_allclose(s.vertices[0:4], want, atol=1e-12)
    np.testing.assert_allclose(s.vertices[4:8], quad + 9, atol=1e-12)   # Transform replaces
    np.testing.assert_allclose(s.vertices[8:12], quad, atol=1e-12)      # Identity
    np.testing.assert_allclose(s.vertices[12:16], want, atol=1e-12)     # scopes restored
    # the rotation itself: 90 degrees about z takes x to y
    np.testing.assert_allclose(rotate(90, (0, 0, 1))[:3, 0], [0, 1, 0], atol=1e-15)


def test_lookat_camera(tmp_path):
    header = ('LookAt 1 2 3  1 2 10  0 1 0\nCamera "perspective" "float fov" 30\n'
              'Film "image" "integer xresolution" 200 "integer yresolution" 100\n'
              'Sampler "halton" "integer pixelsamples" 8\nIntegrator "path" "integer maxdepth" 3\n')
    s = pbrt(tmp_path, QUAD, header)
    np.testing.assert_allclose(s.camera.to_world, look_at((1, 2, 3), (1, 2, 10), (0, 1, 0)))
    np.testing.assert_allclose(s.camera.position, [1, 2, 3])
    np.testing.assert_allclose(s.camera.to_world[:3, 2], [0, 0, 1])    # forward
    np.testing.assert_allclose(s.camera.to_world[:3, 0], [1, 0, 0])    # image right = up x dir
    assert s.camera.fov == 30 and s.resolution == (200, 100) and s.spp == 8 and s.max_depth == 3
    # Scale -1 1 1 before LookAt mirrors the image: camera +x flips
    s2 = pbrt(tmp_path, QUAD, "Scale -1 1 1\n" + header)
    np.testing.assert_allclose(s2.camera.to_world[:3, 0], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(s2.camera.to_world[:3, 1:], s.camera.to_world[:3, 1:],
                               atol=1e-12)


def test_camera_transform_is_inverted_ctm(tmp_path):
    # pbrt's Transform lists the world-to-camera matrix column-major
    header = ('Transform [1 0 0 0  0 1 0 0  0 0 -1 0  0 -1 6.8 1]\n'
              'Camera "perspective" "float fov" 19.5\n')
    s = pbrt(tmp_path, QUAD, header)
    want = np.diag([1.0, 1.0, -1.0, 1.0])
    want[:3, 3] = (0, 1, 6.8)
    np.testing.assert_allclose(s.camera.to_world, want, atol=1e-12)


def test_named_coordinate_systems(tmp_path):
    header = 'LookAt 0 0 -5  0 0 0  0 1 0\nCamera "perspective"\n'
    body = ('Translate 3 0 0\nCoordinateSystem "here"\nIdentity\nAttributeBegin\n'
            'CoordSysTransform "camera"\n' + QUAD + '\nAttributeEnd\n'
            'CoordSysTransform "here"\n' + QUAD)
    s = pbrt(tmp_path, header=header, body=body)
    np.testing.assert_allclose(s.vertices[0], [0, 0, -5], atol=1e-12)   # camera origin
    np.testing.assert_allclose(s.vertices[4], [3, 0, 0], atol=1e-12)
    assert s.camera.fov == 90 and s.resolution == (640, 480)      # pbrt-v3 defaults


# ---------------------------------------------------------------------------------------------
# pbrt: meshes, materials, textures, lights

def test_trianglemesh_uv_and_normals(tmp_path):
    body = ('Translate 0 0 5\nScale 2 1 1\n'
            'Shape "trianglemesh" "integer indices" [0 1 2] "point P" [0 0 0 1 0 0 0 1 0] '
            '"normal N" [1 0 1  1 0 1  1 0 1] "float uv" [0 0 1 0 0 1]\n'
            'Shape "trianglemesh" "point P" [0 0 0 1 0 0 0 1 0]\n')
    s = pbrt(tmp_path, body)
    assert s.num_triangles == 2 and s.uv.shape == (6, 2) and s.normals.shape == (6, 3)
    np.testing.assert_allclose(s.uv[:3], [[0, 0], [1, 0], [0, 1]])
    np.testing.assert_allclose(s.uv[3:], 0)
    # inverse transpose of diag(2,1,1) on (1,0,1): (0.5, 0, 1), normalised
    n = np.array([0.5, 0, 1]) / np.linalg.norm([0.5, 0, 1])
    np.testing.assert_allclose(s.normals[:3], [n] * 3)
    np.testing.assert_allclose(s.normals[3:], 0)        # zero: use the geometric normal
    np.testing.assert_allclose(s.vertices[1], [2, 0, 5])


def test_plymesh_with_quads_uv_and_normals(tmp_path):
    write_ply(tmp_path / "q.ply", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2, 3)],
              normals=[(0, 0, 1)] * 4, uv=[(0, 0), (1, 0), (1, 1), (0, 1)])
    write_ply(tmp_path / "t.ply", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    s = pbrt(tmp_path, 'Shape "plymesh" "string filename" "q.ply"\n'
                       'Shape "plymesh" "string filename" "t.ply"\n')
    assert s.num_triangles == 3
    np.testing.assert_allclose(face_normals(s), [[0, 0, 1]] * 3)
    np.testing.assert_allclose(s.uv[:4], [[0, 0], [1, 0], [1, 1], [0, 1]], atol=1e-7)
    np.testing.assert_allclose(s.normals[:4], [[0, 0, 1]] * 4)
    np.testing.assert_allclose(s.normals[4:], 0)         # t.ply has no normals: none computed


def test_named_materials_kinds_and_defaults(tmp_path):
    body = '''
MakeNamedMaterial "red" "string type" "matte" "rgb Kd" [0.6 0.1 0.1]
MakeNamedMaterial "glass" "string type" "glass" "float index" 1.33
MakeNamedMaterial "rough" "string type" "metal" "rgb eta" [0.2 0.9 1.1] "rgb k" [3.9 2.4 2.1]
  "float roughness" 0.3
MakeNamedMaterial "raw" "string type" "metal" "bool remaproughness" "false"
  "float uroughness" 0.1 "float vroughness" 0.2
MakeNamedMaterial "v4" "string type" "conductor" "float roughness" 0.09
MakeNamedMaterial "mirror" "string type" "mirror"
MakeNamedMaterial "wood" "string type" "substrate" "bool remaproughness" false
MakeNamedMaterial "curtain" "string type" "uber" "rgb Kd" [1 1 1] "rgb Ks" [0 0 0]
  "rgb opacity" [0.5 0.5 0.5]
MakeNamedMaterial "shiny" "string type" "uber"
MakeNamedMaterial "unused" "string type" "kdsubsurface"
'''
    for name in ("red", "glass", "rough", "raw", "v4", "mirror", "wood", "curtain", "shiny"):
        body += f'NamedMaterial "{name}"\n{QUAD}\n'
    s = pbrt(tmp_path, body)
    m = {x.name: x for x in s.materials}
    assert list(m) == ["red", "glass", "rough", "raw", "v4", "mirror", "wood", "curtain",
                       "shiny"]
    assert m["red"].kind == "diffuse" and m["red"].reflectance == (0.6, 0.1, 0.1)
    assert m["red"].params["reflectance"] == (0.6, 0.1, 0.1) and m["red"].twosided
    assert m["glass"].kind == "dielectric" and m["glass"].params["eta"] == 1.33
    assert m["glass"].params["roughness"] == 0
    r = m["rough"].params
    assert m["rough"].kind == "conductor" and r["eta"] == (0.2, 0.9, 1.1)
    x = math.log(0.3)
    alpha = 1.62142 + 0.819955 * x + 0.1734 * x ** 2 + 0.0171201 * x ** 3 + 0.000640711 * x ** 4
    assert r["uroughness"] == pytest.approx(alpha) == r["vroughness"]
    assert roughness_to_alpha_v3(0.3) == pytest.approx(alpha)
    assert (m["raw"].params["uroughness"], m["raw"].params["vroughness"]) == (0.1, 0.2)
    assert m["v4"].params["uroughness"] == pytest.approx(0.3)     # pbrt-v4: sqrt
    assert m["v4"].params["eta"] == pytest.approx((0.200438, 0.924033, 1.10221))  # Cu default
    assert m["mirror"].kind == "mirror" and m["mirror"].params["reflectance"] == (0.9,) * 3
    w = m["wood"].params
    assert m["wood"].kind == "substrate" and w["Kd"] == (0.5,) * 3 and w["uroughness"] == 0.1
    assert m["curtain"].kind == "uber" and m["curtain"].params["opacity"] == (0.5,) * 3
    assert m["shiny"].params["Kd"] == (0.25,) * 3
    assert m["shiny"].params["Ks"] == (0.25,) * 3   # pbrt-v3's default Ks, now modelled
    assert m["shiny"].params["uroughness"] == pytest.approx(roughness_to_alpha_v3(0.1))
    assert not [x for x in s.warnings if "not modelled" in x]
    assert any("'kdsubsurface' is not supported" in x for x in s.warnings)  # unused: a warning
    assert s.features() == ["conductor", "dielectric", "diffuse", "mirror", "substrate", "uber"]


def test_anonymous_materials_stay_distinct(tmp_path):
    body = "".join(f'Material "matte" "rgb Kd" [{k / 10} 0 0]\n{QUAD}\n' for k in range(5))
    s = pbrt(tmp_path, body)
    assert [m.reflectance[0] for m in s.materials] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert list(s.face_material) == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]


def test_unsupported_material_on_geometry(tmp_path):
    body = 'Material "translucent" "rgb Kd" [1 0 0]\n\n' + QUAD
    with pytest.raises(SceneError) as e:
        pbrt(tmp_path, body)
    assert str(e.value).startswith(f"{tmp_path / 'scene.pbrt'}:5: ") and "translucent" in str(e.value)
    s = pbrt(tmp_path, body, substitute_unsupported=True)
    assert s.materials[0].kind == "diffuse" and s.materials[0].reflectance == (0.5, 0.5, 0.5)
    assert any("replaced by diffuse 0.5" in w for w in s.warnings)


def test_textures_and_sibling_substitution(tmp_path):
    (tmp_path / "tex").mkdir()
    write_png(tmp_path / "tex" / "wood.png", (255, 255, 255))
    body = '''
Texture "img" "spectrum" "imagemap" "string filename" "tex/wood.tga" "float uscale" 4
  "bool trilinear" "true"
Texture "chk" "spectrum" "checkerboard" "rgb tex1" [1 0 0] "texture tex2" "img"
  "float uscale" 8 "float vscale" 2
Texture "half" "spectrum" "scale" "texture tex1" "img" "float tex2" 0.5
Material "matte" "texture Kd" "img"
''' + QUAD + '\nMaterial "matte" "texture Kd" "chk"\n' + QUAD + \
        '\nMaterial "matte" "texture Kd" "half"\n' + QUAD
    s = pbrt(tmp_path, body)
    img, chk, half = (m.params["reflectance"] for m in s.materials)
    assert isinstance(img, Texture) and img.kind == "image" and img.srgb
    assert img.filename == str((tmp_path / "tex" / "wood.png").resolve()) and img.uscale == 4
    assert s.materials[0].reflectance == pytest.approx((1, 1, 1))    # the image's mean
    assert chk.kind == "checkerboard" and chk.tex1.value == (1, 0, 0) and chk.tex2 is img
    assert (chk.uscale, chk.vscale) == (8, 2)
    assert half.kind == "image" and half.scale == 0.5
    sub = [w for w in s.warnings if "replaced by an existing sibling" in w]
    assert len(sub) == 1 and "wood.tga -> wood.png" in sub[0] and "scene.pbrt:4" in sub[0]
    assert any("trilinear" in w for w in s.warnings)
    # a missing image with no sibling: an error naming the line, unless skip_missing
    p = write(tmp_path, "t.pbrt", 'WorldBegin\n\nTexture "x" "spectrum" "imagemap" '
                                  '"string filename" "nope.tga"\n')
    with pytest.raises(SceneError, match=rf"^{p}:3: .*nope\.tga"):
        load_scene(str(p))
    assert any("nope.tga" in w for w in load_scene(str(p), skip_missing=True).warnings)


def _emitter_normal(s):
    return face_normals(s, s.face_emitter >= 0)


@pytest.mark.parametrize("pre, normals, want", [
    ("", "", +1),                                   # winding normal
    ("ReverseOrientation\n", "", -1),
    ("Scale 1 -1 1\n", "", +1),       # handedness swap: the mirrored winding is flipped back
    ("Scale 1 -1 1\nReverseOrientation\n", "", -1),
    ("Scale 1 1 -1\n", "", -1),       # the normal transforms as a normal: mirrored in z
    ("Scale 1 1 -1\nReverseOrientation\n", "", +1),
    ("", '"normal N" [0 0 -1 0 0 -1 0 0 -1 0 0 -1]', -1),    # N is authoritative
    ("ReverseOrientation\n", '"normal N" [0 0 1 0 0 1 0 0 1 0 0 1]', -1),
    ("", '"normal N" [0 0 1 0 0 1 0 0 1 0 0 1]', +1),
    # pbrt-v3 negates the shading normal under a handedness swap (v4 does not)
    ("Scale 1 -1 1\n", '"normal N" [0 0 1 0 0 1 0 0 1 0 0 1]', -1),
    ("Scale 1 -1 1\n", '"normal3 N" [0 0 1 0 0 1 0 0 1 0 0 1]', +1),
])
def test_area_light_orientation(tmp_path, pre, normals, want):
    body = ('AttributeBegin\n' + pre + 'AreaLightSource "diffuse" "rgb L" [4 5 6] '
            '"float scale" 2\n' + QUAD + ' ' + normals + '\nAttributeEnd\n' + QUAD)
    s = pbrt(tmp_path, body)
    assert len(s.emitters) == 1 and s.emitters[0].radiance == (8, 10, 12)
    assert not s.emitters[0].twosided
    assert list(s.face_emitter) == [0, 0, -1, -1]
    np.testing.assert_allclose(_emitter_normal(s), [[0, 0, want]] * 2, atol=1e-12)
    if normals:   # the stored shading normals agree with the emitting side
        np.testing.assert_allclose(s.normals[:4], [[0, 0, want]] * 4, atol=1e-12)
    disagree = "0 0 -1" in normals     # the file's winding (+z) contradicts N
    assert any("disagrees with their vertex normals" in w for w in s.warnings) == disagree
    np.testing.assert_allclose(face_normals(s, s.face_emitter < 0), [[0, 0, 1]] * 2)


def test_twosided_area_light(tmp_path):
    s = pbrt(tmp_path, 'AreaLightSource "diffuse" "bool twosided" "true"\n' + QUAD)
    assert s.emitters[0].twosided and s.emitters[0].radiance == (1, 1, 1)


def test_include_and_instancing(tmp_path):
    write(tmp_path, "geo.pbrt", QUAD + "\n")
    body = ('ObjectBegin "q"\nMaterial "mirror"\nInclude "geo.pbrt"\nObjectEnd\n'
            'Translate 0 0 2\nObjectInstance "q"\nScale -1 1 1\nObjectInstance "q"\n')
    s = pbrt(tmp_path, body)
    assert s.num_triangles == 4 and [m.kind for m in s.materials] == ["mirror"]
    np.testing.assert_allclose(s.vertices[:, 2], 2)
    np.testing.assert_allclose(s.vertices[5], [-1, 0, 2])
    np.testing.assert_allclose(face_normals(s), [[0, 0, 1]] * 4)   # mirrored instance too


# ---------------------------------------------------------------------------------------------
# Mitsuba

def mitsuba(tmp_path, body: str, name="scene.xml", **kw):
    p = write(tmp_path, name, f'<scene version="3.0.0">\n{body}\n</scene>\n')
    return load_scene(str(p), **kw)


SENSOR = '''<sensor type="perspective">
  <float name="fov" value="$fov"/>
  <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
  <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
  <film type="hdrfilm"><integer name="width" value="200"/><integer name="height" value="100"/>
  </film>
</sensor>'''


def test_mitsuba_default_bsdfs(tmp_path):
    """A shape without a BSDF is diffuse 0.5, an emitter's shape without one reflects nothing
    (as Mitsuba 3: a 0.5 light surface over a floor added 0.8 % to a test image's mean)."""
    body = ('<shape type="rectangle"/>\n<shape type="rectangle"><emitter type="area">'
            '<rgb name="radiance" value="1"/></emitter></shape>')
    s = mitsuba(tmp_path, body)
    assert [m.params["reflectance"] for m in s.materials] == [(0.5,) * 3, (0.0,) * 3]


def test_mitsuba_defaults_camera_flip_and_depth(tmp_path):
    body = ('<default name="fov" value="40"/><default name="spp" value="16"/>'
            '<default name="spp" value="99"/>\n'
            '<integrator type="path"><integer name="max_depth" value="6"/></integrator>\n'
            + SENSOR + '\n<shape type="rectangle"/>')
    s = mitsuba(tmp_path, body)
    assert s.spp == 16 and s.resolution == (200, 100) and s.max_depth == 5
    mts = look_at((0, 0, 5), (0, 0, 0), (0, 1, 0))     # Mitsuba's camera-to-world
    np.testing.assert_allclose(s.camera.to_world, mts @ np.diag([-1, 1, 1, 1]))
    # camera +x (image right) is world +x when looking down -z with +y up
    np.testing.assert_allclose(s.camera.to_world[:3, 0], [1, 0, 0], atol=1e-12)
    # fov 40 along x (Mitsuba's default axis), applied at whatever resolution is rendered
    t = math.tan(math.radians(20))
    assert (s.camera.fov, s.camera.fov_axis) == (40, "x")
    assert screen_scale(s.camera.fov, 200, 100, s.camera.fov_axis) == pytest.approx((t, t / 2))
    assert screen_scale(s.camera.fov, 100, 100, s.camera.fov_axis) == pytest.approx((t, t))
    s = mitsuba(tmp_path, body.replace('value="6"', 'value="-1"')
                .replace('<float name="fov" value="$fov"/>',
                         '<float name="fov" value="$fov"/><string name="fov_axis" value="y"/>'))
    assert s.max_depth == 1000 and s.camera.fov == pytest.approx(40)


@pytest.mark.parametrize("edit, what", [
    (('value="$fov"', 'value="0"'), "sensor: fov must be in (0, 180) degrees"),
    (('value="$fov"', 'value="nan"'), "is not a finite number: 'nan'"),
    (('<float name="fov" value="$fov"/>', '<string name="focal_length" value="0mm"/>'),
     "focal_length must be > 0 mm"),
    (('<shape type="rectangle"/>', '<shape type="rectangle"><emitter type="area">'
      '<rgb name="radiance" value="1, -1, 1"/></emitter></shape>'),
     'emitter "area": radiance must be three finite numbers >= 0'),
    (('<shape type="rectangle"/>', '<shape type="rectangle"><emitter type="area">'
      '<rgb name="radiance" value="1, inf, 1"/></emitter></shape>'), "not finite numbers"),
    (('<shape type="rectangle"/>', '<shape type="rectangle"><emitter type="area">'
      '<float name="radiance" value="nan"/></emitter></shape>'),
     "<float>: 'nan' is not a finite number"),
])
def test_mitsuba_nonfinite_negative_or_impossible_values_name_the_line(tmp_path, edit, what):
    body = ('<default name="fov" value="40"/><default name="spp" value="4"/>\n' + SENSOR +
            '\n<shape type="rectangle"/>').replace(*edit)
    with pytest.raises(SceneError) as e:
        mitsuba(tmp_path, body)
    assert str(e.value).startswith(f"{tmp_path / 'scene.xml'}:") and what in str(e.value), \
        str(e.value)


def test_scene_built_in_code_is_checked_too(device):
    """A Scene made without a loader: the Renderer names the emitter or camera setting."""
    from clcache import Pipeline
    from clcache.scene.model import Camera, Emitter
    sc = load_scene(None)
    sc.emitters[0] = Emitter((np.nan, 1.0, 1.0))
    with pytest.raises(ValueError, match=r"emitter 0: radiance must be three finite"):
        Pipeline(sc, device)
    sc = load_scene(None)
    sc.camera = Camera(sc.camera.to_world, 0.0)
    with pytest.raises(ValueError, match=r"camera: fov must be in \(0, 180\)"):
        Pipeline(sc, device)


def test_mitsuba_max_depth_below_minus_one_is_an_error(tmp_path):
    body = '<integrator type="path"><integer name="max_depth" value="-5"/></integrator>'
    with pytest.raises(SceneError, match=r"scene\.xml:2: integrator: max_depth must be -1"):
        mitsuba(tmp_path, body + '\n<shape type="rectangle"/>')


def test_mitsuba_include(tmp_path):
    write(tmp_path, "inc.xml", '<scene version="3.0.0"><shape type="cube"/></scene>')
    s = mitsuba(tmp_path, '<include filename="inc.xml"/><shape type="rectangle"/>')
    assert s.num_triangles == 14 and s.max_depth == 1000
    assert any("max_depth" in w for w in s.warnings)


def test_mitsuba_undefined_substitution_names_line(tmp_path):
    p = write(tmp_path, "s.xml", '<scene version="3.0.0">\n\n<integrator type="path">\n'
                                 '<integer name="max_depth" value="$depth"/>\n</integrator>\n'
                                 '</scene>\n')
    with pytest.raises(SceneError, match=rf"^{p}:4: .*\$depth"):
        load_scene(str(p))
    p = write(tmp_path, "b.xml", '<scene version="3.0.0">\n<shape type="cube">\n</scene>\n')
    with pytest.raises(SceneError, match=rf"^{p}:3: XML error"):
        load_scene(str(p))


def test_mitsuba_rectangle_and_cube_geometry(tmp_path):
    body = '''
<shape type="rectangle">
  <transform name="to_world"><scale x="2" y="3"/><rotate x="1" angle="90"/>
    <translate x="1" y="0" z="0"/></transform>
  <emitter type="area"><rgb name="radiance" value="1, 2, 3"/></emitter>
</shape>
<shape type="rectangle"><transform name="to_world"><scale y="-1"/></transform></shape>
<shape type="rectangle"><boolean name="flip_normals" value="true"/></shape>
<shape type="cube"><transform name="to_world"><translate x="10"/></transform></shape>'''
    s = mitsuba(tmp_path, body)
    assert s.num_triangles == 2 + 2 + 2 + 12
    m = translate(1, 0, 0) @ rotate(90, (1, 0, 0)) @ scale(2, 3, 1)   # applied in order
    rect = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float64)
    np.testing.assert_allclose(s.vertices[:4], rect @ m[:3, :3].T + m[:3, 3], atol=1e-12)
    n = face_normals(s)
    np.testing.assert_allclose(n[:2], [[0, -1, 0]] * 2, atol=1e-12)   # +z rotated about x
    np.testing.assert_allclose(n[2:4], [[0, 0, 1]] * 2)   # Mitsuba: inverse-transpose normal
    np.testing.assert_allclose(n[4:6], [[0, 0, -1]] * 2)  # flip_normals
    cube_v, cube_f = s.vertices[12:], s.faces[6:] - 12
    centre = cube_v[cube_f].mean(axis=1) - [10, 0, 0]
    assert np.all(np.einsum("ij,ij->i", n[6:], centre) > 0)   # outward
    np.testing.assert_allclose(cube_v.min(axis=0), [9, -1, -1])
    np.testing.assert_allclose(np.abs(s.normals[12:]).sum(axis=1), 1)
    assert s.emitters[0].radiance == (1, 2, 3) and not s.emitters[0].twosided
    assert list(s.face_emitter[:2]) == [0, 0] and np.all(s.face_emitter[2:] == -1)
    assert s.materials[0].kind == "diffuse" and not s.materials[0].twosided
    np.testing.assert_allclose(s.uv[:4], [[0, 1], [1, 1], [1, 0], [0, 0]])   # v flipped


def _mitsuba_checker(tex_m, u, v):
    """Mitsuba's checkerboard on its own uv (v down): True where colour0."""
    sx, sy, tx, ty = tex_m
    a = (sx * u + tx) % 1 > 0.5
    b = (sy * v + ty) % 1 > 0.5
    return a == b


def _pbrt_checker(t: Texture, u, v):
    s = np.floor(t.uscale * u + t.udelta) + np.floor(t.vscale * v + t.vdelta)
    return s % 2 == 0      # tex1


@pytest.mark.parametrize("xform", ['<scale x="20" y="80"/>', '<scale x="3" y="2.5"/>'
                                   '<translate x="0.1" y="0.3"/>'])
def test_mitsuba_bsdfs_and_checkerboard(tmp_path, xform):
    body = f'''
<bsdf type="twosided" id="floor"><bsdf type="roughconductor">
  <float name="alpha" value="0.1"/><string name="distribution" value="ggx"/>
  <rgb name="eta" value="1.5, 0.9, 0.5"/><rgb name="k" value="9, 6, 4.8"/>
  <texture name="specular_reflectance" type="checkerboard">
    <rgb name="color0" value="0.8"/><rgb name="color1" value="0.2, 0.2, 0.2"/>
    <transform name="to_uv">{xform}</transform>
  </texture></bsdf></bsdf>
<bsdf type="dielectric" id="glass"><float name="int_ior" value="1.5"/>
  <string name="ext_ior" value="water"/></bsdf>
<bsdf type="blendbsdf" id="blend"/>
<shape type="rectangle"><ref id="floor"/></shape>
<shape type="rectangle"><ref id="glass"/></shape>
<shape type="rectangle"><bsdf type="conductor"/></shape>'''
    s = mitsuba(tmp_path, body)
    floor, glass, smooth = s.materials
    assert floor.kind == "conductor" and floor.twosided and floor.params["uroughness"] == 0.1
    assert floor.params["distribution"] == "ggx"
    assert glass.kind == "dielectric" and not glass.twosided
    assert glass.params["eta"] == pytest.approx(1.5 / 1.333)
    # Mitsuba 3's conductor without a material is its "none": a perfect mirror (eta 0, k 1)
    assert smooth.params["uroughness"] == 0 and smooth.params["eta"] == (0.0, 0.0, 0.0)
    assert smooth.params["k"] == (1.0, 1.0, 1.0)
    assert any("'blendbsdf' is not supported" in w for w in s.warnings)
    tex = floor.params["reflectance"]
    assert tex.kind == "checkerboard"
    m = {'<scale x="20" y="80"/>': (20, 80, 0, 0)}.get(xform, (3, 2.5, 0.1, 0.3))
    rng = np.random.default_rng(1)
    um, vm = rng.random(4000), rng.random(4000)       # Mitsuba's uv
    colour0 = _mitsuba_checker(m, um, vm)
    ours_tex1 = _pbrt_checker(tex, um, 1 - vm)         # our uv = (u, 1 - v)
    is_c0 = np.isclose(tex.tex1.value[0], 0.8)
    assert np.mean(ours_tex1 == (colour0 if is_c0 else ~colour0)) > 0.995


def test_mitsuba_meshes_sibling_missing_and_unsupported(tmp_path):
    write_ply(tmp_path / "m.ply", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)],
              uv=[(0, 0.25), (1, 0.25), (0, 1)])
    tmp_path.joinpath("o.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0.25\nvt 1 0.25\n"
                                          "vt 0 1\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\n"
                                          "f 1/1/1 2/2/2 3/3/3\n")
    body = '''<shape type="obj"><string name="filename" value="m.obj"/>
  <boolean name="face_normals" value="true"/></shape>
<shape type="ply"><string name="filename" value="m.ply"/>
  <transform name="to_world"><translate z="1"/></transform></shape>
<shape type="obj"><string name="filename" value="o.obj"/></shape>
<shape type="cylinder"/>'''
    s = mitsuba(tmp_path, body)
    assert s.num_triangles == 3
    sub = [w for w in s.warnings if "replaced by an existing sibling" in w]
    assert len(sub) == 1 and "m.obj -> m.ply" in sub[0] and "scene.xml:2" in sub[0]
    assert any('shape "cylinder"' in w for w in s.warnings)
    # uv: the .obj request keeps the obj rule (Mitsuba flips v, ours flips it back); ply flips
    np.testing.assert_allclose(s.uv[0:3], [[0, 0.25], [1, 0.25], [0, 1]])
    np.testing.assert_allclose(s.uv[3:6], [[0, 0.75], [1, 0.75], [0, 0]])
    np.testing.assert_allclose(s.uv[6:9], [[0, 0.25], [1, 0.25], [0, 1]])
    np.testing.assert_allclose(s.normals[0:3], 0)              # face_normals
    np.testing.assert_allclose(s.normals[3:9], [[0, 0, 1]] * 6)  # computed (ply), file (obj)
    np.testing.assert_allclose(s.vertices[3:6, 2], 1)
    p = write(tmp_path, "missing.xml", '<scene version="3.0.0">\n<shape type="obj">\n'
                                       '<string name="filename" value="none.obj"/>\n</shape>\n'
                                       '</scene>\n')
    with pytest.raises(SceneError, match=rf"^{p}:2: .*none\.obj"):
        load_scene(str(p))
    assert load_scene(str(p), skip_missing=True).num_triangles == 0
    p = write(tmp_path, "u.xml", '<scene version="3.0.0">\n<shape type="rectangle">\n'
                                 '<bsdf type="blendbsdf"/></shape></scene>\n')
    with pytest.raises(SceneError, match=rf"^{p}:2: .*blendbsdf"):
        load_scene(str(p))
    assert load_scene(str(p), substitute_unsupported=True).materials[0].kind == "diffuse"


def test_unknown_extension(tmp_path):
    p = write(tmp_path, "x.obj", "")
    with pytest.raises(SceneError, match="unsupported scene format"):
        load_scene(str(p))


# ---------------------------------------------------------------------------------------------
# The shared scenes (each loaded once per module)

def _load(name, file, **kw):
    return load_scene(str(shared_scene(name, file)), **kw)


@pytest.fixture(scope="module")
def cornell_pbrt():
    return _load("cornell-box", "scene.pbrt")


@pytest.fixture(scope="module")
def cornell_xml():
    return _load("cornell-box", "scene.xml")


@pytest.fixture(scope="module")
def ajar_pbrt():
    return _load("veach-ajar", "scene.pbrt")


@pytest.fixture(scope="module")
def ajar_xml():
    return _load("veach-ajar", "scene.xml")


@pytest.fixture(scope="module")
def bedroom():
    return _load("bedroom", "scene.pbrt", skip_missing=True)


@pytest.fixture(scope="module")
def bidir():
    return _load("veach-bidir", "scene.xml")


def test_cornell_pbrt_and_xml_agree(cornell_pbrt, cornell_xml):
    for s in (cornell_pbrt, cornell_xml):
        print(s.source, s.camera.to_world.tolist())
        assert s.num_triangles == 36 and len(s.emitters) == 1 and s.features() == ["diffuse"]
        assert s.resolution == (1024, 1024) and s.spp == 64 and s.camera.fov == 19.5
        assert s.emitters[0].radiance == (17, 12, 4)
        assert len(s.materials) == 8
        np.testing.assert_allclose(_emitter_normal(s), [[0, -1, 0]] * 2, atol=1e-6)
    assert cornell_pbrt.max_depth == 65 and cornell_xml.max_depth == 29
    np.testing.assert_allclose(cornell_pbrt.camera.to_world, cornell_xml.camera.to_world,
                               atol=1e-6)
    for a, b in zip(cornell_pbrt.bounds(), cornell_xml.bounds()):
        np.testing.assert_allclose(a, b, atol=1e-5)
    assert all(m.twosided for m in cornell_xml.materials)


def test_cornell_faces_match_in_orientation(cornell_pbrt, cornell_xml):
    na, nb = face_normals(cornell_pbrt), face_normals(cornell_xml)
    va, vb = cornell_pbrt.vertices, cornell_xml.vertices
    ca = va[cornell_pbrt.faces].mean(axis=1)
    cb = vb[cornell_xml.faces].mean(axis=1)
    for n, c in zip(na, ca):   # every pbrt face has a coplanar, same-facing xml face
        assert np.any((nb @ n > 0.999) & (np.abs((cb - c) @ n) < 1e-4))


@pytest.mark.parametrize("axis,w,h,want", [
    ("x", 320, 320, (1.0, 1.0)), ("y", 320, 160, (2.0, 1.0)), ("smaller", 160, 320, (1.0, 2.0)),
    ("smaller", 320, 160, (2.0, 1.0)), ("larger", 320, 160, (1.0, 0.5)),
    ("diagonal", 300, 400, (0.6, 0.8))])
def test_fov_axis_applies_at_the_rendered_resolution(axis, w, h, want):
    """fov 90 (tan 45 = 1) along ``axis`` of a w x h render: the screen's half extents, as
    Mitsuba's fov_axis defines them; pbrt's fov is "smaller"."""
    assert screen_scale(90.0, w, h, axis) == pytest.approx(want)


def test_mitsuba_fov_follows_the_render_not_the_file(ajar_xml):
    """veach-ajar's file (1280x720, fov along x) rendered square keeps Mitsuba's horizontal
    view: the file's own aspect must not turn it into a narrower vertical one."""
    file_x, _ = screen_scale(ajar_xml.camera.fov, 1280, 720, ajar_xml.camera.fov_axis)
    assert screen_scale(ajar_xml.camera.fov, 320, 320, ajar_xml.camera.fov_axis) == \
        pytest.approx((file_x, file_x))


def test_veach_ajar(ajar_pbrt, ajar_xml):
    for s in (ajar_pbrt, ajar_xml):
        print(s.source, s.camera.to_world.tolist())
        assert s.num_triangles == 382_690 and len(s.emitters) == 1
        assert s.resolution == (1280, 720) and s.spp == 64 and s.max_depth == 12 + (s is ajar_pbrt)
        assert s.features() == ["conductor", "dielectric", "diffuse"]
        assert s.emitters[0].radiance == (1000, 1000, 1000)
        # both files frame the same view at their 16:9 resolution: 35.98 degrees vertically
        _, sy = screen_scale(s.camera.fov, 1280, 720, s.camera.fov_axis)
        assert sy == pytest.approx(math.tan(math.radians(35.983398) / 2), rel=1e-6)
        assert int((s.face_emitter >= 0).sum()) == 2
        np.testing.assert_allclose(_emitter_normal(s), [[0, 0, -1]] * 2, atol=1e-6)
        assert any("replaced by an existing sibling" in w for w in s.warnings)
        assert s.uv is not None and s.normals is not None
    np.testing.assert_allclose(ajar_pbrt.camera.to_world, ajar_xml.camera.to_world, atol=1e-5)
    tex = [m.params["reflectance"] for m in ajar_pbrt.materials if m.kind == "diffuse"]
    assert sum(isinstance(t, Texture) and t.kind == "image" for t in tex) == 3
    floor = next(m for m in ajar_xml.materials if m.name == "FloorBSDF")
    assert floor.params["reflectance"].kind == "checkerboard"
    ur = {m.name: m.params.get("uroughness") for m in ajar_pbrt.materials}
    assert ur["DoorHandle"] == 0.25 and ur["Floor"] == 0.1 and ur["Pot2"] == 0.15  # no remap


def test_bedroom(bedroom):
    s = bedroom
    print(s.source, s.camera.to_world.tolist())
    assert s.num_triangles == 449_390 and len(s.emitters) == 2
    assert s.resolution == (1280, 720) and s.spp == 64 and s.max_depth == 65
    assert s.camera.fov == pytest.approx(39.430485)
    assert s.features() == ["conductor", "dielectric", "diffuse", "mirror", "substrate", "uber"]
    assert len(s.materials) == 33     # 31 named + the two lights' inline materials
    skipped = [w for w in s.warnings if "skip_missing" in w]
    assert len(skipped) == 1 and "Mesh019.ply" in skipped[0]
    np.testing.assert_allclose(_emitter_normal(s), [[0, 0, 1]] * 4, atol=1e-6)
    curtains = next(m for m in s.materials if m.name == "Curtains")
    assert curtains.kind == "uber" and curtains.params["opacity"] == pytest.approx((0.531049,) * 3)
    assert not any("lobe is not modelled" in w for w in s.warnings)
    with pytest.raises(SceneError, match=r"scene\.pbrt:\d+: .*Mesh019\.ply"):
        load_scene(str(shared_scene("bedroom", "scene.pbrt")))


def test_veach_bidir(bidir):
    s = bidir
    print(s.source, s.camera.to_world.tolist())
    assert s.num_triangles == 11_544 and len(s.emitters) == 2
    assert s.resolution == (1024, 1024) and s.spp == 64 and s.max_depth == 6
    assert s.camera.fov == pytest.approx(35)
    assert s.features() == ["conductor", "dielectric", "diffuse"]
    assert sorted(e.radiance[0] for e in s.emitters) == [523.258, 12048.2]
    glass = next(m for m in s.materials if m.kind == "dielectric")
    assert glass.params["eta"] == pytest.approx(1.5) and not glass.twosided
    lamp = next(m for m in s.materials if m.kind == "conductor")
    assert lamp.twosided and lamp.params["distribution"] == "beckmann"
    assert lamp.params["uroughness"] == 0.25


@pytest.mark.parametrize("fixture", ["cornell_pbrt", "cornell_xml", "ajar_pbrt", "ajar_xml",
                                     "bedroom", "bidir"])
def test_shared_scene_renders_finite(request, device, fixture):
    """Every shared scene renders at low resolution, with and without the cache, no NaN/Inf,
    and only the material kinds it uses compiled in."""
    from clcache import Pipeline, RenderSettings
    from clcache.cache.settings import CacheSettings
    scene = request.getfixturevalue(fixture)
    w, h = scene.resolution
    r = Pipeline(scene, device, debug_nan=True)
    s = RenderSettings(spp=2, max_depth=min(scene.max_depth, 6), resolution=(w // 40, h // 40))
    pt = r.render(s).image()
    cached = r.render(s, cache=r.build_cache(CacheSettings(cutoff=2, photons=2000))).image()
    assert np.isfinite(pt).all() and np.isfinite(cached).all() and pt.mean() > 0
    assert r.nan_report is None, r.nan_report
    from clcache.render.materials import anisotropic
    kinds = {f"MAT_{k.upper()}" for k in scene.features()}
    kinds |= {"MAT_ANISOTROPIC"} if anisotropic(scene) else set()
    # the bedroom's curtains let light through, its lamp's glass is rough (alpha 0.1)
    kinds |= {"MAT_PASS_THROUGH", "MAT_ROUGH_DIELECTRIC"} if fixture == "bedroom" else set()
    assert {f for f in r.features if f.startswith("MAT_")} == kinds
