#!/usr/bin/env python3
"""Reproduce the seed paper's evaluation ("ambient light cache") with clcache and write
docs/RESULTS.md: generated tables beside the paper's published numbers, plots, and the exact
commands that produced them.

    python scripts/reproduce_paper.py            # small: reduced resolution / spp / time,
                                                 # a few minutes per scene on 2 cores
    python scripts/reproduce_paper.py --full     # the paper's settings (scene resolution,
                                                 # 64 spp, long convergence curves)
    python scripts/reproduce_paper.py --quick    # smoke test: tiny images, seconds per scene
    python scripts/reproduce_paper.py --scenes veach-ajar --out out/ajar

Studies (as in the paper, section 5):
- veach-bidir: parameter study around the baseline photons 500, photon depth 5, voxel width 1
  (scene units), varying one at a time: photons 100/500/1000, photon depth 3/5/10, voxel
  width 0.5/1/1.5; cut-off 3, against the path tracer at max depth 3 (and 4).
- veach-ajar, bedroom: cut-off = path tracer max depth in 1, 3, 5, 7 with the evaluation
  configuration (voxel width 1, photons 1000, photon depth 3), plus error-vs-time curves for
  cut-off 3 against the path tracer at depth 3 and 4.
- every scene, equal time (beyond the paper): error-vs-time curves at 1/8 of the scene's
  resolution, from about 1 s to 128 s each (``--curve-budget``), against a deep path-traced
  reference (depth 64, 8192 spp; its own noise subtracted from the MSE) for the full-depth
  path tracer, the path tracers of depth c and c + 1, the seed's fixed cache and the
  progressive cache, c the default cut-off; the full-depth methods render to depth 64, the
  reference's depth (``--no-curves`` skips them).
Depths count scattering events as pbrt does (1 = direct light only; Mitsuba's max_depth is
one more); the paper's renderer is pbrt-v3, so its depths are in the same convention.

References: each scene's TungstenRender.exr, box-resampled to the render resolution
(`clcache reference --image`). Scenes live in scenes/<name>/ of the repo
root; a scene whose folder is absent or whose loader fails is skipped with a message (in the
output and in RESULTS.md). The sweeps write to --out (default out/reproduce, git-ignored) and
resume when rerun; the plots are copied to results/<scene>/ beside the report
(docs/results/<scene>/ by default).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENES_DIR = ROOT / "scenes"
DOCS = ROOT / "docs"
PLOTS = ("error_vs_depth.png", "error_vs_time.png", "parameters.png", "images.png",
         "pareto.png")

# ---------------------------------------------------------------------------------------
# The paper's published numbers, copied from /work/shared/paper/FIGURES.md (which took them
# from /work/shared/paper/ambient-light-cache.txt: Figures 3, 4 and 6). Renderer pbrt-v3 +
# cache, Intel i7 8th gen (12 threads), 64 spp at the scenes' full resolution.
# ---------------------------------------------------------------------------------------
# Parameter study, Veach-Bidir, cut-off / max depth 3. Baseline: voxel width 1, photon depth
# 5, photons 500. (label, varied parameter, value, total time s, preprocessing s)
PAPER_PARAMETER_STUDY = [
    ("path tracer, max depth 3", None, None, 67.0, None),
    ("cache baseline", None, None, 71.0, 0.048),
    ("photons 100", "photons", 100, 69.0, 0.012),
    ("photons 1000", "photons", 1000, 71.0, 0.032),
    ("photon depth 3", "photon_depth", 3, 69.0, 0.017),
    ("photon depth 10", "photon_depth", 10, 70.0, 0.030),
    ("voxel width 0.5", "voxel", 0.5, 68.0, 0.022),
    ("voxel width 1.5", "voxel", 1.5, 72.0, 0.023),
]
# Figure 3: path tracer depth 3 and cache baseline; which pair is which is not certain.
PAPER_FIG3_PAIRS = [(0.028, 0.3618), (0.133, 0.3358)]
# Figure 4: baseline + six variants, in an order the text does not tie to the labels.
PAPER_FIG4_PAIRS = [(0.133, 0.3365), (0.133, 0.3394), (0.133, 0.3358), (0.133, 0.3245),
                    (0.134, 0.3473), (0.133, 0.3378), (0.133, 0.3382)]
# Method evaluation: depth -> (cache MSE, PT MSE, cache FLIP, PT FLIP); the second unnamed
# set in the text is taken to be Bedroom (FIGURES.md).
PAPER_DEPTHS = {
    "veach-ajar": {1: (2.262, 2.960, 0.932, 0.965), 3: (0.441, 0.544, 0.582, 0.639),
                   5: (0.228, 0.249, 0.389, 0.418), 7: (0.240, 0.244, 0.359, 0.330)},
    "bedroom": {1: (0.152, 0.306, 0.643, 0.836), 3: (0.041, 0.064, 0.362, 0.486),
                5: (0.033, 0.034, 0.255, 0.300), 7: (0.035, 0.032, 0.220, 0.237)},
}
PAPER_CLAIMS = ("with cut-off 3 the cache is generally faster and better than a path tracer "
                "allowed one more bounce (depth 4): strongly on Bedroom, weakly on Veach-Ajar "
                "(MSE vs time, log-log)")

# ---------------------------------------------------------------------------------------
# What runs. Loader flags: bedroom's models/Mesh019.ply is absent from the shared copy
# (scenes/SOURCES.md), so it loads with --skip-missing.
# ---------------------------------------------------------------------------------------
SCENES = {
    "veach-bidir": {"file": "scene.xml", "study": "parameters", "loader": []},
    # the Mitsuba file: its floor has the reference's checkerboard; the pbrt file's plain
    # floor makes that scene 1.5x brighter than TungstenRender.exr (docs/REFERENCES.md)
    "veach-ajar": {"file": "scene.xml", "study": "depths", "loader": []},
    "bedroom": {"file": "scene.pbrt", "study": "depths", "loader": ["--skip-missing"]},
    # not in the paper; handy to check the pipeline (--scenes cornell-box)
    "cornell-box": {"file": "scene.pbrt", "study": "depths", "loader": []},
}
DEFAULT_SCENES = ["veach-bidir", "veach-ajar", "bedroom"]
# (resolution scale of the scene's, spp, time budget s per convergence curve)
MODES = {"quick": (1 / 20, 2, 1.0), "small": (3 / 20, 16, 15.0), "full": (1.0, 64, 150.0)}
# The equal-time curves (docs/RESULTS.md: Equal time): (resolution scale, deep reference spp,
# seconds per curve); the reference is path traced to depth 64 (`clcache reference`)
CURVE_MODES = {"quick": (1 / 20, 64, 2.0), "small": (1 / 8, 8192, 128.0),
               "full": (1 / 8, 32768, 256.0)}
BUDGETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


def scaled(res, scale):
    return max(4, round(res[0] * scale)), max(4, round(res[1] * scale))


def sweep_args(study: str, spp: int, budget: float) -> list[str]:
    if study == "parameters":
        # first value of each list = the paper's baseline (photons 500, depth 5, voxel 1)
        return ["--cutoff", "3", "--photons", "500,100,1000", "--photon-depth", "5,3,10",
                "--voxel", "1,0.5,1.5", "--design", "one-at-a-time", "--spp", str(spp),
                "--time-budget", f"{budget:g}", "--time-cutoffs", "3"]
    return ["--cutoff", "1,3,5,7", "--photons", "1000", "--photon-depth", "3", "--voxel", "1",
            "--spp", str(spp), "--time-budget", f"{budget:g}", "--time-cutoffs", "3"]


def equal_time_curves(name, path, spec, opts, curve_mode, out: Path, commands) -> int:
    """The five equal-time curves of one scene (sweep --curves-only) at the default cut-off,
    against a deep path-traced reference of depth 64: every full-depth method renders to
    depth 64 too, so that all converge to the reference (a scene's own max depth, 13 for
    veach-ajar, truncates 8 % of its light)."""
    from clcache.cache.settings import RECOMMENDED
    from clcache.scene.files import load_scene_with
    scale, ref_spp, seconds = curve_mode
    res = scaled(load_scene_with(str(path), opts).resolution, scale)
    rs, c = f"{res[0]}x{res[1]}", RECOMMENDED["cutoff"]
    ref = out / "deep_reference.exr"
    rc = run_cli(["reference", rel(path), *spec["loader"], "--resolution", rs, "--spp",
                  str(ref_spp), "--max-depth", "64", "-o", rel(ref), "--quiet"], commands)
    if rc == 0:
        rc = run_cli(["sweep", rel(path), *spec["loader"], "--reference", rel(ref), "--out",
                      rel(out), "--resolution", rs, "--cutoff", str(c), "--time-cutoffs",
                      str(c), "--time-budget", f"{seconds:g}", "--max-depth", "64",
                      "--curves-only", "--quiet"], commands)
    return rc


def rel(p) -> str:
    """``p`` relative to the repository root (the commands run there)."""
    return os.path.relpath(Path(p).resolve(), ROOT)


def run_cli(argv: list[str], commands: list[str]) -> int:
    from clcache import cli
    commands.append("clcache " + shlex.join(argv))
    print(f"\n$ {commands[-1]}", flush=True)
    return cli.main(argv)


def check_scene(name: str, scenes_dir: Path) -> tuple[Path | None, str]:
    """(scene file, '') if it loads, else (None, why it is skipped)."""
    from clcache.scene.files import load_scene_with
    spec = SCENES[name]
    folder = scenes_dir / name
    if not folder.is_dir():
        return None, f"folder {folder} is absent"
    path = folder / spec["file"]
    ref = folder / "TungstenRender.exr"
    if not path.exists():
        return None, f"{path} is absent"
    if not ref.exists():
        return None, f"{ref} (the reference) is absent"
    opts = {f.lstrip("-").replace("-", "_"): True for f in spec["loader"]}
    try:
        load_scene_with(str(path), opts)
    except Exception as e:  # any loader failure skips the scene, with its message
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return None, f"the loader failed: {type(e).__name__}: {msg}"
    return path, ""


def fmt(v, spec=".4g"):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return format(v, spec)


def load_runs(out: Path) -> tuple[list[dict], dict]:
    data = json.loads((out / "results.json").read_text())
    return data["runs"], data["meta"]


def find(runs, **kw):
    for r in runs:
        if all(r.get(k) == v for k, v in kw.items()):
            return r
    return None


def interp_loglog(curve: list[dict], t: float, key: str = "mse") -> float | None:
    """The curve's ``key`` at time ``t``, interpolated in log-log (None outside it)."""
    pts = [(p["time_s"], p[key]) for p in curve
           if p["time_s"] > 0 and p.get(key) is not None and p[key] > 0]
    for t0, y0 in pts:
        if t0 == t:
            return y0
    for (t0, y0), (t1, y1) in zip(pts, pts[1:]):
        if t0 <= t <= t1 and t1 > t0:
            a = (math.log(t) - math.log(t0)) / (math.log(t1) - math.log(t0))
            return math.exp(math.log(y0) + a * (math.log(y1) - math.log(y0)))
    return None


