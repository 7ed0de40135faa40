//! `crosswatch-bench multiview`: does fusing several cameras beat the best one, on real
//! camera placements? The PETS 2009 S2.L1 case of `crosswatch_eval::multiview`:
//!
//! 1. The per-camera noise is measured on real footage: `crosswatch ingest`'s pipeline
//!    (YOLOX, background refinement, image tracker, the default settings) runs over View
//!    001 (vtest.avi), and its track points are compared with View 001's ground-truth
//!    boxes (`gt.txt`).
//! 2. The S2.L1 world trajectories (`s2l1_world_gt.csv`) are seen through the eight real
//!    Tsai calibrations, each turned by a calibration error drawn from 3–15 px, with that
//!    noise; each camera is scored alone and all eight fused, on the ground within 1 m.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use crosswatch_eval::multiview::{MultiviewReport, ProjectedCase, TruthPoint, run_projected};
use crosswatch_eval::noise::BoxNoise;
use crosswatch_eval::{MotBox, read_mot};
use crosswatch_fusion::{FusionCamera, FusionParams, TrackerParams};
use crosswatch_geometry::TsaiModel;
use crosswatch_ingest::detect::{DEFAULT_INTRA_THREADS, YoloxDetector};
use crosswatch_ingest::pipeline::{FrameOutput, Pipeline, PipelineParams};
use crosswatch_ingest::video::VideoSource;
use rand::{Rng, SeedableRng};

use crate::record;

/// Frames per second of PETS 2009 S2.L1 (its ground truth's frame grid).
const PETS_FPS: f64 = 7.0;

#[derive(Args, Debug)]
pub struct MultiviewBenchArgs {
    /// The shared folder beside the repository (its `data/` has `pets2009/`, `video/`,
    /// `models/`).
    #[arg(long, env = "CROSSWATCH_SHARED", default_value = "../shared")]
    shared: PathBuf,
    #[arg(long, env = "CROSSWATCH_MODEL")]
    model: Option<PathBuf>,
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    ort_lib: Option<PathBuf>,
    /// The range each view's calibration error is drawn from, pixels (`MIN,MAX`; the
    /// issue's case: Wildtrack's measured box-to-calibration disagreement, 3–15 px).
    #[arg(long, value_delimiter = ',', default_values_t = [3.0, 15.0])]
    calibration_error_px: Vec<f64>,
    /// The fused tracker's `min_multiview_support` (default: the product's): drop fused
    /// tracks that two cameras saw at fewer than this share of the frames two could.
    #[arg(long)]
    min_multiview_support: Option<f64>,
    /// Seeds of the noise and calibration errors: one run per seed.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    seeds: Vec<u64>,
    #[arg(long)]
    json: bool,
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
}

/// The track points `crosswatch ingest`'s pipeline reports for a video, as MOT boxes
/// (frame = frame index + 1, id = track id).
fn pipeline_boxes(video: &Path, model: &Path, ort_lib: &Path) -> Result<Vec<MotBox>> {
    // The pipeline's defaults are `crosswatch ingest`'s (detection every 4 frames).
    let params = PipelineParams::default();
    let detector = YoloxDetector::with_threads(
        ort_lib,
        model,
        params.score_threshold,
        params.nms_iou,
        DEFAULT_INTRA_THREADS,
    )?;
    let mut pipeline = Pipeline::new(Some(Box::new(detector)), params)?;
    let mut boxes = Vec::new();
    let mut add = |outputs: Vec<FrameOutput>| {
        for out in outputs {
            for p in out.track_points {
                boxes.push(MotBox {
                    frame: out.frame_index as u32 + 1,
                    id: p.track_id as i64,
                    left_px: f64::from(p.left_px),
                    top_px: f64::from(p.top_px),
                    width_px: f64::from(p.width_px),
                    height_px: f64::from(p.height_px),
                    score: 1.0,
                });
            }
        }
    };
    for frame in VideoSource::open(video)? {
        add(pipeline.push(frame?)?);
    }
    add(pipeline.finish()?);
    Ok(boxes)
}

/// `s2l1_world_gt.csv` (track_id, class, t, x, y) on the 7 fps frame grid.
fn pets_truth(path: &Path) -> Result<Vec<TruthPoint>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let number = |k: usize| -> Result<f64> {
            f.get(k)
                .and_then(|v| v.trim().parse().ok())
                .with_context(|| format!("{}:{}: bad field {k}", path.display(), i + 1))
        };
        points.push(TruthPoint {
            frame: (number(2)? * PETS_FPS).round() as u32,
            id: number(0)? as i64,
            ground_m: [number(3)?, number(4)?],
        });
    }
    if points.is_empty() {
        bail!("{}: no ground truth", path.display());
    }
    Ok(points)
}

