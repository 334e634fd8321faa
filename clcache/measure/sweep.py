"""Parameter sweeps (``clcache sweep``): the cache over a grid of its parameters against the
plain path tracer, every run timed and compared with a reference; results written after every
run, so an interrupted sweep keeps what finished and a rerun resumes.

Depth convention everywhere (columns, plots): scattering events as pbrt counts them, 1 =
direct light only; Mitsuba's ``max_depth`` is one more.

What runs (``plan``):

- study ``grid``: the cache at every combination of cut-off x photons x voxel width x photon
  depth x gather x mode x spp (``design="one-at-a-time"``: only the baseline and the variants
  that change one of photons / voxel / photon depth / gather / mode from it, at every cut-off
  and spp). The cache runs use one max depth for all, the scene's or ``max_depth``, which must
  exceed every cut-off (the cache is read at the first diffuse hit at depth >= cut-off; paths
  that meet only specular surfaces scatter on up to the max depth). The baseline: the plain
  path tracer (no cache) at max depth = c and c + 1 for every cut-off c, at every spp.
- study ``equal-time`` (``equal_time=S`` replaces ``grid``; spp is then not a parameter):
  every configuration above renders progressively until S seconds (preprocessing included)
  and is compared at equal time.
- study ``convergence`` (``time_budget > 0``): for every cut-off c (or ``time_cutoffs``), the
  baseline cache configuration at c (a fixed cache), the progressive cache at c (README's
  default cache, clcache/cache/progressive.py), and the path tracer at c, c + 1 and the cache
  runs' max depth (the full-depth path tracer) render in passes (Pipeline.render_passes:
  ~2^18 samples each) until the next pass would pass ``time_budget`` seconds; the error after
  1, 2, 4, ... passes and after the last is the error-vs-time curve.

The baseline configuration is the first value of every list (photons, voxel, photon depth,
gather, mode, spp): the parameter panel varies one parameter from it.

Times (seconds, ``time.perf_counter``): ``time_preprocess_s`` = photon trace + sort as the
cache measures them (kernels are compiled in a warm-up before any timing), ``time_render_s``
the render calls, ``time_total_s`` their sum. Scene loading and the BVH build are shared by
all runs and recorded once in ``results.json``'s ``meta``. Metric computation is not timed.

Resume: every run has a key, the digest of its configuration plus the context (scene
fingerprint, resolution, seed, device, renderer code; see ``clcache.measure.reference``). A
run whose key is in ``results.json`` with its image present is skipped; if only the
reference changed (SHA-256 of the reference pixels at the render resolution), its metrics are
recomputed from the stored EXR (convergence runs, whose intermediate images are not kept,
render again).
"""
from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import sys
import time
import uuid
import weakref
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core.errors import UserError

STUDIES = ("grid", "equal-time", "convergence")
CACHE_PARAMS = ("photons", "voxel", "photon_depth", "gather", "mode")
DEPTH_DOC = ("scattering events, pbrt convention: 1 = direct light only; Mitsuba's "
             "max_depth is one more")

