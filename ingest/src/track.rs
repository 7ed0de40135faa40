//! Per-camera tracking (thesis Algorithm 1): detections every k frames, feature points tracked
//! by pyramidal Lucas–Kanade in between, template re-detection of lost objects.
//!
//! [`Tracker::step`] runs once per frame, in order:
//!
//! 1. **Propagate** (every frame after the first): each track's feature points are tracked from
//!    the previous to the current gray frame with `calcOpticalFlowPyrLK`, then tracked back; a
//!    point survives when both directions succeed and its back-tracked position is within
//!    `fb_max_error_px` (1 px) of where it started (forward–backward check, Kalal et al. 2010).
//!    The box moves by the **median** displacement of the surviving points and **keeps its
//!    size**: the thesis takes the bounding box of the tracked points, but points picked inside
//!    a box never reach its edges and are lost at the edges first, so that box shrinks frame
//!    after frame; the median is also robust to the few points that lie on the background.
//!    With fewer than `min_points` survivors the box stays where it was.
//! 2. **Associate** (detection frames, when the caller passes detections): the cost of a pair is
//!    1 − IoU(track box, detection box); pairs under `match_iou` are not allowed. The
//!    assignment is the Hungarian algorithm (minimum total cost among assignments with the most
//!    allowed pairs; exact, O(n³), n ≈ tens here) or, as an option, greedy best-IoU-first.
//!    A matched track takes the detection's (refined) box, counts a hit, votes for its class,
//!    re-picks its feature points and its template. An unmatched detection starts a new track.
//! 3. **Miss handling**: an unmatched track counts a miss. A tentative track (fewer than
//!    `min_hits` hits) that misses is dropped. A confirmed track touching the frame edge
//!    (within `edge_margin_px`) that misses has left the scene and ends. Otherwise it is
//!    re-detected by template matching (`matchTemplate`, `TM_CCOEFF_NORMED`) of its last
//!    detected appearance in a window `redetect_search_margin` × its size around its box;
//!    at a peak ≥ `redetect_min_score` (0.6: normalised correlation of a gray patch; a
//!    person against the background scores ≈ 0.2–0.5, the same person a few frames later
//!    ≈ 0.7–0.95) the box moves there and its points are re-picked. Re-detection repositions
//!    but does not reset the miss count: a track ends after `max_missed` consecutive detection
//!    frames without a detection, so a template stuck on the background cannot keep it alive.
//!
//! **Reporting**: tentative tracks are not reported; a track gets its public id (1, 2, …, in
//! order of confirmation) when its `min_hits`-th detection confirms it, and is reported from
//! that frame on. A confirmed track is reported while it has at most `report_missed`
//! consecutive misses. The class of a track is the majority over its detections' classes (ties
//! go to the class first in [`RoadUserClass::ALL`]).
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

/// Where a track point's box comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointSource {
    /// A (refined) detection matched the track in this frame.
    Cnn,
    /// Propagated by Lucas–Kanade feature tracking.
    Klt,
    /// Re-detected by template matching after a missed detection.
    Redetect,
}

