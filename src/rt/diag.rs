//! Why real-time could not be had: the error enum and the pure diagnosis functions.
//!
//! The OS only says EPERM or ENOMEM; the daemon must say which limit to raise. [`RtEnv`]
//! gathers the facts (uid, capabilities, rlimits, RT throttling, cgroup RT budget) and
//! [`diagnose_sched`] / [`diagnose_mlock`] turn an errno plus those facts into an [`RtError`].

use std::path::{Path, PathBuf};

use nix::errno::Errno;
use nix::sys::resource::{getrlimit, Resource, RLIM_INFINITY};

use super::sched::SchedPolicy;

/// Linux capability bit numbers (include/uapi/linux/capability.h).
const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// Why a real-time setting failed, precise enough to act on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtError {
    /// EPERM from sched_setscheduler for lack of privilege.
    #[error(
        "SCHED_FIFO priority {requested} refused (EPERM): euid {euid} is not root, no CAP_SYS_NICE, \
         and RLIMIT_RTPRIO soft limit is {} < {requested}; raise it (systemd LimitRTPRIO=, \
         limits.conf rtprio) or grant CAP_SYS_NICE",
        fmt_limit(*.rlimit_rtprio)
    )]
    NoRtPermission { requested: u8, rlimit_rtprio: u64, euid: u32 },
    /// The global RT budget is zero: no RT task may run.
    #[error(
        "SCHED_FIFO refused: /proc/sys/kernel/sched_rt_runtime_us is 0, the kernel allows no \
         real-time time at all; set it to 950000 (default) or -1"
    )]
    RtRuntimeZero,
    /// The process's cgroup has an RT budget of zero (cgroup v1 `cpu.rt_runtime_us`, or v2
    /// where the kernel has RT group scheduling) — the usual container case.
    #[error(
        "SCHED_FIFO refused (EPERM): cgroup {cgroup} has no real-time budget ({file} = 0); give it \
         one (docker --cpu-rt-runtime, write cpu.rt_runtime_us) or run in the root cpu cgroup"
    )]
    CgroupNoRtBudget { cgroup: String, file: String },
    /// EPERM although uid, capabilities, rlimits and budgets allow RT: a seccomp filter.
    #[error(
        "SCHED_FIFO refused (EPERM) although privilege and limits allow it (euid {euid}, \
         CAP_SYS_NICE {cap_sys_nice}, RLIMIT_RTPRIO {}): a seccomp filter is the likely cause \
         (systemd RestrictRealtime=yes, a container's default profile)",
        fmt_limit(*.rlimit_rtprio)
    )]
    RtDeniedByPolicy { euid: u32, cap_sys_nice: bool, rlimit_rtprio: u64 },
    /// The priority is outside the policy's range.
    #[error("SCHED_FIFO priority {requested} is outside {min}..={max}")]
    InvalidPriority { requested: u8, min: i32, max: i32 },
    /// The call succeeded but reading the policy back shows something else.
    #[error("asked for SCHED_FIFO priority {wanted}, the kernel reports {got:?} priority {got_priority}")]
    NotApplied { wanted: u8, got: SchedPolicy, got_priority: i32 },
    /// mlockall ENOMEM: the lock limit is smaller than the process.
    #[error(
        "mlockall failed (ENOMEM): RLIMIT_MEMLOCK is {} bytes (hard {}) and the process lacks \
         CAP_IPC_LOCK; raise it (systemd LimitMEMLOCK=infinity, ulimit -l unlimited)",
        fmt_limit(*.soft), fmt_limit(*.hard)
    )]
    MemlockLimit { soft: u64, hard: u64 },
    /// mlockall EPERM: no CAP_IPC_LOCK and a zero lock limit.
    #[error(
        "mlockall failed (EPERM): no CAP_IPC_LOCK and RLIMIT_MEMLOCK is 0; raise LimitMEMLOCK="
    )]
    MemlockDenied,
    /// sched_setaffinity refused the set (EINVAL: none of the CPUs is online or allowed).
    #[error("CPU affinity {cpus:?} refused ({}): this thread may use CPUs {allowed:?}", errno_name(*.errno))]
    Affinity { cpus: Vec<usize>, errno: i32, allowed: Vec<usize> },
    /// Any other OS failure.
    #[error("{op} failed: {}", errno_name(*.errno))]
    Os { op: &'static str, errno: i32 },
}

