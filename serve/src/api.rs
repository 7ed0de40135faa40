//! The JSON API the page uses (and a BI tool can call): every endpoint a fixed query
//! over the derived views, its parameters validated by [`crate::params`]. The
//! queries are the documentation of what each number is (`docs/dashboard.md` lists
//! them), and the tests check each against `crosswatch query`.

use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use crosswatch_query::Session;
use crosswatch_query::views::float_literal;
use crosswatch_schema::RiskLevel;
use serde_json::{Value, json};

use crate::error::error_chain;
use crate::params::{Params, Period};
use crate::sql::{has_table, query_rows, quote, rows, sql};
use crate::state::{AppState, Snapshot};
use crate::{Result, ServeError};

type Shared = State<Arc<AppState>>;
type Pairs = std::result::Result<Query<Vec<(String, String)>>, QueryRejection>;

/// Most rows a list endpoint returns per request.
pub const MAX_ROWS: u64 = 5_000;
/// Most trajectories the overview draws.
pub const MAX_TRACKS: u64 = 2_000;
/// Most points drawn per trajectory (evenly thinned).
const MAX_POINTS_PER_TRACK: usize = 200;

/// The encounters' sortable columns.
const ENCOUNTER_SORTS: [&str; 7] = [
    "first_t_s",
    "min_ttc_s",
    "pet_s",
    "min_distance_m",
    "max_severity",
    "duration_s",
    "level",
];

/// The views a download may name (`/api/download/VIEW.parquet`), besides positions.
const DOWNLOADABLE: [&str; 8] = [
    "speeds",
    "encounters",
    "pet",
    "occupancy_grid",
    "counts",
    "movements",
    "tmc",
    "conflicts",
];

pub fn routes() -> Router<Arc<AppState>> {
    Router::new()
        .route("/api/sites", get(sites))
        .route("/api/versions", get(versions))
        .route("/api/overview", get(overview))
        .route("/api/counts", get(counts))
        .route("/api/tmc", get(tmc))
        .route("/api/pyramid", get(pyramid))
        .route("/api/encounters", get(encounters))
        .route("/api/conflicts", get(conflicts))
        .route("/api/compare", get(compare))
        .route("/api/runs", get(runs))
        .route("/api/still", get(still))
        .route("/api/backdrop", get(backdrop))
        .route(crate::DERIVE_PATH, post(derive))
        .route("/api/health", get(health))
        .route("/api/download/{file}", get(download))
        .fallback(not_found)
}

async fn not_found(uri: axum::http::Uri) -> ServeError {
    ServeError::NotFound(format!("{}: no such page or endpoint", uri.path()))
}

fn params(pairs: Pairs, allowed: &[&str]) -> Result<Params> {
    let Query(pairs) = pairs.map_err(|e| ServeError::Request(format!("query string: {e}")))?;
    Params::new(pairs, allowed)
}

/// SQL: either user of a pair is of `class`.
fn pair_class_filter(class: Option<crosswatch_schema::RoadUserClass>) -> String {
    match class {
        Some(c) => format!("(class_a = '{c}' OR class_b = '{c}')"),
        None => "TRUE".into(),
    }
}

fn class_filter(class: Option<crosswatch_schema::RoadUserClass>) -> String {
    match class {
        Some(c) => format!("class = '{c}'"),
        None => "TRUE".into(),
    }
}

/// The common filters of a site's endpoints.
struct Scope {
    snap: Arc<Snapshot>,
    site: String,
    period: Period,
    class: Option<crosswatch_schema::RoadUserClass>,
    version: i64,
}

const SCOPE: [&str; 5] = ["site", "from", "to", "class", "version"];

async fn scope(state: &AppState, p: &Params) -> Result<Scope> {
    let snap = state.snapshot().await?;
    let site = p.site(&snap.sites)?;
    let period = p.period()?;
    let class = p.class()?;
    let version = p.version("version", &snap.versions)?;
    Ok(Scope {
        snap,
        site,
        period,
        class,
        version,
    })
}

