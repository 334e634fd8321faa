"""The one assembly point: scene -> device scene (its BVH inside) -> photon cache -> renderer.

The CLI, ``reference``, ``sweep`` and the Python API all render through a Pipeline, so the
rule for whether a render reads the cache (clcache/render/settings.py: ``reads_cache``) and
the warm-up before anything is timed are written once.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

from .accel.accel import planes_size
from .cache.photon_cache import SLOT_BYTES, SORTED_BYTES, PhotonCache
from .cache.progressive import ProgressiveCache
from .cache.settings import CacheSettings, pass_spp
from .core.device import Device
from .core.memory import MemoryPlan, Part
from .render.device_scene import DeviceScene
from .render.film import PIXEL_BYTES, Film
from .render.integrator import DEFAULT_MAX_PATHS, PATH_BYTES, Renderer
from .render.settings import RenderSettings, Roulette
from .render.textures import texel_bytes
from .scene.model import Scene

# compile_kernels builds its cache with at most this many photons: by then the build's launches
# that grow with the photon count (ray pairs, slots, stored photons) have reached SMALL_GRID
WARM_PHOTONS = 1 << 17
#: Host bytes a triangle takes at the peak of loading and the BVH build, and device bytes of
#: its nodes (docs/PERF.md: Memory)
HOST_TRIANGLE_BYTES = 1024
NODE_TRIANGLE_BYTES = 64


def memory_plan(scene: Scene, device: Device, settings: RenderSettings,
                cache_settings: CacheSettings | None = None,
                max_paths: int = DEFAULT_MAX_PATHS, films: int = 1) -> MemoryPlan:
    """What a render of ``scene`` with these settings will allocate, part by part, before
    any of it is (``films``: how many images of its resolution the run keeps)."""
    w, h = settings.resolution
    n_tri = scene.num_triangles
    paths = min(max_paths, w * h * settings.spp)
    parts = [Part("film", films * PIXEL_BYTES * w * h, False, "pixels of --resolution",
                  w * h, films * PIXEL_BYTES),
             Part("scene and BVH build", HOST_TRIANGLE_BYTES * n_tri, False),
             Part("triangles and nodes", 4 * planes_size(n_tri) + NODE_TRIANGLE_BYTES * n_tri,
                  True),
             Part("textures", texel_bytes(scene), True),
             Part("path state", PATH_BYTES * paths, True, "--max-paths", paths, PATH_BYTES)]
    cs = cache_settings
    if cs is not None:
        # every slot may store a photon: the trace's slots, the sort's rows, and default
        # buckets up to 4 a stored photon (a power of two >= 2x), 8 bytes each
        per = cs.photon_depth * (SLOT_BYTES + SORTED_BYTES + (0 if cs.buckets else 32))
        parts.append(Part("photons", per * cs.photons, True, "--photons", cs.photons, per))
        if cs.buckets:
            parts.append(Part("hash buckets", 8 * cs.buckets, True, "--hash-buckets",
                              cs.buckets, 8))
    return MemoryPlan(parts, device.global_mem, device.host_memory)


@dataclass
class Passes:
    """What a render in passes (:meth:`Pipeline.render_passes`) has done, kept current after
    every pass so that an interrupted render reports what its film holds."""
    pass_spp: int
    budget_s: float | None = None
    passes: int = 0
    spp: int = 0
    render_s: float = 0.0
    timings: dict = field(default_factory=lambda: {"photon_trace": 0.0, "photon_sort": 0.0})
    photons_traced: int = 0
    cache: PhotonCache | None = None  # the latest pass's, or the fixed cache
    caustic: PhotonCache | None = None  # likewise, the caustic cache (caustic_photons > 0)

    @property
    def rebuild_s(self) -> float:
        """Photon trace and sort, every pass's."""
        return sum(self.timings.values())

    @property
    def elapsed_s(self) -> float:
        return self.render_s + self.rebuild_s

    def add_cache(self, cache: PhotonCache) -> None:
        if cache.caustic:
            self.caustic = cache
        else:
            self.cache = cache
        self.photons_traced += cache.photons_traced
        for k, v in cache.timings.items():
            self.timings[k] += v

    def stats(self) -> dict:
        return {"passes": self.passes, "pass_spp": self.pass_spp, "spp": self.spp,
                "budget_s": self.budget_s, "render_s": self.render_s,
                "rebuild_s": self.rebuild_s, "photons_traced": self.photons_traced}


