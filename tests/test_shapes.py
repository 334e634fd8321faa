"""Analytic shapes (clcache/scene/shapes.py): pbrt sphere / disk / cylinder and Mitsuba sphere /
disk become meshes whose surface stays within the tolerance of the true one, whose silhouette
a camera ray classifies as the exact shape does except within half a pixel of its edge, and
whose area (so an emitter's power) is the shape's."""
import math

import numpy as np
import pytest

from clcache import Accel, load_scene
from clcache.scene import shapes
from clcache.scene.errors import SceneError
from clcache.scene.model import screen_scale


def surface_distance(md, kind, r, z=(0, 0)):
    """Largest distance from the true surface of points inside the mesh's triangles (their
    centroids and edge midpoints, where a chord strays most)."""
    V, F = md.vertices, md.faces
    pts = np.concatenate([V[F].mean(1), (V[F[:, 0]] + V[F[:, 1]]) / 2,
                          (V[F[:, 1]] + V[F[:, 2]]) / 2, (V[F[:, 2]] + V[F[:, 0]]) / 2])
    if kind == "sphere":
        return np.abs(np.linalg.norm(pts, axis=1) - r).max()
    if kind == "cylinder":
        return np.abs(np.linalg.norm(pts[:, :2], axis=1) - r).max()
    rr = np.linalg.norm(pts[:, :2], axis=1)  # disk: in its plane, within its radius
    return max(np.abs(pts[:, 2] - z[0]).max(), np.clip(rr - r, 0, None).max())


@pytest.mark.parametrize("tol", [1e-2, 1e-3])
def test_tessellations_stay_within_their_tolerance(tol):
    cases = [("sphere", shapes.sphere_mesh(2.0, -2.0, 2.0, 360, tol), 2.0, 4 * math.pi * 4),
             ("cylinder", shapes.cylinder_mesh(1.5, -1, 2, 360, tol), 1.5, 2 * math.pi * 1.5 * 3),
             ("disk", shapes.disk_mesh(0.5, 1.0, 0.25, 360, tol), 1.0, math.pi * (1 - 0.0625))]
    for kind, md, r, area in cases:
        assert surface_distance(md, kind, r, (0.5, 0)) <= tol * 1.001, kind
        V, F = md.vertices, md.faces
        ng = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        assert 0.5 * np.linalg.norm(ng, axis=1).sum() == pytest.approx(area, rel=30 * tol / r)
        outward = np.einsum("ij,ij->i", ng, md.normals[F].sum(1))
        assert (outward > 0).all(), kind  # windings agree with the exact (outward) normals
        assert np.allclose(np.linalg.norm(md.normals, axis=1), 1)
        assert md.uv.min() >= -1e-12 and md.uv.max() <= 1 + 1e-12


PBRT = """LookAt 0 0 -5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
Film "image" "integer xresolution" [ 96 ] "integer yresolution" [ 96 ]
WorldBegin
AttributeBegin
Translate 0.3 -0.2 0
AreaLightSource "diffuse" "rgb L" [ 1 1 1 ]
Shape "sphere" "float radius" [ 1.2 ]
AttributeEnd
Shape "disk" "float radius" [ 9 ] "float height" [ 3 ]
Shape "cylinder" "float radius" [ 0.1 ] "float zmin" [ 4 ] "float zmax" [ 5 ]
"""


def test_pbrt_sphere_silhouette_within_half_a_pixel(tmp_path):
    """Every pixel-centre ray farther than half a pixel from the true sphere's silhouette hits
    the mesh exactly when it hits the sphere; the light's area is the sphere's."""
    path = tmp_path / "s.pbrt"
    path.write_text(PBRT)
    scene = load_scene(str(path))
    w = h = 96
    sx, sy = screen_scale(40.0, w, h)
    j = np.arange(w) + 0.5
    x, y = np.meshgrid((2 * j / w - 1) * sx, (1 - 2 * j / h) * sy)
    m = scene.camera.to_world
    d = x.reshape(-1, 1) * m[:3, 0] + y.reshape(-1, 1) * m[:3, 1] + m[:3, 2]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(m[:3, 3], d.shape)
    _, prim = Accel(scene.vertices, scene.faces).intersect(o, d)
    sphere_faces = np.flatnonzero(scene.face_emitter >= 0)
    hit_mesh = np.isin(prim, sphere_faces)
    c = np.array([0.3, -0.2, 0.0])
    oc = c - o
    along = np.einsum("ij,ij->i", oc, d)
    miss = np.linalg.norm(oc - along[:, None] * d, axis=1) - 1.2  # < 0: the ray hits it
    pixel = 2 * sx / w * along  # a pixel's width at the sphere
    clear = np.abs(miss) > 0.5 * pixel
    assert clear.sum() > 0.9 * w * h
    np.testing.assert_array_equal(hit_mesh[clear], miss[clear] < 0)
    V, F = scene.vertices, scene.faces[sphere_faces]
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]),
                                axis=1).sum()
    # an inscribed mesh is short of the sphere's area by about its tolerance over the radius
    # (here half a pixel at the sphere's 3.8 units: 0.014 / 1.2)
    assert area == pytest.approx(4 * math.pi * 1.2 ** 2, rel=0.012)
    assert len(scene.faces) > len(sphere_faces)  # the disk and cylinder are there too


def test_mitsuba_sphere_and_disk(tmp_path):
    path = tmp_path / "s.xml"
    path.write_text("""<scene version="3.0.0">
<sensor type="perspective"><float name="fov" value="40"/>
<transform name="to_world"><lookat origin="0,0,-5" target="0,0,0" up="0,1,0"/></transform>
</sensor>
<shape type="sphere"><point name="center" x="1" y="0" z="0"/><float name="radius" value="0.5"/>
<emitter type="area"><rgb name="radiance" value="1"/></emitter></shape>
<shape type="disk"><transform name="to_world"><scale value="2"/></transform></shape>
</scene>""")
    scene = load_scene(str(path))
    em = scene.face_emitter >= 0
    V = scene.vertices
    sphere = V[np.unique(scene.faces[em])]
    assert np.allclose(np.linalg.norm(sphere - [1, 0, 0], axis=1), 0.5)
    disk = V[np.unique(scene.faces[~em])]
    assert np.allclose(disk[:, 2], 0) and np.linalg.norm(disk, axis=1).max() == \
        pytest.approx(2.0)
    path.write_text(path.read_text().replace('value="0.5"', 'value="-1"'))
    with pytest.raises(SceneError, match=r"s.xml:\d+: shape \"sphere\": radius must be"):
        load_scene(str(path))


@pytest.mark.parametrize("shape, message", [
    ('Shape "sphere" "float radius" [ -1 ]', "radius must be"),
    ('Shape "disk" "float innerradius" [ 2 ]', "innerradius must be"),
    ('Shape "cylinder" "float phimax" [ 0 ]', "phimax must be"),
])
def test_bad_shape_parameters_name_file_and_line(tmp_path, shape, message):
    path = tmp_path / "b.pbrt"
    path.write_text(PBRT.split("WorldBegin")[0] + "WorldBegin\n" + shape + "\n")
    with pytest.raises(SceneError, match=rf"b.pbrt:5: .*{message}"):
        load_scene(str(path))
