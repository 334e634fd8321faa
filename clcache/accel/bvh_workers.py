"""Worker processes for the BVH builder's subtree tasks; ``clcache.accel.bvh`` is the caller.

``started(n_proc, n_tri, heap_bytes)`` gives a ``Workers``: a ``ProcessPoolExecutor`` of
``n_proc`` *spawned* interpreters (never a fork: the caller may hold OpenCL threads; and
not running the caller's ``__main__``, see ``_without_main``), the triangle rows in a
``SharedMemory`` block they map (so a task names its triangles instead of carrying their
rows), results back through SharedMemory too (``to_parent``, ``Workers.arrays``), and the
stop: workers exit after their last task, or are killed (a failure, Ctrl-C). ``_init``
sets a worker process up; ``shared_rows`` is its view of the rows. The measurements behind
these choices: docs/PERF.md, "BVH build".
"""

from __future__ import annotations

import atexit
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from multiprocessing import shared_memory, spawn

import numpy as np

_MADV_POPULATE_READ, _MADV_POPULATE_WRITE = 22, 23  # Linux >= 5.14 (older ones: EINVAL)


class Workers:
    """``n_proc`` worker processes, started on a thread of their own (so that the caller
    goes on with its set-up meanwhile), and (``rows``) the float32 (9, n_tri) triangle rows
    they share, or None where no shared memory can be made (tasks then carry their rows).
    ``heap_bytes``: heap each worker faults in while it waits for its first task."""

    def __init__(self, n_proc, n_tri, heap_bytes, setup=None):
        self.n_proc = n_proc
        self._shm = _create_shared(36 * n_tri)
        self.rows = None
        if self._shm is not None:
            self.rows = np.ndarray((9, n_tri), np.float32, buffer=self._shm.buf)
        self._pool = None
        self.processes = []  # multiprocessing.Process of each worker, once started
        self.ready = []  # futures of each worker's pid, done once it has started
        self._start_error = None
        self._stopper = None
        self._mapped = []  # the SharedMemory of results mapped here (see ``arrays``)
        self._futures = []  # of the tasks submitted
        self._lock = threading.Lock()
        self._starter = threading.Thread(target=self._start, args=(n_tri, heap_bytes, setup),
                                         name="bvh-workers-start", daemon=True)
        self._starter.start()

    def _start(self, n_tri, heap_bytes, setup):
        try:
            self._pool = ProcessPoolExecutor(
                self.n_proc, mp_context=multiprocessing.get_context("spawn"), initializer=_init,
                initargs=(heap_bytes, None if self._shm is None else self._shm.name, n_tri,
                          setup))
            with _one_blas_thread(), _without_main():
                # A pool spawns a process per submit that finds none idle: all start now.
                self.ready = [self._pool.submit(os.getpid) for _ in range(self.n_proc)]
        except BaseException as e:  # noqa: BLE001 - the caller's to handle (wait_started)
            self._start_error = e
        finally:
            if self._pool is not None:  # (3.11 has no public way to kill a pool's workers)
                self.processes = list(self._pool._processes.values())

    def wait_started(self):
        """True once the workers are started; False if no interpreter could be started
        (the caller then builds alone)."""
        self._starter.join()
        if isinstance(self._start_error, OSError):
            return False
        if self._start_error is not None:
            raise self._start_error
        return True

    def submit(self, fn, *args):
        """Future of ``fn(*args)`` in a worker (``fn`` and the arguments are pickled)."""
        if not self.wait_started():
            raise RuntimeError("no BVH worker process could be started") from self._start_error
        try:
            future = self._pool.submit(fn, *args)
        except BrokenProcessPool as e:  # one died already
            raise RuntimeError(f"a BVH worker process died: {e}") from e
        self._futures.append(future)
        future.add_done_callback(self._map_result)
        return future

    def _map_result(self, future):
        """(On the pool's thread, as a result arrives) its arrays mapped and their pages
        read in, while the caller is still busy with its own share."""
        if not future.cancelled() and future.exception() is None:
            result = future.result()
            for handle in result if isinstance(result, tuple) else (result,):
                if isinstance(handle, _Arrays):
                    try:
                        self.arrays(handle)
                    except Exception:  # noqa: BLE001 - only a head start: ``arrays`` says why
                        pass

    @staticmethod
    def result(future):
        """A submitted task's result; RuntimeError if its worker failed or died."""
        try:
            return future.result()
        except BrokenProcessPool as e:
            raise RuntimeError(f"a BVH worker process died: {e}") from e
        except Exception as e:  # raised in the worker (its traceback is the cause), or unpicklable
            raise RuntimeError(f"a BVH worker task failed: {e!r}{e.__cause__ or ''}") from e

    def arrays(self, handle):
        """The arrays of a worker's ``to_parent(*arrays)``: views of its SharedMemory block
        (unlinked at once: nothing is left if this process dies), valid until ``close``."""
        if not isinstance(handle, _Arrays):
            return handle  # they came by pickle
        with self._lock:  # (``_map_result`` may be mapping it)
            if handle.arrays is None:
                shm = shared_memory.SharedMemory(handle.name)
                shm.unlink()
                handle.name = None
                self._mapped.append(shm)
                _populate(shm.buf, _MADV_POPULATE_READ)
                handle.arrays = [np.ndarray(shape, dtype, buffer=shm.buf, offset=offset)
                                 for dtype, shape, offset in handle.specs]
            return handle.arrays

    def done_submitting(self):
        """No more tasks: each worker exits after its last one while the caller reads the
        results and stitches."""
        if self._stopper is None:
            self._stopper = threading.Thread(target=self._pool.shutdown, name="bvh-workers-stop")
            self._stopper.start()

    def close(self, kill=False):
        """Stop the workers (at once if ``kill``, else after their tasks), reap them, free
        the shared memory."""
        self._starter.join()
        if self._pool is not None:
            if kill:
                if hasattr(self._pool, "kill_workers"):  # Python >= 3.14
                    self._pool.kill_workers()
                else:
                    for p in self.processes:
                        p.kill()
            if self._stopper is None:
                self._pool.shutdown(wait=True, cancel_futures=kill)
            else:  # (a second shutdown at once would close the pool's pipes twice)
                self._stopper.join()
        # (The pool's thread has ended: no result is being mapped now.)
        for future in self._futures:  # results left unread (an exception is on its way)
            if future.done() and not future.cancelled() and future.exception() is None:
                result = future.result()
                for handle in result if isinstance(result, tuple) else (result,):
                    if isinstance(handle, _Arrays):
                        handle.arrays = None
                        if handle.name is not None:
                            _unlink(handle.name)
        self.rows = None
        if self._shm is not None:
            self._shm.unlink()
        # Unmapping frees the pages (tens of MB): on a thread of its own, the caller goes on.
        blocks = [shm for shm in [self._shm] + self._mapped if shm is not None]
        threading.Thread(target=_close_all, args=(blocks,), name="bvh-workers-free").start()


