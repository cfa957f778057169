"""J1939-81 address claiming for one controller application, clock-free.

States: ``idle`` (not started) -> ``claiming`` (Address Claimed sent; nothing else may be sent
for ``wait_s``, 250 ms) -> ``claimed`` (the address stands: the application may send).  A claim
of our address by another NAME is contested by NAME priority (lower value wins):

* we win: we send our Address Claimed again (defence) and keep the address;
* we lose and are arbitrary-address capable: we claim the next address of our range that no
  known peer holds (and wait 250 ms again);
* we lose otherwise, or the range is used up: ``cannot_claim`` - one Cannot Claim (Address Claimed
  from the null address 254) and silence; a request for Address Claimed is then answered with
  Cannot Claim after a delay of 0..153 ms derived from the NAME (J1939-81's pseudo-random delay,
  here reproducible).

A request for Address Claimed (PGN 59904 asking for 60928, to all or to our address) is answered
with our claim.  Every Address Claimed seen is kept in :attr:`peers` (NAME -> address), so the
receive path can follow a peer by its NAME when it moves.
"""

from __future__ import annotations

from dataclasses import dataclass

from ess.j1939.ids import GLOBAL, NULL, PGN_ADDRESS_CLAIMED, PGN_REQUEST, Frame, make_id, parse_id
from ess.j1939.name import Name

__all__ = ["AddressClaimer", "ClaimEvent", "address_claimed_frame", "request_frame"]

CLAIM_PRIORITY = 6  #: J1939-81 default priority of Address Claimed and of Request
CANNOT_CLAIM_DELAY_MAX_S = 0.153


def address_claimed_frame(name: Name, sa: int) -> Frame:
    """Address Claimed (or Cannot Claim when ``sa`` is 254) of ``name``."""
    return Frame(make_id(CLAIM_PRIORITY, PGN_ADDRESS_CLAIMED, sa, GLOBAL), name.to_bytes())


def request_frame(pgn: int, sa: int, da: int = GLOBAL) -> Frame:
    """A Request (PGN 59904) for ``pgn`` from ``sa`` to ``da``."""
    return Frame(make_id(CLAIM_PRIORITY, PGN_REQUEST, sa, da), pgn.to_bytes(3, "little"))


@dataclass(frozen=True)
class ClaimEvent:
    """Something the application and the log should know: ``what`` in one word, ``detail`` in words."""

    what: str  # "claimed", "defended", "lost", "moved", "cannot_claim", "peer", "peer_lost"
    address: int
    detail: str
    t: float


