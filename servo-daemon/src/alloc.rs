//! A global allocator that counts the allocations made by the real-time loop thread, so the
//! daemon can report (and the tests assert) that the loop allocates nothing after start-up.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// The system allocator plus a counter for the loop thread.
pub struct CountingAlloc;

static LOOP_ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static IN_LOOP: Cell<bool> = const { Cell::new(false) };
}

#[inline]
fn count() {
    if IN_LOOP.try_with(|c| c.get()).unwrap_or(false) {
        LOOP_ALLOCS.fetch_add(1, Ordering::Relaxed);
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

/// Marks the calling thread as the loop thread from now on (or not).
pub fn set_loop_thread(on: bool) {
    IN_LOOP.with(|c| c.set(on));
}

/// Allocations made by the loop thread since it was marked.
pub fn loop_allocations() -> u64 {
    LOOP_ALLOCS.load(Ordering::Relaxed)
}
