//! A counting global allocator: exact current and peak heap use, for the per-epoch
//! `peak_heap_bytes` metric (the paper's memory panel).
//!
//! [`CountingAlloc`] forwards every request to [`std::alloc::System`] and keeps two
//! process-wide counters: the bytes currently allocated and the largest value that count
//! has reached since the last [`reset_peak`]. It only counts when a binary registers it:
//!
//! ```
//! #[global_allocator]
//! static ALLOC: host_support::alloc_counter::CountingAlloc =
//!     host_support::alloc_counter::CountingAlloc;
//!
//! fn main() {
//!     host_support::alloc_counter::reset_peak();
//!     let v = vec![0u8; 1 << 20];
//!     assert!(host_support::alloc_counter::peak_bytes() >= v.len());
//! }
//! ```
//!
//! The `host-trainer` and `firmware-sim` binaries do this. In a program that does not (for example the unit
//! tests of this library), the counters stay at zero and [`is_active`] is false, so
//! callers can report "not measured" instead of a misleading 0.
//!
//! Cost: two relaxed atomic read-modify-writes per allocation, negligible next to the
//! allocation itself. Under concurrent allocation from several threads the peak is exact
//! for the sequence of counter updates, which may interleave slightly differently from
//! the allocator's own order; the error is bounded by the sizes of the allocations in
//! flight at that instant.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Bytes currently allocated through [`CountingAlloc`].
static CURRENT: AtomicUsize = AtomicUsize::new(0);
/// Largest value of [`CURRENT`] since the last [`reset_peak`].
static PEAK: AtomicUsize = AtomicUsize::new(0);
/// Set by the first allocation that goes through [`CountingAlloc`].
static ACTIVE: AtomicBool = AtomicBool::new(false);

/// A [`GlobalAlloc`] that counts the bytes it hands out, over the system allocator.
#[derive(Clone, Copy, Debug, Default)]
pub struct CountingAlloc;

#[inline]
fn record_alloc(size: usize) {
    let now = CURRENT.fetch_add(size, Ordering::Relaxed) + size;
    PEAK.fetch_max(now, Ordering::Relaxed);
    // A load first: after the first allocation this is a read of a shared cache line, not
    // a write to it.
    if !ACTIVE.load(Ordering::Relaxed) {
        ACTIVE.store(true, Ordering::Relaxed);
    }
}

#[inline]
fn record_dealloc(size: usize) {
    CURRENT.fetch_sub(size, Ordering::Relaxed);
}

// SAFETY: every method forwards to `System` with the caller's arguments unchanged, so the
// `GlobalAlloc` contract is `System`'s; the counters are only updated after a successful
// allocation and before the memory is returned, and never influence the result.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded unchanged; the caller upholds `alloc`'s contract.
        let ptr = unsafe { System.alloc(layout) };
        if !ptr.is_null() {
            record_alloc(layout.size());
        }
        ptr
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded unchanged; the caller upholds `alloc_zeroed`'s contract.
        let ptr = unsafe { System.alloc_zeroed(layout) };
        if !ptr.is_null() {
            record_alloc(layout.size());
        }
        ptr
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged; `ptr` was allocated by this allocator (hence by
        // `System`) with `layout`.
        unsafe { System.dealloc(ptr, layout) };
        record_dealloc(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: forwarded unchanged; the caller upholds `realloc`'s contract.
        let new_ptr = unsafe { System.realloc(ptr, layout, new_size) };
        if !new_ptr.is_null() {
            let old_size = layout.size();
            if new_size >= old_size {
                record_alloc(new_size - old_size);
            } else {
                record_dealloc(old_size - new_size);
            }
        }
        new_ptr
    }
}

/// Bytes currently allocated through the counting allocator.
pub fn current_bytes() -> usize {
    CURRENT.load(Ordering::Relaxed)
}

/// Largest number of bytes allocated at once since the last [`reset_peak`] (or since the
/// start of the process).
pub fn peak_bytes() -> usize {
    PEAK.load(Ordering::Relaxed)
}

/// Starts a new measurement window: the peak becomes the current use. Call it at the start
/// of each epoch and read [`peak_bytes`] at its end.
pub fn reset_peak() {
    PEAK.store(CURRENT.load(Ordering::Relaxed), Ordering::Relaxed);
}

/// Whether the counting allocator is registered as the global allocator of this process
/// (it has served at least one allocation).
pub fn is_active() -> bool {
    ACTIVE.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    // These tests call the allocator directly (it is not registered in the library's test
    // binary, see tests/alloc_counter.rs for that) and so must not run concurrently with
    // each other: they share the process-wide counters.
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn direct_calls_update_current_and_peak() {
        let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        let a = CountingAlloc;
        let before = current_bytes();
        reset_peak();
        let layout = Layout::from_size_align(4096, 8).unwrap();
        // SAFETY: a valid non-zero layout; the block is freed below with the same layout.
        unsafe {
            let p = a.alloc(layout);
            assert!(!p.is_null());
            assert_eq!(current_bytes(), before + 4096);
            assert!(peak_bytes() >= before + 4096);
            let q = a.realloc(p, layout, 10_000);
            assert!(!q.is_null());
            assert_eq!(current_bytes(), before + 10_000);
            let big = Layout::from_size_align(10_000, 8).unwrap();
            let q = a.realloc(q, big, 100);
            assert!(!q.is_null());
            assert_eq!(current_bytes(), before + 100);
            a.dealloc(q, Layout::from_size_align(100, 8).unwrap());
        }
        assert_eq!(current_bytes(), before);
        assert!(peak_bytes() >= before + 10_000);
        assert!(is_active());
    }

    #[test]
    fn reset_peak_starts_a_new_window() {
        let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        let a = CountingAlloc;
        let layout = Layout::from_size_align(1 << 16, 16).unwrap();
        // SAFETY: a valid layout, freed with the same layout.
        unsafe {
            let p = a.alloc_zeroed(layout);
            assert!(!p.is_null());
            assert_eq!(*p, 0);
            a.dealloc(p, layout);
        }
        assert!(peak_bytes() >= current_bytes() + (1 << 16));
        reset_peak();
        assert_eq!(peak_bytes(), current_bytes());
    }
}
