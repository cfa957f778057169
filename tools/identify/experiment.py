"""``ess experiment``: the Table 3 test cases run on the "true machine", recorded as bus traces.

The traces stand in for measurements on the real excavator: the plant runs
with ``config/true_machine.toml`` over ``config/plant.toml`` (values the
identification does not know), with the plant's seeded sensor noise and the
DBC's quantisation, and every frame goes through the message layer into a
candump ``.log``.  The identification (:mod:`tools.identify.pipeline`) reads only
these traces.

Test cases (docs/MODEL.md section 3, Table 3):

``1``   engine start on the conventional starter, alternator belt off, no
        injection - a scripted test-bench command source switches the
        solenoid on at the key event for ``BENCH_CRANK_S`` and off again, then
        the engine runs down;
``2``   the same with all components (belt and alternator connected);
``3``   full starts with injection to normal idle by the supervisor's
        traditional start (ECU PID), three runs ``3-1`` (training), ``3-2`` and
        ``3-3`` (validation) at slightly different temperature and state of
        charge (the paper's tests were all at about 25 degC);
``4``   crank inertia (not in Table 3; issue 17): the ESS motor, a torque-controlled machine
        whose torque is its command (docs/MODEL.md section 2.6), first spun on its own with the
        pinion out (:data:`INERTIA_SPIN_TORQUE_NM` for :data:`INERTIA_SPIN_S`, then coasting to
        rest: its own inertia and drag, from the starter speed on ``PLANT_ELEC``), then meshed at
        rest and stepped +-:data:`INERTIA_STEP_NM` about a held mean (:class:`BenchScript`) with the belt off
        and no injection: each step changes the crank's acceleration by RG dtau / (J1 + RG^2 JS)
        while friction and the gas torque, functions of speed and angle, do not jump - so the
        steps fix the crank inertia J1 and with it JE (eq. (6)); released, the engine runs down.

Which conditions a run had (belt on or off) is a fact of the test set-up that
no frame carries; :data:`RUNS` is the one place it is written down and the
identification takes it from there.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import can

from ess import paths
from ess.messages import MessageCodec, Transmitter, load_codec
from plant_sim.node import PlantNode
from plant_sim.params import PlantParams, load_plant_params
from plant_sim.plant import ActuatorCommand, InitialConditions, Plant, PlantInputs, SensorReadings, TrueState

log = logging.getLogger(__name__)

__all__ = ["RunSpec", "RUNS", "CASES", "TRUE_MACHINE", "BENCH_KEY_S", "BENCH_CRANK_S", "true_machine_params", "run_experiment"]

TRUE_MACHINE = "true_machine"  # config/true_machine.toml (resolved through ess.paths, so ESS_CONFIG_DIR applies)

# Key event of every run (test design: 1 s at rest first, so 100 PLANT_ELEC rest
# voltages fix the initial state of charge to ~0.002 through the OCV map - a
# 0.014 SoC error from 10 samples shifted the cranking speed visibly).
BENCH_KEY_S = 1.0
# Test-bench script of cases 1 and 2 (judgement: long enough for the starter to
# reach its steady cranking speed, ~1 s, and to see 1.5 s of it; the run-down
# after release separates inertia from the starter torque).
BENCH_CRANK_S = 2.5
# Test-bench script of case 4 (judgement, from the ESS motor's ratings in config/plant.toml
# [ess_starter]): 1 N m on the free rotor (1e-3 kg m2, 0.2 N m drag) reaches ~3000 rpm in 0.4 s and
# coasts to rest in ~1.6 s, well inside the 12000 rpm limit; then meshed at rest, run up at
# 12 N m to ~450 rpm, then stepped +-3 N m every 0.2 s about a mean that a slow PI on
# the measured speed holds at 480 rpm (BenchScript): the crank swings +-35 rpm, where the motor is
# limited neither by its 8 kW nor by the 700 A DC limit (~450 A at 6.5 N m), so its torque is the
# command, and the rotor's drag keeps the over-running clutch locked.  The step length: a viscous
# friction (afr2) error b rounds each step's speed ramp like an inertia error of ~b t / (4 J), so
# shorter steps read J less through friction (measured, afr2 +-20 %: J_E +5.5 % at 0.35 s steps);
# the speed swing, and the signal, shrink with them - 0.2 s keeps the swing 20x the smoothed noise.
INERTIA_SPIN_TORQUE_NM = 1.0
INERTIA_SPIN_S = 0.4
INERTIA_MESH_AT_S = 2.3  # after the key event: the free rotor is at rest again
INERTIA_STEPS_AT_S = 2.45  # after the key event: the pinion has meshed (30 ms) and settled
INERTIA_RUNUP_NM = 12.0  # 132 N m at the crank: over the first compressions from rest (8 N m is the smallest peak that restarts every stop, config/plant.toml [ess_starter])
INERTIA_RUNUP_S = 0.5  # to ~450 rpm, where 5 N m about holds the speed
INERTIA_STEP_NM = 3.0  # +-3 N m about the held mean (+-33 N m at the crank)
INERTIA_MIN_NM = 0.5  # never below: the rotor's 0.2 N m drag and the engine's deceleration keep the clutch locked
INERTIA_HOLD_RPM = 480.0  # mean crank speed of the steps
INERTIA_HOLD_START_NM = 3.75  # the PI's start: about what holds 480 rpm on the nominal machine
INERTIA_HOLD_KP = 0.002  # N m/rpm: 0.07 N m for the +-35 rpm a step swings - 2 % of the step
INERTIA_HOLD_KI = 0.004  # N m/(rpm s): corrects a 50 rpm mean error by 0.2 N m per second
INERTIA_STEP_S = 0.2
INERTIA_STEP_PAIRS = 14


@dataclass(frozen=True)
class RunSpec:
    """One recorded run: which test case, its set-up and initial conditions."""

    name: str
    case: str
    belt_connected: bool  # False: alternator mechanically disconnected (case 1)
    alternator_enable: bool
    injection: bool  # True: the supervisor's traditional start to idle
    duration_s: float
    soc: float
    coolant_C: float
    seed: int
    script: str = "crank"  # bench script of an open-loop run: "crank" (cases 1-2) or "inertia" (case 4)

    @property
    def file_name(self) -> str:
        return f"case{self.name}.log"


RUNS: dict[str, RunSpec] = {
    "1": RunSpec("1", "1", False, False, False, 5.5, 0.90, 25.0, 101),
    "2": RunSpec("2", "2", True, True, False, 5.5, 0.90, 25.0, 102),
    "3-1": RunSpec("3-1", "3", True, True, True, 6.0, 0.90, 25.0, 131),
    "3-2": RunSpec("3-2", "3", True, True, True, 6.0, 0.80, 23.0, 132),
    "3-3": RunSpec("3-3", "3", True, True, True, 6.0, 0.85, 27.0, 133),
    "4": RunSpec("4", "4", False, False, False, 11.5, 0.90, 25.0, 104, script="inertia"),
}
CASES: dict[str, tuple[str, ...]] = {"1": ("1",), "2": ("2",), "3": ("3-1", "3-2", "3-3"), "4": ("4",)}


class BenchScript:
    """The test bench's command source for the open-loop runs: ``signals(t_s, speed_rpm)`` -> ``SUP_ENGINE_CMD`` signals.

    Case 4's torque steps ride on a slow PI on the measured engine speed that
    holds the mean at :data:`INERTIA_HOLD_RPM` whatever the machine's friction:
    at a steady mean speed friction and the gas torque are the same on both
    sides of every step, and the viscous friction does not trade with the
    inertia through a drifting speed.  The commanded torque - what the
    identification replays - is in the trace either way.
    """

    def __init__(self, spec: RunSpec, dt_s: float) -> None:
        if spec.script not in ("crank", "inertia"):
            raise ValueError(f"unknown bench script {spec.script!r}")
        self.spec = spec
        self.dt = dt_s
        self.mean_Nm = INERTIA_HOLD_START_NM

    def signals(self, t_s: float, speed_rpm: float) -> dict[str, float]:
        sig = {"SolenoidCmd": 0, "StarterMode": 0, "InjectionEnable": 0, "StarterTorqueCmd": 0.0, "FuelMassCmd": 0.0}
        tk = t_s - BENCH_KEY_S
        if self.spec.script == "crank":
            sig["SolenoidCmd"] = int(0.0 <= tk < BENCH_CRANK_S)
            return sig
        if tk < 0.0:
            return sig
        sig["StarterMode"] = 1
        if tk < INERTIA_SPIN_S:
            sig["StarterTorqueCmd"] = INERTIA_SPIN_TORQUE_NM
            return sig
        t_steps = INERTIA_STEPS_AT_S + INERTIA_RUNUP_S
        t_end = t_steps + 2 * INERTIA_STEP_PAIRS * INERTIA_STEP_S
        if INERTIA_MESH_AT_S <= tk < t_end:
            sig["SolenoidCmd"] = 1
            if tk >= t_steps:
                e = INERTIA_HOLD_RPM - speed_rpm
                self.mean_Nm += INERTIA_HOLD_KI * e * self.dt
                i = int((tk - t_steps) // INERTIA_STEP_S) % 2
                dither = INERTIA_STEP_NM if i == 0 else -INERTIA_STEP_NM
                tq = self.mean_Nm + INERTIA_HOLD_KP * e + dither
                sig["StarterTorqueCmd"] = round(min(max(tq, INERTIA_MIN_NM), INERTIA_RUNUP_NM), 2)
            elif tk >= INERTIA_STEPS_AT_S:
                sig["StarterTorqueCmd"] = INERTIA_RUNUP_NM
        return sig


def bench_signals(spec: RunSpec, t_s: float) -> dict[str, float]:
    """The bench script's signals at ``t_s`` with the engine speed held at :data:`INERTIA_HOLD_RPM` (a stateless view, for inspection)."""
    return BenchScript(spec, 0.002).signals(t_s, INERTIA_HOLD_RPM)


