//! Parameters of the per-frame fusion ([`FusionParams`]).

use crosswatch_schema::RoadUserClass;

use crate::error::{FusionError, Result};

/// Index of a class in [`RoadUserClass::ALL`] (pedestrian, cyclist, vehicle, heavy vehicle):
/// the order of every per-class array of this crate.
pub fn class_index(class: RoadUserClass) -> usize {
    match class {
        RoadUserClass::Pedestrian => 0,
        RoadUserClass::Cyclist => 1,
        RoadUserClass::Vehicle => 2,
        RoadUserClass::HeavyVehicle => 3,
    }
}

/// Default θ per class (pedestrian, cyclist, vehicle, heavy vehicle). The thesis's Table 3.4
/// gives θ between 5 and 30 per camera and class; larger road users get the larger values
/// because their decision points differ more between views.
pub const DEFAULT_THETA_BY_CLASS: [f64; 4] = [5.0, 10.0, 20.0, 30.0];

/// Typical footprint length and width (m) per class: pedestrian 0.5 × 0.5, cyclist
/// 1.8 × 0.6, vehicle 4.5 × 1.8, heavy vehicle 10 × 2.5.
pub const TYPICAL_FOOTPRINT_M: [[f64; 2]; 4] = [[0.5, 0.5], [1.8, 0.6], [4.5, 1.8], [10.0, 2.5]];

/// Typical height (m) per class: pedestrian 1.75, cyclist (rider on the bike) 1.7,
/// vehicle 1.5, heavy vehicle 3.2 — the top of a road user's box above its footprint.
pub const TYPICAL_HEIGHT_M: [f64; 4] = [1.75, 1.7, 1.5, 3.2];

