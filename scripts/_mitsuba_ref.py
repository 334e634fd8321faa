"""Mitsuba 3 reference renders of a clcache Scene, for scripts/bench_kernels.py.

The Mitsuba scene is built from the clcache Scene arrays alone (no files): one ``mi.Mesh``
per (material, emitter) group of faces, diffuse BSDFs with the same reflectances, one-sided
``area`` emitters on the emitting faces (Mitsuba's face normal is (v1-v0)x(v2-v0), as in
clcache), and a ``perspective`` sensor whose to_world is clcache's times diag(-1, 1, 1, 1)
(Mitsuba's camera +x points left, pbrt's right).
"""
from __future__ import annotations

import glob
import os
import subprocess

import numpy as np

LLVM_ENV = "DRJIT_LIBLLVM_PATH"
INSTALL_HINT = ("pip install mitsuba && apt-get update && apt-get install -y libllvm19 && "
                "export DRJIT_LIBLLVM_PATH=$(dpkg -L libllvm19 | grep 'libLLVM.so.19.1$')")


def find_libllvm() -> str | None:
    """Path of Debian's libLLVM.so.19.1 (or any libLLVM*.so* found), else None."""
    try:
        out = subprocess.run(["dpkg", "-L", "libllvm19"], capture_output=True, text=True,
                             timeout=10).stdout.split()
        hits = [p for p in out if p.endswith("libLLVM.so.19.1") and os.path.isfile(p)]
        if hits:
            return hits[0]
    except (OSError, subprocess.SubprocessError):
        pass
    for pat in ("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", "/usr/lib/*/libLLVM*.so*",
                "/usr/lib/llvm-*/lib/libLLVM*.so*"):
        hits = sorted(p for p in glob.glob(pat) if os.path.isfile(p))
        if hits:
            return hits[-1]
    return None


def import_mitsuba(variant: str = "llvm_ad_rgb"):
    """Set DRJIT_LIBLLVM_PATH if unset (before the import), import mitsuba and set
    ``variant``. Returns (mi, dr, note) or (None, None, why-not)."""
    note = ""
    if not os.environ.get(LLVM_ENV):
        lib = find_libllvm()
        if lib:
            os.environ[LLVM_ENV] = lib
            note = f"{LLVM_ENV} set by the script to {lib}"
        else:
            note = f"{LLVM_ENV} unset and no libLLVM found"
    else:
        note = f"{LLVM_ENV}={os.environ[LLVM_ENV]} (from the environment)"
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as e:
        return None, None, f"mitsuba is not installed ({e}); install: {INSTALL_HINT}"
    try:
        mi.set_variant(variant)
    except Exception as e:  # noqa: BLE001 - report whatever drjit/mitsuba raise
        return None, None, (f"mitsuba {mi.__version__} imported but variant {variant!r} "
                            f"failed: {type(e).__name__}: {e} [{note}]")
    return mi, dr, note


def _mesh(mi, name, vertices, faces, props):
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    v = vertices[used].astype(np.float32)
    f = inv.reshape(-1, 3).astype(np.uint32)
    m = mi.Mesh(name, len(v), len(f), props=props)
    params = mi.traverse(m)
    params["vertex_positions"] = mi.Float(v.ravel())
    params["faces"] = mi.UInt32(f.ravel())
    params.update()
    return m


def scene_dict(mi, scene, resolution, spp, max_depth_pbrt):
    """A ``mi.load_dict`` dict for ``scene``; Mitsuba's max_depth = ``max_depth_pbrt + 1``."""
    w, h = resolution
    to_world = np.asarray(scene.camera.to_world, np.float64) @ np.diag([-1.0, 1.0, 1.0, 1.0])
    d = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": int(max_depth_pbrt) + 1},
        "sensor": {
            "type": "perspective",
            "fov": float(scene.camera.fov),
            "fov_axis": scene.camera.fov_axis,
            "to_world": mi.ScalarTransform4f(to_world.tolist()),
            "sampler": {"type": "independent", "sample_count": int(spp)},
            "film": {"type": "hdrfilm", "width": int(w), "height": int(h),
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
        },
    }
    fm = np.asarray(scene.face_material)
    fe = np.asarray(scene.face_emitter)
    groups = sorted({(int(a), int(b)) for a, b in zip(fm, fe)})
    for gi, (m, e) in enumerate(groups):
        sel = (fm == m) & (fe == e)
        props = mi.Properties()
        props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {
            "type": "rgb", "value": [float(c) for c in scene.materials[m].reflectance]}})
        if e >= 0:
            em = scene.emitters[e]
            if getattr(em, "twosided", False):
                raise NotImplementedError("two-sided emitters are not mapped to Mitsuba here")
            props["emitter"] = mi.load_dict({"type": "area", "radiance": {
                "type": "rgb", "value": [float(c) for c in em.radiance]}})
        d[f"mesh{gi}_{scene.materials[m].name}"] = _mesh(
            mi, f"mesh{gi}", np.asarray(scene.vertices), np.asarray(scene.faces)[sel], props)
    return d
