"""The device's scan and stable counting sort (``cl/cache/hashgrid.cl``): ``exclusive_scan``,
``count_sort`` (keys only) and ``sort_photons``, which sorts the photon pass's slots into the
hash grid's buckets. Called by clcache/cache/photon_cache.py; tested against numpy.

The sort (sort_photons; count_sort is its keys-only form) orders the stored photons by bucket,
stably, and gives each bucket's start and count, which is all a lookup reads. T >= 2 x photons
buckets make the bucket arrays far larger than the caches, so a one-level counting sort (count,
scan, scatter into random places of 8T bytes) pays a cache miss per photon per pass. Two
levels, each count -> exclusive scan -> scatter: an MSD pre-pass groups the keys by partition
key >> shift (at most PART_MAX partitions: blocks of keys build private histograms, their
partition-major scan (the chunked exclusive_scan) gives each block's first slot in each
partition, the scatter streams into those), then each partition, one work-item, counting-sorts
its 2^shift buckets (about 2^LOCAL_BITS, 256 KiB of start and count: in L2). Every pass is
sequential within a work-item, hence stable with no atomics, and the per-partition scans,
started at each partition's first slot, make up the exclusive scan of all T counts. The photon
records move with their keys through both scatters (read in slot order, written inside one
partition's range), where a gather by the sorted order would miss the cache once per photon.
"""
from __future__ import annotations

import numpy as np
import pyopencl as cl
import pyopencl.array as cla

from ..core.device import Device
from ..core.layouts import CACHE_ROW_PAD, PART_MAX
from .grid import box_args

SCAN_CHUNK = 4096
PART_MIN = 16          # partitions wanted at least, for parallelism, where buckets allow
LOCAL_BITS = 15        # buckets per partition wanted at most: 2^15 x 8 B, well inside L2
BLOCK_KEYS = 1 << 15   # keys per pre-pass block at least
BLOCKS_MAX = 64


