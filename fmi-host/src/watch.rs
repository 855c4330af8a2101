//! Which FMU function the process is inside, so that a hang or a crash in
//! the FMU can be named: a watchdog thread that ends the process when one
//! call outlasts its limit, and a handler of fatal signals that writes one
//! line before the process dies.
//!
//! Both are process-wide (one FMU instance per process is the host's use)
//! and opt-in: a library must not take signals or threads unasked.

use std::sync::atomic::{AtomicPtr, AtomicU64, Ordering};
use std::sync::{Once, OnceLock};
use std::time::{Duration, Instant};

use crate::log;

/// The name of the function being called, null outside the FMU.
static CURRENT: AtomicPtr<&'static str> = AtomicPtr::new(std::ptr::null_mut());
/// Calls entered so far: the watchdog tells one long call from many short ones.
static ENTERED: AtomicU64 = AtomicU64::new(0);
/// The process's name for its messages (`qrm control`), set by the first installer.
static WHO: OnceLock<&'static str> = OnceLock::new();

/// Marks the process as inside `function` of the FMU until dropped.
pub(crate) struct InCall;

impl InCall {
    pub(crate) fn enter(function: &'static &'static str) -> InCall {
        CURRENT.store(std::ptr::from_ref(function).cast_mut(), Ordering::Release);
        ENTERED.fetch_add(1, Ordering::Release);
        InCall
    }
}

impl Drop for InCall {
    fn drop(&mut self) {
        CURRENT.store(std::ptr::null_mut(), Ordering::Release);
    }
}

fn current() -> &'static [u8] {
    let p = CURRENT.load(Ordering::Acquire);
    if p.is_null() {
        return b"";
    }
    // SAFETY: only `&'static &'static str`s are stored.
    unsafe { *p }.as_bytes()
}

fn who() -> &'static [u8] {
    WHO.get().map_or(b"qrm", |w| w.as_bytes())
}

/// Writes straight to stderr: no lock the stuck or dying thread may hold,
/// no allocation (async-signal-safe).
fn write_stderr(parts: &[&[u8]]) {
    for p in parts {
        // SAFETY: writes a valid buffer to fd 2.
        let _ = unsafe { libc::write(2, p.as_ptr().cast(), p.len()) };
    }
}

/// Ends the process with status 1 when one FMU call lasts longer than
/// `limit`, after one line on stderr naming the call and the FMU's last
/// message (`who`: the process's name at the line's start; `hint`: what to
/// change, e.g. the flag of the limit). Idempotent: the first limit stays.
pub fn spawn_watchdog(limit: Duration, who: &'static str, hint: &'static str) {
    static STARTED: Once = Once::new();
    STARTED.call_once(|| {
        let _ = WHO.set(who);
        // A quarter of the limit: a hang is named within 1.25 limits.
        let period = (limit / 4).clamp(Duration::from_millis(1), Duration::from_millis(250));
        let spawned = std::thread::Builder::new()
            .name("fmu-watchdog".into())
            .spawn(move || watch(limit, period, hint));
        if let Err(e) = spawned {
            eprintln!("{who}: no watchdog over the FMU's calls: {e}");
        }
    });
}

/// The folder the FMU is unpacked in, for the watchdog to remove before it
/// ends the process (one FMU per process, as the rest of this module).
static UNPACKED: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();

/// Names the folder the watchdog removes when it ends a hung process.
pub(crate) fn unpacked_in(dir: &std::path::Path) {
    let _ = UNPACKED.set(dir.to_path_buf());
}

fn watch(limit: Duration, period: Duration, hint: &'static str) {
    let mut seen = (u64::MAX, Instant::now());
    loop {
        std::thread::sleep(period);
        let function = current();
        let call = ENTERED.load(Ordering::Acquire);
        if function.is_empty() || call != seen.0 {
            seen = (call, Instant::now());
            continue;
        }
        if seen.1.elapsed() >= limit {
            let secs = format!("{:.3}", limit.as_secs_f64());
            let last = log::last_bytes();
            write_stderr(&[
                who(),
                b": the FMU hangs: ",
                function,
                b" has not returned within ",
                secs.as_bytes(),
                b" s ",
                hint.as_bytes(),
                b"; its last logged message: ",
                if last.is_empty() { b"none" } else { &last },
                b"\n",
            ]);
            // The FMU's thread is stuck in C code: no unwinding reaches it,
            // so no drop removes the unpacked FMU; this thread does.
            if let Some(dir) = UNPACKED.get() {
                let _ = std::fs::remove_dir_all(dir);
            }
            // SAFETY: ends the process at once.
            unsafe { libc::_exit(1) };
        }
    }
}

