//! Immutable Parquet files written atomically: a temporary file in the target
//! folder, fsync, rename, fsync of the folder. A reader never sees a partial file,
//! and a file is recorded in a manifest only after `finish` returns.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};

use crate::{Result, StoreError, failpoint};

/// What a finished file is: recorded in the manifest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileInfo {
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// How a file is compressed and which columns get statistics.
///
/// The record (sealed segments) is kept for ever and read by every derivation: it
/// is compressed with zstd, the smallest of the fast codecs. A derived view is a
/// cache of a formula, re-derivable from the record: it is compressed with snappy,
/// which every Parquet reader knows and which costs next to nothing on floats that
/// zstd can barely shrink (a 10 M-position derivation writes about 1.6 GB of
/// column data; zstd took about 2 CPU-s of it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileOptions {
    pub codec: Codec,
    /// Columns written without min/max statistics: identifiers nobody prunes a
    /// file by, whose per-page minimum and maximum would cost a string comparison
    /// per row.
    pub columns_without_statistics: Vec<String>,
}

/// A file's compression codec.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    /// zstd level 1.
    Zstd,
    Snappy,
}

impl FileOptions {
    /// The record's files: zstd, statistics on every column.
    pub fn record() -> Self {
        FileOptions {
            codec: Codec::Zstd,
            columns_without_statistics: Vec::new(),
        }
    }

    /// A derived view's files: snappy, no statistics on `columns_without_statistics`.
    pub fn view(columns_without_statistics: &[&str]) -> Self {
        FileOptions {
            codec: Codec::Snappy,
            columns_without_statistics: columns_without_statistics
                .iter()
                .map(|c| c.to_string())
                .collect(),
        }
    }
}

/// Writes one Parquet file atomically.
pub struct AtomicParquetWriter {
    final_path: PathBuf,
    tmp_path: PathBuf,
    writer: ArrowWriter<HashingFile>,
    schema: SchemaRef,
    rows: u64,
}

impl AtomicParquetWriter {
    /// A file of the record ([`FileOptions::record`]).
    pub fn create(final_path: &Path, schema: SchemaRef) -> Result<Self> {
        Self::create_with(final_path, schema, &FileOptions::record())
    }

