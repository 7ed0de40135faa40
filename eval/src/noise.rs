//! A model of what one camera's pipeline reports for the road users in its view, measured
//! on real footage ([`BoxNoise::measure`]: ground-truth boxes against the track points
//! `crosswatch ingest` logs), and applied to boxes projected from ground-truth
//! trajectories ([`BoxNoise::observe`]) so that a multi-view bench sees realistic input.
//!
//! What is measured is the per-camera output fusion receives (detector, background
//! refinement and image tracker together), per ground-truth box and frame:
//! - misses, by the box's visibility (the share of it inside the image and not hidden by
//!   a nearer box);
//! - box error of matched boxes: the centre's and bottom's offsets and the log ratios of
//!   width and height, each relative to the true box's height (mean and spread);
//! - merged neighbours: one reported box over two overlapping true ones;
//! - false positives: reported boxes that match nothing, as tracks (how many start per
//!   frame, how many frames they last);
//! - identity changes: how often a matched person's track id changes between consecutive
//!   matched frames.

use crosswatch_assign::min_cost_assignment;
use rand::Rng;
use serde::Serialize;

use crate::mot::{MotBox, iou};

/// Visibility bins of [`BoxNoise::miss_rate_by_visibility`]: upper edges.
pub const VISIBILITY_BINS: [f64; 4] = [0.25, 0.5, 0.75, 1.0];

/// IoU at or above which a reported box matches a true one.
const MATCH_IOU: f64 = 0.5;
/// IoU at or above which two true boxes are neighbours that can be merged.
const NEIGHBOUR_IOU: f64 = 0.1;
/// Samples per side of the grid that estimates a box's hidden share.
const VISIBILITY_GRID: usize = 8;

/// The measured per-camera noise (see the module documentation). Relative quantities are
/// fractions of the true box's height.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoxNoise {
    /// Probability that a true box is not reported, per visibility bin
    /// ([`VISIBILITY_BINS`]).
    pub miss_rate_by_visibility: [f64; 4],
    /// True boxes measured per visibility bin.
    pub boxes_by_visibility: [u64; 4],
    /// Mean and standard deviation of the horizontal centre offset / height.
    pub centre_offset: [f64; 2],
    /// Mean and standard deviation of the bottom edge offset / height (positive: lower).
    pub bottom_offset: [f64; 2],
    /// Mean and standard deviation of ln(reported height / true height).
    pub log_height_ratio: [f64; 2],
    /// Mean and standard deviation of ln(reported width / true width).
    pub log_width_ratio: [f64; 2],
    /// Probability that a pair of neighbouring true boxes (IoU ≥ 0.1, both unmatched
    /// otherwise) is reported as one box over both.
    pub merge_rate: f64,
    /// False-positive tracks starting per frame.
    pub false_tracks_per_frame: f64,
    /// Mean length of a false-positive track, frames.
    pub false_track_frames: f64,
    /// Mean height of false-positive boxes / the mean true box height.
    pub false_box_height_ratio: f64,
    /// Probability that a matched person's track id differs from the one it had at its
    /// previous matched frame.
    pub id_change_rate: f64,
    /// Frames measured.
    pub frames: u64,
}

/// A true box of one road user in one camera, for [`BoxNoise::observe`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueBox {
    /// The road user's id.
    pub id: i64,
    /// The unclipped box, pixels: left, top, width, height.
    pub ltwh_px: [f64; 4],
    /// Distance from the camera, metres (nearer boxes hide farther ones).
    pub depth_m: f64,
}

/// A reported box: the true road user's id (`None` for a false positive) and the box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportedBox {
    pub truth: Option<i64>,
    pub ltwh_px: [f64; 4],
}

