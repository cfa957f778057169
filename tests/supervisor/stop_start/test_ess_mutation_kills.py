"""ESS state-machine behaviour that the full mutation run of issue 16 (docs/MUTATION.md) found
unpinned: each transition at its exact threshold (the stopped speed, the run-down time, idle
speed in a crank, a handover and a late fire, the re-fire speed), the words of each failed start
and fault, the safe side of invalid inputs in STOPPING and START_FAILED, the battery debounce
starting afresh after a recovery, the most active control when the dead bands differ, and what
restore()/adopt() make of a snapshot (a short cool-down left, stops an hour old, an older layout
without the re-fire flag, a latched state with the engine at idle)."""

from __future__ import annotations

from supervisor.codes import EssState, InhibitReason, KeySwitch, RestartReason, StartPhase, describe_inhibit
from supervisor.stop_start.controller import EssController
from supervisor.stop_start.records import EssOutputs
from ess_support import DT, inputs, params, running, stopped

P = params()
IDLE_MIN = P.engine.idle_speed_min_rpm  # 800
COOL = P.starter.attempt_cooldown_s  # 5 s
still = {"engine_speed_rpm": 0.0, "start_phase": StartPhase.IDLE}


def _restarted(snap: dict[str, object] | None, t: float = 1000.0) -> EssController:
    n = EssController(P)
    n.restore(snap, t)
    return n


