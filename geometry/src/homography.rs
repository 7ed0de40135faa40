//! The image → ground-plane homography (`world_from_image`, pixels → metres) and its
//! estimation from point correspondences: normalised DLT (Hartley), RANSAC, residuals.

use nalgebra::{DMatrix, Matrix3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::camera::CameraModel;
use crate::error::{GeometryError, Result, ensure_finite, fmt_px};

/// The smallest accepted ratio of the smallest to the largest singular value of a
/// homography; below it the matrix is treated as singular.
const MIN_SINGULAR_RATIO: f64 = 1e-12;
/// The smallest accepted ratio of the second-smallest to the largest singular value of the
/// (normalised) DLT system; below it the correspondences do not determine one homography.
const MIN_DLT_RANK_RATIO: f64 = 1e-8;
/// Eigenvalue ratio of a normalised point cloud's scatter below which it is a line.
const COLLINEAR_RATIO: f64 = 1e-10;

/// An invertible plane-to-plane map, normally `world_from_image`: image pixels → ground
/// metres (`[X, Y, 1]ᵀ ~ H · [u, v, 1]ᵀ`). The inverse is computed once at construction, so
/// a `Homography` is always invertible; [`Homography::inverse`] returns the map the other
/// way (metres → pixels).
///
/// A homography cannot tell the ground in front of the camera from the mirrored ground
/// beyond the horizon: apply it to pixels of the ground only (the region of interest).
#[derive(Debug, Clone, PartialEq)]
pub struct Homography {
    world_from_image: Matrix3<f64>,
    image_from_world: Matrix3<f64>,
}

/// Residuals of one correspondence under a homography.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Residual {
    /// Distance on the ground between `H · pixel` and the world point, in metres.
    pub world_m: f64,
    /// Distance in the image between `H⁻¹ · world point` and the pixel, in pixels.
    pub image_px: f64,
}

/// Options of [`Homography::estimate`]'s RANSAC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacOptions {
    /// A correspondence is an inlier when `H · pixel` lies within this distance of its
    /// world point. Default 0.25 m: a few pixels of clicking error at 20–40 m range, well
    /// under the 1×1 m occupancy cell.
    pub threshold_m: f64,
    /// Upper bound on the number of random minimal samples (default 2000).
    pub max_iterations: usize,
    /// Stop early once a sample without outliers has been drawn with this probability
    /// (default 0.999).
    pub confidence: f64,
    /// Seed of the sample generator; the same inputs and seed give the same result
    /// (default 0x5eed).
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            threshold_m: 0.25,
            max_iterations: 2000,
            confidence: 0.999,
            seed: 0x5eed,
        }
    }
}

/// The result of [`Homography::estimate`].
#[derive(Debug, Clone, PartialEq)]
pub struct HomographyFit {
    /// The homography refitted on the inliers.
    pub homography: Homography,
    /// Per correspondence, whether it is an inlier of the final fit.
    pub inliers: Vec<bool>,
    /// Per correspondence, its residuals under the final fit.
    pub residuals: Vec<Residual>,
}

impl HomographyFit {
    /// The number of inliers.
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|i| **i).count()
    }
}

impl Homography {
    /// A homography from its matrix (`world_from_image`). Errors: a NaN/infinite entry
    /// ([`GeometryError::NonFinite`]), a singular matrix ([`GeometryError::NotInvertible`]).
    /// The matrix is scaled so that `H[2][2] = 1` when that entry is not zero.
    pub fn new(world_from_image: Matrix3<f64>) -> Result<Self> {
        ensure_finite("homography", world_from_image.as_slice())?;
        let h = normalise_scale(world_from_image);
        let svd = h.try_svd(false, false, f64::EPSILON, 1000).ok_or_else(|| {
            GeometryError::Internal("SVD of a 3×3 homography did not converge".into())
        })?;
        let s = svd.singular_values;
        let (largest, smallest) = (s.max(), s.min());
        if largest == 0.0 || smallest / largest < MIN_SINGULAR_RATIO {
            return Err(GeometryError::NotInvertible(format!(
                "homography has singular values {:.3e}, {:.3e}, {:.3e}",
                s[0], s[1], s[2]
            )));
        }
        let inverse = h.try_inverse().ok_or_else(|| {
            GeometryError::NotInvertible("homography could not be inverted".into())
        })?;
        Ok(Homography {
            world_from_image: h,
            image_from_world: normalise_scale(inverse),
        })
    }