def convergence_section(runs: list[dict], c: int = 3) -> list[str]:
    conv = [r for r in runs if r["study"] == "convergence"]
    cache = find(conv, kind="cache", cutoff=c, schedule="fixed")
    pts = [("cache, cut-off %d" % c, cache), ("path tracer, max depth %d" % c,
                                             find(conv, kind="pt", max_depth=c)),
           ("path tracer, max depth %d" % (c + 1), find(conv, kind="pt", max_depth=c + 1))]
    if not any(r for _, r in pts):
        return []
    pt1 = pts[2][1]
    # equal time for the cache at c and the path tracer at c + 1: the earlier of the two
    # curves' last points, if both curves reach back that far
    t_eq = None
    if cache and pt1 and cache.get("curve") and pt1.get("curve"):
        t_eq = min(cache["curve"][-1]["time_s"], pt1["curve"][-1]["time_s"])
        if t_eq < max(cache["curve"][0]["time_s"], pt1["curve"][0]["time_s"]):
            t_eq = None
    at_head = f"MSE at {t_eq:.2f} s (interpolated)" if t_eq else "MSE at equal time"
    lines = ["Error vs time (progressive 1, 2, 4, ... spp; last point of each curve):", "",
             f"| curve | time s | spp | MSE | FLIP | {at_head} |", "|---|---|---|---|---|---|"]
    for name, r in pts:
        if not r or not r.get("curve"):
            lines.append(f"| {name} | – | – | – | – | – |")
            continue
        last = r["curve"][-1]
        at = interp_loglog(r["curve"], t_eq) if t_eq else None
        lines.append(f"| {name} | {last['time_s']:.2f} | {last['spp']} | {fmt(last['mse'])} | "
                     f"{fmt(last['flip'], '.4f')} | {fmt(at)} |")
    mine = interp_loglog(cache["curve"], t_eq) if t_eq else None
    theirs = interp_loglog(pt1["curve"], t_eq) if t_eq else None
    if mine is not None and theirs is not None:
        verdict = "lower" if mine < theirs else "higher"
        lines += ["", f"At {t_eq:.2f} s (both curves log-log interpolated) the cache at "
                      f"cut-off {c} has MSE {fmt(mine)}, {verdict} than the path tracer at "
                      f"depth {c + 1} ({fmt(theirs)}). The paper: {PAPER_CLAIMS}."]
    return lines + [""]


