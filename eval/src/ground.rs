//! Ground-plane tracking metrics: the CLEAR MOT and identity machinery of
//! [`crate::evaluate`] with a Euclidean distance on the ground instead of IoU, plus the
//! position error of matched pairs.

use crate::metrics::{MotMetrics, Tracked, clear_mot};

/// A tracked position on the ground plane at one frame (metres, the site frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundPoint {
    pub frame: u32,
    pub id: i64,
    pub x_m: f64,
    pub y_m: f64,
}

impl Tracked for GroundPoint {
    fn frame(&self) -> u32 {
        self.frame
    }
    fn id(&self) -> i64 {
        self.id
    }
    fn extent(&self) -> [f64; 4] {
        [self.x_m, self.y_m, self.x_m, self.y_m]
    }
}

/// Ground-plane metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundMetrics {
    /// A prediction matches a ground-truth point within this distance (inclusive).
    pub max_distance_m: f64,
    /// CLEAR MOT and identity counts. `iou_threshold`, `motp` and `motp_distance` are
    /// not meaningful here (NaN); see the error fields instead.
    pub mot: MotMetrics,
    /// Distance of matched pairs: mean, median, 90th percentile (nearest rank), metres.
    pub mean_error_m: f64,
    pub median_error_m: f64,
    pub p90_error_m: f64,
}

/// Nearest-rank percentile of sorted values (NaN when empty).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q * sorted.len() as f64).ceil().max(1.0) as usize;
    sorted[rank.min(sorted.len()) - 1]
}

/// Compares predicted ground tracks with ground truth: per frame, a (GT, prediction)
/// pair matches when their distance is at most `max_distance_m`; matching, ID switches
/// and IDF1 are those of [`crate::evaluate`], with the Hungarian cost the distance.
pub fn evaluate_ground(
    gt: &[GroundPoint],
    pred: &[GroundPoint],
    max_distance_m: f64,
) -> crate::Result<GroundMetrics> {
    let distance = |a: &GroundPoint, b: &GroundPoint| (a.x_m - b.x_m).hypot(a.y_m - b.y_m);
    // Similarity = −distance: matches when −d ≥ −max, cost 1 + d.
    // Points within max_distance_m of each other: extents grown by half of it meet
    // (NaN or negative: nothing matches).
    let reach = (max_distance_m / 2.0).max(0.0);
    let (mut mot, matched) = clear_mot(gt, pred, -max_distance_m, reach, |a, b| -distance(a, b))?;
    let mut errors: Vec<f64> = matched.iter().map(|s| -s).collect();
    errors.sort_by(f64::total_cmp);
    mot.iou_threshold = f64::NAN;
    mot.motp = f64::NAN;
    mot.motp_distance = f64::NAN;
    let mean_error_m = if errors.is_empty() {
        f64::NAN
    } else {
        errors.iter().sum::<f64>() / errors.len() as f64
    };
    Ok(GroundMetrics {
        max_distance_m,
        mot,
        mean_error_m,
        median_error_m: percentile(&errors, 0.5),
        p90_error_m: percentile(&errors, 0.9),
    })
}

