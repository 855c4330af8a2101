//! The writing side: preallocate, map, copy one record per step.

use std::fs::{File, OpenOptions};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use memmap2::MmapMut;

use super::{
    file_bytes, header_bytes, records_offset, ChangeRecord, FlightLogError, LogHeader, LogRecord,
    CHANGE_BYTES, CHANGE_CAPACITY, FIXED_HEADER, FORMAT_VERSION, MAGIC, OFF_CAPACITY, OFF_CHANGES,
    OFF_CHANGES_AT, OFF_CHANGES_CAPACITY, OFF_CLOSED, OFF_COMMITTED, PAGE, RECORD_BYTES,
};

/// Where the step loop puts each step's record.
pub trait StepSink {
    /// Stores step k's record (its `compute_ns` comes with [`StepSink::commit`]).
    fn begin(&mut self, rec: &LogRecord);
    /// Stores the complete record `make` builds (its `compute_ns`
    /// included): [`StepSink::begin`] and [`StepSink::commit`] in one, which
    /// lets a sink write it without reading anything back.
    #[inline]
    fn push_with(&mut self, make: impl FnOnce() -> LogRecord) {
        let rec = make();
        self.begin(&rec);
        self.commit(rec.compute_ns);
    }
    /// Completes the record stored last with its compute time.
    fn commit(&mut self, compute_ns: u64);
    /// Housekeeping is waiting for the loop's slack.
    fn maintenance_due(&self) -> bool {
        false
    }
    /// Housekeeping, run only in the loop's slack.
    fn maintain(&mut self) {}
    /// Room for another live-tuning change (a sink without a table has).
    fn change_room(&self) -> bool {
        true
    }
    /// Stores a live-tuning change (rare: a step boundary where one acts).
    fn note_change(&mut self, _change: &ChangeRecord) {}
    /// A bounded piece of the housekeeping, for a loop with little or no
    /// slack (the flight log's: at most `pages` pages faulted in).
    fn maintain_pages(&mut self, pages: usize) {
        let _ = pages;
        self.maintain();
    }
}

impl StepSink for Vec<LogRecord> {
    fn begin(&mut self, rec: &LogRecord) {
        self.push(*rec);
    }
    #[inline]
    fn push_with(&mut self, make: impl FnOnce() -> LogRecord) {
        self.push(make());
    }
    fn commit(&mut self, compute_ns: u64) {
        if let Some(r) = self.last_mut() {
            r.compute_ns = compute_ns;
        }
    }
}

/// The head of the log faulted in when it is created, before the first
/// step, when the whole log is larger than [`whole_head_limit`] \[bytes\].
pub(super) const HEAD_BYTES: usize = 64 * 1024 * 1024;

/// A log up to this size is faulted in whole when it is created: 1 GiB (4 M
/// steps: 70 min at 1 kHz), but at most a quarter of the memory available
/// then, and never less than [`HEAD_BYTES`] \[bytes\].
///
/// Creating costs ~1 ms per MB, before the first step, and spares the loop
/// its housekeeping past the head (~10 us a page on the VM, see
/// [`FlightLog::read_ahead`]).
fn whole_head_limit() -> usize {
    const WHOLE_LOG_MAX: usize = 1 << 30;
    let available = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            let line = t.lines().find(|l| l.starts_with("MemAvailable:"))?;
            let kib: usize = line.split_whitespace().nth(1)?.parse().ok()?;
            Some(kib * 1024)
        })
        .unwrap_or(0);
    (available / 4).clamp(HEAD_BYTES, WHOLE_LOG_MAX)
}

/// Beyond the head, pages faulted in ahead of the writer, in the loop's
/// slack, so that no step takes a page fault \[bytes\].
const AHEAD_BYTES: usize = 256 * 1024;
/// Released at most per bounded housekeeping call \[bytes\].
const RELEASE_CHUNK_BYTES: usize = 16 * PAGE;
/// Written pages are unmapped (they stay in the page cache, dirty, and reach
/// the disk as usual) once this far behind, so the resident size stays flat.
const BEHIND_BYTES: usize = 1024 * 1024;

/// `madvise` advice: fault the range in, writable (Linux 5.14).
const MADV_POPULATE_WRITE: libc::c_int = 23;

