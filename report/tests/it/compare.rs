//! `report compare` against hand-built formula versions whose differences are known.

use crosswatch_report::{CompareOptions, Comparison, compare};

use crate::*;

/// Two pedestrians walking side by side 1.2 m apart (objects 1, 2: within the 1.5 m
/// collision distance, outside the 1 m PET distance), and far away the thesis near
/// miss: a pedestrian (3) north at 1.5 m/s crossing (0, 200) at 4.05 s, a car (4)
/// east at 10 m/s crossing it at 5.55 s (PET 1.5 s at the crossing point, 0.9 s with
/// the sampled zone at 10 Hz).
fn scene() -> Vec<ImportedTrack> {
    vec![
        line(
            "walker a",
            Pedestrian,
            (0.0, 0.0),
            (1.3, 0.0),
            T0,
            20.0,
            10.0,
        ),
        line(
            "walker b",
            Pedestrian,
            (0.0, 1.2),
            (1.3, 0.0),
            T0,
            20.0,
            10.0,
        ),
        line("ped", Pedestrian, (0.0, 193.925), (0.0, 1.5), T0, 8.0, 10.0),
        line("car", Vehicle, (-55.5, 200.0), (10.0, 0.0), T0, 8.0, 10.0),
    ]
}

/// Versions: 1 the defaults (radius 60 m, for the car 55 m away); 2 = 1 with
/// approaching-only TTC; 3 = 2 with the sampled-zone PET; 4 = 1 with pedestrian
/// pyramid thresholds so low that every pedestrian instant is fatal/injury.
fn versions() -> (tempfile::TempDir, Store, Session) {
    let (d, mut store) = store_with(&[("x", scene())]);
    let rt = rt();
    let mut p = FormulaParams::default();
    p.set("interactions.radius_m", "60").unwrap();
    let mut sets = vec![p.clone()];
    p.set("ttc.approaching_only", "true").unwrap();
    sets.push(p.clone());
    p.set("pet.method", "sampled_zone").unwrap();
    sets.push(p);
    let mut low = sets[0].clone();
    low.set("risk.levels.pedestrian", "0.1,0.2,0.3").unwrap();
    sets.push(low);
    for (k, set) in sets.iter().enumerate() {
        let report = rt
            .block_on(crosswatch_query::derive(&mut store, set, &mut |_| {}))
            .unwrap();
        assert_eq!(report.formula_version, k as i64 + 1);
    }
    let session = rt.block_on(crosswatch_query::open(&store, None)).unwrap();
    (d, store, session)
}

fn compared(session: &Session, from: i64, to: i64) -> Comparison {
    rt().block_on(compare(
        session,
        &CompareOptions {
            from_version: from,
            to_version: to,
            site: Some("x".into()),
            movers: 10,
        },
    ))
    .unwrap()
}

