"""The film: per-pixel float64 sums and sample counts on the host, so the mean of millions of
samples stays exact to float64 and an interrupted render still has a valid image (every pixel
is divided by its own count). The renderer adds each wave to it; the CLI and the measurement
modules read its image."""
from __future__ import annotations

import numpy as np

from ..core.errors import UserError
from ..core.memory import host_memory

#: Host bytes a pixel takes from render to file: the float64 sums and int64 count here, the
#: float64 image they give, and its float32 copy for the EXR.
PIXEL_BYTES = 24 + 8 + 24 + 12


class Film:
    def __init__(self, width: int, height: int):
        need, have = PIXEL_BYTES * width * height, host_memory()
        if have is not None and need > have:  # refused here, not killed by the OS later
            raise UserError(f"resolution {width}x{height}: the film needs about "
                             f"{need / 2**30:.1f} GiB of host memory (float64 sums, counts "
                             f"and the image), beyond this machine's {have / 2**30:.1f} GiB")
        self.width, self.height = width, height
        self.sum = np.zeros((width * height, 3), np.float64)
        self.count = np.zeros(width * height, np.int64)

    def add(self, p0: int, wave_sum: np.ndarray, samples: int) -> None:
        """Add the per-pixel sums of a wave that covered ``samples`` samples of pixels p0.."""
        n = len(wave_sum)
        self.sum[p0:p0 + n] += wave_sum[:, :3]
        self.count[p0:p0 + n] += samples

    @property
    def samples(self) -> int:
        return int(self.count.sum())

    @property
    def complete_spp(self) -> int:
        return int(self.count.min()) if self.count.size else 0

    def image(self) -> np.ndarray:
        """(H, W, 3) float64 mean radiance; pixels without samples are 0."""
        c = np.maximum(self.count, 1)[:, None]
        return (self.sum / c).reshape(self.height, self.width, 3)
