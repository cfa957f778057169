"""The bus factory, following python-can's configuration conventions.

Precedence (as python-can's own ``can.util.load_config``):

1. explicit options (``--interface --channel --bitrate`` on the CLI, or the
   keyword arguments of :func:`open_bus`);
2. the environment: ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``;
3. python-can's config file (``~/.canrc``, ``~/.can``, ``/etc/can.conf``, or
   the ``CAN_CONFIG``-style path given with ``--can-config``).

With nothing set anywhere the bus is python-can's in-process ``virtual``
interface on channel ``ess`` at 500 kbit/s (J1939-14), so every command works
out of the box.  Tested interfaces: ``virtual``, ``udp_multicast`` (across
processes; loopback only - ``hop_limit`` defaults to 0 so nothing leaves the
host), ``socketcan`` (``vcan0`` or a real ``can0``).
"""

from __future__ import annotations

import argparse
import fcntl
import logging
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from ess.errors import BusOpenError

log = logging.getLogger(__name__)

DEFAULT_INTERFACE = "virtual"
DEFAULT_BITRATE = 500_000  # J1939-14
DEFAULT_CHANNELS = {
    "virtual": "ess",
    "udp_multicast": "239.74.163.2",  # an administratively scoped (site-local) IPv4 group
    "socketcan": "vcan0",
}


@dataclass(frozen=True)
class BusSettings:
    interface: str
    channel: str
    bitrate: int
    extra: tuple[tuple[str, Any], ...] = ()

    def describe(self) -> str:
        return f"interface={self.interface} channel={self.channel} bitrate={self.bitrate}"


def resolve_settings(
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    can_config: str | None = None,
    context: str | None = None,
) -> BusSettings:
    """Resolve interface, channel and bitrate with python-can's precedence."""
    given: dict[str, Any] = {}
    if interface:
        given["interface"] = interface
    if channel not in (None, ""):
        given["channel"] = channel
    if bitrate:
        given["bitrate"] = bitrate
    try:
        try:
            cfg = dict(can.util.load_config(path=can_config, config=given, context=context))
        except can.CanInterfaceNotImplementedError as exc:
            if "interface" in given or '"None"' not in str(exc):
                raise  # a named interface that does not exist
            # no interface anywhere (option, environment, config file): the default
            cfg = dict(can.util.load_config(path=can_config, config={**given, "interface": DEFAULT_INTERFACE}, context=context))
    except (can.CanInterfaceNotImplementedError, ValueError) as exc:
        raise BusOpenError(f"invalid CAN bus configuration: {exc}") from None
    iface = cfg.pop("interface", None) or DEFAULT_INTERFACE
    chan = cfg.pop("channel", None)
    if chan in (None, ""):
        chan = DEFAULT_CHANNELS.get(iface)
        if chan is None:
            raise BusOpenError(f"no channel given for interface {iface} (use --channel or CAN_CHANNEL)")
    br = cfg.pop("bitrate", None) or DEFAULT_BITRATE
    try:
        br = int(br)
    except (TypeError, ValueError):
        raise BusOpenError(f"bitrate {br!r} is not an integer") from None
    if not 10_000 <= br <= 1_000_000:
        raise BusOpenError(f"bitrate {br} outside 10000..1000000 bit/s")
    extra = tuple(sorted((k, v) for k, v in cfg.items() if k not in ("fd", "data_bitrate") or v))
    return BusSettings(interface=str(iface), channel=str(chan), bitrate=br, extra=extra)


