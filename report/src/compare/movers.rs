//! The pairs whose lowest TTC or PET moved between two formula versions, in one
//! streamed pass over both versions' rows.
//!
//! A pair is (site, run_key_a, object_a, run_key_b, object_b). Each row goes to the
//! list of its (site, run_key_a, run_key_b) and version, read once per batch from the
//! columns' dictionaries. Derive writes a partition's rows in pair order, so a list
//! is mostly already sorted by (object_a, object_b) (when not, from a run spanning
//! midnight or a file read in parts, a stable sort merges its sorted stretches), and
//! the two versions' lists of a run pair are merged in one walk. Grouping every pair
//! in a hash table by its five columns (two of them 64-character run keys) cost most
//! of the formula versions page on a month of a busy site; appending and merging
//! sorted lists touches memory in order.

use std::cmp::Ordering;

use arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use arrow::compute::cast;
use arrow::datatypes::{DataType, Float64Type, Int32Type, Int64Type};
use futures::StreamExt;
use rustc_hash::FxHashMap;

use crosswatch_query::Session;

use crate::{Result, data};

/// A pair's identity: (site, run_key_a, object_a, run_key_b, object_b).
pub(super) type PairKey = (String, String, i64, String, i64);

/// A pair whose value differs between the versions.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Moved {
    pub key: PairKey,
    /// The pair's lowest value in each version (None: no value there).
    pub from: Option<f64>,
    pub to: Option<f64>,
}

/// What [`pass`] finds.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Ranked {
    pub changed: u64,
    pub appeared: u64,
    pub disappeared: u64,
    /// At most `limit`, in [`order`].
    pub top: Vec<Moved>,
}

/// A pair's lowest value in each version.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Lowest {
    from: Option<f64>,
    to: Option<f64>,
}

/// The lower of a slot and a value, in the engine's order of floats (total order, as
/// SQL `min` over Float64).
fn lower(slot: &mut Option<f64>, v: f64) {
    match slot {
        Some(s) if s.total_cmp(&v) != Ordering::Greater => {}
        _ => *slot = Some(v),
    }
}

/// Whether two values differ as SQL's `IS DISTINCT FROM` compares Float64.
fn distinct(a: Option<f64>, b: Option<f64>) -> bool {
    match (a, b) {
        (Some(a), Some(b)) => a.total_cmp(&b) != Ordering::Equal,
        (a, b) => a.is_some() != b.is_some(),
    }
}

/// Streams `SELECT site, run_key_a, object_a, run_key_b, object_b, metric` over the
/// rows of versions a and b that `rows` selects (`FROM … WHERE …`), and ranks the
/// pairs whose lowest value differs: gained or lost first (lowest value first), then
/// the largest |change|; ties by objects, then site and run keys.
pub(super) async fn pass(
    session: &Session,
    metric: &str,
    rows: &str,
    a: i64,
    b: i64,
    limit: usize,
) -> Result<Ranked> {
    let q = format!(
        "SELECT site, run_key_a, object_a, run_key_b, object_b, \
                formula_version = {a} AS is_from, formula_version = {b} AS is_to, \
                CAST({metric} AS DOUBLE) AS value {rows}"
    );
    let mut stream = crosswatch_query::stream_sql(&session.ctx, &q).await?;
    let mut groups = Groups::default();
    while let Some(batch) = stream.next().await {
        let batch = batch.map_err(crosswatch_query::QueryError::from)?;
        groups.add(&batch)?;
    }
    Ok(groups.rank(limit))
}

/// The rows so far: per (site, run_key_a, run_key_b), a list per version.
#[derive(Default)]
struct Groups {
    runs: Vec<(String, String, String)>,
    run_index: FxHashMap<(String, String, String), usize>,
    /// Per run pair: the earlier version's rows and the later's.
    lists: Vec<[List; 2]>,
}

/// One version's (object_a, object_b, value) rows of a run pair, in arrival order.
#[derive(Default)]
struct List {
    rows: Vec<(i64, i64, f64)>,
    /// Whether some row came after a row of a greater (object_a, object_b).
    unsorted: bool,
}

impl List {
    fn push(&mut self, row: (i64, i64, f64)) {
        if let Some(last) = self.rows.last() {
            self.unsorted |= (row.0, row.1) < (last.0, last.1);
        }
        self.rows.push(row);
    }

    /// The rows in (object_a, object_b) order.
    fn sorted(mut self) -> Vec<(i64, i64, f64)> {
        if self.unsorted {
            // Stable: merges the sorted stretches.
            self.rows.sort_by_key(|r| (r.0, r.1));
        }
        self.rows
    }
}

