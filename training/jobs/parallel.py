"""Run independent tasks on worker processes, surviving workers that die.

:func:`run_tasks` calls a picklable module-level function on each :class:`Task` and yields one
:class:`Outcome` per task, in completion order, as soon as it is known; the caller records
it (so an interrupted run loses only the tasks in flight). Three backends:

* ``"serial"``: in this process, in order (tests, debugging). ``BaseException`` s other than
  ``Exception`` (``KeyboardInterrupt``) propagate; exceptions become outcomes.
* ``"process"``: a :class:`concurrent.futures.ProcessPoolExecutor` with the *spawn* context
  (numba's threading layer is not fork-safe). At most ``workers`` tasks are in flight, so
  when a worker dies (``BrokenProcessPool``) the tasks in flight are exactly the ones that
  may have killed it: the pool is rebuilt and each of them is retried once, *alone* (so a
  second death is its own); a task whose worker dies twice gives ``error="worker died"``.
* ``"ray"``: ``ray.remote`` tasks (``max_retries=0``: we retry), collected with
  ``ray.wait``; a task failing with a ``RayError`` (``WorkerCrashedError`` when its worker
  died) is resubmitted once, then reported. Ray is imported lazily (optional dependency).

A task's exception (``Exception``) is caught in the worker and reported as
``Outcome.error`` (``"TypeName: message"``); it is not retried.
"""

from __future__ import annotations

import os
import re
import time
import traceback
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

BACKENDS = ("process", "serial", "ray")
#: ``Outcome.error`` of a task whose worker process died on both tries.
WORKER_DIED = "worker died"
RAY_INSTALL_HINT = 'the ray backend needs ray: pip install "orbit-raising[ray]"'


@dataclass(frozen=True)
class Task:
    """One call ``fn(*args)``; ``key`` (unique within a run) names it in its outcome."""

    key: str
    args: tuple


@dataclass(frozen=True)
class Outcome:
    """What became of a task.

    Attributes:
        key: The task's key.
        value: ``fn``'s return value (``None`` when ``error`` is set).
        error: ``None`` on success; else the exception text, :data:`WORKER_DIED`, or the
            executor's error.
        wall_s: Time ``fn`` ran in the worker [s]; ``None`` if unknown (worker died).
    """

    key: str
    value: Any = None
    error: str | None = None
    wall_s: float | None = None


def exception_text(exc: BaseException) -> str:
    """``"TypeName: message"`` (one line per line of the message)."""
    return "".join(traceback.format_exception_only(type(exc), exc)).strip()


def check_workers(workers: int | None) -> int:
    """``workers`` (default ``os.cpu_count()``) validated as an integer >= 1."""
    if workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return workers


def check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return backend


def run_tasks(fn: Callable[..., Any], tasks: Sequence[Task], *, backend: str = "process",
              workers: int | None = None, ray_address: str | None = None) -> Iterator[Outcome]:
    """Yields one :class:`Outcome` per task, in completion order.

    Args:
        fn: Module-level (picklable) function, called ``fn(*task.args)`` in a worker.
        tasks: The tasks; keys must be unique.
        backend: One of :data:`BACKENDS`.
        workers: Worker processes (``"process"``; capped at ``len(tasks)``) or the CPUs of
            a local Ray instance started here; default ``os.cpu_count()``.
        ray_address: Address of an existing Ray cluster (``"ray"`` only).

    Closing the generator early (or an exception in the caller's loop) shuts the pool down,
    cancelling the tasks not yet started.
    """
    backend = check_backend(backend)
    workers = check_workers(workers)
    if ray_address is not None and backend != "ray":
        raise ValueError(f"ray_address is only used by backend 'ray', got backend {backend!r}")
    if len({t.key for t in tasks}) != len(tasks):
        raise ValueError("task keys must be unique")
    if not tasks:
        return iter(())
    if backend == "serial":
        return _run_serial(fn, tasks)
    if backend == "process":
        return _run_process(fn, tasks, min(workers, len(tasks)))
    return _run_ray(fn, tasks, workers, ray_address)


# ------------------------------------------------------------------------------ in the worker
def _call(fn: Callable[..., Any], args: tuple, numba_threads: int | None) -> tuple[Any, str | None, float]:
    """Runs ``fn(*args)`` in a worker: ``(value, error text or None, wall_s)``."""
    if numba_threads is not None:
        _limit_numba_threads(numba_threads)
    t0 = time.perf_counter()
    try:
        return fn(*args), None, time.perf_counter() - t0
    except Exception as exc:  # reported, not raised: one bad task must not stop the run
        return None, exception_text(exc), time.perf_counter() - t0


def _limit_numba_threads(n: int) -> None:
    # Each worker would otherwise start one numba thread per core (prange in the DDP
    # derivatives): workers x cores threads on cores cores.
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))


def _outcome(key: str, triple: tuple[Any, str | None, float]) -> Outcome:
    value, error, wall = triple
    return Outcome(key, None if error else value, error, wall)


# ------------------------------------------------------------------------------------ serial
def _run_serial(fn: Callable[..., Any], tasks: Sequence[Task]) -> Iterator[Outcome]:
    for task in tasks:
        yield _outcome(task.key, _call(fn, task.args, None))


