//! Hand-computed scenes. Sampling 10 Hz, speed window 1 s, collision distance 1.5 m.

use crosswatch_schema::{FormulaParams, RoadUserClass::*};

use crate::*;

const HZ: f64 = 10.0;

/// A car (object 1) going east at 10 m/s from (−30, 0) and a pedestrian (object 2)
/// going north at 1.5 m/s from (0, −4.5): both reach (0, 0) at t = 3 s.
/// Δp = (3 − t)·(10, −1.5), so distance = (3 − t)·‖(10, −1.5)‖ and
/// TTC = (3 − t) − 1.5 / ‖(10, −1.5)‖, falling with slope −1 until they are within 1.5 m.
#[test]
fn pedestrian_on_collision_course_with_a_car() {
    let (_d, mut store) = store_with(&[
        line("car", Vehicle, (-30.0, 0.0), (10.0, 0.0), 0.0, 2.9, HZ),
        line("ped", Pedestrian, (0.0, -4.5), (0.0, 1.5), 0.0, 2.9, HZ),
    ]);
    derive(&mut store, &FormulaParams::default());
    let b = query(
        &store,
        "SELECT * FROM interactions WHERE ttcp_a_s IS NOT NULL OR ttc_s IS NOT NULL ORDER BY t_s",
    );
    let closing = 10.0f64.hypot(1.5);
    let (t, ttc) = (f64s(&b, "t_s"), f64s(&b, "ttc_s"));
    let (dist, ta, tb, pet) = (
        f64s(&b, "distance_m"),
        f64s(&b, "ttcp_a_s"),
        f64s(&b, "ttcp_b_s"),
        f64s(&b, "pet_pred_s"),
    );
    assert_eq!(
        t.len(),
        29,
        "every instant after the first sample (velocity known)"
    );
    assert_eq!(i64s(&b, "object_a")[0], 1);
    for i in 0..t.len() {
        let t = t[i].unwrap();
        let d = dist[i].unwrap();
        assert!(close(d, (3.0 - t) * closing, 1e-9), "distance at {t}");
        let expected = ((3.0 - t) - 1.5 / closing).max(0.0);
        assert!(
            close(ttc[i].unwrap(), expected, 1e-9),
            "ttc at t={t}: {:?} vs {expected}",
            ttc[i]
        );
        assert!(close(ta[i].unwrap(), 3.0 - t, 1e-9) && close(tb[i].unwrap(), 3.0 - t, 1e-9));
        assert!(close(pet[i].unwrap(), 0.0, 1e-9));
    }
    // Linear decrease: consecutive TTCs differ by the sampling step while above 0.
    let positive: Vec<f64> = ttc.iter().flatten().copied().filter(|v| *v > 0.0).collect();
    for w in positive.windows(2) {
        assert!(close(w[0] - w[1], 0.1, 1e-9));
    }
    assert_eq!(
        *ttc.last().unwrap(),
        Some(0.0),
        "within 1.5 m at t = 2.9 s: TTC 0"
    );
    // The pedestrian's risk carries τ = its time to the crossing point and p = 0.
    let r = query(
        &store,
        "SELECT t_s, tau_s, p_s FROM risk WHERE object_id = 2 AND t_s > 0.95 AND t_s < 1.05",
    );
    assert!(close(f64s(&r, "tau_s")[0].unwrap(), 2.0, 1e-9));
    assert!(close(f64s(&r, "p_s")[0].unwrap(), 0.0, 1e-9));
}