    /// A homography from row-major rows, as in the camera TOML file.
    pub fn from_rows(rows: [[f64; 3]; 3]) -> Result<Self> {
        Self::new(Matrix3::from_fn(|r, c| rows[r][c]))
    }

    /// The matrix as row-major rows.
    pub fn to_rows(&self) -> [[f64; 3]; 3] {
        let h = &self.world_from_image;
        [0, 1, 2].map(|r| [h[(r, 0)], h[(r, 1)], h[(r, 2)]])
    }

    /// The matrix (`world_from_image`).
    pub fn world_from_image(&self) -> &Matrix3<f64> {
        &self.world_from_image
    }

    /// The inverse matrix (`image_from_world`).
    pub fn image_from_world(&self) -> &Matrix3<f64> {
        &self.image_from_world
    }

    /// The inverse map (metres → pixels for a `world_from_image`).
    pub fn inverse(&self) -> Homography {
        Homography {
            world_from_image: self.image_from_world,
            image_from_world: self.world_from_image,
        }
    }

    /// The composition "first `self`, then `next`": `next · self`. For the camera
    /// correspondence of fusion, the pixel of camera 1 seen by camera p is
    /// `h1.followed_by(&hp.inverse())` (`H_p⁻¹ · H_1`).
    pub fn followed_by(&self, next: &Homography) -> Result<Homography> {
        Self::new(next.world_from_image * self.world_from_image)
    }

    /// Maps a line `(a, b, c)` (`a·u + b·v + c = 0`) through the homography: `H⁻ᵀ · l`,
    /// normalised so that `a² + b² = 1` when possible (e.g. an epipolar line warped to the
    /// ground plane).
    pub fn map_line(&self, line: [f64; 3]) -> Result<[f64; 3]> {
        ensure_finite("line", &line)?;
        let l = self.image_from_world.transpose() * Vector3::from(line);
        let ab = l[0].hypot(l[1]);
        if ab == 0.0 {
            return Err(GeometryError::Degenerate(
                "the line maps to the line at infinity".into(),
            ));
        }
        Ok([l[0] / ab, l[1] / ab, l[2] / ab])
    }

    /// Maps a pixel to the ground, in metres. Errors with
    /// [`GeometryError::ParallelToGround`] when the pixel is on the horizon line (maps to
    /// infinity).
    pub fn apply(&self, pixel_px: [f64; 2]) -> Result<[f64; 2]> {
        ensure_finite("pixel", &pixel_px)?;
        map_point(&self.world_from_image, pixel_px)
            .ok_or_else(|| GeometryError::ParallelToGround(fmt_px(pixel_px)))
    }

    /// Maps a ground point in metres back to a pixel (through the inverse).
    pub fn apply_inverse(&self, point_on_ground_m: [f64; 2]) -> Result<[f64; 2]> {
        ensure_finite("ground point", &point_on_ground_m)?;
        map_point(&self.image_from_world, point_on_ground_m).ok_or_else(|| {
            GeometryError::Degenerate(format!(
                "ground point ({}, {}) m maps to infinity in the image",
                point_on_ground_m[0], point_on_ground_m[1]
            ))
        })
    }

