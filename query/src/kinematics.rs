//! The pairwise safety formulas as plain functions: the single place they are
//! computed. The SQL UDFs in [`crate::udf`] and the tests call these.

use crosswatch_schema::formula::{TtcMethod, TtcParams};

/// Classical time to collision under constant velocities: the smallest τ in
/// `[0, horizon_s]` with ‖Δp + Δv·τ‖ ≤ `collision_distance_m`, where Δp = p_b − p_a
/// and Δv = v_b − v_a. `Some(0)` when already within the distance, `None` when the
/// users never come that close within the horizon.
pub fn ttc_constant_velocity_s(
    dx_m: f64,
    dy_m: f64,
    dvx_mps: f64,
    dvy_mps: f64,
    collision_distance_m: f64,
    horizon_s: f64,
) -> Option<f64> {
    let c = dx_m * dx_m + dy_m * dy_m - collision_distance_m * collision_distance_m;
    if c <= 0.0 {
        return Some(0.0);
    }
    let a = dvx_mps * dvx_mps + dvy_mps * dvy_mps;
    let b = 2.0 * (dx_m * dvx_mps + dy_m * dvy_mps);
    if a <= f64::EPSILON || b >= 0.0 {
        return None; // no relative motion, or moving apart
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None; // closest approach stays outside the collision distance
    }
    let tau = (-b - disc.sqrt()) / (2.0 * a);
    (tau <= horizon_s).then_some(tau.max(0.0))
}

/// A road user's footprint: a rectangle centred on its position, its length along
/// `heading` (a unit vector).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub centre: [f64; 2],
    pub heading: [f64; 2],
    pub half_length_m: f64,
    pub half_width_m: f64,
}

impl Footprint {
    /// The footprint of a user at `centre` heading along `direction` (any length; a
    /// zero vector, a user standing still, heads along +x).
    pub fn new(centre: [f64; 2], direction: [f64; 2], (length_m, width_m): (f64, f64)) -> Self {
        let norm = direction[0].hypot(direction[1]);
        let heading = if norm > 1e-9 {
            [direction[0] / norm, direction[1] / norm]
        } else {
            [1.0, 0.0]
        };
        Footprint {
            centre,
            heading,
            half_length_m: 0.5 * length_m,
            half_width_m: 0.5 * width_m,
        }
    }

    /// The rectangle's half extent along the unit vector `n`.
    fn extent_along(&self, n: [f64; 2]) -> f64 {
        let along = (self.heading[0] * n[0] + self.heading[1] * n[1]).abs();
        let across = (-self.heading[1] * n[0] + self.heading[0] * n[1]).abs();
        self.half_length_m * along + self.half_width_m * across
    }

    /// The radius of the circle around the centre that holds the rectangle.
    pub fn reach_m(&self) -> f64 {
        self.half_length_m.hypot(self.half_width_m)
    }
}

/// The times τ at which footprints `a` and `b`, translated at velocities `va` and `vb`,
/// overlap (touching counts), as an interval within [0, `horizon_s`]: separating
/// axes, which for two rectangles are their four edge normals. Along each axis n the
/// projections overlap while |(c_b − c_a)·n + ((v_b − v_a)·n)·τ| ≤ r_a(n) + r_b(n),
/// an interval of τ; the footprints overlap on the intersection of the four.
fn footprint_overlap_s(
    a: &Footprint,
    va: [f64; 2],
    b: &Footprint,
    vb: [f64; 2],
    horizon_s: f64,
) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (0.0f64, horizon_s);
    let normal = |h: [f64; 2]| [-h[1], h[0]];
    for n in [a.heading, normal(a.heading), b.heading, normal(b.heading)] {
        let d = (b.centre[0] - a.centre[0]) * n[0] + (b.centre[1] - a.centre[1]) * n[1];
        let s = (vb[0] - va[0]) * n[0] + (vb[1] - va[1]) * n[1];
        let r = a.extent_along(n) + b.extent_along(n);
        if s.abs() <= 1e-12 {
            if d.abs() > r {
                return None;
            }
            continue;
        }
        let (t1, t2) = ((-r - d) / s, (r - d) / s);
        lo = lo.max(t1.min(t2));
        hi = hi.min(t1.max(t2));
        if lo > hi {
            return None;
        }
    }
    Some((lo, hi))
}

