"""The path tracer: the scene on the device (``device_scene``: materials, textures, lights
uploaded), the wavefront integrator, the film it accumulates into, and its settings."""
