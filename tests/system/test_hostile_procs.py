"""Issue 15 across processes: plant, supervisor and a forger on udp_multicast in a private network
namespace (tools/faults/procs.py): the forger answers each genuine SUP_ENGINE_CMD with its own
(counter + 1, valid CRC, starter and fuel on) once the ESS has the engine stopped; or forges
PLANT_OPERATOR (one frame, a stream at the operator period); or floods PLANT_CRANK's identifier."""

from __future__ import annotations

import pytest

from tools.faults.procs import run_conflict_case
from tools.process_pair import netns_unavailable_reason

pytestmark = pytest.mark.skipif(netns_unavailable_reason() is not None, reason=f"no private network namespace: {netns_unavailable_reason()}")


def test_the_forged_command_stream_across_processes_is_a_conflict_and_drives_nothing(tmp_path) -> None:
    r = run_conflict_case(tmp_path, attack_frames=300, duration_s=15.0)
    m = r.measured
    assert m["plant_rc"] == 0 and m["supervisor_rc"] == 0  # nobody exits
    assert m["forger"]["armed"] and m["forger"]["forged_frames"] == 300
    # the supervisor tells its own echoes (udp_multicast loops every send back) from the forger's frames
    assert m["supervisor_own_echoes"] > 5000
    assert m["supervisor_id_conflicts"] == {"SUP_ENGINE_CMD": 300}
    # the plant: untrusted stream, actuators safe
    assert m["plant_rx_rejected"].get("counter_repeat", 0) >= 5 and m["plant_untrusted_steps"] > 0
    assert m["starter_or_solenoid_periods"] <= 5 and m["fuel_enabled_periods"] <= 5
    assert m["max_speed_after_stop_rpm"] < 100.0
    # the forged periods the plant obeyed (<= 5, 10 ms) show as starter feedback nobody here
    # commanded - a FAULT - if a PLANT_ELEC frame (every 10 ms) fell inside them; if none did, the
    # pulse was too short to mesh the pinion (30 ms) and the ESS stays STOPPED: no crank either way
    assert (m["ess_after_stop"], m["supervisor_last_state"]) in (([], "STOPPED"), (["FAULT"], "FAULT"))
    assert r.detected and r.safe_state


def test_a_crank_flood_across_processes_is_rejected_and_counted_and_nobody_exits(tmp_path) -> None:
    from tools.faults.procs import run_flood_case

    r = run_flood_case(tmp_path, attack_frames=1500, duration_s=4.0)
    m = r.measured
    assert m["plant_rc"] == 0 and m["supervisor_rc"] == 0
    assert m["forger"]["forged_frames"] > 1000 and m["forger"]["random_frames"] > 300
    rej = m["supervisor_rx_rejected"]
    assert rej.get("bad_crc", 0) > 1000
    assert set(rej) <= {"bad_crc", "implausible_time", "counter_jump", "counter_repeat", "implausible"}
    assert m["time_resyncs"] == 0  # the time base never moved
    assert m["min_speed_after_1s_rpm"] > 700.0 and m["last_state"] == "RUNNING"


@pytest.mark.parametrize("stream", [False, True], ids=["one frame", "stream at the operator period"])
def test_a_forged_operator_across_processes_is_a_conflict_and_cranks_at_most_one_period(tmp_path, stream: bool) -> None:
    """The plant reports the conflict on PLANT_MACHINE at once; whether the supervisor acts on the
    forged frame first depends on the frames' order on the bus: if it does, the crank it began ends
    within 2 periods, and it is never retried (the run goes 6.5 s past the forged frame, beyond the
    5 s cool-down)."""
    from tools.faults.procs import run_operator_case

    r = run_operator_case(tmp_path, stream=stream, duration_s=20.0)
    m = r.measured
    assert m["plant_rc"] == 0 and m["supervisor_rc"] == 0
    n = 20 if stream else 1
    assert m["forger"]["forged_frames"] == n and m["plant_id_conflicts"] == {"PLANT_OPERATOR": n}
    assert m["forged_t_s"] is not None and m["forged_t_s"] < 20.0 - 6.5
    assert m["starter_or_solenoid_periods"] <= 5 and m["max_speed_after_rpm"] < 100.0
    assert m["cranks_after"] <= 1 and m["last_state"] == "STOPPED"
    if m["cranks_after"]:
        assert [x["state"] for x in m["transitions_after"]] == ["CRANKING", "STOPPED"]
        assert m["crank_ended_after_ms"] <= 2 * 2.0
    assert r.detected and r.safe_state
