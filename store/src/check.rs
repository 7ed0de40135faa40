//! Integrity check: the SQLite log's own check, and every manifest entry against the
//! file on disk (present, size, sha256).

use crate::parquet_file::hash_file;
use crate::{Result, Store};

/// One thing wrong with a store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The file concerned, relative to the store folder (or the log itself).
    pub path: String,
    pub what: String,
}

/// What `check` looked at.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CheckReport {
    pub segments: u64,
    pub derived_files: u64,
    pub problems: Vec<Problem>,
}

impl Store {
    /// Verifies the log and every listed Parquet file. Problems are reported, not fixed.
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
        // (path, bytes, sha256, in the dataset rather than the store folder)
        let mut files: Vec<(String, u64, String, bool)> = Vec::new();
        for table in crosswatch_schema::layout::SEALED_TABLES {
            for s in self.segments(table)? {
                report.segments += 1;
                files.push((s.path, s.bytes, s.sha256, true));
            }
        }
        for d in self.derivations()? {
            report.derived_files += 1;
            files.push((d.path, d.bytes, d.sha256, false));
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
        Ok(report)
    }
}
