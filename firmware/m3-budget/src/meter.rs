//! Instruction counting around a region of code.
//!
//! Two independent meters, both exact only under QEMU:
//!
//! - **Markers** (the primary figure): reserved Thumb-2 hints `F3AF 80xx`,
//!   NOPs on a real M3 and in QEMU, that the TCG plugin
//!   `qemu-plugin/m3b_marks.c` recognises. It counts every executed
//!   instruction and keeps min / max / sum per channel; it prints them at
//!   exit. `BEGIN` (0xA0) starts a sample, `END` (0xA1) ends it, `COMMIT k`
//!   (0xB0 + k, k < 32) files it under channel k, so the channel can be chosen after
//!   the region ran (the commit is outside the sample).
//! - **SysTick under `-icount shift=0`** (the cross-check): QEMU's virtual
//!   clock then advances 1 ns per instruction and the mps2-an385 SysTick
//!   counts the 25 MHz system clock, so one SysTick count is 40
//!   instructions. Kept here in the guest, printed over semihosting.
//!
//! Plus the stack a region uses: 2 KiB below the stack pointer are painted
//! before it and scanned after it (both in registers-only assembly, since
//! any Rust call there would use the very stack being probed).

use core::arch::asm;
use core::ptr::{read_volatile, write_volatile};

pub const CHANNELS: usize = 32;
/// Bytes below SP painted for the stack probe.
pub const STACK_WINDOW: u32 = 2048;
const PAINT: u32 = 0xA5A5_A5A5;

/// Instructions per SysTick count under `-icount shift=0` (25 MHz clock,
/// 1 GHz virtual instruction rate).
pub const INSNS_PER_SYSTICK: u32 = 40;

const SYST_CSR: *mut u32 = 0xE000_E010 as *mut u32;
const SYST_RVR: *mut u32 = 0xE000_E014 as *mut u32;
const SYST_CVR: *mut u32 = 0xE000_E018 as *mut u32;

#[macro_export]
macro_rules! mark {
    ($hex:literal) => {
        // No `nomem`: the marker is a compiler barrier for memory, so the
        // region's loads and stores stay between its markers.
        unsafe {
            core::arch::asm!(
                concat!(".inst.w 0xf3af80", $hex),
                options(nostack, preserves_flags)
            )
        }
    };
}

/// File the pending sample under channel `ch`.
#[inline(always)]
pub fn commit(ch: usize) {
    match ch {
        0 => mark!("b0"),
        1 => mark!("b1"),
        2 => mark!("b2"),
        3 => mark!("b3"),
        4 => mark!("b4"),
        5 => mark!("b5"),
        6 => mark!("b6"),
        7 => mark!("b7"),
        8 => mark!("b8"),
        9 => mark!("b9"),
        10 => mark!("ba"),
        11 => mark!("bb"),
        12 => mark!("bc"),
        13 => mark!("bd"),
        14 => mark!("be"),
        15 => mark!("bf"),
        16 => mark!("c0"),
        17 => mark!("c1"),
        18 => mark!("c2"),
        19 => mark!("c3"),
        20 => mark!("c4"),
        21 => mark!("c5"),
        22 => mark!("c6"),
        23 => mark!("c7"),
        24 => mark!("c8"),
        25 => mark!("c9"),
        26 => mark!("ca"),
        27 => mark!("cb"),
        28 => mark!("cc"),
        29 => mark!("cd"),
        30 => mark!("ce"),
        _ => mark!("cf"),
    }
}

#[derive(Clone, Copy)]
pub struct Stats {
    pub n: u32,
    pub min: u32,
    pub max: u32,
    pub sum: u64,
}

impl Stats {
    const EMPTY: Self = Self {
        n: 0,
        min: u32::MAX,
        max: 0,
        sum: 0,
    };

    fn add(&mut self, x: u32) {
        self.n += 1;
        self.min = self.min.min(x);
        self.max = self.max.max(x);
        self.sum += u64::from(x);
    }
}