@contextmanager
def started(n_proc, n_tri, heap_bytes, setup=None):
    """``Workers(n_proc, n_tri, heap_bytes, setup)`` being started (``setup()``: the caller's
    own set-up of each worker, a module-level function), or None if ``n_proc`` is 0; on
    leaving, the workers are stopped and reaped, killed if an exception (a worker's failure,
    KeyboardInterrupt) is on its way."""
    pool = Workers(n_proc, n_tri, heap_bytes, setup) if n_proc > 0 else None
    try:
        yield pool
    except BaseException:
        if pool is not None:
            pool.close(kill=True)
        raise
    if pool is not None:
        pool.close()


def _create_shared(size):
    """A new ``SharedMemory`` of ``size`` bytes, or None where there is none (no /dev/shm)."""
    try:
        return shared_memory.SharedMemory(create=True, size=max(size, 1))
    except OSError:
        return None


def _close_all(blocks):
    """Close the SharedMemory ``blocks``, their names already unlinked."""
    for shm in blocks:
        try:
            shm.close()
        except BufferError:  # an exception's frames still view it: closed on collection
            pass


def _populate(buf, advice):
    """madvise(``advice``) over the whole pages of the buffer ``buf`` (a MADV_POPULATE_*
    maps them in one call, faster than a fault per page); False where it failed or is
    not Linux's."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return False
    view = np.frombuffer(buf, np.uint8)
    start = -view.ctypes.data % 4096
    length = (view.nbytes - start) & ~4095
    libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    return length <= 0 or libc.madvise(view.ctypes.data + start, length, advice) == 0


def _unlink(name):
    """Remove the SharedMemory block ``name`` (a worker's result that was never read)."""
    try:
        shm = shared_memory.SharedMemory(name)
    except FileNotFoundError:
        return
    shm.unlink()
    shm.close()


_spawning = threading.Lock()


@contextmanager
def _without_main():
    """Processes this thread spawns meanwhile skip running the caller's ``__main__`` (spawn's
    default, so that functions defined there unpickle): a worker needs nothing of it, and a
    script that is not ``if __name__ == "__main__"``-guarded would run again in each worker
    (and fail when starting them), one read from stdin (``python - <file``) not at all."""
    me, original = threading.get_ident(), spawn.get_preparation_data

    def preparation_data(name):
        data = original(name)
        if threading.get_ident() == me:  # any other thread's processes are left as they were
            data.pop("init_main_from_path", None)
            data.pop("init_main_from_name", None)
        return data

    with _spawning:
        spawn.get_preparation_data = preparation_data
        try:
            yield
        finally:
            spawn.get_preparation_data = original


@contextmanager
def _one_blas_thread():
    """OpenBLAS on one thread in the processes started here: numpy's OpenBLAS starts a
    spinning thread per further core at import, which a worker (it calls no BLAS) takes from
    the caller's set-up. A spawned worker imports numpy before any code of ours runs in it,
    so the setting travels in the environment it inherits."""
    old = os.environ.get("OPENBLAS_NUM_THREADS")
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        if old is None:
            del os.environ["OPENBLAS_NUM_THREADS"]
        else:
            os.environ["OPENBLAS_NUM_THREADS"] = old


# ----------------------------------------------------------------- in the worker process

_shared = None  # (SharedMemory name, triangles), then (SharedMemory, rows) once mapped


def _init(heap_bytes, shm_name, n_tri, setup):
    """A worker's set-up: Ctrl-C is the parent's to handle (it kills its workers); its exit
    skips the interpreter's teardown (``_exit_now``); the caller's ``setup`` (unpickling it
    loads the caller's module now, not when the first task arrives); and its heap prepared
    (``_prefault``)."""
    global _shared
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    atexit.register(_exit_now)
    _shared = None if shm_name is None else (shm_name, n_tri)
    if setup is not None:
        setup()
    _prefault(heap_bytes)


def _exit_now():
    """The end of a worker that is done (its last result sent): without the interpreter's
    teardown of its modules and objects, which the parent would wait for and the system
    does anyway. (A worker's exit status tells the pool nothing: failures travel as results.)"""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _prefault(heap_bytes):
    """Fault in ``heap_bytes`` of heap and keep it (malloc then neither trims nor mmaps
    below 32 MiB), so that the task's arrays find their pages mapped: a fresh page costs a
    fault. One madvise(MADV_POPULATE_WRITE) per chunk maps them faster than a write to each
    page. Before the first task, not beside it: a thread of low priority for it starves
    on a busy machine, and the task then takes the faults. glibc only (elsewhere, nothing)."""
    try:
        libc = ctypes.CDLL(None)
        if not (libc.mallopt(-1, 1 << 30) and libc.mallopt(-3, 32 << 20)):  # M_TRIM_THRESHOLD,
            return  # M_MMAP_THRESHOLD
    except (OSError, AttributeError, TypeError):  # not glibc: no such tuning
        return
    chunks = [np.empty(16 << 20, np.uint8) for _ in range(heap_bytes >> 24)]
    for c in chunks:
        if not _populate(c, _MADV_POPULATE_WRITE):
            c[::4096] = 0  # a kernel before 5.14
    del chunks


class _Arrays:
    """Arrays a worker left in a SharedMemory block: its ``name`` and (dtype, shape, offset)
    of each array."""

    def __init__(self, name, specs):
        self.name, self.specs = name, specs
        self.arrays = None  # in the parent, once mapped

    def __getstate__(self):
        return self.name, self.specs

    def __setstate__(self, state):
        self.name, self.specs = state
        self.arrays = None


def to_parent(*arrays):
    """A task's result ``arrays`` as the parent's ``Workers.arrays`` maps them: copied into a
    new SharedMemory block (several times faster than pickled through the pool's pipe), or,
    where none can be made, as they are (pickled)."""
    offsets = np.cumsum([0] + [a.nbytes for a in arrays])
    try:
        shm = shared_memory.SharedMemory(create=True, size=max(int(offsets[-1]), 1))
    except OSError:
        return arrays
    for a, offset in zip(arrays, offsets):
        np.ndarray(a.shape, a.dtype, buffer=shm.buf, offset=offset)[...] = a
    shm.close()
    return _Arrays(shm.name, [(a.dtype, a.shape, int(o)) for a, o in zip(arrays, offsets)])


def shared_rows():
    """The parent's triangle rows (9, n_tri), mapped at the first call (a task's: they are
    filled by then) with their pages (one fault per 4 KiB page otherwise)."""
    global _shared
    if _shared is None:
        raise RuntimeError("this worker has no shared triangle rows")
    if not isinstance(_shared[0], str):
        return _shared[1]
    name, n_tri = _shared
    shm = shared_memory.SharedMemory(name)
    _populate(shm.buf, _MADV_POPULATE_READ)
    rows = np.ndarray((9, n_tri), np.float32, buffer=shm.buf)
    _shared = (shm, rows)
    return rows
