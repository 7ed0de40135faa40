//! `encounters` against a reference formulation over `interactions` and `risk` in
//! SQL (gaps and islands), and on hand-built pairs.

use std::collections::BTreeMap;

use crosswatch_schema::{FormulaParams, GroundSample, ImportedTrack, RoadUserClass};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::pruning::random_scene;
use crate::*;

/// Encounters from the per-instant views: a pair's interaction instants more than
/// `gap_ms` after the previous one start a new encounter; the level is the higher
/// of the two users' `risk` levels at an instant, the highest over the encounter.
fn reference_sql(gap_ms: i64) -> String {
    let rank = "CASE level WHEN 'none' THEN 0 WHEN 'moderate' THEN 1 WHEN 'high' THEN 2 \
                WHEN 'fatal_injury' THEN 3 END";
    format!(
        "WITH r AS (SELECT object_id, CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms, \
                           max({rank}) AS rank FROM risk GROUP BY object_id, t_ms), \
              i AS (SELECT object_a, object_b, t_s, CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms, \
                           distance_m, ttc_s, pet_pred_s, severity FROM interactions), \
              g AS (SELECT *, CASE WHEN t_ms - lag(t_ms) OVER (PARTITION BY object_a, object_b \
                                   ORDER BY t_ms) <= {gap_ms} THEN 0 ELSE 1 END AS new FROM i), \
              k AS (SELECT *, sum(new) OVER (PARTITION BY object_a, object_b ORDER BY t_ms, new DESC \
                                   ROWS UNBOUNDED PRECEDING) AS enc FROM g), \
              j AS (SELECT k.*, CASE WHEN ra.rank IS NULL THEN rb.rank WHEN rb.rank IS NULL THEN ra.rank \
                                     WHEN ra.rank >= rb.rank THEN ra.rank ELSE rb.rank END AS rank \
                    FROM k LEFT JOIN r ra ON ra.object_id = k.object_a AND ra.t_ms = k.t_ms \
                           LEFT JOIN r rb ON rb.object_id = k.object_b AND rb.t_ms = k.t_ms) \
         SELECT object_a, object_b, min(t_ms) AS first_ms, max(t_ms) AS last_ms, \
                count(DISTINCT t_ms) AS instants, min(distance_m) AS min_distance_m, \
                min(ttc_s) AS min_ttc_s, min(pet_pred_s) AS min_pet_pred_s, \
                max(severity) AS max_severity, max(rank) AS rank \
         FROM j GROUP BY object_a, object_b, enc"
    )
}

type Row = (i64, i64, i64);

/// (object_a, object_b, first_ms) → the compared values.
fn by_key(b: &[RecordBatch], first: &str, last: &str) -> BTreeMap<Row, Vec<Option<f64>>> {
    let (a, bb) = (i64s(b, "object_a"), i64s(b, "object_b"));
    let firsts = f64s(b, first);
    let lasts = f64s(b, last);
    let cols: Vec<Vec<Option<f64>>> = [
        "instants_f",
        "min_distance_m",
        "min_ttc_s",
        "min_pet_pred_s",
        "max_severity",
        "rank_f",
    ]
    .iter()
    .map(|c| f64s(b, c))
    .collect();
    (0..a.len())
        .map(|k| {
            let mut v: Vec<Option<f64>> = cols.iter().map(|c| c[k]).collect();
            v.push(lasts[k]);
            ((a[k], bb[k], firsts[k].unwrap() as i64), v)
        })
        .collect()
}

