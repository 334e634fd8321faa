"""Scenes: the model, the embedded default, and the loaders that fill the model."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .builtin import cornell_box
from .errors import SceneError
from .model import Camera, Emitter, Material, Scene, Texture, look_at

BUILTIN = {"cornell": cornell_box}


def load_scene(spec: str | None = None, skip_missing: bool = False,
               substitute_unsupported: bool = False) -> Scene:
    """``None`` or a builtin name gives the embedded scene; a path is loaded by its format:
    ``.pbrt`` (pbrt-v3/v4) or ``.xml`` (Mitsuba 3).

    ``skip_missing``: skip shapes whose mesh file is missing (and use a constant for missing
    image textures), listing them in one warning, instead of raising SceneError.
    ``substitute_unsupported``: render geometry whose material is of an unsupported type as
    diffuse 0.5 (with a warning) instead of raising SceneError."""
    if spec is None or spec in BUILTIN:
        return BUILTIN[spec or "cornell"]()
    path = Path(spec)
    if not os.path.exists(path):
        raise SceneError(f"{spec}: no such scene file (builtin scenes: {', '.join(BUILTIN)})")
    suffix = path.suffix.lower()
    if suffix in (".pbrt", ".xml"):
        if suffix == ".pbrt":
            from .pbrt import load_pbrt as load
        else:
            from .mitsuba import load_mitsuba as load
        # a file's overflowing values become Inf or NaN, which the loaders' checks of every
        # vertex, transform and colour refuse by name: numpy's own warnings would only repeat
        # them without a place
        with np.errstate(all="ignore"):
            return load(path, skip_missing=skip_missing,
                        substitute_unsupported=substitute_unsupported)
    raise SceneError(f"{spec}: unsupported scene format {path.suffix!r} (.pbrt or .xml)")


__all__ = ["Camera", "Emitter", "Material", "Scene", "SceneError", "Texture", "look_at",
           "load_scene"]
