//! The samples every pass reads: the speeds of one formula version, column-wise, as
//! [`crate::speeds::compute_speeds`] makes them, and how the passes write columns of
//! them (interned strings, run keys) into derived files. The passes (`speeds`, `risk`,
//! `pet`, `grid`, `counts`) import this module and none imports another pass.

use std::sync::Arc;

use arrow::array::{ArrayRef, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use crosswatch_store::FileOptions;

use crate::pet::Trajectory;

/// The speeds of one formula version, column-wise, as [`crate::speeds::compute_speeds`]
/// makes them. Strings are interned in name order: `site[i]` indexes `sites`,
/// `class[i]` indexes `classes`, and index order is name order. Rows are sorted by
/// (site, object, time), objects numbered in (site, log object id, run key) order.
///
/// `object_id` is the derivation's own object number, unique across writers: object
/// ids in the log are numbered by each writer, so an object is `(run_key, object_id)`
/// in the dataset. `objects[uid]` gives the log's id, run and source track id back;
/// the files written carry the log's ids (and the run key and source track id).
#[derive(Debug, Default, Clone)]
pub struct SpeedSamples {
    pub sites: Vec<String>,
    pub classes: Vec<String>,
    /// Interned run keys.
    pub runs: Vec<String>,
    /// Interned source track ids (the ids the sources gave their tracks).
    pub source_tracks: Vec<String>,
    /// Per derivation object number: who it is in the log.
    pub objects: Vec<LogObject>,
    pub site: Vec<u32>,
    pub class: Vec<u32>,
    pub object_id: Vec<i64>,
    pub t_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    /// 0 where unknown (see `has_velocity` / `has_speed`).
    pub vx_mps: Vec<f64>,
    pub vy_mps: Vec<f64>,
    pub speed_mps: Vec<f64>,
    pub has_velocity: Vec<bool>,
    pub has_speed: Vec<bool>,
    /// The rows whose instant the partition being derived owns
    /// ([`crate::partition::Owned`]): only they are written, and only owned
    /// instants, intervals and events become rows. All true outside a partition.
    pub owned: Vec<bool>,
}

/// A derivation object as the log knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LogObject {
    /// The log's object id (numbered by each writer).
    pub object_id: i64,
    /// Index into [`SpeedSamples::runs`].
    pub run: u32,
    /// Index into [`SpeedSamples::source_tracks`], or [`NO_SOURCE_TRACK`].
    pub source_track: u32,
}

/// [`LogObject::source_track`] of an object whose positions carry no source track id
/// (segments sealed before it was recorded).
pub const NO_SOURCE_TRACK: u32 = u32::MAX;

impl SpeedSamples {
    /// The log's object id of derivation object `uid`.
    pub fn log_object_id(&self, uid: i64) -> i64 {
        self.objects[uid as usize].object_id
    }

    /// Owns only the rows whose instant `owned` holds.
    pub fn restrict_to(&mut self, owned: &crate::partition::Owned) {
        self.owned = self.t_s.iter().map(|&t| owned.contains_s(t)).collect();
    }

    /// Whether every row is owned.
    pub fn owns_every_row(&self) -> bool {
        self.owned.iter().all(|&o| o)
    }

    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// The positions as trajectories, one per object (in the derivation's object
    /// numbers), in the samples' order: by site, the log's object id, run key and
    /// time, so PET need not sort them again.
    pub fn trajectories(&self) -> Vec<Trajectory> {
        let mut out: Vec<Trajectory> = Vec::new();
        for i in 0..self.len() {
            let same = out.last().is_some_and(|tr| {
                tr.object_id == self.object_id[i] && tr.site == self.sites[self.site[i] as usize]
            });
            if !same {
                out.push(Trajectory {
                    site: self.sites[self.site[i] as usize].clone(),
                    object_id: self.object_id[i],
                    class: self.classes[self.class[i] as usize].clone(),
                    t_s: Vec::new(),
                    x_m: Vec::new(),
                    y_m: Vec::new(),
                });
            }
            let tr = out.last_mut().expect("pushed above");
            tr.t_s.push(self.t_s[i]);
            tr.x_m.push(self.x_m[i]);
            tr.y_m.push(self.y_m[i]);
        }
        out
    }
}

