//! Summary figures against the same aggregates computed by independent SQL.

use std::collections::BTreeMap;

use crosswatch_report::{Summary, summary};

use crate::*;

fn crossroads_summary() -> (tempfile::TempDir, Store, Session, Summary) {
    let (d, store, session) = derived(&[("crossroads", crossroads()), ("star", star())]);
    let s = rt()
        .block_on(summary(&session, "crossroads", 900.0))
        .unwrap();
    (d, store, session, s)
}

#[test]
fn counts_and_dominant_class_match_the_counts_view() {
    let (_d, _store, session, s) = crossroads_summary();
    assert_eq!(s.site, "crossroads");
    assert_eq!(s.formula_version, 1);
    // The counts view (default counts.interval_s = 900) has the same figures.
    let b = sql(
        &session,
        "SELECT interval_start_s, class, users, observations FROM counts WHERE site = 'crossroads'",
    );
    let (start, class, users, obs) = (
        f64s(&b, "interval_start_s"),
        strs(&b, "class"),
        i64s(&b, "users"),
        i64s(&b, "observations"),
    );
    let mut from_view: BTreeMap<(i64, String), (u64, u64)> = BTreeMap::new();
    for k in 0..start.len() {
        from_view.insert(
            (start[k].unwrap() as i64, class[k].clone()),
            (users[k].unwrap() as u64, obs[k].unwrap() as u64),
        );
    }
    let mut from_summary = BTreeMap::new();
    for iv in &s.intervals {
        for c in &iv.counts {
            if c.observations > 0 {
                from_summary.insert(
                    (iv.interval_start_s as i64, c.class.to_string()),
                    (c.users, c.observations),
                );
            } else {
                assert_eq!(c.users, 0);
            }
        }
        assert_eq!(
            iv.interval_start_utc,
            crosswatch_report::utc(iv.interval_start_s)
        );
    }
    assert_eq!(from_summary, from_view);
    // 30 minutes from a multiple of 900 s.
    assert_eq!(s.intervals.len(), 2);
    assert_eq!(s.intervals[0].interval_start_s, T0);
    assert_eq!(s.intervals[0].interval_start_utc, "2023-11-14T22:00:00Z");

    // Totals and the dominant class.
    let b = sql(
        &session,
        "SELECT class, count(DISTINCT object_id) AS users, count(*) AS n FROM positions \
         WHERE site = 'crossroads' GROUP BY class ORDER BY users DESC",
    );
    let (cls, users, n) = (strs(&b, "class"), i64s(&b, "users"), i64s(&b, "n"));
    for k in 0..cls.len() {
        let t = s
            .totals
            .iter()
            .find(|t| t.class.to_string() == cls[k])
            .unwrap();
        assert_eq!(
            (t.users, t.observations),
            (users[k].unwrap() as u64, n[k].unwrap() as u64)
        );
    }
    assert_eq!(s.dominant_class.unwrap().to_string(), cls[0]);
    assert_eq!(
        s.dominant_class,
        Some(Vehicle),
        "40 vehicles, 33 pedestrians"
    );
    // Per interval, the dominant class is the one with most users.
    for iv in &s.intervals {
        let best = iv.counts.iter().map(|c| c.users).max().unwrap();
        let d = iv.dominant_class.unwrap();
        assert_eq!(iv.counts.iter().find(|c| c.class == d).unwrap().users, best);
    }
}

