//! Object detection on single frames: the [`Detector`] trait and [`YoloxDetector`], YOLOX run
//! through ONNX Runtime.
//!
//! ONNX Runtime is loaded at run time from a shared library whose path the caller gives (the
//! `ort` crate's `load-dynamic`); this module never reads environment variables. One process
//! can load only one ONNX Runtime library, and `ort` allows only one environment per process,
//! so the first [`YoloxDetector::new`] fixes the library for the life of the process and later
//! detectors share it.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use opencv::core::{CV_8UC3, Mat, MatTraitConst, MatTraitConstManual, Size};
use opencv::imgproc;
use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;

use crosswatch_schema::RoadUserClass;

use crate::error::{IngestError, Result};

/// Maps a COCO class id (0-based, 80 classes) to a road-user class, `None` for the
/// others: person → pedestrian; bicycle, motorcycle → cyclist; car → vehicle; bus,
/// truck → heavy vehicle.
pub fn road_user_from_coco(coco_id: usize) -> Option<RoadUserClass> {
    match coco_id {
        0 => Some(RoadUserClass::Pedestrian),
        1 | 3 => Some(RoadUserClass::Cyclist),
        2 => Some(RoadUserClass::Vehicle),
        5 | 7 => Some(RoadUserClass::HeavyVehicle),
        _ => None,
    }
}

/// One detected object, its box in pixels of the original frame, clipped to the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// What the object is.
    pub class: RoadUserClass,
    /// Confidence in [0, 1]: objectness × class score.
    pub score: f32,
    /// Left edge of the box, pixels from the frame's left edge.
    pub left_px: f32,
    /// Top edge of the box, pixels from the frame's top edge.
    pub top_px: f32,
    /// Width of the box in pixels.
    pub width_px: f32,
    /// Height of the box in pixels.
    pub height_px: f32,
}

impl Detection {
    /// Intersection over union of two boxes, in [0, 1].
    pub fn iou(&self, other: &Detection) -> f32 {
        iou_ltwh(
            [self.left_px, self.top_px, self.width_px, self.height_px],
            [other.left_px, other.top_px, other.width_px, other.height_px],
        )
    }
}

/// Intersection over union of two boxes given as `[left, top, width, height]`, in [0, 1].
pub fn iou_ltwh(a: [f32; 4], b: [f32; 4]) -> f32 {
    let inter_w = ((a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0])).max(0.0);
    let inter_h = ((a[1] + a[3]).min(b[1] + b[3]) - a[1].max(b[1])).max(0.0);
    let inter = inter_w * inter_h;
    let union = a[2] * a[3] + b[2] * b[3] - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Cumulative time of a detector's steps (for the benchmark; timing never changes an output).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DetectTimes {
    /// Resize, letterbox, conversion to the planar float tensor.
    pub pre: Duration,
    /// The network (ONNX Runtime `run`).
    pub network: Duration,
    /// Box decoding, NMS, rider merging.
    pub post: Duration,
    /// Frames detected.
    pub frames: u64,
}

/// Anything that finds road users in a frame.
pub trait Detector {
    /// Detects objects in `frame`, an 8-bit BGR image (`CV_8UC3`). Boxes are in `frame`'s pixels.
    fn detect(&mut self, frame: &Mat) -> Result<Vec<Detection>>;

    /// Where the detector's time went so far, if it keeps count.
    fn times(&self) -> Option<DetectTimes> {
        None
    }
}

/// Threads of ONNX Runtime's intra-op pool that [`YoloxDetector::new`] asks for: one, the
/// calling thread. With overlapped detection ([`crate::pipeline::Pipeline::push`]) the
/// network has a core of its own while tracking uses the other; a second ORT thread would
/// only compete with the tracking (measured on 2 cores: `crosswatch-bench ingest`).
/// Spinning of idle pool threads is off for the same reason.
pub const DEFAULT_INTRA_THREADS: usize = 1;

