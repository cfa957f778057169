"""Single-file HTML reports with interactive plots (Plotly, its JavaScript inlined): ``report.html``
of ``ess run`` and ``start_compare.html`` of ``ess start --compare``.

The page needs no network to open: the plotting library is written into the file once, the data
is decimated to a few thousand points per curve, and every table is plain HTML.  A report to hand
to a colleague: zoom, hover for values, hide curves by clicking the legend.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sim.words import STATE_COLOURS, spans
from supervisor.codes import EssState, InhibitReason

__all__ = ["scenario_html", "compare_html", "page"]

#: points per curve at most (a 1-hour run at 2 ms is 1.8 M samples)
MAX_POINTS = 6000

_CSS = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1200px; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.2em 0; }
td, th { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
td:first-child, th:first-child { text-align: left; }
pre { background: #f6f6f6; padding: 0.6em; overflow-x: auto; font-size: 85%; max-height: 30em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.5em; }
"""


def _idx(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    return np.arange(0, n, max(1, math.ceil(n / max_points)))


def _col(s: Mapping[str, np.ndarray], key: str, idx: np.ndarray) -> list[float]:
    return [None if not math.isfinite(v) else round(float(v), 6) for v in np.asarray(s[key], dtype=float)[idx]]  # type: ignore[misc]


def _table(rows: Sequence[Sequence[Any]], head: Sequence[str]) -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def md_table_html(md: str) -> str:
    """A Markdown pipe table (the ``start_compare.md`` table) as an HTML table."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in md.splitlines() if line.strip().startswith("|")]
    rows = [r for r in rows if not all(set(c) <= set("-:") for c in r)]
    if not rows:
        return f"<pre>{html.escape(md)}</pre>"
    return _table(rows[1:], rows[0])


def page(title: str, parts: Sequence[str], figures: Sequence[Any]) -> str:
    """A whole HTML document: ``parts`` (HTML), then the figures; plotly.js inlined once."""
    divs = []
    for k, fig in enumerate(figures):
        divs.append(fig.to_html(full_html=False, include_plotlyjs=(k == 0), config={"displaylogo": False, "responsive": True}, div_id=f"fig{k}"))
    return (
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>" + "".join(parts) + "".join(divs) + "</body></html>\n"
    )


def scenario_html(
    metrics: Mapping[str, Any],
    on: Mapping[str, np.ndarray],
    off: Mapping[str, np.ndarray],
    title: str,
    md: str,
    decisions: Sequence[tuple[float, str]],
    headline: Sequence[tuple[str, str, str]],
) -> str:
    """``report.html`` of a scenario run (ESS on vs off): the headline rows, the report text, the
    decisions, the time series and the inhibit reasons."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    io, jf = _idx(len(on["t_s"])), _idx(len(off["t_s"]))
    t_on, t_off = _col(on, "t_s", io), _col(off, "t_s", jf)
    fig = make_subplots(
        rows=6, cols=1, shared_xaxes=True, vertical_spacing=0.025, row_heights=[3, 0.6, 1.5, 2, 2, 1.5],
        subplot_titles=("engine speed [rpm]", "ESS state", "operator", "state of charge [-]", "battery voltage [V]", "fuel used [L]"),
    )
    fig.add_trace(go.Scatter(x=t_off, y=_col(off, "engine_speed_rpm", jf), name="speed, ESS off", line={"color": "#999", "width": 1}), 1, 1)
    fig.add_trace(go.Scatter(x=t_on, y=_col(on, "engine_speed_rpm", io), name="speed, ESS on", line={"color": "#1f77b4", "width": 1}), 1, 1)
    state = np.asarray(on["ess_state"]).astype(int)
    names = [EssState(int(c)).name if int(c) in EssState._value2member_map_ else str(int(c)) for c in state[io]]
    fig.add_trace(go.Scatter(x=t_on, y=[0.5] * len(io), text=names, mode="markers", marker={"size": 1, "opacity": 0}, name="ESS state", hovertemplate="%{text}<extra></extra>", showlegend=False), 2, 1)
    for c in sorted(set(state.tolist())):  # legend entries of the state colours
        label = EssState(c).name if c in EssState._value2member_map_ else str(c)
        fig.add_trace(go.Scatter(x=[None], y=[None], mode="markers", marker={"size": 10, "color": STATE_COLOURS.get(c, "white"), "symbol": "square"}, name=f"state {label}"), 2, 1)
    for a, b, c in spans(np.asarray(on["t_s"], dtype=float), state):
        fig.add_vrect(x0=a, x1=b, fillcolor=STATE_COLOURS.get(c, "white"), line_width=0, layer="below", row=2, col=1)
    if "lock_lever_engaged" in on:
        fig.add_trace(go.Scatter(x=t_on, y=_col(on, "lock_lever_engaged", io), name="lock lever engaged", line={"shape": "hv", "color": "purple"}, fill="tozeroy", opacity=0.4), 3, 1)
    fig.add_trace(go.Scatter(x=t_on, y=_col(on, "operator_input", io), name="operator wants the engine", line={"shape": "hv", "color": "black", "width": 1}), 3, 1)
    if "hydraulic_demand" in on:
        fig.add_trace(go.Scatter(x=t_on, y=_col(on, "hydraulic_demand", io), name="hydraulic demand", line={"color": "orange", "width": 1}), 3, 1)
    fig.add_trace(go.Scatter(x=t_off, y=_col(off, "soc_frac", jf), name="SoC true, ESS off", line={"color": "#999"}), 4, 1)
    fig.add_trace(go.Scatter(x=t_on, y=_col(on, "soc_frac", io), name="SoC true, ESS on", line={"color": "green"}), 4, 1)
    if "soc_estimate" in on:
        fig.add_trace(go.Scatter(x=t_on, y=_col(on, "soc_estimate", io), name="SoC estimate, ESS on", line={"color": "darkgreen", "dash": "dash"}), 4, 1)
    fig.add_trace(go.Scatter(x=t_off, y=_col(off, "battery_voltage_V", jf), name="battery, ESS off", line={"color": "#999", "width": 1}), 5, 1)
    fig.add_trace(go.Scatter(x=t_on, y=_col(on, "battery_voltage_V", io), name="battery, ESS on", line={"color": "crimson", "width": 1}), 5, 1)
    fig.add_trace(go.Scatter(x=t_off, y=_col(off, "fuel_used_L", jf), name="fuel, ESS off", line={"color": "#999"}), 6, 1)
    fig.add_trace(go.Scatter(x=t_on, y=_col(on, "fuel_used_L", io), name="fuel, ESS on", line={"color": "#1f77b4"}), 6, 1)
    fig.update_yaxes(showticklabels=False, row=2, col=1)
    fig.update_xaxes(title_text="time [s]", row=6, col=1)
    fig.update_layout(height=1200, title_text=f"{title}: ESS on vs off", hovermode="x unified", legend={"font": {"size": 10}})

    bits = [b for b in InhibitReason if b.name != "NONE"]
    inh = np.asarray(on["inhibit"]).astype(np.int64)[io]
    z = [[1 if v & int(b) else None for v in inh] for b in bits]
    heat = go.Figure(go.Heatmap(x=t_on, y=[b.name for b in bits], z=z, colorscale=[[0, "black"], [1, "black"]], showscale=False, hovertemplate="%{y} set at %{x} s<extra></extra>"))
    for a, b, c in spans(np.asarray(on["t_s"], dtype=float), state):
        if c not in (int(EssState.RUNNING), int(EssState.IDLE_COUNTDOWN)):
            heat.add_vrect(x0=a, x1=b, fillcolor=STATE_COLOURS.get(c, "white"), opacity=0.45, line_width=0, layer="below")
    heat.update_layout(height=520, title_text="stop inhibit reasons (black = set; shaded = the ESS state while the engine is not running)", xaxis_title="time [s]", plot_bgcolor="white")

    head = _table(headline, ("", "ESS on", "ESS off"))
    dec = "\n".join(f"{t:9.3f} s  {e}" for t, e in decisions) or "(no decision)"
    parts = [
        "<h2>Headline</h2>", head,
        "<h2>Report</h2>", f"<pre>{html.escape(md)}</pre>",
        f"<h2>ESS decisions ({len(decisions)})</h2>", f"<pre>{html.escape(dec)}</pre>",
        "<h2>Time series</h2>",
    ]
    return page(f"ess run {title}", parts, [fig, heat])


def compare_html(series: Mapping[str, Any], table_md: str, title: str, band: tuple[float, float], marks: Mapping[str, Mapping[str, float]]) -> str:
    """``start_compare.html``: the start methods side by side (:class:`sim.metrics.StartSeries` each)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    panels = (
        ("engine_speed_rpm", "engine speed [rpm]"),
        ("starter_torque_Nm", "starter torque [N m]"),
        ("starter_current_A", "starter current [A]"),
        ("battery_voltage_V", "battery voltage [V]"),
        ("fuel_mg_per_stroke", "fuel [mg/stroke]"),
    )
    fig = make_subplots(rows=len(panels), cols=1, shared_xaxes=True, vertical_spacing=0.03, subplot_titles=[p[1] for p in panels])
    colours = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
    for k, (name, s) in enumerate(series.items()):
        idx = _idx(len(s.t_s))
        t = [round(float(v), 6) for v in (np.asarray(s.t_s) - s.t_request_s)[idx]]
        for r, (field, _) in enumerate(panels, start=1):
            y = np.asarray(getattr(s, field), dtype=float)[idx]
            fig.add_trace(go.Scatter(x=t, y=[round(float(v), 4) for v in y], name=name, legendgroup=name, showlegend=r == 1, line={"color": colours[k % len(colours)], "width": 1.3}), r, 1)
        for label, tm in marks.get(name, {}).items():
            if math.isfinite(tm):
                fig.add_vline(x=tm, line={"color": colours[k % len(colours)], "dash": "dot", "width": 1}, row=1, col=1)
                fig.add_trace(go.Scatter(x=[tm], y=[band[0]], mode="markers", marker={"color": colours[k % len(colours)], "size": 9, "symbol": "diamond" if label == "band entry" else "x"}, name=f"{name}: {label}", legendgroup=name, showlegend=False, hovertemplate=f"{name} {label} %{{x:.3f}} s<extra></extra>"), 1, 1)
    fig.add_hrect(y0=band[0], y1=band[1], fillcolor="lightgrey", opacity=0.5, line_width=0, layer="below", row=1, col=1)
    fig.update_xaxes(title_text="time from start request [s]", row=len(panels), col=1)
    fig.update_layout(height=1300, title_text=title, hovermode="x unified")
    return page(title, ["<h2>Figures</h2>", md_table_html(table_md)], [fig])
