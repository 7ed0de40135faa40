//! The formula variants (`pet.method`, `ttc.method`, `ttc.approaching_only`) on
//! hand-computed scenes, and the sampled-zone PET against its definition.

use crosswatch_schema::formula::{PetMethod, TtcMethod};
use crosswatch_schema::{FormulaParams, ImportedTrack, RoadUserClass::*};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::*;

fn sampled_zone() -> FormulaParams {
    let mut p = FormulaParams::default();
    p.set("pet.method", "sampled_zone").unwrap();
    p
}

/// (object_a, object_b, pet_s, t_a_s, t_b_s) of the `pet` view.
fn pets(store: &crosswatch_store::Store) -> Vec<(i64, i64, f64, f64, f64)> {
    let b = query(
        store,
        "SELECT object_a, object_b, pet_s, t_a_s, t_b_s FROM pet ORDER BY object_a, object_b",
    );
    let (a, bb) = (i64s(&b, "object_a"), i64s(&b, "object_b"));
    let (pet, ta, tb) = (f64s(&b, "pet_s"), f64s(&b, "t_a_s"), f64s(&b, "t_b_s"));
    (0..a.len())
        .map(|k| (a[k], bb[k], pet[k].unwrap(), ta[k].unwrap(), tb[k].unwrap()))
        .collect()
}

/// The thesis near miss of scenarios.rs at 10 Hz: the pedestrian (object 1) north at
/// 1.5 m/s crosses (0, 0) at 4.05 s, the car (object 2) east at 10 m/s at 5.55 s.
fn near_miss() -> [ImportedTrack; 2] {
    [
        line("ped", Pedestrian, (0.0, -6.075), (0.0, 1.5), 0.0, 8.0, 10.0),
        line("car", Vehicle, (-55.5, 0.0), (10.0, 0.0), 0.0, 8.0, 10.0),
    ]
}

/// The thesis near miss ([`near_miss`]): the closest-point PET is 1.5 s. With the sampled zone (d = 1 m) the pairs of
/// samples within 1 m are the car's at x = ±0.5 m (t = 5.5, 5.6 s) with the
/// pedestrian's within √0.75 = 0.866 m of the road (y ≤ 0.866: t ≤ 4.627 s): the
/// smallest gap is 5.5 − 4.6 = 0.9 s, nine frames, at a distance of √(0.5² + 0.825²).
#[test]
fn sampled_zone_pet_of_the_thesis_near_miss_at_10_hz_is_nine_frames() {
    let tracks = near_miss();
    let (_d, mut store) = store_with(&tracks);
    let mut closest = FormulaParams::default();
    closest.interactions.radius_m = 60.0;
    derive(&mut store, &closest);
    let p = pets(&store);
    assert_eq!(p.len(), 1);
    assert!(close(p[0].2, 1.5, 1e-9), "crossing point: {p:?}");

    let mut zone = sampled_zone();
    zone.interactions.radius_m = 60.0;
    derive(&mut store, &zone);
    let p = pets(&store);
    assert_eq!(p.len(), 1, "{p:?}");
    let (a, b, pet, t_a, t_b) = p[0];
    assert_eq!((a, b), (1, 2));
    assert!(close(pet, 0.9, 1e-6), "sampled zone: {p:?}");
    assert!(close(t_a, 4.6, 1e-6) && close(t_b, 5.5, 1e-6), "{p:?}");
    let d = query(&store, "SELECT min_distance_m FROM pet");
    let expected_m = 0.5f64.hypot(0.825);
    assert!(close(
        f64s(&d, "min_distance_m")[0].unwrap(),
        expected_m,
        1e-6
    ));
    assert_eq!(
        pet_by_definition(&tracks, 1.0, 10.0)[&(1, 2)],
        pet,
        "the definition"
    );
}