/// Footprint TTC (SSAM's rectangles, exactly): the first τ in [0, `horizon_s`] at
/// which the two footprints, moving at constant velocity, touch; 0 when they overlap
/// now, None when they do not meet within the horizon.
pub fn ttc_footprint_s(
    a: &Footprint,
    va: [f64; 2],
    b: &Footprint,
    vb: [f64; 2],
    horizon_s: f64,
) -> Option<f64> {
    footprint_overlap_s(a, va, b, vb, horizon_s).map(|(lo, _)| lo)
}

/// Whether two footprints overlap (touching counts).
pub fn footprints_overlap(a: &Footprint, b: &Footprint) -> bool {
    footprint_overlap_s(a, [0.0, 0.0], b, [0.0, 0.0], 0.0).is_some()
}

/// How the pairs' TTC is computed, resolved once from the formula set's `ttc`
/// section (docs/validation.md): the method, and whether only approaching pairs
/// get one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TtcRule {
    pub method: TtcMethod,
    pub collision_distance_m: f64,
    pub horizon_s: f64,
    /// The prediction step of [`TtcMethod::CvDiscrete`].
    pub step_s: f64,
    /// With `ttc.approaching_only`: the slowest closing speed that counts.
    pub closing_speed_min_mps: Option<f64>,
}

/// One user of a pair as the TTC rule takes it: position, velocity, and footprint
/// extents (length, width; used by [`TtcMethod::Footprint`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mover {
    pub position_m: [f64; 2],
    pub velocity_mps: [f64; 2],
    pub extent_m: (f64, f64),
}

impl TtcRule {
    pub fn new(p: &TtcParams) -> Self {
        TtcRule {
            method: p.method,
            collision_distance_m: p.collision_distance_m,
            horizon_s: p.horizon_s,
            step_s: p.step_s,
            closing_speed_min_mps: p.approaching_only.then_some(p.closing_speed_min_mps),
        }
    }

    /// The TTC of users at `a` and `b` moving at `va` and `vb` (m, m/s), by the rule's
    /// method; None when they are not predicted to collide within the horizon, or,
    /// with approaching-only, when they are not closing in at the minimum speed.
    pub fn ttc_s(&self, ua: &Mover, ub: &Mover) -> Option<f64> {
        let (a, va, b, vb) = (
            ua.position_m,
            ua.velocity_mps,
            ub.position_m,
            ub.velocity_mps,
        );
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let (dvx, dvy) = (vb[0] - va[0], vb[1] - va[1]);
        if let Some(min_mps) = self.closing_speed_min_mps {
            let closing = closing_speed_mps(dx, dy, dvx, dvy);
            if !(closing > 0.0 && closing >= min_mps) {
                return None;
            }
        }
        let (d, h) = (self.collision_distance_m, self.horizon_s);
        match self.method {
            TtcMethod::CvExact => ttc_constant_velocity_s(dx, dy, dvx, dvy, d, h),
            TtcMethod::CvDiscrete => ttc_discrete_s(dx, dy, dvx, dvy, d, self.step_s, h),
            TtcMethod::CrossingPoint => ttc_crossing_point_s(a, va, b, vb, d, h),
            TtcMethod::Footprint => {
                let fa = Footprint::new(a, va, ua.extent_m);
                let fb = Footprint::new(b, vb, ub.extent_m);
                ttc_footprint_s(&fa, va, &fb, vb, h)
            }
        }
    }
}

/// How fast the distance between two users falls: −d‖Δp‖/dt = −(Δp·Δv)/‖Δp‖, in m/s
/// (negative when they part). Users at the same point close at ‖Δv‖.
pub fn closing_speed_mps(dx_m: f64, dy_m: f64, dvx_mps: f64, dvy_mps: f64) -> f64 {
    let distance_m = dx_m.hypot(dy_m);
    if distance_m > 0.0 {
        -(dx_m * dvx_mps + dy_m * dvy_mps) / distance_m
    } else {
        dvx_mps.hypot(dvy_mps)
    }
}