impl Scope {
    fn session(&self) -> &Session {
        &self.snap.session
    }

    /// SQL: one formula version of a view, this site.
    fn of(&self, view: &str) -> String {
        format!(
            "{view}_all WHERE formula_version = {} AND site = {}",
            self.version,
            quote(&self.site)
        )
    }

    fn echo(&self) -> Value {
        json!({
            "site": self.site,
            "from": self.period.from_date,
            "to": self.period.to_date,
            "class": self.class.map(|c| c.to_string()),
            "formula_version": self.version,
        })
    }
}

/// `GET /api/sites`: each site's period, users and observations (from `track_days`),
/// and the derived formula versions.
async fn sites(State(state): Shared, q: Pairs) -> Result<Response> {
    params(q, &[])?;
    let snap = state.snapshot().await?;
    let list = if snap.sites.is_empty() {
        Vec::new()
    } else {
        query_rows(
            &snap.session,
            // Users per run summed: distinct (run_key, object_id) without hashing
            // every row's run key with its object.
            "SELECT site, min(first_date) AS first_date, max(last_date) AS last_date, \
                        min(first_t_s) AS first_t_s, max(last_t_s) AS last_t_s, \
                        sum(users) AS users, sum(observations) AS observations \
                 FROM (SELECT site, run_key, min(date) AS first_date, max(date) AS last_date, \
                              min(first_t_s) AS first_t_s, max(last_t_s) AS last_t_s, \
                              count(DISTINCT object_id) AS users, \
                              sum(samples) AS observations \
                       FROM track_days GROUP BY site, run_key) \
                 GROUP BY site ORDER BY site",
        )
        .await?
    };
    let list: Vec<Value> = list
        .into_iter()
        .map(|mut s| {
            let geometry = s["site"]
                .as_str()
                .and_then(|name| state.site_geometry(name))
                .is_some();
            s["has_geometry"] = json!(geometry);
            s
        })
        .collect();
    Ok(axum::Json(json!({
        "sites": list,
        "formula_versions": snap.versions,
        "newest_version": snap.versions.iter().max(),
    }))
    .into_response())
}

/// `GET /api/versions`: every formula set in the log and which are derived.
async fn versions(State(state): Shared, q: Pairs) -> Result<Response> {
    params(q, &[])?;
    let snap = state.snapshot().await?;
    let sets = query_rows(&snap.session, "SELECT formula_version, params_sha256, params_json FROM formula_sets ORDER BY formula_version").await?;
    Ok(axum::Json(json!({
        "formula_sets": sets,
        "derived": snap.versions,
        "derive": {
            "allowed": state.csrf_token().is_some(),
            "csrf_token": state.csrf_token(),
        },
    }))
    .into_response())
}

/// `GET /api/overview`: the occupancy grid summed over the period's days (users are
/// user-days) and a sample of trajectories (the period's last `max_tracks` user-days
/// to begin, each user drawn over its chosen days), with the site's zones and count
/// lines when a site file was given.
async fn overview(State(state): Shared, q: Pairs) -> Result<Response> {
    let mut allowed = SCOPE.to_vec();
    allowed.push("max_tracks");
    let p = params(q, &allowed)?;
    let s = scope(&state, &p).await?;
    let max_tracks = p.uint("max_tracks", 200, MAX_TRACKS)?;
    let cells = query_rows(
        s.session(),
        &format!(
            "SELECT cell_x, cell_y, sum(users) AS users, sum(observations) AS observations, \
                        max(cell_m) AS cell_m \
                 FROM {} AND {} AND {} GROUP BY cell_x, cell_y ORDER BY cell_x, cell_y",
            s.of("occupancy_grid"),
            s.period.filter_date("date"),
            class_filter(s.class)
        ),
    )
    .await?;
    let cell_m = cells.first().and_then(|c| c["cell_m"].as_f64());
    let cells: Vec<Value> = cells
        .iter()
        .map(|c| json!([c["cell_x"], c["cell_y"], c["users"], c["observations"]]))
        .collect();
    let tracks = trajectories(&s, max_tracks).await?;
    let geometry = state.site_geometry(&s.site);
    Ok(axum::Json(json!({
        "scope": s.echo(),
        "cell_m": cell_m,
        "cells": cells,
        "cells_columns": ["cell_x", "cell_y", "users", "observations"],
        "trajectories": tracks,
        "cameras": s
            .snap
            .recordings
            .backdrops
            .keys()
            .filter(|(site, _)| *site == s.site)
            .map(|(_, camera)| camera)
            .collect::<Vec<_>>(),
        "zones": geometry.map(|g| &g.zones),
        "count_lines": geometry.map(|g| &g.count_lines),
    }))
    .into_response())
}

