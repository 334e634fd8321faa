"""Helpers shared by the scene loaders: transforms, mesh files, file substitution, warnings, and
the builder that turns shapes into the one triangle soup of :class:`~clcache.scene.model.Scene`.

Conventions the loaders fill in (beyond what ``model.py`` states):

- ``Scene.uv`` follows pbrt: (0, 0) is the lower-left corner of an image texture (v grows
  upwards in the image). Mitsuba's uv (v grows downwards) are stored as (u, 1 - v).
- ``Scene.normals``: per-vertex shading normals in world space (inverse-transpose transformed,
  unit length). A zero row means "no shading normal here: use the geometric normal
  cross(v1 - v0, v2 - v0)". ``None`` when no shape has shading normals.
- ``Texture.filename`` is an absolute path.
- ``Material.reflectance`` is a constant-RGB summary of every material (the diffuse albedo, the
  mean of a texture, a conductor's normal-incidence Fresnel reflectance, ...), so that a
  consumer that only reads ``reflectance`` still gets a plausible colour.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SceneError
from .reads import check_file
from .model import Camera, Emitter, Material, Scene, Texture
from ..core.checks import MAX_COORD
from ..core.errors import UserError, shorten
from ..core.images import read_image, srgb_to_linear

IMAGE_EXTS = (".tga", ".png", ".jpg", ".jpeg", ".exr", ".hdr", ".pfm", ".tif", ".tiff", ".bmp",
              ".gif")
MESH_EXTS = (".ply", ".obj")
LINEAR_IMAGE_EXTS = (".exr", ".hdr", ".pfm")


# ---------------------------------------------------------------------------------------------
# Warnings, missing files, substitutions

class Diagnostics:
    """Collects warnings, each listed once (with where it first happened and how often), plus
    the grouped lists of skipped files and sibling substitutions."""

    def __init__(self):
        self._items: dict[object, list] = {}   # key -> [where, message, count]
        self.skipped: list[str] = []
        self.substituted: dict[tuple, list] = {}   # (missing, used, what) -> [where, count]

    def warn(self, key, where: str, message: str) -> None:
        item = self._items.get(key)
        if item is None:
            self._items[key] = [where, message, 1]
        else:
            item[2] += 1

    def lines(self) -> list[str]:
        out = []
        for where, message, count in self._items.values():
            prefix = f"{where}: " if where else ""
            more = f" ({count} occurrences, first here)" if count > 1 else ""
            out.append(shorten(f"{prefix}{message}{more}"))
        if self.substituted:
            items = []
            for (missing, used, what), (where, count) in self.substituted.items():
                more = f", {count} uses" if count > 1 else ""
                items.append(f"{missing} -> {used} ({what}, {where}{more})")
            out.append(f"{len(items)} missing file(s) replaced by an existing sibling with "
                       f"another extension: " + "; ".join(items))
        if self.skipped:
            out.append(f"skip_missing: skipped {len(self.skipped)} missing file(s): "
                       + "; ".join(self.skipped))
        return out


def find_sibling(path: Path, exts: tuple[str, ...]) -> Path | None:
    """An existing file with ``path``'s stem and another extension of ``exts``, if any."""
    for ext in exts:
        if ext == path.suffix.lower():
            continue
        for cand in (path.with_suffix(ext), path.with_suffix(ext.upper())):
            if os.path.exists(cand):
                return cand
    return None


def resolve_file(path: Path, exts: tuple[str, ...], where: str, diag: Diagnostics,
                 what: str) -> Path | None:
    """``path`` if it exists, else a sibling with another extension of the same family (with a
    warning), else ``None`` (the caller decides: error or skip)."""
    if os.path.exists(path):
        return path
    if path.suffix.lower() in exts:
        sib = find_sibling(path, exts)
        if sib is not None:
            key = (path.name, sib.name, what)
            item = diag.substituted.setdefault(key, [where, 0])
            item[1] += 1
            return sib
    return None


# ---------------------------------------------------------------------------------------------
# Transforms

