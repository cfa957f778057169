"""Every ``ess trace`` subcommand as a subprocess, on traces the project makes and on a hand-written candump -L log."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import can
import pytest

from ess.messages import load_codec
from tools.trace import io as trace_io
from tools.trace.synth import synth_messages

CODEC = load_codec()
ESS = [sys.executable, "-m", "ess.cli"]


def ess(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ESS, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 3 s trace of the whole message set at DBC rates in each format, python-can's writers."""
    d = tmp_path_factory.mktemp("synth")
    msgs = list(synth_messages(CODEC, 3.0))
    out = {}
    for ext in ("log", "asc", "blf"):
        p = d / f"synth.{ext}"
        trace_io.write_messages(p, msgs)
        out[ext] = p
    return out


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real trace: plant node and supervisor node in the in-process closed loop, key start."""
    from sim.build import build
    from sim.loop import key_start_operator, run_closed_loop

    p = tmp_path_factory.mktemp("cl") / "closed_loop.log"
    pn, sup = build(key_start_operator())
    logger = can.Logger(str(p))
    try:
        run_closed_loop(pn, sup, 1.5, trace=logger)
    finally:
        logger.stop()
    return p


HAND = """\
(1700000000.000000) vcan0 08FF1000#{c0}
(1700000000.002000) vcan0 08FF1000#{c1}
(1700000000.006000) vcan0 08FF1000#{c3}
(1700000000.008000) vcan0 18FF0099#0102030405060708
(1700000000.008000) vcan0 08FF1000#{c4bad}
(1700000000.010000) vcan0 08FF1000#{c5}
"""


@pytest.fixture()
def hand_log(tmp_path: Path) -> Path:
    """A candump -L log in can-utils' exact line format (no R/T suffix), written line by line here."""
    from ess.messages import Transmitter

    tx = Transmitter(CODEC)
    vals = {"CrankSync": 1, "CrankAngle": 90.0, "EngineSpeedHr": 812.5, "PlantStep": 0}
    pay = [bytes(tx.frame("PLANT_CRANK", {**vals, "PlantStep": k}).data).hex().upper() for k in range(6)]
    bad = pay[4][:2] + ("00" if pay[4][2:4] != "00" else "11") + pay[4][4:]  # counter byte altered, CRC kept
    p = tmp_path / "candump.log"
    p.write_text(HAND.format(c0=pay[0], c1=pay[1], c3=pay[3], c4bad=bad, c5=pay[5]))
    return p


# --------------------------------------------------------------------------- decode


@pytest.mark.parametrize("ext", ["log", "asc", "blf"])
def test_decode_every_format(synth: dict[str, Path], ext: str) -> None:
    r = ess("trace", "decode", str(synth[ext]), "-m", "SUP_ESS_STATUS", "-s", "SUP_ESS_STATUS.EssState", "--relative")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 30
    assert lines[0].split() == ["0.000400", "SUP_ESS_STATUS", "EssState=RUNNING"]  # time from the first frame of the trace
    assert "EssState=IDLE_COUNTDOWN" in r.stdout  # the pattern leaves RUNNING after 2 s


def test_decode_lines_and_table(closed_loop: Path, tmp_path: Path) -> None:
    r = ess("trace", "decode", str(closed_loop), "--limit", "5")
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.splitlines()) == 5
    out = tmp_path / "t.csv"
    r = ess("trace", "decode", str(closed_loop), "--csv", "-s", "PLANT_CRANK.EngineSpeedHr", "-s", "SUP_ENGINE_CMD.StarterTorqueCmd", "-o", str(out))
    assert r.returncode == 0, r.stderr
    rows = out.read_text().splitlines()
    assert rows[0] == "time_s,PLANT_CRANK.EngineSpeedHr [rpm],SUP_ENGINE_CMD.StarterTorqueCmd [N.m]"
    assert len(rows) == 1 + 750 + 750  # a row per frame of either message over 1.5 s at 2 ms
    speeds = [float(x.split(",")[1]) for x in rows[1:] if x.split(",")[1]]
    assert max(speeds) > 500  # the engine started


def test_decode_hand_written_candump(hand_log: Path) -> None:
    r = ess("trace", "decode", str(hand_log))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 6
    assert "EngineSpeedHr=812.500" in lines[0] and "CrankAngle=90.0000" in lines[0]
    assert "unknown 18FF0099" in lines[3]
    assert lines[4].endswith("!bad_crc")


def test_decode_unknown_signal_is_a_one_line_error(synth: dict[str, Path]) -> None:
    r = ess("trace", "decode", str(synth["log"]), "-s", "NoSuchSignal")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "NoSuchSignal" in r.stderr


