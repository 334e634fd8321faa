"""Image metrics: MSE / relMSE against numpy, FLIP against flip_evaluator itself, box
resampling, the compare command."""
import json

import numpy as np
import pytest

from clcache import cli
from clcache.measure import metrics
from clcache.core.images import read_image, write_exr, write_png


def pair(shape=(24, 32, 3), seed=0):
    rng = np.random.default_rng(seed)
    ref = rng.gamma(2.0, 0.3, shape)
    test = np.abs(ref + rng.normal(0, 0.2, shape))
    return test, ref


def test_mse_and_rel_mse_equal_numpy():
    a, b = pair()
    assert metrics.mse(a, b) == pytest.approx(np.mean((a - b) ** 2), rel=1e-12)
    assert metrics.rel_mse(a, b) == pytest.approx(np.mean((a - b) ** 2 / (b ** 2 + 1e-2)),
                                                  rel=1e-12)
    assert metrics.REL_MSE_EPS == 1e-2
    assert metrics.rel_mse(a, b, eps=1.0) == pytest.approx(np.mean((a - b) ** 2 / (b ** 2 + 1)))
    # alpha is ignored; a grey image counts as RGB
    a4 = np.concatenate([a, np.zeros(a.shape[:2] + (1,))], axis=2)
    assert metrics.mse(a4, b) == metrics.mse(a, b)
    assert metrics.mse(a[:, :, :1], b[:, :, :1]) == pytest.approx(
        np.mean((a[:, :, 0] - b[:, :, 0]) ** 2))
    with pytest.raises(ValueError, match="shapes differ"):
        metrics.mse(a, b[:-1])


@pytest.mark.parametrize("hdr", [True, False])
def test_flip_equals_flip_evaluator(hdr):
    import flip_evaluator
    a, b = pair(seed=3)
    if not hdr:
        a, b = np.clip(a, 0, 1), np.clip(b, 0, 1)
    mean, fmap = metrics.flip(a, b, hdr=hdr)
    err, ref_mean, _ = flip_evaluator.evaluate(b.astype(np.float32), a.astype(np.float32),
                                               "HDR" if hdr else "LDR")
    assert mean == pytest.approx(float(ref_mean), rel=1e-6)
    assert fmap.shape == (24, 32, 3) and np.array_equal(fmap, err)
    assert 0 < mean < 1
    assert metrics.flip(b, b, hdr=hdr)[0] == pytest.approx(0.0, abs=1e-6)


def test_box_resample_constant_is_exact():
    img = np.full((30, 50, 3), 0.37)
    for res in [(25, 15), (7, 11), (50, 30), (64, 48), (1, 1)]:
        out = metrics.box_resample(img, res)
        assert out.shape == (res[1], res[0], 3)
        assert np.allclose(out, 0.37, rtol=0, atol=1e-14)