class AddressClaimer:
    """The address claim of one NAME (see the module text)."""

    def __init__(self, name: Name, preferred: int, address_range: tuple[int, int] | None = None, wait_s: float = 0.25) -> None:
        if not 0 <= preferred <= 253:
            raise ValueError(f"preferred address {preferred} outside 0..253")
        lo, hi = address_range if address_range is not None else (preferred, preferred)
        if not 0 <= lo <= hi <= 253:
            raise ValueError(f"address range {lo}..{hi} outside 0..253 or reversed")
        self.name = name
        self.preferred = preferred
        self.range = (lo, hi)
        self.wait_s = wait_s
        self.state = "idle"
        self._address = preferred
        self._claim_t = 0.0
        self._tried: set[int] = set()
        self._cannot_claim_due: float | None = None
        self.peers: dict[int, int] = {}  # NAME value -> address
        self.events: list[ClaimEvent] = []

    # ------------------------------------------------------------------ what the node reads

    @property
    def can_send(self) -> bool:
        """True once the claim stood ``wait_s`` without contest: other traffic may go out."""
        return self.state == "claimed"

    @property
    def address(self) -> int | None:
        """The claimed address (None while claiming, idle or unable to claim)."""
        return self._address if self.state == "claimed" else None

    @property
    def source_address(self) -> int:
        """The address our frames carry now: the one being claimed, or 254 when none could be."""
        return NULL if self.state == "cannot_claim" else self._address

    def address_of(self, name: Name | int) -> int | None:
        """The address a peer NAME claimed last (None if unknown or it could not claim)."""
        return self.peers.get(name.value if isinstance(name, Name) else int(name))

    def name_at(self, address: int) -> int | None:
        """The NAME (64-bit value) holding ``address`` now, or None."""
        for n, a in self.peers.items():
            if a == address:
                return n
        return None

    # ------------------------------------------------------------------ time and frames in

    def start(self, now: float, address: int | None = None, *, immediate: bool = False) -> list[Frame]:
        """Claim the preferred address (or ``address``, e.g. the one held before a restart).

        ``immediate``: the address may be used at once, without the 250 ms wait - J1939-81 lets a
        CA whose address is in 0..127 or 248..253 begin network traffic right after its Address
        Claimed; 128..247 (self-configured addresses) always wait.  A contest afterwards is
        handled as usual (defend or move)."""
        self._tried = set()
        a = self.preferred if address is None else address
        if not 0 <= a <= 253:
            raise ValueError(f"address {a} outside 0..253")
        out = self._claim(a, now, "claimed")
        if immediate and (a <= 127 or a >= 248):
            self.state = "claimed"
            self.events.append(ClaimEvent("claimed", a, f"address {a} (0..127/248..253) used at once after its Address Claimed (J1939-81)", now))
        return out

    def poll(self, now: float) -> list[Frame]:
        """The claim stands after ``wait_s``; a delayed Cannot Claim goes out when due."""
        out: list[Frame] = []
        if self.state == "claiming" and now - self._claim_t >= self.wait_s:
            self.state = "claimed"
            self.events.append(ClaimEvent("claimed", self._address, f"address {self._address} stood {self.wait_s * 1e3:.0f} ms without contest", now))
        if self._cannot_claim_due is not None and now >= self._cannot_claim_due:
            self._cannot_claim_due = None
            out.append(address_claimed_frame(self.name, NULL))
        return out

    def on_frame(self, can_id: int, data: bytes, now: float) -> list[Frame]:
        """Take a frame: Address Claimed of others and requests for Address Claimed; others ignored."""
        jid = parse_id(can_id)
        if jid.pgn == PGN_ADDRESS_CLAIMED and len(data) == 8:
            return self._on_claim(jid.sa, int.from_bytes(bytes(data), "little"), now)
        if jid.pgn == PGN_REQUEST and len(data) == 3 and int.from_bytes(bytes(data), "little") == PGN_ADDRESS_CLAIMED:
            if jid.da == GLOBAL or (self.state in ("claiming", "claimed") and jid.da == self._address):
                return self._answer_request(now)
        return []

    # ------------------------------------------------------------------ internals

    def _claim(self, address: int, now: float, what: str) -> list[Frame]:
        self._address = address
        self._tried.add(address)
        self.state = "claiming"
        self._claim_t = now
        return [address_claimed_frame(self.name, address)]

    def _answer_request(self, now: float) -> list[Frame]:
        if self.state in ("claiming", "claimed"):
            return [address_claimed_frame(self.name, self._address)]
        if self.state == "cannot_claim" and self._cannot_claim_due is None:
            self._cannot_claim_due = now + (self.name.value % 154) * 1e-3  # 0..153 ms, fixed per NAME
        return []

    def _on_claim(self, sa: int, other: int, now: float) -> list[Frame]:
        if other == self.name.value:
            return []  # our own claim echoed back
        if sa == NULL:  # Cannot Claim from a peer
            if self.peers.pop(other, None) is not None:
                self.events.append(ClaimEvent("peer_lost", NULL, f"NAME 0x{other:016X} cannot claim an address", now))
            return []
        for n, a in list(self.peers.items()):
            if a == sa and n != other:
                del self.peers[n]  # the previous holder lost that address
        if self.peers.get(other) != sa:
            self.peers[other] = sa
            self.events.append(ClaimEvent("peer", sa, f"NAME 0x{other:016X} claimed address {sa}", now))
        if self.state not in ("claiming", "claimed") or sa != self._address:
            return []
        if self.name.outranks(other):
            self.peers.pop(other, None)  # the loser will move or go silent; it does not hold our address
            self.events.append(ClaimEvent("defended", sa, f"NAME 0x{other:016X} claimed our address {sa}; ours (0x{self.name.value:016X}) has priority", now))
            if self.state == "claiming":
                self._claim_t = now  # the contest restarts the 250 ms
            return [address_claimed_frame(self.name, sa)]
        self.events.append(ClaimEvent("lost", sa, f"NAME 0x{other:016X} outranks ours (0x{self.name.value:016X}) for address {sa}", now))
        if self.name.arbitrary_address_capable:
            used = set(self.peers.values())
            lo, hi = self.range
            for a in range(lo, hi + 1):
                if a not in used and a not in self._tried:
                    self.events.append(ClaimEvent("moved", a, f"claiming address {a} of the range {lo}..{hi}", now))
                    return self._claim(a, now, "moved")
        self.state = "cannot_claim"
        why = "not arbitrary-address capable" if not self.name.arbitrary_address_capable else f"no free address left in {self.range[0]}..{self.range[1]}"
        self.events.append(ClaimEvent("cannot_claim", NULL, f"lost address {sa} and {why}: Cannot Claim, silent", now))
        return [address_claimed_frame(self.name, NULL)]
