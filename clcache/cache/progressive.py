"""The progressive cache: a render in passes, each against a fresh photon cache whose kernel
shrinks with the pass index, as in probabilistic progressive photon mapping (Knaus & Zwicker
2011). Pass k (1, 2, ...) traces its own photons (a random stream of its own) into a grid of
radius h_k with

    h_k^2 = h_1^2 * prod_{j=1}^{k-1} (j + alpha) / (j + 1)   (~ k^(alpha - 1) as k grows),

and renders its samples against it; the image is the mean over all samples. A pass's
estimate has a bias O(h_k^2) and a variance O(1 / (N h_k^2)); with 0 < alpha < 1 both vanish
in the mean over passes, so the image converges to the path tracer's at the same depth,
which the fixed cache (one h, one set of photons) never does. The kernel must cover its whole
support for that, hence the neighbours gather (the seed's voxel gather truncates it).

Photon paths end by Russian roulette; their slots (photon_depth) default to the render's
max depth less the cut-off, so a photon path may scatter as often as the camera path it
completes and the estimator covers the same paths as the path tracer of that max depth.
"""
from __future__ import annotations

import math
from dataclasses import replace

from .photon_cache import PhotonCache
from .settings import CacheSettings

def radius2_scale(k: int, alpha: float) -> float:
    """h_k^2 / h_1^2 for pass k >= 1: the product above, as Gamma functions
    (Gamma(k + alpha) / Gamma(1 + alpha)) / Gamma(k + 1)."""
    return math.exp(math.lgamma(k + alpha) - math.lgamma(1 + alpha) - math.lgamma(k + 1))


def pass_seed(seed: int, k: int) -> int:
    """The photon stream of pass k: splitmix64 of (seed, k), so no two passes (nor seeds)
    share photons."""
    z = (seed * 0x9E3779B97F4A7C15 + k * 0xBF58476D1CE4E5B9 + 0x94D049BB133111EB) % 2 ** 64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) % 2 ** 64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) % 2 ** 64
    return z ^ (z >> 31)


class ProgressiveCache:
    """The caches of a progressive render of one DeviceScene, one a pass."""

    def __init__(self, dscene, settings: CacheSettings, seed: int = 0, caustic: bool = False):
        self.settings = settings.validate()
        self.dscene, self.seed, self.caustic = dscene, seed, caustic
        # pass 1's voxel (a caustic cache's: a fraction of the main's, unless given)
        self.voxel = settings.voxel_width(dscene.extent / dscene.accel.unit,
                                          caustic and settings.voxel is None)

    def voxel_at(self, k: int) -> float:
        """Pass k's voxel width (scene units): the neighbours gather's h is w / 2."""
        return self.voxel * math.sqrt(radius2_scale(k, self.settings.alpha))

    def cache(self, k: int) -> PhotonCache:
        """Pass k's cache: its own photons, traced and sorted now."""
        s = replace(self.settings, voxel=self.voxel_at(k))
        # (a caustic cache's photons: a stream of their own)
        seed = pass_seed(self.seed ^ 0xC4057C, k) if self.caustic else pass_seed(self.seed, k)
        return PhotonCache(self.dscene, s, seed, self.caustic)