def translate(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def scale(x, y, z) -> np.ndarray:
    return np.diag([float(x), float(y), float(z), 1.0])


def rotate(angle_deg, axis) -> np.ndarray:
    """Rotation by ``angle_deg`` about ``axis`` (right-handed, as pbrt and Mitsuba define it)."""
    a = np.asarray(axis, np.float64)
    n = np.linalg.norm(a)
    if n == 0:
        raise UserError("rotation axis is zero")
    x, y, z = a / n
    t = math.radians(float(angle_deg))
    s, c = math.sin(t), math.cos(t)
    m = np.eye(4)
    m[0, :3] = (x * x + (1 - x * x) * c, x * y * (1 - c) - z * s, x * z * (1 - c) + y * s)
    m[1, :3] = (x * y * (1 - c) + z * s, y * y + (1 - y * y) * c, y * z * (1 - c) - x * s)
    m[2, :3] = (x * z * (1 - c) - y * s, y * z * (1 - c) + x * s, z * z + (1 - z * z) * c)
    return m


def transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, np.float64)
    out = p @ m[:3, :3].T + m[:3, 3]
    w = p @ m[3, :3] + m[3, 3]
    if not np.allclose(w, 1.0):
        out = out / w[:, None]
    return out


def transform_problem(m: np.ndarray) -> str | None:
    """Why ``m`` cannot place geometry (None if it can): not finite, or its linear part
    singular or nearly (a zero scale, or scales 1e12 apart: normals, and the camera's inverse,
    are then undefined or beyond float32's 7 digits)."""
    with np.errstate(all="ignore"):
        if not np.isfinite(m).all():
            return "the transform is not finite (a value overflowed float64)"
        sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    if not sv[-1] > 0:
        return "the transform is singular (a zero scale collapses the geometry)"
    if sv[0] / sv[-1] > 1e12:
        return (f"the transform is degenerate: its scales differ by a factor of "
                f"{sv[0] / sv[-1]:.3g}, beyond the 1e12 that float32 geometry resolves")
    return None


def normal_matrix(m: np.ndarray) -> np.ndarray:
    """The inverse transpose of the linear part (normals transform with it)."""
    return np.linalg.inv(m[:3, :3]).T


def normalize_rows(v: np.ndarray) -> np.ndarray:
    """Unit rows; zero (and non-finite) rows stay zero."""
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v, axis=1)
    ok = np.isfinite(n) & (n > 0)
    out = np.zeros_like(v)
    out[ok] = v[ok] / n[ok, None]
    return out


def transform_normals(m: np.ndarray, n: np.ndarray) -> np.ndarray:
    return normalize_rows(np.asarray(n, np.float64) @ normal_matrix(m).T)


def swaps_handedness(m: np.ndarray) -> bool:
    return bool(np.linalg.det(m[:3, :3]) < 0)