    /// The ground homography of a pinhole camera, for **undistorted** pixels: the inverse of
    /// `image_from_world = K · [r1 r2 t]` (the ground plane z = 0). Errors with
    /// [`GeometryError::NotInvertible`] when the camera centre lies on the ground plane.
    pub fn from_camera_ground(camera: &CameraModel) -> Result<Self> {
        let r = camera.rotation_camera_from_world().matrix();
        let t = camera.translation_camera_from_world_m();
        let plane =
            Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), *t]);
        let image_from_world = camera.intrinsics().matrix() * plane;
        let world_from_image = image_from_world.try_inverse().ok_or_else(|| {
            GeometryError::NotInvertible(
                "K·[r1 r2 t]: the camera centre lies on the ground plane".into(),
            )
        })?;
        Self::new(world_from_image)
    }

    /// Per-correspondence residuals in metres (forward) and pixels (through the inverse).
    /// A point that maps to infinity has infinite residuals.
    pub fn residuals(
        &self,
        pixels_px: &[[f64; 2]],
        points_on_ground_m: &[[f64; 2]],
    ) -> Result<Vec<Residual>> {
        check_correspondences(pixels_px, points_on_ground_m, 0)?;
        Ok(pixels_px
            .iter()
            .zip(points_on_ground_m)
            .map(|(p, w)| Residual {
                world_m: self.world_residual_m(*p, *w),
                image_px: map_point(&self.image_from_world, *w)
                    .map_or(f64::INFINITY, |q| (q[0] - p[0]).hypot(q[1] - p[1])),
            })
            .collect())
    }

    fn world_residual_m(&self, pixel_px: [f64; 2], point_on_ground_m: [f64; 2]) -> f64 {
        map_point(&self.world_from_image, pixel_px).map_or(f64::INFINITY, |q| {
            (q[0] - point_on_ground_m[0]).hypot(q[1] - point_on_ground_m[1])
        })
    }

    /// Normalised DLT (Hartley & Zisserman, alg. 4.2) over **all** correspondences: both
    /// point sets are translated to their centroid and scaled to a mean distance of √2, the
    /// 2n×9 system is solved by SVD, and the result is denormalised.
    ///
    /// Errors: fewer than 4 points, lengths that differ, NaN, coincident or collinear points,
    /// or a configuration that does not determine a unique homography (e.g. three of four
    /// points collinear), all as [`GeometryError`] variants with a message.
    pub fn fit_dlt(pixels_px: &[[f64; 2]], points_on_ground_m: &[[f64; 2]]) -> Result<Self> {
        check_correspondences(pixels_px, points_on_ground_m, 4)?;
        let t_image = normalising_transform(pixels_px, "image")?;
        let t_world = normalising_transform(points_on_ground_m, "world")?;
        let n = pixels_px.len();
        // Pad to at least 9 rows so that the SVD yields the full 9×9 V.
        let mut a = DMatrix::<f64>::zeros((2 * n).max(9), 9);
        for (i, (p, w)) in pixels_px.iter().zip(points_on_ground_m).enumerate() {
            let [x, y] = transform(&t_image, *p);
            let [xw, yw] = transform(&t_world, *w);
            let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, xw * x, xw * y, xw];
            let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, yw * x, yw * y, yw];
            for c in 0..9 {
                a[(2 * i, c)] = r1[c];
                a[(2 * i + 1, c)] = r2[c];
            }
        }
        let svd = a
            .try_svd(false, true, f64::EPSILON, 10_000)
            .ok_or_else(|| {
                GeometryError::Internal("SVD of the DLT system did not converge".into())
            })?;
        let s = &svd.singular_values;
        if s[0] == 0.0 || s[7] / s[0] < MIN_DLT_RANK_RATIO {
            return Err(GeometryError::Degenerate(
                "the correspondences do not determine a unique homography \
                 (three or more of the points are collinear, or points repeat)"
                    .into(),
            ));
        }
        let v_t = svd
            .v_t
            .ok_or_else(|| GeometryError::Internal("SVD without V".into()))?;
        let h = v_t.row(8);
        let normalised = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
        let t_world_inverse = t_world
            .try_inverse()
            .ok_or_else(|| GeometryError::Internal("normalising transform is singular".into()))?;
        Self::new(t_world_inverse * normalised * t_image)
    }

    /// Estimates `world_from_image` from ≥ 4 correspondences (pixel, ground metres).
    ///
    /// With exactly 4 points: the exact normalised DLT. With more: RANSAC over random
    /// 4-point samples (seeded, inliers within [`RansacOptions::threshold_m`] metres of their
    /// world point, adaptive stopping), then a least-squares DLT refit on the inliers,
    /// repeated until the inlier set is stable. Errors as [`Homography::fit_dlt`], and
    /// [`GeometryError::Degenerate`] when no model has at least 4 inliers.
    pub fn estimate(
        pixels_px: &[[f64; 2]],
        points_on_ground_m: &[[f64; 2]],
        options: &RansacOptions,
    ) -> Result<HomographyFit> {
        check_correspondences(pixels_px, points_on_ground_m, 4)?;
        if !(options.threshold_m.is_finite() && options.threshold_m > 0.0) {
            return Err(GeometryError::InvalidParameter {
                name: "threshold_m".into(),
                problem: format!("must be positive and finite, got {}", options.threshold_m),
            });
        }
        // Clear messages for whole-set degeneracy before sampling.
        normalising_transform(pixels_px, "image")?;
        normalising_transform(points_on_ground_m, "world")?;
        let n = pixels_px.len();
        let (homography, inliers) = if n == 4 {
            (Self::fit_dlt(pixels_px, points_on_ground_m)?, vec![true; 4])
        } else {
            let mut homography = ransac(pixels_px, points_on_ground_m, options)?;
            let mut inliers =
                homography.inlier_mask(pixels_px, points_on_ground_m, options.threshold_m);
            // Refit on the inliers until the inlier set is stable (usually 1–2 rounds).
            for _ in 0..10 {
                let (p, w) = select(pixels_px, points_on_ground_m, &inliers);
                let refit = Self::fit_dlt(&p, &w)?;
                let refit_inliers =
                    refit.inlier_mask(pixels_px, points_on_ground_m, options.threshold_m);
                if refit_inliers.iter().filter(|i| **i).count() < 4 {
                    break;
                }
                let stable = refit_inliers == inliers;
                homography = refit;
                inliers = refit_inliers;
                if stable {
                    break;
                }
            }
            (homography, inliers)
        };
        let residuals = homography.residuals(pixels_px, points_on_ground_m)?;
        Ok(HomographyFit {
            homography,
            inliers,
            residuals,
        })
    }

    fn inlier_mask(
        &self,
        pixels_px: &[[f64; 2]],
        points_on_ground_m: &[[f64; 2]],
        threshold_m: f64,
    ) -> Vec<bool> {
        pixels_px
            .iter()
            .zip(points_on_ground_m)
            .map(|(p, w)| self.world_residual_m(*p, *w) < threshold_m)
            .collect()
    }
}

