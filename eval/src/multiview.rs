//! The multi-view bench on real camera placements: ground-truth trajectories seen through
//! real calibrations, with measured per-camera noise and a calibration error per view, each
//! camera scored alone and all of them fused ([`run_projected`]).
//!
//! Each frame, every ground-truth road user is a standing cylinder (0.5 m across, 1.75 m
//! tall) at its ground point; each camera's true model projects it into a box. The boxes
//! go through the measured [`BoxNoise`] (visibility, misses, merged neighbours, box error,
//! false tracks, identity changes), which stands for that camera's detector and image
//! tracker. What a camera's run then logs is what `crosswatch ingest` logs: each box's
//! footprint centre on the ground ([`GroundMapper::footprint_centre_m`], with the case's
//! pedestrian half depth), through the camera's *erroneous* model. The fused
//! run is what `crosswatch ingest --site` does with the same boxes and erroneous models:
//! [`fuse_frame`] by geometry (no images), the [`GroundTracker`], its smoothing, the passes
//! after the last frame ([`finish_tracks`]: split tracks merged, contradicted tracks and
//! shadowed predictions dropped), and no predicted tail after an object's last
//! observation. Both are scored on the ground against
//! the trajectories ([`evaluate_ground_samples`], 1 m).
//!
//! The calibration error of a view is a rotation of its camera about its centre that moves
//! the image by `calibration_error_px` at the principal point: real calibrations disagree
//! with the image by a few pixels (Wildtrack's boxes and calibrations: 3–15 px).

use std::collections::BTreeMap;

use crosswatch_fusion::{
    FusionCamera, FusionParams, GroundTracker, Observation, TrackerParams, class_index,
    finish_tracks, fuse_frame,
};
use crosswatch_geometry::{CameraModel, GroundMapper, bottom_centre_px};
use crosswatch_schema::RoadUserClass;
use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::error::{EvalError, Result};
use crate::ground::{GroundMetrics, GroundSample, evaluate_ground_samples};
use crate::noise::{BoxNoise, CameraNoiseState, TrueBox};
use crate::wildtrack::WildtrackFrame;

/// Radius of the standing cylinder a road user is drawn as, metres.
const PERSON_RADIUS_M: f64 = 0.25;
/// Its height, metres.
const PERSON_HEIGHT_M: f64 = 1.75;
/// Points around each of its circles that are projected for its box.
const CIRCLE_POINTS: usize = 16;
/// A predicted match on the ground counts within this distance, metres.
pub const MATCH_DISTANCE_M: f64 = 1.0;

/// One ground-truth sample: road user `id` at frame `frame` (time `frame / fps`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthPoint {
    pub frame: u32,
    pub id: i64,
    pub ground_m: [f64; 2],
}

/// What one camera's run scores alone.
#[derive(Debug, Clone, Serialize)]
pub struct CameraScore {
    pub camera_id: String,
    /// The rotation error given to its model, pixels at the principal point.
    pub calibration_error_px: f64,
    /// Boxes it reported (true, merged and false).
    pub boxes: u64,
    #[serde(serialize_with = "metrics_json")]
    pub metrics: GroundMetrics,
}

/// The bench's result: each camera alone, and fused.
#[derive(Debug, Clone, Serialize)]
pub struct MultiviewReport {
    pub frames: u32,
    pub truth_points: usize,
    pub cameras: Vec<CameraScore>,
    #[serde(serialize_with = "metrics_json")]
    pub fused: GroundMetrics,
    /// Boxes fusion left out (their point does not map to the ground).
    pub unfused_boxes: u64,
    /// Fused tracks merged into others as one road user split in two.
    pub merged_tracks: usize,
    /// Fused tracks dropped as contradicted by the other cameras.
    pub dropped_tracks: usize,
    /// Predicted fused points dropped where another track observed the road user.
    pub shadowed_points: usize,
    /// The camera with the highest MOTA alone.
    pub best_camera: String,
}

