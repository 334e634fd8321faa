"""A non-editable install ships the kernel sources and finds them (issue: cl/ as package data)."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_wheel_ships_and_finds_the_kernels(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                        str(tmp_path), str(REPO)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot build a wheel here (no network for the build backend?): "
                    f"{r.stderr.strip()[-300:]}")
    wheel = next(tmp_path.glob("clcache-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    shipped = {n[len("clcache/cl/"):] for n in names if n.startswith("clcache/cl/")}
    sources = {p.relative_to(REPO / "cl").as_posix() for p in (REPO / "cl").rglob("*")
               if p.suffix in (".cl", ".h")}
    assert sources and sources <= shipped
    packages = {p.parent.relative_to(REPO).as_posix() for p in (REPO / "clcache").rglob("*.py")}
    assert packages <= {str(Path(n).parent) for n in names}, "a subpackage is not shipped"
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(site), str(wheel)], check=True)
    code = ("import clcache.core.device as d; print(d.cl_dir()); "
            "assert len(d.assemble_source('render/wavefront.cl')) > 1000")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, check=True, text=True,
                         capture_output=True, env=dict(os.environ, PYTHONPATH=str(site)))
    assert str(site) in out.stdout
