//! Partitioned derivation: which (site, UTC day) partitions a derivation has, what
//! each must read so that its rows equal a whole-store derivation's, which rows it
//! owns, and when it is stale.
//!
//! **Ownership.** Every derived row belongs to exactly one UTC day:
//! - a per-sample or per-instant row (`speeds`, `interactions`, `risk`) to the day of
//!   its instant, the millisecond round(t_s · 1000);
//! - an event spanning instants to the day it began: a PET encroachment to the day
//!   of the earlier passage, a movement to its entry, a conflict to its instant, a
//!   count-line crossing to its instant;
//! - an interval aggregate (`counts`, `tmc`, `line_counts`, `conflict_counts`,
//!   `zone_conflict_counts`) to the day of the interval's start (an interval that
//!   does not divide the day runs past midnight and still belongs to its start);
//! - a per-day aggregate (`occupancy_grid`, `tmc_peaks`, `movement_pair_risk`) is
//!   computed over the day's own rows and events and carries a `date` column. A
//!   peak window starts on its day and may end in the next.
//!
//! **What a partition reads.** Day D's window is [D − m, D + 1 day + m), with the
//! margin m of [`margin_s`]; the task reads every position in the smallest time
//! range holding that window and the *whole* trajectory of every road user present
//! in it ([`read_window`], from the `track_days` index). So each user whose rows,
//! events or pairs a day owns is there whole, with every user it meets within m:
//! speeds, PET, interactions, conflicts, movements and peaks are those of a
//! whole-store derivation (the test `partitioned_equals_whole_store` checks every
//! view, every column). Users read only partly are never owned nor paired with
//! an owned row.
//!
//! **Staleness.** A partition's fingerprint hashes the formula set, the site, the
//! day, the window read and the list of segment files (path, size) of the days it
//! read; a partition whose manifest carries the current fingerprint is up to date
//! and is not touched.

use std::collections::{BTreeMap, BTreeSet};

use crosswatch_schema::{FormulaParams, layout};
use crosswatch_store::{ManifestFile, Store};
use sha2::{Digest, Sha256};

use crate::kinematics::round_i64;
use crate::{QueryError, Result};

/// Milliseconds in a UTC day.
pub const DAY_MS: i64 = 86_400_000;

/// Seconds in a UTC day.
pub const DAY_S: f64 = 86_400.0;

/// The instants a partition owns: milliseconds [from_ms, to_ms).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Owned {
    pub from_ms: i64,
    pub to_ms: i64,
}

impl Owned {
    /// The UTC day `day` (days since 1970-01-01).
    pub fn day(day: i64) -> Owned {
        Owned {
            from_ms: day * DAY_MS,
            to_ms: (day + 1) * DAY_MS,
        }
    }

    /// Every instant.
    pub fn everything() -> Owned {
        Owned {
            from_ms: i64::MIN,
            to_ms: i64::MAX,
        }
    }

    /// Whether the instant `t_s` (Unix seconds) is owned: its millisecond is.
    pub fn contains_s(&self, t_s: f64) -> bool {
        let ms = round_i64(t_s * 1000.0);
        ms >= self.from_ms && ms < self.to_ms
    }
}

/// The margin (seconds) a day's window reaches into its neighbours: the longest
/// look-back or look-ahead of any formula in the set — the speed window, PET's
/// maximum gap, the counting interval (which may run past midnight), and with site
/// views the peak hour — plus one second.
pub fn margin_s(params: &FormulaParams, site_views: bool) -> f64 {
    let mut m = params
        .speed
        .window_s
        .max(params.pet.max_s)
        .max(params.counts.interval_s)
        .max(params.conflicts.pet_max_s);
    if site_views {
        m = m.max(3600.0);
    }
    m + 1.0
}

/// A segment file of the dataset, with the manifest that names it.
#[derive(Debug, Clone)]
pub struct InputFile {
    pub table: String,
    pub file: ManifestFile,
    pub manifest: String,
}

