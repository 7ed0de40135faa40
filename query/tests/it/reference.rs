//! The Rust per-instant pass (`interactions`, `risk`) equals the SQL formulation it
//! replaced, on random scenes. The SQL below is that formulation, unchanged: a
//! grid-cell equi-join for the interactions and a per-instant self-join for the
//! weighted distance, run by DataFusion over the derived `speeds`.

use crosswatch_schema::{
    FormulaParams, GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind,
};
use crosswatch_store::Store;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::*;

/// A float literal DataFusion reads as Float64.
fn lit(v: f64) -> String {
    format!("CAST({v:?} AS DOUBLE)")
}

/// The 3×3 neighbourhood of a grid cell, as a join input.
const NEIGHBOURS: &str =
    "(VALUES (-1,-1),(-1,0),(-1,1),(0,-1),(0,0),(0,1),(1,-1),(1,0),(1,1)) AS o(dx, dy)";

/// Pairs of users observed at the same instant (to the millisecond) within
/// `interactions.radius_m`, found by an equi-join on grid cells of that size and
/// their neighbours: cost grows with nearby pairs, not with all pairs.
fn interactions_sql(p: &FormulaParams, version: i64) -> String {
    let r = lit(p.interactions.radius_m);
    let d = lit(p.ttc.collision_distance_m);
    let h = lit(p.ttc.horizon_s);
    format!(
        "WITH s AS ( \
           SELECT site, object_id, class, t_s, CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms, \
                  x_m, y_m, vx_mps, vy_mps, speed_mps, \
                  CAST(floor(x_m / {r}) AS BIGINT) AS cx, CAST(floor(y_m / {r}) AS BIGINT) AS cy \
           FROM speeds_v), \
         a AS (SELECT s.*, s.cx + o.dx AS ncx, s.cy + o.dy AS ncy FROM s CROSS JOIN {NEIGHBOURS}), \
         pairs AS ( \
           SELECT a.site, a.object_id AS object_a, b.object_id AS object_b, \
                  a.class AS class_a, b.class AS class_b, a.t_s, \
                  sqrt((b.x_m - a.x_m) * (b.x_m - a.x_m) + (b.y_m - a.y_m) * (b.y_m - a.y_m)) AS distance_m, \
                  ttc_cv(b.x_m - a.x_m, b.y_m - a.y_m, b.vx_mps - a.vx_mps, b.vy_mps - a.vy_mps, {d}, {h}) AS ttc_s, \
                  time_to_crossing(a.x_m, a.y_m, a.vx_mps, a.vy_mps, b.x_m, b.y_m, b.vx_mps, b.vy_mps, {h}) AS ttcp_a_s, \
                  time_to_crossing(b.x_m, b.y_m, b.vx_mps, b.vy_mps, a.x_m, a.y_m, a.vx_mps, a.vy_mps, {h}) AS ttcp_b_s, \
                  a.speed_mps AS speed_a_mps, b.speed_mps AS speed_b_mps \
           FROM a JOIN s b ON a.site = b.site AND a.t_ms = b.t_ms AND a.ncx = b.cx AND a.ncy = b.cy \
           WHERE a.object_id < b.object_id) \
         SELECT site, object_a, object_b, class_a, class_b, t_s, distance_m, ttc_s, ttcp_a_s, ttcp_b_s, \
                abs(ttcp_a_s - ttcp_b_s) AS pet_pred_s, \
                severity_index(least(ttcp_a_s, ttcp_b_s), abs(ttcp_a_s - ttcp_b_s)) AS severity, \
                speed_a_mps, speed_b_mps, CAST({version} AS BIGINT) AS formula_version \
         FROM pairs WHERE distance_m <= {r}"
    )
}

