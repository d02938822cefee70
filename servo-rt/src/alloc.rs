//! A global allocator that counts the allocations of marked threads, so a binary can report
//! (and a test assert) that its real-time thread allocates nothing after start-up.
//!
//! Install it with `#[global_allocator] static A: servo_rt::alloc::CountingAlloc =
//! servo_rt::alloc::CountingAlloc;`, mark the thread with [`count_this_thread`] when its
//! start-up is over, and read [`counted`].

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// The system allocator plus a counter for the marked threads.
pub struct CountingAlloc;

static COUNTED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static MARKED: Cell<bool> = const { Cell::new(false) };
}

#[inline]
fn count() {
    if MARKED.try_with(|c| c.get()).unwrap_or(false) {
        COUNTED.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; the counter has no effect on the memory.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Counts the calling thread's allocations from now on (`true`) or stops (`false`).
pub fn count_this_thread(on: bool) {
    MARKED.with(|c| c.set(on));
}

/// Allocations made by marked threads so far (only meaningful where [`CountingAlloc`] is
/// the global allocator).
pub fn counted() -> u64 {
    COUNTED.load(Ordering::Relaxed)
}
