"""The film: per-pixel float64 sums of weighted radiance and of weights, and sample counts, on
the host, so the mean of millions of samples stays exact to float64 and an interrupted render
still has a valid image (every pixel is divided by its own weight sum: its sample count, or
what the filter's splats gave it). The renderer adds each wave to it; the CLI and the
measurement modules read its image."""
from __future__ import annotations

import numpy as np

from ..core.errors import UserError
from ..core.memory import host_memory

#: Host bytes a pixel takes from render to file: the float64 sums, weight and int64 count
#: here, the float64 image they give, and its float32 copy for the EXR.
PIXEL_BYTES = 24 + 8 + 8 + 24 + 12


class Film:
    def __init__(self, width: int, height: int):
        need, have = PIXEL_BYTES * width * height, host_memory()
        if have is not None and need > have:  # refused here, not killed by the OS later
            raise UserError(f"resolution {width}x{height}: the film needs about "
                             f"{need / 2**30:.1f} GiB of host memory (float64 sums, counts "
                             f"and the image), beyond this machine's {have / 2**30:.1f} GiB")
        self.width, self.height = width, height
        self.sum = np.zeros((width * height, 3), np.float64)
        self.weight = np.zeros(width * height, np.float64)
        self.count = np.zeros(width * height, np.int64)

    def add(self, o0: int, sums: np.ndarray, weights: np.ndarray, pixels: tuple[int, int],
            samples: int) -> None:
        """Add a wave's weighted sums and weights of pixels o0.. (its own and those its splats
        reached), which took ``samples`` samples of each of ``pixels`` (a, b)."""
        n = len(sums)
        self.sum[o0:o0 + n] += sums[:, :3]
        self.weight[o0:o0 + n] += weights
        self.count[pixels[0]:pixels[1]] += samples

    def part(self, a: int, b: int, reach: int) -> dict:
        """What a render of pixels a..b added here (its splats reach ``reach`` pixels further
        in row-major order either side), for :meth:`merge` into another film."""
        o0, o1 = max(0, a - reach), min(len(self.count), b + reach)
        return {"o0": o0, "sum": self.sum[o0:o1], "weight": self.weight[o0:o1],
                "pixels": (a, b), "count": self.count[a:b]}

    def merge(self, part: dict) -> None:
        o0, (a, b) = part["o0"], part["pixels"]
        n = len(part["sum"])
        self.sum[o0:o0 + n] += part["sum"]
        self.weight[o0:o0 + n] += part["weight"]
        self.count[a:b] += part["count"]

    def add_film(self, other: "Film") -> None:
        self.merge(other.part(0, len(self.count), 0))

    @property
    def samples(self) -> int:
        return int(self.count.sum())

    @property
    def complete_spp(self) -> int:
        return int(self.count.min()) if self.count.size else 0

    def image(self) -> np.ndarray:
        """(H, W, 3) float64 mean radiance; pixels without weight are 0."""
        w = self.weight[:, None]
        img = np.divide(self.sum, w, out=np.zeros_like(self.sum), where=w != 0)
        return img.reshape(self.height, self.width, 3)
