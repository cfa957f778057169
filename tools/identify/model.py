"""The identification's model: the plant simulator replaying a run, and how its outputs are compared.

The model is the plant simulator itself (``plant_sim.plant.Plant``, crank-angle
resolution throughout, sensor noise off): :func:`simulate` replays a run's
recorded commands (:class:`tools.identify.data.Experiment`) into the plant with
candidate parameters and returns the simulated sensor outputs - the same
tooth-period speed and starter current the bus carried, on the DBC's grid.
:func:`speed_window` and :func:`smooth` say which samples a stage compares and
how (``[residuals]`` of ``config/identify.toml``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.ndimage import uniform_filter1d

import plant_sim.params as plant_params
from ess.messages import load_codec
from plant_sim.params import PlantParams
from plant_sim.plant import InitialConditions, Plant, PlantInputs
from tools.identify.data import Experiment
from tools.identify.params import ResidualParams

__all__ = ["get_value", "param_range", "with_values", "model_params", "SimOut", "simulate", "nrmse_fit", "smooth", "speed_window", "mesh_step", "free_rotor_window", "steps_window", "interval_mean_speed"]


def get_value(p: PlantParams, key: str) -> float:
    """The value of a dotted key (``"starter.inertia_kgm2"``) of ``p``."""
    sec, name = key.split(".")
    return float(getattr(getattr(p, sec), name))


def param_range(key: str) -> tuple[float | None, float | None]:
    """The ``ess.config.param`` range of a dotted key."""
    sec, name = key.split(".")
    cls = next(f.type for f in fields(PlantParams) if f.name == sec)
    if isinstance(cls, str):
        cls = getattr(plant_params, cls)
    f = next(f for f in fields(cls) if f.name == name)
    lo, hi = f.metadata["range"]
    return lo, hi


def with_values(base: PlantParams, values: dict[str, float]) -> PlantParams:
    """``base`` with the dotted keys of ``values`` replaced (range-checked)."""
    groups: dict[str, dict[str, float]] = {}
    for k, v in values.items():
        lo, hi = param_range(k)
        if (lo is not None and v < lo) or (hi is not None and v > hi) or not math.isfinite(v):
            raise ValueError(f"{k} = {v} outside [{lo}, {hi}]")
        sec, name = k.split(".")
        groups.setdefault(sec, {})[name] = v
    return replace(base, **{sec: replace(getattr(base, sec), **kv) for sec, kv in groups.items()})


def model_params(base: PlantParams) -> PlantParams:
    """The model used for fitting: ``base`` with every sensor noise switched off."""
    s = base.sensors
    noise = {f.name: 0.0 for f in fields(s) if "noise" in f.name}
    return replace(base, sensors=replace(s, **noise))


@dataclass
class SimOut:
    speed_rpm: np.ndarray  # at exp.speed_step
    starter_current_A: np.ndarray  # at exp.elec_step
    starter_speed_rpm: np.ndarray | None = None  # at exp.elec_step


@functools.lru_cache(maxsize=1)
def _bus_grid() -> tuple[float, float, float, float, float]:
    """(speed LSB, current LSB, current min, current max, starter speed LSB) of the signals the model's outputs stand for (the DBC)."""
    codec = load_codec()

    def scale(msg: str, sig: str) -> float:
        return next(s.scale for s in codec.by_name[msg].signals if s.name == sig)

    lo, hi = codec.signal_range("PLANT_ELEC", "StarterCurrent")
    return scale("PLANT_CRANK", "EngineSpeedHr"), scale("PLANT_ELEC", "StarterCurrent"), lo, hi, scale("PLANT_ELEC", "StarterSpeed")


def simulate(params: PlantParams, exp: Experiment) -> SimOut:
    """Replay ``exp``'s commands into the plant with ``params``; sensor outputs at the trace's samples."""
    ic = InitialConditions(engine_speed_rpm=0.0, coolant_temp_C=exp.coolant_C, ambient_temp_C=exp.ambient_C, soc=exp.soc0)
    plant = Plant(params, seed=0, initial=ic, resolution="crank")
    spec = exp.spec
    inputs = PlantInputs(alternator_enable=spec.alternator_enable, ambient_temp_C=exp.ambient_C, belt_connected=spec.belt_connected)
    n = exp.n_steps
    speed = np.zeros(n + 1)
    cur = np.zeros(n + 1)
    sspd = np.zeros(n + 1)
    dt = exp.dt_s
    step = plant.step
    for k, cmd in enumerate(exp.commands):
        r = step(cmd, inputs, dt)
        speed[k + 1] = r.engine_speed_rpm
        cur[k + 1] = r.starter_current_A
        sspd[k + 1] = r.starter_speed_rpm
    ks = np.clip(exp.speed_step, 0, n)
    ke = np.clip(exp.elec_step, 0, n)
    # the bus quantises; the model's outputs go through the same DBC resolution
    speed_lsb, cur_lsb, cur_lo, cur_hi, sspd_lsb = _bus_grid()
    return SimOut(
        np.round(speed[ks] / speed_lsb) * speed_lsb,
        np.round(np.clip(cur[ke], cur_lo, cur_hi) / cur_lsb) * cur_lsb,
        np.round(np.maximum(sspd[ke], 0.0) / sspd_lsb) * sspd_lsb,
    )


