"""The network-management layer between a bus and one node's application (``ess supervisor``,
``ess plant``): J1939 citizenship for a node whose receive and transmit paths are keyed on the
DBC's identifiers.  Clock-free and python-can-free: identifiers, payloads and the time in,
identifiers and :class:`~ess.j1939.ids.Frame` lists out; the process loop does the I/O.

What it does, per direction:

* **out** (:meth:`NetworkLayer.tx_id`): an application frame goes out only while the address
  claim stands (``can_send``; until then, after a lost claim and for good after Cannot Claim it
  is withheld and counted), and with the claimed source address in place of the DBC's.
* **in** (:meth:`NetworkLayer.on_frame`): address claim, requests, acknowledgements, TP and the
  DM PGNs go to the :class:`~ess.j1939.stack.J1939Stack` (its answers are returned to be sent);
  a frame with one of the peer's DBC PGNs from the address the peer's NAME claimed is handed on
  under the DBC's nominal identifier, and one with an own DBC PGN from the own address too (the
  receive path tells its echo from an identifier conflict); a DBC PGN from any other address is
  rejected and counted (``dbc_pgn_from_unclaimed_address``), because no peer of that NAME holds
  the address; a frame of no DBC PGN goes on unchanged (the receive path counts it as unknown).
* own echoes of the layer's J1939 frames (udp_multicast loops sends back) are dropped and counted.

Start-up: a Request for Address Claimed from the null address (J1939-81 allows it before a
claim), so that the peers' claims are learnt at once - a restarted node otherwise would not know
where its peer is - then the node's Address Claimed.  On a restart the address held before may be
claimed again and used at once when it is in 0..127 or 248..253 (J1939-81's rule for those
addresses; :meth:`~ess.j1939.address.AddressClaimer.start`).

The E2E CRC's data ID stays the DBC's nominal identifier of the message, whatever source address
the frame carries on the bus (docs/J1939.md): the layer maps the identifier, never the payload.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from ess.j1939.address import ClaimEvent, request_frame
from ess.j1939.ids import (
    NULL, PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_CI, PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, PGN_REQUEST, PGN_SOFT, PGN_TP_CM,
    PGN_TP_DT, Frame, parse_id, with_source,
)
from ess.j1939.stack import J1939Stack, RequestEvent
from ess.j1939.tp import TpDrop

__all__ = ["NetworkLayer", "NM_PGNS", "LayerEvent", "build_layer", "ROLES"]

#: DBC sender -> (j1939.toml node, the peer's node)
ROLES = {"SUPERVISOR": ("supervisor", "plant"), "PLANT": ("plant", "supervisor")}

#: The PGNs the stack handles (network management, requests, transport, diagnostics).
NM_PGNS = frozenset((PGN_ADDRESS_CLAIMED, PGN_REQUEST, PGN_ACK, PGN_TP_CM, PGN_TP_DT, PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, PGN_SOFT, PGN_CI))

#: Why a received frame was not handed to the application (counted in :attr:`NetworkLayer.rejected`)
REJECT_REASONS = {"dbc_pgn_from_unclaimed_address": "a DBC PGN from an address neither the peer's NAME nor this node holds"}

ECHO_MEMORY = 64
POLL_EVERY_S = 0.005  #: the stack's timers (claim, DM1, BAM spacing) are looked at this often


@dataclass(frozen=True)
class LayerEvent:
    """Something for the log: ``what`` in one word, ``detail`` in words, ``t`` the layer's time."""

    what: str
    detail: str
    t: float


