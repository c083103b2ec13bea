#!/usr/bin/env bash
# Refresh the user guide's screenshots (docs/images/*.png): builds the
# station's scripted demo, runs each view in a real window under Xvfb and
# captures the screen with ImageMagick's `import -window root`.
#
# Needs: xvfb (xvfb-run) and imagemagick, e.g.
#     apt-get install -y xvfb imagemagick
# Renders with OpenGL (glow) on Mesa's llvmpipe: no GPU needed.
set -euo pipefail
cd "$(dirname "$0")/.."

for tool in xvfb-run import; do
  command -v "$tool" >/dev/null || {
    echo "missing $tool: apt-get install -y xvfb imagemagick" >&2
    exit 1
  }
done

cargo build --release -p loadrig-ui --example ui_demo
demo=target/release/examples/ui_demo
out=docs/images
mkdir -p "$out"
export LOADRIG_RENDERER=glow
# One software-rasteriser thread, as the `loadrig` binary sets for itself
# (src/main.rs): the demo is another program, and two threads on a 2-core
# machine make the control thread late (scripts/window-stale.sh).
export LP_NUM_THREADS=${LP_NUM_THREADS:-1}
# Software rendering competes with the simulated rig for the CPU: draw less often.
export LOADRIG_MAX_FPS=${LOADRIG_MAX_FPS:-12}

# shot NAME DEMO SECONDS: run `demo DEMO` under Xvfb, capture after SECONDS.
shot() {
  local name=$1 what=$2 wait=$3
  xvfb-run --auto-servernum --server-args="-screen 0 1600x1000x24" bash -c "
    '$demo' '$what' &
    pid=\$!
    sleep $wait
    import -window root '$out/$name.png'
    kill \$pid
    wait \$pid 2>/dev/null || true
  "
  echo "wrote $out/$name.png"
}

shot operate operate 14
shot torque torque 12
shot review review 8