def true_machine_params(machine: tuple[str | Path, ...] | None = None) -> PlantParams:
    """``config/plant.toml`` with the true-machine overlay (or the given files) on top."""
    files = tuple(machine) if machine is not None else (paths.config_file(TRUE_MACHINE),)
    return load_plant_params(paths.config_file("plant"), *files)


def bench_setup(p: PlantParams) -> PlantParams:
    """The machine as the Table 3 tests run it: cab accessories, lights and A/C switched off.

    Test design: the key-on loads (config/plant.toml [key_on_loads], docs/MODEL.md eq. (39c)) are
    the machine's, not the powertrain's; with them on, the A/C compressor's torque at 25 degC (4 N m)
    is read as Coulomb friction (afr1 +14 % on the true machine, measured) and the blower's current
    as starter current.  The tests switch them off, as a powertrain test on a real machine would.
    """
    zero = {f.name: 0.0 for f in fields(p.key_on_loads) if f.name.endswith("_A") or f.name.endswith("_Nm")}
    return replace(p, key_on_loads=replace(p.key_on_loads, **zero))


class _TestRig:
    """The plant on the test bench: the belt taken off (case 1), otherwise the plant itself.

    :class:`plant_sim.node.PlantNode` builds the plant inputs every step and has
    no belt knob; the rig sits between the node and the plant and applies the
    test set-up to those inputs.  Everything else is the plant's.
    """

    def __init__(self, plant: Plant, belt_connected: bool) -> None:
        self._plant = plant
        self._belt = belt_connected
        self._cache: tuple[PlantInputs, PlantInputs] | None = None

    def step(self, cmd: ActuatorCommand | None, inputs: PlantInputs, dt_s: float) -> SensorReadings:
        if self._belt:
            return self._plant.step(cmd, inputs, dt_s)
        if self._cache is None or self._cache[0] != inputs:
            self._cache = (inputs, replace(inputs, belt_connected=False))
        return self._plant.step(cmd, self._cache[1], dt_s)

    def true_state(self) -> TrueState:
        return self._plant.true_state()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)


