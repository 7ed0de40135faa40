//! Box refinement by background subtraction (thesis 4.3.2) and a motion-only detector.
//!
//! [`Refiner`] keeps a per-pixel Gaussian-mixture background model (OpenCV's MOG2, shadow
//! detection on) and turns its foreground mask into [`ForegroundRegion`]s:
//!
//! 1. **MOG2** on the frame scaled by `work_scale` (0.5: 384 × 288 for PETS; a quarter of the
//!    pixels: 2.8 ms per frame instead of 7.5 ms at full scale, measured on vtest.avi on the
//!    2-core development machine by the `refiner_cost_per_frame_on_vtest` test). MOG2 marks shadows 127 and foreground 255; only 255
//!    is foreground (`threshold > 200`), so a moving object's cast shadow is not part of its
//!    region.
//! 2. **Morphology**: an opening (`open_kernel_px`, removes speckle) then a closing
//!    (`close_kernel_px`, fills holes and joins a body's fragments), elliptic kernels, in pixels
//!    of the working scale.
//! 3. **Connected components** (8-connectivity) with their boxes and pixel counts; components
//!    under `min_region_area_px` (in full-resolution pixels) are dropped.
//! 4. **Optical-flow pruning**: dense Farnebäck flow between the previous and the current
//!    frame, both scaled by `flow_scale` (0.25: 192 × 144), computed only when regions are asked
//!    for (detection frames; steps 2–4 together cost ≈ 8 ms per call, measured as above); a region whose mean flow magnitude over
//!    its own pixels is under `min_flow_px` (full-resolution pixels per frame) is not moving:
//!    a ghost left where an object stood when the model started, a lighting change, a waving
//!    background. Dense flow was chosen over sparse LK because a region's pixels, not a few
//!    corners, are averaged, and because it costs the same whatever the number of regions.
//!
//! **Replacement (eq 4.6)**: each detection's best region is the one of highest overlap; the
//! detection's box becomes that region's box when the overlap exceeds `min_overlap`; otherwise
//! the CNN box is kept. The overlap measure is a parameter ([`OverlapMeasure`]): IoU (default;
//! symmetric, so neither a region much smaller than the box, such as a moving arm, nor one
//! much larger, such as two people merged into one blob, can replace it) or the thesis's
//! area(det ∩ region) / area(region). A region that is the best match of two or more detections
//! is a merged blob and replaces none of them (`skip_shared_regions`). Class and score stay the
//! detection's.
//!
//! The [`MotionDetector`] turns regions alone into detections, for when no model is given.
//!
//! Everything here is deterministic: the same frames in the same order give the same regions.

use opencv::core::{
    self, BORDER_CONSTANT, CMP_EQ, CV_32S, Mat, MatTraitConst, Point, Rect, Scalar, Size, Vector,
};
use opencv::imgproc;
use opencv::prelude::BackgroundSubtractorMOG2Trait;
use opencv::video::{self, BackgroundSubtractorMOG2, BackgroundSubtractorTrait};
use serde::{Deserialize, Serialize};

use crosswatch_schema::RoadUserClass;

use crate::detect::{Detection, Detector, iou_ltwh};
use crate::error::{IngestError, Result};

/// How a detection's overlap with a foreground region is measured (eq 4.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OverlapMeasure {
    /// Intersection over union.
    Iou,
    /// area(detection ∩ region) / area(region): how much of the region lies in the box.
    RegionCoverage,
}

