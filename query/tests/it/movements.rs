//! Movements, turning-movement counts and typed conflicts on a hand-built site:
//! a 20 × 20 m box with four two-way legs N / E / S / W and a crosswalk across the
//! mouth of each, and generated users whose movements are known.

use std::collections::HashMap;

use crosswatch_geometry::SiteGeometry;
use crosswatch_query::views::{VIEWS, ViewKind, view_names};
use crosswatch_schema::{
    FormulaParams, GroundSample, ImportedTrack, RoadUserClass, RoadUserClass::*,
};

use crate::*;

pub const SITE: &str = r#"
site = "test"

[[zones]]
name = "south leg"
kind = "approach"
approach = "S"
polygon = [[-10.0, -60.0], [10.0, -60.0], [10.0, -10.0], [-10.0, -10.0]]

[[zones]]
name = "east leg"
kind = "approach"
approach = "E"
polygon = [[10.0, -10.0], [60.0, -10.0], [60.0, 10.0], [10.0, 10.0], [10.0, -10.0]]

[[zones]]
name = "north leg"
kind = "approach"
approach = "N"
polygon = [[-10.0, 10.0], [10.0, 10.0], [10.0, 60.0], [-10.0, 60.0]]

[[zones]]
name = "west leg"
kind = "approach"
approach = "W"
polygon = [[-60.0, -10.0], [-10.0, -10.0], [-10.0, 10.0], [-60.0, 10.0]]

[[zones]]
name = "box"
kind = "conflict_area"
polygon = [[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]]

[[zones]]
name = "crosswalk N"
kind = "crosswalk"
polygon = [[-10.0, 10.0], [10.0, 10.0], [10.0, 14.0], [-10.0, 14.0]]

[[zones]]
name = "crosswalk E"
kind = "crosswalk"
polygon = [[10.0, -10.0], [14.0, -10.0], [14.0, 10.0], [10.0, 10.0]]

[[zones]]
name = "crosswalk S"
kind = "crosswalk"
polygon = [[-10.0, -14.0], [10.0, -14.0], [10.0, -10.0], [-10.0, -10.0]]

[[zones]]
name = "crosswalk W"
kind = "crosswalk"
polygon = [[-14.0, -10.0], [-10.0, -10.0], [-10.0, 10.0], [-14.0, 10.0]]
"#;

pub fn site() -> SiteGeometry {
    SiteGeometry::from_toml(SITE, "test site").unwrap()
}

/// Samples `f(t)` at 10 Hz from t0 to t1.
fn sampled(
    id: &str,
    class: RoadUserClass,
    t0: f64,
    t1: f64,
    f: impl Fn(f64) -> (f64, f64),
) -> ImportedTrack {
    let n = ((t1 - t0) * 10.0).round() as usize;
    ImportedTrack {
        source_track_id: id.into(),
        class,
        points: (0..=n)
            .map(|i| {
                let dt = i as f64 / 10.0;
                let (x_m, y_m) = f(dt);
                GroundSample {
                    t_s: t0 + dt,
                    x_m,
                    y_m,
                }
            })
            .collect(),
    }
}

/// The point at arc length `s` along a polyline.
fn along(w: &[(f64, f64)], mut s: f64) -> (f64, f64) {
    for k in 0..w.len() - 1 {
        let (a, b) = (w[k], w[k + 1]);
        let l = (b.0 - a.0).hypot(b.1 - a.1);
        if s <= l {
            return (a.0 + (b.0 - a.0) * s / l, a.1 + (b.1 - a.1) * s / l);
        }
        s -= l;
    }
    *w.last().unwrap()
}

/// A track along waypoints at constant speed.
fn polyline(
    id: &str,
    class: RoadUserClass,
    w: &[(f64, f64)],
    speed: f64,
    t0: f64,
) -> ImportedTrack {
    let length: f64 = w
        .windows(2)
        .map(|p| (p[1].0 - p[0].0).hypot(p[1].1 - p[0].1))
        .sum();
    let t1 = t0 + (length / speed * 10.0).floor() / 10.0;
    sampled(id, class, t0, t1, |dt| along(w, speed * dt))
}

