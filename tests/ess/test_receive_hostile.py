"""The receive path against hostile traffic (issue 15, ess/receive.py): own-identifier echoes and
identifier conflicts, the counter state that a rejected frame never moves (resynchronised only by
consistent frames), the counter-fault rate that makes a message untrusted until it is clean, a
node's own plausibility check, and CAN FD frames rejected with their own reason."""

from __future__ import annotations

import logging
from pathlib import Path

import can
import pytest

from dbc_strategies import CODEC
from ess.messages import Transmitter
from ess.receive import REASONS, BusConfig, Decoded, MonitorConfig, Receiver, Rejected, load_bus_config

CMD = {"SolenoidCmd": 0, "StarterMode": 1, "InjectionEnable": 1, "StarterTorqueCmd": 0.0, "FuelMassCmd": 12.0, "StepEcho": 7}
NAME = "SUP_ENGINE_CMD"
ID = CODEC.by_name[NAME].frame_id


def _copy(m: can.Message, **kw: object) -> can.Message:
    args = {"arbitration_id": m.arbitration_id, "data": bytes(m.data), "is_extended_id": True, "timestamp": m.timestamp}
    args.update(kw)
    return can.Message(**args)  # type: ignore[arg-type]


def _forged(tx_state: Transmitter, ts: float, **changes: object) -> can.Message:
    """A frame of a second transmitter: valid CRC, its own counter."""
    return tx_state.frame(NAME, {**CMD, **changes}, ts)


# --------------------------------------------------------------------------- configuration


def test_the_new_settings_come_from_config_bus_toml() -> None:
    cfg = load_bus_config()
    m = cfg.monitor
    assert (m.counter_resync_frames, m.counter_fault_limit, m.counter_fault_window_s, m.untrusted_clean_s, m.id_conflict_hold_s) == (2, 5, 1.0, 1.0, 1.0)
    rx = Receiver.from_config(CODEC, BusConfig(MonitorConfig(3, 2, 3, 4, 0.5, 0.25, 0.75)), accept=[NAME], own_sender="PLANT")
    assert (rx.max_counter_delta, rx.resync_frames, rx.fault_limit, rx.fault_window_s, rx.clean_s, rx.conflict_hold_s) == (2, 3, 4, 0.5, 0.25, 0.75)
    assert rx.accept == frozenset({NAME}) and rx.own_sender == "PLANT"
    text = Path("config/bus.toml").read_text()
    for key in ("counter_resync_frames", "counter_fault_limit", "counter_fault_window_s", "untrusted_clean_s", "id_conflict_hold_s"):
        assert key in text
    assert {"fd_frame", "untrusted", "id_conflict", "implausible_time"} <= set(REASONS)


# --------------------------------------------------------------------------- own identifiers


def test_own_echo_by_payload_and_by_flag_and_a_foreign_frame_is_a_conflict(caplog: pytest.LogCaptureFixture) -> None:
    tx = Transmitter(CODEC, "SUPERVISOR")
    rx = Receiver(CODEC, own_sender="SUPERVISOR", id_conflict_hold_s=0.5)
    own = tx.frame(NAME, CMD, 1.0)
    rx.sent([own, Transmitter(CODEC, "PLANT").frame("ET1", {"EngCoolantTemp": 80.0})])  # a non-own id is not remembered
    assert rx.receive(_copy(own)) is None and rx.own_echoes == 1  # its echo, once
    assert not rx.conflict(1.0) and rx.conflicts_total == 0
    with caplog.at_level(logging.WARNING, logger="ess.receive"):
        r = rx.receive(_copy(own), now=1.1)  # the same payload a second time: nobody sent it twice
        assert r == Rejected("id_conflict", ID, 1.0, NAME, "not sent by this node")
        r2 = rx.receive(_forged(Transmitter(CODEC), 1.2, SolenoidCmd=1), now=1.2)
        assert isinstance(r2, Rejected) and r2.reason == "id_conflict"
    assert [rec.message for rec in caplog.records].count(
        "identifier conflict: a SUP_ENGINE_CMD frame (0x8FF2027) that this node (SUPERVISOR) did not send - another sender on the bus uses its identifier"
    ) == 1  # logged once per episode
    assert rx.conflicts == {NAME: 2} and rx.rejected[(NAME, "id_conflict")] == 2 and rx.last_conflict_t == 1.2
    assert rx.conflict(1.2) and rx.conflict(1.7) and rx.conflict(1.7)
    with caplog.at_level(logging.WARNING, logger="ess.receive"):
        assert not rx.conflict(1.71)
        assert not rx.conflict(2.0)
    assert sum("identifier conflict over" in rec.message for rec in caplog.records) == 1
    # the interface's own-message flag: an echo even if the payload was never recorded
    flagged = _copy(_forged(Transmitter(CODEC), 3.0), is_rx=False)
    assert rx.echo(flagged) and rx.receive(flagged) is None and rx.own_echoes == 3
    # flagged and recorded: the record is used up
    again = tx.frame(NAME, CMD, 4.0)
    rx.sent([again])
    assert rx.receive(_copy(again, is_rx=False)) is None
    assert isinstance(rx.receive(_copy(again), now=4.0), Rejected)