/// The dataset's segment files (those readers read: each once, one writer per
/// run) by site and day, read once per derivation.
#[derive(Debug, Clone, Default)]
pub struct DatasetIndex {
    /// (site, day) → files.
    pub files: BTreeMap<(String, i64), Vec<InputFile>>,
    /// Run keys of per-camera runs some fused run combines.
    pub fused_camera_runs: Vec<String>,
}

impl DatasetIndex {
    pub fn load(store: &Store) -> Result<DatasetIndex> {
        let dataset = store.dataset();
        // One listing of the manifests for every table: on S3 one set of GETs, and
        // every table sees the same manifests even while writers publish.
        let manifests = dataset.manifests()?;
        let mut named: BTreeMap<String, String> = BTreeMap::new();
        for (name, manifest) in &manifests {
            for f in &manifest.files {
                named.entry(f.path.clone()).or_insert_with(|| name.clone());
            }
        }
        let mut files: BTreeMap<(String, i64), Vec<InputFile>> = BTreeMap::new();
        for table in layout::SEALED_TABLES {
            for f in crosswatch_store::dataset::listed_segments_of(&manifests, table) {
                let day = layout::parse_date_days(&f.date).ok_or_else(|| {
                    QueryError::Request(format!(
                        "{}: date={} is not a UTC date (YYYY-MM-DD)",
                        dataset.display(&f.path),
                        f.date
                    ))
                })?;
                let manifest = named.get(&f.path).cloned().unwrap_or_default();
                files
                    .entry((f.site.clone(), day))
                    .or_default()
                    .push(InputFile {
                        table: table.to_owned(),
                        file: f,
                        manifest,
                    });
            }
        }
        for list in files.values_mut() {
            list.sort_by(|a, b| a.file.path.cmp(&b.file.path));
        }
        Ok(DatasetIndex {
            files,
            fused_camera_runs: store.fused_camera_runs()?,
        })
    }

    /// Every (site, day) with segments.
    pub fn partitions(&self) -> Vec<(String, i64)> {
        self.files.keys().cloned().collect()
    }

    /// The days of `site` with segments.
    pub fn days(&self, site: &str) -> BTreeSet<i64> {
        self.files
            .keys()
            .filter(|(s, _)| s == site)
            .map(|(_, d)| *d)
            .collect()
    }

    /// The files of `site` on `days`.
    pub fn files_of<'a>(&'a self, site: &str, days: &BTreeSet<i64>) -> Vec<&'a InputFile> {
        days.iter()
            .filter_map(|&d| self.files.get(&(site.to_owned(), d)))
            .flatten()
            .collect()
    }
}

/// One road user's extent on the ground truth of time: its first and last sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extent {
    pub first_t_s: f64,
    pub last_t_s: f64,
}

/// What one partition reads.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadWindow {
    /// Positions with from_s ≤ t_s ≤ to_s are read.
    pub from_s: f64,
    pub to_s: f64,
    /// The days of the dataset those times fall on (that have segments).
    pub days: BTreeSet<i64>,
}

/// Day `day`'s read window: [day − m, day + 1 + m) grown to hold the whole extent
/// of every road user present in it (`extents`: each user's over the whole store),
/// limited to the days that have segments (`days`).
pub fn read_window(
    day: i64,
    margin_s: f64,
    extents: &[Extent],
    days: &BTreeSet<i64>,
) -> ReadWindow {
    let lo = day as f64 * DAY_S - margin_s;
    let hi = (day + 1) as f64 * DAY_S + margin_s;
    let (mut from_s, mut to_s) = (lo, hi);
    for e in extents {
        if e.first_t_s < hi && e.last_t_s >= lo {
            from_s = from_s.min(e.first_t_s);
            to_s = to_s.max(e.last_t_s);
        }
    }
    let first = (from_s / DAY_S).floor() as i64;
    let last = (to_s / DAY_S).floor() as i64;
    ReadWindow {
        from_s,
        to_s,
        days: days.range(first..=last).copied().collect(),
    }
}

