//! Camera and point correspondence (thesis 3.4): which cameras see a ground point, the
//! epipolar search segment restricted by the circle of radius d·θ on the top-down plane, and
//! each view's ground-position uncertainty.

use crosswatch_geometry::{
    CameraModel, epipolar_line, fundamental_matrix, viewing_direction_on_ground,
};
use crosswatch_schema::RoadUserClass;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use crate::FusionCamera;
use crate::error::{FusionError, Result};

/// Closest distance (m) in front of a camera that a search segment may reach.
const MIN_DEPTH_M: f64 = 0.1;
/// At most this many pixel samples along one search segment.
const MAX_SEGMENT_SAMPLES: usize = 4096;

/// The cameras that see a ground point (x, y, 0): it lies in front of the camera, projects
/// inside the image (widened by `margin_px`) and maps back to itself (a point far outside
/// the field of view can fold back into the image through the distortion polynomial).
pub fn cameras_seeing_ground(
    cameras: &[FusionCamera],
    ground_m: [f64; 2],
    margin_px: f64,
) -> Vec<usize> {
    (0..cameras.len())
        .filter(|&i| sees_ground(&cameras[i], ground_m, margin_px))
        .collect()
}

/// Whether one camera sees a ground point (see [`cameras_seeing_ground`]).
pub fn sees_ground(camera: &FusionCamera, ground_m: [f64; 2], margin_px: f64) -> bool {
    let point_in_world = [ground_m[0], ground_m[1], 0.0];
    if camera.model.point_in_camera(point_in_world)[2] <= MIN_DEPTH_M {
        return false;
    }
    let Some(pixel_px) = camera.model.project(point_in_world) else {
        return false;
    };
    let [w, h] = [
        f64::from(camera.image_size_px[0]),
        f64::from(camera.image_size_px[1]),
    ];
    let inside = pixel_px[0] >= -margin_px
        && pixel_px[0] <= w + margin_px
        && pixel_px[1] >= -margin_px
        && pixel_px[1] <= h + margin_px;
    if !inside {
        return false;
    }
    // Reject fold-back through the distortion polynomial: the pixel must map back.
    match camera.model.pixel_to_ground(pixel_px) {
        Ok(back) => (back[0] - ground_m[0]).hypot(back[1] - ground_m[1]) < 1e-3,
        Err(_) => false,
    }
}

/// `image_from_ground` of a camera for undistorted pixels: `K · [r1 r2 t]`, mapping a
/// homogeneous ground point (x, y, 1) to a homogeneous undistorted pixel.
pub fn image_from_ground(camera: &CameraModel) -> Matrix3<f64> {
    let p = camera.projection_matrix();
    Matrix3::from_columns(&[
        p.column(0).into_owned(),
        p.column(1).into_owned(),
        p.column(3).into_owned(),
    ])
}

/// The part of an epipolar line that the point correspondence searches, on the ground plane
/// and in the second camera's image.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchSegment {
    /// The epipolar line in the second camera, on undistorted pixels (`a·u + b·v + c = 0`,
    /// `a² + b² = 1`).
    pub line_px: [f64; 3],
    /// The warped line l̂ on the ground plane (`a·x + b·y + c = 0`, `a² + b² = 1`, metres).
    pub line_on_ground: [f64; 3],
    /// The warped point x̂: the ground point of the first camera's decision point.
    pub point_on_ground_m: [f64; 2],
    /// d: distance of x̂ to l̂, in metres.
    pub d_m: f64,
    /// The search radius around x̂: max(d·θ, floor), in metres.
    pub radius_m: f64,
    /// The segment of l̂ inside the circle (clipped to the part in front of the second
    /// camera), ground endpoints in metres.
    pub ground_endpoints_m: [[f64; 2]; 2],
    /// The segment back-projected into the second camera: sample pixels of the recorded
    /// (distorted) image, about one pixel apart, inside the image.
    pub samples_px: Vec<[f64; 2]>,
}

