//! loadrig firmware for the STM32F103C8: the device core
//! (`loadrig-device`, unchanged) on the bench's hardware.
//!
//! Structure (README.md has the pin map and the reasons):
//! - `TIM2` interrupt at the servo rate (2 kHz): `Firmware::servo_tick` on
//!   the `Board` (bxCAN, encoder timer, ADC, clutch PWM, clock), then the
//!   host bytes that arrived by DMA go to `uart_receive` and the core's
//!   frames from `uart_transmit` into the TX DMA buffers.
//! - `DMA1_CHANNEL4` interrupt: chains the next TX buffer.
//! - `main` after init: feeds the independent watchdog while ticks happen.
//! - panic / HardFault / an interrupt without handler: clutch off, motor
//!   exit frame, halt (`panic.rs`); the reason is kept across the
//!   watchdog's reset (`health.rs`) and reported in the next handshake.
#![no_std]
#![no_main]

mod board;
mod config;
mod health;
mod panic;
mod uart;

use core::cell::UnsafeCell;
use core::mem::MaybeUninit;
use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use bxcan::filter::ListEntry16;
use bxcan::{Fifo, StandardId};
use cortex_m::peripheral::DWT;
use cortex_m_rt::entry;
use loadrig_device::Firmware;
use loadrig_device::board::Clock as _;
use loadrig_device::drivers::CanTx;
use loadrig_proto::BoardHealth;
use stm32f1xx_hal::{
    adc::{Adc, SampleTime},
    dma::TransferPayload,
    gpio::{PullUp, PushPull},
    pac::{self, Interrupt, interrupt},
    prelude::*,
    rcc,
    serial::{self, Serial},
    timer::{CounterHz, Event, Tim3NoRemap, pwm_input::QeiOptions},
    watchdog::IndependentWatchdog,
};

use board::{ADC_BUF, ADC_SAMPLES, CycleClock, Hw};
use config::*;
use uart::{TX, TxPump, UartRx, UartTx};

/// bxCAN bit timing for 1 Mbit/s from PCLK1 = 36 MHz: prescaler 2 → one
/// time quantum = 55.6 ns, 18 tq per bit = 1 (sync) + 15 (BS1) + 2 (BS2),
/// sample point 16/18 = 88.9 % (CiA: 87.5 % at 1 Mbit/s), SJW 1 tq.
const CAN_BRP: u32 = 2;
const CAN_BS1: u32 = 15;
const CAN_BS2: u32 = 2;
const CAN_SJW: u32 = 1;
/// BTR = (SJW-1) << 24 | (BS2-1) << 20 | (BS1-1) << 16 | (BRP-1).
const CAN_BTR: u32 =
    ((CAN_SJW - 1) << 24) | ((CAN_BS2 - 1) << 20) | ((CAN_BS1 - 1) << 16) | (CAN_BRP - 1);
const _: () = assert!(PCLK1_HZ / (CAN_BRP * (1 + CAN_BS1 + CAN_BS2)) == 1_000_000);
const _: () = assert!(CAN_BTR == 0x001E_0001);

/// Servo ticks run so far (the main loop feeds the watchdog on progress).
pub static TICKS: AtomicU32 = AtomicU32::new(0);
/// Ticks that found the next tick already due when they ended.
pub static TICK_OVERRUNS: AtomicU32 = AtomicU32::new(0);
/// Longest tick, in CPU cycles (72 per µs; a period is 36 000 at 2 kHz).
/// For the bench: read it with the debugger (`TICK_CYCLES_MAX`).
pub static TICK_CYCLES_MAX: AtomicU32 = AtomicU32::new(0);

/// Everything the servo tick owns.
struct App {
    fw: Firmware,
    hw: Hw,
    rx: UartRx,
    tx: TxPump,
    /// Reset cause and counters for the handshake (`health`).
    health: BoardHealth,
    tick: CounterHz<pac::TIM2>,
}

/// Written once by `init` before the TIM2 interrupt is unmasked, then
/// touched by that interrupt only (it does not nest with itself).
/// `MaybeUninit` rather than `Option`: an `Option<App>` initialiser is not
/// all zeros, which put the whole 2.7 KB into `.data` (flash and RAM).
struct TickOwned {
    app: UnsafeCell<MaybeUninit<App>>,
    ready: AtomicBool,
}
// SAFETY: see above: one context at a time by construction.
unsafe impl Sync for TickOwned {}
static APP: TickOwned = TickOwned {
    app: UnsafeCell::new(MaybeUninit::uninit()),
    ready: AtomicBool::new(false),
};

