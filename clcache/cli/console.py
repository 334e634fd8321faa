"""The CLI's stderr lines: a step's ``text ...`` left open until its result ends the line, and
warnings, held while a step's line is open so neither line is broken by the other."""
from __future__ import annotations

import sys
from contextlib import contextmanager

from ..core.errors import shorten

_held: list[str] = []
_open = False


def one_line(text) -> str:
    """``text`` as one line: long runs cut (core/errors.py: shorten), whitespace collapsed."""
    return " ".join(shorten(text).split())


def warning(message) -> None:
    line = f"clcache: warning: {one_line(message)}"
    if _open:
        _held.append(line)
    else:
        print(line, file=sys.stderr)


def _flush() -> None:
    global _open
    _open = False
    while _held:
        print(_held.pop(0), file=sys.stderr)


@contextmanager
def step(text: str):
    """Print ``text ...`` without ending the line, for a step that can take seconds; the
    caller ends it with :func:`end`. A step that fails ends the line first, so its error (or
    an interrupt's message) starts a line of its own."""
    global _open
    print(f"clcache: {text} ...", end="", file=sys.stderr, flush=True)
    _open = True
    try:
        yield
    except BaseException:
        print(file=sys.stderr)
        _flush()
        raise


def end(result: str) -> None:
    """End the open step's line with ``result``, then print the warnings it held."""
    print(f" {result}", file=sys.stderr)
    _flush()
