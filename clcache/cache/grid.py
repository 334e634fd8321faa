"""The hash grid's layout on the device (``cl/cache/hashgrid.h``): which cells the host
numbers (``grid_box``), and the rows the sorted photons are stored in (``unpack`` reads them
back). Used by the sort and the photon cache.

The sort's last pass (photon_rows) lays the photons out as the lookup reads them (44 bytes a
photon): each photon's flux as one float4, then seven rows of 32-bit words (x, y, z, unit
normal, cell id), so one load gives four photons' x, a lookup step needs no transposes or
normal decode, and adds a photon's flux with one FMA (docs/PERF.md: Photon cache: lookup).
The cell id (grid_box) numbers the cells of the scene's box, so telling a bucket's cells
apart is one integer compare a photon; scenes too large in voxels for 32-bit
ids (or for float positions finer than w/32) fall back to comparing recomputed floors.
"""
from __future__ import annotations

import numpy as np
import pyopencl.cltypes as clt

from ..core.layouts import CACHE_FLOATS, CELL_MARGIN, CELL_REACH



def grid_box(bounds, inv_w) -> tuple[np.ndarray, np.ndarray] | None:
    """The box of cells the cache numbers (cl/cache/hashgrid.h): ``(lo, dims)`` as the kernels'
    int4 and uint4 (dims.w = x * y cells), or None where ids would not be exact: 2^32 cells
    or more, or a coordinate CELL_REACH voxels or more from the origin."""
    inv_w = np.float32(inv_w)
    b = np.asarray(bounds, np.float32)
    if not float(np.max(np.abs(b))) * float(inv_w) < CELL_REACH:
        return None
    lo = np.floor(b[0] * inv_w).astype(np.int64) - CELL_MARGIN  # as the device rounds
    dims = np.floor(b[1] * inv_w).astype(np.int64) + CELL_MARGIN + 1 - lo
    if int(np.prod(dims)) >= 2 ** 32:
        return None
    return (np.array([*lo, 0], np.int32),
            np.array([*dims, dims[0] * dims[1]], np.uint32))


def box_arrays(box) -> tuple[np.ndarray, np.ndarray]:
    """A grid_box as int32 lo and uint32 dims; zeros for None (ids unused)."""
    return box if box is not None else (np.zeros(4, np.int32), np.zeros(4, np.uint32))


def box_args(box) -> list:
    """A grid_box as the kernels' (int4 lo, uint4 dims) arguments."""
    lo, dims = box_arrays(box)
    return [lo.view(clt.int4)[0], dims.view(clt.uint4)[0]]


def unpack(rows: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The cache's floats (cl/cache/hashgrid.h) as (flux (stride, 4), rows (7, stride): x y z, the
    unit normal and the cell id's bits), padding included."""
    rows = rows.reshape(-1)
    return (rows[:4 * stride].reshape(stride, 4),
            rows[4 * stride:CACHE_FLOATS * stride].reshape(CACHE_FLOATS - 4, stride))