def value_at(curve: list[dict], t: float, key: str) -> float | None:
    """interp_loglog, and past the curve's end (a run stops before a pass that would not
    fit its budget) along its last segment up to 1.3 x its last time."""
    v = interp_loglog(curve, t, key)
    pts = [(p["time_s"], p[key]) for p in curve if p.get(key) is not None and p[key] > 0]
    if v is None and len(pts) >= 2 and pts[-1][0] < t <= 1.3 * pts[-1][0]:
        (t0, y0), (t1, y1) = pts[-2], pts[-1]
        v = y1 * (t / t1) ** (math.log(y1 / y0) / math.log(t1 / t0))
    return v


def curves_of(runs: list[dict], c: int) -> list[tuple[str, dict | None]]:
    """The equal-time curves, named, in the order they are tabled."""
    conv = [r for r in runs if r["study"] == "convergence"]
    full = max((r["max_depth"] for r in conv), default=None)
    return [(f"path tracer, full depth {full}", find(conv, kind="pt", max_depth=full)),
            (f"path tracer, depth {c}", find(conv, kind="pt", max_depth=c)),
            (f"path tracer, depth {c + 1}", find(conv, kind="pt", max_depth=c + 1)),
            (f"seed's fixed cache, cut-off {c}", find(conv, kind="cache", schedule="fixed")),
            (f"progressive cache, cut-off {c}",
             find(conv, kind="cache", schedule="progressive"))]


