"""Receive-path behaviour that the full mutation run of issue 16 (docs/MUTATION.md) found unpinned:
what a rejected frame reports (its identifier, time, message and words), the counters a node
reports (resynchronisations, untrusted episodes, echoes), the counter-fault window and the
untrusted time at their exact edges, the candidate chain's rules, and the defaults of a
Receiver built without config (they must be config/bus.toml's)."""

from __future__ import annotations

import can

from ess.messages import Transmitter, load_codec
from ess.receive import Decoded, Receiver, Rejected, load_bus_config

CODEC = load_codec()
CMD = {"SolenoidCmd": 0, "StarterMode": 1, "InjectionEnable": 1, "StarterTorqueCmd": 0.0, "FuelMassCmd": 12.0, "StepEcho": 7}
NAME = "SUP_ENGINE_CMD"  # protected (CRC and counter), sent by the supervisor
ID = CODEC.by_name[NAME].frame_id


def _copy(m: can.Message, **kw: object) -> can.Message:
    args = {"arbitration_id": m.arbitration_id, "data": bytes(m.data), "is_extended_id": True, "timestamp": m.timestamp}
    args.update(kw)
    return can.Message(**args)  # type: ignore[arg-type]


def _sender_at(counter: int) -> Transmitter:
    """A second transmitter whose next frame carries ``counter``."""
    tx = Transmitter(CODEC)
    for _ in range(counter):
        tx.frame(NAME, CMD)
    return tx


# --------------------------------------------------------------------------- what a rejection reports


def test_an_untrusted_rejection_reports_the_frame_its_time_and_why() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=1)
    g = tx.frame(NAME, CMD, 0.0)
    assert isinstance(rx.receive(g, now=0.0), Decoded)
    assert rx.receive(_copy(g), now=0.1).reason == "counter_repeat"  # type: ignore[union-attr]  # untrusted from here
    r = rx.receive(tx.frame(NAME, CMD, 0.25), now=0.3)
    assert r == Rejected("untrusted", ID, 0.25, NAME, "counter-fault rate above the limit")
    assert rx.rejected[(NAME, "untrusted")] == 1 and rx.rejected_by_reason() == {"counter_repeat": 1, "untrusted": 1}


def test_an_implausible_unprotected_frame_names_the_signal_and_its_value() -> None:
    # ET1 (J1939, no CRC or counter): coolant raw 0xFE is 214 degC, above the DBC's 210
    rx = Receiver(CODEC)
    et1 = CODEC.by_name["ET1"]
    r = rx.receive(can.Message(arbitration_id=et1.frame_id, data=b"\xfe" + b"\xff" * 7, is_extended_id=True, timestamp=2.5))
    assert r == Rejected("implausible", et1.frame_id, 2.5, "ET1", "EngCoolantTemp = 214")
    assert rx.rejected == {("ET1", "implausible"): 1} and rx.accepted["ET1"] == 0


# --------------------------------------------------------------------------- counters a node reports


def test_every_resynchronisation_is_counted() -> None:
    rx = Receiver(CODEC, counter_fault_limit=100)
    assert isinstance(rx.receive(Transmitter(CODEC).frame(NAME, CMD, 0.0)), Decoded)  # counter 0
    for episode, start in enumerate((8, 0), start=1):  # two sender restarts: 8, 9 after 0; then 0, 1 after 9
        new = _sender_at(start)
        assert rx.receive(new.frame(NAME, CMD, 0.1)).reason == "counter_jump"  # type: ignore[union-attr]
        assert isinstance(rx.receive(new.frame(NAME, CMD, 0.2)), Decoded)
        assert rx.resyncs[NAME] == episode


def test_every_untrusted_episode_is_counted_and_a_fault_at_the_end_of_one_begins_the_next() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=1, counter_fault_window_s=0.5, untrusted_clean_s=1.0)
    g = tx.frame(NAME, CMD, 0.0)
    rx.receive(g, now=0.0)
    rx.receive(_copy(g), now=0.0)  # fault: untrusted until 1.0
    assert rx.untrusted_events[NAME] == 1 and rx.is_untrusted(NAME, 0.999) and not rx.is_untrusted(NAME, 1.0)
    rx.receive(_copy(g), now=1.0)  # at 1.0 it is trusted again: this fault is a new episode
    assert rx.untrusted_events[NAME] == 2 and rx.is_untrusted(NAME, 1.999) and not rx.is_untrusted(NAME, 2.0)
    rx.receive(_copy(g), now=1.5)  # within the episode: extends it, no new one
    assert rx.untrusted_events[NAME] == 2 and rx.is_untrusted(NAME, 2.499) and not rx.is_untrusted(NAME, 2.5)


def test_a_payload_sent_three_times_echoes_three_times_and_not_a_fourth() -> None:
    tx = Transmitter(CODEC, "SUPERVISOR")
    rx = Receiver(CODEC, own_sender="SUPERVISOR")
    own = tx.frame(NAME, CMD, 0.0)
    rx.sent([own, own, own])
    assert [rx.receive(_copy(own), now=0.0) for _ in range(3)] == [None, None, None]
    assert rx.own_echoes == 3 and rx.conflicts_total == 0
    assert rx.receive(_copy(own), now=0.0) == Rejected("id_conflict", ID, 0.0, NAME, "not sent by this node")


# --------------------------------------------------------------------------- exact edges