# (column, meaning): the CSV header, in this order, and docs/MEASURE.md.
COLUMNS = [
    ("run_id", "file-name-safe run name; images are images/<run_id>.exr/.png/.flip.png"),
    ("label", "short human-readable name"),
    ("study", "grid (fixed spp), equal-time (fixed seconds) or convergence (passes "
              "until the time budget; the curve is in results.json and convergence.csv)"),
    ("kind", "cache, or pt (the plain path tracer, no cache)"),
    ("depth", f"cut-off for cache runs, max depth for pt runs ({DEPTH_DOC})"),
    ("cutoff", f"cache cut-off depth ({DEPTH_DOC}); empty for pt"),
    ("max_depth", f"maximum depth ({DEPTH_DOC})"),
    ("spp", "samples per pixel rendered"),
    ("time_budget_s", "seconds allowed (equal-time, convergence); empty for grid"),
    ("photons", "photon paths traced"),
    ("photon_depth", "surface hits per photon path"),
    ("voxel", "requested voxel width in scene units (auto = scene extent / 16)"),
    ("voxel_width", "voxel width used, scene units"),
    ("gather", "cache gather: voxel or neighbours"),
    ("mode", "cache mode: full or indirect"),
    ("schedule", "cache schedule: fixed (one cache) or progressive (a fresh, narrower cache "
                 "a pass; voxel_width is then the last pass's)"),
    ("photons_stored", "photons stored in the cache"),
    ("base", "1 if this cache run is the baseline configuration (first value of each list)"),
    ("time_total_s", "preprocessing + render seconds"),
    ("time_preprocess_s", "photon trace + sort seconds (0 for pt)"),
    ("time_photon_trace_s", "photon tracing seconds"),
    ("time_photon_sort_s", "photon sort seconds"),
    ("time_render_s", "render seconds"),
    ("samples_per_s", "camera samples per render second"),
    ("mse", "mean squared error vs the reference, over pixels and RGB channels"),
    ("mse_corrected", "mse less the reference's own noise (noise_mse in its metadata, which "
                      "clcache reference writes): an unbiased estimate of the MSE against the "
                      "truth; empty where the reference gives none"),
    ("rel_mse", "relative MSE, mean((a-b)^2 / (b^2 + 1e-2)), b = reference"),
    ("flip", "mean FLIP error (HDR-FLIP against an EXR reference, LDR-FLIP against PNG)"),
    ("flip_mode", "HDR or LDR"),
    ("run_index", "order in which runs finished, across resumed sessions (1, 2, ...)"),
    ("finished_at", "local time the run finished (ISO 8601)"),
    ("session", "id of the sweep invocation that rendered it"),
    ("key", "configuration key (resume skips runs whose key is present)"),
]
CURVE_COLUMNS = ["run_id", "label", "kind", "depth", "spp", "passes", "time_s",
                 "time_render_s", "mse", "mse_corrected", "rel_mse", "flip"]


@dataclass(frozen=True)
class Run:
    """One configuration to render. Cache fields are None for the path tracer."""
    kind: str
    study: str
    max_depth: int
    spp: int | None = None
    time_s: float | None = None
    cutoff: int | None = None
    photons: int | None = None
    photon_depth: int | None = None
    voxel: float | None = None
    gather: str | None = None
    mode: str | None = None
    buckets: int | None = None
    schedule: str | None = None   # cache runs: fixed or progressive

    @property
    def depth(self) -> int:
        return self.cutoff if self.kind == "cache" else self.max_depth

    def config(self) -> dict:
        return asdict(self)

    def run_id(self) -> str:
        parts = [self.study, self.kind]
        if self.kind == "cache":
            v = "auto" if self.voxel is None else f"{self.voxel:g}"
            parts.append(f"c{self.cutoff}-n{self.photons}-pd{self.photon_depth}-w{v}-"
                         f"{self.gather}-{self.mode}" + (f"-b{self.buckets}" if self.buckets
                                                         else "")
                         + ("-progressive" if self.schedule == "progressive" else ""))
        parts.append(f"d{self.max_depth}")
        parts.append(f"{self.spp}spp" if self.spp else f"t{self.time_s:g}s")
        return "_".join(parts)

    def label(self) -> str:
        if self.kind == "cache":
            v = "auto" if self.voxel is None else f"{self.voxel:g}"
            s = (f"{'progressive' if self.schedule == 'progressive' else 'cache'} "
                 f"c{self.cutoff} N{self.photons} pd{self.photon_depth} w{v} "
                 f"{self.gather}/{self.mode}")
        else:
            s = f"PT d{self.max_depth}"
        return s + (f" {self.spp}spp" if self.spp else f" {self.time_s:g}s")


