//! The `speeds` view as one sorted Rust pass.
//!
//! Definition (the SQL formulation, [`crate::views::speeds_sql`], is kept as the
//! reference and for other engines; the query crate's tests check both agree): per
//! object — (site, run_key, object_id), since each writer's log numbers its own
//! objects — samples ordered by `t_s`, velocity by backward difference over
//! `speed.window_s`: v(t) = (p(t) − p(t₀)) / (t − t₀), with t₀ the earliest sample
//! in [t − window − 1 µs, t]; NULL when t₀ = t (a track's first sample).
//!
//! The pass reads `positions` once, sorts row indices by (site, object, time), walks
//! each track with two pointers and keeps the result in memory as [`SpeedSamples`],
//! which the per-instant pass ([`crate::risk`]) and PET ([`crate::pet`]) reuse. The
//! file's row groups are encoded on every core.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::buffer::NullBuffer;
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use crosswatch_store::{AtomicParquetWriter, FileInfo};
use datafusion::prelude::SessionContext;
use futures::StreamExt;

use crate::samples::{LogObject, NO_SOURCE_TRACK, SpeedSamples};
use crate::{QueryError, Result};

/// Rows per record batch and per row group of the written file.
const BATCH_ROWS: usize = 1 << 17;
const ROW_GROUP_ROWS: usize = 1 << 20;

/// Schema of the `speeds` view.
pub fn speeds_schema() -> SchemaRef {
    let f = |n: &str, t: DataType| Field::new(n, t, true);
    Arc::new(Schema::new(vec![
        f("site", DataType::Utf8),
        f("object_id", DataType::Int64),
        f("class", DataType::Utf8),
        f("t_s", DataType::Float64),
        f("x_m", DataType::Float64),
        f("y_m", DataType::Float64),
        f("vx_mps", DataType::Float64),
        f("vy_mps", DataType::Float64),
        f("speed_mps", DataType::Float64),
        f("formula_version", DataType::Int64),
        f("run_key", crate::samples::run_key_type()),
        f("source_track_id", crate::samples::run_key_type()),
    ]))
}

/// Positions, column-wise with interned strings (`site[i]` indexes `sites`).
#[derive(Debug, Default)]
struct Positions {
    sites: Vec<String>,
    classes: Vec<String>,
    runs: Vec<String>,
    source_tracks: Vec<String>,
    site: Vec<u32>,
    class: Vec<u32>,
    run: Vec<u32>,
    /// Index into `source_tracks`, or [`NO_SOURCE_TRACK`].
    source_track: Vec<u32>,
    object_id: Vec<i64>,
    t_s: Vec<f64>,
    x_m: Vec<f64>,
    y_m: Vec<f64>,
}

fn column<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> Result<&'a T> {
    let a = b
        .column_by_name(name)
        .ok_or_else(|| QueryError::Internal(format!("no column {name}")))?;
    a.as_any()
        .downcast_ref::<T>()
        .ok_or_else(|| QueryError::Internal(format!("unexpected type {} of {name}", a.data_type())))
}

/// Index of `s` in `names`, added when new. Consecutive rows mostly repeat the
/// previous string, which is checked first.
fn intern(
    s: &str,
    names: &mut Vec<String>,
    index: &mut std::collections::HashMap<String, u32>,
    last: &mut Option<u32>,
) -> u32 {
    if let Some(k) = *last
        && names[k as usize] == s
    {
        return k;
    }
    let k = match index.get(s) {
        Some(&k) => k,
        None => {
            let k = names.len() as u32;
            names.push(s.to_owned());
            index.insert(s.to_owned(), k);
            k
        }
    };
    *last = Some(k);
    k
}

