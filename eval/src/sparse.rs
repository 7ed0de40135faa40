//! Assignment over sparse pairs: the matchings of the metrics solved one connected
//! component at a time, so that memory follows the pairs that can match, not the
//! product of the box counts. A MOTChallenge file of a few megabytes can hold 100 000
//! boxes in one frame; the dense `gt × pred` matrices of that frame alone would need
//! 80 GB, while the pairs that overlap are usually a few per box.
//!
//! Both problems decompose exactly: an assignment never pairs across components of the
//! allowed-pair graph, so the component optima ([`crosswatch_assign::min_cost_assignment`]
//! on a dense copy of each component) make the optimum of the whole.

use std::collections::HashMap;

use crosswatch_assign::min_cost_assignment;

use crate::error::{EvalError, Result};

/// At most this many candidate pairs in one frame (≈ 0.2 GB of pairs and similarities).
pub(crate) const MAX_PAIRS: usize = 4_000_000;
/// At most this many cells (rows × columns) in one component's dense copy (≈ 0.25 GB).
pub(crate) const MAX_COMPONENT_CELLS: usize = 25_000_000;

/// One allowed pair: row, column, cost.
pub(crate) type Edge = (usize, usize, f64);

/// A connected component: its rows, its columns, its edges.
type Component = (Vec<usize>, Vec<usize>, Vec<Edge>);

