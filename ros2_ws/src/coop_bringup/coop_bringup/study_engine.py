"""Where the cases of a study run: a process pool on this machine (``local``) or a Dask
distributed cluster (``dask``).  Both run :func:`coop_bringup.study_case.run_case` on
each :class:`~coop_bringup.study_case.CaseTask` and hand every
:class:`~coop_bringup.study_case.CaseResult` to the study as it arrives, in completion
order; the study keeps them (its journal), so an engine never holds results.

- ``local`` (:class:`LocalEngine`): ``jobs`` worker processes (spawned: safe beside
  threads), at most ``jobs`` cases in flight, so that an interruption stops within
  one case.  Workers ignore SIGINT: on Ctrl-C the study stops submitting, lets the
  cases in flight finish (they are kept), and stops.  A worker that dies (killed,
  out of memory, a crash in compiled code) breaks the pool: the cases it may have
  been running are run again one at a time in a fresh process, the one that kills
  its process again is recorded as an ``error``, and the others go on.
- ``dask`` (:class:`DaskEngine`): ``--scheduler ADDRESS`` connects to a running
  cluster (``dask scheduler``, ``dask worker ADDRESS``); without one a
  ``LocalCluster`` of ``jobs`` single-threaded worker processes is started for the
  study and closed after it.  A task is a run of consecutive cases
  (:func:`cases_per_task`: a few, so that every worker still gets
  :data:`TASKS_PER_WORKER` tasks or more; what each task costs the scheduler and the
  client is then shared), named by the study's key and its first case index; each
  case's result is handed on as the task's come in.  A worker lost mid-task has its
  task rescheduled by the scheduler on the others (after it killed
  ``distributed.scheduler.allowed-failures`` + 1 workers, the task's cases are
  recorded as ``error``).  The workers must be able to import this
  project (``coop_bringup`` and its packages, the same versions: on this machine,
  the same venv).  Cases are sent with everything they need, files included, so
  workers need no access to the study's files.

Rows depend only on their case, so both engines give the same rows, bit for bit.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Sequence

from .processes import Stopping, pool_worker_start, shutdown_pool, sigint_blocked, stop_workers
from .study_case import CaseResult, CaseTask, error_result, run_case

__all__ = ["ENGINES", "EngineError", "LocalEngine", "DaskEngine", "open_engine",
           "DASK_CONNECT_TIMEOUT", "TASKS_PER_WORKER", "MAX_CASES_PER_TASK", "cases_per_task",
           "run_cases"]

ENGINES = ("local", "dask")
#: seconds to wait for a Dask scheduler to answer
DASK_CONNECT_TIMEOUT = 10.0
#: Dask tasks per worker, at least (a shorter tail, a lost worker costs less)
TASKS_PER_WORKER = 16
#: cases in one Dask task, at most
MAX_CASES_PER_TASK = 8
#: seconds without a worker before the study says it is waiting for one
WORKERLESS_WARNING = 5.0

Done = Callable[[CaseResult], None]


#: what a local study says on Ctrl-C, and on a second one
_STOPPING = Stopping("coop_study", "cases", "kept")


class EngineError(RuntimeError):
    """An engine that cannot start (e.g. no scheduler at the address)."""


def _connect(client_class, address: str):
    """A Client of the scheduler at ``address``, or TimeoutError after
    DASK_CONNECT_TIMEOUT (+ 5 s): a service that accepts the connection but never
    answers as a scheduler (a dashboard's port) would otherwise hang it for good."""
    made: dict = {}

    def connect() -> None:
        try:
            made["client"] = client_class(address, timeout=DASK_CONNECT_TIMEOUT)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            made["error"] = exc
    thread = threading.Thread(target=connect, name="coop_study_connect", daemon=True)
    thread.start()
    thread.join(DASK_CONNECT_TIMEOUT + 5.0)
    if thread.is_alive():
        raise TimeoutError("no Dask scheduler answered there (is it another service's port?)")
    if "error" in made:
        raise made["error"]
    return made["client"]


def cases_per_task(cases: int, workers: int) -> int:
    """Cases in one Dask task: as many as leave every one of ``workers`` at least
    :data:`TASKS_PER_WORKER` tasks, from 1 to :data:`MAX_CASES_PER_TASK`."""
    return max(1, min(MAX_CASES_PER_TASK, cases // (max(1, workers) * TASKS_PER_WORKER)))


def run_cases(tasks: Sequence[CaseTask]) -> list[CaseResult]:
    """:func:`~coop_bringup.study_case.run_case` on each of ``tasks`` (one Dask task)."""
    return [run_case(task) for task in tasks]


class LocalEngine:
    """A process pool of ``jobs`` workers on this machine (1: in this process)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        self.jobs = int(jobs)

    def __enter__(self) -> "LocalEngine":
        return self

    def __exit__(self, *exc) -> None:
        pass

    def describe(self) -> str:
        return f"local, {self.jobs} process{'es' if self.jobs != 1 else ''}"

    def run(self, tasks: Sequence[CaseTask], done: Done) -> None:
        """Run every task, calling ``done`` with each result (module docstring)."""
        if self.jobs == 1 or len(tasks) <= 1:
            for task in tasks:
                done(run_case(task))
            return
        queue = list(tasks)
        while queue:
            suspects = self._pool(queue, done, min(self.jobs, len(queue)))
            if suspects is None:
                return
            for task in suspects:         # one at a time: a culprit breaks only its own pool
                if self._pool([task], done, 1) is not None:
                    done(error_result(task, "its worker process died while running it "
                                            "(killed, out of memory, or a crash)"))

    def _pool(self, queue: list[CaseTask], done: Done, jobs: int) -> list[CaseTask] | None:
        """Run ``queue`` (consumed) with at most ``jobs`` in flight; None when all ran,
        else the tasks in flight when the pool broke (the rest stay in ``queue``)."""
        import multiprocessing
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                   initializer=pool_worker_start)
        flight: dict[Future, CaseTask] = {}
        stopping = False
        try:
            while queue or flight:
                while queue and len(flight) < jobs:
                    task = queue.pop(0)
                    with sigint_blocked():      # a submit may spawn a worker
                        flight[pool.submit(run_case, task)] = task
                finished, _ = wait(list(flight), return_when=FIRST_COMPLETED)
                broken = []
                for future in finished:
                    task = flight.pop(future)
                    try:
                        done(future.result())
                    except BrokenProcessPool:
                        broken.append(task)
                if broken:
                    return broken + list(flight.values())
            return None
        except KeyboardInterrupt:
            stopping = True
            _STOPPING.first()
            self._drain(flight, done)
            raise
        finally:
            shutdown_pool(pool, _STOPPING.again if stopping else None)

    @staticmethod
    def _drain(flight: dict[Future, CaseTask], done: Done) -> None:
        """After Ctrl-C: keep the cases in flight as they finish (a second Ctrl-C
        stops at once)."""
        try:
            for future in list(flight):
                try:
                    result = future.result()
                except BrokenProcessPool:
                    continue
                done(result)
        except KeyboardInterrupt:
            stop_workers(_STOPPING.again)
            raise


class DaskEngine:
    """Dask distributed: a running cluster at ``scheduler``, or a LocalCluster of
    ``jobs`` workers (module docstring)."""

    name = "dask"

    def __init__(self, scheduler: str | None, jobs: int) -> None:
        self.scheduler = scheduler
        self.jobs = int(jobs)
        self.client = None
        self.cluster = None

    def __enter__(self) -> "DaskEngine":
        import logging
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - pinned in requirements.txt
            raise EngineError(f"--engine dask needs the 'distributed' package ({exc})") from None
        try:
            if self.scheduler:
                self.client = _connect(Client, self.scheduler)
            else:
                # the workers start with SIGINT ignored (and keep it so): a Ctrl-C at the
                # terminal stops the study, which closes the cluster, not each worker
                # with a traceback
                main = threading.current_thread() is threading.main_thread()
                previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
                try:
                    self.cluster = LocalCluster(n_workers=self.jobs, threads_per_worker=1,
                                                processes=True, dashboard_address=None,
                                                silence_logs=logging.ERROR)
                finally:
                    if main:
                        signal.signal(signal.SIGINT, previous)
                self.client = Client(self.cluster)
        except (OSError, TimeoutError, ValueError, TypeError, MemoryError, RuntimeError) as exc:
            # MemoryError: a service that is not a Dask scheduler (an HTTP server's
            # answer read as a message length)
            self.__exit__()
            where = f"the Dask scheduler at {self.scheduler}" if self.scheduler else \
                "a local Dask cluster"
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise EngineError(f"cannot reach {where} within {DASK_CONNECT_TIMEOUT:g} s: "
                              f"{text} (the address is tcp://HOST:PORT)") from None
        if self.scheduler and not self.client.scheduler_info().get("workers"):
            print(f"coop_study: the Dask scheduler at {self.scheduler} has no workers yet; the "
                  f"study waits for them (start `dask worker {self.scheduler} --nthreads 1`)",
                  file=sys.stderr, flush=True)
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    def describe(self) -> str:
        workers = len(self.client.scheduler_info().get("workers", {})) if self.client else 0
        where = self.scheduler or "a local cluster"
        return f"dask at {where}, {workers} worker{'s' if workers != 1 else ''}"

    def run(self, tasks: Sequence[CaseTask], done: Done) -> None:
        """Submit the cases in runs of :func:`cases_per_task` and call ``done`` with
        each result as its task's come in."""
        from distributed import as_completed
        client = self.client
        workers = len(client.scheduler_info().get("workers", {})) or self.jobs
        size = cases_per_task(len(tasks), workers)
        batches = [tuple(tasks[i:i + size]) for i in range(0, len(tasks), size)]
        futures = {client.submit(run_cases, batch, key=f"coop-study-{batch[0].context.key[:16]}-"
                                                      f"{batch[0].index:07d}", pure=False): batch
                   for batch in batches}
        watch = threading.Event()
        watcher = threading.Thread(target=self._watch_workers, args=(watch,),
                                   name="coop_study_workers", daemon=True)
        watcher.start()
        try:
            for future in as_completed(list(futures)):
                batch = futures[future]
                try:
                    results = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: rows, not fatal
                    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                    results = [error_result(task, f"dask: {type(exc).__name__}: {text}")
                               for task in batch]
                for result in results:
                    done(result)
                future.release()
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise
        finally:
            watch.set()
            watcher.join()

    def _watch_workers(self, stop: threading.Event) -> None:
        """Say so on stderr, once each time, when the cluster has had no worker for
        WORKERLESS_WARNING s (the study waits for one)."""
        since, told = None, False
        while not stop.wait(1.0):
            try:
                workers = self.client.scheduler_info().get("workers", {})
            except Exception:  # noqa: BLE001 - the client closing: nothing to say
                return
            if workers:
                since, told = None, False
                continue
            since = since if since is not None else time.monotonic()
            if not told and time.monotonic() - since >= WORKERLESS_WARNING:
                told = True
                where = self.scheduler or "the local cluster"
                print(f"coop_study: {where} has had no worker for {WORKERLESS_WARNING:g} s; the "
                      f"study waits for one (start `dask worker {where} --nthreads 1`, or "
                      f"Ctrl-C: the finished cases are kept)", file=sys.stderr, flush=True)


def open_engine(kind: str, jobs: int, scheduler: str | None = None):
    """The engine ``kind`` (:data:`ENGINES`), to be used as a context manager."""
    if kind == "local":
        return LocalEngine(jobs)
    if kind == "dask":
        return DaskEngine(scheduler, jobs)
    raise EngineError(f"unknown engine {kind!r}; known: {', '.join(ENGINES)}")


def default_jobs() -> int:
    """Worker processes by default: the machine's cores (at most 256)."""
    return min(max(1, os.cpu_count() or 1), 256)
