//! The pairwise safety formulas as plain functions: the single place they are
//! computed. The SQL UDFs in [`crate::udf`] and the tests call these.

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
