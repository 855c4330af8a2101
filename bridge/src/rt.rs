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
    /// Address ranges `mlock` leaves to their owner (the flight log's map,
    /// whose pages are faulted in ahead and released behind as it goes).
    pub keep_unlocked: Vec<std::ops::Range<usize>>,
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
        out.push(lock_memory(&req.keep_unlocked));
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

/// Locks every page of the process in memory, now and to come, except
/// `keep_unlocked`: mapped now, faulted in now (so that no step faults one
/// in later); mapped later, as each is faulted in. Says what was granted.
fn lock_memory(keep_unlocked: &[std::ops::Range<usize>]) -> String {
    // On fault first: a plain MCL_CURRENT would fault in a long run's
    // whole flight log before the first step.
    // SAFETY: plain syscall.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
    if rc != 0 {
        return format!(
            "WARNING: mlockall refused by the OS: {} (raise RLIMIT_MEMLOCK or run with CAP_IPC_LOCK)",
            std::io::Error::last_os_error()
        );
    }
    let maps = std::fs::read_to_string("/proc/self/maps").unwrap_or_default();
    let (mut faulted, mut refused) = (0usize, 0usize);
    for line in maps.lines() {
        let mut f = line.split_whitespace();
        let (Some(range), Some(perms)) = (f.next(), f.next()) else {
            continue;
        };
        let Some((lo, hi)) = range.split_once('-') else {
            continue;
        };
        let (Ok(lo), Ok(hi)) = (usize::from_str_radix(lo, 16), usize::from_str_radix(hi, 16))
        else {
            continue;
        };
        // Guard pages and the kernel's own maps are not ours to fault in.
        if perms.starts_with("---") || line.ends_with("[vsyscall]") || line.ends_with("[vvar]") {
            continue;
        }
        if keep_unlocked.iter().any(|k| k.start < hi && lo < k.end) {
            continue;
        }
        // SAFETY: a range of this process's own mappings; locking changes no content.
        if unsafe { libc::mlock(lo as *const libc::c_void, hi - lo) } == 0 {
            faulted += hi - lo;
        } else {
            refused += 1;
        }
    }
    let mut said = format!(
        "mlockall: every page locked: {} MiB mapped now faulted in, later ones as they are faulted in",
        faulted >> 20
    );
    if refused > 0 {
        said += &format!(" ({refused} maps could not be faulted in now, locked on fault)");
    }
    if !keep_unlocked.is_empty() {
        said += "; the flight log's pages are faulted in ahead and released behind by its upkeep";
    }
    said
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
    thread_cpus(0)
}

/// The CPUs thread `tid` of this process may run on (0: the calling
/// thread; empty if the OS does not say).
pub fn thread_cpus(tid: libc::pid_t) -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is valid, and the kernel fills it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}
