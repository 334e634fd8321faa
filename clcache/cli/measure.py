"""The measurement subcommands of ``clcache``: ``reference``, ``compare`` and ``sweep``
(registered into the main parser by clcache/cli/__init__.py). See docs/MEASURE.md.

Depth convention: ``--max-depth`` and ``--cutoff`` count scattering events as pbrt does
(1 = direct light only); Mitsuba's ``max_depth`` is one more.
"""
from __future__ import annotations

import argparse
import json
import sys
from contextlib import contextmanager
from pathlib import Path

from .args import (add_cluster_arguments, nonneg_int, parse_resolution, positive_float,
                   positive_int, positive_seconds, seconds)
from ..core.errors import UserError
from .outputs import check_folder, check_output

COMMANDS = ("reference", "compare", "sweep")
DEPTH_HELP = "scattering events, pbrt's convention: 1 = direct light only (Mitsuba's " \
             "max_depth is one more)"


def _list_of(conv, what: str):
    def parse(text: str) -> list:
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma list of {what}, got {text!r}")
        try:
            return [conv(t) for t in items]
        except (argparse.ArgumentTypeError, ValueError) as e:
            raise argparse.ArgumentTypeError(f"in {text!r}: {e}") from None
    return parse


def _voxel(text: str):
    return None if text.lower() == "auto" else positive_float(text)


def _choice(options):
    def parse(text: str) -> str:
        if text not in options:
            raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(options)}")
        return text
    return parse


def _loader_flags(p) -> None:
    p.add_argument("--skip-missing", action="store_true",
                   help="scene loader: skip shapes whose mesh file is missing (with a warning)")
    p.add_argument("--substitute-unsupported", action="store_true",
                   help="scene loader: render unsupported materials as diffuse 0.5")


def _loader_options(args) -> dict:
    return {"skip_missing": args.skip_missing,
            "substitute_unsupported": args.substitute_unsupported}


