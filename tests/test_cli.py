"""The command line: outputs, stats, exit codes, Ctrl-C, build errors, kernel cache."""
import json
import os
import subprocess
import signal
import sys

import numpy as np
import pytest

from clcache import cli
from clcache.core.device import KernelBuildError, assemble_source
from clcache.core.images import read_image
from clcache.render.film import PIXEL_BYTES
from conftest import SCENES, interrupt_after

STATS_KEYS = {"scene", "resolution", "spp", "max_depth", "seed", "device", "triangles",
              "samples_per_s", "time_s"}
TIME_KEYS = {"load", "bvh", "compile", "preprocess", "render", "total"}


def test_render_writes_exr_png_and_stats(tmp_path):
    out, st = tmp_path / "img.exr", tmp_path / "s.json"
    rc = cli.main(["render", "--spp", "2", "--resolution", "24x16", "--max-depth", "3",
                   "--seed", "5", "-o", str(out), "--stats", str(st), "--quiet"])
    assert rc == 0 and out.exists() and out.with_suffix(".png").exists()
    stats = json.loads(st.read_text())
    assert STATS_KEYS <= set(stats) and TIME_KEYS <= set(stats["time_s"])
    assert stats["resolution"] == [24, 16] and stats["spp"] == 2 and stats["max_depth"] == 3
    px, meta = read_image(out)
    assert px.shape == (16, 24, 3) and np.isfinite(px).all() and px.mean() > 0
    assert meta["seed"] == 5 and meta["max_depth"] == 3 and "scattering" in meta["depth_convention"]


def exit_code(argv):
    """cli.main's exit status, whether argparse exits or main returns."""
    try:
        return cli.main(argv)
    except SystemExit as e:
        return e.code


@pytest.mark.parametrize("args,word", [(["--spp", "0"], "spp"), (["--spp", "x"], "spp"),
                                       (["--resolution", "0x5"], "resolution"),
                                       (["--resolution", "12"], "resolution"),
                                       (["--max-depth", "-2"], "max-depth"),
                                       (["--device", "no-such-device"], "device"),
                                       (["--roulette", "5"], "roulette"),
                                       (["--roulette", "5:1.5"], "max_survival"),
                                       (["--roulette", "0:1"], "roulette start")])
def test_invalid_arguments_exit_2(args, word, capsys, tmp_path):
    assert exit_code(["render", "--quiet", "-o", str(tmp_path / "x.exr")] + args) == 2
    err = capsys.readouterr().err
    assert word in err and len(err.strip().splitlines()) <= 3