/// The assignment of [`min_cost_assignment`] over `edges` (rows `0..rows`, columns
/// `0..cols`), solved per connected component. Within a component, a pair that is not
/// an edge costs `missing` (`None`: forbidden). Pairs come back sorted by row.
pub(crate) fn assign_by_component(
    rows: usize,
    cols: usize,
    edges: &[Edge],
    missing: Option<f64>,
    what: &dyn Fn() -> String,
) -> Result<Vec<(usize, usize)>> {
    let mut parent: Vec<usize> = (0..rows + cols).collect();
    fn root(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for &(r, c, _) in edges {
        let (a, b) = (root(&mut parent, r), root(&mut parent, rows + c));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    // Component root → its rows, its columns, its edges.
    let mut components: HashMap<usize, Component> = HashMap::new();
    for &(r, c, cost) in edges {
        let k = root(&mut parent, r);
        components.entry(k).or_default().2.push((r, c, cost));
    }
    for node in 0..rows + cols {
        let k = root(&mut parent, node);
        if let Some(component) = components.get_mut(&k) {
            if node < rows {
                component.0.push(node);
            } else {
                component.1.push(node - rows);
            }
        }
    }
    let mut pairs = Vec::new();
    let mut roots: Vec<usize> = components.keys().copied().collect();
    roots.sort_unstable();
    for k in roots {
        let (comp_rows, comp_cols, comp_edges) = &components[&k];
        let cells = comp_rows.len().saturating_mul(comp_cols.len());
        if cells > MAX_COMPONENT_CELLS {
            return Err(EvalError::TooDense {
                what: what(),
                detail: format!(
                    "{} ground-truth entries and {} predictions form one connected group of \
                     possible matches ({cells} pairs; at most {MAX_COMPONENT_CELLS})",
                    comp_rows.len(),
                    comp_cols.len()
                ),
            });
        }
        let local_row: HashMap<usize, usize> =
            comp_rows.iter().enumerate().map(|(i, &r)| (r, i)).collect();
        let local_col: HashMap<usize, usize> =
            comp_cols.iter().enumerate().map(|(j, &c)| (c, j)).collect();
        let cost: HashMap<(usize, usize), f64> = comp_edges
            .iter()
            .map(|&(r, c, cost)| ((local_row[&r], local_col[&c]), cost))
            .collect();
        for (i, j) in min_cost_assignment(comp_rows.len(), comp_cols.len(), |i, j| {
            cost.get(&(i, j)).copied().or(missing)
        }) {
            pairs.push((comp_rows[i], comp_cols[j]));
        }
    }
    pairs.sort_unstable();
    Ok(pairs)
}

/// The pairs `(a, b)` whose extents `[x_min, y_min, x_max, y_max]`, each grown by
/// `reach` on every side, intersect (touching counts): the only pairs a similarity
/// bounded by the extents can match. An infinite `reach` gives every pair. Errs past
/// [`MAX_PAIRS`].
pub(crate) fn candidate_pairs(
    a: &[[f64; 4]],
    b: &[[f64; 4]],
    reach: f64,
    what: &dyn Fn() -> String,
) -> Result<Vec<(usize, usize)>> {
    let too_many = || EvalError::TooDense {
        what: what(),
        detail: format!(
            "{} ground-truth entries and {} predictions overlap in more than {MAX_PAIRS} pairs",
            a.len(),
            b.len()
        ),
    };
    let mut pairs = Vec::new();
    if reach.is_nan() || reach == f64::INFINITY {
        if a.len().saturating_mul(b.len()) > MAX_PAIRS {
            return Err(too_many());
        }
        for i in 0..a.len() {
            pairs.extend((0..b.len()).map(|j| (i, j)));
        }
        return Ok(pairs);
    }
    // Sweep along x: predictions sorted by their left edge; for each ground-truth
    // extent, those starting left of its right edge and no further left than the
    // widest prediction allows.
    let grow = 2.0 * reach;
    let mut order: Vec<usize> = (0..b.len()).collect();
    order.sort_by(|&i, &j| b[i][0].total_cmp(&b[j][0]));
    let left: Vec<f64> = order.iter().map(|&j| b[j][0]).collect();
    let widest = b.iter().map(|e| e[2] - e[0]).fold(0.0_f64, f64::max);
    for (i, e) in a.iter().enumerate() {
        let from = left.partition_point(|&x| x < e[0] - widest - grow);
        let to = left.partition_point(|&x| x <= e[2] + grow);
        for &j in &order[from..to.max(from)] {
            let f = &b[j];
            if f[0] <= e[2] + grow
                && e[0] <= f[2] + grow
                && f[1] <= e[3] + grow
                && e[1] <= f[3] + grow
            {
                pairs.push((i, j));
                if pairs.len() > MAX_PAIRS {
                    return Err(too_many());
                }
            }
        }
    }
    Ok(pairs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_pairs_dense(rows: usize, cols: usize, edges: &[Edge], missing: Option<f64>) -> f64 {
        let cost: HashMap<(usize, usize), f64> =
            edges.iter().map(|&(r, c, x)| ((r, c), x)).collect();
        let f = |r, c| cost.get(&(r, c)).copied().or(missing);
        min_cost_assignment(rows, cols, f)
            .iter()
            .map(|&(r, c)| f(r, c).unwrap())
            .sum()
    }

    #[test]
    fn components_give_the_dense_optimum() {
        // A small deterministic pseudo-random family of sparse problems.
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..300 {
            let rows = 1 + (next() % 7) as usize;
            let cols = 1 + (next() % 7) as usize;
            let mut edges = Vec::new();
            for r in 0..rows {
                for c in 0..cols {
                    if next() % 3 == 0 {
                        edges.push((r, c, -((next() % 10) as f64)));
                    }
                }
            }
            for missing in [None, Some(0.0)] {
                let pairs =
                    assign_by_component(rows, cols, &edges, missing, &|| String::new()).unwrap();
                let cost: HashMap<(usize, usize), f64> =
                    edges.iter().map(|&(r, c, x)| ((r, c), x)).collect();
                let total: f64 = pairs
                    .iter()
                    .map(|p| cost.get(p).copied().unwrap_or(0.0))
                    .sum();
                if missing.is_none() {
                    let dense = min_cost_assignment(rows, cols, |r, c| cost.get(&(r, c)).copied());
                    assert_eq!(pairs.len(), dense.len(), "{edges:?}");
                }
                assert_eq!(
                    total,
                    all_pairs_dense(rows, cols, &edges, missing),
                    "{edges:?}"
                );
            }
        }
    }

    #[test]
    fn candidates_are_exactly_the_intersecting_extents() {
        let mut state = 88_172_645_463_325_252_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % 1000) as f64 / 10.0
        };
        let mut extent = || {
            let (x, y, w, h) = (next(), next(), next() / 5.0, next() / 5.0);
            [x, y, x + w, y + h]
        };
        let a: Vec<[f64; 4]> = (0..60).map(|_| extent()).collect();
        let b: Vec<[f64; 4]> = (0..70).map(|_| extent()).collect();
        for reach in [0.0, 1.5] {
            let mut got = candidate_pairs(&a, &b, reach, &|| String::new()).unwrap();
            got.sort_unstable();
            let g = 2.0 * reach;
            let want: Vec<(usize, usize)> = (0..a.len())
                .flat_map(|i| (0..b.len()).map(move |j| (i, j)))
                .filter(|&(i, j)| {
                    let (e, f) = (a[i], b[j]);
                    f[0] <= e[2] + g && e[0] <= f[2] + g && f[1] <= e[3] + g && e[1] <= f[3] + g
                })
                .collect();
            assert_eq!(got, want);
        }
        assert_eq!(
            candidate_pairs(&a, &b, f64::INFINITY, &|| String::new())
                .unwrap()
                .len(),
            a.len() * b.len()
        );
    }
}
