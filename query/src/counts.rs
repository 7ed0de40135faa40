//! The `counts` view as one Rust pass over the speeds.
//!
//! Definition (the SQL formulation, [`crate::views::counts_sql`], is the reference
//! and what other engines run; the query crate's tests check both agree): per site,
//! class and `counts.interval_s` interval — interval_start_s = floor(t_s / interval)
//! · interval, in f64 as the SQL computes it — `users` = distinct objects with a
//! position in the interval and `observations` = positions in it. Rows are ordered by
//! site, class and interval start.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::SchemaRef;
use rustc_hash::FxHashMap;

use crate::samples::SpeedSamples;
use crate::{QueryError, Result};

#[derive(Clone, Copy)]
struct Interval {
    /// The object last counted (rows arrive grouped by object).
    last: i64,
    users: i64,
    observations: i64,
}

/// The counts of `s`, whose rows must be grouped by object — as
/// [`crate::speeds::compute_speeds`] returns them — so that an object counts once
/// per interval by comparing with the interval's last object. `schema` is the SQL
/// formulation's (the file's columns and types stay those of the SQL).
pub fn counts(
    s: &SpeedSamples,
    interval_s: f64,
    version: i64,
    schema: SchemaRef,
) -> Result<RecordBatch> {
    // Keyed by the interval start's bits: the SQL groups floats by value, and
    // floor(t / i) · i is the same float for every sample of one interval.
    let mut index: FxHashMap<(u32, u32, u64), usize> = FxHashMap::default();
    let mut keys: Vec<(u32, u32, f64)> = Vec::new();
    let mut cells: Vec<Interval> = Vec::new();
    // Consecutive rows (one object in time order) are mostly in the same interval.
    let mut last_key = None;
    let mut last_cell = 0usize;
    for i in 0..s.len() {
        let start_s = (s.t_s[i] / interval_s).floor() * interval_s;
        let key = (s.site[i], s.class[i], start_s.to_bits());
        let k = if last_key == Some(key) {
            last_cell
        } else {
            let k = *index.entry(key).or_insert_with(|| {
                keys.push((key.0, key.1, start_s));
                cells.push(Interval {
                    last: -1,
                    users: 0,
                    observations: 0,
                });
                cells.len() - 1
            });
            last_key = Some(key);
            last_cell = k;
            k
        };
        let c = &mut cells[k];
        c.observations += 1;
        if c.last != s.object_id[i] {
            c.last = s.object_id[i];
            c.users += 1;
        }
    }
    drop(index);
    let mut order: Vec<usize> = (0..keys.len()).collect();
    // Interned in name order (see `SpeedSamples`): index order is name order.
    order.sort_unstable_by(|&a, &b| {
        let (ka, kb) = (keys[a], keys[b]);
        (ka.0, ka.1).cmp(&(kb.0, kb.1)).then(ka.2.total_cmp(&kb.2))
    });
    let n = order.len();
    let start_s: Vec<f64> = order.iter().map(|&k| keys[k].2).collect();
    // As the SQL: to_timestamp_millis(CAST(round(start · 1000) AS BIGINT)), NULL
    // where the cast fails.
    let start_ms = arrow::array::TimestampMillisecondArray::from_iter(start_s.iter().map(|&v| {
        let ms = (v * 1000.0).round();
        (ms.is_finite() && ms >= i64::MIN as f64 && ms < i64::MAX as f64).then_some(ms as i64)
    }));
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            order.iter().map(|&k| s.sites[keys[k].0 as usize].as_str()),
        )),
        Arc::new(StringArray::from_iter_values(
            order
                .iter()
                .map(|&k| s.classes[keys[k].1 as usize].as_str()),
        )),
        Arc::new(start_ms),
        Arc::new(Float64Array::from(start_s)),
        Arc::new(Float64Array::from_value(interval_s, n)),
        Arc::new(Int64Array::from_iter_values(
            order.iter().map(|&k| cells[k].users),
        )),
        Arc::new(Int64Array::from_iter_values(
            order.iter().map(|&k| cells[k].observations),
        )),
        Arc::new(Int64Array::from_value(version, n)),
    ];
    for (c, f) in columns.iter().zip(schema.fields()) {
        if c.data_type() != f.data_type() {
            return Err(QueryError::Internal(format!(
                "counts.{} is {} in the SQL, {} here",
                f.name(),
                f.data_type(),
                c.data_type()
            )));
        }
    }
    Ok(RecordBatch::try_new(schema, columns)?)
}
