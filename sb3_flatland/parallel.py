"""Run one function over many independent tasks, on local processes or on a Ray cluster.

Evaluation episodes and trajectory collection are embarrassingly parallel: every task is one episode,
and results are consumed as they finish (appended to a CSV, written as a shard). :func:`run_tasks` runs
a picklable top-level function over a list of tasks on a backend of :data:`BACKENDS` and yields the
results in completion order:

- ``local`` (the default): ``workers`` spawned processes of this machine (one task at a time in this
  process with ``workers=1``);
- ``ray``: Ray tasks of one CPU each, on the cluster at ``address`` or on a local Ray instance started
  with ``workers`` CPUs (``pip install -e '.[ray]'``). Every node must have this package installed.

Both run the same function on the same tasks, so their results are identical; only their order differs.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import warnings
from typing import Any, Callable, Iterator, Optional, Sequence, TypeVar

from sb3_flatland.errors import Sb3FlatlandError

#: The backends :func:`run_tasks` knows.
BACKENDS = ("local", "ray")

T = TypeVar("T")
R = TypeVar("R")


class BackendError(Sb3FlatlandError, ValueError):
    """An unknown backend, a backend whose package is missing, or a Ray cluster that cannot be reached."""


def init_worker() -> None:
    """What every worker process does first: warnings off, one torch thread (one process per core already)."""
    warnings.simplefilter("ignore")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def check_backend(backend: str, address: Optional[str] = None) -> None:
    """:raises BackendError: for an unknown backend, or an ``address`` given to another backend than ``ray``."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise BackendError(f"a cluster address ({address!r}) needs the ray backend, not {backend!r}")


def run_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    workers: int = 1,
    backend: str = "local",
    address: Optional[str] = None,
    initializer: Optional[Callable[[], None]] = None,
    order: Optional[Callable[[T], Any]] = None,
) -> Iterator[R]:
    """``fn(task)`` for every task, yielded as each finishes.

    :param fn: a top-level function of an importable module (workers import it by name).
    :param tasks: its picklable arguments, one per call.
    :param workers: ``local``: processes (``<= 1``: in this process, in the given order); ``ray``: the CPUs of
        the local Ray instance started when no cluster is running (a cluster runs as many tasks at once as it
        has CPUs).
    :param backend: a name of :data:`BACKENDS`.
    :param address: ``ray``: the cluster to connect to (``HOST:PORT`` of its head); None starts a local Ray
        instance. Where Ray is already initialised in this process, that instance is used.
    :param initializer: called in each worker before its tasks (``local``: once per process; ``ray``: before
        every task, as Ray reuses its worker processes across jobs).
    :param order: sort key of the tasks where they run in parallel (e.g. longest first, which keeps the workers
        busy until the end); an in-process run keeps the given order.
    :raises BackendError: for an unknown backend, Ray not installed, or a cluster that cannot be reached.
    """
    check_backend(backend, address)
    tasks = list(tasks)
    if not tasks:  # nothing to do (e.g. a resumed run): no pool, no Ray instance
        return iter(())
    if backend == "ray":
        # Connected here, not on the first result: a missing Ray or a bad address fails before any work starts.
        return _ray_results(connect_ray(address, workers), fn, tasks, initializer, order)
    return _local_results(fn, tasks, workers, initializer, order)


def _local_results(fn: Callable, tasks: list, workers: int, initializer: Optional[Callable[[], None]],
                   order: Optional[Callable]) -> Iterator:
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            yield fn(t)
        return
    if order is not None:
        tasks = sorted(tasks, key=order)
    # Spawned, not forked: a fork of a process whose torch thread pool is running can hang.
    with mp.get_context("spawn").Pool(processes=workers, initializer=initializer) as pool:
        yield from pool.imap_unordered(fn, tasks)


def _call(fn: Callable, initializer: Optional[Callable[[], None]], task):
    """The Ray task: ``fn(task)`` after the initializer's effect (warnings, torch threads) in this worker."""
    if initializer is not None:
        initializer()
    return fn(task)


def _ray_results(ray, fn: Callable, tasks: list, initializer: Optional[Callable[[], None]],
                 order: Optional[Callable]) -> Iterator:
    if order is not None:
        tasks = sorted(tasks, key=order)  # Ray schedules roughly in submission order
    remote = ray.remote(num_cpus=1)(_call)
    pending = [remote.remote(fn, initializer, t) for t in tasks]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                result = ray.get(done[0])
            except ray.exceptions.RayTaskError as exc:
                # The task's own exception (e.g. an Sb3FlatlandError), as the local backend raises it.
                cause = getattr(exc, "cause", None)
                if isinstance(cause, BaseException):
                    raise cause from None
                raise
            yield result
    finally:
        for ref in pending:  # an error, an interrupt or a consumer that stops early: the rest is not wanted
            ray.cancel(ref)


def connect_ray(address: Optional[str] = None, workers: int = 1):
    """The ``ray`` module, initialised: connected to the cluster at ``address``, or a local instance with
    ``workers`` CPUs when ``address`` is None. An instance already initialised in this process is kept (a local
    one started here stays up for later calls and stops with the process).

    :raises BackendError: for Ray not installed or a cluster that cannot be reached (one line).
    """
    try:
        import ray
    except ImportError:
        raise BackendError("the ray backend needs Ray: pip install -e '.[ray]'") from None
    if ray.is_initialized():
        return ray
    kwargs: dict = {"include_dashboard": False, "log_to_driver": False, "ignore_reinit_error": True}
    if address is None:
        kwargs["num_cpus"] = max(1, int(workers))  # a cluster has its own CPUs: Ray refuses num_cpus there
    # ray.init replaces the SIGTERM handler with sys.exit; a caller's own handler (the scripts turn SIGTERM into
    # KeyboardInterrupt, which keeps what they have finished) is put back.
    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main else None
    try:
        ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        where = f"the Ray cluster at {address!r}" if address is not None else "a local Ray instance"
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise BackendError(f"cannot {'reach' if address is not None else 'start'} {where}: {detail}") from None
    finally:
        if main and callable(previous):
            signal.signal(signal.SIGTERM, previous)
    return ray


__all__ = ["BACKENDS", "BackendError", "check_backend", "connect_ray", "init_worker", "run_tasks"]
