"""The whole identification (stages B, 1, J, 2, 3) (``ess identify``) on freshly recorded true-machine traces, timed."""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=None, help="processes for the Jacobian (default: all cores)")
    parser.add_argument("--machine", default="tm", help="true machine of tools.identify.machines.MACHINES (default tm: config/true_machine.toml)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from tools.identify.pipeline import identify
    from tools.identify.experiment import RUNS, run_experiment
    from tools.identify.machines import machine_params

    truth = machine_params(getattr(args, "machine", "tm"))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        traces = {r: run_experiment(r, d, params=truth) for r in RUNS}
        t_exp = time.perf_counter() - t0
        res = identify(traces, Path(d) / "out", workers=args.workers, truth=truth, plots=False, progress=False)
    table = [
        {
            "stage": st.stage.name,
            "key": e.key,
            "true": e.true,
            "estimate": e.value,
            "error_percent": None if not e.true else round(100.0 * (e.value / e.true - 1.0), 2),
            "identified": e.reported_identified,
            "local": e.local,
            "lumped_with": sorted(e.lumped_with),
        }
        for st in res.stages
        for e in st.estimates
    ]
    errors = {e.key: 100.0 * (e.value / e.true - 1.0) for st in res.stages for e in st.estimates if e.true and not e.local}
    lumped = {e.key: sorted(e.lumped_with) for st in res.stages for e in st.estimates if not e.identifiable}
    return {
        "identify_s": round(res.elapsed_s, 2),
        "target_s": 300.0,
        "experiments_s": round(t_exp, 2),
        "simulations": res.evaluations,
        "workers": res.workers,
        "cpus": os.cpu_count(),
        "stage_s": {st.stage.name: round(st.elapsed_s, 2) for st in res.stages},
        "estimate_error_percent": {k: round(v, 2) for k, v in errors.items()},
        "machine": getattr(args, "machine", "tm"),
        "table": table,
        "identifiable": [e.key for st in res.stages for e in st.estimates if e.reported_identified],
        "lumped_with": lumped,
        "validation_fit_percent": res.validation,
    }
