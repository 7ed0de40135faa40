//! Interactions and the thesis's risk factor in one Rust pass per instant.
//!
//! Both views are per-instant pair computations over the same speeds: `interactions`
//! keeps the same-instant pairs within `interactions.radius_m` (with classical TTC,
//! times to the crossing point, predicted PET and severity), and `risk` needs, for
//! every user, the weighted distance to **every** other user of the instant (eq 5.6)
//! and the most imminent pedestrian / non-pedestrian crossing among the
//! interactions. The pass sorts the speeds once by (site, instant), walks each
//! instant's users once, computes each pair's distance once and feeds it to both
//! views. Instants are processed in chunks on one worker thread per core; the
//! chunks are encoded on the workers and appended in order as row groups, so the
//! files are deterministic.
//!
//! Definitions (the SQL formulation they replace is kept in the query crate's tests
//! as the reference):
//! - an instant is (site, round(t_s · 1000)) — the millisecond;
//! - `interactions`: every pair of rows of distinct objects at an instant with
//!   distance ≤ `radius_m`; `object_a` is the smaller id, `t_s` is a's time;
//! - `risk`: one row per speed sample with a known speed. n_users = 1 + the
//!   number of (row, other-object row) pairs at the instant, weighted_sum =
//!   Σ dist / |5 − ω_other|, d = n_users / weighted_sum (0 when the sum is not
//!   positive or there is no other user); τ, p = the crossing with the smallest τ
//!   (then p) among the user's interactions with both crossing times known and
//!   exactly one pedestrian, 0 when there is none.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::sync_channel;

use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use crosswatch_schema::{FormulaParams, RiskLevel, RoadUserClass};
use crosswatch_store::{AtomicParquetWriter, EncodedRowGroup, FileInfo};

use crate::encounters::{Encounter, Fragments, PairInstant};
use crate::kinematics;
use crate::movements::InteractionSample;
use crate::samples::{
    SpeedSamples, interned_column, run_key_column, run_key_type, source_track_column,
    view_file_options, with_dictionary_strings,
};
use crate::{QueryError, Result};

/// Rows per chunk of instants handed to a worker.
const CHUNK_ROWS: usize = 1 << 18;

/// Schema of the `interactions` view.
pub fn interactions_schema() -> SchemaRef {
    let f = |n: &str, t: DataType| Field::new(n, t, true);
    Arc::new(Schema::new(vec![
        f("site", DataType::Utf8),
        f("object_a", DataType::Int64),
        f("object_b", DataType::Int64),
        f("class_a", DataType::Utf8),
        f("class_b", DataType::Utf8),
        f("t_s", DataType::Float64),
        f("distance_m", DataType::Float64),
        f("ttc_s", DataType::Float64),
        f("ttcp_a_s", DataType::Float64),
        f("ttcp_b_s", DataType::Float64),
        f("pet_pred_s", DataType::Float64),
        f("severity", DataType::Float64),
        f("speed_a_mps", DataType::Float64),
        f("speed_b_mps", DataType::Float64),
        f("formula_version", DataType::Int64),
        f("run_key_a", run_key_type()),
        f("run_key_b", run_key_type()),
        f("source_track_id_a", run_key_type()),
        f("source_track_id_b", run_key_type()),
    ]))
}

/// Schema of the `risk` view.
pub fn risk_schema() -> SchemaRef {
    let f = |n: &str, t: DataType| Field::new(n, t, true);
    Arc::new(Schema::new(vec![
        f("site", DataType::Utf8),
        f("object_id", DataType::Int64),
        f("class", DataType::Utf8),
        f("t_s", DataType::Float64),
        f("phi", DataType::Float64),
        f("level", DataType::Utf8),
        f("speed_kmh", DataType::Float64),
        f("weighted_distance", DataType::Float64),
        f("weight", DataType::Float64),
        f("tau_s", DataType::Float64),
        f("p_s", DataType::Float64),
        f("n_users", DataType::Int64),
        f("formula_version", DataType::Int64),
        f("run_key", run_key_type()),
        f("source_track_id", run_key_type()),
    ]))
}

/// Schema of the `risk_levels` view: the day's `risk` rows counted per class and
/// level, so that long-term level counts read a few rows a day, not every instant.
pub fn risk_levels_schema() -> SchemaRef {
    let f = |n: &str, t: DataType| Field::new(n, t, true);
    Arc::new(Schema::new(vec![
        f("site", DataType::Utf8),
        f("date", DataType::Utf8),
        f("class", DataType::Utf8),
        f("level", DataType::Utf8),
        f("instants", DataType::Int64),
        f("users", DataType::Int64),
        f("formula_version", DataType::Int64),
    ]))
}

/// The `risk` rows of a pass counted per (site, class, level): user-instants, and
/// the users with at least one instant at that level.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct LevelTally {
    /// (site, class, level rank) → user-instants.
    instants: BTreeMap<(u32, u32, u32), u64>,
    /// (site, class, level rank, object) of every user seen at that level.
    users: rustc_hash::FxHashSet<(u32, u32, u32, i64)>,
}

impl LevelTally {
    fn add(&mut self, s: &SpeedSamples, rows: &[u32], levels: &[u32]) {
        for (&r, &level) in rows.iter().zip(levels) {
            let r = r as usize;
            let key = (s.site[r], s.class[r], level);
            *self.instants.entry(key).or_default() += 1;
            self.users.insert((key.0, key.1, key.2, s.object_id[r]));
        }
    }

