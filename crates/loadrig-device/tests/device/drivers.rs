//! The firmware's peripheral rules (`loadrig_device::drivers`) against
//! models of the STM32F103's peripherals: bxCAN's transmit mailboxes, the
//! USART's receive DMA ring and the ping-pong transmit DMA; and the mode
//! frames through `Firmware` on a board whose bus refuses them.

use crate::common;

use common::{config, motor_config};
use loadrig_device::drivers::{
    CanTx, CanTxRegs, ControllerStatus, RingFlags, RxDma, RxRing, TxFiller, TxHandover, TxRefused,
};
use loadrig_device::mit::{self, Limits};
use loadrig_device::{
    BoardConfig, BusBusy, CanFrame, Clock, Clutch, Firmware, MotorBus, ShaftEncoder, Transducer,
    TransducerCalibration,
};
use loadrig_proto::{HostFrame, HostMsg, PROTOCOL_VERSION, encode_frame_vec};

/// xorshift64, for varied sizes and interleavings.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

// ------------------------------------------------------------------ bxCAN

/// bxCAN's transmit side as the rules see it: three mailboxes, a bus that
/// may or may not acknowledge, bus-off, init mode. `bus_run` is what
/// happens on the wire between two ticks.
#[derive(Default)]
struct ModelCan {
    mailboxes: [Option<CanFrame>; 3],
    abort_requested: u8,
    status: ControllerStatus,
    /// Some node acknowledges frames.
    acked: bool,
    delivered: Vec<CanFrame>,
    /// Register accesses during the last `transmit`.
    accesses: u32,
}

impl ModelCan {
    /// One servo period on the bus: an acknowledged frame leaves; an abort
    /// completes once the frame's attempt ends (never in init mode, where
    /// the controller does nothing).
    fn bus_run(&mut self) {
        if self.status.offline {
            return;
        }
        for i in 0..3 {
            if self.abort_requested & (1 << i) != 0 {
                self.mailboxes[i] = None;
            }
        }
        self.abort_requested = 0;
        if self.acked && !self.status.bus_off {
            for mb in &mut self.mailboxes {
                if let Some(f) = mb.take() {
                    self.delivered.push(f);
                }
            }
        }
    }
}

impl CanTxRegs for ModelCan {
    fn status(&mut self) -> ControllerStatus {
        self.accesses += 1;
        self.status
    }
    fn pending(&mut self) -> u8 {
        self.accesses += 1;
        (0..3).fold(0, |m, i| m | (u8::from(self.mailboxes[i].is_some()) << i))
    }
    fn request_abort(&mut self, mask: u8) {
        self.accesses += 1;
        self.abort_requested |= mask;
    }
    fn load(&mut self, frame: &CanFrame) {
        self.accesses += 1;
        let free = self
            .mailboxes
            .iter()
            .position(Option::is_none)
            .expect("load is called only with a free mailbox");
        self.mailboxes[free] = Some(*frame);
    }
}

fn command(k: u8) -> CanFrame {
    CanFrame::new(1, &[k; 8])
}

#[test]
fn on_a_bus_that_never_acknowledges_no_call_waits_and_no_stale_frame_gets_out() {
    let mut can = ModelCan::default();
    let mut tx = CanTx::new();
    let mut results = Vec::new();
    for k in 0..20 {
        can.accesses = 0;
        results.push(tx.transmit(&mut can, &command(k)));
        assert!(can.accesses <= 4, "a bounded number of register accesses");
        can.bus_run();
    }
    // Every other tick: queued, then found stale, aborted and refused.
    for (k, r) in results.iter().enumerate() {
        let expected = if k % 2 == 0 {
            Ok(())
        } else {
            Err(TxRefused::Stale)
        };
        assert_eq!(*r, expected, "tick {k}");
    }
    assert!(can.delivered.is_empty());
    assert_eq!(tx.stats().aborts_requested, 10);
    // The motor comes back: the next frame out is this tick's, never an
    // older one left in a mailbox.
    can.acked = true;
    let r = tx.transmit(&mut can, &command(20));
    can.bus_run();
    if r.is_err() {
        tx.transmit(&mut can, &command(21)).expect("mailboxes free");
        can.bus_run();
    }
    assert_eq!(can.delivered.len(), 1);
    assert!(can.delivered[0].data[0] >= 20, "{:?}", can.delivered);
}

