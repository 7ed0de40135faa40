//! Reading the views: SQL text helpers, typed columns out of record batches, the
//! occupancy grid (derived, or recomputed for a time range), UTC formatting.

use std::collections::BTreeMap;

use arrow::array::{Array, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::compute::cast;
use arrow::datatypes::DataType;
use crosswatch_query::Session;
use crosswatch_schema::RoadUserClass;

use crate::{ReportError, Result};

/// A SQL string literal (single quotes doubled).
pub(crate) fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''"))
}

/// A float literal DataFusion reads as Float64 (the views' own).
pub(crate) use crosswatch_query::views::float_literal as lit;

/// Runs one statement in the session.
pub(crate) async fn sql(session: &Session, q: &str) -> Result<Vec<RecordBatch>> {
    Ok(crosswatch_query::run_sql(&session.ctx, q).await?)
}

/// The formula version the session's unsuffixed views show; an error when nothing
/// has been derived.
pub(crate) fn derived_version(session: &Session) -> Result<i64> {
    session.formula_version.ok_or(ReportError::NotDerived)
}

/// A column of a query result, as the engine gave it.
pub(crate) fn named<'a>(batch: &'a RecordBatch, name: &str) -> Result<&'a arrow::array::ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| ReportError::Internal(format!("query result has no column {name:?}")))
}

/// A column of a query result, cast to `to` (no copy when it is of that type).
pub(crate) fn column(
    batch: &RecordBatch,
    name: &str,
    to: &DataType,
) -> Result<arrow::array::ArrayRef> {
    Ok(cast(named(batch, name)?, to)?)
}

/// A column as f64 (NULL → None), over all batches.
pub(crate) fn f64s(batches: &[RecordBatch], name: &str) -> Result<Vec<Option<f64>>> {
    let mut out = Vec::new();
    for b in batches {
        let a = column(b, name, &DataType::Float64)?;
        let a = a
            .as_any()
            .downcast_ref::<Float64Array>()
            .ok_or_else(|| ReportError::Internal(format!("{name}: cast to f64 failed")))?;
        out.extend((0..a.len()).map(|i| a.is_valid(i).then(|| a.value(i))));
    }
    Ok(out)
}

/// A column as i64 (NULL → None), over all batches.
pub(crate) fn i64s(batches: &[RecordBatch], name: &str) -> Result<Vec<Option<i64>>> {
    let mut out = Vec::new();
    for b in batches {
        let a = column(b, name, &DataType::Int64)?;
        let a = a
            .as_any()
            .downcast_ref::<Int64Array>()
            .ok_or_else(|| ReportError::Internal(format!("{name}: cast to i64 failed")))?;
        out.extend((0..a.len()).map(|i| a.is_valid(i).then(|| a.value(i))));
    }
    Ok(out)
}

/// A column as strings (NULL → None), over all batches.
pub(crate) fn strs(batches: &[RecordBatch], name: &str) -> Result<Vec<Option<String>>> {
    let mut out = Vec::new();
    for b in batches {
        let a = column(b, name, &DataType::Utf8)?;
        let a = a
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| ReportError::Internal(format!("{name}: cast to utf8 failed")))?;
        out.extend((0..a.len()).map(|i| a.is_valid(i).then(|| a.value(i).to_owned())));
    }
    Ok(out)
}

/// A non-null column as f64.
pub(crate) fn f64s_nn(batches: &[RecordBatch], name: &str) -> Result<Vec<f64>> {
    f64s(batches, name)?
        .into_iter()
        .map(|v| v.ok_or_else(|| ReportError::Internal(format!("{name}: unexpected NULL"))))
        .collect()
}

/// A non-null column as i64.
pub(crate) fn i64s_nn(batches: &[RecordBatch], name: &str) -> Result<Vec<i64>> {
    i64s(batches, name)?
        .into_iter()
        .map(|v| v.ok_or_else(|| ReportError::Internal(format!("{name}: unexpected NULL"))))
        .collect()
}

/// A non-null column of road-user classes.
pub(crate) fn classes(batches: &[RecordBatch], name: &str) -> Result<Vec<RoadUserClass>> {
    strs(batches, name)?
        .into_iter()
        .map(|v| {
            let v = v.ok_or_else(|| ReportError::Internal(format!("{name}: unexpected NULL")))?;
            v.parse::<RoadUserClass>()
                .map_err(|_| ReportError::Internal(format!("{name}: unknown class {v:?}")))
        })
        .collect()
}

/// Index of a class in [`RoadUserClass::ALL`].
pub(crate) fn class_index(c: RoadUserClass) -> usize {
    RoadUserClass::ALL
        .iter()
        .position(|&k| k == c)
        .unwrap_or_default()
}

/// The sites that have positions, for error messages.
pub(crate) async fn sites(session: &Session) -> Result<Vec<String>> {
    let b = sql(session, "SELECT DISTINCT site FROM positions ORDER BY site").await?;
    Ok(strs(&b, "site")?.into_iter().flatten().collect())
}

/// A `NoData` error that lists the sites that do have data.
pub(crate) async fn no_data(session: &Session, site: &str, what: &str) -> ReportError {
    let known = match sites(session).await {
        Ok(s) if s.is_empty() => " (the store has no positions at all)".to_owned(),
        Ok(s) => format!(" (sites with positions: {})", s.join(", ")),
        Err(e) => return e,
    };
    ReportError::NoData {
        site: site.to_owned(),
        what: format!("{what}{known}"),
    }
}

