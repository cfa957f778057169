"""The time base of the bus traces the project writes from simulated time.

A simulated run starts at t = 0 s; a trace of it is stamped ``SIM_EPOCH_S +
simulated time`` so that it carries absolute (epoch) timestamps like a trace
recorded on a real bus.  The start is fixed and documented,
2026-01-01T00:00:00Z, so two runs of the same scenario give byte-identical
traces and a frame's simulated time is ``timestamp - SIM_EPOCH_S``.  can-utils
(``log2asc``, ``asc2log``, ``canplayer``), Vector tools and asammdf expect
epoch stamps: with stamps near 0 ``log2asc`` repeats its header and merges
the first second.
"""

from __future__ import annotations

import can

#: 2026-01-01T00:00:00Z as seconds since the Unix epoch: t = 0 of every simulated trace.
SIM_EPOCH_S = 1767225600.0
SIM_EPOCH_ISO = "2026-01-01T00:00:00Z"


class EpochOffsetListener(can.Listener):
    """Passes every message to ``inner`` with ``offset_s`` added to its timestamp.

    The message object is restored before returning (the in-process loop hands the same
    object on to its receiver), so nothing but the written trace sees the offset.
    """

    def __init__(self, inner: can.Listener, offset_s: float = SIM_EPOCH_S) -> None:
        self.inner = inner
        self.offset_s = float(offset_s)

    def on_message_received(self, msg: can.Message) -> None:
        ts = msg.timestamp
        msg.timestamp = ts + self.offset_s
        try:
            self.inner.on_message_received(msg)
        finally:
            msg.timestamp = ts

    def stop(self) -> None:
        self.inner.stop()


def sim_trace_writer(path: str, offset_s: float = SIM_EPOCH_S) -> EpochOffsetListener:
    """python-can's writer for ``path`` (``can.Logger`` picks it from the extension), stamping
    simulated time from :data:`SIM_EPOCH_S`."""
    return EpochOffsetListener(can.Logger(path), offset_s)
