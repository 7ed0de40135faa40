//! Two-camera (and multi-camera) geometry: relative pose, essential and fundamental
//! matrices, epipolar lines and linear (DLT) triangulation (thesis 3.4).
//!
//! Convention: for a world point seen at `x1` in the first camera and `x2` in the second,
//! `x2ᵀ · E · x1 = 0` on ideal normalised coordinates and `x2ᵀ · F · x1 = 0` on
//! **undistorted** pixels (homogeneous). Undistort real pixels with
//! [`CameraModel::undistort_pixel`] before using `F`.

use nalgebra::{Matrix3, Rotation3, Vector3, Vector4};

use crate::camera::CameraModel;
use crate::error::{GeometryError, Result, ensure_finite};

/// The pose of the second camera relative to the first: `second_from_first`, so that
/// `point_in_second = R · point_in_first + t` (t in metres).
pub fn relative_pose(first: &CameraModel, second: &CameraModel) -> (Rotation3<f64>, Vector3<f64>) {
    let r1 = first.rotation_camera_from_world();
    let r2 = second.rotation_camera_from_world();
    let rotation_second_from_first = r2 * r1.inverse();
    let translation_second_from_first_m = second.translation_camera_from_world_m()
        - rotation_second_from_first * first.translation_camera_from_world_m();
    (rotation_second_from_first, translation_second_from_first_m)
}

/// The essential matrix `E = [t]ₓ · R` of `second_from_first`, for normalised coordinates.
/// Its scale is that of the baseline in metres.
pub fn essential_matrix(first: &CameraModel, second: &CameraModel) -> Matrix3<f64> {
    let (rotation, translation_m) = relative_pose(first, second);
    translation_m.cross_matrix() * rotation.matrix()
}

/// The fundamental matrix `F = K₂⁻ᵀ · E · K₁⁻¹`, for undistorted pixels, normalised to unit
/// Frobenius norm.
pub fn fundamental_matrix(first: &CameraModel, second: &CameraModel) -> Matrix3<f64> {
    let f = second.intrinsics().inverse_matrix().transpose()
        * essential_matrix(first, second)
        * first.intrinsics().inverse_matrix();
    let norm = f.norm();
    if norm > 0.0 { f / norm } else { f }
}

/// The epipolar line `l = F · x` in the second image of an (undistorted) pixel of the first,
/// as `(a, b, c)` with `a·u + b·v + c = 0` and `a² + b² = 1`, so that `a·u + b·v + c` is the
/// signed distance in pixels. For the line in the first image of a pixel of the second,
/// pass `Fᵀ`.
///
/// Errors with [`GeometryError::Degenerate`] when the pixel is the epipole (no line).
pub fn epipolar_line(fundamental: &Matrix3<f64>, pixel_px: [f64; 2]) -> Result<[f64; 3]> {
    ensure_finite("fundamental matrix", fundamental.as_slice())?;
    ensure_finite("pixel", &pixel_px)?;
    let l = fundamental * Vector3::new(pixel_px[0], pixel_px[1], 1.0);
    let ab = l[0].hypot(l[1]);
    if ab == 0.0 || ab <= 1e-14 * l.norm() {
        return Err(GeometryError::Degenerate(format!(
            "pixel ({}, {}) is the epipole: it has no epipolar line",
            pixel_px[0], pixel_px[1]
        )));
    }
    Ok([l[0] / ab, l[1] / ab, l[2] / ab])
}

/// Distance in pixels from a pixel to a line `(a, b, c)` (`a·u + b·v + c = 0`; it need not be
/// normalised). The line at infinity (a = b = 0) is infinitely far.
pub fn point_line_distance_px(line: [f64; 3], pixel_px: [f64; 2]) -> f64 {
    let [a, b, c] = line;
    let ab = a.hypot(b);
    if ab == 0.0 {
        return f64::INFINITY;
    }
    (a * pixel_px[0] + b * pixel_px[1] + c).abs() / ab
}

