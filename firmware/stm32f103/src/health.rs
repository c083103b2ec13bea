//! What survives a reset: the boot and watchdog-reset counts, how the
//! running boot stopped (panic, HardFault, an interrupt without handler),
//! its tick overruns and longest tick. Kept in a `.uninit` section, which
//! the startup code neither loads nor zeroes, behind a magic word; a
//! power-on reset (or a word that does not match) starts it afresh.
//!
//! At boot `take_boot` reads the reset flags (RCC_CSR), clears them and
//! turns the kept record into the `BoardHealth` the handshake reports; the
//! tick keeps this boot's counters in it; the safe-stop paths note why the
//! board stopped before the watchdog resets it.

use core::mem::MaybeUninit;
use core::ptr::{addr_of_mut, read_volatile, write_volatile};

use loadrig_proto::{BoardHealth, ResetCause};
use stm32f1xx_hal::pac;

/// How the running boot stopped itself.
#[derive(Clone, Copy)]
#[repr(u32)]
pub enum Stop {
    Panic = 1,
    HardFault = 2,
    UnexpectedInterrupt = 3,
}

#[repr(C)]
struct Kept {
    magic: u32,
    boots: u32,
    watchdog_resets: u32,
    /// This boot's counters, written by the tick.
    tick_overruns: u32,
    tick_cycles_max: u32,
    /// A `Stop`, or 0.
    stop: u32,
}

const MAGIC: u32 = 0x4C52_4B31; // "LRK1"

#[unsafe(link_section = ".uninit.loadrig_health")]
static mut KEPT: MaybeUninit<Kept> = MaybeUninit::uninit();

/// The record's address. Every access through it is a volatile read or
/// write of a u32 field (any bit pattern is a valid u32).
fn kept() -> *mut Kept {
    addr_of_mut!(KEPT).cast::<Kept>()
}

/// RCC_CSR reset flags (RM0008 7.3.10) and the bit that clears them.
const CSR_LPWRRSTF: u32 = 1 << 31;
const CSR_WWDGRSTF: u32 = 1 << 30;
const CSR_IWDGRSTF: u32 = 1 << 29;
const CSR_SFTRSTF: u32 = 1 << 28;
const CSR_PORRSTF: u32 = 1 << 27;
const CSR_PINRSTF: u32 = 1 << 26;
const CSR_RMVF: u32 = 1 << 24;

/// Called once, first thing at boot: why this boot started and what the
/// previous one counted.
pub fn take_boot() -> BoardHealth {
    // SAFETY: RCC_CSR read and its RMVF bit set; nothing else uses it.
    let rcc = unsafe { &*pac::RCC::ptr() };
    let csr = rcc.csr().read().bits();
    rcc.csr()
        .modify(|r, w| unsafe { w.bits(r.bits() | CSR_RMVF) });
    let k = kept();
    // SAFETY: see `kept`.
    unsafe {
        let por = csr & CSR_PORRSTF != 0;
        if por || read_volatile(&raw const (*k).magic) != MAGIC {
            write_volatile(&raw mut (*k).boots, 0);
            write_volatile(&raw mut (*k).watchdog_resets, 0);
            write_volatile(&raw mut (*k).tick_overruns, 0);
            write_volatile(&raw mut (*k).tick_cycles_max, 0);
            write_volatile(&raw mut (*k).stop, 0);
            write_volatile(&raw mut (*k).magic, MAGIC);
        }
        let stop = read_volatile(&raw const (*k).stop);
        // The NRST pin's flag comes with every internal reset too: it is the
        // cause only when no other flag is set.
        let reset_cause = if por {
            ResetCause::PowerOn
        } else if csr & CSR_IWDGRSTF != 0 {
            match stop {
                s if s == Stop::Panic as u32 => ResetCause::Panic,
                s if s == Stop::HardFault as u32 => ResetCause::HardFault,
                s if s == Stop::UnexpectedInterrupt as u32 => ResetCause::UnexpectedInterrupt,
                _ => ResetCause::Watchdog,
            }
        } else if csr & (CSR_SFTRSTF | CSR_WWDGRSTF) != 0 {
            ResetCause::Software
        } else if csr & CSR_LPWRRSTF != 0 {
            ResetCause::LowPower
        } else if csr & CSR_PINRSTF != 0 {
            ResetCause::Pin
        } else {
            ResetCause::Unknown
        };
        let boots = read_volatile(&raw const (*k).boots).wrapping_add(1);
        let mut watchdog_resets = read_volatile(&raw const (*k).watchdog_resets);
        if csr & CSR_IWDGRSTF != 0 && !por {
            watchdog_resets = watchdog_resets.wrapping_add(1);
        }
        let health = BoardHealth {
            reset_cause,
            boots,
            watchdog_resets,
            tick_overruns: 0,
            tick_overruns_previous_boot: if por {
                0
            } else {
                read_volatile(&raw const (*k).tick_overruns)
            },
            tick_cycles_max: 0,
            tick_cycles_max_previous_boot: if por {
                0
            } else {
                read_volatile(&raw const (*k).tick_cycles_max)
            },
        };
        write_volatile(&raw mut (*k).boots, boots);
        write_volatile(&raw mut (*k).watchdog_resets, watchdog_resets);
        write_volatile(&raw mut (*k).tick_overruns, 0);
        write_volatile(&raw mut (*k).tick_cycles_max, 0);
        write_volatile(&raw mut (*k).stop, 0);
        health
    }
}

/// The tick's counters of this boot, kept for the next one.
pub fn keep_tick_counters(overruns: u32, cycles_max: u32) {
    let k = kept();
    // SAFETY: see `kept`; the tick is the only writer of these fields.
    unsafe {
        write_volatile(&raw mut (*k).tick_overruns, overruns);
        write_volatile(&raw mut (*k).tick_cycles_max, cycles_max);
    }
}

/// Why the board is stopping itself (before its watchdog resets it).
pub fn note_stop(stop: Stop) {
    // SAFETY: see `kept`; the safe-stop paths run with interrupts masked or
    // as the highest-priority fault.
    unsafe { write_volatile(&raw mut (*kept()).stop, stop as u32) };
}
