"""Engine stop-start (ESS) decision logic: when to stop the engine, when to restart it, and why.

A pure, clock-free state machine.  :meth:`EssController.update` takes one set of
measurements (:class:`EssInputs`, time ``t_s`` taken from the measurements) and
returns the decision (:class:`EssOutputs`); nothing here reads the wall clock or
does I/O.  The supervisor node wraps it: it ANDs ``starter_permitted`` into every
starter command (and ``pinion_engage_permitted`` into the solenoid engagement),
sends the ESS status message and logs ``events`` at INFO.

Style after FASTSim's stop-start controller: the reasons why the engine must
stay on are a set of named flags (:class:`InhibitReason`), recomputed and
reported every step, so that every decision can say why.

States (codes fixed by ``dbc/ess.dbc``, value table ``EssState``); they refine
the four engine modes of the paper's companion work - normal power (RUNNING),
idle (IDLE_COUNTDOWN), stop (STOPPING, STOPPED) and start (CRANKING, HANDOVER):

========================  ===================================================================
KEY_OFF                   engine off under the driver's control (key off, or key in run
                          without a start); only a key start leaves it
RUNNING                   engine ready and running; something inhibits a stop
IDLE_COUNTDOWN            everything allows a stop except the neutral / lock-lever delay
STOPPING                  fuel cut, run-down; a restart request waits or re-fires here
STOPPED                   engine stopped by the ESS; restart triggers are watched
CRANKING                  the starter cranks (engaged at <= the pinion engagement speed)
HANDOVER                  combustion takes over (after a crank, or a re-fire in run-down)
START_FAILED              an attempt failed; cool-down, then retry or lockout
LOCKOUT                   attempts exhausted: starter locked out, fault; key off to reset
FAULT                     the engine stalled or did not stop after a fuel cut; key off to reset
========================  ===================================================================

``engine_request`` words: ``"run"`` keep fuelling; ``"stop"`` fuel cut, the ESS
may restart the engine by itself; ``"start"`` start sequence (crank, then
injection); ``"off"`` engine off, no automatic restart (key off, lockout).

The starter rule (issue item 4): the pinion is engaged only at an engine speed
``<= pinion_engage_speed_max_rpm`` (``pinion_engage_permitted``).  The paper's ESS
starter then keeps cranking the engine up to the idle target without injection
(section 4), so ``starter_permitted`` stays true above the engagement limit
*only* during one continuous crank that was engaged below it (CRANKING, then the
start of HANDOVER), below ``starter_speed_max_rpm``, inside ``crank_time_max_s``,
with fresh and valid inputs.  Once withdrawn it cannot come back above the
engagement limit.  Every restart request - key, operator, battery - reaches the
starter only through this path, so a request during run-down waits below the
engagement limit or re-fires the engine, and never meshes into a turning ring gear.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields
from enum import IntEnum, IntFlag
from operator import attrgetter
from typing import Literal

from supervisor.ess_params import EssParams

__all__ = [
    "EssState",
    "InhibitReason",
    "RestartReason",
    "EssInputs",
    "EssOutputs",
    "EssController",
    "describe_inhibit",
    "OPERATOR_CONTROLS",
    "START_PHASES",
    "ENGINE_REQUESTS",
]


class EssState(IntEnum):
    """ESS state machine state (``SUP_ESS_STATUS.EssState``)."""

    KEY_OFF = 0
    RUNNING = 1
    IDLE_COUNTDOWN = 2
    STOPPING = 3
    STOPPED = 4
    CRANKING = 5
    HANDOVER = 6
    START_FAILED = 7
    LOCKOUT = 8
    FAULT = 9


class InhibitReason(IntFlag):
    """Why the engine may not stop now (``SUP_ESS_STATUS.Inh*`` bits 0-15)."""

    NONE = 0
    OPERATOR_ACTIVE = 1 << 0
    NEUTRAL_DELAY = 1 << 1
    NOT_AT_IDLE = 1 << 2
    ENGINE_ON_TIME_SHORT = 1 << 3
    SOC_LOW = 1 << 4
    BATTERY_VOLTAGE_LOW = 1 << 5
    COOLANT_COLD = 1 << 6
    COOLANT_HOT = 1 << 7
    HYDRAULIC_DEMAND = 1 << 8
    STARTER_PROTECTION = 1 << 9
    STOPS_PER_HOUR_CAP = 1 << 10
    INPUT_STALE = 1 << 11
    INPUT_INVALID = 1 << 12
    FAULT = 1 << 13
    ESS_DISABLED = 1 << 14
    KEY_NOT_RUN = 1 << 15


class RestartReason(IntEnum):
    """Reason for the last engine restart (``SUP_ESS_STATUS.RestartReason``)."""

    NONE = 0
    OPERATOR_CONTROL = 1
    LOCK_LEVER_RELEASED = 2
    KEY_START = 3
    SOC_LOW = 4
    BATTERY_VOLTAGE_LOW = 5
    COOLANT_COLD = 6
    MAX_OFF_TIME = 7
    HYDRAULIC_DEMAND = 8
    RETRY = 9


OPERATOR_CONTROLS: tuple[str, ...] = (
    "joystick_left_x",
    "joystick_left_y",
    "joystick_right_x",
    "joystick_right_y",
    "travel_left",
    "travel_right",
)
START_PHASES: tuple[str, ...] = ("idle", "cranking", "handover", "running", "failed")
ENGINE_REQUESTS: tuple[str, ...] = ("run", "stop", "start", "off")

EngineRequest = Literal["run", "stop", "start", "off"]

# Bits that follow the operator's hands; their changes are not logged as events
# (they toggle with every joystick movement while digging).
_OPERATOR_BITS = InhibitReason.OPERATOR_ACTIVE | InhibitReason.NEUTRAL_DELAY
_RUNNING_STATES = (EssState.RUNNING, EssState.IDLE_COUNTDOWN)
_BIT: dict[str, int] = {r.name: int(r.value) for r in InhibitReason if r.name}


@dataclass(frozen=True)
class EssInputs:
    """One set of measurements for the ESS decision (units in names, controls as -1..1 fractions).

    ``key``: 0 off, 1 on/run, 2 start.  ``lock_lever_engaged``: hydraulics locked
    out (safe to stop).  ``soc_estimate``: the supervisor's estimate, never the
    plant's truth.  ``start_phase``: from the start manager, one of
    :data:`START_PHASES`.  ``inputs_stale`` / ``inputs_invalid``: from the receive
    monitor (timeouts, counters, CRCs, plausibility).
    """

    t_s: float
    engine_speed_rpm: float
    key: int
    joystick_left_x: float
    joystick_left_y: float
    joystick_right_x: float
    joystick_right_y: float
    travel_left: float
    travel_right: float
    lock_lever_engaged: bool
    seat_occupied: bool
    hydraulic_demand_frac: float
    soc_estimate: float
    battery_voltage_V: float
    coolant_temp_C: float
    inputs_stale: bool
    inputs_invalid: bool
    start_phase: str
    ess_enabled: bool
    last_crank_min_voltage_V: float = math.inf  # lowest battery voltage of the last crank (inf: no crank yet)


@dataclass(frozen=True)
class EssOutputs:
    """The ESS decision for one step.

    ``starter_permitted``: the starter may be energised now (see the module
    docstring for the rule above the engagement limit).  ``pinion_engage_permitted``:
    the pinion may be meshed now (engine speed at or below the engagement limit,
    inputs fresh and valid, no lockout, no cool-down).  ``inhibit``: why the engine
    may not stop now.  ``restart_reason``: the last restart's reason.  ``events``:
    decisions in words, for the caller to log at INFO.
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


