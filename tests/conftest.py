"""Shared fixtures: the default OpenCL device (PoCL's CPU device unless CLCACHE_DEVICE says
otherwise) and the repository's scenes/."""
import signal
import time
from pathlib import Path

import pytest

SCENES = Path(__file__).resolve().parents[1] / "scenes"


@pytest.fixture(scope="session")
def device():
    from clcache.core.device import get_device
    return get_device()


def shared_scene(name: str, file: str) -> Path:
    """Path of a scene file under scenes/ (part of the repository: it never skips)."""
    p = SCENES / name / file
    assert p.is_file(), f"{p} is missing from the repository's scenes/"
    return p


@pytest.fixture
def limit_device(monkeypatch):
    """``limit(max_alloc, global_mem)`` makes every Device report these limits for the test
    (a small device, or one larger than int32 indices reach)."""
    from clcache.core.device import Device

    def limit(max_alloc, global_mem):
        monkeypatch.setattr(Device, "max_alloc", property(lambda self: max_alloc))
        monkeypatch.setattr(Device, "global_mem", property(lambda self: global_mem))
    return limit


def interrupt_after(p, marker: str, delay: float = 0.0, timeout: float = 120,
                    sig: int = signal.SIGINT, again: float | None = None) -> tuple[str, str]:
    """Ctrl-C (or ``sig``) to the process ``p`` once its stderr has shown ``marker`` and
    ``delay`` seconds more have passed, and once more ``again`` seconds later if given;
    returns (stderr until then, the rest) after it ends."""
    seen, deadline = "", time.time() + timeout
    while marker not in seen and time.time() < deadline:
        seen += p.stderr.read(1)
    time.sleep(delay)
    p.send_signal(sig)
    if again is not None:
        time.sleep(again)
        if p.poll() is None:
            p.send_signal(sig)
    return seen, p.communicate(timeout=60)[1]