/// The thesis's risk factor per user and instant (eqs 5.6–5.8):
/// Φ = θ_s·s[km/h] + θ_d·d + θ_ω·ω + θ_τ·τ + θ_p·p, with d = n / Σ_{i≠j} dist_ij / |5 − ω_i|
/// over the n users observed at that instant, and τ, p the time to the crossing point
/// and predicted PET of the user's most imminent crossing with a user of the other
/// side of the pedestrian / non-pedestrian divide (0 when there is none).
fn risk_sql(p: &FormulaParams, version: i64) -> String {
    let r = &p.risk;
    let weight = |c: RoadUserClass| lit(*r.weight.get(c));
    let level = |c: RoadUserClass| {
        let l = r.levels.get(c);
        format!(
            "risk_level(phi, {}, {}, {})",
            lit(l[0]),
            lit(l[1]),
            lit(l[2])
        )
    };
    use RoadUserClass::*;
    format!(
        "WITH s AS ( \
           SELECT site, object_id, class, t_s, CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms, x_m, y_m, speed_mps, \
                  CASE class WHEN 'pedestrian' THEN {wp} WHEN 'cyclist' THEN {wc} \
                             WHEN 'vehicle' THEN {wv} ELSE {wh} END AS weight \
           FROM speeds_v WHERE speed_mps IS NOT NULL), \
         nb AS ( \
           SELECT a.site, a.object_id, a.t_ms, count(*) + 1 AS n_users, \
                  sum(sqrt((b.x_m - a.x_m) * (b.x_m - a.x_m) + (b.y_m - a.y_m) * (b.y_m - a.y_m)) \
                      / abs(5.0 - b.weight)) AS weighted_sum_m \
           FROM s a JOIN s b ON a.site = b.site AND a.t_ms = b.t_ms AND a.object_id <> b.object_id \
           GROUP BY a.site, a.object_id, a.t_ms), \
         crossing AS ( \
           SELECT site, object_a AS object_id, CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms, \
                  ttcp_a_s AS tau_s, pet_pred_s AS p_s FROM interactions_v \
           WHERE ttcp_a_s IS NOT NULL AND ttcp_b_s IS NOT NULL \
             AND ((class_a = 'pedestrian') <> (class_b = 'pedestrian')) \
           UNION ALL \
           SELECT site, object_b AS object_id, CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms, \
                  ttcp_b_s AS tau_s, pet_pred_s AS p_s FROM interactions_v \
           WHERE ttcp_a_s IS NOT NULL AND ttcp_b_s IS NOT NULL \
             AND ((class_a = 'pedestrian') <> (class_b = 'pedestrian'))), \
         crit AS ( \
           SELECT site, object_id, t_ms, min(tau_s) AS tau_s, first_value(p_s ORDER BY tau_s, p_s) AS p_s \
           FROM crossing GROUP BY site, object_id, t_ms), \
         terms AS ( \
           SELECT s.site, s.object_id, s.class, s.t_s, s.speed_mps * 3.6 AS speed_kmh, \
                  CASE WHEN nb.weighted_sum_m > 0 THEN CAST(nb.n_users AS DOUBLE) / nb.weighted_sum_m \
                       ELSE CAST(0.0 AS DOUBLE) END AS weighted_distance, \
                  coalesce(nb.n_users, 1) AS n_users, s.weight, \
                  coalesce(crit.tau_s, CAST(0.0 AS DOUBLE)) AS tau_s, \
                  coalesce(crit.p_s, CAST(0.0 AS DOUBLE)) AS p_s \
           FROM s LEFT JOIN nb ON s.site = nb.site AND s.object_id = nb.object_id AND s.t_ms = nb.t_ms \
                  LEFT JOIN crit ON s.site = crit.site AND s.object_id = crit.object_id AND s.t_ms = crit.t_ms), \
         phi AS ( \
           SELECT *, {ts} * speed_kmh + {td} * weighted_distance + {tw} * weight \
                     + {tt} * tau_s + {tp} * p_s AS phi FROM terms) \
         SELECT site, object_id, class, t_s, phi, \
                CASE class WHEN 'pedestrian' THEN {lp} WHEN 'cyclist' THEN {lc} \
                           WHEN 'vehicle' THEN {lv} ELSE {lh} END AS level, \
                speed_kmh, weighted_distance, weight, tau_s, p_s, n_users, \
                CAST({version} AS BIGINT) AS formula_version \
         FROM phi",
        wp = weight(Pedestrian),
        wc = weight(Cyclist),
        wv = weight(Vehicle),
        wh = weight(HeavyVehicle),
        ts = lit(r.theta_s),
        td = lit(r.theta_d),
        tw = lit(r.theta_w),
        tt = lit(r.theta_tau),
        tp = lit(r.theta_p),
        lp = level(Pedestrian),
        lc = level(Cyclist),
        lv = level(Vehicle),
        lh = level(HeavyVehicle),
    )
}