/// Parameters of background subtraction, region extraction and box replacement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineParams {
    /// Replace detection boxes by region boxes at all (the background model still runs: the
    /// tracker uses its mask and the motion detector its regions). Off by default: with
    /// YOLOX-nano on PETS S2.L1 replacing boxes lowered MOTA (0.786 at IoU ≥ 0.5, 0.805 at
    /// IoU ≥ 0.8, against 0.808 off): YOLOX's boxes are not the under-sized YOLOv2 boxes of
    /// the thesis, and MOG2 blobs of people are narrower than annotated boxes (lost limbs,
    /// camouflage against the background).
    pub enabled: bool,
    /// MOG2 history, frames.
    pub history: i32,
    /// MOG2 variance threshold (squared Mahalanobis distance).
    pub var_threshold: f64,
    /// MOG2 shadow threshold τ: a pixel darker than the background by a factor in [τ, 1] with
    /// the same colour is a shadow.
    pub shadow_threshold: f64,
    /// MOG2 learning rate; negative: automatic (1 / min(frames seen, history)).
    pub learning_rate: f64,
    /// Scale of the frame fed to MOG2, in (0, 1].
    pub work_scale: f64,
    /// Side of the opening kernel, pixels of the working scale (0: no opening).
    pub open_kernel_px: i32,
    /// Side of the closing kernel, pixels of the working scale (0: no closing).
    pub close_kernel_px: i32,
    /// Smallest region kept, full-resolution pixels (of foreground, not of box).
    pub min_region_area_px: f64,
    /// Scale of the frames fed to Farnebäck, in (0, 1].
    pub flow_scale: f64,
    /// Smallest mean flow magnitude of a kept region, full-resolution pixels per frame; 0
    /// disables the flow pruning (and the flow computation).
    pub min_flow_px: f64,
    /// Overlap measure of eq 4.6.
    pub overlap: OverlapMeasure,
    /// Overlap above which a detection's box is replaced by its region's.
    pub min_overlap: f32,
    /// A region that is the best match of several detections replaces none of them.
    pub skip_shared_regions: bool,
}

impl Default for RefineParams {
    fn default() -> Self {
        RefineParams {
            enabled: false,
            history: 500,
            var_threshold: 16.0,
            shadow_threshold: 0.5,
            learning_rate: -1.0,
            work_scale: 0.5,
            open_kernel_px: 3,
            close_kernel_px: 7,
            min_region_area_px: 150.0,
            flow_scale: 0.25,
            min_flow_px: 0.3,
            overlap: OverlapMeasure::Iou,
            min_overlap: 0.5,
            skip_shared_regions: true,
        }
    }
}

impl RefineParams {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(IngestError::InvalidParams(format!("refine.{what}")));
        if self.history < 1 {
            return bad("history must be ≥ 1");
        }
        if self.var_threshold.is_nan() || self.var_threshold <= 0.0 {
            return bad("var_threshold must be > 0");
        }
        if !(0.0..=1.0).contains(&self.shadow_threshold) {
            return bad("shadow_threshold must be in [0, 1]");
        }
        if !(self.work_scale > 0.0 && self.work_scale <= 1.0) {
            return bad("work_scale must be in (0, 1]");
        }
        if !(self.flow_scale > 0.0 && self.flow_scale <= 1.0) {
            return bad("flow_scale must be in (0, 1]");
        }
        if self.open_kernel_px < 0 || self.close_kernel_px < 0 {
            return bad("kernel sizes must be ≥ 0");
        }
        if !(self.min_region_area_px >= 0.0 && self.min_flow_px >= 0.0) {
            return bad("min_region_area_px and min_flow_px must be ≥ 0");
        }
        if !(0.0..=1.0).contains(&self.min_overlap) {
            return bad("min_overlap must be in [0, 1]");
        }
        Ok(())
    }
}

/// A connected foreground region, in full-resolution pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForegroundRegion {
    pub left_px: f32,
    pub top_px: f32,
    pub width_px: f32,
    pub height_px: f32,
    /// Foreground pixels of the region (full-resolution equivalent).
    pub area_px: f32,
    /// Mean optical-flow magnitude over the region's pixels, full-resolution pixels per frame
    /// (0 when the flow pruning is off or no previous frame exists).
    pub mean_flow_px: f32,
}

impl ForegroundRegion {
    /// `[left, top, width, height]`.
    pub fn ltwh(&self) -> [f32; 4] {
        [self.left_px, self.top_px, self.width_px, self.height_px]
    }