    fn merge(&mut self, other: LevelTally) {
        for (k, n) in other.instants {
            *self.instants.entry(k).or_default() += n;
        }
        self.users.extend(other.users);
    }

    /// The `risk_levels` rows of the day `date`, in (site, class, level) order.
    pub fn batch(&self, s: &SpeedSamples, version: i64, date: &str) -> Result<RecordBatch> {
        let mut users: BTreeMap<(u32, u32, u32), i64> = BTreeMap::new();
        for &(site, class, level, _) in &self.users {
            *users.entry((site, class, level)).or_default() += 1;
        }
        let keys: Vec<&(u32, u32, u32)> = self.instants.keys().collect();
        let n = keys.len();
        let name = |names: &[String], k: u32| names[k as usize].clone();
        let level_name = |k: u32| RiskLevel::ALL[k as usize].as_str();
        Ok(RecordBatch::try_new(
            risk_levels_schema(),
            vec![
                Arc::new(StringArray::from_iter_values(
                    keys.iter().map(|k| name(&s.sites, k.0)),
                )),
                Arc::new(StringArray::from_iter_values(std::iter::repeat_n(date, n))),
                Arc::new(StringArray::from_iter_values(
                    keys.iter().map(|k| name(&s.classes, k.1)),
                )),
                Arc::new(StringArray::from_iter_values(
                    keys.iter().map(|k| level_name(k.2)),
                )),
                Arc::new(Int64Array::from_iter_values(
                    keys.iter().map(|k| self.instants[k] as i64),
                )),
                Arc::new(Int64Array::from_iter_values(
                    keys.iter().map(|k| users.get(k).copied().unwrap_or(0)),
                )),
                Arc::new(Int64Array::from_value(version, n)),
            ],
        )?)
    }
}

/// How much work the pass did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InstantStats {
    /// Same-instant row pairs of distinct objects whose distance was computed:
    /// every such pair, since the weighted distance (eq 5.6) sums over all of them.
    pub pairs_examined: u64,
    /// Of those, pairs within `interactions.radius_m`: the `interactions` rows.
    pub interactions: u64,
    pub risk_rows: u64,
}

/// Formula constants the pass uses, resolved once.
struct Constants {
    radius_m: f64,
    /// Interactions with a TTC up to this are kept in memory for the conflicts.
    conflict_ttc_max_s: f64,
    /// Whether `interactions` rows are written (`interactions.per_instant`).
    per_instant: bool,
    encounter_gap_s: f64,
    ttc: kinematics::TtcRule,
    horizon_s: f64,
    theta: [f64; 5],
    /// Per interned class: footprint (length, width), weight, levels, is pedestrian.
    extent_m: Vec<(f64, f64)>,
    weight: Vec<f64>,
    levels: Vec<[f64; 3]>,
    pedestrian: Vec<bool>,
}

impl Constants {
    /// The constants of each interned class; a class that is not one of the four
    /// (a foreign writer's segment) is refused by name rather than given another
    /// class's weights.
    fn new(p: &FormulaParams, classes: &[String]) -> Result<Self> {
        let classes: Vec<RoadUserClass> = classes
            .iter()
            .map(|name| {
                name.parse::<RoadUserClass>().map_err(|e| {
                    QueryError::Request(format!("positions: a road user of class {name:?}: {e}"))
                })
            })
            .collect::<Result<_>>()?;
        let r = &p.risk;
        Ok(Constants {
            radius_m: p.interactions.radius_m,
            conflict_ttc_max_s: p.conflicts.ttc_max_s,
            per_instant: p.interactions.per_instant,
            encounter_gap_s: p.encounters.gap_s,
            ttc: kinematics::TtcRule::new(&p.ttc),
            horizon_s: p.ttc.horizon_s,
            theta: [r.theta_s, r.theta_d, r.theta_w, r.theta_tau, r.theta_p],
            extent_m: classes
                .iter()
                .map(|&c| (*p.footprint.length_m.get(c), *p.footprint.width_m.get(c)))
                .collect(),
            weight: classes.iter().map(|&c| *r.weight.get(c)).collect(),
            levels: classes.iter().map(|&c| *r.levels.get(c)).collect(),
            pedestrian: classes
                .iter()
                .map(|&c| c == RoadUserClass::Pedestrian)
                .collect(),
        })
    }
}

/// A nullable `f64` column being built: its values (0 where null) and validity,
/// packed into bits once at the end.
struct NullableCol {
    values: Vec<f64>,
    valid: Vec<bool>,
}

impl NullableCol {
    fn with_capacity(n: usize) -> Self {
        NullableCol {
            values: Vec::with_capacity(n),
            valid: Vec::with_capacity(n),
        }
    }

    fn push(&mut self, v: Option<f64>) {
        self.values.push(v.unwrap_or(0.0));
        self.valid.push(v.is_some());
    }

    fn into_array(self) -> ArrayRef {
        let valid = arrow::buffer::NullBuffer::from(self.valid);
        Arc::new(Float64Array::new(self.values.into(), Some(valid)))
    }
}