async fn trajectories(s: &Scope, max_tracks: u64) -> Result<Vec<Value>> {
    if max_tracks == 0 {
        return Ok(Vec::new());
    }
    // The period's last user-days to begin (the grid's unit): a top-k of `track_days`
    // rows, no grouping of every user of a long period.
    let chosen = query_rows(
        s.session(),
        &format!(
            "SELECT run_key, object_id, first_t_s, last_t_s \
                 FROM track_days WHERE site = {} AND {} AND {} \
                 ORDER BY first_t_s DESC, run_key, object_id LIMIT {max_tracks}",
            quote(&s.site),
            s.period.filter_date("date"),
            class_filter(s.class)
        ),
    )
    .await?;
    // Each chosen user's time range (the union of its chosen days, which touch).
    let mut wanted: std::collections::HashMap<(String, i64), (f64, f64)> = Default::default();
    for r in &chosen {
        let (Some(run), Some(id), Some(first), Some(last)) = (
            r["run_key"].as_str(),
            r["object_id"].as_i64(),
            r["first_t_s"].as_f64(),
            r["last_t_s"].as_f64(),
        ) else {
            continue;
        };
        let range = wanted.entry((run.to_owned(), id)).or_insert((first, last));
        *range = (range.0.min(first), range.1.max(last));
    }
    let (Some(from), Some(to)) = (
        wanted.values().map(|r| r.0).reduce(f64::min),
        wanted.values().map(|r| r.1).reduce(f64::max),
    ) else {
        return Ok(Vec::new());
    };
    let ids: std::collections::BTreeSet<i64> = wanted.keys().map(|k| k.1).collect();
    let ids: Vec<String> = ids.iter().map(i64::to_string).collect();
    let points = sql(
        s.session(),
        &format!(
            "SELECT coalesce(run_key, '') AS run_key, object_id, class, source_track_id, t_s, x_m, y_m \
             FROM positions WHERE site = {} AND t_s >= {} AND t_s <= {} AND object_id IN ({}) AND {} \
             ORDER BY run_key, object_id, t_s",
            quote(&s.site),
            float_literal(from),
            float_literal(to),
            ids.join(", "),
            class_filter(s.class)
        ),
    )
    .await?;
    let mut out: Vec<Value> = Vec::new();
    let mut current: Option<(String, i64)> = None;
    let mut pts: Vec<[f64; 2]> = Vec::new();
    let mut meta = Value::Null;
    let flush = |meta: &mut Value, pts: &mut Vec<[f64; 2]>, out: &mut Vec<Value>| {
        if !pts.is_empty() {
            let step = pts.len().div_ceil(MAX_POINTS_PER_TRACK);
            let mut thinned: Vec<[f64; 2]> = pts.iter().step_by(step).copied().collect();
            if let Some(last) = pts.last()
                && thinned.last() != Some(last)
            {
                thinned.push(*last);
            }
            let mut m = std::mem::take(meta);
            m["points"] = json!(thinned);
            out.push(m);
        }
        pts.clear();
    };
    for r in rows(&points)? {
        let (Some(run), Some(id)) = (r["run_key"].as_str(), r["object_id"].as_i64()) else {
            continue;
        };
        let key = (run.to_owned(), id);
        let t_s = r["t_s"].as_f64().unwrap_or(f64::NAN);
        if !wanted
            .get(&key)
            .is_some_and(|range| range.0 <= t_s && t_s <= range.1)
        {
            continue;
        }
        if current.as_ref() != Some(&key) {
            flush(&mut meta, &mut pts, &mut out);
            meta = json!({
                "run_key": run,
                "object_id": id,
                "class": r["class"],
                "source_track_id": r["source_track_id"],
            });
            current = Some(key);
        }
        if let (Some(x), Some(y)) = (r["x_m"].as_f64(), r["y_m"].as_f64()) {
            pts.push([x, y]);
        }
    }
    flush(&mut meta, &mut pts, &mut out);
    Ok(out)
}

