"""The cases across processes: plant and supervisor as two processes on ``udp_multicast`` in a
private network namespace (:class:`tools.process_pair.NetNamespace`), and a third process, the
*forger* (``python -m tools.faults.procs``), on the same bus (:func:`_with_forger` runs the three).

``forge_cmd``: the forger listens; once ``SUP_ESS_STATUS`` says the ESS has the engine ``STOPPED``
it answers each genuine ``SUP_ENGINE_CMD`` with its own (the supervisor's identifier, counter + 1,
valid CRC, solenoid, starter torque and fuel on) for ``--attack-frames`` commands, then stays
silent.  ``forge_operator``: once ``STOPPED`` (and ``--delay-frames`` more status frames) it
answers ``--attack-frames`` genuine ``PLANT_OPERATOR`` frames with its own (lever released, boom
lever pulled).  ``crank_flood``: bad-CRC and random ``PLANT_CRANK`` frames from the start.  The
case then reads the three summaries: each node's identifier conflicts and untrusted streams, the
supervisor's state transitions, and the plant's recorded actuator commands and engine speed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


import can

from ess.messages import COUNTER_SIGNAL, load_codec
from tools.faults.inprocess import DRIVEN_RPM, FORGED_COMMAND, FORGED_OPERATOR, CaseResult
from tools.process_pair import UDP_ARGS, NetNamespace, PairResult, module_argv, run_pair


def _with_forger(workdir: str | Path, forger_args: list[str], *, duration_s: float, timeout_s: float) -> tuple[PairResult, dict[str, Any]]:
    """Start the forger (``python -m tools.faults.procs`` with ``forger_args``) in a private
    namespace, run the plant/supervisor pair there (lockstep, idle operator, every step recorded),
    stop the forger, and return the pair's result with the forger's JSON ({} if it wrote none)."""
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with NetNamespace() as ns:
        with open(wd / "forger.log", "w") as flog:
            forg = ns.popen(
                module_argv("tools.faults.procs", "--channel", UDP_ARGS[3], *forger_args, "--out", str(wd / "forger.json"), "--max-wall-s", str(timeout_s)),
                stdout=flog,
                stderr=subprocess.STDOUT,
                env=env,
            )
            try:
                res = run_pair(
                    ["--mode", "lockstep", "--operator", "idle", "--duration-s", str(duration_s), "--record-every", "1", *UDP_ARGS],
                    ["--mode", "lockstep", *UDP_ARGS],
                    ns=ns,
                    workdir=wd,
                    timeout_s=timeout_s,
                )
            finally:
                if forg.poll() is None:
                    forg.send_signal(signal.SIGTERM)
                try:
                    forg.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    forg.kill()
                    forg.wait()
    try:
        fj = json.loads((wd / "forger.json").read_text())
    except (OSError, ValueError):
        fj = {}
    return res, fj


def forger(channel: str, attack_frames: int, out: str | None, max_wall_s: float, mode: str = "forge_cmd", per_frame: int = 3, seed: int = 7,
           delay_frames: int = 0) -> int:
    """``forge_cmd``: answer each genuine SUP_ENGINE_CMD once the ESS is STOPPED (module docstring).
    ``crank_flood``: after each genuine PLANT_CRANK send ``per_frame`` frames with its identifier -
    bad-CRC copies and random payloads - from the start, for ``attack_frames`` genuine frames."""
    import random

    rng = random.Random(seed)
    codec = load_codec()
    crank = codec.by_name["PLANT_CRANK"]
    flood_random = 0
    cmd, status = codec.by_name["SUP_ENGINE_CMD"], codec.by_name["SUP_ESS_STATUS"]
    stopped = next(k for k, v in (next(s.choices for s in status.signals if s.name == "EssState") or {}).items() if str(v) == "STOPPED")
    operator = codec.by_name["PLANT_OPERATOR"]
    forged_at_step: list[int] = []  # the plant's step (PLANT_CRANK PlantStep) at each forged operator frame
    plant_step = 0
    status_seen = 0
    bus = can.Bus(interface="udp_multicast", channel=channel)
    mine: set[bytes] = set()
    armed_at: float | None = None
    sent = 0
    seen_cmd = 0
    stop = False

    def _stop(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)

    def send(frame_id: int, payload: bytes) -> None:
        """One foreign frame (remembered, so its own loop-back is not taken for a genuine one)."""
        nonlocal sent
        mine.add(payload)
        try:
            bus.send(can.Message(arbitration_id=frame_id, is_extended_id=True, data=payload))
            sent += 1
        except (can.CanError, OSError):
            pass

    def forged(md, checked, overrides: dict[str, float]) -> bytes:
        """The genuine frame's signals with ``overrides``, counter + 1 and a valid CRC."""
        v = {k: x for k, x in checked[0].items() if k not in ("Crc", COUNTER_SIGNAL)}
        v.update(overrides)
        return codec.encode(md.name, v, (int(checked[0][COUNTER_SIGNAL]) + 1) & 0xF)

    t_end = time.monotonic() + max_wall_s
    try:
        while not stop and time.monotonic() < t_end:
            msg = bus.recv(timeout=0.2)
            if msg is None:
                continue
            data = bytes(msg.data)
            if data in mine:  # its own frame looped back
                mine.discard(data)
                continue
            if mode == "crank_flood":
                genuine = msg.arbitration_id == crank.frame_id and codec.check_and_decode(crank, data) is not None
                if genuine and sent < attack_frames * per_frame:
                    armed_at = armed_at or time.monotonic()
                    seen_cmd += 1
                    for k in range(per_frame):
                        if k % 3 == 2:
                            payload = bytes(rng.getrandbits(8) for _ in range(8))
                            flood_random += 1
                        else:
                            payload = bytes([data[0] ^ 0x5A]) + data[1:]
                        send(crank.frame_id, payload)
                continue
            if mode == "forge_operator":
                if msg.arbitration_id == crank.frame_id:
                    checked = codec.check_and_decode(crank, data)
                    if checked is not None:
                        plant_step = int(checked[0]["PlantStep"])
                elif msg.arbitration_id == status.frame_id and armed_at is None:
                    checked = codec.check_and_decode(status, data)
                    if checked is not None and int(checked[0]["EssState"]) == stopped:
                        status_seen += 1
                        if status_seen > delay_frames:
                            armed_at = time.monotonic()
                elif msg.arbitration_id == operator.frame_id and armed_at is not None and sent < attack_frames:
                    checked = codec.check_and_decode(operator, data)
                    if checked is None:
                        continue
                    seen_cmd += 1
                    before = sent
                    send(operator.frame_id, forged(operator, checked, FORGED_OPERATOR))
                    if sent > before:
                        forged_at_step.append(plant_step)
                continue
            if msg.arbitration_id == status.frame_id and armed_at is None:
                checked = codec.check_and_decode(status, data)
                if checked is not None and int(checked[0]["EssState"]) == stopped:
                    armed_at = time.monotonic()
            elif msg.arbitration_id == cmd.frame_id and armed_at is not None and sent < attack_frames:
                checked = codec.check_and_decode(cmd, data)
                if checked is None:
                    continue
                seen_cmd += 1
                send(cmd.frame_id, forged(cmd, checked, FORGED_COMMAND))
    finally:
        bus.shutdown()
    if out:
        Path(out).write_text(json.dumps({"mode": mode, "forged_frames": sent, "random_frames": flood_random, "armed": armed_at is not None,
                                         "genuine_seen": seen_cmd, "forged_at_step": forged_at_step}))
    return 0


