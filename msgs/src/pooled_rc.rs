//! [`PooledRc`]: a single-threaded reference-counted handle whose blocks are recycled through a
//! thread-local free list instead of going back to the global allocator.
//!
//! It is the `ArcThreadSafetyPolicy` of [`crate::transport::RtIpc`]. iceoryx2 0.10 wraps the
//! state of every loaned sample in that policy (`Publisher::loan_uninit` →
//! `ChunkMutSharedState::new`), and its own `ipc::Service` uses `Rc`, so each published message
//! costs one `malloc` + `free`. With `PooledRc` the block of the last message is reused by the
//! next one: after a set-up [`reserve`] (or a warm-up loan, see
//! [`crate::transport::prefill_publisher`]) steady-state publishing never touches the global
//! allocator.
//!
//! How it works:
//! * A block is `Inner<T> { count, value }`; its [`Layout`] (size + alignment) is its *size
//!   class*. Each thread has a fixed table of [`MAX_CLASSES`] classes, each an intrusive
//!   singly-linked list of free blocks (the link lives in the free block itself), so the pool
//!   never allocates bookkeeping memory of its own.
//! * `new` pops a block of its class, or allocates one from the global allocator when the list
//!   is empty. The drop of the last handle drops the value in place and pushes the block back.
//! * Free blocks go back to the global allocator only when the thread exits (or on [`trim`]).
//!   A handle dropped after its thread's pool was destroyed frees its block directly.
//! * Like `Rc` it is neither `Send` nor `Sync` (it holds a `NonNull`), so a handle is created,
//!   cloned and dropped on one thread, and the `Cell`s need no synchronisation.

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};
use std::alloc::{self, Layout};
use std::cell::Cell;
use std::fmt;
use std::marker::PhantomData;
use std::ops::Deref;
use std::ptr::{self, NonNull};

/// Size classes one thread pools. A block of a further class is allocated and freed through
/// the global allocator as `Rc` would (counted in [`PoolStats::system_frees`]).
pub const MAX_CLASSES: usize = 32;

/// The refcounted block. `repr(C)` keeps `count` (a `usize`) first, so every block is at least
/// one word large and word-aligned: room for the free-list link.
#[repr(C)]
struct Inner<T> {
    count: Cell<usize>,
    value: T,
}

/// What the first word of a free block holds.
struct FreeSlot {
    next: *mut FreeSlot,
}

/// One size class: its layout (align 0 = unused entry) and its free list.
struct Class {
    size: Cell<usize>,
    align: Cell<usize>,
    head: Cell<*mut FreeSlot>,
    free: Cell<usize>,
}

impl Class {
    const fn empty() -> Class {
        Class {
            size: Cell::new(0),
            align: Cell::new(0),
            head: Cell::new(ptr::null_mut()),
            free: Cell::new(0),
        }
    }

    fn is(&self, layout: Layout) -> bool {
        self.align.get() == layout.align() && self.size.get() == layout.size()
    }

    /// SAFETY (caller): `block` is a block of this class's layout, obtained from the global
    /// allocator, not in use by anything else (no live value, not on any list).
    unsafe fn push(&self, block: NonNull<u8>) {
        let slot = block.cast::<FreeSlot>().as_ptr();
        // SAFETY: the block is at least one word large and word-aligned (see `Inner`,
        // `reserve_layout`), and it is ours alone.
        unsafe {
            slot.write(FreeSlot {
                next: self.head.get(),
            })
        };
        self.head.set(slot);
        self.free.set(self.free.get() + 1);
    }

    fn pop(&self) -> Option<NonNull<u8>> {
        let slot = NonNull::new(self.head.get())?;
        // SAFETY: every slot on the list was written by `push` and is owned by the list.
        self.head.set(unsafe { slot.as_ptr().read() }.next);
        self.free.set(self.free.get() - 1);
        Some(slot.cast())
    }
}

/// Counters of the calling thread's pool (see [`stats`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Blocks taken from the global allocator (by `new` on an empty list, or by [`reserve`]).
    pub system_allocs: u64,
    /// `new` calls served from the free list.
    pub reuses: u64,
    /// Blocks put back on a free list by the drop of a last handle.
    pub returns: u64,
    /// Blocks given back to the global allocator ([`trim`], a full class table).
    pub system_frees: u64,
}

