"""The ambient light cache: photons traced from the lights and count-sorted into a hashed
voxel grid on the device (``cl/photons.cl``, ``cl/hashgrid.cl``), read by the path tracer at
the cut-off depth (``cl/cache.h``).

Estimate and its normalisation. N photon paths are emitted; path i leaves light point y with
flux Phi_i = Le cos / (N p_A(y) p_w) = Le pi sides / (N p_A) (cosine directions, p_A the light
area pdf), so sum_i Phi_i is an unbiased estimate of the lights' power, and every later
surface hit carries the flux arriving there. The irradiance at x is the area density of the
arriving flux, estimated with a 2-D kernel of radius h:

    E(x) = 1/h^2 * sum_i k(|x - p_i| / h) Phi_i,    k(t) = 3/pi (1 - t^2)^2,  t < 1,

where k integrates to 1 over the unit disk (int_0^1 3/pi (1-t^2)^2 2 pi t dt = 1), so a
uniform flux density F gives E = F: the estimate is consistent as N grows and h shrinks. A
diffuse surface of reflectance rho turns irradiance into outgoing radiance L = rho/pi * E.
The kernel stores the 1/N-free flux Le pi sides / p_A, so all constants - 1/N, 1/h^2, 3/pi
and 1/pi - are one multiplication after the sum: L = rho * sum * 3/(pi^2 N h^2), the
factor formed in float64 (1/h^2 alone overflows float32 for voxels below ~1e-19).

Units: the kernels see device coordinates (clcache/accel.py: the scene's less Accel.origin,
times Accel.unit, a power of two), so cells are floor(p / w) of those: the scene's own cells
wherever the origin stays 0, and cells anchored at its centre for a scene moved there. Voxel
widths, kernel widths, stats, lookups and photons() are in scene units.

Gather modes: "voxel" (the seed paper) sums the photons of the query's voxel with h = sqrt(2) w;
"neighbours" sums the 2x2x2 voxels nearest the query with h = w/2, the radius that block
always covers, so no photon of positive weight is missed and voxel faces leave no seams.
Cache modes: "full" stores every diffuse hit and replaces all light at the cut-off; "indirect"
stores hits after at least one bounce and adds next-event estimation at the cut-off.
A photon counts only on the query's plane: normals within ~26 degrees (both turned to the side
the light arrived from / the viewer is on, so the far side of a thin wall never counts) and a
distance from the plane of at most PLANE_FRACTION * w.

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
A last pass (photon_rows) lays them out as the lookup reads them (cl/hashgrid.h, 44 bytes a
photon): each photon's flux as one float4, then seven rows of 32-bit words (x, y, z, unit
normal, cell id), so one load gives four photons' x and a lookup step needs no transposes or
normal decode (lookups 36-41% faster than from 32-byte records), and adds a photon's flux
with one FMA. The cell id (grid_box) numbers the cells of the scene's box, so telling a
bucket's cells apart is one integer compare a photon; scenes too large in voxels for 32-bit
ids (or for float positions finer than w/32) fall back to comparing recomputed floors.
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pyopencl as cl
import pyopencl.array as cla
import pyopencl.cltypes as clt

from .device import Device

PLANE_FRACTION = 0.1
DEFAULT_VOXELS_PER_EXTENT = 16
MAX_BUCKETS = 1 << 30
GATHERS = ("voxel", "neighbours")
MODES = ("full", "indirect")


@dataclass
class CacheSettings:
    """User-facing cache parameters (``--cutoff`` ... ``--hash-buckets`` of ``clcache render``)."""
    cutoff: int = 3
    photons: int = 1000
    photon_depth: int = 3
    voxel: float | None = None        # None: scene extent / DEFAULT_VOXELS_PER_EXTENT
    gather: str = "voxel"
    mode: str = "full"
    buckets: int | None = None        # None: power of two >= 2 * stored photons

    def validate(self) -> "CacheSettings":
        from .integrator import check_int
        check_int("cutoff", self.cutoff, 0)
        check_int("photons", self.photons, 0, 1 << 27)
        check_int("photon_depth", self.photon_depth, 1, 64)
        if self.voxel is not None and not (isinstance(self.voxel, (int, float)) and
                                           math.isfinite(self.voxel) and self.voxel > 0):
            raise ValueError(f"voxel width must be a finite number > 0, got {self.voxel!r}")
        if self.gather not in GATHERS:
            raise ValueError(f"cache gather must be one of {', '.join(GATHERS)}, "
                             f"got {self.gather!r}")
        if self.mode not in MODES:
            raise ValueError(f"cache mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.buckets is not None:
            check_int("hash_buckets", self.buckets, 1, MAX_BUCKETS)
        return self

    def read_by(self, max_depth: int) -> bool:
        """Whether a render of ``max_depth`` reads a cache of these settings: only paths of
        depth >= cutoff reach it, and a render has none past its max depth."""
        return self.cutoff < max_depth

    def voxel_width(self, extent: float) -> float:
        if self.voxel is not None:
            return float(self.voxel)
        return max(extent, 1e-30) / DEFAULT_VOXELS_PER_EXTENT

    def defines(self) -> dict[str, int]:
        return {"CACHE": 1, "CACHE_GATHER_NEIGHBOURS": int(self.gather == "neighbours"),
                "CACHE_INDIRECT": int(self.mode == "indirect"),
                "CACHE_STORE_FIRST": int(self.mode == "full")}


SCAN_CHUNK = 4096
PART_MAX = 1024        # = PART_MAX in cl/hashgrid.cl
CACHE_FLOATS = 11      # = CACHE_FLOATS in cl/hashgrid.h: flux rgb + 0, x y z, unit normal, id
ROW_PAD = 4            # a lookup loads four photons from any bucket start, m included
CELL_MARGIN = 2        # cells around the scene's box in the numbered box (cl/hashgrid.h)
CELL_REACH = 2 ** 22   # cells from the origin below which ids are exact (cl/hashgrid.h)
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
    d.run(d.kernel("hashgrid.cl", "scan_chunk_sums"), chunks, counts.data, np.uint32(n),
          np.uint32(SCAN_CHUNK), sums.data)
    d.run(d.kernel("hashgrid.cl", "scan_sums"), 1, sums.data, np.uint32(chunks), local=1)
    start = cla.empty_like(counts)
    d.run(d.kernel("hashgrid.cl", "scan_chunks"), chunks, counts.data, np.uint32(n),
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
    d.run(d.kernel("hashgrid.cl", "partition_count"), blocks, *args, hist.data, local=1)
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
    d.run(d.kernel("hashgrid.cl", "partition_scatter"), blocks, *args, offsets.data,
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
    random places of 8T bytes, one cache miss (~50 ns) per key. The MSD pre-pass groups the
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
    d.run(d.kernel("hashgrid.cl", "partition_sort"), parts, pairs.data, offsets.data,
          np.uint32(blocks), np.uint32(shift), np.uint32(parts), np.uint32(num_buckets),
          count.data, start.data, perm.data, local=1)
    m = np.empty(1, np.uint32)
    cl.enqueue_copy(q, m, offsets.data, src_offset=4 * parts * blocks)
    m = int(m[0])
    return perm[:m] if m else perm[:0], start, count


#: device bytes a photon slot of the trace takes (float4 position and flux, uint key), and a
#: stored photon of the sort (staged position and flux, its rank, the cache's words)
SLOT_BYTES = 36
SORTED_BYTES = 36 + 4 * CACHE_FLOATS


def check_memory(device: Device, photons: int, depth: int, stored: int | None = None,
                 buckets: int = 0, buckets_set: bool = False) -> None:
    """ValueError, naming the parameter to lower and how far, where the photon pass (before
    tracing: ``stored`` None) or the sort (``stored`` photons into ``buckets``) would not fit
    the device: a buffer beyond its largest allocation, slot indices beyond int32 (the
    kernels' index type), or all of them beyond its global memory. Checked before anything
    is allocated, so an oversized request fails with this message instead of an OpenCL
    error or the host running out of memory."""
    slots = photons * depth
    per_slot = max(1, min(device.max_alloc // 16, 2**31 - 1, device.global_mem // SLOT_BYTES))
    if slots > per_slot:
        raise ValueError(f"photons x photon_depth = {photons} x {depth} = {slots} photon "
                         f"slots do not fit this device (at most {per_slot}: 16 bytes each "
                         f"within its largest allocation of {device.max_alloc} bytes, "
                         f"{SLOT_BYTES} within its global memory of {device.global_mem} "
                         f"bytes, int32 indices): use photons <= {per_slot // depth} at "
                         f"photon_depth {depth}")
    if stored is None:
        return
    if 8 * buckets > device.max_alloc:
        raise ValueError(f"hash_buckets {buckets} needs {8 * buckets} bytes of bucket arrays, "
                         f"beyond the device's largest allocation ({device.max_alloc} bytes): "
                         f"use at most {device.max_alloc // 8}")
    need = SLOT_BYTES * slots + SORTED_BYTES * (stored + ROW_PAD) + 8 * buckets
    if 4 * CACHE_FLOATS * (stored + ROW_PAD) > device.max_alloc or need > device.global_mem:
        fix = ("fewer photons or a smaller photon_depth" if buckets_set else
               "fewer photons or a smaller photon_depth (the default hash_buckets grows with "
               "the photons stored)")
        raise ValueError(f"{stored} stored photons of photons x photon_depth = {photons} x "
                         f"{depth} need {need} bytes to sort into {buckets} buckets, beyond "
                         f"this device (global memory {device.global_mem} bytes, largest "
                         f"allocation {device.max_alloc} bytes): use {fix}")


def grid_box(bounds, inv_w) -> tuple[np.ndarray, np.ndarray] | None:
    """The box of cells the cache numbers (cl/hashgrid.h): ``(lo, dims)`` as the kernels'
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


def box_args(box) -> list:
    """A grid_box as the kernels' (int4 lo, uint4 dims); zeros for None (ids unused)."""
    lo, dims = box if box is not None else (np.zeros(4, np.int32), np.zeros(4, np.uint32))
    return [lo.view(clt.int4)[0], dims.view(clt.uint4)[0]]


def sort_photons(device: Device, keys: cla.Array, pos, flux, inv_w: float, num_buckets: int,
                 out, stride: int, box=None):
    """:func:`count_sort` of the photon slots by bucket, with the photons' own work: ``keys``
    marks stored slots (any value but 0xFFFFFFFF) and receives their buckets, computed from
    ``pos`` first; the float4 photon slots (``pos``, ``flux``) land in ``out``, the cache's
    CACHE_FLOATS x ``stride`` floats (cl/hashgrid.h, :func:`unpack`), in bucket order: the pre-pass
    moves them into their partitions (read in slot order, where a gather by the sorted
    order would miss the cache once per photon), and the rows gather each partition's own
    staged records, from cache; ``box`` (:func:`grid_box`) numbers their cells (None: the
    ids are not read). Returns device arrays ``(start, count)``."""
    d = device
    n = keys.size
    d.run(d.kernel("hashgrid.cl", "assign_buckets"), n, np.int32(n), np.float32(inv_w),
          np.uint32(num_buckets), *box_args(box), pos, keys.data)
    shift, parts, blocks, args, offsets = _pre_pass(d, keys, num_buckets)
    m = stride - ROW_PAD  # photons stored
    ppos, pflux = (d.scratch(name, 16 * max(m, 1)) for name in ("sort_pos", "sort_flux"))
    d.run(d.kernel("hashgrid.cl", "partition_scatter_photons"), blocks, *args, offsets.data,
          pos, flux, ppos, pflux, local=1)
    start, count = _bucket_arrays(d, num_buckets)
    perm = d.scratch("sort_perm", 4 * max(m, 1))
    d.run(d.kernel("hashgrid.cl", "partition_sort_photons"), parts, pflux, offsets.data,
          np.uint32(blocks), np.uint32(shift), np.uint32(parts), np.uint32(num_buckets),
          count.data, start.data, perm, local=1)
    d.run(d.kernel("hashgrid.cl", "photon_rows"), m, np.int32(m), perm, ppos, pflux,
          np.uint32(stride), np.float32(inv_w), *box_args(box), out)
    # a reused buffer holds any bits: the padding's flux is multiplied by a zero weight, so it
    # is zeroed; its positions are NaN, which no lookup counts (cl/cache.h)
    cl.enqueue_fill_buffer(d.queue, out, np.float32(0), 16 * m, 16 * ROW_PAD)
    for row in range(3):
        cl.enqueue_fill_buffer(d.queue, out, np.float32(np.nan), 4 * ((4 + row) * stride + m),
                               4 * ROW_PAD)
    return start, count


def unpack(rows: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The cache's floats (cl/hashgrid.h) as (flux (stride, 4), rows (7, stride): x y z, the
    unit normal and the cell id's bits), padding included."""
    rows = rows.reshape(-1)
    return (rows[:4 * stride].reshape(stride, 4),
            rows[4 * stride:CACHE_FLOATS * stride].reshape(CACHE_FLOATS - 4, stride))


class PhotonCache:
    """Photons traced for one renderer's scene and sorted into the hash grid, on the device."""

    def __init__(self, renderer, settings: CacheSettings, seed: int = 0):
        self.settings = s = settings.validate()
        d = self.device = renderer.device
        q = d.queue
        # voxel and h in scene units (the settings', the stats'); the device's are times
        # the Accel's unit (a power of two: the same cells, exactly)
        self.accel = renderer.accel  # its origin and unit convert positions
        u = self.accel.unit
        self.voxel = s.voxel_width(renderer.extent / u)
        self.h = math.sqrt(2) * self.voxel if s.gather == "voxel" else 0.5 * self.voxel
        w_dev, h_dev = self.voxel * u, self.h * u
        n, depth = s.photons, s.photon_depth
        slots = n * depth
        defines = {**renderer.defines, **s.defines()}
        k_trace = d.kernel("photons.cl", "trace_photons", defines)  # built before timing
        for name in ("assign_buckets", "partition_count", "scan_chunk_sums", "scan_sums",
                     "scan_chunks", "partition_scatter_photons", "partition_sort_photons",
                     "photon_rows"):
            d.kernel("hashgrid.cl", name)
        check_memory(d, n, depth)
        t0 = time.perf_counter()
        pos, flux = d.scratch("photon_pos", 16 * slots), d.scratch("photon_flux", 16 * slots)
        keys = cla.Array(q, max(slots, 1), np.uint32,
                         data=d.scratch("photon_keys", 4 * max(slots, 1)))
        stored = cla.zeros(q, 1, np.uint32)
        if n:
            lt = renderer.lights
            d.run(k_trace, renderer.accel.work_items(n), np.int32(n),
                  np.int32(depth), np.uint64(seed), renderer.scene_eps, renderer.accel.nodes,
                  renderer.accel.tris, renderer.tri_info, *renderer.scene_args(),
                  renderer.light_rec, renderer.light_cdf, np.int32(lt.count), pos, flux,
                  keys.data, stored.data)
        self.photons_stored = int(stored.get()[0]) if n else 0
        q.finish()
        t1 = time.perf_counter()
        self.num_buckets = s.buckets or max(
            1, 1 << max(0, 2 * self.photons_stored - 1).bit_length())
        check_memory(d, n, depth, self.photons_stored, self.num_buckets, s.buckets is not None)
        f32_max = float(np.finfo(np.float32).max)
        inv_w = np.float32(min(1.0 / w_dev, f32_max))  # (a point at 0 then stays in cell 0)
        m = self.photons_stored
        self.stride = m + ROW_PAD
        self.rows = d.pooled(4 * CACHE_FLOATS * self.stride)
        self.box = grid_box(renderer.bounds, inv_w)
        self.start, self.count = sort_photons(d, keys[:slots], pos, flux, inv_w,
                                              self.num_buckets, self.rows, self.stride,
                                              self.box)
        q.finish()
        t2 = time.perf_counter()
        self.timings = {"photon_trace": t1 - t0, "photon_sort": t2 - t1}
        # 1/h^2 scales squared distances, and 3/(pi^2 N h^2) the sum; below h ~ 1e-19 (and
        # ~1e-21 for 1000 photons) scene extents they pass float32's range, where positions
        # are far coarser than h (a distance is 0 or >> h): FLT_MAX ranks the distances
        # alike and keeps an empty sum 0 (inf made it 0 x inf = NaN in every pixel)
        norm = min(3.0 / (math.pi ** 2 * max(n, 1) * h_dev ** 2), f32_max)
        ih2 = min(1.0 / h_dev ** 2, f32_max)
        self.params = clt.make_float4(inv_w, ih2, norm, PLANE_FRACTION * w_dev)
        self.photons_traced = n
        # Cells saturate (hashgrid.h) only past 2^63 voxels from the origin; while the
        # scene's bounds stay below 2^60 of them (margin for the points' rounding), the
        # lookup's cell test can skip the saturation (6% of an isolated lookup).
        reach = float(np.max(np.abs(renderer.bounds))) * float(inv_w)
        self.cells_saturate = not reach < 2.0 ** 60
        self.nbytes = 4 * CACHE_FLOATS * self.stride + 8 * self.num_buckets
        # formed once: the renderer asks for both at every shade launch that reads the cache
        nb = self.num_buckets
        self.define_key = tuple(sorted({
            **s.defines(), "CACHE_CELLS_SATURATE": int(self.cells_saturate),
            "CACHE_CELL_IDS": int(self.box is not None),
            "CACHE_BUCKETS_POW2": int(nb & (nb - 1) == 0)}.items()))
        self._kernel_args = [self.start.data, self.count.data, self.rows,
                             np.uint32(self.stride), self.params, np.uint32(nb),
                             *box_args(self.box)]

    def at_cutoff(self, cutoff: int) -> "PhotonCache":
        """The same photons, read at another cut-off depth (e.g. 0 for the cache AOV)."""
        view = copy.copy(self)
        view.settings = replace(self.settings, cutoff=cutoff)
        return view

    def export_ply(self, path) -> None:
        """Stored photons as a PLY point cloud coloured by flux (sRGB, the 99th percentile
        of the brightest channel maps to white)."""
        import trimesh
        from .images import to_srgb8
        pos, nrm, flux = self.photons()
        if not len(pos):  # trimesh exports no empty cloud: its header for one, no vertex
            one = trimesh.exchange.ply.export_ply(trimesh.PointCloud(
                np.zeros((1, 3)), colors=np.array([[0, 0, 0, 255]], np.uint8)))
            head = one[:one.index(b"end_header\n") + len(b"end_header\n")]
            Path(path).write_bytes(head.replace(b"element vertex 1\n", b"element vertex 0\n"))
            return
        scale = np.percentile(flux.max(axis=1), 99)
        rgb = to_srgb8(flux / (scale or 1.0))
        colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
        cloud = trimesh.PointCloud(pos, colors=colors)
        Path(path).write_bytes(trimesh.exchange.ply.export_ply(cloud))

    def defines(self) -> dict[str, int]:
        """Build options of the kernels that read this cache (``define_key`` as a dict)."""
        return dict(self.define_key)

    def kernel_args(self) -> list:
        """Arguments the shade and lookup kernels take for the cache, in their order."""
        return self._kernel_args

    def stats(self) -> dict:
        return {**asdict(self.settings), "voxel": self.voxel, "kernel_radius": self.h,
                "photons_traced": self.photons_traced, "photons_stored": self.photons_stored,
                "cache_buckets": self.num_buckets, "cache_bytes": self.nbytes}

    def photons(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stored photons in bucket order, in scene units: positions (M,3) float64, normals
        (M,3) float32, flux (M,3) float64 with the 1/N of the estimate applied (so flux sums
        to the stored power). float64, because a scene near float32's ends has positions
        (tiny ones) or photon powers (areas of huge ones) that float32 cannot hold."""
        m = self.photons_stored
        buf = np.zeros(CACHE_FLOATS * self.stride, np.float32)
        if m:
            cl.enqueue_copy(self.device.queue, buf, self.rows)
        flux, rows = unpack(buf, self.stride)
        u = self.accel.unit  # flux is power, an area times radiance: u^2 on the device
        return (self.accel.to_scene_units(rows[0:3, :m].T), rows[3:6, :m].T,
                flux[:m, :3].astype(np.float64) / (max(self.photons_traced, 1) * u * u))

    def lookup(self, points, normals, reflectance) -> np.ndarray:
        """Cache radiance at points (scene units) with unit normals (facing the viewer):
        (M,3) float32."""
        points, normals = np.reshape(points, (-1, 3)), np.reshape(normals, (-1, 3))
        if len(normals) != len(points):  # the kernel would read past the normals' buffer
            raise ValueError(f"lookup: {len(points)} points but {len(normals)} normals")
        p = _float4(self.accel.to_device_units(points))
        k = len(p)
        out = np.empty((k, 4), np.float32)
        if k:
            d = self.device
            ob = d.empty(16 * k)
            kern = d.kernel("hashgrid.cl", "lookup_points", self.defines())
            d.run(kern, k, np.int32(k), d.to_device(p), d.to_device(_float4(normals)),
                  d.to_device(_float4(np.broadcast_to(reflectance, (k, 3)))),
                  *self.kernel_args(), ob)
            cl.enqueue_copy(d.queue, out, ob)
        return out[:, :3]


def _float4(a) -> np.ndarray:
    a = np.asarray(a, np.float32).reshape(-1, 3)
    out = np.zeros((len(a), 4), np.float32)
    out[:, :3] = a
    return out
