//! Inputs that once crashed a parser (found by the fuzz targets in `fuzz/` or while
//! writing them); each must now give a clean error.

use std::path::Path;

use crosswatch_geometry::{parse_opencv_extrinsics, parse_opencv_intrinsics};

fn data(name: &str) -> String {
    let dir = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("tests/data/fuzz");
    std::fs::read_to_string(dir.join(name)).expect("regression input")
}

/// `rows × cols` of an `opencv-matrix` overflowed `usize` (a panic in debug builds).
#[test]
fn opencv_matrix_with_huge_rows_and_cols_is_an_error() {
    let text = data("opencv_rows_cols_overflow.xml");
    let path = Path::new("overflow.xml");
    let message = parse_opencv_intrinsics(&text, path)
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("overflow.xml")
            && message.contains("camera_matrix")
            && message.contains("too large"),
        "{message}"
    );
    let text = text.replace("camera_matrix", "rvec");
    let message = parse_opencv_extrinsics(&text, path, 0.01)
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("rvec") && message.contains("too large"),
        "{message}"
    );
}

/// The text readers agree with the file readers on a real calibration.
#[test]
fn text_readers_match_the_file_readers() {
    let dir = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../../shared/data/wildtrack/calibrations");
    let intr = dir.join("intrinsic_original/intr_CVLab1.xml");
    let extr = dir.join("extrinsic/extr_CVLab1.xml");
    let from_file = crosswatch_geometry::read_opencv_intrinsics(&intr).unwrap();
    let text = std::fs::read_to_string(&intr).unwrap();
    assert_eq!(parse_opencv_intrinsics(&text, &intr).unwrap(), from_file);
    let from_file = crosswatch_geometry::read_opencv_extrinsics(&extr, 0.01).unwrap();
    let text = std::fs::read_to_string(&extr).unwrap();
    assert_eq!(
        parse_opencv_extrinsics(&text, &extr, 0.01).unwrap(),
        from_file
    );
}
