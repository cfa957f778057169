"""Requests (PGN 59904) answered within J1939-21's 200 ms, NACK for what is not supported, and the
DM1/DM2/DM11 content and timing of the supervisor's and the engine's stacks (simulated time)."""

from __future__ import annotations

import pytest

from ess.j1939 import GLOBAL, TpMessage, TpReceiver, decode_dm, parse_id, request_frame
from ess.j1939.dtc import Dtc
from ess.j1939.ids import PGN_ACK, PGN_CI, PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, PGN_SOFT, PGN_TP_CM, PGN_TP_DT
from ess.j1939.lockstep import Bus, params, stack

P = params()
TOOL = 0xF9  # J1939: 249 = off-board diagnostic-service tool #1
LIMIT_S = P.timing.request_response_max_ms / 1e3
LOCKOUT = Dtc(P.supervisor_dtc.starter_lockout.spn, P.supervisor_dtc.starter_lockout.fmi)
VOLTS = Dtc(P.supervisor_dtc.battery_low_at_crank.spn, P.supervisor_dtc.battery_low_at_crank.fmi)


def claimed(which: str = "supervisor", providers=None):
    s = stack(P, which, providers=providers)
    bus = Bus(s)
    bus.start()
    bus.run(0.3)
    assert s.can_send
    return s, bus


def payloads(bus: Bus, pgn: int, since: float) -> list[tuple[float, bytes]]:
    """Every ``pgn`` message on the bus since ``since``, single frames and BAM reassembled: (time of first frame, data)."""
    rx = TpReceiver(None)
    out = []
    first: dict[int, float] = {}
    for t, _who, f in bus.log:
        if t < since:
            continue
        jid = parse_id(f.can_id)
        if jid.pgn == pgn:
            out.append((t, f.data))
        elif jid.pgn in (PGN_TP_CM, PGN_TP_DT):
            if jid.pgn == PGN_TP_CM and int.from_bytes(f.data[5:8], "little") == pgn:
                first[jid.sa] = t
            _frames, events = rx.feed(f.can_id, f.data, t)
            out += [(first[e.sa], e.data) for e in events if isinstance(e, TpMessage) and e.pgn == pgn]
    return out


@pytest.mark.parametrize("da", [GLOBAL, 39])
@pytest.mark.parametrize(
    "pgn, expected",
    [
        (PGN_SOFT, b"\x01ess-supervisor 0.1.0*"),
        (PGN_CI, b"ESSPR*ess supervisor*SUP-0001*1*"),
        (PGN_DM1, bytes.fromhex("00ff00000000ffff")),
        (PGN_DM2, bytes.fromhex("00ff00000000ffff")),
    ],
)
def test_request_is_answered_within_200_ms(pgn: int, expected: bytes, da: int) -> None:
    s, bus = claimed()
    t = bus.t
    bus.put([request_frame(pgn, TOOL, da)], "tool", t)
    bus.run(1.5)
    got = payloads(bus, pgn, t)
    assert got and got[0][1] == expected
    assert got[0][0] - t <= LIMIT_S
    ev, _ = s.drain()
    assert any(e.what == "answered" and e.pgn == pgn for e in ev if hasattr(e, "pgn"))


def test_unsupported_pgn_to_us_is_nacked_and_a_global_request_for_it_is_not() -> None:
    s, bus = claimed()
    t = bus.t
    bus.put([request_frame(0xFEE5, TOOL, 39)], "tool", t)  # engine hours: not ours
    acks = bus.frames(PGN_ACK, t)
    assert len(acks) == 1
    t_ack, _w, f = acks[0]
    assert t_ack - t <= LIMIT_S
    assert parse_id(f.can_id) == (6, PGN_ACK, GLOBAL, 39)
    assert f.data == bytes((1, 0xFF, 0xFF, 0xFF, TOOL)) + (0xFEE5).to_bytes(3, "little")  # NACK, requester, PGN
    bus.put([request_frame(0xFEE5, TOOL, GLOBAL)], "tool", bus.t)
    assert len(bus.frames(PGN_ACK, t)) == 1
    ev, _ = s.drain()
    assert [e.what for e in ev if getattr(e, "pgn", None) == 0xFEE5] == ["nacked", "ignored"]


