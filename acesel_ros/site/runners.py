"""Where the cells' tasks run: on Ray (a local cluster sized to this machine, or an existing
one), or one after another in this process. Either way a task that fails is tried once more,
and a cell that fails twice is reported with its one-line error while the others go on.

Ray is an optional extra (`pip install acesel_ros[site]`) and is imported here, inside the
functions, only: every module imports without it.
"""
from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass, replace
from typing import Callable, Iterator, Optional, Sequence

from ..core.errors import InputError
from .cell_task import CellResult, CellTask, run_cell

ATTEMPTS = 2  # each cell: the first try and one retry
RAY_MISSING = ("Ray is not installed: install the site extra (pip install 'acesel_ros[site]') "
               "or map the cells one after another in this process with {no_ray}")

Done = Callable[[CellResult], None]
Failed = Callable[[str, str], None]  # cell name, one-line error


def check_workers(workers, name: str = "workers") -> None:
    """InputError (one line, naming `name`) unless `workers` is None or a count >= 0."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 0):
        raise InputError(f"{name}: expected a count of at least 0, got {workers!r}")


def require_ray(no_ray: str = "workers 0"):
    """The ray module; InputError (RAY_MISSING, with `no_ray`: how the caller names mapping
    without Ray) where it is not installed."""
    try:
        import ray
    except ImportError:
        raise InputError(RAY_MISSING.format(no_ray=no_ray)) from None
    return ray


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run_in_process(tasks: Sequence[CellTask], done: Done, failed: Failed) -> None:
    """Each task in turn, in this process, tried up to ATTEMPTS times."""
    for task in tasks:
        error = ""
        for _ in range(ATTEMPTS):
            try:
                result = run_cell(task)
            except Exception as e:  # noqa: BLE001 - a cell's failure is recorded, the run goes on
                error = one_line(e)
                continue
            done(result)
            break
        else:
            failed(task.name, error)


@dataclass(frozen=True)
class Cluster:
    """The Ray cluster the tasks run on: its CPUs and GPUs."""
    cpus: int
    gpus: int


@contextlib.contextmanager
def ray_cluster(address: Optional[str] = None) -> Iterator[Cluster]:
    """Ray as this process already uses it, or connected to `address` (else RAY_ADDRESS), or a
    local cluster of this machine's cores; one this function started or joined is shut down
    on leaving."""
    ray = require_ray()
    started = False
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS") or None
        quiet = dict(logging_level=logging.WARNING, log_to_driver=False)
        try:
            if address:
                ray.init(address=address, **quiet)
            else:
                # "local": a new cluster, never the last one `ray start` recorded on this machine
                ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False,
                         **quiet)
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = f"the Ray cluster at {address}" if address else "a local Ray cluster"
            raise InputError(f"cannot start or reach {where}: {one_line(e)}") from None
        started = True
    try:
        res = ray.cluster_resources()
        yield Cluster(cpus=max(1, int(res.get("CPU", 1))), gpus=int(res.get("GPU", 0)))
    finally:
        if started:
            ray.shutdown()


def concurrent_tasks(workers: Optional[int], cpus: int, cells: int) -> int:
    """Tasks run at once: `workers` (None: the cluster's CPUs), at most one per cell, at least 1."""
    return max(1, min(cpus if workers is None else workers, cells))


def _ray_error(exc) -> str:
    """One line for a task's failure: the cell's own exception, or the worker's death."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return one_line(cause)
    name = type(exc).__name__
    if "WorkerCrashed" in name or "NodeDied" in name or "Actor" in name:
        return f"{name}: the process mapping the cell died (twice)"
    return one_line(exc)


def run_on_ray(tasks: Sequence[CellTask], concurrent: int, gpus_per_task: int,
               done: Done, failed: Failed) -> None:
    """The tasks on the Ray cluster this process is connected to, at most `concurrent` at once;
    Ray retries a task that raised or whose worker died once (ATTEMPTS)."""
    import ray

    remote = ray.remote(run_cell).options(num_cpus=1, num_gpus=gpus_per_task,
                                          max_retries=ATTEMPTS - 1, retry_exceptions=True)
    queue, running = list(tasks), {}
    while queue or running:
        while queue and len(running) < max(1, concurrent):
            task = queue.pop(0)
            running[remote.remote(task)] = task
        ready, _ = ray.wait(list(running), num_returns=1)
        for ref in ready:
            task = running.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayError as e:
                failed(task.name, _ray_error(e))
                continue
            done(result)


def with_threads(tasks: Sequence[CellTask], threads: int) -> list[CellTask]:
    return [replace(t, threads=threads) for t in tasks]
