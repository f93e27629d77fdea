//! The CAN receive path: a sequence of raw frames (13 bytes each: id u32 LE, dlc, 8 data
//! bytes) through the stateful validator (envelope, CRC, alive counters) as the daemon runs
//! it, and each payload decoded directly as the kind its id names (past the CRC, which random
//! frames seldom pass).
#![no_main]

use ehsd::can::codec::{Codec, RawFrame};
use ehsd::can::RxValidator;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let codec = Codec::default();
    let mut rx = RxValidator::new(codec);
    for chunk in data.chunks_exact(13) {
        let id = u32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(&chunk[5..13]);
        let f = RawFrame::new(id, chunk[4], bytes);
        let _ = rx.accept(&f);
        let _ = codec.decode(&f);
        if let Some(kind) = codec.kind_of(id) {
            let _ = codec.decode_payload(kind, &f);
            let _ = Codec::counter_of(kind, &f);
        }
    }
});
