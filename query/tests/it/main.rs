//! Derived views end to end (log → segments → DataFusion → Parquet), checked
//! against values computed by hand, and the pruned pair searches against brute force.

mod dataset;
mod encounters;
mod movements;
mod partitioned;
mod pruning;
mod rederive;
mod reference;
mod scenarios;
mod variants;

use arrow::array::{Array, Float64Array, Int64Array, RecordBatch, StringArray};
use crosswatch_schema::{
    FormulaParams, GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind,
};
use crosswatch_store::Store;

/// A straight constant-velocity track sampled at `hz` from t0 to t1 (inclusive).
pub fn line(
    id: &str,
    class: RoadUserClass,
    start: (f64, f64),
    v: (f64, f64),
    t0: f64,
    t1: f64,
    hz: f64,
) -> ImportedTrack {
    let n = ((t1 - t0) * hz).round() as usize;
    ImportedTrack {
        source_track_id: id.into(),
        class,
        points: (0..=n)
            .map(|i| {
                let dt = i as f64 / hz;
                GroundSample {
                    t_s: t0 + dt,
                    x_m: start.0 + v.0 * dt,
                    y_m: start.1 + v.1 * dt,
                }
            })
            .collect(),
    }
}

/// A store holding `tracks` as one imported run, sealed.
pub fn store_with(tracks: &[ImportedTrack]) -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path()).unwrap();
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: "test".into(),
        camera: None,
        source_path: "generated".into(),
        content_sha256: format!("{:?}", tracks.len()),
        params_json: "{}".into(),
        software_version: "test".into(),
    };
    store.append_trajectory_import(&run, tracks).unwrap();
    store.seal().unwrap();
    (dir, store)
}

pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap()
}

pub fn derive(store: &mut Store, params: &FormulaParams) -> crosswatch_query::DeriveReport {
    rt().block_on(crosswatch_query::derive(store, params, &mut |_| {}))
        .unwrap()
}

pub fn query(store: &Store, sql: &str) -> Vec<RecordBatch> {
    rt().block_on(async {
        let s = crosswatch_query::open(store, None).await.unwrap();
        crosswatch_query::run_sql(&s.ctx, sql).await.unwrap()
    })
}

pub fn f64s(batches: &[RecordBatch], name: &str) -> Vec<Option<f64>> {
    batches
        .iter()
        .flat_map(|b| {
            let a = b
                .column_by_name(name)
                .unwrap_or_else(|| panic!("no column {name}"));
            let a = a
                .as_any()
                .downcast_ref::<Float64Array>()
                .unwrap_or_else(|| panic!("{name} is not f64"));
            (0..a.len())
                .map(|i| a.is_valid(i).then(|| a.value(i)))
                .collect::<Vec<_>>()
        })
        .collect()
}

pub fn i64s(batches: &[RecordBatch], name: &str) -> Vec<i64> {
    batches
        .iter()
        .flat_map(|b| {
            let a = b
                .column_by_name(name)
                .unwrap_or_else(|| panic!("no column {name}"));
            let a = a
                .as_any()
                .downcast_ref::<Int64Array>()
                .unwrap_or_else(|| panic!("{name} is not i64"));
            a.values().to_vec()
        })
        .collect()
}

pub fn strs(batches: &[RecordBatch], name: &str) -> Vec<String> {
    batches
        .iter()
        .flat_map(|b| {
            let a = b
                .column_by_name(name)
                .unwrap_or_else(|| panic!("no column {name}"));
            let a = a
                .as_any()
                .downcast_ref::<StringArray>()
                .unwrap_or_else(|| panic!("{name} is not utf8"));
            (0..a.len())
                .map(|i| a.value(i).to_owned())
                .collect::<Vec<_>>()
        })
        .collect()
}

pub fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}
