"""Ctrl-C and SIGTERM for the CLI. Until the work that keeps partial results begins (imports,
loading, the BVH, kernels, photons: nothing to save), a signal ends the process at once with
one line; raised there as KeyboardInterrupt it could land inside numpy's import or a driver's
C code (a traceback, even SIGABRT). From :meth:`Signals.raising` on, both stop the work as
KeyboardInterrupt (the render loops keep what they accumulated); the exit status says which
(128 + the signal); and while the outputs are written a signal waits until they are complete,
so no run ends with an image but no stats, or a message saying less was written than was."""
from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be so the same partial-write paths run."""


class Signals:
    """The handlers of one ``clcache`` command; ``received`` is the last signal number."""

    def __init__(self):
        self.received: int | None = None
        self._deferring = False
        self._raising = False
        self._saved = {}

    def _handle(self, signum, frame):
        first = self.received is None
        self.received = signum
        if self._deferring or not first:  # the first already stops the work; then it saves
            return
        if not self._raising:
            os.write(2, b"\nclcache: interrupted before rendering; nothing written\n")
            os._exit(128 + signum)
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    def raising(self) -> None:
        """From now on a signal raises KeyboardInterrupt (Terminated for SIGTERM), for work
        that keeps what it did or must shut down in order (a render, a sweep, a cluster)."""
        self._raising = True

    @contextmanager
    def installed(self):
        """Handle SIGINT and SIGTERM for the block (in the main thread only: elsewhere, as in
        a test calling ``main`` from a worker thread, signals are left alone)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        for s in (signal.SIGINT, signal.SIGTERM):
            self._saved[s] = signal.signal(s, self._handle)
        try:
            yield self
        finally:
            # once stopped by a signal the command is over and its status says so: a further
            # one (the second Ctrl-C) must not kill the process on its way out
            for s, h in self._saved.items():
                signal.signal(s, signal.SIG_IGN if self.received is not None else h)

    @contextmanager
    def deferred(self):
        """A signal during the block is recorded, not raised: the block (writing outputs)
        completes, and :attr:`exit_status` reports the signal afterwards."""
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False

    def note(self, exc: KeyboardInterrupt) -> None:
        """Record the signal behind an interrupt caught by a render loop."""
        if self.received is None:
            self.received = signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT

    @property
    def exit_status(self) -> int:
        return 0 if self.received is None else 128 + int(self.received)