fn fmt_limit(v: u64) -> String {
    if v == u64::MAX {
        "unlimited".to_owned()
    } else {
        v.to_string()
    }
}

pub(crate) fn errno_name(errno: i32) -> String {
    format!("{} ({})", Errno::from_raw(errno), errno)
}

/// The cgroup RT budget that applies to this process, where the kernel exposes one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CgroupRt {
    /// Cgroup path as in /proc/self/cgroup.
    pub cgroup: String,
    /// The `cpu.rt_runtime_us` file that was read.
    pub file: PathBuf,
    /// Its value (µs per period; -1 unlimited).
    pub runtime_us: i64,
}

/// Facts about this process that decide whether RT and memory locking are allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtEnv {
    pub euid: u32,
    pub cap_sys_nice: bool,
    pub cap_ipc_lock: bool,
    /// RLIMIT_RTPRIO (soft, hard); `u64::MAX` = unlimited.
    pub rlimit_rtprio: (u64, u64),
    /// RLIMIT_MEMLOCK in bytes (soft, hard); `u64::MAX` = unlimited.
    pub rlimit_memlock: (u64, u64),
    /// /proc/sys/kernel/sched_rt_runtime_us (-1 = no throttling, 0 = no RT).
    pub rt_runtime_us: Option<i64>,
    /// /proc/sys/kernel/sched_rt_period_us.
    pub rt_period_us: Option<i64>,
    /// The cgroup RT budget, if the kernel has RT group scheduling.
    pub cgroup_rt: Option<CgroupRt>,
}

impl RtEnv {
    /// Reads the facts from this process and the kernel. Not for the hot loop (reads /proc).
    pub fn probe() -> Self {
        let caps =
            std::fs::read_to_string("/proc/self/status").ok().and_then(|s| parse_cap_eff(&s));
        let has = |bit: u32| caps.is_some_and(|c| c & (1u64 << bit) != 0);
        let rl = |r| getrlimit(r).map(|(s, h)| (lim(s), lim(h))).unwrap_or((0, 0));
        let cgroup_rt = std::fs::read_to_string("/proc/self/cgroup").ok().and_then(|s| {
            cgroup_rt_files(&s, Path::new("/sys/fs/cgroup")).into_iter().find_map(
                |(cgroup, file)| {
                    let runtime_us = read_i64(&file)?;
                    Some(CgroupRt { cgroup, file, runtime_us })
                },
            )
        });
        Self {
            euid: nix::unistd::geteuid().as_raw(),
            cap_sys_nice: has(CAP_SYS_NICE),
            cap_ipc_lock: has(CAP_IPC_LOCK),
            rlimit_rtprio: rl(Resource::RLIMIT_RTPRIO),
            rlimit_memlock: rl(Resource::RLIMIT_MEMLOCK),
            rt_runtime_us: read_i64(Path::new("/proc/sys/kernel/sched_rt_runtime_us")),
            rt_period_us: read_i64(Path::new("/proc/sys/kernel/sched_rt_period_us")),
            cgroup_rt,
        }
    }

    /// Root or CAP_SYS_NICE: RLIMIT_RTPRIO does not apply.
    pub fn may_set_any_rt_priority(&self) -> bool {
        self.euid == 0 || self.cap_sys_nice
    }
}

#[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every target
fn lim(v: libc::rlim_t) -> u64 {
    if v == RLIM_INFINITY {
        u64::MAX
    } else {
        v as u64
    }
}

fn read_i64(path: &Path) -> Option<i64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// The effective capability mask from the text of /proc/self/status (`CapEff:` line, hex).
pub fn parse_cap_eff(proc_status: &str) -> Option<u64> {
    proc_status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
}

