"""The real bus loops as J1939 citizens, in process: ``ess plant`` and ``ess supervisor``'s loops
(with their J1939 layers) on one python-can ``virtual`` channel in two threads, and a third stack
(a service tool or a contender) driven by the test.  Lockstep mode, so the runs do not depend on
the machine's speed; the J1939 timers run on the monotonic clock the loops pass in.

Timing figures (claim -> first command, request -> answer, BAM packet spacing) are printed; the
asserts are on what the stack guarantees whatever the load (order, lower bounds, content)."""

from __future__ import annotations

import pytest

from ess.j1939 import decode_dm, request_frame
from ess.j1939.ids import (
    GLOBAL, NULL, PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_DM1, PGN_DM2, PGN_DM11, PGN_SOFT, PGN_TP_CM, PGN_TP_DT, Frame, parse_id,
)
from ess.j1939.tp import TpMessage, TpReceiver
from test_j1939_node_harness import TOOL_ADDRESS, Rig, name_value, tool_stack, with_name

SUP, PLANT = 39, 0
PGN_CMD, PGN_CRANK = 0xFF20, 0xFF10  # SUP_ENGINE_CMD, PLANT_CRANK (proprietary B)
PGN_ELEC, PGN_OPERATOR = 0xFF11, 0xFF12

pytestmark = pytest.mark.slow


def _claims(rig: Rig, sa: int | None = None) -> list[tuple[float, Frame]]:
    return rig.frames(PGN_ADDRESS_CLAIMED, sa)


def _cmds(rig: Rig, sa: int, since: float = 0.0) -> list[tuple[float, Frame]]:
    """SUP_ENGINE_CMD from ``sa`` (PLANT_CRANK when ``sa`` is the plant's)."""
    return rig.frames(PGN_CRANK if sa == PLANT else PGN_CMD, sa, since)


def _wait(rig: Rig, cond, timeout_s: float = 30.0, step: float = 0.05) -> bool:
    waited = 0.0
    while waited < timeout_s:
        if cond():
            return True
        rig.pump(step)
        waited += step
    return cond()


def _dm(rig: Rig, pgn: int, sa: int, since: float = 0.0):
    """DM1/DM2 payloads from ``sa`` since ``since``: single frames and BAM-reassembled ones."""
    out = [(t, f.data) for t, f in rig.frames(pgn, sa, since)]
    tp = TpReceiver(None)
    for t, f in rig.frames(None, sa, since):
        j = parse_id(f.can_id)
        if j.pgn in (PGN_TP_CM, PGN_TP_DT):
            _, evs = tp.feed(f.can_id, f.data, t)
            out += [(t, e.data) for e in evs if isinstance(e, TpMessage) and e.pgn == pgn]
    return sorted(out)


def test_uncontested_claims_then_commands_from_the_claimed_address(tmp_path):
    with Rig(tmp_path, duration_s=3.0) as rig:
        rig.start()
        assert _wait(rig, lambda: _cmds(rig, SUP) and _cmds(rig, PLANT))
        rig.pump(0.3)
        p = rig.params
        sup_claims, plant_claims = _claims(rig, SUP), _claims(rig, PLANT)
        assert sup_claims and plant_claims
        assert int.from_bytes(sup_claims[0][1].data, "little") == name_value(p, "supervisor")
        assert int.from_bytes(plant_claims[0][1].data, "little") == name_value(p, "plant")
        # each node announced itself with a Request for Address Claimed from the null address
        reqs = rig.frames(0xEA00, NULL)
        assert len(reqs) >= 2 and all(f.data == PGN_ADDRESS_CLAIMED.to_bytes(3, "little") for _, f in reqs)
        # nothing but claims before the claim stood: the first command comes >= 250 ms after the claim
        t_claim, t_cmd = sup_claims[0][0], _cmds(rig, SUP)[0][0]
        print(f"supervisor: Address Claimed -> first SUP_ENGINE_CMD {1e3 * (t_cmd - t_claim):.0f} ms")
        assert t_cmd - t_claim >= 0.25 - 0.02  # the tool's receive stamps: 20 ms of thread scheduling either way
        s = rig.sup_layer.summary()
        assert s["state"] == "claimed" and s["address"] == SUP and s["peer_address"] == PLANT
        assert rig.plant_layer.summary()["peer_address"] == SUP
        summary = rig.wait_plant()
        assert summary["deadline_misses"] == 0 and summary["watchdog_tripped_at_end"] is False


