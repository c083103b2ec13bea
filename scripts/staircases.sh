#!/usr/bin/env bash
# N back-to-back live torque staircases on the simulated rig over its pty
# (the paper's 0-10-0 N·m, configs/profiles/staircase_0_10_0.toml), each
# recorded; counts the runs the device's watchdog or an over-torque trip
# stopped. Run it on an otherwise idle machine (../shared/tools/idle-check):
# this VM freezes every thread for ~100 ms when both cores are busy.
#
#     scripts/staircases.sh [N=20] [LOG_DIR=logs/staircases]
#     LOADRIG_RUN_ARGS="--loss-timeout-ms 50" scripts/staircases.sh   # extra `run` flags
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-20}"
log_dir="${2:-logs/staircases}"
mkdir -p "$log_dir"
bin=target/release/loadrig
[ -x "$bin" ] || cargo build --release --locked --bin loadrig
ok=0; watchdog=0; over_torque=0; failed=0; losses=0
for i in $(seq 1 "$n"); do
  out="$log_dir/run-$i.json"
  if "$bin" run --sim --mode torque-arc --lower device \
      --profile configs/profiles/staircase_0_10_0.toml --duration 14 \
      --seed "$i" --log-dir "$log_dir" --json ${LOADRIG_RUN_ARGS:-} >"$out" 2>"$log_dir/run-$i.log"; then
    status=0
  else
    status=$?
  fi
  read -r w t l stale < <(python3 - "$out" "$log_dir/run-$i.log" <<'PY'
import json, sys
text = open(sys.argv[2], errors="replace").read()
w = text.count("watchdog")
t = text.count("over-torque")
try:
    j = json.load(open(sys.argv[1]))
    l = j["counters"]["link_losses"]; stale = j["counters"]["stale_frames_skipped"]
except Exception:
    l, stale = -1, -1
print(w, t, l, stale)
PY
)
  [ "$w" -gt 0 ] && watchdog=$((watchdog + 1))
  [ "$t" -gt 0 ] && over_torque=$((over_torque + 1))
  [ "$l" != 0 ] && losses=$((losses + 1))
  if [ "$status" -eq 0 ]; then ok=$((ok + 1)); else failed=$((failed + 1)); fi
  echo "run $i: exit $status, watchdog mentions $w, over-torque mentions $t, link losses $l, stale frames $stale"
done
echo "staircases: $n runs, $ok completed, $failed failed; $watchdog with a watchdog stop, $over_torque with an over-torque trip, $losses with a link loss (recordings in $log_dir)"
