//! The SQL of every derived view, generated from a formula set. Formula parameters
//! enter as literals, so the SQL text of a view is itself versioned by the set.
//!
//! Input: `positions`. Derivation computes every view in Rust (`speeds`, the grid and
//! the counts are tested equal to the SQL here); `interactions` and `risk` are
//! per-instant pair passes ([`crate::risk`]), `pet` a pruned segment search
//! ([`crate::pet`]).

use crosswatch_schema::FormulaParams;

/// What derives a view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewKind {
    /// Every derivation of a formula set.
    Formula,
    /// A derivation with a site geometry (zones, crosswalks, count lines), in Rust by
    /// [`crate::movements`] (definitions in `docs/movements.md`).
    Site,
}

/// One derived view: the one list that derive, the session (`VIEW` and `VIEW_all`),
/// export and `crosswatch sql` read.
#[derive(Debug, Clone, Copy)]
pub struct View {
    pub name: &'static str,
    pub kind: ViewKind,
    /// The view's SQL over `positions` for other engines, where one exists (the Rust
    /// pass is tested equal to it); the others use crosswatch's passes and UDFs.
    pub reference_sql: Option<fn(&FormulaParams, i64) -> String>,
}

const fn view(name: &'static str, kind: ViewKind) -> View {
    View {
        name,
        kind,
        reference_sql: None,
    }
}

/// Every derived view, formula views first in dependency order, then the site views.
pub const VIEWS: [View; 17] = [
    View {
        reference_sql: Some(speeds_sql),
        ..view("speeds", ViewKind::Formula)
    },
    view("interactions", ViewKind::Formula),
    view("pet", ViewKind::Formula),
    view("risk", ViewKind::Formula),
    view("risk_levels", ViewKind::Formula),
    view("encounters", ViewKind::Formula),
    View {
        reference_sql: Some(occupancy_grid_sql),
        ..view("occupancy_grid", ViewKind::Formula)
    },
    View {
        reference_sql: Some(counts_sql),
        ..view("counts", ViewKind::Formula)
    },
    view("movements", ViewKind::Site),
    view("tmc", ViewKind::Site),
    view("tmc_peaks", ViewKind::Site),
    view("conflicts", ViewKind::Site),
    view("conflict_counts", ViewKind::Site),
    view("movement_pair_risk", ViewKind::Site),
    view("line_crossings", ViewKind::Site),
    view("line_counts", ViewKind::Site),
    view("zone_conflict_counts", ViewKind::Site),
];

/// The formula-independent index of the record: one row per road user and UTC day
/// (first and last instant, samples), derived per day before the views, which plan
/// their reads with it ([`crate::partition`]).
pub const TRACK_DAYS: &str = "track_days";

/// The names of the views of `kind`, in [`VIEWS`] order.
pub fn view_names(kind: ViewKind) -> Vec<&'static str> {
    VIEWS
        .iter()
        .filter(|v| v.kind == kind)
        .map(|v| v.name)
        .collect()
}

/// Every view's name, formula views first.
pub fn all_view_names() -> impl Iterator<Item = &'static str> {
    VIEWS.iter().map(|v| v.name)
}

/// A float literal DataFusion reads as Float64 (the views write theirs this way, so
/// a query that recomputes one rounds exactly like the derivation).
pub fn float_literal(v: f64) -> String {
    format!("CAST({v:?} AS DOUBLE)")
}

/// `positions`: every ground-plane position in the log, imported or from video. An
/// object's world points are taken from its newest calibration only: re-projecting
/// with a corrected calibration appends new world points (of the same run), and
/// `world_points` keeps the old ones queryable. The newest is chosen per
/// `(run_key, object_id)`: object and calibration ids are numbered by each writer's
/// log, so another writer's object with the same id is another object.
/// `source_track_id` is the id the source gave the track (NULL in segments sealed
/// before it was recorded).
pub fn positions_view_sql() -> String {
    format!(
        "CREATE VIEW positions AS \
         SELECT site, object_id, class, t_s, x_m, y_m, run_id, run_key, source_track_id, 'import' AS source \
         FROM trajectory_points \
         UNION ALL \
         SELECT site, object_id, class, t_s, x_m, y_m, run_id, run_key, source_track_id, 'video' AS source FROM ({})",
        newest_world_points_sql(
            "coalesce(run_key, '') NOT IN (SELECT run_key FROM fused_camera_runs)"
        )
    )
}

