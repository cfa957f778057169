"""The engine's (plant's) faults as the DTC table's fault names (config/j1939.toml ``[plant_dtc.*]``).

Pure: the plant node's readings of the step in, the faults present out; ``ess plant`` hands them
to its J1939 layer every step (DTCs in the engine's DM1).

* ``actuator_watchdog_trip``: the actuator watchdog has put the starter and fuel in the safe
  state because supervisor commands stopped arriving (or the command stream is untrusted) -
  active while it holds them there (:class:`plant_sim.plant.Readings` ``watchdog_tripped``).
"""

from __future__ import annotations

__all__ = ["plant_faults"]

_TRIP = frozenset(("actuator_watchdog_trip",))
_NONE: frozenset[str] = frozenset()


def plant_faults(readings: object | None) -> frozenset[str]:
    """The faults of the plant's last step (None: no step yet, no fault)."""
    if readings is None:
        return _NONE
    return _TRIP if bool(getattr(readings, "watchdog_tripped", False)) else _NONE
