//! Camera calibration tests on OpenCV's stereo chessboard images in the shared data
//! (`chessboard/`, see its README), against the reference results stored beside them
//! (`left_intrinsics.yml`, written by OpenCV's `calibration.cpp` sample with `flags: 2` =
//! `CALIB_FIX_ASPECT_RATIO`, all 13 left images, 25 mm squares). A missing data file fails the
//! test, never skips it.

use std::path::{Path, PathBuf};

use crosswatch_ingest::IngestError;
use crosswatch_ingest::calibrate::{
    CornerRefinement, IntrinsicsCalibration, MIN_VIEWS, calibrate_intrinsics,
    calibrate_intrinsics_with, calibrate_stereo,
};
use opencv::core::{CV_8UC3, Mat, Scalar, Vector};
use opencv::imgcodecs;

use super::shared;

const PATTERN: (i32, i32) = (9, 6);
const SQUARE_M: f64 = 0.025;
/// The image numbers of the set (there is no 10).
const NUMBERS: [u32; 13] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14];

fn images(side: &str) -> Vec<PathBuf> {
    NUMBERS
        .iter()
        .map(|n| shared(&format!("chessboard/{side}{n:02}.jpg")))
        .collect()
}

fn calibrate(side: &str) -> IntrinsicsCalibration {
    calibrate_intrinsics(&images(side), PATTERN, SQUARE_M, true)
        .unwrap_or_else(|e| panic!("{side} images calibrate: {e}"))
}

fn print_intrinsics(side: &str, c: &IntrinsicsCalibration) {
    let k = &c.camera;
    println!(
        "{side}: fx {:.3} fy {:.3} cx {:.3} cy {:.3} dist {:?}; calibrateCamera RMS {:.4} px, \
         reprojection RMS {:.4} px, mean per-image RMS {:.4} px, {} used, {} skipped",
        k.fx_px,
        k.fy_px,
        k.cx_px,
        k.cy_px,
        k.distortion.to_array(),
        c.rms_px,
        c.reprojection_rms_px,
        c.mean_image_rms_px,
        c.images.len(),
        c.skipped.len()
    );
}

/// Writes a uniform grey 640×480 JPEG (no board) into `dir`.
fn blank_image(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    let grey = Mat::new_rows_cols_with_default(480, 640, CV_8UC3, Scalar::all(128.0)).expect("mat");
    let written = imgcodecs::imwrite(path.to_str().expect("utf-8 path"), &grey, &Vector::new())
        .expect("imwrite");
    assert!(written, "could not write {}", path.display());
    path
}

fn assert_names(err: &IngestError, path: &Path) {
    let message = err.to_string();
    println!("error: {message}");
    assert!(
        message.contains(&*path.to_string_lossy()),
        "error {message:?} does not name {}",
        path.display()
    );
}

#[test]
fn left_intrinsics_reproduce_the_reference() {
    let c = calibrate("left");
    print_intrinsics("left", &c);
    let k = &c.camera;
    assert_eq!((k.image_width_px, k.image_height_px), (640, 480));
    assert_eq!(c.images.len(), 13, "{:?}", c.skipped);
    assert!(c.skipped.is_empty(), "{:?}", c.skipped);

    // Reference (left_intrinsics.yml).
    let (fx, cx, cy, err) = (
        535.915_733_961_632,
        342.283_154_733_084,
        235.570_829_097_882,
        0.392_591,
    );
    assert!((k.fx_px - fx).abs() / fx < 1e-3, "fx {} vs {fx}", k.fx_px);
    assert!(
        (k.fy_px - k.fx_px).abs() < 1e-9,
        "fixed aspect: fy {} fx {}",
        k.fy_px,
        k.fx_px
    );
    assert!((k.cx_px - cx).abs() < 1.0, "cx {} vs {cx}", k.cx_px);
    assert!((k.cy_px - cy).abs() < 1.0, "cy {} vs {cy}", k.cy_px);
    // The reference's `avg_reprojection_error` is the RMS over all corners of all images.
    assert!(
        (c.reprojection_rms_px - err).abs() < 0.02,
        "reprojection RMS {} vs {err}",
        c.reprojection_rms_px
    );
    assert!(
        (c.rms_px - c.reprojection_rms_px).abs() < 1e-3,
        "{} vs {}",
        c.rms_px,
        c.reprojection_rms_px
    );
    let reference_d = [-0.266_373, -0.038_589, 0.001_783, -0.000_281, 0.238_392];
    for (got, want) in k.distortion.to_array().iter().zip(reference_d) {
        assert!(
            (got - want).abs() < 0.02,
            "distortion {:?} vs {reference_d:?}",
            k.distortion
        );
    }
    // Per-image errors from the reference, in input order (left02 is its outlier at 1.18 px).
    let reference_per_image = [
        0.192_965, 1.182_048, 0.173_180, 0.193_417, 0.159_574, 0.179_684, 0.230_989, 0.241_952,
        0.296_268, 0.167_185, 0.202_003, 0.381_040, 0.174_401,
    ];
    for (used, want) in c.images.iter().zip(reference_per_image) {
        assert!(
            (used.rms_px - want).abs() < 0.01,
            "{}: RMS {} px vs {want}",
            used.path.display(),
            used.rms_px
        );
    }
    assert!(c.images[1].path.ends_with("left02.jpg"));
    let mean = c.images.iter().map(|i| i.rms_px).sum::<f64>() / c.images.len() as f64;
    assert!((c.mean_image_rms_px - mean).abs() < 1e-12);
    assert!(
        (c.mean_image_rms_px - 0.2904).abs() < 0.01,
        "mean per-image RMS {}",
        c.mean_image_rms_px
    );

    // The result is plain data the CLI can write out and read back.
    let json = serde_json::to_string(&c).expect("serialises");
    let back: IntrinsicsCalibration = serde_json::from_str(&json).expect("deserialises");
    assert_eq!(back.images.len(), 13);
    assert_eq!(back.skipped, c.skipped);
    assert!((back.camera.fx_px - c.camera.fx_px).abs() < 1e-9);
    assert!((back.camera.distortion.k3 - c.camera.distortion.k3).abs() < 1e-12);
}

