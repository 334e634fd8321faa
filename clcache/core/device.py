"""OpenCL device selection and the one program-build path every kernel goes through: every
stage that launches kernels (accel, render, cache) gets its :class:`Device` from here.

Sources under ``cl/`` are assembled on the host: ``#include "x.h"`` lines are inlined (once
each) with ``#line`` markers, so a build error names the real ``cl/`` file and line, and the
full text, which is what PoCL's and pyopencl's binary caches hash, changes whenever any header
does. Scene features arrive as ``-D`` options, so a scene compiles only the code it uses.

Every program is built with ``-cl-denorms-are-zero``: float buffers keep integer fields (node
references and counts, the triangle planes' header), which read as float are denormals, and
the hidden fourth lane of float3 arithmetic can take x86's slow denormal path (docs/PERF.md:
Device and kernels build). Values below 1.2e-38 are far below anything the renderer
resolves. ``-DWG_SIZE`` passes the launch's work-group size to kernels that scan within a
work-group.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyopencl as cl
import pyopencl.tools as cltools

from . import layouts
from .errors import UserError

ENV_DEVICE = "CLCACHE_DEVICE"
#: Work-group size of every launch; kernels that compact queues per work-group size their
#: local arrays by it (WG_SIZE) and require it (reqd_work_group_size).
DEFAULT_LOCAL = 64
BUILD_OPTIONS = ["-cl-denorms-are-zero", f"-DWG_SIZE={DEFAULT_LOCAL}"]
INSTALL_HINT = ("no OpenCL platform found: install PoCL's CPU driver with "
                "`pip install \"pyopencl[pocl]\"` (or a vendor OpenCL driver)")


class DeviceError(UserError):
    """A device could not be found or selected; the message says what to do."""


class KernelBuildError(RuntimeError):
    """An OpenCL program failed to build; the message carries the build log."""


def cl_dir() -> Path:
    """Directory of the kernel sources: ``clcache/cl`` in an installed package (package data
    ``clcache.cl``), else ``cl/`` beside the package in a source or editable checkout."""
    pkg = Path(__file__).resolve().parent.parent
    installed = pkg / "cl"
    return installed if (installed / "render" / "wavefront.cl").exists() else pkg.parent / "cl"


def _all_devices() -> list[tuple[int, int, cl.Device]]:
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        platforms = []
    out = []
    for pi, p in enumerate(platforms):
        try:
            devs = p.get_devices()
        except cl.Error:
            devs = []
        out.extend((pi, di, d) for di, d in enumerate(devs))
    return out


#: What a PoCL too old for the CPU says ("unknown target CPU 'generic'": its LLVM has no model
#: of it, e.g. pyopencl's bundled PoCL 3.0 with LLVM 14 on AMD Zen 5), and what helps.
CPU_HINT = ("install a PoCL that knows this CPU, e.g. Debian's `apt-get install "
            "pocl-opencl-icd` (it is then found first), or name another device with --device "
            "or $CLCACHE_DEVICE")
_PROBE = "__kernel void probe(__global int *a) { a[get_global_id(0)] = 1; }"
_probed: dict = {}


def _build_failure(d: cl.Device) -> str | None:
    """None if ``d`` builds a trivial kernel, else the first line of why not (memoised)."""
    key = d.int_ptr
    if key not in _probed:
        try:
            cl.Program(cl.Context([d]), _PROBE).build()
            _probed[key] = None
        except cl.Error as e:
            lines = [ln.strip() for ln in str(e).splitlines() if "error" in ln.lower()]
            _probed[key] = (lines[-1] if lines else str(e).splitlines()[0])[:200]
    return _probed[key]


def list_devices() -> list[str]:
    """One line per device: ``platform:device  platform name / device name``."""
    return [f"{pi}:{di}  {d.platform.name} / {d.name} ({cl.device_type.to_string(d.type)})"
            for pi, di, d in _all_devices()]


def select_device(spec: str | None = None) -> cl.Device:
    """Pick a device by ``P:D`` index, ``P`` index, or a case-insensitive name substring.

    ``None`` means the ``CLCACHE_DEVICE`` environment variable, else the PoCL CPU device,
    else the first device found.
    """
    spec = spec if spec is not None else os.environ.get(ENV_DEVICE) or None
    devices = _all_devices()
    if not devices:
        raise DeviceError(INSTALL_HINT)
    if spec is None:
        pocl = [d for _, _, d in devices
                if "portable computing language" in d.platform.name.lower() and
                d.type & cl.device_type.CPU]
        failures = []
        for d in pocl:  # the first that compiles: a PoCL whose LLVM is older than the CPU fails
            why = _build_failure(d)
            if why is None:
                return d
            failures.append(f"{d.platform.name} / {d.name}: {why}")
        if failures:
            raise DeviceError(f"no PoCL CPU device here compiles a kernel ({'; '.join(failures)})"
                              f": {CPU_HINT}")
        return devices[0][2]
    m = re.fullmatch(r"\s*(\d+)(?::(\d+))?\s*", spec)
    if m:
        pi, di = int(m.group(1)), int(m.group(2) or 0)
        for p, i, d in devices:
            if (p, i) == (pi, di):
                return d
    else:
        key = spec.lower()
        for _, _, d in devices:
            if key in f"{d.platform.name} {d.name}".lower():
                return d
    raise DeviceError(f"unknown device {spec!r}; available devices "
                      f"(`clcache devices`):\n  " + "\n  ".join(list_devices()))


#: The header generated from clcache/core/layouts.py rather than read from cl/.
LAYOUTS_HEADER = "core/layouts.h"


def assemble_source(name: str, root: Path | None = None) -> str:
    """Return ``cl/<name>`` with its quoted includes (paths under ``cl/``) inlined once each,
    with ``#line`` markers."""
    root = root or cl_dir()
    seen: set[str] = set()

    def expand(fname: str) -> list[str]:
        seen.add(fname)
        if fname == LAYOUTS_HEADER:
            return [f'#line 1 "{fname} (generated from clcache/core/layouts.py)"',
                    *layouts.header().splitlines()]
        path = root / fname
        out = [f'#line 1 "{path}"']
        for no, line in enumerate(path.read_text().splitlines(), 1):
            m = re.match(r'\s*#\s*include\s+"([^"]+)"', line)
            if m:
                if m.group(1) not in seen:
                    out.extend(expand(m.group(1)))
                out.append(f'#line {no + 1} "{path}"')
            else:
                out.append(line)
        return out

    return "\n".join(expand(name)) + "\n"


