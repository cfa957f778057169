"""The 64-bit J1939-81 NAME of a controller application, and its priority in address contention.

Bit layout (bit 0 = least significant; sent little-endian as the 8 data bytes of Address Claimed):

=====  ====  ==================================
bits   size  field
=====  ====  ==================================
0-20   21    identity number
21-31  11    manufacturer code
32-34  3     ECU instance
35-39  5     function instance
40-47  8     function
48     1     reserved (sent as 0)
49-55  7     vehicle system
56-59  4     vehicle system instance
60-62  3     industry group (2 = construction)
63     1     arbitrary address capable
=====  ====  ==================================

In a contention for one address the NAME of lower numeric value has the higher priority and
keeps the address (J1939-81); so an arbitrary-address-capable NAME (bit 63 set) always yields
to a fixed-address one with the same other fields.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Name"]

_FIELDS = (  # (field, first bit, width)
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
    ("arbitrary_address_capable", 63, 1),
)


@dataclass(frozen=True)
class Name:
    """A J1939-81 NAME by its fields; ``value`` is the 64-bit number, ``to_bytes`` the frame data."""

    arbitrary_address_capable: bool
    industry_group: int
    vehicle_system_instance: int
    vehicle_system: int
    function: int
    function_instance: int
    ecu_instance: int
    manufacturer_code: int
    identity_number: int

    def __post_init__(self) -> None:
        for field, _bit, width in _FIELDS:
            v = int(getattr(self, field))
            if not 0 <= v < (1 << width):
                raise ValueError(f"NAME {field} = {v} does not fit in {width} bits (0..{(1 << width) - 1})")

    @property
    def value(self) -> int:
        """The NAME as a 64-bit unsigned integer (the reserved bit 48 is 0)."""
        v = 0
        for field, bit, _width in _FIELDS:
            v |= int(getattr(self, field)) << bit
        return v

    def to_bytes(self) -> bytes:
        """The 8 data bytes of Address Claimed (little-endian)."""
        return self.value.to_bytes(8, "little")

    @classmethod
    def from_value(cls, value: int) -> "Name":
        """The fields of a 64-bit NAME (the reserved bit is ignored)."""
        if not 0 <= value < 1 << 64:
            raise ValueError(f"a NAME is 64 bits, not {value}")
        kw = {field: (value >> bit) & ((1 << width) - 1) for field, bit, width in _FIELDS}
        kw["arbitrary_address_capable"] = bool(kw["arbitrary_address_capable"])
        return cls(**kw)

    @classmethod
    def from_bytes(cls, data: bytes) -> "Name":
        """The NAME carried in the 8 data bytes of Address Claimed."""
        if len(data) != 8:
            raise ValueError(f"a NAME is 8 bytes, not {len(data)}")
        return cls.from_value(int.from_bytes(data, "little"))

    def outranks(self, other: "Name | int") -> bool:
        """True when this NAME wins an address contention against ``other`` (lower value wins)."""
        o = other.value if isinstance(other, Name) else int(other)
        return self.value < o

    def __str__(self) -> str:
        return f"0x{self.value:016X}"
