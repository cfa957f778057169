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
