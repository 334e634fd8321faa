"""Noise of clcache against Mitsuba 3 on the same Mitsuba files, over seeds, at equal spp,
equal time and equal quality (issue 22's protocol).

    python scripts/bench_mitsuba.py [--seeds 12] [--spp 64] [--size 128] [--max-depth 15]
        [--scenes veach-bidir/scene.xml,veach-ajar/scene.xml] [--roulette default,5:0.95]
        [--caustic-photons 10000] [--cache] [--cutoffs 1,2] [--cache-photons 1/80,1/10]
        [--sampled-filter]
        [--own-reference 4096]

Per scene and renderer (clcache's path tracer; Mitsuba 3 ``llvm_ad_rgb`` ``path``; the file's
filter for both), ``--seeds`` renders of ``--spp``; each one's relMSE against the scene's
TungstenRender.exr (or, with ``--own-reference SPP``, against the renderer's own SPP-sample
path tracing), both box-filtered to 1/4 of the render's size (32 x 32 at 128), also without
the pixels that see an emitter. The table: median, mean and worst seed, the median seconds a
render (Mitsuba's JIT compile excluded: a warm-up render first), relMSE x s (equal time: lower
is better), and the time clcache needs for Mitsuba's median relMSE (relMSE falling as 1 / spp).
More clcache rows: ``--roulette`` other roulette rules; ``--caustic-photons N`` a "+c" row
below each, with a progressive caustic cache of N photon paths a pass (photon time included);
``--cache`` "cache" rows, with the cache ``clcache render`` uses by default (progressive,
cut-off 1, or "cache cC" at each of ``--cutoffs``), "+c" with the caustic cache as well, and
with ``--cache-photons F,..`` rows of it with F photon paths a pass per camera sample; ``--sampled-filter`` a "sampled" row,
the filter drawn per camera sample as pbrt-v4 does instead of splatted as Mitsuba does. Depth: ``--max-depth`` counts
scattering events as pbrt does; Mitsuba gets max_depth one more. The veach-ajar file names
.obj meshes stored as .ply (scenes/SOURCES.md): Mitsuba reads a copy that names the .ply.
Mitsuba is installed with ``pip install mitsuba`` and Debian's ``libllvm19``; without it the
script says so and measures clcache alone.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _mitsuba_ref import INSTALL_HINT, LLVM_ENV, find_libllvm  # noqa: E402
from bench_noise import emitter_pixels, parse_variants  # noqa: E402
from clcache.cache.settings import CacheSettings, pass_photons, pass_spp  # noqa: E402
from clcache.core.checks import MAX_DEPTH  # noqa: E402
from clcache.core.images import read_image  # noqa: E402
from clcache.render.film import Film  # noqa: E402
from clcache.measure.metrics import match_resolution  # noqa: E402
from clcache.pipeline import Pipeline  # noqa: E402
from clcache.render.settings import RenderSettings, Roulette  # noqa: E402
from clcache.scene import load_scene  # noqa: E402


def rel_mse(img, ref, mask=None) -> float:
    e = (img - ref) ** 2 / (ref ** 2 + 1e-2)
    return float(e.mean() if mask is None else e[mask].mean())


def load_mitsuba():
    if not os.environ.get(LLVM_ENV):
        lib = find_libllvm()
        if lib:
            os.environ[LLVM_ENV] = lib
    try:
        import mitsuba as mi
        mi.set_variant("llvm_ad_rgb")
        return mi
    except Exception as e:  # noqa: BLE001 - any import or variant failure: measure without
        print(f"Mitsuba 3 unavailable ({e}); install: {INSTALL_HINT}")
        return None


OWN_SEED = 1 << 20  # the own references' seeds: apart from the rows' 1, 2, ...


def mitsuba_file(path: Path, tmp: Path) -> Path:
    """``path``, or where its meshes are stored as .ply in place of the .obj it names (the
    shared veach-ajar: scenes/SOURCES.md), a copy that names the .ply, beside links to the
    scene's folders so its relative paths resolve, as clcache's loader maps them."""
    text = path.read_text()
    objs = set(re.findall(r'value="([^"]+)\.obj"', text))
    if not objs or all((path.parent / f"{o}.obj").exists() for o in objs) or \
            not all((path.parent / f"{o}.ply").exists() for o in objs):
        return path
    for entry in path.parent.iterdir():
        link = tmp / entry.name
        if not link.exists():
            link.symlink_to(entry.resolve())
    out = tmp / f"{path.stem}.ply-meshes.xml"
    text = re.sub(r'<shape type="obj"', '<shape type="ply"', text)
    out.write_text(re.sub(r'value="([^"]+)\.obj"', r'value="\1.ply"', text))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--max-depth", type=int, default=15,
                    help="scattering events (pbrt's count; Mitsuba's max_depth is one more)")
    ap.add_argument("--scenes", default="veach-bidir/scene.xml,veach-ajar/scene.xml")
    ap.add_argument("--caustic-photons", type=int, default=0,
                    help="also clcache with a progressive caustic cache of this many photon "
                         "paths a pass of --pass-spp samples (no main cache), and with it "
                         "beside each --cache row's main cache")
    ap.add_argument("--pass-spp", type=int, default=16)
    ap.add_argument("--cache", action="store_true",
                    help="also clcache with its default cache (as `clcache render` without "
                         "cache flags: progressive, cut-off 1), with the caustic cache too "
                         "where --caustic-photons is given")
    ap.add_argument("--cutoffs", default="1", metavar="C,C",
                    help="with --cache, its rows at these cut-offs (default 1, the CLI's)")
    ap.add_argument("--cache-photons", default="", metavar="F,F",
                    help="with --cache, also rows of the default cache with F photon paths a "
                         "pass per camera sample (e.g. 1/80,1/10)")
    ap.add_argument("--roulette", default="default",
                    help="clcache's roulette, one row each: START:SURVIVAL[:THRESHOLD] or "
                         "default, comma-separated (Mitsuba's rule is 5:0.95)")
    ap.add_argument("--sampled-filter", action="store_true",
                    help="also clcache's path tracer with the filter sampled per camera "
                         "sample (pbrt-v4's way) instead of splatted (Mitsuba's)")
    ap.add_argument("--own-reference", type=int, default=0, metavar="SPP",
                    help="measure each renderer against its own render of SPP samples (path "
                         "tracer, seeds of their own) instead of TungstenRender.exr: where a "
                         "port renders another image (Mitsuba's veach-ajar on the .ply meshes) "
                         "that difference then counts for neither")
    args = ap.parse_args()
    variants = parse_variants(args.roulette)
    warnings.filterwarnings("ignore", message="reference is")  # (the box-downsampling note)
    mi = load_mitsuba()
    print(f"# {args.seeds} seeds x {args.spp} spp, longer side {args.size}, depth "
          f"{args.max_depth} (scattering events, pbrt convention; Mitsuba max_depth "
          f"{args.max_depth + 1}); relMSE at 1/4 size against "
          + (f"each renderer's own {args.own_reference}-spp path tracing"
             if args.own_reference else "TungstenRender.exr"))
    print(f"{'scene':22s} {'renderer':16s} {'median':>8s} {'mean':>8s} {'worst':>8s} "
          f"{'no em.':>8s} {'s':>6s} {'relMSE x s':>10s} {'s to Mitsuba':>12s}")
    for name in args.scenes.split(","):
        path = ROOT / "scenes" / name
        scene = load_scene(str(path), skip_missing=True)  # (the bedroom's missing carpet)
        w0, h0 = scene.resolution
        w = args.size if w0 >= h0 else max(4, round(args.size * w0 / h0))
        h = args.size if h0 >= w0 else max(4, round(args.size * h0 / w0))
        w, h = w // 4 * 4, h // 4 * 4
        ref, _ = read_image(path.parent / "TungstenRender.exr")
        small = (w // 4, h // 4)
        refd = match_resolution(ref[..., :3], small)
        pipe = Pipeline(scene)
        em = emitter_pixels(pipe, w, h).reshape(h // 4, 4, w // 4, 4).any(axis=(1, 3))
        rows = {}
        tungsten = refd
        if args.own_reference:
            refd = match_resolution(pipe.render(RenderSettings(
                args.own_reference, args.max_depth, (w, h), OWN_SEED)).image(), small)
            print(f"{name}: clcache's {args.own_reference}-spp reference against Tungsten's: "
                  f"mean x {refd.mean() / tungsten.mean():.4f}, relMSE "
                  f"{rel_mse(refd, tungsten):.4f}")
        caches = {"": None}
        if args.caustic_photons:
            caches[" +c"] = CacheSettings(cutoff=MAX_DEPTH, photons=0, photon_depth=1,
                                          gather="neighbours", mode="full",
                                          schedule="progressive", pass_spp=args.pass_spp,
                                          caustic_photons=args.caustic_photons)
        for c in (int(x) for x in args.cutoffs.split(",")) if args.cache else ():
            # what ``clcache render`` uses without cache flags (but --cutoff)
            cs = CacheSettings.chosen({"cutoff": c}, args.max_depth, w * h)
            tag = " cache" if c == 1 else f" cache c{c}"
            caches[tag] = cs
            if args.caustic_photons:
                caches[tag + "+c"] = replace(cs, caustic_photons=args.caustic_photons)
            for f in args.cache_photons.split(",") if args.cache_photons else ():
                caches[f"{tag} p{f}"] = replace(cs, photons=pass_photons(
                    w * h, pass_spp(cs, w * h), float(Fraction(f))))
        runs = [(v, pipe if v is None else Pipeline(scene, roulette=Roulette(*v)))
                for v in variants]
        if args.sampled_filter:
            runs.append(("sampled", Pipeline(replace(scene, pixel_filter=replace(
                scene.pixel_filter, splat=False)))))
        for v, rp in runs:
            label = "clcache" if v is None else v if isinstance(v, str) else \
                "rr " + ":".join(f"{x:g}" for x in v)
            rp.render(RenderSettings(1, args.max_depth, (w, h), 0))  # compiles
            for suffix, cs in caches.items():
                res = []
                for s in range(1, args.seeds + 1):
                    st = RenderSettings(args.spp, args.max_depth, (w, h), s)
                    t0 = time.perf_counter()
                    if cs is None:
                        img = rp.render(st).image()
                    else:
                        film = Film(w, h)
                        rp.render_passes(st, cs, film)
                        img = film.image()
                    dt = time.perf_counter() - t0
                    d = match_resolution(img, small)
                    res.append((rel_mse(d, refd), rel_mse(d, refd, ~em), dt))
                rows[label + suffix] = np.array(res)
        if mi is not None:
            kw = dict(resx=w, resy=h, spp=args.spp, max_depth=args.max_depth + 1,
                      integrator="path")
            try:
                with tempfile.TemporaryDirectory() as tmp:  # (read whole at load)
                    sc = mi.load_file(str(mitsuba_file(path, Path(tmp))), **kw)
            except Exception as e:  # noqa: BLE001 - (a pbrt file, a broken one: Mitsuba's)
                print(f"{name}: Mitsuba 3 cannot load it: {str(e).splitlines()[-1][:160]}")
                sc = None
            res = []
            if sc is not None:
                mi.render(sc, spp=args.spp, seed=0)  # JIT compile
                if args.own_reference:  # in renders of 256 spp: one would not fit memory
                    k = max(1, args.own_reference // 256)
                    own = sum(np.array(mi.render(sc, spp=args.own_reference // k,
                                                 seed=OWN_SEED + i))[..., :3]
                              for i in range(k)) / k
                    clc, refd = refd, match_resolution(own, small)
                    print(f"{name}: Mitsuba's {args.own_reference}-spp reference against "
                          f"Tungsten's: mean x {refd.mean() / tungsten.mean():.4f}, relMSE "
                          f"{rel_mse(refd, tungsten):.4f}; against clcache's: mean x "
                          f"{refd.mean() / clc.mean():.4f}, relMSE {rel_mse(refd, clc):.4f}")
            for s in range(1, args.seeds + 1 if sc is not None else 1):
                t0 = time.perf_counter()
                img = np.array(mi.render(sc, spp=args.spp, seed=s))[..., :3]
                dt = time.perf_counter() - t0
                d = match_resolution(img, small)
                res.append((rel_mse(d, refd), rel_mse(d, refd, ~em), dt))
            if res:
                rows["mitsuba"] = np.array(res)
        mits = np.median(rows["mitsuba"][:, 0]) if "mitsuba" in rows else math.nan
        for r, a in rows.items():
            med, t = float(np.median(a[:, 0])), float(np.median(a[:, 2]))
            reach = "" if r == "mitsuba" or math.isnan(mits) else f"{t * med / mits:12.2f}"
            print(f"{name:22s} {r:16s} {med:8.4f} {a[:, 0].mean():8.4f} {a[:, 0].max():8.4f} "
                  f"{np.median(a[:, 1]):8.4f} {t:6.2f} {med * t:10.4f} {reach:>12s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
