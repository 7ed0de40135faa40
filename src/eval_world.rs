//! `crosswatch eval world`: a run's ground-plane tracks against world ground truth.
//!
//! Ground truth is a trajectory CSV (`track_id,class,t,x,y`, as `crosswatch synth`
//! writes it). The frame grid is the ground truth's: its period is the median step
//! between consecutive distinct times, and a predicted point at time t (minus
//! `--start`) belongs to frame round(t / period). Predictions are the run's world
//! points (of an object's newest calibration, as in `positions`; a fused run's are
//! its fused points). Matching is within `--max-distance-m` on the ground.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use crosswatch_eval::{GroundMetrics, GroundPoint, evaluate_ground};
use crosswatch_ingest::trajectory_csv::read_trajectory_csv;
use crosswatch_schema::layout;
use crosswatch_store::Store;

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

/// Evaluates and returns the metrics (printing is the caller's).
pub fn evaluate(store: &Store, args: &EvalWorldArgs) -> Result<GroundMetrics> {
    if !(args.max_distance_m.is_finite() && args.max_distance_m > 0.0) {
        bail!(
            "--max-distance-m {}: must be a positive number of metres",
            args.max_distance_m
        );
    }
    let start_unix_s = layout::parse_utc_s(&args.start).with_context(|| {
        format!(
            "--start {:?}: expected Unix seconds or RFC 3339 UTC",
            args.start
        )
    })?;
    if !store.runs()?.iter().any(|r| r.run_id == args.run) {
        bail!("store {} has no run {}", store.dir().display(), args.run);
    }
    let gt_file = read_trajectory_csv(&args.gt, 0.0)?;
    let mut times: Vec<f64> = gt_file
        .tracks
        .iter()
        .flat_map(|t| t.points.iter().map(|p| p.t_s))
        .collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    let mut steps: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 1e-9)
        .collect();
    steps.sort_by(f64::total_cmp);
    let Some(&period_s) = steps.get(steps.len() / 2) else {
        bail!(
            "{}: needs samples at two or more times to define frames",
            args.gt.display()
        );
    };
    let frame_of = |t_s: f64| -> Result<u32> {
        let f = (t_s / period_s).round();
        if !(0.0..=f64::from(u32::MAX)).contains(&f) {
            bail!("time {t_s} s is outside the ground truth's frame grid (period {period_s} s)");
        }
        Ok(f as u32)
    };
    let mut gt = Vec::new();
    let mut gt_ids: HashMap<&str, i64> = HashMap::new();
    for track in &gt_file.tracks {
        let n = gt_ids.len() as i64 + 1;
        let id = *gt_ids.entry(track.source_track_id.as_str()).or_insert(n);
        for p in &track.points {
            gt.push(GroundPoint {
                frame: frame_of(p.t_s)?,
                id,
                x_m: p.x_m,
                y_m: p.y_m,
            });
        }
    }
    let points = store.world_points_of_run(args.run)?;
    if points.is_empty() {
        bail!("run {} has no world points", args.run);
    }
    let mut newest: HashMap<i64, i64> = HashMap::new();
    for p in &points {
        let c = p.calibration_id.unwrap_or(-1);
        let e = newest.entry(p.object_id).or_insert(c);
        *e = (*e).max(c);
    }
    let mut pred = Vec::new();
    for p in &points {
        if p.calibration_id.unwrap_or(-1) == newest[&p.object_id] {
            pred.push(GroundPoint {
                frame: frame_of(p.t_s - start_unix_s)?,
                id: p.object_id,
                x_m: p.x_m,
                y_m: p.y_m,
            });
        }
    }
    Ok(evaluate_ground(&gt, &pred, args.max_distance_m))
}

pub fn run(store: &Store, args: &EvalWorldArgs) -> Result<()> {
    let m = evaluate(store, args)?;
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
