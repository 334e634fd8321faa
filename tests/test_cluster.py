"""Renders and sweeps on a Dask LocalCluster of two worker processes (clcache/cluster): the
merged image is the in-process render of the same sample ranges to the bit, a killed worker
loses no samples, a worker that cannot build its kernels fails the job once, and a sweep
writes the same rows as without the cluster."""
import json
import os
import signal
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from clcache import CacheSettings, Pipeline, RenderSettings, load_scene
from clcache.cluster.connect import check_address, connect
from clcache.cluster.render import ClusterError, render_on_cluster, sample_ranges
from clcache.cluster.tasks import SceneJob
from clcache.render.film import Film
from conftest import SCENES, interrupt_after

S = RenderSettings(spp=12, max_depth=4, resolution=(24, 16), seed=5)
CS = CacheSettings(cutoff=2, photons=3000)


@pytest.fixture(scope="module")
def client():
    with connect("local:2") as c:
        yield c


def in_process(settings, cache_settings, task_spp):
    """The same sample ranges rendered here and summed in task order."""
    p = Pipeline(load_scene(None))
    cache = p.build_cache(cache_settings, settings.seed) if cache_settings else None
    film = Film(*settings.resolution)
    for s0, n in sample_ranges(settings.spp, task_spp):
        film.add_film(p.render(replace(settings, spp=n), sample_offset=s0, cache=cache))
    return film, p.render(settings, cache=cache).image()


def test_cluster_render_is_the_in_process_render_of_its_samples(client):
    film = Film(*S.resolution)
    info = render_on_cluster(client, SceneJob.make(None), S, film, CS, task_spp=4)
    same, whole = in_process(S, CS, 4)
    assert info["tasks"] == 3 and info["workers"] == 2 and info["retried"] == 0
    np.testing.assert_array_equal(film.sum, same.sum)  # bit-identical for the same split
    assert film.complete_spp == S.spp
    np.testing.assert_allclose(film.image(), whole, rtol=1e-5, atol=1e-7)  # float32 waves
    assert info["cache"]["photons_stored"] > 0 and info["bytes_received"] == 3 * (film.sum.nbytes + film.weight.nbytes)


def test_a_progressive_render_on_the_cluster_is_its_passes(client):
    """Tasks are whole passes (task_spp 3 rounds up to 4 = two passes of 2 spp), each pass
    against the photons of its own index: the image is the in-process render in passes."""
    cs = CacheSettings(cutoff=2, photons=2000, photon_depth=2, gather="neighbours",
                       schedule="progressive", pass_spp=2)
    film = Film(*S.resolution)
    info = render_on_cluster(client, SceneJob.make(None), S, film, cs, task_spp=3)
    here = Film(*S.resolution)
    Pipeline(load_scene(None)).render_passes(S, cs, here)
    assert info["tasks"] == 3 and info["task_spp"] == 4 and film.complete_spp == S.spp
    np.testing.assert_allclose(film.image(), here.image(), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("schedule", ["fixed", "progressive"])
def test_caustics_on_the_cluster_are_the_in_process_render(client, tmp_path, schedule):
    """A caustic cache travels with the cache settings: a worker builds the fixed one once
    (its own seed stream) or each pass's, as one process does."""
    from test_caustics import SCENE
    path = tmp_path / "c.pbrt"
    path.write_text(SCENE.format(material='Material "dielectric" "float eta" [ 1.5 ]', extra=""))
    cs = CacheSettings(cutoff=2, photons=2000, photon_depth=2, gather="neighbours",
                       schedule=schedule, pass_spp=4, caustic_photons=20000)
    film = Film(*S.resolution)
    info = render_on_cluster(client, SceneJob.make(str(path)), S, film, cs, task_spp=4)
    here = Film(*S.resolution)
    p = Pipeline(load_scene(str(path)))
    p.render_passes(S, cs, here)
    assert film.complete_spp == S.spp and info["tasks"] == 3
    np.testing.assert_allclose(film.image(), here.image(), rtol=1e-5, atol=1e-6)
    assert np.abs(here.image() - p.render(S).image()).max() > 0  # (the caustics count)


def test_a_worker_that_cannot_build_kernels_fails_the_job_once(client):
    def break_builds():
        from clcache.core import device
        device.Device._real_kernel = device.Device.kernel

        def fail(self, *a, **k):
            raise device.KernelBuildError("building render/wavefront.cl failed: BUILD LOG")
        device.Device.kernel = fail

    def mend():
        from clcache.core import device
        device.Device.kernel = device.Device._real_kernel

    client.run(break_builds)
    try:
        job = SceneJob.make(None, max_paths=12345)  # a pipeline no worker has yet
        with pytest.raises(ClusterError, match="could not run the job.*BUILD LOG") as e:
            render_on_cluster(client, job, S, Film(*S.resolution), None, task_spp=1)
        assert str(e.value).count("BUILD LOG") == 1
    finally:
        client.run(mend)


def test_a_killed_worker_loses_no_samples():
    s = RenderSettings(spp=24, max_depth=6, resolution=(48, 32), seed=2)
    with connect("local:2") as c:
        pids = c.run(os.getpid)
        killed = []

        def progress(done, total):
            if not killed:  # after the first result, kill the worker of another task
                victim = sorted(pids.items())[-1][1]
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        film = Film(*s.resolution)
        info = render_on_cluster(c, SceneJob.make(None), s, film, None, progress, task_spp=1)
    same, _ = in_process(s, None, 1)
    assert killed and info["tasks"] == 24
    assert info["retried"] >= 1
    np.testing.assert_array_equal(film.sum, same.sum)
    assert (film.count == s.spp).all()


def test_sweep_on_the_cluster_writes_the_same_rows(client, tmp_path):
    from clcache.measure.reference import ensure_reference
    from clcache.measure.sweep import SweepConfig, run_sweep
    ref = tmp_path / "ref.exr"
    ensure_reference(None, ref, spp=16, max_depth=5, resolution=(16, 16), progress=False,
                     log=lambda m: None)
    cfg = SweepConfig(cutoffs=[1, 2], photons=[200], spps=[4], max_depth=4, resolution=(16, 16),
                      time_budget=0)
    local = run_sweep(None, ref, tmp_path / "local", cfg, progress=False, log=lambda m: None)
    dist = run_sweep(None, ref, tmp_path / "dist", cfg, progress=False, log=lambda m: None,
                     client=client)
    rows = lambda recs: sorted((r["run_id"], r["spp"], r["mse"], r["flip"]) for r in recs)
    assert len(local) >= 4 and rows(local) == rows(dist)
    saved = json.loads((tmp_path / "dist" / "results.json").read_text())
    assert len(saved["runs"]) == len(dist)


def test_cli_render_on_local_cluster_and_its_stats(tmp_path):
    out, st = tmp_path / "c.exr", tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "clcache.cli", "render", "--scheduler", "local:2",
                        "--spp", "8", "--resolution", "16x16", "--quiet", "-o", str(out),
                        "--stats", str(st), "--pass-spp", "1"],  # tasks are whole passes
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    stats = json.loads(st.read_text())
    assert stats["cluster"]["workers"] == 2 and stats["cluster"]["tasks"] == 8
    assert stats["samples"] == 8 * 16 * 16 and out.with_suffix(".png").exists()