/// Parameters of [`crate::fuse_frame`]. Per-class arrays are in [`RoadUserClass::ALL`] order
/// (see [`class_index`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FusionParams {
    /// The reference camera (C1 of the thesis): its observations seed the fused points first;
    /// the other cameras follow in index order and seed points for what C1 does not see.
    pub reference_camera: usize,
    /// θ per class, used for every camera without an entry in `theta_by_camera`.
    pub theta_by_class: [f64; 4],
    /// θ per camera (index = camera) and class, overriding `theta_by_class`; may be shorter
    /// than the camera list or empty.
    pub theta_by_camera: Vec<Option<[f64; 4]>>,
    /// Floor of the search radius d·θ on the ground plane, in metres, per class. With one
    /// consistent calibration the warped point x̂ lies on the warped epipolar line (d ≈ 0),
    /// so without a floor the search segment would collapse; d·θ only exceeds the floor
    /// when the per-camera ground maps disagree (independently fitted homographies).
    pub min_search_radius_m: [f64; 4],
    /// Side α of the square NCC template, in pixels (odd; the template is centred on the
    /// decision point).
    pub template_size_px: usize,
    /// Lowest normalised cross-correlation accepted as a match along the epipolar segment.
    pub ncc_min: f64,
    /// How far (px) a candidate's decision point may lie from the NCC peak, plus
    /// `ncc_match_gate_height_fraction` × its box height.
    pub ncc_match_gate_px: f64,
    /// See `ncc_match_gate_px`.
    pub ncc_match_gate_height_fraction: f64,
    /// Ground gate per class: how far (m) a candidate's ground point may lie from the
    /// current fused position of a point.
    pub ground_gate_m: [f64; 4],
    /// Epipolar gate: how far (px) a candidate's decision point may lie from the epipolar
    /// line of each member of a point, plus `epipolar_gate_height_fraction` × its box height.
    pub epipolar_gate_px: f64,
    /// See `epipolar_gate_px`.
    pub epipolar_gate_height_fraction: f64,
    /// Camera pairs with a shorter baseline (m) have no usable epipolar geometry (CVLab1 and
    /// CVLab4 of Wildtrack share a mast): they are matched on the ground plane only.
    pub min_baseline_m: f64,
    /// Added to the matching cost of a candidate of another class (costs are ≈ 0–2 within
    /// the gates).
    pub class_mismatch_cost: f64,
    /// How far (px) outside the image a ground point may project and still count as seen
    /// by a camera (a box cut by the frame edge has its decision point on the edge).
    pub image_margin_px: f64,
    /// Standard deviation of a decision point, in pixels: `decision_point_std_px` +
    /// `decision_point_std_height_fraction` × box height. Propagated through each camera's
    /// pixel → ground map into that view's ground covariance.
    pub decision_point_std_px: f64,
    /// See `decision_point_std_px`.
    pub decision_point_std_height_fraction: f64,
    /// Isotropic ground standard deviation (m) added to every view (the decision points of
    /// two views are not the same physical point of the road user).
    pub ground_std_floor_m: f64,
    /// Decision-point standard deviation multiplier for a box whose bottom touches the
    /// image's lower edge (the feet are cut off, the decision point is too high).
    pub clipped_box_std_factor: f64,
    /// Decision-point standard deviation multiplier for a box whose bottom lies inside a box
    /// of the same camera whose bottom is lower: a nearer road user stands in front of the
    /// feet, and a detector trained on boxes of what is visible (COCO) ends the box a little
    /// above them, or between the two. Default 2, chosen on the `multiview` bench (1, 2, 3
    /// and 10 tried on seeds 1–8 of its three cases; docs/bench.md).
    pub hidden_bottom_std_factor: f64,
    /// How far (m) a road user's footprint centre lies beyond its decision point, along the
    /// camera's viewing direction on the ground, per class. The bottom centre of a box is
    /// the near edge of the footprint as seen from that camera, so two cameras on opposite
    /// sides of a bus see ground points 10 m apart; moving each view's ground point by half
    /// the footprint's depth makes every view estimate the same point, the footprint centre
    /// (what a road user's position means in the log, single-camera runs included).
    /// Defaults: [`RoadUserClass::footprint_half_depth_m`], the one home of the values.
    /// Zeros give the thesis's plain decision point.
    pub footprint_half_depth_m: [f64; 4],
    /// Standard deviation (m) of `footprint_half_depth_m` per class (over headings and
    /// sizes), added to each view's ground covariance along its viewing direction.
    pub footprint_half_depth_std_m: [f64; 4],
    /// Footprint length and width (m) per class. For an elongated class (length > width)
    /// whose heading is known ([`crate::Observation::heading_rad`]), the half depth along a
    /// view at angle φ to the heading is (L·|cos φ| + W·|sin φ|)/2 instead of
    /// `footprint_half_depth_m`, with half its standard deviation.
    pub footprint_m: [[f64; 2]; 4],
    /// Replace each observation's class by one from its metric size on the ground (see
    /// [`crate::class_by_size`]): for detectors whose classes come from pixel sizes (the
    /// motion detector), whose thresholds cannot suit every distance and camera.
    pub classify_by_size: bool,
    /// Standard deviation (px) of a camera's calibration against its image, for every camera
    /// without an entry in `calibration_std_by_camera_px`: where the calibration puts a
    /// ground point's image, against where the camera images it. Real calibrations disagree
    /// with their images by a few pixels (Wildtrack's boxes against its calibrations: 3–15
    /// px), which is metres on the ground at the far side of a site. Propagated, like the
    /// decision point's, through each camera's pixel → ground map into that view's ground
    /// covariance, and added to the epipolar gate. 0 trusts the calibrations exactly.
    pub calibration_std_px: f64,
    /// Per camera (index = camera) override of `calibration_std_px`, e.g. once the camera's
    /// calibration has been aligned to the others ([`crate::Fuser`]); may be shorter than
    /// the camera list or empty.
    pub calibration_std_by_camera_px: Vec<Option<f64>>,
    /// Ground gate in standard deviations: a candidate whose ground point lies within this
    /// Mahalanobis distance of a fused point (under the sum of both covariances) passes even
    /// beyond `ground_gate_m` (3 ≈ 99 % for two degrees of freedom).
    pub ground_gate_sigma: f64,
    /// A camera contradicts a fused point ([`crate::FusedPoint::contradicted_by`]) when
    /// none of its boxes comes within this many standard deviations of where the road user
    /// would appear in its image.
    pub contradiction_gate_sigma: f64,
}

impl Default for FusionParams {
    fn default() -> Self {
        FusionParams {
            reference_camera: 0,
            theta_by_class: DEFAULT_THETA_BY_CLASS,
            theta_by_camera: Vec::new(),
            min_search_radius_m: [1.0, 1.5, 3.0, 4.0],
            template_size_px: 21,
            ncc_min: 0.6,
            ncc_match_gate_px: 10.0,
            ncc_match_gate_height_fraction: 0.1,
            ground_gate_m: [1.0, 1.5, 3.0, 4.0],
            epipolar_gate_px: 10.0,
            epipolar_gate_height_fraction: 0.1,
            min_baseline_m: 0.5,
            class_mismatch_cost: 0.5,
            image_margin_px: 20.0,
            decision_point_std_px: 2.0,
            decision_point_std_height_fraction: 0.02,
            ground_std_floor_m: 0.05,
            clipped_box_std_factor: 10.0,
            hidden_bottom_std_factor: 2.0,
            footprint_half_depth_m: RoadUserClass::ALL.map(RoadUserClass::footprint_half_depth_m),
            footprint_half_depth_std_m: [0.05, 0.25, 0.5, 1.2],
            footprint_m: TYPICAL_FOOTPRINT_M,
            classify_by_size: false,
            calibration_std_px: 10.0,
            calibration_std_by_camera_px: Vec::new(),
            ground_gate_sigma: 3.0,
            contradiction_gate_sigma: 2.0,
        }
    }
}

