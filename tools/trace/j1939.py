"""J1939 for the trace tools: messages matched by PGN, senders by their address claims, TP sessions
reassembled and watched, DM1/DM2, claims, requests and acknowledgements decoded (issue 18 item 4).

* **Matching (J1939-21 identifiers).** A frame's 29-bit identifier is priority, PGN (with the
  destination for a PDU1 PGN) and source address (:func:`ess.j1939.ids.parse_id`).  A DBC message
  with a standard PGN (EEC1, ET1, LFE1, VEP1, ...) decodes from any source address, whatever its
  priority.  A proprietary PGN (J1939-21 Proprietary A 0xEF00 and B 0xFF00..0xFFFF) means what the
  DBC says only from its DBC sender node: that node's NAME (``config/j1939.toml``) is followed
  through the trace's Address Claimed frames (PGN 60928) - moves and Cannot Claim included - and
  until that NAME is seen claiming, the DBC's nominal source address stands (unless another NAME
  claimed it).  The E2E CRC of a protected message keeps the DBC's nominal identifier as its data
  ID, whatever source address the frame carries (:attr:`Match.data_id`).
* **Address claims** (:class:`AddressBook`): NAME -> address as J1939-81 resolves a contention
  (the lower NAME keeps the address); a contention whose loser neither claims another address nor
  sends Cannot Claim within the claim wait (250 ms) is two NAMEs on one address.
* **Transport** (:class:`TpWatch`): :class:`ess.j1939.tp.TpReceiver` watching (no address of its
  own) reassembles BAM and CMDT; a wrong-sequence packet ends the session and its data is dropped,
  never stitched in.  Around it, for traces: the T4 hold timeout (J1939-21: 1050 ms after a CTS
  hold, the receiver knows only T1-T3), the BAM packet spacing (J1939-21: 50..200 ms between the
  frames of a BAM), the remaining packets of a dropped session counted as that one fault (not as
  one "unexpected packet" each), a trace that starts inside a session, and a "missing" packet that
  turns up later named out of sequence.

Pure: frames, times and frame numbers in; findings and text out.  Nothing reads a clock.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from ess.j1939.dtc import decode_dm
from ess.j1939.ids import (
    GLOBAL, NULL, PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_CI, PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, PGN_REQUEST, PGN_SOFT,
    PGN_TP_CM, PGN_TP_DT, parse_id,
)
from ess.j1939.name import Name
from ess.j1939.params import STANDARD_SPNS, J1939Params, load_j1939
from ess.j1939.tp import CM_ABORT, CM_BAM, CM_CTS, CM_EOMA, CM_RTS, TpDrop, TpMessage, TpReceiver, TpTimes
from ess.messages import MessageCodec, MessageDef
from tools.trace.io import DATA, Frame

__all__ = [
    "PGN_LABELS", "J1939_PGNS", "T4_S", "BAM_SPACING_MIN_S", "BAM_SPACING_MAX_S", "is_proprietary",
    "Finding", "Project", "AddressBook", "Match", "Resolver", "TpWatch", "describe", "describe_message", "dbc_frames",
]

#: Names of the J1939 PGNs the trace tools decode themselves (not DBC messages).
PGN_LABELS = {
    PGN_REQUEST: "Request", PGN_ACK: "Acknowledgement", PGN_ADDRESS_CLAIMED: "AddressClaimed",
    PGN_TP_CM: "TP.CM", PGN_TP_DT: "TP.DT", PGN_SOFT: "SOFT", PGN_CI: "CI",
    PGN_DM1: "DM1", PGN_DM2: "DM2", PGN_DM3: "DM3", PGN_DM11: "DM11",
}
J1939_PGNS = frozenset(PGN_LABELS)

T4_S = 1.05  #: J1939-21 T4: after a CTS hold (0 packets), the sender waits at most 1050 ms for the next CTS
BAM_SPACING_MIN_S = 0.05  #: J1939-21: 50..200 ms between the packets of a BAM
BAM_SPACING_MAX_S = 0.2
_ACK_CONTROL = {0: "ACK", 1: "NACK", 2: "AccessDenied", 3: "CannotRespond"}


def is_proprietary(pgn: int) -> bool:
    """J1939-21 Proprietary A (PGN 0xEF00, data page 0 or 1) or Proprietary B (0xFF00..0xFFFF)."""
    return (pgn & 0xFFFF) == 0xEF00 or (pgn & 0xFF00) == 0xFF00


def pgn_text(pgn: int) -> str:
    """``65226(DM1)`` or ``61444`` for a PGN without a label here."""
    label = PGN_LABELS.get(pgn)
    return f"{pgn}({label})" if label else str(pgn)


@dataclass
class Finding:
    """A J1939 fault the checker counts: kind (``check.KINDS``), where (sender or address), when, which frame."""

    kind: str
    where: str
    timestamp: float
    frame: int | None
    detail: str
    count: int = 1


class Project:
    """What the trace tools know of the project's nodes: NAMEs, DBC senders and their nominal
    source addresses, the DTC tables (``config/j1939.toml`` and the DBC)."""

    def __init__(self, codec: MessageCodec, params: J1939Params | None = None) -> None:
        p = params or load_j1939()
        self.params = p
        self.node_of_name: dict[int, str] = {p.plant.name.name().value: "PLANT", p.supervisor.name.name().value: "SUPERVISOR"}
        self.name_of_node: dict[str, int] = {v: k for k, v in self.node_of_name.items()}
        self.dtc_names: dict[str, dict[tuple[int, int], str]] = {
            "PLANT": {(d.spn, d.fmi): d.name for d in p.dtc_table("plant").values()},
            "SUPERVISOR": {(d.spn, d.fmi): d.name for d in p.dtc_table("supervisor").values()},
        }
        self.nominal: dict[str, int] = {}  # DBC node -> its source address in the DBC identifiers
        self.by_pgn: dict[int, list[MessageDef]] = {}
        for md in codec.by_id.values():
            self.by_pgn.setdefault(parse_id(md.frame_id).pgn, []).append(md)
            self.nominal.setdefault(md.sender, md.frame_id & 0xFF)
        t = p.timing
        self.times = TpTimes(t.tp_t1_ms / 1e3, t.tp_t2_ms / 1e3, t.tp_t3_ms / 1e3, t.bam_packet_spacing_ms / 1e3)
        self.claim_wait_s = t.address_claim_wait_ms / 1e3

    def dtc_name(self, node: str | None, spn: int, fmi: int) -> str | None:
        """The DTC table's name of SPN/FMI for a project node; for another sender only a standard SPN's name."""
        if node in self.dtc_names:
            return self.dtc_names[node].get((spn, fmi))
        std = STANDARD_SPNS.get(spn)
        return f"SPN {spn}: {std}" if std else None


class AddressBook:
    """Address claims seen in a trace: who holds which address now (module text)."""

    def __init__(self, project: Project) -> None:
        self.project = project
        self.owner: dict[int, int] = {}  # address -> NAME value
        self.address_of: dict[int, int | None] = {}  # NAME value -> address it claimed last (None: Cannot Claim)
        self.claims = 0
        self.version = 0  # goes up at every change: caches keyed on addresses are stale then
        self._contests: list[tuple[int, int, int, float, float, int | None]] = []  # address, winner, loser, deadline, t, frame
        self.findings: list[Finding] = []
        self.history: list[tuple[float, int, str]] = []  # (t, address or 254, NAME/node) of every claim

    @property
    def active(self) -> bool:
        """At least one address claim was seen: a frame from an unclaimed address is a fault."""
        return self.claims > 0

    def who(self, name: int) -> str:
        node = self.project.node_of_name.get(name)
        return node if node else f"NAME 0x{name:016X}"

    def sender(self, sa: int) -> tuple[int | None, str | None]:
        """(NAME, node or None) holding ``sa`` now; with no claims in the trace, the DBC node whose
        nominal address it is."""
        name = self.owner.get(sa)
        if name is not None:
            return name, self.project.node_of_name.get(name)
        for node, addr in self.project.nominal.items():
            nv = self.project.name_of_node.get(node)
            if addr == sa and (nv is None or nv not in self.address_of):
                return None, node
        return None, None

    def label(self, sa: int) -> str:
        """``sa=39(SUPERVISOR)``, ``sa=3(NAME 0x...)``, ``sa=77``."""
        name, node = self.sender(sa)
        if node:
            return f"sa={sa}({node})"
        if name is not None:
            return f"sa={sa}(NAME 0x{name:016X})"
        return f"sa={sa}"

    def node_address(self, node: str) -> int | None:
        """Where a DBC sender node is now: its NAME's claimed address, else its nominal one (unless another NAME holds it)."""
        nv = self.project.name_of_node.get(node)
        if nv is not None and nv in self.address_of:
            return self.address_of[nv]
        nominal = self.project.nominal.get(node)
        if nominal is None:
            return None
        holder = self.owner.get(nominal)
        return nominal if holder is None or holder == nv else None

    def on_claim(self, sa: int, data: bytes, t: float, frame: int | None) -> None:
        """Take an Address Claimed (or Cannot Claim, from 254) frame."""
        if len(data) != 8 or sa == GLOBAL:
            self.findings.append(Finding("j1939_malformed", f"sa={sa}", t, frame, f"Address Claimed of {len(data)} bytes from address {sa} (8 bytes from 0..254)"))
            return
        self.poll(t)
        name = int.from_bytes(data, "little")
        self.claims += 1
        self.version += 1
        who = self.who(name)
        old = self.address_of.get(name)
        if old is not None and old != sa and self.owner.get(old) == name:
            del self.owner[old]  # moved (or gave up): the old address is free
        self._contests = [c for c in self._contests if c[2] != name or c[0] == sa]  # the loser yielded
        self.history.append((t, sa, who))
        if sa == NULL:
            self.address_of[name] = None
            self.findings.append(Finding("cannot_claim", who, t, frame, f"{who} sent Cannot Claim" + (f" (it held address {old})" if old is not None else "")))
            return
        self.address_of[name] = sa
        holder = self.owner.get(sa)
        if holder is None or holder == name:
            self.owner[sa] = name
            return
        winner, loser = min(holder, name), max(holder, name)
        self.owner[sa] = winner
        self._contests.append((sa, winner, loser, t + self.project.claim_wait_s, t, frame))

    def poll(self, now: float) -> None:
        """Contentions whose loser did not yield within the claim wait become findings."""
        keep = []
        for c in self._contests:
            sa, winner, loser, deadline, t, frame = c
            if self.address_of.get(loser) != sa or self.owner.get(sa) != winner:
                continue  # resolved
            if now > deadline:
                self.findings.append(Finding(
                    "address_conflict", f"address {sa}", t, frame,
                    f"{self.who(winner)} and {self.who(loser)} both claim address {sa}; {self.who(loser)} has the lower priority "
                    f"and neither claimed another address nor sent Cannot Claim within {self.project.claim_wait_s * 1e3:.0f} ms",
                ))
            else:
                keep.append(c)
        self._contests = keep

    def summary(self) -> dict[str, Any]:
        return {
            "claims": self.claims,
            "addresses": {str(a): self.who(n) for a, n in sorted(self.owner.items())},
            "cannot_claim": sorted(self.who(n) for n, a in self.address_of.items() if a is None),
        }


