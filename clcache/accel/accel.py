"""Ray-triangle acceleration: builds the BVH on the host, uploads it, and answers ray queries
(``cl/accel/accel.cl``) with the same OpenCL traversal (``cl/accel/traverse.h``) the renderer
uses. render/device_scene.py builds one per scene; tests, benchmarks and the Python API query
it directly."""
from __future__ import annotations

import math
import time

import numpy as np
import pyopencl as cl

from .bvh import build_bvh_triangles
from .bvh8 import collapse
from ..core.device import Device, get_device
from ..core.layouts import TRI_HEADER, TRI_PLANES
from ..scene.model import box, used_vertices
from ..core.errors import UserError


def check_finite_vertices(vertices: np.ndarray, what: str = "mesh") -> None:
    """Raise ValueError naming the first vertex with a NaN or Inf coordinate."""
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise UserError(f"{what}: vertex {i} has a non-finite coordinate {vertices[i].tolist()}")


def stack_size(levels: int) -> int:
    """Traversal stack entries for 8-wide nodes in ``levels`` levels (each visited node
    pushes at most seven: 7 * levels + 1 live entries, plus the seven more a closest-hit push
    writes above its top, cl/accel/traverse.h), rounded to limit recompiles."""
    return max(32, -(-(7 * levels + 8) // 16) * 16)


def ray_pairs(n: int) -> int:
    """Work-items for ``n`` rays: the traversal kernels take two each, interleaved visit by
    visit (cl/accel/traverse.h)."""
    return (n + 1) // 2


def ray_packets(n: int) -> int:
    """Work-items for ``n`` coherent rays: the _coherent kernels take eight each, traced as
    one packet where they are coherent (trace8 in cl/accel/traverse.h)."""
    return (n + 7) // 8


def plane_stride(n: int) -> int:
    """Floats from one plane of ``n`` triangles to the next (triangle_planes)."""
    return (n + 3 + 3) // 4 * 4


def planes_size(n: int) -> int:
    """Floats of triangle_planes' buffer for ``n`` triangles: a 4-float header, 9 planes."""
    return TRI_HEADER + TRI_PLANES * plane_stride(n)


def check_fits(device: Device, n_tri: int, wide_bytes: int | None = None) -> None:
    """ValueError where a mesh's device buffers pass the device's largest allocation: the
    triangle planes (known from the count, so checked before the build) or, once collapsed,
    the nodes; an OpenCL INVALID_BUFFER_SIZE otherwise."""
    cap = device.max_alloc
    need = 4 * planes_size(n_tri)
    if need > cap:
        fit = max(0, (cap // 4 - 4) // 9 - 6)
        raise UserError(f"{n_tri} triangles need {need} bytes of triangle planes, beyond "
                         f"the device's largest allocation ({cap} bytes): at most about "
                         f"{fit} triangles fit")
    if wide_bytes is not None and wide_bytes > cap:
        raise UserError(f"the BVH of {n_tri} triangles needs {wide_bytes} bytes of nodes, "
                         f"beyond the device's largest allocation ({cap} bytes)")


def triangle_planes(tri: np.ndarray) -> np.ndarray:
    """The device's triangle layout (TriPlanes in cl/accel/geometry.h): structure-of-arrays
    planes, so the traversal tests a leaf's triangles with one float4 per coordinate.

    Element 0 holds the plane stride ``np`` and element 1 the triangle count (int32 bits),
    planes start at element 4 and
    plane ``3 * vertex + axis`` holds that coordinate of every slot; ``np >= slots + 3`` with
    zero padding, so a 4-wide load at the last slot stays in the buffer."""
    n = len(tri)
    stride = plane_stride(n)
    buf = np.zeros(planes_size(n), np.float32)
    buf[:2].view(np.int32)[:] = stride, n
    buf[TRI_HEADER:].reshape(TRI_PLANES, stride)[:, :n] = tri.reshape(n, TRI_PLANES).T
    return buf


#: Closest hits in meshes of at most this many triangles skip the BVH: eight rays in lanes
#: test every triangle (BVH_FLAT in cl/accel/traverse.h). That cost grows with the triangles,
#: the BVH's with their log; the bound sits a little past the rays' break-even because whole
#: renders and photon passes also gain from BVH_FLAT's sorted packets (docs/PERF.md:
#: Traversal; scripts/bench_flat.py measures the rays).
FLAT_MAX = 64

#: A mesh whose centre lies more than this many of its extents from the origin is moved
#: to it on the device (float32 keeps ~7 digits of a coordinate, so a 1 m object 1e7 m
#: away had 1 m steps); nearer ones keep their coordinates, and their bits.
RECENTER_AT = 16.0


def scene_origin(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The device's origin in scene coordinates (float64): the centre of the box of the
    vertices the faces use where it is far off (:data:`RECENTER_AT`), else zeros."""
    def far(v):
        lo, hi = box(v)
        centre = 0.5 * (lo + hi)
        return centre if np.max(np.abs(centre)) > RECENTER_AT * np.max(hi - lo) else None

    # every vertex first (cheap); only a box far off is checked again over the used ones (a
    # mask over every face index, far dearer: docs/PERF.md: Scene loading), so that unused
    # vertices cannot pull the origin away from the geometry
    if not faces.size or far(vertices) is None:
        return np.zeros(3)
    centre = far(used_vertices(vertices, faces))
    return np.zeros(3) if centre is None else centre


def unit_scale(lo, hi) -> float:
    """The power of two that brings the largest |coordinate| of the box (lo, hi) into
    [0.5, 1) (1 for an empty or all-zero box).

    Why: the device works in float32, and the triangle test's edge functions and t (products
    of two and three coordinates) and the shading normals' squared lengths (four) overflow
    for meshes a few 1e9 across and underflow below a few 1e-10 (their images were black).
    Scaled by this unit they stay near 1; a power of two scales every float exactly, so a
    mesh renders to the same bits at any size where it rendered before (tested)."""
    m = float(np.max(np.abs(np.concatenate([lo, hi]).astype(np.float64))))
    return 2.0 ** -math.frexp(m)[1] if 0 < m < np.inf else 1.0


class Accel:
    """A triangle mesh in a device BVH.

    ``intersect`` and ``occluded`` take (N,3) origins and directions (any length; ``t`` is in
    units of the direction's length) and run the renderer's traversal kernels: rays in pairs,
    or in ``intersect(..., coherent=True)`` eight neighbours in the arrays at a time as one
    packet where they are coherent (nearly parallel, like a camera's through neighbouring
    pixels), as the renderer traces its camera rays. A mesh of at most :data:`FLAT_MAX`
    triangles (or any, with ``flat=True``; ``flat=False`` never) answers closest hits without
    its BVH, eight rays at a time against every triangle, where that is faster. Every way
    gives the same t for every ray; only an exact tie of two triangles (a ray through a shared
    edge) may name either one.

    On the device the mesh is in *device units*: scene coordinates minus ``origin``
    (:func:`scene_origin`, zero unless the mesh is far from the origin) times ``unit``
    (:func:`unit_scale`); ``tris_host`` and the BVH are in them too, and the queries convert
    rays and distances both ways, so callers see scene units only.
    """

    def __init__(self, vertices, faces, device: Device | None = None, max_leaf: int = 4,
                 bins: int = 16, flat: bool | None = None):
        self.device = device or get_device()
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise UserError(f"vertices and faces must be (V, 3) and (F, 3), got {v.shape} "
                             f"and {f.shape}")
        if f.size and not np.issubdtype(f.dtype, np.integer):
            if not np.array_equal(f, np.round(f)):  # float indices were truncated silently
                raise UserError("faces must hold integer vertex indices")
        f = f.astype(np.int64, copy=False)
        check_finite_vertices(v)
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise UserError(f"faces index vertices outside [0, {len(v)})")
        check_fits(self.device, len(f))
        self.origin = scene_origin(v, f)
        if self.origin.any():
            v = v - self.origin
        t0 = time.perf_counter()
        self.bvh = build_bvh_triangles(v, f, max_leaf=max_leaf, bins=bins)
        self.build_s = time.perf_counter() - t0
        self.prim_order = self.bvh.prim_order.astype(np.int64)
        # the tree of the mesh times a power of two is this tree times it, to the bit (the
        # binned SAH is scale-free), so the unit comes from the root box of the faces used
        root = self.bvh.nodes[0]
        self.unit = unit_scale(root["lo"], root["hi"])
        if self.unit != 1.0:
            for k in ("lo", "hi"):  # in float64: the unit itself may pass float32's range
                self.bvh.nodes[k] = self.bvh.nodes[k].astype(np.float64) * self.unit
        # (F, 3, 3) in slot order, gathered from the vertices already in float32 device
        # units (the same floats as scaling and casting every corner: 1/4 of the traffic)
        self.tris_host = (v * self.unit).astype(np.float32)[f[self.prim_order]]
        planes = triangle_planes(self.tris_host)
        d = self.device
        wide, self.levels = collapse(self.bvh.nodes)
        check_fits(d, len(f), wide.nbytes)
        self.nodes = d.to_device(wide)
        self.tris = d.to_device(planes)
        self.num_triangles = len(f)
        self.flat = len(f) <= FLAT_MAX if flat is None else bool(flat)
        self.defines = {"BVH_STACK": stack_size(self.levels), "BVH_FLAT": int(self.flat)}
        self.nbytes = wide.nbytes + planes.nbytes

    def work_items(self, n: int, coherent: bool = False) -> int:
        """Work-items of a traversal kernel for ``n`` rays (or photon paths): eight each for
        coherent rays (as packets) and in a flat mesh, else two."""
        return ray_packets(n) if coherent or self.flat else ray_pairs(n)

    def pack_rays(self, origins, directions, tmax=np.inf):
        """The kernels' (N, 4) float32 origin and direction rows, in device units: origins
        less ``origin``, they and tmax (in .w) times ``unit``, directions as given (scaled,
        tiny ones would meet make_ray's 1e-30 clamp), so a device t is the caller's times
        ``unit``."""
        dr = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        moved = self.origin.any()  # (then float64 until after the move)
        o = np.asarray(origins, dtype=np.float64 if moved else np.float32).reshape(-1, 3)
        if o.shape != dr.shape:
            raise UserError("origins and directions must have the same shape")
        n = len(o)
        o4 = np.empty((n, 4), np.float32)
        if moved or not 2.0 ** -126 <= self.unit <= 2.0 ** 127:
            o4[:, :3] = self.to_device_units(o)
        else:  # one float32 product by a power of two: the float64 route's bits, 1/4 the work
            np.multiply(o, np.float32(self.unit), out=o4[:, :3])
        o4[:, 3] = np.broadcast_to(np.asarray(tmax, np.float64) * self.unit, (n,))
        d4 = np.zeros((n, 4), np.float32)
        d4[:, :3] = dr
        return o4, d4

    def to_device_units(self, points) -> np.ndarray:
        """Scene points (N, 3) in device units, float64."""
        return (np.asarray(points, np.float64) - self.origin) * self.unit

    def to_scene_units(self, points) -> np.ndarray:
        """Device points (N, 3) back in scene units, float64."""
        return np.asarray(points, np.float64) / self.unit + self.origin

    def scene_t(self, t):
        """Device distances back in the caller's units (inf stays inf)."""
        return (np.asarray(t, np.float64) / self.unit).astype(np.float32)

    def _rays(self, origins, directions, tmax):
        o4, d4 = self.pack_rays(origins, directions, tmax)
        return len(o4), self.device.to_device(o4), self.device.to_device(d4)

    def intersect(self, origins, directions, tmax=np.inf, coherent=False):
        """Closest hit: ``(t, prim)`` with ``t = inf`` and ``prim = -1`` on a miss."""
        n, ob, db = self._rays(origins, directions, tmax)
        d = self.device
        t = np.empty(n, np.float32)
        slot = np.empty(n, np.int32)
        if n:
            tb, sb = d.empty(4 * n), d.empty(4 * n)
            name = "intersect_coherent" if coherent else "intersect_rays"
            k = d.kernel("accel/accel.cl", name, self.defines)
            d.run(k, self.work_items(n, coherent), ob, db, self.nodes, self.tris, tb, sb, np.int32(n))
            cl.enqueue_copy(d.queue, t, tb)
            cl.enqueue_copy(d.queue, slot, sb)
        lookup = np.append(self.prim_order, -1)  # slot -1 (miss) reads the appended -1
        return self.scene_t(t), lookup[slot]

    def occluded(self, origins, directions, tmax=np.inf):
        """Any hit within ``(0, tmax)``: a bool per ray."""
        n, ob, db = self._rays(origins, directions, tmax)
        d = self.device
        out = np.empty(n, np.uint8)
        if n:
            buf = d.empty(n)
            k = d.kernel("accel/accel.cl", "occluded_rays", self.defines)
            d.run(k, self.work_items(n), ob, db, self.nodes, self.tris, buf, np.int32(n))
            cl.enqueue_copy(d.queue, out, buf)
        return out.astype(bool)
