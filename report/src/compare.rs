//! What changed between two formula versions: the parameters, each view's rows, the
//! counts by pyramid level, conflicts by type and severity, and the pairs whose
//! lowest TTC or observed PET moved most; as Markdown and JSON.
//!
//! Both versions must be derived. Everything is read from the views' `VIEW_all`
//! tables, so any two versions of the store compare, whichever the session shows.

use std::collections::{BTreeMap, BTreeSet};

use crosswatch_query::Session;
use serde::Serialize;

use crate::data::{self, quote};
use crate::{ReportError, Result};

/// How a comparison is made.
#[derive(Debug, Clone, PartialEq)]
pub struct CompareOptions {
    pub from_version: i64,
    pub to_version: i64,
    /// Only this site (all sites when None).
    pub site: Option<String>,
    /// How many movers to list per metric.
    pub movers: usize,
}

/// A formula parameter whose value differs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChangedParameter {
    pub key: String,
    pub from: String,
    pub to: String,
}

/// A count in both versions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CountChange {
    /// What is counted: a view's name, a level, a conflict type and severity.
    pub name: String,
    pub from: u64,
    pub to: u64,
    /// to − from.
    pub change: i64,
}

/// A pair whose metric changed, appeared or disappeared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mover {
    pub site: String,
    pub object_a: i64,
    pub object_b: i64,
    pub class_a: String,
    pub class_b: String,
    /// The pair's value in each version (None: no value in that version).
    pub from: Option<f64>,
    pub to: Option<f64>,
}

impl Mover {
    /// to − from, None unless both have a value.
    pub fn change(&self) -> Option<f64> {
        Some(self.to? - self.from?)
    }
}

/// The movers of one metric.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Movers {
    /// `min_ttc_s` (a pair's lowest TTC over its encounters) or `pet_s` (observed PET).
    pub metric: String,
    /// Pairs with a value in both versions and a different one.
    pub changed: u64,
    /// Pairs with a value only in the later version, or only in the earlier.
    pub appeared: u64,
    pub disappeared: u64,
    /// The pairs that gained or lost a value first (lowest value first), then the
    /// largest absolute changes; at most [`CompareOptions::movers`].
    pub top: Vec<Mover>,
}

/// Two formula versions compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub from_version: i64,
    pub to_version: i64,
    pub site: Option<String>,
    pub parameters: Vec<ChangedParameter>,
    /// Rows per view derived in both versions, in view order.
    pub rows: Vec<CountChange>,
    /// `risk` user-instants per pyramid level (lowest level first).
    pub risk_levels: Vec<CountChange>,
    /// `encounters` per level (the highest either user reached).
    pub encounter_levels: Vec<CountChange>,
    /// `conflicts` per type and severity (empty without site views).
    pub conflicts: Vec<CountChange>,
    pub movers: Vec<Movers>,
}

/// Compares two derived formula versions.
pub async fn compare(session: &Session, options: &CompareOptions) -> Result<Comparison> {
    let (a, b) = (options.from_version, options.to_version);
    let params = formula_entries(session).await?;
    for v in [a, b] {
        if !params.contains_key(&v) {
            let known: Vec<_> = params.keys().collect();
            return Err(ReportError::Invalid {
                name: format!("formula version {v}"),
                problem: format!("not in the log (formula versions: {known:?})"),
            });
        }
    }
    // The versions with published partitions (the session read their manifests), not
    // a scan of every speeds row.
    let derived: BTreeSet<i64> = session.derived_versions.iter().copied().collect();
    for v in [a, b] {
        if !derived.contains(&v) {
            return Err(ReportError::Invalid {
                name: format!("formula version {v}"),
                problem: format!(
                    "has not been derived (derived: {derived:?}); run `crosswatch derive` with its parameters"
                ),
            });
        }
    }
    // Site views exist for a version derived with a site geometry.
    let with_site = |v: i64| params[&v].contains_key("site_geometry_sha256");
    let site_views = with_site(a) && with_site(b);
    let site = match &options.site {
        Some(s) => format!("site = {}", quote(s)),
        None => "true".into(),
    };
    let parameters = changed_parameters(&params[&a], &params[&b]);

    let mut rows = Vec::new();
    for view in crosswatch_query::views::VIEWS {
        let table = format!("{}_all", view.name);
        let site_view = view.kind == crosswatch_query::views::ViewKind::Site;
        if (site_view && !site_views) || !has_table(session, &table) {
            continue;
        }
        let counts = grouped(session, view.name, "'rows'", &site, a, b).await?;
        let (from, to) = counts.first().map_or((0, 0), |c| (c.from, c.to));
        rows.push(change(view.name, from, to));
    }
    let level_order = |mut counts: Vec<CountChange>| {
        let rank = |n: &str| {
            n.parse::<crosswatch_schema::RiskLevel>()
                .map_or(usize::MAX, |l| l.rank())
        };
        counts.sort_by_key(|c| rank(&c.name));
        counts
    };
    let risk_levels = level_order(grouped(session, "risk", "level", &site, a, b).await?);
    let encounter_levels = level_order(grouped(session, "encounters", "level", &site, a, b).await?);
    let conflicts = if site_views && has_table(session, "conflicts_all") {
        grouped(
            session,
            "conflicts",
            "concat(type, ' / ', severity)",
            &site,
            a,
            b,
        )
        .await?
    } else {
        Vec::new()
    };
    let ttc = "SELECT site, run_key_a, object_a, run_key_b, object_b, class_a, class_b, \
               min(min_ttc_s) AS value FROM encounters_all WHERE formula_version = {v} AND {site} \
               AND min_ttc_s IS NOT NULL GROUP BY site, run_key_a, object_a, run_key_b, object_b, class_a, class_b";
    let pet = "SELECT site, run_key_a, object_a, run_key_b, object_b, class_a, class_b, \
               min(pet_s) AS value FROM pet_all WHERE formula_version = {v} AND {site} \
               GROUP BY site, run_key_a, object_a, run_key_b, object_b, class_a, class_b";
    let mut movers = Vec::new();
    for (metric, sql) in [("min_ttc_s", ttc), ("pet_s", pet)] {
        let of = |v: i64| sql.replace("{v}", &v.to_string()).replace("{site}", &site);
        let from = pair_values(session, &of(a)).await?;
        let to = pair_values(session, &of(b)).await?;
        movers.push(rank_movers(metric, from, to, options.movers));
    }
    Ok(Comparison {
        from_version: a,
        to_version: b,
        site: options.site.clone(),
        parameters,
        rows,
        risk_levels,
        encounter_levels,
        conflicts,
        movers,
    })
}