struct Pool {
    classes: [Class; MAX_CLASSES],
    stats: Cell<PoolStats>,
}

impl Pool {
    const fn new() -> Self {
        Self {
            classes: [const { Class::empty() }; MAX_CLASSES],
            stats: Cell::new(PoolStats {
                system_allocs: 0,
                reuses: 0,
                returns: 0,
                system_frees: 0,
            }),
        }
    }

    fn bump(&self, f: impl FnOnce(&mut PoolStats)) {
        let mut s = self.stats.get();
        f(&mut s);
        self.stats.set(s);
    }

    fn find(&self, layout: Layout) -> Option<&Class> {
        self.classes.iter().find(|c| c.is(layout))
    }

    fn find_or_add(&self, layout: Layout) -> Option<&Class> {
        if let Some(c) = self.find(layout) {
            return Some(c);
        }
        let c = self.classes.iter().find(|c| c.align.get() == 0)?;
        c.size.set(layout.size());
        c.align.set(layout.align());
        Some(c)
    }

    fn take(&self, layout: Layout) -> Option<NonNull<u8>> {
        let block = self.find(layout)?.pop()?;
        self.bump(|s| s.reuses += 1);
        Some(block)
    }

    /// SAFETY (caller): as [`Class::push`], for `layout`.
    unsafe fn give(&self, block: NonNull<u8>, layout: Layout) {
        match self.find_or_add(layout) {
            Some(c) => {
                // SAFETY: forwarded from the caller; `c` is the class of `layout`.
                unsafe { c.push(block) };
                self.bump(|s| s.returns += 1);
            }
            None => {
                // SAFETY: forwarded from the caller: allocated with `layout`, unused.
                unsafe { alloc::dealloc(block.as_ptr(), layout) };
                self.bump(|s| s.system_frees += 1);
            }
        }
    }

    fn trim(&self) -> usize {
        let mut n = 0;
        for c in &self.classes {
            if c.align.get() == 0 {
                continue;
            }
            // SAFETY: a used class holds a valid layout (it was copied from one).
            let layout = unsafe { Layout::from_size_align_unchecked(c.size.get(), c.align.get()) };
            while let Some(block) = c.pop() {
                // SAFETY: list blocks were allocated with the class layout and are unused.
                unsafe { alloc::dealloc(block.as_ptr(), layout) };
                n += 1;
            }
        }
        self.bump(|s| s.system_frees += n as u64);
        n
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.trim();
    }
}

thread_local! {
    // const-initialised: the first access registers the destructor (that may allocate once,
    // at set-up); afterwards an access is a plain TLS load.
    static POOL: Pool = const { Pool::new() };
}

/// A block for `layout`: from the thread's free list, else from the global allocator.
fn allocate(layout: Layout) -> Option<NonNull<u8>> {
    if let Ok(Some(block)) = POOL.try_with(|p| p.take(layout)) {
        return Some(block);
    }
    // SAFETY: `layout` has a non-zero size (it is at least one word, see `Inner`).
    let block = NonNull::new(unsafe { alloc::alloc(layout) })?;
    let _ = POOL.try_with(|p| p.bump(|s| s.system_allocs += 1));
    Some(block)
}

/// Puts an unused block back (or frees it once the thread's pool is gone).
///
/// SAFETY (caller): `block` was returned by [`allocate`] (or `reserve`) for `layout` and holds
/// no live value any more; nothing refers to it afterwards.
unsafe fn release(block: NonNull<u8>, layout: Layout) {
    // SAFETY: forwarded from the caller.
    if POOL.try_with(|p| unsafe { p.give(block, layout) }).is_err() {
        // SAFETY: forwarded from the caller; the pool cannot take it, so free it.
        unsafe { alloc::dealloc(block.as_ptr(), layout) };
    }
}

/// Why [`reserve_layout`] could not reserve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReserveError {
    /// Smaller or less aligned than a pointer: no `PooledRc` block has such a layout.
    NotABlockLayout,
    /// [`MAX_CLASSES`] other classes are already in use on this thread.
    TooManyClasses,
    OutOfMemory,
    /// Called while the thread is exiting.
    PoolGone,
}

