//! The SQL of every derived view, generated from a formula set. Formula parameters
//! enter as literals, so the SQL text of a view is itself versioned by the set.
//!
//! Inputs: `positions` (always), `speeds_v` and `interactions_v` (the speeds and
//! interactions of the version being derived).

use crosswatch_schema::FormulaParams;
use crosswatch_schema::RoadUserClass;

/// The views a derivation materialises, in dependency order.
pub const DERIVED_VIEWS: [&str; 6] = [
    "speeds",
    "interactions",
    "pet",
    "risk",
    "occupancy_grid",
    "counts",
];

/// The views a derivation with a site geometry materialises in addition, computed
/// in Rust by [`crate::movements`] (definitions in `docs/movements.md`).
pub const SITE_VIEWS: [&str; 9] = [
    "movements",
    "tmc",
    "tmc_peaks",
    "conflicts",
    "conflict_counts",
    "movement_pair_risk",
    "line_crossings",
    "line_counts",
    "zone_conflict_counts",
];

/// A float literal DataFusion reads as Float64.
fn lit(v: f64) -> String {
    format!("CAST({v:?} AS DOUBLE)")
}

/// `positions`: every ground-plane position in the log, imported or from video. An
/// object's world points are taken from its newest calibration only: re-projecting
/// with a corrected calibration appends new world points, and `world_points` keeps
/// the old ones queryable.
pub const POSITIONS_VIEW: &str = "CREATE VIEW positions AS \
    SELECT site, object_id, class, t_s, x_m, y_m, run_id, 'import' AS source FROM trajectory_points \
    UNION ALL \
    SELECT site, object_id, class, t_s, x_m, y_m, run_id, 'video' AS source FROM ( \
      SELECT *, max(coalesce(calibration_id, -1)) OVER (PARTITION BY object_id) AS newest_calibration \
      FROM world_points) \
    WHERE coalesce(calibration_id, -1) = newest_calibration";

/// Velocity by backward difference over `speed.window_s`: v(t) = (p(t) − p(t₀)) / (t − t₀)
/// with t₀ the earliest sample in [t − window, t]. NULL for a track's first sample.
pub fn speeds_sql(p: &FormulaParams, version: i64) -> String {
    // A micro-second of slack so that a sample exactly window_s earlier is inside.
    // RANGE offsets must be plain numeric literals.
    let w = format!("{:?}", p.speed.window_s + 1e-6);
    let over = format!(
        "OVER (PARTITION BY site, object_id ORDER BY t_s RANGE BETWEEN {w} PRECEDING AND CURRENT ROW)"
    );
    format!(
        "SELECT site, object_id, class, t_s, x_m, y_m, vx_mps, vy_mps, \
                sqrt(vx_mps * vx_mps + vy_mps * vy_mps) AS speed_mps, \
                CAST({version} AS BIGINT) AS formula_version \
         FROM (SELECT site, object_id, class, t_s, x_m, y_m, \
                 CASE WHEN t_s > t0_s THEN (x_m - x0_m) / (t_s - t0_s) END AS vx_mps, \
                 CASE WHEN t_s > t0_s THEN (y_m - y0_m) / (t_s - t0_s) END AS vy_mps \
               FROM (SELECT site, object_id, class, t_s, x_m, y_m, \
                       first_value(t_s) {over} AS t0_s, \
                       first_value(x_m) {over} AS x0_m, \
                       first_value(y_m) {over} AS y0_m \
                     FROM positions))"
    )
}

/// The 3×3 neighbourhood of a grid cell, as a join input.
const NEIGHBOURS: &str =
    "(VALUES (-1,-1),(-1,0),(-1,1),(0,-1),(0,0),(0,1),(1,-1),(1,0),(1,1)) AS o(dx, dy)";

/// Pairs of users observed at the same instant (to the millisecond) within
/// `interactions.radius_m`, found by an equi-join on grid cells of that size and
/// their neighbours: cost grows with nearby pairs, not with all pairs.
pub fn interactions_sql(p: &FormulaParams, version: i64) -> String {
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
pub fn risk_sql(p: &FormulaParams, version: i64) -> String {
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

/// Users and observations per class and `grid.cell_m` cell; `*_share` normalise by
/// the busiest cell of the class.
pub fn occupancy_grid_sql(p: &FormulaParams, version: i64) -> String {
    let c = lit(p.grid.cell_m);
    format!(
        "SELECT site, class, cell_x, cell_y, users, observations, \
                CAST(users AS DOUBLE) / CAST(max(users) OVER (PARTITION BY site, class) AS DOUBLE) AS users_share, \
                CAST(observations AS DOUBLE) / CAST(max(observations) OVER (PARTITION BY site, class) AS DOUBLE) AS observations_share, \
                {c} AS cell_m, CAST({version} AS BIGINT) AS formula_version \
         FROM (SELECT site, class, CAST(floor(x_m / {c}) AS BIGINT) AS cell_x, \
                      CAST(floor(y_m / {c}) AS BIGINT) AS cell_y, \
                      count(DISTINCT object_id) AS users, count(*) AS observations \
               FROM positions GROUP BY site, class, cell_x, cell_y)"
    )
}

/// Distinct users and observations per class and `counts.interval_s` interval (UTC).
pub fn counts_sql(p: &FormulaParams, version: i64) -> String {
    let i = lit(p.counts.interval_s);
    format!(
        "SELECT site, class, to_timestamp_millis(CAST(round(interval_start_s * 1000.0) AS BIGINT)) AS interval_start, \
                interval_start_s, {i} AS interval_s, users, observations, CAST({version} AS BIGINT) AS formula_version \
         FROM (SELECT site, class, floor(t_s / {i}) * {i} AS interval_start_s, \
                      count(DISTINCT object_id) AS users, count(*) AS observations \
               FROM positions GROUP BY site, class, floor(t_s / {i}) * {i})"
    )
}
