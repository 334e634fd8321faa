"""What one render is asked for (``RenderSettings``), the camera's screen window, and the one
rule for whether a render reads a cache. Used by the integrator, the pipeline and the CLI."""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..core.checks import MAX_DEPTH, check_int

#: The kernels index a pixel's samples with a 32-bit int (generate's s0 and i / npix).
MAX_SAMPLE = (1 << 31) - 1


@dataclass
class RenderSettings:
    """Samples per pixel, depth (scattering events, pbrt's convention: 1 = direct light only;
    Mitsuba's max_depth is one more), resolution and seed."""
    spp: int
    max_depth: int
    resolution: tuple[int, int]
    seed: int = 0

    def validate(self) -> "RenderSettings":
        check_int("spp", self.spp, 1, MAX_SAMPLE)
        check_int("max_depth", self.max_depth, 0, MAX_DEPTH)
        w, h = self.resolution
        check_int("resolution width", w, 1, 1 << 15)
        check_int("resolution height", h, 1, 1 << 15)
        check_int("seed", self.seed, 0, (1 << 63) - 1)
        return self


def reads_cache(cutoff: int, max_depth: int) -> bool:
    """Whether a render of ``max_depth`` reads a cache at ``cutoff``: only paths of depth
    >= cutoff reach it, and one at max_depth only collects emission."""
    return cutoff < max_depth


def screen_scale(fov_deg: float, width: int, height: int) -> tuple[float, float]:
    """Half extents of the screen window at unit distance (pbrt: fov spans the shorter axis)."""
    t = math.tan(math.radians(fov_deg) / 2)
    aspect = width / height
    return (t * aspect, t) if aspect >= 1 else (t, t / aspect)
