"""Material packing for the device and the -D flags that compile in only the kinds a scene uses.

Kind ids must match the MAT_KIND_* constants of ``cl/bsdf.h``."""
from __future__ import annotations

import numpy as np

from .scene.model import Scene

KIND_IDS = {"diffuse": 0}


def material_defines(scene: Scene) -> dict[str, int]:
    """``{"MAT_DIFFUSE": 1, ...}`` for the kinds that some face of the scene uses."""
    kinds = scene.features()
    unknown = [k for k in kinds if k not in KIND_IDS]
    if unknown:
        raise ValueError(f"{scene.source or scene.name}: unsupported material kind(s) "
                         f"{', '.join(unknown)} (supported: {', '.join(KIND_IDS)})")
    return {f"MAT_{k.upper()}": 1 for k in kinds}


def pack_materials(scene: Scene) -> np.ndarray:
    """One float4 per material: (reflectance rgb, kind id)."""
    out = np.zeros((max(len(scene.materials), 1), 4), np.float32)
    for i, m in enumerate(scene.materials):
        out[i, :3] = m.reflectance
        out[i, 3] = KIND_IDS.get(m.kind, -1)
    return out
