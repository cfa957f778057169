"""``ess plant``: run the plant offline (``ess plant run``); a bus-process subcommand comes later."""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

from ess import paths
from ess.errors import UserError
from plant_sim.params import PlantParams, load_plant_params
from plant_sim.scenarios import CASES, COLUMNS, RunResult, run_case

log = logging.getLogger(__name__)

__all__ = ["register", "write_outputs", "plot_result", "plot_p_theta", "active_window_s"]


def _parse_set(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep:
            raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. battery.parallel_count=2")
        value: Any
        low = raw.strip().lower()
        if low in ("true", "false"):
            value = low == "true"
        else:
            try:
                value = int(raw)
            except ValueError:
                try:
                    value = float(raw)
                except ValueError:
                    value = raw
        out[key.strip()] = value
    return out


def load_params_from_args(config: list[str] | None, sets: list[str] | None) -> PlantParams:
    """The default config/plant.toml with ``--config`` files merged over it and ``--set`` overrides."""
    files = [paths.config_file("plant"), *[Path(c) for c in (config or [])]]
    return load_plant_params(*files, overrides=_parse_set(sets) or None)


def active_window_s(t: Any, speed_rpm: Any, margin_s: float = 0.5) -> tuple[float, float]:
    """The stretch of a run where something happens: from the start to ``margin_s`` after the
    speed last left +/- 5 % of its final value (the whole run when it never settles)."""
    import numpy as np

    t, n = np.asarray(t, dtype=float), np.asarray(speed_rpm, dtype=float)
    final = float(np.mean(n[-max(1, len(n) // 20) :]))
    tol = max(0.05 * abs(final), 20.0)
    away = np.flatnonzero(np.abs(n - final) > tol)
    end = float(t[away[-1]]) + margin_s if away.size else float(t[-1])
    return float(t[0]), min(float(t[-1]), end)


def plot_result(result: RunResult, path: Path) -> None:
    """PNG of speed, starter current, battery voltage and cylinder pressures (matplotlib, Agg),
    zoomed on the stretch where something happens (:func:`active_window_s`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.column("t_s")
    t0, t1 = active_window_s(t, result.column("engine_speed_rpm"))
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    axes[0].plot(t, result.column("engine_speed_rpm"), label="true")
    axes[0].plot(t, result.column("engine_speed_sensor_rpm"), lw=0.6, alpha=0.7, label="60-2 sensor")
    axes[0].set_ylabel("engine speed [rpm]")
    axes[0].legend(loc="lower right")
    axes[1].plot(t, result.column("starter_current_A"))
    axes[1].set_ylabel("starter current [A]")
    axes[2].plot(t, result.column("battery_voltage_V"))
    axes[2].set_ylabel("battery voltage [V]")
    for k in range(1, 5):
        axes[3].plot(t, result.column(f"p_cyl{k}_bar"), lw=0.6, label=f"cyl {k}")
    axes[3].set_ylabel("cylinder pressure [bar]")
    axes[3].set_xlabel("time [s]")
    axes[3].legend(loc="upper right", ncol=4, fontsize=8)
    axes[3].set_xlim(t0, t1)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    shown = f"{t0:.1f}-{t1:.1f} s of {float(t[-1]):.0f} s (the rest is steady; all of it in the CSV)" if t1 < float(t[-1]) - 1e-9 else ""
    fig.suptitle(f"ess plant run --case {result.case}" + (f"\n{shown}" if shown else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_p_theta(result: RunResult, path: Path, cycles: int = 10) -> bool:
    """Cylinder 1 pressure over crank angle (0 = its compression TDC, -360..360 deg), one curve per
    engine cycle for the first ``cycles`` cycles after the crank angle is known, coloured by time:
    compression-only humps while cranking, then the fired cycles.  False (no file) when the run has
    no crank angle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    t = np.asarray(result.column("t_s"), dtype=float)
    a = np.asarray(result.column("crank_angle_deg"), dtype=float)
    p = np.asarray(result.column("p_cyl1_bar"), dtype=float)
    ok = np.isfinite(a) & np.isfinite(p)
    if ok.sum() < 10:
        return False
    theta = np.where(a > 360.0, a - 720.0, a)  # -360..360 about the compression TDC
    # a new cycle where theta wraps from near +360 to near -360
    idx = np.flatnonzero(ok)
    th = theta[idx]
    wraps = np.flatnonzero(np.diff(th) < -360.0) + 1
    bounds = [0, *wraps.tolist(), len(idx)]
    segs = [(idx[b0:b1]) for b0, b1 in zip(bounds[:-1], bounds[1:]) if b1 - b0 >= 3][:cycles]
    if not segs:
        return False
    fig, ax = plt.subplots(figsize=(9, 5.5))
    cmap = plt.get_cmap("viridis")
    inj = np.asarray(result.column("injection_enable"), dtype=float)
    for k, seg in enumerate(segs):
        fired = bool(inj[seg[int(np.argmin(np.abs(theta[seg])))]] > 0)  # fuel on at its TDC
        ax.plot(theta[seg], p[seg], color=cmap(k / max(1, len(segs) - 1)), lw=1.2, ls="-" if fired else "--",
                label=f"{t[seg[0]]:.2f}-{t[seg[-1]]:.2f} s" + (" (fuel on)" if fired else " (no fuel)"))
    ax.axvline(0.0, color="k", lw=0.5)
    ax.annotate("compression TDC", xy=(0, ax.get_ylim()[1] * 0.97), fontsize=8, ha="left")
    ax.set_xlim(-360, 360)
    ax.set_xticks(range(-360, 361, 90))
    ax.set_xlabel("crank angle, cylinder 1 [deg] (0 = compression TDC)")
    ax.set_ylabel("cylinder 1 pressure [bar]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", title="engine cycle", title_fontsize=8)
    ax.set_title(f"ess plant run --case {result.case}: pressure over crank angle, the first {len(segs)} cycles (one sample per 2 ms step)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_outputs(result: RunResult, out_dir: Path) -> dict[str, str]:
    """Write ``<case>.csv``, ``<case>.png`` and ``summary.json`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / f"{result.case}.csv"
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for row in result.data:
            w.writerow(["" if (isinstance(v, float) and math.isnan(v)) else f"{v:.6g}" for v in row])
    png_path = out_dir / f"{result.case}.png"
    plot_result(result, png_path)
    pt_path = out_dir / f"{result.case}-p-theta.png"
    extra = {"p_theta_png": str(pt_path)} if plot_p_theta(result, pt_path) else {}
    summary_path = out_dir / "summary.json"
    summary_path.write_text(json.dumps(result.summary, indent=2) + "\n")
    return {"csv": str(csv_path), "png": str(png_path), **extra, "summary": str(summary_path)}


def _run(args: argparse.Namespace) -> int:
    params = load_params_from_args(args.config, args.set)
    if args.duration_s is not None and not args.duration_s > 0:
        raise UserError("--duration-s must be positive")
    result = run_case(args.case, params, duration_s=args.duration_s, torque_Nm=args.torque_Nm, seed=args.seed)
    out_dir = Path(args.out) if args.out else Path("out") / "plant" / args.case
    files = write_outputs(result, out_dir)
    print(json.dumps({"case": args.case, **result.summary, "files": files}, indent=2))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ess plant`` and its subcommands."""
    from plant_sim import process

    p = sub.add_parser(
        "plant",
        help="the powertrain plant simulator (paper Model 1): the CAN bus process, or `ess plant run` offline",
        description="Without ACTION: the plant as a long-running process on a CAN bus (lockstep or real time). "
        "`ess plant run`: an open-loop run without the bus.",
    )
    process.add_arguments(p)
    p.set_defaults(func=process.main)
    psub = p.add_subparsers(dest="plant_command", metavar="ACTION")
    psub.required = False
    r = psub.add_parser("run", help="open-loop run without the bus: key-start, crank or rundown; writes CSV + PNG")
    r.add_argument("--case", required=True, choices=CASES)
    r.add_argument("--torque-Nm", type=float, default=None, help="ESS motor torque for --case crank (default openloop.crank_torque_Nm)")
    r.add_argument("--duration-s", type=float, default=None, help="simulated time (default key-start 15, crank 3, rundown 6)")
    r.add_argument("--out", default=None, help="output directory (default out/plant/<case>)")
    r.add_argument(
        "--config", nargs="*", default=None, metavar="FILE", help="TOML files merged over config/plant.toml (later wins)"
    )
    r.add_argument("--set", action="append", default=None, metavar="KEY=VALUE", help="override, e.g. battery.parallel_count=2")
    r.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    r.set_defaults(func=_run)