fn ransac(
    pixels_px: &[[f64; 2]],
    points_on_ground_m: &[[f64; 2]],
    options: &RansacOptions,
) -> Result<Homography> {
    let n = pixels_px.len();
    let mut rng = StdRng::seed_from_u64(options.seed);
    let mut best: Option<(usize, f64, Homography)> = None;
    let mut needed = options.max_iterations;
    let mut iteration = 0;
    while iteration < needed.min(options.max_iterations) {
        iteration += 1;
        let sample = rand::seq::index::sample(&mut rng, n, 4);
        let p: Vec<[f64; 2]> = sample.iter().map(|i| pixels_px[i]).collect();
        let w: Vec<[f64; 2]> = sample.iter().map(|i| points_on_ground_m[i]).collect();
        let Ok(candidate) = Homography::fit_dlt(&p, &w) else {
            continue; // a degenerate sample
        };
        let mut count = 0;
        let mut cost = 0.0;
        for (p, w) in pixels_px.iter().zip(points_on_ground_m) {
            let r = candidate.world_residual_m(*p, *w);
            if r < options.threshold_m {
                count += 1;
                cost += r * r;
            }
        }
        let better = match &best {
            None => count >= 4,
            Some((best_count, best_cost, _)) => {
                count > *best_count || (count == *best_count && cost < *best_cost)
            }
        };
        if better {
            let inlier_fraction = count as f64 / n as f64;
            best = Some((count, cost, candidate));
            needed = iterations_needed(inlier_fraction, options.confidence, options.max_iterations);
        }
    }
    best.map(|(_, _, h)| h).ok_or_else(|| {
        GeometryError::Degenerate(format!(
            "RANSAC found no homography with at least 4 of {n} correspondences within {} m",
            options.threshold_m
        ))
    })
}

/// Samples needed to draw one all-inlier 4-point sample with probability `confidence`.
fn iterations_needed(inlier_fraction: f64, confidence: f64, max_iterations: usize) -> usize {
    let all_inliers = inlier_fraction.powi(4);
    if all_inliers >= 1.0 {
        return 1;
    }
    if all_inliers <= 0.0 || !(0.0..1.0).contains(&confidence) {
        return max_iterations;
    }
    let k = (1.0 - confidence).ln() / (1.0 - all_inliers).ln();
    if k.is_finite() {
        (k.ceil() as usize).clamp(1, max_iterations)
    } else {
        max_iterations
    }
}

fn select(
    pixels_px: &[[f64; 2]],
    points_on_ground_m: &[[f64; 2]],
    mask: &[bool],
) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    pixels_px
        .iter()
        .zip(points_on_ground_m)
        .zip(mask)
        .filter(|(_, keep)| **keep)
        .map(|((p, w), _)| (*p, *w))
        .unzip()
}

