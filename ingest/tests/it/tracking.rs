//! Decode, refine, track and pipeline tests on the real shared data (PETS 2009 S2.L1 View 001)
//! and on synthetic frames. A missing data file fails the test, never skips it.
//!
//! `CROSSWATCH_PIPELINE_PARAMS` (a JSON object of [`PipelineParams`] fields, missing ones
//! default) overrides the parameters of the full-sequence evaluation, for tuning.

use std::time::Instant;

use crosswatch_eval::{MotBox, MotMetrics, evaluate, read_mot, write_mot};
use crosswatch_ingest::IngestError;
use crosswatch_ingest::decode::{DecodeParams, DecodedStream};
use crosswatch_ingest::detect::{Detection, Detector, iou_ltwh};
use crosswatch_ingest::pipeline::{FrameOutput, Pipeline, PipelineParams};
use crosswatch_ingest::refine::{RefineParams, Refiner, refine_detections};
use crosswatch_ingest::track::{PointSource, TrackPoint};
use crosswatch_ingest::video::Frame;
use crosswatch_schema::RoadUserClass;
use opencv::core::{CV_8UC3, Mat, MatTrait, MatTraitConst, Rect, Scalar, Vec3b};

use super::{ort_lib, shared, vtest};

/// The baseline of the data README: YOLOX-nano at 0.3 + a naive greedy IoU tracker.
const BASELINE_MOTA: f64 = 0.636;
const BASELINE_IDF1: f64 = 0.459;
/// PETS 2009 was recorded at about 7 fps (the AVI header says 10).
const PETS_FPS: f64 = 7.0;

fn yolox_boxed(params: &PipelineParams) -> Box<dyn Detector + Send> {
    Box::new(
        params
            .yolox_detector(&ort_lib(), &shared("models/yolox_nano_416.onnx"))
            .expect("YOLOX-nano loads"),
    )
}

/// Parameters of the full-sequence evaluation: the defaults with PETS's true frame rate, or
/// `CROSSWATCH_PIPELINE_PARAMS`.
fn evaluation_params() -> PipelineParams {
    let mut params = match std::env::var("CROSSWATCH_PIPELINE_PARAMS") {
        Ok(json) if !json.trim().is_empty() => {
            serde_json::from_str(&json).expect("CROSSWATCH_PIPELINE_PARAMS is PipelineParams JSON")
        }
        _ => PipelineParams::default(),
    };
    if params.decode.fps_override.is_none() {
        params.decode.fps_override = Some(PETS_FPS);
    }
    params
}

/// Runs `pipeline` over vtest.avi (decoded on its thread), at most `max_frames` frames.
fn run_pipeline(
    pipeline: &mut Pipeline,
    decode: &DecodeParams,
    max_frames: usize,
) -> Vec<FrameOutput> {
    let stream = DecodedStream::spawn(&vtest(), decode).expect("vtest.avi opens");
    stream
        .take(max_frames)
        .map(|frame| {
            let frame = frame.expect("vtest.avi decodes");
            pipeline.process(&frame).expect("pipeline processes")
        })
        .collect()
}

/// Pedestrian track points as MOTChallenge boxes (frame numbers from 1 = video frame 0).
fn mot_boxes(outputs: &[FrameOutput]) -> Vec<MotBox> {
    outputs
        .iter()
        .flat_map(|o| {
            o.track_points
                .iter()
                .filter(|p| p.class == RoadUserClass::Pedestrian)
                .map(move |p| MotBox {
                    frame: (o.frame_index + 1) as u32,
                    id: p.track_id as i64,
                    left_px: f64::from(p.left_px),
                    top_px: f64::from(p.top_px),
                    width_px: f64::from(p.width_px),
                    height_px: f64::from(p.height_px),
                    score: 1.0,
                })
        })
        .collect()
}

fn print_metrics(label: &str, m: &MotMetrics) {
    println!(
        "{label}: MOTA {:.3}  IDF1 {:.3}  precision {:.3}  recall {:.3}  IDSW {}  FP {}  FN {}  MOTP {:.3}  GT {}  pred ids {}",
        m.mota,
        m.idf1,
        m.precision,
        m.recall,
        m.id_switches,
        m.false_positives,
        m.false_negatives,
        m.motp,
        m.num_gt,
        m.num_pred_ids
    );
}

