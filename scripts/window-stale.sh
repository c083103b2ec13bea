#!/usr/bin/env bash
# Set points on time with the window open: the station window on the
# built-in simulated rig under Xvfb (software rendering), armed and
# plotting, for MINUTES per mode (position VS-PID holding 0°, then the ARC
# holding 0 N·m with the clutch engaged); prints, per mode, how many times
# the device held the drive on its own because its set points were late
# (SETPOINT_STALE episodes, from the recording by `loadrig report`), how
# long in all, and the window process's CPU.
#
#   scripts/window-stale.sh [MINUTES]        (default 10)
#
# Needs xvfb (apt-get install xvfb). Run it on an idle machine
# (../shared/tools/idle-check says quiet): a 2-core VM that is saturated
# freezes every thread, which says nothing about the station.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes=${1:-10}
command -v xvfb-run >/dev/null || { echo "xvfb-run is missing: apt-get install xvfb" >&2; exit 1; }
cargo build --release --locked --quiet
bin=$PWD/target/release/loadrig
work=$(mktemp -d)
[ -n "${KEEP:-}" ] && echo "files kept in $work" || trap 'rm -rf "$work"' EXIT
# Settings, presets and logs of this run stay in the temporary folder.
export XDG_CONFIG_HOME=$work/config XDG_STATE_HOME=$work/state XDG_DATA_HOME=$work/data
seconds=$((minutes * 60))
echo "window open, armed, ${minutes} min per mode (software rendering under Xvfb)"
for mode in ${MODES:-position-vspid torque-arc}; do
  logs=$work/$mode
  /usr/bin/time -f "%e %U %S" -o "$work/$mode.time" \
    xvfb-run -a -s "-screen 0 1600x1000x24" \
    ${WRAP:-} "$bin" gui --sim --mode "$mode" --log-dir "$logs" --bench-arm --close-after-s "$seconds" \
    >"$work/$mode.out" 2>&1 || { cat "$work/$mode.out" >&2; exit 1; }
  file=$(ls "$logs"/*.mcap | head -1)
  read -r wall user sys <"$work/$mode.time"
  "$bin" report "$file" --json | python3 -c '
import json, sys
t = json.load(sys.stdin)["telemetry"]
mode, wall, user, system = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
n, held, dur = t["device_holding_episodes"], t["device_holding_s"], t["duration_s"]
eps = t["device_holding"]
cpu = 100 * (user + system) / wall
print(f"{mode:>15}: {n} stale-set-point episodes, {held:.3f} s held by the device, over {dur:.1f} s recorded; the window process used {cpu:.0f} % of one core")
def median_ms(key):
    v = sorted(e[key] for e in eps)
    return f"median {1e3 * v[len(v) // 2]:.1f} ms, max {1e3 * v[-1]:.1f} ms"
if eps:
    pad = " " * 17
    sp, rx, dev = median_ms("setpoint_gap_s"), median_ms("telemetry_gap_s"), median_ms("device_clock_gap_s")
    print(f"{pad}longest silence in the 20 ms before each: set points sent {sp}")
    print(f"{pad}telemetry received {rx}; on the device clock {dev}")
' "$mode" "$wall" "$user" "$sys"
done