@dataclass
class SweepConfig:
    """The grid. Lists: the first value of each is the baseline."""
    cutoffs: list = field(default_factory=lambda: [3])
    photons: list = field(default_factory=lambda: [1000])
    voxels: list = field(default_factory=lambda: [None])      # None: scene extent / 16
    photon_depths: list = field(default_factory=lambda: [3])
    gathers: list = field(default_factory=lambda: ["voxel"])
    modes: list = field(default_factory=lambda: ["full"])
    spps: list | None = None                                 # None: the scene's spp
    max_depth: int | None = None                             # cache runs; None: the scene's
    resolution: tuple | None = None                          # None: the scene's
    seed: int = 0
    time_budget: float = 10.0                                # convergence curves; 0: none
    time_cutoffs: list | None = None                         # None: every cut-off
    equal_time: float | None = None
    design: str = "grid"                                     # grid | one-at-a-time
    buckets: int | None = None
    grid: bool = True                                        # False: the curves alone

    def validate(self) -> "SweepConfig":
        from ..cache.settings import GATHERS, MODES
        for name in ("cutoffs", "photons", "voxels", "photon_depths", "gathers", "modes"):
            if not getattr(self, name):
                raise UserError(f"sweep: {name} must list at least one value")
        for g in self.gathers:
            if g not in GATHERS:
                raise UserError(f"sweep: cache gather must be one of {', '.join(GATHERS)}, "
                                 f"got {g!r}")
        for m in self.modes:
            if m not in MODES:
                raise UserError(f"sweep: cache mode must be one of {', '.join(MODES)}, "
                                 f"got {m!r}")
        if self.design not in ("grid", "one-at-a-time"):
            raise UserError(f"sweep: design must be grid or one-at-a-time, got {self.design!r}")
        if self.equal_time is not None and not (self.equal_time > 0):
            raise UserError(f"sweep: equal-time seconds must be > 0, got {self.equal_time!r}")
        if not (self.time_budget >= 0):
            raise UserError(f"sweep: time budget must be >= 0, got {self.time_budget!r}")
        if not self.grid and not self.time_budget > 0:
            raise UserError("sweep: --curves-only renders the convergence curves alone, which "
                            "need --time-budget > 0")
        return self

    def base_combo(self) -> dict:
        return {"photons": self.photons[0], "voxel": self.voxels[0],
                "photon_depth": self.photon_depths[0], "gather": self.gathers[0],
                "mode": self.modes[0]}

    def combos(self) -> list[dict]:
        lists = {"photons": self.photons, "voxel": self.voxels,
                 "photon_depth": self.photon_depths, "gather": self.gathers,
                 "mode": self.modes}
        if self.design == "grid":
            return [dict(zip(CACHE_PARAMS, vals))
                    for vals in itertools.product(*(lists[k] for k in CACHE_PARAMS))]
        base = self.base_combo()
        out = [base]
        for k in CACHE_PARAMS:
            for v in lists[k][1:]:
                out.append({**base, k: v})
        return _unique(out)


def _unique(items: list) -> list:
    seen, out = set(), []
    for it in items:
        h = json.dumps(it, sort_keys=True, default=str) if isinstance(it, dict) else it
        if h not in seen:
            seen.add(h)
            out.append(it)
    return out


def plan(cfg: SweepConfig, scene_max_depth: int, scene_spp: int,
         pixels: int = 1 << 16) -> list[Run]:
    """Every run of the sweep, in the order they render (grid first, convergence last);
    ``pixels`` of the render sizes the progressive cache's passes."""
    from ..cache.settings import CacheSettings
    cfg.validate()
    md = scene_max_depth if cfg.max_depth is None else cfg.max_depth
    src = "--max-depth" if cfg.max_depth is not None else "the scene's max depth"
    cutoffs = list(dict.fromkeys(cfg.cutoffs))
    tcuts = list(dict.fromkeys(cfg.time_cutoffs or cutoffs)) if cfg.time_budget > 0 else []
    bad = sorted({c for c in cutoffs + tcuts if c >= md})
    if bad:
        raise UserError(f"sweep: the cache runs render with max depth {md} ({src}), which "
                         f"must exceed every cut-off; cut-off {', '.join(map(str, bad))} "
                         f"would never read the cache: pass --max-depth {max(bad) + 1} or more")
    budgets = [(None, float(cfg.equal_time))] if cfg.equal_time else \
        [(int(s), None) for s in dict.fromkeys(cfg.spps or [scene_spp])]
    runs = []
    for c in cutoffs if cfg.grid else []:
        for spp, t in budgets:
            study = "equal-time" if t else "grid"
            for combo in cfg.combos():
                runs.append(Run("cache", study, md, spp, t, cutoff=c, buckets=cfg.buckets,
                                **combo))
            for d in (c, c + 1):
                runs.append(Run("pt", study, d, spp, t))
    t = float(cfg.time_budget)
    for c in tcuts:
        runs.append(Run("cache", "convergence", md, None, t, cutoff=c, buckets=cfg.buckets,
                        **cfg.base_combo()))
        pc = CacheSettings.chosen({"cutoff": c, "schedule": "progressive",
                                   "buckets": cfg.buckets}, md, pixels)
        runs.append(Run("cache", "convergence", md, None, t, cutoff=c, photons=pc.photons,
                        photon_depth=pc.photon_depth, voxel=pc.voxel, gather=pc.gather,
                        mode=pc.mode, buckets=pc.buckets, schedule="progressive"))
        for d in (c, c + 1, md):
            runs.append(Run("pt", "convergence", d, None, t))
    return list(dict.fromkeys(runs))


