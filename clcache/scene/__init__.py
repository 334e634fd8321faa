"""Scenes: the model, the embedded default, and the loaders that fill the model."""
from __future__ import annotations

from pathlib import Path

from .builtin import cornell_box
from .model import Camera, Emitter, Material, Scene, Texture, look_at

BUILTIN = {"cornell": cornell_box}


class SceneError(ValueError):
    """A scene cannot be loaded; the message names the file (and line, where known)."""


def load_scene(spec: str | None = None) -> Scene:
    """``None`` or a builtin name gives the embedded scene; a path is loaded by its format."""
    if spec is None or spec in BUILTIN:
        return BUILTIN[spec or "cornell"]()
    path = Path(spec)
    if not path.exists():
        raise SceneError(f"{spec}: no such scene file (builtin scenes: {', '.join(BUILTIN)})")
    raise SceneError(f"{spec}: unsupported scene format {path.suffix!r}")


__all__ = ["Camera", "Emitter", "Material", "Scene", "SceneError", "Texture", "look_at",
           "load_scene"]