def equal_time_section(name: str, runs: list[dict], meta: dict, c: int) -> list[str]:
    """MSE against the deep reference at every budget for the five curves, and the issue's
    targets computed from them."""
    curves = curves_of(runs, c)
    longest = max((r["curve"][-1]["time_s"] for _, r in curves if r and r.get("curve")),
                  default=0)
    budgets = [b for b in BUDGETS if b <= 1.3 * longest]
    key = "mse_corrected" if any(p.get("mse_corrected") is not None for _, r in curves if r
                                 for p in r.get("curve") or []) else "mse"
    res = meta.get("resolution")
    lines = [f"### {name}: equal time", "",
             f"{res[0]}x{res[1]}, against a deep path-traced reference (depth 64, "
             f"`{rel(meta['reference'])}`); MSE "
             + ("less the reference's own noise (`mse_corrected`, docs/MEASURE.md: "
                "References)" if key == "mse_corrected" else "(the reference gives no noise)")
             + "; each curve's value at a budget is log-log interpolated between its points "
               "(after 1, 2, 4, ... passes), past its last point along its last segment.", "",
             "| curve | " + " | ".join(f"{b} s" for b in budgets)
             + " | FLIP (last) | spp (last) | photon passes |",
             "|---|" + "---|" * (len(budgets) + 3)]
    for label, r in curves:
        if not r or not r.get("curve"):
            lines.append(f"| {label} | " + " | ".join("–" for _ in budgets) + " | – | – | – |")
            continue
        vals = [value_at(r["curve"], b, key) for b in budgets]
        share = r["time_preprocess_s"] / r["time_total_s"] if r["time_total_s"] else 0
        lines.append(f"| {label} | " + " | ".join(fmt(v) for v in vals)
                     + f" | {fmt(r['curve'][-1]['flip'], '.4f')} | {r['spp']} | "
                     + (f"{share:.1%} of the time |" if r["kind"] == "cache" else "– |"))
    full, prog = curves[0][1], curves[4][1]
    if full and prog and full.get("curve") and prog.get("curve"):
        ratios, flips = [], []
        for b in budgets:
            a, f = value_at(prog["curve"], b, key), value_at(full["curve"], b, key)
            fa, ff = value_at(prog["curve"], b, "flip"), value_at(full["curve"], b, "flip")
            if a is not None and f:
                ratios.append((b, a / f))
            if fa is not None and ff is not None:
                flips.append(fa < ff)
        # the rate between the last two budgets the curve reaches
        last = [b for b in budgets if value_at(prog["curve"], b, key)][-2:]
        slope = None
        if len(last) == 2:
            y0, y1 = (max(value_at(prog["curve"], b, key), 1e-12) for b in last)
            slope = math.log(y1 / y0) / math.log(last[1] / last[0])
        met = [b for b, q in ratios if q <= 0.5]
        falls = f"t^{slope:.2f}" if slope is not None else "–"
        lines += ["", "Progressive cache against the full-depth path tracer: MSE ratio "
                  + ", ".join(f"{q:.2f} at {b} s" for b, q in ratios)
                  + f" (target <= 0.5: met at {len(met)} of {len(ratios)} budgets); FLIP "
                  f"lower at {sum(flips)} of {len(flips)}; between the last two budgets its "
                  f"MSE falls as {falls} (target: t^-0.5 or steeper)."]
    return lines + [""]


