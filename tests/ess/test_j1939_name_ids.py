"""J1939 identifiers and the 64-bit NAME: field layout, round trips, contention priority."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ess.j1939 import GLOBAL, Name, is_pdu1, make_id, parse_id
from ess.j1939.ids import PGN_ADDRESS_CLAIMED, PGN_DM1, PGN_REQUEST, PGN_TP_CM, with_source

names = st.builds(
    Name,
    arbitrary_address_capable=st.booleans(),
    industry_group=st.integers(0, 7),
    vehicle_system_instance=st.integers(0, 15),
    vehicle_system=st.integers(0, 127),
    function=st.integers(0, 255),
    function_instance=st.integers(0, 31),
    ecu_instance=st.integers(0, 7),
    manufacturer_code=st.integers(0, 2047),
    identity_number=st.integers(0, (1 << 21) - 1),
)


@given(names)
def test_name_round_trips_through_value_and_bytes(n: Name) -> None:
    assert Name.from_value(n.value) == n
    assert Name.from_bytes(n.to_bytes()) == n
    assert n.value >> 48 & 1 == 0  # the reserved bit is sent as 0


def test_name_fields_sit_where_j1939_81_puts_them() -> None:
    one = dict(arbitrary_address_capable=False, industry_group=0, vehicle_system_instance=0, vehicle_system=0, function=0,
               function_instance=0, ecu_instance=0, manufacturer_code=0, identity_number=0)
    bit = {"identity_number": 0, "manufacturer_code": 21, "ecu_instance": 32, "function_instance": 35, "function": 40,
           "vehicle_system": 49, "vehicle_system_instance": 56, "industry_group": 60, "arbitrary_address_capable": 63}
    for field, b in bit.items():
        n = Name(**{**one, field: True if field == "arbitrary_address_capable" else 1})
        assert n.value == 1 << b, field
    # a known NAME: construction (2), engine (0), manufacturer 2047, identity 1, not arbitrary
    n = Name(False, 2, 0, 0, 0, 0, 0, 2047, 1)
    assert n.value == 0x2000_0000_FFE0_0001
    assert n.to_bytes() == bytes.fromhex("0100e0ff00000020")  # little-endian on the wire


def test_lower_name_wins_and_arbitrary_capable_yields() -> None:
    fixed = Name(False, 2, 0, 0, 0, 0, 0, 2047, 5)
    arb = Name(True, 2, 0, 0, 0, 0, 0, 2047, 5)
    assert fixed.outranks(arb) and not arb.outranks(fixed)
    assert not fixed.outranks(fixed)  # equal: neither wins
    assert Name(False, 2, 0, 0, 0, 0, 0, 2047, 4).outranks(fixed)


@pytest.mark.parametrize("field, value", [("identity_number", 1 << 21), ("industry_group", 8), ("manufacturer_code", -1), ("function", 256)])
def test_name_field_out_of_range_is_refused_with_its_name(field: str, value: int) -> None:
    kw = dict(arbitrary_address_capable=False, industry_group=2, vehicle_system_instance=0, vehicle_system=0, function=0,
              function_instance=0, ecu_instance=0, manufacturer_code=0, identity_number=0)
    with pytest.raises(ValueError, match=field):
        Name(**{**kw, field: value})
    with pytest.raises(ValueError):
        Name.from_bytes(b"\x00" * 7)


def test_identifiers_pdu1_and_pdu2() -> None:
    assert make_id(6, PGN_ADDRESS_CLAIMED, 0x27) == 0x18EEFF27
    assert make_id(6, PGN_REQUEST, 0xF9, 0x27) == 0x18EA27F9
    assert make_id(6, PGN_DM1, 0x00) == 0x18FECA00
    assert make_id(7, PGN_TP_CM, 0x27, GLOBAL) == 0x1CECFF27
    assert parse_id(0x18EA27F9) == (6, PGN_REQUEST, 0x27, 0xF9)
    assert parse_id(0x18FECA00) == (6, PGN_DM1, GLOBAL, 0x00)
    assert parse_id(0x8CF00400 | 0x80000000) == (3, 0xF004, GLOBAL, 0)  # the EFF flag bit is ignored
    assert is_pdu1(PGN_REQUEST) and not is_pdu1(PGN_DM1)
    assert parse_id(0x19FECA00).pgn == 0x1FECA  # data page 1
    with pytest.raises(ValueError, match="PS = 0"):
        make_id(6, PGN_REQUEST | 0x27, 0)
    with pytest.raises(ValueError):
        make_id(8, PGN_DM1, 0)


@given(st.integers(0, 7), st.integers(0, 0x3FFFF), st.integers(0, 255), st.integers(0, 255))
def test_identifier_round_trip(prio: int, pgn: int, sa: int, da: int) -> None:
    if is_pdu1(pgn):
        pgn &= ~0xFF
        assert parse_id(make_id(prio, pgn, sa, da)) == (prio, pgn, da, sa)
    else:
        assert parse_id(make_id(prio, pgn, sa, da)) == (prio, pgn, GLOBAL, sa)


def test_with_source_moves_a_dbc_identifier_to_a_claimed_address() -> None:
    sup_status = 0x98FF2127  # SUP_ESS_STATUS as the DBC lists it (EFF flag set), from 0x27
    assert with_source(sup_status, 0x80) == 0x18FF2180
    assert parse_id(with_source(sup_status, 0x80))[:3] == parse_id(sup_status)[:3]
    with pytest.raises(ValueError):
        with_source(sup_status, 256)
