//! One road user must not become two fused objects ([`merge_duplicate_tracks`]).
//!
//! Per-frame fusion splits a road user's views into two fused points when the views
//! disagree on the ground by more than its gates: real calibrations are off by a few
//! pixels, which is metres at the far side of a site. Each split point then grows its own
//! ground track, and the two tracks run side by side for as long as the views disagree.
//! Two such tracks are recognised over their whole shared time, not frame by frame:
//! - they stay close: their mean distance over the frames both were observed is within
//!   the class's duplicate gate, and their largest within twice that;
//! - **no camera sees both at once**: at (almost) no shared frame does one camera
//!   contribute to both (at most one frame in ten, for a box fusion gave to the wrong
//!   point). Two people walking side by side are two boxes in every camera that sees them
//!   both; a split road user is one box per camera, given to one track or the other.
//!
//! Such tracks are merged (closest pairs first, re-checking the camera rule against the
//! whole merged group), into the lowest fused id: at each time, the position is the mean
//! of the members' observed points weighted by their camera counts (of their predictions
//! when none was observed).

use std::collections::{BTreeMap, HashMap};

use crate::params::class_index;
use crate::tracker::TrackerParams;
use crate::{FusedTrackPoint, camera_bits};

/// Share of shared frames at which one camera may see both tracks of a pair that is still
/// one road user: a camera's box given to the wrong fused point (a neighbour's) now and
/// then must not keep a split road user in two.
const MAX_CONFLICT_SHARE: f64 = 0.1;

/// Time key of a point: microseconds (the tracker reports every track at the same frame
/// times, so equal times are equal keys).
fn time_key(t_s: f64) -> i64 {
    (t_s * 1e6).round() as i64
}

/// One track's points by time: (index in the slice, cameras, observed).
type TrackTimes = BTreeMap<i64, (usize, u128, bool)>;

/// Evidence that two tracks are one road user, over the times both were observed.
struct PairEvidence {
    mean_distance_m: f64,
    max_distance_m: f64,
    both_observed: usize,
    /// Shared observed frames at which one camera saw both.
    camera_conflicts: usize,
}

fn evidence(points: &[FusedTrackPoint], a: &TrackTimes, b: &TrackTimes) -> PairEvidence {
    let (small, large) = if a.len() <= b.len() { (a, b) } else { (b, a) };
    let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0usize);
    let mut conflicts = 0usize;
    for (t, &(i, bits_i, observed_i)) in small {
        let Some(&(j, bits_j, observed_j)) = large.get(t) else {
            continue;
        };
        if !(observed_i && observed_j) {
            continue;
        }
        if bits_i & bits_j != 0 {
            conflicts += 1;
            continue;
        }
        let d = (points[i].x_m - points[j].x_m).hypot(points[i].y_m - points[j].y_m);
        sum += d;
        max = max.max(d);
        n += 1;
    }
    PairEvidence {
        mean_distance_m: if n > 0 { sum / n as f64 } else { f64::INFINITY },
        max_distance_m: max,
        both_observed: n,
        camera_conflicts: conflicts,
    }
}

