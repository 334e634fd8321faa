"""pbrt-v3 / pbrt-v4 scene loader (``load_scene`` calls it for ``.pbrt`` files).

Reads the scene description format of pbrt-v3 and (the common subset of) pbrt-v4 into the
triangle soup of :class:`~clcache.scene.model.Scene`; see ``meshes.py`` for the conventions of
uv, shading normals and ``Material.reflectance``.

Supported: ``LookAt Transform ConcatTransform Translate Scale Rotate Identity
CoordinateSystem CoordSysTransform ActiveTransform(All) AttributeBegin/End TransformBegin/End
ObjectBegin/End ObjectInstance ReverseOrientation WorldBegin/End Include Import Camera
"perspective" Film Sampler Integrator Texture Material MakeNamedMaterial NamedMaterial
AreaLightSource "diffuse" Shape "trianglemesh"/"plymesh"``; materials (v3) matte glass mirror
metal substrate uber plastic, (v4) diffuse dielectric conductor thindielectric; textures imagemap checkerboard scale
constant. Everything else (directives, shape/material/texture types, parameters) is listed
once in ``Scene.warnings`` with the file:line where it first appears. ``PixelFilter`` box,
triangle, gaussian and mitchell are read with each version's radii and defaults (no
directive: pbrt-v3's box, pbrt-v4's gaussian), and applied as each version does (pbrt-v3
splats, pbrt-v4 samples).

Orientation: the renderer's geometric normal is cross(v1 - v0, v2 - v0), so the loader sets
each face's winding to the normal pbrt uses. Without per-vertex ``N``, pbrt flips the winding
normal when ``ReverseOrientation`` XOR the transform swaps handedness: those faces are
reversed. With ``N``, pbrt turns the geometric normal towards the shading normal (pbrt-v3: N
negated under ReverseOrientation XOR handedness swap; pbrt-v4: under ReverseOrientation):
faces are reversed where their winding disagrees with that normal, and the stored shading
normals are the (possibly negated) ones pbrt shades with. One-sided area lights therefore emit
on the side of the resulting winding normal, as in pbrt.
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field, replace
import os
from pathlib import Path

import numpy as np

from ..core.checks import MAX_DEPTH
from .errors import SceneError
from .shapes import cylinder_mesh, disk_mesh, silhouette_tolerance, sphere_mesh
from .reads import read_scene_file
from .meshes import (IMAGE_EXTS, LINEAR_IMAGE_EXTS, LoaderBase, MeshData,
                     orient_to_normals, resolve_file, reverse_faces, rotate, scale, scene_name,
                     swaps_handedness, transform_normals, transform_points, transform_problem,
                     texture_mean, translate)
from .model import (Camera, DistantLight, Emitter, InfiniteLight, PixelFilter, PointLight,
                    Texture, emission_problem, fov_problem, lens_problem)
from .pbrt_syntax import (METALS, NAMED_GLASS, TYPE_ALIASES, V4_PARAM_TYPES, Param, ParamSet,
                          Token, tokenize)

# ---------------------------------------------------------------------------------------------
# Roughness

def roughness_to_alpha_v3(r: float) -> float:
    """pbrt-v3 TrowbridgeReitzDistribution::RoughnessToAlpha."""
    x = math.log(max(float(r), 1e-3))
    return (1.62142 + 0.819955 * x + 0.1734 * x * x + 0.0171201 * x ** 3
            + 0.000640711 * x ** 4)


def roughness_to_alpha_v4(r: float) -> float:
    """pbrt-v4 TrowbridgeReitzDistribution::RoughnessToAlpha."""
    return math.sqrt(max(float(r), 0.0))


# ---------------------------------------------------------------------------------------------
# Loader state

@dataclass
class MatDef:
    """A material as declared: converted at once (so parameter warnings point at the
    declaration); ``kind`` None means unsupported (an error only once geometry uses it)."""
    name: str
    type: str
    where: str
    kind: str | None = None
    params: dict = field(default_factory=dict)
    reason: str = ""


@dataclass
class AreaLight:
    radiance: tuple
    twosided: bool
    where: str


@dataclass
class GState:
    ctm: np.ndarray
    reverse: bool
    material: MatDef
    area: AreaLight | None
    named_materials: dict
    textures: dict            # ("float" | "spectrum", name) -> value

    def copy(self) -> "GState":
        return GState(self.ctm.copy(), self.reverse, self.material, self.area,
                      dict(self.named_materials), dict(self.textures))


@dataclass
class ShapeRecord:
    """A shape inside ObjectBegin/End, in the world space of its definition."""
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    normals: np.ndarray | None
    material: MatDef
    where: str


DIRECTIVES = {
    "LookAt", "Transform", "ConcatTransform", "Translate", "Scale", "Rotate", "Identity",
    "CoordinateSystem", "CoordSysTransform", "ActiveTransform", "TransformTimes",
    "AttributeBegin", "AttributeEnd", "TransformBegin", "TransformEnd", "Attribute",
    "ObjectBegin", "ObjectEnd", "ObjectInstance", "ReverseOrientation", "WorldBegin",
    "WorldEnd", "Include", "Import", "Camera", "Film", "Sampler", "Integrator", "PixelFilter",
    "Accelerator", "ColorSpace", "Option", "Texture", "Material", "MakeNamedMaterial",
    "NamedMaterial", "AreaLightSource", "LightSource", "Shape", "MakeNamedMedium",
    "MediumInterface",
}
_V4_DIRECTIVES = {"Attribute", "ColorSpace", "Option", "Import"}
_V3_MATERIALS = {"matte", "glass", "metal", "substrate", "uber", "plastic", "translucent",
                 "kdsubsurface", "fourier", "disney"}
_V4_MATERIALS = {"diffuse", "dielectric", "conductor", "coateddiffuse", "coatedconductor",
                 "diffusetransmission", "thindielectric", "measured"}
_NONE_MATERIALS = {"", "none", "interface"}
_SUPPORTED_MATERIALS = {"matte", "diffuse", "glass", "dielectric", "thindielectric", "mirror",
                        "metal", "conductor", "substrate", "uber", "plastic", "coateddiffuse",
                        "coatedconductor"}
_UNSUPPORTED_SHAPES_NOTE = ("not supported (only trianglemesh, plymesh, sphere, disk and "
                            "cylinder): skipped")


class PbrtLoader(LoaderBase):
    def __init__(self, path: Path, skip_missing: bool, substitute_unsupported: bool):
        super().__init__(path, skip_missing, substitute_unsupported)
        self.v4 = False
        default_mat = MatDef("default", "matte", "(default)", "diffuse",
                             {"reflectance": (0.5, 0.5, 0.5)})
        self.gs = GState(np.eye(4), False, default_mat, None, {}, {})
        self.stack: list[tuple[str, object, str]] = []   # (kind, saved state, where)
        self.named_coords: dict[str, np.ndarray] = {}
        self.active = "All"
        self.camera: tuple | None = None   # (to_world, fov, where, lens radius, focal distance)
        self.resolution: tuple[int, int] | None = None
        self.spp = 16
        self.pixel_filter = None  # None: the version's default (build)
        self.max_depth = 5
        self.objects: dict[str, list[ShapeRecord]] = {}
        self.current_object: list[ShapeRecord] | None = None
        self.reoriented = [0, 0, ""]   # faces reversed to follow N, meshes, first shape
        self.masked: dict = {}  # (material, alpha mask) -> its MatDef (kept: ids stay valid)
        self.include_depth = 0
        self.textures_missing_fallback = (0.5, 0.5, 0.5)

    # -- diagnostics ---------------------------------------------------------------------------

    def report_unused(self, ps: ParamSet) -> None:
        for p in ps.unused():
            self.warn(("param", ps.owner, p.name), p.where,
                      f"{ps.owner}: parameter \"{p.type} {p.name}\" is not supported (ignored)")

    # -- token stream --------------------------------------------------------------------------

    def parse_file(self, path: Path, display: str, where: str = "") -> None:
        text = read_scene_file(path, display, where).decode("utf-8", errors="replace")
        toks = tokenize(text, display)
        self._run(toks, display)

    def _run(self, toks: list[Token], display: str) -> None:
        self.toks, self.i = toks, 0
        while self.i < len(toks):
            t = toks[self.i]
            self.i += 1
            if t.kind != "id" or t.value not in DIRECTIVES:
                raise SceneError(f"{t.where}: {_not_a_directive(t, self.i == 1)}")
            if t.value in _V4_DIRECTIVES:
                self.v4 = True
            getattr(self, "d_" + t.value)(t)

    def _peek(self) -> Token | None:
        return self.toks[self.i] if self.i < len(self.toks) else None

    def _next(self, d: Token, what: str) -> Token:
        if self.i >= len(self.toks):
            raise SceneError(f"{d.where}: {d.value}: missing {what} at end of file")
        t = self.toks[self.i]
        self.i += 1
        return t

    def _string(self, d: Token, what: str = "a string argument") -> str:
        t = self._next(d, what)
        if t.kind != "str":
            raise SceneError(f"{t.where}: {d.value}: expected {what}, found {_show(t)}")
        return t.value

    def _numbers(self, d: Token, n: int) -> list[float]:
        """n numbers, bare or in one bracketed list."""
        t = self._peek()
        bracket = t is not None and t.kind == "["
        if bracket:
            self.i += 1
        vals = []
        while len(vals) < n:
            t = self._next(d, f"{n} numbers")
            if t.kind != "num":
                raise SceneError(f"{t.where}: {d.value}: expected {n} numbers, found {_show(t)}")
            vals.append(t.value)
        if bracket:
            t = self._next(d, "']'")
            if t.kind != "]":
                raise SceneError(f"{t.where}: {d.value}: expected ']' after {n} numbers, "
                                 f"found {_show(t)}")
        return vals

    def _params(self, d: Token, owner: str) -> ParamSet:
        params = []
        while True:
            t = self._peek()
            if t is None or t.kind != "str":
                break
            self.i += 1
            decl = t.value.split()
            if len(decl) != 2:
                raise SceneError(f"{t.where}: {d.value}: malformed parameter declaration "
                                 f"{t.value!r} (expected \"type name\")")
            ptype = TYPE_ALIASES.get(decl[0])
            if ptype is None:
                raise SceneError(f"{t.where}: {d.value}: unknown parameter type {decl[0]!r}")
            if decl[0] in V4_PARAM_TYPES:
                self.v4 = True
            v = self._next(d, f"a value for {t.value!r}")
            if v.kind == "[":
                vals = []
                while True:
                    x = self._next(d, "']'")
                    if x.kind == "]":
                        break
                    if x.kind == "[":
                        raise SceneError(f"{x.where}: {d.value}: nested '[' in parameter "
                                         f"{t.value!r}")
                    if x.kind == "id" and x.value not in ("true", "false"):
                        raise SceneError(f"{x.where}: {d.value}: unterminated value list of "
                                         f"parameter {t.value!r} (found {x.value!r})")
                    vals.append(x.value)
            elif v.kind in ("num", "str") or (v.kind == "id" and v.value in ("true", "false")):
                vals = [v.value]
            else:
                raise SceneError(f"{v.where}: {d.value}: expected a value for parameter "
                                 f"{t.value!r}, found {_show(v)}")
            if ptype in ("string", "texture", "bool"):
                pass
            elif ptype != "spectrum" and not all(isinstance(x, float) for x in vals):
                raise SceneError(f"{t.where}: {d.value}: parameter {t.value!r} expects numbers")
            params.append(Param(ptype, decl[1], vals, t.where))
        return ParamSet(params, self, owner)

    def _skip(self, d: Token) -> None:
        """Skip the arguments of a directive that is not supported."""
        while self.i < len(self.toks):
            t = self.toks[self.i]
            if t.kind == "id" and t.value not in ("true", "false"):
                break
            self.i += 1

    # -- transforms ----------------------------------------------------------------------------

    def _apply(self, m: np.ndarray, d: Token, replace: bool = False) -> None:
        if self.active == "EndTime":
            return
        with np.errstate(all="ignore"):
            ctm = m if replace else self.gs.ctm @ m
        problem = transform_problem(ctm)
        if problem:
            raise SceneError(f"{d.where}: {d.value}: {problem}")
        self.gs.ctm = ctm

    def d_Identity(self, d):
        self._apply(np.eye(4), d, replace=True)

    def d_Translate(self, d):
        self._apply(translate(*self._numbers(d, 3)), d)

    def d_Scale(self, d):
        self._apply(scale(*self._numbers(d, 3)), d)

    def d_Rotate(self, d):
        a, x, y, z = self._numbers(d, 4)
        try:
            self._apply(rotate(a, (x, y, z)), d)
        except ValueError as e:
            raise SceneError(f"{d.where}: Rotate: {e}") from None

    def d_LookAt(self, d):
        v = self._numbers(d, 9)
        eye, look, up = np.array(v[0:3]), np.array(v[3:6]), np.array(v[6:9])
        from .model import look_at
        try:
            cam_to_world = look_at(eye, look, up)
        except ValueError as e:
            raise SceneError(f"{d.where}: LookAt: {e}") from None
        self._apply(np.linalg.inv(cam_to_world), d)

    def _matrix(self, d) -> np.ndarray:
        v = self._numbers(d, 16)
        return np.array(v, np.float64).reshape(4, 4).T   # pbrt lists the matrix column-major

    def d_Transform(self, d):
        self._apply(self._matrix(d), d, replace=True)

    def d_ConcatTransform(self, d):
        self._apply(self._matrix(d), d)

    def d_CoordinateSystem(self, d):
        self.named_coords[self._string(d)] = self.gs.ctm.copy()

    def d_CoordSysTransform(self, d):
        name = self._string(d)
        if name not in self.named_coords:
            self.warn(("coordsys", name), d.where,
                      f"CoordSysTransform: unknown coordinate system {name!r} (ignored)")
            return
        self._apply(self.named_coords[name].copy(), d, replace=True)

    def d_ActiveTransform(self, d):
        t = self._next(d, "StartTime, EndTime or All")
        if t.kind != "id" or t.value not in ("StartTime", "EndTime", "All"):
            raise SceneError(f"{t.where}: ActiveTransform: expected StartTime, EndTime or All, "
                             f"found {_show(t)}")
        self.active = t.value
        if t.value != "All":
            self.warn("activetransform", d.where,
                      "ActiveTransform: motion blur is not modelled; the shutter-open "
                      "(StartTime) transform is used")

    def d_TransformTimes(self, d):
        self._numbers(d, 2)
        self.warn("transformtimes", d.where, "TransformTimes: motion blur is not modelled "
                                             "(ignored)")

    # -- scoping -------------------------------------------------------------------------------

    def d_AttributeBegin(self, d):
        self.stack.append(("Attribute", self.gs.copy(), d.where))

    def d_AttributeEnd(self, d):
        self._pop(d, "Attribute")

    def d_TransformBegin(self, d):
        self.stack.append(("Transform", self.gs.ctm.copy(), d.where))

    def d_TransformEnd(self, d):
        self._pop(d, "Transform")

    def _pop(self, d, kind):
        if not self.stack:
            raise SceneError(f"{d.where}: {kind}End without a matching {kind}Begin")
        k, saved, where = self.stack[-1]
        if k != kind:
            raise SceneError(f"{d.where}: {kind}End does not match the {k}Begin at {where}")
        self.stack.pop()
        if kind == "Transform":
            self.gs.ctm = saved
        else:
            self.gs = saved

    def d_ReverseOrientation(self, d):
        self.gs.reverse = not self.gs.reverse

    def d_WorldBegin(self, d):
        self.gs.ctm = np.eye(4)
        self.named_coords["world"] = np.eye(4)

    def d_WorldEnd(self, d):
        pass

    def d_Attribute(self, d):
        target = self._string(d)
        self._params(d, f'Attribute "{target}"')
        self.warn(("Attribute", target), d.where,
                  f'Attribute "{target}": default parameters are not supported (ignored)')

    def d_Include(self, d):
        name = self._string(d, "a file name")
        p = Path(name) if Path(name).is_absolute() else self.base / name
        if not os.path.exists(p):
            raise SceneError(f"{d.where}: {d.value}: file {name!r} not found")
        if self.include_depth > 32:
            raise SceneError(f"{d.where}: {d.value}: includes nested too deeply")
        toks, i = self.toks, self.i
        self.include_depth += 1
        self.parse_file(p, str(p), f"{d.where}: {d.value}")
        self.include_depth -= 1
        self.toks, self.i = toks, i

    d_Import = d_Include

    # -- rendering options ---------------------------------------------------------------------

    def d_Camera(self, d):
        ctype = self._string(d, "a camera type")
        ps = self._params(d, f'Camera "{ctype}"')
        if ctype != "perspective":
            raise SceneError(f"{d.where}: Camera {ctype!r} is not supported (only "
                             f"\"perspective\")")
        fov = ps.float("fov", 90.0)
        half = ps.float("halffov", -1.0)
        if half > 0:
            fov = 2 * half
        problem = fov_problem(fov)
        if problem:
            raise SceneError(f'{d.where}: Camera "perspective": {problem}')
        lens = ps.float("lensradius", 0.0)
        focal = ps.float("focaldistance", 1e6)
        problem = lens_problem(lens, focal)
        if problem:
            raise SceneError(f'{d.where}: Camera "perspective": {problem}')
        for name in ("shutteropen", "shutterclose"):
            ps.mark(name)   # no motion blur: shutter times are irrelevant
        self.report_unused(ps)
        try:
            to_world = np.linalg.inv(self.gs.ctm)
        except np.linalg.LinAlgError:
            raise SceneError(f"{d.where}: Camera: the camera transform is singular") from None
        self.camera = (to_world, fov, d.where, lens, focal)
        self.named_coords["camera"] = to_world.copy()

    def d_Film(self, d):
        ftype = self._string(d, "a film type")
        ps = self._params(d, f'Film "{ftype}"')
        x = ps.int("xresolution", None)
        y = ps.int("yresolution", None)
        ps.mark("filename")   # the output name is chosen on the command line
        dx, dy = (1280, 720) if self.v4 else (640, 480)
        self.resolution = (x or dx, y or dy)
        if self.resolution[0] <= 0 or self.resolution[1] <= 0:
            raise SceneError(f"{d.where}: Film: resolution must be positive")
        self.report_unused(ps)

    def d_Sampler(self, d):
        stype = self._string(d, "a sampler type")
        ps = self._params(d, f'Sampler "{stype}"')
        if stype == "stratified" and (ps.has("xsamples") or ps.has("ysamples")):
            self.spp = ps.int("xsamples", 4) * ps.int("ysamples", 4)
            ps.mark("jitter")
        else:
            self.spp = ps.int("pixelsamples", 16)
        if self.spp < 1:  # (xsamples x ysamples for the stratified sampler)
            raise SceneError(f'{d.where}: Sampler "{stype}": the sample count must be >= 1, '
                             f'got {self.spp}')
        self.warn(("Sampler", stype), d.where,
                  f'Sampler "{stype}": the sample pattern is not modelled (the renderer uses '
                  f'its own sampler); only the sample count ({self.spp} spp) is used')
        self.report_unused(ps)

    def d_Integrator(self, d):
        itype = self._string(d, "an integrator type")
        ps = self._params(d, f'Integrator "{itype}"')
        self.max_depth = ps.int("maxdepth", 5)
        if not 0 <= self.max_depth <= MAX_DEPTH:
            raise SceneError(f'{d.where}: Integrator "{itype}": "maxdepth" must be in '
                             f'[0, {MAX_DEPTH}], got {self.max_depth}')
        if itype not in ("path", "volpath"):
            self.warn(("Integrator", itype), d.where,
                      f'Integrator "{itype}" is rendered by the path tracer (maxdepth '
                      f'{self.max_depth})')
        self.report_unused(ps)

    def d_PixelFilter(self, d):
        ftype = self._string(d, "a filter type")
        ps = self._params(d, f'PixelFilter "{ftype}"')
        kind = {"box": "box", "triangle": "tent", "gaussian": "gaussian",
                "mitchell": "mitchell"}.get(ftype)
        if kind is None:
            self.warn("PixelFilter", d.where, f'PixelFilter "{ftype}" is not supported: a box '
                                              f'filter is used')
            return
        # pbrt-v4 names radii "xradius"; pbrt-v3 "xwidth" (a radius too). Defaults: pbrt-v4's,
        # but the gaussian's 2 (and alpha 2) in a pbrt-v3 file
        v3 = ps.has("xwidth") or ps.has("ywidth") or ps.has("alpha") or not self.v4
        default = {"box": 0.5, "tent": 2.0, "gaussian": 2.0 if v3 else 1.5, "mitchell": 2.0}
        rx = ps.float("xradius", ps.float("xwidth", default[kind]))
        ry = ps.float("yradius", ps.float("ywidth", default[kind]))
        sigma = 0.5
        if kind == "gaussian":
            sigma = ps.float("sigma", 1.0 / math.sqrt(2.0 * ps.float("alpha", 2.0))
                             if v3 else 0.5)
        pf = PixelFilter(kind, (rx, ry), sigma, ps.float("B", 1 / 3), ps.float("C", 1 / 3))
        problem = pf.problem()
        if problem:
            raise SceneError(f'{d.where}: PixelFilter "{ftype}": {problem}')
        self.pixel_filter = pf
        self.report_unused(ps)

    def _unsupported_directive(self, d, message):
        self._skip(d)
        self.warn(("directive", d.value), d.where, f"{d.value}: {message}")

    def d_Accelerator(self, d):
        self._unsupported_directive(d, "ignored (the renderer builds its own BVH)")

    def d_ColorSpace(self, d):
        self._unsupported_directive(d, "not supported: colours are read as linear sRGB")

    def d_Option(self, d):
        self._unsupported_directive(d, "not supported (ignored)")

    def d_MakeNamedMedium(self, d):
        self._unsupported_directive(d, "participating media are not supported (ignored)")

    def d_MediumInterface(self, d):
        self._unsupported_directive(d, "participating media are not supported (ignored)")

    def d_LightSource(self, d):
        ltype = self._string(d, "a light type")
        ps = self._params(d, f'LightSource "{ltype}"')
        what = f'LightSource "{ltype}"'
        if ltype not in ("point", "spot", "distant", "infinite"):
            self.drop_light(d.where, what, f"{what} is not supported (only area, point, spot, "
                                           f"distant and infinite lights): ignored")
            return
        if ltype == "infinite":
            ps.mark("samples", "nsamples")
            # pbrt-v3's "mapname" is a lat-long map, pbrt-v4's "filename" an equal-area square
            v4_map = ps.has("filename")
            fname = ps.string("filename" if v4_map else "mapname", None)
            if ps.has("portal"):
                ps.mark("portal")
                self.warn(("portal",), d.where, f'{what}: "portal" is not supported (the '
                                                f'whole map is sampled)')
            radiance = self._light_emission(ps, d, what, "L", "illuminance", "radiance")
            self.report_unused(ps)
            light = InfiniteLight(radiance, d.where)
            if fname is not None:
                img = self.load_environment(fname, d.where, what)
                if img is None:
                    return
                if v4_map and img.shape[0] != img.shape[1]:
                    raise SceneError(f"{d.where}: {what}: {fname!r} is {img.shape[1]} x "
                                     f"{img.shape[0]}: pbrt-v4's equal-area maps are square")
                light.image = img
                light.to_map = np.linalg.inv(self.gs.ctm[:3, :3])
                light.layout = "equal-area" if v4_map else "pbrt"
            self.builder.infinite_lights.append(light)
            return
        m = self.gs.ctm
        frm, to = ps.floats("from"), ps.floats("to")
        frm = np.zeros(3) if frm is None else frm
        to = np.array([0.0, 0.0, 1.0]) if to is None else to
        axis = m[:3, :3] @ (to - frm)  # a spot's, and the direction a distant light travels
        if ltype != "point" and not np.linalg.norm(axis) > 0:
            raise SceneError(f"{d.where}: {what}: from and to coincide")
        unit = tuple(float(x) for x in axis / max(np.linalg.norm(axis), 1e-300))
        if ltype == "distant":
            e = self._light_emission(ps, d, what, "L", "illuminance", "irradiance")
            self.report_unused(ps)
            self.builder.distant_lights.append(DistantLight(unit, e, d.where))
            return
        intensity = self._light_emission(ps, d, what, "I", "power", "intensity")
        light = {"position": tuple(float(x) for x in transform_points(m, frm.reshape(1, 3))[0])}
        if ltype == "spot":
            cone, delta = ps.float("coneangle", 30.0), ps.float("conedelta", 5.0)
            if not (0 < cone <= 180 and 0 <= delta <= cone):
                raise SceneError(f"{d.where}: {what}: needs coneangle in (0, 180] and "
                                 f"conedelta in [0, coneangle], got coneangle {cone!r}, "
                                 f"conedelta {delta!r}")
            light.update(direction=unit, cos_total=math.cos(math.radians(cone)),
                         cos_start=math.cos(math.radians(cone - delta)),
                         falloff="pbrt4" if self.v4 else "pbrt3")
        self.report_unused(ps)
        self.builder.point_lights.append(PointLight(intensity=intensity, where=d.where,
                                                    **light))

    def _light_emission(self, ps: ParamSet, d, what: str, name: str, normaliser: str,
                        noun: str) -> tuple[float, float, float]:
        """A light's ``name`` x "scale" (its ``normaliser``, pbrt-v4's power or illuminance,
        is warned about and ignored), checked as an emitter's radiance is."""
        c = ps.rgb(name, (1.0, 1.0, 1.0), allow_texture=False)
        sc = ps.float("scale", 1.0)
        if ps.has(normaliser):
            self.warn(("light-" + normaliser,), d.where, f'{what}: "{normaliser}" is not '
                                                        f'supported (ignored; "{name}" is used)')
            ps.mark(normaliser)
        value = tuple(float(x * sc) for x in c)
        problem = emission_problem(value)
        if problem:
            raise SceneError(f'{d.where}: {what}: "{name}" x "scale": '
                             f'{problem.replace("radiance", noun)}')
        return value

    # -- textures ------------------------------------------------------------------------------

    def d_Texture(self, d):
        name = self._string(d, "a texture name")
        ttype = self._string(d, "a texture type (float or spectrum)")
        tclass = self._string(d, "a texture class")
        if ttype == "color":
            ttype = "spectrum"
        if ttype not in ("float", "spectrum"):
            raise SceneError(f"{d.where}: Texture {name!r}: type must be \"float\" or "
                             f"\"spectrum\", not {ttype!r}")
        ps = self._params(d, f'Texture "{tclass}"')
        tex = self._make_texture(name, ttype, tclass, ps, d)
        self.report_unused(ps)
        self.gs.textures[(ttype, name)] = tex

    def _uvmap(self, ps: ParamSet, tex: Texture, d) -> None:
        mapping = ps.string("mapping", "uv")
        if mapping != "uv":
            self.warn(("mapping", mapping), d.where,
                      f"Texture: mapping {mapping!r} is not supported: uv mapping used")
        tex.uscale = ps.float("uscale", 1.0)
        tex.vscale = ps.float("vscale", 1.0)
        tex.udelta = ps.float("udelta", 0.0)
        tex.vdelta = ps.float("vdelta", 0.0)

    def _const(self, ps: ParamSet, pname: str, ttype: str, default) -> Texture:
        """A texture-valued parameter (tex1, tex2, ...) as a Texture."""
        if ttype == "float":
            v = ps.find(pname)
            if v is not None and v.type == "texture":
                t = self.gs.textures.get(("float", v.values[0]))
                if t is None:
                    raise SceneError(f"{v.where}: unknown float texture {v.values[0]!r}")
                return t
            if v is not None:
                v.used = False
            f = ps.float(pname, default)
            return Texture("constant", value=(f, f, f))
        val = ps.rgb(pname, (default,) * 3)
        return val if isinstance(val, Texture) else Texture("constant", value=tuple(val))

    def _make_texture(self, name, ttype, tclass, ps: ParamSet, d) -> Texture:
        if tclass == "imagemap":
            fname = ps.string("filename", None)
            if fname is None:
                raise SceneError(f"{d.where}: Texture {name!r}: imagemap without a filename")
            path = self._resolve(fname)
            real = resolve_file(path, IMAGE_EXTS, d.where, self.diag, "image")
            ext = (real or path).suffix.lower()
            eight_bit = ext not in LINEAR_IMAGE_EXTS
            srgb = ps.bool("gamma", eight_bit)
            enc = ps.string("encoding", None)
            if enc is not None:
                srgb = enc.lower() == "srgb"
                if enc.lower() not in ("srgb", "linear"):
                    self.warn(("encoding", enc), d.where,
                              f"Texture: encoding {enc!r} is not supported: read as linear")
            if ps.bool("invert", False):
                self.warn("invert", d.where, "Texture: \"invert\" is not supported (ignored)")
            wrap = ps.string("wrap", "repeat")
            if wrap != "repeat":
                self.warn(("wrap", wrap), d.where,
                          f"Texture: wrap mode {wrap!r} is not supported: repeat is used")
            filt = [n for n in ("trilinear", "maxanisotropy", "filter") if ps.has(n)]
            if filt:
                ps.mark(*filt)
                self.warn("texfilter", d.where,
                          "Texture imagemap: filtering parameters (" + ", ".join(filt)
                          + ") ignored: the renderer does its own texture lookup")
            if real is None:
                if not self.skip_missing:
                    raise SceneError(f"{d.where}: Texture {name!r}: image file {fname!r} not "
                                     f"found (--skip-missing uses a constant "
                                     f"{self.textures_missing_fallback})")
                self.diag.skipped.append(f"{fname} (texture {name!r}, {d.where}; replaced by "
                                         f"constant {self.textures_missing_fallback})")
                tex = Texture("constant", value=self.textures_missing_fallback)
            else:
                tex = Texture("image", filename=str(real.resolve()), srgb=srgb,
                              where=d.where)
            self._uvmap(ps, tex, d)
            tex.scale = ps.float("scale", 1.0)
            return tex
        if tclass == "checkerboard":
            dim = ps.int("dimension", 2)
            if dim != 2:
                self.warn(("checker3d",), d.where,
                          "Texture checkerboard: 3D checkerboards are not supported: 2D used")
            ps.mark("aamode")
            tex = Texture("checkerboard", tex1=self._const(ps, "tex1", ttype, 1.0),
                          tex2=self._const(ps, "tex2", ttype, 0.0))
            self._uvmap(ps, tex, d)
            return tex
        if tclass == "constant":
            return self._const(ps, "value", ttype, 1.0)
        if tclass == "scale":
            a_name, b_name = ("tex", "scale") if (ps.has("tex") or ps.has("scale")) else \
                ("tex1", "tex2")
            a = self._const(ps, a_name, ttype, 1.0)
            b = self._const(ps, b_name, ttype, 1.0)
            return self._product(a, b, d)
        self.warn(("texture", tclass), d.where,
                  f"Texture class {tclass!r} is not supported: replaced by constant 0.5")
        for p in ps.params.values():
            p.used = True
        return Texture("constant", value=(0.5, 0.5, 0.5))

    def _product(self, a: Texture, b: Texture, d) -> Texture:
        def grey(t):
            return t.kind == "constant" and t.value[0] == t.value[1] == t.value[2]
        if a.kind == "constant" and b.kind == "constant":
            return Texture("constant", value=tuple(x * a.scale * y * b.scale
                                                   for x, y in zip(a.value, b.value)))
        if b.kind == "constant" and grey(b):
            a, b = b, a
        if a.kind == "constant" and grey(a):
            out = Texture(**{**b.__dict__})
            out.scale = b.scale * a.value[0] * a.scale
            return out
        self.warn(("scale-texture",), d.where,
                  "Texture scale: only a texture times a constant is supported: the second "
                  "factor is ignored")
        return a

    def spectrum_texture_value(self, p: Param, ps: ParamSet):
        name = p.values[0] if p.values else None
        t = self.gs.textures.get(("spectrum", name))
        if t is None:
            if ("float", name) in self.gs.textures:
                t = self.gs.textures[("float", name)]
            else:
                raise SceneError(f"{p.where}: {ps.owner}: unknown texture {name!r} for "
                                 f"\"{p.name}\"")
        if t.kind == "constant":
            return tuple(v * t.scale for v in t.value)
        return t

    def _float_texture_ref(self, p: Param, ps: ParamSet) -> Texture:
        """The float texture a "texture" parameter names, as a Texture (masks, bump maps)."""
        name = p.values[0] if p.values else None
        t = self.gs.textures.get(("float", name))
        if t is None:
            raise SceneError(f"{p.where}: {ps.owner}: unknown float texture {name!r} for "
                             f"\"{p.name}\"")
        return t

    def float_texture_value(self, p: Param, ps: ParamSet, default):
        name = p.values[0] if p.values else None
        t = self.gs.textures.get(("float", name))
        if t is None:
            raise SceneError(f"{p.where}: {ps.owner}: unknown float texture {name!r} for "
                             f"\"{p.name}\"")
        if t.kind == "constant":
            return float(t.value[0] * t.scale)
        self.warn(("floattex", ps.owner, p.name), p.where,
                  f"{ps.owner}: textured \"{p.name}\" is not supported: using {default}")
        return default

    def named_spectrum(self, p: Param, ps: ParamSet, default):
        name = p.values[0]
        m = re.fullmatch(r"metal-(\w+)-(eta|k)", name)
        if m and m.group(1) in METALS:
            val = METALS[m.group(1)][0 if m.group(2) == "eta" else 1]
            self.warn(("namedspec", name), p.where,
                      f"{ps.owner}: named spectrum {name!r} approximated by RGB {val}")
            return val
        if name in NAMED_GLASS:
            v = NAMED_GLASS[name]
            self.warn(("namedspec", name), p.where,
                      f"{ps.owner}: named spectrum {name!r} approximated by eta {v}")
            return (v, v, v)
        self.warn(("namedspec", name), p.where,
                  f"{ps.owner}: spectrum {name!r} (named or from a file) is not supported: "
                  f"using {default}")
        return default

    # -- materials -----------------------------------------------------------------------------

    def _rough(self, ps: ParamSet, mtype: str, default: float, single: bool):
        v4 = mtype in _V4_MATERIALS
        r = ps.float("roughness", default) if single else default
        u = ps.float("uroughness", r)
        v = ps.float("vroughness", r)
        if ps.bool("remaproughness", True):
            f = roughness_to_alpha_v4 if v4 else roughness_to_alpha_v3
            u, v = f(u), f(v)
        return float(u), float(v)

    def _material(self, mtype: str, ps: ParamSet, where: str, name: str) -> MatDef:
        md = MatDef(name, mtype, where)
        if mtype in _V4_MATERIALS:
            self.v4 = True
        shading = self._shading_maps(ps)
        if mtype in _NONE_MATERIALS:
            md.kind, md.reason = "none", "interface"
        elif mtype in ("matte", "diffuse"):
            kd = ps.rgb("Kd" if mtype == "matte" else "reflectance", (0.5, 0.5, 0.5))
            sigma = ps.float("sigma", 0.0)
            if sigma != 0:
                self.warn(("sigma",), where, f"{ps.owner}: Oren-Nayar \"sigma\" is not "
                                             f"supported: Lambertian used")
            md.kind, md.params = "diffuse", {"reflectance": kd}
        elif mtype in ("glass", "dielectric"):
            if mtype == "glass":
                eta = ps.float("eta", ps.float("index", 1.5))
                for n in ("Kr", "Kt"):
                    c = ps.rgb(n, (1.0, 1.0, 1.0))
                    if c != (1.0, 1.0, 1.0):
                        self.warn(("glassK", n), where,
                                  f"{ps.owner}: \"{n}\" other than 1 is not supported (1 used)")
                ur, vr = ps.float("uroughness", 0.0), ps.float("vroughness", 0.0)
                remap = ps.bool("remaproughness", True)
                if ur or vr:
                    if remap:
                        ur, vr = roughness_to_alpha_v3(ur), roughness_to_alpha_v3(vr)
            else:
                p = ps.find("eta")
                if p is not None and p.type == "spectrum" and p.values and \
                        isinstance(p.values[0], str):
                    eta = self.named_spectrum(p, ps, (1.5, 1.5, 1.5))[0]
                else:
                    if p is not None:
                        p.used = False
                    eta = ps.float("eta", 1.5)
                r = ps.float("roughness", 0.0)
                ur, vr = ps.float("uroughness", r), ps.float("vroughness", r)
                if ps.bool("remaproughness", True):
                    ur, vr = roughness_to_alpha_v4(ur), roughness_to_alpha_v4(vr)
            if ur != vr:
                self.warn(("aniso-dielectric",), where,
                          f"{ps.owner}: anisotropic roughness is not supported for dielectrics: "
                          f"the mean alpha is used")
            md.kind = "dielectric"
            md.params = {"eta": float(eta), "roughness": float(0.5 * (ur + vr)),
                         "distribution": "ggx"}
        elif mtype == "thindielectric":
            md.kind, md.params = "dielectric", {"eta": ps.float("eta", 1.5), "thin": True}
        elif mtype == "mirror":
            md.kind, md.params = "mirror", {"reflectance": ps.rgb("Kr", (0.9, 0.9, 0.9))}
        elif mtype in ("metal", "conductor"):
            eta = ps.rgb("eta", METALS["Cu"][0], allow_texture=False)
            k = ps.rgb("k", METALS["Cu"][1], allow_texture=False)
            refl = (1.0, 1.0, 1.0)
            if mtype == "conductor" and ps.has("reflectance"):
                self.warn(("conductor-reflectance",), where,
                          f"{ps.owner}: artist-style \"reflectance\" is approximated as a "
                          f"multiplier of a perfect conductor (eta 0, k 1e4)")
                refl = ps.rgb("reflectance", refl)
                eta, k = (0.0, 0.0, 0.0), (1e4, 1e4, 1e4)
            u, v = self._rough(ps, mtype, 0.01 if mtype == "metal" else 0.0, True)
            md.kind = "conductor"
            md.params = {"eta": tuple(eta), "k": tuple(k), "uroughness": u, "vroughness": v,
                         "distribution": "ggx", "reflectance": refl}
        elif mtype == "substrate":
            kd = ps.rgb("Kd", (0.5, 0.5, 0.5))
            ks = ps.rgb("Ks", (0.5, 0.5, 0.5))
            u, v = self._rough(ps, mtype, 0.1, False)
            md.kind = "substrate"
            md.params = {"Kd": kd, "Ks": ks, "uroughness": u, "vroughness": v,
                         "distribution": "ggx"}
        elif mtype == "plastic":
            kd = ps.rgb("Kd", (0.25, 0.25, 0.25))
            ks = ps.rgb("Ks", (0.25, 0.25, 0.25))
            u, _ = self._rough(ps, mtype, 0.1, True)
            md.kind = "plastic"
            md.params = {"Kd": kd, "Ks": ks, "uroughness": u, "vroughness": u}
        elif mtype in ("coateddiffuse", "coatedconductor"):
            md.kind, md.params = mtype, self._coated(mtype, ps, where)
        elif mtype == "uber":
            kd = ps.rgb("Kd", (0.25, 0.25, 0.25))
            op = ps.rgb("opacity", (1.0, 1.0, 1.0))
            ks = ps.rgb("Ks", (0.25, 0.25, 0.25))
            kr = ps.rgb("Kr", (0.0, 0.0, 0.0))
            if isinstance(kr, Texture):
                self.warn(("uber-kr-tex", name), where, f'{ps.owner}: a textured "Kr" is '
                                                        f'not supported: its mean is used')
                kr = texture_mean(kr)
            kt = ps.rgb("Kt", (0.0, 0.0, 0.0))
            u, v = self._rough(ps, mtype, 0.1, True)
            eta = ps.float("eta", ps.float("index", 1.5))
            md.kind, md.params = "uber", {"Kd": kd, "opacity": op, "Ks": ks, "Kr": kr,
                                          "Kt": kt, "uroughness": u, "vroughness": v, "eta": eta}
        else:
            md.kind = None
            md.reason = f"material type {mtype!r} is not supported"
            for p in ps.params.values():
                p.used = True
            self.warn(("material-type", mtype), where,
                      f"Material type {mtype!r} is not supported (supported: "
                      f"{', '.join(sorted(_SUPPORTED_MATERIALS))})")
        if md.kind not in (None, "none"):
            md.params.update(shading)
        self.report_unused(ps)
        return md

    def _coated(self, mtype: str, ps: ParamSet, where: str) -> dict:
        """pbrt-v4's coateddiffuse / coatedconductor params (cl/render/layered.h): the
        interface's alphas, index and thickness, the slab's albedo and g, the walk's depth and
        samples, and the base (a diffuse reflectance, or a conductor's eta, k and alpha)."""
        remap = ps.bool("remaproughness", True)

        def alphas(prefix):
            r = ps.float(prefix + "roughness", 0.0)
            u, v = ps.float(prefix + "uroughness", r), ps.float(prefix + "vroughness", r)
            return (roughness_to_alpha_v4(u), roughness_to_alpha_v4(v)) if remap else (u, v)

        def scalar_eta(name):
            e = ps.rgb(name, (1.5, 1.5, 1.5), allow_texture=False)
            if len(set(e)) > 1:
                self.warn(("coated-eta", ps.owner), where, f"{ps.owner}: a coloured "
                          f"\"{name}\" is not supported: its mean is used")
            return float(np.mean(e))

        top = "interface." if mtype == "coatedconductor" else ""
        u, v = alphas(top)
        albedo = ps.rgb("albedo", (0.0, 0.0, 0.0))
        if isinstance(albedo, Texture):
            self.warn(("coated-albedo", ps.owner), where, f'{ps.owner}: a textured "albedo" '
                                                          f'is not supported: its mean is used')
            albedo = texture_mean(albedo)
        out = {"uroughness": u, "vroughness": v, "eta": scalar_eta(top + "eta"),
               "thickness": ps.float("thickness", 0.01), "albedo": albedo,
               "g": ps.float("g", 0.0), "maxdepth": ps.int("maxdepth", 10),
               "nsamples": ps.int("nsamples", 1)}
        if mtype == "coateddiffuse":
            out["reflectance"] = ps.rgb("reflectance", (0.5, 0.5, 0.5))
            return out
        cu, cv = alphas("conductor.")
        if cu != cv:
            self.warn(("coated-aniso", ps.owner), where, f"{ps.owner}: an anisotropic "
                      f"conductor base is not supported: the mean alpha is used")
        out["conductor_alpha"] = 0.5 * (cu + cv)
        if ps.has("reflectance"):
            # pbrt-v4's artist reflectance r: eta 1 and k = 2 sqrt(r) / sqrt(1 - r), whose
            # normal-incidence Fresnel is r
            r = ps.rgb("reflectance", (1.0, 1.0, 1.0), allow_texture=False)
            r = np.clip(np.asarray(r, float), 0.0, 0.9999)
            out["conductor_eta"] = (1.0, 1.0, 1.0)
            out["conductor_k"] = tuple(float(x) for x in 2 * np.sqrt(r) / np.sqrt(1 - r))
        else:
            out["conductor_eta"] = ps.rgb("conductor.eta", METALS["Cu"][0], allow_texture=False)
            out["conductor_k"] = ps.rgb("conductor.k", METALS["Cu"][1], allow_texture=False)
        return out

    def _shading_maps(self, ps: ParamSet) -> dict:
        """A material's bump map (pbrt-v3 "bumpmap", pbrt-v4 "displacement": float textures)
        or pbrt-v4 normal map ("normalmap": an image file, linear), as Material params."""
        out = {}
        for name in ("bumpmap", "displacement"):
            p = ps.find(name)
            if p is None:
                continue
            p.used = True
            if p.type != "texture":
                self.warn(("bump-const", name), p.where, f'{ps.owner}: a constant "{name}" '
                                                         f'does not bend the normal (ignored)')
                continue
            out["bump"] = self._float_texture_ref(p, ps)
        fname = ps.string("normalmap", None)
        if fname:
            p = ps.find("normalmap")
            real = self.find_asset(fname, "image", p.where, f"{ps.owner}: normal map",
                                   "the normals are left unbent")
            if real is not None:  # pbrt-v4 looks it up at (u, 1 - v), as an image texture
                out["normalmap"] = Texture("image", filename=str(real.resolve()), srgb=False,
                                           where=p.where)
        return out

    def d_Material(self, d):
        mtype = self._string(d, "a material type")
        ps = self._params(d, f'Material "{mtype}"')
        self.gs.material = self._material(mtype, ps, d.where,
                                          f"{mtype}@{Path(d.file).name}:{d.line}")

    def d_MakeNamedMaterial(self, d):
        name = self._string(d, "a material name")
        ps = self._params(d, f'MakeNamedMaterial "{name}"')
        mtype = ps.string("type", None)
        if mtype is None:
            raise SceneError(f"{d.where}: MakeNamedMaterial {name!r}: no \"string type\"")
        ps.owner = f'MakeNamedMaterial "{name}" ("{mtype}")'
        self.gs.named_materials[name] = self._material(mtype, ps, d.where, name)

    def d_NamedMaterial(self, d):
        name = self._string(d, "a material name")
        md = self.gs.named_materials.get(name)
        if md is None:
            raise SceneError(f"{d.where}: NamedMaterial: no material named {name!r}")
        self.gs.material = md

    def d_AreaLightSource(self, d):
        ltype = self._string(d, "an area light type")
        ps = self._params(d, f'AreaLightSource "{ltype}"')
        if ltype != "diffuse":
            self.warn(("arealight", ltype), d.where,
                      f'AreaLightSource "{ltype}" is not supported: its shapes do not emit')
            self.gs.area = None
            return
        L = ps.rgb("L", (1.0, 1.0, 1.0), allow_texture=False)
        sp = ps.find("scale")
        if sp is not None:
            sp.used = False
            sc = ps.rgb("scale", (1.0, 1.0, 1.0), allow_texture=False)
        else:
            sc = (1.0, 1.0, 1.0)
        two = ps.bool("twosided", False)
        ps.mark("samples", "nsamples")   # sampling hints: irrelevant to the result
        if ps.has("power"):
            self.warn("arealight-power", d.where,
                      'AreaLightSource: "power" is not supported (ignored; L is used)')
            ps.mark("power")
        self.report_unused(ps)
        radiance = tuple(float(a * b) for a, b in zip(L, sc))
        problem = emission_problem(radiance)
        if problem:
            raise SceneError(f'{d.where}: AreaLightSource "diffuse": "L" x "scale": {problem}')
        self.gs.area = AreaLight(radiance, two, d.where)

    # -- shapes --------------------------------------------------------------------------------

    def d_Shape(self, d):
        stype = self._string(d, "a shape type")
        ps = self._params(d, f'Shape "{stype}"')
        mesh = None
        if stype == "trianglemesh":
            mesh = self._trianglemesh(ps, d)
        elif stype == "plymesh":
            mesh = self._plymesh(ps, d)
        elif stype in ("sphere", "disk", "cylinder"):
            mesh = self._analytic(stype, ps, d)
        else:
            for p in ps.params.values():
                p.used = True
            self.warn(("shape", stype), d.where, f'Shape "{stype}" is '
                                                 f'{_UNSUPPORTED_SHAPES_NOTE}')
        alpha = self._alpha_mask(ps, d)
        ps.mark("faceIndices")
        self.report_unused(ps)
        if mesh is not None:
            self._add_shape(mesh, d, alpha)

    def _alpha_mask(self, ps: ParamSet, d):
        """A shape's "alpha" (a float or a float texture; 1, opaque, is None): camera rays,
        shadow rays and photons pass where it is below 1, with probability 1 - alpha (pbrt-v4;
        pbrt-v3 cuts out only alpha 0 and renders a partial alpha opaque). "shadowalpha"
        (pbrt-v3's for shadow rays alone) is the same mask in every file seen."""
        if ps.has("shadowalpha"):
            ps.mark("shadowalpha")
            self.warn(("shadowalpha",), d.where, 'Shape: "shadowalpha" is not supported '
                                                 '(shadow rays use "alpha")')
        p = ps.find("alpha")
        if p is None:
            return None
        if p.type == "texture":
            p.used = True
            return self._float_texture_ref(p, ps)
        a = ps.float("alpha", 1.0)
        if not 0.0 <= a <= 1.0:
            raise SceneError(f"{d.where}: {ps.owner}: \"alpha\" must be in [0, 1], got {a}")
        return None if a >= 1.0 else a

    def _trianglemesh(self, ps: ParamSet, d) -> MeshData:
        P = ps.floats("P")
        if P is None:
            raise SceneError(f"{d.where}: Shape \"trianglemesh\": missing \"point P\"")
        if len(P) % 3:
            raise SceneError(f"{d.where}: Shape \"trianglemesh\": \"P\" has {len(P)} values, "
                             f"not a multiple of 3")
        P = P.reshape(-1, 3)
        idx = ps.ints("indices")
        if idx is None:
            if len(P) != 3:
                raise SceneError(f"{d.where}: Shape \"trianglemesh\": missing \"integer "
                                 f"indices\"")
            idx = np.arange(3)
        if len(idx) % 3:
            raise SceneError(f"{d.where}: Shape \"trianglemesh\": \"indices\" has {len(idx)} "
                             f"values, not a multiple of 3")
        if len(idx) and (idx.min() < 0 or idx.max() >= len(P)):
            raise SceneError(f"{d.where}: Shape \"trianglemesh\": index out of range "
                             f"(0..{len(P) - 1})")
        N = ps.floats("N")
        if N is not None:
            if len(N) != 3 * len(P):
                raise SceneError(f"{d.where}: Shape \"trianglemesh\": \"N\" has {len(N)} values "
                                 f"for {len(P)} points")
            N = N.reshape(-1, 3)
        uv = None
        for name in ("uv", "st"):
            if ps.has(name):
                uv = ps.floats(name)
                if len(uv) != 2 * len(P):
                    raise SceneError(f"{d.where}: Shape \"trianglemesh\": \"{name}\" has "
                                     f"{len(uv)} values for {len(P)} points")
                uv = uv.reshape(-1, 2)
                break
        if ps.has("S"):
            ps.mark("S")
            self.warn("tangents", d.where, 'Shape "trianglemesh": per-vertex tangents "S" '
                                           'are not supported (ignored)')
        return MeshData(P, idx.reshape(-1, 3), uv, N)

    def _analytic(self, stype: str, ps: ParamSet, d) -> MeshData:
        """pbrt's sphere, disk and cylinder with pbrt's defaults, tessellated for the camera
        and resolution declared so far (clcache/scene/shapes.py)."""
        what = f'Shape "{stype}"'
        r = ps.float("radius", 1.0)
        phimax = ps.float("phimax", 360.0)
        if not (math.isfinite(r) and 0 < r <= 1e30):
            raise SceneError(f"{d.where}: {what}: radius must be a finite number > 0, got {r!r}")
        if not (math.isfinite(phimax) and 0 < phimax <= 360):
            raise SceneError(f"{d.where}: {what}: phimax must be in (0, 360], got {phimax!r}")
        if stype == "sphere":
            z0, z1, bound = ps.float("zmin", -r), ps.float("zmax", r), r
        elif stype == "cylinder":
            z0, z1 = ps.float("zmin", -1.0), ps.float("zmax", 1.0)
            bound = math.hypot(r, max(abs(z0), abs(z1)))
        else:
            z0 = z1 = ps.float("height", 0.0)
            inner = ps.float("innerradius", 0.0)
            bound = math.hypot(r, z0)
            if not (math.isfinite(inner) and 0 <= inner < r):
                raise SceneError(f"{d.where}: {what}: innerradius must be in [0, radius), got "
                                 f"{inner!r}")
        if not (math.isfinite(z0) and math.isfinite(z1) and abs(z0) <= 1e30 >= abs(z1)):
            raise SceneError(f"{d.where}: {what}: z limits must be finite, got {z0!r}, {z1!r}")
        m = self.gs.ctm
        scale = float(np.linalg.norm(m[:3, :3], 2))
        cam, fov = (self.camera[0], self.camera[1]) if self.camera else (np.eye(4), 90.0)
        res = self.resolution or ((1280, 720) if self.v4 else (640, 480))
        tol = silhouette_tolerance(cam, fov, "smaller", res, m[:3, 3], scale * bound) / scale
        if stype == "sphere":
            return sphere_mesh(r, z0, z1, phimax, tol)
        if stype == "cylinder":
            return cylinder_mesh(r, z0, z1, phimax, tol)
        return disk_mesh(z0, r, inner, phimax, tol)

    def _plymesh(self, ps: ParamSet, d) -> MeshData | None:
        fname = ps.string("filename", None)
        if fname is None:
            raise SceneError(f"{d.where}: Shape \"plymesh\": missing \"string filename\"")
        return self.load_mesh(fname, d.where, 'Shape "plymesh"')

    def _world_mesh(self, mesh: MeshData, d):
        """World-space vertices, faces oriented as pbrt has them, uv and shading normals."""
        m = self.gs.ctm
        V = transform_points(m, mesh.vertices)
        F = mesh.faces
        swap = swaps_handedness(m)
        if mesh.normals is not None:
            N = transform_normals(m, mesh.normals)
            flip = self.gs.reverse if self.v4 else (self.gs.reverse ^ swap)
            if flip:
                N = -N
            F, sign = orient_to_normals(V, F, N)
            # the file's winding disagrees with N where the reversal differs from the global
            # flip that ReverseOrientation / the handedness swap imply
            expected_all = flip ^ swap
            disagree = int(np.sum(sign > 0)) if expected_all else int(np.sum(sign < 0))
            if disagree:
                self.reoriented[0] += disagree
                self.reoriented[1] += 1
                self.reoriented[2] = self.reoriented[2] or d.where
        else:
            N = None
            if self.gs.reverse ^ swap:
                F = reverse_faces(F)
        return V, F, mesh.uv, N

    def _add_shape(self, mesh: MeshData, d, alpha=None) -> None:
        md = self.gs.material
        if alpha is not None and md.kind not in (None, "none"):
            # the material with this shape's mask: one declaration per (material, mask)
            key = (id(md), id(alpha) if isinstance(alpha, Texture) else alpha)
            if key not in self.masked:
                self.masked[key] = MatDef(md.name, md.type, md.where, md.kind,
                                          {**md.params, "mask": alpha}, md.reason)
            md = self.masked[key]
        if md.kind == "none":
            self.warn(("interface", md.name), d.where,
                      f"shapes with the interface/none material {md.name!r} are invisible in "
                      f"pbrt: skipped")
            return
        V, F, uv, N = self._world_mesh(mesh, d)
        if self.current_object is not None:
            if self.gs.area is not None:
                self.warn("instance-light", d.where,
                          "area lights inside ObjectBegin/ObjectEnd are not supported by pbrt "
                          "either: the instanced shapes do not emit")
            self.current_object.append(ShapeRecord(V, F, uv, N, md, d.where))
            return
        mat = self._material_index(md, d.where)
        emit = -1
        if self.gs.area is not None and len(F):
            a = self.gs.area
            emit = self.builder.add_emitter(Emitter(a.radiance, a.twosided))
        self.builder.add(V, F, uv, N, mat, emit, where=f"{d.where}: Shape")

    def _material_index(self, md: MatDef, where: str) -> int:
        return self.builder.declared_material(md, where, self.substitute, self.warn, "material")

    # -- instancing ----------------------------------------------------------------------------

    def d_ObjectBegin(self, d):
        name = self._string(d, "an object name")
        if self.current_object is not None:
            raise SceneError(f"{d.where}: ObjectBegin inside another object definition")
        self.stack.append(("Object", self.gs.copy(), d.where))
        self.current_object = self.objects[name] = []

    def d_ObjectEnd(self, d):
        if self.current_object is None:
            raise SceneError(f"{d.where}: ObjectEnd without ObjectBegin")
        self._pop(d, "Object")
        self.current_object = None

    def d_ObjectInstance(self, d):
        name = self._string(d, "an object name")
        if self.current_object is not None:
            raise SceneError(f"{d.where}: ObjectInstance inside an object definition")
        recs = self.objects.get(name)
        if recs is None:
            raise SceneError(f"{d.where}: ObjectInstance: unknown object {name!r}")
        m = self.gs.ctm
        swap = swaps_handedness(m)
        for r in recs:
            V = transform_points(m, r.vertices)
            N = None if r.normals is None else transform_normals(m, r.normals)
            F = reverse_faces(r.faces) if swap else r.faces
            self.builder.add(V, F, r.uv, N, self._material_index(r.material, d.where), -1,
                             where=f"{r.where}: instanced Shape")

    # -- result --------------------------------------------------------------------------------

    def load(self):
        display = str(self.path)
        if not os.path.exists(self.path):
            raise SceneError(f"{display}: no such file")
        self.parse_file(self.path, display)
        if self.stack:
            k, _, where = self.stack[-1]
            self.warn("unclosed", where, f"{k}Begin is never closed")
        if self.camera is None:
            self.warn("nocamera", display, "no Camera: pbrt's default perspective camera "
                                           "(fov 90, at the origin looking along +z) is used")
            self.camera = (np.eye(4), 90.0, display, 0.0, 1e6)
        if self.resolution is None:
            self.resolution = (1280, 720) if self.v4 else (640, 480)
        if self.reoriented[0]:
            self.warn("reoriented", self.reoriented[2],
                      f"{self.reoriented[0]} face(s) in {self.reoriented[1]} mesh(es) (the "
                      f"first here) have a "
                      f"winding that disagrees with their vertex normals N: reversed to follow "
                      f"N, as pbrt orients the geometric normal by the shading normal")
        to_world, fov, _, lens, focal = self.camera
        return self.builder.build(name=scene_name(self.path),
                                  camera=Camera(to_world, fov, lens_radius=lens,
                                                focal_distance=focal),
                                  resolution=self.resolution, spp=self.spp,
                                  max_depth=self.max_depth, source=display,
                                  warnings=self.diag.lines(),
                                  pixel_filter=self._pixel_filter())

    def _pixel_filter(self) -> PixelFilter:
        """The file's filter or its version's default (pbrt-v4's gaussian, pbrt-v3's box),
        applied as that version does: pbrt-v4 samples it, pbrt-v3 splats. The version is
        known only once the whole file is read."""
        pf = self.pixel_filter or (PixelFilter("gaussian", (1.5, 1.5)) if self.v4 else
                                   PixelFilter())
        return replace(pf, splat=not self.v4)


