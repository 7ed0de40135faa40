//! The `occupancy_grid` view as one Rust pass over the speeds.
//!
//! Definition (the SQL formulation, [`crate::views::occupancy_grid_sql`], is the
//! reference; the query crate's tests check both agree): per site, class and
//! `grid.cell_m` cell (cell = floor(coordinate / cell_m)), `users` = distinct
//! objects with a position in the cell, `observations` = positions in it, and
//! `*_share` = the value over the busiest cell of the same site, day and class. A
//! grid is one UTC day's (`date`: the day of each position's instant, see
//! [`crate::partition`]); longer periods add days up (`users` is then user-days).
//! Rows are ordered by site, class, cell_x, cell_y.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use rustc_hash::FxHashMap;

use crate::Result;
use crate::kinematics::floor_i64;
use crate::samples::SpeedSamples;

/// Schema of the `occupancy_grid` view.
pub fn occupancy_grid_schema() -> SchemaRef {
    let f = |n: &str, t: DataType| Field::new(n, t, true);
    Arc::new(Schema::new(vec![
        f("site", DataType::Utf8),
        f("date", DataType::Utf8),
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

/// What a cell counts: distinct objects and positions.
#[derive(Clone, Copy)]
struct Cell {
    users: i64,
    observations: i64,
}

/// Dense grids up to this many cells (sites' cell boxes × classes): 72 MiB of
/// counters at most, of which only the pages of occupied cells are ever touched.
const DENSE_MAX_CELLS: usize = 1 << 22;

type CellKey = (u32, u32, i64, i64);

/// The grid of `s`, whose rows must be grouped by (site, object) — as
/// [`crate::speeds::compute_speeds`] returns them — so that an object counts once
/// per cell by comparing with the cell's last object.
///
/// Only owned rows count ([`SpeedSamples::owned`]): a partition's grid is its day's,
/// and `date` is that day.
pub fn occupancy_grid(
    s: &SpeedSamples,
    cell_m: f64,
    version: i64,
    date: &str,
) -> Result<RecordBatch> {
    let rows = dense_cells(s, cell_m).unwrap_or_else(|| sparse_cells(s, cell_m));
    grid_batch(s, rows, cell_m, version, date)
}

fn cell_of(s: &SpeedSamples, i: usize, cell_m: f64) -> (i64, i64) {
    (floor_i64(s.x_m[i] / cell_m), floor_i64(s.y_m[i] / cell_m))
}

/// The occupied cells in (site, class, cell_x, cell_y) order, counted in dense
/// arrays over each site's box of cells, where adjacent cells are adjacent in
/// memory; `None` when the boxes hold more than [`DENSE_MAX_CELLS`] cells.
fn dense_cells(s: &SpeedSamples, cell_m: f64) -> Option<Vec<(CellKey, Cell)>> {
    let classes = s.classes.len().max(1);
    // Each site's box of cells: (min x, max x, min y, max y).
    let mut boxes = vec![(i64::MAX, i64::MIN, i64::MAX, i64::MIN); s.sites.len()];
    for i in (0..s.len()).filter(|&i| s.owned[i]) {
        let (cx, cy) = cell_of(s, i, cell_m);
        let b = &mut boxes[s.site[i] as usize];
        *b = (b.0.min(cx), b.1.max(cx), b.2.min(cy), b.3.max(cy));
    }
    // Where each site's cells start: class-major, then x, then y.
    let mut starts = Vec::with_capacity(boxes.len() + 1);
    let mut total = 0usize;
    for b in &boxes {
        starts.push(total);
        if b.0 > b.1 {
            continue; // a site without rows
        }
        let width = usize::try_from(b.1.checked_sub(b.0)?.checked_add(1)?).ok()?;
        let height = usize::try_from(b.3.checked_sub(b.2)?.checked_add(1)?).ok()?;
        total = total.checked_add(width.checked_mul(height)?.checked_mul(classes)?)?;
        if total > DENSE_MAX_CELLS {
            return None;
        }
    }
    starts.push(total);
    let index = |site: usize, class: usize, cx: i64, cy: i64| {
        let b = boxes[site];
        let height = (b.3 - b.2 + 1) as usize;
        let width = (b.1 - b.0 + 1) as usize;
        starts[site] + (class * width + (cx - b.0) as usize) * height + (cy - b.2) as usize
    };
    // Zeroed counters (never-written pages stay unmapped); `last` holds the last
    // object counted + 1, 0 for none.
    let mut last = vec![0i64; total];
    let mut users = vec![0i64; total];
    let mut observations = vec![0i64; total];
    for i in (0..s.len()).filter(|&i| s.owned[i]) {
        let (cx, cy) = cell_of(s, i, cell_m);
        let k = index(s.site[i] as usize, s.class[i] as usize, cx, cy);
        observations[k] += 1;
        let object = s.object_id[i] + 1;
        if last[k] != object {
            last[k] = object;
            users[k] += 1;
        }
    }
    let mut rows = Vec::new();
    for (site, b) in boxes.iter().enumerate() {
        if b.0 > b.1 {
            continue;
        }
        for class in 0..s.classes.len() {
            for cx in b.0..=b.1 {
                for cy in b.2..=b.3 {
                    let k = index(site, class, cx, cy);
                    if observations[k] > 0 {
                        rows.push((
                            (site as u32, class as u32, cx, cy),
                            Cell {
                                users: users[k],
                                observations: observations[k],
                            },
                        ));
                    }
                }
            }
        }
    }
    Some(rows)
}

/// [`dense_cells`] with a hash map: for sites spread over too many cells.
fn sparse_cells(s: &SpeedSamples, cell_m: f64) -> Vec<(CellKey, Cell)> {
    // The cells in first-seen order, and where each is. An object's consecutive
    // positions are mostly in the cell of the one before: that cell is checked
    // before hashing. `last` is as in `dense_cells`.
    let mut rows: Vec<(CellKey, Cell)> = Vec::new();
    let mut last: Vec<i64> = Vec::new();
    let mut index: FxHashMap<CellKey, usize> = FxHashMap::default();
    let mut previous: Option<(CellKey, usize)> = None;
    for i in (0..s.len()).filter(|&i| s.owned[i]) {
        let (cx, cy) = cell_of(s, i, cell_m);
        let key = (s.site[i], s.class[i], cx, cy);
        let k = match previous {
            Some((previous_key, k)) if previous_key == key => k,
            _ => *index.entry(key).or_insert_with(|| {
                let empty = Cell {
                    users: 0,
                    observations: 0,
                };
                rows.push((key, empty));
                last.push(0);
                rows.len() - 1
            }),
        };
        previous = Some((key, k));
        let c = &mut rows[k].1;
        c.observations += 1;
        let object = s.object_id[i] + 1;
        if last[k] != object {
            last[k] = object;
            c.users += 1;
        }
    }
    // Interned in name order (see `SpeedSamples`): index order is name order.
    rows.sort_unstable_by_key(|(key, _)| *key);
    rows
}

/// The view's batch from the occupied cells, in (site, class, cell_x, cell_y) order.
fn grid_batch(
    s: &SpeedSamples,
    rows: Vec<(CellKey, Cell)>,
    cell_m: f64,
    version: i64,
    date: &str,
) -> Result<RecordBatch> {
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
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(date, n))),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Random samples of `objects` objects over two sites and three classes,
    /// grouped by object as the speeds are.
    fn samples(objects: i64, spread_m: f64) -> SpeedSamples {
        let mut s = SpeedSamples {
            sites: vec!["a".into(), "b".into()],
            classes: vec!["cyclist".into(), "pedestrian".into(), "vehicle".into()],
            ..SpeedSamples::default()
        };
        let mut state = 7u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for object in 0..objects {
            let (site, class) = ((object % 2) as u32, (object % 3) as u32);
            let (mut x, mut y) = ((next() - 0.5) * spread_m, (next() - 0.5) * spread_m);
            for step in 0..(5 + (next() * 40.0) as usize) {
                x += (next() - 0.5) * 3.0;
                y += (next() - 0.5) * 3.0;
                s.site.push(site);
                s.class.push(class);
                s.object_id.push(object);
                s.t_s.push(step as f64 * 0.1);
                s.x_m.push(x);
                s.y_m.push(y);
            }
        }
        s.owned = vec![true; s.t_s.len()];
        s
    }

    fn key_counts(rows: &[(CellKey, Cell)]) -> Vec<(CellKey, i64, i64)> {
        rows.iter()
            .map(|(k, c)| (*k, c.users, c.observations))
            .collect()
    }

    #[test]
    fn dense_and_sparse_cells_agree() {
        for (objects, spread_m, cell_m) in [(300, 80.0, 1.0), (50, 20.0, 0.5), (200, 300.0, 2.0)] {
            let s = samples(objects, spread_m);
            let dense = dense_cells(&s, cell_m).expect("a small scene is dense");
            let sparse = sparse_cells(&s, cell_m);
            assert!(dense.len() > 100);
            assert!(dense.iter().any(|(_, c)| c.users > 1), "shared cells");
            assert_eq!(key_counts(&dense), key_counts(&sparse));
        }
    }

    #[test]
    fn a_scene_spread_too_far_is_counted_sparse() {
        let mut s = samples(20, 10.0);
        s.x_m[0] = 1e9; // one stray position 1000 km away
        assert!(dense_cells(&s, 1.0).is_none());
        let rows = sparse_cells(&s, 1.0);
        assert!(rows.iter().any(|(k, _)| k.2 == 1_000_000_000));
        assert_eq!(
            rows.iter().map(|(_, c)| c.observations).sum::<i64>(),
            s.len() as i64
        );
    }
}
