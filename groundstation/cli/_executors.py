"""Where simulated runs execute: this process, local worker processes, or a Dask cluster.

Shared by `sim --trials` (cli/_runs.py `run_trials`) and `groundstation sweep` (cli/_sweep.py).
A task is a picklable `(function, args)`; `execute` yields `(index, result)` in completion order,
with the exception in place of the result when a task raised, so the caller decides what a
failure means. Every executor runs the same function on the same arguments: a seeded run gives
the same result wherever it runs (the simulator is deterministic for a seed, whatever the
threads or processes).

- `jobs == 1`, no cluster: in this process, one task after the other.
- `jobs > 1`: a pool of `jobs` spawned processes (spawn, not fork: a forked child hangs in
  OpenCV's thread pool once the parent used it).
- `cluster="tcp://HOST:PORT"`: a Dask distributed scheduler (`dask scheduler`, workers from
  `dask worker`, `dask-jobqueue` on SLURM, or a `LocalCluster`). The workers import this
  package, so they need it installed, and they read the world and mission files at the paths
  given, so those must be absolute and on a filesystem the workers share (as on a cluster).
Closing the generator (Ctrl-C in the caller, a `break`) cancels what has not run yet.
"""
from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterator, Sequence

from groundstation.cli import UsageError

Task = tuple[Callable[..., Any], tuple]
CONNECT_TIMEOUT_S = 10.0     # ours: a scheduler that does not answer within this is an error


def check_cluster_address(address: str) -> None:
    """UsageError unless `address` looks like a scheduler address (PROTOCOL://HOST:PORT)."""
    proto, _, rest = str(address).partition("://")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls", "ws", "wss", "ucx") or not host or not port.isdigit() \
            or not 0 < int(port) < 65536:
        raise UsageError(f"--cluster: expected a scheduler address such as tcp://127.0.0.1:8786, got {address!r}")


def connect_cluster(address: str, timeout_s: float | None = None):
    """A `distributed.Client` for the scheduler at `address`; UsageError (one line) when it
    cannot be reached."""
    check_cluster_address(address)
    try:
        from distributed import Client
    except ImportError:                                 # pragma: no cover - a dependency
        raise UsageError("--cluster: the Dask 'distributed' package is not installed (make install)") from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S if timeout_s is None else timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        text = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise UsageError(f"--cluster: cannot reach a Dask scheduler at {address} ({text})") from None


def cluster_workers(client) -> int:
    """How many worker threads the cluster offers now (what a progress line reports)."""
    try:
        return int(sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
    except Exception:
        return 0


def execute(tasks: Sequence[Task], jobs: int = 1, cluster: str | None = None, client=None) -> Iterator[tuple[int, Any]]:
    """Run every task; yield (index, result or exception) as each completes (see module docstring).
    `client`: an open `distributed.Client` to use instead of connecting to `cluster`."""
    if client is not None or cluster:
        yield from _dask(tasks, client if client is not None else connect_cluster(cluster), own=client is None)
    elif jobs > 1 and len(tasks) > 1:
        yield from _pool(tasks, jobs)
    else:
        for i, (fn, args) in enumerate(tasks):
            try:
                result = fn(*args)
            except Exception as exc:            # the caller decides; Ctrl-C goes through
                result = exc
            yield i, result


def _pool(tasks: Sequence[Task], jobs: int) -> Iterator[tuple[int, Any]]:
    ex = ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=mp.get_context("spawn"))
    try:
        pending = {ex.submit(fn, *args): i for i, (fn, args) in enumerate(tasks)}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                exc = fut.exception()
                yield i, exc if exc is not None else fut.result()
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def _dask(tasks: Sequence[Task], client, own: bool) -> Iterator[tuple[int, Any]]:
    from distributed import as_completed

    futures = []
    try:
        futures = [client.submit(fn, *args, pure=False) for fn, args in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        with client.as_current():              # as_completed finds the client it belongs to
            done = as_completed(futures)
        for fut in done:
            i = index[fut.key]
            if fut.status == "error":
                yield i, fut.exception()
            else:
                yield i, fut.result()
            fut.release()
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
        if own:
            client.close()