#[test]
fn speed_percentiles_match_an_order_statistics_query() {
    let (_d, _store, session, s) = crossroads_summary();
    // Linear interpolation between order statistics, written with window functions
    // (no percentile aggregate).
    let q = |p: f64| {
        format!(
            "WITH s AS (SELECT class, speed_mps, \
                    row_number() OVER (PARTITION BY class ORDER BY speed_mps) - 1 AS i, \
                    count(*) OVER (PARTITION BY class) AS n \
                  FROM speeds WHERE site = 'crossroads' AND speed_mps IS NOT NULL) \
             SELECT class, \
                    max(CASE WHEN i = floor({p} * (n - 1)) THEN speed_mps END) AS lo, \
                    max(CASE WHEN i = ceil({p} * (n - 1)) THEN speed_mps END) AS hi, \
                    max({p} * (n - 1) - floor({p} * (n - 1))) AS f, max(n) AS n \
             FROM s GROUP BY class"
        )
    };
    assert_eq!(s.speeds.len(), 4);
    for (p, pick) in [(0.15, 0usize), (0.5, 1), (0.85, 2)] {
        let b = sql(&session, &q(p));
        let (cls, lo, hi, f, n) = (
            strs(&b, "class"),
            f64s(&b, "lo"),
            f64s(&b, "hi"),
            f64s(&b, "f"),
            i64s(&b, "n"),
        );
        for k in 0..cls.len() {
            let want = lo[k].unwrap() + (hi[k].unwrap() - lo[k].unwrap()) * f[k].unwrap();
            let sp = s
                .speeds
                .iter()
                .find(|x| x.class.to_string() == cls[k])
                .unwrap();
            let got = [sp.p15_mps, sp.p50_mps, sp.p85_mps][pick];
            assert!(
                (got - want).abs() < 1e-9,
                "{} p{p}: {got} vs {want}",
                cls[k]
            );
            assert_eq!(sp.samples, n[k].unwrap() as u64);
        }
    }
    // By construction: every vehicle drives at exactly 10 m/s, every heavy vehicle at 8.
    let v = s.speeds.iter().find(|x| x.class == Vehicle).unwrap();
    for p in [v.p15_mps, v.p50_mps, v.p85_mps] {
        assert!((p - 10.0).abs() < 1e-9, "{p}");
    }
    let h = s.speeds.iter().find(|x| x.class == HeavyVehicle).unwrap();
    assert!((h.p50_mps - 8.0).abs() < 1e-9);
}

#[test]
fn risk_levels_and_critical_events_match_sql() {
    let (_d, _store, session, s) = crossroads_summary();
    let b = sql(
        &session,
        "SELECT class, level, count(*) AS n, count(DISTINCT object_id) AS users FROM risk \
         WHERE site = 'crossroads' GROUP BY class, level",
    );
    let (cls, lvl, n, users) = (
        strs(&b, "class"),
        strs(&b, "level"),
        i64s(&b, "n"),
        i64s(&b, "users"),
    );
    assert_eq!(s.risk_levels.len(), cls.len());
    for k in 0..cls.len() {
        let r = s
            .risk_levels
            .iter()
            .find(|r| r.class.to_string() == cls[k] && r.level.as_str() == lvl[k])
            .unwrap();
        assert_eq!(
            (r.observations, r.users),
            (n[k].unwrap() as u64, users[k].unwrap() as u64)
        );
    }
    // Ordered by class, then level from none to fatal_injury.
    let order: Vec<(RoadUserClass, usize)> = s
        .risk_levels
        .iter()
        .map(|r| (r.class, r.level.rank()))
        .collect();
    let mut sorted = order.clone();
    sorted.sort();
    assert_eq!(order, sorted);

    // Every interaction is counted once, at one level.
    let b = sql(
        &session,
        "SELECT count(*) AS n, count(DISTINCT concat(CAST(object_a AS VARCHAR), '-', CAST(object_b AS VARCHAR))) AS pairs \
         FROM interactions WHERE site = 'crossroads'",
    );
    assert!(s.interactions > 0);
    assert_eq!(s.interactions, i64s(&b, "n")[0].unwrap() as u64);
    assert_eq!(s.interacting_pairs, i64s(&b, "pairs")[0].unwrap() as u64);
    // The highest-level pair-instants: both users' levels looked up by hand (at the
    // same instant to the millisecond, as interactions pair them).
    let b = sql(
        &session,
        "WITH i AS (SELECT object_a, object_b, round(t_s * 1000.0) AS t_ms FROM interactions \
                    WHERE site = 'crossroads'), \
              r AS (SELECT object_id, round(t_s * 1000.0) AS t_ms, level FROM risk) \
         SELECT count(*) AS n FROM i JOIN r ra ON ra.object_id = i.object_a AND ra.t_ms = i.t_ms \
         WHERE ra.level = 'fatal_injury' \
         UNION ALL \
         SELECT count(*) AS n FROM i JOIN r rb ON rb.object_id = i.object_b AND rb.t_ms = i.t_ms \
         LEFT JOIN r ra ON ra.object_id = i.object_a AND ra.t_ms = i.t_ms \
         WHERE rb.level = 'fatal_injury' AND (ra.level IS NULL OR ra.level <> 'fatal_injury')",
    );
    let fatal: i64 = i64s(&b, "n").iter().map(|v| v.unwrap()).sum();
    let got = s
        .interactions_by_level
        .iter()
        .find(|l| l.level == Some(crosswatch_schema::RiskLevel::FatalInjury))
        .map_or(0, |l| l.pair_instants);
    assert_eq!(got, fatal as u64);

    // Lowest TTC: the minimum over interactions, ascending, one event per pair.
    let b = sql(
        &session,
        "SELECT min(ttc_s) AS m FROM interactions WHERE site = 'crossroads'",
    );
    assert!(!s.lowest_ttc.is_empty());
    assert_eq!(s.lowest_ttc[0].ttc_s, f64s(&b, "m")[0].unwrap());
    let pairs: std::collections::BTreeSet<_> = s
        .lowest_ttc
        .iter()
        .map(|e| (e.object_a, e.object_b))
        .collect();
    assert_eq!(pairs.len(), s.lowest_ttc.len());
    assert!(s.lowest_ttc.windows(2).all(|w| w[0].ttc_s <= w[1].ttc_s));
    let e = &s.lowest_ttc[0];
    let b = sql(
        &session,
        &format!(
            "SELECT min(ttc_s) AS m FROM interactions WHERE object_a = {} AND object_b = {} AND t_s = {:?}",
            e.object_a, e.object_b, e.t_s
        ),
    );
    assert_eq!(f64s(&b, "m")[0], Some(e.ttc_s), "the event is a real row");

    // Lowest PET: the minimum of the pet view; the scene's designed conflicts are
    // pedestrians 1.5–2.7 s behind a car.
    let b = sql(
        &session,
        "SELECT min(pet_s) AS m FROM pet WHERE site = 'crossroads'",
    );
    assert!(!s.lowest_pet.is_empty());
    assert_eq!(s.lowest_pet[0].pet_s, f64s(&b, "m")[0].unwrap());
    assert!(s.lowest_pet.windows(2).all(|w| w[0].pet_s <= w[1].pet_s));
    assert_eq!(s.lowest_pet.len(), 5);
}

