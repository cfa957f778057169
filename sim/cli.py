"""``ess start`` (one engine start, or the start-method comparison) and ``ess run`` (a duty-cycle
scenario) on the in-process closed loop.

Exit codes (:mod:`ess.errors`): 0 the run did what it was asked; 5 it ran but failed - a start
whose engine never reached the idle band (``ess start --method M``; with ``--compare`` such a
method is a notice on stderr and a null in the table, the comparison being the result), a scenario run in which the ESS gave
up on a start or the engine never ran (``ess run``) - with the reason on stderr and in the JSON
(``"failure"``); 2 a bad option or file.  JSON output never holds NaN (``null`` instead).
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ess.jsonout import finite_json
from ess.errors import CheckFailed, UserError
from supervisor.start.methods import START_METHODS as METHODS

if TYPE_CHECKING:
    from plant_sim.node import PlantNode
    from sim.loop import LoopResult
    from supervisor.node import SupervisorNode

log = logging.getLogger(__name__)


def write_series_csv(path: Path, series: dict[str, np.ndarray]) -> None:
    """One column per signal, one row per recorded control step."""
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(series)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        cols = [series[k] for k in keys]
        for row in zip(*cols):
            w.writerow([f"{v:.6g}" for v in row])


def start_loop(
    method: str,
    *,
    duration_s: float = 4.0,
    coolant_C: float = 25.0,
    soc: float = 0.85,
    seed: int = 0,
    plant_config: tuple[str, ...] = (),
    plant_overrides: dict[str, Any] | None = None,
    controllers: tuple[str, ...] = (),
    trace: Any = None,
    frame_loss: float = 0.0,
    on_record: Callable[[SupervisorNode, PlantNode], None] | None = None,
) -> LoopResult:
    """One key start from rest with ``method`` on the closed loop (``ess start``): the loop's result."""
    from plant_sim.params import load_plant_params
    from plant_sim.plant import InitialConditions
    from sim.build import build
    from sim.loop import key_start_operator, run_closed_loop

    from ess import paths

    params = load_plant_params(paths.config_file("plant"), *plant_config, overrides=plant_overrides)
    pn, sup = build(
        key_start_operator(ambient_temp_C=coolant_C),
        plant_params=params,
        initial=InitialConditions(coolant_temp_C=coolant_C, ambient_temp_C=coolant_C, soc=soc),
        seed=seed,
        method=method,
        controllers=controllers,
        resolution="crank",  # the whole start is a transient: crank-angle model throughout
    )
    res = run_closed_loop(pn, sup, duration_s, trace=trace, frame_loss=frame_loss, seed=seed, on_record=on_record)
    log.info("start %s: %s", method, res.summary())
    return res


def run_start(method: str, **kwargs: Any) -> dict[str, np.ndarray]:
    """The recorded series of :func:`start_loop` (same keyword arguments)."""
    return start_loop(method, **kwargs).series


def to_start_series(series: dict[str, np.ndarray]) -> Any:
    """The closed-loop record as :class:`sim.metrics.StartSeries` (request = key to START)."""
    from sim.metrics import StartSeries

    from supervisor.codes import StartPhase

    key = series["key"]
    idx = np.flatnonzero(key >= 2)
    t_req = float(series["t_s"][idx[0]]) if idx.size else float(series["t_s"][0])
    ho = np.flatnonzero(np.asarray(series["start_phase"]) == int(StartPhase.HANDOVER)) if "start_phase" in series else np.array([], dtype=int)
    return StartSeries(
        t_s=series["t_s"],
        engine_speed_rpm=series["engine_speed_rpm"],
        starter_torque_Nm=series["starter_torque_Nm"],
        starter_current_A=series["starter_current_A"],
        battery_voltage_V=series["battery_voltage_V"],
        fuel_mg_per_stroke=series["fuel_cmd_mg"],
        t_request_s=t_req,
        t_handover_s=float(series["t_s"][ho[0]]) if ho.size else math.nan,
    )


