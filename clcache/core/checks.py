"""Parameter checks shared by every stage; a failed check is a UserError naming the
parameter and its valid range. The limits of what the kernels hold live here too, so a scene
loader can check a file's value against them before anything downstream sees it."""
from __future__ import annotations

import numpy as np

from .errors import UserError

#: Largest depth (scattering events) a render or a cache cut-off may ask for: the kernels
#: count bounces in int32 and the host launches one wave step per bounce; roulette ends every
#: path long before this.
MAX_DEPTH = 1 << 16
#: Largest vertex coordinate: the device holds positions in float32 (max 3.4e38), and bounds
#: and their sums need headroom.
MAX_COORD = 1e38


def check_int(name: str, value, lo: int, hi: int | None = None) -> int:
    """Validate an integer parameter; the message names it and its valid range."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo or \
            (hi is not None and value > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise UserError(f"{name} must be an integer {rng}, got {value!r}")
    return int(value)