/// TTC predicted step by step at constant velocities (TI's
/// `ConstantPredictionParameters` with `computeCollisionTime`): the first step
/// k ≥ 1 with ‖Δp + Δv·k·step_s‖ ≤ `collision_distance_m` and k·step_s ≤ `horizon_s`,
/// as k·step_s. Users already within the distance collide at the first step. The
/// steps are found from the interval [τ₁, τ₂] the users spend within the distance
/// rather than by stepping; a step within 1 ns of an end counts as inside.
pub fn ttc_discrete_s(
    dx_m: f64,
    dy_m: f64,
    dvx_mps: f64,
    dvy_mps: f64,
    collision_distance_m: f64,
    step_s: f64,
    horizon_s: f64,
) -> Option<f64> {
    const SLACK_S: f64 = 1e-9;
    let c = dx_m * dx_m + dy_m * dy_m - collision_distance_m * collision_distance_m;
    let a = dvx_mps * dvx_mps + dvy_mps * dvy_mps;
    let (t_in, t_out) = if a <= f64::EPSILON {
        if c > 0.0 {
            return None;
        }
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        let b = 2.0 * (dx_m * dvx_mps + dy_m * dvy_mps);
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return None;
        }
        let root = disc.sqrt();
        ((-b - root) / (2.0 * a), (-b + root) / (2.0 * a))
    };
    let k = ((t_in - SLACK_S) / step_s).ceil().max(1.0);
    let t = k * step_s;
    (t <= t_out + SLACK_S && t <= horizon_s + SLACK_S).then_some(t)
}

/// TTC at the crossing point of the two straight paths (TI's
/// `CVDirectPredictionParameters`): 0 when the users are within the collision
/// distance d; else, with X the intersection of the lines p_a + v_a·s and
/// p_b + v_b·u and both users heading towards it, each user occupies X while within
/// d/2 of it, [max(0, ‖X − p‖ − d/2), ‖X − p‖ + d/2] / ‖v‖, and TTC is the centre
/// of the overlap of the two intervals. None when the paths are parallel, a user
/// moves away from X, the intervals do not overlap, or TTC exceeds `horizon_s`.
pub fn ttc_crossing_point_s(
    a: [f64; 2],
    va: [f64; 2],
    b: [f64; 2],
    vb: [f64; 2],
    collision_distance_m: f64,
    horizon_s: f64,
) -> Option<f64> {
    let (wx, wy) = (b[0] - a[0], b[1] - a[1]);
    if wx.hypot(wy) <= collision_distance_m {
        return Some(0.0);
    }
    let cross = |x1: f64, y1: f64, x2: f64, y2: f64| x1 * y2 - y1 * x2;
    let denom = cross(va[0], va[1], vb[0], vb[1]);
    if denom == 0.0 {
        return None;
    }
    // X = a + va·s = b + vb·u: s and u are the times to X (negative: behind).
    let s = cross(wx, wy, vb[0], vb[1]) / denom;
    let u = cross(wx, wy, va[0], va[1]) / denom;
    if s <= 0.0 || u <= 0.0 {
        return None;
    }
    let half_m = 0.5 * collision_distance_m;
    let window = |t: f64, v: [f64; 2]| {
        let speed = v[0].hypot(v[1]);
        let dist = t * speed;
        ((dist - half_m).max(0.0) / speed, (dist + half_m) / speed)
    };
    let (a_in, a_out) = window(s, va);
    let (b_in, b_out) = window(u, vb);
    let (lo, hi) = (a_in.max(b_in), a_out.min(b_out));
    let ttc = 0.5 * (lo + hi);
    (lo <= hi && ttc <= horizon_s).then_some(ttc)
}

/// The thesis's time to the crossing point (eq 5.5): extrapolate both straight paths
/// p_a + v_a·s and p_b + v_b·u, intersect them at X, and return the time a needs to
/// reach X (‖X − p_a‖ / ‖v_a‖ = s). `None` when the paths are parallel, when X lies
/// behind either user, or when either would need longer than `horizon_s`.
#[allow(clippy::too_many_arguments)]
pub fn time_to_crossing_s(
    ax_m: f64,
    ay_m: f64,
    avx_mps: f64,
    avy_mps: f64,
    bx_m: f64,
    by_m: f64,
    bvx_mps: f64,
    bvy_mps: f64,
    horizon_s: f64,
) -> Option<f64> {
    time_to_crossing_with_speeds_s(
        [ax_m, ay_m],
        [avx_mps, avy_mps],
        avx_mps.hypot(avy_mps),
        [bx_m, by_m],
        [bvx_mps, bvy_mps],
        bvx_mps.hypot(bvy_mps),
        horizon_s,
    )
}

