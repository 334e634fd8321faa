"""cl/textures.h on the device (kernels in cl/bsdf_test.cl) against numpy references: bilinear
filtering with repeat wrap and pbrt's v flip, uv scale/offset, checkerboards, sRGB decoding,
the texel formats, packing (only used textures, once each) and the TEX_* defines."""
import re
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pyopencl as cl
import pytest

from clcache.core.layouts import MAT_SLOT_A, MAT_STRIDE
from clcache.render.materials import material_defines, pack_materials
from clcache.scene import SceneError
from clcache.scene.model import Camera, Material, Scene, Texture
from clcache.render.textures import (TEX_FLAG_SRGB, TEX_KIND_CHECKER, TEX_KIND_IMAGE, TEX_STRIDE,
                              pack_textures, srgb_to_linear, texture_defines)
from conftest import shared_scene

CL = Path(__file__).resolve().parents[1] / "cl"
ALL_MAT = {"MAT_DIFFUSE": 1, "MAT_SUBSTRATE": 1, "MAT_UBER": 1, "MAT_CONDUCTOR": 1}


def scene_of(materials, face_material=None):
    n = len(materials)
    v = np.tile(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), (n, 1))
    fm = np.arange(n, dtype=np.int32) if face_material is None else \
        np.asarray(face_material, np.int32)
    return Scene("t", v, np.arange(3 * len(fm)).reshape(-1, 3) % (3 * n), fm,
                 np.full(len(fm), -1, np.int32), list(materials), [], Camera(np.eye(4), 40.0))


def write_image(path, px):
    px = np.ascontiguousarray(px)
    fmt = "uint8" if px.dtype == np.uint8 else "float"
    spec = oiio.ImageSpec(px.shape[1], px.shape[0], px.shape[2], fmt)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    out.open(str(path), spec)
    out.write_image(px)
    out.close()


def run_textures(device, records, texels, defines, tex_ids, uv):
    n = len(uv)
    out = device.empty(16 * n)
    k = device.kernel("render/bsdf_test.cl", "eval_texture", {**ALL_MAT, **defines})
    device.run(k, n, np.int32(n), device.to_device(records), device.to_device(texels),
               device.to_device(np.asarray(tex_ids, np.int32)),
               device.to_device(np.asarray(uv, np.float32)), out)
    a = np.empty((n, 4), np.float32)
    cl.enqueue_copy(device.queue, a, out)
    return a[:, :3].astype(np.float64)


def ref_image(lin, uv, t: Texture):
    """pbrt-v3's bilinear lookup (image flipped so t = 0 is the bottom row), repeat wrap. The
    texel coordinates are rounded to float32 as the device rounds them (each FMA once), so
    that the comparison can be tight even where uv * size is in the thousands."""
    h, w = lin.shape[:2]
    f32 = np.float32
    u, v = uv[:, 0].astype(np.float64), uv[:, 1].astype(np.float64)
    s = f32(t.uscale) * u + f32(t.udelta)
    tt = f32(t.vscale) * v + f32(t.vdelta)
    s, tt = s.astype(f32).astype(np.float64), tt.astype(f32).astype(np.float64)
    x = (s * w - 0.5).astype(f32).astype(np.float64)
    y = ((1 - tt).astype(f32).astype(np.float64) * h - 0.5).astype(f32).astype(np.float64)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    ix0, iy0 = x0.astype(int) % w, y0.astype(int) % h
    ix1, iy1 = (ix0 + 1) % w, (iy0 + 1) % h
    top = (1 - fx) * lin[iy0, ix0] + fx * lin[iy0, ix1]
    bot = (1 - fx) * lin[iy1, ix0] + fx * lin[iy1, ix1]
    return ((1 - fy) * top + fy * bot) * t.scale


def ref_checker(uv, t: Texture):
    s = t.uscale * uv[:, 0].astype(np.float64) + t.udelta
    tt = t.vscale * uv[:, 1].astype(np.float64) + t.vdelta
    even = ((np.floor(s) + np.floor(tt)) % 2 == 0)[:, None]
    a = np.asarray(t.tex1.value) * t.tex1.scale * t.scale
    b = np.asarray(t.tex2.value) * t.tex2.scale * t.scale
    return np.where(even, a, b)


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    d = tmp_path_factory.mktemp("tex")
    rng = np.random.default_rng(4)
    png = rng.integers(0, 256, (3, 5, 3), dtype=np.uint8)
    grey = rng.integers(0, 256, (4, 2, 1), dtype=np.uint8)
    exr = rng.random((6, 4, 3), dtype=np.float32) * 4
    write_image(d / "a.png", png)
    write_image(d / "g.png", grey)
    write_image(d / "h.exr", exr)
    return d, png, grey, exr


def tex_uv(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-3, 3, (n, 2)).astype(np.float32)
    uv[:8] = [[0, 0], [1, 1], [0.5, 0.5], [-0.5, 2.25], [0.1, 0.9], [0.999, 0.001], [2, -1],
              [0.25, 0.75]]
    return uv


