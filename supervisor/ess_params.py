"""Parameters of the engine stop-start (ESS) decision logic, loaded from ``config/ess.toml``.

Every value lives in the TOML file with its unit in its name and its source in a
comment beside it; the dataclasses below only carry the allowed ranges (see
:mod:`ess.config`).  Comparison conventions used by :mod:`supervisor.stop_start.controller`
(documented once here so that the limit-sweep tests and the README agree):

* a stop condition "above a threshold" holds for ``value >= threshold``;
  "below a maximum" holds for ``value <= maximum`` (closed, inclusive limits);
* a restart trigger "below a restart threshold" fires for ``value < threshold``
  held for ``battery_restart_debounce_s`` (strict, debounced);
* an operator control is neutral for ``|x| <= dead band`` and active for
  ``|x| > dead band``;
* the pinion may engage for ``engine_speed_rpm <= pinion_engage_speed_max_rpm``;
* every band a stop condition tests has a hysteresis (``[hysteresis]``): a value
  enters the band at the limits above and leaves it only once it is past the limit
  by the hysteresis width, so a value hovering on an edge changes the state once.
  The widened exits stay short of the restart thresholds (checked in
  :meth:`EssParams.validate`), so a stop inside the hysteresis is still one the
  restart logic accepts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ess import paths
from ess.config import ConfigError, load, param

__all__ = ["StopParams", "RestartParams", "StarterParams", "EngineParams", "HysteresisParams", "EssParams", "load_ess_params"]


@dataclass(frozen=True)
class StopParams:
    """Conditions that must all hold before the ESS stops the engine."""

    neutral_delay_s: float = param(0.0, 600.0, doc="operator neutral / lock lever engaged for this long")
    joystick_dead_band_frac: float = param(0.0, 0.5)
    travel_dead_band_frac: float = param(0.0, 0.5)
    engine_on_time_min_s: float = param(0.0, 3600.0)
    soc_stop_min_frac: float = param(0.0, 1.0)
    battery_voltage_stop_min_V: float = param(6.0, 32.0)
    crank_voltage_stop_min_V: float = param(0.0, 32.0, doc="the last crank's lowest battery voltage must be at least this")
    coolant_stop_min_C: float = param(-40.0, 130.0)
    coolant_stop_max_C: float = param(-40.0, 130.0)
    hydraulic_demand_stop_max_frac: float = param(0.0, 1.0)
    stops_per_hour_max: int = param(1, 3600)

    def validate(self) -> None:
        if self.coolant_stop_min_C >= self.coolant_stop_max_C:
            raise ConfigError(
                f"[stop] coolant_stop_min_C = {self.coolant_stop_min_C} must be below coolant_stop_max_C = {self.coolant_stop_max_C}"
            )


@dataclass(frozen=True)
class RestartParams:
    """Triggers that restart a stopped engine (besides the operator's controls and the lock lever)."""

    soc_restart_below_frac: float = param(0.0, 1.0)
    battery_voltage_restart_below_V: float = param(6.0, 32.0)
    coolant_restart_below_C: float = param(-40.0, 130.0)
    battery_restart_debounce_s: float = param(0.0, 60.0, doc="SoC / voltage / coolant must stay past the threshold this long")
    engine_off_time_max_s: float = param(1.0, 86400.0)
    hydraulic_demand_restart_above_frac: float = param(0.0, 1.0)


@dataclass(frozen=True)
class StarterParams:
    """Starter protection: engagement speed, crank time, attempts, cool-down."""

    pinion_engage_speed_max_rpm: float = param(0.0, 500.0)
    starter_speed_max_rpm: float = param(100.0, 3000.0, doc="starter de-energised above this crank speed")
    crank_time_max_s: float = param(0.1, 60.0)
    handover_time_max_s: float = param(0.1, 60.0)
    start_attempts_max: int = param(1, 10)
    attempt_cooldown_s: float = param(0.0, 600.0)
    lockout_cooldown_s: float = param(0.0, 3600.0)
    starter_feedback_release_s: float = param(
        0.001, 1.0, doc="starter feedback (solenoid, pinion) this long after the node's last starter command is a starter nobody commanded"
    )


@dataclass(frozen=True)
class EngineParams:
    """Engine speed thresholds the ESS decisions use."""

    idle_speed_min_rpm: float = param(300.0, 2500.0, doc="engine ready / at idle from here")
    idle_speed_max_rpm: float = param(300.0, 2500.0)
    engine_stopped_speed_max_rpm: float = param(0.0, 300.0)
    refire_speed_min_rpm: float = param(0.0, 2500.0, doc="restart by re-fuelling during run-down above this speed")
    stall_speed_rpm: float = param(0.0, 2500.0)
    rundown_time_max_s: float = param(0.5, 60.0)
    unexpected_start_speed_rpm: float = param(
        0.0, 2500.0, doc="an engine the ESS does not turn, once run down to the pinion engagement speed, turning faster than this has started unexpectedly"
    )
    unexpected_start_confirm_s: float = param(0.0, 1.0, doc="the speed must stay beyond an unexpected-start limit this long (a reading spike is not a start)")
    at_rest_time_s: float = param(0.0, 60.0, doc="at or below engine_stopped_speed_max_rpm this long, the engine is at rest (its run-down rocking is over)")
    unexpected_start_at_rest_speed_rpm: float = param(
        0.0, 2500.0, doc="an engine the ESS does not turn, once at rest, turning faster than this has started unexpectedly"
    )


@dataclass(frozen=True)
class HysteresisParams:
    """Widths by which a value must pass a band's limit to leave the band it has entered."""

    idle_speed_rpm: float = param(0.0, 500.0)
    soc_frac: float = param(0.0, 0.5)
    battery_voltage_V: float = param(0.0, 5.0)
    crank_voltage_V: float = param(0.0, 5.0)
    coolant_C: float = param(0.0, 50.0)
    hydraulic_demand_frac: float = param(0.0, 0.5)
    dead_band_frac: float = param(0.0, 0.5)


@dataclass(frozen=True)
class EssParams:
    """All ESS decision parameters (``config/ess.toml``)."""

    stop: StopParams
    restart: RestartParams
    starter: StarterParams
    engine: EngineParams
    hysteresis: HysteresisParams

    def validate(self) -> None:
        s, r, st, e = self.stop, self.restart, self.starter, self.engine
        checks = [
            (r.soc_restart_below_frac < s.soc_stop_min_frac, "restart.soc_restart_below_frac must be below stop.soc_stop_min_frac (hysteresis)"),
            (
                r.battery_voltage_restart_below_V < s.battery_voltage_stop_min_V,
                "restart.battery_voltage_restart_below_V must be below stop.battery_voltage_stop_min_V (hysteresis)",
            ),
            (r.coolant_restart_below_C < s.coolant_stop_min_C, "restart.coolant_restart_below_C must be below stop.coolant_stop_min_C (hysteresis)"),
            (
                r.hydraulic_demand_restart_above_frac > s.hydraulic_demand_stop_max_frac,
                "restart.hydraulic_demand_restart_above_frac must be above stop.hydraulic_demand_stop_max_frac (hysteresis)",
            ),
            (e.idle_speed_min_rpm < e.idle_speed_max_rpm, "engine.idle_speed_min_rpm must be below engine.idle_speed_max_rpm"),
            (
                s.soc_stop_min_frac - self.hysteresis.soc_frac > r.soc_restart_below_frac,
                "stop.soc_stop_min_frac - hysteresis.soc_frac must stay above restart.soc_restart_below_frac",
            ),
            (
                s.battery_voltage_stop_min_V - self.hysteresis.battery_voltage_V > r.battery_voltage_restart_below_V,
                "stop.battery_voltage_stop_min_V - hysteresis.battery_voltage_V must stay above restart.battery_voltage_restart_below_V",
            ),
            (
                s.coolant_stop_min_C - self.hysteresis.coolant_C > r.coolant_restart_below_C,
                "stop.coolant_stop_min_C - hysteresis.coolant_C must stay above restart.coolant_restart_below_C",
            ),
            (
                s.hydraulic_demand_stop_max_frac + self.hysteresis.hydraulic_demand_frac < r.hydraulic_demand_restart_above_frac,
                "stop.hydraulic_demand_stop_max_frac + hysteresis.hydraulic_demand_frac must stay below restart.hydraulic_demand_restart_above_frac",
            ),
            (
                e.idle_speed_min_rpm - self.hysteresis.idle_speed_rpm > e.stall_speed_rpm,
                "engine.idle_speed_min_rpm - hysteresis.idle_speed_rpm must stay above engine.stall_speed_rpm",
            ),
            (
                e.engine_stopped_speed_max_rpm <= st.pinion_engage_speed_max_rpm,
                "engine.engine_stopped_speed_max_rpm must not exceed starter.pinion_engage_speed_max_rpm",
            ),
            (
                st.pinion_engage_speed_max_rpm < e.refire_speed_min_rpm < e.idle_speed_min_rpm,
                "need starter.pinion_engage_speed_max_rpm < engine.refire_speed_min_rpm < engine.idle_speed_min_rpm",
            ),
            (e.stall_speed_rpm < e.idle_speed_min_rpm, "engine.stall_speed_rpm must be below engine.idle_speed_min_rpm"),
            (
                st.pinion_engage_speed_max_rpm < e.unexpected_start_speed_rpm < e.idle_speed_min_rpm,
                "need starter.pinion_engage_speed_max_rpm < engine.unexpected_start_speed_rpm < engine.idle_speed_min_rpm",
            ),
            (
                e.engine_stopped_speed_max_rpm < e.unexpected_start_at_rest_speed_rpm <= e.unexpected_start_speed_rpm,
                "need engine.engine_stopped_speed_max_rpm < engine.unexpected_start_at_rest_speed_rpm <= engine.unexpected_start_speed_rpm",
            ),
            (
                st.starter_speed_max_rpm >= e.idle_speed_min_rpm,
                "starter.starter_speed_max_rpm must reach engine.idle_speed_min_rpm (the ESS starter cranks to idle)",
            ),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(msg)


def load_ess_params(*paths_: str | Path, overrides: dict[str, Any] | None = None) -> EssParams:
    """Load :class:`EssParams` from TOML files (default ``config/ess.toml``).

    Parameters
    ----------
    paths_
        TOML files merged left to right; none means ``config/ess.toml``.
    overrides
        Dotted-key overrides applied last, e.g. ``{"stop.neutral_delay_s": 3.0}``.
    """
    files = paths_ or (paths.config_file("ess"),)
    return load(EssParams, *files, overrides=overrides)