    pub fn create_with(
        final_path: &Path,
        schema: SchemaRef,
        options: &FileOptions,
    ) -> Result<Self> {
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
        remove_stale_temps(dir, &file_name)?;
        let tmp_path = dir.join(format!(".{file_name}.{}.tmp", unique_suffix()));
        failpoint::hit("file.write")?;
        let file = File::create(&tmp_path).map_err(|source| StoreError::Io {
            path: tmp_path.clone(),
            source,
        })?;
        // Dictionary encoding only for strings (site, class, …): hashing every
        // float and id on the way costs more than it saves once zstd runs.
        let compression = match options.codec {
            Codec::Zstd => Compression::ZSTD(
                ZstdLevel::try_new(1)
                    .map_err(|e| StoreError::Internal(format!("zstd level: {e}")))?,
            ),
            Codec::Snappy => Compression::SNAPPY,
        };
        let mut props = WriterProperties::builder()
            .set_compression(compression)
            .set_max_row_group_row_count(Some(1 << 20))
            // Values go to the encoders 8192 at a time instead of 1024: a quarter
            // less time in the column writers' per-batch work (levels, page checks).
            .set_write_batch_size(8192)
            .set_dictionary_enabled(false);
        // Integers (ids, counts, versions) delta-encoded: a constant or sorted column
        // shrinks to a few bits per value before zstd sees it, which costs less than
        // compressing eight plain bytes per row.
        for field in schema.fields() {
            use arrow::datatypes::DataType::*;
            let column = parquet::schema::types::ColumnPath::from(field.name().as_str());
            match field.data_type() {
                Utf8 | LargeUtf8 | Utf8View | Dictionary(..) => {
                    props = props.set_column_dictionary_enabled(column, true);
                }
                Int32 | Int64 => {
                    props = props.set_column_encoding(column, Encoding::DELTA_BINARY_PACKED);
                }
                _ => {}
            }
        }
        for name in &options.columns_without_statistics {
            props = props.set_column_statistics_enabled(
                parquet::schema::types::ColumnPath::from(name.as_str()),
                EnabledStatistics::None,
            );
        }
        let props = props.build();
        let writer = ArrowWriter::try_new(HashingFile::new(file), schema.clone(), Some(props))
            .map_err(|source| StoreError::Parquet {
                path: tmp_path.clone(),
                source,
            })?;
        Ok(AtomicParquetWriter {
            final_path: final_path.to_owned(),
            tmp_path,
            writer,
            schema,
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
            ..
        } = self;
        let hashing = writer.into_inner().map_err(|source| StoreError::Parquet {
            path: tmp_path.clone(),
            source,
        })?;
        finish_file(final_path, tmp_path, hashing, rows)
    }

    /// Turns the writer into a file that takes row groups encoded elsewhere: the
    /// [`RowGroupEncoder`] is `Sync`, so worker threads can encode row groups while
    /// the owner of the [`RowGroupFile`] appends them in order.
    pub fn into_row_groups(self) -> Result<(RowGroupFile, RowGroupEncoder)> {
        let AtomicParquetWriter {
            final_path,
            tmp_path,
            writer,
            schema,
            rows,
        } = self;
        let (file_writer, factory) =
            writer
                .into_serialized_writer()
                .map_err(|source| StoreError::Parquet {
                    path: tmp_path.clone(),
                    source,
                })?;
        Ok((
            RowGroupFile {
                final_path,
                tmp_path: tmp_path.clone(),
                file_writer,
                rows,
            },
            RowGroupEncoder {
                factory,
                schema,
                tmp_path,
            },
        ))
    }

    /// Writes `row_groups` row groups, the k-th made of the batches `row_group(k)`
    /// returns, and finishes the file. Up to `threads` row groups are built and
    /// encoded at once (each on its own thread, column by column); they are appended
    /// in order, so the file does not depend on `threads`. For a file written all
    /// at once from memory, where one thread's encoding would be the bottleneck.
    pub fn write_row_groups_parallel<E>(
        self,
        threads: usize,
        row_groups: usize,
        row_group: impl Fn(usize) -> std::result::Result<Vec<RecordBatch>, E> + Sync,
    ) -> std::result::Result<FileInfo, E>
    where
        E: From<StoreError> + Send,
    {
        use std::collections::BTreeMap;
        use std::sync::mpsc::sync_channel;

        let (mut file, encoder) = self.into_row_groups()?;
        let threads = threads.clamp(1, row_groups.max(1));
        let encode = |k: usize| -> std::result::Result<EncodedRowGroup, E> {
            Ok(encoder.encode(k, &row_group(k)?)?)
        };
        std::thread::scope(|scope| -> std::result::Result<(), E> {
            let (tx, rx) =
                sync_channel::<(usize, std::result::Result<EncodedRowGroup, E>)>(threads);
            for w in 0..threads {
                let (tx, encode) = (tx.clone(), &encode);
                std::thread::Builder::new()
                    .name(format!("parquet-encode-{w}"))
                    .spawn_scoped(scope, move || {
                        for k in (w..row_groups).step_by(threads) {
                            if tx.send((k, encode(k))).is_err() {
                                return; // the writer stopped on an error
                            }
                        }
                    })
                    .map_err(|e| StoreError::Internal(format!("spawning an encoder: {e}")))?;
            }
            drop(tx);
            let mut pending = BTreeMap::new();
            let mut next = 0;
            for (k, encoded) in rx {
                pending.insert(k, encoded?);
                while let Some(group) = pending.remove(&next) {
                    file.append(group)?;
                    next += 1;
                }
            }
            Ok(())
        })?;
        Ok(file.finish()?)
    }
}

/// Encodes row groups of one [`RowGroupFile`], on any thread.
pub struct RowGroupEncoder {
    factory: parquet::arrow::arrow_writer::ArrowRowGroupWriterFactory,
    schema: SchemaRef,
    tmp_path: PathBuf,
}

/// One row group's encoded (compressed) column chunks, ready to append.
pub struct EncodedRowGroup {
    chunks: Vec<parquet::arrow::arrow_writer::ArrowColumnChunk>,
    rows: u64,
}

impl EncodedRowGroup {
    pub fn rows(&self) -> u64 {
        self.rows
    }
}

impl RowGroupEncoder {
    /// Encodes `batches` (of the file's schema; string columns may come as
    /// dictionaries of `Int32` keys) as one row group; `index` is the row group's
    /// position in the file.
    pub fn encode(&self, index: usize, batches: &[RecordBatch]) -> Result<EncodedRowGroup> {
        use parquet::arrow::arrow_writer::compute_leaves;
        let parquet_err = |source| StoreError::Parquet {
            path: self.tmp_path.clone(),
            source,
        };
        let mut writers = self
            .factory
            .create_column_writers(index)
            .map_err(parquet_err)?;
        let mut rows = 0u64;
        for batch in batches {
            let schema = batch.schema();
            if schema.fields().len() != self.schema.fields().len()
                || !schema
                    .fields()
                    .iter()
                    .zip(self.schema.fields())
                    .all(|(b, f)| writes_as(b, f))
            {
                return Err(StoreError::Internal(format!(
                    "{}: a row group's schema differs from the file's",
                    self.tmp_path.display()
                )));
            }
            rows += batch.num_rows() as u64;
            let mut leaves = writers.iter_mut();
            for (field, column) in self.schema.fields().iter().zip(batch.columns()) {
                for leaf in compute_leaves(field, column).map_err(parquet_err)? {
                    let w = leaves.next().ok_or_else(|| {
                        StoreError::Internal("more leaf columns than writers".into())
                    })?;
                    w.write(&leaf).map_err(parquet_err)?;
                }
            }
        }
        let chunks = writers
            .into_iter()
            .map(|w| w.close())
            .collect::<parquet::errors::Result<Vec<_>>>()
            .map_err(parquet_err)?;
        Ok(EncodedRowGroup { chunks, rows })
    }
}

/// Whether a batch's `field` can be written to a file's column `file`: the same
/// field, or a string column given as a dictionary of those strings. Parquet stores
/// both alike (a dictionary page and indices; the file's schema says string), and
/// the writer then interns each distinct string once instead of hashing every row's.
fn writes_as(field: &arrow::datatypes::Field, file: &arrow::datatypes::Field) -> bool {
    use arrow::datatypes::DataType;
    let strings = matches!(
        (field.data_type(), file.data_type()),
        (DataType::Dictionary(key, value), DataType::Utf8)
            if **key == DataType::Int32 && **value == DataType::Utf8
    );
    field == file
        || (strings
            && field.name() == file.name()
            && field.is_nullable() == file.is_nullable()
            && field.metadata() == file.metadata())
}

/// A Parquet file written from row groups encoded by its [`RowGroupEncoder`].
pub struct RowGroupFile {
    final_path: PathBuf,
    tmp_path: PathBuf,
    file_writer: parquet::file::writer::SerializedFileWriter<HashingFile>,
    rows: u64,
}

impl RowGroupFile {
    /// Appends the next row group (in file order). An empty one is skipped.
    pub fn append(&mut self, group: EncodedRowGroup) -> Result<()> {
        if group.rows == 0 {
            return Ok(());
        }
        let parquet_err = |source| StoreError::Parquet {
            path: self.tmp_path.clone(),
            source,
        };
        let mut writer = self.file_writer.next_row_group().map_err(parquet_err)?;
        for chunk in group.chunks {
            chunk
                .append_to_row_group(&mut writer)
                .map_err(parquet_err)?;
        }
        writer.close().map_err(parquet_err)?;
        self.rows += group.rows;
        Ok(())
    }

