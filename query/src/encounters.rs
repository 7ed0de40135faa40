//! `encounters`: one row per pair of road users and encounter, the unit planners
//! count and rank.
//!
//! An encounter is a maximal run of a pair's interaction instants (same-instant
//! distance ≤ `interactions.radius_m`) in which consecutive instants are at most
//! `encounters.gap_s` apart: a pair that stays apart for longer and meets again has
//! two encounters. Its row holds the first and last instant, the classes, the
//! closest approach (distance, instant and location: the midpoint of the two users
//! there), the lowest TTC and its instant, the lowest predicted PET, the highest
//! severity index, the highest pyramid level either user reached at one of its
//! instants (the `risk` view's level), and the pair's observed PET (the `pet` view)
//! when its earlier passage lies within `pet.max_s` of the encounter.
//!
//! The per-instant pass ([`crate::risk`]) folds each chunk of instants into
//! [`Encounter`] fragments; [`merge`] joins the fragments of consecutive chunks with
//! the same gap rule, so the rows do not depend on how instants were chunked. Ties
//! keep the earliest instant. An encounter belongs to the day of its first instant.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use crosswatch_schema::RiskLevel;

use crate::Result;
use crate::partition::Owned;
use crate::pet::PetEvent;
use crate::samples::{SpeedSamples, interned_column, with_dictionary_strings};

/// Schema of the `encounters` view as the pass builds it (derivation object numbers;
/// derive turns them into the log's ids and appends `run_key_a`, `run_key_b`).
pub fn encounters_schema() -> SchemaRef {
    let f = |n: &str, t: DataType| Field::new(n, t, true);
    Arc::new(Schema::new(vec![
        f("site", DataType::Utf8),
        f("object_a", DataType::Int64),
        f("object_b", DataType::Int64),
        f("class_a", DataType::Utf8),
        f("class_b", DataType::Utf8),
        f("first_t_s", DataType::Float64),
        f("last_t_s", DataType::Float64),
        f("duration_s", DataType::Float64),
        f("instants", DataType::Int64),
        f("min_distance_m", DataType::Float64),
        f("min_distance_t_s", DataType::Float64),
        f("x_m", DataType::Float64),
        f("y_m", DataType::Float64),
        f("min_ttc_s", DataType::Float64),
        f("min_ttc_t_s", DataType::Float64),
        f("min_pet_pred_s", DataType::Float64),
        f("pet_s", DataType::Float64),
        f("pet_t_s", DataType::Float64),
        f("max_severity", DataType::Float64),
        f("level", DataType::Utf8),
        f("formula_version", DataType::Int64),
    ]))
}

/// One encounter, or a fragment of one (the instants of one chunk), in the
/// derivation's object numbers and interned site and classes.
#[derive(Debug, Clone, PartialEq)]
pub struct Encounter {
    pub site: u32,
    pub object_a: i64,
    pub object_b: i64,
    pub class_a: u32,
    pub class_b: u32,
    pub first_t_s: f64,
    pub first_ms: i64,
    pub last_t_s: f64,
    pub last_ms: i64,
    /// Distinct instants (milliseconds) of the pair within the radius.
    pub instants: i64,
    pub min_distance_m: f64,
    pub min_distance_t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    /// (TTC, its instant), the lowest.
    pub min_ttc: Option<(f64, f64)>,
    pub min_pet_pred_s: Option<f64>,
    pub max_severity: Option<f64>,
    /// [`RiskLevel::rank`] of the highest level of either user.
    pub level: Option<u32>,
    /// (observed PET, its earlier passage), attached by [`attach_observed_pet`].
    pub pet: Option<(f64, f64)>,
}

/// One pair-instant within the radius, as the per-instant pass sees it.
pub struct PairInstant {
    pub site: u32,
    pub object_a: i64,
    pub object_b: i64,
    pub class_a: u32,
    pub class_b: u32,
    pub t_s: f64,
    pub ms: i64,
    pub distance_m: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub ttc_s: Option<f64>,
    pub pet_pred_s: Option<f64>,
    pub severity: Option<f64>,
}

