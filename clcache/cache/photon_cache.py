"""The ambient light cache: the photon pass (``cl/cache/photons.cl``) traced from a DeviceScene's
lights, count-sorted into a hashed voxel grid (clcache/cache/sort.py), and the estimator the
path tracer reads at the cut-off depth (``cl/cache/cache.h``). Built by clcache/pipeline.py.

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

Units: the kernels see device coordinates (clcache/accel/accel.py: the scene's less Accel.origin,
times Accel.unit, a power of two), so cells are floor(p / w) of those: the scene's own cells
wherever the origin stays 0, and cells anchored at its centre for a scene moved there. Voxel
widths, kernel widths, stats, lookups and photons() are in scene units.

Gather and cache modes: clcache/cache/settings.py. A photon counts only on the query's
plane: normals within ~26 degrees (both turned to the side the light arrived from / the
viewer is on, so the far side of a thin wall never counts) and a distance from the plane of
at most PLANE_FRACTION * w.
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pyopencl as cl
import pyopencl.array as cla
import pyopencl.cltypes as clt

from ..core.device import Device
from ..render.device_scene import DeviceScene
from ..core.layouts import CACHE_FLOATS, CACHE_GRID, CACHE_ROW_PAD
from .grid import box_arrays, grid_box, unpack
from .settings import PLANE_FRACTION, CacheSettings
from .sort import sort_photons
from ..core.errors import UserError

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
        raise UserError(f"photons x photon_depth = {photons} x {depth} = {slots} photon "
                         f"slots do not fit this device (at most {per_slot}: 16 bytes each "
                         f"within its largest allocation of {device.max_alloc} bytes, "
                         f"{SLOT_BYTES} within its global memory of {device.global_mem} "
                         f"bytes, int32 indices): use photons <= {per_slot // depth} at "
                         f"photon_depth {depth}")
    if stored is None:
        return
    if 8 * buckets > device.max_alloc:
        raise UserError(f"hash_buckets {buckets} needs {8 * buckets} bytes of bucket arrays, "
                         f"beyond the device's largest allocation ({device.max_alloc} bytes): "
                         f"use at most {device.max_alloc // 8}")
    need = SLOT_BYTES * slots + SORTED_BYTES * (stored + CACHE_ROW_PAD) + 8 * buckets
    if 4 * CACHE_FLOATS * (stored + CACHE_ROW_PAD) > device.max_alloc or need > device.global_mem:
        fix = ("fewer photons or a smaller photon_depth" if buckets_set else
               "fewer photons or a smaller photon_depth (the default hash_buckets grows with "
               "the photons stored)")
        raise UserError(f"{stored} stored photons of photons x photon_depth = {photons} x "
                         f"{depth} need {need} bytes to sort into {buckets} buckets, beyond "
                         f"this device (global memory {device.global_mem} bytes, largest "
                         f"allocation {device.max_alloc} bytes): use {fix}")


class PhotonCache:
    """Photons traced for one DeviceScene and sorted into the hash grid, on the device."""

    def __init__(self, dscene: DeviceScene, settings: CacheSettings, seed: int = 0,
                 caustic: bool = False):
        self.settings = s = settings.validate()
        #: a caustic cache (light -> specular+ -> diffuse photons only), read at every diffuse
        #: vertex of a camera path below the main cache's cut-off (cl/render/wavefront.cl)
        self.caustic = caustic
        self.dscene = ds = dscene
        d = self.device = ds.device
        q = d.queue
        # voxel and h in scene units (the settings', the stats'); the device's are times
        # the Accel's unit (a power of two: the same cells, exactly)
        self.accel = ds.accel  # its origin and unit convert positions
        u = self.accel.unit
        self.voxel = s.voxel_width(ds.extent / u, caustic and s.voxel is None)
        self.h = math.sqrt(2) * self.voxel if s.gather == "voxel" else 0.5 * self.voxel
        w_dev, h_dev = self.voxel * u, self.h * u
        # a caustic cache's photons leave towards the specular surfaces' bounding sphere; with
        # none, there is no caustic photon to trace
        aim = specular_sphere(ds, s.caustic_glossy) if caustic else None
        n, depth = (0 if caustic and aim is None else s.photons), s.photon_depth
        slots = n * depth
        defines = {**ds.defines, **s.defines(), "CACHE_CAUSTIC": int(caustic),
                   "CAUSTIC_GLOSSY": int(caustic and s.caustic_glossy)}
        k_trace = d.kernel("cache/photons.cl", "trace_photons", defines)  # built before timing
        for name in ("assign_buckets", "partition_count", "scan_chunk_sums", "scan_sums",
                     "scan_chunks", "partition_scatter_photons", "partition_sort_photons",
                     "photon_rows"):
            d.kernel("cache/hashgrid.cl", name)
        check_memory(d, n, depth)
        t0 = time.perf_counter()
        pos, flux = d.scratch("photon_pos", 16 * slots), d.scratch("photon_flux", 16 * slots)
        keys = cla.Array(q, max(slots, 1), np.uint32,
                         data=d.scratch("photon_keys", 4 * max(slots, 1)))
        stored = cla.zeros(q, 1, np.uint32)
        aim4 = clt.make_float4(*(aim if aim is not None else (0.0, 0.0, 0.0, 0.0)))
        if n:
            d.run(k_trace, ds.accel.work_items(n), np.int32(n), np.int32(depth),
                  np.uint64(seed), ds.scene_eps, ds.accel.nodes, *ds.args("SCENE"),
                  *ds.args("LIGHTS"), pos, flux, keys.data, stored.data, aim4)
        self.photons_stored = int(stored.get()[0]) if n else 0
        q.finish()
        t1 = time.perf_counter()
        self.num_buckets = s.buckets or max(
            1, 1 << max(0, 2 * self.photons_stored - 1).bit_length())
        check_memory(d, n, depth, self.photons_stored, self.num_buckets, s.buckets is not None)
        f32_max = float(np.finfo(np.float32).max)
        inv_w = np.float32(min(1.0 / w_dev, f32_max))  # (a point at 0 then stays in cell 0)
        m = self.photons_stored
        self.stride = m + CACHE_ROW_PAD
        self.rows = d.pooled(4 * CACHE_FLOATS * self.stride)
        self.box = grid_box(ds.bounds, inv_w)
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
        self.photons_traced = n
        # Cells saturate (cl/cache/hashgrid.h) only past 2^63 voxels from the origin; while
        # the scene's bounds stay below 2^60 of them (margin for the points' rounding), the
        # lookup's cell test can skip the saturation's selects (docs/PERF.md: Photon cache:
        # lookup).
        reach = float(np.max(np.abs(ds.bounds))) * float(inv_w)
        self.cells_saturate = not reach < 2.0 ** 60
        self.nbytes = 4 * CACHE_FLOATS * self.stride + 8 * self.num_buckets
        # formed once: the renderer asks for both at every shade launch that reads the cache
        nb = self.num_buckets
        self.define_key = tuple(sorted({
            **s.defines(), "CACHE_CAUSTIC": int(caustic),
            "CAUSTIC_GLOSSY": int(caustic and s.caustic_glossy),
            "CACHE_CELLS_SATURATE": int(self.cells_saturate),
            "CACHE_CELL_IDS": int(self.box is not None),
            "CACHE_BUCKETS_POW2": int(nb & (nb - 1) == 0)}.items()))
        grid = np.zeros((), CACHE_GRID)
        grid["params"] = inv_w, ih2, norm, PLANE_FRACTION * w_dev
        grid["grid_lo"], grid["grid_dims"] = box_arrays(self.box)
        grid["stride"], grid["buckets"] = self.stride, nb
        self._kernel_args = [self.start.data, self.count.data, self.rows, grid]

    @property
    def cutoff(self) -> int:
        """The depth whose first diffuse hit reads this cache."""
        return self.settings.cutoff

    def at_cutoff(self, cutoff: int) -> "PhotonCache":
        """The same photons, read at another cut-off depth (e.g. 0 for the cache AOV)."""
        view = copy.copy(self)
        view.settings = replace(self.settings, cutoff=cutoff)
        return view

    def export_ply(self, path) -> None:
        """Stored photons as a PLY point cloud coloured by flux (sRGB, the 99th percentile
        of the brightest channel maps to white)."""
        import trimesh
        from ..core.images import to_srgb8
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
            raise UserError(f"lookup: {len(points)} points but {len(normals)} normals")
        p = _float4(self.accel.to_device_units(points))
        k = len(p)
        out = np.empty((k, 4), np.float32)
        if k:
            d = self.device
            ob = d.empty(16 * k)
            kern = d.kernel("cache/hashgrid.cl", "lookup_points", self.defines())
            d.run(kern, k, np.int32(k), d.to_device(p), d.to_device(_float4(normals)),
                  d.to_device(_float4(np.broadcast_to(reflectance, (k, 3)))),
                  *self.kernel_args(), ob)
            cl.enqueue_copy(d.queue, out, ob)
        return out[:, :3]


def chain_faces(scene, glossy: bool) -> np.ndarray:
    """The faces a caustic chain can bounce off: mirrors, dielectrics, conductors
    (cl/render/bsdf.h's bsdf_chains), only the smooth ones unless ``glossy``."""
    from ..render.materials import SMOOTH_ALPHA, rough_dielectric

    def smooth(m):
        a = max(float(m.params.get("uroughness", 0) or 0),
                float(m.params.get("vroughness", 0) or 0))
        return m.kind == "mirror" or (m.kind == "dielectric" and not rough_dielectric(m)) or \
            (m.kind == "conductor" and a < SMOOTH_ALPHA)
    chains = np.array([m.kind in ("mirror", "dielectric", "conductor") and (glossy or smooth(m))
                       for m in scene.materials], bool)
    return np.flatnonzero(chains[scene.face_material]) if len(chains) else np.zeros(0, int)


def specular_sphere(ds: DeviceScene, glossy: bool) -> tuple[float, float, float, float] | None:
    """(centre, radius) in device units bounding every face a caustic chain can bounce off
    (mirrors, dielectrics, conductors: cl/render/bsdf.h's bsdf_chains; only the smooth ones
    unless ``glossy``), a little enlarged: a caustic photon's first bounce is on one, so it
    leaves towards this sphere. None where there is none (no caustic)."""
    sc = ds.scene
    faces = chain_faces(sc, glossy)
    if not len(faces):
        return None
    v = ds.accel.to_device_units(sc.vertices[np.unique(sc.faces[faces])])
    lo, hi = v.min(axis=0), v.max(axis=0)
    c = (lo + hi) / 2
    r = float(np.sqrt(((v - c) ** 2).sum(axis=1)).max()) * 1.001 + float(ds.scene_eps)
    return (*(float(x) for x in c), max(r, 1e-30))


def _float4(a) -> np.ndarray:
    a = np.asarray(a, np.float32).reshape(-1, 3)
    out = np.zeros((len(a), 4), np.float32)
    out[:, :3] = a
    return out