/// Column builders of one chunk's output.
struct InteractionCols {
    site: Vec<u32>,
    object_a: Vec<i64>,
    object_b: Vec<i64>,
    class_a: Vec<u32>,
    class_b: Vec<u32>,
    t_s: Vec<f64>,
    distance_m: Vec<f64>,
    ttc_s: NullableCol,
    ttcp_a_s: NullableCol,
    ttcp_b_s: NullableCol,
    pet_pred_s: NullableCol,
    severity: NullableCol,
    speed_a_mps: NullableCol,
    speed_b_mps: NullableCol,
    /// The interactions the conflicts may use (TTC up to `conflicts.ttc_max_s`),
    /// in derivation object numbers.
    samples: Vec<InteractionSample>,
    /// The chunk's encounters, and the current instant's pairs (encounter, row a,
    /// row b) whose level is known once the instant's risk is.
    encounters: Fragments,
    touched: Vec<(usize, usize, usize)>,
}

impl InteractionCols {
    /// Room for `n` rows: a worker's chunks have about as many interactions each,
    /// and growing sixteen columns by doubling copies and faults in every page again.
    fn with_capacity(n: usize, encounter_gap_s: f64) -> Self {
        InteractionCols {
            site: Vec::with_capacity(n),
            object_a: Vec::with_capacity(n),
            object_b: Vec::with_capacity(n),
            class_a: Vec::with_capacity(n),
            class_b: Vec::with_capacity(n),
            t_s: Vec::with_capacity(n),
            distance_m: Vec::with_capacity(n),
            ttc_s: NullableCol::with_capacity(n),
            ttcp_a_s: NullableCol::with_capacity(n),
            ttcp_b_s: NullableCol::with_capacity(n),
            pet_pred_s: NullableCol::with_capacity(n),
            severity: NullableCol::with_capacity(n),
            speed_a_mps: NullableCol::with_capacity(n),
            speed_b_mps: NullableCol::with_capacity(n),
            samples: Vec::new(),
            encounters: Fragments::new(encounter_gap_s),
            touched: Vec::new(),
        }
    }
}

#[derive(Default)]
struct RiskCols {
    row: Vec<u32>,
    phi: Vec<f64>,
    /// [`RiskLevel::rank`] of each row's level.
    level: Vec<u32>,
    speed_kmh: Vec<f64>,
    weighted_distance: Vec<f64>,
    weight: Vec<f64>,
    tau_s: Vec<f64>,
    p_s: Vec<f64>,
    n_users: Vec<i64>,
}

/// Per-row accumulators inside one instant.
#[derive(Clone, Copy)]
struct Acc {
    pairs: i64,
    weighted_sum_m: f64,
    /// (τ, p) of the most imminent crossing so far.
    crit: Option<(f64, f64)>,
}

fn better(new: (f64, f64), old: Option<(f64, f64)>) -> bool {
    match old {
        None => true,
        Some(o) => new.0 < o.0 || (new.0 == o.0 && new.1 < o.1),
    }
}

/// One instant's rows gathered into dense lanes (reused from instant to instant),
/// so that the all-pairs loops run over contiguous `f64`s without branches.
#[derive(Default)]
struct Lanes {
    x_m: Vec<f64>,
    y_m: Vec<f64>,
    /// The row's user (its run of rows of one object) as a float, NaN when the row
    /// has no speed: `|user_r − user_j| > 0.5` is "rows of two users, both with a
    /// speed" in one comparison (false for NaN).
    user: Vec<f64>,
    /// 1 / |5 − ω| of the row's class: the weighted distance's divisor (eq 5.6),
    /// inverted once per row.
    inv_divisor: Vec<f64>,
    /// ‖v‖ as the time to the crossing point takes it (`hypot`), once per row
    /// instead of twice per interaction.
    hypot_mps: Vec<f64>,
    /// Rows with a speed per user.
    speed_rows: Vec<usize>,
    /// dist(j, r) for the current row j and the rows r after it.
    dist_m: Vec<f64>,
    weighted_sum_m: Vec<f64>,
    /// The [`RiskLevel::rank`] of each row's user at the instant (the highest of
    /// its rows), None without a speed.
    level: Vec<Option<u32>>,
    /// Whether this CPU runs [`pair_row_avx2`].
    avx2: bool,
}

/// The lanes of the rows after row j, for [`pair_row`].
struct RowsAfter<'a> {
    x_m: &'a [f64],
    y_m: &'a [f64],
    user: &'a [f64],
    inv_divisor: &'a [f64],
    dist_m: &'a mut [f64],
    weighted_sum_m: &'a mut [f64],
}

/// `x` where `mask` is all ones, +0.0 where it is zero (a select, not a product,
/// which would turn ∞ into NaN).
#[inline(always)]
fn masked(x: f64, mask: u64) -> f64 {
    f64::from_bits(x.to_bits() & mask)
}