#[test]
fn encounters_equal_gaps_and_islands_over_the_per_instant_views() {
    for seed in 0..6u64 {
        let mut rng = StdRng::seed_from_u64(seed);
        let tracks = random_scene(&mut rng, 40);
        let (_dir, mut store) = store_with(&tracks);
        let mut params = FormulaParams::default();
        params.interactions.radius_m = 15.0;
        params.encounters.gap_s = [0.15, 1.0, 2.5][seed as usize % 3];
        derive(&mut store, &params);
        let gap_ms = (params.encounters.gap_s * 1000.0).round() as i64;
        let expected = query(
            &store,
            &format!(
                "SELECT object_a, object_b, CAST(first_ms AS DOUBLE) AS first_ms, \
                        CAST(last_ms AS DOUBLE) AS last_ms, CAST(instants AS DOUBLE) AS instants_f, \
                        min_distance_m, min_ttc_s, min_pet_pred_s, max_severity, \
                        CAST(rank AS DOUBLE) AS rank_f FROM ({})",
                reference_sql(gap_ms)
            ),
        );
        let got = query(
            &store,
            "SELECT object_a, object_b, round(first_t_s * 1000.0) AS first_ms, \
                    round(last_t_s * 1000.0) AS last_ms, CAST(instants AS DOUBLE) AS instants_f, \
                    min_distance_m, min_ttc_s, min_pet_pred_s, max_severity, \
                    CAST(CASE CAST(level AS VARCHAR) WHEN 'none' THEN 0 WHEN 'moderate' THEN 1 \
                         WHEN 'high' THEN 2 WHEN 'fatal_injury' THEN 3 END AS DOUBLE) AS rank_f \
             FROM encounters",
        );
        let (expected, got) = (
            by_key(&expected, "first_ms", "last_ms"),
            by_key(&got, "first_ms", "last_ms"),
        );
        assert!(expected.len() > 10, "seed {seed}: the scene has encounters");
        assert_eq!(got, expected, "seed {seed}");
    }
}

fn walker(id: &str, class: RoadUserClass, points: Vec<(f64, f64, f64)>) -> ImportedTrack {
    ImportedTrack {
        source_track_id: id.into(),
        class,
        points: points
            .into_iter()
            .map(|(t_s, x_m, y_m)| GroundSample { t_s, x_m, y_m })
            .collect(),
    }
}

