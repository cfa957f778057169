"""``ess plant``: the plant simulator as a long-running process on one CAN bus.

The loop around :class:`plant_sim.node.PlantNode` (which never touches a bus)
in one of two timing modes:

*lockstep*
    The plant is the time master.  It waits until the supervisor is on the bus
    (its safe command), then per control step publishes its frames
    (``PLANT_CRANK`` last, carrying the step counter) and waits for the
    ``SUP_ENGINE_CMD`` echoing that step before it advances.  A run is the same
    whatever the speed of the machine, and without frame loss it is bit for bit
    the in-process run of :func:`sim.loop.run_closed_loop`.  A lost
    command is waited for ``command_timeout_s`` (wall clock), then the plant
    advances with no command: a deadline miss, and after
    ``actuators.watchdog_periods`` misses the actuator watchdog goes safe.
*realtime*
    The plant steps at the wall-clock period boundaries with whatever valid
    command arrived (latest wins).  A period without a new command is a
    deadline miss; the watchdog applies as above.

Frames the plant does not expect - foreign identifiers, wrong DLC, bad CRC or
counter, implausible values - are ignored and counted by the node's receiver; a frame with one
of the plant's own identifiers that the plant did not send is an identifier conflict
(``id_conflicts`` in the summary, ``PLANT_MACHINE.IdConflict`` on the bus), and an untrusted
command stream puts the actuators in the watchdog's safe state (``untrusted_steps``).
SIGINT and SIGTERM end the run cleanly after the current step: the summary is
written and the bus shut down.

Only this loop reads the clock; the node and the plant get simulated time.
"""

from __future__ import annotations

import argparse
import logging
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from ess import paths
from ess.bus import LinkHealth, add_bus_arguments, open_bus, settings_from_args
from ess.config import load, param
from ess.errors import UserError
from ess.messages import load_codec
from ess.receive import Decoded, load_bus_config
from ess.proc import J1939Port, StopFlag, freeze_heap, percentiles_us, raise_receive_buffer, rss_kB, set_realtime_priority, write_json
from plant_sim.diagnostics import plant_faults
from plant_sim.node import PlantNode
from plant_sim.params import load_plant_params
from plant_sim.plant import ActuatorCommand, InitialConditions, Plant, PlantInputs
from plant_sim.scripted_operators import OPERATORS, duty_cycle_operator, initial_conditions, load_operator_params

log = logging.getLogger(__name__)

MODES = ("lockstep", "realtime")


class PeerTimeoutError(UserError):
    """The other node did not appear on the bus in time."""

    exit_code = 5


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class PlantLoopParams:
    """``[plant]`` of ``config/process.toml``: the plant's bus loop."""

    mode: str = param(choices=MODES)
    command_timeout_s: float = param(0.0005, 60.0)
    supervisor_wait_s: float = param(0.1, 3600.0)
    receive_buffer_bytes: int = param(0, 1 << 28)
    overrun_threshold_s: float = param(0.0001, 1.0)
    realtime_priority: int = param(0, 99)


def load_plant_loop_params(*files: str | Path, overrides: dict[str, Any] | None = None) -> PlantLoopParams:
    return load(PlantLoopParams, *(files or (paths.config_file("process"),)), table="plant", overrides=overrides or None)


