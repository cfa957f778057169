"""``config/j1939.toml``: both nodes' NAMEs and addresses, the identification strings, the J1939
timings and the DTC tables (``ess config check`` loads it through the ``ess.configs`` entry point).

Loaded strictly by :func:`ess.config.load`: an unknown, missing, mistyped or out-of-range key is
one line naming the file, the table and the key; :meth:`J1939Params.validate` adds the checks that
span keys (ranges not reversed, both NAMEs and addresses distinct, SPN/FMI pairs unique, the
proprietary SPNs inside J1939's manufacturer range, the strings printable ASCII without ``*``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ess import paths
from ess.config import ConfigError, load, param
from ess.j1939.dtc import LAMPS, DtcDef
from ess.j1939.name import Name

__all__ = [
    "NameParams", "NodeJ1939", "Timing", "Diagnostics", "DtcEntry", "SupervisorDtcs", "PlantDtcs", "J1939Params",
    "load_j1939", "PROPRIETARY_SPN", "INPUT_MESSAGES", "input_fault",
]

#: SAE J1939's range of manufacturer-assigned (proprietary) SPNs
PROPRIETARY_SPN = (520192, 524287)
#: The supervisor's input messages, each with a stale and an invalid DTC (config keys <message>_stale/_invalid)
INPUT_MESSAGES = ("PLANT_CRANK", "PLANT_ELEC", "PLANT_OPERATOR", "PLANT_MACHINE", "ET1", "EEC1", "LFE1", "VEP1")


def input_fault(message: str, what: str) -> str:
    """The fault key of a stale or invalid input message: ``input_fault("ET1", "stale") == "et1_stale"``."""
    if message not in INPUT_MESSAGES or what not in ("stale", "invalid"):
        raise KeyError(f"no input DTC for {message} {what} (messages: {', '.join(INPUT_MESSAGES)}; stale or invalid)")
    return f"{message.lower()}_{what}"


@dataclass(frozen=True)
class NameParams:
    """The NAME fields (J1939-81)."""

    arbitrary_address_capable: bool = param()
    industry_group: int = param(0, 7)
    vehicle_system_instance: int = param(0, 15)
    vehicle_system: int = param(0, 127)
    function: int = param(0, 255)
    function_instance: int = param(0, 31)
    ecu_instance: int = param(0, 7)
    manufacturer_code: int = param(0, 2047)
    identity_number: int = param(0, (1 << 21) - 1)

    def name(self) -> Name:
        return Name(**dataclasses.asdict(self))


def _check_text(key: str, value: str, max_len: int) -> None:
    if not value or len(value) > max_len or "*" in value or not all(32 <= ord(c) < 127 for c in value):
        raise ConfigError(f"{key} = {value!r} must be 1..{max_len} printable ASCII characters without '*'")


@dataclass(frozen=True)
class NodeJ1939:
    """One node's J1939 identity."""

    name: NameParams
    preferred_address: int = param(0, 253)
    address_range_first: int = param(0, 253)
    address_range_last: int = param(0, 253)
    software_id: tuple[str, ...] = param()
    component_make: str = param()
    component_model: str = param()
    component_serial: str = param()
    component_unit: str = param()

    def validate(self) -> None:
        if self.address_range_first > self.address_range_last:
            raise ConfigError(f"address_range_first = {self.address_range_first} is above address_range_last = {self.address_range_last}")
        for i, s in enumerate(self.software_id):
            _check_text(f"software_id[{i}]", s, 200)
        for key in ("component_make", "component_model", "component_serial", "component_unit"):
            _check_text(key, getattr(self, key), 200)

    def soft_payload(self) -> bytes:
        """Software Identification (PGN 65242): the number of fields, each field ended by '*'."""
        return bytes((len(self.software_id),)) + b"".join(s.encode("ascii") + b"*" for s in self.software_id)

    def ci_payload(self) -> bytes:
        """Component Identification (PGN 65259): make*model*serial*unit*."""
        return b"".join(getattr(self, k).encode("ascii") + b"*" for k in ("component_make", "component_model", "component_serial", "component_unit"))


@dataclass(frozen=True)
class Timing:
    """J1939-21/-73/-81 timings, in milliseconds."""

    address_claim_wait_ms: float = param(250.0, 1000.0)
    dm1_period_ms: float = param(100.0, 10000.0)
    bam_packet_spacing_ms: float = param(50.0, 200.0)
    tp_t1_ms: float = param(100.0, 10000.0)
    tp_t2_ms: float = param(100.0, 10000.0)
    tp_t3_ms: float = param(100.0, 10000.0)
    request_response_max_ms: float = param(1.0, 1250.0)


@dataclass(frozen=True)
class Diagnostics:
    """How the bus processes turn their state into faults (supervisor/diagnostics.py)."""

    never_received_grace_s: float = param(0.0, 60.0)