/// Rotates counter-clockwise by k quarter turns.
fn rot(k: usize, p: (f64, f64)) -> (f64, f64) {
    (0..k).fold(p, |(x, y), _| (-y, x))
}

/// Legs in counter-clockwise order: from S, right is E, through N, left W.
const LEGS: [&str; 4] = ["S", "E", "N", "W"];

/// A turn name, the leg it ends on (quarter turns from the start leg), waypoints.
type Route = (&'static str, usize, Vec<(f64, f64)>);

struct Expected {
    t0: f64,
    class: &'static str,
    movement: String,
    turn: &'static str,
}

fn scene() -> (Vec<ImportedTrack>, Vec<Expected>) {
    let mut tracks = Vec::new();
    let mut expected = Vec::new();
    // Northbound from S on the right-hand side (x = +3), rotated to each approach.
    let paths: [Route; 4] = [
        ("through", 2, vec![(3.0, -50.0), (3.0, 50.0)]),
        ("right", 1, vec![(3.0, -50.0), (3.0, -3.0), (50.0, -3.0)]),
        ("left", 3, vec![(3.0, -50.0), (3.0, 3.0), (-50.0, 3.0)]),
        (
            "u_turn",
            0,
            vec![(3.0, -50.0), (3.0, 0.0), (-3.0, 0.0), (-3.0, -50.0)],
        ),
    ];
    let mut slot = 0.0;
    for k in 0..4 {
        for (turn, dest, w) in &paths {
            let w: Vec<(f64, f64)> = w.iter().map(|&p| rot(k, p)).collect();
            let id = format!("{}-{turn}", LEGS[k]);
            tracks.push(polyline(&id, Vehicle, &w, 10.0, slot));
            expected.push(Expected {
                t0: slot,
                class: "vehicle",
                movement: format!("{}→{}", LEGS[k], LEGS[(k + dest) % 4]),
                turn,
            });
            slot += 40.0;
        }
    }
    // One pedestrian across each crosswalk, from outside to outside.
    let walks = [
        ("crosswalk N", (-12.0, 12.0), (12.0, 12.0)),
        ("crosswalk E", (12.0, -12.0), (12.0, 12.0)),
        ("crosswalk S", (12.0, -12.0), (-12.0, -12.0)),
        ("crosswalk W", (-12.0, 12.0), (-12.0, -12.0)),
    ];
    for (name, a, b) in walks {
        tracks.push(polyline(name, Pedestrian, &[a, b], 1.5, slot));
        expected.push(Expected {
            t0: slot,
            class: "pedestrian",
            movement: name.into(),
            turn: "crossing",
        });
        slot += 40.0;
    }
    assert!(slot < 900.0, "all of the above in the first interval");
    let through = |t0: f64, movement: &str| Expected {
        t0,
        class: "vehicle",
        movement: movement.into(),
        turn: "through",
    };
    // Rear-end: S→N, leader at 5 m/s; the follower 10 m behind at 10 m/s closes to
    // 6 m (TTC (6 − 1.5)/5 = 0.9 s) and slows to 5 m/s.
    tracks.push(sampled("leader", Vehicle, 1000.0, 1020.0, |dt| {
        (3.0, -50.0 + 5.0 * dt)
    }));
    tracks.push(sampled("follower", Vehicle, 1002.0, 1023.0, |dt| {
        let fast = dt.min(0.8);
        (3.0, -50.0 + 10.0 * fast + 5.0 * (dt - fast))
    }));
    expected.push(through(1000.0, "S→N"));
    expected.push(through(1002.0, "S→N"));
    // Crossing near miss: W→E along y = −3 reaches (3, −3) 0.8 s before the S→N
    // vehicle along x = 3; they are never within 1.5 m (no TTC): a PET of 0.8 s.
    tracks.push(polyline(
        "eastbound",
        Vehicle,
        &[(-50.0, -3.0), (50.0, -3.0)],
        10.0,
        1038.6,
    ));
    tracks.push(polyline(
        "northbound",
        Vehicle,
        &[(3.0, -50.0), (3.0, 50.0)],
        10.0,
        1040.0,
    ));
    expected.push(through(1038.6, "W→E"));
    expected.push(through(1040.0, "S→N"));
    // Lane change: southbound, the merger moves from x = −6 to x = 0 at heading
    // (6, −8) (36.9° off the lane), cutting the x = −3 lane at (−3, 16) 0.6 s before
    // the vehicle in that lane gets there.
    tracks.push(sampled("merger", Vehicle, 1080.0, 1089.2, |dt| {
        if dt <= 3.0 {
            (-6.0, 50.0 - 10.0 * dt)
        } else if dt <= 4.0 {
            (-6.0 + 6.0 * (dt - 3.0), 20.0 - 8.0 * (dt - 3.0))
        } else {
            (0.0, 12.0 - 10.0 * (dt - 4.0))
        }
    }));
    tracks.push(polyline(
        "in lane",
        Vehicle,
        &[(-3.0, 50.0), (-3.0, -50.0)],
        10.0,
        1080.7,
    ));
    expected.push(through(1080.0, "N→S"));
    expected.push(through(1080.7, "N→S"));
    (tracks, expected)
}

fn derive_site(store: &mut Store, params: &FormulaParams, site: &SiteGeometry) -> DeriveReport {
    rt().block_on(crosswatch_query::derive_with_site(
        store,
        params,
        Some(site),
        &mut |_| {},
    ))
    .unwrap()
}

use crosswatch_query::DeriveReport;
use crosswatch_store::Store;

/// object_id → track start time.
fn starts(store: &Store) -> HashMap<i64, f64> {
    let b = query(
        store,
        "SELECT object_id, min(t_s) AS t0 FROM positions GROUP BY object_id ORDER BY object_id",
    );
    i64s(&b, "object_id")
        .into_iter()
        .zip(f64s(&b, "t0").into_iter().map(Option::unwrap))
        .collect()
}

#[test]
fn movements_tmc_and_typed_conflicts() {
    let (tracks, expected) = scene();
    let (_d, mut store) = store_with(&tracks);
    let site = site();
    let plain = derive(&mut store, &FormulaParams::default());
    let formula_views = view_names(ViewKind::Formula).len();
    assert_eq!(plain.views.len(), formula_views, "no site: no site views");
    let report = derive_site(&mut store, &FormulaParams::default(), &site);
    assert!(
        report.new_formula_set,
        "the geometry makes a new formula version"
    );
    assert_eq!(report.views.len(), VIEWS.len());
    let start = starts(&store);
    let by_t0 = |t: f64| {
        expected
            .iter()
            .find(|e| close(e.t0, t, 1e-6))
            .unwrap_or_else(|| panic!("no expected user starting at {t}"))
    };
    let id_at = |t: f64| *start.iter().find(|(_, t0)| close(**t0, t, 1e-6)).unwrap().0;

    // Every user's movement and turn.
    let m = query(
        &store,
        "SELECT object_id, class, movement, turn, t_enter_s, t_exit_s FROM movements ORDER BY object_id",
    );
    let (ids, classes, names, turns) = (
        i64s(&m, "object_id"),
        strs(&m, "class"),
        strs(&m, "movement"),
        strs(&m, "turn"),
    );
    assert_eq!(
        ids.len(),
        expected.len(),
        "one movement per user: {names:?}"
    );
    for k in 0..ids.len() {
        let e = by_t0(start[&ids[k]]);
        assert_eq!(
            (classes[k].as_str(), names[k].as_str(), turns[k].as_str()),
            (e.class, e.movement.as_str(), e.turn),
            "user starting at {}",
            e.t0
        );
    }

    // Turning-movement counts: one of each turn per approach in the first interval.
    let t = query(
        &store,
        "SELECT interval_start_s, approach, left, through, right, u_turn FROM tmc \
         WHERE class = 'vehicle' ORDER BY interval_start_s, approach",
    );
    let rows: Vec<(i64, String, i64, i64, i64, i64)> = (0..i64s(&t, "left").len())
        .map(|k| {
            (
                i64s(&t, "interval_start_s")[k],
                strs(&t, "approach")[k].clone(),
                i64s(&t, "left")[k],
                i64s(&t, "through")[k],
                i64s(&t, "right")[k],
                i64s(&t, "u_turn")[k],
            )
        })
        .collect();
    let row = |i: i64, a: &str, c: [i64; 4]| (i, a.to_owned(), c[0], c[1], c[2], c[3]);
    assert_eq!(
        rows,
        vec![
            row(0, "E", [1, 1, 1, 1]),
            row(0, "N", [1, 1, 1, 1]),
            row(0, "S", [1, 1, 1, 1]),
            row(0, "W", [1, 1, 1, 1]),
            row(900, "N", [0, 2, 0, 0]),
            row(900, "S", [0, 3, 0, 0]),
            row(900, "W", [0, 1, 0, 0]),
        ]
    );
    let none = query(
        &store,
        "SELECT count(*) AS n FROM tmc WHERE class = 'pedestrian'",
    );
    assert_eq!(
        i64s(&none, "n"),
        vec![0],
        "crosswalk crossings are not turns"
    );
    let peaks = query(
        &store,
        "SELECT window_s, start_s, users FROM tmc_peaks WHERE class = 'vehicle' ORDER BY window_s",
    );
    assert_eq!(f64s(&peaks, "window_s"), vec![Some(900.0), Some(3600.0)]);
    // Rolling: the busiest 15 minutes are [200, 1100) — 11 of the first-interval
    // vehicles (200, 240, …, 600) and the 6 conflict vehicles — not a clock quarter.
    assert_eq!(i64s(&peaks, "users"), vec![17, 22]);
    assert_eq!(f64s(&peaks, "start_s"), vec![Some(200.0), Some(0.0)]);

    // The three designed conflicts, typed, and nothing else.
    let c = query(
        &store,
        "SELECT object_a, object_b, type, movement_a, movement_b, ttc_min_s, pet_s, severity \
         FROM conflicts ORDER BY t_s",
    );
    let (ty, sev) = (strs(&c, "type"), strs(&c, "severity"));
    let (ttc, pet) = (f64s(&c, "ttc_min_s"), f64s(&c, "pet_s"));
    let (a, b) = (i64s(&c, "object_a"), i64s(&c, "object_b"));
    assert_eq!(ty, vec!["rear_end", "crossing", "lane_change"], "{c:?}");
    let pair = |x: f64, y: f64| {
        let (p, q) = (id_at(x), id_at(y));
        (p.min(q), p.max(q))
    };
    assert_eq!((a[0], b[0]), pair(1000.0, 1002.0));
    assert_eq!((a[1], b[1]), pair(1038.6, 1040.0));
    assert_eq!((a[2], b[2]), pair(1080.0, 1080.7));
    assert!(
        close(ttc[0].unwrap(), 0.9, 1e-6),
        "rear-end TTC {:?}",
        ttc[0]
    );
    assert!(
        close(pet[0].unwrap(), 1.2, 1e-6),
        "rear-end PET {:?}",
        pet[0]
    );
    assert_eq!(sev[0], "slight");
    assert_eq!(ttc[1], None, "the crossing pair never closes within 1.5 m");
    assert!(
        close(pet[1].unwrap(), 0.8, 1e-6),
        "crossing PET {:?}",
        pet[1]
    );
    assert_eq!(sev[1], "serious");
    assert!(close(pet[2].unwrap(), 0.6, 1e-6), "merge PET {:?}", pet[2]);
    let (ma, mb) = (strs(&c, "movement_a"), strs(&c, "movement_b"));
    assert_eq!((ma[0].as_str(), mb[0].as_str()), ("S→N", "S→N"));
    let mut crossing = [ma[1].as_str(), mb[1].as_str()];
    crossing.sort();
    assert_eq!(crossing, ["S→N", "W→E"]);

    // Counts by pair, type and severity per interval, and the ranking per 1,000 users.
    let cc = query(
        &store,
        "SELECT interval_start_s, movement_a, movement_b, type, severity, conflicts \
         FROM conflict_counts ORDER BY movement_a, movement_b",
    );
    assert_eq!(i64s(&cc, "interval_start_s"), vec![900, 900, 900]);
    assert_eq!(strs(&cc, "movement_a"), vec!["N→S", "S→N", "S→N"]);
    assert_eq!(strs(&cc, "movement_b"), vec!["N→S", "S→N", "W→E"]);
    let r = query(
        &store,
        "SELECT movement_a, movement_b, conflicts, users, conflicts_per_1000_users, rank \
         FROM movement_pair_risk ORDER BY rank",
    );
    // N→S: 3 users (one through vehicle + the two merging), 1 conflict → 333.3;
    // W→E: 2 users; S→N: 4 users (1 + leader, follower, northbound).
    assert_eq!(strs(&r, "movement_a"), vec!["N→S", "S→N", "S→N"]);
    assert_eq!(strs(&r, "movement_b"), vec!["N→S", "S→N", "W→E"]);
    assert_eq!(i64s(&r, "users"), vec![3, 4, 6]);
    assert_eq!(i64s(&r, "rank"), vec![1, 2, 3]);
    let rate = f64s(&r, "conflicts_per_1000_users");
    assert!(close(rate[0].unwrap(), 1000.0 / 3.0, 1e-9));
    assert!(close(rate[2].unwrap(), 1000.0 / 6.0, 1e-9));

    // Deriving again is up to date; a moved polygon is a new formula version.
    let again = derive_site(&mut store, &FormulaParams::default(), &site);
    assert!(again.up_to_date && again.formula_version == report.formula_version);
    let moved = SiteGeometry::from_toml(
        &SITE.replace("[10.0, 14.0], [-10.0, 14.0]", "[10.0, 15.0], [-10.0, 15.0]"),
        "moved",
    )
    .unwrap();
    let v3 = derive_site(&mut store, &FormulaParams::default(), &moved);
    assert!(v3.new_formula_set && v3.formula_version > report.formula_version);
    // One day: the plain derivation's formula views + every view for each site
    // version, and the day's track index.
    let files: usize = crosswatch_store::derived_partitions(store.dir())
        .unwrap()
        .iter()
        .map(|p| p.files.len())
        .sum();
    assert_eq!(
        files,
        view_names(ViewKind::Formula).len() + 2 * VIEWS.len() + 1
    );
}

#[test]
fn a_formula_set_naming_a_geometry_needs_it() {
    let (_d, mut store) = store_with(&[line(
        "car",
        Vehicle,
        (-30.0, 0.0),
        (10.0, 0.0),
        0.0,
        2.9,
        10.0,
    )]);
    let p = FormulaParams {
        site_geometry_sha256: Some(site().sha256()),
        ..Default::default()
    };
    let err = rt()
        .block_on(crosswatch_query::derive(&mut store, &p, &mut |_| {}))
        .unwrap_err();
    assert!(err.to_string().contains("site geometry"), "{err}");
}

#[test]
fn bad_site_files_name_the_file_and_zone() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bowtie.toml");
    std::fs::write(
        &path,
        SITE.replace(
            "[[-10.0, 10.0], [10.0, 10.0], [10.0, 60.0], [-10.0, 60.0]]",
            "[[-10.0, 10.0], [10.0, 60.0], [10.0, 10.0], [-10.0, 60.0]]",
        ),
    )
    .unwrap();
    let e = SiteGeometry::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("bowtie.toml") && e.contains("\"north leg\"") && e.contains("intersects itself"),
        "{e}"
    );
    let e = SiteGeometry::from_toml(&SITE.replace("\"box\"", "\"east leg\""), "dup.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("dup.toml") && e.contains("\"east leg\"") && e.contains("duplicate"),
        "{e}"
    );
}

