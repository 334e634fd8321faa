#!/usr/bin/env python
"""Where one render's time goes: seconds per wavefront stage (generate, extend, shade,
shadow, the film's accumulate, and the cache's kernels where a cache is read), each launch
timed to its end, beside the same render untimed.

    python scripts/profile_stages.py [SCENE] [--spp 64] [--size 128] [--max-depth 15]
                                     [--roulette 3:1] [--repeat 2]

SCENE is a file (default scenes/veach-bidir/scene.xml) rendered as the path tracer alone.
Finishing the queue after every launch serialises what the device could overlap, so the
stages' sum can exceed the untimed render; each figure is the smallest of ``--repeat`` runs.
Depth: ``--max-depth`` counts scattering events as pbrt does (Mitsuba's max_depth is one
more).
"""
from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from clcache.cli.args import parse_roulette  # noqa: E402
from clcache.pipeline import Pipeline  # noqa: E402
from clcache.render.settings import RenderSettings, Roulette  # noqa: E402
from clcache.scene import load_scene  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scene", nargs="?", default=str(ROOT / "scenes/veach-bidir/scene.xml"))
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--size", type=int, default=128, help="the image's longer side")
    ap.add_argument("--max-depth", type=int, default=15,
                    help="scattering events (pbrt's count; Mitsuba's max_depth is one more)")
    ap.add_argument("--roulette", type=parse_roulette, default=Roulette())
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    scene = load_scene(args.scene, skip_missing=True)
    w0, h0 = scene.resolution
    k = args.size / max(w0, h0)
    res = (max(1, round(w0 * k)), max(1, round(h0 * k)))
    pipe = Pipeline(scene, roulette=args.roulette)
    s = RenderSettings(args.spp, args.max_depth, res, 1)
    pipe.compile_kernels(s)
    dev, launch = pipe.device, pipe.device.run
    plain, stages = [], collections.defaultdict(list)

    def timed(kernel, n, *a, **kw):
        dev.queue.finish()
        t0 = time.perf_counter()
        ev = launch(kernel, n, *a, **kw)
        dev.queue.finish()
        spent[kernel.function_name] += time.perf_counter() - t0
        return ev

    for _ in range(args.repeat):
        dev.run = launch
        t0 = time.perf_counter()
        pipe.render(s)
        plain.append(time.perf_counter() - t0)
        spent = collections.Counter()
        dev.run = timed
        pipe.render(s)
        for name, t in spent.items():
            stages[name].append(t)
    dev.run = launch
    best = {name: min(ts) for name, ts in stages.items()}
    total = sum(best.values())
    print(f"# {scene.name} {res[0]}x{res[1]}, {args.spp} spp, depth {args.max_depth} "
          f"(scattering events), roulette {args.roulette.start}:{args.roulette.max_survival:g}"
          f"; features {' '.join(pipe.features)}")
    print(f"{'stage':18s} {'s':>8s} {'share':>7s}")
    for name, t in sorted(best.items(), key=lambda kv: -kv[1]):
        print(f"{name:18s} {t:8.3f} {100 * t / total:6.1f}%")
    print(f"{'sum of stages':18s} {total:8.3f}")
    print(f"{'untimed render':18s} {min(plain):8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
