"""Reference images: high-spp, deep path-traced renders (no cache), reused while nothing that
determines them has changed; or a given image (e.g. a scene's ``TungstenRender.exr``) used as
the reference, box-resampled to the wanted resolution. Used by ``clcache reference`` and by
sweeps.

The reuse key is the SHA-256 of these components (all stored, so a mismatch says what changed):

- ``scene``: for a scene file, the SHA-256 of the contents of the scene file and of every file
  it references, recursively (any quoted string in the file that names an existing file
  relative to the scene file's folder or the top scene's folder, e.g. pbrt ``"models/x.ply"``,
  Mitsuba ``value="textures/y.jpg"``, pbrt ``Include``, Mitsuba ``<include>``). A referenced
  file that is absent is recorded as missing, together with the contents of same-stem files
  beside it (a loader may substitute ``x.jpg`` for a missing ``x.tga``), so the file appearing
  later changes the key. For a builtin scene: its name (its code is in ``code``). The loader
  options (``skip_missing``, ``substitute_unsupported``) are part of it.
- ``settings``: spp, max depth (scattering events, pbrt convention: 1 = direct light only;
  Mitsuba's max_depth is one more), resolution, seed.
- ``code``: SHA-256 of the kernel sources (``cl/``) and of the renderer's Python modules
  (``clcache/**.py`` except the measurement and command-line modules), so a renderer change
  re-renders instead of silently comparing against an old estimate.

The key is stored in the reference EXR's ``clcache:settings`` metadata (``reference_key``,
``reference_components``) and in a small index, ``$CLCACHE_CACHE_DIR/references.json``
(default ``~/.cache/clcache/``), mapping key -> EXR path, so a reference rendered to one path
is copied, not re-rendered, when another path asks for the same key.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..scene.files import digest, load_scene_with, rel_path, scene_fingerprint, sha256_file

DEFAULT_SPP = 1024
DEFAULT_MAX_DEPTH = 64
CACHE_DIR_ENV = "CLCACHE_CACHE_DIR"
# Packages and modules that measure or drive renders; their code does not change an image.
NOT_RENDER_CODE = {"measure", "cli", "core/progress.py", "core/images.py"}


def code_fingerprint() -> str:
    """SHA-256 over the kernel sources and the renderer's Python modules."""
    from ..core.device import cl_dir
    h = hashlib.sha256()
    pkg = Path(__file__).resolve().parent.parent
    cl = cl_dir()
    files = sorted(p for p in cl.rglob("*") if p.suffix in (".cl", ".h") and p.is_file())
    files += sorted(p for p in pkg.rglob("*.py")
                    if not {p.relative_to(pkg).parts[0], rel_path(p, pkg)} & NOT_RENDER_CODE)
    for p in files:
        base = cl if p.is_relative_to(cl) else pkg
        h.update(rel_path(p, base).encode() + b"\0")
        h.update(p.read_bytes() + b"\0")
    return h.hexdigest()[:32]


def diff_components(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Human-readable differences between two key component trees."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += diff_components(a, b, f"{prefix}{k}.")
        elif a != b:
            sa, sb = (json.dumps(x, default=str) for x in (a, b))
            if len(sa) > 40 or len(sb) > 40:
                out.append(f"{prefix}{k} changed")
            else:
                out.append(f"{prefix}{k}: {sa} -> {sb}")
    return out


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_DIR_ENV) or Path.home() / ".cache" / "clcache")


def _index_path() -> Path:
    return cache_dir() / "references.json"


def _read_index() -> dict:
    try:
        return json.loads(_index_path().read_text())
    except (OSError, ValueError):
        return {}


def _write_index(index: dict) -> None:
    p = _index_path()
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, p)


def read_metadata(path) -> dict:
    """The ``clcache:settings`` metadata of an image file, without reading its pixels
    ({} when the file is unreadable or has none)."""
    import OpenImageIO as oiio
    from ..core.images import META_KEY
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        return {}
    try:
        meta = inp.spec().getattribute(META_KEY)
    finally:
        inp.close()
    try:
        return json.loads(meta) if meta else {}
    except ValueError:
        return {}


