"""The environment's device buffer (cl/render/lights.h reads it): its map, the rotation into
the map's frame, and the 2-D piecewise-constant distribution that next-event estimation and
photon emission sample directions from, by luminance times sin theta (pbrt-v3's and Mitsuba's
choice; a lat-long map's texels near the poles cover less solid angle).

Layout (float32, constants in clcache/core/layouts.py): ``ENV_HEADER`` floats (world-to-map
rotation row-major, W, H, layout, the image's rgb multiplier, 0), the marginal cdf over rows
(H + 1), each row's conditional cdf (H x (W + 1)), then the texels, rows from theta = 0, rgb
each. The distribution's cells are the W x H rectangles of (u, v) = (phi / 2 pi, theta / pi);
a cell's weight is the largest luminance among its texel's neighbours (the bilinear lookup
reaches them), so no direction with light gets pdf 0, plus the constant environments' share.
A direction's solid-angle pdf is then p(u, v) / (2 pi^2 sin theta).
"""
from __future__ import annotations

import numpy as np

from ..core.errors import UserError
from ..core.layouts import ENV_HEADER, ENV_LAYOUT_MITSUBA, ENV_LAYOUT_PBRT
from ..scene.model import InfiniteLight

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
#: a uniform environment's stand-in (a constant one alone needs no map)
_NO_MAP = np.zeros(ENV_HEADER + 4, np.float32)


def environment(lights: list[InfiniteLight]) -> tuple[InfiniteLight | None, np.ndarray]:
    """The image environment among ``lights`` (at most one) and the constant ones' summed
    radiance."""
    images = [i for i in lights if i.image is not None]
    if len(images) > 1:
        raise UserError(f"{images[1].where}: a second image environment (only one is "
                        f"supported; the first is at {images[0].where})")
    const = np.sum([i.radiance for i in lights if i.image is None], axis=0) \
        if len(images) < len(lights) else np.zeros(3)
    return (images[0] if images else None), np.asarray(const, np.float64).reshape(3)


def cell_weights(img: np.ndarray, layout: str) -> np.ndarray:
    """(H, W) luminance of each texel's 3 x 3 neighbourhood's brightest (repeat in phi; in
    theta repeat for pbrt's layout, clamp for Mitsuba's)."""
    lum = np.maximum(img.astype(np.float64) @ LUMINANCE, 0.0)
    out = lum.copy()
    for dy in (-1, 0, 1):
        if layout == "pbrt":
            rows = np.roll(lum, dy, axis=0)
        else:
            idx = np.clip(np.arange(lum.shape[0]) - dy, 0, lum.shape[0] - 1)
            rows = lum[idx]
        for dx in (-1, 0, 1):
            out = np.maximum(out, np.roll(rows, dx, axis=1))
    return out


def pack_environment(light: InfiniteLight, const: np.ndarray) -> tuple[np.ndarray, float]:
    """The buffer for ``light``'s map plus the constant radiance ``const`` (rgb), and the
    integral over the sphere of its luminance (for its share of the light selection)."""
    img = np.asarray(light.image, np.float32)
    h, w = img.shape[:2]
    if img.ndim != 3 or img.shape[2] < 3 or h < 2 or w < 2:
        raise UserError(f"{light.where}: environment map of shape {img.shape}: needs at least "
                        f"2 x 2 RGB texels")
    img = img[:, :, :3]
    if not np.isfinite(img).all() or (img < 0).any():
        raise UserError(f"{light.where}: environment map has negative or non-finite texels")
    mult = np.asarray(light.radiance, np.float64)
    theta = (np.arange(h) + 0.5) / h * np.pi
    sin = np.sin(theta)[:, None]
    clum = float(const @ LUMINANCE)
    f = (cell_weights(img, light.layout) * float(mult @ LUMINANCE) + clum) * sin
    # the luminance's integral: the map's own (not dilated) over its cells' solid angles
    lum = (img.astype(np.float64) @ LUMINANCE) * float(mult @ LUMINANCE) + clum
    integral = float((lum * sin).sum() * (2 * np.pi / w) * (np.pi / h))
    rows = f.sum(axis=1)
    if not rows.sum() > 0:
        return _NO_MAP, 0.0
    marg = np.concatenate([[0.0], np.cumsum(rows) / rows.sum()])
    marg[-1] = 1.0
    safe = np.where(rows[:, None] > 0, f, 1.0)  # an unlit row (never chosen): uniform
    cond = np.concatenate([np.zeros((h, 1)), np.cumsum(safe, axis=1) /
                           safe.sum(axis=1, keepdims=True)], axis=1)
    cond[:, -1] = 1.0
    m = np.asarray(light.to_map if light.to_map is not None else np.eye(3), np.float64)
    u, _, vt = np.linalg.svd(m)  # the nearest rotation (a file's scale does not matter)
    head = np.zeros(ENV_HEADER)
    head[:9] = (u @ vt).reshape(-1)
    head[9:12] = (w, h, ENV_LAYOUT_MITSUBA if light.layout == "mitsuba" else ENV_LAYOUT_PBRT)
    head[12:15] = mult
    buf = np.concatenate([head, marg, cond.reshape(-1), img.reshape(-1)])
    return buf.astype(np.float32), integral


def env_radiance(buf: np.ndarray, const: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The environment's radiance towards world directions ``d`` (N, 3), in numpy: the
    reference that tests hold the kernels' lookup to."""
    head = buf[:ENV_HEADER].astype(np.float64)
    m = head[:9].reshape(3, 3)
    w, h, layout = int(head[9]), int(head[10]), int(head[11])
    img = buf[ENV_HEADER + (h + 1) + h * (w + 1):].reshape(h, w, 3).astype(np.float64)
    v = (np.asarray(d, np.float64) @ m.T)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    theta = np.arccos(np.clip(v[:, 2], -1, 1))
    phi = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)
    fx = phi / (2 * np.pi) * w - 0.5
    if layout == ENV_LAYOUT_PBRT:
        fy = theta / np.pi * h - 0.5
    else:
        fy = theta / np.pi * (h - 1)
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    tx, ty = (fx - x0)[:, None], (fy - y0)[:, None]

    def row(y):
        return np.mod(y, h) if layout == ENV_LAYOUT_PBRT else np.clip(y, 0, h - 1)
    a = img[row(y0), np.mod(x0, w)] * (1 - tx) + img[row(y0), np.mod(x0 + 1, w)] * tx
    b = img[row(y0 + 1), np.mod(x0, w)] * (1 - tx) + img[row(y0 + 1), np.mod(x0 + 1, w)] * tx
    return (a * (1 - ty) + b * ty) * head[12:15] + const
