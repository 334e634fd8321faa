"""cl/render/filter.h on the device (cl/render/filter_test.cl) against numpy: each pixel
filter's sampled offsets follow |f| (chi-square per axis), carry f's sign, and weigh 1 on
average, so the expected pixel is the filter-weighted mean; loaders read each format's
filters with its defaults."""
import numpy as np
import pytest
from scipy import stats

from clcache.render.filters import filter_1d, filter_defines
from clcache.scene import load_scene
from clcache.scene.model import PixelFilter

FILTERS = [PixelFilter("box", (1.5, 0.75)), PixelFilter("tent", (1.0, 2.0)),
           PixelFilter("gaussian", (1.5, 1.5), 0.5), PixelFilter("gaussian", (2.0, 2.0), 0.35),
           PixelFilter("mitchell", (2.0, 2.0)), PixelFilter("mitchell", (2.0, 1.0), b=0, c=0.5)]
N = 200_000


def samples(device, pf, seed=3):
    k = device.kernel("render/filter_test.cl", "filter_samples", filter_defines(pf))
    out = device.empty(16 * N)
    device.run(k, N, np.int32(N), np.uint64(seed), out)
    a = np.empty((N, 4), np.float32)
    import pyopencl as cl
    cl.enqueue_copy(device.queue, a, out)
    return a


@pytest.mark.parametrize("pf", FILTERS, ids=lambda p: f"{p.kind}-{p.radius}")
def test_offsets_follow_the_filter(device, pf):
    a = samples(device, pf)
    for axis, r in enumerate(pf.radius):
        x = a[:, axis].astype(np.float64)
        assert np.all(np.abs(x) <= r * (1 + 1e-6))
        edges = np.linspace(-r, r, 41)
        fine = np.linspace(-r, r, 40 * 400 + 1)
        f = np.abs(filter_1d(pf, fine, r))
        cdf = np.concatenate([[0], np.cumsum((f[1:] + f[:-1]) / 2 * np.diff(fine))])
        p = np.diff(np.interp(edges, fine, cdf)) / cdf[-1]
        seen = np.histogram(x, edges)[0]
        keep = p * N > 5
        chi2 = (((seen - N * p) ** 2) / (N * p))[keep].sum()
        assert stats.chi2.sf(chi2, keep.sum() - 1) > 1e-4, (axis, chi2)
    sign = np.sign(filter_1d(pf, a[:, 0], pf.radius[0]) * filter_1d(pf, a[:, 1], pf.radius[1]))
    w = a[:, 2]
    assert np.all(np.sign(w) == np.where(sign == 0, np.sign(w), sign))
    assert abs(w.mean() - 1) < 4 * w.std() / np.sqrt(N) + 1e-6


def test_the_unit_box_compiles_no_filter():
    assert filter_defines(PixelFilter()) == {}


@pytest.mark.parametrize("text,want", [
    ('PixelFilter "triangle" "float xwidth" [ 1 ] "float ywidth" [ 1 ]', PixelFilter("tent", (1.0, 1.0))),
    ('PixelFilter "gaussian" "float alpha" [ 2 ]', PixelFilter("gaussian", (2.0, 2.0), 0.5)),
    ('PixelFilter "mitchell" "float xradius" [ 1.5 ] "float yradius" [ 1.5 ] "float B" [ 0 ]',
     PixelFilter("mitchell", (1.5, 1.5), b=0.0)),
    ('PixelFilter "box"', PixelFilter()), ("", PixelFilter()),  # pbrt-v3's default: box
    ('Material "diffuse"', PixelFilter("gaussian", (1.5, 1.5)))])  # pbrt-v4's: gaussian
def test_pbrt_filters(tmp_path, text, want):
    p = tmp_path / "f.pbrt"
    p.write_text(f'Camera "perspective"\nWorldBegin\n{text}\n'
                 'Shape "trianglemesh" "point P" [0 0 1 1 0 1 1 1 1] "integer indices" [0 1 2]\n')
    assert load_scene(str(p)).pixel_filter == want


@pytest.mark.parametrize("xml,want", [
    ('<rfilter type="tent"/>', PixelFilter("tent", (1.0, 1.0))),
    ('<rfilter type="box"/>', PixelFilter()),
    ('<rfilter type="gaussian"><float name="stddev" value="0.25"/></rfilter>',
     PixelFilter("gaussian", (1.0, 1.0), 0.25)),
    ('<rfilter type="catmullrom"/>', PixelFilter("mitchell", (2.0, 2.0), b=0.0, c=0.5)),
    ("", PixelFilter("gaussian", (2.0, 2.0), 0.5))])  # Mitsuba 3's default: gaussian
def test_mitsuba_filters(tmp_path, xml, want):
    p = tmp_path / "f.xml"
    p.write_text(f'<scene version="3.0.0"><sensor type="perspective"><film type="hdrfilm">{xml}'
                 '</film></sensor><shape type="rectangle"/></scene>')
    assert load_scene(str(p)).pixel_filter == want


def test_a_wider_filter_blurs_an_edge_and_keeps_the_mean(device, tmp_path):
    """A light filling the left half of the view: with the tent of radius 1 the pixels next
    to the edge mix both sides, and the image mean is the box's (filters conserve energy)."""
    from clcache import Pipeline, RenderSettings
    body = ('LookAt 0 0 5 0 0 0 0 1 0\nCamera "perspective" "float fov" [ 30 ]\n{f}\n'
            'WorldBegin\nMaterial "diffuse" "rgb reflectance" [0 0 0]\n'
            'AreaLightSource "diffuse" "rgb L" [1 1 1]\n'
            'Shape "trianglemesh" "point3 P" [-9 -9 0  0 -9 0  0 9 0  -9 9 0] '
            '"integer indices" [0 1 2 0 2 3]\n')
    imgs = {}
    for name, f in (("box", 'PixelFilter "box"'),
                    ("tent", 'PixelFilter "triangle" "float xwidth" [1] "float ywidth" [1]')):
        (tmp_path / f"{name}.pbrt").write_text(body.format(f=f))
        p = Pipeline(load_scene(str(tmp_path / f"{name}.pbrt")), device)
        imgs[name] = p.render(RenderSettings(256, 1, (16, 16), 1)).image()[..., 0]
    box, tent = imgs["box"], imgs["tent"]
    # the edge lies between columns 7 and 8: the tent of radius 1 reaches half a pixel across
    # it, so the columns beside it read 1/8 and 7/8 where the box reads 0 and 1
    np.testing.assert_allclose(box[:, [7, 8]].mean(axis=0), [0, 1], atol=0.01)
    np.testing.assert_allclose(tent[:, [7, 8]].mean(axis=0), [0.125, 0.875], atol=0.02)
    assert tent.mean() == pytest.approx(box.mean(), abs=0.005)
