//! Observed post-encroachment time from the actual trajectories, by one of two
//! conventions (`pet.method`, docs/validation.md).
//!
//! - `crossing_point` (the default): a trajectory is the polyline through its
//!   samples, time linear along each segment. For a pair of users the conflict
//!   point is where their paths come closest (their intersection, when they
//!   cross); PET is the difference of the times at which each user is at its
//!   closest point there. A pair is an encroachment when that closest approach is
//!   within `pet.distance_m`. Ties in distance (overlapping paths, e.g. car
//!   following) are broken by the smaller time gap.
//! - `sampled_zone` (Traffic Intelligence's `computePET`): PET is the smallest
//!   |t_a − t_b| over the pairs of samples, one of each user, within
//!   `pet.distance_m` of each other; ties in time are broken by the smaller
//!   distance. Users within the distance at the same instant have PET 0.
//! - `footprint` (TI's `computePET` with bounding polygons, SSAM's rectangles): as
//!   the sampled zone, over the pairs of samples whose footprints overlap: each user
//!   a rectangle of its class's `footprint.length_m` × `footprint.width_m`, centred
//!   on the sample and heading towards the next sample.
//!
//! Either way the time gap must be within `pet.max_s`, and only portions of the
//! paths within `pet.max_s` of each other in time are compared.
//!
//! The pair search is pruned with a uniform grid over segment bounding boxes and a
//! sweep in start order over each cell's recent segments; [`observed_pet_brute_force`]
//! is the reference. Every pair of samples within the distance lies on a pair of
//! segments the search compares, so the sampled zone compares the segments' end
//! samples.

use rustc_hash::FxHashMap;
use smallvec::SmallVec;

use crosswatch_schema::RoadUserClass;
use crosswatch_schema::formula::{FootprintParams, PetMethod, PetParams};

use crate::kinematics::{Footprint, closest_points_of_segments, floor_i64, footprints_overlap};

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
    /// Midpoint of the two points (closest points, or samples) the PET is measured
    /// at: the conflict point.
    pub x_m: f64,
    pub y_m: f64,
    pub t_a_s: f64,
    pub t_b_s: f64,
    /// The distance between those two points: the paths' closest approach for the
    /// crossing point; for the sampled zone, that of the PET's two samples.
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
    let mut out = Vec::with_capacity(trajs.iter().map(|t| t.t_s.len()).sum());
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

/// Consecutive segments of one trajectory held in a cell of the pruned search:
/// segments `first..=last`, the box around them and their latest end. A
/// trajectory's own segments, most of a cell's, are skipped as one.
#[derive(Clone, Copy)]
struct Run {
    lo: [f64; 2],
    hi: [f64; 2],
    t1: f64,
    first: u32,
    last: u32,
    traj: u32,
}

/// A segment's bounding box (lower and upper corners).
fn segment_box(trajs: &[Trajectory], seg: &Segment) -> ([f64; 2], [f64; 2]) {
    let (p, q, _, _) = endpoints(&trajs[seg.traj], seg.i);
    (
        [p[0].min(q[0]), p[1].min(q[1])],
        [p[0].max(q[0]), p[1].max(q[1])],
    )
}

/// Whether segments (or runs of them) in boxes `a` and `b` may come within
/// `distance_m`: the boxes' gap along the axis where they are farthest apart is a
/// lower bound of the distance between what they hold, so boxes apart by more are
/// skipped before the closest points. The 1 µm of slack covers the closest points'
/// rounding (a few ulps of the coordinates), so that only pairs the distance test
/// would reject are skipped.
fn boxes_may_encroach(a: ([f64; 2], [f64; 2]), b: ([f64; 2], [f64; 2]), distance_m: f64) -> bool {
    let gap = |k: usize| (b.0[k] - a.1[k]).max(a.0[k] - b.1[k]);
    gap(0).max(gap(1)) <= distance_m + 1e-6
}

/// What the search compares with: the parameters, how near two segments must come
/// to be compared, and for the footprint method each trajectory's extents.
struct Rule<'a> {
    params: &'a PetParams,
    /// `pet.distance_m`; for footprints, twice the largest footprint's reach (two
    /// footprints further apart cannot overlap).
    reach_m: f64,
    /// (length, width) of each trajectory's footprint.
    extent_m: Vec<(f64, f64)>,
}

