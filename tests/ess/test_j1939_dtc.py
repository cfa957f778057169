"""DTC encoding (J1939-73 version 4: SPN 19 bits, FMI 5, CM 1, OC 7), lamp status and the DM1/DM2
payload sizes, and the diagnostic store's occurrence counts."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ess.j1939 import DiagnosticStore, Dtc, DtcDef, decode_dm, decode_dtc, encode_dm, encode_dtc

dtcs = st.builds(Dtc, st.integers(0, (1 << 19) - 1), st.integers(0, 31), st.integers(0, 127), st.integers(0, 1))


@given(dtcs)
def test_dtc_round_trip(d: Dtc) -> None:
    assert decode_dtc(encode_dtc(d)) == d


def test_dtc_bit_layout() -> None:
    # SPN 0x7_ABCD (19 bits), FMI 0b10101, CM 1, OC 0b1010101
    assert encode_dtc(Dtc(0x7ABCD, 0b10101, 0b1010101, 1)) == bytes((0xCD, 0xAB, 0b111_10101, 0b1_1010101))
    assert encode_dtc(Dtc(190, 9, 3)) == bytes((190, 0, 9, 3))  # engine speed, abnormal update rate, 3 times
    for bad in (dict(spn=1 << 19, fmi=0), dict(spn=0, fmi=32), dict(spn=0, fmi=0, oc=128), dict(spn=0, fmi=0, cm=2)):
        with pytest.raises(ValueError):
            Dtc(**bad)


@pytest.mark.parametrize(
    "lamps, byte1",
    [(set(), 0x00), ({"protect"}, 0x01), ({"amber_warning"}, 0x04), ({"red_stop"}, 0x10), ({"mil"}, 0x40), ({"mil", "red_stop", "amber_warning", "protect"}, 0x55)],
)
def test_lamp_status_bits(lamps: set[str], byte1: int) -> None:
    p = encode_dm(lamps, [])
    assert p[0] == byte1 and p[1] == 0xFF
    assert decode_dm(p).lamps == lamps


@given(st.lists(dtcs, max_size=40))
def test_dm_payload_sizes_and_round_trip(ds: list[Dtc]) -> None:
    ds = [d for d in ds if encode_dtc(d) not in (bytes(4), b"\xff" * 4)]
    p = encode_dm({"amber_warning"}, ds)
    assert len(p) == (8 if len(ds) <= 1 else 2 + 4 * len(ds))
    assert decode_dm(p).dtcs == tuple(ds)


def test_no_dtc_is_the_all_zero_dtc_padded_to_8_bytes() -> None:
    assert encode_dm(set(), []) == bytes.fromhex("00ff00000000ffff")
    assert decode_dm(bytes.fromhex("00ff00000000ffff")).dtcs == ()
    with pytest.raises(ValueError):
        decode_dm(b"\x00\xff\x00")


def test_store_counts_occurrences_caps_at_126_and_orders_oldest_first() -> None:
    table = {"a": DtcDef(520192, 31, "a", "amber_warning"), "b": DtcDef(168, 18, "b", "none")}
    s = DiagnosticStore(table)
    assert s.update({"b"}, 0.0) and not s.update({"b"}, 0.1)
    s.update({"a", "b"}, 0.2)
    assert [d.spn for d in decode_dm(s.dm1()).dtcs] == [168, 520192]
    assert decode_dm(s.dm1()).lamps == {"amber_warning"}  # "none" lights nothing
    for i in range(200):
        s.update(set(), 1.0 + i)
        s.update({"a"}, 1.5 + i)
    assert {d.spn: d.oc for d in decode_dm(s.dm1()).dtcs} == {520192: 126}
    assert {d.spn: d.oc for d in decode_dm(s.dm2()).dtcs} == {168: 1}
    with pytest.raises(ValueError, match="same SPN and FMI"):
        DiagnosticStore({"x": DtcDef(1, 1, "x", "none"), "y": DtcDef(1, 1, "y", "none")})
    with pytest.raises(ValueError, match="lamp"):
        DtcDef(1, 1, "x", "blue")