def _stopping(t: float = 1000.0) -> EssController:
    """STOPPING entered at ``t`` (a supervisor restart found the ESS stop under way at 600 rpm)."""
    n = _restarted({"state": "STOPPING"}, t)
    n.adopt(inputs(t_s=t, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert n.state is EssState.STOPPING
    return n


def _cranking(t0: float = 0.0) -> EssController:
    """A key start at ``t0`` from a still engine: CRANKING, crank started at ``t0``."""
    c = EssController(P)
    out = c.update(inputs(t_s=t0, key=2, **still))
    assert out.state is EssState.CRANKING and out.engine_request == "start"
    return c


def _crank(t: float, **kw: object) -> dict[str, object]:
    return {"t_s": t, "key": 2, "engine_speed_rpm": 200.0, "start_phase": StartPhase.CRANKING, **kw}


# --------------------------------------------------------------------------- STOPPING


def test_an_engine_exactly_at_the_stopped_speed_is_stopped() -> None:
    n = _stopping()
    out = n.update(inputs(t_s=1000.5, engine_speed_rpm=P.engine.engine_stopped_speed_max_rpm, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPED and out.engine_request == "stop"


def test_the_run_down_fault_comes_after_the_run_down_time_and_says_how_long() -> None:
    n = _stopping()
    limit = P.engine.rundown_time_max_s
    out = n.update(inputs(t_s=1000.0 + limit, engine_speed_rpm=100.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPING  # exactly at the limit: not yet
    out = n.update(inputs(t_s=1000.0 + limit + 0.125, engine_speed_rpm=100.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT and out.engine_request == "run"
    assert out.events == (f"STOPPING -> FAULT: engine still at 100 rpm {limit + 0.125:.1f} s after the fuel cut",)


def test_invalid_inputs_in_the_run_down_evaluate_no_restart_and_no_refire() -> None:
    n = _stopping()
    out = n.update(inputs(t_s=1000.125, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE, inputs_invalid=True, lock_lever_engaged=False, joystick_left_x=0.5))
    assert out.state is EssState.STOPPING and out.restarts == 0 and not out.starter_permitted
    assert "restart triggers not evaluated: inputs stale or invalid" in out.events


def test_a_restart_request_exactly_at_the_refire_speed_refires_the_run_down() -> None:
    n = _stopping()
    speed = P.engine.refire_speed_min_rpm
    out = n.update(inputs(t_s=1000.125, engine_speed_rpm=speed, start_phase=StartPhase.IDLE, lock_lever_engaged=False, joystick_left_x=0.5))
    assert out.state is EssState.HANDOVER and out.engine_request == "run" and not out.starter_permitted
    assert f"STOPPING -> HANDOVER: re-fire during run-down at {speed:.0f} rpm (joystick_left_x +0.50 beyond dead band 0.10)" in out.events


def test_a_pending_restart_never_cranks_on_invalid_inputs() -> None:
    n = _stopping()
    op = {"lock_lever_engaged": False, "joystick_left_x": 0.5, "start_phase": StartPhase.IDLE}
    out = n.update(inputs(t_s=1000.125, engine_speed_rpm=300.0, **op))  # below the re-fire speed: the restart waits
    assert out.state is EssState.STOPPING and out.restarts == 1
    out = n.update(inputs(t_s=1000.25, engine_speed_rpm=0.0, inputs_invalid=True, **op))
    assert out.state is EssState.STOPPING and out.start_attempts == 0 and not out.starter_permitted
    out = n.update(inputs(t_s=1000.375, engine_speed_rpm=0.0, **op))  # valid again: the crank
    assert out.state is EssState.CRANKING and out.start_attempts == 1


def test_a_restart_waiting_at_exactly_the_engagement_speed_waits_for_the_cool_down_and_says_so() -> None:
    n = _restarted({"state": "STOPPING", "cooldown_left_s": 10.0})
    n.adopt(inputs(t_s=1000.0, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    speed = P.starter.pinion_engage_speed_max_rpm
    out = n.update(inputs(t_s=1000.125, engine_speed_rpm=speed, start_phase=StartPhase.IDLE, lock_lever_engaged=False, joystick_left_x=0.5))
    assert out.state is EssState.STOPPING and "restart waits: starter not permitted (inputs or cool-down)" in out.events


# --------------------------------------------------------------------------- RUNNING


def test_an_engine_exactly_at_the_stall_speed_has_not_stalled() -> None:
    c = running()
    out = c.update(inputs(t_s=0.125, engine_speed_rpm=P.engine.stall_speed_rpm))
    assert out.state is EssState.RUNNING and out.engine_request == "run"
    out = c.update(inputs(t_s=0.25, engine_speed_rpm=P.engine.stall_speed_rpm - 1.0))
    assert out.state is EssState.FAULT and out.events[0] == "RUNNING -> FAULT: engine stalled: 399 rpm < 400 rpm without a stop request"


def test_a_restart_withheld_at_the_first_step_after_the_fuel_cut_is_reported() -> None:
    c = running()
    t = 0.0
    while c.state is not EssState.STOPPING:
        t += 0.125
        c.update(inputs(t_s=t))
        assert t < 60.0
    out = c.update(inputs(t_s=t + 0.125, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE, lock_lever_engaged=False, seat_occupied=False))
    assert out.state is EssState.STOPPING and out.restarts == 0
    assert out.events == ("restart withheld (lock lever released): seat empty",)


# --------------------------------------------------------------------------- CRANKING, HANDOVER


def test_stale_inputs_during_the_crank_fail_the_start_in_words() -> None:
    c = _cranking()
    out = c.update(inputs(**_crank(0.125, inputs_stale=True)))
    assert out.state is EssState.START_FAILED and out.failed_starts == 1
    assert out.events == (f"CRANKING -> START_FAILED: start failed (inputs stale or invalid during the crank); retry after {COOL:.1f} s cool-down",)


def test_an_identifier_conflict_during_the_crank_fails_the_start_in_words() -> None:
    c = _cranking()
    out = c.update(inputs(**_crank(0.125, id_conflict=True)))
    # a crank cut by a conflict counts as failed but is not retried (the request may have been forged):
    # a key start goes back to KEY_OFF and needs a new key request once the conflict has cleared
    assert out.state is EssState.KEY_OFF and not out.starter_permitted and out.failed_starts == 1
    assert (
        "CRANKING -> KEY_OFF: start failed (identifier conflict during the crank: starter off); not retried: the request "
        f"may have been forged - a new one is needed once the conflict has cleared, after the {COOL:.1f} s cool-down"
    ) in out.events


def test_a_crank_reaching_exactly_idle_speed_hands_over_and_is_ready_there() -> None:
    c = _cranking()
    out = c.update(inputs(**_crank(0.5, engine_speed_rpm=IDLE_MIN)))  # start manager still cranking
    assert out.state is EssState.HANDOVER
    out = c.update(inputs(**_crank(0.625, engine_speed_rpm=IDLE_MIN, start_phase=StartPhase.RUNNING)))
    assert out.state is EssState.RUNNING and out.engine_request == "run"


def test_invalid_inputs_during_the_handover_fail_the_start_in_words() -> None:
    c = _cranking()
    assert c.update(inputs(**_crank(0.5, engine_speed_rpm=600.0, start_phase=StartPhase.HANDOVER))).state is EssState.HANDOVER
    out = c.update(inputs(**_crank(0.625, engine_speed_rpm=600.0, start_phase=StartPhase.HANDOVER, inputs_invalid=True)))
    assert out.state is EssState.START_FAILED
    assert out.events == (f"HANDOVER -> START_FAILED: start failed (inputs stale or invalid during the handover); retry after {COOL:.1f} s cool-down",)


def test_a_handover_that_never_reaches_idle_fails_with_the_time_since_the_crank_start() -> None:
    t0 = 20.0
    c = _cranking(t0)
    assert c.update(inputs(**_crank(t0 + 0.5, engine_speed_rpm=600.0, start_phase=StartPhase.HANDOVER))).state is EssState.HANDOVER
    limit = P.starter.crank_time_max_s + P.starter.handover_time_max_s
    out = c.update(inputs(**_crank(t0 + limit, engine_speed_rpm=600.0, start_phase=StartPhase.HANDOVER)))
    assert out.state is EssState.HANDOVER  # exactly at the limit: not yet
    out = c.update(inputs(**_crank(t0 + limit + 0.125, engine_speed_rpm=600.0, start_phase=StartPhase.HANDOVER)))
    assert out.events == (
        f"HANDOVER -> START_FAILED: start failed (engine not ready {limit + 0.125:.1f} s after crank start (600 rpm)); retry after {COOL:.1f} s cool-down",
    )


def test_a_refire_exactly_at_the_refire_speed_goes_on() -> None:
    n = _restarted({"state": "RUNNING"})
    n.adopt(inputs(t_s=1000.0, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert n.state is EssState.HANDOVER
    out = n.update(inputs(t_s=1000.125, engine_speed_rpm=P.engine.refire_speed_min_rpm, start_phase=StartPhase.IDLE))
    assert out.state is EssState.HANDOVER and out.engine_request == "run"
    out = n.update(inputs(t_s=1000.25, engine_speed_rpm=P.engine.refire_speed_min_rpm - 1.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPING


# --------------------------------------------------------------------------- START_FAILED


def _failed() -> EssController:
    c = _cranking()
    assert c.update(inputs(**_crank(0.125, inputs_stale=True))).state is EssState.START_FAILED
    return c


def test_a_late_fire_exactly_at_idle_speed_makes_the_engine_ready() -> None:
    c = _failed()
    out = c.update(inputs(t_s=0.25, engine_speed_rpm=IDLE_MIN, start_phase=StartPhase.RUNNING))
    assert out.state is EssState.RUNNING


def test_no_retry_crank_on_invalid_inputs_after_the_cool_down() -> None:
    c = _failed()
    out = c.update(inputs(t_s=0.125 + COOL + 1.0, inputs_invalid=True, **still))
    assert out.state is EssState.START_FAILED and not out.starter_permitted and not out.pinion_engage_permitted
    assert out.start_attempts == 1
    out = c.update(inputs(t_s=0.125 + COOL + 1.125, **still))  # valid again: the retry
    assert out.state is EssState.CRANKING and out.start_attempts == 2 and out.restart_reason is RestartReason.RETRY


# --------------------------------------------------------------------------- restart triggers


def test_the_battery_debounce_starts_afresh_after_the_voltage_recovers() -> None:
    c, _ = stopped()
    low = P.restart.battery_voltage_restart_below_V - 0.2
    deb = P.restart.battery_restart_debounce_s
    t0 = 100.0
    assert c.update(inputs(t_s=t0, battery_voltage_V=low, **still)).state is EssState.STOPPED
    assert c.update(inputs(t_s=t0 + deb / 2, **still)).state is EssState.STOPPED  # recovered
    t1 = t0 + deb / 2 + 0.125  # low again
    assert c.update(inputs(t_s=t1, battery_voltage_V=low, **still)).state is EssState.STOPPED
    assert c.update(inputs(t_s=t0 + deb, battery_voltage_V=low, **still)).state is EssState.STOPPED  # not the first dip's time
    out = c.update(inputs(t_s=t1 + deb, battery_voltage_V=low, **still))
    assert out.state is EssState.CRANKING and out.restart_reason is RestartReason.BATTERY_VOLTAGE_LOW


def test_a_joystick_beyond_its_band_restarts_while_a_pedal_is_within_its_wider_band() -> None:
    p = params(**{"stop.travel_dead_band_frac": 0.30})
    c, t = stopped(p, lock_lever_engaged=False)
    out = c.update(inputs(t_s=t + 1.0, lock_lever_engaged=False, joystick_left_x=0.15, travel_left=0.25, **still))
    assert out.restart_reason is RestartReason.OPERATOR_CONTROL and out.state is EssState.CRANKING
    assert "restart: joystick_left_x +0.15 beyond dead band 0.10" in out.events


def test_of_equally_displaced_controls_the_first_is_named() -> None:
    c, t = stopped(lock_lever_engaged=False)
    out = c.update(inputs(t_s=t + 1.0, lock_lever_engaged=False, joystick_left_x=-0.5, travel_right=0.5, **still))
    assert "restart: joystick_left_x -0.50 beyond dead band 0.10" in out.events


# --------------------------------------------------------------------------- restore() and adopt()


def test_a_cool_down_of_less_than_a_second_left_is_restored() -> None:
    n = _restarted({"state": "KEY_OFF", "cooldown_left_s": 0.5})
    assert n.snapshot(1000.0)["cooldown_left_s"] == 0.5
    n.adopt(inputs(t_s=1000.0, key=2, **still))
    out = n.update(inputs(t_s=1000.25, key=2, **still))
    assert out.state is EssState.KEY_OFF and not out.pinion_engage_permitted  # key start refused: cool-down
    out = n.update(inputs(t_s=1000.5, key=2, **still))
    assert out.state is EssState.CRANKING


def test_stops_an_hour_old_or_older_are_not_restored() -> None:
    n = _restarted({"state": "RUNNING", "stop_ages_s": [3600.5, 3600.0, 10.0]}, 5000.0)
    assert n.snapshot(5000.0)["stop_ages_s"] == [10.0]


def test_a_handover_snapshot_without_the_refire_field_is_a_cut_crank() -> None:
    n = _restarted({"state": "HANDOVER"})  # an older layout: no "refire"
    events = n.adopt(inputs(t_s=1000.0, **still))
    assert n.state is EssState.START_FAILED and n.failed_starts == 1
    assert events == [f"KEY_OFF -> START_FAILED: start failed (supervisor restart: the crank under way was cut); retry after {COOL:.1f} s cool-down"]


def test_a_crank_cut_by_the_restart_says_so() -> None:
    n = _restarted({"state": "CRANKING", "refire": False})
    events = n.adopt(inputs(t_s=1000.0, **still))
    assert events == [f"KEY_OFF -> START_FAILED: start failed (supervisor restart: the crank under way was cut); retry after {COOL:.1f} s cool-down"]


def test_a_latched_state_with_the_engine_exactly_at_idle_is_not_kept() -> None:
    n = _restarted({"state": "FAULT"})
    assert n.adopt(inputs(t_s=1000.0, engine_speed_rpm=IDLE_MIN)) == []
    assert n.state is EssState.KEY_OFF
    assert n.update(inputs(t_s=1000.0, engine_speed_rpm=IDLE_MIN)).state is EssState.RUNNING


def test_an_engine_exactly_at_idle_is_adopted_as_running_not_refired() -> None:
    n = _restarted({"state": "RUNNING"})
    assert n.adopt(inputs(t_s=1000.0, engine_speed_rpm=IDLE_MIN)) == [] and n.state is EssState.KEY_OFF
    out = n.update(inputs(t_s=1000.0, engine_speed_rpm=IDLE_MIN))
    assert out.state is EssState.RUNNING and out.events[0] == f"KEY_OFF -> RUNNING: engine ready at {IDLE_MIN:.0f} rpm"


def test_an_engine_exactly_at_the_refire_speed_is_refired_at_adoption() -> None:
    n = _restarted({"state": "RUNNING"})
    speed = P.engine.refire_speed_min_rpm
    assert n.adopt(inputs(t_s=1000.0, engine_speed_rpm=speed, start_phase=StartPhase.IDLE)) == [
        f"KEY_OFF -> HANDOVER: supervisor restart: re-fire during run-down at {speed:.0f} rpm"
    ]


def test_a_restored_start_failed_says_the_cool_down_left() -> None:
    n = _restarted({"state": "START_FAILED", "cooldown_left_s": 0.5})
    assert n.adopt(inputs(t_s=1000.0, **still)) == ["KEY_OFF -> START_FAILED: supervisor restart: START_FAILED restored, cool-down 0.5 s left"]


# --------------------------------------------------------------------------- automatic restarts, seat empty


def test_automatic_restarts_with_the_seat_empty_go_ahead_while_the_lock_lever_is_engaged() -> None:
    """Battery, coolant and off-time restarts are not the operator's: with nobody in the seat they
    are allowed while the lock lever holds the hydraulics off (an operator request is not)."""
    deb = P.restart.battery_restart_debounce_s
    low_v = P.restart.battery_voltage_restart_below_V - 0.2
    cold = P.restart.coolant_restart_below_C - 5.0
    for low, reason in (({"battery_voltage_V": low_v}, RestartReason.BATTERY_VOLTAGE_LOW), ({"coolant_temp_C": cold}, RestartReason.COOLANT_COLD)):
        c, _ = stopped()
        c.update(inputs(t_s=100.0, seat_occupied=False, **low, **still))
        out = c.update(inputs(t_s=100.0 + deb, seat_occupied=False, **low, **still))
        assert out.state is EssState.CRANKING and out.restart_reason is reason, (reason, out.events)


def test_the_off_time_restart_says_how_long_the_engine_was_off() -> None:
    c, t = stopped()  # the fuel cut one step (0.1 s) before t
    out = c.update(inputs(t_s=t + 601.0, seat_occupied=False, **still))
    assert out.state is EssState.CRANKING and out.restart_reason is RestartReason.MAX_OFF_TIME
    off = P.restart.engine_off_time_max_s
    assert f"restart: engine off 601 s >= {off:.0f} s" in out.events


def test_a_late_fire_after_a_restored_start_failed_is_ready_without_a_trigger_latency() -> None:
    n = _restarted({"state": "START_FAILED", "cooldown_left_s": 2.0})
    n.adopt(inputs(t_s=1000.0, **still))
    out = n.update(inputs(t_s=1000.125, engine_speed_rpm=850.0, start_phase=StartPhase.RUNNING))
    assert out.state is EssState.RUNNING and out.events[0] == "START_FAILED -> RUNNING: engine ready at 850 rpm"


def test_the_first_withheld_restart_after_adopting_a_stop_is_reported() -> None:
    n = _restarted({"state": "STOPPED"})
    assert n.adopt(inputs(t_s=1000.0, **still)) is not None and n.state is EssState.STOPPED
    out = n.update(inputs(t_s=1000.125, lock_lever_engaged=False, seat_occupied=False, joystick_left_x=0.5, **still))
    assert out.state is EssState.STOPPED and out.events == ("restart withheld (joystick_left_x +0.50 beyond dead band 0.10): seat empty",)


def test_a_battery_exactly_at_the_stop_minimum_is_not_named_when_the_last_crank_sagged() -> None:
    c = running()
    v = P.stop.battery_voltage_stop_min_V
    out = c.update(inputs(t_s=0.125, battery_voltage_V=v, last_crank_min_voltage_V=9.0))
    crank_min = P.stop.crank_voltage_stop_min_V
    assert any(f"BATTERY_VOLTAGE_LOW (last crank sagged to 9.00 V < {crank_min:.2f} V)" in e for e in out.events), out.events


# --------------------------------------------------------------------------- the starter rule at its edges


def test_in_a_cranks_handover_the_starter_is_permitted_up_to_the_crank_time_and_no_longer() -> None:
    t0 = 20.0
    c = _cranking(t0)
    limit = P.starter.crank_time_max_s
    t, out = t0, None
    while t < t0 + limit:
        t += 0.125
        out = c.update(inputs(**_crank(t, engine_speed_rpm=600.0, start_phase=StartPhase.HANDOVER)))
        assert out.state is EssState.HANDOVER and out.engine_request == "start"
        assert out.starter_permitted, t  # one continuous crank: permitted above the engagement speed
    out = c.update(inputs(**_crank(t0 + limit + 0.125, engine_speed_rpm=600.0, start_phase=StartPhase.HANDOVER)))
    assert out.state is EssState.HANDOVER and not out.starter_permitted


def test_a_retry_exactly_at_the_end_of_the_cool_down_cranks_with_the_starter() -> None:
    c = _failed()  # failed at 0.125: cool-down until 0.125 + 5.0
    out = c.update(inputs(t_s=0.125 + COOL - 0.125, **still))
    assert out.state is EssState.START_FAILED and not out.pinion_engage_permitted
    out = c.update(inputs(t_s=0.125 + COOL, **still))
    assert out.state is EssState.CRANKING and out.starter_permitted and out.pinion_engage_permitted


def test_a_key_start_exactly_at_the_engagement_speed_cranks_with_the_starter() -> None:
    c = EssController(P)
    out = c.update(inputs(t_s=0.0, key=2, engine_speed_rpm=P.starter.pinion_engage_speed_max_rpm, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING and out.starter_permitted


def test_the_starter_stays_permitted_exactly_at_its_speed_limit() -> None:
    c = _cranking()
    vmax = P.starter.starter_speed_max_rpm
    assert c.update(inputs(**_crank(0.125, engine_speed_rpm=600.0))).starter_permitted
    out = c.update(inputs(**_crank(0.25, engine_speed_rpm=vmax, start_phase=StartPhase.HANDOVER)))
    assert out.state is EssState.HANDOVER and out.starter_permitted
    out = c.update(inputs(**_crank(0.375, engine_speed_rpm=vmax + 1.0, start_phase=StartPhase.HANDOVER)))
    assert not out.starter_permitted


# --------------------------------------------------------------------------- inhibit words


def test_the_inhibit_words_of_stale_invalid_conflicting_and_disabled_inputs() -> None:
    c = running()
    out = c.update(inputs(t_s=0.125, inputs_stale=True, ess_enabled=False))
    assert "stop inhibited: INPUT_STALE (an input is stale), ESS_DISABLED (ESS disabled)" in out.events
    out = c.update(inputs(t_s=0.25))
    assert f"stop inhibit cleared: {describe_inhibit(InhibitReason.INPUT_STALE | InhibitReason.ESS_DISABLED)}" in out.events
    out = c.update(inputs(t_s=0.375, inputs_invalid=True))
    assert "stop inhibited: INPUT_INVALID (an input is invalid)" in out.events
    c.update(inputs(t_s=0.5))
    out = c.update(inputs(t_s=0.625, id_conflict=True))
    assert "stop inhibited: INPUT_INVALID (identifier conflict: a frame with this node's identifier came from another sender)" in out.events


# --------------------------------------------------------------------------- unexpected start at its edges


def test_an_unexpected_start_counts_from_exactly_the_engagement_speed_and_above_its_own_limit() -> None:
    n = _stopping()
    low, limit = P.starter.pinion_engage_speed_max_rpm, P.engine.unexpected_start_speed_rpm
    assert n.update(inputs(t_s=1000.125, engine_speed_rpm=low, start_phase=StartPhase.IDLE)).state is EssState.STOPPING  # run down
    assert n.update(inputs(t_s=1000.25, engine_speed_rpm=limit, start_phase=StartPhase.IDLE)).state is EssState.STOPPING  # at the limit
    # above it: a FAULT once the speed has stayed there for the confirmation time (a reading spike is not a start)
    assert n.update(inputs(t_s=1000.375, engine_speed_rpm=limit + 1.0, start_phase=StartPhase.IDLE)).state is EssState.STOPPING
    out = n.update(inputs(t_s=1000.375 + P.engine.unexpected_start_confirm_s, engine_speed_rpm=limit + 1.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT and out.engine_request == "off" and not out.starter_permitted


def test_the_drivers_own_key_off_run_down_is_not_an_unexpected_start() -> None:
    c = running()
    assert c.update(inputs(t_s=0.125, key=0, engine_speed_rpm=300.0)).state is EssState.KEY_OFF
    assert c.update(inputs(t_s=0.25, key=0, engine_speed_rpm=300.0)).state is EssState.KEY_OFF
    out = c.update(inputs(t_s=0.375, key=1, engine_speed_rpm=300.0))  # key back to run while it coasts
    assert out.state is EssState.KEY_OFF and out.engine_request == "off"


# --------------------------------------------------------------------------- input validity, bands, the hourly cap


def test_each_non_finite_crank_voltage_or_coolant_makes_the_inputs_invalid() -> None:
    nan, inf = float("nan"), float("inf")
    for bad in ({"last_crank_min_voltage_V": nan}, {"last_crank_min_voltage_V": -inf}, {"coolant_temp_C": inf}, {"coolant_temp_C": -inf}):
        c = running()
        out = c.update(inputs(t_s=0.125, **bad))
        assert InhibitReason.INPUT_INVALID in out.inhibit, bad
    c = running()  # +inf crank voltage ("no crank yet") and NaN coolant ("not known yet") are not invalid
    out = c.update(inputs(t_s=0.125, last_crank_min_voltage_V=inf, coolant_temp_C=nan))
    assert InhibitReason.INPUT_INVALID not in out.inhibit and InhibitReason.INPUT_STALE in out.inhibit


def test_two_steps_at_the_same_time_are_both_valid() -> None:
    c = running()
    assert InhibitReason.INPUT_INVALID not in c.update(inputs(t_s=0.125)).inhibit
    assert InhibitReason.INPUT_INVALID not in c.update(inputs(t_s=0.125)).inhibit
    assert InhibitReason.INPUT_INVALID in c.update(inputs(t_s=0.0)).inhibit  # going back is invalid


def test_a_last_crank_exactly_at_the_crank_voltage_minimum_stays_inside_its_band() -> None:
    c = running()
    v = P.stop.crank_voltage_stop_min_V  # (no hysteresis on this band: enter and stay at the same value)
    for k in range(1, 4):
        out = c.update(inputs(t_s=0.125 * k, last_crank_min_voltage_V=v))
        assert InhibitReason.BATTERY_VOLTAGE_LOW not in out.inhibit, k


def test_a_stop_exactly_an_hour_old_no_longer_counts_toward_the_cap() -> None:
    n = EssController(params(**{"stop.stops_per_hour_max": 1}))
    n.restore({"state": "RUNNING", "stop_ages_s": [10.0]}, 1000.0)  # the stop at 990
    n.adopt(inputs(t_s=1000.0))
    assert InhibitReason.STOPS_PER_HOUR_CAP in n.update(inputs(t_s=1000.0)).inhibit
    assert InhibitReason.STOPS_PER_HOUR_CAP in n.update(inputs(t_s=990.0 + 3600.0 - 0.125)).inhibit
    assert InhibitReason.STOPS_PER_HOUR_CAP not in n.update(inputs(t_s=990.0 + 3600.0)).inhibit


def test_stale_and_invalid_at_once_are_both_reported() -> None:
    c = running()
    out = c.update(inputs(t_s=0.125, inputs_stale=True, inputs_invalid=True))
    assert InhibitReason.INPUT_STALE in out.inhibit and InhibitReason.INPUT_INVALID in out.inhibit


def test_the_hourly_cap_is_reported_beside_the_other_reasons() -> None:
    n = EssController(params(**{"stop.stops_per_hour_max": 1}))
    n.restore({"state": "RUNNING", "stop_ages_s": [10.0]}, 1000.0)
    n.adopt(inputs(t_s=1000.0))
    out = n.update(inputs(t_s=1000.0, ess_enabled=False))
    assert InhibitReason.STOPS_PER_HOUR_CAP in out.inhibit and InhibitReason.ESS_DISABLED in out.inhibit


def test_the_idle_band_is_entered_afresh_after_every_start() -> None:
    hi = P.engine.idle_speed_max_rpm
    between = hi + P.hysteresis.idle_speed_rpm / 2  # inside the hysteresis, outside the entry band
    c = running()  # at 900 rpm: inside the idle band
    assert InhibitReason.NOT_AT_IDLE not in c.update(inputs(t_s=0.125, engine_speed_rpm=between)).inhibit  # stays (hysteresis)
    assert c.update(inputs(t_s=0.25, key=0, engine_speed_rpm=between)).state is EssState.KEY_OFF
    out = c.update(inputs(t_s=0.375, engine_speed_rpm=between))  # key back to run: engine ready
    assert out.state is EssState.RUNNING and InhibitReason.NOT_AT_IDLE in out.inhibit


def test_every_reason_that_holds_is_in_the_inhibit_set_at_once() -> None:
    R = InhibitReason
    bad = dict(inputs_stale=True, ess_enabled=False, key=2, engine_speed_rpm=1100.0, soc_estimate=0.5, battery_voltage_V=12.0,
               hydraulic_demand_frac=0.5, lock_lever_engaged=False, joystick_left_x=0.5)
    common = R.INPUT_STALE | R.ESS_DISABLED | R.KEY_NOT_RUN | R.OPERATOR_ACTIVE | R.NOT_AT_IDLE | R.ENGINE_ON_TIME_SHORT | R.SOC_LOW | R.BATTERY_VOLTAGE_LOW | R.HYDRAULIC_DEMAND
    for coolant, r in ((30.0, R.COOLANT_COLD), (110.0, R.COOLANT_HOT)):
        c = running()
        out = c.update(inputs(t_s=0.125, coolant_temp_C=coolant, **bad))
        assert out.state is EssState.RUNNING and out.inhibit == common | r, describe_inhibit(out.inhibit)


def test_an_unknown_coolant_temperature_is_reported_beside_the_other_reasons() -> None:
    c = running()
    out = c.update(inputs(t_s=0.125, coolant_temp_C=float("nan"), ess_enabled=False))
    assert InhibitReason.INPUT_STALE in out.inhibit and InhibitReason.ESS_DISABLED in out.inhibit


def test_a_steps_events_are_said_once() -> None:
    c = running()
    out = c.update(inputs(t_s=0.125, key=0))
    assert out.events == ("RUNNING -> KEY_OFF: key off",)
    assert c.update(inputs(t_s=0.25, key=0)).events == ()  # the same decision again: no words
    snap = c.snapshot(0.25)
    assert snap["off_age_s"] is None and snap["refire"] is False  # key off: no ESS off-time runs, no re-fire


def test_the_step_that_stops_reports_the_inhibits_of_the_state_it_entered() -> None:
    """The decision of a step with a transition says why the engine may not stop *after* it: the
    stop that used up the hourly cap shows the cap at once."""
    c = EssController(params(**{"stop.stops_per_hour_max": 1}))
    c.update(inputs(t_s=0.0))
    t, out = 0.0, None
    while c.state is not EssState.STOPPING:
        t += 0.125
        out = c.update(inputs(t_s=t))
        assert t < 60.0
    assert out is not None and out.state is EssState.STOPPING and out.stops == 1
    assert InhibitReason.STOPS_PER_HOUR_CAP in out.inhibit


# --------------------------------------------------------------------------- found by the run at 8804a28
# (the starter-feedback FAULT, the conflict-cut crank that is not retried)


def test_a_crank_cut_by_a_conflict_says_once_that_the_triggers_are_not_evaluated_while_it_holds() -> None:
    """Back in STOPPED after a conflict cut the crank, the next step with the conflict still on
    says why no restart is evaluated - once (the words of a withheld restart start afresh there)."""
    c, t = stopped()
    req = {"engine_speed_rpm": 0.0, "lock_lever_engaged": False, "joystick_right_y": 0.6, "start_phase": StartPhase.IDLE}
    out = c.update(inputs(t_s=t + DT, **req))
    assert out.state is EssState.CRANKING
    out = c.update(inputs(t_s=t + 2 * DT, engine_speed_rpm=150.0, lock_lever_engaged=False, start_phase=StartPhase.CRANKING, id_conflict=True))
    assert out.state is EssState.STOPPED and out.failed_starts == 1
    said = "restart triggers not evaluated: identifier conflict (ESS decisions frozen)"
    out = c.update(inputs(t_s=t + 3 * DT, **req, id_conflict=True))
    assert out.state is EssState.STOPPED and said in out.events
    out = c.update(inputs(t_s=t + 4 * DT, **req, id_conflict=True))
    assert out.state is EssState.STOPPED and said not in out.events


def test_the_starter_feedback_fault_names_the_configured_release_time() -> None:
    p = params(**{"starter.starter_feedback_release_s": 0.6})
    c, t = stopped(p)
    out = c.update(inputs(t_s=t + 1.0, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.FAULT
    assert any("beyond the 600 ms release time; fuel off, starter off" in e for e in out.events), out.events


def test_an_adopted_controller_counts_the_release_time_from_its_adoption_not_its_first_update() -> None:
    """The node sends the safe command from its first usable inputs (adopt): starter feedback more
    than the release time after them is a starter nobody commanded, whenever the first update
    comes."""
    exact = 2.0**-4  # a release time binary floats hold exactly
    p = params(**{"starter.starter_feedback_release_s": exact})
    c = EssController(p)
    c.restore(None, 32.0)
    assert c.adopt(inputs(t_s=32.0, key=KeySwitch.RUN, **still)) is not None
    out = c.update(inputs(t_s=32.0 + exact + 2.0**-10, key=KeySwitch.RUN, starter_feedback=True, **still))
    assert out.state is EssState.FAULT and out.engine_request == "off"


def test_a_key_start_cut_by_a_conflict_says_why_the_held_key_does_not_crank_again() -> None:
    """Back in KEY_OFF after a conflict cut the key start, the key still held in START: the next
    step says the key start is refused, and why (the conflict), once."""
    c = EssController(P)
    c.update(inputs(t_s=0.0, **still))
    assert c.update(inputs(t_s=DT, key=KeySwitch.START, **still)).state is EssState.CRANKING
    out = c.update(inputs(t_s=2 * DT, key=KeySwitch.START, engine_speed_rpm=120.0, start_phase=StartPhase.CRANKING, id_conflict=True))
    assert out.state is EssState.KEY_OFF and out.failed_starts == 1
    out = c.update(inputs(t_s=3 * DT, key=KeySwitch.START, id_conflict=True, **still))
    assert out.state is EssState.KEY_OFF
    refused = [e for e in out.events if e.startswith("key start refused")]
    assert len(refused) == 1 and "identifier conflict=True" in refused[0], out.events
    out = c.update(inputs(t_s=4 * DT, key=KeySwitch.START, id_conflict=True, **still))
    assert not any(e.startswith("key start refused") for e in out.events)


_TICK = 2.0**-9  # a sample period binary floats hold exactly (~2 ms)


def _turned_after_rest(rest_rpm: float, rest_s: float) -> EssOutputs:
    """STOPPED, the engine still at ``rest_rpm`` for ``rest_s`` (sampled every _TICK from a time
    binary floats hold exactly), then turned at 60 rpm - above the at-rest speed (50 rpm), below
    the run-down one (200 rpm) for up to 0.1 s: the decision that ends in FAULT, else the last one."""
    c, t = stopped()
    base = float(int(t) + 2)
    c.update(inputs(t_s=base - _TICK, engine_speed_rpm=40.0, start_phase=StartPhase.IDLE))  # not still: no rest yet
    k = 0
    while k * _TICK <= rest_s:
        out = c.update(inputs(t_s=base + k * _TICK, engine_speed_rpm=rest_rpm, start_phase=StartPhase.IDLE))
        assert out.state is EssState.STOPPED
        k += 1
    for j in range(int(0.1 / _TICK)):
        out = c.update(inputs(t_s=base + (k + j) * _TICK, engine_speed_rpm=60.0, start_phase=StartPhase.IDLE))
        if out.state is EssState.FAULT:
            break
    return out


def test_an_engine_at_rest_for_exactly_the_at_rest_time_is_at_rest() -> None:
    assert P.engine.at_rest_time_s == 0.5 and P.engine.unexpected_start_at_rest_speed_rpm < 60.0 < P.engine.unexpected_start_speed_rpm
    out = _turned_after_rest(0.0, P.engine.at_rest_time_s)  # the last still sample exactly at_rest_time_s after the first
    assert out.state is EssState.FAULT and out.engine_request == "off"
    assert any("after it had been at rest for 0.5 s" in e for e in out.events), out.events
    assert _turned_after_rest(0.0, P.engine.at_rest_time_s - _TICK).state is EssState.STOPPED  # one sample short: not at rest


def test_an_engine_exactly_at_the_stopped_speed_is_at_rest() -> None:
    out = _turned_after_rest(P.engine.engine_stopped_speed_max_rpm, P.engine.at_rest_time_s + 0.1)
    assert out.state is EssState.FAULT and any("after it had been at rest" in e for e in out.events), out.events


def _turning_from(t_over: float) -> EssController:
    """KEY_OFF with the key in run, the engine still at t_over - 1, then turning at 250 rpm (above
    the run-down limit, 200 rpm, below idle) from ``t_over``."""
    c = EssController(P)
    assert c.update(inputs(t_s=t_over - 1.0, **still)).state is EssState.KEY_OFF
    assert c.update(inputs(t_s=t_over, engine_speed_rpm=250.0, start_phase=StartPhase.IDLE)).state is EssState.KEY_OFF
    return c


def test_an_unexpected_start_is_confirmed_at_exactly_the_confirm_time_less_its_tolerance() -> None:
    # the rule: turning for unexpected_start_confirm_s, less 1 ns for sampled times (10 periods of
    # 2 ms add up to a little under 20 ms in floats); at that very edge the start is confirmed
    edge = P.engine.unexpected_start_confirm_s - 1e-9
    c = _turning_from(0.0)
    out = c.update(inputs(t_s=edge, engine_speed_rpm=250.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT and out.engine_request == "off"
    c = _turning_from(0.0)
    assert c.update(inputs(t_s=edge - 1e-6, engine_speed_rpm=250.0, start_phase=StartPhase.IDLE)).state is EssState.KEY_OFF


def test_the_unexpected_start_fault_says_how_long_the_engine_turned() -> None:
    c = _turning_from(16.0)
    out = c.update(inputs(t_s=16.75, engine_speed_rpm=250.0, start_phase=StartPhase.IDLE))  # a sample 750 ms later
    assert out.state is EssState.FAULT
    assert any("engine turning at 250 rpm > 200 rpm for 750 ms in KEY_OFF after it had run down" in e for e in out.events), out.events


def test_an_engine_found_turning_that_this_controller_never_saw_run_down_is_no_unexpected_start() -> None:
    """The run-down rule needs the run-down: a new controller (no adoption) that finds the engine
    turning at 250 rpm with the key in run - the driver's coasting engine - waits in KEY_OFF."""
    c = EssController(P)
    for k in range(5):
        out = c.update(inputs(t_s=0.05 * k, engine_speed_rpm=250.0, start_phase=StartPhase.IDLE))
        assert out.state is EssState.KEY_OFF and out.engine_request == "off", out.events