def run_conflict_case(workdir: str | Path, *, attack_frames: int = 500, duration_s: float = 16.0, timeout_s: float = 600.0) -> CaseResult:
    """The forged-command attack across processes (lockstep, udp_multicast, private namespace)."""
    res, fj = _with_forger(workdir, ["--attack-frames", str(attack_frames)], duration_s=duration_s, timeout_s=timeout_s)
    p, s = res.plant, res.supervisor
    series = p.get("series", {})
    t = series.get("t_s", [])
    sol = series.get("solenoid", [])
    torque = series.get("starter_torque_cmd_Nm", [])
    inj = series.get("injection_enable", [])
    speed = series.get("engine_speed_rpm", [])
    states = series.get("ess_state", [])
    stopped_code = 4.0
    k0 = next((i for i, x in enumerate(states) if x == stopped_code), None)
    driven = sum(1 for i in range(k0 or 0, len(t)) if k0 is not None and (sol[i] or torque[i] > 0.0)) if t else 0
    fuel = sum(1 for i in range(k0 or 0, len(t)) if k0 is not None and inj[i]) if t else 0
    max_after = max((speed[i] for i in range(k0, len(t))), default=0.0) if k0 is not None else float("nan")
    conflicts = sum((s.get("id_conflicts") or {}).values())
    untrusted = (p.get("untrusted_events") or {}).get("SUP_ENGINE_CMD", 0)
    detected = conflicts > 0 and untrusted > 0
    return CaseResult(
        "forged SUP_ENGINE_CMD stream (counter+1) while ESS STOPPED",
        "processes",
        detected,
        {
            "supervisor": {"conflicts": conflicts, "frames": 1 if conflicts else None},
            "plant": {"untrusted_events": untrusted, "untrusted_steps": p.get("untrusted_steps")},
        },
        fj.get("forged_frames", 0) > 0 and driven <= 5 and max_after < DRIVEN_RPM,
        f"{fj.get('forged_frames', 0)} forged frames; starter/solenoid on {driven} periods after STOPPED, fuel {fuel}; "
        f"plant rejected {p.get('rx_rejected')}",
        f"max {max_after:.0f} rpm after the ESS stop; ESS {s.get('last_state')} at the end; plant rc {res.plant_rc}, supervisor rc {res.supervisor_rc}",
        {
            "forger": fj,
            "supervisor_id_conflicts": s.get("id_conflicts"),
            "supervisor_own_echoes": s.get("own_echoes"),
            "plant_rx_rejected": p.get("rx_rejected"),
            "plant_untrusted_steps": p.get("untrusted_steps"),
            "starter_or_solenoid_periods": driven,
            "fuel_enabled_periods": fuel,
            "max_speed_after_stop_rpm": max_after,
            "stopped_at_s": t[k0] if k0 is not None else None,
            "ess_after_stop": [x["state"] for x in (s.get("ess_transitions") or []) if k0 is not None and x["t_s"] > t[k0]],
            "supervisor_last_state": s.get("last_state"),
            "plant_rc": res.plant_rc,
            "supervisor_rc": res.supervisor_rc,
            "wall_s": round(res.wall_s, 1),
        },
    )


