"""``ess supervisor``: the supervisor as a long-running process on one CAN bus.

The loop around :class:`supervisor.node.SupervisorNode` (which never touches a
bus or a clock):

1. Until the plant is heard, it repeats the safe command (starter off, no
   fuel) every ``hello_period_s``: the actuators are held safe, and a lockstep
   plant learns that the supervisor is listening.
2. Every received frame goes to the node; on each ``PLANT_CRANK`` (the last
   frame of a plant step) the node ticks and its frames are sent with
   ``SUP_ENGINE_CMD`` *last*, so over an in-order bus the plant has filed the
   status frame before the command that releases its next step.
3. Silence, real time (``time_source="frame"``): with no frame for
   ``silence_timeout_s`` the loop ticks anyway on the wall clock.  The receive
   monitor then marks the silent inputs stale, the node's safety gate withholds
   the starter and fuel, and ``SUP_ESS_STATUS`` reports ``InputsStale``.
   Silence, lockstep (``time_source="step"``): simulated time is the plant's step
   counter and nothing else - a slow plant step is waited for, never turned into
   simulated time.  After ``lockstep_silence_timeout_s`` without a frame the loop
   logs it once, counts it and repeats the safe command (with a step echo no step
   can match, so it is never taken as an answer) every ``hello_period_s``, which
   is also how a restarted plant finds the supervisor on the bus.
4. SIGINT/SIGTERM: the safe command is sent, the summary written, the bus
   shut down, exit 0.

Start-up (issue 14): the protection state of ``--state-dir`` (systemd's
``StateDirectory=``) is read before the bus opens; the node adopts the machine
as its first frames show it (:meth:`supervisor.node.SupervisorNode.tick`), and
every change of the protection state is written (:mod:`supervisor.persist`)
before the frames of that tick go out.  Under systemd (``NOTIFY_SOCKET``) the
loop reports ``READY=1`` once the bus is open and ``WATCHDOG=1`` from the loop
itself, so a hung loop is restarted.  Send and receive failures (a link down)
are reported once per outage and counted (:class:`ess.bus.LinkHealth`).

Frames from unknown identifiers, with a wrong DLC, CRC or counter, or with
implausible values are ignored by the node's receiver and counted; the counts
are in the summary (``--summary FILE``) and the log.  A frame with one of the supervisor's own
identifiers is its own echo only if the receive path recorded that payload as sent
(:meth:`ess.receive.Receiver.echo`); any other is an identifier conflict (``id_conflicts`` in the
summary, and the node's safe side: :mod:`supervisor.node`).
"""

from __future__ import annotations

import argparse
import logging
import os
import random
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from ess import paths
from ess.proc import J1939Port, StopFlag, freeze_heap, percentiles_us, raise_receive_buffer, set_realtime_priority, write_json
from ess.bus import LinkHealth, add_bus_arguments, open_bus, settings_from_args
from ess.config import ConfigError, load, param
from ess.errors import UserError
from ess.receive import Decoded
from supervisor.codes import EssState
from supervisor.node import STARTER_INPUTS, SupervisorNode
from supervisor.diagnostics import supervisor_faults, view_of
from supervisor.persist import Loaded, StateStore, Stamp, identity

log = logging.getLogger(__name__)

MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class SupervisorLoopParams:
    """``[supervisor]`` of ``config/process.toml``: the supervisor's bus loop."""

    hello_period_s: float = param(0.001, 10.0)
    silence_timeout_s: float = param(0.0005, 10.0)
    lockstep_silence_timeout_s: float = param(0.001, 60.0)
    receive_buffer_bytes: int = param(0, 1 << 28)
    realtime_priority: int = param(0, 99)
    warm_restart_max: int = param(0, 1000)
    warm_restart_window_s: float = param(1.0, 86400.0)


def _exec_age_s() -> float | None:
    """Seconds since this process was exec'ed (Linux: /proc/self/stat start time; 10 ms resolution)."""
    try:
        fields = open("/proc/self/stat").read().rsplit(")", 1)[1].split()
        start_s = int(fields[19]) / os.sysconf("SC_CLK_TCK")
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start_s
    except (OSError, ValueError, IndexError):
        return None


