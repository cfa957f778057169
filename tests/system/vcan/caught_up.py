"""Wait until the supervisor has answered a plant step sent after time T (wall clock, as candump's):
frames are taken in order, so by then everything queued before that step - a burst - has been
read by both nodes.  Used by link_and_burst.sh inside the VM.

    python caught_up.py CANDUMP_LOG T TIMEOUT_S      exit 0 when caught up, 1 on timeout"""

from __future__ import annotations

import re
import sys
import time

import cantools

from ess import paths

log, t_after, timeout_s = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
db = cantools.database.load_file(str(paths.dbc_path()), strict=True)
crank, cmd = db.get_message_by_name("PLANT_CRANK"), db.get_message_by_name("SUP_ENGINE_CMD")
pat = re.compile(r"^\((\d+\.\d+)\)\s+\S+\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s*$")
deadline = time.monotonic() + timeout_s
while time.monotonic() < deadline:
    steps: set[int] = set()
    with open(log) as fh:
        for line in fh:
            m = pat.match(line)
            if not m or float(m.group(1)) < t_after:
                continue
            fid, data = int(m.group(2), 16), bytes.fromhex(m.group(3))
            if fid == crank.frame_id:
                steps.add(int(crank.decode(data)["PlantStep"]))
            elif fid == cmd.frame_id and int(cmd.decode(data)["StepEcho"]) in steps:
                print(f"caught up: step answered {time.time() - t_after:.1f} s after the mark")
                sys.exit(0)
    time.sleep(1.0)
print("not caught up", file=sys.stderr)
sys.exit(1)
