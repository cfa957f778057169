"""The supervisor node against hostile traffic (issue 15, supervisor/node.py and supervisor/gate.py):
an identifier conflict withholds the starter (not the fuel) and reaches the ESS controller; a
PlantStep that jumps is not adopted as time and invalidates nothing; a rejected ET1 never makes
the inputs invalid; an untrusted input is stale.  The gate's unit test runs in the safety
coverage gate (tests/system/test_safety_coverage.py)."""

from __future__ import annotations

import can
import pytest

from supervisor.gate import gate_command
from supervisor.start.records import EngineCommand, StarterMode


def _cmd(solenoid: bool = True, torque: float = 20.0, fuel: bool = True) -> EngineCommand:
    return EngineCommand(solenoid, StarterMode.TORQUE, torque, fuel, 30.0 if fuel else 0.0)


@pytest.mark.parametrize("request_", ["start", "run"])
def test_gate_an_identifier_conflict_withholds_the_starter_but_not_the_fuel(request_: str) -> None:
    kw = dict(starter_permitted=True, pinion_engage_permitted=True, pinion_engaged=False, stale=frozenset(), invalid=False, engine_request=request_)
    ok, gated = gate_command(_cmd(), **kw)  # type: ignore[arg-type]
    assert not gated and ok.solenoid and ok.starter_torque_cmd_Nm == 20.0
    out, gated = gate_command(_cmd(), **kw, id_conflict=True)  # type: ignore[arg-type]
    assert gated and not out.solenoid and out.starter_torque_cmd_Nm == 0.0
    assert out.injection_enable and out.fuel_mass_mg_per_stroke == 30.0  # fuel follows the (frozen) ESS request
    out, gated = gate_command(_cmd(solenoid=False, torque=0.0), **kw, id_conflict=True)  # type: ignore[arg-type]
    assert not gated and out.injection_enable


# --------------------------------------------------------------------------- the node on a live loop

from sim.loop import run_closed_loop  # noqa: E402
from tools.faults.inprocess import ThirdSender, idle_machine  # noqa: E402


def _status(sup, frames: list[can.Message]) -> dict | None:  # type: ignore[no-untyped-def]
    sid = sup.codec.by_name["SUP_ESS_STATUS"].frame_id
    for f in frames:
        if f.arbitration_id == sid:
            return sup.codec.check_and_decode(sup.codec.by_name["SUP_ESS_STATUS"], bytes(f.data))[0]
    return None


def test_a_foreign_sup_engine_cmd_is_a_conflict_that_reaches_the_controller_and_the_status() -> None:
    pn, sup = idle_machine(0.5)
    seen: list[bool] = []
    orig = sup.ess.update
    sup.ess.update = lambda i: (seen.append(i.id_conflict), orig(i))[1]  # type: ignore[method-assign]
    ts = ThirdSender(pn, sup)
    cmd_id = sup.codec.by_name["SUP_ENGINE_CMD"].frame_id
    # the supervisor's own frames coming back (an interface that loops sends back) are no conflict
    frames = sup.tick()
    for f in frames:
        assert sup.on_frame(f) is None
    assert sup.rx.own_echoes == len(frames) and sup.rx.conflicts_total == 0
    once = []

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        if once or sender != "SUPERVISOR" or msg.arbitration_id != cmd_id:
            return []
        once.append(1)
        return [ts.forge_next(msg)]

    ts.react = react
    statuses: list[dict] = []
    orig_tick = sup.tick

    def tick(now_s: float | None = None) -> list[can.Message]:
        out = orig_tick(now_s)
        st = _status(sup, out)
        if st is not None:
            statuses.append(st)
        return out

    sup.tick = tick  # type: ignore[method-assign]
    t0 = sup.now_s
    run_closed_loop(pn, sup, 0.5)
    assert sup.rx.conflicts_total == 1
    assert seen[0] is False and True in seen
    k = seen.index(True)
    assert all(seen[k : k + 400])  # held for id_conflict_hold_s (1 s) after the frame
    assert any(s["IdConflict"] == 1 for s in statuses)
    assert sup.last is not None and sup.last.id_conflict and sup.last.t_s - t0 < 1.0
    run_closed_loop(pn, sup, 1.0)
    assert not sup.last.id_conflict and seen[-1] is False  # over after the hold
    assert statuses[-1]["IdConflict"] == 0


def test_a_conflict_the_plant_reports_on_plant_machine_is_a_conflict_here() -> None:
    pn, sup = idle_machine(0.3)
    ts = ThirdSender(pn, sup)
    op_id = sup.codec.by_name["PLANT_OPERATOR"].frame_id
    sent = []

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        if sent or sender != "PLANT" or msg.arbitration_id != op_id:
            return []
        sent.append(1)
        return [ts.forge_next(msg, KeySwitch=1)]  # a PLANT_OPERATOR the plant did not send

    ts.react = react
    run_closed_loop(pn, sup, 0.2)
    assert pn.rx.conflicts_total == 1 and sup.rx.conflicts_total == 0
    assert sup.last is not None and sup.last.id_conflict  # told by PLANT_MACHINE.IdConflict


