//! Per-camera tracking (thesis Algorithm 1): detections every k frames, feature points tracked
//! by pyramidal Lucas–Kanade in between, template re-detection of lost objects.
//!
//! [`Tracker::step`] runs once per frame, in order:
//!
//! 1. **Propagate** (every frame after the first): each track's feature points are tracked from
//!    the previous to the current gray frame with `calcOpticalFlowPyrLK` (window
//!    `lk_window_px`, `lk_max_level` pyramid levels), then tracked back; a point survives when
//!    both directions succeed and its back-tracked position is within `fb_max_error_px` (1 px)
//!    of where it started (forward–backward check, Kalal et al. 2010). With a foreground mask,
//!    survivors on the background are dropped when at least `min_points` remain on the
//!    foreground (background corners inside a person's box do not move and drag the median to
//!    zero). The box moves by the **median** displacement of the surviving points and **keeps
//!    its size**: the thesis takes the bounding box of the tracked points, but points picked
//!    inside a box never reach its edges and are lost at the edges first, so that box shrinks
//!    frame after frame. With fewer than `min_points` survivors the box moves by the track's
//!    velocity (damped by `velocity_decay` per frame); with fewer than `reseed_points`, points
//!    are picked again in the current box. The velocity is the smoothed displacement per frame
//!    between matched detections (`velocity_smoothing`; KLT displacements contribute
//!    `klt_velocity_weight`, 0 by default, since an occluder's points would drag it along).
//!    **Occlusion**: a track whose box overlaps (IoU > `occlusion_iou`) the box of a track
//!    whose bottom is lower in the image (nearer to an elevated camera) is behind it; its
//!    points would follow the occluder, so it moves by its velocity instead.
//! 2. **Associate** (detection frames, when the caller passes detections), two stages:
//!    - *IoU*: the cost of a pair is 1 − IoU + `appearance_weight` × appearance distance;
//!      pairs with IoU under `match_iou` or an appearance distance over
//!      `appearance_max_distance` are not allowed. The appearance is a 16 × 8 hue–saturation
//!      histogram of the box's foreground pixels (a running average over the track's
//!      detections), compared by Bhattacharyya distance in [0, 1]: people crossing each other
//!      swap identities without it.
//!    - *Re-acquisition*: confirmed tracks and detections left over are matched by the distance
//!      of their box centres in track-box heights (≤ `reacquire_max_distance`, heights within a
//!      ratio of `reacquire_max_height_ratio`, appearance distance ≤
//!      `reacquire_max_appearance`), which recovers tracks whose KLT box drifted off the person.
//!
//!    Both stages use the Hungarian algorithm (among the assignments with the most allowed
//!    pairs, the one of least total cost; exact, O(n³), n ≈ tens here) or, as an option,
//!    greedy cheapest-first. A matched track takes the detection's (refined) box, counts a hit,
//!    votes for its class, and re-picks its feature points, template and appearance. An
//!    unmatched detection starts a new tentative track.
//! 3. **Miss handling**: an unmatched track counts a miss. A tentative track (fewer than
//!    `min_hits` hits) that misses is dropped. A confirmed track touching the frame edge
//!    (within `edge_margin_px`) that misses has left the scene and ends. Otherwise it is
//!    re-detected by template matching (`matchTemplate`, `TM_CCOEFF_NORMED`) of the gray patch
//!    of its last detection in a window extending its box by `redetect_search_margin` of its
//!    size on each side; at a peak ≥ `redetect_min_score` (0.7, chosen on PETS S2.L1: at 0.6
//!    re-detections added 70 false positives, −0.01 MOTA; at 0.8 almost none were accepted) the box
//!    moves there, its points are re-picked and it is reported (source `redetect`).
//!    Re-detection repositions but does not reset the miss count: a track ends after more than
//!    `max_missed` consecutive detection frames without a detection, so a template stuck on
//!    the background cannot keep it alive.
//!
//! **Reporting**: tentative tracks are not reported; a track gets its public id (1, 2, …, in
//! order of confirmation) when its `min_hits`-th detection confirms it, and is reported from
//! that frame on (the frames before confirmation are not reported retroactively: the output
//! is a stream). With a foreground mask, confirmation also needs the mask to have covered at
//! least `confirm_min_foreground` of the box at one of the track's detections: an object
//! that has never moved since the background model started (a sign or a bollard a CNN takes
//! for a person; a parked car) stays a silent tentative track instead of being reported in
//! every frame. The price: someone standing still from the first frame is reported only once
//! they move. A confirmed track is reported while it has at most `report_missed`
//! consecutive misses, or when re-detected. The class of a track is the majority over its
//! detections' classes (ties go to the class first in [`RoadUserClass::ALL`]).
//!
//! **Features**: SURF (the thesis's) is in OpenCV's non-free contrib module, which Debian's
//! OpenCV does not build; Shi–Tomasi corners (`goodFeaturesToTrack`, the "good features to
//! track" of the KLT tracker itself) are what LK tracking is designed for, need no descriptor,
//! and are picked inside the box, restricted to the foreground mask when the caller gives one
//! (so that background corners, which do not move, are not tracked), falling back to the whole
//! (horizontally shrunk) box when the mask has too few.
//!
//! Everything is deterministic: no randomness, ties broken by index.

use opencv::core::{self, Mat, MatTraitConst, Point, Point2f, Rect, Size, TermCriteria, Vector};
use opencv::imgproc;
use opencv::video;
use serde::{Deserialize, Serialize};

use crosswatch_schema::RoadUserClass;

use crate::detect::{Detection, iou_ltwh};
use crate::error::{IngestError, Result};

/// Where a track point's box comes from: the log's own type.
pub use crosswatch_schema::PointSource;

