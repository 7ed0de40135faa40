//! What changed between two formula versions: the parameters, each view's rows, the
//! counts by pyramid level, conflicts by type and severity, and the pairs whose
//! lowest TTC or observed PET moved most; as Markdown and JSON.
//!
//! Both versions must be derived. Everything is read from the views' `VIEW_all`
//! tables and the partitions' manifests (rows per view), so any two versions of the
//! store compare, whichever the session shows.

use std::collections::{BTreeMap, BTreeSet};

use crosswatch_query::Session;
use serde::Serialize;

use crate::data::{self, quote};
use crate::{ReportError, Result};
use movers::PairKey;

mod movers;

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
        // From the partitions' manifests: no file is read.
        let count = |v| session.derived_row_count(view.name, v, options.site.as_deref());
        rows.push(change(view.name, count(a), count(b)));
    }
    let level_order = |mut counts: Vec<CountChange>| {
        let rank = |n: &str| {
            n.parse::<crosswatch_schema::RiskLevel>()
                .map_or(usize::MAX, |l| l.rank())
        };
        counts.sort_by_key(|c| rank(&c.name));
        counts
    };
    // From the daily counts when every partition of both versions has them (a
    // partition derived before `risk_levels` existed has not), else every instant.
    let summarised = [a, b].iter().all(|&v| {
        has_table(session, "risk_levels_all")
            && session.partitions_with("risk", v) == session.partitions_with("risk_levels", v)
    });
    let risk_levels = level_order(if summarised {
        grouped(session, "risk_levels", LEVEL, "instants", &site, a, b).await?
    } else {
        grouped(session, "risk", LEVEL, "1", &site, a, b).await?
    });
    let encounter_levels =
        level_order(grouped(session, "encounters", LEVEL, "1", &site, a, b).await?);
    let conflicts = if site_views && has_table(session, "conflicts_all") {
        let by_type = ("concat(type, ' / ', severity)", "type, severity");
        grouped(session, "conflicts", by_type, "1", &site, a, b).await?
    } else {
        Vec::new()
    };
    let mut movers = Vec::new();
    for (metric, view, present) in [
        ("min_ttc_s", "encounters", "min_ttc_s IS NOT NULL"),
        ("pet_s", "pet", "true"),
    ] {
        movers.push(
            ranked_movers(session, metric, view, present, &site, a, b, options.movers).await?,
        );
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

/// Pyramid levels by name.
const LEVEL: (&str, &str) = ("CAST(level AS VARCHAR)", "level");

/// The sum of `weight` (SQL: `1` counts rows) over the rows of `view` in versions a
/// and b, grouped by `key`: (its name, an SQL expression of the group columns; the
/// group columns). Naming the groups, not every row, keeps a concat out of the scan.
async fn grouped(
    session: &Session,
    view: &str,
    (name, group_by): (&str, &str),
    weight: &str,
    site: &str,
    a: i64,
    b: i64,
) -> Result<Vec<CountChange>> {
    let batches = data::sql(
        session,
        &format!(
            "SELECT {name} AS name, \
                    sum(CASE WHEN formula_version = {a} THEN {weight} ELSE 0 END) AS n_from, \
                    sum(CASE WHEN formula_version = {b} THEN {weight} ELSE 0 END) AS n_to \
             FROM {view}_all WHERE formula_version IN ({a}, {b}) AND {site} \
             GROUP BY {group_by} ORDER BY name"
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

/// The movers of `metric` (a column of `view`): each pair's lowest value in versions
/// a and b (rows where `present` holds), ranked in one streamed pass
/// ([`movers::pass`]). The classes are looked up for the top pairs only.
#[allow(clippy::too_many_arguments)]
async fn ranked_movers(
    session: &Session,
    metric: &str,
    view: &str,
    present: &str,
    site: &str,
    a: i64,
    b: i64,
    limit: usize,
) -> Result<Movers> {
    let rows =
        format!("FROM {view}_all WHERE formula_version IN ({a}, {b}) AND {site} AND {present}");
    let ranked = movers::pass(session, metric, &rows, a, b, limit).await?;
    let keys: Vec<PairKey> = ranked.top.iter().map(|m| m.key.clone()).collect();
    let classes = pair_classes(session, &rows, &keys).await?;
    let top = ranked
        .top
        .into_iter()
        .map(|m| {
            let (class_a, class_b) = classes.get(&m.key).cloned().unwrap_or_default();
            let (site, _, object_a, _, object_b) = m.key;
            Mover {
                site,
                object_a,
                object_b,
                class_a,
                class_b,
                from: m.from,
                to: m.to,
            }
        })
        .collect();
    Ok(Movers {
        metric: metric.to_owned(),
        changed: ranked.changed,
        appeared: ranked.appeared,
        disappeared: ranked.disappeared,
        top,
    })
}

/// The classes (lowest over the pair's `rows`) of each of these pairs.
async fn pair_classes(
    session: &Session,
    rows: &str,
    pairs: &[PairKey],
) -> Result<BTreeMap<PairKey, (String, String)>> {
    if pairs.is_empty() {
        return Ok(BTreeMap::new());
    }
    let list = |object: fn(&PairKey) -> i64| {
        let set: BTreeSet<i64> = pairs.iter().map(object).collect();
        set.iter()
            .map(i64::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    };
    let batches = data::sql(
        session,
        &format!(
            "SELECT site, run_key_a, object_a, run_key_b, object_b, \
                    min(class_a) AS class_a, min(class_b) AS class_b \
             {rows} AND object_a IN ({}) AND object_b IN ({}) \
             GROUP BY site, run_key_a, object_a, run_key_b, object_b",
            list(|p| p.2),
            list(|p| p.4)
        ),
    )
    .await?;
    let text = |name: &str| -> Result<Vec<String>> {
        Ok(data::strs(&batches, name)?
            .into_iter()
            .map(Option::unwrap_or_default)
            .collect())
    };
    let (sites, run_a, run_b, class_a, class_b) = (
        text("site")?,
        text("run_key_a")?,
        text("run_key_b")?,
        text("class_a")?,
        text("class_b")?,
    );
    let (object_a, object_b) = (
        data::i64s_nn(&batches, "object_a")?,
        data::i64s_nn(&batches, "object_b")?,
    );
    Ok((0..sites.len())
        .map(|k| {
            let key = (
                sites[k].clone(),
                run_a[k].clone(),
                object_a[k],
                run_b[k].clone(),
                object_b[k],
            );
            (key, (class_a[k].clone(), class_b[k].clone()))
        })
        .collect())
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
