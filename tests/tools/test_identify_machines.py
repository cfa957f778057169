"""Issue 17's identification targets on three true machines that differ in different parameters (slow).

Each machine is recorded afresh (``ess experiment``'s runs, RUNS noise seeds)
and identified from its traces alone (``ess identify``'s pipeline):

* every estimate reported identified (identifiable and carried on) is within
  5 % of the machine's value - the battery's R0 and OCV among them;
* the validation fits (runs 3-2, 3-3) and every run's fit are >= 90 %;
* the engine inertia J_E (case 4, stage J) is reported identified and within 5 %.

The machines: tools.identify.machines.MACHINES (``tm`` config/true_machine.toml;
``battery`` the issue's case with J_E -20 %; ``weak`` battery R -20 %, J_E +10 %,
kfr0, afr2 and the ESS motor's inertia changed).  The default suite tests the
battery and J_E claims on the ``battery`` machine's stages
(tests/tools/test_identify_battery_inertia.py).
"""

from __future__ import annotations

from typing import Any

import pytest

from tools.identify.experiment import RUNS, run_experiment
from tools.identify.machines import MACHINES, machine_params
from tools.identify.pipeline import identify

pytestmark = pytest.mark.slow

@pytest.fixture(scope="module", params=sorted(MACHINES))
def identified(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Any, Any]:
    truth = machine_params(request.param)
    d = tmp_path_factory.mktemp(request.param)
    traces = {r: run_experiment(r, d, params=truth) for r in RUNS}
    return request.param, truth, identify(traces, d / "out", truth=truth, plots=False, progress=False)


def test_every_reported_identified_estimate_within_5_percent(identified: tuple[str, Any, Any]) -> None:
    name, _, res = identified
    reported = [e for st in res.stages for e in st.estimates if e.reported_identified]
    assert {"battery.internal_resistance_ohm", "engine.engine_inertia_kgm2"} <= {e.key for e in reported}, name
    for e in reported:
        assert e.true is not None and abs(e.value / e.true - 1.0) < 0.05, (name, e.key, e.value, e.true)


def test_validation_fits_at_least_90_percent(identified: tuple[str, Any, Any]) -> None:
    name, _, res = identified
    for run, v in res.validation.items():
        assert v["identified"] >= 90.0, (name, run, v)


def test_engine_inertia_within_5_percent(identified: tuple[str, Any, Any]) -> None:
    name, truth, res = identified
    je = next(e for st in res.stages if st.stage.name == "J" for e in st.estimates if e.key == "engine.engine_inertia_kgm2")
    assert je.reported_identified, (name, je.lumped_with, je.resolution)
    assert abs(je.value / truth.engine.engine_inertia_kgm2 - 1.0) < 0.05, (name, je.value)