/// Side of the square network input, pixels.
const INPUT_SIDE_PX: usize = 416;
/// Value of the letterbox padding, per channel.
const PAD_VALUE: f32 = 114.0;
/// Strides of the three output heads, pixels of network input per grid cell.
const STRIDES_PX: [usize; 3] = [8, 16, 32];
/// Values per output cell: cx, cy, w, h, objectness, then the class scores.
const CELL_LEN: usize = 85;
/// Number of COCO classes.
const CLASS_COUNT: usize = CELL_LEN - 5;
const INPUT_NAME: &str = "images";
const OUTPUT_NAME: &str = "output";

/// The ONNX Runtime environment of the process, with the library it was loaded from.
static ORT_RUNTIME: Mutex<Option<(PathBuf, Environment)>> = Mutex::new(None);

/// Loads ONNX Runtime from `lib` on the first call and returns the process's environment.
fn ort_environment(lib: &Path) -> Result<Environment> {
    let runtime_error = |reason: String| IngestError::Runtime {
        path: lib.to_path_buf(),
        reason,
    };
    let canonical = lib.canonicalize().map_err(|e| {
        runtime_error(format!(
            "cannot find the ONNX Runtime shared library (libonnxruntime.so): {e}"
        ))
    })?;
    let mut guard = ORT_RUNTIME.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some((loaded, env)) = guard.as_ref() {
        if *loaded != canonical {
            return Err(runtime_error(format!(
                "ONNX Runtime is already loaded from {}; a process can load only one",
                loaded.display()
            )));
        }
        return Ok(env.clone());
    }
    let env = ort::init_from(&canonical)
        .map_err(|e| runtime_error(e.to_string()))?
        .with_name("crosswatch")
        .build()
        .map_err(|e| runtime_error(format!("cannot create the environment: {e}")))?;
    *guard = Some((canonical, env.clone()));
    Ok(env)
}

/// The loaded ONNX Runtime's build ("ORT Build Info: git-branch=rel-1.20.1, …"), once a
/// detector has loaded it; `None` before.
pub fn onnxruntime_build() -> Option<String> {
    let loaded = ORT_RUNTIME
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .is_some();
    loaded.then(|| ort::info().to_owned())
}

/// YOLOX (as exported by the YOLOX ONNX samples: `images` [1, 3, 416, 416] in, `output`
/// [1, 3549, 85] out, scores already sigmoided) run with ONNX Runtime on the CPU.
///
/// Pre-processing: the frame is scaled by r = min(416 / w, 416 / h), placed at the top-left
/// of a 416 × 416 image padded with 114, and fed as BGR 0–255 floats, planar. Post-processing:
/// each grid cell's box is decoded and divided by r, its score is objectness × its best class
/// score, cells under the score threshold or whose best class is not a road user are dropped,
/// then non-maximum suppression runs per COCO class.
pub struct YoloxDetector {
    model_path: PathBuf,
    session: Session,
    score_threshold: f32,
    nms_iou: f32,
    /// (grid_x, grid_y, stride_px) of every output cell, in output order.
    grid: Vec<(f32, f32, f32)>,
    /// The letterboxed input tensor, planar BGR, reused across frames.
    input: Vec<f32>,
    /// The resized frame, reused across frames.
    resized: Mat,
    /// Width and height of the resized frame last written into `input`, whose padding
    /// (everything else) then still holds the pad value.
    letterboxed: Option<(usize, usize)>,
    times: DetectTimes,
}

impl std::fmt::Debug for YoloxDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("YoloxDetector")
            .field("model_path", &self.model_path)
            .field("score_threshold", &self.score_threshold)
            .field("nms_iou", &self.nms_iou)
            .finish_non_exhaustive()
    }
}

