#!/usr/bin/env bash
# The CPU budget of the device core on a Cortex-M3: builds
# firmware/m3-budget (loadrig_device::Firmware::servo_tick over a fake board,
# host frames as protocol bytes, telemetry encoded), runs it on QEMU's
# mps2-an385 with a TCG plugin that counts the instructions of every call,
# and prints instructions per call (min / mean / max) and the CPU load they
# imply on the STM32F103 at 72 MHz.
#
#   scripts/m3-budget.sh                    # release profile (opt-level "s", LTO: as firmware/stm32f103)
#   M3_BUDGET_PROFILE=release-o3 scripts/m3-budget.sh    # opt-level 3, for comparison
#   M3_BUDGET_BREAKDOWN=1 scripts/m3-budget.sh  # + where a servo tick's
#                                               #   instructions go, per function
#
# Installs nothing. Needs: qemu-system-arm (Debian: apt-get install
# qemu-system-arm; tested with Debian 12's QEMU 7.2, which has TCG plugin
# support; the plugin speaks plugin API version 1, QEMU 4.2 to 8.x, and a
# QEMU that no longer accepts it refuses to load it), a C
# compiler (cc) for the plugin, the thumbv7m-none-eabi target
# (rustup target add thumbv7m-none-eabi), and for the breakdown nm (binutils).
# Exits non-zero when the counting method fails its validation or the run
# was not the realistic run it claims (drive not enabled, faults, rejects).
#
# Method (firmware/m3-budget/README.md): marker instructions (reserved
# Thumb-2 hints, NOPs on a real M3) around each call; the plugin
# (firmware/m3-budget/qemu-plugin/m3b_marks.c) counts every executed
# instruction and files the count between the markers under a channel.
# Validated on loops of known length; cross-checked by SysTick under
# -icount shift=0 (1 ns of virtual time per instruction, 25 MHz SysTick:
# 40 instructions per count).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
proj="$root/firmware/m3-budget"
profile="${M3_BUDGET_PROFILE:-release}"
# The project's own target dir, whatever the environment says (the root
# workspace's target/ belongs to other builds).
target_dir="${M3_BUDGET_TARGET_DIR:-$proj/target}"
# Instructions -> cycles on the F103 at 72 MHz: 2 flash wait states behind
# the prefetch buffer, multi-cycle loads, branches refilling the pipeline.
cpi_low=1.25
cpi_high=1.5
f_cpu=72000000

die() {
    echo "m3-budget: $*" >&2
    exit 2
}
command -v qemu-system-arm >/dev/null || die "qemu-system-arm is missing (Debian: apt-get install qemu-system-arm)"
command -v cc >/dev/null || die "no C compiler (cc) to build the QEMU plugin"
if command -v rustup >/dev/null && ! rustup target list --installed 2>/dev/null | grep -qx thumbv7m-none-eabi; then
    die "the thumbv7m-none-eabi target is missing: rustup target add thumbv7m-none-eabi"
fi
qemu-system-arm -h | grep -q -- '-plugin' || die "this qemu-system-arm has no TCG plugin support"

cd "$proj"
CARGO_TARGET_DIR="$target_dir" cargo build --profile "$profile" --quiet
elf="$target_dir/thumbv7m-none-eabi/$profile/m3-budget"
plugin="$target_dir/libm3b_marks.so"
cc -O2 -shared -fPIC -Wall -Wextra -o "$plugin" qemu-plugin/m3b_marks.c

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

plugin_arg="$plugin"
if [ "${M3_BUDGET_BREAKDOWN:-0}" = 1 ]; then
    # Channels 2 and 3: the MotorPd servo ticks.
    plugin_arg="$plugin,profile=0xc"
fi
set +e
timeout 600 qemu-system-arm -M mps2-an385 -cpu cortex-m3 -nographic -monitor none -serial none \
    -semihosting-config enable=on,target=native -icount shift=0 \
    -kernel "$elf" -plugin "$plugin_arg" -d plugin -D "$work/plugin.log" >"$work/guest.log"
rc=$?
set -e
if [ "$rc" != 0 ]; then
    cat "$work/guest.log" "$work/plugin.log" >&2
    die "the guest exited with $rc"
fi

echo "m3-budget: $(qemu-system-arm --version | head -n 1); profile $profile; $elf"
grep '^m3b-run' "$work/guest.log" | sed 's/^m3b-run /run: /'

