"""The ESS state machine's remaining paths, each with the behaviour it must show (the coverage
gate, tests/system/test_safety_coverage.py, holds supervisor/stop_start/ at 100 % line and branch):
non-finite and non-numeric inputs, a repeated operator record, a re-fire still catching, a
handover that fails on bad inputs, a manager failure or the time limit."""

from __future__ import annotations

import dataclasses
import math

from supervisor.codes import EssState, StartPhase
from supervisor.stop_start import controller as ctl
from ess_support import DT, inputs, params, running, stopped

P = params()


def test_all_finite_exact_test_when_the_sum_cannot_tell() -> None:
    assert ctl._all_finite((1.0, 2.0))
    assert ctl._all_finite((1.7e308, 1.7e308))  # the sum overflows; each value is finite
    assert not ctl._all_finite((1.0, math.inf))
    assert not ctl._all_finite((math.nan, 1.0))
    # a value the sum cannot add: the exact test checks the floats only
    assert ctl._all_finite(("not a number", 1.0))
    assert not ctl._all_finite(("not a number", math.nan))


def test_the_same_operator_record_is_checked_once_and_keeps_its_verdict() -> None:
    c, t = stopped()
    good = inputs(t_s=t + DT, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)  # (a stopped engine)
    c.update(good)
    assert c._op_checked is good.operator and c._op_valid
    # the same record object again (one PLANT_OPERATOR frame spans several ticks)
    out = c.update(dataclasses.replace(good, t_s=t + 2 * DT))
    assert c._op_checked is good.operator and c._op_valid and out.state is EssState.STOPPED
    bad = inputs(t_s=t + 3 * DT, joystick_left_x=math.nan)
    out = c.update(bad)
    assert not c._op_valid and not out.starter_permitted
    out = c.update(dataclasses.replace(bad, t_s=t + 4 * DT))  # same bad record: still invalid
    assert c._op_checked is bad.operator and not c._op_valid and not out.starter_permitted


def test_goto_the_current_state_is_no_transition() -> None:
    c, t = stopped()
    events: list[str] = []
    c._goto(EssState.STOPPED, t + DT, events, "again")
    assert events == [] and c.state is EssState.STOPPED and c._t_state < t + DT


def _crank(**kw: object) -> tuple[ctl.EssController, float]:
    """A controller cranking after an operator restart from STOPPED."""
    c, t = stopped()
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.5, start_phase=StartPhase.IDLE, **kw))
    assert out.state is EssState.CRANKING, out
    return c, t


def _handover() -> tuple[ctl.EssController, float]:
    c, t = _crank()
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=300.0, lock_lever_engaged=False, start_phase=StartPhase.HANDOVER))
    assert out.state is EssState.HANDOVER, out
    return c, t


def test_handover_fails_on_stale_inputs() -> None:
    c, t = _handover()
    out = c.update(inputs(t_s=t + DT, engine_speed_rpm=500.0, lock_lever_engaged=False, start_phase=StartPhase.HANDOVER, inputs_stale=True))
    assert out.state is EssState.START_FAILED and not out.starter_permitted
    assert any("stale or invalid during the handover" in e for e in out.events)


def test_handover_fails_when_the_start_manager_reports_failure() -> None:
    c, t = _handover()
    out = c.update(inputs(t_s=t + DT, engine_speed_rpm=500.0, lock_lever_engaged=False, start_phase=StartPhase.FAILED))
    assert out.state is EssState.START_FAILED and out.failed_starts == 1
    assert any("start manager reports failure at 500 rpm" in e for e in out.events)


def test_handover_that_never_reaches_idle_fails_at_the_time_limit() -> None:
    c, t0 = _handover()
    limit = P.starter.crank_time_max_s + P.starter.handover_time_max_s
    t = t0
    out = None
    while True:
        t = round(t + DT, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=500.0, lock_lever_engaged=False, start_phase=StartPhase.HANDOVER))
        if out.state is not EssState.HANDOVER:
            break
        assert t - t0 < limit + 1.0
    assert out.state is EssState.START_FAILED
    assert any("engine not ready" in e and "after crank start (500 rpm)" in e for e in out.events)
    # not before the limit: the crank began one step before the handover
    assert t - (t0 - DT) > limit


def test_refire_still_catching_stays_in_handover() -> None:
    c, t = running(), 0.0
    while c.state is not EssState.STOPPING:
        t = round(t + DT, 10)
        c.update(inputs(t_s=t))
    t = round(t + DT, 10)
    speed = P.engine.refire_speed_min_rpm + 50.0
    out = c.update(inputs(t_s=t, engine_speed_rpm=speed, lock_lever_engaged=False, joystick_right_y=0.5))
    assert out.state is EssState.HANDOVER and out.engine_request == "run"
    # not yet at idle, above the re-fire floor, within the handover time: keeps re-firing
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=speed, lock_lever_engaged=False, start_phase=StartPhase.RUNNING))
    assert out.state is EssState.HANDOVER and out.engine_request == "run" and not out.starter_permitted and out.events == ()


def test_pending_restart_on_stale_inputs_below_the_engage_speed_waits_with_a_reason() -> None:
    """White-box: with a restart pending and its log flag clear, stale inputs at a low speed
    withhold the starter and say why.  (Through update() alone the flag is always set by then:
    a pending restart either cranked at once or logged "engine above pinion engagement".)"""
    c, t = stopped()
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=P.starter.pinion_engage_speed_max_rpm + 10.0, lock_lever_engaged=False, joystick_right_y=0.5))
    assert out.state is EssState.STOPPED and any("above pinion engagement" in e for e in out.events)
    c._withheld_logged = False
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, inputs_stale=True, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPED and not out.starter_permitted
    assert "restart waits: starter not permitted (inputs or cool-down)" in out.events
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, inputs_stale=True, start_phase=StartPhase.IDLE))
    assert out.events == ()  # said once


def test_operator_validity_is_cached_per_record() -> None:
    """White-box: the cache inside _valid_operator (update() checks the same identity first)."""
    c, t = stopped()
    op = inputs(t_s=t, joystick_left_x=math.inf).operator
    assert not c._valid_operator(op)
    c._op_valid = True  # a stale verdict is returned for the same record: it is checked once
    assert c._valid_operator(op)
    assert not c._valid_operator(inputs(t_s=t, joystick_left_x=math.inf).operator)  # a new record is checked