#[test]
fn a_controller_that_never_joined_the_bus_is_not_waited_for() {
    // Init mode (the bus held dominant since boot): the abort of a
    // mailbox would never complete, so none is requested.
    let mut can = ModelCan {
        status: ControllerStatus {
            offline: true,
            bus_off: false,
        },
        ..ModelCan::default()
    };
    can.mailboxes[0] = Some(command(0));
    let mut tx = CanTx::new();
    for k in 0..5 {
        can.accesses = 0;
        assert_eq!(tx.transmit(&mut can, &command(k)), Err(TxRefused::Offline));
        assert_eq!(can.accesses, 1, "one read of MSR");
        can.bus_run();
    }
    assert_eq!(can.abort_requested, 0);
    assert_eq!(tx.stats().offline, 5);
}

#[test]
fn a_bus_off_controller_refuses_and_drops_what_it_holds_until_it_recovers() {
    let mut can = ModelCan {
        acked: true,
        ..ModelCan::default()
    };
    let mut tx = CanTx::new();
    can.mailboxes[0] = Some(command(0));
    can.status.bus_off = true;
    assert_eq!(tx.transmit(&mut can, &command(1)), Err(TxRefused::BusOff));
    assert_eq!(
        can.abort_requested, 0b001,
        "the stale frame's abort requested"
    );
    can.bus_run();
    assert_eq!(tx.transmit(&mut can, &command(2)), Err(TxRefused::BusOff));
    can.bus_run();
    can.status.bus_off = false;
    tx.transmit(&mut can, &command(3)).expect("recovered");
    can.bus_run();
    assert_eq!(can.delivered, vec![command(3)]);
}

#[test]
fn full_mailboxes_are_all_aborted_at_once() {
    let mut can = ModelCan::default();
    for (i, mb) in can.mailboxes.iter_mut().enumerate() {
        *mb = Some(command(i as u8));
    }
    let mut tx = CanTx::new();
    assert_eq!(tx.transmit(&mut can, &command(9)), Err(TxRefused::Stale));
    assert_eq!(can.abort_requested, 0b111);
    can.bus_run();
    tx.transmit(&mut can, &command(10))
        .expect("free after the aborts");
    assert_eq!(tx.stats().aborts_requested, 3);
}

// ---------------------------------------------------------------- RX ring

/// The USART's receive DMA in circular mode over a ring of `buf.len()`
/// bytes, with its half- and full-transfer flags. `race` bytes arrive
/// between the reader's read of NDTR and its read of the flags.
struct ModelRxDma {
    buf: Vec<u8>,
    write: usize,
    flags: RingFlags,
    race: Vec<u8>,
}

impl ModelRxDma {
    fn new(len: usize) -> Self {
        Self {
            buf: vec![0; len],
            write: 0,
            flags: RingFlags::default(),
            race: Vec::new(),
        }
    }
    fn feed(&mut self, bytes: &[u8]) {
        let len = self.buf.len();
        for &b in bytes {
            self.buf[self.write] = b;
            self.write = (self.write + 1) % len;
            if self.write == len / 2 {
                self.flags.half = true;
            }
            if self.write == 0 {
                self.flags.full = true;
            }
        }
    }
}

impl RxDma for ModelRxDma {
    fn remaining(&mut self) -> usize {
        self.buf.len() - self.write
    }
    fn flags(&mut self) -> RingFlags {
        let race = std::mem::take(&mut self.race);
        self.feed(&race);
        self.flags
    }
    fn clear(&mut self, flags: RingFlags) {
        self.flags.half &= !flags.half;
        self.flags.full &= !flags.full;
    }
}

fn drain(ring: &mut RxRing, dma: &mut ModelRxDma, out: &mut Vec<u8>) {
    let mut ranges = Vec::new();
    ring.drain(dma, |r| ranges.push(r));
    for r in ranges {
        out.extend_from_slice(&dma.buf[r]);
    }
}

const RING: usize = 1024;