/// Crossing tracks at 23.98 fps (frame f at f / 23.98 s): a pedestrian (object 1)
/// from (0, −6) north at 1.4 m/s and a car (object 2) from (−48, 0.5) east at 8 m/s.
/// With d = 1 m, for the car's frames 141…145 (x = −0.961, −0.627, −0.294, 0.040,
/// 0.374 m) the pedestrian may be up to √(1 − x²) from y = 0.5: its latest frames are
/// 116, 124, 127, 128, 127, so the smallest gaps are 143 − 127 = 144 − 128 = 16 frames:
/// PET = 16 / 23.98 = 0.667 s. The closest point (the paths cross at (0, 0.5)) gives
/// 6 − 6.5 / 1.4 = 1.357 s.
#[test]
fn sampled_zone_pet_of_crossing_tracks_at_23_98_fps_is_sixteen_frames() {
    const FPS: f64 = 23.98;
    let t1 = 239.0 / FPS;
    let tracks = [
        line("ped", Pedestrian, (0.0, -6.0), (0.0, 1.4), 0.0, t1, FPS),
        line("car", Vehicle, (-48.0, 0.5), (8.0, 0.0), 0.0, t1, FPS),
    ];
    let (_d, mut store) = store_with(&tracks);
    let mut p = sampled_zone();
    p.interactions.radius_m = 60.0;
    derive(&mut store, &p);
    let got = pets(&store);
    assert_eq!(got.len(), 1, "{got:?}");
    let frame_s = 1.0 / FPS;
    assert!(
        (got[0].2 - 16.0 * frame_s).abs() <= 0.002,
        "16 frames: {got:?}"
    );
    assert!(
        (got[0].2 - 16.0 * frame_s).abs() < frame_s,
        "within a frame"
    );

    derive(&mut store, &FormulaParams::default());
    let closest = pets(&store);
    assert!(close(closest[0].2, 6.0 - 6.5 / 1.4, 0.002), "{closest:?}");
}

/// PET by Traffic Intelligence's definition, written out: for every pair of tracks
/// (object ids in import order from 1), the smallest |t_i − t_j| over samples within
/// `distance_m`, kept when at most `max_s`.
fn pet_by_definition(
    tracks: &[ImportedTrack],
    distance_m: f64,
    max_s: f64,
) -> std::collections::BTreeMap<(i64, i64), f64> {
    let mut out = std::collections::BTreeMap::new();
    for (i, a) in tracks.iter().enumerate() {
        for (j, b) in tracks.iter().enumerate().skip(i + 1) {
            let mut best: Option<f64> = None;
            for p in &a.points {
                for q in &b.points {
                    let d = (p.x_m - q.x_m).hypot(p.y_m - q.y_m);
                    let gap = (p.t_s - q.t_s).abs();
                    if d <= distance_m && best.is_none_or(|b| gap < b) {
                        best = Some(gap);
                    }
                }
            }
            if let Some(gap) = best.filter(|g| *g <= max_s) {
                out.insert((i as i64 + 1, j as i64 + 1), gap);
            }
        }
    }
    out
}

/// On random scenes (10 Hz wobbling tracks of every class), the sampled-zone `pet`
/// view is the definition's PET for exactly the same pairs, to the millisecond the
/// log keeps times at (well within a frame).
#[test]
fn sampled_zone_pet_equals_the_definition_on_random_scenes() {
    for seed in 0..6u64 {
        let mut rng = StdRng::seed_from_u64(seed);
        let tracks = crate::pruning::random_scene(&mut rng, 30);
        let (_d, mut store) = store_with(&tracks);
        let mut p = sampled_zone();
        p.set("pet.distance_m", &format!("{}", 1.0 + seed as f64 * 0.5))
            .unwrap();
        p.set("pet.max_s", "3").unwrap();
        derive(&mut store, &p);
        let expected = pet_by_definition(&tracks, p.pet.distance_m, p.pet.max_s);
        let got: std::collections::BTreeMap<(i64, i64), f64> = pets(&store)
            .into_iter()
            .map(|(a, b, pet, _, _)| ((a, b), pet))
            .collect();
        assert!(
            !expected.is_empty(),
            "seed {seed}: the scene has encroachments"
        );
        assert_eq!(
            got.keys().collect::<Vec<_>>(),
            expected.keys().collect::<Vec<_>>(),
            "seed {seed}: the same pairs"
        );
        for (k, want) in &expected {
            assert!(
                (got[k] - want).abs() <= 0.0011,
                "seed {seed} {k:?}: {} vs {want}",
                got[k]
            );
        }
    }
}

