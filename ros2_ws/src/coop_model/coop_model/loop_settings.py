"""Loop settings of a node process, as ros2_control's controller manager has them
(ROS-free, Linux): ``thread_priority`` (SCHED_FIFO for the spinning thread),
``lock_memory`` (mlockall) and ``cpu_affinity`` (the cores the spinning thread may run on).

:func:`apply_loop_settings` applies them to the **calling thread** (the one that will
spin the executor; ``lock_memory`` is process-wide by nature) and returns one warning
line per setting the system does not permit, naming the setting, the errno and how to
permit it; the process then runs on without it.  Bad values (a priority outside 0..99,
a core this machine does not have) are the schema's to refuse at start
(:mod:`coop_model.schema`, through :func:`parse_cpu_list` and :func:`machine_cpus`).

Which threads get the priority.  On Linux ``sched_setscheduler(0, ...)`` and
``sched_setaffinity(0, ...)`` act on the calling thread only.  Threads that exist
already keep the default policy and every core: DDS's threads (``dds.*``, started with
the node's participant), which only hand messages to the executor.  A thread started
*afterwards* by the spinning thread inherits both, by design: rclpy's events executor
starts its timer thread (which wakes the loop at each timer's deadline, in a blocking
wait) at the first ``spin_once``, so a timer-driven loop (the simulator's 1 kHz tick) is
real-time from the deadline to the callback, as ros2_control's update thread is.

Why this is safe at real-time priority: the spinning thread waits in
``executor.spin_once(timeout)`` (:func:`coop_ros.runtime.spin_until`), a wait on a
condition variable that sleeps in the kernel until an event or the timeout, never a
poll; so does the timer thread.  The kernel's RT throttling (``sched_rt_runtime_us``,
950000 of 1000000 here) would otherwise leave every other task 5 % of that core.
"""
from __future__ import annotations

import ctypes
import errno
import os
import platform
import resource
import threading
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

__all__ = ["LoopSettings", "apply_loop_settings", "parse_cpu_list", "format_cpu_list",
           "machine_cpus", "locked_memory_kb", "describe_thread", "PRIORITY_MAX"]

#: SCHED_FIFO's priority range on Linux is 1..99; 0 means: keep the default policy
PRIORITY_MAX = 99
#: mlockall flags (asm-generic; powerpc, sparc and alpha number them otherwise)
_MCL = {"ppc": (0x2000, 0x4000), "sparc": (0x2000, 0x4000), "alpha": (8192, 16384)}


def parse_cpu_list(text: str) -> list[int]:
    """The cores of a Linux CPU list (``"0"``, ``"0,1"``, ``"0-3,6"``; ``""``: none),
    sorted and each once; ValueError naming what is wrong."""
    if not isinstance(text, str):
        raise ValueError(f"a CPU list is a string such as '0' or '0,1' or '0-3', got {text!r}")
    cores: set[int] = set()
    for item in (part.strip() for part in text.split(",")) if text.strip() else ():
        low, dash, high = item.partition("-")
        if not (low.strip().isdigit() and (not dash or high.strip().isdigit())):
            raise ValueError(f"{item!r} is not a core number or a range a-b")
        first, last = int(low), int(high) if dash else int(low)
        if last < first:
            raise ValueError(f"range {item!r} runs backwards")
        cores.update(range(first, last + 1))
    return sorted(cores)


def format_cpu_list(cores: Iterable[int]) -> str:
    """``[0, 1, 2, 5]`` as ``"0-2,5"``."""
    items, run = [], []
    for core in sorted(set(cores)):
        if run and core == run[-1] + 1:
            run.append(core)
            continue
        if run:
            items.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [core]
    if run:
        items.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(items)


def machine_cpus() -> list[int]:
    """The cores of this machine that are online (``/sys/devices/system/cpu/online``,
    else ``0 .. os.cpu_count() - 1``)."""
    try:
        with open("/sys/devices/system/cpu/online") as online:
            return parse_cpu_list(online.read().strip())
    except (OSError, ValueError):
        return list(range(os.cpu_count() or 1))


@dataclass(frozen=True)
class LoopSettings:
    """The three settings of a node's section (``thread_priority``, ``lock_memory``,
    ``cpu_affinity``); the defaults change nothing."""

    thread_priority: int = 0
    lock_memory: bool = False
    cpu_affinity: tuple[int, ...] = ()

    NAMES = ("thread_priority", "lock_memory", "cpu_affinity")

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> "LoopSettings":
        """From a node's (validated) parameter values; ``cpu_affinity`` a CPU list."""
        return cls(int(values.get("thread_priority", 0)), bool(values.get("lock_memory", False)),
                   tuple(parse_cpu_list(values.get("cpu_affinity", "") or "")))

    @property
    def requested(self) -> bool:
        """Whether any setting asks for a change."""
        return self.thread_priority > 0 or self.lock_memory or bool(self.cpu_affinity)

    @classmethod
    def merged(cls, nodes: Mapping[str, "LoopSettings"]) -> "LoopSettings":
        """The settings of one thread spinning several nodes (``coop_host``): the highest
        ``thread_priority``, ``lock_memory`` if any node asks for it, and the one
        ``cpu_affinity`` the nodes that set one agree on (different cores: ValueError
        naming them)."""
        cores = {name: s.cpu_affinity for name, s in nodes.items() if s.cpu_affinity}
        if len(set(cores.values())) > 1:
            asked = ", ".join(f"{name} {format_cpu_list(c)!r}" for name, c in cores.items())
            raise ValueError(f"cpu_affinity differs between nodes spun by one thread ({asked}): "
                             f"give them the same cores, or set it on one of them")
        return cls(max((s.thread_priority for s in nodes.values()), default=0),
                   any(s.lock_memory for s in nodes.values()),
                   next(iter(cores.values()), ()))

    def apply(self) -> list[str]:
        """:func:`apply_loop_settings` of these settings, on the calling thread."""
        return apply_loop_settings(self.thread_priority, self.lock_memory, list(self.cpu_affinity))


