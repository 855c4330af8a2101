//! The log's resident pages: faulted in ahead of the writer and released
//! behind it, so that the step thread takes no page fault for the log (as
//! long as the upkeep keeps ahead of it) and the resident size stays flat
//! however long the run. A thread of the log's own does it ([`PageKeeper`]),
//! or in lockstep the step thread, a bounded piece while an answer is in
//! flight ([`Pace::IN_FLIGHT`]).
//!
//! The step thread stores records and their count (in the map, with
//! release ordering); the keeper reads that count and works around it.

use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use super::format::PAGE;
use super::record::RECORD_BYTES;

/// How far ahead the pages are kept, and how much one call does.
#[derive(Debug, Clone, Copy)]
pub(super) struct Pace {
    /// Faulted in ahead of the writer \[bytes\].
    pub ahead_bytes: usize,
    /// Faulted in per call at most \[bytes\].
    pub chunk_bytes: usize,
    /// Released per call, once this much lies far enough behind \[bytes\]:
    /// each release interrupts every CPU that runs the process (a TLB
    /// flush), so they come in batches.
    pub release_bytes: usize,
    /// Pages released are sent to the disk and dropped from the page cache
    /// (system calls that may wait on the disk's queue).
    pub write_back: bool,
}

/// The keeper thread's window ahead, in time: a page faulted in is dirty
/// (zeros), and one the kernel writes back before the writer reaches it
/// (`dirty_expire_centisecs`, 30 s by default) is write-protected again,
/// to be faulted by the step \[s\].
const THREAD_AHEAD_S: f64 = 2.0;

impl Pace {
    /// The keeper thread's, for a run of steps `dt_ns` apart (0: as fast
    /// as it goes, offline): [`THREAD_AHEAD_S`] of records ahead, between
    /// 1 MiB and 8 MiB (3.3 s at 10 kHz), 64 pages a call, so that a stop
    /// request is seen between calls.
    pub(super) fn thread(dt_ns: u64) -> Pace {
        const MIB: usize = 1024 * 1024;
        let ahead = if dt_ns == 0 {
            8 * MIB
        } else {
            let records = THREAD_AHEAD_S * 1e9 / dt_ns as f64;
            ((records * RECORD_BYTES as f64) as usize).clamp(MIB, 8 * MIB)
        };
        Pace {
            ahead_bytes: ahead,
            chunk_bytes: 64 * PAGE,
            release_bytes: MIB,
            write_back: true,
        }
    }

    /// The step thread's own, in lockstep while an answer is in flight: a
    /// lockstep run keeps both CPUs of a small machine busy, and a thread
    /// of its own would have to take one of them from the plant or the
    /// controller, stopping the round trip for as long as it runs (what it
    /// cost the rate: docs/benchmarks.md). A call has a fixed cost (the system calls)
    /// besides its pages: sixteen a call, faulted in or released, one call
    /// in 256 steps. The pages released stay in the page cache and reach
    /// the disk as usual.
    pub(super) const IN_FLIGHT: Pace = Pace {
        ahead_bytes: 256 * 1024,
        chunk_bytes: 16 * PAGE,
        release_bytes: 16 * PAGE,
        write_back: false,
    };
}

/// Written pages are unmapped once this far behind the writer \[bytes\].
/// They stay in the page cache, dirty, and reach the disk as usual.
const BEHIND_BYTES: usize = 1024 * 1024;
/// The keeper looks again after this long with nothing to do: the writer
/// moves at most a few MB in it (an offline run at full speed), far less
/// than the keeper's window.
const IDLE: Duration = Duration::from_millis(5);

/// Made writable again each time the keeper looks, just ahead of the
/// writer: 100 ms of records at 10 kHz, the keeper looking every 5 ms
/// \[bytes\].
const REDIRTY_BYTES: usize = 64 * PAGE;

/// `madvise` advice: fault the range in, writable (Linux 5.14).
const MADV_POPULATE_WRITE: libc::c_int = 23;

