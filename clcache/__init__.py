"""clcache: a physically based OpenCL renderer with an ambient light cache."""
from .accel import Accel
from .device import get_device, list_devices
from .film import Film
from .integrator import Renderer, RenderSettings
from .scene import Scene, load_scene

__all__ = ["Accel", "Film", "Renderer", "RenderSettings", "Scene", "get_device",
           "list_devices", "load_scene"]
