"""Adoption (EssController.adopt) followed through the next steps, where a wrong timer or flag
set at adoption shows (mutation survivors, docs/MUTATION.md): the run-down time of a stop found
under way counts from the adoption, a re-fire found says how long after it the engine was ready,
and a re-fire found at a speed too low to catch is not a cut crank."""

from __future__ import annotations

import json

from supervisor.codes import EssState, StartPhase
from supervisor.stop_start.controller import EssController
from ess_support import inputs, params, running

P = params()


def _restarted(snap: dict | None, t: float = 1000.0) -> EssController:
    n = EssController(P)
    n.restore(json.loads(json.dumps(snap)) if snap is not None else None, t)
    return n


def test_a_stop_found_under_way_runs_down_on_the_adoption_clock() -> None:
    snap = running().snapshot(0.0)
    snap["state"] = "STOPPING"
    n = _restarted(snap)
    n.adopt(inputs(t_s=1000.0, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert n.state is EssState.STOPPING
    limit = P.engine.rundown_time_max_s
    out = n.update(inputs(t_s=1000.0 + limit - 0.1, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPING  # not yet: the run-down time counts from the adoption
    out = n.update(inputs(t_s=1000.0 + limit + 0.1, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.FAULT and any(f"{limit + 0.1:.1f} s after the fuel cut" in e for e in out.events)


def test_a_stop_found_under_way_that_ends_says_when() -> None:
    snap = running().snapshot(0.0)
    snap["state"] = "STOPPING"
    n = _restarted(snap)
    n.adopt(inputs(t_s=1000.0, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    out = n.update(inputs(t_s=1001.25, engine_speed_rpm=0.0, start_phase=StartPhase.IDLE))
    assert out.state is EssState.STOPPED and any("1.25 s after the fuel cut" in e for e in out.events)


def test_a_refire_found_at_adoption_reports_its_latency_when_the_engine_is_ready() -> None:
    n = _restarted(running().snapshot(0.0))
    n.adopt(inputs(t_s=1000.0, engine_speed_rpm=600.0, start_phase=StartPhase.IDLE))
    assert n.state is EssState.HANDOVER and n.update(inputs(t_s=1000.1, engine_speed_rpm=700.0)).engine_request == "run"
    out = n.update(inputs(t_s=1000.5, engine_speed_rpm=850.0, start_phase=StartPhase.RUNNING))
    assert out.state is EssState.RUNNING
    assert any(e.endswith("engine ready at 850 rpm; 0.50 s after the restart trigger") for e in out.events), out.events


def test_a_refire_found_below_the_refire_speed_is_not_a_cut_crank() -> None:
    # a re-fire was under way (HANDOVER with the re-fire flag) and the engine is now too slow to
    # catch: nothing was cranking, so no failed attempt and no cool-down
    snap = running().snapshot(0.0)
    snap.update(state="HANDOVER", refire=True)
    n = _restarted(snap)
    events = n.adopt(inputs(t_s=1000.0, engine_speed_rpm=P.engine.refire_speed_min_rpm - 100.0, start_phase=StartPhase.IDLE))
    assert events == [] and n.state is EssState.KEY_OFF and n.failed_starts == 0
    # whereas the same found after a crank's handover is a failed attempt
    snap.update(refire=False)
    m = _restarted(snap)
    m.adopt(inputs(t_s=1000.0, engine_speed_rpm=P.engine.refire_speed_min_rpm - 100.0, start_phase=StartPhase.IDLE))
    assert m.state is EssState.START_FAILED and m.failed_starts == snap["failed_starts"] + 1
