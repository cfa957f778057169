"""``ess bench plant``: real-time factor of the plant and its speed-up over the solve_ivp reference.

Runs, single core, through the bus-facing API (``Plant.step`` every 2 ms with
sensor readings and the open-loop driver in the loop):

* (a) starter-only cranking: ``--case crank``, the ESS motor at a fixed torque, 3 s;
* (a') conventional starter cranking without injection (battery starter), 3 s;
* (b) a 15 s conventional start to idle with combustion (``--case key-start``),
  crank-angle resolved throughout, and the same with ``resolution="auto"``
  (mean-value model once the engine runs steadily; information only).

Each figure is the best of ``--repeat`` runs (the machine is shared).  The
reference integrates the same run (same commands per period) with
``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-9, events root-found) and is
timed once.  Targets (issue): >= 200x real time for (a), >= 100x for (b).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from typing import Any

import numpy as np

from plant_sim.params import PlantParams, load_plant_params
from plant_sim.plant import ActuatorCommand, InitialConditions, Plant, PlantInputs
from plant_sim.reference import record_run, solve_reference
from plant_sim.scenarios import KeyStartDriver

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``ess bench plant``."""
    parser.add_argument("--repeat", type=int, default=3, help="timed repetitions per case (best is reported)")
    parser.add_argument("--no-reference", action="store_true", help="skip the solve_ivp reference runs")


def _mesh_window(params: PlantParams, cmds: list[ActuatorCommand], ic: InitialConditions) -> tuple[float, float]:
    """(exact mesh instant, first period end at which the fixed-step plant has meshed); (inf, inf) if never."""
    dt = params.actuators.control_period_s
    on = next((k for k, c in enumerate(cmds) if c.solenoid), None)
    if on is None:
        return math.inf, math.inf
    plant = Plant(params, seed=0, initial=ic)
    for k, c in enumerate(cmds):
        plant.step(c, PlantInputs(), dt)
        if plant.true_state().pinion_engaged:
            return on * dt + params.gear.engage_delay_s, (k + 1) * dt
    return math.inf, math.inf


def _drive(params: PlantParams, case: str, duration_s: float) -> tuple[float, list[ActuatorCommand], float]:
    """One timed run; returns (wall seconds, commands issued, final true speed rpm)."""
    dt = params.actuators.control_period_s
    inp = PlantInputs()
    plant = Plant(params, seed=0, resolution="auto" if case == "key-start-auto" else "crank")
    if case in ("key-start", "key-start-auto"):
        driver = KeyStartDriver(params)
    elif case == "crank":
        c = ActuatorCommand(True, "torque", params.openloop.crank_torque_Nm, False, 0.0)
        driver = lambda s: c  # noqa: E731
    else:  # battery-crank
        c = ActuatorCommand(True, "battery", 0.0, False, 0.0)
        driver = lambda s: c  # noqa: E731
    n = int(round(duration_s / dt))
    cmds: list[ActuatorCommand] = []
    s = plant.sensors_now()
    t0 = time.perf_counter()
    for _ in range(n):
        cmd = driver(s)
        s = plant.step(cmd, inp, dt)
        cmds.append(cmd)
    wall = time.perf_counter() - t0
    return wall, cmds, plant.true_state().engine_speed_rpm


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the benchmark; returns the JSON-able result."""
    params = load_plant_params()
    repeat = max(int(getattr(args, "repeat", 3)), 1)
    with_ref = not getattr(args, "no_reference", False)
    _drive(params, "key-start", 0.5)  # load the compiled core from the numba cache
    _drive(params, "crank", 0.2)
    result: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "control_period_s": params.actuators.control_period_s,
        "integrator": {"method": f"{params.integrator.method} fixed step", "max_step_deg": params.integrator.max_step_deg, "max_step_s": params.integrator.max_step_s},
        "targets": {"crank_rtf": 200.0, "key_start_rtf": 100.0},
        "cases": {},
    }
    cases = (("crank", "a: starter-only cranking, ESS motor at fixed torque", 3.0),
             ("battery-crank", "a': conventional starter cranking, no injection", 3.0),
             ("key-start", "b: conventional start to idle with combustion", 15.0),
             ("key-start-auto", "b with resolution='auto': mean-value model once running steadily above 700 rpm", 15.0))
    from ess.progress import Progress

    bar = Progress(len(cases) * repeat, "ess bench plant", lines=True, unit="runs")  # a line every 5 s off a terminal
    for case, what, duration in cases:
        walls = []
        cmds: list[ActuatorCommand] = []
        final = 0.0
        for _ in range(repeat):
            wall, cmds, final = _drive(params, case, duration)
            walls.append(wall)
            bar.update(bar.done + 1)
        best = min(walls)
        entry: dict[str, Any] = {
            "what": what,
            "simulated_s": duration,
            "wall_s_best": round(best, 4),
            "wall_s_all": [round(w, 4) for w in walls],
            "real_time_factor": round(duration / best, 1),
            "final_speed_rpm": round(final, 1),
        }
        if with_ref and case != "key-start-auto":
            ic = InitialConditions()
            rec = record_run(Plant(params, seed=0, initial=ic), cmds, PlantInputs(), params.actuators.control_period_s, ic)
            t0 = time.perf_counter()
            _, n_ref = solve_reference(params, cmds, PlantInputs(), params.actuators.control_period_s, ic)
            ref_wall = time.perf_counter() - t0
            # between the reference's mesh instant (engage delay after the solenoid, exact) and the
            # fixed step's (a sub-step end) the two are in different modes: a sample there sees the
            # clutch-lock jump in one and not in the other, so it measures the event's timing, not
            # the integration (as tests/plant_sim/test_plant_convergence.py)
            lo, hi = _mesh_window(params, cmds, ic)
            err = np.abs(rec.speed_rpm - n_ref)[(rec.t_s < lo - 1e-12) | (rec.t_s >= hi)]
            early = rec.t_s[(rec.t_s < lo - 1e-12) | (rec.t_s >= hi)] <= 3.0
            entry["reference"] = {
                "method": "solve_ivp DOP853 rtol 1e-9, events root-found",
                "wall_s": round(ref_wall, 3),
                "real_time_factor": round(duration / ref_wall, 2),
                "speed_up": round(ref_wall / best, 1),
                "max_speed_error_rpm": round(float(err.max()), 4),
                "excluded_mesh_window_s": [round(lo, 6), round(hi, 6)],
                "max_speed_error_pct_of_mean": round(float(100 * err.max() / max(np.mean(np.abs(n_ref)), 1e-9)), 4),
                "max_speed_error_first_3s_rpm": round(float(err[early].max()), 4),
            }
        result["cases"][case] = entry
    bar.close()
    return result
