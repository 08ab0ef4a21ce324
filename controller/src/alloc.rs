//! The controller's global allocator: counts what the tick allocates, and serves the small
//! allocations the loop's thread still makes after start-up from preallocated pools.
//!
//! mimic's own tick allocates nothing (the policy is tested with a counting allocator). But
//! iceoryx2 0.10 allocates in code the loop must call: `Publisher::loan_uninit` creates one small
//! reference-counted block (48 bytes) per loan and frees it at send, and a port connecting to a
//! new peer (a `trainer push`, a telemetry reader) formats segment names and builds its
//! connection on the heap; its public API has no way around either. Rather than let that reach
//! malloc on the real-time thread, allocations of at most [`HUGE_BLOCK`] bytes made inside a
//! tick, or anywhere on the loop's thread once it runs ([`LoopGuard`]), come from three fixed
//! pools of blocks carved once at start-up: a pop from a lock-free stack, no lock, no syscall,
//! constant time; freeing a pool block pushes it back.
//!
//! The counters tell the truth in the report: `tick_system_allocations` — allocations inside
//! ticks that reached the system allocator (the target is 0) —, `tick_pool_allocations` — the
//! pool blocks iceoryx2 used in ticks (one per published action) —, and the loop thread's
//! `loop_system_allocations` (target 0) and `loop_pool_allocations` outside ticks.
//!
//! A tick is the span between [`TickGuard::enter`] and its drop, on one thread; other threads
//! and code outside ticks and loops use the system allocator as usual.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, UnsafeCell};
use std::ptr::null_mut;
use std::sync::atomic::{AtomicPtr, AtomicU64, AtomicUsize, Ordering};

/// Largest allocation (bytes) served from the small pool; alignment up to this size too.
pub const BLOCK_SIZE: usize = 64;
/// Blocks in the small pool.
pub const POOL_BLOCKS: usize = 256;
/// Largest allocation (bytes) served from the large pool (alignment up to [`BLOCK_SIZE`]):
/// above the largest iceoryx2 makes when a port connects.
pub const LARGE_BLOCK: usize = 512;
/// Blocks in the large pool: the connections of many peers at once.
pub const LARGE_BLOCKS: usize = 256;
/// Largest allocation (bytes) served from the huge pool: a port's connection tables.
pub const HUGE_BLOCK: usize = 4096;
/// Blocks in the huge pool.
pub const HUGE_BLOCKS: usize = 32;

#[repr(C, align(64))]
struct Arena<const BYTES: usize>(UnsafeCell<[u8; BYTES]>);

// SAFETY: the arena's bytes are only reached through the pool's free list, which hands each
// block to one owner at a time.
unsafe impl<const BYTES: usize> Sync for Arena<BYTES> {}

static SMALL_ARENA: Arena<{ BLOCK_SIZE * POOL_BLOCKS }> = Arena(UnsafeCell::new([0; BLOCK_SIZE * POOL_BLOCKS]));
static LARGE_ARENA: Arena<{ LARGE_BLOCK * LARGE_BLOCKS }> = Arena(UnsafeCell::new([0; LARGE_BLOCK * LARGE_BLOCKS]));
static HUGE_ARENA: Arena<{ HUGE_BLOCK * HUGE_BLOCKS }> = Arena(UnsafeCell::new([0; HUGE_BLOCK * HUGE_BLOCKS]));

/// A pool of equal blocks in an arena, threaded on a lock-free free list (the first word of a
/// free block points to the next).
struct Pool {
    free: AtomicPtr<u8>,
    base: fn() -> *mut u8,
    block: usize,
    blocks: usize,
}

static SMALL: Pool = Pool {
    free: AtomicPtr::new(null_mut()),
    base: || SMALL_ARENA.0.get().cast(),
    block: BLOCK_SIZE,
    blocks: POOL_BLOCKS,
};
static LARGE: Pool = Pool {
    free: AtomicPtr::new(null_mut()),
    base: || LARGE_ARENA.0.get().cast(),
    block: LARGE_BLOCK,
    blocks: LARGE_BLOCKS,
};
static HUGE: Pool = Pool {
    free: AtomicPtr::new(null_mut()),
    base: || HUGE_ARENA.0.get().cast(),
    block: HUGE_BLOCK,
    blocks: HUGE_BLOCKS,
};
/// The pools, smallest blocks first.
static POOLS: [&Pool; 3] = [&SMALL, &LARGE, &HUGE];
static INITIALIZED: AtomicUsize = AtomicUsize::new(0);