# --------------------------------------------------------------------------- check


@pytest.mark.parametrize("ext", ["log", "asc", "blf"])
def test_check_clean_traces_pass(synth: dict[str, Path], ext: str) -> None:
    r = ess("trace", "check", str(synth[ext]))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 fault(s)" in r.stdout


def test_check_closed_loop_trace_passes(closed_loop: Path) -> None:
    r = ess("trace", "check", str(closed_loop), "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(r.stdout)
    assert rep["fault_total"] == 0
    assert rep["messages"]["PLANT_CRANK"]["frames"] == 750


def test_check_hand_written_candump_finds_exactly_its_faults(hand_log: Path) -> None:
    r = ess("trace", "check", str(hand_log), "--json")
    assert r.returncode == 5, r.stdout + r.stderr  # faults > --max-faults 0: a check failed
    assert "faults > --max-faults 0" in r.stderr
    faults = [(f["kind"], f["message"], f["timestamp"], f["count"]) for f in json.loads(r.stdout)["faults"]]
    assert sorted(faults) == sorted(
        [
            ("lost_frames", "PLANT_CRANK", 1700000000.006, 1),  # the frame at 4 ms is missing: one fault
            ("unknown_id", "0x18FF0099", 1700000000.008, 1),
            ("bad_crc", "PLANT_CRANK", 1700000000.008, 1),  # then the next frame is fine: no counter fault
        ]
    )
    # thresholds: allow those, fail on a per-kind limit
    assert ess("trace", "check", str(hand_log), "--max-faults", "3").returncode == 0
    r = ess("trace", "check", str(hand_log), "--max-faults", "-1", "--max", "bad_crc=0")
    assert r.returncode == 5 and "1 bad_crc > --max bad_crc=0" in r.stderr


def test_check_corrupt_and_missing_trace_exit_4(tmp_path: Path) -> None:
    bad = tmp_path / "bad.log"
    bad.write_text("(1.0) vcan0 18FF2127#01020304\nthis is not candump\n")
    r = ess("trace", "check", str(bad))
    assert r.returncode == 4 and "bad.log:2" in r.stderr
    r = ess("trace", "check", str(tmp_path / "none.blf"))
    assert r.returncode == 4 and "does not exist" in r.stderr
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"\x00" * 200)
    r = ess("trace", "check", str(junk))
    assert r.returncode == 4, r.stderr


# --------------------------------------------------------------------------- busload, plot


