"""The supervisor's transmit gate: the last word on the starter and the fuel - pure, no I/O.

Whatever the start manager asks for, :func:`gate_command` lets through only what the ESS
logic permits and the inputs support (falls to the safe side):

* the solenoid and the starter torque only when the ESS logic permits the starter
  (``starter_permitted``), the pinion may engage (``pinion_engage_permitted``) or is
  already meshed in a permitted crank, and the starter inputs (:data:`STARTER_INPUTS`)
  are fresh and no required message was rejected recently (``invalid``), and no identifier
  conflict is active (``id_conflict``: another sender uses the supervisor's identifiers, so
  nobody can tell which starter command the plant obeys - the supervisor at least sends none);
* fuel only while the fuel inputs (:data:`FUEL_INPUTS`) are fresh and the ESS asks the
  engine to run or start (not ``stop`` / ``off``).  An identifier conflict does not cut fuel:
  the ESS request is frozen during one, so a running engine keeps running (a fuel cut would
  stall a working machine under load) and a stopped one gets none (its request is ``stop``).

:class:`supervisor.node.SupervisorNode` calls it once per tick, on the command it then
puts into ``SUP_ENGINE_CMD``.
"""

from __future__ import annotations

from dataclasses import replace

from supervisor.start.records import EngineCommand

# Messages whose staleness withholds the starter, and the fuel.
STARTER_INPUTS = ("PLANT_CRANK", "PLANT_ELEC")
FUEL_INPUTS = ("PLANT_CRANK",)
_STARTER_INPUTS = frozenset(STARTER_INPUTS)
_FUEL_INPUTS = frozenset(FUEL_INPUTS)
_NO_FUEL_REQUESTS = ("stop", "off")


def gate_command(
    cmd: EngineCommand,
    *,
    starter_permitted: bool,
    pinion_engage_permitted: bool,
    pinion_engaged: bool | None,
    stale: frozenset[str],
    invalid: bool,
    engine_request: str,
    id_conflict: bool = False,
) -> tuple[EngineCommand, bool]:
    """``cmd`` as it may go on the bus, and whether the starter was withheld from it."""
    gated = False
    starter_inputs_ok = not (stale & _STARTER_INPUTS) and not invalid and not id_conflict
    engage_ok = pinion_engage_permitted or (bool(pinion_engaged) and starter_permitted)
    if (cmd.solenoid or cmd.starter_torque_cmd_Nm > 0.0) and not (starter_permitted and engage_ok and starter_inputs_ok):
        cmd = replace(cmd, solenoid=False, starter_torque_cmd_Nm=0.0)
        gated = True
    if cmd.injection_enable and (stale & _FUEL_INPUTS or engine_request in _NO_FUEL_REQUESTS):
        cmd = replace(cmd, injection_enable=False, fuel_mass_mg_per_stroke=0.0)
    return cmd, gated
