"""The wavefront path tracer's host side: sequences the kernels of ``cl/render/wavefront.cl``
wave by wave over a DeviceScene. Built by clcache/pipeline.py (or directly, for plain path
tracing).

A wave is a block of (pixel, sample) pairs small enough to bound the paths in flight
(``max_paths``, 2^20 by default): either all pixels for several samples, or a range of pixels
for one sample. Per bounce the host reads back two queue counters (8 bytes), so launches are
sized to the live paths and dead paths cost nothing.
"""
from __future__ import annotations

import time

import numpy as np
import pyopencl as cl
import pyopencl.cltypes as clt

from ..core.checks import check_int
from ..core.layouts import ARG_GROUPS
from .device_scene import DeviceScene
from .film import Film
from .filters import filter_defines, splat_margin
from ..scene.model import screen_scale
from .settings import MAX_SAMPLE, RenderSettings, Roulette, reads_cache
from ..core.errors import UserError

DEFAULT_MAX_PATHS = 1 << 20
SMALL_GRID = 1 << 16  # PoCL compiles a second work-group function from this launch size on
_COUNTERS_ZERO = np.array([0, 0, np.iinfo(np.int32).max], np.int32)  # shade's queue counters

#: The path state Renderer._alloc makes, bytes a path in flight: ray origin and direction,
#: throughput, radiance and hit (a float4 each), the RNG state (ulong), two queues and the
#: shadow queue (int each), the shadow ray's origin, direction and contribution (float4s),
#: the wave's compensated pixel sums (three float4s; one pixel a path, and the margin a
#: splatting filter reaches, allocated apart), and where in its pixel a sample lies (float2:
#: what a splatting filter weighs it by, cl/render/film.cl).
PATH_BUFFERS = {"ray_o": 16, "ray_d": 16, "beta": 16, "L": 16, "hit": 16, "rng": 8,
                "queue_a": 4, "queue_b": 4, "shadow_queue": 4, "shadow_o": 16,
                "shadow_d": 16, "shadow_c": 16, "wave_out": 48, "jitter": 8}
PATH_BYTES = sum(PATH_BUFFERS.values())


def caustic_chain(caustic) -> str | bool:
    """The chain rule a render reading ``caustic`` compiles into every shade build: "glossy"
    (chains by glossy lobes too), "delta", or False without a caustic cache."""
    if caustic is None:
        return False
    return "glossy" if caustic.settings.caustic_glossy else "delta"


