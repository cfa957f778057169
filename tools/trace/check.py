"""``ess trace check``: the faults of a recorded trace, message by message.

What counts as a fault (``KINDS``), each reported once per event:

``unknown_id``
    an identifier (or an 11-bit frame) not in the DBC - one fault per distinct
    identifier, with the number of frames;
``not_data_frame``
    an error or remote frame;
``wrong_dlc``
    DLC differs from the DBC length (the payload is not decoded);
``bad_crc``
    the CRC-8 of a protected message is wrong (payload not trusted);
``out_of_range``
    a signal outside its DBC [min, max] (J1939 "not available" is not a fault);
``lost_frames``
    a gap of more than ``lost_after_periods`` periods: frames were lost.  In a
    protected message the number lost is the counter advance minus one, so a
    dropped frame (counter +2 *and* a period gap) is ONE fault with count 1;
    in an unprotected one it is estimated from the gap;
``late``
    a protected message arrives after such a gap but its counter advanced by
    one: nothing was lost, the sender was late (a period violation);
``stale``
    a gap of more than ``stale_after_periods`` periods, or silence from the
    last frame to the end of the trace (count = periods missed);
``early``
    a frame less than ``early_below_periods`` periods after the previous one;
``counter_jump`` / ``counter_repeat``
    a protected message on time whose counter advanced by more than one /
    did not advance;
``time_backwards``
    a timestamp earlier than the previous frame of the same message.

J1939 (issue 18; :mod:`tools.trace.j1939`): frames match the DBC by PGN and sender - a standard
PGN from any source address (its statistics under ``EEC1@3`` when not from the DBC's address), a
proprietary one from where its sender node's NAME claimed (the DBC's address until a claim is
seen); the E2E CRC uses the DBC identifier as its data ID.  Address claims, requests,
acknowledgements, TP.CM/TP.DT, DM1/DM2/DM3/DM11, SOFT and CI are known PGNs, not unknown ids.

``tp_missing_packet`` / ``tp_out_of_sequence``
    a TP.DT whose sequence number is not the next one: a number skipped (lost), or a repeat or
    earlier number (a "missing" packet that turns up later is named out of sequence); the
    session's data is dropped, never stitched in, and its remaining packets are part of this fault;
``tp_timeout``
    a J1939-21 timer ran out (T1 750 ms between packets, T2 1250 ms after a CTS, T3 1250 ms for
    the CTS or the End of Message Acknowledgement, T4 1050 ms after a CTS hold), at the deadline;
``bam_spacing``
    a BAM packet less than 50 ms or more than 200 ms after the frame before it (J1939-21), beyond
    ``bam_spacing_tolerance_s``;
``tp_superseded``
    a new TP.CM BAM/RTS from a sender while its session was open;
``tp_aborted``, ``tp_bad_announcement``, ``tp_short_packet``, ``tp_unexpected_packet``
    a Connection Abort, an impossible size/packet count, a short packet, a TP.DT with no session
    (not counted for the packets of a session announced before the trace began);
``address_conflict``
    two NAMEs claim one address and the lower-priority one neither claims another address nor
    sends Cannot Claim within the claim wait (250 ms, ``config/j1939.toml``);
``unclaimed_source``
    frames from an address no NAME claimed, once the trace holds address claims (a request from
    the null address 254 is allowed) - one fault per address and run, counted in frames;
``cannot_claim``
    a NAME sent Cannot Claim (it has no address, so it is silent);
``j1939_malformed``
    a J1939 frame of the wrong length (Address Claimed, Request, Acknowledgement, DM1/DM2, TP.CM).

Every fault names the frame number (1-based over the trace, a candump ``.log``'s line number
when it holds no blank lines) where it was found.

A frame with a bad CRC or a wrong DLC still counts as an arrival for the
period checks and is assumed to have carried the next counter value, so one
corrupted frame is one fault and not three.  At most one timing/counter fault
and one content fault are reported per frame.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

from collections import Counter

from ess.e2e import e2e_crc
from ess.j1939.dtc import decode_dm
from ess.j1939.ids import NULL, PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_DM1, PGN_DM2, PGN_REQUEST, PGN_TP_CM, PGN_TP_DT
from ess.j1939.tp import TpMessage
from ess.messages import MessageCodec
from tools.trace.fast import compile_range_checks
from tools.trace.io import DATA, ERROR, Frame
from tools.trace.j1939 import J1939_PGNS, PGN_LABELS, J1939Context
from tools.trace.j1939 import context as j1939_context

log = logging.getLogger(__name__)

KINDS: tuple[str, ...] = (
    "unknown_id",
    "not_data_frame",
    "wrong_dlc",
    "bad_crc",
    "out_of_range",
    "lost_frames",
    "late",
    "stale",
    "early",
    "counter_jump",
    "counter_repeat",
    "time_backwards",
    "tp_missing_packet",
    "tp_out_of_sequence",
    "tp_timeout",
    "bam_spacing",
    "tp_superseded",
    "tp_aborted",
    "tp_bad_announcement",
    "tp_short_packet",
    "tp_unexpected_packet",
    "address_conflict",
    "unclaimed_source",
    "cannot_claim",
    "j1939_malformed",
)


@dataclass(frozen=True)
class CheckLimits:
    """Period thresholds, in periods of each message's DBC cycle time."""

    lost_after_periods: float = 1.5
    stale_after_periods: float = 3.0
    early_below_periods: float = 0.5
    #: accepted deviation of a BAM packet gap from J1939-21's 50..200 ms: the receive-time jitter of a recorder
    bam_spacing_tolerance_s: float = 0.001

    def __post_init__(self) -> None:
        if not 1.0 < self.lost_after_periods <= self.stale_after_periods:
            raise ValueError("need 1 < lost_after_periods <= stale_after_periods")
        if not 0.0 <= self.early_below_periods < 1.0:
            raise ValueError("need 0 <= early_below_periods < 1")
        if not 0.0 <= self.bam_spacing_tolerance_s < 0.05:
            raise ValueError("need 0 <= bam spacing tolerance < 50 ms")


