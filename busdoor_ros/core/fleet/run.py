"""Run the fleet: one Dask task per recording not yet in the store; each result is committed to
the store as it arrives (so a killed run keeps them), failures with their reason."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field

from busdoor_ros.core.fleet.layout import FleetEntry
from busdoor_ros.core.fleet.store import FleetStore
from busdoor_ros.core.fleet.tasks import TaskOptions, TaskResult, analyze_entry


@dataclass
class RunSummary:
    total: int  # recordings in the layout
    already: int  # skipped: already in the store (rows or recorded failure)
    analysed: int = 0
    failed: dict[str, str] = field(default_factory=dict)  # key -> reason, this run
    workers: int = 0
    wall_s: float = 0.0  # whole run, cluster start included
    startup_s: float = 0.0  # until the cluster's workers were up
    per_bus: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def rate_per_s(self) -> float:
        done = self.analysed + len(self.failed)
        return done / self.wall_s if self.wall_s > 0 else 0.0


def pending(entries: list[FleetEntry], store: FleetStore, retry_failed: bool) -> list[FleetEntry]:
    done = store.analysed() | (set() if retry_failed else set(store.failed()))
    return [e for e in entries if e.key not in done]


def run_fleet(
    entries: list[FleetEntry],
    store: FleetStore,
    options: TaskOptions,
    scheduler: str | None = None,
    workers: int = 0,
    retry_failed: bool = False,
    progress: bool = True,
) -> RunSummary:
    """Analyse the pending entries on Dask (LocalCluster of `workers` processes, 0 = one per
    core, unless `scheduler` names a running scheduler) and commit each result as it arrives."""
    todo = pending(entries, store, retry_failed)
    summary = RunSummary(total=len(entries), already=len(entries) - len(todo))
    for e in entries:
        bus = summary.per_bus.setdefault(e.bus, {"recordings": 0, "new": 0, "failed": 0})
        bus["recordings"] += 1
    t0 = time.perf_counter()
    if todo:
        with _client(scheduler, workers) as client:
            summary.workers = len(client.scheduler_info().get("workers", {}))
            summary.startup_s = time.perf_counter() - t0
            _collect(client, todo, store, options, summary, progress)
    summary.wall_s = time.perf_counter() - t0
    return summary


def _collect(client, todo, store, options, summary, progress) -> None:
    """Commit results as they arrive, all those finished since the last commit in one
    transaction (group commit: a commit costs a WAL sync, 60-250 ms on a busy disk, which one
    commit per recording turned into the bottleneck of the whole run)."""
    from distributed import as_completed  # dask: seconds of imports, only for a fleet run
    from tqdm import tqdm

    futures = client.map(analyze_entry, todo, options=options, pure=False)
    entry_of = {f.key: e for f, e in zip(futures, todo, strict=True)}
    bar = tqdm(total=len(todo), unit="rec", desc="fleet analyze", file=sys.stderr,
               disable=not progress, mininterval=0.5)
    try:
        for batch in as_completed(futures).batches():
            results = [_result(f, entry_of[f.key]) for f in batch]
            store.add_results(results)
            for future, result in zip(batch, results, strict=True):
                _count(result, summary)
                future.release()
            bar.update(len(batch))
            bar.set_postfix(failed=len(summary.failed), refresh=False)
    finally:
        bar.close()


def _result(future, entry: FleetEntry) -> TaskResult:
    try:
        return future.result()
    except Exception as exc:  # the task itself died (worker killed, out of memory ...)
        return TaskResult(entry.key, entry.bus, str(entry.path),
                          error=f"{entry.path}: task failed: {type(exc).__name__}: {exc}")


def _count(result: TaskResult, summary: RunSummary) -> None:
    bus = summary.per_bus[result.bus]
    if result.error is None:
        summary.analysed += 1
        bus["new"] += 1
    else:
        summary.failed[result.key] = result.error
        bus["failed"] += 1


class _client:
    """A dask.distributed Client: to `scheduler`, or to a LocalCluster of its own (no
    dashboard, so parallel runs on one machine do not fight over a port)."""

    def __init__(self, scheduler: str | None, workers: int) -> None:
        self.scheduler, self.workers, self.cluster = scheduler, workers, None

    def __enter__(self):
        from distributed import Client, LocalCluster  # dask: as in run_fleet

        if self.scheduler:
            self.client = Client(self.scheduler)
        else:
            import dask

            # No statistical profiler in our workers: its 10 ms stack sampling cost 20-30 % of
            # a task on a busy 2-core machine (16.9 -> 12.3 s for 40 recordings, same run).
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                self.cluster = LocalCluster(
                    n_workers=self.workers or os.cpu_count() or 1, threads_per_worker=1,
                    processes=True, dashboard_address=None, silence_logs=40,
                )
            self.client = Client(self.cluster)
        return self.client

    def __exit__(self, *exc) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