impl GroundMetrics {
    /// The headline numbers as JSON (NaN as null).
    pub fn to_json(&self) -> String {
        let m = &self.mot;
        serde_json::json!({
            "max_distance_m": self.max_distance_m,
            "mota": m.mota,
            "idf1": m.idf1,
            "precision": m.precision,
            "recall": m.recall,
            "num_gt": m.num_gt,
            "num_predictions": m.num_predictions,
            "true_positives": m.true_positives,
            "false_positives": m.false_positives,
            "false_negatives": m.false_negatives,
            "id_switches": m.id_switches,
            "num_gt_ids": m.num_gt_ids,
            "num_pred_ids": m.num_pred_ids,
            "mostly_tracked": m.mostly_tracked,
            "fragmentations": m.fragmentations,
            "mean_error_m": self.mean_error_m,
            "median_error_m": self.median_error_m,
            "p90_error_m": self.p90_error_m,
        })
        .to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(frame: u32, id: i64, x_m: f64, y_m: f64) -> GroundPoint {
        GroundPoint {
            frame,
            id,
            x_m,
            y_m,
        }
    }

    #[test]
    fn distance_decides_matches_and_errors_are_measured() {
        let gt = [
            p(1, 1, 0.0, 0.0),
            p(2, 1, 1.0, 0.0),
            p(3, 1, 2.0, 0.0),
            p(1, 2, 10.0, 0.0),
        ];
        // Track 7 follows GT 1 at 0.1, 0.2 and 0.3 m; track 9 is 1.5 m from GT 2.
        let pred = [
            p(1, 7, 0.1, 0.0),
            p(2, 7, 1.0, 0.2),
            p(3, 7, 2.0, -0.3),
            p(1, 9, 11.5, 0.0),
        ];
        let m = evaluate_ground(&gt, &pred, 1.0).unwrap();
        assert_eq!(m.mot.true_positives, 3);
        assert_eq!(m.mot.false_negatives, 1);
        assert_eq!(m.mot.false_positives, 1);
        assert!((m.mot.mota - (1.0 - 2.0 / 4.0)).abs() < 1e-12);
        assert!(
            (m.median_error_m - 0.2).abs() < 1e-12,
            "{}",
            m.median_error_m
        );
        assert!((m.p90_error_m - 0.3).abs() < 1e-12);
        // With 2 m, the far pair matches too.
        assert_eq!(
            evaluate_ground(&gt, &pred, 2.0).unwrap().mot.true_positives,
            4
        );
    }

    #[test]
    fn an_id_switch_on_the_ground_is_counted() {
        let gt = [p(1, 1, 0.0, 0.0), p(2, 1, 0.5, 0.0)];
        let pred = [p(1, 3, 0.0, 0.0), p(2, 4, 0.5, 0.0)];
        let m = evaluate_ground(&gt, &pred, 1.0).unwrap();
        assert_eq!(m.mot.id_switches, 1);
        assert!((m.mot.idf1 - 0.5).abs() < 1e-12);
    }
}

/// A timed position on the ground plane: one sample of track `id` (metres, seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundSample {
    pub id: i64,
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
}

/// [`evaluate_ground`] of timed samples on the ground truth's frame grid: its period is
/// the median step between consecutive distinct ground-truth times, and a sample at
/// time t belongs to frame round(t / period). `gt_name` names the ground truth in
/// errors.
pub fn evaluate_ground_samples(
    gt_name: &str,
    gt: &[GroundSample],
    pred: &[GroundSample],
    max_distance_m: f64,
) -> crate::Result<GroundMetrics> {
    let invalid = |problem: String| crate::EvalError::InvalidFile {
        path: gt_name.into(),
        problem,
    };
    if !(max_distance_m.is_finite() && max_distance_m > 0.0) {
        return Err(invalid(format!(
            "the match distance {max_distance_m} must be a positive number of metres"
        )));
    }
    let mut times: Vec<f64> = gt.iter().map(|p| p.t_s).collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    let mut steps: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 1e-9)
        .collect();
    steps.sort_by(f64::total_cmp);
    let Some(&period_s) = steps.get(steps.len() / 2) else {
        return Err(invalid(
            "needs samples at two or more times to define frames".into(),
        ));
    };
    let on_grid = |samples: &[GroundSample]| {
        samples
            .iter()
            .map(|p| {
                let f = (p.t_s / period_s).round();
                if !(0.0..=f64::from(u32::MAX)).contains(&f) {
                    return Err(invalid(format!(
                        "time {} s is outside the ground truth's frame grid (period {period_s} s)",
                        p.t_s
                    )));
                }
                Ok(GroundPoint {
                    frame: f as u32,
                    id: p.id,
                    x_m: p.x_m,
                    y_m: p.y_m,
                })
            })
            .collect::<crate::Result<Vec<_>>>()
    };
    evaluate_ground(&on_grid(gt)?, &on_grid(pred)?, max_distance_m)
}
