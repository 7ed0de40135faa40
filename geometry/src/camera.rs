//! The pinhole camera with a lens model (thesis eqs 3.1–3.3): OpenCV's radial/tangential
//! distortion, or Tsai's one-term radial model in the undistortion direction ([`Lens`]).
//!
//! Frames: the **world** frame is metric (metres) with the ground plane at z = 0; the
//! **camera** frame has its origin at the optical centre, z along the optical axis, x right
//! and y down in the image. `camera_from_world` maps a world point into the camera frame:
//! `point_in_camera = R · point_in_world + t`. **Normalised** image coordinates are
//! (x/z, y/z) of a point in the camera frame; **pixels** are `K · distort(normalised)`,
//! `distort` being the lens's.

use nalgebra::{Isometry3, Matrix3, Matrix3x4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result, ensure_finite, fmt_px};

/// Maximum Newton iterations when inverting the distortion.
const UNDISTORT_MAX_ITERATIONS: usize = 50;
/// Convergence tolerance of the undistortion, in normalised image units
/// (1e-14 ≈ 1e-11 px at a 1000 px focal length).
const UNDISTORT_TOLERANCE: f64 = 1e-14;
/// How far `RᵀR` may be from the identity (float32 calibration files are accepted).
const ROTATION_TOLERANCE: f64 = 1e-6;

/// Pinhole intrinsics: the camera matrix `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, in pixels.
    pub fx_px: f64,
    /// Focal length along y, in pixels.
    pub fy_px: f64,
    /// Principal point x, in pixels.
    pub cx_px: f64,
    /// Principal point y, in pixels.
    pub cy_px: f64,
    /// Skew (K[0][1]), in pixels; 0 for every modern sensor.
    pub skew_px: f64,
}

impl Intrinsics {
    /// Intrinsics without skew.
    pub fn new(fx_px: f64, fy_px: f64, cx_px: f64, cy_px: f64) -> Self {
        Intrinsics {
            fx_px,
            fy_px,
            cx_px,
            cy_px,
            skew_px: 0.0,
        }
    }

    /// Reads `K` from a 3×3 matrix (normalised so that `K[2][2] = 1`); the lower triangle
    /// must be zero.
    pub fn from_matrix(k: &Matrix3<f64>) -> Result<Self> {
        ensure_finite("camera matrix", k.as_slice())?;
        let k22 = k[(2, 2)];
        if k22.abs() < f64::EPSILON {
            return Err(invalid("camera matrix", "K[2][2] is zero"));
        }
        let k = k / k22;
        let lower = [k[(1, 0)], k[(2, 0)], k[(2, 1)]];
        if lower.iter().any(|v| v.abs() > 1e-9) {
            return Err(invalid(
                "camera matrix",
                "expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]",
            ));
        }
        let intrinsics = Intrinsics {
            fx_px: k[(0, 0)],
            fy_px: k[(1, 1)],
            cx_px: k[(0, 2)],
            cy_px: k[(1, 2)],
            skew_px: k[(0, 1)],
        };
        intrinsics.validate()?;
        Ok(intrinsics)
    }

    /// Checks that every value is finite and both focal lengths are positive.
    pub fn validate(&self) -> Result<()> {
        for (name, value) in [
            ("fx_px", self.fx_px),
            ("fy_px", self.fy_px),
            ("cx_px", self.cx_px),
            ("cy_px", self.cy_px),
            ("skew_px", self.skew_px),
        ] {
            if !value.is_finite() {
                return Err(GeometryError::NonFinite(format!("intrinsics {name}")));
            }
        }
        if self.fx_px <= 0.0 || self.fy_px <= 0.0 {
            return Err(invalid(
                "intrinsics",
                format!(
                    "focal lengths must be positive, got fx = {}, fy = {}",
                    self.fx_px, self.fy_px
                ),
            ));
        }
        Ok(())
    }

