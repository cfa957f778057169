"""Issue 17: the battery from PLANT_ELEC before the starter (stage B), and the crank inertia from case 4 (stage J).

One true machine the fit was not tuned on, whose battery resistance is +30 %
and whose engine inertia J_E is -20 % (with the starter's RS -10 % and kS +4 %):

* stage B's regression of eq. (40) recovers the battery's R0 and OCV within
  5 %, reports them identified, and its lumping test moved the SoC factor;
* with stage B's battery, stage 1 reports RS identified within 5 % (before,
  the fit folded the battery's +30 % into RS: +8.7-9.5 %, reported identified);
* stage J (case 4: the ESS motor spun free, then stepped at known torque about
  a held speed) recovers J_E within 5 % (J_E is 6 % of the crank's J1: 0.3 %
  of J1) and reports it identified with kfr0 moved by +-20 % (afr1 and afr2
  are refitted there, locally: not carried to later stages).

The whole identification on three machines is tests/tools/test_identify_machines.py (slow).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plant_sim.params import load_plant_params
from tools.identify.battery import battery_regression, fit_battery
from tools.identify.data import load_experiment
from tools.identify.experiment import RUNS, BenchScript, bench_signals, run_experiment
from tools.identify.fitter import Fitter
from tools.identify.model import with_values
from tools.identify.params import load_identify_params
from tools.identify.stages import BATTERY_OCV_KEY, STAGES

MACHINE = {
    "battery.internal_resistance_ohm": 0.0045 * 1.3,
    "engine.engine_inertia_kgm2": 0.05 * 0.8,
    "starter.armature_resistance_ohm": 0.010 * 0.9,
    "starter.emf_constant_V_s_per_rad": 0.035 * 1.04,
    "starter.torque_constant_Nm_per_A": 0.035 * 1.04,
}
STAGE = {s.name: s for s in STAGES}


@pytest.fixture(scope="module")
def machine(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    base = load_plant_params()
    truth = with_values(base, MACHINE)
    d = tmp_path_factory.mktemp("bj")
    exps = {r: load_experiment(run_experiment(r, d, params=truth), RUNS[r], base) for r in ("1", "4")}
    return {"base": base, "truth": truth, "exps": exps}


def test_case4_script_spins_the_free_rotor_then_steps_the_meshed_motor() -> None:
    spec = RUNS["4"]
    free = bench_signals(spec, 1.2)
    assert free["StarterMode"] == 1 and free["SolenoidCmd"] == 0 and free["StarterTorqueCmd"] > 0
    assert bench_signals(spec, 3.0)["StarterTorqueCmd"] == 0.0  # coasting, pinion out
    steps = {bench_signals(spec, t)["StarterTorqueCmd"] for t in np.arange(4.0, 9.5, 0.01)}
    assert steps == {3.75 + 3.0, 3.75 - 3.0}  # at the held speed: the PI's start +- the step
    assert all(bench_signals(spec, t)["SolenoidCmd"] == 1 for t in np.arange(3.31, 9.5, 0.01))
    assert bench_signals(spec, 10.0) == {"SolenoidCmd": 0, "StarterMode": 1, "InjectionEnable": 0, "StarterTorqueCmd": 0.0, "FuelMassCmd": 0.0}
    assert bench_signals(RUNS["1"], 2.0)["SolenoidCmd"] == 1 and bench_signals(RUNS["1"], 4.0)["SolenoidCmd"] == 0


def test_case4_bench_holds_the_mean_speed_on_a_lighter_machine() -> None:
    """The PI under the steps raises or lowers the mean torque with the machine's friction."""
    script = BenchScript(RUNS["4"], 0.002)
    t = np.arange(4.0, 9.0, 0.002)
    slow = [script.signals(x, 400.0)["StarterTorqueCmd"] for x in t]  # below the held 480 rpm
    assert script.mean_Nm > 3.75 + 0.5 and max(slow) <= 12.0


