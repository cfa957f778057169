"""The ESS state machine: one handler per state, and the starter rule.

One concept in one file (over 600 lines): the handlers, the restart triggers and the
outputs all read and write the same timers and counters of one machine.

A pure, clock-free state machine.  :meth:`EssController.update` takes one set of
measurements (:class:`~supervisor.stop_start.records.EssInputs`, time ``t_s``
taken from the measurements) and returns the decision
(:class:`~supervisor.stop_start.records.EssOutputs`); nothing here reads the wall
clock or does I/O.  The supervisor node wraps it: it ANDs ``starter_permitted``
into every starter command (and ``pinion_engage_permitted`` into the solenoid
engagement), sends the ESS status message and logs ``events`` at INFO.

Style after FASTSim's stop-start controller: the reasons why the engine must
stay on are a set of named flags (:class:`~supervisor.codes.InhibitReason`),
recomputed and reported every step, so that every decision can say why.

States (:class:`~supervisor.codes.EssState`, codes fixed by ``dbc/ess.dbc``); they
refine the four engine modes of the paper's companion work - normal power
(RUNNING), idle (IDLE_COUNTDOWN), stop (STOPPING, STOPPED) and start (CRANKING,
HANDOVER).  Each has its handler, ``EssController._on_<state>``:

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
FAULT                     the engine stalled, did not stop after a fuel cut, or started
                          unexpectedly; key off to reset
========================  ===================================================================

Engine speed is watched in every state.  RUNNING / IDLE_COUNTDOWN: below the stall speed is a
fault; STOPPING: still turning after the run-down time is a fault; CRANKING / HANDOVER: the start
must reach idle in time; and in every state where the ESS does not turn the engine (KEY_OFF with
the key on, STOPPING, STOPPED, START_FAILED, LOCKOUT), an engine that has run down to the pinion
engagement speed and then turns faster than ``unexpected_start_speed_rpm`` - or, once it has been
at rest (at most ``engine_stopped_speed_max_rpm`` for ``at_rest_time_s``: the run-down's rocking is
over), faster than ``unexpected_start_at_rest_speed_rpm`` - for ``unexpected_start_confirm_s`` on
end (the tooth-pitch speed spikes for a few samples when the crank reverses) has started
unexpectedly (a forged command, a stuck starter): FAULT, no fuel, starter off, the reason in words.

The starter itself is watched in every state but FAULT (and KEY_OFF with the key off, whose
request is already "off" and which key off would leave again at once): starter feedback
(``EssInputs.starter_feedback``: PLANT_ELEC SolenoidFb or PinionEngaged, fresh) while the node's
last starter command (``starter_cmd_t_s``) is older than ``starter_feedback_release_s`` is a
starter nobody here commanded - FAULT at that step, fuel off, starter off.  The rule is about the
node's own commands, not the state: in CRANKING and HANDOVER the node commands the starter (so the
feedback is its own), everywhere else - RUNNING, IDLE_COUNTDOWN, STOPPING, STOPPED, a re-fire,
START_FAILED, LOCKOUT, KEY_OFF with the key on - it does not.  A new process (a supervisor
restart, adoption, a conservative start) counts its own first inputs as its last command: it sends
the safe command from its first tick, so a starter the previous process had commanded has released
within the release time of that, and one that has not is stuck.

An identifier conflict (``EssInputs.id_conflict``, set by the node while a frame with one of its
own identifiers arrives from another sender) freezes the ESS decisions: no stop is begun
(``INPUT_INVALID`` in the inhibit set), no automatic restart or re-fire is begun, a crank under
way is failed (and not retried by itself: the request that began it may have been the forger's, so
the machine returns to STOPPED, or KEY_OFF for a key start, and cranks again only on a request seen
afresh once the conflict has cleared and the cool-down has run), the starter and the pinion are
not permitted (so a key start waits too).  The
engine request stays what the state has: a running engine keeps running (stopping it is itself
a decision, and a forger must not be able to stop the machine), a stopped engine stays stopped
(fuel off) - key off still ends everything, and the unexpected-start and stall watches go on.

Every step: validity of the inputs, the operator quiet timer, "key off ends
everything", then the handler of the present state (transitions), then the
outputs (inhibit set and its change words, starter and pinion permissions, the
engine request).

The starter rule: the pinion is engaged only at an engine speed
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
from collections.abc import Callable
from dataclasses import fields
from operator import attrgetter

from ess.operator import JOYSTICKS, TRAVEL, OperatorControls
from supervisor.codes import EssState, InhibitReason, KeySwitch, RestartReason, StartPhase, describe_inhibit
from supervisor.ess_params import EssParams
from supervisor.stop_start.records import EngineRequest, EssInputs, EssOutputs

__all__ = ["EssController"]

# Bits that follow the operator's hands; their changes are not logged as events
# (they toggle with every joystick movement while digging).
_OPERATOR_BITS = InhibitReason.OPERATOR_ACTIVE | InhibitReason.NEUTRAL_DELAY
_RUNNING_STATES = (EssState.RUNNING, EssState.IDLE_COUNTDOWN)
_LATCHED_STATES = (EssState.FAULT, EssState.LOCKOUT)
# The states in which the ESS does not turn the engine (KEY_OFF only with the key on): once the
# engine has run down to the pinion engagement speed in one of them, turning faster than
# unexpected_start_speed_rpm is an unexpected start (issue 15: a forged command, a stuck starter).
_ENGINE_STILL_STATES = (EssState.KEY_OFF, EssState.STOPPING, EssState.STOPPED, EssState.START_FAILED, EssState.LOCKOUT)
_BIT: dict[str, int] = {r.name: int(r.value) for r in InhibitReason if r.name}
_KEYS = tuple(KeySwitch)
_START_PHASES = tuple(StartPhase)
_ENGINE_READY_PHASES = (StartPhase.RUNNING, StartPhase.IDLE)

# (checked apart: last_crank_min_voltage_V may be +inf, "no crank yet"; coolant_temp_C may be NaN,
# "not known yet" - ET1 comes once a second, and a restarted supervisor must not hold the fuel off a
# running engine until it arrives: an unknown coolant temperature inhibits a stop, nothing else;
# starter_cmd_t_s is -inf until the node first commands the starter)
_FLOAT_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(EssInputs) if f.type in ("float", float) and f.name not in ("last_crank_min_voltage_V", "coolant_temp_C", "starter_cmd_t_s")
)
_float_values = attrgetter(*_FLOAT_FIELDS)
_operator_values = attrgetter(*JOYSTICKS, *TRAVEL)


def _all_finite(values: tuple[object, ...]) -> bool:
    """Every float of ``values`` finite (other types are not checked)."""
    try:  # the common case in one step: a finite sum means every term is finite
        if math.isfinite(sum(values)):  # type: ignore[arg-type]
            return True
    except Exception:  # noqa: BLE001 - a non-number, an int too large, a numpy overflow warning raised as error
        pass
    isfinite = math.isfinite  # the exact test (the sum also overflows for huge finite values)
    return all(isfinite(x) for x in values if isinstance(x, float))


def _operator_valid(op: OperatorControls) -> bool:
    """Every control finite and the key in one of its positions."""
    return _all_finite(_operator_values(op)) and op.key in _KEYS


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
            [(name, attrgetter(name), st.joystick_dead_band_frac) for name in JOYSTICKS]
            + [(name, attrgetter(name), st.travel_dead_band_frac) for name in TRAVEL]
        )
        # the transitions of each state: handler(inputs, invalid, events) -> the inhibit set
        # it computed (reused for the outputs when the state did not change) or None
        self._handlers: dict[EssState, Callable[[EssInputs, bool, list[str]], InhibitReason | None]] = {
            EssState.KEY_OFF: self._on_key_off,
            EssState.RUNNING: self._on_running,
            EssState.IDLE_COUNTDOWN: self._on_running,
            EssState.STOPPING: self._on_stopping,
            EssState.STOPPED: self._on_stopped,
            EssState.CRANKING: self._on_cranking,
            EssState.HANDOVER: self._on_handover,
            EssState.START_FAILED: self._on_start_failed,
            EssState.LOCKOUT: self._on_latched,
            EssState.FAULT: self._on_latched,
        }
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
        self._inside: dict[str, bool] = {}  # the bands with hysteresis a value is inside (see _band)
        self._last_logged_inhibit = InhibitReason.NONE
        self._out_key: tuple[object, ...] = ()
        self._out: EssOutputs | None = None
        self._starter_prev = False
        self._fault_request: EngineRequest = "off"
        self._key_refusal_logged = False
        self._op_checked: OperatorControls | None = None  # the operator record last checked, and its verdict
        self._op_valid = False
        self.stops = 0
        self.restarts = 0
        self.start_attempts = 0
        self.failed_starts = 0
        self._no_stop_until_key_off = False  # conservative start (protection state unknown)
        self._restored: dict[str, object] | None = None  # the snapshot restore() took, until adopt()
        self._run_down = False  # the engine came down to the engagement speed in this still state
        self._rest_since: float | None = None  # since when at or below the stopped speed (this still state)
        self._at_rest = False  # at rest for at_rest_time_s in this still state
        self._over_since: float | None = None  # since when above the unexpected-start limit (confirmation)
        self._listen_t: float | None = None  # the first inputs this instance saw (its node's first safe command)
        self._conflict = False  # the identifier conflict of the last step (its words on each change)

    # ------------------------------------------------------------------ helpers

    def _goto(self, state: EssState, t: float, events: list[str], why: str) -> None:
        if state is not self.state:
            events.append(f"{self.state.name} -> {state.name}: {why}")
            self.state = state
            self._t_state = t
            self._run_down = False
            self._rest_since, self._at_rest, self._over_since = None, False, None

    def _valid_operator(self, op: OperatorControls) -> bool:
        """:func:`_operator_valid`, once per operator record (it changes once per frame, not per step)."""
        if op is not self._op_checked:
            self._op_valid = _operator_valid(op)
            self._op_checked = op
        return self._op_valid

    def _invalid(self, inp: EssInputs) -> bool:
        """The inputs cannot be used: flagged invalid, not finite, an unknown key or phase, or time going back."""
        v = inp.last_crank_min_voltage_V  # may be +inf: no crank yet
        return (
            inp.inputs_invalid
            or v != v
            or v == -math.inf
            or inp.coolant_temp_C in (math.inf, -math.inf)  # (NaN: not known yet, see _FLOAT_FIELDS)
            or not _all_finite(_float_values(inp))
            or not (self._op_valid if inp.operator is self._op_checked else self._valid_operator(inp.operator))
            or inp.start_phase not in _START_PHASES
            or (self._t_last is not None and inp.t_s < self._t_last)
        )

    def _quiet(self, op: OperatorControls) -> bool:
        """Operator neutral (every control within its dead band, with hysteresis) or lock lever engaged."""
        if op.lock_lever_engaged:
            self._inside.pop("neutral", None)  # the controls are locked out: neutral entered afresh on release
            return True
        _, value, band = self._most_active(op)
        return self._band("neutral", abs(value), -math.inf, band, 0.0, self.p.hysteresis.dead_band_frac)

    def _band(self, name: str, value: float, lo: float, hi: float, h_lo: float, h_hi: float) -> bool:
        """``lo <= value <= hi`` to enter, ``lo - h_lo <= value <= hi + h_hi`` to stay (hysteresis)."""
        if self._inside.get(name, False):
            inside = lo - h_lo <= value <= hi + h_hi
        else:
            inside = lo <= value <= hi
        self._inside[name] = inside
        return inside

    def _most_active(self, op: OperatorControls) -> tuple[str, float, float]:
        """The control furthest beyond its dead band (name, value, dead band)."""
        best = ("", 0.0, 0.0)
        best_excess = -math.inf
        for name, get, band in self._controls:
            value = float(get(op))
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
            and self.state not in _LATCHED_STATES
            and not inp.id_conflict
        )

    def _inhibit(self, inp: EssInputs, invalid: bool) -> InhibitReason:
        """Every reason the engine may not stop now.

        Accumulated as a plain int and converted once (IntFlag ``|=`` is slower
        than int ``|=``, and this runs twice per control period)."""
        p, t = self.p, inp.t_s
        R = _BIT
        inh = 0
        if inp.inputs_stale:
            inh |= R["INPUT_STALE"]
        if invalid or inp.id_conflict:
            inh |= R["INPUT_INVALID"]
        if not inp.ess_enabled:
            inh |= R["ESS_DISABLED"]
        if inp.operator.key != KeySwitch.RUN:
            inh |= R["KEY_NOT_RUN"]
        if self.state in _LATCHED_STATES:
            inh |= R["FAULT"]
        if self.state is EssState.LOCKOUT or t < self._cooldown_until or self._no_stop_until_key_off:
            inh |= R["STARTER_PROTECTION"]
        if self._stops_last_hour(t) >= p.stop.stops_per_hour_max:
            inh |= R["STOPS_PER_HOUR_CAP"]
        if invalid:
            return InhibitReason(inh)  # the measured values cannot be compared
        if self._quiet_since is None:
            inh |= R["OPERATOR_ACTIVE"]
        elif t - self._quiet_since < p.stop.neutral_delay_s:
            inh |= R["NEUTRAL_DELAY"]
        h, band, inf = p.hysteresis, self._band, math.inf
        if self.state in _RUNNING_STATES:
            if not band("idle", inp.engine_speed_rpm, p.engine.idle_speed_min_rpm, p.engine.idle_speed_max_rpm, h.idle_speed_rpm, h.idle_speed_rpm):
                inh |= R["NOT_AT_IDLE"]
            if self._running_since is None or t - self._running_since < p.stop.engine_on_time_min_s:
                inh |= R["ENGINE_ON_TIME_SHORT"]
        else:
            self._inside.pop("idle", None)  # the idle band is entered afresh after every start
        if inp.coolant_temp_C != inp.coolant_temp_C:  # not known yet (ET1 not received)
            inh |= R["INPUT_STALE"]
        if not band("soc", inp.soc_estimate, p.stop.soc_stop_min_frac, inf, h.soc_frac, 0.0):
            inh |= R["SOC_LOW"]
        volt_ok = band("volt", inp.battery_voltage_V, p.stop.battery_voltage_stop_min_V, inf, h.battery_voltage_V, 0.0)
        crank_ok = band("crank_volt", inp.last_crank_min_voltage_V, p.stop.crank_voltage_stop_min_V, inf, h.crank_voltage_V, 0.0)
        if not (volt_ok and crank_ok):
            inh |= R["BATTERY_VOLTAGE_LOW"]
        if not band("coolant_min", inp.coolant_temp_C, p.stop.coolant_stop_min_C, inf, h.coolant_C, 0.0):
            inh |= R["COOLANT_COLD"]
        if not band("coolant_max", inp.coolant_temp_C, -inf, p.stop.coolant_stop_max_C, 0.0, h.coolant_C):
            inh |= R["COOLANT_HOT"]
        if not band("demand", inp.hydraulic_demand_frac, -inf, p.stop.hydraulic_demand_stop_max_frac, 0.0, h.hydraulic_demand_frac):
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
            InhibitReason.INPUT_INVALID: "identifier conflict: a frame with this node's identifier came from another sender"
            if inp.id_conflict
            else "an input is invalid",
            InhibitReason.FAULT: "a fault is active",
            InhibitReason.ESS_DISABLED: "ESS disabled",
            InhibitReason.KEY_NOT_RUN: f"key {inp.operator.key} not in run",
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
        if inp.operator.key == KeySwitch.START:
            return RestartReason.KEY_START, "key start", True
        if inp.operator.lock_lever_engaged:
            self._lever_seen_engaged = True
        elif self._lever_seen_engaged:
            return RestartReason.LOCK_LEVER_RELEASED, "lock lever released", True
        if not inp.operator.lock_lever_engaged:
            name, value, band = self._most_active(inp.operator)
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

    def _fail_start(self, inp: EssInputs, events: list[str], why: str, *, retry: bool = True) -> None:
        """A failed attempt: cool-down, then a retry (START_FAILED), or LOCKOUT once the attempts are
        used up.  ``retry`` False (a crank cut by an identifier conflict): no retry by itself - back
        to STOPPED (an ESS restart; KEY_OFF for a key start), where only a request seen afresh
        cranks again, after the cool-down."""
        self.failed_starts += 1
        self._crank_t0 = None
        self._cooldown_until = inp.t_s + self.p.starter.attempt_cooldown_s
        if not retry and self._attempts_this_start < self.p.starter.start_attempts_max:
            back = EssState.STOPPED if self._off_since is not None else EssState.KEY_OFF
            self._pending, self._pending_t, self._withheld_logged = RestartReason.NONE, None, False
            self._goto(
                back,
                inp.t_s,
                events,
                f"start failed ({why}); not retried: the request may have been forged - a new one is needed once the "
                f"conflict has cleared, after the {self.p.starter.attempt_cooldown_s:.1f} s cool-down",
            )
        elif self._attempts_this_start >= self.p.starter.start_attempts_max:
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
            if inp.id_conflict:
                if not self._withheld_logged:
                    events.append("restart triggers not evaluated: identifier conflict (ESS decisions frozen)")
                    self._withheld_logged = True
                return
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
                safe = inp.operator.seat_occupied
            else:
                safe = inp.operator.seat_occupied or inp.operator.lock_lever_engaged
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
        if self.state is EssState.STOPPING and speed >= p.engine.refire_speed_min_rpm and not invalid and not self._no_refire and not inp.id_conflict:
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
    # ------------------------------------------------------------------ one handler per state
    # handler(inp, invalid, events): the transitions out of its state; returns the inhibit set
    # when it computed one (RUNNING, IDLE_COUNTDOWN), else None.

    def _on_key_off(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:
        """KEY_OFF: a key start cranks (if the pinion may engage); key in run with the engine running is ready."""
        t, speed, key = inp.t_s, inp.engine_speed_rpm, inp.operator.key
        if not invalid and key == KeySwitch.START:
            if self._engage_ok(inp, invalid):
                self._key_refusal_logged = False
                self._pending_t = t
                self._start_crank(inp, RestartReason.KEY_START, events, "key start")
            elif not self._key_refusal_logged:
                left = max(0.0, self._cooldown_until - t)
                events.append(
                    f"key start refused: engine {speed:.0f} rpm, inputs stale={inp.inputs_stale}, "
                    f"identifier conflict={inp.id_conflict}, starter cool-down {left:.0f} s left"
                )
                self._key_refusal_logged = True
        elif not invalid and key == KeySwitch.RUN and speed >= self.p.engine.idle_speed_min_rpm:
            self._pending_t = None
            self._engine_ready(inp, events)
        if key != KeySwitch.START:
            self._key_refusal_logged = False
        return None

    def _on_running(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:
        """RUNNING / IDLE_COUNTDOWN: a stall is a fault; no inhibit stops the engine; only the delay counts down."""
        p, t, speed = self.p, inp.t_s, inp.engine_speed_rpm
        if not invalid and speed < p.engine.stall_speed_rpm:
            self._fault_request = "off"
            self._goto(EssState.FAULT, t, events, f"engine stalled: {speed:.0f} rpm < {p.engine.stall_speed_rpm:.0f} rpm without a stop request")
            return None
        inh = self._inhibit(inp, invalid)
        if inh == InhibitReason.NONE:
            self.stops += 1
            self._stop_times.append(t)
            self._off_since = t
            self._lever_seen_engaged = inp.operator.lock_lever_engaged
            self._no_refire = False
            self._low_since.clear()
            self._pending, self._pending_t = RestartReason.NONE, None
            self._withheld_logged = False
            self._goto(EssState.STOPPING, t, events, self._stop_words(inp))
        elif inh == InhibitReason.NEUTRAL_DELAY:
            if self.state is not EssState.IDLE_COUNTDOWN:  # (the words only on a change)
                quiet_for = t - (t if self._quiet_since is None else self._quiet_since)
                self._goto(EssState.IDLE_COUNTDOWN, t, events, f"operator quiet, stop in {p.stop.neutral_delay_s - quiet_for:.1f} s")
        elif self.state is not EssState.RUNNING:
            self._goto(EssState.RUNNING, t, events, f"stop inhibited: {describe_inhibit(inh)}")
        return inh

    def _stop_words(self, inp: EssInputs) -> str:
        t = inp.t_s
        why = "lock lever engaged" if inp.operator.lock_lever_engaged else "operator neutral"
        return (
            f"stop: {why} {t - (t if self._quiet_since is None else self._quiet_since):.1f} s, engine {inp.engine_speed_rpm:.0f} rpm, "
            f"on {t - (t if self._running_since is None else self._running_since):.1f} s, SoC {inp.soc_estimate:.3f}, "
            f"{inp.battery_voltage_V:.2f} V, coolant {inp.coolant_temp_C:.1f} C, "
            f"hydraulic demand {inp.hydraulic_demand_frac:.2f}; fuel cut"
        )

    def _on_stopping(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:
        """STOPPING: a restart trigger re-fires or cranks; else the engine stops, or it is a fault if it does not."""
        self._request_restart(inp, invalid, events)
        if self.state is EssState.STOPPING and not invalid:
            p, t, speed = self.p, inp.t_s, inp.engine_speed_rpm
            if speed <= p.engine.engine_stopped_speed_max_rpm:
                self._goto(EssState.STOPPED, t, events, f"engine stopped ({speed:.0f} rpm) {t - self._t_state:.2f} s after the fuel cut")
                self._run_down = True  # (at or below the stopped speed, so below the engagement speed)
            elif t - self._t_state > p.engine.rundown_time_max_s and speed > p.engine.engine_stopped_speed_max_rpm:
                self._fault_request = "run"
                self._goto(EssState.FAULT, t, events, f"engine still at {speed:.0f} rpm {t - self._t_state:.1f} s after the fuel cut")
        return None

    def _on_stopped(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:
        """STOPPED: watch the restart triggers."""
        self._request_restart(inp, invalid, events)
        return None

    def _on_cranking(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:
        """CRANKING: fail on bad inputs, a manager failure or the crank time; hand over in the band."""
        p, t, speed = self.p, inp.t_s, inp.engine_speed_rpm
        crank_time = t - (self._crank_t0 if self._crank_t0 is not None else t)
        if invalid or inp.inputs_stale:
            self._fail_start(inp, events, "inputs stale or invalid during the crank")
        elif inp.id_conflict:
            self._fail_start(inp, events, "identifier conflict during the crank: starter off", retry=False)
        elif inp.start_phase == StartPhase.FAILED:
            self._fail_start(inp, events, f"start manager reports failure at {speed:.0f} rpm")
        elif inp.start_phase == StartPhase.HANDOVER or speed >= p.engine.idle_speed_min_rpm:
            self._goto(EssState.HANDOVER, t, events, f"crank reached {speed:.0f} rpm in {crank_time:.2f} s; combustion takes over")
        elif crank_time > p.starter.crank_time_max_s:
            self._fail_start(inp, events, f"crank time {p.starter.crank_time_max_s:.1f} s exceeded at {speed:.0f} rpm")
        return None

    def _on_handover(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:
        """HANDOVER: ready at idle; a re-fire that does not catch goes back to STOPPING, a crank that does not fails."""
        p, t, speed = self.p, inp.t_s, inp.engine_speed_rpm
        ready = not invalid and speed >= p.engine.idle_speed_min_rpm and inp.start_phase in _ENGINE_READY_PHASES
        if self._refire:
            if ready:
                self._engine_ready(inp, events)
            elif invalid or speed < p.engine.refire_speed_min_rpm or t - self._t_state > p.starter.handover_time_max_s:
                # The re-fire did not catch: cut fuel again and crank once the engine is slow enough.
                self._refire = False
                self._no_refire = True
                self._goto(EssState.STOPPING, t, events, f"re-fire did not catch ({speed:.0f} rpm); wait for the pinion engagement speed")
                self._t_state = t
            return None
        t0 = self._crank_t0 if self._crank_t0 is not None else t
        if invalid or inp.inputs_stale:
            self._fail_start(inp, events, "inputs stale or invalid during the handover")
        elif inp.start_phase == StartPhase.FAILED:
            self._fail_start(inp, events, f"start manager reports failure at {speed:.0f} rpm")
        elif ready:
            self._engine_ready(inp, events)
        elif t - t0 > p.starter.crank_time_max_s + p.starter.handover_time_max_s:
            self._fail_start(inp, events, f"engine not ready {t - t0:.1f} s after crank start ({speed:.0f} rpm)")
        return None

    def _on_start_failed(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:
        """START_FAILED: a late fire makes the engine ready (the cool-down stays); else retry after the cool-down."""
        if not invalid and inp.engine_speed_rpm >= self.p.engine.idle_speed_min_rpm and inp.start_phase in _ENGINE_READY_PHASES:
            self._engine_ready(inp, events)
        elif self._engage_ok(inp, invalid):
            self._start_crank(inp, RestartReason.RETRY, events, "retry after cool-down")
        return None

    def _watch_unexpected_start(self, inp: EssInputs, events: list[str]) -> None:
        """A still state (the ESS does not turn the engine): run down to the engagement speed, then
        turning faster than the unexpected-start speed - or, once at rest, faster than the at-rest
        speed - is a FAULT (no fuel, starter off)."""
        p, t, speed = self.p, inp.t_s, inp.engine_speed_rpm
        e = p.engine
        if abs(speed) <= e.engine_stopped_speed_max_rpm:  # (the tooth-pitch speed may read a rock-back negative)
            if self._rest_since is None:
                self._rest_since = t
            if t - self._rest_since >= e.at_rest_time_s:
                self._at_rest = True
        else:
            self._rest_since = None
        if speed <= p.starter.pinion_engage_speed_max_rpm:
            self._run_down = True
        if self._run_down and speed > e.unexpected_start_speed_rpm:
            limit, how = e.unexpected_start_speed_rpm, "after it had run down"
        elif self._at_rest and speed > e.unexpected_start_at_rest_speed_rpm:
            limit, how = e.unexpected_start_at_rest_speed_rpm, f"after it had been at rest for {e.at_rest_time_s:.1f} s"
        else:
            self._over_since = None
            return
        # confirmed over unexpected_start_confirm_s: the tooth-pitch speed reads a few samples of
        # hundreds of rpm when the crank reverses after the run-down (config/ess.toml)
        if self._over_since is None:
            self._over_since = t
        if t - self._over_since < e.unexpected_start_confirm_s - 1e-9:  # (sampled times: 10 periods of 2 ms are 20 ms)
            return
        was = self.state.name
        self._fault_request = "off"
        self._goto(
            EssState.FAULT,
            t,
            events,
            f"unexpected start: engine turning at {speed:.0f} rpm > {limit:.0f} rpm for {(t - self._over_since) * 1e3:.0f} ms in {was} {how}, "
            f"with no start commanded; "
            f"fuel off, starter off, key off to reset",
        )

    def _watch_starter(self, inp: EssInputs, events: list[str]) -> None:
        """Every state but FAULT: starter feedback with no starter command of the node's own within
        the release time is a starter nobody here commanded - a FAULT (no fuel, starter off)."""
        if not inp.starter_feedback:
            return
        t, release = inp.t_s, self.p.starter.starter_feedback_release_s
        assert self._listen_t is not None  # (set before the watches run)
        last = max(inp.starter_cmd_t_s, self._listen_t)
        if t - last <= release:
            return
        ago = f"{t - inp.starter_cmd_t_s:.3f} s ago" if math.isfinite(inp.starter_cmd_t_s) else "never (this process)"
        was = self.state.name
        self._fault_request = "off"
        self._goto(
            EssState.FAULT,
            t,
            events,
            f"starter engaged with no start commanded: PLANT_ELEC feedback (solenoid or pinion engaged) in {was} while this "
            f"node's last starter command was {ago}, beyond the {release * 1e3:.0f} ms release time; fuel off, starter off, "
            f"key off to reset",
        )

    def _on_latched(self, inp: EssInputs, invalid: bool, events: list[str]) -> InhibitReason | None:  # noqa: ARG002
        """LOCKOUT / FAULT: only key off leaves (handled before the handlers)."""
        return None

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
        events: list[str] = []
        t = inp.t_s
        invalid = self._invalid(inp)
        if not invalid:
            self._t_last = t

        # Operator quiet timer (neutral or lock lever), reset by any invalid input.
        if not invalid and self._quiet(inp.operator):
            if self._quiet_since is None:
                self._quiet_since = t
        else:
            self._quiet_since = None

        # Key off ends everything (lockout and fault are reset; a cool-down keeps running).
        if not invalid and inp.operator.key == KeySwitch.OFF and self.state is not EssState.KEY_OFF:
            self._pending, self._pending_t, self._refire, self._crank_t0 = RestartReason.NONE, None, False, None
            self._attempts_this_start = 0
            self._running_since = None
            self._off_since = None
            self._no_stop_until_key_off = False
            self._goto(EssState.KEY_OFF, t, events, "key off")

        conflict = bool(inp.id_conflict)
        if conflict != self._conflict:
            self._conflict = conflict
            events.append(
                "identifier conflict: ESS decisions frozen (no stop, no automatic restart, starter and pinion off; "
                "a running engine keeps running, a stopped one stays stopped)"
                if conflict
                else "identifier conflict cleared: ESS decisions resume"
            )

        if self._listen_t is None:
            self._listen_t = t
        if not invalid and self.state is not EssState.FAULT:
            if self.state is EssState.KEY_OFF and inp.operator.key == KeySwitch.OFF:
                # the driver's own run-down; the request is "off" already, and key off ends every fault
                self._run_down, self._rest_since, self._at_rest, self._over_since = False, None, False, None
            else:
                self._watch_starter(inp, events)
                if self.state in _ENGINE_STILL_STATES:
                    self._watch_unexpected_start(inp, events)

        st = self.state
        inh_handler = self._handlers[st](inp, invalid, events)

        # (without a transition the state and the timers _inhibit reads are as they were)
        inhibit = inh_handler if inh_handler is not None and self.state is st else self._inhibit(inp, invalid)
        self._log_inhibit_changes(inp, inhibit, events)
        engage_ok = self._engage_ok(inp, invalid)
        starter = self._starter_permitted(inp, invalid)
        self._starter_prev = starter

        state = self.state
        key = (state, self._engine_request(), starter, engage_ok, inhibit, self._restart_reason, self.stops, self.restarts, self.start_attempts, self.failed_starts)
        if not events and key == self._out_key and self._out is not None:
            return self._out  # the same decision as the last step (immutable): not built again
        out = EssOutputs(*key, events=tuple(events))
        self._out_key, self._out = key, (None if events else out)
        return out

    # ------------------------------------------------------------------ outputs

    def _log_inhibit_changes(self, inp: EssInputs, inhibit: InhibitReason, events: list[str]) -> None:
        """Words for the non-operator inhibit bits that came or went while the engine runs."""
        if self.state not in _RUNNING_STATES:
            return
        changed = (int(inhibit) ^ int(self._last_logged_inhibit)) & ~int(_OPERATOR_BITS)  # plain ints
        if changed:
            added = inhibit & changed
            removed = self._last_logged_inhibit & changed
            if added:
                events.append(f"stop inhibited: {self._inhibit_words(inp, added)}")
            if removed:
                events.append(f"stop inhibit cleared: {describe_inhibit(removed)}")
        self._last_logged_inhibit = inhibit

    def _starter_permitted(self, inp: EssInputs, invalid: bool) -> bool:
        """The starter rule (module docstring): only in one continuous crank engaged below the limit."""
        if not (self.state is EssState.CRANKING or (self.state is EssState.HANDOVER and not self._refire)):
            return False
        p, t, speed = self.p, inp.t_s, inp.engine_speed_rpm
        t0 = self._crank_t0 if self._crank_t0 is not None else t
        return (
            not invalid
            and not inp.inputs_stale
            and t >= self._cooldown_until
            and speed <= p.starter.starter_speed_max_rpm
            and t - t0 <= p.starter.crank_time_max_s
            and (speed <= p.starter.pinion_engage_speed_max_rpm or self._starter_prev)
            and not inp.id_conflict
        )

    def _engine_request(self) -> EngineRequest:
        state = self.state
        if state in _RUNNING_STATES:
            return "run"
        if state in (EssState.STOPPING, EssState.STOPPED, EssState.START_FAILED):
            return "stop"
        if state is EssState.CRANKING:
            return "start"
        if state is EssState.HANDOVER:
            return "run" if self._refire else "start"
        if state is EssState.FAULT:
            return self._fault_request
        return "off"

    # ------------------------------------------------------------------ restart of the supervisor (issue 14)
    # The protection state outlives the process: snapshot() says what must survive, every time in
    # it relative to the snapshot's own t_s (the caller maps that onto a clock that survives the
    # process, supervisor/persist.py); restore() takes it back at the new process's t_s;
    # adopt() enters the state the machine is found in, from the first inputs.

    #: the layout of snapshot(); supervisor/persist.py refuses a state file of another
    SNAPSHOT_VERSION = 1

    def snapshot(self, t_s: float) -> dict[str, object]:
        """What a supervisor restart must not forget, as ages and remaining durations at ``t_s``."""
        return {
            "state": self.state.name,
            "refire": self._refire,
            "attempts_this_start": self._attempts_this_start,
            "cooldown_left_s": max(0.0, self._cooldown_until - t_s) if math.isfinite(self._cooldown_until) else 0.0,
            "stop_ages_s": [max(0.0, t_s - x) for x in self._stop_times],
            "off_age_s": None if self._off_since is None else max(0.0, t_s - self._off_since),
            "lever_seen_engaged": self._lever_seen_engaged,
            "restart_reason": self._restart_reason.name,
            "no_stop_until_key_off": self._no_stop_until_key_off,
            "stops": self.stops,
            "restarts": self.restarts,
            "start_attempts": self.start_attempts,
            "failed_starts": self.failed_starts,
        }

    def snapshot_key(self) -> tuple[object, ...]:
        """Changes exactly when :meth:`snapshot` would say something new (cheap: every tick)."""
        return (
            self.state,
            self._refire,
            self._attempts_this_start,
            self._cooldown_until,
            len(self._stop_times),
            self._stop_times[-1] if self._stop_times else None,
            self._off_since,
            self._lever_seen_engaged,
            self._restart_reason,
            self._no_stop_until_key_off,
        )

    def restore(self, snap: dict[str, object] | None, t_s: float, *, conservative: bool = False) -> None:
        """Take a :meth:`snapshot` back at ``t_s`` (the ages already grown by the time the process
        was away), or with ``conservative`` (no usable snapshot: a corrupt or foreign state file)
        start with the lockout cool-down running and no ESS stop until the next key cycle.

        ``snap`` None and not conservative: a clean first start (nothing to restore).  The state
        itself is entered by :meth:`adopt` at the first tick, from what the machine is found doing.
        """
        self.reset()
        if conservative:
            self._cooldown_until = t_s + self.p.starter.lockout_cooldown_s
            self._no_stop_until_key_off = True
            return
        if snap is None:
            return
        g = snap.get
        self._restored = dict(snap)
        self._attempts_this_start = int(g("attempts_this_start", 0))  # type: ignore[call-overload]
        left = float(g("cooldown_left_s", 0.0))  # type: ignore[arg-type]
        self._cooldown_until = t_s + left if left > 0.0 else -math.inf
        self._stop_times = deque(sorted(t_s - float(a) for a in g("stop_ages_s", ()) if float(a) < 3600.0))  # type: ignore[union-attr]
        off = g("off_age_s")
        self._off_since = None if off is None else t_s - float(off)  # type: ignore[arg-type]
        self._lever_seen_engaged = bool(g("lever_seen_engaged", False))
        self._restart_reason = RestartReason[str(g("restart_reason", "NONE"))]
        self._no_stop_until_key_off = bool(g("no_stop_until_key_off", False))
        self.stops = int(g("stops", 0))  # type: ignore[call-overload]
        self.restarts = int(g("restarts", 0))  # type: ignore[call-overload]
        self.start_attempts = int(g("start_attempts", 0))  # type: ignore[call-overload]
        self.failed_starts = int(g("failed_starts", 0))  # type: ignore[call-overload]

    def adopt(self, inp: EssInputs) -> list[str] | None:
        """Enter the state the machine is found in (the first tick of a new process); returns the
        decision in words, or None when the inputs cannot be used yet (nothing changed).  Needs the engine speed (``PLANT_CRANK``) and the key
        (``PLANT_OPERATOR``); nothing else, so a 1 s message cannot hold the fuel off (the
        handler of the state entered then runs with the inputs as they are, stale or invalid ones
        falling to its safe side).

        * key off: KEY_OFF (a key cycle ends every latched state anyway); every other rule is for
          the key in run or start (the operator wants the engine on);
        * LOCKOUT or FAULT before, engine not running: still latched (key off to reset);
        * engine at or above idle speed: KEY_OFF, whose handler makes the engine
          ready at this very tick (as at any start with the engine running);
        * engine turning at or above the re-fire speed: caught by re-firing
          (HANDOVER with the re-fire flag, the run-down restart path) - unless the run-down
          is the supervisor's own stop (STOPPING before), which then goes on;
        * engine below the re-fire speed, and before a stop it had made itself
          (STOPPING, STOPPED): STOPPED, so the next operator request restarts it as an ESS restart;
        * before in a crank (CRANKING, or HANDOVER of a crank): the crank was cut by the restart -
          a failed attempt (cool-down, then retry, or LOCKOUT when the attempts are used up);
        * START_FAILED before: START_FAILED (its cool-down restored);
        * anything else (no state, or the engine stalled while nobody controlled it): KEY_OFF.
        """
        if not math.isfinite(inp.engine_speed_rpm) or inp.operator.key not in _KEYS or (self._t_last is not None and inp.t_s < self._t_last):
            return None  # not yet: the caller holds the safe command and tries again next tick
        snap, self._restored = self._restored, None
        self._listen_t = inp.t_s  # (the process's first usable inputs: its node sent the safe command until now)
        events: list[str] = []
        p, t, speed, key = self.p, inp.t_s, inp.engine_speed_rpm, inp.operator.key
        prev = EssState[str(snap["state"])] if snap is not None else None
        refire_before = bool(snap.get("refire", False)) if snap is not None else False
        why = "supervisor restart"
        if key == KeySwitch.OFF:
            return events
        if prev in _LATCHED_STATES and speed < p.engine.idle_speed_min_rpm:
            assert prev is not None
            self._fault_request = "off"
            self._goto(prev, t, events, f"{why}: {prev.name} restored (key off to reset), engine {speed:.0f} rpm")
        elif speed >= p.engine.idle_speed_min_rpm:
            pass  # KEY_OFF's handler: engine ready (key in run)
        elif speed >= p.engine.refire_speed_min_rpm:
            if prev is EssState.STOPPING:
                self._goto(EssState.STOPPING, t, events, f"{why}: the ESS stop goes on, engine {speed:.0f} rpm")
            else:
                self._refire = True
                self._crank_t0 = None
                self._pending_t = t
                self._goto(EssState.HANDOVER, t, events, f"{why}: re-fire during run-down at {speed:.0f} rpm")
        elif prev in (EssState.STOPPING, EssState.STOPPED):
            if self._off_since is None:
                self._off_since = t
            self._goto(EssState.STOPPED, t, events, f"{why}: engine stopped by the ESS ({speed:.0f} rpm), restart on request")
        elif (prev is EssState.CRANKING or (prev is EssState.HANDOVER and not refire_before)):
            self._fail_start(inp, events, f"{why}: the crank under way was cut")
        elif prev is EssState.START_FAILED:
            self._goto(EssState.START_FAILED, t, events, f"{why}: START_FAILED restored, cool-down {max(0.0, self._cooldown_until - t):.1f} s left")
        return events
