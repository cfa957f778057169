"""``ess trace decode/check/busload`` speaking J1939 (issue 18 item 4): traces synthesised with the
project's own J1939 stack (ess/j1939, on its lockstep bus), then damaged - a lost packet, an
out-of-sequence packet, a late packet - and checked: a wrong-sequence packet ends the session and
is never stitched into a message."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ess.e2e import e2e_crc
from ess.j1939.address import address_claimed_frame, request_frame
from ess.j1939.dtc import Dtc, encode_dm
from ess.j1939.ids import PGN_DM1, PGN_SOFT, PGN_TP_CM, PGN_TP_DT, make_id, parse_id, with_source
from ess.j1939.lockstep import Bus, node_with, params, stack
from ess.j1939.tp import CM_CTS, CM_EOMA, CM_RTS, bam_frames
from ess.messages import load_codec
from tools.trace import io as trace_io
from tools.trace.busload import measure_bus_load, nominal_bus_load, nominal_j1939_load
from tools.trace.check import KINDS, TraceChecker
from tools.trace.decode import FrameFormatter, write_lines
from tools.trace.io import DATA
from tools.trace.j1939 import J1939_PGNS
from tools.trace.synth import synth_j1939, synth_messages

CODEC = load_codec()
P = params()
T0 = 1_700_000_000.0
FAULTS = {"starter_lockout", "et1_stale", "battery_low_at_crank", "start_failed_stall"}  # 4 DTCs: 18 bytes, TP.BAM of 3 packets


def lockstep_trace(seconds: float = 3.5, faults: set[str] = FAULTS) -> list[trace_io.Frame]:
    sup, plant = stack(P, "supervisor"), stack(P, "plant")
    bus = Bus(sup, plant)
    bus.start()
    sup.set_faults(set(faults), 0.0)
    bus.run(seconds)
    return [(T0 + t, f.can_id, True, DATA, len(f.data), f.data) for t, _w, f in bus.log]


def check(frames: list[trace_io.Frame]):  # noqa: ANN201
    return TraceChecker(CODEC).feed_all(frames)


def kinds(rep) -> list[tuple[str, float]]:  # noqa: ANN001
    return [(f.kind, round(f.timestamp - T0, 6)) for f in rep.faults]


def decoded(frames: list[trace_io.Frame]) -> list[str]:
    out = io.StringIO()
    write_lines(frames, FrameFormatter(CODEC), out)
    return out.getvalue().splitlines()


def dt_indices(frames: list[trace_io.Frame], session: int = 0, sa: int = 39) -> list[int]:
    """Indices of the TP.DT frames of the ``session``-th BAM of ``sa``."""
    cms = [i for i, f in enumerate(frames) if parse_id(f[1]).pgn == PGN_TP_CM and f[1] & 0xFF == sa]
    start = cms[session]
    end = cms[session + 1] if session + 1 < len(cms) else len(frames)
    return [i for i in range(start, end) if parse_id(frames[i][1]).pgn == PGN_TP_DT and frames[i][1] & 0xFF == sa]


# --------------------------------------------------------------------------- clean traces


def test_clean_multi_dtc_dm1_trace_reassembles_with_names_and_no_fault() -> None:
    fr = lockstep_trace()
    rep = check(fr)
    assert rep.faults == []
    j = rep.j1939
    assert j["claims"] == 2 and j["addresses"] == {"0": "PLANT", "39": "SUPERVISOR"}
    assert j["tp_completed"] == {"bam": 4} and j["tp_dropped"] == 0  # DM1 at 0.25 s (claim stood) and each second after
    dm = j["last_dm"]["DM1 sa=39(SUPERVISOR)"]
    assert dm["via"] == "TP.BAM" and dm["lamps"] == ["amber_warning"]
    table = P.dtc_table("supervisor")
    assert sorted((d["spn"], d["fmi"], d["oc"], d["name"]) for d in dm["dtcs"]) == sorted((table[k].spn, table[k].fmi, 1, table[k].name) for k in FAULTS)
    lines = decoded(fr)
    dm1 = [x for x in lines if " DM1 " in x and "SUPERVISOR" in x]
    assert len(dm1) == 4 and all("via=TP.BAM size=18 lamps=amber_warning dtcs=4:" in x for x in dm1)
    assert 'SPN=520192 FMI=31 OC=1 "Starter lockout' in dm1[0]
    claim = next(x for x in lines if "AddressClaimed" in x and "sa=39" in x)
    assert "(SUPERVISOR) aac=1 ig=2 vsi=0 vs=0 func=128 fi=0 ecu=0 mfr=2047 id=2" in claim


def test_single_frame_dm1_and_dm2_decode_to_lamps_and_dtcs() -> None:
    one = encode_dm({"red_stop"}, [Dtc(520224, 9, 3)])
    fr = [
        (T0, make_id(6, PGN_DM1, 0), True, DATA, 8, one),
        (T0 + 1, make_id(6, 65227, 0), True, DATA, 8, encode_dm(set(), [])),
    ]
    lines = decoded(fr)
    assert lines[0].split(None, 2)[1:] == ["DM1", 'sa=0(PLANT) lamps=red_stop dtcs=1: SPN=520224 FMI=9 OC=3 "Actuator watchdog trip: supervisor commands stopped arriving, starter and fuel to the safe state"']
    assert lines[1].endswith("DM2              sa=0(PLANT) lamps=off dtcs=0")


# --------------------------------------------------------------------------- damaged TP sessions


def test_a_lost_packet_is_one_missing_packet_fault_and_no_message() -> None:
    fr = lockstep_trace()
    dts = dt_indices(fr, 1)
    lost = fr[dts[1]]
    third = fr[dts[2]]
    del fr[dts[1]]
    rep = check(fr)
    assert kinds(rep) == [("tp_missing_packet", round(third[0] - T0, 6))]
    f = rep.faults[0]
    assert f.message == "sa=39" and "packet 3 where 2 was due" in f.detail and "never stitched" in f.detail
    assert f.frame == dts[2]  # 1-based frame number of the packet that showed the loss (one frame was removed before it)
    assert rep.j1939["tp_completed"] == {"bam": 3} and rep.j1939["tp_dropped"] == 1
    lines = decoded(fr)
    drop = [x for x in lines if "TP.drop" in x]
    assert len(drop) == 1 and "missing_packet" in drop[0]
    assert sum(" DM1 " in x and "via=TP.BAM" in x for x in lines) == 3  # the damaged session gives no DM1
    assert lost[0] not in [float(x.split()[0]) for x in lines]


@pytest.mark.parametrize("how", ["swap", "repeat"])
def test_an_out_of_sequence_packet_drops_the_session_never_stitches_it(how: str) -> None:
    fr = lockstep_trace()
    dts = dt_indices(fr, 2)
    if how == "swap":  # packets 2 and 3 exchanged (their times kept in order)
        a, b = fr[dts[1]], fr[dts[2]]
        fr[dts[1]], fr[dts[2]] = a[:5] + (b[5],), b[:5] + (a[5],)
        at = fr[dts[1]][0]
    else:  # packet 2 sent again before packet 3, 50 ms on (a retransmission a watcher must not take in)
        again = fr[dts[1]]
        at = again[0] + 0.05
        third = fr[dts[2]]
        fr[dts[2]] = (third[0] + 0.05,) + third[1:]
        fr = sorted(fr + [(at,) + again[1:]], key=lambda f: f[0])
    rep = check(fr)
    assert [k for k, _ in kinds(rep)] == ["tp_out_of_sequence"]
    assert rep.faults[0].timestamp == pytest.approx(at)
    assert rep.j1939["tp_completed"] == {"bam": 3}  # the damaged session is dropped
    # whatever was reassembled is exactly what the stack sent: no message carries stitched data
    msgs = [x for x in decoded(fr) if " DM1 " in x and "via=TP.BAM" in x]
    assert len(set(m.split(None, 1)[1] for m in msgs)) == 1


def test_late_packets_bam_spacing_and_t1_timeout() -> None:
    fr = lockstep_trace()
    dts = dt_indices(fr, 1)
    prev, late = fr[dts[1]], fr[dts[2]]
    fr[dts[2]] = (late[0] + 0.2,) + late[1:]  # ~250 ms after packet 2: beyond J1939-21's 200 ms, within T1
    rep = check(sorted(fr, key=lambda f: f[0]))
    assert [(k, t) for k, t in kinds(rep)] == [("bam_spacing", round(late[0] + 0.2 - T0, 6))]
    assert f"packet 3 {(late[0] + 0.2 - prev[0]) * 1e3:.1f} ms after the previous frame" in rep.faults[0].detail
    assert rep.j1939["tp_completed"] == {"bam": 4}  # late but whole: reassembled
    fr2 = lockstep_trace()
    dts = dt_indices(fr2, 1)
    prev, late = fr2[dts[1]], fr2[dts[2]]
    fr2[dts[2]] = (late[0] + 0.8,) + late[1:]  # ~850 ms, before the next DM1: T1 (750 ms) ran out first
    rep = check(sorted(fr2, key=lambda f: f[0]))
    assert kinds(rep) == [("tp_timeout", round(prev[0] + 0.75 - T0, 6))]
    assert "T1 (750 ms) ran out after packet 2 of 3" in rep.faults[0].detail
    assert rep.j1939["tp_completed"] == {"bam": 3}


def test_bam_too_fast_and_a_new_session_over_an_open_one() -> None:
    data = encode_dm({"amber_warning"}, [Dtc(520192 + k, 31) for k in range(4)])
    frames = bam_frames(PGN_DM1, data, 39)
    fast = [(T0 + 0.03 * k, f.can_id, True, DATA, 8, f.data) for k, f in enumerate(frames)]  # 30 ms apart
    rep = check(fast)
    assert [k for k, _ in kinds(rep)] == ["bam_spacing"] * 3
    over = [(T0 + 0.05 * k, f.can_id, True, DATA, 8, f.data) for k, f in enumerate(frames[:2])]
    over += [(T0 + 0.1 + 0.05 * k, f.can_id, True, DATA, 8, f.data) for k, f in enumerate(frames)]
    rep = check(over)
    assert kinds(rep) == [("tp_superseded", 0.1)]
    assert rep.j1939["tp_completed"] == {"bam": 1}


def cmdt(hold_s: float | None = None) -> list[trace_io.Frame]:
    """A CMDT session of SOFT from 0 to 39 (RTS, CTS, DT..., EOMA), optionally with a CTS hold that is never released."""
    payload = bytes((1,)) + b"ess-plant 0.1.0 with a longer text*"
    n = -(-len(payload) // 7)

    def cm(sa: int, da: int, b: bytes) -> tuple[int, bytes]:
        return make_id(7, PGN_TP_CM, sa, da), b + PGN_SOFT.to_bytes(3, "little")

    out = []
    t = T0
    cid, d = cm(0, 39, bytes((CM_RTS, len(payload), 0, n, 0xFF)))
    out.append((t, cid, True, DATA, 8, d))
    t += 0.01
    if hold_s is not None:
        cid, d = cm(39, 0, bytes((CM_CTS, 0, 1, 0xFF, 0xFF)))
        out.append((t, cid, True, DATA, 8, d))
        t += hold_s
        out.append((t, make_id(6, 65262, 0), True, DATA, 8, bytes(8)))  # some later frame on the bus (ET1 from 0)
        return out
    cid, d = cm(39, 0, bytes((CM_CTS, n, 1, 0xFF, 0xFF)))
    out.append((t, cid, True, DATA, 8, d))
    for k in range(n):
        t += 0.005
        out.append((t, make_id(7, PGN_TP_DT, 0, 39), True, DATA, 8, bytes((k + 1,)) + payload[7 * k : 7 * k + 7].ljust(7, b"\xff")))
    cid, d = cm(39, 0, bytes((CM_EOMA, len(payload), 0, n, 0xFF)))
    out.append((t + 0.005, cid, True, DATA, 8, d))
    return out


def test_cmdt_reassembles_and_a_cts_hold_times_out_after_t4() -> None:
    rep = check(cmdt())
    assert rep.faults == [] and rep.j1939["tp_completed"] == {"cmdt": 1}
    soft = [x for x in decoded(cmdt()) if " SOFT " in x]
    assert len(soft) == 1 and 'da=39 via=TP.CMDT size=36 fields=1 "ess-plant 0.1.0 with a longer text"' in soft[0]
    rep = check(cmdt(hold_s=1.2))
    assert kinds(rep) == [("tp_timeout", round(0.01 + 1.05, 6))]
    assert "T4 (1050 ms)" in rep.faults[0].detail
    assert not check(cmdt(hold_s=1.0)).faults  # within T4; the trace ends with the session open: not a fault


def test_a_trace_that_starts_inside_a_bam_is_not_faulted() -> None:
    fr = lockstep_trace()
    dts = dt_indices(fr, 1)
    rep = check(fr[dts[1] :])  # starts with packet 2 of a session announced before the recording
    assert rep.faults == [] and rep.j1939["tp_packets_before_first_announcement"] == 2


# --------------------------------------------------------------------------- address claims and matching by PGN


def _dbc(names: tuple[str, ...], seconds: float) -> list[trace_io.Frame]:
    return [trace_io.message_to_frame(m) for m in synth_messages(CODEC, seconds, t0=T0, names=names)]


def test_proprietary_messages_follow_the_supervisors_claim_and_keep_the_nominal_crc_data_id() -> None:
    """A higher-priority NAME takes 39: the supervisor moves to 128; its frames from 128 decode as
    SUP_* with the CRC over the DBC identifier; frames of its PGNs still from 39 are not its."""
    rival = node_with(P.supervisor, identity_number=0, arbitrary_address_capable=False)
    assert rival.name.name().value < P.supervisor.name.name().value
    sup = stack(P, "supervisor")
    bus = Bus(sup, stack(P, "plant"))
    bus.start()
    bus.run(0.5)
    bus.put([address_claimed_frame(rival.name.name(), 39)], "rival")
    bus.run(0.5)
    assert sup.source_address == 128
    j = [(T0 + t, f.can_id, True, DATA, len(f.data), f.data) for t, _w, f in bus.log]
    t_move = next(f[0] for f in j if f[1] & 0xFF == 128)
    dbc = _dbc(("SUP_ESS_STATUS", "PLANT_MACHINE"), 1.0)
    moved = [(f[0], with_source(f[1], 128) if f[0] >= t_move and f[1] & 0xFF == 39 else f[1], *f[2:]) for f in dbc]
    ghost = (t_move + 0.05, CODEC.by_name["SUP_ESS_STATUS"].frame_id, True, DATA, 8, bytes(8))  # from 39, now the rival's
    fr = sorted(j + moved + [ghost], key=lambda f: f[0])
    rep = check(fr)
    assert [(f.kind, f.message) for f in rep.faults] == [("unknown_id", "0x18FF2127")]
    assert "comes from address 39; SUPERVISOR is at 128" in rep.faults[0].detail
    assert rep.messages["SUP_ESS_STATUS"].frames == 10  # before and after the move, one message, counter continuous
    assert rep.j1939["addresses"] == {"0": "PLANT", "39": "NAME 0x%016X" % rival.name.name().value, "128": "SUPERVISOR"}
    lines = decoded(fr)
    after = [x for x in lines if "SUP_ESS_STATUS" in x and float(x.split()[0]) > t_move]
    assert after and all("sa=128(SUPERVISOR) Crc=" in x and "!bad_crc" not in x for x in after)
    assert any(x.split()[1] == "unknown" and "18FF2127" in x for x in lines)
    # the CRC is over the nominal identifier: computed over the moved one it is a bad CRC
    f = next(x for x in moved if x[1] & 0xFF == 128)
    assert f[5][0] == e2e_crc(CODEC.by_name["SUP_ESS_STATUS"].frame_id, f[5]) != e2e_crc(f[1], f[5])


def test_table_plot_and_export_frames_follow_the_claims() -> None:
    """The decode table (and plot/export, through dbc_frames) take a moved sender's frames as its
    message, and a standard PGN only from the DBC's address (one column, one sender)."""
    from tools.trace.decode import write_table
    from tools.trace.j1939 import dbc_frames

    sup = P.supervisor.name.name()
    st = _dbc(("SUP_ESS_STATUS",), 1.0)
    moved = [(f[0], with_source(f[1], 130) if f[0] >= T0 + 0.5 else f[1], *f[2:]) for f in st]
    eec1_other = [(f[0] + 0.001, with_source(f[1], 3), *f[2:]) for f in _dbc(("EEC1",), 0.1)]
    claim = (T0 + 0.45, address_claimed_frame(sup, 130).can_id, True, DATA, 8, sup.to_bytes())
    fr = sorted(moved + eec1_other + [claim], key=lambda f: f[0])
    assert [md.name for _f, md in dbc_frames(fr, CODEC)] == ["SUP_ESS_STATUS"] * 10
    out = io.StringIO()
    assert write_table(fr, CODEC, {"SUP_ESS_STATUS": ["EssState"], "EEC1": ["EngineSpeed"]}, out, csv=True) == 10
    assert all(row.split(",")[2] == "" for row in out.getvalue().splitlines()[1:])  # EEC1 from 3 is not the DBC's EEC1


