"""The ESS codes in words for people: states, inhibit reasons, restart reasons, start phases.

One place for the wording the reports (:mod:`sim.report`) and the live monitor
(``ess monitor``) use; the codes themselves are :mod:`supervisor.codes` (checked against the DBC).
"""

from __future__ import annotations

import numpy as np

from supervisor.codes import EssState, InhibitReason, RestartReason, StartPhase

__all__ = ["STATE_COLOURS", "spans", "STATE_WORDS", "INHIBIT_WORDS", "RESTART_WORDS", "PHASE_WORDS", "state_words", "inhibit_words", "restart_words"]

STATE_WORDS: dict[EssState, str] = {
    EssState.KEY_OFF: "key off",
    EssState.RUNNING: "running",
    EssState.IDLE_COUNTDOWN: "idle, counting down to a stop",
    EssState.STOPPING: "stopping (fuel cut, engine running down)",
    EssState.STOPPED: "stopped by the ESS",
    EssState.CRANKING: "cranking (restart)",
    EssState.HANDOVER: "handover to combustion",
    EssState.START_FAILED: "start failed",
    EssState.LOCKOUT: "locked out (no automatic stop)",
    EssState.FAULT: "fault",
}

INHIBIT_WORDS: dict[InhibitReason, str] = {
    InhibitReason.OPERATOR_ACTIVE: "operator is using the controls",
    InhibitReason.NEUTRAL_DELAY: "controls only just released (neutral delay)",
    InhibitReason.NOT_AT_IDLE: "engine not at idle speed",
    InhibitReason.ENGINE_ON_TIME_SHORT: "engine has not run long enough since its start",
    InhibitReason.SOC_LOW: "battery state of charge low",
    InhibitReason.BATTERY_VOLTAGE_LOW: "battery voltage low",
    InhibitReason.COOLANT_COLD: "coolant too cold",
    InhibitReason.COOLANT_HOT: "coolant too hot",
    InhibitReason.HYDRAULIC_DEMAND: "hydraulic demand present",
    InhibitReason.STARTER_PROTECTION: "starter protection (cool-down or start budget)",
    InhibitReason.STOPS_PER_HOUR_CAP: "stops-per-hour cap reached",
    InhibitReason.INPUT_STALE: "an input is stale (not received in time)",
    InhibitReason.INPUT_INVALID: "an input is invalid",
    InhibitReason.FAULT: "fault present",
    InhibitReason.ESS_DISABLED: "ESS disabled",
    InhibitReason.KEY_NOT_RUN: "key not in RUN",
}

RESTART_WORDS: dict[RestartReason, str] = {
    RestartReason.NONE: "none yet",
    RestartReason.OPERATOR_CONTROL: "operator touched a control",
    RestartReason.LOCK_LEVER_RELEASED: "lock lever released",
    RestartReason.KEY_START: "key start",
    RestartReason.SOC_LOW: "battery state of charge low",
    RestartReason.BATTERY_VOLTAGE_LOW: "battery voltage low",
    RestartReason.COOLANT_COLD: "coolant cooled down",
    RestartReason.MAX_OFF_TIME: "maximum engine-off time reached",
    RestartReason.HYDRAULIC_DEMAND: "hydraulic demand",
    RestartReason.RETRY: "retry after a failed start",
}

PHASE_WORDS: dict[StartPhase, str] = {
    StartPhase.IDLE: "idle (no start)",
    StartPhase.CRANKING: "cranking",
    StartPhase.HANDOVER: "handover",
    StartPhase.RUNNING: "engine running",
    StartPhase.FAILED: "start failed",
}


def _code(enum: type, v: int) -> object | None:
    try:
        return enum(int(v))
    except ValueError:
        return None


def state_words(code: int) -> str:
    """``"STOPPED (stopped by the ESS)"``; an unknown code says so."""
    s = _code(EssState, code)
    return f"{s.name} ({STATE_WORDS[s]})" if s is not None else f"unknown state {int(code)}"


def inhibit_words(bits: int) -> list[str]:
    """Every set inhibit bit in words (an empty list when none is set)."""
    return [f"{b.name}: {INHIBIT_WORDS[b]}" for b in INHIBIT_WORDS if int(bits) & int(b)]


def restart_words(code: int) -> str:
    r = _code(RestartReason, code)
    return f"{r.name} ({RESTART_WORDS[r]})" if r is not None else f"unknown reason {int(code)}"


#: colours of the ESS states in the figures (engine off states cool, running warm)
STATE_COLOURS: dict[int, str] = {
    int(EssState.KEY_OFF): "#bdbdbd",
    int(EssState.RUNNING): "#a1d99b",
    int(EssState.IDLE_COUNTDOWN): "#fdd0a2",
    int(EssState.STOPPING): "#9ecae1",
    int(EssState.STOPPED): "#3182bd",
    int(EssState.CRANKING): "#fb6a4a",
    int(EssState.HANDOVER): "#fcbba1",
    int(EssState.START_FAILED): "#000000",
    int(EssState.LOCKOUT): "#756bb1",
    int(EssState.FAULT): "#e31a1c",
}


def spans(t: np.ndarray, code: np.ndarray) -> list[tuple[float, float, int]]:
    """Runs of equal ``code``: (t_from, t_to, code)."""
    if len(t) == 0:
        return []
    change = np.flatnonzero(np.diff(code) != 0) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(t) - 1]))
    return [(float(t[a]), float(t[b]), int(code[a])) for a, b in zip(starts, ends)]