def is_base(run: Run, cfg: SweepConfig) -> bool:
    return run.kind == "cache" and run.schedule != "progressive" and all(getattr(run, k) == v
                                       for k, v in cfg.base_combo().items())


class ResultStore:
    """``results.json`` (+ ``results.csv``, ``convergence.csv``) in the sweep folder, rewritten
    atomically after every run. Records of runs outside the current plan are kept in the
    JSON (``earlier_runs``) so that a rerun of an older grid still resumes."""

    def __init__(self, out_dir: Path):
        self.dir = Path(out_dir)
        self.json_path = self.dir / "results.json"
        self.records: dict[str, dict] = {}
        self.meta: dict = {}
        if self.json_path.exists():
            try:
                data = json.loads(self.json_path.read_text())
            except ValueError as e:
                raise UserError(f"{self.json_path}: unreadable ({e}); move it away to start "
                                 f"a new sweep there") from None
            for r in data.get("runs", []) + data.get("earlier_runs", []):
                self.records[r["key"]] = r
            self.meta = data.get("meta", {})

    def get(self, key: str) -> dict | None:
        return self.records.get(key)

    def next_index(self) -> int:
        return 1 + max((r.get("run_index", 0) for r in self.records.values()), default=0)

    def put(self, record: dict, order: list[str]) -> None:
        self.records[record["key"]] = record
        self.write(order)

    def in_order(self, order: list[str]) -> list[dict]:
        return [self.records[k] for k in order if k in self.records]

    def write(self, order: list[str]) -> None:
        runs = self.in_order(order)
        inplan = set(order)
        earlier = [r for k, r in self.records.items() if k not in inplan]
        _atomic_write(self.json_path, json.dumps(
            {"meta": self.meta, "columns": dict(COLUMNS), "runs": runs,
             "earlier_runs": earlier}, indent=1, default=_json_default) + "\n")
        _atomic_write(self.dir / "results.csv", _csv_text(runs, [c for c, _ in COLUMNS]))
        points = [{**{k: r.get(k) for k in ("run_id", "label", "kind", "depth")}, **p}
                  for r in runs for p in r.get("curve") or []]
        _atomic_write(self.dir / "convergence.csv", _csv_text(points, CURVE_COLUMNS))


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    return str(o)


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else str(v)
    return str(v)


def _csv_text(rows: list[dict], columns: list[str]) -> str:
    import io
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in columns])
    return buf.getvalue()


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class _Estimator:
    """Seconds a run will take (for the ETA): its render time, from the render rate of the
    runs so far (or its time budget), plus the mean per-run overhead seen so far (cache build,
    metrics, image writing)."""

    def __init__(self, npix: int):
        self.npix = npix
        self.work, self.secs = 0.0, 0.0
        self.overhead, self.runs = 0.0, 0

    @staticmethod
    def _length(run: Run) -> float:
        # relative cost of one sample: path vertices traced, roughly
        return min((run.cutoff if run.kind == "cache" else run.max_depth) + 1, 6)

    def estimate(self, run: Run) -> float:
        extra = self.overhead / self.runs if self.runs else 0.0
        if run.time_s:
            return run.time_s + extra
        rate = self.secs / self.work if self.work else 1e-6
        return rate * run.spp * self.npix * self._length(run) + extra

    def learn(self, run: Run, spp: int, render_s: float, wall_s: float) -> None:
        if not run.time_s:
            self.work += spp * self.npix * self._length(run)
            self.secs += render_s
        self.overhead += max(wall_s - (run.time_s or render_s), 0.0)
        self.runs += 1


