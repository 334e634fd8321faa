"""The ``render`` and ``devices`` subcommands of ``clcache``.

Depth convention: ``--max-depth`` counts scattering events as pbrt does (1 = direct light
only); Mitsuba's ``max_depth`` is one more.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from ..cache.settings import (DEFAULT_ALPHA, DEFAULT_VOXELS_PER_EXTENT, GATHERS, MODES,
                              PASS_SAMPLES, PHOTONS_PER_SAMPLE, PROGRESSIVE_VOXELS_PER_EXTENT,
                              RECOMMENDED, SCHEDULES)
from ..core.errors import UserError
from ..render.settings import Roulette
from .args import (add_cluster_arguments, nonneg_int, parse_resolution, parse_roulette,
                   positive_float, positive_int, positive_seconds)
from .console import end, step, warning
from .outputs import check_distinct, check_output


def register(sub) -> None:
    """Add ``render`` and ``devices`` to the subcommands ``sub``."""
    r = sub.add_parser("render", help="render a scene to EXR + PNG preview")
    r.add_argument("scene", nargs="?", default=None,
                   help="scene file, or a builtin name (default: the embedded Cornell box)")
    r.add_argument("--spp", type=positive_int, help="samples per pixel (default: the scene's)")
    r.add_argument("--max-depth", type=nonneg_int,
                   help="maximum scattering events, pbrt's convention: 1 = direct light only "
                        "(Mitsuba's max_depth is one more)")
    r.add_argument("--resolution", type=parse_resolution, help="WxH (default: the scene's)")
    r.add_argument("--seed", type=nonneg_int, default=0, help="random seed (default 0)")
    r.add_argument("-o", "--output", default="render.exr",
                   help="output EXR; a PNG preview is written beside it (default render.exr)")
    r.add_argument("--stats", help="write render statistics as JSON to this file")
    r.add_argument("--device", help="OpenCL device: P:D index or name substring "
                                    "(default: $CLCACHE_DEVICE, else PoCL's CPU device)")
    r.add_argument("--max-paths", type=positive_int, default=None,
                   help="paths in flight per wave (default 2^20)")
    r.add_argument("--skip-missing", action="store_true",
                   help="skip mesh files the scene names but that do not exist (warns)")
    r.add_argument("--substitute-unsupported", action="store_true",
                   help="render unsupported materials as diffuse 0.5 (warns) instead of failing")
    r.add_argument("--allow-no-light", action="store_true",
                   help="render even when every light the scene declares is of a kind not "
                        "rendered (the image is then black)")
    r.add_argument("--roulette", type=parse_roulette, default=Roulette(), metavar="S:Q[:T]",
                   help="Russian roulette of camera paths: from S scattering events on, survive "
                        "with min(Q, throughput x eta^2 / T) (default 3:1:1, measured in "
                        "docs/PERF.md; Mitsuba's rule is 5:0.95)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--debug-nan", action="store_true",
                   help="kernels check path throughput for NaN/Inf and report the first "
                        "pixel and bounce where one appears (slower)")
    r.add_argument("--time-budget", type=positive_seconds, metavar="S",
                   help="render passes while the next one ends within S seconds of photon "
                        "passes and rendering (kernel builds, loading and the BVH not "
                        "counted), at most --spp samples if given; the stats say how many "
                        "passes and samples fitted")
    c = r.add_argument_group("ambient light cache (on unless --no-cache; the default is "
                             "README's \"The default cache\")")
    c.add_argument("--no-cache", action="store_true",
                   help="plain path tracing, the baseline")
    c.add_argument("--paper-cache", action="store_true",
                   help="the seed paper's method: one fixed cache of 1000 photons, photon "
                        "depth 3, voxel gather, full mode (other cache flags still apply)")
    c.add_argument("--cutoff", type=nonneg_int, default=None,
                   help="depth (scattering events) at whose first diffuse hit the cache is "
                        f"read (default {RECOMMENDED['cutoff']}); >= --max-depth means never")
    c.add_argument("--cache-schedule", choices=SCHEDULES, default=None,
                   help="progressive: passes, each against fresh photons in a grid whose "
                        "kernel shrinks (consistent); fixed: one cache for the whole render "
                        f"(default {RECOMMENDED['schedule']})")
    c.add_argument("--alpha", type=positive_float, default=None,
                   help=f"progressive: a pass's radius^2 shrinks as k^(alpha-1), alpha in "
                        f"(0, 1) (default {DEFAULT_ALPHA:.3g})")
    c.add_argument("--pass-spp", type=positive_int, default=None,
                   help=f"samples per pixel a pass renders (default: about "
                        f"{PASS_SAMPLES:,} samples a pass)")
    c.add_argument("--caustic-photons", type=nonneg_int, default=None,
                   help="photon paths (a pass's, progressive) of a caustic cache: light -> "
                        "specular surfaces -> diffuse, read at every diffuse hit below the "
                        "cut-off, whose emission found through specular surfaces it then "
                        "replaces (default: the main cache's photons where the cut-off is "
                        ">= 2 and the scene has such surfaces, else none; 0: none)")
    c.add_argument("--caustic-chains", choices=("glossy", "delta"), default="glossy",
                   help="the caustic cache's chains: through rough metal and glass too "
                        "(glossy, the default: docs/PERF.md, Caustic cache) or delta lobes alone")
    c.add_argument("--photons", type=nonneg_int, default=None,
                   help="photon paths traced (a pass's, progressive; default: 1000 fixed, "
                        f"1/{round(1 / PHOTONS_PER_SAMPLE)} of a pass's camera samples "
                        f"progressive)")
    c.add_argument("--photon-depth", type=positive_int, default=None,
                   help="surface hits per photon path (default: 3 fixed; progressive: max "
                        "depth - cut-off, so roulette alone ends photon paths)")
    c.add_argument("--voxel", type=positive_float, default=None,
                   help="voxel width in scene units, a progressive render's first pass's "
                        f"(default: scene extent / {PROGRESSIVE_VOXELS_PER_EXTENT} progressive, "
                        f"/ {DEFAULT_VOXELS_PER_EXTENT} fixed)")
    c.add_argument("--cache-gather", choices=GATHERS, default=None,
                   help="voxel: the query's voxel, h = sqrt(2) w (the seed paper); "
                        "neighbours: the 2x2x2 nearest voxels, h = w/2 (no seams; default)")
    c.add_argument("--cache-mode", choices=MODES, default=None,
                   help="full: the cache replaces all light at the cut-off (the seed); "
                        "indirect: NEE at the cut-off plus a cache of bounced photons "
                        f"(default {RECOMMENDED['mode']})")
    c.add_argument("--hash-buckets", type=positive_int, default=None,
                   help="hash-grid buckets (default: a power of two >= 2 x stored photons)")
    c.add_argument("--aov", choices=["cache"], action="append", default=[],
                   help="cache: also write OUT.cache.exr, the cache's value at each pixel's "
                        "first diffuse hit (directly seen emitters included)")
    c.add_argument("--export-photons", metavar="PLY",
                   help="write the stored photons as a point cloud coloured by flux")
    add_cluster_arguments(r)
    sub.add_parser("devices", help="list OpenCL devices")


def cmd_devices(args) -> int:
    from ..core.device import INSTALL_HINT, DeviceError, list_devices, select_device
    lines = list_devices()
    if not lines:
        raise DeviceError(INSTALL_HINT)
    for line in lines:
        print(line)
    try:
        default = select_device(None)
    except DeviceError as e:
        print(f"default: none ({e})")
        return 2
    print(f"default: {default.platform.name} / {default.name}")
    return 0


def _check_outputs(args) -> dict[str, Path]:
    """Every file the render will write, checked before the scene loads (cli/outputs.py)."""
    out = check_output(args.output, "-o", (".exr",),
                       " (the HDR image; its PNG preview is written beside it)")
    paths = {"-o": out, "its PNG preview": check_output(out.with_suffix(".png"), "-o")}
    if "cache" in args.aov:
        paths["--aov cache"] = check_output(out.with_suffix(".cache.exr"), "--aov cache")
        paths["--aov cache's preview"] = check_output(out.with_suffix(".cache.png"),
                                                      "--aov cache")
    if args.stats:
        paths["--stats"] = check_output(args.stats, "--stats", (".json",))
    if args.export_photons:
        paths["--export-photons"] = check_output(args.export_photons, "--export-photons",
                                                 (".ply",))
    check_distinct(paths)
    return paths


def cmd_render(args) -> int:
    from ..cache.settings import CacheSettings
    from ..pipeline import Pipeline, memory_plan
    from ..render.film import Film
    from ..render.integrator import DEFAULT_MAX_PATHS
    from ..render.settings import MAX_SAMPLE, RenderSettings
    from ..scene import load_scene

    t_start = time.perf_counter()
    outputs = _check_outputs(args)
    # outputs made from the cache itself: asked for, they are written, or the run fails here
    cache_outputs = [name for name, on in (("--aov cache", "cache" in args.aov),
                                           ("--export-photons", bool(args.export_photons)))
                     if on]
    if args.no_cache and cache_outputs:
        verb = "read" if len(cache_outputs) > 1 else "reads"
        raise UserError(f"{' and '.join(cache_outputs)} {verb} the photon cache, which "
                        f"--no-cache turns off: drop one or the other")
    if args.time_budget and args.scheduler:
        raise UserError("--time-budget renders passes until the time is up, here: drop "
                        "--scheduler or it (a cluster renders a given --spp)")
    device = None
    if args.scheduler:
        from ..cluster.connect import check_address
        check_address(args.scheduler)
        if cache_outputs:
            raise UserError(f"{' and '.join(cache_outputs)} are written by a local render: "
                            f"drop --scheduler or them")
    else:
        from ..core.device import get_device
        device = get_device(args.device)
    t0 = time.perf_counter()
    with step(f"loading {args.scene or 'the default scene'}"):
        scene = load_scene(args.scene, skip_missing=args.skip_missing,
                           substitute_unsupported=args.substitute_unsupported)
    t_load = time.perf_counter() - t0
    end(f"{t_load:.2f} s")
    if scene.dropped_lights and not scene.has_light and not args.allow_no_light:
        raise UserError(f"{scene.dropped_lights[0].split(' (')[0]}: every light of the scene is "
                        f"of a kind not rendered ({', '.join(scene.dropped_lights[:4])}"
                        f"{', ...' if len(scene.dropped_lights) > 4 else ''}): the image would "
                        f"be black; --allow-no-light renders it anyway")
    budget = args.time_budget
    spp = args.spp or (MAX_SAMPLE if budget else scene.spp)  # a budget: as many as fit
    settings = RenderSettings(spp=spp,
                              max_depth=scene.max_depth if args.max_depth is None
                              else args.max_depth,
                              resolution=args.resolution or scene.resolution,
                              seed=args.seed).validate()
    w, h = settings.resolution
    cs = None
    if not args.no_cache:
        cs = CacheSettings.chosen(
            {"cutoff": args.cutoff, "photons": args.photons, "photon_depth": args.photon_depth,
             "voxel": args.voxel, "gather": args.cache_gather, "mode": args.cache_mode,
             "buckets": args.hash_buckets, "schedule": args.cache_schedule,
             "alpha": args.alpha, "pass_spp": args.pass_spp,
             "caustic_photons": args.caustic_photons,
             "caustic_glossy": args.caustic_chains == "glossy"},
            settings.max_depth, w * h, paper=args.paper_cache)
        if args.caustic_photons is None and not args.paper_cache:
            from ..cache.photon_cache import chain_faces
            cs = cs.with_default_caustic(len(chain_faces(scene, cs.caustic_glossy)) > 0)
        cs.voxel_width(scene.extent())  # a width out of range is refused now, not later
        if not Pipeline.cache_read(cs, settings.max_depth):
            if cache_outputs:
                print(f"clcache: cut-off {cs.cutoff} >= max depth {settings.max_depth}: the "
                      f"render does not read the cache; it is built for "
                      f"{' and '.join(cache_outputs)}", file=sys.stderr)
            elif not cs.caustic_photons:
                print(f"clcache: cut-off {cs.cutoff} >= max depth {settings.max_depth}: the "
                      f"cache would never be read; rendering without it", file=sys.stderr)
                cs = None
    memory = None
    if device is not None:  # (on a cluster, each worker's own allocation checks apply)
        memory = memory_plan(scene, device, settings, cs, args.max_paths or DEFAULT_MAX_PATHS,
                             films=2 if "cache" in args.aov else 1)
        memory.check()
    film = Film(w, h)
    for line in scene.warnings:
        warning(line)
    amount = (f"{budget:g} s" + (f" or {args.spp} spp" if args.spp else "")) if budget else \
        f"{settings.spp} spp"
    head = (f"clcache: {scene.name}: {scene.num_triangles} triangles, {w}x{h}, {amount}, "
            f"max depth {settings.max_depth} (scattering events, pbrt convention)")
    if memory is not None:
        head += f", memory {memory.summary()}"
    signals = args.signals
    if args.scheduler:
        r = _render_on_cluster(args, scene, settings, cs, film, head, signals)
    else:
        r = _render_here(args, device, scene, settings, cs, film, head, signals)
    cache, pipe, aov = r.get("cache_object"), r.get("pipeline"), None
    if cache is not None and "cache" in args.aov and not r["interrupted"]:
        try:
            aov = pipe.render(RenderSettings(max(film.complete_spp, 1),
                                             max(settings.max_depth, 1),
                                             settings.resolution, settings.seed),
                              cache=cache.at_cutoff(0)).image()
        except KeyboardInterrupt as e:
            signals.note(e)
            r["interrupted"] = True
    with signals.deferred():  # a signal from here on waits until every output is written
        return _write_outputs(args, outputs, scene, settings, cs, film, r, memory, aov,
                              t_load, t_start, signals)


def _write_outputs(args, outputs, scene, settings, cs, film, r, memory, aov, t_load,
                   t_start, signals) -> int:
    """The EXR, its preview, the stats, the cache's outputs, and the closing line."""
    from ..core.images import write_exr, write_png
    from ..pipeline import Pipeline
    w, h = settings.resolution
    total = time.perf_counter() - t_start
    cache_stats = r["cache"] or {}
    stats = {
        "scene": scene.source or scene.name,
        "resolution": [w, h],
        "spp": args.spp if args.time_budget else settings.spp,
        "spp_completed": film.complete_spp,
        "time_budget_s": args.time_budget,
        "passes": r.get("passes"),
        "max_depth": settings.max_depth,
        "depth_convention": "scattering events (pbrt); Mitsuba max_depth = this + 1",
        "seed": settings.seed,
        "roulette": dataclasses.asdict(args.roulette),
        "device": r["device"],
        "features": r["features"],
        "triangles": scene.num_triangles,
        "samples": film.samples,
        "samples_per_s": film.samples / r["render"] if r["render"] > 0 else 0.0,
        "interrupted": r["interrupted"],
        "nan_report": r["nan_report"],
        "dropped_samples": r["dropped_samples"],
        "memory": memory.stats() if memory is not None else None,
        "cache": cache_stats or None,
        "cache_read": Pipeline.cache_read(cs, settings.max_depth),
        "photons_traced": (r.get("passes") or {}).get("photons_traced",
                                                      cache_stats.get("photons_traced", 0)),
        "photons_stored": cache_stats.get("photons_stored", 0),
        "cache_buckets": cache_stats.get("cache_buckets", 0),
        "cache_bytes": cache_stats.get("cache_bytes", 0),
        "time_s": {"load": t_load, **r["time_s"], "render": r["render"], "total": total},
        **({"cluster": r["cluster"]} if "cluster" in r else {}),
    }
    out = outputs["-o"]
    cache = r.get("cache_object")
    write_exr(out, film.image(), stats)
    write_png(outputs["its PNG preview"], film.image())
    written = [out, outputs["its PNG preview"]]
    if args.stats:
        Path(args.stats).parent.mkdir(parents=True, exist_ok=True)
        Path(args.stats).write_text(json.dumps(stats, indent=2) + "\n")
        written.append(args.stats)
    if aov is not None:
        write_exr(outputs["--aov cache"], aov, {**stats, "aov": "cache"})
        write_png(outputs["--aov cache's preview"], aov)
        written += [outputs["--aov cache"], outputs["--aov cache's preview"]]
    if cache is not None and args.export_photons:
        Path(args.export_photons).parent.mkdir(parents=True, exist_ok=True)
        cache.export_ply(args.export_photons)
        written.append(args.export_photons)
    if r["nan_report"]:
        print(f"clcache: debug-nan: {r['nan_report']}", file=sys.stderr)
    if r["dropped_samples"]:
        print(f"clcache: warning: {r['dropped_samples']} of {film.samples} samples were not "
              f"finite (a value past float32's range) and were dropped; --debug-nan finds the "
              f"first", file=sys.stderr)
    files = ", ".join(str(p) for p in written[:-1]) + f" and {written[-1]}"
    if r["interrupted"]:
        msg = "interrupted: wrote the samples accumulated so far to"
    elif signals.received is not None:
        msg = "interrupted while writing: finished writing"
    else:
        msg = "wrote"
    print(f"clcache: {msg} {files} ({stats['samples_per_s'] / 1e6:.2f} M samples/s, render "
          f"{r['render']:.2f} s)", file=sys.stderr)
    return signals.exit_status


