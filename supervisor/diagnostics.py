"""The supervisor's faults as the DTC table's fault names (config/j1939.toml ``[supervisor_dtc.*]``).

:func:`supervisor_faults` is pure: a :class:`SupervisorView` (what the node decided at its last
tick and what its receive path saw) and the faults of the previous tick in, the faults present now
out.  :func:`view_of` reads that view off a :class:`supervisor.node.SupervisorNode` (attributes
only; nothing is changed).  The bus loop (supervisor/process.py) hands the set to its J1939 layer
every tick, which keeps the DTCs (occurrence counts, previously active) and sends DM1.

Fault by fault (the words of SUP_ESS_STATUS and the ESS state machine, as DTCs):

* ``starter_lockout``: the ESS state is LOCKOUT (attempts exhausted; key off resets).
* ``start_failed_<reason>``: the start manager failed a start - ``crank_time`` (idle band not
  reached in time), ``battery`` (below the minimum too long), ``stall`` (after the handover),
  ``envelope`` (the starter cannot meet the profile; any other reason the manager gives).  The
  DTC stays active from the failure until the next start reaches RUNNING or the key goes off
  (the manager itself returns to IDLE at once, which would make it a one-tick DTC).
* ``battery_low_at_crank``: the last crank's lowest battery voltage is below the ESS's
  ``crank_voltage_stop_min_V`` (the same threshold that then inhibits stops); until the next crank.
* ``<message>_stale``: an input message is stale at this tick.  A message never received
  counts only from ``grace_s`` after the node adopted the machine (slow messages - ET1 at 1 s -
  have not all arrived at the first tick; that is not a fault).
* ``<message>_invalid``: a frame of the message was rejected (CRC, counter, range) within the
  node's ``invalid_hold_s``.
* ``identifier_conflict``: the node's identifier-conflict flag.
* ``unexpected_engine_start``: the ESS saw the engine turn, or the plant's starter feedback, with
  no start commanded (its FAULT event); latched while the ESS stays in FAULT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ess.j1939.params import INPUT_MESSAGES, input_fault
from supervisor.codes import EssState, StartPhase

__all__ = ["SupervisorView", "supervisor_faults", "view_of", "start_failure_kind", "START_FAILED"]

START_FAILED = ("start_failed_crank_time", "start_failed_battery", "start_failed_stall", "start_failed_envelope")


@dataclass(frozen=True)
class SupervisorView:
    """What the diagnostics look at (one tick)."""

    t_s: float
    ess_state: EssState
    start_phase: StartPhase
    start_reason: str
    events: tuple[str, ...]
    stale: frozenset[str]
    invalid: frozenset[str]  # messages with a rejected frame within invalid_hold_s
    received: frozenset[str]  # messages received at least once
    id_conflict: bool
    crank_min_V: float  # +inf: no crank yet (or a new crank began)
    crank_voltage_min_V: float
    since_adopted_s: float
    grace_s: float


def start_failure_kind(reason: str) -> str:
    """The DTC of a start manager's failure reason (supervisor/start/manager.py ``_fail``)."""
    r = reason.lower()
    if r.startswith("crank time"):
        return "start_failed_crank_time"
    if r.startswith("battery"):
        return "start_failed_battery"
    if r.startswith("stall"):
        return "start_failed_stall"
    return "start_failed_envelope"


# the ESS state machine's FAULT transitions for a start nobody here commanded (its events read
# "<STATE> -> FAULT: <why>", supervisor/stop_start/controller.py _watch_unexpected_start/_watch_starter)
_UNCOMMANDED = ("-> FAULT: unexpected start", "-> FAULT: starter engaged with no start commanded")


def _uncommanded_start(event: str) -> bool:
    return any(w in event for w in _UNCOMMANDED)


def supervisor_faults(v: SupervisorView, previous: frozenset[str] = frozenset()) -> frozenset[str]:
    """The faults present at this tick (the module text says which and why)."""
    out: set[str] = set()
    if v.ess_state is EssState.LOCKOUT:
        out.add("starter_lockout")
    if v.start_phase is StartPhase.FAILED:
        out.add(start_failure_kind(v.start_reason))
    elif v.start_phase is not StartPhase.RUNNING and v.ess_state is not EssState.KEY_OFF:
        out |= previous & set(START_FAILED)  # latched until a start succeeds or the key goes off
    if math.isfinite(v.crank_min_V) and v.crank_min_V < v.crank_voltage_min_V:
        out.add("battery_low_at_crank")
    for m in v.stale:
        if m in INPUT_MESSAGES and (m in v.received or v.since_adopted_s >= v.grace_s):
            out.add(input_fault(m, "stale"))
    for m in v.invalid:
        if m in INPUT_MESSAGES:
            out.add(input_fault(m, "invalid"))
    if v.id_conflict:
        out.add("identifier_conflict")
    if v.ess_state is EssState.FAULT and ("unexpected_engine_start" in previous or any(_uncommanded_start(e) for e in v.events)):
        out.add("unexpected_engine_start")
    return frozenset(out)


def view_of(node: object, grace_s: float, adopted_at_s: float) -> SupervisorView | None:
    """The view of ``node`` (a SupervisorNode) at its last tick; None before it decided anything."""
    rec = getattr(node, "last", None)
    if rec is None:
        return None
    now = rec.t_s
    hold = node.node_params.invalid_hold_s  # type: ignore[attr-defined]
    rejects = getattr(node, "_last_reject_t", None) or {}
    invalid = frozenset(m for m, t in rejects.items() if t is not None and 0.0 <= now - t <= hold)
    sm = node.start  # type: ignore[attr-defined]
    return SupervisorView(
        t_s=now,
        ess_state=EssState(int(rec.ess.state)),
        start_phase=StartPhase(int(rec.start_phase)),
        start_reason=str(getattr(sm, "reason", "") or ""),
        events=tuple(rec.events),
        stale=frozenset(rec.stale),
        invalid=invalid,
        received=frozenset(node.monitor.latest),  # type: ignore[attr-defined]
        id_conflict=bool(rec.id_conflict),
        crank_min_V=float(getattr(node, "_crank_min_V", math.inf)),
        crank_voltage_min_V=float(node.ess.p.stop.crank_voltage_stop_min_V),  # type: ignore[attr-defined]
        since_adopted_s=now - adopted_at_s,
        grace_s=grace_s,
    )
