//! `crosswatch eval …` and `crosswatch detect`: tracking and detection quality.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use crosswatch_eval::wildtrack::{evaluate_wildtrack, wildtrack_params};
use crosswatch_fusion::FusionParams;
use crosswatch_orchestrate::StoreConfig;
use crosswatch_orchestrate::camera_ingest::parse_start_unix_s;
use crosswatch_orchestrate::eval_world::{WorldEvaluation, evaluate_world};

use crate::progress::Bar;

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// CLEAR MOT and identity metrics of a MOTChallenge prediction against ground truth.
    Mot {
        /// Ground truth, MOTChallenge CSV (frame,id,left,top,w,h,…).
        #[arg(long)]
        gt: PathBuf,
        /// Predictions, same format.
        #[arg(long)]
        pred: PathBuf,
        /// IoU at or above which a prediction matches a ground-truth box.
        #[arg(long, default_value_t = 0.5)]
        iou: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Ground-plane MOTA, IDF1 and position error of a run against world ground truth.
    World(EvalWorldArgs),
    /// Multi-camera fusion on the Wildtrack annotations: ground error and association.
    Wildtrack(WildtrackArgs),
}

#[derive(Args, Debug)]
pub struct EvalWorldArgs {
    /// World ground truth, trajectory CSV `track_id,class,t,x,y` (t s, x y m).
    #[arg(long)]
    pub gt: PathBuf,
    /// The run to evaluate (a fused run or a single-camera run).
    #[arg(long)]
    pub run: i64,
    /// A prediction matches a ground-truth position within this distance, metres.
    #[arg(long, default_value_t = 1.0)]
    pub max_distance_m: f64,
    /// UTC time of the ground truth's t = 0 (the ingest's --start).
    #[arg(long, default_value = "0")]
    pub start: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct WildtrackArgs {
    /// The Wildtrack folder (with `annotations_positions/` and `calibrations/`).
    #[arg(long)]
    pub dir: PathBuf,
    /// The reference camera (view index 0–6; C1 = 0).
    #[arg(long, default_value_t = 0)]
    pub reference_camera: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct DetectArgs {
    /// The video file (anything OpenCV's FFmpeg backend decodes).
    video: PathBuf,
    /// The ONNX detector (YOLOX export, input `images`, output `output`).
    #[arg(long, env = "CROSSWATCH_MODEL")]
    model: PathBuf,
    /// ONNX Runtime's shared library (libonnxruntime.so).
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    ort_lib: PathBuf,
    /// Frames to process from the start.
    #[arg(long, default_value_t = 25)]
    frames: u64,
    /// Minimum detection score.
    #[arg(long, default_value_t = 0.3)]
    score: f32,
    /// IoU above which overlapping boxes of a class are suppressed.
    #[arg(long, default_value_t = 0.45)]
    nms_iou: f32,
}

pub fn run(config: &StoreConfig, cmd: &EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Mot {
            gt,
            pred,
            iou,
            json,
        } => {
            if !(0.0..=1.0).contains(iou) {
                bail!("--iou {iou}: must be in [0, 1]");
            }
            let gt = crosswatch_eval::read_mot(gt)?;
            let pred = crosswatch_eval::read_mot(pred)?;
            let metrics = crosswatch_eval::evaluate(&gt, &pred, *iou)?;
            if *json {
                println!("{}", metrics.to_json());
            } else {
                println!("{metrics}");
            }
            Ok(())
        }
        EvalCommand::World(args) => world(config, args),
        EvalCommand::Wildtrack(args) => wildtrack(args),
    }
}

fn world(config: &StoreConfig, args: &EvalWorldArgs) -> Result<()> {
    let what = WorldEvaluation {
        gt: &args.gt,
        run_id: args.run,
        max_distance_m: args.max_distance_m,
        start_unix_s: parse_start_unix_s("--start", &args.start)?,
    };
    let m = crate::runtime()?.block_on(evaluate_world(config, &what))?;
    if args.json {
        println!("{}", m.to_json());
        return Ok(());
    }
    let r = &m.mot;
    println!(
        "run {} against {} (match within {} m)",
        args.run,
        args.gt.display(),
        m.max_distance_m
    );
    for (name, value) in [
        ("mota", format!("{:.4}", r.mota)),
        ("idf1", format!("{:.4}", r.idf1)),
        ("precision", format!("{:.4}", r.precision)),
        ("recall", format!("{:.4}", r.recall)),
        ("num_gt", r.num_gt.to_string()),
        ("num_predictions", r.num_predictions.to_string()),
        ("false_positives", r.false_positives.to_string()),
        ("false_negatives", r.false_negatives.to_string()),
        ("id_switches", r.id_switches.to_string()),
        ("num_gt_ids", r.num_gt_ids.to_string()),
        ("num_pred_ids", r.num_pred_ids.to_string()),
        ("mean_error_m", format!("{:.3}", m.mean_error_m)),
        ("median_error_m", format!("{:.3}", m.median_error_m)),
        ("p90_error_m", format!("{:.3}", m.p90_error_m)),
    ] {
        println!("{name:<18} {value:>12}");
    }
    Ok(())
}

fn wildtrack(args: &WildtrackArgs) -> Result<()> {
    for sub in ["annotations_positions", "calibrations"] {
        if !args.dir.join(sub).is_dir() {
            bail!(
                "{}: not a Wildtrack folder (no {sub}/ inside)",
                args.dir.display()
            );
        }
    }
    let params = FusionParams {
        reference_camera: args.reference_camera,
        ..wildtrack_params()
    };
    let report = evaluate_wildtrack(&args.dir, &params)
        .with_context(|| format!("evaluating the fusion on {}", args.dir.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{report}");
    }
    Ok(())
}

pub fn detect(args: &DetectArgs) -> Result<()> {
    use crosswatch_ingest::detect::{Detector, YoloxDetector};
    let mut detector = YoloxDetector::new(&args.ort_lib, &args.model, args.score, args.nms_iou)?;
    let video = crosswatch_ingest::video::VideoSource::open(&args.video)?;
    println!(
        "{}: {}x{} px, {:.2} fps, {} frames",
        args.video.display(),
        video.width_px(),
        video.height_px(),
        video.fps(),
        video
            .frame_count()
            .map_or("?".to_owned(), |n| n.to_string())
    );
    let total = video
        .frame_count()
        .map_or(args.frames, |n| n.min(args.frames));
    let bar = Bar::new("{spinner} detecting [{bar:20}] {pos}/{len} frames {msg}");
    bar.inner().set_length(total);
    let mut per_class: std::collections::BTreeMap<String, u64> = Default::default();
    let (mut frames, mut busy_s) = (0u64, 0.0f64);
    for frame in video.take(args.frames as usize) {
        let frame = frame?;
        let t = std::time::Instant::now();
        let found = detector.detect(&frame.image)?;
        busy_s += t.elapsed().as_secs_f64();
        for d in &found {
            *per_class.entry(d.class.to_string()).or_default() += 1;
        }
        frames += 1;
        bar.inner().inc(1);
    }
    drop(bar);
    println!(
        "{frames} frames, {:.1} ms per frame in the detector",
        1000.0 * busy_s / frames.max(1) as f64
    );
    for (class, n) in per_class {
        println!(
            "  {class:<14} {n:>6} detections ({:.1} per frame)",
            n as f64 / frames.max(1) as f64
        );
    }
    Ok(())
}
