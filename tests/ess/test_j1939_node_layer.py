"""The network-management layer alone (ess/j1939/netlayer.py), pure: identifiers and time in,
identifiers and frames out - the rules the bus processes rely on, without a bus."""

from __future__ import annotations

import dataclasses

from ess.j1939 import J1939Stack, address_claimed_frame, request_frame
from ess.j1939.ids import NULL, PGN_ADDRESS_CLAIMED, parse_id, with_source
from ess.j1939.netlayer import build_layer
from ess.j1939.params import load_j1939
from ess.messages import load_codec

CODEC = load_codec()
MSGS = [(m.frame_id, m.sender) for m in CODEC.by_name.values()]
ID = {n: m.frame_id for n, m in CODEC.by_name.items()}
P = load_j1939()


def _layers():
    sup, plant = build_layer("SUPERVISOR", MSGS, P), build_layer("PLANT", MSGS, P)
    return sup, plant


def _deliver(frames, *layers, t):
    """Every frame to every layer (the others' answers too), as a bus would."""
    pending = list(frames)
    while pending:
        f = pending.pop(0)
        for layer in layers:
            _, out = layer.on_frame(f.can_id, f.data, t)
            pending += out


def _claimed():
    sup, plant = _layers()
    _deliver(sup.start(0.0) + plant.start(0.0), sup, plant, t=0.0)
    _deliver(sup.poll(0.3) + plant.poll(0.3), sup, plant, t=0.3)
    return sup, plant


def test_application_frames_are_withheld_until_the_claim_stands():
    sup, _ = _layers()
    sup.start(0.0)
    assert sup.tx_id(ID["SUP_ENGINE_CMD"]) is None and sup.withheld == 1
    sup.poll(0.249)
    assert sup.tx_id(ID["SUP_ENGINE_CMD"]) is None
    sup.poll(0.255)  # the layer looks at the stack's timers every 5 ms (POLL_EVERY_S)
    assert sup.tx_id(ID["SUP_ENGINE_CMD"]) == ID["SUP_ENGINE_CMD"]  # at the preferred (the DBC's) address: unchanged


def test_start_asks_every_node_for_its_claim_from_the_null_address():
    sup, _ = _layers()
    out = sup.start(0.0)
    assert out[0] == request_frame(PGN_ADDRESS_CLAIMED, NULL)
    assert parse_id(out[1].can_id).pgn == PGN_ADDRESS_CLAIMED and parse_id(out[1].can_id).sa == 39


def test_peer_frames_are_mapped_to_the_dbc_identifier_only_from_the_peers_claimed_address():
    sup, plant = _claimed()
    assert sup.peer_address == 0 and plant.peer_address == 39
    crank = ID["PLANT_CRANK"]
    assert sup.on_frame(crank, bytes(8), 1.0) == (crank, [])
    # the same PGN from an address nobody claimed: rejected, counted with its reason
    assert sup.on_frame(with_source(crank, 77), bytes(8), 1.0) == (None, [])
    assert sup.rejected == {"dbc_pgn_from_unclaimed_address": 1}
    # an identifier of no DBC PGN goes on unchanged (the receive path counts it as unknown)
    assert sup.on_frame(0x18FEF100, bytes(8), 1.0) == (0x18FEF100, [])
    # own PGN from the own address: handed on (the receive path tells echo from conflict)
    assert sup.on_frame(ID["SUP_ENGINE_CMD"], bytes(8), 1.0) == (ID["SUP_ENGINE_CMD"], [])


def test_after_a_lost_contest_the_node_sends_from_its_new_address_and_the_peer_follows():
    sup, plant = _claimed()
    base = P.supervisor
    rival = dataclasses.replace(base, name=dataclasses.replace(base.name, arbitrary_address_capable=False, identity_number=0))
    _deliver([address_claimed_frame(rival.name.name(), 39)], sup, plant, t=1.0)
    assert sup.state == "claiming" and sup.tx_id(ID["SUP_ENGINE_CMD"]) is None
    _deliver(sup.poll(1.3), sup, plant, t=1.3)
    assert sup.address == 128
    cmd = ID["SUP_ENGINE_CMD"]
    assert sup.tx_id(cmd) == with_source(cmd, 128)
    # the plant follows the supervisor's NAME: 128 maps back to the DBC's identifier, 39 is refused
    assert plant.peer_address == 128
    assert plant.on_frame(with_source(cmd, 128), bytes(8), 1.4) == (cmd, [])
    assert plant.on_frame(cmd, bytes(8), 1.4) == (None, [])
    assert plant.rejected["dbc_pgn_from_unclaimed_address"] == 1


