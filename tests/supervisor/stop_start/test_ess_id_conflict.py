"""An identifier conflict (``EssInputs.id_conflict``, issue 15) freezes the ESS decisions: no stop
begun, no automatic restart or re-fire begun, a crank under way failed, starter and pinion not
permitted; the engine request stays the state's (a running engine keeps running, a stopped one
stays stopped); key off and the engine-speed watches go on; the words say so once per change."""

from __future__ import annotations

import dataclasses

from supervisor.codes import EssState, InhibitReason, KeySwitch, RestartReason, StartPhase
from supervisor.stop_start.controller import EssController
from ess_support import DT, inputs, params, running, stopped

P = params()
FROZEN = "identifier conflict: ESS decisions frozen"
CLEARED = "identifier conflict cleared: ESS decisions resume"


def _step(c: EssController, t: float, **kw: object):
    t = round(t + DT, 10)
    return c.update(inputs(t_s=t, **kw)), t


def test_running_with_every_stop_condition_met_does_not_stop_while_the_conflict_holds() -> None:
    c, t = running(), 0.0
    out, t = _step(c, t, id_conflict=True)
    assert any(e.startswith(FROZEN) for e in out.events)
    assert "a running engine keeps running, a stopped one stays stopped" in " ".join(out.events)
    said = 1
    while t < 3 * (P.stop.neutral_delay_s + P.stop.engine_on_time_min_s):
        out, t = _step(c, t, id_conflict=True)
        assert out.state is EssState.RUNNING and out.engine_request == "run", out
        assert InhibitReason.INPUT_INVALID in out.inhibit and not out.starter_permitted and not out.pinion_engage_permitted
        said += sum(e.startswith(FROZEN) for e in out.events)
    assert said == 1 and out.stops == 0  # the words once, at the change
    # the inhibit words name the conflict (logged when the bit came, in the first step above)
    c2 = running()
    out = c2.update(inputs(t_s=DT, id_conflict=True))
    assert any("INPUT_INVALID (identifier conflict: a frame with this node's identifier came from another sender)" in e for e in out.events)
    # cleared: the decisions resume - the stop conditions still hold, so the engine stops
    out, t = _step(c, t)
    assert CLEARED in out.events
    assert out.state is EssState.STOPPING and out.stops == 1 and out.engine_request == "stop"


def test_idle_countdown_goes_back_to_running_on_a_conflict() -> None:
    c, t = running(), 0.0
    while t < P.stop.engine_on_time_min_s + 1.0:  # the engine on long enough, the operator busy
        out, t = _step(c, t, lock_lever_engaged=False, joystick_left_y=0.6)
    out, t = _step(c, t, lock_lever_engaged=False)  # then quiet: the countdown begins
    assert out.state is EssState.IDLE_COUNTDOWN, out
    out, t = _step(c, t, lock_lever_engaged=False, id_conflict=True)
    assert out.state is EssState.RUNNING and "INPUT_INVALID" in " ".join(out.events)


def test_stopped_stays_stopped_no_restart_begun_then_the_request_is_taken_once_cleared() -> None:
    c, t = stopped()
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.6, start_phase=StartPhase.IDLE, id_conflict=True)
    assert out.state is EssState.STOPPED and out.engine_request == "stop"
    assert not out.starter_permitted and not out.pinion_engage_permitted
    assert out.restarts == 0 and out.restart_reason is RestartReason.NONE
    assert "restart triggers not evaluated: identifier conflict (ESS decisions frozen)" in out.events
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.6, start_phase=StartPhase.IDLE, id_conflict=True)
    assert out.events == () and out.state is EssState.STOPPED  # said once
    # the key too: a stopped engine stays stopped (the starter is off while the conflict holds)
    out, t = _step(c, t, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, id_conflict=True)
    assert out.state is EssState.STOPPED and not out.pinion_engage_permitted
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.6, start_phase=StartPhase.IDLE)
    assert CLEARED in out.events
    assert out.state is EssState.CRANKING and out.starter_permitted and out.restart_reason is RestartReason.LOCK_LEVER_RELEASED