/// Linear (DLT) triangulation of a pixel pair into a world point in metres. The pixels are
/// raw (distorted) image pixels; they are undistorted first.
pub fn triangulate_dlt(
    first: &CameraModel,
    pixel_in_first_px: [f64; 2],
    second: &CameraModel,
    pixel_in_second_px: [f64; 2],
) -> Result<[f64; 3]> {
    triangulate_dlt_views(&[(first, pixel_in_first_px), (second, pixel_in_second_px)])
}

/// Linear (DLT) triangulation from two or more views `(camera, distorted pixel)`.
///
/// Each view contributes the rows `x·P₃ − P₁` and `y·P₃ − P₂` with `P = [R | t]` on
/// undistorted normalised coordinates; the world frame is first centred on the camera
/// centres and scaled to unit spread (for conditioning), the null vector comes from an SVD.
/// Errors: fewer than two views, a pixel that cannot be undistorted, parallel rays (a
/// point at infinity: [`GeometryError::Degenerate`]) or a solution behind one of the
/// cameras ([`GeometryError::BehindCamera`]).
pub fn triangulate_dlt_views(views: &[(&CameraModel, [f64; 2])]) -> Result<[f64; 3]> {
    if views.len() < 2 {
        return Err(GeometryError::TooFewPoints {
            got: views.len(),
            need: 2,
        });
    }
    // Conditioning: world = centroid + scale · local.
    let centres: Vec<Vector3<f64>> = views
        .iter()
        .map(|(camera, _)| Vector3::from(camera.centre_in_world()))
        .collect();
    let centroid = centres.iter().sum::<Vector3<f64>>() / centres.len() as f64;
    let spread = centres.iter().map(|c| (c - centroid).norm()).sum::<f64>() / centres.len() as f64;
    let scale = if spread > 1e-9 { spread } else { 1.0 };

    let mut a = nalgebra::DMatrix::<f64>::zeros(2 * views.len().max(2), 4);
    for (i, (camera, pixel_px)) in views.iter().enumerate() {
        let [x, y] = camera.normalized_from_pixel(*pixel_px)?;
        let r = camera.rotation_camera_from_world().matrix();
        let t = camera.rotation_camera_from_world() * centroid
            + camera.translation_camera_from_world_m();
        // P_local = [scale·R | R·centroid + t]
        let row = |k: usize| {
            Vector4::new(
                scale * r[(k, 0)],
                scale * r[(k, 1)],
                scale * r[(k, 2)],
                t[k],
            )
        };
        let (p1, p2, p3) = (row(0), row(1), row(2));
        for (j, v) in [x * p3 - p1, y * p3 - p2].into_iter().enumerate() {
            let n = v.norm();
            let v = if n > 0.0 { v / n } else { v };
            a.row_mut(2 * i + j).copy_from(&v.transpose());
        }
    }
    let svd = a.try_svd(false, true, f64::EPSILON, 1000).ok_or_else(|| {
        GeometryError::Internal("SVD of the triangulation system did not converge".into())
    })?;
    let v_t = svd
        .v_t
        .ok_or_else(|| GeometryError::Internal("SVD without V".into()))?;
    let h = v_t.row(v_t.nrows() - 1).transpose();
    let h = Vector4::new(h[0], h[1], h[2], h[3]);
    if h[3].abs() < 1e-12 * h.norm() {
        return Err(GeometryError::Degenerate(
            "the rays are parallel: the triangulated point is at infinity".into(),
        ));
    }
    let local = Vector3::new(h[0], h[1], h[2]) / h[3];
    let point_in_world: [f64; 3] = (centroid + scale * local).into();
    ensure_finite("triangulated point", &point_in_world)?;
    for (i, (camera, _)) in views.iter().enumerate() {
        if camera.point_in_camera(point_in_world)[2] <= 0.0 {
            return Err(GeometryError::BehindCamera(format!(
                "the triangulated point ({:.3}, {:.3}, {:.3}) m of view {i}",
                point_in_world[0], point_in_world[1], point_in_world[2]
            )));
        }
    }
    Ok(point_in_world)
}
