//! The writing side: preallocate, map, copy one record per step.

use std::fs::{File, OpenOptions};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use memmap2::MmapMut;

use crate::words::Mode;

use super::change::{ChangeRecord, CHANGE_BYTES, CHANGE_CAPACITY};
use super::format::{
    file_bytes, header_bytes, records_offset, FlightLogError, LogHeader, FIXED_HEADER,
    FORMAT_VERSION, MAGIC, OFF_CAPACITY, OFF_CHANGES, OFF_CHANGES_AT, OFF_CHANGES_CAPACITY,
    OFF_CLOSED, OFF_COMMITTED,
};
use super::keeper::{Kept, Pace, PageKeeper, Pages};
use super::record::{LogRecord, RECORD_BYTES};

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
    /// Room for another live-tuning change (a sink without a table has).
    fn change_room(&self) -> bool {
        true
    }
    /// Stores a live-tuning change (rare: a step boundary where one acts).
    fn note_change(&mut self, _change: &ChangeRecord) {}
    /// Called while an answer is in flight: a bounded piece of the sink's
    /// upkeep, if it does its upkeep there (a lockstep flight log).
    #[inline]
    fn upkeep_in_flight(&mut self) {}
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

/// Faulted in when the log is created, before the first step; past it the
/// [`PageKeeper`] works ahead of the writer \[bytes\]. Small enough that a
/// run of any length starts in a few tens of milliseconds.
pub(super) const HEAD_BYTES: usize = 16 * 1024 * 1024;

/// Who keeps the log's pages past its head.
enum Upkeep {
    /// Nobody: the head is the whole log.
    None(Kept),
    /// The keeper thread (realtime and offline runs).
    Thread(PageKeeper),
    /// The step thread, while an answer is in flight (lockstep).
    InFlight(Pages, Kept),
}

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
    /// Who keeps the pages past the head.
    upkeep: Upkeep,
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
        Self::create_with_head(path, header, capacity, HEAD_BYTES)
    }

    /// [`Self::create`], faulting in the first `head_bytes` of records at
    /// creation.
    pub(super) fn create_with_head(
        path: &Path,
        header: &LogHeader,
        capacity: u64,
        head_bytes: usize,
    ) -> Result<FlightLog, FlightLogError> {
        let io = |source| FlightLogError::Io {
            path: path.to_path_buf(),
            source,
        };
        let json = serde_json::to_vec(header).map_err(|e| io(std::io::Error::other(e)))?;
        let size = file_bytes(json.len(), capacity);
        let file = allocate(path, size)?;
        let undo = |e: FlightLogError| {
            let _ = std::fs::remove_file(path);
            e
        };
        // SAFETY: the file is ours for the run; nobody truncates it under the map.
        let mut map = unsafe { MmapMut::map_mut(&file) }.map_err(|e| undo(io(e)))?;
        let changes_offset = header_bytes(json.len());
        let data_offset = records_offset(json.len());
        write_fixed_header(&mut map, &json, capacity, (changes_offset, data_offset));
        // SAFETY: the map of `file` from its first byte, with the count at
        // OFF_COMMITTED; the log stops its keeper before dropping either.
        let pages = unsafe {
            Pages::new(
                map.as_mut_ptr(),
                map.len(),
                file.as_raw_fd(),
                OFF_COMMITTED,
                data_offset,
            )
        };
        let mut head = Kept::new(data_offset);
        let head_end = data_offset.saturating_add(head_bytes).min(map.len());
        head.populate(&pages, head_end);
        let upkeep = if head.faulted_to < map.len() {
            // Past the head a fault must read no more than its page: the
            // kernel's read-around would allocate (and zero) its whole
            // window at once, in the writer's way if the upkeep fell behind.
            // SAFETY: the whole map; advice only.
            unsafe {
                libc::madvise(
                    map.as_mut_ptr() as *mut libc::c_void,
                    map.len(),
                    libc::MADV_RANDOM,
                );
            }
            upkeep_past_head(header, pages, head).map_err(|e| undo(io(e)))?
        } else {
            Upkeep::None(head)
        };
        Ok(FlightLog {
            path: path.to_path_buf(),
            file,
            map,
            data_offset,
            changes_offset,
            changes: 0,
            capacity,
            len: 0,
            staged: false,
            upkeep,
            closed: false,
        })
    }

    /// Keeps the thread that faults the log in ahead off `cpus` (the step
    /// thread's, pinned by `--cpus`), where another CPU is allowed.
    pub fn keep_upkeep_off(&self, cpus: &[usize]) -> std::io::Result<()> {
        match &self.upkeep {
            Upkeep::Thread(k) => k.keep_off(cpus),
            _ => Ok(()),
        }
    }

    /// The map's length and the byte the next record starts at.
    #[cfg(test)]
    pub(super) fn extent(&self) -> (usize, usize) {
        (
            self.map.len(),
            self.data_offset + self.len as usize * RECORD_BYTES,
        )
    }

    /// Lets the log's pages be released again after `mlockall`: a locked
    /// page cannot be, and the run's resident size would grow with its
    /// length. The keeper faults them in ahead of the writer as before.
    pub fn exempt_from_mlock(&self) -> std::io::Result<()> {
        // SAFETY: the whole map; unlocking changes no content.
        let rc = unsafe { libc::munlock(self.map.as_ptr() as *const libc::c_void, self.map.len()) };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }

    /// The CPUs the keeper thread may run on (`None`: no keeper).
    #[cfg(test)]
    pub(super) fn keeper_cpus(&self) -> Option<Vec<usize>> {
        match &self.upkeep {
            Upkeep::Thread(k) => Some(crate::rt::thread_cpus(k.tid())),
            _ => None,
        }
    }

    /// The bytes of the map, for `mlock` to leave them out.
    pub fn map_range(&self) -> std::ops::Range<usize> {
        let start = self.map.as_ptr() as usize;
        start..start + self.map.len()
    }

    /// How far the pages are kept so far.
    pub(super) fn kept(&self) -> Kept {
        match &self.upkeep {
            Upkeep::Thread(k) => k.kept(),
            Upkeep::None(kept) | Upkeep::InFlight(_, kept) => *kept,
        }
    }

    /// Pages faulted in one by one so far because the kernel refused
    /// `MADV_POPULATE_WRITE` (before Linux 5.14); 0 where it works.
    pub fn pages_faulted_by_hand(&self) -> usize {
        self.kept().faulted_by_hand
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
        if let Upkeep::Thread(k) = &mut self.upkeep {
            k.stop();
        }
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

    #[inline]
    fn upkeep_in_flight(&mut self) {
        if let Upkeep::InFlight(pages, kept) = &mut self.upkeep {
            let at = self.data_offset + self.len as usize * RECORD_BYTES;
            if kept.due(pages, at, Pace::IN_FLIGHT) {
                kept.step(pages, at, Pace::IN_FLIGHT);
            }
        }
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
        // Before the map goes: the keeper works on it.
        if let Upkeep::Thread(k) = &mut self.upkeep {
            k.stop();
        }
        if !self.closed {
            let _ = self.map.flush_async();
        }
    }
}

