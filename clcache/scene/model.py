"""The in-memory scene every loader produces and every later stage consumes.

Geometry is one triangle soup with per-face material and emitter indices; the camera follows
pbrt's conventions (camera space: +x right in the image, +y up, +z forward; ``fov`` spans the
axis ``fov_axis`` names, pbrt's shorter one by default). ``max_depth`` counts scattering events as pbrt does (1 = direct light
only; Mitsuba's ``max_depth`` is one more).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.checks import MAX_COORD
from ..core.errors import UserError
from ..core.layouts import FILTER_KINDS


@dataclass
class Texture:
    """A reflectance source. ``kind``: "constant" (``value``), "image" (``filename``, sRGB
    decoded when ``srgb``), "checkerboard" (``tex1``/``tex2`` alternating on a uv grid), each
    with uv ``uscale``/``vscale``/``udelta``/``vdelta`` and an optional constant ``scale``."""
    kind: str
    value: tuple[float, float, float] = (1.0, 1.0, 1.0)
    filename: str = ""
    srgb: bool = True
    tex1: "Texture | None" = None
    tex2: "Texture | None" = None
    uscale: float = 1.0
    vscale: float = 1.0
    udelta: float = 0.0
    vdelta: float = 0.0
    scale: float = 1.0
    where: str = ""  # file:line of its declaration, for messages


@dataclass
class Material:
    """A surface. ``kind`` and its ``params`` (pbrt-v4 names; colours are RGB tuples or
    Textures):
    - diffuse: reflectance
    - dielectric: eta (float), roughness (alpha, 0 = smooth), distribution
    - (conductor, rough dielectric) masking: "separable" for Mitsuba 3's Smith G1 G1, else
      pbrt's height-correlated form
    - (any kind) mask: an alpha mask's opacity (float or Texture: pbrt's shape "alpha",
      Mitsuba's mask); bump (a height Texture) with bump_scale and bump_rule ("mitsuba" or
      pbrt's), or normalmap (a Texture of 2 n - 1)
    - mirror: reflectance
    - conductor: eta (rgb), k (rgb), uroughness, vroughness (alpha, already remapped),
      distribution ("ggx" | "beckmann"), reflectance (multiplier, default 1)
    - substrate (pbrt-v3 FresnelBlend): Kd, Ks, uroughness, vroughness (alpha)
    - uber (pbrt-v3, as the bedroom uses it): Kd, opacity (rgb; 1 - opacity passes straight
      through)
    - plastic (pbrt-v3): Kd, Ks, uroughness (alpha, remapped; GGX)
    - roughplastic (Mitsuba 3's plastic, alpha 0, and roughplastic): Kd, Ks (its
      diffuse_ and specular_reflectance), eta (interior / exterior), alpha, distribution,
      nonlinear
    ``twosided``: Mitsuba's twosided wrapper (the back face shades like the front); pbrt
    materials are two-sided already. ``reflectance`` is kept for the diffuse case."""
    name: str
    kind: str = "diffuse"
    reflectance: tuple[float, float, float] = (0.5, 0.5, 0.5)
    params: dict = field(default_factory=dict)
    twosided: bool = True
    where: str = ""  # file:line of its declaration, for messages


@dataclass
class Emitter:
    """Diffuse area emitter: constant radiance on the side of the geometric normal, or both."""
    radiance: tuple[float, float, float]
    twosided: bool = False


@dataclass(frozen=True)
class PixelFilter:
    """The pixel reconstruction filter, separable, in pixels: ``box`` and ``tent`` (pbrt's
    triangle) of ``radius``; ``gaussian`` exp(-x^2 / 2 sigma^2) less its value at the radius
    (pbrt-v3/v4 and Mitsuba alike); ``mitchell`` with ``b``, ``c`` (Catmull-Rom: b 0, c 0.5).
    ``splat``: each sample adds to every pixel in reach, weighted, and a pixel is its weighted
    mean (Mitsuba 3, pbrt-v3); otherwise each sample's offset is drawn from the filter and
    counts for its own pixel (pbrt-v4). Both converge to the same image."""
    kind: str = "box"
    radius: tuple[float, float] = (0.5, 0.5)
    sigma: float = 0.5
    b: float = 1 / 3
    c: float = 1 / 3
    splat: bool = True

    def problem(self) -> str | None:
        if self.kind not in FILTER_KINDS:
            return f"unknown filter {self.kind!r} (one of {', '.join(FILTER_KINDS)})"
        if not all(0.0 < r <= 16.0 for r in self.radius):
            return f"filter radius must be in (0, 16] pixels, got {self.radius}"
        if self.kind == "gaussian" and not 0.0 < self.sigma < math.inf:
            return f"gaussian filter sigma must be > 0, got {self.sigma}"
        if self.kind == "mitchell" and not all(math.isfinite(v) for v in (self.b, self.c)):
            return f"mitchell filter B and C must be finite, got {self.b}, {self.c}"
        return None


#: The axes a camera's field of view may span (Mitsuba's fov_axis values)
FOV_AXES = ("x", "y", "diagonal", "smaller", "larger")


@dataclass
class Camera:
    to_world: np.ndarray  # 4x4 camera-to-world
    fov: float            # degrees, along fov_axis of the image rendered
    #: the axis ``fov`` spans, as Mitsuba's fov_axis: x, y, diagonal, smaller (pbrt's rule),
    #: larger; applied at the render's resolution, whichever it is
    fov_axis: str = "smaller"
    #: thin lens (pbrt lensradius / focaldistance, Mitsuba thinlens): the lens's radius (0: a
    #: pinhole) and the distance of the plane in focus along the view axis, camera units
    lens_radius: float = 0.0
    focal_distance: float = 1e6

    @property
    def position(self) -> np.ndarray:
        return self.to_world[:3, 3]


def used_vertices(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The vertices some face uses (by a mask, far cheaper than np.unique: docs/PERF.md: Scene
    loading)."""
    mask = np.zeros(len(vertices), bool)
    mask[np.asarray(faces).reshape(-1)] = True
    return vertices[mask]