#[test]
fn compare_reports_exactly_what_hand_built_versions_change() {
    let (_d, _store, session) = versions();

    // 1 → 2: the walking pair loses its TTC (0 at every instant), nothing else moves.
    let c = compared(&session, 1, 2);
    let params: Vec<(&str, &str, &str)> = c
        .parameters
        .iter()
        .map(|p| (p.key.as_str(), p.from.as_str(), p.to.as_str()))
        .collect();
    assert_eq!(params, vec![("ttc.approaching_only", "false", "true")]);
    let ttc = &c.movers[0];
    assert_eq!(ttc.metric, "min_ttc_s");
    assert_eq!((ttc.changed, ttc.appeared, ttc.disappeared), (0, 0, 1));
    let m = &ttc.top[0];
    assert_eq!(
        (m.object_a, m.object_b, m.from, m.to),
        (1, 2, Some(0.0), None)
    );
    assert_eq!(c.movers[1].top, vec![], "PET does not depend on TTC");
    assert!(c.rows.iter().all(|r| r.change == 0), "{:?}", c.rows);
    assert!(
        c.rows
            .iter()
            .any(|r| r.name == "interactions" && r.from > 0)
    );
    assert!(c.risk_levels.iter().all(|r| r.change == 0));
    assert!(c.conflicts.is_empty(), "no site views");

    // 2 → 3: the near miss's PET from 1.5 s to 0.9 s, and only that.
    let c = compared(&session, 2, 3);
    assert_eq!(c.parameters.len(), 1);
    assert_eq!(
        (c.parameters[0].key.as_str(), c.parameters[0].from.as_str()),
        ("pet.method", "crossing_point")
    );
    let pet = &c.movers[1];
    assert_eq!(pet.metric, "pet_s");
    assert_eq!((pet.changed, pet.appeared, pet.disappeared), (1, 0, 0));
    let m = &pet.top[0];
    assert_eq!((m.object_a, m.object_b), (3, 4));
    assert!((m.from.unwrap() - 1.5).abs() < 1e-6 && (m.to.unwrap() - 0.9).abs() < 1e-6);
    assert!((m.change().unwrap() + 0.6).abs() < 1e-6);
    assert_eq!(c.movers[0].top, vec![]);

    // 1 → 4: every pedestrian instant that was not fatal/injury becomes so; the car's
    // levels and the number of risk rows stay.
    let c = compared(&session, 1, 4);
    let count = |q: &str| i64s(&sql(&session, q), "n")[0].unwrap();
    let pedestrian_not_fatal = count(
        "SELECT count(*) AS n FROM risk_all WHERE formula_version = 1 AND class = 'pedestrian' \
         AND level <> 'fatal_injury'",
    );
    assert!(pedestrian_not_fatal > 100);
    let level = |name: &str| c.risk_levels.iter().find(|l| l.name == name).cloned();
    let fatal = level("fatal_injury").unwrap();
    assert_eq!(fatal.change, pedestrian_not_fatal);
    let total = |f: fn(&crosswatch_report::CountChange) -> u64| -> u64 {
        c.risk_levels.iter().map(f).sum()
    };
    assert_eq!(total(|l| l.from), total(|l| l.to));
    let ranks: Vec<&str> = c.risk_levels.iter().map(|l| l.name.as_str()).collect();
    let mut sorted = ranks.clone();
    sorted.sort_by_key(|n| n.parse::<crosswatch_schema::RiskLevel>().unwrap().rank());
    assert_eq!(ranks, sorted, "lowest level first");
    let encounters: u64 = c.encounter_levels.iter().map(|l| l.to).sum();
    assert_eq!(
        encounters,
        c.encounter_levels.iter().map(|l| l.from).sum::<u64>()
    );

    // The Markdown and JSON carry the same figures.
    let c = compared(&session, 1, 2);
    let md = c.to_markdown();
    assert!(md.contains("# Formula version 1 → 2, site x"), "{md}");
    assert!(
        md.contains("| `ttc.approaching_only` | false | true |"),
        "{md}"
    );
    assert!(
        md.contains("min_ttc_s (0 changed, 0 appeared, 1 disappeared)"),
        "{md}"
    );
    assert!(
        md.contains("| x | 1 | 2 | pedestrian / pedestrian | 0.000 | – | – |"),
        "{md}"
    );
    let json = c.to_json();
    assert_eq!(json["movers"][0]["disappeared"], 1);
    assert_eq!(json["parameters"][0]["key"], "ttc.approaching_only");
}

#[test]
fn compare_refuses_a_version_that_is_not_there() {
    let (_d, _store, session) = derived(&[("x", scene())]);
    let err = rt()
        .block_on(compare(
            &session,
            &CompareOptions {
                from_version: 1,
                to_version: 9,
                site: None,
                movers: 5,
            },
        ))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("formula version 9") && err.contains("not in the log"),
        "{err}"
    );
}

