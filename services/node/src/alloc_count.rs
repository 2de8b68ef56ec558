//! A global allocator that counts the heap allocations of each thread, for tests
//! that hold code to "no allocation in steady state". Install it in a test binary:
//!
//! ```ignore
//! #[global_allocator]
//! static A: pixelstage_node::alloc_count::Counting = pixelstage_node::alloc_count::Counting;
//! ```
//!
//! and compare [`count`] before and after the code under test.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

/// The counting allocator (the system allocator underneath).
pub struct Counting;

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        // SAFETY: the caller's layout goes to the system allocator as is.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: ptr came from System.alloc with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations this thread has made so far (while [`Counting`] is installed).
pub fn count() -> u64 {
    COUNT.with(|c| c.get())
}
