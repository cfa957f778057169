"""J1939-21 identifiers: the 29-bit CAN identifier as priority, PGN, destination and source address.

A J1939 identifier is ``priority (3) | EDP (1) | DP (1) | PF (8) | PS (8) | SA (8)``.  With a PDU
format (PF) below 240 the frame is PDU1: PS is the destination address and the PGN carries PS = 0;
from 240 up it is PDU2: PS is the group extension, part of the PGN, and the frame goes to all.

Pure functions on integers; a frame is a :class:`Frame` (identifier + data), the transport's
business (python-can, a trace file) stays outside this package.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = [
    "Frame", "J1939Id", "GLOBAL", "NULL", "make_id", "parse_id", "is_pdu1", "pgn_of", "with_source",
    "PGN_REQUEST", "PGN_ACK", "PGN_ADDRESS_CLAIMED", "PGN_TP_CM", "PGN_TP_DT",
    "PGN_SOFT", "PGN_CI", "PGN_DM1", "PGN_DM2", "PGN_DM3", "PGN_DM11",
]

GLOBAL = 0xFF  #: the global destination address (J1939-21)
NULL = 0xFE  #: the null address: the source of Cannot Claim (J1939-81)

PGN_REQUEST = 59904  #: 0xEA00 Request (J1939-21)
PGN_ACK = 59392  #: 0xE800 Acknowledgement (J1939-21)
PGN_ADDRESS_CLAIMED = 60928  #: 0xEE00 Address Claimed / Cannot Claim (J1939-81)
PGN_TP_CM = 60416  #: 0xEC00 TP.CM connection management (J1939-21)
PGN_TP_DT = 60160  #: 0xEB00 TP.DT data transfer (J1939-21)
PGN_SOFT = 65242  #: 0xFEDA Software Identification (J1939-71)
PGN_CI = 65259  #: 0xFEEB Component Identification (J1939-71)
PGN_DM1 = 65226  #: 0xFECA active diagnostic trouble codes (J1939-73)
PGN_DM2 = 65227  #: 0xFECB previously active diagnostic trouble codes (J1939-73)
PGN_DM3 = 65228  #: 0xFECC clear previously active DTCs (J1939-73)
PGN_DM11 = 65235  #: 0xFED3 clear active DTCs (J1939-73)


class Frame(NamedTuple):
    """One classic CAN data frame with a 29-bit identifier: what this package takes and gives."""

    can_id: int
    data: bytes


class J1939Id(NamedTuple):
    """The fields of a 29-bit identifier (``da`` is GLOBAL for a PDU2 frame)."""

    priority: int
    pgn: int
    da: int
    sa: int


def is_pdu1(pgn: int) -> bool:
    """True for a destination-specific PGN (PDU format below 240)."""
    return ((pgn >> 8) & 0xFF) < 240


def make_id(priority: int, pgn: int, sa: int, da: int = GLOBAL) -> int:
    """The 29-bit identifier of ``pgn`` from ``sa`` (to ``da`` when the PGN is PDU1)."""
    if not 0 <= priority <= 7:
        raise ValueError(f"J1939 priority {priority} outside 0..7")
    if not 0 <= pgn <= 0x3FFFF:
        raise ValueError(f"PGN {pgn} outside 0..{0x3FFFF} (18 bits)")
    if not (0 <= sa <= 0xFF and 0 <= da <= 0xFF):
        raise ValueError(f"address outside 0..255 (sa {sa}, da {da})")
    if is_pdu1(pgn):
        if pgn & 0xFF:
            raise ValueError(f"PDU1 PGN {pgn} (0x{pgn:05X}) must have PS = 0: the destination goes there")
        pgn |= da
    return (priority << 26) | (pgn << 8) | sa


def parse_id(can_id: int) -> J1939Id:
    """Priority, PGN, destination and source of a 29-bit identifier."""
    can_id &= 0x1FFFFFFF
    priority = can_id >> 26
    pf = (can_id >> 16) & 0xFF
    ps = (can_id >> 8) & 0xFF
    dp = (can_id >> 24) & 0x3  # EDP and DP
    if pf < 240:
        return J1939Id(priority, (dp << 16) | (pf << 8), ps, can_id & 0xFF)
    return J1939Id(priority, (dp << 16) | (pf << 8) | ps, GLOBAL, can_id & 0xFF)


def with_source(can_id: int, sa: int) -> int:
    """``can_id`` from source address ``sa``: how a node sends its DBC messages from the claimed
    address, and how a receive path expects a peer's DBC message at the peer's claimed address."""
    if not 0 <= sa <= 0xFF:
        raise ValueError(f"source address {sa} outside 0..255")
    return (can_id & 0x1FFFFF00) | sa


def pgn_of(can_id: int) -> int:
    """The PGN of a 29-bit identifier (PS = 0 for PDU1)."""
    return parse_id(can_id).pgn
