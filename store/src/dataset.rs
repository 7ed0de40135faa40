//! The Parquet dataset a store seals into: a local folder or an object store
//! (`file://…`, `s3://bucket/prefix`), laid out as Hive partitions
//! (`table=…/site=…/date=…/camera=…`) with one immutable manifest per sealed batch
//! under `_manifest/` (`docs/dataset.md`).
//!
//! Several independent jobs, each with its own SQLite log, may seal into one dataset
//! at the same time: segment file names carry the run key, manifest names the hash
//! of their content, so no two jobs write the same object. A manifest is written only
//! after every file it names is durable, and readers read only files a manifest names.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use futures::TryStreamExt;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use url::Url;

use crate::parquet_file::{AtomicParquetWriter, FileInfo, sync_dir, unique_suffix};
use crate::{Result, StoreError, failpoint};
use crosswatch_schema::layout;

/// Version of the manifest format written by this crosswatch.
pub const MANIFEST_FORMAT: u32 = 1;

/// Where a dataset lives.
#[derive(Debug, Clone)]
enum Root {
    /// A local folder: files are written with fsync + rename.
    Local(PathBuf),
    /// An object store and the prefix of the dataset inside it.
    Remote {
        store: Arc<dyn ObjectStore>,
        prefix: ObjectPath,
    },
}

/// An open dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    url: Url,
    root: Root,
}

/// One segment file as a manifest names it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ManifestFile {
    /// Relative to the dataset root.
    pub path: String,
    pub site: String,
    pub date: String,
    pub camera: String,
    pub run_key: String,
    /// Rows of the writer's log table the batch covered.
    pub first_row_id: i64,
    pub last_row_id: i64,
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// One sealed batch of one table: the content of a `_manifest/*.json` file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetManifest {
    pub format: u32,
    pub table: String,
    /// The `store_id` of the log that sealed the batch (absent in manifests written
    /// before stores had one): row ids are that log's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub writer: Option<String>,
    pub files: Vec<ManifestFile>,
}

impl DatasetManifest {
    /// The manifest's bytes and its path in the dataset (named by their hash).
    pub fn to_bytes(&self) -> Result<(String, Vec<u8>)> {
        let mut bytes = serde_json::to_vec_pretty(self)
            .map_err(|e| StoreError::Internal(format!("manifest JSON: {e}")))?;
        bytes.push(b'\n');
        let sha = hex::encode(Sha256::digest(&bytes));
        Ok((layout::manifest_path(&self.table, &sha), bytes))
    }
}

/// A segment file being written; [`Dataset::finish_segment`] makes it durable.
pub struct SegmentWriter {
    relative_path: String,
    writer: AtomicParquetWriter,
    /// Remote datasets: the local staging file that is uploaded on finish.
    staged: Option<PathBuf>,
}

impl SegmentWriter {
    pub fn write(&mut self, batch: &arrow::record_batch::RecordBatch) -> Result<()> {
        self.writer.write(batch)
    }

    pub fn relative_path(&self) -> &str {
        &self.relative_path
    }
}

impl Dataset {
    /// Opens a dataset by URL (`file:///abs/path`, `s3://bucket/prefix`) or local path.
    /// `options` configure the object store (`aws_endpoint`, `aws_access_key_id`,
    /// `aws_region`, `aws_allow_http`, … as `object_store` names them).
    pub fn open(location: &str, options: &[(String, String)]) -> Result<Dataset> {
        let bad = |reason: String| StoreError::Dataset {
            url: location.to_owned(),
            reason,
        };
        if !location.contains("://") {
            return Self::local(Path::new(location));
        }
        let url = Url::parse(location).map_err(|e| bad(format!("not a URL: {e}")))?;
        match url.scheme() {
            "file" => {
                let path = url
                    .to_file_path()
                    .map_err(|()| bad("a file:// URL needs an absolute path".into()))?;
                Self::local(&path)
            }
            "s3" => {
                if url.host_str().is_none_or(str::is_empty) {
                    return Err(bad(
                        "an s3:// URL needs a bucket (s3://bucket/prefix)".into()
                    ));
                }
                let (store, prefix) = object_store::parse_url_opts(&url, options.iter().cloned())
                    .map_err(|e| {
                        let e = e.to_string();
                        if e.contains("not enabled") {
                            bad(format!(
                                "this crosswatch is built without an S3 client ({e}); add \"aws\" to object_store's features in Cargo.toml (docs/dataset.md)"
                            ))
                        } else {
                            bad(e)
                        }
                    })?;
                Ok(Dataset {
                    url: trimmed(url),
                    root: Root::Remote {
                        store: Arc::from(store),
                        prefix,
                    },
                })
            }
            other => Err(bad(format!(
                "unsupported scheme {other}:// (use file:// or s3://)"
            ))),
        }
    }