@dataclass(frozen=True)
class Match:
    """A frame matched to a DBC message: the message, the key of its sender's statistics, the data ID."""

    md: MessageDef
    key: str  # md.name, or "EEC1@3" for a standard PGN from another address than the DBC's
    data_id: int  # the nominal (DBC) identifier: the E2E CRC's data ID


class Resolver:
    """Frame identifier -> DBC message by PGN and sender (module text); cached per identifier until
    the address book changes."""

    def __init__(self, codec: MessageCodec, project: Project, book: AddressBook) -> None:
        self.codec = codec
        self.project = project
        self.book = book
        self._cache: dict[int, Match | None] = {}
        self._version = book.version

    def match(self, can_id: int) -> Match | None:
        if self._version != self.book.version:
            self._cache.clear()
            self._version = self.book.version
        try:
            return self._cache[can_id]
        except KeyError:
            pass
        m = self._match(can_id)
        if len(self._cache) < 65536:  # bounded: a bus full of foreign identifiers must not grow it
            self._cache[can_id] = m
        return m

    def _match(self, can_id: int) -> Match | None:
        jid = parse_id(can_id)
        for md in self.project.by_pgn.get(jid.pgn, ()):
            nominal_sa = md.frame_id & 0xFF
            if is_proprietary(jid.pgn):
                if self.book.node_address(md.sender) == jid.sa:
                    return Match(md, md.name, md.frame_id)
            else:
                return Match(md, md.name if jid.sa == nominal_sa else f"{md.name}@{jid.sa}", md.frame_id)
        return None

    def why_not(self, can_id: int) -> str:
        """Why a frame with a DBC message's PGN did not match (for the unknown-identifier detail)."""
        jid = parse_id(can_id)
        mds = self.project.by_pgn.get(jid.pgn)
        if not mds:
            return "an identifier not in the DBC"
        md = mds[0]
        at = self.book.node_address(md.sender)
        where = f"{md.sender} is at {at}" if at is not None else f"{md.sender} holds no address"
        return f"PGN {jid.pgn} is {md.name}'s (proprietary) but comes from address {jid.sa}; {where}"