impl YoloxDetector {
    /// Loads ONNX Runtime from the shared library `ort_lib` (e.g. `libonnxruntime.so.1.32.0`;
    /// the first detector of the process decides, see the module docs) and the YOLOX model
    /// `model`.
    ///
    /// `score_threshold` (in [0, 1]) is the minimum objectness × class score kept; `nms_iou`
    /// (in [0, 1]) is the IoU above which a lower-scored box of the same class is suppressed.
    ///
    /// Errors: [`IngestError::Runtime`] naming `ort_lib` when the library is missing or cannot
    /// be loaded; [`IngestError::Model`] naming `model` when the model is missing, is not a
    /// valid ONNX model, or does not have YOLOX's input and output; [`IngestError::Internal`]
    /// for thresholds outside [0, 1].
    pub fn new(
        ort_lib: &Path,
        model: &Path,
        score_threshold: f32,
        nms_iou: f32,
    ) -> Result<YoloxDetector> {
        Self::with_threads(
            ort_lib,
            model,
            score_threshold,
            nms_iou,
            DEFAULT_INTRA_THREADS,
        )
    }

    /// [`YoloxDetector::new`] with `intra_threads` threads in ONNX Runtime's intra-op pool
    /// (0: ONNX Runtime's default, one per core, spinning while idle). The graph is
    /// optimised at the highest level either way.
    pub fn with_threads(
        ort_lib: &Path,
        model: &Path,
        score_threshold: f32,
        nms_iou: f32,
        intra_threads: usize,
    ) -> Result<YoloxDetector> {
        for (name, value) in [("score_threshold", score_threshold), ("nms_iou", nms_iou)] {
            if !(0.0..=1.0).contains(&value) {
                return Err(IngestError::Internal(format!(
                    "YoloxDetector::new: {name} = {value} is outside [0, 1]"
                )));
            }
        }
        let model_error = |reason: String| IngestError::Model {
            path: model.to_path_buf(),
            reason,
        };
        if !model.is_file() {
            return Err(model_error("file does not exist".to_string()));
        }
        let env = ort_environment(ort_lib)?;
        let builder_error = |e: ort::Error<ort::session::builder::SessionBuilder>| {
            model_error(format!("cannot create an ONNX Runtime session: {e}"))
        };
        let mut builder = Session::builder(&env)
            .map_err(|e| model_error(format!("cannot create an ONNX Runtime session: {e}")))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(builder_error)?;
        if intra_threads > 0 {
            builder = builder
                .with_intra_threads(intra_threads)
                .map_err(builder_error)?
                .with_intra_op_spinning(false)
                .map_err(builder_error)?;
        }
        let session = builder
            .commit_from_file(model)
            .map_err(|e| model_error(format!("not a loadable ONNX model: {e}")))?;
        if !session.inputs().iter().any(|i| i.name() == INPUT_NAME) {
            return Err(model_error(format!(
                "has no input `{INPUT_NAME}`; not a YOLOX export"
            )));
        }
        if !session.outputs().iter().any(|o| o.name() == OUTPUT_NAME) {
            return Err(model_error(format!(
                "has no output `{OUTPUT_NAME}`; not a YOLOX export"
            )));
        }

        let grid = STRIDES_PX
            .iter()
            .flat_map(|&stride| {
                let side = INPUT_SIDE_PX / stride;
                (0..side)
                    .flat_map(move |y| (0..side).map(move |x| (x as f32, y as f32, stride as f32)))
            })
            .collect();
        Ok(YoloxDetector {
            model_path: model.to_path_buf(),
            session,
            score_threshold,
            nms_iou,
            grid,
            input: vec![PAD_VALUE; 3 * INPUT_SIDE_PX * INPUT_SIDE_PX],
            resized: Mat::default(),
            letterboxed: None,
            times: DetectTimes::default(),
        })
    }

    /// The model file this detector runs.
    pub fn model_path(&self) -> &Path {
        &self.model_path
    }

    fn model_error(&self, reason: String) -> IngestError {
        IngestError::Model {
            path: self.model_path.clone(),
            reason,
        }
    }