impl BoxNoise {
    /// The same noise for a camera run at `fps` instead of the `measured_fps` it was
    /// measured at: the per-frame rates of events in time (false-track starts, identity
    /// changes) scale by `measured_fps / fps` and a false track's length in frames by the
    /// inverse; per-box quantities (misses, box error, merges) stay.
    pub fn at_frame_rate(&self, measured_fps: f64, fps: f64) -> BoxNoise {
        let ratio = measured_fps / fps;
        BoxNoise {
            false_tracks_per_frame: self.false_tracks_per_frame * ratio,
            false_track_frames: (self.false_track_frames / ratio).max(1.0),
            id_change_rate: (self.id_change_rate * ratio).min(1.0),
            ..self.clone()
        }
    }

    /// Measures the noise of reported boxes `reported` (track ids as `id`) against true
    /// boxes `truth` in images of `image_size_px`. Frames are MOT frame numbers; a true
    /// box's depth order is its bottom edge (lower is nearer, as for a camera above the
    /// ground).
    pub fn measure(truth: &[MotBox], reported: &[MotBox], image_size_px: [f64; 2]) -> BoxNoise {
        let mut frames: Vec<u32> = truth.iter().chain(reported).map(|b| b.frame).collect();
        frames.sort_unstable();
        frames.dedup();
        let mut misses = [0u64; 4];
        let mut totals = [0u64; 4];
        let (mut centre, mut bottom, mut height, mut width) = (
            Moments::default(),
            Moments::default(),
            Moments::default(),
            Moments::default(),
        );
        let (mut neighbour_pairs, mut merged_pairs) = (0u64, 0u64);
        let mut false_boxes = 0u64;
        let mut false_heights = Moments::default();
        let mut true_heights = Moments::default();
        let mut false_track_ids = std::collections::BTreeSet::new();
        let mut last_track_of: std::collections::HashMap<i64, i64> = Default::default();
        let (mut id_pairs, mut id_changes) = (0u64, 0u64);
        let by_frame = |boxes: &[MotBox], frame: u32| -> Vec<MotBox> {
            boxes.iter().filter(|b| b.frame == frame).copied().collect()
        };
        for &frame in &frames {
            let t = by_frame(truth, frame);
            let r = by_frame(reported, frame);
            let ltwh: Vec<[f64; 4]> = t.iter().map(ltwh_of).collect();
            let depths: Vec<f64> = t.iter().map(|b| -(b.top_px + b.height_px)).collect();
            let visibility: Vec<f64> = (0..t.len())
                .map(|i| visible_share(i, &ltwh, &depths, image_size_px))
                .collect();
            let pairs = min_cost_assignment(t.len(), r.len(), |i, j| {
                let overlap = iou(&t[i], &r[j]);
                (overlap >= MATCH_IOU).then_some(1.0 - overlap)
            });
            let mut match_of_truth = vec![None; t.len()];
            let mut matched_report = vec![false; r.len()];
            for (i, j) in pairs {
                match_of_truth[i] = Some(j);
                matched_report[j] = true;
            }
            // Merged neighbours: a report over the union of two overlapping true boxes, of
            // which one is otherwise unmatched (the report fits the union better than the
            // box it may have matched).
            let mut merged_truth = vec![false; t.len()];
            for i in 0..t.len() {
                for k in i + 1..t.len() {
                    if iou(&t[i], &t[k]) < NEIGHBOUR_IOU {
                        continue;
                    }
                    neighbour_pairs += 1;
                    let (lone, other) = match (match_of_truth[i], match_of_truth[k]) {
                        (_, None) => (k, i),
                        (None, _) => (i, k),
                        _ => continue,
                    };
                    if merged_truth[lone] || merged_truth[other] {
                        continue;
                    }
                    let union = union_of(ltwh[i], ltwh[k]);
                    let fits = |j: usize| {
                        let to_union = iou_ltwh(union, ltwh_of(&r[j]));
                        to_union >= MATCH_IOU
                            && (match_of_truth[other] != Some(j)
                                || to_union > iou(&t[other], &r[j]))
                    };
                    let candidate = match match_of_truth[other] {
                        Some(j) if fits(j) => Some(j),
                        _ => (0..r.len()).find(|&j| !matched_report[j] && fits(j)),
                    };
                    if let Some(j) = candidate {
                        matched_report[j] = true;
                        merged_truth[lone] = true;
                        merged_truth[other] = true;
                        merged_pairs += 1;
                    }
                }
            }
            for i in 0..t.len() {
                let bin = visibility_bin(visibility[i]);
                true_heights.add(t[i].height_px);
                if merged_truth[i] {
                    continue;
                }
                totals[bin] += 1;
                let Some(j) = match_of_truth[i] else {
                    misses[bin] += 1;
                    continue;
                };
                let (a, b) = (&t[i], &r[j]);
                let h = a.height_px.max(1.0);
                centre.add(((b.left_px + 0.5 * b.width_px) - (a.left_px + 0.5 * a.width_px)) / h);
                bottom.add(((b.top_px + b.height_px) - (a.top_px + a.height_px)) / h);
                height.add((b.height_px.max(1.0) / h).ln());
                width.add((b.width_px.max(1.0) / a.width_px.max(1.0)).ln());
                if let Some(previous) = last_track_of.insert(a.id, b.id) {
                    id_pairs += 1;
                    if previous != b.id {
                        id_changes += 1;
                    }
                }
            }
            for (j, b) in r.iter().enumerate() {
                if !matched_report[j] {
                    false_boxes += 1;
                    false_heights.add(b.height_px);
                    false_track_ids.insert(b.id);
                }
            }
        }
        let rate = |n: u64, d: u64| if d == 0 { 0.0 } else { n as f64 / d as f64 };
        let false_tracks = false_track_ids.len() as u64;
        BoxNoise {
            miss_rate_by_visibility: std::array::from_fn(|b| rate(misses[b], totals[b])),
            boxes_by_visibility: totals,
            centre_offset: centre.mean_std(),
            bottom_offset: bottom.mean_std(),
            log_height_ratio: height.mean_std(),
            log_width_ratio: width.mean_std(),
            merge_rate: rate(merged_pairs, neighbour_pairs),
            false_tracks_per_frame: rate(false_tracks, frames.len() as u64),
            false_track_frames: rate(false_boxes, false_tracks),
            false_box_height_ratio: if true_heights.n > 0 && false_heights.n > 0 {
                false_heights.mean_std()[0] / true_heights.mean_std()[0]
            } else {
                1.0
            },
            id_change_rate: rate(id_changes, id_pairs),
            frames: frames.len() as u64,
        }
    }