/// One reported track in one frame: its box (clipped to the frame) and decision point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackPoint {
    /// Track id, from 1, unique within a pipeline run.
    pub track_id: u64,
    /// Majority class over the track's detections so far.
    pub class: RoadUserClass,
    pub left_px: f32,
    pub top_px: f32,
    pub width_px: f32,
    pub height_px: f32,
    /// Bottom centre of the box: the decision point mapped to the ground plane.
    pub foot_u_px: f32,
    pub foot_v_px: f32,
    /// How this box was obtained.
    pub source: PointSource,
}

/// How detections are assigned to tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Association {
    /// Optimal assignment (Hungarian algorithm) on 1 − IoU.
    Hungarian,
    /// Highest IoU first.
    Greedy,
}

/// Parameters of the tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackParams {
    pub association: Association,
    /// Smallest IoU of a track–detection pair that may be matched (θ).
    pub match_iou: f32,
    /// Detections needed to confirm a track (1: every detection starts a reported track).
    pub min_hits: u32,
    /// A track is confirmed only once the foreground mask covered at least this share of its
    /// box at one of its detections (0: no such condition; ignored when no mask is given).
    pub confirm_min_foreground: f32,
    /// A confirmed track ends after more than this many consecutive missed detection frames.
    pub max_missed: u32,
    /// A confirmed track is reported while it has at most this many consecutive misses.
    pub report_missed: u32,
    /// Shi–Tomasi: at most this many corners per track.
    pub max_corners: i32,
    /// Shi–Tomasi: quality level (share of the best corner's response).
    pub corner_quality: f64,
    /// Shi–Tomasi: smallest distance between corners, pixels.
    pub corner_min_distance_px: f64,
    /// Share of the box width left out on each side when picking corners (background).
    pub corner_box_shrink: f32,
    /// Pick corners on the foreground mask when one is given, and prefer tracked points that
    /// are on it.
    pub use_foreground_mask: bool,
    /// Lucas–Kanade: side of the search window, pixels.
    pub lk_window_px: i32,
    /// Lucas–Kanade: pyramid levels above the base. 2 (a quarter of the resolution at the
    /// top: with the 15 px window, motions up to about ±30 px per frame) rather than 3: on
    /// PETS S2.L1 at 7 fps the third level never changed a result (identical MOTA and IDF1 at
    /// k = 2, 3, 4, 5, 8; MOTA +0.001 at k = 6) and cost a quarter of the tracking thread's LK
    /// time.
    pub lk_max_level: i32,
    /// Lucas–Kanade: iterations per pyramid level at most.
    pub lk_max_iterations: i32,
    /// Lucas–Kanade: a level's iterations stop when the point moves less than this, pixels
    /// of that level. 0.03 (OpenCV's `lk_track.py` sample) rather than OpenCV's default 0.01:
    /// about a tenth less LK time, and on PETS S2.L1 MOTA equal or higher at k = 2, 3, 4, 5,
    /// 6 and 8, IDF1 within ±0.02 (the box moves by the median of its points, which needs no
    /// hundredth of a pixel).
    pub lk_epsilon_px: f64,
    /// Forward–backward check: largest distance of a back-tracked point from its start, px.
    pub fb_max_error_px: f32,
    /// Fewest surviving points that move a box.
    pub min_points: usize,
    /// Re-pick a track's points (in its current box, no mask) when fewer survive.
    pub reseed_points: usize,
    /// Move a box by the track's velocity when too few points survive.
    pub velocity_fallback: bool,
    /// Weight of the newest detection-to-detection displacement (per frame) in the track's
    /// velocity (exponential smoothing).
    pub velocity_smoothing: f32,
    /// Weight of each frame's KLT displacement in the track's velocity (0: the velocity comes
    /// from detections only, which an occluder's points cannot drag along).
    pub klt_velocity_weight: f32,
    /// Factor applied to the velocity at each frame it is used for lack of points.
    pub velocity_decay: f32,
    /// Second association stage: an unmatched confirmed track and an unmatched detection whose
    /// box centres are at most this many track-box heights apart (and whose heights differ by
    /// at most `reacquire_max_height_ratio`) are matched, nearest first (0: no second stage).
    pub reacquire_max_distance: f32,
    /// Largest ratio of the taller to the shorter box in the second stage.
    pub reacquire_max_height_ratio: f32,
    /// A track whose box overlaps (IoU above this) the box of a track nearer to the camera
    /// (lower box bottom) is occluded: it moves by its velocity, not by its points (≥ 1: never).
    pub occlusion_iou: f32,
    /// Largest appearance distance in the second stage.
    pub reacquire_max_appearance: f32,
    /// Weight of the appearance distance (Bhattacharyya distance of hue–saturation
    /// histograms, in [0, 1]) added to the association costs (0: IoU and distance only).
    pub appearance_weight: f32,
    /// Pairs whose appearance distance exceeds this are never matched in the first stage.
    pub appearance_max_distance: f32,
    /// Weight of a new detection's histogram in the track's running average.
    pub appearance_update: f32,
    /// Try template re-detection of a missed confirmed track.
    pub redetect: bool,
    /// Smallest `TM_CCOEFF_NORMED` peak accepted as a re-detection.
    pub redetect_min_score: f64,
    /// The search window extends the box by this share of its width and height on each side.
    pub redetect_search_margin: f32,
    /// A box within this many pixels of the frame border is at the edge.
    pub edge_margin_px: f32,
}