def image_textures(d):
    return [Texture("image", filename=str(d / "a.png"), srgb=True),
            Texture("image", filename=str(d / "a.png"), srgb=False, uscale=2.5, vscale=-1.5,
                    udelta=0.3, vdelta=0.2, scale=0.7),
            Texture("image", filename="g.png", srgb=True, uscale=3, vscale=3)]


def checker():
    return Texture("checkerboard", tex1=Texture("constant", value=(0.8, 0.7, 0.6)),
                   tex2=Texture("constant", value=(0.2, 0.1, 0.4), scale=0.5),
                   uscale=20, vscale=80, udelta=0.1, vdelta=-0.3, scale=0.9)


def test_images_and_checker_rgba8(device, images):
    d, png, grey, _ = images
    texs = image_textures(d) + [checker()]
    mats = [Material(f"m{i}", "diffuse", params=dict(reflectance=t)) for i, t in enumerate(texs)]
    records, texels, defines = pack_textures(scene_of(mats), base_dir=d)
    assert defines == {"TEX_IMAGE": 1, "TEX_CHECKER": 1}
    assert texels.dtype == np.uint8 and texels.shape == (5 * 3 + 4 * 2, 4)  # a.png once
    ints = records.view(np.int32).reshape(-1, TEX_STRIDE, 4)
    assert list(ints[:, 0, 0]) == [TEX_KIND_IMAGE | TEX_FLAG_SRGB, TEX_KIND_IMAGE,
                                   TEX_KIND_IMAGE | TEX_FLAG_SRGB, TEX_KIND_CHECKER]
    assert ints[0, 0, 1] == ints[1, 0, 1] == 0 and tuple(ints[2, 0, 1:]) == (15, 2, 4)
    uv = tex_uv()
    lin = [srgb_to_linear(png / 255.0), png / 255.0, srgb_to_linear(np.repeat(grey, 3, 2) / 255.0)]
    for i, t in enumerate(texs):
        got = run_textures(device, records, texels, defines, np.full(len(uv), i), uv)
        expect = ref_image(lin[i], uv, t) if i < 3 else ref_checker(uv, t)
        np.testing.assert_allclose(got, expect, rtol=2e-5, atol=2e-6, err_msg=f"texture {i}")


def test_float_texels(device, images):
    """An EXR makes the texel buffer float4 (linear); 8-bit images are then decoded here."""
    d, png, _, exr = images
    texs = [Texture("image", filename=str(d / "h.exr"), srgb=False, uscale=1.5),
            Texture("image", filename=str(d / "a.png"), srgb=True)]
    mats = [Material("s", "substrate", params=dict(Kd=texs[1], Ks=texs[0]))]
    records, texels, defines = pack_textures(scene_of(mats))
    assert defines == {"TEX_IMAGE": 1, "TEX_TEXELS_FLOAT": 1}
    assert texels.dtype == np.float32
    uv = tex_uv(seed=1)
    # order: the material's slots in order (Kd, then Ks)
    got = run_textures(device, records, texels, defines, np.zeros(len(uv)), uv)
    np.testing.assert_allclose(got, ref_image(srgb_to_linear(png / 255.0), uv, texs[1]),
                               rtol=2e-5, atol=2e-6)
    got = run_textures(device, records, texels, defines, np.ones(len(uv)), uv)
    np.testing.assert_allclose(got, ref_image(exr.astype(np.float64), uv, texs[0]), rtol=2e-5,
                               atol=2e-6)


def test_srgb_table(device, tmp_path):
    """The device's sRGB table against the formula: a 256 x 1 image read at texel centres."""
    px = np.arange(256, dtype=np.uint8)[None, :, None].repeat(3, axis=2)
    write_image(tmp_path / "ramp.png", px)
    t = Texture("image", filename=str(tmp_path / "ramp.png"), srgb=True)
    records, texels, defines = pack_textures(
        scene_of([Material("m", "diffuse", params=dict(reflectance=t))]))
    uv = np.stack([(np.arange(256) + 0.5) / 256, np.full(256, 0.5)], axis=1)
    got = run_textures(device, records, texels, defines, np.zeros(256), uv)
    expect = srgb_to_linear(np.arange(256) / 255.0)
    np.testing.assert_allclose(got[:, 0], expect, rtol=1e-6, atol=1e-9)
    # and the table in the header is the float32 rounding of the formula
    body = re.search(r"SRGB_TO_LINEAR\[256\] = \{(.*?)\};", (CL / "render" / "textures.h").read_text(),
                     re.S).group(1)
    table = np.array([float(x.strip().rstrip("f")) for x in body.split(",") if x.strip()],
                     np.float32)
    assert (table == expect.astype(np.float32)).all()


