//! Observed post-encroachment time from the actual trajectories.
//!
//! Convention (documented in README): a trajectory is the polyline through its
//! samples, time linear along each segment. For a pair of users the conflict point
//! is where their paths come closest (their intersection, when they cross); PET is
//! the difference of the times at which each user is at its closest point there.
//! A pair is an encroachment when that closest approach is within `pet.distance_m`
//! and the time gap within `pet.max_s`; only portions of the paths within
//! `pet.max_s` of each other in time are compared. Ties in distance (overlapping
//! paths, e.g. car following) are broken by the smaller time gap.
//!
//! The pair search is pruned with a uniform grid over segment bounding boxes and a
//! time sweep inside each cell; [`observed_pet_brute_force`] is the reference.

use std::collections::HashMap;

use crosswatch_schema::formula::PetParams;

use crate::kinematics::closest_points_of_segments;

/// One user's samples in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub site: String,
    pub object_id: i64,
    pub class: String,
    pub t_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
}

/// One encroachment of a pair (object_a < object_b).
#[derive(Debug, Clone, PartialEq)]
pub struct PetEvent {
    pub site: String,
    pub object_a: i64,
    pub object_b: i64,
    pub class_a: String,
    pub class_b: String,
    pub pet_s: f64,
    /// Midpoint of the two closest points: the conflict point.
    pub x_m: f64,
    pub y_m: f64,
    pub t_a_s: f64,
    pub t_b_s: f64,
    pub min_distance_m: f64,
    /// The user that was at the conflict point first.
    pub first_object: i64,
}

#[derive(Clone, Copy)]
struct Segment {
    traj: usize,
    /// Index of the first sample; the segment ends at `i + 1` (or is the point `i`).
    i: usize,
    t0: f64,
    t1: f64,
}

#[derive(Clone, Copy)]
struct Best {
    distance_m: f64,
    gap_s: f64,
    t_a: f64,
    t_b: f64,
    x_m: f64,
    y_m: f64,
}

fn segments(trajs: &[Trajectory]) -> Vec<Segment> {
    let mut out = Vec::new();
    for (traj, tr) in trajs.iter().enumerate() {
        let n = tr.t_s.len();
        if n == 1 {
            out.push(Segment {
                traj,
                i: 0,
                t0: tr.t_s[0],
                t1: tr.t_s[0],
            });
        }
        for i in 0..n.saturating_sub(1) {
            out.push(Segment {
                traj,
                i,
                t0: tr.t_s[i],
                t1: tr.t_s[i + 1],
            });
        }
    }
    out
}

fn endpoints(tr: &Trajectory, i: usize) -> ([f64; 2], [f64; 2], f64, f64) {
    let j = (i + 1).min(tr.t_s.len() - 1);
    (
        [tr.x_m[i], tr.y_m[i]],
        [tr.x_m[j], tr.y_m[j]],
        tr.t_s[i],
        tr.t_s[j],
    )
}

/// Compares one segment pair and keeps it if it is the pair's best so far.
fn consider(
    trajs: &[Trajectory],
    s1: &Segment,
    s2: &Segment,
    params: &PetParams,
    best: &mut HashMap<(usize, usize), Best>,
) {
    let (ta, tb) = (&trajs[s1.traj], &trajs[s2.traj]);
    if s1.traj == s2.traj || ta.site != tb.site || ta.object_id == tb.object_id {
        return;
    }
    let (s1, s2) = if ta.object_id < tb.object_id {
        (s1, s2)
    } else {
        (s2, s1)
    };
    let (ta, tb) = (&trajs[s1.traj], &trajs[s2.traj]);
    let (p1, q1, a0, a1) = endpoints(ta, s1.i);
    let (p2, q2, b0, b1) = endpoints(tb, s2.i);
    let (d, s, u) = closest_points_of_segments(p1, q1, p2, q2);
    if d > params.distance_m {
        return;
    }
    let t_a = a0 + s * (a1 - a0);
    let t_b = b0 + u * (b1 - b0);
    let gap_s = (t_a - t_b).abs();
    if gap_s > params.max_s {
        return;
    }
    let candidate = Best {
        distance_m: d,
        gap_s,
        t_a,
        t_b,
        x_m: 0.5 * (p1[0] + s * (q1[0] - p1[0]) + p2[0] + u * (q2[0] - p2[0])),
        y_m: 0.5 * (p1[1] + s * (q1[1] - p1[1]) + p2[1] + u * (q2[1] - p2[1])),
    };
    const TIE_M: f64 = 1e-9;
    best.entry((s1.traj, s2.traj))
        .and_modify(|b| {
            let closer = candidate.distance_m < b.distance_m - TIE_M;
            let tie = (candidate.distance_m - b.distance_m).abs() <= TIE_M;
            if closer || (tie && candidate.gap_s < b.gap_s) {
                *b = candidate;
            }
        })
        .or_insert(candidate);
}

