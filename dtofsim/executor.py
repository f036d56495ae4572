"""One way to run independent tasks: inline, in a process pool, or as Ray tasks, with one progress bar.

`run_tasks(fn, tasks, on_result=..., engine=..., workers=...)` runs `fn(task)` for every task and
hands each result to `on_result` in the calling process, in completion order. `dtofsim generate`
(one task per shard) and `dtofsim ablate` (one task per training run) both run through it.

Engines (`ENGINES`, the `--engine` choices):
- "local": inline with one worker (or one task); else a spawn-context process pool (Mitsuba and
  fork do not mix), `worker_setup(*setup_args)` run once in each worker process;
- "ray": one Ray task per task (`worker_setup` at the start of each), on the cluster at `address`,
  or on a local one of `workers` CPUs; the tasks must find their inputs and outputs on storage
  every node sees.

A pool worker dies with the process that started it: a killed `dtofsim generate --workers 2`
used to leave its workers rendering for minutes. Each worker asks Linux to kill it when its
parent exits (`prctl(PR_SET_PDEATHSIG)`, `watch_parent`), and elsewhere a daemon thread polls
`os.getppid()` and exits the worker once the parent is gone.

Inside a task, `progress(n)` advances the caller's `Progress` bar and `notify(message)` hands a
message to the caller's `on_message` (inline and pool workers; both return at once). A Ray task has
no channel back: `notify` returns False (say it locally) and the bar advances by `units(result)`
when the task's result arrives.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from .progress import Progress
from .registry import Registry

__all__ = ["ENGINES", "in_worker", "notify", "progress", "run_tasks", "watch_parent"]

T = TypeVar("T")
R = TypeVar("R")

_CHANNEL: Callable[[tuple[str, Any]], None] | None = None
"""Where `progress` and `notify` send, in this process: the caller (inline), a queue (pool worker)."""
_IN_WORKER = False


def progress(n: int = 1) -> None:
    """Advance the running job's progress bar by `n` (a no-op where there is no channel)."""
    if _CHANNEL is not None:
        _CHANNEL(("progress", n))


def notify(message: Any) -> bool:
    """Hand `message` to the caller's `on_message`; False where there is no channel (Ray)."""
    if _CHANNEL is None:
        return False
    _CHANNEL(("message", message))
    return True


def in_worker() -> bool:
    """True in a pool or Ray worker process started by `run_tasks`."""
    return _IN_WORKER


@dataclass
class _Job(Generic[T, R]):
    fn: Callable[[T], R]
    tasks: Sequence[T]
    on_result: Callable[[R], None]
    workers: int
    address: str | None
    bar: Progress | None
    units: Callable[[R], int] | None
    on_message: Callable[[Any], object] | None
    worker_setup: Callable[..., None] | None
    setup_args: tuple[Any, ...]
    retries: int
    worker_logs: bool

    def dispatch(self, item: tuple[str, Any]) -> None:
        kind, value = item
        if kind == "progress":
            if self.bar is not None:
                self.bar.update(value)
        elif self.on_message is not None:
            self.on_message(value)


ENGINES: Registry[Callable[[_Job[Any, Any]], None]] = Registry("engine")
"""Engine name → runner: "local" (inline or a process pool) and "ray"."""


@ENGINES.register("local")
def _run_local(job: _Job[Any, Any]) -> None:
    global _CHANNEL
    if job.workers == 1 or len(job.tasks) == 1:
        previous, _CHANNEL = _CHANNEL, job.dispatch
        try:
            for task in job.tasks:
                job.on_result(job.fn(task))
        finally:
            _CHANNEL = previous
        return
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    with ProcessPoolExecutor(max_workers=min(job.workers, len(job.tasks)), mp_context=ctx,
                             initializer=_pool_init, initargs=(q, job.worker_setup, job.setup_args, os.getpid())) as pool:
        pending = {pool.submit(job.fn, task) for task in job.tasks}
        try:
            while pending:
                finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                _drain(q, job)
                for fut in finished:
                    job.on_result(fut.result())
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
        _drain(q, job)


