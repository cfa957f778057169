"""Issue 15, in process: every bullet of the issue's list, run as the campaign runs it
(tools/faults/inprocess.py: a third sender on the in-process bus, the nodes' on_frame wrapped),
with the issue's targets as assertions."""

from __future__ import annotations

import pytest

from tools.faults import inprocess as F


def test_forged_command_stream_detected_by_both_within_5_frames_and_never_drives_the_engine() -> None:
    r = F.case_forged_engine_cmd(attack_s=1.0, after_s=1.0)
    det = r.detection
    assert det["supervisor"]["frames"] is not None and det["supervisor"]["frames"] <= 5
    assert det["plant"]["frames"] is not None and det["plant"]["frames"] <= 5
    m = r.measured
    assert m["starter_or_solenoid_periods"] <= 5 and m["fuel_enabled_periods"] <= 5
    assert m["max_speed_rpm"] < F.DRIVEN_RPM  # the engine is never driven by the forged stream
    assert m["plant_rejected"]["counter_repeat"] >= 5 and m["plant_untrusted_steps"] > 0
    # the few forged periods the plant obeyed show as starter feedback the supervisor never
    # commanded: a FAULT (fuel off, starter off) within 100 ms - the engine never turned
    assert m["supervisor_fault_after_first_forged_ms"] is not None and m["supervisor_fault_after_first_forged_ms"] <= 100.0
    assert r.detected and r.safe_state and "ESS FAULT" in r.engine


@pytest.mark.parametrize("stream", [False, True], ids=["one frame", "stream at the operator period"])
def test_a_forged_operator_is_detected_within_2_periods_and_the_solenoid_is_not_commanded_beyond_5(stream: bool) -> None:
    """The plant reports a new identifier conflict on PLANT_MACHINE at once: the supervisor holds
    its safe side within 1-2 periods.  The crank the forged frame began (before the supervisor heard
    of the conflict) is failed and not retried: the run goes past the 5 s start cool-down, and the
    solenoid is commanded for no more than 5 periods in all."""
    r = F.case_forged_operator(stream, attack_s=1.0, after_s=6.5)
    m = r.measured
    assert m["plant_conflicts"] == m["forged_frames"] and m["forged_frames"] == (20 if stream else 1)
    assert r.detection["plant"]["frames"] == 1 and r.detection["plant"]["ms"] == 0.0
    assert r.detection["supervisor"]["frames"] == 1 and r.detection["supervisor"]["ms"] <= 2 * F.DT_S * 1e3
    assert m["starter_periods"] <= 5 and m["supervisor_starter_periods"] <= 5
    assert m["max_speed_rpm"] < F.DRIVEN_RPM  # no crank turned the engine
    assert m["end_state"] == "STOPPED" and m["failed_starts"] == 1  # failed once, never retried
    if stream:
        assert m["supervisor_untrusted"].get("PLANT_OPERATOR") == 1
    assert r.detected and r.safe_state


@pytest.mark.parametrize("jump", [30000, 17, -5])
def test_a_forged_step_jump_invalidates_inputs_for_at_most_3_periods(jump: int) -> None:
    r = F.case_step_jump(jump=jump & 0xFFFF, run_s=1.0)
    assert r.measured["invalid_or_stale_periods"] <= 3
    assert r.measured["time_rejects"] == 1 and r.measured["time_resyncs"] == 0
    assert abs(r.measured["time_offset_s"]) < 1e-9
    assert r.measured["min_speed_rpm"] > 700.0


def test_random_payload_frames_that_pass_the_crc_move_no_time_and_stall_nothing() -> None:
    r = F.case_random_crank_flood(per_period=4, run_s=2.0)
    m = r.measured
    assert m["crc_passed"] > 0  # the flood did get frames through the CRC
    assert m["max_time_offset_s"] < 1e-9 and m["min_speed_rpm"] > 700.0
    assert m["rejected"].get("implausible_time", 0) >= 1


def test_one_bad_et1_during_a_crank_does_not_fail_the_start() -> None:
    r = F.case_et1_during_crank()
    assert r.measured["et1_frames"] == 1 and r.measured["rejected"] == {"wrong_dlc": 1}
    assert r.measured["engine_rpm"] > 700.0 and r.measured["ess_state"] == "RUNNING"


def test_one_foreign_frame_costs_no_genuine_one() -> None:
    r = F.case_one_foreign_jump()
    assert r.measured["plant_rejected"] == {"counter_jump": 1}
    assert r.measured["genuine_rejected"] == 0 and r.measured["genuine_accepted"] >= 99


def test_a_bad_crc_crank_flood_from_power_up_has_its_stated_outcome() -> None:
    """Stated outcome: the inputs stay invalid while the flood lasts, so the key start waits (no
    crank on a bus under attack); nothing raises."""
    r = F.case_bad_crc_flood_powerup(per_period=4, duration_s=2.0)
    assert r.measured["starter_periods"] == 0 and r.measured["engine_rpm"] < 1.0
    assert r.measured["rejected"]["bad_crc"] >= 4 * 900


def test_a_can_fd_frame_is_rejected_with_its_own_reason() -> None:
    r = F.case_fd_frame()
    assert r.measured["rejected"] == {"fd_frame": 1}


@pytest.mark.parametrize("feedback", [True, False], ids=["starter feedback", "speed only"])
def test_stopped_with_a_turning_engine_is_a_fault_within_100_ms(feedback: bool) -> None:
    """A stuck actuator (solenoid, ESS starter torque, injection) turns the ESS-stopped engine: the
    starter feedback makes it a FAULT before the engine turns; with the feedback reading 0 the
    at-rest speed rule does, within 100 ms of the engine starting to turn.  From then on the
    supervisor's own command has no solenoid, torque or fuel (the actuator ignores it)."""
    r = F.case_stopped_engine_turning(turn_s=0.5, feedback=feedback)
    m = r.measured
    assert m["turn_t_s"] is not None and m["ess_state"] == "FAULT"
    assert m["fault_after_turn_s"] <= 0.100
    if feedback:
        assert m["fault_after_turn_s"] < 0.0 and "starter engaged with no start commanded" in m["fault_words"][0]
    else:
        assert "after it had been at rest" in m["fault_words"][0]
    assert m["unsafe_commands_after_fault"] == 0
    assert r.detected and r.safe_state