    /// A dataset under `prefix` of an object store that the caller built (any
    /// `object_store` implementation); `url` names it in messages and to DataFusion
    /// (scheme and host: the store's key, e.g. `s3://bucket`).
    pub fn from_object_store(
        store: Arc<dyn ObjectStore>,
        prefix: &str,
        url: &str,
    ) -> Result<Dataset> {
        let url = Url::parse(url).map_err(|e| StoreError::Dataset {
            url: url.to_owned(),
            reason: format!("not a URL: {e}"),
        })?;
        Ok(Dataset {
            url: trimmed(url),
            root: Root::Remote {
                store,
                prefix: ObjectPath::from(prefix),
            },
        })
    }

    /// A dataset in a local folder.
    pub fn local(dir: &Path) -> Result<Dataset> {
        let abs = std::path::absolute(dir).map_err(|source| StoreError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let url = Url::from_directory_path(&abs).map_err(|()| StoreError::Dataset {
            url: abs.display().to_string(),
            reason: "cannot be written as a file:// URL".into(),
        })?;
        Ok(Dataset {
            url: trimmed(url),
            root: Root::Local(abs),
        })
    }

    /// The dataset's URL, without a trailing slash.
    pub fn url(&self) -> &Url {
        &self.url
    }

    /// The local folder, when the dataset is local.
    pub fn local_dir(&self) -> Option<&Path> {
        match &self.root {
            Root::Local(dir) => Some(dir),
            Root::Remote { .. } => None,
        }
    }

    /// The object store holding the dataset, the URL DataFusion registers it under
    /// (`file://` or `s3://bucket`), and the object path of a dataset-relative path.
    pub fn object_store(&self) -> (Arc<dyn ObjectStore>, Url) {
        match &self.root {
            Root::Local(_) => (
                Arc::new(object_store::local::LocalFileSystem::new()),
                Url::parse("file:///").expect("valid URL"),
            ),
            Root::Remote { store, .. } => {
                let base = format!(
                    "{}://{}",
                    self.url.scheme(),
                    self.url.host_str().unwrap_or_default()
                );
                (store.clone(), Url::parse(&base).expect("valid URL"))
            }
        }
    }

    /// The object-store path of `relative` (a path inside the dataset).
    pub fn object_path(&self, relative: &str) -> Result<ObjectPath> {
        match &self.root {
            Root::Local(dir) => ObjectPath::from_absolute_path(dir.join(relative)).map_err(|e| {
                StoreError::Dataset {
                    url: self.url.to_string(),
                    reason: format!("{relative}: {e}"),
                }
            }),
            Root::Remote { prefix, .. } => Ok(join(prefix, relative)),
        }
    }

    /// Where `relative` is, for messages: a local path or a URL.
    pub fn display(&self, relative: &str) -> String {
        match &self.root {
            Root::Local(dir) => dir.join(relative).display().to_string(),
            Root::Remote { .. } => format!("{}/{relative}", self.url),
        }
    }

    /// Starts a segment file. Remote datasets stage it in `staging_dir` first.
    pub fn create_segment(
        &self,
        relative_path: String,
        schema: arrow::datatypes::SchemaRef,
        staging_dir: &Path,
    ) -> Result<SegmentWriter> {
        let (target, staged) = match &self.root {
            Root::Local(dir) => (dir.join(&relative_path), None),
            Root::Remote { .. } => {
                let name = relative_path.replace('/', "_");
                let staged = staging_dir.join(name);
                (staged.clone(), Some(staged))
            }
        };
        Ok(SegmentWriter {
            writer: AtomicParquetWriter::create(&target, schema)?,
            relative_path,
            staged,
        })
    }

    /// Makes a segment durable: fsync + rename locally, an upload to an object store.
    pub fn finish_segment(&self, segment: SegmentWriter) -> Result<FileInfo> {
        let info = segment.writer.finish()?;
        if let (Some(staged), Root::Remote { store, prefix }) = (&segment.staged, &self.root) {
            let bytes = std::fs::read(staged).map_err(|source| StoreError::Io {
                path: staged.clone(),
                source,
            })?;
            let location = join(prefix, &segment.relative_path);
            failpoint::hit("object.put")?;
            self.block_on(store.put(&location, PutPayload::from(bytes)))
                .map_err(|e| self.err(&segment.relative_path, e))?;
            std::fs::remove_file(staged).map_err(|source| StoreError::Io {
                path: staged.clone(),
                source,
            })?;
        }
        Ok(info)
    }

    /// Writes a manifest once every file it names is durable. Writing the same
    /// manifest again (a retried seal) is a no-op.
    pub fn put_manifest(&self, manifest: &DatasetManifest) -> Result<String> {
        let (relative, bytes) = manifest.to_bytes()?;
        self.put_manifest_bytes(&relative, &bytes)?;
        Ok(relative)
    }

    /// Writes a manifest's bytes (from [`DatasetManifest::to_bytes`]) at `relative`.
    pub fn put_manifest_bytes(&self, relative: &str, bytes: &[u8]) -> Result<()> {
        match &self.root {
            Root::Local(dir) => {
                let path = dir.join(relative);
                let folder = path.parent().expect("manifests live in a folder");
                std::fs::create_dir_all(folder).map_err(|source| StoreError::Io {
                    path: folder.to_owned(),
                    source,
                })?;
                let tmp = folder.join(format!(".manifest.{}.tmp", unique_suffix()));
                let io = |source| StoreError::Io {
                    path: tmp.clone(),
                    source,
                };
                {
                    use std::io::Write;
                    failpoint::hit("manifest.write")?;
                    let mut f = std::fs::File::create(&tmp).map_err(io)?;
                    f.write_all(bytes).map_err(io)?;
                    failpoint::hit("manifest.fsync")?;
                    f.sync_all().map_err(io)?;
                }
                failpoint::hit("manifest.rename")?;
                std::fs::rename(&tmp, &path).map_err(io)?;
                sync_dir(folder)?;
            }
            Root::Remote { store, prefix } => {
                failpoint::hit("manifest.put")?;
                let options = PutOptions {
                    mode: PutMode::Create,
                    ..Default::default()
                };
                match self.block_on(store.put_opts(
                    &join(prefix, relative),
                    PutPayload::from(bytes.to_vec()),
                    options,
                )) {
                    Ok(_) => {}
                    // The same content under a name that is its hash: already written.
                    Err(object_store::Error::AlreadyExists { .. }) => {}
                    Err(e) => return Err(self.err(relative, e)),
                }
            }
        }
        Ok(())
    }

    /// Every file under the dataset's `table=…` folders (temporary files included),
    /// relative to the root.
    pub fn table_files(&self) -> Result<Vec<String>> {
        let mut found = Vec::new();
        match &self.root {
            Root::Local(dir) => {
                let mut stack = vec![dir.clone()];
                while let Some(folder) = stack.pop() {
                    let entries = match std::fs::read_dir(&folder) {
                        Ok(e) => e,
                        Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                        Err(source) => {
                            return Err(StoreError::Io {
                                path: folder,
                                source,
                            });
                        }
                    };
                    for entry in entries {
                        let entry = entry.map_err(|source| StoreError::Io {
                            path: folder.clone(),
                            source,
                        })?;
                        let path = entry.path();
                        let relative = path
                            .strip_prefix(dir)
                            .expect("walked under the root")
                            .to_string_lossy()
                            .replace(std::path::MAIN_SEPARATOR, "/");
                        if path.is_dir() {
                            if folder != *dir || relative.starts_with("table=") {
                                stack.push(path);
                            }
                        } else if folder != *dir {
                            found.push(relative);
                        }
                    }
                }
            }
            Root::Remote { store, prefix } => {
                let listed: Vec<object_store::ObjectMeta> = self
                    .block_on(store.list(Some(prefix)).try_collect())
                    .map_err(|e| self.err("", e))?;
                let base = prefix.as_ref().trim_end_matches('/');
                for meta in listed {
                    let location = meta.location.as_ref();
                    let relative = location
                        .strip_prefix(base)
                        .unwrap_or(location)
                        .trim_start_matches('/');
                    if relative.starts_with("table=") {
                        found.push(relative.to_owned());
                    }
                }
            }
        }
        found.sort();
        Ok(found)
    }

    /// Deletes a file of the dataset (a stray segment, a superseded manifest).
    pub fn delete(&self, relative: &str) -> Result<()> {
        match &self.root {
            Root::Local(dir) => {
                let path = dir.join(relative);
                match std::fs::remove_file(&path) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
                    Err(source) => return Err(StoreError::Io { path, source }),
                }
                sync_dir(path.parent().expect("a file in a folder"))
            }
            Root::Remote { store, prefix } => {
                match self.block_on(store.delete(&join(prefix, relative))) {
                    Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
                    Err(e) => Err(self.err(relative, e)),
                }
            }
        }
    }

