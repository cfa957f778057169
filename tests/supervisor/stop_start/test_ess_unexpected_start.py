"""Engine speed is watched in every ESS state (issue 15): an engine the ESS does not turn that,
once run down to the pinion engagement speed, turns faster than
``engine.unexpected_start_speed_rpm`` for ``engine.unexpected_start_confirm_s`` (20 ms) has started
unexpectedly - a FAULT at the step that confirms it (well inside 100 ms), no fuel requested,
starter and pinion off, the reason in words; the run-down's own last compression strokes
(measured up to ~130 rpm), and the tooth-pitch speed's spike when the crank reverses (510 rpm for
6 ms in dig-and-dump), are not one."""

from __future__ import annotations

import pytest

from supervisor.codes import EssState, InhibitReason, KeySwitch, StartPhase
from ess_support import DT, inputs, params, running, stopped

P = params()
LIMIT = P.engine.unexpected_start_speed_rpm
ENGAGE = P.starter.pinion_engage_speed_max_rpm
STEP = 0.002  # the supervisor's control period in the closed loop
CONFIRM = P.engine.unexpected_start_confirm_s


def _hold(c, t: float, v: float, secs: float, **kw):
    """Feed ``v`` rpm every STEP for ``secs`` (the last output, the time)."""
    t_end = t + secs
    out = None
    while t < t_end - 1e-9:
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=v, **kw))
    return out, t


def _assert_unexpected_start_fault(out, state_before: str, speed: float) -> None:
    assert out.state is EssState.FAULT, out
    assert out.engine_request == "off" and not out.starter_permitted and not out.pinion_engage_permitted
    assert InhibitReason.FAULT in out.inhibit
    words = [e for e in out.events if "unexpected start" in e]
    assert len(words) == 1, out.events
    assert f"{state_before} -> FAULT" in words[0] and f"{speed:.0f} rpm > {LIMIT:.0f} rpm for {CONFIRM * 1e3:.0f} ms in {state_before}" in words[0]
    assert "fuel off, starter off" in words[0]


def test_the_limit_is_configured_between_the_engagement_speed_and_idle() -> None:
    assert ENGAGE < LIMIT < P.engine.idle_speed_min_rpm
    with pytest.raises(Exception, match="unexpected_start_speed_rpm"):
        params(**{"engine.unexpected_start_speed_rpm": ENGAGE})
    with pytest.raises(Exception, match="unexpected_start_speed_rpm"):
        params(**{"engine.unexpected_start_speed_rpm": P.engine.idle_speed_min_rpm})


def test_stopped_with_the_engine_turning_beyond_the_limit_is_a_fault_once_confirmed() -> None:
    c, t = stopped()
    # a forged crank: the engine accelerates from rest, one control period per step
    speeds = [0.0, 20.0, 60.0, 110.0, 160.0, LIMIT, LIMIT + 0.5] + [400.0] * int(round(CONFIRM / STEP))
    crossed = fault = None
    for v in speeds:
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=v, start_phase=StartPhase.IDLE))
        if v > LIMIT and crossed is None:
            crossed = t
        if out.state is EssState.FAULT and fault is None:
            fault = t
            _assert_unexpected_start_fault(out, "STOPPED", v)
        if fault is None:
            assert out.state is EssState.STOPPED and out.engine_request == "stop", (v, out)
    assert crossed is not None and fault is not None
    assert CONFIRM - 1e-9 <= fault - crossed < CONFIRM + STEP  # confirmed 20 ms after the speed passed the limit
    # latched: the engine slowing down again does not clear it, only key off does
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT and out.engine_request == "off"
    out = c.update(inputs(t_s=t + 2 * STEP, engine_speed_rpm=0.0, key=KeySwitch.OFF, start_phase=StartPhase.IDLE))
    assert out.state is EssState.KEY_OFF


def test_exactly_at_the_limit_is_not_yet_a_fault() -> None:
    c, t = stopped()
    out, t = _hold(c, t, LIMIT, 2 * CONFIRM, start_phase=StartPhase.IDLE)
    assert out.state is EssState.STOPPED
    out, t = _hold(c, t, LIMIT + 1e-6, CONFIRM - STEP / 2, start_phase=StartPhase.IDLE)
    assert out.state is EssState.STOPPED  # not yet confirmed
    out, t = _hold(c, t, LIMIT + 1e-6, STEP, start_phase=StartPhase.IDLE)
    assert out.state is EssState.FAULT


def test_the_speed_spike_of_a_crank_reversal_after_the_run_down_is_no_fault() -> None:
    """ess run dig-and-dump, the stop at 1588.26 s: the run-down reaches 34 rpm, the crank
    reverses, and the tooth-pitch speed reads 510, 464, 241 rpm for 3 samples (the true speed -2 to
    -9 rpm) before it falls back (measured; this was an unexpected-start FAULT at 1590.17 s)."""
    c, t = _stopping()
    for v in (600.0, 200.0, 57.6, 38.3, 34.3, 510.0, 463.7, 241.2, 163.0, 124.5, 100.6, 85.7, 69.0, 60.0, 51.7, 39.1):
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=v))
        assert out.state is EssState.STOPPING, (v, out.events)


def test_the_last_compression_strokes_after_a_stop_are_no_fault() -> None:
    # the tail measured in the closed loop (stop-start-cycle): into STOPPED at 29.5 rpm, then the
    # last expansion carries the crank to ~100 rpm twice, and it rocks back (reverse) before rest
    c, t = stopped()
    for v in (29.5, 65.2, 81.8, 102.1, 98.5, 33.0, 96.8, 80.0, 56.4, 36.6, 24.5, -124.0, -40.0, 12.0, 0.0):
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=v, start_phase=StartPhase.IDLE))
        assert out.state is EssState.STOPPED, (v, out.events)
    # and a restart then cranks as usual
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.5, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING and out.starter_permitted


