"""Shared fixtures.  As python-can's own suite: a test that leaves a bus open fails."""

from __future__ import annotations

import gc

import can
import pytest


def _open_buses() -> list[can.BusABC]:
    return [o for o in gc.get_objects() if isinstance(o, can.BusABC) and not getattr(o, "_is_shutdown", True)]


@pytest.fixture(autouse=True)
def _no_bus_left_open(request: pytest.FixtureRequest):
    before = {id(b) for b in _open_buses()}
    yield
    leaked = [b for b in _open_buses() if id(b) not in before]
    for b in leaked:
        b.shutdown()
    if leaked:
        pytest.fail(f"{request.node.nodeid} left {len(leaked)} CAN bus(es) open: {leaked}")
