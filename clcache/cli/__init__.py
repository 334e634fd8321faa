"""The ``clcache`` command: ``render``, ``devices``, and ``reference`` / ``compare`` / ``sweep``.

Depth convention: ``--max-depth`` counts scattering events as pbrt does (1 = direct light
only); Mitsuba's ``max_depth`` is one more.
"""
from __future__ import annotations

import argparse
import sys

from . import measure, render
from .args import EXIT_USAGE, Parser


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="clcache", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    render.register(sub)
    measure.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from ..core.device import DeviceError, KernelBuildError
    from ..scene import SceneError
    args = build_parser().parse_args(argv)
    try:
        if args.command == "devices":
            return render.cmd_devices(args)
        if args.command in measure.COMMANDS:
            return measure.run(args, argv)
        return render.cmd_render(args)
    except (DeviceError, SceneError, ValueError) as e:
        print(f"clcache: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KernelBuildError as e:
        print(f"clcache: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # before any sample was rendered (loading, compiling, photons)
        print("clcache: interrupted before rendering; nothing written", file=sys.stderr)
        return 130