@dataclass(frozen=True)
class DtcEntry:
    """One DTC: SPN, FMI, a name for people, the lamp it lights."""

    spn: int = param(0, (1 << 19) - 1)
    fmi: int = param(0, 31)
    name: str = param()
    lamp: str = param(choices=(*LAMPS, "none"))

    def dtc_def(self) -> DtcDef:
        return DtcDef(self.spn, self.fmi, self.name, self.lamp)


@dataclass(frozen=True)
class SupervisorDtcs:
    """The supervisor's faults as DTCs (keys are the fault names the node reports)."""

    starter_lockout: DtcEntry
    start_failed_crank_time: DtcEntry
    start_failed_battery: DtcEntry
    start_failed_stall: DtcEntry
    start_failed_envelope: DtcEntry
    battery_low_at_crank: DtcEntry
    identifier_conflict: DtcEntry
    unexpected_engine_start: DtcEntry
    plant_crank_stale: DtcEntry
    plant_crank_invalid: DtcEntry
    plant_elec_stale: DtcEntry
    plant_elec_invalid: DtcEntry
    plant_operator_stale: DtcEntry
    plant_operator_invalid: DtcEntry
    plant_machine_stale: DtcEntry
    plant_machine_invalid: DtcEntry
    et1_stale: DtcEntry
    et1_invalid: DtcEntry
    eec1_stale: DtcEntry
    eec1_invalid: DtcEntry
    lfe1_stale: DtcEntry
    lfe1_invalid: DtcEntry
    vep1_stale: DtcEntry
    vep1_invalid: DtcEntry


@dataclass(frozen=True)
class PlantDtcs:
    """The engine's (plant's) faults as DTCs."""

    actuator_watchdog_trip: DtcEntry


def _table(obj: object) -> dict[str, DtcDef]:
    return {f.name: getattr(obj, f.name).dtc_def() for f in dataclasses.fields(obj)}  # type: ignore[arg-type]


#: Standard SPNs the tables may use (J1939-71), each where the supervisor's fault is about that parameter
STANDARD_SPNS = {110: "Engine Coolant Temperature (ET1)", 168: "Battery Potential / Power Input 1 (VEP1)", 183: "Engine Fuel Rate (LFE1)", 190: "Engine Speed (EEC1)"}


@dataclass(frozen=True)
class J1939Params:
    """``config/j1939.toml``."""

    timing: Timing
    diagnostics: Diagnostics
    plant: NodeJ1939
    supervisor: NodeJ1939
    supervisor_dtc: SupervisorDtcs
    plant_dtc: PlantDtcs

    def validate(self) -> None:
        if self.plant.name.name().value == self.supervisor.name.name().value:
            raise ConfigError("[plant.name] and [supervisor.name] are the same NAME: every controller application needs its own")
        if self.plant.preferred_address == self.supervisor.preferred_address:
            raise ConfigError(f"plant and supervisor both prefer address {self.plant.preferred_address}")
        for node in ("plant", "supervisor"):
            n = getattr(self, node)
            others = set(range(n.address_range_first, n.address_range_last + 1)) - {n.preferred_address}
            if n.name.arbitrary_address_capable and not others:
                raise ConfigError(f"[{node}] is arbitrary-address capable but its range {n.address_range_first}..{n.address_range_last} offers no other address")
        for table in ("supervisor_dtc", "plant_dtc"):
            seen: dict[tuple[int, int], str] = {}
            for key, d in _table(getattr(self, table)).items():
                if (d.spn, d.fmi) in seen:
                    raise ConfigError(f"[{table}.{key}] SPN {d.spn} FMI {d.fmi} is already [{table}.{seen[d.spn, d.fmi]}]'s")
                seen[d.spn, d.fmi] = key
                if not (PROPRIETARY_SPN[0] <= d.spn <= PROPRIETARY_SPN[1] or d.spn in STANDARD_SPNS):
                    raise ConfigError(
                        f"[{table}.{key}] spn = {d.spn} is neither proprietary ({PROPRIETARY_SPN[0]}..{PROPRIETARY_SPN[1]}) "
                        f"nor one of the standard SPNs this table may use ({', '.join(map(str, STANDARD_SPNS))})"
                    )

    def dtc_table(self, node: str) -> dict[str, DtcDef]:
        """``{fault name: DtcDef}`` of ``"supervisor"`` or ``"plant"``."""
        return _table(self.supervisor_dtc if node == "supervisor" else self.plant_dtc)

    def node(self, node: str) -> NodeJ1939:
        return self.supervisor if node == "supervisor" else self.plant


def load_j1939(*paths_: str | Path) -> J1939Params:
    """Load ``config/j1939.toml`` (or the given files, merged)."""
    return load(J1939Params, *(paths_ or (paths.config_file("j1939"),)))