/// Tracks with wobble, stops (speed 0: no crossing point), mixed classes, and
/// now and then two samples within one millisecond (one user twice in an instant).
fn scene(rng: &mut StdRng, tracks: usize) -> Vec<ImportedTrack> {
    (0..tracks)
        .map(|k| {
            let t0 = rng.random_range(0..30) as f64 / 10.0;
            let n = rng.random_range(1..50);
            let (mut x, mut y) = (rng.random_range(-40.0..40.0), rng.random_range(-40.0..40.0));
            let stopped = rng.random_bool(0.1);
            let (vx, vy) = if stopped {
                (0.0, 0.0)
            } else {
                (rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0))
            };
            let mut points = Vec::new();
            for i in 0..n {
                if !stopped {
                    x += vx * 0.1 + rng.random_range(-0.2..0.2);
                    y += vy * 0.1 + rng.random_range(-0.2..0.2);
                }
                let t_s = t0 + i as f64 / 10.0;
                points.push(GroundSample {
                    t_s,
                    x_m: x,
                    y_m: y,
                });
                if rng.random_bool(0.03) {
                    points.push(GroundSample {
                        t_s: t_s + 0.0003,
                        x_m: x + 0.01,
                        y_m: y,
                    });
                }
            }
            ImportedTrack {
                source_track_id: k.to_string(),
                class: RoadUserClass::ALL[rng.random_range(0..4)],
                points,
            }
        })
        .collect()
}

/// Two sites with overlapping times, sealed.
fn two_site_store(rng: &mut StdRng) -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    for site in ["north", "south"] {
        let tracks = scene(rng, 30);
        let run = NewRun {
            kind: RunKind::ImportTrajectories,
            site: site.into(),
            camera: None,
            source_path: "generated".into(),
            content_sha256: format!("{site}-{}", rng.random::<u64>()),
            params_json: "{}".into(),
            software_version: "test".into(),
        };
        store.append_trajectory_import(&run, &tracks).unwrap();
    }
    store.seal().unwrap();
    (dir, store)
}