def test_echo_ignores_other_identifiers_and_11_bit_frames_and_a_receiver_without_own_sender() -> None:
    tx = Transmitter(CODEC, "SUPERVISOR")
    rx = Receiver(CODEC, own_sender="SUPERVISOR")
    own = tx.frame(NAME, CMD, 0.0)
    rx.sent([own])
    assert not rx.echo(_copy(own, is_extended_id=False))
    assert not rx.echo(Transmitter(CODEC, "PLANT").frame("ET1", {"EngCoolantTemp": 80.0}))
    plain = Receiver(CODEC)
    plain.sent([own])
    assert not plain.echo(_copy(own)) and isinstance(plain.receive(_copy(own)), Decoded)
    # an own identifier is handled before the accept list
    rx2 = Receiver(CODEC, accept=["PLANT_CRANK"], own_sender="SUPERVISOR")
    assert isinstance(rx2.receive(_copy(own), now=0.0), Rejected) and rx2.ignored == 0


def test_echo_memory_is_bounded() -> None:
    from ess.receive import ECHO_MEMORY

    tx = Transmitter(CODEC, "SUPERVISOR")
    rx = Receiver(CODEC, own_sender="SUPERVISOR")
    frames = [tx.frame(NAME, {**CMD, "StepEcho": k}, 0.0) for k in range(ECHO_MEMORY + 4)]
    rx.sent(frames)
    assert rx.receive(_copy(frames[0]), now=0.0) is not None  # forgotten: taken as foreign
    assert all(rx.receive(_copy(f)) is None for f in frames[4:])


# --------------------------------------------------------------------------- counter state


def test_a_rejected_frame_never_moves_the_counter_state() -> None:
    """The issue's case: one foreign frame with a valid CRC and a counter jump costs no genuine frame."""
    tx, foreign = Transmitter(CODEC), Transmitter(CODEC)
    rx = Receiver(CODEC)
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.0)), Decoded)
    for _ in range(7):
        foreign.frame(NAME, CMD)
    f = foreign.frame(NAME, CMD, 0.001)  # counter 7 after the genuine 0: a jump
    assert isinstance(rx.receive(f), Rejected)
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.002)), Decoded)  # the next genuine one
    # a repeat neither
    g = tx.frame(NAME, CMD, 0.004)
    assert isinstance(rx.receive(g), Decoded)
    assert rx.receive(_copy(g)).reason == "counter_repeat"  # type: ignore[union-attr]
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.006)), Decoded)
    # an implausible frame with a good counter does not move it either
    raw = bytearray(tx.frame(NAME, CMD).data)
    raw[4] |= 0xFF
    raw[5] |= 0x0F
    from ess.e2e import e2e_crc

    raw[0] = e2e_crc(ID, raw)
    assert rx.receive(can.Message(arbitration_id=ID, data=bytes(raw), is_extended_id=True)).reason == "implausible"  # type: ignore[union-attr]
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.01)), Decoded)  # delta 2 from the last accepted


