"""Starter feedback with no start commanded (issue 15): ``EssInputs.starter_feedback`` (PLANT_ELEC
SolenoidFb or PinionEngaged, fresh) while the node's last starter command (``starter_cmd_t_s``) is
older than ``starter.starter_feedback_release_s`` is a FAULT at that very step - no fuel, starter
and pinion off, the reason in words - in every state but FAULT (and KEY_OFF with the key off).
And the faster speed path: once the engine has been at rest (``engine.at_rest_time_s`` at or below
the stopped speed), turning faster than ``engine.unexpected_start_at_rest_speed_rpm`` is the
unexpected-start FAULT, for a starter that turns the engine without any feedback."""

from __future__ import annotations

import math

import pytest

from supervisor.codes import EssState, InhibitReason, KeySwitch, StartPhase
from supervisor.stop_start.controller import EssController
from ess_support import DT, hold, inputs, params, running, stopped

P = params()
RELEASE = P.starter.starter_feedback_release_s
REST_T = P.engine.at_rest_time_s
REST_V = P.engine.unexpected_start_at_rest_speed_rpm
STOPPED_V = P.engine.engine_stopped_speed_max_rpm
STEP = 0.002
CONFIRM = P.engine.unexpected_start_confirm_s
EXACT = 2.0**-4  # a release time, and times below, that binary floats hold exactly
FB = "starter engaged with no start commanded: PLANT_ELEC feedback"


def _assert_feedback_fault(out, state_before: str) -> None:
    assert out.state is EssState.FAULT, out
    assert out.engine_request == "off" and not out.starter_permitted and not out.pinion_engage_permitted
    assert InhibitReason.FAULT in out.inhibit
    words = [e for e in out.events if FB in e]
    assert len(words) == 1, out.events
    assert f"{state_before} -> FAULT" in words[0] and f"in {state_before} while this node's last starter command was" in words[0]
    assert f"beyond the {RELEASE * 1e3:.0f} ms release time; fuel off, starter off" in words[0]


def test_the_release_time_covers_the_solenoid_release_the_feedback_period_and_the_watchdog_hold() -> None:
    """config/ess.toml's derivation, from the plant's and the bus's own configuration."""
    from ess.messages import load_codec
    from plant_sim.params import load_plant_params

    pp = load_plant_params()
    elec = load_codec().by_name["PLANT_ELEC"].cycle_time_s
    hold = pp.actuators.watchdog_periods * pp.actuators.control_period_s
    assert RELEASE >= pp.gear.engage_delay_s + elec + hold
    assert RELEASE < 0.1  # and the detection it bounds stays inside the 100 ms


def test_the_new_keys_are_checked_on_load() -> None:
    with pytest.raises(Exception, match="unexpected_start_at_rest_speed_rpm"):
        params(**{"engine.unexpected_start_at_rest_speed_rpm": STOPPED_V})
    with pytest.raises(Exception, match="unexpected_start_at_rest_speed_rpm"):
        params(**{"engine.unexpected_start_at_rest_speed_rpm": P.engine.unexpected_start_speed_rpm + 1.0})
    with pytest.raises(Exception, match="starter_feedback_release_s"):
        params(**{"starter.starter_feedback_release_s": 0.0})