def _metrics(series: dict[str, np.ndarray]) -> dict[str, Any]:
    from dataclasses import asdict

    from sim.metrics import compute_metrics

    return asdict(compute_metrics(to_start_series(series)))


def start_conditions(coolant_C: float, soc: float, duration_s: float, plant_config: tuple[str, ...] = ()) -> str:
    """The conditions of ``ess start`` in words (figure titles, the table's note)."""
    extra = f", plant {' + '.join(Path(p).name for p in plant_config)}" if plant_config else ""
    return f"engine and ambient {coolant_C:g} degC, battery SoC {soc:g}, {duration_s:g} s per start{extra}"


def _cmd_start(args: argparse.Namespace) -> int:
    from ess.progress import Progress

    check_range("duration_s", args.duration_s, 0.1, 60.0)
    check_range("coolant_C", args.coolant_C, -30.0, 110.0)
    check_range("soc", args.soc, 0.05, 1.0)
    out = Path(args.out)
    methods = METHODS if args.compare else (args.method,)
    plant_config = tuple(args.plant_config or ())
    conditions = start_conditions(args.coolant_C, args.soc, args.duration_s, plant_config)
    runs: dict[str, dict[str, np.ndarray]] = {}
    label = "ess start --compare" if args.compare else f"ess start --method {args.method}"
    bar = Progress(args.duration_s * len(methods), label, enabled=False if args.no_progress else None, lines=not args.no_progress, unit="s simulated")
    for k, m in enumerate(methods):
        steps = [0]

        def tick(sup: Any, pn: Any, k: int = k) -> None:  # noqa: ARG001
            steps[0] += 1
            if steps[0] % 64 == 0:
                bar.update(k * args.duration_s + pn.t_s)

        runs[m] = run_start(
            m, duration_s=args.duration_s, coolant_C=args.coolant_C, soc=args.soc, seed=args.seed, plant_config=plant_config, on_record=tick
        )
        bar.update((k + 1) * args.duration_s)
        write_series_csv(out / f"start_{m}.csv", runs[m])
    bar.close()
    from sim import compare as start_compare

    if args.compare:
        start_compare.write_comparison({m: to_start_series(r) for m, r in runs.items()}, out, conditions=conditions, html=True)
        print((out / "start_compare.md").read_text())
        for ext in ("md", "json", "png", "html"):
            print(out / f"start_compare.{ext}")
        # a comparison's job is the table: a method that does not start is a result in it (its
        # time_to_band_s is null in the JSON), said on stderr, not a failed command
        for m in methods:
            if (reason := start_failure(_metrics(runs[m]))) is not None:
                print(f"ess start: notice: {m}: {reason}", file=sys.stderr)
    else:
        met = _metrics(runs[args.method])
        failure = start_failure(met)
        doc = {**met, "started": failure is None, "failure": failure}
        text = finite_json(doc, default=float)
        (out / f"start_{args.method}.json").write_text(text + "\n")
        start_compare.plot_comparison({args.method: to_start_series(runs[args.method])}, out / f"start_{args.method}.png", conditions=conditions)
        print(text)
        if failure is not None:
            raise CheckFailed(f"{args.method}: {failure} (written to {out / f'start_{args.method}.json'})")
    return 0


def start_failure(met: dict[str, Any]) -> str | None:
    """Why a start failed (the engine never reached the idle band), or None for a good start."""
    if not math.isfinite(met["time_to_band_s"]):
        return "the engine did not start: its speed never reached the idle band (see docs/MODEL.md, metrics)"
    return None


