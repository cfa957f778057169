"""The ESS decisions along long seeded trajectories, pinned step by step (the mutation run's
broad net, docs/MUTATION.md).

A crude engine (rises on the starter, holds idle when fuelled, runs down on a fuel cut) closes
the loop; the operator, the battery, the coolant, the hydraulics, the key, the seat and lever,
stale / invalid inputs, identifier conflicts, stalls, forged starts and supervisor restarts
(snapshot, restore, adopt) change at random, seeded.  Every step's decision (state, engine
request, starter and pinion permissions, inhibit set, restart reason, counters) and every word
of ``events`` must equal the recorded trajectory in ``ess_trajectories.json``.

A deliberate change of the ESS behaviour or of its words changes this file: regenerate it with
``python tests/supervisor/stop_start/test_ess_trajectories.py`` and review the diff of the events
(each differing step is printed by the failing test)."""

from __future__ import annotations

import hashlib
import json
import math
import random
import sys
from pathlib import Path

from supervisor.codes import EssState, KeySwitch, StartPhase
from supervisor.stop_start.controller import EssController

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from ess_support import inputs, params  # noqa: E402

P = params()
GOLDEN = Path(__file__).with_name("ess_trajectories.json")
SEEDS = tuple(range(16))
STEPS = 4000
DT = 0.05


def _walk(seed: int) -> tuple[list[str], str, set[str]]:
    """(the events in words with their step, a digest of every step's decision, the states seen)."""
    rng = random.Random(seed)

    def pick(options: tuple):  # (from random() alone: the one generator Python keeps stable across versions)
        return options[int(rng.random() * len(options))]

    c = EssController(P)
    env = dict(
        key=KeySwitch.RUN, joystick_left_y=0.0, travel_left=0.0, lock_lever_engaged=seed % 3 == 0, seat_occupied=True,
        hydraulic_demand_frac=0.0, soc_estimate=0.8, battery_voltage_V=13.9, coolant_temp_C=85.0,
        inputs_stale=False, inputs_invalid=False, ess_enabled=True, id_conflict=False, last_crank_min_voltage_V=math.inf,
    )
    speed = 900.0 if seed % 2 else 0.0
    crank_ok = True
    phase = StartPhase.RUNNING if speed else StartPhase.IDLE
    words: list[str] = []
    digest = hashlib.sha256()
    seen: set[str] = set()
    t = 0.0
    next_change = 0.0
    idle_for = 0.0
    key_plan: list[KeySwitch] = []
    # the starter feedback: the crude solenoid follows the node's command (the node ticks every
    # 2 ms inside a step, so its last starter command is 2 ms before the next step), or is stuck
    cmd_on, cmd_t, stuck = False, -math.inf, False
    for k in range(STEPS):
        t = round(t + DT, 10)
        # the driver: a latched or keyed-off machine gets a key cycle (off, start, run) after a while
        if c.state in (EssState.KEY_OFF, EssState.FAULT, EssState.LOCKOUT):
            idle_for += DT
        else:
            idle_for = 0.0
        if key_plan:
            env["key"] = key_plan.pop(0)
        elif idle_for > 4.0:
            key_plan = [KeySwitch.OFF] * 6 + [KeySwitch.START] * 20 + [KeySwitch.RUN]
            idle_for = 0.0
        if t >= next_change:  # a new regime
            next_change = t + pick((0.3, 1.0, 3.0, 8.0, 15.0))
            r = rng.random() * 1.4  # above 1: a quiet regime (everything nominal)
            env.update(joystick_left_y=0.0, travel_left=0.0, inputs_stale=False, inputs_invalid=False, id_conflict=False)
            stuck = False
            if r < 0.25:
                env["joystick_left_y" if r < 0.15 else "travel_left"] = pick((0.05, 0.3, -0.8))
            elif r < 0.32:
                env["lock_lever_engaged"] = not env["lock_lever_engaged"]
            elif r < 0.36:
                env["seat_occupied"] = not env["seat_occupied"]
            elif r < 0.42:
                env["soc_estimate"] = pick((0.8, 0.58, 0.5))
            elif r < 0.47:
                env["battery_voltage_V"] = pick((13.9, 12.15, 11.5))
            elif r < 0.51:
                env["coolant_temp_C"] = pick((85.0, 35.0, 20.0, 110.0, math.nan))
            elif r < 0.55:
                env["hydraulic_demand_frac"] = pick((0.0, 0.06, 0.3))
            elif r < 0.60 and not key_plan:
                key_plan = [pick((KeySwitch.OFF, KeySwitch.START))] * pick((1, 10)) + [KeySwitch.RUN]
            elif r < 0.64:
                env["inputs_stale"] = True
            elif r < 0.67:
                env["inputs_invalid"] = True
            elif r < 0.71:
                env["id_conflict"] = True
            elif r < 0.74:
                env["ess_enabled"] = not env["ess_enabled"]
            elif r < 0.78:
                crank_ok = not crank_ok
            elif r < 0.80:
                env["last_crank_min_voltage_V"] = pick((math.inf, 10.5, 9.0))
            elif r < 0.83:
                speed = pick((300.0, 0.0))  # a stall / a speed glitch
            elif r < 0.845 and c.state in (EssState.STOPPED, EssState.KEY_OFF, EssState.START_FAILED):
                speed = pick((260.0, 150.0, 600.0))  # something turns the engine (600: a stuck starter, its feedback on)
                stuck = speed == 600.0
            elif r < 0.90:  # the supervisor restarts: its snapshot, a gap, then adoption
                snap = c.snapshot(t)
                gap = pick((0.2, 2.0, 30.0))
                c = EssController(P)
                c.restore(snap if rng.random() < 0.85 else None, t + gap, conservative=rng.random() < 0.1)
                t = round(t + gap, 10)
                cmd_on, cmd_t = False, -math.inf  # a new process: no command of its own yet (the plant went safe)
                for _ in range(3):
                    adopted = c.adopt(inputs(t_s=t, engine_speed_rpm=speed, start_phase=phase, starter_feedback=stuck, **env))
                    if adopted is not None:
                        words += [f"{k} adopt {w}" for w in adopted]
                        break
                    t = round(t + DT, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=speed, start_phase=phase, starter_feedback=cmd_on or stuck, starter_cmd_t_s=cmd_t, **env))
        cmd_on = out.starter_permitted and out.engine_request == "start"
        if cmd_on:
            cmd_t = round(t + DT - 0.002, 10)
        seen.add(out.state.name)
        digest.update(
            repr(
                (out.state.name, out.engine_request, out.starter_permitted, out.pinion_engage_permitted, int(out.inhibit),
                 out.restart_reason.name, out.stops, out.restarts, out.start_attempts, out.failed_starts)
            ).encode()
        )
        words += [f"{k} {out.state.name} {w}" for w in out.events]
        # the crude engine and start manager
        if out.engine_request == "start":
            if out.starter_permitted:
                target = 900.0 if crank_ok else 120.0
                speed += (target - speed) * min(1.0, DT / 0.3)
            elif speed > 350.0 and crank_ok:
                speed += (900.0 - speed) * min(1.0, DT / 0.2)
            else:
                speed = max(0.0, speed - 700.0 * DT)
            phase = StartPhase.RUNNING if speed >= 800.0 else StartPhase.HANDOVER if speed >= 600.0 else StartPhase.CRANKING
            if not crank_ok and rng.random() < 0.02:
                phase = StartPhase.FAILED
        elif out.engine_request == "run" and speed > 350.0:
            speed += (900.0 - speed) * min(1.0, DT / 0.2)
            phase = StartPhase.RUNNING
        else:
            speed = max(0.0, speed - 700.0 * DT)
            phase = StartPhase.IDLE
    return words, digest.hexdigest(), seen