def build_plant_node(
    operator: str,
    *,
    seed: int = 0,
    lockstep: bool = True,
    control_period_s: float | None = None,
    plant_config: tuple[str | Path, ...] = (),
    process_config: tuple[str | Path, ...] = (),
    resolution: str = "auto",
) -> PlantNode:
    """The plant node of operator ``name``, as :func:`sim.build.build` builds it.

    ``control_period_s`` defaults to ``config/node.toml``'s (the supervisor's period) so both
    processes run the same step; it is read here as a plain TOML value so the plant does not
    import the supervisor package.
    """
    if operator not in OPERATORS:
        raise UserError(f"unknown operator {operator!r} (one of {', '.join(OPERATORS)})")
    op = load_operator_params(*process_config)
    if control_period_s is None:
        import tomllib

        with open(paths.config_file("node"), "rb") as fh:
            control_period_s = float(tomllib.load(fh)["control_period_s"])
    plant = Plant(load_plant_params(*plant_config), seed=seed, initial=initial_conditions(operator, op))
    plant.set_resolution(resolution)
    bus_cfg = load_bus_config()
    codec = load_codec()
    holder: list[PlantNode] = []
    state_names = next(s.choices for s in codec.by_name["SUP_ESS_STATUS"].signals if s.name == "EssState") or {}

    def ess_state() -> str | None:
        status = holder[0].last_status if holder else None
        if status is None or status.get("EssState") is None:
            return None
        return state_names.get(int(status["EssState"]), "UNKNOWN")

    factory = OPERATORS[operator][0]
    source = duty_cycle_operator(op, ess_state) if factory is duty_cycle_operator else factory(op)
    node = PlantNode(
        plant,
        codec,
        source,
        control_period_s,
        lockstep=lockstep,
        max_counter_delta=bus_cfg.monitor.max_counter_delta,
        bus_cfg=bus_cfg,
    )
    holder.append(node)
    return node


# --------------------------------------------------------------------------- helpers


def warm_up_plant(node: PlantNode) -> float:
    """Run every compiled path of the plant once on a spare copy; returns the wall seconds it took.

    numba loads each compiled function from its on-disk cache at its first call
    (and compiles it when the cache is cold): at the first crank step, the first
    mean-value step and the first switch between them.  In real time that is
    several lost periods in the middle of a run, so
    the loop pays it here, before the first frame: the spare plant cranks with
    the ESS motor and with the battery starter, fires, runs on the mean-value
    model and switches back.  The node's own plant is not touched.
    """
    t0 = time.perf_counter()
    spare = Plant(node.plant.params, seed=0, initial=InitialConditions(engine_speed_rpm=850.0))
    inputs = PlantInputs()
    dt = node.dt
    torque = ActuatorCommand(True, "torque", 10.0, False, 0.0)
    battery = ActuatorCommand(True, "battery", 0.0, False, 0.0)
    fire = ActuatorCommand(False, "torque", 0.0, True, 20.0)
    for resolution, cmd in (("crank", fire), ("mean", fire), ("crank", fire), ("mean", ActuatorCommand(False, "torque", 0.0, False, 0.0))):
        spare.set_resolution(resolution)
        for _ in range(10):
            spare.step(cmd, inputs, dt)
    spare = Plant(node.plant.params, seed=0, initial=InitialConditions())
    spare.set_resolution("auto")
    for cmd in (torque, battery):
        for _ in range(10):
            spare.step(cmd, inputs, dt)
    spare.true_state()
    return time.perf_counter() - t0


# --------------------------------------------------------------------------- the loop


SERIES = ("t_s", "engine_speed_rpm", "ess_state", "solenoid", "injection_enable", "starter_torque_cmd_Nm", "watchdog_tripped")


