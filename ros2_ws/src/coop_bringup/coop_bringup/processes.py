"""Starting worker processes that leave Ctrl-C to their parent, and stopping the node
processes a runner, a benchmark or a test started."""
from __future__ import annotations

import contextlib
import multiprocessing
import signal
import subprocess
import sys
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Iterable, Iterator

__all__ = ["stop_processes", "sigint_blocked", "pool_worker_start", "shutdown_pool", "stop_workers",
           "Stopping"]


@dataclass(frozen=True)
class Stopping:
    """What a command running a pool of workers (``coop_sweep``, ``coop_study``) says
    on Ctrl-C: it lets the ``items`` in flight end, and at a second Ctrl-C stops at
    once, the ones done being ``kept`` (cached, kept)."""

    command: str
    items: str
    kept: str

    def first(self) -> None:
        """Say, once, that the command stops after the items in flight."""
        print(f"{self.command}: stopping once the {self.items} in flight end (Ctrl-C again: "
              f"at once)", file=sys.stderr, flush=True)

    @property
    def again(self) -> str:
        """The line of a second Ctrl-C (:func:`stop_workers`)."""
        return (f"{self.command}: interrupted again: stopped at once, without the {self.items} "
                f"in flight (those done are {self.kept})")


def pool_worker_start() -> None:
    """A pool worker's start: SIGINT ignored (its parent handles Ctrl-C), and SIGKILL
    when the parent dies (Linux), so that a killed study or sweep leaves no workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):   # not Linux: the workers end with their queue
        pass


def stop_workers(message: str) -> None:
    """A second Ctrl-C: ``message`` on stderr, and every worker process of this one
    killed now (a kernel compiling in one could keep it a minute); what they had
    finished is kept (each result file is replaced whole)."""
    print(message, file=sys.stderr, flush=True)
    for child in multiprocessing.active_children():
        child.kill()


def shutdown_pool(pool: Executor, interrupted_again: str | None) -> None:
    """Shut ``pool`` down once its running tasks end (the queued ones are dropped); a
    Ctrl-C meanwhile is raised on, once the pool is down, after :func:`stop_workers`
    with ``interrupted_again`` if that is given (the caller was stopping already)."""
    try:
        pool.shutdown(wait=True, cancel_futures=True)
    except KeyboardInterrupt:
        if interrupted_again is not None:
            stop_workers(interrupted_again)
        pool.shutdown(wait=True, cancel_futures=True)
        raise


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in the calling thread while the block runs: processes started in it
    inherit the mask and never see a Ctrl-C at the terminal (their parent stops them,
    without a traceback from each); a Ctrl-C meanwhile reaches the caller afterwards."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def stop_processes(processes: Iterable[subprocess.Popen], timeout: float = 10.0,
                   signum: int = signal.SIGINT) -> None:
    """Send ``signum`` to each process still running (SIGINT: the nodes' clean
    shutdown), then SIGKILL those not gone after ``timeout`` seconds, and reap them."""
    processes = list(processes)
    for process in processes:
        if process.poll() is None:
            process.send_signal(signum)
    for process in processes:
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)