    /// One camera's reported boxes for one frame: `truth` (projected, unclipped) through
    /// the model. Boxes are clipped to the image; merged neighbours become one box of the
    /// nearer one's id; misses follow the visibility; offsets are drawn from the measured
    /// moments. False positives and identities are the [`CameraNoiseState`]'s.
    pub fn observe(
        &self,
        truth: &[TrueBox],
        image_size_px: [f64; 2],
        rng: &mut impl Rng,
    ) -> Vec<ReportedBox> {
        let ltwh: Vec<[f64; 4]> = truth.iter().map(|b| b.ltwh_px).collect();
        let depths: Vec<f64> = truth.iter().map(|b| b.depth_m).collect();
        let visibility: Vec<f64> = (0..truth.len())
            .map(|i| visible_share(i, &ltwh, &depths, image_size_px))
            .collect();
        let mut merged_into: Vec<Option<usize>> = vec![None; truth.len()];
        let mut boxes: Vec<(usize, [f64; 4])> = Vec::new();
        let mut order: Vec<usize> = (0..truth.len()).collect();
        order.sort_by(|&a, &b| depths[a].total_cmp(&depths[b]));
        for (n, &i) in order.iter().enumerate() {
            if merged_into[i].is_some() || visibility[i] <= 0.0 {
                continue;
            }
            let mut ltwh_i = ltwh[i];
            for &k in &order[n + 1..] {
                if merged_into[k].is_none()
                    && visibility[k] > 0.0
                    && iou_ltwh(ltwh[i], ltwh[k]) >= NEIGHBOUR_IOU
                    && rng.random::<f64>() < self.merge_rate
                {
                    merged_into[k] = Some(i);
                    ltwh_i = union_of(ltwh_i, ltwh[k]);
                }
            }
            boxes.push((i, ltwh_i));
        }
        let mut out = Vec::new();
        for (i, [left, top, w, h]) in boxes {
            let merged = merged_into.contains(&Some(i));
            if !merged
                && rng.random::<f64>() < self.miss_rate_by_visibility[visibility_bin(visibility[i])]
            {
                continue;
            }
            let scale = h.max(1.0);
            let centre = left + 0.5 * w + scale * normal(rng, self.centre_offset);
            let bottom = top + h + scale * normal(rng, self.bottom_offset);
            let height = h * normal(rng, self.log_height_ratio).exp();
            let width = w * normal(rng, self.log_width_ratio).exp();
            let reported = clip(
                [centre - 0.5 * width, bottom - height, width, height],
                image_size_px,
            );
            if let Some(ltwh_px) = reported {
                out.push(ReportedBox {
                    truth: Some(truth[i].id),
                    ltwh_px,
                });
            }
        }
        out
    }
}