def register(sub) -> None:
    """Add ``reference``, ``compare`` and ``sweep`` to the ``clcache`` subparsers."""
    from ..cache.settings import GATHERS, MODES
    from ..measure.reference import DEFAULT_MAX_DEPTH, DEFAULT_SPP

    r = sub.add_parser("reference", help="render (or reuse) a high-spp path-traced reference",
                       description="A deep, high-spp path-traced reference (no cache), reused "
                                   "while the scene files, settings and renderer code are "
                                   "unchanged (key in the EXR metadata and "
                                   "$CLCACHE_CACHE_DIR/references.json). --image uses a given "
                                   "image instead, box-resampled to the resolution.")
    r.add_argument("scene", nargs="?", default=None,
                   help="scene file or builtin name (default: the embedded Cornell box)")
    r.add_argument("--spp", type=positive_int, default=None,
                   help=f"samples per pixel (default {DEFAULT_SPP})")
    r.add_argument("--max-depth", type=nonneg_int, default=None,
                   help=f"maximum depth, {DEPTH_HELP} (default {DEFAULT_MAX_DEPTH})")
    r.add_argument("--resolution", type=parse_resolution, help="WxH (default: the scene's)")
    r.add_argument("--seed", type=nonneg_int, default=0, help="random seed (default 0)")
    r.add_argument("--device", help="OpenCL device (see `clcache devices`)")
    r.add_argument("-o", "--output", required=True, help="reference EXR (PNG preview beside)")
    r.add_argument("--image", help="use this image (EXR, or PNG decoded from sRGB) as the "
                                   "reference instead of rendering; resampled (box filter) to "
                                   "--resolution, or the scene's when a scene is given")
    r.add_argument("--force", action="store_true", help="render even if a matching one exists")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    _loader_flags(r)
    add_cluster_arguments(r, task_spp=False)

    c = sub.add_parser("compare", help="MSE, relative MSE and FLIP of an image vs a reference",
                       description="Prints MSE, relative MSE = mean((a-b)^2 / (b^2 + 1e-2)) "
                                   "and mean FLIP (HDR-FLIP for EXR inputs, LDR-FLIP if either "
                                   "is PNG), and writes the FLIP error map. A reference of "
                                   "another resolution is box-resampled to the image's, with "
                                   "a warning.")
    c.add_argument("image")
    c.add_argument("ref")
    c.add_argument("--flip-map", help="FLIP error map PNG (default: IMAGE.flip.png beside it)")
    c.add_argument("--json", help="also write the metrics as JSON to this file")

    s = sub.add_parser("sweep", help="cache parameter sweep vs the path tracer: CSV, JSON, "
                                     "images, plots",
                       description="Renders the cache over a grid (each option takes a comma "
                                   "list; the first value of each is the baseline) and the "
                                   "plain path tracer at max depth c and c+1 for every "
                                   "cut-off c; records times, spp, MSE, relMSE and FLIP; "
                                   "writes DIR/results.csv, results.json, images/ and plots. "
                                   "Rerunning resumes: finished runs are skipped.")
    s.add_argument("scene", nargs="?", default=None,
                   help="scene file or builtin name (default: the embedded Cornell box)")
    s.add_argument("--reference", required=True,
                   help="reference image (EXR: HDR-FLIP; PNG: LDR-FLIP), box-resampled to the "
                        "render resolution with a warning if it differs")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--cutoff", metavar="LIST",
                   type=_list_of(nonneg_int, "depths"), default=[3],
                   help=f"cache cut-off depths ({DEPTH_HELP}; default 3)")
    s.add_argument("--photons", metavar="LIST",
                   type=_list_of(nonneg_int, "counts"), default=[1000],
                   help="photon paths traced (default 1000)")
    s.add_argument("--voxel", metavar="LIST", type=_list_of(_voxel, "widths"), default=[None],
                   help="voxel widths in scene units, or auto = scene extent / 16 (default)")
    s.add_argument("--photon-depth", metavar="LIST",
                   type=_list_of(positive_int, "depths"), default=[3],
                   help="surface hits per photon path (default 3)")
    s.add_argument("--cache-gather", metavar="LIST",
                   type=_list_of(_choice(GATHERS), "gathers"),
                   default=["voxel"], help=f"{' | '.join(GATHERS)} (default voxel)")
    s.add_argument("--cache-mode", metavar="LIST",
                   type=_list_of(_choice(MODES), "modes"), default=["full"],
                   help=f"{' | '.join(MODES)} (default full)")
    s.add_argument("--spp", metavar="LIST",
                   type=_list_of(positive_int, "sample counts"), default=None,
                   help="samples per pixel (default: the scene's)")
    s.add_argument("--max-depth", type=nonneg_int, default=None,
                   help=f"max depth of the cache runs ({DEPTH_HELP}); default the scene's; "
                        f"must exceed every cut-off. The path tracer runs at c and c+1.")
    s.add_argument("--resolution", type=parse_resolution, help="WxH (default: the scene's)")
    s.add_argument("--seed", type=nonneg_int, default=0, help="random seed (default 0)")
    s.add_argument("--device", help="OpenCL device (see `clcache devices`)")
    s.add_argument("--time-budget", type=seconds, default=10.0,
                   help="seconds per progressive render (1, 2, 4, ... spp) for the error-vs-"
                        "time plot: cache at c, path tracer at c and c+1 (default 10; 0: none)")
    s.add_argument("--time-cutoffs", metavar="LIST",
                   type=_list_of(nonneg_int, "depths"), default=None,
                   help="cut-offs that get error-vs-time curves (default: every --cutoff)")
    s.add_argument("--curves-only", action="store_true",
                   help="render the convergence curves alone (no grid of fixed-spp runs)")
    s.add_argument("--equal-time", type=positive_seconds, default=None, metavar="S",
                   help="every configuration renders progressively for S seconds "
                        "(preprocessing included) instead of a fixed spp; --spp is ignored")
    s.add_argument("--design", choices=("grid", "one-at-a-time"), default="grid",
                   help="grid: every combination; one-at-a-time: the baseline and the runs "
                        "that change one cache parameter from it (default grid)")
    s.add_argument("--hash-buckets", type=positive_int, default=None,
                   help="hash-grid buckets (default: a power of two >= 2 x stored photons)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    _loader_flags(s)
    add_cluster_arguments(s, task_spp=False)


def run(args, argv: list | None = None) -> int:
    """Dispatch a measurement subcommand. ``argv``: the command line (recorded in a sweep's
    results.json; default sys.argv)."""
    args._argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return {"reference": cmd_reference, "compare": cmd_compare,
                "sweep": cmd_sweep}[args.command](args)
    except OSError as e:  # an input image or folder these commands were given
        raise UserError(str(e)) from None


@contextmanager
def _cluster(args):
    """The Dask client of ``--scheduler`` (None without it: Dask is then not imported)."""
    if not getattr(args, "scheduler", None):
        yield None
        return
    from ..cluster.connect import check_address, connect
    check_address(args.scheduler)
    with connect(args.scheduler) as client:
        yield client


def cmd_reference(args) -> int:
    from ..core.device import get_device
    from ..measure.reference import ensure_reference, reference_from_image
    from ..scene.files import load_scene_with
    out = check_output(args.output, "-o", (".exr",),
                       " (the reference; its PNG preview is written beside it)")
    check_output(out.with_suffix(".png"), "-o")
    if args.image:
        res = args.resolution
        if res is None and args.scene is not None:
            res = load_scene_with(args.scene, _loader_options(args)).resolution
        r = reference_from_image(args.image, args.output, res)
        print(f"clcache: {r.message}", file=sys.stderr)
        return 0
    args.signals.raising()  # what finished is kept (sweep), a cluster shuts down
    try:
        with _cluster(args) as client:
            r = ensure_reference(args.scene, args.output, spp=args.spp,
                                 max_depth=args.max_depth, resolution=args.resolution,
                                 seed=args.seed,
                                 device=None if client else get_device(args.device),
                                 force=args.force, loader_options=_loader_options(args),
                                 progress=not args.quiet, client=client,
                                 worker_device=args.device)
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM (cli/signals.py)
        args.signals.note(e)
        print("clcache: interrupted: no reference written", file=sys.stderr)
        return args.signals.exit_status
    print(f"clcache: {r.message}", file=sys.stderr)
    return 0


def cmd_compare(args) -> int:
    from ..measure.metrics import REL_MSE_EPS, compare_files
    from ..measure.sweep import write_flip_map
    for p in (args.image, args.ref):
        if not Path(p).exists():
            raise UserError(f"{p}: no such image")
    fm = Path(args.flip_map) if args.flip_map else \
        Path(args.image).with_name(Path(args.image).stem + ".flip.png")
    check_output(fm, "--flip-map", (".png",))
    if args.json:
        check_output(args.json, "--json", (".json",))
    m, fmap = compare_files(args.image, args.ref)
    write_flip_map(fm, fmap)
    print(f"MSE      {m['mse']:.6g}")
    print(f"relMSE   {m['rel_mse']:.6g}   (mean((a-b)^2 / (b^2 + {REL_MSE_EPS:g})))")
    print(f"FLIP     {m['flip']:.6g}   ({m['flip_mode']}-FLIP)")
    print(f"FLIP map {fm}")
    if args.json:
        Path(args.json).write_text(json.dumps({**m, "image": args.image, "reference": args.ref,
                                               "flip_map": str(fm),
                                               "rel_mse_eps": REL_MSE_EPS}, indent=2) + "\n")
    return 0


def cmd_sweep(args) -> int:
    from ..core.device import get_device
    from ..measure.sweep import SweepConfig, format_table, run_sweep
    if not Path(args.reference).exists():
        raise UserError(f"--reference {args.reference}: no such image (make one with "
                         f"`clcache reference`)")
    check_folder(args.out, "--out")
    cfg = SweepConfig(cutoffs=args.cutoff, photons=args.photons, voxels=args.voxel,
                      photon_depths=args.photon_depth, gathers=args.cache_gather,
                      modes=args.cache_mode, spps=args.spp, max_depth=args.max_depth,
                      resolution=args.resolution, seed=args.seed,
                      time_budget=args.time_budget, time_cutoffs=args.time_cutoffs,
                      grid=not args.curves_only,
                      equal_time=args.equal_time, design=args.design,
                      buckets=args.hash_buckets)
    argv = ["clcache", *args._argv]
    args.signals.raising()  # what finished is kept (sweep), a cluster shuts down
    try:
        with _cluster(args) as client:
            records = run_sweep(args.scene, args.reference, args.out, cfg,
                                device=None if client else get_device(args.device),
                                loader_options=_loader_options(args), progress=not args.quiet,
                                argv=argv, client=client, worker_device=args.device)
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM (cli/signals.py)
        args.signals.note(e)
        print(f"clcache: interrupted: finished runs are in {args.out}/results.csv; run the "
              f"same command again to resume", file=sys.stderr)
        return args.signals.exit_status
    print(format_table(records))
    print(f"clcache: wrote {args.out}/results.csv, results.json, convergence.csv, images/ and "
          f"plots (error_vs_depth, error_vs_time, parameters, images, pareto .png)",
          file=sys.stderr)
    return 0
