"""The paper's parameterisation procedure (section 3.2, Table 3) on recorded traces: :func:`identify`.

Reads only the traces of the test runs (:data:`tools.identify.experiment.RUNS`),
fits the stages in order (:data:`tools.identify.stages.STAGES`: B the battery
from case 1's voltage and current, 1 the starter and friction, J the crank
inertia from case 4, 2 the alternator, 3 the combustion; each stage's values
fixed for the next), the ECU PID gains from case 3-1, and the
validation fits of the identified and the default model on every run; writes
the outputs (:mod:`tools.identify.report`) when given a directory.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ess import paths
from ess.errors import UserError
from plant_sim.params import load_plant_params
from tools.identify.battery import fit_battery
from tools.identify.data import load_experiment
from tools.identify.experiment import RUNS
from tools.identify.fitter import Fitter
from tools.identify.model import model_params, nrmse_fit, simulate, with_values
from tools.identify.params import IdentifyParams, load_identify_params
from tools.identify.pid import fit_pid
from tools.identify.report import write_outputs
from tools.identify.result import IdentificationResult
from tools.identify.stages import STAGES

__all__ = ["identify"]


def _progress_factory() -> tuple[Callable[[str, int, int], None], Callable[[], None]]:
    """One progress bar per stage on a terminal: (callback for the fitter, close)."""
    from tools.progress import Progress

    bars: dict[str, Progress] = {}

    def cb(stage: str, done: int, total: int) -> None:
        b = bars.get(stage)
        if b is None:
            for other in bars.values():
                other.close()
            bars.clear()
            b = bars[stage] = Progress(total, f"ess identify: stage {stage}", lines=True, unit="iterations at most")  # a line every 5 s off a terminal
        b.update(min(done, total))

    def close() -> None:
        for b in bars.values():
            b.close()
        bars.clear()

    return cb, close


def identify(
    traces: dict[str, Path],
    out_dir: Path | None,
    *,
    plant_config: tuple[str | Path, ...] = (),
    controllers: tuple[str | Path, ...] = (),
    workers: int | None = None,
    truth: Any = None,
    plots: bool = True,
    progress: bool = True,
    settings: IdentifyParams | None = None,
) -> IdentificationResult:
    """Run the three stages on ``traces`` (run name -> trace path) and write the outputs to ``out_dir``.

    ``settings``: the thresholds (default ``config/identify.toml``); ``truth``:
    the true machine's parameters, when known, reported beside each estimate.
    """
    t0 = time.perf_counter()
    settings = settings if settings is not None else load_identify_params()
    base = load_plant_params(paths.config_file("plant"), *plant_config)
    missing = [r for r in RUNS if r not in traces]
    if missing:
        raise UserError(f"identify needs the traces of runs {', '.join(RUNS)}; missing {', '.join(missing)}")
    exps = {r: load_experiment(traces[r], RUNS[r], base, tolerance=settings.quality_gate) for r in RUNS}
    cb, close = _progress_factory() if progress else (None, lambda: None)
    fitter = Fitter(base, workers=workers, progress=cb, settings=settings)
    fixed: dict[str, float] = {}
    undetermined: list[str] = []
    identified: list[str] = []
    stages = []
    try:
        for i, st in enumerate(STAGES):
            if st.closed_form:
                r = fit_battery(st, [exps[x] for x in st.runs], base, settings, truth)
            else:
                r = fitter.fit_stage(st, [exps[x] for x in st.runs], fixed, truth, undetermined, keep_lumped=i == len(STAGES) - 1, identified=identified)
            stages.append(r)
            fixed.update(r.values())
            # a key a later stage determines is no longer a nuisance of the stages after it; one a
            # later stage cannot resolve keeps the earlier stage's value and standing
            now = {e.key for e in r.estimates if e.reported_identified}
            local = {e.key for e in r.estimates if e.local} | ({k for k in r.fixed} - set(st.carries) if st.carries is not None else set())
            undetermined = [k for k in undetermined if k not in now] + [k for k in r.fixed if k not in undetermined and k not in identified and k not in local]
            identified += [k for k in now if k not in identified]
    finally:
        close()
    pid = fit_pid(exps["3-1"], tuple(controllers), settings.pid)
    p_id = model_params(with_values(base, fixed))
    p_def = model_params(base)
    validation: dict[str, dict[str, float]] = {}
    sims: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for run in RUNS:
        e = exps[run]
        m = e.speed_step >= e.key_step
        yi = simulate(p_id, e).speed_rpm
        yd = simulate(p_def, e).speed_rpm
        sims[run] = (yi, yd)
        validation[run] = {"identified": nrmse_fit(e.speed_rpm[m], yi[m]), "default": nrmse_fit(e.speed_rpm[m], yd[m])}
    res = IdentificationResult(stages, fixed, pid, validation, time.perf_counter() - t0, fitter.evaluations, fitter.workers, settings)
    if out_dir is not None:
        res.files = write_outputs(res, exps, sims, out_dir, base, controllers, plots=plots)
    return res
