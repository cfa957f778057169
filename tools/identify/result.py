"""The outcome of ``ess identify``: :class:`IdentificationResult` and its JSON form (``report.json``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tools.identify.fitter import StageResult
from tools.identify.params import IdentifyParams
from tools.identify.pid import PidFit

__all__ = ["IdentificationResult", "result_json"]


@dataclass
class IdentificationResult:
    stages: list[StageResult]
    values: dict[str, float]  # identified plant keys (dotted)
    pid: PidFit | None
    validation: dict[str, dict[str, float]]  # run -> {"identified": fit %, "default": fit %}
    elapsed_s: float
    evaluations: int
    workers: int
    settings: IdentifyParams  # the thresholds the decisions were made with
    files: list[Path] = field(default_factory=list)


def _finite(x: float) -> float | None:
    return x if isinstance(x, float) and math.isfinite(x) else None


def result_json(res: IdentificationResult) -> dict[str, Any]:
    """The result as plain JSON data."""
    stages = []
    for st in res.stages:
        stages.append(
            {
                "stage": st.stage.name,
                "description": st.stage.description,
                "runs": list(st.stage.runs),
                "estimates": [
                    {
                        "key": e.key,
                        "label": e.label,
                        "default": e.default,
                        "value": e.value,
                        "se": _finite(e.se),
                        "relative_se": _finite(e.relative_se),
                        "resolution": _finite(e.resolution),
                        "true": e.true,
                        "identifiable": e.identifiable,
                        "local": e.local,
                        "lumped_with": {k: _finite(v) for k, v in e.lumped_with.items()},
                        "sensitivity": {k: _finite(v) for k, v in e.sensitivity.items()},
                    }
                    for e in st.estimates
                ],
                "correlation": np.nan_to_num(st.correlation).tolist(),
                "fixed": st.fixed,
                "structural": [list(s) for s in st.stage.structural],
                "cost_initial": st.cost_initial,
                "cost": st.cost,
                "simulations": st.evaluations,
                "elapsed_s": st.elapsed_s,
            }
        )
    pid = None
    if res.pid is not None:
        p = res.pid
        pid = {"kp_mg_per_rpm": p.kp, "ki_mg_per_rpm_s": p.ki, "kd_mg_s_per_rpm": p.kd, "se": list(p.se), "configured": list(p.configured), "fit_percent": p.fit_percent, "samples": p.samples}
    return {"stages": stages, "values": res.values, "pid": pid, "validation": res.validation, "elapsed_s": res.elapsed_s, "simulations": res.evaluations, "workers": res.workers}
