//! Both decoders fed random and mutated frames (`tests/fuzzing/mod.rs`):
//! no panic, no corrupted frame accepted, resync within one frame.
//!
//! 10^5 frames per decoder by default; the long run:
//! `LOADRIG_FUZZ_FRAMES=10000000 cargo test --release -p loadrig-proto --features std --test proto fuzz_decoders -- --nocapture`

use crate::fuzzing;

use fuzzing::{FuzzMessage, Fuzzer, KINDS, NoObserver, frames_from_env, seed_from_env};
use loadrig_proto::{DeviceMsg, HostFrame};

fn fuzz<M: FuzzMessage>(seed: u64) {
    let n = frames_from_env();
    let mut f = Fuzzer::<M>::new(seed_from_env(seed));
    f.run(n, &mut NoObserver);
    eprintln!("{}", f.report());
    f.assert_clean();
    if n >= 10_000 {
        for k in KINDS {
            assert!(f.kinds[k.index()].cases > 0, "no {k:?} case generated");
        }
    }
}

#[test]
fn the_device_side_decoder_survives_random_and_mutated_frames() {
    fuzz::<HostFrame>(0x10AD_0001);
}

#[test]
fn the_host_side_decoder_survives_random_and_mutated_frames() {
    fuzz::<DeviceMsg>(0x10AD_0002);
}
