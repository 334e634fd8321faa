"""Mitsuba 3 XML scene loader (also reads the camelCase names of Mitsuba 0.6 files);
``load_scene`` calls it for ``.xml`` files.

Supported: ``<default>`` and ``$name`` substitution, ``<include>``; ``sensor`` perspective
(``fov``/``fov_axis``/``focal_length``, ``to_world``) with ``film`` (width, height; its
``rfilter`` box, tent, gaussian, mitchell, catmullrom, default gaussian as in Mitsuba 3) and
``sampler`` (sample_count); ``integrator`` (max_depth; ours = Mitsuba's - 1, -1 -> 1000);
shapes ``obj``, ``ply``, ``rectangle``, ``cube`` (``to_world``, ``face_normals``,
``flip_normals``, ``flip_tex_coords``) with a nested ``bsdf``/``<ref id>`` and an ``area``
emitter; BSDFs ``diffuse``, ``dielectric``/``roughdielectric``, ``thindielectric``,
``conductor``/``roughconductor``, ``plastic``/``roughplastic``, ``mask``, ``bumpmap``,
``normalmap``, ``twosided``; textures ``bitmap`` and ``checkerboard`` (with ``to_uv``). Everything else is
listed once in ``Scene.warnings`` with file:line; an unsupported BSDF on geometry is a
SceneError unless ``substitute_unsupported``.

Conventions (see ``meshes.py``): Mitsuba's camera space has +x pointing left, so the camera's
``to_world`` is multiplied by diag(-1, 1, 1, 1); its fov is converted to the shorter image axis.
Mitsuba's uv (v down in the image) are stored as (u, 1 - v); its checkerboard (squares of 1/2
in ``to_uv`` space) becomes a pbrt-style checkerboard with doubled scales. A Mitsuba BSDF is
one-sided unless wrapped in ``twosided`` (``Material.twosided``). Rectangles face +z in object
space (normal transformed by the inverse transpose, as Mitsuba does: their winding is reversed
under a mirroring ``to_world``); meshes keep the file's winding.
"""
from __future__ import annotations

import math
import re
import xml.parsers.expat as expat
from dataclasses import dataclass, field, replace
import os
from pathlib import Path

import numpy as np

from ..core.checks import MAX_DEPTH
from .errors import SceneError
from .shapes import disk_mesh, silhouette_tolerance, sphere_mesh
from .reads import read_scene_file
from .meshes import (IMAGE_EXTS, LINEAR_IMAGE_EXTS, angle_weighted_normals, LoaderBase,
                     resolve_file, reverse_faces, rotate, scale, scene_name, swaps_handedness,
                     texture_mean, transform_normals, transform_points, transform_problem,
                     translate)
from .model import (FOV_AXES, Camera, DistantLight, Emitter, InfiniteLight, PixelFilter,
                    PointLight, Texture, emission_problem, fov_problem, lens_problem,
                    look_at)
from ..core.errors import UserError

BIG_DEPTH = 1000

# ---------------------------------------------------------------------------------------------
# XML with line numbers


@dataclass
class Node:
    tag: str
    attrs: dict
    line: int
    file: str
    children: list = field(default_factory=list)

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}"


#: Deepest element nesting read (Mitsuba's own scenes nest a few levels)
MAX_NESTING = 64


def parse_xml(path: Path, display: str, where: str = "") -> Node:
    """The document's root element as a Node tree (every node knows its file and line)."""
    data = read_scene_file(path, display, where)
    p = expat.ParserCreate()
    stack: list[Node] = []
    root: list[Node] = []

    def start(tag, attrs):
        if len(stack) >= MAX_NESTING:  # the loader recurses into each element
            raise SceneError(f"{display}:{p.CurrentLineNumber}: elements nested deeper than "
                             f"{MAX_NESTING}")
        n = Node(tag, dict(attrs), p.CurrentLineNumber, display)
        (stack[-1].children if stack else root).append(n)
        stack.append(n)

    def end(tag):
        stack.pop()

    p.StartElementHandler = start
    p.EndElementHandler = end
    try:
        p.Parse(data, True)
    except expat.ExpatError as e:
        raise SceneError(f"{display}:{e.lineno}: XML error: {expat.ErrorString(e.code)}") \
            from None
    except SceneError:
        raise
    except (LookupError, ValueError):  # an encoding declaration Python does not know
        raise SceneError(f"{display}:1: XML error: unknown or unsupported encoding in the "
                         f"XML declaration (UTF-8 is what Mitsuba writes)") from None
    if not root:
        raise SceneError(f"{display}: empty XML document")
    return root[0]


# ---------------------------------------------------------------------------------------------
# Tables

# Mitsuba 0.6 camelCase names -> Mitsuba 3 names.
ALIASES = {"toWorld": "to_world", "sampleCount": "sample_count", "maxDepth": "max_depth",
           "intIOR": "int_ior", "extIOR": "ext_ior", "specularReflectance":
           "specular_reflectance", "specularTransmittance": "specular_transmittance",
           "diffuseReflectance": "diffuse_reflectance", "faceNormals": "face_normals",
           "fovAxis": "fov_axis", "flipNormals": "flip_normals", "flipTexCoords":
           "flip_tex_coords", "filterType": "filter_type", "wrapMode": "wrap_mode",
           "alphaU": "alpha_u", "alphaV": "alpha_v", "focalLength": "focal_length",
           "nearClip": "near_clip", "farClip": "far_clip", "rrDepth": "rr_depth",
           "hideEmitters": "hide_emitters", "strictNormals": "strict_normals",
           "fileFormat": "file_format", "pixelFormat": "pixel_format", "componentFormat":
           "component_format", "sampleVisible": "sample_visible"}

IOR = {"vacuum": 1.0, "helium": 1.00004, "hydrogen": 1.00013, "air": 1.00028,
       "carbon dioxide": 1.00045, "water": 1.3330, "acetone": 1.36, "ethanol": 1.361,
       "carbon tetrachloride": 1.461, "glycerol": 1.4729, "benzene": 1.501,
       "silicone oil": 1.52045, "bromine": 1.661, "water ice": 1.31, "fused quartz": 1.458,
       "pyrex": 1.470, "acrylic glass": 1.49, "polypropylene": 1.49, "bk7": 1.5046,
       "sodium chloride": 1.544, "amber": 1.55, "pet": 1.575, "diamond": 2.419}

CONDUCTORS = {
    "Cu": ((0.200438, 0.924033, 1.10221), (3.91295, 2.45285, 2.14219)),
    "Au": ((0.143119, 0.374957, 1.44248), (3.98316, 2.38572, 1.60322)),
    "Ag": ((0.155265, 0.116723, 0.138342), (4.82835, 3.12225, 2.14696)),
    "Al": ((1.65746, 0.880369, 0.521229), (9.22387, 6.26952, 4.837)),
    "none": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
}

PROPERTY_TAGS = {"integer", "float", "boolean", "string", "rgb", "srgb", "spectrum", "vector",
                 "point", "transform", "texture", "ref"}

