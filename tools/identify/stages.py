"""The stages of the paper's Table 3: which runs, which candidate parameters, which outputs.

Each :class:`Stage` names its runs (:data:`tools.identify.experiment.RUNS`),
its candidate parameters (:class:`ParamSpec`, dotted keys of
``plant_sim.params.PlantParams``) and the parameters these experiments cannot
determine at all (``structural``, with the reason; never fitted).  The fitting
itself is :class:`tools.identify.fitter.Fitter`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ParamSpec", "Stage", "STAGES", "BATTERY_OCV_KEY"]


@dataclass(frozen=True)
class ParamSpec:
    """One candidate parameter: its dotted key in ``PlantParams`` and keys tied to it."""

    key: str
    label: str
    tied: tuple[str, ...] = ()  # set to the same value (e.g. k_tau = kS for an SI DC motor)
    lo: float = 0.5  # bounds as factors of the starting value
    hi: float = 2.0
    # forward-difference step in x = p/p0 (default [solver] diff_step_frac): larger for a parameter
    # that is a small part of what the outputs see (J_E is 6 % of the crank's J1: a 1 % step moves the
    # speed by less than its tooth-edge timing granularity, and the fit stalled 3 % short of the truth
    # on a noise-free trace)
    diff_step: float | None = None
    model_key: bool = True  # False: a reported quantity that is no key of PlantParams (the battery's OCV at the test's SoC)


@dataclass(frozen=True)
class Stage:
    """One stage of Table 3."""

    name: str
    runs: tuple[str, ...]
    candidates: tuple[ParamSpec, ...]
    use_current: bool  # fit the starter current too
    from_injection: bool  # residual window starts at the first injection (else at the key event)
    description: str
    structural: tuple[tuple[str, str], ...] = ()  # (parameter, why these experiments cannot determine it)
    use_starter_speed: bool = False  # fit the starter shaft speed while it turns on its own (case 4)
    # parameters an earlier stage identified that this stage's outputs depend on: the lumping test
    # moves them by their identification tolerance ([resolution] max_resolution_frac) and refits
    depends: tuple[str, ...] = ()
    closed_form: bool = False  # fitted by its own linear regression (tools.identify.battery), not the simulator
    screen: bool = True  # the correlation screening at the starting point (tools.identify.fitter.screen)
    rundown: bool = True  # fit the run-down after the starter's release (else the speed window ends there)
    # > 0: fit the speed band-passed - the smoothed speed less its moving average over this window
    # (one period of case 4's torque steps), over the steps only: what the steps do, without the
    # slow run-up and drift that friction and inertia share
    highpass_s: float = 0.0
    steps_only: bool = False  # fit the engine speed over case 4's torque steps only (not the run-up from rest)
    # the keys this stage determines for the later stages (default: all its candidates); the others
    # are fitted only so that they do not bias these, and keep the earlier stages' values and standing
    carries: tuple[str, ...] | None = None


BATTERY_OCV_KEY = "battery.ocv_at_test_soc_V"

STAGES: tuple[Stage, ...] = (
    Stage(
        "B",
        ("1", "4"),
        (
            ParamSpec("battery.internal_resistance_ohm", "R0 (battery, per unit)"),
            ParamSpec(BATTERY_OCV_KEY, "OCV (battery, at run 1's SoC)", model_key=False),
        ),
        use_current=False,
        from_injection=False,
        description="cases 1 and 4, PLANT_ELEC battery voltage against battery current: internal resistance and OCV, eq. (40) (before the starter, so that RS is the motor's own)",
        structural=(
            ("battery.resistance_temp_coeff_per_degC", "all tests at about 25 degC, where Rint has no temperature term; kept at its default (the lumping test moves it)"),
            ("battery.resistance_soc_factor", "one SoC per run: only Rint(SoC) is measured, R0 through the configured SoC factor (the lumping test moves it)"),
            ("battery.ocv_V map", "one SoC: the OCV at the test's SoC, not the map; the model starts from the rest voltage through the map either way"),
        ),
        closed_form=True,
    ),
    Stage(
        "1",
        ("1",),
        (
            ParamSpec("starter.armature_resistance_ohm", "RS"),
            ParamSpec("starter.emf_constant_V_s_per_rad", "kS (= k_tau)", tied=("starter.torque_constant_Nm_per_A",)),
            ParamSpec("starter.inertia_kgm2", "JS"),
            ParamSpec("engine.engine_inertia_kgm2", "JE"),
            ParamSpec("friction.kfr0_Nm_per_Pa", "kfr0"),
            ParamSpec("friction.afr1_Nm", "afr1"),
            ParamSpec("friction.afr2_Nm_s_per_rad", "afr2"),
        ),
        use_current=True,
        from_injection=False,
        description="case 1: starter motor, engine inertia and friction (alternator belt off, no injection), the battery of stage B fixed",
        depends=("battery.internal_resistance_ohm",),
        structural=(
            ("engine.flywheel_*, belt.crank_pulley_inertia_kgm2, load.inertia_kgm2", "on the crank with JE: only the sum J1 enters the speed; kept at data sheet / geometry values"),
            ("starter.cable_resistance_ohm", "in series with RS between the battery terminals (where PLANT_ELEC measures the voltage) and the motor: only RS + cable enters; kept at its geometry value (2 m of 35 mm2 copper + contacts)"),
            ("starter.friction_Nm", "while meshed it acts on the crank as RG x drag, inseparable from afr1; kept at its default"),
            ("friction.bfr*_per_degC", "all tests at one temperature (about 25 degC): a and b of eq. (18) cannot be separated; b kept at its default, a fitted"),
            ("starter.inductance_H", "L/R = 6 ms is below the 10 ms current sample period; kept at its default"),
        ),
    ),
    Stage(
        "J",
        ("4",),
        (
            ParamSpec("engine.engine_inertia_kgm2", "JE", diff_step=0.1),
            ParamSpec("ess_starter.inertia_kgm2", "JS (ESS motor)"),
            ParamSpec("ess_starter.friction_Nm", "ESS motor drag"),
            ParamSpec("friction.afr1_Nm", "afr1"),
            ParamSpec("friction.afr2_Nm_s_per_rad", "afr2"),
        ),
        use_current=False,
        from_injection=False,
        description="case 4: crank inertia from ESS motor torque steps at known torque (the free rotor's spin first: its own inertia and drag), friction re-fitted locally; up to the release",
        structural=(
            ("engine.flywheel_*, belt.crank_pulley_inertia_kgm2, load.inertia_kgm2", "on the crank with JE: the steps fix J1 = JE + JF + J12 + pumps; JE is J1 less the Table 1 / geometry values of the others"),
            ("ess_starter.torque_time_constant_s", "5 ms current loop: shifts each 0.25 s step by 2 %, not its slope; kept at its default"),
            ("friction.kfr0_Nm_per_Pa", "the steps swing the crank by +-35 rpm about a held 480 rpm: no load range to separate it from afr1; stage 1's value (the lumping test moves it)"),
        ),
        use_starter_speed=True,
        # the free rotor's inertia and drag are strongly correlated at the starting point by design (one
        # spin-up, one coast: two slopes for two unknowns); the resolution and lumping tests decide
        screen=False,
        rundown=False,
        steps_only=True,
        # afr1 and afr2 are re-fitted only to absorb the friction's share of the steps (with afr2 held
        # at its default, +-20 % of it moved J_E by 5.6 %); stage 1's values are kept
        carries=("engine.engine_inertia_kgm2", "ess_starter.inertia_kgm2", "ess_starter.friction_Nm"),
    ),
    Stage(
        "2",
        ("2",),
        (
            ParamSpec("alternator.rotor_inertia_kgm2", "JA"),
            ParamSpec("alternator.drag_torque_Nm", "alternator drag"),
        ),
        use_current=False,
        from_injection=False,
        description="case 2: alternator inertia (all components, no injection)",
        depends=("engine.engine_inertia_kgm2",),
        structural=(("belt.alternator_pulley_inertia_kgm2", "with JA: only J2 = JA + J21 enters; kept at its geometry value"),),
    ),
    Stage(
        "3",
        ("3-1",),
        (
            ParamSpec("combustion.combustion_efficiency", "combustion efficiency", lo=0.6, hi=1.0 / 0.98),
            ParamSpec("combustion.wiebe_duration_diffusion_deg", "delta-theta_d", diff_step=0.05),
            ParamSpec("combustion.wiebe_duration_premixed_deg", "delta-theta_p", diff_step=0.05),
            ParamSpec("combustion.wiebe_m_diffusion", "md", diff_step=0.05),
            ParamSpec("combustion.woschni_c2_m_per_sK", "cg", diff_step=0.05),
            ParamSpec("friction.afr3_Nm_s2_per_rad2", "afr3", diff_step=0.05),
        ),
        use_current=False,
        from_injection=True,
        description="case 3-1: combustion parameters (injection to normal idle)",
        depends=("engine.engine_inertia_kgm2", "battery.internal_resistance_ohm"),
        structural=(
            ("combustion.wiebe_a_*", "a = 6.9 fixes the burnt fraction at the end of each phase (99.9 %); a trade-off with the durations, kept at the literature value"),
            ("combustion.watson_*", "premixed fraction correlation (Watson et al. 1980); its effect on the speed is that of delta-theta_p"),
        ),
    ),
)
