"""``ess experiment`` and ``ess identify`` on the command line (tools.identify.cli)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def test_experiment_cli_writes_trace(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "ess.cli", "experiment", "--case", "2", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "case2.log").stat().st_size > 100_000


def test_identify_cli_rejects_missing_traces(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "ess.cli", "identify", "--dir", str(tmp_path), "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "case1.log" in r.stderr


def test_experiment_cli_records_case4(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "ess.cli", "experiment", "--case", "4", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "case4.log").stat().st_size > 300_000