def scenario_path(name: str) -> Path:
    """A scenario by file path or by name in ``config/scenarios/``."""
    from ess import paths

    p = Path(name)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise UserError(f"scenario file {p} not found")
        return p
    d = paths.config_dir() / "scenarios"
    if not d.is_dir():
        raise UserError(f"{d}: scenario directory not found (a scenario NAME is looked up there; or give a TOML path)")
    q = d / f"{name}.toml"
    if not q.exists():
        known = sorted(x.stem for x in (paths.config_dir() / "scenarios").glob("*.toml"))
        raise UserError(f"unknown scenario {name!r} (known: {', '.join(known)})")
    return q


def run_scenario_pair(
    name: str,
    out: Path,
    *,
    trace_path: Path | None = None,
    duration_s: float | None = None,
    progress: bool | None = None,
    html: bool = True,
) -> dict[str, Any]:
    """Run a scenario with the ESS and without; write metrics.json, report.md, report.html,
    plots, decisions.log (the supervisor's ESS decisions in words) and a trace.

    ``progress``: None = a bar on a terminal, plain lines on a non-terminal stderr; False = none."""
    from ess.progress import Progress
    from ess.tracetime import sim_trace_writer
    from plant_sim.operator import load_scenario
    from sim.report import write_decision_log, write_report
    from sim.scenario import run_scenario

    path = scenario_path(name)
    sc = load_scenario(path)
    out.mkdir(parents=True, exist_ok=True)
    total = duration_s if duration_s is not None else sc.duration_s

    def bar(label: str) -> Progress:
        return Progress(total, f"ess run {sc.name}: {label}", enabled=None if progress is not False else False, lines=progress is not False, unit="s simulated")

    writer = None
    if trace_path is not None:
        trace_path.parent.mkdir(parents=True, exist_ok=True)
        writer = sim_trace_writer(str(trace_path))  # epoch stamps: 2026-01-01T00:00:00Z + simulated time
    p_on = bar("ESS on ")
    try:
        # A recorded trace must keep every message at its DBC cycle time, so the traced
        # run takes 2 ms steps throughout (no coarse steps in steady stretches).
        on = run_scenario(sc, ess_enabled=True, trace=writer, duration_s=duration_s, coarse_step_s=0.05 if writer is None else 0.002, progress=p_on.update)
    finally:
        if writer is not None:
            writer.stop()
    p_on.close()
    p_off = bar("ESS off")
    off = run_scenario(sc, ess_enabled=False, duration_s=duration_s, progress=p_off.update)
    p_off.close()
    last = on.supervisor.last
    ess_counts = {}
    if last is not None:
        e = last.ess
        ess_counts = {"start_attempts": e.start_attempts, "failed_starts": e.failed_starts}
    metrics = write_report(out, on.series, off.series, sc.name, scenario_def=sc, decisions=on.decisions, ess_counts=ess_counts, html=html)
    write_decision_log(out / "decisions.log", on.decisions, sc.name)
    metrics["wall_s"] = {"ess_on": on.wall_s, "ess_off": off.wall_s}
    metrics["simulated_s"] = float(on.series["t_s"][-1])
    failure = scenario_failure(on.series, off.series)
    if failure is not None:  # only on failure: a good run's metrics.json is as it was
        metrics["failure"] = failure
    (out / "metrics.json").write_text(finite_json(metrics, default=float) + "\n")
    write_series_csv(out / "timeseries_ess_on.csv", on.series)
    return metrics


def _cmd_run(args: argparse.Namespace) -> int:
    from sim.report import headline_table

    out = Path(args.out) if args.out else Path("out/run") / Path(args.scenario).stem
    trace = out / "bus.log" if args.trace else None
    m = run_scenario_pair(args.scenario, out, trace_path=trace, duration_s=args.duration_s, progress=False if args.no_progress else None)
    if args.json:  # for scripts: the scalar figures at full precision (all of them in metrics.json)
        print(finite_json({k: m[k] for k in m if not isinstance(m[k], (dict, list))}, default=float))
    else:
        print(headline_table(m))
        for f in ("report.md", "report.html", "metrics.json", "decisions.log", *(["bus.log"] if trace else [])):
            if (out / f).exists():
                print(out / f)
    if "failure" in m:
        raise CheckFailed(f"{args.scenario}: {m['failure']} (written to {out / 'metrics.json'})")
    return 0


