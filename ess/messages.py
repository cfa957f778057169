"""The CAN message codec both the plant and the supervisor import.

The DBC file (``dbc/ess.dbc``) is the single source of truth: it is loaded once
with cantools (``strict=True``) and every frame is packed and unpacked from its
signal definitions - start bit, length, sign, scale, offset, minimum, maximum.
No byte is packed by hand anywhere else.  Because cantools' own encode/decode
is slow for a control loop, :class:`MessageCodec` precompiles each
message's Intel-order signals into shift/mask tuples taken from the cantools
objects; ``tests/ess/test_messages.py`` checks it against cantools bit for bit.

Protection (messages that have ``Crc`` and ``Counter`` signals): a 4-bit rolling
counter, +1 per transmission (:class:`Transmitter`), and the E2E CRC in byte 0
(:mod:`ess.e2e`).  The receive path that checks both is :mod:`ess.receive`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import can
import cantools

from ess import paths
from ess.errors import UserError, describe_os_error
from ess.e2e import compile_e2e_crc, e2e_crc

CRC_SIGNAL = "Crc"
COUNTER_SIGNAL = "Counter"
#: The lockstep step counters (``PLANT_CRANK.PlantStep``, ``SUP_ENGINE_CMD.StepEcho``): they
#: change in every frame by design, so the decoders' memory of the last payload leaves them out
#: (as it leaves out Crc and Counter) and remembers the rest of the frame.
STEP_SIGNALS = ("PlantStep", "StepEcho")
VOLATILE_SIGNALS = frozenset((CRC_SIGNAL, COUNTER_SIGNAL, *STEP_SIGNALS))
_NEVER = object()  # equal to no value: the generated encoders' "nothing encoded yet"


class EncodeError(ValueError):
    """A value cannot be encoded: missing, unknown, or outside the DBC range."""


class DbcError(UserError, ValueError):
    """The DBC file cannot be used: missing, unreadable, not a DBC, a layout the codec does not
    support, or without a message or signal the plant and the supervisor use (exit 2)."""


#: Every message the plant and the supervisor use, with its sender (the node whose
#: :class:`Transmitter` builds it) and every signal they encode or read by name.  A DBC given
#: through ``ESS_DBC`` or ``--dbc`` must hold each (it may hold more); ``tests/ess/test_dbc.py``
#: checks this table against ``dbc/ess.dbc`` and the nodes' own message lists.
REQUIRED_MESSAGES: Mapping[str, tuple[str, tuple[str, ...]]] = {
    "PLANT_CRANK": ("PLANT", ("Crc", "Counter", "CrankSync", "CrankAngle", "EngineSpeedHr", "PlantStep")),
    "PLANT_ELEC": ("PLANT", ("Crc", "Counter", "SolenoidFb", "PinionEngaged", "WatchdogTripped", "StarterCurrent",
                             "BatteryVoltage", "BatteryCurrent", "StarterSpeed")),
    "PLANT_OPERATOR": ("PLANT", ("Crc", "Counter", "LockLever", "SeatSwitch", "KeySwitch", "JoyLeftX", "JoyLeftY",
                                 "JoyRightX", "JoyRightY", "TravelLeft", "TravelRight")),
    "PLANT_MACHINE": ("PLANT", ("Crc", "Counter", "HydraulicDemand", "AlternatorCurrent", "AmbientTemp",
                                "CmdFramesRejected", "DeadlineMisses")),
    "SUP_ENGINE_CMD": ("SUPERVISOR", ("Crc", "Counter", "SolenoidCmd", "StarterMode", "InjectionEnable",
                                      "StarterTorqueCmd", "FuelMassCmd", "StepEcho")),
    "SUP_ESS_STATUS": ("SUPERVISOR", ("Crc", "Counter", "EssState", "InhOperatorActive", "InhNeutralDelay",
                                      "InhNotAtIdle", "InhEngineOnTimeShort", "InhSocLow", "InhBatteryVoltageLow",
                                      "InhCoolantCold", "InhCoolantHot", "InhHydraulicDemand", "InhStarterProtection",
                                      "InhStopsPerHourCap", "InhInputStale", "InhInputInvalid", "InhFault",
                                      "InhEssDisabled", "InhKeyNotRun", "RestartReason", "SocEstimate", "StopCount",
                                      "EssEnabled", "StarterPermitted", "InputsStale", "StartPhase")),
    "EEC1": ("PLANT", ("EngTorqueMode", "DriverDemandTorque", "ActualEngTorque", "EngineSpeed", "SrcAddrCtrlDev",
                       "EngStarterMode", "EngDemandTorque")),
    "LFE1": ("PLANT", ("FuelRate",)),
    "ET1": ("PLANT", ("EngCoolantTemp",)),
    "VEP1": ("PLANT", ("NetBatteryCurrent", "AlternatorCurrentJ", "ChargingSysPotential", "BatteryPotential")),
}


@dataclass(frozen=True)
class SignalDef:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    is_int: bool  # scale and offset are integers: decode returns int
    choices: Mapping[int, str] | None
    unit: str
    comment: str
    # derived (filled by __post_init__): raw mask and range, accepted physical range
    mask: int = 0
    raw_lo: int = 0
    raw_hi: int = 0
    enc_lo: float = 0.0
    enc_hi: float = 0.0

    def __post_init__(self) -> None:
        mask = (1 << self.length) - 1
        object.__setattr__(self, "mask", mask)
        lo, hi = (-(1 << (self.length - 1)), (1 << (self.length - 1)) - 1) if self.signed else (0, mask)
        object.__setattr__(self, "raw_lo", lo)
        object.__setattr__(self, "raw_hi", hi)
        # half an LSB of tolerance: the range ends are often not on the raw grid
        object.__setattr__(self, "enc_lo", self.minimum - 0.5 * self.scale)
        object.__setattr__(self, "enc_hi", self.maximum + 0.5 * self.scale)


@dataclass(frozen=True)
class MessageDef:
    name: str
    frame_id: int
    dlc: int
    sender: str
    cycle_time_s: float
    protected: bool
    signals: tuple[SignalDef, ...]
    comment: str

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)


class MessageCodec:
    """Precompiled encode/decode of every DBC message (Intel byte order only)."""

    def __init__(self, db: cantools.database.can.Database) -> None:
        self.db = db
        self.by_name: dict[str, MessageDef] = {}
        self.by_id: dict[int, MessageDef] = {}
        for m in db.messages:
            if not m.is_extended_frame:
                raise DbcError(f"message {m.name}: only 29-bit (J1939) identifiers are used")
            sigs = []
            for s in m.signals:
                if s.byte_order != "little_endian":
                    raise DbcError(f"signal {m.name}.{s.name}: big-endian (Motorola) byte order; only Intel (little-endian, @1) is supported")
                if s.minimum is None or s.maximum is None:
                    raise DbcError(f"signal {m.name}.{s.name}: needs a [min|max] range (plausibility)")
                choices = {int(k): str(v) for k, v in s.choices.items()} if s.choices else None
                scale, offset = s.scale, s.offset
                sigs.append(
                    SignalDef(
                        name=s.name,
                        start=s.start,
                        length=s.length,
                        signed=s.is_signed,
                        scale=scale,
                        offset=offset,
                        minimum=float(s.minimum),
                        maximum=float(s.maximum),
                        is_int=float(scale).is_integer() and float(offset).is_integer(),
                        choices=choices,
                        unit=s.unit or "",
                        comment=s.comment or "",
                    )
                )
            names = {s.name for s in sigs}
            protected = CRC_SIGNAL in names and COUNTER_SIGNAL in names
            if protected:
                crc = next(s for s in sigs if s.name == CRC_SIGNAL)
                if (crc.start, crc.length) != (0, 8):
                    raise DbcError(f"message {m.name}: Crc must be byte 0 (start bit 0, 8 bits)")
            md = MessageDef(
                name=m.name,
                frame_id=m.frame_id,
                dlc=m.length,
                sender=(m.senders or [""])[0],
                cycle_time_s=(m.cycle_time or 0) / 1000.0,
                protected=protected,
                signals=tuple(sigs),
                comment=m.comment or "",
            )
            self.by_name[md.name] = md
            self.by_id[md.frame_id] = md
        # the bits no signal covers are sent as 1 (J1939 "not available")
        self._fill: dict[str, int] = {}
        for md in self.by_name.values():
            used = 0
            for s in md.signals:
                used |= s.mask << s.start
            self._fill[md.name] = ((1 << (8 * md.dlc)) - 1) & ~used
        # encode plans: (name, start, mask, kind 0 value / 1 crc / 2 counter, SignalDef)
        self._enc: dict[str, tuple[MessageDef, tuple[tuple[str, int, int, int, SignalDef], ...]]] = {}
        for md in self.by_name.values():
            plan = []
            for sd in md.signals:
                kind = 0
                if md.protected and sd.name == CRC_SIGNAL:
                    kind = 1
                elif md.protected and sd.name == COUNTER_SIGNAL:
                    kind = 2
                plan.append((sd.name, sd.start, sd.mask, kind, sd))
            self._enc[md.name] = (md, tuple(plan))
        # decode plans: (name, start, mask, sign bit or 0, scale, offset, as int, may be "not available")
        self._dec: dict[str, tuple[tuple[str, int, int, int, float, float, bool, bool], ...]] = {
            md.name: tuple(
                (
                    sd.name,
                    sd.start,
                    sd.mask,
                    (1 << (sd.length - 1)) if sd.signed else 0,
                    sd.scale,
                    sd.offset,
                    sd.is_int,
                    sd.length >= 2,
                )
                for sd in md.signals
            )
            for md in self.by_name.values()
        }

        # straight-line fast paths, generated per message from the same plans (see _compile_*)
        self._crc_fast: dict[str, Callable[[int], int]] = {
            md.name: compile_e2e_crc(md.frame_id, md.dlc) for md in self.by_name.values() if md.protected
        }
        self._enc_fast: dict[str, Callable[..., bytes | None]] = {n: self._compile_encoder(n) for n in self.by_name}
        self._dec_fast: dict[str, Callable[[int], tuple[dict[str, float | int | None], str | None]]] = {
            n: self._compile_decoder(n) for n in self.by_name
        }

    # ------------------------------------------------------------------ generated fast paths
    def _compile_encoder(self, name: str) -> Callable[..., bytes | None]:
        """A function ``(values, counter) -> payload`` for message ``name``, or None for "take the
        general path" - any value that is not a plain in-range number (a choice name, None, NaN,
        out of range), a missing or extra signal, a missing counter.  The general path
        (:meth:`_encode_general`) then encodes or raises the error that names the problem, so the
        two can only differ in speed (tests/ess/test_messages.py checks them against each other).

        Generated as straight-line Python (one statement per signal, constants inlined): the
        control loop encodes two frames every control period, and a loop over the plan is
        several times slower than this.

        Each signal remembers the last value it encoded and that value's bits, as one tuple (one
        list slot, replaced whole: a thread that encodes the same message sees either the old or
        the new pair, never half of each).  A value equal to the remembered one (``==``: the
        same number, whatever its type, so the same float, the same raw value and the same
        range check) reuses the bits; most signals of a frame repeat from one frame to the next
        (the operator's controls, the ESS status flags, a stopped engine's readings)."""
        md, sigs = self._enc[name]
        lines = [f"def enc(values, counter):"]
        if md.protected:  # every signal must be given
            lines.append(f"    if len(values) != {sum(1 for t in sigs if t[3] == 0)}: return None")
            lines.append("    if counter is None: return None")
        else:  # a J1939 standard message: a signal not given is "not available" (all ones)
            lines.append("    given = 0")
        lines.append(f"    word = {self._fill[name]}")
        lines.append("    try:")
        slot = 0
        for sname, start, mask, kind, sd in sigs:
            if kind == 1:
                continue
            if kind == 2:
                lines.append(f"        word |= (counter & 0xF & {mask}) << {start}")
                continue
            ind = "        "
            if md.protected:
                lines.append(f"        v = values[{sname!r}]")
            else:
                lines.append(f"        v = values.get({sname!r}, _MISSING)")
                lines.append("        if v is _MISSING:")
                lines.append(f"            word |= {mask << start}")
                lines.append("        else:")
                lines.append("            given += 1")
                ind = "            "
            body = [
                f"m = _M[{slot}]",
                "if v == m[0]:",
                "    word |= m[1]",
            ]
            if sd.scale == 1 and sd.offset == 0:
                # an integer signal given an int (a step counter, a count, a state code): its raw
                # value is the int itself (float, round and the clamp are identities for the ints
                # of [lo, hi], which lie inside the raw range and the range check)
                lo = max(math.ceil(sd.enc_lo), sd.raw_lo)
                hi = min(math.floor(sd.enc_hi), sd.raw_hi)
                body += [
                    f"elif type(v) is int and {lo} <= v <= {hi}:",
                    f"    word |= (v & {mask}) << {start}",
                ]
            body += [
                "else:",
                "    f = float(v)",
                f"    if not ({sd.enc_lo!r} <= f <= {sd.enc_hi!r}): return None",
                f"    raw = round((f - {sd.offset!r}) / {sd.scale!r})",
                f"    raw = {sd.raw_lo} if raw < {sd.raw_lo} else {sd.raw_hi} if raw > {sd.raw_hi} else raw",
                f"    bits = (raw & {mask}) << {start}",
                f"    _M[{slot}] = (f, bits)",
                "    word |= bits",
            ]
            lines.extend(ind + b for b in body)
            slot += 1
        lines.append("    except (KeyError, TypeError, ValueError):")
        lines.append("        return None")
        if not md.protected:
            lines.append("    if given != len(values): return None  # an unknown signal: the general path names it")
        if md.protected:
            lines.append("    word |= _crc(word)  # byte 0 (no other signal there)")
        lines.append(f"    return word.to_bytes({md.dlc}, 'little')")
        ns: dict[str, Any] = {"_crc": self._crc_fast.get(name), "_M": [(_NEVER, 0)] * slot, "_MISSING": _NEVER}
        exec("\n".join(lines), ns)  # noqa: S102 - generated from the DBC plans above, no outside text
        return ns["enc"]

    def _compile_decoder(self, name: str) -> Callable[[int], tuple[dict[str, float | int | None], str | None]]:
        """A function ``(payload word) -> (physical values, first implausible signal or None)``
        for message ``name``: the loops of :meth:`decode_raw` and :meth:`implausible_signal`
        unrolled, constants inlined (same results; tests/ess/test_messages.py).

        It remembers its last payload with the bits of its volatile signals masked out (``Crc``
        and ``Counter`` of a protected message, the step counters of :data:`STEP_SIGNALS`), and
        that payload's values and verdict (one tuple in one slot, replaced whole).  A payload
        equal to it there - the same bits, so the same values and the same range checks - gets a
        copy of those values with its own volatile signals decoded and checked as always (when
        one of them is out of its DBC range the whole payload is decoded afresh).  The status and
        operator frames repeat their content most of the time (only the counter and the CRC
        move); the caller keeps the returned dict, never the remembered one."""
        md = self.by_name[name]
        na_ok = not md.protected
        volatile = tuple(sd.name for sd in md.signals if sd.name in VOLATILE_SIGNALS and (md.protected or sd.name in STEP_SIGNALS))
        keep = (1 << (8 * md.dlc)) - 1
        for sd in md.signals:
            if sd.name in volatile:
                keep &= ~(sd.mask << sd.start)

        def body(sname: str, start: int, mask: int, signed_bit: int, scale: float, offset: float, as_int: bool, sd: SignalDef, bad: str) -> list[str]:
            b = []
            if signed_bit:
                b.append(f"raw -= {signed_bit << 1} if raw & {signed_bit} else 0")
            conv = f"raw * {scale!r} + {offset!r}"
            b.append(f"v = int({conv})" if as_int else f"v = {conv}")
            b.append(f"out[{sname!r}] = v")
            b.append(f"if {bad} is None and not ({sd.enc_lo!r} <= v <= {sd.enc_hi!r}): {bad} = {sname!r}")
            return b

        lines = ["def dec(word):", f"    key = word & {keep}", "    m = _M[0]"]
        if volatile:  # (an unprotected message without step counters has none: the whole payload is the key)
            lines.append("    if key == m[0]:")
            lines.append("        out = m[1].copy()")
            lines.append("        vbad = None")
            for (sname, start, mask, signed_bit, scale, offset, as_int, na), sd in zip(self._dec[name], md.signals):
                if sname in volatile:
                    lines.append(f"        raw = (word >> {start}) & {mask}")
                    b = body(sname, start, mask, signed_bit, scale, offset, as_int, sd, "vbad")
                    if na and na_ok:
                        lines.append(f"        if raw == {mask}:")
                        lines.append(f"            out[{sname!r}] = None")
                        lines.append("        else:")
                        lines.extend("            " + x for x in b)
                    else:
                        lines.extend("        " + x for x in b)
            lines.append("        if vbad is None:")
            lines.append("            return out, m[2]")
        else:
            lines.append("    if key == m[0]:")
            lines.append("        return m[1].copy(), m[2]")
        lines += ["    out = {}", "    bad = None"]
        for (sname, start, mask, signed_bit, scale, offset, as_int, na), sd in zip(self._dec[name], md.signals):
            lines.append(f"    raw = (word >> {start}) & {mask}")
            b = body(sname, start, mask, signed_bit, scale, offset, as_int, sd, "bad")
            if na and na_ok:
                lines.append(f"    if raw == {mask}:")
                lines.append(f"        out[{sname!r}] = None")
                lines.append("    else:")
                lines.extend("        " + x for x in b)
            else:
                lines.extend("    " + x for x in b)
        lines.append("    _M[0] = (key, out.copy(), bad)")
        lines.append("    return out, bad")
        ns: dict[str, Any] = {"_M": [(None, {}, None)]}
        exec("\n".join(lines), ns)  # noqa: S102 - generated from the DBC plans above, no outside text
        return ns["dec"]

    # ------------------------------------------------------------------ encode
    def signal_range(self, message: str, signal: str) -> tuple[float, float]:
        """The DBC's ``[min, max]`` of one signal: the one source of transmit saturation and receive range."""
        md = self.by_name[message]
        for s in md.signals:
            if s.name == signal:
                return s.minimum, s.maximum
        raise KeyError(f"{message} has no signal {signal!r}")

    def encode(self, name: str, values: Mapping[str, Any], counter: int | None = None) -> bytes:
        """Pack physical ``values`` of message ``name`` into its payload.

        For a protected message ``counter`` is required and ``Crc`` is computed;
        ``values`` must then not contain ``Crc`` or ``Counter``.  Every other
        signal of a protected message must be given; in a J1939 standard
        message a missing signal is sent as "not available" (all ones).

        Raises
        ------
        EncodeError
            Unknown message or signal, missing signal, or a value outside the
            DBC's [min, max] - values are never clamped.
        """
        fast = self._enc_fast.get(name)
        if fast is not None:
            data = fast(values, counter)
            if data is not None:
                return data
        return self._encode_general(name, values, counter)

    def _encode_general(self, name: str, values: Mapping[str, Any], counter: int | None = None) -> bytes:
        """:meth:`encode` through the plan, with every check and error message."""
        plan = self._enc.get(name)
        if plan is None:
            raise EncodeError(f"unknown message {name!r}")
        md, sigs = plan
        word = self._fill[name]
        n_given = 0
        for sname, start, mask, kind, s in sigs:
            if kind == 1:  # Crc: computed below
                continue
            if kind == 2:  # Counter
                if counter is None:
                    raise EncodeError(f"{name}: counter required for a protected message")
                raw = counter & 0xF
            elif sname in values:
                raw = self._to_raw(md, s, values[sname])
                n_given += 1
            elif md.protected:
                raise EncodeError(f"{name}: missing signal {sname}")
            else:
                raw = mask  # not available
            word |= (raw & mask) << start
        if n_given != len(values):
            extra = set(values) - {t[0] for t in sigs if t[3] == 0} - {CRC_SIGNAL, COUNTER_SIGNAL}
            if extra:
                raise EncodeError(f"{name}: unknown signal(s) {', '.join(sorted(extra))}")
        data = bytearray(word.to_bytes(md.dlc, "little"))
        if md.protected:
            data[0] = e2e_crc(md.frame_id, data)
        return bytes(data)

    @staticmethod
    def _to_raw(md: MessageDef, s: SignalDef, value: Any) -> int:
        if isinstance(value, str):
            if not s.choices:
                raise EncodeError(f"{md.name}.{s.name}: {value!r} is not a number")
            inv = {v: k for k, v in s.choices.items()}
            if value not in inv:
                raise EncodeError(f"{md.name}.{s.name}: {value!r} is not one of {', '.join(inv)}")
            value = inv[value]
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise EncodeError(f"{md.name}.{s.name}: {value!r} is not a number") from None
        if not (s.enc_lo <= v <= s.enc_hi):  # also False for NaN
            raise EncodeError(f"{md.name}.{s.name}: {value!r} outside [{s.minimum}, {s.maximum}] {s.unit}".rstrip())
        raw = round((v - s.offset) / s.scale)
        # only the half-LSB rounding margin can land outside the raw range
        return s.raw_lo if raw < s.raw_lo else s.raw_hi if raw > s.raw_hi else raw

    # ------------------------------------------------------------------ decode
    def decode_raw(self, md: MessageDef, data: bytes | bytearray) -> dict[str, float | int | None]:
        """Unpack ``data`` into physical values without any plausibility check.

        In a J1939 standard message (unprotected) a signal of two or more bits
        whose raw value is all ones is "not available" and decodes as None.
        """
        return self._dec_fast[md.name](int.from_bytes(data[: md.dlc], "little"))[0]

    def decode_checked(self, md: MessageDef, data: bytes | bytearray) -> tuple[dict[str, float | int | None], str | None]:
        """:meth:`decode_raw` and :meth:`implausible_signal` in one pass: (values, first signal
        outside its DBC [min, max] or None)."""
        return self._dec_fast[md.name](int.from_bytes(data[: md.dlc], "little"))

    def _decode_general(self, md: MessageDef, data: bytes | bytearray) -> dict[str, float | int | None]:
        """:meth:`decode_raw` through the plan (the reference of the generated decoder)."""
        word = int.from_bytes(data[: md.dlc], "little")
        out: dict[str, float | int | None] = {}
        na_ok = not md.protected
        for sname, start, mask, signed_bit, scale, offset, as_int, na in self._dec[md.name]:
            raw = (word >> start) & mask
            if na and na_ok and raw == mask:
                out[sname] = None
                continue
            if signed_bit and raw & signed_bit:
                raw -= signed_bit << 1
            v = raw * scale + offset
            out[sname] = int(v) if as_int else v
        return out

    def implausible_signal(self, md: MessageDef, values: Mapping[str, float | int]) -> str | None:
        """Name of the first signal outside its DBC [min, max], or None."""
        for s in md.signals:
            v = values[s.name]
            if v is None:  # J1939 not available
                continue
            if not (s.enc_lo <= v <= s.enc_hi):
                return s.name
        return None

    def check_crc(self, md: MessageDef, data: bytes | bytearray) -> bool:
        return not md.protected or data[0] == e2e_crc(md.frame_id, data)

    def check_and_decode(self, md: MessageDef, data: bytes | bytearray) -> tuple[dict[str, float | int | None], str | None] | None:
        """:meth:`check_crc` then :meth:`decode_checked` on a payload of the message's DLC, with
        the payload read as an int once: None for a bad CRC, else (values, first implausible signal)."""
        word = int.from_bytes(data, "little")
        crc = self._crc_fast.get(md.name)
        if crc is not None and (word & 0xFF) != crc(word):
            return None
        return self._dec_fast[md.name](word)