def _stopping() -> tuple:
    c, t = running(), 0.0
    while c.state is not EssState.STOPPING:
        t = round(t + DT, 10)
        c.update(inputs(t_s=t))
    return c, t


def test_stopping_before_the_run_down_reached_the_engagement_speed_is_no_fault() -> None:
    # the run-down's compression oscillations go above the limit again on the way down
    c, t = _stopping()
    for v in (850.0, 420.0, LIMIT - 20.0, LIMIT + 60.0, ENGAGE + 1.0, LIMIT + 30.0, 60.0):
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=v))
        assert out.state is EssState.STOPPING, (v, out.events)


def test_stopping_after_the_run_down_turning_again_is_a_fault_with_no_fuel() -> None:
    c, t = _stopping()
    for v in (600.0, 200.0, ENGAGE):  # run down to the engagement speed (not yet stopped)
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v)).state is EssState.STOPPING
    out, t = _hold(c, t, LIMIT + 50.0, CONFIRM + STEP / 2)
    _assert_unexpected_start_fault(out, "STOPPING", LIMIT + 50.0)


def test_key_off_with_the_key_on_after_the_engine_stood_still() -> None:
    from supervisor.stop_start.controller import EssController

    c = EssController(P)
    t = 0.0
    out = c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))  # key in run, engine still
    assert out.state is EssState.KEY_OFF
    for v in (120.0, LIMIT):
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, start_phase=StartPhase.IDLE)).state is EssState.KEY_OFF
    out, t = _hold(c, t, LIMIT + 100.0, CONFIRM + STEP / 2, start_phase=StartPhase.IDLE)
    _assert_unexpected_start_fault(out, "KEY_OFF", LIMIT + 100.0)


def test_key_off_with_the_key_off_or_an_engine_not_yet_run_down_is_no_fault() -> None:
    from supervisor.stop_start.controller import EssController

    c = EssController(P)
    t = 0.0
    # key off: the engine is the driver's (and key off ends every fault anyway)
    for v in (0.0, LIMIT + 300.0, 0.0):
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, key=KeySwitch.OFF, engine_speed_rpm=v, start_phase=StartPhase.IDLE)).state is EssState.KEY_OFF
    # key back on while the engine is still turning (not run down in this key cycle): no fault
    for v in (LIMIT + 300.0, LIMIT + 100.0):
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, start_phase=StartPhase.IDLE)).state is EssState.KEY_OFF
    # a key-off after the engine had stood still with the key on forgets that it had
    t = round(t + STEP, 10)
    c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    t = round(t + STEP, 10)
    c.update(inputs(t_s=t, key=KeySwitch.OFF, engine_speed_rpm=LIMIT + 10.0, start_phase=StartPhase.IDLE))
    t = round(t + STEP, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=LIMIT + 10.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.KEY_OFF, out.events
    # and a key start from rest is a crank, not a fault
    t = round(t + STEP, 10)
    c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    t = round(t + STEP, 10)
    out = c.update(inputs(t_s=t, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING


def _failed_start() -> tuple:
    c, t = stopped()
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.5, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=300.0, lock_lever_engaged=False, start_phase=StartPhase.FAILED))
    assert out.state is EssState.START_FAILED
    return c, t


def test_start_failed_the_cut_crank_coasting_down_is_no_fault_turning_again_is() -> None:
    c, t = _failed_start()
    for v in (280.0, 150.0, 20.0):  # the cut crank runs down (from above the limit: no fault)
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, lock_lever_engaged=False, start_phase=StartPhase.IDLE)).state is EssState.START_FAILED
    out, t = _hold(c, t, LIMIT + 1.0, CONFIRM + STEP / 2, lock_lever_engaged=False, start_phase=StartPhase.IDLE)
    _assert_unexpected_start_fault(out, "START_FAILED", LIMIT + 1.0)
    assert out.failed_starts == 1


def test_lockout_turning_after_standstill_becomes_the_unexpected_start_fault() -> None:
    from supervisor.stop_start.controller import EssController

    p = params(**{"starter.start_attempts_max": 1})
    c = EssController(p)
    t = 0.0
    c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    t = round(t + DT, 10)
    assert c.update(inputs(t_s=t, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)).state is EssState.CRANKING
    t = round(t + DT, 10)
    assert c.update(inputs(t_s=t, engine_speed_rpm=100.0, start_phase=StartPhase.FAILED)).state is EssState.LOCKOUT
    t = round(t + DT, 10)
    assert c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)).state is EssState.LOCKOUT
    out, t = _hold(c, t, LIMIT + 5.0, CONFIRM + STEP / 2, start_phase=StartPhase.IDLE)
    _assert_unexpected_start_fault(out, "LOCKOUT", LIMIT + 5.0)


def test_invalid_inputs_are_not_taken_for_an_unexpected_start() -> None:
    c, t = stopped()
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=LIMIT + 500.0, inputs_invalid=True, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPED and not out.starter_permitted and out.engine_request == "stop"
    out = c.update(inputs(t_s=t + 2 * STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPED


def test_running_states_are_watched_by_the_stall_rule_not_this_one() -> None:
    c = running()
    t = 0.0
    for v in (900.0, 850.0, 1500.0):
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, lock_lever_engaged=False, joystick_left_y=0.6)).state is EssState.RUNNING