    /// Letterboxes `frame` into `self.input`; returns the scale factor r.
    fn preprocess(&mut self, frame: &Mat) -> Result<f32> {
        if frame.typ() != CV_8UC3 {
            return Err(IngestError::InvalidFrame(format!(
                "detector needs 8-bit BGR (CV_8UC3), got OpenCV type {}",
                frame.typ()
            )));
        }
        let size = frame.size()?;
        if size.width <= 0 || size.height <= 0 {
            return Err(IngestError::InvalidFrame(format!(
                "empty frame ({} × {} px)",
                size.width, size.height
            )));
        }
        let side = INPUT_SIDE_PX as f32;
        let r = (side / size.width as f32).min(side / size.height as f32);
        let resized_w = ((size.width as f32 * r) as usize).clamp(1, INPUT_SIDE_PX);
        let resized_h = ((size.height as f32 * r) as usize).clamp(1, INPUT_SIDE_PX);
        imgproc::resize(
            frame,
            &mut self.resized,
            Size::new(resized_w as i32, resized_h as i32),
            0.0,
            0.0,
            imgproc::INTER_LINEAR,
        )?;
        let pixels = self.resized.data_bytes()?;
        if pixels.len() != resized_w * resized_h * 3 {
            return Err(IngestError::Internal(format!(
                "resized frame has {} bytes, expected {resized_w} × {resized_h} × 3",
                pixels.len()
            )));
        }

        let plane = INPUT_SIDE_PX * INPUT_SIDE_PX;
        // The padding is written once per resized size: frames of one video all overwrite
        // the same top-left region of each plane.
        if self.letterboxed != Some((resized_w, resized_h)) {
            self.input.fill(PAD_VALUE);
            self.letterboxed = Some((resized_w, resized_h));
        }
        // One pass over the interleaved BGR rows, each byte converted to f32 (exact) into
        // the top-left of its channel's plane: no per-channel intermediate images.
        let (blue, rest) = self.input.split_at_mut(plane);
        let (green, red) = rest.split_at_mut(plane);
        for (y, row) in pixels.chunks_exact(resized_w * 3).enumerate() {
            let at = y * INPUT_SIDE_PX;
            let planes = (
                &mut blue[at..at + resized_w],
                &mut green[at..at + resized_w],
                &mut red[at..at + resized_w],
            );
            for (x, bgr) in row.chunks_exact(3).enumerate() {
                planes.0[x] = f32::from(bgr[0]);
                planes.1[x] = f32::from(bgr[1]);
                planes.2[x] = f32::from(bgr[2]);
            }
        }
        Ok(r)
    }
}

/// A detection candidate before NMS, corners in original-frame pixels.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    coco_id: usize,
    class: RoadUserClass,
    score: f32,
    /// `[left, top, width, height]`, not yet clipped.
    ltwh: [f32; 4],
}

impl Detector for YoloxDetector {
    fn times(&self) -> Option<DetectTimes> {
        Some(self.times)
    }