#[test]
fn markdown_csv_and_json_carry_the_same_figures() {
    let (_d, _store, _session, s) = crossroads_summary();
    let (_keep, dir) = samples_dir();
    let md = s.to_markdown();
    let csv = s.to_csv();
    let json = s.to_json();
    std::fs::write(dir.join("crossroads_summary.md"), &md).unwrap();
    std::fs::write(dir.join("crossroads_summary.csv"), &csv).unwrap();
    std::fs::write(
        dir.join("crossroads_summary.json"),
        serde_json::to_string_pretty(&json).unwrap(),
    )
    .unwrap();

    assert!(md.starts_with("# Site summary: crossroads"));
    assert!(md.contains("Dominant class: vehicle."));
    assert!(md.contains("| 2023-11-14T22:00:00Z |"));

    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(crosswatch_report::CSV_HEADER));
    let ncol = crosswatch_report::CSV_HEADER.split(',').count();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == ncol));
    let vehicle_users = rows
        .iter()
        .find(|r| r[0] == "total" && r[3] == "vehicle" && r[10] == "users")
        .unwrap();
    assert_eq!(vehicle_users[11], "40");
    let p85 = rows
        .iter()
        .find(|r| r[0] == "speed" && r[3] == "pedestrian" && r[10] == "p85_mps")
        .unwrap();
    let sp = s.speeds.iter().find(|x| x.class == Pedestrian).unwrap();
    assert_eq!(p85[11].parse::<f64>().unwrap(), sp.p85_mps);

    assert_eq!(json["dominant_class"], "vehicle");
    assert_eq!(
        json["intervals"].as_array().unwrap().len(),
        s.intervals.len()
    );
    assert_eq!(
        json["speeds"][0]["p50_mps"].as_f64(),
        Some(s.speeds[0].p50_mps)
    );
    assert_eq!(
        json["lowest_pet"][0]["pet_s"].as_f64(),
        Some(s.lowest_pet[0].pet_s)
    );
}

#[test]
fn unknown_site_and_bad_interval_are_refused() {
    let (_d, _store, session) = derived(&[("star", star())]);
    let e = rt()
        .block_on(summary(&session, "elsewhere", 900.0))
        .unwrap_err();
    assert!(
        e.to_string().contains("elsewhere") && e.to_string().contains("star"),
        "{e}"
    );
    let e = rt().block_on(summary(&session, "star", 0.0)).unwrap_err();
    assert!(e.to_string().contains("interval_s"), "{e}");
    let e = rt().block_on(summary(&session, "star", 1e-3)).unwrap_err();
    assert!(e.to_string().contains("intervals"), "{e}");
}
