"""The integrator's resting fast path (plant_sim.core.integrator._rest_substep): bit-identical to the general sub-step.

A duty cycle spends most of its engine-off time in 50 ms periods of 100 sub-steps with the engine
stuck at rest; the fast path computes the crank kinematics once per period instead of in every
evaluation and skips the angle events that cannot occur. Every slot of the state, modes, outputs
and sensors must come out as the general sub-step leaves them, so a duty cycle's results do not
depend on it.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.core import integrator, layout
from plant_sim.params import load_plant_params
from plant_sim.plant import ActuatorCommand, InitialConditions, Plant, PlantInputs

KEY_ON = PlantInputs(ambient_temp_C=20.0, electrical_load_A=12.0)
ESS_IDLE = ActuatorCommand(solenoid=False, starter_mode="torque", starter_torque_cmd_Nm=0.0, injection_enable=False, fuel_mass_mg_per_stroke=0.0)
BATTERY_IDLE = ActuatorCommand(solenoid=False, starter_mode="battery", starter_torque_cmd_Nm=0.0, injection_enable=False, fuel_mass_mg_per_stroke=0.0)
FUEL = ActuatorCommand(solenoid=False, starter_mode="torque", starter_torque_cmd_Nm=0.0, injection_enable=True, fuel_mass_mg_per_stroke=20.0)


@pytest.fixture(scope="module")
def params():
    return load_plant_params()


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.int64)


def _both_paths(plant: Plant, dt: float) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """One period from the plant's present state with the fast path allowed and with it forced off."""
    if plant._w[plant._ni] >= layout.NOISE_ROWS:
        plant._refill_noise()  # as Plant.step does before the compiled call
    res = []
    for rest_path in (True, False):
        w, cyl = plant._w.copy(), plant._cyl.copy()
        integrator.advance_packed(w, plant._arr.packed, cyl, dt, rest_path)
        res.append((w, cyl))
    return res[0], res[1]


def _assert_identical(plant: Plant, dt: float = 0.05) -> None:
    (w1, c1), (w2, c2) = _both_paths(plant, dt)
    o_scr = layout.work_layout(plant._cyl.shape[0])[6]
    diff = np.flatnonzero(_bits(w1[:o_scr]) != _bits(w2[:o_scr]))
    assert diff.size == 0, f"work slots {diff.tolist()} differ: {w1[diff]} vs {w2[diff]}"
    assert np.array_equal(_bits(c1), _bits(c2))


def _stopped_after_running(params, cmd: ActuatorCommand, crank_angle_deg: float) -> Plant:
    """A plant that ran at idle, had its fuel cut and has come to rest (cylinders leaking down)."""
    p = Plant(params, initial=InitialConditions(engine_speed_rpm=900.0, crank_angle_deg=crank_angle_deg, coolant_temp_C=85.0, soc=0.8))
    for _ in range(300):
        p.step(FUEL, KEY_ON, 0.002)
    for _ in range(3000):
        p.step(cmd, KEY_ON, 0.002)
        if p._aux[layout.A_STUCK] > 0.5 and p.engine_speed_rpm() == 0.0:
            break
    assert p._aux[layout.A_STUCK] > 0.5, "the engine did not come to rest"
    return p


@pytest.mark.parametrize("cmd", [ESS_IDLE, BATTERY_IDLE], ids=["ess-motor-mode", "battery-starter-mode"])
@pytest.mark.parametrize("angle", [0.0, 37.0, 250.0])
def test_rest_path_is_bit_identical_after_a_stop(params, cmd, angle):
    """Right after a stop (trapped charge leaking down, belt and alternator still swinging) and a
    minute later, period after period, the fast path leaves every slot as the general sub-step."""
    plant = _stopped_after_running(params, cmd, angle)
    s = plant._w[: layout.n_state(params.engine.cylinders)]
    assert integrator._at_rest(s, plant._u, plant._aux, plant._cyl)
    for k in range(1200):  # 60 s of 50 ms periods
        if k % 40 == 0 or k < 20:
            _assert_identical(plant)
        plant.step(cmd, KEY_ON, 0.05)
    assert plant.engine_speed_rpm() == 0.0


