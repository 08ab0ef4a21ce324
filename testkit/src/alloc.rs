//! A global allocator that counts the allocations of each thread, for the tests and benches
//! that prove a loop allocates nothing:
//!
//! ```text
//! #[global_allocator]
//! static GLOBAL: testkit::CountingAllocator = testkit::CountingAllocator;
//!
//! let before = testkit::thread_allocations();
//! // … the code under test, on this thread …
//! assert_eq!(testkit::thread_allocations() - before, 0);
//! ```
//!
//! Per thread, so that a harness thread or a helper thread allocating at the same time is not
//! counted against the loop under test.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // Const-initialized: reading it neither allocates nor initializes lazily, which would recurse.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting every `alloc` and `realloc` of the calling thread.
pub struct CountingAllocator;

// SAFETY: forwards every call to the system allocator; the counter is a const thread-local Cell,
// which does not allocate (`try_with` only fails while the thread is being torn down).
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[inline]
fn count() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

/// How many times the calling thread has allocated (or reallocated) since it started, when
/// [`CountingAllocator`] is the global allocator; always 0 otherwise.
pub fn thread_allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[global_allocator]
    static GLOBAL: CountingAllocator = CountingAllocator;

    #[test]
    fn every_allocation_of_this_thread_is_counted_and_no_other_threads() {
        let before = thread_allocations();
        let mut v: Vec<u64> = Vec::with_capacity(1);
        v.extend([1, 2, 3]);
        std::hint::black_box(&v);
        // One allocation, one reallocation.
        assert_eq!(thread_allocations() - before, 2);
        let before = thread_allocations();
        std::thread::scope(|s| {
            s.spawn(|| std::hint::black_box(vec![0u8; 64]));
        });
        let spawned = thread_allocations() - before;
        let before = thread_allocations();
        std::thread::scope(|s| {
            s.spawn(|| {
                for _ in 0..100 {
                    std::hint::black_box(vec![0u8; 64]);
                }
            });
        });
        assert_eq!(thread_allocations() - before, spawned, "the other thread's allocations are its own");
    }
}
