"""The one execution path of the benches: a function mapped over items on a Dask (``distributed``) cluster.

``--scheduler tcp://HOST:PORT`` sends the work to an existing cluster (``dask scheduler`` and ``dask worker``
processes; the workers need this package installed, the same version). Without it, ``--workers N`` (N > 1)
starts a :class:`distributed.LocalCluster` of N worker *processes* with one thread each (the planners and
solvers are CPU-bound pure Python), no dashboard, and shuts it down at the end. ``--workers 1`` runs the same
chunks in this process (no cluster to start: what the small tests and quick runs use).

* Items are grouped in chunks (:func:`chunk_size`: about four chunks per worker, at most ``max_chunk``
  items each), one future per chunk, so a sweep of thousands of runs is a few hundred submissions.
* Results come back in item order whatever the cluster and the completion order (``on_done`` sees them as
  chunks complete, for the progress bar): the same seeds give the same results.
* ``retries`` on every submission: a chunk whose worker died or raised is run again elsewhere (the scheduler
  also reschedules the chunks of a lost worker, up to ``distributed.scheduler.allowed-failures``).
* :func:`map_chunks` returns an execution record for the JSON: the scheduler, the workers of the cluster,
  the workers (address, host, pid) that ran chunks, the number of tasks and chunks.
"""

from __future__ import annotations

import logging
import math
import os
import re
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

from companion.errors import CompanionError, ParameterError

if TYPE_CHECKING:
    import argparse

    from distributed import Client

T = TypeVar("T")
R = TypeVar("R")

#: ``tcp://host:port`` (also tls, ws, wss; IPv6 hosts in brackets).
_ADDRESS = re.compile(r"^(tcp|tls|ws|wss)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})$")
#: Dask settings of the local cluster's workers. Without the nanny's MALLOC_TRIM_THRESHOLD_ (which pins
#: glibc's mmap threshold: every large numpy temporary is then mapped and unmapped) and the statistical
#: profiler (a thread sampling the task's stack every 10 ms), a planning run costs the CPU time it costs in
#: a plain process. Workers of a remote cluster take the same from DASK_* variables (see the README).
LOCAL_CONFIG: dict[str, Any] = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                                "distributed.worker.profile.enabled": False}
#: How long to wait for a remote cluster to have at least one worker.
WORKER_WAIT_S = 60.0
IN_PROCESS = "in-process"


class ExecutionError(CompanionError):
    """The cluster lost the work (a chunk failed on every retry, or every worker died)."""