#[test]
fn a_ring_drained_within_half_its_length_hands_over_every_byte_in_order() {
    let mut rng = Rng(7);
    let mut ring = RxRing::new(RING);
    let mut dma = ModelRxDma::new(RING);
    let (mut sent, mut got) = (Vec::new(), Vec::new());
    for _ in 0..5_000 {
        let n = rng.below(RING as u64 / 2 - 8) as usize;
        let chunk: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
        dma.feed(&chunk);
        sent.extend_from_slice(&chunk);
        // Now and then a few bytes land between the reads of NDTR and the
        // flags, right across the middle or the end of the ring.
        if rng.below(4) == 0 {
            dma.race = (0..rng.below(4)).map(|_| rng.next() as u8).collect();
            sent.extend_from_slice(&dma.race);
        }
        drain(&mut ring, &mut dma, &mut got);
    }
    drain(&mut ring, &mut dma, &mut got);
    assert_eq!(ring.stats().overruns, 0);
    assert_eq!(got.len(), sent.len());
    assert!(got == sent, "bytes differ");
}

#[test]
fn a_ring_fed_faster_than_it_is_drained_is_reported_overrun_and_resumes() {
    for overfill in [RING, RING + 1, RING + RING / 2, 3 * RING + 17] {
        let mut ring = RxRing::new(RING);
        let mut dma = ModelRxDma::new(RING);
        let mut got = Vec::new();
        dma.feed(&[1; 100]);
        drain(&mut ring, &mut dma, &mut got);
        assert_eq!(got.len(), 100);
        // A stalled reader: more than a lap arrives.
        dma.feed(&vec![2; overfill]);
        got.clear();
        drain(&mut ring, &mut dma, &mut got);
        assert_eq!(ring.stats().overruns, 1, "lap of {overfill} bytes");
        assert!(got.is_empty(), "overwritten bytes are not handed over");
        // Regular draining again: everything from now on arrives.
        for k in 0..10u8 {
            dma.feed(&[k; 300]);
            drain(&mut ring, &mut dma, &mut got);
        }
        assert_eq!(got.len(), 3000);
        assert_eq!(ring.stats().overruns, 1);
    }
}

// ---------------------------------------------------------------- TX DMA

#[test]
fn ping_pong_buffers_send_every_frame_once_in_order_whatever_the_interleaving() {
    const TX_LEN: usize = 64;
    const MAX_FRAME: usize = 24;
    let mut rng = Rng(11);
    let mut handover = TxHandover::new();
    let mut filler = TxFiller::<MAX_FRAME>::new();
    let mut bufs = [[0u8; TX_LEN]; 2];
    let mut dma: Option<(usize, usize)> = None;
    let mut wire = Vec::new();
    let mut produced = Vec::new();
    let mut next_byte = 0u8;
    let mut queue: std::collections::VecDeque<Vec<u8>> = Default::default();
    for _ in 0..20_000 {
        // The core queues frames now and then.
        for _ in 0..rng.below(3) {
            let len = 1 + rng.below(MAX_FRAME as u64) as usize;
            let f: Vec<u8> = (0..len)
                .map(|_| {
                    next_byte = next_byte.wrapping_add(1);
                    next_byte
                })
                .collect();
            produced.extend_from_slice(&f);
            queue.push_back(f);
        }
        if rng.below(2) == 0 {
            // A tick: fill the free buffer, hand it over.
            if let Some(i) = handover.free() {
                assert_ne!(
                    Some(i),
                    dma.map(|d| d.0),
                    "never fill the buffer being sent"
                );
                let n = filler.fill(&mut bufs[i], |scratch| {
                    let f = queue.pop_front()?;
                    scratch[..f.len()].copy_from_slice(&f);
                    Some(f.len())
                });
                if n > 0
                    && let Some(s) = handover.filled(i, n as u16)
                {
                    assert!(dma.is_none(), "started only when idle");
                    dma = Some((s.buffer, usize::from(s.len)));
                }
            }
        } else if let Some((i, n)) = dma.take() {
            // The DMA's transfer-complete interrupt.
            wire.extend_from_slice(&bufs[i][..n]);
            if let Some(s) = handover.sent() {
                dma = Some((s.buffer, usize::from(s.len)));
            }
        }
    }
    // Let everything out.
    for _ in 0..10_000 {
        if let Some((i, n)) = dma.take() {
            wire.extend_from_slice(&bufs[i][..n]);
            if let Some(s) = handover.sent() {
                dma = Some((s.buffer, usize::from(s.len)));
            }
        } else if let Some(i) = handover.free() {
            let n = filler.fill(&mut bufs[i], |scratch| {
                let f = queue.pop_front()?;
                scratch[..f.len()].copy_from_slice(&f);
                Some(f.len())
            });
            if n == 0 {
                break;
            }
            if let Some(s) = handover.filled(i, n as u16) {
                dma = Some((s.buffer, usize::from(s.len)));
            }
        }
    }
    assert!(!filler.carrying());
    assert_eq!(wire.len(), produced.len());
    assert!(wire == produced, "bytes lost, doubled or reordered");
}

