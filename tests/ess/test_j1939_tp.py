"""J1939-21 transport: BAM segmentation and spacing, and a reassembly that drops (never stitches) a
session with a lost, repeated or out-of-order packet, times out per T1/T2/T3, and takes part in
RTS/CTS (CMDT) sessions addressed to it."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ess.j1939 import BamSender, Frame, TpDrop, TpMessage, TpReceiver, parse_id
from ess.j1939.ids import GLOBAL, PGN_DM1, PGN_TP_CM, PGN_TP_DT, make_id
from ess.j1939.tp import CM_ABORT, CM_CTS, CM_EOMA, bam_frames, packets_for

SA = 0x27


def feed_all(rx: TpReceiver, frames: list[Frame], t0: float = 0.0, dt: float = 0.05):
    out_frames, events = [], []
    for i, f in enumerate(frames):
        fr, ev = rx.feed(f.can_id, f.data, t0 + i * dt)
        out_frames += fr
        events += ev
    return out_frames, events


@pytest.mark.parametrize("size", [9, 14, 15, 100, 1785])
def test_bam_segmentation(size: int) -> None:
    data = bytes(i % 251 for i in range(size))
    frames = bam_frames(PGN_DM1, data, SA)
    n = packets_for(size)
    assert len(frames) == 1 + n
    cm = frames[0]
    assert cm.can_id == make_id(7, PGN_TP_CM, SA, GLOBAL) == 0x1CECFF27
    assert cm.data == bytes((32, size & 0xFF, size >> 8, n, 0xFF)) + PGN_DM1.to_bytes(3, "little")
    assert all(f.can_id == 0x1CEBFF27 and len(f.data) == 8 for f in frames[1:])
    assert [f.data[0] for f in frames[1:]] == list(range(1, n + 1))
    assert b"".join(f.data[1:] for f in frames[1:]) == data + b"\xff" * (7 * n - size)  # padded with 0xFF


def test_bam_refuses_what_tp_cannot_carry() -> None:
    for size in (8, 1786):
        with pytest.raises(ValueError, match="9..1785"):
            bam_frames(PGN_DM1, bytes(size), SA)
    for spacing in (0.049, 0.201):
        with pytest.raises(ValueError, match="0.05..0.2"):
            BamSender(spacing)


def test_bam_sender_spaces_packets_50_ms_apart_when_polled_every_2_ms_and_queues_the_next() -> None:
    tx = BamSender(0.05)
    tx.send(PGN_DM1, bytes(range(20)), SA)
    tx.send(0xFEDA, bytes(range(30)), SA)
    tx.send(PGN_DM1, bytes(range(21)), SA, replace=True)  # a newer DM1 replaces the queued, not yet started one
    sent: list[tuple[float, Frame]] = []
    t = 0.0
    while tx.busy and t < 5:
        sent += [(t, f) for f in tx.poll(t)]
        t = round(t + 0.002, 9)
    times = [ts for ts, _f in sent]
    gaps = [round(b - a, 6) for a, b in zip(times, times[1:])]
    assert len(sent) == (1 + 5) + (1 + 3) and all(0.05 <= g <= 0.052 for g in gaps)  # never closer than 50 ms, never much later
    rx = TpReceiver(None)
    got = []
    for ts, f in sent:
        got += [e for e in rx.feed(f.can_id, f.data, ts)[1] if isinstance(e, TpMessage)]
    assert [(m.pgn, m.data) for m in got] == [(0xFEDA, bytes(range(30))), (PGN_DM1, bytes(range(21)))]


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=9, max_size=1785), st.integers(0, 253))
def test_bam_reassembly_round_trip(data: bytes, sa: int) -> None:
    rx = TpReceiver(None)
    _f, ev = feed_all(rx, bam_frames(0xFEDA, data, sa))
    assert ev == [TpMessage(0xFEDA, sa, GLOBAL, data, "bam", 0.0, 0.05 * packets_for(len(data)))]
    assert rx.sessions == {}


DATA = bytes(range(40))  # 6 packets


def test_a_lost_packet_drops_the_session_and_nothing_of_it_is_delivered() -> None:
    frames = bam_frames(PGN_DM1, DATA, SA)
    rx = TpReceiver(None)
    _f, ev = feed_all(rx, frames[:3] + frames[4:])  # packet 3 lost
    assert not any(isinstance(e, TpMessage) for e in ev)
    assert ev[0].reason == "missing_packet" and "packet 4 where 3 was due" in ev[0].detail
    assert {e.reason for e in ev[1:]} == {"unexpected_packet"}  # the rest of the session is refused too
    assert rx.drops["missing_packet"] == 1


@pytest.mark.parametrize("order, reason", [([1, 2, 2, 3, 4, 5, 6], "out_of_sequence"), ([1, 3, 2, 4, 5, 6], "missing_packet"), ([2, 1, 3, 4, 5, 6], "missing_packet")])
def test_a_repeated_or_reordered_packet_drops_the_session(order: list[int], reason: str) -> None:
    frames = bam_frames(PGN_DM1, DATA, SA)
    rx = TpReceiver(None)
    _f, ev = feed_all(rx, [frames[0]] + [frames[i] for i in order])
    assert not any(isinstance(e, TpMessage) for e in ev)
    assert ev[0].reason == reason


def test_two_sessions_losing_their_ends_and_starts_are_never_stitched_together() -> None:
    """python-can-j1939 issue 72: A's packets 1-2 arrive, A's 3-6 and B's announcement and packet 1
    are lost, B's packets 2-6 arrive - a reassembler counting packets makes a corrupt message of them."""
    a = bam_frames(PGN_DM1, bytes([0xAA]) * 40, SA)
    b = bam_frames(PGN_DM1, bytes([0xBB]) * 40, SA)
    rx = TpReceiver(None)
    _f, ev = feed_all(rx, a[:3] + b[2:])
    assert not any(isinstance(e, TpMessage) for e in ev)
    assert ev[0].reason == "out_of_sequence"


