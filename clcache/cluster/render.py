"""The client's side: a render split into tasks of sample ranges (and, for a large image,
bands of pixels), their float64 sums merged in task order, and the task bookkeeping a sweep shares (retries counted from the workers'
start events, cancellation on Ctrl-C, a worker's failure reported once)."""
from __future__ import annotations

import time
import uuid
from dataclasses import replace

import numpy as np

from ..core.device import DeviceError, KernelBuildError
from ..core.errors import UserError
from ..cache.settings import pass_spp
from ..render.film import Film
from ..render.settings import RenderSettings
from . import tasks

#: Tasks a render is split into by default, whatever the number of workers (so the image is
#: the same bits on any cluster): enough to balance a few workers and to lose little when one
#: dies, few enough that per-task overhead stays small (scripts/bench_distributed.py).
TASKS = 16
#: Largest float64 pixel sums (radiance and weight) a task returns: larger images are split into bands of pixels
#: too, so no task ships (or holds) a whole large image.
BAND_BYTES = 8 << 20


class ClusterError(UserError):
    """A job failed on the cluster (a worker could not build its kernels, a worker kept
    dying); the message names the cause once."""


class TaskSet:
    """Tasks of one job: submitted in order, collected as they finish."""

    def __init__(self, client):
        self.client, self.id = client, uuid.uuid4().hex[:10]
        self.futures: list = []

    def submit(self, fn, *args) -> None:
        name = f"{self.id}-{len(self.futures)}"
        self.futures.append(self.client.submit(fn, *args, name, key=f"clcache-{name}",
                                               pure=False, retries=0))

    def completed(self):
        """``(index, result)`` as tasks finish; the first failure or an interrupt cancels the
        rest and is raised (a kernel build or device failure as ClusterError)."""
        from distributed import as_completed
        from distributed.scheduler import KilledWorker
        index = {f.key: i for i, f in enumerate(self.futures)}
        try:
            for f in as_completed(self.futures):
                yield index[f.key], f.result()
                f.release()
        except (KernelBuildError, DeviceError) as e:
            self.cancel()
            raise ClusterError(f"a worker could not run the job: {e}") from None
        except KilledWorker as e:
            self.cancel()
            raise ClusterError(f"workers kept dying while running a task ({e})") from None
        except BaseException:
            self.cancel()
            raise

    def cancel(self) -> None:
        self.client.cancel(self.futures)

    def retried(self) -> int:
        """Tasks that started more than once (their worker died, or lost their result)."""
        starts: dict[str, int] = {}
        for _, msg in self.client.get_events(tasks.START_TOPIC):
            if isinstance(msg, dict) and str(msg.get("task", "")).startswith(self.id + "-"):
                starts[msg["task"]] = starts.get(msg["task"], 0) + 1
        return sum(1 for n in starts.values() if n > 1)


def sample_ranges(spp: int, task_spp: int) -> list[tuple[int, int]]:
    """(first sample, samples) of each task."""
    return [(s0, min(task_spp, spp - s0)) for s0 in range(0, spp, task_spp)]


def pixel_bands(npix: int) -> list[tuple[int, int]]:
    """(first pixel, end) of each band: one band unless its sums pass BAND_BYTES."""
    bands = max(1, -(-32 * npix // BAND_BYTES))
    cuts = [npix * i // bands for i in range(bands + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def render_on_cluster(client, job: tasks.SceneJob, settings: RenderSettings, film: Film,
                      cache_settings=None, progress=None, task_spp: int | None = None,
                      sample_offset: int = 0) -> dict:
    """Render ``settings.spp`` samples per pixel (from sample ``sample_offset`` on: a pass-
    aligned one for a progressive cache) into ``film`` on the cluster; returns the
    job's figures (tasks, retried, workers, bytes received, the first result's worker-side
    timings). KeyboardInterrupt propagates after the finished tasks' samples are merged, so
    the film holds what was rendered."""
    s = settings.validate()
    workers = max(1, len(client.scheduler_info()["workers"]))
    task_spp = task_spp or max(1, -(-s.spp // TASKS))
    npix = s.resolution[0] * s.resolution[1]
    if cache_settings is not None and cache_settings.progressive:
        per = pass_spp(cache_settings, npix)  # whole passes a task: one pass, one cache
        task_spp = -(-task_spp // per) * per
    ranges = [(s0, n, band) for s0, n in sample_ranges(s.spp, task_spp)
              for band in pixel_bands(npix)]
    ts = TaskSet(client)
    for s0, n, band in ranges:
        ts.submit(tasks.render_samples, job, replace(s, spp=n), sample_offset + s0, band,
                  cache_settings)
    results: list = [None] * len(ranges)
    done, t0 = 0, time.perf_counter()
    try:
        for i, r in ts.completed():
            results[i] = r
            done += r["samples"] * (r["pixels"][1] - r["pixels"][0])
            if progress:
                progress(done, s.spp * npix)
    finally:
        received = 0
        for r in results:  # in task order: the same split sums in the same order
            if r is not None:
                film.merge(r["film"])
                received += r["film"]["sum"].nbytes + r["film"]["weight"].nbytes
    first = next(r for r in results if r is not None)
    return {"workers": workers, "tasks": len(ranges), "task_spp": task_spp,
            "bands": len(pixel_bands(npix)),
            "retried": ts.retried(), "bytes_received": received,
            "wall_s": time.perf_counter() - t0,
            "worker_render_s": float(np.sum([r["render_s"] for r in results if r])),
            "worker_setup_s": float(np.sum([r["setup_s"] for r in results if r])),
            "dropped_samples": sum(r["dropped_samples"] for r in results if r),
            **{k: first[k] for k in ("features", "timings", "cache", "cache_timings",
                                     "device", "nan_report")}}
