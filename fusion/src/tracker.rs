//! "Double tracking" (thesis 4.4): a constant-velocity Kalman filter per road user on the
//! ground plane, in metres, associating fused points into fused objects with stable ids.

use std::collections::HashMap;

use crosswatch_assign::min_cost_assignment;
use crosswatch_schema::RoadUserClass;
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

use crate::error::{FusionError, Result};
use crate::params::{TYPICAL_FOOTPRINT_M, class_index};
use crate::{FusedPoint, camera_bits};

/// Parameters of the [`GroundTracker`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackerParams {
    /// Process noise: standard deviation of the (white) acceleration, m/s².
    pub acceleration_std_mps2: f64,
    /// Standard deviation of the velocity of a new track, m/s.
    pub initial_speed_std_mps: f64,
    /// Lowest measurement standard deviation (m), whatever a fused point claims.
    pub min_measurement_std_m: f64,
    /// Mahalanobis gate: a point is associated with a track only when the innovation's
    /// Mahalanobis distance is at most this (3 ≈ 99 % for two degrees of freedom).
    pub gate_mahalanobis: f64,
    /// Metric gate: and when the point lies at most this far (m) from the prediction.
    pub gate_m: f64,
    /// A confirmed track that has not been updated for longer than this (s) ends; until then
    /// it is predicted (reported with `predicted = true`).
    pub max_miss_s: f64,
    /// A track is confirmed (gets its fused id and is reported) after this many
    /// associated frames; a tentative track that misses one frame is dropped.
    pub confirm_hits: u32,
    /// Cost factor (< 1) for a point that shares a member (camera, track id) with a track's
    /// latest members: single-view identity helps keep the fused id.
    pub shared_member_cost_factor: f64,
    /// Footprint length and width (m) per class ([`RoadUserClass::ALL`] order): the ground a
    /// confirmed track occupies, as a rectangle along its heading (a disc of the width when
    /// it moves slower than `heading_min_speed_mps`). A point left over by the assignment
    /// inside another confirmed track's footprint is a fragment of that road user (the
    /// motion detector splits a bus into several blobs, and each camera sees a different
    /// part of it): it starts no track, and a tentative track inside one is dropped.
    pub footprint_length_m: [f64; 4],
    /// See `footprint_length_m`.
    pub footprint_width_m: [f64; 4],
    /// Below this speed (m/s) a track's heading is unknown.
    pub heading_min_speed_mps: f64,
    /// A point left over by the assignment within this distance (m, per class) of a
    /// confirmed track's point of the same frame, seen by none of that point's cameras,
    /// is the same road user's view that per-frame fusion split off: it starts no track.
    /// Two tracks that no camera ever sees at once are one road user split by per-frame
    /// fusion when their mean distance, over the frames both were observed, is at most
    /// this (m) per class, and their largest at most twice it
    /// ([`crate::merge_duplicate_tracks`]). Calibration errors of a few pixels put a
    /// road user's views metres apart at the far side of a site.
    pub duplicate_gate_m: [f64; 4],
    /// ... and when both were observed at this many frames or more.
    pub duplicate_min_frames: u32,
    /// A predicted point of a track (coasting through a miss) within this distance (m, per
    /// class) of another track's observed point at the same time is not reported
    /// ([`crate::drop_shadowed_predictions`]): the road user the cameras see there is the
    /// other track's.
    pub shadow_gate_m: [f64; 4],
    /// A fused track is a false track, and dropped, when more than this share of its
    /// observed points are contradicted, and at least `contradicted_min_frames` are
    /// ([`crate::drop_contradicted_tracks`]). A point is contradicted when at least
    /// `min_contradicting_cameras` reliable cameras contradict it, and at least as many as
    /// saw it ([`crate::FusedPoint::contradicted_by`]: working cameras that see its place
    /// and have no box near it, so nothing they report hides it). 1 drops nothing.
    pub max_contradicted_share: f64,
    /// See `max_contradicted_share`.
    pub min_contradicting_cameras: u32,
    /// See `max_contradicted_share`.
    pub contradicted_min_frames: u32,
    /// A camera's silence counts against a point only when the camera is reliable: of the
    /// run's observed points that another camera saw where this one sees the ground, it saw
    /// at least this share itself (its detection rate on what the others detect), over at
    /// least `reliability_min_points` of them. A camera whose video is wrong, frozen or
    /// dark, or whose calibration is far off, detects almost nothing the others do, and
    /// then contradicts nothing; two cameras that disagree about everything drop nothing.
    pub min_camera_detection_rate: f64,
    /// See `min_camera_detection_rate`.
    pub reliability_min_points: u32,
}

