//! Immutable Parquet files written atomically: a temporary file in the target
//! folder, fsync, rename, fsync of the folder. A reader never sees a partial file,
//! and a file is recorded in a manifest only after `finish` returns.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

use crate::{Result, StoreError};

/// What a finished file is: recorded in the manifest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileInfo {
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// Writes one Parquet file (zstd) atomically.
pub struct AtomicParquetWriter {
    final_path: PathBuf,
    tmp_path: PathBuf,
    writer: ArrowWriter<HashingFile>,
    rows: u64,
}

impl AtomicParquetWriter {
    pub fn create(final_path: &Path, schema: SchemaRef) -> Result<Self> {
        let dir = final_path.parent().ok_or_else(|| {
            StoreError::Internal(format!("{} has no parent folder", final_path.display()))
        })?;
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let file_name = final_path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp_path = dir.join(format!(".{file_name}.{}.tmp", std::process::id()));
        let file = File::create(&tmp_path).map_err(|source| StoreError::Io {
            path: tmp_path.clone(),
            source,
        })?;
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(
                ZstdLevel::try_new(3)
                    .map_err(|e| StoreError::Internal(format!("zstd level: {e}")))?,
            ))
            .set_max_row_group_row_count(Some(1 << 20))
            .build();
        let writer = ArrowWriter::try_new(HashingFile::new(file), schema, Some(props)).map_err(
            |source| StoreError::Parquet {
                path: tmp_path.clone(),
                source,
            },
        )?;
        Ok(AtomicParquetWriter {
            final_path: final_path.to_owned(),
            tmp_path,
            writer,
            rows: 0,
        })
    }

    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        self.rows += batch.num_rows() as u64;
        self.writer
            .write(batch)
            .map_err(|source| StoreError::Parquet {
                path: self.tmp_path.clone(),
                source,
            })
    }

    /// Flushes, fsyncs and renames into place. Returns the file's size and hash.
    pub fn finish(self) -> Result<FileInfo> {
        let AtomicParquetWriter {
            final_path,
            tmp_path,
            writer,
            rows,
        } = self;
        let hashing = writer.into_inner().map_err(|source| StoreError::Parquet {
            path: tmp_path.clone(),
            source,
        })?;
        let io = |source| StoreError::Io {
            path: tmp_path.clone(),
            source,
        };
        let (file, bytes, sha256) = hashing.finish();
        file.sync_all().map_err(io)?;
        drop(file);
        std::fs::rename(&tmp_path, &final_path).map_err(io)?;
        if let Some(dir) = final_path.parent() {
            sync_dir(dir)?;
        }
        Ok(FileInfo {
            rows,
            bytes,
            sha256,
        })
    }
}

/// fsync of a folder, so that a rename in it is durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|source| StoreError::Io {
            path: dir.to_owned(),
            source,
        })
}

/// sha256 and size of a file on disk (for integrity checks).
pub fn hash_file(path: &Path) -> Result<(u64, String)> {
    use sha2::{Digest, Sha256};
    let io = |source| StoreError::Io {
        path: path.to_owned(),
        source,
    };
    let mut file = File::open(path).map_err(io)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut bytes = 0u64;
    loop {
        let n = file.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        bytes += n as u64;
        hasher.update(&buf[..n]);
    }
    Ok((bytes, hex::encode(hasher.finalize())))
}

/// A file that hashes what is written through it.
struct HashingFile {
    file: File,
    hasher: sha2::Sha256,
    bytes: u64,
}

impl HashingFile {
    fn new(file: File) -> Self {
        use sha2::Digest;
        HashingFile {
            file,
            hasher: sha2::Sha256::new(),
            bytes: 0,
        }
    }

    fn finish(self) -> (File, u64, String) {
        use sha2::Digest;
        (self.file, self.bytes, hex::encode(self.hasher.finalize()))
    }
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        use sha2::Digest;
        let n = self.file.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}
