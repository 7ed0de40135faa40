//! Tracking evaluation for crosswatch: MOTChallenge files and CLEAR MOT /
//! identity metrics.
//!
//! * [`read_mot`] / [`write_mot`] read and write MOTChallenge text files
//!   (`frame,id,left,top,width,height,conf,x,y,z`) as [`MotBox`]es.
//! * [`evaluate`] compares predicted tracks to ground truth and returns
//!   [`MotMetrics`]: MOTA, MOTP, precision, recall, ID switches,
//!   fragmentations, mostly tracked / lost, IDF1, IDP, IDR.
//! * [`evaluate_ground`] does the same on the ground plane, matching within a
//!   Euclidean distance, and reports the position error of matched pairs.
//! * [`wildtrack`] fuses the Wildtrack annotations by geometry alone and scores the
//!   fused ground positions (the multi-camera acceptance evaluation).
//! * [`noise`] measures what a camera's pipeline reports against ground-truth boxes
//!   (misses by visibility, box error, merged neighbours, false tracks, identity
//!   changes) and applies that model to projected boxes; [`multiview`] is the bench that
//!   sees ground-truth trajectories through real calibrations with that noise and a
//!   calibration error per view, and scores each camera alone and all fused.
//!
//! The Hungarian solver both matchings use is `crosswatch_assign`'s, run on each
//! connected group of possible matches (memory follows the overlapping pairs).
//!
//! Boxes are in continuous pixel coordinates; [`iou`] uses
//! `right = left + width` with no "+1".
//!
//! Conventions (see [`evaluate`] and [`MotMetrics`]): a pair matches when
//! IoU ≥ the threshold (equality matches); `motp` is the mean IoU of matched
//! pairs (higher is better, as the MOTChallenge devkit reports it), and
//! `motp_distance` = 1 − `motp` is py-motmetrics' `motp`.
//!
//! ```
//! use crosswatch_eval::{MotBox, evaluate};
//!
//! let b = |frame, id| MotBox {
//!     frame, id, left_px: 10.0, top_px: 20.0, width_px: 30.0, height_px: 60.0, score: 1.0,
//! };
//! let gt = [b(1, 1), b(2, 1)];
//! let pred = [b(1, 5), b(2, 5)];
//! let m = evaluate(&gt, &pred, 0.5).unwrap();
//! assert_eq!(m.mota, 1.0);
//! assert_eq!(m.idf1, 1.0);
//! ```

mod error;
mod ground;
mod metrics;
mod mot;
pub mod multiview;
pub mod noise;
mod sparse;
pub mod wildtrack;

pub use error::{EvalError, Result};
pub use ground::{
    GroundMetrics, GroundPoint, GroundSample, evaluate_ground, evaluate_ground_samples,
};
pub use metrics::{MotMetrics, evaluate};
pub use mot::{MotBox, iou, parse_mot, read_mot, write_mot};