/// [`time_to_crossing_s`] given each user's speed ‖v‖ as `vx.hypot(vy)`: for a
/// caller that pairs each user with many others and takes the norms once per user.
pub fn time_to_crossing_with_speeds_s(
    [ax_m, ay_m]: [f64; 2],
    [avx_mps, avy_mps]: [f64; 2],
    speed_a_mps: f64,
    [bx_m, by_m]: [f64; 2],
    [bvx_mps, bvy_mps]: [f64; 2],
    speed_b_mps: f64,
    horizon_s: f64,
) -> Option<f64> {
    let cross = |x1: f64, y1: f64, x2: f64, y2: f64| x1 * y2 - y1 * x2;
    let denom = cross(avx_mps, avy_mps, bvx_mps, bvy_mps);
    let scale = speed_a_mps * speed_b_mps;
    if scale <= f64::EPSILON || denom.abs() <= 1e-9 * scale {
        return None; // a user is stopped, or the paths are parallel
    }
    let (wx, wy) = (bx_m - ax_m, by_m - ay_m);
    let s = cross(wx, wy, bvx_mps, bvy_mps) / denom;
    let u = cross(wx, wy, avx_mps, avy_mps) / denom;
    (s >= 0.0 && u >= 0.0 && s <= horizon_s && u <= horizon_s).then_some(s)
}

/// Severity index SI = exp(−TTC² / (2·PET²)) (thesis eq 2.1), in [0, 1]. With PET = 0
/// the limit is taken: 1 when TTC = 0 too, else 0.
pub fn severity_index(ttc_s: f64, pet_s: f64) -> f64 {
    if pet_s == 0.0 {
        return if ttc_s == 0.0 { 1.0 } else { 0.0 };
    }
    (-(ttc_s * ttc_s) / (2.0 * pet_s * pet_s)).exp()
}