impl Default for TrackerParams {
    fn default() -> Self {
        TrackerParams {
            acceleration_std_mps2: 2.0,
            initial_speed_std_mps: 3.0,
            min_measurement_std_m: 0.1,
            gate_mahalanobis: 3.0,
            gate_m: 2.0,
            max_miss_s: 1.5,
            confirm_hits: 5,
            shared_member_cost_factor: 0.5,
            footprint_length_m: TYPICAL_FOOTPRINT_M.map(|[length_m, _]| length_m),
            footprint_width_m: TYPICAL_FOOTPRINT_M.map(|[_, width_m]| width_m),
            heading_min_speed_mps: 1.0,
            duplicate_gate_m: [2.0, 2.5, 4.0, 6.0],
            duplicate_min_frames: 5,
            shadow_gate_m: [1.0, 1.5, 3.0, 5.0],
            max_contradicted_share: 0.5,
            min_contradicting_cameras: 1,
            contradicted_min_frames: 5,
            min_camera_detection_rate: 0.5,
            reliability_min_points: 50,
        }
    }
}

impl TrackerParams {
    /// Checks every value against its domain.
    pub fn validate(&self) -> Result<()> {
        for (name, value) in [
            ("acceleration_std_mps2", self.acceleration_std_mps2),
            ("initial_speed_std_mps", self.initial_speed_std_mps),
            ("min_measurement_std_m", self.min_measurement_std_m),
            ("gate_mahalanobis", self.gate_mahalanobis),
            ("gate_m", self.gate_m),
            ("heading_min_speed_mps", self.heading_min_speed_mps),
        ]
        .into_iter()
        .chain(
            self.footprint_length_m
                .iter()
                .chain(&self.footprint_width_m)
                .map(|&v| ("footprint_length_m / footprint_width_m", v)),
        )
        .chain(
            self.duplicate_gate_m
                .iter()
                .map(|&v| ("duplicate_gate_m", v)),
        ) {
            if !(value.is_finite() && value > 0.0) {
                return Err(FusionError::invalid_parameter(
                    name,
                    format!("must be finite and > 0, got {value}"),
                ));
            }
        }
        if !(self.max_miss_s.is_finite() && self.max_miss_s >= 0.0) {
            return Err(FusionError::invalid_parameter(
                "max_miss_s",
                format!("must be finite and ≥ 0, got {}", self.max_miss_s),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_camera_detection_rate) {
            return Err(FusionError::invalid_parameter(
                "min_camera_detection_rate",
                format!("must be in [0, 1], got {}", self.min_camera_detection_rate),
            ));
        }
        if !(0.0..=1.0).contains(&self.max_contradicted_share) {
            return Err(FusionError::invalid_parameter(
                "max_contradicted_share",
                format!("must be in [0, 1], got {}", self.max_contradicted_share),
            ));
        }
        if self.min_contradicting_cameras < 1 {
            return Err(FusionError::invalid_parameter(
                "min_contradicting_cameras",
                format!("must be ≥ 1, got {}", self.min_contradicting_cameras),
            ));
        }
        if self.confirm_hits == 0 {
            return Err(FusionError::invalid_parameter(
                "confirm_hits",
                "must be ≥ 1",
            ));
        }
        if !(self.shared_member_cost_factor > 0.0 && self.shared_member_cost_factor <= 1.0) {
            return Err(FusionError::invalid_parameter(
                "shared_member_cost_factor",
                format!("must be in (0, 1], got {}", self.shared_member_cost_factor),
            ));
        }
        Ok(())
    }
}

/// One fused object at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedTrackPoint {
    /// Stable id of the fused object (from 1, in order of confirmation).
    pub fused_id: u64,
    /// Time of the update, s.
    pub t_s: f64,
    /// Filtered position on the ground plane, m.
    pub x_m: f64,
    /// See `x_m`.
    pub y_m: f64,
    /// Filtered velocity, m/s.
    pub vx_mps: f64,
    /// See `vx_mps`.
    pub vy_mps: f64,
    /// 1 when the point was seen by ≥ 2 cameras at `t_s`, 0 when by one or predicted.
    pub sigma: f64,
    /// The class by vote over the object's history.
    pub class: RoadUserClass,
    /// The (camera, single-view track id) pairs that contributed at `t_s` (empty when
    /// predicted).
    pub members: Vec<(usize, u64)>,
    /// No fused point was associated at `t_s`: the position is the filter's prediction.
    pub predicted: bool,
    /// The cameras that contradicted the point at `t_s`, as a bit set
    /// ([`crate::FusedPoint::contradicted_by`]; none when predicted).
    pub contradicted_by: u128,
}

struct Track {
    fused_id: Option<u64>,
    state: Vector4<f64>,
    covariance: Matrix4<f64>,
    hits: u32,
    last_update_s: f64,
    class_votes: [u32; 4],
    members: Vec<(usize, u64)>,
    /// The points of a tentative track, reported with its fused id once it is confirmed.
    tentative: Vec<FusedTrackPoint>,
    /// One filter step per update the track lived through, for [`GroundTracker::smooth`].
    steps: Vec<Step>,
}

/// One Kalman step of a track: the transition into it, the prior and the posterior.
#[derive(Debug, Clone)]
struct Step {
    t_s: f64,
    transition: Matrix4<f64>,
    prior: Vector4<f64>,
    prior_covariance: Matrix4<f64>,
    posterior: Vector4<f64>,
    posterior_covariance: Matrix4<f64>,
}

impl Track {
    fn class(&self) -> RoadUserClass {
        let best = self.class_votes.iter().copied().max().unwrap_or(0);
        RoadUserClass::ALL
            .into_iter()
            .find(|c| self.class_votes[class_index(*c)] == best)
            .unwrap_or(RoadUserClass::Pedestrian)
    }
}

/// The ground-plane tracker: feed it the fused points of each frame in time order.
pub struct GroundTracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    /// The filter steps of confirmed tracks that have ended, by fused id.
    ended: Vec<(u64, Vec<Step>)>,
    last_t_s: Option<f64>,
    next_id: u64,
}

