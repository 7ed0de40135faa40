//! The single source of truth that ingest and query share: road-user classes,
//! typed events, formula parameters, the store's on-disk layout and the Arrow
//! schemas of its Parquet files. No video, no ML, no SQL here.

pub mod class;
pub mod error;
pub mod events;
pub mod formula;
pub mod job_file;
pub mod layout;
pub mod object;
pub mod risk_level;

pub use class::RoadUserClass;
pub use error::{Result, SchemaError};
pub use events::{
    DetectionEvent, DetectionStage, FrameEvent, GroundSample, ImportedTrack, NewRun, PixelBox,
    PointSource, RunKind, StreamGapEvent, TrackPointEvent, VideoBatch, WorldPointEvent,
};
pub use formula::FormulaParams;
pub use object::ObjectKey;
pub use risk_level::RiskLevel;

/// The crate version recorded in every run.
pub const SOFTWARE_VERSION: &str = concat!("crosswatch ", env!("CARGO_PKG_VERSION"));

/// Lower-case hex sha256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    hex::encode(Sha256::digest(bytes))
}
