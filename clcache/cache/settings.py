"""The cache's user-facing parameters (``--cutoff`` ... ``--hash-buckets`` of ``clcache
render``), their checks and the kernel options they select. Light to import: the CLI's
parser reads the choices from here.

Gather modes: "voxel" (the seed paper) sums the photons of the query's voxel with h = sqrt(2) w;
"neighbours" sums the 2x2x2 voxels nearest the query with h = w/2, the radius that block
always covers, so no photon of positive weight is missed and voxel faces leave no seams.
Cache modes: "full" stores every diffuse hit and replaces all light at the cut-off; "indirect"
stores hits after at least one bounce and adds the direct light at the cut-off, by NEE and an
emission-only BSDF ray weighted by MIS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..core.checks import MAX_DEPTH, check_int
from ..render.settings import reads_cache
from ..core.errors import UserError

PLANE_FRACTION = 0.1
DEFAULT_VOXELS_PER_EXTENT = 16
MAX_BUCKETS = 1 << 30
#: Voxel widths, as multiples of the scene's extent, that the cache accepts: the kernels clamp
#: whatever float32 cannot hold (tests/test_cache.py renders 1e-38), but the host's float64
#: set-up squares and inverts the kernel width, which leaves float64's range past 1e+-150.
VOXEL_RANGE = (1e-60, 1e60)
GATHERS = ("voxel", "neighbours")
MODES = ("full", "indirect")


@dataclass
class CacheSettings:
    """User-facing cache parameters (``--cutoff`` ... ``--hash-buckets`` of ``clcache render``)."""
    cutoff: int = 3
    photons: int = 1000
    photon_depth: int = 3
    voxel: float | None = None        # None: scene extent / DEFAULT_VOXELS_PER_EXTENT
    gather: str = "voxel"
    mode: str = "full"
    buckets: int | None = None        # None: power of two >= 2 * stored photons

    def validate(self) -> "CacheSettings":
        check_int("cutoff", self.cutoff, 0, MAX_DEPTH)
        check_int("photons", self.photons, 0, 1 << 27)
        check_int("photon_depth", self.photon_depth, 1, 64)
        if self.voxel is not None and not (isinstance(self.voxel, (int, float)) and
                                           math.isfinite(self.voxel) and self.voxel > 0):
            raise UserError(f"voxel width must be a finite number > 0, got {self.voxel!r}")
        if self.gather not in GATHERS:
            raise UserError(f"cache gather must be one of {', '.join(GATHERS)}, "
                             f"got {self.gather!r}")
        if self.mode not in MODES:
            raise UserError(f"cache mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.buckets is not None:
            check_int("hash_buckets", self.buckets, 1, MAX_BUCKETS)
        return self

    def read_by(self, max_depth: int) -> bool:
        """Whether a render of ``max_depth`` reads a cache of these settings."""
        return reads_cache(self.cutoff, max_depth)

    def voxel_width(self, extent: float) -> float:
        """The voxel width for a scene of ``extent``; UserError outside VOXEL_RANGE."""
        if self.voxel is not None:
            lo, hi = (f * max(extent, 1e-30) for f in VOXEL_RANGE)
            if not lo <= self.voxel <= hi:
                raise UserError(f"voxel width {self.voxel:g} is outside [{lo:.3g}, {hi:.3g}], "
                                f"{VOXEL_RANGE[0]:g} to {VOXEL_RANGE[1]:g} times the scene's "
                                f"extent {extent:.4g}, the widths the cache can resolve")
            return float(self.voxel)
        return max(extent, 1e-30) / DEFAULT_VOXELS_PER_EXTENT

    def defines(self) -> dict[str, int]:
        return {"CACHE": 1, "CACHE_GATHER_NEIGHBOURS": int(self.gather == "neighbours"),
                "CACHE_INDIRECT": int(self.mode == "indirect"),
                "CACHE_STORE_FIRST": int(self.mode == "full")}