    /// Every manifest of the dataset, in name order. A manifest that cannot be read
    /// or parsed is an error naming it.
    pub fn manifests(&self) -> Result<Vec<(String, DatasetManifest)>> {
        let mut named: Vec<(String, Vec<u8>)> = Vec::new();
        match &self.root {
            Root::Local(dir) => {
                let folder = dir.join(layout::MANIFEST_DIR);
                let entries = match std::fs::read_dir(&folder) {
                    Ok(e) => e,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
                    Err(source) => {
                        return Err(StoreError::Io {
                            path: folder,
                            source,
                        });
                    }
                };
                for entry in entries {
                    let entry = entry.map_err(|source| StoreError::Io {
                        path: folder.clone(),
                        source,
                    })?;
                    let name = entry.file_name().to_string_lossy().into_owned();
                    if !name.ends_with(".json") || name.starts_with('.') {
                        continue;
                    }
                    let bytes = std::fs::read(entry.path()).map_err(|source| StoreError::Io {
                        path: entry.path(),
                        source,
                    })?;
                    named.push((format!("{}/{name}", layout::MANIFEST_DIR), bytes));
                }
            }
            Root::Remote { store, prefix } => {
                let folder = join(prefix, layout::MANIFEST_DIR);
                let listed: Vec<object_store::ObjectMeta> = self
                    .block_on(store.list(Some(&folder)).try_collect())
                    .map_err(|e| self.err(layout::MANIFEST_DIR, e))?;
                for meta in listed {
                    let Some(name) = meta.location.filename().map(str::to_owned) else {
                        continue;
                    };
                    if !name.ends_with(".json") {
                        continue;
                    }
                    let relative = format!("{}/{name}", layout::MANIFEST_DIR);
                    let bytes = self
                        .block_on(async { store.get(&meta.location).await?.bytes().await })
                        .map_err(|e| self.err(&relative, e))?;
                    named.push((relative, bytes.to_vec()));
                }
            }
        }
        named.sort();
        named
            .into_iter()
            .map(|(relative, bytes)| {
                let manifest: DatasetManifest =
                    serde_json::from_slice(&bytes).map_err(|e| StoreError::Dataset {
                        url: self.display(&relative),
                        reason: format!("not a crosswatch dataset manifest: {e}"),
                    })?;
                if manifest.format > MANIFEST_FORMAT {
                    return Err(StoreError::Dataset {
                        url: self.display(&relative),
                        reason: format!(
                            "manifest format {} is newer than this crosswatch knows ({MANIFEST_FORMAT}); upgrade crosswatch",
                            manifest.format
                        ),
                    });
                }
                Ok((relative, manifest))
            })
            .collect()
    }