/// Users and observations of one occupancy cell, per class (index as in
/// [`RoadUserClass::ALL`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct CellCounts {
    pub users: [u64; 4],
    pub observations: [u64; 4],
}

/// The occupancy cells of one site.
#[derive(Debug, Clone)]
pub(crate) struct Grid {
    pub cell_m: f64,
    pub cells: BTreeMap<(i64, i64), CellCounts>,
}

/// The grid cell size of the session's formula version: the derived grid's
/// `cell_m` (every row of one version has the same).
async fn cell_m(session: &Session) -> Result<f64> {
    let b = sql(
        session,
        "SELECT min(cell_m) AS lo, max(cell_m) AS hi FROM occupancy_grid",
    )
    .await?;
    let lo = f64s(&b, "lo")?.first().copied().flatten();
    let hi = f64s(&b, "hi")?.first().copied().flatten();
    match (lo, hi) {
        (Some(lo), Some(hi)) if lo == hi && lo > 0.0 && lo.is_finite() => Ok(lo),
        (Some(lo), Some(hi)) => Err(ReportError::Internal(format!(
            "occupancy_grid has cell sizes {lo} to {hi} in one formula version"
        ))),
        _ => Err(ReportError::NoData {
            site: "*".into(),
            what: "the derived occupancy grid is empty".into(),
        }),
    }
}

/// The occupancy cells of `site` (one class or all), from the derived
/// `occupancy_grid` (its days added up: `users` are user-days), or recomputed from `positions` with the same cell size and
/// formula for a half-open time range `[start_s, end_s)`.
pub(crate) async fn load_grid(
    session: &Session,
    site: &str,
    class: Option<RoadUserClass>,
    time_range_s: Option<(f64, f64)>,
) -> Result<Grid> {
    derived_version(session)?;
    if let Some((a, b)) = time_range_s
        && !(a.is_finite() && b.is_finite() && a < b)
    {
        return Err(ReportError::invalid(
            "time range",
            format!("needs finite start < end (Unix seconds), got [{a}, {b})"),
        ));
    }
    let cell_m = cell_m(session).await?;
    let class_filter = class
        .map(|c| format!(" AND class = {}", quote(c.as_str())))
        .unwrap_or_default();
    let q = match time_range_s {
        None => format!(
            "SELECT class, cell_x, cell_y, CAST(sum(users) AS BIGINT) AS users, \
                    CAST(sum(observations) AS BIGINT) AS observations FROM occupancy_grid \
             WHERE site = {}{class_filter} GROUP BY class, cell_x, cell_y",
            quote(site)
        ),
        Some((a, b)) => {
            let c = lit(cell_m);
            format!(
                "SELECT class, CAST(floor(x_m / {c}) AS BIGINT) AS cell_x, \
                        CAST(floor(y_m / {c}) AS BIGINT) AS cell_y, \
                        count(DISTINCT (run_key, object_id)) AS users, count(*) AS observations \
                 FROM positions WHERE site = {s} AND t_s >= {a} AND t_s < {b}{class_filter} \
                 GROUP BY class, CAST(floor(x_m / {c}) AS BIGINT), CAST(floor(y_m / {c}) AS BIGINT)",
                s = quote(site),
                a = lit(a),
                b = lit(b),
            )
        }
    };
    let batches = sql(session, &q).await?;
    let cls = classes(&batches, "class")?;
    let xs = i64s_nn(&batches, "cell_x")?;
    let ys = i64s_nn(&batches, "cell_y")?;
    let users = i64s_nn(&batches, "users")?;
    let obs = i64s_nn(&batches, "observations")?;
    let mut cells: BTreeMap<(i64, i64), CellCounts> = BTreeMap::new();
    for i in 0..cls.len() {
        let c = cells.entry((xs[i], ys[i])).or_default();
        let k = class_index(cls[i]);
        c.users[k] += u64::try_from(users[i]).unwrap_or_default();
        c.observations[k] += u64::try_from(obs[i]).unwrap_or_default();
    }
    Ok(Grid { cell_m, cells })
}

/// Unix seconds as RFC 3339 UTC: `2009-01-01T12:00:00Z`, with milliseconds when the
/// time has a fraction (`…:01.571Z`).
pub fn utc(t_s: f64) -> String {
    if !t_s.is_finite() {
        return format!("{t_s}");
    }
    let ms = (t_s * 1000.0).round() as i64;
    let secs = ms.div_euclid(1000);
    let frac = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    let (y, m, d) = crosswatch_schema::layout::civil_from_days(days);
    let (hh, mm, ss) = (sod / 3600, (sod / 60) % 60, sod % 60);
    if frac == 0 {
        format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}Z")
    } else {
        format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}.{frac:03}Z")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formats_known_instants() {
        assert_eq!(utc(0.0), "1970-01-01T00:00:00Z");
        assert_eq!(utc(1_230_811_200.0), "2009-01-01T12:00:00Z");
        assert_eq!(utc(951_782_400.5), "2000-02-29T00:00:00.500Z");
        assert_eq!(utc(-1.0), "1969-12-31T23:59:59Z");
    }

    #[test]
    fn quote_doubles_single_quotes() {
        assert_eq!(quote("o'neil"), "'o''neil'");
    }
}