#[test]
fn pipeline_tracks_the_pets_pedestrians_above_the_baseline() {
    let gt = read_mot(shared("pets2009/gt.txt")).expect("gt.txt reads");
    let params = evaluation_params();
    println!(
        "params: {}",
        serde_json::to_string(&params).expect("params serialise")
    );
    let mut pipeline =
        Pipeline::new(Some(yolox_boxed(&params)), params.clone()).expect("pipeline builds");
    let started = Instant::now();
    let outputs = run_pipeline(&mut pipeline, &params.decode, usize::MAX);
    let elapsed_s = started.elapsed().as_secs_f64();
    assert_eq!(outputs.len(), 795, "vtest.avi has 795 frames");
    let fps = outputs.len() as f64 / elapsed_s;

    // Through a MOTChallenge file and back, as another tool would read it.
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("vtest-tracks.txt");
    write_mot(&path, &mot_boxes(&outputs)).expect("writes MOT");
    let pred = read_mot(&path).expect("reads MOT back");

    if let Some(dump) = std::env::var_os("CROSSWATCH_DUMP_DIR").filter(|d| !d.is_empty()) {
        // Tuning aid: the tracks (all classes) and the raw and refined detections, MOT format.
        let dump = std::path::PathBuf::from(dump);
        let all: Vec<MotBox> = outputs
            .iter()
            .flat_map(|o| {
                o.track_points.iter().map(move |p| MotBox {
                    frame: (o.frame_index + 1) as u32,
                    id: p.track_id as i64,
                    left_px: f64::from(p.left_px),
                    top_px: f64::from(p.top_px),
                    width_px: f64::from(p.width_px),
                    height_px: f64::from(p.height_px),
                    score: RoadUserClass::ALL
                        .iter()
                        .position(|&c| c == p.class)
                        .unwrap_or(0) as f64
                        + 10.0 * (p.source as u8) as f64,
                })
            })
            .collect();
        write_mot(dump.join("tracks.txt"), &all).expect("dump");
        for (name, pick) in [("detections.txt", 0), ("refined.txt", 1)] {
            let boxes: Vec<MotBox> = outputs
                .iter()
                .flat_map(|o| {
                    let list = if pick == 0 { &o.detections } else { &o.refined };
                    list.iter().map(move |d| MotBox {
                        frame: (o.frame_index + 1) as u32,
                        id: RoadUserClass::ALL
                            .iter()
                            .position(|&c| c == d.class)
                            .unwrap_or(0) as i64,
                        left_px: f64::from(d.left_px),
                        top_px: f64::from(d.top_px),
                        width_px: f64::from(d.width_px),
                        height_px: f64::from(d.height_px),
                        score: f64::from(d.score),
                    })
                })
                .collect();
            write_mot(dump.join(name), &boxes).expect("dump");
        }
    }
    let metrics = evaluate(&gt, &pred, 0.5).unwrap();
    print_metrics(
        "vtest.avi, YOLOX-nano + MOG2 + KLT tracker, IoU 0.5",
        &metrics,
    );
    let sources = |s: PointSource| {
        outputs
            .iter()
            .flat_map(|o| &o.track_points)
            .filter(|p| p.source == s)
            .count()
    };
    println!(
        "{} frames in {elapsed_s:.1} s: {fps:.1} frames/s (dev profile); track points: {} cnn, {} klt, {} redetect",
        outputs.len(),
        sources(PointSource::Cnn),
        sources(PointSource::Klt),
        sources(PointSource::Redetect)
    );
    assert!(
        metrics.mota > BASELINE_MOTA,
        "MOTA {:.3} is not above the baseline {BASELINE_MOTA}",
        metrics.mota
    );
    assert!(
        metrics.idf1 > BASELINE_IDF1,
        "IDF1 {:.3} is not above the baseline {BASELINE_IDF1}",
        metrics.idf1
    );
    // Regression guards below what the defaults reach (MOTA 0.812, IDF1 0.761; target 0.80 and
    // 0.70): IDF1 on one 19-person sequence moves by a few hundredths with any change.
    assert!(metrics.mota >= 0.78, "MOTA {:.3} regressed", metrics.mota);
    assert!(metrics.idf1 >= 0.68, "IDF1 {:.3} regressed", metrics.idf1);
}

#[test]
fn pipeline_output_is_deterministic_over_the_first_60_frames() {
    let params = evaluation_params();
    let run = || {
        let mut pipeline =
            Pipeline::new(Some(yolox_boxed(&params)), params.clone()).expect("pipeline builds");
        run_pipeline(&mut pipeline, &params.decode, 60)
    };
    let first = run();
    let second = run();
    assert_eq!(first.len(), 60);
    let points: usize = first.iter().map(|o| o.track_points.len()).sum();
    assert!(points > 60, "only {points} track points in 60 frames");
    for (a, b) in first.iter().zip(&second) {
        assert_eq!(a, b, "frame {} differs between two runs", a.frame_index);
    }
}