/// Merges the fused tracks in `points` (a [`crate::GroundTracker`]'s output, smoothed or
/// not) that are one road user seen as two (see the module documentation), gated by
/// [`TrackerParams::duplicate_gate_m`] and [`TrackerParams::duplicate_min_frames`].
/// Returns how many tracks were merged into others.
pub fn merge_duplicate_tracks(points: &mut Vec<FusedTrackPoint>, params: &TrackerParams) -> usize {
    let mut tracks: BTreeMap<u64, TrackTimes> = BTreeMap::new();
    for (i, p) in points.iter().enumerate() {
        tracks
            .entry(p.fused_id)
            .or_default()
            .insert(time_key(p.t_s), (i, camera_bits(&p.members), !p.predicted));
    }
    let ids: Vec<u64> = tracks.keys().copied().collect();
    let span = |id: &u64| {
        let times = &tracks[id];
        (
            *times.keys().next().unwrap_or(&0),
            *times.keys().next_back().unwrap_or(&0),
        )
    };
    // The class of a track: of its first point (the tracker reports one class per track).
    let class_of = |id: &u64| points[tracks[id].values().next().map_or(0, |v| v.0)].class;
    // Candidate pairs: tracks whose times overlap, in start order.
    let mut by_start: Vec<(i64, i64, u64)> = ids
        .iter()
        .map(|id| {
            let (first, last) = span(id);
            (first, last, *id)
        })
        .collect();
    by_start.sort_unstable();
    let mut candidates: Vec<(f64, u64, u64)> = Vec::new();
    for (k, &(_, last_a, a)) in by_start.iter().enumerate() {
        for &(first_b, _, b) in &by_start[k + 1..] {
            if first_b > last_a {
                break;
            }
            let gate_m = params.duplicate_gate_m[class_index(class_of(&a))]
                .max(params.duplicate_gate_m[class_index(class_of(&b))]);
            let e = evidence(points, &tracks[&a], &tracks[&b]);
            let shared = e.both_observed + e.camera_conflicts;
            if e.camera_conflicts as f64 <= MAX_CONFLICT_SHARE * shared as f64
                && e.both_observed >= params.duplicate_min_frames as usize
                && e.mean_distance_m <= gate_m
                && e.max_distance_m <= 2.0 * gate_m
            {
                candidates.push((e.mean_distance_m, a.min(b), a.max(b)));
            }
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    // Greedy union, closest first; a group keeps the cameras it holds at each time.
    let mut group_of: HashMap<u64, u64> = ids.iter().map(|&id| (id, id)).collect();
    let mut cameras_of: HashMap<u64, BTreeMap<i64, u128>> = ids
        .iter()
        .map(|id| {
            let times = tracks[id]
                .iter()
                .filter(|(_, v)| v.2)
                .map(|(t, v)| (*t, v.1))
                .collect();
            (*id, times)
        })
        .collect();
    let mut merged = 0;
    for (_, a, b) in candidates {
        let (ga, gb) = (group_of[&a], group_of[&b]);
        if ga == gb {
            continue;
        }
        let (keep, gone) = (ga.min(gb), ga.max(gb));
        let conflict = {
            let (x, y) = (&cameras_of[&keep], &cameras_of[&gone]);
            let (mut shared, mut conflicts) = (0usize, 0usize);
            for (t, bits) in y {
                if let Some(other) = x.get(t) {
                    shared += 1;
                    conflicts += usize::from(other & bits != 0);
                }
            }
            conflicts as f64 > MAX_CONFLICT_SHARE * shared as f64
        };
        if conflict {
            continue;
        }
        let moved = cameras_of.remove(&gone).unwrap_or_default();
        let target = cameras_of.entry(keep).or_default();
        for (t, bits) in moved {
            *target.entry(t).or_default() |= bits;
        }
        for g in group_of.values_mut() {
            if *g == gone {
                *g = keep;
            }
        }
        merged += 1;
    }
    if merged == 0 {
        return 0;
    }
    // Combine each group's points per time.
    let mut combined: BTreeMap<(u64, i64), Vec<usize>> = BTreeMap::new();
    for (i, p) in points.iter().enumerate() {
        combined
            .entry((group_of[&p.fused_id], time_key(p.t_s)))
            .or_default()
            .push(i);
    }
    let mut out = Vec::with_capacity(combined.len());
    for ((group, _), members) in combined {
        let observed: Vec<usize> = members
            .iter()
            .copied()
            .filter(|&i| !points[i].predicted)
            .collect();
        let used = if observed.is_empty() {
            &members
        } else {
            &observed
        };
        let weight = |i: usize| (points[i].members.len().max(1)) as f64;
        let total: f64 = used.iter().map(|&i| weight(i)).sum();
        let mean = |f: fn(&FusedTrackPoint) -> f64| {
            used.iter().map(|&i| weight(i) * f(&points[i])).sum::<f64>() / total
        };
        let first = &points[used[0]];
        let mut members_all: Vec<(usize, u64)> = used
            .iter()
            .flat_map(|&i| points[i].members.iter().copied())
            .collect();
        members_all.sort_unstable();
        members_all.dedup();
        let member_cameras = camera_bits(&members_all);
        let cameras = member_cameras.count_ones();
        out.push(FusedTrackPoint {
            fused_id: group,
            t_s: first.t_s,
            x_m: mean(|p| p.x_m),
            y_m: mean(|p| p.y_m),
            vx_mps: mean(|p| p.vx_mps),
            vy_mps: mean(|p| p.vy_mps),
            sigma: if cameras >= 2 {
                1.0
            } else {
                used.iter().map(|&i| points[i].sigma).fold(0.0, f64::max)
            },
            class: points[tracks[&group].values().next().map_or(used[0], |v| v.0)].class,
            members: members_all,
            predicted: observed.is_empty(),
            // A camera contradicts the merged road user when it contradicts every part.
            contradicted_by: observed
                .iter()
                .map(|&i| points[i].contradicted_by)
                .reduce(|a, b| a & b)
                .unwrap_or(0)
                & !member_cameras,
        });
    }
    *points = out;
    merged
}

/// What [`finish_tracks`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FinishedTracks {
    /// Tracks merged into others ([`merge_duplicate_tracks`]).
    pub merged_tracks: usize,
    /// Tracks dropped as contradicted ([`drop_contradicted_tracks`]).
    pub dropped_tracks: usize,
    /// Predicted points dropped as shadowed ([`drop_shadowed_predictions`]).
    pub shadowed_points: usize,
}

/// The passes over a run's fused tracks after its last frame (smoothed or not), in their
/// order: one road user split in two becomes one ([`merge_duplicate_tracks`]), false tracks
/// go ([`drop_contradicted_tracks`]), and so do predictions where another track observes the
/// road user ([`drop_shadowed_predictions`]). What `crosswatch ingest --site`, `watch` and
/// the multi-view bench log.
pub fn finish_tracks(points: &mut Vec<FusedTrackPoint>, params: &TrackerParams) -> FinishedTracks {
    let merged_tracks = merge_duplicate_tracks(points, params);
    let dropped_tracks = drop_contradicted_tracks(points, params);
    let shadowed_points = drop_shadowed_predictions(points, params);
    FinishedTracks {
        merged_tracks,
        dropped_tracks,
        shadowed_points,
    }
}

/// Drops the predicted points (a track coasting through a miss) that lie within
/// [`TrackerParams::shadow_gate_m`] of another track's observed point at the same time: the
/// cameras see a road user there, and it is the other track's. Returns how many points were
/// dropped.
pub fn drop_shadowed_predictions(
    points: &mut Vec<FusedTrackPoint>,
    params: &TrackerParams,
) -> usize {
    let mut observed: HashMap<i64, Vec<(u64, f64, f64)>> = HashMap::new();
    for p in points.iter().filter(|p| !p.predicted) {
        observed
            .entry(time_key(p.t_s))
            .or_default()
            .push((p.fused_id, p.x_m, p.y_m));
    }
    let before = points.len();
    points.retain(|p| {
        if !p.predicted {
            return true;
        }
        let gate_m = params.shadow_gate_m[class_index(p.class)];
        !observed.get(&time_key(p.t_s)).is_some_and(|others| {
            others
                .iter()
                .any(|&(id, x, y)| id != p.fused_id && (x - p.x_m).hypot(y - p.y_m) <= gate_m)
        })
    });
    before - points.len()
}

/// Drops the fused tracks of `points` that reliable cameras contradict: more than
/// [`TrackerParams::max_contradicted_share`] of a track's observed points, and at least
/// [`TrackerParams::contradicted_min_frames`], are each contradicted by at least
/// [`TrackerParams::min_contradicting_cameras`] reliable cameras and by at least as many as
/// saw it ([`crate::FusedPoint::contradicted_by`]). One camera's false track (a shadow, a
/// reflection, a box of two people's parts) is such a track: the other cameras that see its
/// place were working and reported nothing near it.
///
/// A camera is reliable when it detects what the others detect
/// ([`TrackerParams::min_camera_detection_rate`], measured on these points): its silence is
/// then evidence. A camera whose video is wrong or dark, or whose calibration is far off,
/// contradicts nothing, so one broken camera never drops the others' road users. A road
/// user that reliable cameras fail to detect at most frames although nothing they report
/// hides it is lost (a static occluder no camera reports is such a case). Returns how many
/// tracks were dropped.
pub fn drop_contradicted_tracks(
    points: &mut Vec<FusedTrackPoint>,
    params: &TrackerParams,
) -> usize {
    let observed = || points.iter().filter(|p| !p.predicted);
    // Each camera's detections and silences on the points other cameras saw.
    let mut seen = [0u32; 128];
    let mut silent = [0u32; 128];
    for p in observed() {
        let members = camera_bits(&p.members);
        let mut cameras = members | p.contradicted_by;
        while cameras != 0 {
            let j = cameras.trailing_zeros() as usize;
            let bit = 1u128 << j;
            cameras &= !bit;
            if members & bit != 0 && members & !bit != 0 {
                seen[j] += 1;
            } else if p.contradicted_by & bit != 0 {
                silent[j] += 1;
            }
        }
    }
    let mut reliable = 0u128;
    for j in 0..128 {
        let total = seen[j] + silent[j];
        if total >= params.reliability_min_points
            && f64::from(seen[j]) >= params.min_camera_detection_rate * f64::from(total)
        {
            reliable |= 1u128 << j;
        }
    }
    let mut counts: BTreeMap<u64, (u32, u32)> = BTreeMap::new();
    for p in observed() {
        let entry = counts.entry(p.fused_id).or_default();
        entry.0 += 1;
        let seen_by = camera_bits(&p.members).count_ones();
        let against = (p.contradicted_by & reliable).count_ones();
        if against >= params.min_contradicting_cameras && against >= seen_by {
            entry.1 += 1;
        }
    }
    let dropped: std::collections::BTreeSet<u64> = counts
        .iter()
        .filter(|(_, (observed, contradicted))| {
            *contradicted >= params.contradicted_min_frames
                && f64::from(*contradicted) > params.max_contradicted_share * f64::from(*observed)
        })
        .map(|(id, _)| *id)
        .collect();
    points.retain(|p| !dropped.contains(&p.fused_id));
    dropped.len()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crosswatch_schema::RoadUserClass;

    fn point(id: u64, t_s: f64, x_m: f64, members: &[(usize, u64)]) -> FusedTrackPoint {
        FusedTrackPoint {
            fused_id: id,
            t_s,
            x_m,
            y_m: 0.0,
            vx_mps: 1.0,
            vy_mps: 0.0,
            sigma: 0.0,
            class: RoadUserClass::Pedestrian,
            members: members.to_vec(),
            predicted: members.is_empty(),
            contradicted_by: 0,
        }
    }

    /// Track 1 seen by camera 0, track 2 by camera 1, 1.2 m apart for 10 frames: one
    /// road user whose two views disagree. Tracks 3 and 4 walk 0.8 m apart but camera 0
    /// sees both: two people.
    #[test]
    fn split_views_merge_and_side_by_side_walkers_do_not() {
        let mut points = Vec::new();
        for f in 0..10 {
            let t = f64::from(f) * 0.1;
            points.push(point(1, t, t, &[(0, 5)]));
            points.push(point(2, t, t + 1.2, &[(1, 9)]));
            points.push(point(3, t, 50.0 + t, &[(0, 6), (1, 10)]));
            points.push(point(4, t, 50.8 + t, &[(0, 7)]));
        }
        let merged = merge_duplicate_tracks(&mut points, &TrackerParams::default());
        assert_eq!(merged, 1);
        let ids: std::collections::BTreeSet<u64> = points.iter().map(|p| p.fused_id).collect();
        assert_eq!(ids, [1, 3, 4].into());
        let first = points.iter().find(|p| p.fused_id == 1).unwrap();
        assert!((first.x_m - 0.6).abs() < 1e-12, "{first:?}");
        assert_eq!(first.members, vec![(0, 5), (1, 9)]);
        assert_eq!(first.sigma, 1.0);
        assert_eq!(points.len(), 30);
    }

    #[test]
    fn tracks_too_far_apart_or_too_briefly_together_stay() {
        let mut points = Vec::new();
        for f in 0..10 {
            let t = f64::from(f) * 0.1;
            points.push(point(1, t, t, &[(0, 5)]));
            points.push(point(2, t, t + 5.0, &[(1, 9)]));
        }
        for f in 0..3 {
            let t = f64::from(f) * 0.1;
            points.push(point(3, t, 20.0 + t, &[(0, 1)]));
            points.push(point(4, t, 20.5 + t, &[(1, 2)]));
        }
        assert_eq!(
            merge_duplicate_tracks(&mut points, &TrackerParams::default()),
            0
        );
        assert_eq!(points.len(), 26);
    }
}