/// A camera's identities and false-positive tracks over frames: each true road user's
/// current track id (changed at the measured rate, which is measured between consecutive
/// matched frames and so covers re-identification after misses), and the live false
/// tracks.
#[derive(Debug, Default)]
pub struct CameraNoiseState {
    next_id: u64,
    track_of: std::collections::HashMap<i64, u64>,
    /// (track id, box, frames left).
    false_tracks: Vec<(u64, [f64; 4], u32)>,
}

impl CameraNoiseState {
    /// Track ids for one frame's reported boxes, and the false-positive boxes of this
    /// frame, as (track id, box). `false_box` draws a new false track's box (pixels), of
    /// [`BoxNoise::false_box_height_ratio`] times a true one's height where it stands;
    /// `None` when it cannot place one.
    pub fn track<R: Rng>(
        &mut self,
        noise: &BoxNoise,
        reported: &[ReportedBox],
        rng: &mut R,
        mut false_box: impl FnMut(&mut R) -> Option<[f64; 4]>,
    ) -> Vec<(u64, [f64; 4])> {
        let mut out = Vec::new();
        for r in reported {
            let Some(truth) = r.truth else { continue };
            let change = rng.random::<f64>() < noise.id_change_rate;
            let id = match self.track_of.get(&truth) {
                Some(&id) if !change => id,
                _ => {
                    self.next_id += 1;
                    self.track_of.insert(truth, self.next_id);
                    self.next_id
                }
            };
            out.push((id, r.ltwh_px));
        }
        self.false_tracks.retain_mut(|(_, _, left)| {
            *left = left.saturating_sub(1);
            *left > 0
        });
        let starts = poisson(rng, noise.false_tracks_per_frame);
        for _ in 0..starts {
            if let Some(b) = false_box(rng) {
                self.next_id += 1;
                let frames = geometric(rng, noise.false_track_frames);
                self.false_tracks.push((self.next_id, b, frames));
            }
        }
        for (id, b, _) in &self.false_tracks {
            out.push((*id, *b));
        }
        out
    }
}

/// The share of box `i` inside the image and not covered by a nearer box (smaller
/// depth), on a grid of samples.
fn visible_share(i: usize, ltwh: &[[f64; 4]], depths: &[f64], image_size_px: [f64; 2]) -> f64 {
    let [left, top, w, h] = ltwh[i];
    let mut visible = 0usize;
    for a in 0..VISIBILITY_GRID {
        for b in 0..VISIBILITY_GRID {
            let u = left + w * (a as f64 + 0.5) / VISIBILITY_GRID as f64;
            let v = top + h * (b as f64 + 0.5) / VISIBILITY_GRID as f64;
            if u < 0.0 || v < 0.0 || u >= image_size_px[0] || v >= image_size_px[1] {
                continue;
            }
            let hidden = (0..ltwh.len()).any(|k| {
                k != i && depths[k] < depths[i] && {
                    let [l, t, ww, hh] = ltwh[k];
                    u >= l && u < l + ww && v >= t && v < t + hh
                }
            });
            if !hidden {
                visible += 1;
            }
        }
    }
    visible as f64 / (VISIBILITY_GRID * VISIBILITY_GRID) as f64
}

