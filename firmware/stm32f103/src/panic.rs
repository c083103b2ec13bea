//! The last thing the firmware does when it breaks (panic, HardFault, an
//! interrupt without handler): note why (`health`), release the clutch,
//! take the motor out of motor mode, halt. The independent watchdog then
//! resets the MCU (67-133 ms later), which boots disabled.
//!
//! Register access through stolen peripherals: whatever state the HAL
//! objects are in (moved, half-initialised, borrowed by the interrupted
//! code), the panic path writes the few registers it needs itself, with
//! bounded waits.

use core::panic::PanicInfo;

use cortex_m_rt::{ExceptionFrame, exception};
use loadrig_mit::EXIT_MOTOR_MODE;
use stm32f1xx_hal::pac;

use crate::config::MOTOR_ID;
use crate::health::{self, Stop};

/// Register bits (RM0008).
const RCC_APB2ENR_IOPAEN: u32 = 1 << 2;
const RCC_APB1ENR_CANEN: u32 = 1 << 25;
const CAN_MSR_INAK: u32 = 1 << 0;
const CAN_MSR_SLAK: u32 = 1 << 1;
const CAN_TSR_RQCP0: u32 = 1 << 0;
const CAN_TSR_TXOK0: u32 = 1 << 1;
const CAN_TSR_ABRQ_ALL: u32 = (1 << 7) | (1 << 15) | (1 << 23);
const CAN_TSR_TME0: u32 = 1 << 26;
const CAN_TSR_TME_ALL: u32 = 0b111 << 26;
const CAN_TIR_TXRQ: u32 = 1 << 0;

/// Busy-wait iterations: a few cycles each at 72 MHz, so ~5 ms.
const WAIT_LOOPS: u32 = 60_000;

fn wait_until(mut done: impl FnMut() -> bool) -> bool {
    for _ in 0..WAIT_LOOPS {
        if done() {
            return true;
        }
    }
    false
}

/// Clutch released, exit frame on the bus. Safe to call from any context,
/// any number of times.
pub fn safe_stop() {
    // SAFETY: the normal code is not coming back; only registers are written.
    let dp = unsafe { pac::Peripherals::steal() };

    // Clutch: the PWM compare to 0 and PA6 forced to a push-pull GPIO low,
    // whatever TIM3 is doing (or if it was never set up).
    dp.TIM3.ccr1().write(|w| unsafe { w.bits(0) });
    dp.RCC
        .apb2enr()
        .modify(|r, w| unsafe { w.bits(r.bits() | RCC_APB2ENR_IOPAEN) });
    dp.GPIOA.brr().write(|w| unsafe { w.bits(1 << 6) });
    // PA6: CNF 00 (general-purpose push-pull), MODE 10 (output, 2 MHz).
    dp.GPIOA
        .crl()
        .modify(|r, w| unsafe { w.bits((r.bits() & !(0xF << 24)) | (0b0010 << 24)) });

    // Motor: only if bxCAN is clocked and running (not in init or sleep);
    // before that the motor never received a command.
    if dp.RCC.apb1enr().read().bits() & RCC_APB1ENR_CANEN == 0 {
        return;
    }
    let can = &dp.CAN;
    if can.msr().read().bits() & (CAN_MSR_INAK | CAN_MSR_SLAK) != 0 {
        return;
    }
    // Drop whatever is pending (stale commands), then send the exit frame.
    can.tsr().write(|w| unsafe { w.bits(CAN_TSR_ABRQ_ALL) });
    wait_until(|| can.tsr().read().bits() & CAN_TSR_TME_ALL == CAN_TSR_TME_ALL);
    if can.tsr().read().bits() & CAN_TSR_TME0 == 0 {
        return;
    }
    let d = EXIT_MOTOR_MODE;
    let mb = can.tx(0);
    mb.tdtr().write(|w| unsafe { w.bits(8) });
    mb.tdlr()
        .write(|w| unsafe { w.bits(u32::from_le_bytes([d[0], d[1], d[2], d[3]])) });
    mb.tdhr()
        .write(|w| unsafe { w.bits(u32::from_le_bytes([d[4], d[5], d[6], d[7]])) });
    // Standard id in STID[31:21], data frame, request transmission.
    mb.tir()
        .write(|w| unsafe { w.bits((u32::from(MOTOR_ID) << 21) | CAN_TIR_TXRQ) });
    // Wait for it to leave (an un-ACKed frame keeps being retried by the
    // controller while the MCU halts, until the watchdog reset).
    wait_until(|| {
        can.tsr().read().bits() & (CAN_TSR_RQCP0 | CAN_TSR_TXOK0) == CAN_TSR_RQCP0 | CAN_TSR_TXOK0
    });
}

#[inline(never)]
#[panic_handler]
fn panic(_info: &PanicInfo) -> ! {
    cortex_m::interrupt::disable();
    health::note_stop(Stop::Panic);
    safe_stop();
    // Halt; the IWDG (if started) resets the MCU.
    loop {
        cortex_m::asm::nop();
    }
}

#[exception]
unsafe fn HardFault(_frame: &ExceptionFrame) -> ! {
    health::note_stop(Stop::HardFault);
    safe_stop();
    loop {
        cortex_m::asm::nop();
    }
}

/// Every exception and interrupt without a handler of its own (an
/// interrupt unmasked by mistake, a fault handler not enabled): the same
/// safe stop, then the watchdog's reset. Without it cortex-m-rt's default
/// spins forever, and with the IWDG fed by the main loop the stray
/// interrupt (of higher priority than the tick) would starve the tick
/// while the clutch and the motor's last command stayed applied.
#[exception]
unsafe fn DefaultHandler(_irqn: i16) {
    cortex_m::interrupt::disable();
    health::note_stop(Stop::UnexpectedInterrupt);
    safe_stop();
    loop {
        cortex_m::asm::nop();
    }
}