def face_cross(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """cross(v1 - v0, v2 - v0) per face: the renderer's geometric normal (unnormalised)."""
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def reverse_faces(f: np.ndarray, mask=None) -> np.ndarray:
    f = f.copy()
    if mask is None:
        f[:, [1, 2]] = f[:, [2, 1]]
    else:
        f[mask] = f[mask][:, [0, 2, 1]]
    return f


def orient_to_normals(v: np.ndarray, f: np.ndarray, n: np.ndarray):
    """Reverse the faces whose winding normal points away from their vertex normals (as pbrt's
    Faceforward(n, shading.n) does per hit). Returns the faces and, per face, the sign of
    dot(winding normal, summed vertex normals) before the reversal (0: degenerate)."""
    if len(f) == 0:
        return f, np.zeros(0)
    d = np.sign(np.einsum("ij,ij->i", face_cross(v, f), n[f].sum(axis=1)))
    bad = d < 0
    return (reverse_faces(f, bad) if bad.any() else f), d


def angle_weighted_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Smooth vertex normals, each face weighted by its angle at the vertex (what Mitsuba
    computes for meshes without normals unless ``face_normals`` is set)."""
    out = np.zeros_like(v, dtype=np.float64)
    if len(f) == 0:
        return out
    fn = normalize_rows(face_cross(v, f))
    for k in range(3):
        a = v[f[:, (k + 1) % 3]] - v[f[:, k]]
        b = v[f[:, (k + 2) % 3]] - v[f[:, k]]
        cosang = np.einsum("ij,ij->i", normalize_rows(a), normalize_rows(b))
        ang = np.arccos(np.clip(cosang, -1.0, 1.0))
        np.add.at(out, f[:, k], fn * ang[:, None])
    return normalize_rows(out)


# ---------------------------------------------------------------------------------------------
# Mesh files

@dataclass
class MeshData:
    """A mesh in its own (object) space."""
    vertices: np.ndarray              # (V,3) float64
    faces: np.ndarray                 # (F,3) int64
    uv: np.ndarray | None = None      # (V,2) as stored in the file
    normals: np.ndarray | None = None  # (V,3) only when the file has them


def _ply_has_normals(mesh) -> bool:
    raw = mesh.metadata.get("_ply_raw") if isinstance(mesh.metadata, dict) else None
    if raw and "vertex" in raw:
        el = raw["vertex"]
        names = tuple(el.get("properties") or ())
        if not names:
            data = el.get("data")
            names = getattr(getattr(data, "dtype", None), "names", None) or \
                (tuple(data) if isinstance(data, dict) else ())
        return "nx" in names and "ny" in names and "nz" in names
    return False


_VN = re.compile(rb"^\s*vn\s", re.M)


def load_mesh_file(path: Path) -> MeshData:
    """Load a PLY or OBJ with trimesh (``process=False``: the file's vertices and winding are
    kept). Vertex normals are returned only when the file stores them (trimesh would otherwise
    compute them lazily)."""
    import trimesh

    check_file(path, "mesh file")
    mesh = trimesh.load(str(path), process=False)
    if isinstance(mesh, trimesh.Scene):
        geoms = [g for g in mesh.dump() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise UserError("no triangle geometry in the file")
        mesh = trimesh.util.concatenate(geoms) if len(geoms) > 1 else geoms[0]
    if not isinstance(mesh, trimesh.Trimesh):
        raise UserError(f"not a triangle mesh ({type(mesh).__name__})")
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise UserError(f"faces index vertices outside [0, {len(v)}) (the largest index is "
                        f"{int(f.max())}, the smallest {int(f.min())})")
    uv = getattr(mesh.visual, "uv", None)
    uv = None if uv is None or len(uv) != len(v) else np.asarray(uv, np.float64)[:, :2]
    ext = path.suffix.lower()
    if ext == ".ply":
        has_n = _ply_has_normals(mesh)
    elif ext == ".obj":
        has_n = bool(_VN.search(path.read_bytes()))
    else:
        has_n = False
    n = np.asarray(mesh.vertex_normals, np.float64) if has_n else None
    if n is not None and n.shape != v.shape:
        n = None
    return MeshData(v, f, uv, n)


class MeshCache:
    """Each mesh file is read once per scene load, however often it is instanced."""

    def __init__(self):
        self._meshes: dict[str, MeshData] = {}

    def get(self, path: Path) -> MeshData:
        key = os.path.realpath(path)
        if key not in self._meshes:
            self._meshes[key] = load_mesh_file(path)
        return self._meshes[key]


# ---------------------------------------------------------------------------------------------
# Textures and colours

_image_means: dict[tuple[str, bool], tuple[float, float, float]] = {}


def image_mean(filename: str, srgb: bool) -> tuple[float, float, float] | None:
    """Mean linear RGB of an image file (None if it cannot be read). 8-bit images are decoded
    through a 256-entry table (fast); others are averaged as stored."""
    key = (filename, srgb)
    if key in _image_means:
        return _image_means[key]
    try:
        import OpenImageIO as oiio

        from ..core.images import quiet_stderr
        check_file(filename, "image")
        with quiet_stderr():
            inp = oiio.ImageInput.open(filename)
        if inp is None:
            oiio.geterror()  # taken, so OpenImageIO does not print it at exit
            return None
        try:
            eight = inp.spec().format == oiio.UINT8
            with quiet_stderr():
                px = inp.read_image(oiio.UINT8 if eight else oiio.FLOAT)
            if px is None:
                inp.geterror()
                return None
            px = np.asarray(px)
        finally:
            inp.close()
    except Exception:  # noqa: BLE001 - any reader failure means "no mean"
        return None
    if px.ndim == 2:
        px = px[:, :, None]
    nc = px.shape[2]
    chans = [0, 1, 2] if nc >= 3 else [0, 0, 0]
    if eight:
        table = np.arange(256) / 255.0
        if srgb:
            table = srgb_to_linear(table)
        mean = []
        for c in chans:
            hist = np.bincount(px[:, :, c].ravel(), minlength=256)
            mean.append(float(hist @ table / max(hist.sum(), 1)))
    else:
        flat = px[:, :, chans].reshape(-1, 3).astype(np.float64)
        if srgb:
            flat = srgb_to_linear(flat)
        mean = [float(x) for x in flat.mean(axis=0)]
    _image_means[key] = tuple(mean)
    return _image_means[key]


def texture_mean(t) -> tuple[float, float, float]:
    """Constant-RGB summary of a colour value (tuple or Texture)."""
    if not isinstance(t, Texture):
        return tuple(float(x) for x in t)
    if t.kind == "constant":
        base = t.value
    elif t.kind == "image":
        base = image_mean(t.filename, t.srgb) or (0.5, 0.5, 0.5)
    elif t.kind == "checkerboard":
        a = texture_mean(t.tex1) if t.tex1 is not None else (1.0, 1.0, 1.0)
        b = texture_mean(t.tex2) if t.tex2 is not None else (0.0, 0.0, 0.0)
        base = tuple(0.5 * (x + y) for x, y in zip(a, b))
    else:
        base = (0.5, 0.5, 0.5)
    return tuple(float(x) * t.scale for x in base)


def conductor_reflectance(eta, k) -> tuple[float, float, float]:
    """Normal-incidence Fresnel reflectance of a conductor, per channel."""
    eta, k = np.asarray(eta, np.float64), np.asarray(k, np.float64)
    r = ((eta - 1) ** 2 + k ** 2) / ((eta + 1) ** 2 + k ** 2)
    return tuple(float(x) for x in np.broadcast_to(r, (3,)))


def summary_reflectance(kind: str, params: dict) -> tuple[float, float, float]:
    """The constant RGB stored in ``Material.reflectance`` for any kind."""
    if kind in ("diffuse", "mirror"):
        return texture_mean(params["reflectance"])
    if kind in ("substrate", "uber", "plastic", "roughplastic"):
        return texture_mean(params["Kd"])
    if kind == "conductor":
        f = conductor_reflectance(params["eta"], params["k"])
        m = texture_mean(params.get("reflectance", (1.0, 1.0, 1.0)))
        return tuple(a * b for a, b in zip(f, m))
    if kind == "dielectric":
        return (1.0, 1.0, 1.0)
    return (0.5, 0.5, 0.5)


def make_material(name: str, kind: str, params: dict, twosided: bool = True,
                  where: str = "") -> Material:
    return Material(name=name, kind=kind, reflectance=summary_reflectance(kind, params),
                    params=params, twosided=twosided, where=where)


# ---------------------------------------------------------------------------------------------
# The builder

class SceneBuilder:
    """Accumulates world-space shapes into one triangle soup."""

    def __init__(self):
        self._v, self._f, self._uv, self._n = [], [], [], []
        self._fm, self._fe = [], []
        self._nv = 0
        self._any_uv = False
        self._any_n = False
        self.materials: list[Material] = []
        self.emitters: list[Emitter] = []
        self.dropped_lights: list[str] = []  # "file:line (kind)" of lights not rendered
        self.point_lights: list = []  # PointLight, point and spot lights
        self.distant_lights: list = []  # DistantLight
        self.infinite_lights: list = []  # InfiniteLight
        self._material_index: dict[int, tuple[int, object]] = {}

    def material_index(self, key: object, make) -> int:
        """Index of the material declared by the object ``key`` (compared by identity), made
        with ``make()`` on first use. The builder keeps ``key`` alive, so that its id cannot be
        reused by a later declaration."""
        entry = self._material_index.get(id(key))
        if entry is None:
            entry = (len(self.materials), key)
            self.materials.append(make())
            self._material_index[id(key)] = entry
        return entry[0]

    def declared_material(self, d, where: str, substitute: bool, warn, what: str,
                          twosided: bool = True) -> int:
        """Index of a loader's material declaration ``d`` (``name``, ``kind``, ``params``,
        ``where``, ``reason``). An unsupported one (``kind`` None) used at ``where`` is an error
        naming both places, or diffuse 0.5 with a warning when ``substitute``."""
        if d.kind is None:
            if not substitute:
                raise SceneError(f"{where}: this shape uses {what} {d.name!r} (declared at "
                                 f"{d.where}): {d.reason}; --substitute-unsupported renders "
                                 f"it as diffuse 0.5")
            warn(("substituted", d.name), where, f"{what} {d.name!r} ({d.reason}, declared at "
                                                 f"{d.where}) replaced by diffuse 0.5")
            return self.material_index(d, lambda: make_material(
                d.name, "diffuse", {"reflectance": (0.5, 0.5, 0.5)}, twosided, d.where))
        return self.material_index(
            d, lambda: make_material(d.name, d.kind, d.params, twosided, d.where))

    def add_emitter(self, e: Emitter) -> int:
        self.emitters.append(e)
        return len(self.emitters) - 1

    def add(self, vertices, faces, uv, normals, material: int, emitter: int = -1,
            where: str = "") -> None:
        """Add a world-space mesh; ``where`` (file:line and shape) names it in errors."""
        v = np.asarray(vertices, np.float64).reshape(-1, 3)
        f = np.asarray(faces, np.int64).reshape(-1, 3)
        if len(f) == 0:
            return
        uv = None if uv is None else np.asarray(uv, np.float64).reshape(-1, 2)
        # positions, and texture coordinates (a lookup there would be NaN: inf - inf filter
        # weights); a non-finite normal is dropped for the geometric normal instead
        for rows, what in ((v, "coordinate"), (uv, "texture coordinate")):
            bad = None if rows is None else ~np.isfinite(rows).all(axis=1)
            if bad is not None and bad.any():
                i = int(np.argmax(bad))
                raise SceneError(f"{where or 'mesh'}: vertex {i} has a non-finite {what} "
                                 f"{rows[i].tolist()}")
        far = np.abs(v).max(axis=1) > MAX_COORD
        if far.any():
            i = int(np.argmax(far))
            raise SceneError(f"{where or 'mesh'}: vertex {i} at {v[i].tolist()} lies beyond "
                             f"{MAX_COORD:g}, past what float32 positions hold")
        if uv is not None and (np.abs(uv) > MAX_COORD).any():
            i = int(np.argmax((np.abs(uv) > MAX_COORD).any(axis=1)))
            raise SceneError(f"{where or 'mesh'}: vertex {i} has texture coordinates "
                             f"{uv[i].tolist()} beyond {MAX_COORD:g}, past what float32 holds")
        self._v.append(v)
        self._f.append(f + self._nv)
        self._uv.append(uv)
        self._n.append(None if normals is None else np.asarray(normals, np.float64).reshape(-1, 3))
        self._any_uv |= uv is not None
        self._any_n |= normals is not None
        self._fm.append(np.full(len(f), material, np.int32))
        self._fe.append(np.full(len(f), emitter, np.int32))
        self._nv += len(v)

    @property
    def num_triangles(self) -> int:
        return int(sum(len(f) for f in self._f))

    def build(self, *, name: str, camera: Camera, resolution, spp: int, max_depth: int,
              source: str, warnings: list[str], pixel_filter=None) -> Scene:
        if self._v:
            verts = np.concatenate(self._v)
            faces = np.concatenate(self._f)
            fm, fe = np.concatenate(self._fm), np.concatenate(self._fe)
        else:
            verts, faces = np.zeros((0, 3)), np.zeros((0, 3), np.int64)
            fm, fe = np.zeros(0, np.int32), np.zeros(0, np.int32)
        uv = normals = None
        if self._any_uv:
            uv = np.concatenate([u if u is not None else np.zeros((len(v), 2))
                                 for u, v in zip(self._uv, self._v)])
        if self._any_n:
            normals = np.concatenate([n if n is not None else np.zeros((len(v), 3))
                                      for n, v in zip(self._n, self._v)])
        return Scene(name=name, vertices=verts, faces=faces, face_material=fm, face_emitter=fe,
                     materials=self.materials, emitters=self.emitters, camera=camera,
                     resolution=(int(resolution[0]), int(resolution[1])), spp=int(spp),
                     max_depth=int(max_depth), source=source, warnings=warnings, uv=uv,
                     normals=normals, dropped_lights=list(self.dropped_lights),
                     point_lights=list(self.point_lights),
                     distant_lights=list(self.distant_lights),
                     infinite_lights=list(self.infinite_lights),
                     **({"pixel_filter": pixel_filter} if pixel_filter else {}))


def scene_name(path: Path) -> str:
    """The file stem, or the folder's name for a generic ``scene.*``."""
    stem = path.stem
    if stem.lower() == "scene" and path.resolve().parent.name:
        return path.resolve().parent.name
    return stem