def test_standard_pgn_from_another_address_decodes_under_its_sender() -> None:
    eec1 = _dbc(("EEC1",), 0.2)
    other = [(f[0] + 0.001, with_source(f[1], 3), *f[2:]) for f in eec1]  # a second engine controller at 3
    fr = sorted(eec1 + other, key=lambda f: f[0])
    rep = check(fr)
    assert rep.faults == []
    assert rep.messages["EEC1"].frames == 10 and rep.messages["EEC1@3"].frames == 10
    lines = decoded(fr)
    assert lines[0].split()[1:3] != ["EEC1", "sa=0"]  # no claims, DBC address: the old line
    assert lines[1].split()[1:3] == ["EEC1", "sa=3"] and "EngineSpeed=" in lines[1]


def test_claim_faults_conflict_unclaimed_source_and_cannot_claim() -> None:
    a = P.plant.name.name()
    b = node_with(P.plant, identity_number=9).name.name()  # another fixed-address engine NAME, lower priority
    fr = [
        (T0, *address_claimed_frame(a, 0)[:1], True, DATA, 8, a.to_bytes()),
        (T0 + 0.1, *address_claimed_frame(b, 0)[:1], True, DATA, 8, b.to_bytes()),  # b contests 0 and loses ...
        (T0 + 0.2, *address_claimed_frame(a, 0)[:1], True, DATA, 8, a.to_bytes()),  # a defends; b never yields
        (T0 + 0.6, make_id(6, 65262, 77), True, DATA, 8, bytes(8)),  # ET1 from 77: nobody claimed 77
        (T0 + 1.6, make_id(6, 65262, 77), True, DATA, 8, bytes(8)),
        (T0 + 1.7, *request_frame(60928, 254)[:1], True, DATA, 3, (60928).to_bytes(3, "little")),  # from the null address: allowed
        (T0 + 1.8, *address_claimed_frame(b, 254)[:1], True, DATA, 8, b.to_bytes()),  # b: Cannot Claim
    ]
    rep = check(fr)
    got = [(f.kind, f.message, round(f.timestamp - T0, 6), f.count, f.frame) for f in rep.faults]
    assert got == [
        ("address_conflict", "address 0", 0.1, 1, 2),
        ("unclaimed_source", "sa=77", 0.6, 2, 4),
        ("cannot_claim", "NAME 0x%016X" % b.value, 1.8, 1, 7),
    ]
    # a contest the loser yields within 250 ms is no fault
    fine = fr[:2] + [(T0 + 0.15, *address_claimed_frame(b, 254)[:1], True, DATA, 8, b.to_bytes())]
    assert [f.kind for f in check(fine).faults] == ["cannot_claim"]