# Mitsuba's cube (src/shapes/cube.cpp): 24 vertices, outward normals, uv per face.
_CUBE_V = np.array([
    [1, -1, -1], [1, -1, 1], [-1, -1, 1], [-1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, 1, 1],
    [1, 1, 1], [1, -1, -1], [1, 1, -1], [1, 1, 1], [1, -1, 1], [1, -1, 1], [1, 1, 1],
    [-1, 1, 1], [-1, -1, 1], [-1, -1, 1], [-1, 1, 1], [-1, 1, -1], [-1, -1, -1], [1, 1, -1],
    [1, -1, -1], [-1, -1, -1], [-1, 1, -1]], np.float64)
_CUBE_N = np.repeat(np.array([[0, -1, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1], [-1, 0, 0],
                              [0, 0, -1]], np.float64), 4, axis=0)
_CUBE_UV = np.tile(np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float64), (6, 1))
_CUBE_F = np.array([[0, 1, 2], [3, 0, 2], [4, 5, 6], [7, 4, 6], [8, 9, 10], [11, 8, 10],
                    [12, 13, 14], [15, 12, 14], [16, 17, 18], [19, 16, 18], [20, 21, 22],
                    [23, 20, 22]], np.int64)

_RECT_V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float64)
_RECT_UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)   # Mitsuba's (x+1)/2, (y+1)/2
_RECT_F = np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def _flip_v(uv):
    """Mitsuba uv (v down in the image) -> ours (pbrt: v up)."""
    out = np.array(uv, np.float64, copy=True)
    out[:, 1] = 1.0 - out[:, 1]
    return out


def _as_texture(c) -> Texture:
    return c if isinstance(c, Texture) else Texture("constant", value=tuple(c))


def _number(text: str) -> float:
    """float(text), finite only: "nan", "inf" or 1e999 is never a meaningful parameter."""
    v = float(text)
    if not math.isfinite(v):
        raise UserError(f"{text.strip()!r} is not a finite number")
    return v


def _numbers(text: str) -> list[float]:
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    return [_number(p) for p in parts]