impl PointSource {
    /// The name used in the log.
    pub fn as_str(self) -> &'static str {
        match self {
            PointSource::Cnn => "cnn",
            PointSource::Klt => "klt",
            PointSource::Redetect => "redetect",
        }
    }
}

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
    /// Pick corners on the foreground mask when one is given.
    pub use_foreground_mask: bool,
    /// Lucas–Kanade: side of the search window, pixels.
    pub lk_window_px: i32,
    /// Lucas–Kanade: pyramid levels above the base.
    pub lk_max_level: i32,
    /// Forward–backward check: largest distance of a back-tracked point from its start, px.
    pub fb_max_error_px: f32,
    /// Fewest surviving points that move a box.
    pub min_points: usize,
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
            match_iou: 0.3,
            min_hits: 2,
            max_missed: 3,
            report_missed: 1,
            max_corners: 40,
            corner_quality: 0.01,
            corner_min_distance_px: 3.0,
            corner_box_shrink: 0.1,
            use_foreground_mask: true,
            lk_window_px: 15,
            lk_max_level: 3,
            fb_max_error_px: 1.0,
            min_points: 3,
            redetect: true,
            redetect_min_score: 0.6,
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
    votes: [u32; 4],
    points: Vec<Point2f>,
    /// Gray patch of the last detected box.
    template: Mat,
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
    prev_gray: Mat,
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
            prev_gray: Mat::default(),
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

    /// Processes the next frame, `gray` (8-bit, one channel, the size of the first). Pass
    /// `detections` on detection frames (possibly empty), `None` in between; `foreground` is an
    /// optional 8-bit mask of the same size (non-zero = foreground) for picking feature points.
    /// Returns the reported track points of this frame, in order of track creation.
    pub fn step(
        &mut self,
        gray: &Mat,
        detections: Option<&[Detection]>,
        foreground: Option<&Mat>,
    ) -> Result<Vec<TrackPoint>> {
        if gray.typ() != core::CV_8UC1 {
            return Err(IngestError::InvalidFrame(format!(
                "tracker needs an 8-bit gray frame (CV_8UC1), got OpenCV type {}",
                gray.typ()
            )));
        }
        let size = gray.size()?;
        if !self.prev_gray.empty() && size != self.frame_size {
            return Err(IngestError::InvalidFrame(format!(
                "frame is {}×{} px, the tracker started at {}×{} px",
                size.width, size.height, self.frame_size.width, self.frame_size.height
            )));
        }
        self.frame_size = size;
        let foreground = foreground.filter(|m| {
            self.params.use_foreground_mask
                && m.size().is_ok_and(|s| s == size)
                && m.typ() == core::CV_8UC1
        });

        if !self.prev_gray.empty() {
            self.propagate(gray)?;
        }
        for track in &mut self.tracks {
            track.source = PointSource::Klt;
        }
        if let Some(detections) = detections {
            self.associate(gray, detections, foreground)?;
        }
        gray.copy_to(&mut self.prev_gray)?;

        let (fw, fh) = (size.width as f32, size.height as f32);
        let mut out = Vec::new();
        for track in &self.tracks {
            let Some(id) = track.id else { continue };
            if track.missed > self.params.report_missed {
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

    /// Moves every track by the median displacement of its LK-tracked points.
    fn propagate(&mut self, gray: &Mat) -> Result<()> {
        let mut prev_pts: Vector<Point2f> = Vector::new();
        for track in &self.tracks {
            for p in &track.points {
                prev_pts.push(*p);
            }
        }
        if prev_pts.is_empty() {
            return Ok(());
        }
        let criteria = TermCriteria {
            typ: core::TermCriteria_COUNT + core::TermCriteria_EPS,
            max_count: 30,
            epsilon: 0.01,
        };
        let window = Size::new(self.params.lk_window_px, self.params.lk_window_px);
        let lk = |from: &Mat,
                  to: &Mat,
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
        let (forward, status_f) = lk(&self.prev_gray, gray, &prev_pts)?;
        let (backward, status_b) = lk(gray, &self.prev_gray, &forward)?;

        let max_err = self.params.fb_max_error_px;
        let mut at = 0;
        for track in &mut self.tracks {
            let n = track.points.len();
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
            if survivors.len() >= self.params.min_points {
                track.ltwh[0] += median(&mut dx);
                track.ltwh[1] += median(&mut dy);
            }
            track.points = survivors;
        }
        Ok(())
    }

    fn associate(
        &mut self,
        gray: &Mat,
        detections: &[Detection],
        foreground: Option<&Mat>,
    ) -> Result<()> {
        let iou: Vec<Vec<f32>> = self
            .tracks
            .iter()
            .map(|t| {
                detections
                    .iter()
                    .map(|d| iou_ltwh(t.ltwh, det_ltwh(d)))
                    .collect()
            })
            .collect();
        let assignment = match self.params.association {
            Association::Hungarian => assign_hungarian(&iou, self.params.match_iou),
            Association::Greedy => assign_greedy(&iou, self.params.match_iou),
        };
        let mut detection_used = vec![false; detections.len()];
        let mut keep = vec![true; self.tracks.len()];
        for (t, matched) in assignment.iter().enumerate() {
            match *matched {
                Some(d) => {
                    detection_used[d] = true;
                    let det = &detections[d];
                    let track = &mut self.tracks[t];
                    track.ltwh = det_ltwh(det);
                    track.hits += 1;
                    track.missed = 0;
                    track.votes[class_index(det.class)] += 1;
                    track.source = PointSource::Cnn;
                    if track.id.is_none() && track.hits >= self.params.min_hits {
                        track.id = Some(self.next_id);
                        self.next_id += 1;
                    }
                    let ltwh = track.ltwh;
                    let (points, template) = self.features(gray, ltwh, foreground)?;
                    let track = &mut self.tracks[t];
                    track.points = points;
                    track.template = template;
                }
                None => {
                    let at_edge = self.at_edge(self.tracks[t].ltwh);
                    let track = &mut self.tracks[t];
                    track.missed += 1;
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
            let mut track = Track {
                id: None,
                ltwh,
                hits: 1,
                missed: 0,
                votes,
                points,
                template,
                source: PointSource::Cnn,
            };
            if self.params.min_hits <= 1 {
                track.id = Some(self.next_id);
                self.next_id += 1;
            }
            self.tracks.push(track);
        }
        Ok(())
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
        (right - left >= 2 && bottom - top >= 2).then(|| Rect::new(left, top, right - left, bottom - top))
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
        let shrink = (ltwh[2] * self.params.corner_box_shrink).round() as i32;
        let inner = Rect::new(
            full.x + shrink,
            full.y,
            (full.width - 2 * shrink).max(2),
            full.height,
        );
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
        if let Some(fg) = foreground {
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
        let window = [l - m * w, top - m * h, w * (1.0 + 2.0 * m), h * (1.0 + 2.0 * m)];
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
        Ok(())
    }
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
    let rows = iou.len();
    let cols = iou.first().map_or(0, Vec::len);
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    // A forbidden pair costs more than any assignment of allowed ones.
    let forbidden = 1.0 + rows.max(cols) as f64;
    let allowed = |r: usize, c: usize| iou[r][c] >= min_iou && iou[r][c] > 0.0;
    let cost = |r: usize, c: usize| {
        if allowed(r, c) {
            1.0 - f64::from(iou[r][c])
        } else {
            forbidden
        }
    };
    let mut row_match = vec![None; rows];
    if rows <= cols {
        for (r, c) in hungarian(rows, cols, cost).into_iter().enumerate() {
            row_match[r] = Some(c);
        }
    } else {
        for (c, r) in hungarian(cols, rows, |a, b| cost(b, a)).into_iter().enumerate() {
            row_match[r] = Some(c);
        }
    }
    for (r, m) in row_match.iter_mut().enumerate() {
        if let Some(c) = *m
            && !allowed(r, c)
        {
            *m = None;
        }
    }
    row_match
}

/// Minimum-cost assignment of `n` rows to distinct columns among `m ≥ n` (Kuhn–Munkres with
/// potentials, O(n²·m)); returns the column of each row.
fn hungarian(n: usize, m: usize, cost: impl Fn(usize, usize) -> f64) -> Vec<usize> {
    // 1-based arrays; p[j] = row assigned to column j (0 = none).
    let mut u = vec![0.0_f64; n + 1];
    let mut v = vec![0.0_f64; m + 1];
    let mut p = vec![0_usize; m + 1];
    let mut way = vec![0_usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=m {
                if !used[j] {
                    let cur = cost(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut row_col = vec![0; n];
    for j in 1..=m {
        if p[j] != 0 {
            row_col[p[j] - 1] = j - 1;
        }
    }
    row_col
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
        let iou = vec![vec![0.1, 0.0, 0.9], vec![0.0, 0.0, 0.0], vec![0.6, 0.0, 0.5]];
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