def parameter_section(runs: list[dict]) -> list[str]:
    grid = [r for r in runs if r["study"] == "grid"]
    base = next((r for r in grid if r.get("base")), None)
    lines = ["| configuration | total s | preprocessing ms | photons stored | MSE | relMSE | "
             "FLIP | paper total s | paper preprocessing ms |", "|" + "---|" * 9]
    for label, param, value, p_total, p_pre in PAPER_PARAMETER_STUDY:
        if label.startswith("path tracer"):
            r = find(grid, kind="pt", max_depth=3)
        elif param is None:
            r = base
        else:
            r = next((x for x in grid if x["kind"] == "cache" and base and x[param] == value
                      and all(x[k] == base[k] for k in ("photons", "photon_depth", "voxel")
                              if k != param)), None)
        if r is None:
            lines.append(f"| {label} | – | – | – | – | – | – | {fmt(p_total, '.0f')} | "
                         f"{fmt(p_pre and 1e3 * p_pre, '.0f')} |")
            continue
        lines.append(f"| {label} | {r['time_total_s']:.3f} | {1e3 * r['time_preprocess_s']:.2f} "
                     f"| {fmt(r.get('photons_stored'), 'd') if r.get('photons_stored') else '–'} "
                     f"| {fmt(r['mse'])} | {fmt(r['rel_mse'])} | {fmt(r['flip'], '.4f')} | "
                     f"{fmt(p_total, '.0f')} | {fmt(p_pre and 1e3 * p_pre, '.0f')} |")
    pt4 = find(grid, kind="pt", max_depth=4)
    if pt4:
        lines.append(f"| path tracer, max depth 4 (not in the paper) | {pt4['time_total_s']:.3f} "
                     f"| 0 | – | {fmt(pt4['mse'])} | {fmt(pt4['rel_mse'])} | "
                     f"{fmt(pt4['flip'], '.4f')} | – | – |")
    fig3 = ", ".join(f"MSE {m} / FLIP {f}" for m, f in PAPER_FIG3_PAIRS)
    fig4 = ", ".join(f"{m}/{f}" for m, f in PAPER_FIG4_PAIRS)
    lines += ["", "The paper's errors cannot be tied to rows (FIGURES.md): Figure 3 prints "
                  f"{fig3} for the path tracer at depth 3 and the cache baseline, order "
                  f"uncertain; Figure 4 prints the MSE/FLIP pairs {fig4} for the baseline and "
                  "the six variants in an unstated order. What they show: every variant's MSE "
                  "is 0.133-0.134 and FLIP 0.32-0.35, i.e. the parameters barely move the "
                  "error, and preprocessing grows with the photon count.", ""]
    if base:
        var = [r for r in grid if r["kind"] == "cache"]
        mses = [r["mse"] for r in var]
        flips = [r["flip"] for r in var]
        lines += [f"Here the {len(var)} cache configurations span MSE {fmt(min(mses))} to "
                  f"{fmt(max(mses))} and FLIP {min(flips):.4f} to {max(flips):.4f}.", ""]
    return lines


def depth_section(name: str, runs: list[dict]) -> list[str]:
    grid = [r for r in runs if r["study"] == "grid"]
    paper = PAPER_DEPTHS.get(name, {})
    lines = ["| depth | cache MSE | PT MSE | PT (depth+1) MSE | cache FLIP | PT FLIP | "
             "PT (depth+1) FLIP | cache s | PT s | PT (depth+1) s | paper cache MSE | "
             "paper PT MSE | paper cache FLIP | paper PT FLIP |",
             "|" + "---|" * 14]
    for d in sorted({r["cutoff"] for r in grid if r["kind"] == "cache"}):
        c = find(grid, kind="cache", cutoff=d)
        p = find(grid, kind="pt", max_depth=d)
        p1 = find(grid, kind="pt", max_depth=d + 1)
        pp = paper.get(d, (None,) * 4)

        def g(r, k, spec=".4g"):
            return fmt(r[k], spec) if r else "–"
        lines.append(f"| {d} | {g(c, 'mse')} | {g(p, 'mse')} | {g(p1, 'mse')} | "
                     f"{g(c, 'flip', '.4f')} | {g(p, 'flip', '.4f')} | {g(p1, 'flip', '.4f')} | "
                     f"{g(c, 'time_total_s', '.3f')} | {g(p, 'time_total_s', '.3f')} | "
                     f"{g(p1, 'time_total_s', '.3f')} | {fmt(pp[0])} | {fmt(pp[1])} | "
                     f"{fmt(pp[2])} | {fmt(pp[3])} |")
    return lines + [""]


