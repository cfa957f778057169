"""restore() of a snapshot that lacks fields (an older layout, a hand-written file): each missing
field takes the value of a clean first start, and the re-fire's handover time limit is exclusive
(mutation survivors, docs/MUTATION.md)."""

from __future__ import annotations

import math

from supervisor.codes import EssState, RestartReason, StartPhase
from supervisor.stop_start.controller import EssController
from ess_support import inputs, params

P = params()


def test_a_snapshot_with_only_its_state_restores_a_clean_protection_state() -> None:
    n = EssController(P)
    n.restore({"state": "STOPPED"}, 500.0)
    assert n._attempts_this_start == 0 and n._cooldown_until == -math.inf and list(n._stop_times) == []
    assert n._off_since is None and n._lever_seen_engaged is False and n._restart_reason is RestartReason.NONE
    assert n._no_stop_until_key_off is False
    assert (n.stops, n.restarts, n.start_attempts, n.failed_starts) == (0, 0, 0, 0)
    assert n.snapshot(500.0) == {
        "state": "KEY_OFF", "refire": False, "attempts_this_start": 0, "cooldown_left_s": 0.0, "stop_ages_s": [],
        "off_age_s": None, "lever_seen_engaged": False, "restart_reason": "NONE", "no_stop_until_key_off": False,
        "stops": 0, "restarts": 0, "start_attempts": 0, "failed_starts": 0,
    }


def test_the_refire_handover_limit_is_exclusive() -> None:
    n = EssController(P)
    n.restore({"state": "RUNNING"}, 1000.0)
    n.adopt(inputs(t_s=1000.0, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert n.state is EssState.HANDOVER
    limit = P.starter.handover_time_max_s
    out = n.update(inputs(t_s=1000.0 + limit, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.HANDOVER  # exactly at the limit: still re-firing
    out = n.update(inputs(t_s=1000.0 + limit + 0.125, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPING and any("re-fire did not catch (600 rpm)" in e for e in out.events)


def test_a_low_battery_restarts_exactly_when_its_debounce_time_is_reached() -> None:
    from ess_support import stopped

    c, t = stopped()
    low = P.restart.battery_voltage_restart_below_V - 0.2
    t0 = 100.0  # exact binary times: the debounce compares t - since with the limit itself
    deb = P.restart.battery_restart_debounce_s
    out = c.update(inputs(t_s=t0, engine_speed_rpm=0.0, battery_voltage_V=low, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPED
    out = c.update(inputs(t_s=t0 + deb - 0.125, engine_speed_rpm=0.0, battery_voltage_V=low, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPED
    out = c.update(inputs(t_s=t0 + deb, engine_speed_rpm=0.0, battery_voltage_V=low, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING and out.restart_reason is RestartReason.BATTERY_VOLTAGE_LOW


def test_the_countdown_words_give_the_time_left_of_a_quiet_that_began_earlier() -> None:
    from ess_support import running

    c = running()
    on = P.stop.engine_on_time_min_s
    t = 0.0
    while t < on - 2.0:  # the operator busy until 2 s before the engine-on time is reached
        t = round(t + 0.125, 10)
        c.update(inputs(t_s=t, lock_lever_engaged=False, joystick_left_y=0.6))
    quiet_from = round(t + 0.125, 10)
    t = quiet_from
    while True:
        out = c.update(inputs(t_s=t, lock_lever_engaged=False))
        if out.state is EssState.IDLE_COUNTDOWN:
            break
        t = round(t + 0.125, 10)
        assert t < on + 1.0
    left = P.stop.neutral_delay_s - (t - quiet_from)
    assert any(f"operator quiet, stop in {left:.1f} s" in e for e in out.events), out.events


def test_the_lock_lever_makes_the_neutral_band_be_entered_afresh() -> None:
    from ess_support import running

    band = P.stop.joystick_dead_band_frac
    between = band + P.hysteresis.dead_band_frac / 2  # inside the hysteresis, outside the entry band
    c = running()
    c._quiet(inputs(joystick_left_y=0.0, lock_lever_engaged=False).operator)  # neutral entered
    assert c._quiet(inputs(joystick_left_y=between, lock_lever_engaged=False).operator)  # stays (hysteresis)
    assert c._quiet(inputs(joystick_left_y=between, lock_lever_engaged=True).operator)  # locked out: quiet
    assert not c._quiet(inputs(joystick_left_y=between, lock_lever_engaged=False).operator)  # entered afresh: not neutral