/// Rows per view come from the manifests and risk levels from the daily
/// `risk_levels`: both equal a count over every row. A partition derived before
/// `risk_levels` existed is counted from its instants, and the next derive of its
/// version adds the view.
#[test]
fn compare_counts_from_manifests_and_daily_levels_equal_a_scan_of_every_row() {
    let (_d, mut store, session) = versions();
    let dir = store.dir().to_path_buf();
    let scan = |session: &Session, c: &Comparison| {
        for r in &c.rows {
            for (v, n) in [(1, r.from), (4, r.to)] {
                let q = format!(
                    "SELECT count(*) AS n FROM {}_all WHERE formula_version = {v} AND site = 'x'",
                    r.name
                );
                assert_eq!(
                    i64s(&sql(session, &q), "n")[0],
                    Some(n as i64),
                    "{} v{v}",
                    r.name
                );
            }
        }
        let q = "SELECT level, sum(CASE WHEN formula_version = 1 THEN 1 ELSE 0 END) AS n_from, \
                 sum(CASE WHEN formula_version = 4 THEN 1 ELSE 0 END) AS n_to \
                 FROM risk_all WHERE formula_version IN (1, 4) AND site = 'x' GROUP BY level";
        let b = sql(session, q);
        let (levels, from, to) = (strs(&b, "level"), i64s(&b, "n_from"), i64s(&b, "n_to"));
        assert_eq!(levels.len(), c.risk_levels.len());
        for (k, level) in levels.iter().enumerate() {
            let got = c.risk_levels.iter().find(|l| &l.name == level).unwrap();
            assert_eq!(
                (Some(got.from as i64), Some(got.to as i64)),
                (from[k], to[k]),
                "{level}"
            );
        }
    };
    let c = compared(&session, 1, 4);
    assert!(c.rows.iter().any(|r| r.name == "risk_levels" && r.from > 0));
    assert!(c.risk_levels.iter().any(|l| l.change != 0));
    scan(&session, &c);

    // Version 1's partitions as an older crosswatch wrote them: no `risk_levels`.
    let mut removed = 0;
    for mut p in crosswatch_store::derived_partitions(&dir).unwrap() {
        if p.formula_version != Some(1) {
            continue;
        }
        for f in p.files.iter().filter(|f| f.view == "risk_levels") {
            std::fs::remove_file(dir.join(&f.path)).unwrap();
            removed += 1;
        }
        p.files.retain(|f| f.view != "risk_levels");
        crosswatch_store::publish_derived_partition(&dir, &p).unwrap();
    }
    assert!(removed > 0);
    let old = rt().block_on(crosswatch_query::open(&store, None)).unwrap();
    let without = compared(&old, 1, 4);
    assert_eq!(
        without.risk_levels, c.risk_levels,
        "counted from every instant"
    );
    assert_eq!(without.movers, c.movers);

    // Deriving version 1 again derives exactly those partitions, adding the view.
    let mut p = FormulaParams::default();
    p.set("interactions.radius_m", "60").unwrap();
    let report = rt()
        .block_on(crosswatch_query::derive(&mut store, &p, &mut |_| {}))
        .unwrap();
    assert_eq!((report.formula_version, report.new_formula_set), (1, false));
    assert_eq!(report.partitions_derived.len(), removed);
    let renewed = rt().block_on(crosswatch_query::open(&store, None)).unwrap();
    assert_eq!(
        renewed.partitions_with("risk_levels", 1),
        renewed.partitions_with("risk", 1)
    );
    assert_eq!(compared(&renewed, 1, 4), c);
}

/// Random road users converging on the origin: each starts 15–35 m out and heads
/// for a point within 4 m of it at 1–10 m/s for up to 6 s at 10 Hz, over the 20 s
/// from `t_s`, so that many pairs meet and many are on a collision course.
fn random_scene(rng: &mut rand::rngs::StdRng, tracks: usize, t_s: f64) -> Vec<ImportedTrack> {
    use rand::Rng;
    (0..tracks)
        .map(|k| {
            let t0 = t_s + f64::from(rng.random_range(0..200)) / 10.0;
            let n = rng.random_range(2..60);
            let (bearing, r) = (
                rng.random_range(0.0..std::f64::consts::TAU),
                rng.random_range(15.0..35.0),
            );
            let (mut x, mut y) = (r * bearing.cos(), r * bearing.sin());
            let (gx, gy) = (rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0));
            let speed = rng.random_range(1.0..10.0);
            let d = (gx - x).hypot(gy - y);
            let (vx, vy) = (speed * (gx - x) / d, speed * (gy - y) / d);
            let points = (0..n)
                .map(|i| {
                    x += vx * 0.1 + rng.random_range(-0.1..0.1);
                    y += vy * 0.1 + rng.random_range(-0.1..0.1);
                    crosswatch_schema::GroundSample {
                        t_s: t0 + f64::from(i) / 10.0,
                        x_m: x,
                        y_m: y,
                    }
                })
                .collect();
            ImportedTrack {
                source_track_id: k.to_string(),
                class: crosswatch_schema::RoadUserClass::ALL[k % 4],
                points,
            }
        })
        .collect()
}

