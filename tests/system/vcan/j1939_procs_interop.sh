#!/bin/sh
# The vcan tier's J1939 interoperability with the REAL processes (`ess supervisor` + `ess plant`
# on socketcan vcan0, tests/system/test_j1939_vcan.py):
#  1. the plant runs 2 s and ends: the real-time supervisor ticks on silence, every input goes
#     stale - a real multi-DTC DM1, by BAM, which a kernel J1939 socket receives through the
#     kernel's own TP reassembly (j1939_kernel_rx.py);
#  2. a request sent with cansend (Software Identification, 65242, to 39) is answered (before 1);
#  3. j1939acd claiming address 39 with a higher-priority NAME makes the supervisor move to 128.
#   sh tests/system/vcan/j1939_procs_interop.sh OUTDIR PYTHON [NUMBA_CACHE_DIR]
# The VM is ~20 times slower than the host: each step waits for a line of the supervisor's log.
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
  modprobe can-j1939 2>/dev/null || true
  ip link show vcan0 >/dev/null 2>&1 || ip link add dev vcan0 type vcan
  ip link set up vcan0
  ip -details link show vcan0
} > "$OUT/setup.log" 2>&1 || { echo "vcan set-up failed" >> "$OUT/setup.log"; echo "10" > "$OUT/rc"; exit 10; }
export PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1

wait_line() {  # wait_line FILE EXTENDED-REGEX SECONDS
  n=0
  while ! grep -Eq "$2" "$1" 2>/dev/null && [ $n -lt $(( $3 * 10 )) ]; do sleep 0.1; n=$((n + 1)); done
  grep -Eq "$2" "$1" 2>/dev/null
}

candump -L vcan0 > "$OUT/candump.log" &
CD=$!
"$PY" "$HERE/j1939_kernel_rx.py" vcan0 1200 "$OUT/stop" > "$OUT/kernel_rx.jsonl" 2> "$OUT/kernel_rx.err" &
RX=$!
# can-utils' own J1939 receiver as docs/J1939.md shows it: every DM1 (PGN 0x0FECA), BAM reassembled by the kernel
j1939cat -B -r vcan0:,0x0feca > "$OUT/j1939cat_dm1.bin" 2> "$OUT/j1939cat.err" &
JC=$!
RC=0
BUS="--interface socketcan --channel vcan0"
"$PY" -m supervisor.process --log-level INFO --mode realtime $BUS --summary "$OUT/supervisor.json" > "$OUT/supervisor.log" 2>&1 &
SUP=$!
wait_line "$OUT/supervisor.log" "claimed: address 39" 300 || RC=21
# 2 first, while the supervisor's DM1 is one frame.  In the first VM run the request came during part 1:
# the SOFT BAM was complete on the wire (candump: TP.CM + 4 TP.DT, 50-65 ms apart) but the kernel
# socket delivered no SOFT message, while DM1 BAMs (DTCs changing every few 100 ms) came and went;
# not explained yet (docs/J1939.md, "open points")
cansend vcan0 18EA27F9#DAFE00 || RC=24
sleep 2
"$PY" -m plant_sim.process --log-level INFO --mode realtime $BUS --operator idle --duration-s 2 --out "$OUT/plant.json" > "$OUT/plant.log" 2>&1 || RC=22
wait_line "$OUT/supervisor.log" "DTCs: .*[+]plant_crank_stale" 120 || RC=23
sleep 3  # DM1 by BAM each second
j1939acd -v -r 39 -a 39 2000000000000005 vcan0 > "$OUT/j1939acd.log" 2>&1 &
ACD=$!
wait_line "$OUT/supervisor.log" "claimed: address 128" 120 || RC=25
sleep 3  # DM1 from 128
kill -TERM $SUP
wait $SUP || RC=26
kill $ACD 2>/dev/null
kill $JC 2>/dev/null
sleep 0.5
touch "$OUT/stop"
wait $RX || RC=27
kill -INT $CD
wait $CD 2>/dev/null
echo "$RC" > "$OUT/rc"
