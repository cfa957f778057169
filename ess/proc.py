"""I/O helpers shared by the bus processes (``ess plant``, ``ess supervisor``): socket tuning,
signal handling, memory and latency figures.  Loop code only - nothing here is used by the pure
plant, node or decision logic."""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import signal
import socket
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can

log = logging.getLogger(__name__)


#: ``SO_RCVBUFFORCE`` (Linux ``asm-generic/socket.h``: 33): Python's socket module has no name for it.
#: With CAP_NET_ADMIN it sets the receive buffer beyond ``net.core.rmem_max``.
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform.startswith("linux") else None)

#: Kernel memory one received frame takes in a socket receive buffer (the skb's truesize, which is
#: what the buffer size is counted against), measured: socketcan 768 B (a 425 984 B buffer held 555
#: frames of an 8000-frame burst in the vcan VM, docs/VCAN.md); udp_multicast on loopback 833 B
#: (python-can's 164-byte msgpack datagrams of an 8-byte frame).
FRAME_BUFFER_BYTES = {"socketcan": 768, "udp_multicast": 833}


def _bus_socket(bus: can.BusABC) -> tuple[socket.socket | None, str]:
    mc = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if isinstance(mc, socket.socket):
        return mc, "udp_multicast"
    sk = getattr(bus, "socket", None)
    if isinstance(sk, socket.socket):
        return sk, "socketcan"
    return None, ""


def raise_receive_buffer(bus: can.BusABC, nbytes: int) -> int | None:
    """Obtain an ``nbytes`` socket receive buffer on a udp_multicast or socketcan bus.

    ``SO_RCVBUFFORCE`` (by its number) where the process may (root, CAP_NET_ADMIN); else
    ``SO_RCVBUF``, which the kernel caps at ``net.core.rmem_max`` - then a warning names the size
    obtained, how many frames it holds, and the two ways to get the size asked for.  Linux
    reports (and counts frames against) twice the size set.  Returns the size the kernel
    reports, or None when the bus has no socket to tune (``virtual``) or ``nbytes`` is 0.
    """
    if nbytes <= 0:
        return None
    sock, kind = _bus_socket(bus)
    if sock is None:
        return None
    linux = sys.platform.startswith("linux")
    forced = False
    refused = ""
    if SO_RCVBUFFORCE is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, nbytes)
            forced = True
        except OSError as exc:
            refused = exc.strerror or str(exc)
    if not forced:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
        except OSError as exc:
            log.warning("receive buffer: SO_RCVBUF %d refused (%s)", nbytes, exc)
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    frames = got // FRAME_BUFFER_BYTES[kind]
    if got < (2 * nbytes if linux else nbytes):
        log.warning(
            "receive buffer: asked for %d bytes, obtained %d (%s), which holds about %d frames (%d B each on %s); "
            "a longer burst at full bus rate loses frames - give the process CAP_NET_ADMIN "
            "(SO_RCVBUFFORCE) or raise net.core.rmem_max to %d (sysctl, deploy/ess-sysctl.conf)",
            nbytes,
            got,
            f"SO_RCVBUFFORCE refused: {refused}; SO_RCVBUF is capped by net.core.rmem_max" if refused else "SO_RCVBUF is capped by net.core.rmem_max",
            frames,
            FRAME_BUFFER_BYTES[kind],
            kind,
            nbytes,
        )
    else:
        log.info("receive buffer: %d bytes (%s; asked %d), holds about %d frames", got, "SO_RCVBUFFORCE" if forced else "SO_RCVBUF", nbytes, frames)
    return got  # type: ignore[no-any-return]


def set_realtime_priority(priority: int) -> bool:
    """Run this process under SCHED_FIFO at ``priority`` (1-99); 0 leaves the scheduling alone.

    A real-time control loop on a shared machine is otherwise preempted by any
    busy process for a scheduler time slice (milliseconds, longer than the 2 ms
    period).  The kernel's RT throttling (``sched_rt_runtime_us``, 95 % by
    default) keeps the rest of the system alive, and both loops block in
    ``recv`` between frames.  Needs root, CAP_SYS_NICE or ``LimitRTPRIO``
    (systemd); without it a warning says so and the loop runs at normal priority.
    """
    if priority <= 0:
        return False
    policy = getattr(os, "SCHED_FIFO", None)
    if policy is None or not hasattr(os, "sched_setscheduler"):
        log.warning("real-time priority %d asked for, but this platform has no SCHED_FIFO: normal scheduling", priority)
        return False
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except PermissionError:
        log.warning(
            "real-time priority %d refused (needs root, CAP_SYS_NICE or LimitRTPRIO=%d): normal scheduling, "
            "expect deadline misses on a loaded machine",
            priority,
            priority,
        )
        return False
    except OSError as exc:
        log.warning("real-time priority %d not set (%s): normal scheduling", priority, exc)
        return False
    log.info("running under SCHED_FIFO priority %d", priority)
    return True



def freeze_heap() -> int:
    """Collect once and move every object alive now to the permanent generation (``gc.freeze``).

    A loop that allocates per frame triggers the cyclic collector often, and a
    full (generation 2) collection walks the whole heap - numpy, scipy, numba
    and cantools leave ~10^5-10^6 objects after import, which is milliseconds
    per walk, longer than a control period.  Frozen, those objects are never
    scanned again; what the loop itself allocates is still collected.  Call
    after set-up, before the loop.  Returns the number of objects frozen.
    """
    gc.collect()
    gc.freeze()
    n = gc.get_freeze_count()
    log.debug("froze %d objects out of the cyclic collector's reach", n)
    return n


