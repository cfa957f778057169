"""Outputs of ``ess identify``: parameter overlays, the report and the speed plots."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.params import PlantParams
from tools.identify.data import Experiment
from tools.identify.model import with_values
from tools.identify.pid import PidFit
from tools.identify.result import IdentificationResult, result_json

log = logging.getLogger(__name__)

__all__ = ["plant_overlay", "controllers_overlay", "write_outputs"]


def _fmt(v: float) -> str:
    return f"{v:.6g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.6e}"


def plant_overlay(values: dict[str, float], stage_of: dict[str, str], lumped: dict[str, list[str]] | None = None) -> str:
    """TOML overlay for config/plant.toml with the identified keys only."""
    lines = [
        "# Identified by `ess identify` (nonlinear least squares on CAN traces, Table 3 procedure).",
        "# Overlay for config/plant.toml: load_plant_params(config/plant.toml, this file).",
        "# Keys not listed keep config/plant.toml's values (set from data sheet / geometry / literature, or not determined by the tests).",
    ]
    by_sec: dict[str, list[str]] = {}
    for k in sorted(values):
        sec, name = k.split(".")
        note = ""
        if lumped and k in lumped:
            note = "; effective value, lumped with " + ", ".join(lumped[k]) + " (report.md)"
        by_sec.setdefault(sec, []).append(f"{name} = {_fmt(values[k])}  # identification: stage {stage_of.get(k, '?')}{note}")
    for sec, rows in by_sec.items():
        lines.append("")
        lines.append(f"[{sec}]")
        lines.extend(rows)
    return "\n".join(lines) + "\n"


def controllers_overlay(p: PlantParams, pid: PidFit | None, identified: Any = None) -> str:
    """TOML overlay for config/controllers.toml: the supervisor's machine model from the identified plant, and the PID.

    ``identified``: the plant keys the identification fitted (default: all
    of them), so each line says whether it carries an identified value or
    the plant default.
    """
    e, f, b = p.engine, p.friction, p.belt

    def src(*keys: str) -> str:
        if identified is None or any(k in identified for k in keys):
            return "identification"
        return "not determined by the tests: plant default"

    j1 = p.crank_inertia_kgm2
    j2 = p.alternator.rotor_inertia_kgm2 + b.alternator_pulley_inertia_kgm2
    rows = [
        "# Identified by `ess identify`: overlay for config/controllers.toml (the supervisor's own machine model).",
        "",
        "[inertia]",
        f"J1_kgm2 = {_fmt(j1)}  # {src('engine.engine_inertia_kgm2')}: JE {e.engine_inertia_kgm2:.4g} + J12 + JF + pumps",
        f"J2_kgm2 = {_fmt(j2)}  # {src('alternator.rotor_inertia_kgm2')}: JA + J21",
        "",
        "[friction]",
        f"kfr0_Nm_per_Pa = {_fmt(f.kfr0_Nm_per_Pa)}  # {src('friction.kfr0_Nm_per_Pa')}",
        f"afr1_Nm = {_fmt(f.afr1_Nm)}  # {src('friction.afr1_Nm')}",
        f"bfr1_Nm_per_degC = {_fmt(f.bfr1_Nm_per_degC)}  # not determined (one test temperature): plant default",
        f"afr2_Nm_s_per_rad = {_fmt(f.afr2_Nm_s_per_rad)}  # {src('friction.afr2_Nm_s_per_rad')}",
        f"bfr2_Nm_s_per_rad_degC = {_fmt(f.bfr2_Nm_s_per_rad_degC)}  # not determined (one test temperature): plant default",
        f"afr3_Nm_s2_per_rad2 = {_fmt(f.afr3_Nm_s2_per_rad2)}  # {src('friction.afr3_Nm_s2_per_rad2')}",
        f"bfr3_Nm_s2_per_rad2_degC = {_fmt(f.bfr3_Nm_s2_per_rad2_degC)}  # plant default",
    ]
    if pid is not None:
        rows += [
            "",
            "[pid]",
            f"kp_mg_per_rpm = {_fmt(pid.kp)}  # identification: case 3-1 fuel command",
            f"ki_mg_per_rpm_s = {_fmt(pid.ki)}  # identification: case 3-1 fuel command",
            f"kd_mg_s_per_rpm = {_fmt(pid.kd)}  # identification: case 3-1 fuel command",
        ]
    return "\n".join(rows) + "\n"


def _shift(v: float | None, max_resolution: float) -> str:
    if v is None:
        return ""
    s = f"{100 * v:+.1f} %"
    return f"**{s}**" if not abs(v) <= max_resolution else s


def _report_md(res: IdentificationResult) -> str:
    max_res = res.settings.resolution.max_resolution_frac
    spread = res.settings.lumping.nuisance_spread_frac
    L = ["# Identification report (`ess identify`)", ""]
    L.append(f"{res.elapsed_s:.1f} s, {res.evaluations} simulations, {res.workers} worker process(es).")
    L.append("")
    for st in res.stages:
        L.append(f"## Stage {st.stage.name}: {st.stage.description}")
        L.append("")
        L.append(f"Runs {', '.join(st.stage.runs)}; cost {st.cost_initial:.4g} -> {st.cost:.4g}; {st.evaluations} simulations in {st.elapsed_s:.1f} s.")
        L.append("")
        if st.estimates:
            L.append("| parameter | key | default | estimate | SE (white) | resolution | identifiable | true |")
            L.append("|---|---|---|---|---|---|---|---|")
            for e in st.estimates:
                tr = "" if e.true is None else f"{e.true:.5g} ({100 * (e.value / e.true - 1):+.1f} %)"
                ident = ("local, not carried" if e.local else "yes") if e.identifiable else "no: lumped"
                L.append(f"| {e.label} | `{e.key}` | {e.default:.5g} | {e.value:.5g} | {e.se:.2g} ({100 * e.relative_se:.2f} %) | {100 * e.resolution:.1f} % | {ident} | {tr} |")
            L.append("")
            if any(e.sensitivity for e in st.estimates):
                L.append(
                    f"Shift of each estimate when a parameter the data do not determine is moved by +-{100 * spread:.0f} % and the stage refitted (the larger shift) "
                    f"(> {100 * max_res:.0f} %: the estimate is an effective value, lumped with that parameter; it is kept in the overlay because the model needs it, "
                    "but it is not the physical value):"
                )
                L.append("")
                keys = list(dict.fromkeys(k for e in st.estimates for k in e.sensitivity))
                L.append("| | " + " | ".join(f"`{k}`" for k in keys) + " |")
                L.append("|---" * (len(keys) + 1) + "|")
                for e in st.estimates:
                    L.append(f"| {e.label} | " + " | ".join(_shift(e.sensitivity.get(k), max_res) for k in keys) + " |")
                L.append("")
            if len(st.estimates) > 1:
                L.append("Correlation of the estimates:")
                L.append("")
                L.append("| | " + " | ".join(e.label for e in st.estimates) + " |")
                L.append("|---" * (len(st.estimates) + 1) + "|")
                for i, e in enumerate(st.estimates):
                    L.append(f"| {e.label} | " + " | ".join(f"{st.correlation[i, j]:+.2f}" for j in range(len(st.estimates))) + " |")
                L.append("")
        else:
            L.append("No parameter of this stage is determined by the data.")
            L.append("")
        if st.fixed:
            L.append("Not determined by the data (fixed at the default):")
            L.append("")
            for k, why in st.fixed.items():
                L.append(f"- `{k}`: {why}")
            L.append("")
        if st.stage.structural:
            L.append("Structurally unidentifiable from these experiments (never fitted):")
            L.append("")
            for k, why in st.stage.structural:
                L.append(f"- `{k}`: {why}")
            L.append("")
    if res.pid is not None:
        p = res.pid
        L.append("## ECU PID (case 3-1 fuel command against measured speed)")
        L.append("")
        L.append(f"KP = {p.kp:.4g} mg/rpm (SE {p.se[0]:.2g}), KI = {p.ki:.4g} mg/(rpm s) (SE {p.se[1]:.2g}), KD = {p.kd:.4g} mg s/rpm (SE {p.se[2]:.2g}); "
                 f"started from Ziegler-Nichols, configured {p.configured}; fuel-command fit {p.fit_percent:.1f} % over {p.samples} samples.")
        L.append("")
    L.append("## Goodness of fit, engine speed from the key event (NRMSE fit %)")
    L.append("")
    L.append("| run | role | identified | default |")
    L.append("|---|---|---|---|")
    roles = {"1": "stage 1", "2": "stage 2", "3-1": "training", "3-2": "validation", "3-3": "validation"}
    for run, v in res.validation.items():
        L.append(f"| {run} | {roles.get(run, '')} | {v['identified']:.1f} % | {v['default']:.1f} % |")
    L.append("")
    return "\n".join(L)


def _plot(exp: Experiment, yi: np.ndarray, yd: np.ndarray, fit: dict[str, float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = exp.t_speed_s
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, exp.speed_rpm, color="k", lw=0.8, label="measured (trace)")
    ax.plot(t, yi, color="tab:blue", lw=0.8, label=f"identified model ({fit['identified']:.1f} %)")
    ax.plot(t, yd, color="tab:red", lw=0.8, ls="--", label=f"default model ({fit['default']:.1f} %)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("engine speed [rpm]")
    ax.set_title(f"test {exp.name}: measured vs simulated engine speed")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(
    res: IdentificationResult,
    exps: dict[str, Experiment],
    sims: dict[str, tuple[np.ndarray, np.ndarray]],
    out_dir: Path,
    base: PlantParams,
    controllers: tuple[Any, ...],
    plots: bool = True,
) -> list[Path]:
    """Write the overlays, the report and the plots; return the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stage_of = {}
    lumped: dict[str, list[str]] = {}
    for st in res.stages:
        for k in st.values():
            stage_of[k] = st.stage.name
        for e in st.estimates:
            if not e.identifiable:
                lumped[e.key] = sorted(e.lumped_with) or ["(resolution)"]
    files = []
    f = out / "identified_plant.toml"
    f.write_text(plant_overlay(res.values, stage_of, lumped))
    files.append(f)
    f = out / "identified_controllers.toml"
    f.write_text(controllers_overlay(with_values(base, res.values), res.pid, set(res.values)))
    files.append(f)
    f = out / "report.md"
    f.write_text(_report_md(res))
    files.append(f)
    f = out / "report.json"
    f.write_text(json.dumps(result_json(res), indent=2, default=float) + "\n")
    files.append(f)
    if plots:
        for run, (yi, yd) in sims.items():
            f = out / f"speed_{run}.png"
            _plot(exps[run], yi, yd, res.validation[run], f)
            files.append(f)
    return files