class Pipeline:
    """A scene on a device with its renderer; builds photon caches and renders with them."""

    def __init__(self, scene: Scene, device: Device | None = None,
                 max_paths: int = DEFAULT_MAX_PATHS, debug_nan: bool = False,
                 roulette: Roulette = Roulette()):
        self.dscene = DeviceScene(scene, device, debug_nan)
        self.renderer = Renderer(self.dscene, max_paths, roulette)
        self.scene, self.device, self.accel = scene, self.dscene.device, self.dscene.accel
        self.timings = {**self.dscene.timings, "build_kernels": self.renderer.build_kernels_s}

    @property
    def lights(self):
        return self.dscene.lights

    @property
    def features(self) -> list[str]:
        return self.dscene.features

    @property
    def max_paths(self) -> int:
        return self.renderer.max_paths

    @property
    def nan_report(self) -> str | None:
        return self.renderer.nan_report

    @property
    def dropped_samples(self) -> int:
        """Samples dropped so far as not finite (cl/render/film.cl: accumulate)."""
        return self.renderer.dropped_samples

    @staticmethod
    def cache_read(cache_settings: CacheSettings | None, max_depth: int) -> bool:
        """Whether a render of ``max_depth`` with these cache settings reads the cache."""
        return cache_settings is not None and cache_settings.read_by(max_depth)

    def build_cache(self, settings: CacheSettings, seed: int = 0) -> PhotonCache:
        """Trace and sort the photon cache for this scene."""
        return PhotonCache(self.dscene, settings, seed)

    def compile_kernels(self, settings: RenderSettings, cache_settings=None,
                        seed: int = 0) -> float:
        """Compile every kernel that building a cache with ``cache_settings`` (None: no
        cache) and rendering ``settings`` will launch; returns the seconds it took. The cache
        is built once with at most WARM_PHOTONS photons whenever ``cache_settings`` are given,
        read by the render or not (the CLI builds one for --aov cache and --export-photons
        alone), with the same launch shapes as the real build up to there and the same -D
        options, so the render's cache-reading shade compiles too where it reads the cache."""
        t0 = time.perf_counter()
        settings.validate()
        cache = caustic = None
        if cache_settings is not None:
            cache = self.build_cache(replace(cache_settings, photons=min(
                cache_settings.photons, WARM_PHOTONS)), seed)
            if cache_settings.caustic_photons:
                caustic = self.build_caustic_cache(replace(cache_settings, caustic_photons=min(
                    cache_settings.caustic_photons, WARM_PHOTONS)), seed)
        self.renderer.compile_kernels(settings, cache, caustic)
        return time.perf_counter() - t0

    def render_passes(self, settings: RenderSettings, cache_settings: CacheSettings | None,
                      film: Film, budget_s: float | None = None, progress=None,
                      on_pass=None, log: Passes | None = None, first_pass: int = 1,
                      sample_offset: int = 0, pixels: tuple[int, int] | None = None
                      ) -> Passes:
        """Render up to ``settings.spp`` samples per pixel into ``film`` in passes, and with
        ``budget_s`` only while the next pass is expected to end within that many seconds of
        photon tracing, sorting and rendering (the first pass always runs).

        A fixed cache (``cache_settings.schedule`` "fixed") is built once, first; a
        progressive one is rebuilt for every pass (pass ``first_pass``, ``first_pass`` + 1,
        ... of the schedule: clcache/cache/progressive.py); no cache settings: plain path
        tracing. A pass renders ``pass_spp`` samples per pixel (the schedule's, which time
        budgets use for every kind). ``on_pass(log)`` is called after every pass;
        ``progress(done, total)`` as waves finish (seconds with a budget, else samples).
        ``log`` (returned) is updated as passes finish, so it stays right when an interrupt
        ends the render."""
        s = settings.validate()
        w, h = s.resolution
        npix = (pixels[1] - pixels[0]) if pixels else w * h
        cs = cache_settings
        log = log or Passes(pass_spp(cs, w * h), budget_s)  # the image's passes, in any band
        per = log.pass_spp
        prog = ProgressiveCache(self.dscene, cs, s.seed) if cs and cs.progressive else None
        ccs = cs.caustic() if cs is not None else None
        cprog = ProgressiveCache(self.dscene, ccs, s.seed, caustic=True) \
            if ccs is not None and ccs.progressive else None
        if cs is not None and prog is None:
            log.add_cache(self.build_cache(cs, s.seed))
        if ccs is not None and cprog is None:
            log.add_cache(PhotonCache(self.dscene, ccs, s.seed ^ 0xC4057C, caustic=True))
        last = None  # the last pass's seconds
        while log.spp < s.spp:
            n = min(per, s.spp - log.spp)
            if budget_s is not None and last is not None and \
                    log.elapsed_s + last * n / per > budget_s:
                break
            t0 = log.elapsed_s
            if prog is not None:
                log.add_cache(prog.cache(first_pass + log.passes))
            if cprog is not None:
                log.add_cache(cprog.cache(first_pass + log.passes))
            base = log.elapsed_s if budget_s is not None else log.spp * npix
            t_start = time.perf_counter()

            def wave(done, total, _b=base, _t=t_start):
                if budget_s is not None:
                    progress(_b + time.perf_counter() - _t, budget_s)
                else:
                    progress(_b + done, s.spp * npix)

            self.renderer.render(replace(s, spp=n), film, wave if progress else None,
                                 sample_offset + log.spp, log.cache, pixels, log.caustic)
            log.render_s += time.perf_counter() - t_start
            log.spp += n
            log.passes += 1
            last = log.elapsed_s - t0
            if on_pass:
                on_pass(log)
        return log

    def render(self, settings: RenderSettings, film: Film | None = None, progress=None,
               sample_offset: int = 0, cache: PhotonCache | None = None,
               pixels: tuple[int, int] | None = None,
               caustic: PhotonCache | None = None) -> Film:
        """:meth:`Renderer.render`, reading ``cache`` where ``settings`` reach its cut-off
        and the caustic cache ``caustic`` at the diffuse hits below it."""
        return self.renderer.render(settings, film, progress, sample_offset, cache, pixels,
                                    caustic)

    def build_caustic_cache(self, settings: CacheSettings, seed: int = 0) -> PhotonCache:
        """Trace and sort a fixed caustic cache of ``settings.caustic()``."""
        ccs = settings.caustic()
        if ccs is None:
            raise ValueError("caustic_photons is 0: no caustic cache to build")
        return PhotonCache(self.dscene, ccs, seed ^ 0xC4057C, caustic=True)