def test_busload_of_trace_and_nominal(synth: dict[str, Path]) -> None:
    r = ess("trace", "busload", str(synth["blf"]), "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    r = ess("trace", "busload", "--dbc-nominal", "--json")
    nom = json.loads(r.stdout)
    assert nom["total_pct"] == pytest.approx(100 * 160 * 1202 / 500_000)
    assert got["total_pct"] == pytest.approx(nom["total_pct"], rel=2e-3)
    assert got["messages"]["PLANT_CRANK"]["frames"] == 1500
    r = ess("trace", "busload", str(synth["log"]), "--bitrate-bps", "250000")
    assert r.returncode == 0 and "total" in r.stdout


def test_plot_writes_png_of_the_chosen_signals(closed_loop: Path, synth: dict[str, Path], tmp_path: Path) -> None:
    png = tmp_path / "p.png"
    r = ess("trace", "plot", str(synth["log"]), "-s", "EngineSpeedHr", "-s", "SUP_ENGINE_CMD.FuelMassCmd", "-o", str(png))
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    png2 = tmp_path / "cl.png"
    r = ess("trace", "plot", str(closed_loop), "-s", "EngineSpeedHr", "-s", "StarterTorqueCmd", "-o", str(png2))
    assert r.returncode == 0, r.stderr
    assert "750 samples" in r.stdout


# --------------------------------------------------------------------------- record


def test_record_from_file_converts_and_rotates(synth: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "rec.asc"
    r = ess("trace", "record", str(out), "--from-file", str(synth["log"]), "--rotate-s", "1")
    assert r.returncode == 0, r.stderr
    parts = sorted(tmp_path.glob("rec_*.asc"))
    assert [p.name for p in parts] == ["rec_000.asc", "rec_001.asc", "rec_002.asc"]
    assert sum(len(list(trace_io.iter_trace(p))) for p in parts) == 3606
    out2 = tmp_path / "rec.log"
    r = ess("trace", "record", str(out2), "--from-file", str(synth["blf"]), "--max-frames", "100")
    assert r.returncode == 0 and len(out2.read_text().splitlines()) == 100


def _netns_ok() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    r = subprocess.run(["unshare", "--net", "true"], capture_output=True)
    return r.returncode == 0


NETNS = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && "


@pytest.mark.netns
@pytest.mark.skipif(not _netns_ok(), reason="unshare --net is not permitted here (needs root or user namespaces)")
def test_record_live_udp_multicast_in_private_netns(synth: dict[str, Path], tmp_path: Path) -> None:
    """record as a subprocess on udp_multicast, a sender in the same private network namespace (loopback only)."""
    out = tmp_path / "live.log"
    sender = tmp_path / "send.py"
    sender.write_text(
        "import sys, time, can\n"
        "from tools.trace import io as trace_io\n"
        "bus = can.Bus(interface='udp_multicast', channel='239.74.163.2', hop_limit=0)\n"
        "try:\n"
        "    # wait until the recorder has joined the group too (its start-up can take seconds on a loaded\n"
        "    # machine): /proc/net/igmp of this namespace lists 239.74.163.2 as 02A34AEF with its user count\n"
        "    def users():\n"
        "        for line in open('/proc/net/igmp'):\n"
        "            f = line.split()\n"
        "            if f and f[0].upper() == '02A34AEF':\n"
        "                return int(f[1])\n"
        "        return 0\n"
        "    t_end = time.monotonic() + 60\n"
        "    while users() < 2 and time.monotonic() < t_end:\n"
        "        time.sleep(0.05)\n"
        "    time.sleep(0.2)\n"
        "    import socket\n"
        "    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        "    for _ in range(5):  # datagrams that are not python-can's encoding: dropped and counted, never raised (43113: python-can's default port)\n"
        "        raw.sendto(b'not a CAN frame', ('239.74.163.2', 43113))\n"
        "    for k, m in enumerate(trace_io.read_messages(sys.argv[1])):\n"
        "        if k >= 300: break\n"
        "        bus.send(m)\n"
        "        time.sleep(0.0005)\n"
        "finally:\n"
        "    bus.shutdown()\n"
    )
    py = sys.executable
    cmd = (
        f"{py} -m ess.cli trace record {out} -i udp_multicast -c 239.74.163.2 --duration-s 30 --max-frames 300 & REC=$!; "
        f"{py} {sender} {synth['log']}; wait $REC"
    )
    r = subprocess.run(["unshare", "--net", "sh", "-c", NETNS + cmd], capture_output=True, text=True, timeout=90, cwd=os.getcwd())
    assert r.returncode == 0, r.stdout + r.stderr
    assert "recorded 300 frames" in r.stdout
    assert "not_python_can_msgpack" in r.stderr, r.stderr  # the garbage datagrams, counted by reason
    got = list(trace_io.iter_trace(out))
    want = [trace_io.message_to_frame(m) for m in list(synth_messages(CODEC, 3.0))[:300]]
    assert [g[1:] for g in got] == [w[1:] for w in want]


# --------------------------------------------------------------------------- replay


def test_replay_closed_loop_trace_matches_and_reports_an_altered_command(closed_loop: Path, tmp_path: Path) -> None:
    r = ess("trace", "replay", str(closed_loop), "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(r.stdout)
    assert rep["steps"] == 750 and rep["compared"]["SUP_ENGINE_CMD"] == 750
    assert rep["differences_total"] == 0
    # alter one recorded command (re-encoded through the codec, so CRC and counter stay valid)
    frames = list(trace_io.iter_trace(closed_loop))
    cmd = CODEC.by_name["SUP_ENGINE_CMD"]
    idx = [i for i, f in enumerate(frames) if f[1] == cmd.frame_id]
    i = idx[400]
    vals = CODEC.decode_raw(cmd, frames[i][5])
    ctr = int(vals.pop("Counter"))
    vals.pop("Crc")
    recorded_fuel = vals["FuelMassCmd"]
    vals["FuelMassCmd"] = 100.0 if recorded_fuel != 100.0 else 50.0
    data = CODEC.encode("SUP_ENGINE_CMD", vals, counter=ctr)
    frames[i] = frames[i][:5] + (data,)
    altered = tmp_path / "altered.log"
    trace_io.write_candump(altered, frames)
    r = ess("trace", "replay", str(altered), "--json")
    assert r.returncode == 5, r.stdout + r.stderr  # differing frames > --max-diffs 0: a check failed
    rep = json.loads(r.stdout)
    assert rep["differing_frames"] == {"SUP_ENGINE_CMD": 1, "SUP_ESS_STATUS": 0}
    (d,) = rep["differences"]
    assert d["signal"] == "FuelMassCmd" and d["step"] == vals["StepEcho"]
    assert d["recorded"] == pytest.approx(vals["FuelMassCmd"]) and d["replayed"] == pytest.approx(recorded_fuel)