def test_a_registered_provider_pgn_is_answered_and_requests_for_other_nodes_are_left_alone() -> None:
    s, bus = claimed(providers={0xFF21: lambda: b"\x01\x02\x03\x04\x05\x06\x07\x08"})
    t = bus.t
    bus.put([request_frame(0xFF21, TOOL, 39), request_frame(PGN_SOFT, TOOL, 0x50)], "tool", t)
    assert [f.data for _t, _w, f in bus.log if parse_id(f.can_id).sa == 39 and _t >= t] == [b"\x01\x02\x03\x04\x05\x06\x07\x08"]


def test_requests_before_the_claim_stands_and_malformed_requests_are_counted_not_answered() -> None:
    s = stack(P, "supervisor")
    bus = Bus(s)
    bus.start()
    bus.put([request_frame(PGN_SOFT, TOOL, GLOBAL)], "tool", 0.01)
    bad = request_frame(PGN_SOFT, TOOL, GLOBAL)
    bus.put([bad._replace(data=bad.data + b"\x00")], "tool", 0.02)
    assert [parse_id(f.can_id).pgn for _t, _w, f in bus.log if parse_id(f.can_id).sa == 39] == [0xEE00]
    assert s.rejected == {"request_before_claim": 1, "request_length": 1}


def test_dm1_once_a_second_without_faults_and_at_once_on_a_change() -> None:
    s, bus = claimed()
    bus.run(3.0)
    dm1 = [(t, d) for t, d in payloads(bus, PGN_DM1, 0.0)]
    gaps = [round(b[0] - a[0], 6) for a, b in zip(dm1, dm1[1:])]
    assert len(dm1) >= 3 and all(g == pytest.approx(1.0, abs=0.0021) for g in gaps)
    assert all(d == bytes.fromhex("00ff00000000ffff") for _t, d in dm1)
    t = bus.t
    s.set_faults({"starter_lockout"}, t)
    bus.run(0.002)
    (t1, d1), = payloads(bus, PGN_DM1, t)
    assert t1 - t <= 0.002 + 1e-9  # the next control step
    content = decode_dm(d1)
    assert content.lamps == {"amber_warning"} and content.dtcs == (LOCKOUT,)
    assert d1 == bytes((0b0000_0100, 0xFF)) + bytes((520192 & 0xFF, (520192 >> 8) & 0xFF, (520192 >> 16) << 5 | 31, 1)) + b"\xff\xff"


def test_dm1_with_two_dtcs_goes_by_bam_and_dm2_keeps_the_cleared_one_with_its_count() -> None:
    s, bus = claimed()
    t = bus.t
    s.set_faults({"starter_lockout", "battery_low_at_crank"}, t)
    bus.run(0.5)
    (t1, d1), = payloads(bus, PGN_DM1, t)
    assert decode_dm(d1).dtcs == (VOLTS, LOCKOUT)  # oldest first, then by name
    bams = [f for _t, _w, f in bus.frames(PGN_TP_CM, t)]
    assert bams[0].data[0] == 32 and bams[0].data[1] == 10 and bams[0].data[3] == 2  # BAM, 10 bytes, 2 packets
    # battery recovers: DM1 drops it, DM2 lists it with occurrence count 1; it comes back: count 2
    s.set_faults({"starter_lockout"}, bus.t)
    bus.run(0.01)
    t2 = bus.t
    bus.put([request_frame(PGN_DM2, TOOL, 39)], "tool", t2)
    (_, d2), = payloads(bus, PGN_DM2, t2)
    assert decode_dm(d2).dtcs == (VOLTS,) and decode_dm(d2).lamps == frozenset()
    s.set_faults({"starter_lockout", "battery_low_at_crank"}, bus.t)
    bus.run(0.5)
    latest = payloads(bus, PGN_DM1, t2)[-1][1]
    assert {d.key: d.oc for d in decode_dm(latest).dtcs} == {VOLTS.key: 2, LOCKOUT.key: 1}


