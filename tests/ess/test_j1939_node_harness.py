"""In-process harness of the J1939 node tests: the real ``ess plant`` and ``ess supervisor`` loops
(plant_sim.process.PlantLoop, supervisor.process.SupervisorLoop, each with its J1939 layer) in two
threads on one python-can ``virtual`` channel, and a third J1939 stack - a service tool or a
contender - driven by the test on its own bus handle, which records every frame it sees."""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from pathlib import Path

import can

from ess.j1939 import J1939Stack, Name
from ess.j1939.ids import Frame, parse_id
from ess.j1939.netlayer import build_layer
from ess.j1939.params import J1939Params, load_j1939
from plant_sim.process import PlantLoop, build_plant_node, load_plant_loop_params
from supervisor.node import SupervisorNode
from supervisor.process import SupervisorLoop, _open_state, load_supervisor_loop_params

TOOL_ADDRESS = 249  # J1939: 248/249 are the off-board diagnostic-service tools' addresses


def tool_stack(params: J1939Params, address: int = TOOL_ADDRESS, **name_fields) -> J1939Stack:
    """A third controller application: by default a service tool (function 129, identity 99)."""
    base = params.supervisor
    fields = {"arbitrary_address_capable": False, "function": 129, "identity_number": 99, **name_fields}
    node = dataclasses.replace(
        base, name=dataclasses.replace(base.name, **fields), preferred_address=address, address_range_first=address, address_range_last=address
    )
    return J1939Stack(node, params.timing, {}, None)


class DroppingBus:
    """A bus handle whose sends of some PGNs are lost (a broken harness to one message): fault injection."""

    def __init__(self, bus: can.BusABC, drop_pgns: set[int]) -> None:
        self._bus = bus
        self.drop_pgns = set(drop_pgns)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_extended_id and parse_id(msg.arbitration_id).pgn in self.drop_pgns and parse_id(msg.arbitration_id).sa == 0:
            return
        self._bus.send(msg, timeout)

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


class Rig:
    """Plant + supervisor loops in threads, a tool stack in the test's thread."""

    def __init__(
        self,
        tmp: Path,
        *,
        sup_j1939: J1939Params | None = None,
        state_dir: Path | None = None,
        plant_drop_pgns: set[int] = frozenset(),
        duration_s: float = 6.0,
        command_timeout_s: float = 0.25,
        tool: J1939Stack | None = None,
    ) -> None:
        self.channel = f"j1939-{uuid.uuid4().hex[:8]}"
        self.params = sup_j1939 or load_j1939()  # both nodes read the same j1939.toml (each knows the other's NAME)
        self.tool_bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self.tool = tool or tool_stack(self.params)
        self.log: list[tuple[float, Frame]] = []  # (monotonic, frame) of every frame the tool saw
        self.t0 = time.monotonic()
        # supervisor
        sup_node = SupervisorNode.from_config(time_source="step")
        self.sup_layer = build_layer("SUPERVISOR", ((m.frame_id, m.sender) for m in sup_node.codec.by_name.values()), sup_j1939 or self.params)
        store, restart = _open_state(sup_node, str(state_dir) if state_dir else None, self.sup_layer)
        self.sup_bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self.sup = SupervisorLoop(sup_node, self.sup_bus, load_supervisor_loop_params(), store=store, j1939=self.sup_layer, j1939_restart_address=restart)
        # plant
        p_params = load_plant_loop_params(overrides={"command_timeout_s": command_timeout_s, "supervisor_wait_s": 30.0})
        plant_node = build_plant_node("stop-start-cycle", lockstep=True)
        self.plant_layer = build_layer("PLANT", ((m.frame_id, m.sender) for m in plant_node.codec.by_name.values()), self.params)
        raw = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self.plant_raw = raw
        self.plant_bus = DroppingBus(raw, set(plant_drop_pgns))
        self.plant = PlantLoop(plant_node, self.plant_bus, p_params, j1939=self.plant_layer)  # type: ignore[arg-type]
        self.duration_s = duration_s
        self.plant_summary: dict | None = None
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ running
    def start(self, *, plant: bool = True) -> None:
        self.tool_put(self.tool.start(self.now()))

        def run_sup() -> None:
            self.sup.run(max_wall_s=120.0)

        def run_plant() -> None:
            self.plant.port.start()
            self.plant_summary = self.plant.run(self.duration_s)

        ts = threading.Thread(target=run_sup, daemon=True)
        ts.start()
        self._threads.append(ts)
        if plant:
            tp = threading.Thread(target=run_plant, daemon=True)
            tp.start()
            self._threads.append(tp)

    def now(self) -> float:
        return time.monotonic() - self.t0

    def tool_put(self, frames: list[Frame]) -> None:
        for f in frames:
            self.tool_bus.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))

    def pump(self, seconds: float) -> None:
        """Let the tool listen (and answer as a J1939 stack) for ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            rem = end - time.monotonic()
            if rem <= 0:
                return
            msg = self.tool_bus.recv(min(rem, 0.01))
            now = self.now()
            if msg is not None and msg.is_extended_id:
                self.log.append((now, Frame(msg.arbitration_id, bytes(msg.data))))
                self.tool_put(self.tool.on_frame(msg.arbitration_id, bytes(msg.data), now))
            self.tool_put(self.tool.poll(now))

    def frames(self, pgn: int | None = None, sa: int | None = None, since: float = 0.0) -> list[tuple[float, Frame]]:
        out = []
        for t, f in self.log:
            j = parse_id(f.can_id)
            if t >= since and (pgn is None or j.pgn == pgn) and (sa is None or j.sa == sa):
                out.append((t, f))
        return out

    def stop(self) -> None:
        self.plant.stop.set = True
        self.sup.stop.set = True
        for t in self._threads:
            t.join(timeout=30)
        for b in (self.tool_bus, self.sup_bus, self.plant_raw):
            b.shutdown()

    def wait_plant(self, timeout_s: float = 120.0) -> dict:
        self._threads[-1].join(timeout=timeout_s)
        assert self.plant_summary is not None, "the plant thread did not finish"
        return self.plant_summary

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def name_value(params: J1939Params, which: str) -> int:
    return params.node(which).name.name().value


def with_name(params: J1939Params, which: str, **fields) -> J1939Params:
    n = params.node(which)
    return dataclasses.replace(params, **{which: dataclasses.replace(n, name=dataclasses.replace(n.name, **fields))})


__all__ = ["Rig", "tool_stack", "DroppingBus", "name_value", "with_name", "TOOL_ADDRESS", "Name"]
