"""ess.proc.J1939Port.recv: J1939-only frames are answered and not handed on, but a stream of them
(a request flood) cannot hold the process loop inside one receive."""

from __future__ import annotations

import itertools

import can

from ess.proc import MAX_LATE_FRAMES, J1939Port


class _Layer:
    """Every frame is J1939-only (consumed, nothing to answer)."""

    log: list = []

    def __init__(self) -> None:
        self.seen = 0

    def poll(self, now: float) -> list:
        return []

    def on_frame(self, can_id: int, data: bytes, now: float, *, extended: bool = True):
        self.seen += 1
        return None, []


class _Flood:
    """A link whose bus always has one more frame queued (a request for PGN 65242 to 39)."""

    def recv(self, bus, timeout: float) -> can.Message:
        return can.Message(arbitration_id=0x18EA27F9, data=bytes.fromhex("DAFE00"), is_extended_id=True)


def test_a_flood_of_j1939_only_frames_ends_a_zero_timeout_receive() -> None:
    t = itertools.count()
    layer = _Layer()
    port = J1939Port(layer, bus=None, link=_Flood(), clock=lambda: next(t) * 1e-6)
    assert port.recv(0.0) is None
    assert layer.seen == MAX_LATE_FRAMES + 1


def test_a_flood_cannot_hold_a_timed_receive_past_its_deadline_either() -> None:
    t = itertools.count()
    layer = _Layer()
    port = J1939Port(layer, bus=None, link=_Flood(), clock=lambda: next(t) * 1e-3)  # 1 ms per clock read
    assert port.recv(0.05) is None
    assert layer.seen < 50 + MAX_LATE_FRAMES + 2
