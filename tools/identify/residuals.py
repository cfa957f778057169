"""The weighted residual of a stage, evaluated in the worker processes of :class:`tools.identify.fitter.Fitter`.

Residuals are weighted per block (one run's speed, one run's current) by
``1 / (std(y) * sqrt(N))``, so every block weighs the same whatever its unit
and length, and the cost is half the sum of the blocks' squared normalised
RMS errors.  Parameters are fitted as factors of their starting values
(``x = p / p0``), so the problem is well scaled.

A worker holds the stage's fixed state (:func:`init_worker`: the starting
model, the experiments, the stage, its free parameters and the fixed values),
so a task carries only the point ``x`` to evaluate.  The serial path of the
fitter calls :func:`init_worker` in its own process and evaluates the same
functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from plant_sim.params import PlantParams
from tools.identify.data import Experiment
from tools.identify.model import free_rotor_window, interval_mean_speed, simulate, smooth, speed_window, steps_window, with_values
from tools.identify.params import ResidualParams
from tools.identify.stages import ParamSpec, Stage

__all__ = ["init_worker", "values_of", "residual", "residual_task"]

_W: dict[str, Any] = {}


def init_worker(
    base: PlantParams, experiments: Sequence[Experiment], stage: Stage, specs: Sequence[ParamSpec], fixed: dict[str, float], rp: ResidualParams
) -> None:
    """Set the state every residual of this stage evaluates against (pool initializer)."""
    _W.update(base=base, experiments=list(experiments), stage=stage, specs=list(specs), fixed=dict(fixed), rp=rp)


def values_of(specs: Sequence[ParamSpec], x0: np.ndarray, x: np.ndarray) -> dict[str, float]:
    """The dotted-key values at ``x`` (factors of the starting values ``x0``), tied keys included."""
    vals: dict[str, float] = {}
    for s, a, b in zip(specs, x0, x):
        v = float(a * b)
        vals[s.key] = v
        for t in s.tied:
            vals[t] = v
    return vals


def residual(x: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """The stage's weighted residual at ``x`` (see the module docstring)."""
    base: PlantParams = _W["base"]
    stage: Stage = _W["stage"]
    rp: ResidualParams = _W["rp"]
    vals = dict(_W["fixed"])
    vals.update(values_of(_W["specs"], x0, x))
    p = with_values(base, vals)
    blocks = []
    for exp in _W["experiments"]:
        out = simulate(p, exp)
        ns = int(round(rp.smooth_window_s / exp.dt_s))
        if stage.steps_only:
            # the mean speed of each firing interval, compared interval by interval (at the same crank
            # angle), over the intervals that end within the torque steps
            fi = base.engine.firing_interval_deg
            tm, y = interval_mean_speed(exp.speed_rpm, exp.speed_step, exp.dt_s, fi)
            _, ym = interval_mean_speed(out.speed_rpm, exp.speed_step, exp.dt_s, fi)
            ks = exp.speed_step[steps_window(exp, 0.0)]
            sel = (tm >= ks[0] * exp.dt_s) & (tm <= ks[-1] * exp.dt_s) if ks.size else np.zeros(tm.size, dtype=bool)
            if ym.size < y.size:  # the model turned fewer intervals: the missing ones count as its last speed
                ym = np.concatenate([ym, np.full(y.size - ym.size, ym[-1] if ym.size else 0.0)])
            y = y[sel]
            ym = ym[: sel.size][sel]
        elif stage.highpass_s > 0.0:
            m = steps_window(exp, stage.highpass_s / 2)
            nh = int(round(stage.highpass_s / exp.dt_s))
            y = (smooth(exp.speed_rpm, ns) - smooth(exp.speed_rpm, nh))[m]
            ym = (smooth(out.speed_rpm, ns) - smooth(out.speed_rpm, nh))[m]
        else:
            m = speed_window(exp, stage.from_injection, rp, stage.rundown)
            y = smooth(exp.speed_rpm, ns)[m]
            ym = smooth(out.speed_rpm, ns)[m]
        blocks.append((ym - y) / (np.std(y) * math.sqrt(y.size)))
        if stage.use_current:
            ks = exp.speed_step[m]
            me = (exp.elec_step >= ks[0]) & (exp.elec_step <= ks[-1])
            ne = max(1, int(round(ns * exp.speed_step.size / max(exp.elec_step.size, 1))))
            yi = smooth(exp.starter_current_A, ne)[me]
            blocks.append((smooth(out.starter_current_A, ne)[me] - yi) / (np.std(yi) * math.sqrt(yi.size)))
        if stage.use_starter_speed and out.starter_speed_rpm is not None:
            mf = free_rotor_window(exp)
            if mf.sum() > 2:
                ne = max(1, int(round(ns * exp.speed_step.size / max(exp.elec_step.size, 1))))
                yw = smooth(exp.starter_speed_rpm, ne)[mf]
                blocks.append((smooth(out.starter_speed_rpm, ne)[mf] - yw) / (np.std(yw) * math.sqrt(yw.size)))
    return np.concatenate(blocks)


def residual_task(args: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """:func:`residual` of one ``(x, x0)`` pair (the form ``ProcessPoolExecutor.map`` passes)."""
    return residual(*args)