    fn detect(&mut self, frame: &Mat) -> Result<Vec<Detection>> {
        let started = Instant::now();
        let r = self.preprocess(frame)?;
        let preprocessed = Instant::now();
        self.times.pre += preprocessed - started;
        self.times.frames += 1;
        let size = frame.size()?;
        let (frame_w_px, frame_h_px) = (size.width as f32, size.height as f32);

        let shape = [1, 3, INPUT_SIDE_PX, INPUT_SIDE_PX];
        let tensor = TensorRef::from_array_view((shape, self.input.as_slice()))
            .map_err(|e| self.model_error(format!("cannot build the input tensor: {e}")))?;
        let outputs = self
            .session
            .run(ort::inputs![INPUT_NAME => tensor])
            .map_err(|e| IngestError::Model {
                path: self.model_path.clone(),
                reason: format!("inference failed: {e}"),
            })?;
        let output = outputs.get(OUTPUT_NAME).ok_or_else(|| IngestError::Model {
            path: self.model_path.clone(),
            reason: format!("no output `{OUTPUT_NAME}`"),
        })?;
        let (out_shape, values) =
            output
                .try_extract_tensor::<f32>()
                .map_err(|e| IngestError::Model {
                    path: self.model_path.clone(),
                    reason: format!("output `{OUTPUT_NAME}` is not a float32 tensor: {e}"),
                })?;
        let expected_shape = [1, self.grid.len() as i64, CELL_LEN as i64];
        if **out_shape != expected_shape || values.len() != self.grid.len() * CELL_LEN {
            return Err(IngestError::Model {
                path: self.model_path.clone(),
                reason: format!(
                    "output `{OUTPUT_NAME}` has shape {:?}, expected {expected_shape:?}",
                    &**out_shape
                ),
            });
        }

        let ran = Instant::now();
        self.times.network += ran - preprocessed;
        let mut candidates = Vec::new();
        for (cell, &(grid_x, grid_y, stride_px)) in values.chunks_exact(CELL_LEN).zip(&self.grid) {
            let objectness = cell[4];
            if objectness < self.score_threshold {
                continue; // score = objectness × class score ≤ objectness
            }
            let (coco_id, class_score) = cell[5..5 + CLASS_COUNT].iter().enumerate().fold(
                (0, f32::NEG_INFINITY),
                |best, (id, &s)| {
                    if s > best.1 { (id, s) } else { best }
                },
            );
            let score = objectness * class_score;
            if score < self.score_threshold {
                continue;
            }
            let Some(class) = road_user_from_coco(coco_id) else {
                continue;
            };
            let cx_px = (cell[0] + grid_x) * stride_px / r;
            let cy_px = (cell[1] + grid_y) * stride_px / r;
            let w_px = cell[2].exp() * stride_px / r;
            let h_px = cell[3].exp() * stride_px / r;
            candidates.push(Candidate {
                coco_id,
                class,
                score,
                ltwh: [cx_px - w_px / 2.0, cy_px - h_px / 2.0, w_px, h_px],
            });
        }

        let kept = nms_per_class(candidates, self.nms_iou);
        let detections = merge_riders(
            kept.into_iter()
                .filter_map(|c| clip(c, frame_w_px, frame_h_px))
                .collect(),
        );
        self.times.post += ran.elapsed();
        Ok(detections)
    }
}

/// Classes that suppress each other in NMS: one road user is one class. A car that the
/// detector also scores as a truck is kept once (car, bus and truck are one group;
/// bicycle and motorcycle another; person its own).
fn nms_group(coco_id: usize) -> usize {
    match road_user_from_coco(coco_id) {
        Some(RoadUserClass::Pedestrian) => 0,
        Some(RoadUserClass::Cyclist) => 1,
        Some(RoadUserClass::Vehicle | RoadUserClass::HeavyVehicle) => 2,
        None => 3 + coco_id,
    }
}