/// Creates `path` (never through a link) with `size` bytes allocated on the
/// disk, or says there is no room; nothing is left behind on failure.
fn allocate(path: &Path, size: u64) -> Result<File, FlightLogError> {
    let io = |source| FlightLogError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    super::format::check_space(dir, size).map_err(|e| match e {
        FlightLogError::NoSpace {
            needed, available, ..
        } => FlightLogError::NoSpace {
            path: path.to_path_buf(),
            needed,
            available,
        },
        other => other,
    })?;
    let file = crate::files::open_no_follow(
        path,
        OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true),
    )
    .map_err(io)?;
    // SAFETY: an open descriptor; the length fits the file system's off_t.
    let rc = unsafe { libc::posix_fallocate(file.as_raw_fd(), 0, size as libc::off_t) };
    if rc == 0 {
        return Ok(file);
    }
    let _ = std::fs::remove_file(path);
    if rc == libc::ENOSPC {
        let available = super::format::available_bytes(dir).unwrap_or(0);
        return Err(FlightLogError::NoSpace {
            path: path.to_path_buf(),
            needed: size,
            available,
        });
    }
    Err(io(std::io::Error::from_raw_os_error(rc)))
}

/// The fixed header (see the module's table) and the JSON header after it.
fn write_fixed_header(map: &mut [u8], json: &[u8], capacity: u64, (changes, data): (usize, usize)) {
    map[0..8].copy_from_slice(&MAGIC);
    map[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    map[12..16].copy_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
    map[16..20].copy_from_slice(&(data as u32).to_le_bytes());
    map[20..24].copy_from_slice(&(json.len() as u32).to_le_bytes());
    map[OFF_CAPACITY..OFF_CAPACITY + 8].copy_from_slice(&capacity.to_le_bytes());
    map[OFF_CHANGES_AT..OFF_CHANGES_AT + 4].copy_from_slice(&(changes as u32).to_le_bytes());
    map[OFF_CHANGES_CAPACITY..OFF_CHANGES_CAPACITY + 4]
        .copy_from_slice(&(CHANGE_CAPACITY as u32).to_le_bytes());
    map[FIXED_HEADER..FIXED_HEADER + json.len()].copy_from_slice(json);
}

/// Who keeps the pages past the head: the step thread while an answer is
/// in flight (lockstep, where a third thread would take a CPU from the
/// round trip), a thread of the log's own otherwise.
fn upkeep_past_head(header: &LogHeader, pages: Pages, head: Kept) -> std::io::Result<Upkeep> {
    let dt_ns = match header.run.mode {
        Mode::Lockstep => return Ok(Upkeep::InFlight(pages, head)),
        Mode::Offline => 0,
        Mode::Realtime => header.run.dt_ns,
    };
    Ok(Upkeep::Thread(PageKeeper::start(
        pages,
        head,
        Pace::thread(dt_ns),
    )?))
}
