//! The counting allocator registered as the global allocator of this test binary: a
//! 10 MiB allocation must raise the peak by at least 10 MiB, and freeing it must bring
//! the current count back down.
//!
//! One test function only: the counters are process-wide, and the test harness would run
//! several functions concurrently.

use std::hint::black_box;

use host_support::alloc_counter::{self, CountingAlloc};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

const TEN_MIB: usize = 10 << 20;

#[test]
fn peak_tracks_a_ten_mib_allocation() {
    assert!(
        alloc_counter::is_active(),
        "the allocator should have seen allocations"
    );
    alloc_counter::reset_peak();
    let base_current = alloc_counter::current_bytes();
    let base_peak = alloc_counter::peak_bytes();
    assert_eq!(
        base_peak, base_current,
        "reset_peak sets the peak to the current use"
    );

    let block = black_box(vec![1u8; TEN_MIB]);
    assert!(alloc_counter::current_bytes() >= base_current + TEN_MIB);
    let peak_with_block = alloc_counter::peak_bytes();
    assert!(
        peak_with_block >= base_peak + TEN_MIB,
        "peak rose by {} bytes only",
        peak_with_block - base_peak
    );
    drop(black_box(block));

    // Freed: the current use drops back, the peak stays until the next reset.
    assert!(alloc_counter::current_bytes() < base_current + TEN_MIB);
    assert!(alloc_counter::peak_bytes() >= peak_with_block);
    alloc_counter::reset_peak();
    assert!(alloc_counter::peak_bytes() < base_peak + TEN_MIB);

    // Growing a vector by reallocation is counted too.
    let mut v: Vec<u8> = Vec::with_capacity(1024);
    let before = alloc_counter::current_bytes();
    v.resize(TEN_MIB, 7);
    assert!(alloc_counter::current_bytes() >= before + TEN_MIB - 1024);
    black_box(&v);
}
