//! Typed events of the append-only log. Field names carry their units.

use serde::{Deserialize, Serialize};

use crate::RoadUserClass;

/// What produced a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunKind {
    ImportTrajectories,
    IngestVideo,
}

impl RunKind {
    pub fn as_str(self) -> &'static str {
        match self {
            RunKind::ImportTrajectories => "import_trajectories",
            RunKind::IngestVideo => "ingest_video",
        }
    }
}

/// A run before it is appended: one processing of one input.
///
/// Its identity is [`NewRun::run_key`]: the input's content hash plus the kind,
/// site and canonical parameters. Appending a run whose key exists adds nothing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewRun {
    pub kind: RunKind,
    pub site: String,
    pub camera: Option<String>,
    pub source_path: String,
    pub content_sha256: String,
    /// Canonical JSON of the parameters that change the result.
    pub params_json: String,
    pub software_version: String,
}

impl NewRun {
    /// sha256 over everything that determines the run's events.
    pub fn run_key(&self) -> String {
        crate::sha256_hex(
            [
                self.kind.as_str(),
                self.site.as_str(),
                self.camera.as_deref().unwrap_or(""),
                self.content_sha256.as_str(),
                self.params_json.as_str(),
            ]
            .join("\u{1f}")
            .as_bytes(),
        )
    }
}

/// One road user of an imported trajectory file.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedTrack {
    /// The track id as written in the source file.
    pub source_track_id: String,
    pub class: RoadUserClass,
    /// Samples in time order.
    pub points: Vec<GroundSample>,
}

/// A position on the site's ground plane at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundSample {
    /// Seconds since the Unix epoch (UTC).
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
}
