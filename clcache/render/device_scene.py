"""The scene on the device: its BVH, triangle records, materials, textures, vertex
attributes and lights uploaded once, the ``-D`` features its kernels compile in, and the
device units its coordinates are in. Built by clcache/pipeline.py; the renderer and the
photon pass both read it."""
from __future__ import annotations

import time

import numpy as np

from ..accel.accel import Accel
from ..core.device import Device, get_device
from ..core.layouts import ARG_GROUPS
from ..scene.model import Scene
from .lights import build_light_table
from .materials import material_defines, pack_materials
from .textures import pack_textures


class DeviceScene:
    """A scene uploaded to a device, ready for any number of renders and photon passes."""

    def __init__(self, scene: Scene, device: Device | None = None, debug_nan: bool = False):
        scene.check()
        self.scene = scene
        self.device = d = device or get_device()
        self.timings: dict[str, float] = {}
        t0 = time.perf_counter()
        self.accel = Accel(scene.vertices, scene.faces, d)
        self.timings["bvh"] = time.perf_counter() - t0
        order = self.accel.prim_order
        info = np.stack([scene.face_material[order], scene.face_emitter[order]], axis=1)
        self.tri_info = d.to_device(info.astype(np.int32))
        self.materials = d.to_device(pack_materials(scene, self.accel.unit))
        records, texels, tex_defines = pack_textures(scene)
        self.tex_records, self.texels = d.to_device(records), d.to_device(texels)
        mat_defines = material_defines(scene)
        attr_defines = self._upload_vertex_attributes(
            order, bool(tex_defines) or "MAT_ANISOTROPIC" in mat_defines)
        positions = self.accel.to_device_units(
            np.array([p.position for p in scene.point_lights], np.float64).reshape(-1, 3))
        lo, hi = (self.accel.to_device_units(b) for b in scene.bounds())
        sphere = ((lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2 * 1.01, 1e-30))
        self.lights = build_light_table(scene, order, self.accel.tris_host[:, :, :3],
                                        positions, self.accel.unit, sphere)
        self.emitters = d.to_device(self.lights.emitters)
        self.light_rec = d.to_device(self.lights.records)
        self.light_cdf = d.to_device(self.lights.cdf)
        self.env = d.to_device(self.lights.env)
        if self.lights.count == 0:
            scene.warnings.append("the scene has no emitter with positive power: "
                                  "the image will be black")
        self.defines = {**self.accel.defines, **mat_defines, **tex_defines,
                        **attr_defines, "DEBUG_NAN": int(debug_nan),
                        **({"LIGHT_POINTS": 1} if self.lights.points else {}),
                        **({"LIGHT_DISTANT": 1} if self.lights.distant else {}),
                        **({"LIGHT_INFINITE": 1} if self.lights.infinite else {}),
                        **({"LIGHT_ENVMAP": 1} if self.lights.envmap else {})}
        # the device's coordinates are the scene's less accel.origin times accel.unit (a
        # power of two, see clcache/accel/accel.py): bounds, extent and scene_eps are in them
        self.bounds = tuple(self.accel.to_device_units(b) for b in scene.bounds())
        self.extent = float(np.max(self.bounds[1] - self.bounds[0]))
        self.scene_eps = np.float32(max(self.extent, 1e-30) * 2.0 ** -16)

    def _upload_vertex_attributes(self, order: np.ndarray, uses_uv: bool) -> dict:
        """Per-slot uv (only if ``uses_uv``: textures or anisotropic lobes) and shading normals
        (only if the scene has any), as cl/render/surface.h reads them; a 16-byte dummy
        otherwise."""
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

    def args(self, group: str) -> list:
        """The kernel arguments of ``group`` (SCENE or LIGHTS), in the order
        clcache/core/layouts.py's ARG_GROUPS gives them."""
        values = {"tris": self.accel.tris, "tri_info": self.tri_info, "tri_uv": self.tri_uv,
                  "tri_n": self.tri_n, "materials": self.materials,
                  "tex_records": self.tex_records, "texels": self.texels,
                  "light_rec": self.light_rec, "light_cdf": self.light_cdf,
                  "num_lights": np.int32(self.lights.count), "env": self.env}
        return [values[name] for name, _ in ARG_GROUPS[group]]

    @property
    def features(self) -> list[str]:
        """Scene features compiled into the kernels (material kinds, textures, vertex
        attributes, BVH_FLAT for a mesh traced without its BVH)."""
        return sorted(k for k, v in self.defines.items()
                      if k.startswith(("MAT_", "TEX_", "HAS_", "BVH_FLAT", "LIGHT_")) and v)
