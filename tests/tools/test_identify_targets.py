"""Issue #8's targets for the whole identification (``ess identify``), seeded.

One run of the three stages on freshly recorded true-machine traces (the RUNS
noise seeds, config/true_machine.toml over config/plant.toml):

* every estimate the identification reports as identifiable is within 5 % of
  the true machine's value, and the ones the true machine really changes
  (RS, kS, afr1) are among them;
* the engine inertia J_E (case 4, stage J) is identified within 5 %, and the
  diffusion burn duration, which case 3-1 trades against it, is identified
  within 5 % or not reported identified;
* the validation fit on runs 3-2 and 3-3 is >= 90 % and the default model's
  is clearly lower;
* the proposed start, with the controller overlay the identification wrote,
  meets its start targets on the true machine.

Slow: one whole identification and one start.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ess import paths
from tools.identify.pipeline import identify
from tools.identify.experiment import RUNS, TRUE_MACHINE, run_experiment, true_machine_params

pytestmark = pytest.mark.slow

CHANGED = ("starter.armature_resistance_ohm", "starter.emf_constant_V_s_per_rad", "friction.afr1_Nm")


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    d = tmp_path_factory.mktemp("ident")
    traces = {r: run_experiment(r, d) for r in RUNS}
    res = identify(traces, d / "out", truth=true_machine_params(), plots=False, progress=False)
    return res, d / "out"


def _estimates(res: Any) -> dict[str, Any]:
    return {e.key: e for st in res.stages for e in st.estimates if not e.local}  # a stage-local refit (stage J's afr1) does not replace the estimate carried on


def test_identifiable_parameters_within_5_percent_of_the_true_machine(identified: tuple[Any, Path]) -> None:
    res, _ = identified
    est = _estimates(res)
    ident = {k: e for k, e in est.items() if e.reported_identified and e.true is not None}
    assert set(CHANGED) <= set(ident), sorted(ident)
    for k, e in ident.items():
        assert abs(e.value / e.true - 1.0) < 0.05, (k, e.value, e.true)
    for k in CHANGED:
        assert abs(est[k].default / est[k].true - 1.0) > 0.05  # the true machine really differs there


def test_combustion_duration_identified_only_within_5_percent(identified: tuple[Any, Path]) -> None:
    """Case 3-1 trades delta-theta_d against the crank inertia; with J_E from case 4 (stage J) it is
    either identified within 5 % or reported lumped / not resolved - never identified off the truth."""
    res, out = identified
    key = "combustion.wiebe_duration_diffusion_deg"
    e = _estimates(res).get(key)
    report = (out / "report.md").read_text()
    assert key in report
    if e is not None and e.reported_identified:
        assert abs(e.value / e.true - 1.0) < 0.05, (e.value, e.true)
    je = _estimates(res)["engine.engine_inertia_kgm2"]
    assert je.reported_identified and abs(je.value / je.true - 1.0) < 0.05, (je.value, je.true)


def test_validation_fit_on_3_2_and_3_3(identified: tuple[Any, Path]) -> None:
    res, _ = identified
    for run in ("3-2", "3-3"):
        v = res.validation[run]
        assert v["identified"] >= 90.0, (run, v)
        assert v["default"] <= v["identified"] - 20.0, (run, v)  # measured 34-51 % against 98 %


def test_identification_within_its_time_budget(identified: tuple[Any, Path]) -> None:
    res, _ = identified
    assert res.elapsed_s <= 300.0


def test_proposed_start_meets_targets_on_true_machine_with_identified_controllers(identified: tuple[Any, Path]) -> None:
    from sim.cli import run_start, to_start_series
    from sim.metrics import compute_metrics

    _, out = identified
    series = run_start(
        "proposed",
        duration_s=5.0,
        plant_config=(str(paths.config_file(TRUE_MACHINE)),),
        controllers=(str(paths.config_file("controllers")), str(out / "identified_controllers.toml")),
    )
    s = to_start_series(series)
    m = compute_metrics(s)
    assert math.isfinite(m.time_to_band_s)
    assert m.time_to_band_s <= 1.5
    assert m.overshoot_percent <= 3.0
    t_band = s.t_request_s + m.time_to_band_s
    before = series["t_s"] <= t_band
    assert np.all(series["fuel_cmd_mg"][before] == 0.0) and np.all(series["injection_enable"][before] == 0.0)  # no fuel during the crank
    assert np.min(series["battery_voltage_V"]) >= 9.0
    assert math.isfinite(m.time_to_stable_s)
