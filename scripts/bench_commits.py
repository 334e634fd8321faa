"""Path-tracing speed of two checkouts side by side: is a change free for the scenes it does not
touch? Each round renders every scene once per checkout (in a fresh process for each, so they
never share a kernel cache or a warm allocator), alternating the checkouts, and the table
keeps each one's best time over the rounds (the least disturbed by the rest of the machine).

    python scripts/bench_commits.py OLD_CHECKOUT NEW_CHECKOUT [--rounds 3] [--spp 32]
        [--size 256] [--scenes cornell-box/scene.pbrt,veach-ajar/scene.pbrt,...]

A checkout is a folder with clcache/ and scenes/ (``git worktree add /tmp/old <commit>``).
The image means are printed too: a changed mean says the scene itself renders differently
there (a loader's fix), so its time is not a like-for-like comparison. Depth 8 (scattering
events, pbrt's convention; Mitsuba's max_depth would be 9).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

SCENES = "cornell-box/scene.pbrt,cornell-box/scene.xml,veach-ajar/scene.pbrt,veach-bidir/scene.xml"
CHILD = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from clcache.pipeline import Pipeline
from clcache.render.settings import RenderSettings
from clcache.scene import load_scene
spp, size = int(sys.argv[3]), int(sys.argv[4])
p = Pipeline(load_scene(sys.argv[1] + "/scenes/" + sys.argv[2]))
st = RenderSettings(spp, 8, (size, size), 1)
p.render(RenderSettings(1, 8, (size, size), 1))  # compiles every kernel
t0 = time.perf_counter()
img = p.render(st).image()
print(json.dumps({"s": time.perf_counter() - t0, "mean": float(img.mean())}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--scenes", default=SCENES)
    args = ap.parse_args()
    scenes = args.scenes.split(",")
    best: dict = {}
    for r in range(args.rounds):
        for scene in scenes:
            for root in (args.old, args.new):
                out = subprocess.run([sys.executable, "-c", CHILD, root, scene, str(args.spp),
                                      str(args.size)], capture_output=True, text=True)
                if out.returncode:
                    print(f"{root} {scene}: failed\n{out.stderr.strip()[-400:]}")
                    return 1
                res = json.loads(out.stdout.strip().splitlines()[-1])
                key = (scene, root)
                if key not in best or res["s"] < best[key]["s"]:
                    best[key] = res
        print(f"round {r + 1} of {args.rounds} done", file=sys.stderr)
    px = args.size * args.size * args.spp
    print(f"# best of {args.rounds} rounds, {args.size}x{args.size}, {args.spp} spp, depth 8")
    print(f"{'scene':26s} {'old Ms/s':>9s} {'new Ms/s':>9s} {'new/old':>8s} "
          f"{'old mean':>9s} {'new mean':>9s}")
    for scene in scenes:
        o, n = best[(scene, args.old)], best[(scene, args.new)]
        print(f"{scene:26s} {px / o['s'] / 1e6:9.2f} {px / n['s'] / 1e6:9.2f} "
              f"{o['s'] / n['s']:8.2f} {o['mean']:9.4f} {n['mean']:9.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
