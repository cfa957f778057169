#!/bin/sh
# The vcan tier's J1939 interoperability check (tests/system/test_j1939_vcan.py runs it on a host
# whose kernel already has vcan0 and can-j1939, else inside a virtme-ng VM booting the stock kernel):
#  1. a kernel J1939 socket (the kernel's own TP reassembly) receives the supervisor's multi-DTC DM1;
#  2. requests sent with cansend are answered (Software Identification) and NACKed (engine hours);
#  3. j1939acd claiming the supervisor's address with a higher-priority NAME makes it move.
#   sh tests/system/vcan/j1939_interop.sh OUTDIR PYTHON
# The VM is ~20 times slower than the host: each step waits for the node's "ready" file (its
# address claim stands) instead of sleeping a guessed time, and the node runs 10 s after that
# (cansend itself can take seconds to start in the VM).
set -u
OUT=$1
PY=$2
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

wait_for() {  # wait_for FILE SECONDS
  n=0
  while [ ! -e "$1" ] && [ $n -lt $(( $2 * 10 )) ]; do sleep 0.1; n=$((n + 1)); done
  [ -e "$1" ]
}

candump -L vcan0 > "$OUT/candump.log" &
CD=$!
"$PY" "$HERE/j1939_kernel_rx.py" vcan0 600 "$OUT/stop" > "$OUT/kernel_rx.jsonl" 2> "$OUT/kernel_rx.err" &
RX=$!
RC=0

# 1 + 2: three DTCs active (DM1 by BAM); a request for SOFT (65242) and one for engine hours (65253)
"$PY" "$HERE/j1939_node.py" vcan0 --seconds 10 --faults starter_lockout,battery_low_at_crank,et1_stale \
  --ready "$OUT/ready1" --json "$OUT/node_dm1.json" > "$OUT/node_dm1.log" 2>&1 &
NODE=$!
if wait_for "$OUT/ready1" 180; then
  cansend vcan0 18EA27F9#DAFE00 || RC=11
  sleep 0.5
  cansend vcan0 18EA27F9#E5FE00 || RC=12
else
  RC=13
fi
wait $NODE || RC=14

# 3: j1939acd with NAME 0x2000000000000005 (industry group 2, not arbitrary-capable: outranks ours) takes address 39
"$PY" "$HERE/j1939_node.py" vcan0 --seconds 4 --ready "$OUT/ready2" --json "$OUT/node_acd.json" > "$OUT/node_acd.log" 2>&1 &
NODE=$!
if wait_for "$OUT/ready2" 180; then
  j1939acd -v -r 39 -a 39 2000000000000005 vcan0 > "$OUT/j1939acd.log" 2>&1 &
  ACD=$!
else
  RC=15
  ACD=
fi
wait $NODE || RC=16
[ -n "$ACD" ] && kill $ACD 2>/dev/null
sleep 0.5
touch "$OUT/stop"
wait $RX || RC=17
kill -INT $CD
wait $CD 2>/dev/null
echo "$RC" > "$OUT/rc"