    /// The camera matrix `K`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx_px,
            self.skew_px,
            self.cx_px,
            0.0,
            self.fy_px,
            self.cy_px,
            0.0,
            0.0,
            1.0,
        )
    }

    /// `K⁻¹` in closed form (exists because validated focal lengths are positive).
    pub fn inverse_matrix(&self) -> Matrix3<f64> {
        let (fx, fy, s, cx, cy) = (self.fx_px, self.fy_px, self.skew_px, self.cx_px, self.cy_px);
        Matrix3::new(
            1.0 / fx,
            -s / (fx * fy),
            (s * cy - cx * fy) / (fx * fy),
            0.0,
            1.0 / fy,
            -cy / fy,
            0.0,
            0.0,
            1.0,
        )
    }

    /// Normalised (distorted) image coordinates → pixel.
    pub fn pixel_from_normalized(&self, normalized: [f64; 2]) -> [f64; 2] {
        [
            self.fx_px * normalized[0] + self.skew_px * normalized[1] + self.cx_px,
            self.fy_px * normalized[1] + self.cy_px,
        ]
    }

    /// Pixel → normalised (distorted) image coordinates.
    pub fn normalized_from_pixel(&self, pixel_px: [f64; 2]) -> [f64; 2] {
        let y = (pixel_px[1] - self.cy_px) / self.fy_px;
        let x = (pixel_px[0] - self.cx_px - self.skew_px * y) / self.fx_px;
        [x, y]
    }
}

/// Lens distortion in OpenCV's convention (Brown–Conrady), on normalised coordinates:
///
/// ```text
/// r² = x² + y²,  radial = 1 + k1·r² + k2·r⁴ + k3·r⁶
/// x' = x·radial + 2·p1·x·y + p2·(r² + 2x²)
/// y' = y·radial + p1·(r² + 2y²) + 2·p2·x·y
/// ```
///
/// OpenCV files list the coefficients in the order (k1, k2, p1, p2, k3); see
/// [`Distortion::from_opencv`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
}

impl Distortion {
    /// No distortion.
    pub const NONE: Distortion = Distortion {
        k1: 0.0,
        k2: 0.0,
        k3: 0.0,
        p1: 0.0,
        p2: 0.0,
    };

    /// From OpenCV's coefficient vector `(k1, k2, p1, p2[, k3[, k4, k5, k6, …]])`. The
    /// rational and thin-prism terms beyond k3 are not modelled and must be zero.
    pub fn from_opencv(coefficients: &[f64]) -> Result<Self> {
        ensure_finite("distortion coefficients", coefficients)?;
        if coefficients.len() < 4 {
            return Err(invalid(
                "distortion coefficients",
                format!(
                    "expected at least 4 (k1, k2, p1, p2), got {}",
                    coefficients.len()
                ),
            ));
        }
        if coefficients.iter().skip(5).any(|c| *c != 0.0) {
            return Err(invalid(
                "distortion coefficients",
                "only (k1, k2, p1, p2, k3) are supported; the rational/thin-prism terms must be zero",
            ));
        }
        Ok(Distortion {
            k1: coefficients[0],
            k2: coefficients[1],
            p1: coefficients[2],
            p2: coefficients[3],
            k3: coefficients.get(4).copied().unwrap_or(0.0),
        })
    }

    /// The coefficients in OpenCV's order (k1, k2, p1, p2, k3).
    pub fn to_opencv(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// Whether every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.to_opencv().iter().all(|c| *c == 0.0)
    }

    /// Checks that every coefficient is finite.
    pub fn validate(&self) -> Result<()> {
        ensure_finite("distortion coefficients", &self.to_opencv())
    }

    /// Applies the distortion to ideal normalised coordinates.
    pub fn distort_normalized(&self, ideal: [f64; 2]) -> [f64; 2] {
        let [x, y] = ideal;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        [
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        ]
    }

    /// The distorted point and the Jacobian ∂(x', y')/∂(x, y) at `ideal`.
    fn distort_with_jacobian(&self, ideal: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
        let [x, y] = ideal;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let d_radial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let (p1, p2) = (self.p1, self.p2);
        let jacobian = [
            [
                radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x,
                2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y,
            ],
            [
                2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y,
                radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x,
            ],
        ];
        (self.distort_normalized(ideal), jacobian)
    }