/// The all-pairs step of row j over the rows after it: their distances to j into
/// `dist_m`, each such row's share dist / |5 − ω_j| into its weighted sum, and j's
/// sum over them (returned), where the two rows are of two users with a speed
/// (`user_j` is NaN when j has none). Each distance is computed once for both rows
/// of the pair.
#[inline(always)]
fn pair_row((x_j, y_j, user_j, inv_divisor_j): (f64, f64, f64, f64), r: RowsAfter<'_>) -> f64 {
    let n = r.dist_m.len();
    let (x_m, y_m, user, inv_divisor, dist_m, weighted_sum_m) = (
        &r.x_m[..n],
        &r.y_m[..n],
        &r.user[..n],
        &r.inv_divisor[..n],
        r.dist_m,
        &mut r.weighted_sum_m[..n],
    );
    for ((d, &x), &y) in dist_m.iter_mut().zip(x_m).zip(y_m) {
        let (dx, dy) = (x - x_j, y - y_j);
        *d = (dx * dx + dy * dy).sqrt();
    }
    if user_j.is_nan() {
        return 0.0;
    }
    // All ones where the rows are of two users with a speed.
    let mask = |u: f64| u64::from((u - user_j).abs() > 0.5).wrapping_neg();
    // Four partial sums, so that the loop runs in vector lanes: whole chunks of
    // four rows as arrays (no bounds checks), a select instead of a branch.
    const LANES: usize = 4;
    let mut own = [0.0f64; LANES];
    let lanes = |v: &[f64]| -> [f64; LANES] { v.try_into().expect("a chunk of LANES") };
    let chunks = user
        .chunks_exact(LANES)
        .zip(dist_m.chunks_exact(LANES))
        .zip(inv_divisor.chunks_exact(LANES))
        .zip(weighted_sum_m.chunks_exact_mut(LANES));
    for (((u, d), w), sum) in chunks {
        let (u, d, w) = (lanes(u), lanes(d), lanes(w));
        #[allow(clippy::needless_range_loop)] // `l` is the vector lane
        for l in 0..LANES {
            let m = mask(u[l]);
            sum[l] += masked(d[l] * inv_divisor_j, m);
            own[l] += masked(d[l] * w[l], m);
        }
    }
    for k in n - n % LANES..n {
        let m = mask(user[k]);
        weighted_sum_m[k] += masked(dist_m[k] * inv_divisor_j, m);
        own[0] += masked(dist_m[k] * inv_divisor[k], m);
    }
    (own[0] + own[1]) + (own[2] + own[3])
}

/// [`pair_row`] compiled for AVX2 (four `f64` lanes), used when the CPU has it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pair_row_avx2(j: (f64, f64, f64, f64), rows: RowsAfter<'_>) -> f64 {
    pair_row(j, rows)
}

/// Row j's all-pairs step ([`pair_row`]) on the rows after it, with AVX2 when the
/// CPU has it.
fn pair_row_after(l: &mut Lanes, j: usize) -> f64 {
    let row = (l.x_m[j], l.y_m[j], l.user[j], l.inv_divisor[j]);
    let after = j + 1..l.x_m.len();
    let rows = RowsAfter {
        x_m: &l.x_m[after.clone()],
        y_m: &l.y_m[after.clone()],
        user: &l.user[after.clone()],
        inv_divisor: &l.inv_divisor[after.clone()],
        dist_m: &mut l.dist_m[after.clone()],
        weighted_sum_m: &mut l.weighted_sum_m[after],
    };
    #[cfg(target_arch = "x86_64")]
    if l.avx2 {
        // SAFETY: `Lanes::avx2` is true only when the CPU has AVX2.
        return unsafe { pair_row_avx2(row, rows) };
    }
    pair_row(row, rows)
}

/// Whether this CPU has AVX2.
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// One instant: `rows` are indices into `s`, sorted by object id.
#[allow(clippy::too_many_arguments)]
fn instant(
    s: &SpeedSamples,
    c: &Constants,
    rows: &[u32],
    l: &mut Lanes,
    acc: &mut Vec<Acc>,
    out_i: &mut InteractionCols,
    out_r: &mut RiskCols,
    stats: &mut InstantStats,
) {
    let m = rows.len();
    let same_object =
        |p: usize, q: usize| s.object_id[rows[p] as usize] == s.object_id[rows[q] as usize];
    l.x_m.clear();
    l.y_m.clear();
    l.user.clear();
    l.inv_divisor.clear();
    l.hypot_mps.clear();
    l.speed_rows.clear();
    // Users are runs of rows of one object; pairs within a run are no pairs.
    let mut same_object_pairs = 0u64;
    let mut run = 0u64;
    for (k, &row) in rows.iter().enumerate() {
        let r = row as usize;
        if k == 0 || !same_object(k, k - 1) {
            same_object_pairs += run * run.saturating_sub(1) / 2;
            run = 0;
            l.speed_rows.push(0);
        }
        run += 1;
        let user = l.speed_rows.len() - 1;
        l.x_m.push(s.x_m[r]);
        l.y_m.push(s.y_m[r]);
        l.hypot_mps.push(s.vx_mps[r].hypot(s.vy_mps[r]));
        if s.has_speed[r] {
            l.speed_rows[user] += 1;
            l.user.push(user as f64);
        } else {
            l.user.push(f64::NAN);
        }
        l.inv_divisor
            .push(1.0 / (5.0 - c.weight[s.class[r] as usize]).abs());
    }
    same_object_pairs += run * run.saturating_sub(1) / 2;
    let m64 = m as u64;
    stats.pairs_examined += m64 * m64.saturating_sub(1) / 2 - same_object_pairs;

    // Per row j, over the rows r > j: their distances to j, j's interactions (the
    // pairs (j, r) within the radius, in (a, b) order as before), and both rows'
    // shares of the weighted sums Σ dist / |5 − ω| over the other users' rows with a
    // speed (eq 5.6): r's share of j's sum and j's of r's.
    l.dist_m.clear();
    l.dist_m.resize(m, 0.0);
    l.weighted_sum_m.clear();
    l.weighted_sum_m.resize(m, 0.0);
    acc.clear();
    acc.resize(
        m,
        Acc {
            pairs: 0,
            weighted_sum_m: 0.0,
            crit: None,
        },
    );
    for j in 0..m {
        let own_m = pair_row_after(l, j);
        l.weighted_sum_m[j] += own_m;
        for ib in j + 1..m {
            // Not `<=`: a NaN distance is not skipped, as before.
            if l.dist_m[ib] > c.radius_m || same_object(j, ib) {
                continue;
            }
            interaction(
                s,
                c,
                rows,
                j,
                ib,
                l.dist_m[ib],
                &l.hypot_mps,
                acc,
                out_i,
                stats,
            );
        }
    }
    let speed_rows: usize = l.speed_rows.iter().sum();
    let mut user = 0usize;
    for (k, a) in acc.iter_mut().enumerate() {
        if k > 0 && !same_object(k, k - 1) {
            user += 1;
        }
        // The other users' rows with a speed, when this row has one.
        if s.has_speed[rows[k] as usize] {
            a.pairs = (speed_rows - l.speed_rows[user]) as i64;
        }
        a.weighted_sum_m = l.weighted_sum_m[k];
    }
    pool_users(s, c, rows, acc, &mut l.level, out_r, stats);
    for (k, ia, ib) in out_i.touched.drain(..) {
        out_i
            .encounters
            .raise_level(k, l.level[ia].max(l.level[ib]));
    }
}

