"""Noise of the path tracer at equal spp and at equal time, over several seeds, for Russian
roulette variants (docs/PERF.md: Russian roulette).

    python scripts/bench_noise.py [--seeds 8] [--spp 16] [--size 96] [--max-depth 15]
                                  [--scenes cornell-box,veach-bidir] [--roulette 3:1,5:1,3:1:0.25]

Per scene and variant (``START:MAX_SURVIVAL``, or ``default`` for the build's own rule: run
this script in a checkout of an older commit to measure its rule), ``--seeds`` renders of
``--spp`` each give every pixel's mean and variance over the seeds. The table shows

- mean: the image mean (equal in expectation for every variant: roulette is unbiased),
- relvar: mean over pixels of variance / (mean^2 + 0.01), one render's relative variance,
  and the same without the pixels that see an emitter directly ("no em."), which can carry
  most of an image's error,
- median, worst: the median and largest relative squared error of one seed against the mean
  of the others (heavy tails: one firefly seed shows in the worst, not in the median),
- s: seconds a render, and relvar x s and median x s relative to the first variant: the
  error at equal time (lower is better; a variance halved at twice the time is even).

Depth: ``--max-depth`` counts scattering events as pbrt does (Mitsuba's max_depth is one
more).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from clcache.pipeline import Pipeline  # noqa: E402
from clcache.render.integrator import Renderer  # noqa: E402
from clcache.render.settings import RenderSettings  # noqa: E402
from clcache.scene.model import screen_scale  # noqa: E402
from clcache.scene import load_scene  # noqa: E402

SCENES = {"cornell-box": "scene.pbrt", "veach-bidir": "scene.xml", "veach-ajar": "scene.pbrt",
          "bedroom": "scene.pbrt", "spaceship": "scene.pbrt", "coffee": "scene.pbrt"}
EPS = 1e-2


def emitter_pixels(pipe: Pipeline, w: int, h: int, sub: int = 4) -> np.ndarray:
    """(H, W) mask of the pixels where a camera ray (``sub`` x ``sub`` per pixel) hits an
    emitter first."""
    cam = pipe.scene.camera
    sx, sy = screen_scale(cam.fov, w, h, cam.fov_axis)
    j = (np.arange(sub) + 0.5) / sub
    px = (np.arange(w)[None, :, None, None] + j[None, None, None, :])
    py = (np.arange(h)[:, None, None, None] + j[None, None, :, None])
    x = np.broadcast_to((2 * px / w - 1) * sx, (h, w, sub, sub)).reshape(-1)
    y = np.broadcast_to((1 - 2 * py / h) * sy, (h, w, sub, sub)).reshape(-1)
    m = cam.to_world
    d = x[:, None] * m[:3, 0] + y[:, None] * m[:3, 1] + m[:3, 2]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(m[:3, 3], d.shape)
    _, prim = pipe.accel.intersect(o, d)
    fe = np.append(pipe.scene.face_emitter, -1)
    return (fe[prim] >= 0).reshape(h, w, sub * sub).any(axis=2)


def measure(renderer, settings: RenderSettings, seeds: int, mask: np.ndarray) -> dict:
    renderer.compile_kernels(settings)
    imgs, times = [], []
    for s in range(1, seeds + 1):
        st = RenderSettings(settings.spp, settings.max_depth, settings.resolution, s)
        t0 = time.perf_counter()
        imgs.append(renderer.render(st).image().mean(axis=2))
        times.append(time.perf_counter() - t0)
    a = np.stack(imgs)
    mean, var = a.mean(axis=0), a.var(axis=0, ddof=1)
    rel = var / (mean ** 2 + EPS)
    each = []
    for k in range(seeds):
        others = (a.sum(axis=0) - a[k]) / (seeds - 1)
        each.append(float(((a[k] - others) ** 2 / (others ** 2 + EPS)).mean()))
    return {"mean": float(mean.mean()), "relvar": float(rel.mean()),
            "relvar_no_em": float(rel[~mask].mean()) if (~mask).any() else math.nan,
            "median": float(np.median(each)), "worst": max(each), "s": float(np.median(times))}


def parse_variants(text: str) -> list:
    out = []
    for item in text.split(","):
        if item == "default":
            out.append(None)
        else:
            a, b, *c = item.split(":")
            out.append((int(a), float(b), *(float(x) for x in c)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--size", type=int, default=96, help="the image's longer side")
    ap.add_argument("--max-depth", type=int, default=15,
                    help="scattering events, pbrt's convention (Mitsuba's max_depth - 1)")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--roulette", default="3:1,5:1,5:0.95",
                    help="variants START:MAX_SURVIVAL[:THRESHOLD], or default (the build's "
                         "own rule)")
    args = ap.parse_args()
    variants = parse_variants(args.roulette)
    print(f"# {args.seeds} seeds x {args.spp} spp, depth {args.max_depth} (scattering events, "
          f"pbrt convention), longer side {args.size}")
    print(f"{'scene':12} {'roulette':>9} {'mean':>8} {'relvar':>9} {'no em.':>9} "
          f"{'median':>9} {'worst':>9} {'s':>7} {'eq.time':>8} {'eq.t med':>8}")
    for name in args.scenes.split(","):
        scene = load_scene(str(ROOT / "scenes" / name / SCENES[name]), skip_missing=True)
        w0, h0 = scene.resolution
        k = args.size / max(w0, h0)
        res = (max(1, round(w0 * k)), max(1, round(h0 * k)))
        pipe = Pipeline(scene)
        mask = emitter_pixels(pipe, *res)
        settings = RenderSettings(args.spp, args.max_depth, res, 1)
        first = None
        for v in variants:
            if v is None:
                renderer, label = Renderer(pipe.dscene), "default"
            else:
                from clcache.render.settings import Roulette
                renderer = Renderer(pipe.dscene, roulette=Roulette(*v))
                label = ":".join(f"{x:g}" for x in v)
            r = measure(renderer, settings, args.seeds, mask)
            first = first or r
            eq = r["relvar"] * r["s"] / (first["relvar"] * first["s"])
            eqm = r["median"] * r["s"] / (first["median"] * first["s"])
            print(f"{name:12} {label:>9} {r['mean']:8.4f} {r['relvar']:9.4g} "
                  f"{r['relvar_no_em']:9.4g} {r['median']:9.4g} {r['worst']:9.4g} "
                  f"{r['s']:7.2f} {eq:8.3f} {eqm:8.3f}", flush=True)


if __name__ == "__main__":
    main()