def _print_cache(stats: dict) -> None:
    print("clcache: cache: " + ", ".join(
        f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {'auto' if v is None else v}"
        for k, v in stats.items()), file=sys.stderr)


def _render_here(args, device, scene, settings, cs, film, head, signals) -> dict:
    """The render in this process: the pipeline, its warm-up, the cache, the samples."""
    from ..cache.settings import pass_spp
    from ..core.progress import Progress
    from ..pipeline import Passes, Pipeline
    from ..render.integrator import DEFAULT_MAX_PATHS
    with step(f"building the BVH of {scene.num_triangles:,} triangles and uploading the "
               f"scene"):
        pipe = Pipeline(scene, device, max_paths=args.max_paths or DEFAULT_MAX_PATHS,
                        debug_nan=args.debug_nan, roulette=args.roulette)
    end(f"{pipe.timings['bvh']:.2f} s")
    print(f"{head}, device {device.name}, features {' '.join(pipe.features)}", file=sys.stderr)
    with step("compiling kernels (seconds on a feature set's first use, then cached by "
               "PoCL)"):
        t_compile = pipe.compile_kernels(settings, cs, seed=settings.seed)
    end(f"ready in {t_compile:.2f} s (not in the times below)")
    w, h = settings.resolution
    budget = args.time_budget
    log = Passes(pass_spp(cs, w * h), budget)
    if cs is not None:
        _print_cache_plan(cs, log.pass_spp)
    bar = Progress("rendering", budget or w * h * settings.spp, enabled=not args.quiet)
    interrupted = False
    t0 = time.perf_counter()
    signals.raising()
    try:
        pipe.render_passes(settings, cs, film, budget, bar, log=log)
    except KeyboardInterrupt as e:
        signals.note(e)
        interrupted = True
    t_render = time.perf_counter() - t0
    bar.close()
    cache = log.cache
    if cache is not None:
        _print_cache(cache.stats())
    return {"device": device.name, "features": pipe.features, "nan_report": pipe.nan_report,
            "dropped_samples": pipe.dropped_samples,
            "cache": cache.stats() if cache else None, "interrupted": interrupted,
            "render": log.render_s, "cache_object": cache, "pipeline": pipe,
            "passes": log.stats(),
            "time_s": {"bvh": pipe.timings["bvh"],
                       "build_kernels": pipe.timings["build_kernels"], "compile": t_compile,
                       "preprocess": log.rebuild_s, **log.timings, "passes": t_render}}


