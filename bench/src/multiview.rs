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
use crosswatch_eval::multiview::{
    MultiviewReport, ProjectedCase, TrueViews, TruthPoint, run_projected, wildtrack_case,
};
use crosswatch_eval::noise::BoxNoise;
use crosswatch_eval::wildtrack::{
    load_wildtrack_annotations, wildtrack_fusion_cameras, wildtrack_params,
};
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

/// Frames per second of Wildtrack's annotations (every 5th frame of its 10 fps videos).
const WILDTRACK_ANNOTATED_FPS: f64 = 2.0;

/// A case of the bench (`--cases`).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum MultiviewCase {
    Pets,
    Wildtrack,
    /// The whole image path: `crosswatch synth --scene plaza` with real people's crops,
    /// `ingest --site` with YOLOX, `eval world`.
    Plaza,
}

impl MultiviewCase {
    fn record_name(self) -> &'static str {
        match self {
            MultiviewCase::Pets => "pets2009-s2l1-projected",
            MultiviewCase::Wildtrack => "wildtrack-annotated",
            MultiviewCase::Plaza => "synthetic-plaza-yolox",
        }
    }
}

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
    /// The fused tracker's `max_contradicted_share` (default: the product's): drop fused
    /// tracks more than this share of whose points other cameras contradict (1: none).
    #[arg(long)]
    max_contradicted_share: Option<f64>,
    /// The fused tracker's `min_contradicting_cameras` (default: the product's).
    #[arg(long)]
    min_contradicting_cameras: Option<u32>,
    /// The fusion's `calibration_std_px` (default: the product's): how far, in pixels, it
    /// takes a calibration to be from its image.
    #[arg(long)]
    calibration_std_px: Option<f64>,
    /// The fusion's `hidden_bottom_std_factor` (default: the product's): how much less a
    /// box whose feet a nearer box hides is trusted (1: as much as any).
    #[arg(long)]
    hidden_bottom_std_factor: Option<f64>,
    /// The cases: `pets` (PETS 2009 S2.L1's eight placements, trajectories drawn as
    /// cylinders, a drawn calibration error), `wildtrack` (Wildtrack's seven
    /// calibrations and annotated boxes, 2 fps) and `plaza` (the synthetic plaza, its
    /// people real people's crops from vtest.avi, rendered to video and ingested with
    /// YOLOX: the detector and image tracker run, not a noise model).
    #[arg(long, value_delimiter = ',', default_value = "pets,wildtrack,plaza")]
    cases: Vec<MultiviewCase>,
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

    let defaults = TrackerParams::default();
    let tracker = TrackerParams {
        max_contradicted_share: args
            .max_contradicted_share
            .unwrap_or(defaults.max_contradicted_share),
        min_contradicting_cameras: args
            .min_contradicting_cameras
            .unwrap_or(defaults.min_contradicting_cameras),
        ..defaults
    };
    let fusion_defaults = FusionParams::default();
    let fusion = FusionParams {
        calibration_std_px: args
            .calibration_std_px
            .unwrap_or(fusion_defaults.calibration_std_px),
        hidden_bottom_std_factor: args
            .hidden_bottom_std_factor
            .unwrap_or(fusion_defaults.hidden_bottom_std_factor),
        ..fusion_defaults
    };
    let &[min_px, max_px] = args.calibration_error_px.as_slice() else {
        bail!("--calibration-error-px: expected MIN,MAX");
    };
    if !(0.0 <= min_px && min_px <= max_px) {
        bail!("--calibration-error-px {min_px},{max_px}: expected 0 ≤ MIN ≤ MAX");
    }
    if !args.json {
        print_noise(&noise);
    }
    for case in &args.cases {
        if *case == MultiviewCase::Plaza {
            run_plaza(args, &data, &model, ort_lib, &fusion, &tracker)?;
            continue;
        }
        // The case's cameras, truth, views, frame rate and calibration error range.
        let wildtrack_views;
        let (cameras, truth, views, fps, error_range_px) = match case {
            MultiviewCase::Pets => {
                // The eight views, the world trajectories drawn as cylinders.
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
                (
                    cameras,
                    truth,
                    TrueViews::Cylinders,
                    PETS_FPS,
                    [min_px, max_px],
                )
            }
            MultiviewCase::Plaza => unreachable!("run above"),
            MultiviewCase::Wildtrack => {
                // The seven real calibrations and the annotated boxes, which carry the
                // calibrations' real disagreement: no error is added.
                let wildtrack = data.join("wildtrack");
                let cameras = wildtrack_fusion_cameras(&wildtrack.join("calibrations"))?;
                let frames = load_wildtrack_annotations(&wildtrack.join("annotations_positions"))?;
                let (truth, boxes) = wildtrack_case(&frames, &cameras);
                wildtrack_views = boxes;
                (
                    cameras,
                    truth,
                    TrueViews::Annotated(&wildtrack_views),
                    WILDTRACK_ANNOTATED_FPS,
                    [0.0, 0.0],
                )
            }
        };
        let case_noise = noise.at_frame_rate(PETS_FPS, fps);
        // Wildtrack's boxes are drawn around the annotated position: their bottom centre is
        // the position, not a near edge (`wildtrack_params`).
        let case_fusion = match case {
            MultiviewCase::Pets | MultiviewCase::Plaza => fusion.clone(),
            MultiviewCase::Wildtrack => FusionParams {
                footprint_half_depth_m: wildtrack_params().footprint_half_depth_m,
                footprint_half_depth_std_m: wildtrack_params().footprint_half_depth_std_m,
                ..fusion.clone()
            },
        };
        let mut runs = Vec::new();
        for &seed in &args.seeds {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let [min_px, max_px] = error_range_px;
            let errors: Vec<f64> = cameras
                .iter()
                .map(|_| min_px + (max_px - min_px) * rng.random::<f64>())
                .collect();
            let report = run_projected(&ProjectedCase {
                cameras: &cameras,
                views,
                calibration_error_px: &errors,
                truth: &truth,
                fps,
                noise: &case_noise,
                seed,
                fusion: case_fusion.clone(),
                tracker: tracker.clone(),
            })?;
            runs.push((seed, report));
        }
        let record = serde_json::json!({
            "bench": "multiview",
            "unix_time_s": record::unix_time_s()?,
            "build": record::BUILD_PROFILE,
            "case": case.record_name(),
            "fps": fps,
            "calibration_error_px": error_range_px,
            "max_contradicted_share": tracker.max_contradicted_share,
            "min_contradicting_cameras": tracker.min_contradicting_cameras,
            "calibration_std_px": fusion.calibration_std_px,
            "hidden_bottom_std_factor": fusion.hidden_bottom_std_factor,
            "noise": case_noise,
            "pipeline_s": pipeline_s,
            "runs": runs.iter().map(|(seed, r)| serde_json::json!({"seed": seed, "report": r})).collect::<Vec<_>>(),
            "peak_rss_mib": record::peak_rss_mib(),
        });
        let header = format!(
            "case {} ({} cameras, {fps} fps, calibration error {}–{} px):",
            case.record_name(),
            cameras.len(),
            error_range_px[0],
            error_range_px[1]
        );
        write_and_print(args, &record, &header, &runs)?;
    }
    Ok(())
}

