"""Material records for the device and the -D flags that compile in only the kinds a scene uses
(render/device_scene.py packs them).

Layout (its constants are clcache/core/layouts.py's ``MAT_*``, which the kernels see through
the generated ``core/layouts.h``): ``MAT_STRIDE`` = 8 float4 (128 bytes) per
material, material ``i`` at rows ``8 i .. 8 i + 7`` of a float32 ``(8 N, 4)`` array:

====  =======================================  ==============================================
slot  lanes                                    meaning per kind
====  =======================================  ==============================================
0     (kind, flags, alpha_u, alpha_v)          kind: ``KIND_IDS``; flags: ``MAT_FLAG_*``; alphas:
                                               the microfacet roughness of conductor,
                                               substrate, plastics, rough dielectric (0:
                                               smooth)
1     A = (r, g, b, texture index or -1)       diffuse/mirror: reflectance; conductor:
                                               reflectance multiplier (Mitsuba's
                                               specular_reflectance); substrate/uber: Kd
2     B = (r, g, b, texture index or -1)       dielectric: (eta, -, -); conductor: eta;
                                               substrate/plastics: Ks; uber: opacity
3     C = (r, g, b, w)                         conductor: k; uber: Ks (w: texture index or
                                               -1); plastic: (eta, -, -);
                                               roughplastic: (eta, internal reflectance,
                                               specular sampling weight, first table row)
4     M = (a, a, a, texture index or -1)       an alpha mask's opacity a (MAT_FLAG_MASKED:
                                               pbrt's shape "alpha", Mitsuba's mask; the
                                               device takes a texture's luminance)
5     N = (s, u, 0, texture index or -1)       a bump map's height texture (luminance), its
                                               scale s and the device's length per scene
                                               unit u (MAT_FLAG_BUMP), or a normal map
                                               (MAT_FLAG_NORMALMAP: (1, 1, 1, index))
6     D = (r, g, b, eta)                       uber: Kr and the index of its Ks, Kr and Kt
                                               lobes
7     E = (r, g, b, texture index or -1)       uber: Kt (its refracting lobe)
====  =======================================  ==============================================

pbrt-v4's coated kinds (``coateddiffuse``, ``coatedconductor``; cl/render/layered.h) use the
slots their own way: header alphas the interface's; A the base's reflectance (diffuse, may be
a texture) or Fresnel multiplier (conductor); B = (conductor eta, -1); C = (conductor k,
conductor alpha); D = (medium albedo, Henyey-Greenstein g); E = (interface eta, thickness,
max depth, samples).

A rough ``roughplastic`` has a table: the ``MAT_TABLE_ROWS`` float4 (64 floats) of its
coating's transmittance at cos theta = i / 63 (clcache/render/microfacet.py), after every
record, at the row its C.w names (-1: none).

Integers (kind, flags, texture indices) are stored as float values (exact below 2**24). A slot
that is a texture holds rgb = 1 and the index into ``clcache.render.textures``' records; the
device multiplies the rgb by the texture's value at the hit (``material_load`` in
``cl/render/bsdf.h``).
Constant textures are folded into the rgb here and never reach the device.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from ..core.layouts import (MAT_FLAG_BECKMANN, MAT_FLAG_BUMP, MAT_FLAG_BUMP_PROJECT,
                            MAT_FLAG_MASKED, MAT_FLAG_NONLINEAR, MAT_FLAG_NORMALMAP,
                            MAT_FLAG_SEPARABLE, MAT_FLAG_SMOOTH, MAT_FLAG_THIN, MAT_FLAG_TWOSIDED, MAT_KINDS, MAT_SLOT_A, MAT_SLOT_B,
                            MAT_SLOT_BUMP, MAT_SLOT_C, MAT_SLOT_D, MAT_SLOT_E, MAT_SLOT_HEADER,
                            MAT_SLOT_MASK,
                            MAT_STRIDE,
                            MAT_TABLE_ROWS)
from .microfacet import coating_tables, fresnel_diffuse_reflectance
from ..scene.model import Material, Scene, Texture
from .textures import texture_indices, texture_key
from ..core.errors import UserError

KIND_IDS = {kind: i for i, kind in enumerate(MAT_KINDS)}

#: below this max(alpha_u, alpha_v) a conductor is a delta reflection (pbrt-v4's
#: EffectivelySmooth)
SMOOTH_ALPHA = 1e-3
#: substrate roughness floor: FresnelBlend has no delta limit
MIN_SUBSTRATE_ALPHA = 1e-3

# Copper, as in the loaders' tables (scene/pbrt.py METALS): pbrt's conductor default.
CU_ETA = (0.200438, 0.924033, 1.10221)
CU_K = (3.91295, 2.45285, 2.14219)


def anisotropic(scene: Scene) -> bool:
    """Does some face's material have an anisotropic lobe (its packed alpha_u != alpha_v)?
    Only those need the shading frame's tangent along dp/du."""
    used = np.unique(scene.face_material) if len(scene.face_material) else []
    tex_ids = texture_indices(scene)
    heads = (material_record(scene.materials[i], tex_ids)[MAT_SLOT_HEADER] for i in used)
    return any(h[2] != h[3] for h in heads)


