//! Holding `/dev/cpu_dma_latency` to keep CPUs out of deep idle states.
//!
//! The PM QoS request lasts exactly as long as the file stays open, which is how cyclictest
//! holds it; the platform notes measured that a 1 kHz loop only matches cyclictest with it.

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::Path;

/// The PM QoS device.
pub const CPU_DMA_LATENCY_PATH: &str = "/dev/cpu_dma_latency";

/// An open PM QoS request: CPUs keep wake-up latency at or below `target_us` while it lives.
#[derive(Debug)]
pub struct CpuDmaLatency {
    _file: File,
    target_us: i32,
}

impl CpuDmaLatency {
    /// Requests `max_latency_us` (0 = stay in C0, as cyclictest does) on the system device.
    /// `Ok(None)` when the device does not exist (containers, some VMs).
    pub fn request(max_latency_us: i32) -> io::Result<Option<Self>> {
        Self::request_at(Path::new(CPU_DMA_LATENCY_PATH), max_latency_us)
    }

    /// As [`CpuDmaLatency::request`], on another path (for tests).
    pub fn request_at(path: &Path, max_latency_us: i32) -> io::Result<Option<Self>> {
        let mut file = match OpenOptions::new().write(true).open(path) {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e),
        };
        // The kernel takes a binary s32 (a hex string also works; binary is what cyclictest writes).
        file.write_all(&max_latency_us.to_ne_bytes())?;
        Ok(Some(Self { _file: file, target_us: max_latency_us }))
    }

    /// The requested maximum latency (µs).
    pub fn target_us(&self) -> i32 {
        self.target_us
    }
}

/// The system-wide latency target currently in force (µs), read from the device.
pub fn current_cpu_dma_latency_us() -> io::Result<i32> {
    let mut buf = [0u8; 4];
    File::open(CPU_DMA_LATENCY_PATH)?.read_exact(&mut buf)?;
    Ok(i32::from_ne_bytes(buf))
}