fn change(name: &str, from: u64, to: u64) -> CountChange {
    CountChange {
        name: name.to_owned(),
        from,
        to,
        change: to as i64 - from as i64,
    }
}

/// Every formula version's settable parameters.
async fn formula_entries(session: &Session) -> Result<BTreeMap<i64, BTreeMap<String, String>>> {
    let b = data::sql(
        session,
        "SELECT formula_version, params_json FROM formula_sets ORDER BY formula_version",
    )
    .await?;
    let (v, json) = (
        data::i64s_nn(&b, "formula_version")?,
        data::strs(&b, "params_json")?,
    );
    let mut out = BTreeMap::new();
    for (v, json) in v.into_iter().zip(json) {
        let json = json.unwrap_or_default();
        let params = crosswatch_schema::FormulaParams::from_json(&json)
            .map_err(|e| ReportError::Internal(format!("formula version {v} in the log: {e}")))?;
        out.insert(v, params.entries().into_iter().collect());
    }
    Ok(out)
}

fn changed_parameters(
    a: &BTreeMap<String, String>,
    b: &BTreeMap<String, String>,
) -> Vec<ChangedParameter> {
    let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| ChangedParameter {
            key: k.clone(),
            from: a.get(k).cloned().unwrap_or_default(),
            to: b.get(k).cloned().unwrap_or_default(),
        })
        .collect()
}

/// Whether the session has a table of this name (a view never derived has none).
fn has_table(session: &Session, name: &str) -> bool {
    session.ctx.table_exist(name).unwrap_or(false)
}

/// Rows of `view` in versions a and b grouped by `key` (SQL), both versions' groups.
async fn grouped(
    session: &Session,
    view: &str,
    key: &str,
    site: &str,
    a: i64,
    b: i64,
) -> Result<Vec<CountChange>> {
    let batches = data::sql(
        session,
        &format!(
            "SELECT CAST({key} AS VARCHAR) AS name, \
                    sum(CASE WHEN formula_version = {a} THEN 1 ELSE 0 END) AS n_from, \
                    sum(CASE WHEN formula_version = {b} THEN 1 ELSE 0 END) AS n_to \
             FROM {view}_all WHERE formula_version IN ({a}, {b}) AND {site} \
             GROUP BY CAST({key} AS VARCHAR) ORDER BY name"
        ),
    )
    .await?;
    let names = data::strs(&batches, "name")?;
    let (from, to) = (
        data::i64s_nn(&batches, "n_from")?,
        data::i64s_nn(&batches, "n_to")?,
    );
    Ok((0..names.len())
        .map(|k| {
            change(
                names[k].as_deref().unwrap_or("(none)"),
                from[k] as u64,
                to[k] as u64,
            )
        })
        .collect())
}

type PairKey = (String, String, i64, String, i64);

/// (site, run_key_a, object_a, run_key_b, object_b) → (class_a, class_b, value).
async fn pair_values(
    session: &Session,
    sql: &str,
) -> Result<BTreeMap<PairKey, (String, String, f64)>> {
    let b = data::sql(session, sql).await?;
    let (site, rka, rkb) = (
        data::strs(&b, "site")?,
        data::strs(&b, "run_key_a")?,
        data::strs(&b, "run_key_b")?,
    );
    let (oa, ob) = (
        data::i64s_nn(&b, "object_a")?,
        data::i64s_nn(&b, "object_b")?,
    );
    let (ca, cb) = (data::strs(&b, "class_a")?, data::strs(&b, "class_b")?);
    let value = data::f64s_nn(&b, "value")?;
    let s = |v: &Option<String>| v.clone().unwrap_or_default();
    Ok((0..oa.len())
        .map(|k| {
            (
                (s(&site[k]), s(&rka[k]), oa[k], s(&rkb[k]), ob[k]),
                (s(&ca[k]), s(&cb[k]), value[k]),
            )
        })
        .collect())
}

