"""Interface faults (issue 14, item 6): a missing or down interface at open is one clear error;
send and receive failures of an open bus are reported once per outage and counted."""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys

import can
import pytest

from ess.bus import LinkHealth, link_problem, open_bus, resolve_settings
from ess.errors import BusOpenError


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_an_outage_is_reported_once_counted_and_its_end_logged(caplog):
    clock = _Clock()
    h = LinkHealth("test", clock=clock, report_every_s=1.0, logger=logging.getLogger("test.link"))
    with caplog.at_level(logging.INFO, logger="test.link"):
        for i in range(1000):  # 2 s of failing sends at 2 ms
            clock.t = i * 0.002
            h.failed("send", can.CanOperationError("Network is down"))
        h.failed("receive", can.CanOperationError("Network is down"))
        clock.t = 2.5
        h.ok()
        h.ok()
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    infos = [r for r in caplog.records if r.levelno == logging.INFO]
    assert len(warnings) == 2  # the outage, and its end
    assert "send failed" in warnings[0].getMessage() and "Network is down" in warnings[0].getMessage()
    assert "back after 2.500 s" in warnings[1].getMessage() and "1000 sends and 1 receives failed" in warnings[1].getMessage()
    assert 1 <= len(infos) <= 3  # the failures go on being logged, at most once a second
    assert h.summary() == {"outages": 1, "send_errors": 1000, "recv_errors": 1, "longest_outage_s": 2.5, "down_at_end": False, "dropped": {}}
    h.failed("send", OSError("again"))
    assert h.outages == 2 and h.down


def test_link_problem_names_a_missing_interface_and_accepts_an_up_one():
    assert "does not exist" in (link_problem("nosuchcan7") or "")
    up = subprocess.run(["ip", "-o", "link", "show", "up"], capture_output=True, text=True).stdout if shutil.which("ip") else ""
    names = [line.split(":")[1].strip().split("@")[0] for line in up.splitlines() if line.count(":") >= 2]
    if names:  # (every host has lo; here it is up unless this runs in a fresh namespace)
        assert link_problem(names[0]) is None


def test_a_missing_socketcan_interface_is_one_error_with_python_can_folded_in(caplog):
    with caplog.at_level(logging.DEBUG):
        with pytest.raises(BusOpenError) as e:
            open_bus(resolve_settings("socketcan", "nosuchcan7"))
    assert "nosuchcan7 does not exist" in str(e.value)
    assert not [r for r in caplog.records if r.name.startswith("can") and r.levelno >= logging.WARNING]


@pytest.mark.skipif(shutil.which("unshare") is None, reason="unshare not found (util-linux)")
def test_a_down_interface_is_one_error_before_python_can_opens_it():
    """In a fresh network namespace ``lo`` exists and is down (needs root or user namespaces)."""
    probe = subprocess.run(["unshare", "--net", "true"], capture_output=True)
    argv = ["unshare", "--net"] if probe.returncode == 0 else ["unshare", "--user", "--map-root-user", "--net"]
    code = "from ess.bus import link_problem; print(link_problem('lo'))"
    r = subprocess.run([*argv, sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    if r.returncode != 0 and "unshare" in r.stderr:
        pytest.skip(f"no network namespace here: {r.stderr.strip()}")
    assert "lo is down" in r.stdout, r.stdout + r.stderr


def test_local_addresses_are_the_ones_this_host_can_bind():
    from ess.bus import LocalAddresses

    local = LocalAddresses(max_cached=2)
    assert local("127.0.0.1") and local("0.0.0.0")  # loopback; the unbound source of the namespace's own multicast
    assert not local("192.0.2.77") and not local("203.0.113.9")  # TEST-NET addresses: not assigned here
    assert not local("not an address") and not local("fe80::1%nosuchif0")
    assert len(local._known) <= 2  # the cache is bounded (a flood of forged sources cannot grow it)


def test_a_dropped_datagram_is_counted_by_reason_and_logged_once_per_reason(caplog):
    h = LinkHealth("test", logger=logging.getLogger("test.link"))
    with caplog.at_level(logging.INFO, logger="test.link"):
        for _ in range(50):
            h.drop("not_python_can_msgpack", "8 bytes")
        h.drop("non_local_source", "from 192.0.2.77")
    assert h.summary()["dropped"] == {"not_python_can_msgpack": 50, "non_local_source": 1}
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and "not python-can's msgpack" in lines[0] and "192.0.2.77" in lines[1]
    assert not h.down and h.outages == 0  # a foreign datagram is not a link failure


def test_a_frame_queued_before_the_failure_does_not_end_the_outage():
    """vcan0 taken down: the socket still holds frames received before; reading them must not
    report the link back (the vcan tier saw a false 'back after 0.194 s' and a second outage)."""
    import time

    bus = can.Bus(interface="virtual", channel="h1-link-test", receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel="h1-link-test")
    try:
        h = LinkHealth("test", logger=logging.getLogger("test.link"))
        peer.send(can.Message(arbitration_id=1, data=b"\x01", is_extended_id=False, timestamp=time.time()))
        time.sleep(0.01)
        h.failed("send", can.CanOperationError("Network is down"))
        assert h.recv(bus, 0.1) is not None and h.down  # queued before the failure: still down
        peer.send(can.Message(arbitration_id=1, data=b"\x02", is_extended_id=False))
        assert h.recv(bus, 0.1) is not None and not h.down and h.outages == 1  # arrived after it: back
    finally:
        bus.shutdown()
        peer.shutdown()
