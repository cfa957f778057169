"""The supervisor as a CAN node: frames in, decisions, frames out - no I/O.

:class:`SupervisorNode` wires the pieces of the supervisor together:

* the receive path (:class:`ess.receive.Receiver`: DLC, CRC, counter and range
  checks, counted rejections) and the stale-input monitor;
* the estimators (:class:`supervisor.estimation.SocEstimator`; the crank Kalman
  filter lives in the start manager) - the supervisor never sees the plant's
  true states;
* the ESS decision logic (:class:`supervisor.stop_start.controller.EssController`);
* the start manager and idle governor (:class:`supervisor.start.manager.StartManager`);
* the transmit gate (:meth:`SupervisorNode.tick`): the solenoid and the starter
  torque only when the ESS logic permits the starter, the pinion may engage (or
  is already meshed in a permitted crank) and the starter inputs (``PLANT_CRANK``,
  ``PLANT_ELEC``) are fresh and valid; fuel only while ``PLANT_CRANK`` is fresh
  and the ESS asks the engine to run or start;
* the frame builders for ``SUP_ENGINE_CMD`` (every tick, echoing the plant's
  step) and ``SUP_ESS_STATUS`` (at its DBC cycle time), each value saturated to
  its DBC signal range.

Time: with ``time_source="step"`` (in-process and lockstep runs) the node's time
is the plant's step counter times the control period, unwrapped from the 16-bit
``PlantStep`` - the same numbers whatever the speed of the machine it runs on.
With ``time_source="frame"`` (real time, gateway) it is the frames' receive
timestamps.  Nothing here reads a clock.

Hostile traffic (issue 15):

* *Identifier conflict.*  The receive path knows the identifiers only the supervisor sends
  (``SUP_ENGINE_CMD``, ``SUP_ESS_STATUS``); one received that the node did not send is an
  identifier conflict (:class:`ess.receive.Receiver`); so is one the plant reports on its
  own identifiers (``PLANT_MACHINE.IdConflict``, e.g. a forged ``PLANT_OPERATOR``).  Until ``id_conflict_hold_s`` after the
  last one the gate withholds the starter and the solenoid, the ESS controller gets
  ``id_conflict=True`` (its stop/restart decisions frozen), and ``SUP_ESS_STATUS.IdConflict``
  says so.  Fuel is *not* cut for a conflict: it follows the (frozen) ESS request, so a running
  machine keeps its engine and its hydraulics - a fuel cut under load would stall it in the
  middle of a lift because of someone else's frames - while a stopped engine stays unfuelled
  (its request is ``stop``).  The plant protects itself against the forged commands
  (:class:`plant_sim.node.PlantNode`: an untrusted command stream is the watchdog's safe state).
* *Untrusted inputs.*  A message whose counter-fault rate is above the limit is treated as
  stale (:meth:`ess.receive.Receiver.untrusted`); ``SUP_ESS_STATUS.InputUntrusted`` says so.
* *Time plausibility* (lockstep): a ``PLANT_CRANK`` whose ``PlantStep`` goes back or jumps ahead
  by more than ``_STEP_JUMP_MAX`` steps is not adopted as time: the receive path rejects it
  (:meth:`ess.receive.Receiver.set_check`: ``implausible_time``, counted in ``time_rejects``,
  no counter fault, the counter state unmoved, no tick), and it makes nothing invalid.  A new time
  line is adopted (resynchronised as before) only when the next ``PLANT_CRANK`` continues it, or
  after a silence (:meth:`peer_silent`: a restarted plant).  A forged step jump therefore
  invalidates no input.
* *Which rejections invalidate.*  A rejected frame makes the inputs invalid for
  ``invalid_hold_s`` only for the protected messages the starter and fuel decisions rest on
  (:data:`DECISION_INPUTS`); a rejected frame of an unprotected standard J1939 PGN (``ET1``) is
  counted and ignored - its staleness still counts.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Mapping
from typing import Any

import can

from ess import frozen, paths
from ess.config import load, param
from ess.messages import MessageCodec, Transmitter
from ess.operator import OperatorControls, hands_off
from ess.receive import BusConfig, Decoded, ReceiveMonitor, Receiver, Rejected, load_bus_config
from supervisor.codes import EssState, InhibitReason, RestartReason, StartPhase, inhibit_signal
from supervisor.ess_params import EssParams, load_ess_params
from supervisor.estimation import SocEstimator
from supervisor.gate import FUEL_INPUTS, STARTER_INPUTS, gate_command
from supervisor.params import ControllerParams, load_controller_params
from supervisor.start.manager import StartManager
from supervisor.start.methods import START_METHODS
from supervisor.start.records import EngineCommand, EngineMeasurement
from supervisor.stop_start.controller import EssController
from supervisor.stop_start.records import EssInputs, EssOutputs

log = logging.getLogger(__name__)

# Messages the supervisor needs, and which of them gate the starter and the fuel.
REQUIRED = ("PLANT_CRANK", "PLANT_ELEC", "PLANT_OPERATOR", "PLANT_MACHINE", "ET1")
# The required messages whose rejected frames make the inputs invalid: the protected ones (CRC and
# counter) that the starter and fuel decisions rest on.  A standard J1939 PGN (ET1) has no CRC or
# counter; one bad frame of it proves nothing about the others and must not abort a crank.
DECISION_INPUTS = ("PLANT_CRANK", "PLANT_ELEC", "PLANT_OPERATOR", "PLANT_MACHINE")
_REQUIRED = frozenset(REQUIRED)
_DECISION_INPUTS = frozenset(DECISION_INPUTS)
_NO_SIGNALS: dict[str, float | int | None] = {}
_STARTING = (StartPhase.CRANKING, StartPhase.HANDOVER)
_NOT_STARTED = (StartPhase.IDLE, StartPhase.FAILED)
_NO_OPERATOR = hands_off(0, lock_lever_engaged=False, seat_occupied=False)  # before the first PLANT_OPERATOR
# What the first decision of a new process needs (EssController.adopt): the engine speed and the key.
ADOPT_INPUTS = ("PLANT_CRANK", "PLANT_OPERATOR")
_ADOPT_INPUTS = frozenset(ADOPT_INPUTS)
# A step counter that advances by more than this many steps (times the step multiple) at once is a
# new time line, not frame loss.  Engineering judgement: 16 lost PLANT_CRANK frames in a row is
# already a dead bus (the stale limit is 3); a restarted plant starts again at 0.
_STEP_JUMP_MAX = 16


def _num(v: float | int | None, default: float) -> float:
    """A received signal as float; ``default`` when never received or J1939 "not available"."""
    return default if v is None else float(v)


@dataclass(frozen=True)
class NodeParams:
    """``config/node.toml``: how the supervisor node runs the controllers."""

    control_period_s: float = param(0.0005, 0.05)
    start_method: str = param(choices=START_METHODS)
    key_start_method: str = param(choices=START_METHODS)
    ess_enabled: bool = param()
    work_speed_rpm: float = param(800.0, 2400.0)
    work_demand_min_frac: float = param(0.0, 1.0)
    invalid_hold_s: float = param(0.0, 10.0)


def load_node_params(*paths_: str | Path, overrides: dict[str, Any] | None = None) -> NodeParams:
    return load(NodeParams, *(paths_ or (paths.config_file("node"),)), overrides=overrides)


@dataclass
class TickRecord:
    """What the node decided at one tick (for logs, traces and the harness)."""

    t_s: float
    command: EngineCommand
    ess: EssOutputs
    soc_estimate: float
    stale: frozenset[str]
    invalid: bool
    start_phase: StartPhase
    starter_gated: bool
    events: tuple[str, ...] = field(default_factory=tuple)
    id_conflict: bool = False


class SupervisorNode:
    """The supervisor between a receive path and a transmit path.

    Call :meth:`on_frame` for every received frame, and :meth:`tick` once per
    plant control step (after that step's ``PLANT_CRANK`` arrived); send the
    frames :meth:`tick` returns.
    """

    def __init__(
        self,
        codec: MessageCodec,
        ctrl: ControllerParams,
        ess: EssParams,
        node: NodeParams,
        bus_cfg: BusConfig,
        *,
        time_source: str = "step",
    ) -> None:
        if time_source not in ("step", "frame"):
            raise ValueError("time_source must be 'step' or 'frame'")
        self.codec = codec
        self.ctrl_params = ctrl
        self.node_params = node
        self.time_source = time_source
        self.dt = node.control_period_s
        self.bus_cfg = bus_cfg
        self.rx = Receiver.from_config(codec, bus_cfg, accept=REQUIRED + ("EEC1", "LFE1", "VEP1"), own_sender="SUPERVISOR")
        self.monitor = ReceiveMonitor.for_messages(codec, REQUIRED, bus_cfg.monitor.stale_after_periods)
        self._base_periods = dict(self.monitor.periods_s)
        self._step_s = self.dt
        self._relax_until = -math.inf
        self._crank_min_V = math.inf  # lowest battery voltage of the last crank (stop inhibit, config/ess.toml)
        self._starter_cmd_t = -math.inf  # when this node last sent a solenoid or starter-torque command
        self.tx = Transmitter(codec, "SUPERVISOR")
        self.ess = EssController(ess)
        # ESS restarts use start_method; the operator's key start (restart reason KEY_START) uses
        # key_start_method. One manager per method, so each keeps its own estimator and PID state.
        self._managers = {m: StartManager(ctrl, m) for m in {node.start_method, node.key_start_method}}
        self.start = self._managers[node.start_method]
        self.soc = SocEstimator(ctrl.battery, ctrl.soc_estimator)
        self.ess_enabled = node.ess_enabled
        self._soc_est = ctrl.soc_estimator.initial_soc
        self._last_reject_t: dict[str, float] = {}
        self._step_unwrapped: int | None = None
        self._plant_step = 0
        self._prev_request = ""
        self._next_status_t = 0.0
        self._op_signals: dict[str, float | int | None] | None = None
        self._op_key: tuple[float | int | None, ...] | None = None  # the controls of the last record built
        self._operator = _NO_OPERATOR
        # transmit saturation: the DBC's signal ranges, read once
        self._torque_range = self._range("SUP_ENGINE_CMD", "StarterTorqueCmd")
        self._fuel_range = self._range("SUP_ENGINE_CMD", "FuelMassCmd")
        self._soc_range = self._range("SUP_ESS_STATUS", "SocEstimate")
        self._inhibit_signals = tuple((flag, inhibit_signal(flag)) for flag in InhibitReason if flag.name is not None and flag.value != 0)
        self._inhibit_bits = tuple((int(flag), signal) for flag, signal in self._inhibit_signals)
        self._inhibit_values: dict[int, dict[str, int]] = {}  # inhibit word -> its SUP_ESS_STATUS bits (a few words recur)
        self.now_s = 0.0
        self.last: TickRecord | None = None
        self.fault_reported = False
        # start-up (issue 14): listen before commanding, then adopt the machine as it is found
        self._adopted = False
        self._restore: tuple[dict[str, Any] | None, float, bool] | None = None
        self._restore_wall: float | None = None
        self.adoption: dict[str, Any] | None = None
        # the plant's step counter as received (16 bit), and how often it restarted or jumped
        self._step_raw: int | None = None
        self.time_resyncs = 0
        self._last_reject_reason: dict[str, str] = {}
        self.time_rejects = 0  # PLANT_CRANK frames whose step was not adopted as time
        self._step_open = True  # the next step is adopted whatever it is (start, after a silence)
        self._step_cand: int | None = None  # the step of the last rejected PLANT_CRANK
        self.rx.set_check("PLANT_CRANK", self._crank_check)

    @classmethod
    def from_config(
        cls,
        *,
        controllers: tuple[str | Path, ...] = (),
        ess: tuple[str | Path, ...] = (),
        node: tuple[str | Path, ...] = (),
        node_overrides: dict[str, Any] | None = None,
        codec: MessageCodec | None = None,
        time_source: str = "step",
    ) -> SupervisorNode:
        from ess.messages import load_codec

        return cls(
            codec or load_codec(),
            load_controller_params(*controllers),
            load_ess_params(*ess),
            load_node_params(*node, overrides=node_overrides),
            load_bus_config(),
            time_source=time_source,
        )

    def set_step_multiple(self, n: int) -> None:
        """The plant now steps ``n`` control periods at a time (coarse steps of a duty cycle):
        expect each monitored message at least once per step, not once per DBC cycle time."""
        step = n * self.dt
        if step < self._step_s:
            # back to fine steps: the last frames came on the coarse grid, so keep the
            # coarse expectation until every message has had time to arrive on the fine one
            self._relax_until = self.now_s + 2.0 * self._step_s
        else:
            self.monitor.periods_s = {k: max(v, step) for k, v in self._base_periods.items()}
        self._step_s = step

    # ------------------------------------------------------------------ restart (issue 14)
    def set_restore(self, state: dict[str, Any] | None, elapsed_s: float = 0.0, *, conservative: bool = False) -> None:
        """What the state file gave (:mod:`supervisor.persist`): restored at the first tick, on
        the node's own time then, with ``elapsed_s`` (time away) already gone by."""
        self._restore = (state, max(0.0, elapsed_s), conservative)

    def protection_state(self) -> dict[str, Any]:
        """The state file's ``supervisor`` part: the ESS snapshot and the last crank's lowest voltage."""
        v = self._crank_min_V
        return {"ess": self.ess.snapshot(self.now_s), "crank_min_V": v if math.isfinite(v) else None}

    def protection_key(self) -> tuple[object, ...]:
        """Changes when :meth:`protection_state` says something new (compare every tick)."""
        return (self.ess.snapshot_key(), self._crank_min_V)

    def peer_silent(self) -> None:
        """The plant has been silent for longer than any step takes (lockstep): whatever comes
        next may be a restarted plant, whose counters start afresh - check them as at start-up."""
        self.rx.forget_counters()
        self._step_open = True

    @property
    def adopted(self) -> bool:
        return self._adopted

    def _adopt(self, ess_in: EssInputs, now: float) -> bool:
        """The first usable tick: restore the protection state, enter the machine's state."""
        if self._restore is not None:
            state, elapsed, conservative = self._restore
            self._restore = None
            try:
                self.ess.restore(None if state is None else state.get("ess"), now - elapsed, conservative=conservative)
                v = None if state is None else state.get("crank_min_V")
                if v is not None:
                    self._crank_min_V = float(v)
            except (KeyError, TypeError, ValueError, AttributeError) as exc:
                log.error("state file refused: its ESS snapshot cannot be restored (%s: %s); conservative start", type(exc).__name__, exc)
                self.ess.restore(None, now, conservative=True)
                self._crank_min_V = math.inf
        events = self.ess.adopt(ess_in)
        if events is None:
            return False
        self._adopted = True
        for e in events:
            log.info("t=%.3f s ESS %s: %s", now, self.ess.state.name, e)
        self.adoption = {
            "t_s": now,
            "engine_speed_rpm": ess_in.engine_speed_rpm,
            "key": int(ess_in.operator.key),
            "state": self.ess.state.name,
            "events": events,
        }
        return True

    # ------------------------------------------------------------------ receive
    def _step_time(self, step16: int) -> float:
        """The node's time from the plant's 16-bit step counter: unwrapped, and never backwards.

        A counter that goes back (a restarted plant starts again at 0) or jumps forward by more
        than a few steps is a new time line: the node's time goes on by one control period from
        where it was, the receive monitor keeps its (still consistent) times, the rejections of
        the counter change are forgotten, and the event is logged and counted."""
        raw = self._step_raw
        self._step_raw = step16
        if raw is None:
            self._step_unwrapped = step16
            return step16 * self.dt
        delta = (step16 - raw) & 0xFFFF
        if delta >= 0x8000:
            delta -= 0x10000
        if delta < 0 or delta > _STEP_JUMP_MAX * max(1, round(self._step_s / self.dt)):
            self.time_resyncs += 1
            log.warning(
                "plant step counter %d -> %d (%+d steps): the plant restarted or jumped; time base resynchronised at t=%.3f s",
                raw,
                step16,
                delta,
                self.now_s,
            )
            for name, reason in list(self._last_reject_reason.items()):
                if reason.startswith("counter_"):
                    self._last_reject_t.pop(name, None)
                    del self._last_reject_reason[name]
            delta = 1
        assert self._step_unwrapped is not None
        self._step_unwrapped += delta
        return self._step_unwrapped * self.dt

    def _crank_check(self, values: Mapping[str, float | int]) -> str | None:
        """The receive path's check of a PLANT_CRANK (lockstep): its step may be adopted as time
        when it advances by 1 .. ``_STEP_JUMP_MAX`` (x the step multiple) steps from the last one,
        or - further than that from it in either direction - continues the time line of the last
        rejected one (a new time line: two frames in a row agree; a replay of the last frames is
        just behind and never one), or it is the first after a start or a silence.  Else it is rejected (counted,
        logged), no counter fault, no counter state moved, nothing made invalid."""
        if self.time_source != "step":
            return None
        raw = self._step_raw
        if raw is None or self._step_open:
            return None
        step16 = int(values["PlantStep"])
        bound = _STEP_JUMP_MAX * max(1, round(self._step_s / self.dt))
        if 0 < (step16 - raw) & 0xFFFF <= bound:
            return None
        cand, self._step_cand = self._step_cand, step16
        d = (step16 - raw) & 0xFFFF
        far = bound < d < 0x10000 - bound  # a new time line is far away; a step just behind is a replay
        if far and cand is not None and 0 < (step16 - cand) & 0xFFFF <= bound:
            return None  # a new time line goes on: adopted (and logged) by _step_time
        self.time_rejects += 1
        log.warning(
            "t=%.3f s PLANT_CRANK with PlantStep %d after %d: not adopted as time (a jump or a step back); frame rejected",
            self.now_s,
            step16,
            raw,
        )
        return "implausible_time"

    def on_frame(self, msg: can.Message) -> Decoded | Rejected | None:
        """Check and file one received frame (never raises)."""
        r = self.rx.receive(msg, self.now_s if self.time_source == "step" else None)
        if isinstance(r, Decoded):
            if self.time_source == "step":
                if r.name == "PLANT_CRANK":
                    self._step_open = False
                    self._step_cand = None
                    self._plant_step = int(r.signals["PlantStep"])
                    self.now_s = self._step_time(self._plant_step)
                if r.timestamp != self.now_s:  # stamped with the node's time (in process it is the frame's already)
                    r = frozen.build(Decoded, {"name": r.name, "timestamp": self.now_s, "signals": r.signals})
            else:
                self.now_s = max(self.now_s, r.timestamp)
                if r.name == "PLANT_CRANK":
                    self._plant_step = int(r.signals["PlantStep"])
            self.monitor.update(r)
            if r.name == "PLANT_ELEC":
                s = r.signals
                est = self.soc.update(r.timestamp, float(s["BatteryCurrent"]), float(s["BatteryVoltage"]))
                self._soc_est = min(max(est.soc, 0.0), 1.0)
        elif isinstance(r, Rejected) and r.name in _DECISION_INPUTS and r.reason != "implausible_time":
            self._last_reject_t[r.name] = self.now_s
            self._last_reject_reason[r.name] = r.reason
        return r

    # ------------------------------------------------------------------ tick
    def _invalid(self, now: float) -> bool:
        if not self._last_reject_t:
            return False
        hold = self.node_params.invalid_hold_s
        for name in DECISION_INPUTS:
            t = self._last_reject_t.get(name)
            if t is not None and now - t <= hold:
                return True
        return False

    def _signals(self, msg: str) -> dict[str, float | int | None]:
        d = self.monitor.latest.get(msg)
        return d.signals if d is not None else _NO_SIGNALS

    def measurement(self, now: float) -> EngineMeasurement:
        latest = self.monitor.latest
        d = latest.get("PLANT_CRANK")
        crank = d.signals if d is not None else _NO_SIGNALS
        d = latest.get("PLANT_ELEC")
        elec = d.signals if d is not None else _NO_SIGNALS
        d = latest.get("ET1")
        coolant = d.signals.get("EngCoolantTemp") if d is not None else None
        d = latest.get("PLANT_MACHINE")
        demand = d.signals.get("HydraulicDemand") if d is not None else None
        g, e = crank.get, elec.get
        # each signal as _num takes it (float; the default when never received or "not available"), inlined
        sync = (v := g("CrankSync")) is not None and float(v) > 0.5
        return frozen.build(  # every field, in declaration order (tests/system/test_frozen_records.py)
            EngineMeasurement,
            {
                "t_s": now,
                "crank_angle_deg": (math.nan if (v := g("CrankAngle")) is None else float(v)) if sync else math.nan,
                "engine_speed_rpm": 0.0 if (v := g("EngineSpeedHr")) is None else float(v),
                "starter_current_A": 0.0 if (v := e("StarterCurrent")) is None else float(v),
                "starter_speed_rpm": 0.0 if (v := e("StarterSpeed")) is None else float(v),
                "solenoid_feedback": (v := e("SolenoidFb")) is not None and float(v) > 0.5,
                "battery_voltage_V": math.nan if (v := e("BatteryVoltage")) is None else float(v),
                "battery_current_A": 0.0 if (v := e("BatteryCurrent")) is None else float(v),
                "coolant_temp_C": math.nan if coolant is None else float(coolant),
                "load_demand": 0.0 if demand is None else float(demand),
                "pinion_engaged": (v := e("PinionEngaged")) is not None and float(v) > 0.5,
            },
        )

    def _range(self, message: str, signal: str) -> tuple[float, float]:
        lo, hi = self.codec.signal_range(message, signal)
        return float(lo), float(hi)

    def operator(self) -> OperatorControls:
        """The operator's controls of the latest PLANT_OPERATOR frame (all at rest, key off,
        before the first); one record per frame (50 ms), not one per tick."""
        op = self._signals("PLANT_OPERATOR")
        if op is not self._op_signals:
            g = op.get
            key = (g("KeySwitch"), g("JoyLeftX"), g("JoyLeftY"), g("JoyRightX"), g("JoyRightY"), g("TravelLeft"), g("TravelRight"), g("LockLever"), g("SeatSwitch"))
            if key == self._op_key:  # the same controls as the last frame's: the same record (the ESS
                self._op_signals = op  # controller checks a record once, by identity)
                return self._operator
            self._operator = OperatorControls(
                int(_num(g("KeySwitch"), 0.0)),
                _num(g("JoyLeftX"), 0.0),
                _num(g("JoyLeftY"), 0.0),
                _num(g("JoyRightX"), 0.0),
                _num(g("JoyRightY"), 0.0),
                _num(g("TravelLeft"), 0.0),
                _num(g("TravelRight"), 0.0),
                bool(g("LockLever")),
                bool(g("SeatSwitch")),
            )
            self._op_signals = op  # (only once converted: a frame that cannot be is tried again)
            self._op_key = key
        return self._operator

    def tick(self, now_s: float | None = None) -> list[can.Message]:
        """Decide for this control step and return the frames to send."""
        now = self.now_s if now_s is None else now_s
        if now >= self._relax_until > -math.inf:
            self.monitor.periods_s = {k: max(v, self._step_s) for k, v in self._base_periods.items()}
            self._relax_until = -math.inf
        stale = self.monitor.stale(now)
        untrusted = self.rx.untrusted(now)
        if untrusted:
            stale = stale | (untrusted & _REQUIRED)
        # an identifier conflict seen here, or one the plant reports (PLANT_MACHINE.IdConflict: a
        # frame with a PLANT_* identifier the plant did not send, e.g. a forged PLANT_OPERATOR)
        conflict = self.rx.conflict(now) or (
            bool(self._signals("PLANT_MACHINE").get("IdConflict")) and not self.monitor.is_stale("PLANT_MACHINE", now)
        )
        invalid = self._invalid(now)
        meas = self.measurement(now)
        ess_in = frozen.build(  # every field, in declaration order (tests/system/test_frozen_records.py)
            EssInputs,
            {
                "t_s": now,
                "engine_speed_rpm": meas.engine_speed_rpm,
                "operator": self.operator(),
                "hydraulic_demand_frac": meas.load_demand,
                "soc_estimate": self._soc_est,
                "battery_voltage_V": meas.battery_voltage_V,
                "coolant_temp_C": meas.coolant_temp_C,
                "inputs_stale": bool(stale),
                "inputs_invalid": invalid,
                "start_phase": self.start.phase,
                "ess_enabled": self.ess_enabled,
                "last_crank_min_voltage_V": self._crank_min_V,
                "id_conflict": conflict,
                "starter_feedback": (meas.solenoid_feedback or meas.pinion_engaged) and not self.monitor.is_stale("PLANT_ELEC", now),
                "starter_cmd_t_s": self._starter_cmd_t,
            },
        )
        if not self._adopted:
            # listen before commanding: the safe command until the engine speed and the key are
            # known, then the state the machine is found in (EssController.adopt)
            if stale & _ADOPT_INPUTS or not self._adopt(ess_in, now):
                return self.safe_frames()
        out = self.ess.update(ess_in)
        for e in out.events:
            log.info("t=%.3f s ESS %s: %s", now, out.state.name, e)

        # the ESS request drives the start manager
        req = out.engine_request
        sm = self.start
        if req == "start":
            if self._prev_request != "start" or sm.phase in _NOT_STARTED:
                if sm.phase not in _STARTING:
                    key = out.restart_reason == RestartReason.KEY_START
                    method = self.node_params.key_start_method if key else self.node_params.start_method
                    if sm.method != method:
                        sm.stop()
                        sm = self.start = self._managers[method]
                    sm.begin(now)
                    self._crank_min_V = math.inf  # a new crank: its own voltage dip
        elif req == "run":
            if sm.phase in _NOT_STARTED:
                sm.run_at(self.ctrl_params.speeds.target_idle_rpm, now)
        else:  # stop, off
            if sm.phase is not StartPhase.IDLE:
                sm.stop()
        self._prev_request = req
        if sm.phase is StartPhase.RUNNING:
            working = meas.load_demand >= self.node_params.work_demand_min_frac
            sm.set_speed_command(self.node_params.work_speed_rpm if working else self.ctrl_params.speeds.target_idle_rpm)
        cmd = sm.update(meas, now)
        if sm.phase in _STARTING and math.isfinite(meas.battery_voltage_V):
            self._crank_min_V = min(self._crank_min_V, meas.battery_voltage_V)

        # transmit gate (falls to the safe side): supervisor/gate.py
        cmd, gated = gate_command(
            cmd,
            starter_permitted=out.starter_permitted,
            pinion_engage_permitted=out.pinion_engage_permitted,
            pinion_engaged=meas.pinion_engaged,
            stale=stale,
            invalid=invalid,
            engine_request=req,
            id_conflict=conflict,
        )
        if stale and not self.fault_reported:
            log.warning("t=%.3f s inputs stale: %s; starter withheld", now, ", ".join(sorted(stale)))
            self.fault_reported = True
        elif not stale:
            self.fault_reported = False

        if cmd.solenoid or cmd.starter_torque_cmd_Nm > 0.0:
            self._starter_cmd_t = now
        self.last = TickRecord(now, cmd, out, self._soc_est, stale, invalid, sm.phase, gated, out.events, conflict)
        frames = [self._engine_cmd_frame(cmd, now)]
        if now + 1e-9 >= self._next_status_t:
            period = self.codec.by_name["SUP_ESS_STATUS"].cycle_time_s
            self._next_status_t = (math.floor(now / period + 1e-6) + 1) * period
            frames.append(self._status_frame(out, stale, now, conflict, bool(untrusted)))
        self.rx.sent(frames)
        return frames

    # ------------------------------------------------------------------ frames
    def _engine_cmd_frame(self, cmd: EngineCommand, now: float) -> can.Message:
        (torque_lo, torque_hi), (fuel_lo, fuel_hi) = self._torque_range, self._fuel_range
        return self.tx.frame(
            "SUP_ENGINE_CMD",
            {
                "SolenoidCmd": int(cmd.solenoid),
                "StarterMode": int(cmd.starter_mode),
                "InjectionEnable": int(cmd.injection_enable),
                "StarterTorqueCmd": min(max(cmd.starter_torque_cmd_Nm, torque_lo), torque_hi),
                "FuelMassCmd": min(max(cmd.fuel_mass_mg_per_stroke, fuel_lo), fuel_hi),
                "StepEcho": self._plant_step & 0xFFFF,
            },
            now,
        )

    def _status_frame(self, out: EssOutputs, stale: frozenset[str], now: float, conflict: bool = False, untrusted: bool = False) -> can.Message:
        soc_lo, soc_hi = self._soc_range
        vals: dict[str, Any] = {
            "EssState": int(out.state),
            "RestartReason": int(out.restart_reason),
            "SocEstimate": min(max(self._soc_est, soc_lo), soc_hi),
            "StopCount": out.stops & 0xFF,
            "EssEnabled": int(self.ess_enabled),
            "StarterPermitted": int(out.starter_permitted),
            "InputsStale": int(bool(stale)),
            "StartPhase": int(self.start.phase),
            "IdConflict": int(conflict),
            "InputUntrusted": int(untrusted),
        }
        word = int(out.inhibit)
        bits = self._inhibit_values.get(word)
        if bits is None:  # (integer bit tests: IntFlag's own & builds an enum member each time)
            bits = {signal: int(bool(word & flag)) for flag, signal in self._inhibit_bits}
            if len(self._inhibit_values) < 4096:  # bounded (16 bits: at most 65536 words)
                self._inhibit_values[word] = bits
        vals.update(bits)
        return self.tx.frame("SUP_ESS_STATUS", vals, now)

    def safe_frames(self, *, foreign_echo: bool = False) -> list[can.Message]:
        """The safe command (starter off, no fuel): on shutdown, while listening, while the bus is silent.

        ``foreign_echo``: with a ``StepEcho`` half the counter away from the last step heard, so a
        lockstep plant never takes it as the answer to a step (it is only "the supervisor is on
        the bus", for a plant that (re)starts and waits for that)."""
        if not foreign_echo:
            frames = [self._engine_cmd_frame(EngineCommand.stop(), self.now_s)]
            self.rx.sent(frames)
            return frames
        keep = self._plant_step
        self._plant_step = (keep + 0x8000) & 0xFFFF
        try:
            frames = [self._engine_cmd_frame(EngineCommand.stop(), self.now_s)]
            self.rx.sent(frames)
            return frames
        finally:
            self._plant_step = keep


def ess_state_name(code: int) -> str:
    try:
        return EssState(code).name
    except ValueError:
        return f"UNKNOWN({code})"
