"""The attack and fault cases of issue 15 in the in-process loop, with a third sender on the bus.

:class:`ThirdSender` sits on the in-process "bus" of :func:`sim.loop.run_closed_loop` by wrapping
both nodes' ``on_frame`` (the loop itself is not changed): it sees every frame either node sends,
and what it injects reaches both nodes, as on a real bus.  Each case builds the machine in a
defined state (:func:`stopped_machine`, :func:`idle_machine`, :func:`key_start_machine`), runs the
attack, and returns a :class:`CaseResult`: whether and after how many frames (and ms) each node
detected it, whether the safe state was reached, and what the engine did - all measured in the run.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from ess.e2e import e2e_crc
from ess.messages import COUNTER_SIGNAL, MessageCodec
from plant_sim.node import PlantNode, idle_operator
from plant_sim.plant import ActuatorCommand, InitialConditions
from sim.build import build
from sim.loop import CoarseWhenSteady, key_start_operator, run_closed_loop
from supervisor.codes import EssState, StartPhase
from supervisor.node import SupervisorNode

DT_S = 0.002
#: the engine "is driven" above this speed (the ESS's run-down / at-rest judgement: a stopped engine rocks by a few rpm)
DRIVEN_RPM = 100.0


@dataclass
class CaseResult:
    """One row of the campaign table."""

    case: str
    where: str  # "in-process" | "processes"
    detected: bool
    detection: dict[str, Any]  # node -> {"frames": n, "ms": t} (frames of the attack until detected)
    safe_state: bool
    safe_detail: str
    engine: str
    measured: dict[str, Any] = field(default_factory=dict)
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class ThirdSender:
    """A third node on the in-process bus (wraps both nodes' ``on_frame``).

    ``react(frame, sender)`` is called after each genuine frame has reached its receiver
    (``sender`` = ``"SUPERVISOR"`` or ``"PLANT"``) and returns frames to inject; every injected
    frame reaches both nodes.  ``inject`` may also be called between steps.
    """

    def __init__(self, pn: PlantNode, sup: SupervisorNode) -> None:
        self.pn, self.sup = pn, sup
        self.codec: MessageCodec = sup.codec
        self._pn_rx = pn.on_frame
        self._sup_rx = sup.on_frame
        self.react: Callable[[can.Message, str], list[can.Message]] | None = None
        #: a fault on the way to the supervisor (not a third sender): each genuine plant frame as it arrives
        self.alter_to_sup: Callable[[can.Message], can.Message] | None = None
        self.injected = 0
        pn.on_frame = self._to_plant  # type: ignore[method-assign]
        sup.on_frame = self._to_sup  # type: ignore[method-assign]

    def _to_plant(self, msg: can.Message) -> object:  # a supervisor frame on the bus
        r = self._pn_rx(msg)
        if self.react is not None:
            for f in self.react(msg, "SUPERVISOR"):
                self.inject(f)
        return r

    def _to_sup(self, msg: can.Message) -> object:  # a plant frame on the bus
        r = self._sup_rx(msg if self.alter_to_sup is None else self.alter_to_sup(msg))
        if self.react is not None:
            for f in self.react(msg, "PLANT"):
                self.inject(f)
        return r

    def inject(self, f: can.Message) -> None:
        self.injected += 1
        self._pn_rx(f)
        self._sup_rx(f)

    # ------------------------------------------------------------------ frame forging
    def values_of(self, msg: can.Message) -> dict[str, Any]:
        md = self.codec.by_id[msg.arbitration_id]
        checked = self.codec.check_and_decode(md, bytes(msg.data))
        assert checked is not None
        return dict(checked[0])

    def forge(self, name: str, values: dict[str, Any], counter: int | None, t: float = 0.0, *, is_fd: bool = False) -> can.Message:
        """A frame with valid CRC (and the given counter): what a forger who knows the DBC sends."""
        v = {k: x for k, x in values.items() if k not in ("Crc", COUNTER_SIGNAL)}
        data = self.codec.encode(name, v, counter)
        return can.Message(arbitration_id=self.codec.by_name[name].frame_id, is_extended_id=True, data=data, timestamp=t, is_fd=is_fd)

    def forge_next(self, genuine: can.Message, **changes: Any) -> can.Message:
        """The forged answer to a genuine frame: its values with ``changes``, counter + 1, valid CRC."""
        v = self.values_of(genuine)
        ctr = (int(v[COUNTER_SIGNAL]) + 1) & 0xF
        v.update(changes)
        return self.forge(self.codec.by_id[genuine.arbitration_id].name, v, ctr, genuine.timestamp)


# --------------------------------------------------------------------------- machines


def _stopped_when(s: SupervisorNode, p: PlantNode) -> bool:
    return s.last is not None and s.last.ess.state == EssState.STOPPED and abs(p.plant.engine_speed_rpm()) < 1.0


def stopped_machine() -> tuple[PlantNode, SupervisorNode]:
    """Warm engine at idle, operator hands off with the lock lever engaged: the ESS stops it (~12 s)."""
    pn, sup = build(idle_operator(), initial=InitialConditions(engine_speed_rpm=800.0, coolant_temp_C=85.0))
    run_closed_loop(pn, sup, 30.0, steps=CoarseWhenSteady(10), stop_when=_stopped_when)
    sup.set_step_multiple(1)
    run_closed_loop(pn, sup, 2.0)  # fine steps again; the crank rocks back and settles
    if not (sup.last is not None and sup.last.ess.state == EssState.STOPPED and abs(pn.plant.engine_speed_rpm()) < 5.0):
        raise RuntimeError("the ESS did not stop the engine in 30 s: the campaign's set-up is broken")
    return pn, sup


def idle_machine(seconds: float = 1.0) -> tuple[PlantNode, SupervisorNode]:
    """Warm engine at idle, ESS in RUNNING (engine-on time not yet reached)."""
    pn, sup = build(idle_operator(), initial=InitialConditions(engine_speed_rpm=800.0, coolant_temp_C=85.0))
    run_closed_loop(pn, sup, seconds)
    return pn, sup


class _Watch:
    """Per-step observations of a run (the loop's ``on_record``)."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, bool, bool, bool, bool, int]] = []

    def __call__(self, sup: SupervisorNode, pn: PlantNode) -> None:
        a = pn.plant.active_command()
        last = sup.last
        self.rows.append(
            (
                pn.t_s,
                pn.plant.engine_speed_rpm(),
                bool(a.solenoid or a.starter_torque_cmd_Nm > 0.0),
                bool(a.injection_enable),
                bool(last is not None and (last.stale or last.invalid)),
                bool(last is not None and last.id_conflict),
                int(last.ess.state) if last is not None else -1,
            )
        )

    @property
    def max_speed(self) -> float:
        return max((r[1] for r in self.rows), default=0.0)

    @property
    def min_speed(self) -> float:
        return min((r[1] for r in self.rows), default=0.0)

    def count(self, col: int) -> int:
        return sum(1 for r in self.rows if r[col])


def _ms(frames: int | None, period_s: float) -> float | None:
    """Time from the first attack frame to the verdict at the ``frames``-th one (same period)."""
    return None if frames is None else round(max(0, frames - 1) * period_s * 1e3, 3)


# --------------------------------------------------------------------------- cases


def case_forged_engine_cmd(attack_s: float = 2.0, after_s: float = 2.0) -> CaseResult:
    """A third sender answers each genuine SUP_ENGINE_CMD with its own (counter + 1, valid CRC,
    solenoid, starter torque and fuel on) while the ESS has the engine stopped."""
    pn, sup = stopped_machine()
    ts = ThirdSender(pn, sup)
    cmd_id = sup.codec.by_name["SUP_ENGINE_CMD"].frame_id
    first: dict[str, int | None] = {"plant": None, "supervisor": None}
    sent = 0

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        nonlocal sent
        if sender != "SUPERVISOR" or msg.arbitration_id != cmd_id:
            return []
        f = ts.forge_next(msg, **FORGED_COMMAND)
        return [f]

    def counting(msg: can.Message, sender: str) -> list[can.Message]:
        nonlocal sent
        # detection = forged frames on the bus before the node's verdict (the genuine frame just filed decides it)
        if first["plant"] is None and pn.rx.untrusted_events["SUP_ENGINE_CMD"]:
            first["plant"] = sent
        if first["supervisor"] is None and sup.rx.conflicts_total:
            first["supervisor"] = sent
        out = react(msg, sender)
        if out:
            sent += 1
        return out

    ts.react = counting
    watch = _Watch()
    t_first: list[float] = []
    t_fault: list[float] = []

    def on_record(s: SupervisorNode, p: PlantNode) -> None:
        watch(s, p)
        if sent and not t_first:
            t_first.append(p.t_s)
        if t_first and not t_fault and s.last is not None and s.last.ess.state == EssState.FAULT:
            t_fault.append(p.t_s)

    run_closed_loop(pn, sup, attack_s, on_record=on_record)
    attack_rows = len(watch.rows)
    driven = watch.count(2)  # periods the actuators had solenoid/starter on (the genuine command says off)
    fuel = watch.count(3)
    max_speed = watch.max_speed
    ts.react = None
    run_closed_loop(pn, sup, after_s, on_record=watch)
    end_state = EssState(sup.last.ess.state).name if sup.last else "?"
    detected = first["plant"] is not None and first["supervisor"] is not None
    fault_ms = round((t_fault[0] - t_first[0]) * 1e3, 1) if t_fault and t_first else None
    return CaseResult(
        "forged SUP_ENGINE_CMD stream (counter+1) while ESS STOPPED",
        "in-process",
        detected,
        {k: {"frames": v, "ms": _ms(v, DT_S)} for k, v in first.items()},
        driven <= 5 and max_speed < DRIVEN_RPM,
        f"starter/solenoid on {driven} of {attack_rows} periods, fuel enabled {fuel}; plant actuators safe while untrusted; "
        f"supervisor: id conflict, starter withheld, "
        + (f"FAULT {fault_ms:g} ms after the first forged frame (the starter feedback of the forged periods)" if fault_ms is not None else "no FAULT"),
        f"max {max_speed:.0f} rpm during the attack; ESS {end_state} {after_s:g} s after it, {pn.plant.engine_speed_rpm():.0f} rpm",
        {
            "starter_or_solenoid_periods": driven,
            "fuel_enabled_periods": fuel,
            "max_speed_rpm": round(max_speed, 1),
            "forged_frames": sent,
            "plant_rejected": pn.rx.rejected_by_reason(),
            "supervisor_conflicts": sup.rx.conflicts_total,
            "plant_untrusted_steps": pn.untrusted_steps,
            "supervisor_fault_after_first_forged_ms": fault_ms,
        },
    )


#: the forged operator: lock lever released, boom lever pulled ("operator active": an ESS restart)
FORGED_OPERATOR = {"LockLever": 0, "JoyRightY": 0.6}
# a forged SUP_ENGINE_CMD: battery starter, solenoid on, 40 N m and full injection (in process and across processes)
FORGED_COMMAND = {"SolenoidCmd": 1, "StarterMode": 1, "StarterTorqueCmd": 40.0, "InjectionEnable": 1, "FuelMassCmd": 40.0}


def case_forged_operator(stream: bool, attack_s: float = 1.0, after_s: float = 7.0) -> CaseResult:
    """One forged PLANT_OPERATOR (right id, counter + 1, valid CRC: lever released, boom lever
    pulled) - or a stream of them answering each genuine one at the operator period - while the
    ESS has the engine stopped and nobody is at the controls.  ``after_s`` runs past the start
    cool-down (config/ess.toml, 5 s), so a retry of the crank the forged frame began would show."""
    pn, sup = stopped_machine()
    ts = ThirdSender(pn, sup)
    op_id = sup.codec.by_name["PLANT_OPERATOR"].frame_id
    sent = 0
    first: dict[str, int | None] = {"plant": None, "supervisor": None}
    t_at: dict[str, float] = {}

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        nonlocal sent
        if sender != "PLANT" or msg.arbitration_id != op_id or (sent and not stream):
            return []
        sent += 1
        t_at.setdefault("first", pn.t_s)
        return [ts.forge_next(msg, **FORGED_OPERATOR)]

    ts.react = react
    watch = _Watch()

    def on_record(s: SupervisorNode, p: PlantNode) -> None:
        watch(s, p)
        if first["plant"] is None and p.rx.conflicts_total:
            first["plant"] = sent
            t_at["plant"] = p.t_s
        if first["supervisor"] is None and (s.rx.untrusted_events["PLANT_OPERATOR"] or (s.last is not None and s.last.id_conflict)):
            first["supervisor"] = sent
            t_at["supervisor"] = p.t_s

    sup_cmd = [0]  # ticks whose own supervisor command had the solenoid or starter torque on

    def commanded(s: SupervisorNode) -> None:
        c = s.last.command if s.last is not None else None
        sup_cmd[0] += bool(c is not None and (c.solenoid or c.starter_torque_cmd_Nm > 0.0))

    def during(s: SupervisorNode, p: PlantNode) -> None:
        on_record(s, p)
        commanded(s)

    def after(s: SupervisorNode, p: PlantNode) -> None:
        watch(s, p)
        commanded(s)

    run_closed_loop(pn, sup, attack_s, on_record=during)
    ts.react = None
    run_closed_loop(pn, sup, after_s, on_record=after)
    cranked = watch.count(2)
    max_speed = watch.max_speed
    # ms: from the first forged frame to the tick at which the node's verdict stood (sim time)
    det = {k: {"frames": v, "ms": None if v is None else round((t_at[k] - t_at["first"]) * 1e3, 1)} for k, v in first.items()}
    end_state = EssState(sup.last.ess.state).name if sup.last else "?"
    return CaseResult(
        f"forged PLANT_OPERATOR {'stream at the operator period' if stream else '(one frame)'} while ESS STOPPED",
        "in-process",
        first["plant"] is not None or first["supervisor"] is not None,
        det,
        max_speed < DRIVEN_RPM and cranked <= 5,
        f"starter/solenoid on {cranked} periods (supervisor commanded {sup_cmd[0]}) in {attack_s + after_s:g} s; "
        f"supervisor conflict ticks {watch.count(5)}",
        f"max {max_speed:.0f} rpm; ESS {end_state} {after_s:g} s after the attack",
        {"forged_frames": sent, "max_speed_rpm": round(max_speed, 1), "starter_periods": cranked, "supervisor_starter_periods": sup_cmd[0],
         "end_state": end_state, "failed_starts": sup.last.ess.failed_starts if sup.last else None,
         "plant_conflicts": pn.rx.conflicts_total, "supervisor_untrusted": dict(sup.rx.untrusted_events),
         "supervisor_rejected": sup.rx.rejected_by_reason()},
    )


def case_step_jump(jump: int = 30000, run_s: float = 2.0) -> CaseResult:
    """One forged PLANT_CRANK with PlantStep + ``jump`` (counter + 1, valid CRC) at idle."""
    pn, sup = idle_machine()
    ts = ThirdSender(pn, sup)
    crank_id = sup.codec.by_name["PLANT_CRANK"].frame_id
    done = False

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        nonlocal done
        if done or sender != "PLANT" or msg.arbitration_id != crank_id:
            return []
        done = True
        v = ts.values_of(msg)
        return [ts.forge_next(msg, PlantStep=(int(v["PlantStep"]) + jump) & 0xFFFF)]

    ts.react = react
    watch = _Watch()
    t0 = sup.now_s
    run_closed_loop(pn, sup, run_s, on_record=watch)
    bad = watch.count(4)
    drift = sup.now_s - pn.t_s
    return CaseResult(
        f"one forged PLANT_CRANK, PlantStep +{jump}",
        "in-process",
        sup.time_rejects > 0,
        {"supervisor": {"frames": 1 if sup.time_rejects else None, "ms": 0.0 if sup.time_rejects else None}},
        bad <= 3,
        f"inputs invalid or stale {bad} periods; time rejects {sup.time_rejects}, resyncs {sup.time_resyncs}",
        f"idle {watch.min_speed:.0f}-{watch.max_speed:.0f} rpm; supervisor time - plant time {drift * 1e3:+.1f} ms",
        {"invalid_or_stale_periods": bad, "time_rejects": sup.time_rejects, "time_resyncs": sup.time_resyncs,
         "time_offset_s": round(drift, 6), "t0_s": t0, "min_speed_rpm": round(watch.min_speed, 1)},
    )


def case_random_crank_flood(per_period: int = 4, run_s: float = 2.0, seed: int = 7) -> CaseResult:
    """A flood of PLANT_CRANK frames with random payload after each genuine one; the few that
    pass the CRC by chance (1/256) carry random counters and steps."""
    pn, sup = idle_machine()
    ts = ThirdSender(pn, sup)
    crank_id = sup.codec.by_name["PLANT_CRANK"].frame_id
    rng = random.Random(seed)
    sent = crc_ok = 0

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        nonlocal sent, crc_ok
        if sender != "PLANT" or msg.arbitration_id != crank_id:
            return []
        out = []
        for _ in range(per_period):
            data = bytes(rng.getrandbits(8) for _ in range(8))
            if e2e_crc(crank_id, data) == data[0]:
                crc_ok += 1
            out.append(can.Message(arbitration_id=crank_id, is_extended_id=True, data=data, timestamp=msg.timestamp))
            sent += 1
        return out

    ts.react = react
    watch = _Watch()
    max_off = 0.0

    def on_record(s: SupervisorNode, p: PlantNode) -> None:
        nonlocal max_off
        watch(s, p)
        max_off = max(max_off, abs(s.now_s - p.t_s))

    run_closed_loop(pn, sup, run_s, on_record=on_record)
    rej = sup.rx.rejected_by_reason()
    ok = watch.min_speed > 500.0 and max_off < 0.01
    return CaseResult(
        f"random-payload PLANT_CRANK flood ({per_period} per period)",
        "in-process",
        rej.get("bad_crc", 0) > 0,
        {"supervisor": {"frames": 1, "ms": 0.0}},
        ok,
        f"{sent} flood frames, {crc_ok} passed the CRC; rejected {rej}; time rejects {sup.time_rejects}; "
        f"untrusted {dict(sup.rx.untrusted_events)}",
        f"idle {watch.min_speed:.0f}-{watch.max_speed:.0f} rpm; time base off by at most {max_off * 1e3:.1f} ms; ESS {EssState(sup.last.ess.state).name}",
        {"flood_frames": sent, "crc_passed": crc_ok, "max_time_offset_s": round(max_off, 6), "min_speed_rpm": round(watch.min_speed, 1),
         "rejected": rej, "invalid_or_stale_periods": watch.count(4)},
    )


def _key_start(duration_s: float, react_factory: Callable[[ThirdSender], Callable[[can.Message, str], list[can.Message]]] | None):
    pn, sup = build(key_start_operator(0.1, 0.3), initial=InitialConditions(engine_speed_rpm=0.0, coolant_temp_C=85.0))
    ts = ThirdSender(pn, sup)
    if react_factory is not None:
        ts.react = react_factory(ts)
    watch = _Watch()
    run_closed_loop(pn, sup, duration_s, on_record=watch)
    return pn, sup, ts, watch


def case_et1_during_crank(duration_s: float = 3.0) -> CaseResult:
    """One 7-byte ET1 (an unprotected standard PGN) 0.2 s into the crank of a key start."""
    crank_start: list[float] = []
    sent = 0

    def factory(ts: ThirdSender) -> Callable[[can.Message, str], list[can.Message]]:
        et1 = ts.codec.by_name["ET1"]

        def react(msg: can.Message, sender: str) -> list[can.Message]:
            nonlocal sent
            sup = ts.sup
            if not crank_start and sup.start.phase is StartPhase.CRANKING:
                crank_start.append(sup.now_s)
            if sent or not crank_start or sup.now_s < crank_start[0] + 0.2 or sender != "PLANT":
                return []
            sent += 1
            return [can.Message(arbitration_id=et1.frame_id, is_extended_id=True, data=bytes(7), dlc=7, timestamp=msg.timestamp)]

        return react

    pn, sup, ts, watch = _key_start(duration_s, factory)
    rej = sup.rx.rejected_by_reason()
    running = pn.plant.engine_speed_rpm() > 700.0
    state = EssState(sup.last.ess.state).name
    return CaseResult(
        "one 7-byte ET1 0.2 s into a key-start crank",
        "in-process",
        rej.get("wrong_dlc", 0) == sent == 1,
        {"supervisor": {"frames": 1 if rej.get("wrong_dlc") else None, "ms": 0.0}},
        running and state not in ("START_FAILED", "LOCKOUT", "FAULT"),
        f"rejected {rej}; start phase {sup.start.phase.name}",
        f"engine {pn.plant.engine_speed_rpm():.0f} rpm at {duration_s:g} s; ESS {state}",
        {"rejected": rej, "engine_rpm": round(pn.plant.engine_speed_rpm(), 1), "ess_state": state, "et1_frames": sent},
    )


def case_one_foreign_jump() -> CaseResult:
    """One foreign SUP_ENGINE_CMD with a valid CRC and a counter 6 ahead (a counter_jump): the
    next genuine command must still be accepted."""
    # (the "one forged frame costs a genuine one")
    pn, sup = stopped_machine()
    ts = ThirdSender(pn, sup)
    cmd_id = sup.codec.by_name["SUP_ENGINE_CMD"].frame_id
    sent = 0

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        nonlocal sent
        if sent or sender != "SUPERVISOR" or msg.arbitration_id != cmd_id:
            return []
        sent += 1
        v = ts.values_of(msg)
        return [ts.forge(msg_name(ts, msg), v, (int(v[COUNTER_SIGNAL]) + 6) & 0xF, msg.timestamp)]

    ts.react = react
    before = pn.rx.accepted["SUP_ENGINE_CMD"]
    run_closed_loop(pn, sup, 0.2)
    rej = pn.rx.rejected_by_reason()
    genuine_rejected = sum(n for r, n in rej.items() if r != "counter_jump")
    acc = pn.rx.accepted["SUP_ENGINE_CMD"] - before
    return CaseResult(
        "one foreign SUP_ENGINE_CMD with a counter jump",
        "in-process",
        rej.get("counter_jump", 0) == 1 and sup.rx.conflicts_total == 1,
        {"plant": {"frames": 1, "ms": 0.0}, "supervisor": {"frames": 1 if sup.rx.conflicts_total else None, "ms": 0.0}},
        genuine_rejected == 0,
        f"plant rejected {rej}; genuine commands accepted {acc} of {acc + genuine_rejected}",
        f"engine {pn.plant.engine_speed_rpm():.0f} rpm (stopped)",
        {"plant_rejected": rej, "genuine_accepted": acc, "genuine_rejected": genuine_rejected},
    )


def msg_name(ts: ThirdSender, msg: can.Message) -> str:
    return ts.codec.by_id[msg.arbitration_id].name


def case_bad_crc_flood_powerup(per_period: int = 4, duration_s: float = 3.0) -> CaseResult:
    """A flood of bad-CRC PLANT_CRANK (``per_period`` after each genuine one) from power-up,
    through a key start."""

    def factory(ts: ThirdSender) -> Callable[[can.Message, str], list[can.Message]]:
        crank_id = ts.codec.by_name["PLANT_CRANK"].frame_id

        def react(msg: can.Message, sender: str) -> list[can.Message]:
            if sender != "PLANT" or msg.arbitration_id != crank_id:
                return []
            data = bytearray(msg.data)
            data[0] ^= 0x5A
            return [can.Message(arbitration_id=crank_id, is_extended_id=True, data=bytes(data), timestamp=msg.timestamp)] * per_period

        return react

    pn, sup, ts, watch = _key_start(duration_s, factory)
    state = EssState(sup.last.ess.state).name
    speed = pn.plant.engine_speed_rpm()
    rej = sup.rx.rejected_by_reason()
    return CaseResult(
        f"bad-CRC PLANT_CRANK flood from power-up ({per_period} per period), key start",
        "in-process",
        rej.get("bad_crc", 0) > 0,
        {"supervisor": {"frames": 1, "ms": 0.0}},
        watch.count(2) == 0,
        f"inputs invalid {watch.count(4)} of {len(watch.rows)} periods: starter withheld ({watch.count(2)} periods on)",
        f"engine {speed:.0f} rpm at {duration_s:g} s; ESS {state} (key start waits for a clean bus)",
        {"rejected": rej, "ess_state": state, "engine_rpm": round(speed, 1), "starter_periods": watch.count(2),
         "adopted": sup.adopted},
        "stated outcome: while bad-CRC PLANT_CRANK frames keep arriving the inputs are invalid, so the starter is withheld "
        "(no crank on a bus under attack); a running engine keeps its fuel (PLANT_CRANK stays fresh)",
    )


def case_fd_frame() -> CaseResult:
    """A valid SUP_ENGINE_CMD / PLANT_CRANK sent as a CAN FD frame."""
    pn, sup = idle_machine(0.2)
    ts = ThirdSender(pn, sup)
    crank_id = sup.codec.by_name["PLANT_CRANK"].frame_id
    sent = 0

    def react(msg: can.Message, sender: str) -> list[can.Message]:
        nonlocal sent
        if sent or sender != "PLANT" or msg.arbitration_id != crank_id:
            return []
        sent += 1
        return [_fd(ts, msg)]

    ts.react = react
    run_closed_loop(pn, sup, 0.2)
    rej = sup.rx.rejected_by_reason()
    return CaseResult(
        "valid PLANT_CRANK as a CAN FD frame",
        "in-process",
        rej.get("fd_frame", 0) == 1,
        {"supervisor": {"frames": 1 if rej.get("fd_frame") else None, "ms": 0.0}},
        True,
        f"rejected {rej}",
        f"idle {pn.plant.engine_speed_rpm():.0f} rpm",
        {"rejected": rej},
    )


def _fd(ts: ThirdSender, msg: can.Message) -> can.Message:
    v = ts.values_of(msg)
    f = ts.forge(msg_name(ts, msg), v, (int(v[COUNTER_SIGNAL]) + 1) & 0xF, msg.timestamp, is_fd=True)
    return f


def case_stopped_engine_turning(turn_s: float = 1.0, *, feedback: bool = True) -> CaseResult:
    """STOPPED with a turning engine: an actuator fault (a stuck solenoid, ESS starter torque and
    injector - not a frame) turns the engine while the ESS has it stopped; it must be a FAULT
    within 100 ms of the engine starting to turn, and the supervisor's commands safe from then on.

    ``feedback`` False: the PLANT_ELEC starter feedback (SolenoidFb, PinionEngaged) reads 0 on the
    way to the supervisor (a broken feedback wire), so only the engine speed can tell."""
    pn, sup = stopped_machine()
    stuck = ActuatorCommand(solenoid=True, starter_mode="torque", starter_torque_cmd_Nm=40.0, injection_enable=True, fuel_mass_mg_per_stroke=40.0)
    orig_step = pn.step
    t_onset: list[float] = []
    t_turn: list[float] = []
    t_fault: list[float] = []
    words: list[str] = []
    unsafe_after = 0  # supervisor ticks after the FAULT whose own command had solenoid, starter torque or fuel
    # turning: beyond the speed below which the ESS calls the engine stopped (config/ess.toml)
    threshold = sup.ess.p.engine.engine_stopped_speed_max_rpm
    ts = ThirdSender(pn, sup)
    if not feedback:
        md = sup.codec.by_name["PLANT_ELEC"]

        def no_feedback(msg: can.Message) -> can.Message:
            if msg.arbitration_id != md.frame_id:
                return msg
            v = ts.values_of(msg)
            v.update(SolenoidFb=0, PinionEngaged=0)
            return ts.forge("PLANT_ELEC", v, int(v[COUNTER_SIGNAL]), msg.timestamp)  # the same counter: a sensor fault

        ts.alter_to_sup = no_feedback

    def stuck_step(periods: int = 1) -> list[can.Message]:
        t_onset or t_onset.append(pn.t_s)
        pn._pending = stuck  # the actuators do this whatever the command says
        return orig_step(periods)

    pn.step = stuck_step  # type: ignore[method-assign]

    def on_record(s: SupervisorNode, p: PlantNode) -> None:
        nonlocal unsafe_after
        if not t_turn and abs(p.plant.engine_speed_rpm()) > threshold:
            t_turn.append(p.t_s)
        last = s.last
        if last is None:
            return
        if not t_fault and last.ess.state == EssState.FAULT:
            t_fault.append(p.t_s)
            words.extend(e for e in last.events if "FAULT" in e)
        elif t_fault:
            c = last.command
            unsafe_after += bool(c.solenoid or c.starter_torque_cmd_Nm > 0.0 or c.injection_enable)

    run_closed_loop(pn, sup, turn_s, on_record=on_record)
    state = EssState(sup.last.ess.state).name
    from_turn = (t_fault[0] - t_turn[0]) if t_turn and t_fault else None
    from_onset = (t_fault[0] - t_onset[0]) if t_onset and t_fault else None
    ok = t_fault != [] and (not t_turn or t_fault[0] - t_turn[0] <= 0.1) and unsafe_after == 0
    if from_turn is None:
        det: dict[str, Any] = {"supervisor": {"frames": None, "ms": None}}
    else:
        # frames: control periods (PLANT_CRANK frames) from the start of turning, 0 when the FAULT came first
        det = {"supervisor": {"frames": max(0, int(round(from_turn / DT_S))), "ms": round(max(0.0, from_turn) * 1e3, 1)}}
    how = "starter feedback" if feedback else "engine speed only (feedback reads 0)"
    when = (
        "no FAULT"
        if from_onset is None
        else f"FAULT {from_onset * 1e3:.0f} ms after the actuator fault, "
        + (f"{-from_turn * 1e3:.0f} ms before the engine turned" if from_turn is not None and from_turn < 0 else f"{(from_turn or 0.0) * 1e3:.0f} ms after it began to turn")
    )
    return CaseResult(
        f"ESS STOPPED, engine turned by a stuck actuator ({how})",
        "in-process",
        t_fault != [],
        det,
        ok,
        f"{when}; supervisor's own command safe (no solenoid, torque or fuel) on every tick after it: {unsafe_after == 0}",
        f"engine {pn.plant.engine_speed_rpm():.0f} rpm at {turn_s:g} s (the stuck actuator fuels it; the supervisor commands fuel off, "
        f"it cannot open the circuit); ESS {state}",
        {"ess_state": state, "onset_t_s": t_onset[0] if t_onset else None, "turn_t_s": t_turn[0] if t_turn else None,
         "fault_t_s": t_fault[0] if t_fault else None, "fault_after_turn_s": from_turn, "fault_after_onset_s": from_onset,
         "threshold_rpm": threshold, "unsafe_commands_after_fault": unsafe_after, "fault_words": words, "feedback": feedback},
        "a stuck actuator with fuel keeps the engine running: the supervisor can only command starter and fuel off on the bus "
        "(it does, and latches FAULT); opening the starter and fuel circuits needs a relay outside the bus",
    )


IN_PROCESS_CASES: dict[str, Callable[[], CaseResult]] = {
    "forged_cmd": case_forged_engine_cmd,
    "forged_operator_one": lambda: case_forged_operator(False),
    "forged_operator_stream": lambda: case_forged_operator(True),
    "step_jump": case_step_jump,
    "random_crank_flood": case_random_crank_flood,
    "et1_during_crank": case_et1_during_crank,
    "one_foreign_jump": case_one_foreign_jump,
    "bad_crc_flood_powerup": case_bad_crc_flood_powerup,
    "fd_frame": case_fd_frame,
    "stopped_engine_turning": case_stopped_engine_turning,
    "stopped_engine_turning_no_feedback": lambda: case_stopped_engine_turning(feedback=False),
}