def agreement_section(done: list[tuple[str, Path]]) -> list[str]:
    """Plain statements, each computed from the results, of where this agrees with the paper
    and where not, followed by the reasons that apply."""
    out = ["## Where this agrees with the paper, and where it does not", ""]
    for name, path in done:
        try:
            runs, _ = load_runs(path)
        except (OSError, ValueError, KeyError):
            continue
        if SCENES[name]["study"] == "parameters":
            var = [r for r in runs if r["study"] != "convergence" and r["kind"] == "cache"]
            if var:
                mses = [r["mse"] for r in var]
                pre = sorted((r["photons"], r["time_preprocess_s"]) for r in var
                             if r.get("photon_depth") == var[0].get("photon_depth"))
                spread = (max(mses) - min(mses)) / min(mses)
                out.append(f"- **{name}, parameters:** the cache configurations' MSE spans "
                           f"{spread:.1%} ({'agrees' if spread < 0.05 else 'disagrees'}: the "
                           "paper's variants span 0.133-0.134); preprocessing "
                           f"{'grows' if pre[-1][1] > pre[0][1] else 'does not grow'} from "
                           f"{1e3 * pre[0][1]:.1f} ms ({pre[0][0]} photons) to "
                           f"{1e3 * pre[-1][1]:.1f} ms ({pre[-1][0]}) (paper: grows).")
            c = find([r for r in runs if r["study"] != "convergence"], kind="cache")
            pt = find([r for r in runs if r["study"] != "convergence"], kind="pt", max_depth=3)
            if c and pt:
                pattern = pt["mse"] < c["mse"] and pt["flip"] > c["flip"]
                out.append(f"- **{name}, cache vs path tracer at depth 3:** the path tracer has "
                           f"{'lower' if pt['mse'] < c['mse'] else 'higher'} MSE and "
                           f"{'higher' if pt['flip'] > c['flip'] else 'lower'} FLIP than the "
                           "cache" + (", the pattern of the paper's Figure 3 pairs (one with "
                                      "the lower MSE has the higher FLIP), read as path tracer "
                                      "= MSE 0.028 / FLIP 0.3618." if pattern else "."))
        else:
            grid = [r for r in runs if r["study"] == "grid"]
            paper = PAPER_DEPTHS.get(name, {})
            for key, label in (("mse", "MSE"), ("flip", "FLIP")):
                ours, theirs, n = 0, 0, 0
                for d, pp in paper.items():
                    c, p = find(grid, kind="cache", cutoff=d), find(grid, kind="pt", max_depth=d)
                    if c and p:
                        n += 1
                        ours += c[key] < p[key]
                        theirs += pp[0 if key == "mse" else 2] < pp[1 if key == "mse" else 3]
                if n:
                    out.append(f"- **{name}, {label} by depth:** the cache beats the path tracer "
                               f"of the same depth at {ours} of {n} depths; in the paper at "
                               f"{theirs} of {n} ({'agrees' if ours == theirs else 'differs'}).")
        conv = [r for r in runs if r["study"] == "convergence"]
        cache = find(conv, kind="cache", cutoff=3, schedule="fixed")
        pt1 = find(conv, kind="pt", max_depth=4)
        if cache and pt1 and cache.get("curve") and pt1.get("curve"):
            t = min(cache["curve"][-1]["time_s"], pt1["curve"][-1]["time_s"])
            a, b = interp_loglog(cache["curve"], t), interp_loglog(pt1["curve"], t)
            if a is not None and b is not None:
                claim = {"bedroom": "strongly better", "veach-ajar": "weakly better"}.get(
                    name, "not stated")
                out.append(f"- **{name}, equal time ({t:.1f} s):** cache at cut-off 3 MSE "
                           f"{fmt(a)} vs path tracer at depth 4 {fmt(b)}: "
                           f"{'better' if a < b else 'worse'} by {abs(1 - a / b):.0%} "
                           f"(paper: {claim}).")
    out += ["", "Why the numbers differ from the paper's:", "",
            "- **Noise.** The default run renders tens of spp at a fraction of the resolution; "
            "its MSE is mostly variance (fireflies from glossy and caustic paths), which "
            "grows with depth, so the depth tables are noise-limited where the paper's are "
            "bias-limited. `--full` uses the paper's settings.",
            "- **Reference.** The paper compares with its own converged PBRT render; here the "
            "reference is Tungsten's render of the original scenes, and these are ports "
            "(bedroom lacks its carpet mesh; rough lamp glass is smooth): the error never "
            "reaches zero (docs/REFERENCES.md measures the path tracer alone against it).",
            "- **The seed's voxel gather is biased low.** It sums only the query's voxel with "
            "kernel radius sqrt(2) w, losing the kernel mass outside it: on a plane it returns "
            "about 0.34 of the cached radiance (tests/test_cache.py measures this in the "
            "furnace). The runs here use it, as the paper did; `--cache-gather neighbours` "
            "removes that bias.",
            "- **Machine.** 2 shared CPU cores through PoCL versus the paper's 12-thread i7; "
            "every run is timed once, so times carry a few percent of noise.", ""]
    return out


