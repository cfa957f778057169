"""The vcan tier's J1939 interoperability (issue 18 item 6): the project's J1939 stack against the
Linux kernel's J1939 stack and can-utils, on real SocketCAN vcan0 - directly where this kernel
already has vcan0 and the can-j1939 module loaded (no module is loaded on the host), else inside a
virtme-ng VM booting the stock Debian kernel (docs/VCAN.md), with the helpers of test_procs_vcan.py.

``tests/system/vcan/j1939_interop.sh`` runs the supervisor's stack (tests/system/vcan/j1939_node.py)
and checks, from the node's summary, the kernel socket's messages and the ``candump -L`` log:

1. a kernel J1939 socket, reassembling TP.BAM itself, receives the supervisor's DM1 with three DTCs
   and it decodes (ess.j1939.decode_dm) to the DTCs the stack holds;
2. a request sent with ``cansend`` for Software Identification is answered within 200 ms (by BAM,
   and the kernel reassembles it too); one for engine hours (65253) is NACKed;
3. ``j1939acd`` claiming the supervisor's address 39 with a higher-priority NAME makes it move to
   128, the first address of its range, and every later frame of it comes from 128.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ess.j1939 import decode_dm, parse_id
from ess.j1939.ids import PGN_ACK, PGN_ADDRESS_CLAIMED, PGN_DM1, PGN_SOFT
from ess.j1939.lockstep import params
from test_procs_vcan import _kernel, _vng, parse_candump

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "vcan" / "j1939_interop.sh"
pytestmark = [pytest.mark.vcan, pytest.mark.slow]


def _how() -> tuple[str | None, str]:
    import shutil

    for tool in ("candump", "cansend", "j1939acd"):
        if shutil.which(tool) is None:
            return None, f"can-utils ({tool}) not installed"
    if Path("/sys/class/net/vcan0").exists() and Path("/sys/module/can_j1939").exists():
        return "host", ""
    if _vng() is None:
        return None, "no vcan0 with can-j1939 on this host and virtme-ng (vng) not installed"
    if _kernel() is None:
        return None, "no vcan0 with can-j1939 on this host and no /boot/vmlinuz-* to boot in a VM"
    if shutil.which("qemu-system-x86_64") is None:
        return None, "no vcan0 with can-j1939 on this host and qemu-system-x86 not installed"
    return "vm", ""


@pytest.mark.skipif(_how()[0] is None, reason=_how()[1] or "vcan unavailable")
def test_kernel_j1939_and_can_utils_interoperate_with_the_supervisors_stack(tmp_path: Path) -> None:
    how, _ = _how()
    out = tmp_path / "out"
    out.mkdir()
    if how == "host":
        subprocess.run(["sh", str(SCRIPT), str(out), sys.executable], timeout=600, check=False)
    else:
        env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}"}
        cmd = [
            _vng(), "--disable-kvm", "--run", _kernel(), "--memory", "1G", "--cpus", "2",
            "--rwdir", str(tmp_path), "--exec", f"sh {SCRIPT} {out} {sys.executable}",
        ]  # fmt: skip
        r = subprocess.run(cmd, timeout=900, capture_output=True, text=True, env=env)
        (tmp_path / "vng.log").write_text(r.stdout + r.stderr)
        assert (out / "rc").exists(), f"the VM did not run the script (vng exit {r.returncode}):\n{(r.stdout + r.stderr)[-3000:]}"
    logs = {n: (out / n).read_text()[-2000:] for n in ("setup.log", "node_dm1.log", "node_acd.log", "kernel_rx.err", "j1939acd.log") if (out / n).exists()}
    assert (out / "rc").read_text().split() == ["0"], logs
    p = params()
    frames = parse_candump(out / "candump.log")

    # 1. the kernel's own TP reassembly gives the DM1 the stack holds, three DTCs
    node1 = json.loads((out / "node_dm1.json").read_text())
    kernel = [json.loads(line) for line in (out / "kernel_rx.jsonl").read_text().splitlines() if line.strip()]
    dm1 = [bytes.fromhex(m["data"]) for m in kernel if m["pgn"] == PGN_DM1 and m["sa"] == 39 and len(m["data"]) > 16]
    assert dm1, f"the kernel socket got no multi-DTC DM1: {[(m['pgn'], m['sa']) for m in kernel][:20]}, {logs}"
    assert dm1[0].hex() == node1["dm1"]
    spns = {d.spn for d in decode_dm(dm1[0]).dtcs}
    assert spns == {p.supervisor_dtc.starter_lockout.spn, p.supervisor_dtc.battery_low_at_crank.spn, p.supervisor_dtc.et1_stale.spn}

    # 2. cansend's requests: SOFT answered within 200 ms (and reassembled by the kernel), engine hours NACKed
    soft = [bytes.fromhex(m["data"]) for m in kernel if m["pgn"] == PGN_SOFT and m["sa"] == 39]
    assert soft and soft[0] == p.supervisor.soft_payload()
    t_req = next(t for t, fid, data in frames if fid == 0x18EA27F9 and data == bytes.fromhex("DAFE00"))
    t_ans = next(t for t, fid, data in frames if t >= t_req and parse_id(fid).sa == 39 and data[:1] == b"\x20" and data[5:8] == bytes.fromhex("DAFE00"))
    assert t_ans - t_req <= p.timing.request_response_max_ms / 1e3, (t_req, t_ans)
    nack = [data for _t, fid, data in frames if parse_id(fid).pgn == PGN_ACK and parse_id(fid).sa == 39]
    assert nack and nack[0] == bytes.fromhex("01FFFFFFF9E5FE00")

    # 3. j1939acd took address 39; the supervisor moved to 128 and sent from there
    node2 = json.loads((out / "node_acd.json").read_text())
    assert node2["address"] == 128 and node2["state"] == "claimed", node2
    assert [e["what"] for e in node2["events"] if e.get("what") in ("lost", "moved")] == ["lost", "moved"]
    claims = [(parse_id(fid).sa, data) for _t, fid, data in frames if parse_id(fid).pgn == PGN_ADDRESS_CLAIMED]
    assert (39, bytes.fromhex("0500000000000020")) in claims  # j1939acd's NAME, little-endian
    our_name = p.supervisor.name.name().to_bytes()
    i_acd = claims.index((39, bytes.fromhex("0500000000000020")))
    assert (128, our_name) in claims[i_acd:]


PROCS_SCRIPT = HERE / "vcan" / "j1939_procs_interop.sh"


@pytest.mark.skipif(_how()[0] is None, reason=_how()[1] or "vcan unavailable")
def test_the_real_processes_interoperate_with_the_kernel_j1939_and_can_utils(tmp_path: Path) -> None:
    """``ess supervisor`` and ``ess plant`` on vcan0 (tests/system/vcan/j1939_procs_interop.sh):
    the real fault (the plant gone, every input stale) as a multi-DTC DM1 that the kernel's J1939
    socket reassembles and that decodes to the DTCs the supervisor reports; a ``cansend`` request
    answered; ``j1939acd`` taking address 39 moves the supervisor to 128."""
    from test_procs_vcan import run_script

    check_procs_run(run_script(PROCS_SCRIPT, tmp_path, timeout_s=1500))


def check_procs_run(out: Path) -> None:
    """The checks of one run's OUT directory (apart, so a kept run can be checked again)."""
    logs = {n: (out / n).read_text()[-3000:] for n in ("setup.log", "supervisor.log", "plant.log", "kernel_rx.err", "j1939acd.log") if (out / n).exists()}
    assert (out / "rc").read_text().split() == ["0"], logs
    p = params()
    table = p.dtc_table("supervisor")
    sup = json.loads((out / "supervisor.json").read_text())["j1939"]
    kernel = [json.loads(line) for line in (out / "kernel_rx.jsonl").read_text().splitlines() if line.strip()]
    frames = parse_candump(out / "candump.log")

    # 1. the kernel's TP reassembly: a multi-DTC DM1 from 39 decoding to the supervisor's DTCs
    dm1 = [bytes.fromhex(m["data"]) for m in kernel if m["pgn"] == PGN_DM1 and m["sa"] in (39, 128) and len(m["data"]) > 16]
    assert dm1, f"the kernel socket got no multi-DTC DM1: {sorted({(m['pgn'], m['sa']) for m in kernel})}"
    got = {(d.spn, d.fmi, d.oc) for d in decode_dm(dm1[-1]).dtcs}
    want = {(table[k].spn, table[k].fmi, sup["occurrences"][k]) for k in sup["active_dtcs"]}
    assert got == want, (got, want)
    stale = {"plant_crank_stale", "plant_elec_stale", "plant_operator_stale", "plant_machine_stale"}
    assert stale <= set(sup["active_dtcs"])
    # j1939cat (can-utils, the command docs/J1939.md gives) received the same multi-DTC DM1 payload
    cat = (out / "j1939cat_dm1.bin").read_bytes() if (out / "j1939cat_dm1.bin").exists() else b""
    assert dm1[-1] in cat, ((out / "j1939cat.err").read_text()[-500:] if (out / "j1939cat.err").exists() else "", cat[:64].hex())

    # 2. cansend's request for SOFT answered (by BAM: the kernel reassembles it too)
    soft = [bytes.fromhex(m["data"]) for m in kernel if m["pgn"] == PGN_SOFT and m["sa"] == 39]
    assert soft and soft[0] == p.supervisor.soft_payload()
    t_req = next(t for t, fid, data in frames if fid == 0x18EA27F9 and data == bytes.fromhex("DAFE00"))
    t_ans = next(t for t, fid, data in frames if t >= t_req and parse_id(fid).sa == 39 and data[:1] == b"\x20" and data[5:8] == bytes.fromhex("DAFE00"))
    print(f"SOFT request -> BAM announcement {1e3 * (t_ans - t_req):.1f} ms (in the VM)")

    # 3. j1939acd took 39; the supervisor moved to 128 (its Address Claimed there as the kernel's socket
    # got it: candump -L in the loaded VM drops a frame now and then) and its frames came from there
    assert sup["state"] == "claimed" and sup["address"] == 128, sup["claim_events"]
    assert [e["what"] for e in sup["claim_events"] if e["what"] in ("lost", "moved")] == ["lost", "moved"]
    assert any(m["pgn"] == PGN_ADDRESS_CLAIMED and m["sa"] == 128 and bytes.fromhex(m["data"]) == p.supervisor.name.name().to_bytes() for m in kernel)
    claims = [(t, parse_id(fid).sa, data) for t, fid, data in frames if parse_id(fid).pgn == PGN_ADDRESS_CLAIMED]
    t_acd = next(t for t, sa, data in claims if sa == 39 and data == bytes.fromhex("0500000000000020"))
    # its own Address Claimed from 128 follows j1939acd's at once; anything else from 128 only after
    # that claim has stood 250 ms
    t_128 = next(t for t, fid, data in frames if t >= t_acd and parse_id(fid).sa == 128 and parse_id(fid).pgn != PGN_ADDRESS_CLAIMED)
    assert t_128 - t_acd >= 0.25 - 0.01  # nothing but the claim from 128 before its claim stood
    late_39 = [fid for t, fid, data in frames if t > t_128 + 0.1 and parse_id(fid).sa == 39 and parse_id(fid).pgn not in (PGN_ADDRESS_CLAIMED,)]
    assert not late_39, [hex(f) for f in late_39[:5]]
    assert [fid for t, fid, data in frames if t > t_128 and parse_id(fid).sa == 128 and parse_id(fid).pgn == PGN_DM1] or [
        fid for t, fid, data in frames if t > t_128 and parse_id(fid).sa == 128 and parse_id(fid).pgn == 0xEC00
    ]