def _bench_run(pn: PlantNode, codec: MessageCodec, spec: RunSpec, writer: can.Listener) -> int:
    """Open-loop bench runs (:class:`BenchScript`): cases 1-2 (solenoid on at the key event for
    BENCH_CRANK_S, battery-fed starter) and case 4 (the ESS motor's script); no injection."""
    tx = Transmitter(codec, "SUPERVISOR")
    n_steps = int(round(spec.duration_s / pn.dt))
    frames = 0
    script = BenchScript(spec, pn.dt)
    for _ in range(n_steps):
        for f in pn.step():
            writer.on_message_received(f)
            frames += 1
        t = pn.t_s
        speed = pn.last_readings.engine_speed_rpm if pn.last_readings is not None else 0.0  # the bench reads the speed sensor
        cmd = tx.frame("SUP_ENGINE_CMD", {**script.signals(t, speed), "StepEcho": pn.step_k & 0xFFFF}, t)
        writer.on_message_received(cmd)
        frames += 1
        pn.on_frame(cmd)
    return frames


def run_experiment(
    run: str,
    out_dir: str | Path,
    *,
    machine: tuple[str | Path, ...] | None = None,
    params: PlantParams | None = None,
    seed_offset: int = 0,
) -> Path:
    """Run one test of Table 3 on the true machine and write its candump trace.

    Parameters
    ----------
    run
        ``"1"``, ``"2"``, ``"3-1"``, ``"3-2"`` or ``"3-3"`` (:data:`RUNS`).
    out_dir
        Directory for ``case<run>.log``.
    machine
        Plant TOML overlays of the true machine (default ``config/true_machine.toml``).
    params
        The true machine's parameters directly (overrides ``machine``).
    seed_offset
        Added to the run's noise seed (:data:`RUNS`): another realisation of
        the sensor noise and of the frame timing, same test otherwise.

    Returns
    -------
    Path
        The trace written.
    """
    from sim.build import build
    from sim.loop import key_start_operator, run_closed_loop
    from ess.tracetime import EpochOffsetListener
    from tools.trace.io import open_writer

    spec = RUNS[run]
    if seed_offset:
        spec = replace(spec, seed=spec.seed + seed_offset)
    p = bench_setup(params if params is not None else true_machine_params(machine))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / spec.file_name
    codec = load_codec()
    initial = InitialConditions(coolant_temp_C=spec.coolant_C, ambient_temp_C=spec.coolant_C, soc=spec.soc)
    writer = EpochOffsetListener(open_writer(path))  # epoch stamps: 2026-01-01T00:00:00Z + simulated time
    try:
        # the supervisor's key handling: key to START at BENCH_KEY_S for 0.3 s, then RUN
        operator = key_start_operator(t_key_s=BENCH_KEY_S, hold_s=0.3, ambient_temp_C=spec.coolant_C)
        if spec.injection:
            pn, sup = build(
                operator, plant_params=p, initial=initial, seed=spec.seed, method="traditional", ess_enabled=False, resolution="crank", codec=codec
            )
            pn.alternator_enable = spec.alternator_enable
            res = run_closed_loop(pn, sup, spec.duration_s, trace=writer, seed=spec.seed, record_every=50)
            frames = res.frames_sent
        else:
            plant = Plant(p, seed=spec.seed, initial=initial, resolution="crank")
            rig = _TestRig(plant, spec.belt_connected)
            pn = PlantNode(rig, codec, operator, p.actuators.control_period_s, alternator_enable=spec.alternator_enable)  # type: ignore[arg-type]
            frames = _bench_run(pn, codec, spec, writer)
    finally:
        writer.stop()
    log.info("experiment %s: %d frames -> %s", run, frames, path)
    return path
