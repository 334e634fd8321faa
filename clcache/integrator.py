"""The wavefront path tracer's host side: uploads a scene and sequences the kernels of
``cl/wavefront.cl`` wave by wave.

A wave is a block of (pixel, sample) pairs small enough to bound the paths in flight
(``max_paths``, 2^20 by default): either all pixels for several samples, or a range of pixels
for one sample. Per bounce the host reads back two queue counters (8 bytes), so launches are
sized to the live paths and dead paths cost nothing.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
import pyopencl as cl
import pyopencl.cltypes as clt

from .accel import Accel
from .device import Device, get_device
from .film import Film
from .lights import build_light_table
from .materials import material_defines, pack_materials
from .textures import pack_textures
from .scene.model import Scene

DEFAULT_MAX_PATHS = 1 << 20
SMALL_GRID = 1 << 16  # PoCL compiles a second work-group function from this launch size on
# compile_kernels builds its cache with at most this many photons: by then the build's launches
# that grow with the photon count (ray pairs, slots, stored photons) have reached SMALL_GRID
WARM_PHOTONS = 1 << 17
_COUNTERS_ZERO = np.array([0, 0, np.iinfo(np.int32).max], np.int32)  # shade's queue counters


def check_int(name: str, value, lo: int, hi: int | None = None) -> int:
    """Validate an integer parameter; the message names it and its valid range."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo or \
            (hi is not None and value > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be an integer {rng}, got {value!r}")
    return int(value)


#: The kernels index a pixel's samples with a 32-bit int (generate's s0 and i / npix).
MAX_SAMPLE = (1 << 31) - 1


@dataclass
class RenderSettings:
    spp: int
    max_depth: int
    resolution: tuple[int, int]
    seed: int = 0

    def validate(self) -> "RenderSettings":
        check_int("spp", self.spp, 1, MAX_SAMPLE)
        check_int("max_depth", self.max_depth, 0)
        w, h = self.resolution
        check_int("resolution width", w, 1, 1 << 15)
        check_int("resolution height", h, 1, 1 << 15)
        check_int("seed", self.seed, 0, (1 << 63) - 1)
        return self


def screen_scale(fov_deg: float, width: int, height: int) -> tuple[float, float]:
    """Half extents of the screen window at unit distance (pbrt: fov spans the shorter axis)."""
    t = math.tan(math.radians(fov_deg) / 2)
    aspect = width / height
    return (t * aspect, t) if aspect >= 1 else (t, t / aspect)


#: The path state Renderer._alloc makes, bytes a path in flight: ray origin and direction,
#: throughput, radiance and hit (a float4 each), the RNG state (ulong), two queues and the
#: shadow queue (int each), the shadow ray's origin, direction and contribution (float4s),
#: and the wave's compensated pixel sums (two float4s; at most one pixel a path).
PATH_BUFFERS = {"ray_o": 16, "ray_d": 16, "beta": 16, "L": 16, "hit": 16, "rng": 8,
                "queue_a": 4, "queue_b": 4, "shadow_queue": 4, "shadow_o": 16,
                "shadow_d": 16, "shadow_c": 16, "wave_out": 32}
PATH_BYTES = sum(PATH_BUFFERS.values())


