//! USART1 to the host, both directions by DMA.
//!
//! RX: DMA1 channel 5 writes every received byte into a circular buffer; the
//! servo tick reads what arrived since its last visit from the channel's
//! remaining-count register and hands it to `Firmware::uart_receive`; its
//! half- and full-transfer flags tell a ring that was overrun. No
//! interrupt per byte or per frame. The rules are
//! `loadrig_device::drivers` (tested on the host); this file maps them onto
//! the DMA channels.
//!
//! TX: two buffers, ping-pong. The servo tick packs the frames from
//! `Firmware::uart_transmit` into a free buffer and starts DMA1 channel 4 if
//! it is idle; the channel's transfer-complete interrupt starts the other
//! buffer when it is ready, so back-to-back frames leave without a gap.

use core::cell::RefCell;

use cortex_m::interrupt::{self, Mutex};
use loadrig_device::drivers::{RingFlags, RxDma, RxRing, Start, TxFiller, TxHandover};
use loadrig_proto::MAX_FRAME_LEN;
use stm32f1xx_hal::{dma::Event, pac, serial};

use crate::board::DmaBuf;

/// Bytes of the RX ring: 1024 bytes of 10 bits are 11.1 ms of 921 600 baud
/// and 5.1 ms of 2 Mbaud; the tick empties it every 0.5 ms.
pub const RX_LEN: usize = 1024;
/// Bytes of each TX buffer: at least two of the largest frames.
pub const TX_LEN: usize = 256;
const _: () = assert!(TX_LEN >= 2 * MAX_FRAME_LEN);
const _: () = assert!(TX_LEN <= u16::MAX as usize);

static RX_BUF: DmaBuf<[u8; RX_LEN]> = DmaBuf::new([0; RX_LEN]);
static TX_BUF: DmaBuf<[[u8; TX_LEN]; 2]> = DmaBuf::new([[0; TX_LEN]; 2]);

fn usart1_dr() -> u32 {
    // SAFETY: only the register's address is taken.
    unsafe { (*pac::USART1::ptr()).dr().as_ptr() as u32 }
}

/// The receiving side, owned by the servo tick: the ring's rules
/// (`loadrig_device::drivers::RxRing`, host-tested) on DMA1 channel 5.
pub struct UartRx {
    dma: serial::RxDma1,
    /// Its counters (bytes, overruns) are read with the debugger in `APP`.
    ring: RxRing,
}

/// DMA1 channel 5's flags in ISR / IFCR: HTIF5 bit 18, TCIF5 bit 17.
const DMA_CH5_HTIF: u32 = 1 << 18;
const DMA_CH5_TCIF: u32 = 1 << 17;

struct Ch5<'a>(&'a mut serial::RxDma1);

impl RxDma for Ch5<'_> {
    fn remaining(&mut self) -> usize {
        self.0.channel.get_ndtr() as usize
    }
    fn flags(&mut self) -> RingFlags {
        // SAFETY: a read of DMA1's interrupt status register.
        let isr = unsafe { (*pac::DMA1::ptr()).isr().read().bits() };
        RingFlags {
            half: isr & DMA_CH5_HTIF != 0,
            full: isr & DMA_CH5_TCIF != 0,
        }
    }
    fn clear(&mut self, flags: RingFlags) {
        let mut bits = 0;
        if flags.half {
            bits |= DMA_CH5_HTIF;
        }
        if flags.full {
            bits |= DMA_CH5_TCIF;
        }
        // SAFETY: IFCR is write-1-to-clear; only channel 5's flags are
        // written (the TX channel's interrupt clears its own).
        unsafe { (*pac::DMA1::ptr()).ifcr().write(|w| w.bits(bits)) };
    }
}

impl UartRx {
    /// Starts the circular transfer.
    pub fn start(mut dma: serial::RxDma1) -> Self {
        let ch = &mut dma.channel;
        ch.set_peripheral_address(usart1_dr(), false);
        ch.set_memory_address(RX_BUF.ptr() as u32, true);
        ch.set_transfer_length(RX_LEN);
        ch.ch().cr().modify(|_, w| {
            w.mem2mem().clear_bit();
            w.pl().high();
            w.msize().bits8();
            w.psize().bits8();
            w.circ().set_bit();
            w.dir().clear_bit()
        });
        ch.start();
        Self {
            dma,
            ring: RxRing::new(RX_LEN),
        }
    }

