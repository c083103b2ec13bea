//! The device core's `Board` on the STM32F103: bxCAN, the encoder timer,
//! ADC1 with DMA, the clutch PWM and a DWT cycle-counter clock. Everything
//! here is owned by the servo-tick interrupt (see `main.rs`).

use core::cell::UnsafeCell;

use bxcan::{Data, Frame, Id, StandardId};
use cortex_m::peripheral::DWT;
use loadrig_device::board::BusBusy;
use loadrig_device::drivers::{CanTx, CanTxRegs, ControllerStatus};
use loadrig_device::{CanFrame, board};
use stm32f1xx_hal::{
    adc::AdcDma,
    adc::Continuous,
    dma::dma1,
    gpio::{Analog, PA0, PullUp},
    pac,
    timer::{PwmChannel, pwm_input::Qei},
};

use crate::config::SYSCLK_HZ;

/// A buffer a DMA channel reads or writes behind the compiler's back.
/// Accessed only through raw pointers: the code touches a part only when
/// the DMA is not using it (see the users).
pub struct DmaBuf<T>(UnsafeCell<T>);

// SAFETY: every access goes through `ptr()` and the users keep software and
// DMA off each other's parts of the buffer (documented where they access).
unsafe impl<T> Sync for DmaBuf<T> {}

impl<T> DmaBuf<T> {
    pub const fn new(v: T) -> Self {
        Self(UnsafeCell::new(v))
    }
    pub const fn ptr(&self) -> *mut T {
        self.0.get()
    }
}

/// ADC samples averaged per reading: 24 conversions of 252 ADC clocks
/// (239.5 sampling + 12.5) at 12 MHz = 504 µs, about one servo period at
/// 2 kHz: a boxcar over the tick (null at 2 kHz) against aliasing.
pub const ADC_SAMPLES: usize = 24;

/// ADC1 continuous conversions land here (DMA1 channel 1, circular).
pub static ADC_BUF: DmaBuf<[u16; ADC_SAMPLES]> = DmaBuf::new([0; ADC_SAMPLES]);

pub type Can = bxcan::Can<stm32f1xx_hal::can::Can<pac::CAN, PullUp>>;
pub type TransducerAdc = AdcDma<pac::ADC1, PA0<Analog>, Continuous, dma1::C1>;

/// Microseconds since start from the DWT cycle counter (72 MHz, wraps every
/// 59.6 s), extended to 64 bits. Read at least once per wrap: the servo
/// tick reads it every period.
///
/// The cycle counter stops when the core sleeps on some Cortex-M3
/// implementations: the main loop must not `wfi`.
pub struct CycleClock {
    last: u32,
    high: u32,
}

impl CycleClock {
    pub fn new() -> Self {
        Self {
            last: DWT::cycle_count(),
            high: 0,
        }
    }

    pub fn cycles(&mut self) -> u64 {
        let c = DWT::cycle_count();
        if c < self.last {
            self.high = self.high.wrapping_add(1);
        }
        self.last = c;
        (u64::from(self.high) << 32) | u64::from(c)
    }
}

/// The hardware behind the device core's traits.
pub struct Hw {
    pub can: Can,
    pub encoder: Qei<pac::TIM4>,
    /// Kept to own the ADC and its DMA channel while they run.
    pub _adc: TransducerAdc,
    pub clutch: PwmChannel<pac::TIM3, 0>,
    pub clutch_max: u16,
    pub clock: CycleClock,
    /// The mailbox rules and their counters (see `transmit`).
    pub can_tx: CanTx,
    /// Receive FIFO overruns (frames lost by the controller).
    pub can_overruns: u32,
}

/// Register bits (RM0008).
const CAN_MSR_INAK: u32 = 1 << 0;
const CAN_MSR_SLAK: u32 = 1 << 1;
const CAN_ESR_BOFF: u32 = 1 << 2;
/// TME0 is bit 26, TME1 27, TME2 28.
const CAN_TSR_TME0_SHIFT: u32 = 26;
/// ABRQ0, ABRQ1, ABRQ2.
const CAN_TSR_ABRQ: [u32; 3] = [1 << 7, 1 << 15, 1 << 23];

/// bxCAN's registers as the mailbox rules (`loadrig_device::drivers::
/// can_tx`, host-tested) read and write them: MSR, ESR and TSR through the
/// PAC, the mailbox loaded by bxcan.
struct Mailboxes<'a>(&'a mut Can);

