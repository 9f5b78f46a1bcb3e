"""Scheduling priority of a worker process: the heavy side jobs yield the CPU to the live path."""

from __future__ import annotations

import contextlib
import os


def lower_priority(nice: int) -> None:
    """Set every thread of this process to niceness `nice` (never higher priority than now).

    On Linux a niceness belongs to a thread: setpriority(PRIO_PROCESS, 0) changes the calling
    thread only, so threads already started (numpy's BLAS pool) are set one by one; threads
    started later inherit it."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no procfs: the calling thread, which later threads inherit from
        tids = [0]
    for tid in tids:
        with contextlib.suppress(OSError):  # the thread ended meanwhile
            os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))
