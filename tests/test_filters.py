"""cl/render/filter.h and the film's accumulate (cl/render/film.cl) on the device against
numpy: each pixel filter's sampled offsets follow |f| (chi-square per axis), carry f's sign,
and weigh 1 on average, so the expected pixel is the filter-weighted mean; splatted, each
pixel is the filter-weighted mean of the samples in reach, at the positions generate gave
them, whole images and bands alike; loaders read each format's filters with its defaults and
its way of applying them."""
from dataclasses import replace

import numpy as np
import pyopencl as cl
import pytest
from scipy import stats

from clcache.render.filters import filter_1d, filter_defines
from clcache.scene import load_scene
from clcache.scene.model import PixelFilter

FILTERS = [PixelFilter("box", (1.5, 0.75)), PixelFilter("tent", (1.0, 2.0)),
           PixelFilter("gaussian", (1.5, 1.5), 0.5), PixelFilter("gaussian", (2.0, 2.0), 0.35),
           PixelFilter("mitchell", (2.0, 2.0)), PixelFilter("mitchell", (2.0, 1.0), b=0, c=0.5)]
SAMPLED = [replace(pf, splat=False) for pf in FILTERS]
N = 200_000


def samples(device, pf, seed=3):
    k = device.kernel("render/filter_test.cl", "filter_samples", filter_defines(pf))
    out = device.empty(16 * N)
    device.run(k, N, np.int32(N), np.uint64(seed), out)
    a = np.empty((N, 4), np.float32)
    cl.enqueue_copy(device.queue, a, out)
    return a


@pytest.mark.parametrize("pf", SAMPLED, ids=lambda p: f"{p.kind}-{p.radius}")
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
    assert filter_defines(PixelFilter(splat=False)) == {}


def jitters(device, npix, ns, s0, seed):
    """(ns, npix, 2): where generate places each camera sample within its pixel."""
    k = device.kernel("render/filter_test.cl", "pixel_jitters")
    out = device.empty(8 * npix * ns)
    device.run(k, npix * ns, np.int32(npix), np.int32(ns), np.int32(s0), np.uint64(seed), out)
    a = np.empty((ns, npix, 2), np.float32)
    cl.enqueue_copy(device.queue, a, out)
    return a


