#!/usr/bin/env bash
# Soak: `loadrig run --sim` holding a position target for 10 minutes (the
# device's telemetry at 1 kHz over the pty, every record to MCAP), with the
# process's resident memory read every 10 s. Then, from the recording
# alone: telemetry frames received and lost (gaps in the device's sequence
# numbers), records dropped, whether the file was finished. Needs a quiet
# machine (../shared/tools/idle-check) and Python's mcap (pip install mcap).
#
#     scripts/soak.sh [seconds=600] [out-dir]
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-600}
out=${2:-$(mktemp -d)}
mkdir -p "$out"
cargo build --release --quiet
rec="$out/soak.mcap"
rm -f "$rec"
target/release/loadrig run --sim --mode position-vspid --target-deg 100 \
  --duration "$secs" --record "$rec" --json >"$out/soak.json" 2>"$out/soak.log" &
pid=$!
: >"$out/rss.txt"
while kill -0 "$pid" 2>/dev/null; do
  rss=$(awk '/VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
  [ -n "$rss" ] && echo "$SECONDS $rss" >>"$out/rss.txt"
  sleep 10
done
wait "$pid"
python3 - "$rec" "$out/rss.txt" "$out/soak.json" "$secs" <<'PY'
import json, sys
from mcap.reader import make_reader
rec, rss_file, run_file, secs = sys.argv[1:5]
secs = float(secs)
seqs = []
with open(rec, 'rb') as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    for _, _, m in reader.iter_messages(topics=['/telemetry']):
        seqs.append(json.loads(m.data)['seq'])
lost = sum(max(0, (b - a) % (1 << 32) - 1) for a, b in zip(seqs, seqs[1:]))
run = json.load(open(run_file))
rss = [tuple(map(int, l.split())) for l in open(rss_file) if l.strip()]
# From the first minute (allocations settle) to the end of the armed time
# (after it, `run` reads the whole recording back for its report).
settled = [kb for t, kb in rss if 60 <= t <= secs - 5] or [kb for _, kb in rss]
lo, hi = min(settled), max(settled)
after = [kb for t, kb in rss if t > secs - 5]
print(f"armed {run['armed_s']:.1f} s; telemetry frames recorded {len(seqs)}, lost {lost}; "
      f"records dropped {run['recording']['dropped_records']}; file finished: {summary is not None}")
print(f"resident memory after the first minute: {lo/1024:.1f}-{hi/1024:.1f} MiB "
      f"(spread {100*(hi-lo)/lo:.1f} %); while reading it back for the report: "
      f"{max(after, default=0)/1024:.1f} MiB; file {run['recording']['size_bytes']/1e6:.1f} MB")
print(f"link: seq gaps (worst period) {run['report']['link']['worst']['seq_gaps']}, "
      f"control step p99 worst {run['report']['link']['worst']['control_step_us_p99']} µs, "
      f"link losses {run['counters']['link_losses']}")
PY