class SystemdNotifier:
    """``sd_notify(3)`` as the protocol is: one datagram to ``$NOTIFY_SOCKET`` (no library: the
    protocol is ten lines, and a gateway image then needs no extra package).  Without
    ``NOTIFY_SOCKET`` (not under systemd) every call does nothing."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        addr = env.get("NOTIFY_SOCKET", "")
        self.addr = "\0" + addr[1:] if addr.startswith("@") else addr  # "@": an abstract socket
        usec = env.get("WATCHDOG_USEC", "")
        # systemd's advice: ping at half the watchdog period
        self.watchdog_every_s = int(usec) / 2e6 if usec.isdigit() and int(usec) > 0 else None
        self._sock: socket.socket | None = None
        self._next_ping = 0.0
        self.sent = 0
        self.failed = 0

    def notify(self, state: str) -> None:
        if not self.addr:
            return
        try:
            if self._sock is None:
                # non-blocking: a notification must never stall the control loop (a full queue
                # drops it; the next ping comes half a watchdog period later)
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
            self._sock.sendto(state.encode(), self.addr)
            self.sent += 1
        except OSError as exc:
            self.failed += 1
            if self.failed == 1:
                log.warning("sd_notify %s failed: %s", state.split("=")[0], exc)

    def ping(self, now: float) -> None:
        """WATCHDOG=1 at most every half watchdog period (``now``: perf_counter)."""
        if self.watchdog_every_s is not None and now >= self._next_ping:
            self._next_ping = now + self.watchdog_every_s
            self.notify("WATCHDOG=1")


def load_supervisor_loop_params(*files: str | Path, overrides: dict[str, Any] | None = None) -> SupervisorLoopParams:
    return load(SupervisorLoopParams, *(files or (paths.config_file("process"),)), table="supervisor", overrides=overrides or None)


class SupervisorLoop:
    """Moves the supervisor node's frames over a python-can bus.

    Parameters
    ----------
    node
        The supervisor node; ``time_source="step"`` for lockstep, ``"frame"`` for real time.
    bus
        An open bus; the caller shuts it down.
    params
        Loop settings.
    rx_drop_frac, seed
        Drop this fraction of received frames before the node sees them (seeded frame loss).
    stop
        Set by the signal handlers; checked after every frame and timeout.
    keep_latency
        Keep at most this many latency samples (the newest are dropped beyond it).
    """

    def __init__(
        self,
        node: SupervisorNode,
        bus: can.BusABC,
        params: SupervisorLoopParams,
        *,
        rx_drop_frac: float = 0.0,
        seed: int = 1,
        stop: StopFlag | None = None,
        keep_latency: int = 100_000,
        store: StateStore | None = None,
        notifier: SystemdNotifier | None = None,
        j1939: Any = None,
        j1939_restart_address: int | None = None,
        diag_grace_s: float = 4.0,
    ) -> None:
        self.node = node
        self.j1939 = j1939  # ess.j1939.netlayer.NetworkLayer, or None: no J1939 citizenship (in-process tests of the loop alone)
        self._restart_address = j1939_restart_address
        self._diag_grace_s = diag_grace_s
        # the DTCs restored from the state file are the previous tick's faults (latched ones go on)
        self._faults: frozenset[str] = frozenset(j1939.stack.store.active) if j1939 is not None else frozenset()
        self._adopted_at: float | None = None
        self.store = store
        self.notifier = notifier or SystemdNotifier({})
        self.link = LinkHealth("supervisor", logger=log)
        self._saved_key: tuple[object, ...] | None = None
        self.state_writes = 0
        self._resyncs_seen = 0
        self._resync_ticks: int | None = None
        self.resync_recovery_ticks: list[int] = []  # per resynchronisation: ticks until the inputs were valid
        self.lockstep_silences = 0
        self._silent_since: float | None = None
        self._next_silent_hello = 0.0
        self.t_first_command: float | None = None  # perf_counter of the first command after adoption
        self.exec_to_first_command_s: float | None = None
        self.started_s: Any = _exec_age_s  # seconds since the process (or the warm-restart worker) started
        self.bus = bus
        self.p = params
        self.stepped = node.time_source == "step"
        self.silence_s = params.lockstep_silence_timeout_s if self.stepped else params.silence_timeout_s
        self.rx_drop_frac = rx_drop_frac
        self._rng = random.Random(seed)
        self.stop = stop or StopFlag()
        self.keep_latency = keep_latency
        codec = node.codec
        self._plant_ids = frozenset(md.frame_id for md in codec.by_name.values() if md.sender == "PLANT")
        self._cmd_id = codec.by_name["SUP_ENGINE_CMD"].frame_id
        self._status_id = codec.by_name["SUP_ESS_STATUS"].frame_id
        self.status_sent_stale = 0
        self.ticks = 0
        self.silent_ticks = 0
        self.hellos = 0
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_dropped = 0
        self.send_errors = 0
        self.latency_s: list[float] = []
        self.first_stale: dict[str, Any] | None = None
        self.starter_while_stale = 0
        self.fuel_while_stale = 0
        self.ess_transitions: list[dict[str, Any]] = []
        self._last_state: int | None = None
        self._t_crank_wall = time.perf_counter()
        self._t_crank_node = 0.0
        self._heard_plant = False
        self.port = J1939Port(j1939, bus, self.link, logger=log) if j1939 is not None else None

    # ------------------------------------------------------------------ I/O
    def _send(self, frames: list[can.Message]) -> None:
        # SUP_ENGINE_CMD closes the supervisor's step: send it last
        frames = sorted(frames, key=lambda f: f.arbitration_id == self._cmd_id)
        rec = self.node.last
        for f in frames:
            if f.arbitration_id == self._status_id and rec is not None and rec.stale:
                self.status_sent_stale += 1  # this SUP_ESS_STATUS carries InputsStale = 1
            try:
                if self.port is not None:
                    if not self.port.send(f):
                        continue  # withheld: no address claimed (yet, or any more)
                else:
                    self.bus.send(f)
                self.frames_sent += 1
            except (can.CanError, OSError) as exc:
                self.send_errors += 1
                self.link.failed("send", exc)
            else:
                if self.link.down:
                    self.link.ok()

    def _diagnose(self) -> None:
        """The node's faults of this tick to the J1939 layer (DTCs, DM1 on change)."""
        if self.j1939 is None:
            return
        node = self.node
        if node.last is None:
            return
        if self._adopted_at is None:
            self._adopted_at = node.last.t_s
        view = view_of(node, self._diag_grace_s, self._adopted_at)
        if view is None:
            return
        faults = supervisor_faults(view, self._faults)
        if faults != self._faults:
            new, gone = faults - self._faults, self._faults - faults
            log.info("t=%.3f s DTCs: %s%s", view.t_s, " ".join(f"+{f}" for f in sorted(new)), "".join(f" -{f}" for f in sorted(gone)))
            self._faults = faults
        self.j1939.set_faults(faults, self.port.clock())

    def _persist(self) -> None:
        """Write the protection state when it changed (before this tick's frames go out)."""
        node = self.node
        if self.store is None or not node.adopted:
            return
        key = node.protection_key() if self.j1939 is None else (node.protection_key(), self.j1939.snapshot_key())
        if key != self._saved_key:
            self._saved_key = key
            state = node.protection_state()
            if self.j1939 is not None:
                state = {**state, "j1939": self.j1939.snapshot()}
            if self.store.save(state):
                self.state_writes += 1

    def _after_tick(self, silent: bool) -> None:
        rec = self.node.last
        if rec is None:
            return
        node = self.node
        if node.time_resyncs != self._resyncs_seen:  # a new time line: count the ticks until the inputs are valid
            self._resyncs_seen = node.time_resyncs
            self._resync_ticks = 0
        if self._resync_ticks is not None:
            self._resync_ticks += 1
            if not rec.stale and not rec.invalid:
                self.resync_recovery_ticks.append(self._resync_ticks)
                log.info("inputs valid %d tick(s) after the time base resynchronised", self._resync_ticks)
                self._resync_ticks = None
        state = int(rec.ess.state)
        if state != self._last_state:
            self.ess_transitions.append({"t_s": rec.t_s, "state": EssState(state).name, "silent": silent})
            self._last_state = state
        stale_starter = rec.stale & set(STARTER_INPUTS)
        if rec.stale and self.first_stale is None and self._heard_plant:
            self.first_stale = {
                "t_s": rec.t_s,
                "node_s_since_last_crank": rec.t_s - self._t_crank_node,
                "wall_s_since_last_crank": time.perf_counter() - self._t_crank_wall,
                "stale": sorted(rec.stale),
                "silent_tick": silent,
            }
            log.warning("inputs stale at t=%.3f s: %s", rec.t_s, ", ".join(sorted(rec.stale)))
        if stale_starter:
            cmd = rec.command
            if cmd.solenoid or cmd.starter_torque_cmd_Nm > 0.0:
                self.starter_while_stale += 1
            if cmd.injection_enable and "PLANT_CRANK" in rec.stale:
                self.fuel_while_stale += 1

    def _handle(self, msg: can.Message, t_in: float) -> None:
        fid = msg.arbitration_id
        if self.node.rx.echo(msg):  # its own frame back (udp_multicast loops sends back); a foreign one is a conflict
            return
        self.frames_received += 1
        if self.rx_drop_frac and self._rng.random() < self.rx_drop_frac:
            self.frames_dropped += 1
            return
        node = self.node
        r = node.on_frame(msg)
        if isinstance(r, Decoded) and fid in self._plant_ids:
            self._heard_plant = True
            if r.name == "PLANT_CRANK":
                self._t_crank_wall = t_in
                self._t_crank_node = node.now_s
                if self._silent_since is not None:
                    log.info("plant heard again after %.3f s of silence (lockstep: time waited, not simulated)", t_in - self._silent_since)
                    self._silent_since = None
                frames = node.tick()
                self._diagnose()
                self._persist()
                self._send(frames)
                if self.t_first_command is None and node.adopted:
                    self.t_first_command = time.perf_counter()
                    age = self.started_s()
                    self.exec_to_first_command_s = age
                    log.info("first command after adoption: %s, %s after the start", node.ess.state.name, "?" if age is None else f"{1e3 * age:.0f} ms")
                if len(self.latency_s) < self.keep_latency:
                    self.latency_s.append(time.perf_counter() - t_in)
                self.ticks += 1
                self._after_tick(False)

    def _silent_tick(self) -> None:
        """Real time only: a tick on the wall clock, so silent inputs go stale."""
        node = self.node
        frames = node.tick(now_s=max(node.now_s, time.time()))
        self._diagnose()
        self._persist()
        self._send(frames)
        self.silent_ticks += 1
        self._after_tick(True)

    def _lockstep_silence(self, t: float) -> None:
        """Lockstep: no frame for a while.  Time does not move; the safe command is repeated
        (an echo no step matches) so a restarted plant finds the supervisor."""
        if self._silent_since is None:
            self._silent_since = self._t_crank_wall
            self.lockstep_silences += 1
            self.node.peer_silent()
            log.info("lockstep: no plant frame for %.3f s; waiting (simulated time stays at %.3f s), safe command repeated", t - self._t_crank_wall, self.node.now_s)
        if t >= self._next_silent_hello:
            self._send(self.node.safe_frames(foreign_echo=True))
            self.hellos += 1
            self._next_silent_hello = t + self.p.hello_period_s

    # ------------------------------------------------------------------ run
    def run(self, max_wall_s: float | None = None) -> None:
        """Serve until stopped (signal) or ``max_wall_s`` of wall time."""
        t_end = None if max_wall_s is None else time.perf_counter() + max_wall_s
        notifier = self.notifier
        notifier.notify("READY=1")  # the bus is open and the loop listens
        if self.port is not None:
            a = self._restart_address
            # a restart re-claims the address it held; J1939-81 lets an address of 0..127/248..253
            # be used at once after its Address Claimed (a first start waits the 250 ms)
            self.port.start(a, immediate=a is not None)
        next_hello = time.perf_counter()
        while not self.stop.set and not self._heard_plant:
            now = time.perf_counter()
            notifier.ping(now)
            if t_end is not None and now >= t_end:
                break
            if now >= next_hello:
                self._send(self.node.safe_frames())
                self.hellos += 1
                next_hello = now + self.p.hello_period_s
            msg = self._recv(max(0.0, min(next_hello - time.perf_counter(), 0.5)))
            if msg is not None:
                self._handle(msg, time.perf_counter())
        if self._heard_plant:
            log.info("plant heard after %d safe hello frames", self.hellos)
        silence = self.silence_s
        stepped = self.stepped
        while not self.stop.set:
            t = time.perf_counter()
            notifier.ping(t)
            if t_end is not None and t >= t_end:
                break
            msg = self._recv(min(silence, self.p.hello_period_s) if stepped and self._silent_since is not None else silence)
            t_in = time.perf_counter()
            if msg is not None:
                self._handle(msg, t_in)
            elif t_in - self._t_crank_wall >= silence:
                if stepped:
                    self._lockstep_silence(t_in)
                else:
                    self._silent_tick()

    def _recv(self, timeout: float) -> can.Message | None:
        if self.port is not None:
            return self.port.recv(timeout)
        return self.link.recv(self.bus, timeout)

    def shutdown_safe(self) -> None:
        """Send the safe command (starter off, no fuel) before the bus closes."""
        frames = self.node.safe_frames()
        self._send(frames)
        log.info("safe command sent")

    def summary(self) -> dict[str, Any]:
        node = self.node
        last = node.last
        return {
            "time_source": node.time_source,
            "stopped_by": self.stop.signal,
            "ticks": self.ticks,
            "silent_ticks": self.silent_ticks,
            "hellos": self.hellos,
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "frames_dropped_injected": self.frames_dropped,
            "own_echoes": node.rx.own_echoes,
            "id_conflicts": dict(node.rx.conflicts),
            "untrusted_events": dict(node.rx.untrusted_events),
            "counter_resyncs": dict(node.rx.resyncs),
            "time_rejects": node.time_rejects,
            "send_errors": self.send_errors,
            "rx_accepted": dict(node.rx.accepted),
            "rx_rejected": node.rx.rejected_by_reason(),
            "rx_ignored": node.rx.ignored,
            "latency": percentiles_us(self.latency_s),
            "first_stale": self.first_stale,
            "status_frames_inputs_stale": self.status_sent_stale,
            "starter_commanded_while_stale": self.starter_while_stale,
            "fuel_commanded_while_stale": self.fuel_while_stale,
            "ess_transitions": self.ess_transitions,
            "stops": node.ess.stops if hasattr(node.ess, "stops") else None,
            "last_t_s": last.t_s if last else None,
            "last_state": EssState(int(last.ess.state)).name if last else None,
            "last_stale": sorted(last.stale) if last else None,
            "fault_reported": node.fault_reported,
            "link": self.link.summary(),
            "lockstep_silences": self.lockstep_silences,
            "time_resyncs": node.time_resyncs,
            "resync_recovery_ticks": self.resync_recovery_ticks,
            "adoption": node.adoption,
            "exec_to_first_command_s": self.exec_to_first_command_s,
            "state_writes": self.state_writes,
            "state_write_errors": self.store.write_errors if self.store is not None else 0,
            "sd_notify_sent": self.notifier.sent,
            "j1939": self.j1939.summary() if self.j1939 is not None else None,
        }