/// A pedestrian crosses X = (0, 0) at t = 4.05 s (north at 1.5 m/s), a car crosses it
/// at t = 5.55 s (east at 10 m/s): observed PET exactly 1.5 s, between samples, and
/// the predicted PET = |ttcp_a − ttcp_b| = 1.5 s at every instant before.
/// Closest approach is 2.2 m, so there is no classical TTC.
#[test]
fn near_miss_with_pet_of_one_and_a_half_seconds() {
    let (_d, mut store) = store_with(&[
        line("ped", Pedestrian, (0.0, -6.075), (0.0, 1.5), 0.0, 8.0, HZ),
        line("car", Vehicle, (-55.5, 0.0), (10.0, 0.0), 0.0, 8.0, HZ),
    ]);
    let mut params = FormulaParams::default();
    params.interactions.radius_m = 60.0; // the car starts 55 m away
    derive(&mut store, &params);
    let p = query(&store, "SELECT * FROM pet");
    assert_eq!(f64s(&p, "pet_s").len(), 1);
    assert!(
        close(f64s(&p, "pet_s")[0].unwrap(), 1.5, 1e-9),
        "{:?}",
        f64s(&p, "pet_s")
    );
    assert!(
        close(f64s(&p, "x_m")[0].unwrap(), 0.0, 1e-9)
            && close(f64s(&p, "y_m")[0].unwrap(), 0.0, 1e-9)
    );
    assert!(close(f64s(&p, "t_a_s")[0].unwrap(), 4.05, 1e-9));
    assert_eq!(i64s(&p, "first_object"), vec![1]);

    let i = query(
        &store,
        "SELECT * FROM interactions WHERE t_s > 0.05 AND t_s < 4.0 ORDER BY t_s",
    );
    let (t, ta, tb, pet, ttc) = (
        f64s(&i, "t_s"),
        f64s(&i, "ttcp_a_s"),
        f64s(&i, "ttcp_b_s"),
        f64s(&i, "pet_pred_s"),
        f64s(&i, "ttc_s"),
    );
    assert!(t.len() > 30);
    for k in 0..t.len() {
        let t = t[k].unwrap();
        let (a, b) = (ta[k].unwrap(), tb[k].unwrap());
        assert!(
            close(a, 4.05 - t, 1e-9) && close(b, 5.55 - t, 1e-9),
            "t={t}: {a} {b}"
        );
        assert!(
            close(pet[k].unwrap(), (a - b).abs(), 1e-12),
            "pet_pred = |ttcp_a − ttcp_b|"
        );
        assert!(
            close(pet[k].unwrap(), 1.5, 1e-9),
            "predicted PET = observed PET on straight paths"
        );
        assert_eq!(ttc[k], None, "never within 1.5 m");
    }
    let sev = f64s(&i, "severity");
    let expected = (-(4.05 - t[0].unwrap()).powi(2) / (2.0 * 1.5 * 1.5)).exp();
    assert!(close(sev[0].unwrap(), expected, 1e-9));
}

/// Two pedestrians side by side 2 m apart, and two walking opposite ways 3 m apart:
/// no TTC, no crossing point, no PET.
#[test]
fn parallel_paths_have_no_conflict() {
    let (_d, mut store) = store_with(&[
        line("p1", Pedestrian, (0.0, 0.0), (1.4, 0.0), 0.0, 10.0, HZ),
        line("p2", Pedestrian, (0.0, 2.0), (1.4, 0.0), 0.0, 10.0, HZ),
        line("p3", Pedestrian, (20.0, 30.0), (1.4, 0.0), 0.0, 10.0, HZ),
        line("p4", Pedestrian, (34.0, 33.0), (-1.4, 0.0), 0.0, 10.0, HZ),
    ]);
    derive(&mut store, &FormulaParams::default());
    let i = query(
        &store,
        "SELECT * FROM interactions WHERE ((object_a = 1 AND object_b = 2) OR (object_a = 3 AND object_b = 4)) AND t_s > 0.05",
    );
    assert!(
        f64s(&i, "t_s").len() > 150,
        "both pairs are interactions (within 30 m)"
    );
    for col in ["ttc_s", "ttcp_a_s", "ttcp_b_s", "pet_pred_s", "severity"] {
        assert!(
            f64s(&i, col).iter().all(Option::is_none),
            "{col} must be null for parallel paths"
        );
    }
    let min_d = f64s(&i, "distance_m")
        .into_iter()
        .flatten()
        .fold(f64::INFINITY, f64::min);
    assert!(close(min_d, 2.0, 1e-9));
    let p = query(
        &store,
        "SELECT * FROM pet WHERE ((object_a = 1 AND object_b = 2) OR (object_a = 3 AND object_b = 4))",
    );
    assert_eq!(p.iter().map(|b| b.num_rows()).sum::<usize>(), 0);
}

/// Car following: the leader at 8 m/s starts 20 m ahead of a follower at 12 m/s.
/// Gap = 20 − 4t, TTC = (20 − 4t − 1.5) / 4.
#[test]
fn car_following_at_different_speeds() {
    let (_d, mut store) = store_with(&[
        line("follower", Vehicle, (0.0, 0.0), (12.0, 0.0), 0.0, 4.0, HZ),
        line("leader", Vehicle, (20.0, 0.0), (8.0, 0.0), 0.0, 4.0, HZ),
    ]);
    derive(&mut store, &FormulaParams::default());
    let i = query(
        &store,
        "SELECT * FROM interactions WHERE t_s > 0.05 ORDER BY t_s",
    );
    let (t, ttc, ta) = (f64s(&i, "t_s"), f64s(&i, "ttc_s"), f64s(&i, "ttcp_a_s"));
    assert_eq!(t.len(), 40);
    for k in 0..t.len() {
        let t = t[k].unwrap();
        assert!(
            close(ttc[k].unwrap(), (18.5 - 4.0 * t) / 4.0, 1e-9),
            "t={t}: {:?}",
            ttc[k]
        );
        assert_eq!(ta[k], None, "collinear paths have no crossing point");
    }
}