# --------------------------------------------------------------------------- transport


@dataclass
class _Open:
    kind: str
    last_t: float
    frame: int | None


class TpWatch:
    """Reassembly of a trace's TP sessions and their faults (module text).

    :meth:`feed` takes every TP.CM/TP.DT frame; :attr:`messages` are the reassembled messages,
    :attr:`findings` the faults (``tp_<reason>`` and ``bam_spacing``).
    """

    def __init__(self, times: TpTimes, spacing_tolerance_s: float = 0.0, on_message: Callable[[TpMessage], None] | None = None) -> None:
        self.rx = TpReceiver(None, times)
        self.tolerance_s = spacing_tolerance_s
        self.on_message = on_message
        self.findings: list[Finding] = []
        self.completed: Counter[str] = Counter()
        self.drops: list[TpDrop] = []
        self.skipped_at_start = 0  # TP.DT of sessions announced before the trace began
        self._hold: set[tuple[int, int]] = set()  # CMDT sessions in a CTS hold (T4 runs)
        self._open: dict[tuple[int, int], _Open] = {}
        self._seen: set[tuple[int, int]] = set()  # (sa, da) that announced a session in this trace
        self._dropped: dict[tuple[int, int], tuple[int, Finding | None]] = {}  # key -> (next seq due when dropped, finding)

    def poll(self, now: float) -> list[TpDrop]:
        """Sessions whose timer ran out by ``now`` (the finding carries the deadline's time)."""
        if not self.rx.sessions:
            return []
        due = {}
        for key, s in self.rx.sessions.items():
            if key in self._hold and now > s.deadline:
                due[key] = ("T4", T4_S, s.deadline, s.next_seq - 1, s.packets)
            elif now > s.deadline:
                due[key] = (s.timer, {"T1": self.rx.times.t1_s, "T2": self.rx.times.t2_s, "T3": self.rx.times.t3_s}[s.timer], s.deadline, s.next_seq - 1, s.packets)
        if not due:
            return []
        _frames, events = self.rx.poll(now)
        out = []
        for e in events:
            key = (e.sa, e.da)
            timer, limit, deadline, got, n = due[key]
            o = self._open.pop(key, None)
            f = Finding("tp_timeout", _where(e), deadline, o.frame if o else None,
                        f"{_what(e)}: {timer} ({limit * 1e3:.0f} ms) ran out after packet {got} of {n}; the data is dropped")
            self.findings.append(f)
            self._hold.discard(key)
            self._dropped[key] = (got + 1, None)
            self.drops.append(e)
            out.append(e)
        return out

    def feed(self, can_id: int, data: bytes, now: float, frame: int | None) -> list[TpMessage | TpDrop]:
        """Take one TP.CM or TP.DT frame; what completed or was dropped (timeouts included)."""
        out: list[TpMessage | TpDrop] = list(self.poll(now))
        jid = parse_id(can_id)
        data = bytes(data)
        key = (jid.sa, jid.da)
        if jid.pgn == PGN_TP_DT:
            if key not in self.rx.sessions:
                if key in self._dropped:
                    self._late_packet(key, data, now)
                    return out  # the rest of a dropped session: part of that one fault
                if key not in self._seen:
                    self.skipped_at_start += 1  # announced before the trace began: not a fault of the bus
                    return out
            else:
                due_before = self.rx.sessions[key].next_seq
                o = self._open.get(key)
                if o is not None and o.kind == "bam":
                    self._spacing(key, o, now, frame, jid.sa)
        elif jid.pgn == PGN_TP_CM and len(data) == 8 and data[0] in (CM_BAM, CM_RTS):
            key = (jid.sa, GLOBAL) if data[0] == CM_BAM else key
            self._seen.add(key)
            self._dropped.pop(key, None)
        if jid.pgn != PGN_TP_DT or key not in self.rx.sessions:
            due_before = 0
        _frames, events = self.rx.feed(can_id, data, now)
        for e in events:
            out.append(e)
            if isinstance(e, TpMessage):
                self.completed[e.kind] += 1
                self._open.pop((e.sa, e.da), None)
                self._hold.discard((e.sa, e.da))
                if self.on_message is not None:
                    self.on_message(e)
                continue
            self.drops.append(e)
            k = (e.sa, e.da)
            o = self._open.pop(k, None)
            self._hold.discard(k)
            f = Finding(f"tp_{e.reason}", _where(e), now, frame, f"{_what(e)}: {e.detail}; the data is dropped, never stitched")
            self.findings.append(f)
            if e.reason in ("missing_packet", "out_of_sequence", "short_packet", "aborted"):
                # the rest of the dropped session is part of this fault; a packet named missing that turns up later was out of order
                self._dropped[k] = (due_before, f if e.reason == "missing_packet" and jid.pgn == PGN_TP_DT else None)
        if jid.pgn == PGN_TP_CM and len(data) == 8:
            ctrl = data[0]
            if ctrl in (CM_BAM, CM_RTS):
                k = (jid.sa, GLOBAL) if ctrl == CM_BAM else key
                if k in self.rx.sessions:
                    self._open[k] = _Open("bam" if ctrl == CM_BAM else "cmdt", now, frame)
            elif ctrl == CM_CTS:  # receiver (sa) to sender (da): the session is (da, sa)
                k = (jid.da, jid.sa)
                s = self.rx.sessions.get(k)
                if s is not None and data[1] == 0:
                    self._hold.add(k)
                    s.deadline = now + T4_S  # J1939-21 T4 (the receiver module watches a hold with T3)
                else:
                    self._hold.discard(k)
        return out

    def _spacing(self, key: tuple[int, int], o: _Open, now: float, frame: int | None, sa: int) -> None:
        gap = now - o.last_t
        o.last_t = now
        if gap < BAM_SPACING_MIN_S - self.tolerance_s or gap > BAM_SPACING_MAX_S + self.tolerance_s:
            s = self.rx.sessions[key]
            self.findings.append(Finding(
                "bam_spacing", f"sa={sa}", now, frame,
                f"BAM of PGN {pgn_text(s.pgn)}: packet {s.next_seq} {gap * 1e3:.1f} ms after the previous frame "
                f"(J1939-21: {BAM_SPACING_MIN_S * 1e3:.0f}..{BAM_SPACING_MAX_S * 1e3:.0f} ms)",
            ))

    def _late_packet(self, key: tuple[int, int], data: bytes, now: float) -> None:
        """A packet of a dropped session: if it is the one named missing, it came out of order."""
        due, f = self._dropped[key]
        if f is not None and data and data[0] == due:
            f.kind = "tp_out_of_sequence"
            f.detail += f"; packet {due} came later (at {now:.6f}): out of order, not lost"
            self._dropped[key] = (due, None)

    def open_sessions(self) -> list[str]:
        return [f"{s.kind} sa={s.sa} pgn={pgn_text(s.pgn)} packet {s.next_seq - 1} of {s.packets}" for s in self.rx.sessions.values()]

    def finish(self, end: float | None) -> None:
        """End of the trace: sessions whose timer ran out before the last frame are timeouts; the
        others were cut by the end of the recording (listed, not faults)."""
        if end is not None:
            self.poll(end)


