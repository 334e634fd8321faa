"""Bounded reads of the files a scene names: only regular files (never a device such as
/dev/zero, a pipe or a folder), each within a size limit, checked before reading."""
from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import SceneError

#: Largest scene file (or include) read as text: the tokenizer holds every token, so a larger
#: one would take many times its size in memory; meshes and images may be larger.
SCENE_TEXT_LIMIT = 256 << 20
ASSET_LIMIT = 4 << 30


def check_file(path, what: str, limit: int = ASSET_LIMIT, where: str = "") -> Path:
    """``path`` is a regular file of at most ``limit`` bytes (not a device such as /dev/zero,
    a folder or a pipe), else a SceneError naming it, ``what`` it is and ``where`` it was
    named (``file:line``)."""
    head = f"{where}: " if where else ""
    try:
        st = os.stat(path)
    except OSError as e:
        raise SceneError(f"{head}{what} {path}: cannot read ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise SceneError(f"{head}{what} {path}: {kind}")
    if st.st_size > limit:
        raise SceneError(f"{head}{what} {path}: {st.st_size} bytes, beyond the {limit >> 20} "
                         f"MiB this reads")
    return Path(path)


def read_scene_file(path, display: str, where: str = "") -> bytes:
    """The bytes of a scene file or include, bounded by :func:`check_file`."""
    check_file(path, "scene file", SCENE_TEXT_LIMIT, where)
    try:
        with open(path, "rb") as f:
            return f.read(SCENE_TEXT_LIMIT + 1)[:SCENE_TEXT_LIMIT]
    except OSError as e:
        head = f"{where}: scene file " if where else ""
        raise SceneError(f"{head}{display}: cannot read ({e.strerror or e})") from None
