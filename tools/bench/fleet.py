"""Fleet runs on Dask: machine-hours per core-hour, per-task overhead, parallel efficiency (1 and 2 workers).

The same runs (an idle-heavy study: ``--runs`` runs of ``--run-s`` simulated seconds, each
ESS on and ESS off) are done serially in this process and as Dask tasks on a real scheduler
(a LocalCluster of single-threaded worker processes on 127.0.0.1, TCP between them) with 1
and with 2 workers, interleaved: serial, 1 worker, 2 workers, serial again, so that the
serial reference is taken in the same minutes as the parallel runs (the machine is shared).

* ``machine_hours_per_core_hour`` = simulated ESS-on machine-hours / (wall x workers) on 2
  workers (each run also simulates its ESS-off twin: the fuel reference).
* ``per_task_overhead_s`` = (wall on 1 worker - serial wall) / runs: scheduling,
  serialisation, the Parquet write, per task; ``per_task_cpu_overhead_s`` the same in CPU
  seconds of the worker process (its Dask threads included) against the serial pass's.
* ``parallel_efficiency_2`` = serial wall / (2 x wall on 2 workers), serial = the mean of the
  two serial passes; the cluster start and the workers' warm-up are outside the timed part.
* ``cpu_share_of_wall_2`` = the tasks' CPU seconds on the 2 workers / (2 x wall): how much of
  the two cores the tasks got - below 1 on a machine shared with other work (then the
  efficiency above measures the sharing, not Dask); ``serial_cpu_s`` against
  ``task_cpu_s_on_workers`` shows the CPU the tasks cost in and out of Dask.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    # 12 tasks of 200 s: on 2 workers the last task's tail (one worker idle while the other
    # finishes) is a smaller share of the pass than with 8 tasks of 300 s, for the same work
    p.add_argument("--runs", type=int, default=12, help="runs per pass (default 12)")
    p.add_argument("--run-s", type=float, default=200.0, help="simulated seconds per run (default 200)")
    p.add_argument("--scenario", default="idle-heavy", help="scenario (default idle-heavy)")


def _study(tmp: Path, args: argparse.Namespace, tag: str) -> Path:
    f = tmp / f"bench-{tag}.toml"
    f.write_text(
        f'[study]\nname = "bench-{tag}"\nscenarios = ["{args.scenario}"]\nmachines_per_cell = {args.runs}\n'
        f"hours_per_machine = {args.run_s / 3600.0!r}\nrun_duration_s = {args.run_s!r}\nseed = 11\nbatch_runs = 1\n"
        "[population]\nbattery_capacity_factor = {uniform = [0.7, 1.0]}\nambient_temp_C = [0.0, 20.0, 30.0]\n"
    )
    return f


def _parallel(study: Any, out: Path, n: int) -> tuple[float, float, int]:
    from fleet.runner import open_client, run_study

    t0 = time.perf_counter()
    client = open_client(workers=n, dashboard=False)
    try:
        from fleet.runner import WarmPlant

        client.register_plugin(WarmPlant(), name=WarmPlant.name)  # warm before the clock starts
        start_s = time.perf_counter() - t0
        r = run_study(study, out, client=client, progress=None)
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
    return r.wall_s, start_s, r.rows_written


def run(args: argparse.Namespace) -> dict[str, Any]:
    from fleet.study import code_version, expand_runs, load_study
    from fleet.task import run_one, warm_up

    tmp = Path(tempfile.mkdtemp(prefix="ess-bench-fleet-"))
    study = load_study(_study(tmp, args, "a"))
    specs = expand_runs(study, code_version())
    warm_up()
    load0 = os.getloadavg()

    def serial() -> tuple[float, float]:
        t0, c0 = time.perf_counter(), time.process_time()
        for s in specs:
            run_one(s)
        return time.perf_counter() - t0, time.process_time() - c0

    from ess.progress import Progress

    bar = Progress(4, "ess bench fleet (serial, 1 worker, 2 workers, serial)", lines=True, every_s=0.0, unit="passes")
    (s1, c1) = serial()
    bar.update(1)
    w1, start1, n1 = _parallel(study, tmp / "w1", 1)
    bar.update(2)
    w2, start2, n2 = _parallel(study, tmp / "w2", 2)
    bar.update(3)
    (s2, c2) = serial()
    bar.close()
    ser = 0.5 * (s1 + s2)
    from fleet.store import Store

    task_cpu = {n: sum(r["cpu_s"] for r in Store(tmp / f"w{n}").rows()) for n in (1, 2)}
    hours = sum(s.inputs["duration_s"] for s in specs) / 3600.0
    return {
        "scenario": args.scenario,
        "runs": len(specs),
        "simulated_s_per_run": args.run_s,
        "machine_hours": hours,
        "serial_wall_s": [s1, s2],
        "workers_1_wall_s": w1,
        "workers_2_wall_s": w2,
        "cluster_start_and_warm_s": {"1": start1, "2": start2},
        "rows_written": {"1": n1, "2": n2},
        "machine_hours_per_core_hour_serial": hours / (ser / 3600.0),
        "machine_hours_per_core_hour": hours / (2 * w2 / 3600.0),
        "per_task_overhead_s": (w1 - ser) / len(specs),
        "per_task_cpu_overhead_s": (task_cpu[1] - 0.5 * (c1 + c2)) / len(specs),
        "parallel_efficiency_1": ser / w1,
        "parallel_efficiency_2": ser / (2 * w2),
        "serial_cpu_s": [c1, c2],
        "task_cpu_s_on_workers": {"1": task_cpu[1], "2": task_cpu[2]},
        "cpu_share_of_wall_2": task_cpu[2] / (2 * w2),
        "load_average_before_1_5_15min": load0,
        "load_average_after_1_5_15min": os.getloadavg(),
        "target": "parallel_efficiency_2 >= 0.90",
    }