@pytest.mark.parametrize("resync", [2, 3])
def test_resync_after_n_consecutive_consistent_frames(resync: int) -> None:
    """A sender that restarted (or a loss burst longer than the delta): its frames are rejected
    until ``resync`` in a row agree with each other; the last of them is accepted."""
    old, new = Transmitter(CODEC), Transmitter(CODEC)
    rx = Receiver(CODEC, counter_resync_frames=resync, counter_fault_limit=100)
    for _ in range(3):
        assert isinstance(rx.receive(old.frame(NAME, CMD, 0.0)), Decoded)  # counters 0, 1, 2
    for _ in range(9):
        new.frame(NAME, CMD)  # the new sender's next counter is 9: a jump from 2
    got = [rx.receive(new.frame(NAME, CMD, 0.1)) for _ in range(resync + 1)]
    assert all(isinstance(r, Rejected) and r.reason == "counter_jump" for r in got[: resync - 1])
    assert isinstance(got[resync - 1], Decoded) and isinstance(got[resync], Decoded)
    assert rx.resyncs[NAME] == 1


def test_inconsistent_rejected_frames_never_resync() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=100)
    first = tx.frame(NAME, CMD, 0.0)  # counter 0
    assert isinstance(rx.receive(first), Decoded)
    data = {k: Transmitter(CODEC) for k in range(3)}
    for k, t in data.items():
        for _ in range(5 + 5 * k):  # counters 5, 10, 15: each a jump from 0 and from the one before
            t.frame(NAME, CMD)
    for t in data.values():
        assert rx.receive(t.frame(NAME, CMD, 0.1)).reason == "counter_jump"  # type: ignore[union-attr]
    assert rx.resyncs[NAME] == 0
    rx.forget_counters()
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.2)), Decoded)


# --------------------------------------------------------------------------- counter-fault rate


def test_the_forged_answer_attack_makes_the_stream_untrusted_within_5_frames(caplog: pytest.LogCaptureFixture) -> None:
    """A second sender answers each genuine frame with its own (counter + 1, valid CRC): the
    genuine ones become repeats; the 5th counter fault within 1 s makes the message untrusted."""
    genuine = Transmitter(CODEC)
    rx = Receiver(CODEC)
    period = 0.002
    verdicts: list[str] = []
    with caplog.at_level(logging.WARNING, logger="ess.receive"):
        for k in range(12):
            t = k * period
            g = genuine.frame(NAME, CMD, t)
            r = rx.receive(g, now=t)
            verdicts.append("ok" if isinstance(r, Decoded) else r.reason)  # type: ignore[union-attr]
            ctr = (g.data[1] & 0xF) + 1
            forged = can.Message(arbitration_id=ID, is_extended_id=True, data=CODEC.encode(NAME, {**CMD, "SolenoidCmd": 1}, ctr & 0xF), timestamp=t)
            r = rx.receive(forged, now=t)
            verdicts.append("ok" if isinstance(r, Decoded) else r.reason)  # type: ignore[union-attr]
    # g0 ok, f1 ok, then each genuine a repeat and each forged accepted, until the 5th fault
    assert verdicts[:2] == ["ok", "ok"]
    assert verdicts[2:10] == ["counter_repeat", "ok"] * 4
    assert verdicts[10] == "counter_repeat"  # 5th fault: untrusted from here
    assert verdicts[11] == "untrusted" and set(verdicts[12:]) <= {"counter_repeat", "untrusted"}
    assert rx.untrusted(0.011) == frozenset({NAME}) and rx.is_untrusted(NAME, 0.011)
    assert rx.untrusted_events[NAME] == 1
    assert any("SUP_ENGINE_CMD untrusted: 5 counter faults within 1.000 s" in rec.message for rec in caplog.records)