def _now_iso() -> str:
    t = time.time()
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(t)) + f".{int(t % 1 * 1e6):06d}"


def run_sweep(scene_spec, reference, out_dir, cfg: SweepConfig, device=None,
              loader_options: dict | None = None, progress: bool = True, on_run=None,
              log=None, argv: list | None = None, client=None,
              worker_device: str | None = None) -> list[dict]:
    """Plan, render, measure and plot a sweep; return the records of the plan's runs.

    ``on_run(record, done, total)`` is called after each run is written (an exception it
    raises, e.g. KeyboardInterrupt, stops the sweep with everything so far saved).
    ``client``: every run is a task on that Dask cluster (its workers on ``worker_device``);
    records land in the same files in the order runs finish."""
    from ..core.device import get_device
    from ..core.images import read_image, write_png
    from ..pipeline import Pipeline
    from .metrics import check_flip_reference, is_ldr_path, match_resolution, rgb, srgb_decode
    from ..core.progress import Progress
    from ..scene.files import digest, load_scene_with, scene_fingerprint
    from .reference import code_fingerprint, diff_components
    from . import plots
    log = log or (lambda m: print(f"clcache: {m}", file=sys.stderr))
    cfg.validate()
    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    device = device or (get_device() if client is None else None)
    t0 = time.perf_counter()
    scene = load_scene_with(scene_spec, loader_options)
    t_load = time.perf_counter() - t0
    for w in scene.warnings:
        log(f"warning: {w}")
    if cfg.equal_time and cfg.spps:
        log(f"warning: --equal-time {cfg.equal_time:g}: every run renders for that long; "
            f"--spp is ignored")
    res = tuple(cfg.resolution or scene.resolution)
    runs = plan(cfg, scene.max_depth, scene.spp, res[0] * res[1])

    ref_path = Path(reference)
    ref_px, ref_meta = read_image(ref_path)
    ldr = is_ldr_path(ref_path)
    ref = match_resolution(rgb(ref_px), res, f"reference {ref_path}")
    if not ldr:  # before any run: every run's FLIP would fail on it
        check_flip_reference(ref, f"reference {ref_path}")
    # identifies what the metrics compare against: the pixels used, not the file's bytes
    ref_sha = hashlib.sha256(np.ascontiguousarray(ref, np.float64).tobytes()).hexdigest()
    write_png(out / "images" / "reference.png", srgb_decode(ref) if ldr else ref)

    if client is not None:  # the workers' pipeline: its device is part of every run's key
        from ..cluster.tasks import SceneJob, on_pipeline
        t0 = time.perf_counter()
        job = SceneJob.make(scene_spec, loader_options, worker_device)
        info = client.submit(on_pipeline, job, _pipeline_info, (), "info", pure=False).result()
        t_setup = time.perf_counter() - t0
    ctx = {"scene": scene_fingerprint(scene_spec, loader_options),
           "resolution": list(res), "seed": cfg.seed,
           "device": device.name if client is None else info["device"],
           "code": code_fingerprint()}
    keys = [digest({"run": r.config(), "context": ctx}) for r in runs]
    store = ResultStore(out)
    old_ctx = store.meta.get("context")
    if old_ctx and old_ctx != ctx:
        names = {"code": "renderer code", "scene": "scene files or loader options"}
        what = sorted({names.get(k, k) for k in
                       (d.split(":")[0].split(" ")[0].split(".")[0]
                        for d in diff_components(old_ctx, ctx))})
        log(f"the last sweep in {out} ran with a different {', '.join(what)} (see "
            f"clcache/measure/reference.py): its runs do not match this one's keys and are kept in "
            f"results.json as earlier_runs")
    # the reference's own noise, where it says (clcache reference) and is used as rendered
    noise = ref_meta.get("noise_mse") if not ldr and \
        tuple(ref_meta.get("resolution") or ()) == res else None
    measure = _Measure(ref, ldr, ref_sha, out, noise)

    todo = []
    for run, key in zip(runs, keys):
        rec = store.get(key)
        if rec is None or not (out / rec["image"]).exists():
            todo.append((run, key))
        elif rec.get("reference_sha256") != ref_sha:
            if rec["study"] == "convergence":
                todo.append((run, key))
            else:
                measure.remeasure(rec)
                store.records[key] = rec
    skipped = len(runs) - len(todo)
    if skipped:
        log(f"resuming {out}: {skipped} of {len(runs)} runs already done, {len(todo)} to go")

    if client is None:
        t0 = time.perf_counter()
        renderer = Pipeline(scene, device)
        info = _pipeline_info(renderer)
        t_setup = time.perf_counter() - t0
    store.meta = {
        "scene": str(scene_spec) if scene_spec else f"builtin:{scene.name}",
        "scene_name": scene.name, "triangles": scene.num_triangles,
        "reference": str(ref_path.resolve()), "reference_sha256": ref_sha,
        "reference_resolution": [ref_px.shape[1], ref_px.shape[0]],
        "resolution": list(res), "seed": cfg.seed, "device": info["device"],
        "features": info["features"], "depth_convention": DEPTH_DOC,
        "config": asdict(cfg), "argv": argv, "context": ctx,
        "time_s": {"load": t_load, "bvh": info["timings"]["bvh"],
                   "build_kernels": info["timings"]["build_kernels"], "setup": t_setup},
        "rel_mse_eps": 1e-2, "flip_mode": "LDR" if ldr else "HDR",
    }
    store.write(keys)

    session = f"{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"

    def finish(run, key, rec, img):
        rec.update({"key": key, "run_id": run.run_id(), "label": run.label(),
                    "base": is_base(run, cfg), "run_index": store.next_index(),
                    "finished_at": _now_iso(), "session": session})
        measure.save(rec, img)
        store.put(rec, keys)

    if client is not None:
        _sweep_on_cluster(client, job, todo, res, cfg.seed, measure, finish, progress, on_run)
        records = store.in_order(keys)
        plots.make_plots(records, out, out / "images" / "reference.png")
        return records
    est = _Estimator(res[0] * res[1])
    _warm_up(renderer, [r for r, _ in todo], res, cfg.seed)
    bar = Progress("sweep", 1.0, enabled=progress and bool(todo))
    done_units = 0.0
    try:
        for i, (run, key) in enumerate(todo):
            remaining = sum(est.estimate(r) for r, _ in todo[i:])
            total = done_units + remaining
            this = est.estimate(run)
            bar.label = f"sweep {i + 1}/{len(todo)}"

            def tick(frac, _d=done_units, _t=total, _e=this):
                bar(_d + min(max(frac, 0.0), 1.0) * _e, _t)

            t_run = time.perf_counter()
            rec, img = _execute(renderer, run, res, cfg.seed, measure, tick)
            finish(run, key, rec, img)
            est.learn(run, rec["spp"], rec["time_render_s"], time.perf_counter() - t_run)
            done_units += this
            bar(done_units, total)
            if on_run:
                on_run(rec, i + 1, len(todo))
    finally:
        bar.close()
    records = store.in_order(keys)
    plots.make_plots(records, out, out / "images" / "reference.png")
    return records


