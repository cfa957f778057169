"""The plant's CAN adapter: sensor readings -> frames, command frames -> actuator commands.

Pure of I/O: :class:`PlantNode` never touches a bus.  It takes received frames
through :meth:`PlantNode.on_frame` and returns the frames to send from
:meth:`PlantNode.step`; the bus loop (in-process harness, lockstep or real-time
process) moves them.  Time is the plant's simulated time, which is also the
timestamp of every frame it builds.

Per control step ``k`` the plant

1. takes the last accepted ``SUP_ENGINE_CMD`` that arrived since step ``k-1``
   (or None: the actuator watchdog in :class:`plant_sim.plant.Plant` counts the
   misses and goes safe after ``actuators.watchdog_periods``);
2. advances the powertrain by one control period;
3. returns the frames due at the new time (each at its DBC cycle time),
   ``PLANT_CRANK`` last - it carries the step counter and is the supervisor's
   tick.

Hostile traffic (issue 15): the receive path (:class:`ess.receive.Receiver`) knows the
identifiers only the plant sends; one received that the plant did not send is an identifier
conflict, counted and reported on ``PLANT_MACHINE`` (``IdConflict``, ``IdConflictCount``).  When
the ``SUP_ENGINE_CMD`` stream is untrusted (its counter-fault rate above the limit: a second
sender answering the supervisor's commands, or a broken one), the actuators take the watchdog's
safe command (solenoid off, starter torque 0, no fuel) at once, not after the watchdog's misses,
until the stream is clean again; ``PLANT_MACHINE.CmdUntrusted`` says so.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

import can

from ess import frozen
from ess.messages import MessageCodec, Transmitter
from ess.operator import OperatorControls, hands_off
from ess.receive import BusConfig, Decoded, Receiver, Rejected
from plant_sim.electrical import key_on_loads
from plant_sim.plant import SAFE_COMMAND, ActuatorCommand, Plant, PlantInputs, SensorReadings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OperatorFrame:
    """What the operator (``PLANT_OPERATOR``) and the machine (``PLANT_MACHINE``, the crank load) do at one instant."""

    controls: OperatorControls
    hydraulic_demand_frac: float
    load_torque_Nm: float
    ambient_temp_C: float


class OperatorSource(Protocol):
    """Plays the operator and the machine: what they do at time ``t_s``."""

    def __call__(self, t_s: float, engine_speed_rpm: float) -> OperatorFrame: ...


def idle_operator(ambient_temp_C: float = 25.0, key: int = 1) -> OperatorSource:
    """An operator who sits with the key on, hands off, lock lever engaged, no demand."""

    frame = OperatorFrame(hands_off(key), 0.0, 0.0, ambient_temp_C)

    def at(t_s: float, engine_speed_rpm: float) -> OperatorFrame:  # noqa: ARG001
        return frame

    return at


def _signal_ranges(codec: MessageCodec, message: str) -> dict[str, tuple[float, float]]:
    """The DBC ``[min, max]`` of every signal of ``message``."""
    return {s.name: codec.signal_range(message, s.name) for s in codec.by_name[message].signals}


def _signal_scale(codec: MessageCodec, message: str, signal: str) -> float:
    """The DBC resolution (scale) of one signal."""
    return next(float(s.scale) for s in codec.by_name[message].signals if s.name == signal)


def _clip(x: float, lo: float, hi: float) -> float:
    if not math.isfinite(x):
        return lo
    return lo if x < lo else hi if x > hi else x


def command_from_signals(sig: dict[str, float | int | None]) -> ActuatorCommand:
    """``SUP_ENGINE_CMD`` signals -> the plant's actuator command."""
    return frozen.build(  # every field in order (tests/system/test_frozen_records.py); the mode is always valid
        ActuatorCommand,
        {
            "solenoid": bool(sig["SolenoidCmd"]),
            "starter_mode": "torque" if sig["StarterMode"] == 1 else "battery",
            "starter_torque_cmd_Nm": float(sig["StarterTorqueCmd"] or 0.0),
            "injection_enable": bool(sig["InjectionEnable"]),
            "fuel_mass_mg_per_stroke": float(sig["FuelMassCmd"] or 0.0),
        },
    )