/// A track through `points` (t_s, x_m, y_m).
fn through(id: &str, class: RoadUserClass, points: &[(f64, f64, f64)]) -> ImportedTrack {
    ImportedTrack {
        source_track_id: id.into(),
        class,
        points: points
            .iter()
            .map(|&(t_s, x_m, y_m)| GroundSample { t_s, x_m, y_m })
            .collect(),
    }
}

const LINES_SITE: &str = r#"
site = "test"

[[zones]]
name = "box"
kind = "conflict_area"
polygon = [[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]]

# Pointing north: west (−x) is its left.
[[count_lines]]
name = "y axis"
from = [0.0, -20.0]
to = [0.0, 20.0]

[[count_lines]]
name = "short"
from = [20.0, -5.0]
to = [20.0, 5.0]
hysteresis_m = 1.0
"#;

#[test]
fn count_lines_by_direction_with_hysteresis() {
    let tracks = vec![
        // Eastbound across the y axis at t = 5: left_to_right, interval 0.
        line("east", Pedestrian, (-5.0, 0.0), (1.0, 0.0), 0.0, 10.0, 10.0),
        // Westbound car at y = 3: crosses `short` (x = 20) at t = 1.5 and the y axis
        // at t = 3.5, both right_to_left.
        line(
            "west car",
            Vehicle,
            (30.0, 3.0),
            (-10.0, 0.0),
            0.5,
            6.5,
            10.0,
        ),
        // Eastbound, then jitter of ±0.3 m around x = 0 (inside the 0.5 m band), then
        // on: one crossing, where the path first meets the line after the last sample
        // left of the band: between (1003, −0.6) and (1004, 0.3), at t = 1003 + 2/3.
        through(
            "jitter",
            Pedestrian,
            &[
                (1000.0, -2.0, 10.0),
                (1001.0, -1.5, 10.0),
                (1002.0, -1.0, 10.0),
                (1003.0, -0.6, 10.0),
                (1004.0, 0.3, 10.0),
                (1005.0, -0.3, 10.0),
                (1006.0, 0.3, 10.0),
                (1007.0, -0.3, 10.0),
                (1008.0, 1.0, 10.0),
                (1009.0, 2.0, 10.0),
            ],
        ),
        // Over and back: left_to_right at 1103, right_to_left at 1109.
        through(
            "back and forth",
            Pedestrian,
            &[
                (1100.0, -3.0, -5.0),
                (1106.0, 3.0, -5.0),
                (1112.0, -3.0, -5.0),
            ],
        ),
        // Round the north end of the y axis (y = 25 > 20): changes side, no crossing.
        line(
            "round the end",
            Pedestrian,
            (-2.0, 25.0),
            (1.0, 0.0),
            1200.0,
            1204.0,
            10.0,
        ),
    ];
    let (_d, mut store) = store_with(&tracks);
    let site = SiteGeometry::from_toml(LINES_SITE, "lines site").unwrap();
    let report = derive_site(&mut store, &FormulaParams::default(), &site);
    let start = starts(&store);
    let id_at = |t: f64| *start.iter().find(|(_, t0)| close(**t0, t, 1e-6)).unwrap().0;

    let c = query(
        &store,
        "SELECT line, object_id, class, direction, t_s, x_m, y_m FROM line_crossings \
         ORDER BY line, t_s",
    );
    let rows: Vec<(String, i64, String)> = (0..i64s(&c, "object_id").len())
        .map(|k| {
            (
                strs(&c, "line")[k].clone(),
                i64s(&c, "object_id")[k],
                strs(&c, "direction")[k].clone(),
            )
        })
        .collect();
    let row = |l: &str, id: i64, d: &str| (l.to_owned(), id, d.to_owned());
    assert_eq!(
        rows,
        vec![
            row("short", id_at(0.5), "right_to_left"),
            row("y axis", id_at(0.5), "right_to_left"),
            row("y axis", id_at(0.0), "left_to_right"),
            row("y axis", id_at(1000.0), "left_to_right"),
            row("y axis", id_at(1100.0), "left_to_right"),
            row("y axis", id_at(1100.0), "right_to_left"),
        ]
    );
    let t = f64s(&c, "t_s");
    let expected_t = [1.5, 3.5, 5.0, 1003.0 + 2.0 / 3.0, 1103.0, 1109.0];
    for (k, e) in expected_t.iter().enumerate() {
        assert!(
            close(t[k].unwrap(), *e, 1e-6),
            "crossing {k} at {:?}, expected {e}",
            t[k]
        );
    }
    let (x, y) = (f64s(&c, "x_m"), f64s(&c, "y_m"));
    assert!(close(x[3].unwrap(), 0.0, 1e-9) && close(y[3].unwrap(), 10.0, 1e-9));

    let n = query(
        &store,
        "SELECT line, class, direction, interval_start_s, users, crossings FROM line_counts \
         ORDER BY line, interval_start_s, class, direction",
    );
    let counts: Vec<(String, String, String, i64, i64, i64)> = (0..i64s(&n, "users").len())
        .map(|k| {
            (
                strs(&n, "line")[k].clone(),
                strs(&n, "class")[k].clone(),
                strs(&n, "direction")[k].clone(),
                i64s(&n, "interval_start_s")[k],
                i64s(&n, "users")[k],
                i64s(&n, "crossings")[k],
            )
        })
        .collect();
    let r = |l: &str, c: &str, d: &str, i: i64, u: i64, n: i64| {
        (l.to_owned(), c.to_owned(), d.to_owned(), i, u, n)
    };
    assert_eq!(
        counts,
        vec![
            r("short", "vehicle", "right_to_left", 0, 1, 1),
            r("y axis", "pedestrian", "left_to_right", 0, 1, 1),
            r("y axis", "vehicle", "right_to_left", 0, 1, 1),
            // The jittering pedestrian once, the back-and-forth one once each way.
            r("y axis", "pedestrian", "left_to_right", 900, 2, 2),
            r("y axis", "pedestrian", "right_to_left", 900, 1, 1),
        ]
    );

    // A moved line is a new formula version, derived from the same log (no new run):
    // `short` now spans y 5…10, which the car at y = 3 passes by.
    let runs = store.runs().unwrap().len();
    let moved = SiteGeometry::from_toml(
        &LINES_SITE.replace("from = [20.0, -5.0]", "from = [20.0, 10.0]"),
        "moved line",
    )
    .unwrap();
    assert_ne!(moved.sha256(), site.sha256());
    let v2 = derive_site(&mut store, &FormulaParams::default(), &moved);
    assert!(v2.new_formula_set && v2.formula_version == report.formula_version + 1);
    assert_eq!(store.runs().unwrap().len(), runs, "re-derivation only");
    let per_version = query(
        &store,
        "SELECT formula_version, count(*) AS n FROM line_counts_all WHERE line = 'short' \
         GROUP BY formula_version ORDER BY formula_version",
    );
    assert_eq!(
        i64s(&per_version, "formula_version"),
        vec![report.formula_version]
    );
}