class _Measure:
    """Metrics against the sweep's reference and the image files of a run."""

    def __init__(self, ref, ldr: bool, ref_sha: str, out: Path, noise: float | None = None):
        self.ref, self.ldr, self.ref_sha, self.out = ref, ldr, ref_sha, out
        self.noise = noise

    def __call__(self, img) -> tuple[dict, np.ndarray]:
        from .metrics import compare, srgb_encode
        test = srgb_encode(img) if self.ldr else img
        m, fmap = compare(test, self.ref, ldr=self.ldr)
        m["mse_corrected"] = None if self.noise is None else m["mse"] - self.noise
        return m, fmap

    def save(self, rec: dict, img) -> None:
        from ..core.images import write_exr, write_png
        base = f"images/{rec['run_id']}"       # run ids may hold dots (t0.5s)
        rec["image"], rec["png"], rec["flip_map"] = (base + ".exr", base + ".png",
                                                      base + ".flip.png")
        rec["reference_sha256"] = self.ref_sha
        fmap = rec.pop("_flip_map")
        write_exr(self.out / rec["image"], img, {k: v for k, v in rec.items() if k != "curve"})
        write_png(self.out / rec["png"], img)
        write_flip_map(self.out / rec["flip_map"], fmap)

    def remeasure(self, rec: dict) -> None:
        from ..core.images import read_image
        img, _ = read_image(self.out / rec["image"])
        m, fmap = self(img[:, :, :3])
        rec.update(m)
        rec["reference_sha256"] = self.ref_sha
        rec["metrics_recomputed"] = True
        write_flip_map(self.out / rec["flip_map"], fmap)