/// The epipolar search segment in camera `second` for a decision point of camera `first`
/// (thesis 3.4): the epipolar line l of the point in `second`, warped to the top-down plane
/// (l̂ = Gᵀ·l with G = `image_from_ground` of `second`), d = distance of the warped point x̂
/// to l̂, and the part of l̂ inside the circle of radius max(d·θ, `min_radius_m`) around x̂,
/// back-projected into `second`.
///
/// `Ok(None)` when the circle misses l̂ or the segment lies behind `second`. Errors when the
/// pixel cannot be mapped (above the horizon, at the epipole, outside the distortion model).
pub fn epipolar_search_segment(
    first: &FusionCamera,
    second: &FusionCamera,
    decision_point_px: [f64; 2],
    theta: f64,
    min_radius_m: f64,
) -> Result<Option<SearchSegment>> {
    let geometry = |what: &str, camera: &FusionCamera| {
        let what = what.to_string();
        let camera_id = camera.camera_id.clone();
        move |source| FusionError::Geometry {
            camera_id,
            what,
            source,
        }
    };
    let point_on_ground_m = first
        .model
        .pixel_to_ground(decision_point_px)
        .map_err(geometry("decision point to ground", first))?;
    let undistorted_px = first
        .model
        .undistort_pixel(decision_point_px)
        .map_err(geometry("undistorting the decision point", first))?;
    let f = fundamental_matrix(&first.model, &second.model);
    let line_px = epipolar_line(&f, undistorted_px).map_err(geometry(
        &format!("epipolar line in {}", second.camera_id),
        first,
    ))?;
    let g = image_from_ground(&second.model);
    let l = g.transpose() * Vector3::from(line_px);
    let norm = l[0].hypot(l[1]);
    if norm <= f64::EPSILON * l.norm() || norm == 0.0 {
        return Ok(None);
    }
    let line_on_ground = [l[0] / norm, l[1] / norm, l[2] / norm];
    let [a, b, c] = line_on_ground;
    let [x, y] = point_on_ground_m;
    let signed_m = a * x + b * y + c;
    let d_m = signed_m.abs();
    let radius_m = (d_m * theta).max(min_radius_m);
    if radius_m <= d_m {
        return Ok(None);
    }
    let foot = [x - signed_m * a, y - signed_m * b];
    let direction = [-b, a];
    let half_m = (radius_m * radius_m - d_m * d_m).sqrt();
    // Clip s ∈ [−half, half] to depth ≥ MIN_DEPTH_M in `second`: depth is affine in s.
    let depth = |s: f64| {
        second
            .model
            .point_in_camera([foot[0] + s * direction[0], foot[1] + s * direction[1], 0.0])[2]
    };
    let (depth0, slope) = (depth(0.0), depth(1.0) - depth(0.0));
    let (mut s_min, mut s_max) = (-half_m, half_m);
    if slope.abs() < 1e-12 {
        if depth0 < MIN_DEPTH_M {
            return Ok(None);
        }
    } else {
        let s_at_min = (MIN_DEPTH_M - depth0) / slope;
        if slope > 0.0 {
            s_min = s_min.max(s_at_min);
        } else {
            s_max = s_max.min(s_at_min);
        }
    }
    if s_min >= s_max {
        return Ok(None);
    }
    let at = |s: f64| [foot[0] + s * direction[0], foot[1] + s * direction[1]];
    let ground_endpoints_m = [at(s_min), at(s_max)];
    let samples_px = sample_segment(second, ground_endpoints_m);
    Ok(Some(SearchSegment {
        line_px,
        line_on_ground,
        point_on_ground_m,
        d_m,
        radius_m,
        ground_endpoints_m,
        samples_px,
    }))
}