/// Fatal signals an FMU's bug raises.
const FATAL: [libc::c_int; 5] = [
    libc::SIGSEGV,
    libc::SIGBUS,
    libc::SIGILL,
    libc::SIGFPE,
    libc::SIGABRT,
];

fn signal_name(sig: libc::c_int) -> &'static [u8] {
    match sig {
        libc::SIGSEGV => b"SIGSEGV",
        libc::SIGBUS => b"SIGBUS",
        libc::SIGILL => b"SIGILL",
        libc::SIGFPE => b"SIGFPE",
        libc::SIGABRT => b"SIGABRT",
        _ => b"a fatal signal",
    }
}

/// The dispositions the crash report replaced, restored when it fires
/// (Rust's own SIGSEGV handler reports a stack overflow).
static PREVIOUS: OnceLock<[libc::sigaction; FATAL.len()]> = OnceLock::new();

extern "C" fn on_fatal(sig: libc::c_int) {
    let function = current();
    if !function.is_empty() {
        let mut last = [0u8; 512];
        let n = log::copy_last(&mut last);
        write_stderr(&[
            who(),
            b": the FMU crashed with ",
            signal_name(sig),
            b" inside ",
            function,
            b"; its last logged message: ",
            if n == 0 { b"none" } else { &last[..n] },
            b"\n",
        ]);
    }
    // Hand the signal to what handled it before: raised again, it waits
    // (blocked in its handler) and is delivered there on return; a fault
    // that re-executes faults into it again.
    let index = FATAL.iter().position(|&s| s == sig);
    if let (Some(previous), Some(i)) = (PREVIOUS.get(), index) {
        // SAFETY: sigaction and raise are async-signal-safe; the previous
        // disposition was read by sigaction itself.
        unsafe {
            libc::sigaction(sig, &previous[i], std::ptr::null_mut());
            libc::raise(sig);
        }
    }
}

/// Names the FMU function a fatal signal (SIGSEGV, SIGBUS, SIGILL, SIGFPE,
/// SIGABRT) came from in one line on stderr, then lets the signal go where
/// it went before (the process dies of it as it would have). Outside an
/// FMU call it writes nothing. Idempotent.
pub fn install_crash_report(who: &'static str) {
    static INSTALLED: Once = Once::new();
    INSTALLED.call_once(|| {
        let _ = WHO.set(who);
        // SAFETY: zeroed sigactions are valid to be written by sigaction.
        let mut previous: [libc::sigaction; FATAL.len()] = unsafe { std::mem::zeroed() };
        for (sig, old) in FATAL.iter().zip(previous.iter_mut()) {
            // SAFETY: reads the current disposition into `old`.
            unsafe { libc::sigaction(*sig, std::ptr::null(), old) };
        }
        if PREVIOUS.set(previous).is_err() {
            return;
        }
        for sig in FATAL {
            // SAFETY: a zeroed sigaction with a handler of the plain
            // signature; SA_ONSTACK keeps Rust's alternate signal stack
            // usable for a stack overflow inside the FMU.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_fatal as extern "C" fn(libc::c_int) as usize;
                action.sa_flags = libc::SA_ONSTACK;
                libc::sigemptyset(&mut action.sa_mask);
                libc::sigaction(sig, &action, std::ptr::null_mut());
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_call_is_marked_while_it_lasts() {
        let before = ENTERED.load(Ordering::Acquire);
        {
            let _in = InCall::enter(&"fmi2DoStep");
            assert_eq!(current(), b"fmi2DoStep");
            assert!(ENTERED.load(Ordering::Acquire) > before);
        }
        assert_eq!(current(), b"");
    }
}