def material_defines(scene: Scene) -> dict[str, int]:
    """``{"MAT_DIFFUSE": 1, ...}`` for the kinds that some face of the scene uses, and
    MAT_ANISOTROPIC where one of them has an anisotropic lobe."""
    kinds = scene.features()
    unknown = [k for k in kinds if k not in KIND_IDS]
    if unknown:
        raise UserError(f"{scene.source or scene.name}: unsupported material kind(s) "
                         f"{', '.join(unknown)} (supported: {', '.join(KIND_IDS)})")
    used = {int(i) for i in np.unique(scene.face_material)} if len(scene.face_material) else set()
    thin = any(scene.materials[i].kind == "dielectric" and scene.materials[i].params.get("thin")
               for i in used)
    rough = any(rough_dielectric(scene.materials[i]) for i in used)
    return {**{f"MAT_{k.upper()}": 1 for k in kinds},
            **({"MAT_ANISOTROPIC": 1} if anisotropic(scene) else {}),
            **({"MAT_THIN_DIELECTRIC": 1} if thin else {}),
            **({"MAT_ROUGH_DIELECTRIC": 1} if rough else {}),
            **({"MAT_PASS_THROUGH": 1} if passes_light(scene, used) else {}),
            **({"MAT_MASK": 1} if any(masked(scene.materials[i]) for i in used) else {}),
            **{f"MAT_{k.upper()}": 1 for k in ("bump", "normalmap")
               if any(shading_map(scene.materials[i]) == k for i in used)}}


def shading_map(m: Material) -> str | None:
    """"normalmap" or "bump" where the material perturbs its shading normal by a texture (a
    normal map wins where both are given, as in pbrt-v4), else None."""
    for k in ("normalmap", "bump"):
        t = m.params.get(k)
        if isinstance(t, Texture) and t.kind != "constant":
            return k
    return None


def rough_dielectric(m: Material) -> bool:
    """A dielectric with a microfacet roughness (a thin sheet has none, as in pbrt-v4)."""
    return (m.kind == "dielectric" and not m.params.get("thin") and
            float(m.params.get("roughness", 0.0)) >= SMOOTH_ALPHA)


def masked(m: Material) -> bool:
    """Has the material an alpha mask that lets light through somewhere (below 1, or a
    texture)?"""
    a = m.params.get("mask")
    if a is None:
        return False
    if isinstance(a, Texture):
        return a.kind != "constant" or min(_rgb(a.value)) * a.scale < 1.0
    return float(a) < 1.0


def passes_light(scene: Scene, used: set[int]) -> bool:
    """Does some face's material let light straight through in part (an uber whose opacity
    is below 1 or a texture, an alpha mask)? Only then do shadow rays look past the surfaces
    they meet."""
    tex_ids = texture_indices(scene)
    for i in used:
        if masked(scene.materials[i]):
            return True
        if scene.materials[i].kind == "uber":
            rec = material_record(scene.materials[i], tex_ids)
            if rec[MAT_SLOT_B, 3] >= 0 or rec[MAT_SLOT_B, :3].min() < 1.0:
                return True
    return False


def _rgb(v) -> tuple[float, float, float]:
    if isinstance(v, (int, float)):
        return (float(v),) * 3
    t = tuple(float(x) for x in v)
    if len(t) != 3:
        raise UserError(f"expected an RGB triple, got {v!r}")
    return t