/// Per (run key, day): the first and last instant of the run's road users on that
/// day (from `track_days`).
pub type RunDays = BTreeMap<(String, i64), Extent>;

/// The files a partition reads: those of `site` on the window's days whose run has
/// a road user on that day within the window (`run_days`; a file of a run the
/// index does not know is read). A run added or re-projected elsewhere changes
/// none of them, so it leaves the partition up to date.
pub fn window_files<'a>(
    index: &'a DatasetIndex,
    site: &str,
    window: &ReadWindow,
    run_days: &RunDays,
) -> Vec<&'a InputFile> {
    window
        .days
        .iter()
        .filter_map(|&d| index.files.get(&(site.to_owned(), d)).map(|f| (d, f)))
        .flat_map(|(d, files)| files.iter().map(move |f| (d, f)))
        .filter(|(d, f)| match run_days.get(&(f.file.run_key.clone(), *d)) {
            Some(e) => e.first_t_s <= window.to_s && e.last_t_s >= window.from_s,
            None => true,
        })
        .map(|(_, f)| f)
        .collect()
}

/// The fingerprint of a partition: the formula set (None: `track_days`), the site,
/// the day, the window and the files read.
pub fn fingerprint(
    params_sha256: Option<&str>,
    site: &str,
    day: i64,
    window: &ReadWindow,
    files: &[&InputFile],
) -> String {
    let mut h = Sha256::new();
    h.update(b"crosswatch derived partition 1\n");
    h.update(params_sha256.unwrap_or("track_days").as_bytes());
    h.update(format!("\n{site}\n{day}\n{:?} {:?}\n", window.from_s, window.to_s).as_bytes());
    for f in files {
        h.update(format!("{} {}\n", f.file.path, f.file.bytes).as_bytes());
    }
    hex::encode(h.finalize())
}

/// The dataset manifests that name `files`, each once, in name order.
pub fn manifests_of(files: &[&InputFile]) -> Vec<String> {
    files
        .iter()
        .map(|f| f.manifest.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_holds_every_user_present_in_it_whole() {
        let days: BTreeSet<i64> = (0..5).collect();
        // A user present at the window's start, tracked since the day before.
        let long = Extent {
            first_t_s: 0.5 * DAY_S,
            last_t_s: 2.0 * DAY_S + 10.0,
        };
        // A user only on day 3: not in day 2's window.
        let later = Extent {
            first_t_s: 3.5 * DAY_S,
            last_t_s: 4.5 * DAY_S,
        };
        let w = read_window(2, 60.0, &[long, later], &days);
        assert_eq!(w.from_s, 0.5 * DAY_S);
        assert_eq!(w.to_s, 3.0 * DAY_S + 60.0);
        assert_eq!(w.days, [0, 1, 2, 3].into_iter().collect());
        // Without it, the window is the day and its margins.
        let w = read_window(2, 60.0, &[later], &days);
        assert_eq!((w.from_s, w.to_s), (2.0 * DAY_S - 60.0, 3.0 * DAY_S + 60.0));
        assert_eq!(w.days, [1, 2, 3].into_iter().collect());
    }

    #[test]
    fn an_instant_belongs_to_the_day_of_its_millisecond() {
        let day = Owned::day(1);
        assert!(day.contains_s(DAY_S));
        assert!(!day.contains_s(DAY_S - 0.001));
        assert!(day.contains_s(DAY_S - 0.0004)); // rounds to the day's first ms
        assert!(!day.contains_s(2.0 * DAY_S - 0.0004));
        assert!(Owned::everything().contains_s(-1e12));
    }

    #[test]
    fn the_margin_covers_the_longest_formula_reach() {
        let p = FormulaParams::default();
        let m = margin_s(&p, false);
        assert!(m > p.pet.max_s && m > p.speed.window_s && m > p.counts.interval_s);
        assert!(margin_s(&p, true) > 3600.0);
    }
}
