"""A lockstep bus of J1939 stacks: every node's frames reach every other node in the same step.

For the tests and for the in-process loop (sim/), which has no bus: each step it polls every
stack and delivers what they send to the others, recording (time, sender, frame).  The
configured nodes come from :func:`params` / :func:`stack`; :func:`node_with` changes a NAME
field or an address of one (tests of contention)."""

from __future__ import annotations

import dataclasses

from ess.j1939.ids import Frame, parse_id
from ess.j1939.stack import J1939Stack
from ess.j1939.params import J1939Params, NodeJ1939, load_j1939

__all__ = ["Bus", "STEP_S", "params", "node_with", "stack"]

STEP_S = 0.002  # the project's control period (config/node.toml control_period_s)


def params() -> J1939Params:
    return load_j1939()


def node_with(node: NodeJ1939, **name_fields) -> NodeJ1939:
    """``node`` with some NAME fields (and address keys, when given as preferred_address=...) changed."""
    addr = {k: name_fields.pop(k) for k in ("preferred_address", "address_range_first", "address_range_last") if k in name_fields}
    return dataclasses.replace(node, name=dataclasses.replace(node.name, **name_fields), **addr)


def stack(p: J1939Params, which: str, node: NodeJ1939 | None = None, providers=None) -> J1939Stack:
    return J1939Stack(node or p.node(which), p.timing, p.dtc_table(which), providers)


class Bus:
    """Stacks and raw taps on one lockstep bus; ``log`` keeps (t, sender, frame)."""

    def __init__(self, *stacks: J1939Stack) -> None:
        self.stacks = list(stacks)
        self.log: list[tuple[float, str, Frame]] = []
        self.t = 0.0

    def put(self, frames: list[Frame], sender: object, t: float | None = None) -> None:
        t = self.t if t is None else t
        pending = [(sender, f) for f in frames]
        while pending:
            src, f = pending.pop(0)
            self.log.append((t, src if isinstance(src, str) else f"sa{getattr(src, 'source_address', '?')}", f))
            for s in self.stacks:
                if s is not src:
                    pending += [(s, g) for g in s.on_frame(f.can_id, f.data, t)]

    def start(self) -> None:
        for s in self.stacks:
            self.put(s.start(self.t), s)

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-12:
            self.t = round(self.t + STEP_S, 9)
            for s in self.stacks:
                self.put(s.poll(self.t), s)

    def frames(self, pgn: int, since: float = 0.0) -> list[tuple[float, str, Frame]]:
        return [(t, who, f) for t, who, f in self.log if t >= since and parse_id(f.can_id).pgn == pgn]