def test_a_restart_pending_before_the_conflict_waits_and_cranks_once_cleared() -> None:
    c, t = stopped()
    # requested while the engine still turns above the engagement speed: pending, waiting
    out, t = _step(c, t, engine_speed_rpm=P.starter.pinion_engage_speed_max_rpm + 20.0, lock_lever_engaged=False, joystick_right_y=0.6)
    assert out.state is EssState.STOPPED and out.restarts == 1
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, start_phase=StartPhase.IDLE, id_conflict=True)
    assert out.state is EssState.STOPPED and not out.pinion_engage_permitted and not out.starter_permitted
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, start_phase=StartPhase.IDLE)
    assert out.state is EssState.CRANKING and out.restarts == 1


def test_no_refire_during_the_run_down_while_the_conflict_holds() -> None:
    c, t = running(), 0.0
    while c.state is not EssState.STOPPING:
        out, t = _step(c, t)
    speed = P.engine.refire_speed_min_rpm + 100.0
    out, t = _step(c, t, engine_speed_rpm=speed, lock_lever_engaged=False, joystick_right_y=0.6, id_conflict=True)
    assert out.state is EssState.STOPPING and out.engine_request == "stop" and out.restarts == 0
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, start_phase=StartPhase.IDLE, id_conflict=True)
    assert out.state is EssState.STOPPED and out.engine_request == "stop"  # the run-down still ends


def test_key_start_from_key_off_is_refused_with_the_reason_and_cranks_once_cleared() -> None:
    c = EssController(P)
    out = c.update(inputs(t_s=0.0, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, id_conflict=True))
    assert out.state is EssState.KEY_OFF and not out.pinion_engage_permitted and out.engine_request == "off"
    assert any("key start refused" in e and "identifier conflict=True" in e for e in out.events)
    out = c.update(inputs(t_s=DT, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING and out.starter_permitted


def _conflict_cut_crank(**request: object) -> tuple[EssController, float]:
    c, t = stopped()
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.6, start_phase=StartPhase.IDLE, **request)
    assert out.state is EssState.CRANKING and out.starter_permitted and out.restarts == 1
    out, t = _step(c, t, engine_speed_rpm=150.0, lock_lever_engaged=False, start_phase=StartPhase.CRANKING, id_conflict=True)
    # failed and not retried by itself: the request that began it may have been forged (issue 15:
    # one forged PLANT_OPERATOR cranked, and the retry cranked again 5 s later, nobody at the controls)
    assert out.state is EssState.STOPPED and not out.starter_permitted and out.engine_request == "stop"
    assert out.failed_starts == 1 and out.start_attempts == 1
    words = [e for e in out.events if "identifier conflict during the crank: starter off" in e]
    assert len(words) == 1 and "CRANKING -> STOPPED" in words[0] and "not retried: the request may have been forged" in words[0]
    return c, t


def test_a_crank_cut_by_a_conflict_is_failed_and_not_retried_when_the_request_is_gone() -> None:
    c, t = _conflict_cut_crank()
    t_fail = t
    # the genuine operator is at rest (lever engaged): nothing cranks, during the conflict or after it
    while t < t_fail + 3 * P.starter.attempt_cooldown_s:
        out, t = _step(c, t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, id_conflict=t < t_fail + 1.0)
        assert out.state is EssState.STOPPED and not out.starter_permitted and out.start_attempts == 1, out.events
    assert out.restarts == 1


def test_a_crank_cut_by_a_conflict_cranks_again_on_a_request_seen_afresh_after_the_cool_down() -> None:
    c, t = _conflict_cut_crank()
    t_fail = t
    while t < t_fail + P.starter.attempt_cooldown_s - 1.5 * DT:  # the request holds, but the conflict, then the cool-down
        out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.6, start_phase=StartPhase.IDLE,
                       id_conflict=t < t_fail + 1.0)
        assert out.state is EssState.STOPPED and not out.pinion_engage_permitted, out.events
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.6, start_phase=StartPhase.IDLE)
    assert out.state is EssState.CRANKING and out.restart_reason is RestartReason.LOCK_LEVER_RELEASED
    assert out.start_attempts == 2 and out.restarts == 2  # a new request (attempt 2 of this start)


