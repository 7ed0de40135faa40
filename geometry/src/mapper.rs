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

/// The unit vector on the ground from a camera's foot point (its centre dropped to z = 0)
/// towards a ground point: the direction in which that camera sees the point. `None` for a
/// point at the camera's foot (a camera looking straight down sees no depth there).
pub fn viewing_direction_on_ground(camera: &CameraModel, ground_m: [f64; 2]) -> Option<[f64; 2]> {
    let [cx, cy, _] = camera.centre_in_world();
    let (dx, dy) = (ground_m[0] - cx, ground_m[1] - cy);
    let length_m = dx.hypot(dy);
    (length_m > 1e-9).then(|| [dx / length_m, dy / length_m])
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

    /// The unit vector on the ground in which this camera sees the ground point `ground_m`,
    /// the image of `pixel_px`. A camera model knows its centre
    /// ([`viewing_direction_on_ground`]). A homography knows the ground plane only: the
    /// direction is that of the image's upward column through the pixel, mapped to the
    /// ground. That is exact for a camera without roll at the image's centre column and
    /// turns by about atan(offset / distance to the image of the camera's foot) elsewhere
    /// (≈ 10° at the side of a typical CCTV image); below a steep camera's foot in its
    /// image it points back at the camera, so such a camera needs a full model. `None` when
    /// there is no direction (a point at the camera's foot, a pixel at the horizon).
    pub fn viewing_direction_on_ground(
        &self,
        pixel_px: [f64; 2],
        ground_m: [f64; 2],
    ) -> Option<[f64; 2]> {
        match self.camera_model() {
            Some(model) => viewing_direction_on_ground(model, ground_m),
            None => {
                // One pixel down, not up: a pixel below the horizon has its lower neighbour
                // below it too (the upper one may lie beyond it).
                let nearer_m = self
                    .pixel_to_ground([pixel_px[0], pixel_px[1] + 1.0])
                    .ok()?;
                let (dx, dy) = (ground_m[0] - nearer_m[0], ground_m[1] - nearer_m[1]);
                let length_m = dx.hypot(dy);
                (length_m.is_finite() && length_m > 1e-9).then(|| [dx / length_m, dy / length_m])
            }
        }
    }

    /// Where a road user's position lies on the ground, the one meaning a position has in
    /// the log: the centre of its footprint. `decision_px` is its box's decision point
    /// ([`bottom_centre_px`]), the near edge of the footprint as this camera sees it; the
    /// centre is that point's ground image moved `half_depth_m` further along the camera's
    /// view ([`GroundMapper::viewing_direction_on_ground`]). The class's half depth is
    /// `RoadUserClass::footprint_half_depth_m` (schema). Errors as
    /// [`GroundMapper::pixel_to_ground`]; where the view has no direction, the near point.
    pub fn footprint_centre_m(&self, decision_px: [f64; 2], half_depth_m: f64) -> Result<[f64; 2]> {
        let near_m = self.pixel_to_ground(decision_px)?;
        Ok(
            match self.viewing_direction_on_ground(decision_px, near_m) {
                Some([ux, uy]) => [near_m[0] + half_depth_m * ux, near_m[1] + half_depth_m * uy],
                None => near_m,
            },
        )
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