#[test]
fn conflicts_are_labelled_with_their_conflict_area() {
    // Two crossing near misses (PET 0.8 s, no TTC, as in the four-leg scene): one
    // at (3, −3) inside the box, one at (43, 37) outside it.
    let tracks = vec![
        polyline("in e", Vehicle, &[(-50.0, -3.0), (50.0, -3.0)], 10.0, 38.6),
        polyline("in n", Vehicle, &[(3.0, -50.0), (3.0, 50.0)], 10.0, 40.0),
        polyline(
            "out e",
            Vehicle,
            &[(-10.0, 37.0), (90.0, 37.0)],
            10.0,
            1138.6,
        ),
        polyline(
            "out n",
            Vehicle,
            &[(43.0, -10.0), (43.0, 90.0)],
            10.0,
            1140.0,
        ),
    ];
    let (_d, mut store) = store_with(&tracks);
    let site = SiteGeometry::from_toml(LINES_SITE, "lines site").unwrap();
    derive_site(&mut store, &FormulaParams::default(), &site);
    let c = query(
        &store,
        "SELECT type, x_m, y_m, coalesce(zone, '-') AS zone, pet_s FROM conflicts ORDER BY t_s",
    );
    assert_eq!(strs(&c, "type"), vec!["crossing", "crossing"]);
    assert_eq!(strs(&c, "zone"), vec!["box", "-"]);
    let (x, y) = (f64s(&c, "x_m"), f64s(&c, "y_m"));
    assert!(close(x[0].unwrap(), 3.0, 1e-6) && close(y[0].unwrap(), -3.0, 1e-6));
    assert!(close(x[1].unwrap(), 43.0, 1e-6) && close(y[1].unwrap(), 37.0, 1e-6));
    let z = query(
        &store,
        "SELECT zone, interval_start_s, type, severity, conflicts FROM zone_conflict_counts",
    );
    assert_eq!(strs(&z, "zone"), vec!["box"]);
    assert_eq!(i64s(&z, "interval_start_s"), vec![0]);
    assert_eq!(strs(&z, "type"), vec!["crossing"]);
    assert_eq!(strs(&z, "severity"), vec!["serious"]);
    assert_eq!(i64s(&z, "conflicts"), vec![1]);
}
