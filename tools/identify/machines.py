"""True machines for scoring the identification: ``config/true_machine.toml`` and two more that differ in other parameters.

Used by ``ess bench identify --machine NAME`` and tests/tools/test_identify_machines.py;
never by ``ess identify`` (it reads traces only).  Source of every deviation:
identification test design (plausible unit-to-unit and wear deviations of 10-30 %).
"""

from __future__ import annotations

from plant_sim.params import PlantParams, load_plant_params

__all__ = ["MACHINES", "machine_params"]

MACHINES: dict[str, dict[str, float]] = {
    # config/true_machine.toml: RS +15 %, kS -5.7 %, J_E +20 %, afr1 +12 %, JA +16 %, delta-theta_d +15 %
    "tm": {},
    # issue 17's case: battery R +30 %, RS -10 %, kS +4 %, afr1 -15 %, combustion efficiency -5 %; and J_E -20 %
    "battery": {
        "battery.internal_resistance_ohm": 0.0045 * 1.3,
        "starter.armature_resistance_ohm": 0.010 * 0.9,
        "starter.emf_constant_V_s_per_rad": 0.035 * 1.04,
        "starter.torque_constant_Nm_per_A": 0.035 * 1.04,
        "friction.afr1_Nm": 25.9 * 0.85,
        "combustion.combustion_efficiency": 0.98 * 0.95,
        "engine.engine_inertia_kgm2": 0.05 * 0.8,
    },
    # battery R -20 %, J_E +10 %, kfr0 +15 %, afr2 -15 %, the ESS motor's and the starter's inertia +15 %
    "weak": {
        "battery.internal_resistance_ohm": 0.0045 * 0.8,
        "engine.engine_inertia_kgm2": 0.05 * 1.1,
        "friction.kfr0_Nm_per_Pa": 2.0e-6 * 1.15,
        "friction.afr2_Nm_s_per_rad": 0.058 * 0.85,
        "ess_starter.inertia_kgm2": 1.0e-3 * 1.15,
        "starter.inertia_kgm2": 5.0e-4 * 1.15,
    },
}


def machine_params(name: str) -> PlantParams:
    """The true machine ``name`` (:data:`MACHINES`; ``tm``: config/true_machine.toml over config/plant.toml)."""
    from tools.identify.experiment import true_machine_params
    from tools.identify.model import with_values

    if name not in MACHINES:
        raise KeyError(f"unknown machine {name!r}; known: {', '.join(MACHINES)}")
    return true_machine_params() if name == "tm" else with_values(load_plant_params(), MACHINES[name])