const H: Matrix2x4<f64> = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);

impl GroundTracker {
    /// A tracker without tracks. Panics when `params` are invalid (see
    /// [`TrackerParams::validate`]; use [`GroundTracker::try_new`] to get an error instead).
    pub fn new(params: TrackerParams) -> Self {
        Self::try_new(params).unwrap_or_else(|e| panic!("{e}"))
    }

    /// A tracker without tracks; errors when `params` are invalid.
    pub fn try_new(params: TrackerParams) -> Result<Self> {
        params.validate()?;
        Ok(GroundTracker {
            params,
            tracks: Vec::new(),
            ended: Vec::new(),
            last_t_s: None,
            next_id: 1,
        })
    }

    /// Advances to `t_s` and associates the frame's fused points; returns every confirmed
    /// object at `t_s` (updated or predicted) and, for a track confirmed at `t_s`, its
    /// earlier tentative points (sorted by fused id, then time). Panics when `t_s` is not finite or earlier
    /// than the previous update (a caller bug; [`GroundTracker::try_update`] returns an
    /// error instead).
    pub fn update(&mut self, t_s: f64, points: &[FusedPoint]) -> Vec<FusedTrackPoint> {
        self.try_update(t_s, points)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    /// [`GroundTracker::update`] with an error for a non-finite or decreasing time or a
    /// non-finite point.
    pub fn try_update(&mut self, t_s: f64, points: &[FusedPoint]) -> Result<Vec<FusedTrackPoint>> {
        if !t_s.is_finite() {
            return Err(FusionError::invalid_input(
                "tracker time",
                format!("t = {t_s} s"),
            ));
        }
        if let Some(last) = self.last_t_s
            && t_s < last
        {
            return Err(FusionError::invalid_input(
                "tracker time",
                format!("t = {t_s} s is before the previous update at {last} s"),
            ));
        }
        for (i, p) in points.iter().enumerate() {
            if !(p.ground_m.iter().all(|v| v.is_finite()) && p.std_m.is_finite()) {
                return Err(FusionError::invalid_input(
                    format!("fused point {i} at t = {t_s} s"),
                    "non-finite position or standard deviation",
                ));
            }
        }
        let dt_s = self.last_t_s.map_or(0.0, |last| t_s - last);
        self.last_t_s = Some(t_s);
        for track in &mut self.tracks {
            let transition = predict(track, dt_s, self.params.acceleration_std_mps2);
            track.steps.push(Step {
                t_s,
                transition,
                prior: track.state,
                prior_covariance: track.covariance,
                posterior: track.state,
                posterior_covariance: track.covariance,
            });
        }

        let measurement_covariances: Vec<Matrix2<f64>> = points
            .iter()
            .map(|p| self.measurement_covariance(p))
            .collect();
        let params = &self.params;
        let tracks = &self.tracks;
        let pairs = min_cost_assignment(tracks.len(), points.len(), |r, c| {
            let track = &tracks[r];
            let point = &points[c];
            let innovation = Vector2::from(point.ground_m) - H * track.state;
            if innovation.norm() > params.gate_m {
                return None;
            }
            let s = H * track.covariance * H.transpose() + measurement_covariances[c];
            let d2 = (innovation.transpose() * s.try_inverse()? * innovation)[(0, 0)];
            if d2 > params.gate_mahalanobis.powi(2) {
                return None;
            }
            let shares = point.members.iter().any(|m| track.members.contains(m));
            Some(if shares {
                d2 * params.shared_member_cost_factor
            } else {
                d2
            })
        });

        let mut point_of_track: Vec<Option<usize>> = vec![None; self.tracks.len()];
        let mut used = vec![false; points.len()];
        for (r, c) in pairs {
            point_of_track[r] = Some(c);
            used[c] = true;
            let point = &points[c];
            let track = &mut self.tracks[r];
            correct(track, point.ground_m, measurement_covariances[c]);
            if let Some(step) = track.steps.last_mut() {
                step.posterior = track.state;
                step.posterior_covariance = track.covariance;
            }
            track.hits += 1;
            track.last_update_s = t_s;
            track.class_votes[class_index(point.class)] += 1;
            track.members = point.members.clone();
            if track.fused_id.is_none() && track.hits >= self.params.confirm_hits {
                track.fused_id = Some(self.next_id);
                self.next_id += 1;
            }
        }

        // Confirmed tracks updated this frame, with their point's cameras: a leftover
        // point near one that no camera of that point saw is a split view of it.
        let anchors: Vec<([f64; 2], u128, f64)> = self
            .tracks
            .iter()
            .zip(&point_of_track)
            .filter(|(t, _)| t.fused_id.is_some())
            .filter_map(|(t, c)| {
                let point = &points[(*c)?];
                Some((
                    [t.state[0], t.state[1]],
                    camera_bits(&point.members),
                    self.params.duplicate_gate_m[class_index(t.class())],
                ))
            })
            .collect();
        let is_split_view = |p: &FusedPoint| {
            let bits = camera_bits(&p.members);
            anchors.iter().any(|(at, cameras, gate_m)| {
                cameras & bits == 0
                    && (at[0] - p.ground_m[0]).hypot(at[1] - p.ground_m[1]) <= *gate_m
            })
        };

        // Report confirmed tracks; drop tentative tracks that missed and confirmed tracks
        // not updated for longer than `max_miss_s`.
        let mut out = Vec::new();
        let max_miss_s = self.params.max_miss_s;
        let mut keep = Vec::with_capacity(self.tracks.len());
        for (track, point) in self.tracks.iter_mut().zip(&point_of_track) {
            let alive = point.is_some()
                || (track.fused_id.is_some() && t_s - track.last_update_s <= max_miss_s);
            keep.push(alive);
            let point = point.map(|c| &points[c]);
            if !alive {
                continue;
            }
            let Some(fused_id) = track.fused_id else {
                if let Some(point) = point {
                    track
                        .tentative
                        .push(track_point(track, 0, t_s, Some(point)));
                }
                continue;
            };
            // Just confirmed: its tentative points are the road user's too (the run is
            // logged after the last frame, so they can still be reported).
            let class = track.class();
            out.extend(track.tentative.drain(..).map(|p| FusedTrackPoint {
                fused_id,
                class,
                ..p
            }));
            out.push(track_point(track, fused_id, t_s, point));
        }
        for (track, &alive) in self.tracks.iter_mut().zip(&keep) {
            if let (false, Some(fused_id)) = (alive, track.fused_id) {
                // The last step is the miss that ended it; it was not reported.
                track.steps.pop();
                self.ended
                    .push((fused_id, std::mem::take(&mut track.steps)));
            }
        }
        let mut keep = keep.into_iter();
        self.tracks.retain(|_| keep.next().unwrap_or(false));
        // Fragments: leftovers and tentative tracks inside a confirmed road user's footprint.
        let footprints: Vec<Footprint> = self
            .tracks
            .iter()
            .filter(|t| t.fused_id.is_some())
            .map(|t| Footprint::of(t, &self.params))
            .collect();
        let in_footprint = |p: [f64; 2]| footprints.iter().any(|f| f.contains(p));
        self.tracks
            .retain(|t| t.fused_id.is_some() || !in_footprint([t.state[0], t.state[1]]));
        for (c, point) in points.iter().enumerate() {
            if used[c] || in_footprint(point.ground_m) || is_split_view(point) {
                continue;
            }
            let r = measurement_covariances[c];
            let v = self.params.initial_speed_std_mps.powi(2);
            let mut covariance = Matrix4::zeros();
            covariance.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
            covariance[(2, 2)] = v;
            covariance[(3, 3)] = v;
            let mut class_votes = [0; 4];
            class_votes[class_index(point.class)] = 1;
            let mut track = Track {
                fused_id: None,
                state: Vector4::new(point.ground_m[0], point.ground_m[1], 0.0, 0.0),
                covariance,
                hits: 1,
                last_update_s: t_s,
                class_votes,
                members: point.members.clone(),
                tentative: Vec::new(),
                steps: vec![Step {
                    t_s,
                    transition: Matrix4::identity(),
                    prior: Vector4::new(point.ground_m[0], point.ground_m[1], 0.0, 0.0),
                    prior_covariance: covariance,
                    posterior: Vector4::new(point.ground_m[0], point.ground_m[1], 0.0, 0.0),
                    posterior_covariance: covariance,
                }],
            };
            if self.params.confirm_hits > 1 {
                track
                    .tentative
                    .push(track_point(&track, 0, t_s, Some(point)));
            } else {
                let fused_id = self.next_id;
                self.next_id += 1;
                track.fused_id = Some(fused_id);
                out.push(track_point(&track, fused_id, t_s, Some(point)));
            }
            self.tracks.push(track);
        }
        out.sort_by(|a, b| a.fused_id.cmp(&b.fused_id).then(a.t_s.total_cmp(&b.t_s)));
        Ok(out)
    }

    /// Replaces the positions and velocities of `points` (this tracker's output) by the
    /// fixed-interval (Rauch–Tung–Striebel) smoothed states: each point then uses the
    /// measurements after it as well as before, which a log written after the last frame
    /// can afford. Predictions through a miss become interpolations between both sides.
    /// Points of unknown (fused id, time) are left as they are.
    pub fn smooth(&self, points: &mut [FusedTrackPoint]) {
        let mut smoothed: HashMap<(u64, u64), Vector4<f64>> = HashMap::new();
        let alive = self
            .tracks
            .iter()
            .filter_map(|t| t.fused_id.map(|id| (id, t.steps.as_slice())));
        let ended = self.ended.iter().map(|(id, s)| (*id, s.as_slice()));
        for (fused_id, steps) in alive.chain(ended) {
            for (t_s, state) in rts(steps) {
                smoothed.insert((fused_id, t_s.to_bits()), state);
            }
        }
        for p in points {
            if let Some(s) = smoothed.get(&(p.fused_id, p.t_s.to_bits())) {
                (p.x_m, p.y_m, p.vx_mps, p.vy_mps) = (s[0], s[1], s[2], s[3]);
            }
        }
    }

    /// The heading (radians from the x axis) of the confirmed object whose latest point
    /// holds `member` (camera index, single-view track id), when it moves at least
    /// `heading_min_speed_mps`.
    pub fn heading_of_member(&self, member: (usize, u64)) -> Option<f64> {
        self.tracks
            .iter()
            .find(|t| t.fused_id.is_some() && t.members.contains(&member))
            .filter(|t| t.state[2].hypot(t.state[3]) >= self.params.heading_min_speed_mps)
            .map(|t| t.state[3].atan2(t.state[2]))
    }

    /// The measurement covariance of a fused point: its own covariance, with at least
    /// `min_measurement_std_m` in every direction.
    fn measurement_covariance(&self, point: &FusedPoint) -> Matrix2<f64> {
        let c = point.covariance_m2;
        let own = Matrix2::new(c[0][0], c[0][1], c[1][0], c[1][1]);
        let floor = Matrix2::identity() * self.params.min_measurement_std_m.powi(2);
        let own_ok = own.iter().all(|v| v.is_finite()) && own.determinant() > 0.0;
        if own_ok {
            own + floor
        } else {
            floor + Matrix2::identity() * point.std_m.powi(2)
        }
    }
}

/// The track's state at `t_s` as a reported point, measured by `point` (`None`: only
/// predicted).
fn track_point(
    track: &Track,
    fused_id: u64,
    t_s: f64,
    point: Option<&FusedPoint>,
) -> FusedTrackPoint {
    FusedTrackPoint {
        fused_id,
        t_s,
        x_m: track.state[0],
        y_m: track.state[1],
        vx_mps: track.state[2],
        vy_mps: track.state[3],
        sigma: point.map_or(0.0, |p| p.sigma),
        class: track.class(),
        members: point.map_or_else(Vec::new, |p| p.members.clone()),
        predicted: point.is_none(),
        contradicted_by: point.map_or(0, |p| p.contradicted_by),
    }
}

/// The ground a confirmed track occupies (see [`TrackerParams::footprint_length_m`]).
struct Footprint {
    centre_m: [f64; 2],
    /// Unit heading, or `None` for a disc.
    heading: Option<[f64; 2]>,
    half_length_m: f64,
    half_width_m: f64,
}

impl Footprint {
    fn of(track: &Track, params: &TrackerParams) -> Footprint {
        let k = class_index(track.class());
        let (vx, vy) = (track.state[2], track.state[3]);
        let speed_mps = vx.hypot(vy);
        Footprint {
            centre_m: [track.state[0], track.state[1]],
            heading: (speed_mps >= params.heading_min_speed_mps)
                .then(|| [vx / speed_mps, vy / speed_mps]),
            half_length_m: 0.5 * params.footprint_length_m[k],
            half_width_m: 0.5 * params.footprint_width_m[k],
        }
    }