def test_a_fault_exactly_one_window_old_still_counts() -> None:
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=2, counter_fault_window_s=1.0)
    g = tx.frame(NAME, CMD, 0.0)
    rx.receive(g, now=0.0)
    rx.receive(_copy(g), now=0.5)
    rx.receive(_copy(g), now=1.5)  # 1.0 s after the first fault: both in the window
    assert rx.untrusted(1.5) == frozenset({NAME}) and rx.untrusted_events[NAME] == 1
    rx2 = Receiver(CODEC, counter_fault_limit=2, counter_fault_window_s=1.0)
    rx2.receive(g, now=0.0)
    rx2.receive(_copy(g), now=0.5)
    rx2.receive(_copy(g), now=1.5000001)  # just past the window: one fault in it
    assert rx2.untrusted(1.5000001) == frozenset()


def test_a_chain_advancing_by_exactly_the_allowed_delta_resynchronises() -> None:
    rx = Receiver(CODEC, max_counter_delta=3, counter_fault_limit=100)
    assert isinstance(rx.receive(Transmitter(CODEC).frame(NAME, CMD, 0.0)), Decoded)  # 0
    lossy = _sender_at(7)
    assert rx.receive(lossy.frame(NAME, CMD, 0.1)).reason == "counter_jump"  # type: ignore[union-attr]  # 7
    for _ in range(2):
        lossy.frame(NAME, CMD)  # 8, 9 lost
    assert isinstance(rx.receive(lossy.frame(NAME, CMD, 0.2)), Decoded)  # 10: +3 from 7
    assert rx.resyncs[NAME] == 1


# --------------------------------------------------------------------------- the candidate chain


def test_one_foreign_frame_replayed_never_resynchronises() -> None:
    rx = Receiver(CODEC, counter_fault_limit=100)
    assert isinstance(rx.receive(Transmitter(CODEC).frame(NAME, CMD, 0.0)), Decoded)  # 0
    f = _sender_at(7).frame(NAME, CMD, 0.1)
    assert [rx.receive(_copy(f)).reason for _ in range(3)] == ["counter_jump"] * 3  # type: ignore[union-attr]
    assert rx.resyncs[NAME] == 0


def test_an_accepted_frame_ends_the_candidate_chain() -> None:
    """A foreign frame, then a genuine one, then a foreign frame consistent with the first: the
    genuine frame in between ended the first chain, so the second foreign frame is one stray frame."""
    genuine = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=100)
    assert isinstance(rx.receive(genuine.frame(NAME, CMD, 0.0)), Decoded)  # 0
    foreign = _sender_at(8)
    assert rx.receive(foreign.frame(NAME, CMD, 0.1)).reason == "counter_jump"  # type: ignore[union-attr]  # 8
    assert isinstance(rx.receive(genuine.frame(NAME, CMD, 0.2)), Decoded)  # 1
    assert rx.receive(foreign.frame(NAME, CMD, 0.3)).reason == "counter_jump"  # type: ignore[union-attr]  # 9
    assert isinstance(rx.receive(genuine.frame(NAME, CMD, 0.4)), Decoded)  # 2: the state is still the genuine one
    assert rx.resyncs[NAME] == 0


# --------------------------------------------------------------------------- defaults


def test_a_receiver_built_without_config_holds_like_config_bus_toml() -> None:
    m = load_bus_config().monitor
    assert (m.untrusted_clean_s, m.id_conflict_hold_s) == (1.0, 1.0)
    # untrusted for exactly untrusted_clean_s after the last fault
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC)
    g = tx.frame(NAME, CMD, 0.0)
    rx.receive(g, now=0.0)
    for k in range(5):
        rx.receive(_copy(g), now=0.125 * k)  # the 5th fault at 0.5
    assert rx.untrusted_events[NAME] == 1 and rx.is_untrusted(NAME, 1.499) and not rx.is_untrusted(NAME, 1.5)
    # an identifier conflict on a protected message holds the safe side id_conflict_hold_s
    sup = Receiver(CODEC, own_sender="SUPERVISOR")
    assert sup.receive(Transmitter(CODEC).frame(NAME, CMD, 3.0), now=3.0).reason == "id_conflict"  # type: ignore[union-attr]
    assert sup.conflict(4.0) and not sup.conflict(4.0001)


# --------------------------------------------------------------------------- 11-bit and 29-bit identifiers


def test_an_11_bit_frame_is_unknown_even_after_the_29_bit_identifier_of_that_number_was_received() -> None:
    """An 11-bit identifier is another identifier than the 29-bit one of the same number: a known
    29-bit message received first (so the receive path has looked its identifier up) does not make
    an 11-bit frame with that number - which no node of ours sends - one of its frames."""
    tx = Transmitter(CODEC)
    rx = Receiver(CODEC, counter_fault_limit=100)
    assert isinstance(rx.receive(tx.frame(NAME, CMD, 0.0)), Decoded)
    nxt = tx.frame(NAME, CMD, 0.1)  # a valid next frame (counter and CRC), sent as 11 bits
    std = can.Message(arbitration_id=ID, data=bytes(nxt.data), is_extended_id=False, timestamp=0.1, check=False)
    assert rx.receive(std) == Rejected("unknown_id", ID, 0.1, None, "")
    assert rx.accepted[NAME] == 1 and rx.rejected == {(f"0x{ID:X}", "unknown_id"): 1}
    assert isinstance(rx.receive(nxt), Decoded)  # the same bytes as the 29-bit frame are still ours