def splat_reference(pf, w, h, p0, L, jit):
    """numpy: every pixel's sum of f(offset) x L and of f(offset) over the samples L (ns,
    npix, 3) of pixels p0.. at their positions ``jit``; non-finite samples left out."""
    ns, npix, _ = L.shape
    q = p0 + np.arange(npix)
    x = (q % w + jit[..., 0].astype(np.float64)).ravel()
    y = (q // w + jit[..., 1].astype(np.float64)).ravel()
    o = np.arange(w * h)
    f = filter_1d(pf, x[None] - (o % w + 0.5)[:, None], pf.radius[0]) * \
        filter_1d(pf, y[None] - (o // w + 0.5)[:, None], pf.radius[1])
    v = L.reshape(-1, 3).astype(np.float64)
    ok = np.isfinite(v).all(1)
    return f[:, ok] @ v[ok], f[:, ok].sum(1)


def accumulate(device, pf, w, h, p0, L, jit, reach):
    """film.cl's accumulate of the wave L (ns, npix, 4) of pixels p0.. at positions ``jit``,
    returned for every pixel it covers (o0 .. o1, with the splats' margin) as float64 (sum,
    weight, dropped)."""
    ns, npix, _ = L.shape
    o0, o1 = max(0, p0 - reach), min(w * h, p0 + npix + reach)
    k = device.kernel("render/film.cl", "accumulate", filter_defines(pf))
    out = device.empty(48 * (o1 - o0))
    device.run(k, o1 - o0, np.int32(w), np.int32(h), np.int32(p0), np.int32(npix),
               np.int32(ns), np.int32(o0), np.int32(o1 - o0),
               device.to_device(np.ascontiguousarray(L, np.float32)), out,
               device.to_device(np.ascontiguousarray(jit, np.float32)))
    a = np.empty((o1 - o0, 3, 4), np.float32)
    cl.enqueue_copy(device.queue, a, out)
    total = a[:, 0].astype(np.float64) + a[:, 1]
    return o0, o1, total[:, :3], total[:, 3], a[:, 2, 0]


@pytest.mark.parametrize("pf", FILTERS + [PixelFilter("tent", (1.0, 1.0))],
                         ids=lambda p: f"{p.kind}-{p.radius}")
@pytest.mark.parametrize("band", [None, (23, 41)], ids=["image", "band"])
def test_splatting_is_the_filter_weighted_sum_of_samples_in_reach(device, pf, band):
    """Every pixel the wave reaches, against numpy over all samples at their positions; a
    band (the pixels of one wave of a large image, or one cluster
    task) reaches exactly splat_reach's margin; a non-finite sample counts in no pixel and
    is reported once, by its own."""
    from clcache.render.filters import splat_reach
    w, h, ns = 11, 9, 3
    p0, p1 = band or (0, w * h)
    rng = np.random.default_rng(1)
    L = np.ones((ns, p1 - p0, 4), np.float32)
    L[..., :3] = rng.uniform(0, 2, (ns, p1 - p0, 3))
    L[1, 4, 1] = np.inf
    jit = rng.random((ns, p1 - p0, 2), np.float32)
    nx, ny = splat_reach(pf)
    reach = ny * w + nx
    o0, o1, sums, weights, dropped = accumulate(device, pf, w, h, p0, L, jit, reach)
    want, want_w = splat_reference(pf, w, h, p0, L[..., :3], jit)
    np.testing.assert_allclose(sums, want[o0:o1], rtol=2e-5, atol=1e-5)
    np.testing.assert_allclose(weights, want_w[o0:o1], rtol=2e-5, atol=1e-5)
    assert not want_w[:o0].any() and not want_w[o1:].any()  # nothing beyond the margin
    assert dropped.sum() == 1 and dropped[p0 + 4 - o0] == 1
    if band is None:  # a constant image stays constant, edges and corners too
        const = accumulate(device, pf, w, h, 0, np.ones_like(L), jit, reach)
        np.testing.assert_allclose(const[2] / const[3][:, None], 1, rtol=1e-5)


@pytest.mark.parametrize("text,want", [
    ('PixelFilter "triangle" "float xwidth" [ 1 ] "float ywidth" [ 1 ]', PixelFilter("tent", (1.0, 1.0))),
    ('PixelFilter "gaussian" "float alpha" [ 2 ]', PixelFilter("gaussian", (2.0, 2.0), 0.5)),
    ('PixelFilter "mitchell" "float xradius" [ 1.5 ] "float yradius" [ 1.5 ] "float B" [ 0 ]',
     PixelFilter("mitchell", (1.5, 1.5), b=0.0)),
    ('PixelFilter "box"', PixelFilter()), ("", PixelFilter()),  # pbrt-v3's default: box
    ('Material "diffuse"', PixelFilter("gaussian", (1.5, 1.5), splat=False)),  # pbrt-v4's
    ('PixelFilter "triangle"\nMaterial "diffuse"', PixelFilter("tent", (2.0, 2.0), splat=False))])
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


def test_a_render_splats_each_sample_from_where_generate_put_it(device, tmp_path):
    """End to end: a light filling one half of the view behind a sharp edge at x = 8 pixels;
    each camera sample sees 1 or 0 by its position, so the splatted image is numpy's
    filter-weighted mean at the positions generate gave the samples, pixel for pixel (only
    a shared position makes it exact: a film that re-drew them would agree in mean only)."""
    from clcache import Pipeline, RenderSettings
    (tmp_path / "edge.pbrt").write_text(
        'LookAt 0 0 5 0 0 0 0 1 0\nCamera "perspective" "float fov" [ 30 ]\n'
        'PixelFilter "triangle" "float xwidth" [1] "float ywidth" [1]\n'
        'WorldBegin\nMaterial "matte" "rgb Kd" [0 0 0]\n'
        'AreaLightSource "diffuse" "rgb L" [1 1 1]\n'
        'Shape "trianglemesh" "point P" [-9 -9 0  0 -9 0  0 9 0  -9 9 0] '
        '"integer indices" [0 1 2 0 2 3]\n')
    scene = load_scene(str(tmp_path / "edge.pbrt"))
    assert scene.pixel_filter == PixelFilter("tent", (1.0, 1.0), splat=True)
    w = h = 16
    spp, seed = 8, 3
    img = Pipeline(scene, device).render(RenderSettings(spp, 1, (w, h), seed)).image()
    jit = jitters(device, w * h, spp, 0, seed)
    x = np.arange(w * h) % w + jit[..., 0].astype(np.float64)
    lit = np.repeat((x >= 8)[..., None], 3, axis=2).astype(np.float64)
    assert np.abs(x - 8).min() > 1e-4  # no sample on the edge itself, where it could go either way
    s, wsum = splat_reference(scene.pixel_filter, w, h, 0, lit, jit)
    np.testing.assert_allclose(img, (s / wsum[:, None]).reshape(h, w, 3), atol=2e-5)