impl CanTxRegs for Mailboxes<'_> {
    fn status(&mut self) -> ControllerStatus {
        // SAFETY: reads of status registers; `Can` owns the peripheral and
        // is borrowed here, so nothing else touches it meanwhile.
        let can = unsafe { &*pac::CAN::ptr() };
        let msr = can.msr().read().bits();
        ControllerStatus {
            offline: msr & (CAN_MSR_INAK | CAN_MSR_SLAK) != 0,
            bus_off: can.esr().read().bits() & CAN_ESR_BOFF != 0,
        }
    }
    fn pending(&mut self) -> u8 {
        // SAFETY: as above.
        let tsr = unsafe { (*pac::CAN::ptr()).tsr().read().bits() };
        // TME0-2 set = empty.
        (!(tsr >> CAN_TSR_TME0_SHIFT) & 0b111) as u8
    }
    fn request_abort(&mut self, mask: u8) {
        let bits = (0..3)
            .filter(|i| mask & (1 << i) != 0)
            .fold(0, |b, i| b | CAN_TSR_ABRQ[i]);
        // SAFETY: ABRQx are set-only, the other TSR bits written 0 are
        // write-1-to-clear flags (left alone) or read-only. Not waited for.
        unsafe { (*pac::CAN::ptr()).tsr().write(|w| w.bits(bits)) };
    }
    fn load(&mut self, frame: &CanFrame) {
        let (Some(id), Some(data)) = (StandardId::new(frame.id), Data::new(frame.payload())) else {
            return;
        };
        // All three mailboxes are empty (the rules call this only then), so
        // bxcan takes the frame at once.
        let _ = self.0.transmit(&Frame::new_data(id, data));
    }
}

impl board::MotorBus for Hw {
    /// One frame per tick to the motor, all on the same id, queued at the
    /// tick's start. The rules (`loadrig_device::drivers::CanTx`): a
    /// controller not on the bus (init or sleep mode: it never saw 11
    /// recessive bits) refuses at once; a frame still in a mailbox a period
    /// later never got out (no motor acknowledging, bus-off, a bus hogged by
    /// higher-priority traffic) and is worth nothing, so its abort is
    /// requested, not waited for, and this frame is refused (`BusBusy`,
    /// counted by the core, which sends a mode frame again); the next tick
    /// finds the mailbox free.
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusBusy> {
        if StandardId::new(frame.id).is_none() || frame.len > 8 {
            return Err(BusBusy);
        }
        self.can_tx
            .transmit(&mut Mailboxes(&mut self.can), frame)
            .map_err(|_| BusBusy)
    }

    fn receive(&mut self) -> Option<CanFrame> {
        loop {
            match self.can.receive() {
                Ok(f) => {
                    // The filter passes standard data frames only; be safe.
                    let (Id::Standard(id), Some(data)) = (f.id(), f.data()) else {
                        continue;
                    };
                    return Some(CanFrame::new(id.as_raw(), data));
                }
                Err(nb::Error::Other(_overrun)) => {
                    self.can_overruns = self.can_overruns.wrapping_add(1);
                    // The FIFO still holds the frames that came first.
                    continue;
                }
                Err(nb::Error::WouldBlock) => return None,
            }
        }
    }
}

impl board::Transducer for Hw {
    /// The mean of the last `ADC_SAMPLES` conversions.
    fn read_code(&mut self) -> u16 {
        let base = ADC_BUF.ptr() as *const u16;
        let mut sum = 0u32;
        for i in 0..ADC_SAMPLES {
            // SAFETY: in bounds; a volatile half-word read of memory the DMA
            // writes half-word by half-word (each read sees a whole sample).
            sum += u32::from(unsafe { core::ptr::read_volatile(base.add(i)) });
        }
        ((sum + ADC_SAMPLES as u32 / 2) / ADC_SAMPLES as u32) as u16
    }
}

impl board::ShaftEncoder for Hw {
    fn read_count(&mut self) -> u16 {
        use stm32f1xx_hal::hal_02::Qei as _;
        self.encoder.count()
    }
}

impl board::Clutch for Hw {
    fn set_duty(&mut self, duty: f32) {
        let max = self.clutch_max;
        // NaN and negatives release the clutch.
        let d = if duty.is_nan() || duty <= 0.0 {
            0
        } else if duty >= 1.0 {
            max
        } else {
            (duty * f32::from(max) + 0.5) as u16
        };
        self.clutch.set_duty(d);
    }
}

impl board::Clock for Hw {
    fn now_us(&mut self) -> u64 {
        self.clock.cycles() / u64::from(SYSCLK_HZ / 1_000_000)
    }
}
