"""Every layout shared by host and kernels is defined once (clcache/core/layouts.py) and the
kernels see it as the host does: values, the CacheGrid struct's offsets and size, and the
argument groups' order."""
import re
from pathlib import Path

import numpy as np
import pyopencl as cl
import pytest

from clcache.core import layouts
from clcache.core.device import LAYOUTS_HEADER, assemble_source

CL = Path(__file__).resolve().parents[1] / "cl"


def kernel_sources():
    return {p.relative_to(CL).as_posix(): p.read_text() for p in CL.rglob("*")
            if p.suffix in (".cl", ".h")}


def test_no_kernel_source_defines_a_shared_name():
    """A shared constant, struct or argument group written again in cl/ would drift."""
    shared = set(layouts.CONSTANTS) | {"CacheGrid"} | {
        f"{g}_{part}" for g in layouts.ARG_GROUPS for part in ("PARAMS", "NAMES", "FIELDS")}
    for name, text in kernel_sources().items():
        defined = set(re.findall(r"^\s*#\s*define\s+(\w+)", text, re.M))
        defined |= set(re.findall(r"}\s*(\w+)\s*;", text))  # typedef struct {...} Name;
        assert not defined & shared, f"cl/{name} defines {sorted(defined & shared)} itself"
    assert not (CL / LAYOUTS_HEADER).exists(), "the header is generated, not a file in cl/"


def test_every_kernel_program_reads_the_generated_header():
    """Each program whose code uses a shared name includes the header (so none falls back
    to an undefined macro, which OpenCL C would read as 0 in an #if)."""
    for name, text in kernel_sources().items():
        if not name.endswith(".cl"):
            continue
        src = assemble_source(name)
        used = {k for k in layouts.CONSTANTS if re.search(rf"\b{k}\b", src)}
        if used:
            assert "generated from clcache/core/layouts.py" in src, name


def test_the_device_sees_the_host_layouts(device, tmp_path):
    """A kernel compiled with the header reports every constant, CacheGrid's size and
    offsets, and reads a CacheGrid passed by value field for field."""
    names = sorted(layouts.CONSTANTS)
    grid = layouts.CACHE_GRID
    offsets = [grid.fields[f][1] for f in grid.names]
    body = "\n".join(f"    out[{i}] = (long){n};" for i, n in enumerate(names))
    k = len(names)
    src = f"""#include "core/layouts.h"

__kernel void report(__global long *out, CacheGrid g, __global float *fields)
{{
{body}
    out[{k}] = sizeof(CacheGrid);
""" + "\n".join(f"    out[{k + 1 + i}] = __builtin_offsetof(CacheGrid, {f});"
               for i, f in enumerate(grid.names)) + """
    vstore4(g.params, 0, fields);
    vstore4(convert_float4(g.grid_lo), 1, fields);
    vstore4(convert_float4(g.grid_dims), 2, fields);
    fields[12] = (float)g.stride;
    fields[13] = (float)g.buckets;
}
"""
    (tmp_path / "report.cl").write_text(src)
    prog = device.build(assemble_source("report.cl", tmp_path), what="layouts test")
    out = np.zeros(k + 1 + len(grid.names), np.int64)
    fields = np.zeros(14, np.float32)
    ob, fb = device.empty(out.nbytes), device.empty(fields.nbytes)
    g = np.zeros((), grid)
    g["params"], g["grid_lo"], g["grid_dims"] = (1.5, 2.5, 3.5, 4.5), (-1, 2, -3, 4), (5, 6, 7, 8)
    g["stride"], g["buckets"] = 9, 10
    kern = prog.report
    device.run(kern, 1, ob, g, fb, local=1)
    cl.enqueue_copy(device.queue, out, ob)
    cl.enqueue_copy(device.queue, fields, fb)
    want = [layouts.CONSTANTS[n] for n in names]
    assert out[:k].tolist() == want
    assert out[k] == grid.itemsize
    assert out[k + 1:].tolist() == offsets
    np.testing.assert_array_equal(fields, [1.5, 2.5, 3.5, 4.5, -1, 2, -3, 4, 5, 6, 7, 8, 9, 10])


@pytest.mark.parametrize("group", sorted(layouts.ARG_GROUPS))
def test_argument_groups_expand_in_their_order(group):
    """PARAMS, NAMES and FIELDS list the group's arguments in ARG_GROUPS' order, which is
    the order DeviceScene.args and the cache's kernel_args pass them."""
    text = layouts.header()
    names = [n for n, _ in layouts.ARG_GROUPS[group]]
    line = {m.group(1): m.group(2) for m in re.finditer(r"^#define (\w+) (.*)$", text, re.M)}
    assert line[f"{group}_NAMES"] == ", ".join(names)
    assert re.findall(r"(\w+)(?:,|$)", line[f"{group}_PARAMS"]) == names
    assert re.findall(r"(\w+);", line[f"{group}_FIELDS"]) == names


def test_host_argument_lists_follow_the_groups(device):
    """DeviceScene.args and PhotonCache.kernel_args give one value per group entry, in order
    (buffers for pointers, numpy scalars for the rest)."""
    from clcache import CacheSettings, Pipeline, load_scene
    p = Pipeline(load_scene(None), device)
    ds = p.dscene
    scene = ds.args("SCENE")
    assert scene[0] is ds.accel.tris and scene[-1] is ds.texels
    assert len(scene) == len(layouts.ARG_GROUPS["SCENE"])
    lights = ds.args("LIGHTS")
    assert lights[:2] == [ds.light_rec, ds.light_cdf] and int(lights[2]) == ds.lights.count
    c = p.build_cache(CacheSettings(photons=100))
    args = c.kernel_args()
    assert len(args) == len(layouts.ARG_GROUPS["CACHE"]) and args[-1].dtype == layouts.CACHE_GRID
    assert int(args[-1]["stride"]) == c.stride and int(args[-1]["buckets"]) == c.num_buckets