static TICK_SYSTEM_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static TICK_POOL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static LOOP_SYSTEM_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static LOOP_POOL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static LOOP_SYSTEM_LARGEST: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Const-initialized and without a destructor: reading them never allocates.
    static IN_TICK: Cell<bool> = const { Cell::new(false) };
    static IN_LOOP: Cell<bool> = const { Cell::new(false) };
}

impl Pool {
    fn contains(&self, ptr: *mut u8) -> bool {
        let start = (self.base)() as usize;
        (start..start + self.block * self.blocks).contains(&(ptr as usize))
    }

    fn fits(&self, layout: Layout) -> bool {
        layout.size() <= self.block && layout.align() <= BLOCK_SIZE
    }

    /// Threads the arena into the free list; once, before any block is handed out.
    fn init(&self) {
        let base = (self.base)();
        // SAFETY: no block is handed out yet; each write stays inside the arena, at a block's
        // start, which is aligned for a pointer.
        unsafe {
            for i in 0..self.blocks {
                let next = if i + 1 < self.blocks { base.add((i + 1) * self.block) } else { null_mut() };
                base.add(i * self.block).cast::<*mut u8>().write(next);
            }
        }
        self.free.store(base, Ordering::Release);
    }

    fn pop(&self) -> *mut u8 {
        // Only the loop's thread pops (blocks are handed out inside its ticks and loop only),
        // so the head cannot be popped and pushed back by someone else between the load and the
        // exchange (no ABA); concurrent pushes only make the exchange retry.
        let mut head = self.free.load(Ordering::Acquire);
        while !head.is_null() {
            // SAFETY: head is a free block of the arena; its first word is the next one.
            let next = unsafe { head.cast::<*mut u8>().read() };
            match self.free.compare_exchange_weak(head, next, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => return head,
                Err(h) => head = h,
            }
        }
        null_mut()
    }

    fn push(&self, block: *mut u8) {
        let mut head = self.free.load(Ordering::Acquire);
        loop {
            // SAFETY: the block was handed out by pop and is being returned by its owner.
            unsafe { block.cast::<*mut u8>().write(head) };
            match self.free.compare_exchange_weak(head, block, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => return,
                Err(h) => head = h,
            }
        }
    }
}

/// Threads the arenas into their free lists. Called once, before the first tick.
pub fn init_pool() {
    if INITIALIZED.swap(1, Ordering::AcqRel) == 1 {
        return;
    }
    for pool in POOLS {
        pool.init();
    }
}

/// A block of the smallest pool that fits `layout` and has one free; null otherwise.
fn pool_alloc(layout: Layout) -> *mut u8 {
    for pool in POOLS {
        if pool.fits(layout) {
            let p = pool.pop();
            if !p.is_null() {
                return p;
            }
        }
    }
    null_mut()
}

/// Gives a pool block back; false if `ptr` is not one.
fn pool_free(ptr: *mut u8) -> bool {
    for pool in POOLS {
        if pool.contains(ptr) {
            pool.push(ptr);
            return true;
        }
    }
    false
}