def test_no_opencl_platform_is_one_clear_line(monkeypatch, capsys):
    import clcache.core.device as dev
    monkeypatch.setattr(dev, "_all_devices", lambda: [])
    assert cli.main(["devices"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pyopencl[pocl]" in err


def test_build_failure_shows_log_with_cl_file_and_line(device, tmp_path):
    (tmp_path / "inc.h").write_text("#define OK 1\n")
    (tmp_path / "bad.cl").write_text('#include "inc.h"\n\n__kernel void f(__global int *a)\n'
                                     '{ a[0] = not_declared; }\n')
    with pytest.raises(KernelBuildError) as e:
        device.build(assemble_source("bad.cl", tmp_path), ["-DFOO=1"], "bad.cl")
    msg = str(e.value)
    assert f"{tmp_path / 'bad.cl'}:4:" in msg and "not_declared" in msg and "-DFOO=1" in msg


def test_ctrl_c_before_rendering_exits_130_without_a_traceback(tmp_path):
    """Ctrl-C while the kernels compile (an empty PoCL cache: seconds of it) ends the run
    with one line and status 130, writing nothing."""
    out = tmp_path / "never.exr"
    env = dict(os.environ, POCL_CACHE_DIR=str(tmp_path / "kc"), POCL_KERNEL_CACHE="1")
    p = subprocess.Popen([sys.executable, "-m", "clcache.cli", "render", "--spp", "4",
                          "--resolution", "32x32", "-o", str(out)],
                         stderr=subprocess.PIPE, text=True, env=env)
    seen, rest = interrupt_after(p, "features")  # the header, then compiling
    assert p.returncode == 130, seen + rest
    assert "interrupted before rendering" in rest and "Traceback" not in rest, rest
    assert not out.exists()


def test_ctrl_c_writes_what_was_accumulated(tmp_path):
    out = tmp_path / "partial.exr"
    p = subprocess.Popen([sys.executable, "-m", "clcache.cli", "render", "--spp", "1000000",
                          "--resolution", "16x16", "--max-paths", "256", "-o", str(out)],
                         stderr=subprocess.PIPE, text=True)
    seen, rest = interrupt_after(p, "rendering [", 0.5)
    assert p.returncode == 130, seen + rest
    px, meta = read_image(out)
    assert meta["interrupted"] is True and 0 < meta["samples"] < 16 * 16 * 1000000
    assert np.isfinite(px).all() and px.mean() > 0
    assert out.with_suffix(".png").exists()


@pytest.mark.parametrize("sig,again,status", [(signal.SIGTERM, None, 143),
                                              (signal.SIGINT, 0.05, 130)],
                         ids=["sigterm", "ctrl-c twice"])
def test_signals_write_every_output_once_stopped(tmp_path, sig, again, status):
    """SIGTERM is Ctrl-C with status 143; a second signal 50 ms after the first waits until
    the image, its preview and the stats are all written, and the last line says so."""
    out, stats = tmp_path / "partial.exr", tmp_path / "s.json"
    p = subprocess.Popen([sys.executable, "-m", "clcache.cli", "render", "--spp", "1000000",
                          "--resolution", "16x16", "--max-paths", "256", "-o", str(out),
                          "--stats", str(stats)], stderr=subprocess.PIPE, text=True)
    seen, rest = interrupt_after(p, "rendering [", 0.5, sig=sig, again=again)
    assert p.returncode == status, seen + rest
    assert "Traceback" not in rest and "nothing written" not in rest, rest
    assert f"{out.with_suffix('.png')} and {stats}" in rest.strip().splitlines()[-1], rest
    meta = json.loads(stats.read_text())
    assert meta["interrupted"] is True and read_image(out)[1]["samples"] == meta["samples"]


def test_stats_state_the_memory_and_a_run_past_it_is_refused(tmp_path, capsys):
    out, stats = tmp_path / "m.exr", tmp_path / "m.json"
    base = ["render", "--spp", "1", "--resolution", "16x16", "--quiet", "-o", str(out)]
    assert cli.main(base + ["--stats", str(stats)]) == 0
    mem = json.loads(stats.read_text())["memory"]
    assert mem["total_bytes"] == sum(mem["parts"].values()) > 0
    assert mem["parts"]["film"] == 16 * 16 * PIXEL_BYTES
    capsys.readouterr()
    # 2^27 photons of 64 hits: 1.2 TiB, beyond any machine this runs on; refused by name
    # before a photon is traced, and nothing is written
    big = tmp_path / "big.exr"
    assert cli.main(base[:-1] + [str(big), "--photons", str(1 << 27), "--photon-depth",
                                 "64"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--photons 134217728 is the largest part: at most" in err[-1] and not big.exists()
    assert "tracing" not in "".join(err)


def test_a_sample_past_float32_is_dropped_and_counted(tmp_path, capsys):
    """Emission just under float32's maximum overflows the path sums: those samples are
    dropped (counted in the stats and a warning) and the image stays finite; a reflectance of
    1e20 is clamped to 1 with a warning."""
    scene = tmp_path / "hot.pbrt"
    scene.write_text(
        'LookAt 0 0 5 0 0 0 0 1 0\nCamera "perspective"\nWorldBegin\nAttributeBegin\n'
        'AreaLightSource "diffuse" "rgb L" [3.4e38 3.4e38 3.4e38]\n'
        'Shape "trianglemesh" "point3 P" [-1 -1 0 1 -1 0 1 1 0] "integer indices" [0 1 2]\n'
        'AttributeEnd\nMaterial "diffuse" "rgb reflectance" [1e20 1e20 1e20]\n'
        'Shape "trianglemesh" "point3 P" [-5 -5 -1 5 -5 -1 5 5 -1 -5 5 -1] '
        '"integer indices" [0 1 2 0 2 3]\n')
    out, stats = tmp_path / "hot.exr", tmp_path / "hot.json"
    assert cli.main(["render", str(scene), "--spp", "4", "--resolution", "16x16", "--quiet",
                     "-o", str(out), "--stats", str(stats)]) == 0
    err = capsys.readouterr().err
    assert "clamped to 1" in err and "were dropped" in err
    px = read_image(out)[0]
    assert np.isfinite(px).all() and px.max() > 1e37
    assert 0 < json.loads(stats.read_text())["dropped_samples"] < 16 * 16 * 4


def test_second_run_uses_pocl_kernel_cache(tmp_path):
    """A fresh process building the same kernels adds nothing to PoCL's kernel cache."""
    env = dict(os.environ, POCL_CACHE_DIR=str(tmp_path / "kc"), PYOPENCL_NO_CACHE="1")
    code = ("from clcache import Pipeline; from clcache.scene import load_scene; "
            "Pipeline(load_scene(None))")

    def files():  # compiled programs (PoCL also leaves unrelated tempfile_* entries)
        return sorted(str(p) for p in (tmp_path / "kc").rglob("program.bc"))

    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    first = files()
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    assert first and files() == first


def test_cache_options_stats_aov_and_photon_export(tmp_path):
    out, st, ply = tmp_path / "c.exr", tmp_path / "s.json", tmp_path / "ph.ply"
    rc = cli.main(["render", "--spp", "2", "--resolution", "32x32", "--cutoff", "1",
                   "--photons", "3000", "--photon-depth", "4", "--voxel", "0.2",
                   "--cache-gather", "neighbours", "--cache-mode", "indirect",
                   "--hash-buckets", "1000", "--aov", "cache", "--export-photons", str(ply),
                   "-o", str(out), "--stats", str(st), "--quiet"])
    assert rc == 0
    stats = json.loads(st.read_text())
    assert stats["photons_traced"] == 3000 and stats["photons_stored"] > 0
    assert stats["cache_read"] is True
    assert stats["cache_buckets"] == 1000 and stats["cache_bytes"] > 0
    assert {"photon_trace", "photon_sort"} <= set(stats["time_s"])
    assert stats["time_s"]["preprocess"] == pytest.approx(
        stats["time_s"]["photon_trace"] + stats["time_s"]["photon_sort"])
    _, meta = read_image(out)
    assert meta["cache"]["gather"] == "neighbours" and meta["cache"]["voxel"] == 0.2
    aov, ameta = read_image(out.with_suffix(".cache.exr"))
    assert ameta["aov"] == "cache" and np.isfinite(aov).all() and aov.mean() > 0
    import trimesh
    assert len(trimesh.load(ply).vertices) == stats["photons_stored"]


def test_roulette_is_chosen_and_recorded(tmp_path):
    """--roulette reaches the kernels (a later start keeps paths the default ends: another
    image of the same seed) and the EXR's settings."""
    base = ["render", "--spp", "2", "--resolution", "16x16", "--max-depth", "8", "--quiet",
            "--no-cache"]
    imgs = {}
    for rule in ("3:1", "6:0.95"):
        out = tmp_path / f"{rule.replace(':', '_')}.exr"
        assert cli.main(base + ["--roulette", rule, "-o", str(out)]) == 0
        imgs[rule], meta = read_image(out)
        start, survival = rule.split(":")
        assert meta["roulette"] == {"start": int(start), "max_survival": float(survival),
                                    "threshold": 1.0}
    assert not np.array_equal(imgs["3:1"], imgs["6:0.95"])
    default = tmp_path / "default.exr"
    assert cli.main(base + ["-o", str(default)]) == 0
    np.testing.assert_array_equal(read_image(default)[0], imgs["3:1"])


@pytest.mark.parametrize("scene,extra,on", [
    ("veach-bidir", ["--cutoff", "2"], True),        # glass and metal: chains to focus
    ("veach-bidir", ["--cutoff", "1"], False),       # the main cache holds them at vertex 2
    ("veach-bidir", ["--cutoff", "2", "--caustic-photons", "0"], False),
    ("veach-bidir", ["--cutoff", "2", "--paper-cache"], False),  # the seed's method as is
    (None, ["--cutoff", "2"], False)])               # the Cornell box: nothing to focus
def test_the_caustic_cache_is_on_where_it_can_help(tmp_path, scene, extra, on):
    st = tmp_path / "s.json"
    spec = [str(SCENES / scene / "scene.xml")] if scene else []
    assert cli.main(["render", *spec, "--spp", "1", "--resolution", "8x8", "--max-depth", "4",
                     "--quiet", "-o", str(tmp_path / "x.exr"), "--stats", str(st),
                     *extra]) == 0
    cache = json.loads(st.read_text())["cache"]
    assert cache["caustic_photons"] == (cache["photons"] if on else 0)


def test_no_cache_and_cutoff_beyond_depth_render_the_same(tmp_path):
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    base = ["render", "--spp", "1", "--resolution", "16x16", "--max-depth", "2", "--quiet"]
    assert cli.main(base + ["--no-cache", "-o", str(a)]) == 0
    assert cli.main(base + ["--cutoff", "2", "-o", str(b)]) == 0
    np.testing.assert_array_equal(read_image(a)[0], read_image(b)[0])


@pytest.mark.parametrize("args,word", [(["--voxel", "0"], "voxel"), (["--voxel", "nan"], "voxel"),
                                       (["--cache-gather", "x"], "gather"),
                                       (["--hash-buckets", "0"], "hash-buckets"),
                                       # 3.2e9 photon slots: past int32 on any device,
                                       # past this machine's memory before that
                                       (["--photons", "50000000", "--photon-depth", "64",
                                         "--spp", "1", "--resolution", "8x8"],
                                        "--photons 50000000")])
def test_invalid_cache_arguments_exit_2(args, word, capsys, tmp_path):
    assert exit_code(["render", "--quiet", "-o", str(tmp_path / "x.exr")] + args) == 2
    assert word in capsys.readouterr().err


@pytest.mark.parametrize("extra", [["--aov", "cache"], ["--export-photons", "ph.ply"]])
def test_cache_outputs_refuse_no_cache(extra, capsys, tmp_path):
    out = tmp_path / "x.exr"
    argv = ["render", "--quiet", "--no-cache", "--spp", "1", "--resolution", "8x8",
            "-o", str(out)] + [str(tmp_path / a) if a.endswith(".ply") else a for a in extra]
    assert exit_code(argv) == 2
    err = capsys.readouterr().err
    assert extra[0] in err and "--no-cache" in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())  # nothing written


def test_cache_outputs_written_where_the_render_does_not_read_the_cache(tmp_path):
    """A cut-off at or past --max-depth: the image is the path tracer's, bit for bit, and
    the asked-for AOV and photon cloud still come from a real cache."""
    a, b, st, ply = tmp_path / "a.exr", tmp_path / "b.exr", tmp_path / "s.json", tmp_path / "p.ply"
    base = ["render", "--spp", "1", "--resolution", "16x16", "--max-depth", "2", "--quiet"]
    assert cli.main(base + ["--no-cache", "-o", str(a)]) == 0
    assert cli.main(base + ["--cutoff", "2", "--photons", "2000", "--aov", "cache",
                            "--export-photons", str(ply), "--stats", str(st), "-o", str(b)]) == 0
    np.testing.assert_array_equal(read_image(a)[0], read_image(b)[0])
    stats = json.loads(st.read_text())
    assert stats["cache_read"] is False and stats["photons_stored"] > 0
    assert read_image(b)[1]["cache_read"] is False
    aov, ameta = read_image(b.with_suffix(".cache.exr"))
    assert ameta["aov"] == "cache" and np.isfinite(aov).all() and aov.mean() > 0
    import trimesh
    assert len(trimesh.load(ply).vertices) == stats["photons_stored"]


def test_a_bug_is_one_line_exit_70_and_debug_shows_its_traceback(monkeypatch, capsys, tmp_path):
    from clcache.cli import render

    def broken(args):
        raise RuntimeError("an exception no check anticipated")
    monkeypatch.setattr(render, "cmd_render", broken)
    assert cli.main(["render", "-o", str(tmp_path / "x.exr")]) == 70
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("clcache: internal error (RuntimeError: an "
                                                "exception no check anticipated): a bug")
    assert cli.main(["render", "--debug", "-o", str(tmp_path / "x.exr")]) == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and "in broken" in err


def test_a_pocl_that_cannot_compile_is_passed_over_then_named(monkeypatch):
    """The default device is the first PoCL CPU device that compiles a kernel; when none does
    (pyopencl's bundled PoCL on a CPU its LLVM does not know), one line says what to install."""
    from clcache.core import device as dev
    first = dev.select_device(None)
    others = [d for _, _, d in dev._all_devices() if d.int_ptr != first.int_ptr and
              "portable computing language" in d.platform.name.lower()]
    if others:  # the first fails, the next compiles: it is chosen
        monkeypatch.setattr(dev, "_build_failure", lambda d: "error: unknown target CPU "
                            "'generic'" if d.int_ptr == first.int_ptr else None)
        assert dev.select_device(None).int_ptr == others[0].int_ptr
    monkeypatch.setattr(dev, "_build_failure", lambda d: "error: unknown target CPU 'generic'")
    with pytest.raises(dev.DeviceError) as e:
        dev.select_device(None)
    assert "\n" not in str(e.value) and "pocl-opencl-icd" in str(e.value)
    assert "unknown target CPU 'generic'" in str(e.value)


@pytest.mark.parametrize("name,text", [
    ("p.pbrt", 'Camera "perspective"\nWorldBegin\nLightSource "goniometric" "rgb I" [1 1 1]\n'
               'Shape "trianglemesh" "point P" [0 0 1 1 0 1 1 1 1] "integer indices" [0 1 2]\n'),
    ("m.xml", '<scene version="3.0.0"><emitter type="projector"/><shape type="rectangle"/>'
              '</scene>')])
def test_a_scene_whose_every_light_is_unsupported_fails_unless_allowed(tmp_path, capsys, name,
                                                                        text):
    scene, out = tmp_path / name, tmp_path / "x.exr"
    scene.write_text(text)
    base = ["render", str(scene), "--resolution", "8x8", "--spp", "1", "--quiet", "-o", str(out)]
    assert cli.main(base) == 2 and not out.exists()
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{name}:" in err and "every light of the scene" in err and "--allow-no-light" in err
    assert cli.main(base + ["--allow-no-light"]) == 0 and read_image(out)[0].max() == 0


@pytest.mark.parametrize("sig,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_before_the_work_that_keeps_results_ends_at_once(sig, status):
    """Until Signals.raising(), a signal ends the process with one line (raised as an
    exception it could land inside numpy's import, or a driver's C code, and print a traceback
    or abort); it is sent here while numpy imports."""
    code = ("import os, signal, sys\nfrom clcache.cli.signals import Signals\n"
            "s = Signals(); ctx = s.installed(); ctx.__enter__()\n"
            f"os.kill(os.getpid(), {int(sig)})\nimport numpy\nprint('not reached')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == status and "not reached" not in p.stdout
    assert p.stderr.strip() == "clcache: interrupted before rendering; nothing written"