fn metrics_json<S: serde::Serializer>(
    metrics: &GroundMetrics,
    serializer: S,
) -> std::result::Result<S::Ok, S::Error> {
    let value: serde_json::Value =
        serde_json::from_str(&metrics.to_json()).map_err(serde::ser::Error::custom)?;
    value.serialize(serializer)
}

/// Annotated boxes by frame: (camera index, box).
pub type AnnotatedBoxes = BTreeMap<u32, Vec<(usize, TrueBox)>>;

/// What the cameras see of the road users.
#[derive(Debug, Clone, Copy)]
pub enum TrueViews<'a> {
    /// Each road user is a standing cylinder (0.5 × 1.75 m) projected through each camera's
    /// true model (case (b) of issue #17: real placements, a drawn calibration error).
    Cylinders,
    /// The boxes annotated in each camera's images, by frame: (camera, box). Real boxes
    /// disagree with their calibrations as real detections do (Wildtrack's: 3–15 px), so
    /// the calibration error is already in them.
    Annotated(&'a AnnotatedBoxes),
}

/// Parameters of one bench case.
#[derive(Debug, Clone)]
pub struct ProjectedCase<'a> {
    /// The cameras' true models (what projects the road users).
    pub cameras: &'a [FusionCamera],
    /// What the cameras see of the truth.
    pub views: TrueViews<'a>,
    /// Calibration error per camera, pixels (same order).
    pub calibration_error_px: &'a [f64],
    pub truth: &'a [TruthPoint],
    pub fps: f64,
    pub noise: &'a BoxNoise,
    pub seed: u64,
    pub fusion: FusionParams,
    pub tracker: TrackerParams,
}

/// The box of a standing road user at `ground_m` in a camera, and its distance from the
/// camera; `None` when any of it is behind the camera.
pub fn person_box(model: &CameraModel, ground_m: [f64; 2]) -> Option<([f64; 4], f64)> {
    let (mut min, mut max) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for z in [0.0, PERSON_HEIGHT_M] {
        for k in 0..CIRCLE_POINTS {
            let a = std::f64::consts::TAU * k as f64 / CIRCLE_POINTS as f64;
            let p = model.project([
                ground_m[0] + PERSON_RADIUS_M * a.cos(),
                ground_m[1] + PERSON_RADIUS_M * a.sin(),
                z,
            ])?;
            for i in 0..2 {
                min[i] = min[i].min(p[i]);
                max[i] = max[i].max(p[i]);
            }
        }
    }
    let [cx, cy, cz] = model.centre_in_world();
    let depth_m = (ground_m[0] - cx).hypot(ground_m[1] - cy).hypot(cz);
    Some(([min[0], min[1], max[0] - min[0], max[1] - min[1]], depth_m))
}

/// The camera turned about its centre so that its image moves by `error_px` at the
/// principal point, about an axis across the optical axis at angle `direction_rad`.
pub fn with_rotation_error(
    camera: &FusionCamera,
    error_px: f64,
    direction_rad: f64,
) -> Result<CameraModel> {
    let model = &camera.model;
    let k = model.intrinsics();
    let angle = (error_px / k.fx_px.max(k.fy_px)).atan();
    let axis = Unit::new_normalize(Vector3::new(direction_rad.cos(), direction_rad.sin(), 0.0));
    let turn = Rotation3::from_axis_angle(&axis, angle);
    let rotation = turn * model.rotation_camera_from_world();
    let translation = turn * model.translation_camera_from_world_m();
    CameraModel::with_lens(*k, *model.lens(), *rotation.matrix(), translation).map_err(|e| {
        EvalError::Geometry {
            camera_id: camera.camera_id.clone(),
            what: format!("the camera turned by {error_px} px"),
            source: Box::new(e),
        }
    })
}

