"""Traces that replay and interoperate (issue 19 items 1 and 2).

* the demo's own trace (``ess run demo-short --trace``) replays with 0 differences, carries
  epoch stamps (2026-01-01T00:00:00Z + simulated time) and survives can-utils' ``log2asc`` /
  ``asc2log`` with 0 ``ess trace check`` faults;
* ASAM MDF4: bus logging round trip (.log -> .mf4 -> .log, frames and stamps), and the
  DBC-decoded export read back with asammdf, signal for signal against ``ess trace decode``;
* several files and rotated sets; ``record`` on the in-process ``virtual`` bus warns;
* a lockstep run recorded across processes (udp_multicast in a private network namespace)
  carries simulated time and replays with 0 differences.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from ess.messages import load_codec
from ess.tracetime import SIM_EPOCH_ISO, SIM_EPOCH_S, EpochOffsetListener
from tools.process_pair import UDP_ARGS, NetNamespace, module_argv, netns_unavailable_reason, run_pair
from tools.trace import io as trace_io
from tools.trace.simtime import MAX_HELD, SimTimeStamper

CODEC = load_codec()
ESS = [sys.executable, "-m", "ess.cli"]


def ess(*args: str, timeout: float = 300, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ESS, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``ess run demo-short --trace`` for 60 s: two stops and the first restart (at ~51 s, where
    the stamps' rounding used to cut injection one step early)."""
    out = tmp_path_factory.mktemp("demo")
    r = ess("run", "demo-short", "--duration-s", "60", "--trace", "--out", str(out), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return out / "bus.log"


def _frames(p: Path) -> list[trace_io.Frame]:
    return list(trace_io.iter_trace(p))


# --------------------------------------------------------------------------- epoch stamps, replay


def test_epoch_is_the_documented_instant() -> None:
    from datetime import datetime, timezone

    assert datetime.fromtimestamp(SIM_EPOCH_S, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ") == SIM_EPOCH_ISO == "2026-01-01T00:00:00Z"


def test_demo_trace_has_epoch_stamps_of_simulated_time(demo: Path) -> None:
    fr = _frames(demo)
    t = np.array([f[0] for f in fr])
    assert t[0] == pytest.approx(SIM_EPOCH_S + 0.002, abs=1e-6)  # the first plant step
    assert t[-1] - SIM_EPOCH_S == pytest.approx(60.0, abs=1e-6)
    assert np.all(np.diff(t) >= 0)
    # the crank's step counter and the stamp agree: t = epoch + PlantStep x 2 ms (16-bit counter)
    crank = CODEC.by_name["PLANT_CRANK"]
    for f in fr[:: max(1, len(fr) // 500)]:
        if f[1] == crank.frame_id:
            k = int(CODEC.decode_raw(crank, f[5])["PlantStep"])
            assert round((f[0] - SIM_EPOCH_S) / 0.002) % 65536 == k


def test_demo_trace_replays_with_no_difference(demo: Path) -> None:
    r = ess("trace", "replay", str(demo), "--json", "--no-progress")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    rep = json.loads(r.stdout)
    assert rep["steps"] == 30000 and rep["compared"]["SUP_ENGINE_CMD"] == 30000 and rep["compared"]["SUP_ESS_STATUS"] == 601
    assert rep["differences_total"] == 0 and rep["unsolicited_safe_commands"] == 0
    # the trace holds the restart whose injection and solenoid used to differ by one step
    states = {int(CODEC.decode_raw(CODEC.by_name["SUP_ESS_STATUS"], f[5])["EssState"]) for f in _frames(demo) if f[1] == CODEC.by_name["SUP_ESS_STATUS"].frame_id}
    assert {1, 4, 5} <= states  # RUNNING, STOPPED, CRANKING


def test_replay_uses_the_recorded_supervisors_ess_config(demo: Path, tmp_path: Path) -> None:
    """--ess-config: the recorded run's defaults replay clean; a different neutral delay does not."""
    from ess import paths

    text = paths.config_file("ess").read_text()
    assert "neutral_delay_s = 5.0" in text
    other = tmp_path / "ess_other.toml"
    other.write_text(text.replace("neutral_delay_s = 5.0", "neutral_delay_s = 9.0", 1))
    same = ess("trace", "replay", str(demo), "--ess-config", str(paths.config_file("ess")), "--no-progress")
    assert same.returncode == 0, same.stdout[-2000:] + same.stderr
    diff = ess("trace", "replay", str(demo), "--ess-config", str(other), "--no-progress", "--json")
    assert diff.returncode == 5, diff.stderr
    rep = json.loads(diff.stdout)
    assert rep["differing_frames"]["SUP_ESS_STATUS"] > 0 or rep["differing_frames"]["SUP_ENGINE_CMD"] > 0


# --------------------------------------------------------------------------- can-utils


def _can_utils(tool: str) -> str:
    path = shutil.which(tool)
    assert path is not None, f"{tool} (can-utils) is a declared test tool (.ci/run installs can-utils)"
    return path


def test_log2asc_round_trip_has_no_check_fault(demo: Path, tmp_path: Path) -> None:
    asc, back = tmp_path / "demo.asc", tmp_path / "back.log"
    r = subprocess.run([_can_utils("log2asc"), "-I", str(demo), "-O", str(asc), "vcan0"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    text = asc.read_text()
    assert text.count("\ndate ") + text.startswith("date ") == 1  # one header, not one per "second"
    assert text.startswith("date Thu Jan  1 00:00:00 2026")
    for p in (asc,):
        c = ess("trace", "check", str(p), "--max-faults", "0", "--no-progress")
        assert c.returncode == 0 and " 0 fault(s)" in c.stdout.splitlines()[0], c.stdout[-2000:] + c.stderr
    r = subprocess.run([_can_utils("asc2log"), "-I", str(asc), "-O", str(back)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    c = ess("trace", "check", str(back), "--max-faults", "0", "--no-progress")
    assert c.returncode == 0, c.stdout[-2000:] + c.stderr
    a, b, d = _frames(demo), _frames(asc), _frames(back)
    assert len(a) == len(b) == len(d)
    assert [f[1:] for f in a] == [f[1:] for f in b] == [f[1:] for f in d]
    ta, tb, td = (np.array([f[0] for f in x]) for x in (a, b, d))
    assert np.max(np.abs((ta - ta[0]) - (tb - tb[0]))) < 1e-6
    assert np.max(np.abs((ta - ta[0]) - (td - td[0]))) < 1e-6


# --------------------------------------------------------------------------- MDF4


def test_mf4_bus_logging_round_trip(demo: Path, tmp_path: Path) -> None:
    mf4, blf, back = tmp_path / "demo.mf4", tmp_path / "demo.blf", tmp_path / "back.log"
    assert ess("trace", "convert", str(demo), str(mf4), "--no-progress").returncode == 0
    r = ess("trace", "record", str(blf), "--from-file", str(mf4))  # record reads .mf4 too
    assert r.returncode == 0, r.stderr
    assert ess("trace", "convert", str(blf), str(back), "--no-progress").returncode == 0
    a, m, d = _frames(demo), _frames(mf4), _frames(back)
    assert [f[1:] for f in a] == [f[1:] for f in m] == [f[1:] for f in d]
    for x in (m, d):
        assert max(abs(p[0] - q[0]) for p, q in zip(a, x, strict=True)) < 1e-6  # absolute stamps kept
    from asammdf import MDF

    from ess import paths

    with MDF(str(mf4)) as mdf:  # a standard MDF4 bus logging file: asammdf decodes it with the DBC itself
        assert mdf.header.start_time.timestamp() == SIM_EPOCH_S
        assert "CAN_DataFrame.ID" in mdf.channels_db
        dec = mdf.extract_bus_logging({"CAN": [(str(paths.dbc_path()), 0)]})
        speed = dec.get("PLANT_CRANK.EngineSpeedHr")
        crank = CODEC.by_name["PLANT_CRANK"]
        want = [CODEC.decode_raw(crank, f[5])["EngineSpeedHr"] for f in a if f[1] == crank.frame_id]
        np.testing.assert_allclose(speed.samples, want, rtol=0, atol=1e-9)
        assert speed.unit == "rpm"
    c = ess("trace", "check", str(mf4), "--no-progress")
    assert c.returncode == 0 and " 0 fault(s)" in c.stdout.splitlines()[0], c.stdout[-2000:] + c.stderr


def _decode_lines(text: str) -> dict[str, tuple[list[float], list[dict[str, str]]]]:
    """``ess trace decode`` lines by message: stamps and ``Signal=value`` texts."""
    out: dict[str, tuple[list[float], list[dict[str, str]]]] = {}
    for line in text.splitlines():
        ts, name, *cells = line.split()
        t, rows = out.setdefault(name, ([], []))
        t.append(float(ts))
        rows.append(dict(c.split("=", 1) for c in cells))
    return out


def test_mf4_export_read_back_by_asammdf_matches_decode(demo: Path, tmp_path: Path) -> None:
    from asammdf import MDF

    out = tmp_path / "decoded.mf4"
    r = ess("trace", "export", str(demo), "--mf4", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    dec = ess("trace", "decode", str(demo), "--no-progress")
    assert dec.returncode == 0, dec.stderr
    by_msg = _decode_lines(dec.stdout)
    assert set(by_msg) == set(CODEC.by_name)  # every message decoded, nothing flagged or unknown
    with MDF(str(out)) as mdf:
        start = mdf.header.start_time.timestamp()
        assert start == SIM_EPOCH_S
        for md in CODEC.by_name.values():
            t_dec, rows = by_msg[md.name]
            for sd in md.signals:
                sig = mdf.get(f"{md.name}.{sd.name}")
                assert (sig.unit or "") == (sd.unit or ""), (md.name, sd.name)
                assert sig.samples.size == len(rows), (md.name, sd.name)
                np.testing.assert_allclose(sig.timestamps + start, t_dec, atol=1e-6, rtol=0)
                cells = [row[sd.name] for row in rows]
                if sd.choices:
                    got = [v.decode() if isinstance(v, bytes) else str(v) for v in sig.samples]
                    assert got == cells, (md.name, sd.name)
                else:
                    want = np.array([np.nan if c == "NA" else float(c) for c in cells])
                    shown = max((len(c.split(".")[1]) for c in cells if "." in c), default=0)  # decimals decode prints
                    np.testing.assert_allclose(np.asarray(sig.samples, dtype=float), want, atol=0.5 * 10.0**-shown + 1e-9, rtol=0, equal_nan=True)
        ess_state = mdf.get("SUP_ESS_STATUS.EssState")
        assert {b"RUNNING", b"STOPPED", b"CRANKING"} <= set(ess_state.samples.tolist())
        speed = mdf.get("PLANT_CRANK.EngineSpeedHr")
        assert speed.unit == "rpm" and float(np.max(speed.samples)) > 800.0


def test_export_selection_and_bad_name(demo: Path, tmp_path: Path) -> None:
    from asammdf import MDF

    out = tmp_path / "sel.mf4"
    r = ess("trace", "export", str(demo), "--mf4", str(out), "-s", "EssState", "-s", "PLANT_CRANK.EngineSpeedHr", "--no-progress")
    assert r.returncode == 0, r.stderr
    with MDF(str(out)) as mdf:
        names = {n for n in mdf.channels_db if "." in n}
    assert names == {"SUP_ESS_STATUS.EssState", "PLANT_CRANK.EngineSpeedHr"}
    r = ess("trace", "export", str(demo), "--mf4", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "must end in .mf4" in r.stderr


# --------------------------------------------------------------------------- several files, rotated sets


def test_expand_traces_orders_a_rotated_set_by_number(tmp_path: Path) -> None:
    frames = [(SIM_EPOCH_S + 0.002 * i, 0x123, False, trace_io.DATA, 1, bytes([i % 256])) for i in range(12)]
    names = ["OUT_000", "OUT_001", "OUT_002", "OUT_101", "OUT_1000"]
    chunks = np.array_split(np.arange(12), len(names))
    for n, idx in zip(names, chunks, strict=True):
        trace_io.write_candump(tmp_path / f"{n}.log", [frames[i] for i in idx])
    want = [tmp_path / f"{n}.log" for n in names]
    shell_glob = sorted(tmp_path.glob("OUT_*.log"))  # what `OUT_*.log` gives: _1000 before _101
    assert shell_glob != want and trace_io.expand_traces(shell_glob) == want
    assert [f[5] for f in trace_io.iter_traces(shell_glob)] == [f[5] for f in frames]
    # the base name stands for the set, which must not miss a part
    with pytest.raises(trace_io.TraceError, match="OUT.log: rotated set has no part OUT_003.log between OUT_000.log and OUT_1000.log"):
        trace_io.expand_traces([tmp_path / "OUT.log"])
    for i in range(12):
        trace_io.write_candump(tmp_path / f"SET_{i:03d}.log", [frames[i]])
    assert trace_io.expand_traces([tmp_path / "SET.log"]) == [tmp_path / f"SET_{i:03d}.log" for i in range(12)]
    assert [f[5] for f in trace_io.iter_traces([tmp_path / "SET.log"])] == [f[5] for f in frames]
    # files that are not one set are read as given; one going back in time is an error naming both
    shutil.copy(tmp_path / "OUT_1000.log", tmp_path / "late.log")
    shutil.copy(tmp_path / "OUT_000.log", tmp_path / "early.log")
    with pytest.raises(trace_io.TraceError, match=r"early.log: starts at .* before the end of .*late.log"):
        list(trace_io.iter_traces([tmp_path / "late.log", tmp_path / "early.log"], tol=0.001))
    with pytest.raises(trace_io.TraceError, match="trace file does not exist"):
        trace_io.expand_traces([tmp_path / "NONE.log"])


def test_check_decode_busload_read_a_rotated_set_as_one_trace(demo: Path, tmp_path: Path) -> None:
    out = tmp_path / "rot.log"
    r = ess("trace", "record", str(out), "--from-file", str(demo), "--rotate-s", "7")
    assert r.returncode == 0, r.stderr
    parts = sorted(tmp_path.glob("rot_*.log"))
    assert len(parts) == 9  # 60 s in 7 s parts
    whole = ess("trace", "check", str(demo), "--json", "--no-progress")
    for argv in ([str(out)], [str(p) for p in parts]):
        got = ess("trace", "check", *argv, "--json", "--no-progress")
        assert got.returncode == 0, got.stderr
        assert json.loads(got.stdout) == json.loads(whole.stdout)
    one = ess("trace", "decode", str(demo), "-m", "SUP_ESS_STATUS").stdout
    assert one.count("\n") == 601 and ess("trace", "decode", str(out), "-m", "SUP_ESS_STATUS").stdout == one
    b1 = ess("trace", "busload", str(demo), "--json", "--no-progress")
    b2 = ess("trace", "busload", *[str(p) for p in parts], "--json", "--no-progress")
    assert json.loads(b1.stdout) == json.loads(b2.stdout)


def test_busload_bitrate_and_its_old_name() -> None:
    a = ess("trace", "busload", "--dbc-nominal", "--bitrate", "250000", "--json")
    b = ess("trace", "busload", "--dbc-nominal", "--bitrate-bps", "250000", "--json")
    c = ess("trace", "busload", "--dbc-nominal", "--json")
    assert a.returncode == b.returncode == c.returncode == 0
    assert a.stdout == b.stdout != c.stdout
    assert "--bitrate-bps" not in ess("trace", "busload", "--help").stdout


def test_record_on_the_virtual_bus_warns_that_it_is_in_process_only(tmp_path: Path) -> None:
    r = ess("trace", "record", str(tmp_path / "v.log"), "--duration-s", "0.3", "-i", "virtual", "-c", "ess")
    assert r.returncode == 0, r.stderr
    assert "interface 'virtual' is in-process only" in r.stderr and "udp_multicast" in r.stderr
    assert "recorded 0 frames" in r.stdout


# --------------------------------------------------------------------------- simulated time of a lockstep recording


class _Sink(can.Listener):
    def __init__(self) -> None:
        self.got: list[tuple[float, int]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.got.append((msg.timestamp, msg.arbitration_id))


def _crank(step: int, wall: float) -> can.Message:
    data = CODEC.encode("PLANT_CRANK", {"CrankSync": 0, "CrankAngle": 0.0, "EngineSpeedHr": 800.0, "PlantStep": step & 0xFFFF}, counter=step & 0xF)
    return can.Message(timestamp=wall, arbitration_id=CODEC.by_name["PLANT_CRANK"].frame_id, data=data, is_extended_id=True)


def _other(name: str, wall: float) -> can.Message:
    return can.Message(timestamp=wall, arbitration_id=CODEC.by_name[name].frame_id, data=bytes(8), is_extended_id=True)


def test_sim_time_stamper_rebuilds_the_step_time() -> None:
    sink = _Sink()
    st = SimTimeStamper(sink, CODEC, 0.002)
    crank_id = CODEC.by_name["PLANT_CRANK"].frame_id
    cmd_id = CODEC.by_name["SUP_ENGINE_CMD"].frame_id
    elec_id = CODEC.by_name["PLANT_ELEC"].frame_id
    st.on_message_received(_other("SUP_ENGINE_CMD", 100.0))  # a hello before the plant
    for k, step in enumerate([65534, 65535, 0, 1]):  # across the 16-bit wrap
        st.on_message_received(_other("PLANT_ELEC", 100.1 + k))  # sent before its step's crank
        st.on_message_received(_crank(step, 100.2 + k))
        st.on_message_received(_other("SUP_ENGINE_CMD", 100.3 + k))  # the answer
    st.on_message_received(_crank(30000, 200.0))  # a jump (a restarted plant): goes on one step later
    st.stop()
    t = [round((ts - SIM_EPOCH_S) / 0.002) for ts, _ in sink.got]
    ids = [i for _, i in sink.got]
    assert ids[:4] == [cmd_id, elec_id, crank_id, cmd_id]
    assert t == [65534, 65534, 65534, 65534, 65535, 65535, 65535, 65536, 65536, 65536, 65537, 65537, 65537, 65538]
    assert st.resyncs == 1 and st.cranks == 5 and not st.wall


def test_sim_time_stamper_keeps_wall_stamps_without_a_crank(capsys: pytest.CaptureFixture[str]) -> None:
    sink = _Sink()
    st = SimTimeStamper(sink, CODEC, 0.002)
    for i in range(MAX_HELD + 5):
        st.on_message_received(_other("PLANT_ELEC", 1000.0 + i))
    st.stop()
    assert st.wall and [ts for ts, _ in sink.got] == [1000.0 + i for i in range(MAX_HELD + 5)]
    assert "no valid PLANT_CRANK" in capsys.readouterr().err


def test_epoch_offset_listener_leaves_the_message_as_it_was() -> None:
    sink = _Sink()
    m = _other("PLANT_ELEC", 1.5)
    EpochOffsetListener(sink, 10.0).on_message_received(m)
    assert sink.got == [(11.5, m.arbitration_id)] and m.timestamp == 1.5


_REASON = netns_unavailable_reason()


def _igmp_users(ns: NetNamespace) -> int:
    r = ns.run(["cat", "/proc/net/igmp"], capture_output=True, text=True)
    for line in r.stdout.splitlines():
        f = line.split()
        if f and f[0].upper() == "02A34AEF":  # 239.74.163.2
            return int(f[1])
    return 0


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.skipif(_REASON is not None, reason=f"no private network namespace: {_REASON}")
def test_lockstep_run_recorded_across_processes_carries_simulated_time_and_replays(tmp_path: Path) -> None:
    out = tmp_path / "lockstep.log"
    with NetNamespace() as ns:
        rec = ns.popen(module_argv("ess.cli", "trace", "record", str(out), "--time", "sim", *UDP_ARGS), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 60
        while _igmp_users(ns) < 1 and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(0.3)
        res = run_pair(
            ["--mode", "lockstep", "--operator", "stop-start-cycle", "--duration-s", "20", *UDP_ARGS],
            ["--mode", "lockstep", *UDP_ARGS],
            ns=ns,
            workdir=tmp_path,
            timeout_s=300,
        )
        time.sleep(0.3)
        rec.send_signal(signal.SIGINT)
        so, se = rec.communicate(timeout=60)
    assert res.plant_rc == 0 and res.supervisor_rc == 0, res.plant_log[-1500:] + res.supervisor_log[-1500:]
    assert rec.returncode == 0 and "simulated time from PLANT_CRANK.PlantStep" in so, so + se
    fr = _frames(out)
    t = np.array([f[0] for f in fr])
    assert t[0] == pytest.approx(SIM_EPOCH_S + 0.002, abs=1e-6) and t[-1] == pytest.approx(SIM_EPOCH_S + 20.0, abs=1e-6)
    r = ess("trace", "replay", str(out), "--json", "--no-progress")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    rep = json.loads(r.stdout)
    assert rep["steps"] == 10000 and rep["compared"]["SUP_ENGINE_CMD"] == 10000 and rep["differences_total"] == 0
    # the supervisor process's hello before the plant and its safe repeats after it: not steps
    # (how many depends on the timing of the two processes' start and end: at least the first hello)
    assert 1 <= rep["unsolicited_safe_commands"] <= 0.01 * rep["steps"]
    # every period holds in simulated time; only those extra safe commands come "early"
    c = ess("trace", "check", str(out), "--json", "--no-progress", "--max-faults", "-1")
    chk = json.loads(c.stdout)
    assert set(chk["fault_counts"]) <= {"early"}, chk["fault_counts"]
    assert chk["fault_total"] <= rep["unsolicited_safe_commands"], chk["fault_counts"]
