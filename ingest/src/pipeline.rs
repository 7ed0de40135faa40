//! One camera's video-to-tracks pipeline: detect every k frames, refine, track (DESIGN §2
//! steps 2–4).
//!
//! [`Pipeline::process`] takes the frames of one camera in order (as [`crate::decode`] delivers
//! them, after start frame and decimation) and returns, per frame, the raw detections, the
//! refined ones (detection frames only) and the reported track points. Frame `n` of the
//! pipeline (counting the frames given to `process`, from 0) is a detection frame when
//! n mod `detect_every` = 0.
//!
//! Without a detector ([`Pipeline::new`] with `None`) the detections are the pipeline's own
//! foreground regions classified by [`crate::refine::detections_from_regions`] (the motion
//! detector, sharing the pipeline's background model rather than running a second one).
//!
//! Every frame updates the background model (MOG2) and, for the tracker, its cleaned
//! foreground mask; detection frames also run the detector, the region extraction and the box
//! refinement.
//!
//! **Determinism**: the output depends only on the parameters, the detector and the frames
//! given since the pipeline was created, in order: there is no randomness, no clock, no
//! environment, and ties are broken by index. OpenCV's and ONNX Runtime's CPU kernels give
//! the same result for the same input with the same libraries on the same machine (a test
//! checks two runs over 60 frames of PETS for equality); other library versions or CPUs may
//! differ in the last bits, so a resume must run the same software, which a run's identity
//! (content hash + parameters + software version) pins. A resumed ingest relies on this: it
//! replays the video from the start without writing until it reaches its checkpoint, and the
//! replayed frames produce exactly the outputs that were committed before. (State such as the
//! background model and track ids cannot be restored from a checkpoint otherwise.)
//!
//! **Measured** (PETS 2009 S2.L1 View 001, all 795 frames, YOLOX-nano, defaults with
//! `fps_override` = 7, pedestrian track points against the MOTChallenge ground truth at
//! IoU ≥ 0.5): MOTA 0.811, IDF1 0.752, precision 0.926, recall 0.888, 28 identity switches,
//! ≈ 40–75 frames/s in the dev profile on 2 cores (the test
//! `pipeline_tracks_the_pets_pedestrians_above_the_baseline`). The baseline of a greedy IoU
//! tracker on the same detections: MOTA 0.636, IDF1 0.459.

use std::path::Path;

use opencv::core::MatTraitConst;
use serde::{Deserialize, Serialize};

use crate::decode::DecodeParams;
use crate::detect::{Detection, Detector, YoloxDetector};
use crate::error::{IngestError, Result};
use crate::refine::{
    MotionParams, RefineParams, Refiner, detections_from_regions, refine_detections,
};
use crate::track::{TrackParams, TrackPoint, Tracker};
use crate::video::Frame;

/// Every knob of the pipeline. Serialises to JSON for a run's `parameters`; missing fields take
/// their defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineParams {
    /// Detect (and refine) every this many frames (k ≥ 1); KLT tracking in between.
    pub detect_every: u32,
    /// Detections scoring under this are dropped (also the YOLOX threshold, see
    /// [`PipelineParams::yolox_detector`]).
    pub score_threshold: f32,
    /// IoU of per-class non-maximum suppression in the detector.
    pub nms_iou: f32,
    /// Start frame, decimation and frame-rate override of the decoder.
    pub decode: DecodeParams,
    /// Background subtraction and box refinement.
    pub refine: RefineParams,
    /// The motion detector used when no model is given.
    pub motion: MotionParams,
    /// Association, feature tracking, re-detection, track life.
    pub track: TrackParams,
}

impl Default for PipelineParams {
    fn default() -> Self {
        PipelineParams {
            detect_every: 4,
            score_threshold: 0.3,
            nms_iou: 0.45,
            decode: DecodeParams::default(),
            refine: RefineParams::default(),
            motion: MotionParams::default(),
            track: TrackParams::default(),
        }
    }
}