    /// The segment files of one table that readers read: those the manifests name,
    /// each once, and of each run (run key) only one writer's — two jobs that ingest
    /// the same input with the same parameters into scratch logs of their own seal
    /// the same run twice, and the run counts once, as appending the same input
    /// twice to one log adds nothing. The writer kept is the one whose files hold
    /// the most rows of the run (the most complete copy; ties: the smaller id).
    pub fn listed_segments(&self, table: &str) -> Result<Vec<ManifestFile>> {
        Ok(listed_segments_of(&self.manifests()?, table))
    }

    /// Size of a listed file (None: missing).
    pub fn size_of(&self, relative: &str) -> Result<Option<u64>> {
        match &self.root {
            Root::Local(dir) => match std::fs::metadata(dir.join(relative)) {
                Ok(m) if m.is_file() => Ok(Some(m.len())),
                Ok(_) => Ok(None),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                Err(source) => Err(StoreError::Io {
                    path: dir.join(relative),
                    source,
                }),
            },
            Root::Remote { store, prefix } => {
                match self.block_on(store.head(&join(prefix, relative))) {
                    Ok(meta) => Ok(Some(meta.size)),
                    Err(object_store::Error::NotFound { .. }) => Ok(None),
                    Err(e) => Err(self.err(relative, e)),
                }
            }
        }
    }