    /// Inverts the distortion by Newton's method (starting from the distorted point), to
    /// 1e-14 in normalised units (≈ 1e-11 px at a 1000 px focal length).
    ///
    /// Errors with [`GeometryError::NoConvergence`] when Newton fails, or when the solution
    /// lies where the distortion polynomial folds back (Jacobian determinant ≤ 0), i.e. far
    /// outside the region the calibration is valid for.
    pub fn undistort_normalized(&self, distorted: [f64; 2]) -> Result<[f64; 2]> {
        ensure_finite("distorted coordinates", &distorted)?;
        if self.is_zero() {
            return Ok(distorted);
        }
        let mut ideal = distorted;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let (current, j) = self.distort_with_jacobian(ideal);
            let residual = [current[0] - distorted[0], current[1] - distorted[1]];
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if residual[0].hypot(residual[1]) <= UNDISTORT_TOLERANCE {
                if det <= 0.0 {
                    break;
                }
                return Ok(ideal);
            }
            if det.abs() < 1e-12 || !det.is_finite() {
                break;
            }
            let step = [
                (j[1][1] * residual[0] - j[0][1] * residual[1]) / det,
                (-j[1][0] * residual[0] + j[0][0] * residual[1]) / det,
            ];
            ideal = [ideal[0] - step[0], ideal[1] - step[1]];
            if !(ideal[0].is_finite() && ideal[1].is_finite()) {
                break;
            }
        }
        Err(GeometryError::NoConvergence(format!(
            "undistortion of normalised point ({:.6}, {:.6}) (outside the valid region of the distortion model?)",
            distorted[0], distorted[1]
        )))
    }
}

/// How a camera's lens bends rays: the map between ideal normalised coordinates and the
/// distorted ones that `K` turns into recorded pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lens {
    /// OpenCV's radial/tangential model, in the distortion direction (ideal → distorted).
    OpenCv(Distortion),
    /// Tsai's radial model in the undistortion direction (PETS 2009 calibrations):
    /// `ideal = distorted · (1 + κ·r_d²)` with `r_d` the distorted radius, in normalised
    /// units (κ = Tsai's κ1 × f²).
    TsaiRadial {
        /// κ, dimensionless (normalised units).
        kappa: f64,
    },
}

impl Lens {
    /// No distortion.
    pub const NONE: Lens = Lens::OpenCv(Distortion::NONE);

    /// Whether the lens is an ideal pinhole.
    pub fn is_ideal(&self) -> bool {
        match self {
            Lens::OpenCv(d) => d.is_zero(),
            Lens::TsaiRadial { kappa } => *kappa == 0.0,
        }
    }

    fn validate(&self) -> Result<()> {
        match self {
            Lens::OpenCv(d) => d.validate(),
            Lens::TsaiRadial { kappa } => ensure_finite("Tsai κ", &[*kappa]),
        }
    }

    /// Ideal normalised coordinates → distorted ones; `None` where the lens has no
    /// distorted point for them (Tsai with κ < 0 beyond the fold of its radial model).
    pub fn distort_normalized(&self, ideal: [f64; 2]) -> Option<[f64; 2]> {
        match self {
            Lens::OpenCv(d) => Some(d.distort_normalized(ideal)),
            Lens::TsaiRadial { kappa } => {
                let ru = ideal[0].hypot(ideal[1]);
                let rd = tsai_distorted_radius(*kappa, ru)?;
                let ratio = if ru > 0.0 { rd / ru } else { 1.0 };
                Some([ideal[0] * ratio, ideal[1] * ratio])
            }
        }
    }

    /// Distorted normalised coordinates → ideal ones. Errors with
    /// [`GeometryError::NoConvergence`] outside the region the model is valid in (OpenCV:
    /// Newton fails or the polynomial folds; Tsai: beyond the fold of κ < 0).
    pub fn undistort_normalized(&self, distorted: [f64; 2]) -> Result<[f64; 2]> {
        match self {
            Lens::OpenCv(d) => d.undistort_normalized(distorted),
            Lens::TsaiRadial { kappa } => {
                ensure_finite("distorted coordinates", &distorted)?;
                let rd2 = distorted[0] * distorted[0] + distorted[1] * distorted[1];
                // ru(rd) = rd·(1 + κ·rd²) is monotonic while 1 + 3κ·rd² > 0.
                if 1.0 + 3.0 * kappa * rd2 <= 0.0 {
                    return Err(GeometryError::NoConvergence(format!(
                        "undistortion of normalised point ({:.6}, {:.6}): beyond the fold of the Tsai radial model",
                        distorted[0], distorted[1]
                    )));
                }
                let factor = 1.0 + kappa * rd2;
                Ok([distorted[0] * factor, distorted[1] * factor])
            }
        }
    }
}