/// `schema` with its string columns as dictionaries of `Int32` keys: the batches a
/// pass hands to the encoder (the file keeps `schema`, see
/// [`crosswatch_store::RowGroupEncoder::encode`]).
pub fn with_dictionary_strings(schema: &SchemaRef) -> SchemaRef {
    let fields: Vec<Field> = schema
        .fields()
        .iter()
        .map(|f| match f.data_type() {
            DataType::Utf8 => f.as_ref().clone().with_data_type(DataType::Dictionary(
                Box::new(DataType::Int32),
                Box::new(DataType::Utf8),
            )),
            _ => f.as_ref().clone(),
        })
        .collect();
    Arc::new(Schema::new_with_metadata(fields, schema.metadata().clone()))
}

/// `names[idx[i]]` as a dictionary of the interned names: the encoder takes it for a
/// file's string column and interns each name once, not every row's copy.
pub fn interned_column(names: &[String], idx: &[u32]) -> ArrayRef {
    let keys = arrow::array::Int32Array::from_iter_values(idx.iter().map(|&k| k as i32));
    let values: ArrayRef = Arc::new(StringArray::from_iter_values(names.iter()));
    Arc::new(
        arrow::array::DictionaryArray::<arrow::datatypes::Int32Type>::try_new(keys, values)
            .expect("interned indices are in range"),
    )
}

/// Run keys in derived files: dictionary-encoded (a file has few runs and each key
/// is 64 characters); engines read them as strings.
pub fn run_key_type() -> DataType {
    DataType::Dictionary(Box::new(DataType::Int32), Box::new(DataType::Utf8))
}

/// The run keys of derivation objects `uids`, as a [`run_key_type`] column.
pub fn run_key_column(s: &SpeedSamples, uids: &[i64]) -> ArrayRef {
    let keys = arrow::array::Int32Array::from_iter_values(
        uids.iter().map(|&u| s.objects[u as usize].run as i32),
    );
    let values: ArrayRef = Arc::new(StringArray::from_iter_values(s.runs.iter()));
    Arc::new(
        arrow::array::DictionaryArray::<arrow::datatypes::Int32Type>::try_new(keys, values)
            .expect("every object's run is interned"),
    )
}

/// The source track ids of derivation objects `uids` (NULL where unknown), as a
/// [`run_key_type`] column: a file has few distinct ones per object.
pub fn source_track_column(s: &SpeedSamples, uids: &[i64]) -> ArrayRef {
    let keys: arrow::array::Int32Array = uids
        .iter()
        .map(|&u| match s.objects[u as usize].source_track {
            NO_SOURCE_TRACK => None,
            k => Some(k as i32),
        })
        .collect();
    let values: ArrayRef = Arc::new(StringArray::from_iter_values(s.source_tracks.iter()));
    Arc::new(
        arrow::array::DictionaryArray::<arrow::datatypes::Int32Type>::try_new(keys, values)
            .expect("every object's source track is interned"),
    )
}

/// How derived views' files are written: snappy (a view is re-derivable, so it is
/// written for speed, see [`FileOptions`]), and no statistics on the run keys
/// (64-character ids no one prunes a view by range of) and source track ids nor on the class and level
/// columns: in the per-row views (rows in time or object order) every page holds
/// all classes, so their minimum and maximum prune nothing, and a filter on them is
/// applied to the values read either way.
pub fn view_file_options() -> FileOptions {
    FileOptions::view(&[
        "run_key",
        "run_key_a",
        "run_key_b",
        "source_track_id",
        "source_track_id_a",
        "source_track_id_b",
        "class",
        "class_a",
        "class_b",
        "level",
    ])
}
