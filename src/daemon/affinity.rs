//! Keeping the daemon's SCHED_OTHER helper threads (telemetry publisher `ehsd-pub`, command
//! server `ehsd-cmd`) off the loop's CPUs (`rt.cpus`), so the only thread of ours that runs
//! there is the loop. On a non-preemptible kernel a helper inside a system call on the loop's
//! CPU delays the loop's wake-up until it leaves the kernel; its timer wake-ups (every 0.5 ms
//! and 2 ms) also land on that CPU. See docs/BENCHMARKS.md, "Wake-up latency".

use crate::rt::{current_affinity, set_affinity, RtConfig};

/// The CPUs a helper thread should run on: the calling thread's CPUs minus `rt.cpus`.
/// `None` when there is nothing to do (`rt.cpus` empty, the knob off, or no CPU would remain).
pub fn helper_cpus(rt: &RtConfig, allowed: &[usize]) -> Option<Vec<usize>> {
    if !rt.helpers_off_rt_cpus || rt.cpus.is_empty() {
        return None;
    }
    let rest: Vec<usize> = allowed.iter().copied().filter(|c| !rt.cpus.contains(c)).collect();
    (!rest.is_empty() && rest.len() < allowed.len()).then_some(rest)
}

/// Call first thing on a helper thread: pins it per [`helper_cpus`]. Failure only warns (the
/// helper still works, only less isolated from the loop).
pub fn pin_helper_thread(rt: &RtConfig, name: &str) {
    let Ok(allowed) = current_affinity() else {
        return;
    };
    let Some(cpus) = helper_cpus(rt, &allowed) else {
        return;
    };
    match set_affinity(&cpus) {
        Ok(got) => tracing::debug!("{name}: pinned to CPUs {got:?}, off the loop's {:?}", rt.cpus),
        Err(e) => tracing::warn!("{name}: cannot keep off the loop's CPUs {:?}: {e}", rt.cpus),
    }
}

#[cfg(test)]
mod tests {
    use super::helper_cpus;
    use crate::rt::RtConfig;

    fn rt(cpus: &[usize], on: bool) -> RtConfig {
        RtConfig { cpus: cpus.to_vec(), helpers_off_rt_cpus: on, ..RtConfig::default() }
    }

    #[test]
    fn helpers_take_the_cpus_the_loop_does_not() {
        assert_eq!(helper_cpus(&rt(&[1], true), &[0, 1]), Some(vec![0]));
        assert_eq!(helper_cpus(&rt(&[2, 3], true), &[0, 1, 2, 3]), Some(vec![0, 1]));
        // Nothing to do: no loop CPUs, knob off, loop CPU not ours anyway, or none would remain.
        assert_eq!(helper_cpus(&rt(&[], true), &[0, 1]), None);
        assert_eq!(helper_cpus(&rt(&[1], false), &[0, 1]), None);
        assert_eq!(helper_cpus(&rt(&[5], true), &[0, 1]), None);
        assert_eq!(helper_cpus(&rt(&[0], true), &[0]), None);
    }
}