fn check_correspondences(
    pixels_px: &[[f64; 2]],
    points_on_ground_m: &[[f64; 2]],
    need: usize,
) -> Result<()> {
    if pixels_px.len() != points_on_ground_m.len() {
        return Err(GeometryError::LengthMismatch {
            what: "pixels and ground points".into(),
            left: pixels_px.len(),
            right: points_on_ground_m.len(),
        });
    }
    if pixels_px.len() < need {
        return Err(GeometryError::TooFewPoints {
            got: pixels_px.len(),
            need,
        });
    }
    for (i, (p, w)) in pixels_px.iter().zip(points_on_ground_m).enumerate() {
        ensure_finite(&format!("correspondence {i} (pixel)"), p)?;
        ensure_finite(&format!("correspondence {i} (ground point)"), w)?;
    }
    Ok(())
}

/// Hartley normalisation: centroid to the origin, mean distance √2. Errors when the points
/// coincide or are collinear.
fn normalising_transform(points: &[[f64; 2]], which: &str) -> Result<Matrix3<f64>> {
    let n = points.len() as f64;
    let cx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let cy = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let mean_distance = points
        .iter()
        .map(|p| (p[0] - cx).hypot(p[1] - cy))
        .sum::<f64>()
        / n;
    if mean_distance <= 1e-12 * (1.0 + cx.abs().max(cy.abs())) {
        return Err(GeometryError::Degenerate(format!(
            "the {which} points all coincide"
        )));
    }
    let s = std::f64::consts::SQRT_2 / mean_distance;
    // Scatter matrix of the normalised points: collinear ⇔ rank 1.
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (x, y) = (s * (p[0] - cx), s * (p[1] - cy));
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    let trace = sxx + syy;
    let det = sxx * syy - sxy * sxy;
    let root = ((trace * trace / 4.0) - det).max(0.0).sqrt();
    let (large, small) = (trace / 2.0 + root, trace / 2.0 - root);
    if small <= COLLINEAR_RATIO * large {
        return Err(GeometryError::Degenerate(format!(
            "the {which} points are collinear"
        )));
    }
    Ok(Matrix3::new(
        s,
        0.0,
        -s * cx,
        0.0,
        s,
        -s * cy,
        0.0,
        0.0,
        1.0,
    ))
}

fn transform(m: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let q = m * Vector3::new(p[0], p[1], 1.0);
    [q[0] / q[2], q[1] / q[2]]
}

/// `m · [p, 1]` dehomogenised; `None` when it maps to (numerically) infinity.
fn map_point(m: &Matrix3<f64>, p: [f64; 2]) -> Option<[f64; 2]> {
    let q = m * Vector3::new(p[0], p[1], 1.0);
    let scale = m
        .row(2)
        .abs()
        .dot(&Vector3::new(p[0].abs(), p[1].abs(), 1.0).transpose());
    if q[2].abs() <= 1e-14 * scale || q[2] == 0.0 {
        return None;
    }
    let r = [q[0] / q[2], q[1] / q[2]];
    (r[0].is_finite() && r[1].is_finite()).then_some(r)
}

/// Scales so that `H[2][2] = 1`, or to unit Frobenius norm when that entry is ~0.
fn normalise_scale(h: Matrix3<f64>) -> Matrix3<f64> {
    let norm = h.norm();
    if norm == 0.0 {
        return h;
    }
    if h[(2, 2)].abs() > 1e-12 * norm {
        h / h[(2, 2)]
    } else {
        h / norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_and_compositions_map_consistently() {
        let h = Homography::new(Matrix3::new(
            0.05, 0.01, -10.0, 0.0, 0.04, -5.0, 0.0, 2e-4, 1.0,
        ))
        .unwrap();
        let (a, b) = ([100.0, 200.0], [400.0, 250.0]);
        // The line through a and b maps to the line through H·a and H·b.
        let line = Vector3::new(a[0], a[1], 1.0).cross(&Vector3::new(b[0], b[1], 1.0));
        let mapped = h.map_line([line[0], line[1], line[2]]).unwrap();
        for p in [h.apply(a).unwrap(), h.apply(b).unwrap()] {
            assert!((mapped[0] * p[0] + mapped[1] * p[1] + mapped[2]).abs() < 1e-9);
        }
        let identity = h.followed_by(&h.inverse()).unwrap();
        let q = identity.apply(a).unwrap();
        assert!((q[0] - a[0]).abs() < 1e-9 && (q[1] - a[1]).abs() < 1e-9);
    }
}