class Renderer:
    """A scene on a device, ready to render any number of times."""

    def __init__(self, scene: Scene, device: Device | None = None,
                 max_paths: int = DEFAULT_MAX_PATHS, debug_nan: bool = False):
        scene.check()
        self.scene = scene
        self.device = d = device or get_device()
        self.max_paths = check_int("max_paths", max_paths, 1, 1 << 26)
        self.timings: dict[str, float] = {}
        t0 = time.perf_counter()
        self.accel = Accel(scene.vertices, scene.faces, d)
        self.timings["bvh"] = time.perf_counter() - t0
        order = self.accel.prim_order
        info = np.stack([scene.face_material[order], scene.face_emitter[order]], axis=1)
        self.tri_info = d.to_device(info.astype(np.int32))
        self.materials = d.to_device(pack_materials(scene))
        records, texels, tex_defines = pack_textures(scene)
        self.tex_records, self.texels = d.to_device(records), d.to_device(texels)
        mat_defines = material_defines(scene)
        attr_defines = self._upload_vertex_attributes(
            order, bool(tex_defines) or "MAT_ANISOTROPIC" in mat_defines)
        self.lights = build_light_table(scene, order, self.accel.tris_host[:, :, :3])
        self.emitters = d.to_device(self.lights.emitters)
        self.light_rec = d.to_device(self.lights.records)
        self.light_cdf = d.to_device(self.lights.cdf)
        rough = sorted({m.name for m in scene.materials if m.kind == "dielectric" and
                        float(m.params.get("roughness", 0) or 0) > 0})
        if rough:
            scene.warnings.append("rough dielectrics rendered as smooth glass (roughness not "
                                  f"modelled): {', '.join(rough)}")
        if self.lights.count == 0:
            scene.warnings.append("the scene has no emitter with positive power: "
                                  "the image will be black")
        self.defines = {**self.accel.defines, **mat_defines, **tex_defines,
                        **attr_defines, "DEBUG_NAN": int(debug_nan)}
        self.nan_report: str | None = None  # debug_nan: first non-finite path found
        # the device's coordinates are the scene's less accel.origin times accel.unit (a
        # power of two, see clcache/accel.py): bounds, extent and scene_eps are in them
        self.bounds = tuple(self.accel.to_device_units(b) for b in scene.bounds())
        self.extent = float(np.max(self.bounds[1] - self.bounds[0]))
        self.scene_eps = np.float32(max(self.extent, 1e-30) * 2.0 ** -16)
        self._buffers_for = 0
        self._kernels: dict = {}
        t0 = time.perf_counter()
        for k in ("generate", "extend", "shade", "shadow", "accumulate"):
            self._k(k)
        self.timings["build_kernels"] = time.perf_counter() - t0

    def _upload_vertex_attributes(self, order: np.ndarray, uses_uv: bool) -> dict:
        """Per-slot uv (only if ``uses_uv``: textures or anisotropic lobes) and shading normals
        (only if the scene has any), as cl/surface.h reads them; a 16-byte dummy otherwise."""
        sc, d = self.scene, self.device
        f = sc.faces[order]
        has_uv = sc.uv is not None and uses_uv
        has_n = sc.normals is not None and bool(np.any(sc.normals))
        uv = np.zeros((len(f) if has_uv else 0, 2, 4), np.float32)
        if has_uv:
            t = sc.uv[f]                                   # (F, 3, 2)
            uv[:, 0, :2], uv[:, 0, 2:], uv[:, 1, :2] = t[:, 0], t[:, 1], t[:, 2]
        nrm = np.zeros((len(f) if has_n else 0, 3, 4), np.float32)
        if has_n:
            nrm[:, :, :3] = sc.normals[f]
        self.tri_uv = d.to_device(uv.reshape(-1, 4) if has_uv else np.zeros((1, 4), np.float32))
        self.tri_n = d.to_device(nrm.reshape(-1, 4) if has_n else np.zeros((1, 4), np.float32))
        return {"HAS_UV": int(has_uv), "HAS_NORMALS": int(has_n)}

    def scene_args(self) -> list:
        """The kernels' scene arguments after tris/tri_info, in cl/surface.h's SceneData order."""
        return [self.tri_uv, self.tri_n, self.materials, self.tex_records, self.texels]

    @property
    def features(self) -> list[str]:
        """Scene features compiled into the kernels (material kinds, textures, vertex
        attributes, BVH_FLAT for a mesh traced without its BVH)."""
        return sorted(k for k, v in self.defines.items()
                      if k.startswith(("MAT_", "TEX_", "HAS_", "BVH_FLAT")) and v)

    def _k(self, name: str, cache=None) -> cl.Kernel:
        """The wavefront kernel ``name``, the build that reads ``cache`` if one is given
        (memoised here: the stage launchers ask for it at every launch)."""
        extra = cache.define_key if cache else ()
        k = self._kernels.get((name, extra))
        if k is None:
            k = self._kernels[(name, extra)] = self.device.kernel(
                "wavefront.cl", name, {**self.defines, **dict(extra)})
        return k

    def build_cache(self, settings, seed: int = 0):
        """Trace and sort the photon cache for this scene (see clcache/cache.py)."""
        from .cache import PhotonCache
        return PhotonCache(self, settings, seed)

    def _alloc(self, n: int) -> None:
        if self._buffers_for >= n:
            return
        d = self.device
        widest = max(PATH_BUFFERS.values())
        if PATH_BYTES * n > d.global_mem or widest * n > d.max_alloc:
            fit = max(1, min(d.global_mem // PATH_BYTES, d.max_alloc // widest))
            raise ValueError(f"max_paths {self.max_paths}: a wave of {n} paths needs "
                             f"{PATH_BYTES * n} bytes of path state ({PATH_BYTES} a path, "
                             f"{widest} of them in one buffer), beyond this device (global "
                             f"memory {d.global_mem} bytes, largest allocation {d.max_alloc} "
                             f"bytes): use max_paths <= {fit}")
        for name, size in PATH_BUFFERS.items():
            setattr(self, name, d.empty(size * n))
        self.queues = [self.queue_a, self.queue_b]
        self.counters = d.empty(12)
        self._buffers_for = n

    def waves(self, spp: int, npix: int):
        """(p0, npix_wave, s0, ns) blocks in sample-major order, each <= max_paths paths."""
        m = self.max_paths
        if npix <= m:
            per = max(1, m // npix)
            for s0 in range(0, spp, per):
                yield 0, npix, s0, min(per, spp - s0)
        else:
            for s0 in range(spp):
                for p0 in range(0, npix, m):
                    yield p0, min(m, npix - p0), s0, 1

    # One launcher per stage: render() and compile_kernels() pass the same arguments. Each
    # takes the work-items to launch (g) apart from the count of paths or rays (n) the kernel
    # serves, so compile_kernels can launch any shape over nothing.
    def _generate(self, g, n, w, h, p0, nw, s0, seed, cols, screen):
        self.device.run(self._k("generate"), g, np.int32(w), np.int32(h), np.int32(p0),
                        np.int32(nw), np.int32(s0), np.int32(n), np.uint64(seed), *cols, screen,
                        self.ray_o, self.ray_d, self.beta, self.L, self.rng, self.queues[0])

    def _extend(self, g, qin, n, coherent=False):
        self.device.run(self._k("extend_coherent" if coherent else "extend"), g, qin,
                        np.int32(n), self.ray_o, self.ray_d, self.accel.nodes,
                        self.accel.tris, self.hit)

    def _shade(self, g, qin, n, depth, max_depth, qout, cache=None):
        """The path tracer's shade, or the cache's build where ``cache`` is read; the queue
        counters are zeroed first."""
        cl.enqueue_copy(self.device.queue, self.counters, _COUNTERS_ZERO)
        self.device.run(self._k("shade", cache), g, qin, np.int32(n), np.int32(depth),
                        np.int32(max_depth), self.scene_eps, self.accel.tris, self.tri_info,
                        *self.scene_args(), self.emitters, self.light_rec, self.light_cdf,
                        np.int32(self.lights.count), self.hit, self.ray_o, self.ray_d,
                        self.beta, self.L, self.rng, qout, self.counters, self.shadow_o,
                        self.shadow_d, self.shadow_c, self.shadow_queue,
                        *(cache.kernel_args() if cache else []))

    def _shadow(self, g, n):
        self.device.run(self._k("shadow"), g, self.shadow_queue, np.int32(n), self.shadow_o,
                        self.shadow_d, self.shadow_c, self.accel.nodes, self.accel.tris, self.L)

    def _accumulate(self, g, nw, ns):
        self.device.run(self._k("accumulate"), g, np.int32(nw), np.int32(ns), self.L,
                        self.wave_out)

    def compile_kernels(self, settings: RenderSettings, cache_settings=None,
                        seed: int = 0) -> float:
        """Have the device compile every kernel that building a cache with ``cache_settings``
        (None: no cache) and rendering ``settings`` will launch, so that neither their timings
        nor the progress bar's estimate include compiling; returns the seconds it took.

        Why: PoCL compiles a kernel's work-group function at its first launch with a given
        local size, and again at its first launch of >= 2^16 work-items (SMALL_GRID; measured:
        65,280 no, 65,536 yes), which costs seconds the first time a scene's feature set is
        rendered (PoCL's disk cache serves later processes). The cache is built once with at
        most WARM_PHOTONS photons whenever ``cache_settings`` are given, read by the render or
        not (the CLI builds one for --aov cache and --export-photons alone), with the same
        launch shapes as the real build up to there and the same -D options, so its shade
        build compiles too where the render reads the cache; each render stage is launched
        over no paths, once below and once at SMALL_GRID where the render's waves reach it
        (~1 ms a launch)."""
        t0 = time.perf_counter()
        s = settings.validate()
        cache = None
        if cache_settings is not None:
            cache = self.build_cache(replace(cache_settings, photons=min(
                cache_settings.photons, WARM_PHOTONS)), seed)
        w, h = s.resolution
        n = min(self.max_paths, w * h * s.spp)  # the largest wave
        self._alloc(n)
        q, cols = self.queues[0], [clt.make_float4(0, 0, 0, 0)] * 4
        for g in sorted({1, min(n, SMALL_GRID)}):
            self._generate(g, 0, w, h, 0, 1, 0, 0, cols, clt.make_float2(1, 1))
            self._extend(min(self.accel.work_items(n), g), q, 0)
            self._extend(min(self.accel.work_items(n, True), g), q, 0, coherent=True)
            self._shade(g, q, 0, 0, s.max_depth, self.queues[1])
            if cache is not None and cache.settings.read_by(s.max_depth):
                self._shade(g, q, 0, 0, s.max_depth, self.queues[1], cache)
            self._shadow(min(self.accel.work_items(n), g), 0)
            self._accumulate(min(w * h, g), 0, 1)
        self.device.queue.finish()
        return time.perf_counter() - t0

    def render(self, settings: RenderSettings, film: Film | None = None, progress=None,
               sample_offset: int = 0, cache=None) -> Film:
        """Render ``settings.spp`` samples per pixel into ``film`` (a new one by default).

        ``sample_offset`` starts the sample indices later, so successive calls continue one
        progressive render. ``progress(done_paths, total_paths)`` is called after each wave;
        the film is complete for every wave that finished, so an interrupt loses only the
        wave in flight. ``cache`` (a PhotonCache) is read at its cut-off depth; one whose
        cut-off is >= max_depth could never be read, so it is not used at all.
        """
        s = settings.validate()
        w, h = s.resolution
        check_int("sample_offset", sample_offset, 0, MAX_SAMPLE - s.spp)
        if film is not None and (film.width, film.height) != (w, h):
            raise ValueError(f"the film is {film.width}x{film.height}, the settings' "
                             f"resolution {w}x{h}")
        film = film or Film(w, h)
        npix = w * h
        q = self.device.queue
        self._alloc(min(self.max_paths, npix * s.spp))
        cam = self.scene.camera.to_world.copy()
        cam[:3, 3] = self.accel.to_device_units(cam[:3, 3])
        cam = cam.astype(np.float32)
        sx, sy = screen_scale(self.scene.camera.fov, w, h)
        cols = [clt.make_float4(*cam[:3, c], 0.0) for c in range(4)]
        screen = clt.make_float2(sx, sy)
        counts = np.zeros(3, np.int32)
        total, done = npix * s.spp, 0
        if cache is not None and cache.accel is not self.accel:  # its photons lie elsewhere
            raise ValueError(f"the cache was built for another renderer's scene, not "
                             f"{self.scene.name!r}: build it with this renderer's build_cache")
        if cache is not None and not cache.settings.read_by(s.max_depth):
            cache = None
        for p0, nw, s0, ns in self.waves(s.spp, npix):
            n = nw * ns
            self._generate(n, n, w, h, p0, nw, s0 + sample_offset, s.seed, cols, screen)
            active, cur = n, 0
            for depth in range(s.max_depth + 1):
                if active == 0:
                    break
                qin, qout = self.queues[cur], self.queues[1 - cur]
                camera = depth == 0  # coherent rays: packets of eight (cl/traverse.h)
                self._extend(self.accel.work_items(active, camera), qin, active, camera)
                at_cache = cache is not None and depth >= cache.settings.cutoff
                self._shade(active, qin, active, depth, s.max_depth, qout,
                            cache if at_cache else None)
                cl.enqueue_copy(q, counts, self.counters)
                active, nshadow = int(counts[0]), int(counts[1])
                if counts[2] != _COUNTERS_ZERO[2] and self.nan_report is None:
                    pix, smp = p0 + int(counts[2]) % nw, s0 + int(counts[2]) // nw
                    self.nan_report = (f"non-finite path throughput or radiance at pixel "
                                       f"({pix % w}, {pix // w}), sample {smp}, bounce {depth}")
                self._shadow(self.accel.work_items(nshadow), nshadow)
                cur = 1 - cur
            self._accumulate(nw, nw, ns)
            out = np.empty((nw, 2, 4), np.float32)
            cl.enqueue_copy(q, out, self.wave_out)
            film.add(p0, out[:, 0].astype(np.float64) + out[:, 1], ns)
            done += n
            if progress:
                progress(done, total)
        return film