impl<'a> Rule<'a> {
    fn new(trajs: &[Trajectory], params: &'a PetParams, footprint: &FootprintParams) -> Self {
        let extent_m: Vec<(f64, f64)> = trajs
            .iter()
            .map(|t| {
                // A class the derivation does not know is refused by the risk pass;
                // here it is given a car's footprint.
                let class = t.class.parse().unwrap_or(RoadUserClass::Vehicle);
                (
                    *footprint.length_m.get(class),
                    *footprint.width_m.get(class),
                )
            })
            .collect();
        let reach_m = match params.method {
            PetMethod::Footprint => {
                2.0 * extent_m
                    .iter()
                    .map(|&(l, w)| 0.5 * l.hypot(w))
                    .fold(0.0, f64::max)
            }
            _ => params.distance_m,
        };
        Rule {
            params,
            reach_m,
            extent_m,
        }
    }
}

/// The heading of trajectory `tr` at sample i: towards the next sample (from the
/// previous one at the last); +x for a user that does not move.
fn heading_at(tr: &Trajectory, i: usize) -> [f64; 2] {
    let n = tr.t_s.len();
    let (from, to) = if i + 1 < n {
        (i, i + 1)
    } else {
        (i.saturating_sub(1), i)
    };
    [tr.x_m[to] - tr.x_m[from], tr.y_m[to] - tr.y_m[from]]
}