/// `GET /api/counts`: users and observations per class and interval of the
/// `counts` view (its own interval, `counts.interval_s`), over the period.
async fn counts(State(state): Shared, q: Pairs) -> Result<Response> {
    let p = params(q, &SCOPE)?;
    let s = scope(&state, &p).await?;
    let r = query_rows(s.session(), &counts_sql(&s)).await?;
    let interval_s = r.first().and_then(|c| c["interval_s"].as_f64());
    Ok(
        axum::Json(json!({ "scope": s.echo(), "interval_s": interval_s, "rows": r }))
            .into_response(),
    )
}

fn counts_sql(s: &Scope) -> String {
    format!(
        "SELECT interval_start_s, class, users, observations, interval_s FROM {} AND {} AND {} \
         ORDER BY interval_start_s, class",
        s.of("counts"),
        s.period.filter_s("interval_start_s"),
        class_filter(s.class)
    )
}

/// `GET /api/tmc`: the turning-movement counts over the period per approach and
/// class (sums of the `tmc` intervals), and each class's peak hour (the busiest
/// 60-minute window of `tmc_peaks` in the period). Needs a derivation with a site.
async fn tmc(State(state): Shared, q: Pairs) -> Result<Response> {
    let p = params(q, &SCOPE)?;
    let s = scope(&state, &p).await?;
    if !has_table(s.session(), "tmc_all") {
        return Ok(axum::Json(json!({ "scope": s.echo(), "available": false })).into_response());
    }
    let table = query_rows(
        s.session(),
        &format!(
            "SELECT approach, class, sum(\"left\") AS \"left\", sum(through) AS through, \
                        sum(\"right\") AS \"right\", sum(u_turn) AS u_turn, \
                        sum(\"left\" + through + \"right\" + u_turn) AS total \
                 FROM {} AND {} AND {} GROUP BY approach, class ORDER BY approach, class",
            s.of("tmc"),
            s.period.filter_s("interval_start_s"),
            class_filter(s.class)
        ),
    )
    .await?;
    let peaks = query_rows(s.session(), &format!(
                "SELECT class, start_s, users FROM ( \
                   SELECT class, start_s, users, \
                          row_number() OVER (PARTITION BY class ORDER BY users DESC, start_s) AS rank \
                   FROM {} AND window_s = 3600 AND {} AND {}) \
                 WHERE rank = 1 ORDER BY class",
                s.of("tmc_peaks"),
                s.period.filter_s("start_s"),
                class_filter(s.class)
            )).await?;
    Ok(axum::Json(
        json!({ "scope": s.echo(), "available": true, "rows": table, "peak_hours": peaks }),
    )
    .into_response())
}

/// `GET /api/pyramid`: encounters per risk-pyramid level over the period (an
/// encounter counts for a class when either user is of it), every level listed.
async fn pyramid(State(state): Shared, q: Pairs) -> Result<Response> {
    let p = params(q, &SCOPE)?;
    let s = scope(&state, &p).await?;
    let found = query_rows(
        s.session(),
        &format!(
            "SELECT level, count(*) AS encounters FROM {} AND {} AND {} GROUP BY level",
            s.of("encounters"),
            s.period.filter_s("first_t_s"),
            pair_class_filter(s.class)
        ),
    )
    .await?;
    let count_of = |name: &str| -> i64 {
        found
            .iter()
            .find(|r| r["level"].as_str() == Some(name))
            .and_then(|r| r["encounters"].as_i64())
            .unwrap_or(0)
    };
    let levels: Vec<Value> = RiskLevel::ALL
        .iter()
        .map(|l| json!({ "level": l.as_str(), "encounters": count_of(l.as_str()) }))
        .collect();
    Ok(axum::Json(json!({ "scope": s.echo(), "levels": levels })).into_response())
}