@dataclass(frozen=True)
class Fault:
    """One fault: what, where (message or hex id), when, how many frames."""

    kind: str
    message: str
    timestamp: float
    count: int = 1
    detail: str = ""
    frame: int | None = None  # 1-based frame number in the trace where it was found


@dataclass
class MessageStats:
    name: str
    frame_id: int
    period_s: float
    frames: int = 0
    first_ts: float | None = None
    last_ts: float | None = None
    max_gap_s: float = 0.0
    min_gap_s: float = float("inf")
    faults: dict[str, int] = field(default_factory=dict)

    def mean_period_s(self) -> float | None:
        if self.frames < 2 or self.first_ts is None or self.last_ts is None:
            return None
        return (self.last_ts - self.first_ts) / (self.frames - 1)


@dataclass
class CheckReport:
    frames: int
    first_ts: float | None
    last_ts: float | None
    messages: dict[str, MessageStats]
    faults: list[Fault]
    limits: CheckLimits
    j1939: dict[str, Any] = field(default_factory=dict)

    def counts(self) -> dict[str, int]:
        """Number of faults of each kind (events, not frames)."""
        out = {k: 0 for k in KINDS}
        for f in self.faults:
            out[f.kind] += 1
        return out

    @property
    def total(self) -> int:
        return len(self.faults)

    def to_json(self, max_listed: int | None = None) -> dict[str, Any]:
        listed = self.faults if max_listed is None else self.faults[:max_listed]
        msgs = {}
        for name, st in self.messages.items():
            msgs[name] = {
                "id": f"0x{st.frame_id:08X}",
                "frames": st.frames,
                "period_ms": st.period_s * 1e3 or None,
                "mean_period_ms": None if st.mean_period_s() is None else st.mean_period_s() * 1e3,  # type: ignore[operator]
                "max_gap_ms": st.max_gap_s * 1e3 if st.frames >= 2 else None,
                "min_gap_ms": st.min_gap_s * 1e3 if st.frames >= 2 else None,
                "faults": dict(st.faults),
            }
        return {
            "frames": self.frames,
            "duration_s": None if self.first_ts is None else self.last_ts - self.first_ts,  # type: ignore[operator]
            "limits": asdict(self.limits),
            "fault_total": self.total,
            "fault_counts": {k: v for k, v in self.counts().items() if v},
            "messages": msgs,
            "faults": [asdict(f) for f in listed],
            "faults_listed": len(listed),
            "j1939": self.j1939,
        }