/// Candidate `cpu.rt_runtime_us` files for this process, from the text of /proc/self/cgroup,
/// under a cgroup mount root (normally /sys/fs/cgroup). Covers cgroup v1 (`N:cpu,cpuacct:/p`,
/// mounted at `cpu`, `cpu,cpuacct` or `cpuacct,cpu`) and v2 (`0::/p`, plain or at `unified`).
pub fn cgroup_rt_files(proc_self_cgroup: &str, root: &Path) -> Vec<(String, PathBuf)> {
    // v1 cpu controller first: when both exist it is the one that governs RT.
    let (mut v1, mut v2) = (Vec::new(), Vec::new());
    for line in proc_self_cgroup.lines() {
        let mut parts = line.splitn(3, ':');
        let (Some(_id), Some(ctrls), Some(path)) = (parts.next(), parts.next(), parts.next())
        else {
            continue;
        };
        let rel = path.trim_start_matches('/');
        let (out, mounts): (&mut Vec<(String, PathBuf)>, Vec<&str>) = if ctrls.is_empty() {
            (&mut v2, vec!["", "unified"])
        } else if ctrls.split(',').any(|c| c == "cpu") {
            (&mut v1, vec!["cpu", "cpu,cpuacct", "cpuacct,cpu", ctrls])
        } else {
            continue;
        };
        for m in mounts {
            let file = root.join(m).join(rel).join("cpu.rt_runtime_us");
            if !out.iter().any(|(_, f)| f == &file) {
                out.push((path.to_owned(), file));
            }
        }
    }
    v1.extend(v2);
    v1
}

/// Explains a failed SCHED_FIFO request from its errno and the process facts.
///
/// Order of causes for EPERM: global RT budget zero, cgroup RT budget zero, missing privilege
/// with a too-low RLIMIT_RTPRIO, otherwise a policy filter (seccomp).
pub fn diagnose_sched(errno: i32, requested: u8, env: &RtEnv) -> RtError {
    match errno {
        libc::EPERM => {
            if env.rt_runtime_us == Some(0) {
                RtError::RtRuntimeZero
            } else if let Some(cg) = env.cgroup_rt.as_ref().filter(|c| c.runtime_us == 0) {
                RtError::CgroupNoRtBudget {
                    cgroup: cg.cgroup.clone(),
                    file: cg.file.display().to_string(),
                }
            } else if !env.may_set_any_rt_priority() && env.rlimit_rtprio.0 < u64::from(requested) {
                RtError::NoRtPermission {
                    requested,
                    rlimit_rtprio: env.rlimit_rtprio.0,
                    euid: env.euid,
                }
            } else {
                RtError::RtDeniedByPolicy {
                    euid: env.euid,
                    cap_sys_nice: env.cap_sys_nice,
                    rlimit_rtprio: env.rlimit_rtprio.0,
                }
            }
        }
        libc::EINVAL => RtError::InvalidPriority { requested, min: 1, max: 99 },
        e => RtError::Os { op: "pthread_setschedparam(SCHED_FIFO)", errno: e },
    }
}