def test_bad_scheduler_addresses_are_refused_before_any_work():
    for bad in ("local:0", "local:x", "localhost:8786", "tcp//x"):
        with pytest.raises(ValueError, match="expected a Dask scheduler address"):
            check_address(bad)
    r = subprocess.run([sys.executable, "-m", "clcache.cli", "render", "--scheduler", "local:0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "local:N" in r.stderr


def test_without_scheduler_dask_is_not_imported(tmp_path):
    code = ("import sys; from clcache.cli import main; "
            f"main(['render', '--spp', '1', '--resolution', '8x8', '--quiet', '-o', "
            f"{str(tmp_path / 'x.exr')!r}]); "
            "assert not {'dask', 'distributed'} & set(sys.modules), 'dask was imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_ctrl_c_on_the_cluster_writes_the_samples_merged_so_far(tmp_path):
    out, st = tmp_path / "partial.exr", tmp_path / "s.json"
    p = subprocess.Popen([sys.executable, "-m", "clcache.cli", "render", "--scheduler",
                          "local:1", "--spp", "4000", "--task-spp", "8", "--resolution",
                          "32x32", "-o", str(out), "--stats", str(st)],
                         stderr=subprocess.PIPE, text=True)
    seen, rest = interrupt_after(p, "rendering [", 0.5)
    assert p.returncode == 130, seen + rest
    stats = json.loads(st.read_text())
    assert stats["interrupted"] is True and 0 < stats["samples"] < 32 * 32 * 4000
    assert stats["samples"] % (32 * 32 * 8) == 0  # whole tasks only
    assert "Traceback" not in rest and out.with_suffix(".png").exists()


@pytest.mark.parametrize("tent", [False, True], ids=["box", "tent"])
def test_a_large_image_goes_in_bands_of_pixels(client, monkeypatch, tent):
    """Past BAND_BYTES of sums a task renders a band of pixels; the bands tile the image and
    the merged film is the in-process render of the same (sample range, band) tasks. A
    splatting filter's samples reach the rows beside their band: merged, they give the
    image of one whole render."""
    from clcache.cluster import render as cluster_render
    monkeypatch.setattr(cluster_render, "BAND_BYTES", 32 * 100)  # 100 pixels a band
    s = RenderSettings(spp=4, max_depth=3, resolution=(20, 15), seed=1)
    bands = cluster_render.pixel_bands(300)
    assert len(bands) == 3 and bands[0][0] == 0 and bands[-1][1] == 300
    assert all(a[1] == b[0] for a, b in zip(bands, bands[1:]))
    spec = str(SCENES / "cornell-box" / "scene.pbrt") if tent else None  # radius 1
    film = Film(*s.resolution)
    info = render_on_cluster(client, SceneJob.make(spec), s, film, None, task_spp=2)
    assert info["bands"] == 3 and info["tasks"] == 6 and (film.count == 4).all()
    p = Pipeline(load_scene(spec))
    assert p.scene.pixel_filter.splat and (p.scene.pixel_filter.kind == "tent") == tent
    reach = s.resolution[0] + 1 if tent else 0
    same = Film(*s.resolution)
    for s0, n in sample_ranges(4, 2):
        for a, b in bands:
            part = p.render(replace(s, spp=n), sample_offset=s0, pixels=(a, b))
            same.merge(part.part(a, b, reach))
    np.testing.assert_array_equal(film.sum, same.sum)
    np.testing.assert_array_equal(film.weight, same.weight)
    np.testing.assert_allclose(film.image(), p.render(s).image(), rtol=1e-5, atol=1e-7)
