"""Checks of the paths a command will write, run before the scene loads: a run that renders
for minutes must not then fail to write its result."""
from __future__ import annotations

import os
from pathlib import Path

from ..core.errors import UserError


def _writable_folder(folder: Path, flag: str, shown: str) -> None:
    """``folder`` exists and is writable, or can be made: its nearest existing ancestor is a
    writable folder."""
    p = folder
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    if not p.is_dir():
        raise UserError(f"{flag} {shown}: {p} is a file, not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        what = "folder" if p == folder else f"folder {folder} cannot be made: {p}"
        raise UserError(f"{flag} {shown}: the {what} is not writable")


def check_output(path, flag: str, suffixes: tuple[str, ...] = (),
                 hint: str = "") -> Path:
    """The file ``path`` that ``flag`` names can be written: not a folder, a known suffix
    (where ``suffixes`` are given), in a folder that exists or can be made, writable."""
    p = Path(path)
    if str(path).endswith(("/", os.sep)) or p.is_dir():
        raise UserError(f"{flag} {path}: names a folder; give a file name")
    if suffixes and p.suffix.lower() not in suffixes:
        raise UserError(f"{flag} {path}: expected a file name ending in "
                        f"{' or '.join(suffixes)}{hint}")
    if p.exists() and not os.access(p, os.W_OK):
        raise UserError(f"{flag} {path}: the file exists and is not writable")
    _writable_folder(p.parent if str(p.parent) else Path("."), flag, str(path))
    return p


def check_folder(path, flag: str) -> Path:
    """The folder ``path`` that ``flag`` names exists and is writable, or can be made."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{flag} {path}: is a file, not a folder")
    _writable_folder(p, flag, str(path))
    return p


def check_distinct(paths: dict[str, Path]) -> None:
    """No two outputs of one run are the same file."""
    seen: dict[Path, str] = {}
    for flag, p in paths.items():
        key = p.resolve()
        if key in seen:
            raise UserError(f"{flag} and {seen[key]} name the same file {p}")
        seen[key] = flag
