"""Engine-start metrics from a time series: pure functions on numpy arrays.

Every function states its definition precisely; the README's metric table is
copied from these docstrings.  Inputs are 1-D arrays on a common, increasing
time base ``t`` [s]; ``t_request`` is the key/restart request time.  The speed
band is ``target * (1 +/- band_fraction)``.  The settings every figure depends
on (:class:`MetricSettings`) come from the configuration: the band and the
cylinder count from ``config/controllers.toml``, the windows from
``config/metrics.toml`` (:func:`load_metric_settings`).

A metric that cannot be computed from the record (e.g. the band is never
reached) is returned as NaN, never as a guess.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from ess import paths
from ess.config import load, param

__all__ = [
    "MetricWindows",
    "MetricsConfig",
    "MetricSettings",
    "load_metric_settings",
    "StartSeries",
    "StartMetrics",
    "time_to_band",
    "time_to_stable",
    "overshoot_percent",
    "ripple_peak_to_peak",
    "ripple_after_band",
    "peak_angular_jerk",
    "starter_energy_J",
    "peak_current_A",
    "min_battery_voltage_V",
    "fuel_injected_mg",
    "compute_metrics",
]

RPM_TO_RAD_S = math.pi / 30.0


@dataclass(frozen=True)
class MetricWindows:
    """``[metrics]`` of ``config/metrics.toml``: the windows that define the start figures [s]."""

    stable_hold_s: float = param(0.05, 10.0, doc="stay in the band this long to count as stable idle")
    ripple_window_s: float = param(0.05, 10.0, doc="idle ripple window after the stable-idle hold")
    band_ripple_window_s: float = param(0.01, 5.0, doc="ripple window from the first band entry")
    fuel_horizon_s: float = param(0.1, 60.0, doc="fixed fuel window from the request")


@dataclass(frozen=True)
class MetricsConfig:
    """``config/metrics.toml``."""

    metrics: MetricWindows


@dataclass(frozen=True)
class MetricSettings:
    """Everything :func:`compute_metrics` depends on besides the series."""

    target_rpm: float
    band_fraction: float
    cylinders: int
    stable_hold_s: float
    ripple_window_s: float
    band_ripple_window_s: float
    fuel_horizon_s: float


def load_metric_settings(metrics: tuple[str | Path, ...] = (), controllers: tuple[str | Path, ...] = ()) -> MetricSettings:
    """The settings from ``config/metrics.toml`` and ``config/controllers.toml`` (or the given files)."""
    if not metrics and not controllers:
        return _default_settings()
    return _load_settings(metrics, controllers)


@lru_cache(maxsize=1)
def _default_settings() -> MetricSettings:
    return _load_settings((), ())


def _load_settings(metrics: tuple[str | Path, ...], controllers: tuple[str | Path, ...]) -> MetricSettings:
    from supervisor.params import load_controller_params

    w = load(MetricsConfig, *(metrics or (paths.config_file("metrics"),))).metrics
    cp = load_controller_params(*controllers)
    return MetricSettings(
        target_rpm=cp.speeds.target_idle_rpm,
        band_fraction=cp.speeds.band_fraction,
        cylinders=cp.engine.cylinders,
        stable_hold_s=w.stable_hold_s,
        ripple_window_s=w.ripple_window_s,
        band_ripple_window_s=w.band_ripple_window_s,
        fuel_horizon_s=w.fuel_horizon_s,
    )


def _in_band(speed_rpm: np.ndarray, target_rpm: float, band_fraction: float) -> np.ndarray:
    return np.abs(speed_rpm - target_rpm) <= band_fraction * target_rpm


def time_to_band(t: np.ndarray, speed_rpm: np.ndarray, t_request: float, target_rpm: float, band_fraction: float) -> float:
    """Time from the request to the first sample at or after it inside the speed band [s].

    NaN if the speed never enters the band.
    """
    m = (t >= t_request) & _in_band(speed_rpm, target_rpm, band_fraction)
    idx = np.flatnonzero(m)
    return float(t[idx[0]] - t_request) if idx.size else math.nan


def time_to_stable(
    t: np.ndarray,
    speed_rpm: np.ndarray,
    t_request: float,
    target_rpm: float,
    band_fraction: float,
    hold_s: float,
) -> float:
    """Time from the request to stable idle [s].

    Stable idle begins at the first sample from which the speed stays inside
    the band for at least ``hold_s`` without leaving it (and the record covers
    that whole window).  NaN if there is no such sample.
    """
    inb = _in_band(speed_rpm, target_rpm, band_fraction) & (t >= t_request)
    n = t.size
    start = None
    for k in range(n):
        if inb[k]:
            if start is None:
                start = k
            if t[k] - t[start] >= hold_s:
                return float(t[start] - t_request)
        else:
            start = None
    return math.nan


def overshoot_percent(t: np.ndarray, speed_rpm: np.ndarray, t_request: float, target_rpm: float, t_end: float | None = None) -> float:
    """Peak speed above the target, in % of the target: ``max(0, max(n) - target) / target * 100``.

    Taken over ``[t_request, t_end]`` (``t_end`` None = end of record).
    """
    m = t >= t_request
    if t_end is not None:
        m &= t <= t_end
    if not m.any():
        return math.nan
    return float(max(0.0, float(np.max(speed_rpm[m])) - target_rpm) / target_rpm * 100.0)


def ripple_peak_to_peak(t: np.ndarray, speed_rpm: np.ndarray, t_from: float, window_s: float) -> float:
    """Peak-to-peak engine speed [rpm] over ``[t_from, t_from + window_s]``.

    Used after settling: ``t_from`` = request + time to stable idle + the
    stable hold (see :func:`compute_metrics`).  NaN if
    ``t_from`` is NaN or the record does not cover the window.
    """
    if not math.isfinite(t_from) or t[-1] < t_from + window_s - 1e-9:
        return math.nan
    m = (t >= t_from) & (t <= t_from + window_s)
    return float(np.ptp(speed_rpm[m]))


def ripple_after_band(
    t: np.ndarray,
    speed_rpm: np.ndarray,
    t_request: float,
    target_rpm: float,
    band_fraction: float,
    window_s: float,
) -> float:
    """Peak-to-peak engine speed [rpm] over ``[t_band, t_band + window_s]``, ``t_band`` = first band entry.

    The start controller's own NVH measure: the window opens when the speed
    first enters the band and, at config/metrics.toml's 0.45 s (the band hold
    and the handover ramp of config/controllers.toml and the first firings
    after it), covers the part of the start in which the ESS starter still
    holds the speed and combustion takes over.  Unlike :func:`ripple_peak_to_peak` (idle after stable idle,
    combustion-dominated and the same for every ESS method) it includes the
    arrival (overshoot) and the compression pulses the starter works against.
    NaN if the band is never reached or the record does not cover the window.
    """
    tb = time_to_band(t, speed_rpm, t_request, target_rpm, band_fraction)
    if not math.isfinite(tb):
        return math.nan
    t0 = t_request + tb
    if t[-1] < t0 + window_s - 1e-9:
        return math.nan
    m = (t >= t0) & (t <= t0 + window_s)
    return float(np.ptp(speed_rpm[m]))


def peak_angular_jerk(t: np.ndarray, speed_rpm: np.ndarray, t_from: float, t_to: float, window_s: float = 0.02) -> float:
    """Peak |d^2 omega / dt^2| [rad/s^3] over ``[t_from, t_to]`` (an NVH proxy).

    omega in rad/s is resampled to a uniform grid at the median sample period,
    then differentiated twice with a Savitzky-Golay filter (cubic, window
    ``window_s`` rounded to an odd number of samples >= 5) - a 20 ms window
    keeps the compression pulses (~30-60 Hz at idle) and rejects sample noise.
    """
    if not (math.isfinite(t_from) and math.isfinite(t_to)) or t_to <= t_from:
        return math.nan
    dt = float(np.median(np.diff(t)))
    tu = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    w = np.interp(tu, t, speed_rpm * RPM_TO_RAD_S)
    n = max(5, int(round(window_s / dt)) | 1)
    if n > w.size:
        return math.nan
    jerk = savgol_filter(w, n, 3, deriv=2, delta=dt)
    m = (tu >= t_from) & (tu <= t_to)
    return float(np.max(np.abs(jerk[m]))) if m.any() else math.nan


def starter_energy_J(t: np.ndarray, starter_current_A: np.ndarray, battery_voltage_V: np.ndarray, t_from: float, t_to: float) -> float:
    """Electrical energy drawn by the starter [J]: trapezoidal integral of V_bat * I_starter over ``[t_from, t_to]``.

    Negative current (regeneration) counts negative.
    """
    m = (t >= t_from) & (t <= t_to)
    if m.sum() < 2:
        return 0.0
    return float(np.trapezoid(battery_voltage_V[m] * starter_current_A[m], t[m]))


def peak_current_A(t: np.ndarray, starter_current_A: np.ndarray, t_from: float, t_to: float) -> float:
    """Largest starter current [A] over ``[t_from, t_to]``."""
    m = (t >= t_from) & (t <= t_to)
    return float(np.max(starter_current_A[m])) if m.any() else math.nan


def min_battery_voltage_V(t: np.ndarray, battery_voltage_V: np.ndarray, t_from: float, t_to: float) -> float:
    """Lowest battery terminal voltage [V] over ``[t_from, t_to]``."""
    m = (t >= t_from) & (t <= t_to)
    return float(np.min(battery_voltage_V[m])) if m.any() else math.nan


def fuel_injected_mg(
    t: np.ndarray, fuel_mg_per_stroke: np.ndarray, speed_rpm: np.ndarray, t_from: float, t_to: float, cylinders: int
) -> float:
    """Fuel injected [mg] over ``[t_from, t_to]``.

    A 4-stroke engine has ``cylinders * n / 120`` injection events per second,
    so the rate is ``mf * n_cyl * n / 120`` mg/s with mf the commanded fuel per
    stroke (0 while injection is disabled); integrated with the trapezoidal rule.
    """
    m = (t >= t_from) & (t <= t_to)
    if m.sum() < 2:
        return 0.0
    rate = fuel_mg_per_stroke[m] * cylinders * np.maximum(speed_rpm[m], 0.0) / 120.0
    return float(np.trapezoid(rate, t[m]))


@dataclass(frozen=True)
class StartSeries:
    """One start's time series (what :mod:`sim.compare` tabulates and plots).

    ``fuel_mg_per_stroke`` is the commanded fuel, 0 while injection is off.  ``t_handover_s``
    (optional, NaN when unknown): when the start manager handed over to combustion (marked in
    the comparison figure; no metric reads it).
    """

    t_s: np.ndarray
    engine_speed_rpm: np.ndarray
    starter_torque_Nm: np.ndarray
    starter_current_A: np.ndarray
    battery_voltage_V: np.ndarray
    fuel_mg_per_stroke: np.ndarray
    t_request_s: float
    t_handover_s: float = math.nan


@dataclass(frozen=True)
class StartMetrics:
    time_to_band_s: float
    time_to_stable_s: float
    overshoot_percent: float
    ripple_rpm: float
    ripple_after_band_rpm: float
    peak_jerk_rad_s3: float
    starter_energy_J: float
    peak_current_A: float
    min_battery_voltage_V: float
    fuel_mg: float
    fuel_horizon_mg: float


def compute_metrics(s: StartSeries, settings: MetricSettings | None = None) -> StartMetrics:
    """All metrics of one start; ``settings`` default to :func:`load_metric_settings`.

    Windows: the start is ``[t_request, t_request + time_to_stable]``; energy,
    peak current, minimum voltage, fuel and peak jerk are taken over it (to the
    end of the record if stable idle is never reached); ripple over the
    ``ripple_window_s`` that follows the ``stable_hold_s`` confirming stable
    idle (so the last approach into the band is not counted as ripple);
    ``ripple_after_band_rpm`` over the ``band_ripple_window_s`` from the first
    band entry (:func:`ripple_after_band`); overshoot over the whole record after the request; ``fuel_horizon_mg`` over the fixed window
    ``[t_request, t_request + fuel_horizon_s]`` (the same for every method, so
    a start that reaches idle sooner is not credited with the fuel it burns
    idling afterwards; NaN if the record is shorter).
    """
    c = settings or load_metric_settings()
    t, n = s.t_s, s.engine_speed_rpm
    t0 = s.t_request_s
    tb = time_to_band(t, n, t0, c.target_rpm, c.band_fraction)
    ts = time_to_stable(t, n, t0, c.target_rpm, c.band_fraction, c.stable_hold_s)
    t_end = t0 + ts if math.isfinite(ts) else float(t[-1])
    return StartMetrics(
        time_to_band_s=tb,
        time_to_stable_s=ts,
        overshoot_percent=overshoot_percent(t, n, t0, c.target_rpm),
        ripple_rpm=ripple_peak_to_peak(t, n, t0 + ts + c.stable_hold_s, c.ripple_window_s),
        ripple_after_band_rpm=ripple_after_band(t, n, t0, c.target_rpm, c.band_fraction, c.band_ripple_window_s),
        peak_jerk_rad_s3=peak_angular_jerk(t, n, t0, t_end),
        starter_energy_J=starter_energy_J(t, s.starter_current_A, s.battery_voltage_V, t0, t_end),
        peak_current_A=peak_current_A(t, s.starter_current_A, t0, t_end),
        min_battery_voltage_V=min_battery_voltage_V(t, s.battery_voltage_V, t0, t_end),
        fuel_mg=fuel_injected_mg(t, s.fuel_mg_per_stroke, n, t0, t_end, c.cylinders),
        fuel_horizon_mg=(
            fuel_injected_mg(t, s.fuel_mg_per_stroke, n, t0, t0 + c.fuel_horizon_s, c.cylinders)
            if t[-1] >= t0 + c.fuel_horizon_s - 1e-9
            else math.nan
        ),
    )