# --------------------------------------------------------------------------- entry points


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``ess supervisor``."""
    add_bus_arguments(parser)
    parser.add_argument("--mode", choices=MODES, help="timing mode; must match the plant's (default: [plant] mode of config/process.toml)")
    parser.add_argument("--process-config", action="append", default=[], metavar="FILE", help="process settings merged over config/process.toml")
    parser.add_argument("--controllers", action="append", default=[], metavar="FILE", help="controller parameters (default config/controllers.toml)")
    parser.add_argument("--ess-config", action="append", default=[], metavar="FILE", help="ESS parameters (default config/ess.toml)")
    parser.add_argument("--node-config", action="append", default=[], metavar="FILE", help="node parameters (default config/node.toml)")
    parser.add_argument("--j1939-config", action="append", default=[], metavar="FILE", help="J1939 settings merged over config/j1939.toml (NAME, addresses, DTC table)")
    parser.add_argument("--max-wall-s", type=float, help="exit after this much wall time (default: run until SIGINT/SIGTERM)")
    parser.add_argument("--rx-drop-frac", type=float, default=0.0, help="drop this fraction of received frames (test frame loss)")
    parser.add_argument("--drop-seed", type=int, default=2, help="seed of the injected frame loss")
    parser.add_argument("--summary", metavar="FILE", help="write counters and events as JSON on exit")
    parser.add_argument(
        "--warm-restart",
        action="store_true",
        help="run the loop in a forked worker and replace a worker that dies at once (tens of ms instead of a 1-2 s exec)",
    )
    parser.add_argument(
        "--state-dir",
        metavar="DIR",
        default=os.environ.get("STATE_DIRECTORY") or None,
        help="keep the protection state (ESS state, attempts, cool-down, stops of the last hour) in DIR/supervisor-state.json "
        "(default: $STATE_DIRECTORY, set by systemd's StateDirectory=; none: nothing is kept)",
    )


def _mode_from_config(files: tuple[Path | str, ...]) -> str:
    import tomllib

    mode = "lockstep"
    for f in files:
        with open(f, "rb") as fh:
            mode = tomllib.load(fh).get("plant", {}).get("mode", mode)
    if mode not in MODES:  # as the plant's loader rejects it (config/process.toml [plant] mode)
        raise ConfigError(f"{', '.join(str(f) for f in files)}: [plant] mode = {mode!r} must be one of {', '.join(MODES)}")
    return str(mode)


def main(args: argparse.Namespace) -> int:
    """Run the supervisor process; returns the exit code (a UserError propagates to the CLI)."""
    if args.warm_restart:
        return _respawning(args)
    return _serve(args, _exec_age_s)


def _respawning(args: argparse.Namespace) -> int:
    """``--warm-restart``: this process keeps the imported, initialised interpreter and runs the
    loop in a forked worker; a worker that dies (a signal, an uncaught exception) is replaced
    by a fresh fork at once - tens of milliseconds instead of the ~1-2 s an exec of Python and
    its libraries takes, so a running engine is caught by re-firing.  The worker starts from the
    state file like any start.  A worker that ends with a user error (bad configuration, no bus:
    exit 2-5) or normally is not replaced: this process exits with its code.  More than
    ``warm_restart_max`` replacements within ``warm_restart_window_s``: exit 1, and systemd's
    own restart and start limits take over."""
    import signal

    age = _exec_age_s()  # the first worker's start-up figure counts from this process's exec
    t_exec = None if age is None else time.clock_gettime(time.CLOCK_BOOTTIME) - age
    params = load_supervisor_loop_params(paths.config_file("process"), *args.process_config)
    spawned: list[float] = []
    child = 0

    def forward(signum: int, _frame: object) -> None:
        if child:
            try:
                os.kill(child, signum)
            except ProcessLookupError:
                pass

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    generation = 0
    while True:
        now = time.monotonic()
        spawned = [t for t in spawned if now - t < params.warm_restart_window_s]
        if len(spawned) > params.warm_restart_max:
            log.error("warm restart: %d workers died within %.0f s; giving up (exit 1)", len(spawned) - 1, params.warm_restart_window_s)
            return 1
        spawned.append(now)
        t_fork = time.clock_gettime(time.CLOCK_BOOTTIME) if generation or t_exec is None else t_exec
        child = os.fork()
        if child == 0:  # the worker
            rc = 1
            try:
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                rc = _serve(args, lambda: time.clock_gettime(time.CLOCK_BOOTTIME) - t_fork, generation=generation)
            except UserError as exc:
                print(f"ess supervisor: {exc}", file=sys.stderr)
                rc = exc.exit_code
            except BaseException:  # noqa: BLE001 - the worker's crash is reported, then replaced
                log.exception("supervisor worker crashed")
                rc = 1
            finally:
                logging.shutdown()
                os._exit(rc)
        log.info("warm restart: worker %d is pid %d", generation, child)
        while True:
            try:
                _, status = os.waitpid(child, 0)
                break
            except InterruptedError:
                continue
        generation += 1
        if os.WIFSIGNALED(status):
            log.warning("warm restart: worker pid %d killed by signal %d; a new worker starts now", child, os.WTERMSIG(status))
            continue
        rc = os.WEXITSTATUS(status)
        if rc == 1:
            log.warning("warm restart: worker pid %d crashed (exit 1); a new worker starts now", child)
            continue
        return rc


def _serve(args: argparse.Namespace, started_s: Any, *, generation: int = 0) -> int:
    """The supervisor: configuration, state file, bus, loop.  ``started_s()``: seconds since this
    process (or worker) started, for the start-up figure in the log and the summary."""
    files = (paths.config_file("process"), *args.process_config)
    params = load_supervisor_loop_params(*files)
    mode = args.mode or _mode_from_config(files)
    if not 0.0 <= args.rx_drop_frac < 1.0:
        raise UserError("--rx-drop-frac must be in [0, 1)")
    try:
        node = SupervisorNode.from_config(
            controllers=tuple(args.controllers),
            ess=tuple(args.ess_config),
            node=tuple(args.node_config),
            time_source="step" if mode == "lockstep" else "frame",
        )
    except OSError as exc:  # a file the configuration names (the DBC) cannot be read
        raise ConfigError(f"{exc.filename or ''}: {exc.strerror or exc}") from None
    j1939 = _j1939_layer(node, args.j1939_config)
    store, restart_address = _open_state(node, args.state_dir, j1939)
    stop = StopFlag()
    stop.install()
    settings = settings_from_args(args)
    bus = open_bus(settings)
    loop = SupervisorLoop(node, bus, params, rx_drop_frac=args.rx_drop_frac, seed=args.drop_seed, stop=stop, store=store, notifier=SystemdNotifier(),
        j1939=j1939, j1939_restart_address=restart_address, diag_grace_s=j1939.params.diagnostics.never_received_grace_s,
    )
    loop.started_s = started_s
    try:
        raise_receive_buffer(bus, params.receive_buffer_bytes)
        rt = mode == "realtime" and set_realtime_priority(params.realtime_priority)
        log.info("supervisor: %s, %s", mode, settings.describe())
        freeze_heap()  # no full-heap collector walks inside the loop
        loop.run(args.max_wall_s)
    finally:
        try:
            loop.shutdown_safe()
        finally:
            bus.shutdown()
    summary = {
        "mode": mode,
        "bus": settings.describe(),
        "realtime_priority": params.realtime_priority if rt else 0,
        "worker_generation": generation,
        **loop.summary(),
    }
    log.info(
        "supervisor done: %d ticks (%d silent), rejected %s, ignored %d",
        loop.ticks,
        loop.silent_ticks,
        summary["rx_rejected"],
        summary["rx_ignored"],
    )
    if args.summary:
        write_json(args.summary, summary)
    return 0


def _j1939_layer(node: SupervisorNode, files: list[str]) -> Any:
    """The supervisor's J1939 layer (config/j1939.toml merged with ``files``)."""
    from ess.j1939.netlayer import build_layer
    from ess.j1939.params import load_j1939

    params = load_j1939(paths.config_file("j1939"), *files)
    layer = build_layer("SUPERVISOR", ((md.frame_id, md.sender) for md in node.codec.by_name.values()), params)
    layer.params = params
    return layer