def test_requests_and_nack_decode_to_what_was_asked() -> None:
    plant = stack(P, "plant")
    bus = Bus(plant)
    bus.start()
    bus.run(0.3)
    bus.put([request_frame(PGN_SOFT, 249, 0)], "tool")
    bus.put([request_frame(65000, 249, 0)], "tool")  # not supported: NACK
    bus.run(0.2)
    fr = [(T0 + t, f.can_id, True, DATA, len(f.data), f.data) for t, _w, f in bus.log]
    lines = decoded(fr)
    assert any(x.split(None, 2)[1:] == ["Request", "sa=249 da=0 pgn=65242(SOFT)"] for x in lines)
    assert any('SOFT             sa=0(PLANT) via=TP.BAM size=17 fields=1 "ess-plant 0.1.0"' in x for x in lines)
    nack = next(x for x in lines if x.split()[1] == "NACK")
    assert "sa=0(PLANT) pgn=65000 requester=249" in nack


# --------------------------------------------------------------------------- bus load


def test_nominal_j1939_load_worst_case_within_40_percent() -> None:
    dbc = nominal_bus_load(CODEC, 500_000)["total_pct"]
    steady = nominal_j1939_load(P, 500_000, requests_per_s=0.0)
    sup = steady["nodes"]["supervisor"]
    assert sup["dtcs_active"] == 24 and sup["dm1_bytes"] == 98 and sup["frames_per_s"] == 15  # TP.CM + 14 TP.DT a second
    assert steady["nodes"]["plant"]["frames_per_s"] == 1
    assert steady["total_pct"] == pytest.approx(100 * 16 * 160 / 500_000)
    worst = nominal_j1939_load(P, 500_000, requests_per_s=1.0)
    assert worst["nodes"]["supervisor"]["tp_capped"] and worst["nodes"]["supervisor"]["tp_frames_per_s"] == 20
    print(f"\nDBC {dbc:.2f} % + J1939 steady {steady['total_pct']:.2f} % / with requests {worst['total_pct']:.2f} % = {dbc + worst['total_pct']:.2f} %")
    assert dbc + worst["total_pct"] <= 40.0