impl PipelineParams {
    /// Checks every range.
    pub fn validate(&self) -> Result<()> {
        if self.detect_every == 0 {
            return Err(IngestError::InvalidParams(
                "detect_every must be ≥ 1".to_string(),
            ));
        }
        for (name, v) in [
            ("score_threshold", self.score_threshold),
            ("nms_iou", self.nms_iou),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(IngestError::InvalidParams(format!(
                    "{name} = {v} must be in [0, 1]"
                )));
            }
        }
        self.decode.validate()?;
        self.refine.validate()?;
        self.track.validate()
    }

    /// A YOLOX detector with these parameters' score threshold and NMS IoU.
    pub fn yolox_detector(&self, ort_lib: &Path, model: &Path) -> Result<YoloxDetector> {
        YoloxDetector::new(ort_lib, model, self.score_threshold, self.nms_iou)
    }
}

/// What the pipeline produced for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOutput {
    /// The frame's index in the video.
    pub frame_index: u64,
    /// The frame's timestamp, seconds.
    pub t_s: f64,
    /// The detector's output at or above the score threshold (detection frames; else empty).
    pub detections: Vec<Detection>,
    /// The same detections with refined boxes, in the same order.
    pub refined: Vec<Detection>,
    /// The reported tracks in this frame.
    pub track_points: Vec<TrackPoint>,
    /// Whether this was a detection frame.
    pub detection_frame: bool,
}

/// Detection, refinement and tracking of one camera.
pub struct Pipeline {
    params: PipelineParams,
    detector: Option<Box<dyn Detector + Send>>,
    refiner: Refiner,
    tracker: Tracker,
    frames_processed: u64,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("params", &self.params)
            .field("has_detector", &self.detector.is_some())
            .field("frames_processed", &self.frames_processed)
            .finish_non_exhaustive()
    }
}

impl Pipeline {
    /// A pipeline with `detector` (`None`: motion detection from the background model).
    pub fn new(
        detector: Option<Box<dyn Detector + Send>>,
        params: PipelineParams,
    ) -> Result<Pipeline> {
        params.validate()?;
        Ok(Pipeline {
            refiner: Refiner::new(params.refine.clone())?,
            tracker: Tracker::new(params.track.clone())?,
            detector,
            params,
            frames_processed: 0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &PipelineParams {
        &self.params
    }

    /// Frames processed so far.
    pub fn frames_processed(&self) -> u64 {
        self.frames_processed
    }

    /// Processes the next frame (8-bit BGR, every frame the same size).
    pub fn process(&mut self, frame: &Frame) -> Result<FrameOutput> {
        let image = &frame.image;
        if image.typ() != opencv::core::CV_8UC3 {
            return Err(IngestError::InvalidFrame(format!(
                "pipeline needs 8-bit BGR (CV_8UC3), got OpenCV type {}",
                image.typ()
            )));
        }
        self.refiner.update(image)?;
        let detection_frame = self
            .frames_processed
            .is_multiple_of(u64::from(self.params.detect_every));
        self.frames_processed += 1;

        let mut output = FrameOutput {
            frame_index: frame.index,
            t_s: frame.t_s,
            detections: Vec::new(),
            refined: Vec::new(),
            track_points: Vec::new(),
            detection_frame,
        };
        if !detection_frame {
            let foreground = if self.params.track.use_foreground_mask {
                Some(self.refiner.foreground_mask()?)
            } else {
                None
            };
            output.track_points = self.tracker.step(image, None, foreground.as_ref())?;
            return Ok(output);
        }

        let detections: Vec<Detection> = match &mut self.detector {
            Some(detector) => detector
                .detect(image)?
                .into_iter()
                .filter(|d| d.score >= self.params.score_threshold)
                .collect(),
            None => detections_from_regions(&self.params.motion, self.refiner.regions()?),
        };
        let refined = match &self.detector {
            Some(_) => refine_detections(&self.params.refine, &detections, self.refiner.regions()?),
            None => detections.clone(),
        };
        let foreground = self.refiner.foreground_mask()?;
        output.track_points = self
            .tracker
            .step(image, Some(&refined), Some(&foreground))?;
        output.detections = detections;
        output.refined = refined;
        Ok(output)
    }
}