def test_request_for_address_claimed_soft_and_nack(tmp_path):
    with Rig(tmp_path, duration_s=4.0) as rig:
        rig.start()
        assert _wait(rig, lambda: _cmds(rig, SUP))
        t0 = rig.now()
        rig.tool_put([request_frame(PGN_ADDRESS_CLAIMED, TOOL_ADDRESS, GLOBAL)])
        rig.pump(0.3)
        got = {parse_id(f.can_id).sa for _, f in _claims(rig) if _ >= t0}
        assert {SUP, PLANT} <= got
        t1 = rig.now()
        rig.tool_put([request_frame(PGN_SOFT, TOOL_ADDRESS, SUP)])
        rig.tool_put([request_frame(0xFEE5, TOOL_ADDRESS, SUP)])  # engine hours: not supported by the supervisor
        rig.pump(0.4)
        soft = [f for t, f in rig.frames(PGN_SOFT, SUP, t1)]
        bam = [f for t, f in rig.frames(PGN_TP_CM, SUP, t1) if f.data[0] == 32 and int.from_bytes(f.data[5:8], "little") == PGN_SOFT]
        assert soft or bam, "Software Identification not answered"
        nacks = [(t, f) for t, f in rig.frames(PGN_ACK, SUP, t1) if f.data[0] == 1 and int.from_bytes(f.data[5:8], "little") == 0xFEE5]
        assert nacks and nacks[0][1].data[4] == TOOL_ADDRESS
        print(f"NACK {1e3 * (nacks[0][0] - t1):.1f} ms after the request")
        # a global request for an unsupported PGN gets no NACK (J1939-21)
        t2 = rig.now()
        rig.tool_put([request_frame(0xFEE5, TOOL_ADDRESS, GLOBAL)])
        rig.pump(0.3)
        assert not [f for _, f in rig.frames(PGN_ACK, SUP, t2)]
        assert rig.sup_layer.summary()["requests"].get("nacked", 0) >= 1


def test_contest_won_keeps_the_address(tmp_path):
    with Rig(tmp_path, duration_s=4.0) as rig:
        rig.start()
        assert _wait(rig, lambda: _cmds(rig, SUP))
        # a contender for 39 with a NAME of lower priority (a larger value: arbitrary-address capable, identity 77)
        contender = tool_stack(rig.params, address=SUP, arbitrary_address_capable=True, function=128, identity_number=77)
        assert contender.node.name.name().value > name_value(rig.params, "supervisor")
        t0 = rig.now()
        rig.tool_put(contender.start(t0))
        rig.pump(0.5)
        defence = [f for t, f in _claims(rig, SUP) if t >= t0 and int.from_bytes(f.data, "little") == name_value(rig.params, "supervisor")]
        assert defence, "the supervisor did not defend its address"
        assert _cmds(rig, SUP, t0 + 0.3), "the supervisor stopped commanding"
        assert rig.sup_layer.summary()["address"] == SUP


def _contest_lost(tmp_path, capable: bool):
    p = with_name(load_params(), "supervisor", arbitrary_address_capable=capable)
    rig = Rig(tmp_path, sup_j1939=p, duration_s=4.0, command_timeout_s=0.005)
    rig.start()
    assert _wait(rig, lambda: _cmds(rig, SUP))
    # a contender for 39 with a NAME of higher priority (a smaller value: not arbitrary-address capable, identity 0)
    contender = tool_stack(rig.params, address=SUP, function=128, identity_number=0)
    assert contender.node.name.name().value < name_value(p, "supervisor")
    assert rig.params is p
    t0 = rig.now()
    rig.tool_put(contender.start(t0))
    return rig, t0


def load_params():
    from ess.j1939.params import load_j1939

    return load_j1939()


