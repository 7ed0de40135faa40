//! Rectangular linear assignment (Hungarian / Kuhn–Munkres, O(n²·m)): the one solver
//! that tracking (image and ground), fusion and the evaluation metrics share. A leaf
//! crate: it depends on nothing, so production code does not depend on evaluation.

/// Solves a rectangular assignment problem with forbidden edges.
///
/// `cost(r, c)` gives the cost of pairing row `r` with column `c`, or `None`
/// (or a non-finite value) if the pair is not allowed. The result is an
/// assignment that first has the **maximum number of allowed pairs** and,
/// among those, the **minimum total cost** — the semantics of
/// py-motmetrics' `lap.linear_sum_assignment`, which replaces forbidden
/// edges by a cost so large that using one is never worth it. Pairs are
/// returned sorted by row; each row and column appears at most once.
///
/// Runs the shortest-augmenting-path Hungarian algorithm with potentials in
/// O(n²·m) time for an n × m matrix (n ≤ m; the matrix is transposed
/// otherwise). Finite costs should stay well below 1e300 in magnitude;
/// among equal-cost optima an arbitrary (but deterministic) one is returned.
pub fn min_cost_assignment<F>(rows: usize, cols: usize, cost: F) -> Vec<(usize, usize)>
where
    F: Fn(usize, usize) -> Option<f64>,
{
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    // Dense copy, oriented so that n ≤ m.
    let transpose = rows > cols;
    let (n, m) = if transpose {
        (cols, rows)
    } else {
        (rows, cols)
    };
    let mut allowed = vec![false; n * m];
    let mut matrix = vec![0.0_f64; n * m];
    let mut max_abs = 0.0_f64;
    for i in 0..n {
        for j in 0..m {
            let (r, c) = if transpose { (j, i) } else { (i, j) };
            if let Some(value) = cost(r, c).filter(|v| v.is_finite()) {
                allowed[i * m + j] = true;
                matrix[i * m + j] = value;
                max_abs = max_abs.max(value.abs());
            }
        }
    }
    if !allowed.iter().any(|&a| a) {
        return Vec::new();
    }
    // With every cost in [-c, c], one forbidden edge costs more than any
    // r-edge difference made of allowed ones: L > (2r − 1)·c.
    let c = max_abs + 1.0;
    let forbidden_cost = 2.0 * n as f64 * c + 1.0;
    for (value, &ok) in matrix.iter_mut().zip(&allowed) {
        if !ok {
            *value = forbidden_cost;
        }
    }

    let row_of_col = hungarian(n, m, &matrix);
    let mut pairs: Vec<(usize, usize)> = row_of_col
        .iter()
        .enumerate()
        .filter_map(|(j, row)| row.map(|i| (i, j)))
        .filter(|&(i, j)| allowed[i * m + j])
        .map(|(i, j)| if transpose { (j, i) } else { (i, j) })
        .collect();
    pairs.sort_unstable();
    pairs
}

/// Minimum-cost assignment of all `n` rows of a dense, finite `n × m`
/// row-major matrix (`n ≤ m`). Returns, for each column, its row.
fn hungarian(n: usize, m: usize, a: &[f64]) -> Vec<Option<usize>> {
    // 1-based arrays; index 0 is the virtual column / "no row".
    let mut u = vec![0.0_f64; n + 1];
    let mut v = vec![0.0_f64; m + 1];
    let mut p = vec![0_usize; m + 1];
    let mut way = vec![0_usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0_usize;
        let mut minv = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0_usize;
            for j in 1..=m {
                if !used[j] {
                    let reduced = a[(i0 - 1) * m + (j - 1)] - u[i0] - v[j];
                    if reduced < minv[j] {
                        minv[j] = reduced;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            if j1 == 0 {
                // Only reachable with non-finite arithmetic (costs near
                // f64::MAX); stop rather than loop forever.
                return collect(&p, n);
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        // Augment along the alternating path.
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    collect(&p, n)
}

/// Converts the 1-based `p` (row of each column) to 0-based options.
fn collect(p: &[usize], n: usize) -> Vec<Option<usize>> {
    p.iter()
        .skip(1)
        .map(|&row| (1..=n).contains(&row).then(|| row - 1))
        .collect()
}