def scenario_failure(on: dict[str, np.ndarray], off: dict[str, np.ndarray]) -> str | None:
    """Why a scenario run failed, or None: the ESS gave up on a start (START_FAILED) or went to
    FAULT, or the engine never ran, in the run with the ESS or the one without."""
    from supervisor.codes import EssState

    for label, series in (("with the ESS", on), ("without the ESS", off)):
        state = np.asarray(series["ess_state"]).astype(int)
        for bad in (EssState.START_FAILED, EssState.FAULT):
            hits = np.flatnonzero(state == int(bad))
            if hits.size:
                return f"the run {label} entered {bad.name} at t = {float(series['t_s'][hits[0]]):.2f} s"
        if not np.any(state == int(EssState.RUNNING)):
            return f"the engine never ran in the run {label}"
    return None


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("run", help="run a duty-cycle scenario closed loop with the ESS and without; report fuel, stops, latency")
    r.add_argument("scenario", help="scenario name in config/scenarios/ (e.g. demo-short, idle-heavy) or a TOML path")
    r.add_argument("--out", help="output directory (default out/run/<scenario>)")
    r.add_argument(
        "--trace",
        action="store_true",
        help="also write the ESS-on run's bus traffic as a candump -L log (bus.log); that run then takes 2 ms steps throughout",
    )
    r.add_argument("--duration-s", type=float, help="stop after this much simulated time (default: the whole scenario)")
    r.add_argument("--json", action="store_true", help="print the scalar figures as JSON at full precision instead of the headline table")
    r.add_argument("--no-progress", action="store_true", help="no progress on stderr (default: a bar on a terminal, a line every 5 s otherwise)")
    r.set_defaults(func=_cmd_run)

    p = sub.add_parser("start", help="engine start on the in-process closed loop (plant + supervisor over the DBC)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--method", choices=METHODS, default="proposed", help="start method (default proposed)")
    g.add_argument("--compare", action="store_true", help="run all four methods and write the comparison table and figure")
    p.add_argument("--duration-s", type=float, default=4.0, help="simulated time per start (default 4 s)")
    p.add_argument("--coolant-C", type=float, default=25.0, help="engine and ambient temperature (default 25 degC, as the paper's tests)")
    p.add_argument("--soc", type=float, default=0.85, help="initial battery state of charge (default 0.85)")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--plant-config", nargs="*", help="plant TOML files merged over config/plant.toml (e.g. a true-machine file)")
    p.add_argument("--out", default="out/start", help="output directory (default out/start)")
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr (default: a bar on a terminal, a line every 5 s otherwise)")
    p.set_defaults(func=_cmd_start)


def check_range(name: str, value: float, lo: float, hi: float) -> float:
    if not (lo <= value <= hi) or math.isnan(value):
        raise UserError(f"--{name.replace('_', '-')} = {value} outside [{lo}, {hi}]")
    return value


def check_scenarios() -> list[str]:
    """``ess config check``'s scenario part (``ess.checks`` entry point): every
    ``config/scenarios/*.toml`` loaded as ``ess run`` loads it, with its plant parameters."""
    from ess import paths
    from ess.config import ConfigError
    from plant_sim.operator import load_scenario
    from sim.scenario import scenario_plant_params

    d = paths.config_dir() / "scenarios"
    if not d.is_dir():
        raise ConfigError(f"{d}: scenario directory not found (ess run NAME looks there)")
    files = sorted(d.glob("*.toml"))
    if not files:
        raise ConfigError(f"{d}: no scenario file (*.toml)")
    for f in files:
        scenario_plant_params(load_scenario(f))
    return [str(f) for f in files]