def test_material_slots_are_textured(device, images):
    """material_load multiplies a slot's rgb by its texture at the hit's uv."""
    d, png, _, _ = images
    img = Texture("image", filename=str(d / "a.png"))
    chk = checker()
    mats = [Material("c", "conductor", params=dict(eta=(0.2, 0.9, 1.1), k=(3.9, 2.4, 2.1),
                                                   uroughness=0.1, reflectance=chk)),
            Material("u", "uber", params=dict(Kd=img, opacity=chk)),
            Material("unused", "diffuse", params=dict(reflectance=Texture(
                "image", filename=str(d / "missing.png"))))]
    scene = scene_of(mats, face_material=[0, 1])
    records, texels, defines = pack_textures(scene)   # the unused material's file is not read
    assert len(records) == 2 * TEX_STRIDE            # the checker once, the image
    mrec = pack_materials(scene)
    uv = tex_uv(500, seed=3)
    n = len(uv)
    k = device.kernel("render/bsdf_test.cl", "load_material",
                      {**material_defines(scene), **defines})
    out = device.empty(64 * n)
    for mid in (0, 1):
        device.run(k, n, np.int32(n), device.to_device(mrec), device.to_device(records),
                   device.to_device(texels), device.to_device(np.full(n, mid, np.int32)),
                   device.to_device(uv), out)
        a = np.empty((n, 4, 4), np.float32)
        cl.enqueue_copy(device.queue, a, out)
        if mid == 0:
            np.testing.assert_allclose(a[:, 1, :3], ref_checker(uv, chk), rtol=1e-5)
            np.testing.assert_allclose(a[:, 2, :3], np.broadcast_to((0.2, 0.9, 1.1), (n, 3)),
                                       rtol=1e-6)
        else:
            np.testing.assert_allclose(a[:, 1, :3], ref_image(srgb_to_linear(png / 255.0), uv,
                                                              img), rtol=2e-5, atol=2e-6)
            np.testing.assert_allclose(a[:, 2, :3], ref_checker(uv, chk), rtol=1e-5)


def test_missing_image_names_the_file(tmp_path):
    t = Texture("image", filename=str(tmp_path / "nope.jpg"))
    with pytest.raises(SceneError, match="nope.jpg: cannot read"):
        pack_textures(scene_of([Material("m", "diffuse", params=dict(reflectance=t))]))
    (tmp_path / "bad.png").write_bytes(b"not an image")
    t = Texture("image", filename=str(tmp_path / "bad.png"))
    with pytest.raises(ValueError, match="bad.png"):
        pack_textures(scene_of([Material("m", "diffuse", params=dict(reflectance=t))]))


@pytest.mark.parametrize("value", [np.nan, np.inf, -0.25])
def test_float_texture_with_nan_inf_or_negative_texels_names_the_file(tmp_path, value):
    """One such texel, filtered, spread Inf over a quarter of an image: an error instead."""
    from clcache.core.images import write_exr
    px = np.full((4, 5, 3), 0.5, np.float32)
    px[2, 3, 1] = value
    write_exr(tmp_path / "t.exr", px, {})
    t = Texture("image", filename=str(tmp_path / "t.exr"), srgb=False)
    with pytest.raises(ValueError, match=r"t\.exr: 1 texel\(s\) NaN, infinite or negative "
                                         r"\(the first at x=3, y=2\)"):
        pack_textures(scene_of([Material("m", "diffuse", params=dict(reflectance=t))]))


def test_no_textures_no_texture_code(device):
    """A scene with constant (or no) textures packs nothing and defines no TEX_* flag, so the
    kernels carry no texture code; constants are folded into the material record."""
    mats = [Material("a", "diffuse", (0.5, 0.5, 0.5)),
            Material("b", "diffuse", params=dict(reflectance=Texture("constant",
                                                                     value=(0.2, 0.4, 0.6))))]
    scene = scene_of(mats)
    records, texels, defines = pack_textures(scene)
    assert defines == {} == texture_defines(scene)
    assert records.shape == (0, 4) and len(texels) == 0
    assert pack_materials(scene)[MAT_STRIDE + MAT_SLOT_A, 3] == -1.0  # (b: no texture)
    d = {**material_defines(scene), **defines}
    assert d == {"MAT_DIFFUSE": 1}
    k = device.kernel("render/bsdf_test.cl", "compiled_code", d)
    buf = device.empty(4)
    device.run(k, 1, buf, local=1)
    bits = np.empty(1, np.int32)
    cl.enqueue_copy(device.queue, bits, buf)
    assert bits[0] == 1     # diffuse code only: no texture, no other kind
    # a checker-only scene compiles the checker but not the image code
    scene = scene_of([Material("c", "diffuse", params=dict(reflectance=checker()))])
    assert texture_defines(scene) == {"TEX_CHECKER": 1}


def test_real_jpeg(device):
    """A texture of the shared scenes (8-bit JPEG) reads through OpenImageIO."""
    path = shared_scene("bedroom", "textures/Teapot.jpg")
    t = Texture("image", filename=str(path), srgb=True)
    records, texels, defines = pack_textures(
        scene_of([Material("m", "diffuse", params=dict(reflectance=t))]))
    assert tuple(records.view(np.int32)[0, 2:]) == (1280, 720)
    assert texels.shape == (1280 * 720, 4) and texels.dtype == np.uint8
    uv = tex_uv(200, seed=5)
    got = run_textures(device, records, texels, defines, np.zeros(len(uv)), uv)
    px = texels[:, :3].reshape(720, 1280, 3)
    np.testing.assert_allclose(got, ref_image(srgb_to_linear(px / 255.0), uv, t), rtol=2e-5,
                               atol=2e-6)