async fn load_positions(ctx: &SessionContext, table: &str) -> Result<Positions> {
    let mut stream = ctx
        .sql(&format!(
            "SELECT site, object_id, class, t_s, x_m, y_m, coalesce(run_key, '') AS run_key, \
                    source_track_id FROM {table}"
        ))
        .await?
        .execute_stream()
        .await?;
    let mut p = Positions::default();
    let (mut site_index, mut class_index, mut run_index, mut track_index) = Default::default();
    let (mut last_site, mut last_class, mut last_run, mut last_track) = (None, None, None, None);
    while let Some(batch) = stream.next().await {
        let b = batch?;
        let site = column::<StringArray>(&b, "site")?;
        let class = column::<StringArray>(&b, "class")?;
        let run = column::<StringArray>(&b, "run_key")?;
        let track = column::<StringArray>(&b, "source_track_id")?;
        let object = column::<Int64Array>(&b, "object_id")?;
        let (t, x, y) = (
            column::<Float64Array>(&b, "t_s")?,
            column::<Float64Array>(&b, "x_m")?,
            column::<Float64Array>(&b, "y_m")?,
        );
        if [
            object.null_count(),
            t.null_count(),
            x.null_count(),
            y.null_count(),
        ] != [0; 4]
            || site.null_count() + class.null_count() > 0
        {
            return Err(QueryError::Internal(format!(
                "{table} has NULL keys or coordinates"
            )));
        }
        for i in 0..b.num_rows() {
            p.site.push(intern(
                site.value(i),
                &mut p.sites,
                &mut site_index,
                &mut last_site,
            ));
            p.class.push(intern(
                class.value(i),
                &mut p.classes,
                &mut class_index,
                &mut last_class,
            ));
            p.run.push(intern(
                run.value(i),
                &mut p.runs,
                &mut run_index,
                &mut last_run,
            ));
            p.source_track.push(if track.is_null(i) {
                NO_SOURCE_TRACK
            } else {
                intern(
                    track.value(i),
                    &mut p.source_tracks,
                    &mut track_index,
                    &mut last_track,
                )
            });
        }
        p.object_id.extend_from_slice(object.values());
        p.t_s.extend_from_slice(t.values());
        p.x_m.extend_from_slice(x.values());
        p.y_m.extend_from_slice(y.values());
    }
    Ok(p)
}

/// An order-preserving integer image of an f64 (IEEE total order).
fn total_order_key(v: f64) -> i64 {
    let b = v.to_bits() as i64;
    b ^ (((b >> 63) as u64) >> 1) as i64
}

/// Reads `table` (positions' columns) and computes the speeds, sorted by (site
/// name, object id, time; input order among equal times). Sites are renumbered so
/// that `sites` is in name order.
pub async fn compute_speeds(
    ctx: &SessionContext,
    table: &str,
    window_s: f64,
) -> Result<SpeedSamples> {
    let p = load_positions(ctx, table).await?;
    Ok(speeds_of(p, window_s))
}

/// `names` in name order, and each interned index's rank in that order.
fn name_order(names: &[String]) -> (Vec<String>, Vec<u32>) {
    let mut by_name: Vec<u32> = (0..names.len() as u32).collect();
    by_name.sort_by(|&a, &b| names[a as usize].cmp(&names[b as usize]));
    let mut rank = vec![0u32; names.len()];
    for (r, &k) in by_name.iter().enumerate() {
        rank[k as usize] = r as u32;
    }
    let sorted = by_name.iter().map(|&k| names[k as usize].clone()).collect();
    (sorted, rank)
}

/// A row's sort key: (site rank, object id, run rank, time, row).
type Key = (u32, i64, u32, i64, u32);