/// A car at 10 m/s approaches a vehicle stopped 30 m ahead: TTC = (28.5 − 10t) / 10.
#[test]
fn approaching_a_stopped_vehicle() {
    let (_d, mut store) = store_with(&[
        line("moving", Vehicle, (0.0, 0.0), (10.0, 0.0), 0.0, 2.0, HZ),
        line(
            "stopped",
            HeavyVehicle,
            (30.0, 0.0),
            (0.0, 0.0),
            0.0,
            2.0,
            HZ,
        ),
    ]);
    derive(&mut store, &FormulaParams::default());
    let i = query(
        &store,
        "SELECT * FROM interactions WHERE t_s > 0.05 ORDER BY t_s",
    );
    let (t, ttc, sb) = (f64s(&i, "t_s"), f64s(&i, "ttc_s"), f64s(&i, "speed_b_mps"));
    assert_eq!(t.len(), 20);
    for k in 0..t.len() {
        let t = t[k].unwrap();
        assert!(
            close(ttc[k].unwrap(), (28.5 - 10.0 * t) / 10.0, 1e-9),
            "t={t}"
        );
        assert_eq!(sb[k], Some(0.0));
    }
    // Speeds: constant 10 m/s for the moving car.
    let s = query(
        &store,
        "SELECT speed_mps FROM speeds WHERE object_id = 1 AND t_s > 0.05",
    );
    assert!(
        f64s(&s, "speed_mps")
            .iter()
            .all(|v| close(v.unwrap(), 10.0, 1e-9))
    );
}

/// Risk factor by hand for one instant: a pedestrian and a car as in the collision
/// course scene, at t = 1 s. Pedestrian j: s = 1.5 m/s = 5.4 km/h, n = 2, the other
/// user is a car (ω = 2) at distance 2·‖(10, −1.5)‖, so d = 2 / (dist / 3);
/// τ = 2 s, p = 0; Φ = 0.5·5.4 + d + 4 + 2 + 0.
#[test]
fn risk_factor_by_hand() {
    let (_d, mut store) = store_with(&[
        line("car", Vehicle, (-30.0, 0.0), (10.0, 0.0), 0.0, 2.9, HZ),
        line("ped", Pedestrian, (0.0, -4.5), (0.0, 1.5), 0.0, 2.9, HZ),
    ]);
    derive(&mut store, &FormulaParams::default());
    let r = query(
        &store,
        "SELECT * FROM risk WHERE t_s > 0.95 AND t_s < 1.05 ORDER BY object_id",
    );
    let phi = f64s(&r, "phi");
    let dist = 2.0 * 10.0f64.hypot(1.5);
    let d_ped = 2.0 / (dist / 3.0);
    let phi_ped = 0.5 * 5.4 + d_ped + 4.0 + 2.0;
    assert!(
        close(phi[1].unwrap(), phi_ped, 1e-9),
        "{:?} vs {phi_ped}",
        phi[1]
    );
    // The car: s = 36 km/h, other user a pedestrian (ω = 4): d = 2 / dist; τ = 2, ω = 2.
    let phi_car = 0.5 * 36.0 + 2.0 / dist + 2.0 + 2.0;
    assert!(
        close(phi[0].unwrap(), phi_car, 1e-9),
        "{:?} vs {phi_car}",
        phi[0]
    );
    // Φ_car ≈ 22.1 > 16: fatal/injury; Φ_ped ≈ 9.0 in [7, 10): moderate.
    assert_eq!(
        strs(&r, "level"),
        vec!["fatal_injury".to_owned(), "moderate".to_owned()]
    );
}

/// Counts and the occupancy grid on the same scene.
#[test]
fn counts_and_occupancy_grid() {
    let (_d, mut store) = store_with(&[
        line("p1", Pedestrian, (0.5, 0.5), (0.0, 0.0), 0.0, 0.9, HZ),
        line("p2", Pedestrian, (0.7, 0.2), (0.0, 0.0), 0.0, 0.4, HZ),
        line("c1", Vehicle, (-1.5, 3.5), (0.0, 0.0), 1000.0, 1000.9, HZ),
    ]);
    derive(&mut store, &FormulaParams::default());
    let g = query(
        &store,
        "SELECT class, cell_x, cell_y, users, observations, users_share FROM occupancy_grid ORDER BY class",
    );
    assert_eq!(strs(&g, "class"), vec!["pedestrian", "vehicle"]);
    assert_eq!(i64s(&g, "cell_x"), vec![0, -2]);
    assert_eq!(i64s(&g, "cell_y"), vec![0, 3]);
    assert_eq!(i64s(&g, "users"), vec![2, 1]);
    assert_eq!(i64s(&g, "observations"), vec![15, 10]);
    let c = query(
        &store,
        "SELECT class, interval_start_s, users FROM counts ORDER BY interval_start_s, class",
    );
    assert_eq!(f64s(&c, "interval_start_s"), vec![Some(0.0), Some(900.0)]);
    assert_eq!(i64s(&c, "users"), vec![2, 1]);
}
