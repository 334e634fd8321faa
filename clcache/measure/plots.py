"""Plots of a sweep's results (matplotlib, Agg backend, no display needed). Every function
takes the run records of ``clcache.measure.sweep`` and writes one PNG; a plot without data
says so in the figure instead of being left out.

- ``error_vs_depth.png``: MSE and FLIP against depth; the cache at its cut-off c (baseline
  configuration) and the path tracer at its max depth, one line per spp (or the equal-time
  budget).
- ``error_vs_time.png``: log-log MSE and FLIP against total seconds (preprocessing included)
  of the progressive renders (1, 2, 4, ... spp): the cache at c and the path tracer at c and
  c + 1.
- ``parameters.png``: error (MSE, FLIP) and preprocessing time against photon count, voxel
  width and photon depth, each varied from the baseline with the others at the baseline.
- ``images.png``: the renders (cache at each cut-off, path tracer at each depth, baseline
  configuration), the reference, and each render's FLIP map.
- ``pareto.png``: MSE and FLIP against total time for every run; the Pareto front (no other
  run is both faster and more accurate) joined and its configurations named.

Depth axes count scattering events as pbrt does (1 = direct light only; Mitsuba's max_depth
is one more).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

DEPTH_LABEL = "depth (scattering events, pbrt: 1 = direct only; Mitsuba max_depth = +1)"
PLOTS = ("error_vs_depth.png", "error_vs_time.png", "parameters.png", "images.png",
         "pareto.png")
COLORS = {"cache": "tab:blue", "pt": "tab:orange", "pt+1": "tab:red",
          "progressive": "tab:green", "pt full": "black"}


def _figure(w: float, h: float):
    from matplotlib.figure import Figure
    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def _save(fig, path: Path) -> Path:
    path = Path(path)
    fig.savefig(path)
    return path


def _empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9,
            wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _budget(r: dict) -> str:
    return f"{r['spp']} spp" if r["study"] == "grid" else f"{r['time_budget_s']:g} s"


def _fixed(records: list[dict]) -> list[dict]:
    return [r for r in records if r["study"] in ("grid", "equal-time")]


def plot_error_vs_depth(records: list[dict], path) -> Path:
    fig = _figure(10, 4)
    axes = fig.subplots(1, 2)
    rows = [r for r in _fixed(records) if r["kind"] == "pt" or r.get("base")]
    for ax, metric, name in zip(axes, ("mse", "flip"), ("MSE", "FLIP")):
        if not rows:
            _empty(ax, "no fixed-spp or equal-time runs")
            continue
        budgets = sorted({_budget(r) for r in rows}, key=lambda b: float(b.split()[0]))
        for i, budget in enumerate(budgets):
            alpha = 1.0 - 0.6 * i / max(len(budgets) - 1, 1)
            for kind, lab, mk in (("cache", "cache, depth = cut-off", "o-"),
                                  ("pt", "path tracer, depth = max depth", "s--")):
                pts = sorted((r["depth"], r[metric]) for r in rows
                             if r["kind"] == kind and _budget(r) == budget)
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, mk, color=COLORS[kind], alpha=alpha,
                            label=f"{lab} ({budget})")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_xlabel(DEPTH_LABEL, fontsize=8)
        ax.set_ylabel(name)
        if metric == "mse":
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(f"{name} vs depth")
    return _save(fig, path)


def curve_kind(r: dict) -> str:
    """pt, fixed (a fixed cache) or progressive, of a sweep record."""
    if r["kind"] != "cache":
        return r["kind"]
    return "progressive" if r.get("schedule") == "progressive" else "fixed"


def curve_value(point: dict, metric: str) -> float:
    """A curve point's metric: the MSE less the reference's noise where it is known."""
    if metric == "mse" and point.get("mse_corrected") is not None:
        return point["mse_corrected"]
    return point[metric]


def plot_error_vs_time(records: list[dict], path) -> Path:
    fig = _figure(10, 4)
    axes = fig.subplots(1, 2)
    conv = [r for r in records if r["study"] == "convergence" and r.get("curve")]
    cuts = sorted({r["cutoff"] for r in conv if r["kind"] == "cache"})
    styles = ["-", "--", ":", "-."]
    for ax, metric, name in zip(axes, ("mse", "flip"), ("MSE", "FLIP")):
        if not conv:
            _empty(ax, "no progressive runs (--time-budget 0)")
            continue
        for i, c in enumerate(cuts):
            ls = styles[i % len(styles)]
            full = max((r["max_depth"] for r in conv if r["kind"] == "cache"), default=None)
            sel = [("fixed", c, f"fixed cache, cut-off {c}", "cache"),
                   ("progressive", c, f"progressive cache, cut-off {c}", "progressive"),
                   ("pt", c, f"path tracer, max depth {c}", "pt"),
                   ("pt", c + 1, f"path tracer, max depth {c + 1}", "pt+1")]
            if i == 0 and full not in (c, c + 1):
                sel.append(("pt", full, f"path tracer, max depth {full} (full)", "pt full"))
            for kind, d, lab, col in sel:
                r = next((r for r in conv if curve_kind(r) == kind and r["depth"] == d), None)
                if r is None:
                    continue
                t = [p["time_s"] for p in r["curve"]]
                y = [max(curve_value(p, metric), 1e-12) for p in r["curve"]]
                ax.plot(t, y, ls, marker=".", color=COLORS[col], label=lab)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("total time (s), photon passes included; points: 1, 2, 4, ... passes")
        corrected = metric == "mse" and any(p.get("mse_corrected") is not None
                                            for r in conv for p in r["curve"])
        ax.set_ylabel(name + (" less the reference's noise" if corrected else ""))
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(f"{name} vs time (log-log)")
    return _save(fig, path)


PARAM_AXES = (("photons", "photon paths traced"), ("voxel_width", "voxel width (scene units)"),
              ("photon_depth", "photon depth (surface hits per photon path)"))


def _param_slices(records: list[dict]) -> dict[str, list[dict]]:
    """For each parameter: the cache runs that differ from the baseline only in it (at the
    baseline's cut-off and budget)."""
    cache = [r for r in _fixed(records) if r["kind"] == "cache"]
    base = next((r for r in cache if r.get("base")), None)
    if base is None:
        return {p: [] for p, _ in PARAM_AXES}
    keys = ("cutoff", "photons", "voxel", "photon_depth", "gather", "mode", "spp",
            "time_budget_s", "study")
    out = {}
    for p, _ in PARAM_AXES:
        vary = "voxel" if p == "voxel_width" else p
        out[p] = sorted((r for r in cache
                         if all(r[k] == base[k] for k in keys if k != vary)),
                        key=lambda r: r[p] if r[p] is not None else 0)
    return out


def plot_parameters(records: list[dict], path) -> Path:
    fig = _figure(12, 6.5)
    axes = fig.subplots(2, 3)
    slices = _param_slices(records)
    for j, (p, xlabel) in enumerate(PARAM_AXES):
        rows = slices[p]
        top, bottom = axes[0, j], axes[1, j]
        if not rows:
            _empty(top, "no baseline cache run")
            _empty(bottom, "no baseline cache run")
            continue
        x = [r[p] for r in rows]
        top.plot(x, [r["mse"] for r in rows], "o-", color="tab:blue", label="MSE")
        top.set_ylabel("MSE", color="tab:blue")
        tw = top.twinx()
        tw.plot(x, [r["flip"] for r in rows], "s--", color="tab:green", label="FLIP")
        tw.set_ylabel("FLIP", color="tab:green")
        for ax in (top, tw):
            ax.ticklabel_format(axis="y", useOffset=False)
        top.set_title(f"error vs {p.replace('_', ' ')}" +
                      ("" if len(rows) > 1 else " (not varied)"), fontsize=9)
        bottom.plot(x, [1e3 * r["time_preprocess_s"] for r in rows], "o-", color="tab:purple")
        bottom.set_ylabel("preprocessing (ms)")
        bottom.set_xlabel(xlabel)
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
    r0 = next((r for r in records if r.get("base")), None)
    if r0:
        fig.suptitle(f"cache parameters, each varied from the baseline (cut-off "
                     f"{r0['cutoff']} in pbrt depth, {_budget(r0)}, {r0['gather']}/"
                     f"{r0['mode']})", fontsize=9)
    return _save(fig, path)


def _read_png(path) -> np.ndarray | None:
    from ..core.images import read_image
    try:
        return np.clip(read_image(path)[0][:, :, :3], 0, 1)
    except OSError:
        return None


def strip_runs(records: list[dict], limit: int = 10) -> list[dict]:
    """Renders for the strip: the baseline cache at each cut-off and the path tracer at each
    depth, at the first budget, ordered by depth."""
    rows = [r for r in _fixed(records) if r["kind"] == "pt" or r.get("base")]
    if not rows:
        return []
    first = _budget(rows[0])
    rows = [r for r in rows if _budget(r) == first]
    return sorted(rows, key=lambda r: (r["depth"], r["kind"] != "cache"))[:limit]


def plot_image_strip(records: list[dict], out_dir, reference_png, path,
                     per_row: int = 6) -> Path:
    """Renders with their FLIP maps underneath, ``per_row`` to a row pair, then the
    reference."""
    out_dir = Path(out_dir)
    rows = strip_runs(records, limit=12)
    items = rows + [None]                          # None: the reference
    cols = min(len(items), per_row)
    blocks = -(-len(items) // cols)
    fig = _figure(max(1.9 * cols, 4), 2.3 * blocks + 0.4)
    axes = fig.subplots(2 * blocks, cols, squeeze=False)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
        ax.axis("off")
    for k, r in enumerate(items):
        top, bottom = axes[2 * (k // cols), k % cols], axes[2 * (k // cols) + 1, k % cols]
        top.axis("on")
        if r is None:
            im = _read_png(reference_png)
            if im is not None:
                top.imshow(im)
            top.set_title("reference", fontsize=8)
            continue
        bottom.axis("on")
        for ax, key in ((top, "png"), (bottom, "flip_map")):
            im = _read_png(out_dir / r[key]) if r.get(key) else None
            if im is not None:
                ax.imshow(im)
        what = f"cache c{r['cutoff']}" if r["kind"] == "cache" else f"PT d{r['max_depth']}"
        top.set_title(f"{what}, {_budget(r)}, {r['time_total_s']:.2f} s", fontsize=7)
        bottom.set_title(f"FLIP {r['flip']:.3f}, MSE {r['mse']:.3g}", fontsize=7)
    fig.suptitle("renders, each above its FLIP error map; c = cut-off, d = max depth "
                 "(pbrt depth)" + ("" if rows else " - no runs yet"), fontsize=8)
    fig.savefig(path, dpi=90)
    return Path(path)


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both coordinates (lower is better),
    ordered by the first coordinate."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def short_labels(rows: list[dict]) -> list[str]:
    """Labels naming only the parameters that vary among the rows' cache runs."""
    cache = [r for r in rows if r["kind"] == "cache"]
    varying = [k for k in ("photons", "voxel", "photon_depth", "gather", "mode")
               if len({str(r.get(k)) for r in cache}) > 1]
    budgets = len({_budget(r) for r in rows}) > 1
    names = {"photons": "N", "voxel": "w", "photon_depth": "pd", "gather": "", "mode": ""}
    out = []
    for r in rows:
        if r["kind"] == "cache":
            s = f"cache c{r['cutoff']}" + "".join(f" {names[k]}{r[k]}" for k in varying)
        else:
            s = f"PT d{r['max_depth']}"
        out.append(s + (f" {_budget(r)}" if budgets else ""))
    return out


def plot_pareto(records: list[dict], path) -> Path:
    fig = _figure(11, 4.8)
    axes = fig.subplots(1, 2)
    rows = _fixed(records)
    labels = short_labels(rows)
    for ax, metric, name in zip(axes, ("mse", "flip"), ("MSE", "FLIP")):
        if not rows:
            _empty(ax, "no fixed-spp or equal-time runs")
            continue
        pts = [(r["time_total_s"], r[metric]) for r in rows]
        for kind, mk in (("cache", "o"), ("pt", "s")):
            sel = [p for p, r in zip(pts, rows) if r["kind"] == kind]
            if sel:
                ax.scatter(*zip(*sel), marker=mk, color=COLORS[kind], alpha=0.6,
                           label="cache" if kind == "cache" else "path tracer")
        front = pareto_front(pts)
        fx, fy = zip(*(pts[i] for i in front))
        ax.plot(fx, fy, "k-", lw=1, drawstyle="steps-post", label="Pareto front")
        for i in front:
            ax.annotate(labels[i], pts[i], fontsize=6, xytext=(4, 4),
                        textcoords="offset points")
        ax.set_xscale("log")
        if metric == "mse":
            ax.set_yscale("log")
        ax.set_xlabel("total time (s)")
        ax.set_ylabel(name)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(f"speed / accuracy: {name} (front named; c = cut-off, d = max depth)",
                     fontsize=9)
    return _save(fig, path)


def make_plots(records: list[dict], out_dir, reference_png) -> list[Path]:
    """Every plot of the module docstring, into ``out_dir``."""
    out_dir = Path(out_dir)
    return [plot_error_vs_depth(records, out_dir / PLOTS[0]),
            plot_error_vs_time(records, out_dir / PLOTS[1]),
            plot_parameters(records, out_dir / PLOTS[2]),
            plot_image_strip(records, out_dir, reference_png, out_dir / PLOTS[3]),
            plot_pareto(records, out_dir / PLOTS[4])]
