"""Every constant, record layout and kernel-argument group that host and kernels share,
defined once.

Python modules import the names from here; the kernels include ``core/layouts.h``, which
:func:`header` generates from this module when a program is assembled (clcache/core/device.py
serves it: there is no such file on disk). ``tests/test_layouts.py`` checks that no kernel
source defines one of these names itself and that a kernel sees every value and struct
layout as the host does.
"""
from __future__ import annotations

import numpy as np

# -- materials (clcache/render/materials.py packs them, cl/render/bsdf.h reads them) ----------
#: Material kinds in the order of their ids (MAT_KIND_<NAME> on the device).
MAT_KINDS = ("diffuse", "dielectric", "mirror", "conductor", "substrate", "uber", "plastic",
             "roughplastic", "coateddiffuse", "coatedconductor")
MAT_STRIDE = 8          # float4 rows a material
MAT_SLOT_HEADER = 0     # (kind, flags, alpha_u, alpha_v)
MAT_SLOT_A = 1          # (rgb, texture index or -1)
MAT_SLOT_B = 2          # (rgb, texture index or -1)
MAT_SLOT_C = 3          # (rgb, a table's first row or unused)
MAT_SLOT_MASK = 4       # (alpha as rgb, texture index or -1): an alpha mask's opacity
MAT_SLOT_BUMP = 5       # (scale as rgb, texture index or -1): a bump or normal map
MAT_SLOT_D = 6          # (rgb, a float): uber's Kr and eta; coated: (albedo, g)
MAT_SLOT_E = 7          # uber: (Kt, texture index or -1); coated: (eta, thickness, depth, samples)
MAT_FLAG_TWOSIDED = 1
MAT_FLAG_BECKMANN = 2   # microfacet distribution: Beckmann, else GGX
MAT_FLAG_SMOOTH = 4     # a conductor so smooth it is a delta reflection
MAT_FLAG_THIN = 8       # a dielectric sheet: inter-reflections, light passes straight on
MAT_FLAG_NONLINEAR = 16  # roughplastic: the base's colour shifts with internal scattering
MAT_FLAG_SEPARABLE = 32  # Smith masking G1(wo) G1(wi), as Mitsuba 3 (else pbrt's correlated)
MAT_FLAG_MASKED = 64    # an alpha mask (slot MAT_SLOT_MASK): light passes where it is not
MAT_FLAG_BUMP = 128     # a bump map (slot MAT_SLOT_BUMP: a height texture, its scale)
MAT_FLAG_NORMALMAP = 256  # a normal map (slot MAT_SLOT_BUMP: rgb = 2 n - 1, tangent space)
MAT_FLAG_BUMP_PROJECT = 512  # the bump's tangents: Mitsuba's (dp/du, dp/dv projected), not pbrt's
MAT_TABLE_ROWS = 16     # float4 rows of a roughplastic's transmittance table (64 values)

# -- textures (clcache/render/textures.py, cl/render/textures.h) -------------------------------
TEX_STRIDE = 4          # float4 rows a texture record
TEX_KIND_IMAGE = 1
TEX_KIND_CHECKER = 2
TEX_KIND_MASK = 255     # the kind's bits of a record's first word; flags above them
TEX_FLAG_SRGB = 256

# -- pixel filters (clcache/render/filters.py, cl/render/filter.h) ------------------------------
#: Filter kinds in the order of their ids (FILTER_<NAME> = index + 1; 0: no filter code)
FILTER_KINDS = ("box", "tent", "gaussian", "mitchell")

# -- lights (clcache/render/lights.py, cl/render/lights.h) -------------------------------------
EMITTER_ROWS = 2        # float4 an emitter: (L.rgb, twosided), (pdf_area, 0, 0, 0)
LIGHT_ROWS = 5          # float4 a light triangle's sampling record
LIGHT_KIND_POINT = 1    # a record's row 3 w: 0 a triangle, 1 a point or spot light,
LIGHT_KIND_DISTANT = 2  # 2 a distant light, 3 the environment (always the last record)
LIGHT_KIND_INFINITE = 3

# -- environment maps (clcache/render/environment.py, cl/render/lights.h) ----------------------
#: floats before an environment's distributions: the world-to-map rotation (9, row-major),
#: width, height, layout (ENV_LAYOUT_*), the image's rgb multiplier (3), 1 reserved
ENV_HEADER = 16
ENV_LAYOUT_PBRT = 0     # texel centres at ((x + 1/2) / W, (y + 1/2) / H), repeat in both
ENV_LAYOUT_MITSUBA = 1  # rows on theta = y pi / (H - 1), clamped at the poles
ENV_LAYOUT_EQUAL_AREA = 2  # pbrt-v4's equal-area octahedral square (Clarberg), texel centres

# -- BVH (clcache/accel/bvh8.py, clcache/accel/accel.py; cl/accel/traverse.h, geometry.h) ------
NODE_ROWS = 8           # float8 rows an 8-wide node: lo x y z, hi x y z, refs, counts
NODE_WIDTH = 8          # children a node: the float8 lanes
TRI_HEADER = 4          # floats before the triangle planes: (plane stride, count, 0, 0)
TRI_PLANES = 9          # planes: 3 vertices x 3 coordinates

