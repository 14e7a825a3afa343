"""Where independent jobs of a long command run: this process, local worker processes, or a Ray cluster.

One interface (``Executor.run``) for every stage that fans out over independent jobs (a
campaign's sessions, a session command's loads): the jobs are module-level functions of
picklable arguments, their results come back **in job order** whatever order they finish in, and
``on_done(index, result)`` runs in the calling process as each one finishes, so a stage can write
its result file atomically at once (a job that was finished is never lost, and a rerun resumes).
The numbers do not depend on the executor: each job computes the same thing wherever it runs.

- ``local`` (default): a pool of ``workers`` local processes (default: the cores); ``workers`` = 1
  runs the jobs here, one after another.
- ``ray`` (optional extra, ``pip install -e ".[ray]"``): each job is a Ray task on the cluster at
  ``address`` (``RAY_ADDRESS`` or a local instance started for the run). The cluster's nodes need
  this package installed (the same version), as any Ray job does.

Ray was chosen because it is the standard way to spread Python jobs over a cluster with a
scheduler and retries, and it imports lazily, so nothing here costs anything without it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

T = TypeVar("T")

EXECUTORS: tuple[str, ...] = ("local", "ray")


class Executor(Protocol):
    """Runs independent jobs ``fn(*args)`` and returns their results in job order."""

    name: str
    #: whether the jobs run in the calling process (one after another), where callbacks and
    #: progress can reach them directly
    in_process: bool

    def run(self, fn: Callable[..., T], jobs: Sequence[tuple[Any, ...]],
            on_done: Callable[[int, T], None] | None = None) -> list[T]:
        """Results of ``fn(*jobs[i])`` for every i, in job order; ``on_done(i, result)`` as each finishes."""
        ...

    def describe(self) -> dict[str, Any]:
        """What ran the jobs (for reports)."""
        ...


class LocalExecutor:
    """Jobs in this process (``workers`` = 1) or in a pool of ``workers`` local processes."""

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise ValueError(f"local executor: workers must be >= 1, got {workers}")
        self.workers = workers

    @property
    def in_process(self) -> bool:
        """One worker: the jobs run here, one after another."""
        return self.workers == 1

    def run(self, fn: Callable[..., T], jobs: Sequence[tuple[Any, ...]],
            on_done: Callable[[int, T], None] | None = None) -> list[T]:
        """See ``Executor.run``."""
        out: list[Any] = [None] * len(jobs)
        if self.workers == 1 or len(jobs) <= 1:
            for i, args in enumerate(jobs):
                out[i] = fn(*args)
                if on_done is not None:
                    on_done(i, out[i])
            return out
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(min(self.workers, len(jobs))) as pool:
            futures = {pool.submit(fn, *args): i for i, args in enumerate(jobs)}
            for f in as_completed(futures):
                i = futures[f]
                out[i] = f.result()
                if on_done is not None:
                    on_done(i, out[i])
        return out

    def describe(self) -> dict[str, Any]:
        """See ``Executor.describe``."""
        return {"executor": "local", "workers": self.workers}


class RayExecutor:
    """Jobs as Ray tasks on the cluster at ``address`` (None: ``RAY_ADDRESS``, else a local
    instance with ``num_cpus`` CPUs, started here and shut down by ``close``)."""

    name = "ray"
    in_process = False

    def __init__(self, address: str | None = None, num_cpus: int | None = None, cpus_per_job: float = 1.0) -> None:
        try:
            import ray
        except ImportError as exc:
            raise ValueError('--executor ray needs the optional extra: pip install -e ".[ray]"') from exc
        self._ray = ray
        self.address = address or os.environ.get("RAY_ADDRESS")
        self.cpus_per_job = cpus_per_job
        self._started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(num_cpus=num_cpus, **kwargs)
            self._started = True

    def run(self, fn: Callable[..., T], jobs: Sequence[tuple[Any, ...]],
            on_done: Callable[[int, T], None] | None = None) -> list[T]:
        """See ``Executor.run``."""
        ray = self._ray
        remote = ray.remote(num_cpus=self.cpus_per_job, max_retries=2)(fn)
        refs = [remote.remote(*args) for args in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        out: list[Any] = [None] * len(jobs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i = index[ref]
                out[i] = ray.get(ref)
                if on_done is not None:
                    on_done(i, out[i])
        return out

    def describe(self) -> dict[str, Any]:
        """See ``Executor.describe``."""
        nodes = len(self._ray.nodes())
        return {"executor": "ray", "address": self.address or "local instance", "nodes": nodes,
                "cpus": float(self._ray.cluster_resources().get("CPU", 0.0)), "cpus_per_job": self.cpus_per_job}

    def close(self) -> None:
        """Shut down the Ray instance this executor started (a cluster it joined keeps running)."""
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
            self._started = False


def make_executor(name: str = "local", workers: int | None = None, address: str | None = None) -> LocalExecutor | RayExecutor:
    """The executor ``name`` (``local`` or ``ray``); ``workers``: local processes (default: the
    cores this process may use; 1 runs the jobs in this process) or, for a local Ray instance, its
    CPUs (default: all)."""
    if name == "local":
        from twin.throughput import cores_available

        return LocalExecutor(workers or cores_available())
    if name == "ray":
        return RayExecutor(address, num_cpus=workers)
    raise ValueError(f"unknown executor {name!r}: expected one of {', '.join(EXECUTORS)}")


def close(executor: Any) -> None:
    """Release what an executor started (nothing for a local one)."""
    closer = getattr(executor, "close", None)
    if closer is not None:
        closer()