def test_dm11_clears_the_active_dtcs_acknowledged_and_a_fault_still_present_stays_cleared_until_it_returns() -> None:
    s, bus = claimed()
    s.set_faults({"starter_lockout"}, bus.t)
    bus.run(0.1)
    t = bus.t
    bus.put([request_frame(PGN_DM11, TOOL, 39)], "tool", t)
    (_, _, ack), = bus.frames(PGN_ACK, t)
    assert ack.data == bytes((0, 0xFF, 0xFF, 0xFF, TOOL)) + PGN_DM11.to_bytes(3, "little")  # positive acknowledgement
    s.set_faults({"starter_lockout"}, bus.t)  # still present
    bus.run(1.2)
    assert all(decode_dm(d).dtcs == () for _t, d in payloads(bus, PGN_DM1, t))
    s.set_faults(set(), bus.t)
    s.set_faults({"starter_lockout"}, bus.t)  # gone and back: a new occurrence
    bus.run(0.01)
    assert decode_dm(payloads(bus, PGN_DM1, t)[-1][1]).dtcs == (LOCKOUT,)
    # DM3 clears the previously active list; a global DM11 gets no acknowledgement
    bus.put([request_frame(PGN_DM3, TOOL, GLOBAL), request_frame(PGN_DM11, TOOL, GLOBAL)], "tool", bus.t)
    assert len(bus.frames(PGN_ACK, t)) == 1 and s.store.previous == {} and s.store.active == {}


def test_engine_dm1_carries_the_actuator_watchdog_trip_with_the_red_stop_lamp() -> None:
    s, bus = claimed("plant")
    t = bus.t
    s.set_faults({"actuator_watchdog_trip"}, t)
    bus.run(0.01)
    (_, d), = payloads(bus, PGN_DM1, t)
    assert parse_id(bus.frames(PGN_DM1, t)[0][2].can_id).sa == 0
    c = decode_dm(d)
    assert c.lamps == {"red_stop"} and c.dtcs == (Dtc(520224, 9, 1),)


def test_dtcs_survive_a_restart_through_the_stores_plain_form() -> None:
    s, bus = claimed()
    s.set_faults({"starter_lockout", "et1_stale"}, bus.t)
    s.set_faults({"starter_lockout"}, bus.t + 0.1)
    saved = s.store.to_dict()
    after = stack(P, "supervisor")
    after.store.restore(saved)
    assert after.store.dm1() == s.store.dm1() and after.store.dm2() == s.store.dm2()
    with pytest.raises(ValueError, match="not in the DTC table: bogus"):
        after.store.restore({"active": {"bogus": [1, 0.0]}, "previous": {}})
    with pytest.raises(ValueError, match="unreadable"):
        after.store.restore({"active": []})
    with pytest.raises(KeyError, match="bogus"):
        after.set_faults({"bogus"}, 0.0)


def test_a_request_arriving_while_a_dm1_bam_is_under_way_is_still_answered_within_200_ms() -> None:
    """One BAM per sender at a time (J1939-21): the answer waits for the DM1's packets, 50 ms apart."""
    s, bus = claimed()
    s.set_faults({"starter_lockout", "battery_low_at_crank", "et1_stale", "eec1_stale"}, bus.t)  # 18 bytes: 3 packets
    bus.run(0.002)
    t = bus.t
    bus.put([request_frame(PGN_SOFT, TOOL, 39)], "tool", t)
    bus.run(0.5)
    (t_soft, d), = payloads(bus, PGN_SOFT, t)
    assert d == P.supervisor.soft_payload()
    assert 0.1 < t_soft - t <= LIMIT_S  # after the DM1's three packets, inside 200 ms
