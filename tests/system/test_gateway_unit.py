"""deploy/ess-supervisor.service passes `systemd-analyze verify` without a warning (issue 14, item 3).

The unit is verified as it is, inside a throw-away root that holds the one file the unit needs
(its ExecStart executable) and the host's /usr (the standard targets).  .ci/run installs the
Debian package ``systemd`` for ``systemd-analyze``; without it this test skips."""

from __future__ import annotations

import configparser
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "deploy" / "ess-supervisor.service"
ANALYZE = shutil.which("systemd-analyze")


def _unit() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    text = UNIT.read_text().replace("\\\n", " ")
    cp.read_string(text)
    return cp


def _verify(unit: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    root = tmp_path / "root"
    exec_start = _unit()["Service"]["ExecStart"].split()[0]
    exe = root / exec_start.lstrip("/")
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    (root / "usr").symlink_to("/usr")
    dest = root / "etc" / "systemd" / "system" / unit.name
    dest.parent.mkdir(parents=True)
    shutil.copy(unit, dest)
    return subprocess.run([ANALYZE, "verify", f"--root={root}", str(dest)], capture_output=True, text=True, timeout=120)


def _complaints(r: subprocess.CompletedProcess[str], name: str) -> list[str]:
    stem = name.rsplit(".", 1)[0]
    return [line for line in (r.stdout + r.stderr).splitlines() if stem in line]


@pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed (Debian package systemd; .ci/run installs it)")
def test_the_unit_verifies_clean(tmp_path):
    r = _verify(UNIT, tmp_path)
    assert r.returncode == 0 and not _complaints(r, UNIT.name), r.stdout + r.stderr


@pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed (Debian package systemd; .ci/run installs it)")
def test_verify_catches_a_start_limit_key_in_the_wrong_section(tmp_path):
    """The check can fail: the old unit's StartLimitIntervalSec in [Service] is reported."""
    bad = tmp_path / "ess-bad.service"
    bad.write_text(UNIT.read_text().replace("[Service]\n", "[Service]\nStartLimitIntervalSec=60\n", 1))
    r = _verify(bad, tmp_path)
    assert any("Unknown key" in line and "StartLimitIntervalSec" in line for line in _complaints(r, bad.name)), r.stderr


def test_the_unit_fits_the_supervisor():
    u = _unit()
    unit, service = u["Unit"], u["Service"]
    assert "StartLimitIntervalSec" in unit and "StartLimitBurst" in unit
    assert "StartLimitIntervalSec" not in service and "StartLimitBurst" not in service
    assert service["Type"] == "notify" and service["NotifyAccess"] == "all"  # the worker notifies
    assert float(service["WatchdogSec"].rstrip("s")) >= 1.0
    assert service["StateDirectory"] == "ess"
    assert "--warm-restart" in service["ExecStart"]
    # the supervisor's own entry point, not the `ess` front end that imports every command's package
    assert service["ExecStart"].split()[1:3] == ["-m", "supervisor.process"]
    # SCHED_FIFO from the exec on: a restart's start-up is not held up by a busy machine
    assert service["CPUSchedulingPolicy"] == "fifo" and int(service["CPUSchedulingPriority"]) <= int(service["LimitRTPRIO"])
    assert service["RestartSec"].endswith("ms") and float(service["RestartSec"][:-2]) <= 500.0
