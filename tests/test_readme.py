"""README.md's examples run from a fresh clone: its Python API block executes, and every
scene path its commands name is in the repository."""
import re
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def test_python_api_block_runs(device):
    block = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    # the block's placeholders: a one-triangle mesh and two rays, one of which hits it
    names = {"vertices": np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]),
             "faces": np.array([[0, 1, 2]]),
             "origins": np.array([[0.2, 0.2, 1.0], [2.0, 2.0, 1.0]]),
             "directions": np.array([[0.0, 0, -1], [0, 0, -1]])}
    exec(compile(block.replace("resolution=(256, 256)", "resolution=(32, 32)"), "README",
                 "exec"), names)
    assert names["t"][0] == np.float32(1.0) and names["prim"].tolist() == [0, -1]
    assert names["image"].shape == (32, 32, 3) and names["image"].mean() > 0
    assert names["cached"].shape == (32, 32, 3) and np.isfinite(names["cached"]).all()


def test_scene_paths_in_examples_exist():
    paths = set(re.findall(r"\b(scenes/[\w./-]+\.(?:pbrt|xml|exr))", README))
    assert paths, "the README names no scene file"
    missing = [p for p in sorted(paths) if not (REPO / p).is_file()]
    assert not missing, f"README names scene files the repository lacks: {missing}"