def _where(e: TpDrop | TpMessage) -> str:
    return f"sa={e.sa}" + (f" da={e.da}" if e.da != GLOBAL else "")


def _what(e: TpDrop) -> str:
    return f"TP.{'BAM' if e.kind == 'bam' else 'CMDT' if e.kind == 'cmdt' else e.kind} of PGN {pgn_text(e.pgn)}"


# --------------------------------------------------------------------------- decode text


def _dm_text(data: bytes, project: Project, node: str | None) -> str:
    try:
        dm = decode_dm(data)
    except ValueError as exc:
        return f"{data.hex(' ').upper()} !bad_length({exc})"
    lamps = ",".join(sorted(dm.lamps)) or "off"
    parts = []
    for d in dm.dtcs:
        name = project.dtc_name(node, d.spn, d.fmi)
        parts.append(f"SPN={d.spn} FMI={d.fmi} OC={d.oc}" + (f' "{name}"' if name else ""))
    return f"lamps={lamps} dtcs={len(dm.dtcs)}" + (": " + "; ".join(parts) if parts else "")


def _fields(data: bytes) -> list[str]:
    return [f.decode("ascii", "replace") for f in data.split(b"*")[:-1]] if data.endswith(b"*") else [data.decode("ascii", "replace")]


def describe_message(pgn: int, sa: int, da: int, data: bytes, project: Project, book: AddressBook) -> str:
    """The text of a J1939 message's content (single frame or reassembled)."""
    node = book.sender(sa)[1]
    if pgn in (PGN_DM1, PGN_DM2):
        return _dm_text(data, project, node)
    if pgn == PGN_SOFT:
        if not data:
            return "!bad_length(0)"
        f = _fields(data[1:])
        return f"fields={data[0]} " + " ".join(f'"{x}"' for x in f)
    if pgn == PGN_CI:
        f = _fields(data)
        keys = ("make", "model", "serial", "unit")
        return " ".join(f'{k}="{v}"' for k, v in zip(keys, f, strict=False)) or data.hex(" ").upper()
    if pgn in (PGN_DM11, PGN_DM3):
        return ("clear active DTCs " if pgn == PGN_DM11 else "clear previously active DTCs ") + data.hex(" ").upper()
    return data.hex(" ").upper()


