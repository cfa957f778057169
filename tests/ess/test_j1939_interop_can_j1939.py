"""Interoperability with a J1939 implementation nobody here wrote, without kernel modules: the
``can-j1939`` package (python-can-j1939) on python-can's ``virtual`` bus.

It runs its own thread and wall-clock timers (why the project does not use it, docs/J1939.md), so
this test drives the project's clock-free stack from a small real-time loop (``time.monotonic``
given to it as the time).  Checked: can-j1939 reassembles the supervisor's multi-DTC DM1 from its
TP.BAM and its own DTC parser decodes the same SPN/FMI/OC; a can-j1939 controller application with
a higher-priority NAME claiming the supervisor's address makes the supervisor move to its range;
its request for Software Identification is answered and one for an unsupported PGN is NACKed.
The kernel's J1939 stack (j1939acd, j1939cat) is checked in the vcan tier (tests/system/test_j1939_vcan.py).
"""

from __future__ import annotations

import time
import uuid

import can
import j1939  # the can-j1939 package: a test dependency (pyproject.toml [test])
import pytest

from ess.j1939 import Name, decode_dm
from ess.j1939.ids import PGN_DM1, PGN_SOFT, parse_id
from ess.j1939.lockstep import params, stack

P = params()


def _their_name(n: Name) -> "j1939.Name":
    return j1939.Name(
        arbitrary_address_capable=int(n.arbitrary_address_capable), industry_group=n.industry_group,
        vehicle_system_instance=n.vehicle_system_instance, vehicle_system=n.vehicle_system, function=n.function,
        function_instance=n.function_instance, ecu_instance=n.ecu_instance, manufacturer_code=n.manufacturer_code,
        identity_number=n.identity_number,
    )


class Loop:
    """The supervisor's stack on a python-can bus, driven in real time."""

    def __init__(self, channel: str, faults: set[str] = frozenset()) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.s = stack(P, "supervisor")
        self.t0 = time.monotonic()
        self.sent: list[tuple[float, int, bytes]] = []
        self._send(self.s.start(0.0))
        self.s.set_faults(set(faults), 0.0)

    def now(self) -> float:
        return time.monotonic() - self.t0

    def _send(self, frames) -> None:
        for f in frames:
            self.bus.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=True))
            self.sent.append((self.now(), f.can_id, f.data))

    def run(self, seconds: float, until=lambda: False) -> None:
        end = self.now() + seconds
        while self.now() < end and not until():
            msg = self.bus.recv(timeout=0.002)
            if msg is not None and msg.is_extended_id and not msg.is_error_frame:
                self._send(self.s.on_frame(msg.arbitration_id, bytes(msg.data), self.now()))
            self._send(self.s.poll(self.now()))

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def channel() -> str:
    return f"j1939-interop-{uuid.uuid4().hex[:8]}"


def test_our_name_encodes_as_can_j1939_encodes_it() -> None:
    for n in (P.supervisor.name.name(), P.plant.name.name()):
        assert _their_name(n).value == n.value
        assert bytes(_their_name(n).bytes) == n.to_bytes()


def test_can_j1939_reassembles_our_multi_dtc_dm1_to_the_same_dtcs(channel: str) -> None:
    ecu = j1939.ElectronicControlUnit()
    ecu.connect(interface="virtual", channel=channel, receive_own_messages=False)
    got: list[tuple[int, int, bytes]] = []
    ecu.subscribe(lambda prio, pgn, sa, ts, data: got.append((pgn, sa, bytes(data))))
    loop = Loop(channel, {"starter_lockout", "battery_low_at_crank", "et1_stale"})
    try:
        loop.run(3.0, until=lambda: any(p == PGN_DM1 for p, _sa, _d in got))
    finally:
        loop.close()
        ecu.disconnect()
        ecu.stop()
    dm1 = [d for p, sa, d in got if p == PGN_DM1 and sa == 39]
    assert dm1, f"can-j1939 saw no DM1 (it saw PGNs {sorted({p for p, _s, _d in got})})"
    assert dm1[0] == loop.s.store.dm1() and len(dm1[0]) == 2 + 4 * 3  # by BAM, reassembled by their TP
    theirs = [j1939.DTC(dtc=int.from_bytes(dm1[0][i : i + 4], "little")) for i in range(2, len(dm1[0]), 4)]
    ours = decode_dm(loop.s.store.dm1()).dtcs
    assert [(d.spn, d.fmi, d.oc) for d in theirs] == [(d.spn, d.fmi, d.oc) for d in ours]
    assert {d.spn for d in ours} == {520192, 168, 110}


def test_a_can_j1939_ca_with_a_higher_priority_name_takes_our_address_and_we_move(channel: str) -> None:
    ecu = j1939.ElectronicControlUnit()
    ecu.connect(interface="virtual", channel=channel, receive_own_messages=False)
    loop = Loop(channel)
    try:
        loop.run(0.4)
        assert loop.s.address == 39
        strong = j1939.Name(arbitrary_address_capable=0, industry_group=2, vehicle_system_instance=0, vehicle_system=0,
                            function=0, function_instance=0, ecu_instance=0, manufacturer_code=0, identity_number=7)
        ca = j1939.ControllerApplication(strong, 39)
        ecu.add_ca(controller_application=ca)
        ca.start()
        loop.run(2.0, until=lambda: loop.s.address not in (None, 39) and ca.state == j1939.ControllerApplication.State.NORMAL)
        assert ca.state == j1939.ControllerApplication.State.NORMAL and ca.device_address == 39
        assert loop.s.address == 128 and loop.s.can_send
        # their request for our Software Identification, sent to our new address, is answered
        soft: list[bytes] = []
        ca.subscribe(lambda prio, pgn, sa, ts, data: soft.append(bytes(data)) if pgn == PGN_SOFT and sa == 128 else None)
        acks: list = []
        ca.subscribe_acknowledge(lambda *a: acks.append(a))
        t_req = loop.now()
        ca.send_request(0, PGN_SOFT, 128)
        loop.run(1.5, until=lambda: bool(soft))
        assert soft == [P.supervisor.soft_payload()]
        first_answer = min(t for t, cid, _d in loop.sent if t >= t_req and parse_id(cid).sa == 128)
        assert first_answer - t_req <= P.timing.request_response_max_ms / 1e3
        ca.send_request(0, 0xFEE5, 128)  # engine hours: not supported
        loop.run(0.5, until=lambda: any(parse_id(cid).pgn == 0xE800 for _t, cid, _d in loop.sent if _t >= t_req))
        nack = [d for _t, cid, d in loop.sent if parse_id(cid).pgn == 0xE800]
        assert nack and nack[0][0] == 1 and int.from_bytes(nack[0][5:8], "little") == 0xFEE5
    finally:
        loop.close()
        ecu.disconnect()
        ecu.stop()
