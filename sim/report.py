"""Metrics, Markdown report and plots of one scenario run with the ESS and one without.

Pure functions over two recorded time series (the ``ess run SCENARIO`` runner is
the caller).  A *series* is a dict of equal-length 1-D numpy arrays sampled at
increasing times:

===================  =======================================================================
key                  meaning
===================  =======================================================================
t_s                  time (s), strictly increasing
engine_speed_rpm     plant engine speed (rpm)
ess_state            :class:`supervisor.codes.EssState` code of the step
inhibit              :class:`supervisor.codes.InhibitReason` bits of the step
restart_reason       :class:`supervisor.codes.RestartReason` code of the step
fuel_used_L          cumulative fuel used since the start (litres, plant truth)
soc_frac             battery state of charge (plant truth, 0-1)
battery_voltage_V    battery terminal voltage (V)
starter_current_A    starter motor current drawn from the battery (A)
operator_input       bool: the operator asks for the engine (the scenario's ``work_requested``)
===================  =======================================================================

Optional: ``starter_power_W`` (else ``battery_voltage_V * starter_current_A``) and
``hydraulic_power_W`` (pump power delivered; gives the work done, so a fuel saving
bought by lost work can be seen).

Every time integral is a left Riemann sum: sample ``i`` holds over
``[t_i, t_(i+1))``; the last sample carries no time.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sim.words import STATE_COLOURS
from sim.words import spans as _spans
from supervisor.codes import EssState, InhibitReason, RestartReason

log = logging.getLogger(__name__)

__all__ = [
    "REQUIRED_KEYS",
    "check_series",
    "run_metrics",
    "restart_latencies_s",
    "compare_metrics",
    "stop_accounts",
    "headline_rows",
    "headline_table",
    "people",
    "write_decision_log",
    "write_report",
]

REQUIRED_KEYS: tuple[str, ...] = (
    "t_s",
    "engine_speed_rpm",
    "ess_state",
    "inhibit",
    "restart_reason",
    "fuel_used_L",
    "soc_frac",
    "battery_voltage_V",
    "starter_current_A",
    "operator_input",
)

#: the engine counts as off at or below this speed (rpm)
ENGINE_OFF_SPEED_RPM = 30.0
#: the starter counts as on above this current (A): well above the solenoid hold current
STARTER_ON_CURRENT_A = 5.0

_RUNNING = (int(EssState.RUNNING), int(EssState.IDLE_COUNTDOWN))
_NOT_READY = (
    int(EssState.STOPPING),
    int(EssState.STOPPED),
    int(EssState.CRANKING),
    int(EssState.HANDOVER),
    int(EssState.START_FAILED),
)
_BITS = [b for b in InhibitReason if b.name != "NONE"]

Series = Mapping[str, np.ndarray]


def check_series(s: Series, name: str = "series") -> None:
    """Raise ``ValueError`` unless ``s`` has every required key, equal lengths and increasing time."""
    missing = [k for k in REQUIRED_KEYS if k not in s]
    if missing:
        raise ValueError(f"{name}: missing keys {', '.join(missing)}")
    n = len(s["t_s"])
    if n < 2:
        raise ValueError(f"{name}: needs at least 2 samples")
    for k, v in s.items():
        if len(v) != n:
            raise ValueError(f"{name}: {k} has {len(v)} samples, t_s has {n}")
    if not np.all(np.diff(np.asarray(s["t_s"], dtype=float)) > 0):
        raise ValueError(f"{name}: t_s must be strictly increasing")


def _dt(t: np.ndarray) -> np.ndarray:
    """Left-Riemann weights: ``dt[i] = t[i+1] - t[i]``, 0 for the last sample."""
    return np.append(np.diff(t), 0.0)


def _entries(state: np.ndarray, code: int) -> np.ndarray:
    """Indices where the state becomes ``code`` (not counting a run that starts at sample 0)."""
    is_c = state == code
    return np.flatnonzero(is_c[1:] & ~is_c[:-1]) + 1


def _restart_indices(state: np.ndarray) -> np.ndarray:
    """Samples where the engine becomes ready (enters RUNNING) after an ESS stop.

    After each entry into STOPPING, the next entry into RUNNING is a restart,
    unless the state passed through KEY_OFF in between (the driver switched off).
    """
    out = []
    stopped = False
    prev = int(state[0])
    for i in range(1, len(state)):
        cur = int(state[i])
        if cur != prev:
            if cur == EssState.STOPPING:
                stopped = True
            elif cur == EssState.KEY_OFF:
                stopped = False
            elif cur == EssState.RUNNING and stopped:
                out.append(i)
                stopped = False
        prev = cur
    return np.asarray(out, dtype=int)


def restart_latencies_s(s: Series) -> tuple[np.ndarray, int]:
    """Restart latency from operator input to engine ready, one value per operator-initiated restart.

    A *request* is a rising edge of ``operator_input & (ess_state in STOPPING, STOPPED,
    CRANKING, HANDOVER, START_FAILED)``: the operator asks for the engine while the
    ESS has it off or is bringing it back.  Its latency is ``t(ready) - t(request)``
    with *ready* the first later sample whose state is RUNNING.  Requests that never
    see the engine ready are not in the array; their number is returned second.

    Returns
    -------
    latencies_s, unfinished
    """
    t = np.asarray(s["t_s"], dtype=float)
    state = np.asarray(s["ess_state"]).astype(int)
    waiting = np.asarray(s["operator_input"]).astype(bool) & np.isin(state, _NOT_READY)
    starts = np.flatnonzero(waiting & ~np.append(False, waiting[:-1]))
    running = np.flatnonzero(state == EssState.RUNNING)
    lat, unfinished = [], 0
    for i in starts:
        j = np.searchsorted(running, i)
        if j >= len(running):
            unfinished += 1
            continue
        lat.append(t[running[j]] - t[i])
    return np.asarray(lat, dtype=float), unfinished


def run_metrics(s: Series) -> dict[str, Any]:
    """Metrics of one run.

    ``duration_s``
        ``t[-1] - t[0]``.
    ``key_on_s``
        Time with ``ess_state != KEY_OFF``.
    ``stops``
        Entries into STOPPING (each ESS fuel cut).
    ``restarts``
        Entries into RUNNING after an ESS stop (see :func:`_restart_indices`);
        ``restart_reasons`` counts them by the ``restart_reason`` at that sample.
    ``engine_off_share``
        Time with key on and ``engine_speed_rpm <= 30`` divided by ``key_on_s``.
    ``fuel_L``
        ``fuel_used_L[-1] - fuel_used_L[0]``.
    ``soc_min``, ``battery_voltage_min_V``
        Minima over the run.
    ``starter_on_time_s``
        Time with ``starter_current_A > 5 A``.
    ``starter_energy_kJ``
        Integral of the positive starter electrical power (``starter_power_W``, or
        ``battery_voltage_V * starter_current_A``), kJ.
    ``restart_latency_p50_s``, ``restart_latency_max_s``, ``restart_latency_n``, ``restart_requests_unfinished``
        From :func:`restart_latencies_s` (``None`` when there is no restart).
    ``inhibit_share``
        Per inhibit bit: time with the bit set divided by the time in RUNNING or
        IDLE_COUNTDOWN (the states where a stop is being decided).
    ``hydraulic_work_kJ``
        Integral of ``hydraulic_power_W`` when given (else absent).
    """
    t = np.asarray(s["t_s"], dtype=float)
    dt = _dt(t)
    state = np.asarray(s["ess_state"]).astype(int)
    speed = np.asarray(s["engine_speed_rpm"], dtype=float)
    key_on = state != EssState.KEY_OFF
    key_on_s = float(np.sum(dt[key_on]))
    off = key_on & (speed <= ENGINE_OFF_SPEED_RPM)
    current = np.asarray(s["starter_current_A"], dtype=float)
    if "starter_power_W" in s:
        power = np.asarray(s["starter_power_W"], dtype=float)
    else:
        power = np.asarray(s["battery_voltage_V"], dtype=float) * current
    restarts = _restart_indices(state)
    reasons: dict[str, int] = {}
    rr = np.asarray(s["restart_reason"]).astype(int)
    for i in restarts:
        name = RestartReason(int(rr[i])).name
        reasons[name] = reasons.get(name, 0) + 1
    lat, unfinished = restart_latencies_s(s)
    deciding = np.isin(state, _RUNNING)
    t_deciding = float(np.sum(dt[deciding]))
    inh = np.asarray(s["inhibit"]).astype(np.int64)
    share = {}
    for b in _BITS:
        on = ((inh & int(b)) != 0) & deciding
        share[b.name] = float(np.sum(dt[on]) / t_deciding) if t_deciding > 0 else 0.0
    m: dict[str, Any] = {
        "duration_s": float(t[-1] - t[0]),
        "key_on_s": key_on_s,
        "stops": int(len(_entries(state, int(EssState.STOPPING)))),
        "restarts": int(len(restarts)),
        "restart_reasons": reasons,
        "engine_off_share": float(np.sum(dt[off]) / key_on_s) if key_on_s > 0 else 0.0,
        "fuel_L": float(s["fuel_used_L"][-1] - s["fuel_used_L"][0]),
        "soc_min": float(np.min(s["soc_frac"])),
        "battery_voltage_min_V": float(np.min(s["battery_voltage_V"])),
        "starter_on_time_s": float(np.sum(dt[current > STARTER_ON_CURRENT_A])),
        "starter_energy_kJ": float(np.sum(np.clip(power, 0.0, None) * dt) / 1e3),
        "restart_latency_p50_s": float(np.median(lat)) if len(lat) else None,
        "restart_latency_max_s": float(np.max(lat)) if len(lat) else None,
        "restart_latency_n": int(len(lat)),
        "restart_requests_unfinished": int(unfinished),
        "inhibit_share": share,
    }
    if "hydraulic_power_W" in s:
        m["hydraulic_work_kJ"] = float(np.sum(np.asarray(s["hydraulic_power_W"], dtype=float) * dt) / 1e3)
    return m


def compare_metrics(on: Series, off: Series, scenario: str = "") -> dict[str, Any]:
    """Metrics of the ESS run, the ESS-disabled run, and the fuel comparison.

    ``fuel_saved_L = fuel_L(off) - fuel_L(on)``; ``fuel_saved_pct = 100 * fuel_saved_L / fuel_L(off)``
    (``None`` when the ESS-off run used no fuel).  ``hydraulic_work_deficit_pct`` (when
    both runs carry ``hydraulic_power_W``): the work the ESS run did not do, in % of the
    ESS-off run's work - the operator waits for the engine at each restart.
    """
    check_series(on, "ESS on")
    check_series(off, "ESS off")
    m_on, m_off = run_metrics(on), run_metrics(off)
    saved = m_off["fuel_L"] - m_on["fuel_L"]
    cmp: dict[str, Any] = {
        "fuel_with_ess_L": m_on["fuel_L"],
        "fuel_without_ess_L": m_off["fuel_L"],
        "fuel_saved_L": saved,
        "fuel_saved_pct": 100.0 * saved / m_off["fuel_L"] if m_off["fuel_L"] > 0 else None,
    }
    if "hydraulic_work_kJ" in m_on and "hydraulic_work_kJ" in m_off and m_off["hydraulic_work_kJ"] > 0:
        cmp["hydraulic_work_deficit_pct"] = 100.0 * (m_off["hydraulic_work_kJ"] - m_on["hydraulic_work_kJ"]) / m_off["hydraulic_work_kJ"]
    return {"scenario": scenario, "ess_on": m_on, "ess_off": m_off, "comparison": cmp}


# --------------------------------------------------------------------------- accounting


def stop_accounts(s: Series) -> list[dict[str, Any]]:
    """What became of each ESS stop (entry into STOPPING), in order.

    Each entry: ``t_stop_s``; ``outcome`` - ``"restarted"`` (the engine became ready again:
    RUNNING after the stop), ``"key off"`` (the driver switched off first), ``"failed"`` (the
    ESS gave up: START_FAILED or FAULT first) or ``"still stopped at the end"`` (the run ended
    with the engine off); ``t_end_s`` the sample of that outcome; ``reason`` the
    ``restart_reason`` there (for a restart); ``rock_back_rpm`` the lowest engine speed between
    the stop and its outcome (negative: the crank turned backwards after it came to rest).
    """
    t = np.asarray(s["t_s"], dtype=float)
    state = np.asarray(s["ess_state"]).astype(int)
    speed = np.asarray(s["engine_speed_rpm"], dtype=float)
    rr = np.asarray(s["restart_reason"]).astype(int)
    out: list[dict[str, Any]] = []
    for i in _entries(state, int(EssState.STOPPING)):
        j, outcome = len(state) - 1, "still stopped at the end"
        for k in range(i + 1, len(state)):
            c = int(state[k])
            if c == EssState.RUNNING:
                j, outcome = k, "restarted"
                break
            if c == EssState.KEY_OFF:
                j, outcome = k, "key off"
                break
            if c in (EssState.START_FAILED, EssState.FAULT):
                j, outcome = k, "failed"
                break
        out.append(
            {
                "t_stop_s": float(t[i]),
                "outcome": outcome,
                "t_end_s": float(t[j]),
                "reason": RestartReason(int(rr[j])).name if outcome == "restarted" else None,
                "rock_back_rpm": float(np.min(speed[i : j + 1])),
            }
        )
    return out


# --------------------------------------------------------------------------- for people


def people(v: Any, digits: int = 3) -> Any:
    """A number as people read it: ``digits`` significant figures (integers and non-numbers as they are).

    ``149.99999999974537`` -> ``150.0``; ``0.068578226`` -> ``0.0686``; the JSON files keep full precision."""
    if isinstance(v, bool) or not isinstance(v, float):
        return v
    if not np.isfinite(v) or v == 0.0:
        return v
    return float(f"{v:.{digits}g}")


def _p(v: Any, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not np.isfinite(v):
        return "n/a"
    v = people(v, digits)
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        text = f"{v:,.0f}"
    else:
        text = f"{v:,}" if isinstance(v, (int, float)) else str(v)
    return f"{text}{unit}"


def headline_rows(metrics: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """The headline of a scenario run: (figure, with the ESS, without), rounded for people."""
    on, off, c = metrics["ess_on"], metrics["ess_off"], metrics["comparison"]
    return [
        ("simulated time", _p(on["duration_s"], " s"), _p(off["duration_s"], " s")),
        ("engine stops", str(on["stops"]), str(off["stops"])),
        ("restarts", str(on["restarts"]), str(off["restarts"])),
        ("failed restarts", str(on.get("failed_starts", "-")), str(off.get("failed_starts", "-"))),
        ("fuel used", _p(c["fuel_with_ess_L"], " L"), _p(c["fuel_without_ess_L"], " L")),
        ("fuel saved", f"{_p(c['fuel_saved_L'], ' L')} ({_p(c['fuel_saved_pct'], ' %')})", ""),
        ("engine off (share of key-on time)", _p(100.0 * on["engine_off_share"], " %"), _p(100.0 * off["engine_off_share"], " %")),
        ("restart latency median / max", f"{_p(on['restart_latency_p50_s'], ' s')} / {_p(on['restart_latency_max_s'], ' s')}", "-"),
        ("minimum battery voltage", _p(on["battery_voltage_min_V"], " V"), _p(off["battery_voltage_min_V"], " V")),
        ("minimum SoC", _p(on["soc_min"]), _p(off["soc_min"])),
    ]


def headline_table(metrics: Mapping[str, Any]) -> str:
    """The headline as an aligned text table for a terminal (``ess run``'s output)."""
    rows = [("", "ESS on", "ESS off"), *headline_rows(metrics)]
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    title = f"ess run {metrics.get('scenario', '')}".rstrip()
    lines = [title, "-" * len(title)]
    lines += [f"{a:<{w[0]}}  {b:>{w[1]}}  {c:>{w[2]}}".rstrip() for a, b, c in rows]
    if "wall_s" in metrics:
        lines.append(f"(wall time {_p(metrics['wall_s']['ess_on'], ' s')} + {_p(metrics['wall_s']['ess_off'], ' s')})")
    if "failure" in metrics:
        lines.append(f"FAILED: {metrics['failure']}")
    return "\n".join(lines)


def write_decision_log(path: str | Path, decisions: list[tuple[float, str]], scenario: str = "") -> None:
    """The supervisor's ESS decisions in words, one line each: ``  12.346 s  RUNNING -> IDLE_COUNTDOWN: ...``."""
    lines = [f"# ESS decisions of the run with the ESS, scenario {scenario} (simulated time, s)"]
    lines += [f"{t:9.3f} s  {e}" for t, e in decisions]
    Path(path).write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- writing


def _fmt(v: Any, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}{unit}" if abs(v) < 1e-3 and v != 0 else f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def _conditions(sc: Any) -> list[str]:
    """The scenario's conditions in words (a :class:`plant_sim.operator.Scenario`)."""
    ini = sc.initial
    kinds: dict[str, list[float]] = {}
    for seg in sc.segments:
        kinds.setdefault(seg.kind, []).append(float(seg.duration_s))
    parts = ", ".join(f"{len(v)} x {k} ({_p(sum(v), ' s')} in all)" for k, v in kinds.items())
    lines = [
        "## Conditions",
        "",
        f"{sc.description}" if sc.description else "",
        "",
        f"- duration {_p(sc.duration_s, ' s')}: {parts}",
        f"- start: engine {'running at idle' if ini.engine_running else 'off'}, battery SoC {_p(ini.soc_frac)}, "
        f"coolant {_p(ini.coolant_temp_C, ' degC')}, ambient {_p(ini.ambient_temp_C, ' degC')}",
        f"- battery: capacity x {_p(ini.battery_capacity_factor)}, internal resistance x {_p(ini.battery_resistance_factor)} of a new one",
        f"- operator: a restart touch of {_p(100 * sc.restart_touch_frac, ' %')} joystick deflection",
        f"- scenario file: `{sc.path}`",
        "",
    ]
    return lines


def _accounting(on: Series, accounts: list[dict[str, Any]], ess_counts: Mapping[str, int]) -> list[str]:
    n = len(accounts)
    by: dict[str, int] = {}
    for a in accounts:
        by[a["outcome"]] = by.get(a["outcome"], 0) + 1
    lines = ["## Stops and restarts", ""]
    summary = ", ".join(f"{v} {k}" for k, v in by.items()) if by else "none"
    lines.append(f"The ESS stopped the engine **{n}** time(s): {summary}.")
    if ess_counts:
        lines.append(
            f"The supervisor counted {ess_counts.get('start_attempts', 0)} start attempt(s) (a key start counts as one) "
            f"and {ess_counts.get('failed_starts', 0)} failed start(s)."
        )
    if n:
        lines += ["", "| stop at | outcome | at | restart reason | lowest speed after the stop |", "|---:|---|---:|---|---:|"]
        for a in accounts:
            lines.append(
                f"| {_p(a['t_stop_s'], ' s', 4)} | {a['outcome']} | {_p(a['t_end_s'], ' s', 4)} | {a['reason'] or '-'} | {_p(a['rock_back_rpm'], ' rpm')} |"
            )
        rb = [a["rock_back_rpm"] for a in accounts if a["rock_back_rpm"] < 0]
        if rb:
            lines += [
                "",
                f"**Rock-back.** After {len(rb)} of the {n} stop(s) the engine speed goes negative (down to {_p(min(rb), ' rpm')}) "
                "for a moment: with the fuel cut the crank slows until the cylinder on its compression stroke can no longer be "
                "pushed over top dead centre; the gas it compressed then acts as a spring and turns the crank backwards "
                "before friction brings it to rest. The crank-angle-resolved plant model (plant_sim/core) gives this run-down; it is "
                "neither a fault nor a restart.",
            ]
    lines.append("")
    return lines


def _markdown(
    metrics: dict[str, Any],
    plots: list[str],
    scenario: Any = None,
    accounts: list[dict[str, Any]] | None = None,
    ess_counts: Mapping[str, int] | None = None,
    series_on: Series | None = None,
    extra_files: tuple[str, ...] = (),
) -> str:
    on, off, c = metrics["ess_on"], metrics["ess_off"], metrics["comparison"]
    rows = [
        ("duration", "duration_s", " s", 1),
        ("stops", "stops", "", 0),
        ("restarts", "restarts", "", 0),
        ("engine-off share (of key-on time)", "engine_off_share", "", 3),
        ("fuel", "fuel_L", " L", 3),
        ("restart latency p50 (operator input -> engine ready)", "restart_latency_p50_s", " s", 2),
        ("restart latency max", "restart_latency_max_s", " s", 2),
        ("operator restart requests never served", "restart_requests_unfinished", "", 0),
        ("minimum SoC", "soc_min", "", 3),
        ("minimum battery voltage", "battery_voltage_min_V", " V", 2),
        ("starter on-time", "starter_on_time_s", " s", 1),
        ("starter energy", "starter_energy_kJ", " kJ", 1),
    ]
    lines = [
        f"# Scenario `{metrics['scenario']}`: ESS on vs ESS disabled",
        "",
        f"Fuel: **{_fmt(c['fuel_with_ess_L'], ' L')}** with ESS, **{_fmt(c['fuel_without_ess_L'], ' L')}** without; "
        f"saved **{_fmt(c['fuel_saved_L'], ' L')}** (**{_fmt(c['fuel_saved_pct'], ' %', 1)}**).",
    ]
    if "hydraulic_work_deficit_pct" in c:
        lines.append(f"Hydraulic work not done with ESS (operator waiting for restarts): {_fmt(c['hydraulic_work_deficit_pct'], ' %', 2)}.")
    lines.append("")
    if scenario is not None:
        lines += _conditions(scenario)
    if accounts is not None:
        lines += _accounting(series_on if series_on is not None else {}, accounts, ess_counts or {})
    lines += ["## Figures", "", "| metric | ESS on | ESS off |", "|---|---:|---:|"]
    for label, key, unit, d in rows:
        lines.append(f"| {label} | {_fmt(on.get(key), unit, d)} | {_fmt(off.get(key), unit, d)} |")
    if on["restart_reasons"]:
        lines += ["", "Restart reasons (ESS on): " + ", ".join(f"{k} {v}" for k, v in sorted(on["restart_reasons"].items()))]
    lines += ["", "Share of the stop-deciding time (RUNNING or IDLE_COUNTDOWN) each inhibit reason was set (ESS on):", ""]
    lines += ["| inhibit reason | share |", "|---|---:|"]
    for name, v in on["inhibit_share"].items():
        if v > 0:
            lines.append(f"| {name} | {v:.3f} |")
    lines += ["", "Definitions: see the docstrings of `sim/report.py` (`run_metrics`, `restart_latencies_s`, `compare_metrics`).", ""]
    if extra_files:
        lines += [f"Also here: {', '.join(f'[{f}]({f})' for f in extra_files)}.", ""]
    lines += [f"![{p}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


def _decimate(n: int, max_points: int = 20000) -> slice:
    return slice(None, None, max(1, n // max_points))


def _state_band(ax: Any, t: np.ndarray, state: np.ndarray) -> None:
    """The ESS state as a coloured band with readable labels and a legend of the states that occur."""
    from matplotlib.patches import Patch

    seen = []
    for a, b, c in _spans(t, state):
        ax.axvspan(a, b, color=STATE_COLOURS.get(c, "white"), lw=0)
        if c not in seen:
            seen.append(c)
    ax.set_yticks([])
    ax.set_ylabel("ESS state", fontsize=9)
    handles = [Patch(color=STATE_COLOURS.get(c, "white"), label=EssState(c).name if c in EssState._value2member_map_ else str(c)) for c in sorted(seen)]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.05), ncol=min(6, len(handles)), fontsize=9, frameon=False)


def _plots(out_dir: Path, on: Series, off: Series, title: str, accounts: list[dict[str, Any]] | None = None) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    so, sf = _decimate(len(on["t_s"])), _decimate(len(off["t_s"]))
    t_on, t_off = np.asarray(on["t_s"])[so], np.asarray(off["t_s"])[sf]
    state = np.asarray(on["ess_state"]).astype(int)[so]

    fig, ax = plt.subplots(
        6, 1, figsize=(12, 13), sharex=True, gridspec_kw={"height_ratios": [3, 0.8, 1.6, 2, 2, 1.6]}
    )
    ax[0].plot(t_off, np.asarray(off["engine_speed_rpm"])[sf], lw=0.6, color="0.6", label="ESS off")
    ax[0].plot(t_on, np.asarray(on["engine_speed_rpm"])[so], lw=0.7, color="tab:blue", label="ESS on")
    ax[0].axhline(0.0, color="k", lw=0.4)
    for a in accounts or []:
        if a["rock_back_rpm"] < 0:
            ax[0].annotate(
                f"rock-back {a['rock_back_rpm']:.0f} rpm",
                xy=(a["t_stop_s"], a["rock_back_rpm"]),
                xytext=(a["t_stop_s"] + 1.0, a["rock_back_rpm"] - 250),
                fontsize=8,
                arrowprops={"arrowstyle": "->", "lw": 0.6},
            )
    ax[0].set_ylabel("engine speed [rpm]")
    ax[0].set_ylim(bottom=min(-500.0, float(np.min(np.asarray(on["engine_speed_rpm"]))) - 300))
    ax[0].legend(loc="upper right", fontsize=9)
    _state_band(ax[1], t_on, state)
    if "lock_lever_engaged" in on:
        ax[2].fill_between(t_on, 0, np.asarray(on["lock_lever_engaged"])[so], step="post", color="tab:purple", alpha=0.25, label="lock lever engaged (safe to stop)")
    ax[2].step(t_on, np.asarray(on["operator_input"])[so], where="post", color="k", lw=0.8, label="operator wants the engine")
    if "hydraulic_demand" in on:
        ax[2].plot(t_on, np.asarray(on["hydraulic_demand"])[so], color="tab:orange", lw=0.7, label="hydraulic demand [0-1]")
    ax[2].set_ylim(-0.05, 1.15)
    ax[2].set_ylabel("operator")
    ax[2].legend(loc="upper left", fontsize=8, ncol=3)
    ax[3].plot(t_off, np.asarray(off["soc_frac"])[sf], lw=0.8, color="0.6", label="SoC true, ESS off")
    ax[3].plot(t_on, np.asarray(on["soc_frac"])[so], lw=0.9, color="tab:green", label="SoC true, ESS on")
    if "soc_estimate" in on:
        ax[3].plot(t_on, np.asarray(on["soc_estimate"])[so], lw=0.9, ls="--", color="darkgreen", label="SoC estimate (supervisor), ESS on")
    ax[3].set_ylabel("SoC [-]")
    ax[3].legend(loc="lower left", fontsize=8)
    ax[4].plot(t_off, np.asarray(off["battery_voltage_V"])[sf], lw=0.5, color="0.6", label="ESS off")
    ax[4].plot(t_on, np.asarray(on["battery_voltage_V"])[so], lw=0.5, color="tab:red", label="ESS on")
    ax[4].set_ylabel("battery voltage [V]")
    ax[4].legend(loc="lower left", fontsize=8)
    ax[5].plot(t_off, np.asarray(off["fuel_used_L"])[sf], color="0.6", label="ESS off")
    ax[5].plot(t_on, np.asarray(on["fuel_used_L"])[so], color="tab:blue", label="ESS on")
    ax[5].set_ylabel("fuel used [L]")
    ax[5].set_xlabel("time [s]")
    ax[5].legend(loc="upper left", fontsize=8)
    for a in ax:
        if a is not ax[1]:
            a.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(f"{title}: ESS on vs off")
    fig.tight_layout()
    fig.savefig(out_dir / "timeseries.png", dpi=110)
    plt.close(fig)
    names.append("timeseries.png")

    inh = np.asarray(on["inhibit"]).astype(np.int64)[so]
    raster = np.array([((inh & int(b)) != 0).astype(float) for b in _BITS])
    fig, (axs, ax) = plt.subplots(2, 1, figsize=(12, 6), sharex=True, gridspec_kw={"height_ratios": [0.6, 5]})
    _state_band(axs, t_on, state)
    axs.legend_.remove()
    from matplotlib.patches import Patch

    # where the engine is not running (stopping, stopped by the ESS, cranking, key off) the rows
    # are shaded in the state's colour, so a stopped engine never reads as "nothing inhibited"
    for a, b, c in _spans(t_on, state):
        if c not in _RUNNING:
            ax.axvspan(a, b, color=STATE_COLOURS.get(c, "white"), alpha=0.45, lw=0, zorder=0)
    masked = np.ma.masked_where(raster == 0, raster)
    ax.imshow(masked, aspect="auto", interpolation="nearest", cmap="Greys", vmin=0, vmax=1, extent=(t_on[0], t_on[-1], len(_BITS) - 0.5, -0.5), zorder=1)
    ax.set_ylim(len(_BITS) - 0.5, -0.5)
    ax.set_yticks(range(len(_BITS)), [b.name for b in _BITS], fontsize=8)
    for k in range(len(_BITS)):
        ax.axhline(k + 0.5, color="0.85", lw=0.4, zorder=0.5)
    ax.set_xlabel("time [s]")
    seen = sorted({c for _, _, c in _spans(t_on, state)})
    handles = [Patch(color="black", label="inhibit reason set (engine may not stop)"), Patch(color="white", ec="0.7", label="clear while running (the ESS may stop it)")]
    handles += [Patch(color=STATE_COLOURS.get(c, "white"), alpha=0.45, label=f"ESS {EssState(c).name} (engine not running)") for c in seen if c not in _RUNNING]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8, frameon=False)
    axs.set_title(f"{title}: why the ESS may not stop the engine, over time (ESS on)")
    fig.tight_layout()
    fig.savefig(out_dir / "inhibit.png", dpi=110)
    plt.close(fig)
    names.append("inhibit.png")
    return names


def write_report(
    out_dir: str | Path,
    on: Series,
    off: Series,
    scenario: str = "",
    plots: bool = True,
    *,
    scenario_def: Any = None,
    decisions: list[tuple[float, str]] | None = None,
    ess_counts: Mapping[str, int] | None = None,
    html: bool = False,
) -> dict[str, Any]:
    """Compute the metrics and write ``metrics.json``, ``report.md``, PNG plots and (``html``) the
    single-file ``report.html`` into ``out_dir``.

    ``scenario_def`` (a :class:`plant_sim.operator.Scenario`) adds its conditions to the report;
    ``ess_counts`` the supervisor's ``start_attempts`` and ``failed_starts`` (into the metrics);
    ``decisions`` the ESS decisions in words (into the HTML report).

    Returns
    -------
    dict
        The metrics written to ``metrics.json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = compare_metrics(on, off, scenario)
    if ess_counts:
        metrics["ess_on"].update({k: int(v) for k, v in ess_counts.items()})
    accounts = stop_accounts(on)
    metrics["ess_on"]["stop_outcomes"] = accounts
    names = _plots(out, on, off, scenario or "scenario", accounts) if plots else []
    extra = ("report.html",) if html else ()
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=False) + "\n")
    md = _markdown(metrics, names, scenario_def, accounts, ess_counts, on, (*extra, "decisions.log") if decisions is not None else extra)
    (out / "report.md").write_text(md)
    if html:
        from sim.html import scenario_html

        (out / "report.html").write_text(scenario_html(metrics, on, off, scenario or "scenario", md, decisions or [], headline_rows(metrics)))
    log.info("scenario %s: report written to %s", scenario, out)
    return metrics
