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

use crate::correspondence::cameras_seeing_ground;
use crate::params::class_index;
use crate::tracker::TrackerParams;
use crate::{FusedTrackPoint, FusionCamera, camera_bits};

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

/// Evidence that two tracks are one road user, over the times both exist.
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
        let cameras = camera_bits(&members_all).count_ones();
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
        });
    }
    *points = out;
    merged
}

/// Drops the fused tracks of `points` that the other cameras should have seen but almost
/// never did: of a track's observed points where two or more of `cameras` see the ground
/// ([`crate::cameras_seeing_ground`]), fewer than
/// [`TrackerParams::min_multiview_support`] were seen by two cameras or more, and there
/// are at least [`TrackerParams::support_min_frames`] such points. One camera's false
/// track (a shadow, a reflection, two people boxed as one) is such a track; a road user
/// hidden from every other camera for most of its track is too, and is lost. Returns how
/// many tracks were dropped (none, and nothing is computed, at the default share 0).
pub fn drop_unsupported_tracks(
    points: &mut Vec<FusedTrackPoint>,
    cameras: &[FusionCamera],
    params: &TrackerParams,
) -> usize {
    if params.min_multiview_support <= 0.0 {
        return 0;
    }
    let mut support: BTreeMap<u64, (u32, u32)> = BTreeMap::new();
    for p in points.iter().filter(|p| !p.predicted) {
        let entry = support.entry(p.fused_id).or_default();
        if cameras_seeing_ground(cameras, [p.x_m, p.y_m], 0.0).len() >= 2 {
            entry.0 += 1;
            if camera_bits(&p.members).count_ones() >= 2 {
                entry.1 += 1;
            }
        }
    }
    let dropped: std::collections::BTreeSet<u64> = support
        .iter()
        .filter(|(_, (checkable, multi))| {
            *checkable >= params.support_min_frames
                && f64::from(*multi) < params.min_multiview_support * f64::from(*checkable)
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
