"""Image error metrics against a reference, and the box resampling that matches resolutions;
used by ``clcache compare``, references and sweeps.

Every metric takes (test, reference) as (H, W, C) arrays of linear radiance and uses the
first three channels (a fourth, alpha, is dropped; one channel is repeated to RGB).

- ``mse``: mean over pixels and channels of (a - b)^2.
- ``rel_mse``: pbrt's / Mitsuba's relative MSE, mean((a - b)^2 / (b^2 + eps)) over pixels and
  channels, b the reference, ``eps = REL_MSE_EPS = 1e-2`` (keeps dark pixels from dominating).
- ``flip``: NVIDIA's FLIP through ``flip_evaluator``. HDR-FLIP for linear HDR input (EXR);
  LDR-FLIP for display-referred input (PNG, sRGB encoded, values in [0, 1]). The error map
  returned is FLIP's magma-coloured map, (H, W, 3) in [0, 1].
- ``box_resample``: area-weighted box filter to any resolution: each output pixel is the
  mean of the input area it covers (fractional pixels weighted by overlap), so a constant
  image stays exact and an integer down-scale is the block mean.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..core.errors import UserError

REL_MSE_EPS = 1e-2
LDR_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tga"}


def rgb(image) -> np.ndarray:
    """(H, W, 3) float64 view of an image: alpha dropped, grey repeated, NaN/inf kept."""
    a = np.asarray(image, np.float64)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3:
        raise UserError(f"expected an (H, W, C) image, got shape {a.shape}")
    if a.shape[2] == 1:
        return np.repeat(a, 3, axis=2)
    if a.shape[2] < 3:
        raise UserError(f"expected 1, 3 or 4 channels, got {a.shape[2]}")
    return a[:, :, :3]


def _pair(test, ref) -> tuple[np.ndarray, np.ndarray]:
    a, b = rgb(test), rgb(ref)
    if a.shape != b.shape:
        raise UserError(f"image shapes differ: {a.shape[1]}x{a.shape[0]} vs reference "
                         f"{b.shape[1]}x{b.shape[0]} (resample first: box_resample)")
    return a, b


def mse(test, ref) -> float:
    a, b = _pair(test, ref)
    return float(np.mean((a - b) ** 2))


def rel_mse(test, ref, eps: float = REL_MSE_EPS) -> float:
    a, b = _pair(test, ref)
    return float(np.mean((a - b) ** 2 / (b * b + eps)))


#: HDR-FLIP's exposures run from log2(c / the reference's largest luminance) to log2(c / its
#: median, at least float32's epsilon); below that luminance the range is empty and FLIP ends
#: the process (exit 255)
FLIP_MIN_LUMINANCE = float(np.finfo(np.float32).eps)


def check_flip_reference(ref, name: str = "the reference") -> None:
    """UserError where HDR-FLIP cannot use ``ref`` (linear RGB; NaN and negatives count as 0)
    as its reference: no pixel reaches FLIP_MIN_LUMINANCE."""
    x = np.maximum(np.nan_to_num(np.asarray(ref, np.float64)[..., :3], nan=0.0, posinf=0.0,
                                 neginf=0.0), 0.0)
    lum = x @ np.array([0.2126, 0.7152, 0.0722]) if x.shape[-1] == 3 else x[..., 0]
    top = float(lum.max()) if lum.size else 0.0
    if not top >= FLIP_MIN_LUMINANCE:
        raise UserError(f"{name} is black for HDR-FLIP: its brightest pixel has luminance "
                        f"{top:.3g} (negative values count as 0), below the "
                        f"{FLIP_MIN_LUMINANCE:.3g} that FLIP's exposure range needs")


def flip(test, ref, hdr: bool = True) -> tuple[float, np.ndarray]:
    """(mean FLIP error, magma error map (H, W, 3) float32 in [0, 1]).

    ``hdr``: both images linear radiance (HDR-FLIP, exposures chosen by FLIP from the
    reference). Otherwise both are sRGB-encoded display values in [0, 1] (LDR-FLIP).
    Non-finite values count as 0 and negatives are clamped (FLIP requires >= 0)."""
    import flip_evaluator
    a, b = _pair(test, ref)

    def prep(x):
        x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        x = np.maximum(x, 0.0) if hdr else np.clip(x, 0.0, 1.0)
        return np.ascontiguousarray(x, np.float32)

    b = prep(b)
    if hdr:
        check_flip_reference(b)
    err, mean, _ = flip_evaluator.evaluate(b, prep(a), "HDR" if hdr else "LDR")
    return float(mean), np.asarray(err, np.float32)


def _weights(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) box-filter matrix: row i averages input interval [i s, (i+1) s)."""
    s = n_in / n_out
    lo = np.arange(n_out)[:, None] * s
    hi = lo + s
    j = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def box_resample(image, resolution: tuple[int, int]) -> np.ndarray:
    """Resample (H, W, C) ``image`` to ``resolution`` = (W', H') with an area box filter."""
    a = np.asarray(image, np.float64)
    squeeze = a.ndim == 2
    if squeeze:
        a = a[:, :, None]
    w, h = resolution
    if w < 1 or h < 1:
        raise UserError(f"resolution must be >= 1x1, got {w}x{h}")
    if (a.shape[1], a.shape[0]) == (w, h):
        out = a.copy()
    else:
        wy, wx = _weights(a.shape[0], h), _weights(a.shape[1], w)
        out = np.einsum("yi,ijc,xj->yxc", wy, a, wx, optimize=True)
    return out[:, :, 0] if squeeze else out


