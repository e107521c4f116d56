//! Without the allocator installed, counting refuses instead of reporting 0.

#[test]
#[should_panic(expected = "not the global allocator")]
fn counting_without_the_allocator_panics() {
    kairos_testing::count_allocations(|| ());
}