/// A rider and the two-wheeler under them are one road user, a cyclist: each cyclist
/// box takes the pedestrian box that sits on it — horizontally overlapping by at least
/// half the person's width, the person's top above the two-wheeler's, the person's
/// bottom inside the two-wheeler's vertical extent — merged into the union of both boxes
/// (score: the larger). Each person merges with at most one two-wheeler (best score
/// first); other detections pass unchanged.
pub fn merge_riders(detections: Vec<Detection>) -> Vec<Detection> {
    let mut order: Vec<usize> = (0..detections.len()).collect();
    order.sort_by(|&a, &b| detections[b].score.total_cmp(&detections[a].score));
    let mut rider_of: Vec<Option<usize>> = vec![None; detections.len()];
    let mut taken = vec![false; detections.len()];
    for &c in &order {
        let cyc = &detections[c];
        if cyc.class != RoadUserClass::Cyclist {
            continue;
        }
        let best = detections
            .iter()
            .enumerate()
            .filter(|(p, d)| !taken[*p] && d.class == RoadUserClass::Pedestrian)
            .filter_map(|(p, d)| {
                let overlap_w = (d.left_px + d.width_px).min(cyc.left_px + cyc.width_px)
                    - d.left_px.max(cyc.left_px);
                let bottom = d.top_px + d.height_px;
                let sits = d.top_px < cyc.top_px
                    && bottom >= cyc.top_px
                    && bottom <= cyc.top_px + cyc.height_px * 1.1;
                (sits && overlap_w >= 0.5 * d.width_px).then_some((p, overlap_w / d.width_px))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((p, _)) = best {
            taken[p] = true;
            rider_of[c] = Some(p);
        }
    }
    detections
        .iter()
        .enumerate()
        .filter(|(i, _)| !taken[*i])
        .map(|(i, d)| match rider_of[i] {
            Some(p) => {
                let r = &detections[p];
                let left = d.left_px.min(r.left_px);
                let top = d.top_px.min(r.top_px);
                let right = (d.left_px + d.width_px).max(r.left_px + r.width_px);
                let bottom = (d.top_px + d.height_px).max(r.top_px + r.height_px);
                Detection {
                    class: RoadUserClass::Cyclist,
                    score: d.score.max(r.score),
                    left_px: left,
                    top_px: top,
                    width_px: right - left,
                    height_px: bottom - top,
                }
            }
            None => *d,
        })
        .collect()
}

/// Greedy non-maximum suppression within each class group; returns survivors, best first.
fn nms_per_class(mut candidates: Vec<Candidate>, nms_iou: f32) -> Vec<Candidate> {
    candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Candidate> = Vec::new();
    for candidate in candidates {
        let suppressed = kept.iter().any(|k| {
            nms_group(k.coco_id) == nms_group(candidate.coco_id)
                && iou_ltwh(k.ltwh, candidate.ltwh) > nms_iou
        });
        if !suppressed {
            kept.push(candidate);
        }
    }
    kept
}

/// Clips a candidate's box to the frame; `None` when nothing of it is inside.
fn clip(c: Candidate, frame_w_px: f32, frame_h_px: f32) -> Option<Detection> {
    let [left, top, width, height] = c.ltwh;
    let left_px = left.clamp(0.0, frame_w_px);
    let top_px = top.clamp(0.0, frame_h_px);
    let right_px = (left + width).clamp(0.0, frame_w_px);
    let bottom_px = (top + height).clamp(0.0, frame_h_px);
    let (width_px, height_px) = (right_px - left_px, bottom_px - top_px);
    (width_px > 0.0 && height_px > 0.0).then_some(Detection {
        class: c.class,
        score: c.score,
        left_px,
        top_px,
        width_px,
        height_px,
    })
}

#[cfg(test)]
mod rider_tests {
    use super::*;

    fn det(class: RoadUserClass, score: f32, l: f32, t: f32, w: f32, h: f32) -> Detection {
        Detection {
            class,
            score,
            left_px: l,
            top_px: t,
            width_px: w,
            height_px: h,
        }
    }

    #[test]
    fn a_rider_on_a_bicycle_is_one_cyclist() {
        let bike = det(RoadUserClass::Cyclist, 0.8, 100.0, 150.0, 60.0, 40.0);
        let rider = det(RoadUserClass::Pedestrian, 0.9, 110.0, 90.0, 30.0, 80.0);
        let walker = det(RoadUserClass::Pedestrian, 0.9, 300.0, 90.0, 30.0, 80.0);
        let out = merge_riders(vec![rider, bike, walker]);
        assert_eq!(out.len(), 2);
        let cyclist = out
            .iter()
            .find(|d| d.class == RoadUserClass::Cyclist)
            .unwrap();
        assert_eq!(
            (
                cyclist.left_px,
                cyclist.top_px,
                cyclist.width_px,
                cyclist.height_px
            ),
            (100.0, 90.0, 60.0, 100.0)
        );
        assert_eq!(cyclist.score, 0.9);
        assert!(
            out.contains(&walker),
            "a person beside the bicycle stays a pedestrian"
        );
    }

    #[test]
    fn a_person_merely_next_to_or_below_a_bicycle_is_not_a_rider() {
        let bike = det(RoadUserClass::Cyclist, 0.8, 100.0, 150.0, 60.0, 40.0);
        let beside = det(RoadUserClass::Pedestrian, 0.9, 150.0, 100.0, 30.0, 80.0); // 1/3 overlap
        let below = det(RoadUserClass::Pedestrian, 0.9, 110.0, 200.0, 30.0, 80.0);
        assert_eq!(merge_riders(vec![bike, beside, below]).len(), 3);
    }
}