pub fn run(args: &MultiviewBenchArgs) -> Result<()> {
    let data = args.shared.join("data");
    let model = args
        .model
        .clone()
        .unwrap_or_else(|| data.join("models/yolox_nano_416.onnx"));
    let ort_lib = args
        .ort_lib
        .as_deref()
        .context("--ort-lib (or CROSSWATCH_ORT_LIB) is needed for the multiview benchmark")?;
    let pets = data.join("pets2009");
    let video = data.join("video/vtest.avi");
    let started = std::time::Instant::now();

    // 1. The noise of View 001's pipeline against its ground-truth boxes.
    let reported = pipeline_boxes(&video, &model, ort_lib)?;
    let truth_boxes = read_mot(pets.join("gt.txt"))?;
    let noise = BoxNoise::measure(&truth_boxes, &reported, [768.0, 576.0]);
    let pipeline_s = started.elapsed().as_secs_f64();

    // 2. The eight views.
    let cameras: Vec<FusionCamera> = (1..=8)
        .map(|view| {
            let path = pets.join(format!("View_{view:03}.xml"));
            let tsai = TsaiModel::from_xml_file(&path)?;
            Ok(FusionCamera {
                camera_id: format!("view{view:03}"),
                model: tsai.camera_model().clone(),
                image_size_px: [tsai.width_px, tsai.height_px],
            })
        })
        .collect::<Result<_>>()?;
    let truth = pets_truth(&pets.join("s2l1_world_gt.csv"))?;
    let defaults = TrackerParams::default();
    let tracker = TrackerParams {
        min_multiview_support: args
            .min_multiview_support
            .unwrap_or(defaults.min_multiview_support),
        ..defaults
    };
    let mut runs = Vec::new();
    for &seed in &args.seeds {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let &[min_px, max_px] = args.calibration_error_px.as_slice() else {
            bail!("--calibration-error-px: expected MIN,MAX");
        };
        if !(0.0 <= min_px && min_px <= max_px) {
            bail!("--calibration-error-px {min_px},{max_px}: expected 0 ≤ MIN ≤ MAX");
        }
        let errors: Vec<f64> = cameras
            .iter()
            .map(|_| min_px + (max_px - min_px) * rng.random::<f64>())
            .collect();
        let report = run_projected(&ProjectedCase {
            cameras: &cameras,
            calibration_error_px: &errors,
            truth: &truth,
            fps: PETS_FPS,
            noise: &noise,
            seed,
            fusion: FusionParams::default(),
            tracker: tracker.clone(),
        })?;
        runs.push((seed, report));
    }
    let record = serde_json::json!({
        "bench": "multiview",
        "unix_time_s": record::unix_time_s()?,
        "build": record::BUILD_PROFILE,
        "case": "pets2009-s2l1-projected",
        "calibration_error_px": args.calibration_error_px,
        "min_multiview_support": tracker.min_multiview_support,
        "noise": noise,
        "pipeline_s": pipeline_s,
        "runs": runs.iter().map(|(seed, r)| serde_json::json!({"seed": seed, "report": r})).collect::<Vec<_>>(),
        "peak_rss_mib": record::peak_rss_mib(),
    });
    let path = record::write(&args.results, "bench-multiview", &record)?;
    if args.json {
        println!("{}", serde_json::to_string(&record)?);
    } else {
        print_noise(&noise);
        for (seed, report) in &runs {
            print_report(*seed, report);
        }
        println!("record: {}", path.display());
    }
    Ok(())
}

fn print_noise(n: &BoxNoise) {
    println!(
        "per-camera noise measured on View 001 ({} frames):",
        n.frames
    );
    println!(
        "  misses by visibility ≤0.25/≤0.5/≤0.75/≤1: {:.2} {:.2} {:.2} {:.2} (of {:?} boxes)",
        n.miss_rate_by_visibility[0],
        n.miss_rate_by_visibility[1],
        n.miss_rate_by_visibility[2],
        n.miss_rate_by_visibility[3],
        n.boxes_by_visibility
    );
    println!(
        "  centre {:+.3} ± {:.3} h, bottom {:+.3} ± {:.3} h, ln height {:+.3} ± {:.3}, ln width {:+.3} ± {:.3}",
        n.centre_offset[0],
        n.centre_offset[1],
        n.bottom_offset[0],
        n.bottom_offset[1],
        n.log_height_ratio[0],
        n.log_height_ratio[1],
        n.log_width_ratio[0],
        n.log_width_ratio[1]
    );
    println!(
        "  merged neighbours {:.2}, false tracks {:.3}/frame × {:.1} frames, id changes {:.3}/frame",
        n.merge_rate, n.false_tracks_per_frame, n.false_track_frames, n.id_change_rate
    );
}

fn print_report(seed: u64, r: &MultiviewReport) {
    println!(
        "seed {seed}: {} frames, {} truth points",
        r.frames, r.truth_points
    );
    println!(
        "  {:<9} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>8}",
        "run", "err px", "MOTA", "IDF1", "prec", "recall", "IDsw", "median m"
    );
    let line = |name: &str, error: Option<f64>, m: &crosswatch_eval::GroundMetrics| {
        println!(
            "  {:<9} {:>6} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6} {:>8.3}",
            name,
            error.map_or("—".to_string(), |e| format!("{e:.1}")),
            m.mot.mota,
            m.mot.idf1,
            m.mot.precision,
            m.mot.recall,
            m.mot.id_switches,
            m.median_error_m
        );
    };
    for c in &r.cameras {
        line(&c.camera_id, Some(c.calibration_error_px), &c.metrics);
    }
    line("fused", None, &r.fused);
    let best = r
        .cameras
        .iter()
        .find(|c| c.camera_id == r.best_camera)
        .map_or(f64::NAN, |c| c.metrics.mot.mota);
    println!(
        "  fused − best ({}): MOTA {:+.3}; {} fused ids for {} people, {} tracks merged, {} dropped",
        r.best_camera,
        r.fused.mot.mota - best,
        r.fused.mot.num_pred_ids,
        r.fused.mot.num_gt_ids,
        r.merged_tracks,
        r.dropped_tracks
    );
}
