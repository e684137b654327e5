//! Benchmark helpers shared by the criterion and deadline benchmarks.