/// The movers as one SQL statement: each pair's lowest value per version by GROUP BY
/// over its five columns, ranked by ORDER BY (the formulation the streamed pass
/// replaced).
fn movers_by_sql(
    session: &Session,
    (metric, view, present): (&str, &str, &str),
    site: Option<&str>,
    (a, b): (i64, i64),
    limit: usize,
) -> crosswatch_report::Movers {
    let site = site.map_or("true".to_owned(), |s| format!("site = '{s}'"));
    let joined = format!(
        "SELECT site, run_key_a, object_a, run_key_b, object_b, \
                min(class_a) AS class_a, min(class_b) AS class_b, \
                min(CASE WHEN formula_version = {a} THEN {metric} END) AS value_from, \
                min(CASE WHEN formula_version = {b} THEN {metric} END) AS value_to \
         FROM {view}_all WHERE formula_version IN ({a}, {b}) AND {site} AND {present} \
         GROUP BY site, run_key_a, object_a, run_key_b, object_b"
    );
    let moved = format!("SELECT * FROM ({joined}) WHERE value_from IS DISTINCT FROM value_to");
    let n = |filter: &str| {
        let q = format!("SELECT count(*) AS n FROM ({moved}) WHERE {filter}");
        i64s(&sql(session, &q), "n")[0].unwrap() as u64
    };
    let top = sql(
        session,
        &format!(
            "{moved} ORDER BY CASE WHEN value_from IS NULL OR value_to IS NULL THEN 0 ELSE 1 END, \
                      CASE WHEN value_from IS NULL OR value_to IS NULL \
                           THEN coalesce(value_from, value_to) \
                           ELSE -abs(value_to - value_from) END, \
                      object_a, object_b, site, run_key_a, run_key_b \
             LIMIT {limit}"
        ),
    );
    let (sites, class_a, class_b) = (
        strs(&top, "site"),
        strs(&top, "class_a"),
        strs(&top, "class_b"),
    );
    let (object_a, object_b) = (i64s(&top, "object_a"), i64s(&top, "object_b"));
    let (from, to) = (f64s(&top, "value_from"), f64s(&top, "value_to"));
    crosswatch_report::Movers {
        metric: metric.to_owned(),
        changed: n("value_from IS NOT NULL AND value_to IS NOT NULL"),
        appeared: n("value_from IS NULL"),
        disappeared: n("value_to IS NULL"),
        top: (0..sites.len())
            .map(|k| crosswatch_report::Mover {
                site: sites[k].clone(),
                object_a: object_a[k].unwrap(),
                object_b: object_b[k].unwrap(),
                class_a: class_a[k].clone(),
                class_b: class_b[k].clone(),
                from: from[k],
                to: to[k],
            })
            .collect(),
    }
}

/// The streamed movers equal the SQL GROUP BY and ORDER BY, on random scenes of two
/// sites, one with two runs (one across midnight), between versions that change TTC, PET and which pairs
/// interact at all, in both directions, per site and over all.
#[test]
fn streamed_movers_equal_the_sql_grouping_and_order() {
    use rand::SeedableRng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(17);
    let runs: Vec<(&str, Vec<ImportedTrack>)> = vec![
        ("x", random_scene(&mut rng, 40, T0)),
        // Across midnight (T0 is 22:00 UTC): the run's pairs are in two partitions.
        ("x", random_scene(&mut rng, 35, T0 + 7_200.0 - 10.0)),
        ("y", random_scene(&mut rng, 30, T0)),
    ];
    let (_d, mut store) = store_with(&runs);
    let rt = rt();
    let mut p = FormulaParams::default();
    let mut sets = vec![p.clone()];
    p.set("ttc.collision_distance_m", "2.5").unwrap();
    p.set("pet.method", "sampled_zone").unwrap();
    sets.push(p);
    let mut near = FormulaParams::default();
    near.set("interactions.radius_m", "8").unwrap();
    near.set("pet.max_s", "3").unwrap();
    sets.push(near);
    for set in &sets {
        rt.block_on(crosswatch_query::derive(&mut store, set, &mut |_| {}))
            .unwrap();
    }
    let session = rt.block_on(crosswatch_query::open(&store, None)).unwrap();
    // Per metric: pairs changed, appeared, disappeared, over every case.
    let mut moved = [[0u64; 3]; 2];
    for (a, b) in [(1, 2), (2, 1), (1, 3), (3, 2), (2, 2)] {
        for site in [None, Some("x")] {
            for limit in [1, 7, 100_000] {
                let c = rt
                    .block_on(compare(
                        &session,
                        &CompareOptions {
                            from_version: a,
                            to_version: b,
                            site: site.map(str::to_owned),
                            movers: limit,
                        },
                    ))
                    .unwrap();
                for (k, metric) in [
                    ("min_ttc_s", "encounters", "min_ttc_s IS NOT NULL"),
                    ("pet_s", "pet", "true"),
                ]
                .into_iter()
                .enumerate()
                {
                    let want = movers_by_sql(&session, metric, site, (a, b), limit);
                    assert_eq!(c.movers[k], want, "{} {a} → {b} {site:?} {limit}", metric.0);
                    for (total, n) in
                        moved[k]
                            .iter_mut()
                            .zip([want.changed, want.appeared, want.disappeared])
                    {
                        *total += n;
                    }
                }
            }
        }
    }
    // The scenes really move pairs in each way, many more than the 7 listed.
    assert!(moved.iter().flatten().all(|&n| n > 50), "{moved:?}");
}