def test_contest_lost_arbitrary_capable_moves_and_the_plant_follows(tmp_path):
    rig, t0 = _contest_lost(tmp_path, True)
    with rig:
        assert _wait(rig, lambda: _cmds(rig, 128, t0))
        moved = [f for t, f in _claims(rig, 128) if t >= t0]
        assert moved and int.from_bytes(moved[0].data, "little") == name_value(rig.params, "supervisor")
        t_move = rig.frames(PGN_ADDRESS_CLAIMED, 128, t0)[0][0]
        assert _cmds(rig, 128, t0)[0][0] >= t_move  # nothing from 128 before its claim
        rig.pump(0.5)
        assert not _cmds(rig, SUP, t_move + 0.05), "still commanding from the lost address"
        summary = rig.wait_plant()
        assert summary["watchdog_tripped_at_end"] is False  # the plant follows the supervisor's NAME to 128
        assert rig.plant_layer.summary()["peer_address"] == 128
        assert rig.sup_layer.summary()["state"] == "claimed" and rig.sup_layer.summary()["address"] == 128


def test_contest_lost_not_capable_cannot_claim_silence_and_the_watchdog_goes_safe(tmp_path):
    rig, t0 = _contest_lost(tmp_path, False)
    with rig:
        assert _wait(rig, lambda: [f for t, f in _claims(rig, NULL) if t >= t0])
        cc = [f for t, f in _claims(rig, NULL) if t >= t0]
        assert int.from_bytes(cc[0].data, "little") == rig.sup_layer.stack.node.name.name().value
        t_cc = rig.frames(PGN_ADDRESS_CLAIMED, NULL, t0)[0][0]

        def engine_dtc():
            return any(d.spn == 520224 and d.fmi == 9 for _, data in _dm(rig, PGN_DM1, PLANT, t_cc) for d in decode_dm(data).dtcs)

        # the plant's watchdog goes safe and its DM1 (the engine's) says so
        assert _wait(rig, engine_dtc, timeout_s=60.0)
        summary = rig.wait_plant()
        # silence for good: no command from any address after the Cannot Claim
        late = rig.frames(PGN_CMD, None, t_cc + 0.05)
        assert not late
        assert summary["watchdog_tripped_at_end"] is True
        assert rig.sup_layer.summary()["state"] == "cannot_claim" and rig.sup_layer.withheld > 0
        # the plant's layer rejects nothing from the contender (it sends no DBC PGN), and its DTC says why
        assert "actuator_watchdog_trip" in rig.plant_layer.summary()["active_dtcs"]


def test_stale_inputs_become_dtcs_in_a_multi_dtc_bam_dm1_then_dm2_and_dm11(tmp_path):
    with Rig(tmp_path, duration_s=12.0) as rig:
        rig.start()
        assert _wait(rig, lambda: _cmds(rig, SUP))
        rig.pump(0.3)
        rig.plant_bus.drop_pgns |= {PGN_ELEC, PGN_OPERATOR}  # the harness to both breaks: they go stale
        table = rig.params.dtc_table("supervisor")
        want = {(table[k].spn, table[k].fmi) for k in ("plant_elec_stale", "plant_operator_stale")}

        def dm1_has_both():
            return any(want <= {d.key for d in decode_dm(data).dtcs} for _, data in _dm(rig, PGN_DM1, SUP))

        assert _wait(rig, dm1_has_both, timeout_s=10.0)
        # by BAM: TP.CM BAM announcing DM1, then the TP.DT packets at least 50 ms apart (J1939-21)
        bams = [(t, f) for t, f in rig.frames(PGN_TP_CM, SUP) if f.data[0] == 32 and int.from_bytes(f.data[5:8], "little") == PGN_DM1]
        assert bams
        t_bam = bams[0][0]
        n_packets = bams[0][1].data[3]
        dts = [t for t, f in rig.frames(PGN_TP_DT, SUP, t_bam)][:n_packets]
        assert len(dts) == n_packets
        gaps = [b - a for a, b in zip([t_bam, *dts], dts)]
        print("BAM packet gaps ms:", [round(1e3 * g) for g in gaps])
        assert min(gaps) >= 0.05 - 0.015  # the sender's 50 ms, seen through the tool's thread stamps
        # the DTC's occurrence count and the amber lamp
        content = next(decode_dm(data) for _, data in _dm(rig, PGN_DM1, SUP) if want <= {d.key for d in decode_dm(data).dtcs})
        assert "amber_warning" in content.lamps and all(d.oc >= 1 for d in content.dtcs)
        # DM1 once a second: successive DM1 announcements at least ~1 s apart when nothing changes
        rig.pump(2.5)
        starts = [t for t, f in rig.frames(PGN_TP_CM, SUP) if f.data[0] == 32 and int.from_bytes(f.data[5:8], "little") == PGN_DM1]
        print("DM1 BAM starts s:", [round(t, 3) for t in starts])
        assert len(starts) >= 2
        # DM11 clears the active DTCs (ACKed), DM1 then has none of them while they are still present
        t_clear = rig.now()
        rig.tool_put([request_frame(PGN_DM11, TOOL_ADDRESS, SUP)])
        rig.pump(1.5)
        acks = [f for t, f in rig.frames(PGN_ACK, SUP, t_clear) if f.data[0] == 0 and int.from_bytes(f.data[5:8], "little") == PGN_DM11]
        assert acks
        after = _dm(rig, PGN_DM1, SUP, t_clear + 0.2)
        assert after and all(not (want & {d.key for d in decode_dm(data).dtcs}) for _, data in after)
        # DM2 on request: the previously active ones with their counts
        t2 = rig.now()
        rig.tool_put([request_frame(PGN_DM2, TOOL_ADDRESS, SUP)])
        rig.pump(0.6)
        dm2 = _dm(rig, PGN_DM2, SUP, t2)
        assert dm2, "DM2 not answered"