/// Solves `ru = rd·(1 + κ·rd²)` for the distorted radius `rd ≥ 0` on the monotonic branch
/// (Newton from rd = ru); `None` when there is none.
pub(crate) fn tsai_distorted_radius(kappa: f64, ru: f64) -> Option<f64> {
    if kappa == 0.0 || ru == 0.0 {
        return Some(ru);
    }
    if !ru.is_finite() {
        return None;
    }
    if kappa < 0.0 {
        // ru(rd) peaks at rd = 1/√(−3κ); beyond it there is no inverse.
        let rd_max = 1.0 / (-3.0 * kappa).sqrt();
        if ru > rd_max * (1.0 + kappa * rd_max * rd_max) {
            return None;
        }
    }
    let mut rd = ru;
    for _ in 0..100 {
        let f = rd * (1.0 + kappa * rd * rd) - ru;
        let df = 1.0 + 3.0 * kappa * rd * rd;
        if df <= 0.0 {
            return None;
        }
        let step = f / df;
        rd -= step;
        if step.abs() <= 1e-14 * ru {
            return (rd >= 0.0 && rd.is_finite()).then_some(rd);
        }
    }
    None
}

/// A viewing ray in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// The camera centre, in metres.
    pub origin_in_world: [f64; 3],
    /// Unit direction.
    pub direction_in_world: [f64; 3],
}

impl Ray {
    /// The point at `distance_m` along the ray.
    pub fn at(&self, distance_m: f64) -> [f64; 3] {
        let (o, d) = (self.origin_in_world, self.direction_in_world);
        [
            o[0] + distance_m * d[0],
            o[1] + distance_m * d[1],
            o[2] + distance_m * d[2],
        ]
    }

    /// Intersection with the ground plane z = 0, in metres. `what` names the pixel in
    /// errors: [`GeometryError::ParallelToGround`] when the ray is (numerically) parallel to
    /// the plane, [`GeometryError::BehindCamera`] when the intersection is behind the centre.
    pub fn intersect_ground(&self, what: &str) -> Result<[f64; 2]> {
        let (o, d) = (self.origin_in_world, self.direction_in_world);
        if d[2].abs() < 1e-12 {
            return Err(GeometryError::ParallelToGround(what.to_string()));
        }
        let distance_m = -o[2] / d[2];
        if distance_m <= 0.0 {
            return Err(GeometryError::BehindCamera(what.to_string()));
        }
        let p = self.at(distance_m);
        Ok([p[0], p[1]])
    }
}

/// A calibrated pinhole camera: intrinsics, a lens model and `camera_from_world`. Every
/// full calibration kind is one (a Tsai camera through [`crate::TsaiModel::camera_model`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    intrinsics: Intrinsics,
    lens: Lens,
    rotation_camera_from_world: Rotation3<f64>,
    translation_camera_from_world_m: Vector3<f64>,
}

impl CameraModel {
    /// A camera from intrinsics, distortion and the extrinsics `camera_from_world`
    /// (`point_in_camera = R · point_in_world + t`, t in metres).
    ///
    /// `R` must be a rotation (orthonormal, det +1) to within 1e-6; it is re-orthonormalised.
    pub fn new(
        intrinsics: Intrinsics,
        distortion: Distortion,
        rotation_camera_from_world: Matrix3<f64>,
        translation_camera_from_world_m: Vector3<f64>,
    ) -> Result<Self> {
        Self::with_lens(
            intrinsics,
            Lens::OpenCv(distortion),
            rotation_camera_from_world,
            translation_camera_from_world_m,
        )
    }

    /// A camera with any [`Lens`]; otherwise as [`CameraModel::new`].
    pub fn with_lens(
        intrinsics: Intrinsics,
        lens: Lens,
        rotation_camera_from_world: Matrix3<f64>,
        translation_camera_from_world_m: Vector3<f64>,
    ) -> Result<Self> {
        intrinsics.validate()?;
        lens.validate()?;
        ensure_finite("rotation", rotation_camera_from_world.as_slice())?;
        ensure_finite("translation", translation_camera_from_world_m.as_slice())?;
        let r = rotation_camera_from_world;
        let orthogonality_error = (r.transpose() * r - Matrix3::identity()).abs().max();
        if orthogonality_error > ROTATION_TOLERANCE || r.determinant() <= 0.0 {
            return Err(invalid(
                "rotation",
                format!(
                    "not a rotation matrix (|RᵀR − I| = {orthogonality_error:.2e}, det = {:.6})",
                    r.determinant()
                ),
            ));
        }
        let rotation = UnitQuaternion::from_matrix(&r).to_rotation_matrix();
        Ok(CameraModel {
            intrinsics,
            lens,
            rotation_camera_from_world: rotation,
            translation_camera_from_world_m,
        })
    }