class PlantNode:
    """The plant simulator as a CAN node (frames in, frames out, no I/O).

    Parameters
    ----------
    plant
        The powertrain.
    codec
        The project's DBC codec.
    operator
        Plays the operator and the machine (see :class:`OperatorSource`).
    control_period_s
        The plant's step; the supervisor answers every step.
    lockstep
        True: a command is taken only if its ``StepEcho`` equals the step just
        published (deterministic, the plant is the time master).  False (real
        time): the latest valid command is taken whatever its echo.
    alternator_vref_V, alternator_enable
        Plant inputs that no frame carries (regulator set point; test case 1
        of Table 3 runs with the alternator belt off).
    """

    def __init__(
        self,
        plant: Plant,
        codec: MessageCodec,
        operator: OperatorSource,
        control_period_s: float = 0.002,
        *,
        lockstep: bool = True,
        max_counter_delta: int = 3,
        alternator_vref_V: float = 14.2,
        alternator_enable: bool = True,
        bus_cfg: BusConfig | None = None,
    ) -> None:
        self.plant = plant
        self.codec = codec
        self.operator = operator
        self.dt = control_period_s
        self.lockstep = lockstep
        self.alternator_vref_V = alternator_vref_V
        self.alternator_enable = alternator_enable
        self.tx = Transmitter(codec, "PLANT")
        # transmit saturation: every signal at its DBC [min, max]
        self._sat = {name: _signal_ranges(codec, name) for name, md in codec.by_name.items() if md.sender == "PLANT"}
        lo, hi = self._sat["PLANT_CRANK"]["CrankAngle"]
        # the angle wraps at the DBC max (720 deg = 0): at most one resolution step below it
        self._crank_angle_range = (lo, hi - _signal_scale(codec, "PLANT_CRANK", "CrankAngle"))
        self._speed_hr_range = self._sat["PLANT_CRANK"]["EngineSpeedHr"]
        # the [min, max] of every signal _slow_frames saturates, flattened once (message order)
        sat = self._sat
        self._lim_elec = tuple(sat["PLANT_ELEC"][k] for k in ("StarterCurrent", "BatteryVoltage", "BatteryCurrent", "StarterSpeed"))
        self._lim_op = tuple(sat["PLANT_OPERATOR"][k] for k in ("JoyLeftX", "JoyLeftY", "JoyRightX", "JoyRightY", "TravelLeft", "TravelRight"))
        self._lim_machine = tuple(sat["PLANT_MACHINE"][k] for k in ("HydraulicDemand", "AlternatorCurrent", "AmbientTemp"))
        self._lim_eec1 = sat["EEC1"]["EngineSpeed"]
        self._lim_lfe1 = sat["LFE1"]["FuelRate"]
        self._lim_et1 = sat["ET1"]["EngCoolantTemp"]
        self._lim_vep1 = tuple(sat["VEP1"][k] for k in ("NetBatteryCurrent", "AlternatorCurrentJ", "ChargingSysPotential", "BatteryPotential"))
        self._periods = {name: self.codec.by_name[name].cycle_time_s for name in self._sat}
        self._diesel_kg_per_L = plant.params.combustion.diesel_density_kg_per_L
        self._loads = plant.params.key_on_loads
        self._ac_since: float | None = None  # since when the engine turns at the A/C engage speed
        accept = {"SUP_ENGINE_CMD", "SUP_ESS_STATUS"}
        if bus_cfg is None:  # the receive path's defaults (those of config/bus.toml)
            self.rx = Receiver(codec, max_counter_delta=max_counter_delta, accept=accept, own_sender="PLANT")
        else:
            self.rx = Receiver.from_config(codec, bus_cfg, accept=accept, own_sender="PLANT")
        self._untrusted_answer = False  # an untrusted SUP_ENGINE_CMD arrived since the last step
        self.untrusted_steps = 0  # steps taken with the safe command because SUP_ENGINE_CMD was untrusted
        self._untrusted_logged = False
        self.step_k = 0
        self.t_s = 0.0
        self._pending: ActuatorCommand | None = None
        self._cmd_key: tuple[float | int | None, ...] | None = None  # the signals of the last command built
        self._cmd_last: ActuatorCommand | None = None
        self.last_status: dict[str, float | int | None] | None = None
        self.deadline_misses = 0
        self.stale_echoes = 0
        self._next_due: dict[str, float] = {name: 0.0 for name, md in codec.by_name.items() if md.sender == "PLANT"}
        self._next_slow = 0.0  # earliest next due time of the messages other than PLANT_CRANK
        self._conflict_sent = False  # an identifier conflict has been reported on PLANT_MACHINE (issue 15)
        self._fuel_g_prev = 0.0
        self._fuel_t_prev = 0.0
        self._fuel_rate_L_h = 0.0
        self.last_readings: SensorReadings | None = None
        self.last_operator: OperatorFrame | None = None
        self._inputs: PlantInputs | None = None

    # ------------------------------------------------------------------ receive
    def on_frame(self, msg: can.Message) -> Decoded | Rejected | None:
        r = self.rx.receive(msg, self.t_s)
        if isinstance(r, Rejected):
            if r.reason == "untrusted" and r.name == "SUP_ENGINE_CMD":
                self._untrusted_answer = True  # the step is answered: with the safe command
        elif isinstance(r, Decoded):
            if r.name == "SUP_ENGINE_CMD":
                sig = r.signals
                if self.lockstep and int(sig["StepEcho"]) != (self.step_k & 0xFFFF):
                    self.stale_echoes += 1
                else:
                    # the same command as the last one (all but the echo equal) is the same record:
                    # the plant then skips refilling its actuator inputs (Plant.step)
                    key = (sig["SolenoidCmd"], sig["StarterMode"], sig["StarterTorqueCmd"], sig["InjectionEnable"], sig["FuelMassCmd"])
                    if key != self._cmd_key:
                        self._cmd_key, self._cmd_last = key, command_from_signals(sig)
                    self._pending = self._cmd_last
            elif r.name == "SUP_ESS_STATUS":
                self.last_status = r.signals
        return r

    @property
    def command_pending(self) -> bool:
        return self._pending is not None or self._untrusted_answer

    # ------------------------------------------------------------------ step
    def step(self, periods: int = 1) -> list[can.Message]:
        """Advance ``periods`` control periods with the command that arrived; return the frames due.

        ``periods > 1`` is a coarse step (long steady stretches of a duty cycle):
        the powertrain advances once by ``periods * control_period_s``, the step
        counter by ``periods``, and each message is sent at most once.
        """
        cmd = self._pending
        self._pending = None
        self._untrusted_answer = False
        if self.rx.is_untrusted("SUP_ENGINE_CMD", self.t_s):
            if not self._untrusted_logged:
                self._untrusted_logged = True
                log.warning("t=%.3f s SUP_ENGINE_CMD untrusted (counter faults): actuators in the watchdog's safe state", self.t_s)
            cmd = SAFE_COMMAND
            self.untrusted_steps += 1
        elif self._untrusted_logged:
            self._untrusted_logged = False
            log.warning("t=%.3f s SUP_ENGINE_CMD trusted again (free of counter faults)", self.t_s)
        if cmd is None and self.step_k > 0:  # step 0 has nothing to answer yet
            self.deadline_misses += 1
        speed = self.last_readings.engine_speed_rpm if self.last_readings is not None else 0.0
        op = self.operator(self.t_s, speed)
        # key-on electrical loads and the A/C compressor on the crank (docs/MODEL.md eq. (39c))
        if speed >= self._loads.ac_engage_speed_min_rpm:  # time at or above the A/C engage speed
            self._ac_since = self.t_s if self._ac_since is None else self._ac_since
        else:
            self._ac_since = None
        running_s = -1.0 if self._ac_since is None else self.t_s - self._ac_since
        i_load, tau_ac = key_on_loads(self._loads, op.controls.key >= 1, op.ambient_temp_C, running_s)
        load = op.load_torque_Nm + tau_ac
        inputs = self._inputs
        if (
            inputs is None
            or inputs.load_torque_Nm != load
            or inputs.electrical_load_A != i_load
            or inputs.ambient_temp_C != op.ambient_temp_C
            or inputs.alternator_enable != self.alternator_enable
            or inputs.alternator_vref_V != self.alternator_vref_V
        ):  # a new record only when an input changed (the plant refills its inputs when it gets one)
            inputs = self._inputs = PlantInputs(
                load_torque_Nm=load,
                alternator_enable=self.alternator_enable,
                alternator_vref_V=self.alternator_vref_V,
                ambient_temp_C=op.ambient_temp_C,
                electrical_load_A=i_load,
            )
        readings = self.plant.step(cmd, inputs, self.dt * periods)
        self.step_k += periods
        self.t_s = self.step_k * self.dt
        self.last_readings = readings
        self.last_operator = op
        frames = self._frames(readings, op)
        self.rx.sent(frames)
        return frames

    def _due(self, name: str) -> bool:
        if self.t_s + 1e-9 >= self._next_due[name]:
            period = self._periods[name]
            # keep the grid: next due is the next multiple of the period after now
            self._next_due[name] = (math.floor(self.t_s / period + 1e-6) + 1) * period
            return True
        return False

    def _frames(self, r: SensorReadings, op: OperatorFrame) -> list[can.Message]:
        t = self.t_s
        out: list[can.Message] = []
        conflict = self.rx.conflict(t)
        if conflict and not self._conflict_sent:
            # a new identifier conflict (e.g. a forged PLANT_OPERATOR) goes out on PLANT_MACHINE at
            # once, as a J1939 message "on change", not at its next 100 ms slot: the supervisor holds
            # its safe side within a period instead of acting on the forged frame for 50 periods
            self._next_due["PLANT_MACHINE"] = t
            self._next_slow = t
        self._conflict_sent = conflict
        if t + 1e-9 >= self._next_slow:  # one of the slower messages is due
            self._slow_frames(r, op, out)
            self._next_slow = min(v for k, v in self._next_due.items() if k != "PLANT_CRANK")
        angle = r.crank_angle_deg
        synced = angle is not None and math.isfinite(angle)
        self._due("PLANT_CRANK")
        out.append(
            self.tx.frame(
                "PLANT_CRANK",
                {
                    "CrankSync": int(synced),
                    "CrankAngle": _clip(angle, *self._crank_angle_range) if synced else 0.0,
                    "EngineSpeedHr": _clip(r.engine_speed_rpm, *self._speed_hr_range),
                    "PlantStep": self.step_k & 0xFFFF,
                },
                t,
            )
        )
        return out

    def _slow_frames(self, r: SensorReadings, op: OperatorFrame, out: list[can.Message]) -> None:
        """The messages other than PLANT_CRANK that are due now, appended to ``out``."""
        t = self.t_s
        frame = self.tx.frame
        due = self._due
        clip = _clip
        if due("PLANT_ELEC"):
            (c_lo, c_hi), (v_lo, v_hi), (i_lo, i_hi), (s_lo, s_hi) = self._lim_elec
            out.append(
                frame(
                    "PLANT_ELEC",
                    {
                        "SolenoidFb": int(r.solenoid_feedback),
                        "PinionEngaged": int(r.pinion_engaged),
                        "WatchdogTripped": int(r.watchdog_tripped),
                        "StarterCurrent": clip(r.starter_current_A, c_lo, c_hi),
                        "BatteryVoltage": clip(r.battery_voltage_V, v_lo, v_hi),
                        "BatteryCurrent": clip(r.battery_current_A, i_lo, i_hi),
                        "StarterSpeed": clip(r.starter_speed_rpm, s_lo, s_hi),
                    },
                    t,
                )
            )
        if due("PLANT_OPERATOR"):
            c = op.controls
            (lx0, lx1), (ly0, ly1), (rx0, rx1), (ry0, ry1), (tl0, tl1), (tr0, tr1) = self._lim_op
            out.append(
                frame(
                    "PLANT_OPERATOR",
                    {
                        "LockLever": int(c.lock_lever_engaged),
                        "SeatSwitch": int(c.seat_occupied),
                        "KeySwitch": int(c.key),
                        "JoyLeftX": clip(c.joystick_left_x, lx0, lx1),
                        "JoyLeftY": clip(c.joystick_left_y, ly0, ly1),
                        "JoyRightX": clip(c.joystick_right_x, rx0, rx1),
                        "JoyRightY": clip(c.joystick_right_y, ry0, ry1),
                        "TravelLeft": clip(c.travel_left, tl0, tl1),
                        "TravelRight": clip(c.travel_right, tr0, tr1),
                    },
                    t,
                )
            )
        if due("PLANT_MACHINE"):
            (h_lo, h_hi), (a_lo, a_hi), (t_lo, t_hi) = self._lim_machine
            rx = self.rx
            out.append(
                frame(
                    "PLANT_MACHINE",
                    {
                        "HydraulicDemand": clip(op.hydraulic_demand_frac, h_lo, h_hi),
                        "AlternatorCurrent": clip(r.alternator_current_A, a_lo, a_hi),
                        "AmbientTemp": clip(op.ambient_temp_C, t_lo, t_hi),
                        "CmdFramesRejected": rx.rejected_total & 0xFF,
                        "DeadlineMisses": self.deadline_misses & 0xFF,
                        "IdConflict": int(rx.conflict(t)),
                        "CmdUntrusted": int(rx.is_untrusted("SUP_ENGINE_CMD", t)),
                        "IdConflictCount": rx.conflicts_total & 0xF,
                    },
                    t,
                )
            )
        if due("EEC1"):
            if r.pinion_engaged:
                starter_mode = 2
            elif r.solenoid_feedback:
                starter_mode = 1
            else:
                starter_mode = 0
            out.append(
                frame(
                    "EEC1",
                    {
                        "EngineSpeed": clip(abs(r.engine_speed_rpm), *self._lim_eec1),
                        "SrcAddrCtrlDev": 0x27,
                        "EngStarterMode": starter_mode,
                    },
                    t,
                )
            )
        if due("LFE1"):
            dt = t - self._fuel_t_prev
            if dt > 0:
                self._fuel_rate_L_h = max(0.0, (r.fuel_used_g - self._fuel_g_prev) / dt) * 3600.0 / (self._diesel_kg_per_L * 1000.0)
            self._fuel_g_prev, self._fuel_t_prev = r.fuel_used_g, t
            out.append(frame("LFE1", {"FuelRate": clip(self._fuel_rate_L_h, *self._lim_lfe1)}, t))
        if due("ET1"):
            out.append(frame("ET1", {"EngCoolantTemp": clip(r.coolant_temp_C, *self._lim_et1)}, t))
        if due("VEP1"):
            (n_lo, n_hi), (j_lo, j_hi), (p_lo, p_hi), (b_lo, b_hi) = self._lim_vep1
            out.append(
                frame(
                    "VEP1",
                    {
                        "NetBatteryCurrent": clip(-r.battery_current_A, n_lo, n_hi),
                        "AlternatorCurrentJ": clip(r.alternator_current_A, j_lo, j_hi),
                        "ChargingSysPotential": clip(r.battery_voltage_V, p_lo, p_hi),
                        "BatteryPotential": clip(r.battery_voltage_V, b_lo, b_hi),
                    },
                    t,
                )
            )