def _one_line(text: str, limit: int = 160) -> str:
    """A parser's message as one printable line (a binary file's bytes escaped, long text cut)."""
    flat = " ".join(text.split())
    flat = "".join(c if c.isprintable() and ord(c) < 0x7F else f"\\x{ord(c) & 0xFF:02x}" for c in flat)
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def check_required(codec: MessageCodec, required: Mapping[str, tuple[str, tuple[str, ...]]] = REQUIRED_MESSAGES) -> None:
    """Raise :class:`DbcError` unless ``codec`` holds every required message (with its sender)
    and signal; the message names the first one missing."""
    for name, (sender, signals) in required.items():
        md = codec.by_name.get(name)
        if md is None:
            raise DbcError(f"no message {name} (the plant and the supervisor need: {', '.join(required)})")
        if md.sender != sender:
            raise DbcError(f"message {name} is sent by {md.sender or '(no node)'}; the project sends it from {sender}")
        have = set(md.signal_names)
        missing = [s for s in signals if s not in have]
        if missing:
            raise DbcError(f"message {name} lacks signal(s) {', '.join(missing)} (needed: {', '.join(signals)})")


@lru_cache(maxsize=4)
def _load(path: str, require: bool) -> MessageCodec:
    try:
        with open(path, "rb") as fh:  # the file itself first: cantools' errors do not say what is wrong with it
            fh.read(1)
        db = cantools.database.load_file(path, strict=True, database_format="dbc")
        codec = MessageCodec(db)
        if require:
            check_required(codec)
    except OSError as exc:
        raise DbcError(describe_os_error(path, exc) + " (a DBC file is needed here)") from None
    except DbcError as exc:
        raise DbcError(f"{path}: {exc}") from None
    except (cantools.database.errors.Error, UnicodeDecodeError, ValueError) as exc:
        raise DbcError(f"{path}: not a usable DBC file (parsed strictly): {_one_line(str(exc))}") from None
    return codec


