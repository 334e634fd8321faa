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
    from clcache import Renderer, RenderSettings
    from clcache.scene import load_scene
    s = RenderSettings(spp=2, max_depth=4, resolution=(24, 24), seed=0)
    sc = load_scene(None)
    r = Renderer(sc, device, debug_nan=True)
    r.render(s)
    assert r.nan_report is None
    sc.materials[1].reflectance = (np.nan, 0.1, 0.1)     # poison the red wall
    r = Renderer(sc, device, debug_nan=True)
    r.render(s)
    assert r.nan_report and "pixel" in r.nan_report and "bounce" in r.nan_report