/// The collision course of scenarios.rs (car east at 10 m/s from (−30, 0), pedestrian
/// north at 1.5 m/s from (0, −4.5), both at (0, 0) at t = 3 s) under each TTC method,
/// by hand at each instant t (r = 3 − t, closing speed ‖(10, −1.5)‖ = 10.112 m/s):
/// - `cv_exact`: r − 1.5 / 10.112 (the first time within 1.5 m);
/// - `cv_discrete` (step 0.1 s): that rounded up to the next step, at least one step;
/// - `crossing_point`: both occupy X = (0, 0) for ±0.75 m, the car during
///   r ± 0.075 s and the pedestrian during r ± 0.5 s: the centre of the overlap is r.
///
/// - `footprint`: the car's 4.5 × 1.8 m rectangle and the pedestrian's 0.5 × 0.5 m
///   meet when the car's front is 0.25 m from the pedestrian's centre line,
///   r − 0.25 s (the pedestrian's 0.9 + 0.25 m across the road takes longer).
///
/// Within 1.5 m (the last instants) TTC is 0, or one step for `cv_discrete`.
#[test]
fn each_ttc_method_on_a_collision_course() {
    let tracks = [
        line("car", Vehicle, (-30.0, 0.0), (10.0, 0.0), 0.0, 2.9, 10.0),
        line("ped", Pedestrian, (0.0, -4.5), (0.0, 1.5), 0.0, 2.9, 10.0),
    ];
    let (_d, mut store) = store_with(&tracks);
    let closing = 10.0f64.hypot(1.5);
    let margin_s = 1.5 / closing;
    for method in [
        TtcMethod::CvExact,
        TtcMethod::CvDiscrete,
        TtcMethod::CrossingPoint,
        TtcMethod::Footprint,
    ] {
        let mut p = FormulaParams::default();
        p.ttc.method = method;
        derive(&mut store, &p);
        let b = query(
            &store,
            "SELECT t_s, distance_m, ttc_s FROM interactions WHERE ttc_s IS NOT NULL ORDER BY t_s",
        );
        let (t, dist, ttc) = (f64s(&b, "t_s"), f64s(&b, "distance_m"), f64s(&b, "ttc_s"));
        assert_eq!(t.len(), 29, "{method:?}: every instant with a velocity");
        for k in 0..t.len() {
            let (t, d, ttc) = (t[k].unwrap(), dist[k].unwrap(), ttc[k].unwrap());
            let r = 3.0 - t;
            let within = d <= 1.5;
            let expected = match method {
                TtcMethod::CvExact => (r - margin_s).max(0.0),
                TtcMethod::CvDiscrete => {
                    ((((r - margin_s) / 0.1) - 1e-9).ceil().max(1.0) * 0.1).max(0.1)
                }
                TtcMethod::CrossingPoint if within => 0.0,
                TtcMethod::CrossingPoint => r,
                TtcMethod::Footprint => (r - 0.25).max(0.0),
            };
            assert!(
                close(ttc, expected, 1e-9),
                "{method:?} at t = {t} (d = {d}): {ttc} vs {expected}"
            );
        }
    }
}

/// Two pedestrians walking side by side 1 m apart (objects 1 and 2, with a 2 cm
/// sway that makes them close in and part at about 0.1 m/s), and a car (3) crossing
/// the path of a third pedestrian (4). By default the pair walking together has
/// TTC 0 at every instant (they are within the 1.5 m collision distance); with
/// `ttc.approaching_only` it has none, while the car and pedestrian closing in at
/// about 10 m/s keep every TTC they had.
#[test]
fn approaching_only_ttc_drops_a_pair_walking_together_and_keeps_a_conflict() {
    let sway = |id: &str, y0: f64, phase: f64| {
        let mut t = line(id, Pedestrian, (0.0, y0), (1.3, 0.0), 0.0, 20.0, 10.0);
        for p in &mut t.points {
            p.y_m += 0.02 * (p.t_s * 2.0 + phase).sin();
        }
        t
    };
    let tracks = [
        sway("walker a", 0.0, 0.0),
        sway("walker b", 1.0, 1.7),
        line("car", Vehicle, (-30.0, 40.0), (10.0, 0.0), 0.0, 2.9, 10.0),
        line("ped", Pedestrian, (0.0, 35.5), (0.0, 1.5), 0.0, 2.9, 10.0),
    ];
    let (_d, mut store) = store_with(&tracks);
    let ttcs = |store: &crosswatch_store::Store, a: i64, b: i64| -> Vec<Option<f64>> {
        f64s(
            &query(
                store,
                &format!(
                    "SELECT ttc_s FROM interactions WHERE object_a = {a} AND object_b = {b} \
                     AND speed_a_mps IS NOT NULL AND speed_b_mps IS NOT NULL ORDER BY t_s"
                ),
            ),
            "ttc_s",
        )
    };
    derive(&mut store, &FormulaParams::default());
    let walking = ttcs(&store, 1, 2);
    assert!(walking.len() > 150);
    assert!(walking.iter().all(|t| *t == Some(0.0)), "{walking:?}");
    let conflict = ttcs(&store, 3, 4);
    assert_eq!(conflict.iter().flatten().count(), 29);

    let mut p = FormulaParams::default();
    p.set("ttc.approaching_only", "true").unwrap();
    derive(&mut store, &p);
    let walking = ttcs(&store, 1, 2);
    assert!(walking.len() > 150, "the pair is still an interaction");
    assert!(walking.iter().all(Option::is_none), "{walking:?}");
    assert_eq!(ttcs(&store, 3, 4), conflict, "the conflict is unchanged");
}

