//! Integration tests of video decoding and detection against the real shared data
//! (`/work/shared/data`, see its README). A missing data file fails the test, never skips it.

mod calibrate;
mod tracking;
mod trajectory_csv;

use std::path::{Path, PathBuf};
use std::time::Instant;

use crosswatch_ingest::IngestError;
use crosswatch_ingest::detect::{Detection, Detector, YoloxDetector, iou_ltwh};
use crosswatch_ingest::video::{Frame, VideoSource};
use crosswatch_schema::RoadUserClass;
use opencv::core::{CV_8UC3, Mat, MatTraitConst, Scalar};
/// ONNX Runtime from the PyPI wheel in the project's venv; tests (only) accept an override.
const DEFAULT_ORT_LIB: &str = "/root/.cache/crosswatch/venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1.32.0";
const SCORE_THRESHOLD: f32 = 0.3;
const NMS_IOU: f32 = 0.45;

/// A file under the shared data directory; panics with a clear message when it is missing.
fn shared(relative: &str) -> PathBuf {
    let path = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../../shared/data")
    .join(relative);
    assert!(
        path.is_file(),
        "shared data file {} is missing (see /work/shared/data/README.md)",
        path.display()
    );
    path
}

fn ort_lib() -> PathBuf {
    let path = std::env::var_os("CROSSWATCH_ORT_LIB")
        .filter(|p| !p.is_empty())
        .map_or_else(|| PathBuf::from(DEFAULT_ORT_LIB), PathBuf::from);
    assert!(
        path.is_file(),
        "ONNX Runtime library {} is missing: pip install onnxruntime into the venv, or set CROSSWATCH_ORT_LIB",
        path.display()
    );
    path
}

fn vtest() -> PathBuf {
    shared("video/vtest.avi")
}

fn yolox() -> YoloxDetector {
    YoloxDetector::new(
        &ort_lib(),
        &shared("models/yolox_nano_416.onnx"),
        SCORE_THRESHOLD,
        NMS_IOU,
    )
    .expect("YOLOX-nano loads")
}

/// Frame `index` (from 0) of vtest.avi.
fn vtest_frame(index: u64) -> Frame {
    let mut video = VideoSource::open(&vtest()).expect("vtest.avi opens");
    loop {
        let frame = video
            .next_frame()
            .expect("vtest.avi decodes")
            .unwrap_or_else(|| panic!("vtest.avi ended before frame {index}"));
        if frame.index == index {
            return frame;
        }
    }
}

/// Ground-truth boxes `[left, top, width, height]` of one MOTChallenge frame (numbered from 1).
fn pets_gt_boxes(mot_frame: u64) -> Vec<[f32; 4]> {
    let path = shared("pets2009/gt.txt");
    let text = std::fs::read_to_string(&path).expect("gt.txt is readable");
    text.lines()
        .filter(|line| !line.trim().is_empty())
        .filter_map(|line| {
            let fields: Vec<&str> = line.split(',').collect();
            assert!(fields.len() >= 6, "gt.txt: malformed line {line:?}");
            let frame: u64 = fields[0].trim().parse().expect("gt.txt: frame number");
            (frame == mot_frame).then(|| {
                let v = |i: usize| -> f32 { fields[i].trim().parse().expect("gt.txt: number") };
                [v(2), v(3), v(4), v(5)]
            })
        })
        .collect()
}

fn ltwh(d: &Detection) -> [f32; 4] {
    [d.left_px, d.top_px, d.width_px, d.height_px]
}