/// One pair within the radius: its `interactions` row, and its crossing for both
/// users' risk.
#[allow(clippy::too_many_arguments)]
fn interaction(
    s: &SpeedSamples,
    c: &Constants,
    rows: &[u32],
    ia: usize,
    ib: usize,
    d: f64,
    speeds_mps: &[f64],
    acc: &mut [Acc],
    out_i: &mut InteractionCols,
    stats: &mut InstantStats,
) {
    let (a, b) = (rows[ia] as usize, rows[ib] as usize);
    let (ax, ay) = (s.x_m[a], s.y_m[a]);
    if s.owned[a] {
        stats.interactions += 1;
    }
    let velocities = s.has_velocity[a] && s.has_velocity[b];
    let (avx, avy, bvx, bvy) = (s.vx_mps[a], s.vy_mps[a], s.vx_mps[b], s.vy_mps[b]);
    let (ttc, ta, tb) = if velocities {
        (
            c.ttc.ttc_s(
                &kinematics::Mover {
                    position_m: [ax, ay],
                    velocity_mps: [avx, avy],
                    extent_m: c.extent_m[s.class[a] as usize],
                },
                &kinematics::Mover {
                    position_m: [s.x_m[b], s.y_m[b]],
                    velocity_mps: [bvx, bvy],
                    extent_m: c.extent_m[s.class[b] as usize],
                },
            ),
            kinematics::time_to_crossing_with_speeds_s(
                [ax, ay],
                [avx, avy],
                speeds_mps[ia],
                [s.x_m[b], s.y_m[b]],
                [bvx, bvy],
                speeds_mps[ib],
                c.horizon_s,
            ),
            kinematics::time_to_crossing_with_speeds_s(
                [s.x_m[b], s.y_m[b]],
                [bvx, bvy],
                speeds_mps[ib],
                [ax, ay],
                [avx, avy],
                speeds_mps[ia],
                c.horizon_s,
            ),
        )
    } else {
        (None, None, None)
    };
    let (pet, severity) = match (ta, tb) {
        (Some(ta), Some(tb)) => {
            let pet = (ta - tb).abs();
            (Some(pet), Some(kinematics::severity_index(ta.min(tb), pet)))
        }
        _ => (None, None),
    };
    // Rows are sorted by object id: a is the pair's object_a, as in the SQL's
    // `a.object_id < b.object_id`, and all of a pair's quantities are from a's side.
    let speed_a = s.has_speed[a].then(|| s.speed_mps[a]);
    let speed_b = s.has_speed[b].then(|| s.speed_mps[b]);
    if ttc.is_some_and(|t| t <= c.conflict_ttc_max_s) {
        out_i.samples.push(InteractionSample {
            site: s.sites[s.site[a] as usize].clone(),
            object_a: s.object_id[a],
            object_b: s.object_id[b],
            t_s: s.t_s[a],
            ttc_s: ttc,
            pet_pred_s: pet,
            speed_a_mps: speed_a,
            speed_b_mps: speed_b,
        });
    }
    let (ms, x_m, y_m) = (
        kinematics::round_i64(s.t_s[a] * 1000.0),
        0.5 * (ax + s.x_m[b]),
        0.5 * (ay + s.y_m[b]),
    );
    let k = out_i.encounters.add(&PairInstant {
        site: s.site[a],
        object_a: s.object_id[a],
        object_b: s.object_id[b],
        class_a: s.class[a],
        class_b: s.class[b],
        t_s: s.t_s[a],
        ms,
        distance_m: d,
        x_m,
        y_m,
        ttc_s: ttc,
        pet_pred_s: pet,
        severity,
    });
    out_i.touched.push((k, ia, ib));
    // Rows only for the instants the partition owns (all rows of an instant share
    // its millisecond); the conflict samples above are kept for every instant.
    if s.owned[a] && c.per_instant {
        out_i.site.push(s.site[a]);
        out_i.object_a.push(s.object_id[a]);
        out_i.object_b.push(s.object_id[b]);
        out_i.class_a.push(s.class[a]);
        out_i.class_b.push(s.class[b]);
        out_i.t_s.push(s.t_s[a]);
        out_i.distance_m.push(d);
        out_i.ttc_s.push(ttc);
        out_i.ttcp_a_s.push(ta);
        out_i.ttcp_b_s.push(tb);
        out_i.pet_pred_s.push(pet);
        out_i.severity.push(severity);
        out_i.speed_a_mps.push(speed_a);
        out_i.speed_b_mps.push(speed_b);
    }
    let crossing = c.pedestrian[s.class[a] as usize] != c.pedestrian[s.class[b] as usize];
    if let (true, Some(x), Some(y), Some(p)) = (crossing, ta, tb, pet) {
        if better((x, p), acc[ia].crit) {
            acc[ia].crit = Some((x, p));
        }
        if better((y, p), acc[ib].crit) {
            acc[ib].crit = Some((y, p));
        }
    }
}