def nrmse_fit(y: np.ndarray, yhat: np.ndarray) -> float:
    """Goodness of fit [%]: ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``."""
    den = float(np.linalg.norm(y - np.mean(y)))
    if den == 0.0:
        return math.nan
    return 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / den)


def smooth(y: np.ndarray, samples: int) -> np.ndarray:
    """Centred moving average over ``samples`` (edges: nearest value)."""
    if samples <= 1:
        return y
    return uniform_filter1d(y, size=samples, mode="nearest")


def mesh_step(exp: Experiment) -> int | None:
    """First step from the key event with the solenoid commanded on (the pinion meshing), or None."""
    return next((k for k in range(exp.key_step, exp.n_steps) if exp.commands[k] is not None and exp.commands[k].solenoid), None)  # type: ignore[union-attr]


def free_rotor_window(exp: Experiment) -> np.ndarray:
    """Mask of the ``PLANT_ELEC`` samples from the key event to the meshing: the starter turning on its own (case 4)."""
    on = mesh_step(exp)
    end = exp.n_steps if on is None else on
    return (exp.elec_step >= exp.key_step) & (exp.elec_step < end)


def steps_window(exp: Experiment, edge_s: float) -> np.ndarray:
    """Mask of the speed samples of case 4's torque steps: from the first change of the starter
    torque command after the run-up to the release, ``edge_s`` inside either end."""
    on = mesh_step(exp)
    cmds = exp.commands
    tq = [0.0 if c is None else c.starter_torque_cmd_Nm for c in cmds]
    k_run = next((k for k in range(on or 0, exp.n_steps) if tq[k] > 0.0), None) if on is not None else None
    if k_run is None:
        return np.zeros(exp.speed_step.size, dtype=bool)
    k_step = next((k for k in range(k_run, exp.n_steps) if tq[k] != tq[k_run]), exp.n_steps)
    rel = next((k for k in range(k_step, exp.n_steps) if cmds[k] is not None and not cmds[k].solenoid), exp.n_steps)  # type: ignore[union-attr]
    e = int(round(edge_s / exp.dt_s))
    return (exp.speed_step >= k_step + e) & (exp.speed_step < rel - e)


def interval_mean_speed(speed_rpm: np.ndarray, step: np.ndarray, dt_s: float, interval_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean speed over each ``interval_deg`` of crank angle, the angle integrated from the speed samples.

    Returns ``(t_s, mean_rpm)``: the time each interval ends and its mean speed.
    A firing interval (180 deg) holds one whole compression-expansion ripple, so
    its mean has none, whatever the speed (a moving average over a fixed time
    does not: it leaks a ripple whose phase moves with every parameter).
    """
    t = step * dt_s
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (speed_rpm[1:] + speed_rpm[:-1]) * np.diff(t) * 6.0)])  # deg
    n = int(theta[-1] // interval_deg)
    if n < 2:
        return np.zeros(0), np.zeros(0)
    edges = np.arange(1, n + 1) * interval_deg
    # theta is non-decreasing while the engine turns forward; rock-back makes it non-monotonic only at rest
    tk = np.interp(edges, np.maximum.accumulate(theta), t)
    dur = np.diff(np.concatenate([[np.interp(0.0, theta, t)], tk]))
    return tk, interval_deg / np.maximum(dur, 1e-9) / 6.0


def speed_window(exp: Experiment, from_injection: bool, rp: ResidualParams, rundown: bool = True) -> np.ndarray:
    """Mask of the speed samples a stage fits.

    From the key event (or the first injection) to the end of the run, or, for
    a run whose starter is released without injection, until the measured
    (smoothed over ``rp.smooth_window_s``) speed falls below
    ``rp.rundown_end_rpm`` in the run-down (``rundown`` False: until the release).
    """
    k0 = exp.injection_step if (from_injection and exp.injection_step is not None) else exp.key_step
    m = exp.speed_step >= k0
    if exp.injection_step is None:
        on = mesh_step(exp)
        rel = None if on is None else next((k for k in range(on, exp.n_steps) if exp.commands[k] is not None and not exp.commands[k].solenoid), None)  # type: ignore[union-attr]
        if rel is not None and not rundown:
            m &= exp.speed_step < rel
        elif rel is not None:
            ys = smooth(exp.speed_rpm, int(round(rp.smooth_window_s / exp.dt_s)))
            below = np.flatnonzero((exp.speed_step > rel) & (ys < rp.rundown_end_rpm))
            if below.size:
                m &= exp.speed_step < exp.speed_step[below[0]]
    return m