/// The mapped log, as the keeper sees it: raw, because the step thread
/// writes into the same pages meanwhile (never the same bytes: the keeper
/// only advises the kernel).
#[derive(Clone, Copy)]
pub(super) struct Pages {
    base: *mut u8,
    len: usize,
    fd: RawFd,
    /// The count of records complete, in the header.
    committed: *const AtomicU64,
    data_offset: usize,
}

// SAFETY: the keeper touches the map through madvise, the atomic counter
// and (before Linux 5.14) an atomic add of zero to the first word of a page
// ahead of the writer; the writer that owns it stops the keeper before
// unmapping it.
unsafe impl Send for Pages {}

impl Pages {
    /// # Safety
    /// `base..base + len` is a shared mapping of `fd` from its first byte,
    /// with the records' count at `committed_at`, and outlives every use.
    pub(super) unsafe fn new(
        base: *mut u8,
        len: usize,
        fd: RawFd,
        committed_at: usize,
        data_offset: usize,
    ) -> Pages {
        Pages {
            base,
            len,
            fd,
            committed: base.add(committed_at) as *const AtomicU64,
            data_offset,
        }
    }

    /// The byte the writer stores next.
    pub(super) fn writer_at(&self) -> usize {
        // SAFETY: an 8-aligned counter inside the map, only ever accessed atomically.
        let n = unsafe { &*self.committed }.load(Ordering::Acquire);
        self.data_offset + n as usize * RECORD_BYTES
    }
}

/// How far the pages are kept: what the keeper did so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Kept {
    /// Bytes from the map's start faulted in (or passed by the writer).
    pub faulted_to: usize,
    /// Bytes from the map's start released (the header's page never is).
    pub released_to: usize,
    /// Pages faulted in one by one, where the kernel refused to populate.
    pub faulted_by_hand: usize,
    /// The last batch released, sent to the disk then: dropped from the
    /// page cache with the next one.
    pub written_from: usize,
}

impl Kept {
    pub(super) fn new(data_offset: usize) -> Kept {
        Kept {
            faulted_to: data_offset,
            // The header's page is written every step (the count): never released.
            released_to: data_offset.div_ceil(PAGE) * PAGE,
            faulted_by_hand: 0,
            written_from: data_offset.div_ceil(PAGE) * PAGE,
        }
    }

    /// Faults the map in, writable, up to byte `target`, in one call where
    /// the kernel can (Linux 5.14+), else page by page.
    pub(super) fn populate(&mut self, pages: &Pages, target: usize) {
        let target = target.min(pages.len);
        if target <= self.faulted_to {
            return;
        }
        // madvise wants a page-aligned start, and the last call may have
        // stopped mid-page (at a record's end).
        let start = self.faulted_to / PAGE * PAGE;
        read_ahead(pages, start, target);
        // SAFETY: a page-aligned range inside the map (the map is page-aligned).
        let rc = unsafe {
            libc::madvise(
                pages.base.add(start) as *mut libc::c_void,
                target - start,
                MADV_POPULATE_WRITE,
            )
        };
        if rc == 0 {
            self.faulted_to = target;
        }
        // A page the last call stopped in is in already (faulted in, or
        // written by the writer): by hand from the next page on.
        self.faulted_to = self.faulted_to.div_ceil(PAGE) * PAGE;
        while self.faulted_to < target {
            self.faulted_by_hand += 1;
            // An atomic add of zero: a write, so the page is faulted in
            // writable, that cannot lose a byte the writer stores meanwhile.
            // SAFETY: a page's first word inside the map, ahead of the writer.
            unsafe {
                let word = pages.base.add(self.faulted_to) as *const AtomicU64;
                (*word).fetch_add(0, Ordering::Relaxed);
            }
            self.faulted_to += PAGE;
        }
        self.faulted_to = self.faulted_to.min(pages.len);
    }

