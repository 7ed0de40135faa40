//! A run's ground-plane tracks against world ground truth.
//!
//! Ground truth is a trajectory CSV (`track_id,class,t,x,y`, as `crosswatch synth`
//! writes it), on its own frame grid (`crosswatch_eval::evaluate_ground_samples`).
//! Predictions are the run's sealed world points by the newest-calibration rule of
//! `positions` (`crosswatch_query::views::newest_world_points_sql`; a fused run's are
//! its fused points), at their time minus the ground truth's start.

use std::collections::HashMap;
use std::path::Path;

use arrow::array::{Array, Float64Array, Int64Array};
use crosswatch_eval::{GroundMetrics, GroundSample, evaluate_ground_samples};
use crosswatch_ingest::trajectory_csv::read_trajectory_csv;
use crosswatch_query::views::newest_world_points_sql;

use crate::error::{OrchestrateError, Result, invalid};
use crate::store_config::StoreConfig;

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct WorldEvaluation<'a> {
    /// World ground truth, a trajectory CSV.
    pub gt: &'a Path,
    /// The run (fused or single-camera).
    pub run_id: i64,
    /// A prediction matches a ground-truth position within this distance, metres.
    pub max_distance_m: f64,
    /// UTC time of the ground truth's t = 0 (the ingest's start), Unix seconds.
    pub start_unix_s: f64,
}

/// Evaluates the run's world points against the ground truth.
pub async fn evaluate_world(
    config: &StoreConfig,
    what: &WorldEvaluation<'_>,
) -> Result<GroundMetrics> {
    if !(what.max_distance_m.is_finite() && what.max_distance_m > 0.0) {
        return invalid(format!(
            "--max-distance-m {}: must be a positive number of metres",
            what.max_distance_m
        ));
    }
    let store = config.open()?;
    let Some(run) = store.runs()?.into_iter().find(|r| r.run_id == what.run_id) else {
        return invalid(format!(
            "store {} has no run {}",
            config.dir.display(),
            what.run_id
        ));
    };
    let gt_file = read_trajectory_csv(what.gt, 0.0)?;
    let mut gt_ids: HashMap<&str, i64> = HashMap::new();
    let mut gt = Vec::new();
    for track in &gt_file.tracks {
        let n = gt_ids.len() as i64 + 1;
        let id = *gt_ids.entry(track.source_track_id.as_str()).or_insert(n);
        gt.extend(track.points.iter().map(|p| GroundSample {
            id,
            t_s: p.t_s,
            x_m: p.x_m,
            y_m: p.y_m,
        }));
    }

    let session = crosswatch_query::open(&store, None).await?;
    // Run keys are hex digests: safe as a literal.
    let sql = format!(
        "SELECT object_id, t_s, x_m, y_m FROM ({})",
        newest_world_points_sql(&format!("run_key = '{}'", run.run_key))
    );
    let mut pred = Vec::new();
    for batch in crosswatch_query::run_sql(&session.ctx, &sql).await? {
        let column = |i: usize| batch.column(i).as_any();
        let (Some(id), Some(t), Some(x), Some(y)) = (
            column(0).downcast_ref::<Int64Array>(),
            column(1).downcast_ref::<Float64Array>(),
            column(2).downcast_ref::<Float64Array>(),
            column(3).downcast_ref::<Float64Array>(),
        ) else {
            return Err(OrchestrateError::Internal(format!(
                "world points have an unexpected schema: {:?}",
                batch.schema()
            )));
        };
        for i in 0..batch.num_rows() {
            if id.is_valid(i) {
                pred.push(GroundSample {
                    id: id.value(i),
                    t_s: t.value(i) - what.start_unix_s,
                    x_m: x.value(i),
                    y_m: y.value(i),
                });
            }
        }
    }
    if pred.is_empty() {
        return invalid(format!("run {} has no world points", what.run_id));
    }
    Ok(evaluate_ground_samples(
        &what.gt.display().to_string(),
        &gt,
        &pred,
        what.max_distance_m,
    )?)
}