/// Explains a failed `mlockall(MCL_CURRENT | MCL_FUTURE)`.
pub fn diagnose_mlock(errno: i32, env: &RtEnv) -> RtError {
    match errno {
        libc::ENOMEM if !env.cap_ipc_lock => {
            RtError::MemlockLimit { soft: env.rlimit_memlock.0, hard: env.rlimit_memlock.1 }
        }
        libc::EPERM => RtError::MemlockDenied,
        e => RtError::Os { op: "mlockall", errno: e },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn user_env() -> RtEnv {
        RtEnv {
            euid: 1000,
            cap_sys_nice: false,
            cap_ipc_lock: false,
            rlimit_rtprio: (0, 0),
            rlimit_memlock: (8 << 20, 8 << 20),
            rt_runtime_us: Some(950_000),
            rt_period_us: Some(1_000_000),
            cgroup_rt: None,
        }
    }

    #[test]
    fn eperm_unprivileged_low_rlimit_names_rlimit() {
        let e = diagnose_sched(libc::EPERM, 80, &user_env());
        assert_eq!(e, RtError::NoRtPermission { requested: 80, rlimit_rtprio: 0, euid: 1000 });
        assert!(e.to_string().contains("RLIMIT_RTPRIO soft limit is 0 < 80"), "{e}");
    }

    #[test]
    fn eperm_with_enough_rlimit_is_policy() {
        let env = RtEnv { rlimit_rtprio: (99, 99), ..user_env() };
        assert!(matches!(diagnose_sched(libc::EPERM, 80, &env), RtError::RtDeniedByPolicy { .. }));
        // Root with everything allowed: still EPERM means seccomp / RestrictRealtime.
        let root = RtEnv { euid: 0, ..user_env() };
        let e = diagnose_sched(libc::EPERM, 80, &root);
        assert!(e.to_string().contains("RestrictRealtime"), "{e}");
    }

    #[test]
    fn eperm_zero_runtime_wins() {
        let env = RtEnv { euid: 0, rt_runtime_us: Some(0), ..user_env() };
        assert_eq!(diagnose_sched(libc::EPERM, 80, &env), RtError::RtRuntimeZero);
        // -1 (unthrottled) is not a cause.
        let env = RtEnv { rt_runtime_us: Some(-1), ..user_env() };
        assert!(matches!(diagnose_sched(libc::EPERM, 80, &env), RtError::NoRtPermission { .. }));
    }

    #[test]
    fn eperm_cgroup_without_budget() {
        let cg = CgroupRt {
            cgroup: "/docker/abc".into(),
            file: "/sys/fs/cgroup/cpu/docker/abc/cpu.rt_runtime_us".into(),
            runtime_us: 0,
        };
        let env = RtEnv { euid: 0, cgroup_rt: Some(cg), ..user_env() };
        let e = diagnose_sched(libc::EPERM, 80, &env);
        assert!(
            matches!(e, RtError::CgroupNoRtBudget { ref cgroup, .. } if cgroup == "/docker/abc")
        );
        assert!(e.to_string().contains("--cpu-rt-runtime"), "{e}");
        // A non-zero cgroup budget is not blamed.
        let cg = CgroupRt { runtime_us: 950_000, ..env.cgroup_rt.clone().unwrap() };
        let env = RtEnv { cgroup_rt: Some(cg), ..env };
        assert!(matches!(diagnose_sched(libc::EPERM, 80, &env), RtError::RtDeniedByPolicy { .. }));
    }

    #[test]
    fn einval_is_priority_range() {
        assert_eq!(
            diagnose_sched(libc::EINVAL, 0, &user_env()),
            RtError::InvalidPriority { requested: 0, min: 1, max: 99 }
        );
    }

    #[test]
    fn mlock_enomem_reports_limit() {
        let e = diagnose_mlock(libc::ENOMEM, &user_env());
        assert_eq!(e, RtError::MemlockLimit { soft: 8 << 20, hard: 8 << 20 });
        assert!(e.to_string().contains("RLIMIT_MEMLOCK is 8388608 bytes"), "{e}");
        assert_eq!(diagnose_mlock(libc::EPERM, &user_env()), RtError::MemlockDenied);
    }

    #[test]
    fn cap_eff_parse() {
        let s = "Name:\tx\nCapPrm:\t0000000000000000\nCapEff:\t000001fffeffffff\nCapBnd:\t0\n";
        let caps = parse_cap_eff(s).unwrap();
        assert!(caps & (1 << CAP_SYS_NICE) != 0);
        assert!(caps & (1 << 24) == 0);
        assert_eq!(parse_cap_eff("Name: x\n"), None);
    }

    #[test]
    fn cgroup_files_v1_and_v2() {
        let text = "4:memory:/m\n2:cpuacct:/\n1:cpu,cpuacct:/docker/abc\n0::/user.slice\n";
        let files = cgroup_rt_files(text, Path::new("/sys/fs/cgroup"));
        let paths: Vec<String> = files.iter().map(|(_, f)| f.display().to_string()).collect();
        assert_eq!(paths[0], "/sys/fs/cgroup/cpu/docker/abc/cpu.rt_runtime_us");
        assert!(paths.contains(&"/sys/fs/cgroup/cpu,cpuacct/docker/abc/cpu.rt_runtime_us".into()));
        assert!(paths.contains(&"/sys/fs/cgroup/user.slice/cpu.rt_runtime_us".into()));
        assert!(paths.contains(&"/sys/fs/cgroup/unified/user.slice/cpu.rt_runtime_us".into()));
        assert!(!paths.iter().any(|p| p.contains("memory")));
        // The v1 entries come before the v2 ones.
        let first_v2 = paths.iter().position(|p| p.contains("user.slice")).unwrap();
        assert!(paths[..first_v2].iter().all(|p| p.contains("docker/abc")));
    }
}