impl Default for TrackParams {
    fn default() -> Self {
        TrackParams {
            association: Association::Hungarian,
            match_iou: 0.2,
            min_hits: 2,
            confirm_min_foreground: 0.1,
            max_missed: 10,
            report_missed: 0,
            max_corners: 40,
            corner_quality: 0.01,
            corner_min_distance_px: 3.0,
            corner_box_shrink: 0.1,
            use_foreground_mask: true,
            lk_window_px: 15,
            lk_max_level: 2,
            lk_max_iterations: 30,
            lk_epsilon_px: 0.03,
            fb_max_error_px: 1.0,
            min_points: 3,
            reseed_points: 8,
            velocity_fallback: true,
            velocity_smoothing: 0.5,
            klt_velocity_weight: 0.0,
            velocity_decay: 0.9,
            reacquire_max_distance: 1.0,
            reacquire_max_height_ratio: 1.5,
            occlusion_iou: 0.3,
            reacquire_max_appearance: 0.5,
            appearance_weight: 2.0,
            appearance_max_distance: 0.6,
            appearance_update: 0.3,
            redetect: true,
            redetect_min_score: 0.7,
            redetect_search_margin: 0.5,
            edge_margin_px: 8.0,
        }
    }
}

impl TrackParams {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(IngestError::InvalidParams(format!("track.{what}")));
        if !(0.0..=1.0).contains(&self.match_iou) {
            return bad("match_iou must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.velocity_smoothing)
            || !(0.0..=1.0).contains(&self.klt_velocity_weight)
        {
            return bad("velocity_smoothing and klt_velocity_weight must be in [0, 1]");
        }
        if self.min_hits == 0 {
            return bad("min_hits must be ≥ 1");
        }
        if self.max_corners < 1 || self.lk_window_px < 3 || self.lk_max_level < 0 {
            return bad("max_corners ≥ 1, lk_window_px ≥ 3 and lk_max_level ≥ 0 are required");
        }
        if !(self.corner_quality > 0.0 && self.corner_quality < 1.0) {
            return bad("corner_quality must be in (0, 1)");
        }
        if !(0.0..0.5).contains(&self.corner_box_shrink) {
            return bad("corner_box_shrink must be in [0, 0.5)");
        }
        if self.lk_max_iterations < 1 || self.lk_epsilon_px.is_nan() || self.lk_epsilon_px < 0.0 {
            return bad("lk_max_iterations must be ≥ 1 and lk_epsilon_px ≥ 0");
        }
        if !(self.fb_max_error_px >= 0.0 && self.edge_margin_px >= 0.0) {
            return bad("fb_max_error_px and edge_margin_px must be ≥ 0");
        }
        if !(-1.0..=1.0).contains(&self.redetect_min_score) || self.redetect_search_margin < 0.0 {
            return bad("redetect_min_score must be in [-1, 1], redetect_search_margin ≥ 0");
        }
        Ok(())
    }
}

#[derive(Debug)]
struct Track {
    /// Public id, once confirmed.
    id: Option<u64>,
    /// `[left, top, width, height]`, not clipped.
    ltwh: [f32; 4],
    hits: u32,
    missed: u32,
    /// Largest share of the box covered by foreground at a detection so far.
    foreground: f32,
    /// Smoothed displacement per frame, px.
    velocity: [f32; 2],
    /// Frame and box centre of the last detection matched.
    last_match: (u64, [f32; 2]),
    /// Re-detected by template at its last detection frame (so reported despite the miss).
    redetected: bool,
    votes: [u32; 4],
    points: Vec<Point2f>,
    /// Gray patch of the last detected box.
    template: Mat,
    /// Hue–saturation histogram of the box (running average over its detections).
    appearance: Mat,
    source: PointSource,
}

impl Track {
    fn class(&self) -> RoadUserClass {
        let mut best = 0;
        for i in 1..self.votes.len() {
            if self.votes[i] > self.votes[best] {
                best = i;
            }
        }
        RoadUserClass::ALL[best]
    }
}

fn class_index(class: RoadUserClass) -> usize {
    RoadUserClass::ALL
        .iter()
        .position(|&c| c == class)
        .unwrap_or(0)
}

fn det_ltwh(d: &Detection) -> [f32; 4] {
    [d.left_px, d.top_px, d.width_px, d.height_px]
}

/// The tracks of one camera.
#[derive(Debug)]
pub struct Tracker {
    params: TrackParams,
    tracks: Vec<Track>,
    next_id: u64,
    /// Frames stepped so far.
    frame: u64,
    prev_gray: Mat,
    /// The LK image pyramid of `prev_gray`, when the previous step built it.
    prev_pyramid: Option<Vector<Mat>>,
    /// The pyramid of the current frame built by `propagate`, kept for the next step.
    next_pyramid: Option<Vector<Mat>>,
    /// The pyramid of two frames back, no longer needed: its buffers are reused for the next
    /// one (every level and border is rewritten).
    spare_pyramid: Option<Vector<Mat>>,
    frame_size: Size,
}

impl Tracker {
    /// A tracker with no tracks.
    pub fn new(params: TrackParams) -> Result<Tracker> {
        params.validate()?;
        Ok(Tracker {
            params,
            tracks: Vec::new(),
            next_id: 1,
            frame: 0,
            prev_gray: Mat::default(),
            prev_pyramid: None,
            next_pyramid: None,
            spare_pyramid: None,
            frame_size: Size::default(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// Number of live tracks, tentative ones included.
    pub fn live_tracks(&self) -> usize {
        self.tracks.len()
    }

    /// Processes the next frame (8-bit BGR, the size of the first). Pass
    /// `detections` on detection frames (possibly empty), `None` in between; `foreground` is an
    /// optional 8-bit mask of the same size (non-zero = foreground), used at detection frames
    /// for picking feature points and for the foreground condition of confirmation.
    /// Returns the reported track points of this frame, in order of track creation.
    pub fn step(
        &mut self,
        frame: &Mat,
        detections: Option<&[Detection]>,
        foreground: Option<&Mat>,
    ) -> Result<Vec<TrackPoint>> {
        let gray = gray_frame(frame)?;
        self.step_with_gray(frame, gray, detections, foreground)
    }

    /// [`Tracker::step`] with the frame's gray image already computed by [`gray_frame`]
    /// (on another thread, say); the result is the same.
    pub fn step_with_gray(
        &mut self,
        frame: &Mat,
        gray: Mat,
        detections: Option<&[Detection]>,
        foreground: Option<&Mat>,
    ) -> Result<Vec<TrackPoint>> {
        if frame.typ() != core::CV_8UC3 {
            return Err(IngestError::InvalidFrame(format!(
                "tracker needs an 8-bit BGR frame (CV_8UC3), got OpenCV type {}",
                frame.typ()
            )));
        }
        let size = gray.size()?;
        if gray.typ() != core::CV_8UC1 || size != frame.size()? {
            return Err(IngestError::InvalidFrame(
                "the gray image is not the frame's".to_string(),
            ));
        }
        if !self.prev_gray.empty() && size != self.frame_size {
            return Err(IngestError::InvalidFrame(format!(
                "frame is {}×{} px, the tracker started at {}×{} px",
                size.width, size.height, self.frame_size.width, self.frame_size.height
            )));
        }
        self.frame_size = size;
        let foreground =
            foreground.filter(|m| m.size().is_ok_and(|s| s == size) && m.typ() == core::CV_8UC1);

        self.frame += 1;
        if !self.prev_gray.empty() {
            self.propagate(&gray, foreground)?;
        }
        for track in &mut self.tracks {
            track.source = PointSource::Klt;
        }
        if let Some(detections) = detections {
            self.associate(frame, &gray, detections, foreground)?;
        }
        self.prev_gray = gray;
        self.prev_pyramid = self.next_pyramid.take();

        let (fw, fh) = (size.width as f32, size.height as f32);
        let mut out = Vec::new();
        for track in &self.tracks {
            let Some(id) = track.id else { continue };
            if track.missed > self.params.report_missed && !track.redetected {
                continue;
            }
            let [l, t, w, h] = track.ltwh;
            let (left, top) = (l.clamp(0.0, fw), t.clamp(0.0, fh));
            let (right, bottom) = ((l + w).clamp(0.0, fw), (t + h).clamp(0.0, fh));
            if right - left < 1.0 || bottom - top < 1.0 {
                continue;
            }
            out.push(TrackPoint {
                track_id: id,
                class: track.class(),
                left_px: left,
                top_px: top,
                width_px: right - left,
                height_px: bottom - top,
                foot_u_px: (left + right) / 2.0,
                foot_v_px: bottom,
                source: track.source,
            });
        }
        Ok(out)
    }

    /// Moves every track by the median displacement of its LK-tracked points (or by its
    /// velocity when too few survive) and re-picks points where too few are left.
    fn propagate(&mut self, gray: &Mat, foreground: Option<&Mat>) -> Result<()> {
        let foreground = foreground.filter(|_| self.params.use_foreground_mask);
        let mut prev_pts: Vector<Point2f> = Vector::new();
        for track in &self.tracks {
            for p in &track.points {
                prev_pts.push(*p);
            }
        }
        let (mut forward, mut status_f, mut backward, mut status_b) =
            (Vector::new(), Vector::new(), Vector::new(), Vector::new());
        if !prev_pts.is_empty() {
            let criteria = TermCriteria {
                typ: core::TermCriteria_COUNT + core::TermCriteria_EPS,
                max_count: self.params.lk_max_iterations,
                epsilon: self.params.lk_epsilon_px,
            };
            let window = Size::new(self.params.lk_window_px, self.params.lk_window_px);
            let lk = |from: &Vector<Mat>,
                      to: &Vector<Mat>,
                      pts: &Vector<Point2f>|
             -> Result<(Vector<Point2f>, Vector<u8>)> {
                let mut next: Vector<Point2f> = Vector::new();
                let mut status: Vector<u8> = Vector::new();
                let mut err: Vector<f32> = Vector::new();
                video::calc_optical_flow_pyr_lk(
                    from,
                    to,
                    pts,
                    &mut next,
                    &mut status,
                    &mut err,
                    window,
                    self.params.lk_max_level,
                    criteria,
                    0,
                    1e-4,
                )?;
                Ok((next, status))
            };
            // Each frame's pyramid is built once and serves the forward pass of this frame,
            // the backward pass, and the next frame's forward pass. Built exactly as
            // calcOpticalFlowPyrLK builds it from a plain image (reflect-101 pyramid border),
            // so the result is the same; with the Scharr derivatives of every level stored
            // (zero border, as calcOpticalFlowPyrLK pads the ones it computes itself), so that
            // they too are computed once per frame instead of once per pass.
            let pyramid = |image: &Mat, mut levels: Vector<Mat>| -> Result<Vector<Mat>> {
                video::build_optical_flow_pyramid(
                    image,
                    &mut levels,
                    window,
                    self.params.lk_max_level,
                    true,
                    core::BORDER_REFLECT_101,
                    core::BORDER_CONSTANT,
                    true,
                )?;
                Ok(levels)
            };
            let previous = match self.prev_pyramid.take() {
                Some(levels) => levels,
                None => pyramid(&self.prev_gray, Vector::new())?,
            };
            let current = pyramid(gray, self.spare_pyramid.take().unwrap_or_default())?;
            (forward, status_f) = lk(&previous, &current, &prev_pts)?;
            (backward, status_b) = lk(&current, &previous, &forward)?;
            self.next_pyramid = Some(current);
            self.spare_pyramid = Some(previous);
        }

        let max_err = self.params.fb_max_error_px;
        let alpha = self.params.klt_velocity_weight;
        let occluded = self.occluded();
        let mut at = 0;
        let mut reseed = Vec::new();
        for (t, track) in self.tracks.iter_mut().enumerate() {
            let n = track.points.len();
            if occluded[t] {
                // Behind another track: its points are likely on the occluder; coast.
                at += n;
                track.points.clear();
                track.ltwh[0] += track.velocity[0];
                track.ltwh[1] += track.velocity[1];
                continue;
            }
            let mut dx = Vec::with_capacity(n);
            let mut dy = Vec::with_capacity(n);
            let mut survivors = Vec::with_capacity(n);
            for i in at..at + n {
                let (p0, p1, pb) = (prev_pts.get(i)?, forward.get(i)?, backward.get(i)?);
                let ok = status_f.get(i)? == 1
                    && status_b.get(i)? == 1
                    && (pb.x - p0.x).hypot(pb.y - p0.y) <= max_err;
                if ok {
                    dx.push(p1.x - p0.x);
                    dy.push(p1.y - p0.y);
                    survivors.push(p1);
                }
            }
            at += n;
            // Prefer points on the foreground: background corners inside the box do not move.
            if let Some(fg) = foreground {
                let on_fg: Vec<bool> = survivors
                    .iter()
                    .map(|p| mask_at(fg, *p))
                    .collect::<Result<_>>()?;
                if on_fg.iter().filter(|&&b| b).count() >= self.params.min_points {
                    let mut i = 0;
                    survivors.retain(|_| {
                        i += 1;
                        on_fg[i - 1]
                    });
                    let mut i = 0;
                    dx.retain(|_| {
                        i += 1;
                        on_fg[i - 1]
                    });
                    let mut i = 0;
                    dy.retain(|_| {
                        i += 1;
                        on_fg[i - 1]
                    });
                }
            }
            if survivors.len() >= self.params.min_points {
                let d = [median(&mut dx), median(&mut dy)];
                track.ltwh[0] += d[0];
                track.ltwh[1] += d[1];
                for (v, d) in track.velocity.iter_mut().zip(d) {
                    *v = alpha * d + (1.0 - alpha) * *v;
                }
            } else if self.params.velocity_fallback {
                track.ltwh[0] += track.velocity[0];
                track.ltwh[1] += track.velocity[1];
                for v in &mut track.velocity {
                    *v *= self.params.velocity_decay;
                }
            }
            if survivors.len() < self.params.reseed_points {
                reseed.push(t);
            }
            track.points = survivors;
        }
        for t in reseed {
            let (points, _) = self.features(gray, self.tracks[t].ltwh, foreground)?;
            if points.len() > self.tracks[t].points.len() {
                self.tracks[t].points = points;
            }
        }
        Ok(())
    }

    fn associate(
        &mut self,
        frame: &Mat,
        gray: &Mat,
        detections: &[Detection],
        foreground: Option<&Mat>,
    ) -> Result<()> {
        let det_appearance: Vec<Mat> = detections
            .iter()
            .map(|d| self.appearance(frame, det_ltwh(d), foreground))
            .collect::<Result<_>>()?;
        // Appearance distance (Bhattacharyya, in [0, 1]) of every track–detection pair.
        let mut app = vec![vec![0.0_f64; detections.len()]; self.tracks.len()];
        for (t, track) in self.tracks.iter().enumerate() {
            for (d, det_app) in det_appearance.iter().enumerate() {
                app[t][d] = appearance_distance(&track.appearance, det_app)?;
            }
        }
        let w = f64::from(self.params.appearance_weight);
        let max_app = f64::from(self.params.appearance_max_distance);
        let stage1 = |t: usize, d: usize| -> Option<f64> {
            let iou = iou_ltwh(self.tracks[t].ltwh, det_ltwh(&detections[d]));
            (iou >= self.params.match_iou && iou > 0.0 && app[t][d] <= max_app)
                .then(|| 1.0 - f64::from(iou) + w * app[t][d])
        };
        let mut assignment = match self.params.association {
            Association::Hungarian => assign_min_cost(self.tracks.len(), detections.len(), stage1),
            Association::Greedy => {
                assign_greedy_min_cost(self.tracks.len(), detections.len(), stage1)
            }
        };
        if self.params.reacquire_max_distance > 0.0 {
            self.reacquire(detections, &app, &mut assignment);
        }
        let mut detection_used = vec![false; detections.len()];
        let mut keep = vec![true; self.tracks.len()];
        for (t, matched) in assignment.iter().enumerate() {
            match *matched {
                Some(d) => {
                    detection_used[d] = true;
                    let det = &detections[d];
                    let track = &mut self.tracks[t];
                    track.ltwh = det_ltwh(det);
                    let centre = box_centre(track.ltwh);
                    let (then, before) = track.last_match;
                    if self.frame > then {
                        let elapsed = (self.frame - then) as f32;
                        let w = self.params.velocity_smoothing;
                        for ((v, c), b) in track.velocity.iter_mut().zip(centre).zip(before) {
                            *v = w * (c - b) / elapsed + (1.0 - w) * *v;
                        }
                    }
                    track.last_match = (self.frame, centre);
                    track.hits += 1;
                    track.missed = 0;
                    track.votes[class_index(det.class)] += 1;
                    track.source = PointSource::Cnn;
                    let ltwh = track.ltwh;
                    let share = self.foreground_share(foreground, ltwh)?;
                    let (points, template) = self.features(gray, ltwh, foreground)?;
                    let track = &mut self.tracks[t];
                    track.foreground = track.foreground.max(share);
                    track.points = points;
                    track.template = template;
                    track.appearance = blend(
                        &track.appearance,
                        &det_appearance[d],
                        self.params.appearance_update,
                    )?;
                    self.confirm(t);
                }
                None => {
                    let at_edge = self.at_edge(self.tracks[t].ltwh);
                    let track = &mut self.tracks[t];
                    track.missed += 1;
                    track.redetected = false;
                    if track.id.is_none() || track.missed > self.params.max_missed || at_edge {
                        keep[t] = false;
                    } else if self.params.redetect {
                        self.redetect(gray, t, foreground)?;
                    }
                }
            }
        }
        let mut index = 0;
        self.tracks.retain(|_| {
            index += 1;
            keep[index - 1]
        });
        for (d, det) in detections.iter().enumerate() {
            if detection_used[d] {
                continue;
            }
            let ltwh = det_ltwh(det);
            let (points, template) = self.features(gray, ltwh, foreground)?;
            let mut votes = [0; 4];
            votes[class_index(det.class)] = 1;
            let foreground = self.foreground_share(foreground, ltwh)?;
            self.tracks.push(Track {
                id: None,
                ltwh,
                hits: 1,
                missed: 0,
                foreground,
                velocity: [0.0; 2],
                last_match: (self.frame, box_centre(ltwh)),
                redetected: false,
                votes,
                points,
                template,
                appearance: det_appearance[d].clone(),
                source: PointSource::Cnn,
            });
            self.confirm(self.tracks.len() - 1);
        }
        Ok(())
    }

    /// Which tracks are occluded: overlapping (IoU > `occlusion_iou`) a track whose box
    /// bottom is lower in the image, i.e. nearer to an elevated camera.
    fn occluded(&self) -> Vec<bool> {
        let n = self.tracks.len();
        let mut occluded = vec![false; n];
        if self.params.occlusion_iou >= 1.0 {
            return occluded;
        }
        for (a, flag) in occluded.iter_mut().enumerate() {
            let ta = &self.tracks[a];
            let bottom_a = ta.ltwh[1] + ta.ltwh[3];
            *flag = self.tracks.iter().enumerate().any(|(b, tb)| {
                b != a
                    && tb.ltwh[1] + tb.ltwh[3] > bottom_a
                    && iou_ltwh(ta.ltwh, tb.ltwh) > self.params.occlusion_iou
            });
        }
        occluded
    }

    /// Second stage: unmatched confirmed tracks and unmatched detections, by centre distance
    /// in track-box heights (optimal assignment).
    fn reacquire(
        &self,
        detections: &[Detection],
        app: &[Vec<f64>],
        assignment: &mut [Option<usize>],
    ) {
        let mut used = vec![false; detections.len()];
        for d in assignment.iter().flatten() {
            used[*d] = true;
        }
        let rows: Vec<usize> = (0..self.tracks.len())
            .filter(|&t| assignment[t].is_none() && self.tracks[t].id.is_some())
            .collect();
        let cols: Vec<usize> = (0..detections.len()).filter(|&d| !used[d]).collect();
        if rows.is_empty() || cols.is_empty() {
            return;
        }
        let max_ratio = self.params.reacquire_max_height_ratio;
        let distance = |r: usize, c: usize| -> Option<f64> {
            let [l, t, w, h] = self.tracks[rows[r]].ltwh;
            let d = &detections[cols[c]];
            let ratio = (d.height_px / h).max(h / d.height_px);
            if !(h > 0.0 && d.height_px > 0.0 && ratio <= max_ratio) {
                return None;
            }
            let dx = (d.left_px + d.width_px / 2.0) - (l + w / 2.0);
            let dy = (d.top_px + d.height_px / 2.0) - (t + h / 2.0);
            let dist = f64::from(dx.hypot(dy) / h);
            let a = app[rows[r]][cols[c]];
            (dist <= f64::from(self.params.reacquire_max_distance)
                && a <= f64::from(self.params.reacquire_max_appearance))
            .then(|| dist + f64::from(self.params.appearance_weight) * a)
        };
        let assign = match self.params.association {
            Association::Hungarian => assign_min_cost,
            Association::Greedy => assign_greedy_min_cost,
        };
        for (r, c) in assign(rows.len(), cols.len(), distance)
            .into_iter()
            .enumerate()
        {
            if let Some(c) = c {
                assignment[rows[r]] = Some(cols[c]);
            }
        }
    }

    /// Gives track `t` its public id once it has enough hits and foreground support.
    fn confirm(&mut self, t: usize) {
        let track = &mut self.tracks[t];
        if track.id.is_none()
            && track.hits >= self.params.min_hits
            && track.foreground >= self.params.confirm_min_foreground
        {
            track.id = Some(self.next_id);
            self.next_id += 1;
        }
    }

    /// Share of the box `ltwh` covered by the foreground mask; 1 without a mask.
    fn foreground_share(&self, foreground: Option<&Mat>, ltwh: [f32; 4]) -> Result<f32> {
        let Some(fg) = foreground else {
            return Ok(1.0);
        };
        let Some(rect) = self.rect_in_frame(ltwh) else {
            return Ok(0.0);
        };
        let on = core::count_non_zero(&fg.roi(rect)?)?;
        Ok(on as f32 / (rect.width * rect.height) as f32)
    }

    fn at_edge(&self, ltwh: [f32; 4]) -> bool {
        let m = self.params.edge_margin_px;
        let (fw, fh) = (self.frame_size.width as f32, self.frame_size.height as f32);
        ltwh[0] <= m || ltwh[1] <= m || ltwh[0] + ltwh[2] >= fw - m || ltwh[1] + ltwh[3] >= fh - m
    }

    /// The integer rectangle of `ltwh` inside the frame, `None` when under 2 × 2 px.
    fn rect_in_frame(&self, ltwh: [f32; 4]) -> Option<Rect> {
        let (fw, fh) = (self.frame_size.width, self.frame_size.height);
        let left = (ltwh[0].round() as i32).clamp(0, fw);
        let top = (ltwh[1].round() as i32).clamp(0, fh);
        let right = ((ltwh[0] + ltwh[2]).round() as i32).clamp(0, fw);
        let bottom = ((ltwh[1] + ltwh[3]).round() as i32).clamp(0, fh);
        (right - left >= 2 && bottom - top >= 2)
            .then(|| Rect::new(left, top, right - left, bottom - top))
    }

    /// Shi–Tomasi corners inside `ltwh` (on the foreground when possible) and the box's gray
    /// patch.
    fn features(
        &self,
        gray: &Mat,
        ltwh: [f32; 4],
        foreground: Option<&Mat>,
    ) -> Result<(Vec<Point2f>, Mat)> {
        let Some(full) = self.rect_in_frame(ltwh) else {
            return Ok((Vec::new(), Mat::default()));
        };
        let template = gray.roi(full)?.try_clone()?;
        let inner = shrink_horizontally(full, self.params.corner_box_shrink);
        let roi = gray.roi(inner)?;
        let corners = |mask: &Mat| -> Result<Vec<Point2f>> {
            let mut found: Vector<Point2f> = Vector::new();
            imgproc::good_features_to_track(
                &roi,
                &mut found,
                self.params.max_corners,
                self.params.corner_quality,
                self.params.corner_min_distance_px,
                mask,
                3,
                false,
                0.04,
            )?;
            Ok(found
                .iter()
                .map(|p| Point2f::new(p.x + inner.x as f32, p.y + inner.y as f32))
                .collect())
        };
        if let Some(fg) = foreground.filter(|_| self.params.use_foreground_mask) {
            let mask = fg.roi(inner)?.try_clone()?;
            if core::count_non_zero(&mask)? as usize >= 4 * self.params.min_points {
                let points = corners(&mask)?;
                if points.len() >= self.params.min_points {
                    return Ok((points, template));
                }
            }
        }
        Ok((corners(&Mat::default())?, template))
    }

    /// Normalised hue–saturation histogram (16 × 8 bins) of the box `ltwh` of the BGR frame,
    /// over its foreground pixels when the mask covers at least a fifth of the box, else over
    /// the horizontally shrunk box; empty when the box is outside the frame.
    fn appearance(&self, frame: &Mat, ltwh: [f32; 4], foreground: Option<&Mat>) -> Result<Mat> {
        let Some(full) = self.rect_in_frame(ltwh) else {
            return Ok(Mat::default());
        };
        let rect = shrink_horizontally(full, self.params.corner_box_shrink);
        let mut hsv = Mat::default();
        imgproc::cvt_color_def(&frame.roi(rect)?, &mut hsv, imgproc::COLOR_BGR2HSV)?;
        let mut mask = Mat::default();
        if let Some(fg) = foreground {
            let roi = fg.roi(rect)?.try_clone()?;
            if core::count_non_zero(&roi)? * 5 >= rect.width * rect.height {
                mask = roi;
            }
        }
        let mut images: Vector<Mat> = Vector::new();
        images.push(hsv);
        let mut hist = Mat::default();
        imgproc::calc_hist(
            &images,
            &Vector::from_slice(&[0, 1]),
            &mask,
            &mut hist,
            &Vector::from_slice(&[16, 8]),
            &Vector::from_slice(&[0.0, 180.0, 0.0, 256.0]),
            false,
        )?;
        let mut normalised = Mat::default();
        core::normalize(
            &hist,
            &mut normalised,
            1.0,
            0.0,
            core::NORM_L1,
            -1,
            &Mat::default(),
        )?;
        Ok(normalised)
    }

    /// Template re-detection of track `t` around its box; moves it on success.
    fn redetect(&mut self, gray: &Mat, t: usize, foreground: Option<&Mat>) -> Result<()> {
        let track = &self.tracks[t];
        let template = &track.template;
        if template.empty() {
            return Ok(());
        }
        let (tw, th) = (template.cols(), template.rows());
        let [l, top, w, h] = track.ltwh;
        let m = self.params.redetect_search_margin;
        let window = [
            l - m * w,
            top - m * h,
            w * (1.0 + 2.0 * m),
            h * (1.0 + 2.0 * m),
        ];
        let Some(search) = self.rect_in_frame(window) else {
            return Ok(());
        };
        if search.width < tw || search.height < th {
            return Ok(());
        }
        let mut result = Mat::default();
        imgproc::match_template(
            &gray.roi(search)?,
            template,
            &mut result,
            imgproc::TM_CCOEFF_NORMED,
            &Mat::default(),
        )?;
        let mut best = 0.0;
        let mut at = Point::default();
        core::min_max_loc(
            &result,
            None,
            Some(&mut best),
            None,
            Some(&mut at),
            &Mat::default(),
        )?;
        if best < self.params.redetect_min_score {
            return Ok(());
        }
        let ltwh = [
            (search.x + at.x) as f32,
            (search.y + at.y) as f32,
            tw as f32,
            th as f32,
        ];
        let (points, _) = self.features(gray, ltwh, foreground)?;
        let track = &mut self.tracks[t];
        track.ltwh = ltwh;
        track.points = points;
        track.source = PointSource::Redetect;
        track.redetected = true;
        Ok(())
    }
}

/// The gray image of an 8-bit BGR frame that the tracker works on.
pub fn gray_frame(frame: &Mat) -> Result<Mat> {
    if frame.typ() != core::CV_8UC3 {
        return Err(IngestError::InvalidFrame(format!(
            "tracker needs an 8-bit BGR frame (CV_8UC3), got OpenCV type {}",
            frame.typ()
        )));
    }
    let mut gray = Mat::default();
    imgproc::cvt_color_def(frame, &mut gray, imgproc::COLOR_BGR2GRAY)?;
    Ok(gray)
}

/// `rect` without `share` of its width on each side (at least 2 px wide, inside `rect`).
fn shrink_horizontally(rect: Rect, share: f32) -> Rect {
    let shrink = ((rect.width as f32 * share).round() as i32).clamp(0, (rect.width - 2).max(0) / 2);
    Rect::new(
        rect.x + shrink,
        rect.y,
        rect.width - 2 * shrink,
        rect.height,
    )
}

fn box_centre(ltwh: [f32; 4]) -> [f32; 2] {
    [ltwh[0] + ltwh[2] / 2.0, ltwh[1] + ltwh[3] / 2.0]
}

/// Bhattacharyya distance of two histograms, in [0, 1]; 0 when either is missing.
fn appearance_distance(a: &Mat, b: &Mat) -> Result<f64> {
    if a.empty() || b.empty() {
        return Ok(0.0);
    }
    Ok(imgproc::compare_hist(a, b, imgproc::HISTCMP_BHATTACHARYYA)?.clamp(0.0, 1.0))
}

/// `(1 − w)·old + w·new` (`new` when `old` is missing).
fn blend(old: &Mat, new: &Mat, w: f32) -> Result<Mat> {
    if old.empty() || new.empty() {
        return Ok(new.clone());
    }
    let mut out = Mat::default();
    core::add_weighted(
        old,
        1.0 - f64::from(w),
        new,
        f64::from(w),
        0.0,
        &mut out,
        -1,
    )?;
    Ok(out)
}

/// Greedy assignment with forbidden pairs (`cost` `None`): cheapest pair first, ties by row
/// then column.
pub fn assign_greedy_min_cost(
    rows: usize,
    cols: usize,
    cost: impl Fn(usize, usize) -> Option<f64>,
) -> Vec<Option<usize>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            if let Some(v) = cost(r, c) {
                pairs.push((v, r, c));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut row_match = vec![None; rows];
    let mut col_used = vec![false; cols];
    for (_, r, c) in pairs {
        if row_match[r].is_none() && !col_used[c] {
            row_match[r] = Some(c);
            col_used[c] = true;
        }
    }
    row_match
}

/// Whether `mask` (8-bit) is non-zero at `p` (false outside).
fn mask_at(mask: &Mat, p: Point2f) -> Result<bool> {
    let (x, y) = (p.x.round() as i32, p.y.round() as i32);
    if x < 0 || y < 0 || x >= mask.cols() || y >= mask.rows() {
        return Ok(false);
    }
    Ok(*mask.at_2d::<u8>(y, x)? != 0)
}

/// Median of `values` (mean of the two middle ones for an even count); 0 when empty.
fn median(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f32::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

/// Greedy assignment on an IoU matrix (rows: tracks, columns: detections): highest IoU first,
/// ties by row then column; pairs under `min_iou` are never matched.
pub fn assign_greedy(iou: &[Vec<f32>], min_iou: f32) -> Vec<Option<usize>> {
    let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
    for (r, row) in iou.iter().enumerate() {
        for (c, &v) in row.iter().enumerate() {
            if v >= min_iou && v > 0.0 {
                pairs.push((v, r, c));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let cols = iou.first().map_or(0, Vec::len);
    let mut row_match = vec![None; iou.len()];
    let mut col_used = vec![false; cols];
    for (_, r, c) in pairs {
        if row_match[r].is_none() && !col_used[c] {
            row_match[r] = Some(c);
            col_used[c] = true;
        }
    }
    row_match
}

/// Optimal assignment on an IoU matrix (rows: tracks, columns: detections): among assignments
/// with the most pairs of IoU ≥ `min_iou` (and > 0), the one of least total 1 − IoU. Rows
/// without an allowed partner get `None`.
pub fn assign_hungarian(iou: &[Vec<f32>], min_iou: f32) -> Vec<Option<usize>> {
    let cols = iou.first().map_or(0, Vec::len);
    assign_min_cost(iou.len(), cols, |r, c| {
        let v = iou[r][c];
        (v >= min_iou && v > 0.0).then(|| 1.0 - f64::from(v))
    })
}

/// Optimal assignment with forbidden pairs: `cost(r, c)` is `None` for a pair that may not be
/// matched. Among assignments with the most allowed pairs, the one of least total cost; rows
/// without an allowed partner get `None`.
pub fn assign_min_cost(
    rows: usize,
    cols: usize,
    cost: impl Fn(usize, usize) -> Option<f64>,
) -> Vec<Option<usize>> {
    let mut row_match = vec![None; rows];
    for (r, c) in crosswatch_assign::min_cost_assignment(rows, cols, cost) {
        row_match[r] = Some(c);
    }
    row_match
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hungarian_beats_greedy_where_greedy_is_wrong() {
        // Greedy takes (0, 0) at 0.8 and leaves row 1 with nothing allowed.
        let iou = vec![vec![0.8, 0.7], vec![0.75, 0.0]];
        assert_eq!(assign_greedy(&iou, 0.3), vec![Some(0), None]);
        assert_eq!(assign_hungarian(&iou, 0.3), vec![Some(1), Some(0)]);
    }

    #[test]
    fn hungarian_leaves_unmatched_rows_and_columns() {
        let iou = vec![
            vec![0.1, 0.0, 0.9],
            vec![0.0, 0.0, 0.0],
            vec![0.6, 0.0, 0.5],
        ];
        assert_eq!(assign_hungarian(&iou, 0.3), vec![Some(2), None, Some(0)]);
        // More rows than columns.
        let iou = vec![vec![0.9], vec![0.95], vec![0.2]];
        assert_eq!(assign_hungarian(&iou, 0.3), vec![None, Some(0), None]);
        assert_eq!(assign_hungarian(&[], 0.3), Vec::<Option<usize>>::new());
    }

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(&mut []), 0.0);
    }
}