/// A cyclist rides beside a pedestrian, 20 m away for 5 s, 50 m away for 5 s and
/// 20 m away again: two encounters with a 1 s gap, one with a 6 s gap. A vehicle
/// crossing the pedestrian's path 1 s after it has one encounter, with the observed
/// PET of the `pet` view and its location at the closest approach.
#[test]
fn a_pair_that_meets_twice_has_two_encounters_and_the_crossing_one_its_pet() {
    let hz = 10.0;
    let n = 150;
    let ped: Vec<(f64, f64, f64)> = (0..=n)
        .map(|i| {
            let t = i as f64 / hz;
            (t, 1.2 * t, 0.0)
        })
        .collect();
    let cyclist: Vec<(f64, f64, f64)> = (0..=n)
        .map(|i| {
            let t = i as f64 / hz;
            let y = if (5.0..10.0).contains(&t) { 50.0 } else { 20.0 };
            (t, 1.2 * t, y)
        })
        .collect();
    // The pedestrian is at x = 6 at t = 5 s; the vehicle passes x = 6, y = 0 at 6 s,
    // driving north at 8 m/s.
    let vehicle: Vec<(f64, f64, f64)> = (0..=n)
        .map(|i| {
            let t = i as f64 / hz;
            (t, 6.0, -48.0 + 8.0 * t)
        })
        .collect();
    let tracks = [
        walker("ped", RoadUserClass::Pedestrian, ped),
        walker("bike", RoadUserClass::Cyclist, cyclist),
        walker("car", RoadUserClass::Vehicle, vehicle),
    ];
    let (_dir, mut store) = store_with(&tracks);
    let mut params = FormulaParams::default();
    derive(&mut store, &params);
    let sql = "SELECT object_a, object_b, first_t_s, last_t_s, instants, min_distance_m, x_m, y_m, \
               pet_s, pet_t_s, arrow_cast(class_a, 'Utf8') AS ca, arrow_cast(class_b, 'Utf8') AS cb \
               FROM encounters ORDER BY object_a, object_b, first_t_s";
    let b = query(&store, sql);
    let (oa, ob) = (i64s(&b, "object_a"), i64s(&b, "object_b"));
    let (first, last) = (f64s(&b, "first_t_s"), f64s(&b, "last_t_s"));
    let pairs: Vec<(i64, i64)> = oa.iter().copied().zip(ob.iter().copied()).collect();
    // Objects are numbered in import order: ped 1, bike 2, car 3.
    let ped_bike: Vec<usize> = (0..pairs.len()).filter(|&k| pairs[k] == (1, 2)).collect();
    assert_eq!(ped_bike.len(), 2, "{pairs:?}");
    let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-9;
    assert!(close(first[ped_bike[0]], 0.0) && close(last[ped_bike[0]], 4.9));
    assert!(close(first[ped_bike[1]], 10.0) && close(last[ped_bike[1]], 15.0));
    assert_eq!(i64s(&b, "instants")[ped_bike[1]], 51);
    let ped_car: Vec<usize> = (0..pairs.len()).filter(|&k| pairs[k] == (1, 3)).collect();
    assert_eq!(ped_car.len(), 1, "{pairs:?}");
    let k = ped_car[0];
    // Closest approach: at t, ped (1.2t, 0), car (6, 8t − 48): d² = (6 − 1.2t)² +
    // (8t − 48)², least at t = 5.9 on the 10 Hz grid... computed here by brute force.
    let (tmin, dmin) = (0..=n)
        .map(|i| {
            let t = i as f64 / hz;
            (t, (6.0 - 1.2 * t).hypot(8.0 * t - 48.0))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    assert!(close(f64s(&b, "min_distance_m")[k], dmin));
    assert!(close(f64s(&b, "x_m")[k], 0.5 * (1.2 * tmin + 6.0)));
    assert!(close(f64s(&b, "y_m")[k], 0.5 * (8.0 * tmin - 48.0)));
    let pet = query(
        &store,
        "SELECT pet_s, t_a_s, t_b_s FROM pet WHERE object_a = 1 AND object_b = 3",
    );
    let pet_s = f64s(&pet, "pet_s")[0].unwrap();
    assert!(
        close(f64s(&b, "pet_s")[k], pet_s),
        "the pair's observed PET"
    );
    assert!(close(
        f64s(&b, "pet_t_s")[k],
        f64s(&pet, "t_a_s")[0]
            .unwrap()
            .min(f64s(&pet, "t_b_s")[0].unwrap())
    ));
    assert_eq!(
        (strs(&b, "ca")[k].as_str(), strs(&b, "cb")[k].as_str()),
        ("pedestrian", "vehicle")
    );

    // A longer gap joins the two; per-instant interactions off changes no encounter.
    params.encounters.gap_s = 6.0;
    params.interactions.per_instant = false;
    derive(&mut store, &params);
    let b2 = query(&store, sql);
    let pairs2: Vec<(i64, i64)> = i64s(&b2, "object_a")
        .into_iter()
        .zip(i64s(&b2, "object_b"))
        .collect();
    let joined: Vec<usize> = (0..pairs2.len()).filter(|&k| pairs2[k] == (1, 2)).collect();
    assert_eq!(joined.len(), 1, "{pairs2:?}");
    assert!(close(f64s(&b2, "first_t_s")[joined[0]], 0.0));
    assert!(close(f64s(&b2, "last_t_s")[joined[0]], 15.0));
    let k2 = (0..pairs2.len()).find(|&k| pairs2[k] == (1, 3)).unwrap();
    for c in [
        "first_t_s",
        "last_t_s",
        "min_distance_m",
        "x_m",
        "y_m",
        "pet_s",
    ] {
        assert_eq!(f64s(&b2, c)[k2], f64s(&b, c)[k], "{c}");
    }
    let n = query(&store, "SELECT count(*) AS n FROM interactions");
    assert_eq!(
        i64s(&n, "n"),
        [0],
        "interactions.per_instant = false writes no rows"
    );
    let v1 = query(
        &store,
        "SELECT count(*) AS n FROM interactions_all WHERE formula_version = 1",
    );
    assert!(i64s(&v1, "n")[0] > 0, "version 1 keeps its interactions");
}