def box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of (N, 3) points, per column: min(axis=0) over rows is much slower
    (docs/PERF.md: Scene loading)."""
    return (np.array([points[:, k].min() for k in range(3)]),
            np.array([points[:, k].max() for k in range(3)]))


def emission_problem(radiance) -> str | None:
    """Why ``radiance`` cannot be an emitter's (None if it can): every channel >= 0 and
    finite in float32 (the device's type), or the image would carry NaN, Inf or negative
    light."""
    r = np.asarray(radiance, np.float64).reshape(-1)
    if r.size != 3 or not ((r >= 0) & (r <= np.finfo(np.float32).max)).all():  # NaN fails
        return (f"radiance must be three finite numbers >= 0 (below float32's "
                f"{float(np.finfo(np.float32).max):.4g}), got {tuple(r.tolist())}")
    return None


def fov_problem(fov) -> str | None:
    """Why ``fov`` (degrees) cannot be a perspective camera's (None if it can)."""
    if not (isinstance(fov, (int, float, np.floating)) and 0 < fov < 180):
        return f"fov must be in (0, 180) degrees, got {fov!r}"
    return None


def screen_scale(fov_deg: float, width: int, height: int,
                 axis: str = "smaller") -> tuple[float, float]:
    """Half extents of the screen window at unit distance, ``fov_deg`` spanning ``axis`` of a
    ``width`` x ``height`` image (Mitsuba's fov_axis; pbrt's fov spans the smaller axis)."""
    t = math.tan(math.radians(fov_deg) / 2)
    aspect = width / height
    if axis in ("smaller", "larger"):
        axis = "x" if (width <= height) == (axis == "smaller") else "y"
    if axis == "x":
        return t, t / aspect
    if axis == "y":
        return t * aspect, t
    d = math.hypot(width, height)  # diagonal
    return t * width / d, t * height / d


def lens_problem(radius, focal) -> str | None:
    """Why a thin lens of ``radius`` focused at ``focal`` cannot be rendered (None if it can):
    the kernels hold both in float32, scaled to the scene."""
    if not (math.isfinite(radius) and 0 <= radius <= MAX_COORD):
        return f"the lens radius must be a finite number >= 0, got {radius!r}"
    if not (math.isfinite(focal) and 0 < focal <= MAX_COORD):
        return f"the focal distance must be a finite number > 0, got {focal!r}"
    return None


def look_at(eye, target, up) -> np.ndarray:
    """Camera-to-world matrix of pbrt's ``LookAt`` (right = up x dir, as pbrt computes it)."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    d = target - eye
    if np.linalg.norm(d) == 0:
        raise UserError("look_at: eye and target coincide")
    d /= np.linalg.norm(d)
    right = np.cross(up / np.linalg.norm(up), d)
    n = np.linalg.norm(right)
    if n == 0:
        raise UserError("look_at: up vector is parallel to the viewing direction")
    right /= n
    new_up = np.cross(d, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, new_up, d, eye
    return m


#: Spot falloffs: none (a point light), pbrt-v3's ((cos - cos_total) / (cos_start -
#: cos_total))^4, pbrt-v4's smoothstep between the two cosines, Mitsuba's linear in the angle
FALLOFFS = ("none", "pbrt3", "pbrt4", "mitsuba")


@dataclass
class PointLight:
    """A point light (``falloff`` "none", all directions) or a spot light (its cone about
    ``direction``: full intensity within ``cos_start``, none past ``cos_total``). Intensity is
    radiant intensity (W/sr per channel), the file's scale applied."""
    position: tuple[float, float, float]
    intensity: tuple[float, float, float]
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    cos_total: float = -1.0
    cos_start: float = -1.0
    falloff: str = "none"
    where: str = ""


@dataclass
class DistantLight:
    """A distant (sun) light: parallel light travelling along unit ``direction``, of
    ``irradiance`` (W/m^2 per channel) on a surface facing it, the file's scale applied."""
    direction: tuple[float, float, float]
    irradiance: tuple[float, float, float]
    where: str = ""


@dataclass
class InfiniteLight:
    """An environment: light arriving from every direction, ``radiance`` (the file's scale
    applied) alone (pbrt's infinite light without a map, Mitsuba's constant emitter) or times
    an ``image``: a latitude-longitude map, (H, W, 3) float32 linear RGB, row 0 at the map's
    +z (theta 0), columns phi = 0 .. 2 pi from its +x towards +y (pbrt-v3's convention);
    ``to_map`` (3x3, orthogonal) turns a world direction into the map's frame; ``layout``
    places the texels: "pbrt" (texel centres at ((x + 1/2) / W, (y + 1/2) / H), wrapping in
    both), "mitsuba" (rows on theta = y pi / (H - 1), clamped at the poles) or "equal-area"
    (pbrt-v4: a square in Clarberg's equal-area octahedral mapping of the map's frame, not
    lat-long)."""
    radiance: tuple[float, float, float]
    where: str = ""
    image: np.ndarray | None = None
    to_map: np.ndarray | None = None
    layout: str = "pbrt"


@dataclass
class Scene:
    name: str
    vertices: np.ndarray          # (V,3) float64
    faces: np.ndarray             # (F,3) int64
    face_material: np.ndarray     # (F,) int32 into materials
    face_emitter: np.ndarray      # (F,) int32 into emitters, -1 for none
    materials: list[Material]
    emitters: list[Emitter]
    camera: Camera
    resolution: tuple[int, int] = (256, 256)
    spp: int = 64
    max_depth: int = 7
    source: str = ""
    warnings: list[str] = field(default_factory=list)
    uv: np.ndarray | None = None        # (V,2) per-vertex texture coordinates, if any
    normals: np.ndarray | None = None   # (V,3) per-vertex shading normals, if any
    pixel_filter: PixelFilter = PixelFilter()
    #: lights the file declares of kinds not rendered ("file:line (kind)")
    dropped_lights: list[str] = field(default_factory=list)
    point_lights: list[PointLight] = field(default_factory=list)
    distant_lights: list[DistantLight] = field(default_factory=list)
    infinite_lights: list[InfiniteLight] = field(default_factory=list)

    @property
    def has_light(self) -> bool:
        """Whether any light is rendered (area, point, spot, distant or infinite)."""
        return bool(self.emitters or self.point_lights or self.distant_lights or
                    self.infinite_lights)

    @property
    def num_triangles(self) -> int:
        return len(self.faces)

    def check(self) -> None:
        """ValueError naming the first emitter or camera setting that cannot be rendered
        (the loaders say so with file and line first; this covers scenes built in code)."""
        for i, e in enumerate(self.emitters):
            problem = emission_problem(e.radiance)
            if problem:
                raise UserError(f"scene {self.name!r}: emitter {i}: {problem}")
        problem = fov_problem(self.camera.fov)
        if problem:
            raise UserError(f"scene {self.name!r}: camera: {problem}")
        if not np.isfinite(self.camera.to_world).all():
            raise UserError(f"scene {self.name!r}: camera: the transform is not finite")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the vertices the faces use (of all vertices where there is no face)."""
        if len(self.vertices) == 0:
            return np.zeros(3), np.zeros(3)
        return box(used_vertices(self.vertices, self.faces) if len(self.faces)
                   else self.vertices)

    def extent(self) -> float:
        """Largest side of the geometry's bounding box (0 for an empty scene)."""
        lo, hi = self.bounds()
        return float(np.max(hi - lo))

    def features(self) -> list[str]:
        """Material kinds used by at least one face: these, and only these, get compiled."""
        used = np.unique(self.face_material) if len(self.face_material) else []
        return sorted({self.materials[i].kind for i in used})

    def transformed(self, scale: float) -> "Scene":
        """This scene uniformly scaled about the origin (geometry and camera alike)."""
        cam = self.camera.to_world.copy()
        cam[:3, 3] *= scale
        # a point light's irradiance falls as 1/d^2: intensity x scale^2 keeps the image
        lights = [replace(p, position=tuple(np.asarray(p.position) * scale),
                          intensity=tuple(np.asarray(p.intensity) * scale ** 2))
                  for p in self.point_lights]
        return Scene(**{**self.__dict__, "vertices": self.vertices * scale,
                        "point_lights": lights,
                        "camera": replace(self.camera, to_world=cam,
                                          lens_radius=self.camera.lens_radius * scale,
                                          focal_distance=self.camera.focal_distance * scale),
                        "warnings": list(self.warnings)})