    /// A camera from an OpenCV Rodrigues rotation vector (radians) and translation in metres,
    /// as `cv::projectPoints(rvec, tvec)` uses them.
    pub fn from_rodrigues(
        intrinsics: Intrinsics,
        distortion: Distortion,
        rvec: [f64; 3],
        tvec_m: [f64; 3],
    ) -> Result<Self> {
        ensure_finite("rvec", &rvec)?;
        let rotation = Rotation3::from_scaled_axis(Vector3::from(rvec));
        Self::new(
            intrinsics,
            distortion,
            *rotation.matrix(),
            Vector3::from(tvec_m),
        )
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// The lens model.
    pub fn lens(&self) -> &Lens {
        &self.lens
    }

    /// The OpenCV distortion coefficients, when the lens is an OpenCV one.
    pub fn distortion(&self) -> Option<&Distortion> {
        match &self.lens {
            Lens::OpenCv(d) => Some(d),
            Lens::TsaiRadial { .. } => None,
        }
    }

    /// The same camera without distortion (for images that were already undistorted).
    pub fn without_distortion(&self) -> CameraModel {
        CameraModel {
            lens: Lens::NONE,
            ..self.clone()
        }
    }

    /// `R` of `camera_from_world`.
    pub fn rotation_camera_from_world(&self) -> &Rotation3<f64> {
        &self.rotation_camera_from_world
    }

    /// `t` of `camera_from_world`, in metres.
    pub fn translation_camera_from_world_m(&self) -> &Vector3<f64> {
        &self.translation_camera_from_world_m
    }

    /// The Rodrigues vector of `R` (radians).
    pub fn rvec(&self) -> [f64; 3] {
        self.rotation_camera_from_world.scaled_axis().into()
    }

    /// `camera_from_world` as an isometry.
    pub fn camera_from_world(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.translation_camera_from_world_m),
            UnitQuaternion::from_rotation_matrix(&self.rotation_camera_from_world),
        )
    }

    /// The 3×4 projection matrix `K·[R | t]` for **undistorted** pixels.
    pub fn projection_matrix(&self) -> Matrix3x4<f64> {
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation_camera_from_world.matrix());
        rt.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&self.translation_camera_from_world_m);
        self.intrinsics.matrix() * rt
    }

    /// The optical centre in world coordinates, `−Rᵀ·t`, in metres.
    pub fn centre_in_world(&self) -> [f64; 3] {
        let c = -(self.rotation_camera_from_world.inverse() * self.translation_camera_from_world_m);
        c.into()
    }

    /// A world point in the camera frame, in metres.
    pub fn point_in_camera(&self, point_in_world: [f64; 3]) -> [f64; 3] {
        let p = self.rotation_camera_from_world * Vector3::from(point_in_world)
            + self.translation_camera_from_world_m;
        p.into()
    }

    /// Projects a world point (metres) to a pixel of the (distorted) image; `None` when the
    /// point is behind the camera or on its focal plane.
    ///
    /// Points far outside the field of view can fold back into the image through the
    /// distortion polynomial (as in OpenCV); test against the frame if that matters. `None`
    /// too where the lens has no distorted point (Tsai, κ < 0, beyond its fold).
    pub fn project(&self, point_in_world: [f64; 3]) -> Option<[f64; 2]> {
        let normalized = self.normalized_from_world(point_in_world)?;
        Some(
            self.intrinsics
                .pixel_from_normalized(self.lens.distort_normalized(normalized)?),
        )
    }

    /// Projects a world point to an **undistorted** pixel (ideal pinhole `K·[R | t]`); the
    /// pixel space of [`crate::fundamental_matrix`] and [`crate::Homography::from_camera_ground`].
    pub fn project_undistorted(&self, point_in_world: [f64; 3]) -> Option<[f64; 2]> {
        let normalized = self.normalized_from_world(point_in_world)?;
        Some(self.intrinsics.pixel_from_normalized(normalized))
    }

    fn normalized_from_world(&self, point_in_world: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = self.point_in_camera(point_in_world);
        (z > 0.0 && x.is_finite() && y.is_finite()).then(|| [x / z, y / z])
    }

    /// Undistorted pixel → distorted pixel (what the real lens records); `None` where the
    /// lens has no distorted point for it (see [`Lens::distort_normalized`]).
    pub fn distort_pixel(&self, undistorted_px: [f64; 2]) -> Option<[f64; 2]> {
        let normalized = self.intrinsics.normalized_from_pixel(undistorted_px);
        Some(
            self.intrinsics
                .pixel_from_normalized(self.lens.distort_normalized(normalized)?),
        )
    }

    /// Distorted pixel → undistorted pixel with the same `K` (iterative inverse of the
    /// distortion, see [`Lens::undistort_normalized`]).
    pub fn undistort_pixel(&self, pixel_px: [f64; 2]) -> Result<[f64; 2]> {
        Ok(self
            .intrinsics
            .pixel_from_normalized(self.normalized_from_pixel(pixel_px)?))
    }

    /// Distorted pixel → ideal normalised image coordinates (x/z, y/z in the camera frame).
    pub fn normalized_from_pixel(&self, pixel_px: [f64; 2]) -> Result<[f64; 2]> {
        ensure_finite("pixel", &pixel_px)?;
        self.lens
            .undistort_normalized(self.intrinsics.normalized_from_pixel(pixel_px))
            .map_err(|_| {
                GeometryError::NoConvergence(format!("undistortion of {}", fmt_px(pixel_px)))
            })
    }

    /// The viewing ray of a (distorted) pixel: the camera centre and a unit direction.
    pub fn ray_in_world(&self, pixel_px: [f64; 2]) -> Result<Ray> {
        let [x, y] = self.normalized_from_pixel(pixel_px)?;
        let direction_in_camera = Vector3::new(x, y, 1.0);
        let direction_in_world =
            (self.rotation_camera_from_world.inverse() * direction_in_camera).normalize();
        Ok(Ray {
            origin_in_world: self.centre_in_world(),
            direction_in_world: direction_in_world.into(),
        })
    }

    /// Where the viewing ray of a (distorted) pixel meets the ground plane z = 0, in metres.
    ///
    /// Errors: [`GeometryError::BehindCamera`] ("… maps behind the camera") for a pixel above
    /// the horizon, [`GeometryError::ParallelToGround`] on the horizon,
    /// [`GeometryError::NoConvergence`] when the pixel cannot be undistorted.
    pub fn pixel_to_ground(&self, pixel_px: [f64; 2]) -> Result<[f64; 2]> {
        self.ray_in_world(pixel_px)?
            .intersect_ground(&fmt_px(pixel_px))
    }

    /// Projects a ground point (x, y, 0) in metres; `None` when it is behind the camera.
    pub fn ground_to_pixel(&self, point_on_ground_m: [f64; 2]) -> Option<[f64; 2]> {
        self.project([point_on_ground_m[0], point_on_ground_m[1], 0.0])
    }
}

