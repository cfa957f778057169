"""What the identification may know about a run: only its CAN trace (and the test set-up).

:func:`load_experiment` reads a candump trace, passes it through the trace
quality gate (:func:`quality_gate`: ``ess trace check``'s fault analysis against
a stated tolerance, ``config/identify.toml`` [quality_gate]) and turns it into an :class:`Experiment`:

* the commands the plant executed, step by step - ``SUP_ENGINE_CMD`` echoing
  plant step ``k`` is the command the actuators take for the period
  ``k -> k+1`` (lockstep convention of :mod:`plant_sim.node`); a step without
  one is a miss, and the model's actuator watchdog treats it exactly as the
  machine's did;
* the measured outputs - ``PLANT_CRANK`` engine speed (tooth-period speed,
  every step), ``PLANT_ELEC`` starter current and battery voltage (10 ms);
* the initial conditions the model needs, from the frames before the key
  event - battery state of charge from the rest voltage through the battery's
  OCV map, coolant temperature from ``ET1``, ambient temperature from
  ``PLANT_MACHINE``.

Only frames the receive path accepts (CRC, counter, DLC, range:
:class:`ess.receive.Receiver`) are used.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ess.errors import TraceError
from ess.messages import MessageCodec, load_codec
from ess.receive import Decoded, Receiver
from plant_sim.node import command_from_signals
from plant_sim.params import PlantParams
from plant_sim.plant import ActuatorCommand
from tools.identify.experiment import RunSpec
from tools.identify.params import TraceTolerance, load_identify_params
from tools.trace.check import CheckReport, check_trace
from tools.trace.io import frame_to_message, iter_trace

log = logging.getLogger(__name__)

__all__ = ["Experiment", "quality_gate", "load_experiment", "soc_from_ocv"]

# Messages the identification reads.  ET1 / PLANT_MACHINE give initial conditions only.
USED_MESSAGES = ("PLANT_CRANK", "PLANT_ELEC", "SUP_ENGINE_CMD", "ET1", "PLANT_MACHINE")
# Faults that mean "a frame of this message is missing or not trusted".
FRAME_FAULTS = ("wrong_dlc", "bad_crc", "out_of_range", "lost_frames", "stale", "counter_jump", "counter_repeat", "time_backwards")


@dataclass
class Experiment:
    """One run as the identification sees it (see the module docstring)."""

    name: str
    path: Path
    spec: RunSpec
    dt_s: float
    commands: list[ActuatorCommand | None]  # index k: command for the period k -> k+1
    speed_step: np.ndarray  # plant steps of PLANT_CRANK samples
    speed_rpm: np.ndarray
    elec_step: np.ndarray
    starter_current_A: np.ndarray
    battery_voltage_V: np.ndarray
    key_step: int  # first step with a command other than the rest command
    soc0: float
    coolant_C: float
    ambient_C: float
    injection_step: int | None = None  # first step with injection enabled
    battery_current_A: np.ndarray = field(default_factory=lambda: np.zeros(0))  # PLANT_ELEC, at elec_step (discharge positive)
    starter_speed_rpm: np.ndarray = field(default_factory=lambda: np.zeros(0))  # PLANT_ELEC starter shaft speed, at elec_step
    check: CheckReport | None = field(default=None, repr=False)

    @property
    def n_steps(self) -> int:
        return len(self.commands)

    @property
    def t_speed_s(self) -> np.ndarray:
        return self.speed_step * self.dt_s


def quality_gate(path: Path, report: CheckReport, tol: TraceTolerance) -> None:
    """Raise :class:`TraceError` when the trace's faults exceed ``tol``; name message, fault and tolerance."""
    foreign = [f for f in report.faults if f.kind in ("unknown_id", "not_data_frame")]
    n_foreign = sum(f.count for f in foreign)
    if n_foreign > tol.max_foreign_frames:
        kinds = ", ".join(sorted({f"{f.kind} {f.message}" for f in foreign}))
        raise TraceError(f"{path}: {n_foreign} foreign frames ({kinds}) exceed the tolerance of {tol.max_foreign_frames}")
    for name in USED_MESSAGES:
        st = report.messages.get(name)
        if st is None or st.frames == 0:
            raise TraceError(f"{path}: message {name} is absent; the identification needs it")
        counts: dict[str, int] = {}
        for f in report.faults:
            if f.message == name and f.kind in FRAME_FAULTS:
                counts[f.kind] = counts.get(f.kind, 0) + f.count
        bad = sum(counts.values())
        expected = st.frames + counts.get("lost_frames", 0) + counts.get("stale", 0)
        frac = bad / max(expected, 1)
        if frac > tol.max_fault_frac:
            worst = max(counts, key=lambda k: counts[k])
            detail = ", ".join(f"{k} x{v}" for k, v in sorted(counts.items()))
            raise TraceError(
                f"{path}: message {name}: {bad} faulty or missing frames of {expected} ({100 * frac:.2f} %; {detail}) - "
                f"mostly {worst}; tolerance {100 * tol.max_fault_frac:.2f} %"
            )
        if st.period_s > 0 and st.frames >= 2 and st.max_gap_s > tol.max_gap_periods * st.period_s + 1e-9:
            raise TraceError(
                f"{path}: message {name}: gap of {st.max_gap_s * 1e3:.1f} ms ({st.max_gap_s / st.period_s:.1f} periods) "
                f"exceeds the tolerance of {tol.max_gap_periods:g} periods ({tol.max_gap_periods * st.period_s * 1e3:.0f} ms)"
            )


