#!/usr/bin/env python3
"""Error against time of the progressive cache and its rivals, side by side in one run, on the
shared scenes at 1/8 of their resolution (docs/PERF.md: Progressive cache; README: The default
cache).

    python scripts/bench_progressive.py [--budget 32] [--scenes bedroom,veach-ajar,veach-bidir]
        [--configs pt,prog-c1-indirect,...] [--seeds 1] [--ref-spp 4096] [--refs DIR]
        [--json out.json]

Every configuration renders in passes (Pipeline.render_passes) until ``--budget`` seconds,
photon passes included; after 1, 2, 4, ... passes its image is measured against a deep
reference: two path-traced renders of ``--ref-spp`` samples and depth 64 (`clcache
reference`, reused while nothing changed), averaged. That reference has noise of its own,
estimated from the two halves (mean((A - B)^2) / 4) and subtracted, so the MSE shown is an
unbiased estimate of the error against the truth ("ref noise" says how large that
correction was). Columns: MSE at each budget (log-log interpolated between measured points),
the same without the pixels that see an emitter directly, FLIP at the last point, passes and
the photon passes' share of the time.

Configurations (``--configs``, comma list): ``pt`` (the full-depth path tracer: depth
``--max-depth``, 64 as the reference's by default, so that every full-depth method converges
to the reference rather than to a truncated image), ``pt-dN`` (depth N), ``fixed-cN`` (the seed's fixed cache, cut-off N),
``prog-cN-MODE[-aALPHA][-pPHOTONS_PER_SAMPLE][-wVOXEL_FACTOR][-sPASS_SPP]`` (progressive,
cut-off N, mode full or indirect, alpha, photons a pass per camera sample, first voxel as a
factor of the default, samples per pixel a pass). Depth counts scattering events as pbrt does (Mitsuba's max_depth is one more).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_noise import emitter_pixels  # noqa: E402
from reproduce_paper import value_at  # noqa: E402  (log-log, extrapolated a pass past the end)
from clcache.cache.settings import (DEFAULT_VOXELS_PER_EXTENT, CacheSettings,  # noqa: E402
                                    PHOTONS_PER_SAMPLE, pass_spp)
from clcache.core.images import read_image  # noqa: E402
from clcache.measure.metrics import flip  # noqa: E402
from clcache.measure.reference import ensure_reference  # noqa: E402
from clcache.pipeline import Passes, Pipeline  # noqa: E402
from clcache.render.film import Film  # noqa: E402
from clcache.render.settings import MAX_SAMPLE, RenderSettings  # noqa: E402
from clcache.scene.files import load_scene_with  # noqa: E402

SCENES = {"bedroom": ("bedroom/scene.pbrt", {"skip_missing": True}),
          "veach-ajar": ("veach-ajar/scene.pbrt", {}),
          "veach-bidir": ("veach-bidir/scene.xml", {})}
BUDGETS = (2, 4, 8, 16, 32, 64, 128)
REF_SEEDS = (101, 102)


def parse_config(name: str, scene, pixels: int, max_depth: int | None = None):
    """(max depth, CacheSettings or None) of a configuration's name (``max_depth``: the
    full depth, default the scene's)."""
    md = scene.max_depth if max_depth is None else max_depth
    parts = name.split("-")
    if parts[0] == "pt":
        return (int(parts[1][1:]) if len(parts) > 1 else md), None
    cut = int(parts[1][1:])
    if parts[0] == "fixed":
        return md, CacheSettings.chosen({"cutoff": cut}, md, pixels, paper=True)
    given = {"cutoff": cut, "mode": parts[2], "schedule": "progressive"}
    ratio, factor = PHOTONS_PER_SAMPLE, 1.0
    for p in parts[3:]:
        if p[0] == "a":
            given["alpha"] = float(p[1:])
        elif p[0] == "p":
            ratio = float(p[1:])
        elif p[0] == "w":
            factor = float(p[1:])
        elif p[0] == "s":
            given["pass_spp"] = int(p[1:])
    s = CacheSettings.chosen(given, md, pixels)
    s.photons = max(64, round(ratio * pixels * pass_spp(s, pixels)))
    if factor != 1.0:
        s.voxel = factor * scene.extent() / DEFAULT_VOXELS_PER_EXTENT
    return md, s.validate()


def references(name: str, spec: str, opts: dict, res, spp: int,
               given: str | None) -> tuple[np.ndarray, float]:
    """The averaged deep reference and the variance of its noise (per pixel and channel):
    ``given``/NAME_SEED.exr where given, else rendered (or reused) by ensure_reference."""
    halves = []
    for seed in REF_SEEDS:
        out = ROOT / "out" / "bench_progressive" / f"{name}_{res[0]}x{res[1]}_{seed}.exr"
        if given:
            out = Path(given) / f"{name}_{seed}.exr"
        else:
            ensure_reference(spec, out, spp, 64, res, seed, loader_options=opts,
                             progress=False, log=lambda m: print(f"  {m}", file=sys.stderr))
        halves.append(read_image(out)[0][:, :, :3].astype(np.float64))
    a, b = halves
    return (a + b) / 2, float(np.mean((a - b) ** 2) / 4)