pub struct Meter {
    /// SysTick counts per sample, per channel.
    pub systick: [Stats; CHANNELS],
    /// Deepest stack use seen per channel, bytes below the caller's SP.
    pub stack: [u32; CHANNELS],
    pub names: [&'static str; CHANNELS],
}

impl Meter {
    /// Starts SysTick free-running on the processor clock (24 bits, no
    /// interrupt).
    pub fn new() -> Self {
        unsafe {
            write_volatile(SYST_RVR, 0x00FF_FFFF);
            write_volatile(SYST_CVR, 0);
            write_volatile(SYST_CSR, 0b101); // CLKSOURCE = core, ENABLE
        }
        Self {
            systick: [Stats::EMPTY; CHANNELS],
            stack: [0; CHANNELS],
            names: [""; CHANNELS],
        }
    }

    pub fn name(&mut self, ch: usize, name: &'static str) {
        self.names[ch] = name;
    }

    #[inline(always)]
    pub fn systick_now() -> u32 {
        unsafe { read_volatile(SYST_CVR) }
    }

    /// Record the SysTick interval `t0 -> t1` (it counts down, wraps at 2^24).
    #[inline(always)]
    pub fn record(&mut self, ch: usize, t0: u32, t1: u32, stack: u32) {
        self.systick[ch].add(t0.wrapping_sub(t1) & 0x00FF_FFFF);
        self.stack[ch] = self.stack[ch].max(stack);
    }
}

/// Paint the [`STACK_WINDOW`] bytes below SP.
#[inline(always)]
pub fn paint_stack() {
    unsafe {
        asm!(
            "mov {end}, sp",
            "sub {p}, {end}, #2048",
            "2:",
            "str {v}, [{p}], #4",
            "cmp {p}, {end}",
            "bne 2b",
            end = out(reg) _,
            p = out(reg) _,
            v = in(reg) PAINT,
            options(nostack),
        );
    }
}

/// Bytes below SP that were written since [`paint_stack`] (the window size
/// when all of it was).
#[inline(always)]
pub fn scan_stack() -> u32 {
    let depth: u32;
    unsafe {
        asm!(
            "mov {end}, sp",
            "sub {p}, {end}, #2048",
            "2:",
            "ldr {t}, [{p}]",
            "cmp {t}, {v}",
            "bne 3f",
            "add {p}, {p}, #4",
            "cmp {p}, {end}",
            "bne 2b",
            "3:",
            "sub {p}, {end}, {p}",
            end = out(reg) _,
            p = out(reg) depth,
            t = out(reg) _,
            v = in(reg) PAINT,
            options(nostack, readonly),
        );
    }
    depth
}

/// Run `f` between BEGIN and END. Not inlined: the function boundary keeps
/// the caller's code (the bookkeeping of the previous sample, the next
/// sample's set-up) out of the sample, which an inline asm marker alone
/// does not (it orders memory accesses, not register arithmetic). What
/// the compiler may still move across a marker is the body's own set-up
/// (loading the closure's captures), a few instructions at most.
#[inline(never)]
pub fn marked<R>(f: impl FnOnce() -> R) -> R {
    crate::mark!("a0");
    let r = core::hint::black_box(f());
    crate::mark!("a1");
    r
}

/// Run `$body` as one sample of meter `$m`; evaluates to the body's value.
/// `$r => $ch` names that value and computes the channel from it after the
/// sample has ended (so the classification is not counted).
#[macro_export]
macro_rules! measure {
    ($m:expr, $r:ident => $ch:expr, $body:expr) => {{
        $crate::meter::paint_stack();
        let t0 = $crate::meter::Meter::systick_now();
        let $r = $crate::meter::marked(|| $body);
        let t1 = $crate::meter::Meter::systick_now();
        // Scan before anything else runs on the stack.
        let stack = $crate::meter::scan_stack();
        let ch: usize = $ch;
        $crate::meter::commit(ch);
        $m.record(ch, t0, t1, stack);
        $r
    }};
}