#[test]
fn a_smaller_corner_window_is_accepted_and_a_bad_one_refused() {
    let refinement = CornerRefinement {
        half_window_px: 5,
        ..CornerRefinement::default()
    };
    let c = calibrate_intrinsics_with(&images("left"), PATTERN, SQUARE_M, true, &refinement)
        .expect("calibrates");
    print_intrinsics("left, half-window 5 px", &c);
    assert_eq!(c.corner_refinement, refinement);
    // On these small squares the 23 px default window overreaches; an 11 px one (half-size 5) fits better.
    assert!(c.rms_px < 0.3, "RMS {} px", c.rms_px);

    let bad = CornerRefinement {
        epsilon_px: 0.0,
        ..CornerRefinement::default()
    };
    let err = calibrate_intrinsics_with(&images("left"), PATTERN, SQUARE_M, true, &bad)
        .expect_err("epsilon 0");
    assert!(matches!(err, IngestError::InvalidParams(_)), "{err:?}");
    let err = calibrate_intrinsics(&images("left"), (9, 1), SQUARE_M, true).expect_err("9×1");
    assert!(matches!(err, IngestError::InvalidParams(_)), "{err:?}");
    let err = calibrate_intrinsics(&images("left"), PATTERN, -0.025, true).expect_err("negative");
    assert!(matches!(err, IngestError::InvalidParams(_)), "{err:?}");
}

#[test]
fn stereo_with_fixed_intrinsics_reproduces_the_reference() {
    let left = calibrate("left");
    let right = calibrate("right");
    print_intrinsics("left", &left);
    print_intrinsics("right", &right);
    let s = calibrate_stereo(
        &images("left"),
        &images("right"),
        PATTERN,
        SQUARE_M,
        &left.camera,
        &right.camera,
    )
    .expect("stereo calibrates");
    println!(
        "stereo: RMS {:.4} px, baseline {:.5} m, T {:?} m, R {:?}, {} pairs used, {} skipped",
        s.rms_px,
        s.baseline_m,
        s.translation_m,
        s.rotation,
        s.pairs.len(),
        s.skipped.len()
    );
    assert_eq!(s.pairs.len(), 13, "{:?}", s.skipped);
    assert!((s.rms_px - 0.45).abs() < 0.1, "stereo RMS {} px", s.rms_px);
    assert!(
        (s.baseline_m - 0.084).abs() / 0.084 < 0.05,
        "baseline {} m",
        s.baseline_m
    );
    // The right camera is to the right of the left one: X_r = R X_l + T has T along −x.
    assert!(s.translation_m[0] < 0.0, "T {:?}", s.translation_m);
    // R is a rotation.
    let r = s.rotation;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((dot - want).abs() < 1e-9, "R Rᵀ[{i}][{j}] = {dot}");
        }
    }
    // E = [T]ₓ R.
    let t = s.translation_m;
    let tx = [[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]];
    for (tx_row, e_row) in tx.iter().zip(&s.essential) {
        for (j, e) in e_row.iter().enumerate() {
            let want: f64 = tx_row.iter().zip(&r).map(|(a, r_row)| a * r_row[j]).sum();
            assert!((e - want).abs() < 1e-9, "E {:?}", s.essential);
        }
    }
}