class TraceChecker:
    """Feeds frames one at a time; :meth:`report` gives the result.

    Parameters
    ----------
    codec
        The project's codec (the DBC is the message set and the ranges).
    limits
        Period thresholds.
    """

    def __init__(self, codec: MessageCodec, limits: CheckLimits | None = None, j1939: J1939Context | None = None) -> None:
        self.codec = codec
        self.limits = limits or CheckLimits()
        self._rng = compile_range_checks(codec)
        self.stats: dict[str, MessageStats] = {
            md.name: MessageStats(md.name, md.frame_id, md.cycle_time_s) for md in codec.by_id.values()
        }
        # per frame id, a list - the hot loop avoids attribute access:
        # [0] MessageDef, [1] MessageStats, [2] period, [3] last timestamp, [4] expected counter, [5] DLC,
        # [6] protected, [7] range check, [8] shortest and [9] longest gap the fast path accepts,
        # [10] frames, [11] max and [12] min gap, [13] the E2E data ID (the DBC identifier)
        # ``_by_key`` holds them per sender's statistics (message, or message@address for a standard
        # PGN from another address); ``_state`` maps the identifiers of the fast path to them: it is
        # emptied (in place: feed_all holds it) whenever the address claims change.
        self._by_key: dict[str, list[Any]] = {}
        self._state: dict[int, list[Any]] = {}
        for fid, md in codec.by_id.items():
            self._state[fid] = self._by_key[md.name] = self._new_state(md, self.stats[md.name])
        self.j = j1939 or j1939_context(codec)
        self.j.tp.tolerance_s = self.limits.bam_spacing_tolerance_s
        self._book_version = self.j.book.version
        self._unclaimed: dict[int, list[Any]] = {}  # sa -> [first_ts, frame, count] of the current run
        self._unclaimed_done: list[Fault] = []
        self.j1939_frames: Counter[str] = Counter()
        self.dm_last: dict[str, dict[str, Any]] = {}
        self.faults: list[Fault] = []
        self._unknown: dict[str, list[Any]] = {}  # key -> [first_ts, count, frame, detail]
        self.frames = 0
        self.first_ts: float | None = None
        self.last_ts: float | None = None

    def _new_state(self, md: Any, st: MessageStats) -> list[Any]:
        lim = self.limits
        p = md.cycle_time_s
        return [
            md, st, p, None, -1, md.dlc, md.protected, self._rng[md.frame_id],
            lim.early_below_periods * p if p > 0 else -1.0,  # shortest gap the fast path accepts
            lim.lost_after_periods * p if p > 0 else float("inf"),  # longest
            0, 0.0, float("inf"), md.frame_id,
        ]

    def _fault(self, st: MessageStats, kind: str, ts: float, count: int = 1, detail: str = "") -> None:
        self.faults.append(Fault(kind, st.name, ts, count, detail, self.frames))
        st.faults[kind] = st.faults.get(kind, 0) + 1

    def feed_all(self, frames: Iterable[Frame]) -> CheckReport:
        """Check every frame of ``frames`` and return the report.

        The loop accepts a frame that is fine in every respect (known id,
        DBC length, CRC, counter +1, in range, on time) inline; anything else
        goes through :meth:`feed`, which classifies it.
        """
        state = self._state
        crc = e2e_crc
        feed = self.feed
        n = 0
        last_ts = self.last_ts
        for fr in frames:
            ts, fid, ext, kind, dlc, data = fr
            s = state.get(fid)
            if s is not None and not kind and ext and dlc == s[5] and len(data) == dlc and s[3] is not None and ts >= last_ts:
                dt = ts - s[3]
                if s[8] <= dt <= s[9] and (not s[6] or (data[0] == crc(s[13], data) and data[1] & 0xF == s[4])) and s[7](int.from_bytes(data, "little")) is None:
                    n += 1
                    last_ts = ts
                    s[3] = ts
                    if s[6]:
                        s[4] = (data[1] + 1) & 0xF
                    s[10] += 1
                    if dt > s[11]:
                        s[11] = dt
                    if dt < s[12]:
                        s[12] = dt
                    continue
            self.frames += n
            n = 0
            self.last_ts = last_ts
            feed(fr)
            last_ts = self.last_ts
        self.frames += n
        self.last_ts = last_ts
        return self.report()

    def feed(self, fr: Frame) -> None:
        """Check one frame."""
        ts, fid, ext, kind, dlc, data = fr
        self.frames += 1
        if self.first_ts is None:
            self.first_ts = ts
        if self.last_ts is None or ts > self.last_ts:
            self.last_ts = ts
        if kind != DATA:
            what = "error frame" if kind == ERROR else f"remote frame 0x{fid:X}"
            self.faults.append(Fault("not_data_frame", "-" if kind == ERROR else f"0x{fid:X}", ts, 1, what, self.frames))
            return
        if not ext:
            self._unknown_frame(f"0x{fid:03X} (11-bit)", ts, "an 11-bit identifier (the DBC is J1939: 29-bit)")
            return
        book = self.j.book
        if book.version != self._book_version:
            self._book_version = book.version
            self._state.clear()  # in place: feed_all's loop holds this dict
        book.poll(ts)
        pgn = (fid >> 8) & 0x3FFFF
        if pgn & 0xFF00 < 0xF000:
            pgn &= 0x3FF00  # PDU1: the destination is not part of the PGN
        sa = fid & 0xFF
        if pgn in J1939_PGNS:
            self._j1939(fid, pgn, sa, data, ts)
            return
        unclaimed = self._source_unclaimed(sa, pgn, ts)
        s = self._state.get(fid)
        if s is None:
            m = self.j.resolver.match(fid)
            if m is None:
                self._unknown_frame(f"0x{fid:08X}", ts, self.j.resolver.why_not(fid))
                return
            s = self._by_key.get(m.key)
            if s is None:
                st = self.stats[m.key] = MessageStats(m.key, fid, m.md.cycle_time_s)
                s = self._by_key[m.key] = self._new_state(m.md, st)
            if not unclaimed:
                self._state[fid] = s  # the fast path takes its next frames
        md, st, period, last_ts, expect = s[0], s[1], s[2], s[3], s[4]
        s[10] += 1
        if st.first_ts is None:
            st.first_ts = ts
        if last_ts is None or ts > last_ts:
            s[3] = ts
        # ---- content
        good = True
        ctr = -1
        if dlc != md.dlc or len(data) != md.dlc:
            self._fault(st, "wrong_dlc", ts, 1, f"dlc {dlc}, expected {md.dlc}")
            good = False
        elif md.protected and data[0] != e2e_crc(s[13], data):
            self._fault(st, "bad_crc", ts, 1, f"crc 0x{data[0]:02X}, expected 0x{e2e_crc(s[13], data):02X} (data ID 0x{s[13]:08X})")
            good = False
        else:
            word = int.from_bytes(data, "little")
            bad = s[7](word)
            if bad is not None:
                v = self.codec.decode_raw(md, data)[bad]
                self._fault(st, "out_of_range", ts, 1, f"{bad} = {v}")
            if md.protected:
                ctr = (word >> 8) & 0xF
        if md.protected:
            if good:
                s[4] = (ctr + 1) & 0xF
            elif expect >= 0:
                s[4] = (expect + 1) & 0xF  # the corrupted frame is assumed to have used its counter value
        # ---- timing and counter
        if last_ts is None:
            return
        dt = ts - last_ts
        if dt < 0:
            self._fault(st, "time_backwards", ts, 1, f"{dt * 1e3:.3f} ms")
            return
        if dt > s[11]:
            s[11] = dt
        if dt < s[12]:
            s[12] = dt
        check_ctr = good and md.protected and expect >= 0
        if period <= 0:
            if check_ctr and ctr != expect:
                self._counter_fault(st, ts, ctr, expect)
            return
        lim = self.limits
        periods = dt / period
        missing = (ctr - expect) & 0xF if check_ctr else 0  # frames skipped by the counter
        if periods > lim.stale_after_periods:
            self._fault(st, "stale", ts, max(1, round(periods) - 1), f"no frame for {dt * 1e3:.1f} ms ({periods:.1f} periods)")
        elif check_ctr and missing == 15:
            self._fault(st, "counter_repeat", ts, 1, f"counter {ctr}")
        elif periods > lim.lost_after_periods:
            if check_ctr and missing == 0:
                self._fault(st, "late", ts, 1, f"{dt * 1e3:.1f} ms since the previous frame ({periods:.2f} periods), counter continuous")
            else:
                n = missing if check_ctr else max(1, round(periods) - 1)
                self._fault(st, "lost_frames", ts, n, f"{dt * 1e3:.1f} ms gap ({periods:.2f} periods)")
        elif periods < lim.early_below_periods:
            self._fault(st, "early", ts, 1, f"{dt * 1e3:.3f} ms after the previous frame ({periods:.2f} periods)")
        elif check_ctr and missing:
            self._counter_fault(st, ts, ctr, expect)

    def _counter_fault(self, st: MessageStats, ts: float, ctr: int, expect: int) -> None:
        if (ctr - expect) & 0xF == 15:
            self._fault(st, "counter_repeat", ts, 1, f"counter {ctr}")
        else:
            self._fault(st, "counter_jump", ts, (ctr - expect) & 0xF, f"counter {(expect - 1) & 0xF} -> {ctr}")

    # ------------------------------------------------------------------ J1939

    def _unknown_frame(self, key: str, ts: float, detail: str) -> None:
        u = self._unknown.get(key)
        if u is None:
            self._unknown[key] = [ts, 1, self.frames, detail]
        else:
            u[1] += 1

    def _source_unclaimed(self, sa: int, pgn: int, ts: float) -> bool:
        """A frame from an address nobody claimed while the trace holds claims (counted per run)."""
        book = self.j.book
        if not book.active or sa in book.owner or (sa == NULL and pgn == PGN_REQUEST):
            return False
        u = self._unclaimed.get(sa)
        if u is None:
            self._unclaimed[sa] = [ts, self.frames, 1]
        else:
            u[2] += 1
        return True

    def _close_unclaimed(self) -> None:
        """A run of frames from an unclaimed address ends when the address is claimed."""
        for sa in [a for a in self._unclaimed if a in self.j.book.owner]:
            self._unclaimed_done.append(self._unclaimed_fault(sa, self._unclaimed.pop(sa)))

    def _unclaimed_fault(self, sa: int, u: list[Any]) -> Fault:
        ts, frame, n = u
        return Fault("unclaimed_source", f"sa={sa}", ts, n, f"{n} frame(s) from address {sa}, which no NAME had claimed (the trace holds address claims)", frame)

    def _j1939(self, fid: int, pgn: int, sa: int, data: bytes, ts: float) -> None:
        j = self.j
        self.j1939_frames[PGN_LABELS[pgn]] += 1
        if pgn == PGN_ADDRESS_CLAIMED:
            j.book.on_claim(sa, bytes(data), ts, self.frames)
            self._close_unclaimed()
            return
        self._source_unclaimed(sa, pgn, ts)
        if pgn in (PGN_TP_CM, PGN_TP_DT):
            if pgn == PGN_TP_CM and len(data) != 8:
                self._malformed(sa, ts, f"TP.CM of {len(data)} bytes (8 required)")
                return
            for e in j.tp.feed(fid, data, ts, self.frames):
                if isinstance(e, TpMessage):
                    self._j1939_message(e.pgn, e.sa, e.data, ts, f"TP.{e.kind.upper()}")
            return
        need = {PGN_REQUEST: (3, 3), PGN_ACK: (8, 8), PGN_DM1: (8, 8), PGN_DM2: (8, 8)}.get(pgn)
        if need is not None and not need[0] <= len(data) <= need[1]:
            self._malformed(sa, ts, f"{PGN_LABELS[pgn]} of {len(data)} bytes ({need[0]} required)")
            return
        if pgn in (PGN_DM1, PGN_DM2):
            self._j1939_message(pgn, sa, bytes(data), ts, "single frame")

    def _malformed(self, sa: int, ts: float, detail: str) -> None:
        self.faults.append(Fault("j1939_malformed", f"sa={sa}", ts, 1, detail, self.frames))

    def _j1939_message(self, pgn: int, sa: int, data: bytes, ts: float, via: str) -> None:
        """A complete DM1/DM2 (single frame or reassembled): its content for the report."""
        if pgn not in (PGN_DM1, PGN_DM2):
            return
        try:
            dm = decode_dm(data)
        except ValueError as exc:
            self._malformed(sa, ts, f"{PGN_LABELS[pgn]}: {exc}")
            return
        node = self.j.book.sender(sa)[1]
        self.dm_last[f"{PGN_LABELS[pgn]} {self.j.book.label(sa)}"] = {
            "t": ts,
            "via": via,
            "lamps": sorted(dm.lamps),
            "dtcs": [{"spn": d.spn, "fmi": d.fmi, "oc": d.oc, "name": self.j.project.dtc_name(node, d.spn, d.fmi)} for d in dm.dtcs],
        }

    def _j1939_summary(self) -> dict[str, Any]:
        tp = self.j.tp
        return {
            "frames": dict(self.j1939_frames),
            **self.j.book.summary(),
            "tp_completed": dict(tp.completed),
            "tp_dropped": len(tp.drops),
            "tp_open_at_end": tp.open_sessions(),
            "tp_packets_before_first_announcement": tp.skipped_at_start,
            "last_dm": self.dm_last,
        }

    def report(self) -> CheckReport:
        """Finish (unknown ids, silence to the end of the trace, open TP sessions and claim
        contentions, unclaimed-address runs) and return the report."""
        for s in self._by_key.values():
            st = s[1]
            st.frames, st.last_ts, st.max_gap_s, st.min_gap_s = s[10], s[3], s[11], s[12]
        self.j.tp.finish(self.last_ts)
        if self.last_ts is not None:
            self.j.book.poll(self.last_ts)
        faults = list(self.faults)
        for key, (ts, n, frame, detail) in self._unknown.items():
            faults.append(Fault("unknown_id", key, ts, n, f"{n} frame(s) with {detail}", frame))
        for sa in list(self._unclaimed):
            self._unclaimed_done.append(self._unclaimed_fault(sa, self._unclaimed.pop(sa)))
        faults += self._unclaimed_done
        self._unclaimed_done = []
        for f in (*self.j.tp.findings, *self.j.book.findings):
            faults.append(Fault(f.kind, f.where, f.timestamp, f.count, f.detail, f.frame))
        self.j.tp.findings.clear()
        self.j.book.findings.clear()
        end = self.last_ts
        tail: list[Fault] = []
        if end is not None:
            for st in self.stats.values():
                if st.period_s > 0 and st.last_ts is not None:
                    gap = end - st.last_ts
                    if gap / st.period_s > self.limits.stale_after_periods:
                        tail.append(Fault("stale", st.name, st.last_ts, int(gap / st.period_s), f"silent for the last {gap * 1e3:.1f} ms of the trace"))
                        st.faults["stale"] = st.faults.get("stale", 0) + 1
        faults.sort(key=lambda f: f.timestamp)
        faults.extend(tail)
        self.faults = faults
        return CheckReport(self.frames, self.first_ts, self.last_ts, self.stats, faults, self.limits, self._j1939_summary())


