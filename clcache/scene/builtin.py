"""The embedded default scene: a Cornell-style box built in code (no data files), what
``load_scene(None)`` returns.

A 2 x 2 x 2 room (x in [-1, 1], y in [0, 2], z in [-1, 1]) open towards +z, red wall at
x = -1, green at x = +1, a short and a tall block, and a square ceiling light facing down.
Reflectances are the classic Cornell box measurements averaged to RGB.
"""
from __future__ import annotations

import numpy as np

from .model import Camera, Emitter, Material, Scene

WHITE = (0.73, 0.71, 0.68)
RED = (0.63, 0.065, 0.05)
GREEN = (0.14, 0.45, 0.091)


def _quad(p0, p1, p2, p3):
    """Two triangles of a planar quad p0-p1-p2-p3; the normal follows (p1-p0) x (p2-p0)."""
    return [p0, p1, p2, p3], [(0, 1, 2), (0, 2, 3)]


def _block(cx, cz, half, height, angle):
    """Axis-aligned-in-y box rotated by ``angle`` about y; outward normals."""
    c, s = np.cos(angle), np.sin(angle)
    corners = []
    for x, z in ((-half, -half), (half, -half), (half, half), (-half, half)):
        corners.append((cx + c * x + s * z, cz - s * x + c * z))
    b = [(x, 0.0, z) for x, z in corners]
    t = [(x, height, z) for x, z in corners]
    quads = [_quad(t[0], t[3], t[2], t[1])]               # top, normal +y
    for i in range(4):
        j = (i + 1) % 4
        quads.append(_quad(b[i], t[i], t[j], b[j]))       # sides, outward
    return quads


def cornell_box() -> Scene:
    quads, mats = [], []

    def add(q, m):
        quads.append(q)
        mats.append(m)

    add(_quad((-1, 0, -1), (-1, 0, 1), (1, 0, 1), (1, 0, -1)), 0)      # floor, +y
    add(_quad((-1, 2, -1), (1, 2, -1), (1, 2, 1), (-1, 2, 1)), 0)      # ceiling, -y
    add(_quad((-1, 0, -1), (1, 0, -1), (1, 2, -1), (-1, 2, -1)), 0)    # back, +z
    add(_quad((-1, 0, -1), (-1, 2, -1), (-1, 2, 1), (-1, 0, 1)), 1)    # left (red), +x
    add(_quad((1, 0, -1), (1, 0, 1), (1, 2, 1), (1, 2, -1)), 2)        # right (green), -x
    for q in _block(0.33, 0.37, 0.3, 0.6, -0.29):
        add(q, 0)
    for q in _block(-0.35, -0.38, 0.3, 1.2, 0.31):
        add(q, 0)
    light = len(quads)
    add(_quad((-0.25, 1.98, -0.25), (0.25, 1.98, -0.25), (0.25, 1.98, 0.25),
              (-0.25, 1.98, 0.25)), 3)                                  # light, -y

    verts, faces, fmat, femit = [], [], [], []
    for qi, ((pts, tris), m) in enumerate(zip(quads, mats)):
        base = len(verts)
        verts.extend(pts)
        for tri in tris:
            faces.append([base + k for k in tri])
            fmat.append(m)
            femit.append(0 if qi == light else -1)
    materials = [Material("white", "diffuse", WHITE), Material("red", "diffuse", RED),
                 Material("green", "diffuse", GREEN), Material("light", "diffuse", (0, 0, 0))]
    cam = np.diag([1.0, 1.0, -1.0, 1.0])  # looks down -z; camera +x = world +x
    cam[:3, 3] = (0.0, 1.0, 6.8)
    return Scene(name="cornell", vertices=np.array(verts, np.float64),
                 faces=np.array(faces, np.int64), face_material=np.array(fmat, np.int32),
                 face_emitter=np.array(femit, np.int32), materials=materials,
                 emitters=[Emitter((17.0, 12.0, 4.0))], camera=Camera(cam, 19.5),
                 resolution=(256, 256), spp=64, max_depth=7, source="builtin:cornell")


def furnace_box(le: float = 1.0, rho: float = 0.5, size: float = 1.0) -> Scene:
    """Closed cube [-size, size]^3 whose inward-facing walls all emit ``le`` and reflect ``rho``.

    Seen from inside after at most D scattering events the radiance is
    le * (1 - rho^(D+1)) / (1 - rho) everywhere: the analytic oracle of the integrator.
    """
    s = float(size)
    verts, faces = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = (axis + 1) % 3, (axis + 2) % 3
            quad = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = [0.0, 0.0, 0.0]
                p[axis], p[u], p[v] = sign * s, a * s, b * s
                quad.append(p)
            if sign > 0:  # (u x v) = +axis: reverse to face inwards on the + side
                quad.reverse()
            k = len(verts)
            verts += quad
            faces += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
    cam = np.diag([1.0, 1.0, 1.0, 1.0])
    cam[:3, 3] = (0.1 * s, -0.05 * s, 0.02 * s)
    n = len(faces)
    return Scene(name="furnace", vertices=np.array(verts, np.float64), faces=np.array(faces),
                 face_material=np.zeros(n, np.int32), face_emitter=np.zeros(n, np.int32),
                 materials=[Material("wall", "diffuse", (rho, rho, rho))],
                 emitters=[Emitter((le, le, le))], camera=Camera(cam, 70.0),
                 resolution=(32, 32), spp=16, max_depth=5, source="builtin:furnace")
