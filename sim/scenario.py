"""Run a duty-cycle scenario on the in-process closed loop, with the ESS and without.

The scenario (``config/scenarios/*.toml``, :mod:`plant_sim.operator`) plays the operator;
the operator sees the ESS state on the bus.  The run takes the loop's coarse steps while
nothing transient happens (:class:`sim.loop.CoarseWhenSteady`, default 50 ms: the cycle time
of ``PLANT_OPERATOR``, so the supervisor sees every operator frame it would see on the bus)
and 2 ms steps on the crank-angle model around every start and stop.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from ess import paths
from ess.messages import load_codec
from plant_sim.node import OperatorFrame, PlantNode
from plant_sim.operator import OperatorState, Scenario, load_scenario, operator_at
from plant_sim.params import PlantParams, load_plant_params
from plant_sim.plant import InitialConditions
from sim.build import build_plant_node, build_supervisor
from sim.loop import CoarseWhenSteady, run_closed_loop
from supervisor.codes import EssState
from supervisor.node import SupervisorNode

log = logging.getLogger(__name__)

READY_STATES = (int(EssState.RUNNING), int(EssState.IDLE_COUNTDOWN))


@dataclass
class ScenarioRun:
    series: dict[str, np.ndarray]
    wall_s: float
    fine_steps: int
    coarse_steps: int
    supervisor: SupervisorNode
    plant_node: PlantNode
    #: the supervisor's ESS decisions in words, with the simulated time of the step (s)
    decisions: list[tuple[float, str]] = field(default_factory=list)


class _Operator:
    """Adapts the scenario player to the plant node; the operator sees the ESS state on the bus."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.pn: PlantNode | None = None
        self.last: OperatorState | None = None

    def __call__(self, t_s: float, engine_speed_rpm: float) -> OperatorFrame:
        status = self.pn.last_status if self.pn is not None else None
        ready = status is not None and int(status["EssState"]) in READY_STATES
        op = operator_at(self.sc, t_s, engine_ready=ready)
        self.last = op
        return OperatorFrame(
            controls=op.controls,
            hydraulic_demand_frac=op.hydraulic_demand_frac,
            load_torque_Nm=op.hydraulic_load_torque_Nm(engine_speed_rpm),
            ambient_temp_C=op.ambient_temp_C,
        )


def scenario_plant_params(sc: Scenario, plant_config: tuple[str | Path, ...] = ()) -> PlantParams:
    """``config/plant.toml`` (and ``plant_config`` merged over it) with the scenario's battery
    capacity and resistance factors applied."""
    ini = sc.initial
    files = (paths.config_file("plant"), *plant_config)
    base = load_plant_params(*files)
    return load_plant_params(
        *files,
        overrides={
            "battery.capacity_Ah": base.battery.capacity_Ah * ini.battery_capacity_factor,
            "battery.internal_resistance_ohm": base.battery.internal_resistance_ohm * ini.battery_resistance_factor,
            **dict(sc.plant_overrides),  # the scenario's [key_on_loads]
        },
    )


def run_scenario(
    scenario: Scenario | str | Path,
    *,
    ess_enabled: bool = True,
    seed: int | None = None,
    coarse_step_s: float = 0.05,
    duration_s: float | None = None,
    trace: can.Listener | None = None,
    plant_config: tuple[str | Path, ...] = (),
    method: str | None = None,
    ess_overrides: dict[str, Any] | None = None,
    progress: Callable[[float], None] | None = None,
) -> ScenarioRun:
    """Run ``scenario`` closed loop; returns the recorded series (every step).

    ``coarse_step_s`` is the coarse step of the step policy (one control period: fine steps
    throughout, as a recorded trace needs to keep every message at its DBC cycle time);
    ``ess_overrides`` are dotted ``config/ess.toml`` keys applied over it (a calibration);
    ``progress`` is called with the simulated time now (s) every 64 steps (a progress bar)."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    ini = sc.initial
    codec = load_codec()
    sup = build_supervisor(method=method, ess_enabled=ess_enabled, codec=codec, ess_overrides=ess_overrides)
    op = _Operator(sc)
    params = scenario_plant_params(sc, plant_config)
    pn = build_plant_node(
        op,
        sup,
        params,
        initial=InitialConditions(
            engine_speed_rpm=sup.ctrl_params.speeds.target_idle_rpm if ini.engine_running else 0.0,
            coolant_temp_C=ini.coolant_temp_C,
            ambient_temp_C=ini.ambient_temp_C,
            soc=ini.soc_frac,
        ),
        seed=sc_seed(sc) if seed is None else seed,
        resolution="auto",
        codec=codec,
    )
    op.pn = pn
    n_coarse = max(1, int(round(coarse_step_s / sup.dt)))
    work: list[float] = []
    lever: list[float] = []  # the hydraulic lock lever engaged (1) or released (0): why the ESS may stop or restarts
    decisions: list[tuple[float, str, object]] = []  # (t, words, the tick record: each tick's events once)

    def record_work(sup: SupervisorNode, pn: PlantNode) -> None:
        work.append(float(op.last.work_requested) if op.last is not None else 0.0)
        lever.append(float(op.last.controls.lock_lever_engaged) if op.last is not None else 1.0)
        last = sup.last
        if last is not None and last.events and (not decisions or decisions[-1][2] is not last):
            decisions.extend((last.t_s, e, last) for e in last.events)
        if progress is not None and len(work) % 64 == 0:
            progress(pn.t_s)

    t0 = time.perf_counter()
    res = run_closed_loop(
        pn,
        sup,
        duration_s if duration_s is not None else sc.duration_s,
        steps=CoarseWhenSteady(n_coarse) if n_coarse > 1 else None,
        trace=trace,
        on_record=record_work,
    )
    wall = time.perf_counter() - t0  # reported (real-time factor), never used by the simulation
    series = res.series
    series["fuel_used_L"] = series["fuel_used_g"] / (params.combustion.diesel_density_kg_per_L * 1000.0)
    series["soc_frac"] = series["soc"]
    series["operator_input"] = np.asarray(work, dtype=float)
    series["lock_lever_engaged"] = np.asarray(lever, dtype=float)
    log.info(
        "scenario %s (ESS %s): %.0f s simulated in %.1f s wall (%d fine, %d coarse steps)",
        sc.name,
        "on" if ess_enabled else "off",
        pn.t_s,
        wall,
        res.fine_steps,
        res.coarse_steps,
    )
    return ScenarioRun(series, wall, res.fine_steps, res.coarse_steps, sup, pn, [(t, e) for t, e, _ in decisions])


def sc_seed(sc: Scenario) -> int:
    return int(getattr(sc, "seed", 0) or 0)