def define_options(defines: dict[str, object]) -> list[str]:
    """Turn ``{"NAME": value}`` into sorted ``-D`` options (``True`` means a bare define)."""
    opts = []
    for k in sorted(defines):
        v = defines[k]
        if v is False or v is None:
            continue
        opts.append(f"-D{k}" if v is True else f"-D{k}={v}")
    return opts


@dataclass
class Device:
    """A context + in-order queue, with memoised programs and kernel objects.

    Fetching ``program.name`` creates a new ``cl.Kernel`` each time, which is not free on PoCL
    (docs/PERF.md: Device and kernels build), so kernels are cached here, once per (source,
    options, name).
    """
    device: cl.Device
    ctx: cl.Context = field(init=False)
    queue: cl.CommandQueue = field(init=False)
    _programs: dict = field(default_factory=dict, init=False, repr=False)
    _kernels: dict = field(default_factory=dict, init=False, repr=False)
    _scratch: dict = field(default_factory=dict, init=False, repr=False)
    pool: cltools.MemoryPool = field(init=False, repr=False)

    def __post_init__(self):
        self.ctx = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.ctx)
        self.pool = cltools.MemoryPool(cltools.ImmediateAllocator(self.queue))

    @property
    def name(self) -> str:
        return f"{self.device.platform.name} / {self.device.name}"

    @property
    def max_alloc(self) -> int:
        return int(self.device.max_mem_alloc_size)

    @property
    def global_mem(self) -> int:
        return int(self.device.global_mem_size)

    @property
    def host_memory(self) -> bool:
        """Whether the device's memory is the host's (a CPU device), so both share one
        budget."""
        return bool(self.device.type & cl.device_type.CPU) or \
            bool(getattr(self.device, "host_unified_memory", False))

    def program(self, source_name: str, defines: dict | None = None) -> cl.Program:
        """``cl/<source_name>`` built with ``defines``, once per device and option set."""
        opts = tuple(define_options(defines or {}))
        key = (source_name, opts)
        if key not in self._programs:
            self._programs[key] = self.build(assemble_source(source_name), opts, source_name)
        return self._programs[key]

    def build(self, source: str, options=(), what: str = "program") -> cl.Program:
        """Build OpenCL source; a failure raises KernelBuildError carrying the build log."""
        options = list(options) + BUILD_OPTIONS
        try:
            return cl.Program(self.ctx, source).build(options=options)
        except cl.RuntimeError as e:
            raise KernelBuildError(
                f"building {what} with {' '.join(options) or 'no options'} failed on "
                f"{self.name}:\n{e}") from None

    def kernel(self, source_name: str, kernel_name: str, defines: dict | None = None) -> cl.Kernel:
        key = (source_name, tuple(define_options(defines or {})), kernel_name)
        k = self._kernels.get(key)
        if k is None:
            k = cl.Kernel(self.program(source_name, defines), kernel_name)
            self._kernels[key] = k
        return k

    def to_device(self, arr: np.ndarray, read_only: bool = True) -> cl.Buffer:
        mf = cl.mem_flags
        arr = np.ascontiguousarray(arr)
        flags = (mf.READ_ONLY if read_only else mf.READ_WRITE) | mf.COPY_HOST_PTR
        if arr.nbytes == 0:  # zero-sized buffers are invalid in OpenCL
            return cl.Buffer(self.ctx, mf.READ_WRITE, 16)
        return cl.Buffer(self.ctx, flags, hostbuf=arr)

    def empty(self, nbytes: int) -> cl.Buffer:
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, max(int(nbytes), 16))

    def pooled(self, nbytes: int) -> cltools.PooledBuffer:
        """A buffer for a result (e.g. a cache's bucket arrays) from a pool that takes it back
        when its last user drops it, so the next result of that size reuses touched pages
        (a first touch is slow, see :meth:`scratch`). The pool holds what it took back until
        ``pool.free_held()``."""
        return self.pool.allocate(max(int(nbytes), 16))

    def scratch(self, name: str, nbytes: int) -> cl.Buffer:
        """A reusable buffer of at least ``nbytes`` for intermediate data named ``name``.

        Touching fresh memory is slow on this project's VMs (a page fault a page:
        docs/PERF.md: Device and kernels build), so intermediates of repeated builds (photon
        slots, sort ranks) reuse one buffer that only grows. Never hand one out as a result."""
        buf = self._scratch.get(name)
        if buf is None or buf.size < nbytes:
            buf = self._scratch[name] = self.empty(nbytes)
        return buf

    def run(self, kernel: cl.Kernel, n: int, *args, local: int | None = None):
        """Launch ``kernel`` over ``n`` work-items (rounded up to the local size)."""
        if n <= 0:
            return None
        local = local or DEFAULT_LOCAL
        g = (n + local - 1) // local * local
        kernel.set_args(*args)
        return cl.enqueue_nd_range_kernel(self.queue, kernel, (g,), (local,))


_default: dict[str, Device] = {}


def get_device(spec: str | None = None) -> Device:
    """Memoised :class:`Device` for ``spec`` (see :func:`select_device`)."""
    d = select_device(spec)
    key = d.int_ptr
    if key not in _default:
        _default[key] = Device(d)
    return _default[key]
