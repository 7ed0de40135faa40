//! A site's summary for planners: counts per class and interval, the dominant class,
//! speed percentiles, risk levels, and the most critical TTC and PET events; as
//! Markdown, CSV and JSON.

use crosswatch_query::Session;
use crosswatch_schema::{RiskLevel, RoadUserClass};
use serde::Serialize;

use crate::data::{self, lit, quote};
use crate::{ReportError, Result};

/// The level of an interaction neither of whose users has a `risk` row at that
/// instant (their speeds are unknown: first samples).
pub const UNRATED: &str = "unrated";
/// Most intervals a summary lists.
pub const MAX_INTERVALS: usize = 100_000;

/// What a summary lists.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SummaryOptions {
    /// Length of a count interval, s (intervals aligned to the Unix epoch, UTC).
    pub interval_s: f64,
    /// How many lowest-TTC and lowest-PET events to list.
    pub events: usize,
}

impl Default for SummaryOptions {
    fn default() -> Self {
        SummaryOptions {
            interval_s: 900.0,
            events: 5,
        }
    }
}

/// Users and observations of one class.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassCount {
    pub class: RoadUserClass,
    /// Distinct objects.
    pub users: u64,
    /// Position samples.
    pub observations: u64,
}

/// Counts of one interval; every class is listed, zero when absent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IntervalCounts {
    pub interval_start_s: f64,
    pub interval_start_utc: String,
    pub counts: Vec<ClassCount>,
    /// The class with most users (ties: the more vulnerable class, in
    /// [`RoadUserClass::ALL`] order); None when the interval is empty.
    pub dominant_class: Option<RoadUserClass>,
}

/// Speed percentiles of one class over the `speeds` view's known speeds.
/// Percentiles interpolate linearly between order statistics (position
/// p·(n − 1) in the sorted values; SQL `percentile_cont`, numpy's default).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpeedPercentiles {
    pub class: RoadUserClass,
    pub samples: u64,
    pub p15_mps: f64,
    pub p50_mps: f64,
    pub p85_mps: f64,
}

/// How often one class was at one risk level.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RiskLevelCount {
    pub class: RoadUserClass,
    pub level: RiskLevel,
    /// User-instants (rows of `risk`) at this level.
    pub observations: u64,
    /// Distinct objects with at least one instant at this level.
    pub users: u64,
}

/// Interactions at one level. The level of an interaction (a pair at an instant) is
/// the higher of its two users' risk levels at that instant ([`UNRATED`] when
/// neither has one); a pair's level is the highest over its instants.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InteractionLevelCount {
    /// `None`: [`UNRATED`] (shown and serialised as that name).
    #[serde(serialize_with = "level_or_unrated")]
    pub level: Option<RiskLevel>,
    /// Rows of `interactions` (pair-instants).
    pub pair_instants: u64,
    /// Distinct pairs whose highest level this is.
    pub pairs: u64,
}

/// A pair's lowest classical TTC (one event per pair: the instant of its minimum).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TtcEvent {
    pub object_a: i64,
    pub object_b: i64,
    pub class_a: RoadUserClass,
    pub class_b: RoadUserClass,
    pub t_s: f64,
    pub time_utc: String,
    pub ttc_s: f64,
    pub distance_m: f64,
    /// How fast the two were closing in at that instant, −d‖Δp‖/dt (negative: parting;
    /// None when the two speeds rows are not found).
    pub closing_mps: Option<f64>,
}

/// An observed post-encroachment event (a row of `pet`). Its time is when the
/// second user reached the conflict point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PetEvent {
    pub object_a: i64,
    pub object_b: i64,
    pub class_a: RoadUserClass,
    pub class_b: RoadUserClass,
    pub pet_s: f64,
    pub t_a_s: f64,
    pub t_b_s: f64,
    pub time_utc: String,
    pub x_m: f64,
    pub y_m: f64,
    pub first_object: i64,
}

