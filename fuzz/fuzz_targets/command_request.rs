//! A command request as it arrives over iceoryx2 (any bytes: version, kind, source, argument,
//! text length, deadline, text) through the command server's decoder: kind, TOML text, gains
//! overlay and bounds, reference. (The sampled-loop margin check of new PPC gains, 60 ms a
//! call, is left out: `Translator::decode`.)
#![no_main]

use std::sync::OnceLock;

use ehsd::cycle::translate::Translator;
use ehsd::config::AxisConfig;
use ehsd::telemetry::command::{CommandRequest, TEXT_LEN};
use libfuzzer_sys::fuzz_target;

fn translator() -> &'static Translator {
    static T: OnceLock<Translator> = OnceLock::new();
    T.get_or_init(|| Translator::new(&AxisConfig::default()))
}

fn u32_at(d: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    for (k, x) in b.iter_mut().enumerate() {
        *x = d.get(at + k).copied().unwrap_or(0);
    }
    u32::from_le_bytes(b)
}

fuzz_target!(|data: &[u8]| {
    let mut req = CommandRequest::new(ehsd::telemetry::CommandKind::Status, 0);
    req.version = u32_at(data, 0);
    req.kind = u32_at(data, 4);
    req.source = u32_at(data, 8);
    req.arg_u32 = u32_at(data, 12);
    req.text_len = u32_at(data, 16);
    req.deadline_ns = u64::from(u32_at(data, 20)) << 32 | u64::from(u32_at(data, 24));
    let text = data.get(28..).unwrap_or(&[]);
    let n = text.len().min(TEXT_LEN);
    req.text[..n].copy_from_slice(&text[..n]);
    let _ = req.text();
    let _ = translator().decode(&req);
});