#[entry]
fn main() -> ! {
    let mut iwdg = init();
    let mut seen = TICKS.load(Ordering::Relaxed);
    // No `wfi` here: the DWT cycle counter (the clock) may stop in sleep.
    loop {
        let t = TICKS.load(Ordering::Relaxed);
        if t != seen {
            seen = t;
            iwdg.feed();
        }
    }
}

/// Sets up the hardware and the core, starts the tick. Not inlined: the
/// core is built in this frame, which is gone once it returns.
#[inline(never)]
fn init() -> IndependentWatchdog {
    // First, before anything can reset again: why this boot started.
    let health = health::take_boot();
    let mut cp = cortex_m::Peripherals::take().unwrap();
    let dp = pac::Peripherals::take().unwrap();

    let mut flash = dp.FLASH.constrain();
    let mut rcc = dp.RCC.freeze(
        rcc::Config::hse(HSE_HZ.Hz())
            .sysclk(SYSCLK_HZ.Hz())
            .pclk1(PCLK1_HZ.Hz())
            .adcclk(ADCCLK_HZ.Hz()),
        &mut flash.acr,
    );
    let clocks = rcc.clocks;
    assert!(clocks.sysclk().raw() == SYSCLK_HZ && clocks.pclk1().raw() == PCLK1_HZ);

    cp.DCB.enable_trace();
    cp.DWT.enable_cycle_counter();

    let mut afio = dp.AFIO.constrain(&mut rcc);
    let mut gpioa = dp.GPIOA.split(&mut rcc);
    #[allow(unused_mut)]
    let mut gpiob = dp.GPIOB.split(&mut rcc);

    // Clutch set torque: TIM3 CH1 on PA6, released first.
    let pa6 = gpioa.pa6.into_alternate_push_pull(&mut gpioa.crl);
    let mut clutch = dp
        .TIM3
        .pwm_hz::<Tim3NoRemap, _, _>(pa6, &mut afio.mapr, CLUTCH_PWM_HZ.Hz(), &mut rcc)
        .split();
    clutch.set_duty(0);
    clutch.enable();
    let clutch_max = clutch.get_max_duty();

    let dma1 = dp.DMA1.split(&mut rcc);

    // Host link: USART1 PA9 (TX) / PA10 (RX), 8N1.
    // RX pulled up: a line without the bridge idles high instead of floating.
    let serial: Serial<_, PushPull, PullUp> = Serial::new(
        dp.USART1,
        (gpioa.pa9, gpioa.pa10.into_pull_up_input(&mut gpioa.crh)),
        serial::Config::default().baudrate(HOST_BAUD.bps()),
        &mut rcc,
    );
    let (tx, rx) = serial.split();
    let uart_rx = UartRx::start(rx.with_dma(dma1.5));
    let uart_tx = UartTx::new(tx.with_dma(dma1.4));

    // Motor bus: bxCAN (its SRAM is shared with USB, which stays off), RX
    // pulled up (recessive) should the transceiver be missing.
    // PB8 (RX) / PB9 (TX) through the remap by default: PA11 / PA12 are
    // USB D- / D+, which the PC drives while it enumerates a board powered
    // through its USB connector, against CAN_TX and the transceiver's RXD.
    #[cfg(not(feature = "can-usb-pins"))]
    let can = dp.CAN.remap::<2>(&mut afio.mapr).can::<PullUp>(
        dp.USB,
        (gpiob.pb9, gpiob.pb8.into_pull_up_input(&mut gpiob.crh)),
        &mut rcc,
    );
    #[cfg(feature = "can-usb-pins")]
    let can = dp.CAN.can::<PullUp>(
        dp.USB,
        (gpioa.pa12, gpioa.pa11.into_pull_up_input(&mut gpioa.crh)),
        &mut rcc,
    );
    let mut can = bxcan::Can::builder(can)
        .set_bit_timing(CAN_BTR)
        .set_automatic_retransmit(true)
        .leave_disabled();
    {
        // The motor's replies: standard id 0 (the master id of public HT04
        // drivers) or its own id; the core checks the id in the payload.
        let master = StandardId::ZERO;
        let motor = StandardId::new(u16::from(MOTOR_ID)).unwrap();
        let mut filters = can.modify_filters();
        filters.enable_bank(
            0,
            Fifo::Fifo0,
            [
                ListEntry16::data_frames_with_id(master),
                ListEntry16::data_frames_with_id(motor),
                ListEntry16::data_frames_with_id(master),
                ListEntry16::data_frames_with_id(motor),
            ],
        );
    }
    // Leaves sleep mode (and turns on automatic bus-off recovery); the
    // controller joins the bus after 11 recessive bits. Not waited for: a
    // bus held dominant must not hang the boot.
    let _ = can.enable_non_blocking();

    // Shaft encoder: TIM4 CH1/CH2 on PB6/PB7 (5 V tolerant), ×4 counting.
    let encoder = dp
        .TIM4
        .qei((gpiob.pb6, gpiob.pb7), QeiOptions::default(), &mut rcc);
    // Input filter on both channels, ICxF = 0b1010: fDTS/16 (4.5 MHz), 5
    // samples: a level must hold for ~1.1 µs to count (the encoder's 4096
    // counts/rev at the 25 rad/s velocity limit are 16 kHz, 61 µs apart).
    // SAFETY: TIM4 is owned by `encoder`; only the filter fields change
    // (the timer counts while they do, which RM0008 allows).
    unsafe {
        (*pac::TIM4::ptr())
            .ccmr1_input()
            .modify(|r, w| w.bits((r.bits() & !0xF0F0) | (0b1010 << 4) | (0b1010 << 12)));
    }

    // Transducer: ADC1 channel 0 on PA0, continuous conversions into
    // ADC_BUF by DMA1 channel 1 (circular), 239.5-cycle sampling for the
    // conditioning stage's output impedance.
    let mut adc1 = Adc::new(dp.ADC1, &mut rcc);
    adc1.set_sample_time(SampleTime::T_239);
    let pa0 = gpioa.pa0.into_analog(&mut gpioa.crl);
    let mut adc = adc1.with_dma(pa0, dma1.1);
    {
        // SAFETY: only the register's address is taken.
        let dr = unsafe { (*pac::ADC1::ptr()).dr().as_ptr() as u32 };
        let ch = &mut adc.channel;
        ch.set_peripheral_address(dr, false);
        ch.set_memory_address(ADC_BUF.ptr() as u32, true);
        ch.set_transfer_length(ADC_SAMPLES);
        ch.ch().cr().modify(|_, w| {
            w.mem2mem().clear_bit();
            w.pl().low();
            w.msize().bits16();
            w.psize().bits16();
            w.circ().set_bit();
            w.dir().clear_bit()
        });
    }
    adc.start();

    let Ok(fw) = Firmware::new(device_config(), board_config()) else {
        panic!()
    };

    // The servo tick.
    let mut tick = dp.TIM2.counter_hz(&mut rcc);
    let Ok(()) = tick.start(SERVO_RATE_HZ.Hz()) else {
        panic!()
    };
    tick.listen(Event::Update);

    let app = App {
        fw,
        hw: Hw {
            can,
            encoder,
            _adc: adc,
            clutch,
            clutch_max,
            clock: CycleClock::new(),
            can_tx: CanTx::new(),
            can_overruns: 0,
        },
        rx: uart_rx,
        tx: TxPump::new(),
        health,
        tick,
    };
    // SAFETY: the TIM2 interrupt, the only other user, is still masked.
    unsafe { (*APP.app.get()).write(app) };
    APP.ready.store(true, Ordering::Release);
    cortex_m::interrupt::free(|cs| *TX.borrow(cs).borrow_mut() = Some(uart_tx));

    // While a debugger halts the core, the watchdog keeps counting (the
    // board resets ~100 ms into a halt: bring-up step 7), and TIM3 stops,
    // so that the clutch's PWM does not run on under a halted core. A
    // stopped timer holds its output at the level it had (high with the
    // probability of the duty) until that reset releases PA6. DBGMCU_CR
    // survives a system reset: both bits are written every boot.
    let iwdg = {
        let mut iwdg = IndependentWatchdog::new(dp.IWDG);
        iwdg.stop_on_debug(&dp.DBGMCU, false);
        dp.DBGMCU.cr().modify(|_, w| w.dbg_tim3_stop().set_bit());
        iwdg.start(IWDG_TIMEOUT_MS.millis());
        iwdg
    };

    // SAFETY: the handlers' state is in place. The DMA interrupt may
    // preempt the tick (it only chains a TX buffer).
    unsafe {
        cp.NVIC.set_priority(Interrupt::DMA1_CHANNEL4, 0x40);
        cp.NVIC.set_priority(Interrupt::TIM2, 0x80);
        cortex_m::peripheral::NVIC::unmask(Interrupt::DMA1_CHANNEL4);
        cortex_m::peripheral::NVIC::unmask(Interrupt::TIM2);
    }
    iwdg
}