const ENCOUNTER_COLUMNS: &str = "object_a, object_b, class_a, class_b, \
     CAST(source_track_id_a AS VARCHAR) AS source_track_id_a, \
     CAST(source_track_id_b AS VARCHAR) AS source_track_id_b, \
     first_t_s, last_t_s, duration_s, min_distance_m, min_distance_t_s, min_ttc_s, min_ttc_t_s, \
     min_pet_pred_s, pet_s, max_severity, level, x_m, y_m, \
     CAST(run_key_a AS VARCHAR) AS run_key_a, CAST(run_key_b AS VARCHAR) AS run_key_b";

/// `GET /api/encounters`: the period's encounters, sorted (`sort`, `order`), a page
/// at a time (`limit`, `offset`), with the total.
async fn encounters(State(state): Shared, q: Pairs) -> Result<Response> {
    let mut allowed = SCOPE.to_vec();
    allowed.extend(["level", "sort", "order", "limit", "offset"]);
    let p = params(q, &allowed)?;
    let s = scope(&state, &p).await?;
    let level = p.level()?;
    let sort = p.choice("sort", &ENCOUNTER_SORTS, "min_ttc_s")?;
    let order = p.choice("order", &["asc", "desc"], "asc")?;
    let limit = p.uint("limit", 100, MAX_ROWS)?;
    let offset = p.uint("offset", 0, u32::MAX as u64)?;
    let filter = format!(
        "{} AND {} AND {} AND {}",
        s.of("encounters"),
        s.period.filter_s("first_t_s"),
        pair_class_filter(s.class),
        match level {
            Some(l) => format!("level = '{}'", l.as_str()),
            None => "TRUE".into(),
        }
    );
    let key = if sort == "level" {
        RiskLevel::rank_sql("level")
    } else {
        sort.to_owned()
    };
    let list = query_rows(
        s.session(),
        &format!(
            "SELECT {ENCOUNTER_COLUMNS} FROM {filter} \
                 ORDER BY {key} {order} NULLS LAST, first_t_s, object_a, object_b \
                 LIMIT {limit} OFFSET {offset}"
        ),
    )
    .await?;
    // The moment a still shows: the lowest TTC, else the closest approach; offered
    // when the first user's run has its video at hand.
    let list: Vec<Value> = list
        .into_iter()
        .map(|mut r| {
            let moment = r["min_ttc_t_s"]
                .as_f64()
                .or_else(|| r["min_distance_t_s"].as_f64());
            let video = r["run_key_a"]
                .as_str()
                .and_then(|k| s.snap.recordings.stills.get(k))
                .is_some_and(|src| src.video.is_some());
            r["still_t_s"] = json!(moment.filter(|_| video));
            r
        })
        .collect();
    let total = query_rows(s.session(), &format!("SELECT count(*) AS n FROM {filter}")).await?;
    Ok(axum::Json(json!({
        "scope": s.echo(),
        "level": level.map(|l| l.as_str()),
        "sort": sort,
        "order": order,
        "total": total.first().map(|r| r["n"].clone()),
        "rows": list,
    }))
    .into_response())
}