def describe(pgn: int, sa: int, da: int, data: bytes, project: Project, book: AddressBook) -> tuple[str, str]:
    """(label, text) of one J1939 frame of :data:`PGN_LABELS`."""
    who = book.label(sa)
    to = "" if da == GLOBAL else f" da={da}"
    label = PGN_LABELS[pgn]
    if pgn == PGN_ADDRESS_CLAIMED:
        if len(data) != 8:
            return label, f"{who} {data.hex(' ').upper()} !wrong_dlc({len(data)})"
        name = Name.from_bytes(data)
        node = project.node_of_name.get(name.value)
        label = "CannotClaim" if sa == NULL else label
        return label, (
            f"sa={sa} NAME=0x{name.value:016X}" + (f"({node})" if node else "")
            + f" aac={int(name.arbitrary_address_capable)} ig={name.industry_group} vsi={name.vehicle_system_instance}"
            f" vs={name.vehicle_system} func={name.function} fi={name.function_instance} ecu={name.ecu_instance}"
            f" mfr={name.manufacturer_code} id={name.identity_number}"
        )
    if pgn == PGN_REQUEST:
        if len(data) != 3:
            return label, f"{who}{to} {data.hex(' ').upper()} !wrong_dlc({len(data)})"
        return label, f"{who}{to} pgn={pgn_text(int.from_bytes(data, 'little'))}"
    if pgn == PGN_ACK:
        if len(data) != 8:
            return label, f"{who}{to} {data.hex(' ').upper()} !wrong_dlc({len(data)})"
        what = _ACK_CONTROL.get(data[0], f"control={data[0]}")
        return what, f"{who}{to} pgn={pgn_text(int.from_bytes(data[5:8], 'little'))} requester={data[4]}" + (f" group_function={data[1]}" if data[1] != 0xFF else "")
    if pgn == PGN_TP_CM:
        if len(data) != 8:
            return label, f"{who}{to} {data.hex(' ').upper()} !wrong_dlc({len(data)})"
        ctrl, p = data[0], pgn_text(int.from_bytes(data[5:8], "little"))
        size = data[1] | data[2] << 8
        if ctrl == CM_BAM:
            return "TP.CM_BAM", f"{who} pgn={p} size={size} packets={data[3]}"
        if ctrl == CM_RTS:
            return "TP.CM_RTS", f"{who}{to} pgn={p} size={size} packets={data[3]} max_per_cts={data[4]}"
        if ctrl == CM_CTS:
            return "TP.CM_CTS", f"{who}{to} pgn={p} packets={data[1]} next={data[2]}" + (" (hold)" if data[1] == 0 else "")
        if ctrl == CM_EOMA:
            return "TP.CM_EOMA", f"{who}{to} pgn={p} size={size} packets={data[3]}"
        if ctrl == CM_ABORT:
            return "TP.CM_ABORT", f"{who}{to} pgn={p} reason={data[1]}"
        return label, f"{who}{to} control={ctrl} {data.hex(' ').upper()}"
    if pgn == PGN_TP_DT:
        if not data:
            return label, f"{who}{to} !wrong_dlc(0)"
        return label, f"{who}{to} seq={data[0]} {data[1:].hex(' ').upper()}"
    if pgn in (PGN_DM1, PGN_DM2) and len(data) > 8:
        return label, f"{who}{to} {data.hex(' ').upper()} !wrong_dlc({len(data)})"
    return label, f"{who}{to} " + describe_message(pgn, sa, da, data, project, book)