fn speeds_of(p: Positions, window_s: f64) -> SpeedSamples {
    // Sites, classes and runs renumbered in name order.
    let (sites, rank) = name_order(&p.sites);
    let (classes, class_rank) = name_order(&p.classes);
    let (runs, run_rank) = name_order(&p.runs);
    let n = p.t_s.len();
    // An object is (site, object id, run): the log's ids are per writer.
    let mut keys: Vec<Key> = (0..n)
        .map(|i| {
            (
                rank[p.site[i] as usize],
                p.object_id[i],
                run_rank[p.run[i] as usize],
                total_order_key(p.t_s[i]),
                i as u32,
            )
        })
        .collect();
    // Keys are unique (row index): any sort gives the same order. The halves are
    // sorted on two threads and merged; the stable sort merges the sorted runs the
    // scan delivers (segments, row groups) instead of partitioning from scratch.
    let mid = n / 2;
    let (lo, hi) = keys.split_at_mut(mid);
    std::thread::scope(|scope| {
        let lo = scope.spawn(|| lo.sort());
        hi.sort();
        lo.join().expect("sorting half of the speeds' keys");
    });
    let keys = merge_sorted(&keys[..mid], &keys[mid..]);

    // Tracks are independent: two halves, split between objects, are walked on two
    // threads, each into its part of the columns (the same rows and numbers as one
    // walk: the second half's objects are renumbered after the first's).
    let mut split = n / 2;
    while split > 0 && split < n && same_object(&keys[split - 1], &keys[split]) {
        split += 1;
    }
    let mut s = SpeedSamples {
        sites,
        classes,
        runs,
        source_tracks: p.source_tracks.clone(),
        site: vec![0; n],
        class: vec![0; n],
        object_id: vec![0; n],
        t_s: vec![0.0; n],
        x_m: vec![0.0; n],
        y_m: vec![0.0; n],
        vx_mps: vec![0.0; n],
        vy_mps: vec![0.0; n],
        speed_mps: vec![0.0; n],
        has_velocity: vec![false; n],
        has_speed: vec![false; n],
        owned: vec![true; n],
        objects: Vec::new(),
    };
    let (head, tail) = Walked::split(&mut s, split);
    let (p, class_rank) = (&p, &class_rank);
    let (mut objects, tail_objects) = std::thread::scope(|scope| {
        let walked = scope.spawn(|| walk_tracks(p, class_rank, &keys[..split], window_s, head));
        let tail_objects = walk_tracks(p, class_rank, &keys[split..], window_s, tail);
        (
            walked.join().expect("walking half of the tracks"),
            tail_objects,
        )
    });
    let offset = objects.len() as i64;
    for uid in &mut s.object_id[split..] {
        *uid += offset;
    }
    objects.extend_from_slice(&tail_objects);
    s.objects = objects;
    s
}

/// One walk's rows: its part of the samples' columns, one row per key.
struct Walked<'a> {
    site: &'a mut [u32],
    class: &'a mut [u32],
    object_id: &'a mut [i64],
    t_s: &'a mut [f64],
    x_m: &'a mut [f64],
    y_m: &'a mut [f64],
    vx_mps: &'a mut [f64],
    vy_mps: &'a mut [f64],
    speed_mps: &'a mut [f64],
    has_velocity: &'a mut [bool],
    has_speed: &'a mut [bool],
}

impl<'a> Walked<'a> {
    /// The rows before `at` and from `at` on.
    fn split(s: &'a mut SpeedSamples, at: usize) -> (Self, Self) {
        let (site, site_tail) = s.site.split_at_mut(at);
        let (class, class_tail) = s.class.split_at_mut(at);
        let (object_id, object_id_tail) = s.object_id.split_at_mut(at);
        let (t_s, t_s_tail) = s.t_s.split_at_mut(at);
        let (x_m, x_m_tail) = s.x_m.split_at_mut(at);
        let (y_m, y_m_tail) = s.y_m.split_at_mut(at);
        let (vx_mps, vx_mps_tail) = s.vx_mps.split_at_mut(at);
        let (vy_mps, vy_mps_tail) = s.vy_mps.split_at_mut(at);
        let (speed_mps, speed_mps_tail) = s.speed_mps.split_at_mut(at);
        let (has_velocity, has_velocity_tail) = s.has_velocity.split_at_mut(at);
        let (has_speed, has_speed_tail) = s.has_speed.split_at_mut(at);
        (
            Walked {
                site,
                class,
                object_id,
                t_s,
                x_m,
                y_m,
                vx_mps,
                vy_mps,
                speed_mps,
                has_velocity,
                has_speed,
            },
            Walked {
                site: site_tail,
                class: class_tail,
                object_id: object_id_tail,
                t_s: t_s_tail,
                x_m: x_m_tail,
                y_m: y_m_tail,
                vx_mps: vx_mps_tail,
                vy_mps: vy_mps_tail,
                speed_mps: speed_mps_tail,
                has_velocity: has_velocity_tail,
                has_speed: has_speed_tail,
            },
        )
    }
}

fn same_object(a: &Key, b: &Key) -> bool {
    (a.0, a.1, a.2) == (b.0, b.1, b.2)
}

/// The two sorted slices as one sorted vector.
fn merge_sorted(a: &[Key], b: &[Key]) -> Vec<Key> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        if a[i] <= b[j] {
            out.push(a[i]);
            i += 1;
        } else {
            out.push(b[j]);
            j += 1;
        }
    }
    out.extend_from_slice(&a[i..]);
    out.extend_from_slice(&b[j..]);
    out
}

