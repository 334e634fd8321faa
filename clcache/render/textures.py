"""Texture records and texels for the device, and the -D flags that compile texture code in
(render/device_scene.py packs them).

Only non-constant textures referenced by materials that some face uses are packed (constants
are folded into the material records by ``clcache.render.materials``): each texture once, each
image file's texels once (once per sRGB flag in the float format, where decoding is baked).
Layout (its constants are clcache/core/layouts.py's ``TEX_*``, which the kernels see through
the generated ``core/layouts.h``):

- records: float32 ``(TEX_STRIDE * T, 4)``, texture ``i`` at rows ``4 i .. 4 i + 3``:

  ===  =================================================================================
  0    int32 bit patterns (read with ``as_int4``): (kind | flags, first texel, width,
       height); kind ``TEX_KIND_IMAGE`` / ``TEX_KIND_CHECKER``, flag ``TEX_FLAG_SRGB``
  1    uv map (uscale, vscale, udelta, vdelta): s = uscale u + udelta, t = vscale v + vdelta
  2    image: rgb scale (``Texture.scale``); checkerboard: tex1 (floor(s) + floor(t) even)
  3    checkerboard: tex2 (odd); the checker's values include both scales
  ===  =================================================================================

- texels: every image one after another, rows from the top of the image (as stored in the
  file), ``(N, 4)`` uint8 RGBA8 when every image is 8-bit (decoded on the device: sRGB by
  table where the texture says ``srgb``, else c / 255), otherwise float32 RGBA, linear (8-bit
  images then sRGB-decoded here). Alpha is ignored (pbrt's spectrum textures ignore it).

Conventions (see ``cl/render/textures.h``): pbrt-v3's image orientation (t = 0 is the image's
bottom row, so the device's row coordinate is (1 - t) H - 1/2; the Mitsuba loader expresses
Mitsuba's bitmap ``to_uv`` in these terms), bilinear filtering, repeat wrap; pbrt-v3's 2D
checkerboard. Defines: ``TEX_IMAGE``, ``TEX_CHECKER`` when used, ``TEX_TEXELS_FLOAT`` for the
float texel buffer.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.images import first_set, quiet_stderr, srgb_to_linear
from ..core.layouts import TEX_FLAG_SRGB, TEX_KIND_CHECKER, TEX_KIND_IMAGE, TEX_STRIDE
from ..scene.errors import SceneError
from ..scene.reads import check_file
from ..scene.model import Scene, Texture
from ..core.errors import UserError


# material params that may hold a texture, per kind, in slot order (see render/materials.py)
TEXTURED_PARAMS = {"diffuse": ("reflectance",), "mirror": ("reflectance",),
                   "conductor": ("reflectance",), "substrate": ("Kd", "Ks"),
                   "uber": ("Kd", "opacity", "Ks", "Kt"), "plastic": ("Kd", "Ks"),
                   "roughplastic": ("Kd", "Ks"), "coateddiffuse": ("reflectance",)}


def texture_key(t: Texture) -> tuple:
    """A hashable identity: equal textures are packed once."""
    return (t.kind, tuple(float(x) for x in t.value), t.filename, bool(t.srgb),
            texture_key(t.tex1) if t.tex1 is not None else None,
            texture_key(t.tex2) if t.tex2 is not None else None,
            float(t.uscale), float(t.vscale), float(t.udelta), float(t.vdelta),
            float(t.scale))


def used_textures(scene: Scene) -> list[Texture]:
    """The non-constant textures of materials that some face uses, once each, in a
    deterministic order (material index, then parameter)."""
    used = np.unique(scene.face_material) if len(scene.face_material) else []
    out, seen = [], set()
    for i in used:
        m = scene.materials[int(i)]
        for name in TEXTURED_PARAMS.get(m.kind, ()) + ("mask", "bump", "normalmap"):
            v = m.params.get(name)
            if isinstance(v, Texture) and v.kind != "constant":
                k = texture_key(v)
                if k not in seen:
                    seen.add(k)
                    out.append(v)
    return out


def texture_indices(scene: Scene) -> dict[tuple, int]:
    """``texture_key -> index`` into the records of :func:`pack_textures`."""
    return {texture_key(t): i for i, t in enumerate(used_textures(scene))}


def texture_defines(scene: Scene) -> dict[str, int]:
    """The TEX_* flags alone (no image is read): what :func:`pack_textures` returns."""
    kinds = {t.kind for t in used_textures(scene)}
    d = {}
    if "image" in kinds:
        d["TEX_IMAGE"] = 1
    if "checkerboard" in kinds:
        d["TEX_CHECKER"] = 1
    return d


def read_image(path: Path) -> tuple[np.ndarray, bool]:
    """``(pixels (H, W, 3), is_float)``: uint8 for 8-bit files, else float32 as stored
    (linear for EXR/HDR). Grey images are replicated to RGB; alpha is dropped."""
    import OpenImageIO as oiio
    path = check_file(path, "texture image")
    with quiet_stderr():
        inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise UserError(f"texture image {path}: cannot be read ({oiio.geterror()})")
    try:
        spec = inp.spec()
        eight_bit = spec.format.basetype in (oiio.UINT8, oiio.INT8)
        with quiet_stderr():
            px = inp.read_image("uint8" if eight_bit else "float")
        why = inp.geterror() if px is None else ""  # taken, or OpenImageIO prints it at exit
    finally:
        inp.close()
    if px is None:
        raise UserError(f"texture image {path}: cannot be read ({why or 'truncated?'})")
    px = np.asarray(px)
    if px.ndim == 2:
        px = px[:, :, None]
    nch = px.shape[2]
    if nch in (1, 2):
        px = np.repeat(px[:, :, :1], 3, axis=2)
    else:
        px = px[:, :, :3]
    if px.shape[0] == 0 or px.shape[1] == 0:
        raise UserError(f"texture image {path}: empty image")
    if not eight_bit:  # a reflectance: one NaN or Inf texel spread by filtering over pixels
        n, first = first_set(~((px >= 0) & (px < np.inf)).all(axis=2))
        if n:
            raise UserError(f"texture image {path}: {n} texel(s) NaN, infinite or negative "
                             f"(the first at x={first[0]}, y={first[1]}): a reflectance must "
                             f"be finite and >= 0")
    return np.ascontiguousarray(px), not eight_bit


def texel_bytes(scene: Scene, base_dir=None) -> int:
    """Bytes the scene's image textures take on the device (16 a texel, float or not, is the
    bound; read from the files' headers, not their pixels), for the memory plan."""
    import OpenImageIO as oiio
    total, seen = 0, set()
    for t in used_textures(scene):
        path = str(_resolve(t.filename, base_dir)) if t.kind == "image" else None
        if path is None or path in seen:
            continue
        seen.add(path)
        try:
            check_file(path, "texture image")
        except SceneError:
            continue  # pack_textures names it
        with quiet_stderr():
            inp = oiio.ImageInput.open(path)
        if inp is None:
            oiio.geterror()  # taken, so OpenImageIO does not print it at exit
        else:  # an unreadable one fails later, in pack_textures, by name
            total += 32 * inp.spec().width * inp.spec().height  # (RGB, sRGB) decoded twice
            inp.close()
    return total