def open_bus(settings: BusSettings | None = None, *, receive_own_messages: bool = False, **overrides: Any) -> can.BusABC:
    """Open a python-can bus; a failure is a :class:`BusOpenError` naming the cause."""
    s = settings or resolve_settings()
    kwargs: dict[str, Any] = dict(s.extra)
    kwargs.update(overrides)
    if s.interface == "udp_multicast":
        kwargs.setdefault("hop_limit", 0)  # never route beyond this host
    if s.interface != "socketcan":
        kwargs.setdefault("bitrate", s.bitrate)
    kwargs["receive_own_messages"] = receive_own_messages
    hint = ""
    if s.interface == "socketcan":
        hint = (
            f" (vcan: 'ip link add {s.channel} type vcan && ip link set up {s.channel}';"
            f" can: 'ip link set {s.channel} up type can bitrate {s.bitrate}')"
        )
        problem = link_problem(s.channel)
        if problem is not None:  # a down link opens without error and then fails every send
            raise BusOpenError(f"cannot open CAN bus ({s.describe()}): {problem}{hint if 'does not exist' in problem else ''}")
    # python-can logs its own ERROR line before it raises: fold it into ours (one line)
    held = _HeldRecords()
    can_log = logging.getLogger("can")
    can_log.addHandler(held)
    propagate, can_log.propagate = can_log.propagate, False
    try:
        bus = can.Bus(interface=s.interface, channel=s.channel, **kwargs)
    except ImportError as exc:
        raise BusOpenError(f"cannot open CAN bus ({s.describe()}): missing package: {exc}") from None
    except (OSError, can.CanError, ValueError, TypeError) as exc:
        said = "; ".join(m for m in held.messages() if m and m not in str(exc))
        raise BusOpenError(f"cannot open CAN bus ({s.describe()}): {exc}{' (python-can: ' + said + ')' if said else ''}{hint}") from None
    finally:
        can_log.removeHandler(held)
        can_log.propagate = propagate
    for rec in held.records:  # opened: what python-can said goes out as it would have
        logging.getLogger(rec.name).handle(rec)
    log.info("opened CAN bus %s", s.describe())
    return bus