    /// Makes the pages the writer reaches next, and the header's first
    /// (the count), writable again where the kernel wrote them back: when
    /// the log's file is due for write-back (its oldest dirty page older
    /// than `dirty_expire_centisecs`), the kernel writes every dirty page
    /// of it, the window ahead included, and write-protects them; the
    /// writer would take a fault on each. Present and writable pages cost
    /// only the walk over their entries.
    pub(super) fn redirty(&self, pages: &Pages, at: usize) {
        let start = at / PAGE * PAGE;
        let end = (start + REDIRTY_BYTES).min(self.faulted_to);
        for (from, to) in [(0, PAGE), (start, end)] {
            if to > from {
                // SAFETY: a page-aligned range inside the map, faulted in already.
                unsafe {
                    libc::madvise(
                        pages.base.add(from) as *mut libc::c_void,
                        to - from,
                        MADV_POPULATE_WRITE,
                    );
                }
            }
        }
    }

    /// There is upkeep to do around the writer at byte `at`: less than
    /// half of `pace`'s window ahead is faulted in, or a batch behind
    /// waits to be released.
    #[inline]
    pub(super) fn due(&self, pages: &Pages, at: usize, pace: Pace) -> bool {
        self.faulted_to < (at + pace.ahead_bytes / 2).min(pages.len)
            || at.saturating_sub(BEHIND_BYTES) >= self.released_to + pace.release_bytes
    }

    /// One piece of the upkeep around the writer at byte `at`: a chunk
    /// faulted in ahead, or the pages far enough behind released. Returns
    /// whether there was anything to do.
    pub(super) fn step(&mut self, pages: &Pages, at: usize, pace: Pace) -> bool {
        // Releasing first: a writer faster than the upkeep (an offline run
        // at full speed) would otherwise keep it faulting in forever and
        // the resident size would grow with the run.
        let behind = at.saturating_sub(BEHIND_BYTES) / PAGE * PAGE;
        if behind >= self.released_to + pace.release_bytes {
            let behind = behind.min(self.released_to + pace.release_bytes);
            // Shared file pages: unmapping keeps their data in the page cache.
            // SAFETY: a page-aligned range inside the map that no record uses again.
            unsafe {
                libc::madvise(
                    pages.base.add(self.released_to) as *mut libc::c_void,
                    behind - self.released_to,
                    libc::MADV_DONTNEED,
                );
            }
            if pace.write_back {
                write_back_and_drop(pages, self.written_from, self.released_to, behind);
            }
            self.written_from = self.released_to;
            self.released_to = behind;
            return true;
        }
        // The writer ran past what was faulted in: it took those faults
        // itself, and the upkeep goes on from where it is.
        self.faulted_to = self.faulted_to.max(at.min(pages.len));
        let ahead = (at + pace.ahead_bytes).min(pages.len);
        if self.faulted_to < ahead {
            let start = self.faulted_to / PAGE * PAGE;
            self.populate(pages, ahead.min(start + pace.chunk_bytes));
            return true;
        }
        false
    }
}

/// Starts writing the batch `from..to` just released to the disk, and
/// drops the one before it, `dropped..from`, from the page cache once on
/// the disk: a streaming writer's pages freed this way are the ones the
/// kernel hands out next, already backed by the host, where fresh memory
/// costs several times more to fault in; and a long run does not fill the
/// page cache with its log.
fn write_back_and_drop(pages: &Pages, dropped: usize, from: usize, to: usize) {
    // SAFETY: a write-back request on the log's own descriptor.
    unsafe {
        libc::sync_file_range(
            pages.fd,
            from as libc::off64_t,
            (to - from) as libc::off64_t,
            libc::SYNC_FILE_RANGE_WRITE,
        );
    }
    if from > dropped {
        advise(pages, dropped, from, libc::POSIX_FADV_DONTNEED);
    }
}

/// `posix_fadvise` over the file's bytes `from..to`. A refusal costs only
/// what the advice was to spare.
fn advise(pages: &Pages, from: usize, to: usize, advice: libc::c_int) {
    // SAFETY: advice on the log's own descriptor; no memory is touched.
    unsafe {
        libc::posix_fadvise(
            pages.fd,
            from as libc::off_t,
            (to - from) as libc::off_t,
            advice,
        );
    }
}

