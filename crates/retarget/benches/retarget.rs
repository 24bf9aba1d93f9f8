//! Retargeting benchmarks (filled in below).
fn main() {}