fn rank_movers(
    metric: &str,
    from: BTreeMap<PairKey, (String, String, f64)>,
    to: BTreeMap<PairKey, (String, String, f64)>,
    limit: usize,
) -> Movers {
    let keys: BTreeSet<&PairKey> = from.keys().chain(to.keys()).collect();
    let mut all: Vec<Mover> = keys
        .into_iter()
        .filter_map(|k| {
            let (f, t) = (from.get(k), to.get(k));
            let (class_a, class_b) = f.or(t).map(|c| (c.0.clone(), c.1.clone()))?;
            let mover = Mover {
                site: k.0.clone(),
                object_a: k.2,
                object_b: k.4,
                class_a,
                class_b,
                from: f.map(|v| v.2),
                to: t.map(|v| v.2),
            };
            (mover.from != mover.to).then_some(mover)
        })
        .collect();
    let appeared = all.iter().filter(|m| m.from.is_none()).count() as u64;
    let disappeared = all.iter().filter(|m| m.to.is_none()).count() as u64;
    let changed = all.len() as u64 - appeared - disappeared;
    // Gained or lost first, lowest value first; then the largest |change|.
    all.sort_by(|x, y| {
        let key = |m: &Mover| match m.change() {
            None => (0, m.from.or(m.to).unwrap_or(f64::INFINITY)),
            Some(c) => (1, -c.abs()),
        };
        let (kx, ky) = (key(x), key(y));
        kx.0.cmp(&ky.0)
            .then(kx.1.total_cmp(&ky.1))
            .then((x.object_a, x.object_b).cmp(&(y.object_a, y.object_b)))
    });
    all.truncate(limit);
    Movers {
        metric: metric.to_owned(),
        changed,
        appeared,
        disappeared,
        top: all,
    }
}

fn num(v: Option<f64>) -> String {
    v.map(|v| format!("{:.3}", v)).unwrap_or_else(|| "–".into())
}

impl Comparison {
    /// The comparison as Markdown.
    pub fn to_markdown(&self) -> String {
        let mut out = String::new();
        let mut line = |s: String| {
            out.push_str(&s);
            out.push('\n');
        };
        let scope = self
            .site
            .as_deref()
            .map(|s| format!(", site {s}"))
            .unwrap_or_default();
        line(format!(
            "# Formula version {} → {}{scope}",
            self.from_version, self.to_version
        ));
        line(String::new());
        line("## Parameters changed".into());
        line(String::new());
        if self.parameters.is_empty() {
            line("None: the two versions have the same parameters.".into());
        } else {
            line("| parameter | from | to |".into());
            line("|---|---|---|".into());
            for p in &self.parameters {
                line(format!("| `{}` | {} | {} |", p.key, p.from, p.to));
            }
        }
        let mut table = |title: &str, what: &str, counts: &[CountChange]| {
            line(String::new());
            line(format!("## {title}"));
            line(String::new());
            if counts.is_empty() {
                line("None in either version.".into());
                return;
            }
            line(format!(
                "| {what} | v{} | v{} | change |",
                self.from_version, self.to_version
            ));
            line("|---|---:|---:|---:|".into());
            for c in counts {
                line(format!(
                    "| {} | {} | {} | {:+} |",
                    c.name, c.from, c.to, c.change
                ));
            }
        };
        table("Rows per view", "view", &self.rows);
        table("Risk user-instants by level", "level", &self.risk_levels);
        table("Encounters by level", "level", &self.encounter_levels);
        table(
            "Conflicts by type and severity",
            "type / severity",
            &self.conflicts,
        );
        for m in &self.movers {
            line(String::new());
            line(format!(
                "## Biggest movers: {} ({} changed, {} appeared, {} disappeared)",
                m.metric, m.changed, m.appeared, m.disappeared
            ));
            line(String::new());
            if m.top.is_empty() {
                line("No pair changed.".into());
                continue;
            }
            line(format!(
                "| site | object a | object b | classes | v{} | v{} | change |",
                self.from_version, self.to_version
            ));
            line("|---|---:|---:|---|---:|---:|---:|".into());
            for p in &m.top {
                line(format!(
                    "| {} | {} | {} | {} / {} | {} | {} | {} |",
                    p.site,
                    p.object_a,
                    p.object_b,
                    p.class_a,
                    p.class_b,
                    num(p.from),
                    num(p.to),
                    p.change()
                        .map(|c| format!("{c:+.3}"))
                        .unwrap_or_else(|| "–".into())
                ));
            }
        }
        out
    }

    /// The comparison as one JSON document.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a comparison always serialises")
    }
}