def _resolve(filename: str, base_dir) -> Path:
    p = Path(filename)
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    return p


def _constant_rgb(t: Texture | None, what: str) -> tuple[float, float, float]:
    if t is None:
        return (0.0, 0.0, 0.0)
    if t.kind != "constant":
        raise UserError(f"checkerboard texture: {what} is a {t.kind!r} texture; only "
                         f"constant checker values are supported")
    return tuple(float(c) * t.scale for c in t.value)


def _texels(px: np.ndarray, is_float: bool, srgb: bool, as_float: bool) -> np.ndarray:
    """(H W, 4) texels of one image: RGBA8 as stored, or float32 linear RGBA."""
    n = px.shape[0] * px.shape[1]
    rgb = px.reshape(n, 3)
    if not as_float:
        out = np.empty((n, 4), np.uint8)
        out[:, :3] = rgb
        out[:, 3] = 255
        return out
    if is_float:
        rgb = rgb.astype(np.float64)
        if srgb:  # e.g. a 16-bit PNG: decoded here like an 8-bit one
            rgb = srgb_to_linear(np.clip(rgb, 0, 1))
    else:
        rgb = srgb_to_linear(rgb / 255.0) if srgb else rgb / 255.0
    out = np.empty((n, 4), np.float32)
    out[:, :3] = rgb
    out[:, 3] = 1.0
    return out


def pack_textures(scene: Scene, base_dir=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(records, texels, defines)`` for the textures the scene uses (layout in the module
    doc). ``base_dir`` resolves relative image file names (the loaders store absolute ones).
    A missing or unreadable image raises an error naming the file."""
    texs = used_textures(scene)
    records = np.zeros((TEX_STRIDE * len(texs), 4), np.float32)
    ints = records.view(np.int32)
    pixels: dict[str, tuple[np.ndarray, bool]] = {}  # path -> (pixels, is_float), read once
    for t in texs:
        if t.kind == "image":
            path = str(_resolve(t.filename, base_dir))
            if path not in pixels:
                try:
                    pixels[path] = read_image(Path(path))
                except UserError as e:  # named where the scene declares it
                    raise type(e)(f"{t.where}: {e}" if t.where else str(e)) from None
    use_float = any(f for _, f in pixels.values())
    # RGBA8 texels are decoded on the device per record, so an image is stored once; float
    # texels are decoded here, so once per (image, srgb)
    chunks: dict[tuple, tuple[int, int, int]] = {}   # key -> (first texel, width, height)
    parts: list[np.ndarray] = []
    offset = 0
    for i, t in enumerate(texs):
        r = TEX_STRIDE * i
        records[r + 1] = (t.uscale, t.vscale, t.udelta, t.vdelta)
        if t.kind == "image":
            path = str(_resolve(t.filename, base_dir))
            px, is_float = pixels[path]
            key = (path, bool(t.srgb)) if use_float else (path,)
            if key not in chunks:
                h, w = px.shape[:2]
                chunks[key] = (offset, w, h)
                parts.append(_texels(px, is_float, bool(t.srgb), use_float))
                offset += w * h
            off, w, h = chunks[key]
            ints[r, :] = (TEX_KIND_IMAGE | (TEX_FLAG_SRGB if t.srgb else 0), off, w, h)
            records[r + 2, :3] = t.scale
        elif t.kind == "checkerboard":
            ints[r, :] = (TEX_KIND_CHECKER, 0, 0, 0)
            records[r + 2, :3] = [c * t.scale for c in _constant_rgb(t.tex1, "tex1")]
            records[r + 3, :3] = [c * t.scale for c in _constant_rgb(t.tex2, "tex2")]
        else:
            raise UserError(f"unsupported texture kind {t.kind!r}")
    if offset >= 2 ** 31:
        raise UserError(f"textures hold {offset} texels: more than a 32-bit index reaches")
    dtype = np.float32 if use_float else np.uint8
    texels = np.concatenate(parts) if parts else np.zeros((0, 4), dtype)
    defines = texture_defines(scene)
    if use_float:
        defines["TEX_TEXELS_FLOAT"] = 1
    return records, texels, defines