/// The closest points of segments p1–q1 and p2–q2 (Ericson, Real-Time Collision
/// Detection §5.1.9), in 2-D. Returns (distance, s, t): the points are
/// p1 + s·(q1 − p1) and p2 + t·(q2 − p2), s, t ∈ [0, 1].
pub fn closest_points_of_segments(
    p1: [f64; 2],
    q1: [f64; 2],
    p2: [f64; 2],
    q2: [f64; 2],
) -> (f64, f64, f64) {
    let sub = |a: [f64; 2], b: [f64; 2]| [a[0] - b[0], a[1] - b[1]];
    let dot = |a: [f64; 2], b: [f64; 2]| a[0] * b[0] + a[1] * b[1];
    let d1 = sub(q1, p1);
    let d2 = sub(q2, p2);
    let r = sub(p1, p2);
    let a = dot(d1, d1);
    let e = dot(d2, d2);
    let f = dot(d2, r);
    const EPS: f64 = 1e-12;
    let (s, t);
    if a <= EPS && e <= EPS {
        s = 0.0;
        t = 0.0;
    } else if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = dot(d1, r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = dot(d1, d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    let c1 = [p1[0] + d1[0] * s, p1[1] + d1[1] * s];
    let c2 = [p2[0] + d2[0] * t, p2[1] + d2[1] * t];
    let d = sub(c1, c2);
    (dot(d, d).sqrt(), s, t)
}

/// `floor(q) as i64` without a call into libm (baseline x86-64 has no rounding
/// instruction): the same value for every `q`, NaN included (0), saturating.
pub fn floor_i64(q: f64) -> i64 {
    let i = q as i64;
    i.saturating_sub(i64::from(i as f64 > q))
}

/// `q.round() as i64` (half away from zero) without a call into libm: the same
/// value for every `q`, NaN included (0), saturating. `q − trunc(q)` is exact.
pub fn round_i64(q: f64) -> i64 {
    let i = q as i64;
    let frac = q - i as f64;
    if frac >= 0.5 {
        i.saturating_add(1)
    } else if frac <= -0.5 {
        i.saturating_sub(1)
    } else {
        i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn head_on_ttc() {
        // 20 m apart, closing at 10 m/s, collision at 2 m: (20 − 2) / 10 = 1.8 s.
        let ttc = ttc_constant_velocity_s(20.0, 0.0, -10.0, 0.0, 2.0, 10.0).unwrap();
        assert!((ttc - 1.8).abs() < 1e-12);
        assert_eq!(
            ttc_constant_velocity_s(1.0, 0.0, 5.0, 0.0, 2.0, 10.0),
            Some(0.0)
        );
        assert_eq!(
            ttc_constant_velocity_s(20.0, 0.0, 10.0, 0.0, 2.0, 10.0),
            None
        );
        assert_eq!(
            ttc_constant_velocity_s(20.0, 0.0, -1.0, 0.0, 2.0, 10.0),
            None
        );
    }

    #[test]
    fn discrete_and_crossing_point_ttc() {
        // Head-on, 20 m apart closing at 10 m/s, d = 2 m: within from 1.8 s to 2.2 s.
        let discrete = |step| ttc_discrete_s(20.0, 0.0, -10.0, 0.0, 2.0, step, 10.0);
        assert!((discrete(0.1).unwrap() - 1.8).abs() < 1e-12);
        assert!((discrete(0.25).unwrap() - 2.0).abs() < 1e-12);
        // Steps of 0.75 s land at 1.5 and 2.25 s, both outside: no collision seen.
        assert_eq!(discrete(0.75), None);
        // Already within: the first step.
        assert_eq!(
            ttc_discrete_s(1.0, 0.0, 0.0, 0.0, 2.0, 0.1, 10.0),
            Some(0.1)
        );
        assert_eq!(ttc_discrete_s(20.0, 0.0, -1.0, 0.0, 2.0, 0.1, 10.0), None);
        // a east at 2 m/s from (0, 0), b north at 1 m/s from (10, −5): X = (10, 0) at 5 s
        // for both; d = 2: a occupies X during 5 ± 0.5 s, b during 5 ± 1 s.
        let cp = |b: [f64; 2], vb: [f64; 2]| {
            ttc_crossing_point_s([0.0, 0.0], [2.0, 0.0], b, vb, 2.0, 10.0)
        };
        assert!((cp([10.0, -5.0], [0.0, 1.0]).unwrap() - 5.0).abs() < 1e-12);
        // b reaches X 2 s later (during 6 … 8 s): no overlap with 4.5 … 5.5 s.
        assert_eq!(cp([10.0, -7.0], [0.0, 1.0]), None);
        // b 1 s later (5 … 7 s): the overlap is 5 … 5.5 s, centre 5.25 s.
        assert!((cp([10.0, -6.0], [0.0, 1.0]).unwrap() - 5.25).abs() < 1e-12);
        // b moving away from X, parallel paths, and within d.
        assert_eq!(cp([10.0, -5.0], [0.0, -1.0]), None);
        assert_eq!(cp([0.0, 5.0], [2.0, 0.0]), None);
        assert_eq!(cp([1.0, 1.0], [0.0, 1.0]), Some(0.0));
    }

    #[test]
    fn approaching_only_needs_the_closing_speed() {
        let rule = |approaching_only| {
            let mut p = crosswatch_schema::FormulaParams::default().ttc;
            p.approaching_only = approaching_only;
            TtcRule::new(&p)
        };
        // 1 m apart, b drifting towards a at 0.3 m/s: within 1.5 m, TTC 0 by default.
        let user = |p: [f64; 2], v: [f64; 2]| Mover {
            position_m: p,
            velocity_mps: v,
            extent_m: (0.5, 0.5),
        };
        let drift = (user([0.0, 0.0], [1.0, 0.0]), user([0.0, 1.0], [1.0, -0.3]));
        assert_eq!(rule(false).ttc_s(&drift.0, &drift.1), Some(0.0));
        assert_eq!(rule(true).ttc_s(&drift.0, &drift.1), None);
        assert!((closing_speed_mps(0.0, 1.0, 0.0, -0.3) - 0.3).abs() < 1e-12);
        // Closing at 1 m/s from 5 m: (5 − 1.5) / 1 s either way.
        let head_on = (user([0.0, 0.0], [0.0, 0.0]), user([5.0, 0.0], [-1.0, 0.0]));
        for r in [rule(false), rule(true)] {
            let ttc = r.ttc_s(&head_on.0, &head_on.1).unwrap();
            assert!((ttc - 3.5).abs() < 1e-12);
        }
    }

    #[test]
    fn footprint_ttc_of_rectangles() {
        let car = |c: [f64; 2], h: [f64; 2]| Footprint::new(c, h, (4.0, 2.0));
        // Rear-end: a car 10 m behind another (centres), closing at 5 m/s: the
        // bumpers (2 m from each centre) meet after (10 − 4) / 5 = 1.2 s.
        let (a, b) = (car([0.0, 0.0], [1.0, 0.0]), car([10.0, 0.0], [1.0, 0.0]));
        let ttc = ttc_footprint_s(&a, [15.0, 0.0], &b, [10.0, 0.0], 10.0).unwrap();
        assert!((ttc - 1.2).abs() < 1e-12, "{ttc}");
        // Side by side 2.5 m apart in adjacent lanes, same speed: never (a point
        // model with a 3 m collision distance would say 0).
        let c = car([0.0, 2.5], [1.0, 0.0]);
        assert_eq!(
            ttc_footprint_s(&a, [10.0, 0.0], &c, [10.0, 0.0], 10.0),
            None
        );
        // Crossing: b heading north from (10, −10) at 10 m/s, a east from (0, 0) at
        // 10 m/s: b's front (y + 2) reaches a's side (y = −1) at (10 − 3) / 10 = 0.7 s,
        // when a's front is at 7 + 2 = 9 m and b's left side at x = 9: they touch.
        let d = car([10.0, -10.0], [0.0, 1.0]);
        let ttc = ttc_footprint_s(&a, [10.0, 0.0], &d, [0.0, 10.0], 10.0).unwrap();
        assert!((ttc - 0.7).abs() < 1e-12, "{ttc}");
        // At rest side by side: never; overlapping, or touching at a corner: 0.
        assert_eq!(ttc_footprint_s(&a, [0.0; 2], &c, [0.0; 2], 10.0), None);
        assert!(footprints_overlap(&a, &car([3.9, 0.0], [1.0, 0.0])));
        assert!(!footprints_overlap(&a, &car([4.1, 0.0], [1.0, 0.0])));
        let diagonal = Footprint::new([2.0 + 2.0f64.sqrt() - 1e-9, 0.0], [1.0, 1.0], (2.0, 2.0));
        assert!(footprints_overlap(&a, &diagonal));
        let apart = Footprint::new([2.0 + 2.0f64.sqrt() + 1e-6, 0.0], [1.0, 1.0], (2.0, 2.0));
        assert!(!footprints_overlap(&a, &apart));
        assert_eq!(
            ttc_footprint_s(&a, [0.0; 2], &diagonal, [0.0; 2], 10.0),
            Some(0.0)
        );
    }

    #[test]
    fn crossing_times() {
        // a from (0,0) east at 2 m/s, b from (10,-5) north at 1 m/s: X = (10,0).
        let s = time_to_crossing_s(0.0, 0.0, 2.0, 0.0, 10.0, -5.0, 0.0, 1.0, 60.0).unwrap();
        let u = time_to_crossing_s(10.0, -5.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 60.0).unwrap();
        assert!((s - 5.0).abs() < 1e-12 && (u - 5.0).abs() < 1e-12);
        // b already past X.
        assert_eq!(
            time_to_crossing_s(0.0, 0.0, 2.0, 0.0, 10.0, 5.0, 0.0, 1.0, 60.0),
            None
        );
        // Parallel.
        assert_eq!(
            time_to_crossing_s(0.0, 0.0, 1.0, 0.0, 0.0, 3.0, 2.0, 0.0, 60.0),
            None
        );
    }

    #[test]
    fn segments() {
        let (d, s, t) = closest_points_of_segments([0.0, 0.0], [2.0, 0.0], [1.0, -1.0], [1.0, 1.0]);
        assert!(d.abs() < 1e-12 && (s - 0.5).abs() < 1e-12 && (t - 0.5).abs() < 1e-12);
        let (d, _, _) = closest_points_of_segments([0.0, 0.0], [1.0, 0.0], [3.0, 4.0], [3.0, 4.0]);
        assert!((d - (4.0f64 + 16.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn severity() {
        assert!((severity_index(2.8, 2.8) - (-0.5f64).exp()).abs() < 1e-12);
        assert_eq!(severity_index(0.0, 0.0), 1.0);
    }

    #[test]
    fn floor_i64_and_round_i64_are_floor_and_round_as_i64() {
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.5,
            2.999_999_999_999_999_6,
            -2.999_999_999_999_999_6,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e19,
            -1e19,
            9.223_372_036_854_775e18,
            -9.223_372_036_854_776e18,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            0.499_999_999_999_999_94,
            -0.499_999_999_999_999_94,
            2.5,
            -2.5,
            1234.4999,
        ];
        let mut x = 0.1f64;
        for _ in 0..10_000 {
            x = (x * 7919.0 + 0.37) % 2000.0 - 1000.0;
            values.push(x);
            values.push(x.round());
        }
        for v in values {
            assert_eq!(floor_i64(v), v.floor() as i64, "{v}");
            assert_eq!(round_i64(v), v.round() as i64, "{v}");
            assert_eq!(round_i64(v + 0.5), (v + 0.5).round() as i64, "{v} + 0.5");
            assert_eq!(round_i64(-v - 0.5), (-v - 0.5).round() as i64, "-{v} - 0.5");
        }
    }
}
