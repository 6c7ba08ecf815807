"""Dask clusters for the commands that run many independent jobs (``epitool sweep``,
``epitool analyze IN1 IN2 ...``): a local cluster of worker processes, or a client of an
existing scheduler (``--scheduler tcp://host:port``; on SLURM/PBS start one with
``dask-jobqueue``, docs/sweep.md). ``dask.distributed`` is the optional extra
``epitool[dask]``: :func:`import_distributed` returns ``None`` without it and the callers run
serially and say so.
"""

from __future__ import annotations

import logging
import os
import re
import signal

from .errors import InputError

#: how long to wait for a scheduler given with --scheduler (Dask's time syntax)
CONNECT_TIMEOUT = "10s"

_ADDRESS = re.compile(r"^(?:(tcp|tls|ws|wss|ucx|inproc)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def check_address(address: str) -> str:
    """``tcp://host:port`` from ``host:port`` or ``tcp://host:port``; a one-line error else."""
    m = _ADDRESS.match(address.strip()) if isinstance(address, str) else None
    if m is None or not (0 < int(m.group(3)) < 65536):
        raise InputError(f"--scheduler {address!r}: expected a Dask scheduler address tcp://host:port")
    return address.strip() if m.group(1) else f"tcp://{address.strip()}"


def import_distributed():
    """``distributed`` or None when Dask's distributed scheduler is not installed."""
    try:
        import distributed
    except ImportError:
        return None
    return distributed


def connect(distributed, scheduler: str | None, workers: int | None):
    """``(client, cluster or None, description)``: a client of ``scheduler``, or of a new
    ``LocalCluster`` of ``workers`` processes with one thread each (default: the cores).

    Worker processes are spawned with SIGINT ignored, so that Ctrl-C in a terminal (which
    reaches the whole process group) is handled by this process alone, which shuts them
    down; ``NUMBA_NUM_THREADS=1`` keeps numba's parallel kernels to one thread per worker.
    The scheduler's web server takes a free loopback port (not 8787, which another cluster on
    the machine may hold).
    """
    if scheduler is not None:
        scheduler = check_address(scheduler)
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered "
                             f"({' '.join(str(exc).split())[:120]})") from None
        n = sum(client.nthreads().values())
        return client, None, f"Dask scheduler {scheduler} ({n} worker threads)"
    n = int(workers) if workers is not None else (os.cpu_count() or 1)
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to hand on
        old = None
    try:
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                           silence_logs=logging.ERROR,
                                           env={"NUMBA_NUM_THREADS": "1"})
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    client = distributed.Client(cluster)
    return client, cluster, f"Dask LocalCluster ({n} worker processes x 1 thread)"


def close(client, cluster) -> None:
    if client is not None:
        client.close()
    if cluster is not None:
        cluster.close()