/// Each pair of two lists sorted by objects, with its lowest value in each (None: no
/// row in that list), in object order.
fn merged(
    from: &[(i64, i64, f64)],
    to: &[(i64, i64, f64)],
    mut each: impl FnMut((i64, i64), Lowest),
) {
    let (mut i, mut j) = (0, 0);
    // The lowest value of the stretch of rows of `key` starting at `k`, and its end.
    let stretch = |rows: &[(i64, i64, f64)], mut k: usize, key: (i64, i64)| {
        let mut lowest = None;
        while k < rows.len() && (rows[k].0, rows[k].1) == key {
            lower(&mut lowest, rows[k].2);
            k += 1;
        }
        (lowest, k)
    };
    while i < from.len() || j < to.len() {
        let key = match (from.get(i), to.get(j)) {
            (Some(f), Some(t)) => (f.0, f.1).min((t.0, t.1)),
            (Some(f), None) => (f.0, f.1),
            (None, Some(t)) => (t.0, t.1),
            (None, None) => break,
        };
        let (from_lowest, next_i) = stretch(from, i, key);
        let (to_lowest, next_j) = stretch(to, j, key);
        (i, j) = (next_i, next_j);
        each(
            key,
            Lowest {
                from: from_lowest,
                to: to_lowest,
            },
        );
    }
}

/// A string column's rows as small integers (-1: null) and the strings they stand
/// for: a dictionary's own keys, or equal values numbered as they come.
struct StringKeys {
    keys: Vec<i32>,
    names: arrow::array::StringArray,
}

impl StringKeys {
    fn of(column: &ArrayRef) -> Result<StringKeys> {
        let dictionary = DataType::Dictionary(Box::new(DataType::Int32), Box::new(DataType::Utf8));
        if column.data_type() == &dictionary {
            let d = column.as_dictionary::<Int32Type>();
            let keys = d.keys();
            let keys = match keys.nulls() {
                None => keys.values().to_vec(),
                Some(nulls) => (0..keys.len())
                    .map(|i| if nulls.is_valid(i) { keys.value(i) } else { -1 })
                    .collect(),
            };
            return Ok(StringKeys {
                keys,
                names: d.values().as_string::<i32>().clone(),
            });
        }
        let plain = cast(column, &DataType::Utf8)?;
        let plain = plain.as_string::<i32>();
        let mut names: Vec<&str> = Vec::new();
        let mut index: FxHashMap<&str, i32> = FxHashMap::default();
        let mut keys = Vec::with_capacity(plain.len());
        for i in 0..plain.len() {
            if plain.is_null(i) {
                keys.push(-1);
                continue;
            }
            let s = plain.value(i);
            // Neighbours are mostly equal (one site, one run).
            if let Some(&k) = keys.last()
                && k >= 0
                && names[k as usize] == s
            {
                keys.push(k);
                continue;
            }
            let k = *index.entry(s).or_insert_with(|| {
                names.push(s);
                names.len() as i32 - 1
            });
            keys.push(k);
        }
        Ok(StringKeys {
            keys,
            names: arrow::array::StringArray::from(names),
        })
    }

    fn name(&self, key: i32) -> String {
        if key < 0 {
            String::new()
        } else {
            self.names.value(key as usize).to_owned()
        }
    }
}