/// The summary of one site under the session's formula version.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub site: String,
    pub formula_version: i64,
    pub interval_s: f64,
    pub first_t_s: f64,
    pub last_t_s: f64,
    /// Totals over the whole period, every class listed.
    pub totals: Vec<ClassCount>,
    /// The class with most users over the whole period (ties as in intervals).
    pub dominant_class: Option<RoadUserClass>,
    /// Every interval from the first to the last observation, empty ones included.
    pub intervals: Vec<IntervalCounts>,
    /// Classes with at least one known speed.
    pub speeds: Vec<SpeedPercentiles>,
    /// Per class and level, lowest level first; only combinations that occur.
    pub risk_levels: Vec<RiskLevelCount>,
    /// Per level, lowest first, then [`UNRATED`]; only levels that occur.
    pub interactions_by_level: Vec<InteractionLevelCount>,
    pub interactions: u64,
    pub interacting_pairs: u64,
    /// The pairs with the lowest TTC, lowest first.
    pub lowest_ttc: Vec<TtcEvent>,
    /// The lowest observed PETs, lowest first.
    pub lowest_pet: Vec<PetEvent>,
}

fn u(v: i64) -> u64 {
    u64::try_from(v).unwrap_or_default()
}

fn dominant(counts: &[ClassCount]) -> Option<RoadUserClass> {
    let mut best: Option<&ClassCount> = None;
    for c in counts {
        if c.users > 0 && best.is_none_or(|b| c.users > b.users) {
            best = Some(c);
        }
    }
    best.map(|c| c.class)
}

/// An interaction level's name: the level's, or [`UNRATED`].
pub fn level_name(level: Option<RiskLevel>) -> &'static str {
    level.map_or(UNRATED, RiskLevel::as_str)
}

fn level_or_unrated<S: serde::Serializer>(
    level: &Option<RiskLevel>,
    serializer: S,
) -> std::result::Result<S::Ok, S::Error> {
    serializer.serialize_str(level_name(*level))
}

/// The level of a [`RiskLevel::rank_sql`] rank (`None`: no level).
fn level_of_rank(rank: Option<i64>) -> Result<Option<RiskLevel>> {
    rank.map(|r| {
        usize::try_from(r)
            .ok()
            .and_then(|r| RiskLevel::ALL.get(r).copied())
            .ok_or_else(|| ReportError::Internal(format!("risk level rank {r}")))
    })
    .transpose()
}

/// [`summary_with`] listing the 5 lowest TTC and PET events.
pub async fn summary(session: &Session, site: &str, interval_s: f64) -> Result<Summary> {
    summary_with(
        session,
        site,
        &SummaryOptions {
            interval_s,
            ..SummaryOptions::default()
        },
    )
    .await
}