fn events(trajs: &[Trajectory], best: HashMap<(usize, usize), Best>) -> Vec<PetEvent> {
    let mut out: Vec<PetEvent> = best
        .into_iter()
        .map(|((ia, ib), b)| {
            let (a, bt) = (&trajs[ia], &trajs[ib]);
            PetEvent {
                site: a.site.clone(),
                object_a: a.object_id,
                object_b: bt.object_id,
                class_a: a.class.clone(),
                class_b: bt.class.clone(),
                pet_s: b.gap_s,
                x_m: b.x_m,
                y_m: b.y_m,
                t_a_s: b.t_a,
                t_b_s: b.t_b,
                min_distance_m: b.distance_m,
                first_object: if b.t_a <= b.t_b {
                    a.object_id
                } else {
                    bt.object_id
                },
            }
        })
        .collect();
    out.sort_by(|x, y| (&x.site, x.object_a, x.object_b).cmp(&(&y.site, y.object_a, y.object_b)));
    out
}

/// Observed PET of every encroaching pair, with the pruned search.
pub fn observed_pet(trajs: &[Trajectory], params: &PetParams) -> Vec<PetEvent> {
    let segs = segments(trajs);
    let cell_m = (2.0 * params.distance_m).max(1.0);
    let half = 0.5 * params.distance_m;
    let mut sites: HashMap<&str, u32> = HashMap::new();
    let mut grid: HashMap<(u32, i64, i64), Vec<u32>> = HashMap::new();
    for (k, seg) in segs.iter().enumerate() {
        let tr = &trajs[seg.traj];
        let next = sites.len() as u32;
        let site = *sites.entry(tr.site.as_str()).or_insert(next);
        let (p, q, _, _) = endpoints(tr, seg.i);
        let cell = |v: f64| (v / cell_m).floor() as i64;
        for cx in cell(p[0].min(q[0]) - half)..=cell(p[0].max(q[0]) + half) {
            for cy in cell(p[1].min(q[1]) - half)..=cell(p[1].max(q[1]) + half) {
                grid.entry((site, cx, cy)).or_default().push(k as u32);
            }
        }
    }
    let mut best = HashMap::new();
    for members in grid.values_mut() {
        members.sort_by(|&a, &b| segs[a as usize].t0.total_cmp(&segs[b as usize].t0));
        for (n, &i) in members.iter().enumerate() {
            let si = &segs[i as usize];
            for &j in &members[n + 1..] {
                let sj = &segs[j as usize];
                if sj.t0 > si.t1 + params.max_s {
                    break; // sorted by start: every later segment starts later still
                }
                consider(trajs, si, sj, params, &mut best);
            }
        }
    }
    events(trajs, best)
}

/// The same result by comparing every segment pair: the reference for tests.
pub fn observed_pet_brute_force(trajs: &[Trajectory], params: &PetParams) -> Vec<PetEvent> {
    let segs = segments(trajs);
    let mut best = HashMap::new();
    for (n, si) in segs.iter().enumerate() {
        for sj in &segs[n + 1..] {
            consider(trajs, si, sj, params, &mut best);
        }
    }
    events(trajs, best)
}
