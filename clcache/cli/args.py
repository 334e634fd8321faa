"""Argument types shared by the subcommands: each rejects a bad value in one line."""
from __future__ import annotations

import argparse
import math
import re

EXIT_USAGE = 2


def parse_resolution(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise argparse.ArgumentTypeError(
            f"invalid resolution {text!r}: expected WxH with W, H >= 1 (e.g. 256x256)")
    return int(m.group(1)), int(m.group(2))


def _number(name: str, cast, ok, what: str):
    """An argparse type: ``cast(text)`` that must satisfy ``ok``, else one line saying so."""
    def parse(text: str):
        try:
            v = cast(text)
        except ValueError:
            v = None
        if v is None or not ok(v):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return v
    parse.__name__ = name
    return parse


positive_int = _number("positive_int", int, lambda v: v >= 1, "an integer >= 1")
nonneg_int = _number("nonneg_int", int, lambda v: v >= 0, "an integer >= 0")
positive_float = _number("positive_float", float, lambda v: math.isfinite(v) and v > 0,
                         "a finite number > 0")
nonneg_float = _number("nonneg_float", float, lambda v: math.isfinite(v) and v >= 0,
                       "a finite number >= 0")
#: Longest time budget a command takes (a run asked to last longer would never end in practice)
MAX_SECONDS = 1e6
seconds = _number("seconds", float, lambda v: 0 <= v <= MAX_SECONDS,
                  f"seconds in [0, {MAX_SECONDS:g}]")
positive_seconds = _number("positive_seconds", float, lambda v: 0 < v <= MAX_SECONDS,
                           f"seconds in (0, {MAX_SECONDS:g}]")


def parse_roulette(text: str):
    """START:MAX_SURVIVAL[:THRESHOLD] as a Roulette (render/settings.py), checked there."""
    from ..core.errors import UserError
    from ..render.settings import Roulette
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        r = Roulette(int(parts[0]), *(float(x) for x in parts[1:]))
        r.defines()
    except (ValueError, UserError) as e:
        why = f": {e}" if isinstance(e, UserError) else ""
        raise argparse.ArgumentTypeError(
            f"invalid roulette {text!r}: expected START:MAX_SURVIVAL[:THRESHOLD], e.g. "
            f"5:0.95 (Mitsuba's rule){why}") from None
    return r


class Parser(argparse.ArgumentParser):
    """argparse that reports a bad argument in one line (plus where to find help)."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def add_cluster_arguments(p, task_spp: bool = True) -> None:
    """``--scheduler`` (render, reference, sweep) and ``--task-spp`` (render)."""
    g = p.add_argument_group("on a Dask cluster (README: On a cluster)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the Dask scheduler at ADDRESS (tcp://host:8786), or local:N "
                        "to start N worker processes here")
    if task_spp:
        g.add_argument("--task-spp", type=positive_int, default=None,
                       help="samples per pixel a task renders (default: the spp in 16 tasks)")
