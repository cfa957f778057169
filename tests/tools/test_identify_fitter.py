"""Stage 1 of the fit (tools.identify.fitter) on a true-machine trace."""

from __future__ import annotations

from pathlib import Path

from plant_sim.params import load_plant_params
from tools.identify.data import load_experiment
from tools.identify.experiment import RUNS, true_machine_params
from tools.identify.fitter import Fitter
from tools.identify.stages import STAGES


def test_stage1_recovers_starter_and_coulomb_friction(case1: Path) -> None:
    base = load_plant_params()
    truth = true_machine_params()
    exp = load_experiment(case1, RUNS["1"], base)
    stage1 = next(s for s in STAGES if s.name == "1")
    res = Fitter(base, workers=2).fit_stage(stage1, [exp], {}, truth)
    got = {e.key: e for e in res.estimates}
    for key in ("starter.armature_resistance_ohm", "starter.emf_constant_V_s_per_rad", "friction.afr1_Nm"):
        e = got[key]
        assert abs(e.value / e.true - 1.0) < 0.05, (key, e.value, e.true)
        assert abs(e.default / e.true - 1.0) > 0.05  # the true machine really differs there
    assert res.cost < 0.1 * res.cost_initial