@dataclass
class J1939Context:
    """The J1939 state a tool keeps over a trace: claims, the resolver, the TP watch."""

    codec: MessageCodec
    project: Project
    book: AddressBook = field(init=False)
    resolver: Resolver = field(init=False)
    tp: TpWatch = field(init=False)

    def __post_init__(self) -> None:
        self.book = AddressBook(self.project)
        self.resolver = Resolver(self.codec, self.project, self.book)
        self.tp = TpWatch(self.project.times)


def context(codec: MessageCodec, params: J1939Params | None = None) -> J1939Context:
    return J1939Context(codec, Project(codec, params))


def dbc_frames(frames: Iterable[Frame], codec: MessageCodec, ctx: J1939Context | None = None) -> Iterator[tuple[Frame, MessageDef]]:
    """The frames of DBC messages from their DBC sender, each with its message: matched by PGN,
    following the address claims (a proprietary message from where its node claimed, a standard
    PGN only from the DBC's address, so one series holds one sender) - for plot, export and the
    decode table.  The CRC of a protected message is the codec's (over the nominal identifier)."""
    j = ctx or context(codec)
    match = j.resolver.match
    for fr in frames:
        fid = fr[1]
        if not fr[2] or fr[3] != DATA:
            continue
        if (fid >> 16) & 0xFF == 0xEE:  # Address Claimed (PGN 60928): where the senders are now
            j.book.on_claim(fid & 0xFF, bytes(fr[5]), fr[0], None)
            continue
        m = match(fid)
        if m is not None and m.key == m.md.name:
            yield fr, m.md