    /// Calls `f` with the bytes received since the last call (in at most
    /// two slices when they wrap around the ring).
    pub fn drain(&mut self, mut f: impl FnMut(&[u8])) {
        let base = RX_BUF.ptr() as *const u8;
        self.ring.drain(&mut Ch5(&mut self.dma), |r| {
            // SAFETY: in bounds (the ring's ranges lie within RX_LEN). The
            // DMA has written these bytes and will not come back to them
            // before writing RX_LEN - r.len() more, which takes
            // milliseconds at the link's rate; `f` runs for microseconds.
            f(unsafe { core::slice::from_raw_parts(base.add(r.start), r.len()) });
        });
    }
}

/// The transmitting side, shared by the servo tick (fills) and the DMA
/// interrupt (chains): the handover's rules
/// (`loadrig_device::drivers::TxHandover`, host-tested) on DMA1 channel 4.
pub struct UartTx {
    dma: serial::TxDma1,
    handover: TxHandover,
}

pub static TX: Mutex<RefCell<Option<UartTx>>> = Mutex::new(RefCell::new(None));

impl UartTx {
    pub fn new(mut dma: serial::TxDma1) -> Self {
        let ch = &mut dma.channel;
        ch.set_peripheral_address(usart1_dr(), false);
        ch.ch().cr().modify(|_, w| {
            w.mem2mem().clear_bit();
            w.pl().medium();
            w.msize().bits8();
            w.psize().bits8();
            w.circ().clear_bit();
            w.dir().set_bit();
            w.teie().set_bit()
        });
        ch.listen(Event::TransferComplete);
        Self {
            dma,
            handover: TxHandover::new(),
        }
    }

    fn start(&mut self, s: Start) {
        let ch = &mut self.dma.channel;
        // EN must be clear to reprogram the channel; stop() also clears
        // the channel's flags.
        ch.stop();
        // SAFETY: only the address of buffer i is taken.
        let ptr = unsafe { (*TX_BUF.ptr())[s.buffer].as_ptr() };
        ch.set_memory_address(ptr as u32, true);
        ch.set_transfer_length(usize::from(s.len));
        ch.start();
    }

    /// The DMA channel's interrupt: the buffer is out, send the next one.
    pub fn on_dma_interrupt(&mut self) {
        let isr = self.dma.channel.isr();
        if !(isr.tcif(3).bit_is_set() || isr.teif(3).bit_is_set()) {
            return;
        }
        self.dma.channel.stop();
        if let Some(s) = self.handover.sent() {
            self.start(s);
        }
    }
}

/// What the tick keeps between visits: a frame taken from the core that
/// did not fit the buffer being filled.
pub struct TxPump {
    filler: TxFiller<MAX_FRAME_LEN>,
}

impl TxPump {
    pub const fn new() -> Self {
        Self {
            filler: TxFiller::new(),
        }
    }

    /// Moves frames from `next_frame` (the core's `uart_transmit`) into a
    /// free TX buffer, if there is one, and gets it sent.
    pub fn pump(&mut self, next_frame: impl FnMut(&mut [u8; MAX_FRAME_LEN]) -> Option<usize>) {
        let Some(i) = interrupt::free(|cs| {
            TX.borrow(cs)
                .borrow()
                .as_ref()
                .and_then(|t| t.handover.free())
        }) else {
            return;
        };
        // SAFETY: buffer i is free: the DMA does not read it and the DMA
        // interrupt does not touch it until the handover has it as filled
        // (below), and only this (servo tick) context fills buffers.
        let buf = unsafe { &mut (*TX_BUF.ptr())[i] };
        let n = self.filler.fill(buf, next_frame);
        if n == 0 {
            return;
        }
        interrupt::free(|cs| {
            if let Some(tx) = TX.borrow(cs).borrow_mut().as_mut()
                && let Some(s) = tx.handover.filled(i, n as u16)
            {
                tx.start(s);
            }
        });
    }
}
