"""clcache: a physically based OpenCL renderer with an ambient light cache.

The package reads as its pipeline: ``core`` (device, layouts) -> ``scene`` -> ``accel`` ->
``render`` -> ``cache`` -> ``pipeline`` (the one assembly point) -> ``measure`` -> ``cli``.
The names below are imported on first use, so importing a light module (the CLI's parser,
the BVH builder's worker processes) does not load OpenCL.
"""
from importlib import import_module

_API = {"Accel": "accel.accel", "CacheSettings": "cache.settings", "DeviceScene":
        "render.device_scene", "Film": "render.film", "Pipeline": "pipeline",
        "PhotonCache": "cache.photon_cache", "Renderer": "render.integrator",
        "RenderSettings": "render.settings", "Scene": "scene.model", "get_device": "core.device",
        "list_devices": "core.device", "load_scene": "scene"}

__all__ = sorted(_API)


def __getattr__(name):
    if name not in _API:
        raise AttributeError(f"module 'clcache' has no attribute {name!r}")
    value = getattr(import_module(f".{_API[name]}", __name__), name)
    globals()[name] = value
    return value