def test_stopped_with_feedback_and_no_command_ever_is_a_fault_at_that_step() -> None:
    c, t = stopped()
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    _assert_feedback_fault(out, "STOPPED")
    assert "was never (this process)" in " ".join(out.events)
    # latched: the feedback going away does not clear it, key off does
    out = c.update(inputs(t_s=t + 2 * STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT and out.engine_request == "off" and not out.events
    out = c.update(inputs(t_s=t + 3 * STEP, engine_speed_rpm=0.0, key=KeySwitch.OFF, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.KEY_OFF


def test_feedback_up_to_the_release_time_after_the_nodes_own_command_is_no_fault() -> None:
    p = params(**{"starter.starter_feedback_release_s": EXACT})  # (binary-exact times: the boundary itself is tested)
    c, _ = stopped(p)
    t_cmd = 32.0  # the node's crank ended here (its last solenoid command)
    for dt in (EXACT / 16, EXACT / 2, EXACT):
        out = c.update(inputs(t_s=t_cmd + dt, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True, starter_cmd_t_s=t_cmd))
        assert out.state is EssState.STOPPED, (dt, out.events)
    out = c.update(inputs(t_s=t_cmd + EXACT + 2**-10, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True, starter_cmd_t_s=t_cmd))
    assert out.state is EssState.FAULT and "STOPPED -> FAULT" in out.events[0] and f"was {EXACT + 2**-10:.3f} s ago" in out.events[0]


def test_no_feedback_with_an_old_command_is_nothing() -> None:
    c, t = stopped()
    out = c.update(inputs(t_s=t + 10.0, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_cmd_t_s=t - 5.0))
    assert out.state is EssState.STOPPED


def test_running_and_idle_countdown_with_the_starter_engaged_are_faults_with_no_fuel() -> None:
    c = running()
    out = c.update(inputs(t_s=DT, starter_feedback=True, starter_cmd_t_s=-3.0))
    _assert_feedback_fault(out, "RUNNING")
    c = running()
    hold(c, DT, 12.0, lock_lever_engaged=False, joystick_left_x=0.5)  # working; on-time satisfied
    out = c.update(inputs(t_s=12.0 + DT, lock_lever_engaged=False))  # hands off: the countdown
    assert out.state is EssState.IDLE_COUNTDOWN
    out = c.update(inputs(t_s=12.0 + 2 * DT, lock_lever_engaged=False, starter_feedback=True))
    _assert_feedback_fault(out, "IDLE_COUNTDOWN")


def test_stopping_and_a_refire_are_watched() -> None:
    c, t = running(), 0.0
    while c.state is not EssState.STOPPING:
        t = round(t + DT, 10)
        c.update(inputs(t_s=t))
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=700.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    _assert_feedback_fault(out, "STOPPING")
    # a re-fire during run-down (HANDOVER, the ESS does not crank)
    c, t = running(), 0.0
    while c.state is not EssState.STOPPING:
        t = round(t + DT, 10)
        c.update(inputs(t_s=t))
    t = round(t + STEP, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=700.0, lock_lever_engaged=False, joystick_right_y=0.5, start_phase=StartPhase.IDLE))
    assert out.state is EssState.HANDOVER and not out.starter_permitted and out.engine_request == "run"
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=720.0, lock_lever_engaged=False, start_phase=StartPhase.IDLE, starter_feedback=True))
    _assert_feedback_fault(out, "HANDOVER")


def _start_failed(p=None) -> tuple[EssController, float]:
    c, t = stopped(p)
    t = round(t + DT, 10)
    assert c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.5, start_phase=StartPhase.IDLE)).state is EssState.CRANKING
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=100.0, lock_lever_engaged=False, start_phase=StartPhase.FAILED, starter_feedback=True, starter_cmd_t_s=t - STEP))
    assert out.state in (EssState.START_FAILED, EssState.LOCKOUT)
    return c, t


def test_start_failed_and_lockout_with_the_starter_still_engaged_beyond_the_release_are_faults() -> None:
    c, t = _start_failed()
    t_cmd = t - STEP
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=80.0, start_phase=StartPhase.IDLE, starter_feedback=True, starter_cmd_t_s=t_cmd))
    assert out.state is EssState.START_FAILED  # the cut crank's solenoid is still releasing
    out = c.update(inputs(t_s=t_cmd + RELEASE + STEP, engine_speed_rpm=60.0, start_phase=StartPhase.IDLE, starter_feedback=True, starter_cmd_t_s=t_cmd))
    _assert_feedback_fault(out, "START_FAILED")
    c, t = _start_failed(params(**{"starter.start_attempts_max": 1}))
    assert c.state is EssState.LOCKOUT
    out = c.update(inputs(t_s=t + 1.0, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True, starter_cmd_t_s=t - STEP))
    _assert_feedback_fault(out, "LOCKOUT")


def test_key_off_with_the_key_on_is_watched_with_the_key_off_it_is_not() -> None:
    c = EssController(P)
    out = c.update(inputs(t_s=0.0, engine_speed_rpm=0.0, key=KeySwitch.OFF, start_phase=StartPhase.IDLE))
    for k in range(1, 4):  # key off: the request is "off" already, and key off would end the fault at once
        out = c.update(inputs(t_s=k * DT, engine_speed_rpm=0.0, key=KeySwitch.OFF, start_phase=StartPhase.IDLE, starter_feedback=True))
        assert out.state is EssState.KEY_OFF and out.engine_request == "off" and not out.events
    out = c.update(inputs(t_s=4 * DT, engine_speed_rpm=0.0, key=KeySwitch.RUN, start_phase=StartPhase.IDLE, starter_feedback=True))
    _assert_feedback_fault(out, "KEY_OFF")


def test_cranking_with_the_nodes_own_command_is_no_fault_without_it_it_is() -> None:
    c, t = stopped()
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.5, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING
    for _ in range(5):  # the node commands the solenoid every tick; the feedback is its own
        t_cmd = t
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=60.0, lock_lever_engaged=False, start_phase=StartPhase.CRANKING, starter_feedback=True, starter_cmd_t_s=t_cmd))
        assert out.state is EssState.CRANKING and out.starter_permitted
    # the feedback goes on, but the node has sent no starter command for longer than the release time
    out = c.update(inputs(t_s=t_cmd + RELEASE + STEP, engine_speed_rpm=60.0, lock_lever_engaged=False, start_phase=StartPhase.CRANKING, starter_feedback=True, starter_cmd_t_s=t_cmd))
    _assert_feedback_fault(out, "CRANKING")