def match_resolution(ref, resolution: tuple[int, int], what: str = "reference") -> np.ndarray:
    """``ref`` at ``resolution`` (W, H): box-resampled, with a warning, when it differs."""
    h, w = np.shape(ref)[:2]
    if (w, h) == tuple(resolution):
        return np.asarray(ref)
    aspect_note = ""
    if abs(w / h - resolution[0] / resolution[1]) > 0.01:
        aspect_note = " (aspect ratios differ: the image is stretched)"
    warnings.warn(f"{what} is {w}x{h}, resampled to {resolution[0]}x{resolution[1]} "
                  f"with a box filter{aspect_note}", stacklevel=2)
    return box_resample(ref, resolution)


def is_ldr_path(path) -> bool:
    return Path(path).suffix.lower() in LDR_SUFFIXES


def srgb_encode(linear) -> np.ndarray:
    """Linear -> sRGB display values in [0, 1] (clamped), as ``images.to_srgb8`` without
    the 8-bit quantisation."""
    x = np.clip(np.nan_to_num(np.asarray(linear, np.float64), nan=0.0, posinf=1.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(encoded) -> np.ndarray:
    """sRGB display values in [0, 1] -> linear."""
    x = np.clip(np.asarray(encoded, np.float64), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def nonfinite(image) -> tuple[int, tuple[int, int] | None]:
    """(pixels with a NaN or infinite channel, (x, y) of the first in row order or None)."""
    from ..core.images import first_set
    return first_set(~np.isfinite(rgb(image)).all(axis=2))


def compare(test, ref, ldr: bool = False) -> tuple[dict, np.ndarray]:
    """All metrics of ``test`` against ``ref`` (same resolution) and the FLIP map.

    ``ldr``: the images are sRGB display values (from PNGs): MSE and relMSE are computed on
    the decoded linear values and FLIP is LDR-FLIP on the display values. Otherwise both are
    linear HDR and FLIP is HDR-FLIP."""
    a, b = _pair(test, ref)
    if ldr:
        la, lb = srgb_decode(a), srgb_decode(b)
        f, fmap = flip(a, b, hdr=False)
    else:
        la, lb = a, b
        f, fmap = flip(a, b, hdr=True)
    return {"mse": mse(la, lb), "rel_mse": rel_mse(la, lb), "flip": f,
            "flip_mode": "LDR" if ldr else "HDR"}, fmap


def compare_files(image_path, ref_path) -> tuple[dict, np.ndarray]:
    """Metrics of an image file against a reference file. The reference is box-resampled to
    the image's resolution (with a warning) when they differ. LDR-FLIP if either file is an
    LDR format (PNG...; an EXR is then sRGB-encoded for the comparison), else HDR-FLIP."""
    from ..core.images import read_image
    img, _ = read_image(image_path)
    ref, _ = read_image(ref_path)
    img, ref = rgb(img), rgb(ref)
    for path, px in ((image_path, img), (ref_path, ref)):  # else MSE reads NaN, unexplained
        n, first = nonfinite(px)
        if n:
            warnings.warn(f"{path} has {n} pixel(s) with NaN or Inf (the first at x={first[0]}, "
                          f"y={first[1]}): MSE and relMSE are then NaN or Inf, and FLIP counts "
                          f"those values as 0", stacklevel=2)
    ldr = is_ldr_path(image_path) or is_ldr_path(ref_path)
    if ldr:
        if not is_ldr_path(image_path):
            img = srgb_encode(img)
        if not is_ldr_path(ref_path):
            ref = srgb_encode(ref)
    ref = match_resolution(ref, (img.shape[1], img.shape[0]), f"reference {ref_path}")
    if not ldr:
        check_flip_reference(ref, f"reference {ref_path}")
    return compare(img, ref, ldr=ldr)
