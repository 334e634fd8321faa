"""Sweeps (outputs, plots, resume), references (reuse, invalidation) on tiny images of the
builtin scene."""
import csv
import json

import numpy as np
import pytest

from clcache import cli
from clcache.core.images import read_image, write_exr
from clcache.measure.reference import ensure_reference, reference_from_image
from clcache.scene.files import scene_fingerprint
from clcache.measure.sweep import COLUMNS, Run, SweepConfig, plan, run_sweep

RES = (16, 16)
PLOT_FILES = ["error_vs_depth.png", "error_vs_time.png", "parameters.png", "images.png",
              "pareto.png"]


@pytest.fixture(autouse=True)
def cache_dir(tmp_path, monkeypatch):
    """Keep the reference index out of the user's home."""
    monkeypatch.setenv("CLCACHE_CACHE_DIR", str(tmp_path / "index"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CLCACHE_CACHE_DIR", str(d / "index"))
        ensure_reference(None, d / "ref.exr", spp=64, max_depth=16, resolution=RES,
                         progress=False, log=lambda m: None)
    return d / "ref.exr"


def is_png(path, min_bytes=1000):
    return path.exists() and path.stat().st_size > min_bytes and \
        path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_2x2_writes_csv_json_images_and_plots(tmp_path, reference):
    out = tmp_path / "sw"
    rc = cli.main(["sweep", "--reference", str(reference), "--out", str(out),
                   "--resolution", "16x16", "--spp", "2", "--cutoff", "1,2",
                   "--photons", "50,200", "--time-budget", "0.05", "--time-cutoffs", "1",
                   "--quiet"])
    assert rc == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert list(rows[0]) == [c for c, _ in COLUMNS]
    cache = [r for r in rows if r["kind"] == "cache" and r["study"] == "grid"]
    pt = [r for r in rows if r["kind"] == "pt" and r["study"] == "grid"]
    assert len(cache) == 4                                   # 2 cut-offs x 2 photon counts
    assert sorted(int(r["max_depth"]) for r in pt) == [1, 2, 3]  # c and c+1, deduplicated
    assert {int(r["max_depth"]) for r in cache} == {7}       # the scene's max depth
    conv = [r for r in rows if r["study"] == "convergence"]
    assert sorted((r["kind"], int(r["depth"]), r["schedule"]) for r in conv) == \
        [("cache", 1, "fixed"), ("cache", 1, "progressive"), ("pt", 1, ""), ("pt", 2, ""),
         ("pt", 7, "")]                                         # 7: the full-depth tracer
    for r in rows:
        assert float(r["mse"]) >= 0 and 0 <= float(r["flip"]) <= 1
        assert float(r["time_total_s"]) >= float(r["time_render_s"]) > 0
        assert (out / "images" / f"{r['run_id']}.exr").exists()
        assert is_png(out / "images" / f"{r['run_id']}.png", 0)
        assert is_png(out / "images" / f"{r['run_id']}.flip.png", 0)
    assert all(float(r["time_preprocess_s"]) > 0 for r in cache)
    data = json.loads((out / "results.json").read_text())
    assert len(data["runs"]) == len(rows) == 12
    assert "scattering events" in data["meta"]["depth_convention"]
    assert "scattering events" in data["columns"]["max_depth"]
    curve = next(r for r in data["runs"] if r["study"] == "convergence")["curve"]
    assert [p["passes"] for p in curve][:2] == [1, 2][:len(curve)]
    assert [p["spp"] for p in curve][:2] == [1024, 2048][:len(curve)]  # 2^18 samples a pass
    assert (out / "convergence.csv").exists()
    for name in PLOT_FILES:
        assert is_png(out / name), name


def test_resume_after_interrupt_skips_finished_runs(tmp_path, reference):
    out = tmp_path / "sw"
    cfg = SweepConfig(cutoffs=[1], photons=[50, 100], spps=[1], resolution=RES,
                      time_budget=0)

    def stop_after_first(rec, done, total):
        if done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(None, reference, out, cfg, progress=False, on_run=stop_after_first,
                  log=lambda m: None)
    first = json.loads((out / "results.json").read_text())["runs"]
    assert len(first) == 1 and first[0]["run_index"] == 1
    logs = []
    records = run_sweep(None, reference, out, cfg, progress=False, log=logs.append)
    assert len(records) == 4                                 # 2 cache + PT d1, d2
    assert any("1 of 4 runs already done, 3 to go" in m for m in logs)
    again = next(r for r in records if r["key"] == first[0]["key"])
    assert again["finished_at"] == first[0]["finished_at"]
    assert again["session"] == first[0]["session"]
    assert sorted(r["run_index"] for r in records) == [1, 2, 3, 4]
    assert {r["session"] for r in records if r["key"] != first[0]["key"]} != \
        {first[0]["session"]}
    # a third call renders nothing
    calls = []
    run_sweep(None, reference, out, cfg, progress=False, log=lambda m: None,
              on_run=lambda *a: calls.append(a))
    assert calls == []
    # a different reference re-measures the stored images without re-rendering
    ref2 = tmp_path / "ref2.exr"
    write_exr(ref2, read_image(reference)[0] * 1.5)
    recs = run_sweep(None, ref2, out, cfg, progress=False, log=lambda m: None,
                     on_run=lambda *a: calls.append(a))
    assert calls == [] and all(r.get("metrics_recomputed") for r in recs)
    assert all(r["run_index"] <= 4 for r in recs)


def test_equal_time_runs_fill_the_budget(tmp_path, reference):
    cfg = SweepConfig(cutoffs=[1], spps=None, resolution=RES, time_budget=0,
                      equal_time=0.3)
    recs = run_sweep(None, reference, tmp_path / "eq", cfg, progress=False,
                     log=lambda m: None)
    assert {r["study"] for r in recs} == {"equal-time"} and len(recs) == 3
    for r in recs:
        assert r["spp"] >= 1 and r["time_budget_s"] == 0.3
        assert r["time_total_s"] <= 0.3 * 3 + 0.5     # loose: the CPU is shared


def test_plan_rules():
    runs = plan(SweepConfig(cutoffs=[1, 3], photons=[100, 500, 1000], photon_depths=[5, 3],
                            voxels=[1.0, 0.5], design="one-at-a-time", spps=[4],
                            time_budget=0), scene_max_depth=7, scene_spp=64)
    cache = [r for r in runs if r.kind == "cache"]
    assert len(cache) == 2 * (1 + 2 + 1 + 1)       # baseline + variants, per cut-off
    assert sorted({r.max_depth for r in runs if r.kind == "pt"}) == [1, 2, 3, 4]
    grid = plan(SweepConfig(cutoffs=[2], photons=[1, 2], voxels=[None, 1.0], time_budget=0),
                scene_max_depth=7, scene_spp=8)
    assert sum(r.kind == "cache" for r in grid) == 4 and {r.spp for r in grid} == {8}
    with pytest.raises(ValueError, match="must exceed every cut-off"):
        plan(SweepConfig(cutoffs=[3, 7]), scene_max_depth=7, scene_spp=8)
    ok = plan(SweepConfig(cutoffs=[7], max_depth=9, time_budget=0), 7, 8)
    assert {r.max_depth for r in ok if r.kind == "cache"} == {9}
    assert len({r.run_id() for r in runs}) == len(runs)
    assert Run("pt", "grid", 3, spp=4).label() == "PT d3 4spp"


def test_sweep_cli_rejects_cutoff_not_below_max_depth(tmp_path, reference, capsys):
    rc = cli.main(["sweep", "--reference", str(reference), "--out", str(tmp_path / "x"),
                   "--cutoff", "7", "--quiet"])
    assert rc == 2 and "--max-depth 8" in capsys.readouterr().err


def test_reference_reused_until_a_setting_changes(tmp_path):
    out = tmp_path / "r.exr"
    kw = dict(spp=4, max_depth=8, resolution=RES, progress=False, log=lambda m: None)
    r1 = ensure_reference(None, out, **kw)
    assert not r1.reused and out.exists() and out.with_suffix(".png").exists()
    mtime = out.stat().st_mtime_ns
    r2 = ensure_reference(None, out, **kw)
    assert r2.reused and r2.key == r1.key and out.stat().st_mtime_ns == mtime
    logs = []
    r3 = ensure_reference(None, out, **{**kw, "spp": 8, "log": logs.append})
    assert not r3.reused and r3.key != r1.key and out.stat().st_mtime_ns != mtime
    assert any("settings.spp: 4 -> 8" in m for m in logs)
    # the key is in the EXR metadata
    assert read_image(out)[1]["reference_key"] == r3.key
    # another path asking for the same key copies the indexed file instead of rendering
    r4 = ensure_reference(None, tmp_path / "copy.exr", **{**kw, "spp": 8})
    assert r4.reused and "copied" in r4.message
    assert np.array_equal(read_image(tmp_path / "copy.exr")[0], read_image(out)[0])
    r5 = ensure_reference(None, out, **{**kw, "spp": 8, "seed": 1})
    assert not r5.reused


def test_reference_samples_are_not_the_runs_samples(tmp_path):
    """A reference of the same seed, spp and depth as a run is not that run: its samples come
    from seed ^ REFERENCE_STREAM, so errors measured against it are not correlated with it
    (with the runs' own stream, a run at the reference's spp had an MSE of exactly zero)."""
    from clcache import Pipeline, RenderSettings
    from clcache.measure.reference import REFERENCE_STREAM
    from clcache.scene import load_scene
    out = tmp_path / "r.exr"
    ensure_reference(None, out, spp=4, max_depth=3, resolution=RES, progress=False,
                     log=lambda m: None)
    ref, meta = read_image(out)
    assert meta["seed"] == 0 and meta["sample_seed"] == REFERENCE_STREAM
    r = Pipeline(load_scene(None))
    run = r.render(RenderSettings(4, 3, RES, 0)).image()
    assert not np.allclose(run, ref)
    same = r.render(RenderSettings(4, 3, RES, REFERENCE_STREAM)).image()
    # the same samples (the reference sums its two halves: the last bits may differ)
    np.testing.assert_allclose(same.astype(np.float32), ref, rtol=1e-6, atol=1e-9)
    assert meta["noise_mse"] > 0  # the halves' estimate of the reference's own noise


def test_reference_command_reuses(tmp_path, capsys):
    args = ["reference", "--spp", "2", "--max-depth", "4", "--resolution", "8x8", "--quiet",
            "-o", str(tmp_path / "r.exr")]
    assert cli.main(args) == 0
    assert "rendered" in capsys.readouterr().err
    assert cli.main(args) == 0
    assert "reusing" in capsys.readouterr().err
    assert cli.main(args + ["--force"]) == 0
    assert "rendered" in capsys.readouterr().err


def test_scene_fingerprint_follows_referenced_files(tmp_path):
    (tmp_path / "models").mkdir()
    mesh = tmp_path / "models" / "a.ply"
    mesh.write_bytes(b"ply v1")
    (tmp_path / "unrelated.ply").write_bytes(b"x")
    scene = tmp_path / "scene.pbrt"
    scene.write_text('Film "image" "string filename" [ "out.png" ]\nWorldBegin\n'
                     'Shape "plymesh" "string filename" [ "models/a.ply" ]\n'
                     'Texture "t" "spectrum" "imagemap" "string filename" [ "tex/b.tga" ]\n')
    fp1 = scene_fingerprint(str(scene))
    assert set(fp1["files"]) == {"scene.pbrt", "models/a.ply", "tex/b.tga"}
    assert fp1["files"]["tex/b.tga"]["missing"]
    mesh.write_bytes(b"ply v2")
    fp2 = scene_fingerprint(str(scene))
    assert fp2["files"]["models/a.ply"] != fp1["files"]["models/a.ply"]
    (tmp_path / "tex").mkdir()
    (tmp_path / "tex" / "b.jpg").write_bytes(b"jpg")       # a same-stem substitute appears
    assert scene_fingerprint(str(scene))["files"]["tex/b.tga"] != fp2["files"]["tex/b.tga"]
    (tmp_path / "unrelated.ply").write_bytes(b"y")
    assert scene_fingerprint(str(scene))["files"].keys() == fp1["files"].keys()


def test_reference_from_image_resamples_with_warning(tmp_path):
    img = np.full((32, 32, 3), 0.25, np.float32)
    write_exr(tmp_path / "given.exr", img)
    with pytest.warns(UserWarning, match="resampled to 16x16"):
        reference_from_image(tmp_path / "given.exr", tmp_path / "ref.exr", (16, 16))
    px, meta = read_image(tmp_path / "ref.exr")
    assert px.shape == (16, 16, 3) and np.allclose(px, 0.25)
    assert meta["reference_components"]["source_resolution"] == [32, 32]


def test_docs_list_every_csv_column():
    from pathlib import Path
    doc = (Path(__file__).resolve().parents[1] / "docs" / "MEASURE.md").read_text()
    for c, d in COLUMNS:
        assert f"| `{c}` | {d} |" in doc, c


def test_changed_context_is_reported_and_not_reused(tmp_path, reference):
    out = tmp_path / "sw"
    cfg = SweepConfig(cutoffs=[1], spps=[1], resolution=RES, time_budget=0)
    run_sweep(None, reference, out, cfg, progress=False, log=lambda m: None)
    logs, calls = [], []
    cfg2 = SweepConfig(cutoffs=[1], spps=[1], resolution=RES, time_budget=0, seed=1)
    run_sweep(None, reference, out, cfg2, progress=False, log=logs.append,
              on_run=lambda *a: calls.append(a))
    assert len(calls) == 3 and any("different seed" in m for m in logs)
    data = json.loads((out / "results.json").read_text())
    assert len(data["runs"]) == 3 and len(data["earlier_runs"]) == 3


WARM_UP_THEN_RUNS = """
import sys
from pathlib import Path
from clcache import Pipeline, RenderSettings
from clcache.scene import load_scene
from clcache.measure.sweep import Run, _cache_settings, _warm_up
kc = Path(sys.argv[1])
def binaries():  # PoCL's compiled work-group functions, one per kernel and launch shape
    return sorted(str(p) for p in kc.rglob("*.so"))
r = Pipeline(load_scene(None))
res = (32, 32)
# cache builds whose -D options differ from the default's: a bucket count that is no power
# of two, the other gather and mode, a voxel width of its own
runs = [Run("cache", "grid", 3, 4, cutoff=1, photons=500, photon_depth=3, gather="voxel",
            mode="full", buckets=1000),
        Run("cache", "grid", 3, 4, cutoff=2, photons=800, photon_depth=2, voxel=0.01,
            gather="neighbours", mode="indirect", buckets=1000),
        Run("pt", "grid", 3, 4)]
_warm_up(r, runs, res, 0)
first = binaries()
for run in runs:
    cache = r.build_cache(_cache_settings(run)) if run.kind == "cache" else None
    r.render(RenderSettings(run.spp, run.max_depth, res, 0), cache=cache)
assert first and binaries() == first, sorted(set(binaries()) - set(first))
"""


def test_warm_up_leaves_nothing_to_compile(device, tmp_path):
    """A sweep's timed runs compile nothing after its warm-up, whatever -D options their
    cache settings give the kernels (the warm-up once built only the default buckets')."""
    import os
    import subprocess
    import sys
    if "portable computing language" not in device.device.platform.name.lower():
        pytest.skip("checks PoCL's kernel cache; the device is not PoCL")
    kc = tmp_path / "kc"
    env = dict(os.environ, POCL_CACHE_DIR=str(kc), POCL_KERNEL_CACHE="1", PYOPENCL_NO_CACHE="1")
    subprocess.run([sys.executable, "-c", WARM_UP_THEN_RUNS, str(kc)], env=env, check=True)