/// Runs one case: each camera alone and all fused, scored against the truth.
pub fn run_projected(case: &ProjectedCase<'_>) -> Result<MultiviewReport> {
    let n = case.cameras.len();
    if case.calibration_error_px.len() != n {
        return Err(EvalError::InvalidInput {
            what: "calibration errors".into(),
            problem: format!("{} for {n} cameras", case.calibration_error_px.len()),
        });
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(case.seed);
    let erroneous: Vec<FusionCamera> = case
        .cameras
        .iter()
        .zip(case.calibration_error_px)
        .map(|(c, &error_px)| {
            let direction = rng.random::<f64>() * std::f64::consts::TAU;
            Ok(FusionCamera {
                model: with_rotation_error(c, error_px, direction)?,
                ..c.clone()
            })
        })
        .collect::<Result<_>>()?;
    let mappers: Vec<GroundMapper> = erroneous
        .iter()
        .map(|c| GroundMapper::Camera(c.model.clone()))
        .collect();
    let half_depth_m = case.fusion.footprint_half_depth_m[class_index(RoadUserClass::Pedestrian)];
    let mut by_frame: BTreeMap<u32, Vec<TruthPoint>> = BTreeMap::new();
    for p in case.truth {
        by_frame.entry(p.frame).or_default().push(*p);
    }
    let (Some(&first), Some(&last)) = (by_frame.keys().next(), by_frame.keys().next_back()) else {
        return Err(EvalError::InvalidInput {
            what: "ground truth".into(),
            problem: "no point".into(),
        });
    };
    let mut states: Vec<CameraNoiseState> = (0..n).map(|_| CameraNoiseState::default()).collect();
    let mut single: Vec<Vec<GroundSample>> = vec![Vec::new(); n];
    let mut boxes = vec![0u64; n];
    let mut tracker =
        GroundTracker::try_new(case.tracker.clone()).map_err(|e| EvalError::Fusion {
            what: "the ground tracker".into(),
            source: Box::new(e),
        })?;
    let mut fused = Vec::new();
    let mut unfused_boxes = 0u64;
    let empty = Vec::new();
    for frame in first..=last {
        let t_s = f64::from(frame) / case.fps;
        let truth = by_frame.get(&frame).unwrap_or(&empty);
        let mut observations = Vec::new();
        for (c, camera) in case.cameras.iter().enumerate() {
            let size = [
                f64::from(camera.image_size_px[0]),
                f64::from(camera.image_size_px[1]),
            ];
            let true_boxes: Vec<TrueBox> = match case.views {
                TrueViews::Cylinders => truth
                    .iter()
                    .filter_map(|p| {
                        let (ltwh_px, depth_m) = person_box(&camera.model, p.ground_m)?;
                        Some(TrueBox {
                            id: p.id,
                            ltwh_px,
                            depth_m,
                        })
                    })
                    .collect(),
                TrueViews::Annotated(boxes) => boxes
                    .get(&frame)
                    .into_iter()
                    .flatten()
                    .filter(|(view, _)| *view == c)
                    .map(|(_, b)| *b)
                    .collect(),
            };
            let reported = case.noise.observe(&true_boxes, size, &mut rng);
            let model = &camera.model;
            let noise = case.noise;
            let tracked = states[c].track(noise, &reported, &mut rng, |rng| {
                // A false track stands where a road user could: a random pixel of the
                // lower two thirds of the image, on the ground.
                let pixel = [
                    rng.random::<f64>() * size[0],
                    size[1] * (1.0 / 3.0 + rng.random::<f64>() * 2.0 / 3.0),
                ];
                let ground = model.pixel_to_ground(pixel).ok()?;
                let ([l, t, w, h], _) = person_box(model, ground)?;
                let scaled = h * noise.false_box_height_ratio;
                Some([l, t + h - scaled, w, scaled])
            });
            for (track_id, [left_px, top_px, width_px, height_px]) in tracked {
                boxes[c] += 1;
                let foot = bottom_centre_px(left_px, top_px, width_px, height_px);
                if let Ok([x_m, y_m]) = mappers[c].footprint_centre_m(foot, half_depth_m) {
                    single[c].push(GroundSample {
                        id: track_id as i64,
                        t_s,
                        x_m,
                        y_m,
                    });
                }
                observations.push(Observation {
                    camera: c,
                    track_id,
                    class: RoadUserClass::Pedestrian,
                    left_px,
                    top_px,
                    width_px,
                    height_px,
                    heading_rad: tracker.heading_of_member((c, track_id)),
                });
            }
        }
        let frame_fused =
            fuse_frame(&erroneous, &observations, None, &case.fusion).map_err(|e| {
                EvalError::Fusion {
                    what: format!("frame {frame}"),
                    source: Box::new(e),
                }
            })?;
        unfused_boxes += frame_fused.unmapped.len() as u64;
        fused.extend(tracker.update(t_s, &frame_fused.points));
    }
    tracker.smooth(&mut fused);
    let finished = finish_tracks(&mut fused, &case.tracker);
    // As the fused run logs them: no predicted tail after an object's last observation.
    let mut last_seen: BTreeMap<u64, f64> = BTreeMap::new();
    for p in fused.iter().filter(|p| !p.predicted) {
        let t = last_seen.entry(p.fused_id).or_insert(p.t_s);
        *t = t.max(p.t_s);
    }
    let fused_samples: Vec<GroundSample> = fused
        .iter()
        .filter(|p| last_seen.get(&p.fused_id).is_some_and(|&t| p.t_s <= t))
        .map(|p| GroundSample {
            id: p.fused_id as i64,
            t_s: p.t_s,
            x_m: p.x_m,
            y_m: p.y_m,
        })
        .collect();
    let truth_samples: Vec<GroundSample> = case
        .truth
        .iter()
        .map(|p| GroundSample {
            id: p.id,
            t_s: f64::from(p.frame) / case.fps,
            x_m: p.ground_m[0],
            y_m: p.ground_m[1],
        })
        .collect();
    let score = |pred: &[GroundSample]| {
        evaluate_ground_samples("the ground truth", &truth_samples, pred, MATCH_DISTANCE_M)
    };
    let mut cameras = Vec::with_capacity(n);
    for c in 0..n {
        cameras.push(CameraScore {
            camera_id: case.cameras[c].camera_id.clone(),
            calibration_error_px: case.calibration_error_px[c],
            boxes: boxes[c],
            metrics: score(&single[c])?,
        });
    }
    let best_camera = best_camera(&cameras);
    Ok(MultiviewReport {
        frames: last - first + 1,
        truth_points: case.truth.len(),
        cameras,
        fused: score(&fused_samples)?,
        unfused_boxes,
        merged_tracks: finished.merged_tracks,
        dropped_tracks: finished.dropped_tracks,
        shadowed_points: finished.shadowed_points,
        best_camera,
    })
}

/// The id of the camera with the highest MOTA alone (empty without cameras).
pub fn best_camera(cameras: &[CameraScore]) -> String {
    cameras
        .iter()
        .max_by(|a, b| a.metrics.mot.mota.total_cmp(&b.metrics.mot.mota))
        .map(|c| c.camera_id.clone())
        .unwrap_or_default()
}

/// Wildtrack's annotated frames as a bench case's truth and views: frame k is the k-th
/// annotated frame (every 5th video frame: 2 fps), the truth is each person's annotated
/// ground position, and each view's box is the annotated one, with its depth from that
/// camera.
pub fn wildtrack_case(
    frames: &[WildtrackFrame],
    cameras: &[FusionCamera],
) -> (Vec<TruthPoint>, AnnotatedBoxes) {
    let mut truth = Vec::new();
    let mut boxes = AnnotatedBoxes::new();
    for (k, frame) in frames.iter().enumerate() {
        let index = k as u32;
        for person in &frame.persons {
            truth.push(TruthPoint {
                frame: index,
                id: person.person_id as i64,
                ground_m: person.ground_m,
            });
            for &(view, ltwh_px) in &person.boxes_px {
                let Some(camera) = cameras.get(view) else {
                    continue;
                };
                let [cx, cy, cz] = camera.model.centre_in_world();
                let depth_m = (person.ground_m[0] - cx)
                    .hypot(person.ground_m[1] - cy)
                    .hypot(cz);
                boxes.entry(index).or_default().push((
                    view,
                    TrueBox {
                        id: person.person_id as i64,
                        ltwh_px,
                        depth_m,
                    },
                ));
            }
        }
    }
    (truth, boxes)
}