def _errno_name(exc: OSError) -> str:
    return errno.errorcode.get(exc.errno or 0, str(exc.errno))


def _limit(which: int, unit: int = 1, suffix: str = "") -> str:
    soft, _ = resource.getrlimit(which)
    return "unlimited" if soft == resource.RLIM_INFINITY else f"{soft // unit}{suffix}"


def _vm_kb(field: str, pid: int | str = "self") -> int:
    """A ``Vm*`` field of /proc/PID/status, in kB (0 if unreadable)."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def locked_memory_kb(pid: int | str = "self") -> int:
    """A process's locked memory (``VmLck`` of /proc/PID/status; default this one), in kB."""
    return _vm_kb("VmLck", pid)


def _set_priority(priority: int) -> str | None:
    label = f"thread_priority {priority}"
    if not hasattr(os, "sched_setscheduler"):
        return f"{label}: not supported on {platform.system()}; running at normal priority"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        if exc.errno == errno.EPERM:
            return (f"{label}: not permitted (EPERM; rtprio limit {_limit(resource.RLIMIT_RTPRIO)}): "
                    f"run as root or grant CAP_SYS_NICE / rtprio {priority} in "
                    f"/etc/security/limits.conf (in a container also real-time runtime for its "
                    f"cgroup, cpu.rt_runtime_us); running at normal priority")
        return f"{label}: refused ({_errno_name(exc)}: {exc.strerror}); running at normal priority"
    return None


def _lock_memory() -> str | None:
    label = "lock_memory"
    current, future = next((flags for arch, flags in _MCL.items()
                            if platform.machine().lower().startswith(arch)), (1, 2))
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        mlockall = libc.mlockall
    except (OSError, AttributeError):
        return f"{label}: mlockall is not available on {platform.system()}; memory stays unlocked"
    if mlockall(ctypes.c_int(current | future)) == 0:
        return None
    code = ctypes.get_errno()
    how = (f"run as root or grant CAP_IPC_LOCK / memlock unlimited in /etc/security/limits.conf "
           f"(ulimit -l); memory stays unlocked")
    if code in (errno.EPERM, errno.ENOMEM):
        size = _vm_kb("VmSize") // 1024
        return (f"{label}: not permitted ({errno.errorcode[code]}: the process maps {size} MB, its "
                f"memlock limit is {_limit(resource.RLIMIT_MEMLOCK, 1024, ' kB')}): {how}")
    return f"{label}: refused ({errno.errorcode.get(code, code)}: {os.strerror(code)}): {how}"


def _set_affinity(cores: list[int]) -> str | None:
    wanted = format_cpu_list(cores)
    label = f"cpu_affinity {wanted}"
    if not hasattr(os, "sched_setaffinity"):
        return f"{label}: not supported on {platform.system()}; running on any core"
    before = format_cpu_list(os.sched_getaffinity(0))
    try:
        os.sched_setaffinity(0, cores)
    except OSError as exc:
        why = ("none of these cores is online and allowed to this process (its cpuset)"
               if exc.errno == errno.EINVAL else exc.strerror)
        return f"{label}: refused ({_errno_name(exc)}: {why}); running on cores {before}"
    got = format_cpu_list(os.sched_getaffinity(0))
    if got != wanted:       # a cpuset narrows the mask without an error
        return f"{label}: the process's cpuset allows only cores {got} of these; running on {got}"
    return None


def apply_loop_settings(thread_priority: int, lock_memory: bool, cpu_affinity: list[int]) -> list[str]:
    """Apply the settings to the calling thread (module docstring); one warning line per
    setting not permitted (the others are applied all the same).

    ``thread_priority`` > 0: SCHED_FIFO at that priority (0 keeps the default policy);
    ``lock_memory``: mlockall(MCL_CURRENT | MCL_FUTURE); ``cpu_affinity``: the cores the
    thread may run on (empty: unchanged).  A priority outside 0..99 is a ValueError.
    """
    if isinstance(thread_priority, bool) or not isinstance(thread_priority, int) \
            or not 0 <= thread_priority <= PRIORITY_MAX:
        raise ValueError(f"thread_priority must be an integer in [0, {PRIORITY_MAX}], got {thread_priority!r}")
    warnings = []
    if cpu_affinity:
        warnings.append(_set_affinity(sorted(set(int(c) for c in cpu_affinity))))
    if lock_memory:
        warnings.append(_lock_memory())
    if thread_priority > 0:
        warnings.append(_set_priority(thread_priority))
    return [w for w in warnings if w]


_POLICIES = {getattr(os, name): name for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR",
                                                  "SCHED_BATCH", "SCHED_IDLE") if hasattr(os, name)}


def describe_thread(tid: int | None = None) -> str:
    """The scheduling of thread ``tid`` (any thread of this machine, default the calling
    one) and its process's locked memory, in one phrase: ``SCHED_FIFO 50, cores 0, 966 MB
    locked``."""
    tid = threading.get_native_id() if tid is None else tid
    try:
        policy = os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
        text = _POLICIES.get(policy, f"policy {policy}")
        if policy in (getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_RR", -1)):
            text += f" {os.sched_getparam(tid).sched_priority}"
        text += f", cores {format_cpu_list(os.sched_getaffinity(tid))}"
    except (AttributeError, OSError):
        text = "scheduling unknown"
    return f"{text}, {locked_memory_kb(tid) // 1024} MB locked"
