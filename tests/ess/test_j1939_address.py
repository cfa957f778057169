"""J1939-81 address claim of the project's nodes: uncontested, contested won, contested lost with and
without arbitrary-address capability, the request for Address Claimed, and peers followed by NAME."""

from __future__ import annotations

import pytest

from ess.j1939 import GLOBAL, NULL, AddressClaimer, Name, address_claimed_frame, parse_id, request_frame
from ess.j1939.ids import PGN_ADDRESS_CLAIMED, PGN_DM1, PGN_SOFT

from ess.j1939.lockstep import Bus, node_with, params, stack

P = params()
SUP = P.supervisor.name.name()
PLANT = P.plant.name.name()
#: an ECU whose NAME outranks both nodes (lower value: identity number 0, not arbitrary-capable)
STRONG = Name(False, 2, 0, 0, 0, 0, 0, 0, 0)
#: one both nodes outrank (arbitrary-capable, highest function and manufacturer code)
WEAK = Name(True, 7, 15, 127, 255, 31, 7, 2047, (1 << 21) - 1)


def claims(bus: Bus, since: float = 0.0) -> list[tuple[float, int, Name]]:
    return [(t, parse_id(f.can_id).sa, Name.from_bytes(f.data)) for t, _w, f in bus.frames(PGN_ADDRESS_CLAIMED, since)]


def test_uncontested_claim_stands_after_250_ms_and_nothing_else_goes_before() -> None:
    s = stack(P, "supervisor")
    bus = Bus(s)
    bus.start()
    s.set_faults({"starter_lockout"}, 0.0)  # a fault before the claim stands must wait too
    bus.run(0.248)
    assert [(t, sa, n) for t, _w, f in bus.log for (sa, n) in [(parse_id(f.can_id).sa, f.data)]] == [(0.0, 39, SUP.to_bytes())]
    assert not s.can_send and s.address is None and s.state == "claiming"
    bus.run(0.004)
    assert s.can_send and s.address == 39 and s.source_address == 39
    first_other = min(t for t, _w, f in bus.log if parse_id(f.can_id).pgn != PGN_ADDRESS_CLAIMED)
    assert 0.25 <= first_other <= 0.252  # DM1 goes as soon as the claim stands
    ev, _ = s.drain()
    assert any(e.what == "claimed" and e.address == 39 for e in ev)


def test_contested_and_won_the_claim_is_defended_and_kept() -> None:
    s = stack(P, "supervisor")
    bus = Bus(s)
    bus.start()
    bus.run(0.3)
    bus.put([address_claimed_frame(WEAK, 39)], "intruder", bus.t)
    assert claims(bus, bus.t) == [(bus.t, 39, WEAK), (bus.t, 39, SUP)]  # answered in the same step
    assert s.address == 39 and s.can_send
    ev, _ = s.drain()
    assert any(e.what == "defended" for e in ev)
    assert s.claimer.name_at(39) is None  # the loser does not hold our address


def test_contested_during_the_250_ms_restarts_the_wait() -> None:
    s = stack(P, "supervisor")
    bus = Bus(s)
    bus.start()
    bus.run(0.2)
    t_contest = bus.t
    bus.put([address_claimed_frame(WEAK, 39)], "intruder", t_contest)
    bus.run(0.2)
    assert not s.can_send  # 0.4 s after start but only 0.2 s after the defence
    bus.run(0.06)
    assert s.can_send and s.address == 39


def test_contested_and_lost_arbitrary_capable_moves_to_a_free_address_of_its_range() -> None:
    s = stack(P, "supervisor")
    bus = Bus(s)
    bus.start()
    bus.run(0.3)
    bus.put([address_claimed_frame(Name(False, 2, 0, 0, 0, 0, 0, 0, 77), 128)], "ecu-at-128", bus.t)  # 128 is taken
    t = bus.t
    bus.put([address_claimed_frame(STRONG, 39)], "stronger", t)
    assert claims(bus, t)[-1] == (t, 129, SUP)  # the first address of 128..247 that no peer holds
    assert not s.can_send and s.source_address == 129
    n_before = len(bus.log)
    bus.run(0.248)
    assert len(bus.log) == n_before  # silent until the new claim stands
    bus.run(0.004)
    assert s.address == 129 and s.can_send
    dm1 = bus.frames(PGN_DM1, t)
    assert dm1 and all(parse_id(f.can_id).sa == 129 for _t, _w, f in dm1)  # every frame from the new address
    ev, _ = s.drain()
    assert [e.what for e in ev if e.what in ("lost", "moved")] == ["lost", "moved"]


