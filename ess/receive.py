"""The receive path both nodes use: check, decode and monitor incoming frames.

:class:`Receiver`: a frame is *rejected, never clamped* when its identifier is unknown, it is
not a 29-bit data frame, its DLC differs from the DBC (``allow_excess=False`` in cantools'
terms), its E2E CRC is wrong (:func:`ess.e2e.compile_e2e_crc`, through
:meth:`ess.messages.MessageCodec.check_and_decode`, its steps inlined), its counter repeats or jumps by more than
``max_counter_delta``, it is a CAN FD frame (the DBC is classical CAN), or any signal lies
outside the DBC's [minimum, maximum] (J1939 "not available" raw values fall outside too).  Every
rejection is counted per message and per reason and nothing raises out of
:meth:`Receiver.receive`.

Hostile traffic (issue 15):

* *Counter state.*  A rejected frame never moves the counter state the next genuine frame is
  checked against.  The resynchronisation rule: the receiver follows a second, candidate chain
  of the rejected frames' counters; once ``counter_resync_frames`` frames in a row are consistent
  with each other (each advancing by 1 .. ``max_counter_delta``) but not with the accepted
  state, the last of them is accepted and becomes the state (never a repeat of the accepted
  counter) (a sender that restarted, or a run
  of lost frames longer than the delta allows).  One foreign frame therefore costs no genuine one.
* *Counter-fault rate.*  Counter faults (repeat, jump) are rated per message in a sliding window:
  the ``counter_fault_limit``-th within ``counter_fault_window_s`` makes the message *untrusted*
  (as a panda-style rx check drops a stream's authority).  Its frames are then still checked (a
  counter fault extends the time) but rejected as ``untrusted`` until the message has been free of
  counter faults for ``untrusted_clean_s``; :meth:`Receiver.untrusted` names them, and the nodes
  treat them as stale.  A forger answering each genuine frame with its own (counter + 1, valid
  CRC) causes one counter fault per period, so the stream is untrusted after that many periods.
* *Own identifiers.*  A receiver built with ``own_sender`` knows the identifiers only that node
  transmits (the DBC's transmitter of each message).  :meth:`Receiver.sent` records what the node
  sends; a received frame with an own identifier is the node's own echo when the interface flags
  it as sent (python-can ``is_rx=False``) or its payload (counter and CRC included) equals one of
  the last sends of that identifier - else it is an *identifier conflict*: another sender on the
  bus uses this node's identifier.  Conflicts are counted (reason ``id_conflict``), logged in
  words, and :meth:`Receiver.conflict` is true until ``id_conflict_hold_s`` after the last one
  on a *protected* message (CRC and counter: the frames a starter or fuel decision rests on); a
  conflict on a standard J1939 PGN (``ET1``, ``EEC1``, ``LFE1``, ``VEP1``) is counted, rejected and
  logged, but drives no safe side, so one such frame never aborts a crank.

Time: the rate windows and hold times run on the ``now`` the node passes to
:meth:`Receiver.receive` (its own time base), or else on the frame's timestamp.

:class:`ReceiveMonitor` gives each expected message its DBC cycle time and marks it stale once
``stale_after_periods`` periods pass without an accepted frame.  Time is always the frame
timestamps passed in; nothing here reads a clock.  The settings are ``config/bus.toml``
(:class:`BusConfig`).
"""

from __future__ import annotations

import logging
import math
from collections import Counter as _Counter
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from ess import frozen, paths
from ess.config import load, param
from ess.messages import COUNTER_SIGNAL, MessageCodec, MessageDef

log = logging.getLogger(__name__)

# Rejection reasons, in the order the receive path tests them.
REASONS: tuple[str, ...] = (
    "not_data_frame",  # error or remote frame
    "unknown_id",  # identifier (or 11-bit frame) not in the DBC
    "wrong_dlc",  # DLC differs from the DBC length
    "bad_crc",
    "counter_repeat",  # same counter as the last accepted frame
    "counter_jump",  # counter advanced by more than max_counter_delta
    "fd_frame",  # a CAN FD frame: the DBC is classical CAN
    "implausible",  # a signal outside the DBC's [min, max]
    "untrusted",  # the message's counter-fault rate is above the limit (see Receiver.untrusted)
    "id_conflict",  # an identifier only this node transmits, not sent by it
    "implausible_time",  # rejected by the node's own check: its time signal jumps (Receiver.set_check)
)
_COUNTER_FAULTS = ("counter_repeat", "counter_jump")
#: How many of its transmissions per identifier not yet echoed a node remembers (the oldest are
#: forgotten first; on an interface that echoes nothing they are never used).  4096 commands are 8 s
#: at 2 ms: a process that falls behind (a descheduled supervisor, a plant stepping on after its
#: command timeout) reads its echoes behind a backlog of frames, so the memory is not a few frames.
ECHO_MEMORY = 4096