/// `steps.qlog` open for writing.
pub struct FlightLog {
    path: PathBuf,
    file: File,
    map: MmapMut,
    data_offset: usize,
    changes_offset: usize,
    changes: u64,
    capacity: u64,
    len: u64,
    staged: bool,
    faulted_to: usize,
    released_to: usize,
    /// Pages faulted in one by one, where the kernel refused to populate.
    faulted_by_hand: usize,
    closed: bool,
}

impl FlightLog {
    /// Creates `path` with room for `capacity` records, refusing before
    /// anything is written when the file system has less room.
    pub fn create(
        path: &Path,
        header: &LogHeader,
        capacity: u64,
    ) -> Result<FlightLog, FlightLogError> {
        Self::create_with_whole_head_up_to(path, header, capacity, whole_head_limit())
    }

    /// [`Self::create`], faulting the whole log in at creation if it is no
    /// larger than `whole_limit` bytes, else its first [`HEAD_BYTES`].
    pub(super) fn create_with_whole_head_up_to(
        path: &Path,
        header: &LogHeader,
        capacity: u64,
        whole_limit: usize,
    ) -> Result<FlightLog, FlightLogError> {
        let io = |source| FlightLogError::Io {
            path: path.to_path_buf(),
            source,
        };
        let json = serde_json::to_vec(header).map_err(|e| io(std::io::Error::other(e)))?;
        let size = file_bytes(json.len(), capacity);
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        super::check_space(dir, size).map_err(|e| match e {
            FlightLogError::NoSpace {
                needed, available, ..
            } => FlightLogError::NoSpace {
                path: path.to_path_buf(),
                needed,
                available,
            },
            other => other,
        })?;
        let file = crate::run_folder::open_no_follow(
            path,
            OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(true),
        )
        .map_err(io)?;
        let undo = |e: FlightLogError| {
            let _ = std::fs::remove_file(path);
            e
        };
        // SAFETY: an open descriptor; the length fits the file system's off_t.
        let rc = unsafe { libc::posix_fallocate(file.as_raw_fd(), 0, size as libc::off_t) };
        if rc == libc::ENOSPC {
            let available = super::available_bytes(dir).unwrap_or(0);
            return Err(undo(FlightLogError::NoSpace {
                path: path.to_path_buf(),
                needed: size,
                available,
            }));
        }
        if rc != 0 {
            return Err(undo(io(std::io::Error::from_raw_os_error(rc))));
        }
        // SAFETY: the file is ours for the run; nobody truncates it under the map.
        let mut map = unsafe { MmapMut::map_mut(&file) }.map_err(|e| undo(io(e)))?;
        let changes_offset = header_bytes(json.len());
        let data_offset = records_offset(json.len());
        map[0..8].copy_from_slice(&MAGIC);
        map[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
        map[12..16].copy_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
        map[16..20].copy_from_slice(&(data_offset as u32).to_le_bytes());
        map[20..24].copy_from_slice(&(json.len() as u32).to_le_bytes());
        map[OFF_CAPACITY..OFF_CAPACITY + 8].copy_from_slice(&capacity.to_le_bytes());
        map[OFF_CHANGES_AT..OFF_CHANGES_AT + 4]
            .copy_from_slice(&(changes_offset as u32).to_le_bytes());
        map[OFF_CHANGES_CAPACITY..OFF_CHANGES_CAPACITY + 4]
            .copy_from_slice(&(CHANGE_CAPACITY as u32).to_le_bytes());
        map[FIXED_HEADER..FIXED_HEADER + json.len()].copy_from_slice(&json);
        let mut log = FlightLog {
            path: path.to_path_buf(),
            file,
            map,
            data_offset,
            changes_offset,
            changes: 0,
            capacity,
            len: 0,
            staged: false,
            faulted_to: data_offset,
            // The header's page is written every step (the counter): never released.
            released_to: data_offset.div_ceil(PAGE) * PAGE,
            faulted_by_hand: 0,
            closed: false,
        };
        let head = if log.map.len() <= whole_limit {
            log.map.len()
        } else {
            (data_offset + HEAD_BYTES).min(log.map.len())
        };
        log.populate(head);
        if log.faulted_to < log.map.len() {
            // The rest is read ahead by `read_ahead`, a chunk at a time; the
            // head's read-ahead left a mark a window on that would read (and
            // zero) the next 8 MiB at once when the loop reaches it, and the next.
            // SAFETY: the whole map; advice only.
            unsafe {
                libc::madvise(
                    log.map.as_mut_ptr() as *mut libc::c_void,
                    log.map.len(),
                    libc::MADV_RANDOM,
                );
            }
        }
        log.maintain();
        Ok(log)
    }

    /// Faults the map in, writable, up to byte `target`, in one call where
    /// the kernel can (Linux 5.14+), else page by page.
    fn populate(&mut self, target: usize) {
        if target <= self.faulted_to {
            return;
        }
        // madvise wants a page-aligned start, and the last call stopped
        // mid-page (at a record's end): EINVAL otherwise, and every page
        // would be faulted in one by one below, in the steps' way.
        let start = self.faulted_to / PAGE * PAGE;
        // SAFETY: a page-aligned range inside the map (the map is page-aligned).
        let rc = unsafe {
            libc::madvise(
                self.map.as_mut_ptr().add(start) as *mut libc::c_void,
                target - start,
                MADV_POPULATE_WRITE,
            )
        };
        if rc == 0 {
            self.faulted_to = target;
        }
        while self.faulted_to < target {
            self.faulted_by_hand += 1;
            // A write, so the page is faulted in writable now rather than by a step.
            // SAFETY: inside the map; a page not yet written by any record.
            unsafe {
                let p = self.map.as_mut_ptr().add(self.faulted_to);
                p.write_volatile(p.read_volatile());
            }
            self.faulted_to += PAGE;
        }
    }

    /// Pages faulted in one by one so far because the kernel refused
    /// `MADV_POPULATE_WRITE` (before Linux 5.14); 0 where it works.
    pub fn pages_faulted_by_hand(&self) -> usize {
        self.faulted_by_hand
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records complete so far.
    pub fn len(&self) -> u64 {
        self.len
    }

    /// No record yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn counter(&self, offset: usize) -> &AtomicU64 {
        // SAFETY: offset is 8-aligned inside the page-aligned map, and the
        // counter is only ever accessed atomically.
        unsafe { &*(self.map.as_ptr().add(offset) as *const AtomicU64) }
    }

    fn slot(&mut self, i: u64) -> *mut LogRecord {
        let at = self.data_offset + i as usize * RECORD_BYTES;
        // SAFETY: i < capacity, so the slot lies inside the map; records are 8-aligned.
        unsafe { self.map.as_mut_ptr().add(at) as *mut LogRecord }
    }

    /// Closes the log after the last step: marks it closed, trims the
    /// unused preallocation and flushes. Returns the records written.
    pub fn finish(mut self) -> Result<u64, FlightLogError> {
        self.closed = true;
        self.counter(OFF_CLOSED).store(1, Ordering::Release);
        let io = |source| FlightLogError::Io {
            path: self.path.clone(),
            source,
        };
        self.map.flush().map_err(io)?;
        let used = self.data_offset as u64 + self.len * RECORD_BYTES as u64;
        self.file.set_len(used).map_err(io)?;
        Ok(self.len)
    }
}

impl StepSink for FlightLog {
    #[inline]
    fn begin(&mut self, rec: &LogRecord) {
        if self.len >= self.capacity {
            return;
        }
        let slot = self.slot(self.len);
        // SAFETY: inside the map (checked above), aligned, no reference to it alive.
        unsafe { slot.write(*rec) };
        self.staged = true;
    }

