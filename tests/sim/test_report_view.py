"""Reports that explain (issue 19): the stop accounting, the conditions, numbers rounded for
people, the decision log, and the single-file HTML report."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from plant_sim.operator import load_scenario
from sim.cli import scenario_path
from sim.report import headline_table, people, stop_accounts, write_decision_log, write_report
from supervisor.codes import EssState as S
from tests.sim.test_report import _off, _series


def _three_stops() -> dict:
    s = _series(
        [
            (10.0, S.RUNNING, 900.0), (1.0, S.STOPPING, 300.0), (9.0, S.STOPPED, 0.0), (0.5, S.CRANKING, 500.0), (10.0, S.RUNNING, 900.0),
            (1.0, S.STOPPING, 300.0), (9.0, S.STOPPED, 0.0), (0.5, S.CRANKING, 500.0), (10.0, S.RUNNING, 900.0),
            (1.0, S.STOPPING, 300.0), (8.0, S.STOPPED, 0.0),
        ]
    )  # fmt: skip
    i = int(np.flatnonzero(s["ess_state"] == S.STOPPED)[0]) + 3
    s["engine_speed_rpm"][i] = -120.0  # the crank turns back after the first stop
    return s


def test_stop_accounting_says_why_three_stops_give_two_restarts() -> None:
    acc = stop_accounts(_three_stops())
    assert [a["outcome"] for a in acc] == ["restarted", "restarted", "still stopped at the end"]
    assert [round(a["t_stop_s"], 1) for a in acc] == [10.0, 30.5, 51.0]
    assert acc[0]["rock_back_rpm"] == -120.0 and acc[1]["rock_back_rpm"] == 0.0
    assert acc[0]["reason"] == "NONE" and acc[2]["reason"] is None


def test_report_md_states_the_conditions_and_accounts_for_the_stops(tmp_path) -> None:
    sc = load_scenario(scenario_path("demo-short"))
    on = _three_stops()
    write_report(tmp_path, on, _series([(61.0, S.RUNNING, 900.0)]), "synthetic", plots=False, scenario_def=sc, ess_counts={"start_attempts": 2, "failed_starts": 0})
    md = (tmp_path / "report.md").read_text()
    assert "## Conditions" in md and "battery SoC 0.8, coolant 85 degC, ambient 20 degC" in md
    assert "3 x dig_dump" in md and "engine running at idle" in md
    assert "The ESS stopped the engine **3** time(s): 2 restarted, 1 still stopped at the end." in md
    assert "**Rock-back.**" in md and "-120 rpm" in md
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["ess_on"]["failed_starts"] == 0 and [a["outcome"] for a in m["ess_on"]["stop_outcomes"]][-1] == "still stopped at the end"


def test_numbers_for_people() -> None:
    assert people(149.99999999974537) == 150.0 and people(0.06857822639259702) == 0.0686 and people(3) == 3 and people(None) is None
    assert people(float("nan")) != people(float("nan")) and people(-94.87654) == -94.9


def test_headline_table_is_rounded(tmp_path) -> None:
    m = write_report(tmp_path, _three_stops(), _series([(61.0, S.RUNNING, 900.0)]), "synthetic", plots=False, ess_counts={"start_attempts": 2, "failed_starts": 0})
    m["wall_s"] = {"ess_on": 3.6081234, "ess_off": 2.1299999}
    text = headline_table(m)
    for row in ("engine stops", "restarts", "failed restarts", "fuel used", "fuel saved", "restart latency", "minimum battery voltage"):
        assert row in text, text
    assert re.search(r"engine stops\s+3\s+0", text) and re.search(r"failed restarts\s+0\s+-", text)
    assert [n for n in re.findall(r"\d+\.\d+", text) if len(n.replace(".", "").lstrip("0")) > 3] == [], text  # nothing like 149.99999999974537
    assert "(wall time 3.61 s + 2.13 s)" in text


def test_decision_log_lines(tmp_path) -> None:
    p = tmp_path / "decisions.log"
    write_decision_log(p, [(29.328, "IDLE_COUNTDOWN -> STOPPING: stop"), (31.31, "STOPPING -> STOPPED: engine stopped")], "demo")
    lines = p.read_text().splitlines()
    assert lines[1] == "   29.328 s  IDLE_COUNTDOWN -> STOPPING: stop" and lines[2].endswith("STOPPING -> STOPPED: engine stopped")
    with pytest.raises(FileNotFoundError):
        write_decision_log(tmp_path / "no" / "x.log", [], "")
