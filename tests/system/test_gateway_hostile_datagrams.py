"""Datagrams that are not frames of this host, sent into the udp_multicast group while the
processes run (issue 15, item 4, transport part): dropped and counted under a named reason in
every receive loop - the supervisor's hello loop, the plant's wait for the supervisor and both
main loops - never an exception, and no process exits because of them.

In a private network namespace; tests/system/gateway/inject_datagrams.py sends bytes that are
not msgpack, msgpack that is no CAN message, a message python-can refuses, datagrams cut short,
and well-formed frames with a forged IP source (a raw socket: root)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gateway_support import ENV, Proc
from tools.process_pair import UDP_ARGS, NetNamespace, netns_unavailable_reason

_REASON = netns_unavailable_reason()
pytestmark = [
    pytest.mark.netns,
    pytest.mark.slow,
    pytest.mark.skipif(_REASON is not None, reason=f"no private network namespace: {_REASON}"),
]

HERE = Path(__file__).parent / "gateway"
INJECT = HERE / "inject_datagrams.py"
GROUP, PORT = UDP_ARGS[3], 43113  # python-can's default udp_multicast port
RT = ("--mode", "realtime", *UDP_ARGS)
REASONS = {"not_python_can_msgpack", "non_local_source"}


def _injector(ns: NetNamespace, duration_s: float, period_s: float = 0.003) -> subprocess.Popen[str]:
    return ns.popen([sys.executable, str(INJECT), GROUP, str(PORT), str(duration_s), str(period_s)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def _sent(inj: subprocess.Popen[str]) -> dict[str, int]:
    """Stop the injector (SIGTERM) and read how many of each kind it sent."""
    if inj.poll() is None:
        inj.send_signal(signal.SIGTERM)
    out, err = inj.communicate(timeout=60)
    assert inj.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _before(text: str, pattern: str, marker: str) -> bool:
    """A line matching ``pattern`` comes before the first line containing ``marker``."""
    m, k = re.search(pattern, text), text.find(marker)
    return m is not None and k >= 0 and m.start() < k


def test_foreign_datagrams_are_dropped_and_counted_in_every_loop_of_both_processes(tmp_path):
    with NetNamespace() as ns:
        inj = _injector(ns, 600.0)  # until stopped
        sup = Proc(ns, "supervisor.process", *RT, out=tmp_path / "sup.json")
        plant = None
        try:
            # the supervisor's hello loop (no plant yet) takes the foreign datagrams
            sup.wait_for(r"dropped a datagram: sent from an address that is not this host's", 60)
            sup.wait_for(r"dropped a datagram: not python-can's msgpack", 10)
            plant = Proc(ns, "plant_sim.process", *RT, "--operator", "idle", "--duration-s", "6", "--record-every", "10", out=tmp_path / "plant.json")
            assert plant.finish(None, 300) == 0, plant.text()[-3000:]
            assert sup.p.poll() is None, sup.text()[-3000:]  # still serving
        finally:
            if plant is not None:
                plant.finish(signal.SIGKILL)
            rc_sup = sup.finish()
            sent = _sent(inj)
    assert rc_sup == 0, sup.text()[-3000:]
    s = json.loads((tmp_path / "sup.json").read_text())
    p = json.loads((tmp_path / "plant.json").read_text())
    for name, summary, text in (("supervisor", s, sup.text()), ("plant", p, plant.text())):
        dropped = summary["link"]["dropped"]
        assert set(dropped) == REASONS and min(dropped.values()) > 0, (name, dropped)
        assert summary["link"]["recv_errors"] == 0 and summary["link"]["outages"] == 0, (name, summary["link"])  # not a link failure
        assert summary["rx_ignored"] == 0 and summary["rx_rejected"] == {}, (name, summary["rx_rejected"])  # none reached the receiver
        assert "Traceback" not in text and "CanOperationError" not in text, name
        # one log line per reason, then counted only
        assert len(re.findall(r"dropped a datagram", text)) == len(REASONS), (name, text[-2000:])
    assert _before(sup.text(), r"dropped a datagram", "plant heard after")  # the hello loop's share
    # the injector's counts: everything the supervisor could have seen while it ran is accounted for
    assert s["link"]["dropped"]["non_local_source"] <= sent["forged_source"]
    assert s["link"]["dropped"]["not_python_can_msgpack"] <= sum(v for k, v in sent.items() if k != "forged_source")
    # the run itself was not disturbed: the engine idles and every command arrived
    assert p["command_timeouts"] == 0 and p["watchdog_tripped_at_end"] is False
    print(f"injected {sent}; supervisor dropped {s['link']['dropped']}, plant dropped {p['link']['dropped']}")


def test_the_plants_wait_for_the_supervisor_drops_them_too_and_ends_only_by_its_own_timeout(tmp_path):
    """No supervisor at all: the plant's start-up wait takes only foreign datagrams, counts them,
    and ends when its (shortened) wait is over, with its one-line peer-timeout error."""
    with NetNamespace() as ns:
        inj = _injector(ns, 600.0)  # until stopped: however long the plant's start takes, its wait gets them
        plant = Proc(ns, "plant_sim.process", *RT, "--operator", "idle", "--duration-s", "5", "--process-config", str(HERE / "plant_short_wait.toml"))
        try:
            plant.wait_for(r"waiting up to 3 s for the supervisor", 180)
            rc = plant.finish(None, 60)
        finally:
            plant.finish(signal.SIGKILL)
            _sent(inj)
    text = plant.text()
    assert "Traceback" not in text and "CanOperationError" not in text, text[-3000:]
    assert _before(text, r"dropped a datagram: sent from an address that is not this host's", "no supervisor frame on the bus within 3 s"), text[-3000:]
    assert _before(text, r"dropped a datagram: not python-can's msgpack", "no supervisor frame on the bus within 3 s"), text[-3000:]
    assert rc == 5, (rc, text[-2000:])  # the peer-timeout user error (plant_sim.process.PeerTimeoutError), not a crash