def test_box_resample_checker_is_block_mean():
    y, x = np.mgrid[0:32, 0:48]
    checker = ((x // 4 + y // 4) % 2).astype(np.float64)[:, :, None] * np.array([1.0, 2, 3])
    # 4-pixel cells halved: the same checker with 2-pixel cells
    half = metrics.box_resample(checker, (24, 16))
    y2, x2 = np.mgrid[0:16, 0:24]
    assert np.allclose(half[:, :, 0], (x2 // 2 + y2 // 2) % 2)
    # 8x8 blocks each hold 2x2 cells: mean 0.5 (x channel value)
    assert np.allclose(metrics.box_resample(checker, (6, 4)), 0.5 * np.array([1.0, 2, 3]))
    # any image, integer factor: exactly the block mean
    rng = np.random.default_rng(1)
    img = rng.random((32, 48, 3))
    blocks = img.reshape(8, 4, 12, 4, 3).mean(axis=(1, 3))
    assert np.allclose(metrics.box_resample(img, (12, 8)), blocks, atol=1e-14)


def test_box_resample_non_integer_factor_conserves_mean():
    rng = np.random.default_rng(2)
    img = rng.random((30, 45, 3))
    out = metrics.box_resample(img, (20, 13))
    assert np.allclose(out.mean(axis=(0, 1)), img.mean(axis=(0, 1)), atol=0.02)


def test_match_resolution_warns_only_when_resampling():
    img = np.ones((16, 16, 3))
    with pytest.warns(UserWarning, match="resampled to 8x8"):
        metrics.match_resolution(img, (8, 8))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert metrics.match_resolution(img, (16, 16)) is not None


def test_srgb_roundtrip():
    x = np.linspace(0, 1, 101)
    assert np.allclose(metrics.srgb_decode(metrics.srgb_encode(x)), x, atol=1e-12)


def test_compare_files_hdr_ldr_and_resampling(tmp_path):
    a, b = pair((16, 16, 3), seed=5)
    write_exr(tmp_path / "a.exr", a)
    write_exr(tmp_path / "b.exr", b)
    m, fmap = metrics.compare_files(tmp_path / "a.exr", tmp_path / "b.exr")
    a32, b32 = read_image(tmp_path / "a.exr")[0], read_image(tmp_path / "b.exr")[0]
    assert m["flip_mode"] == "HDR"
    assert m["mse"] == pytest.approx(np.mean((a32.astype(float) - b32) ** 2))
    assert m["flip"] == pytest.approx(metrics.flip(a32, b32)[0])
    # PNG input: LDR-FLIP on the display values
    write_png(tmp_path / "a.png", a)
    m2, _ = metrics.compare_files(tmp_path / "a.png", tmp_path / "b.exr")
    assert m2["flip_mode"] == "LDR"
    # a reference of twice the resolution is box-resampled to the image's, with a warning
    write_exr(tmp_path / "big.exr", np.repeat(np.repeat(b, 2, 0), 2, 1))
    with pytest.warns(UserWarning, match="32x32, resampled to 16x16"):
        m3, _ = metrics.compare_files(tmp_path / "a.exr", tmp_path / "big.exr")
    assert m3["mse"] == pytest.approx(m["mse"], rel=1e-5)


def test_compare_command_prints_metrics_and_writes_flip_map(tmp_path, capsys):
    a, b = pair((16, 16, 3), seed=6)
    write_exr(tmp_path / "img.exr", a)
    write_exr(tmp_path / "ref.exr", b)
    assert cli.main(["compare", str(tmp_path / "img.exr"), str(tmp_path / "ref.exr"),
                     "--json", str(tmp_path / "m.json")]) == 0
    out = capsys.readouterr().out
    assert "MSE" in out and "relMSE" in out and "HDR-FLIP" in out and "b^2 + 0.01" in out
    fm = tmp_path / "img.flip.png"
    assert fm.exists() and fm.stat().st_size > 0
    px, _ = read_image(fm)
    assert px.shape == (16, 16, 3)
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["rel_mse_eps"] == 0.01 and m["flip_mode"] == "HDR"
    assert cli.main(["compare", str(tmp_path / "img.exr"), str(tmp_path / "ref.exr"),
                     "--flip-map", str(tmp_path / "x" / "map.png")]) == 0
    assert (tmp_path / "x" / "map.png").exists()
    assert cli.main(["compare", str(tmp_path / "nope.exr"), str(tmp_path / "ref.exr")]) == 2


def test_compare_command_names_nonfinite_pixels(tmp_path, capsys):
    """A NaN or Inf pixel makes MSE NaN (FLIP counts it as 0): the command says where."""
    a, b = pair((8, 10, 3), seed=7)
    a[3, 5, 1], a[6, 2, 0] = np.nan, np.inf
    write_exr(tmp_path / "img.exr", a)
    write_exr(tmp_path / "ref.exr", b)
    assert cli.main(["compare", str(tmp_path / "img.exr"), str(tmp_path / "ref.exr")]) == 0
    out = capsys.readouterr()
    assert "img.exr has 2 pixel(s) with NaN or Inf (the first at x=5, y=3)" in out.err
    assert "ref.exr" not in out.err and "MSE      nan" in out.out
    assert metrics.nonfinite(b) == (0, None)