#[test]
fn track_points_are_inside_the_frame_with_the_foot_at_the_bottom_centre() {
    let params = evaluation_params();
    let mut pipeline =
        Pipeline::new(Some(yolox_boxed(&params)), params.clone()).expect("pipeline builds");
    let outputs = run_pipeline(&mut pipeline, &params.decode, 40);
    let mut ids = std::collections::BTreeSet::new();
    for output in &outputs {
        assert!(
            (output.t_s - output.frame_index as f64 / PETS_FPS).abs() < 1e-9,
            "frame {} at {} s",
            output.frame_index,
            output.t_s
        );
        assert_eq!(output.detection_frame, output.frame_index % 4 == 0);
        assert_eq!(output.detections.len(), output.refined.len());
        for p in &output.track_points {
            let TrackPoint {
                left_px: l,
                top_px: t,
                width_px: w,
                height_px: h,
                ..
            } = *p;
            assert!(
                l >= 0.0 && t >= 0.0 && l + w <= 768.0 && t + h <= 576.0,
                "{p:?}"
            );
            assert!((p.foot_u_px - (l + w / 2.0)).abs() < 1e-3, "{p:?}");
            assert!((p.foot_v_px - (t + h)).abs() < 1e-3, "{p:?}");
            if !output.detection_frame {
                assert_ne!(p.source, PointSource::Cnn, "{p:?}");
            }
            ids.insert(p.track_id);
        }
    }
    assert!(ids.len() >= 3, "only {} tracks in 40 frames", ids.len());
}

/// Greedy one-to-one matching at IoU ≥ `min_iou`; returns the number of ground-truth boxes
/// matched.
fn matched(gt: &[[f32; 4]], detections: &[Detection], min_iou: f32) -> usize {
    let mut pairs = Vec::new();
    for (g, gt_box) in gt.iter().enumerate() {
        for (d, det) in detections.iter().enumerate() {
            let iou = iou_ltwh(
                *gt_box,
                [det.left_px, det.top_px, det.width_px, det.height_px],
            );
            if iou >= min_iou {
                pairs.push((iou, g, d));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut gt_used, mut det_used) = (vec![false; gt.len()], vec![false; detections.len()]);
    let mut count = 0;
    for (_, g, d) in pairs {
        if !gt_used[g] && !det_used[d] {
            gt_used[g] = true;
            det_used[d] = true;
            count += 1;
        }
    }
    count
}

#[test]
fn motion_detector_finds_the_walking_people_of_vtest() {
    let gt = read_mot(shared("pets2009/gt.txt")).expect("gt.txt reads");
    let params = evaluation_params();
    let mut pipeline = Pipeline::new(None, params.clone()).expect("pipeline builds");
    let outputs = run_pipeline(&mut pipeline, &params.decode, 300);
    let (mut gt_total, mut found, mut detections) = (0, 0, 0);
    // From frame 20 on: the background model needs a few frames to learn the scene.
    for output in outputs
        .iter()
        .filter(|o| o.detection_frame && o.frame_index >= 20)
    {
        let frame_gt: Vec<[f32; 4]> = gt
            .iter()
            .filter(|b| u64::from(b.frame) == output.frame_index + 1)
            .map(|b| {
                [
                    b.left_px as f32,
                    b.top_px as f32,
                    b.width_px as f32,
                    b.height_px as f32,
                ]
            })
            .collect();
        let people: Vec<Detection> = output
            .detections
            .iter()
            .copied()
            .filter(|d| d.class == RoadUserClass::Pedestrian)
            .collect();
        gt_total += frame_gt.len();
        detections += people.len();
        found += matched(&frame_gt, &people, 0.3);
    }
    let recall = found as f64 / gt_total as f64;
    let precision = found as f64 / detections.max(1) as f64;
    println!(
        "motion detector, frames 20–299 at k = {}: recall {recall:.3} ({found} of {gt_total}), precision {precision:.3} at IoU 0.3",
        params.detect_every
    );
    assert!(
        recall >= 0.5,
        "motion detector recall {recall:.3} at IoU 0.3"
    );
}

#[test]
fn decimation_from_10_to_5_fps_halves_the_frames() {
    let all = DecodedStream::spawn(&vtest(), &DecodeParams::default()).expect("opens");
    assert_eq!(all.source_fps(), 10.0, "vtest.avi's header says 10 fps");
    let all: Vec<u64> = all.map(|f| f.expect("decodes").index).collect();
    let params = DecodeParams {
        target_fps: Some(5.0),
        ..DecodeParams::default()
    };
    let half: Vec<u64> = DecodedStream::spawn(&vtest(), &params)
        .expect("opens")
        .map(|f| f.expect("decodes").index)
        .collect();
    assert_eq!(all.len(), 795);
    assert_eq!(half.len(), 398, "⌈795 / 2⌉ frames");
    assert!(
        half.iter().all(|i| i % 2 == 0),
        "every other frame: {half:?}"
    );
}

#[test]
fn start_frame_and_rate_override_shift_and_retime_the_frames() {
    let params = DecodeParams {
        start_frame: 700,
        fps_override: Some(PETS_FPS),
        channel_capacity: 2,
        ..DecodeParams::default()
    };
    let frames: Vec<Frame> = DecodedStream::spawn(&vtest(), &params)
        .expect("opens")
        .collect::<Result<_, _>>()
        .expect("decodes");
    assert_eq!(frames.len(), 95);
    assert_eq!(frames[0].index, 700);
    assert!((frames[0].t_s - 100.0).abs() < 1e-9, "{}", frames[0].t_s);
    assert!((frames[94].t_s - 794.0 / PETS_FPS).abs() < 1e-9);
}

#[test]
fn a_missing_video_fails_to_spawn_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("missing.avi");
    let err = DecodedStream::spawn(&path, &DecodeParams::default()).expect_err("missing");
    assert!(err.to_string().contains(&*path.to_string_lossy()), "{err}");
}

#[test]
fn a_truncated_video_ends_or_fails_naming_it_but_never_hangs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("truncated.avi");
    let bytes = std::fs::read(vtest()).expect("reads vtest.avi");
    std::fs::write(&path, &bytes[..bytes.len() / 3]).expect("writes");
    let mut count = 0;
    for frame in DecodedStream::spawn(&path, &DecodeParams::default()).expect("opens") {
        match frame {
            Ok(_) => count += 1,
            Err(e) => {
                assert!(e.to_string().contains(&*path.to_string_lossy()), "{e}");
                break;
            }
        }
    }
    assert!(
        count > 0 && count < 795,
        "{count} frames from a third of the file"
    );
}

