"""A dependency-free progress bar on stderr (redrawn at most 10 times a second), for the CLI's
renders and the measurement runs."""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, label: str, total: float, stream=None, enabled: bool = True):
        self.label, self.total = label, max(total, 1)
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self._last = 0.0

    def __call__(self, done: float, total: float | None = None) -> None:
        if total:
            self.total = total
        now = time.perf_counter()
        if not self.enabled or (now - self._last < 0.1 and done < self.total):
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        el = now - self.t0
        eta = el / frac - el if frac > 0 else float("nan")
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}% "
                          f"{el:6.1f}s elapsed, {eta:6.1f}s left ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