impl Groups {
    fn add(&mut self, batch: &RecordBatch) -> Result<()> {
        let (site, run_a, run_b) = (
            StringKeys::of(data::named(batch, "site")?)?,
            StringKeys::of(data::named(batch, "run_key_a")?)?,
            StringKeys::of(data::named(batch, "run_key_b")?)?,
        );
        let (object_a, object_b) = (
            data::column(batch, "object_a", &DataType::Int64)?,
            data::column(batch, "object_b", &DataType::Int64)?,
        );
        let (object_a, object_b) = (
            object_a.as_primitive::<Int64Type>(),
            object_b.as_primitive::<Int64Type>(),
        );
        // Null (no version) as false.
        let version = |name: &str| -> Result<arrow::array::BooleanArray> {
            let flags = data::column(batch, name, &DataType::Boolean)?;
            let flags = flags.as_boolean();
            Ok(match flags.nulls() {
                None => flags.clone(),
                Some(_) => arrow::compute::prep_null_mask_filter(flags),
            })
        };
        let (is_from, is_to) = (version("is_from")?, version("is_to")?);
        let value = data::column(batch, "value", &DataType::Float64)?;
        let value = value.as_primitive::<Float64Type>();
        // A row without a value counts as no row: SQL's min ignores it.
        let nulls = arrow::buffer::NullBuffer::union(
            arrow::buffer::NullBuffer::union(object_a.nulls(), object_b.nulls()).as_ref(),
            value.nulls(),
        );
        let valid = |i: usize| nulls.as_ref().is_none_or(|n| n.is_valid(i));
        let (object_a, object_b, value) = (object_a.values(), object_b.values(), value.values());
        // String keys → run pair, for this batch (a batch is mostly one run).
        let mut local: FxHashMap<(i32, i32, i32), usize> = FxHashMap::default();
        let mut last: Option<((i32, i32, i32), usize)> = None;
        for i in 0..batch.num_rows() {
            if !valid(i) {
                continue;
            }
            let k = (site.keys[i], run_a.keys[i], run_b.keys[i]);
            let run = match last {
                Some((lk, run)) if lk == k => run,
                _ => {
                    let run = match local.get(&k) {
                        Some(&run) => run,
                        None => {
                            let names = (site.name(k.0), run_a.name(k.1), run_b.name(k.2));
                            let run = self.run(names);
                            local.insert(k, run);
                            run
                        }
                    };
                    last = Some((k, run));
                    run
                }
            };
            let row = (object_a[i], object_b[i], value[i]);
            if is_from.value(i) {
                self.lists[run][0].push(row);
            }
            if is_to.value(i) {
                self.lists[run][1].push(row);
            }
        }
        Ok(())
    }

    fn run(&mut self, names: (String, String, String)) -> usize {
        if let Some(&run) = self.run_index.get(&names) {
            return run;
        }
        let run = self.runs.len();
        self.runs.push(names.clone());
        self.run_index.insert(names, run);
        self.lists.push(Default::default());
        run
    }

    fn rank(self, limit: usize) -> Ranked {
        let Groups { runs, lists, .. } = self;
        let order = |x: &Candidate, y: &Candidate| {
            order((x.lowest.from, x.lowest.to), (y.lowest.from, y.lowest.to))
                .then(x.objects.cmp(&y.objects))
                .then_with(|| runs[x.run].cmp(&runs[y.run]))
        };
        let (mut changed, mut appeared, mut disappeared) = (0, 0, 0);
        let mut top = Top::new(limit);
        for (run, [from, to]) in lists.into_iter().enumerate() {
            merged(&from.sorted(), &to.sorted(), |objects, lowest| {
                if !distinct(lowest.from, lowest.to) {
                    return;
                }
                match (lowest.from, lowest.to) {
                    (None, _) => appeared += 1,
                    (_, None) => disappeared += 1,
                    _ => changed += 1,
                }
                let candidate = Candidate {
                    run,
                    objects,
                    lowest,
                };
                top.offer(candidate, order);
            });
        }
        let top = top
            .into_sorted(order)
            .into_iter()
            .map(|c| {
                let (site, run_a, run_b) = runs[c.run].clone();
                Moved {
                    key: (site, run_a, c.objects.0, run_b, c.objects.1),
                    from: c.lowest.from,
                    to: c.lowest.to,
                }
            })
            .collect();
        Ranked {
            changed,
            appeared,
            disappeared,
            top,
        }
    }
}

/// The first `limit` of a stream of candidates in an order, kept in memory of a few
/// times `limit`: once the buffer fills it is cut to the best `limit`, and anything
/// not better than the last of those is turned away with one comparison.
struct Top {
    limit: usize,
    kept: Vec<Candidate>,
    /// The `limit`-th best so far, once the buffer has been cut.
    bar: Option<Candidate>,
}

impl Top {
    fn new(limit: usize) -> Top {
        Top {
            limit,
            kept: Vec::new(),
            bar: None,
        }
    }

    fn offer(&mut self, c: Candidate, order: impl Fn(&Candidate, &Candidate) -> Ordering) {
        if self.limit == 0
            || self
                .bar
                .is_some_and(|bar| order(&c, &bar) != Ordering::Less)
        {
            return;
        }
        self.kept.push(c);
        if self.kept.len() >= (2 * self.limit).max(1024) {
            self.cut(&order);
        }
    }

    fn cut(&mut self, order: &impl Fn(&Candidate, &Candidate) -> Ordering) {
        if self.kept.len() > self.limit {
            self.kept.select_nth_unstable_by(self.limit - 1, order);
            self.kept.truncate(self.limit);
            self.bar = self.kept.iter().copied().max_by(order);
        }
    }