def _print_cache_plan(cs, per: int) -> None:
    """One line on what the cache will do, before the render."""
    if cs.progressive:
        what = (f"progressive: each pass of {per} spp traces {cs.photons:,} photons (up to "
                f"{cs.photon_depth} hits) into a fresh grid, radius^2 ~ k^({cs.alpha:.3g} - 1)")
    else:
        what = f"fixed: {cs.photons:,} photons (up to {cs.photon_depth} hits), traced once"
    print(f"clcache: cache {what}, {cs.gather} gather, {cs.mode} mode, read from cut-off "
          f"{cs.cutoff}", file=sys.stderr)


def _render_on_cluster(args, scene, settings, cs, film, head, signals) -> dict:
    """The render as tasks on the Dask cluster of ``--scheduler`` (clcache/cluster)."""
    from ..cluster.connect import connect
    from ..cluster.render import render_on_cluster
    from ..cluster.tasks import SceneJob
    from ..core.progress import Progress
    job = SceneJob.make(args.scene, {"skip_missing": args.skip_missing,
                                     "substitute_unsupported": args.substitute_unsupported},
                        args.device, args.max_paths, args.debug_nan, args.roulette)
    interrupted, info = False, {}
    t0 = time.perf_counter()
    signals.raising()  # a cluster (local:N's processes too) shuts down in order
    with ExitStack() as stack:
        with step(f"connecting to {args.scheduler}"):
            client = stack.enter_context(connect(args.scheduler))
        workers = len(client.scheduler_info()["workers"])
        end(f"{workers} worker(s) in {time.perf_counter() - t0:.2f} s")
        print(f"{head}, on {workers} Dask worker(s)", file=sys.stderr)
        w, h = settings.resolution
        bar = Progress("rendering", w * h * settings.spp, enabled=not args.quiet)
        t0 = time.perf_counter()
        try:
            info = render_on_cluster(client, job, settings, film, cs, bar, args.task_spp)
        except KeyboardInterrupt as e:
            signals.note(e)
            interrupted = True
        t_render = time.perf_counter() - t0
        bar.close()
    if info.get("cache"):
        _print_cache(info["cache"])
    pre = info.get("cache_timings") or {"photon_trace": 0.0, "photon_sort": 0.0}
    timings = info.get("timings") or {}
    return {"device": info.get("device"), "features": info.get("features"),
            "nan_report": info.get("nan_report"), "cache": info.get("cache"),
            "dropped_samples": info.get("dropped_samples", 0),
            "interrupted": interrupted, "render": t_render,
            "time_s": {"bvh": timings.get("bvh"), "build_kernels": timings.get("build_kernels"),
                       "preprocess": sum(pre.values()), **pre},
            "cluster": {"scheduler": args.scheduler, **{k: info.get(k) for k in (
                "workers", "tasks", "task_spp", "bands", "retried", "bytes_received",
                "worker_render_s", "worker_setup_s")}}}