/// Parameters that name a method are versioned, and a wrong name is refused with
/// the key and the known names.
#[test]
fn a_method_is_a_formula_version_and_a_wrong_name_is_refused() {
    let default = FormulaParams::default();
    let mut p = default.clone();
    p.set("pet.method", "sampled_zone").unwrap();
    assert_eq!(p.pet.method, PetMethod::SampledZone);
    assert_ne!(p.sha256(), default.sha256());
    let err = p.set("ttc.method", "cv_fancy").unwrap_err().to_string();
    assert!(
        err.contains("ttc.method") && err.contains("cv_discrete"),
        "{err}"
    );
    assert_eq!(
        p.ttc.method,
        TtcMethod::CvExact,
        "a refused set changes nothing"
    );
}

/// Car following (footprint TTC, SSAM's rectangles): a car (object 2) 20 m behind
/// another (1), both east, at 12 and 10 m/s. The centres' gap is g = 20 − 2t, so the
/// point TTC is (g − 1.5) / 2 and the footprint TTC, bumper to bumper with 4.5 m
/// cars, (g − 4.5) / 2, at every instant with a velocity.
#[test]
fn footprint_ttc_of_car_following_is_bumper_to_bumper() {
    let tracks = [
        line("lead", Vehicle, (20.0, 0.0), (10.0, 0.0), 0.0, 5.0, 10.0),
        line("follower", Vehicle, (0.0, 0.0), (12.0, 0.0), 0.0, 5.0, 10.0),
    ];
    let (_d, mut store) = store_with(&tracks);
    for (method, length_m) in [(TtcMethod::CvExact, 1.5), (TtcMethod::Footprint, 4.5)] {
        let mut p = FormulaParams::default();
        p.ttc.method = method;
        derive(&mut store, &p);
        let b = query(
            &store,
            "SELECT t_s, ttc_s FROM interactions WHERE speed_a_mps IS NOT NULL ORDER BY t_s",
        );
        let (t, ttc) = (f64s(&b, "t_s"), f64s(&b, "ttc_s"));
        assert_eq!(t.len(), 50, "{method:?}");
        for k in 0..t.len() {
            let (t, ttc) = (t[k].unwrap(), ttc[k]);
            let expected = (20.0 - 2.0 * t - length_m) / 2.0;
            assert!(
                ttc.is_some_and(|v| close(v, expected, 1e-9)),
                "{method:?} at t = {t}: {ttc:?} vs {expected}"
            );
        }
    }
}

/// The thesis near miss at 10 Hz with footprint PET: the pedestrian (0.5 × 0.5 m,
/// heading north) and the car (4 × 1.8 m here, heading east) overlap while the car's
/// centre is within 2 + 0.25 m of the crossing (x = −1.5 m at 5.4 s first) and the
/// pedestrian's within 0.9 + 0.25 m of the road (y = 1.125 m at 4.8 s last): PET =
/// 5.4 − 4.8 = 0.6 s, against 0.9 s for 1 m discs and 1.5 s at the crossing point.
#[test]
fn footprint_pet_of_the_thesis_near_miss_is_six_frames() {
    let tracks = near_miss();
    let (_d, mut store) = store_with(&tracks);
    let mut p = FormulaParams::default();
    p.interactions.radius_m = 60.0;
    p.set("pet.method", "footprint").unwrap();
    p.set("footprint.length_m.vehicle", "4").unwrap();
    derive(&mut store, &p);
    let got = pets(&store);
    assert_eq!(got.len(), 1, "{got:?}");
    let (a, b, pet, t_a, t_b) = got[0];
    assert_eq!((a, b), (1, 2));
    assert!(close(pet, 0.6, 1e-6), "{got:?}");
    assert!(close(t_a, 4.8, 1e-6) && close(t_b, 5.4, 1e-6), "{got:?}");
}
