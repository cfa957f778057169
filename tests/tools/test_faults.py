"""``ess faults``: the campaign as a command - table and JSON, real cases run, an unknown case is a
user error (exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys

from tools.faults.cli import table
from tools.faults.inprocess import CaseResult


def _ess(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ess.cli", *args], capture_output=True, text=True, timeout=600)


def test_json_of_two_real_cases() -> None:
    r = _ess("faults", "--in-process-only", "--case", "fd_frame", "--case", "one_foreign_jump", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    cases = doc["cases"]
    assert [c["case"] for c in cases] == ["valid PLANT_CRANK as a CAN FD frame", "one foreign SUP_ENGINE_CMD with a counter jump"]
    assert all(c["where"] == "in-process" and c["detected"] and c["safe_state"] for c in cases)
    assert cases[0]["measured"]["rejected"] == {"fd_frame": 1}
    assert cases[1]["measured"]["genuine_rejected"] == 0


def test_the_table_has_every_column_and_the_verdicts() -> None:
    r = _ess("faults", "--in-process-only", "--case", "step_jump")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split(" | ")[0].strip() == "case" and "detected" in lines[0] and "engine" in lines[0]
    row = lines[2]
    assert row.startswith("one forged PLANT_CRANK, PlantStep +30000") and "yes (supervisor 1 fr/0 ms)" in row and "| yes  |" in row


def test_table_says_no_and_prints_the_note() -> None:
    res = [CaseResult("c1", "in-process", False, {}, False, "", "engine x", note="why not")]
    t = table(res)
    assert "| no " in t and "| NO " in t and "c1: why not" in t


def test_an_unknown_case_is_exit_2() -> None:
    r = _ess("faults", "--case", "nosuch")
    assert r.returncode == 2 and "unknown case" in r.stderr and "Traceback" not in r.stderr


def test_secoc_cost_is_computed_from_the_dbc() -> None:
    from ess.messages import load_codec
    from tools.faults.secoc import free_bits, secoc_cost
    from tools.trace.busload import frame_bits

    codec = load_codec()
    c = secoc_cost(codec, mac_bits=24, fv_bits=8)
    protected = [md for md in codec.by_name.values() if md.protected]
    assert set(c["messages"]) == {md.name for md in protected} and c["authenticator_bytes"] == 4
    want = sum(100.0 * frame_bits(4) / md.cycle_time_s / 500_000 for md in protected)
    assert abs(c["extra_pct"] - want) < 1e-9 and abs(c["extra_frames_per_s"] - sum(1 / md.cycle_time_s for md in protected)) < 1e-9
    assert all(free_bits(codec, md.name) < 32 for md in protected)  # no 8-byte frame has room for the authenticator
    assert secoc_cost(codec, mac_bits=32)["authenticator_bytes"] == 5
    r = _ess("faults", "--secoc")
    assert r.returncode == 0 and f"{c['load_with_secoc_pct']:.1f} %" in r.stdout
