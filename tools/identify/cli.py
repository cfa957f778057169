"""``ess experiment`` and ``ess identify``: the paper's parameterisation procedure (section 3.2, Table 3).

``ess experiment --case 1|2|3|4 --out DIR`` records the test cases on the true
machine (:mod:`tools.identify.experiment`).  ``ess identify --dir DIR --out OUT``
reads only those traces (:func:`tools.identify.pipeline.identify`) and writes

* ``identified_plant.toml`` - an overlay for ``config/plant.toml``
  (``load_plant_params(config/plant.toml, OUT/identified_plant.toml)``),
* ``identified_controllers.toml`` - the matching overlay for
  ``config/controllers.toml`` (the supervisor's inverse model and ECU PID),
* ``report.md`` / ``report.json`` - every estimate with its standard error,
  correlations, the parameters the data cannot determine, validation fits,
* ``speed_<run>.png`` - measured against simulated speed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ess.errors import UserError

__all__ = ["register"]


def _traces_from(args: argparse.Namespace) -> dict[str, Path]:
    from tools.identify.experiment import RUNS

    out: dict[str, Path] = {}
    if args.dir:
        d = Path(args.dir)
        for r, spec in RUNS.items():
            out[r] = d / spec.file_name
    for r, opt in (("1", args.case1), ("2", args.case2), ("4", args.case4)):
        if opt:
            out[r] = Path(opt)
    if args.case3:
        if len(args.case3) != 3:
            raise UserError("--case3 takes three traces: 3-1 (training), 3-2 and 3-3 (validation)")
        for r, pth in zip(("3-1", "3-2", "3-3"), args.case3):
            out[r] = Path(pth)
    return out


def _cmd_experiment(args: argparse.Namespace) -> int:
    from tools.identify.experiment import CASES, run_experiment

    from ess.progress import Progress

    machine = tuple(args.machine) if args.machine else None
    cases = tuple(CASES) if args.case == "all" else (args.case,)
    runs = [run for c in cases for run in CASES[c]]
    bar = Progress(len(runs), "ess experiment", lines=True, every_s=0.0, unit="runs")  # a line per run off a terminal
    for k, run in enumerate(runs):
        print(run_experiment(run, args.out, machine=machine), flush=True)
        bar.update(k + 1)
    bar.close()
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from tools.identify.pipeline import identify

    traces = _traces_from(args)
    res = identify(
        traces,
        Path(args.out),
        plant_config=tuple(args.plant_config or ()),
        controllers=tuple(args.controllers or ()),
        workers=args.workers,
        plots=not args.no_plots,
        progress=True,  # a bar per stage on a terminal (tools.progress)
    )
    for st in res.stages:
        for e in st.estimates:
            lumped = "" if e.identifiable else " - effective value, lumped with " + ", ".join(f"{k} ({100 * v:+.1f} %)" for k, v in e.lumped_with.items())
            if e.local:
                lumped += " - local to this stage (absorbs its share of the runs), not carried on"
            print(f"stage {st.stage.name}: {e.key} = {e.value:.6g} (default {e.default:.6g}, SE {e.se:.2g}){lumped}")
        for k, why in st.fixed.items():
            print(f"stage {st.stage.name}: {k} fixed at its default - {why}")
    for run, v in res.validation.items():
        print(f"fit {run}: identified {v['identified']:.1f} %, default {v['default']:.1f} %")
    print(f"{res.elapsed_s:.1f} s, {res.evaluations} simulations on {res.workers} worker(s)")
    for f in res.files:
        print(f)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="record the Table 3 identification tests on the true machine (candump traces)")
    p.add_argument("--case", choices=("1", "2", "3", "4", "all"), default="all", help="test case (3 = runs 3-1, 3-2, 3-3; 4 = crank inertia, ESS motor torque steps)")
    p.add_argument("--out", default="out/experiments", help="output directory (default out/experiments)")
    p.add_argument("--machine", nargs="*", help="true-machine plant overlays (default config/true_machine.toml)")
    p.set_defaults(func=_cmd_experiment)

    q = sub.add_parser("identify", help="identify plant and ECU parameters from the Table 3 traces (nonlinear least squares)")
    q.add_argument("--dir", help="directory with case1.log, case2.log, case3-1.log, case3-2.log, case3-3.log, case4.log")
    q.add_argument("--case1", help="trace of test case 1")
    q.add_argument("--case2", help="trace of test case 2")
    q.add_argument("--case3", nargs="*", help="traces of runs 3-1 3-2 3-3")
    q.add_argument("--case4", help="trace of test case 4 (crank inertia)")
    q.add_argument("--plant-config", nargs="*", help="plant overlays of the starting model (default: config/plant.toml alone)")
    q.add_argument("--controllers", nargs="*", help="controller files (default config/controllers.toml)")
    q.add_argument("--workers", type=int, default=None, help="processes for the Jacobian (default: all cores)")
    q.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    q.add_argument("--out", default="out/identify", help="output directory (default out/identify)")
    q.set_defaults(func=_cmd_identify)


def check_true_machine() -> list[str]:
    """``ess config check``'s part for ``config/true_machine.toml`` (``ess.checks`` entry point):
    the overlay merged over ``config/plant.toml``, as ``ess experiment`` loads it."""
    from ess import paths
    from tools.identify.experiment import TRUE_MACHINE, true_machine_params

    true_machine_params()
    return [str(paths.config_file(TRUE_MACHINE))]