def test_untrusted_until_clean_for_the_configured_time_and_faults_extend_it() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=3, counter_fault_window_s=0.5, untrusted_clean_s=1.0)
    assert rx.untrusted(0.0) == frozenset()
    g = tx.frame(NAME, CMD, 0.0)
    assert isinstance(rx.receive(g, now=0.0), Decoded)
    # three repeats: 0.0, 0.1 (window 0.5: two), then 0.7 drops both older ones
    assert rx.receive(_copy(g), now=0.0).reason == "counter_repeat"  # type: ignore[union-attr]
    assert rx.receive(_copy(g), now=0.1).reason == "counter_repeat"  # type: ignore[union-attr]
    assert rx.receive(_copy(g), now=0.7).reason == "counter_repeat"  # type: ignore[union-attr]
    assert rx.untrusted(0.7) == frozenset()  # only one fault in the window
    assert rx.receive(_copy(g), now=0.8).reason == "counter_repeat"  # type: ignore[union-attr]
    assert rx.receive(_copy(g), now=0.9).reason == "counter_repeat"  # type: ignore[union-attr]
    assert rx.is_untrusted(NAME, 0.9) and rx.untrusted(1.89) == frozenset({NAME})
    # a consistent frame while untrusted: checked, moves the counter, rejected as untrusted
    r = rx.receive(tx.frame(NAME, CMD, 1.0), now=1.0)
    assert isinstance(r, Rejected) and r.reason == "untrusted"
    assert rx.receive(_copy(g), now=1.5).reason == "counter_jump"  # type: ignore[union-attr]  # (0 after 1) a fault: clean time again
    assert rx.is_untrusted(NAME, 2.4) and not rx.is_untrusted(NAME, 2.5)
    assert rx.untrusted(2.5) == frozenset()
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 2.6), now=2.6), Decoded)  # trusted again
    assert rx.untrusted_events[NAME] == 1


def test_the_window_runs_on_the_frame_timestamps_without_now() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=2, counter_fault_window_s=1.0)
    g = tx.frame(NAME, CMD, 0.0)
    rx.receive(g)
    rx.receive(_copy(g, timestamp=0.1))
    rx.receive(_copy(g, timestamp=5.0))
    assert rx.untrusted(5.0) == frozenset()
    rx.receive(_copy(g, timestamp=5.5))
    assert rx.untrusted(5.5) == frozenset({NAME})


# --------------------------------------------------------------------------- node checks, FD


def test_a_nodes_check_rejects_before_the_counter_without_a_fault() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=1)
    seen: list[int] = []

    def check(values: dict[str, float | int]) -> str | None:
        seen.append(int(values["StepEcho"]))
        return "implausible_time" if values["StepEcho"] == 999 else None

    rx.set_check(NAME, check)
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.0), now=0.0), Decoded)
    bad = tx.frame(NAME, {**CMD, "StepEcho": 999}, 0.1)
    r = rx.receive(bad, now=0.1)
    assert r == Rejected("implausible_time", ID, 0.1, NAME, "rejected by the node's plausibility check")
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.2), now=0.2), Decoded)  # delta 2: state unmoved, no fault
    assert rx.untrusted(0.2) == frozenset() and seen == [7, 999, 7]
    # other messages are not checked
    crank = Transmitter(CODEC).frame("PLANT_CRANK", {"CrankSync": 0, "CrankAngle": 0.0, "EngineSpeedHr": 0.0, "PlantStep": 1}, 0.3)
    assert isinstance(rx.receive(crank), Decoded) and len(seen) == 3


def test_can_fd_frames_are_rejected_with_their_own_reason() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC)
    f = tx.frame(NAME, CMD, 1.0)
    r = rx.receive(_copy(f, is_fd=True))
    assert r == Rejected("fd_frame", ID, 1.0, NAME, "CAN FD frame; the DBC is classical CAN")
    assert isinstance(rx.receive(f), Decoded)  # the FD copy moved nothing
    et1 = Transmitter(CODEC).frame("ET1", {"EngCoolantTemp": 80.0}, 2.0)
    assert rx.receive(_copy(et1, is_fd=True)).reason == "fd_frame"  # type: ignore[union-attr]
    assert rx.rejected_by_reason() == {"fd_frame": 2}