/// The speeds of the whole tracks `keys` (sorted, starting at an object) into
/// `out`, a row per key, objects numbered from 0; returns each object as the log
/// knows it.
fn walk_tracks(
    p: &Positions,
    class_rank: &[u32],
    keys: &[Key],
    window_s: f64,
    out: Walked<'_>,
) -> Vec<LogObject> {
    let n = keys.len();
    debug_assert_eq!(out.t_s.len(), n);
    // As the SQL's RANGE frame: the first sample with t ≥ t_i − w.
    let w = window_s + 1e-6;
    let mut objects = Vec::new();
    let mut start = 0;
    while start < n {
        let (site, object, run) = (keys[start].0, keys[start].1, keys[start].2);
        let mut end = start + 1;
        while end < n && same_object(&keys[end], &keys[start]) {
            end += 1;
        }
        let uid = objects.len() as i64;
        objects.push(LogObject {
            object_id: object,
            run,
            // Constant over an object (the log's `objects` row).
            source_track: p.source_track[keys[start].4 as usize],
        });
        let mut first = start;
        for k in start..end {
            let i = keys[k].4 as usize;
            let t = p.t_s[i];
            while p.t_s[keys[first].4 as usize] < t - w {
                first += 1;
            }
            let j = keys[first].4 as usize;
            let t0 = p.t_s[j];
            let (x, y) = (p.x_m[i], p.y_m[i]);
            out.site[k] = site;
            out.class[k] = class_rank[p.class[i] as usize];
            out.object_id[k] = uid;
            out.t_s[k] = t;
            out.x_m[k] = x;
            out.y_m[k] = y;
            // Unknown velocities stay 0 (and flagged unknown).
            if t > t0 {
                let vx = (x - p.x_m[j]) / (t - t0);
                let vy = (y - p.y_m[j]) / (t - t0);
                out.vx_mps[k] = vx;
                out.vy_mps[k] = vy;
                out.speed_mps[k] = (vx * vx + vy * vy).sqrt();
                out.has_velocity[k] = true;
                out.has_speed[k] = true;
            }
        }
        start = end;
    }
    objects
}

/// The rows `range` of `s` as one batch of [`speeds_schema`].
pub fn speeds_batch(
    s: &SpeedSamples,
    range: std::ops::Range<usize>,
    version: i64,
) -> Result<RecordBatch> {
    let strs = |names: &[String], idx: &[u32]| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(
            idx.iter().map(|&k| names[k as usize].as_str()),
        ))
    };
    speeds_batch_with(s, range, version, speeds_schema(), &strs)
}

/// [`speeds_batch`] with the string columns as dictionaries of the interned names,
/// for the file's encoder (see [`crate::samples::interned_column`]).
fn speeds_batch_for_file(
    s: &SpeedSamples,
    range: std::ops::Range<usize>,
    version: i64,
) -> Result<RecordBatch> {
    let schema = crate::samples::with_dictionary_strings(&speeds_schema());
    speeds_batch_with(s, range, version, schema, &crate::samples::interned_column)
}

fn speeds_batch_with(
    s: &SpeedSamples,
    range: std::ops::Range<usize>,
    version: i64,
    schema: SchemaRef,
    strs: &dyn Fn(&[String], &[u32]) -> ArrayRef,
) -> Result<RecordBatch> {
    let f = |v: &[f64]| -> ArrayRef { Arc::new(Float64Array::from(v.to_vec())) };
    let valid = NullBuffer::from(&s.has_velocity[range.clone()]);
    let with_nulls = |v: &[f64]| -> ArrayRef {
        Arc::new(Float64Array::new(v.to_vec().into(), Some(valid.clone())))
    };
    let r = range.clone();
    Ok(RecordBatch::try_new(
        schema,
        vec![
            strs(&s.sites, &s.site[r.clone()]),
            Arc::new(Int64Array::from_iter_values(
                s.object_id[r.clone()].iter().map(|&u| s.log_object_id(u)),
            )),
            strs(&s.classes, &s.class[r.clone()]),
            f(&s.t_s[r.clone()]),
            f(&s.x_m[r.clone()]),
            f(&s.y_m[r.clone()]),
            with_nulls(&s.vx_mps[r.clone()]),
            with_nulls(&s.vy_mps[r.clone()]),
            with_nulls(&s.speed_mps[r.clone()]),
            Arc::new(Int64Array::from_value(version, r.len())),
            crate::samples::run_key_column(s, &s.object_id[r.clone()]),
            crate::samples::source_track_column(s, &s.object_id[r.clone()]),
        ],
    )?)
}

