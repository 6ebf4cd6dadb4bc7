"""Independent jobs run in this process, over local processes, or over a Ray cluster.

One abstraction for every command whose work splits into independent, deterministic jobs
(``wvn eval``'s seeds, folds and worlds; ``wvn run DIR``'s bags): a :class:`JobRunner` takes a
module-level function and its arguments and yields each job's :class:`Outcome` as it finishes.
A job's result depends on its arguments alone, never on the backend or on the other jobs, so
every backend gives the serial run's results (callers keep them in job order).

Backends (:func:`make_runner`):

- ``serial``: in this process, one job after the other (``--jobs 1``);
- ``processes``: ``--jobs N`` fresh (``spawn``) local processes (``concurrent.futures``);
- ``ray``: tasks of one CPU each on a Ray cluster (``--ray ADDRESS``; ``--ray local`` starts a
  local one with ``--jobs`` CPUs). Ray is the optional extra ``pip install -e '.[ray]'``; every
  node of a cluster needs wvn installed, and the inputs and outputs must lie on a file system
  that every node sees at the same paths.

A job that raises gives an :class:`Outcome` with its error; the other jobs go on.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Generic, TypeVar

from wvn.errors import InputError

__all__ = [
    "RAY_EXTRA",
    "JobRunner",
    "Outcome",
    "ProcessRunner",
    "RayRunner",
    "SerialRunner",
    "add_job_arguments",
    "default_jobs",
    "error_text",
    "make_runner",
    "run_in_order",
    "runner_from_args",
]

T = TypeVar("T")
R = TypeVar("R")

RAY_EXTRA = "pip install -e '.[ray]'"
"""How to install the optional Ray backend (the ``ray`` extra of pyproject.toml)."""


@dataclass(frozen=True)
class Outcome(Generic[R]):
    """What one job gave: its ``value``, or the ``error`` it raised (``value`` then ``None``)."""

    index: int
    """The job's position in the list given to :meth:`JobRunner.imap`."""
    value: R | None = None
    error: BaseException | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def error_text(exc: BaseException) -> str:
    """``"TypeName: message"`` of a job's error in one line (for a Ray task, of its cause)."""
    cause = getattr(exc, "cause", None)  # ray.exceptions.RayTaskError wraps the job's own
    err = cause if isinstance(cause, BaseException) else exc
    first = str(err).strip().splitlines()
    return f"{type(err).__name__}: {first[0]}" if first else type(err).__name__