def test_t1_times_out_a_bam_after_750_ms_without_a_packet_and_not_before() -> None:
    frames = bam_frames(PGN_DM1, DATA, SA)
    rx = TpReceiver(None)
    feed_all(rx, frames[:3], 0.0, 0.05)  # last packet at 0.10
    assert rx.poll(0.10 + 0.75) == ([], [])
    _f, ev = rx.poll(0.10 + 0.751)
    assert [e.reason for e in ev] == ["timeout"] and "T1 (750 ms)" in ev[0].detail
    assert rx.sessions == {}


def test_a_new_announcement_supersedes_an_open_session() -> None:
    rx = TpReceiver(None)
    a = bam_frames(PGN_DM1, bytes([0xAA]) * 40, SA)
    b = bam_frames(PGN_DM1, bytes([0xBB]) * 20, SA)
    _f, ev = feed_all(rx, a[:3] + b)
    assert ev[0].reason == "superseded"
    assert [e.data for e in ev if isinstance(e, TpMessage)] == [bytes([0xBB]) * 20]


@pytest.mark.parametrize("size, packets", [(8, 2), (20, 2), (20, 4), (1786, 255)])
def test_a_bad_announcement_is_refused(size: int, packets: int) -> None:
    rx = TpReceiver(None)
    cm = Frame(make_id(7, PGN_TP_CM, SA), bytes((32, size & 0xFF, size >> 8, packets, 0xFF)) + PGN_DM1.to_bytes(3, "little"))
    _f, ev = rx.feed(cm.can_id, cm.data, 0.0)
    assert [e.reason for e in ev] == ["bad_announcement"] and rx.sessions == {}
    _f, ev = rx.feed(cm.can_id, cm.data[:5], 0.0)
    assert ev[0].reason == "bad_announcement"


def rts(src: int, dst: int, size: int, max_per_cts: int = 255, pgn: int = 0xFEDA) -> Frame:
    return Frame(make_id(7, PGN_TP_CM, src, dst), bytes((16, size & 0xFF, size >> 8, packets_for(size), max_per_cts)) + pgn.to_bytes(3, "little"))


def dts(src: int, dst: int, data: bytes) -> list[Frame]:
    return [Frame(make_id(7, PGN_TP_DT, src, dst), bytes((i + 1,)) + data[7 * i : 7 * i + 7].ljust(7, b"\xff")) for i in range(packets_for(len(data)))]