class PlantLoop:
    """Moves the plant node's frames over a python-can bus in lockstep or real time.

    Parameters
    ----------
    node
        The plant node (its ``lockstep`` flag must match ``params.mode``).
    bus
        An open bus; the caller shuts it down.
    params
        Loop settings.
    record_every
        Record the series every n-th step (as ``run_closed_loop(record_every=n)``).
    rx_drop_frac, seed
        Drop this fraction of received frames before the node sees them (seeded): frame
        loss for the robustness tests.
    stop
        Checked once per step; set by the signal handlers.
    rss_every_s
        Sample this process's RSS every so many simulated seconds (0: never).
    """

    def __init__(
        self,
        node: PlantNode,
        bus: can.BusABC,
        params: PlantLoopParams,
        *,
        record_every: int = 1,
        rx_drop_frac: float = 0.0,
        seed: int = 0,
        stop: StopFlag | None = None,
        rss_every_s: float = 0.0,
        j1939: Any = None,
    ) -> None:
        if node.lockstep != (params.mode == "lockstep"):
            raise ValueError("PlantNode.lockstep must match the loop mode")
        self.node = node
        self.bus = bus
        self.p = params
        self.record_every = max(1, record_every)
        self.rx_drop_frac = rx_drop_frac
        self._rng = random.Random(seed)
        self.stop = stop or StopFlag()
        self.rss_every_steps = int(round(rss_every_s / node.dt)) if rss_every_s > 0 else 0
        codec = node.codec
        self._cmd_id = codec.by_name["SUP_ENGINE_CMD"].frame_id
        self._crank_id = codec.by_name["PLANT_CRANK"].frame_id
        self.series: dict[str, list[float]] = {k: [] for k in SERIES}
        self.events: list[dict[str, Any]] = []
        self.rss: list[tuple[float, int]] = []
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_dropped = 0
        self.send_errors = 0
        self.command_timeouts = 0
        self.overruns = 0
        self.rtt_s: list[float] = []
        self.step_s: list[float] = []  # real time: wall time of step + send + bookkeeping
        self.late_s: list[float] = []  # real time: how late after its period boundary each step began
        self.echo_lag: dict[int, int] = {}
        self._t_crank_sent = 0.0
        self.last_command_step: int | None = None  # the step that last executed a fresh command
        self._prev: dict[str, Any] = {}
        self.wall_s = 0.0
        self.link = LinkHealth("plant", logger=log)
        self.j1939 = j1939  # ess.j1939.netlayer.NetworkLayer, or None (no J1939 citizenship)
        self.port = J1939Port(j1939, bus, self.link, logger=log) if j1939 is not None else None
        self._faults: frozenset[str] = frozenset()

    # ------------------------------------------------------------------ I/O
    def _send(self, frames: list[can.Message]) -> None:
        port = self.port
        if port is not None:
            faults = plant_faults(self.node.last_readings)
            if faults != self._faults:
                log.info("t=%.3f s DTCs: %s", self.node.t_s, " ".join(sorted(faults)) or "none")
                self._faults = faults
            port.layer.set_faults(faults, port.clock())
        for f in frames:
            try:
                if port is not None:
                    if not port.send(f):
                        continue  # withheld: no address claimed
                else:
                    self.bus.send(f)
                self.frames_sent += 1
            except (can.CanError, OSError) as exc:
                self.send_errors += 1
                self.link.failed("send", exc)
            else:
                if self.link.down:
                    self.link.ok()
        self._t_crank_sent = time.perf_counter()

    def _recv(self, timeout: float) -> can.Message | None:
        if self.port is not None:
            return self.port.recv(timeout)
        return self.link.recv(self.bus, timeout)

    def _handle(self, msg: can.Message) -> None:
        """One received frame: injected losses, then the node (whose receive path tells the
        plant's own echoes from identifier conflicts: ess.receive.Receiver)."""
        if self.node.rx.echo(msg):  # its own frame back; a foreign one with its identifier is a conflict
            return
        self.frames_received += 1
        if self.rx_drop_frac and self._rng.random() < self.rx_drop_frac:
            self.frames_dropped += 1
            return
        r = self.node.on_frame(msg)
        if isinstance(r, Decoded) and r.name == "SUP_ENGINE_CMD":
            lag = (self.node.step_k - int(r.signals["StepEcho"])) & 0xFFFF
            self.echo_lag[lag] = self.echo_lag.get(lag, 0) + 1
            if lag == 0 and len(self.rtt_s) < 100_000:  # bounded: a soak must not grow
                self.rtt_s.append(time.perf_counter() - self._t_crank_sent)
        elif r is None:
            pass

    def _recv_until(self, deadline: float, until_command: bool) -> bool:
        """Receive until ``deadline`` (perf_counter) or, with ``until_command``, a command is pending."""
        node = self.node
        while True:
            if until_command and node.command_pending:
                return True
            if self.stop.set:
                return False
            rem = deadline - time.perf_counter()
            if rem <= 0.0:
                # what already arrived is not late (this process may itself have been descheduled
                # past the deadline): read it before calling the step a miss
                while not (until_command and node.command_pending) and (msg := self._recv(0.0)) is not None:
                    self._handle(msg)
                return node.command_pending
            msg = self._recv(rem)
            if msg is not None:
                self._handle(msg)

    def wait_for_supervisor(self) -> None:
        """Block until a ``SUP_ENGINE_CMD`` is seen (the supervisor's safe hello); discard it."""
        deadline = time.perf_counter() + self.p.supervisor_wait_s
        log.info("waiting up to %.0f s for the supervisor", self.p.supervisor_wait_s)
        heard = False
        while not self.stop.set:
            rem = deadline - time.perf_counter()
            if rem <= 0:
                raise PeerTimeoutError(f"no supervisor frame on the bus within {self.p.supervisor_wait_s:g} s")
            msg = self._recv(min(rem, 0.5))
            if msg is not None and msg.arbitration_id == self._cmd_id:
                heard = True
            # J1939: the plant's own claim must stand too (or have failed for good), else its first
            # frames would be withheld and a lockstep supervisor would wait for them
            if heard and (self.port is None or self.port.layer.state in ("claimed", "cannot_claim")):
                break
        # the hellos carry StepEcho 0 and are not part of the run: let the node never see them
        while self._recv(0.0) is not None:
            pass
        log.info("supervisor on the bus")

    # ------------------------------------------------------------------ bookkeeping
    def _observe(self, k: int) -> None:
        node = self.node
        r = node.last_readings
        status = node.last_status
        ess = int(status["EssState"]) if status is not None else -1
        cur = {
            "pinion_engaged": bool(r.pinion_engaged),
            "watchdog_tripped": bool(r.watchdog_tripped),
            "ess_state": ess,
        }
        if cur != self._prev:
            for key, v in cur.items():
                if self._prev.get(key) != v:
                    self.events.append({"step": node.step_k, "t_s": node.t_s, "what": key, "value": v})
                    log.info("t=%.3f s step %d: %s -> %s", node.t_s, node.step_k, key, v)
            self._prev = cur
        if k % self.record_every == 0:
            ts = node.plant.true_state()
            cmd = node.plant.active_command()
            s = self.series
            s["t_s"].append(ts.t_s)
            s["engine_speed_rpm"].append(ts.engine_speed_rpm)
            s["ess_state"].append(float(ess))
            s["solenoid"].append(float(cmd.solenoid))
            s["injection_enable"].append(float(cmd.injection_enable))
            s["starter_torque_cmd_Nm"].append(cmd.starter_torque_cmd_Nm)
            s["watchdog_tripped"].append(float(r.watchdog_tripped))
        if self.rss_every_steps and k % self.rss_every_steps == 0:
            self.rss.append((node.t_s, rss_kB()))

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float) -> dict[str, Any]:
        """Run ``duration_s`` of simulated time (or until stopped); return the summary."""
        n_steps = int(round(duration_s / self.node.dt))
        t0 = time.perf_counter()
        if self.p.mode == "lockstep":
            k = self._run_lockstep(n_steps)
        else:
            k = self._run_realtime(n_steps)
        self.wall_s = time.perf_counter() - t0
        return self.summary(k)

    def _run_lockstep(self, n_steps: int) -> int:
        node = self.node
        self.wait_for_supervisor()
        t_start = time.perf_counter()
        k = 0
        while k < n_steps and not self.stop.set:
            if k > 0:
                timeout = self.p.supervisor_wait_s if k == 1 else self.p.command_timeout_s
                if not self._recv_until(time.perf_counter() + timeout, until_command=True) and not self.stop.set:
                    self.command_timeouts += 1
                    log.debug("step %d: no command within %.3f s", node.step_k, timeout)
            if self.stop.set:
                break
            if k == 1:
                t_start = time.perf_counter()  # the first answer includes the supervisor's warm-up
            if node.command_pending:
                self.last_command_step = node.step_k + 1
            frames = node.step()
            self._send(frames)
            self._observe(k)
            k += 1
        self._lockstep_wall_s = time.perf_counter() - t_start
        return k

    def _run_realtime(self, n_steps: int) -> int:
        node = self.node
        dt = node.dt
        self.wait_for_supervisor()
        t_next = time.perf_counter()
        k = 0
        while k < n_steps and not self.stop.set:
            self._recv_until(t_next, until_command=False)
            late = time.perf_counter() - t_next
            if late > self.p.overrun_threshold_s:
                self.overruns += 1
                if late > 10 * dt:  # far behind (debugger, suspended): re-anchor instead of racing
                    t_next = time.perf_counter()
            if node.command_pending:
                self.last_command_step = node.step_k + 1
            t_step = time.perf_counter()
            frames = node.step()
            self._send(frames)
            self._observe(k)
            if len(self.step_s) < 100_000:  # bounded: a soak must not grow
                self.step_s.append(time.perf_counter() - t_step)
                self.late_s.append(max(late, 0.0))
            k += 1
            t_next += dt
        return k

    def summary(self, steps: int) -> dict[str, Any]:
        node = self.node
        sim_s = steps * node.dt
        paced_wall = getattr(self, "_lockstep_wall_s", self.wall_s)
        return {
            "mode": self.p.mode,
            "steps": steps,
            "sim_s": sim_s,
            "wall_s": self.wall_s,
            "real_time_factor": (sim_s / paced_wall) if paced_wall > 0 else None,
            "stopped_by": self.stop.signal,
            "deadline_misses": node.deadline_misses,
            "command_timeouts": self.command_timeouts,
            "stale_echoes": node.stale_echoes,
            "overruns": self.overruns,
            "echo_lag_steps": {str(k): v for k, v in sorted(self.echo_lag.items())},
            "round_trip": percentiles_us(self.rtt_s),
            "step_wall": percentiles_us(self.step_s),
            "step_late": percentiles_us(self.late_s),
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "frames_dropped_injected": self.frames_dropped,
            "own_echoes": node.rx.own_echoes,
            "id_conflicts": dict(node.rx.conflicts),
            "untrusted_events": dict(node.rx.untrusted_events),
            "untrusted_steps": node.untrusted_steps,
            "counter_resyncs": dict(node.rx.resyncs),
            "send_errors": self.send_errors,
            "link": self.link.summary(),
            "rx_accepted": dict(node.rx.accepted),
            "rx_rejected": node.rx.rejected_by_reason(),
            "rx_ignored": node.rx.ignored,
            "last_command_step": self.last_command_step,
            "control_period_s": node.dt,
            "watchdog_periods": node.plant.params.actuators.watchdog_periods,
            "watchdog_tripped_at_end": bool(node.last_readings.watchdog_tripped) if node.last_readings else None,
            "j1939": self.j1939.summary() if self.j1939 is not None else None,
            "events": self.events,
            "rss_kB": self.rss,
            "record_every": self.record_every,
            "series": self.series,
        }