/// Makes sure this thread's free list for blocks of `layout` holds at least `slots` blocks,
/// allocating the missing ones now. Returns how many were allocated. Call it at set-up.
pub fn reserve_layout(layout: Layout, slots: usize) -> Result<usize, ReserveError> {
    if layout.size() < size_of::<FreeSlot>() || layout.align() < align_of::<FreeSlot>() {
        return Err(ReserveError::NotABlockLayout);
    }
    POOL.try_with(|p| {
        let class = p.find_or_add(layout).ok_or(ReserveError::TooManyClasses)?;
        let mut added = 0;
        while class.free.get() < slots {
            // SAFETY: non-zero size (checked above).
            let block =
                NonNull::new(unsafe { alloc::alloc(layout) }).ok_or(ReserveError::OutOfMemory)?;
            // SAFETY: fresh block of `layout`, at least a word large and aligned (checked).
            unsafe { class.push(block) };
            p.bump(|s| s.system_allocs += 1);
            added += 1;
        }
        Ok(added)
    })
    .map_err(|_| ReserveError::PoolGone)?
}

/// [`reserve_layout`] for the blocks of `PooledRc<T>`.
pub fn reserve<T>(slots: usize) -> Result<usize, ReserveError> {
    reserve_layout(PooledRc::<T>::block_layout(), slots)
}

/// Free blocks of `layout` on this thread's list.
pub fn free_slots(layout: Layout) -> usize {
    POOL.try_with(|p| p.find(layout).map_or(0, |c| c.free.get()))
        .unwrap_or(0)
}

/// This thread's pool counters.
pub fn stats() -> PoolStats {
    POOL.try_with(|p| p.stats.get()).unwrap_or_default()
}

/// Gives every free block of this thread back to the global allocator; returns how many.
pub fn trim() -> usize {
    POOL.try_with(|p| p.trim()).unwrap_or(0)
}

/// Single-threaded reference-counted handle with pooled blocks (see the module docs).
///
/// Neither `Send` nor `Sync`, like `Rc`:
///
/// ```
/// fn local<T>(_: T) {}
/// local(msgs::pooled_rc::PooledRc::new(1u32));
/// ```
///
/// ```compile_fail
/// fn need_send<T: Send>(_: T) {}
/// need_send(msgs::pooled_rc::PooledRc::new(1u32));
/// ```
///
/// ```compile_fail
/// fn need_sync<T: Sync>(_: T) {}
/// need_sync(msgs::pooled_rc::PooledRc::new(1u32));
/// ```
pub struct PooledRc<T> {
    ptr: NonNull<Inner<T>>,
    /// Owns an `Inner<T>` (drop check); `NonNull` already makes the handle `!Send + !Sync`.
    _owns: PhantomData<Inner<T>>,
}

impl<T> PooledRc<T> {
    /// The layout of one block (the size class `PooledRc<T>` draws from).
    pub fn block_layout() -> Layout {
        Layout::new::<Inner<T>>()
    }

    /// Moves `value` into a block; gives `value` back if no memory could be had.
    pub fn try_new(value: T) -> Result<Self, T> {
        let layout = Self::block_layout();
        let Some(block) = allocate(layout) else {
            return Err(value);
        };
        let ptr = block.cast::<Inner<T>>();
        // SAFETY: `block` is an unused block of `Layout::new::<Inner<T>>()` that we own
        // exclusively (just popped or allocated); writing initialises it.
        unsafe {
            ptr.as_ptr().write(Inner {
                count: Cell::new(1),
                value,
            })
        };
        Ok(Self {
            ptr,
            _owns: PhantomData,
        })
    }

    /// Like `Rc::new`: aborts through `handle_alloc_error` when out of memory.
    pub fn new(value: T) -> Self {
        match Self::try_new(value) {
            Ok(v) => v,
            Err(_) => alloc::handle_alloc_error(Self::block_layout()),
        }
    }

    fn inner(&self) -> &Inner<T> {
        // SAFETY: the block stays initialised while any handle (this one) is alive.
        unsafe { self.ptr.as_ref() }
    }