class LoaderBase:
    """State and helpers that both file-format loaders (pbrt.py, mitsuba.py) share."""

    def __init__(self, path: Path, skip_missing: bool, substitute_unsupported: bool):
        self.path = Path(path)
        self.base = self.path.resolve().parent
        self.skip_missing = skip_missing
        self.substitute = substitute_unsupported
        self.diag = Diagnostics()
        self.meshes = MeshCache()
        self.builder = SceneBuilder()

    def warn(self, key, where: str, message: str) -> None:
        self.diag.warn(key, where, message)

    def drop_light(self, where: str, kind: str, message: str) -> None:
        """A light of a kind not rendered: warned once, and listed in Scene.dropped_lights."""
        self.builder.dropped_lights.append(f"{where} ({kind})")
        self.warn(("light", kind), where, message)

    def _resolve(self, name: str) -> Path:
        """``name`` relative to the scene file's folder (absolute names unchanged)."""
        p = Path(name)
        return p if p.is_absolute() else self.base / p

    def find_asset(self, fname: str, kind: str, where: str, what: str,
                   skipped: str) -> Path | None:
        """The ``kind`` ("mesh" or "image") file ``fname`` relative to the scene, through the
        sibling-extension rule; a missing one is None when skipping missing files (listed
        with what ``skipped`` says happens then), else an error naming ``where`` and
        ``what``."""
        path = self._resolve(fname)
        real = resolve_file(path, MESH_EXTS if kind == "mesh" else IMAGE_EXTS, where,
                            self.diag, kind)
        if real is None:
            if not self.skip_missing:
                raise SceneError(f"{where}: {what}: {kind} file {fname!r} not found (looked "
                                 f"for {path}; with --skip-missing {skipped})")
            self.diag.skipped.append(f"{fname} ({where}; {skipped})")
        return real

    def load_environment(self, fname: str, where: str, what: str) -> np.ndarray | None:
        """The environment image ``fname`` (relative to the scene) as (H, W, 3) float32 linear
        RGB (8-bit formats sRGB-decoded); a missing one is None when skipping missing files
        (and listed), an unreadable one an error naming ``where`` and ``what``."""
        real = self.find_asset(fname, "image", where, what, "the environment is left out")
        if real is None:
            return None
        check_file(real, "image", where=where)
        try:
            px, _ = read_image(real)
        except OSError as e:
            raise SceneError(f"{where}: {what}: {e}") from None
        if px.shape[2] < 3:
            px = np.repeat(px[:, :, :1], 3, axis=2)
        px = px[:, :, :3].astype(np.float32)
        if real.suffix.lower() not in LINEAR_IMAGE_EXTS:
            px = srgb_to_linear(np.clip(px, 0, 1)).astype(np.float32)
        if not np.isfinite(px).all() or (px < 0).any():
            raise SceneError(f"{where}: {what}: image {fname!r} has negative or non-finite "
                             f"texels")
        return px

    def load_mesh(self, fname: str, where: str, what: str) -> "MeshData | None":
        """The mesh file ``fname`` (relative to the scene), through the sibling-extension rule;
        a missing one is None when skipping missing files (and listed), else an error naming
        ``where`` (file:line) and ``what`` (the shape)."""
        real = self.find_asset(fname, "mesh", where, what, "it is skipped")
        if real is None:
            return None
        try:
            return self.meshes.get(real)
        except UserError as e:  # our own checks of what the reader returned
            raise SceneError(f"{where}: {what}: {fname!r}: {e}") from None
        except Exception as e:  # noqa: BLE001 - trimesh raises many kinds
            raise SceneError(f"{where}: {what}: cannot load {fname!r}: not a readable "
                             f"{real.suffix.lstrip('.').upper() or 'mesh'} file (the reader "
                             f"stopped with {type(e).__name__})") from None
