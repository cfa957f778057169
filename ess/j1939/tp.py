"""The J1939-21 transport protocol, clock-free: frames and the time in, frames and events out.

* :class:`BamSender` sends a message of 9-1785 bytes to all as TP.CM BAM (PGN 60416, control
  byte 32) and TP.DT packets (PGN 60160), one packet each ``spacing_s`` (J1939-21: 50-200 ms
  between the packets of a BAM), one session at a time per source address, queued messages after.
* :class:`TpReceiver` reassembles BAM sessions and RTS/CTS (CMDT) sessions.  Addressed to its own
  address it takes part (sends CTS for the whole message, or windows of ``max_cts_packets``, then
  End of Message Acknowledgement, and Connection Abort on a fault); given no address (a trace tool)
  it only watches.  A packet whose sequence number is not the next one ends the session with a
  named reason - ``missing_packet`` (a number was skipped) or ``out_of_sequence`` (a repeat or an
  earlier number) - and its data is dropped, never stitched into a message; so do the J1939-21
  timeouts (T1 750 ms between packets, T2 1250 ms after a CTS, T3 1250 ms while the sender waits
  for a CTS or the acknowledgement), a new announcement from the same sender while one is open
  (``superseded``), a Connection Abort (``aborted``), and a bad announcement.

Nothing here reads a clock or starts a thread: :meth:`TpReceiver.poll` and :meth:`BamSender.poll`
take the time and return what is due.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field

from ess.j1939.ids import GLOBAL, PGN_TP_CM, PGN_TP_DT, Frame, make_id, parse_id

__all__ = [
    "CM_RTS", "CM_CTS", "CM_EOMA", "CM_BAM", "CM_ABORT", "MAX_TP_BYTES", "TpTimes", "TpMessage", "TpDrop",
    "BamSender", "TpReceiver", "packets_for", "bam_frames",
]

CM_RTS, CM_CTS, CM_EOMA, CM_BAM, CM_ABORT = 16, 17, 19, 32, 255
MAX_TP_BYTES = 1785  #: 255 packets of 7 bytes
TP_PRIORITY = 7  #: J1939-21 default priority of TP.CM and TP.DT

# J1939-21 Connection Abort reasons this receiver sends
ABORT_BUSY, ABORT_TIMEOUT, ABORT_BAD_SEQUENCE, ABORT_DUPLICATE_SEQUENCE, ABORT_TOO_LARGE = 1, 3, 7, 8, 9


@dataclass(frozen=True)
class TpTimes:
    """The J1939-21 transport timeouts and the BAM packet spacing, in seconds."""

    t1_s: float = 0.75
    t2_s: float = 1.25
    t3_s: float = 1.25
    bam_spacing_s: float = 0.05


@dataclass(frozen=True)
class TpMessage:
    """A reassembled message."""

    pgn: int
    sa: int
    da: int
    data: bytes
    kind: str  # "bam" or "cmdt"
    t_start: float
    t_end: float


@dataclass(frozen=True)
class TpDrop:
    """A session dropped, with the reason in one word and the detail in words."""

    pgn: int
    sa: int
    da: int
    kind: str
    reason: str
    detail: str
    t: float


def packets_for(size: int) -> int:
    """The number of 7-byte TP.DT packets of a ``size``-byte message."""
    return -(-size // 7)


def _pgn3(pgn: int) -> bytes:
    return pgn.to_bytes(3, "little")


def _cm(sa: int, da: int, payload: bytes) -> Frame:
    return Frame(make_id(TP_PRIORITY, PGN_TP_CM, sa, da), payload)


def _dt(sa: int, da: int, seq: int, chunk: bytes) -> Frame:
    return Frame(make_id(TP_PRIORITY, PGN_TP_DT, sa, da), bytes((seq,)) + chunk.ljust(7, b"\xff"))


def bam_frames(pgn: int, data: bytes, sa: int) -> list[Frame]:
    """The TP.CM BAM and the TP.DT frames of one BAM, in order (their timing is the sender's)."""
    size = len(data)
    if not 9 <= size <= MAX_TP_BYTES:
        raise ValueError(f"TP carries 9..{MAX_TP_BYTES} bytes, not {size}")
    n = packets_for(size)
    out = [_cm(sa, GLOBAL, bytes((CM_BAM, size & 0xFF, size >> 8, n, 0xFF)) + _pgn3(pgn))]
    out += [_dt(sa, GLOBAL, i + 1, data[7 * i : 7 * i + 7]) for i in range(n)]
    return out


@dataclass
class _Pending:
    pgn: int
    data: bytes
    sa: int


class BamSender:
    """Sends queued messages by BAM, one packet each ``spacing_s`` (J1939-21: 50..200 ms)."""

    def __init__(self, spacing_s: float = 0.05) -> None:
        if not 0.05 <= spacing_s <= 0.2:
            raise ValueError(f"BAM packet spacing {spacing_s} s outside J1939-21's 0.05..0.2 s")
        self.spacing_s = spacing_s
        self._queue: deque[_Pending] = deque()
        self._frames: list[Frame] = []
        self._next_t = 0.0
        self.sent_sessions = 0

    @property
    def busy(self) -> bool:
        """A session is being sent or waits."""
        return bool(self._frames or self._queue)

    def send(self, pgn: int, data: bytes, sa: int, replace: bool = False) -> None:
        """Queue ``data`` for BAM; ``replace`` drops a queued (not yet started) message of the same PGN."""
        bam_frames(pgn, data, sa)  # size check now, not at send time
        if replace:
            self._queue = deque(p for p in self._queue if p.pgn != pgn)
        self._queue.append(_Pending(pgn, bytes(data), sa))

    def cancel(self) -> None:
        """Drop the session being sent and the queue (the source address was lost)."""
        self._queue.clear()
        self._frames = []

    def poll(self, now: float) -> list[Frame]:
        """The frame due by ``now`` (at most one per call): no two frames of this sender's BAMs,
        of one session or of two in a row, go closer than ``spacing_s``."""
        if not self._frames:
            if not self._queue:
                return []
            p = self._queue.popleft()
            self._frames = bam_frames(p.pgn, p.data, p.sa)
            self._next_t = max(self._next_t, now)  # the next session's TP.CM keeps the spacing too
            self.sent_sessions += 1
        if now < self._next_t:
            return []
        frame = self._frames.pop(0)
        self._next_t = now + self.spacing_s
        return [frame]


@dataclass
class _Session:
    kind: str
    pgn: int
    sa: int
    da: int
    size: int
    packets: int
    t_start: float
    deadline: float
    timer: str  # which J1939-21 timer runs: "T1", "T2", "T3"
    data: bytearray = field(default_factory=bytearray)
    next_seq: int = 1
    window_end: int = 0  # CMDT: last sequence number the current CTS allows
    participant: bool = False  # CMDT addressed to us: we send CTS/EOMA/abort


class TpReceiver:
    """Reassembles BAM and CMDT sessions (see the module text).

    ``own_address`` (or a callable giving it, so the address claim can move it): the address
    whose CMDT sessions this receiver answers; ``None`` to watch only.
    """

    def __init__(self, own_address: "int | None | callable" = None, times: TpTimes | None = None, max_cts_packets: int = 255) -> None:
        self._own = own_address
        self.times = times or TpTimes()
        if not 1 <= max_cts_packets <= 255:
            raise ValueError("max_cts_packets outside 1..255")
        self.max_cts_packets = max_cts_packets
        self.sessions: dict[tuple[int, int], _Session] = {}
        self.completed = 0
        self.drops: Counter[str] = Counter()

    @property
    def own_address(self) -> int | None:
        own = self._own() if callable(self._own) else self._own
        return own if own is not None and 0 <= own <= 253 else None

    # ------------------------------------------------------------------ frames in

    def feed(self, can_id: int, data: bytes, now: float) -> tuple[list[Frame], list[TpMessage | TpDrop]]:
        """Take one frame; the frames to send (CTS, EOMA, abort) and what completed or was dropped.
        Frames that are not TP.CM/TP.DT are ignored (empty result)."""
        jid = parse_id(can_id)
        if jid.pgn == PGN_TP_CM:
            return self._cm(jid.sa, jid.da, bytes(data), now)
        if jid.pgn == PGN_TP_DT:
            return self._dt(jid.sa, jid.da, bytes(data), now)
        return [], []

    def poll(self, now: float) -> tuple[list[Frame], list[TpMessage | TpDrop]]:
        """Sessions whose J1939-21 timer ran out are dropped (a participant sends an abort)."""
        frames: list[Frame] = []
        events: list[TpMessage | TpDrop] = []
        for key, s in list(self.sessions.items()):
            if now > s.deadline:
                frames += self._abort(s, ABORT_TIMEOUT)
                events.append(self._drop(key, "timeout", f"{s.timer} ({self._timer_s(s.timer) * 1e3:.0f} ms) ran out after packet {s.next_seq - 1} of {s.packets}", now))
        return frames, events

    # ------------------------------------------------------------------ internals

    def _timer_s(self, timer: str) -> float:
        return {"T1": self.times.t1_s, "T2": self.times.t2_s, "T3": self.times.t3_s}[timer]

    def _arm(self, s: _Session, timer: str, now: float) -> None:
        s.timer = timer
        s.deadline = now + self._timer_s(timer)

    def _drop(self, key: tuple[int, int], reason: str, detail: str, now: float) -> TpDrop:
        s = self.sessions.pop(key)
        self.drops[reason] += 1
        return TpDrop(s.pgn, s.sa, s.da, s.kind, reason, detail, now)

    def _abort(self, s: _Session, reason: int) -> list[Frame]:
        if not s.participant:
            return []
        return [_cm(s.da, s.sa, bytes((CM_ABORT, reason, 0xFF, 0xFF, 0xFF)) + _pgn3(s.pgn))]

    def _cts(self, s: _Session, now: float) -> list[Frame]:
        n = min(s.packets - s.next_seq + 1, self.max_cts_packets)
        s.window_end = s.next_seq + n - 1
        self._arm(s, "T2", now)
        return [_cm(s.da, s.sa, bytes((CM_CTS, n, s.next_seq, 0xFF, 0xFF)) + _pgn3(s.pgn))]

    def _cm(self, sa: int, da: int, d: bytes, now: float) -> tuple[list[Frame], list[TpMessage | TpDrop]]:
        if len(d) != 8:
            self.drops["bad_announcement"] += 1
            return [], [TpDrop(0, sa, da, "?", "bad_announcement", f"TP.CM of {len(d)} bytes (8 required)", now)]
        ctrl, pgn = d[0], int.from_bytes(d[5:8], "little")
        frames: list[Frame] = []
        events: list[TpMessage | TpDrop] = []
        if ctrl in (CM_BAM, CM_RTS):
            kind = "bam" if ctrl == CM_BAM else "cmdt"
            if kind == "bam":
                da = GLOBAL
            key = (sa, da)
            if key in self.sessions:
                old = self.sessions[key]
                events.append(self._drop(key, "superseded", f"a new {kind.upper()} for PGN {pgn} arrived at packet {old.next_seq - 1} of {old.packets}", now))
            size, n = d[1] | d[2] << 8, d[3]
            participant = kind == "cmdt" and da == self.own_address
            if not 9 <= size <= MAX_TP_BYTES or n != packets_for(size):
                self.drops["bad_announcement"] += 1
                events.append(TpDrop(pgn, sa, da, kind, "bad_announcement", f"{size} bytes in {n} packets (9..{MAX_TP_BYTES} bytes, ceil(size/7) packets)", now))
                if participant:
                    frames.append(_cm(da, sa, bytes((CM_ABORT, ABORT_TOO_LARGE if size > MAX_TP_BYTES else ABORT_BAD_SEQUENCE, 0xFF, 0xFF, 0xFF)) + _pgn3(pgn)))
                return frames, events
            s = _Session(kind, pgn, sa, da, size, n, now, 0.0, "T1", participant=participant)
            self.sessions[key] = s
            if kind == "bam":
                s.window_end = n
                self._arm(s, "T1", now)
            elif participant:
                frames += self._cts(s, now)
            else:
                self._arm(s, "T3", now)  # the watched sender waits for the receiver's CTS
            return frames, events
        if ctrl == CM_CTS:  # from the receiver (sa) to the sender (da): the session key is (da, sa)
            s = self.sessions.get((da, sa))
            if s is not None and not s.participant and s.kind == "cmdt":
                n, nxt = d[1], d[2]
                if n == 0:
                    self._arm(s, "T3", now)  # hold (T4 at the sender; the watcher uses T3)
                elif nxt != s.next_seq:
                    events.append(self._drop((da, sa), "out_of_sequence" if nxt < s.next_seq else "missing_packet", f"CTS asks for packet {nxt}, next is {s.next_seq}", now))
                else:
                    s.window_end = nxt + n - 1
                    self._arm(s, "T2", now)
            return frames, events
        if ctrl == CM_EOMA:
            return frames, events  # the completed message was reported at its last packet
        if ctrl == CM_ABORT:
            for key in ((sa, da), (da, sa)):
                if key in self.sessions and self.sessions[key].pgn == pgn:
                    events.append(self._drop(key, "aborted", f"Connection Abort, reason {d[1]}, from address {sa}", now))
            return frames, events
        return frames, events

    def _dt(self, sa: int, da: int, d: bytes, now: float) -> tuple[list[Frame], list[TpMessage | TpDrop]]:
        key = (sa, da)
        s = self.sessions.get(key)
        if s is None:
            self.drops["unexpected_packet"] += 1
            return [], [TpDrop(0, sa, da, "bam" if da == GLOBAL else "cmdt", "unexpected_packet", f"TP.DT {d[:1].hex() or '(empty)'} without an open session", now)]
        if len(d) < 2:
            frames = self._abort(s, ABORT_BAD_SEQUENCE)
            return frames, [self._drop(key, "short_packet", f"TP.DT of {len(d)} bytes", now)]
        seq = d[0]
        if seq != s.next_seq or seq > s.window_end:
            if seq < s.next_seq:
                reason, code = "out_of_sequence", ABORT_DUPLICATE_SEQUENCE
                detail = f"packet {seq} after packet {s.next_seq - 1} (a repeat or out of order)"
            else:
                reason, code = "missing_packet", ABORT_BAD_SEQUENCE
                detail = f"packet {seq} where {s.next_seq} was due (packet(s) {s.next_seq}..{seq - 1} lost)" if seq > s.next_seq else f"packet {seq} beyond the CTS window ending at {s.window_end}"
            frames = self._abort(s, code)
            return frames, [self._drop(key, reason, detail, now)]
        s.data += d[1:8]
        s.next_seq += 1
        frames: list[Frame] = []
        if seq == s.packets:
            if len(s.data) < s.size:
                frames = self._abort(s, ABORT_BAD_SEQUENCE)
                return frames, [self._drop(key, "short_packet", f"{len(s.data)} of {s.size} bytes after the last packet", now)]
            del self.sessions[key]
            self.completed += 1
            if s.participant:
                frames.append(_cm(s.da, s.sa, bytes((CM_EOMA, s.size & 0xFF, s.size >> 8, s.packets, 0xFF)) + _pgn3(s.pgn)))
            return frames, [TpMessage(s.pgn, s.sa, s.da, bytes(s.data[: s.size]), s.kind, s.t_start, now)]
        if s.kind == "cmdt" and seq == s.window_end:
            if s.participant:
                frames += self._cts(s, now)
            else:
                self._arm(s, "T3", now)
        else:
            self._arm(s, "T1", now)
        return frames, []
