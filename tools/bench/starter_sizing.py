"""Sizes the ESS starter's peak torque from the physics: restarts from every stop of a run-down sweep.

For each condition (warm: coolant 85 degC, 25 degC ambient; cold: coolant at the ESS stop
minimum of config/ess.toml, -10 degC ambient), ``--count`` seeded run-downs from 850-950 rpm
at random crank angles (plant_sim.stops.sweep_rundowns) stop where the compression and the
leak-down of eq. (27a) leave them; from each stop, 0.5 s after standstill (the most charge
still trapped), the ESS motor cranks in the supervisor's order (solenoid, mesh, then torque)
at each peak torque of ``--torques``.  The smallest peak that brings every stop to the handover
speed (``idle_speed_min_rpm``) within ``crank_time_max_s`` is reported per condition; the
default is that times ``--margin``, rounded up to a whole N m, and its restart latency, peak
battery current and lowest battery voltage are given next to the configured value's.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--count", type=int, default=300, help="run-downs per condition (default 300)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torques", type=float, nargs="+", default=[2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 16.0, 20.0],
                        help="ESS motor peak torques to try [N m at the motor]")
    parser.add_argument("--margin", type=float, default=2.0, help="default = margin x the smallest peak that restarts every stop")


def _stats(recs: list[Any]) -> dict[str, float]:
    ok = [r for r in recs if r.restarted]
    lat = np.array([r.time_to_speed_s for r in ok])
    return {
        "restarted": len(ok),
        "of": len(recs),
        "latency_median_s": round(float(np.median(lat)), 3) if ok else None,  # JSON has no NaN
        "latency_max_s": round(float(np.max(lat)), 3) if ok else None,
        "peak_battery_current_A": round(max(r.peak_battery_current_A for r in recs), 1),
        "min_battery_voltage_V": round(min(r.min_battery_voltage_V for r in recs), 2),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    from ess import paths
    from plant_sim.params import load_plant_params
    from plant_sim.stops import restart, sweep_rundowns
    from supervisor.ess_params import load_ess_params

    t0 = time.perf_counter()
    params = load_plant_params()
    ess = load_ess_params(paths.config_file("ess"))
    target = ess.engine.idle_speed_min_rpm
    crank_s = ess.starter.crank_time_max_s
    conditions = {
        "warm": {"coolant_C": 85.0, "ambient_C": 25.0},
        "cold": {"coolant_C": ess.stop.coolant_stop_min_C, "ambient_C": -10.0},
    }
    torques = sorted(args.torques)
    out: dict[str, Any] = {"count": args.count, "seed": args.seed, "handover_rpm": target, "crank_time_max_s": crank_s,
                           "conditions": {}}
    smallest = {}
    from ess.progress import Progress

    bar = Progress(len(conditions) * (1 + len(torques)), "ess bench starter-sizing", lines=True, every_s=0.0, unit="sweeps")
    done = 0
    for name, cond in conditions.items():
        stops = sweep_rundowns(params, args.count, seed=args.seed, **cond)
        done += 1
        bar.update(done)
        recs = [s for s, _ in stops]
        before = np.array([r.stop_before_tdc_deg for r in recs])
        per_torque = {}
        t_min = None
        for tq in torques:
            res = [restart(snap, params, tq, target_rpm=target, max_s=crank_s, ambient_C=cond["ambient_C"]) for _, snap in stops]
            per_torque[f"{tq:g}"] = _stats(res)
            done += 1
            bar.update(done)
            if t_min is None and all(r.restarted for r in res):
                t_min = tq
        smallest[name] = t_min
        out["conditions"][name] = {
            **cond,
            "stop_before_tdc_deg": {"min": round(float(before.min()), 1), "p50": round(float(np.median(before)), 1),
                                    "max": round(float(before.max()), 1)},
            "stops_within_5deg_of_tdc": int(np.sum(before < 5.0)),
            "rockback_rpm_min": round(min(r.rockback_rpm for r in recs), 1),
            "trapped_gauge_at_stop_bar_max": round(max(r.trapped_gauge_at_stop_bar for r in recs), 3),
            "trapped_gauge_10s_bar_max": round(max(r.trapped_gauge_after_bar for r in recs), 4),
            "smallest_peak_torque_Nm": t_min,
            "per_peak_torque": per_torque,
        }
    bar.close()
    worst = None if None in smallest.values() else max(smallest.values())
    default = None if worst is None else float(math.ceil(args.margin * worst))
    out["smallest_peak_torque_Nm"] = worst
    out["margin"] = args.margin
    out["recommended_peak_torque_Nm"] = default
    out["configured_peak_torque_Nm"] = params.ess_starter.max_torque_Nm
    out["crank_torque_recommended_Nm"] = None if default is None else default * params.gear.ratio
    out["elapsed_s"] = round(time.perf_counter() - t0, 1)
    return out
