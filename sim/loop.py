"""The in-process closed loop: plant node and supervisor node exchanging CAN frames.

Every control period (default 2 ms) the plant publishes its frames, the
supervisor files them and answers with its command frames (echoing the plant's
step), and the plant takes that command for the next period.  The frames go
through the full message layer - encode, CRC, counter, decode, range checks -
exactly as over a bus, so a lockstep run across processes reproduces this run.

This is the one loop of the project.  How many control periods each step spans
is its *step policy*: fine (every step one period, the default) or
:class:`CoarseWhenSteady`, which lets a duty-cycle run take coarse steps while
nothing transient happens (:mod:`sim.scenario`).  The nodes are built by
:mod:`sim.build`; each step's row of :data:`SERIES` is recorded here.

This package imports both sides; neither side imports the other.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from ess.operator import hands_off
from ess.proc import frozen_heap
from plant_sim.node import OperatorFrame, OperatorSource, PlantNode
from plant_sim.plant import Plant
from supervisor.codes import EssState, StartPhase
from supervisor.node import SupervisorNode

log = logging.getLogger(__name__)

SERIES = (
    "t_s",
    "engine_speed_rpm",  # true
    "engine_speed_meas_rpm",  # what the supervisor received
    "starter_torque_cmd_Nm",
    "starter_torque_Nm",  # true, at the starter shaft
    "starter_current_A",
    "starter_energy_J",
    "battery_voltage_V",
    "battery_current_A",
    "soc",
    "soc_estimate",
    "fuel_used_g",
    "fuel_cmd_mg",
    "injection_enable",
    "solenoid",
    "pinion_engaged",
    "ess_state",
    "inhibit",
    "restart_reason",
    "start_phase",
    "hydraulic_demand",
    "load_torque_Nm",
    "key",
    "operator_active",
    "peak_cyl_pressure_bar",
    "resolution_mean",
)


@dataclass
class LoopResult:
    series: dict[str, np.ndarray]
    plant_node: PlantNode
    supervisor: SupervisorNode
    frames_sent: int
    frames_dropped: int
    fine_steps: int = 0  # steps of one control period
    coarse_steps: int = 0  # steps of more than one (a coarse step policy)

    def summary(self) -> dict[str, Any]:
        return {
            "frames_sent": self.frames_sent,
            "frames_dropped": self.frames_dropped,
            "supervisor_rejected": self.supervisor.rx.rejected_by_reason(),
            "plant_rejected": self.plant_node.rx.rejected_by_reason(),
            "plant_deadline_misses": self.plant_node.deadline_misses,
            "ess_stops": self.supervisor.ess.stops if hasattr(self.supervisor.ess, "stops") else None,
        }


#: How many control periods the next step spans, given the nodes after the last step.
StepPolicy = Callable[[SupervisorNode, PlantNode], int]

_COARSE_STATES = (EssState.RUNNING, EssState.IDLE_COUNTDOWN, EssState.STOPPED, EssState.KEY_OFF)
_RUNNING_STATES = (EssState.RUNNING, EssState.IDLE_COUNTDOWN)
_RESTING_STATES = (EssState.STOPPED, EssState.KEY_OFF)


class CoarseWhenSteady:
    """Coarse steps of ``n_periods`` control periods while nothing transient happens, else fine.

    Steady means: the supervisor's inputs are fresh, no start is under way (start phase idle
    or running), and either the engine runs on fuel above the plant's mean-value entry speed
    (plant resolution ``"mean"``, cycle-averaged torque) in ESS state RUNNING or
    IDLE_COUNTDOWN, or rests (below 1 rpm) in STOPPED or KEY_OFF.  Everything else - cranking,
    handover, the run-down after a fuel cut, any speed below the mean-value entry speed - takes
    fine steps on the crank-angle-resolved model (eq. (10)-(35)).

    In a coarse step the plant advances once, every message is sent at most once, and the
    supervisor's receive monitor expects each message at most once per step
    (:meth:`SupervisorNode.set_step_multiple`); the step counter on the bus still counts
    control periods, so the supervisor's time base does not change.
    """

    def __init__(self, n_periods: int) -> None:
        self.n_periods = n_periods

    def __call__(self, sup: SupervisorNode, pn: PlantNode) -> int:
        last = sup.last
        if last is None or last.stale or last.ess.state not in _COARSE_STATES or sup.start.phase not in (StartPhase.IDLE, StartPhase.RUNNING):
            return 1
        if last.ess.state in _RUNNING_STATES:
            return self.n_periods if pn.plant.resolution == "mean" else 1
        return self.n_periods if abs(pn.plant.engine_speed_rpm()) < 1.0 else 1


def run_closed_loop(
    plant_node: PlantNode,
    supervisor: SupervisorNode,
    duration_s: float,
    *,
    steps: StepPolicy | None = None,
    trace: can.Listener | None = None,
    frame_loss: float = 0.0,
    seed: int = 0,
    record_every: int = 1,
    on_record: Callable[[SupervisorNode, PlantNode], None] | None = None,
    stop_when: Callable[[SupervisorNode, PlantNode], bool] | None = None,
) -> LoopResult:
    """Couple the two nodes for ``duration_s`` more of simulated time.

    Parameters
    ----------
    steps
        The step policy; None = fine (one control period per step).  A step never runs past
        ``duration_s``.
    trace
        A python-can listener (e.g. ``can.Logger("out.log")``) that receives
        every frame put on the "bus", timestamped with simulated time.
    frame_loss
        Probability that any frame is lost on the way (seeded), for the
        robustness tests.
    record_every
        Record every n-th step in the returned series.
    on_record
        Called with the two nodes after each recorded row (a caller's own extra columns).
    stop_when
        Optional predicate checked after every step.
    """
    rng = random.Random(seed)
    end = plant_node.step_k + int(round(duration_s / plant_node.dt))
    rec: list[tuple[float, ...]] = []  # one row per recorded step, SERIES order
    sent = dropped = 0
    fine = coarse = 0
    periods = 1
    k = 0
    plant = plant_node.plant

    def deliver(frames: list[can.Message], to: Callable[[can.Message], object]) -> None:
        nonlocal sent, dropped
        for f in frames:
            sent += 1
            if trace is not None:
                trace.on_message_received(f)
            if frame_loss and rng.random() < frame_loss:
                dropped += 1
                continue
            to(f)

    direct = trace is None and not frame_loss
    sup_rx, plant_rx = supervisor.on_frame, plant_node.on_frame
    with frozen_heap():  # the 1-hour runs allocate a row per step: no full-heap walks over the imports
        while plant_node.step_k < end:
            if steps is not None:
                want = min(steps(supervisor, plant_node), end - plant_node.step_k)
                if want != periods:
                    periods = want
                    supervisor.set_step_multiple(periods)
            frames = plant_node.step(periods)
            if direct:  # no trace, no loss: every frame straight to its receiver (what deliver does then)
                sent += len(frames)
                for f in frames:
                    sup_rx(f)
                cmds = supervisor.tick()
                sent += len(cmds)
                for f in cmds:
                    plant_rx(f)
            else:
                deliver(frames, supervisor.on_frame)
                cmds = supervisor.tick()
                deliver(cmds, plant_node.on_frame)
            if periods == 1:
                fine += 1
            else:
                coarse += 1
            if k % record_every == 0:
                _record(rec, plant_node, supervisor, plant)
                if on_record is not None:
                    on_record(supervisor, plant_node)
            k += 1
            if stop_when is not None and stop_when(supervisor, plant_node):
                break
    return LoopResult(rows_to_series(rec), plant_node, supervisor, sent, dropped, fine, coarse)


def rows_to_series(rows: list[tuple[float, ...]]) -> dict[str, np.ndarray]:
    """The rows :func:`_record` appended, as one float array per SERIES column."""
    table = np.array(rows, dtype=float).reshape(len(rows), len(SERIES))
    return {k: table[:, i].copy() for i, k in enumerate(SERIES)}


def _record(rec: list[tuple[float, ...]], pn: PlantNode, sup: SupervisorNode, plant: Plant) -> None:
    """Append one row (the columns of SERIES, in order)."""
    t, n, tau_s, i_s, e_s, v_b, i_b, soc, fuel_g, pinion, p_bar, mean = plant.recorded_values()
    r = pn.last_readings
    op = pn.last_operator
    last = sup.last
    if last is not None:  # (one branch per record, not one per column)
        cmd = last.command
        ess = last.ess
        inj = cmd.injection_enable
        sup_cols: tuple[float, ...] = (
            cmd.starter_torque_cmd_Nm,
            last.soc_estimate,
            cmd.fuel_mass_mg_per_stroke if inj else 0.0,
            1.0 if inj else 0.0,
            1.0 if cmd.solenoid else 0.0,
            float(int(ess.state)),
            float(int(ess.inhibit)),
            float(int(ess.restart_reason)),
            float(last.start_phase),
        )
    else:
        sup_cols = _NO_TICK
    if op is not None:
        c = op.controls
        op_cols: tuple[float, ...] = (op.hydraulic_demand_frac, op.load_torque_Nm, float(c.key), float(c.active(0.1)))
    else:
        op_cols = _NO_OPERATOR
    cmd_tau, soc_est, fuel_cmd, inj_f, sol_f, state, inhibit, reason, phase = sup_cols
    rec.append(
        (
            t,
            n,
            r.engine_speed_rpm if r is not None else math.nan,
            cmd_tau,
            tau_s,
            i_s,
            e_s,
            v_b,
            i_b,
            soc,
            soc_est,
            fuel_g,
            fuel_cmd,
            inj_f,
            sol_f,
            pinion,
            state,
            inhibit,
            reason,
            phase,
            *op_cols,
            p_bar,
            mean,
        )
    )


_NO_TICK = (0.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the supervisor's columns before its first tick
_NO_OPERATOR = (0.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- operators


def key_start_operator(t_key_s: float = 0.1, hold_s: float = 0.3, ambient_temp_C: float = 25.0) -> OperatorSource:
    """Key off, then START at ``t_key_s`` for ``hold_s``, then RUN; hands off, lever engaged."""

    off, start, run = (OperatorFrame(hands_off(k), 0.0, 0.0, ambient_temp_C) for k in (0, 2, 1))

    def at(t_s: float, engine_speed_rpm: float) -> OperatorFrame:  # noqa: ARG001
        return off if t_s < t_key_s else start if t_s < t_key_s + hold_s else run

    return at
