"""One node's J1939 citizenship: address claim, requests, diagnostics and transport, clock-free.

A bus process or the in-process loop drives it with three calls (time in seconds, any clock the
caller keeps - simulated or monotonic; nothing here reads one)::

    j = J1939Stack(node_params, timing, dtc_table)
    send(j.start(t0))                         # Address Claimed of the preferred address
    every step:    j.set_faults(faults, t)   # fault names present now (the DTC table's keys)
                   send(j.poll(t))            # claim timer, DM1 1 Hz / on change, BAM packets, TP timeouts
    every frame:   send(j.on_frame(can_id, data, t))
    application frames only while j.can_send, from j.source_address; j.events and j.received
    say what happened (claims, contests, TP drops, rejected requests; reassembled peer messages).

Requests (PGN 59904, to all or to our address) are answered at once (within the same call, so
well inside J1939-21's 200 ms): Address Claimed (also before the claim stands, and as Cannot
Claim after losing), Software Identification 65242, Component Identification 65259, DM1 65226,
DM2 65227, DM11 65235 (clear active DTCs) and DM3 65228 (clear previously active), and whatever
PGN the node registers in ``providers``; another PGN requested from our address is NACKed
(Acknowledgement 59392, control byte 1); a global request for it gets no answer (J1939-21).
Answers longer than 8 bytes go by BAM.  Until the claim stands nothing but Address Claimed is sent.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from ess.j1939.address import AddressClaimer, ClaimEvent
from ess.j1939.dtc import DiagnosticStore, DtcDef
from ess.j1939.ids import (
    GLOBAL, PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_CI, PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, PGN_REQUEST, PGN_SOFT,
    PGN_TP_CM, PGN_TP_DT, Frame, make_id, parse_id,
)
from ess.j1939.params import NodeJ1939, Timing
from ess.j1939.tp import BamSender, TpDrop, TpMessage, TpReceiver, TpTimes

__all__ = ["J1939Stack", "Received", "RequestEvent", "ACK", "NACK", "ack_frame"]

ACK, NACK = 0, 1  #: Acknowledgement control bytes (J1939-21): positive, negative
DM_PRIORITY = 6  #: J1939-73 default priority of DM1/DM2
ACK_PRIORITY = 6


def ack_frame(control: int, pgn: int, sa: int, requester: int) -> Frame:
    """Acknowledgement (PGN 59392) of a request for ``pgn`` by ``requester``, sent to all (J1939-21)."""
    return Frame(make_id(ACK_PRIORITY, PGN_ACK, sa, GLOBAL), bytes((control, 0xFF, 0xFF, 0xFF, requester)) + pgn.to_bytes(3, "little"))


@dataclass(frozen=True)
class Received:
    """A J1939 message from a peer: a single-frame diagnostic PGN or a reassembled TP message."""

    pgn: int
    sa: int
    da: int
    data: bytes
    t: float


@dataclass(frozen=True)
class RequestEvent:
    """A request and what was done with it: ``answered``, ``nacked``, ``acked``, ``ignored`` (global
    request for an unsupported PGN) or ``rejected`` (with the reason)."""

    pgn: int
    requester: int
    da: int
    what: str
    detail: str
    t: float


class J1939Stack:
    """Address claim + requests + DM1/DM2/DM11 + TP for one controller application (module text)."""

    def __init__(
        self,
        node: NodeJ1939,
        timing: Timing,
        dtcs: dict[str, DtcDef],
        providers: dict[int, Callable[[], bytes]] | None = None,
    ) -> None:
        self.node = node
        self.timing = timing
        self.claimer = AddressClaimer(
            node.name.name(), node.preferred_address, (node.address_range_first, node.address_range_last), timing.address_claim_wait_ms / 1e3
        )
        self.store = DiagnosticStore(dict(dtcs))
        times = TpTimes(timing.tp_t1_ms / 1e3, timing.tp_t2_ms / 1e3, timing.tp_t3_ms / 1e3, timing.bam_packet_spacing_ms / 1e3)
        self.bam = BamSender(times.bam_spacing_s)
        self.tp = TpReceiver(lambda: self.claimer.address, times)
        self.providers = dict(providers or {})
        self._dm1_period_s = timing.dm1_period_ms / 1e3
        self._dm1_next: float | None = None
        self._dm1_version = -1
        self._was_claimed_at: int | None = None
        self.events: list[ClaimEvent | TpDrop | RequestEvent] = []
        self.received: list[Received] = []
        self.rejected: Counter[str] = Counter()
        self.dm1_sent = 0

    # ------------------------------------------------------------------ what the node reads

    @property
    def can_send(self) -> bool:
        """The claim stands: application frames may go out (from :attr:`source_address`)."""
        return self.claimer.can_send

    @property
    def address(self) -> int | None:
        return self.claimer.address

    @property
    def source_address(self) -> int:
        return self.claimer.source_address

    @property
    def state(self) -> str:
        return self.claimer.state

    def peer_address(self, name_value: int) -> int | None:
        """Where the peer of this NAME is now (follow it when it moves)."""
        return self.claimer.address_of(name_value)

    def drain(self) -> tuple[list[ClaimEvent | TpDrop | RequestEvent], list[Received]]:
        """The events and received messages since the last drain."""
        self.events += self.claimer.events
        self.claimer.events = []
        ev, rx = self.events, self.received
        self.events, self.received = [], []
        return ev, rx

    # ------------------------------------------------------------------ time, faults and frames in

    def start(self, now: float, address: int | None = None, *, immediate: bool = False) -> list[Frame]:
        """Claim (see :meth:`AddressClaimer.start`)."""
        return self.claimer.start(now, address, immediate=immediate)

    def set_faults(self, present: set[str] | frozenset[str], now: float) -> bool:
        """The faults present now (keys of the DTC table); True when the active DTCs changed (DM1 goes at the next poll)."""
        return self.store.update(present, now)

    def poll(self, now: float) -> list[Frame]:
        out = self.claimer.poll(now)
        self._follow_claim()
        frames, events = self.tp.poll(now)
        self.events += events
        if self.can_send:
            out += frames
            out += self._dm1_if_due(now)
            out += self.bam.poll(now)
        return out

    def on_frame(self, can_id: int, data: bytes, now: float) -> list[Frame]:
        data = bytes(data)
        out = self.claimer.on_frame(can_id, data, now)
        self._follow_claim()
        jid = parse_id(can_id)
        if jid.sa == self.source_address and jid.pgn != PGN_ADDRESS_CLAIMED and self.can_send:
            self.rejected["frame_from_own_address"] += 1  # our own echo, or another node using our address (issue 15's conflict)
            return out
        if jid.pgn in (PGN_TP_CM, PGN_TP_DT):
            frames, events = self.tp.feed(can_id, data, now)
            if self.can_send:
                out += frames
            for e in events:
                if isinstance(e, TpMessage):
                    self.received.append(Received(e.pgn, e.sa, e.da, e.data, now))
                else:
                    self.events.append(e)
            return out
        if jid.pgn in (PGN_DM1, PGN_DM2, PGN_ACK):
            self.received.append(Received(jid.pgn, jid.sa, jid.da, data, now))
            return out
        if jid.pgn == PGN_REQUEST:
            out += self._request(jid.sa, jid.da, data, now)
        return out

    # ------------------------------------------------------------------ internals

    def _follow_claim(self) -> None:
        """A lost or moved address ends what was being sent from the old one."""
        addr = self.claimer.address
        if addr != self._was_claimed_at:
            if self._was_claimed_at is not None:
                self.bam.cancel()
                self._dm1_next = None
            self._was_claimed_at = addr

    def _payload(self, pgn: int) -> bytes | None:
        if pgn == PGN_DM1:
            return self.store.dm1()
        if pgn == PGN_DM2:
            return self.store.dm2()
        if pgn == PGN_SOFT:
            return self.node.soft_payload()
        if pgn == PGN_CI:
            return self.node.ci_payload()
        if pgn in self.providers:
            return self.providers[pgn]()
        return None

    def _send_pgn(self, pgn: int, data: bytes, now: float) -> list[Frame]:
        if len(data) <= 8:
            return [Frame(make_id(DM_PRIORITY, pgn, self.source_address, GLOBAL), data)]
        self.bam.send(pgn, data, self.source_address, replace=True)
        return self.bam.poll(now)  # the TP.CM BAM goes at once unless another BAM is under way

    def _dm1_if_due(self, now: float) -> list[Frame]:
        changed = self.store.version != self._dm1_version
        if self._dm1_next is not None and now < self._dm1_next and not changed:
            return []
        self._dm1_version = self.store.version
        self._dm1_next = now + self._dm1_period_s
        self.dm1_sent += 1
        return self._send_pgn(PGN_DM1, self.store.dm1(), now)

    def _request(self, requester: int, da: int, data: bytes, now: float) -> list[Frame]:
        if len(data) != 3:
            self.rejected["request_length"] += 1
            self.events.append(RequestEvent(-1, requester, da, "rejected", f"Request of {len(data)} bytes (3 required)", now))
            return []
        pgn = int.from_bytes(data, "little")
        if pgn == PGN_ADDRESS_CLAIMED:
            return []  # the claimer answered
        if not (da == GLOBAL or (self.claimer.address is not None and da == self.claimer.address)):
            return []  # not for us
        if not self.can_send:
            self.rejected["request_before_claim"] += 1
            self.events.append(RequestEvent(pgn, requester, da, "rejected", f"request for PGN {pgn} while the address claim is {self.state}", now))
            return []
        if pgn in (PGN_DM11, PGN_DM3):
            (self.store.clear_active if pgn == PGN_DM11 else self.store.clear_previous)()
            self.events.append(RequestEvent(pgn, requester, da, "acked", "DM11: active DTCs cleared" if pgn == PGN_DM11 else "DM3: previously active DTCs cleared", now))
            return [ack_frame(ACK, pgn, self.source_address, requester)] if da != GLOBAL else []
        payload = self._payload(pgn)
        if payload is None:
            if da == GLOBAL:
                self.events.append(RequestEvent(pgn, requester, da, "ignored", f"global request for unsupported PGN {pgn}", now))
                return []
            self.events.append(RequestEvent(pgn, requester, da, "nacked", f"PGN {pgn} not supported", now))
            return [ack_frame(NACK, pgn, self.source_address, requester)]
        self.events.append(RequestEvent(pgn, requester, da, "answered", f"{len(payload)} bytes" + (" by BAM" if len(payload) > 8 else ""), now))
        if pgn == PGN_DM1:
            self._dm1_version = self.store.version
        return self._send_pgn(pgn, payload, now)