class NetworkLayer:
    """One node's J1939 layer (module text).

    ``own`` and ``peer``: the DBC's messages of this node and of its peer, as nominal 29-bit
    identifiers; ``peer_name``: the peer's 64-bit NAME (its address is followed by it)."""

    def __init__(self, stack: J1939Stack, own: Iterable[int], peer: Iterable[int], peer_name: int) -> None:
        self.stack = stack
        self.own = tuple(own)
        self.peer = tuple(peer)
        self.peer_name = int(peer_name)
        self._own_pgn = {parse_id(i).pgn: i for i in self.own}
        self._peer_pgn = {parse_id(i).pgn: i for i in self.peer}
        self._dbc_pgns = frozenset(self._own_pgn) | frozenset(self._peer_pgn)
        if self._dbc_pgns & NM_PGNS:
            raise ValueError(f"DBC messages use J1939 network-management PGNs: {sorted(self._dbc_pgns & NM_PGNS)}")
        self._rx_map: dict[int, int] = {}
        self._tx_map: dict[int, int] = {}
        self._mapped_for: tuple[int | None, int | None] = (-1, -1)
        self._sent: deque[tuple[int, bytes]] = deque(maxlen=ECHO_MEMORY)
        self._next_poll = -1e300
        self._faults_seen: frozenset[str] | None = None
        self._can_send = False  # the stack's, as of the last call into it (every change of it goes through _after)
        self.rejected: Counter[str] = Counter()
        self.withheld = 0
        self.own_echoes = 0
        self.j1939_frames_in = 0
        self.j1939_frames_out = 0
        self.requests: Counter[str] = Counter()
        self.claim_events: list[dict[str, Any]] = []
        self.tp_drops: Counter[str] = Counter()
        self.log: list[LayerEvent] = []  # drained by the process loop into its logger
        self.started = False

    # ------------------------------------------------------------------ what the loop reads
    @property
    def can_send(self) -> bool:
        return self.stack.can_send

    @property
    def state(self) -> str:
        return self.stack.state

    @property
    def address(self) -> int | None:
        return self.stack.address

    @property
    def peer_address(self) -> int | None:
        return self.stack.peer_address(self.peer_name)

    def own_address(self) -> int | None:
        """The address the node's frames carry: claimed or being claimed; None without one."""
        return None if self.stack.state in ("idle", "cannot_claim") else self.stack.source_address

    # ------------------------------------------------------------------ time in
    def start(self, now: float, address: int | None = None, *, immediate: bool = False) -> list[Frame]:
        """The Request for Address Claimed (from the null address), then our Address Claimed."""
        self.started = True
        out = [request_frame(PGN_ADDRESS_CLAIMED, NULL)] + self.stack.start(now, address, immediate=immediate)
        self._after(now)
        return self._out(out)

    def poll(self, now: float) -> list[Frame]:
        """The stack's timers; cheap when nothing is due (looked at every ``POLL_EVERY_S``)."""
        if now < self._next_poll:
            return []
        self._next_poll = now + POLL_EVERY_S
        out = self.stack.poll(now)
        self._after(now)
        return self._out(out)

    def set_faults(self, present: frozenset[str] | set[str], now: float) -> None:
        """The node's faults now (DTC table keys); a change sends DM1 at the next poll.  Called
        every control step: the same set as last time is a no-op (nothing in the store depends
        on repeating it)."""
        if present == self._faults_seen:
            return
        self._faults_seen = frozenset(present)
        if self.stack.set_faults(present, now):
            self._next_poll = -1e300  # DM1 on change: at once

    # ------------------------------------------------------------------ frames
    def tx_id(self, nominal_id: int) -> int | None:
        """The identifier an application frame goes out with, or None: withheld (no address)."""
        if not self._can_send:
            self.withheld += 1
            return None
        return self._tx_map.get(nominal_id, nominal_id)

    def on_frame(self, can_id: int, data: bytes, now: float, *, extended: bool = True) -> tuple[int | None, list[Frame]]:
        """A received frame: (the identifier the application gets, or None; frames to send)."""
        m = self._rx_map.get(can_id)
        if m is not None and extended:
            return m, []
        if not extended:
            return can_id, []
        jid = parse_id(can_id)
        if jid.pgn in NM_PGNS:
            key = (can_id, bytes(data))
            # an echo only from our own address: a Request from the null address is the same frame from every node
            if jid.sa != NULL and key in self._sent:
                self._sent.remove(key)
                self.own_echoes += 1
                return None, []
            self.j1939_frames_in += 1
            out = self.stack.on_frame(can_id, data, now)
            self._after(now)
            return None, self._out(out)
        if jid.pgn not in self._dbc_pgns:
            return can_id, []  # not ours to judge: the receive path counts an unknown identifier
        own_sa = self.own_address()
        if jid.sa == self.peer_address and jid.pgn in self._peer_pgn:
            return self._peer_pgn[jid.pgn], []
        if own_sa is not None and jid.sa == own_sa and jid.pgn in self._own_pgn:
            return self._own_pgn[jid.pgn], []
        self.rejected["dbc_pgn_from_unclaimed_address"] += 1
        return None, []

    # ------------------------------------------------------------------ persistence
    def snapshot(self) -> dict[str, Any]:
        """What a restart needs: the NAME, the address held and the DTCs."""
        return {"name": f"0x{self.stack.node.name.name().value:016X}", "address": self.stack.address, "dtcs": self.stack.store.to_dict()}

    def snapshot_key(self) -> tuple[object, ...]:
        """Changes when :meth:`snapshot` says something new (compared every tick: cheap).  The
        store's version moves with every change of the active list (and so of the counts and the
        previously active list, except DM3's clear: the length of that list covers it)."""
        st = self.stack.store
        return (self.stack.address, st.version, len(st.previous))

    def restore(self, d: dict[str, Any]) -> int | None:
        """Take back :meth:`snapshot` (DTCs into the store); returns the address held before when
        the NAME is ours, else None.  A malformed part raises ValueError naming it."""
        if not isinstance(d, dict):
            raise ValueError("the j1939 part is not an object")
        self.stack.store.restore(d.get("dtcs", {"active": {}, "previous": {}}))
        if d.get("name") != f"0x{self.stack.node.name.name().value:016X}":
            return None
        a = d.get("address")
        if a is None:
            return None
        if not isinstance(a, int) or not 0 <= a <= 253:
            raise ValueError(f"the stored address {a!r} is not 0..253")
        return a

    def summary(self) -> dict[str, Any]:
        st = self.stack
        return {
            "state": st.state,
            "address": st.address,
            "peer_address": self.peer_address,
            "peers": {f"0x{n:016X}": a for n, a in st.claimer.peers.items()},
            "claim_events": self.claim_events[-50:],
            "withheld_frames": self.withheld,
            "rejected": dict(self.rejected),
            "stack_rejected": dict(st.rejected),
            "own_echoes": self.own_echoes,
            "j1939_frames_in": self.j1939_frames_in,
            "j1939_frames_out": self.j1939_frames_out,
            "requests": dict(self.requests),
            "dm1_sent": st.dm1_sent,
            "bam_sessions": st.bam.sent_sessions,
            "tp_drops": dict(self.tp_drops),
            "active_dtcs": sorted(st.store.active),
            "previous_dtcs": sorted(st.store.previous),
            "occurrences": {k: e.oc for k, e in {**st.store.previous, **st.store.active}.items()},
        }

    # ------------------------------------------------------------------ internals
    def _out(self, frames: list[Frame]) -> list[Frame]:
        for f in frames:
            self._sent.append((f.can_id, bytes(f.data)))
        self.j1939_frames_out += len(frames)
        return frames

    def _remap(self) -> None:
        key = (self.own_address(), self.peer_address)
        if key == self._mapped_for:
            return
        self._mapped_for = key
        own_sa, peer_sa = key
        rx: dict[int, int] = {}
        if peer_sa is not None:
            rx.update({with_source(i, peer_sa): i for i in self.peer})
        if own_sa is not None:
            rx.update({with_source(i, own_sa): i for i in self.own})
        self._rx_map = rx
        self._tx_map = {i: with_source(i, own_sa) for i in self.own} if own_sa is not None else {}

    def _after(self, now: float) -> None:
        events, _received = self.stack.drain()  # peers' DM1s etc. are not the application's business
        for e in events:
            if isinstance(e, ClaimEvent):
                if e.what != "peer" or len(self.claim_events) < 1000:
                    self.claim_events.append({"what": e.what, "address": e.address, "detail": e.detail, "t": round(e.t, 6)})
                self.log.append(LayerEvent(e.what, e.detail, e.t))
            elif isinstance(e, RequestEvent):
                self.requests[e.what] += 1
                if self.requests[e.what] <= 20:
                    self.log.append(LayerEvent(f"request_{e.what}", f"request for PGN {e.pgn} from {e.requester} to {e.da}: {e.detail}", e.t))
            elif isinstance(e, TpDrop):
                self.tp_drops[e.reason] += 1
                self.log.append(LayerEvent("tp_drop", f"{e.kind} PGN {e.pgn} from {e.sa}: {e.reason} ({e.detail})", e.t))
        if len(self.log) > 200:
            del self.log[:-200]
        self._can_send = self.stack.can_send
        self._remap()


def build_layer(sender: str, messages: Iterable[tuple[int, str]], params: Any, providers: Any = None) -> NetworkLayer:
    """The layer of the DBC node ``sender`` ("SUPERVISOR" or "PLANT"): ``messages`` are the DBC's
    (frame id, sender) pairs, ``params`` a :class:`~ess.j1939.params.J1939Params`."""
    me, other = ROLES[sender]
    other_sender = next(k for k, v in ROLES.items() if v[0] == other)
    msgs = list(messages)
    stack = J1939Stack(params.node(me), params.timing, params.dtc_table(me), providers)
    return NetworkLayer(
        stack,
        [i for i, s in msgs if s == sender],
        [i for i, s in msgs if s == other_sender],
        params.node(other).name.name().value,
    )
