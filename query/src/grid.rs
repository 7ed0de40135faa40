//! The `occupancy_grid` view as one Rust pass over the speeds.
//!
//! Definition (the SQL formulation, [`crate::views::occupancy_grid_sql`], is the
//! reference; the query crate's tests check both agree): per site, class and
//! `grid.cell_m` cell (cell = floor(coordinate / cell_m)), `users` = distinct
//! objects with a position in the cell, `observations` = positions in it, and
//! `*_share` = the value over the busiest cell of the same site and class. Rows are
//! ordered by site, class, cell_x, cell_y.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use rustc_hash::FxHashMap;

use crate::Result;
use crate::risk::SpeedSamples;

/// Schema of the `occupancy_grid` view.
pub fn occupancy_grid_schema() -> SchemaRef {
    let f = |n: &str, t: DataType| Field::new(n, t, true);
    Arc::new(Schema::new(vec![
        f("site", DataType::Utf8),
        f("class", DataType::Utf8),
        f("cell_x", DataType::Int64),
        f("cell_y", DataType::Int64),
        f("users", DataType::Int64),
        f("observations", DataType::Int64),
        f("users_share", DataType::Float64),
        f("observations_share", DataType::Float64),
        f("cell_m", DataType::Float64),
        f("formula_version", DataType::Int64),
    ]))
}

#[derive(Clone, Copy)]
struct Cell {
    /// The object last counted in the cell (rows arrive grouped by object).
    last: (u32, i64),
    users: i64,
    observations: i64,
}

/// The grid of `s`, whose rows must be grouped by (site, object) — as
/// [`crate::speeds::compute_speeds`] returns them — so that an object counts once
/// per cell by comparing with the cell's last object.
pub fn occupancy_grid(s: &SpeedSamples, cell_m: f64, version: i64) -> Result<RecordBatch> {
    let mut cells: FxHashMap<(u32, u32, i64, i64), Cell> = FxHashMap::default();
    for i in 0..s.len() {
        let key = (
            s.site[i],
            s.class[i],
            (s.x_m[i] / cell_m).floor() as i64,
            (s.y_m[i] / cell_m).floor() as i64,
        );
        let object = (s.site[i], s.object_id[i]);
        let c = cells.entry(key).or_insert(Cell {
            last: (u32::MAX, 0),
            users: 0,
            observations: 0,
        });
        c.observations += 1;
        if c.last != object {
            c.last = object;
            c.users += 1;
        }
    }
    let mut rows: Vec<((u32, u32, i64, i64), Cell)> = cells.into_iter().collect();
    // Interned in name order (see `SpeedSamples`): index order is name order.
    rows.sort_unstable_by_key(|(key, _)| *key);
    let mut busiest: FxHashMap<(u32, u32), (i64, i64)> = FxHashMap::default();
    for ((site, class, _, _), c) in &rows {
        let b = busiest.entry((*site, *class)).or_insert((0, 0));
        b.0 = b.0.max(c.users);
        b.1 = b.1.max(c.observations);
    }
    let share = |v: i64, max: i64| v as f64 / max as f64;
    let n = rows.len();
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| s.sites[r.0.0 as usize].as_str()),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| s.classes[r.0.1 as usize].as_str()),
        )),
        Arc::new(Int64Array::from_iter_values(rows.iter().map(|r| r.0.2))),
        Arc::new(Int64Array::from_iter_values(rows.iter().map(|r| r.0.3))),
        Arc::new(Int64Array::from_iter_values(rows.iter().map(|r| r.1.users))),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| r.1.observations),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter()
                .map(|r| share(r.1.users, busiest[&(r.0.0, r.0.1)].0)),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter()
                .map(|r| share(r.1.observations, busiest[&(r.0.0, r.0.1)].1)),
        )),
        Arc::new(Float64Array::from_value(cell_m, n)),
        Arc::new(Int64Array::from_value(version, n)),
    ];
    Ok(RecordBatch::try_new(occupancy_grid_schema(), columns)?)
}
