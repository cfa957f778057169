"""The safety code is covered completely by its unit tests (issue 16 item 5).

The ESS state machine (supervisor/stop_start/), the transmit gate (supervisor/gate.py) and the
receive path (ess/receive.py, ess/e2e.py) must reach 100 % line AND branch coverage from the
unit tests named in ``SAFETY_TESTS`` alone - not from the closed-loop or process tests, which
run the code without checking each decision.  ``make coverage`` runs the same measurement and
prints the report.  (Mutation testing of the same modules: ``make mutation``, not in this run.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

#: The safety modules, as coverage.py's --source takes them.
SAFETY_MODULES = ("supervisor.stop_start", "supervisor.gate", "ess.receive", "ess.e2e")
#: Their unit tests (the same list as [tool.mutmut] in pyproject.toml and `make coverage`).
SAFETY_TESTS = (
    "tests/ess/test_e2e.py",
    "tests/ess/test_receive.py",
    "tests/ess/test_receive_edges.py",
    "tests/ess/test_receive_hostile.py",
    "tests/supervisor/test_node_hostile.py",
    "tests/supervisor/test_ess_starter.py",
    "tests/supervisor/test_ess_limits.py",
    "tests/supervisor/test_ess_coverage.py",
    "tests/supervisor/test_gate.py",
    "tests/supervisor/test_persist.py",
    "tests/supervisor/test_ess_adopt.py",
    # (directories: new tests go here without changing the list, which would make mutmut rerun everything)
    "tests/supervisor/stop_start/",
    "tests/ess/receive_path/",
)


@pytest.mark.slow
def test_safety_modules_have_full_line_and_branch_coverage_from_their_unit_tests(tmp_path: Path) -> None:
    env = {**os.environ, "COVERAGE_FILE": str(tmp_path / ".coverage")}
    run = [sys.executable, "-m", "coverage", "run", "--branch", f"--source={','.join(SAFETY_MODULES)}",
           "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *SAFETY_TESTS]
    r = subprocess.run(run, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = tmp_path / "coverage.json"
    r = subprocess.run([sys.executable, "-m", "coverage", "json", "-o", str(out)], cwd=REPO, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    files = json.loads(out.read_text())["files"]
    expected = {"supervisor/gate.py", "ess/receive.py", "ess/e2e.py"} | {
        str(p.relative_to(REPO)) for p in (REPO / "supervisor" / "stop_start").glob("*.py")
    }
    assert expected <= set(files), sorted(files)
    short = []
    for name in sorted(expected):
        s = files[name]["summary"]
        if s["missing_lines"] or s["missing_branches"] or s["num_partial_branches"]:
            short.append(f"{name}: lines {files[name]['missing_lines']}, branches {files[name]['missing_branches']}")
    assert not short, "below 100 % line/branch coverage:\n" + "\n".join(short)
