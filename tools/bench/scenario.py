"""Duty-cycle scenario on the in-process closed loop (ESS on): wall time, real-time factor and the simulated figures."""

from __future__ import annotations

import argparse
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="idle-heavy", help="scenario name or TOML path (default idle-heavy, 1 h)")
    p.add_argument("--duration-s", type=float, default=None, help="simulate only this much (default: the whole scenario)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from plant_sim.operator import load_scenario
    from sim.cli import scenario_path
    from sim.report import run_metrics
    from sim.scenario import run_scenario

    from ess.progress import Progress

    sc = load_scenario(scenario_path(args.scenario))
    total = args.duration_s if args.duration_s is not None else sc.duration_s
    bar = Progress(total, f"ess bench scenario {sc.name}", lines=True, unit="s simulated")  # a line every 5 s off a terminal
    r = run_scenario(sc, ess_enabled=True, duration_s=args.duration_s, progress=bar.update)
    bar.close()
    simulated = float(r.series["t_s"][-1])
    m = run_metrics(r.series)  # the simulated figures: a speed change must leave them as they are
    return {
        "scenario": sc.name,
        "simulated_s": simulated,
        "wall_s": r.wall_s,
        "real_time_factor": simulated / r.wall_s,
        "fine_steps_2ms": r.fine_steps,
        "coarse_steps": r.coarse_steps,
        "stops": m["stops"],
        "restarts": m["restarts"],
        "fuel_L": m["fuel_L"],
        "battery_voltage_min_V": m["battery_voltage_min_V"],
        "restart_latency_p50_s": m["restart_latency_p50_s"],
        "target": "1 h simulated in <= 60 s wall (real-time factor >= 60)",
    }
