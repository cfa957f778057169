"""Compare engine starts: metric table (Markdown + JSON) and a Figure-14-style PNG.

Input: one :class:`sim.metrics.StartSeries` per method (``ess start --compare`` runs each
method on the closed loop, :func:`sim.cli.run_start`).  :func:`write_comparison` writes
``<stem>.md``, ``.json`` and ``.png``; the metric definitions are in :mod:`sim.metrics`.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path

import numpy as np

from sim.metrics import MetricSettings, StartMetrics, StartSeries, compute_metrics, load_metric_settings

__all__ = ["COLUMNS", "metrics_table", "start_marks", "write_comparison", "plot_comparison"]

log = logging.getLogger(__name__)

# (field, header, format)
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("time_to_band_s", "to band [s]", "{:.3f}"),
    ("time_to_stable_s", "to stable idle [s]", "{:.3f}"),
    ("overshoot_percent", "overshoot [%]", "{:.2f}"),
    ("ripple_rpm", "ripple p-p [rpm]", "{:.1f}"),
    ("ripple_after_band_rpm", "ripple after band entry p-p [rpm]", "{:.1f}"),
    ("peak_jerk_rad_s3", "peak jerk [rad/s^3]", "{:.0f}"),
    ("starter_energy_J", "starter energy [J]", "{:.0f}"),
    ("peak_current_A", "peak current [A]", "{:.0f}"),
    ("min_battery_voltage_V", "min battery [V]", "{:.2f}"),
    ("fuel_mg", "fuel to stable idle [mg]", "{:.1f}"),
    ("fuel_horizon_mg", "fuel in 3 s [mg]", "{:.1f}"),
)


def _fmt(v: float, fmt: str) -> str:
    return "n/a" if not math.isfinite(v) else fmt.format(v)


def metrics_table(metrics: Mapping[str, StartMetrics]) -> str:
    """Markdown table, one row per method."""
    head = "| method | " + " | ".join(h for _, h, _ in COLUMNS) + " |"
    sep = "|---|" + "---:|" * len(COLUMNS)
    rows = [f"| {name} | " + " | ".join(_fmt(getattr(m, f), fmt) for f, _, fmt in COLUMNS) + " |" for name, m in metrics.items()]
    return "\n".join([head, sep, *rows]) + "\n"


def start_marks(series: Mapping[str, StartSeries], metrics: Mapping[str, StartMetrics]) -> dict[str, dict[str, float]]:
    """Per method, the instants marked in the figures, from the start request [s]: ``band entry``
    (the metric ``time_to_band_s``) and ``handover`` (the start manager hands over to combustion)."""
    return {
        name: {
            "band entry": metrics[name].time_to_band_s,
            "handover": s.t_handover_s - s.t_request_s if math.isfinite(s.t_handover_s) else math.nan,
        }
        for name, s in series.items()
    }


def plot_comparison(
    series: Mapping[str, StartSeries],
    path: Path,
    settings: MetricSettings | None = None,
    conditions: str = "",
    metrics: Mapping[str, StartMetrics] | None = None,
) -> None:
    """Figure 14 of the paper: speed, starter torque, starter current, battery voltage, fuel;
    the speed band of ``settings`` (default :func:`sim.metrics.load_metric_settings`) shaded, each
    method's band entry (diamond) and handover to combustion (cross) marked on its speed curve,
    ``conditions`` (e.g. ``"coolant 25 degC, SoC 0.85"``) in the title, the legend outside the plots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    c = settings or load_metric_settings()
    if metrics is None:
        metrics = {name: compute_metrics(s, c) for name, s in series.items()}
    marks = start_marks(series, metrics)
    fig, axes = plt.subplots(5, 1, figsize=(9.5, 12.0), sharex=True)
    panels = (
        ("engine_speed_rpm", "engine speed [rpm]"),
        ("starter_torque_Nm", "starter torque [N m]"),
        ("starter_current_A", "starter current [A]"),
        ("battery_voltage_V", "battery voltage [V]"),
        ("fuel_mg_per_stroke", "fuel [mg/stroke]"),
    )
    styles = ("-", "--", "-.", ":")
    handles = []
    for k, (name, s) in enumerate(series.items()):
        t = s.t_s - s.t_request_s
        colour = f"C{k}"
        for ax, (field, _) in zip(axes, panels):
            ax.plot(t, getattr(s, field), lw=1.1, color=colour, ls=styles[k % len(styles)])
        handles.append(Line2D([], [], color=colour, ls=styles[k % len(styles)], lw=1.5, label=name))
        for label, marker in (("band entry", "D"), ("handover", "X")):
            tm = marks[name][label]
            if math.isfinite(tm):
                y = float(np.interp(tm, t, s.engine_speed_rpm))
                axes[0].plot([tm], [y], marker=marker, color=colour, ms=7, mec="k", mew=0.6, ls="none", zorder=5)
    target_rpm, band_fraction = c.target_rpm, c.band_fraction
    lo, hi = target_rpm * (1 - band_fraction), target_rpm * (1 + band_fraction)
    axes[0].axhspan(lo, hi, color="0.85", zorder=0)
    handles += [
        Patch(color="0.85", label=f"idle band {target_rpm:.0f} rpm +/- {band_fraction * 100:.0f} %"),
        Line2D([], [], marker="D", color="0.4", mec="k", ls="none", label="band entry"),
        Line2D([], [], marker="X", color="0.4", mec="k", ls="none", label="handover to combustion"),
    ]
    for ax, (_, label) in zip(axes, panels):
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3)
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.955), ncol=4, fontsize=9, frameon=False)
    axes[-1].set_xlabel("time from start request [s]")
    title = "Engine start comparison (cf. Dinh et al. 2017, Figure 14)"
    fig.suptitle(title + (f"\n{conditions}" if conditions else ""), y=0.995)
    fig.tight_layout(rect=(0, 0, 1, 0.935))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_comparison(
    series: Mapping[str, StartSeries],
    out_dir: Path,
    stem: str = "start_compare",
    settings: MetricSettings | None = None,
    conditions: str = "",
    html: bool = False,
) -> dict[str, StartMetrics]:
    """Compute the metrics of every series; write ``<stem>.md``, ``<stem>.json``, ``<stem>.png``
    and (``html``) the single-file interactive ``<stem>.html``.  ``conditions`` go into the titles
    and under the table."""
    out_dir.mkdir(parents=True, exist_ok=True)
    c = settings or load_metric_settings()
    metrics = {name: compute_metrics(s, c) for name, s in series.items()}
    table = metrics_table(metrics)
    (out_dir / f"{stem}.md").write_text(table + (f"\nConditions: {conditions}.\n" if conditions else ""))
    payload = {name: {k: (v if math.isfinite(v) else None) for k, v in asdict(m).items()} for name, m in metrics.items()}
    (out_dir / f"{stem}.json").write_text(json.dumps(payload, indent=2) + "\n")
    plot_comparison(series, out_dir / f"{stem}.png", c, conditions, metrics)
    if html:
        from sim.html import compare_html

        band = (c.target_rpm * (1 - c.band_fraction), c.target_rpm * (1 + c.band_fraction))
        title = "Engine start comparison" + (f": {conditions}" if conditions else "")
        (out_dir / f"{stem}.html").write_text(compare_html(series, table, title, band, start_marks(series, metrics)))
    return metrics