def _slot(value, tex_ids: dict, where: str, name: str,
          most: float = math.inf) -> tuple[float, float, float, float]:
    """(r, g, b, texture index or -1) for an RGB tuple, a float or a Texture: parameter
    ``name``, a fraction of light, so never negative (a negative one gave negative pixels),
    and at most ``most`` where more is meaningless."""
    if isinstance(value, Texture):
        if not value.scale >= 0:
            raise UserError(f"{where}: {name}: texture scale must be >= 0, got {value.scale}")
        if value.kind != "constant":
            idx = tex_ids.get(texture_key(value))
            if idx is None:  # a material no face uses: its textures are not loaded
                return (1.0, 1.0, 1.0, -1.0)
            return (1.0, 1.0, 1.0, float(idx))
        rgb = tuple(c * value.scale for c in _rgb(value.value))
    else:
        try:
            rgb = _rgb(value)
        except (TypeError, ValueError):
            raise UserError(f"{where}: expected an RGB value or a texture, got {value!r}") \
                from None
    if not all(0 <= c <= most and c < math.inf for c in rgb):
        bound = "finite" if most == math.inf else f"<= {most:g}"
        raise UserError(f"{where}: {name} must be {bound} and >= 0, got {rgb}")
    if max(rgb) > 1.0:  # more light out than in: throughput would grow without bound
        warnings.warn(f"{where}: {name} {tuple(round(c, 6) for c in rgb)} is above 1, clamped "
                      f"to 1 as pbrt-v4 does (a surface reflects at most the light it gets)")
        rgb = tuple(min(c, 1.0) for c in rgb)
    return (*rgb, -1.0)


def _distribution_flag(p: dict, where: str) -> int:
    """The microfacet distribution's flag, and Mitsuba's separable masking where asked."""
    sep = MAT_FLAG_SEPARABLE if p.get("masking") == "separable" else 0
    dist = str(p.get("distribution", "ggx")).lower()
    if dist in ("ggx", "trowbridgereitz", "tr"):
        return sep
    if dist == "beckmann":
        return MAT_FLAG_BECKMANN | sep
    raise UserError(f"{where}: unsupported microfacet distribution {dist!r} "
                     f"(ggx or beckmann)")