    /// Foreground pixels per box pixel, in (0, 1].
    pub fn fill_ratio(&self) -> f32 {
        let box_area = self.width_px * self.height_px;
        if box_area > 0.0 {
            (self.area_px / box_area).min(1.0)
        } else {
            0.0
        }
    }
}

/// Overlap of box `det` with region box `region` under `measure`.
pub fn overlap(measure: OverlapMeasure, det: [f32; 4], region: [f32; 4]) -> f32 {
    match measure {
        OverlapMeasure::Iou => iou_ltwh(det, region),
        OverlapMeasure::RegionCoverage => {
            let w = ((det[0] + det[2]).min(region[0] + region[2]) - det[0].max(region[0])).max(0.0);
            let h = ((det[1] + det[3]).min(region[1] + region[3]) - det[1].max(region[1])).max(0.0);
            let area = region[2] * region[3];
            if area > 0.0 { w * h / area } else { 0.0 }
        }
    }
}

/// Replaces each detection's box by its best region's when the overlap exceeds
/// `params.min_overlap` (see the module docs); returns the detections in the same order.
pub fn refine_detections(
    params: &RefineParams,
    detections: &[Detection],
    regions: &[ForegroundRegion],
) -> Vec<Detection> {
    if !params.enabled || regions.is_empty() {
        return detections.to_vec();
    }
    let best: Vec<Option<(usize, f32)>> = detections
        .iter()
        .map(|d| {
            let det = [d.left_px, d.top_px, d.width_px, d.height_px];
            regions
                .iter()
                .enumerate()
                .map(|(r, region)| (r, overlap(params.overlap, det, region.ltwh())))
                .filter(|&(_, o)| o > 0.0)
                // Highest overlap, the lowest index on ties (deterministic).
                .fold(None, |acc: Option<(usize, f32)>, cand| match acc {
                    Some(a) if a.1 >= cand.1 => Some(a),
                    _ => Some(cand),
                })
        })
        .collect();
    let mut claims = vec![0_usize; regions.len()];
    for &(r, _) in best.iter().flatten() {
        claims[r] += 1;
    }
    detections
        .iter()
        .zip(&best)
        .map(|(d, best)| match *best {
            Some((r, o))
                if o > params.min_overlap && !(params.skip_shared_regions && claims[r] > 1) =>
            {
                let region = &regions[r];
                Detection {
                    left_px: region.left_px,
                    top_px: region.top_px,
                    width_px: region.width_px,
                    height_px: region.height_px,
                    ..*d
                }
            }
            _ => *d,
        })
        .collect()
}

/// The background model and the region extraction of one camera. Feed it every frame with
/// [`Refiner::update`]; ask for [`Refiner::regions`] when needed (detection frames).
pub struct Refiner {
    params: RefineParams,
    mog2: core::Ptr<BackgroundSubtractorMOG2>,
    frame_size: Option<Size>,
    work_size: Size,
    flow_size: Size,
    /// MOG2 output of the latest frame (0, 127, 255), working scale.
    raw_mask: Mat,
    /// Gray frames at the flow scale: previous and current.
    prev_flow_gray: Mat,
    flow_gray: Mat,
    frames_seen: u64,
    /// Regions of the latest frame, once computed.
    regions: Option<Vec<ForegroundRegion>>,
    /// Cleaned binary mask (0/255) of the latest frame at the working scale, once computed.
    clean_mask: Mat,
    clean_mask_fresh: bool,
    open_kernel: Mat,
    close_kernel: Mat,
    // Scratch buffers.
    work: Mat,
}

impl std::fmt::Debug for Refiner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Refiner")
            .field("params", &self.params)
            .field("frames_seen", &self.frames_seen)
            .finish_non_exhaustive()
    }
}

fn kernel(side: i32) -> Result<Mat> {
    if side <= 0 {
        return Ok(Mat::default());
    }
    Ok(imgproc::get_structuring_element(
        imgproc::MORPH_ELLIPSE,
        Size::new(side, side),
        Point::new(-1, -1),
    )?)
}

