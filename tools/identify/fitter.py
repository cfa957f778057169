"""Nonlinear least squares on CAN traces, stage by stage as the paper's Table 3 (:data:`tools.identify.stages.STAGES`).

Each stage fits its candidate parameters to its runs' traces through the
residual of :mod:`tools.identify.residuals` (the plant replaying the recorded
commands, :mod:`tools.identify.model`), with bounds, as factors of their
starting values.  The thresholds below are ``config/identify.toml``
(:class:`tools.identify.params.IdentifyParams`).

Identifiability is decided from the data, not assumed: before a stage its
candidates' sensitivities at the starting point are correlated, and of any
pair with ``|r| > screening.max_abs_correlation`` the weaker one is fixed at
its default (:func:`screen`); after the fit a parameter whose resolution (the
Jacobian standard error with the residual counted as one error,
:attr:`Estimate.resolution`) exceeds ``resolution.max_resolution_frac`` of its
value is fixed as well and the stage refitted.  Finally every parameter so
fixed (this stage's and the earlier stages') is moved by
``+-lumping.nuisance_spread_frac`` and the stage refitted: an estimate that
moves by more than ``max_resolution_frac`` is only determined together with
that parameter and is reported as lumped (:attr:`Estimate.identifiable` is
False; its effective value is still used).  All these decisions are reported.

The finite-difference Jacobian's columns are simulated in parallel
(:class:`concurrent.futures.ProcessPoolExecutor`, one worker per core).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from plant_sim.params import PlantParams
from tools.identify.data import Experiment
from tools.identify.model import get_value, model_params, param_range, with_values
from tools.identify.params import IdentifyParams, load_identify_params
from tools.identify.residuals import init_worker, residual, residual_task, values_of
from tools.identify.stages import ParamSpec, Stage

log = logging.getLogger(__name__)

__all__ = ["Estimate", "StageResult", "Fitter", "screen"]


@dataclass
class Estimate:
    key: str
    label: str
    default: float
    value: float
    se: float  # standard error (1 sigma) from the Jacobian, white-residual assumption
    resolution: float  # relative change whose compensated effect equals the remaining misfit
    max_resolution: float  # the limit it is judged against (config/identify.toml [resolution] max_resolution_frac)
    true: float | None = None
    # largest relative shift of this estimate when a not-determined parameter (key) is moved by +-nuisance_spread_frac
    sensitivity: dict[str, float] = field(default_factory=dict)
    local: bool = False  # fitted only to absorb its share of this stage's runs; not carried to later stages (Stage.carries)

    @property
    def relative_se(self) -> float:
        return self.se / abs(self.value) if self.value else math.inf

    @property
    def lumped_with(self) -> dict[str, float]:
        """The not-determined parameters whose prior uncertainty moves this estimate by more than :attr:`max_resolution`."""
        return {k: v for k, v in self.sensitivity.items() if not abs(v) <= self.max_resolution}

    @property
    def identifiable(self) -> bool:
        """Determined by the data to :attr:`max_resolution` on its own (not only as a combination with a fixed parameter)."""
        return self.resolution <= self.max_resolution and not self.lumped_with

    @property
    def reported_identified(self) -> bool:
        """Reported as an identified value of the machine: identifiable and carried on."""
        return self.identifiable and not self.local


@dataclass
class StageResult:
    stage: Stage
    estimates: list[Estimate]
    correlation: np.ndarray  # between the estimates
    fixed: dict[str, str]  # key -> reason it was fixed at its default
    cost_initial: float
    cost: float
    nfev: int
    evaluations: int
    elapsed_s: float
    screening_correlation: dict[str, Any] = field(default_factory=dict)

    def values(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for e, s in zip(self.estimates, self._specs()):
            if not s.model_key or e.local:
                continue
            out[e.key] = e.value
            for t in s.tied:
                out[t] = e.value
        return out

    def _specs(self) -> list[ParamSpec]:
        by_key = {s.key: s for s in self.stage.candidates}
        return [by_key[e.key] for e in self.estimates]


class Fitter:
    """Runs the stages; owns the process pool.

    Parameters
    ----------
    base
        Starting parameters (the user's nominal model, e.g. ``config/plant.toml``).
    workers
        Processes for the Jacobian columns (default ``os.cpu_count()``).
    progress
        Called with ``(stage_name, done, total)`` after every batch of simulations.
    settings
        The thresholds (default ``config/identify.toml``).
    """

    def __init__(
        self,
        base: PlantParams,
        workers: int | None = None,
        progress: Callable[[str, int, int], None] | None = None,
        settings: IdentifyParams | None = None,
    ) -> None:
        self.base = model_params(base)
        self.settings = settings if settings is not None else load_identify_params()
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.progress = progress
        self.evaluations = 0

    def _pool(self, exps: Sequence[Experiment], stage: Stage, specs: Sequence[ParamSpec], fixed: dict[str, float]) -> ProcessPoolExecutor | None:
        rp = self.settings.residuals
        init_worker(self.base, exps, stage, specs, fixed, rp)  # the serial path and the cache use the same state
        if self.workers <= 1:
            return None
        return ProcessPoolExecutor(self.workers, initializer=init_worker, initargs=(self.base, list(exps), stage, list(specs), fixed, rp))

    def _jacobian_at(
        self, pool: ProcessPoolExecutor | None, x0: np.ndarray, x: np.ndarray, f0: np.ndarray | None, steps: Sequence[float | None] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        pts = [x] if f0 is None else []
        hs = []
        for i in range(x.size):
            h = self.settings.solver.diff_step_frac
            if steps is not None and steps[i] is not None:
                h = float(steps[i])  # type: ignore[arg-type]
            xi = x.copy()
            xi[i] += h
            hs.append(h)
            pts.append(xi)
        res = list(pool.map(residual_task, [(p, x0) for p in pts])) if pool is not None else [residual(p, x0) for p in pts]
        self.evaluations += len(pts)
        if f0 is None:
            f0 = res.pop(0)
        J = np.column_stack([(r - f0) / h for r, h in zip(res, hs)])
        return J, f0

    def fit_stage(
        self,
        stage: Stage,
        exps: Sequence[Experiment],
        fixed: dict[str, float],
        truth: PlantParams | None = None,
        undetermined: Sequence[str] = (),
        keep_lumped: bool = True,
        identified: Sequence[str] = (),
    ) -> StageResult:
        """Screen, fit, check the standard errors, refit without the ill-determined; see the module docstring.

        ``undetermined``: keys earlier stages fixed at their defaults because
        the data did not determine them; with this stage's own such keys they
        are the nuisance parameters of :meth:`_sensitivity`, moved by their
        prior uncertainty ``[lumping] nuisance_spread_frac``; ``identified``:
        keys earlier stages identified - those of them in ``stage.depends``
        are moved by their identification tolerance ``[resolution]
        max_resolution_frac`` (an identified value is trusted that far, no
        further).  ``keep_lumped``
        False: a lumped estimate is fixed at its default and the stage refitted
        (for every stage but the last, whose effective values bias nothing).
        """
        t0 = time.perf_counter()
        ev0 = self.evaluations
        specs = list(stage.candidates)
        fixed_reason: dict[str, str] = {}
        base_vals = with_values(self.base, fixed)
        # ---- screening at the starting point: structural correlation
        pool = self._pool(exps, stage, specs, fixed)
        try:
            x0 = np.array([get_value(base_vals, s.key) for s in specs])
            x = np.ones(len(specs))
            J, f0 = self._jacobian_at(pool, x0, x, None, [s.diff_step for s in specs])
            cost_initial = 0.5 * float(f0 @ f0)
            keep = screen(J, [s.label for s in specs], fixed_reason, [s.key for s in specs], self.settings.screening.max_abs_correlation if stage.screen else 1.0)
        finally:
            if pool is not None:
                pool.shutdown()
        specs = [s for s, k in zip(specs, keep) if k]
        screening = {"labels": [s.label for s in stage.candidates], "correlation": _corr(J).tolist()}
        max_res = self.settings.resolution.max_resolution_frac
        while True:
            est, C, cost, nfev = self._solve_pooled(exps, stage, specs, fixed)
            bad = [e for e in est if e.resolution > max_res]
            if not bad:
                break
            worst = max(bad, key=lambda e: e.resolution)
            fixed_reason[worst.key] = (
                f"resolved only to {100 * worst.resolution:.1f} % (> {100 * max_res:.0f} %; estimate was {worst.value:.4g}, "
                f"white-noise SE {100 * worst.relative_se:.2f} %): the data do not determine it; fixed at its default"
            )
            log.info("stage %s: %s", stage.name, fixed_reason[worst.key])
            specs = [s for s in specs if s.key != worst.key]
            if not specs:
                est, C = [], np.zeros((0, 0))
                break
        if est:
            own = {e.key for e in est}
            nuisance = {k: self.settings.lumping.nuisance_spread_frac for k in list(undetermined) + list(fixed_reason) if k not in own}
            for k in stage.depends:
                if k in identified and k not in own and k not in nuisance:
                    nuisance[k] = max_res
            self._sensitivity(stage, exps, specs, fixed, est, nuisance)
            # a local estimate (Stage.carries) only absorbs its share of the runs: lumped or not, it stays in the fit
            lumped = [e for e in est if not e.identifiable and (stage.carries is None or e.key in stage.carries)]
            if lumped and keep_lumped:
                # kept in the fit (the model needs their effective values), a lumped estimate is not
                # determined either: its prior spread is a nuisance of the others like any fixed key's
                # (measured: cg reported identified at +15.7 % beside a lumped md at +17.7 %)
                rest = [s for s in specs if s.key not in {e.key for e in lumped}]
                rest_est = [e for e in est if e.key not in {x.key for x in lumped}]
                if rest:
                    with_lumped = {**fixed, **values_of([s for s in specs if s.key in {e.key for e in lumped}], np.ones(len(lumped)), np.array([e.value for e in lumped]))}
                    self._sensitivity(stage, exps, rest, with_lumped, rest_est, {e.key: self.settings.lumping.nuisance_spread_frac for e in lumped})
            if lumped and not keep_lumped:
                # not carried into the next stage: a lumped value there biases what that stage
                # estimates (measured: J_E +28 % from case 1 on one noise seed took the 3-2 / 3-3
                # fits from 98 % to 89 %); fixed at the default and this stage refitted without it
                for e in lumped:
                    fixed_reason[e.key] = (
                        f"lumped: moves {', '.join(f'{100 * v:+.1f} % with {k}' for k, v in e.lumped_with.items())} "
                        f"(+-{100 * self.settings.lumping.nuisance_spread_frac:.0f} %; estimate was {e.value:.4g}): the data determine it only together with them; fixed at its default"
                    )
                    log.info("stage %s: %s", stage.name, fixed_reason[e.key])
                sens = {e.key: e.sensitivity for e in est}
                specs = [s for s in specs if s.key not in {e.key for e in lumped}]
                est, C = [], np.zeros((0, 0))
                if specs:
                    est, C, cost, nfev = self._solve_pooled(exps, stage, specs, fixed)
                    for e in est:  # from the first pass, and the keys just fixed moved as well: what they
                        e.sensitivity = dict(sens[e.key])  # leave to the others is tested like any nuisance
                    self._sensitivity(stage, exps, specs, fixed, est, {e.key: self.settings.lumping.nuisance_spread_frac for e in lumped})
        if stage.carries is not None:
            for e in est:
                e.local = e.key not in stage.carries
        if truth is not None:
            for e in est:
                e.true = get_value(truth, e.key)
        return StageResult(stage, est, C, fixed_reason, cost_initial, cost, nfev, self.evaluations - ev0, time.perf_counter() - t0, screening)

    def _sensitivity(self, stage: Stage, exps: Sequence[Experiment], specs: list[ParamSpec], fixed: dict[str, float], est: list[Estimate], nuisance: dict[str, float]) -> None:
        """Refit with each nuisance parameter moved by +- its spread (``nuisance``: key -> fraction); store every estimate's largest relative shift.

        The Jacobian correlations are local (1 % steps on a cost that is rough
        on that scale) and missed the trade-off that matters here: on case 3-1
        a heavier crank and a longer diffusion burn give the same run-up
        (measured: J_E +20 %, i.e. J1 +1.2 %, and delta-theta_d +15 % cost the
        same), so a combustion estimate made with J_E at its default carries
        J_E's error.  The refit measures that directly.
        """
        lump = self.settings.lumping
        sol = {**fixed, **values_of(specs, np.ones(len(est)), np.array([e.value for e in est]))}
        base_vals = with_values(self.base, sol)
        for key, spread in nuisance.items():
            v0 = get_value(base_vals, key)
            lo, hi = param_range(key)
            for sign in (1.0, -1.0):
                v = v0 * (1.0 + sign * spread)
                if (hi is not None and v > hi) or (lo is not None and v < lo):
                    continue
                moved = dict(sol)
                moved[key] = v
                est2, _, _, _ = self._solve_pooled(exps, stage, specs, moved, budget=lump.nuisance_refit_iterations, errors=False)
                for e, e2 in zip(est, est2):
                    d = e2.value / e.value - 1.0 if e.value else math.inf
                    if key not in e.sensitivity or abs(d) > abs(e.sensitivity[key]):
                        e.sensitivity[key] = d
                log.info("stage %s: %s %+.0f %% -> %s", stage.name, key, 100 * (v / v0 - 1), ", ".join(f"{e.label} {100 * (e2.value / e.value - 1):+.1f} %" for e, e2 in zip(est, est2)))

    def _solve_pooled(
        self, exps: Sequence[Experiment], stage: Stage, specs: list[ParamSpec], fixed: dict[str, float], **kw: Any
    ) -> tuple[list[Estimate], np.ndarray, float, int]:
        """:meth:`_solve` with a worker pool set up for these parameters and shut down after."""
        pool = self._pool(exps, stage, specs, fixed)
        try:
            return self._solve(stage, pool, specs, fixed, **kw)
        finally:
            if pool is not None:
                pool.shutdown()

    def _solve(
        self, stage: Stage, pool: ProcessPoolExecutor | None, specs: list[ParamSpec], fixed: dict[str, float], budget: int | None = None, errors: bool = True
    ) -> tuple[list[Estimate], np.ndarray, float, int]:
        """One least-squares fit of ``specs``; ``budget``: iterations (default ``[solver] stage_fit_iterations``)."""
        if budget is None:
            budget = self.settings.solver.stage_fit_iterations
        diff_step = self.settings.solver.diff_step_frac
        max_res = self.settings.resolution.max_resolution_frac
        base_vals = with_values(self.base, fixed)
        x0 = np.array([get_value(base_vals, s.key) for s in specs])
        steps = [s.diff_step for s in specs]
        lo = np.array([s.lo for s in specs])
        hi = np.array([s.hi for s in specs])
        for i, s in enumerate(specs):  # stay inside the parameter's configured range
            plo, phi = param_range(s.key)
            if plo is not None:
                lo[i] = max(lo[i], plo / x0[i] * (1 + 1e-9))
            if phi is not None:
                hi[i] = min(hi[i], phi / x0[i] * (1 - 1e-9) - (s.diff_step or diff_step))
        cache: dict[bytes, np.ndarray] = {}
        # budget: iterations (each: one residual and one Jacobian)

        def fun(x: np.ndarray) -> np.ndarray:
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = residual(x, x0)
                self.evaluations += 1
            if self.progress:
                self.progress(stage.name, len(cache_iters), budget)
            return cache[key]

        cache_iters: list[int] = []

        def jac(x: np.ndarray) -> np.ndarray:
            cache_iters.append(1)
            f0 = cache.get(x.tobytes())
            J, f = self._jacobian_at(pool, x0, x, f0, steps)
            cache[x.tobytes()] = f
            if self.progress:
                self.progress(stage.name, len(cache_iters), budget)
            return J

        res = least_squares(fun, np.ones(len(specs)), jac=jac, bounds=(lo, hi), x_scale="jac", method="trf", max_nfev=budget, xtol=1e-6, ftol=1e-8)
        if not errors:
            est = [Estimate(s.key, s.label, float(x0[i]), float(x0[i] * res.x[i]), math.nan, math.nan, max_res) for i, s in enumerate(specs)]
            return est, np.zeros((len(specs), len(specs))), 0.5 * float(res.fun @ res.fun), int(res.nfev)
        # standard errors from the Jacobian at the solution
        J, f = self._jacobian_at(pool, x0, res.x, cache.get(res.x.tobytes()), steps)
        m, p = J.shape
        s2 = float(f @ f) / max(m - p, 1)
        try:
            cov = s2 * np.linalg.inv(J.T @ J)
        except np.linalg.LinAlgError:
            cov = np.full((p, p), np.inf)
        se = np.sqrt(np.abs(np.diag(cov)))
        d = np.where(se > 0, se, 1.0)
        C = cov / np.outer(d, d)
        resol = se * math.sqrt(max(m - p, 1)) / np.maximum(np.abs(res.x), 1e-12)  # sqrt(inv(J^T J)_ii) * ||f|| / x_i
        est = [
            Estimate(s.key, s.label, float(x0[i]), float(x0[i] * res.x[i]), float(x0[i] * se[i]), float(resol[i]), max_res) for i, s in enumerate(specs)
        ]
        return est, C, 0.5 * float(f @ f), int(res.nfev)


def _corr(J: np.ndarray) -> np.ndarray:
    try:
        cov = np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full((J.shape[1], J.shape[1]), np.nan)
    d = np.sqrt(np.abs(np.diag(cov)))
    d[d == 0] = 1.0
    return cov / np.outer(d, d)


def screen(J: np.ndarray, labels: list[str], reasons: dict[str, str], keys: list[str], max_abs_correlation: float) -> list[bool]:
    """Fix, one at a time, the weaker of the most correlated pair until no ``|r| > max_abs_correlation`` is left."""
    keep = [True] * J.shape[1]
    norms = np.linalg.norm(J, axis=0)
    for i in range(J.shape[1]):
        if norms[i] == 0.0:
            keep[i] = False
            reasons[keys[i]] = "no effect on the fitted outputs in this experiment; fixed at its default"
    while sum(keep) >= 2:
        idx = [i for i, k in enumerate(keep) if k]
        C = _corr(J[:, idx])
        np.fill_diagonal(C, 0.0)
        a, b = np.unravel_index(np.argmax(np.abs(C)), C.shape)
        r = C[a, b]
        if abs(r) <= max_abs_correlation:
            break
        ia, ib = idx[a], idx[b]
        weak, strong = (ia, ib) if norms[ia] < norms[ib] else (ib, ia)
        keep[weak] = False
        reasons[keys[weak]] = (
            f"correlated with {labels[strong]} (r = {r:+.3f} at the starting point): the data cannot separate them; "
            "fixed at its default"
        )
    return keep
