//! The status and command types have no implicit holes (explicit padding only), so other
//! languages can mirror them byte for byte.

use core::mem::{align_of, size_of};
use ehsd::telemetry::{
    status::HistStats, CommandRequest, CommandResponse, StatusSample, SupervisorHeartbeat,
};

#[test]
fn fixed_sizes() {
    assert_eq!(size_of::<HistStats>(), 5 * 8 + 32 * 8);
    assert_eq!(size_of::<StatusSample>(), 24 * 8 + 7 * 8 + 2 * size_of::<HistStats>() + 24);
    assert_eq!(size_of::<SupervisorHeartbeat>(), 3 * 8 + 3 * 4 + 4);
    assert_eq!(size_of::<CommandRequest>(), 24 + 8 + 2048);
    assert_eq!(size_of::<CommandResponse>(), 8 + 4 * 3 + 2 + 3 + 7 + 256);
    for a in [align_of::<StatusSample>(), align_of::<CommandResponse>()] {
        assert_eq!(a, 8);
    }
    assert_eq!(align_of::<CommandRequest>(), 8);
}
