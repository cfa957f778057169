"""Stage B: the battery's internal resistance and OCV from ``PLANT_ELEC`` voltage and current (eq. (39)-(40)).

The bus carries the battery terminal voltage and the battery current (discharge
positive) every 10 ms.  Eq. (40) with the project's resistance law
(docs/MODEL.md section 2.7)::

    VBAT = OCV(SoC) - IBAT Rint(SoC, T),   Rint = R0 / n (1 + kSoC (1 - SoC)) (1 + kT max(25 - T, 0))

is linear in the two unknowns - the OCV at the run's initial state of charge and
R0 - once the SoC is counted from the rest voltage's SoC with the measured
current (dSoC/dt = -IBAT / QBAT0, eq. (40)) and the OCV map carries its small
change.  n (``parallel_count``), the SoC factor and the temperature coefficient
are the configured values; the lumping test moves the two coefficients (and
the capacity) by ``[lumping] nuisance_spread_frac`` and refits.  Only discharge
samples are used (charging has its own resistance, eq. (40) departures); cases
1 and 4 have the alternator off, so that is every sample.  Each run has its own
OCV (its own state of charge); R0 is common.

Fitted before the starter (stage 1), so that the starter's RS is its own and
not RS plus the battery's share of the current limit.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from plant_sim.params import PlantParams
from tools.identify.data import Experiment
from tools.identify.fitter import Estimate, StageResult
from tools.identify.params import IdentifyParams
from tools.identify.stages import BATTERY_OCV_KEY, Stage

__all__ = ["fit_battery", "battery_regression"]

WHITE_MAX_LAG1 = 0.2  # judgement: |lag-1 autocorrelation| of a white residual of ~1000 samples is < 0.1 (2 sigma 0.06)
WHITE_COVERAGE = 3.0  # judgement: 3 standard errors (99.7 % of a normal estimate) count as its resolution
_NUISANCE = ("battery.resistance_soc_factor", "battery.resistance_temp_coeff_per_degC", "battery.capacity_Ah")


def _factor(p: PlantParams, soc: np.ndarray, temp_C: float) -> np.ndarray:
    b = p.battery
    return (1.0 + b.resistance_soc_factor * (1.0 - soc)) * (1.0 + b.resistance_temp_coeff_per_degC * max(25.0 - temp_C, 0.0)) / b.parallel_count


def battery_regression(exps: list[Experiment], p: PlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Least squares of eq. (40) on the runs' discharge samples: ``(x, cov, residual, m)``.

    ``x = (R0 [ohm], OCV0 of each run [V])``; ``cov`` is the white-noise
    covariance (residual variance times inv(A^T A)).
    """
    b = p.battery
    q = b.capacity_Ah * 3600.0 * b.parallel_count
    cols_r, ys, runs = [], [], []
    for j, exp in enumerate(exps):
        i = exp.battery_current_A
        v = exp.battery_voltage_V
        if i.size < 3:
            raise ValueError(f"{exp.name}: fewer than 3 PLANT_ELEC samples")
        dt = np.diff(exp.elec_step, prepend=exp.elec_step[0]) * exp.dt_s
        soc = exp.soc0 - np.cumsum(i * dt) / q  # eq. (40), from the rest voltage's SoC
        docv = np.interp(soc, b.ocv_soc, b.ocv_V) - np.interp(exp.soc0, b.ocv_soc, b.ocv_V)
        use = i >= 0.0
        cols_r.append(-i[use] * _factor(p, soc[use], exp.ambient_C))
        ys.append(v[use] - docv[use])
        runs.append(np.full(int(use.sum()), j))
    run = np.concatenate(runs)
    A = np.column_stack([np.concatenate(cols_r)] + [(run == j).astype(float) for j in range(len(exps))])
    y = np.concatenate(ys)
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ x
    m = y.size
    s2 = float(r @ r) / max(m - A.shape[1], 1)
    cov = s2 * np.linalg.inv(A.T @ A)
    return x, cov, r, m


def fit_battery(stage: Stage, exps: list[Experiment], base: PlantParams, settings: IdentifyParams, truth: PlantParams | None = None) -> StageResult:
    """Stage B (:data:`tools.identify.stages.STAGES`): R0 and the OCV at the first run's SoC, with the lumping test.

    Resolution: the residual of this regression is the voltage sensor's white noise (its
    lag-1 autocorrelation below ``WHITE_MAX_LAG1``, checked here), so an estimate is
    resolved to ``WHITE_COVERAGE`` white-noise standard errors; a residual that is not
    white falls back to the simulator stages' measure (the residual counted as one error).
    """
    t0 = time.perf_counter()
    x, cov, r, m = battery_regression(exps, base)
    se = np.sqrt(np.abs(np.diag(cov)))
    max_res = settings.resolution.max_resolution_frac
    d = np.where(se > 0, se, 1.0)
    C = (cov / np.outer(d, d))[:2, :2]
    rc = r - r.mean()
    lag1 = float(rc[1:] @ rc[:-1] / max(float(rc @ rc), 1e-30))
    scale = WHITE_COVERAGE if abs(lag1) < WHITE_MAX_LAG1 else math.sqrt(max(m - x.size, 1))
    resol = scale * se / np.maximum(np.abs(x), 1e-12)
    exp = exps[0]
    ocv_default = float(np.interp(exp.soc0, base.battery.ocv_soc, base.battery.ocv_V))
    r_default = base.battery.internal_resistance_ohm
    est = [
        Estimate(stage.candidates[0].key, stage.candidates[0].label, r_default, float(x[0]), float(se[0]), float(resol[0]), max_res),
        Estimate(BATTERY_OCV_KEY, stage.candidates[1].label, ocv_default, float(x[1]), float(se[1]), float(resol[1]), max_res),
    ]
    spread = settings.lumping.nuisance_spread_frac
    for key in _NUISANCE:
        name = key.split(".")[1]
        v0 = float(getattr(base.battery, name))
        for sign in (1.0, -1.0):
            moved = replace(base, battery=replace(base.battery, **{name: v0 * (1.0 + sign * spread)}))
            x2, *_ = battery_regression(exps, moved)
            for e, new in zip(est, (x2[0], x2[1])):
                dv = float(new) / e.value - 1.0
                if key not in e.sensitivity or abs(dv) > abs(e.sensitivity[key]):
                    e.sensitivity[key] = dv
    if truth is not None:
        est[0].true = truth.battery.internal_resistance_ohm
        est[1].true = float(np.interp(exp.spec.soc, truth.battery.ocv_soc, truth.battery.ocv_V))
    y = np.concatenate([e.battery_voltage_V for e in exps])
    cost0 = 0.5 * float(np.sum((y - np.mean(y)) ** 2))
    return StageResult(stage, est, C, {}, cost0, 0.5 * float(r @ r), 1, 0, time.perf_counter() - t0)