def measure_run(pipe, md, cs, res, seed, budget, ref, ref_var, mask):
    film, points = Film(*res), []

    def point(log):
        img = film.image()
        err = (img - ref) ** 2
        points.append({"passes": log.passes, "spp": log.spp, "time_s": log.elapsed_s,
                       "mse": float(err.mean() - ref_var),
                       "mse_no_em": float(err[~mask].mean() - ref_var * 1.0)})

    def on_pass(log):
        if log.passes & (log.passes - 1) == 0:
            point(log)

    log = Passes(pass_spp(cs, res[0] * res[1]), budget)
    pipe.render_passes(RenderSettings(MAX_SAMPLE, md, res, seed), cs, film, budget,
                       on_pass=on_pass, log=log)
    if points[-1]["passes"] != log.passes:
        point(log)
    f, _ = flip(film.image(), ref)
    return {"points": points, "flip": f, "passes": log.passes, "spp": log.spp,
            "rebuild_share": log.rebuild_s / max(log.elapsed_s, 1e-9),
            "photons": cs.photons if cs else 0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=float, default=32.0)
    ap.add_argument("--scenes", default="bedroom,veach-ajar,veach-bidir")
    ap.add_argument("--configs", default="pt,fixed-c3,prog-c3-full,prog-c1-indirect")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--scale", type=int, default=8, help="1/SCALE of the scene's resolution")
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--max-depth", default="64",
                    help="the full depth (pt, fixed, prog): as the reference's (default 64), "
                         "or 'scene' for each scene's own")
    ap.add_argument("--json", help="write every curve to this file")
    ap.add_argument("--refs", help="folder of the two reference halves as NAME_SEED.exr "
                                   "(seeds 101, 102; e.g. from `clcache reference`) instead of "
                                   "rendering them")
    args = ap.parse_args()
    out = {}
    for name in args.scenes.split(","):
        rel, opts = SCENES[name]
        spec = str(ROOT / "scenes" / rel)
        scene = load_scene_with(spec, opts)
        res = (scene.resolution[0] // args.scale, scene.resolution[1] // args.scale)
        ref, ref_var = references(name, spec, opts, res, args.ref_spp, args.refs)
        pipe = Pipeline(scene)
        depth = scene.max_depth if args.max_depth == "scene" else int(args.max_depth)
        mask = emitter_pixels(pipe, *res)[:, :, None].repeat(3, 2)
        budgets = [b for b in BUDGETS if b <= args.budget]
        print(f"\n{name} {res[0]}x{res[1]}, max depth {depth} (pbrt's count), "
              f"reference {2 * args.ref_spp} spp depth 64, ref noise {ref_var:.3g} "
              f"(subtracted); emitter pixels {mask[:, :, 0].mean():.2%}")
        head = f"{'config':<26}" + "".join(f"{f'{b}s':>10}" for b in budgets) + \
            f"{'no-em@' + str(budgets[-1]):>12}{'FLIP':>8}{'passes':>8}{'photon%':>8}"
        print(head)
        print("-" * len(head))
        for cfg in args.configs.split(","):
            md, cs = parse_config(cfg, scene, res[0] * res[1], depth)
            # warm-up: every kernel this run launches, compiled before the clock starts
            pipe.compile_kernels(RenderSettings(pass_spp(cs, res[0] * res[1]), md, res), cs)
            runs = []
            for seed in range(args.seeds):
                t0 = time.perf_counter()
                runs.append(measure_run(pipe, md, cs, res, seed + 1, args.budget, ref,
                                        ref_var, mask))
                runs[-1]["wall"] = time.perf_counter() - t0
            out.setdefault(name, {})[cfg] = runs
            vals = []
            for b in budgets:
                v = [value_at(r["points"], b, "mse") for r in runs]
                vals.append(np.median(v) if None not in v else None)
            ne = np.median([value_at(r["points"], budgets[-1], "mse_no_em") or np.nan for r in runs])
            print(f"{cfg:<26}" + "".join(f"{v:>10.4g}" if v is not None else f"{'-':>10}"
                                         for v in vals)
                  + f"{ne:>12.4g}{np.median([r['flip'] for r in runs]):>8.4f}"
                  + f"{runs[0]['passes']:>8}{100 * runs[0]['rebuild_share']:>7.1f}%",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