awk -v cpi_low="$cpi_low" -v cpi_high="$cpi_high" -v f_cpu="$f_cpu" '
# The value of key=value in line; a number when it is one (so that
# comparisons are numeric, not between strings).
function kv(line, key,    i, n, parts, v) {
    n = split(line, parts, " ")
    for (i = 1; i <= n; i++) {
        if (index(parts[i], key "=") == 1) {
            v = substr(parts[i], length(key) + 2)
            return (v ~ /^-?[0-9]+(\.[0-9]+)?$/) ? v + 0 : v
        }
    }
    return ""
}
FNR == NR {
    # Guest: names, SysTick figures, stack, rates.
    if ($1 == "m3b-guest") {
        c = kv($0, "ch")
        name[c] = kv($0, "name")
        st_n[c] = kv($0, "systick_n"); st_sum[c] = kv($0, "systick_sum")
        stack[c] = kv($0, "stack_bytes")
    } else if ($1 == "m3b-info") {
        servo_hz = kv($0, "servo_rate_hz"); tel_hz = kv($0, "telemetry_rate_hz")
        sp_hz = kv($0, "setpoint_rate_hz"); fw_bytes = kv($0, "firmware_bytes")
        per_tick = kv($0, "insns_per_systick"); window = kv($0, "stack_window_bytes")
    } else if ($1 == "m3b-done") {
        guest_ok = kv($0, "ok")
    }
    next
}
$1 == "m3b" && $2 ~ /^ch=/ {
    c = kv($0, "ch")
    n[c] = kv($0, "n"); mn[c] = kv($0, "min"); mx[c] = kv($0, "max"); sum[c] = kv($0, "sum")
    next
}
$1 == "m3b" && $2 ~ /^total=/ { bad = kv($0, "bad_marks"); total = kv($0, "total") }
END {
    fail = 0
    if (bad != 0) { print "FAIL: " bad " unmatched markers"; fail = 1 }
    # The markers cost: an empty region counts 1 (BEGIN itself).
    cal = mn[0]
    if (cal != mx[0]) { print "FAIL: the empty region is not constant"; fail = 1 }
    st_cal = st_sum[0] / st_n[0] * per_tick

    print ""
    print "validation (instructions, raw):"
    ok1 = (mn[1] == 10002 && mx[1] == 10002)
    printf "  asm loop 1000 x 10 insns, markers inside: counted %d..%d, expected 10002 (BEGIN + movw + 10000): %s\n", mn[1], mx[1], ok1 ? "OK" : "FAIL"
    d = mn[14] - mn[13]
    ok2 = (d == 9900 && mn[13] == mx[13] && mn[14] == mx[14])
    printf "  spin(1000) - spin(10) through the measuring path: %d, expected 9900: %s\n", d, ok2 ? "OK" : "FAIL"
    st1 = st_sum[1] / st_n[1] * per_tick
    ok3 = (st1 > 9900 && st1 < 10200)
    printf "  SysTick under -icount shift=0 on the asm loop: %.0f instructions (40 per count): %s\n", st1, ok3 ? "OK" : "FAIL"
    printf "  empty region: %d (subtracted below)\n", cal
    if (!(ok1 && ok2 && ok3)) fail = 1

    print ""
    print "per call, instructions (marker cost subtracted); SysTick mean as a cross-check; stack below the caller"
    printf "  %-36s %6s %7s %7s %7s %9s %6s\n", "call", "n", "min", "mean", "max", "systick", "stack"
    no = split("2 3 15 11 12 16 10 4 9 6 5 7 8", order, " ")
    for (i = 1; i <= no; i++) {
        c = order[i]
        if (n[c] == 0) continue
        mean[c] = sum[c] / n[c] - cal
        st_mean = st_sum[c] / st_n[c] * per_tick - st_cal
        s = stack[c] >= window ? ">=" window : stack[c]
        printf "  %-36s %6d %7d %7.0f %7d %9.0f %6s\n", name[c], n[c], mn[c] - cal, mean[c], mx[c] - cal, st_mean, s
        if (mean[c] > 500 && (st_mean < 0.97 * mean[c] || st_mean > 1.03 * mean[c])) {
            printf "  FAIL: %s: SysTick and marker counts disagree by more than 3%%\n", name[c]
            fail = 1
        }
    }
    printf "  (Firmware struct: %d bytes of RAM)\n", fw_bytes

    print ""
    printf "CPU load at %d MHz, assuming %s-%s cycles per instruction (flash wait states, loads, branches);\n", f_cpu / 1e6, cpi_low, cpi_high
    printf "telemetry %d Hz and set points %d Hz; mean = mean costs, worst = every call at its max in the same millisecond.\n", tel_hz, sp_hz
    printf "The CAN send rules are included; interrupt entry/exit, the UART DMA, the CAN receive path and the motor bus timing are not.\n"
    # Per second: ticks (telemetry on tel_hz of them), received set-point
    # frames, encoded telemetry frames, one empty poll per tick.
    split("MotorPd:2:3:15 Cascade:11:12:16", loops, " ")
    split("1000 2000 5000", rates, " ")
    printf "  %-8s %6s %12s %12s %18s %18s %16s\n", "loop", "servo", "mean insn/s", "worst insn/s", "mean load", "worst load", "tick max / budget"
    for (l = 1; l <= 2; l++) {
        split(loops[l], p, ":"); lname = p[1]; ct = p[2]; cn = p[3]; cs = p[4]
        tick_max = mx[ct]; if (mx[cn] > tick_max) tick_max = mx[cn]; if (mx[cs] > tick_max) tick_max = mx[cs]
        tick_max -= cal
        for (r = 1; r <= 3; r++) {
            f = rates[r]
            tel_ticks = (tel_hz < f) ? tel_hz : f
            m = tel_ticks * mean[ct] + (f - tel_ticks) * mean[cn] + sp_hz * mean[4] + tel_hz * mean[5] + f * mean[8]
            w = f * tick_max + sp_hz * (mx[4] - cal) + tel_hz * (mx[5] - cal) + f * (mx[8] - cal)
            budget = f_cpu / f
            printf "  %-8s %4d Hz %12.0f %12.0f %7.1f%% - %5.1f%% %7.1f%% - %5.1f%% %6.0f%% - %3.0f%%\n", lname, f, m, w, 100 * m * cpi_low / f_cpu, 100 * m * cpi_high / f_cpu, 100 * w * cpi_low / f_cpu, 100 * w * cpi_high / f_cpu, 100 * tick_max * cpi_low / budget, 100 * tick_max * cpi_high / budget
        }
    }
    if (guest_ok != "true") { print "FAIL: the run was not clean (see the run: lines)"; fail = 1 }
    print ""
    print (fail ? "m3-budget: FAILED" : "m3-budget: OK")
    exit fail
}
' "$work/guest.log" "$work/plugin.log"

