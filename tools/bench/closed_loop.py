"""In-process closed loop (plant + supervisor over the DBC at 2 ms): real-time factor of a start."""

from __future__ import annotations

import argparse
import time
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", default="proposed", help="start method to time (default proposed)")
    p.add_argument("--duration-s", type=float, default=4.0, help="simulated seconds per run (default 4)")
    p.add_argument("--repeats", type=int, default=3, help="runs; the best is reported (default 3)")
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="one more run with a timer around each part (plant step, receive paths, supervisor tick, its crank "
        "Kalman filter and ESS logic, recorder); the timers add their own overhead",
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    from sim.cli import run_start

    run_start(args.method, duration_s=0.2)  # warm-up: numba cache load, imports
    from ess.progress import Progress

    walls = []
    bar = Progress(args.repeats, "ess bench closed-loop", lines=True, unit="runs")  # a line every 5 s off a terminal
    for i in range(args.repeats):
        t0 = time.perf_counter()
        run_start(args.method, duration_s=args.duration_s, seed=i)
        walls.append(time.perf_counter() - t0)
        bar.update(i + 1)
    bar.close()
    best = min(walls)
    extra: dict[str, Any] = {}
    if args.breakdown:
        extra["breakdown_us_per_period"] = _breakdown(args.method, args.duration_s)
    return {
        "method": args.method,
        "control_period_s": 0.002,
        "simulated_s": args.duration_s,
        "wall_s": walls,
        "real_time_factor": args.duration_s / best,
        "target_real_time_factor": 20.0,
        "note": "best of repeats; every frame is encoded, CRC-checked and decoded through the DBC codec",
        **extra,
    }


def _breakdown(method: str, duration_s: float) -> dict[str, float]:
    """Wall time per control period of each part, from timers wrapped around the calls for one run."""
    import sim.loop as cl
    from plant_sim.node import PlantNode
    from supervisor.stop_start.controller import EssController
    from supervisor.estimation import CrankKalman
    from supervisor.node import SupervisorNode
    from sim.cli import run_start

    acc: dict[str, float] = {}
    parts = {
        "plant node step (physics, sensors, frames)": (PlantNode, "step"),
        "plant node receive": (PlantNode, "on_frame"),
        "supervisor receive (incl. SoC EKF)": (SupervisorNode, "on_frame"),
        "supervisor tick (all decisions and the command frame)": (SupervisorNode, "tick"),
        "  of which crank Kalman filter": (CrankKalman, "update"),
        "  of which ESS logic": (EssController, "update"),
    }
    saved = [(cls, name, getattr(cls, name)) for cls, name in parts.values()]
    saved_record = cl._record

    def timed(label: str, f: Any) -> Any:
        def g(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0

        return g

    try:
        for label, (cls, name) in parts.items():
            setattr(cls, name, timed(label, getattr(cls, name)))
        cl._record = timed("recorder", saved_record)
        t0 = time.perf_counter()
        run_start(method, duration_s=duration_s)
        wall = time.perf_counter() - t0
    finally:
        for cls, name, f in saved:
            setattr(cls, name, f)
        cl._record = saved_record
    periods = round(duration_s / 0.002)
    out = {k: 1e6 * acc.get(k, 0.0) / periods for k in (*parts, "recorder")}  # averaged over every period
    out["whole run with the timers"] = 1e6 * wall / periods
    return out