fn assert_same_f64(what: &str, new: &[Option<f64>], old: &[Option<f64>]) {
    assert_eq!(new.len(), old.len(), "{what}: row count");
    for (k, (a, b)) in new.iter().zip(old).enumerate() {
        match (a, b) {
            (Some(a), Some(b)) => assert!(
                (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                "{what} row {k}: {a} vs {b}"
            ),
            (None, None) => {}
            _ => panic!("{what} row {k}: {a:?} vs {b:?}"),
        }
    }
}

#[test]
fn rust_interactions_and_risk_equal_the_sql_formulation() {
    let mut checked_crossings = 0;
    for seed in 0..6u64 {
        let mut rng = StdRng::seed_from_u64(600 + seed);
        let (_d, mut store) = two_site_store(&mut rng);
        let mut params = FormulaParams::default();
        params.interactions.radius_m = rng.random_range(5.0..40.0);
        params.risk.theta_s = rng.random_range(0.1..1.0);
        params.risk.theta_d = rng.random_range(0.5..2.0);
        params.risk.theta_p = rng.random_range(0.5..2.0);
        let report = derive(&mut store, &params);
        let version = report.formula_version;
        let stats = report.instant_stats.expect("derived");
        assert!(stats.interactions <= stats.pairs_examined);

        let (new_i, old_i, new_r, old_r) = rt().block_on(async {
            let s = crosswatch_query::open(&store, None).await.unwrap();
            let run = |sql: String| {
                let ctx = s.ctx.clone();
                async move { crosswatch_query::run_sql(&ctx, &sql).await.unwrap() }
            };
            // A view of the test's own (DDL: not through the read-only `run_sql`).
            s.ctx
                .sql("CREATE VIEW speeds_v AS SELECT * FROM speeds")
                .await
                .unwrap();
            // distance_m breaks ties: two samples of one user in one millisecond pair twice.
            let i_order = "ORDER BY site, object_a, object_b, t_s, distance_m";
            let new_i = run(format!("SELECT * FROM interactions {i_order}")).await;
            let old_i = run(format!(
                "SELECT * FROM ({}) {i_order}",
                interactions_sql(&params, version)
            ))
            .await;
            s.ctx
                .sql(&format!(
                    "CREATE VIEW interactions_v AS {}",
                    interactions_sql(&params, version)
                ))
                .await
                .unwrap();
            let r_order = "ORDER BY site, object_id, t_s";
            let new_r = run(format!("SELECT * FROM risk {r_order}")).await;
            let old_r = run(format!(
                "SELECT * FROM ({}) {r_order}",
                risk_sql(&params, version)
            ))
            .await;
            (new_i, old_i, new_r, old_r)
        });
        let rows = |b: &[arrow::array::RecordBatch]| b.iter().map(|b| b.num_rows()).sum::<usize>();
        assert!(rows(&old_i) > 0, "seed {seed}: the scene has interactions");
        assert_eq!(rows(&new_i) as u64, stats.interactions);
        assert_eq!(rows(&new_r) as u64, stats.risk_rows);
        for col in ["site", "class_a", "class_b"] {
            assert_eq!(strs(&new_i, col), strs(&old_i, col), "seed {seed}: {col}");
        }
        for col in ["object_a", "object_b", "formula_version"] {
            assert_eq!(i64s(&new_i, col), i64s(&old_i, col), "seed {seed}: {col}");
        }
        for col in [
            "t_s",
            "distance_m",
            "ttc_s",
            "ttcp_a_s",
            "ttcp_b_s",
            "pet_pred_s",
            "severity",
            "speed_a_mps",
            "speed_b_mps",
        ] {
            assert_same_f64(
                &format!("seed {seed}: interactions.{col}"),
                &f64s(&new_i, col),
                &f64s(&old_i, col),
            );
        }
        for col in ["site", "class", "level"] {
            assert_eq!(strs(&new_r, col), strs(&old_r, col), "seed {seed}: {col}");
        }
        for col in ["object_id", "n_users", "formula_version"] {
            assert_eq!(i64s(&new_r, col), i64s(&old_r, col), "seed {seed}: {col}");
        }
        for col in [
            "t_s",
            "phi",
            "speed_kmh",
            "weighted_distance",
            "weight",
            "tau_s",
            "p_s",
        ] {
            assert_same_f64(
                &format!("seed {seed}: risk.{col}"),
                &f64s(&new_r, col),
                &f64s(&old_r, col),
            );
        }
        // The daily level counts are the risk rows grouped by day, class and level.
        let (levels, grouped) = rt().block_on(async {
            let s = crosswatch_query::open(&store, None).await.unwrap();
            let order = "ORDER BY site, date, class, level";
            let run = |sql: String| {
                let ctx = s.ctx.clone();
                async move { crosswatch_query::run_sql(&ctx, &sql).await.unwrap() }
            };
            (
                run(format!("SELECT * FROM risk_levels {order}")).await,
                run(format!(
                    "SELECT site, to_char(to_timestamp(t_s), '%Y-%m-%d') AS date, class, level, \
                            count(*) AS instants, \
                            count(DISTINCT concat(run_key, '/', CAST(object_id AS VARCHAR))) AS users \
                     FROM risk GROUP BY site, to_char(to_timestamp(t_s), '%Y-%m-%d'), class, level {order}"
                ))
                .await,
            )
        });
        assert!(rows(&levels) > 1, "seed {seed}: several levels");
        for col in ["site", "date", "class", "level"] {
            assert_eq!(
                strs(&levels, col),
                strs(&grouped, col),
                "seed {seed}: risk_levels.{col}"
            );
        }
        for col in ["instants", "users"] {
            assert_eq!(
                i64s(&levels, col),
                i64s(&grouped, col),
                "seed {seed}: risk_levels.{col}"
            );
        }
        assert!(
            i64s(&levels, "formula_version")
                .iter()
                .all(|&v| v == version),
            "seed {seed}"
        );
        checked_crossings += f64s(&old_r, "tau_s")
            .iter()
            .filter(|t| t.is_some_and(|t| t > 0.0))
            .count();
        assert!(
            i64s(&old_r, "n_users").iter().any(|&n| n > 2),
            "seed {seed}: instants with several users"
        );
    }
    assert!(checked_crossings > 0, "the scenes have crossings");
}

/// The Rust `speeds` pass equals the SQL window formulation (`views::speeds_sql`,
/// which other engines run) row for row, on two sites with overlapping ids and times.
#[test]
fn rust_speeds_equal_the_sql_window_formulation() {
    for seed in 0..4u64 {
        let mut rng = StdRng::seed_from_u64(700 + seed);
        let (_d, mut store) = two_site_store(&mut rng);
        let mut params = FormulaParams::default();
        params.speed.window_s = [0.1, 0.35, 0.5, 2.0][seed as usize];
        let version = derive(&mut store, &params).formula_version;
        let (new, old) = rt().block_on(async {
            let s = crosswatch_query::open(&store, None).await.unwrap();
            let order = "ORDER BY site, object_id, t_s";
            let new = crosswatch_query::run_sql(&s.ctx, &format!("SELECT * FROM speeds {order}"))
                .await
                .unwrap();
            let sql = crosswatch_query::views::speeds_sql(&params, version);
            let old = crosswatch_query::run_sql(&s.ctx, &format!("SELECT * FROM ({sql}) {order}"))
                .await
                .unwrap();
            (new, old)
        });
        let nulls = f64s(&old, "speed_mps")
            .iter()
            .filter(|v| v.is_none())
            .count();
        assert!(
            nulls >= 60,
            "seed {seed}: every track's first sample has no speed"
        );
        assert!(nulls < f64s(&old, "speed_mps").len() / 2, "seed {seed}");
        for col in ["site", "class"] {
            assert_eq!(strs(&new, col), strs(&old, col), "seed {seed}: {col}");
        }
        for col in ["object_id", "formula_version"] {
            assert_eq!(i64s(&new, col), i64s(&old, col), "seed {seed}: {col}");
        }
        for col in ["t_s", "x_m", "y_m", "vx_mps", "vy_mps", "speed_mps"] {
            // The same arithmetic in the same order: equal to the bit.
            let (a, b) = (f64s(&new, col), f64s(&old, col));
            assert_eq!(a.len(), b.len(), "seed {seed}: rows");
            if let Some(k) = (0..a.len()).find(|&k| a[k] != b[k]) {
                panic!(
                    "seed {seed}: speeds.{col} row {k} ({} {} t {:?}): {:?} vs SQL {:?}",
                    strs(&new, "site")[k],
                    i64s(&new, "object_id")[k],
                    f64s(&new, "t_s")[k],
                    a[k],
                    b[k]
                );
            }
        }
    }
}

/// The Rust occupancy grid equals the SQL formulation (`views::occupancy_grid_sql`).
#[test]
fn rust_occupancy_grid_equals_the_sql_formulation() {
    for seed in 0..3u64 {
        let mut rng = StdRng::seed_from_u64(800 + seed);
        let (_d, mut store) = two_site_store(&mut rng);
        let mut params = FormulaParams::default();
        params.grid.cell_m = [1.0, 0.7, 5.0][seed as usize];
        let version = derive(&mut store, &params).formula_version;
        let (new, old) = rt().block_on(async {
            let s = crosswatch_query::open(&store, None).await.unwrap();
            let order = "ORDER BY site, date, class, cell_x, cell_y";
            let new =
                crosswatch_query::run_sql(&s.ctx, &format!("SELECT * FROM occupancy_grid {order}"))
                    .await
                    .unwrap();
            let sql = crosswatch_query::views::occupancy_grid_sql(&params, version);
            let old = crosswatch_query::run_sql(&s.ctx, &format!("SELECT * FROM ({sql}) {order}"))
                .await
                .unwrap();
            (new, old)
        });
        assert!(
            i64s(&old, "users").iter().any(|&u| u > 1),
            "seed {seed}: cells shared by several users"
        );
        assert!(
            i64s(&old, "observations")
                .iter()
                .zip(i64s(&old, "users"))
                .any(|(&o, u)| o > u),
            "seed {seed}: users seen several times in a cell"
        );
        for col in ["site", "date", "class"] {
            assert_eq!(strs(&new, col), strs(&old, col), "seed {seed}: {col}");
        }
        for col in [
            "cell_x",
            "cell_y",
            "users",
            "observations",
            "formula_version",
        ] {
            assert_eq!(i64s(&new, col), i64s(&old, col), "seed {seed}: {col}");
        }
        for col in ["users_share", "observations_share", "cell_m"] {
            assert_eq!(f64s(&new, col), f64s(&old, col), "seed {seed}: grid.{col}");
        }
    }
}

/// The Rust counts equal the SQL formulation (`views::counts_sql`), schema included.
#[test]
fn rust_counts_equal_the_sql_formulation() {
    for seed in 0..3u64 {
        let mut rng = StdRng::seed_from_u64(900 + seed);
        let (_d, mut store) = two_site_store(&mut rng);
        let mut params = FormulaParams::default();
        params.counts.interval_s = [1.0, 2.5, 0.3][seed as usize];
        let version = derive(&mut store, &params).formula_version;
        let (new, old) = rt().block_on(async {
            let s = crosswatch_query::open(&store, None).await.unwrap();
            let order = "ORDER BY site, class, interval_start_s";
            let new = crosswatch_query::run_sql(&s.ctx, &format!("SELECT * FROM counts {order}"))
                .await
                .unwrap();
            let sql = crosswatch_query::views::counts_sql(&params, version);
            let old = crosswatch_query::run_sql(&s.ctx, &format!("SELECT * FROM ({sql}) {order}"))
                .await
                .unwrap();
            (new, old)
        });
        assert_eq!(new[0].schema(), old[0].schema(), "seed {seed}: schema");
        assert!(
            i64s(&old, "users").iter().any(|&u| u > 1),
            "seed {seed}: intervals with several users"
        );
        assert!(
            i64s(&old, "observations")
                .iter()
                .zip(i64s(&old, "users"))
                .any(|(&o, u)| o > u),
            "seed {seed}: users seen several times in an interval"
        );
        for col in ["site", "class"] {
            assert_eq!(strs(&new, col), strs(&old, col), "seed {seed}: {col}");
        }
        for col in ["users", "observations", "formula_version"] {
            assert_eq!(i64s(&new, col), i64s(&old, col), "seed {seed}: {col}");
        }
        for col in ["interval_start_s", "interval_s"] {
            assert_eq!(
                f64s(&new, col),
                f64s(&old, col),
                "seed {seed}: counts.{col}"
            );
        }
        let ms = |batches: &[arrow::array::RecordBatch]| -> Vec<Option<i64>> {
            let mut out = Vec::new();
            for b in batches {
                let c = b.column_by_name("interval_start").unwrap();
                let c = arrow::compute::cast(c, &arrow::datatypes::DataType::Int64).unwrap();
                let c = c
                    .as_any()
                    .downcast_ref::<arrow::array::Int64Array>()
                    .unwrap();
                out.extend(c.iter());
            }
            out
        };
        assert_eq!(ms(&new), ms(&old), "seed {seed}: interval_start");
    }
}