def describe_inhibit(inhibit: InhibitReason) -> str:
    """The names of the set inhibit bits, ``"SOC_LOW|COOLANT_COLD"`` (``"NONE"`` when clear)."""
    names = [r.name for r in InhibitReason if r and r in inhibit and r.name]
    return "|".join(names) if names else "NONE"


_FLOAT_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(EssInputs) if f.type in ("float", float) and f.name != "last_crank_min_voltage_V"
)


_float_values = attrgetter(*_FLOAT_FIELDS)


def _finite(inp: EssInputs) -> bool:
    """Every float input finite (``last_crank_min_voltage_V`` may be +inf: no crank yet)."""
    v = inp.last_crank_min_voltage_V
    if v != v or v == -math.inf:
        return False
    values = _float_values(inp)
    try:  # the common case in one step: a finite sum means every term is finite
        if math.isfinite(sum(values)):
            return True
    except Exception:  # noqa: BLE001 - a non-number, an int too large, a numpy overflow warning raised as error
        pass
    isfinite = math.isfinite  # the exact test (the sum also overflows for huge finite values)
    return all(isfinite(x) for x in values if isinstance(x, float))


class EssController:
    """The ESS state machine; one instance per engine.

    Parameters
    ----------
    params
        Thresholds and timings (``config/ess.toml``).

    Notes
    -----
    Deterministic: the same input sequence gives the same outputs.  Time is
    ``inp.t_s``; a step whose time goes backwards is treated as invalid input
    (no timer advances, no stop, no starter).
    """

    def __init__(self, params: EssParams) -> None:
        self.p = params
        st = params.stop
        self._controls = tuple(  # (name, getter, dead band) of each operator control
            (name, attrgetter(name), st.travel_dead_band_frac if name.startswith("travel") else st.joystick_dead_band_frac)
            for name in OPERATOR_CONTROLS
        )
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget everything (power-on state: KEY_OFF, counters zero)."""
        self.state = EssState.KEY_OFF
        self._t_last: float | None = None
        self._t_state: float = -math.inf
        self._quiet_since: float | None = None
        self._running_since: float | None = None
        self._off_since: float | None = None
        self._stop_times: deque[float] = deque()
        self._pending: RestartReason = RestartReason.NONE
        self._pending_text: str = ""
        self._pending_t: float | None = None
        self._withheld_logged = False
        self._restart_reason = RestartReason.NONE
        self._crank_t0: float | None = None
        self._refire = False
        self._no_refire = False
        self._attempts_this_start = 0
        self._cooldown_until: float = -math.inf
        self._lever_seen_engaged = False
        self._low_since: dict[str, float] = {}
        self._last_logged_inhibit = InhibitReason.NONE
        self._out_key: tuple[object, ...] = ()
        self._out: EssOutputs | None = None
        self._starter_prev = False
        self._fault_request: EngineRequest = "off"
        self._key_refusal_logged = False
        self.stops = 0
        self.restarts = 0
        self.start_attempts = 0
        self.failed_starts = 0

    # ------------------------------------------------------------------ helpers

    def _goto(self, state: EssState, t: float, events: list[str], why: str) -> None:
        if state is not self.state:
            events.append(f"{self.state.name} -> {state.name}: {why}")
            self.state = state
            self._t_state = t

    def _quiet(self, inp: EssInputs) -> bool:
        """Operator neutral (every control within its dead band) or lock lever engaged."""
        if inp.lock_lever_engaged:
            return True
        _, value, band = self._most_active(inp)
        return abs(value) <= band

    def _most_active(self, inp: EssInputs) -> tuple[str, float, float]:
        """The control furthest beyond its dead band (name, value, dead band)."""
        best = ("", 0.0, 0.0)
        best_excess = -math.inf
        for name, get, band in self._controls:
            value = float(get(inp))
            excess = abs(value) - band
            if excess > best_excess:
                best, best_excess = (name, value, band), excess
        return best

    def _stops_last_hour(self, t: float) -> int:
        while self._stop_times and self._stop_times[0] <= t - 3600.0:
            self._stop_times.popleft()
        return len(self._stop_times)

    def _engage_ok(self, inp: EssInputs, invalid: bool) -> bool:
        return (
            not invalid
            and not inp.inputs_stale
            and inp.engine_speed_rpm <= self.p.starter.pinion_engage_speed_max_rpm
            and inp.t_s >= self._cooldown_until
            and self.state not in (EssState.LOCKOUT, EssState.FAULT)
        )

    def _inhibit(self, inp: EssInputs, invalid: bool) -> InhibitReason:
        """Every reason the engine may not stop now.

        Accumulated as a plain int and converted once: IntFlag ``|=`` costs
        microseconds a bit, and this runs twice per control period."""
        p, t = self.p, inp.t_s
        R = _BIT
        inh = 0
        if inp.inputs_stale:
            inh |= R["INPUT_STALE"]
        if invalid:
            inh |= R["INPUT_INVALID"]
        if not inp.ess_enabled:
            inh |= R["ESS_DISABLED"]
        if inp.key != 1:
            inh |= R["KEY_NOT_RUN"]
        if self.state in (EssState.FAULT, EssState.LOCKOUT):
            inh |= R["FAULT"]
        if self.state is EssState.LOCKOUT or t < self._cooldown_until:
            inh |= R["STARTER_PROTECTION"]
        if self._stops_last_hour(t) >= p.stop.stops_per_hour_max:
            inh |= R["STOPS_PER_HOUR_CAP"]
        if invalid:
            return InhibitReason(inh)  # the measured values cannot be compared
        if self._quiet_since is None:
            inh |= R["OPERATOR_ACTIVE"]
        elif t - self._quiet_since < p.stop.neutral_delay_s:
            inh |= R["NEUTRAL_DELAY"]
        if self.state in _RUNNING_STATES:
            if not (p.engine.idle_speed_min_rpm <= inp.engine_speed_rpm <= p.engine.idle_speed_max_rpm):
                inh |= R["NOT_AT_IDLE"]
            if self._running_since is None or t - self._running_since < p.stop.engine_on_time_min_s:
                inh |= R["ENGINE_ON_TIME_SHORT"]
        if inp.soc_estimate < p.stop.soc_stop_min_frac:
            inh |= R["SOC_LOW"]
        if inp.battery_voltage_V < p.stop.battery_voltage_stop_min_V or inp.last_crank_min_voltage_V < p.stop.crank_voltage_stop_min_V:
            inh |= R["BATTERY_VOLTAGE_LOW"]
        if inp.coolant_temp_C < p.stop.coolant_stop_min_C:
            inh |= R["COOLANT_COLD"]
        if inp.coolant_temp_C > p.stop.coolant_stop_max_C:
            inh |= R["COOLANT_HOT"]
        if inp.hydraulic_demand_frac > p.stop.hydraulic_demand_stop_max_frac:
            inh |= R["HYDRAULIC_DEMAND"]
        return InhibitReason(inh)

    def _inhibit_words(self, inp: EssInputs, inh: InhibitReason) -> str:
        """The non-operator inhibit bits with the values behind them."""
        p = self.p
        words = {
            InhibitReason.NOT_AT_IDLE: f"engine {inp.engine_speed_rpm:.0f} rpm outside idle band {p.engine.idle_speed_min_rpm:.0f}-{p.engine.idle_speed_max_rpm:.0f} rpm",
            InhibitReason.ENGINE_ON_TIME_SHORT: f"engine on for less than {p.stop.engine_on_time_min_s:.1f} s",
            InhibitReason.SOC_LOW: f"SoC {inp.soc_estimate:.3f} < {p.stop.soc_stop_min_frac:.3f}",
            InhibitReason.BATTERY_VOLTAGE_LOW: (
                f"battery {inp.battery_voltage_V:.2f} V < {p.stop.battery_voltage_stop_min_V:.2f} V"
                if inp.battery_voltage_V < p.stop.battery_voltage_stop_min_V
                else f"last crank sagged to {inp.last_crank_min_voltage_V:.2f} V < {p.stop.crank_voltage_stop_min_V:.2f} V"
            ),
            InhibitReason.COOLANT_COLD: f"coolant {inp.coolant_temp_C:.1f} C < {p.stop.coolant_stop_min_C:.1f} C",
            InhibitReason.COOLANT_HOT: f"coolant {inp.coolant_temp_C:.1f} C > {p.stop.coolant_stop_max_C:.1f} C",
            InhibitReason.HYDRAULIC_DEMAND: f"hydraulic demand {inp.hydraulic_demand_frac:.2f} > {p.stop.hydraulic_demand_stop_max_frac:.2f}",
            InhibitReason.STARTER_PROTECTION: "starter protection (cool-down or lockout)",
            InhibitReason.STOPS_PER_HOUR_CAP: f"{len(self._stop_times)} stops in the last hour (cap {p.stop.stops_per_hour_max})",
            InhibitReason.INPUT_STALE: "an input is stale",
            InhibitReason.INPUT_INVALID: "an input is invalid",
            InhibitReason.FAULT: "a fault is active",
            InhibitReason.ESS_DISABLED: "ESS disabled",
            InhibitReason.KEY_NOT_RUN: f"key {inp.key} not in run",
        }
        return ", ".join(f"{r.name} ({w})" for r, w in words.items() if r in inh)

    def _debounced_low(self, name: str, low: bool, t: float) -> bool:
        if not low:
            self._low_since.pop(name, None)
            return False
        since = self._low_since.setdefault(name, t)
        return t - since >= self.p.restart.battery_restart_debounce_s

    def _restart_trigger(self, inp: EssInputs) -> tuple[RestartReason, str, bool]:
        """The first restart trigger that holds, its words, and whether it is operator-initiated."""
        p, t = self.p, inp.t_s
        soc_low = self._debounced_low("soc", inp.soc_estimate < p.restart.soc_restart_below_frac, t)
        volt_low = self._debounced_low("volt", inp.battery_voltage_V < p.restart.battery_voltage_restart_below_V, t)
        cold = self._debounced_low("coolant", inp.coolant_temp_C < p.restart.coolant_restart_below_C, t)
        if inp.key == 2:
            return RestartReason.KEY_START, "key start", True
        if inp.lock_lever_engaged:
            self._lever_seen_engaged = True
        elif self._lever_seen_engaged:
            return RestartReason.LOCK_LEVER_RELEASED, "lock lever released", True
        if not inp.lock_lever_engaged:
            name, value, band = self._most_active(inp)
            if abs(value) > band:
                return RestartReason.OPERATOR_CONTROL, f"{name} {value:+.2f} beyond dead band {band:.2f}", True
        if inp.hydraulic_demand_frac > p.restart.hydraulic_demand_restart_above_frac:
            return (
                RestartReason.HYDRAULIC_DEMAND,
                f"hydraulic demand {inp.hydraulic_demand_frac:.2f} > {p.restart.hydraulic_demand_restart_above_frac:.2f}",
                False,
            )
        if soc_low:
            return RestartReason.SOC_LOW, f"SoC {inp.soc_estimate:.3f} < {p.restart.soc_restart_below_frac:.3f}", False
        if volt_low:
            return (
                RestartReason.BATTERY_VOLTAGE_LOW,
                f"battery {inp.battery_voltage_V:.2f} V < {p.restart.battery_voltage_restart_below_V:.2f} V",
                False,
            )
        if cold:
            return RestartReason.COOLANT_COLD, f"coolant {inp.coolant_temp_C:.1f} C < {p.restart.coolant_restart_below_C:.1f} C", False
        if self._off_since is not None and t - self._off_since >= p.restart.engine_off_time_max_s:
            return RestartReason.MAX_OFF_TIME, f"engine off {t - self._off_since:.0f} s >= {p.restart.engine_off_time_max_s:.0f} s", False
        return RestartReason.NONE, "", False

    def _start_crank(self, inp: EssInputs, reason: RestartReason, events: list[str], why: str) -> None:
        self.start_attempts += 1
        self._attempts_this_start += 1
        self._crank_t0 = inp.t_s
        self._refire = False
        self._restart_reason = reason
        self._goto(
            EssState.CRANKING,
            inp.t_s,
            events,
            f"{why}; crank attempt {self._attempts_this_start}/{self.p.starter.start_attempts_max} at {inp.engine_speed_rpm:.0f} rpm",
        )

    def _fail_start(self, inp: EssInputs, events: list[str], why: str) -> None:
        self.failed_starts += 1
        self._crank_t0 = None
        self._cooldown_until = inp.t_s + self.p.starter.attempt_cooldown_s
        if self._attempts_this_start >= self.p.starter.start_attempts_max:
            self._cooldown_until = inp.t_s + self.p.starter.lockout_cooldown_s
            self._goto(
                EssState.LOCKOUT,
                inp.t_s,
                events,
                f"start failed ({why}); {self._attempts_this_start} attempts used: starter locked out, "
                f"cool-down {self.p.starter.lockout_cooldown_s:.0f} s, key off to reset",
            )
        else:
            self._goto(
                EssState.START_FAILED,
                inp.t_s,
                events,
                f"start failed ({why}); retry after {self.p.starter.attempt_cooldown_s:.1f} s cool-down",
            )

    def _engine_ready(self, inp: EssInputs, events: list[str]) -> None:
        latency = f"; {inp.t_s - self._pending_t:.2f} s after the restart trigger" if self._pending_t is not None else ""
        self._running_since = inp.t_s
        self._attempts_this_start = 0
        self._crank_t0 = None
        self._refire = False
        self._off_since = None
        self._pending = RestartReason.NONE
        self._pending_t = None
        self._quiet_since = None
        self._goto(EssState.RUNNING, inp.t_s, events, f"engine ready at {inp.engine_speed_rpm:.0f} rpm{latency}")

    def _request_restart(self, inp: EssInputs, invalid: bool, events: list[str]) -> None:
        """STOPPING / STOPPED: act on a restart trigger (re-fire, wait, or crank)."""
        p = self.p
        if self._pending is RestartReason.NONE:
            if invalid or inp.inputs_stale:
                if not self._withheld_logged:
                    events.append("restart triggers not evaluated: inputs stale or invalid")
                    self._withheld_logged = True
                return
            reason, words, by_operator = self._restart_trigger(inp)
            if reason is RestartReason.NONE:
                self._withheld_logged = False
                return
            # No automatic start with nobody in the seat and the hydraulics live.
            if reason is RestartReason.KEY_START:
                safe = True
            elif by_operator:
                safe = inp.seat_occupied
            else:
                safe = inp.seat_occupied or inp.lock_lever_engaged
            if not safe:
                if not self._withheld_logged:
                    events.append(f"restart withheld ({words}): seat empty" + ("" if by_operator else " and lock lever released"))
                    self._withheld_logged = True
                return
            self._withheld_logged = False
            self._pending, self._pending_text, self._pending_t = reason, words, inp.t_s
            self.restarts += 1
            self._restart_reason = reason
            events.append(f"restart: {words}")
        speed = inp.engine_speed_rpm
        if self.state is EssState.STOPPING and speed >= p.engine.refire_speed_min_rpm and not invalid and not self._no_refire:
            self._refire = True
            self._crank_t0 = None
            self._goto(EssState.HANDOVER, inp.t_s, events, f"re-fire during run-down at {speed:.0f} rpm ({self._pending_text})")
            return
        if self._engage_ok(inp, invalid):
            self._start_crank(inp, self._pending, events, self._pending_text)
            return
        if not self._withheld_logged:
            if speed > p.starter.pinion_engage_speed_max_rpm:
                events.append(f"restart waits: engine {speed:.0f} rpm above pinion engagement {p.starter.pinion_engage_speed_max_rpm:.0f} rpm")
            else:
                events.append("restart waits: starter not permitted (inputs or cool-down)")
            self._withheld_logged = True

    # ------------------------------------------------------------------ step

    def update(self, inp: EssInputs) -> EssOutputs:
        """Advance the state machine by one measurement set and decide.

        Parameters
        ----------
        inp
            Measurements; ``inp.t_s`` is the time (s) of this set.

        Returns
        -------
        EssOutputs
            The decision, with ``events`` describing any state change in words.
        """
        p = self.p
        events: list[str] = []
        t = inp.t_s
        invalid = (
            inp.inputs_invalid
            or not _finite(inp)
            or inp.key not in (0, 1, 2)
            or inp.start_phase not in START_PHASES
            or (self._t_last is not None and t < self._t_last)
        )
        if not invalid:
            self._t_last = t
        speed = inp.engine_speed_rpm

        # Operator quiet timer (neutral or lock lever), reset by any invalid input.
        quiet = False
        if not invalid:
            quiet = self._quiet(inp)
        if quiet:
            if self._quiet_since is None:
                self._quiet_since = t
        else:
            self._quiet_since = None

        # Key off ends everything (lockout and fault are reset; a cool-down keeps running).
        if not invalid and inp.key == 0 and self.state is not EssState.KEY_OFF:
            self._pending, self._pending_t, self._refire, self._crank_t0 = RestartReason.NONE, None, False, None
            self._attempts_this_start = 0
            self._running_since = None
            self._off_since = None
            self._goto(EssState.KEY_OFF, t, events, "key off")

        st = self.state
        inh_running: InhibitReason | None = None  # the running branch's inhibit set, reused below if no transition
        if st is EssState.KEY_OFF:
            if not invalid and inp.key == 2:
                if self._engage_ok(inp, invalid):
                    self._key_refusal_logged = False
                    self._pending_t = t
                    self._start_crank(inp, RestartReason.KEY_START, events, "key start")
                elif not self._key_refusal_logged:
                    left = max(0.0, self._cooldown_until - t)
                    events.append(
                        f"key start refused: engine {speed:.0f} rpm, inputs stale={inp.inputs_stale}, starter cool-down {left:.0f} s left"
                    )
                    self._key_refusal_logged = True
            elif not invalid and inp.key == 1 and speed >= p.engine.idle_speed_min_rpm:
                self._pending_t = None
                self._engine_ready(inp, events)
            if inp.key != 2:
                self._key_refusal_logged = False

        elif st in _RUNNING_STATES:
            if not invalid and speed < p.engine.stall_speed_rpm:
                self._fault_request = "off"
                self._goto(EssState.FAULT, t, events, f"engine stalled: {speed:.0f} rpm < {p.engine.stall_speed_rpm:.0f} rpm without a stop request")
            else:
                inh = inh_running = self._inhibit(inp, invalid)
                if inh == InhibitReason.NONE:
                    self.stops += 1
                    self._stop_times.append(t)
                    self._off_since = t
                    self._lever_seen_engaged = inp.lock_lever_engaged
                    self._no_refire = False
                    self._low_since.clear()
                    self._pending, self._pending_t = RestartReason.NONE, None
                    self._withheld_logged = False
                    why = "lock lever engaged" if inp.lock_lever_engaged else "operator neutral"
                    self._goto(
                        EssState.STOPPING,
                        t,
                        events,
                        f"stop: {why} {t - (t if self._quiet_since is None else self._quiet_since):.1f} s, engine {speed:.0f} rpm, "
                        f"on {t - (t if self._running_since is None else self._running_since):.1f} s, SoC {inp.soc_estimate:.3f}, "
                        f"{inp.battery_voltage_V:.2f} V, coolant {inp.coolant_temp_C:.1f} C, "
                        f"hydraulic demand {inp.hydraulic_demand_frac:.2f}; fuel cut",
                    )
                elif inh == InhibitReason.NEUTRAL_DELAY:
                    if self.state is not EssState.IDLE_COUNTDOWN:  # (the words only on a change)
                        self._goto(EssState.IDLE_COUNTDOWN, t, events, f"operator quiet, stop in {p.stop.neutral_delay_s - (t - (t if self._quiet_since is None else self._quiet_since)):.1f} s")
                elif self.state is not EssState.RUNNING:
                    self._goto(EssState.RUNNING, t, events, f"stop inhibited: {describe_inhibit(inh)}")

        elif st is EssState.STOPPING:
            self._request_restart(inp, invalid, events)
            if self.state is EssState.STOPPING and not invalid:
                if speed <= p.engine.engine_stopped_speed_max_rpm:
                    self._goto(EssState.STOPPED, t, events, f"engine stopped ({speed:.0f} rpm) {t - self._t_state:.2f} s after the fuel cut")
                elif t - self._t_state > p.engine.rundown_time_max_s and speed > p.engine.engine_stopped_speed_max_rpm:
                    self._fault_request = "run"
                    self._goto(EssState.FAULT, t, events, f"engine still at {speed:.0f} rpm {t - self._t_state:.1f} s after the fuel cut")

        elif st is EssState.STOPPED:
            self._request_restart(inp, invalid, events)

        elif st is EssState.CRANKING:
            crank_time = t - (self._crank_t0 if self._crank_t0 is not None else t)
            if invalid or inp.inputs_stale:
                self._fail_start(inp, events, "inputs stale or invalid during the crank")
            elif inp.start_phase == "failed":
                self._fail_start(inp, events, f"start manager reports failure at {speed:.0f} rpm")
            elif inp.start_phase == "handover" or speed >= p.engine.idle_speed_min_rpm:
                self._goto(EssState.HANDOVER, t, events, f"crank reached {speed:.0f} rpm in {crank_time:.2f} s; combustion takes over")
            elif crank_time > p.starter.crank_time_max_s:
                self._fail_start(inp, events, f"crank time {p.starter.crank_time_max_s:.1f} s exceeded at {speed:.0f} rpm")

        elif st is EssState.HANDOVER:
            if self._refire:
                if not invalid and speed >= p.engine.idle_speed_min_rpm and inp.start_phase in ("running", "idle"):
                    self._engine_ready(inp, events)
                elif invalid or speed < p.engine.refire_speed_min_rpm or t - self._t_state > p.starter.handover_time_max_s:
                    # The re-fire did not catch: cut fuel again and crank once the engine is slow enough.
                    self._refire = False
                    self._no_refire = True
                    self._goto(EssState.STOPPING, t, events, f"re-fire did not catch ({speed:.0f} rpm); wait for the pinion engagement speed")
                    self._t_state = t
            else:
                t0 = self._crank_t0 if self._crank_t0 is not None else t
                if invalid or inp.inputs_stale:
                    self._fail_start(inp, events, "inputs stale or invalid during the handover")
                elif inp.start_phase == "failed":
                    self._fail_start(inp, events, f"start manager reports failure at {speed:.0f} rpm")
                elif speed >= p.engine.idle_speed_min_rpm and inp.start_phase in ("running", "idle"):
                    self._engine_ready(inp, events)
                elif t - t0 > p.starter.crank_time_max_s + p.starter.handover_time_max_s:
                    self._fail_start(inp, events, f"engine not ready {t - t0:.1f} s after crank start ({speed:.0f} rpm)")

        elif st is EssState.START_FAILED:
            if not invalid and speed >= p.engine.idle_speed_min_rpm and inp.start_phase in ("running", "idle"):
                # The engine caught after all (late fire): it runs, but the cool-down stays.
                self._engine_ready(inp, events)
            elif self._engage_ok(inp, invalid):
                self._start_crank(inp, RestartReason.RETRY, events, "retry after cool-down")

        elif st is EssState.LOCKOUT:
            pass  # only key off leaves (handled above)

        elif st is EssState.FAULT:
            pass  # only key off leaves (handled above)

        # ------------------------------------------------------------ outputs
        # (without a transition the state and the timers _inhibit reads are as they were)
        inhibit = inh_running if inh_running is not None and self.state is st else self._inhibit(inp, invalid)
        changed = (int(inhibit) ^ int(self._last_logged_inhibit)) & ~int(_OPERATOR_BITS)  # plain ints: cheap
        if changed and self.state in _RUNNING_STATES:
            added = inhibit & changed
            removed = self._last_logged_inhibit & changed
            if added:
                events.append(f"stop inhibited: {self._inhibit_words(inp, added)}")
            if removed:
                events.append(f"stop inhibit cleared: {describe_inhibit(removed)}")
            self._last_logged_inhibit = inhibit
        elif self.state in _RUNNING_STATES:
            self._last_logged_inhibit = inhibit
        engage_ok = self._engage_ok(inp, invalid)
        starter = False
        if self.state is EssState.CRANKING or (self.state is EssState.HANDOVER and not self._refire):
            t0 = self._crank_t0 if self._crank_t0 is not None else t
            starter = (
                not invalid
                and not inp.inputs_stale
                and t >= self._cooldown_until
                and speed <= p.starter.starter_speed_max_rpm
                and t - t0 <= p.starter.crank_time_max_s
                and (speed <= p.starter.pinion_engage_speed_max_rpm or self._starter_prev)
            )
        self._starter_prev = starter

        state = self.state
        if state in _RUNNING_STATES:
            request: EngineRequest = "run"
        elif state in (EssState.STOPPING, EssState.STOPPED, EssState.START_FAILED):
            request = "stop"
        elif state is EssState.CRANKING:
            request = "start"
        elif state is EssState.HANDOVER:
            request = "run" if self._refire else "start"
        elif state is EssState.FAULT:
            request = self._fault_request
        else:
            request = "off"
        key = (state, request, starter, engage_ok, inhibit, self._restart_reason, self.stops, self.restarts, self.start_attempts, self.failed_starts)
        if not events and key == self._out_key and self._out is not None:
            return self._out  # the same decision as the last step (immutable): not built again
        out = EssOutputs(*key, events=tuple(events))
        self._out_key, self._out = key, (None if events else out)
        return out
