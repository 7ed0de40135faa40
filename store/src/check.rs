//! Integrity check and repair: the SQLite log's own check; every file the log lists
//! and every file any manifest of the dataset names, against the file (present,
//! size, sha256); rows sealed twice; batches whose manifest is not written; files
//! of this store that nothing names (strays of a crashed seal).

use std::collections::{BTreeMap, HashSet};

use crosswatch_schema::layout;

use crate::parquet_file::hash_file;
use crate::{Result, Store};

/// One thing wrong with a store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The file concerned, relative to the store folder or the dataset (or the log).
    pub path: String,
    pub what: String,
}

/// What `check` looked at.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CheckReport {
    pub segments: u64,
    pub derived_files: u64,
    /// Manifests of the dataset (every writer's).
    pub manifests: u64,
    pub problems: Vec<Problem>,
    /// This store's files in the dataset that no manifest and no log row names: left
    /// by a seal that crashed before its commit. Invisible to readers; the next seal
    /// or `repair` removes them. Not a problem.
    pub strays: Vec<String>,
}

/// What `repair` did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RepairReport {
    /// Manifests of sealed batches written (a crash came between commit and manifest).
    pub manifests_written: usize,
    /// This store's stray files removed.
    pub strays_removed: usize,
    /// Manifests removed because every file they name is missing and every one of
    /// their rows is in files that other manifests name (left by crosswatch before
    /// 0.1's seal order: a manifest written before a commit that never happened).
    pub superseded_manifests_removed: Vec<String>,
}

impl Store {
    /// Finishes what a crash left half done on the way to readers: writes the
    /// manifests of sealed batches that have none. Every command's way of opening a
    /// store calls it; it does nothing when nothing is pending.
    pub fn recover(&mut self) -> Result<usize> {
        if self.pending_manifests()?.is_empty() {
            return Ok(0);
        }
        let _lock = self.seal_lock()?;
        self.publish_pending()
    }

    /// Verifies the log, every listed Parquet file and the dataset's manifests.
    /// Problems are reported, not fixed (see [`Store::repair`]).
    pub fn check(&self) -> Result<CheckReport> {
        let mut report = CheckReport::default();
        let log = self.log_path().display().to_string();
        let verdicts: Vec<String> = self
            .conn_ref()
            .prepare("PRAGMA integrity_check")
            .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| self.sql_err(e))?;
        if verdicts != ["ok"] {
            for v in verdicts {
                report.problems.push(Problem {
                    path: log.clone(),
                    what: v,
                });
            }
        }
        let url = self.dataset().url().to_string();
        for (_, dataset_url, path, _) in self.pending_manifests()? {
            report.problems.push(Problem {
                path,
                what: if dataset_url == url {
                    "a sealed batch whose manifest is not written yet (run `crosswatch repair`)"
                        .into()
                } else {
                    format!(
                        "a batch sealed into {dataset_url} whose manifest is not written there yet \
                         (open the store with --dataset-url {dataset_url} to finish it)"
                    )
                },
            });
        }