fn invalid(name: &str, problem: impl Into<String>) -> GeometryError {
    GeometryError::InvalidParameter {
        name: name.to_string(),
        problem: problem.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_inverse_is_the_inverse() {
        let k = Intrinsics {
            fx_px: 800.0,
            fy_px: 780.0,
            cx_px: 320.0,
            cy_px: 240.0,
            skew_px: 1.5,
        };
        let product = k.matrix() * k.inverse_matrix();
        assert!((product - Matrix3::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn undistortion_inverts_distortion() {
        let d = Distortion {
            k1: -0.3,
            k2: 0.1,
            k3: -0.01,
            p1: 1e-3,
            p2: -5e-4,
        };
        for ideal in [[0.0, 0.0], [0.3, -0.2], [-0.5, 0.4], [0.6, 0.1]] {
            let back = d.undistort_normalized(d.distort_normalized(ideal)).unwrap();
            assert!((back[0] - ideal[0]).abs() < 1e-13 && (back[1] - ideal[1]).abs() < 1e-13);
        }
    }

    #[test]
    fn opencv_order_is_k1_k2_p1_p2_k3() {
        let d = Distortion::from_opencv(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert_eq!((d.k1, d.k2, d.p1, d.p2, d.k3), (1.0, 2.0, 3.0, 4.0, 5.0));
        assert!(Distortion::from_opencv(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.1]).is_err());
    }
}
