"""The vcan tier: both processes on real SocketCAN ``vcan0``, recorded with can-utils ``candump -L``.

Runs ``tests/system/vcan/stop_start.sh`` directly where this kernel has vcan, else inside a
virtme-ng virtual machine booting the host's stock Debian kernel (``docs/VCAN.md``; ``vng --run /boot/vmlinuz-*``,
no KVM needed), then
decodes the recorded log with cantools and the project's DBC and checks the engine
stop and the restart.  Skipped (with the reason) when neither is possible; ``.ci/run``
installs qemu-system-x86, linux-image-amd64, can-utils, busybox-static and virtme-ng.
"""

from __future__ import annotations

import glob
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from ess import paths

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "vcan" / "stop_start.sh"
pytestmark = [pytest.mark.vcan, pytest.mark.slow]


def _host_has_vcan() -> bool:
    if Path("/sys/class/net/vcan0").exists():
        return True
    if os.geteuid() != 0 or shutil.which("modprobe") is None:
        return False
    return subprocess.run(["modprobe", "vcan"], capture_output=True).returncode == 0


def _vng() -> str | None:
    return shutil.which("vng") or (str(Path(sys.executable).parent / "vng") if (Path(sys.executable).parent / "vng").exists() else None)


def _kernel() -> str | None:
    ks = sorted(glob.glob("/boot/vmlinuz-*"))
    return ks[-1] if ks else None


def _how() -> tuple[str | None, str]:
    if shutil.which("candump") is None:
        return None, "can-utils (candump) not installed"
    if _host_has_vcan():
        return "host", ""
    if _vng() is None:
        return None, "no vcan in this kernel and virtme-ng (vng) not installed"
    if _kernel() is None:
        return None, "no vcan in this kernel and no /boot/vmlinuz-* to boot in a VM"
    if shutil.which("qemu-system-x86_64") is None:
        return None, "no vcan in this kernel and qemu-system-x86 not installed"
    if not Path("/bin/busybox").exists() and not Path("/usr/bin/busybox").exists():
        return None, "virtme-ng needs busybox-static"
    return "vm", ""


def parse_candump(path: Path) -> list[tuple[float, int, bytes]]:
    """``candump -L`` lines ``(ts) iface ID#DATA`` -> (timestamp, id, data)."""
    out = []
    pat = re.compile(r"^\((\d+\.\d+)\)\s+\S+\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s*$")
    for line in path.read_text().splitlines():
        m = pat.match(line)
        if m:
            out.append((float(m.group(1)), int(m.group(2), 16), bytes.fromhex(m.group(3))))
    return out


def run_script(script: Path, tmp_path: Path, timeout_s: float = 900) -> Path:
    """Run a vcan-tier script (``sh SCRIPT OUT PYTHON [NUMBA_CACHE]``) on this host or in the VM; its OUT."""
    how, _ = _how()
    out = tmp_path / "out"
    out.mkdir()
    if how == "host":
        subprocess.run(["sh", str(script), str(out), sys.executable], timeout=timeout_s, check=False)
    else:
        env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}"}
        cache = tmp_path / "numba"
        warm_env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "NUMBA_CPU_NAME": "generic"}
        subprocess.run([sys.executable, str(HERE / "vcan" / "warm_cache.py")], env=warm_env, check=True, timeout=600)
        cmd = [
            _vng(), "--disable-kvm", "--run", _kernel(), "--memory", "2G", "--cpus", "2",
            "--rwdir", str(tmp_path), "--exec", f"sh {script} {out} {sys.executable} {cache}",
        ]  # fmt: skip
        r = subprocess.run(cmd, timeout=timeout_s, capture_output=True, text=True, env=env)
        (tmp_path / "vng.log").write_text(r.stdout + r.stderr)
        assert (out / "rc").exists(), f"the VM did not run the script:\n{(r.stdout + r.stderr)[-3000:]}"
    return out