fn min_opt(new: Option<f64>, old: Option<f64>) -> Option<f64> {
    match (new, old) {
        (Some(n), Some(o)) => Some(if n < o { n } else { o }),
        (n, o) => n.or(o),
    }
}

fn max_opt<T: PartialOrd + Copy>(new: Option<T>, old: Option<T>) -> Option<T> {
    match (new, old) {
        (Some(n), Some(o)) => Some(if n > o { n } else { o }),
        (n, o) => n.or(o),
    }
}

impl Encounter {
    fn start(p: &PairInstant) -> Self {
        Encounter {
            site: p.site,
            object_a: p.object_a,
            object_b: p.object_b,
            class_a: p.class_a,
            class_b: p.class_b,
            first_t_s: p.t_s,
            first_ms: p.ms,
            last_t_s: p.t_s,
            last_ms: p.ms,
            instants: 1,
            min_distance_m: p.distance_m,
            min_distance_t_s: p.t_s,
            x_m: p.x_m,
            y_m: p.y_m,
            min_ttc: p.ttc_s.map(|t| (t, p.t_s)),
            min_pet_pred_s: p.pet_pred_s,
            max_severity: p.severity,
            level: None,
            pet: None,
        }
    }

    /// Adds a later (or same-instant) pair-instant of the same pair: the fragment of
    /// one pair-instant, appended.
    fn add(&mut self, p: &PairInstant) {
        self.absorb(&Encounter::start(p));
    }

    /// Appends `later`, the next fragment of the same encounter (or a pair-instant at
    /// its last instant, which adds no instant and keeps the instant's first time).
    fn absorb(&mut self, later: &Encounter) {
        self.instants += later.instants - i64::from(later.first_ms == self.last_ms);
        if later.last_ms != self.last_ms {
            self.last_ms = later.last_ms;
            self.last_t_s = later.last_t_s;
        }
        if later.min_distance_m < self.min_distance_m {
            self.min_distance_m = later.min_distance_m;
            self.min_distance_t_s = later.min_distance_t_s;
            self.x_m = later.x_m;
            self.y_m = later.y_m;
        }
        if let Some((t, at)) = later.min_ttc
            && self.min_ttc.is_none_or(|(m, _)| t < m)
        {
            self.min_ttc = Some((t, at));
        }
        self.min_pet_pred_s = min_opt(later.min_pet_pred_s, self.min_pet_pred_s);
        self.max_severity = max_opt(later.max_severity, self.max_severity);
        self.level = max_opt(later.level, self.level);
    }

    fn key(&self) -> (u32, i64, i64) {
        (self.site, self.object_a, self.object_b)
    }
}

/// The encounter fragments of one chunk of instants, in time order.
pub struct Fragments {
    gap_ms: i64,
    open: rustc_hash::FxHashMap<(u32, i64, i64), usize>,
    pub encounters: Vec<Encounter>,
}

impl Fragments {
    pub fn new(gap_s: f64) -> Self {
        Fragments {
            gap_ms: crate::kinematics::round_i64(gap_s * 1000.0),
            open: Default::default(),
            encounters: Vec::new(),
        }
    }

    /// Folds one pair-instant in (instants arrive in time order); returns the index
    /// of its encounter, for [`Fragments::raise_level`].
    pub fn add(&mut self, p: &PairInstant) -> usize {
        let key = (p.site, p.object_a, p.object_b);
        if let Some(&k) = self.open.get(&key) {
            let e = &mut self.encounters[k];
            if p.ms - e.last_ms <= self.gap_ms {
                e.add(p);
                return k;
            }
        }
        self.encounters.push(Encounter::start(p));
        let k = self.encounters.len() - 1;
        self.open.insert(key, k);
        k
    }

