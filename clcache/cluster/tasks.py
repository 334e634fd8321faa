"""What a worker runs. Every worker process keeps the pipelines (scene, BVH, kernels) and photon
caches it built, keyed by the scene's content and settings, so later tasks of the same job
reuse them; a cache is rebuilt from the job's seed, which gives every worker the same photons
(the photon pass writes fixed slots and the sort is stable); a progressive cache's passes
from their pass indices, likewise. Called through the client side,
clcache/cluster/render.py, and by the sweep for its runs."""
from __future__ import annotations

import threading
import time
from dataclasses import astuple, dataclass
from pathlib import Path

from ..cache.settings import CacheSettings, pass_spp
from ..core.device import get_device
from ..pipeline import Pipeline
from ..render.film import Film
from ..render.filters import splat_margin
from ..render.integrator import DEFAULT_MAX_PATHS
from ..render.settings import RenderSettings, Roulette
from ..scene.files import digest, load_scene_with, scene_fingerprint

#: The topic of the events a task logs when it starts (a retried task starts twice).
START_TOPIC = "clcache-task-start"
#: Pipelines a worker keeps: a sweep uses one, a job queue of several scenes a few.
KEEP = 2

_pipelines: dict = {}
_caches: dict = {}
#: One task at a time uses a worker's device: a pipeline's path state and the device's
#: scratch buffers are not shared between threads (a worker started with --nthreads > 1).
_device_lock = threading.Lock()


@dataclass(frozen=True)
class SceneJob:
    """What a worker needs to build a pipeline: the scene file (read from a path every worker
    sees) or builtin name, the loader options, the content key of the scene's files, and the
    worker-side device options."""
    scene: str | None
    loader_options: tuple = ()
    scene_key: str = ""
    device: str | None = None
    max_paths: int = DEFAULT_MAX_PATHS
    debug_nan: bool = False
    roulette: Roulette = Roulette()

    @classmethod
    def make(cls, scene, loader_options=None, device=None, max_paths=None,
             debug_nan=False, roulette: Roulette = Roulette()) -> "SceneJob":
        opts = tuple(sorted((k, True) for k, v in (loader_options or {}).items() if v))
        spec = str(Path(scene).resolve()) if scene and Path(scene).is_file() else scene
        return cls(spec, opts, digest(scene_fingerprint(scene, dict(opts))), device,
                   max_paths or DEFAULT_MAX_PATHS, debug_nan, roulette)


def pipeline_for(job: SceneJob) -> tuple[Pipeline, float]:
    """This worker's pipeline for ``job`` and the seconds it took to build now (0 if kept)."""
    p = _pipelines.pop(job, None)
    t0 = time.perf_counter()
    if p is None:
        scene = load_scene_with(job.scene, dict(job.loader_options))
        p = Pipeline(scene, get_device(job.device), job.max_paths, job.debug_nan,
                     job.roulette)
    _pipelines[job] = p  # most recently used last
    while len(_pipelines) > KEEP:
        old = next(iter(_pipelines))
        del _pipelines[old]
        for k in [k for k in _caches if k[0] == old]:
            del _caches[k]
    return p, time.perf_counter() - t0


def cache_for(job: SceneJob, p: Pipeline, settings: CacheSettings, seed: int,
              caustic: bool = False):
    """The fixed cache (or with ``caustic`` its caustic cache) of these settings, built once
    a worker."""
    key = (job, astuple(settings), seed, caustic)
    c = _caches.get(key)
    if c is None:
        c = _caches[key] = (p.build_caustic_cache(settings, seed) if caustic
                            else p.build_cache(settings, seed))
    return c


def log_start(task: str) -> None:
    """Tell the scheduler this task started here (the client counts retries from these)."""
    from distributed import get_worker
    w = get_worker()
    w.log_event(START_TOPIC, {"task": task, "worker": w.address})


def render_samples(job: SceneJob, settings: RenderSettings, sample_offset: int,
                   pixels: tuple[int, int], cache_settings: CacheSettings | None,
                   task: str) -> dict:
    """Samples ``sample_offset ..+ settings.spp`` of the pixels ``pixels`` (a, b): the film
    part they make (their float64 sums, and their splats' on the pixels beside) and what the client reports (the worker's pipeline timings, features, cache
    statistics)."""
    log_start(task)
    with _device_lock:
        p, setup = pipeline_for(job)
        t0 = time.perf_counter()
        dropped = p.dropped_samples
        if cache_settings is not None and cache_settings.progressive:
            # the passes of these samples (render_on_cluster aligns tasks to passes), each
            # against its own photons, as one process renders them
            film = Film(*settings.resolution)
            per = pass_spp(cache_settings, settings.resolution[0] * settings.resolution[1])
            log = p.render_passes(settings, cache_settings, film,
                                  first_pass=sample_offset // per + 1,
                                  sample_offset=sample_offset, pixels=pixels)
            cache, cache_timings = log.cache, log.timings
        else:
            cache = cache_for(job, p, cache_settings, settings.seed) if cache_settings else None
            caustic = cache_for(job, p, cache_settings, settings.seed, caustic=True) \
                if cache_settings and cache_settings.caustic_photons else None
            film = p.render(settings, sample_offset=sample_offset, cache=cache, pixels=pixels,
                            caustic=caustic)
            cache_timings = cache.timings if cache else None
        dropped = p.dropped_samples - dropped
    margin = splat_margin(p.scene.pixel_filter, settings.resolution[0])
    return {"film": film.part(*pixels, margin), "pixels": pixels,
            "samples": settings.spp,
            "render_s": time.perf_counter() - t0,
            "setup_s": setup, "features": p.features, "nan_report": p.nan_report,
            "dropped_samples": dropped,
            "timings": p.timings, "cache": cache.stats() if cache else None,
            "cache_timings": cache_timings, "device": p.device.name}


def on_pipeline(job: SceneJob, fn, args: tuple, task: str):
    """``fn(pipeline, *args)`` on this worker's pipeline for ``job`` (the sweep's runs)."""
    log_start(task)
    with _device_lock:
        return fn(pipeline_for(job)[0], *args)
