"""What the monitor knows: every frame through the project's own receive path, a snapshot in words.

:class:`MonitorState` feeds each frame to :class:`ess.receive.Receiver` (so a frame is rejected
and counted exactly as the supervisor would reject and count it) and the accepted ones to a
:class:`ess.receive.ReceiveMonitor` (age and staleness against the DBC cycle times).  Time is the
frames' timestamps and the ``now`` the caller passes - nothing here reads a clock.
:meth:`MonitorState.snapshot` says what an engineer looks at: the ESS state and how long it has
been in it, each inhibit reason and the last restart reason in words, engine speed, battery, SoC
estimate, the starter, per-message rate, age and rejections, and the active faults.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import can

from ess.messages import MessageCodec
from ess.receive import REASONS, Decoded, Receiver, ReceiveMonitor, Rejected
from sim.words import INHIBIT_WORDS, PHASE_WORDS, RESTART_WORDS, STATE_WORDS
from supervisor.codes import EssState, InhibitReason, RestartReason, StartPhase, StarterMode, inhibit_signal

__all__ = ["MessageRow", "Snapshot", "MonitorState", "RATE_WINDOW_S"]

#: the per-message rate is counted over the frames of the last this many seconds
RATE_WINDOW_S = 2.0


@dataclass(frozen=True)
class MessageRow:
    name: str
    period_s: float  # the DBC cycle time (0 = event-driven)
    accepted: int
    rate_hz: float | None  # accepted frames per second over the last RATE_WINDOW_S (over what there is when heard for less); None before two frames
    age_s: float | None  # since the last accepted frame; None when never received
    stale: bool  # older than the receive path's stale limit
    rejected: dict[str, int]  # reason -> count


@dataclass(frozen=True)
class Snapshot:
    """Everything the screen shows, at time ``now_s`` (None where nothing has been received)."""

    now_s: float
    frames: int
    ess_state: str | None
    ess_state_code: int | None
    time_in_state_s: float | None
    time_in_state_at_least: bool  # the state was already on when the monitor joined
    inhibits: list[str]
    restart_reason: str | None
    engine_speed_rpm: float | None
    battery_voltage_V: float | None
    battery_current_A: float | None
    soc_estimate: float | None
    stop_count: int | None
    starter: list[str]
    start_phase: str | None
    operator: list[str]
    messages: list[MessageRow]
    rejected_total: int
    rejected_by_reason: dict[str, int]
    unknown_ids: int
    faults: list[str] = field(default_factory=list)


def _name(enum: type, code: int | None, words: dict) -> str | None:
    if code is None:
        return None
    try:
        e = enum(int(code))
    except ValueError:
        return f"unknown code {int(code)}"
    return f"{e.name} - {words[e]}"


class MonitorState:
    """The monitor's picture of the bus, built from frames (pure: no clock, no I/O)."""

    def __init__(self, codec: MessageCodec, *, max_counter_delta: int = 3, stale_after_periods: int = 3) -> None:
        self.codec = codec
        self.rx = Receiver(codec, max_counter_delta=max_counter_delta)
        periods = {n: md.cycle_time_s for n, md in codec.by_name.items() if md.cycle_time_s > 0}
        self.mon = ReceiveMonitor(periods, stale_after_periods)
        self.names = list(codec.by_name)
        self._times: dict[str, deque[float]] = {n: deque() for n in self.names}
        self.latest: dict[str, Decoded] = {}
        self._first: dict[str, float] = {}  # first accepted frame of each message
        self.frames = 0
        self.t_first: float | None = None
        self.t_last: float | None = None
        self._state: int | None = None
        self._state_since: float | None = None
        self._state_seen_enter = False

    # -------------------------------------------------------------- input

    def feed(self, msg: can.Message) -> Decoded | Rejected | None:
        """One frame off the bus (or out of a trace): through the receive path, into the picture."""
        self.frames += 1
        ts = float(msg.timestamp or 0.0)
        if self.t_first is None:
            self.t_first = ts
        self.t_last = ts if self.t_last is None else max(self.t_last, ts)
        d = self.rx.receive(msg)
        if isinstance(d, Decoded):
            self.mon.update(d)
            self.latest[d.name] = d
            q = self._times[d.name]
            self._first.setdefault(d.name, d.timestamp)
            q.append(d.timestamp)
            while q and q[0] <= d.timestamp - RATE_WINDOW_S + 1e-6:  # the window (t - W, t]
                q.popleft()
            if d.name == "SUP_ESS_STATUS":
                st = int(d.signals["EssState"])
                if st != self._state:
                    self._state_seen_enter = self._state is not None
                    self._state, self._state_since = st, d.timestamp
        return d

    # -------------------------------------------------------------- output

    def _sig(self, msg: str, sig: str) -> float | None:
        d = self.latest.get(msg)
        return None if d is None else float(d.signals[sig])

    def snapshot(self, now_s: float | None = None) -> Snapshot:
        """The picture at ``now_s`` (default: the latest frame's timestamp)."""
        now = now_s if now_s is not None else (self.t_last if self.t_last is not None else 0.0)
        status = self.latest.get("SUP_ESS_STATUS")
        inhibits: list[str] = []
        restart = soc = stops = phase = None
        if status is not None:
            sg = status.signals
            inhibits = [f"{b.name}: {INHIBIT_WORDS[b]}" for b in INHIBIT_WORDS if int(sg.get(inhibit_signal(b), 0))]
            restart = _name(RestartReason, int(sg["RestartReason"]), RESTART_WORDS)
            soc = float(sg["SocEstimate"])
            stops = int(sg["StopCount"])
            phase = _name(StartPhase, int(sg["StartPhase"]), PHASE_WORDS)
        speed = self._sig("PLANT_CRANK", "EngineSpeedHr")
        if speed is None or self.mon.is_stale("PLANT_CRANK", now):
            speed = self._sig("EEC1", "EngineSpeed") if "EEC1" in self.latest else speed
        return Snapshot(
            now_s=now,
            frames=self.frames,
            ess_state=_name(EssState, self._state, STATE_WORDS),
            ess_state_code=self._state,
            time_in_state_s=None if self._state_since is None else max(0.0, now - self._state_since),
            time_in_state_at_least=not self._state_seen_enter,
            inhibits=inhibits,
            restart_reason=restart,
            engine_speed_rpm=speed,
            battery_voltage_V=self._sig("PLANT_ELEC", "BatteryVoltage"),
            battery_current_A=self._sig("PLANT_ELEC", "BatteryCurrent"),
            soc_estimate=soc,
            stop_count=stops,
            starter=self._starter(),
            start_phase=phase,
            operator=self._operator(),
            messages=self._messages(now),
            rejected_total=self.rx.rejected_total,
            rejected_by_reason={r: n for r, n in self.rx.rejected_by_reason().items() if n},
            unknown_ids=sum(n for (k, r), n in self.rx.rejected.items() if r == "unknown_id"),
            faults=self._faults(now, status),
        )

    def _starter(self) -> list[str]:
        out = []
        cmd, elec, st = self.latest.get("SUP_ENGINE_CMD"), self.latest.get("PLANT_ELEC"), self.latest.get("SUP_ESS_STATUS")
        if cmd is not None:
            c = cmd.signals
            mode = StarterMode(int(c["StarterMode"])).name if int(c["StarterMode"]) in (0, 1) else str(c["StarterMode"])
            out.append(
                f"command: solenoid {'ON' if int(c['SolenoidCmd']) else 'off'}, mode {mode}, torque {float(c['StarterTorqueCmd']):.1f} N m, "
                f"injection {'on' if int(c['InjectionEnable']) else 'OFF'} ({float(c['FuelMassCmd']):.1f} mg)"
            )
        if elec is not None:
            e = elec.signals
            out.append(
                f"plant: solenoid {'energised' if int(e['SolenoidFb']) else 'off'}, pinion {'ENGAGED' if int(e['PinionEngaged']) else 'out'}, "
                f"current {float(e['StarterCurrent']):.0f} A, speed {float(e['StarterSpeed']):.0f} rpm"
            )
        if st is not None:
            out.append(f"ESS starter permission: {'yes' if int(st.signals['StarterPermitted']) else 'no'}")
        return out

    def _operator(self) -> list[str]:
        op, mach = self.latest.get("PLANT_OPERATOR"), self.latest.get("PLANT_MACHINE")
        out = []
        if op is not None:
            o = op.signals
            key = {0: "OFF", 1: "RUN", 2: "START"}.get(int(o["KeySwitch"]), str(o["KeySwitch"]))
            joy = max(abs(float(o[k])) for k in ("JoyLeftX", "JoyLeftY", "JoyRightX", "JoyRightY", "TravelLeft", "TravelRight"))
            out.append(
                f"key {key}, lock lever {'engaged' if int(o['LockLever']) else 'RELEASED'}, seat {'occupied' if int(o['SeatSwitch']) else 'EMPTY'}, "
                f"largest control deflection {100 * joy:.0f} %"
            )
        if mach is not None:
            out.append(f"hydraulic demand {100 * float(mach.signals['HydraulicDemand']):.0f} %, ambient {float(mach.signals['AmbientTemp']):.0f} degC")
        et = self.latest.get("ET1")
        if et is not None:
            out.append(f"coolant {float(et.signals['EngCoolantTemp']):.0f} degC")
        return out

    def _messages(self, now: float) -> list[MessageRow]:
        rej: dict[str, dict[str, int]] = {}
        for (name, reason), n in self.rx.rejected.items():
            rej.setdefault(name, {})[reason] = rej.get(name, {}).get(reason, 0) + n
        rows = []
        for n in self.names:
            q = self._times[n]
            while q and q[0] <= now - RATE_WINDOW_S + 1e-6:
                q.popleft()
            first = self._first.get(n)
            rate = None
            if first is not None and now - first >= RATE_WINDOW_S:
                rate = len(q) / RATE_WINDOW_S  # frames of the last window (0 when it fell silent)
            elif len(q) >= 2 and q[-1] > q[0]:
                rate = (len(q) - 1) / (q[-1] - q[0])  # heard for less than a window: over what there is
            last = self.mon.last_rx.get(n)
            period = self.codec.by_name[n].cycle_time_s
            rows.append(
                MessageRow(
                    name=n,
                    period_s=period,
                    accepted=self.rx.accepted[n],
                    rate_hz=rate,
                    age_s=None if last is None else max(0.0, now - last),
                    stale=self.mon.is_stale(n, now) if n in self.mon.periods_s else False,
                    rejected={r: rej[n][r] for r in REASONS if r in rej.get(n, {})},
                )
            )
        for name, reasons in rej.items():  # identifiers the DBC does not know
            if name not in self.codec.by_name:
                rows.append(MessageRow(name, 0.0, 0, None, None, False, dict(reasons)))
        return rows

    def _faults(self, now: float, status: Decoded | None) -> list[str]:
        out = []
        if self.frames == 0:
            return ["no frame received yet"]
        for n in ("SUP_ESS_STATUS", "SUP_ENGINE_CMD", "PLANT_CRANK", "PLANT_ELEC", "PLANT_OPERATOR"):
            if self.mon.is_stale(n, now):
                last = self.mon.last_rx.get(n)
                out.append(f"{n} stale: " + ("never received" if last is None else f"last accepted {now - last:.2f} s ago"))
        if status is not None:
            st = int(status.signals["EssState"])
            if st == EssState.FAULT:
                out.append("ESS in FAULT")
            if st == EssState.START_FAILED:
                out.append("ESS gave up a start (START_FAILED)")
            if int(status.signals.get(inhibit_signal(InhibitReason.FAULT), 0)):
                out.append("ESS reports a fault (InhFault)")
            if int(status.signals["InputsStale"]):
                out.append("the supervisor sees stale inputs")
            if not int(status.signals["EssEnabled"]):
                out.append("ESS disabled")
        elec = self.latest.get("PLANT_ELEC")
        if elec is not None and int(elec.signals["WatchdogTripped"]):
            out.append("plant actuator watchdog tripped: no command in time (starter off, no fuel)")
        mach = self.latest.get("PLANT_MACHINE")
        if mach is not None:
            if int(mach.signals["CmdFramesRejected"]):
                out.append(f"plant rejected {int(mach.signals['CmdFramesRejected'])} command frame(s) (rolling count)")
            if int(mach.signals["DeadlineMisses"]):
                out.append(f"plant missed {int(mach.signals['DeadlineMisses'])} command deadline(s) (rolling count)")
        if self.rx.rejected_total:
            out.append(f"{self.rx.rejected_total} frame(s) rejected by the receive path")
        return out