    /// The bytes of a file in the dataset.
    pub fn read(&self, relative: &str) -> Result<Vec<u8>> {
        match &self.root {
            Root::Local(dir) => {
                std::fs::read(dir.join(relative)).map_err(|source| StoreError::Io {
                    path: dir.join(relative),
                    source,
                })
            }
            Root::Remote { store, prefix } => self
                .block_on(async { store.get(&join(prefix, relative)).await?.bytes().await })
                .map(|b| b.to_vec())
                .map_err(|e| self.err(relative, e)),
        }
    }

    fn err(&self, relative: &str, e: object_store::Error) -> StoreError {
        StoreError::Dataset {
            url: self.display(relative),
            reason: e.to_string(),
        }
    }

    /// Runs an object-store future to completion on a runtime of its own, on a
    /// thread of its own, so that it works from synchronous and asynchronous callers.
    fn block_on<F, T>(&self, future: F) -> T
    where
        F: std::future::Future<Output = T> + Send,
        T: Send,
    {
        std::thread::scope(|s| {
            s.spawn(|| {
                tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .expect("a tokio runtime starts")
                    .block_on(future)
            })
            .join()
            .expect("the object-store thread does not panic")
        })
    }
}

/// `prefix/relative` as an object path.
fn join(prefix: &ObjectPath, relative: &str) -> ObjectPath {
    relative
        .split('/')
        .filter(|p| !p.is_empty())
        .fold(prefix.clone(), |p, part| p.join(part))
}

/// A URL without a trailing slash (the dataset root).
fn trimmed(mut url: Url) -> Url {
    let path = url.path().trim_end_matches('/').to_owned();
    url.set_path(if path.is_empty() { "/" } else { &path });
    url
}

/// [`Dataset::listed_segments`] over manifests already read (one listing of the
/// manifests serves every table, and every table sees the same set).
pub fn listed_segments_of(
    manifests: &[(String, DatasetManifest)],
    table: &str,
) -> Vec<ManifestFile> {
    let mut files: Vec<(String, ManifestFile)> = Vec::new();
    let mut seen_paths = std::collections::HashSet::new();
    // run key → writer → rows
    let mut rows: std::collections::BTreeMap<String, std::collections::BTreeMap<String, u64>> =
        Default::default();
    for (_, manifest) in manifests {
        if manifest.table != table {
            continue;
        }
        let writer = manifest.writer.clone().unwrap_or_default();
        for f in &manifest.files {
            if seen_paths.insert(f.path.clone()) {
                *rows
                    .entry(f.run_key.clone())
                    .or_default()
                    .entry(writer.clone())
                    .or_default() += f.rows;
                files.push((writer.clone(), f.clone()));
            }
        }
    }
    let chosen: std::collections::HashMap<String, String> = rows
        .into_iter()
        .map(|(run_key, writers)| {
            let best = writers
                .into_iter()
                .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
                .map(|(w, _)| w)
                .unwrap_or_default();
            (run_key, best)
        })
        .collect();
    files
        .into_iter()
        .filter(|(writer, f)| chosen.get(&f.run_key) == Some(writer))
        .map(|(_, f)| f)
        .collect()
}
