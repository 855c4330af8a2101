//! The machine a bench ran on, as its report names it.

/// This machine's cores and its kernel release.
pub fn machine() -> (usize, String) {
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    (cores, kernel.trim().to_string())
}