def load_codec(path: str | Path | None = None, *, require: bool = True) -> MessageCodec:
    """The codec of a DBC file (default: the project's, or ``ESS_DBC``), loaded once per path.

    The file is parsed strictly; a layout the codec does not support, or (with ``require``) a
    missing message or signal of :data:`REQUIRED_MESSAGES`, is a :class:`DbcError` naming the
    file and the message/signal."""
    if path is None and os.environ.get("ESS_DBC") == "":
        raise DbcError("ESS_DBC is set but empty: give the path of a DBC file, or unset it for the project's dbc/ess.dbc")
    return _load(str(path or paths.dbc_path()), require)


# --------------------------------------------------------------------------- send side

_Message = can.Message


def _message_slow(frame_id: int, data: bytes, timestamp: float) -> can.Message:
    return _Message(arbitration_id=frame_id, is_extended_id=True, data=data, timestamp=timestamp)


def _message_fast(frame_id: int, data: bytes, timestamp: float) -> can.Message:
    """The :class:`can.Message` ``_message_slow`` makes, with its attributes set directly
    (python-can's keyword ``__init__`` of 13 parameters was a tenth of a frame's cost)."""
    m = object.__new__(_Message)
    m.timestamp = timestamp
    m.arbitration_id = frame_id
    m.is_extended_id = True
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    m.data = bytearray(data)
    m.dlc = len(data)
    return m


