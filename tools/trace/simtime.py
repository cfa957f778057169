"""Simulated time for a recording of a lockstep run (``ess trace record --time sim``).

In lockstep the plant is the time master: it runs as fast as the supervisor answers, so
wall-clock stamps of a recording run several times faster (or slower) than the steps and
every period check fails.  The recorder rebuilds the run's own time instead:

* every plant step ends with ``PLANT_CRANK``, whose 16-bit ``PlantStep`` counts control
  periods (``plant_sim.node``); unwrapped, ``t = SIM_EPOCH_S + step x control_period_s``
  (2026-01-01T00:00:00Z + simulated time, :mod:`ess.tracetime`; ``control_period_s`` from
  ``config/node.toml``), exactly the stamps an in-process run's trace carries;
* the plant's other frames of a step come before its crank: they are held and written with
  the crank's time; the supervisor's answer (and anything else) comes after it and gets the
  same time; frames seen before the first crank are written with the first crank's time;
* a counter that goes back or jumps (a restarted plant) goes on one period after the last
  time, so the trace never steps back (counted in :attr:`SimTimeStamper.resyncs`);
* a recording that starts mid-run begins at the first crank's ``PlantStep`` (modulo 65536
  periods, 131 s at 2 ms: the 16-bit counter does not tell earlier wraps);
* when no valid ``PLANT_CRANK`` comes within :data:`MAX_HELD` frames (not a run of this
  project's plant), the held frames and all later ones keep their receive (wall-clock)
  stamps, with a warning.
"""

from __future__ import annotations

import logging
import sys

import can

from ess.messages import MessageCodec
from ess.tracetime import SIM_EPOCH_S

log = logging.getLogger(__name__)

#: Frames held for a crank before the recorder gives up on simulated time (engineering
#: judgement: one plant step sends at most ~10 frames; 2000 is 200 steps without a crank).
MAX_HELD = 2000
#: A PlantStep jump (in steps) beyond this is a new time line, not lost frames (as the supervisor's
#: node treats a jump: supervisor/node.py).
MAX_JUMP_STEPS = 1000


class SimTimeStamper(can.Listener):
    """Stamps frames with simulated time rebuilt from ``PLANT_CRANK.PlantStep``; passes them to ``inner``."""

    def __init__(self, inner: can.Listener, codec: MessageCodec, control_period_s: float, epoch_s: float = SIM_EPOCH_S) -> None:
        self.inner = inner
        self.codec = codec
        self.dt = float(control_period_s)
        self.epoch_s = float(epoch_s)
        self._crank = codec.by_name["PLANT_CRANK"]
        self._plant_ids = {md.frame_id for md in codec.by_name.values() if md.sender == "PLANT"}
        self._held: list[can.Message] = []
        self._raw: int | None = None
        self._step = 0
        self.now_s: float | None = None  # absolute time of the latest crank
        self.wall = False  # gave up: no crank seen
        self.cranks = 0
        self.resyncs = 0

    def _plant_step(self, msg: can.Message) -> int | None:
        if msg.arbitration_id != self._crank.frame_id or not msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        data = bytes(msg.data)
        if len(data) != self._crank.dlc or not self.codec.check_crc(self._crank, data):
            return None
        return int(self.codec.decode_raw(self._crank, data)["PlantStep"])

    def _write(self, msg: can.Message, t: float) -> None:
        ts = msg.timestamp
        msg.timestamp = t
        try:
            self.inner.on_message_received(msg)
        finally:
            msg.timestamp = ts

    def on_message_received(self, msg: can.Message) -> None:
        if self.wall:
            self.inner.on_message_received(msg)
            return
        step16 = self._plant_step(msg)
        if step16 is not None:
            self._advance(step16)
            assert self.now_s is not None
            for m in self._held:
                self._write(m, self.now_s)
            self._held.clear()
            self._write(msg, self.now_s)
            return
        if self.now_s is None or self._held or msg.arbitration_id in self._plant_ids:
            self._held.append(msg)
            if len(self._held) > MAX_HELD:
                self._give_up() if self.now_s is None else self._flush()
            return
        self._write(msg, self.now_s)

    def _advance(self, step16: int) -> None:
        self.cranks += 1
        raw, self._raw = self._raw, step16
        if raw is None:
            self._step = step16
        else:
            delta = (step16 - raw) & 0xFFFF  # 0: the same step's crank again (time stays)
            if delta > MAX_JUMP_STEPS:  # back (>= 0x8000) or a jump
                self.resyncs += 1
                log.warning("PlantStep %d -> %d: the plant restarted or jumped; simulated time goes on from %.3f s", raw, step16, self._step * self.dt)
                delta = 1
            self._step += delta
        self.now_s = self.epoch_s + self._step * self.dt

    def _flush(self) -> None:
        assert self.now_s is not None
        for m in self._held:
            self._write(m, self.now_s)
        self._held.clear()

    def _give_up(self) -> None:
        print(
            f"ess trace record: warning: no valid PLANT_CRANK in the first {MAX_HELD} frames: "
            "not a lockstep run of the plant; frames keep their receive (wall-clock) stamps",
            file=sys.stderr,
        )
        self.wall = True
        for m in self._held:
            self.inner.on_message_received(m)
        self._held.clear()

    def stop(self) -> None:
        if self._held:
            if self.now_s is None:
                self.wall = True
                for m in self._held:
                    self.inner.on_message_received(m)
                self._held.clear()
            else:
                self._flush()
        self.inner.stop()