/// The newest-calibration rule, in one place: of the `world_points` that pass
/// `filter` (SQL), each object's points of its newest calibration (fused points,
/// which have none, count as calibration -1). An object is `(run_key, object_id)`.
pub fn newest_world_points_sql(filter: &str) -> String {
    format!(
        "SELECT * FROM ( \
           SELECT *, max(coalesce(calibration_id, -1)) OVER (PARTITION BY run_key, object_id) AS newest_calibration \
           FROM world_points WHERE {filter}) \
         WHERE coalesce(calibration_id, -1) = newest_calibration"
    )
}

/// Velocity by backward difference over `speed.window_s`: v(t) = (p(t) − p(t₀)) / (t − t₀)
/// with t₀ the earliest sample in [t − window, t]. NULL for a track's first sample.
/// An object is (site, run_key, object_id): each writer's log numbers its own.
pub fn speeds_sql(p: &FormulaParams, version: i64) -> String {
    // A micro-second of slack so that a sample exactly window_s earlier is inside.
    // RANGE offsets must be plain numeric literals.
    let w = format!("{:?}", p.speed.window_s + 1e-6);
    let over = format!(
        "OVER (PARTITION BY site, run_key, object_id ORDER BY t_s RANGE BETWEEN {w} PRECEDING AND CURRENT ROW)"
    );
    format!(
        "SELECT site, object_id, class, t_s, x_m, y_m, vx_mps, vy_mps, \
                sqrt(vx_mps * vx_mps + vy_mps * vy_mps) AS speed_mps, \
                CAST({version} AS BIGINT) AS formula_version, run_key, source_track_id \
         FROM (SELECT site, object_id, class, t_s, x_m, y_m, run_key, source_track_id, \
                 CASE WHEN t_s > t0_s THEN (x_m - x0_m) / (t_s - t0_s) END AS vx_mps, \
                 CASE WHEN t_s > t0_s THEN (y_m - y0_m) / (t_s - t0_s) END AS vy_mps \
               FROM (SELECT site, object_id, class, t_s, x_m, y_m, run_key, source_track_id, \
                       first_value(t_s) {over} AS t0_s, \
                       first_value(x_m) {over} AS x0_m, \
                       first_value(y_m) {over} AS y0_m \
                     FROM positions))"
    )
}

/// The UTC day (YYYY-MM-DD) of a position's instant, the millisecond: the day that
/// owns its rows ([`crate::partition`]).
pub const INSTANT_DATE_SQL: &str =
    "to_char(to_timestamp_millis(CAST(round(t_s * 1000.0) AS BIGINT)), '%Y-%m-%d')";

/// Users and observations per UTC day, class and `grid.cell_m` cell; `*_share`
/// normalise by the busiest cell of the day and class.
pub fn occupancy_grid_sql(p: &FormulaParams, version: i64) -> String {
    let c = float_literal(p.grid.cell_m);
    format!(
        "SELECT site, date, class, cell_x, cell_y, users, observations, \
                CAST(users AS DOUBLE) / CAST(max(users) OVER (PARTITION BY site, date, class) AS DOUBLE) AS users_share, \
                CAST(observations AS DOUBLE) / CAST(max(observations) OVER (PARTITION BY site, date, class) AS DOUBLE) AS observations_share, \
                {c} AS cell_m, CAST({version} AS BIGINT) AS formula_version \
         FROM (SELECT site, {INSTANT_DATE_SQL} AS date, class, CAST(floor(x_m / {c}) AS BIGINT) AS cell_x, \
                      CAST(floor(y_m / {c}) AS BIGINT) AS cell_y, \
                      count(DISTINCT (run_key, object_id)) AS users, count(*) AS observations \
               FROM positions GROUP BY site, {INSTANT_DATE_SQL}, class, cell_x, cell_y)"
    )
}

/// Distinct users and observations per class and `counts.interval_s` interval (UTC).
pub fn counts_sql(p: &FormulaParams, version: i64) -> String {
    let i = float_literal(p.counts.interval_s);
    format!(
        "SELECT site, class, to_timestamp_millis(CAST(round(interval_start_s * 1000.0) AS BIGINT)) AS interval_start, \
                interval_start_s, {i} AS interval_s, users, observations, CAST({version} AS BIGINT) AS formula_version \
         FROM (SELECT site, class, floor(t_s / {i}) * {i} AS interval_start_s, \
                      count(DISTINCT (run_key, object_id)) AS users, count(*) AS observations \
               FROM positions GROUP BY site, class, floor(t_s / {i}) * {i})"
    )
}
