"""Issue 15 across processes: plant, supervisor and a forger on udp_multicast in a private network
namespace (tools/faults/procs.py).  The forger answers each genuine SUP_ENGINE_CMD with its own
(counter + 1, valid CRC, starter and fuel on) once the ESS has the engine stopped."""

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
