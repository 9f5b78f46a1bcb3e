"""Scheduling priority of a worker process: the heavy side jobs yield the CPU to the live path."""

from __future__ import annotations

import contextlib
import os

MAX_NICE = 19


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no procfs: the calling thread, which later threads inherit from
        return [0]


def lower_priority(increment: int) -> None:
    """Make every thread of this process `increment` nicer than the calling thread is (at most
    MAX_NICE). On Linux a niceness belongs to a thread: setpriority(PRIO_PROCESS, 0) changes the
    calling one only, so threads already started (numpy's BLAS pool) are set one by one; later
    ones inherit it. A refusal (a seccomp filter) is not raised here: niceness() tells."""
    target = min(MAX_NICE, os.getpriority(os.PRIO_PROCESS, 0) + increment)
    for tid in _threads():
        with contextlib.suppress(OSError):  # refused, or the thread ended meanwhile
            os.setpriority(os.PRIO_PROCESS, tid, max(target, os.getpriority(os.PRIO_PROCESS, tid)))


def niceness() -> int:
    """The lowest niceness among this process's threads: the priority it competes with."""
    values = []
    for tid in _threads():
        with contextlib.suppress(OSError):
            values.append(os.getpriority(os.PRIO_PROCESS, tid))
    return min(values, default=os.getpriority(os.PRIO_PROCESS, 0))
