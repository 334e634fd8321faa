"""Analytic shapes (pbrt sphere / disk / cylinder, Mitsuba sphere / disk) as triangle meshes
with exact normals and the formats' uv, tessellated finely enough that the silhouette lies
within half a pixel of the true one at the file's resolution (``tolerance``): a chord of a
circle of radius r spanning an angle a strays r (1 - cos(a / 2)) from the arc. Used by the
loaders; the renderer sees triangles only.
"""
from __future__ import annotations

import math

import numpy as np

from .meshes import MeshData
from .model import screen_scale

#: Most segments along one parameter (a sphere of 2048 x 1024 is 4M triangles)
MAX_SEGMENTS = 2048
MIN_SEGMENTS = 8
#: Silhouette error allowed, in pixels of the file's resolution
PIXEL_ERROR = 0.5


def silhouette_tolerance(camera_to_world, fov: float, axis: str, resolution, centre, radius) -> float:
    """The largest distance (world units) a tessellated surface of a shape of bounding
    ``radius`` about ``centre`` may stray from the true one, so that at the nearest distance
    the camera can see it from it stays within PIXEL_ERROR pixels."""
    w, h = resolution
    sx, _ = screen_scale(fov, w, h, axis)
    pixel = 2 * sx / w  # a pixel's width at unit distance
    d = abs(float(np.linalg.norm(np.asarray(centre) - camera_to_world[:3, 3])) - radius)
    return PIXEL_ERROR * pixel * max(d, 1e-3 * radius)


def segments(span: float, radius: float, tol: float) -> int:
    """Segments of an arc of ``span`` radians on a circle of ``radius`` whose chords stay
    within ``tol`` of it."""
    if radius <= 0 or span <= 0:
        return MIN_SEGMENTS
    c = 1 - min(tol / radius, 1.0)
    step = 2 * math.acos(max(c, -1.0))
    return int(min(MAX_SEGMENTS, max(MIN_SEGMENTS, math.ceil(span / max(step, 1e-9)))))


def _grid(nu: int, nv: int) -> np.ndarray:
    """Two triangles per cell of an (nu + 1) x (nv + 1) vertex grid, u fastest."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="xy")
    a = (j * (nu + 1) + i).reshape(-1)
    b, c, d = a + 1, a + nu + 1, a + nu + 2
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)


def sphere_mesh(radius: float, zmin: float, zmax: float, phimax_deg: float, tol: float,
           uv_rule: str = "pbrt") -> MeshData:
    """pbrt's sphere (z in [zmin, zmax], phi in [0, phimax]); normals outward. uv: pbrt's
    (phi / phimax, (theta - theta_min) / (theta_max - theta_min)) or Mitsuba's (phi / 2pi,
    theta / pi)."""
    r = abs(radius)
    t0 = math.acos(max(-1.0, min(1.0, min(zmin, zmax) / r)))
    t1 = math.acos(max(-1.0, min(1.0, max(zmin, zmax) / r)))
    phimax = math.radians(max(0.0, min(360.0, phimax_deg)))
    # a point inside a cell strays by both its arcs' sagittas: half the tolerance each
    nu = segments(phimax, r, tol / 2)
    nv = segments(abs(t0 - t1), r, tol / 2)
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="xy")
    phi, theta = u * phimax, t0 + v * (t1 - t0)
    n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)],
                 -1).reshape(-1, 3)
    uv = np.stack([u, v], -1).reshape(-1, 2)
    if uv_rule == "mitsuba":
        uv = np.stack([(phi / (2 * math.pi)).reshape(-1), (theta / math.pi).reshape(-1)], -1)
    return _mesh(r * n, _grid(nu, nv), uv, n)


def disk_mesh(height: float, radius: float, inner: float, phimax_deg: float, tol: float
         ) -> MeshData:
    """pbrt's disk at z = height between the radii, facing +z; uv (phi / phimax,
    (radius - r) / (radius - inner))."""
    r1, r0 = abs(radius), max(0.0, min(abs(inner), abs(radius)))
    phimax = math.radians(max(0.0, min(360.0, phimax_deg)))
    nu = segments(phimax, r1, tol)
    nv = max(1, min(MAX_SEGMENTS, math.ceil(16 * (r1 - r0) / max(r1, 1e-30))))
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="xy")
    phi, rr = u * phimax, r1 - v * (r1 - r0)
    V = np.stack([rr * np.cos(phi), rr * np.sin(phi), np.full_like(rr, height)], -1)
    N = np.tile([0.0, 0.0, 1.0], (V.size // 3, 1))
    return _mesh(V.reshape(-1, 3), _grid(nu, nv), np.stack([u, v], -1).reshape(-1, 2), N)


def cylinder_mesh(radius: float, zmin: float, zmax: float, phimax_deg: float, tol: float
             ) -> MeshData:
    """pbrt's cylinder about z between zmin and zmax, normals outward; uv (phi / phimax,
    (z - zmin) / (zmax - zmin))."""
    r = abs(radius)
    phimax = math.radians(max(0.0, min(360.0, phimax_deg)))
    nu = segments(phimax, r, tol)
    lo, hi = min(zmin, zmax), max(zmin, zmax)
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, 2), indexing="xy")
    phi, z = u * phimax, lo + v * (hi - lo)
    N = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], -1).reshape(-1, 3)
    V = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1).reshape(-1, 3)
    return _mesh(V, _grid(nu, 1), np.stack([u, v], -1).reshape(-1, 2), N)


def _mesh(V, F, uv, N) -> MeshData:
    """Faces wound so that their geometric normals agree with N (outward), degenerate ones
    (a pole's, a full disk's centre) dropped."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    ng = np.cross(b - a, c - a)
    area = np.linalg.norm(ng, axis=1)
    keep = area > 1e-12 * max(float(np.max(area, initial=0.0)), 1e-300)
    F, ng = F[keep], ng[keep]
    flip = np.einsum("ij,ij->i", ng, N[F].sum(axis=1)) < 0
    F[flip] = F[flip][:, ::-1]
    return MeshData(np.asarray(V, np.float64), F, np.asarray(uv, np.float64),
                    np.asarray(N, np.float64))