    /// Writes the footer, fsyncs and renames into place.
    pub fn finish(self) -> Result<FileInfo> {
        let hashing = self
            .file_writer
            .into_inner()
            .map_err(|source| StoreError::Parquet {
                path: self.tmp_path.clone(),
                source,
            })?;
        finish_file(self.final_path, self.tmp_path, hashing, self.rows)
    }
}

/// fsync, rename into place, fsync of the folder.
fn finish_file(
    final_path: PathBuf,
    tmp_path: PathBuf,
    hashing: HashingFile,
    rows: u64,
) -> Result<FileInfo> {
    let io = |source| StoreError::Io {
        path: tmp_path.clone(),
        source,
    };
    let (file, bytes, sha256) = hashing.finish();
    failpoint::hit("file.fsync")?;
    file.sync_all().map_err(io)?;
    drop(file);
    failpoint::hit("file.rename")?;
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

/// Writes `bytes` to `path` the way every durable file of crosswatch is written: a
/// temporary file beside it, fsync, rename into place, fsync of the folder. A reader
/// sees the old file or the whole new one, never a part (pictures, reports).
pub fn write_file_durably(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
        _ => PathBuf::from("."),
    };
    let file_name = path
        .file_name()
        .ok_or_else(|| StoreError::Internal(format!("{} is not a file name", path.display())))?
        .to_string_lossy()
        .into_owned();
    remove_stale_temps(&dir, &file_name)?;
    let tmp_path = dir.join(format!(".{file_name}.{}.tmp", unique_suffix()));
    let io = |p: &Path| {
        let p = p.to_owned();
        move |source| StoreError::Io { path: p, source }
    };
    failpoint::hit("file.write")?;
    let mut file = File::create(&tmp_path).map_err(io(&tmp_path))?;
    file.write_all(bytes).map_err(io(&tmp_path))?;
    failpoint::hit("file.fsync")?;
    file.sync_all().map_err(io(&tmp_path))?;
    drop(file);
    failpoint::hit("file.rename")?;
    std::fs::rename(&tmp_path, path).map_err(io(path))?;
    sync_dir(&dir)
}

/// A suffix no other writer of a temporary file uses at the same time: the process
/// id (two processes) plus a random number (two containers whose processes share an
/// id, writing into one shared folder).
pub fn unique_suffix() -> String {
    use std::hash::{BuildHasher, Hasher};
    let random = std::collections::hash_map::RandomState::new()
        .build_hasher()
        .finish();
    format!("{}-{random:016x}", std::process::id())
}

/// Removes the temporary files `.{file_name}.{pid}-{random}.tmp` in `dir` that a
/// process no longer running left (killed between creating and renaming them).
/// Another live process's temporary file is never touched.
pub fn remove_stale_temps(dir: &Path, file_name: &str) -> Result<()> {
    let prefix = format!(".{file_name}.");
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(source) => {
            return Err(StoreError::Io {
                path: dir.to_owned(),
                source,
            });
        }
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix(&prefix)
            .and_then(|rest| rest.strip_suffix(".tmp"))
            .and_then(|rest| rest.split_once('-'))
            .and_then(|(pid, _)| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        match std::fs::remove_file(entry.path()) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => {
                return Err(StoreError::Io {
                    path: entry.path(),
                    source,
                });
            }
        }
    }
    Ok(())
}

