"""The receive path's exact rules, each pinned where a one-token change would go unnoticed
(mutation testing, docs/MUTATION.md): the CRC table itself, an 11-bit frame carrying one of our
29-bit identifiers' numbers, and the staleness limit at its very edge."""

from __future__ import annotations

import can

from ess import e2e
from ess.messages import COUNTER_SIGNAL, CRC_SIGNAL, Transmitter, load_codec
from ess.receive import ReceiveMonitor, Receiver, Rejected

CODEC = load_codec()


def _bitwise_crc8_table(poly: int) -> list[int]:
    """The table written out from the definition (MSB first, no reflection), independently of e2e."""
    out = []
    for byte in range(256):
        reg = byte
        for _ in range(8):
            top = reg >> 7
            reg = (reg * 2) % 256
            if top:
                reg ^= poly
        out.append(reg)
    return out


def test_the_crc_table_is_the_j1850_polynomial_table() -> None:
    # (built at import; called here again so that each entry's rule is checked, not only the
    # entries the check value happens to use)
    table = e2e._crc8_table(0x1D)
    assert isinstance(table, tuple) and list(table) == _bitwise_crc8_table(0x1D)
    assert table == e2e._CRC8_J1850
    assert table[1] == 0x1D and table[0x80] == 0x26 and table[0xFF] == 0xC4
    assert list(e2e._crc8_table(0x07)) == _bitwise_crc8_table(0x07)  # the polynomial is a parameter


def test_an_11_bit_frame_with_the_number_of_one_of_our_identifiers_is_unknown() -> None:
    md = CODEC.by_name["PLANT_CRANK"]
    good = Transmitter(CODEC).frame(md.name, {"CrankSync": 0, "CrankAngle": 10.0, "EngineSpeedHr": 850.0, "PlantStep": 1})
    rx = Receiver(CODEC)
    std = can.Message(arbitration_id=md.frame_id, data=good.data, is_extended_id=False, check=False)
    r = rx.receive(std)
    assert isinstance(r, Rejected) and r.reason == "unknown_id" and r.name is None
    assert rx.accepted[md.name] == 0
    assert rx.receive(good).__class__.__name__ == "Decoded"  # the same bytes as a 29-bit frame are ours


def test_stale_exactly_at_the_limit_is_still_fresh_and_one_step_past_it_stale() -> None:
    # limit = stale_after_periods * period + 1e-9 (a tolerance for float time stamps); a message
    # whose age equals the limit is fresh, a larger age is stale - in both views of the monitor
    mon = ReceiveMonitor({"A": 0.5}, stale_after_periods=3)
    mon.last_rx["A"] = 0.0
    edge = 3 * 0.5 + 1e-9
    assert not mon.is_stale("A", edge) and mon.stale(edge) == frozenset()
    past = edge + 1e-12
    assert mon.is_stale("A", past) and mon.stale(past) == frozenset({"A"})


def test_the_counter_and_crc_signal_names_exist_in_every_protected_message() -> None:
    # (the receive path reads the counter by this name; a protected message without it would
    # be accepted without a counter check)
    for md in CODEC.by_name.values():
        if md.protected:
            names = {s.name for s in CODEC.db.get_message_by_name(md.name).signals}
            assert {COUNTER_SIGNAL, CRC_SIGNAL} <= names, md.name
