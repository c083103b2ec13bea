//! USART1 to the host, both directions by DMA.
//!
//! RX: DMA1 channel 5 writes every received byte into a circular buffer; the
//! servo tick reads what arrived since its last visit from the channel's
//! remaining-count register and hands it to `Firmware::uart_receive`. No
//! interrupt per byte or per frame.
//!
//! TX: two buffers, ping-pong. The servo tick packs the frames from
//! `Firmware::uart_transmit` into a free buffer and starts DMA1 channel 4 if
//! it is idle; the channel's transfer-complete interrupt starts the other
//! buffer when it is ready, so back-to-back frames leave without a gap.

use core::cell::RefCell;

use cortex_m::interrupt::{self, Mutex};
use loadrig_proto::MAX_FRAME_LEN;
use stm32f1xx_hal::{dma::Event, pac, serial};

use crate::board::DmaBuf;

/// Bytes of the RX ring: 2.2 ms of 2 Mbaud, 5.5 ms of 921 600 baud; the
/// tick empties it every 0.5 ms.
pub const RX_LEN: usize = 1024;
/// Bytes of each TX buffer: at least two of the largest frames.
pub const TX_LEN: usize = 256;
const _: () = assert!(TX_LEN >= 2 * MAX_FRAME_LEN);

static RX_BUF: DmaBuf<[u8; RX_LEN]> = DmaBuf::new([0; RX_LEN]);
static TX_BUF: DmaBuf<[[u8; TX_LEN]; 2]> = DmaBuf::new([[0; TX_LEN]; 2]);

fn usart1_dr() -> u32 {
    // SAFETY: only the register's address is taken.
    unsafe { (*pac::USART1::ptr()).dr().as_ptr() as u32 }
}

/// The receiving side, owned by the servo tick.
pub struct UartRx {
    dma: serial::RxDma1,
    /// Next index of `RX_BUF` to hand over.
    read: usize,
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
        Self { dma, read: 0 }
    }

    /// Calls `f` with the bytes received since the last call (in at most
    /// two slices when they wrap around the ring).
    pub fn drain(&mut self, mut f: impl FnMut(&[u8])) {
        let remaining = self.dma.channel.get_ndtr() as usize;
        // NDTR counts down from RX_LEN and reloads on wrapping.
        let write = (RX_LEN - remaining.min(RX_LEN)) % RX_LEN;
        let base = RX_BUF.ptr() as *const u8;
        let mut chunk = |from: usize, to: usize| {
            if to > from {
                // SAFETY: in bounds. The DMA has written these bytes and will
                // not come back to them before writing RX_LEN - (to - from)
                // more, which takes milliseconds at the link's rate; `f`
                // runs for microseconds.
                f(unsafe { core::slice::from_raw_parts(base.add(from), to - from) });
            }
        };
        if write >= self.read {
            chunk(self.read, write);
        } else {
            chunk(self.read, RX_LEN);
            chunk(0, write);
        }
        self.read = write;
    }
}

/// The transmitting side, shared by the servo tick (fills) and the DMA
/// interrupt (chains).
pub struct UartTx {
    dma: serial::TxDma1,
    /// Bytes waiting in each buffer; 0 = free (or being filled by the tick).
    len: [u16; 2],
    /// The buffer the DMA reads.
    sending: Option<usize>,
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
            len: [0; 2],
            sending: None,
        }
    }

    fn start(&mut self, i: usize) {
        let ch = &mut self.dma.channel;
        // EN must be clear to reprogram the channel; stop() also clears
        // the channel's flags.
        ch.stop();
        // SAFETY: only the address of buffer i is taken.
        let ptr = unsafe { (*TX_BUF.ptr())[i].as_ptr() };
        ch.set_memory_address(ptr as u32, true);
        ch.set_transfer_length(usize::from(self.len[i]));
        ch.start();
        self.sending = Some(i);
    }

    /// A buffer neither sent nor waiting to be.
    fn free(&self) -> Option<usize> {
        (0..2).find(|&i| self.len[i] == 0 && self.sending != Some(i))
    }

    /// The DMA channel's interrupt: the buffer is out, send the next one.
    pub fn on_dma_interrupt(&mut self) {
        let isr = self.dma.channel.isr();
        if !(isr.tcif(3).bit_is_set() || isr.teif(3).bit_is_set()) {
            return;
        }
        self.dma.channel.stop();
        if let Some(done) = self.sending.take() {
            self.len[done] = 0;
            let next = 1 - done;
            if self.len[next] > 0 {
                self.start(next);
            }
        }
    }
}

/// What the tick keeps between visits: a frame taken from the core that
/// did not fit the buffer being filled.
pub struct TxFiller {
    carry: [u8; MAX_FRAME_LEN],
    carry_len: usize,
}

impl TxFiller {
    pub const fn new() -> Self {
        Self {
            carry: [0; MAX_FRAME_LEN],
            carry_len: 0,
        }
    }

    /// Moves frames from `next_frame` (the core's `uart_transmit`) into a
    /// free TX buffer, if there is one, and gets it sent.
    pub fn pump(&mut self, mut next_frame: impl FnMut(&mut [u8; MAX_FRAME_LEN]) -> Option<usize>) {
        let Some(i) = interrupt::free(|cs| TX.borrow(cs).borrow().as_ref().and_then(UartTx::free))
        else {
            return;
        };
        // SAFETY: buffer i is free: the DMA does not read it and the DMA
        // interrupt does not touch it until `len[i]` is set below, and only
        // this (servo tick) context fills buffers.
        let buf = unsafe { &mut (*TX_BUF.ptr())[i] };
        let mut n = 0;
        if self.carry_len > 0 {
            buf[..self.carry_len].copy_from_slice(&self.carry[..self.carry_len]);
            n = self.carry_len;
            self.carry_len = 0;
        }
        while let Some(len) = next_frame(&mut self.carry) {
            if n + len > TX_LEN {
                // Keep it for the next buffer.
                self.carry_len = len;
                break;
            }
            buf[n..n + len].copy_from_slice(&self.carry[..len]);
            n += len;
        }
        if n == 0 {
            return;
        }
        interrupt::free(|cs| {
            if let Some(tx) = TX.borrow(cs).borrow_mut().as_mut() {
                tx.len[i] = n as u16;
                if tx.sending.is_none() {
                    tx.start(i);
                }
            }
        });
    }
}
