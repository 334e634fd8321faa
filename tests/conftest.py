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