def check_trace(frames: Iterable[Frame], codec: MessageCodec, limits: CheckLimits | None = None) -> CheckReport:
    """Check a trace (any iterable of frames) against the DBC; see the module docstring."""
    return TraceChecker(codec, limits).feed_all(frames)


def format_report(rep: CheckReport, max_listed: int = 50) -> str:
    """The per-message table and the first ``max_listed`` faults, as text."""
    lines: list[str] = []
    dur = 0.0 if rep.first_ts is None else rep.last_ts - rep.first_ts  # type: ignore[operator]
    lines.append(f"{rep.frames} frames over {dur:.3f} s; {rep.total} fault(s)")
    kinds = [k for k in KINDS if any(k in st.faults for st in rep.messages.values())]
    hdr = f"{'message':<16} {'id':>10} {'frames':>9} {'period':>8} {'mean':>8} {'max gap':>9}"
    short = {"lost_frames": "lost", "counter_jump": "ctr_jump", "counter_repeat": "ctr_rep", "out_of_range": "range", "time_backwards": "t_back"}
    for k in kinds:
        hdr += f" {short.get(k, k):>8}"
    lines.append(hdr)
    lines.append(f"{'':<16} {'':>10} {'':>9} {'[ms]':>8} {'[ms]':>8} {'[ms]':>9}")
    for st in rep.messages.values():
        mean = st.mean_period_s()
        row = (
            f"{st.name:<16} {st.frame_id:>10X} {st.frames:>9} "
            f"{(f'{st.period_s * 1e3:.0f}' if st.period_s else '-'):>8} "
            f"{(f'{mean * 1e3:.3f}' if mean is not None else '-'):>8} "
            f"{(f'{st.max_gap_s * 1e3:.3f}' if st.frames >= 2 else '-'):>9}"
        )
        for k in kinds:
            row += f" {st.faults.get(k, 0):>8}"
        if st.frames == 0:
            row += "  (absent)"
        lines.append(row)
    unknown = [f for f in rep.faults if f.kind == "unknown_id"]
    for f in unknown:
        lines.append(f"{f.message:<16} {'':>10} {f.count:>9}  unknown identifier")
    lines += _j1939_lines(rep.j1939)
    if rep.faults:
        lines.append("")
        lines.append(f"faults (first {min(max_listed, rep.total)} of {rep.total}):" if rep.total > max_listed else "faults:")
        t0 = rep.first_ts or 0.0
        for f in rep.faults[:max_listed]:
            cnt = f" x{f.count}" if f.count != 1 else ""
            at = f" [frame {f.frame}]" if f.frame is not None else ""
            lines.append(f"  {f.timestamp:.6f} (+{f.timestamp - t0:.6f} s) {f.kind}{cnt} {f.message}: {f.detail}{at}")
    return "\n".join(lines)


