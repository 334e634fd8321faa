"""``--scheduler ADDRESS``: a Dask scheduler (``tcp://host:8786``) or ``local:N``, a
LocalCluster of N worker processes on this machine, each with an equal share of its cores."""
from __future__ import annotations

import logging
import os
import re
from contextlib import contextmanager

from ..core.errors import UserError

LOCAL = re.compile(r"local:(\d+)")
REMOTE = re.compile(r"(tcp|tls|ws|wss|inproc|ucx)://[^\s]+")


def check_address(text: str) -> str:
    """The address as given, or ValueError saying what is accepted (or that Dask is
    missing)."""
    import importlib.util
    if importlib.util.find_spec("distributed") is None:
        raise UserError("--scheduler needs Dask's distributed package: "
                         "pip install \"clcache[cluster]\" (or distributed)")
    m = LOCAL.fullmatch(text)
    if m and 1 <= int(m.group(1)) <= 256:
        return text
    if not m and REMOTE.fullmatch(text):
        return text
    raise UserError(f"--scheduler {text!r}: expected a Dask scheduler address "
                     f"(tcp://host:8786) or local:N with N from 1 to 256")


def local_worker_env(workers: int) -> dict[str, str]:
    """A local worker's environment: PoCL and OpenBLAS on its share of the cores, so N
    workers do not each start a thread per core."""
    share = str(max(1, (os.cpu_count() or 1) // workers))
    return {"POCL_MAX_PTHREAD_COUNT": share, "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": share}


@contextmanager
def connect(address: str, timeout: float = 30.0):
    """A ``distributed.Client`` for ``address`` (see the module docstring), closed (with its
    local cluster, if one was started) on leaving."""
    from distributed import Client, LocalCluster
    check_address(address)
    m = LOCAL.fullmatch(address)
    cluster = None
    try:
        if m:
            n = int(m.group(1))
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR,
                                   env=local_worker_env(n))
            client = Client(cluster, timeout=timeout)
        else:
            try:
                client = Client(address, timeout=timeout)
            except OSError as e:
                raise UserError(f"--scheduler {address}: no Dask scheduler answered within "
                                 f"{timeout:g} s ({e})") from None
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
