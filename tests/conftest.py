"""Shared fixtures: the default OpenCL device (PoCL's CPU device unless CLCACHE_DEVICE says
otherwise) and the location of ../shared/scenes."""
from pathlib import Path

import pytest

SHARED_SCENES = Path(__file__).resolve().parents[1].parent / "shared" / "scenes"


@pytest.fixture(scope="session")
def device():
    from clcache.device import get_device
    return get_device()


def shared_scene(name: str, file: str) -> Path:
    """Path of a scene under ../shared/scenes, or skip the test saying why."""
    p = SHARED_SCENES / name / file
    if not p.exists():
        pytest.skip(f"{p} is absent: the shared scenes are not next to this checkout")
    return p


@pytest.fixture
def limit_device(monkeypatch):
    """``limit(max_alloc, global_mem)`` makes every Device report these limits for the test
    (a small device, or one larger than int32 indices reach)."""
    from clcache.device import Device

    def limit(max_alloc, global_mem):
        monkeypatch.setattr(Device, "max_alloc", property(lambda self: max_alloc))
        monkeypatch.setattr(Device, "global_mem", property(lambda self: global_mem))
    return limit