def test_the_payload_and_so_the_e2e_crc_is_never_touched():
    """The layer maps identifiers only: a SUP_ENGINE_CMD sent from 128 carries the CRC over the
    DBC's nominal identifier (the E2E data ID is per message), and checks at the plant after the
    layer mapped it back."""
    sup, plant = _claimed()
    base = P.supervisor
    rival = dataclasses.replace(base, name=dataclasses.replace(base.name, arbitrary_address_capable=False, identity_number=0))
    _deliver([address_claimed_frame(rival.name.name(), 39)], sup, plant, t=1.0)
    _deliver(sup.poll(1.3), sup, plant, t=1.3)
    md = CODEC.by_name["SUP_ENGINE_CMD"]
    values = {s.name: max(s.minimum or 0, 0) for s in md.signals if s.name not in ("Crc", "Counter")}
    data = CODEC.encode("SUP_ENGINE_CMD", values, counter=3)
    on_bus = sup.tx_id(md.frame_id)
    assert on_bus == with_source(md.frame_id, 128) != md.frame_id
    mapped, _ = plant.on_frame(on_bus, data, 1.4)
    assert mapped == md.frame_id and CODEC.check_crc(CODEC.by_id[mapped], data)


def test_a_restart_re_claims_its_address_and_may_use_0_to_127_at_once():
    sup, _ = _layers()
    sup.start(5.0, 39, immediate=True)
    assert sup.can_send and sup.tx_id(ID["SUP_ENGINE_CMD"]) == ID["SUP_ENGINE_CMD"]
    sup2, _ = _layers()
    sup2.start(5.0, 130, immediate=True)  # 128..247 always waits the 250 ms (J1939-81)
    assert not sup2.can_send and sup2.tx_id(ID["SUP_ENGINE_CMD"]) is None


def test_own_echoes_of_j1939_frames_are_dropped_but_a_null_address_request_is_not_an_echo():
    sup, plant = _layers()
    out = sup.start(0.0)
    claim = out[1]
    assert sup.on_frame(claim.can_id, claim.data, 0.01) == (None, []) and sup.own_echoes == 1
    # the plant's own start request is the same frame as ours: answered (our claim again), not swallowed
    req = plant.start(0.0)[0]
    _, answer = sup.on_frame(req.can_id, req.data, 0.02)
    assert answer and parse_id(answer[0].can_id).pgn == PGN_ADDRESS_CLAIMED


def test_faults_become_dtcs_and_a_repeated_set_is_a_no_op():
    sup, _ = _claimed()
    sup.set_faults(frozenset({"plant_elec_stale", "starter_lockout"}), 1.0)
    v = sup.stack.store.version
    for _ in range(5):
        sup.set_faults(frozenset({"plant_elec_stale", "starter_lockout"}), 1.1)
    assert sup.stack.store.version == v and set(sup.stack.store.active) == {"plant_elec_stale", "starter_lockout"}
    out = sup.poll(1.2)  # DM1 on change at once: two DTCs, by BAM (TP.CM first)
    assert out and parse_id(out[0].can_id).pgn == 0xEC00 and out[0].data[0] == 32


def test_a_contender_stack_is_not_a_peer():
    """The third stack (a tool at 249) is learnt, but only the peer's NAME maps DBC PGNs."""
    sup, plant = _claimed()
    base = P.supervisor
    tool = J1939Stack(dataclasses.replace(base, name=dataclasses.replace(base.name, function=129, identity_number=99), preferred_address=249, address_range_first=249, address_range_last=249), P.timing, {})
    _deliver(tool.start(2.0), sup, plant, t=2.0)
    assert sup.summary()["peers"] and sup.peer_address == 0
    assert sup.on_frame(with_source(ID["PLANT_CRANK"], 249), bytes(8), 2.1) == (None, [])


def test_flapping_faults_give_whole_bam_sessions_only():
    """DTCs changing every 100 ms (flapping inputs): every DM1 BAM that goes out is whole - an
    announcement, then all its packets in order - as a watching receiver (a kernel socket) sees it."""
    from ess.j1939.tp import TpDrop, TpMessage, TpReceiver

    sup, _ = _claimed()
    watcher = TpReceiver(None)
    sets = [frozenset({"plant_elec_stale", "plant_operator_stale", "et1_stale"}), frozenset({"plant_operator_stale", "et1_stale"})]
    got, drops = [], []
    t = 0.3
    for k in range(2500):  # 5 s at 2 ms
        t = round(0.3 + 0.002 * k, 6)
        if k % 50 == 0:
            sup.set_faults(sets[(k // 50) % 2], t)
        for f in sup.poll(t):
            if parse_id(f.can_id).pgn in (0xEC00, 0xEB00):
                _, evs = watcher.feed(f.can_id, f.data, t)
                got += [e for e in evs if isinstance(e, TpMessage)]
                drops += [e for e in evs if isinstance(e, TpDrop)]
        _, evs = watcher.poll(t)
        drops += [e for e in evs if isinstance(e, TpDrop)]
    assert not drops, drops[:3]
    assert len(got) >= 20 and all(len(m.data) in (10, 14) for m in got)