/// Greedy one-to-one matching at IoU ≥ 0.5, best pairs first; returns the number matched.
fn matched_count(gt: &[[f32; 4]], detections: &[Detection]) -> usize {
    let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
    for (g, gt_box) in gt.iter().enumerate() {
        for (d, det) in detections.iter().enumerate() {
            let iou = iou_ltwh(*gt_box, ltwh(det));
            if iou >= 0.5 {
                pairs.push((iou, g, d));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut gt_used, mut det_used) = (vec![false; gt.len()], vec![false; detections.len()]);
    let mut matched = 0;
    for (_, g, d) in pairs {
        if !gt_used[g] && !det_used[d] {
            gt_used[g] = true;
            det_used[d] = true;
            matched += 1;
        }
    }
    matched
}

#[test]
fn vtest_opens_with_its_size_rate_and_count() {
    let video = VideoSource::open(&vtest()).expect("vtest.avi opens");
    assert_eq!((video.width_px(), video.height_px()), (768, 576));
    assert!(video.fps() > 0.0, "fps {}", video.fps());
    assert_eq!(video.frame_count(), Some(795));
}

#[test]
fn vtest_first_frame_is_bgr_at_full_size_and_time_zero() {
    let frame = vtest_frame(0);
    assert_eq!(frame.index, 0);
    assert_eq!(frame.t_s, 0.0);
    let size = frame.image.size().expect("size");
    assert_eq!((size.width, size.height), (768, 576));
    assert_eq!(frame.image.typ(), CV_8UC3);
}

#[test]
fn vtest_timestamps_do_not_decrease_over_the_first_50_frames() {
    let video = VideoSource::open(&vtest()).expect("vtest.avi opens");
    let fps = video.fps();
    let frames: Vec<Frame> = video.take(50).collect::<Result<_, _>>().expect("decodes");
    assert_eq!(frames.len(), 50);
    for (i, pair) in frames.windows(2).enumerate() {
        assert_eq!(pair[1].index, i as u64 + 1);
        assert!(
            pair[1].t_s >= pair[0].t_s,
            "frame {} at {} s comes before frame {} at {} s",
            pair[1].index,
            pair[1].t_s,
            pair[0].index,
            pair[0].t_s
        );
    }
    // The AVI header's nominal rate drives the timestamps: frame 49 at 49 / fps.
    let last = &frames[49];
    assert!(
        (last.t_s - 49.0 / fps).abs() < 0.5 / fps,
        "frame 49 at {} s, expected {} s",
        last.t_s,
        49.0 / fps
    );
}

#[test]
fn vtest_decodes_all_795_frames_in_time_order() {
    let started = Instant::now();
    let mut count = 0_u64;
    let mut last_t_s = f64::NEG_INFINITY;
    for frame in VideoSource::open(&vtest()).expect("vtest.avi opens") {
        let frame = frame.expect("decodes");
        assert_eq!(frame.index, count);
        assert!(
            frame.t_s > last_t_s,
            "frame {} at {} s",
            frame.index,
            frame.t_s
        );
        last_t_s = frame.t_s;
        count += 1;
    }
    assert_eq!(count, 795);
    println!(
        "decode: {:.2} ms per frame over {count} frames",
        started.elapsed().as_secs_f64() * 1000.0 / count as f64
    );
}

#[test]
fn missing_video_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("no-such-video.avi");
    let err = VideoSource::open(&path).expect_err("a missing file must not open");
    let message = err.to_string();
    println!("error: {message}");
    assert!(
        message.contains(&*path.to_string_lossy()),
        "error {message:?} does not name {}",
        path.display()
    );
}

#[test]
fn zero_length_video_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("empty.avi");
    std::fs::write(&path, b"").expect("write");
    let err = VideoSource::open(&path).expect_err("an empty file must not open");
    assert!(matches!(err, IngestError::Video { .. }), "{err:?}");
    let message = err.to_string();
    println!("error: {message}");
    assert!(
        message.contains(&*path.to_string_lossy()),
        "error {message:?} does not name {}",
        path.display()
    );
}

#[test]
fn corrupt_video_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("corrupt.avi");
    std::fs::write(&path, "RIFF but not really a video\n".repeat(100)).expect("write");
    let err = VideoSource::open(&path).expect_err("a corrupt file must not open");
    assert!(matches!(err, IngestError::Video { .. }), "{err:?}");
    let message = err.to_string();
    println!("error: {message}");
    assert!(
        message.contains(&*path.to_string_lossy()),
        "error {message:?} does not name {}",
        path.display()
    );
}