def _same_message(a: can.Message, b: can.Message) -> bool:
    slots = [n for n in getattr(_Message, "__slots__", ()) if n != "__weakref__"]
    return bool(slots) and all(type(getattr(a, n)) is type(getattr(b, n)) and getattr(a, n) == getattr(b, n) for n in slots)


def _message_builder() -> Callable[[int, bytes, float], can.Message]:
    """``_message_fast`` when it builds exactly what python-can's constructor builds (every
    slot, same value and type: checked once at import, so another python-can falls back to
    the constructor), else the constructor."""
    try:
        probe = (0x18FF0027, bytes(range(8)), 1.5)
        if _same_message(_message_fast(*probe), _message_slow(*probe)):
            return _message_fast
    except (AttributeError, TypeError):  # pragma: no cover - a python-can without these slots
        pass
    return _message_slow  # pragma: no cover - depends on the python-can version


new_message = _message_builder()


class Transmitter:
    """Builds :class:`can.Message` frames for one node, keeping its rolling counters."""

    def __init__(self, codec: MessageCodec, node: str | None = None) -> None:
        self.codec = codec
        self.node = node
        self._counters: dict[str, int] = {}
        # messages this node may send (known, its own): their definition and generated encoder
        self._checked: dict[str, tuple[MessageDef, Callable[..., bytes | None]]] = {}

    def frame(self, name: str, values: Mapping[str, Any], timestamp: float = 0.0) -> can.Message:
        checked = self._checked.get(name)
        if checked is None:
            md = self.codec.by_name.get(name)
            if md is None:
                raise EncodeError(f"unknown message {name!r}")
            if self.node is not None and md.sender != self.node:
                raise EncodeError(f"{name} is transmitted by {md.sender}, not {self.node}")
            checked = self._checked[name] = (md, self.codec._enc_fast[name])
        md, fast = checked
        ctr = None
        if md.protected:
            ctr = (self._counters.get(name, -1) + 1) & 0xF
        data = fast(values, ctr)  # what MessageCodec.encode does, without its look-up
        if data is None:
            data = self.codec._encode_general(name, values, ctr)
        if ctr is not None:
            self._counters[name] = ctr
        return new_message(md.frame_id, data, timestamp)
