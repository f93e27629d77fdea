//! Keeping the loop free of page faults: lock all memory, touch the stack in advance.

use std::hint::black_box;

use nix::sys::mman::{mlockall, munlockall, MlockAllFlags};

use super::diag::{diagnose_mlock, RtEnv, RtError};

/// Page size assumed for prefaulting (x86-64 and aarch64 base pages are 4 KiB or larger;
/// touching every 4 KiB covers larger pages too).
const PAGE: usize = 4096;

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`: pages mapped now and later stay resident, so the
/// loop does not take major faults. Heap pages are locked once touched. Process-wide.
pub fn lock_memory() -> Result<(), RtError> {
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
        .map_err(|e| diagnose_mlock(e as i32, &RtEnv::probe()))
}

/// Undoes [`lock_memory`].
pub fn unlock_memory() -> Result<(), RtError> {
    munlockall().map_err(|e| RtError::Os { op: "munlockall", errno: e as i32 })
}

/// Locked memory of this process in KiB (`VmLck` in /proc/self/status), if readable.
pub fn locked_memory_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find_map(|l| l.strip_prefix("VmLck:"))?;
    line.trim().trim_end_matches("kB").trim().parse().ok()
}

/// Touches `bytes` of the calling thread's stack below the current frame so that, with memory
/// locked, the loop never faults on stack growth. Call on the loop thread before the loop,
/// with less than that thread's stack size (main: 8 MiB, spawned threads: 2 MiB by default).
pub fn prefault_stack(bytes: usize) {
    touch_stack(bytes.div_ceil(PAGE));
}

/// One 4 KiB frame per page, recursively: each frame's buffer lives on a new stack page.
#[inline(never)]
fn touch_stack(pages: usize) {
    if pages == 0 {
        return;
    }
    let mut page = [0u8; PAGE];
    // Write every 64th byte (one per cache line) so the whole page is committed; black_box
    // makes the compiler keep the buffer and the writes.
    for i in (0..PAGE).step_by(64) {
        page[i] = i as u8;
    }
    black_box(&mut page);
    touch_stack(pages - 1);
    // Using the buffer after the call keeps this frame alive (no tail call reusing it).
    black_box(&page);
}

#[cfg(test)]
mod tests {
    #[test]
    fn prefault_large_stack_does_not_overflow() {
        // 1 MiB on a 2 MiB thread stack: must complete, proving the frames fit (no overflow).
        std::thread::Builder::new()
            .stack_size(2 << 20)
            .spawn(|| super::prefault_stack(1 << 20))
            .unwrap()
            .join()
            .unwrap();
    }
}