/// The `risk` rows of one instant from its rows' accumulators.
fn pool_users(
    s: &SpeedSamples,
    c: &Constants,
    rows: &[u32],
    acc: &[Acc],
    levels: &mut Vec<Option<u32>>,
    out_r: &mut RiskCols,
    stats: &mut InstantStats,
) {
    let m = rows.len();
    levels.clear();
    levels.resize(m, None);
    // Rows of the same object at one instant form one user: their sums and
    // crossings are pooled (as the SQL's GROUP BY site, object_id, t_ms did).
    let mut start = 0;
    while start < m {
        let object = s.object_id[rows[start] as usize];
        let mut end = start + 1;
        while end < m && s.object_id[rows[end] as usize] == object {
            end += 1;
        }
        let (mut pairs, mut sum, mut crit) = (0i64, 0.0f64, None);
        for (&row, a) in rows[start..end].iter().zip(&acc[start..end]) {
            if !s.has_speed[row as usize] {
                continue;
            }
            pairs += a.pairs;
            sum += a.weighted_sum_m;
            if let Some(x) = a.crit
                && better(x, crit)
            {
                crit = Some(x);
            }
        }
        let mut user_level = None;
        for &row in &rows[start..end] {
            let r = row as usize;
            if !s.has_speed[r] {
                continue;
            }
            let class = s.class[r] as usize;
            let speed_kmh = s.speed_mps[r] * 3.6;
            let (n_users, wd) = if pairs > 0 {
                let n = pairs + 1;
                (n, if sum > 0.0 { n as f64 / sum } else { 0.0 })
            } else {
                (1, 0.0)
            };
            let (tau, p) = crit.unwrap_or((0.0, 0.0));
            let w = c.weight[class];
            let t = &c.theta;
            let phi = t[0] * speed_kmh + t[1] * wd + t[2] * w + t[3] * tau + t[4] * p;
            let level = RiskLevel::of_phi(phi, c.levels[class]).rank() as u32;
            user_level = user_level.max(Some(level));
            // Every row's level counts for the encounters; only owned rows are written.
            if !s.owned[r] {
                continue;
            }
            out_r.row.push(row);
            out_r.phi.push(phi);
            out_r.level.push(level);
            out_r.speed_kmh.push(speed_kmh);
            out_r.weighted_distance.push(wd);
            out_r.weight.push(w);
            out_r.tau_s.push(tau);
            out_r.p_s.push(p);
            out_r.n_users.push(n_users);
            stats.risk_rows += 1;
        }
        levels[start..end].fill(user_level);
        start = end;
    }
}

/// One chunk's `interactions` and `risk` batches, counts, conflict samples and
/// encounter fragments.
type ChunkOutput = (
    RecordBatch,
    RecordBatch,
    InstantStats,
    Vec<InteractionSample>,
    Vec<Encounter>,
    LevelTally,
);