/// The summary of `site` from `positions` (counts) and the session's formula
/// version of `speeds`, `risk`, `interactions` and `pet`.
pub async fn summary_with(
    session: &Session,
    site: &str,
    options: &SummaryOptions,
) -> Result<Summary> {
    let interval_s = options.interval_s;
    if !(interval_s.is_finite() && interval_s >= 0.001) {
        return Err(ReportError::invalid(
            "interval_s",
            format!("must be at least 0.001 s, got {interval_s}"),
        ));
    }
    let version = data::derived_version(session)?;
    let s = quote(site);
    let i = lit(interval_s);

    // Totals.
    let b = data::sql(
        session,
        &format!(
            "SELECT class, count(DISTINCT (run_key, object_id)) AS users, count(*) AS observations, \
                    min(t_s) AS t0, max(t_s) AS t1 \
             FROM positions WHERE site = {s} GROUP BY class"
        ),
    )
    .await?;
    let cls = data::classes(&b, "class")?;
    if cls.is_empty() {
        return Err(data::no_data(session, site, "no positions").await);
    }
    let users = data::i64s_nn(&b, "users")?;
    let obs = data::i64s_nn(&b, "observations")?;
    let t0 = data::f64s_nn(&b, "t0")?;
    let t1 = data::f64s_nn(&b, "t1")?;
    let totals: Vec<ClassCount> = RoadUserClass::ALL
        .iter()
        .map(|&c| {
            let k = cls.iter().position(|&x| x == c);
            ClassCount {
                class: c,
                users: k.map_or(0, |k| u(users[k])),
                observations: k.map_or(0, |k| u(obs[k])),
            }
        })
        .collect();
    let first_t_s = t0.iter().copied().fold(f64::INFINITY, f64::min);
    let last_t_s = t1.iter().copied().fold(f64::NEG_INFINITY, f64::max);

    // Intervals, the same expression as the `counts` view.
    let first_k = (first_t_s / interval_s).floor();
    let last_k = (last_t_s / interval_s).floor();
    let n_intervals = last_k - first_k + 1.0;
    if n_intervals > MAX_INTERVALS as f64 {
        return Err(ReportError::invalid(
            "interval_s",
            format!(
                "{interval_s} s gives {n_intervals} intervals over the site's period \
                 (at most {MAX_INTERVALS}); use a longer interval"
            ),
        ));
    }
    let b = data::sql(
        session,
        &format!(
            "SELECT floor(t_s / {i}) * {i} AS interval_start_s, class, \
                    count(DISTINCT (run_key, object_id)) AS users, count(*) AS observations \
             FROM positions WHERE site = {s} GROUP BY floor(t_s / {i}) * {i}, class"
        ),
    )
    .await?;
    let starts = data::f64s_nn(&b, "interval_start_s")?;
    let cls = data::classes(&b, "class")?;
    let users = data::i64s_nn(&b, "users")?;
    let obs = data::i64s_nn(&b, "observations")?;
    let mut intervals: Vec<IntervalCounts> = (0..n_intervals as usize)
        .map(|k| {
            let start = (first_k + k as f64) * interval_s;
            IntervalCounts {
                interval_start_s: start,
                interval_start_utc: data::utc(start),
                counts: RoadUserClass::ALL
                    .iter()
                    .map(|&class| ClassCount {
                        class,
                        users: 0,
                        observations: 0,
                    })
                    .collect(),
                dominant_class: None,
            }
        })
        .collect();
    for r in 0..starts.len() {
        let k = ((starts[r] / interval_s).round() - first_k) as usize;
        let iv = intervals
            .get_mut(k)
            .ok_or_else(|| ReportError::Internal(format!("interval {} out of range", starts[r])))?;
        iv.interval_start_s = starts[r];
        let c = &mut iv.counts[data::class_index(cls[r])];
        c.users = u(users[r]);
        c.observations = u(obs[r]);
    }
    for iv in &mut intervals {
        iv.dominant_class = dominant(&iv.counts);
    }

    // Speeds.
    let b = data::sql(
        session,
        &format!(
            "SELECT class, count(*) AS n, \
                    percentile_cont(speed_mps, 0.15) AS p15, \
                    percentile_cont(speed_mps, 0.5) AS p50, \
                    percentile_cont(speed_mps, 0.85) AS p85 \
             FROM speeds WHERE site = {s} AND speed_mps IS NOT NULL GROUP BY class"
        ),
    )
    .await?;
    let cls = data::classes(&b, "class")?;
    let n = data::i64s_nn(&b, "n")?;
    let (p15, p50, p85) = (
        data::f64s_nn(&b, "p15")?,
        data::f64s_nn(&b, "p50")?,
        data::f64s_nn(&b, "p85")?,
    );
    let mut speeds: Vec<SpeedPercentiles> = (0..cls.len())
        .map(|k| SpeedPercentiles {
            class: cls[k],
            samples: u(n[k]),
            p15_mps: p15[k],
            p50_mps: p50[k],
            p85_mps: p85[k],
        })
        .collect();
    speeds.sort_by_key(|p| p.class);

    // Risk levels.
    let rank = RiskLevel::rank_sql("level");
    let b = data::sql(
        session,
        &format!(
            "SELECT class, {rank} AS rank, count(*) AS observations, \
                    count(DISTINCT (run_key, object_id)) AS users \
             FROM risk WHERE site = {s} GROUP BY class, {rank}"
        ),
    )
    .await?;
    let cls = data::classes(&b, "class")?;
    let ranks = data::i64s(&b, "rank")?;
    let obs = data::i64s_nn(&b, "observations")?;
    let users = data::i64s_nn(&b, "users")?;
    let mut risk_levels = Vec::new();
    for k in 0..cls.len() {
        if ranks[k].is_none() {
            return Err(ReportError::Internal(
                "risk has a level outside none/moderate/high/fatal_injury".into(),
            ));
        }
        let level = level_of_rank(ranks[k])?
            .ok_or_else(|| ReportError::Internal("risk has a row without a level".into()))?;
        risk_levels.push((
            (cls[k], level),
            RiskLevelCount {
                class: cls[k],
                level,
                observations: u(obs[k]),
                users: u(users[k]),
            },
        ));
    }
    risk_levels.sort_by_key(|(k, _)| *k);
    let risk_levels = risk_levels.into_iter().map(|(_, v)| v).collect();

    // Interactions by level.
    let b = data::sql(
        session,
        &format!(
            "WITH r AS (SELECT coalesce(run_key, '') AS run_key, object_id, \
                               CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms, \
                               {rank} AS rank FROM risk WHERE site = {s}), \
                  i AS (SELECT coalesce(run_key_a, '') AS run_key_a, object_a, \
                               coalesce(run_key_b, '') AS run_key_b, object_b, \
                               CAST(round(t_s * 1000.0) AS BIGINT) AS t_ms \
                        FROM interactions WHERE site = {s}), \
                  j AS (SELECT i.run_key_a, i.object_a, i.run_key_b, i.object_b, \
                               CASE WHEN ra.rank IS NULL THEN rb.rank \
                                    WHEN rb.rank IS NULL THEN ra.rank \
                                    WHEN ra.rank >= rb.rank THEN ra.rank ELSE rb.rank END AS rank \
                        FROM i LEFT JOIN r ra ON ra.run_key = i.run_key_a AND ra.object_id = i.object_a AND ra.t_ms = i.t_ms \
                               LEFT JOIN r rb ON rb.run_key = i.run_key_b AND rb.object_id = i.object_b AND rb.t_ms = i.t_ms), \
                  p AS (SELECT max(rank) AS rank FROM j GROUP BY run_key_a, object_a, run_key_b, object_b), \
                  a AS (SELECT rank, count(*) AS pair_instants FROM j GROUP BY rank), \
                  b AS (SELECT rank, count(*) AS pairs FROM p GROUP BY rank) \
             SELECT a.rank, a.pair_instants, coalesce(b.pairs, 0) AS pairs \
             FROM a LEFT JOIN b ON a.rank IS NOT DISTINCT FROM b.rank"
        ),
    )
    .await?;
    let ranks = data::i64s(&b, "rank")?;
    let pi = data::i64s_nn(&b, "pair_instants")?;
    let pairs = data::i64s_nn(&b, "pairs")?;
    let mut by_level: Vec<(i64, InteractionLevelCount)> = Vec::new();
    for k in 0..ranks.len() {
        by_level.push((
            ranks[k].unwrap_or(i64::MAX),
            InteractionLevelCount {
                level: level_of_rank(ranks[k])?,
                pair_instants: u(pi[k]),
                pairs: u(pairs[k]),
            },
        ));
    }
    by_level.sort_by_key(|(r, _)| *r);
    let interactions_by_level: Vec<InteractionLevelCount> =
        by_level.into_iter().map(|(_, v)| v).collect();
    let interactions = interactions_by_level.iter().map(|l| l.pair_instants).sum();
    let interacting_pairs = interactions_by_level.iter().map(|l| l.pairs).sum();

    // Lowest TTC, one event per pair.
    let limit = options.events;
    let b = data::sql(
        session,
        &format!(
            "WITH e AS ( \
               SELECT site, object_a, object_b, run_key_a, run_key_b, class_a, class_b, t_s, ttc_s, distance_m FROM ( \
                 SELECT site, object_a, object_b, run_key_a, run_key_b, class_a, class_b, t_s, ttc_s, distance_m, \
                        row_number() OVER (PARTITION BY run_key_a, object_a, run_key_b, object_b ORDER BY ttc_s, t_s) AS rn \
                 FROM interactions WHERE site = {s} AND ttc_s IS NOT NULL) \
               WHERE rn = 1 ORDER BY ttc_s, t_s, object_a, object_b LIMIT {limit}) \
             SELECT e.object_a, e.object_b, e.class_a, e.class_b, e.t_s, e.ttc_s, e.distance_m, \
                    -((b.x_m - a.x_m) * (b.vx_mps - a.vx_mps) + (b.y_m - a.y_m) * (b.vy_mps - a.vy_mps)) \
                      / e.distance_m AS closing_mps \
             FROM e \
             LEFT JOIN speeds a ON a.site = e.site AND a.object_id = e.object_a AND a.run_key = e.run_key_a \
                  AND round(a.t_s * 1000.0) = round(e.t_s * 1000.0) \
             LEFT JOIN speeds b ON b.site = e.site AND b.object_id = e.object_b AND b.run_key = e.run_key_b \
                  AND round(b.t_s * 1000.0) = round(e.t_s * 1000.0) \
             ORDER BY e.ttc_s, e.t_s, e.object_a, e.object_b"
        ),
    )
    .await?;
    let (oa, ob) = (
        data::i64s_nn(&b, "object_a")?,
        data::i64s_nn(&b, "object_b")?,
    );
    let (ca, cb) = (data::classes(&b, "class_a")?, data::classes(&b, "class_b")?);
    let (ts, ttc, dist) = (
        data::f64s_nn(&b, "t_s")?,
        data::f64s_nn(&b, "ttc_s")?,
        data::f64s_nn(&b, "distance_m")?,
    );
    let closing = data::f64s(&b, "closing_mps")?;
    let lowest_ttc = (0..oa.len())
        .map(|k| TtcEvent {
            closing_mps: closing[k],
            object_a: oa[k],
            object_b: ob[k],
            class_a: ca[k],
            class_b: cb[k],
            t_s: ts[k],
            time_utc: data::utc(ts[k]),
            ttc_s: ttc[k],
            distance_m: dist[k],
        })
        .collect();

    // Lowest PET.
    let b = data::sql(
        session,
        &format!(
            "SELECT object_a, object_b, class_a, class_b, pet_s, t_a_s, t_b_s, x_m, y_m, first_object \
             FROM pet WHERE site = {s} AND pet_s IS NOT NULL \
             ORDER BY pet_s, greatest(t_a_s, t_b_s), object_a, object_b LIMIT {limit}"
        ),
    )
    .await?;
    let (oa, ob) = (
        data::i64s_nn(&b, "object_a")?,
        data::i64s_nn(&b, "object_b")?,
    );
    let (ca, cb) = (data::classes(&b, "class_a")?, data::classes(&b, "class_b")?);
    let (pet, ta, tb) = (
        data::f64s_nn(&b, "pet_s")?,
        data::f64s_nn(&b, "t_a_s")?,
        data::f64s_nn(&b, "t_b_s")?,
    );
    let (xs, ys) = (data::f64s_nn(&b, "x_m")?, data::f64s_nn(&b, "y_m")?);
    let first = data::i64s_nn(&b, "first_object")?;
    let lowest_pet = (0..oa.len())
        .map(|k| PetEvent {
            object_a: oa[k],
            object_b: ob[k],
            class_a: ca[k],
            class_b: cb[k],
            pet_s: pet[k],
            t_a_s: ta[k],
            t_b_s: tb[k],
            time_utc: data::utc(ta[k].max(tb[k])),
            x_m: xs[k],
            y_m: ys[k],
            first_object: first[k],
        })
        .collect();

    Ok(Summary {
        site: site.to_owned(),
        formula_version: version,
        interval_s,
        first_t_s,
        last_t_s,
        dominant_class: dominant(&totals),
        totals,
        intervals,
        speeds,
        risk_levels,
        interactions_by_level,
        interactions,
        interacting_pairs,
        lowest_ttc,
        lowest_pet,
    })
}

