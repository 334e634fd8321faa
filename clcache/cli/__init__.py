"""The ``clcache`` command: ``render``, ``devices``, and ``reference`` / ``compare`` / ``sweep``.

Depth convention: ``--max-depth`` counts scattering events as pbrt does (1 = direct light
only); Mitsuba's ``max_depth`` is one more.

What bad input gets: a :class:`~clcache.core.errors.UserError` (a flag, a file, a device, a
size) prints one ``clcache: error:`` line and exits 2, before the work it would spoil; anything
else is a bug and says so in one line (``--debug`` shows the traceback). Ctrl-C and SIGTERM
keep what was rendered and exit 130 and 143. This module imports only the standard library, so
a Ctrl-C while the rest loads is handled too.
"""
from __future__ import annotations

import argparse
import sys
import warnings

from .args import EXIT_USAGE
from .console import one_line
from .signals import Signals

EXIT_FAILED = 1  # the environment failed: a driver's build, a full disk, host memory
EXIT_BUG = 70  # EX_SOFTWARE: an exception no check anticipated


def build_parser():
    from . import measure, render
    from .args import Parser
    p = Parser(prog="clcache", description=__doc__.split("\n")[0])
    p.add_argument("--debug", action="store_true",
                   help="on an error, print the Python traceback too")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    render.register(sub)
    measure.register(sub)
    for command in sub.choices.values():
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                             help="on an error, print the Python traceback too")
    return p


def _show_warning(message, category, filename, lineno, file=None, line=None):
    from .console import warning
    warning(message)


def main(argv: list[str] | None = None) -> int:
    signals = Signals()
    debug = "--debug" in (sys.argv[1:] if argv is None else argv)
    with signals.installed(), warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = _show_warning
        try:
            return _run(argv, signals)
        except KeyboardInterrupt as e:  # before any sample was rendered
            signals.note(e)
            print("\nclcache: interrupted before rendering; nothing written", file=sys.stderr)
            return signals.exit_status
        except BaseException as e:
            if isinstance(e, SystemExit):
                raise
            if debug:
                import traceback
                traceback.print_exc()
            code, text = _classify(e)
            print(f"clcache: {text}", file=sys.stderr)
            return code


def _run(argv, signals) -> int:
    from . import measure, render
    args = build_parser().parse_args(argv)
    args.signals = signals
    if args.command == "devices":
        return render.cmd_devices(args)
    if args.command in measure.COMMANDS:
        return measure.run(args, argv)
    return render.cmd_render(args)


def _classify(e: BaseException) -> tuple[int, str]:
    """(exit status, the one line) for an exception that ended a command."""
    from ..core.device import KernelBuildError
    from ..core.errors import UserError
    if isinstance(e, UserError):
        return EXIT_USAGE, f"error: {one_line(e)}"
    if isinstance(e, KernelBuildError):
        first = str(e).splitlines()[0] if str(e) else ""
        return EXIT_FAILED, f"error: {one_line(first)} (--debug prints the build log)"
    if isinstance(e, MemoryError):
        return EXIT_FAILED, ("error: the host ran out of memory (a smaller --resolution, "
                             "--max-paths or --photons needs less)")
    if isinstance(e, OSError):
        return EXIT_FAILED, f"error: {one_line(e)}"
    import pyopencl as cl
    if isinstance(e, cl.Error):
        return EXIT_FAILED, f"error: the OpenCL device failed: {one_line(e)}"
    return EXIT_BUG, (f"internal error ({type(e).__name__}: {one_line(e)[:300]}): a bug in "
                      f"clcache, please report it; --debug prints the traceback")