    #[inline]
    fn push_with(&mut self, make: impl FnOnce() -> LogRecord) {
        if self.len >= self.capacity {
            return;
        }
        let slot = self.slot(self.len);
        prefetch_for_write(slot);
        // SAFETY: inside the map (checked above), aligned, no reference to it alive.
        unsafe { slot.write(make()) };
        self.len += 1;
        self.staged = false;
        self.counter(OFF_COMMITTED)
            .store(self.len, Ordering::Release);
    }

    #[inline]
    fn commit(&mut self, compute_ns: u64) {
        if !self.staged {
            return;
        }
        let slot = self.slot(self.len);
        // SAFETY: the slot written by `begin`.
        unsafe { (*slot).compute_ns = compute_ns };
        self.len += 1;
        self.staged = false;
        self.counter(OFF_COMMITTED)
            .store(self.len, Ordering::Release);
    }

    fn change_room(&self) -> bool {
        (self.changes as usize) < CHANGE_CAPACITY
    }

    fn note_change(&mut self, change: &ChangeRecord) {
        if !self.change_room() {
            return;
        }
        let at = self.changes_offset + self.changes as usize * CHANGE_BYTES;
        self.map[at..at + CHANGE_BYTES].copy_from_slice(change.as_bytes());
        self.changes += 1;
        self.counter(OFF_CHANGES)
            .store(self.changes, Ordering::Release);
    }