@dataclass(frozen=True)
class MonitorConfig:
    """Receive-path settings (``[monitor]`` in ``config/bus.toml``)."""

    stale_after_periods: int = param(1, 100)
    max_counter_delta: int = param(1, 14)
    counter_resync_frames: int = param(2, 16)
    counter_fault_limit: int = param(1, 1000)
    counter_fault_window_s: float = param(0.001, 60.0)
    untrusted_clean_s: float = param(0.0, 600.0)
    id_conflict_hold_s: float = param(0.0, 600.0)


@dataclass(frozen=True)
class BusConfig:
    """``config/bus.toml``: receive-path settings shared by both nodes."""

    monitor: MonitorConfig


def load_bus_config(*paths_: str | Path) -> BusConfig:
    """Load ``config/bus.toml`` (or the given files, merged)."""
    return load(BusConfig, *(paths_ or (paths.config_file("bus"),)))



@dataclass(frozen=True)
class Decoded:
    """An accepted frame."""

    name: str
    timestamp: float
    signals: dict[str, float | int]


@dataclass(frozen=True)
class Rejected:
    """A rejected frame and why."""

    reason: str
    frame_id: int
    timestamp: float
    name: str | None = None
    detail: str = ""


class Receiver:
    """The receive path: decode, check DLC/CRC/counter/range, count rejections.

    Parameters
    ----------
    codec
        The project's :class:`MessageCodec`.
    max_counter_delta
        Largest accepted counter advance (1 = no frame may be lost; 3 tolerates
        two lost frames in a row, as AUTOSAR E2E's MaxDeltaCounter).
    accept
        Optional set of message names this node listens to; other known
        messages are ignored quietly and counted as ``ignored``.
    own_sender
        The DBC node name of this receiver's node (``"PLANT"``, ``"SUPERVISOR"``): frames with
        its identifiers are its own echoes or identifier conflicts (module docstring).
    counter_resync_frames, counter_fault_limit, counter_fault_window_s, untrusted_clean_s, id_conflict_hold_s
        As :class:`MonitorConfig` (``config/bus.toml``).
    """

    def __init__(
        self,
        codec: MessageCodec,
        max_counter_delta: int = 3,
        accept: Iterable[str] | None = None,
        *,
        own_sender: str | None = None,
        counter_resync_frames: int = 2,
        counter_fault_limit: int = 5,
        counter_fault_window_s: float = 1.0,
        untrusted_clean_s: float = 1.0,
        id_conflict_hold_s: float = 1.0,
    ) -> None:
        self.codec = codec
        self.max_counter_delta = max_counter_delta
        self.accept = frozenset(accept) if accept is not None else None
        self.resync_frames = max(2, counter_resync_frames)
        self.fault_limit = counter_fault_limit
        self.fault_window_s = counter_fault_window_s
        self.clean_s = untrusted_clean_s
        self.conflict_hold_s = id_conflict_hold_s
        self._last_counter: dict[str, int] = {}
        self._routes: dict[int, tuple[Any, ...]] = {}  # identifier -> Receiver._route (DBC identifiers only)
        self._checks: dict[str, Callable[[Mapping[str, float | int]], str | None]] = {}
        self._cand: dict[str, tuple[int, int]] = {}  # candidate chain of rejected counters: (last, length)
        self._faults: dict[str, deque[float]] = {}
        self._untrusted_until: dict[str, float] = {}
        self.accepted: _Counter[str] = _Counter()
        self.rejected: _Counter[tuple[str, str]] = _Counter()  # (message name or hex id, reason)
        self.ignored = 0
        self.resyncs: _Counter[str] = _Counter()
        self.untrusted_events: _Counter[str] = _Counter()
        # own identifiers (echo / conflict)
        self.own_sender = own_sender
        own = {md.frame_id: md.name for md in codec.by_name.values() if own_sender is not None and md.sender == own_sender}
        self._own: dict[int, str] = own
        # payload -> sends not yet echoed, oldest first (an OrderedDict: forgetting the oldest is O(1);
        # deleting a dict's first key and reading it again is a scan over the deleted slots)
        self._sent: dict[int, OrderedDict[bytes, int]] = {fid: OrderedDict() for fid in own}
        self.own_echoes = 0
        self.conflicts: _Counter[str] = _Counter()
        self.last_conflict_t: float | None = None
        self._conflict_logged = False

    @classmethod
    def from_config(cls, codec: MessageCodec, cfg: BusConfig, accept: Iterable[str] | None = None, own_sender: str | None = None) -> Receiver:
        m = cfg.monitor
        return cls(
            codec,
            m.max_counter_delta,
            accept,
            own_sender=own_sender,
            counter_resync_frames=m.counter_resync_frames,
            counter_fault_limit=m.counter_fault_limit,
            counter_fault_window_s=m.counter_fault_window_s,
            untrusted_clean_s=m.untrusted_clean_s,
            id_conflict_hold_s=m.id_conflict_hold_s,
        )

    def forget_counters(self) -> None:
        """Check the next frame of every message as the first one ever seen: after a silence in
        which the sender may have restarted, a counter discontinuity is expected, not a fault."""
        self._last_counter.clear()
        self._cand.clear()

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    @property
    def conflicts_total(self) -> int:
        return sum(self.conflicts.values())

    def rejected_by_reason(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for (_, reason), n in self.rejected.items():
            out[reason] = out.get(reason, 0) + n
        return out

    # ------------------------------------------------------------------ own identifiers
    def sent(self, frames: Iterable[can.Message]) -> None:
        """Record frames this node sends (to recognise their echoes)."""
        sent = self._sent
        for f in frames:
            q = sent.get(f.arbitration_id)
            if q is not None:
                data = bytes(f.data)
                q[data] = q.get(data, 0) + 1
                if len(q) > ECHO_MEMORY:
                    q.popitem(last=False)  # the oldest

    def conflict(self, now: float) -> bool:
        """An identifier conflict on a protected message was seen within ``id_conflict_hold_s`` before ``now``."""
        t = self.last_conflict_t
        if t is None:
            return False
        if now - t <= self.conflict_hold_s:
            return True
        if self._conflict_logged:
            self._conflict_logged = False
            log.warning("identifier conflict over: no foreign frame with an own identifier for %.3f s", now - t)
        return False

    def echo(self, msg: can.Message) -> bool:
        """Whether ``msg`` is this node's own transmission coming back (counted in ``own_echoes``):
        an own identifier and either the interface's own-message flag (``is_rx=False``) or the
        payload of one of the last sends of that identifier (each send echoes once).  A bus loop
        may call it first to keep echoes out of its counts; :meth:`receive` calls it too."""
        q = self._sent.get(getattr(msg, "arbitration_id", None))  # type: ignore[arg-type]
        if q is None or not msg.is_extended_id:
            return False
        data = bytes(msg.data)
        n = q.get(data)
        if n is not None:
            if n > 1:
                q[data] = n - 1
            else:
                del q[data]
        elif msg.is_rx is not False:  # not sent by this node as far as anybody can tell
            return False
        self.own_echoes += 1
        return True

    def _own_frame(self, msg: can.Message, fid: int, name: str, ts: float, now: float, protected: bool) -> Rejected | None:
        """A frame with one of this node's identifiers: its echo (None) or a conflict.

        Every conflict is counted and rejected; only one on a protected message (CRC and counter:
        the frames a starter or fuel decision rests on) holds :meth:`conflict` - a foreign frame
        of a standard J1939 PGN (``ET1``, ``EEC1`` ...) must not abort a crank (issue 15 item 3)."""
        if self.echo(msg):
            return None
        self.conflicts[name] += 1
        if protected:
            self.last_conflict_t = now
        if not self._conflict_logged:
            self._conflict_logged = True
            log.warning(
                "identifier conflict: a %s frame (0x%X) that this node (%s) did not send - another sender on the bus uses its identifier",
                name,
                fid,
                self.own_sender,
            )
        return self._reject("id_conflict", fid, ts, name, "not sent by this node")

    # ------------------------------------------------------------------ counter faults
    def untrusted(self, now: float) -> frozenset[str]:
        """The messages whose counter-fault rate made them untrusted at ``now``."""
        if not self._untrusted_until:
            return _NOTHING
        out = [n for n, until in self._untrusted_until.items() if now < until]
        return frozenset(out) if out else _NOTHING

    def is_untrusted(self, name: str, now: float) -> bool:
        return now < self._untrusted_until.get(name, -math.inf)

    def _counter_fault(self, name: str, now: float) -> None:
        q = self._faults.get(name)
        if q is None:
            q = self._faults[name] = deque()
        q.append(now)
        while now - q[0] > self.fault_window_s:
            q.popleft()
        until = self._untrusted_until.get(name)
        if until is not None and now < until:
            self._untrusted_until[name] = now + self.clean_s  # still faulty: the clean time starts again
        elif len(q) >= self.fault_limit:
            self._untrusted_until[name] = now + self.clean_s
            self.untrusted_events[name] += 1
            log.warning(
                "%s untrusted: %d counter faults within %.3f s (limit %d); its frames are rejected until it is free of them for %.3f s",
                name,
                len(q),
                self.fault_window_s,
                self.fault_limit,
                self.clean_s,
            )

    def set_check(self, name: str, check: Callable[[Mapping[str, float | int]], str | None]) -> None:
        """A node's own plausibility check of message ``name`` (what it knows beyond the frame,
        e.g. that a step counter cannot jump): called with the decoded values of a frame whose CRC
        is good, before its counter is checked; a reason it returns rejects the frame without a
        counter fault and without moving the counter state."""
        self._checks[name] = check

    def _candidate(self, name: str, ctr: int) -> int:
        """Extend (or start) the candidate chain of rejected counters; its length now."""
        cand = self._cand.get(name)
        n = cand[1] + 1 if cand is not None and 0 < ((ctr - cand[0]) & 0xF) <= self.max_counter_delta else 1
        self._cand[name] = (ctr, n)
        return n

    def _route(self, md: MessageDef) -> tuple[MessageDef, str, bool, bool, int, Callable[[int], int] | None, Callable[[int], tuple[dict[str, float | int | None], str | None]]]:
        """What the receive path needs of a known identifier, looked up once (one entry per DBC
        message): its definition, name, whether it is one of this node's own, whether this node
        listens to it, its DLC, and the codec's CRC (protected messages) and decoder."""
        route = (
            md,
            md.name,
            md.frame_id in self._own,
            self.accept is None or md.name in self.accept,
            md.dlc,
            self.codec._crc_fast.get(md.name),
            self.codec._dec_fast[md.name],
        )
        self._routes[md.frame_id] = route
        return route

    def _reject(self, reason: str, frame_id: int, ts: float, name: str | None, detail: str = "") -> Rejected:
        self.rejected[(name or f"0x{frame_id:X}", reason)] += 1
        log.debug("rejected frame 0x%X (%s): %s %s", frame_id, name, reason, detail)
        return frozen.build(Rejected, {"reason": reason, "frame_id": frame_id, "timestamp": ts, "name": name, "detail": detail})

    def receive(self, msg: can.Message, now: float | None = None) -> Decoded | Rejected | None:
        """Check and decode one frame.  Never raises for any frame content.

        ``now``: the node's time for the rate windows and hold times (default: the frame's
        timestamp).  Returns a :class:`Decoded` for an accepted frame, a :class:`Rejected`
        for a rejected one, and None for a valid frame this node does not listen to (or its
        own echo).
        """
        try:
            return self._receive(msg, now)
        except Exception as exc:  # defensive: a receive path must not die on a frame
            fid = getattr(msg, "arbitration_id", -1)
            return self._reject("not_data_frame", fid if isinstance(fid, int) else -1, 0.0, None, repr(exc))

    def _receive(self, msg: can.Message, now: float | None) -> Decoded | Rejected | None:
        ts = float(msg.timestamp or 0.0)
        t = ts if now is None else now
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame:
            return self._reject("not_data_frame", fid, ts, None)
        route = self._routes.get(fid) if msg.is_extended_id else None
        if route is None:
            md = self.codec.by_id.get(fid) if msg.is_extended_id else None
            if md is None:
                return self._reject("unknown_id", fid, ts, None)
            route = self._route(md)
        md, name, own, listened, dlc, crc, dec = route
        if own:
            return self._own_frame(msg, fid, name, ts, t, md.protected)
        if not listened:
            self.ignored += 1
            return None
        data = msg.data
        if msg.dlc != dlc or len(data) != dlc:
            return self._reject("wrong_dlc", fid, ts, name, f"dlc {msg.dlc}, expected {dlc}")
        if msg.is_fd:
            return self._reject("fd_frame", fid, ts, name, "CAN FD frame; the DBC is classical CAN")
        # MessageCodec.check_and_decode with the message's CRC and decoder looked up once (_route)
        word = int.from_bytes(data, "little")
        if crc is not None and (word & 0xFF) != crc(word):
            return self._reject("bad_crc", fid, ts, name)
        values, bad = dec(word)
        if self._checks:
            check = self._checks.get(name)
            why = None if check is None else check(values)
            if why is not None:
                if md.protected:  # no fault, no state moved; but a sender that restarted starts its chain here
                    self._candidate(name, int(values[COUNTER_SIGNAL]))
                return self._reject(why, fid, ts, name, "rejected by the node's plausibility check")
        if md.protected:
            ctr = int(values[COUNTER_SIGNAL])
            last = self._last_counter.get(name)
            if last is not None:
                delta = (ctr - last) & 0xF
                if delta == 0 or delta > self.max_counter_delta:
                    # a rejected frame never moves the state; it may extend the candidate chain
                    n = self._candidate(name, ctr)
                    if n < self.resync_frames or delta == 0:  # a repeat is never accepted, not even by a resync
                        self._counter_fault(name, t)
                        if delta == 0:
                            return self._reject("counter_repeat", fid, ts, name, f"counter {ctr}")
                        return self._reject("counter_jump", fid, ts, name, f"counter {last} -> {ctr}")
                    self.resyncs[name] += 1
                    log.info("%s: counter resynchronised %d -> %d after %d consistent frames", name, last, ctr, n)
            if bad is not None:
                return self._reject("implausible", fid, ts, name, f"{bad} = {values[bad]}")
            self._cand.pop(name, None)
            self._last_counter[name] = ctr
            if self._untrusted_until and self.is_untrusted(name, t):
                return self._reject("untrusted", fid, ts, name, "counter-fault rate above the limit")
        elif bad is not None:
            return self._reject("implausible", fid, ts, name, f"{bad} = {values[bad]}")
        self.accepted[name] += 1
        return frozen.build(Decoded, {"name": name, "timestamp": ts, "signals": values})  # every field, in order


_NOTHING_STALE: frozenset[str] = frozenset()
_NOTHING = _NOTHING_STALE


class ReceiveMonitor:
    """Marks expected messages stale after ``stale_after_periods`` missed periods.

    A message never received is stale from the start.  Time is whatever the
    caller passes: the timestamps of received frames (or, for a node that has
    its own time base, e.g. the plant's step clock).
    """

    def __init__(self, periods_s: Mapping[str, float], stale_after_periods: int = 3) -> None:
        for name, p in periods_s.items():
            if p <= 0:
                raise ValueError(f"message {name}: period must be > 0 to be monitored")
        self.periods_s = dict(periods_s)
        self.stale_after_periods = stale_after_periods
        self.last_rx: dict[str, float] = {}
        self.latest: dict[str, Decoded] = {}

    @classmethod
    def for_messages(cls, codec: MessageCodec, names: Iterable[str], stale_after_periods: int = 3) -> ReceiveMonitor:
        return cls({n: codec.by_name[n].cycle_time_s for n in names}, stale_after_periods)

    def update(self, decoded: Decoded) -> None:
        if decoded.name in self.periods_s:
            self.last_rx[decoded.name] = decoded.timestamp
            self.latest[decoded.name] = decoded

    def is_stale(self, name: str, now: float) -> bool:
        last = self.last_rx.get(name)
        if last is None:
            return True
        return (now - last) > self.stale_after_periods * self.periods_s[name] + 1e-9

    def stale(self, now: float) -> frozenset[str]:
        last_rx, k = self.last_rx, self.stale_after_periods
        out = [n for n, period in self.periods_s.items() if (t := last_rx.get(n)) is None or (now - t) > k * period + 1e-9]
        return frozenset(out) if out else _NOTHING_STALE

    def value(self, name: str, signal: str) -> float | int | None:
        d = self.latest.get(name)
        return None if d is None else d.signals[signal]