/// Pixels about one undistorted pixel apart along the image of a ground segment (a straight
/// line in undistorted pixels), distorted into the recorded image, inside the image.
fn sample_segment(camera: &FusionCamera, ground_endpoints_m: [[f64; 2]; 2]) -> Vec<[f64; 2]> {
    let project = |g: [f64; 2]| camera.model.project_undistorted([g[0], g[1], 0.0]);
    let (Some(start), Some(end)) = (
        project(ground_endpoints_m[0]),
        project(ground_endpoints_m[1]),
    ) else {
        return Vec::new();
    };
    let length_px = (end[0] - start[0]).hypot(end[1] - start[1]);
    let steps = (length_px.ceil() as usize).clamp(1, MAX_SEGMENT_SAMPLES - 1);
    let [w, h] = [
        f64::from(camera.image_size_px[0]),
        f64::from(camera.image_size_px[1]),
    ];
    (0..=steps)
        .filter_map(|i| {
            let s = i as f64 / steps as f64;
            camera.model.distort_pixel([
                start[0] + s * (end[0] - start[0]),
                start[1] + s * (end[1] - start[1]),
            ])
        })
        .filter(|p| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= w - 1.0 && p[1] <= h - 1.0)
        .collect()
}

/// The covariance (m²) of the ground point of a pixel whose position has isotropic standard
/// deviation `pixel_std_px`: `J·σ²·Jᵀ` with J = ∂ground/∂pixel by central differences. It
/// grows with distance and with obliqueness (along the viewing direction).
pub fn ground_covariance(
    camera: &FusionCamera,
    pixel_px: [f64; 2],
    pixel_std_px: f64,
) -> Result<Matrix2<f64>> {
    const STEP_PX: f64 = 0.5;
    let map = |p: [f64; 2]| {
        camera
            .model
            .pixel_to_ground(p)
            .map_err(|source| FusionError::Geometry {
                camera_id: camera.camera_id.clone(),
                what: format!(
                    "ground uncertainty at ({:.1}, {:.1}) px",
                    pixel_px[0], pixel_px[1]
                ),
                source,
            })
    };
    let [u, v] = pixel_px;
    let (du_plus, du_minus) = (map([u + STEP_PX, v])?, map([u - STEP_PX, v])?);
    let (dv_plus, dv_minus) = (map([u, v + STEP_PX])?, map([u, v - STEP_PX])?);
    let j = Matrix2::new(
        (du_plus[0] - du_minus[0]) / (2.0 * STEP_PX),
        (dv_plus[0] - dv_minus[0]) / (2.0 * STEP_PX),
        (du_plus[1] - du_minus[1]) / (2.0 * STEP_PX),
        (dv_plus[1] - dv_minus[1]) / (2.0 * STEP_PX),
    );
    Ok(j * j.transpose() * (pixel_std_px * pixel_std_px))
}

/// The covariance (px²) of the image of a ground point whose ground covariance is
/// `covariance_m2`, in a camera (through its ground → image Jacobian, by central
/// differences); `None` when the point does not project.
pub(crate) fn pixel_covariance_of_ground(
    model: &CameraModel,
    ground_m: [f64; 2],
    covariance_m2: &[[f64; 2]; 2],
) -> Option<Matrix2<f64>> {
    const STEP_M: f64 = 0.05;
    let [x, y] = ground_m;
    let at = |gx: f64, gy: f64| model.project([gx, gy, 0.0]);
    let (xp, xm) = (at(x + STEP_M, y)?, at(x - STEP_M, y)?);
    let (yp, ym) = (at(x, y + STEP_M)?, at(x, y - STEP_M)?);
    let j = Matrix2::new(
        (xp[0] - xm[0]) / (2.0 * STEP_M),
        (yp[0] - ym[0]) / (2.0 * STEP_M),
        (xp[1] - xm[1]) / (2.0 * STEP_M),
        (yp[1] - ym[1]) / (2.0 * STEP_M),
    );
    let c = Matrix2::new(
        covariance_m2[0][0],
        covariance_m2[0][1],
        covariance_m2[1][0],
        covariance_m2[1][1],
    );
    Some(j * c * j.transpose())
}

