"""The environment's device buffer (cl/render/lights.h reads it): its map, the rotation into
the map's frame, and the 2-D piecewise-constant distribution that next-event estimation and
photon emission sample directions from.

Maps: latitude-longitude (pbrt-v3, Mitsuba: (u, v) = (phi / 2 pi, theta / pi), a texel's
solid angle shrinking with sin theta, so cells weigh luminance x sin theta and a direction's
pdf is p(u, v) / (2 pi^2 sin theta)), or pbrt-v4's equal-area octahedral square (Clarberg
2008: every texel the same solid angle, pdf p(u, v) / 4 pi).

Layout (float32, constants in clcache/core/layouts.py): ``ENV_HEADER`` floats (world-to-map
rotation row-major, W, H, layout, the image's rgb multiplier, 0), the marginal cdf over rows
(H + 1), each row's conditional cdf (H x (W + 1)), then the texels, rows from v = 0, rgb
each. The distribution's cells are the W x H texel rectangles of (u, v); a cell's weight is
the largest luminance among its texel's neighbours (the bilinear lookup reaches them), so no
direction with light gets pdf 0, plus the constant environments' share.
"""
from __future__ import annotations

import numpy as np

from ..core.errors import UserError
from ..core.layouts import (ENV_HEADER, ENV_LAYOUT_EQUAL_AREA, ENV_LAYOUT_MITSUBA,
                            ENV_LAYOUT_PBRT)
from ..scene.model import InfiniteLight

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
LAYOUTS = {"pbrt": ENV_LAYOUT_PBRT, "mitsuba": ENV_LAYOUT_MITSUBA,
           "equal-area": ENV_LAYOUT_EQUAL_AREA}
#: a uniform environment's stand-in (a constant one alone needs no map)
NO_MAP = np.zeros(ENV_HEADER + 4, np.float32)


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


def equal_area_to_square(d: np.ndarray) -> np.ndarray:
    """(N, 2) square coordinates in [0, 1]^2 of unit directions (N, 3) (pbrt-v4's
    EqualAreaSphereToSquare, with atan exact)."""
    x, y, z = np.abs(d[:, 0]), np.abs(d[:, 1]), np.abs(d[:, 2])
    r = np.sqrt(np.clip(1 - z, 0, None))
    a, b = np.maximum(x, y), np.minimum(x, y)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.where(a == 0, 0.0, np.arctan(np.where(a == 0, 0, b / a)) * 2 / np.pi)
    phi = np.where(x < y, 1 - phi, phi)
    v = phi * r
    u = r - v
    south = d[:, 2] < 0
    u, v = np.where(south, 1 - v, u), np.where(south, 1 - u, v)
    u, v = np.copysign(u, d[:, 0]), np.copysign(v, d[:, 1])
    return np.stack([0.5 * (u + 1), 0.5 * (v + 1)], axis=1)


def square_to_equal_area(p: np.ndarray) -> np.ndarray:
    """Unit directions of square points (N, 2) (pbrt-v4's EqualAreaSquareToSphere)."""
    u, v = 2 * p[:, 0] - 1, 2 * p[:, 1] - 1
    up, vp = np.abs(u), np.abs(v)
    sd = 1 - (up + vp)
    r = 1 - np.abs(sd)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.where(r == 0, 1.0, (vp - up) / np.where(r == 0, 1, r) + 1) * np.pi / 4
    z = np.copysign(1 - r * r, sd)
    s = r * np.sqrt(np.clip(2 - r * r, 0, None))
    return np.stack([np.copysign(np.cos(phi), u) * s, np.copysign(np.sin(phi), v) * s, z], 1)


def _texel_rows(layout: int, h: int, w: int, y: np.ndarray, x: np.ndarray):
    """Texel indices (y, x) of integer texel coordinates, wrapped as the layout does: lat-long
    repeats in x (pbrt's in y too, Mitsuba's clamps y); the octahedral square mirrors across
    its edges' midpoints (pbrt-v4's OctahedralSphere wrap)."""
    if layout == ENV_LAYOUT_EQUAL_AREA:
        out = (x < 0) | (x >= w)
        x = np.where(x < 0, -x - 1, np.where(x >= w, 2 * w - 1 - x, x))
        y = np.where(out, h - 1 - y, y)
        out = (y < 0) | (y >= h)
        y = np.where(y < 0, -y - 1, np.where(y >= h, 2 * h - 1 - y, y))
        x = np.where(out, w - 1 - x, x)
        return np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)
    y = np.mod(y, h) if layout == ENV_LAYOUT_PBRT else np.clip(y, 0, h - 1)
    return y, np.mod(x, w)