# ----------------------------------------------------------------------------------- process
def _run_process(fn: Callable[..., Any], tasks: Sequence[Task], workers: int) -> Iterator[Outcome]:
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // workers)
    queue: deque[Task] = deque(tasks)  # never in flight when a worker died
    suspects: deque[Task] = deque()  # in flight once when a worker died: retried alone
    while queue or suspects:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
        try:
            yield from _drain(pool, fn, threads, workers, queue, suspects)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _drain(pool: ProcessPoolExecutor, fn: Callable[..., Any], threads: int, workers: int,
           queue: deque[Task], suspects: deque[Task]) -> Iterator[Outcome]:
    """Runs tasks on ``pool`` until all are done or the pool breaks (then returns)."""
    running: dict[Future, tuple[Task, bool]] = {}  # future -> (task, is a suspect's retry)
    while True:
        if not _fill(pool, fn, threads, workers, queue, suspects, running):
            yield from _after_break(pool, running, suspects)
            return
        if not running:
            return
        done, _ = wait(running, return_when=FIRST_COMPLETED)
        if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
            yield from _after_break(pool, running, suspects)
            return
        for future in done:
            task, _ = running.pop(future)
            yield _future_outcome(task, future)


def _fill(pool, fn, threads, workers, queue, suspects, running) -> bool:
    """Submits what may run now; ``False`` if the pool turned out to be broken."""
    before = len(running)
    if suspects:
        # A suspect runs alone so that, if its worker dies again, the death is its own.
        if not running and not _submit(pool, fn, threads, suspects, running, is_suspect=True):
            return False
    else:
        while queue and len(running) < workers:
            if not _submit(pool, fn, threads, queue, running, is_suspect=False):
                return False
    return len(running) == before or _nudge(pool)


def _nudge(pool: ProcessPoolExecutor) -> bool:
    # CPython's submit() wakes the executor's manager thread *before* spawning the worker it
    # may add, so the thread can go on waiting without that worker's sentinel: a death of it
    # would go unnoticed until another task finishes. Submitting a no-op wakes the thread
    # again once the worker is registered. (Its future is not needed.)
    try:
        pool.submit(_noop)
    except BrokenProcessPool:
        return False
    return True


def _noop() -> None:
    """The task :func:`_nudge` submits."""


def _submit(pool, fn, threads, source: deque[Task], running, is_suspect: bool) -> bool:
    task = source.popleft()
    try:
        running[pool.submit(_call, fn, task.args, threads)] = (task, is_suspect)
    except BrokenProcessPool:  # a worker died since the last wait: this task never started
        source.appendleft(task)
        return False
    return True


def _after_break(pool: ProcessPoolExecutor, running: dict[Future, tuple[Task, bool]],
                 suspects: deque[Task]) -> Iterator[Outcome]:
    # Wait until the executor has failed every pending future, then sort them: results
    # that arrived before the break are kept, the others were in flight when it broke.
    pool.shutdown(wait=True, cancel_futures=True)
    for future, (task, was_suspect) in running.items():
        if not isinstance(future.exception(), BrokenProcessPool):
            yield _future_outcome(task, future)
        elif was_suspect:
            yield Outcome(task.key, error=WORKER_DIED)
        else:
            suspects.append(task)
    running.clear()


def _future_outcome(task: Task, future: Future) -> Outcome:
    exc = future.exception()
    if exc is None:
        return _outcome(task.key, future.result())
    if not isinstance(exc, Exception):  # KeyboardInterrupt / SystemExit in the worker
        raise exc
    return Outcome(task.key, error=exception_text(exc))  # e.g. an unpicklable result


# --------------------------------------------------------------------------------------- ray
def import_ray():
    """The ``ray`` module, or ``ImportError`` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_INSTALL_HINT) from exc
    return ray


def _run_ray(fn: Callable[..., Any], tasks: Sequence[Task], workers: int,
             ray_address: str | None) -> Iterator[Outcome]:
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        # Connecting to a cluster takes its size from the cluster: num_cpus is refused.
        kwargs = {"num_cpus": workers} if ray_address is None else {"address": ray_address}
        ray.init(include_dashboard=False, ignore_reinit_error=True, **kwargs)
    remote = ray.remote(num_cpus=1, max_retries=0)(_call)
    refs: dict[Any, Task] = {}
    tried: set[str] = set()
    try:
        for task in tasks:
            refs[remote.remote(fn, task.args, 1)] = task
        while refs:
            (ref,), _ = ray.wait(list(refs), num_returns=1)
            task = refs.pop(ref)
            try:
                triple = ray.get(ref)
            except ray.exceptions.RayError as exc:
                if task.key not in tried:
                    tried.add(task.key)
                    refs[remote.remote(fn, task.args, 1)] = task
                    continue
                died = isinstance(exc, ray.exceptions.WorkerCrashedError)
                yield Outcome(task.key, error=WORKER_DIED if died else _first_line(exc))
                continue
            yield _outcome(task.key, triple)
    finally:
        for ref in refs:  # interrupted: do not leave tasks running on the cluster
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _first_line(exc: BaseException) -> str:
    # A RayTaskError wraps the worker-side exception (its .cause) in a coloured traceback.
    cause = getattr(exc, "cause", None)
    text = exception_text(cause if isinstance(cause, BaseException) else exc)
    text = re.sub(r"\x1b\[[0-9;]*m", "", text).strip()
    return text.splitlines()[0] if text else type(exc).__name__