    /// Raises encounter `k`'s level to at least `rank`.
    pub fn raise_level(&mut self, k: usize, rank: Option<u32>) {
        let e = &mut self.encounters[k];
        e.level = max_opt(rank, e.level);
    }
}

/// Joins the fragments of all chunks into whole encounters, ordered by site, pair
/// and first instant.
pub fn merge(mut fragments: Vec<Encounter>, gap_s: f64) -> Vec<Encounter> {
    let gap_ms = crate::kinematics::round_i64(gap_s * 1000.0);
    fragments.sort_by(|a, b| a.key().cmp(&b.key()).then(a.first_ms.cmp(&b.first_ms)));
    let mut out: Vec<Encounter> = Vec::with_capacity(fragments.len());
    for f in fragments {
        if let Some(last) = out.last_mut()
            && last.key() == f.key()
            && f.first_ms - last.last_ms <= gap_ms
        {
            last.absorb(&f);
        } else {
            out.push(f);
        }
    }
    out
}

/// Attaches each pair's observed PET event to the pair's encounter nearest in time
/// to its earlier passage, when that is within `max_s` of the encounter (the
/// earliest such encounter on a tie). `encounters` are ordered as [`merge`] leaves
/// them; `sites` interns the events' site names.
pub fn attach_observed_pet(
    encounters: &mut [Encounter],
    events: &[PetEvent],
    sites: &[String],
    max_s: f64,
) {
    for e in events {
        let Ok(site) = sites.binary_search(&e.site) else {
            continue;
        };
        let (a, b) = (e.object_a.min(e.object_b), e.object_a.max(e.object_b));
        let key = (site as u32, a, b);
        let from = encounters.partition_point(|x| x.key() < key);
        let to = encounters.partition_point(|x| x.key() <= key);
        let t = e.t_a_s.min(e.t_b_s);
        let mut best: Option<(f64, usize)> = None;
        for (k, x) in encounters.iter().enumerate().take(to).skip(from) {
            let gap = if t < x.first_t_s {
                x.first_t_s - t
            } else if t > x.last_t_s {
                t - x.last_t_s
            } else {
                0.0
            };
            if gap <= max_s && best.is_none_or(|(g, _)| gap < g) {
                best = Some((gap, k));
            }
        }
        if let Some((_, k)) = best {
            encounters[k].pet = Some((e.pet_s, t));
        }
    }
}

/// The encounters whose first instant `owned` holds, as a batch of
/// [`encounters_schema`] (derivation object numbers).
pub fn encounters_batch(
    encounters: &[Encounter],
    s: &SpeedSamples,
    owned: &Owned,
    version: i64,
) -> Result<RecordBatch> {
    let rows: Vec<&Encounter> = encounters
        .iter()
        .filter(|e| owned.contains_s(e.first_t_s))
        .collect();
    let f = |g: &dyn Fn(&Encounter) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|e| g(e))))
    };
    let nf = |g: &dyn Fn(&Encounter) -> Option<f64>| -> ArrayRef {
        Arc::new(rows.iter().map(|e| g(e)).collect::<Float64Array>())
    };
    let i = |g: &dyn Fn(&Encounter) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(|e| g(e))))
    };
    let u = |g: &dyn Fn(&Encounter) -> u32| -> Vec<u32> { rows.iter().map(|e| g(e)).collect() };
    let level_names = RiskLevel::ALL.map(|l| l.as_str().to_owned());
    let levels: arrow::array::StringArray = rows
        .iter()
        .map(|e| e.level.map(|r| level_names[r as usize].as_str()))
        .collect();
    Ok(RecordBatch::try_new(
        with_dictionary_strings(&encounters_schema()),
        vec![
            interned_column(&s.sites, &u(&|e| e.site)),
            i(&|e| e.object_a),
            i(&|e| e.object_b),
            interned_column(&s.classes, &u(&|e| e.class_a)),
            interned_column(&s.classes, &u(&|e| e.class_b)),
            f(&|e| e.first_t_s),
            f(&|e| e.last_t_s),
            f(&|e| e.last_t_s - e.first_t_s),
            i(&|e| e.instants),
            f(&|e| e.min_distance_m),
            f(&|e| e.min_distance_t_s),
            f(&|e| e.x_m),
            f(&|e| e.y_m),
            nf(&|e| e.min_ttc.map(|m| m.0)),
            nf(&|e| e.min_ttc.map(|m| m.1)),
            nf(&|e| e.min_pet_pred_s),
            nf(&|e| e.pet.map(|p| p.0)),
            nf(&|e| e.pet.map(|p| p.1)),
            nf(&|e| e.max_severity),
            with_level_dictionary(levels)?,
            Arc::new(Int64Array::from_value(version, rows.len())),
        ],
    )?)
}