    #[inline]
    fn maintenance_due(&self) -> bool {
        let at = self.data_offset + self.len as usize * RECORD_BYTES;
        (self.faulted_to < self.map.len() && self.faulted_to < at + AHEAD_BYTES / 2)
            || at > self.released_to + 2 * BEHIND_BYTES
    }

    fn maintain(&mut self) {
        self.keep_ahead(usize::MAX, usize::MAX);
    }

    fn maintain_pages(&mut self, pages: usize) {
        self.keep_ahead(pages * PAGE, RELEASE_CHUNK_BYTES);
    }
}

impl FlightLog {
    /// Faults in up to `max_populate` bytes ahead of the writer and
    /// releases up to `max_release` bytes behind it.
    fn keep_ahead(&mut self, max_populate: usize, max_release: usize) {
        let at = self.data_offset + self.len as usize * RECORD_BYTES;
        let ahead = (at + AHEAD_BYTES).min(self.map.len());
        let page_start = self.faulted_to / PAGE * PAGE;
        let target = ahead.min(page_start.saturating_add(max_populate));
        self.read_ahead(page_start, target);
        self.populate(target);
        let behind = (at.saturating_sub(BEHIND_BYTES) / PAGE) * PAGE;
        let release_to = behind.min(self.released_to.saturating_add(max_release));
        if release_to > self.released_to {
            // Shared file pages: unmapping keeps their data in the page cache.
            // SAFETY: a page-aligned range inside the map that no record uses again.
            unsafe {
                libc::madvise(
                    self.map.as_mut_ptr().add(self.released_to) as *mut libc::c_void,
                    release_to - self.released_to,
                    libc::MADV_DONTNEED,
                );
            }
            self.released_to = release_to;
        }
    }

    /// Reads the pages from byte `from` (page-aligned: the page of the last
    /// byte faulted in) up to byte `target` into
    /// the page cache (`POSIX_FADV_WILLNEED`: a page of the preallocated
    /// file is "read" as zeros) before they are faulted in. A fault on a
    /// page that is not in the cache makes the kernel read around it,
    /// allocating and zeroing its whole read-ahead window at once: on the VM
    /// (`read_ahead_kb` 8192) a 17-18 ms call once every 8 MiB. The map is
    /// advised `MADV_RANDOM` past the head, so that a fault reads no more
    /// than its page; this reads exactly the range the call faults in.
    fn read_ahead(&self, from: usize, target: usize) {
        let to = (target.div_ceil(PAGE) * PAGE).min(self.map.len());
        if to > from {
            // The map starts at the file's first byte. A refusal costs only
            // the read-around it was to spare: the fault does the rest.
            // SAFETY: advice on our own descriptor; no memory is touched.
            unsafe {
                libc::posix_fadvise(
                    self.file.as_raw_fd(),
                    from as libc::off_t,
                    (to - from) as libc::off_t,
                    libc::POSIX_FADV_WILLNEED,
                );
            }
        }
    }
}

/// Asks for the lines a few records ahead, for writing: the hardware's
/// own prefetcher stops at every 4 KiB page, and a store that misses waits
/// for the line to be read first.
#[inline(always)]
fn prefetch_for_write(slot: *mut LogRecord) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint; it never faults, whatever the address.
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_ET0};
        let ahead = (slot as *const i8).wrapping_add(PREFETCH_AHEAD_BYTES);
        for line in 0..RECORD_BYTES / 64 {
            _mm_prefetch::<_MM_HINT_ET0>(ahead.wrapping_add(line * 64));
        }
    }
}

/// How far ahead of the writer [`prefetch_for_write`] reaches \[bytes\].
const PREFETCH_AHEAD_BYTES: usize = 8 * RECORD_BYTES;

impl Drop for FlightLog {
    fn drop(&mut self) {
        if !self.closed {
            let _ = self.map.flush_async();
        }
    }
}
