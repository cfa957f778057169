"""The persisted protection state, field by field (EssController.snapshot / restore): the exact
names and values supervisor/persist.py writes, ages below one second included, and each field
read back by restore() from the same name (mutation survivors, docs/MUTATION.md)."""

from __future__ import annotations

import json
import math

from supervisor.codes import EssState, RestartReason, StartPhase
from supervisor.stop_start.controller import EssController
from ess_support import DT, inputs, params, running

P = params()


def _stopping() -> tuple[EssController, float]:
    c, t = running(), 0.0
    while c.state is not EssState.STOPPING:
        t = round(t + DT, 10)
        c.update(inputs(t_s=t))
    return c, t


def test_the_snapshot_of_a_run_down_names_every_field_with_its_exact_value() -> None:
    c, t_stop = _stopping()
    snap = c.snapshot(t_stop + 0.25)
    assert snap == {
        "state": "STOPPING",
        "refire": False,
        "attempts_this_start": 0,
        "cooldown_left_s": 0.0,
        "stop_ages_s": [0.25],
        "off_age_s": 0.25,
        "lever_seen_engaged": True,
        "restart_reason": "NONE",
        "no_stop_until_key_off": False,
        "stops": 1,
        "restarts": 0,
        "start_attempts": 0,
        "failed_starts": 0,
    }
    # a snapshot taken "before" the stop (a clock that went back) never gives a negative age
    early = c.snapshot(t_stop - 0.1)
    assert early["stop_ages_s"] == [0.0] and early["off_age_s"] == 0.0


def test_a_refire_and_a_failed_attempt_are_in_the_snapshot_under_their_names() -> None:
    c, t = _stopping()
    t = round(t + DT, 10)
    speed = P.engine.refire_speed_min_rpm + 50.0
    out = c.update(inputs(t_s=t, engine_speed_rpm=speed, lock_lever_engaged=False, joystick_right_y=0.5))
    assert out.state is EssState.HANDOVER
    snap = c.snapshot(t)
    assert snap["refire"] is True and snap["state"] == "HANDOVER" and snap["restart_reason"] == "LOCK_LEVER_RELEASED"
    # the re-fire does not catch; the engine runs down; the crank fails once
    t = round(t + DT, 10)
    out = c.update(inputs(t_s=t, engine_speed_rpm=P.engine.refire_speed_min_rpm - 10.0, lock_lever_engaged=False))
    assert out.state is EssState.STOPPING and c.snapshot(t)["refire"] is False  # the re-fire is over
    t = round(t + DT, 10)
    assert c.update(inputs(t_s=t, engine_speed_rpm=0.0, lock_lever_engaged=False, start_phase=StartPhase.IDLE)).state is EssState.CRANKING
    t = round(t + DT, 10)
    assert c.update(inputs(t_s=t, engine_speed_rpm=100.0, lock_lever_engaged=False, start_phase=StartPhase.FAILED)).state is EssState.START_FAILED
    snap = c.snapshot(t + 0.5)
    assert snap["attempts_this_start"] == 1 and snap["refire"] is False
    assert math.isclose(snap["cooldown_left_s"], P.starter.attempt_cooldown_s - 0.5)
    assert snap["lever_seen_engaged"] is True and snap["failed_starts"] == 1 and snap["start_attempts"] == 1


def test_restore_reads_each_field_back_from_its_name() -> None:
    snap = {
        "state": "STOPPED",
        "refire": False,
        "attempts_this_start": 2,
        "cooldown_left_s": 3.0,
        "stop_ages_s": [10.0, 0.5],
        "off_age_s": 0.5,
        "lever_seen_engaged": True,
        "restart_reason": "SOC_LOW",
        "no_stop_until_key_off": True,
        "stops": 7,
        "restarts": 6,
        "start_attempts": 9,
        "failed_starts": 3,
    }
    n = EssController(P)
    n.restore(json.loads(json.dumps(snap)), 100.0)
    again = n.snapshot(100.0)
    assert {k: v for k, v in again.items() if k != "state"} == {k: v for k, v in snap.items() if k not in ("state", "refire")} | {"refire": False}
    assert n._attempts_this_start == 2 and n._lever_seen_engaged is True
    assert n._restart_reason is RestartReason.SOC_LOW


def test_the_conservative_start_runs_the_lockout_cool_down_from_the_restore_time() -> None:
    from supervisor.codes import KeySwitch

    n = EssController(P)
    n.restore(None, 100.0, conservative=True)
    snap = n.snapshot(100.0)
    assert snap["cooldown_left_s"] == P.starter.lockout_cooldown_s and snap["no_stop_until_key_off"] is True
    out = n.update(inputs(t_s=100.0 + 1.0, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.KEY_OFF and not out.pinion_engage_permitted
    assert any("key start refused" in e and f"cool-down {P.starter.lockout_cooldown_s - 1.0:.0f} s left" in e for e in out.events)
    out = n.update(inputs(t_s=100.0 + P.starter.lockout_cooldown_s, key=KeySwitch.START, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.CRANKING
