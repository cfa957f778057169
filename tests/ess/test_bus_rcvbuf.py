"""The receive buffer of config/process.toml is obtained (issue 15, item 4): SO_RCVBUFFORCE by its
number where the process may (CAP_NET_ADMIN), else SO_RCVBUF with a warning that names the size
obtained and the frames it holds.  On a udp_multicast bus inside a private network namespace
(opening it joins a multicast group); the unprivileged case drops CAP_NET_ADMIN with setpriv."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ess.proc import FRAME_BUFFER_BYTES, SO_RCVBUFFORCE
from tools.process_pair import NetNamespace, netns_unavailable_reason

_REASON = netns_unavailable_reason()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(_REASON is not None, reason=f"no private network namespace: {_REASON}")]

RMEM_MAX = int(Path("/proc/sys/net/core/rmem_max").read_text())
CODE = """
import json, logging, sys
records = []
class H(logging.Handler):
    def emit(self, r): records.append((r.levelname, r.getMessage()))
logging.getLogger().addHandler(H()); logging.getLogger().setLevel(logging.INFO)
from ess.bus import open_bus, resolve_settings
from ess.proc import raise_receive_buffer
bus = open_bus(resolve_settings("udp_multicast", "239.74.163.2"))
got = raise_receive_buffer(bus, int(sys.argv[1]))
bus.shutdown()
print(json.dumps({"got": got, "log": [r for r in records if r[1].startswith("receive buffer")]}))
"""


def _run(ns: NetNamespace, ask: int, prefix: list[str]) -> dict:
    r = ns.run([*prefix, sys.executable, "-c", CODE, str(ask)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_option_number_is_linuxs():
    assert SO_RCVBUFFORCE == 33  # asm-generic/socket.h; Python's socket module has no name for it


def test_with_cap_net_admin_the_buffer_beyond_rmem_max_is_obtained():
    ask = 2 * RMEM_MAX  # more than SO_RCVBUF could give
    with NetNamespace() as ns:
        out = _run(ns, ask, [])
    assert out["got"] == 2 * ask  # Linux reports twice the size set
    ((level, line),) = out["log"]
    assert level == "INFO" and "SO_RCVBUFFORCE" in line and f"holds about {2 * ask // FRAME_BUFFER_BYTES['udp_multicast']} frames" in line


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="setpriv not found (util-linux)")
def test_without_it_the_capped_buffer_is_a_warning_with_the_size_and_the_frames_it_holds():
    ask = 2 * RMEM_MAX
    with NetNamespace() as ns:
        out = _run(ns, ask, ["setpriv", "--bounding-set=-net_admin", "--inh-caps=-net_admin"])
    assert out["got"] == 2 * RMEM_MAX  # SO_RCVBUF, capped at net.core.rmem_max (doubled)
    ((level, line),) = out["log"]
    frames = 2 * RMEM_MAX // FRAME_BUFFER_BYTES["udp_multicast"]
    assert level == "WARNING" and f"asked for {ask} bytes, obtained {2 * RMEM_MAX}" in line, line
    assert "SO_RCVBUFFORCE refused" in line and f"holds about {frames} frames" in line and "net.core.rmem_max" in line, line
