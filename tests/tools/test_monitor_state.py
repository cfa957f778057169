"""The monitor's pure part (tools.monitor.state): frames in, the picture in words out."""

from __future__ import annotations

import can
import pytest

from ess.messages import Transmitter, load_codec
from ess.receive import Receiver
from supervisor.codes import EssState, InhibitReason, RestartReason, inhibit_signal
from tools.monitor.state import MonitorState
from tools.monitor.view import plain

CODEC = load_codec()


def _status(state: EssState, inhibit: InhibitReason = InhibitReason.NONE, restart: RestartReason = RestartReason.NONE, soc: float = 0.8) -> dict:
    v = {s.name: 0 for s in CODEC.by_name["SUP_ESS_STATUS"].signals if s.name not in ("Crc", "Counter")}
    v.update(EssState=int(state), RestartReason=int(restart), SocEstimate=soc, StopCount=2, EssEnabled=1)
    for b in InhibitReason:
        if b and b in inhibit:
            v[inhibit_signal(b)] = 1
    return v


def _elec(v: float = 12.6, i: float = 3.0, watchdog: int = 0) -> dict:
    return dict(SolenoidFb=0, PinionEngaged=0, WatchdogTripped=watchdog, StarterCurrent=0.0, BatteryVoltage=v, BatteryCurrent=i, StarterSpeed=0.0)


def test_state_time_in_state_inhibits_and_restart_reason_in_words() -> None:
    tx, m = Transmitter(CODEC), MonitorState(CODEC)
    m.feed(tx.frame("SUP_ESS_STATUS", _status(EssState.RUNNING, InhibitReason.SOC_LOW | InhibitReason.HYDRAULIC_DEMAND), 10.0))
    s = m.snapshot(10.5)
    assert s.ess_state == "RUNNING - running" and s.time_in_state_s == pytest.approx(0.5) and s.time_in_state_at_least
    assert s.inhibits == ["SOC_LOW: battery state of charge low", "HYDRAULIC_DEMAND: hydraulic demand present"]
    m.feed(tx.frame("SUP_ESS_STATUS", _status(EssState.STOPPED, restart=RestartReason.LOCK_LEVER_RELEASED, soc=0.655), 11.0))
    m.feed(tx.frame("SUP_ESS_STATUS", _status(EssState.STOPPED, restart=RestartReason.LOCK_LEVER_RELEASED), 11.1))
    s = m.snapshot(14.0)
    assert s.ess_state.startswith("STOPPED") and s.time_in_state_s == pytest.approx(3.0) and not s.time_in_state_at_least
    assert s.restart_reason == "LOCK_LEVER_RELEASED - lock lever released" and s.inhibits == []
    assert s.soc_estimate == pytest.approx(0.8, abs=0.005) and s.stop_count == 2
    text = plain(s, "test")
    assert "ESS state: STOPPED - stopped by the ESS  (time in state 3.0 s)" in text and "stop inhibited by: none" in text


def test_rate_age_staleness_and_battery() -> None:
    tx, m = Transmitter(CODEC), MonitorState(CODEC)
    for k in range(101):  # 1 s of PLANT_ELEC at its 10 ms period
        m.feed(tx.frame("PLANT_ELEC", _elec(12.25, -4.5), 5.0 + 0.01 * k))
    s = m.snapshot(6.0)
    row = next(r for r in s.messages if r.name == "PLANT_ELEC")
    assert row.rate_hz == pytest.approx(100.0, rel=1e-6) and row.accepted == 101 and row.age_s == pytest.approx(0.0) and not row.stale
    assert s.battery_voltage_V == pytest.approx(12.25) and s.battery_current_A == pytest.approx(-4.5)
    s = m.snapshot(6.5)  # silent for half a second: 50 periods
    row = next(r for r in s.messages if r.name == "PLANT_ELEC")
    assert row.stale and row.age_s == pytest.approx(0.5)
    rates = [next(r for r in m.snapshot(t).messages if r.name == "PLANT_ELEC").rate_hz for t in (6.5, 7.5, 8.1)]
    assert rates == [pytest.approx(100.0), pytest.approx(25.0), 0.0]  # heard 1.5 s: its rate; then the frames of (now - 2 s, now] / 2 s
    assert any(f.startswith("PLANT_ELEC stale: last accepted 0.50 s ago") for f in s.faults)
    never = next(r for r in s.messages if r.name == "SUP_ESS_STATUS")
    assert never.age_s is None and never.stale and "SUP_ESS_STATUS stale: never received" in s.faults


def test_rejections_are_counted_as_the_receive_path_counts_them() -> None:
    tx, m, rx = Transmitter(CODEC), MonitorState(CODEC), Receiver(CODEC)
    good = [tx.frame("PLANT_ELEC", _elec(), 0.01 * k) for k in range(5)]
    bad_crc = can.Message(arbitration_id=good[0].arbitration_id, is_extended_id=True, data=bytes([good[4].data[0] ^ 0xFF]) + bytes(good[4].data[1:]), timestamp=0.05)
    repeat = can.Message(arbitration_id=good[4].arbitration_id, is_extended_id=True, data=bytes(good[4].data), timestamp=0.06)
    unknown = can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=bytes(8), timestamp=0.07)
    short = can.Message(arbitration_id=good[0].arbitration_id, is_extended_id=True, data=bytes(4), timestamp=0.08)
    frames = [*good, bad_crc, repeat, unknown, short]
    for f in frames:
        m.feed(f)
        rx.receive(f)
    s = m.snapshot()
    assert s.rejected_by_reason == {k: v for k, v in rx.rejected_by_reason().items() if v}
    assert s.rejected_by_reason == {"bad_crc": 1, "counter_repeat": 1, "unknown_id": 1, "wrong_dlc": 1}
    row = next(r for r in s.messages if r.name == "PLANT_ELEC")
    assert row.accepted == 5 and row.rejected == {"wrong_dlc": 1, "bad_crc": 1, "counter_repeat": 1}
    assert next(r for r in s.messages if r.name == "0x1ABCDEF").rejected == {"unknown_id": 1}
    assert "4 frame(s) rejected by the receive path" in s.faults


def test_faults_watchdog_and_fault_state() -> None:
    tx, m = Transmitter(CODEC), MonitorState(CODEC)
    assert m.snapshot(0.0).faults == ["no frame received yet"]
    m.feed(tx.frame("PLANT_ELEC", _elec(watchdog=1), 1.0))
    m.feed(tx.frame("SUP_ESS_STATUS", _status(EssState.FAULT, InhibitReason.FAULT), 1.0))
    f = m.snapshot(1.0).faults
    assert "ESS in FAULT" in f and "ESS reports a fault (InhFault)" in f
    assert any(x.startswith("plant actuator watchdog tripped") for x in f)