/// The level column in the dictionary encoding the schema's strings use.
fn with_level_dictionary(levels: arrow::array::StringArray) -> Result<ArrayRef> {
    let target = with_dictionary_strings(&encounters_schema())
        .field_with_name("level")?
        .data_type()
        .clone();
    Ok(arrow::compute::cast(&levels, &target)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pi(ms: i64, d: f64, ttc: Option<f64>) -> PairInstant {
        PairInstant {
            site: 0,
            object_a: 1,
            object_b: 2,
            class_a: 0,
            class_b: 1,
            t_s: ms as f64 / 1000.0,
            ms,
            distance_m: d,
            x_m: d,
            y_m: 0.0,
            ttc_s: ttc,
            pet_pred_s: None,
            severity: None,
        }
    }

    /// The same pair-instants folded in one chunk or split across chunks at every
    /// point give the same encounters.
    #[test]
    fn chunking_does_not_change_the_encounters() {
        let ms = [0, 100, 200, 300, 1300, 1400, 5000, 5100, 5100, 5200];
        let d = [9.0, 7.0, 5.0, 6.0, 4.0, 8.0, 3.0, 2.0, 2.0, 6.0];
        let ttc = [
            None,
            Some(3.0),
            Some(2.0),
            None,
            Some(2.0),
            None,
            None,
            Some(1.0),
            Some(0.5),
            None,
        ];
        let all: Vec<PairInstant> = (0..ms.len()).map(|k| pi(ms[k], d[k], ttc[k])).collect();
        let whole = {
            let mut f = Fragments::new(1.0);
            for p in &all {
                f.add(p);
            }
            merge(f.encounters, 1.0)
        };
        // gap ≤ 1 s joins 300 → 1300; 1400 → 5000 is a new encounter.
        assert_eq!(whole.len(), 2);
        assert_eq!(
            (whole[0].first_ms, whole[0].last_ms, whole[0].instants),
            (0, 1400, 6)
        );
        assert_eq!(whole[0].min_distance_m, 4.0);
        assert_eq!(whole[0].min_distance_t_s, 1.3);
        assert_eq!(
            whole[0].min_ttc,
            Some((2.0, 0.2)),
            "a tie keeps the earlier instant"
        );
        assert_eq!(
            (whole[1].first_ms, whole[1].last_ms, whole[1].instants),
            (5000, 5200, 3)
        );
        assert_eq!(whole[1].min_ttc, Some((0.5, 5.1)));
        for cut in 1..all.len() {
            // Chunks are whole instants: never cut inside 5100.
            if ms[cut] == ms[cut - 1] {
                continue;
            }
            let mut fragments = Vec::new();
            for part in [&all[..cut], &all[cut..]] {
                let mut f = Fragments::new(1.0);
                for p in part {
                    f.add(p);
                }
                fragments.extend(f.encounters);
            }
            assert_eq!(merge(fragments, 1.0), whole, "cut at {cut}");
        }
    }
}
