"""Diagnostic trouble codes and the DM1/DM2 payload (J1939-73, DTC conversion method version 4).

A DTC is 4 bytes: SPN (19 bits, its low 16 bits in bytes 1-2 little-endian, its high 3 bits in
bits 8-6 of byte 3), FMI (5 bits, bits 5-1 of byte 3), SPN conversion method CM (bit 8 of byte 4,
0 = version 4) and occurrence count OC (7 bits, bits 7-1 of byte 4; 127 = not available).

A DM1 (active) or DM2 (previously active) payload is 2 lamp bytes and the DTCs:

* byte 1: malfunction indicator lamp (bits 8-7), red stop lamp (6-5), amber warning lamp (4-3),
  protect lamp (2-1); 00 off, 01 on;
* byte 2: the same lamps' flash state; 11 = do not flash (what this stack sends);
* with no DTC the 4 DTC bytes are 0 and the payload is padded with 0xFF to 8 bytes; with one DTC
  it is 8 bytes (2 + 4 + 0xFF 0xFF); with n > 1 DTCs it is 2 + 4 n bytes and goes by TP.

:class:`DiagnosticStore` keeps the active and previously active DTCs of one node from the faults
the application reports each step (pure: time comes in as an argument), with occurrence counts,
DM11 (clear active) and DM3 (clear previously active), and a plain-dict form for a state file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "Dtc", "DtcDef", "LAMPS", "encode_dtc", "decode_dtc", "encode_dm", "decode_dm", "DmContent", "DiagnosticStore",
]

#: Lamp names in the bit order of DM1 byte 1 (most significant pair first).
LAMPS = ("mil", "red_stop", "amber_warning", "protect")
_LAMP_SHIFT = {"mil": 6, "red_stop": 4, "amber_warning": 2, "protect": 0}
OC_NOT_AVAILABLE = 127


@dataclass(frozen=True)
class Dtc:
    """One diagnostic trouble code."""

    spn: int
    fmi: int
    oc: int = 1
    cm: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.spn < 1 << 19:
            raise ValueError(f"SPN {self.spn} does not fit in 19 bits (0..524287)")
        if not 0 <= self.fmi <= 31:
            raise ValueError(f"FMI {self.fmi} outside 0..31")
        if not 0 <= self.oc <= 127:
            raise ValueError(f"occurrence count {self.oc} outside 0..127")
        if self.cm not in (0, 1):
            raise ValueError(f"conversion method bit {self.cm} must be 0 or 1")

    @property
    def key(self) -> tuple[int, int]:
        return (self.spn, self.fmi)


@dataclass(frozen=True)
class DtcDef:
    """What a fault of the application means as a DTC: SPN, FMI, a name for people, the lamp it lights."""

    spn: int
    fmi: int
    name: str
    lamp: str  # one of LAMPS or "none"

    def __post_init__(self) -> None:
        Dtc(self.spn, self.fmi)  # range check
        if self.lamp not in (*LAMPS, "none"):
            raise ValueError(f"DTC {self.name}: lamp {self.lamp!r} must be one of {', '.join((*LAMPS, 'none'))}")


def encode_dtc(d: Dtc) -> bytes:
    """The 4 bytes of one DTC (J1939-73 version 4 layout)."""
    return bytes((d.spn & 0xFF, (d.spn >> 8) & 0xFF, ((d.spn >> 16) & 0x7) << 5 | d.fmi, d.cm << 7 | d.oc))


def decode_dtc(b: bytes) -> Dtc:
    """One DTC from its 4 bytes."""
    if len(b) != 4:
        raise ValueError(f"a DTC is 4 bytes, not {len(b)}")
    spn = b[0] | b[1] << 8 | (b[2] >> 5) << 16
    return Dtc(spn, b[2] & 0x1F, b[3] & 0x7F, b[3] >> 7)


@dataclass(frozen=True)
class DmContent:
    """A decoded DM1/DM2: the lamps that are on and the DTCs."""

    lamps: frozenset[str]
    dtcs: tuple[Dtc, ...]


def encode_dm(lamps: frozenset[str] | set[str], dtcs: list[Dtc] | tuple[Dtc, ...]) -> bytes:
    """A DM1/DM2 payload: lamp status, flash "do not flash", the DTCs (or the all-zero one)."""
    b1 = 0
    for lamp in lamps:
        b1 |= 0b01 << _LAMP_SHIFT[lamp]
    out = bytes((b1, 0xFF))
    if not dtcs:
        return out + bytes(4) + b"\xff\xff"
    out += b"".join(encode_dtc(d) for d in dtcs)
    return out + b"\xff\xff" if len(dtcs) == 1 else out


def decode_dm(data: bytes) -> DmContent:
    """Lamps and DTCs of a DM1/DM2 payload; the all-zero DTC means none, 0xFF padding is dropped."""
    if len(data) < 6:
        raise ValueError(f"a DM1/DM2 is at least 6 bytes (2 lamp + 4 DTC), not {len(data)}")
    lamps = frozenset(lamp for lamp, s in _LAMP_SHIFT.items() if (data[0] >> s) & 0b11 == 0b01)
    dtcs = []
    for i in range(2, len(data) - 3, 4):
        chunk = data[i : i + 4]
        if chunk == b"\xff\xff\xff\xff" or chunk == bytes(4):
            continue
        dtcs.append(decode_dtc(chunk))
    return DmContent(lamps, tuple(dtcs))


@dataclass
class _Entry:
    oc: int
    since_s: float


@dataclass
class DiagnosticStore:
    """Active and previously active DTCs of one node.

    The application calls :meth:`update` with the set of fault keys present now (names of its
    DTC table); a key that appears becomes active (its occurrence count goes up by one, to 126 at
    most), one that disappears moves to the previously active list with its count.  ``version``
    goes up on every change of the active list (the DM1 "on change" trigger).
    """

    table: dict[str, DtcDef]
    active: dict[str, _Entry] = field(default_factory=dict)
    previous: dict[str, _Entry] = field(default_factory=dict)
    version: int = 0
    _suppressed: set[str] = field(default_factory=set)

    def __post_init__(self) -> None:
        keys = [(d.spn, d.fmi) for d in self.table.values()]
        if len(set(keys)) != len(keys):
            raise ValueError("two DTC table entries have the same SPN and FMI")

    def update(self, present: set[str] | frozenset[str], now: float) -> bool:
        """Take the faults present now; True when the active list changed."""
        unknown = set(present) - set(self.table)
        if unknown:
            raise KeyError(f"fault(s) not in the DTC table: {', '.join(sorted(unknown))}")
        # a fault cleared by DM11 while still present counts again only after it went away once
        self._suppressed &= set(present)
        changed = False
        for key in sorted(set(present) - set(self.active) - self._suppressed):
            prev = self.previous.pop(key, None)
            oc = min((prev.oc if prev else 0) + 1, 126)
            self.active[key] = _Entry(oc, now)
            changed = True
        for key in sorted(set(self.active) - set(present)):
            self.previous[key] = self.active.pop(key)
            changed = True
        if changed:
            self.version += 1
        return changed

    def _dtcs(self, entries: dict[str, _Entry]) -> list[Dtc]:
        return [Dtc(self.table[k].spn, self.table[k].fmi, e.oc) for k, e in sorted(entries.items(), key=lambda kv: (kv[1].since_s, kv[0]))]

    def lamps(self) -> frozenset[str]:
        """The lamps the active DTCs light."""
        return frozenset(self.table[k].lamp for k in self.active if self.table[k].lamp != "none")

    def dm1(self) -> bytes:
        """The DM1 payload of the active DTCs (oldest first)."""
        return encode_dm(self.lamps(), self._dtcs(self.active))

    def dm2(self) -> bytes:
        """The DM2 payload of the previously active DTCs (lamps off: J1939-73 DM2 lamps are those of the DTCs' time)."""
        return encode_dm(frozenset(), self._dtcs(self.previous))

    def clear_active(self) -> None:
        """DM11: forget the active DTCs (not the previously active ones).  A fault still present
        is not re-reported until it has gone away and come back, so a service tool's clear is seen."""
        if self.active:
            self._suppressed |= set(self.active)
            self.active.clear()
            self.version += 1

    def clear_previous(self) -> None:
        """DM3: forget the previously active DTCs."""
        self.previous.clear()

    def to_dict(self) -> dict[str, Any]:
        """A plain form for a state file (JSON-able), so DTCs survive a restart."""
        return {
            "active": {k: [e.oc, e.since_s] for k, e in self.active.items()},
            "previous": {k: [e.oc, e.since_s] for k, e in self.previous.items()},
            "suppressed": sorted(self._suppressed),
        }

    def restore(self, d: dict[str, Any]) -> None:
        """Take back :meth:`to_dict`'s form; unknown fault names are an error naming them."""
        try:
            active = {str(k): _Entry(int(v[0]), float(v[1])) for k, v in d["active"].items()}
            previous = {str(k): _Entry(int(v[0]), float(v[1])) for k, v in d["previous"].items()}
            suppressed = {str(k) for k in d.get("suppressed", [])}
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise ValueError(f"stored DTCs unreadable: {exc!r}") from None
        unknown = (set(active) | set(previous) | suppressed) - set(self.table)
        if unknown:
            raise ValueError(f"stored DTCs name fault(s) not in the DTC table: {', '.join(sorted(unknown))}")
        if any(not 0 <= e.oc <= 126 for e in (*active.values(), *previous.values())):
            raise ValueError("stored DTC occurrence count outside 0..126")
        self.active, self.previous, self._suppressed = active, previous, suppressed
        self.version += 1
