"""The extremes matrix of scripts/extremes.py (quick cases), one test per case."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import extremes  # noqa: E402


@pytest.mark.parametrize("name,case", extremes.QUICK, ids=[n for n, _ in extremes.QUICK])
def test_extreme(name, case):
    case()


def test_debug_nan_mode_reports_first_bad_pixel_and_is_silent_otherwise(device):
    import numpy as np
    from clcache import Pipeline, RenderSettings
    from clcache.scene import load_scene
    s = RenderSettings(spp=2, max_depth=4, resolution=(24, 24), seed=0)
    sc = load_scene(None)
    r = Pipeline(sc, device, debug_nan=True)
    r.render(s)
    assert r.nan_report is None
    # poison the red wall on the device (a scene with a NaN reflectance is refused before)
    import pyopencl as cl
    from clcache.core.layouts import MAT_SLOT_A as SLOT_A, MAT_STRIDE
    from clcache.render.materials import pack_materials
    recs = pack_materials(sc)
    recs[MAT_STRIDE * 1 + SLOT_A, 0] = np.nan
    cl.enqueue_copy(device.queue, r.dscene.materials, recs)
    r.render(s)
    assert r.nan_report and "pixel" in r.nan_report and "bounce" in r.nan_report