def material_record(m: Material, tex_ids: dict | None = None, unit: float = 1.0) -> np.ndarray:
    """The ``(MAT_STRIDE, 4)`` float32 record of one material (layout in the module doc)."""
    tex_ids = tex_ids or {}
    rec = np.zeros((MAT_STRIDE, 4), np.float32)
    rec[MAT_SLOT_A, 3] = rec[MAT_SLOT_B, 3] = rec[MAT_SLOT_MASK, 3] = -1.0
    rec[MAT_SLOT_BUMP, 3] = -1.0
    p = m.params
    where = f"{m.where + ': ' if m.where else ''}material {m.name!r} ({m.kind})"
    kind = KIND_IDS.get(m.kind, -1)
    flags = MAT_FLAG_TWOSIDED if m.twosided else 0
    au = av = 0.0
    if m.kind in ("diffuse", "mirror"):
        rec[MAT_SLOT_A] = _slot(p.get("reflectance", m.reflectance), tex_ids, where, "reflectance")
    elif m.kind == "dielectric":
        eta = float(p.get("eta", 1.5))
        if not eta > 0:
            raise UserError(f"{where}: eta must be positive, got {eta}")
        rec[MAT_SLOT_B, :3] = (eta, eta, eta)
        flags |= MAT_FLAG_TWOSIDED  # a dielectric has two sides by nature (Mitsuba too)
        if p.get("thin"):
            flags |= MAT_FLAG_THIN
        elif rough_dielectric(m):
            au = av = float(p["roughness"])
            flags |= _distribution_flag(p, where)
    elif m.kind == "conductor":
        rec[MAT_SLOT_A] = _slot(p.get("reflectance", (1.0, 1.0, 1.0)), tex_ids, where,
                            "reflectance")
        eta, k = _rgb(p.get("eta", CU_ETA)), _rgb(p.get("k", CU_K))
        if not all(0 <= c < math.inf for c in eta + k):  # (eta 0, k large: a perfect mirror)
            raise UserError(f"{where}: eta and k must be finite and >= 0, got {eta}, {k}")
        rec[MAT_SLOT_B, :3] = eta
        rec[MAT_SLOT_C, :3] = k
        au = float(p.get("uroughness", 0.0))
        av = float(p.get("vroughness", au))
        flags |= _distribution_flag(p, where)
        if max(au, av) < SMOOTH_ALPHA:
            flags |= MAT_FLAG_SMOOTH
        else:
            au, av = max(au, SMOOTH_ALPHA), max(av, SMOOTH_ALPHA)
    elif m.kind == "substrate":
        rec[MAT_SLOT_A] = _slot(p.get("Kd", (0.5, 0.5, 0.5)), tex_ids, where, "Kd")
        rec[MAT_SLOT_B] = _slot(p.get("Ks", (0.5, 0.5, 0.5)), tex_ids, where, "Ks")
        au = max(float(p.get("uroughness", 0.1)), MIN_SUBSTRATE_ALPHA)
        av = max(float(p.get("vroughness", au)), MIN_SUBSTRATE_ALPHA)
        flags |= _distribution_flag(p, where)
    elif m.kind == "uber":
        rec[MAT_SLOT_A] = _slot(p.get("Kd", (0.25, 0.25, 0.25)), tex_ids, where, "Kd")
        rec[MAT_SLOT_B] = _slot(p.get("opacity", (1.0, 1.0, 1.0)), tex_ids, where, "opacity",
                            most=1.0)
        rec[MAT_SLOT_C] = _slot(p.get("Ks", (0.0, 0.0, 0.0)), tex_ids, where, "Ks")
        eta = float(p.get("eta", 1.5))
        if not 0.0 < eta < 1e3:
            raise UserError(f"{where}: eta must be in (0, 1000), got {eta}")
        rec[MAT_SLOT_D] = (*_slot(p.get("Kr", (0.0, 0.0, 0.0)), {}, where, "Kr")[:3], eta)
        rec[MAT_SLOT_E] = _slot(p.get("Kt", (0.0, 0.0, 0.0)), tex_ids, where, "Kt")
        au = max(float(p.get("uroughness", 0.1)), MIN_SUBSTRATE_ALPHA)
        av = max(float(p.get("vroughness", au)), MIN_SUBSTRATE_ALPHA)
    elif m.kind == "plastic":
        rec[MAT_SLOT_A] = _slot(p.get("Kd", (0.25, 0.25, 0.25)), tex_ids, where, "Kd")
        rec[MAT_SLOT_B] = _slot(p.get("Ks", (0.25, 0.25, 0.25)), tex_ids, where, "Ks")
        au = av = max(float(p.get("uroughness", 0.1)), MIN_SUBSTRATE_ALPHA)
        rec[MAT_SLOT_C, 0] = 1.5
    elif m.kind == "roughplastic":
        kd, ks = p.get("Kd", (0.5, 0.5, 0.5)), p.get("Ks", (1.0, 1.0, 1.0))
        rec[MAT_SLOT_A] = _slot(kd, tex_ids, where, "Kd")
        rec[MAT_SLOT_B] = _slot(ks, tex_ids, where, "Ks")
        eta = float(p.get("eta", 1.49 / 1.000277))
        if not 1.0 < eta < 1e3:
            raise UserError(f"{where}: the coating's relative index must be in (1, 1000), "
                            f"got {eta}")
        alpha = float(p.get("alpha", 0.0))
        flags |= _distribution_flag(p, where)
        if p.get("nonlinear"):
            flags |= MAT_FLAG_NONLINEAR
        if alpha < SMOOTH_ALPHA:
            flags |= MAT_FLAG_SMOOTH
            internal = fresnel_diffuse_reflectance(1.0 / eta)
        else:
            au = av = alpha
            internal = coating_tables(alpha, eta, bool(flags & MAT_FLAG_BECKMANN))[1]
        # Mitsuba's share of samples for the coating's reflection: the lobes' mean albedos
        # (a texture's counted as 1/2; only the noise depends on it)
        d_mean, s_mean = (_slot_mean(v) for v in (kd, ks))
        weight = s_mean / (d_mean + s_mean) if d_mean + s_mean > 0 else 0.5
        rec[MAT_SLOT_C] = (eta, internal, weight, -1.0)
    elif m.kind in ("coateddiffuse", "coatedconductor"):
        au, av = _coated(rec, p, tex_ids, where, m.kind == "coatedconductor")
    if masked(m):
        flags |= MAT_FLAG_MASKED
        rec[MAT_SLOT_MASK] = _slot(p["mask"], tex_ids, where, "alpha mask", most=1.0)
    bump, nmap = p.get("bump"), p.get("normalmap")
    if isinstance(nmap, Texture) and nmap.kind != "constant":
        flags |= MAT_FLAG_NORMALMAP
        rec[MAT_SLOT_BUMP] = _slot(nmap, tex_ids, where, "normalmap")
    elif isinstance(bump, Texture) and bump.kind != "constant":
        flags |= MAT_FLAG_BUMP | (MAT_FLAG_BUMP_PROJECT if p.get("bump_rule") == "mitsuba"
                                  else 0)
        scale = float(p.get("bump_scale", 1.0))
        if not math.isfinite(scale):
            raise UserError(f"{where}: bump map scale must be finite, got {scale}")
        idx = tex_ids.get(texture_key(bump), -1)
        rec[MAT_SLOT_BUMP] = (scale, unit, 0.0, float(idx))
    rec[MAT_SLOT_HEADER] = (kind, flags, au, av)
    if not np.isfinite(rec).all():
        raise UserError(f"{where}: a parameter (roughness, eta, k) is beyond float32's range, "
                        f"which the kernels hold")
    return rec