PR_SET_PDEATHSIG = 1
"""prctl option (linux/prctl.h): the signal this process gets when its parent exits."""
PARENT_POLL_S = 1.0
"""Where prctl is unavailable, how often a worker checks that its parent still runs."""


def watch_parent(parent_pid: int, *, use_prctl: bool = True) -> str:
    """End this process when `parent_pid` (its parent) exits; returns how: "prctl" (Linux kills
    it with SIGKILL, whatever it is doing) or "poll" (a daemon thread checks `os.getppid()`, the
    portable way; `use_prctl=False` asks for it)."""
    if use_prctl and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0:
                if os.getppid() != parent_pid:  # the parent died before the request took effect
                    os._exit(1)
                return "prctl"
        except (OSError, AttributeError):
            pass

    def poll() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)  # re-parented: the process that started this worker is gone

    threading.Thread(target=poll, name="dtofsim-parent-watch", daemon=True).start()
    return "poll"


def _pool_init(q: Any, worker_setup: Callable[..., None] | None, setup_args: tuple[Any, ...],
               parent_pid: int | None = None) -> None:
    global _CHANNEL, _IN_WORKER
    if parent_pid is not None:
        watch_parent(parent_pid)
    _CHANNEL, _IN_WORKER = q.put, True
    if worker_setup is not None:
        worker_setup(*setup_args)


def _drain(q: Any, job: _Job[Any, Any]) -> None:
    while True:
        try:
            item = q.get_nowait()
        except queue.Empty:
            return
        job.dispatch(item)


def _ray_call(fn: Callable[[Any], Any], task: Any, worker_setup: Callable[..., None] | None,
              setup_args: tuple[Any, ...]) -> Any:
    global _IN_WORKER
    _IN_WORKER = True
    if worker_setup is not None:
        worker_setup(*setup_args)
    return fn(task)


@ENGINES.register("ray")
def _run_ray(job: _Job[Any, Any]) -> None:
    import ray

    started = False
    if not ray.is_initialized():
        if job.address:
            ray.init(address=job.address, include_dashboard=False, log_to_driver=job.worker_logs)
        else:
            ray.init(num_cpus=job.workers, include_dashboard=False, log_to_driver=job.worker_logs)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=job.retries)(_ray_call)
        pending = [remote.remote(job.fn, task, job.worker_setup, job.setup_args) for task in job.tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in ready:
                result = ray.get(ref)
                job.on_result(result)
                if job.bar is not None and job.units is not None:
                    job.bar.update(job.units(result))
    finally:
        if started:
            ray.shutdown()


def check_engine(engine: str, workers: int) -> None:
    """ValueError naming the parameter for an unknown engine or a worker count below 1."""
    if engine not in ENGINES:
        raise ValueError(f"engine: expected {' or '.join(map(repr, ENGINES.names()))}, got {engine!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")


def run_tasks(fn: Callable[[T], R], tasks: Sequence[T], *, on_result: Callable[[R], None], engine: str = "local",
              workers: int = 1, address: str | None = None, bar: Progress | None = None,
              units: Callable[[R], int] | None = None, on_message: Callable[[Any], object] | None = None,
              worker_setup: Callable[..., None] | None = None, setup_args: tuple[Any, ...] = (),
              retries: int = 1, worker_logs: bool = True) -> None:
    """Run `fn(task)` for every task on `engine` (see the module docstring).

    `fn`, the tasks, `worker_setup` and its arguments must pickle (top-level functions) for the
    pool and Ray; `retries` is Ray's `max_retries` (a task that dies with its worker is rerun),
    `worker_logs` whether Ray forwards the workers' output to this process.
    """
    check_engine(engine, workers)
    if not tasks:
        return
    ENGINES[engine](_Job(fn, tasks, on_result, workers, address, bar, units, on_message, worker_setup,
                         tuple(setup_args), retries, worker_logs))
