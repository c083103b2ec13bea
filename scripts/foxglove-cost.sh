#!/usr/bin/env bash
# The Foxglove bridge's cost to the control loop: the same torque staircase
# (`loadrig run --sim --mode torque-arc`, 14 s armed) three times each way,
# with the bridge and a client subscribed to every channel
# (examples/foxglove_subscribe.rs), and without the bridge; prints the
# control step's p99 per run (median and worst of the recording's /link
# periods, µs) and the client's message rates. Run it on a quiet machine
# (../shared/tools/idle-check). Needs Python's mcap (pip install mcap).
#
#     scripts/foxglove-cost.sh [runs]
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-3}
cargo build --release --quiet
cargo build --release --quiet -p loadrig-foxglove --example foxglove_subscribe
bin=target/release/loadrig
client=target/release/examples/foxglove_subscribe
out=$(mktemp -d)
p99() {
  python3 - "$1" <<'PY'
import json, statistics, sys
from mcap.reader import make_reader
with open(sys.argv[1], 'rb') as f:
    v = [json.loads(m.data)['control_step_us_p99']
         for _, _, m in make_reader(f).iter_messages(topics=['/link'])]
v = [x for x in v if x is not None]
print(f"p99 median {statistics.median(v):.1f} µs, worst {max(v):.1f} µs over {len(v)} periods")
PY
}
for i in $(seq 1 "$runs"); do
  for with in no yes; do
    rec="$out/run-$i-$with.mcap"
    if [ "$with" = yes ]; then
      port=$((18765 + i))
      "$bin" run --sim --mode torque-arc --profile configs/profiles/staircase_0_10_0.toml \
        --duration 14 --record "$rec" --foxglove "127.0.0.1:$port" --json >"$out/run-$i.json" 2>/dev/null &
      run=$!
      "$client" "127.0.0.1:$port" 12 >"$out/client-$i.txt" 2>&1 || true
      wait "$run"
      echo "run $i with a subscriber:    $(p99 "$rec"); client saw: $(sed -n 6p "$out/client-$i.txt")"
    else
      "$bin" run --sim --mode torque-arc --profile configs/profiles/staircase_0_10_0.toml \
        --duration 14 --record "$rec" >/dev/null 2>&1
      echo "run $i without the bridge: $(p99 "$rec")"
    fi
  done
done