def write_flip_map(path, fmap) -> None:
    """FLIP's magma map (display values in [0, 1]) as an 8-bit PNG, written as is."""
    import OpenImageIO as oiio
    from ..core.images import _write
    px = np.round(np.clip(np.asarray(fmap, np.float64), 0, 1) * 255).astype(np.uint8)
    h, w, c = px.shape
    _write(path, oiio.ImageSpec(w, h, c, oiio.UINT8), np.ascontiguousarray(px))


def _cache_settings(run: Run):
    from ..cache.settings import CacheSettings
    return CacheSettings(cutoff=run.cutoff, photons=run.photons, photon_depth=run.photon_depth,
                         voxel=run.voxel, gather=run.gather, mode=run.mode,
                         buckets=run.buckets, schedule=run.schedule or "fixed").validate()


def _pipeline_info(pipeline) -> dict:
    """What a sweep records of the pipeline that renders its runs."""
    return {"features": pipeline.features, "timings": pipeline.timings,
            "device": pipeline.device.name}


#: Pipelines of this (worker) process that a cluster sweep has warmed up.
_warmed = weakref.WeakSet()


def _execute_on_worker(pipeline, run, res, seed, measure, runs) -> tuple[dict, np.ndarray]:
    """A sweep's run as a cluster task: the worker's pipeline is warmed up once for all the
    sweep's runs, then the run renders as it does in one process."""
    if pipeline not in _warmed:
        _warm_up(pipeline, runs, res, seed)
        _warmed.add(pipeline)
    return _execute(pipeline, run, res, seed, measure, lambda frac: None)


def _sweep_on_cluster(client, job, todo, res, seed, measure, finish, progress, on_run) -> None:
    """Every run of ``todo`` as a task; each is saved (``finish``) as it arrives."""
    from ..cluster.render import TaskSet
    from ..cluster.tasks import on_pipeline
    from ..core.progress import Progress
    ts = TaskSet(client)
    runs = [r for r, _ in todo]
    for run, _ in todo:
        ts.submit(on_pipeline, job, _execute_on_worker, (run, res, seed, measure, runs))
    bar = Progress("sweep on the cluster", len(todo), enabled=progress and bool(todo))
    done = 0
    try:
        for i, (rec, img) in ts.completed():
            run, key = todo[i]
            finish(run, key, rec, img)
            done += 1
            bar(done, len(todo))
            if on_run:
                on_run(rec, done, len(todo))
    finally:
        bar.close()


