"""Issue 15, in the closed loop with the real plant: a forger replaces the supervisor's
``SUP_ENGINE_CMD`` while the ESS has the engine stopped (the genuine counter, a valid CRC, the
solenoid, the ESS starter at full torque and the fuel on).  The supervisor sees the starter
feedback (PLANT_ELEC SolenoidFb) with no starter command of its own and raises the FAULT within
one PLANT_ELEC period of the first forged command - before the engine turns - and from then on
its own command has no fuel and no starter."""

from __future__ import annotations

import can
import pytest

from ess.messages import COUNTER_SIGNAL, CRC_SIGNAL
from plant_sim.scripted_operators import initial_conditions, load_operator_params, stop_start_cycle_operator
from sim.build import build
from sim.loop import run_closed_loop
from supervisor.codes import EssState


@pytest.mark.slow
def test_a_forged_crank_of_an_ess_stopped_engine_is_an_unexpected_start_fault_within_100_ms() -> None:
    op = load_operator_params()
    pn, sup = build(stop_start_cycle_operator(op), initial=initial_conditions("stop-start-cycle", op))
    codec = sup.codec
    md = codec.by_name["SUP_ENGINE_CMD"]
    turning = sup.ess.p.engine.engine_stopped_speed_max_rpm
    log: dict[str, float] = {}
    genuine_after: list[dict[str, float]] = []
    tick = sup.tick

    def forged_tick(*a: object, **kw: object) -> list[can.Message]:
        frames = tick(*a, **kw)
        t = pn.step_k * pn.dt
        state = sup.ess.state
        if state is EssState.STOPPED and "stopped" not in log:
            log["stopped"] = t
        forging = "stopped" in log and t >= log["stopped"] + 0.5 and t < log.get("fault", 1e9) + 0.3
        out = []
        for f in frames:
            if f.arbitration_id == md.frame_id:
                vals = codec.decode_raw(md, f.data)
                if "fault" in log:
                    genuine_after.append(dict(vals))
                if forging:
                    log.setdefault("forge", t)
                    ctr = int(vals.pop(COUNTER_SIGNAL))
                    vals.pop(CRC_SIGNAL)
                    vals.update(SolenoidCmd=1, StarterMode=1, StarterTorqueCmd=60.0, InjectionEnable=1, FuelMassCmd=20.0)
                    f = can.Message(arbitration_id=f.arbitration_id, data=codec.encode(md.name, vals, counter=ctr), is_extended_id=True, timestamp=f.timestamp)
            out.append(f)
        return out

    sup.tick = forged_tick  # type: ignore[method-assign]

    def watch(s, p) -> None:
        t = p.step_k * p.dt
        r = p.last_readings
        if "forge" in log and "turn" not in log and r is not None and r.engine_speed_rpm > turning:
            log["turn"] = t
        if s.ess.state is EssState.FAULT and "fault" not in log:
            log["fault"] = t
            log["words"] = " ".join(s.last.events) if s.last is not None else ""  # type: ignore[assignment]

    run_closed_loop(pn, sup, 16.0, record_every=1, on_record=watch, stop_when=lambda s, p: p.step_k * p.dt > log.get("fault", 1e9) + 1.0)
    assert {"stopped", "forge", "turn", "fault"} <= set(log), log
    assert "starter engaged with no start commanded" in log["words"], log  # type: ignore[operator]
    assert log["fault"] - log["turn"] <= 0.100, log  # the bound
    assert log["fault"] < log["turn"], log  # in fact: before the engine turned (the pinion meshes 30 ms after the solenoid)
    elec = codec.by_name["PLANT_ELEC"].cycle_time_s
    assert log["fault"] - log["forge"] <= elec + 2 * pn.dt + 1e-9, log  # the first PLANT_ELEC frame that shows it
    assert sup.ess.state is EssState.FAULT
    assert genuine_after and all(v["InjectionEnable"] == 0 and v["SolenoidCmd"] == 0 and v["StarterTorqueCmd"] == 0 for v in genuine_after)
    print(f"forged crank at {log['forge']:.3f} s, engine past {turning:.0f} rpm at {log['turn']:.3f} s, FAULT at {log['fault']:.3f} s")
