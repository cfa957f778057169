"""``ess trace replay``: software-in-the-loop regression of the supervisor on a recorded trace.

Every plant frame of the trace (DBC sender ``PLANT``) is fed in file order to a
fresh supervisor node (``supervisor.node.SupervisorNode``) with
``node.on_frame(msg)``; after each ``PLANT_CRANK`` (one plant control step)
``node.tick()`` runs the supervisor once and returns its frames - exactly as the
in-process loop (``sim/loop.py``) and the supervisor process do.  The node keeps
its own time as it does there: in lockstep (the default, and every in-process
run) from the plant's ``PlantStep`` counter (``time_source="step"``), in real
time from the frames' stamps (``time_source="frame"``).  So neither the
microsecond rounding of a candump log's stamps nor the wall-clock stamps of a
lockstep run recorded on a real bus change a decision.
The recorded supervisor frames are the reference:

* ``SUP_ENGINE_CMD`` is matched by ``StepEcho``: the replayed command answering
  the crank with ``PlantStep = k`` is compared with the recorded command with
  ``StepEcho = k`` that follows that crank in the trace;
* ``SUP_ESS_STATUS`` is matched in order (n-th replayed with n-th recorded).

Signals are compared as decoded physical values; ``Crc`` and ``Counter`` are
left out (a counter's phase depends on when recording started).  A step whose
recorded command is absent, or a recorded command no replayed step answers, is
a difference too - except a recorded *safe* command (starter off, no fuel) that
answers no step: the supervisor process sends those before it hears the plant,
while a lockstep plant is silent and on shutdown; they are counted
(``unsolicited_safe_commands``), not compared.  Time comes from the trace only (its step counter or its stamps).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from ess.messages import COUNTER_SIGNAL, CRC_SIGNAL, MessageCodec
from tools.trace.io import DATA, Frame, frame_to_message

log = logging.getLogger(__name__)

CMD = "SUP_ENGINE_CMD"
STATUS = "SUP_ESS_STATUS"
CRANK = "PLANT_CRANK"
_SKIP = (CRC_SIGNAL, COUNTER_SIGNAL)


@dataclass(frozen=True)
class Difference:
    message: str
    timestamp: float  # of the recorded frame (or of the crank when it is missing)
    step: int | None  # PlantStep / StepEcho for commands
    signal: str  # signal name, or "missing_recorded" / "missing_replayed"
    recorded: Any = None
    replayed: Any = None


@dataclass
class ReplayReport:
    steps: int = 0
    compared: dict[str, int] = field(default_factory=lambda: {CMD: 0, STATUS: 0})
    differing_frames: dict[str, int] = field(default_factory=lambda: {CMD: 0, STATUS: 0})
    differences: list[Difference] = field(default_factory=list)
    per_signal: dict[str, dict[str, float]] = field(default_factory=dict)  # "MSG.Sig" -> {"count", "max_abs"}
    #: recorded safe commands (starter off, no fuel) that answer no replayed step: the supervisor
    #: process's hellos before it hears the plant, its repeats while a lockstep plant is silent and
    #: its last word on shutdown (supervisor/process.py) - not decisions of a step, so not differences
    unsolicited_safe: int = 0

    @property
    def total(self) -> int:
        return sum(self.differing_frames.values())

    def to_json(self, max_listed: int | None = 100) -> dict[str, Any]:
        lst = self.differences if max_listed is None else self.differences[:max_listed]
        return {
            "steps": self.steps,
            "compared": self.compared,
            "differing_frames": self.differing_frames,
            "per_signal": self.per_signal,
            "unsolicited_safe_commands": self.unsolicited_safe,
            "differences": [asdict(d) for d in lst],
            "differences_listed": len(lst),
            "differences_total": len(self.differences),
        }


def _values(codec: MessageCodec, msg_name: str, data: bytes) -> dict[str, Any]:
    md = codec.by_name[msg_name]
    return {k: v for k, v in codec.decode_raw(md, data).items() if k not in _SKIP}


class _Comparer:
    def __init__(self, codec: MessageCodec, tolerances: Mapping[str, float]) -> None:
        self.codec = codec
        self.tol = dict(tolerances)
        self.rep = ReplayReport()

    def compare(self, name: str, ts: float, step: int | None, rec: dict[str, Any], rep_: dict[str, Any]) -> None:
        r = self.rep
        r.compared[name] += 1
        diff = False
        for sig, rv in rec.items():
            pv = rep_.get(sig)
            key = f"{name}.{sig}"
            tol = self.tol.get(key, self.tol.get(sig, 0.0))
            if rv == pv:
                continue
            if rv is not None and pv is not None:
                d = abs(float(rv) - float(pv))
                if d <= tol:
                    continue
            else:
                d = float("inf")
            diff = True
            r.differences.append(Difference(name, ts, step, sig, rv, pv))
            ps = r.per_signal.setdefault(key, {"count": 0, "max_abs": 0.0})
            ps["count"] += 1
            ps["max_abs"] = max(ps["max_abs"], d)
        if diff:
            r.differing_frames[name] += 1

    def missing(self, name: str, ts: float, step: int | None, which: str) -> None:
        self.rep.differences.append(Difference(name, ts, step, which))
        self.rep.differing_frames[name] += 1


def _is_safe(cmd: Mapping[str, Any]) -> bool:
    """The safe engine command: starter off (no torque, solenoid open), no injection, no fuel."""
    return not cmd["InjectionEnable"] and not cmd["SolenoidCmd"] and cmd["StarterTorqueCmd"] == 0 and cmd["FuelMassCmd"] == 0


def replay(
    frames: Iterable[Frame],
    codec: MessageCodec,
    node: Any,
    tolerances: Mapping[str, float] | None = None,
) -> ReplayReport:
    """Feed the plant frames of ``frames`` to ``node`` and compare its output with the recording.

    Parameters
    ----------
    frames
        The recorded trace.
    codec
        The project's codec.
    node
        An object with ``on_frame(can.Message) -> None`` and
        ``tick(now_s) -> list[can.Message]`` (``supervisor.node.SupervisorNode``).
    tolerances
        Accepted absolute difference per ``"MSG.Signal"`` or ``"Signal"``
        (default 0: decoded values must be equal).
    """
    cmp_ = _Comparer(codec, tolerances or {})
    rep = cmp_.rep
    crank_id = codec.by_name[CRANK].frame_id
    cmd_id = codec.by_name[CMD].frame_id
    status_id = codec.by_name[STATUS].frame_id
    plant_ids = {md.frame_id for md in codec.by_name.values() if md.sender == "PLANT"}
    pending: dict[int, tuple[float, dict[str, Any]]] = {}  # StepEcho -> (crank ts, replayed values)
    rep_status: list[dict[str, Any]] = []
    rec_status: list[tuple[float, dict[str, Any]]] = []
    for fr in frames:
        ts, fid, ext, kind, dlc, data = fr
        if kind != DATA or not ext:
            continue
        if fid in plant_ids:
            node.on_frame(frame_to_message(fr))
            if fid == crank_id:
                rep.steps += 1
                out: list[can.Message] = node.tick()
                for m in out:
                    md = codec.by_id.get(m.arbitration_id)
                    if md is None:
                        continue
                    vals = _values(codec, md.name, bytes(m.data))
                    if md.name == CMD:
                        echo = int(vals["StepEcho"])
                        if echo in pending:  # the previous command for this step was never recorded
                            t_old, _ = pending.pop(echo)
                            cmp_.missing(CMD, t_old, echo, "missing_recorded")
                        pending[echo] = (ts, vals)
                    elif md.name == STATUS:
                        rep_status.append(vals)
        elif fid == cmd_id:
            md = codec.by_id[fid]
            if len(data) != md.dlc or not codec.check_crc(md, data):
                continue
            vals = _values(codec, CMD, data)
            echo = int(vals["StepEcho"])
            got = pending.pop(echo, None)
            if got is None and _is_safe(vals):
                rep.unsolicited_safe += 1
            elif got is None:
                cmp_.missing(CMD, ts, echo, "missing_replayed")
            else:
                cmp_.compare(CMD, ts, echo, vals, got[1])
        elif fid == status_id:
            md = codec.by_id[fid]
            if len(data) != md.dlc or not codec.check_crc(md, data):
                continue
            rec_status.append((ts, _values(codec, STATUS, data)))
    for echo, (t, _) in sorted(pending.items(), key=lambda kv: kv[1][0]):
        cmp_.missing(CMD, t, echo, "missing_recorded")
    for i, (t, vals) in enumerate(rec_status):
        if i < len(rep_status):
            cmp_.compare(STATUS, t, None, vals, rep_status[i])
        else:
            cmp_.missing(STATUS, t, None, "missing_replayed")
    for _ in rep_status[len(rec_status) :]:
        cmp_.missing(STATUS, rec_status[-1][0] if rec_status else 0.0, None, "missing_recorded")
    rep.differences.sort(key=lambda d: d.timestamp)
    return rep


def default_node_factory(
    *,
    controllers: tuple[str, ...] = (),
    ess: tuple[str, ...] = (),
    node: tuple[str, ...] = (),
    mode: str = "lockstep",
    codec: MessageCodec | None = None,
) -> Callable[[], Any]:
    """``SupervisorNode.from_config`` from ``supervisor/node.py`` with the recorded supervisor's
    configuration files (as ``ess supervisor --controllers/--ess-config/--node-config`` take them)
    and its timing ``mode`` (``lockstep``: time from ``PlantStep``; ``realtime``: frame stamps).

    Raises
    ------
    ModuleNotFoundError
        ``supervisor.node`` does not exist (yet).
    """
    from functools import partial

    from supervisor.node import SupervisorNode

    return partial(
        SupervisorNode.from_config,
        controllers=controllers,
        ess=ess,
        node=node,
        codec=codec,
        time_source="step" if mode == "lockstep" else "frame",
    )


def format_replay(rep: ReplayReport, max_listed: int = 30) -> str:
    lines = [
        f"{rep.steps} plant steps replayed; compared {rep.compared[CMD]} {CMD} and {rep.compared[STATUS]} {STATUS} frames",
        f"differing frames: {CMD} {rep.differing_frames[CMD]}, {STATUS} {rep.differing_frames[STATUS]}",
    ]
    if rep.unsolicited_safe:
        lines.append(f"{rep.unsolicited_safe} recorded safe {CMD} answering no step (hello, silence or shutdown of the supervisor process): not compared")
    for key, ps in sorted(rep.per_signal.items()):
        lines.append(f"  {key:<36} {int(ps['count']):>7} differences, max |diff| {ps['max_abs']:g}")
    if rep.differences:
        lines.append(f"first {min(max_listed, len(rep.differences))} of {len(rep.differences)} differences:")
        for d in rep.differences[:max_listed]:
            step = f" step {d.step}" if d.step is not None else ""
            if d.signal.startswith("missing_"):
                lines.append(f"  {d.timestamp:.6f} {d.message}{step}: {d.signal}")
            else:
                lines.append(f"  {d.timestamp:.6f} {d.message}{step}: {d.signal} recorded {d.recorded} replayed {d.replayed}")
    return "\n".join(lines)
