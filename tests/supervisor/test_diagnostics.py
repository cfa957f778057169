"""The supervisor's faults as DTC names (supervisor/diagnostics.py), from what the real ESS state
machine says: every fault of the J1939 DTC table that the state machine raises must map to its DTC
(a mapping keyed on words that the state machine no longer says would never raise the DTC)."""

from __future__ import annotations

import math

from ess.j1939.params import input_fault
from supervisor.codes import EssState, StartPhase
from supervisor.diagnostics import SupervisorView, supervisor_faults
from ess_support import inputs, stopped

STEP = 0.002


def _view(out, **kw) -> SupervisorView:
    base = dict(
        t_s=0.0,
        ess_state=out.state,
        start_phase=StartPhase.IDLE,
        start_reason="",
        events=tuple(out.events),
        stale=frozenset(),
        invalid=frozenset(),
        received=frozenset({"PLANT_CRANK", "PLANT_ELEC", "PLANT_OPERATOR", "PLANT_MACHINE", "ET1"}),
        id_conflict=False,
        crank_min_V=math.inf,
        crank_voltage_min_V=10.5,
        since_adopted_s=10.0,
        grace_s=4.0,
    )
    base.update(kw)
    return SupervisorView(**base)


def test_starter_feedback_with_no_start_commanded_raises_the_unexpected_start_dtc_and_keeps_it() -> None:
    c, t = stopped()
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, starter_feedback=True))
    assert out.state is EssState.FAULT
    now = supervisor_faults(_view(out))
    assert "unexpected_engine_start" in now
    # latched while the ESS stays in FAULT (the event is said once), gone after key off
    later = c.update(inputs(t_s=t + 2 * STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert not later.events and "unexpected_engine_start" in supervisor_faults(_view(later), now)
    off = c.update(inputs(t_s=t + 3 * STEP, key=0, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert off.state is EssState.KEY_OFF and "unexpected_engine_start" not in supervisor_faults(_view(off), now)


def test_an_engine_turning_with_no_start_commanded_raises_the_unexpected_start_dtc() -> None:
    c, t = stopped()
    out = None
    for _ in range(300):  # a forged crank with no feedback: the engine accelerates past 200 rpm
        t = round(t + STEP, 10)
        out = c.update(inputs(t_s=t, engine_speed_rpm=400.0, start_phase=StartPhase.IDLE))
        if out.state is EssState.FAULT:
            break
    assert out is not None and out.state is EssState.FAULT, out
    assert any("-> FAULT: unexpected start" in e for e in out.events)
    assert "unexpected_engine_start" in supervisor_faults(_view(out))


def test_other_faults_are_not_an_unexpected_start() -> None:
    c, t = stopped()
    out = c.update(inputs(t_s=t + STEP, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE, id_conflict=True))
    got = supervisor_faults(_view(out, id_conflict=True))
    assert "identifier_conflict" in got and "unexpected_engine_start" not in got
    stale = supervisor_faults(_view(out, stale=frozenset({"PLANT_ELEC"})))
    assert input_fault("PLANT_ELEC", "stale") in stale and "unexpected_engine_start" not in stale