def exclusive_scan(device: Device, counts: cla.Array) -> cla.Array:
    """Exclusive prefix sum of uint32 ``counts`` (modulo 2^32, like np.cumsum in uint32)."""
    d, q = device, device.queue
    n = counts.size
    chunks = max(1, -(-n // SCAN_CHUNK))
    sums = cla.empty(q, chunks, np.uint32)
    d.run(d.kernel("cache/hashgrid.cl", "scan_chunk_sums"), chunks, counts.data, np.uint32(n),
          np.uint32(SCAN_CHUNK), sums.data)
    d.run(d.kernel("cache/hashgrid.cl", "scan_sums"), 1, sums.data, np.uint32(chunks), local=1)
    start = cla.empty_like(counts)
    d.run(d.kernel("cache/hashgrid.cl", "scan_chunks"), chunks, counts.data, np.uint32(n),
          np.uint32(SCAN_CHUNK), sums.data, start.data)
    return start


def partition_shift(num_buckets: int) -> int:
    """log2 of the buckets per pre-pass partition: at most PART_MAX partitions, else at
    least PART_MIN where the buckets allow, else ranges of 2^LOCAL_BITS buckets."""
    least = (-(-num_buckets // PART_MAX) - 1).bit_length()
    return max(least, min(LOCAL_BITS, (-(-num_buckets // PART_MIN) - 1).bit_length()))


def _pre_pass(device: Device, keys: cla.Array, num_buckets: int):
    """Plan and count of the MSD pre-pass: ``(shift, parts, blocks, args, offsets)``, where
    ``args`` are the scatter kernels' leading arguments and ``offsets`` the scanned
    partition-major block histograms (see :func:`partition_keys`)."""
    d, q, n = device, device.queue, keys.size
    shift = partition_shift(num_buckets)
    parts = ((num_buckets - 1) >> shift) + 1
    blocks = min(BLOCKS_MAX, max(1, -(-n // BLOCK_KEYS)))
    args = (keys.data, np.uint32(n), np.uint32(-(-n // blocks)), np.uint32(shift),
            np.uint32(parts), np.uint32(blocks))
    hist = cla.Array(q, parts * blocks + 1, np.uint32,
                     data=d.scratch("sort_hist", 4 * (parts * blocks + 1)))
    d.run(d.kernel("cache/hashgrid.cl", "partition_count"), blocks, *args, hist.data, local=1)
    return shift, parts, blocks, args, exclusive_scan(d, hist)


def partition_keys(device: Device, keys: cla.Array, num_buckets: int):
    """MSD pre-pass of :func:`count_sort`: the non-skipped keys as (key, index) pairs grouped
    by partition ``key >> shift`` (``shift = partition_shift(num_buckets)``), stably (index
    order inside a partition), and ``offsets`` whose entry ``p * blocks`` is partition p's
    first pair (entry ``parts * blocks``: the number of pairs). Returns ``(pairs, offsets,
    blocks)``; ``pairs`` lives in a scratch buffer."""
    d, n = device, keys.size
    shift, parts, blocks, args, offsets = _pre_pass(d, keys, num_buckets)
    pairs = cla.Array(d.queue, (max(n, 1), 2), np.uint32,
                      data=d.scratch("sort_pairs", 8 * max(n, 1)))
    d.run(d.kernel("cache/hashgrid.cl", "partition_scatter"), blocks, *args, offsets.data,
          pairs.data, local=1)
    return pairs, offsets, blocks


def _bucket_arrays(device: Device, num_buckets: int):
    q = device.queue
    return tuple(cla.Array(q, num_buckets, np.uint32, data=device.pooled(4 * num_buckets))
                 for _ in range(2))


def count_sort(device: Device, keys: cla.Array, num_buckets: int):
    """Stable counting sort of uint32 ``keys`` (0xFFFFFFFF = skip) into ``num_buckets``.

    Returns device arrays ``(perm, start, count)``: ``perm`` lists the indices of non-skipped
    keys ordered by key, ties in index order (= ``np.argsort(keys, kind="stable")``); it lives
    in a scratch buffer, valid until the next sort on this device.

    Why two levels: with T >= 2 x keys buckets, a one-level sort counts and scatters into
    random places of 8T bytes, one cache miss per key. The MSD pre-pass groups the
    keys by partition (streaming through memory), then each partition counting-sorts inside
    its own 2^shift buckets, whose count and start stay in L2.
    """
    d, q = device, device.queue
    n = keys.size
    pairs, offsets, blocks = partition_keys(d, keys, num_buckets)
    shift = partition_shift(num_buckets)
    parts = ((num_buckets - 1) >> shift) + 1
    start, count = _bucket_arrays(d, num_buckets)
    perm = cla.Array(q, max(n, 1), np.uint32, data=d.scratch("sort_perm", 4 * max(n, 1)))
    d.run(d.kernel("cache/hashgrid.cl", "partition_sort"), parts, pairs.data, offsets.data,
          np.uint32(blocks), np.uint32(shift), np.uint32(parts), np.uint32(num_buckets),
          count.data, start.data, perm.data, local=1)
    m = np.empty(1, np.uint32)
    cl.enqueue_copy(q, m, offsets.data, src_offset=4 * parts * blocks)
    m = int(m[0])
    return perm[:m] if m else perm[:0], start, count


def sort_photons(device: Device, keys: cla.Array, pos, flux, inv_w: float, num_buckets: int,
                 out, stride: int, box=None):
    """:func:`count_sort` of the photon slots by bucket, with the photons' own work: ``keys``
    marks stored slots (any value but 0xFFFFFFFF) and receives their buckets, computed from
    ``pos`` first; the float4 photon slots (``pos``, ``flux``) land in ``out``, the cache's
    CACHE_FLOATS x ``stride`` floats (cl/cache/hashgrid.h, :func:`~clcache.cache.grid.unpack`),
    in bucket order: the pre-pass moves them into their partitions (read in slot order,
    where a gather by the sorted order would miss the cache once per photon), and the rows
    gather each partition's own staged records, from cache; ``box``
    (:func:`~clcache.cache.grid.grid_box`) numbers their cells (None: the ids are not
    read). Returns device arrays ``(start, count)``."""
    d = device
    n = keys.size
    d.run(d.kernel("cache/hashgrid.cl", "assign_buckets"), n, np.int32(n), np.float32(inv_w),
          np.uint32(num_buckets), *box_args(box), pos, keys.data)
    shift, parts, blocks, args, offsets = _pre_pass(d, keys, num_buckets)
    m = stride - CACHE_ROW_PAD  # photons stored
    ppos, pflux = (d.scratch(name, 16 * max(m, 1)) for name in ("sort_pos", "sort_flux"))
    d.run(d.kernel("cache/hashgrid.cl", "partition_scatter_photons"), blocks, *args, offsets.data,
          pos, flux, ppos, pflux, local=1)
    start, count = _bucket_arrays(d, num_buckets)
    perm = d.scratch("sort_perm", 4 * max(m, 1))
    d.run(d.kernel("cache/hashgrid.cl", "partition_sort_photons"), parts, pflux, offsets.data,
          np.uint32(blocks), np.uint32(shift), np.uint32(parts), np.uint32(num_buckets),
          count.data, start.data, perm, local=1)
    d.run(d.kernel("cache/hashgrid.cl", "photon_rows"), m, np.int32(m), perm, ppos, pflux,
          np.uint32(stride), np.float32(inv_w), *box_args(box), out)
    # a reused buffer holds any bits: the padding's flux is multiplied by a zero weight, so it
    # is zeroed; its positions are NaN, which no lookup counts (cl/cache/cache.h)
    cl.enqueue_fill_buffer(d.queue, out, np.float32(0), 16 * m, 16 * CACHE_ROW_PAD)
    for row in range(3):
        cl.enqueue_fill_buffer(d.queue, out, np.float32(np.nan), 4 * ((4 + row) * stride + m),
                               4 * CACHE_ROW_PAD)
    return start, count
