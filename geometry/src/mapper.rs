//! One interface over every calibration kind: image pixel ↔ ground-plane metres.

use crate::camera::CameraModel;
use crate::error::{GeometryError, Result, fmt_px};
use crate::homography::Homography;
use crate::tsai::TsaiModel;

/// The decision point of a box (thesis eq 5.2 with α = 1, β = 2): its bottom centre
/// `(left + width/2, top + height)`, in pixels.
pub fn bottom_centre_px(left_px: f64, top_px: f64, width_px: f64, height_px: f64) -> [f64; 2] {
    [left_px + 0.5 * width_px, top_px + height_px]
}

/// A camera's image ↔ ground-plane (z = 0, metres) map, whatever its calibration.
///
/// Pixels are those of the recorded (distorted) image for `Camera` and `Tsai`; for
/// `Homography` they are whatever image the homography was fitted on.
#[derive(Debug, Clone, PartialEq)]
pub enum GroundMapper {
    /// A `world_from_image` homography (pixels → metres).
    Homography(Homography),
    /// A calibrated pinhole camera with OpenCV distortion.
    Camera(CameraModel),
    /// A Tsai camera (PETS 2009).
    Tsai(TsaiModel),
}

impl GroundMapper {
    /// A short name of the calibration kind: `homography`, `pinhole` or `tsai`.
    pub fn kind(&self) -> &'static str {
        match self {
            GroundMapper::Homography(_) => "homography",
            GroundMapper::Camera(_) => "pinhole",
            GroundMapper::Tsai(_) => "tsai",
        }
    }

    /// The full camera model of the calibration (pinhole and Tsai); `None` for a homography,
    /// which knows the ground plane only.
    pub fn camera_model(&self) -> Option<&CameraModel> {
        match self {
            GroundMapper::Homography(_) => None,
            GroundMapper::Camera(c) => Some(c),
            GroundMapper::Tsai(t) => Some(t.camera_model()),
        }
    }

    /// Maps an image pixel to the ground, in metres. Errors for pixels on or above the
    /// horizon (camera models: "maps behind the camera"; a homography only detects the
    /// horizon line itself).
    pub fn pixel_to_ground(&self, pixel_px: [f64; 2]) -> Result<[f64; 2]> {
        match self {
            GroundMapper::Homography(h) => h.apply(pixel_px),
            GroundMapper::Camera(c) => c.pixel_to_ground(pixel_px),
            GroundMapper::Tsai(t) => t.pixel_to_ground(pixel_px),
        }
    }

    /// Maps a ground point in metres to an image pixel. Errors when the point is behind the
    /// camera.
    pub fn ground_to_pixel(&self, point_on_ground_m: [f64; 2]) -> Result<[f64; 2]> {
        match self {
            GroundMapper::Homography(h) => h.apply_inverse(point_on_ground_m),
            GroundMapper::Camera(c) => c.ground_to_pixel(point_on_ground_m).ok_or_else(|| {
                GeometryError::BehindCamera(format!(
                    "ground point ({:.3}, {:.3}) m",
                    point_on_ground_m[0], point_on_ground_m[1]
                ))
            }),
            GroundMapper::Tsai(t) => t.ground_to_pixel(point_on_ground_m),
        }
    }

    /// Maps a box's decision point ([`bottom_centre_px`]) to the ground, in metres.
    pub fn box_to_ground(
        &self,
        left_px: f64,
        top_px: f64,
        width_px: f64,
        height_px: f64,
    ) -> Result<[f64; 2]> {
        let point = bottom_centre_px(left_px, top_px, width_px, height_px);
        self.pixel_to_ground(point).map_err(|e| match e {
            GeometryError::NonFinite(_) => {
                GeometryError::NonFinite(format!("box decision point {}", fmt_px(point)))
            }
            other => other,
        })
    }
}
