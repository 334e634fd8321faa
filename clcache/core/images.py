"""Image files through OpenImageIO: HDR EXR with the render settings in its metadata, and an
sRGB 8-bit PNG preview. Used by the CLI, the measurement modules and the texture loader."""
from __future__ import annotations

import json
import os
import stat
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

META_KEY = "clcache:settings"


def srgb_to_linear(c) -> np.ndarray:
    """The inverse sRGB transfer function (IEC 61966-2-1) on values in [0, 1]."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@contextmanager
def quiet_stderr():
    """Discard what C libraries write to stderr in the block (libpng prints "Not enough image
    data" itself for a truncated file); the reader's error, taken from OpenImageIO, says it in
    the caller's one line instead."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def first_set(mask: np.ndarray) -> tuple[int, tuple[int, int] | None]:
    """(how many pixels an (H, W) mask sets, (x, y) of the first in row order or None)."""
    if not mask.any():
        return 0, None
    y, x = np.unravel_index(int(np.argmax(mask)), mask.shape)
    return int(mask.sum()), (int(x), int(y))


def write_exr(path, image: np.ndarray, metadata: dict | None = None) -> None:
    img = np.ascontiguousarray(image, dtype=np.float32)
    h, w, c = img.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    spec.attribute("compression", "zip")
    if metadata:
        spec.attribute(META_KEY, json.dumps(metadata, sort_keys=True, default=str))
    _write(path, spec, img)


def to_srgb8(image: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Clamp, apply the sRGB transfer curve and quantise; NaN shows as 0."""
    x = np.nan_to_num(np.asarray(image, np.float64) * exposure, nan=0.0, posinf=1.0)
    x = np.clip(x, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def write_png(path, image: np.ndarray, exposure: float = 1.0) -> None:
    img = np.ascontiguousarray(to_srgb8(image, exposure))
    h, w, c = img.shape
    _write(path, oiio.ImageSpec(w, h, c, oiio.UINT8), img)


def _write(path, spec, pixels) -> None:
    path = str(path)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise OSError(f"{path}: cannot write ({oiio.geterror()})")
    try:
        if not out.open(path, spec) or not out.write_image(pixels):
            raise OSError(f"{path}: {out.geterror()}")
    finally:
        out.close()


def read_image(path) -> tuple[np.ndarray, dict]:
    """(H, W, C) float32 pixels and the clcache metadata (empty if absent); only a regular
    file is read (a FIFO would block, /dev/zero never end)."""
    if not stat.S_ISREG(os.stat(path).st_mode):
        raise OSError(f"{path}: not a regular file")
    with quiet_stderr():
        inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(f"{path}: cannot read ({oiio.geterror()})")
    try:
        spec = inp.spec()
        with quiet_stderr():
            px = inp.read_image(oiio.FLOAT)
        why = inp.geterror() if px is None else ""  # taken, or OpenImageIO prints it at exit
        meta = spec.getattribute(META_KEY)
    finally:
        inp.close()
    if px is None:
        raise OSError(f"{path}: cannot read pixels ({why or 'truncated?'})")
    px = np.asarray(px, np.float32).reshape(spec.height, spec.width, spec.nchannels)
    return px, (json.loads(meta) if meta else {})
