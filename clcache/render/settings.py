"""What one render is asked for (``RenderSettings``) and the one rule for whether a render
reads a cache. Used by the integrator, the pipeline and the CLI."""
from __future__ import annotations

from dataclasses import dataclass

from ..core.checks import MAX_DEPTH, check_int
from ..core.errors import UserError

#: The kernels index a pixel's samples with a 32-bit int (generate's s0 and i / npix).
MAX_SAMPLE = (1 << 31) - 1


@dataclass(frozen=True)
class Roulette:
    """Russian roulette of camera paths (cl/render/wavefront.cl): from ``start`` scattering
    events on, a path survives with probability min(``max_survival``, max(beta x eta^2) /
    ``threshold``): only paths whose throughput is below the threshold are at risk. The
    defaults are measured (docs/PERF.md: Russian roulette)."""
    start: int = 3
    max_survival: float = 1.0
    threshold: float = 1.0

    def defines(self) -> dict:
        check_int("roulette start", self.start, 1, MAX_DEPTH)
        if not 0.0 < self.max_survival <= 1.0:
            raise UserError(f"roulette max_survival must be in (0, 1], got "
                            f"{self.max_survival!r}")
        if not 0.0 < self.threshold <= 1e3:
            raise UserError(f"roulette threshold must be in (0, 1000], got {self.threshold!r}")
        return {"RR_START_DEPTH": self.start, "RR_MAX_SURVIVAL": f"{self.max_survival!r}f",
                "RR_INV_THRESHOLD": f"{1.0 / self.threshold!r}f"}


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