def _stored_key(path: Path) -> tuple[str | None, dict]:
    meta = read_metadata(path)
    return meta.get("reference_key"), meta.get("reference_components") or {}


@dataclass
class ReferenceResult:
    path: Path
    key: str
    reused: bool
    message: str


#: A reference draws its samples with seed ^ REFERENCE_STREAM: with the seed the measured
#: runs use (0 by default for both) its first samples were theirs, camera rays and first
#: bounces alike, so a run's error against it was correlated with it: MSE biased low, and
#: near zero where a run's spp met the reference's. (< 2^62: any valid seed stays valid.)
REFERENCE_STREAM = 0x2F3A_95C7_1E6B_D04D


def reference_components(spec, spp: int, max_depth: int, resolution, seed: int,
                         loader_options: dict | None = None) -> dict:
    return {"kind": "path-traced reference (no cache)",
            "scene": scene_fingerprint(spec, loader_options),
            "settings": {"spp": int(spp), "max_depth": int(max_depth),
                         "resolution": [int(resolution[0]), int(resolution[1])],
                         "seed": int(seed), "sample_seed": int(seed) ^ REFERENCE_STREAM},
            "code": code_fingerprint()}


def ensure_reference(spec, out, spp: int | None = None, max_depth: int | None = None,
                     resolution=None, seed: int = 0, device=None, force: bool = False,
                     loader_options: dict | None = None, progress: bool = True,
                     log=None, client=None, worker_device: str | None = None
                     ) -> ReferenceResult:
    """Write (or reuse) the path-traced reference of ``spec`` at ``out`` (EXR + PNG preview).

    Reused when ``out`` holds the same key, or the index names another file with it (copied);
    otherwise rendered, saying which key components changed. ``spp``/``max_depth`` default
    to DEFAULT_SPP / DEFAULT_MAX_DEPTH, ``resolution`` to the scene's (which needs the
    scene loaded: then it is loaded once, before the key is computed). ``client``: render
    on that Dask cluster (clcache/cluster), its workers on ``worker_device``."""
    from ..core.device import get_device
    from ..core.images import write_exr, write_png
    from ..pipeline import Pipeline
    from ..render.film import Film
    from ..render.settings import RenderSettings
    from ..core.progress import Progress
    log = log or (lambda m: print(f"clcache: {m}", file=sys.stderr))
    out = Path(out)
    scene = None
    if resolution is None:
        scene = load_scene_with(spec, loader_options)
        resolution = scene.resolution
    spp = spp or DEFAULT_SPP
    max_depth = DEFAULT_MAX_DEPTH if max_depth is None else max_depth
    RenderSettings(spp, max_depth, tuple(resolution), seed).validate()
    comps = reference_components(spec, spp, max_depth, resolution, seed, loader_options)
    key = digest(comps)
    why = "no reference at this path yet"
    if out.exists():
        old_key, old_comps = _stored_key(out)
        if old_key == key and not force:
            return ReferenceResult(out, key, True, f"reusing {out} (key {key[:12]}: scene "
                                                   f"files and settings unchanged)")
        if force:
            why = "--force"
        elif old_key is None:
            why = f"{out} has no reference key"
        else:
            why = "; ".join(diff_components(old_comps, comps)) or "key changed"
    index = _read_index()
    src = index.get(key, {}).get("path") if not force else None
    if src and Path(src).exists() and Path(src).resolve() != out.resolve() and \
            _stored_key(Path(src))[0] == key:
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, out)
        png = Path(src).with_suffix(".png")
        if png.exists():
            shutil.copyfile(png, out.with_suffix(".png"))
        return ReferenceResult(out, key, True, f"reusing {src} (same key {key[:12]}), "
                                               f"copied to {out}")
    log(f"rendering reference {out}: {why}")
    if scene is None:
        scene = load_scene_with(spec, loader_options)
    for w in scene.warnings:
        log(f"warning: {w}")
    settings = RenderSettings(spp, max_depth, tuple(resolution), seed ^ REFERENCE_STREAM)
    w, h = resolution
    if client is None:
        renderer = Pipeline(scene, device or get_device())
        t_compile, where = renderer.compile_kernels(settings), renderer.device.name
    bar = Progress("reference", w * h * spp, enabled=progress)
    t0 = time.perf_counter()
    # two halves of the samples (the same samples as one render): how far they differ
    # estimates the reference's own noise, which measurements against it can subtract
    halves, films = ((0, spp // 2), (spp // 2, spp - spp // 2)), []
    try:
        for s0, n in (h_ for h_ in halves if h_[1]):
            part = replace(settings, spp=n)
            done = sum(f.samples for f in films)
            tick = (lambda d, t, _d=done: bar(_d + d, w * h * spp))
            if client is None:
                films.append(renderer.render(part, progress=tick, sample_offset=s0))
            else:
                from ..cluster.render import render_on_cluster
                from ..cluster.tasks import SceneJob
                films.append(Film(w, h))
                info = render_on_cluster(client, SceneJob.make(spec, loader_options,
                                                               worker_device),
                                         part, films[-1], None, tick, sample_offset=s0)
                t_compile = 0.0
                where = f"{info['device']} on {info['workers']} Dask worker(s)"
    finally:
        bar.close()
    t_render = time.perf_counter() - t0
    film = Film(w, h)
    for f in films:
        film.add_film(f)
    img = film.image()
    noise = None
    if len(films) == 2:
        na, nb = halves[0][1], halves[1][1]
        noise = float(np.mean((films[0].image() - films[1].image()) ** 2)) * na * nb / spp ** 2
    meta = {"reference_key": key, "reference_components": comps,
            "scene": scene.source or scene.name, "resolution": [w, h], "spp": spp,
            "max_depth": max_depth,
            "depth_convention": "scattering events (pbrt); Mitsuba max_depth = this + 1",
            "seed": seed, "sample_seed": seed ^ REFERENCE_STREAM,
            "device": where, "noise_mse": noise,
            "time_s": {"compile": t_compile, "render": t_render}}
    write_exr(out, img, meta)
    write_png(out.with_suffix(".png"), img)
    index = {k: v for k, v in _read_index().items() if v.get("path") != str(out.resolve())}
    index[key] = {"path": str(out.resolve()), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                  "scene": str(spec or "builtin:cornell")}
    _write_index(index)
    return ReferenceResult(out, key, False, f"rendered {out} in {t_render:.1f} s "
                                            f"(key {key[:12]})")


def reference_from_image(image, out, resolution=None) -> ReferenceResult:
    """Use a given image as the reference: written to ``out`` as EXR (+ PNG preview),
    box-resampled to ``resolution`` (W, H) with a warning when that differs. An LDR input
    (PNG, JPG) is sRGB-decoded to linear, with a warning (clipped highlights stay clipped)."""
    from ..core.images import read_image, write_exr, write_png
    from .metrics import is_ldr_path, match_resolution, rgb, srgb_decode
    image, out = Path(image), Path(out)
    px, _ = read_image(image)
    px = rgb(px)
    if is_ldr_path(image):
        warnings.warn(f"{image} is a low-dynamic-range image: decoded from sRGB; its clipped "
                      f"highlights make MSE against it meaningless above 1", stacklevel=2)
        px = srgb_decode(px)
    h0, w0 = px.shape[:2]
    if resolution is not None:
        px = match_resolution(px, tuple(resolution), f"reference image {image}")
    key = digest({"image": sha256_file(image), "resolution": [px.shape[1], px.shape[0]]})
    if out.exists() and _stored_key(out)[0] == key:
        return ReferenceResult(out, key, True, f"reusing {out} (made from the same {image} "
                                               f"at {px.shape[1]}x{px.shape[0]})")
    meta = {"reference_key": key,
            "reference_components": {"kind": "given image", "image": str(image.resolve()),
                                     "source_resolution": [w0, h0],
                                     "resolution": [px.shape[1], px.shape[0]]}}
    write_exr(out, px.astype(np.float32), meta)
    write_png(out.with_suffix(".png"), px)
    return ReferenceResult(out, key, False, f"wrote {out} from {image} "
                                            f"({px.shape[1]}x{px.shape[0]})")
