#!/bin/sh
# The vcan tier's transport cases (run inside a virtme-ng VM, or on a host whose kernel has vcan, as root):
#   sh tests/system/vcan/link_and_burst.sh OUTDIR PYTHON [NUMBA_CACHE_DIR]
# Two runs of the pair in lockstep on socketcan vcan0, each recorded by `candump -L -D -r`:
# 1. burst: once the pair runs, `cangen -g 0 -n 8000` floods vcan0 with foreign frames (id 0x7FF)
#    at the rate the kernel takes them; then the pair runs on for a while;
# 2. link: once the pair runs, `ip link set vcan0 down` for 1 s, then up; the pair runs on.
# Wall-clock marks (date +%s.%N) go to OUTDIR/<run>.marks; tests/system/test_procs_vcan.py judges.
set -u
OUT=$1
PY=$2
if [ -n "${3:-}" ]; then
  export NUMBA_CACHE_DIR=$3 NUMBA_CPU_NAME=generic
fi
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../../.." && pwd)
cd "$REPO"
mkdir -p "$OUT"
{
  modprobe vcan 2>/dev/null || true
  ip link show vcan0 >/dev/null 2>&1 || ip link add dev vcan0 type vcan
  ip link set up vcan0
  ip -details link show vcan0
  sysctl net.core.rmem_max
} > "$OUT/setup.log" 2>&1 || { echo "vcan set-up failed" >> "$OUT/setup.log"; echo 10 > "$OUT/rc"; exit 10; }
export PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1
BUS="--interface socketcan --channel vcan0"
mark() { echo "$1 $(date +%s.%N)" >> "$OUT/$RUN.marks"; }
wait_log() {  # wait_log PATTERN FILE SECONDS
  i=0
  while ! grep -q "$1" "$2" 2>/dev/null; do
    i=$((i + 1)); [ $i -gt $(($3 * 10)) ] && return 1
    sleep 0.1
  done
}
pair() {  # pair RUN: start candump, the supervisor and the plant (idle, runs until SIGTERM)
  RUN=$1
  : > "$OUT/$RUN.marks"
  candump -L -D -r 16777216 vcan0 > "$OUT/$RUN.candump" 2> "$OUT/$RUN.candump.err" &
  CD=$!
  "$PY" -m supervisor.process --log-level INFO --mode lockstep $BUS --summary "$OUT/$RUN.sup.json" > "$OUT/$RUN.sup.log" 2>&1 &
  SUP=$!
  "$PY" -m plant_sim.process --log-level INFO --mode lockstep $BUS --operator idle --duration-s 3600 --record-every 5 \
    --out "$OUT/$RUN.plant.json" > "$OUT/$RUN.plant.log" 2>&1 &
  PL=$!
  wait_log "supervisor on the bus" "$OUT/$RUN.plant.log" 600 || echo "pair $RUN did not start" >> "$OUT/setup.log"
  # running: the supervisor has answered plant steps for a while (its first command, then 2 s)
  wait_log "first command after adoption" "$OUT/$RUN.sup.log" 600
  sleep 2
}
finish() {  # finish: end the plant, then the supervisor, then candump; OUT/RUN.rc = "plant supervisor"
  mark end
  kill -TERM $PL; wait $PL; RC=$?
  kill -TERM $SUP; wait $SUP; SRC=$?
  sleep 0.5
  kill -INT $CD; wait $CD 2>/dev/null
  echo "$RC $SRC" > "$OUT/$RUN.rc"
}

pair burst
mark burst_start
cangen vcan0 -g 0 -n 8000 -I 7FF -L 8 -D i -i > "$OUT/burst.cangen.log" 2>&1
mark burst_end
# both nodes have read the whole burst once the supervisor answers a step sent after it
"$PY" "$HERE/caught_up.py" "$OUT/burst.candump" "$(date +%s.%N)" 600 >> "$OUT/burst.marks.log" 2>&1 || echo "burst: not caught up" >> "$OUT/setup.log"
mark caught_up
sleep 2
finish

pair link
# the kernel's own record of the link going down and up (netlink events, time-stamped as they come)
ip -ts monitor link > "$OUT/link.monitor" 2>&1 &
MON=$!
sleep 1
mark down
ip link set vcan0 down
sleep 1
mark up_cmd
ip link set vcan0 up
mark up
sleep 4
kill $MON 2>/dev/null
finish
echo 0 > "$OUT/rc"