def _srgb_decode(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# ---------------------------------------------------------------------------------------------
# Loader

@dataclass
class BsdfDef:
    name: str
    type: str
    where: str
    kind: str | None = None
    params: dict = field(default_factory=dict)
    twosided: bool = False
    reason: str = ""


DEFAULT_BSDF = BsdfDef("default", "diffuse", "(default)", "diffuse",
                       {"reflectance": (0.5, 0.5, 0.5)}, False)
#: an emitter's shape without a BSDF reflects nothing in Mitsuba 3 (its default diffuse BSDF
#: has reflectance 0 there)
DEFAULT_EMITTER_BSDF = BsdfDef("default-emitter", "diffuse", "(default)", "diffuse",
                               {"reflectance": (0.0, 0.0, 0.0)}, False)


class Props:
    """The named properties of one object element, with usage tracking."""

    def __init__(self, node: Node, loader: "MitsubaLoader", owner: str):
        self.node, self.loader, self.owner = node, loader, owner
        self.items: dict[str, Node] = {}
        self.objects: list[Node] = []     # nested plugin objects (and unnamed refs)
        self.used: set[str] = set()
        for c in node.children:
            if c.tag in PROPERTY_TAGS and "name" in c.attrs:
                name = loader.attr(c, "name")
                self.items[ALIASES.get(name, name)] = c
            else:
                self.objects.append(c)

    def node_of(self, name: str) -> Node | None:
        n = self.items.get(name)
        if n is not None:
            self.used.add(name)
        return n

    def has(self, name: str) -> bool:
        return name in self.items

    def mark(self, *names: str) -> None:
        self.used.update(n for n in names if n in self.items)

    def _err(self, n: Node, what: str):
        raise SceneError(f"{n.where}: {self.owner}: property {n.attrs.get('name')!r} {what}")

    def value(self, n: Node) -> str:
        if "value" not in n.attrs:
            self._err(n, "has no value")
        return self.loader.attr(n, "value")

    def float(self, name: str, default):
        n = self.node_of(name)
        if n is None:
            return default
        if n.tag not in ("float", "integer", "spectrum", "rgb"):
            self._err(n, f"should be a float, not <{n.tag}>")
        try:
            v = _numbers(self.value(n))
        except ValueError:
            self._err(n, f"is not a finite number: {self.value(n)!r}")
        if len(v) != 1:
            self._err(n, "expects one number")
        return v[0]

    def int(self, name: str, default):
        v = self.float(name, None)
        if v is None:
            return default
        if v != int(v):
            self._err(self.items[name], "expects an integer")
        return int(v)

    def bool(self, name: str, default: bool) -> bool:
        n = self.node_of(name)
        if n is None:
            return default
        s = self.value(n).strip().lower()
        if s not in ("true", "false", "1", "0"):
            self._err(n, f"expects true or false, got {s!r}")
        return s in ("true", "1")

    def string(self, name: str, default):
        n = self.node_of(name)
        if n is None:
            return default
        return self.value(n)

    def transform(self, name: str) -> np.ndarray | None:
        n = self.node_of(name)
        if n is None:
            return None
        if n.tag != "transform":
            self._err(n, f"should be a <transform>, not <{n.tag}>")
        return self.loader.transform(n)

    def point(self, name: str, default):
        """A <point> (x, y, z attributes, or value="x, y, z")."""
        n = self.node_of(name)
        if n is None:
            return default
        try:
            v = _numbers(n.attrs["value"]) if "value" in n.attrs else \
                [float(self.loader.attr(n, k, "0")) for k in ("x", "y", "z")]
        except ValueError:
            self._err(n, "is not three finite numbers")
        if len(v) != 3 or not all(math.isfinite(x) for x in v):
            self._err(n, "expects three finite numbers")
        return np.array(v, np.float64)

    def color(self, name: str, default, allow_texture=True):
        n = self.node_of(name)
        if n is None:
            return default
        return self.loader.color(n, self.owner, allow_texture)

    def unused(self) -> list[Node]:
        return [n for k, n in self.items.items() if k not in self.used]


class MitsubaLoader(LoaderBase):
    def __init__(self, path: Path, skip_missing: bool, substitute_unsupported: bool):
        super().__init__(path, skip_missing, substitute_unsupported)
        self.params: dict[str, str] = {}
        self.ids: dict[str, tuple[str, object]] = {}
        self.camera = None
        self.analytic: list = []  # (tessellate, material, emitter, where) until the sensor
        self.pixel_filter = PixelFilter("gaussian", (2.0, 2.0), 0.5)  # Mitsuba 3's default
        self.resolution = (768, 576)
        self.spp = 4
        self.max_depth = BIG_DEPTH
        self.depth_seen = False
        self.include_depth = 0

    # -- basics --------------------------------------------------------------------------------

    def attr(self, node: Node, key: str, default=None) -> str:
        if key not in node.attrs:
            if default is not None:
                return default
            raise SceneError(f"{node.where}: <{node.tag}> needs a {key!r} attribute")
        v = node.attrs[key]

        def sub(m):
            name = m.group(1)
            if name not in self.params:
                raise SceneError(f"{node.where}: <{node.tag} {key}=\"{v}\">: ${name} is not "
                                 f"defined (no <default name=\"{name}\" ...>)")
            return self.params[name]
        return re.sub(r"\$([A-Za-z_][A-Za-z0-9_]*)", sub, v)

    def report_unused(self, props: Props) -> None:
        for n in props.unused():
            name = n.attrs.get("name")
            self.warn(("prop", props.owner, name), n.where,
                      f"{props.owner}: property <{n.tag} name=\"{name}\"> is not supported "
                      f"(ignored)")

    def _vec(self, node: Node, key: str, default=None):
        if key not in node.attrs:
            if default is None:
                raise SceneError(f"{node.where}: <{node.tag}> needs a {key!r} attribute")
            return np.asarray(default, np.float64)
        try:
            v = _numbers(self.attr(node, key))
        except ValueError:
            raise SceneError(f"{node.where}: <{node.tag} {key}=...>: not numbers") from None
        if len(v) != 3:
            raise SceneError(f"{node.where}: <{node.tag} {key}=...>: expects 3 numbers")
        return np.asarray(v, np.float64)

    def _xyz(self, node: Node, default: float):
        if "value" in node.attrs:
            try:
                v = _numbers(self.attr(node, "value"))
            except SceneError:
                raise
            except ValueError as e:
                raise SceneError(f"{node.where}: <{node.tag} value=...>: {e}") from None
            if len(v) == 1 and node.tag == "scale":
                v = v * 3
            if len(v) != 3:
                raise SceneError(f"{node.where}: <{node.tag} value=...>: expects 3 numbers")
            return v
        try:
            return [_number(self.attr(node, k, str(default))) for k in ("x", "y", "z")]
        except ValueError:
            raise SceneError(f"{node.where}: <{node.tag}>: x/y/z must be finite numbers") \
                from None

    # -- values --------------------------------------------------------------------------------

    def transform(self, node: Node) -> np.ndarray:
        """A <transform>: its operations compose left to right as in Mitsuba (each new one is
        applied after the previous ones)."""
        m = np.eye(4)
        for op in node.children:
            if op.tag == "translate":
                t = translate(*self._xyz(op, 0.0))
            elif op.tag == "scale":
                t = scale(*self._xyz(op, 1.0))
            elif op.tag == "rotate":
                axis = self._xyz(op, 0.0)
                try:
                    t = rotate(_number(self.attr(op, "angle")), axis)
                except ValueError as e:
                    raise SceneError(f"{op.where}: <rotate>: {e}") from None
            elif op.tag == "matrix":
                try:
                    v = _numbers(self.attr(op, "value"))
                except ValueError:
                    raise SceneError(f"{op.where}: <matrix>: not numbers") from None
                if len(v) == 16:
                    t = np.array(v).reshape(4, 4)
                elif len(v) == 9:
                    t = np.eye(4)
                    t[:3, :3] = np.array(v).reshape(3, 3)
                else:
                    raise SceneError(f"{op.where}: <matrix>: expects 16 (or 9) numbers, got "
                                     f"{len(v)}")
            elif op.tag == "lookat":
                o, tg = self._vec(op, "origin"), self._vec(op, "target")
                up = self._vec(op, "up", (0.0, 1.0, 0.0))
                try:
                    t = look_at(o, tg, up)
                except ValueError as e:
                    raise SceneError(f"{op.where}: <lookat>: {e}") from None
            else:
                raise SceneError(f"{op.where}: <transform>: unknown operation <{op.tag}>")
            with np.errstate(all="ignore"):
                m = t @ m
            problem = transform_problem(m)
            if problem:
                raise SceneError(f"{op.where}: <{op.tag}>: {problem}")
        return m

    def color(self, n: Node, owner: str, allow_texture=True):
        """An RGB tuple or a Texture from a property node."""
        if n.tag in ("rgb", "srgb"):
            try:
                v = _numbers(self.attr(n, "value"))
            except ValueError:
                raise SceneError(f"{n.where}: <{n.tag}>: not finite numbers") from None
            if len(v) == 1:
                v = v * 3
            if len(v) != 3:
                raise SceneError(f"{n.where}: <{n.tag}>: expects 1 or 3 numbers")
            if n.tag == "srgb":
                v = list(_srgb_decode(v))
            return tuple(float(x) for x in v)
        if n.tag in ("float", "integer"):
            v = self._finite(n, owner, lambda: _number(self.attr(n, "value")))
            return (v, v, v)
        if n.tag == "spectrum":
            if "filename" in n.attrs:
                self.warn(("spectrumfile",), n.where,
                          f"{owner}: spectra from files are not supported: using 0.5")
                return (0.5, 0.5, 0.5)
            text = self.attr(n, "value")
            if ":" not in text:
                v = self._finite(n, owner, lambda: _numbers(text)[0])
                return (v, v, v)
            pairs = [p.split(":") for p in re.split(r"[,\s]+", text.strip()) if p]
            vals = self._finite(n, owner, lambda: [_number(b) for _, b in pairs])
            mean = float(np.mean(vals))
            self.warn(("spectrum", owner, n.attrs.get("name")), n.where,
                      f"{owner}: sampled spectrum approximated by its mean value {mean:g}")
            return (mean, mean, mean)
        if n.tag == "texture":
            if not allow_texture:
                raise SceneError(f"{n.where}: {owner}: a texture is not supported here")
            return self.texture(n)
        if n.tag == "ref":
            obj = self.ids.get(self.attr(n, "id"))
            if obj is None:
                raise SceneError(f"{n.where}: {owner}: unknown id {self.attr(n, 'id')!r}")
            if obj[0] != "texture":
                raise SceneError(f"{n.where}: {owner}: id {self.attr(n, 'id')!r} is a "
                                 f"{obj[0]}, not a texture")
            if not allow_texture:
                raise SceneError(f"{n.where}: {owner}: a texture is not supported here")
            return obj[1]
        raise SceneError(f"{n.where}: {owner}: <{n.tag}> is not a colour")

    @staticmethod
    def _finite(n: Node, owner: str, parse):
        """``parse()``, its ValueError (not a finite number) as a SceneError at ``n``."""
        try:
            return parse()
        except ValueError as e:
            raise SceneError(f"{n.where}: {owner}: <{n.tag}>: {e}") from None

    def texture(self, n: Node) -> Texture:
        ttype = self.attr(n, "type")
        props = Props(n, self, f'texture "{ttype}"')
        tex = None
        to_uv = props.transform("to_uv")
        if to_uv is None:
            to_uv = np.eye(4)
        if ttype == "bitmap":
            fname = props.string("filename", None)
            if fname is None:
                raise SceneError(f"{n.where}: texture \"bitmap\" without a filename")
            path = self._resolve(fname)
            real = resolve_file(path, IMAGE_EXTS, n.where, self.diag, "image")
            raw = props.bool("raw", False)
            wrap = props.string("wrap_mode", "repeat")
            if wrap != "repeat":
                self.warn(("wrap", wrap), n.where, f"texture \"bitmap\": wrap_mode {wrap!r} "
                                                   f"is not supported: repeat is used")
            if props.has("filter_type"):
                props.mark("filter_type")
                self.warn("texfilter", n.where,
                          "texture \"bitmap\": filter_type ignored: the renderer does its own "
                          "texture lookup")
            if real is None:
                if not self.skip_missing:
                    raise SceneError(f"{n.where}: texture \"bitmap\": image file {fname!r} not "
                                     f"found (--skip-missing uses a constant 0.5)")
                self.diag.skipped.append(f"{fname} (texture, {n.where}; replaced by constant "
                                         f"0.5)")
                tex = Texture("constant", value=(0.5, 0.5, 0.5))
            else:
                srgb = (not raw) and real.suffix.lower() not in LINEAR_IMAGE_EXTS
                tex = Texture("image", filename=str(real.resolve()), srgb=srgb,
                              where=n.where)
                self._uv_transform(tex, to_uv, n, checker=False)
        elif ttype == "checkerboard":
            c0 = props.color("color0", (0.4, 0.4, 0.4))
            c1 = props.color("color1", (0.2, 0.2, 0.2))
            tex = Texture("checkerboard", tex1=_as_texture(c0), tex2=_as_texture(c1))
            # Mitsuba 0.6 names
            sx, sy = props.float("uscale", 1.0), props.float("vscale", 1.0)
            ox, oy = props.float("uoffset", 0.0), props.float("voffset", 0.0)
            to_uv = to_uv @ np.array([[sx, 0, 0, ox], [0, sy, 0, oy], [0, 0, 1, 0], [0, 0, 0, 1]])
            self._uv_transform(tex, to_uv, n, checker=True)
        else:
            self.warn(("texture", ttype), n.where,
                      f"texture type {ttype!r} is not supported: replaced by constant 0.5")
            props.used.update(props.items)
            tex = Texture("constant", value=(0.5, 0.5, 0.5))
        self.report_unused(props)
        if "id" in n.attrs:
            self.ids[self.attr(n, "id")] = ("texture", tex)
        return tex

    def _uv_transform(self, tex: Texture, m: np.ndarray, n: Node, checker: bool) -> None:
        """Express Mitsuba's uv' = to_uv * uv_mitsuba as pbrt's s = uscale u + udelta,
        t = vscale v + vdelta on our (v-flipped) uv."""
        if abs(m[0, 1]) > 1e-12 or abs(m[1, 0]) > 1e-12:
            self.warn(("uvrot",), n.where, "texture to_uv with rotation/shear is not "
                                           "supported: only its scale and offset are used")
        sx, sy, tx, ty = m[0, 0], m[1, 1], m[0, 3], m[1, 3]
        if checker:
            # Mitsuba: colour0 where frac(u') > 1/2 equals frac(v') > 1/2, i.e. squares of 1/2.
            # With v' = sy (1 - v) + ty and s = 2u', t = 2v': parity of floor(s) + floor(t).
            tex.uscale, tex.udelta = 2 * sx, 2 * tx
            tex.vscale, tex.vdelta = -2 * sy, 2 * (sy + ty)
            k = tex.vdelta
            if k == int(k):
                # floor(-x + k) has the parity of floor(x) + 1 + k (x not an integer): use a
                # positive scale and swap the colours when k is even
                tex.vscale, tex.vdelta = 2 * sy, 0.0
                if int(k) % 2 == 0:
                    tex.tex1, tex.tex2 = tex.tex2, tex.tex1
        else:
            # image row from the top: Mitsuba v' = sy (1 - v) + ty; pbrt 1 - t
            tex.uscale, tex.udelta = sx, tx
            tex.vscale, tex.vdelta = sy, 1.0 - sy - ty

    # -- plugins -------------------------------------------------------------------------------

    def bsdf(self, n: Node, twosided: bool = False) -> BsdfDef:
        btype = self.attr(n, "type")
        name = self.attr(n, "id", "") or f"{btype}@{Path(n.file).name}:{n.line}"
        props = Props(n, self, f'bsdf "{btype}"')
        bd = BsdfDef(name, btype, n.where, twosided=twosided)
        if btype == "twosided":
            kids = [c for c in props.objects if c.tag in ("bsdf", "ref")]
            if not kids:
                raise SceneError(f"{n.where}: bsdf \"twosided\" without a nested bsdf")
            if len(kids) > 1:
                self.warn(("twosided2",), n.where, "bsdf \"twosided\" with two different "
                                                   "BSDFs: the front one is used on both sides")
            inner = self._bsdf_or_ref(kids[0], twosided=True)
            bd = BsdfDef(name, inner.type, inner.where, inner.kind, inner.params, True,
                         inner.reason)
        elif btype in ("bumpmap", "normalmap"):
            # Mitsuba 3: the nested bsdf, its shading normal bent by the nested texture (a
            # height field times "scale", or tangent-space normals 2 rgb - 1)
            bsdfs = [c for c in props.objects if c.tag == "bsdf" or (
                c.tag == "ref" and self.ids.get(self.attr(c, "id"), ("",))[0] == "bsdf")]
            if len(bsdfs) != 1:
                raise SceneError(f'{n.where}: bsdf "{btype}" needs one nested bsdf, got '
                                 f'{len(bsdfs)}')
            texs = [c for c in props.objects if c not in bsdfs] + \
                [c for c in props.items.values() if c.tag == "texture"]
            props.used.update(k for k, c in props.items.items() if c.tag == "texture")
            if len(texs) != 1:
                raise SceneError(f'{n.where}: bsdf "{btype}" needs one nested texture, got '
                                 f'{len(texs)}')
            tex = self.color(texs[0], f'bsdf "{btype}"')
            inner = self._bsdf_or_ref(bsdfs[0], twosided=twosided)
            params = dict(inner.params)
            if isinstance(tex, Texture):
                if btype == "normalmap":  # (decoded as the texture says: Mitsuba's docs
                    params["normalmap"] = tex  # ask for raw="true")
                else:
                    params.update(bump=tex, bump_scale=props.float("scale", 1.0),
                                  bump_rule="mitsuba")
            else:
                self.warn(("flat-bump", btype), n.where, f'bsdf "{btype}" with a constant '
                                                         f'texture bends nothing (ignored)')
            bd = replace(inner, name=name, params=params)
        elif btype == "mask":
            kids = [c for c in props.objects if c.tag in ("bsdf", "ref")]
            if len(kids) != 1:
                raise SceneError(f'{n.where}: bsdf "mask" needs one nested bsdf, got {len(kids)}')
            inner = self._bsdf_or_ref(kids[0], twosided=twosided)
            op = props.color("opacity", (0.5, 0.5, 0.5))
            if not isinstance(op, Texture):
                op = float(np.dot(op, (0.2126, 0.7152, 0.0722)))
                if not 0.0 <= op <= 1.0:
                    raise SceneError(f'{n.where}: bsdf "mask": opacity must be in [0, 1], '
                                     f'got {op}')
            params = dict(inner.params)
            if isinstance(op, Texture) or op < 1.0:
                params["mask"] = op
            bd = replace(inner, name=name, params=params)
        elif btype == "diffuse":
            bd.kind, bd.params = "diffuse", {"reflectance": props.color("reflectance",
                                                                        (0.5, 0.5, 0.5))}
        elif btype in ("dielectric", "roughdielectric"):
            ior_i = self._ior(props, "int_ior", 1.5046, n)
            ior_e = self._ior(props, "ext_ior", 1.000277, n)
            for p in ("specular_reflectance", "specular_transmittance"):
                c = props.color(p, (1.0, 1.0, 1.0))
                if isinstance(c, Texture) or c != (1.0, 1.0, 1.0):
                    self.warn(("dielectric-spec", p), n.where,
                              f'bsdf "{btype}": {p} other than 1 is not supported (1 used)')
            alpha, dist = 0.0, "beckmann"
            if btype == "roughdielectric":
                alpha, dist = self._alpha(props, n, btype)
            bd.kind = "dielectric"
            bd.params = {"eta": float(ior_i / ior_e), "roughness": float(alpha),
                         "distribution": dist, "masking": "separable"}
        elif btype in ("plastic", "roughplastic"):
            ior_i = self._ior(props, "int_ior", 1.49, n)
            ior_e = self._ior(props, "ext_ior", 1.000277, n)
            alpha, dist = 0.0, "beckmann"
            if btype == "roughplastic":
                alpha, dist = self._alpha(props, n, btype)
                props.mark("sample_visible")  # a sampling choice: the same expected image
            bd.kind = "roughplastic"
            bd.params = {"Kd": props.color("diffuse_reflectance", (0.5, 0.5, 0.5)),
                         "Ks": props.color("specular_reflectance", (1.0, 1.0, 1.0)),
                         "eta": float(ior_i / ior_e), "alpha": float(alpha),
                         "distribution": dist, "nonlinear": props.bool("nonlinear", False)}
        elif btype == "thindielectric":
            ior_i = self._ior(props, "int_ior", 1.5046, n)
            ior_e = self._ior(props, "ext_ior", 1.000277, n)
            bd.kind, bd.params = "dielectric", {"eta": float(ior_i / ior_e), "thin": True}
        elif btype in ("conductor", "roughconductor"):
            mat = props.string("material", "none")  # Mitsuba 3's default: a perfect mirror
            if mat not in CONDUCTORS:
                self.warn(("conductor-material", mat), n.where,
                          f'bsdf "{btype}": material {mat!r} is not tabulated: Cu is used')
                mat = "Cu"
            eta = props.color("eta", CONDUCTORS[mat][0], allow_texture=False)
            k = props.color("k", CONDUCTORS[mat][1], allow_texture=False)
            refl = props.color("specular_reflectance", (1.0, 1.0, 1.0))
            props.mark("sample_visible")   # a sampling choice: the expected image is the same
            if btype == "roughconductor":
                (au, av), dist = self._alpha(props, n, btype, aniso=True)
            else:
                au = av = 0.0
                dist = "ggx"
            bd.kind = "conductor"
            bd.params = {"eta": tuple(eta), "k": tuple(k), "uroughness": float(au),
                         "vroughness": float(av), "distribution": dist, "reflectance": refl,
                         "masking": "separable"}
        else:
            bd.reason = f"bsdf type {btype!r} is not supported"
            props.used.update(props.items)
            self.warn(("bsdf-type", btype), n.where,
                      f"bsdf type {btype!r} is not supported (supported: diffuse, dielectric, "
                      f"roughdielectric, thindielectric, conductor, roughconductor, plastic, "
                      f"roughplastic, mask, bumpmap, normalmap, twosided)")
        self.report_unused(props)
        if "id" in n.attrs:
            self.ids[self.attr(n, "id")] = ("bsdf", bd)
        return bd

    def _bsdf_or_ref(self, n: Node, twosided=False) -> BsdfDef:
        if n.tag == "ref":
            rid = self.attr(n, "id")
            obj = self.ids.get(rid)
            if obj is None:
                raise SceneError(f"{n.where}: <ref id=\"{rid}\">: no object with this id "
                                 f"(declared before use?)")
            if obj[0] != "bsdf":
                raise SceneError(f"{n.where}: <ref id=\"{rid}\">: is a {obj[0]}, not a bsdf")
            bd = obj[1]
            if twosided and not bd.twosided:
                bd = BsdfDef(bd.name, bd.type, bd.where, bd.kind, bd.params, True, bd.reason)
            return bd
        return self.bsdf(n, twosided)

    def _ior(self, props: Props, name: str, default: float, n: Node) -> float:
        node = props.node_of(name)
        if node is None:
            return default
        s = self.attr(node, "value").strip()
        try:
            return float(s)
        except ValueError:
            pass
        if s.lower() in IOR:
            return IOR[s.lower()]
        raise SceneError(f"{node.where}: {props.owner}: unknown index of refraction {s!r}")

    def _alpha(self, props: Props, n: Node, btype: str, aniso=False):
        dist = props.string("distribution", "beckmann")
        if dist not in ("beckmann", "ggx"):
            raise SceneError(f"{n.where}: bsdf \"{btype}\": unknown distribution {dist!r}")
        a = props.float("alpha", 0.1)
        au, av = props.float("alpha_u", a), props.float("alpha_v", a)
        if aniso:
            return (au, av), dist
        if au != av:
            self.warn(("aniso-dielectric",), n.where, f'bsdf "{btype}": anisotropic roughness '
                                                      f'is not supported: the mean is used')
        return 0.5 * (au + av), dist

    def shape(self, n: Node) -> None:
        stype = self.attr(n, "type")
        props = Props(n, self, f'shape "{stype}"')
        m = props.transform("to_world")
        m = np.eye(4) if m is None else m
        flip = props.bool("flip_normals", False)
        bsdf, emitter = None, None
        for c in props.objects:
            if c.tag == "ref" and self.attr(c, "name", "bsdf") != "bsdf":
                self.warn(("shape-ref", self.attr(c, "name")), c.where,
                          f"shape: <ref name=\"{self.attr(c, 'name')}\"> is not supported "
                          f"(media are not modelled): ignored")
            elif c.tag in ("bsdf", "ref"):
                if bsdf is not None:
                    raise SceneError(f"{c.where}: shape has more than one bsdf")
                bsdf = self._bsdf_or_ref(c)
            elif c.tag == "emitter":
                etype = self.attr(c, "type")
                ep = Props(c, self, f'emitter "{etype}"')
                if etype != "area":
                    self.drop_light(c.where, f'emitter "{etype}"',
                                    f'emitter "{etype}" attached to a shape is not supported '
                                    f'(only "area"): ignored')
                    ep.used.update(ep.items)
                else:
                    L = ep.color("radiance", (1.0, 1.0, 1.0))
                    if isinstance(L, Texture):
                        self.warn(("textured-radiance",), c.where,
                                  "emitter \"area\": textured radiance is not supported: its "
                                  "mean is used")
                        L = texture_mean(L)
                    problem = emission_problem(L)
                    if problem:
                        raise SceneError(f'{c.where}: emitter "area": {problem}')
                    emitter = Emitter(tuple(float(x) for x in L), twosided=False)
                self.report_unused(ep)
            elif c.tag == "medium":
                self.warn(("media",), c.where, "participating media are not supported "
                                               "(ignored)")
            else:
                self.warn(("shape-child", c.tag), c.where,
                          f"shape: nested <{c.tag}> is not supported (ignored)")
        mesh = None
        if stype in ("obj", "ply"):
            mesh = self._mesh_shape(stype, props, n, m, flip)
        elif stype == "rectangle":
            mm = m @ np.diag([1.0, 1.0, -1.0, 1.0]) if flip else m
            V = transform_points(mm, _RECT_V)
            F = reverse_faces(_RECT_F) if swaps_handedness(mm) else _RECT_F
            mesh = (V, F, _flip_v(_RECT_UV), None)
        elif stype == "cube":
            V = transform_points(m, _CUBE_V)
            N = transform_normals(m, _CUBE_N)
            F = _CUBE_F
            if flip:
                F, N = reverse_faces(F), -N
            mesh = (V, F, _flip_v(_CUBE_UV), N)
        elif stype in ("sphere", "disk"):
            mesh = self._analytic(stype, props, n, m, flip)
        else:
            props.used.update(props.items)
            self.warn(("shape", stype), n.where, f'shape "{stype}" is not supported (only obj, '
                                                 f'ply, rectangle, cube, sphere, disk): skipped')
        self.report_unused(props)
        if mesh is None:
            return
        bd = bsdf or (DEFAULT_BSDF if emitter is None else DEFAULT_EMITTER_BSDF)
        mat = self._material_index(bd, n.where)
        where = f'{n.where}: shape "{stype}"'
        if callable(mesh):  # tessellated once the sensor is known (_add_analytic)
            emit = self.builder.add_emitter(emitter) if emitter is not None else -1
            self.analytic.append((mesh, mat, emit, where))
            return
        V, F, uv, N = mesh
        emit = self.builder.add_emitter(emitter) if (emitter is not None and len(F)) else -1
        self.builder.add(V, F, uv, N, mat, emit, where=where)

    def _analytic(self, stype: str, props: Props, n: Node, m, flip):
        """Mitsuba's sphere (``center``, ``radius``) and disk (the unit disk facing +z), in
        ``to_world``: a function of the silhouette tolerance's camera giving the mesh."""
        centre, radius = props.point("center", np.zeros(3)), props.float("radius", 1.0)
        if stype == "sphere" and not (math.isfinite(radius) and 0 < radius <= 1e30):
            raise SceneError(f'{n.where}: shape "sphere": radius must be a finite number > 0, '
                             f'got {radius!r}')
        if stype == "disk":
            centre, radius = np.zeros(3), 1.0
        scale = float(np.linalg.norm(m[:3, :3], 2))
        if not scale > 0:
            raise SceneError(f'{n.where}: shape "{stype}": to_world is singular')

        def tessellate(camera, fov, axis, resolution):
            c = transform_points(m, centre[None])[0]
            tol = silhouette_tolerance(camera, fov, axis, resolution, c, scale * radius) / scale
            if stype == "sphere":
                md = sphere_mesh(radius, -radius, radius, 360.0, tol, uv_rule="mitsuba")
                md.vertices += centre
            else:
                md = disk_mesh(0.0, 1.0, 0.0, 360.0, tol)
            V, N, F = transform_points(m, md.vertices), transform_normals(m, md.normals), \
                md.faces
            if swaps_handedness(m):
                F = reverse_faces(F)
            if flip:
                F, N = reverse_faces(F), -N
            return V, F, _flip_v(md.uv), N
        return tessellate

    def _add_analytic(self) -> None:
        """The analytic shapes, tessellated for the sensor (clcache/scene/shapes.py)."""
        to_world, fov, axis = self.camera[:3]
        for tessellate, mat, emit, where in self.analytic:
            V, F, uv, N = tessellate(to_world, fov, axis, self.resolution)
            self.builder.add(V, F, uv, N, mat, emit, where=where)

    def _mesh_shape(self, stype, props: Props, n: Node, m, flip):
        fname = props.string("filename", None)
        if fname is None:
            raise SceneError(f"{n.where}: shape \"{stype}\" without a filename")
        face_normals = props.bool("face_normals", False)
        flip_tc = props.bool("flip_tex_coords", True) if stype == "obj" else False
        md = self.load_mesh(fname, n.where, f'shape "{stype}"')
        if md is None:
            return None
        V = transform_points(m, md.vertices)
        F = md.faces
        N = None
        if not face_normals:
            if md.normals is not None:
                N = transform_normals(m, md.normals)
            elif len(F):
                N = angle_weighted_normals(V, F)   # what Mitsuba computes
        if flip:
            F = reverse_faces(F)
            N = None if N is None else -N
        uv = None
        if md.uv is not None:
            # The uv as Mitsuba reads them for the *declared* format (an .obj stored as .ply
            # keeps the obj rule): obj flips v unless flip_tex_coords is false, ply does not.
            # Ours = (u, 1 - v_mitsuba).
            uv = md.uv.copy() if (stype == "obj" and flip_tc) else _flip_v(md.uv)
        return V, F, uv, N

    def _material_index(self, bd: BsdfDef, where: str) -> int:
        return self.builder.declared_material(bd, where, self.substitute, self.warn, "bsdf",
                                              twosided=bd.twosided)

    def sensor(self, n: Node) -> None:
        stype = self.attr(n, "type")
        props = Props(n, self, f'sensor "{stype}"')
        if stype not in ("perspective", "thinlens"):
            raise SceneError(f"{n.where}: sensor {stype!r} is not supported (only "
                             f"\"perspective\")")
        lens, focal = 0.0, 1e6
        if stype == "thinlens":  # Mitsuba requires the radius; the focus defaults to far_clip
            if not props.has("aperture_radius"):
                raise SceneError(f'{n.where}: sensor "thinlens": aperture_radius is required')
            lens = props.float("aperture_radius", 0.0)
            focal = props.float("focus_distance", props.float("far_clip", 1e4))
            problem = lens_problem(lens, focal)
            if problem:
                raise SceneError(f'{n.where}: sensor "thinlens": {problem}')
        for c in props.objects:
            if c.tag == "film":
                self.film(c)
            elif c.tag == "sampler":
                self.sampler(c)
            else:
                self.warn(("sensor-child", c.tag), c.where,
                          f"sensor: nested <{c.tag}> is not supported (ignored)")
        m = props.transform("to_world")
        m = np.eye(4) if m is None else m
        w, h = self.resolution
        if props.has("fov") and props.has("focal_length"):
            raise SceneError(f"{n.where}: sensor: both fov and focal_length are given")
        if props.has("fov"):
            fov = props.float("fov", 90.0)
            axis = props.string("fov_axis", "x")
            problem = fov_problem(fov)
            if problem:
                raise SceneError(f"{n.where}: sensor: {problem}")
        else:
            f = props.string("focal_length", "50mm")
            mm = re.fullmatch(r"\s*([0-9.eE+-]+)\s*(mm)?\s*", f)
            if not mm:
                raise SceneError(f"{n.where}: sensor: cannot read focal_length {f!r}")
            f_mm = float(mm.group(1))
            if not (0 < f_mm < math.inf):
                raise SceneError(f"{n.where}: sensor: focal_length must be > 0 mm, got {f!r}")
            fov = math.degrees(2 * math.atan(math.hypot(36, 24) / (2 * f_mm)))
            axis = "diagonal"
        props.mark("near_clip", "far_clip")   # clipping planes: irrelevant for closed scenes
        if axis not in FOV_AXES:
            raise SceneError(f"{n.where}: sensor: unknown fov_axis {axis!r} (one of "
                             f"{', '.join(FOV_AXES)})")
        self.camera = (m @ np.diag([-1.0, 1.0, 1.0, 1.0]), fov, axis, lens, focal)
        self.report_unused(props)

    def rfilter(self, n: Node) -> None:
        """Mitsuba 3's reconstruction filters, with its radii: box 0.5, tent 1, gaussian
        4 stddev, mitchell and catmullrom 2."""
        ftype = self.attr(n, "type")
        props = Props(n, self, f'rfilter "{ftype}"')
        if ftype == "box":
            r = props.float("radius", 0.5)
            pf = PixelFilter("box", (r, r))
        elif ftype == "tent":
            r = props.float("radius", 1.0)
            pf = PixelFilter("tent", (r, r))
        elif ftype == "gaussian":
            s = props.float("stddev", 0.5)
            pf = PixelFilter("gaussian", (4 * s, 4 * s), s)
        elif ftype in ("mitchell", "catmullrom"):
            b, c = (1 / 3, 1 / 3) if ftype == "mitchell" else (0.0, 0.5)
            pf = PixelFilter("mitchell", (2.0, 2.0), b=props.float("B", b),
                             c=props.float("C", c))
        else:
            props.used.update(props.items)
            self.warn(("rfilter", ftype), n.where, f'rfilter "{ftype}" is not supported: a box '
                                                   f'filter is used')
            self.pixel_filter = PixelFilter()
            return
        problem = pf.problem()
        if problem:
            raise SceneError(f'{n.where}: rfilter "{ftype}": {problem}')
        self.pixel_filter = pf
        self.report_unused(props)

    def film(self, n: Node) -> None:
        ftype = self.attr(n, "type")
        props = Props(n, self, f'film "{ftype}"')
        w, h = props.int("width", 768), props.int("height", 576)
        if w <= 0 or h <= 0:
            raise SceneError(f"{n.where}: film: width and height must be positive")
        self.resolution = (w, h)
        props.mark("file_format", "pixel_format", "component_format")   # output encoding
        for c in props.objects:
            if c.tag == "rfilter":
                self.rfilter(c)
            else:
                self.warn(("film-child", c.tag), c.where,
                          f"film: nested <{c.tag}> is not supported (ignored)")
        if ftype not in ("hdrfilm", "specfilm"):
            self.warn(("film", ftype), n.where, f'film "{ftype}": only its resolution is used')
        self.report_unused(props)

    def sampler(self, n: Node) -> None:
        stype = self.attr(n, "type")
        props = Props(n, self, f'sampler "{stype}"')
        self.spp = props.int("sample_count", 4)
        if self.spp <= 0:
            raise SceneError(f"{n.where}: sampler: sample_count must be positive")
        props.mark("seed", "jitter")
        self.warn(("sampler", stype), n.where,
                  f'sampler "{stype}": the sample pattern is not modelled (the renderer uses '
                  f'its own sampler); only the sample count ({self.spp} spp) is used')
        self.report_unused(props)

    def integrator(self, n: Node) -> None:
        itype = self.attr(n, "type")
        props = Props(n, self, f'integrator "{itype}"')
        md = props.int("max_depth", None)
        if md is not None:
            self.depth_seen = True
            if not -1 <= md <= MAX_DEPTH + 1:  # below -1: as Mitsuba itself refuses it
                raise SceneError(f"{n.where}: integrator: max_depth must be -1 (infinite) or "
                                 f"in [0, {MAX_DEPTH + 1}], got {md}")
            if md == -1:
                self.max_depth = BIG_DEPTH
            elif md == 0:
                self.warn("depth0", n.where, "integrator: max_depth 0 renders nothing in "
                                             "Mitsuba; max_depth 0 (emission only) used")
                self.max_depth = 0
            else:
                self.max_depth = md - 1
        for c in props.objects:
            if c.tag == "integrator":
                self.integrator(c)
            else:
                self.warn(("integrator-child", c.tag), c.where,
                          f"integrator: nested <{c.tag}> is not supported (ignored)")
        if itype not in ("path", "volpath", "aov"):
            self.warn(("integrator", itype), n.where,
                      f'integrator "{itype}" is rendered by the path tracer (max_depth '
                      f'{"infinite" if self.max_depth == BIG_DEPTH else self.max_depth + 1} '
                      f'in Mitsuba\'s count)')
        self.report_unused(props)

    # -- document ------------------------------------------------------------------------------

    def run(self, root: Node) -> None:
        if root.tag != "scene":
            raise SceneError(f"{root.where}: the root element is <{root.tag}>, not <scene>")
        for c in root.children:
            if c.tag == "default":
                name = self.attr(c, "name")
                if name not in self.params:
                    self.params[name] = self.attr(c, "value", "")
            elif c.tag == "sensor":
                self.sensor(c)
            elif c.tag == "integrator":
                self.integrator(c)
            elif c.tag == "bsdf":
                if "id" not in c.attrs:
                    self.warn(("bsdf-noid",), c.where, "top-level bsdf without an id "
                                                       "(unreachable): ignored")
                self.bsdf(c)
            elif c.tag == "texture":
                self.texture(c)
            elif c.tag == "shape":
                self.shape(c)
            elif c.tag == "include":
                self.include(c)
            elif c.tag == "emitter" and self.attr(c, "type", "?") in ("point", "spot"):
                self.point_emitter(c)
            elif c.tag == "emitter" and self.attr(c, "type", "?") == "directional":
                self.directional(c)
            elif c.tag == "emitter" and self.attr(c, "type", "?") == "constant":
                props = Props(c, self, 'emitter "constant"')
                L = props.color("radiance", (1.0, 1.0, 1.0), allow_texture=False)
                self.report_unused(props)
                problem = emission_problem(L)
                if problem:
                    raise SceneError(f'{c.where}: emitter "constant": {problem}')
                self.builder.infinite_lights.append(
                    InfiniteLight(tuple(float(x) for x in L), c.where))
            elif c.tag == "emitter" and self.attr(c, "type", "?") == "envmap":
                self.envmap(c)
            elif c.tag == "emitter":
                etype = self.attr(c, "type", "?")
                self.drop_light(c.where, f'emitter "{etype}"',
                                f'emitter "{etype}" is not supported (only area emitters on '
                                f'shapes, point, spot, directional, constant and envmap): '
                                f'ignored')
            elif c.tag in ("medium", "phase", "path", "alias"):
                self.warn(("tag", c.tag), c.where, f"<{c.tag}> is not supported (ignored)")
            else:
                raise SceneError(f"{c.where}: unknown element <{c.tag}> in <scene>")

    def point_emitter(self, n: Node) -> None:
        """Mitsuba's point (``position`` or ``to_world``) and spot (``to_world`` looking
        along +z, ``cutoff_angle`` 20, ``beam_width`` 3/4 of it, falloff linear in the
        angle between them) emitters."""
        etype = self.attr(n, "type")
        props = Props(n, self, f'emitter "{etype}"')
        intensity = props.color("intensity", (1.0, 1.0, 1.0), allow_texture=False)
        m = props.transform("to_world")
        m = np.eye(4) if m is None else m
        pos = props.point("position", None)
        if pos is not None and props.has("to_world"):
            raise SceneError(f'{n.where}: emitter "{etype}": both position and to_world')
        pos = transform_points(m, np.zeros((1, 3)))[0] if pos is None else pos
        light = {"position": tuple(float(x) for x in pos)}
        if etype == "spot":
            cutoff = props.float("cutoff_angle", 20.0)
            beam = props.float("beam_width", 0.75 * cutoff)
            axis = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
            if not (np.linalg.norm(axis) > 0 and 0 < cutoff <= 180 and 0 <= beam < cutoff):
                raise SceneError(f'{n.where}: emitter "spot": needs cutoff_angle in (0, 180] '
                                 f'and beam_width in [0, cutoff_angle), got {cutoff!r}, '
                                 f'{beam!r}')
            light.update(direction=tuple(float(x) for x in axis / np.linalg.norm(axis)),
                         cos_total=math.cos(math.radians(cutoff)),
                         cos_start=math.cos(math.radians(beam)), falloff="mitsuba")
        self.report_unused(props)
        problem = emission_problem(intensity)
        if problem:
            raise SceneError(f'{n.where}: emitter "{etype}": '
                             f'{problem.replace("radiance", "intensity")}')
        self.builder.point_lights.append(PointLight(
            intensity=tuple(float(x) for x in intensity), where=n.where, **light))

    def directional(self, n: Node) -> None:
        """Mitsuba's directional emitter: ``irradiance`` travelling along ``direction`` (or
        to_world's +z)."""
        props = Props(n, self, 'emitter "directional"')
        e = props.color("irradiance", (1.0, 1.0, 1.0), allow_texture=False)
        m = props.transform("to_world")
        travel = props.point("direction", None)
        if travel is None:
            travel = (np.eye(4) if m is None else m)[:3, :3] @ np.array([0.0, 0.0, 1.0])
        self.report_unused(props)
        problem = emission_problem(e)
        if not np.linalg.norm(travel) > 0 or problem:
            raise SceneError(f'{n.where}: emitter "directional": ' + (
                problem.replace("radiance", "irradiance") if problem else "no direction"))
        self.builder.distant_lights.append(DistantLight(
            tuple(float(x) for x in travel / np.linalg.norm(travel)),
            tuple(float(x) for x in e), n.where))

    def envmap(self, n: Node) -> None:
        """Mitsuba's envmap: a latitude-longitude image (``filename``) times ``scale``, its
        frame ``to_world``; Mitsuba looks up direction v (local) at u = atan2(v.x, -v.z) /
        2 pi, v = acos(v.y) / pi, which is pbrt's convention in the frame (-v.z, v.x, v.y)."""
        props = Props(n, self, 'emitter "envmap"')
        fname = props.string("filename", None)
        if fname is None:
            raise SceneError(f'{n.where}: emitter "envmap" without a filename')
        scale = props.float("scale", 1.0)
        m = props.transform("to_world")
        props.mark("mis_compensation")  # a sampling choice: the same expected image
        self.report_unused(props)
        problem = emission_problem((scale,) * 3)
        if problem:
            raise SceneError(f'{n.where}: emitter "envmap": scale: {problem}')
        img = self.load_environment(fname, n.where, 'emitter "envmap"')
        if img is None:
            return
        local = np.linalg.inv((np.eye(4) if m is None else m)[:3, :3])
        to_pbrt = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        self.builder.infinite_lights.append(InfiniteLight(
            (float(scale),) * 3, n.where, image=img, to_map=to_pbrt @ local, layout="mitsuba"))

    def include(self, n: Node) -> None:
        fname = self.attr(n, "filename")
        p = self._resolve(fname)
        if not os.path.exists(p):
            raise SceneError(f"{n.where}: <include>: file {fname!r} not found")
        if self.include_depth > 32:
            raise SceneError(f"{n.where}: <include> nested too deeply")
        self.include_depth += 1
        self.run(parse_xml(p, str(p), f"{n.where}: <include>"))
        self.include_depth -= 1

    def load(self):
        display = str(self.path)
        if not os.path.exists(self.path):
            raise SceneError(f"{display}: no such file")
        self.run(parse_xml(self.path, display))
        if self.camera is None:
            self.warn("nocamera", display, "no sensor: a camera at the origin looking along +z "
                                           "with fov 45 is used")
            self.camera = (np.diag([-1.0, 1.0, 1.0, 1.0]), 45.0, "x", 0.0, 1e6)
        if not self.depth_seen:
            self.warn("nodepth", display, "no integrator max_depth: Mitsuba's default -1 "
                                          f"(unbounded) is used as {BIG_DEPTH}")
        self._add_analytic()
        to_world, fov, axis, lens, focal = self.camera
        return self.builder.build(name=scene_name(self.path),
                                  camera=Camera(to_world, fov, axis, lens, focal),
                                  resolution=self.resolution, spp=self.spp,
                                  max_depth=self.max_depth, source=display,
                                  warnings=self.diag.lines(), pixel_filter=self.pixel_filter)


def load_mitsuba(path, skip_missing: bool = False, substitute_unsupported: bool = False):
    """Load a Mitsuba 3 XML scene into a :class:`~clcache.scene.model.Scene`."""
    return MitsubaLoader(Path(path), skip_missing, substitute_unsupported).load()


__all__ = ["load_mitsuba", "parse_xml"]
