"""The real ``ess plant`` and ``ess supervisor`` processes as J1939 citizens, across processes:
udp_multicast inside a private network namespace (as tests/system/test_procs_lockstep.py), with a
third process - a J1939 stack of ess.j1939 on its own python-can bus - as a service tool at 249 or a
contender, which records every frame it sees.

Checked: both claims and the Request for Address Claimed that precedes them; requests answered
(Address Claimed, Software Identification, DM1) and NACKed (an unsupported PGN to the supervisor);
a contest for the supervisor's address by a higher-priority NAME - moved to 128 and followed by the
plant when arbitrary-address capable, Cannot Claim and silence (the plant's watchdog safe, its DM1
with the engine's DTC) when not; a real fault (the plant gone: every input stale) as a multi-DTC
DM1 by BAM, and the same DTCs in DM1 after the supervisor was killed and restarted on its state.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ess.j1939 import decode_dm
from ess.j1939.ids import NULL, PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_DM1, PGN_DM2, PGN_SOFT, PGN_TP_CM, PGN_TP_DT, parse_id
from ess.j1939.params import load_j1939
from ess.j1939.tp import TpMessage, TpReceiver
from tools.process_pair import UDP_ARGS, NetNamespace, netns_unavailable_reason

_REASON = netns_unavailable_reason()
pytestmark = [
    pytest.mark.netns,
    pytest.mark.slow,
    pytest.mark.skipif(_REASON is not None, reason=f"no private network namespace: {_REASON}"),
]

ROOT = Path(__file__).resolve().parents[2]
SUP, PLANT, TOOL = 39, 0, 249
PGN_CMD = 0xFF20  # SUP_ENGINE_CMD
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}

#: The third node: a J1939 stack (ess.j1939) on udp_multicast; a plan of (t_s, action, args).
TOOL_SRC = r'''
import dataclasses, json, sys, time
import can
from ess.j1939 import J1939Stack, request_frame
from ess.j1939.params import load_j1939
cfg = json.loads(sys.argv[1])
p = load_j1939(*cfg.get("j1939", []))
base = p.supervisor
a = cfg["address"]
node = dataclasses.replace(base, name=dataclasses.replace(base.name, **cfg["name"]), preferred_address=a, address_range_first=a, address_range_last=a)
st = J1939Stack(node, p.timing, {}, None)
bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", hop_limit=0, receive_own_messages=False)
t0 = time.monotonic()
log = []
def put(frames):
    for f in frames:
        bus.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))
plan = sorted(cfg["plan"], key=lambda x: x[0])
print("tool ready", flush=True)
while True:
    now = time.monotonic() - t0
    if now >= cfg["duration_s"]:
        break
    while plan and plan[0][0] <= now:
        _, what, args = plan.pop(0)
        if what == "claim":
            put(st.start(now))
        elif what == "request":
            put([request_frame(args[0], a, args[1])])
    m = bus.recv(0.005)
    now = time.monotonic() - t0
    if m is not None and m.is_extended_id:
        log.append([now, m.arbitration_id, bytes(m.data).hex()])
        put(st.on_frame(m.arbitration_id, bytes(m.data), now))
    put(st.poll(now))
bus.shutdown()
json.dump({"log": log, "state": st.state}, open(cfg["out"], "w"))
'''


def _tool(ns: NetNamespace, tmp: Path, tag: str, plan: list, duration_s: float, address: int = TOOL, name: dict | None = None, j1939: list[str] | None = None):
    out = tmp / f"tool-{tag}.json"
    cfg = {"address": address, "name": name or {"arbitrary_address_capable": False, "function": 129, "identity_number": 99}, "plan": plan, "duration_s": duration_s, "out": str(out), "j1939": j1939 or []}
    p = ns.popen([sys.executable, "-c", TOOL_SRC, json.dumps(cfg)], cwd=str(ROOT), env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return p, out


def _read_tool(p: subprocess.Popen, out: Path) -> list[tuple[float, int, bytes]]:
    text, _ = p.communicate(timeout=120)
    assert p.returncode == 0, text[-2000:]
    return [(t, i, bytes.fromhex(d)) for t, i, d in json.loads(out.read_text())["log"]]


def _frames(log, pgn=None, sa=None, since=0.0):
    return [(t, i, d) for t, i, d in log if t >= since and (pgn is None or parse_id(i).pgn == pgn) and (sa is None or parse_id(i).sa == sa)]


def _dms(log, pgn, sa, since=0.0):
    out = [(t, d) for t, i, d in _frames(log, pgn, sa, since)]
    tp = TpReceiver(None)
    for t, i, d in _frames(log, None, sa, since):
        if parse_id(i).pgn in (PGN_TP_CM, PGN_TP_DT):
            out += [(t, e.data) for e in tp.feed(i, d, t)[1] if isinstance(e, TpMessage) and e.pgn == pgn]
    return sorted(out)


CONTENDER = {"arbitrary_address_capable": False, "function": 128, "identity_number": 0}  # outranks the supervisor's NAME


def _pair(ns: NetNamespace, tmp: Path, j: list[str], duration_s: float):
    from gateway_support import Proc

    # real time: the plant runs at the wall clock's pace, so the tools' plans meet it whatever the machine's speed
    sup = Proc(ns, "supervisor.process", "--mode", "realtime", *UDP_ARGS, *j, out=tmp / "sup.json")
    plant = Proc(ns, "plant_sim.process", "--mode", "realtime", "--operator", "idle", "--duration-s", str(duration_s), *UDP_ARGS, *j, out=tmp / "plant.json")
    return sup, plant


def test_claims_requests_nack_and_a_contest_lost_moves_the_supervisor(tmp_path):
    with NetNamespace() as ns:
        sup, plant = _pair(ns, tmp_path, [], 15.0)
        try:
            sup.wait_for("first command after adoption", 120)
            svc, svc_out = _tool(
                ns, tmp_path, "svc",
                [[0.3, "request", [PGN_ADDRESS_CLAIMED, 255]], [0.4, "request", [PGN_SOFT, SUP]], [0.5, "request", [0xFEE5, SUP]], [0.6, "request", [PGN_DM1, SUP]]],
                duration_s=1.5,
            )
            log = _read_tool(svc, svc_out)
            con, con_out = _tool(ns, tmp_path, "contender", [[0.3, "claim", []]], duration_s=3.0, address=SUP, name=CONTENDER)
            clog = _read_tool(con, con_out)
            assert plant.finish(None, 180) == 0, plant.text()[-3000:]
        finally:
            sup.finish()
    # requests: both claims again, SOFT (by BAM: more than 8 bytes, or one frame), a NACK to the tool, DM1
    t_req = min(t for t, i, d in _frames(log, 0xEA00, TOOL))
    assert {parse_id(i).sa for t, i, d in _frames(log, PGN_ADDRESS_CLAIMED, None, t_req)} >= {SUP, PLANT}
    soft = _frames(log, PGN_SOFT, SUP, t_req) + [f for f in _frames(log, PGN_TP_CM, SUP, t_req) if int.from_bytes(f[2][5:8], "little") == PGN_SOFT]
    assert soft
    nack = [(t, d) for t, i, d in _frames(log, PGN_ACK, SUP, t_req) if d[0] == 1 and int.from_bytes(d[5:8], "little") == 0xFEE5]
    assert nack and nack[0][1][4] == TOOL
    assert _dms(log, PGN_DM1, SUP, t_req)
    # the contest: the supervisor moves to 128 (its NAME, the first of 128..247), then commands from there
    moved = _frames(clog, PGN_ADDRESS_CLAIMED, 128)
    assert moved and int.from_bytes(moved[0][2], "little") == load_j1939().supervisor.name.name().value
    assert _frames(clog, PGN_CMD, 128, moved[0][0])
    assert not _frames(clog, PGN_CMD, SUP, moved[0][0] + 0.05)
    s = json.loads((tmp_path / "sup.json").read_text())["j1939"]
    pl = json.loads((tmp_path / "plant.json").read_text())
    assert s["state"] == "claimed" and s["address"] == 128 and s["requests"].get("nacked", 0) >= 1
    assert pl["j1939"]["peer_address"] == 128  # the plant followed the NAME
    assert pl["watchdog_tripped_at_end"] is False


def test_contest_lost_without_arbitrary_capability_silence_and_the_watchdog(tmp_path):
    cfg = tmp_path / "fixed.toml"
    cfg.write_text("[supervisor.name]\narbitrary_address_capable = false\n")
    j = ["--j1939-config", str(cfg)]
    sup_name = load_j1939(ROOT / "config" / "j1939.toml", cfg).supervisor.name.name().value
    with NetNamespace() as ns:
        sup, plant = _pair(ns, tmp_path, j, 15.0)
        try:
            sup.wait_for("first command after adoption", 120)
            con, con_out = _tool(ns, tmp_path, "contender", [[0.3, "claim", []]], duration_s=3.0, address=SUP, name=CONTENDER)
            log = _read_tool(con, con_out)
            assert plant.finish(None, 300) == 0, plant.text()[-3000:]
        finally:
            sup.finish()
    cc = _frames(log, PGN_ADDRESS_CLAIMED, NULL)
    assert cc and int.from_bytes(cc[0][2], "little") == sup_name
    t_cc = cc[0][0]
    assert not _frames(log, PGN_CMD, None, t_cc + 0.05), "a command after the Cannot Claim"
    eng = [d for _, data in _dms(log, PGN_DM1, PLANT, t_cc) for d in decode_dm(data).dtcs]
    assert any(d.spn == 520224 and d.fmi == 9 for d in eng), "the engine's DM1 lacks the watchdog DTC"
    s = json.loads((tmp_path / "sup.json").read_text())["j1939"]
    pl = json.loads((tmp_path / "plant.json").read_text())
    assert s["state"] == "cannot_claim" and s["withheld_frames"] > 0
    assert pl["watchdog_tripped_at_end"] is True and "actuator_watchdog_trip" in pl["j1939"]["active_dtcs"]


def test_a_real_fault_as_multi_dtc_dm1_by_bam_and_the_dtcs_survive_a_restart(tmp_path):
    """Real time: the plant ends, every input goes stale (the supervisor ticks on silence): a
    multi-DTC DM1 by BAM; the supervisor is killed and restarted on its state: the same DTCs."""
    from gateway_support import Proc

    rt = ("--mode", "realtime", *UDP_ARGS)
    state = tmp_path / "state"
    with NetNamespace() as ns:
        sup = Proc(ns, "supervisor.process", *rt, "--state-dir", str(state), out=tmp_path / "sup1.json")
        try:
            plant = Proc(ns, "plant_sim.process", *rt, "--operator", "idle", "--duration-s", "3", out=tmp_path / "plant.json")
            sup.wait_for("first command after adoption", 120)
            assert plant.finish(None, 120) == 0, plant.text()[-2000:]
            sup.wait_for(r"DTCs: .*\+plant_crank_stale", 20)
            time.sleep(1.0)
            a, a_out = _tool(ns, tmp_path, "a", [[0.2, "request", [PGN_DM2, SUP]]], duration_s=2.5)
            log_a = _read_tool(a, a_out)
            os.kill(sup.p.pid, signal.SIGKILL)
            sup.p.wait()
        finally:
            sup.finish()
        sup2 = Proc(ns, "supervisor.process", *rt, "--state-dir", str(state), out=tmp_path / "sup2.json")
        try:
            sup2.wait_for("J1939 restored", 120)
            sup2.wait_for(r"j1939 .* claimed: address 39", 30)
            b, b_out = _tool(ns, tmp_path, "b", [[0.2, "request", [PGN_DM1, SUP]], [0.3, "request", [PGN_DM2, SUP]]], duration_s=2.5)
            log_b = _read_tool(b, b_out)
        finally:
            sup2.finish()
    bams = [(t, d) for t, i, d in _frames(log_a, PGN_TP_CM, SUP) if d[0] == 32 and int.from_bytes(d[5:8], "little") == PGN_DM1]
    assert bams, "no DM1 by BAM"
    dm1_a = [decode_dm(d) for _, d in _dms(log_a, PGN_DM1, SUP)]
    dm1_b = [decode_dm(d) for _, d in _dms(log_b, PGN_DM1, SUP)]
    assert dm1_a and dm1_b
    table = load_j1939().dtc_table("supervisor")
    stale = {(table[k].spn, table[k].fmi) for k in ("plant_crank_stale", "plant_elec_stale", "plant_operator_stale", "plant_machine_stale")}
    assert stale <= {d.key for d in dm1_a[-1].dtcs}
    assert {(d.key, d.oc) for d in dm1_a[-1].dtcs} == {(d.key, d.oc) for d in dm1_b[-1].dtcs}
    print("DM1 before the kill:", sorted((d.spn, d.fmi, d.oc) for d in dm1_a[-1].dtcs))
    print("DM1 after the restart:", sorted((d.spn, d.fmi, d.oc) for d in dm1_b[-1].dtcs))