def test_measured_load_of_a_trace_with_the_stacks_traffic() -> None:
    dbc = [trace_io.message_to_frame(m) for m in synth_messages(CODEC, 10.0, t0=T0)]
    j = synth_j1939(10.0, t0=T0, requests_per_s=1.0)
    fr = sorted(dbc + j, key=lambda f: f[0])
    assert check(fr).faults == []  # the stacks' own traffic passes the checker
    rep = measure_bus_load(fr, CODEC, 500_000).to_json()
    nom = nominal_bus_load(CODEC, 500_000)["total_pct"] + nominal_j1939_load(P, 500_000, 1.0)["total_pct"]
    print(f"\nmeasured {rep['total_pct']:.2f} %, nominal worst case {nom:.2f} %")
    assert rep["total_pct"] <= nom + 0.05 and rep["total_pct"] <= 40.0
    assert rep["messages"]["TP.DT@39"]["frames"] > 0 and rep["messages"]["Request@249"]["frames"] > 0


# --------------------------------------------------------------------------- the command line


def test_cli_check_json_and_exit_code_on_a_j1939_trace(tmp_path: Path) -> None:
    fr = lockstep_trace()
    del fr[dt_indices(fr, 1)[1]]
    p = tmp_path / "j.log"
    trace_io.write_candump(p, fr)
    r = subprocess.run([sys.executable, "-m", "ess.cli", "trace", "check", str(p), "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 5, r.stderr
    rep = json.loads(r.stdout)
    assert rep["fault_counts"] == {"tp_missing_packet": 1} and rep["faults"][0]["frame"] is not None
    r = subprocess.run([sys.executable, "-m", "ess.cli", "trace", "check", str(p), "--max", "tp_missing_packet=1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 5 and "1 faults > --max-faults 0" in r.stderr
    r = subprocess.run([sys.executable, "-m", "ess.cli", "trace", "busload", "--dbc-nominal"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "bus total (DBC + J1939)" in r.stdout


# --------------------------------------------------------------------------- hostile input

_frame = st.tuples(
    st.sampled_from(sorted(J1939_PGNS | {0xFF20, 0xF004})),
    st.sampled_from([0, 3, 39, 128, 254, 255]),
    st.sampled_from([0, 39, 255]),
    st.binary(min_size=0, max_size=8),
    st.floats(0.0, 0.3),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(_frame, min_size=1, max_size=40))
def test_random_j1939_frames_never_crash_check_or_decode(frames: list[tuple[int, int, int, bytes, float]]) -> None:
    t = T0
    fr = []
    for pgn, sa, da, data, dt in frames:
        t += dt
        can_id = make_id(6, pgn, sa, da if pgn & 0xFF00 < 0xF000 else 255)
        fr.append((t, can_id, True, DATA, len(data), data))
    rep = check(fr)
    assert rep.frames == len(fr)
    assert all(f.kind in KINDS for f in rep.faults)
    assert len(decoded(fr)) >= len(fr)
