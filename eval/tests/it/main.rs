//! Integration tests for crosswatch-eval. Expected values are derived by
//! hand in the comments of each test.

mod clear;
mod dense;
mod files;
mod multiview;
mod pets;
mod wildtrack;

use std::path::{Path, PathBuf};

use crosswatch_eval::MotBox;

/// A box with score 1.
pub fn bx(frame: u32, id: i64, left_px: f64, top_px: f64, width_px: f64, height_px: f64) -> MotBox {
    MotBox {
        frame,
        id,
        left_px,
        top_px,
        width_px,
        height_px,
        score: 1.0,
    }
}

/// Asserts `actual` is within 1e-12 of `expected`.
#[track_caller]
pub fn assert_close(actual: f64, expected: f64, what: &str) {
    assert!(
        (actual - expected).abs() <= 1e-12,
        "{what}: got {actual}, expected {expected}"
    );
}

/// A path under the shared data folder beside the repository; panics clearly when missing
/// (the tests never skip).
pub fn shared_data(relative: &str) -> PathBuf {
    let path = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../../shared/data")
    .join(relative);
    assert!(
        path.exists(),
        "missing shared data {}: these tests need the shared data folder beside the repository",
        path.display()
    );
    path
}