# --------------------------------------------------------------------------- entry points


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``ess plant`` (the bus process)."""
    add_bus_arguments(parser)
    parser.add_argument("--mode", choices=MODES, help="timing mode (default: [plant] mode of config/process.toml)")
    parser.add_argument("--operator", default="stop-start-cycle", choices=tuple(OPERATORS), help="scripted operator (default stop-start-cycle)")
    parser.add_argument("--duration-s", type=float, default=20.0, help="simulated time to run (default 20 s)")
    parser.add_argument("--seed", type=int, default=0, help="plant sensor-noise seed (as the in-process run)")
    parser.add_argument("--process-config", action="append", default=[], metavar="FILE", help="process settings merged over config/process.toml")
    parser.add_argument("--plant-config", action="append", default=[], metavar="FILE", help="plant parameters (default config/plant.toml)")
    parser.add_argument("--command-timeout-s", type=float, help="lockstep: wait for a step's command (overrides the config)")
    parser.add_argument("--resolution", default="auto", choices=("auto", "crank", "mean"), help="plant model resolution (default auto)")
    parser.add_argument("--record-every", type=int, default=1, help="record the series every n-th step (default 1)")
    parser.add_argument("--rss-every-s", type=float, default=0.0, help="sample RSS every so many simulated seconds (default never)")
    parser.add_argument("--rx-drop-frac", type=float, default=0.0, help="drop this fraction of received frames (test frame loss)")
    parser.add_argument("--drop-seed", type=int, default=1, help="seed of the injected frame loss")
    parser.add_argument("--out", metavar="FILE", help="write the run summary and series as JSON")
    parser.add_argument("--j1939-config", action="append", default=[], metavar="FILE", help="J1939 settings merged over config/j1939.toml (NAME, addresses, DTC table)")


def main(args: argparse.Namespace) -> int:
    """Run the plant process; returns the exit code (a UserError propagates to the CLI)."""
    files = (paths.config_file("process"), *args.process_config)
    overrides: dict[str, Any] = {}
    if args.mode:
        overrides["mode"] = args.mode
    if args.command_timeout_s is not None:
        overrides["command_timeout_s"] = args.command_timeout_s
    params = load_plant_loop_params(*files, overrides=overrides or None)
    if not 0.0 <= args.rx_drop_frac < 1.0:
        raise UserError("--rx-drop-frac must be in [0, 1)")
    node = build_plant_node(
        args.operator,
        seed=args.seed,
        lockstep=params.mode == "lockstep",
        plant_config=tuple(args.plant_config),
        process_config=files,
        resolution=args.resolution,
    )
    from ess.j1939.netlayer import build_layer
    from ess.j1939.params import load_j1939

    j1939 = build_layer("PLANT", ((md.frame_id, md.sender) for md in node.codec.by_name.values()), load_j1939(paths.config_file("j1939"), *args.j1939_config))
    stop = StopFlag()
    stop.install()
    settings = settings_from_args(args)
    bus = open_bus(settings)
    try:
        raise_receive_buffer(bus, params.receive_buffer_bytes)
        rt = params.mode == "realtime" and set_realtime_priority(params.realtime_priority)
        loop = PlantLoop(
            node,
            bus,
            params,
            record_every=args.record_every,
            rx_drop_frac=args.rx_drop_frac,
            seed=args.drop_seed,
            stop=stop,
            rss_every_s=args.rss_every_s,
            j1939=j1939,
        )
        log.info("plant: %s, operator %s, %.1f s, %s", params.mode, args.operator, args.duration_s, settings.describe())
        log.info("plant warm-up (compiled paths loaded) %.0f ms", 1e3 * warm_up_plant(node))
        freeze_heap()  # no full-heap collector walks inside the loop
        loop.port.start()  # Request for Address Claimed, then the engine's Address Claimed
        summary = loop.run(args.duration_s)
    finally:
        bus.shutdown()
    summary["operator"] = args.operator
    summary["realtime_priority"] = params.realtime_priority if rt else 0
    summary["seed"] = args.seed
    summary["bus"] = settings.describe()
    log.info(
        "plant done: %d steps, %.2f s wall, %d deadline misses, rejected %s",
        summary["steps"],
        summary["wall_s"],
        summary["deadline_misses"],
        summary["rx_rejected"],
    )
    if args.out:
        write_json(args.out, summary)
    return 0


def cli(argv: list[str] | None = None) -> int:
    """``python -m plant_sim.process``: the same as ``ess plant`` without the ``ess`` front end."""
    from ess.cli import standalone

    return standalone("python -m plant_sim.process", "plant", __doc__.splitlines()[0], add_arguments, main, argv)


if __name__ == "__main__":
    sys.exit(cli())
