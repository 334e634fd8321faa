"""The pixel filter's kernel options (cl/render/filter.h): the scene's PixelFilter as -D
values, splatted or sampled as it asks, with the reach of its splats and the bounds of its
sampling computed here once. The unit box, every scene's default, compiles no filter code."""
from __future__ import annotations

import math

import numpy as np

from ..core.errors import UserError
from ..core.layouts import FILTER_KINDS
from ..scene.model import PixelFilter

KIND_IDS = {k: i + 1 for i, k in enumerate(FILTER_KINDS)}  # as core/layouts.h defines them


def filter_1d(pf: PixelFilter, x: np.ndarray, r: float) -> np.ndarray:
    """One axis of the filter (as cl/render/filter.h evaluates it)."""
    x = np.asarray(x, np.float64)
    if pf.kind == "box":
        return np.where(np.abs(x) <= r, 1.0, 0.0)
    if pf.kind == "tent":
        return np.maximum(0.0, r - np.abs(x))
    if pf.kind == "gaussian":
        k = -0.5 / pf.sigma ** 2
        return np.maximum(0.0, np.exp(k * x * x) - math.exp(k * r * r))
    a, b, c = np.abs(2 * x / r), pf.b, pf.c
    outer = ((-b - 6 * c) * a ** 3 + (6 * b + 30 * c) * a ** 2 + (-12 * b - 48 * c) * a
             + (8 * b + 24 * c)) / 6
    inner = ((12 - 9 * b - 6 * c) * a ** 3 + (-18 + 12 * b + 6 * c) * a ** 2 + (6 - 2 * b)) / 6
    return np.where(a > 2, 0.0, np.where(a > 1, outer, inner))


def is_unit_box(pf: PixelFilter) -> bool:
    return pf.kind == "box" and pf.radius == (0.5, 0.5)


def splat_reach(pf: PixelFilter) -> tuple[int, int]:
    """How many pixels away, per axis, a splatted sample still counts: one uniform in pixel 0
    lies within (-r, r) of pixel d's centre for |d| < r + 1/2. (0, 0) where nothing splats."""
    if not pf.splat or is_unit_box(pf):
        return 0, 0
    nx, ny = (math.ceil(r + 0.5) - 1 for r in pf.radius)
    return nx, ny


def splat_margin(pf: PixelFilter, width: int) -> int:
    """How far, in row-major pixel indices, a splatted sample still counts: the pixels
    a .. b of a wave or a task reach a - margin .. b + margin."""
    nx, ny = splat_reach(pf)
    return ny * width + nx


def filter_defines(pf: PixelFilter) -> dict:
    """-D options for ``pf``; none for the unit box (the kernels' default)."""
    problem = pf.problem()
    if problem:
        raise UserError(f"pixel filter: {problem}")
    if is_unit_box(pf):
        return {}
    out = {"PIXEL_FILTER": KIND_IDS[pf.kind], "FILTER_RX": _f(pf.radius[0]),
           "FILTER_RY": _f(pf.radius[1])}
    if pf.kind == "gaussian":
        out["FILTER_SIGMA"] = _f(pf.sigma)
    if pf.kind == "mitchell":
        out.update(FILTER_B=_f(pf.b), FILTER_C=_f(pf.c))
    if pf.splat:
        nx, ny = splat_reach(pf)
        return {**out, "FILTER_SPLAT": 1, "FILTER_NX": nx, "FILTER_NY": ny}
    weight, peak = 1.0, 0.0
    for r in pf.radius:
        x = np.linspace(-r, r, 20001)
        f = filter_1d(pf, x, r)
        area, mass = np.trapezoid(f, x), np.trapezoid(np.abs(f), x)
        if not area > 0:
            raise UserError(f"pixel filter {pf.kind}: its integral is not positive at radius "
                            f"{r}")
        weight *= mass / area
        peak = max(peak, float(np.abs(f).max()))
    out["FILTER_WEIGHT"] = _f(weight)
    if pf.kind in ("gaussian", "mitchell"):  # rejection: its bound, a little above the peak
        out["FILTER_MAX"] = _f(1.0001 * peak)
    return out


def _f(v) -> str:
    return f"{float(v)!r}f"