def test_contested_and_lost_without_arbitrary_capability_cannot_claim_and_stays_silent() -> None:
    s = stack(P, "plant")
    bus = Bus(s)
    bus.start()
    bus.run(0.3)
    t = bus.t
    bus.put([address_claimed_frame(STRONG, 0)], "stronger", t)
    last = bus.log[-1]
    assert parse_id(last[2].can_id).sa == NULL and Name.from_bytes(last[2].data) == PLANT  # Cannot Claim
    assert s.state == "cannot_claim" and not s.can_send and s.address is None and s.source_address == NULL
    n = len(bus.log)
    s.set_faults({"actuator_watchdog_trip"}, bus.t)
    bus.put([request_frame(PGN_DM1, 0xF9, GLOBAL), request_frame(PGN_SOFT, 0xF9, 0)], "tool", bus.t)
    bus.run(2.0)
    assert len(bus.log) == n + 2  # the two requests; not a frame from the plant
    # ... but a request for Address Claimed is answered with Cannot Claim after 0..153 ms
    t_req = bus.t
    bus.put([request_frame(PGN_ADDRESS_CLAIMED, 0xF9, GLOBAL)], "tool", t_req)
    bus.run(0.2)
    cc = claims(bus, t_req)
    assert len(cc) == 1 and cc[0][1] == NULL and cc[0][2] == PLANT and cc[0][0] - t_req <= 0.153 + 0.002


def test_lost_with_the_range_used_up_cannot_claim() -> None:
    node = node_with(P.supervisor, address_range_first=128, address_range_last=129)
    s = stack(P, "supervisor", node)
    bus = Bus(s)
    bus.start()
    bus.run(0.3)
    bus.put([address_claimed_frame(Name(False, 2, 0, 0, 0, 0, 0, 0, 50 + a), a) for a in (128, 129)], "others", bus.t)
    bus.put([address_claimed_frame(STRONG, 39)], "stronger", bus.t)
    assert s.state == "cannot_claim"
    ev, _ = s.drain()
    assert any(e.what == "cannot_claim" and "no free address left in 128..129" in e.detail for e in ev)


@pytest.mark.parametrize("da, answered", [(GLOBAL, True), (39, True), (40, False)])
def test_request_for_address_claimed_is_answered_to_all_or_to_us(da: int, answered: bool) -> None:
    s = stack(P, "supervisor")
    bus = Bus(s)
    bus.start()
    bus.run(0.3)
    t = bus.t
    bus.put([request_frame(PGN_ADDRESS_CLAIMED, 0xF9, da)], "tool", t)
    assert claims(bus, t) == ([(t, 39, SUP)] if answered else [])


def test_request_for_address_claimed_from_the_null_address_during_the_claim() -> None:
    s = stack(P, "supervisor")
    bus = Bus(s)
    bus.start()
    bus.run(0.1)
    bus.put([request_frame(PGN_ADDRESS_CLAIMED, NULL, GLOBAL)], "tool", bus.t)
    assert claims(bus, bus.t) == [(bus.t, 39, SUP)]


def test_two_nodes_preferring_one_address_the_lower_name_keeps_it_and_the_peer_is_followed() -> None:
    sup = stack(P, "supervisor")
    rival_node = node_with(P.plant, preferred_address=39, address_range_first=39, address_range_last=39)
    rival = stack(P, "plant", rival_node)
    watcher = stack(P, "plant", node_with(P.plant, identity_number=99, preferred_address=10, address_range_first=10, address_range_last=10))
    bus = Bus(rival, watcher, sup)
    bus.start()
    bus.run(0.6)
    assert rival.address == 39 and rival.can_send  # not arbitrary-capable, lower NAME: keeps it
    assert sup.address == 128 and sup.can_send  # arbitrary-capable: moved
    assert watcher.peer_address(SUP.value) == 128 and watcher.peer_address(rival_node.name.name().value) == 39
    assert watcher.claimer.name_at(39) == rival_node.name.name().value


def test_claimer_refuses_bad_addresses() -> None:
    with pytest.raises(ValueError, match="preferred address 254"):
        AddressClaimer(SUP, 254)
    with pytest.raises(ValueError, match="reversed"):
        AddressClaimer(SUP, 39, (200, 100))
