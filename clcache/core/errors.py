"""The one error type for what a user gave that cannot be used: a flag, a setting, a file, a
device, a size. The CLI prints it as one line and exits 2; any other exception is a bug."""
from __future__ import annotations


class UserError(ValueError):
    """A value or file the user gave cannot be used; the message says which and, for a file,
    where (``file:line:`` first)."""