def test_a_forged_step_jump_is_not_time_and_invalidates_nothing() -> None:
    pn, sup = idle_machine(0.5)
    ts = ThirdSender(pn, sup)
    crank_id = sup.codec.by_name["PLANT_CRANK"].frame_id
    forged: list[int] = []

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        if forged or sender != "PLANT" or msg.arbitration_id != crank_id:
            return []
        step = int(ts.values_of(msg)["PlantStep"])
        forged.append(step)
        return [ts.forge_next(msg, PlantStep=(step + 30000) & 0xFFFF)]

    ts.react = react
    bad = []
    run_closed_loop(pn, sup, 0.3, on_record=lambda s, p: bad.append(s.last.invalid or bool(s.last.stale)))
    assert sup.time_rejects == 1 and sup.time_resyncs == 0 and not any(bad)
    assert abs(sup.now_s - pn.t_s) < 1e-9
    assert sup.rx.rejected_by_reason() == {"implausible_time": 1}


def test_two_consistent_steps_of_a_new_time_line_are_adopted_and_a_silence_opens_it() -> None:
    pn, sup = idle_machine(0.2)
    tx_vals = {"CrankSync": 0, "CrankAngle": 0.0, "EngineSpeedHr": 850.0}
    from ess.messages import Transmitter

    other = Transmitter(sup.codec)
    for _ in range(9):
        other.frame("PLANT_CRANK", {**tx_vals, "PlantStep": 0})
    now = sup.now_s
    r1 = sup.on_frame(other.frame("PLANT_CRANK", {**tx_vals, "PlantStep": 3}))
    assert r1 is not None and getattr(r1, "reason", "") == "implausible_time" and sup.now_s == now
    r2 = sup.on_frame(other.frame("PLANT_CRANK", {**tx_vals, "PlantStep": 4}))  # continues: a new time line
    # its counter is a jump from the genuine chain, but it is the 2nd consistent one: resynchronised
    assert getattr(r2, "name", "") == "PLANT_CRANK" and not hasattr(r2, "reason")
    assert sup.time_resyncs == 1 and abs(sup.now_s - (now + sup.dt)) < 1e-9
    sup.peer_silent()
    r3 = sup.on_frame(other.frame("PLANT_CRANK", {**tx_vals, "PlantStep": 40000}))
    assert not hasattr(r3, "reason") and sup.time_rejects == 1  # after a silence: adopted whatever it is


def test_a_bad_et1_never_invalidates_but_a_bad_plant_elec_does() -> None:
    pn, sup = idle_machine(0.3)
    et1 = sup.codec.by_name["ET1"]
    sup.on_frame(can.Message(arbitration_id=et1.frame_id, is_extended_id=True, data=bytes(7), dlc=7))
    sup.tick()
    assert sup.last is not None and not sup.last.invalid
    elec = sup.codec.by_name["PLANT_ELEC"]
    sup.on_frame(can.Message(arbitration_id=elec.frame_id, is_extended_id=True, data=bytes(8)))  # bad CRC
    sup.tick()
    assert sup.last.invalid
    assert sup.rx.rejected_by_reason() == {"wrong_dlc": 1, "bad_crc": 1}


def test_an_untrusted_input_is_stale_and_said_on_the_status() -> None:
    pn, sup = idle_machine(0.3)
    ts = ThirdSender(pn, sup)
    elec_id = sup.codec.by_name["PLANT_ELEC"].frame_id

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        return [ts.forge_next(msg)] if sender == "PLANT" and msg.arbitration_id == elec_id else []

    ts.react = react
    statuses: list[dict] = []
    run_closed_loop(pn, sup, 0.3, on_record=lambda s, p: None)
    assert sup.rx.untrusted_events["PLANT_ELEC"] == 1
    assert "PLANT_ELEC" in sup.last.stale
    frames = sup.tick()
    st = _status(sup, frames) or {}
    statuses.append(st)
    sup._next_status_t = 0.0  # the next tick sends one
    st = _status(sup, sup.tick())
    assert st is not None and st["InputUntrusted"] == 1 and st["InputsStale"] == 1


def test_replayed_crank_frames_just_behind_are_never_a_new_time_line() -> None:
    pn, sup = idle_machine(0.3)
    ts = ThirdSender(pn, sup)
    crank_id = sup.codec.by_name["PLANT_CRANK"].frame_id
    last: list[can.Message] = []

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        if sender != "PLANT" or msg.arbitration_id != crank_id:
            return []
        out = list(last[-2:])  # replay the two frames before this one, in order
        last.append(msg)
        return out

    ts.react = react
    bad = []
    run_closed_loop(pn, sup, 0.5, on_record=lambda s, p: bad.append(s.last.invalid or bool(s.last.stale)))
    assert sup.time_resyncs == 0 and sup.time_rejects > 200
    assert abs(sup.now_s - pn.t_s) < 1e-9
    assert pn.plant.engine_speed_rpm() > 700.0