#[test]
fn invalid_parameters_are_rejected() {
    let params = PipelineParams {
        detect_every: 0,
        ..PipelineParams::default()
    };
    let err = Pipeline::new(None, params).expect_err("k = 0");
    assert!(matches!(err, IngestError::InvalidParams(_)), "{err:?}");
    let json = serde_json::to_string(&PipelineParams::default()).expect("serialises");
    let back: PipelineParams = serde_json::from_str(&json).expect("deserialises");
    assert_eq!(back, PipelineParams::default());
    let partial: PipelineParams =
        serde_json::from_str(r#"{"detect_every": 8, "track": {"max_missed": 5}}"#)
            .expect("partial");
    assert_eq!(partial.detect_every, 8);
    assert_eq!(partial.track.max_missed, 5);
    assert_eq!(partial.refine, RefineParams::default());
}

// ---- Synthetic frames: shadows are not foreground. ----

const W: i32 = 320;
const H: i32 = 240;
/// The bright object: 20 × 50 px.
const OBJ_W: i32 = 20;
const OBJ_H: i32 = 50;
/// Its shadow, cast to its right on the ground: 30 × 50 px.
const SHADOW_W: i32 = 30;

/// A frame of a textured gray background with the object (bright, textured) at `x` and its
/// shadow (the background at 60 % brightness: darker but not black, same colour) right of it.
fn synthetic_frame(x: i32) -> Mat {
    let mut image = Mat::new_rows_cols_with_default(H, W, CV_8UC3, Scalar::all(0.0)).expect("mat");
    let top = 120;
    for row in 0..H {
        for col in 0..W {
            // A deterministic texture around 140.
            let background = 140 + (row * 7 + col * 13) % 23 - 11;
            let in_object = col >= x && col < x + OBJ_W && row >= top && row < top + OBJ_H;
            let in_shadow =
                col >= x + OBJ_W && col < x + OBJ_W + SHADOW_W && row >= top && row < top + OBJ_H;
            let value = if in_object {
                // Bright and textured (relative to the object, so its texture moves with it).
                let (r, c) = (row - top, col - x);
                if ((r / 5) + (c / 5)) % 2 == 0 {
                    250
                } else {
                    200
                }
            } else if in_shadow {
                background * 6 / 10
            } else {
                background
            };
            let v = value.clamp(0, 255) as u8;
            *image.at_2d_mut::<Vec3b>(row, col).expect("pixel") = Vec3b::from([v, v, v]);
        }
    }
    image
}

#[test]
fn shadows_are_not_foreground_and_do_not_enlarge_refined_boxes() {
    let params = RefineParams {
        work_scale: 1.0,
        flow_scale: 0.5,
        ..RefineParams::default()
    };
    let mut refiner = Refiner::new(params.clone()).expect("refiner");
    // Learn the empty background, then the object with its shadow moves right 3 px a frame.
    let empty = synthetic_frame(-1000);
    for _ in 0..30 {
        refiner.update(&empty).expect("update");
    }
    let mut x = 20;
    for _ in 0..40 {
        refiner.update(&synthetic_frame(x)).expect("update");
        x += 3;
    }
    let x = x - 3; // the object's left edge in the last frame
    let top = 120;

    // MOG2 does label the shadow 127 (shadow detection on) ...
    let raw = refiner.raw_mask().clone();
    let shadow_rect = Rect::new(x + OBJ_W + 4, top + 4, SHADOW_W - 8, OBJ_H - 8);
    let shadow_roi = raw.roi(shadow_rect).expect("roi");
    let mut shadow_pixels = 0;
    let mut foreground_pixels = 0;
    for row in 0..shadow_roi.rows() {
        for col in 0..shadow_roi.cols() {
            match *shadow_roi.at_2d::<u8>(row, col).expect("pixel") {
                127 => shadow_pixels += 1,
                255 => foreground_pixels += 1,
                _ => {}
            }
        }
    }
    let area = shadow_rect.width * shadow_rect.height;
    println!("shadow area: {shadow_pixels} of {area} px shadow, {foreground_pixels} foreground");
    assert!(
        shadow_pixels * 10 >= area * 8,
        "MOG2 should mark the shadow 127: {shadow_pixels} of {area}"
    );

    // ... and the region of the object excludes it.
    let regions = refiner.regions().expect("regions").to_vec();
    println!("regions: {regions:?}");
    let object = [x as f32, top as f32, OBJ_W as f32, OBJ_H as f32];
    let region = regions
        .iter()
        .max_by(|a, b| iou_ltwh(a.ltwh(), object).total_cmp(&iou_ltwh(b.ltwh(), object)))
        .expect("a foreground region");
    assert!(
        iou_ltwh(region.ltwh(), object) > 0.7,
        "the region {region:?} should be the object {object:?}"
    );
    let region_right = region.left_px + region.width_px;
    assert!(
        region_right <= (x + OBJ_W) as f32 + 4.0,
        "the region {region:?} extends into the shadow (object ends at {})",
        x + OBJ_W
    );

    // A detection box around object and shadow is refined to the object.
    let detection = Detection {
        class: RoadUserClass::Pedestrian,
        score: 0.9,
        left_px: x as f32 - 2.0,
        top_px: top as f32 - 2.0,
        width_px: (OBJ_W + SHADOW_W) as f32 * 0.8,
        height_px: OBJ_H as f32 + 4.0,
    };
    let refined = refine_detections(
        &RefineParams {
            enabled: true,
            min_overlap: 0.4,
            ..params
        },
        &[detection],
        &regions,
    );
    println!("detection {detection:?} refined to {:?}", refined[0]);
    assert!(
        iou_ltwh(
            [
                refined[0].left_px,
                refined[0].top_px,
                refined[0].width_px,
                refined[0].height_px
            ],
            object
        ) > 0.7,
        "refined {:?}",
        refined[0]
    );
}

#[test]
fn refiner_cost_per_frame_on_vtest() {
    let frames: Vec<Frame> = DecodedStream::spawn(&vtest(), &DecodeParams::default())
        .expect("opens")
        .take(60)
        .collect::<Result<_, _>>()
        .expect("decodes");
    for work_scale in [0.5, 1.0] {
        let mut refiner = Refiner::new(RefineParams {
            work_scale,
            ..RefineParams::default()
        })
        .expect("refiner");
        let (mut update_s, mut regions_s, mut count) = (0.0, 0.0, 0);
        for frame in &frames {
            let started = Instant::now();
            refiner.update(&frame.image).expect("update");
            update_s += started.elapsed().as_secs_f64();
            let started = Instant::now();
            count += refiner.regions().expect("regions").len();
            regions_s += started.elapsed().as_secs_f64();
        }
        let n = frames.len() as f64;
        println!(
            "refiner at work scale {work_scale}: MOG2 update {:.1} ms/frame, regions (morphology, components, Farnebäck at 0.25) {:.1} ms/frame, {:.1} regions/frame",
            update_s * 1000.0 / n,
            regions_s * 1000.0 / n,
            count as f64 / n
        );
        assert!(count > 0, "no foreground region in 60 frames of vtest.avi");
    }
}