class JobRunner(ABC):
    """Runs independent jobs; a context manager that releases its workers on exit."""

    backend: str
    """``serial``, ``processes`` or ``ray``."""
    workers: int
    """Jobs that may run at once (for Ray: the cluster's CPUs when it was joined)."""

    @abstractmethod
    def imap(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[Outcome[R]]:
        """``fn(item)`` for every item, yielded as each finishes (any order)."""

    def close(self) -> None:  # noqa: B027 - nothing to release by default
        """Release the workers (idempotent)."""

    def __enter__(self) -> JobRunner:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class SerialRunner(JobRunner):
    """Every job in this process, in order."""

    backend = "serial"
    workers = 1

    def imap(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[Outcome[R]]:
        for i, item in enumerate(items):
            try:
                value = fn(item)
            except Exception as exc:  # the job's error is its outcome; the others go on
                yield Outcome(i, error=exc)
            else:
                yield Outcome(i, value)


class ProcessRunner(JobRunner):
    """Jobs over ``workers`` fresh (``spawn``) local processes, made on first use."""

    backend = "processes"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise InputError(f"--jobs must be >= 1, got {workers}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def imap(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[Outcome[R]]:
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        futures: dict[Future[R], int] = {}
        for i, item in enumerate(items):
            futures[self._pool.submit(fn, item)] = i
        try:
            for fut in as_completed(futures):
                i, exc = futures[fut], fut.exception()  # BrokenProcessPool: a worker died
                yield Outcome(i, error=exc) if exc else Outcome(i, fut.result())
        finally:  # the caller stopped early (a job failed): the others are not started
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


class RayRunner(JobRunner):
    """Jobs as Ray tasks of one CPU each, never retried (a job that fails, fails once).

    ``address="local"`` starts a local Ray instance of ``num_cpus`` CPUs, stopped on
    :meth:`close`; any other address joins that cluster (``auto``: the one ``ray start`` runs
    on this machine; ``ray://HOST:10001``: a remote one through Ray Client).
    """

    backend = "ray"

    def __init__(self, address: str, num_cpus: int | None = None) -> None:
        ray = _import_ray(address)
        self._ray = ray
        self._owner = not ray.is_initialized()
        if self._owner:
            local = address == "local"
            ray.init(
                address=None if local else address,
                num_cpus=num_cpus if local else None,
                include_dashboard=False,
                logging_level="warning",
            )
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def imap(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[Outcome[R]]:
        ray = self._ray
        task = ray.remote(num_cpus=1, max_retries=0)(_call)
        pending = {task.remote(fn, item): i for i, item in enumerate(items)}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                i = pending.pop(ready[0])
                try:
                    value = ray.get(ready[0])
                except Exception as exc:  # RayTaskError (the job's error), WorkerCrashedError
                    yield Outcome(i, error=exc)
                else:
                    yield Outcome(i, value)
        finally:  # the caller stopped early (a job failed): the others are cancelled
            for ref in pending:
                ray.cancel(ref)

    def close(self) -> None:
        if self._owner and self._ray.is_initialized():
            self._ray.shutdown()
        self._owner = False


def _call(fn: Callable[[T], R], item: T) -> R:
    """``fn(item)``: the Ray task of every job (``fn`` may be any picklable callable)."""
    return fn(item)


def _import_ray(address: str) -> Any:
    try:
        import ray
    except ImportError as exc:
        raise InputError(
            f"--ray {address} needs Ray, the optional extra 'ray' of wvn ({RAY_EXTRA}, or pip "
            f"install 'ray[default]'): {exc}"
        ) from exc
    return ray


def default_jobs() -> int:
    """The CPUs this process may use (its affinity mask where the platform has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on every platform
        return max(1, os.cpu_count() or 1)


def make_runner(jobs: int, ray: str | None = None) -> JobRunner:
    """The runner of ``--jobs jobs`` and ``--ray ray``.

    Raises:
        InputError: ``jobs < 1``, or ``ray`` given and Ray not installed (names the extra).
    """
    if jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {jobs}")
    if ray is not None:
        return RayRunner(ray, num_cpus=jobs)
    return SerialRunner() if jobs == 1 else ProcessRunner(jobs)


def run_in_order(
    runner: JobRunner,
    fn: Callable[[T], R],
    items: Sequence[T],
    on_done: Callable[[int], None] | None = None,
) -> list[R]:
    """Every job's value in job order; the first job to fail raises its error (the remaining
    ones are not waited for). ``on_done(index)`` is called as each finishes."""
    values: list[Any] = [None] * len(items)
    for out in runner.imap(fn, items):
        if out.error is not None:
            raise out.error
        values[out.index] = out.value
        if on_done is not None:
            on_done(out.index)
    return values


def add_job_arguments(p: argparse.ArgumentParser, default: str) -> None:
    """``--jobs N`` and ``--ray ADDRESS``; ``default`` says what ``--jobs`` is when left out."""
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help=f"independent jobs run at once in local processes (default: {default}); with "
        "--ray local, the CPUs of the local Ray instance",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the jobs as Ray tasks instead: 'local' starts a local Ray instance, 'auto' "
        "joins the cluster of `ray start` on this machine, ray://HOST:10001 a remote one (every "
        f"node needs wvn; paths must be shared). Optional extra: {RAY_EXTRA}",
    )


def runner_from_args(args: argparse.Namespace, default_jobs: int) -> JobRunner:
    """The runner of :func:`add_job_arguments`' flags (``--jobs`` left out: ``default_jobs``)."""
    jobs = default_jobs if args.jobs is None else args.jobs
    return make_runner(jobs, args.ray)
