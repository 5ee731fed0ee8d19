"""Executing the runs of a sweep: in this process, on a local process pool, or as Ray tasks.

Every executor takes the same :class:`Task` list and yields one result row per task as the
runs finish (in any order); a run is :func:`execute`, a pure function of its task (the
scenario text carries the seed), so every executor gives the same rows. A run that raises
becomes a ``failed`` row with the error, and the sweep goes on.

Ray (the ``cluster`` extra): ``--ray`` starts a local Ray with ``workers`` CPUs;
``--ray ADDRESS`` joins a running cluster (``ray start --head`` on one machine,
``ray start --address=HEAD:6379`` on the others; snakebed must be installed on every node).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from console.resources import MissingExtraError


@dataclass(frozen=True)
class Task:
    """One run: its row's leading cells and the scenario TOML text to run."""

    index: int
    repeat: int
    seed: int
    params: dict[str, Any]
    text: str
    source: str


def execute(task: Task) -> dict[str, Any]:
    """Run one task as ``python -m console run`` would; return its result row."""
    from console.headless.runner import run_scenario
    from console.headless.sweep_results import summary_row

    row: dict[str, Any] = {
        "run": task.index, "repeat": task.repeat, "seed": task.seed, **task.params,
    }  # fmt: skip
    t0 = time.perf_counter()
    try:
        summary = run_scenario(task.text, source=task.source)
    except Exception as exc:  # any failure of one run is its row, not the sweep's end
        message = " ".join(str(exc).split()) or "(no message)"
        row.update(status="failed", error=f"{type(exc).__name__}: {message}")
        row["wall_time"] = time.perf_counter() - t0
        return row
    row.update(status="ok", error="", **summary_row(summary))
    return row


class SerialExecutor:
    """Runs the tasks one after the other in this process."""

    name = "serial"

    def __init__(self, run=execute):
        self._run = run

    def map(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        for t in tasks:
            yield self._run(t)

    def close(self) -> None:
        pass


class PoolExecutor:
    """A local pool of ``workers`` processes (started with ``spawn``: a fresh interpreter
    each, nothing inherited from this process's threads; they ignore Ctrl-C, and on an
    interruption the running runs finish before :meth:`close` returns). Children get
    ``OPENBLAS_NUM_THREADS=1`` unless it is set: the runs are small-matrix work, and one
    BLAS thread per run is faster on a shared machine."""

    name = "pool"

    def __init__(self, workers: int, run=execute):
        if workers < 1:
            raise ValueError(f"expected at least 1 worker, got {workers}")
        self.workers, self._run = workers, run
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        self._pool = ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"), initializer=_ignore_sigint
        )

    def map(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        pending: dict[Future, Task] = {}
        todo = iter(tasks)

        def top_up() -> None:  # keep 2 tasks per worker queued: an interruption stops soon
            while len(pending) < 2 * self.workers:
                t = next(todo, None)
                if t is None:
                    return
                pending[self._pool.submit(self._run, t)] = t

        top_up()
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                task = pending.pop(fut)
                exc = fut.exception()
                if exc is not None and not isinstance(exc, Exception):
                    raise exc  # KeyboardInterrupt and the like: not the run's failure
                if isinstance(exc, BrokenProcessPool):  # a worker died: no row is known
                    raise RuntimeError(
                        "a worker process of the pool died (out of memory or killed?); the "
                        "finished runs are saved: run the same command again to resume"
                    ) from exc
                yield fut.result() if exc is None else _failed(task, exc)
            top_up()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _ignore_sigint() -> None:
    """In a pool worker: Ctrl-C is the sweep's to handle (it stops submitting and lets the
    running runs finish), not a failure of the run the worker is in."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class RayExecutor:
    """The runs as Ray tasks, one CPU each, on a local Ray (``address`` None: started here
    with ``workers`` CPUs and stopped on close) or on the cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int, address: str | None = None, run=execute):
        try:
            import ray
        except ModuleNotFoundError as exc:
            if exc.name != "ray":
                raise
            raise MissingExtraError("cluster", "--ray needs Ray") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            env = {"env_vars": {"OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS",
                                                                       "1")}}  # fmt: skip
            if os.environ.get("PYTHONPATH"):
                env["env_vars"]["PYTHONPATH"] = os.environ["PYTHONPATH"]
            kwargs: dict[str, Any] = dict(
                include_dashboard=False, log_to_driver=False, runtime_env=env,
                configure_logging=False,
            )  # fmt: skip
            if address is None:
                ray.init(num_cpus=workers, **kwargs)
            else:
                ray.init(address=address, **kwargs)
        self.workers = workers
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run)

    def map(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        ray = self._ray
        window = 2 * max(self.workers, int(ray.cluster_resources().get("CPU", 1)))
        todo = iter(tasks)
        pending: dict[Any, Task] = {}

        def top_up() -> None:
            while len(pending) < window:
                t = next(todo, None)
                if t is None:
                    return
                pending[self._remote.remote(t)] = t

        top_up()
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    task = pending.pop(ref)
                    try:
                        yield ray.get(ref)
                    except Exception as exc:  # the worker died (a Ray error, not the run's)
                        yield _failed(task, exc)
                top_up()
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()


def _failed(task: Task, exc: BaseException) -> dict[str, Any]:
    """The row of a task whose worker failed outside :func:`execute` (a crashed process)."""
    message = " ".join(str(exc).split()) or "(no message)"
    return {
        "run": task.index, "repeat": task.repeat, "seed": task.seed, **task.params,
        "status": "failed", "error": f"{type(exc).__name__}: {message}",
    }  # fmt: skip


def make_executor(workers: int, ray: bool = False, address: str | None = None):
    """The executor for ``--workers N`` (1: in this process) and ``--ray [ADDRESS]``."""
    if ray:
        return RayExecutor(workers, address)
    return SerialExecutor() if workers == 1 else PoolExecutor(workers)
