"""What one ESS decision reads (:class:`EssInputs`) and what it gives (:class:`EssOutputs`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ess.operator import OperatorControls
from supervisor.codes import EssState, InhibitReason, RestartReason, StartPhase

__all__ = ["EngineRequest", "ENGINE_REQUESTS", "EssInputs", "EssOutputs"]

EngineRequest = Literal["run", "stop", "start", "off"]
ENGINE_REQUESTS: tuple[str, ...] = ("run", "stop", "start", "off")


@dataclass(frozen=True)
class EssInputs:
    """One set of measurements for the ESS decision (units in names).

    ``operator``: the operator's controls of the latest ``PLANT_OPERATOR`` frame
    (the same record from frame to frame until the next one arrives).
    ``soc_estimate``: the supervisor's estimate, never the plant's truth.
    ``start_phase``: from the start manager.  ``inputs_stale`` /
    ``inputs_invalid``: from the receive monitor (timeouts, counters, CRCs,
    plausibility).  ``id_conflict``: from the node - a frame with an identifier
    only this node transmits arrived that was not its own transmission, within
    the configured hold time (issue 15: the controller keeps the starter off and
    freezes its stop/restart decisions while it is set).
    """

    t_s: float
    engine_speed_rpm: float
    operator: OperatorControls
    hydraulic_demand_frac: float
    soc_estimate: float
    battery_voltage_V: float
    coolant_temp_C: float
    inputs_stale: bool
    inputs_invalid: bool
    start_phase: StartPhase
    ess_enabled: bool
    last_crank_min_voltage_V: float = math.inf  # lowest battery voltage of the last crank (inf: no crank yet)
    id_conflict: bool = False  # an identifier conflict is active (set by the node, issue 15)
    # the plant's starter feedback (PLANT_ELEC SolenoidFb or PinionEngaged, fresh), and when the node
    # last sent a command that energises the solenoid or asks for starter torque (-inf: never) -
    # feedback with no recent command of the node's own is a starter nobody here commanded (issue 15)
    starter_feedback: bool = False
    starter_cmd_t_s: float = -math.inf


@dataclass(frozen=True)
class EssOutputs:
    """The ESS decision for one step.

    ``engine_request`` words: ``"run"`` keep fuelling; ``"stop"`` fuel cut, the
    ESS may restart the engine by itself; ``"start"`` start sequence (crank, then
    injection); ``"off"`` engine off, no automatic restart (key off, lockout).
    ``starter_permitted``: the starter may be energised now (see
    :mod:`supervisor.stop_start.controller` for the rule above the engagement
    limit).  ``pinion_engage_permitted``: the pinion may be meshed now (engine
    speed at or below the engagement limit, inputs fresh and valid, no lockout,
    no cool-down).  ``inhibit``: why the engine may not stop now.
    ``restart_reason``: the last restart's reason.  ``events``: decisions in
    words, for the caller to log at INFO.
    """

    state: EssState
    engine_request: EngineRequest
    starter_permitted: bool
    pinion_engage_permitted: bool
    inhibit: InhibitReason
    restart_reason: RestartReason
    stops: int
    restarts: int
    start_attempts: int
    failed_starts: int
    events: tuple[str, ...] = field(default_factory=tuple)
