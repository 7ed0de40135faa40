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

/// Which stage of the detector a logged detection comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectionStage {
    /// As the CNN (or motion detector) produced it.
    Raw,
    /// After background-subtraction refinement.
    Refined,
}

impl DetectionStage {
    pub fn as_str(self) -> &'static str {
        match self {
            DetectionStage::Raw => "raw",
            DetectionStage::Refined => "refined",
        }
    }
}

/// How a track point was obtained (thesis Algorithm 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointSource {
    /// A detection frame: the (refined) detector box.
    Cnn,
    /// Between detections: KLT-tracked feature points.
    Klt,
    /// A lost object found again by template matching.
    Redetect,
}

impl PointSource {
    pub fn as_str(self) -> &'static str {
        match self {
            PointSource::Cnn => "cnn",
            PointSource::Klt => "klt",
            PointSource::Redetect => "redetect",
        }
    }
}

/// An axis-aligned image box in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelBox {
    pub left_px: f64,
    pub top_px: f64,
    pub width_px: f64,
    pub height_px: f64,
}

/// A decoded frame of a video run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameEvent {
    pub frame_index: u64,
    /// Seconds since the Unix epoch (the run's start plus the container timestamp).
    pub t_s: f64,
}

/// One detector output on one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectionEvent {
    pub frame_index: u64,
    pub stage: DetectionStage,
    pub class: RoadUserClass,
    pub score: f64,
    pub bbox: PixelBox,
}

/// One per-camera track observation.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackPointEvent {
    /// The tracker's id, unique within the run.
    pub track_id: String,
    /// The track's class (confirmed by majority); the object takes its first one.
    pub class: RoadUserClass,
    pub frame_index: u64,
    pub t_s: f64,
    pub bbox: PixelBox,
    /// The decision point (bottom centre of the box) in pixels.
    pub foot_u_px: f64,
    pub foot_v_px: f64,
    pub source: PointSource,
}

/// A ground-plane position of a tracked object.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldPointEvent {
    pub track_id: String,
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    /// 1 when seen by several cameras, 0 by one.
    pub sigma: f64,
    /// Contributing cameras, comma-separated.
    pub cameras: String,
    /// The calibration version used to map it, when logged.
    pub calibration_id: Option<i64>,
}

/// One checkpointed batch of a video run: committed in one transaction, or not at all.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VideoBatch {
    pub frames: Vec<FrameEvent>,
    pub detections: Vec<DetectionEvent>,
    pub track_points: Vec<TrackPointEvent>,
    pub world_points: Vec<WorldPointEvent>,
    /// Frames of a live stream dropped since the previous batch because processing fell
    /// behind (0 for files, which are never dropped).
    pub frames_dropped: u64,
    /// Gaps of a live stream that end at this batch's frames (none for files).
    pub gaps: Vec<StreamGapEvent>,
}

/// A gap in a live camera's stream: no frame from `from_t_s` (the last frame received
/// before it) to `to_t_s` (the first after it), Unix seconds, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamGapEvent {
    pub from_t_s: f64,
    pub to_t_s: f64,
    pub reason: String,
}