/// Writes the owned speeds (see [`SpeedSamples::owned`]) to one Parquet file,
/// encoding row groups on `threads` cores.
pub fn write_speeds(
    s: &SpeedSamples,
    version: i64,
    path: &Path,
    threads: usize,
) -> Result<FileInfo> {
    let groups: Vec<_> = (0..s.len())
        .step_by(ROW_GROUP_ROWS)
        .map(|a| a..(a + ROW_GROUP_ROWS).min(s.len()))
        .collect();
    AtomicParquetWriter::create_with(path, speeds_schema(), &crate::samples::view_file_options())?
        .write_row_groups_parallel(threads, groups.len(), |k| -> Result<Vec<RecordBatch>> {
            let g = groups[k].clone();
            (g.start..g.end)
                .step_by(BATCH_ROWS)
                .map(|a| {
                    let range = a..(a + BATCH_ROWS).min(g.end);
                    let batch = speeds_batch_for_file(s, range.clone(), version)?;
                    let owned = &s.owned[range];
                    if owned.iter().all(|&o| o) {
                        return Ok(batch);
                    }
                    let mask = arrow::array::BooleanArray::from(owned.to_vec());
                    Ok(arrow::compute::filter_record_batch(&batch, &mask)?)
                })
                .collect()
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn positions(rows: &[(&str, i64, f64, f64)]) -> Positions {
        let mut p = Positions {
            sites: vec!["b".into(), "a".into()],
            classes: vec!["pedestrian".into()],
            runs: vec!["run".into()],
            ..Default::default()
        };
        for &(site, object, t, x) in rows {
            p.site.push(if site == "b" { 0 } else { 1 });
            p.class.push(0);
            p.run.push(0);
            p.source_track.push(NO_SOURCE_TRACK);
            p.object_id.push(object);
            p.t_s.push(t);
            p.x_m.push(x);
            p.y_m.push(0.0);
        }
        p
    }

    #[test]
    fn backward_difference_over_the_window_per_track_in_site_name_order() {
        // Unsorted input; track b/1 and a/1 share an id but are different sites.
        let p = positions(&[
            ("b", 1, 0.2, 2.0),
            ("b", 1, 0.0, 0.0),
            ("a", 1, 5.0, 100.0),
            ("b", 1, 0.1, 1.0),
            ("b", 1, 1.0, 4.0),
        ]);
        let s = speeds_of(p, 0.5);
        assert_eq!(s.sites, ["a", "b"]);
        assert_eq!(s.site, [0, 1, 1, 1, 1]);
        assert_eq!(s.t_s, [5.0, 0.0, 0.1, 0.2, 1.0]);
        // First samples of each track, and t = 1.0 whose window [0.5, 1.0] holds only
        // itself: no velocity.
        assert_eq!(s.has_velocity, [false, false, true, true, false]);
        assert!((s.vx_mps[2] - 10.0).abs() < 1e-12);
        assert!((s.vx_mps[3] - 10.0).abs() < 1e-12, "from t = 0.0, not 0.1");
        assert!((s.speed_mps[3] - 10.0).abs() < 1e-12);
    }

    #[test]
    fn a_sample_exactly_one_window_earlier_is_inside() {
        let s = speeds_of(positions(&[("a", 3, 0.0, 0.0), ("a", 3, 0.5, 1.0)]), 0.5);
        assert_eq!(s.has_velocity, [false, true]);
        assert!((s.vx_mps[1] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn the_total_order_key_orders_like_f64() {
        let mut v = [3.5, -1.0, 0.0, -0.0, 1e300, -1e-300, 2.0];
        let mut k: Vec<i64> = v.iter().map(|&x| total_order_key(x)).collect();
        k.sort_unstable();
        v.sort_by(f64::total_cmp);
        let back: Vec<i64> = v.iter().map(|&x| total_order_key(x)).collect();
        assert_eq!(k, back);
    }
}