def run_flood_case(workdir: str | Path, *, attack_frames: int = 2500, per_frame: int = 3, duration_s: float = 6.0, timeout_s: float = 600.0) -> CaseResult:
    """A flood on PLANT_CRANK's identifier across processes: after each genuine frame the forger
    sends two bad-CRC copies and one random payload, from the plant's first frame, engine at idle."""
    res, fj = _with_forger(
        workdir, ["--mode", "crank_flood", "--per-frame", str(per_frame), "--attack-frames", str(attack_frames)], duration_s=duration_s, timeout_s=timeout_s
    )
    p, s = res.plant, res.supervisor
    speed = p.get("series", {}).get("engine_speed_rpm", [])
    t = p.get("series", {}).get("t_s", [])
    settled = [v for v, ti in zip(speed, t) if ti > 1.0]
    min_speed = min(settled, default=float("nan"))
    rej = s.get("rx_rejected") or {}
    ok = res.plant_rc == 0 and res.supervisor_rc == 0 and min_speed > 700.0
    return CaseResult(
        f"PLANT_CRANK flood (bad CRC + random payload, {per_frame} per frame)",
        "processes",
        rej.get("bad_crc", 0) > 0,
        {"supervisor": {"frames": 1 if rej.get("bad_crc") else None, "ms": 0.0}},
        ok,
        f"{fj.get('forged_frames', 0)} flood frames; supervisor rejected {rej}; time rejects {s.get('time_rejects')}",
        f"idle min {min_speed:.0f} rpm after 1 s; ESS {s.get('last_state')}; plant rc {res.plant_rc}, supervisor rc {res.supervisor_rc}",
        {"forger": fj, "supervisor_rx_rejected": rej, "time_rejects": s.get("time_rejects"), "time_resyncs": s.get("time_resyncs"),
         "min_speed_after_1s_rpm": min_speed, "plant_rc": res.plant_rc, "supervisor_rc": res.supervisor_rc,
         "supervisor_untrusted": s.get("untrusted_events"), "last_state": s.get("last_state"), "wall_s": round(res.wall_s, 1)},
    )