def _j1939_lines(j: dict[str, Any]) -> list[str]:
    """The J1939 part of the text report: claims, TP sessions, the last DM1/DM2 of each sender."""
    if not j or not j.get("frames"):
        return []
    out = ["", "J1939: " + ", ".join(f"{k} {v}" for k, v in sorted(j["frames"].items()))]
    if j["claims"]:
        out.append(f"  {j['claims']} address claim(s); addresses now: " + (", ".join(f"{a} {w}" for a, w in j["addresses"].items()) or "none")
                   + (f"; cannot claim: {', '.join(j['cannot_claim'])}" if j["cannot_claim"] else ""))
    done = j["tp_completed"]
    if done or j["tp_dropped"] or j["tp_open_at_end"]:
        out.append(f"  TP: {done.get('bam', 0)} BAM and {done.get('cmdt', 0)} CMDT session(s) reassembled, {j['tp_dropped']} dropped"
                   + (f", open at the end of the trace (not faults): {'; '.join(j['tp_open_at_end'])}" if j["tp_open_at_end"] else ""))
    for key, dm in j["last_dm"].items():
        dtcs = "; ".join(f"SPN {d['spn']} FMI {d['fmi']} OC {d['oc']}" + (f" {d['name']}" if d["name"] else "") for d in dm["dtcs"]) or "no DTC"
        out.append(f"  last {key} at {dm['t']:.6f} ({dm['via']}): lamps {','.join(dm['lamps']) or 'off'}; {dtcs}")
    return out


def dumps(rep: CheckReport, max_listed: int | None = None) -> str:
    return json.dumps(rep.to_json(max_listed), indent=2)
