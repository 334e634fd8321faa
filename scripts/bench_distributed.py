#!/usr/bin/env python
"""What distribution costs: the same render of the default scene with no scheduler, on
``local:1`` and on ``local:2`` (each worker on one core), end to end through ``clcache
render`` (cluster start, worker set-up and transfers included); the overhead per task from
renders split into tasks of different sizes, and the task size at which it falls under 5 %;
the bytes that travel; and what shipping a photon cache would cost against rebuilding it.

    python scripts/bench_distributed.py [--quick] [--seconds S]

``--seconds``: the length of the single-process render (default 30; --quick: 6).
Timings are reported, never asserted. Depth: scattering events (pbrt); Mitsuba's is +1.
"""
from __future__ import annotations

import argparse
import json
import pickle
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

RES = (256, 256)
DEPTH = 7


def cli_render(spp: int, extra: list[str], tmp: Path) -> dict:
    """``clcache render`` of the default scene; its --stats plus the process's wall time."""
    st = tmp / "s.json"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "clcache.cli", "render", "--spp", str(spp),
                    "--resolution", f"{RES[0]}x{RES[1]}", "--max-depth", str(DEPTH), "--quiet",
                    "--no-cache", "-o", str(tmp / "r.exr"), "--stats", str(st), *extra],
                   check=True, capture_output=True)
    return {**json.loads(st.read_text()), "wall_s": time.perf_counter() - t0}


def table(title, head, rows):
    print(f"\n== {title}")
    w = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(head)]
    print("  ".join(str(h).rjust(w[i]) for i, h in enumerate(head)))
    for r in rows:
        print("  ".join(str(c).rjust(w[i]) for i, c in enumerate(r)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seconds", type=float, default=None)
    args = ap.parse_args()
    seconds = args.seconds or (6.0 if args.quick else 30.0)
    from clcache import CacheSettings, Pipeline, RenderSettings, load_scene
    from clcache.cluster.connect import connect
    from clcache.cluster.render import render_on_cluster
    from clcache.cluster.tasks import SceneJob
    from clcache.render.film import Film

    p = Pipeline(load_scene(None))
    probe = RenderSettings(8, DEPTH, RES, 0)
    p.compile_kernels(probe)
    t0 = time.perf_counter()
    p.render(probe)
    per_spp = (time.perf_counter() - t0) / probe.spp
    spp = max(16, int(seconds / per_spp) // 16 * 16)
    print(f"default scene {RES[0]}x{RES[1]}, max depth {DEPTH} (scattering events), "
          f"{spp} spp (~{seconds:g} s in one process), no cache")

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows, base = [], None
        for label, extra in (("no scheduler", []), ("local:1", ["--scheduler", "local:1"]),
                             ("local:2", ["--scheduler", "local:2"]),
                             ("no scheduler", [])):
            r = cli_render(spp, extra, tmp)
            c = r.get("cluster") or {}
            if base is None:
                base = r
            rows.append([label, f"{r['wall_s']:.2f}", f"{r['time_s']['render']:.2f}",
                         f"{r['samples_per_s'] / 1e6:.3f}",
                         f"{base['wall_s'] / r['wall_s']:.3f}", c.get("tasks", "-"),
                         c.get("retried", "-"), c.get("bytes_received", "-")])
        table("end to end (clcache render; the no-scheduler run is repeated last to show drift)",
              ["run", "wall s", "render s", "Msamples/s", "speed vs first", "tasks",
               "retried", "bytes back"], rows)
        print("target: local:1 within 10% of no scheduler; local:2 >= 0.9x (2 cores: no more "
              "to gain)")

    s = RenderSettings(max(64, spp // 6), DEPTH, RES, 0)  # ~1/6 of the end-to-end render
    rows = []
    with connect("local:1") as client:
        job = SceneJob.make(None)
        render_on_cluster(client, job, replace(s, spp=1), Film(*RES))  # worker set-up
        for task_spp in (1, 4, 16, 64):
            single, wall = [], []
            for _ in range(2):  # alternating pairs, the best of each side
                t0 = time.perf_counter()
                p.render(s)
                single.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                info = render_on_cluster(client, job, s, Film(*RES), task_spp=task_spp)
                wall.append(time.perf_counter() - t0)
            one, many = min(single), min(wall)
            over = (many - one) / info["tasks"]
            rows.append([task_spp, info["tasks"], f"{many:.2f}", f"{one:.2f}",
                         f"{1e3 * over:.1f}", f"{100 * (many - one) / one:.1f}",
                         f"{1e3 * one / info['tasks']:.1f}"])
        job_bytes = len(pickle.dumps((job, s, None)))
    table(f"overhead per task on local:1 ({s.spp} spp, render only, set-up done; best of 2 "
          "alternating pairs)",
          ["task spp", "tasks", "cluster s", "one process s", "overhead ms/task",
           "overhead %", "task work ms"], rows)
    print(f"a task sends {job_bytes} bytes (job, settings) and returns the float64 sums of "
          f"every pixel: {RES[0] * RES[1] * 24:,} bytes; overhead under 5% from the first "
          f"row whose overhead % < 5")

    rows = []
    for n in (1000, 100_000, 1_000_000):
        c = p.build_cache(CacheSettings(cutoff=3, photons=n))
        t0 = time.perf_counter()
        c = p.build_cache(CacheSettings(cutoff=3, photons=n))
        build = time.perf_counter() - t0
        rows.append([f"{n:,}", f"{1e3 * build:.1f}", f"{c.nbytes:,}"])
    table("photon cache: rebuilt on every worker from the job's seed, or shipped",
          ["photons", "rebuild ms", "bytes to ship"], rows)
    print("workers rebuild it: the same photons (fixed slots, stable sort), no transfer, and "
          "the rebuild runs on every worker at once")
    return 0


if __name__ == "__main__":
    sys.exit(main())
