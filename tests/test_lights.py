"""The light table the kernels sample (clcache/lights.py, cl/lights.h) against its geometry."""
import numpy as np

from clcache.render.lights import LIGHT_ROWS, light_records, triangle_areas
from clcache.scene.builtin import cornell_box, furnace_box
from clcache import Pipeline


def _check_records(r):
    lt = r.lights
    rec = lt.records.reshape(-1, LIGHT_ROWS, 4)
    tris = r.accel.tris_host[lt.slots].astype(np.float64)
    assert len(rec) == lt.count > 0
    # v0 and the edges give back the slot's own float32 vertices, in its winding
    np.testing.assert_array_equal(rec[:, 0, :3], tris[:, 0])
    np.testing.assert_allclose(rec[:, 0, :3] + rec[:, 1, :3], tris[:, 1], atol=1e-6)
    np.testing.assert_allclose(rec[:, 0, :3] + rec[:, 2, :3], tris[:, 2], atol=1e-6)
    n = rec[:, 3, :3].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    cr = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    np.testing.assert_allclose(n, cr / np.linalg.norm(cr, axis=1, keepdims=True), atol=1e-6)
    fe = r.scene.face_emitter[r.accel.prim_order[lt.slots]]
    np.testing.assert_array_equal(rec[:, 0, 3], lt.emitters[2 * fe + 1, 0])
    np.testing.assert_array_equal(rec[:, 1, 3], lt.emitters[2 * fe, 3])
    np.testing.assert_array_equal(rec[:, 4, :3], lt.emitters[2 * fe, :3])
    # pdf_area is the area density of choosing by power: it integrates to 1 over the lights
    assert np.isclose(np.sum(rec[:, 0, 3] * triangle_areas(tris)), 1.0, rtol=1e-5)


def test_cornell_light_records_match_the_triangles():
    _check_records(Pipeline(cornell_box()))


def test_furnace_every_wall_is_a_light_record():
    r = Pipeline(furnace_box())
    _check_records(r)
    assert r.lights.count == len(r.scene.faces)


def test_sliver_light_gets_a_unit_normal():
    """A triangle 1e-30 across: its float32 cross product underflows to zero, the float64
    normal does not, so a light sample still has a direction to emit into."""
    t = np.array([[[0, 0, 0], [1e-30, 0, 0], [0, 1e-30, 0]]], np.float32)
    emit = np.array([[1, 1, 1, 0], [0.5, 0, 0, 0]], np.float32)
    rec = light_records(t, emit, np.array([0])).reshape(-1, LIGHT_ROWS, 4)
    np.testing.assert_allclose(rec[0, 3, :3], [0, 0, 1])
    assert rec[0, 0, 3] == 0.5 and rec[0, 1, 3] == 0 and list(rec[0, 4, :3]) == [1, 1, 1]
