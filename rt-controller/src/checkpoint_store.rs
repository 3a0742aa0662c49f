//! Where the controller keeps its newest checkpoint so that the instance the supervisor starts
//! after a kill -9 can resume it: two slots in a file on tmpfs (`/dev/shm`, named after the
//! run), mapped shared, each guarded by a sequence word (odd while it is written).
//!
//! Why not the iceoryx2 topic alone: a late subscriber gets a publisher's history only when
//! that publisher next sends, and a killed publisher never sends again. The mapping outlives
//! the process that wrote it; the write is memory stores into locked, pre-faulted pages of a
//! tmpfs file (no system call, no allocation, no write-back), so it stays on the real-time
//! path. The file goes with the run's other `/dev/shm` files when the run ends.

use msgs::{ControllerCheckpoint, CHECKPOINT_VERSION};
use std::fs::OpenOptions;
use std::io;
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::sync::atomic::{fence, AtomicU64, Ordering};

#[repr(C)]
struct Slot {
    /// 0: never written; odd: being written (or its write failed); even: complete.
    seq: AtomicU64,
    ckpt: ControllerCheckpoint,
}

#[repr(C)]
struct Layout {
    magic: AtomicU64,
    slots: [Slot; 2],
}

/// Layout tag: another build's file is started over, not misread.
const MAGIC: u64 = 0x7175_6164_636b_0000 | CHECKPOINT_VERSION as u64;

pub struct CheckpointStore {
    map: *mut Layout,
    /// The slot the next write goes to (never the newest complete one).
    next: usize,
    /// Checkpoints written, and writes that failed (the state did not fit).
    pub written: u64,
    pub failed: u64,
}

// SAFETY: the mapping is owned by this value; the other process only ever reads it.
unsafe impl Send for CheckpointStore {}

impl CheckpointStore {
    /// Maps the store at `path`, creating it (mode 0600) or keeping what a dead instance left.
    /// Set-up only (it allocates and makes system calls).
    pub fn open(path: &Path) -> io::Result<Self> {
        let f = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .open(path)?;
        let len = std::mem::size_of::<Layout>();
        if f.metadata()?.len() != len as u64 {
            f.set_len(0)?;
            f.set_len(len as u64)?;
        }
        // SAFETY: a shared mapping of a file of exactly `len` bytes, checked above.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED | libc::MAP_POPULATE,
                f.as_raw_fd(),
                0,
            )
        };
        if p == libc::MAP_FAILED {
            return Err(io::Error::last_os_error());
        }
        let mut s = Self {
            map: p.cast::<Layout>(),
            next: 0,
            written: 0,
            failed: 0,
        };
        let l = s.layout();
        if l.magic.load(Ordering::Acquire) != MAGIC {
            for slot in &l.slots {
                slot.seq.store(0, Ordering::Relaxed);
            }
            l.magic.store(MAGIC, Ordering::Release);
        }
        s.next = match s.newest_slot() {
            Some((i, _)) => 1 - i,
            None => 0,
        };
        Ok(s)
    }

    fn layout(&self) -> &Layout {
        // SAFETY: mapped for the lifetime of `self`.
        unsafe { &*self.map }
    }

    /// Writes one checkpoint with `fill` (true: complete) into the older slot. Allocation- and
    /// system-call-free: the real-time path.
    pub fn write(&mut self, fill: impl FnOnce(&mut ControllerCheckpoint) -> bool) {
        // SAFETY: mapped for the lifetime of `self`; only this process writes it.
        let slot = unsafe { &mut (*self.map).slots[self.next] };
        let begin = (slot.seq.load(Ordering::Relaxed) | 1).wrapping_add(2);
        slot.seq.store(begin, Ordering::Relaxed);
        fence(Ordering::Release);
        let ok = fill(&mut slot.ckpt);
        if ok {
            slot.seq.store(begin + 1, Ordering::Release);
            self.next = 1 - self.next;
            self.written += 1;
        } else {
            self.failed += 1;
        }
    }

    /// The complete slot with the newest stamp, and its sequence word.
    fn newest_slot(&self) -> Option<(usize, u64)> {
        let l = self.layout();
        (0..2)
            .filter_map(|i| {
                let s = l.slots[i].seq.load(Ordering::Acquire);
                (s != 0 && s.is_multiple_of(2)).then_some((i, s))
            })
            .max_by_key(|(i, _)| l.slots[*i].ckpt.header.stamp_ns)
    }

    /// A copy of the newest complete checkpoint, if any (set-up of a restarted instance).
    pub fn newest(&self) -> Option<Box<ControllerCheckpoint>> {
        let (i, seq) = self.newest_slot()?;
        let slot = &self.layout().slots[i];
        let mut copy = Box::new(ControllerCheckpoint::EMPTY);
        // SAFETY: a plain-data copy out of the mapping; a concurrent write shows in `seq`.
        *copy = unsafe { std::ptr::read_volatile(&slot.ckpt) };
        fence(Ordering::Acquire);
        (slot.seq.load(Ordering::Relaxed) == seq).then_some(copy)
    }
}

impl Drop for CheckpointStore {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `open`, unmapped once.
        unsafe {
            libc::munmap(self.map.cast(), std::mem::size_of::<Layout>());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(stamp: u64) -> impl FnOnce(&mut ControllerCheckpoint) -> bool {
        move |c| {
            c.header.stamp_ns = stamp;
            c.len = 3;
            c.words[..3].copy_from_slice(&[stamp, 2, 3]);
            true
        }
    }

    #[test]
    fn the_newest_complete_checkpoint_survives_the_writer() {
        let d = tempfile::tempdir().expect("tempdir");
        let path = d.path().join("ckpt");
        {
            let mut s = CheckpointStore::open(&path).expect("store");
            assert!(s.newest().is_none());
            s.write(fill(10));
            s.write(fill(20));
            // A write that fails leaves the newest complete one.
            s.write(|c| {
                c.header.stamp_ns = 30;
                false
            });
            assert_eq!(s.newest().map(|c| c.header.stamp_ns), Some(20));
            // Dropped like a killed process: the file stays.
        }
        let mut again = CheckpointStore::open(&path).expect("reopen");
        let c = again.newest().expect("kept");
        assert_eq!((c.header.stamp_ns, c.state()), (20, &[20, 2, 3][..]));
        // The new writer never overwrites the newest first.
        again.write(fill(40));
        assert_eq!(again.newest().map(|c| c.header.stamp_ns), Some(40));
        drop(again);
        // A file of another size (another build) starts over.
        std::fs::write(&path, b"short").expect("write");
        let s = CheckpointStore::open(&path).expect("open");
        assert!(s.newest().is_none());
    }
}