#[interrupt]
fn TIM2() {
    let start = DWT::cycle_count();
    if !APP.ready.load(Ordering::Acquire) {
        // Not reached (unmasked after init); clear the flag regardless so
        // that the interrupt cannot repeat forever.
        // SAFETY: a write of TIM2's status register, nothing else uses it.
        unsafe { (*pac::TIM2::ptr()).sr().write(|w| w.bits(0)) };
        return;
    }
    // SAFETY: initialised (`ready`), and this is its only user (`TickOwned`).
    let app = unsafe { (*APP.app.get()).assume_init_mut() };
    app.tick.clear_interrupt(Event::Update);

    // The motor exchange first: `servo_tick` sends the frame the previous
    // tick computed before anything else, at a fixed phase of the period.
    app.fw.servo_tick(&mut app.hw);
    #[cfg(feature = "deliberate-hang")]
    deliberate_hang(&app.fw);

    app.health.tick_overruns = TICK_OVERRUNS.load(Ordering::Relaxed);
    app.health.tick_cycles_max = TICK_CYCLES_MAX.load(Ordering::Relaxed);
    app.fw.set_board_health(app.health);

    let now_us = app.hw.now_us();
    let fw = &mut app.fw;
    app.rx.drain(|bytes| fw.uart_receive(now_us, bytes));
    app.tx.pump(|out| {
        let base = out.as_ptr() as usize;
        let frame = fw.uart_transmit(out)?;
        let (at, len) = (frame.as_ptr() as usize - base, frame.len());
        out.copy_within(at..at + len, 0);
        Some(len)
    });

    TICKS.fetch_add(1, Ordering::Relaxed);
    if app.tick.get_interrupt().contains(Event::Update) {
        TICK_OVERRUNS.fetch_add(1, Ordering::Relaxed);
    }
    let cycles = DWT::cycle_count().wrapping_sub(start);
    if cycles > TICK_CYCLES_MAX.load(Ordering::Relaxed) {
        TICK_CYCLES_MAX.store(cycles, Ordering::Relaxed);
    }
    // Kept across a reset: after a watchdog reset the next boot's handshake
    // reports what this one counted.
    health::keep_tick_counters(
        TICK_OVERRUNS.load(Ordering::Relaxed),
        TICK_CYCLES_MAX.load(Ordering::Relaxed),
    );
}

/// The bench's watchdog check (`--features deliberate-hang`, never for a
/// test run): 2 s after the drive was enabled the tick hangs. The motor
/// gets no more commands (it must leave motor mode after its own CAN
/// timeout), the main loop no longer feeds the IWDG, and the board resets
/// 67-133 ms later; its next handshake reports `ResetCause::Watchdog`.
#[cfg(feature = "deliberate-hang")]
fn deliberate_hang(fw: &Firmware) {
    static ENABLED_TICKS: AtomicU32 = AtomicU32::new(0);
    if fw.device().state() != loadrig_proto::DriveState::Enabled {
        ENABLED_TICKS.store(0, Ordering::Relaxed);
        return;
    }
    if ENABLED_TICKS.fetch_add(1, Ordering::Relaxed) >= 2 * SERVO_RATE_HZ {
        loop {
            cortex_m::asm::nop();
        }
    }
}

#[interrupt]
fn DMA1_CHANNEL4() {
    cortex_m::interrupt::free(|cs| {
        if let Some(tx) = TX.borrow(cs).borrow_mut().as_mut() {
            tx.on_dma_interrupt();
        }
    });
}