/// A number for tables: up to 3 decimals, trailing zeros dropped.
fn num(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_owned()
    } else {
        s.to_owned()
    }
}

fn opt_class(c: Option<RoadUserClass>) -> String {
    c.map_or("-".to_owned(), |c| c.to_string())
}

/// A CSV field, quoted when it needs to be.
/// The columns of [`Summary::to_csv`].
pub const CSV_HEADER: &str = "section,site,formula_version,class,level,interval_start_s,interval_start_utc,object_a,object_b,t_s,metric,value";

#[derive(Default)]
struct CsvRow<'a> {
    section: &'a str,
    class: String,
    level: String,
    interval_start_s: String,
    interval_start_utc: String,
    object_a: String,
    object_b: String,
    t_s: String,
    metric: &'a str,
    value: String,
}

impl Summary {
    /// The summary as JSON (the struct's fields; classes in snake_case).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or_else(
            |e| serde_json::json!({ "error": format!("summary is not serialisable: {e}") }),
        )
    }

    /// The summary as Markdown tables.
    pub fn to_markdown(&self) -> String {
        let mut md = String::new();
        let mut line = |s: String| {
            md.push_str(&s);
            md.push('\n');
        };
        line(format!("# Site summary: {}", self.site));
        line(String::new());
        line(format!(
            "Formula version {}. Observed from {} to {}. Count interval {} s (UTC, aligned to the Unix epoch).",
            self.formula_version,
            data::utc(self.first_t_s),
            data::utc(self.last_t_s),
            num(self.interval_s)
        ));
        line(String::new());
        line("## Totals".into());
        line(String::new());
        line("| class | users | observations |".into());
        line("|---|---:|---:|".into());
        for c in &self.totals {
            line(format!(
                "| {} | {} | {} |",
                c.class, c.users, c.observations
            ));
        }
        line(String::new());
        line(format!(
            "Dominant class: {}.",
            opt_class(self.dominant_class)
        ));
        line(String::new());
        line("## Users per interval".into());
        line(String::new());
        let classes = RoadUserClass::ALL
            .iter()
            .map(|c| c.as_str())
            .collect::<Vec<_>>()
            .join(" | ");
        line(format!("| interval start (UTC) | {classes} | dominant |"));
        line(format!(
            "|---|{}---|",
            "---:|".repeat(RoadUserClass::ALL.len())
        ));
        for iv in &self.intervals {
            let counts = iv
                .counts
                .iter()
                .map(|c| c.users.to_string())
                .collect::<Vec<_>>()
                .join(" | ");
            line(format!(
                "| {} | {counts} | {} |",
                iv.interval_start_utc,
                opt_class(iv.dominant_class)
            ));
        }
        line(String::new());
        line("## Speeds (m/s)".into());
        line(String::new());
        line("| class | samples | p15 | p50 | p85 |".into());
        line("|---|---:|---:|---:|---:|".into());
        for s in &self.speeds {
            line(format!(
                "| {} | {} | {} | {} | {} |",
                s.class,
                s.samples,
                num(s.p15_mps),
                num(s.p50_mps),
                num(s.p85_mps)
            ));
        }
        line(String::new());
        line("## Risk levels (user-instants)".into());
        line(String::new());
        line("| class | level | observations | users |".into());
        line("|---|---|---:|---:|".into());
        for r in &self.risk_levels {
            line(format!(
                "| {} | {} | {} | {} |",
                r.class, r.level, r.observations, r.users
            ));
        }
        line(String::new());
        line(format!(
            "## Interactions by risk level ({} pair-instants, {} pairs)",
            self.interactions, self.interacting_pairs
        ));
        line(String::new());
        line("| level | pair-instants | pairs |".into());
        line("|---|---:|---:|".into());
        for l in &self.interactions_by_level {
            line(format!(
                "| {} | {} | {} |",
                level_name(l.level),
                l.pair_instants,
                l.pairs
            ));
        }
        line(String::new());
        line("## Lowest TTC (one event per pair)".into());
        line(String::new());
        line(
            "| time (UTC) | object a | object b | classes | TTC (s) | distance (m) | closing (m/s) |"
                .into(),
        );
        line("|---|---:|---:|---|---:|---:|---:|".into());
        for e in &self.lowest_ttc {
            line(format!(
                "| {} | {} | {} | {} / {} | {} | {} | {} |",
                e.time_utc,
                e.object_a,
                e.object_b,
                e.class_a,
                e.class_b,
                num(e.ttc_s),
                num(e.distance_m),
                e.closing_mps.map(num).unwrap_or_default()
            ));
        }
        line(String::new());
        line("## Lowest PET".into());
        line(String::new());
        line(
            "| time (UTC, second passage) | object a | object b | classes | PET (s) | first | x (m) | y (m) |"
                .into(),
        );
        line("|---|---:|---:|---|---:|---:|---:|---:|".into());
        for e in &self.lowest_pet {
            line(format!(
                "| {} | {} | {} | {} / {} | {} | {} | {} | {} |",
                e.time_utc,
                e.object_a,
                e.object_b,
                e.class_a,
                e.class_b,
                num(e.pet_s),
                e.first_object,
                num(e.x_m),
                num(e.y_m)
            ));
        }
        md
    }

    /// The summary as one long ("tidy") CSV table: one figure per row, columns
    /// [`CSV_HEADER`], empty where a column does not apply. Sections: `total`,
    /// `interval`, `dominant_class` (value = class; interval columns empty for the
    /// whole period), `speed`, `risk_level`, `interactions_by_level`, `lowest_ttc`,
    /// `lowest_pet`.
    pub fn to_csv(&self) -> String {
        let mut rows: Vec<CsvRow> = Vec::new();
        for c in &self.totals {
            for (metric, v) in [("users", c.users), ("observations", c.observations)] {
                rows.push(CsvRow {
                    section: "total",
                    class: c.class.to_string(),
                    metric,
                    value: v.to_string(),
                    ..CsvRow::default()
                });
            }
        }
        rows.push(CsvRow {
            section: "dominant_class",
            metric: "class",
            value: self
                .dominant_class
                .map(|c| c.to_string())
                .unwrap_or_default(),
            ..CsvRow::default()
        });
        for iv in &self.intervals {
            for c in &iv.counts {
                for (metric, v) in [("users", c.users), ("observations", c.observations)] {
                    rows.push(CsvRow {
                        section: "interval",
                        class: c.class.to_string(),
                        interval_start_s: iv.interval_start_s.to_string(),
                        interval_start_utc: iv.interval_start_utc.clone(),
                        metric,
                        value: v.to_string(),
                        ..CsvRow::default()
                    });
                }
            }
            rows.push(CsvRow {
                section: "dominant_class",
                interval_start_s: iv.interval_start_s.to_string(),
                interval_start_utc: iv.interval_start_utc.clone(),
                metric: "class",
                value: iv.dominant_class.map(|c| c.to_string()).unwrap_or_default(),
                ..CsvRow::default()
            });
        }
        for s in &self.speeds {
            for (metric, v) in [
                ("samples", s.samples as f64),
                ("p15_mps", s.p15_mps),
                ("p50_mps", s.p50_mps),
                ("p85_mps", s.p85_mps),
            ] {
                rows.push(CsvRow {
                    section: "speed",
                    class: s.class.to_string(),
                    metric,
                    value: v.to_string(),
                    ..CsvRow::default()
                });
            }
        }
        for r in &self.risk_levels {
            for (metric, v) in [("observations", r.observations), ("users", r.users)] {
                rows.push(CsvRow {
                    section: "risk_level",
                    class: r.class.to_string(),
                    level: r.level.to_string(),
                    metric,
                    value: v.to_string(),
                    ..CsvRow::default()
                });
            }
        }
        for l in &self.interactions_by_level {
            for (metric, v) in [("pair_instants", l.pair_instants), ("pairs", l.pairs)] {
                rows.push(CsvRow {
                    section: "interactions_by_level",
                    level: level_name(l.level).to_owned(),
                    metric,
                    value: v.to_string(),
                    ..CsvRow::default()
                });
            }
        }
        for e in &self.lowest_ttc {
            rows.push(CsvRow {
                section: "lowest_ttc",
                class: format!("{}/{}", e.class_a, e.class_b),
                object_a: e.object_a.to_string(),
                object_b: e.object_b.to_string(),
                t_s: e.t_s.to_string(),
                metric: "ttc_s",
                value: e.ttc_s.to_string(),
                ..CsvRow::default()
            });
        }
        for e in &self.lowest_pet {
            rows.push(CsvRow {
                section: "lowest_pet",
                class: format!("{}/{}", e.class_a, e.class_b),
                object_a: e.object_a.to_string(),
                object_b: e.object_b.to_string(),
                t_s: e.t_a_s.max(e.t_b_s).to_string(),
                metric: "pet_s",
                value: e.pet_s.to_string(),
                ..CsvRow::default()
            });
        }
        // Fields are quoted where they need it (RFC 4180); lines end in \n.
        let mut w = csv::WriterBuilder::new()
            .terminator(csv::Terminator::Any(b'\n'))
            .from_writer(Vec::new());
        let version = self.formula_version.to_string();
        let written: csv::Result<()> = std::iter::once(CSV_HEADER.split(',').collect::<Vec<_>>())
            .chain(rows.iter().map(|r| {
                vec![
                    r.section,
                    &self.site,
                    &version,
                    &r.class,
                    &r.level,
                    &r.interval_start_s,
                    &r.interval_start_utc,
                    &r.object_a,
                    &r.object_b,
                    &r.t_s,
                    r.metric,
                    &r.value,
                ]
            }))
            .try_for_each(|record| w.write_record(record));
        let bytes = written
            .and_then(|()| w.into_inner().map_err(|e| e.into_error().into()))
            .expect("writing CSV into memory cannot fail");
        String::from_utf8(bytes).expect("the fields are UTF-8")
    }
}