_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,39}")


def _not_a_directive(t: Token, first: bool) -> str:
    """Why ``t`` cannot start a directive. The first token of a file is never quoted: the file
    may be no scene at all (an Include of /etc/passwd), and its content must not reach the
    terminal; later, a word is (a typo in a file that has read as pbrt so far)."""
    if t.kind == "id":
        near = difflib.get_close_matches(t.value, DIRECTIVES, 1)
        hint = f" (did you mean {near[0]}?)" if near else ""
        if first:
            return f"expected a directive, found an unknown word{hint or ' (not a pbrt file?)'}"
        if _WORD.fullmatch(t.value):
            return f"unknown directive {t.value!r}{hint}"
        return f"expected a directive, found an unknown word{hint}"
    kind = {"str": "a string", "num": "a number"}.get(t.kind, f"'{t.kind}'")
    return f"expected a directive, found {kind}" + (" (not a pbrt file?)" if first else "")


def _show(t: Token) -> str:
    if t.kind == "str":
        return f'string "{t.value}"'
    if t.kind == "num":
        return f"number {t.value:g}"
    return repr(t.value)


def load_pbrt(path, skip_missing: bool = False, substitute_unsupported: bool = False):
    """Load a pbrt-v3/v4 scene file into a :class:`~clcache.scene.model.Scene`."""
    return PbrtLoader(Path(path), skip_missing, substitute_unsupported).load()


__all__ = ["load_pbrt", "tokenize", "Token", "roughness_to_alpha_v3", "roughness_to_alpha_v4"]