    fn contains(&self, p: [f64; 2]) -> bool {
        let (dx, dy) = (p[0] - self.centre_m[0], p[1] - self.centre_m[1]);
        match self.heading {
            Some([hx, hy]) => {
                (dx * hx + dy * hy).abs() <= self.half_length_m
                    && (-dx * hy + dy * hx).abs() <= self.half_width_m
            }
            None => dx.hypot(dy) <= self.half_width_m,
        }
    }
}

/// The Rauch–Tung–Striebel backward pass over one track's steps: (time, smoothed state).
/// A step whose prior covariance cannot be inverted keeps its filtered state.
fn rts(steps: &[Step]) -> Vec<(f64, Vector4<f64>)> {
    let Some(last) = steps.last() else {
        return Vec::new();
    };
    let mut out = vec![(last.t_s, last.posterior); steps.len()];
    for k in (0..steps.len() - 1).rev() {
        let (now, next) = (&steps[k], &steps[k + 1]);
        let smoothed_next = out[k + 1].1;
        let state = match next.prior_covariance.try_inverse() {
            Some(prior_inverse) => {
                let gain = now.posterior_covariance * next.transition.transpose() * prior_inverse;
                now.posterior + gain * (smoothed_next - next.prior)
            }
            None => now.posterior,
        };
        out[k] = (now.t_s, state);
    }
    out
}

/// Kalman prediction over `dt_s` (constant velocity, white acceleration); returns the
/// transition matrix used (the identity for `dt_s` ≤ 0, when nothing moves).
fn predict(track: &mut Track, dt_s: f64, acceleration_std_mps2: f64) -> Matrix4<f64> {
    if dt_s <= 0.0 {
        return Matrix4::identity();
    }
    let mut f = Matrix4::identity();
    f[(0, 2)] = dt_s;
    f[(1, 3)] = dt_s;
    let q = acceleration_std_mps2.powi(2);
    let (dt2, dt3, dt4) = (dt_s * dt_s, dt_s.powi(3), dt_s.powi(4));
    let mut noise = Matrix4::zeros();
    for axis in 0..2 {
        let (p, v) = (axis, axis + 2);
        noise[(p, p)] = dt4 / 4.0 * q;
        noise[(p, v)] = dt3 / 2.0 * q;
        noise[(v, p)] = dt3 / 2.0 * q;
        noise[(v, v)] = dt2 * q;
    }
    track.state = f * track.state;
    track.covariance = f * track.covariance * f.transpose() + noise;
    f
}

/// Kalman correction with a position measurement (Joseph form for symmetry).
fn correct(track: &mut Track, measurement_m: [f64; 2], r: Matrix2<f64>) {
    let s = H * track.covariance * H.transpose() + r;
    let Some(s_inverse) = s.try_inverse() else {
        return;
    };
    let gain = track.covariance * H.transpose() * s_inverse;
    let innovation = Vector2::from(measurement_m) - H * track.state;
    track.state += gain * innovation;
    let i_kh = Matrix4::identity() - gain * H;
    track.covariance = i_kh * track.covariance * i_kh.transpose() + gain * r * gain.transpose();
}