def _coated(rec, p: dict, tex_ids: dict, where: str, conductor: bool) -> tuple[float, float]:
    """pbrt-v4's coated materials' slots (cl/render/layered.h): A the base's reflectance
    (diffuse) or Fresnel multiplier (conductor), B, C the conductor's eta and (k, alpha),
    D = (albedo, g), E = (interface eta, thickness, max depth, samples); the interface's
    alphas returned for the header."""
    def number(name, default, lo, hi):
        v = float(p.get(name, default))
        if not lo <= v <= hi:
            raise UserError(f"{where}: {name} must be in [{lo}, {hi}], got {v}")
        return v
    rec[MAT_SLOT_A] = _slot(p.get("reflectance", (1.0, 1.0, 1.0) if conductor else
                                  (0.5, 0.5, 0.5)), tex_ids, where, "reflectance")
    if conductor:
        eta, k = _rgb(p.get("conductor_eta", CU_ETA)), _rgb(p.get("conductor_k", CU_K))
        if not all(0 <= c < math.inf for c in eta + k):
            raise UserError(f"{where}: the conductor's eta and k must be finite and >= 0, "
                            f"got {eta}, {k}")
        rec[MAT_SLOT_B] = (*eta, -1.0)
        rec[MAT_SLOT_C] = (*k, number("conductor_alpha", 0.0, 0.0, 1e3))
    albedo = _rgb(p.get("albedo", (0.0, 0.0, 0.0)))
    if not all(0.0 <= a <= 1.0 for a in albedo):
        raise UserError(f"{where}: albedo must be in [0, 1], got {albedo}")
    rec[MAT_SLOT_D] = (*albedo, number("g", 0.0, -0.999, 0.999))
    eta = number("eta", 1.5, 1e-3, 1e3)
    rec[MAT_SLOT_E] = (eta, number("thickness", 0.01, 0.0, 1e6),
                       round(number("maxdepth", 10, 1, 1000)),
                       round(number("nsamples", 1, 1, 256)))
    au = number("uroughness", 0.0, 0.0, 1e3)
    return au, number("vroughness", au, 0.0, 1e3)


def _slot_mean(value) -> float:
    if isinstance(value, Texture):
        return float(np.mean(_rgb(value.value))) * value.scale if value.kind == "constant" \
            else 0.5 * value.scale
    return float(np.mean(_rgb(value)))


def material_table(m: Material) -> np.ndarray | None:
    """The ``(MAT_TABLE_ROWS, 4)`` float32 table a record points to, or None."""
    if m.kind != "roughplastic" or float(m.params.get("alpha", 0.0)) < SMOOTH_ALPHA:
        return None
    beckmann = str(m.params.get("distribution", "ggx")).lower() == "beckmann"
    t, _ = coating_tables(float(m.params["alpha"]),
                          float(m.params.get("eta", 1.49 / 1.000277)), beckmann)
    return t.reshape(MAT_TABLE_ROWS, 4).astype(np.float32)


def pack_materials(scene: Scene, unit: float = 1.0) -> np.ndarray:
    """``(MAT_STRIDE * N + MAT_TABLE_ROWS * T, 4)`` float32: every material's record,
    material i at rows ``MAT_STRIDE * i ...``, then the T tables some of them point to;
    texture indices agree with ``clcache.render.textures.pack_textures``. ``unit``: the
    device's length per scene unit (clcache/accel/accel.py), which bump heights follow."""
    tex_ids = texture_indices(scene)
    with np.errstate(over="ignore"):  # a value past float32: refused by name in the record
        recs = [material_record(m, tex_ids, unit) for m in scene.materials]
    if not recs:
        recs = [material_record(Material("none"))]
    row = MAT_STRIDE * len(recs)
    tables = []
    for rec, m in zip(recs, scene.materials):
        t = material_table(m)
        if t is not None:
            rec[MAT_SLOT_C, 3] = row + MAT_TABLE_ROWS * len(tables)
            tables.append(t)
    return np.concatenate(recs + tables).astype(np.float32)
