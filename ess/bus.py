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
import logging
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
    try:
        bus = can.Bus(interface=s.interface, channel=s.channel, **kwargs)
    except ImportError as exc:
        raise BusOpenError(f"cannot open CAN bus ({s.describe()}): missing package: {exc}") from None
    except (OSError, can.CanError, ValueError, TypeError) as exc:
        hint = ""
        if s.interface == "socketcan":
            hint = (
                f"; is {s.channel} up? (vcan: 'ip link add {s.channel} type vcan && ip link set up {s.channel}';"
                f" can: 'ip link set {s.channel} up type can bitrate {s.bitrate}')"
            )
        raise BusOpenError(f"cannot open CAN bus ({s.describe()}): {exc}{hint}") from None
    log.info("opened CAN bus %s", s.describe())
    return bus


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