/// Serves `layout` from a pool when this thread is in a tick or its loop, counting where it
/// went; null when it must go to the system allocator (counted as such).
fn pooled_alloc(layout: Layout) -> *mut u8 {
    let (in_tick, in_loop) = (IN_TICK.with(Cell::get), IN_LOOP.with(Cell::get));
    if !in_tick && !in_loop {
        return null_mut();
    }
    let p = pool_alloc(layout);
    let counter = match (p.is_null(), in_tick) {
        (false, true) => &TICK_POOL_ALLOCATIONS,
        (false, false) => &LOOP_POOL_ALLOCATIONS,
        (true, true) => &TICK_SYSTEM_ALLOCATIONS,
        (true, false) => &LOOP_SYSTEM_ALLOCATIONS,
    };
    counter.fetch_add(1, Ordering::Relaxed);
    if p.is_null() && in_loop {
        LOOP_SYSTEM_LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
    }
    if p.is_null() && in_tick && in_loop {
        // A tick's system allocation is the loop's too.
        LOOP_SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
    p
}

/// The allocator (install with `#[global_allocator]` in the binary).
pub struct TickAllocator;

unsafe impl GlobalAlloc for TickAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = pooled_alloc(layout);
        if p.is_null() {
            System.alloc(layout)
        } else {
            p
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if !pool_free(ptr) {
            System.dealloc(ptr, layout)
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let new_layout = Layout::from_size_align_unchecked(new_size, layout.align());
        let from_pool = POOLS.iter().any(|pool| pool.contains(ptr));
        // A pool block never grows in place; a system block grown in the loop moves to a pool.
        let new = if from_pool { self.alloc(new_layout) } else { pooled_alloc(new_layout) };
        if new.is_null() {
            return if from_pool { new } else { System.realloc(ptr, layout, new_size) };
        }
        std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
        self.dealloc(ptr, layout);
        new
    }
}

/// Marks the current thread as inside a tick until dropped.
pub struct TickGuard(());

impl TickGuard {
    /// Enters a tick.
    #[inline]
    pub fn enter() -> TickGuard {
        IN_TICK.with(|t| t.set(true));
        TickGuard(())
    }
}

impl Drop for TickGuard {
    #[inline]
    fn drop(&mut self) {
        IN_TICK.with(|t| t.set(false));
    }
}

/// Marks the current thread as the running loop's until dropped: its allocations then come from
/// the pools, and those that cannot are counted ([`loop_system_allocations`]).
pub struct LoopGuard(());

impl LoopGuard {
    /// Enters the loop (after start-up; the pools are initialized here if they were not).
    pub fn enter() -> LoopGuard {
        init_pool();
        IN_LOOP.with(|t| t.set(true));
        LoopGuard(())
    }
}

impl Drop for LoopGuard {
    fn drop(&mut self) {
        IN_LOOP.with(|t| t.set(false));
    }
}

/// Allocations inside ticks that reached the system allocator (the target is zero).
pub fn tick_system_allocations() -> u64 {
    TICK_SYSTEM_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Pool blocks handed out inside ticks (iceoryx2's per-loan block).
pub fn tick_pool_allocations() -> u64 {
    TICK_POOL_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Allocations of the loop's thread (ticks included) that reached the system allocator (the
/// target is zero): a pool ran dry, or a block was larger than [`HUGE_BLOCK`].
pub fn loop_system_allocations() -> u64 {
    LOOP_SYSTEM_ALLOCATIONS.load(Ordering::Relaxed)
}

/// The largest allocation of the loop's thread that reached the system allocator (bytes; 0:
/// none), to tell a block too large for the pools from a pool run dry.
pub fn loop_system_largest() -> usize {
    LOOP_SYSTEM_LARGEST.load(Ordering::Relaxed)
}

/// Pool blocks handed out on the loop's thread outside ticks (iceoryx2's connections to new
/// peers, the telemetry's loans, log lines).
pub fn loop_pool_allocations() -> u64 {
    LOOP_POOL_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Whether this binary's global allocator is the [`TickAllocator`] (the counters only count
/// then): a one-byte allocation inside a tick must move a counter.
pub fn counting_is_active() -> bool {
    init_pool();
    let (pool, system) = (tick_pool_allocations(), tick_system_allocations());
    {
        let _tick = TickGuard::enter();
        drop(std::hint::black_box(Box::new(0u8)));
    }
    // Not a real tick allocation: take it back out of whichever counter it moved.
    if tick_pool_allocations() > pool {
        TICK_POOL_ALLOCATIONS.fetch_sub(1, Ordering::Relaxed);
        true
    } else if tick_system_allocations() > system {
        TICK_SYSTEM_ALLOCATIONS.fetch_sub(1, Ordering::Relaxed);
        if IN_LOOP.with(Cell::get) {
            LOOP_SYSTEM_ALLOCATIONS.fetch_sub(1, Ordering::Relaxed);
        }
        true
    } else {
        false
    }
}