def test_unprotected_messages_still_get_the_range_check() -> None:
    rx = Receiver(CODEC)
    et1 = CODEC.by_name["ET1"]
    r = rx.receive(can.Message(arbitration_id=et1.frame_id, data=b"\xfe" + b"\xff" * 7, is_extended_id=True))
    assert isinstance(r, Rejected) and r.reason == "implausible"


def test_the_same_payload_sent_twice_echoes_twice() -> None:
    tx = Transmitter(CODEC, "SUPERVISOR")
    rx = Receiver(CODEC, own_sender="SUPERVISOR")
    own = tx.frame(NAME, CMD, 0.0)
    rx.sent([own, own])
    assert rx.receive(_copy(own)) is None and rx.receive(_copy(own)) is None
    assert isinstance(rx.receive(_copy(own), now=0.0), Rejected) and rx.own_echoes == 2


def test_a_nodes_check_on_an_unprotected_message() -> None:
    rx = Receiver(CODEC)
    rx.set_check("ET1", lambda v: "implausible_time" if v["EngCoolantTemp"] > 100 else None)
    tx = Transmitter(CODEC)
    assert rx.receive(tx.frame("ET1", {"EngCoolantTemp": 120.0}, 0.0)).reason == "implausible_time"  # type: ignore[union-attr]
    assert isinstance(rx.receive(tx.frame("ET1", {"EngCoolantTemp": 80.0}, 0.0)), Decoded)


def test_a_resync_never_accepts_a_repeat_of_the_accepted_counter() -> None:
    """Replays of the last two genuine frames (counters c-1, c) form a consistent chain; the second
    is a repeat of the accepted counter and stays rejected."""
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=100)
    a = tx.frame(NAME, CMD, 0.0)
    b = tx.frame(NAME, CMD, 0.002)
    assert isinstance(rx.receive(a), Decoded) and isinstance(rx.receive(b), Decoded)
    assert rx.receive(_copy(a)).reason == "counter_jump"  # type: ignore[union-attr]  # c-1 after c: 15 ahead
    assert rx.receive(_copy(b)).reason == "counter_repeat"  # type: ignore[union-attr]  # consistent with it, but a repeat
    assert rx.resyncs[NAME] == 0 and isinstance(rx.receive(tx.frame(NAME, CMD, 0.004)), Decoded)


def test_a_conflict_on_a_standard_pgn_is_counted_but_holds_no_safe_side() -> None:
    """A foreign ET1 with the plant's identifier (e.g. one 7-byte ET1 during a crank) is a counted,
    rejected conflict, but no starter or fuel decision rests on ET1, so conflict() stays false; a
    foreign PLANT_OPERATOR (protected) holds it."""
    rx = Receiver(CODEC, own_sender="PLANT", id_conflict_hold_s=0.5)
    et1 = can.Message(arbitration_id=CODEC.by_name["ET1"].frame_id, is_extended_id=True, data=bytes(7), timestamp=1.0)
    r = rx.receive(et1, now=1.0)
    assert isinstance(r, Rejected) and r.reason == "id_conflict" and r.name == "ET1"
    assert rx.conflicts == {"ET1": 1} and rx.conflicts_total == 1
    assert not rx.conflict(1.0) and rx.last_conflict_t is None
    md = CODEC.by_name["PLANT_OPERATOR"]
    values = {n: 0 for n in md.signal_names if n not in ("Crc", "Counter")}  # the transmitter fills CRC and counter
    op = Transmitter(CODEC, "PLANT").frame("PLANT_OPERATOR", values, 1.1)
    r2 = rx.receive(op, now=1.1)
    assert isinstance(r2, Rejected) and r2.reason == "id_conflict"
    assert rx.conflict(1.1) and rx.conflict(1.6) and not rx.conflict(1.61)
    assert rx.conflicts == {"ET1": 1, "PLANT_OPERATOR": 1}