fn visibility_bin(visibility: f64) -> usize {
    VISIBILITY_BINS
        .iter()
        .position(|&edge| visibility <= edge)
        .unwrap_or(VISIBILITY_BINS.len() - 1)
}

fn ltwh_of(b: &MotBox) -> [f64; 4] {
    [b.left_px, b.top_px, b.width_px, b.height_px]
}

fn union_of(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let (l, t) = (a[0].min(b[0]), a[1].min(b[1]));
    let (r, bottom) = (
        (a[0] + a[2]).max(b[0] + b[2]),
        (a[1] + a[3]).max(b[1] + b[3]),
    );
    [l, t, r - l, bottom - t]
}

fn iou_ltwh(a: [f64; 4], b: [f64; 4]) -> f64 {
    let boxed = |x: [f64; 4]| MotBox {
        frame: 0,
        id: 0,
        left_px: x[0],
        top_px: x[1],
        width_px: x[2],
        height_px: x[3],
        score: 1.0,
    };
    iou(&boxed(a), &boxed(b))
}

/// A box clipped to the image; `None` when less than 2 px of it remains on a side.
fn clip(ltwh: [f64; 4], image_size_px: [f64; 2]) -> Option<[f64; 4]> {
    let (l, t) = (ltwh[0].max(0.0), ltwh[1].max(0.0));
    let (r, b) = (
        (ltwh[0] + ltwh[2]).min(image_size_px[0]),
        (ltwh[1] + ltwh[3]).min(image_size_px[1]),
    );
    (r - l >= 2.0 && b - t >= 2.0).then_some([l, t, r - l, b - t])
}

/// A normal draw with `[mean, std]` (Box–Muller).
fn normal(rng: &mut impl Rng, [mean, std]: [f64; 2]) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    mean + std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A Poisson draw of mean `lambda` (Knuth; lambda is small here).
fn poisson(rng: &mut impl Rng, lambda: f64) -> u32 {
    if lambda <= 0.0 {
        return 0;
    }
    let limit = (-lambda).exp();
    let (mut k, mut p) = (0u32, 1.0);
    loop {
        p *= rng.random::<f64>();
        if p <= limit {
            return k;
        }
        k += 1;
    }
}

/// A geometric draw ≥ 1 of mean `mean`.
fn geometric(rng: &mut impl Rng, mean: f64) -> u32 {
    if mean <= 1.0 {
        return 1;
    }
    let p = 1.0 / mean;
    let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    1 + (u.ln() / (1.0 - p).ln()).floor() as u32
}

/// Running mean and variance.
#[derive(Debug, Default, Clone, Copy)]
struct Moments {
    n: u64,
    mean: f64,
    m2: f64,
}

impl Moments {
    fn add(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        self.n += 1;
        let delta = x - self.mean;
        self.mean += delta / self.n as f64;
        self.m2 += delta * (x - self.mean);
    }