def _warm_up(renderer, runs: list, res, seed: int) -> None:
    """Compile (or load from the binary cache) every kernel the timed runs use, and touch
    buffers of the largest size they need, so neither compile time nor first-touch page
    faults (slow on this project's VMs: docs/PERF.md: Device and kernels build) land in a
    measurement."""
    from ..render.settings import RenderSettings
    npix = res[0] * res[1]
    spp = max((r.spp or renderer.max_paths) for r in runs) if runs else 1
    wave_spp = max(1, -(-min(renderer.max_paths, npix * spp) // npix))  # the largest wave
    renderer.render(RenderSettings(wave_spp, 1, res, seed))
    caches = [_cache_settings(r) for r in runs if r.kind == "cache"]
    if not caches:
        return
    # the largest photon pass, for its scratch buffers
    renderer.build_cache(replace(caches[0], photons=max(c.photons for c in caches),
                                 photon_depth=max(c.photon_depth for c in caches)), seed)
    # each distinct cache build: its -D options follow gather, mode, voxel and buckets (cut-off
    # 1 at max depth 2: NEE, shadow rays and lookups all launch)
    for cs in {(c.gather, c.mode, c.voxel, c.buckets): c for c in caches}.values():
        renderer.compile_kernels(RenderSettings(wave_spp, 2, res, seed), replace(cs, cutoff=1),
                                 seed)


def _execute(renderer, run: Run, res, seed: int, measure: _Measure,
             tick) -> tuple[dict, np.ndarray]:
    """Render one run in passes (Pipeline.render_passes: one pass of ``run.spp``, or passes
    of the schedule's size within ``run.time_s``); its record (timings, metrics; image paths
    are added by save)."""
    from ..cache.settings import pass_spp
    from ..pipeline import Passes
    from ..render.film import Film
    from ..render.settings import MAX_SAMPLE, RenderSettings
    cs = _cache_settings(run) if run.kind == "cache" else None
    film = Film(*res)
    curve = []
    spp = run.spp or MAX_SAMPLE
    log = Passes(run.spp if run.time_s is None and not (cs and cs.progressive)
                 else pass_spp(cs, res[0] * res[1]), run.time_s)

    def point(log):
        m, _ = measure(film.image())
        curve.append({"spp": log.spp, "passes": log.passes, "time_s": log.elapsed_s,
                      "time_render_s": log.render_s, "mse": m["mse"],
                      "mse_corrected": m["mse_corrected"], "rel_mse": m["rel_mse"],
                      "flip": m["flip"]})

    def on_pass(log):  # the convergence curve: the error after 1, 2, 4, ... passes and last
        if run.study == "convergence" and log.passes & (log.passes - 1) == 0:
            point(log)

    renderer.render_passes(RenderSettings(spp, run.max_depth, res, seed), cs, film,
                           run.time_s, lambda d, n: tick(d / n), on_pass, log)
    if run.study == "convergence" and curve[-1]["passes"] != log.passes:
        point(log)
    spp, t_render, pre = log.spp, log.render_s, log.timings
    stats = log.cache.stats() if log.cache else {}
    if cs is not None and cs.progressive:
        stats = {**stats, **log.stats()}
    t_pre = log.rebuild_s
    img = film.image()
    metrics, fmap = measure(img)
    rec = {"study": run.study, "kind": run.kind, "depth": run.depth, "cutoff": run.cutoff,
           "max_depth": run.max_depth, "spp": spp, "time_budget_s": run.time_s,
           "photons": run.photons, "photon_depth": run.photon_depth,
           "voxel": ("auto" if run.voxel is None else run.voxel) if run.kind == "cache"
           else None,
           "voxel_width": stats.get("voxel"), "gather": run.gather, "mode": run.mode,
           "schedule": (run.schedule or "fixed") if run.kind == "cache" else None,
           "photons_stored": stats.get("photons_stored"),
           "time_total_s": t_pre + t_render, "time_preprocess_s": t_pre,
           "time_photon_trace_s": pre["photon_trace"], "time_photon_sort_s": pre["photon_sort"],
           "time_render_s": t_render,
           "samples_per_s": film.samples / t_render if t_render > 0 else 0.0,
           **metrics, "cache": stats or None, "curve": curve or None, "_flip_map": fmap}
    return rec, img


def format_table(records: list[dict]) -> str:
    """A plain-text summary of the runs (what ``clcache sweep`` prints at the end)."""
    head = f"{'run':<46} {'spp':>6} {'total s':>9} {'pre ms':>8} {'MSE':>11} " \
           f"{'relMSE':>10} {'FLIP':>7}"
    lines = [head, "-" * len(head)]
    for r in records:
        lines.append(f"{r['label'][:46]:<46} {r['spp']:>6} {r['time_total_s']:>9.3f} "
                     f"{1e3 * r['time_preprocess_s']:>8.2f} {r['mse']:>11.4g} "
                     f"{r['rel_mse']:>10.4g} {r['flip']:>7.4f}")
    return "\n".join(lines)
