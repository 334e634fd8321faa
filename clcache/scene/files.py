"""The files a scene file references, recursively, and a fingerprint of their contents (what
a reference image, a sweep and a cluster worker's cached pipeline are keyed by); loading a
scene with whichever loader options its loader takes. Used by clcache/measure and
clcache/cluster.
"""
from __future__ import annotations

import hashlib
import inspect
import json
import re
import warnings
import os
from pathlib import Path

ASSET_SUFFIXES = {".ply", ".obj", ".serialized", ".pbrt", ".xml", ".png", ".jpg", ".jpeg",
                  ".tga", ".exr", ".hdr", ".pfm", ".bmp", ".tif", ".tiff", ".spd", ".gz",
                  ".bsdf", ".vol"}
SCENE_SUFFIXES = {".pbrt", ".xml"}
_QUOTED = re.compile(r'"([^"\n\r]{1,1024})"')
_PBRT_FILM = re.compile(r'^\s*Film\b[^\n]*(?:\n\s*"[^\n]*)*', re.M)


def sha256_file(path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def referenced_files(scene_path) -> tuple[list[Path], list[Path]]:
    """(existing files, missing asset paths) that the scene file references, recursively,
    the scene file first."""
    root = Path(scene_path).resolve()
    top = root.parent
    found, missing, todo, seen = [], [], [root], {root}
    while todo:
        f = todo.pop(0)
        found.append(f)
        if f.suffix.lower() not in SCENE_SUFFIXES:
            continue
        try:
            text = f.read_text(errors="replace")
        except OSError:
            continue
        if f.suffix.lower() == ".pbrt":
            text = _PBRT_FILM.sub("", text)  # the film's output filename is no input
        for s in _QUOTED.findall(text):
            s = s.strip()
            if not s or not Path(s).suffix or s.startswith("$"):
                continue
            cands = [f.parent / s, top / s]
            hit = next((c.resolve() for c in cands if os.path.isfile(c)), None)
            if hit is not None:
                if hit not in seen:
                    seen.add(hit)
                    todo.append(hit)
            elif Path(s).suffix.lower() in ASSET_SUFFIXES:
                m = (f.parent / s).resolve()
                if m not in seen:
                    seen.add(m)
                    missing.append(m)
    return found, missing


def rel_path(p: Path, top: Path) -> str:
    try:
        return p.relative_to(top).as_posix()
    except ValueError:
        return p.as_posix()


def scene_fingerprint(spec: str | None, loader_options: dict | None = None) -> dict:
    """What identifies a scene's content (see the module docstring)."""
    opts = {k: v for k, v in sorted((loader_options or {}).items()) if v}
    from ..scene import BUILTIN
    if spec is None or spec in BUILTIN:
        return {"builtin": spec or "cornell", "loader": opts}
    path = Path(spec)
    if not os.path.isfile(path):
        return {"file": str(spec), "missing": True, "loader": opts}
    top = path.resolve().parent
    found, missing = referenced_files(path)
    files = {rel_path(f, top): sha256_file(f) for f in found}
    for m in missing:
        sub = {}
        if m.parent.is_dir():
            for sib in sorted(m.parent.glob(m.stem + ".*")):
                if os.path.isfile(sib) and sib != m:
                    sub[sib.name] = sha256_file(sib)
        files[rel_path(m, top)] = {"missing": True, "same_stem": sub}
    return {"file": path.name, "files": files, "loader": opts}


def digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:32]


def load_scene_with(spec, loader_options: dict | None = None):
    """``load_scene(spec, **options)``, passing only the options this loader accepts."""
    from . import load_scene
    opts = {k: v for k, v in (loader_options or {}).items() if v}
    params = inspect.signature(load_scene).parameters
    unsupported = [k for k in opts if k not in params]
    if unsupported:
        warnings.warn(f"load_scene does not take {', '.join(unsupported)}: ignored",
                      stacklevel=2)
    return load_scene(spec, **{k: v for k, v in opts.items() if k in params})