#[test]
fn too_few_images_are_an_error_naming_the_count_and_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut paths = Vec::new();
    for name in ["left01.jpg", "left02.jpg"] {
        let to = dir.path().join(name);
        std::fs::copy(shared(&format!("chessboard/{name}")), &to).expect("copy");
        paths.push(to);
    }
    paths.push(blank_image(dir.path(), "blank.jpg"));
    let mut listed: Vec<PathBuf> = std::fs::read_dir(dir.path())
        .expect("read_dir")
        .map(|e| e.expect("entry").path())
        .collect();
    listed.sort();
    assert_eq!(listed.len(), 3);
    let err =
        calibrate_intrinsics(&listed, PATTERN, SQUARE_M, true).expect_err("two boards are too few");
    assert!(matches!(err, IngestError::Calibration(_)), "{err:?}");
    for path in &paths {
        assert_names(&err, path);
    }
    let message = err.to_string();
    assert!(message.contains("only 2 of 3"), "{message}");
    assert!(
        message.contains(&format!("at least {MIN_VIEWS}")),
        "{message}"
    );

    let err = calibrate_intrinsics(&[], PATTERN, SQUARE_M, true).expect_err("no images");
    assert!(matches!(err, IngestError::Calibration(_)), "{err:?}");
}

#[test]
fn an_image_without_a_board_is_skipped_with_the_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let blank = blank_image(dir.path(), "blank.jpg");
    let mut paths = images("left");
    paths.insert(3, blank.clone());
    let c = calibrate_intrinsics(&paths, PATTERN, SQUARE_M, true).expect("calibrates");
    assert_eq!(c.images.len(), 13);
    assert_eq!(c.skipped.len(), 1, "{:?}", c.skipped);
    assert_eq!(c.skipped[0].path, blank);
    assert!(
        c.skipped[0].reason.contains("9×6"),
        "{}",
        c.skipped[0].reason
    );
    assert!(c.images.iter().all(|i| i.path != blank));
    // The blank image changes nothing.
    let reference = calibrate("left");
    assert!((c.camera.fx_px - reference.camera.fx_px).abs() < 1e-9);

    // In a stereo pair, a blank right image drops the pair.
    let mut right = images("right");
    right.insert(3, blank_image(dir.path(), "blank-right.jpg"));
    let left_cam = reference.camera;
    let right_cam = calibrate("right").camera;
    let s = calibrate_stereo(&paths, &right, PATTERN, SQUARE_M, &left_cam, &right_cam)
        .expect("stereo calibrates");
    assert_eq!(s.pairs.len(), 13);
    assert_eq!(s.skipped.len(), 1, "{:?}", s.skipped);
    assert_eq!(s.skipped[0].left, blank);
    println!("skipped pair: {:?}", s.skipped[0]);
}

#[test]
fn an_unreadable_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = dir.path().join("not-an-image.jpg");
    std::fs::write(&text, "this is a text file, not a JPEG\n").expect("write");
    let mut paths = images("left");
    paths.push(text.clone());
    let err = calibrate_intrinsics(&paths, PATTERN, SQUARE_M, true).expect_err("unreadable");
    assert!(matches!(err, IngestError::Image { .. }), "{err:?}");
    assert_names(&err, &text);

    let missing = dir.path().join("missing.jpg");
    let mut paths = images("left");
    paths.insert(0, missing.clone());
    let err = calibrate_intrinsics(&paths, PATTERN, SQUARE_M, true).expect_err("missing");
    assert!(matches!(err, IngestError::Io { .. }), "{err:?}");
    assert_names(&err, &missing);
}

#[test]
fn images_of_different_sizes_are_an_error_naming_the_odd_one() {
    // chessboard.png is a 3595×3723 px print pattern, not 640×480.
    let odd = shared("chessboard/chessboard.png");
    let mut paths = images("left");
    paths.push(odd.clone());
    let err = calibrate_intrinsics(&paths, PATTERN, SQUARE_M, true).expect_err("mixed sizes");
    assert!(matches!(err, IngestError::Image { .. }), "{err:?}");
    assert_names(&err, &odd);
}

#[test]
fn stereo_lists_of_different_lengths_are_an_error() {
    let left = calibrate("left");
    let mut right = images("right");
    right.pop();
    let err = calibrate_stereo(
        &images("left"),
        &right,
        PATTERN,
        SQUARE_M,
        &left.camera,
        &left.camera,
    )
    .expect_err("13 left, 12 right");
    assert!(matches!(err, IngestError::Calibration(_)), "{err:?}");
    println!("error: {err}");
    assert!(
        err.to_string().contains("13 left images but 12 right"),
        "{err}"
    );
}