/// `GET /api/still`: the annotated frame of a video run at a moment (PNG;
/// `video.rs`): `run_key`, `t_s`, the users to draw bold (`a`, `b`), the formula
/// version of the box colours (`version`).
async fn still(State(state): Shared, q: Pairs) -> Result<Response> {
    let p = params(q, &["run_key", "t_s", "a", "b", "version"])?;
    let snap = state.snapshot().await?;
    let png = crate::video::still_png(&footage(&state, &snap), || state.open_store(), &p).await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

/// Most `KEY=VALUE` changes one derivation takes.
const MAX_DERIVE_SETS: usize = 64;

/// The body of `POST /api/derive`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct DeriveBody {
    #[serde(default)]
    set: Vec<String>,
    #[serde(default)]
    from_defaults: bool,
    /// Derive with this site's geometry (its site views) when the dashboard has its
    /// site file.
    site: Option<String>,
}

/// `POST /api/derive` (only with `--allow-derive`; the guard checked the CSRF
/// token): derives a formula set as `crosswatch derive --set …` does, one at a
/// time, and answers what it did.
async fn derive(State(state): Shared, body: axum::body::Bytes) -> Result<Response> {
    let Some((deriver, lock)) = state.deriver() else {
        return Err(ServeError::Request("the dashboard is read-only".into()));
    };
    let body: DeriveBody = serde_json::from_slice(&body).map_err(|e| {
        ServeError::Request(format!(
            "body: {e} (expected {{\"set\": [\"KEY=VALUE\", …], \"from_defaults\": false, \"site\": \"…\"}})"
        ))
    })?;
    if body.set.len() > MAX_DERIVE_SETS {
        return Err(ServeError::Request(format!(
            "set: {} changes (at most {MAX_DERIVE_SETS})",
            body.set.len()
        )));
    }
    // Every change is checked before anything is appended.
    let mut scratch = crosswatch_schema::FormulaParams::default();
    for kv in &body.set {
        scratch
            .assign(kv)
            .map_err(|e| ServeError::Request(format!("set: {kv:?}: {}", error_chain(&e))))?;
    }
    let site = match &body.site {
        Some(name) => {
            let snap = state.snapshot().await?;
            if !snap.sites.contains(name) {
                return Err(ServeError::Request(format!(
                    "site: {name:?} is not in the store (sites: {})",
                    snap.sites.join(", ")
                )));
            }
            state.site_geometry(name).cloned()
        }
        None => None,
    };
    let Ok(_one) = lock.try_lock() else {
        return Err(ServeError::Busy(
            "a derivation is already running; try again when it ends".into(),
        ));
    };
    let call = crate::DeriveCall {
        set: body.set,
        from_defaults: body.from_defaults,
        site,
    };
    let done = tokio::task::block_in_place(|| deriver(&call)).map_err(ServeError::Internal)?;
    Ok(axum::Json(done).into_response())
}

/// What the recordings' endpoints read.
fn footage<'a>(state: &'a AppState, snap: &'a Snapshot) -> crate::video::Footage<'a> {
    crate::video::Footage {
        recordings: &snap.recordings,
        session: &snap.session,
        sites: &snap.sites,
        versions: &snap.versions,
        hashes: state.video_hashes(),
    }
}

