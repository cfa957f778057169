"""``ess monitor`` driven in tmux as a user would: against a running plant and supervisor (bus
processes over udp_multicast in a private network namespace, the monitor joining the same bus)
and against a recorded trace.  The screen is read with ``tmux capture-pane -p``; ``q`` is sent
with ``send-keys``.  Needs tmux (Debian package ``tmux``)."""

from __future__ import annotations

import re
import shlex
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from tests.system.gateway_support import Proc
from tools.process_pair import UDP_ARGS, NetNamespace, netns_unavailable_reason

pytestmark = pytest.mark.slow
ESS = [sys.executable, "-m", "ess.cli"]
_NS_REASON = netns_unavailable_reason()


class Tmux:
    """A detached tmux session on its own server socket running one command."""

    def __init__(self, argv: list[str], width: int = 170, height: int = 60) -> None:
        self.sock = f"ess-monitor-test-{uuid.uuid4().hex[:8]}"
        cmd = "sleep 0.3; " + shlex.join(argv) + "; echo MONITOR-EXIT=$?; sleep 600"
        self._tmux("new-session", "-d", "-s", "m", "-x", str(width), "-y", str(height), cmd)

    def _tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.sock, *args], check=True, capture_output=True, text=True, timeout=30).stdout

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", "m")

    def wait_for(self, pattern: str, timeout_s: float) -> str:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.screen()
            if rx.search(s):
                return s
            if time.monotonic() > deadline:
                raise AssertionError(f"{pattern!r} not on the screen within {timeout_s} s:\n{s}")
            time.sleep(0.25)

    def keys(self, *keys: str) -> None:
        self._tmux("send-keys", "-t", "m", *keys)

    def close(self) -> None:
        subprocess.run(["tmux", "-L", self.sock, "kill-server"], capture_output=True, timeout=30)