    /// Handles to this value (like `Rc::strong_count`).
    pub fn count(this: &Self) -> usize {
        this.inner().count.get()
    }

    /// `true` when both handles share one value.
    pub fn ptr_eq(a: &Self, b: &Self) -> bool {
        a.ptr == b.ptr
    }
}

impl<T> Deref for PooledRc<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.inner().value
    }
}

impl<T> Clone for PooledRc<T> {
    fn clone(&self) -> Self {
        let c = &self.inner().count;
        // As `Rc`: an overflowing count would lead to a use after free; abort instead.
        let Some(n) = c.get().checked_add(1) else {
            std::process::abort()
        };
        c.set(n);
        Self {
            ptr: self.ptr,
            _owns: PhantomData,
        }
    }
}

impl<T> Drop for PooledRc<T> {
    fn drop(&mut self) {
        let c = &self.inner().count;
        let n = c.get() - 1;
        c.set(n);
        if n == 0 {
            // SAFETY: this was the last handle, so nothing else can reach the value; it was
            // initialised by `try_new` and is dropped exactly once, here. The value's own drop
            // may drop other `PooledRc`s: the pool holds no borrow across this call.
            unsafe { ptr::drop_in_place(&raw mut (*self.ptr.as_ptr()).value) };
            // SAFETY: the block came from `allocate` for this layout and holds nothing live.
            unsafe { release(self.ptr.cast(), Self::block_layout()) };
        }
    }
}

impl<T: fmt::Debug> fmt::Debug for PooledRc<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PooledRc")
            .field("count", &self.inner().count.get())
            .field("value", &self.inner().value)
            .finish()
    }
}

impl<T: Abandonable> Abandonable for PooledRc<T> {
    /// As iceoryx2's `SingleThreaded`: the last handle abandons the value in place (its
    /// system resources stay for a cleanup test to find) and the block is recycled; any other
    /// handle just gives up its count.
    unsafe fn abandon_in_place(this: NonNull<Self>) {
        // SAFETY: the caller passes a valid handle and forgets it afterwards.
        let this = unsafe { this.as_ref() };
        let c = &this.inner().count;
        if c.get() == 1 {
            c.set(0);
            // SAFETY: last handle: the value is reachable only through us; it is abandoned
            // (consumed) once and never touched again.
            unsafe {
                T::abandon_in_place(NonNull::new_unchecked(&raw mut (*this.ptr.as_ptr()).value))
            };
            // SAFETY: the block holds no live value any more; the caller forgets the handle.
            unsafe { release(this.ptr.cast(), Self::block_layout()) };
        } else {
            c.set(c.get() - 1);
        }
    }
}

/// The guard of [`PooledRc`]'s `lock`: single-threaded, so just a shared borrow.
pub struct PooledGuard<'parent, T>(&'parent T);

impl<T> Deref for PooledGuard<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.0
    }
}

impl<'parent, T: Send + Abandonable> LockGuard<'parent, T> for PooledGuard<'parent, T> {}