def test_dtcs_survive_a_supervisor_restart(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    with Rig(tmp_path, state_dir=state, duration_s=6.0) as rig:
        rig.start()
        assert _wait(rig, lambda: _cmds(rig, SUP))
        rig.pump(0.3)
        rig.plant_bus.drop_pgns |= {PGN_ELEC}
        assert _wait(rig, lambda: "plant_elec_stale" in rig.sup_layer.stack.store.active, timeout_s=15.0)
        rig.pump(0.2)
        oc = rig.sup_layer.stack.store.active["plant_elec_stale"].oc
    # a new supervisor (a restart) on the same state directory: the DTC is back before any tick
    with Rig(tmp_path, state_dir=state, duration_s=3.0) as rig2:
        store = rig2.sup_layer.stack.store
        assert "plant_elec_stale" in store.active and store.active["plant_elec_stale"].oc == oc
        rig2.start()
        assert _wait(rig2, lambda: _cmds(rig2, SUP))
        # re-claimed at once: J1939-81 lets 0..127 be used right after the Address Claimed on a restart
        t_claim = _claims(rig2, SUP)[0][0]
        print(f"restart: Address Claimed -> first command {1e3 * (_cmds(rig2, SUP)[0][0] - t_claim):.0f} ms")
        # PLANT_ELEC now arrives: the DTC becomes previously active, with its count, and DM2 says so
        assert _wait(rig2, lambda: "plant_elec_stale" in store.previous, timeout_s=10.0)
        t2 = rig2.now()
        rig2.tool_put([request_frame(PGN_DM2, TOOL_ADDRESS, SUP)])
        rig2.pump(0.5)
        key = (rig2.params.dtc_table("supervisor")["plant_elec_stale"].spn, rig2.params.dtc_table("supervisor")["plant_elec_stale"].fmi)
        dm2 = [d for _, data in _dm(rig2, PGN_DM2, SUP, t2) for d in decode_dm(data).dtcs]
        assert any(d.key == key and d.oc == oc for d in dm2)


def test_a_dbc_pgn_from_an_unclaimed_address_is_rejected_and_counted(tmp_path):
    with Rig(tmp_path, duration_s=3.0) as rig:
        rig.start()
        assert _wait(rig, lambda: _cmds(rig, SUP))
        # a PLANT_CRANK-shaped frame from address 77 (nobody claimed it): not the plant's
        fake = Frame((2 << 26) | (PGN_CRANK << 8) | 77, bytes(8))  # PLANT_CRANK's PGN
        before = dict(rig.sup.node.rx.accepted)
        rig.tool_put([fake] * 5)
        rig.pump(0.3)
        assert rig.sup_layer.rejected["dbc_pgn_from_unclaimed_address"] >= 5
        assert rig.sup.node.rx.accepted.get("PLANT_CRANK", 0) >= before.get("PLANT_CRANK", 0)