@dataclass(frozen=True)
class Execution:
    """Where to run: ``scheduler`` address (None = local), local ``workers``, retries, chunking."""

    scheduler: str | None = None
    workers: int = 1
    connect_timeout_s: float = 10.0
    retries: int = 2
    max_chunk: int = 64


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--connect-timeout`` (each bench has its own ``--workers`` default)."""
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                        help="run on this Dask cluster (dask scheduler + dask worker, this package installed "
                             "on the workers) instead of local worker processes")
    parser.add_argument("--connect-timeout", metavar="S", type=float, default=10.0,
                        help="seconds to reach --scheduler (default 10)")


def from_args(args: argparse.Namespace, workers: int) -> Execution:
    """Validate ``--scheduler`` / ``--connect-timeout`` / ``--workers`` (one clear line on bad input)."""
    check_scheduler(args.scheduler)
    t = args.connect_timeout
    if not (math.isfinite(t) and t > 0):
        raise ParameterError("--connect-timeout", f"must be > 0 s, got {t!r}")
    if workers < 1:
        raise ParameterError("--workers", f"must be >= 1, got {workers}")
    return Execution(scheduler=args.scheduler, workers=workers, connect_timeout_s=t)


def check_scheduler(address: str | None) -> None:
    if address is None:
        return
    m = _ADDRESS.match(address.strip())
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise ParameterError("--scheduler", f"expected tcp://HOST:PORT (a Dask scheduler), got {address!r}")


def chunk_size(n_items: int, n_workers: int, max_chunk: int) -> int:
    """About four chunks per worker (load balance at the end of a sweep), at most ``max_chunk`` items."""
    return max(1, min(max_chunk, math.ceil(n_items / (4 * max(1, n_workers)))))


def _where() -> dict[str, Any]:
    address = IN_PROCESS
    try:
        from distributed import get_worker

        address = get_worker().address
    except (ImportError, ValueError):  # not inside a Dask worker
        pass
    return {"address": address, "host": socket.gethostname(), "pid": os.getpid()}


def run_chunk(fn: Callable[[T], R], items: Sequence[T]) -> tuple[list[R], dict[str, Any]]:
    """Run ``fn`` on each item (on a worker); the results and where they ran."""
    t0 = time.perf_counter()
    out = [fn(x) for x in items]
    return out, {**_where(), "busy_s": time.perf_counter() - t0}


@contextmanager
def _client(ex: Execution) -> Iterator[tuple[Client, bool]]:
    import dask
    from distributed import Client, LocalCluster

    if ex.scheduler is None:
        with dask.config.set(LOCAL_CONFIG):
            cluster = LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=ex.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                scheduler_port=0, dashboard_address=None, silence_logs=logging.ERROR, memory_limit=0,
                # no dashboard; the scheduler's HTTP routes (health, metrics) on a free port, not 8787
                scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
        # memory_limit=0: no pausing / spilling on a shared machine; the runs hold little memory
        with cluster, Client(cluster, set_as_default=False) as client:  # type: ignore[no-untyped-call]
            yield client, True
        return
    address = ex.scheduler.strip()
    try:
        client = Client(address, timeout=ex.connect_timeout_s, set_as_default=False)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise ParameterError("--scheduler", f"cannot reach the Dask scheduler at {address} within "
                                            f"{ex.connect_timeout_s:g} s: {first}") from None
    try:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise ParameterError("--scheduler", f"no worker joined {address} within {WORKER_WAIT_S:g} s "
                                                "(start them with: dask worker " + address + ")") from None
        yield client, False
    finally:
        client.close()  # type: ignore[no-untyped-call]


def map_chunks(fn: Callable[[T], R], items: Sequence[T], ex: Execution,
               on_done: Callable[[int, R], None] | None = None,
               max_chunk: int | None = None) -> tuple[list[R], dict[str, Any]]:
    """``[fn(x) for x in items]`` on the cluster ``ex`` describes, in item order, and the execution record.

    ``on_done(i, result)`` is called in this process as chunks complete (any order)."""
    n = len(items)
    limit = ex.max_chunk if max_chunk is None else max_chunk
    results: list[Any] = [None] * n
    ran: dict[tuple[str, int], dict[str, Any]] = {}

    def collect(start: int, out: list[R], where: dict[str, Any]) -> None:
        key = (where["address"], where["pid"])
        w = ran.setdefault(key, {"address": where["address"], "host": where["host"], "pid": where["pid"],
                                 "chunks": 0, "items": 0, "busy_s": 0.0})
        w["chunks"] += 1
        w["items"] += len(out)
        w["busy_s"] += where["busy_s"]
        for j, r in enumerate(out):
            results[start + j] = r
            if on_done is not None:
                on_done(start + j, r)

    record: dict[str, Any] = {"client_host": socket.gethostname(), "client_pid": os.getpid(), "tasks": n,
                              "retries": ex.retries}
    if ex.scheduler is None and ex.workers <= 1:
        size = chunk_size(n, 1, limit)
        starts = list(range(0, n, size))
        for s in starts:
            collect(s, *run_chunk(fn, items[s : s + size]))
        record.update({"scheduler": IN_PROCESS, "local_cluster": False, "n_workers": 1, "startup_s": 0.0,
                       "cluster_workers": [IN_PROCESS]})
    else:
        from distributed import as_completed

        t0 = time.perf_counter()
        with _client(ex) as (client, local):
            record["startup_s"] = time.perf_counter() - t0
            info = client.scheduler_info()
            cluster_workers = sorted(info.get("workers", {}))
            size = chunk_size(n, len(cluster_workers), limit)
            starts = list(range(0, n, size))
            futures = {client.submit(run_chunk, fn, items[s : s + size], retries=ex.retries, pure=False): s
                       for s in starts}
            try:
                for fut in as_completed(futures, loop=client.loop):  # type: ignore[no-untyped-call]
                    try:
                        out, where = fut.result()
                    except CompanionError:
                        raise
                    except Exception as exc:
                        if type(exc).__name__ in ("KilledWorker", "FutureCancelledError", "CancelledError"):
                            raise ExecutionError(f"the cluster lost a chunk of {size} task(s) after "
                                                 f"{ex.retries} retries: {exc}") from None
                        raise
                    collect(futures[fut], out, where)
            finally:
                client.cancel(list(futures))  # type: ignore[no-untyped-call]
            record.update({"scheduler": info.get("address", ex.scheduler), "local_cluster": local,
                           "n_workers": len(cluster_workers), "cluster_workers": cluster_workers})
    record.update({"chunks": len(starts), "chunk_size": size,
                   "workers": [ran[k] for k in sorted(ran)]})
    return results, record