def test_rest_path_from_a_cold_key_on(params):
    """Key on from rest (cylinders at ambient, nothing moving): identical with both integrator methods' default."""
    plant = Plant(params, initial=InitialConditions(engine_speed_rpm=0.0, coolant_temp_C=-5.0, ambient_temp_C=-5.0, soc=0.55))
    for k in range(200):
        _assert_identical(plant)
        plant.step(BATTERY_IDLE, KEY_ON, 0.05)


def test_breakaway_inside_a_rest_period_leaves_the_fast_path(params):
    """A closed cylinder at high pressure drives the crank past its breakaway torque: the period
    starts on the fast path, breaks away in its first sub-step and continues on the general one."""
    plant = _stopped_after_running(params, ESS_IDLE, 37.0)
    closed = [c for c in range(params.engine.cylinders) if plant._cyl[c, layout.C_CLOSED] > 0.5]
    assert closed
    plant._x[layout.X_P0 + closed[0]] = 40e5
    plant._refresh_outputs()
    _assert_identical(plant)
    (w1, _), _ = _both_paths(plant, 0.05)
    aux = w1[layout.work_layout(params.engine.cylinders)[1] :]
    assert aux[layout.A_STUCK] < 0.5 or w1[layout.X_THETA] != plant._x[layout.X_THETA]  # it did move


def test_not_at_rest_when_the_pinion_or_the_crank_can_move(params):
    plant = _stopped_after_running(params, BATTERY_IDLE, 37.0)
    x, u, aux, cyl = plant._x, plant._u, plant._aux, plant._cyl
    assert integrator._at_rest(x, u, aux, cyl)
    u[layout.U_SOLENOID] = 1.0
    assert not integrator._at_rest(x, u, aux, cyl)
    u[layout.U_SOLENOID] = 0.0
    aux[layout.A_STUCK] = 0.0
    assert not integrator._at_rest(x, u, aux, cyl)
    aux[layout.A_STUCK] = 1.0
    cyl[0, layout.C_BURN] = 1.0
    assert not integrator._at_rest(x, u, aux, cyl)


def test_subnormal_rest_values_are_flushed_and_change_nothing_else(params):
    """The belt and alternator oscillation decays at rest to a subnormal fixed point (~1e-319):
    the fast path sets such values to 0 (arithmetic on subnormals tripled the cost of a resting
    sub-step); every other slot - the sensors, the battery, the cylinders - stays as the general
    sub-step leaves it."""
    plant = _stopped_after_running(params, ESS_IDLE, 37.0)
    for _ in range(400):  # 20 s: the oscillation is below 1e-300
        plant.step(ESS_IDLE, KEY_ON, 0.05)
    x = plant._x
    x[layout.X_BELT] = -2e-323
    x[layout.X_OMEGA_ALT] = -1.1e-319
    plant._refresh_outputs()
    (w1, c1), (w2, c2) = _both_paths(plant, 0.05)
    assert w1[layout.X_BELT] == 0.0 and w1[layout.X_OMEGA_ALT] == 0.0
    assert 0.0 < abs(w2[layout.X_OMEGA_ALT]) < 2.3e-308  # the general path keeps the subnormal
    o_u, o_aux, o_out, o_sens, o_ni, *_, o_scr, _end = layout.work_layout(params.engine.cylinders)
    tiny = {layout.X_BELT, layout.X_OMEGA_ALT, o_out + layout.O_TAU_BELT, o_out + layout.O_TAU_ALT, o_out + layout.O_TAU_DRIVE}
    diff = set(np.flatnonzero(_bits(w1[:o_scr]) != _bits(w2[:o_scr])).tolist())
    assert diff <= tiny, f"slots {sorted(diff - tiny)} differ"
    for i in diff:
        assert abs(w1[i] - w2[i]) < 1e-300
    assert np.array_equal(_bits(w1[o_sens:o_ni]), _bits(w2[o_sens:o_ni]))  # what the bus sees
    assert np.array_equal(_bits(c1), _bits(c2))