/// Processes the instants `groups[range]` (each a slice of `order`) into the two
/// output batches.
fn chunk(
    s: &SpeedSamples,
    c: &Constants,
    order: &[u32],
    groups: &[(usize, usize)],
    version: i64,
    interactions_hint: &mut usize,
) -> Result<ChunkOutput> {
    let mut out_i = InteractionCols::with_capacity(
        *interactions_hint + *interactions_hint / 8,
        c.encounter_gap_s,
    );
    let mut out_r = RiskCols::default();
    let mut stats = InstantStats::default();
    let mut acc = Vec::new();
    let mut lanes = Lanes {
        avx2: has_avx2(),
        ..Lanes::default()
    };
    for &(a, b) in groups {
        // In the samples' order, hence by object and time.
        let rows = &order[a..b];
        debug_assert!(rows.is_sorted_by_key(|&i| s.object_id[i as usize]));
        instant(
            s, c, rows, &mut lanes, &mut acc, &mut out_i, &mut out_r, &mut stats,
        );
    }
    let samples = std::mem::take(&mut out_i.samples);
    let encounters = std::mem::take(&mut out_i.encounters.encounters);
    let strs = interned_column;
    // The files carry the log's object ids, the run keys and the source track ids.
    let log_ids = |uids: &[i64]| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            uids.iter().map(|&u| s.log_object_id(u)),
        ))
    };
    let run_keys = |uids: &[i64]| run_key_column(s, uids);
    let source_tracks = |uids: &[i64]| source_track_column(s, uids);
    let f = |v: Vec<f64>| -> ArrayRef { Arc::new(Float64Array::from(v)) };
    let i64s = |v: Vec<i64>| -> ArrayRef { Arc::new(Int64Array::from(v)) };
    let n_i = out_i.t_s.len();
    *interactions_hint = n_i;
    let interactions = RecordBatch::try_new(
        with_dictionary_strings(&interactions_schema()),
        vec![
            strs(&s.sites, &out_i.site),
            log_ids(&out_i.object_a),
            log_ids(&out_i.object_b),
            strs(&s.classes, &out_i.class_a),
            strs(&s.classes, &out_i.class_b),
            f(out_i.t_s),
            f(out_i.distance_m),
            out_i.ttc_s.into_array(),
            out_i.ttcp_a_s.into_array(),
            out_i.ttcp_b_s.into_array(),
            out_i.pet_pred_s.into_array(),
            out_i.severity.into_array(),
            out_i.speed_a_mps.into_array(),
            out_i.speed_b_mps.into_array(),
            Arc::new(Int64Array::from_value(version, n_i)),
            run_keys(&out_i.object_a),
            run_keys(&out_i.object_b),
            source_tracks(&out_i.object_a),
            source_tracks(&out_i.object_b),
        ],
    )?;
    let rows = &out_r.row;
    let mut tally = LevelTally::default();
    tally.add(s, rows, &out_r.level);
    let pick_u32 = |col: &[u32]| -> Vec<u32> { rows.iter().map(|&r| col[r as usize]).collect() };
    let n_r = rows.len();
    let uids: Vec<i64> = rows.iter().map(|&r| s.object_id[r as usize]).collect();
    let risk = RecordBatch::try_new(
        with_dictionary_strings(&risk_schema()),
        vec![
            strs(&s.sites, &pick_u32(&s.site)),
            log_ids(&uids),
            strs(&s.classes, &pick_u32(&s.class)),
            f(rows.iter().map(|&r| s.t_s[r as usize]).collect()),
            f(out_r.phi),
            strs(&RiskLevel::ALL.map(|l| l.as_str().to_owned()), &out_r.level),
            f(out_r.speed_kmh),
            f(out_r.weighted_distance),
            f(out_r.weight),
            f(out_r.tau_s),
            f(out_r.p_s),
            i64s(out_r.n_users),
            Arc::new(Int64Array::from_value(version, n_r)),
            run_keys(&uids),
            source_tracks(&uids),
        ],
    )?;
    Ok((interactions, risk, stats, samples, encounters, tally))
}

/// The instants of `s`: row indices grouped by (site, millisecond), instants in
/// (site, millisecond) order and rows inside one in the order of `s`, and each
/// instant's range in that order. A counting sort: the distinct instants are
/// sorted, the rows are only placed.
fn instants(s: &SpeedSamples) -> (Vec<u32>, Vec<(usize, usize)>) {
    // Each row's instant, numbered in first-seen order (one lookup per row).
    let mut number: rustc_hash::FxHashMap<(u32, i64), u32> = Default::default();
    let mut distinct: Vec<((u32, i64), usize)> = Vec::new();
    let instant: Vec<u32> = (0..s.len())
        .map(|i| {
            let key = (s.site[i], kinematics::round_i64(s.t_s[i] * 1000.0));
            let k = *number.entry(key).or_insert_with(|| {
                distinct.push((key, 0));
                distinct.len() as u32 - 1
            });
            distinct[k as usize].1 += 1;
            k
        })
        .collect();
    drop(number);
    // Instants in (site, time) order, and where each one's rows start.
    let mut by_key: Vec<u32> = (0..distinct.len() as u32).collect();
    by_key.sort_unstable_by_key(|&k| distinct[k as usize].0);
    let mut next = vec![0usize; distinct.len()];
    let mut groups = Vec::with_capacity(distinct.len());
    let mut offset = 0;
    for &k in &by_key {
        let n = distinct[k as usize].1;
        next[k as usize] = offset;
        groups.push((offset, offset + n));
        offset += n;
    }
    let mut order = vec![0u32; s.len()];
    for (i, &k) in instant.iter().enumerate() {
        let slot = &mut next[k as usize];
        order[*slot] = i as u32;
        *slot += 1;
    }
    (order, groups)
}

/// What [`derive_interactions_and_risk`] wrote and kept.
pub struct InstantsOutput {
    pub interactions: FileInfo,
    pub risk: FileInfo,
    pub stats: InstantStats,
    /// The interactions the conflicts read (see below).
    pub samples: Vec<InteractionSample>,
    pub encounters: Vec<Encounter>,
    /// The `risk` rows counted per class and level (the `risk_levels` view).
    pub levels: LevelTally,
}