if [ "${M3_BUDGET_BREAKDOWN:-0}" = 1 ]; then
    command -v nm >/dev/null || die "nm (binutils) is needed for the breakdown"
    echo ""
    echo "where a MotorPd servo tick's instructions go (channels 2+3), per function (calls per tick):"
    ticks="$(awk '$1 == "m3b" && ($2 == "ch=2" || $2 == "ch=3") { split($3, a, "="); t += a[2] } END { print t }' "$work/plugin.log")"
    # Thumb function symbols carry bit 0; blocks start at even addresses.
    nm -t d -n -C "$elf" | awk '$2 ~ /^[tT]$/ && $3 !~ /^\$/' >"$work/syms.txt"
    awk -v ticks="$ticks" '
    FNR == NR { a = $1 + 0; if (a % 2 == 1) a -= 1; $1 = ""; $2 = ""; sub(/^  /, ""); addr[++n] = a; name[n] = $0; next }
    /^m3b-prof/ {
        split($2, v, "="); split($3, c, "="); split($4, e, "="); pc = v[2] + 0
        lo = 1; hi = n
        while (lo < hi) { mid = int((lo + hi + 1) / 2); if (addr[mid] <= pc) lo = mid; else hi = mid - 1 }
        f[name[lo]] += c[2]; tot += c[2]
        if (addr[lo] == pc) calls[name[lo]] += e[2]
    }
    END { for (k in f) printf "%6.1f%% %7.0f insns/tick %6.1f calls/tick  %s\n", 100 * f[k] / tot, f[k] / ticks, calls[k] / ticks, k }
    ' "$work/syms.txt" "$work/plugin.log" | sort -rn | head -n 25
    echo "(the tick's own code is inlined into m3_budget::meter::marked; calls/tick 0 for it)"
fi
