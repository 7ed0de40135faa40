//! Manifests of derived partitions: the commit point of one (formula version, site,
//! date) partition of the derived views, and of one day's `track_days` index.
//!
//! A partition task writes every view file of its partition durably, then this
//! manifest (temp file, fsync, rename, fsync of the folder). Readers read only the
//! files a manifest names, so a task killed at any point leaves the partition as it
//! was (the previous manifest, or none). The manifest is a plain file: partition
//! tasks need no write access to the log, so they run as independent processes
//! (`crosswatch derive --site S --date D`, one per task of a cluster job).

use std::path::{Path, PathBuf};

use crosswatch_schema::layout;
use serde::{Deserialize, Serialize};

use crate::{Result, StoreError, write_file_durably};

/// The newest manifest format this build writes and reads.
pub const DERIVED_MANIFEST_FORMAT: u32 = 1;

/// One file a derived partition holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DerivedFile {
    pub view: String,
    /// Relative to the store folder.
    pub path: String,
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// One derived partition, as its manifest records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DerivedPartition {
    pub format: u32,
    /// None for the formula-independent `track_days` index.
    pub formula_version: Option<i64>,
    /// sha256 of the formula set's canonical JSON (None for `track_days`).
    pub params_sha256: Option<String>,
    pub site: String,
    pub date: String,
    /// The times the task read, Unix seconds: the day, its margin and every
    /// trajectory present in the margin, whole ([`crate`] users: `query::partition`).
    pub read_from_s: f64,
    pub read_to_s: f64,
    /// The `date=` partitions of the dataset it read.
    pub read_dates: Vec<String>,
    /// The dataset manifests that name the files it read.
    pub input_manifests: Vec<String>,
    /// Fingerprint of everything the partition's content depends on (formula set,
    /// site, date, the window read, the segment files read): the same fingerprint
    /// means the same files.
    pub inputs_sha256: String,
    /// Positions read.
    pub input_rows: u64,
    pub files: Vec<DerivedFile>,
    /// The crosswatch version that derived it.
    pub software_version: String,
}

impl DerivedPartition {
    /// Where this partition's manifest lives, relative to the store.
    pub fn manifest_path(&self) -> String {
        match self.formula_version {
            Some(v) => layout::derived_partition_manifest_path(v, &self.site, &self.date),
            None => layout::track_days_manifest_path(&self.site, &self.date),
        }
    }
}

/// Publishes `partition` in the store folder `dir`: writes its manifest durably
/// (the partition's commit point). Every file it names must already be durable.
pub fn publish_derived_partition(dir: &Path, partition: &DerivedPartition) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(partition)
        .map_err(|e| StoreError::Internal(format!("derived manifest JSON: {e}")))?;
    bytes.push(b'\n');
    crate::failpoint::hit("derived.publish")?;
    let path = dir.join(partition.manifest_path());
    if let Some(folder) = path.parent() {
        std::fs::create_dir_all(folder).map_err(|source| StoreError::Io {
            path: folder.to_owned(),
            source,
        })?;
    }
    write_file_durably(&path, &bytes)
}

/// Reads one partition manifest (None: there is none).
pub fn read_derived_partition(dir: &Path, relative: &str) -> Result<Option<DerivedPartition>> {
    let path = dir.join(relative);
    match std::fs::read(&path) {
        Ok(bytes) => parse(&path, &bytes).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(StoreError::Io { path, source }),
    }
}

fn parse(path: &Path, bytes: &[u8]) -> Result<DerivedPartition> {
    let p: DerivedPartition = serde_json::from_slice(bytes).map_err(|e| StoreError::Dataset {
        url: path.display().to_string(),
        reason: format!("not a crosswatch derived-partition manifest: {e}"),
    })?;
    if p.format > DERIVED_MANIFEST_FORMAT {
        return Err(StoreError::Dataset {
            url: path.display().to_string(),
            reason: format!(
                "manifest format {} is newer than this crosswatch knows ({DERIVED_MANIFEST_FORMAT}); upgrade crosswatch",
                p.format
            ),
        });
    }
    Ok(p)
}

/// Entries of a folder, none when it does not exist.
fn entries(folder: &Path) -> Result<Vec<PathBuf>> {
    match std::fs::read_dir(folder) {
        Ok(rd) => {
            let mut out = Vec::new();
            for e in rd {
                let e = e.map_err(|source| StoreError::Io {
                    path: folder.to_owned(),
                    source,
                })?;
                out.push(e.path());
            }
            out.sort();
            Ok(out)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(source) => Err(StoreError::Io {
            path: folder.to_owned(),
            source,
        }),
    }
}

/// Every published derived partition of the store folder `dir` (formula versions
/// and `track_days`), in path order. Temp files of unfinished writes are skipped; a
/// manifest that cannot be parsed is an error naming it.
pub fn derived_partitions(dir: &Path) -> Result<Vec<DerivedPartition>> {
    let mut out = Vec::new();
    for group in entries(&dir.join(layout::DERIVED_MANIFEST_DIR))? {
        for site in entries(&group)? {
            for file in entries(&site)? {
                let name = file
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                if name.starts_with('.') || !name.ends_with(".json") {
                    continue;
                }
                let bytes = std::fs::read(&file).map_err(|source| StoreError::Io {
                    path: file.clone(),
                    source,
                })?;
                out.push(parse(&file, &bytes)?);
            }
        }
    }
    Ok(out)
}