@contextmanager
def frozen_heap() -> Iterator[None]:
    """For an in-process loop: keep the objects alive before it out of the cyclic collector's walks during it.

    numpy, scipy, numba and cantools leave ~10^5-10^6 objects after import; each full
    (generation 2) collection the loop's allocations trigger walks them all, a large share
    of a closed-loop start's wall time.  ``gc.freeze`` parks them for the loop
    and ``gc.unfreeze`` hands them back after it, so nothing is leaked: garbage among them
    is collected as usual afterwards.  (The bus processes freeze once for good:
    :func:`freeze_heap`.)"""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def write_json(path: str | Path, obj: Any) -> None:
    """Write a process summary as JSON, creating the directory."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        json.dump(obj, fh)


def rss_kB(pid: int | None = None) -> int:
    """Resident set size of process ``pid`` (default this one): ``VmRSS`` of /proc/PID/status, -1 if unreadable."""
    try:
        with open(f"/proc/{'self' if pid is None else pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return -1


def percentiles_us(samples: list[float]) -> dict[str, float | int | None]:
    """p50/p99/max of latencies given in seconds, in microseconds."""
    if not samples:
        return {"n": 0, "p50_us": None, "p99_us": None, "max_us": None}
    s = sorted(samples)
    n = len(s)

    def q(p: float) -> float:
        return s[min(n - 1, max(0, math.ceil(p * n) - 1))] * 1e6

    return {"n": n, "p50_us": q(0.50), "p99_us": q(0.99), "max_us": s[-1] * 1e6}


class StopFlag:
    """Set by SIGINT/SIGTERM; the loops check it once per step."""

    def __init__(self) -> None:
        self.set = False
        self.signal: str | None = None

    def install(self) -> None:
        def handler(signum: int, frame: Any) -> None:  # noqa: ARG001
            self.set = True
            self.signal = signal.Signals(signum).name

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)


MAX_LATE_FRAMES = 64  #: J1939-only frames J1939Port.recv takes past its deadline before it returns (a flood bound)


class J1939Port:
    """A bus process's J1939 citizenship on an open bus: the thin I/O loop around
    :class:`ess.j1939.netlayer.NetworkLayer` (which is clock-free; this passes ``clock()``, the
    process's monotonic clock, in).

    :meth:`recv` hands the application only its frames (mapped to the DBC's nominal
    identifiers); the J1939 ones are answered here, and the layer's timers (claim, DM1 once a
    second, BAM packet spacing) are serviced at least every ``max_wait_s`` while it waits.
    :meth:`send` sends an application frame from the claimed address, or withholds it while the
    node holds no address.  ``link`` is the loop's :class:`ess.bus.LinkHealth` (receives and
    sends are counted there as the loop's own)."""

    def __init__(self, layer: Any, bus: can.BusABC, link: Any, *, clock: Any = None, logger: logging.Logger | None = None, max_wait_s: float = 0.02) -> None:
        import time

        self.layer = layer
        self.bus = bus
        self.link = link
        self.clock = clock or time.monotonic
        self.log = logger or log
        self.max_wait_s = max_wait_s
        self.send_errors = 0

    def start(self, address: int | None = None, *, immediate: bool = False) -> None:
        self._send_j1939(self.layer.start(self.clock(), address, immediate=immediate))

    def service(self) -> None:
        self._send_j1939(self.layer.poll(self.clock()))

    def send(self, msg: can.Message) -> bool:
        """An application frame: sent from the claimed address (True) or withheld (False)."""
        cid = self.layer.tx_id(msg.arbitration_id) if msg.is_extended_id else msg.arbitration_id
        if cid is None:
            return False
        if cid != msg.arbitration_id:
            msg = can.Message(arbitration_id=cid, data=msg.data, is_extended_id=True, dlc=msg.dlc)
        self.bus.send(msg)
        return True

    def recv(self, timeout: float) -> can.Message | None:
        clock, layer = self.clock, self.layer
        deadline = clock() + timeout
        late = 0  # J1939-only frames taken after the deadline
        while True:
            self.service()
            rem = deadline - clock()
            msg = self.link.recv(self.bus, max(0.0, min(rem, self.max_wait_s)))
            if msg is None:
                if clock() >= deadline:
                    return None
                continue
            if msg.is_error_frame or msg.is_remote_frame:
                return msg
            mapped, out = layer.on_frame(msg.arbitration_id, msg.data, clock(), extended=msg.is_extended_id)
            if out:
                self._send_j1939(out)
            elif layer.log:
                self._log()
            if mapped is None:
                if rem <= 0.0:
                    # a zero timeout reads what is queued: go on while frames come - but a stream of
                    # J1939-only frames (a request flood) cannot hold the loop: after MAX_LATE_FRAMES
                    # the caller gets None and goes on with its own work (a silent tick, its timers)
                    late += 1
                    if late > MAX_LATE_FRAMES:
                        return None
                    deadline = clock()
                continue
            if mapped != msg.arbitration_id:
                msg.arbitration_id = mapped
            return msg

    def _send_j1939(self, frames: list[Any]) -> None:
        for f in frames:
            try:
                self.bus.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))
            except (can.CanError, OSError) as exc:
                self.send_errors += 1
                self.link.failed("send", exc)
        if self.layer.log:
            self._log()

    def _log(self) -> None:
        for e in self.layer.log:
            level = logging.WARNING if e.what in ("lost", "cannot_claim", "moved", "tp_drop", "peer_lost") else logging.INFO
            self.log.log(level, "j1939 t=%.3f %s: %s", e.t, e.what, e.detail)
        self.layer.log.clear()
