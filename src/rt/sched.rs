//! Scheduling policy and CPU affinity of the calling thread.

use nix::sched::{sched_getaffinity, sched_setaffinity, CpuSet};
use nix::unistd::Pid;
use serde::{Deserialize, Serialize};
use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, thread_schedule_policy_param,
    Error as TpError, NormalThreadSchedulePolicy as Normal,
    RealtimeThreadSchedulePolicy as Realtime, ThreadPriority, ThreadPriorityValue,
    ThreadSchedulePolicy,
};

use super::diag::{diagnose_sched, RtEnv, RtError};

/// Linux scheduling policy of a thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SchedPolicy {
    Other,
    Batch,
    Idle,
    Fifo,
    RoundRobin,
    Deadline,
}

impl From<ThreadSchedulePolicy> for SchedPolicy {
    fn from(p: ThreadSchedulePolicy) -> Self {
        match p {
            ThreadSchedulePolicy::Normal(Normal::Other) => Self::Other,
            ThreadSchedulePolicy::Normal(Normal::Batch) => Self::Batch,
            ThreadSchedulePolicy::Normal(Normal::Idle) => Self::Idle,
            ThreadSchedulePolicy::Realtime(Realtime::Fifo) => Self::Fifo,
            ThreadSchedulePolicy::Realtime(Realtime::RoundRobin) => Self::RoundRobin,
            ThreadSchedulePolicy::Realtime(Realtime::Deadline) => Self::Deadline,
        }
    }
}

/// Policy and static priority of a thread, as the kernel reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SchedState {
    pub policy: SchedPolicy,
    /// sched_priority: 1..=99 for FIFO/RR, 0 for the normal policies.
    pub priority: i32,
}

/// The calling thread's policy and priority (pthread_getschedparam).
pub fn current_sched() -> Result<SchedState, RtError> {
    let (policy, params) = thread_schedule_policy_param(thread_native_id())
        .map_err(|e| tp_os("pthread_getschedparam", e))?;
    Ok(SchedState { policy: policy.into(), priority: params.sched_priority })
}

fn tp_os(op: &'static str, e: TpError) -> RtError {
    match e {
        TpError::OS(errno) => RtError::Os { op, errno },
        _ => RtError::Os { op, errno: libc::EINVAL },
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority` (1..=99) and reads the policy back.
///
/// Uses `set_thread_priority_and_policy` (policy and priority together), since
/// thread-priority's `set_current_thread_priority` keeps SCHED_OTHER. On failure the error
/// says why (see [`diagnose_sched`]); on success the returned state is the kernel's.
pub fn set_fifo(priority: u8) -> Result<SchedState, RtError> {
    let invalid = RtError::InvalidPriority { requested: priority, min: 1, max: 99 };
    if priority == 0 {
        return Err(invalid);
    }
    let value = ThreadPriorityValue::try_from(priority).map_err(|_| invalid.clone())?;
    let policy = ThreadSchedulePolicy::Realtime(Realtime::Fifo);
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        policy,
    ) {
        Ok(()) => {}
        Err(TpError::OS(errno)) => return Err(diagnose_sched(errno, priority, &RtEnv::probe())),
        Err(TpError::PriorityNotInRange(r)) => {
            return Err(RtError::InvalidPriority {
                requested: priority,
                min: *r.start(),
                max: *r.end(),
            })
        }
        Err(e) => return Err(tp_os("pthread_setschedparam", e)),
    }
    let got = current_sched()?;
    if got.policy != SchedPolicy::Fifo || got.priority != i32::from(priority) {
        return Err(RtError::NotApplied {
            wanted: priority,
            got: got.policy,
            got_priority: got.priority,
        });
    }
    Ok(got)
}

/// Returns the calling thread to SCHED_OTHER, leaving its nice value alone (thread-priority's
/// SCHED_OTHER path also rewrites nice, which fails unprivileged). For tests and shutdown.
pub fn set_normal() -> Result<SchedState, RtError> {
    // SAFETY: sched_param is a plain C struct of integers (musl adds sporadic-server fields),
    // for which all-zero bytes are a valid value; zeroing covers every libc's layout.
    let mut param: libc::sched_param = unsafe { std::mem::zeroed() };
    param.sched_priority = 0;
    // SAFETY: pthread_self() is always a valid handle for the calling thread, and `param` is a
    // fully initialised sched_param that outlives the call, which only reads it.
    let rc =
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
    if rc != 0 {
        return Err(RtError::Os { op: "pthread_setschedparam(SCHED_OTHER)", errno: rc });
    }
    current_sched()
}

/// CPUs the calling thread may run on.
pub fn current_affinity() -> Result<Vec<usize>, RtError> {
    let set = sched_getaffinity(Pid::from_raw(0))
        .map_err(|e| RtError::Os { op: "sched_getaffinity", errno: e as i32 })?;
    Ok((0..CpuSet::count()).filter(|&c| set.is_set(c).unwrap_or(false)).collect())
}

/// Pins the calling thread to `cpus` (sched_setaffinity on tid 0) and returns the set read back.
pub fn set_affinity(cpus: &[usize]) -> Result<Vec<usize>, RtError> {
    let refused = |errno: i32| RtError::Affinity {
        cpus: cpus.to_vec(),
        errno,
        allowed: current_affinity().unwrap_or_default(),
    };
    if cpus.is_empty() {
        return Err(refused(libc::EINVAL));
    }
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c).map_err(|_| refused(libc::EINVAL))?;
    }
    sched_setaffinity(Pid::from_raw(0), &set).map_err(|e| refused(e as i32))?;
    current_affinity()
}