def test_a_key_start_cut_by_a_conflict_goes_back_to_key_off_and_cranks_only_while_the_key_is_held() -> None:
    c = EssController(P)
    out = c.update(inputs(t_s=0.0, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    out = c.update(inputs(t_s=DT, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING
    t = 2 * DT
    out = c.update(inputs(t_s=t, key=KeySwitch.START, engine_speed_rpm=120.0, start_phase=StartPhase.CRANKING, id_conflict=True))
    assert out.state is EssState.KEY_OFF and out.engine_request == "off" and out.failed_starts == 1
    while t < 2 * DT + P.starter.attempt_cooldown_s + 1.0:  # key released: no crank
        out, t = _step(c, t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)
        assert out.state is EssState.KEY_OFF and out.start_attempts == 1
    out, t = _step(c, t, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)
    assert out.state is EssState.CRANKING and out.start_attempts == 2


def test_the_last_attempt_cut_by_a_conflict_is_a_lockout() -> None:
    c = EssController(params(**{"starter.start_attempts_max": 1}))
    c.update(inputs(t_s=0.0, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert c.update(inputs(t_s=DT, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)).state is EssState.CRANKING
    out = c.update(inputs(t_s=2 * DT, key=KeySwitch.START, engine_speed_rpm=120.0, start_phase=StartPhase.CRANKING, id_conflict=True))
    assert out.state is EssState.LOCKOUT and out.engine_request == "off"


def test_a_crank_handover_loses_the_starter_keeps_the_start_fuel_and_may_still_become_ready() -> None:
    c, t = stopped()
    out, t = _step(c, t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.6, start_phase=StartPhase.IDLE)
    out, t = _step(c, t, engine_speed_rpm=600.0, lock_lever_engaged=False, start_phase=StartPhase.HANDOVER)
    assert out.state is EssState.HANDOVER and out.starter_permitted
    out, t = _step(c, t, engine_speed_rpm=700.0, lock_lever_engaged=False, start_phase=StartPhase.HANDOVER, id_conflict=True)
    assert out.state is EssState.HANDOVER and not out.starter_permitted and out.engine_request == "start"
    out, t = _step(c, t, engine_speed_rpm=850.0, lock_lever_engaged=False, start_phase=StartPhase.RUNNING, id_conflict=True)
    assert out.state is EssState.RUNNING and out.engine_request == "run"


def test_key_off_and_the_unexpected_start_watch_still_act_during_a_conflict() -> None:
    c, t = stopped()
    for _ in range(2):  # (DT = 100 ms: the second sample confirms it, unexpected_start_confirm_s)
        out, t = _step(c, t, engine_speed_rpm=P.engine.unexpected_start_speed_rpm + 100.0, start_phase=StartPhase.IDLE, id_conflict=True)
    assert out.state is EssState.FAULT and out.engine_request == "off"
    out, t = _step(c, t, key=KeySwitch.OFF, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, id_conflict=True)
    assert out.state is EssState.KEY_OFF
    # and a running engine found with the key in run is still the driver's running engine
    out, t = _step(c, t, engine_speed_rpm=900.0, id_conflict=True)
    assert out.state is EssState.RUNNING and out.engine_request == "run"


def test_a_truthy_conflict_flag_is_a_conflict_and_the_words_come_only_on_changes() -> None:
    c, t = running(), 0.0
    out = c.update(dataclasses.replace(inputs(t_s=DT), id_conflict=1))  # type: ignore[arg-type]
    assert sum(e.startswith(FROZEN) for e in out.events) == 1
    out = c.update(inputs(t_s=2 * DT, id_conflict=True))
    assert not any(e.startswith(FROZEN) for e in out.events)
    out = c.update(inputs(t_s=3 * DT))
    assert CLEARED in out.events
    out = c.update(inputs(t_s=4 * DT))
    assert CLEARED not in out.events