class Renderer:
    """The wavefront path tracer over one scene on a device, ready to render any number of
    times; it reads a photon cache (clcache/cache) at the cut-off where it is given one."""

    def __init__(self, dscene: DeviceScene, max_paths: int = DEFAULT_MAX_PATHS,
                 roulette: Roulette = Roulette()):
        self.dscene = ds = dscene
        self._defines = {**ds.defines, **roulette.defines(),
                         **filter_defines(ds.scene.pixel_filter),
                         **({"THIN_LENS": 1} if ds.scene.camera.lens_radius > 0 else {})}
        self.scene, self.device, self.accel = ds.scene, ds.device, ds.accel
        self.max_paths = check_int("max_paths", max_paths, 1, 1 << 26)
        self.nan_report: str | None = None  # DEBUG_NAN kernels: first non-finite path found
        self.dropped_samples = 0  # samples whose radiance left float32's range (film.cl)
        self._buffers_for = 0
        self._kernels: dict = {}
        t0 = time.perf_counter()
        for k in ("generate", "extend", "shade", "shadow") + \
                (("skip_masked",) if "MAT_MASK" in self._defines else ()):
            self._k(k)
        self._film_kernel = self.device.kernel("render/film.cl", "accumulate",
                                               filter_defines(ds.scene.pixel_filter))
        self.build_kernels_s = time.perf_counter() - t0

    def _k(self, name: str, cache=None, chain: bool = False) -> cl.Kernel:
        """The wavefront kernel ``name``, the build that reads ``cache`` if one is given, and
        leaves out emission behind a caustic hit's delta chain where ``chain`` (a render that
        reads a caustic cache: every build of its shade); memoised here: the stage launchers
        ask for it at every launch."""
        extra = (cache.define_key if cache else ()) + \
            ((("CAUSTIC_CHAIN", 1), ("CAUSTIC_GLOSSY", int(chain == "glossy"))) if chain else ())
        k = self._kernels.get((name, extra))
        if k is None:
            k = self._kernels[(name, extra)] = self.device.kernel(
                "render/wavefront.cl", name, {**self._defines, **dict(extra)})
        return k

    def _alloc(self, n: int) -> None:
        if self._buffers_for >= n:
            return
        d = self.device
        widest = max(PATH_BUFFERS.values())
        if PATH_BYTES * n > d.global_mem or widest * n > d.max_alloc:
            fit = max(1, min(d.global_mem // PATH_BYTES, d.max_alloc // widest))
            raise UserError(f"max_paths {self.max_paths}: a wave of {n} paths needs "
                             f"{PATH_BYTES * n} bytes of path state ({PATH_BYTES} a path, "
                             f"{widest} of them in one buffer), beyond this device (global "
                             f"memory {d.global_mem} bytes, largest allocation {d.max_alloc} "
                             f"bytes): use max_paths <= {fit}")
        splat = "FILTER_SPLAT" in self._defines
        for name, size in PATH_BUFFERS.items():
            if name != "jitter" or splat:  # (counted either way: PATH_BYTES bounds)
                setattr(self, name, d.empty(size * n))
        self.path_args = [getattr(self, name) for name, _ in ARG_GROUPS["PATH"]]
        self.shadow_args = [getattr(self, name) for name, _ in ARG_GROUPS["SHADOW"]]
        self.queues = [self.queue_a, self.queue_b]
        self.counters = d.empty(12)
        self._jitter = [self.jitter] if splat else []
        self._buffers_for = self._out_for = n

    def _wave_out(self, nout: int):
        """The accumulate output of ``nout`` pixels (a wave's, and its splats' margin)."""
        if nout > self._out_for:
            self.wave_out = self.device.empty(PATH_BUFFERS["wave_out"] * nout)
            self._out_for = nout
        return self.wave_out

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
                        *self.path_args, self.queues[0], *self._jitter)

    def _extend(self, g, qin, n, coherent=False):
        self.device.run(self._k("extend_coherent" if coherent else "extend"), g, qin,
                        np.int32(n), self.ray_o, self.ray_d, self.accel.nodes,
                        self.accel.tris, self.hit)
        if "MAT_MASK" in self._defines:  # alpha masks: past the holes the hits fall in
            ds = self.dscene
            self.device.run(self._k("skip_masked"), max(n, 1), qin, np.int32(n),
                            ds.scene_eps, *ds.args("SCENE"), self.accel.nodes, self.ray_o,
                            self.ray_d, self.hit, self.rng)

    def _shade(self, g, qin, n, depth, max_depth, qout, cache=None, chain=False):
        """The path tracer's shade, or the cache's build where ``cache`` is read; the queue
        counters are zeroed first."""
        ds = self.dscene
        cl.enqueue_copy(self.device.queue, self.counters, _COUNTERS_ZERO)
        self.device.run(self._k("shade", cache, chain), g, qin, np.int32(n), np.int32(depth),
                        np.int32(max_depth), ds.scene_eps, *ds.args("SCENE"), ds.emitters,
                        *ds.args("LIGHTS"), self.hit, *self.path_args, qout, self.counters,
                        *self.shadow_args, self.shadow_queue,
                        *(cache.kernel_args() if cache else []))

    def _shadow(self, g, n):
        if "MAT_PASS_THROUGH" in self._defines:  # it reads the materials of what it meets
            ds = self.dscene
            self.device.run(self._k("shadow"), g, self.shadow_queue, np.int32(n),
                            *self.shadow_args, self.accel.nodes, self.L, ds.scene_eps,
                            *ds.args("SCENE"))
        else:
            self.device.run(self._k("shadow"), g, self.shadow_queue, np.int32(n),
                            *self.shadow_args, self.accel.nodes, self.accel.tris, self.L)

    def _accumulate(self, g, w, h, p0, nw, ns, o0, nout):
        self.device.run(self._film_kernel, g, np.int32(w), np.int32(h), np.int32(p0),
                        np.int32(nw), np.int32(ns), np.int32(o0), np.int32(nout), self.L,
                        self._wave_out(nout), *self._jitter)

    def compile_kernels(self, settings: RenderSettings, cache=None, caustic=None) -> float:
        """Have the device compile every kernel that rendering ``settings`` (reading
        ``cache``, if given and read at that depth) will launch, so that neither its timings
        nor the progress bar's estimate include compiling; returns the seconds it took.

        Why: PoCL compiles a kernel's work-group function at its first launch with a given
        local size, and again at its first launch of >= 2^16 work-items (SMALL_GRID), which
        is slow the first time a scene's feature set is rendered (PoCL's disk cache serves
        later processes). Each stage is launched over no paths, once below and once at
        SMALL_GRID where the render's waves reach it, which is cheap (docs/PERF.md: Device and
        kernels build)."""
        t0 = time.perf_counter()
        s = settings.validate()
        w, h = s.resolution
        n = min(self.max_paths, w * h * s.spp)  # the largest wave
        self._alloc(n)
        q, cols = self.queues[0], [clt.make_float4(0, 0, 0, 0)] * 4
        for g in sorted({1, min(n, SMALL_GRID)}):
            self._generate(g, 0, w, h, 0, 1, 0, 0, cols, clt.make_float2(1, 1))
            self._extend(min(self.accel.work_items(n), g), q, 0)
            self._extend(min(self.accel.work_items(n, True), g), q, 0, coherent=True)
            chain = caustic_chain(caustic)
            self._shade(g, q, 0, 0, s.max_depth, self.queues[1], caustic, chain)
            if cache is not None and reads_cache(cache.cutoff, s.max_depth):
                self._shade(g, q, 0, 0, s.max_depth, self.queues[1], cache, chain)
            self._shadow(min(self.accel.work_items(n), g), 0)
            self._accumulate(min(w * h, g), w, h, 0, 0, 1, 0, 0)
        self.device.queue.finish()
        return time.perf_counter() - t0

    def render(self, settings: RenderSettings, film: Film | None = None, progress=None,
               sample_offset: int = 0, cache=None, pixels: tuple[int, int] | None = None,
               caustic=None) -> Film:
        """Render ``settings.spp`` samples per pixel into ``film`` (a new one by default).

        ``sample_offset`` starts the sample indices later, so successive calls continue one
        progressive render. ``progress(done_paths, total_paths)`` is called after each wave;
        the film is complete for every wave that finished, so an interrupt loses only the
        wave in flight. ``cache`` (a PhotonCache of this scene) is read at its cut-off depth;
        one that a render of this depth does not read (:func:`reads_cache`) is not used.
        ``caustic`` (a caustic PhotonCache of this scene) is read at every diffuse hit below
        the cut-off (at every depth without ``cache``).
        ``pixels``: only the pixels ``a <= i < b`` (row-major), a band of a larger job.
        """
        s = settings.validate()
        w, h = s.resolution
        check_int("sample_offset", sample_offset, 0, MAX_SAMPLE - s.spp)
        if film is not None and (film.width, film.height) != (w, h):
            raise UserError(f"the film is {film.width}x{film.height}, the settings' "
                             f"resolution {w}x{h}")
        film = film or Film(w, h)
        first, end = pixels or (0, w * h)
        if not 0 <= first < end <= w * h:
            raise UserError(f"pixels {pixels}: not a range of the {w * h} pixels")
        npix = end - first
        q = self.device.queue
        self._alloc(min(self.max_paths, npix * s.spp))
        cam = self.scene.camera.to_world.copy()
        cam[:3, 3] = self.accel.to_device_units(cam[:3, 3])
        cam = cam.astype(np.float32)
        sx, sy = screen_scale(self.scene.camera.fov, w, h, self.scene.camera.fov_axis)
        # w: the thin lens's radius and focal distance, in device units (0: a pinhole)
        lens = self.scene.camera
        ws = [lens.lens_radius * self.accel.unit, lens.focal_distance * self.accel.unit, 0, 0]
        cols = [clt.make_float4(*cam[:3, c], ws[c]) for c in range(4)]
        screen = clt.make_float2(sx, sy)
        counts = np.zeros(3, np.int32)
        total, done = npix * s.spp, 0
        for c in (cache, caustic):
            if c is not None and c.dscene is not self.dscene:  # its photons lie elsewhere
                raise UserError(f"the cache was built for another scene on the device, not "
                                 f"this renderer's ({self.scene.name!r}): build it from the "
                                 f"same Pipeline (or DeviceScene)")
        if caustic is not None and not caustic.caustic:
            raise UserError("caustic: a caustic cache is needed (PhotonCache(caustic=True))")
        if cache is not None and not reads_cache(cache.cutoff, s.max_depth):
            cache = None
        reach = splat_margin(self.scene.pixel_filter, w)
        for p0, nw, s0, ns in self.waves(s.spp, npix):
            p0 += first
            n = nw * ns
            self._generate(n, n, w, h, p0, nw, s0 + sample_offset, s.seed, cols, screen)
            active, cur = n, 0
            for depth in range(s.max_depth + 1):
                if active == 0:
                    break
                qin, qout = self.queues[cur], self.queues[1 - cur]
                camera = depth == 0  # coherent rays: packets of eight (cl/accel/traverse.h)
                self._extend(self.accel.work_items(active, camera), qin, active, camera)
                at_cache = cache is not None and depth >= cache.cutoff
                self._shade(active, qin, active, depth, s.max_depth, qout,
                            cache if at_cache else caustic, caustic_chain(caustic))
                cl.enqueue_copy(q, counts, self.counters)
                active, nshadow = int(counts[0]), int(counts[1])
                if counts[2] != _COUNTERS_ZERO[2] and self.nan_report is None:
                    pix, smp = p0 + int(counts[2]) % nw, s0 + int(counts[2]) // nw
                    self.nan_report = (f"non-finite path throughput or radiance at pixel "
                                       f"({pix % w}, {pix // w}), sample {smp}, bounce {depth}")
                self._shadow(self.accel.work_items(nshadow), nshadow)
                cur = 1 - cur
            o0, o1 = max(0, p0 - reach), min(w * h, p0 + nw + reach)
            self._accumulate(o1 - o0, w, h, p0, nw, ns, o0, o1 - o0)
            out = np.empty((o1 - o0, 3, 4), np.float32)
            cl.enqueue_copy(q, out, self.wave_out)
            sums = out[:, 0].astype(np.float64) + out[:, 1]
            film.add(o0, sums[:, :3], sums[:, 3], (p0, p0 + nw), ns)
            self.dropped_samples += int(out[:, 2, 0].sum())
            done += n
            if progress:
                progress(done, total)
        return film