    fn into_sorted(mut self, order: impl Fn(&Candidate, &Candidate) -> Ordering) -> Vec<Candidate> {
        if self.limit > 0 {
            self.cut(&order);
        }
        self.kept.sort_unstable_by(order);
        self.kept
    }
}

/// A pair that moved, by its run pair's index.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    run: usize,
    objects: (i64, i64),
    lowest: Lowest,
}

/// The movers' order by their values: a pair that gained or lost a value first, the
/// lowest value first; then the largest |change|.
fn order(x: (Option<f64>, Option<f64>), y: (Option<f64>, Option<f64>)) -> Ordering {
    let rank = |(from, to): (Option<f64>, Option<f64>)| match (from, to) {
        (Some(f), Some(t)) => (1, -(t - f).abs()),
        (f, t) => (0, f.or(t).unwrap_or(f64::NAN)),
    };
    let (x, y) = (rank(x), rank(y));
    x.0.cmp(&y.0).then(x.1.total_cmp(&y.1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowest_and_distinct_follow_the_engines_float_order() {
        let mut slot = None;
        for v in [3.0, 1.5, 2.0] {
            lower(&mut slot, v);
        }
        assert_eq!(slot, Some(1.5));
        assert!(distinct(Some(1.0), None));
        assert!(distinct(None, Some(1.0)));
        assert!(!distinct(None, None));
        assert!(!distinct(Some(2.0), Some(2.0)));
        assert!(distinct(Some(2.0), Some(2.5)));
    }

    #[test]
    fn two_lists_merge_by_pair_with_each_ones_lowest_even_when_they_came_unsorted() {
        let mut from = List::default();
        // Two sorted stretches (two days of one run), pair (1, 2) in both.
        for row in [
            (1, 2, 4.0),
            (1, 2, 3.0),
            (5, 6, 1.0),
            (1, 2, 2.5),
            (3, 4, 7.0),
        ] {
            from.push(row);
        }
        assert!(from.unsorted);
        let mut to = List::default();
        for row in [(1, 2, 2.5), (3, 9, 1.0), (5, 6, 0.5)] {
            to.push(row);
        }
        assert!(!to.unsorted);
        let mut got = Vec::new();
        merged(&from.sorted(), &to.sorted(), |k, l| {
            got.push((k, l.from, l.to))
        });
        assert_eq!(
            got,
            [
                ((1, 2), Some(2.5), Some(2.5)),
                ((3, 4), Some(7.0), None),
                ((3, 9), None, Some(1.0)),
                ((5, 6), Some(1.0), Some(0.5)),
            ]
        );
    }

    #[test]
    fn top_keeps_exactly_the_first_of_a_long_stream() {
        // A fixed pseudo-random stream with many equal values.
        let mut x: u64 = 12345;
        let stream: Vec<Candidate> = (0..10_000)
            .map(|k| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let v = ((x >> 33) % 50) as f64 / 10.0;
                let lowest = match k % 3 {
                    0 => Lowest {
                        from: Some(v),
                        to: None,
                    },
                    1 => Lowest {
                        from: Some(1.0),
                        to: Some(v),
                    },
                    _ => Lowest {
                        from: None,
                        to: Some(v + 0.05),
                    },
                };
                Candidate {
                    run: k % 4,
                    objects: (k as i64 % 97, k as i64),
                    lowest,
                }
            })
            .collect();
        let order = |x: &Candidate, y: &Candidate| {
            order((x.lowest.from, x.lowest.to), (y.lowest.from, y.lowest.to))
                .then(x.objects.cmp(&y.objects))
                .then(x.run.cmp(&y.run))
        };
        let mut all = stream.clone();
        all.sort_by(order);
        for limit in [0, 1, 7, 600, 3000, 20_000] {
            let mut top = Top::new(limit);
            for c in &stream {
                top.offer(*c, order);
            }
            let got: Vec<_> = top
                .into_sorted(order)
                .iter()
                .map(|c| (c.run, c.objects))
                .collect();
            let want: Vec<_> = all.iter().take(limit).map(|c| (c.run, c.objects)).collect();
            assert_eq!(got, want, "{limit}");
        }
    }

    #[test]
    fn gained_or_lost_come_first_lowest_first_then_the_largest_change() {
        let mut v = [
            (Some(1.0), Some(1.5)),
            (None, Some(4.0)),
            (Some(1.0), Some(3.0)),
            (Some(0.5), None),
        ];
        v.sort_by(|x, y| order(*x, *y));
        assert_eq!(
            v,
            [
                (Some(0.5), None),
                (None, Some(4.0)),
                (Some(1.0), Some(3.0)),
                (Some(1.0), Some(1.5)),
            ]
        );
    }
}