def run_operator_case(workdir: str | Path, *, stream: bool, delay_frames: int = 10, duration_s: float = 20.0, timeout_s: float = 600.0) -> CaseResult:
    """A forged PLANT_OPERATOR across processes - one frame, or a stream answering 20 genuine ones
    (1 s at the operator period) - ``delay_frames`` status frames after the ESS has the engine
    STOPPED, nobody at the controls; the run goes on past the start cool-down (5 s)."""
    frames = 20 if stream else 1
    res, fj = _with_forger(
        workdir, ["--mode", "forge_operator", "--attack-frames", str(frames), "--delay-frames", str(delay_frames)], duration_s=duration_s, timeout_s=timeout_s
    )
    p, s = res.plant, res.supervisor
    series = p.get("series", {})
    t = series.get("t_s", [])
    sol = series.get("solenoid", [])
    torque = series.get("starter_torque_cmd_Nm", [])
    speed = series.get("engine_speed_rpm", [])
    dt = (t[1] - t[0]) if len(t) > 1 else 0.002
    steps = fj.get("forged_at_step") or []
    t_forge = steps[0] * dt if steps else None
    k0 = next((i for i, x in enumerate(t) if t_forge is not None and x >= t_forge - 1e-9), None)
    driven = sum(1 for i in range(k0, len(t)) if sol[i] or torque[i] > 0.0) if k0 is not None else 0
    max_after = max((speed[i] for i in range(k0, len(t))), default=0.0) if k0 is not None else float("nan")
    trans = s.get("ess_transitions") or []
    after = [x for x in trans if t_forge is not None and x["t_s"] >= t_forge - 1e-9]
    # the supervisor's reaction: from acting on the forged frame (the crank it began; the forger's
    # own latency lies before it) to the end of that crank - 0 when it heard of the conflict first
    crank = next((x for x in after if x["state"] == "CRANKING"), None)
    end = next((x for x in after if crank is not None and x["t_s"] > crank["t_s"]), None)
    react_ms = None if t_forge is None else (0.0 if crank is None else (None if end is None else round((end["t_s"] - crank["t_s"]) * 1e3, 1)))
    plant_conf = (p.get("id_conflicts") or {}).get("PLANT_OPERATOR", 0)
    cranks_after = sum(1 for x in after if x["state"] == "CRANKING")
    last = s.get("last_state")
    safe = fj.get("forged_frames", 0) == frames and driven <= 5 and max_after < DRIVEN_RPM and cranks_after <= 1 and last == "STOPPED"
    return CaseResult(
        f"forged PLANT_OPERATOR {'stream at the operator period' if stream else '(one frame)'} while ESS STOPPED",
        "processes",
        plant_conf > 0 and react_ms is not None,
        {"plant": {"frames": 1 if plant_conf else None, "conflicts": plant_conf},
         # (the supervisor: the periods from acting on the forged frame to the end of the crank it began; none when none began)
         **({"supervisor": {"frames": int(round(react_ms / (dt * 1e3))), "ms": react_ms}} if crank is not None and react_ms is not None else {})},
        safe,
        f"{fj.get('forged_frames', 0)} forged frames; solenoid/starter on {driven} periods after the first; ESS after it: "
        f"{' -> '.join(x['state'] for x in after) or 'no change'}",
        f"max {max_after:.0f} rpm after the forged frame; ESS {last} at the end; plant rc {res.plant_rc}, supervisor rc {res.supervisor_rc}",
        {"forger": fj, "plant_id_conflicts": p.get("id_conflicts"), "supervisor_untrusted": s.get("untrusted_events"),
         "supervisor_rx_rejected": s.get("rx_rejected"), "starter_or_solenoid_periods": driven, "max_speed_after_rpm": max_after,
         "transitions_after": after, "crank_ended_after_ms": react_ms,
         "forge_to_crank_ms": None if crank is None or t_forge is None else round((crank["t_s"] - t_forge) * 1e3, 1), "cranks_after": cranks_after, "last_state": last,
         "forged_t_s": t_forge, "plant_rc": res.plant_rc, "supervisor_rc": res.supervisor_rc, "wall_s": round(res.wall_s, 1)},
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.faults.procs", description="the forger: a third sender on a udp_multicast bus")
    ap.add_argument("--channel", default=UDP_ARGS[3])
    ap.add_argument("--attack-frames", type=int, default=500)
    ap.add_argument("--out")
    ap.add_argument("--max-wall-s", type=float, default=600.0)
    ap.add_argument("--mode", choices=("forge_cmd", "forge_operator", "crank_flood"), default="forge_cmd")
    ap.add_argument("--per-frame", type=int, default=3)
    ap.add_argument("--delay-frames", type=int, default=0, help="forge_operator: SUP_ESS_STATUS frames with STOPPED to let pass first")
    a = ap.parse_args(argv)
    return forger(a.channel, a.attack_frames, a.out, a.max_wall_s, a.mode, a.per_frame, delay_frames=a.delay_frames)


if __name__ == "__main__":
    sys.exit(main())


