//! Real-time setup on request: SCHED_FIFO priority, mlockall, CPU affinity.
//! Each step says plainly whether the OS granted it.

/// What to ask the OS for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// SCHED_FIFO priority 1..=99; 0 leaves the normal scheduler.
    pub priority: u8,
    /// CPUs to pin to; empty: any.
    pub cpus: Vec<usize>,
    /// Lock all current and future pages in memory.
    pub mlock: bool,
}

/// Applies `req` to the calling thread and process. Returns one line per
/// request: granted, or refused with the OS's reason.
pub fn apply(req: &RtRequest) -> Vec<String> {
    let mut out = Vec::new();
    let err = || std::io::Error::last_os_error();
    if !req.cpus.is_empty() {
        out.push(match set_affinity(&req.cpus) {
            Ok(()) => format!("cpu affinity: pinned to {:?}", req.cpus),
            Err(e) => format!(
                "WARNING: cpu affinity {:?} refused by the OS: {e}",
                req.cpus
            ),
        });
    }
    if req.mlock {
        // SAFETY: plain syscall.
        // On fault: locking every mapping at once would fault in a long
        // run's whole flight log before the first step.
        let rc =
            unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
        out.push(if rc == 0 {
            "mlockall: every page locked once faulted in (the flight log's are faulted in ahead and \
             released behind by its own thread)"
                .to_string()
        } else {
            format!("WARNING: mlockall refused by the OS: {} (raise RLIMIT_MEMLOCK or run with CAP_IPC_LOCK)", err())
        });
    }
    if req.priority > 0 {
        let param = libc::sched_param {
            sched_priority: req.priority as libc::c_int,
        };
        // SAFETY: valid sched_param for the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        out.push(if rc == 0 {
            format!("SCHED_FIFO priority {}: granted", req.priority)
        } else {
            format!(
                "WARNING: SCHED_FIFO priority {} refused by the OS: {} (needs CAP_SYS_NICE or an rtprio limit); running under the normal scheduler",
                req.priority,
                err()
            )
        });
    }
    out
}

/// Pins the calling thread (in a new process: the process) to `cpus`.
/// Makes one system call and allocates nothing, so a child may call it
/// between fork and exec.
pub fn set_affinity(cpus: &[usize]) -> std::io::Result<()> {
    set_thread_affinity(0, cpus)
}

/// Pins thread `tid` of this process to `cpus`.
pub fn set_thread_affinity(tid: libc::pid_t, cpus: &[usize]) -> std::io::Result<()> {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays within it for cpu < CPU_SETSIZE.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The CPUs the calling thread may run on (empty if the OS does not say).
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is valid, and the kernel fills it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}