impl FusionParams {
    /// θ of a camera and class.
    pub fn theta(&self, camera: usize, class: RoadUserClass) -> f64 {
        let by_class = self
            .theta_by_camera
            .get(camera)
            .copied()
            .flatten()
            .unwrap_or(self.theta_by_class);
        by_class[class_index(class)]
    }

    /// The calibration standard deviation (px) of a camera (see
    /// [`FusionParams::calibration_std_px`]).
    pub fn calibration_std(&self, camera: usize) -> f64 {
        self.calibration_std_by_camera_px
            .get(camera)
            .copied()
            .flatten()
            .unwrap_or(self.calibration_std_px)
    }

    /// Checks every value against its domain and the reference camera against the number
    /// of cameras.
    pub fn validate(&self, camera_count: usize) -> Result<()> {
        if self.reference_camera >= camera_count {
            return Err(FusionError::invalid_parameter(
                "reference_camera",
                format!(
                    "camera index {} but there are {camera_count} cameras",
                    self.reference_camera
                ),
            ));
        }
        let positive = |name: &str, value: f64| -> Result<()> {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(FusionError::invalid_parameter(
                    name,
                    format!("must be finite and > 0, got {value}"),
                ))
            }
        };
        let non_negative = |name: &str, value: f64| -> Result<()> {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(FusionError::invalid_parameter(
                    name,
                    format!("must be finite and ≥ 0, got {value}"),
                ))
            }
        };
        for (i, class) in RoadUserClass::ALL.iter().enumerate() {
            positive(&format!("theta_by_class[{class}]"), self.theta_by_class[i])?;
            positive(
                &format!("min_search_radius_m[{class}]"),
                self.min_search_radius_m[i],
            )?;
            positive(&format!("ground_gate_m[{class}]"), self.ground_gate_m[i])?;
            non_negative(
                &format!("footprint_half_depth_m[{class}]"),
                self.footprint_half_depth_m[i],
            )?;
            non_negative(
                &format!("footprint_half_depth_std_m[{class}]"),
                self.footprint_half_depth_std_m[i],
            )?;
            positive(
                &format!("footprint_m[{class}] length"),
                self.footprint_m[i][0],
            )?;
            positive(
                &format!("footprint_m[{class}] width"),
                self.footprint_m[i][1],
            )?;
            for (camera, row) in self.theta_by_camera.iter().enumerate() {
                if let Some(row) = row {
                    positive(&format!("theta_by_camera[{camera}][{class}]"), row[i])?;
                }
            }
        }
        if self.template_size_px < 3 || self.template_size_px.is_multiple_of(2) {
            return Err(FusionError::invalid_parameter(
                "template_size_px",
                format!("must be odd and ≥ 3, got {}", self.template_size_px),
            ));
        }
        if !(-1.0..=1.0).contains(&self.ncc_min) {
            return Err(FusionError::invalid_parameter(
                "ncc_min",
                format!("must be in [-1, 1], got {}", self.ncc_min),
            ));
        }
        positive("ncc_match_gate_px", self.ncc_match_gate_px)?;
        non_negative(
            "ncc_match_gate_height_fraction",
            self.ncc_match_gate_height_fraction,
        )?;
        positive("epipolar_gate_px", self.epipolar_gate_px)?;
        non_negative(
            "epipolar_gate_height_fraction",
            self.epipolar_gate_height_fraction,
        )?;
        non_negative("min_baseline_m", self.min_baseline_m)?;
        non_negative("class_mismatch_cost", self.class_mismatch_cost)?;
        non_negative("image_margin_px", self.image_margin_px)?;
        positive("decision_point_std_px", self.decision_point_std_px)?;
        non_negative(
            "decision_point_std_height_fraction",
            self.decision_point_std_height_fraction,
        )?;
        non_negative("ground_std_floor_m", self.ground_std_floor_m)?;
        non_negative("calibration_std_px", self.calibration_std_px)?;
        for (camera, std_px) in self.calibration_std_by_camera_px.iter().enumerate() {
            if let Some(std_px) = std_px {
                non_negative(&format!("calibration_std_by_camera_px[{camera}]"), *std_px)?;
            }
        }
        positive("ground_gate_sigma", self.ground_gate_sigma)?;
        positive("contradiction_gate_sigma", self.contradiction_gate_sigma)?;
        if !(self.clipped_box_std_factor.is_finite() && self.clipped_box_std_factor >= 1.0) {
            return Err(FusionError::invalid_parameter(
                "clipped_box_std_factor",
                format!("must be ≥ 1, got {}", self.clipped_box_std_factor),
            ));
        }
        if !(self.hidden_bottom_std_factor.is_finite() && self.hidden_bottom_std_factor >= 1.0) {
            return Err(FusionError::invalid_parameter(
                "hidden_bottom_std_factor",
                format!("must be ≥ 1, got {}", self.hidden_bottom_std_factor),
            ));
        }
        Ok(())
    }
}