def test_battery_regression_recovers_r0_and_ocv(machine: dict[str, Any]) -> None:
    base, truth, exps = machine["base"], machine["truth"], machine["exps"]
    res = fit_battery(STAGE["B"], [exps["1"], exps["4"]], base, load_identify_params(), truth)
    est = {e.key: e for e in res.estimates}
    r0 = est["battery.internal_resistance_ohm"]
    assert r0.identifiable and abs(r0.value / r0.true - 1) < 0.05, (r0.value, r0.true)
    assert abs(r0.default / r0.true - 1) > 0.2  # the machine really differs
    ocv = est[BATTERY_OCV_KEY]
    assert ocv.identifiable and abs(ocv.value - ocv.true) < 0.01
    # the lumping test moved the configured SoC factor: at SoC 0.9 it shifts R0 by ~2 %, under 5 %
    assert 0.005 < abs(r0.sensitivity["battery.resistance_soc_factor"]) < 0.05
    assert "battery.ocv_at_test_soc_V" not in res.values()  # reported, not a plant key


def test_battery_regression_fails_the_gate_when_the_soc_factor_is_unknown(machine: dict[str, Any]) -> None:
    """The lumping test can fail: at a 4x wider SoC-factor prior R0 is no longer reported identified."""
    base, exps = machine["base"], machine["exps"]
    wide = load_identify_params(overrides={"lumping.nuisance_spread_frac": 0.9})
    res = fit_battery(STAGE["B"], [exps["1"], exps["4"]], with_values(base, {"battery.resistance_soc_factor": 3.0}), wide)
    r0 = res.estimates[0]
    assert not r0.identifiable and "battery.resistance_soc_factor" in r0.lumped_with


def test_battery_residual_is_the_voltage_noise(machine: dict[str, Any]) -> None:
    x, _, r, m = battery_regression([machine["exps"]["1"]], machine["base"])
    assert m > 300
    assert 0.5 * 0.02 < float(np.std(r)) < 1.5 * 0.02  # config/plant.toml battery_voltage_noise_V


def test_stage1_with_the_battery_reports_rs_as_the_motors_own(machine: dict[str, Any]) -> None:
    base, truth, exps = machine["base"], machine["truth"], machine["exps"]
    rb = fit_battery(STAGE["B"], [exps["1"], exps["4"]], base, load_identify_params(), truth)
    res = Fitter(base, workers=2).fit_stage(STAGE["1"], [exps["1"]], rb.values(), truth, identified=["battery.internal_resistance_ohm"])
    got = {e.key: e for e in res.estimates}
    rs = got["starter.armature_resistance_ohm"]
    assert rs.identifiable and abs(rs.value / rs.true - 1) < 0.05, (rs.value, rs.true)
    assert "battery.internal_resistance_ohm" in rs.sensitivity  # the lumping test moved the battery too
    for e in got.values():
        if e.reported_identified:
            assert abs(e.value / e.true - 1) < 0.05, (e.key, e.value, e.true)


def test_stage_j_recovers_the_engine_inertia(machine: dict[str, Any]) -> None:
    base, truth, exps = machine["base"], machine["truth"], machine["exps"]
    nuisance = ["starter.inertia_kgm2", "friction.afr2_Nm_s_per_rad", "friction.kfr0_Nm_per_Pa"]  # stage 1 leaves these undetermined
    res = Fitter(base, workers=2).fit_stage(STAGE["J"], [exps["4"]], {}, truth, nuisance)
    got = {e.key: e for e in res.estimates}
    je = got["engine.engine_inertia_kgm2"]
    assert je.identifiable and abs(je.value / je.true - 1) < 0.05, (je.value, je.true)
    assert abs(je.default / je.true - 1) > 0.2
    assert "friction.kfr0_Nm_per_Pa" in je.sensitivity  # moved +-20 % by the lumping test
    assert got["friction.afr2_Nm_s_per_rad"].local and "friction.afr2_Nm_s_per_rad" not in res.values()  # refitted here, not carried
    for e in got.values():
        if e.reported_identified:
            assert abs(e.value / e.true - 1) < 0.05, (e.key, e.value, e.true)