def _open_state(node: SupervisorNode, state_dir: str | None, j1939: Any = None) -> tuple[StateStore | None, int | None]:
    """Read the state file of ``state_dir`` into the node (restored at its first tick) and the
    J1939 layer (DTCs; the address held before, returned); one logged line says what was found.
    A refused file is set aside and the start is conservative."""
    if not state_dir:
        log.info("no --state-dir: the protection state is not kept across restarts")
        return None, None
    d = Path(state_dir)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"state directory {d}: {exc.strerror or exc}") from None
    store = StateStore(d, identity(paths.dbc_path()))
    found: Loaded = store.load(Stamp.now())
    if found.status == "missing":
        log.info("state file %s absent: first start", store.path)
        node.set_restore(None)
    elif found.status == "restored":
        assert found.state is not None
        ess = found.state.get("ess", {})
        log.info("state restored from %s: %s, %.1f s ago", store.path, ess.get("state"), found.elapsed_s)
        node.set_restore(found.state, found.elapsed_s)
        part = found.state.get("j1939")
        if j1939 is not None and part is not None:
            try:
                address = j1939.restore(part)
            except ValueError as exc:
                log.error("state file: its J1939 part is refused (%s); DTCs start empty, the preferred address is claimed", exc)
                j1939.stack.store.restore({"active": {}, "previous": {}})
            else:
                log.info("J1939 restored: address %s, DTCs active %s, previously active %s", address, sorted(j1939.stack.store.active), sorted(j1939.stack.store.previous))
                return store, address
    else:
        aside = store.set_aside()
        log.error(
            "state file refused: %s; conservative start (starter cool-down running, no ESS stop until a key cycle)%s",
            found.reason,
            f"; kept as {aside}" if aside else "",
        )
        node.set_restore(None, conservative=True)
    return store, None


def cli(argv: list[str] | None = None) -> int:
    """``python -m supervisor.process``: the same as ``ess supervisor``."""
    from ess.cli import standalone

    return standalone("python -m supervisor.process", "supervisor", __doc__.splitlines()[0], add_arguments, main, argv)


if __name__ == "__main__":
    sys.exit(cli())