/// Detects in vtest.avi frame `index`, checks boxes are inside the frame, and checks that at
/// least 70 % of the PETS ground-truth people are matched by a pedestrian at IoU ≥ 0.5.
fn check_pedestrians_found(index: u64) {
    let frame = vtest_frame(index);
    let mut detector = yolox();

    let detections = detector.detect(&frame.image).expect("detects");
    // Timing (dev profile; dependencies at opt-level 2): warm run above, then average.
    let runs = 5;
    let started = Instant::now();
    for _ in 0..runs {
        detector.detect(&frame.image).expect("detects");
    }
    println!(
        "YOLOX-nano frame {index}: {:.1} ms per detection (mean of {runs}), {} detections",
        started.elapsed().as_secs_f64() * 1000.0 / f64::from(runs),
        detections.len()
    );

    for d in &detections {
        assert!(d.score >= SCORE_THRESHOLD && d.score <= 1.0, "{d:?}");
        assert!(d.left_px >= 0.0 && d.top_px >= 0.0, "{d:?}");
        assert!(d.width_px > 0.0 && d.height_px > 0.0, "{d:?}");
        assert!(d.left_px + d.width_px <= 768.0, "{d:?}");
        assert!(d.top_px + d.height_px <= 576.0, "{d:?}");
    }
    let pedestrians: Vec<Detection> = detections
        .iter()
        .copied()
        .filter(|d| d.class == RoadUserClass::Pedestrian)
        .collect();
    let gt = pets_gt_boxes(index + 1);
    assert!(
        gt.len() >= 3,
        "gt.txt has only {} boxes in frame {}",
        gt.len(),
        index + 1
    );
    let matched = matched_count(&gt, &pedestrians);
    let recall = matched as f64 / gt.len() as f64;
    println!(
        "YOLOX-nano frame {index}: {} pedestrians, {matched} of {} ground-truth people matched (recall {recall:.2})",
        pedestrians.len(),
        gt.len()
    );
    assert!(
        pedestrians.len() >= 3,
        "only {} pedestrians found",
        pedestrians.len()
    );
    assert!(
        recall >= 0.7,
        "frame {index}: only {matched} of {} ground-truth people matched at IoU ≥ 0.5; detections {pedestrians:?}",
        gt.len()
    );
}

#[test]
fn yolox_finds_the_pedestrians_of_vtest_frame_0() {
    check_pedestrians_found(0);
}

#[test]
fn yolox_finds_the_pedestrians_of_vtest_frame_100() {
    check_pedestrians_found(100);
}

#[test]
fn yolox_finds_nothing_in_a_uniform_frame() {
    let mut detector = yolox();
    let gray = Mat::new_rows_cols_with_default(576, 768, CV_8UC3, Scalar::all(114.0)).expect("mat");
    let detections = detector.detect(&gray).expect("detects");
    assert!(detections.is_empty(), "{detections:?}");
}

#[test]
fn yolox_rejects_a_grayscale_frame() {
    let mut detector = yolox();
    let gray = Mat::new_rows_cols_with_default(576, 768, opencv::core::CV_8UC1, Scalar::all(0.0))
        .expect("mat");
    let err = detector.detect(&gray).expect_err("grayscale is not BGR");
    assert!(matches!(err, IngestError::InvalidFrame(_)), "{err:?}");
}

#[test]
fn a_text_file_is_not_a_model() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("not-a-model.onnx");
    std::fs::write(&path, "this is a text file, not an ONNX model\n").expect("write");
    let err = YoloxDetector::new(&ort_lib(), &path, SCORE_THRESHOLD, NMS_IOU)
        .expect_err("a text file must not load");
    assert!(matches!(err, IngestError::Model { .. }), "{err:?}");
    let message = err.to_string();
    println!("error: {message}");
    assert!(
        message.contains(&*path.to_string_lossy()),
        "error {message:?} does not name {}",
        path.display()
    );
}

#[test]
fn a_missing_model_is_a_model_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("missing.onnx");
    let err = YoloxDetector::new(&ort_lib(), &path, SCORE_THRESHOLD, NMS_IOU)
        .expect_err("a missing model must not load");
    assert!(matches!(err, IngestError::Model { .. }), "{err:?}");
    println!("error: {err}");
    assert!(err.to_string().contains(&*path.to_string_lossy()), "{err}");
}

#[test]
fn a_missing_runtime_library_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let lib = dir.path().join("libonnxruntime.so.0.0.0");
    let err = YoloxDetector::new(
        &lib,
        &shared("models/yolox_nano_416.onnx"),
        SCORE_THRESHOLD,
        NMS_IOU,
    )
    .expect_err("a missing library must not load");
    assert!(matches!(err, IngestError::Runtime { .. }), "{err:?}");
    println!("error: {err}");
    assert!(err.to_string().contains(&*lib.to_string_lossy()), "{err}");
}