// ------------------------------------------------- mode frames, bus refusing

/// A board whose bus refuses the next `refuse` frames and whose motor
/// answers every frame it receives (on the next tick, as the real exchange
/// within a period does).
struct RefusingBoard {
    refuse: u32,
    now_us: u64,
    in_flight: Option<CanFrame>,
    reply: Option<CanFrame>,
    sent: Vec<CanFrame>,
    driver_in_motor_mode: bool,
}

impl RefusingBoard {
    fn bus_period(&mut self) {
        if let Some(f) = self.in_flight.take() {
            if f.payload() == mit::ENTER_MOTOR_MODE {
                self.driver_in_motor_mode = true;
            } else if f.payload() == mit::EXIT_MOTOR_MODE {
                self.driver_in_motor_mode = false;
            }
            let r = mit::Reply {
                motor_id: 1,
                position_rad: 0.0,
                velocity_rad_s: 0.0,
                torque_nm: 0.0,
            };
            self.reply = Some(CanFrame::new(0, &mit::pack_reply(&r, &Limits::ht04(18.0))));
        }
        self.now_us += 500;
    }
}

impl MotorBus for RefusingBoard {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusBusy> {
        if self.refuse > 0 {
            self.refuse -= 1;
            return Err(BusBusy);
        }
        self.sent.push(*frame);
        self.in_flight = Some(*frame);
        Ok(())
    }
    fn receive(&mut self) -> Option<CanFrame> {
        self.reply.take()
    }
}
impl Transducer for RefusingBoard {
    fn read_code(&mut self) -> u16 {
        2048
    }
}
impl ShaftEncoder for RefusingBoard {
    fn read_count(&mut self) -> u16 {
        0
    }
}
impl Clutch for RefusingBoard {
    fn set_duty(&mut self, _duty: f32) {}
}
impl Clock for RefusingBoard {
    fn now_us(&mut self) -> u64 {
        self.now_us
    }
}

#[test]
fn an_enter_frame_the_bus_refuses_is_sent_again_and_motor_mode_waits_for_its_reply() {
    let board_cfg = BoardConfig {
        motor: motor_config(),
        transducer: TransducerCalibration::full_scale(20.0, 12),
        encoder_counts_per_rev: 4096,
        encoder_inverted: false,
    };
    let mut fw = Firmware::new(config(), board_cfg).expect("valid");
    let mut board = RefusingBoard {
        refuse: 0,
        now_us: 0,
        in_flight: None,
        reply: None,
        sent: Vec::new(),
        driver_in_motor_mode: false,
    };
    let mut seq = 0;
    let mut host = |fw: &mut Firmware, now_us: u64, msg: HostMsg| {
        seq += 1;
        let b = encode_frame_vec(&HostFrame { seq, msg }).expect("fits");
        fw.uart_receive(now_us, &b);
    };
    for _ in 0..10 {
        fw.servo_tick(&mut board);
        board.bus_period();
    }
    host(
        &mut fw,
        board.now_us,
        HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        },
    );
    host(&mut fw, board.now_us, HostMsg::Enable);
    fw.servo_tick(&mut board); // computes the enter frame
    board.bus_period();
    board.refuse = 1; // the bus refuses it at the next tick's start
    board.sent.clear();
    for _ in 0..3 {
        fw.servo_tick(&mut board);
        board.bus_period();
        assert!(!fw.device().motor_mode(), "not confirmed while refused");
    }
    for _ in 0..4 {
        fw.servo_tick(&mut board);
        board.bus_period();
    }
    assert!(board.driver_in_motor_mode);
    assert!(fw.device().motor_mode());
    let enters = board
        .sent
        .iter()
        .filter(|f| f.payload() == mit::ENTER_MOTOR_MODE)
        .count();
    assert_eq!(
        enters, 1,
        "sent again once, and only once it was answered no more"
    );
    assert_eq!(fw.stats().bus_busy, 1);
    assert_eq!(fw.device().stats().mode_frame_repeats, 1);
}
