"""The memory a run will take, stated before anything is allocated, and the refusal of a run
that would not fit, naming the parameter to lower and the largest value that fits."""
from __future__ import annotations

import os
from dataclasses import dataclass

from .errors import UserError

#: Of the memory free when a run starts, the share it may plan to take (the rest is the
#: interpreter, the OpenCL runtime and whatever else runs).
BUDGET_SHARE = 0.85


def _meminfo(path: str, key: str) -> int | None:
    """The value of ``key`` in a /proc status file, in bytes."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_free() -> int | None:
    """Bytes left under this process's cgroup (v2) memory limit, if it has one."""
    try:
        limit = open("/sys/fs/cgroup/memory.max").read().strip()
        if limit == "max":
            return None
        return int(limit) - int(open("/sys/fs/cgroup/memory.current").read())
    except (OSError, ValueError):
        return None


def _rlimit_free() -> int | None:
    """Bytes of address space left under RLIMIT_AS, if one is set."""
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return None
    if soft == resource.RLIM_INFINITY:
        return None
    return soft - (_meminfo("/proc/self/status", "VmSize:") or 0)


def host_memory() -> int | None:
    """This machine's physical memory in bytes, or None where the OS does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def host_memory_available() -> int | None:
    """Bytes of host memory a new allocation can take: the least of Linux's MemAvailable (else
    the physical memory), a cgroup limit's headroom and RLIMIT_AS's; None where nothing
    says."""
    free = _meminfo("/proc/meminfo", "MemAvailable:")
    if free is None:
        free = host_memory()
    limits = [v for v in (free, _cgroup_free(), _rlimit_free()) if v is not None]
    return max(0, min(limits)) if limits else None


@dataclass
class Part:
    """One consumer of memory: ``nbytes`` in all, ``unit`` bytes per unit of the parameter
    ``param`` (whose value is ``value``) where one sets it."""
    what: str
    nbytes: int
    on_device: bool
    param: str | None = None
    value: int = 0
    unit: int = 0


def gib(n: float) -> str:
    return f"{n / 2**30:.2f} GiB"


class MemoryPlan:
    """The parts of one run and the budgets they must fit: the device's global memory and
    the host's free memory, one budget where the device's memory is the host's (a CPU)."""

    def __init__(self, parts: list[Part], device_memory: int, shared: bool,
                 host_free: int | None = None):
        self.parts = [p for p in parts if p.nbytes > 0]
        self.device_memory, self.shared = int(device_memory), shared
        free = host_memory_available() if host_free is None else host_free
        self.host_budget = None if free is None else int(BUDGET_SHARE * free)

    def total(self, on_device: bool | None = None) -> int:
        return sum(p.nbytes for p in self.parts
                   if on_device is None or p.on_device == on_device)

    def budgets(self) -> list[tuple[str, int, list[Part]]]:
        """(name, bytes, the parts that must fit them)."""
        dev = [p for p in self.parts if p.on_device]
        host = [p for p in self.parts if not p.on_device]
        if self.shared:
            cap = self.device_memory if self.host_budget is None else \
                min(self.device_memory, self.host_budget)
            return [("this machine's free memory (the device's memory is the host's)", cap,
                     self.parts)]
        out = [("the device's global memory", self.device_memory, dev)]
        if self.host_budget is not None:
            out.append(("the host's free memory", self.host_budget, host))
        return out

    def check(self) -> None:
        """UserError where the parts pass a budget, naming the parameter whose part is the
        largest and the largest value of it that fits with the others unchanged."""
        for name, cap, parts in self.budgets():
            need = sum(p.nbytes for p in parts)
            if need <= cap:
                continue
            listing = ", ".join(f"{p.what} {gib(p.nbytes)}"
                                for p in sorted(parts, key=lambda p: -p.nbytes))
            knobs = [p for p in parts if p.param and p.unit]
            msg = f"this run needs about {gib(need)} ({listing}), beyond {name}: {gib(cap)}"
            if knobs:
                k = max(knobs, key=lambda p: p.nbytes)
                fit = max(0, k.value - -(-(need - cap) // k.unit))
                msg += f"; {k.param} {k.value} is the largest part: at most {fit} fits"
            raise UserError(msg)

    def stats(self) -> dict:
        return {"total_bytes": self.total(), "device_bytes": self.total(True),
                "host_bytes": self.total(False),
                "parts": {p.what: p.nbytes for p in self.parts},
                "budgets": {name: cap for name, cap, _ in self.budgets()}}

    def summary(self) -> str:
        parts = ", ".join(f"{p.what} {gib(p.nbytes)}"
                          for p in sorted(self.parts, key=lambda p: -p.nbytes)[:4])
        name, cap, _ = self.budgets()[0]
        return f"about {gib(self.total())} ({parts}) of {gib(cap)}"
