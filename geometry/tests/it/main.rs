//! Integration tests of crosswatch-geometry: seeded property tests on synthetic cameras,
//! and checks against the real calibrations and ground truth in `../shared/data/`.
//! A missing data file fails the test with a message; nothing is skipped.

mod bad_inputs;
mod common;
mod fuzz_regressions;
mod pets;
mod properties;
mod wildtrack;
