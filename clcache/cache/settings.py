"""The cache's user-facing parameters (``--cutoff`` ... ``--hash-buckets`` of ``clcache
render``), their checks and the kernel options they select. Light to import: the CLI's
parser reads the choices from here.

Gather modes: "voxel" (the seed paper) sums the photons of the query's voxel with h = sqrt(2) w;
"neighbours" sums the 2x2x2 voxels nearest the query with h = w/2, the radius that block
always covers, so no photon of positive weight is missed and voxel faces leave no seams.
Cache modes: "full" stores every diffuse hit and replaces all light at the cut-off; "indirect"
stores hits after at least one bounce and adds the direct light at the cut-off, by NEE and an
emission-only BSDF ray weighted by MIS.
Schedules: "fixed" traces one cache for the whole render (the seed paper); "progressive"
renders in passes, each against a fresh cache whose kernel shrinks with the pass index
(clcache/cache/progressive.py), so the image converges to the path tracer's of the same depth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..core.checks import MAX_DEPTH, check_int
from ..render.settings import reads_cache
from ..core.errors import UserError

PLANE_FRACTION = 0.1
DEFAULT_VOXELS_PER_EXTENT = 16
#: A progressive cache's first voxel: half the fixed cache's, as its radius shrinks from there
#: (docs/PERF.md: Progressive cache)
PROGRESSIVE_VOXELS_PER_EXTENT = 32
MAX_BUCKETS = 1 << 30
#: Voxel widths, as multiples of the scene's extent, that the cache accepts: the kernels clamp
#: whatever float32 cannot hold (tests/test_cache.py renders 1e-38), but the host's float64
#: set-up squares and inverts the kernel width, which leaves float64's range past 1e+-150.
VOXEL_RANGE = (1e-60, 1e60)
GATHERS = ("voxel", "neighbours")
MODES = ("full", "indirect")
SCHEDULES = ("fixed", "progressive")
#: Knaus & Zwicker's alpha: a pass's kernel radius^2 shrinks as k^(alpha - 1) (measured:
#: docs/PERF.md: Progressive cache)
DEFAULT_ALPHA = 0.5


#: The cache ``clcache render`` uses without cache flags: the configuration best at equal
#: time on the shared scenes (README: The default cache)
RECOMMENDED = {"schedule": "progressive", "gather": "neighbours", "mode": "full", "cutoff": 1}
#: The seed paper's method (``--paper-cache``): one fixed cache, the voxel gather
PAPER = {"schedule": "fixed", "gather": "voxel", "mode": "full", "photons": 1000,
         "photon_depth": 3}

#: Camera samples a pass aims at: enough that a pass's cache rebuild (a few launches, ~1 ms
#: even for few photons) stays a few percent of it, few enough that a 2-second budget holds
#: several passes (docs/PERF.md: Progressive cache)
PASS_SAMPLES = 1 << 18
#: Photon paths a pass traces per camera sample it renders: fewer left the cache starved of
#: photons where little light reaches the view (docs/PERF.md: Progressive cache)
PHOTONS_PER_SAMPLE = 1 / 10
#: the caustic cache's voxel, against the main cache's: caustics are sharper than the
#: ambient light the main cache smooths (docs/PERF.md: Caustic cache)
CAUSTIC_VOXEL_FRACTION = 1 / 4
#: slots of a caustic photon path: the specular bounces it may take before its diffuse hit
CAUSTIC_PHOTON_DEPTH = 16
#: Most slots a photon path has (CacheSettings' photon_depth limit)
MAX_PHOTON_DEPTH = 64


def pass_spp(settings: CacheSettings | None, pixels: int) -> int:
    """Samples per pixel of a pass: the settings' ``pass_spp``, else PASS_SAMPLES' worth."""
    if settings is not None and settings.pass_spp:
        return settings.pass_spp
    return max(1, round(PASS_SAMPLES / max(pixels, 1)))


def pass_photons(pixels: int, spp: int, per_sample: float = PHOTONS_PER_SAMPLE) -> int:
    """Default photon paths of a pass that renders ``spp`` samples of ``pixels`` pixels."""
    return max(64, round(per_sample * pixels * spp))


def full_photon_depth(max_depth: int, cutoff: int) -> int:
    """Photon slots that let a photon path complete any camera path of ``max_depth``
    scattering events cut off at ``cutoff``."""
    return min(MAX_PHOTON_DEPTH, max(1, max_depth - cutoff))


@dataclass
class CacheSettings:
    """User-facing cache parameters (``--cutoff`` ... ``--hash-buckets`` of ``clcache render``);
    the defaults are the seed paper's method (PAPER), the CLI's are RECOMMENDED. Progressive:
    ``photons`` and ``photon_depth`` are a pass's."""
    cutoff: int = 3
    photons: int = 1000
    photon_depth: int = 3
    voxel: float | None = None        # None: scene extent / DEFAULT_VOXELS_PER_EXTENT
    gather: str = "voxel"
    mode: str = "full"
    buckets: int | None = None        # None: power of two >= 2 * stored photons
    schedule: str = "fixed"
    alpha: float = DEFAULT_ALPHA      # progressive: the radius schedule
    pass_spp: int | None = None       # progressive: samples per pixel a pass; None: auto
    caustic_photons: int = 0          # caustic cache's photon paths (a pass's); 0: none
    caustic_glossy: bool = True       # its chains go on by glossy lobes too, not delta alone

    @property
    def progressive(self) -> bool:
        return self.schedule == "progressive"

    @classmethod
    def chosen(cls, given: dict, max_depth: int, pixels: int,
               paper: bool = False) -> "CacheSettings":
        """The settings of the options a user gave (``given``: field -> value, None where
        not given) over RECOMMENDED, or over PAPER with ``paper``. Progressive photons and
        photon depth not given follow the pass (pass_photons) and the depth
        (full_photon_depth); fixed ones are the dataclass's."""
        base = PAPER if paper else RECOMMENDED
        s = cls(**{**base, **{k: v for k, v in given.items() if v is not None}})
        if s.progressive and given.get("photons") is None:
            s.photons = pass_photons(pixels, pass_spp(s, pixels))
        if s.progressive and given.get("photon_depth") is None:
            s.photon_depth = full_photon_depth(max_depth, s.cutoff)
        return s.validate()

    def validate(self) -> "CacheSettings":
        check_int("cutoff", self.cutoff, 0, MAX_DEPTH)
        check_int("photons", self.photons, 0, 1 << 27)
        check_int("photon_depth", self.photon_depth, 1, MAX_PHOTON_DEPTH)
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
        if self.schedule not in SCHEDULES:
            raise UserError(f"cache schedule must be one of {', '.join(SCHEDULES)}, got "
                            f"{self.schedule!r}")
        if not (isinstance(self.alpha, (int, float)) and 0 < self.alpha < 1):
            raise UserError(f"alpha must be in (0, 1), got {self.alpha!r}")
        if self.pass_spp is not None:
            check_int("pass_spp", self.pass_spp, 1, 1 << 20)
        check_int("caustic_photons", self.caustic_photons, 0, 1 << 27)
        if self.progressive and self.gather == "voxel":
            raise UserError("the progressive cache needs the neighbours gather: the voxel "
                            "gather truncates its kernel at the voxel, a bias no pass removes")
        return self

    def with_default_caustic(self, scene_has_chains: bool) -> "CacheSettings":
        """These settings with the caustic cache ``clcache render`` adds unless told: as many
        photon paths as the main cache's where its cut-off is >= 2 and the scene has surfaces
        a caustic chain bounces off (chain_faces); none at cut-off 1, where the main cache,
        read at the second vertex, already holds the photons that came through such chains
        (docs/PERF.md: Caustic cache)."""
        on = scene_has_chains and self.cutoff >= 2
        return replace(self, caustic_photons=self.photons if on else 0)

    def caustic(self) -> "CacheSettings | None":
        """The caustic cache's settings (None without caustic photons): light -> specular+ ->
        diffuse photons, the neighbours gather, a CAUSTIC_VOXEL_FRACTION of the voxel, the
        same schedule."""
        if not self.caustic_photons:
            return None
        return replace(self, photons=self.caustic_photons, photon_depth=CAUSTIC_PHOTON_DEPTH,
                       gather="neighbours", mode="full", caustic_photons=0,
                       voxel=None if self.voxel is None else self.voxel * CAUSTIC_VOXEL_FRACTION,
                       buckets=None)

    def read_by(self, max_depth: int) -> bool:
        """Whether a render of ``max_depth`` reads a cache of these settings."""
        return reads_cache(self.cutoff, max_depth)

    def voxel_width(self, extent: float, caustic: bool = False) -> float:
        """The voxel width for a scene of ``extent`` (of its caustic cache with ``caustic``);
        UserError outside VOXEL_RANGE."""
        if self.voxel is None:
            per = PROGRESSIVE_VOXELS_PER_EXTENT if self.progressive else DEFAULT_VOXELS_PER_EXTENT
            return max(extent, 1e-30) / per * (CAUSTIC_VOXEL_FRACTION if caustic else 1.0)
        lo, hi = (f * max(extent, 1e-30) for f in VOXEL_RANGE)
        if not lo <= self.voxel <= hi:
            raise UserError(f"voxel width {self.voxel:g} is outside [{lo:.3g}, {hi:.3g}], "
                            f"{VOXEL_RANGE[0]:g} to {VOXEL_RANGE[1]:g} times the scene's "
                            f"extent {extent:.4g}, the widths the cache can resolve")
        return float(self.voxel)

    def defines(self) -> dict[str, int]:
        return {"CACHE": 1, "CACHE_GATHER_NEIGHBOURS": int(self.gather == "neighbours"),
                "CACHE_INDIRECT": int(self.mode == "indirect"),
                "CACHE_STORE_FIRST": int(self.mode == "full")}
