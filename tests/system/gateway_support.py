"""Helpers of the gateway tests (tests/system/test_gateway_*.py): processes in a private network
namespace whose output is read line by line while they run."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from tools.process_pair import NetNamespace, module_argv

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
UNIT = Path(__file__).resolve().parents[2] / "deploy" / "ess-supervisor.service"


def unit_setting(key: str) -> str:
    """The value of ``key=`` in deploy/ess-supervisor.service."""
    m = re.search(rf"^{key}=(.*)$", UNIT.read_text(), re.M)
    if m is None:
        raise KeyError(f"{key}= not in {UNIT}")
    return m.group(1).strip()


def unit_restart_s() -> float:
    """RestartSec= of the unit in seconds."""
    v = unit_setting("RestartSec")
    return float(v[:-2]) / 1e3 if v.endswith("ms") else float(v.rstrip("s"))


def unit_scheduling() -> list[str]:
    """The unit's Nice= and CPUScheduling*= as a command prefix (``nice -n N chrt -f P``): the
    priority systemd gives the supervisor from its exec on."""
    out = ["nice", "-n", unit_setting("Nice")]
    if unit_setting("CPUSchedulingPolicy") == "fifo":
        out += ["chrt", "-f", unit_setting("CPUSchedulingPriority")]
    return out


class Proc:
    """A process in ``ns`` whose output lines are collected as they come (a reader thread)."""

    def __init__(self, ns: NetNamespace, module: str, *args: str, out: Path | None = None, log_level: str = "INFO", prefix: Sequence[str] = ()) -> None:
        flag = "--out" if module == "plant_sim.process" else "--summary"
        extra = [flag, str(out)] if out is not None else []
        # prefix: e.g. unit_scheduling() - the unit's priority from the exec on (nice and chrt exec the program)
        self.p = ns.popen(
            list(prefix) +
            module_argv(module, "--log-level", log_level, *args, *extra),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=ENV,
        )
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            with self._cv:
                self.lines.append(line)
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    def wait_for(self, pattern: str, timeout_s: float, start: int = 0) -> re.Match[str]:
        """The first line from index ``start`` on that matches ``pattern`` (regex)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        i = start
        with self._cv:
            while True:
                while i < len(self.lines):
                    m = rx.search(self.lines[i])
                    if m:
                        return m
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or (self.p.poll() is not None and not self._t.is_alive()):
                    raise AssertionError(f"{pattern!r} not seen within {timeout_s} s:\n" + "".join(self.lines[-40:]))
                self._cv.wait(min(left, 0.2))

    def text(self) -> str:
        with self._cv:
            return "".join(self.lines)

    def finish(self, sig: int | None = signal.SIGTERM, timeout_s: float = 30.0) -> int:
        if sig is not None and self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            return self.p.wait(timeout=timeout_s)
        finally:
            if self.p.poll() is None:
                self.p.kill()
                self.p.wait()
            self._t.join(timeout=5)
