"""``ess fleet run``: the study's runs as Dask tasks, rows appended to the store as tasks complete.

Cluster
    By default an embedded :class:`distributed.LocalCluster` with one single-threaded worker
    process per core (``--workers N`` to change), listening on 127.0.0.1 only;
    ``--scheduler tcp://HOST:PORT`` uses an existing cluster instead (``dask scheduler`` with
    ``dask worker`` processes, dask-jobqueue, Kubernetes: README "Fleet studies").  The
    workers must have this project installed (the same code version: every row carries it).

Warm-up and the numba cache
    :class:`WarmPlant` (a worker plugin) builds and runs a 2-s closed loop once when a worker
    starts, so the compiled plant core is loaded before the first task.  The plant's numba
    functions are compiled with ``cache=True``: the machine code lives in
    ``plant_sim/__pycache__`` and ``plant_sim/core/__pycache__`` (or ``NUMBA_CACHE_DIR``),
    invalidated by :mod:`plant_sim._jitcache` when a core source changes.  Workers that share
    the checkout share that cache and only load it; a worker on a fresh node (or with a
    read-only checkout and no ``NUMBA_CACHE_DIR``) compiles once, in the warm-up, never in a task.

Exactly once
    Each task's result goes to the store only from here (the client), once per task key, when
    the task completes.  A worker that dies takes its running task with it; the scheduler
    reruns the task on another worker (``allowed-failures``, default 3) and only that rerun's
    rows arrive, so no row is lost or written twice.  A rerun of the study skips every run
    whose ``run_id`` is already stored.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import dask
from distributed import WorkerPlugin

from fleet.store import Store
from fleet.study import RunSpec, Study, code_version, expand_runs
from fleet.task import run_batch, warm_up

log = logging.getLogger(__name__)

__all__ = ["WarmPlant", "run_study", "StudyResult", "open_client", "batches", "WORKER_CONFIG"]

#: Dask settings of the embedded cluster (scheduler, nannies, workers): no statistical profiler
#: (it samples every thread's stack every 10 ms), no GIL monitor, and the event-loop tick, system
#: monitor and memory monitor at a slower pace. A simulation task holds the GIL, so every wake-up of
#: a worker's other threads takes the GIL from it; with Dask's defaults the worker's other threads
#: used ~12 % of the task's CPU again (~7 % without the profiler). The dashboard still works, without
#: its profile page. An existing cluster's processes take these from their own environment
#: (DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False ...; README "Fleet studies").
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "500ms",
}


_WARM = False  # this process has run warm_up (WarmPlant.setup)


class WarmPlant(WorkerPlugin):
    """Dask worker plugin: compile or load the plant once per worker process, before any task.

    Once per process: registering the plugin again (every ``run_study`` on the same client
    does) makes Dask run ``setup`` again, and a second warm-up would sit inside the study's
    time on every worker."""

    name = "ess-fleet-warm-plant"

    def setup(self, worker: Any) -> None:  # noqa: ARG002
        global _WARM
        if _WARM:
            return
        s = warm_up()
        _WARM = True
        log.info("ess fleet: worker warm in %.1f s", s)

    def teardown(self, worker: Any) -> None:  # noqa: ARG002
        return None


@dataclass
class StudyResult:
    total_runs: int
    skipped: int
    ran: int
    rows_written: int
    wall_s: float
    dashboard: str | None
    workers: int


def batches(specs: list[RunSpec], n: int) -> list[list[RunSpec]]:
    return [specs[i : i + n] for i in range(0, len(specs), n)]


def open_client(scheduler: str | None = None, workers: int | None = None, dashboard: bool = True):  # noqa: ANN201
    """A Dask client: on ``scheduler``, or on an embedded LocalCluster (loopback only)."""
    from distributed import Client, LocalCluster

    if not logging.getLogger().isEnabledFor(logging.DEBUG):  # Dask's INFO lines would bury the progress bar
        logging.getLogger("distributed").setLevel(logging.WARNING)
    if scheduler:
        return Client(scheduler, timeout="30s")
    n = workers or os.cpu_count() or 1
    with dask.config.set(WORKER_CONFIG):  # the Nanny hands the config to its worker process
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0" if dashboard else None,
            silence_logs=logging.ERROR,
        )
    return Client(cluster)


class _Progress:
    def __init__(self, total: int, stream: TextIO | None) -> None:
        self.total, self.n, self.t0, self.stream = total, 0, time.perf_counter(), stream
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def add(self, k: int) -> None:
        self.n += k
        if self.stream is None:
            return
        el = time.perf_counter() - self.t0
        rate = self.n / el if el > 0 else 0.0
        eta = (self.total - self.n) / rate if rate > 0 else float("nan")
        width = 30
        done = int(width * self.n / max(self.total, 1))
        line = f"[{'#' * done}{'.' * (width - done)}] {self.n}/{self.total} runs, {rate * 60:.1f} runs/min, eta {eta:.0f} s"
        if self.tty:
            self.stream.write("\r" + line + ("\n" if self.n >= self.total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def run_study(
    study: Study,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    dashboard: bool = True,
    progress: TextIO | None = sys.stderr,
    calibrations: tuple[dict[str, Any], ...] | None = None,
    client: Any = None,
) -> StudyResult:
    """Run every run of ``study`` not yet in the store at ``out``; returns the counts."""
    from distributed import as_completed

    store = Store(out)
    version = code_version()
    specs = expand_runs(study, version, calibrations)
    done = store.finished_ids()
    todo = [s for s in specs if s.run_id not in done]
    skipped = len(specs) - len(todo)
    t0 = time.perf_counter()
    if not todo:
        if progress is not None:
            progress.write(f"ess fleet: all {len(specs)} runs of {study.name} already in {store.rows_dir}\n")
        return StudyResult(len(specs), skipped, 0, 0, 0.0, None, 0)
    own = client is None
    client = client or open_client(scheduler, workers, dashboard)
    try:
        link = client.dashboard_link if dashboard else None
        client.register_plugin(WarmPlant(), name=WarmPlant.name)
        n_workers = len(client.scheduler_info().get("workers", {}))
        if progress is not None:
            progress.write(
                f"ess fleet: {study.name}: {len(todo)} runs to do ({skipped} already stored) on {n_workers} workers"
                f" of {client.scheduler.address}; dashboard: {link or 'off'}\n"
            )
        futs = [
            client.submit(run_batch, b, key=f"fleet-run-{b[0].run_id}-{len(b)}", pure=False)
            for b in batches(todo, study.batch_runs)
        ]
        bar = _Progress(len(todo), progress)
        written = 0
        for fut in as_completed(futs):
            rows = fut.result()
            store.append(rows)
            written += len(rows)
            bar.add(len(rows))
            fut.release()
    finally:
        if own:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
    return StudyResult(len(specs), skipped, len(todo), written, time.perf_counter() - t0, link, n_workers)