/// Compares one segment pair and keeps it if it is the pair's best so far.
/// `site[k]` is trajectory k's site, interned. Callers skip pairs whose boxes are
/// too far apart first ([`boxes_may_encroach`]).
fn consider(
    trajs: &[Trajectory],
    site: &[u32],
    s1: &Segment,
    s2: &Segment,
    rule: &Rule<'_>,
    best: &mut BestMap,
) {
    let params = rule.params;
    let (ta, tb) = (&trajs[s1.traj], &trajs[s2.traj]);
    if s1.traj == s2.traj || site[s1.traj] != site[s2.traj] || ta.object_id == tb.object_id {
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
    if d > rule.reach_m {
        return; // no point of either segment is within reach, nor a sample
    }
    match params.method {
        PetMethod::CrossingPoint => {
            let t_a = a0 + s * (a1 - a0);
            let t_b = b0 + u * (b1 - b0);
            let point_a = [p1[0] + s * (q1[0] - p1[0]), p1[1] + s * (q1[1] - p1[1])];
            let point_b = [p2[0] + u * (q2[0] - p2[0]), p2[1] + u * (q2[1] - p2[1])];
            offer(
                params,
                best,
                (s1.traj, s2.traj),
                d,
                (t_a, point_a),
                (t_b, point_b),
            );
        }
        // Both compare the segments' end samples pairwise: within the distance, or
        // with overlapping footprints.
        PetMethod::SampledZone | PetMethod::Footprint => {
            let samples = |tr: &Trajectory, i: usize| [i, (i + 1).min(tr.t_s.len() - 1)];
            let footprint = |tr: &Trajectory, traj: usize, i: usize| {
                Footprint::new(
                    [tr.x_m[i], tr.y_m[i]],
                    heading_at(tr, i),
                    rule.extent_m[traj],
                )
            };
            for ia in samples(ta, s1.i) {
                let point_a = [ta.x_m[ia], ta.y_m[ia]];
                for ib in samples(tb, s2.i) {
                    let point_b = [tb.x_m[ib], tb.y_m[ib]];
                    let d = (point_a[0] - point_b[0]).hypot(point_a[1] - point_b[1]);
                    let encroach = match params.method {
                        PetMethod::Footprint => footprints_overlap(
                            &footprint(ta, s1.traj, ia),
                            &footprint(tb, s2.traj, ib),
                        ),
                        _ => d <= params.distance_m,
                    };
                    if encroach {
                        offer(
                            params,
                            best,
                            (s1.traj, s2.traj),
                            d,
                            (ta.t_s[ia], point_a),
                            (tb.t_s[ib], point_b),
                        );
                    }
                }
            }
        }
    }
}

/// One candidate encroachment of a pair: a's time and point, b's, `distance_m` apart.
fn offer(
    params: &PetParams,
    best: &mut BestMap,
    key: (usize, usize),
    distance_m: f64,
    (t_a, point_a): (f64, [f64; 2]),
    (t_b, point_b): (f64, [f64; 2]),
) {
    let gap_s = (t_a - t_b).abs();
    if gap_s > params.max_s {
        return;
    }
    let candidate = Best {
        distance_m,
        gap_s,
        t_a,
        t_b,
        x_m: 0.5 * (point_a[0] + point_b[0]),
        y_m: 0.5 * (point_a[1] + point_b[1]),
    };
    keep_better(params.method, best, key, candidate);
}

/// The pair's best encroachment so far, keyed by (trajectory a, trajectory b).
type BestMap = FxHashMap<(usize, usize), Best>;

/// Keeps `candidate` when it is better than the pair's best by the method's order:
/// for the crossing point closer (beyond 1 nm), or as close with a smaller time
/// gap; for the sampled zone and footprints a smaller time gap (beyond 1 ns), or as
/// small a gap and closer.
fn keep_better(method: PetMethod, best: &mut BestMap, key: (usize, usize), candidate: Best) {
    const TIE_M: f64 = 1e-9;
    const TIE_S: f64 = 1e-9;
    best.entry(key)
        .and_modify(|b| {
            let better = match method {
                PetMethod::CrossingPoint => {
                    let tie = (candidate.distance_m - b.distance_m).abs() <= TIE_M;
                    candidate.distance_m < b.distance_m - TIE_M
                        || (tie && candidate.gap_s < b.gap_s)
                }
                PetMethod::SampledZone | PetMethod::Footprint => {
                    let tie = (candidate.gap_s - b.gap_s).abs() <= TIE_S;
                    candidate.gap_s < b.gap_s - TIE_S
                        || (tie && candidate.distance_m < b.distance_m)
                }
            };
            if better {
                *b = candidate;
            }
        })
        .or_insert(candidate);
}

/// Interned site of each trajectory.
fn site_ids(trajs: &[Trajectory]) -> Vec<u32> {
    let mut names: FxHashMap<&str, u32> = FxHashMap::default();
    trajs
        .iter()
        .map(|t| {
            let next = names.len() as u32;
            *names.entry(t.site.as_str()).or_insert(next)
        })
        .collect()
}

fn events(trajs: &[Trajectory], best: BestMap) -> Vec<PetEvent> {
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

/// The start times that split `segs` into `threads` time ranges of about as many
/// segments: `threads + 1` bounds, from −∞ to +∞.
fn start_time_bounds(segs: &[Segment], threads: usize) -> Vec<f64> {
    let mut starts: Vec<f64> = segs.iter().map(|s| s.t0).collect();
    let mut bounds = vec![f64::NEG_INFINITY];
    for w in 1..threads {
        let k = starts.len() * w / threads;
        if k < starts.len() {
            let (_, b, _) = starts.select_nth_unstable_by(k, f64::total_cmp);
            bounds.push(*b);
        } else {
            bounds.push(f64::INFINITY);
        }
    }
    bounds.push(f64::INFINITY);
    bounds
}

/// Observed PET of every encroaching pair, with the pruned search on `threads`
/// threads. Space is cut into cells of max(2·distance, 1 m); a segment is listed in
/// every cell its box, grown by half the distance, touches. Segments are swept in
/// start order (start time, then segment number); each cell keeps the segments
/// that may still pair with a later one, and a segment is compared with those of
/// its cells that end at most `pet.max_s` before it starts. So only the segments
/// of the last `pet.max_s` or so are held, per cell, which stays in cache.
///
/// Time is cut into `threads` ranges of about as many segment starts; a thread
/// owns the pairs whose earlier segment starts in its range, and sweeps only the
/// segments of its range and those starting within reach of it (up to the latest
/// end of its segments plus `pet.max_s`). So every pair is compared by one thread.
/// The threads' bests per pair are merged by the same rule. The result does not
/// depend on `threads` except, in an exact tie of distance and gap, on which of
/// two equal encroachments is reported.
pub fn observed_pet(
    trajs: &[Trajectory],
    params: &PetParams,
    footprint: &FootprintParams,
    threads: usize,
) -> Vec<PetEvent> {
    let segs = segments(trajs);
    let site = site_ids(trajs);
    let rule = Rule::new(trajs, params, footprint);
    let cell_m = (2.0 * rule.reach_m).max(1.0);
    let half = 0.5 * rule.reach_m;
    let threads = threads.max(1);
    let bounds = start_time_bounds(&segs, threads);
    // The latest start a partner of a thread's segments can have.
    let mut reach = vec![f64::NEG_INFINITY; threads];
    for seg in &segs {
        let w = bounds[1..]
            .partition_point(|&b| b <= seg.t0)
            .min(threads - 1);
        reach[w] = reach[w].max(seg.t1 + params.max_s);
    }
    let search = |w: usize| -> BestMap {
        let (owned_from, owned_to) = (bounds[w], bounds[w + 1]);
        let swept_to = reach[w].max(owned_to);
        // This thread's segments in start order.
        let mut order: Vec<(f64, u32)> = segs
            .iter()
            .enumerate()
            .filter(|(_, s)| s.t0 >= owned_from && s.t0 <= swept_to)
            .map(|(k, s)| (s.t0, k as u32))
            .collect();
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // Per cell, the owned segments swept so far that may still pair with a
        // later one: those that end at most `max_s` before the current start.
        // Runs are held in the map (mostly one or two per cell), and cells whose
        // runs have all ended are dropped every `max_s`: the map holds the cells
        // of the last few seconds, small enough to stay in cache.
        let mut active: FxHashMap<(u32, i64, i64), SmallVec<[Run; 2]>> = FxHashMap::default();
        let mut best = BestMap::default();
        let purge_every_s = params.max_s.max(1.0);
        let mut next_purge_s = f64::NEG_INFINITY;
        for &(t0, k) in &order {
            if t0 >= next_purge_s {
                active.retain(|_, runs| {
                    runs.retain(|r| r.t1 + params.max_s >= t0);
                    !runs.is_empty()
                });
                next_purge_s = t0 + purge_every_s;
            }
            let seg = &segs[k as usize];
            let owned = t0 < owned_to;
            let (lo, hi) = segment_box(trajs, seg);
            let cell = |v: f64| floor_i64(v / cell_m);
            for cx in cell(lo[0] - half)..=cell(hi[0] + half) {
                for cy in cell(lo[1] - half)..=cell(hi[1] + half) {
                    let runs = active.entry((site[seg.traj], cx, cy)).or_default();
                    // Start times only grow: a segment that ends too early for
                    // this one does for every later one.
                    runs.retain(|r| r.t1 + params.max_s >= t0);
                    let mut own = None;
                    for (n, run) in runs.iter_mut().enumerate() {
                        if run.traj as usize == seg.traj {
                            own = Some(n);
                            continue;
                        }
                        if !boxes_may_encroach((run.lo, run.hi), (lo, hi), rule.reach_m) {
                            continue;
                        }
                        // A trajectory's segments end in time order: those that
                        // end too early lead the run and leave it for good.
                        while segs[run.first as usize].t1 + params.max_s < t0 {
                            run.first += 1;
                        }
                        for e in run.first..=run.last {
                            let earlier = &segs[e as usize];
                            let earlier_box = segment_box(trajs, earlier);
                            if boxes_may_encroach(earlier_box, (lo, hi), rule.reach_m) {
                                consider(trajs, &site, earlier, seg, &rule, &mut best);
                            }
                        }
                    }
                    if owned {
                        match own.map(|n| &mut runs[n]) {
                            Some(run) if run.last + 1 == k => {
                                run.last = k;
                                run.t1 = run.t1.max(seg.t1);
                                run.lo = [run.lo[0].min(lo[0]), run.lo[1].min(lo[1])];
                                run.hi = [run.hi[0].max(hi[0]), run.hi[1].max(hi[1])];
                            }
                            _ => runs.push(Run {
                                lo,
                                hi,
                                t1: seg.t1,
                                first: k,
                                last: k,
                                traj: seg.traj as u32,
                            }),
                        }
                    }
                }
            }
        }
        best
    };
    let mut bests: Vec<BestMap> = if threads == 1 {
        vec![search(0)]
    } else {
        std::thread::scope(|scope| {
            let handles: Vec<_> = (1..threads)
                .map(|w| {
                    let search = &search;
                    std::thread::Builder::new()
                        .name(format!("derive-pet-{w}"))
                        .spawn_scoped(scope, move || search(w))
                        .expect("spawning a PET thread")
                })
                .collect();
            let mut out = vec![search(0)];
            out.extend(
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a PET thread panicked")),
            );
            out
        })
    };
    let mut best = bests.remove(0);
    for other in bests {
        for (key, candidate) in other {
            keep_better(params.method, &mut best, key, candidate);
        }
    }
    events(trajs, best)
}

/// The same result by comparing every segment pair: the reference for tests.
pub fn observed_pet_brute_force(
    trajs: &[Trajectory],
    params: &PetParams,
    footprint: &FootprintParams,
) -> Vec<PetEvent> {
    let segs = segments(trajs);
    let site = site_ids(trajs);
    let rule = Rule::new(trajs, params, footprint);
    let mut best = BestMap::default();
    for (n, si) in segs.iter().enumerate() {
        for sj in &segs[n + 1..] {
            if boxes_may_encroach(segment_box(trajs, si), segment_box(trajs, sj), rule.reach_m) {
                consider(trajs, &site, si, sj, &rule, &mut best);
            }
        }
    }
    events(trajs, best)
}