/// Writes a case's record and prints it: the JSON line with `--json`, else `header` and
/// each seed's report.
fn write_and_print(
    args: &MultiviewBenchArgs,
    record: &serde_json::Value,
    header: &str,
    runs: &[(u64, MultiviewReport)],
) -> Result<()> {
    let path = record::write(&args.results, "bench-multiview", record)?;
    if args.json {
        println!("{}", serde_json::to_string(record)?);
    } else {
        println!("{header}");
        for (seed, report) in runs {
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
    let Some(best) = r.cameras.iter().find(|c| c.camera_id == r.best_camera) else {
        return;
    };
    let (mota, precision) = (
        r.fused.mot.mota - best.metrics.mot.mota,
        r.fused.mot.precision - best.metrics.mot.precision,
    );
    println!(
        "  fused − best ({}): MOTA {mota:+.3} (target ≥ +0.05), precision {precision:+.3} (≥ −0.02), \
         fused median {:.3} m (≤ 0.25): {}",
        r.best_camera,
        r.fused.median_error_m,
        if mota >= 0.05 && precision >= -0.02 && r.fused.median_error_m <= 0.25 {
            "met"
        } else {
            "NOT met"
        }
    );
    println!(
        "  {} fused ids for {} people; {} tracks merged, {} dropped, {} shadowed predictions dropped",
        r.fused.mot.num_pred_ids,
        r.fused.mot.num_gt_ids,
        r.merged_tracks,
        r.dropped_tracks,
        r.shadowed_points
    );
}

/// Case (c): for each seed, the synthetic plaza (fourteen pedestrians, four cameras) with
/// real people's walking crops cut from vtest.avi by its ground truth, rendered to MJPG
/// video, ingested as a site with YOLOX (`crosswatch ingest --site`'s code and defaults),
/// each camera's run and the fused run scored by `crosswatch eval world`'s code against
/// the scene's world trajectories. The calibrations are exact (the scene is rendered
/// through them); detector, image tracker and fusion are the product's.
fn run_plaza(
    args: &MultiviewBenchArgs,
    data: &Path,
    model: &Path,
    ort_lib: &Path,
    fusion: &FusionParams,
    tracker: &TrackerParams,
) -> Result<()> {
    use crosswatch_orchestrate::StoreConfig;
    use crosswatch_orchestrate::camera_ingest::{
        DEFAULT_BATCH_FRAMES, DEFAULT_DETECT_EVERY, DetectorChoice, IngestOptions,
    };
    use crosswatch_orchestrate::eval_world::{WorldEvaluation, evaluate_world};
    use crosswatch_orchestrate::progress::NoProgress;
    use crosswatch_orchestrate::site_ingest::ingest_site;

    if *fusion != FusionParams::default() || *tracker != TrackerParams::default() {
        bail!(
            "the plaza case runs `ingest --site`, which takes the product's fusion settings; \
             run it without --calibration-std-px, --hidden-bottom-std-factor, --max-contradicted-share, --min-contradicting-cameras"
        );
    }
    let started = std::time::Instant::now();
    let pets = data.join("pets2009");
    let crops = crosswatch_synth::PersonCrops::cut(
        &data.join("video/vtest.avi"),
        &pets.join("gt.txt"),
        PETS_FPS,
        crosswatch_synth::CropOptions::default(),
    )?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let mut runs = Vec::new();
    let mut fps = 0.0;
    let mut camera_count = 0;
    for &seed in &args.seeds {
        let scene = crosswatch_synth::scene("plaza", seed, None)?;
        fps = scene.fps;
        camera_count = scene.cameras.len();
        let dir = tempfile::tempdir()?;
        let files = crosswatch_synth::write_scene(
            &scene,
            &dir.path().join("scene"),
            Some(&crops),
            |_, _| {},
        )?;
        let config = StoreConfig::local(dir.path().join("store"));
        let options = IngestOptions {
            detector: DetectorChoice::Yolox {
                model: model.to_owned(),
                ort_lib: ort_lib.to_owned(),
            },
            detect_every: DEFAULT_DETECT_EVERY,
            fps: None,
            start_unix_s: 0.0,
            batch_frames: DEFAULT_BATCH_FRAMES,
            max_frames: None,
            seal_every_batches: 0,
        };
        let summary = ingest_site(&config, &files.site_file, &options, &NoProgress)?;
        let score = |run_id: i64| {
            runtime.block_on(evaluate_world(
                &config,
                &WorldEvaluation {
                    gt: &files.world_csv,
                    run_id,
                    max_distance_m: 1.0,
                    start_unix_s: 0.0,
                },
            ))
        };
        let mut cameras = Vec::new();
        for c in &summary.cameras {
            cameras.push(crosswatch_eval::multiview::CameraScore {
                camera_id: c.camera.clone(),
                calibration_error_px: 0.0,
                boxes: c.track_points,
                metrics: score(c.run_id)?,
            });
        }
        let fused = score(summary.fused_run_id)?;
        let best_camera = crosswatch_eval::multiview::best_camera(&cameras);
        let report = MultiviewReport {
            frames: files.frames_per_camera as u32,
            truth_points: files.world_rows as usize,
            cameras,
            fused,
            unfused_boxes: summary.cameras.iter().map(|c| c.unfused_boxes).sum(),
            merged_tracks: summary.merged_tracks,
            dropped_tracks: summary.dropped_tracks,
            shadowed_points: summary.shadowed_points,
            best_camera,
        };
        runs.push((seed, report));
    }
    let record = serde_json::json!({
        "bench": "multiview",
        "unix_time_s": record::unix_time_s()?,
        "build": record::BUILD_PROFILE,
        "case": MultiviewCase::Plaza.record_name(),
        "fps": fps,
        "calibration_error_px": [0.0, 0.0],
        "crop_sequences": crops.sequences.len(),
        "detector": model.file_name().and_then(|n| n.to_str()),
        "seconds": started.elapsed().as_secs_f64(),
        "runs": runs.iter().map(|(seed, r)| serde_json::json!({"seed": seed, "report": r})).collect::<Vec<_>>(),
        "peak_rss_mib": record::peak_rss_mib(),
    });
    let header = format!(
        "case {} ({camera_count} cameras, {fps} fps, {} people's walking sequences, YOLOX, exact calibrations):",
        MultiviewCase::Plaza.record_name(),
        crops.sequences.len(),
    );
    write_and_print(args, &record, &header, &runs)
}