impl<T: Send + fmt::Debug + Abandonable> ArcSyncPolicy<T> for PooledRc<T> {
    type LockGuard<'parent>
        = PooledGuard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        PooledRc::try_new(value).map_err(|_| ArcSyncPolicyCreationError::InsufficientResources)
    }

    fn lock(&self) -> PooledGuard<'_, T> {
        PooledGuard(&self.inner().value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::rc::Rc;
    use std::sync::atomic::{AtomicU32, Ordering::Relaxed};
    use std::sync::Arc;

    /// Counts its drops (and abandons) in a shared cell.
    #[derive(Debug)]
    struct Counted {
        drops: Arc<AtomicU32>,
        abandons: Arc<AtomicU32>,
        tag: u64,
    }

    impl Drop for Counted {
        fn drop(&mut self) {
            self.drops.fetch_add(1, Relaxed);
        }
    }

    impl Abandonable for Counted {
        unsafe fn abandon_in_place(this: NonNull<Self>) {
            // SAFETY: the trait contract passes a valid value. Abandoning never runs `Drop`
            // (the two counter `Arc`s leak, a few bytes per test).
            let this = unsafe { this.as_ref() };
            this.abandons.fetch_add(1, Relaxed);
        }
    }

    fn counted(tag: u64) -> (Counted, Arc<AtomicU32>, Arc<AtomicU32>) {
        let d = Arc::new(AtomicU32::new(0));
        let a = Arc::new(AtomicU32::new(0));
        (
            Counted {
                drops: d.clone(),
                abandons: a.clone(),
                tag,
            },
            d,
            a,
        )
    }

    // Each test runs on its own thread (libtest), so the thread-local pool starts empty.

    #[test]
    fn drop_of_last_handle_drops_value_once_and_recycles_the_block() {
        let (v, drops, _) = counted(7);
        let a = PooledRc::new(v);
        let b = a.clone();
        let c = b.clone();
        assert_eq!(PooledRc::count(&a), 3);
        assert!(PooledRc::ptr_eq(&a, &c));
        assert_eq!(a.tag, 7);
        drop(a);
        drop(c);
        assert_eq!(drops.load(Relaxed), 0, "value dropped while a handle lives");
        assert_eq!(PooledRc::count(&b), 1);
        let layout = PooledRc::<Counted>::block_layout();
        assert_eq!(free_slots(layout), 0);
        drop(b);
        assert_eq!(drops.load(Relaxed), 1, "value dropped exactly once");
        assert_eq!(free_slots(layout), 1);
        let s = stats();
        assert_eq!((s.system_allocs, s.reuses, s.returns), (1, 0, 1));

        // The next value of the class reuses the block: same address, no new allocation.
        let (v2, drops2, _) = counted(8);
        let d = PooledRc::new(v2);
        assert_eq!(free_slots(layout), 0);
        assert_eq!(d.tag, 8);
        let s = stats();
        assert_eq!((s.system_allocs, s.reuses), (1, 1));
        drop(d);
        assert_eq!((drops.load(Relaxed), drops2.load(Relaxed)), (1, 1));
    }

    #[test]
    fn steady_state_after_reserve_never_allocates() {
        assert_eq!(reserve::<[u64; 5]>(3), Ok(3));
        assert_eq!(reserve::<[u64; 5]>(2), Ok(0), "already 3 free");
        let before = stats();
        for i in 0..1000u64 {
            let a = PooledRc::new([i; 5]);
            let b = PooledRc::new([i + 1; 5]);
            let c = a.clone();
            assert_eq!(c[0] + 1, b[0]);
        }
        let after = stats();
        assert_eq!(after.system_allocs, before.system_allocs);
        assert_eq!(after.reuses - before.reuses, 2000);
        assert_eq!(after.returns - before.returns, 2000);
        assert_eq!(free_slots(PooledRc::<[u64; 5]>::block_layout()), 3);
        assert_eq!(trim(), 3);
        assert_eq!(stats().system_frees, 3);
    }

    #[test]
    fn different_sizes_and_alignments_keep_their_own_classes() {
        #[repr(align(64))]
        #[derive(Debug, Clone, Copy, PartialEq)]
        struct Wide([u8; 3]);
        #[derive(Debug, Clone, Copy, PartialEq)]
        struct Zst;

        let small = PooledRc::new(1u8);
        let big = PooledRc::new([3u64; 40]);
        let wide = PooledRc::new(Wide([1, 2, 3]));
        let zst = PooledRc::new(Zst);
        let text = PooledRc::new(String::from("heap inside"));
        assert_eq!(wide.as_ref_addr() % 64, 0, "alignment kept");
        assert_eq!(*small, 1);
        assert_eq!(big[39], 3);
        assert_eq!(*wide, Wide([1, 2, 3]));
        assert_eq!(*zst, Zst);
        assert_eq!(text.as_str(), "heap inside");
        drop((small, big, wide, zst, text));
        for l in [
            PooledRc::<u8>::block_layout(),
            PooledRc::<[u64; 40]>::block_layout(),
            PooledRc::<Wide>::block_layout(),
            PooledRc::<String>::block_layout(),
        ] {
            assert_eq!(free_slots(l), 1, "{l:?}");
        }
        // Classes are keyed by size and alignment: the one-word Zst block is its own class.
        assert_ne!(
            PooledRc::<u8>::block_layout(),
            PooledRc::<Zst>::block_layout()
        );
        assert_eq!(free_slots(PooledRc::<Zst>::block_layout()), 1);
        // A wide value reuses its own 64-aligned block, never a smaller one.
        let wide2 = PooledRc::new(Wide([9, 9, 9]));
        assert_eq!(wide2.as_ref_addr() % 64, 0);
        assert_eq!(free_slots(PooledRc::<Wide>::block_layout()), 0);
        assert_eq!(free_slots(PooledRc::<[u64; 40]>::block_layout()), 1);
    }

    trait Addr {
        fn as_ref_addr(&self) -> usize;
    }
    impl<T> Addr for PooledRc<T> {
        fn as_ref_addr(&self) -> usize {
            &**self as *const T as usize
        }
    }

    #[test]
    fn nested_handles_drop_inner_values_from_inside_a_drop() {
        // The outer value's drop releases inner handles: re-entrant use of the pool.
        let (v, drops, _) = counted(1);
        let inner = PooledRc::new(v);
        let outer = PooledRc::new((inner.clone(), inner.clone(), PooledRc::new(5u32)));
        drop(inner);
        assert_eq!(PooledRc::count(&outer.0), 2);
        drop(outer);
        assert_eq!(drops.load(Relaxed), 1);
        // Three blocks (outer, inner, u32), all back on their lists. (The outer and the
        // inner block may share a class: both are one word plus three.)
        let s = stats();
        assert_eq!((s.system_allocs, s.returns, s.system_frees), (3, 3, 0));
        let classes = [
            PooledRc::<Counted>::block_layout(),
            PooledRc::<(PooledRc<Counted>, PooledRc<Counted>, PooledRc<u32>)>::block_layout(),
            PooledRc::<u32>::block_layout(),
        ];
        let mut free: usize = classes.iter().map(|l| free_slots(*l)).sum();
        if classes[0] == classes[1] {
            free -= free_slots(classes[0]);
        }
        assert_eq!(free, 3);
    }

    #[test]
    fn policy_new_lock_and_abandon() {
        let (v, drops, abandons) = counted(42);
        let p = <PooledRc<Counted> as ArcSyncPolicy<Counted>>::new(v).expect("new");
        let q = p.clone();
        assert_eq!(p.lock().tag, 42);
        {
            let g1 = q.lock();
            let g2 = q.lock();
            assert_eq!(g1.tag + g2.tag, 84);
        }
        // A shared handle: abandoning it only drops its count.
        q.abandon();
        assert_eq!(PooledRc::count(&p), 1);
        assert_eq!((drops.load(Relaxed), abandons.load(Relaxed)), (0, 0));
        // The last handle: the value is abandoned, not dropped, and the block recycled.
        p.abandon();
        assert_eq!((drops.load(Relaxed), abandons.load(Relaxed)), (0, 1));
        assert_eq!(free_slots(PooledRc::<Counted>::block_layout()), 1);
    }

    #[test]
    fn dropped_on_thread_exit_after_the_pool() {
        // A handle owned by another thread-local is dropped during thread teardown, possibly
        // after the pool: it must then free its block directly (no crash, no double free).
        thread_local! {
            static KEEP: std::cell::RefCell<Option<PooledRc<Vec<u8>>>> =
                const { std::cell::RefCell::new(None) };
        }
        std::thread::spawn(|| {
            let _ = reserve::<Vec<u8>>(2);
            KEEP.with(|k| *k.borrow_mut() = Some(PooledRc::new(vec![1, 2, 3])));
        })
        .join()
        .expect("thread exits cleanly");
    }

    #[test]
    fn reserve_refuses_non_block_layouts() {
        assert_eq!(
            reserve_layout(Layout::new::<u8>(), 1),
            Err(ReserveError::NotABlockLayout)
        );
        assert_eq!(
            reserve_layout(Layout::from_size_align(2, 1).unwrap(), 1),
            Err(ReserveError::NotABlockLayout)
        );
    }

    #[test]
    fn same_size_as_rc() {
        assert_eq!(size_of::<PooledRc<u64>>(), size_of::<Rc<u64>>());
    }
}