def _record() -> dict[str, object]:
    out: dict[str, object] = {}
    for seed in SEEDS:
        words, digest, seen = _walk(seed)
        out[str(seed)] = {"digest": digest, "states": sorted(seen), "events": words}
    return out


def test_the_trajectories_visit_every_state() -> None:
    seen: set[str] = set()
    for seed in SEEDS[:6]:
        seen |= _walk(seed)[2]
    assert seen == {s.name for s in EssState}, sorted({s.name for s in EssState} - seen)


def test_every_decision_and_word_along_the_recorded_trajectories() -> None:
    golden = json.loads(GOLDEN.read_text())
    for seed in SEEDS:
        want = golden[str(seed)]
        words, digest, seen = _walk(seed)
        for i, (a, b) in enumerate(zip(words, want["events"])):
            assert a == b, f"seed {seed}, event {i}:\n  now:      {a}\n  recorded: {b}"
        assert len(words) == len(want["events"]), f"seed {seed}: {len(words)} events, recorded {len(want['events'])}"
        assert digest == want["digest"], f"seed {seed}: the same words but another decision at some step"
        assert sorted(seen) == want["states"]


if __name__ == "__main__":
    GOLDEN.write_text(json.dumps(_record(), indent=0) + "\n")
    print(f"wrote {GOLDEN}")
