#!/usr/bin/env bash
# Builds the STM32F103C8 firmware (firmware/stm32f103) in release and prints
# its flash use (text + rodata + data load image, vector table included) and
# static RAM (data + bss). Exits non-zero when either exceeds the part:
# 64 KiB flash, 20 KiB RAM (the stack lives in what static RAM leaves).
#
#   scripts/firmware-size.sh                     # default build
#   scripts/firmware-size.sh --features baud-2m  # extra cargo arguments
#   FW_TOP=1 scripts/firmware-size.sh            # also the 25 largest symbols
#
# Sizes come from `arm-none-eabi-size` (Debian: binutils-arm-none-eabi) or
# any `llvm-size` (Debian's llvm, or rustup's llvm-tools component), and
# without either from the ELF section headers read by python3. Needs the
# thumbv7m-none-eabi target: `rustup target add thumbv7m-none-eabi`.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
fw="$root/firmware/stm32f103"
flash_max=$((64 * 1024))
ram_max=$((20 * 1024))

if ! rustup target list --installed 2>/dev/null | grep -qx thumbv7m-none-eabi; then
    echo "firmware-size: the thumbv7m-none-eabi target is missing: rustup target add thumbv7m-none-eabi" >&2
    exit 2
fi

# The firmware's own target dir, whatever the environment says (the root
# workspace's target/ belongs to other builds). Cargo reads
# firmware/stm32f103/.cargo/config.toml (target, link script) from the cwd.
cd "$fw"
CARGO_TARGET_DIR="$fw/target" cargo build --release "$@"
elf="$fw/target/thumbv7m-none-eabi/release/loadrig-fw-stm32f103"

sizer=""
for c in arm-none-eabi-size llvm-size $(compgen -c llvm-size- 2>/dev/null | sort -u) rust-size; do
    if command -v "$c" >/dev/null 2>&1; then
        sizer="$c"
        break
    fi
done
if [ -z "$sizer" ]; then
    sysroot="$(rustc --print sysroot 2>/dev/null || true)"
    cand="$(ls "$sysroot"/lib/rustlib/*/bin/llvm-size 2>/dev/null | head -n 1 || true)"
    [ -n "$cand" ] && sizer="$cand"
fi

if [ -n "$sizer" ]; then
    # Berkeley format: text = allocated read-only sections (vector table,
    # .text, .rodata), data = allocated writable with contents, bss = without.
    read -r text data bss < <("$sizer" -B "$elf" | awk 'NR == 2 { print $1, $2, $3 }')
    how="$(basename "$sizer") -B"
else
    read -r text data bss < <(python3 - "$elf" <<'EOF'
import struct, sys
f = open(sys.argv[1], "rb").read()
assert f[:4] == b"\x7fELF" and f[4] == 1 and f[5] == 1, "not a 32-bit little-endian ELF"
shoff, = struct.unpack_from("<I", f, 0x20)
shentsize, shnum = struct.unpack_from("<HH", f, 0x2E)
SHF_WRITE, SHF_ALLOC, SHT_NOBITS = 0x1, 0x2, 8
text = data = bss = 0
for i in range(shnum):
    _, typ, flags, _, _, size = struct.unpack_from("<IIIIII", f, shoff + i * shentsize)
    if not flags & SHF_ALLOC:
        continue
    if typ == SHT_NOBITS:
        bss += size
    elif flags & SHF_WRITE:
        data += size
    else:
        text += size
print(text, data, bss)
EOF
)
    how="python3 ELF section headers"
fi

flash=$((text + data))
ram=$((data + bss))
pct() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", 100 * a / b }'; }

echo "firmware: $elf"
echo "sizes from: $how (text $text, data $data, bss $bss bytes)"
printf 'flash:      %6d bytes of %d (%s %%)  text+rodata %d + data %d\n' \
    "$flash" "$flash_max" "$(pct "$flash" "$flash_max")" "$text" "$data"
printf 'static RAM: %6d bytes of %d (%s %%)  data %d + bss %d; %d bytes left for the stack\n' \
    "$ram" "$ram_max" "$(pct "$ram" "$ram_max")" "$data" "$bss" "$((ram_max - ram))"

if [ "${FW_TOP:-0}" != 0 ]; then
    nm_tool=""
    for c in arm-none-eabi-nm llvm-nm nm; do
        command -v "$c" >/dev/null 2>&1 && { nm_tool="$c"; break; }
    done
    if [ -n "$nm_tool" ]; then
        echo "largest symbols ($nm_tool --size-sort):"
        "$nm_tool" -C --size-sort -S "$elf" | tail -n 25 |
            while read -r _addr size kind name; do
                printf '  %6d  %s  %s\n' "$((16#$size))" "$kind" "$name"
            done
    fi
fi

status=0
if [ "$flash" -gt "$flash_max" ]; then
    echo "firmware-size: flash use $flash exceeds $flash_max bytes" >&2
    status=1
fi
if [ "$ram" -gt "$ram_max" ]; then
    echo "firmware-size: static RAM $ram exceeds $ram_max bytes" >&2
    status=1
fi
exit "$status"