class _HeldRecords(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def messages(self) -> list[str]:
        return [r.getMessage() for r in self.records if r.levelno >= logging.WARNING]


_SIOCGIFFLAGS = 0x8913
_IFF_UP = 0x1


def link_problem(channel: str) -> str | None:
    """None when the network interface ``channel`` exists and is up, else what is wrong with it."""
    try:
        socket.if_nametoindex(channel)
    except OSError:
        return f"interface {channel} does not exist"
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
            ifr = fcntl.ioctl(sk.fileno(), _SIOCGIFFLAGS, struct.pack("16sh14x", channel.encode()[:15], 0))
    except OSError as exc:
        return f"cannot read the state of interface {channel}: {exc}"
    flags = struct.unpack("16sh14x", ifr)[1]
    if not flags & _IFF_UP:
        return f"interface {channel} is down (bring it up: 'ip link set {channel} up', for a real CAN interface with 'type can bitrate ...')"
    return None


#: Why a udp_multicast datagram was dropped before it became a frame (:meth:`LinkHealth.recv`).
DROP_REASONS = {
    "not_python_can_msgpack": "not python-can's msgpack encoding of a CAN message",
    "non_local_source": "sent from an address that is not this host's",
    "fd_frame_on_classical_bus": "a CAN FD frame on this classical-CAN bus",
}


class LocalAddresses:
    """Whether an IP address is one of this host's (network namespace's) own: the kernel is asked
    by binding a throw-away UDP socket to it, which fails (EADDRNOTAVAIL) for any address not
    assigned to a local interface.  Answers are cached (at most ``max_cached`` addresses, then
    the cache starts again, so a flood of forged sources cannot grow it)."""

    def __init__(self, max_cached: int = 1024) -> None:
        self.max_cached = max_cached
        self._known: dict[str, bool] = {}

    def __call__(self, addr: str) -> bool:
        known = self._known.get(addr)
        if known is None:
            if len(self._known) >= self.max_cached:
                self._known.clear()
            known = self._known[addr] = self._bindable(addr)
        return known

    @staticmethod
    def _bindable(addr: str) -> bool:
        host, _, scope = addr.partition("%")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        try:
            with socket.socket(family, socket.SOCK_DGRAM) as sk:
                if family == socket.AF_INET6:
                    sk.bind((host, 0, 0, socket.if_nametoindex(scope) if scope and not scope.isdigit() else int(scope or 0)))
                else:
                    sk.bind((host, 0))
        except (OSError, ValueError):
            return False
        return True


class LinkHealth:
    """Send and receive failures of one open bus: an outage is reported once, counted, its
    failures logged at INFO at most once per ``report_every_s``, and its end logged with what it
    cost.  Both bus processes use it, so a link going down and up reads the same in both logs.

    On udp_multicast :meth:`recv` also drops what is not a CAN frame from this host: a datagram
    that is not python-can's msgpack encoding, one from a non-local source address (``hop_limit=0``
    limits only what this host sends), or a CAN FD frame on the classical bus - each counted under
    its reason (:data:`DROP_REASONS`), the first of each reason logged, never an exception.

    ``clock``: monotonic seconds (only for the log's rate limit and the outage length).
    """

    def __init__(self, name: str, *, report_every_s: float = 1.0, clock: Callable[[], float] = time.monotonic, logger: logging.Logger | None = None) -> None:
        self.name = name
        self.report_every_s = report_every_s
        self.clock = clock
        self.log = logger or log
        self.down = False
        self.outages = 0
        self.send_errors = 0
        self.recv_errors = 0
        self._t_down = 0.0
        self._t_down_wall = 0.0
        self._next_report = 0.0
        self._sends_in_outage = 0
        self._recvs_in_outage = 0
        self.longest_outage_s = 0.0
        self.dropped: dict[str, int] = {}
        self.local = LocalAddresses()
        self._udp: tuple[Any, Callable[..., can.Message]] | None = None
        self._udp_bus: object | None = None

    def drop(self, reason: str, detail: str = "") -> None:
        """A received datagram that is not a frame: counted under ``reason``, the first logged."""
        n = self.dropped.get(reason, 0) + 1
        self.dropped[reason] = n
        if n == 1:
            self.log.warning(
                "%s: dropped a datagram: %s%s; counted as %s (further ones are counted, not logged)",
                self.name,
                DROP_REASONS.get(reason, reason),
                f" ({detail})" if detail else "",
                reason,
            )

    def failed(self, what: str, exc: BaseException) -> None:
        """A ``"send"`` or ``"receive"`` raised ``exc``."""
        if what == "send":
            self.send_errors += 1
            self._sends_in_outage += 1
        else:
            self.recv_errors += 1
            self._recvs_in_outage += 1
        now = self.clock()
        if not self.down:
            self.down = True
            self.outages += 1
            self._t_down = now
            self._t_down_wall = time.time()  # frame timestamps are wall-clock (kernel receive time)
            self._next_report = now + self.report_every_s
            self.log.warning("%s: bus %s failed: %s; outage %d, the safe side is held until it returns", self.name, what, exc, self.outages)
        elif now >= self._next_report:
            self._next_report = now + self.report_every_s
            self.log.info(
                "%s: bus still failing after %.1f s: %d sends and %d receives failed in this outage (last: %s)",
                self.name,
                now - self._t_down,
                self._sends_in_outage,
                self._recvs_in_outage,
                exc,
            )

    def ok(self) -> None:
        """A send or receive worked."""
        if self.down:
            self.down = False
            dur = self.clock() - self._t_down
            self.longest_outage_s = max(self.longest_outage_s, dur)
            self.log.warning(
                "%s: bus back after %.3f s (%d sends and %d receives failed)", self.name, dur, self._sends_in_outage, self._recvs_in_outage
            )
            self._sends_in_outage = self._recvs_in_outage = 0

    def recv(self, bus: can.BusABC, timeout: float) -> can.Message | None:
        """One ``bus.recv`` with its failure counted here (None then, after a short pause so that an
        interface that fails at once does not spin the loop) and the outage's end noticed.  On
        udp_multicast the datagrams are read here (python-can's socket and decoder), so that one
        that is not a frame from this host is dropped and counted instead of raising."""
        try:
            udp = self._udp_parts(bus)
            msg = bus.recv(timeout=timeout) if udp is None else self._recv_udp(udp, timeout)
        except (can.CanError, OSError) as exc:
            self.failed("receive", exc)
            time.sleep(min(timeout, 0.001))
            return None
        if msg is not None and self.down and not (msg.timestamp < self._t_down_wall):
            self.ok()  # a frame that arrived after the failure (one queued before it proves nothing)
        return msg

    def _udp_parts(self, bus: can.BusABC) -> tuple[Any, Callable[..., can.Message]] | None:
        """(python-can's multicast socket wrapper, its msgpack decoder) for a UdpMulticastBus."""
        if bus is not self._udp_bus:
            self._udp_bus = bus
            self._udp = None
            mc = getattr(bus, "_multicast", None)
            if type(bus).__name__ == "UdpMulticastBus" and callable(getattr(mc, "recv", None)):
                from can.interfaces.udp_multicast.utils import unpack_message

                self._udp = (mc, unpack_message)
        return self._udp

    def _recv_udp(self, udp: tuple[Any, Callable[..., can.Message]], timeout: float) -> can.Message | None:
        """python-can's ``UdpMulticastBus.recv`` (select, recvmsg with the kernel timestamp, msgpack
        decode with ``check=True``, FD frames dropped on a classical bus), with the sender checked
        and every datagram that is not a frame dropped and counted; until ``timeout`` has passed."""
        mc, unpack = udp
        deadline = None if timeout is None else time.perf_counter() + timeout
        fd_bus = getattr(getattr(self._udp_bus, "protocol", None), "name", "") == "CAN_FD"
        while True:
            got = mc.recv(None if deadline is None else max(0.0, deadline - time.perf_counter()))
            if not got:
                return None
            data, sender, stamp = got
            host = str(sender[0]) if isinstance(sender, tuple) and sender else str(sender)
            if not self.local(host):
                self.drop("non_local_source", f"from {host}")
                continue
            try:
                msg = unpack(data, replace={"timestamp": stamp}, check=True)
            except Exception as exc:  # noqa: BLE001 - msgpack and can.Message raise many kinds: all mean "not a frame"
                self.drop("not_python_can_msgpack", f"{len(data)} bytes from {host}: {type(exc).__name__}")
                continue
            if msg.is_fd and not fd_bus:
                self.drop("fd_frame_on_classical_bus", f"id 0x{msg.arbitration_id:X} from {host}")
                continue
            return msg  # type: ignore[no-any-return]

    def summary(self) -> dict[str, Any]:
        return {
            "outages": self.outages,
            "send_errors": self.send_errors,
            "recv_errors": self.recv_errors,
            "longest_outage_s": self.longest_outage_s,
            "down_at_end": self.down,
            "dropped": dict(self.dropped),
        }


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("CAN bus (python-can conventions: option, then CAN_* environment, then can.conf)")
    g.add_argument("-i", "--interface", help="python-can interface: virtual (default), udp_multicast, socketcan, ...")
    g.add_argument("-c", "--channel", help="channel: ess (virtual), 239.74.163.2 (udp_multicast), vcan0/can0 (socketcan)")
    g.add_argument("-b", "--bitrate", type=int, help="bit rate in bit/s (default 500000, J1939-14)")
    g.add_argument("--can-config", metavar="FILE", help="python-can config file to read instead of the default ones")


def settings_from_args(args: argparse.Namespace) -> BusSettings:
    return resolve_settings(
        getattr(args, "interface", None),
        getattr(args, "channel", None),
        getattr(args, "bitrate", None),
        getattr(args, "can_config", None),
    )