def cell_weights(img: np.ndarray, layout: int) -> np.ndarray:
    """(H, W) luminance of each texel's 3 x 3 neighbourhood's brightest, wrapped as the
    layout's lookup wraps."""
    lum = np.maximum(img.astype(np.float64) @ LUMINANCE, 0.0)
    h, w = lum.shape
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    out = lum.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            y, x = _texel_rows(layout, h, w, yy + dy, xx + dx)
            out = np.maximum(out, lum[y, x])
    return out


def pack_environment(light: InfiniteLight, const: np.ndarray) -> tuple[np.ndarray, float]:
    """The buffer for ``light``'s map plus the constant radiance ``const`` (rgb), and the
    integral over the sphere of its luminance (for its share of the light selection)."""
    img = np.asarray(light.image, np.float32)
    if img.ndim != 3 or img.shape[2] < 3 or min(img.shape[:2]) < 2:
        raise UserError(f"{light.where}: environment map of shape {img.shape}: needs at least "
                        f"2 x 2 RGB texels")
    h, w = img.shape[:2]
    layout = LAYOUTS[light.layout]
    if layout == ENV_LAYOUT_EQUAL_AREA and h != w:
        raise UserError(f"{light.where}: an equal-area environment map must be square, got "
                        f"{w} x {h}")
    img = img[:, :, :3]
    if not np.isfinite(img).all() or (img < 0).any():
        raise UserError(f"{light.where}: environment map has negative or non-finite texels")
    mult = np.asarray(light.radiance, np.float64)
    if layout == ENV_LAYOUT_EQUAL_AREA:
        solid = np.full((h, 1), 4 * np.pi / (w * h))
    else:
        solid = np.sin((np.arange(h) + 0.5) / h * np.pi)[:, None] * (2 * np.pi ** 2 / (w * h))
    clum = float(const @ LUMINANCE)
    f = (cell_weights(img, layout) * float(mult @ LUMINANCE) + clum) * solid
    # the luminance's integral: the map's own (not dilated) over its texels' solid angles
    lum = (img.astype(np.float64) @ LUMINANCE) * float(mult @ LUMINANCE) + clum
    integral = float((lum * solid).sum())
    rows = f.sum(axis=1)
    if not rows.sum() > 0:
        return NO_MAP, 0.0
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
    head[9:12] = (w, h, layout)
    head[12:15] = mult
    buf = np.concatenate([head, marg, cond.reshape(-1), img.reshape(-1)])
    return buf.astype(np.float32), integral


def env_uv(buf: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, 2) map coordinates of world directions (N, 3)."""
    head = buf[:ENV_HEADER].astype(np.float64)
    v = np.asarray(d, np.float64) @ head[:9].reshape(3, 3).T
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if int(head[11]) == ENV_LAYOUT_EQUAL_AREA:
        return equal_area_to_square(v)
    theta = np.arccos(np.clip(v[:, 2], -1, 1))
    phi = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)
    return np.stack([phi / (2 * np.pi), theta / np.pi], axis=1)


def env_radiance(buf: np.ndarray, const: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The environment's radiance towards world directions ``d`` (N, 3), in numpy: the
    reference that tests hold the kernels' lookup to."""
    head = buf[:ENV_HEADER].astype(np.float64)
    w, h, layout = int(head[9]), int(head[10]), int(head[11])
    img = buf[ENV_HEADER + (h + 1) + h * (w + 1):].reshape(h, w, 3).astype(np.float64)
    uv = env_uv(buf, d)
    fx = uv[:, 0] * w - 0.5
    fy = uv[:, 1] * (h - 1) if layout == ENV_LAYOUT_MITSUBA else uv[:, 1] * h - 0.5
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    tx, ty = (fx - x0)[:, None], (fy - y0)[:, None]

    def at(y, x):
        yy, xx = _texel_rows(layout, h, w, y, x)
        return img[yy, xx]
    a = at(y0, x0) * (1 - tx) + at(y0, x0 + 1) * tx
    b = at(y0 + 1, x0) * (1 - tx) + at(y0 + 1, x0 + 1) * tx
    return (a * (1 - ty) + b * ty) * head[12:15] + const