/// Computes `interactions` and `risk` for `s` and writes them to the two paths.
/// `workers` threads compute; the calling thread writes, chunk by chunk in order.
/// Also returns the interactions with a TTC up to `conflicts.ttc_max_s` (what the
/// conflicts read), in `s`'s object numbers and ordered by site, pair and time, and
/// every encounter of the window (all instants, owned or not), merged across chunks
/// and ordered as [`crate::encounters::merge`] leaves them, and the `risk` rows'
/// level counts.
pub fn derive_interactions_and_risk(
    s: &SpeedSamples,
    params: &FormulaParams,
    version: i64,
    interactions_path: &Path,
    risk_path: &Path,
    workers: usize,
) -> Result<InstantsOutput> {
    let c = Constants::new(params, &s.classes)?;
    let (order, groups) = instants(s);
    // Chunks of whole instants, about CHUNK_ROWS rows each.
    let mut chunks: Vec<&[(usize, usize)]> = Vec::new();
    let mut first = 0;
    for (k, g) in groups.iter().enumerate() {
        if g.1 - groups[first].0 >= CHUNK_ROWS || k + 1 == groups.len() {
            chunks.push(&groups[first..=k]);
            first = k + 1;
        }
    }
    // Workers compute a chunk and encode it as one row group of each file; this
    // thread only appends the encoded row groups in order.
    let options = view_file_options();
    let (mut fi, ei) =
        AtomicParquetWriter::create_with(interactions_path, interactions_schema(), &options)?
            .into_row_groups()?;
    let (mut fr, er) =
        AtomicParquetWriter::create_with(risk_path, risk_schema(), &options)?.into_row_groups()?;
    let mut stats = InstantStats::default();
    let workers = workers.max(1);
    type Encoded = (
        EncodedRowGroup,
        EncodedRowGroup,
        InstantStats,
        Vec<InteractionSample>,
        Vec<Encounter>,
        LevelTally,
    );
    let mut samples = Vec::new();
    let mut fragments = Vec::new();
    let mut levels = LevelTally::default();
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = sync_channel::<(usize, Result<Encoded>)>(2 * workers);
        for w in 0..workers {
            let tx = tx.clone();
            let (c, order, chunks, ei, er) = (&c, &order, &chunks, &ei, &er);
            std::thread::Builder::new()
                .name(format!("derive-instants-{w}"))
                .spawn_scoped(scope, move || {
                    // The previous chunk's interactions: room for the next one's.
                    let mut hint = 0;
                    for k in (w..chunks.len()).step_by(workers) {
                        let encoded = chunk(s, c, order, chunks[k], version, &mut hint).and_then(
                            |(bi, br, st, sa, en, lt)| -> Result<Encoded> {
                                Ok((ei.encode(k, &[bi])?, er.encode(k, &[br])?, st, sa, en, lt))
                            },
                        );
                        if tx.send((k, encoded)).is_err() {
                            return; // the writer stopped on an error
                        }
                    }
                })
                .map_err(|e| QueryError::Internal(format!("spawning a derive thread: {e}")))?;
        }
        drop(tx);
        let mut pending = BTreeMap::new();
        let mut next = 0;
        for (k, result) in rx {
            pending.insert(k, result?);
            while let Some((gi, gr, st, sa, en, lt)) = pending.remove(&next) {
                fi.append(gi)?;
                fr.append(gr)?;
                samples.extend(sa);
                fragments.extend(en);
                levels.merge(lt);
                stats.pairs_examined += st.pairs_examined;
                stats.interactions += st.interactions;
                stats.risk_rows += st.risk_rows;
                next += 1;
            }
        }
        Ok(())
    })?;
    // The two files are finished (footer, fsync, rename) at once, so that their
    // writebacks overlap, while the samples are sorted.
    let (interactions, risk, encounters) = std::thread::scope(|scope| {
        let risk = scope.spawn(move || fr.finish());
        let encounters = scope.spawn(|| crate::encounters::merge(fragments, c.encounter_gap_s));
        samples.sort_by(|a, b| {
            (&a.site, a.object_a, a.object_b)
                .cmp(&(&b.site, b.object_a, b.object_b))
                .then(a.t_s.total_cmp(&b.t_s))
        });
        let interactions = fi.finish();
        (
            interactions,
            risk.join().expect("finishing the risk file"),
            encounters.join().expect("merging the encounters"),
        )
    });
    Ok(InstantsOutput {
        interactions: interactions?,
        risk: risk?,
        stats,
        samples,
        encounters,
        levels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constants_take_each_class_own_weights_and_refuse_an_unknown_class() {
        let p = FormulaParams::default();
        let names: Vec<String> = ["vehicle", "pedestrian"].map(String::from).into();
        let c = Constants::new(&p, &names).unwrap();
        assert_eq!(c.weight[0], *p.risk.weight.get(RoadUserClass::Vehicle));
        assert_eq!(c.levels[1], *p.risk.levels.get(RoadUserClass::Pedestrian));
        assert_eq!(c.pedestrian, [false, true]);
        // Before, an unknown class silently took the heavy vehicle's weights.
        let names: Vec<String> = ["vehicle", "tram"].map(String::from).into();
        let e = Constants::new(&p, &names)
            .err()
            .expect("refused")
            .to_string();
        assert!(e.contains("\"tram\""), "{e}");
    }
}