/// fsync of a folder, so that a rename in it is durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    failpoint::hit("dir.fsync")?;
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

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use arrow::array::{Float64Array, StringArray};
    use arrow::datatypes::{DataType, Field, Schema};
    use parquet::file::reader::{FileReader, SerializedFileReader};

    use super::*;

    fn write(path: &Path, options: &FileOptions) -> FileInfo {
        let schema = Arc::new(Schema::new(vec![
            Field::new("run_key", DataType::Utf8, false),
            Field::new("x_m", DataType::Float64, false),
        ]));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(StringArray::from_iter_values(
                    (0..1000).map(|k| format!("{:064x}", k % 7)),
                )),
                Arc::new(Float64Array::from_iter_values(
                    (0..1000).map(|k| k as f64 * 0.5),
                )),
            ],
        )
        .unwrap();
        let mut w = AtomicParquetWriter::create_with(path, schema, options).unwrap();
        w.write(&batch).unwrap();
        w.finish().unwrap()
    }

    /// (codec, has statistics) of each column of the file's first row group.
    fn columns(path: &Path) -> Vec<(Compression, bool)> {
        let reader = SerializedFileReader::new(File::open(path).unwrap()).unwrap();
        let group = reader.metadata().row_group(0);
        group
            .columns()
            .iter()
            .map(|c| (c.compression(), c.statistics().is_some()))
            .collect()
    }

    #[test]
    fn record_files_are_zstd_and_view_files_snappy_without_the_named_statistics() {
        let dir = tempfile::tempdir().unwrap();
        let record = dir.path().join("record.parquet");
        let view = dir.path().join("view.parquet");
        assert_eq!(write(&record, &FileOptions::record()).rows, 1000);
        assert_eq!(write(&view, &FileOptions::view(&["run_key"])).rows, 1000);
        let zstd = Compression::ZSTD(ZstdLevel::try_new(1).unwrap());
        assert_eq!(columns(&record), [(zstd, true), (zstd, true)]);
        assert_eq!(
            columns(&view),
            [(Compression::SNAPPY, false), (Compression::SNAPPY, true)]
        );
    }
}