/// The footprint centre of a road user whose near edge, seen from `camera`, is the ground
/// point `near_m` (its box's decision point on the ground): `near_m` moved `half_depth_m`
/// further along the camera's viewing direction, with the covariance that
/// `half_depth_std_m` adds along that direction (m²).
pub fn footprint_centre(
    camera: &CameraModel,
    near_m: [f64; 2],
    half_depth_m: f64,
    half_depth_std_m: f64,
) -> ([f64; 2], Matrix2<f64>) {
    match viewing_direction_on_ground(camera, near_m) {
        Some([ux, uy]) => {
            let u = Vector2::new(ux, uy);
            (
                [near_m[0] + half_depth_m * ux, near_m[1] + half_depth_m * uy],
                u * u.transpose() * half_depth_std_m.powi(2),
            )
        }
        None => (near_m, Matrix2::identity() * half_depth_std_m.powi(2)),
    }
}

/// A box's size in metres at the ground point `near_m` of its decision point (see
/// [`box_size_m`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxSize {
    /// Width across the camera's viewing direction, metres.
    pub width_m: f64,
    /// Height as a vertical extent standing at `near_m`, metres; a road user's top seen
    /// from above adds its depth × `tan_elevation`.
    pub height_m: f64,
    /// Tangent of the angle under which the camera looks down at `near_m`.
    pub tan_elevation: f64,
}

/// The metric size of a box whose decision point is on the ground at `near_m`. `None` when
/// the scale cannot be measured there (the point at the camera's foot, or projections
/// behind the camera).
pub fn box_size_m(
    camera: &CameraModel,
    near_m: [f64; 2],
    width_px: f64,
    height_px: f64,
) -> Option<BoxSize> {
    let [ux, uy] = viewing_direction_on_ground(camera, near_m)?;
    let [cx, cy, cz] = camera.centre_in_world();
    let (across_x, across_y) = (-uy, ux);
    let at = |dx: f64, dy: f64, z: f64| camera.project([near_m[0] + dx, near_m[1] + dy, z]);
    let left = at(-0.5 * across_x, -0.5 * across_y, 0.0)?;
    let right = at(0.5 * across_x, 0.5 * across_y, 0.0)?;
    let foot = at(0.0, 0.0, 0.0)?;
    let head = at(0.0, 0.0, 1.0)?;
    let across_px_per_m = (right[0] - left[0]).hypot(right[1] - left[1]);
    let up_px_per_m = (head[0] - foot[0]).hypot(head[1] - foot[1]);
    (across_px_per_m > 1e-9 && up_px_per_m > 1e-9).then(|| BoxSize {
        width_m: width_px / across_px_per_m,
        height_m: height_px / up_px_per_m,
        tan_elevation: cz / (near_m[0] - cx).hypot(near_m[1] - cy),
    })
}

/// A road user's class from its box's metric size ([`box_size_m`]), for detectors that
/// cannot tell classes apart (motion blobs). Narrower than 1.1 m across the view: a
/// pedestrian (a cyclist seen end-on too: a blob cannot tell them apart). Wider: a heavy
/// vehicle when at least 5.2 m wide (more than a car's 4.5 × 1.8 m diagonal), or taller than
/// a car can look (1.5 m plus its longest depth, 4.85 m, seen from above, plus 0.3 m); else
/// a vehicle (a cyclist seen side-on too).
pub fn class_by_size(size: BoxSize) -> RoadUserClass {
    const CAR_TALLEST_M: f64 = 1.8;
    const CAR_DEEPEST_M: f64 = 4.85;
    if size.width_m < 1.1 {
        RoadUserClass::Pedestrian
    } else if size.width_m >= 5.2
        || size.height_m > CAR_TALLEST_M + CAR_DEEPEST_M * size.tan_elevation
    {
        RoadUserClass::HeavyVehicle
    } else {
        RoadUserClass::Vehicle
    }
}
