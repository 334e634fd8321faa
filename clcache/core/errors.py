"""The one error type for what a user gave that cannot be used: a flag, a setting, a file, a
device, a size. The CLI prints it as one line and exits 2; any other exception is a bug."""
from __future__ import annotations

import re

#: A message quotes values from the user's files; a quoted run longer than this (a 100,000
#: digit number, a megabyte string) is cut, so every message stays a readable line.
MAX_RUN = 200
_RUN = re.compile(r"\S{%d,}" % (MAX_RUN + 1))


def shorten(text) -> str:
    """``text`` with every run of more than MAX_RUN non-blank characters cut to its first 80."""
    return _RUN.sub(lambda m: f"{m.group()[:80]}...({len(m.group())} characters)", str(text))


class UserError(ValueError):
    """A value or file the user gave cannot be used; the message says which and, for a file,
    where (``file:line:`` first)."""

    def __init__(self, message="", *args):
        super().__init__(shorten(message), *args)