def soc_from_ocv(voltage_V: float, params: PlantParams) -> float:
    """Battery state of charge from its rest (open-circuit) voltage, inverse of the OCV map."""
    b = params.battery
    v = min(max(voltage_V, b.ocv_V[0]), b.ocv_V[-1])
    return float(np.interp(v, b.ocv_V, b.ocv_soc))


def load_experiment(
    path: str | Path,
    spec: RunSpec,
    model: PlantParams,
    *,
    tolerance: TraceTolerance | None = None,
    codec: MessageCodec | None = None,
) -> Experiment:
    """Read, check and decode one run's trace.

    Parameters
    ----------
    path
        The candump (or ``.asc`` / ``.blf``) trace.
    spec
        The run's test set-up (which case, belt on or off).
    model
        The model parameters the user starts from (control period, OCV map).
    tolerance
        Trace quality tolerance (default ``config/identify.toml`` [quality_gate]).

    Raises
    ------
    TraceError
        The trace cannot be read, lacks a needed message, or its faults
        exceed the tolerance.
    """
    p = Path(path)
    codec = codec or load_codec()
    tol = tolerance if tolerance is not None else load_identify_params().quality_gate
    frames = list(iter_trace(p))
    if not frames:
        raise TraceError(f"{p}: empty trace")
    report = check_trace(frames, codec)
    quality_gate(p, report, tol)

    dt = model.actuators.control_period_s
    rx = Receiver(codec, max_counter_delta=15, accept=USED_MESSAGES)
    cmd_by_step: dict[int, ActuatorCommand] = {}
    crank: list[tuple[int, float]] = []
    elec: list[tuple[int, float, float, float, float]] = []
    coolant: list[tuple[float, float]] = []
    ambient: list[tuple[float, float]] = []
    unwrap = {"PLANT_CRANK": None, "SUP_ENGINE_CMD": None}
    base: dict[str, int] = {"PLANT_CRANK": 0, "SUP_ENGINE_CMD": 0}
    last_crank_step = 0

    def unwrapped(name: str, v16: int) -> int:
        prev = unwrap[name]
        if prev is not None and v16 < prev and prev - v16 > 0x8000:
            base[name] += 0x10000
        unwrap[name] = v16
        return base[name] + v16

    for fr in frames:
        r = rx.receive(frame_to_message(fr))
        if not isinstance(r, Decoded):
            continue
        s = r.signals
        if r.name == "PLANT_CRANK":
            k = unwrapped("PLANT_CRANK", int(s["PlantStep"]))
            last_crank_step = k
            crank.append((k, float(s["EngineSpeedHr"])))
        elif r.name == "SUP_ENGINE_CMD":
            k = unwrapped("SUP_ENGINE_CMD", int(s["StepEcho"]))
            cmd_by_step[k] = command_from_signals(s)
        elif r.name == "PLANT_ELEC":
            # sent in the same burst as that step's PLANT_CRANK, which comes last (plant_sim.node)
            k = last_crank_step + 1
            elec.append((k, float(s["StarterCurrent"]), float(s["BatteryVoltage"]), float(s["BatteryCurrent"]), float(s["StarterSpeed"])))
        elif r.name == "ET1":
            if s["EngCoolantTemp"] is not None:
                coolant.append((last_crank_step + 1, float(s["EngCoolantTemp"])))
        elif r.name == "PLANT_MACHINE":
            if s["AmbientTemp"] is not None:
                ambient.append((last_crank_step + 1, float(s["AmbientTemp"])))
    if not crank:
        raise TraceError(f"{p}: no accepted PLANT_CRANK frame")
    k0 = crank[0][0]
    if k0 > 1:
        raise TraceError(f"{p}: trace starts at plant step {k0}; the identification needs the run from rest (step 0)")
    n_steps = crank[-1][0]
    commands: list[ActuatorCommand | None] = [cmd_by_step.get(k) for k in range(n_steps)]
    rest = next((c for c in commands if c is not None), None)
    key_step = next(
        (k for k, c in enumerate(commands) if c is not None and (c.solenoid or c.injection_enable or c.starter_torque_cmd_Nm > 0)), None
    )
    if key_step is None or rest is None:
        raise TraceError(f"{p}: no start command in the trace (SUP_ENGINE_CMD never switches the starter or injection on)")
    inj = next((k for k, c in enumerate(commands) if c is not None and c.injection_enable), None)
    cs = np.array([c[0] for c in crank])
    sp = np.array([c[1] for c in crank])
    es = np.array([e[0] for e in elec], dtype=int)
    ei = np.array([e[1] for e in elec])
    ev = np.array([e[2] for e in elec])
    eb = np.array([e[3] for e in elec])
    ew = np.array([e[4] for e in elec])
    pre = es < key_step
    if not pre.any():
        raise TraceError(f"{p}: no PLANT_ELEC frame before the key event; the rest voltage (initial state of charge) is unknown")
    soc0 = soc_from_ocv(float(np.mean(ev[pre])), model)
    t_key = key_step * dt
    k_1s = key_step + int(round(1.0 / dt))  # the start's first second: the run's initial temperatures
    cool = [v for k, v in coolant if k <= k_1s] or [v for _, v in coolant]
    amb = [v for k, v in ambient if k <= k_1s] or [v for _, v in ambient]
    if not cool or not amb:
        raise TraceError(f"{p}: no accepted ET1 / PLANT_MACHINE frame: coolant or ambient temperature unknown")
    exp = Experiment(
        name=spec.name,
        path=p,
        spec=spec,
        dt_s=dt,
        commands=commands,
        speed_step=cs,
        speed_rpm=sp,
        elec_step=es,
        starter_current_A=ei,
        battery_voltage_V=ev,
        key_step=key_step,
        soc0=soc0,
        coolant_C=float(np.mean(cool)),
        ambient_C=float(np.mean(amb)),
        injection_step=inj,
        battery_current_A=eb,
        starter_speed_rpm=ew,
        check=report,
    )
    log.info(
        "%s: %d steps, key at %.3f s, SoC %.3f, coolant %.1f degC, ambient %.1f degC%s",
        p.name, n_steps, t_key, soc0, exp.coolant_C, exp.ambient_C,
        "" if inj is None else f", injection from {inj * dt:.3f} s",
    )
    if not math.isfinite(soc0):
        raise TraceError(f"{p}: rest battery voltage not usable")
    return exp