@pytest.mark.skipif(_how()[0] is None, reason=_how()[1] or "vcan unavailable")
def test_stop_start_cycle_on_vcan0_recorded_by_candump(tmp_path):
    out = run_script(SCRIPT, tmp_path)
    rc = (out / "rc").read_text().split()
    logs = {n: (out / n).read_text()[-3000:] for n in ("setup.log", "plant.log", "supervisor.log") if (out / n).exists()}
    assert rc == ["0", "0"], logs

    # the plant and the supervisor agree with the recording
    plant = json.loads((out / "plant.json").read_text())
    sup = json.loads((out / "supervisor.json").read_text())
    assert plant["command_timeouts"] == 0 and plant["rx_rejected"] == {}, plant
    assert sup["rx_rejected"] == {}, sup

    # decode the candump log with cantools and the project's DBC
    db = cantools.database.load_file(str(paths.dbc_path()), strict=True)
    frames = parse_candump(out / "candump.log")
    assert len(frames) > 5000, f"{len(frames)} frames recorded"
    ess_states: list[str] = []
    speed: list[float] = []
    for _, fid, data in frames:
        try:
            msg = db.get_message_by_frame_id(fid)
        except KeyError:
            continue
        if msg.name == "SUP_ESS_STATUS":
            st = str(msg.decode(data)["EssState"])
            if not ess_states or ess_states[-1] != st:
                ess_states.append(st)
        elif msg.name == "PLANT_CRANK":
            speed.append(float(msg.decode(data)["EngineSpeedHr"]))
    assert "STOPPED" in ess_states, ess_states
    i = ess_states.index("STOPPED")
    assert "RUNNING" in ess_states[:i], ess_states
    assert "RUNNING" in ess_states[i:], ess_states  # restarted
    assert max(speed[:200]) > 800.0  # running at idle
    k0 = min(range(len(speed)), key=lambda j: speed[j])
    assert speed[k0] < 30.0  # stopped
    assert max(speed[k0:]) > 800.0 and speed[-1] > 800.0  # back at idle

    # the project's trace tools read the candump -L log can-utils wrote (issue: trace tools on a vcan-tier trace)
    log = out / "candump.log"
    ess = [sys.executable, "-m", "ess.cli", "trace"]
    r = subprocess.run([*ess, "decode", str(log), "-m", "SUP_ESS_STATUS", "-s", "EssState", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "STOPPED" in r.stdout and "RUNNING" in r.stdout
    # integrity faults must be zero; timing faults are expected: lockstep inside an emulated VM runs
    # slower than real time, so the wall-clock timestamps candump records do not keep the DBC periods
    r = subprocess.run(
        [*ess, "check", str(log), "--json", "--no-progress", "--max-faults", "-1",
         "--max", "bad_crc=0", "--max", "wrong_dlc=0", "--max", "unknown_id=0", "--max", "counter_repeat=0", "--max", "out_of_range=0"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
    r = subprocess.run([*ess, "busload", str(log), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


# --------------------------------------------------------------------------- transport cases

LINK_SCRIPT = HERE / "vcan" / "link_and_burst.sh"
BURST_FRAMES = 8000
BURST_ID = 0x7FF


def _marks(out: Path, run: str) -> dict[str, float]:
    return {k: float(v) for k, v in (line.split() for line in (out / f"{run}.marks").read_text().splitlines() if line.strip())}


@pytest.fixture(scope="module")
def transport_run(tmp_path_factory) -> Path:
    """One VM (or host) run of tests/system/vcan/link_and_burst.sh: the burst and the link outage."""
    if _how()[0] is None:
        pytest.skip(_how()[1] or "vcan unavailable")
    out = run_script(LINK_SCRIPT, tmp_path_factory.mktemp("vcan_transport"), timeout_s=1500)
    assert (out / "rc").read_text().split() == ["0"], (out / "setup.log").read_text()[-3000:]
    return out


def test_a_burst_at_full_rate_loses_no_genuine_frame(transport_run):
    """8000 foreign frames back to back (``cangen -g 0``) while the pair runs: each process's
    receive buffer (SO_RCVBUFFORCE, config/process.toml's 4 MiB, reported 8 MiB) holds them, so
    every frame the other node sent arrived, and so did every one of the 8000."""
    out = transport_run
    assert (out / "burst.rc").read_text().split() == ["0", "0"], (out / "burst.plant.log").read_text()[-3000:]
    sup = json.loads((out / "burst.sup.json").read_text())
    plant = json.loads((out / "burst.plant.json").read_text())
    sup_log, plant_log = (out / "burst.sup.log").read_text(), (out / "burst.plant.log").read_text()
    for log in (sup_log, plant_log):
        m = re.search(r"receive buffer: (\d+) bytes \(SO_RCVBUFFORCE; asked (\d+)\), holds about (\d+) frames", log)
        assert m is not None and int(m.group(3)) >= BURST_FRAMES, log[-3000:]
    # (candump is no witness of the burst: in the slow VM it loses part of it, its -r buffer notwithstanding)
    marks = _marks(out, "burst")
    burst_s = marks["burst_end"] - marks["burst_start"]  # cangen's whole run, its start in the VM included
    # every foreign frame reached both nodes (rejected as unknown identifiers; the script waited until
    # the supervisor had answered a step sent after the burst, so both had read all of it) ...
    assert (out / "burst.marks").read_text().count("caught_up") == 1 and "not caught up" not in (out / "setup.log").read_text()
    assert sup["rx_rejected"] == {"unknown_id": BURST_FRAMES} and plant["rx_rejected"] == {"unknown_id": BURST_FRAMES}, (sup["rx_rejected"], plant["rx_rejected"])
    # ... and every genuine one: each frame the plant sent was accepted by the supervisor, and each
    # supervisor tick's command by the plant (nothing else rejected: no counter gap, no CRC fault)
    assert sum(sup["rx_accepted"].values()) == plant["frames_sent"], (sup["rx_accepted"], plant["frames_sent"])
    # (the supervisor's answer to the plant's very last step may arrive after the plant has stopped
    # reading: one command short is the end of the run, not a loss)
    assert plant["rx_accepted"]["SUP_ENGINE_CMD"] >= sup["ticks"] - 1 and plant["link"]["dropped"] == {} == sup["link"]["dropped"]
    print(f"burst: {BURST_FRAMES} frames by cangen -g 0 in {burst_s:.2f} s (wall, VM); supervisor accepted {sum(sup['rx_accepted'].values())} of "
          f"{plant['frames_sent']} plant frames, plant {plant['rx_accepted']['SUP_ENGINE_CMD']} commands for {sup['ticks']} ticks")  # fmt: skip


def _link_up_time(monitor: Path, marks: dict[str, float]) -> float:
    """When vcan0 came up: the netlink event ``ip -ts monitor link`` time-stamped, else the mark
    taken just before ``ip link set vcan0 up`` (the earlier, so a recovery is never flattered)."""
    from datetime import datetime

    down_seen = False
    for line in monitor.read_text().splitlines() if monitor.exists() else []:
        m = re.match(r"^\[(\d{4}-\d\d-\d\dT[\d:.]+)\]\s+\d+:\s+vcan0:\s+<([^>]*)>", line)
        if not m:
            continue
        flags = m.group(2).split(",")
        if "UP" not in flags:
            down_seen = True
        elif down_seen:
            return datetime.fromisoformat(m.group(1)).timestamp()
    return marks["up_cmd"]


def test_the_link_down_for_1_s_is_reported_once_held_safe_and_recovered_within_1_s(transport_run):
    """``ip link set vcan0 down``, 1 s, ``up`` under the running pair: each process reports the
    outage once (WARNING), its failed sends at most once a second (INFO), the end once with the
    count (WARNING); the supervisor holds the safe command; both are back to stepping within 1 s
    of the link returning."""
    out = transport_run
    assert (out / "link.rc").read_text().split() == ["0", "0"], (out / "link.plant.log").read_text()[-3000:]
    marks = _marks(out, "link")
    t_up = _link_up_time(out / "link.monitor", marks)
    outage_s = t_up - marks["down"]
    db = cantools.database.load_file(str(paths.dbc_path()), strict=True)
    crank_id, cmd_id = db.get_message_by_name("PLANT_CRANK").frame_id, db.get_message_by_name("SUP_ENGINE_CMD").frame_id
    for name in ("sup", "plant"):
        text = (out / f"link.{name}.log").read_text()
        summary = json.loads((out / f"link.{name}.json").read_text())
        assert len(re.findall(r"bus (send|receive) failed: .*Network is down.*; outage 1,", text)) == 1, (name, text[-3000:])
        back = re.findall(r"bus back after ([\d.]+) s \((\d+) sends and (\d+) receives failed\)", text)
        assert len(back) == 1 and int(back[0][1]) > 0, (name, back)
        assert len(re.findall(r"bus still failing after", text)) <= math.ceil(outage_s) + 1, name  # not per frame
        link = summary["link"]
        assert link["outages"] == 1 and link["send_errors"] == int(back[0][1]) and not link["down_at_end"], (name, link)
        assert "Traceback" not in text
    sup_log = (out / "link.sup.log").read_text()
    assert "lockstep: no plant frame" in sup_log and "safe command repeated" in sup_log  # the safe command held
    # recovery: the first plant step after the link returned, and the supervisor's answer to it
    frames = [(t, fid, data) for t, fid, data in parse_candump(out / "link.candump") if t >= t_up]
    steps = {int(db.decode_message(crank_id, d)["PlantStep"]): t for t, fid, d in frames if fid == crank_id}
    answers = [t for t, fid, d in frames if fid == cmd_id and int(db.decode_message(cmd_id, d)["StepEcho"]) in steps]
    assert steps and answers, "no exchange after the link returned"
    recovery_s = answers[0] - t_up
    assert recovery_s <= 1.0, recovery_s
    sup = json.loads((out / "link.sup.json").read_text())
    plant = json.loads((out / "link.plant.json").read_text())
    assert sup["fuel_commanded_while_stale"] == 0 and sup["starter_commanded_while_stale"] == 0
    print(
        f"link down {outage_s:.2f} s: supervisor {sup['link']['send_errors']} failed sends, plant {plant['link']['send_errors']}; "
        f"first plant step {min(steps.values()) - t_up:.3f} s and its answer {recovery_s:.3f} s after the link returned"
    )