def test_a_fault_already_latched_says_nothing_new() -> None:
    c, t = stopped()
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.FAULT
    out = c.update(inputs(t_s=t + 2 * STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.FAULT and not out.events


def test_invalid_inputs_are_not_taken_for_a_starter_nobody_commanded() -> None:
    c, t = stopped()
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=0.0, inputs_invalid=True, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.STOPPED and not out.starter_permitted


@pytest.mark.parametrize("how", ["snapshot", "none", "conservative"])
def test_a_new_process_counts_its_first_inputs_as_its_last_command(how: str) -> None:
    """The node sends the safe command from its first tick: a starter the previous process
    commanded has released within the release time of the new one's first inputs; later it is stuck."""
    p = params(**{"starter.starter_feedback_release_s": EXACT})
    old, t = stopped(p)
    snap = old.snapshot(t)
    c = EssController(p)
    t1 = 32.0
    c.restore(snap if how == "snapshot" else None, t1, conservative=how == "conservative")
    assert c.adopt(inputs(t_s=t1, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True)) is not None
    for dt in (0.0, EXACT):
        out = c.update(inputs(t_s=t1 + dt, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
        assert out.state is not EssState.FAULT, out.events
    out = c.update(inputs(t_s=t1 + EXACT + 2**-10, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.FAULT and FB in " ".join(out.events)


def test_a_controller_without_adoption_counts_its_first_update() -> None:
    c = EssController(P)
    out = c.update(inputs(t_s=5.0, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.KEY_OFF
    out = c.update(inputs(t_s=5.0 + RELEASE + STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    _assert_feedback_fault(out, "KEY_OFF")


# ------------------------------------------------------------------ the at-rest speed path


def _at_rest() -> tuple[EssController, float]:
    c, t = stopped()
    t0 = t
    while t < t0 + REST_T:
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)).state is EssState.STOPPED
    return c, t


def test_at_rest_a_starter_without_feedback_is_caught_above_the_at_rest_speed() -> None:
    c, t = _at_rest()
    speeds = [0.0, 12.0, 31.0, REST_V] + [REST_V + 0.5] * int(round(CONFIRM / STEP))  # a starter turning it, no feedback
    for v in speeds:
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, start_phase=StartPhase.IDLE)).state is EssState.STOPPED, v
    t = round(t + STEP, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=REST_V + 0.5, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT and out.engine_request == "off" and not out.starter_permitted
    words = [e for e in out.events if "unexpected start" in e]
    assert len(words) == 1
    assert f"{REST_V + 0.5:.0f} rpm > {REST_V:.0f} rpm for {CONFIRM * 1e3:.0f} ms in STOPPED after it had been at rest for {REST_T:.1f} s" in words[0]


def test_the_rocking_after_a_stop_is_no_fault_and_restarts_the_rest_time() -> None:
    """The run-down's tail (closed loop, tools/faults/rockback.py): after entering STOPPED the crank
    rocks up to ~120 rpm, with short pauses at or below the stopped speed between the strokes."""
    c, t = stopped()
    t0 = t
    # rest almost long enough, then a stroke: the rest time starts again
    while t < t0 + REST_T - 2 * STEP:
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=STOPPED_V, start_phase=StartPhase.IDLE)).state is EssState.STOPPED
    for v in (STOPPED_V + 1.0, 73.0, 118.0, 41.0, -60.0, 15.0):
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, start_phase=StartPhase.IDLE)).state is EssState.STOPPED, v
    t1 = t
    while t < t1 + REST_T - 2 * STEP:
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)).state is EssState.STOPPED
    for _ in range(int(round(CONFIRM / STEP)) + 2):
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=REST_V + 10.0, start_phase=StartPhase.IDLE))
        assert out.state is EssState.STOPPED  # not yet at rest long enough: only the 200 rpm rule applies
    # at rest again for the full time: now the same speed is the fault
    t2 = t
    while t < t2 + REST_T + STEP:
        t = round(t + STEP, 10)
        c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    for _ in range(int(round(CONFIRM / STEP)) + 1):
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=REST_V + 10.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT


def test_a_restart_from_rest_is_a_crank_not_a_fault_and_each_state_rests_afresh() -> None:
    c, t = _at_rest()
    t = round(t + STEP, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, joystick_right_y=0.5, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING
    for v in (80.0, 150.0, 300.0):  # the ESS's own crank
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, lock_lever_engaged=False, start_phase=StartPhase.CRANKING)).state is EssState.CRANKING
    # failed: START_FAILED starts its own rest time (the cut crank coasting down is no fault)
    t = round(t + STEP, 10)
    assert c.update(inputs(t_s=t, engine_speed_rpm=250.0, lock_lever_engaged=False, start_phase=StartPhase.FAILED)).state is EssState.START_FAILED
    for v in (180.0, 20.0, 0.0, 90.0):
        t = round(t + STEP, 10)
        assert c.update(inputs(t_s=t, engine_speed_rpm=v, lock_lever_engaged=False, start_phase=StartPhase.IDLE)).state is EssState.START_FAILED, v


def test_key_off_forgets_the_rest() -> None:
    c = EssController(P)
    t = 0.0
    while t < REST_T + 0.1:
        t = round(t + STEP, 10)
        c.update(inputs(t_s=t, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    t = round(t + STEP, 10)
    assert c.update(inputs(t_s=t, key=KeySwitch.OFF, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE)).state is EssState.KEY_OFF
    t = round(t + STEP, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=REST_V + 20.0, start_phase=StartPhase.IDLE))  # key back on, engine turning
    assert out.state is EssState.KEY_OFF and math.isfinite(out.stops)
