//! The controller's global allocator: counts what the tick allocates, and serves the one small
//! allocation iceoryx2 0.10 makes per publish from a preallocated pool.
//!
//! mimic's own tick allocates nothing (the policy is tested with a counting allocator). But
//! iceoryx2 0.10's `Publisher::loan_uninit` creates one small reference-counted block (48 bytes)
//! per loan and frees it at send, and its public API has no way around that. Rather than let
//! that reach malloc inside the hard loop, allocations of at most [`BLOCK_SIZE`] bytes made
//! *inside a tick* come from a fixed pool of blocks carved once at start-up: a pop from a
//! lock-free stack, no lock, no syscall, constant time; freeing a pool block pushes it back.
//!
//! Two counters tell the truth in the report: `tick_system_allocations` — allocations inside
//! ticks that reached the system allocator (the target is 0) — and `tick_pool_allocations` —
//! the pool blocks iceoryx2 used (one per published action).
//!
//! A tick is the span between [`TickGuard::enter`] and its drop, on one thread; other threads
//! and code outside ticks use the system allocator as usual.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ptr::null_mut;
use std::sync::atomic::{AtomicPtr, AtomicU64, AtomicUsize, Ordering};

/// Largest allocation (bytes) served from the pool; alignment up to this size too.
pub const BLOCK_SIZE: usize = 64;
/// Blocks in the pool.
pub const POOL_BLOCKS: usize = 256;

#[repr(C, align(64))]
struct Block {
    next: *mut Block,
    _rest: [u8; BLOCK_SIZE - std::mem::size_of::<*mut Block>()],
}

static mut ARENA: [Block; POOL_BLOCKS] =
    [const { Block { next: null_mut(), _rest: [0; BLOCK_SIZE - std::mem::size_of::<*mut Block>()] } }; POOL_BLOCKS];
static FREE: AtomicPtr<Block> = AtomicPtr::new(null_mut());
static INITIALIZED: AtomicUsize = AtomicUsize::new(0);

static TICK_SYSTEM_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static TICK_POOL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // Const-initialized and without a destructor: reading it never allocates.
    static IN_TICK: Cell<bool> = const { Cell::new(false) };
}

fn arena_range() -> (usize, usize) {
    let start = std::ptr::addr_of!(ARENA) as usize;
    (start, start + POOL_BLOCKS * BLOCK_SIZE)
}

fn is_pool_block(ptr: *mut u8) -> bool {
    let (start, end) = arena_range();
    (start..end).contains(&(ptr as usize))
}

/// Threads the arena into the free list. Called once, before the first tick.
pub fn init_pool() {
    if INITIALIZED.swap(1, Ordering::AcqRel) == 1 {
        return;
    }
    // SAFETY: runs once (guarded above) before any block is handed out; builds the list in
    // place, then publishes its head.
    unsafe {
        let base = std::ptr::addr_of_mut!(ARENA) as *mut Block;
        for i in 0..POOL_BLOCKS {
            let next = if i + 1 < POOL_BLOCKS { base.add(i + 1) } else { null_mut() };
            (*base.add(i)).next = next;
        }
        FREE.store(base, Ordering::Release);
    }
}

fn pop() -> *mut u8 {
    // Only the tick's thread pops (pool blocks are handed out inside ticks only), so the head
    // cannot be popped and pushed back by someone else between the load and the exchange (no
    // ABA); concurrent pushes only make the exchange retry.
    let mut head = FREE.load(Ordering::Acquire);
    while !head.is_null() {
        // SAFETY: head is a block of the arena on the free list.
        let next = unsafe { (*head).next };
        match FREE.compare_exchange_weak(head, next, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => return head as *mut u8,
            Err(h) => head = h,
        }
    }
    null_mut()
}

fn push(ptr: *mut u8) {
    let block = ptr as *mut Block;
    let mut head = FREE.load(Ordering::Acquire);
    loop {
        // SAFETY: the block was handed out by pop and is being returned by its owner.
        unsafe { (*block).next = head };
        match FREE.compare_exchange_weak(head, block, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => return,
            Err(h) => head = h,
        }
    }
}

/// The allocator (install with `#[global_allocator]` in the binary).
pub struct TickAllocator;

unsafe impl GlobalAlloc for TickAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if IN_TICK.with(Cell::get) {
            if layout.size() <= BLOCK_SIZE && layout.align() <= BLOCK_SIZE {
                let p = pop();
                if !p.is_null() {
                    TICK_POOL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
                    return p;
                }
            }
            TICK_SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        System.alloc(layout)
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if is_pool_block(ptr) {
            push(ptr);
        } else {
            System.dealloc(ptr, layout)
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if is_pool_block(ptr) {
            // Move out of the pool: a pool block never grows in place.
            let new_layout = Layout::from_size_align_unchecked(new_size, layout.align());
            let new = self.alloc(new_layout);
            if !new.is_null() {
                std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
                push(ptr);
            }
            return new;
        }
        if IN_TICK.with(Cell::get) {
            TICK_SYSTEM_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        System.realloc(ptr, layout, new_size)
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

/// Allocations inside ticks that reached the system allocator (the target is zero).
pub fn tick_system_allocations() -> u64 {
    TICK_SYSTEM_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Pool blocks handed out inside ticks (iceoryx2's per-loan block).
pub fn tick_pool_allocations() -> u64 {
    TICK_POOL_ALLOCATIONS.load(Ordering::Relaxed)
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
        true
    } else {
        false
    }
}