/// Reads the pages from byte `from` (page-aligned) up to byte `target`
/// into the page cache (`POSIX_FADV_WILLNEED`: a page of the preallocated
/// file is "read" as zeros) before they are faulted in. A fault on a page
/// that is not in the cache makes the kernel read around it, allocating
/// and zeroing its whole read-ahead window at once (`read_ahead_kb`, often
/// several MiB); the map is advised `MADV_RANDOM` past the head, so that a
/// fault reads no more than its page, and this reads exactly the range.
fn read_ahead(pages: &Pages, from: usize, target: usize) {
    let to = (target.div_ceil(PAGE) * PAGE).min(pages.len);
    if to > from {
        // The map starts at the file's first byte.
        advise(pages, from, to, libc::POSIX_FADV_WILLNEED);
    }
}

/// What the keeper thread shares with the writer.
#[derive(Default)]
struct Shared {
    stop: AtomicBool,
    faulted_to: AtomicUsize,
    released_to: AtomicUsize,
    faulted_by_hand: AtomicUsize,
    /// The keeper's thread id, once it runs (0 before).
    tid: AtomicU64,
}

/// The keeper thread, working past the log's head until it is stopped.
pub(super) struct PageKeeper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl PageKeeper {
    /// Starts keeping `pages` from `kept` on, at `pace`.
    pub(super) fn start(pages: Pages, mut kept: Kept, pace: Pace) -> std::io::Result<PageKeeper> {
        let shared = Arc::new(Shared::default());
        let publish = |s: &Shared, k: &Kept| {
            s.faulted_to.store(k.faulted_to, Ordering::Relaxed);
            s.released_to.store(k.released_to, Ordering::Relaxed);
            s.faulted_by_hand
                .store(k.faulted_by_hand, Ordering::Release);
        };
        publish(&shared, &kept);
        let s = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("qrm-log-keeper".into())
            .spawn(move || {
                // SAFETY: plain syscall.
                s.tid
                    .store(unsafe { libc::gettid() } as u64, Ordering::Release);
                let pages = pages;
                while !s.stop.load(Ordering::Acquire) {
                    if kept.step(&pages, pages.writer_at(), pace) {
                        publish(&s, &kept);
                    } else {
                        kept.redirty(&pages, pages.writer_at());
                        std::thread::park_timeout(IDLE);
                    }
                }
            })?;
        Ok(PageKeeper {
            shared,
            thread: Some(thread),
        })
    }

    /// What the keeper did so far.
    pub(super) fn kept(&self) -> Kept {
        let s = &self.shared;
        let faulted_by_hand = s.faulted_by_hand.load(Ordering::Acquire);
        let released_to = s.released_to.load(Ordering::Relaxed);
        Kept {
            faulted_to: s.faulted_to.load(Ordering::Relaxed),
            released_to,
            faulted_by_hand,
            // Not shared: the keeper's own bookkeeping.
            written_from: released_to,
        }
    }

    /// Keeps the keeper off `cpus` (the step thread's), where another CPU
    /// is allowed; else leaves it where it may run.
    pub(super) fn keep_off(&self, cpus: &[usize]) -> std::io::Result<()> {
        if cpus.is_empty() {
            return Ok(());
        }
        let tid = self.tid();
        // The keeper's own set: the caller's may be pinned already.
        let others: Vec<usize> = crate::rt::thread_cpus(tid)
            .into_iter()
            .filter(|c| !cpus.contains(c))
            .collect();
        if others.is_empty() {
            return Ok(());
        }
        crate::rt::set_thread_affinity(tid, &others)
    }

    /// The keeper's thread id (waiting for the thread to have started).
    pub(super) fn tid(&self) -> libc::pid_t {
        loop {
            match self.shared.tid.load(Ordering::Acquire) {
                0 => std::thread::yield_now(),
                t => return t as libc::pid_t,
            }
        }
    }

    /// Stops the thread and waits for it: after this nothing touches the map.
    pub(super) fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

impl Drop for PageKeeper {
    fn drop(&mut self) {
        self.stop();
    }
}