# -- photon cache (clcache/cache/*.py, cl/cache/*) ---------------------------------------------
GRID_EMPTY = 0xFFFFFFFF  # key of an unused photon slot
CACHE_FLOATS = 11       # floats a sorted photon: flux rgb + 0, x y z, unit normal, cell id
CACHE_ROW_PAD = 4       # photons padding the rows: a lookup loads four from any bucket start
CELL_MARGIN = 2         # cells around the scene's box in the numbered box
CELL_REACH = 1 << 22    # voxels from the origin below which cell ids are exact
PART_MAX = 1024         # most partitions of the sort's pre-pass (a private histogram each)

#: The cache's scalars, passed to the kernels as one struct by value (C: CacheGrid):
#: (1/w, 1/h^2, 3/(pi^2 N h^2), max distance from the plane), the numbered box's first cell
#: and size (x, y, z, x*y), the rows' stride and the bucket count.
CACHE_GRID = np.dtype({"names": ["params", "grid_lo", "grid_dims", "stride", "buckets"],
                       "formats": [(np.float32, 4), (np.int32, 4), (np.uint32, 4), np.uint32,
                                   np.uint32],
                       "offsets": [0, 16, 32, 48, 52], "itemsize": 64})

#: Kernel arguments that travel together, in their order: <GROUP>_PARAMS in a kernel's
#: parameter list declares them, <GROUP>_NAMES lists them (a struct's initialiser),
#: <GROUP>_FIELDS declares them as struct fields (cl/render/surface.h's SceneData); the host
#: passes ``DeviceScene.args(group)``, the renderer's path state or the cache's
#: ``kernel_args()``.
ARG_GROUPS = {
    "SCENE": (("tris", "__global const float *"), ("tri_info", "__global const int2 *"),
              ("tri_uv", "__global const float4 *"), ("tri_n", "__global const float4 *"),
              ("materials", "__global const float4 *"),
              ("tex_records", "__global const float4 *"),
              ("texels", "__global const tex_texel_t *")),
    "LIGHTS": (("light_rec", "__global const float4 *"),
               ("light_cdf", "__global const float *"), ("num_lights", "int"),
               ("env", "__global const float *")),
    "PATH": (("ray_o", "__global float4 *"), ("ray_d", "__global float4 *"),
             ("beta", "__global float4 *"), ("L", "__global float4 *"),
             ("rng", "__global ulong *")),
    "SHADOW": (("shadow_o", "__global float4 *"), ("shadow_d", "__global float4 *"),
               ("shadow_c", "__global float4 *")),
    "CACHE": (("cache_start", "__global const uint *"), ("cache_count", "__global const uint *"),
              ("cache_rows", "__global const float *"), ("cache_grid", "CacheGrid")),
}

#: Every scalar the header defines, by name (struct layouts and argument groups apart).
CONSTANTS = {
    **{f"MAT_KIND_{k.upper()}": i for i, k in enumerate(MAT_KINDS)},
    **{f"FILTER_{k.upper()}": i + 1 for i, k in enumerate(FILTER_KINDS)},
    **{k: v for k, v in globals().items() if k.startswith(("MAT_", "TEX_", "NODE_", "TRI_",
                                                           "CELL_", "CACHE_", "PART_"))
       and isinstance(v, int)},
    "EMITTER_ROWS": EMITTER_ROWS, "LIGHT_ROWS": LIGHT_ROWS, "LIGHT_KIND_POINT": LIGHT_KIND_POINT,
    "LIGHT_KIND_DISTANT": LIGHT_KIND_DISTANT, "LIGHT_KIND_INFINITE": LIGHT_KIND_INFINITE,
    "GRID_EMPTY": GRID_EMPTY, "ENV_HEADER": ENV_HEADER, "ENV_LAYOUT_PBRT": ENV_LAYOUT_PBRT,
    "ENV_LAYOUT_MITSUBA": ENV_LAYOUT_MITSUBA, "ENV_LAYOUT_EQUAL_AREA": ENV_LAYOUT_EQUAL_AREA,
}

_C_TYPES = {np.dtype(np.float32): "float", np.dtype(np.int32): "int",
            np.dtype(np.uint32): "uint"}


def _c_value(value: int) -> str:
    return f"{value:#x}u" if value > 0x7FFFFFFF else str(value)


def _c_struct(name: str, dtype: np.dtype) -> str:
    """The C struct of a numpy record, field for field (the test compares the offsets)."""
    fields = []
    for field in dtype.names:
        sub, _ = dtype.fields[field]
        base, shape = (sub.base, sub.shape) if sub.shape else (sub, ())
        fields.append(f"{_C_TYPES[base]}{shape[0] if shape else ''} {field};")
    return "typedef struct {\n    " + "\n    ".join(fields) + f"\n}} {name};"


def header() -> str:
    """The text of ``core/layouts.h``."""
    lines = ["/* layouts.h - generated from clcache/core/layouts.py: edit that, not this. */",
             "#ifndef CLCACHE_LAYOUTS_H", "#define CLCACHE_LAYOUTS_H"]
    lines += [f"#define {k} {_c_value(v)}" for k, v in sorted(CONSTANTS.items())]
    lines.append(_c_struct("CacheGrid", CACHE_GRID))
    for group, args in ARG_GROUPS.items():
        params = (f"{t}{n}" if t.endswith("*") else f"{t} {n}" for n, t in args)
        lines.append(f"#define {group}_PARAMS " + ", ".join(params))
        lines.append(f"#define {group}_NAMES " + ", ".join(n for n, _ in args))
        fields = (f"{t}{n};" if t.endswith("*") else f"{t} {n};" for n, t in args)
        lines.append(f"#define {group}_FIELDS " + " ".join(fields))
    lines.append("#endif")
    return "\n".join(lines) + "\n"
