"""The plant as the bus will see it: I/O-free, one control period per :meth:`Plant.step`.

The crank-angle model (:mod:`plant_sim.core`) runs every start, stop and
transient; the mean-value model (:mod:`plant_sim.meanvalue`) can take over for
long steady running with combustion (``set_resolution`` or automatic with
hysteresis, see :class:`Plant`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ess import frozen
from plant_sim.core import events, integrator, layout, rhs, sensor
from plant_sim import meanvalue
from plant_sim.drivetrain import PINION_ENGAGED
from plant_sim.params import PlantParams

log = logging.getLogger(__name__)

__all__ = ["InitialConditions", "ActuatorCommand", "PlantInputs", "SensorReadings", "TrueState", "Plant", "SAFE_COMMAND"]

RPM = 30.0 / math.pi  # rad/s -> rpm
# the slots recorded_values reads, bound once
_A_T, _A_PINION = layout.A_T, layout.A_PINION
_X_OMEGA, _X_E_START, _X_SOC, _X_FUEL, _X_P0 = layout.X_OMEGA, layout.X_E_START, layout.X_SOC, layout.X_FUEL, layout.X_P0
_O_TAU_S, _O_I_START, _O_V_BAT, _O_I_BAT = layout.O_TAU_S, layout.O_I_START, layout.O_V_BAT, layout.O_I_BAT


@dataclass(frozen=True)
class InitialConditions:
    """Where a run starts.

    Attributes
    ----------
    engine_speed_rpm
        0 = at rest (cylinders leaked to ambient), > 0 = running at that speed
        (cylinders trapped at IVC, belt and alternator at the belt ratio).
    crank_angle_deg
        Cylinder-1 crank angle, 0 = its firing TDC; None = ``engine.cyl1_initial_angle_deg``.
    coolant_temp_C, ambient_temp_C
        Engine (coolant) and ambient temperature.
    soc
        Battery state of charge, 0..1.
    """

    engine_speed_rpm: float = 0.0
    crank_angle_deg: float | None = None
    coolant_temp_C: float = 25.0
    ambient_temp_C: float = 25.0
    soc: float = 0.9


@dataclass(frozen=True)
class ActuatorCommand:
    """One control frame to the actuators (held until the next one)."""

    solenoid: bool
    starter_mode: str  # "battery" | "torque"
    starter_torque_cmd_Nm: float
    injection_enable: bool
    fuel_mass_mg_per_stroke: float

    def __post_init__(self) -> None:
        if self.starter_mode not in ("battery", "torque"):
            raise ValueError(f"starter_mode must be 'battery' or 'torque', not {self.starter_mode!r}")


SAFE_COMMAND = ActuatorCommand(
    solenoid=False, starter_mode="battery", starter_torque_cmd_Nm=0.0, injection_enable=False, fuel_mass_mg_per_stroke=0.0
)


@dataclass(frozen=True)
class PlantInputs:
    """Exogenous inputs: machine load, alternator regulator, ambient.

    Attributes
    ----------
    load_torque_Nm
        Hydraulic pumps' drag on the crank (tau_L of eq. (41)), >= 0, opposes rotation.
    alternator_enable
        Alternator field on (False: no current, no electrical torque; the rotor
        still turns on the belt).
    alternator_vref_V
        Regulator target voltage Vref.
    ambient_temp_C
        Ambient (and battery) temperature.
    electrical_load_A
        Machine electrical loads on the battery bus.
    belt_connected
        False removes the belt (alternator mechanically disconnected, Table 3 test case 1).
    """

    load_torque_Nm: float = 0.0
    alternator_enable: bool = True
    alternator_vref_V: float = 14.2
    ambient_temp_C: float = 25.0
    electrical_load_A: float = 0.0
    belt_connected: bool = True


@dataclass(frozen=True)
class SensorReadings:
    """What the bus carries, with the configured seeded noise."""

    t_s: float
    crank_angle_deg: float  # last tooth edge, 0-720 deg with cam phase; NaN before sync
    engine_speed_rpm: float  # from the tooth period
    starter_current_A: float
    starter_speed_rpm: float
    solenoid_feedback: bool
    pinion_engaged: bool
    battery_voltage_V: float
    battery_current_A: float
    alternator_current_A: float
    coolant_temp_C: float
    fuel_used_g: float
    watchdog_tripped: bool


@dataclass(frozen=True)
class TrueState:
    """True (noise-free) plant state for logs, plots and tests."""

    t_s: float
    resolution: str
    engine_speed_rpm: float
    crank_angle_deg: float  # cylinder 1, unwrapped
    cylinder_pressure_Pa: tuple[float, ...]  # by cylinder number
    peak_pressure_last_cycle_Pa: tuple[float, ...]
    soc: float
    battery_voltage_V: float
    battery_current_A: float
    starter_speed_rpm: float
    starter_current_A: float
    starter_torque_Nm: float
    pinion_engaged: bool
    clutch_locked: bool
    engine_stuck: bool
    alternator_speed_rpm: float
    alternator_current_A: float
    alternator_torque_Nm: float
    belt_stretch_m: float
    indicated_torque_Nm: float
    friction_torque_Nm: float
    coolant_temp_C: float
    fuel_used_g: float
    starter_energy_J: float
    substeps_last_period: int


class Plant:
    """The excavator powertrain plant, advanced one control period at a time.

    Parameters
    ----------
    params
        Plant parameters (:func:`plant_sim.params.load_plant_params`).
    seed
        Seed of the sensor-noise generator.
    initial
        Initial conditions (default: at rest, 25 degC, SoC 0.9).
    resolution
        ``"crank"`` (always crank-angle resolved), ``"mean"`` (mean-value whenever
        allowed) or ``"auto"`` (mean-value above ``mean_value.enter_speed_rpm``
        with fuel and the pinion out; back to crank below ``exit_speed_rpm``, on
        fuel cut or on solenoid).
    """

    def __init__(
        self, params: PlantParams, seed: int = 0, initial: InitialConditions | None = None, resolution: str = "crank"
    ) -> None:
        if resolution not in ("crank", "mean", "auto"):
            raise ValueError("resolution must be 'crank', 'mean' or 'auto'")
        self.params = params
        self._arr = layout.CoreArrays(params)
        self._mv = meanvalue.mean_value_arrays(params) if resolution != "crank" else np.zeros(meanvalue.N_MV)
        self._rng = np.random.default_rng(seed)
        ic = initial or InitialConditions()
        ncyl = params.engine.cylinders
        self._p_end = layout.X_P0 + ncyl  # the cylinder pressures are x[X_P0 : _p_end]
        # one work array for everything the per-period compiled call touches (layout.work_layout);
        # x, u, aux, out, the sensor slots and the noise block are views into it
        o_u, o_aux, o_out, o_sens, o_ni, o_noise, o_scr, o_end = layout.work_layout(ncyl)
        self._w = np.zeros(o_end)
        self._x = self._w[: layout.n_state(ncyl)]
        self._u = self._w[o_u:o_aux]
        self._aux = self._w[o_aux:o_out]
        self._out = self._w[o_out:o_sens]
        self._sens = self._w[o_sens:o_ni]
        self._ni = o_ni  # index of the next unused noise row (a float slot of the work array)
        self._noise = self._w[o_noise:o_scr].reshape(layout.NOISE_ROWS, layout.N_NOISE)
        self._w[o_ni] = layout.NOISE_ROWS  # empty: drawn at the first use
        self._cyl = np.zeros((ncyl, layout.N_CYL_COLS))
        theta_deg = params.engine.cyl1_initial_angle_deg if ic.crank_angle_deg is None else ic.crank_angle_deg
        w = ic.engine_speed_rpm / RPM
        x = self._x
        x[layout.X_THETA] = math.radians(theta_deg)
        x[layout.X_OMEGA] = w
        x[layout.X_OMEGA_ALT] = w * params.belt.ratio
        x[layout.X_SOC] = ic.soc
        x[layout.X_T_COOL] = ic.coolant_temp_C
        self._aux[layout.A_STUCK] = 1.0 if w == 0.0 else 0.0
        self._aux[layout.A_EDGE_N] = -1e9
        self._mode = resolution
        self._inputs = PlantInputs(ambient_temp_C=ic.ambient_temp_C)
        self._fill_inputs(SAFE_COMMAND, self._inputs)
        self._filled_cmd: ActuatorCommand | None = None  # what u holds (identity), refilled on change
        self._filled_inp: PlantInputs | None = None
        events.init_cylinders(x, self._u, self._arr.p, self._arr.offsets, self._cyl, w > 0.0)
        self._noise_sigma = np.array(
            [
                params.sensors.engine_speed_noise_rpm,
                params.sensors.starter_current_noise_A,
                params.sensors.starter_speed_noise_rpm,
                params.sensors.battery_voltage_noise_V,
                params.sensors.battery_current_noise_A,
                params.sensors.alternator_current_noise_A,
                params.sensors.coolant_temp_noise_C,
            ]
        )
        # noise drawn in blocks from the seeded generator (one draw per period and signal)
        self._timeout = params.sensors.speed_timeout_s
        self._last_cmd: ActuatorCommand = SAFE_COMMAND
        self._active: ActuatorCommand = SAFE_COMMAND
        self._misses = 0
        self._tripped = False
        self._resolution = "crank"
        # outputs of the initial state
        self._refresh_outputs()

    # ------------------------------------------------------------------ helpers
    def _arrays(self) -> tuple[np.ndarray, ...]:
        a = self._arr
        return (a.p, a.offsets, a.ocv_soc, a.ocv_V, a.eff_n, a.eff)

    def _refresh_outputs(self) -> None:
        dx = np.zeros_like(self._x)
        rhs.rhs(self._x, self._u, *self._arrays(), self._aux, self._cyl, dx, self._out)

    def _fill_inputs(self, cmd: ActuatorCommand, inp: PlantInputs) -> None:
        self._fill_command(cmd)
        self._fill_plant_inputs(inp)

    def _fill_command(self, cmd: ActuatorCommand) -> None:
        # item writes (cheaper than a slice assignment from a tuple)
        u = self._u
        u[layout.U_SOLENOID] = 1.0 if cmd.solenoid else 0.0
        u[layout.U_MODE] = 0.0 if cmd.starter_mode == "battery" else 1.0
        u[layout.U_TAU_CMD] = cmd.starter_torque_cmd_Nm
        u[layout.U_INJ] = 1.0 if cmd.injection_enable else 0.0
        u[layout.U_FUEL] = max(cmd.fuel_mass_mg_per_stroke, 0.0) * 1e-6  # [kg]

    def _fill_plant_inputs(self, inp: PlantInputs) -> None:
        u = self._u
        u[layout.U_LOAD] = max(inp.load_torque_Nm, 0.0)
        u[layout.U_ALT_EN] = 1.0 if inp.alternator_enable else 0.0
        u[layout.U_VREF] = inp.alternator_vref_V
        u[layout.U_T_AMB] = inp.ambient_temp_C
        u[layout.U_I_LOAD] = inp.electrical_load_A
        u[layout.U_BELT] = 1.0 if inp.belt_connected else 0.0

    # ------------------------------------------------------------------ public API
    @property
    def t_s(self) -> float:
        """Simulated time [s]."""
        return float(self._aux[layout.A_T])

    @property
    def resolution(self) -> str:
        """``"crank"`` or ``"mean"``: the model that ran the last period."""
        return self._resolution

    def set_resolution(self, mode: str) -> None:
        """Choose ``"crank"``, ``"mean"`` or ``"auto"`` for the following periods."""
        if mode not in ("crank", "mean", "auto"):
            raise ValueError("resolution must be 'crank', 'mean' or 'auto'")
        if mode != "crank" and not self._mv.any():
            self._mv = meanvalue.mean_value_arrays(self.params)
        self._mode = mode

    def active_command(self) -> ActuatorCommand:
        """The command the actuators are executing (after the watchdog)."""
        return self._active

    def step(self, cmd: ActuatorCommand | None, inputs: PlantInputs, dt_s: float) -> SensorReadings:
        """Advance one control period.

        Parameters
        ----------
        cmd
            The command frame received this period, or None when none arrived:
            the actuators hold the last command, and after
            ``actuators.watchdog_periods`` consecutive misses go safe
            (solenoid off, starter torque 0, no fuel) until a frame arrives.
        inputs
            Load, alternator regulator and ambient inputs.
        dt_s
            Length of the period [s] (any positive value).

        Returns
        -------
        SensorReadings
            The sensors at the end of the period.
        """
        if not dt_s > 0.0:
            raise ValueError("dt_s must be positive")
        if cmd is None:
            self._misses += 1
            if self._misses >= self.params.actuators.watchdog_periods:
                if not self._tripped:
                    log.warning("actuator watchdog: %d periods without a command, going safe", self._misses)
                self._tripped = True
                self._active = SAFE_COMMAND
            else:
                self._active = self._last_cmd
        else:
            self._misses = 0
            self._tripped = False
            self._last_cmd = cmd
            self._active = cmd
        if self._filled_cmd is not self._active:
            self._fill_command(self._active)
            self._filled_cmd = self._active
        if self._filled_inp is not inputs:
            self._fill_plant_inputs(inputs)
            self._filled_inp = inputs
        self._inputs = inputs
        if self._mode != "crank" and self._choose_mean():
            if self._resolution != "mean":
                meanvalue.enter(self._x, self._u, self._arr.p, self._arr.offsets, self._aux, self._cyl)
            meanvalue.advance_mean(self._x, self._u, *self._arrays(), self._mv, self._aux, self._out, dt_s)
            self._resolution = "mean"
        else:
            if self._resolution == "mean":
                meanvalue.leave(
                    self._x, self._u, self._arr.p, self._arr.offsets, self._aux, self._cyl, float(self._out[layout.O_TAU_ALT])
                )
            self._resolution = "crank"
            if self._w[self._ni] >= layout.NOISE_ROWS:
                self._refill_noise()
            # one compiled call: integrate the period, take the next noise row, write the sensors
            integrator.advance_packed(self._w, self._arr.packed, self._cyl, dt_s)
            return self._readings(self._sens.tolist())
        return self._sensors()

    def _choose_mean(self) -> bool:
        if self._mode == "crank":
            return False
        mv = self.params.mean_value
        u = self._u.tolist()  # Python floats: the same comparisons as on numpy scalars, cheaper
        n = self._x[layout.X_OMEGA].item() * RPM
        fuel_ok = u[layout.U_INJ] > 0.5 and u[layout.U_FUEL] * 1e6 >= mv.min_fuel_mg_per_stroke
        free = u[layout.U_SOLENOID] < 0.5 and self._aux[layout.A_PINION].item() != PINION_ENGAGED
        if not (fuel_ok and free):
            return False
        if self._mode == "mean":
            return n > mv.exit_speed_rpm
        if self._resolution == "mean":
            return n > mv.exit_speed_rpm
        return n > mv.enter_speed_rpm

    def sensors_now(self) -> SensorReadings:
        """The sensor readings of the present state (without advancing time)."""
        return self._sensors()

    def _refill_noise(self) -> None:
        # the same draws as one block of (NOISE_ROWS, N_NOISE) standard normals, scaled
        self._noise[:] = self._rng.standard_normal(self._noise.shape) * self._noise_sigma
        self._w[self._ni] = 0.0

    def _next_noise(self) -> np.ndarray:
        if self._w[self._ni] >= layout.NOISE_ROWS:
            self._refill_noise()
        i = int(self._w[self._ni])
        self._w[self._ni] = i + 1
        return self._noise[i]

    def _sensors(self) -> SensorReadings:
        sensor.sensor_vector_into(
            self._x, self._aux, self._out, self._arr.p, self._timeout, self._next_noise(), self._resolution == "mean", self._sens
        )
        return self._readings(self._sens.tolist())

    def _readings(self, v: list[float]) -> SensorReadings:
        # v: sensor.sensor_vector_into's slots (9 sensor values, t, pinion engaged). A frozen
        # dataclass built without its __init__ (13 object.__setattr__ calls a period cost as
        # much as the physics at cranking speed): its __dict__ set from one dict display;
        # same fields, same immutability
        return frozen.build(
            SensorReadings,
            {
                "t_s": v[9],
                "crank_angle_deg": v[0],
                "engine_speed_rpm": v[1],
                "starter_current_A": v[2],
                "starter_speed_rpm": v[3],
                "solenoid_feedback": self._active.solenoid,
                "pinion_engaged": v[10] > 0.5,
                "battery_voltage_V": v[4],
                "battery_current_A": v[5],
                "alternator_current_A": v[6],
                "coolant_temp_C": v[7],
                "fuel_used_g": v[8],
                "watchdog_tripped": self._tripped,
            },
        )

    def engine_speed_rpm(self) -> float:
        """True engine speed [rpm]: ``true_state().engine_speed_rpm`` without building the record."""
        return self._x[layout.X_OMEGA].item() * RPM

    def recorded_values(self) -> tuple[float, ...]:
        """The true-state values the closed loop records each step, computed as :meth:`true_state`
        computes them (same floats): t, engine speed, starter torque, starter current, starter
        energy, battery voltage and current, SoC, fuel [g], pinion engaged (0/1), peak cylinder
        pressure [bar], resolution is mean (0/1)."""
        # three tolist() calls (the same Python floats as .item()) and the slots bound once: a numpy
        # scalar read costs as much as converting a whole 14-slot array
        x, out, aux = self._x.tolist(), self._out.tolist(), self._aux.tolist()
        return (
            aux[_A_T],
            x[_X_OMEGA] * RPM,
            out[_O_TAU_S],
            out[_O_I_START],
            x[_X_E_START],
            out[_O_V_BAT],
            out[_O_I_BAT],
            x[_X_SOC],
            x[_X_FUEL] * 1e3,
            1.0 if aux[_A_PINION] == PINION_ENGAGED else 0.0,
            max(x[_X_P0 : self._p_end]) / 1e5,
            1.0 if self._resolution == "mean" else 0.0,
        )

    def true_state(self) -> TrueState:
        """The true plant state (no noise, no quantisation)."""
        # Python floats in bulk (tolist) instead of ~25 numpy scalar reads, and the frozen
        # dataclass built from one dict display as in _readings: the loops record it every
        # period.
        x, aux, out = self._x.tolist(), self._aux.tolist(), self._out.tolist()
        n = self.params.engine.cylinders
        return frozen.build(
            TrueState,
            {
                "t_s": aux[layout.A_T],
                "resolution": self._resolution,
                "engine_speed_rpm": x[layout.X_OMEGA] * RPM,
                "crank_angle_deg": math.degrees(x[layout.X_THETA]),
                "cylinder_pressure_Pa": tuple(x[layout.X_P0 : layout.X_P0 + n]),
                "peak_pressure_last_cycle_Pa": tuple(self._cyl[:, layout.C_PMAX_LAST].tolist()),
                "soc": x[layout.X_SOC],
                "battery_voltage_V": out[layout.O_V_BAT],
                "battery_current_A": out[layout.O_I_BAT],
                "starter_speed_rpm": x[layout.X_OMEGA_S] * RPM,
                "starter_current_A": out[layout.O_I_START],
                "starter_torque_Nm": out[layout.O_TAU_S],
                "pinion_engaged": aux[layout.A_PINION] == PINION_ENGAGED,
                "clutch_locked": aux[layout.A_LOCKED] > 0.5,
                "engine_stuck": aux[layout.A_STUCK] > 0.5,
                "alternator_speed_rpm": x[layout.X_OMEGA_ALT] * RPM,
                "alternator_current_A": out[layout.O_I_ALT],
                "alternator_torque_Nm": out[layout.O_TAU_ALT],
                "belt_stretch_m": x[layout.X_BELT],
                "indicated_torque_Nm": out[layout.O_TAU_IND],
                "friction_torque_Nm": out[layout.O_TAU_FR],
                "coolant_temp_C": x[layout.X_T_COOL],
                "fuel_used_g": x[layout.X_FUEL] * 1e3,
                "starter_energy_J": x[layout.X_E_START],
                "substeps_last_period": int(aux[layout.A_NSUB]),
            },
        )