def write_results(path: Path, mode: str, done: list[tuple[str, Path]],
                  skipped: list[tuple[str, str]], commands: list[str], argv: list[str],
                  started: float) -> None:
    from clcache.core.device import get_device
    lines = ["# Reproducing the ambient light cache paper", "",
             f"Generated by `python scripts/reproduce_paper.py{' ' if argv else ''}"
             f"{shlex.join(argv)}` on {time.strftime('%Y-%m-%d %H:%M')} "
             f"(mode **{mode}**; this invocation {(time.time() - started) / 60:.1f} min, runs "
             f"resumed from earlier ones keep their own timings; device "
             f"{get_device().name}). Every number in the tables below is read from the sweeps' "
             "results.json files, except the columns marked *paper*, which are the published "
             "figures as listed in shared/paper/FIGURES.md (kept as data in the script).", "",
             "Depths count scattering events (pbrt's convention, the paper's renderer: 1 = "
             "direct light only; Mitsuba's max_depth is one more). MSE is over pixels and RGB "
             "channels; relMSE = mean((a-b)^2 / (b^2 + 1e-2)); FLIP is HDR-FLIP (mean). "
             "References: each scene's TungstenRender.exr, box-resampled to the render "
             "resolution. Times: seconds on this machine's CPU device (shared cores; the paper "
             "used a 12-thread i7 and 3 warm-ups + 5 repetitions; here every run is timed "
             "once after a kernel warm-up).", "",
             "Caveats: the reference is Tungsten's render of the original scene, the scenes "
             "here are pbrt/Mitsuba ports rendered by another renderer (e.g. the Veach-Ajar "
             "floor, bedroom's missing carpet mesh), so the error floor is not zero; at the "
             "reduced settings the errors are dominated by noise and by resampling, so they "
             "are comparable with each other, not with the paper's absolute values.", ""]
    if skipped:
        lines += ["## Skipped scenes", ""]
        lines += [f"- **{n}**: {why}" for n, why in skipped] + [""]
    for name, out in done:
        try:
            runs, meta = load_runs(out)
        except (OSError, ValueError, KeyError) as e:
            lines += [f"## {name}", "", f"No results: {e}", ""]
            continue
        plot_dir = Path("results") / name
        res = meta.get("resolution")
        lines += [f"## {name}", "",
                  f"{meta.get('triangles')} triangles, {res[0]}x{res[1]}, seed "
                  f"{meta.get('seed')}; sweep folder `{rel(out)}`"
                  f" ({len(runs)} runs).", ""]
        if SCENES[name]["study"] == "parameters":
            lines += parameter_section(runs)
        else:
            lines += depth_section(name, runs)
        lines += convergence_section(runs)
        for p in PLOTS:
            if (path.parent / plot_dir / p).exists():
                lines.append(f"![{name} {p[:-4]}]({(plot_dir / p).as_posix()})")
        lines.append("")
        if (out / "curves" / "results.json").exists():
            from clcache.cache.settings import RECOMMENDED
            cruns, cmeta = load_runs(out / "curves")
            lines += equal_time_section(name, cruns, cmeta, RECOMMENDED["cutoff"])
            if (path.parent / plot_dir / "equal_time.png").exists():
                lines += [f"![{name} equal time]({(plot_dir / 'equal_time.png').as_posix()})",
                          ""]
    lines += agreement_section(done)
    lines += ["## Commands", "", "Run in the repository root, in this order:", "", "```",
              *commands, "```", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--full", action="store_true", help="the paper's settings (hours on 2 cores)")
    g.add_argument("--quick", action="store_true", help="tiny smoke-test settings")
    ap.add_argument("--scenes", default=",".join(DEFAULT_SCENES),
                    help=f"comma list from {', '.join(SCENES)} (default: the paper's three)")
    ap.add_argument("--scenes-dir", type=Path, default=SCENES_DIR,
                    help=f"where the scene folders are (default {SCENES_DIR})")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "reproduce",
                    help="sweep folders go to OUT/<scene> (default out/reproduce)")
    ap.add_argument("--results", type=Path, default=DOCS / "RESULTS.md",
                    help="the generated report (default docs/RESULTS.md)")
    ap.add_argument("--spp", type=int, help="override the mode's spp")
    ap.add_argument("--time-budget", type=float, help="override the mode's seconds per curve")
    ap.add_argument("--scale", type=float, help="override the mode's resolution scale")
    ap.add_argument("--curve-budget", type=float,
                    help="override the mode's seconds per equal-time curve")
    ap.add_argument("--no-curves", action="store_true",
                    help="skip the equal-time curves against the deep reference")
    args = ap.parse_args(argv)
    argv = list(sys.argv[1:] if argv is None else argv)
    mode = "full" if args.full else "quick" if args.quick else "small"
    scale, spp, budget = MODES[mode]
    scale, spp = args.scale or scale, args.spp or spp
    budget = budget if args.time_budget is None else args.time_budget
    curve_mode = CURVE_MODES[mode]
    if args.curve_budget is not None:
        curve_mode = (*curve_mode[:2], args.curve_budget)
    names = [n.strip() for n in args.scenes.split(",") if n.strip()]
    unknown = [n for n in names if n not in SCENES]
    if unknown:
        ap.error(f"unknown scene(s) {', '.join(unknown)}; choose from {', '.join(SCENES)}")
    started = time.time()
    os.chdir(ROOT)
    commands = [f"python scripts/reproduce_paper.py {shlex.join(argv)}".rstrip(),
                "# which runs:"]
    done, skipped = [], []
    from clcache.scene.files import load_scene_with
    for name in names:
        print(f"\n=== {name} ===", flush=True)
        path, why = check_scene(name, args.scenes_dir)
        if path is None:
            print(f"reproduce_paper: skipping {name}: {why}", flush=True)
            skipped.append((name, why))
            continue
        spec = SCENES[name]
        opts = {f.lstrip("-").replace("-", "_"): True for f in spec["loader"]}
        res = scaled(load_scene_with(str(path), opts).resolution, scale)
        out = args.out / name
        ref = out / "reference.exr"
        rs = f"{res[0]}x{res[1]}"
        try:
            rc = run_cli(["reference", "--image", rel(path.parent / "TungstenRender.exr"),
                          "--resolution", rs, "-o", rel(ref)], commands)
            if rc == 0:
                rc = run_cli(["sweep", rel(path), *spec["loader"], "--reference", rel(ref),
                              "--out", rel(out), "--resolution", rs,
                              *sweep_args(spec["study"], spp, budget)], commands)
        except KeyboardInterrupt:
            print("reproduce_paper: interrupted; rerun to resume", file=sys.stderr)
            return 130
        except Exception as e:  # report and go on with the next scene
            traceback.print_exc()
            rc, why = 1, f"{type(e).__name__}: {e}"
        if rc != 0:
            why = why or f"clcache exited with status {rc} (its message is above)"
            print(f"reproduce_paper: {name} failed: {why}", flush=True)
            skipped.append((name, f"failed while running: {why}"))
            if not (out / "results.json").exists():
                continue
        if rc == 0 and not args.no_curves:
            try:
                rc = equal_time_curves(name, path, spec, opts, curve_mode, out / "curves",
                                       commands)
            except KeyboardInterrupt:
                print("reproduce_paper: interrupted; rerun to resume", file=sys.stderr)
                return 130
            if rc != 0:
                print(f"reproduce_paper: {name}: the equal-time curves failed (status {rc})",
                      flush=True)
        dest = args.results.resolve().parent / "results" / name
        dest.mkdir(parents=True, exist_ok=True)
        for p in PLOTS:
            if (out / p).exists():
                shutil.copyfile(out / p, dest / p)
        if (out / "curves" / "error_vs_time.png").exists():
            shutil.copyfile(out / "curves" / "error_vs_time.png", dest / "equal_time.png")
        done.append((name, out))
    write_results(args.results, mode, done, skipped, commands, argv, started)
    print(f"\nreproduce_paper: wrote {args.results} ({len(done)} scene(s) measured, "
          f"{len(skipped)} skipped or failed)")
    for n, why in skipped:
        print(f"  skipped {n}: {why}")
    return 0 if done or not names else 1


if __name__ == "__main__":
    sys.exit(main())