fn scaled(size: Size, scale: f64) -> Size {
    Size::new(
        ((f64::from(size.width) * scale).round() as i32).max(1),
        ((f64::from(size.height) * scale).round() as i32).max(1),
    )
}

/// `src` resized to `size` (a copy when it already has that size).
fn resize_to(src: &Mat, dst: &mut Mat, size: Size, interpolation: i32) -> Result<()> {
    if src.size()? == size {
        src.copy_to(dst)?;
    } else {
        imgproc::resize(src, dst, size, 0.0, 0.0, interpolation)?;
    }
    Ok(())
}

impl Refiner {
    /// A fresh background model.
    pub fn new(params: RefineParams) -> Result<Refiner> {
        params.validate()?;
        let mut mog2 =
            video::create_background_subtractor_mog2(params.history, params.var_threshold, true)?;
        BackgroundSubtractorMOG2Trait::set_shadow_threshold(&mut mog2, params.shadow_threshold)?;
        BackgroundSubtractorMOG2Trait::set_shadow_value(&mut mog2, 127)?;
        Ok(Refiner {
            open_kernel: kernel(params.open_kernel_px)?,
            close_kernel: kernel(params.close_kernel_px)?,
            params,
            mog2,
            frame_size: None,
            work_size: Size::default(),
            flow_size: Size::default(),
            raw_mask: Mat::default(),
            prev_flow_gray: Mat::default(),
            flow_gray: Mat::default(),
            frames_seen: 0,
            regions: None,
            clean_mask: Mat::default(),
            clean_mask_fresh: false,
            work: Mat::default(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &RefineParams {
        &self.params
    }

    /// Frames fed so far.
    pub fn frames_seen(&self) -> u64 {
        self.frames_seen
    }

    /// Feeds the next frame (8-bit BGR, the size of the first) to the background model.
    pub fn update(&mut self, frame: &Mat) -> Result<()> {
        if frame.typ() != core::CV_8UC3 {
            return Err(IngestError::InvalidFrame(format!(
                "refiner needs 8-bit BGR (CV_8UC3), got OpenCV type {}",
                frame.typ()
            )));
        }
        let size = frame.size()?;
        match self.frame_size {
            None => {
                if size.width <= 0 || size.height <= 0 {
                    return Err(IngestError::InvalidFrame("empty frame".to_string()));
                }
                self.frame_size = Some(size);
                self.work_size = scaled(size, self.params.work_scale);
                self.flow_size = scaled(size, self.params.flow_scale);
            }
            Some(expected) if expected != size => {
                return Err(IngestError::InvalidFrame(format!(
                    "frame is {}×{} px, the refiner started at {}×{} px",
                    size.width, size.height, expected.width, expected.height
                )));
            }
            Some(_) => {}
        }
        resize_to(frame, &mut self.work, self.work_size, imgproc::INTER_AREA)?;
        BackgroundSubtractorTrait::apply(
            &mut self.mog2,
            &self.work,
            &mut self.raw_mask,
            self.params.learning_rate,
        )?;
        if self.params.min_flow_px > 0.0 {
            std::mem::swap(&mut self.prev_flow_gray, &mut self.flow_gray);
            resize_to(frame, &mut self.work, self.flow_size, imgproc::INTER_AREA)?;
            imgproc::cvt_color_def(&self.work, &mut self.flow_gray, imgproc::COLOR_BGR2GRAY)?;
        }
        self.frames_seen += 1;
        self.regions = None;
        self.clean_mask_fresh = false;
        Ok(())
    }

    /// MOG2's mask of the latest frame at the working scale: 255 foreground, 127 shadow, 0
    /// background (empty before the first frame).
    pub fn raw_mask(&self) -> &Mat {
        &self.raw_mask
    }

    /// The cleaned binary foreground mask (0/255, shadows excluded, after morphology) of the
    /// latest frame, at full resolution.
    pub fn foreground_mask(&mut self) -> Result<Mat> {
        self.ensure_clean_mask()?;
        let mut full = Mat::default();
        if let Some(size) = self.frame_size {
            resize_to(&self.clean_mask, &mut full, size, imgproc::INTER_NEAREST)?;
        }
        Ok(full)
    }

    /// The foreground regions of the latest frame (computed once per frame).
    pub fn regions(&mut self) -> Result<&[ForegroundRegion]> {
        if self.regions.is_none() {
            let regions = self.compute_regions()?;
            self.regions = Some(regions);
        }
        Ok(self.regions.as_deref().unwrap_or(&[]))
    }

    /// Computes the cleaned mask of the latest frame once.
    fn ensure_clean_mask(&mut self) -> Result<()> {
        if self.clean_mask_fresh || self.raw_mask.empty() {
            return Ok(());
        }
        // Foreground only: shadows (127) are background.
        let mut binary = Mat::default();
        imgproc::threshold(
            &self.raw_mask,
            &mut binary,
            200.0,
            255.0,
            imgproc::THRESH_BINARY,
        )?;
        let border = imgproc::morphology_default_border_value()?;
        if !self.open_kernel.empty() {
            let mut opened = Mat::default();
            imgproc::morphology_ex(
                &binary,
                &mut opened,
                imgproc::MORPH_OPEN,
                &self.open_kernel,
                Point::new(-1, -1),
                1,
                BORDER_CONSTANT,
                border,
            )?;
            binary = opened;
        }
        if !self.close_kernel.empty() {
            let mut closed = Mat::default();
            imgproc::morphology_ex(
                &binary,
                &mut closed,
                imgproc::MORPH_CLOSE,
                &self.close_kernel,
                Point::new(-1, -1),
                1,
                BORDER_CONSTANT,
                border,
            )?;
            binary = closed;
        }
        self.clean_mask = binary;
        self.clean_mask_fresh = true;
        Ok(())
    }

    fn compute_regions(&mut self) -> Result<Vec<ForegroundRegion>> {
        let Some(frame_size) = self.frame_size else {
            return Ok(Vec::new());
        };
        self.ensure_clean_mask()?;

        let mut labels = Mat::default();
        let mut stats = Mat::default();
        let mut centroids = Mat::default();
        let count = imgproc::connected_components_with_stats(
            &self.clean_mask,
            &mut labels,
            &mut stats,
            &mut centroids,
            8,
            CV_32S,
        )?;

        // Flow magnitude at the working scale (only when pruning, and from the second frame).
        let magnitude = if self.params.min_flow_px > 0.0 && !self.prev_flow_gray.empty() {
            Some(self.flow_magnitude()?)
        } else {
            None
        };

        let sx = f64::from(frame_size.width) / f64::from(self.work_size.width);
        let sy = f64::from(frame_size.height) / f64::from(self.work_size.height);
        let mut regions = Vec::new();
        for label in 1..count {
            let stat = |c: i32| -> Result<i32> { Ok(*stats.at_2d::<i32>(label, c)?) };
            let (left, top) = (stat(imgproc::CC_STAT_LEFT)?, stat(imgproc::CC_STAT_TOP)?);
            let (width, height) = (
                stat(imgproc::CC_STAT_WIDTH)?,
                stat(imgproc::CC_STAT_HEIGHT)?,
            );
            let area_px = f64::from(stat(imgproc::CC_STAT_AREA)?) * sx * sy;
            if area_px < self.params.min_region_area_px {
                continue;
            }
            let mean_flow_px = match &magnitude {
                Some(magnitude) => {
                    let rect = Rect::new(left, top, width, height);
                    let labels_roi = labels.roi(rect)?;
                    let mut own = Mat::default();
                    core::compare(
                        &labels_roi,
                        &Scalar::all(f64::from(label)),
                        &mut own,
                        CMP_EQ,
                    )?;
                    let magnitude_roi = magnitude.roi(rect)?;
                    core::mean(&magnitude_roi, &own)?[0]
                }
                None => 0.0,
            };
            if magnitude.is_some() && mean_flow_px < self.params.min_flow_px {
                continue;
            }
            regions.push(ForegroundRegion {
                left_px: (f64::from(left) * sx) as f32,
                top_px: (f64::from(top) * sy) as f32,
                width_px: (f64::from(width) * sx) as f32,
                height_px: (f64::from(height) * sy) as f32,
                area_px: area_px as f32,
                mean_flow_px: mean_flow_px as f32,
            });
        }
        Ok(regions)
    }

    /// Farnebäck flow magnitude between the previous and the current frame, in full-resolution
    /// pixels per frame, resized to the working scale.
    fn flow_magnitude(&self) -> Result<Mat> {
        let mut flow = Mat::default();
        video::calc_optical_flow_farneback(
            &self.prev_flow_gray,
            &self.flow_gray,
            &mut flow,
            0.5,
            2,
            9,
            3,
            5,
            1.1,
            0,
        )?;
        let mut channels: Vector<Mat> = Vector::new();
        core::split(&flow, &mut channels)?;
        let mut magnitude = Mat::default();
        core::magnitude(&channels.get(0)?, &channels.get(1)?, &mut magnitude)?;
        // To full-resolution pixels per frame.
        let mut scaled_magnitude = Mat::default();
        magnitude.convert_to(
            &mut scaled_magnitude,
            core::CV_32F,
            1.0 / self.params.flow_scale,
            0.0,
        )?;
        let mut at_work = Mat::default();
        resize_to(
            &scaled_magnitude,
            &mut at_work,
            self.work_size,
            imgproc::INTER_LINEAR,
        )?;
        Ok(at_work)
    }
}

/// How the motion-only detector classifies regions and which it keeps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionParams {
    /// Smallest region reported as a detection, foreground pixels (full resolution).
    pub min_area_px: f32,
    /// A region at least this many times wider than tall ...
    pub vehicle_min_aspect: f32,
    /// ... and with a box of at least this many pixels is a vehicle.
    pub vehicle_min_box_px: f32,
    /// A vehicle whose box has at least this many pixels is a heavy vehicle.
    pub heavy_min_box_px: f32,
}

impl Default for MotionParams {
    fn default() -> Self {
        MotionParams {
            min_area_px: 300.0,
            vehicle_min_aspect: 1.2,
            vehicle_min_box_px: 3000.0,
            heavy_min_box_px: 40000.0,
        }
    }
}

/// Detections from foreground regions alone.
///
/// Class: a region wider than tall by `vehicle_min_aspect` and with a box of at least
/// `vehicle_min_box_px` pixels is a vehicle (a heavy vehicle from `heavy_min_box_px`); anything
/// else is a pedestrian: people are two to three times taller than wide, and a blob cannot tell
/// a cyclist from a pedestrian. The thresholds are in pixels, so they depend on the camera's
/// distance; the defaults suit a 768 × 576 camera some 10–30 m away. Score: the region's fill
/// ratio (foreground pixels / box pixels).
pub fn detections_from_regions(
    params: &MotionParams,
    regions: &[ForegroundRegion],
) -> Vec<Detection> {
    regions
        .iter()
        .filter(|r| r.area_px >= params.min_area_px)
        .map(|r| {
            let box_px = r.width_px * r.height_px;
            let class = if r.width_px >= params.vehicle_min_aspect * r.height_px
                && box_px >= params.vehicle_min_box_px
            {
                if box_px >= params.heavy_min_box_px {
                    RoadUserClass::HeavyVehicle
                } else {
                    RoadUserClass::Vehicle
                }
            } else {
                RoadUserClass::Pedestrian
            };
            Detection {
                class,
                score: r.fill_ratio(),
                left_px: r.left_px,
                top_px: r.top_px,
                width_px: r.width_px,
                height_px: r.height_px,
            }
        })
        .collect()
}

/// A [`Detector`] from background subtraction alone, for when no CNN model is given. It owns a
/// background model, so it must see **every** frame in order (call `detect` on each), or the
/// model learns from a sparser sequence than intended.
#[derive(Debug)]
pub struct MotionDetector {
    refiner: Refiner,
    params: MotionParams,
}

impl MotionDetector {
    /// A motion detector with its own background model.
    pub fn new(refine: RefineParams, params: MotionParams) -> Result<MotionDetector> {
        Ok(MotionDetector {
            refiner: Refiner::new(refine)?,
            params,
        })
    }
}

impl Detector for MotionDetector {
    fn detect(&mut self, frame: &Mat) -> Result<Vec<Detection>> {
        self.refiner.update(frame)?;
        let regions = self.refiner.regions()?;
        Ok(detections_from_regions(&self.params, regions))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(ltwh: [f32; 4]) -> Detection {
        Detection {
            class: RoadUserClass::Pedestrian,
            score: 0.9,
            left_px: ltwh[0],
            top_px: ltwh[1],
            width_px: ltwh[2],
            height_px: ltwh[3],
        }
    }

    fn region(ltwh: [f32; 4]) -> ForegroundRegion {
        ForegroundRegion {
            left_px: ltwh[0],
            top_px: ltwh[1],
            width_px: ltwh[2],
            height_px: ltwh[3],
            area_px: ltwh[2] * ltwh[3] * 0.7,
            mean_flow_px: 2.0,
        }
    }

    #[test]
    fn an_overlapping_region_replaces_the_box_and_a_distant_one_does_not() {
        let params = RefineParams {
            enabled: true,
            ..RefineParams::default()
        };
        let dets = [
            det([100.0, 100.0, 30.0, 70.0]),
            det([400.0, 100.0, 30.0, 70.0]),
        ];
        let regions = [
            region([98.0, 95.0, 34.0, 80.0]),
            region([600.0, 300.0, 30.0, 70.0]),
        ];
        let refined = refine_detections(&params, &dets, &regions);
        assert_eq!(refined[0].left_px, 98.0);
        assert_eq!(refined[0].height_px, 80.0);
        assert_eq!(refined[1], dets[1]);
        let off = RefineParams::default();
        assert_eq!(refine_detections(&off, &dets, &regions), dets.to_vec());
    }

    #[test]
    fn a_region_shared_by_two_detections_replaces_neither() {
        let params = RefineParams {
            enabled: true,
            overlap: OverlapMeasure::RegionCoverage,
            min_overlap: 0.3,
            ..RefineParams::default()
        };
        let dets = [
            det([100.0, 100.0, 30.0, 70.0]),
            det([125.0, 100.0, 30.0, 70.0]),
        ];
        let regions = [region([100.0, 100.0, 55.0, 70.0])];
        assert_eq!(refine_detections(&params, &dets, &regions), dets.to_vec());
    }

    #[test]
    fn region_coverage_is_the_share_of_the_region_inside_the_box() {
        let o = overlap(
            OverlapMeasure::RegionCoverage,
            [0.0, 0.0, 100.0, 100.0],
            [50.0, 0.0, 100.0, 100.0],
        );
        assert!((o - 0.5).abs() < 1e-6);
    }

    #[test]
    fn wide_large_regions_are_vehicles_and_tall_ones_pedestrians() {
        let params = MotionParams::default();
        let regions = [
            region([0.0, 0.0, 30.0, 80.0]),
            region([0.0, 0.0, 120.0, 60.0]),
            region([0.0, 0.0, 400.0, 150.0]),
        ];
        let classes: Vec<RoadUserClass> = detections_from_regions(&params, &regions)
            .iter()
            .map(|d| d.class)
            .collect();
        assert_eq!(
            classes,
            vec![
                RoadUserClass::Pedestrian,
                RoadUserClass::Vehicle,
                RoadUserClass::HeavyVehicle
            ]
        );
    }
}
