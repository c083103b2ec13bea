#!/usr/bin/env bash
# Foxglove's own client library against the station's bridge: starts
# `loadrig run --sim` with `--foxglove`, connects @foxglove/ws-protocol (the
# protocol code of the Foxglove app; installed with npm into a temporary
# folder, so this needs node, npm and the network) and prints what it saw.
#
#   scripts/foxglove-client.sh [seconds] [subprotocol]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-5}"
addr=127.0.0.1:8765
work="$(mktemp -d)"
trap 'kill "${run_pid:-0}" 2>/dev/null || true; rm -rf "$work"' EXIT
cp scripts/foxglove-client/check.js "$work/"
(cd "$work" && npm install --silent --no-audit --no-fund @foxglove/ws-protocol@0.8 ws@8 >/dev/null)
cargo build --quiet
target/debug/loadrig run --sim --mode torque-arc --duration $((secs + 15)) \
  --target-nm 5 --foxglove "$addr" --log-dir "$work/logs" &
run_pid=$!
sleep 4
node "$work/check.js" "ws://$addr" "$secs" ${2:+"$2"}