/// `GET /api/backdrop`: a camera's first frame seen from above over an extent in
/// metres (PNG with alpha; `video.rs`), for the overview's map.
async fn backdrop(State(state): Shared, q: Pairs) -> Result<Response> {
    let p = params(q, &["site", "camera", "x0", "y0", "x1", "y1"])?;
    let snap = state.snapshot().await?;
    let png = crate::video::backdrop_png(&footage(&state, &snap), &p)?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

/// `GET /api/conflicts`: the period's conflicts (site views) and their count per type
/// and severity. Needs a derivation with a site.
async fn conflicts(State(state): Shared, q: Pairs) -> Result<Response> {
    let mut allowed = SCOPE.to_vec();
    allowed.push("limit");
    let p = params(q, &allowed)?;
    let s = scope(&state, &p).await?;
    let limit = p.uint("limit", 500, MAX_ROWS)?;
    if !has_table(s.session(), "conflicts_all") {
        return Ok(axum::Json(json!({ "scope": s.echo(), "available": false })).into_response());
    }
    let filter = format!("{} AND {}", s.of("conflicts"), s.period.filter_s("t_s"));
    let list = query_rows(
        s.session(),
        &format!(
            "SELECT object_a, object_b, t_s, type, angle_deg, movement_a, movement_b, ttc_min_s, \
                        pet_s, severity, x_m, y_m, zone FROM {filter} \
                 ORDER BY t_s, object_a, object_b LIMIT {limit}"
        ),
    )
    .await?;
    let by_type = query_rows(
        s.session(),
        &format!(
            "SELECT type, severity, count(*) AS conflicts FROM {filter} \
                 GROUP BY type, severity ORDER BY type, severity"
        ),
    )
    .await?;
    Ok(axum::Json(json!({
        "scope": s.echo(),
        "available": true,
        "by_type": by_type,
        "rows": list,
    }))
    .into_response())
}

/// `GET /api/compare`: what changed from formula version `from` to `to`
/// (`crosswatch report compare`'s JSON).
async fn compare(State(state): Shared, q: Pairs) -> Result<Response> {
    let p = params(q, &["from_version", "to_version", "site", "movers"])?;
    let snap = state.snapshot().await?;
    let from_version = p.version("from_version", &snap.versions)?;
    let to_version = p.version("to_version", &snap.versions)?;
    let site = if p.has("site") {
        Some(p.site(&snap.sites)?)
    } else {
        None
    };
    let movers = p.uint("movers", 10, 100)? as usize;
    let c = crosswatch_report::compare(
        &snap.session,
        &crosswatch_report::CompareOptions {
            from_version,
            to_version,
            site,
            movers,
        },
    )
    .await?;
    Ok(axum::Json(c.to_json()).into_response())
}

/// `GET /api/runs`: every run in the log with the period its users cover.
async fn runs(State(state): Shared, q: Pairs) -> Result<Response> {
    params(q, &[])?;
    let snap = state.snapshot().await?;
    let period = if has_table(&snap.session, "track_days") {
        "LEFT JOIN (SELECT run_key AS k, min(first_t_s) AS first_t_s, max(last_t_s) AS last_t_s \
                    FROM track_days GROUP BY run_key) d ON d.k = r.run_key"
    } else {
        "LEFT JOIN (SELECT '' AS k, CAST(NULL AS DOUBLE) AS first_t_s, CAST(NULL AS DOUBLE) AS last_t_s) d \
         ON d.k = r.run_key"
    };
    let list = query_rows(
        &snap.session,
        &format!(
            "SELECT r.run_id, r.kind, r.site, r.camera, r.source_path, r.created_at, r.objects, \
                        r.frames, r.status, r.software_version, d.first_t_s, d.last_t_s \
                 FROM runs r {period} ORDER BY r.run_id"
        ),
    )
    .await?;
    let calibrations = query_rows(
        &snap.session,
        "SELECT calibration_id, site, camera, version, created_at FROM calibrations \
             ORDER BY site, camera, version",
    )
    .await?;
    Ok(axum::Json(json!({ "runs": list, "calibrations": calibrations })).into_response())
}

/// `GET /api/health`: what `crosswatch check` says (every file's presence, size and
/// sha256; the log's integrity).
async fn health(State(state): Shared, q: Pairs) -> Result<Response> {
    params(q, &[])?;
    let report = tokio::task::spawn_blocking(move || -> Result<_> {
        let store = state.open_store()?;
        Ok(store.check()?)
    })
    .await
    .map_err(|e| ServeError::Internal(e.to_string()))??;
    let problems: Vec<Value> = report
        .problems
        .iter()
        .map(|p| json!({ "path": p.path, "what": p.what }))
        .collect();
    Ok(axum::Json(json!({
        "ok": report.problems.is_empty(),
        "segments": report.segments,
        "derived_files": report.derived_files,
        "manifests": report.manifests,
        "problems": problems,
        "strays": report.strays.len(),
    }))
    .into_response())
}

/// `GET /api/download/FILE`: `positions.parquet` or `VIEW.parquet` (every formula
/// version, as `crosswatch export parquet` writes them), `counts.csv` and
/// `encounters.csv` (the scope's rows, as the endpoints list them), `grid.geojson`
/// (`crosswatch export geojson`). The name is looked up in a fixed list.
async fn download(State(state): Shared, Path(file): Path<String>, q: Pairs) -> Result<Response> {
    let (stem, ext) = file
        .rsplit_once('.')
        .ok_or_else(|| ServeError::NotFound(format!("{file}: no such download")))?;
    match (stem, ext) {
        ("counts" | "encounters", "csv") => {
            let mut allowed = SCOPE.to_vec();
            if stem == "encounters" {
                allowed.push("level");
            }
            let p = params(q, &allowed)?;
            let s = scope(&state, &p).await?;
            let query = if stem == "counts" {
                counts_sql(&s)
            } else {
                format!(
                    "SELECT {ENCOUNTER_COLUMNS} FROM {} AND {} AND {} AND {} ORDER BY first_t_s, object_a, object_b",
                    s.of("encounters"),
                    s.period.filter_s("first_t_s"),
                    pair_class_filter(s.class),
                    match p.level()? {
                        Some(l) => format!("level = '{}'", l.as_str()),
                        None => "TRUE".into(),
                    }
                )
            };
            let batches = sql(s.session(), &query).await?;
            let mut buf = Vec::new();
            {
                let mut w = arrow::csv::WriterBuilder::new()
                    .with_header(true)
                    .build(&mut buf);
                for b in &batches {
                    w.write(b)?;
                }
            }
            Ok(attachment(
                &file,
                "text/csv; charset=utf-8",
                Body::from(buf),
            ))
        }
        ("grid", "geojson") => {
            let p = params(q, &["site", "version"])?;
            let snap = state.snapshot().await?;
            let site = p.site(&snap.sites)?;
            let version = p.version("version", &snap.versions)?;
            if Some(version) != snap.session.formula_version {
                return Err(ServeError::Request(format!(
                    "grid.geojson is of the newest formula version ({:?}); use `crosswatch export geojson --formula-version {version}` for others",
                    snap.session.formula_version
                )));
            }
            let value = crosswatch_report::geojson(&snap.session, &site, None).await?;
            Ok(attachment(
                &file,
                "application/geo+json",
                Body::from(value.to_string()),
            ))
        }
        (name, "parquet") if name == "positions" || DOWNLOADABLE.contains(&name) => {
            params(q, &[])?;
            let snap = state.snapshot().await?;
            let table = if name == "positions" {
                "positions".to_owned()
            } else {
                format!("{name}_all")
            };
            if !has_table(&snap.session, &table) {
                return Err(ServeError::NotFound(format!(
                    "{file}: {name} has not been derived"
                )));
            }
            let dir = tempfile_dir()?;
            let path = dir.join(&file);
            let df = snap
                .session
                .ctx
                .table(table.as_str())
                .await
                .map_err(|e| ServeError::Query(crosswatch_query::QueryError::DataFusion(e)))?;
            crosswatch_query::derive::write_df(df, &path).await?;
            let bytes = tokio::fs::read(&path)
                .await
                .map_err(|e| ServeError::Internal(format!("{}: {e}", path.display())))?;
            let _ = std::fs::remove_dir_all(&dir);
            Ok(attachment(
                &file,
                "application/vnd.apache.parquet",
                Body::from(bytes),
            ))
        }
        _ => Err(ServeError::NotFound(format!(
            "{file}: no such download (positions.parquet, {}.parquet, counts.csv, encounters.csv, grid.geojson)",
            DOWNLOADABLE.join(".parquet, ")
        ))),
    }
}

/// A private temporary folder for one download.
fn tempfile_dir() -> Result<std::path::PathBuf> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!(
        "crosswatch-serve-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir)
        .map_err(|e| ServeError::Internal(format!("{}: {}", dir.display(), error_chain(&e))))?;
    Ok(dir)
}

fn attachment(name: &str, content_type: &'static str, body: Body) -> Response {
    let mut r = Response::new(body);
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    r
}
