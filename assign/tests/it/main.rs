//! The Hungarian solver on its own.

use crosswatch_assign::min_cost_assignment;

fn solve(cost: &[Vec<Option<f64>>]) -> Vec<(usize, usize)> {
    let cols = cost.first().map_or(0, Vec::len);
    min_cost_assignment(cost.len(), cols, |r, c| cost[r][c])
}

#[test]
fn global_optimum_where_greedy_is_worse() {
    // Greedy takes the cheapest cell (0,0)=0.1 and is left with (1,1)=0.45:
    // total 0.55. The optimum is (0,1)+(1,0) = 0.15 + 0.2 = 0.35.
    let cost = vec![vec![Some(0.1), Some(0.15)], vec![Some(0.2), Some(0.45)]];
    assert_eq!(solve(&cost), vec![(0, 1), (1, 0)]);
}

#[test]
fn cardinality_comes_before_cost() {
    // (0,0) alone costs 0 but leaves row 1 unmatched; (0,1)+(1,0) matches
    // both rows (cost 1.0) and is preferred, as in py-motmetrics.
    let cost = vec![vec![Some(0.0), Some(0.9)], vec![Some(0.1), None]];
    assert_eq!(solve(&cost), vec![(0, 1), (1, 0)]);
    // Forbidden and NaN edges are never returned.
    let cost = vec![vec![Some(1.0), None], vec![Some(0.5), Some(f64::NAN)]];
    assert_eq!(solve(&cost), vec![(1, 0)]);
    assert_eq!(solve(&[vec![None, None]]), vec![]);
    assert_eq!(solve(&[]), vec![]);
}

#[test]
fn rectangular_both_orientations() {
    // 3 rows × 2 columns: best is row 2 → col 0 (0.0) and row 0 → col 1 (0.1).
    let tall = vec![
        vec![Some(0.5), Some(0.1)],
        vec![Some(0.4), Some(0.3)],
        vec![Some(0.0), Some(0.9)],
    ];
    assert_eq!(solve(&tall), vec![(0, 1), (2, 0)]);
    // Its transpose: col/row swapped.
    let wide = vec![
        vec![Some(0.5), Some(0.4), Some(0.0)],
        vec![Some(0.1), Some(0.3), Some(0.9)],
    ];
    assert_eq!(solve(&wide), vec![(0, 2), (1, 0)]);
}

/// Brute force: best (number of pairs, −cost) over all partial injections.
fn brute(cost: &[Vec<Option<f64>>], row: usize, used: &mut Vec<bool>) -> (usize, f64) {
    if row == cost.len() {
        return (0, 0.0);
    }
    let mut best = brute(cost, row + 1, used); // row unmatched
    for c in 0..used.len() {
        if let (false, Some(v)) = (used[c], cost[row][c]) {
            used[c] = true;
            let (n, total) = brute(cost, row + 1, used);
            used[c] = false;
            let cand = (n + 1, total + v);
            if cand.0 > best.0 || (cand.0 == best.0 && cand.1 < best.1 - 1e-9) {
                best = cand;
            }
        }
    }
    best
}

#[test]
fn matches_brute_force_on_random_matrices() {
    // Small LCG so the test needs no dependency.
    let mut state: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 33) as f64 / (1u64 << 31) as f64
    };
    for case in 0..400 {
        let rows = 1 + (next() * 5.0) as usize;
        let cols = 1 + (next() * 5.0) as usize;
        let forbid = next() * 0.6;
        let cost: Vec<Vec<Option<f64>>> = (0..rows)
            .map(|_| {
                (0..cols)
                    .map(|_| {
                        let value = (next() * 8.0).floor() / 8.0; // ties on purpose
                        (next() >= forbid).then_some(value)
                    })
                    .collect()
            })
            .collect();
        let pairs = solve(&cost);
        let mut rows_seen = vec![false; rows];
        let mut cols_seen = vec![false; cols];
        let mut total = 0.0;
        for &(r, c) in &pairs {
            assert!(
                !rows_seen[r] && !cols_seen[c],
                "case {case}: not one-to-one"
            );
            rows_seen[r] = true;
            cols_seen[c] = true;
            total += cost[r][c].expect("solver returned a forbidden edge");
        }
        let (best_n, best_total) = brute(&cost, 0, &mut vec![false; cols]);
        assert_eq!(pairs.len(), best_n, "case {case}: cardinality, {cost:?}");
        assert!(
            (total - best_total).abs() < 1e-9,
            "case {case}: cost {total} vs optimum {best_total}, {cost:?}"
        );
    }
}