    fn mean_std(&self) -> [f64; 2] {
        if self.n < 2 {
            return [self.mean, 0.0];
        }
        [self.mean, (self.m2 / (self.n - 1) as f64).sqrt()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn b(frame: u32, id: i64, l: f64, t: f64, w: f64, h: f64) -> MotBox {
        MotBox {
            frame,
            id,
            left_px: l,
            top_px: t,
            width_px: w,
            height_px: h,
            score: 1.0,
        }
    }

    #[test]
    fn measuring_perfect_reports_finds_no_noise_and_a_false_track() {
        let truth = [
            b(1, 1, 10.0, 10.0, 20.0, 50.0),
            b(2, 1, 12.0, 10.0, 20.0, 50.0),
        ];
        let mut reported = vec![
            b(1, 7, 10.0, 10.0, 20.0, 50.0),
            b(2, 7, 12.0, 10.0, 20.0, 50.0),
        ];
        reported.push(b(2, 9, 300.0, 10.0, 20.0, 40.0));
        let noise = BoxNoise::measure(&truth, &reported, [640.0, 480.0]);
        assert_eq!(noise.miss_rate_by_visibility, [0.0; 4]);
        assert_eq!(noise.boxes_by_visibility, [0, 0, 0, 2]);
        assert_eq!(noise.centre_offset, [0.0, 0.0]);
        assert_eq!(noise.id_change_rate, 0.0);
        assert_eq!(noise.false_tracks_per_frame, 0.5);
        assert_eq!(noise.false_track_frames, 1.0);
        assert!((noise.false_box_height_ratio - 0.8).abs() < 1e-12);
    }

    #[test]
    fn a_hidden_box_is_binned_by_its_visibility_and_a_merge_is_found() {
        // Box 2 stands behind box 1 (higher bottom edge), half covered.
        let truth = [
            b(1, 1, 100.0, 100.0, 40.0, 100.0),
            b(1, 2, 120.0, 90.0, 40.0, 100.0),
        ];
        // Reported as one box over both: a merge (neither is counted as a miss).
        let reported = [b(1, 5, 100.0, 90.0, 60.0, 110.0)];
        let noise = BoxNoise::measure(&truth, &reported, [640.0, 480.0]);
        assert_eq!(noise.merge_rate, 1.0, "{noise:?}");
        assert_eq!(noise.false_tracks_per_frame, 0.0, "{noise:?}");
        assert_eq!(noise.boxes_by_visibility, [0; 4], "{noise:?}");
        // Only the front box reported: box 2, 45 % hidden (visibility 0.55), is a miss
        // in the 0.5–0.75 bin; box 1 is seen whole.
        let reported = [b(1, 5, 100.0, 100.0, 40.0, 100.0)];
        let noise = BoxNoise::measure(&truth, &reported, [640.0, 480.0]);
        assert_eq!(noise.merge_rate, 0.0, "{noise:?}");
        assert_eq!(noise.boxes_by_visibility, [0, 0, 1, 1], "{noise:?}");
        assert_eq!(
            noise.miss_rate_by_visibility,
            [0.0, 0.0, 1.0, 0.0],
            "{noise:?}"
        );
    }

    #[test]
    fn observing_follows_the_miss_rate_and_clips_to_the_image() {
        let noise = BoxNoise {
            miss_rate_by_visibility: [1.0, 1.0, 1.0, 0.25],
            boxes_by_visibility: [0; 4],
            centre_offset: [0.0, 0.0],
            bottom_offset: [0.0, 0.0],
            log_height_ratio: [0.0, 0.0],
            log_width_ratio: [0.0, 0.0],
            merge_rate: 0.0,
            false_tracks_per_frame: 0.0,
            false_track_frames: 1.0,
            false_box_height_ratio: 1.0,
            id_change_rate: 0.0,
            frames: 0,
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let truth = [TrueBox {
            id: 3,
            ltwh_px: [600.0, 100.0, 80.0, 200.0],
            depth_m: 10.0,
        }];
        let mut seen = 0;
        for _ in 0..4000 {
            for r in noise.observe(&truth, [640.0, 480.0], &mut rng) {
                assert_eq!(r.truth, Some(3));
                assert_eq!(r.ltwh_px, [600.0, 100.0, 40.0, 200.0]);
                seen += 1;
            }
        }
        // Half the box is outside the image: visibility 0.5, always missed.
        assert_eq!(seen, 0);
        let inside = [TrueBox {
            ltwh_px: [100.0, 100.0, 80.0, 200.0],
            ..truth[0]
        }];
        let seen = (0..4000)
            .map(|_| noise.observe(&inside, [640.0, 480.0], &mut rng).len())
            .sum::<usize>();
        assert!(
            (2850..3150).contains(&seen),
            "{seen} of 4000 seen (expected 3000)"
        );
    }
}