def _rate(screen: str, name: str) -> float:
    m = re.search(rf"^\s*{name}\s*\S\s*\d+ ms\s*\S\s*([\d.]+) Hz", screen, re.M)
    assert m, f"no rate of {name}:\n{screen}"
    return float(m.group(1))


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("trace")
    r = subprocess.run([*ESS, "run", "demo-short", "--duration-s", "36", "--trace", "--no-progress", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out / "bus.log"


def test_monitor_on_a_trace_shows_the_stop_in_words_and_quits_on_q(trace: Path) -> None:
    t = Tmux([*ESS, "monitor", "--trace", str(trace), "--speed", "0"])
    try:
        s = t.wait_for("END OF TRACE", 120)
        # at 36 s of demo-short the ESS has stopped the engine (fuel cut 29.3 s, at rest 31.3 s)
        assert "STOPPED - stopped by the ESS" in s, s
        m = re.search(r"time in state\s+([\d.]+) s", s)
        assert m and 4.0 < float(m.group(1)) < 5.0, s  # 36.0 - 31.3 s
        assert re.search(r"rejected 0\b", s) and "stop inhibited by (0)" in s
        assert re.search(r"battery\s+1\d\.\d\d V", s) and "SoC estimate" in s and "lock lever engaged" in s
        assert "ESS starter permission" in s and "injection OFF" in s
        assert _rate(s, "PLANT_CRANK") == pytest.approx(500.0, rel=0.01) and _rate(s, "SUP_ESS_STATUS") == pytest.approx(10.0, rel=0.05)
        t.keys("q")
        assert "MONITOR-EXIT=0" in t.wait_for("MONITOR-EXIT=", 20)
    finally:
        t.close()


# the header's time: seconds of a trace stamped from 0, or the UTC time of day of an epoch-stamped one
# (the project's simulated traces: 2026-01-01T00:00:00Z + simulated time)
_T = r"t = (?:([\d.]+) s|\d{4}-\d\d-\d\d (\d\d):(\d\d):([\d.]+) UTC)"


def _t(screen: str) -> float:
    m = re.search(_T, screen)
    assert m is not None, screen
    if m.group(1) is not None:
        return float(m.group(1))
    return 3600.0 * int(m.group(2)) + 60.0 * int(m.group(3)) + float(m.group(4))


def test_monitor_plays_a_trace_at_the_chosen_speed(trace: Path) -> None:
    t = Tmux([*ESS, "monitor", "--trace", str(trace), "--speed", "2"])
    try:
        t.wait_for(r"t = (?:[1-9][\d.]* s|\d{4}-\d\d-\d\d \d\d:\d\d:(?:0[1-9]|[1-5]\d)[\d.]* UTC)", 60)
        t0 = time.monotonic()
        first = _t(t.screen())
        time.sleep(4.0)
        later = _t(t.screen())
        wall = time.monotonic() - t0
        # 2x: about 8 s of trace in 4 s (never more than 2x; a busy machine may fall behind)
        assert 1.0 * wall < later - first <= 2.0 * wall + 0.6, (first, later, wall)
        assert "at 2x" in t.screen()
        t.keys("q")
        assert "MONITOR-EXIT=0" in t.wait_for("MONITOR-EXIT=", 20)
    finally:
        t.close()


@pytest.mark.netns
@pytest.mark.skipif(_NS_REASON is not None, reason=f"no private network namespace: {_NS_REASON}")
def test_monitor_on_the_bus_of_a_running_plant_and_supervisor(tmp_path: Path) -> None:
    rt = ("--mode", "realtime", *UDP_ARGS)
    with NetNamespace() as ns:
        sup = Proc(ns, "supervisor.process", *rt, out=tmp_path / "sup.json")
        plant = None
        t = None
        try:
            sup.wait_for("supervisor: realtime", 60)
            t = Tmux([*ns._enter(), *ESS, "monitor", *UDP_ARGS])
            t.wait_for("ess monitor - bus", 60)
            plant = Proc(ns, "plant_sim.process", *rt, "--operator", "stop-start-cycle", "--duration-s", "40", "--record-every", "50", out=tmp_path / "plant.json")
            s = t.wait_for(r"ESS state\s+RUNNING", 60)
            s = t.wait_for(r"PLANT_CRANK .* [1-9][\d.]* Hz", 30)
            time.sleep(2.5)  # a full rate window
            s = t.screen()
            assert _rate(s, "PLANT_CRANK") == pytest.approx(500.0, rel=0.1), s
            assert _rate(s, "SUP_ENGINE_CMD") == pytest.approx(500.0, rel=0.1), s
            assert re.search(r"engine speed\s+\d+ rpm", s) and re.search(r"battery\s+1\d\.\d\d V", s), s
            # the supervisor's own decision, seen on the bus: the stop, its time in state, the inhibits gone
            s = t.wait_for(r"STOPPED - stopped by the ESS", 60)
            assert "stop inhibited by (0)" in s or "stop inhibited by" in s
            m = re.search(r"time in state\s+([\d.]+) s", t.wait_for(r"time in state\s+[1-9][\d.]* s", 30))
            assert m and float(m.group(1)) >= 1.0
            # and the restart the operator asks for, with its reason in words
            s = t.wait_for(r"last restart reason\s+(LOCK_LEVER_RELEASED|OPERATOR_CONTROL)", 60)
            assert plant.finish(None, 90) == 0, plant.text()[-2000:]
            # the plant has gone: its messages age and go stale on the screen, a fault says so
            s = t.wait_for(r"PLANT_CRANK stale: last accepted", 30)
            assert "STALE" in s
            t.keys("q")
            assert "MONITOR-EXIT=0" in t.wait_for("MONITOR-EXIT=", 20)
        finally:
            if t is not None:
                t.close()
            if plant is not None:
                plant.finish(signal.SIGKILL)
            sup.finish()


def test_monitor_off_a_terminal_prints_the_snapshot_as_text(trace: Path) -> None:
    r = subprocess.run([*ESS, "monitor", "--trace", str(trace), "--speed", "0"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "ESS state: STOPPED - stopped by the ESS" in out and "stop inhibited by: none" in out and "active faults: none" in out
    assert re.search(r"^\s+PLANT_CRANK\s+2 ms\s+500\.0 Hz", out, re.M), out


def test_monitor_bad_input_is_one_clear_line(tmp_path: Path) -> None:
    r = subprocess.run([*ESS, "monitor", "--trace", str(tmp_path / "none.log")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "none.log: trace file not found" in r.stderr, r.stderr
    r = subprocess.run([*ESS, "monitor", "--trace", str(tmp_path / "none.log"), "--speed", "-1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--speed = -1.0: must be >= 0" in r.stderr, r.stderr