        // Dataset files: path → (bytes, sha256) as listed by the log or a manifest.
        let mut expected: BTreeMap<String, (u64, String)> = BTreeMap::new();
        let mut expect = |report: &mut CheckReport, path: String, bytes: u64, sha: String| {
            match expected.get(&path) {
                Some((b, s)) if *b == bytes && *s == sha => {}
                Some((b, s)) => report.problems.push(Problem {
                    what: format!(
                        "named twice with different content ({b} bytes sha256 {s}, and {bytes} bytes sha256 {sha})"
                    ),
                    path,
                }),
                None => {
                    expected.insert(path, (bytes, sha));
                }
            }
        };
        for table in layout::SEALED_TABLES {
            for s in self.segments(table)? {
                report.segments += 1;
                expect(&mut report, s.path, s.bytes, s.sha256);
            }
        }
        let manifests = self.dataset().manifests()?;
        report.manifests = manifests.len() as u64;
        // (table, writer, run key) → (first, last, path) of each named file.
        type Spans = Vec<(i64, i64, String)>;
        let mut ranges: BTreeMap<(String, String, String), Spans> = BTreeMap::new();
        for (_, manifest) in &manifests {
            let writer = manifest.writer.clone().unwrap_or_default();
            for f in &manifest.files {
                expect(&mut report, f.path.clone(), f.bytes, f.sha256.clone());
                let slot = ranges
                    .entry((manifest.table.clone(), writer.clone(), f.run_key.clone()))
                    .or_default();
                // Files of one batch share its row range (one per partition).
                if !slot
                    .iter()
                    .any(|(a, b, p)| *a == f.first_row_id && *b == f.last_row_id && *p == f.path)
                {
                    slot.push((f.first_row_id, f.last_row_id, f.path.clone()));
                }
            }
        }
        for ((table, _, _), mut spans) in ranges {
            spans.sort();
            for pair in spans.windows(2) {
                let ((a0, a1, pa), (b0, b1, pb)) = (&pair[0], &pair[1]);
                // Two batches of one writer and run overlap; files of one batch in
                // different partitions share a range and are told apart by path.
                if b0 <= a1 && !(a0 == b0 && a1 == b1) {
                    report.problems.push(Problem {
                        path: pb.clone(),
                        what: format!(
                            "{table} rows {b0}..={b1} overlap rows {a0}..={a1} of {pa}: rows sealed twice"
                        ),
                    });
                }
            }
        }
        let mut files: Vec<(String, u64, String, bool)> = expected
            .into_iter()
            .map(|(path, (bytes, sha))| (path, bytes, sha, true))
            .collect();
        // Derived files: those the published partitions name (the `derivations`
        // table lists the files of derivations before partitioning, also kept).
        for d in self.derivations()? {
            report.derived_files += 1;
            files.push((d.path, d.bytes, d.sha256, false));
        }
        for p in crate::derived::derived_partitions(self.dir())? {
            for f in p.files {
                report.derived_files += 1;
                files.push((f.path, f.bytes, f.sha256, false));
            }
        }
        for (path, bytes, sha256, in_dataset) in files {
            let actual = if in_dataset {
                match self.dataset().size_of(&path)? {
                    None => None,
                    Some(n) if n != bytes => Some((n, String::new())),
                    Some(n) => {
                        use sha2::Digest;
                        let content = self.dataset().read(&path)?;
                        Some((n, hex::encode(sha2::Sha256::digest(&content))))
                    }
                }
            } else {
                let full = self.dir().join(&path);
                if full.is_file() {
                    Some(hash_file(&full)?)
                } else {
                    None
                }
            };
            let Some((actual_bytes, actual_sha)) = actual else {
                report.problems.push(Problem {
                    path,
                    what: "listed in the manifest but missing".into(),
                });
                continue;
            };
            if actual_bytes != bytes {
                report.problems.push(Problem {
                    path,
                    what: format!(
                        "{actual_bytes} bytes, the manifest says {bytes} (truncated or replaced)"
                    ),
                });
            } else if actual_sha != sha256 {
                report.problems.push(Problem {
                    path,
                    what: "content differs from the manifest's sha256".into(),
                });
            }
        }
        report.strays = self.own_strays(&manifests)?;
        Ok(report)
    }

    /// Makes the store whole again after crashes: writes pending manifests, removes
    /// this store's stray files, and removes manifests an old crosswatch left naming
    /// only missing files whose rows other files hold. Never removes a row.
    pub fn repair(&mut self) -> Result<RepairReport> {
        let _lock = self.seal_lock()?;
        let mut report = RepairReport {
            manifests_written: self.publish_pending()?,
            ..RepairReport::default()
        };
        let manifests = self.dataset().manifests()?;
        for path in self.own_strays(&manifests)? {
            self.dataset().delete(&path)?;
            report.strays_removed += 1;
        }
        // Superseded manifests (crosswatch before the log-first seal order).
        let present = |path: &str| -> Result<bool> { Ok(self.dataset().size_of(path)?.is_some()) };
        let mut gone: Vec<&str> = Vec::new();
        for (name, manifest) in &manifests {
            if manifest.files.is_empty() {
                continue;
            }
            let mut all_missing = true;
            for f in &manifest.files {
                if present(&f.path)? {
                    all_missing = false;
                    break;
                }
            }
            if !all_missing {
                continue;
            }
            let mut covered = true;
            for f in &manifest.files {
                let mut hit = false;
                for (other_name, other) in &manifests {
                    if other_name == name || other.table != manifest.table {
                        continue;
                    }
                    for g in &other.files {
                        if g.run_key == f.run_key
                            && g.site == f.site
                            && g.date == f.date
                            && g.camera == f.camera
                            && g.first_row_id <= f.first_row_id
                            && g.last_row_id >= f.last_row_id
                            && present(&g.path)?
                        {
                            hit = true;
                        }
                    }
                }
                covered &= hit;
            }
            if covered {
                gone.push(name);
            }
        }
        for name in gone {
            self.dataset().delete(name)?;
            report.superseded_manifests_removed.push(name.to_owned());
        }
        Ok(report)
    }

    /// This store's files in the dataset that neither the log nor a manifest names.
    fn own_strays(&self, manifests: &[(String, crate::DatasetManifest)]) -> Result<Vec<String>> {
        let tag = layout::writer_tag(self.store_id());
        let mut named: HashSet<String> = manifests
            .iter()
            .flat_map(|(_, m)| m.files.iter().map(|f| f.path.clone()))
            .collect();
        for table in layout::SEALED_TABLES {
            named.extend(self.segments(table)?.into_iter().map(|s| s.path));
        }
        Ok(self
            .dataset()
            .table_files()?
            .into_iter()
            .filter(|p| {
                let name = p.rsplit('/').next().unwrap_or(p);
                name.contains(&tag) && !named.contains(p)
            })
            .collect())
    }
}
