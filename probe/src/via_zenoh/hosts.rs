//! The two emulated hosts of the bench, each on a core of its own (or both
//! unpinned).

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::Command;

use qrm_bridge::rt::{allowed_cpus, set_affinity};

/// The two emulated hosts: A (the plant, its link, the ping's sender) and
/// B (the controller, its link, the echo).
#[derive(Debug, Clone, Copy)]
pub struct Hosts {
    cpus: Option<[usize; 2]>,
}

impl Hosts {
    /// Host A on the first CPU this process may use, host B on the second;
    /// unpinned with `pin` false or fewer than two CPUs.
    pub fn new(pin: bool) -> Hosts {
        let cpus = if pin {
            let allowed = allowed_cpus();
            (allowed.len() >= 2).then(|| [allowed[0], allowed[1]])
        } else {
            None
        };
        Hosts { cpus }
    }

    /// What the bench prints about it.
    pub fn describe(&self) -> String {
        match self.cpus {
            Some([a, b]) => format!("host A on CPU {a}, host B on CPU {b}"),
            None => "the hosts unpinned".into(),
        }
    }

    /// A command that runs on `host` (0: A, 1: B).
    pub fn command(&self, exe: &Path, host: usize) -> Command {
        let mut c = Command::new(exe);
        if let Some(cpus) = self.cpus {
            let cpu = cpus[host];
            // SAFETY: the closure runs in the child between fork and exec,
            // makes one async-signal-safe system call and allocates nothing.
            unsafe {
                c.pre_exec(move || set_affinity(&[cpu]));
            }
        }
        c
    }

    /// Moves the calling thread to `host` until the guard goes.
    pub fn run_here_on(&self, host: usize) -> Option<PinnedHere> {
        let cpus = self.cpus?;
        let before = allowed_cpus();
        set_affinity(&[cpus[host]]).ok()?;
        Some(PinnedHere(before))
    }
}

/// Gives the calling thread back the CPUs it had.
#[derive(Debug)]
pub struct PinnedHere(Vec<usize>);

impl Drop for PinnedHere {
    fn drop(&mut self) {
        let _ = set_affinity(&self.0);
    }
}