def test_cmdt_to_us_is_answered_with_cts_windows_and_end_of_message_ack() -> None:
    rx = TpReceiver(0x27, max_cts_packets=2)
    data = bytes(range(30))  # 5 packets
    out, ev = rx.feed(*rts(0x00, 0x27, 30), 0.0)
    assert out == [Frame(make_id(7, PGN_TP_CM, 0x27, 0x00), bytes((CM_CTS, 2, 1, 0xFF, 0xFF)) + (0xFEDA).to_bytes(3, "little"))]
    sent = []
    for i, f in enumerate(dts(0x00, 0x27, data)):
        o, e = rx.feed(f.can_id, f.data, 0.01 * (i + 1))
        sent += o
        ev += e
    assert [(f.data[0], f.data[1], f.data[2]) for f in sent] == [(CM_CTS, 2, 3), (CM_CTS, 1, 5), (CM_EOMA, 30, 0)]
    assert ev == [TpMessage(0xFEDA, 0x00, 0x27, data, "cmdt", 0.0, 0.05)]


def test_cmdt_bad_sequence_is_aborted_with_reason_7_and_t2_with_reason_3() -> None:
    rx = TpReceiver(0x27)
    rx.feed(*rts(0x00, 0x27, 30), 0.0)
    d = dts(0x00, 0x27, bytes(30))
    rx.feed(*d[0], 0.01)
    out, ev = rx.feed(*d[2], 0.02)
    assert out[0].data[:2] == bytes((CM_ABORT, 7)) and parse_id(out[0].can_id).da == 0x00
    assert ev[0].reason == "missing_packet"
    rx.feed(*rts(0x00, 0x27, 30), 1.0)  # CTS sent at 1.0, no data follows
    assert rx.poll(2.25) == ([], [])
    out, ev = rx.poll(2.251)
    assert out[0].data[:2] == bytes((CM_ABORT, 3)) and ev[0].reason == "timeout" and "T2" in ev[0].detail


def test_a_watcher_follows_cmdt_between_two_other_nodes_and_an_abort_ends_it() -> None:
    rx = TpReceiver(None)
    data = bytes(range(20))
    cts = Frame(make_id(7, PGN_TP_CM, 0x30, 0x31), bytes((CM_CTS, 3, 1, 0xFF, 0xFF)) + (0xFEDA).to_bytes(3, "little"))
    out, ev = feed_all(rx, [rts(0x31, 0x30, 20), cts, *dts(0x31, 0x30, data)])
    assert out == [] and ev == [TpMessage(0xFEDA, 0x31, 0x30, data, "cmdt", 0.0, 0.2)]
    abort = Frame(make_id(7, PGN_TP_CM, 0x30, 0x31), bytes((CM_ABORT, 2, 0xFF, 0xFF, 0xFF)) + (0xFEDA).to_bytes(3, "little"))
    out, ev = feed_all(rx, [rts(0x31, 0x30, 20), abort])
    assert [e.reason for e in ev] == ["aborted"] and "reason 2" in ev[0].detail


def test_the_stack_reassembles_a_peers_bam_dm1_and_reports_a_dropped_one() -> None:
    from ess.j1939 import encode_dm
    from ess.j1939.dtc import Dtc
    from ess.j1939.lockstep import params, stack

    p = params()
    s = stack(p, "supervisor")
    s.start(0.0)
    s.poll(0.3)
    dm1 = encode_dm({"red_stop"}, [Dtc(520224, 9, 1), Dtc(190, 9, 3), Dtc(110, 19, 2), Dtc(168, 1, 1)])  # 18 bytes, 3 packets
    frames = bam_frames(PGN_DM1, dm1, 0x00)
    for i, f in enumerate(frames):
        s.on_frame(f.can_id, f.data, 0.3 + 0.05 * i)
    for i, f in enumerate(frames[:2] + frames[3:]):
        s.on_frame(f.can_id, f.data, 1.0 + 0.05 * i)
    ev, rx = s.drain()
    assert [(r.pgn, r.sa, r.data) for r in rx] == [(PGN_DM1, 0x00, dm1)]
    assert [e.reason for e in ev if isinstance(e, TpDrop)][0] == "missing_packet"
