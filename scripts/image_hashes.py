"""Fingerprints of rendered images, to prove that a change which must not alter images
does not: renders the default scene and every shared scene with and without the cache
through the ``clcache render`` command, and prints one SHA-256 of the pixels per render.

    python scripts/image_hashes.py > before.txt   # on the old tree
    python scripts/image_hashes.py > after.txt    # on the new one; diff the two

The hash covers the EXR's float pixels only (its metadata holds timings)."""
from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENES = ["cornell", "cornell-box/scene.pbrt", "cornell-box/scene.xml", "veach-ajar/scene.pbrt",
          "veach-ajar/scene.xml", "veach-bidir/scene.xml", "bedroom/scene.pbrt",
          "spaceship/scene.pbrt", "coffee/scene.pbrt"]
VARIANTS = {"no-cache": ["--no-cache"],
            "cache": [],
            "cache-c1-neighbours-indirect": ["--cutoff", "1", "--cache-gather", "neighbours",
                                             "--cache-mode", "indirect", "--photons", "5000"]}
COMMON = ["--resolution", "96x64", "--spp", "4", "--max-depth", "5", "--seed", "7", "--quiet",
          "--skip-missing", "--substitute-unsupported"]


def pixel_hash(path: Path) -> str:
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(path))
    pixels = np.ascontiguousarray(inp.read_image(format="float"))
    inp.close()
    return hashlib.sha256(pixels.tobytes()).hexdigest()[:16]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=Path, default=ROOT / "scenes",
                   help="folder of the shared scenes (default: the repository's scenes/)")
    args = p.parse_args()
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for scene in SCENES:
            spec = scene if "/" not in scene else str(args.scenes / scene)
            for name, flags in VARIANTS.items():
                out = Path(tmp) / "r.exr"
                run = subprocess.run([sys.executable, "-m", "clcache.cli", "render", spec,
                                      *COMMON, *flags, "-o", str(out)],
                                     capture_output=True, text=True)
                if run.returncode:
                    failed += 1
                    print(f"{scene:24s} {name:30s} exit {run.returncode}: "
                          f"{run.stderr.strip().splitlines()[-1]}", flush=True)
                    continue
                print(f"{scene:24s} {name:30s} {pixel_hash(out)}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
