"""The supervisor node's transmit gate, checked on the SUP_ENGINE_CMD frames it sends.

Frames go into :class:`supervisor.node.SupervisorNode` as they would from the
bus (encoded with the DBC, counters and CRCs; some dropped, some with a bad CRC,
some out of range), and every ``SUP_ENGINE_CMD`` it sends is decoded with
cantools straight from ``dbc/ess.dbc``.  The rules, as the node implements them
(:meth:`SupervisorNode.tick`):

* the starter (``SolenoidCmd`` or ``StarterTorqueCmd`` > 0) only while no
  required input is stale and none has been rejected within ``invalid_hold_s``
  (the ESS logic withholds the permission on any stale or invalid input, and the
  node also checks ``PLANT_CRANK`` and ``PLANT_ELEC`` itself);
* above the pinion engagement speed the solenoid stays on only for a pinion the
  plant reports already meshed (``PinionEngaged``): the node never meshes the
  pinion into a ring gear turning faster than the limit;
* fuel (``InjectionEnable``, ``FuelMassCmd``) only while ``PLANT_CRANK`` is
  fresh.  An invalid frame of another input does not cut the fuel of a running
  engine (by design: a bad joystick frame must not stall the machine).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cantools
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ess.e2e import e2e_crc
from ess.messages import Transmitter, load_codec
from ess.receive import load_bus_config
from supervisor.codes import StarterMode
from supervisor.node import REQUIRED, SupervisorNode
from supervisor.start.records import command

DBC = cantools.database.load_file(str(Path(__file__).resolve().parents[2] / "dbc" / "ess.dbc"), strict=False)
CODEC = load_codec()
DT = 0.002
STALE_AFTER = load_bus_config().monitor.stale_after_periods
PERIOD = {name: CODEC.by_name[name].cycle_time_s for name in REQUIRED}
PROTECTED = tuple(name for name in REQUIRED if CODEC.by_name[name].protected)
# a signal of each protected message whose all-ones raw value lies beyond its DBC maximum
OUT_OF_RANGE = {"PLANT_CRANK": "CrankAngle", "PLANT_ELEC": "StarterCurrent", "PLANT_OPERATOR": "KeySwitch", "PLANT_MACHINE": "HydraulicDemand"}


def _node() -> SupervisorNode:
    return SupervisorNode.from_config(codec=CODEC, time_source="frame")


LIMIT = _node().ess.p.starter.pinion_engage_speed_max_rpm
HOLD = _node().node_params.invalid_hold_s


@dataclasses.dataclass(frozen=True)
class Segment:
    """Inputs held for ``steps`` control periods."""

    steps: int
    speed_rpm: float | None  # None: a crude engine that follows the commands
    pinion: bool | None  # None: the pinion reports meshed one period after the solenoid
    key: int
    lever: bool
    joystick: float
    battery_V: float
    dropped: frozenset[str]  # messages not sent at all
    corrupt: str | None  # this message's frames are corrupted ...
    corruption: str  # ... "bad_crc" or "out_of_range" ...
    every: int  # ... every n-th one


SEGMENT = st.builds(
    Segment,
    steps=st.sampled_from([3, 20, 60, 150]),
    speed_rpm=st.one_of(
        st.none(),
        st.none(),
        st.sampled_from([0.0, LIMIT - 0.125, LIMIT, LIMIT + 0.125, 300.0, 600.0, 900.0, 1500.0]),
        st.floats(0.0, 3000.0),
    ),
    pinion=st.sampled_from([None, None, True, False]),
    key=st.sampled_from([1, 1, 1, 2, 2, 0]),
    lever=st.booleans(),
    joystick=st.sampled_from([0.0, 0.0, 0.5, -1.0]),
    battery_V=st.sampled_from([12.6, 12.6, 11.0, 9.5]),
    dropped=st.one_of(st.just(frozenset()), st.just(frozenset()), st.frozensets(st.sampled_from(REQUIRED), max_size=2)),
    corrupt=st.one_of(st.none(), st.none(), st.sampled_from(PROTECTED)),
    corruption=st.sampled_from(["bad_crc", "out_of_range"]),
    every=st.sampled_from([1, 3, 10]),
)


class Bus:
    """The plant side of the bus and what the node was sent, as the test knows it."""

    def __init__(self) -> None:
        self.node = _node()
        self.tx = Transmitter(CODEC, "PLANT")
        self.k = 0
        self.speed = 0.0
        self.meshed = False
        self.cmd = {"SolenoidCmd": 0, "StarterTorqueCmd": 0.0, "InjectionEnable": 0, "FuelMassCmd": 0.0}
        self.last_valid: dict[str, float] = {}  # message -> time of its last frame sent intact
        self.last_reject: dict[str, float] = {}  # message -> the node's time when a corrupted frame reached it
        self.seen: dict[str, dict[str, float]] = {}  # message -> signals of its last intact frame
        self.sent_of: dict[str, int] = {}
        self.t = 0.0  # the time of the last tick

    def now(self) -> float:
        return self.k * DT

    def _send(self, name: str, values: dict[str, float], seg: Segment) -> None:
        t = self.now()
        msg = self.tx.frame(name, values, t)
        n = self.sent_of[name] = self.sent_of.get(name, 0) + 1
        if seg.corrupt == name and n % seg.every == 0:
            data = bytearray(msg.data)
            if seg.corruption == "bad_crc":
                data[0] ^= 0x5A
            else:  # a CRC-correct frame with a signal beyond its DBC range
                sig = DBC.get_message_by_name(name).get_signal_by_name(OUT_OF_RANGE[name])
                raw = int.from_bytes(data, "little") | (((1 << sig.length) - 1) << sig.start)
                data = bytearray(raw.to_bytes(8, "little"))
                data[0] = e2e_crc(msg.arbitration_id, data)
                assert DBC.decode_message(msg.arbitration_id, bytes(data), decode_choices=False)[sig.name] > sig.maximum
            msg.data = data
            self.node.on_frame(msg)
            self.last_reject[name] = self.node.now_s
            return
        self.node.on_frame(msg)
        self.last_valid[name] = t
        self.seen[name] = DBC.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)

    def step(self, seg: Segment) -> dict[str, float]:
        """One control period: the plant's frames of this period, then the node's tick; the decoded command."""
        c = self.cmd
        if seg.speed_rpm is not None:
            self.speed = seg.speed_rpm
        elif c["InjectionEnable"] and self.speed > 150.0:
            self.speed += (900.0 - self.speed) * 0.02
        elif c["SolenoidCmd"] and self.meshed:
            self.speed += (260.0 - self.speed) * 0.02 + c["StarterTorqueCmd"] * 0.5
        else:
            self.speed = max(0.0, self.speed - 1.4)
        self.meshed = bool(c["SolenoidCmd"]) if seg.pinion is None else seg.pinion
        t = self.now()
        due = {name for name in REQUIRED if name not in seg.dropped and self.k % round(PERIOD[name] / DT) == 0}
        if "PLANT_CRANK" in due:
            angle = (self.speed * 6.0 * t) % 720.0
            self._send("PLANT_CRANK", {"CrankSync": 1, "CrankAngle": angle, "EngineSpeedHr": min(self.speed, 4000.0), "PlantStep": self.k & 0xFFFF}, seg)
        if "PLANT_ELEC" in due:
            starter_A = 300.0 if c["SolenoidCmd"] else 0.0
            self._send(
                "PLANT_ELEC",
                {
                    "SolenoidFb": int(bool(c["SolenoidCmd"])),
                    "PinionEngaged": int(self.meshed),
                    "WatchdogTripped": 0,
                    "StarterCurrent": starter_A,
                    "BatteryVoltage": seg.battery_V,
                    "BatteryCurrent": starter_A,
                    "StarterSpeed": min(self.speed * 11.0, 20000.0) if self.meshed else 0.0,
                },
                seg,
            )
        if "PLANT_OPERATOR" in due:
            self._send(
                "PLANT_OPERATOR",
                {"LockLever": int(seg.lever), "SeatSwitch": 1, "KeySwitch": seg.key, "JoyLeftX": seg.joystick, "JoyLeftY": 0.0,
                 "JoyRightX": 0.0, "JoyRightY": 0.0, "TravelLeft": 0.0, "TravelRight": 0.0},
                seg,
            )
        if "PLANT_MACHINE" in due:
            self._send(
                "PLANT_MACHINE",
                {"HydraulicDemand": 0.0, "AlternatorCurrent": 0.0, "AmbientTemp": 20.0, "CmdFramesRejected": 0, "DeadlineMisses": 0,
                 "IdConflict": 0, "CmdUntrusted": 0, "IdConflictCount": 0},
                seg,
            )
        if "ET1" in due:
            self.node.on_frame(self.tx.frame("ET1", {"EngCoolantTemp": 85.0}, t))
            self.last_valid["ET1"] = t
        frames = self.node.tick(now_s=t)
        cmds = [f for f in frames if f.arbitration_id == DBC.get_message_by_name("SUP_ENGINE_CMD").frame_id]
        assert len(cmds) == 1
        self.cmd = DBC.decode_message(cmds[0].arbitration_id, bytes(cmds[0].data), decode_choices=False)
        self.t = t
        self.k += 1
        return self.cmd

    def stale(self, name: str) -> bool:
        """Surely stale for the node at the last tick: no intact frame for longer than the monitor
        allows (one period of margin; a frame the node rejected for its counter only makes it staler)."""
        last = self.last_valid.get(name)
        return last is None or self.t - last > STALE_AFTER * PERIOD[name] + DT

    def invalid(self) -> bool:
        """A corrupted frame of a required message reached the node within ``invalid_hold_s`` of the last tick."""
        return any(self.t - t <= HOLD for t in self.last_reject.values())


def _run(segments: list[Segment], check) -> None:  # noqa: ANN001
    bus = Bus()
    for seg in segments:
        for _ in range(seg.steps):
            check(bus, bus.step(seg))


def _starter_on(cmd: dict[str, float]) -> bool:
    return bool(cmd["SolenoidCmd"]) or cmd["StarterTorqueCmd"] > 0.0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=st.lists(SEGMENT, min_size=1, max_size=8))
def test_sup_engine_cmd_never_meshes_the_pinion_above_the_engage_limit(segments: list[Segment]) -> None:
    def check(bus: Bus, cmd: dict[str, float]) -> None:
        speed = bus.seen.get("PLANT_CRANK", {}).get("EngineSpeedHr", 0.0)
        if _starter_on(cmd) and speed > LIMIT:
            assert bus.seen.get("PLANT_ELEC", {}).get("PinionEngaged") == 1, f"starter commanded at {speed} rpm with the pinion not meshed"
            event("starter on above the limit, pinion meshed")
        elif _starter_on(cmd):
            event("starter on at or below the limit")

    _run(segments, check)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=st.lists(SEGMENT, min_size=1, max_size=8))
def test_sup_engine_cmd_never_starts_on_stale_or_invalid_inputs_nor_fuels_on_a_stale_crank(segments: list[Segment]) -> None:
    def check(bus: Bus, cmd: dict[str, float]) -> None:
        stale = [name for name in REQUIRED if bus.stale(name)]
        if stale or bus.invalid():
            assert not _starter_on(cmd), f"starter commanded with stale {stale} / invalid {bus.invalid()} inputs"
            event("inputs stale or invalid: starter off")
        if bus.stale("PLANT_CRANK"):
            assert cmd["InjectionEnable"] == 0 and cmd["FuelMassCmd"] == 0.0
            event("crank signal stale: no fuel")
        elif cmd["InjectionEnable"]:
            event("fuelled")

    _run(segments, check)


def test_the_gate_lets_a_key_start_through_on_good_inputs() -> None:
    """The gate is not simply closed: with fresh, valid inputs a key start from rest cranks."""
    bus = Bus()
    seg = Segment(200, None, None, 2, True, 0.0, 12.6, frozenset(), None, "bad_crc", 1)
    cmds = [bus.step(seg) for _ in range(seg.steps)]
    assert any(c["SolenoidCmd"] for c in cmds)


@pytest.mark.parametrize("signal,field", [("StarterTorqueCmd", "starter_torque_cmd_Nm"), ("FuelMassCmd", "fuel_mass_mg_per_stroke")])
def test_commands_beyond_the_dbc_range_are_saturated_to_it(signal: str, field: str) -> None:
    """A start manager asking for more than the DBC can carry gets the DBC's maximum on the bus."""
    bus = Bus()
    seg = Segment(1, 0.0, True, 2, True, 0.0, 12.6, frozenset(), None, "bad_crc", 1)
    for _ in range(30):  # fresh inputs, key start: cranking with the starter permitted
        bus.step(seg)
    huge = {"starter_torque_cmd_Nm": 0.0, "fuel_mass_mg_per_stroke": 0.0, field: 1.0e6}
    bus.node.start.update = lambda meas, t=None: command(True, StarterMode.TORQUE, huge["starter_torque_cmd_Nm"], True, huge["fuel_mass_mg_per_stroke"])  # type: ignore[method-assign]
    cmd = bus.step(seg)
    assert cmd[signal] == DBC.get_message_by_name("SUP_ENGINE_CMD").get_signal_by_name(signal).maximum
    assert math.isfinite(cmd[signal])
