//! Camera calibration from chessboard images: one camera's intrinsics, then a stereo pair's
//! extrinsics with those intrinsics held fixed.
//!
//! Both steps follow OpenCV's own samples (`samples/cpp/calibration.cpp` and
//! `stereo_calib.cpp`), so a result can be compared with theirs number for number:
//!
//! * **Corners**: `findChessboardCorners` with `CALIB_CB_ADAPTIVE_THRESH |
//!   CALIB_CB_NORMALIZE_IMAGE | CALIB_CB_FAST_CHECK`, then `cornerSubPix` on the grey image
//!   with the [`CornerRefinement`] given; by default a search window of half-size 11 px
//!   (23 × 23 px), no dead zone, stopping after 30 iterations or when a corner moves less than
//!   0.1 px. Those are the settings that reproduce the reference `left_intrinsics.yml` of the
//!   shared data to the printed digits (a tighter 1e-4 px stop moves fx by 0.2 px and the RMS
//!   from 0.393 to 0.409 px).
//! * **Board**: `pattern = (cols, rows)` inner corners; corner `(c, r)` sits at
//!   `(c · square_m, r · square_m, 0)` metres, row by row, the order `findChessboardCorners`
//!   returns. Translations are therefore in metres.
//! * **Intrinsics**: `calibrateCamera` with the five-coefficient model `[k1, k2, p1, p2, k3]`
//!   (k3 estimated, as in the sample), optionally `CALIB_FIX_ASPECT_RATIO` with fx/fy = 1, and
//!   OpenCV's default stopping rule (30 iterations or ε).
//! * **Stereo**: `stereoCalibrate` with `CALIB_FIX_INTRINSIC`: only R and T (and hence E, F)
//!   are estimated.
//!
//! An image in which the board is not found is *skipped* and listed with the reason; an image
//! that cannot be read, or whose size differs from the others, is an error naming it. At
//! least [`MIN_VIEWS`] usable images (or pairs) are needed.
//!
//! The public types are plain Rust (f64 arrays, paths) and implement serde's `Serialize` and
//! `Deserialize`, so the CLI can write them to TOML or JSON and read intrinsics back.

use std::path::{Path, PathBuf};

use opencv::calib3d;
use opencv::core::{
    self, Mat, MatTraitConst, MatTraitConstManual, Point2f, Point3f, Size, TermCriteria, Vector,
};
use opencv::imgcodecs;
use opencv::imgproc;
use serde::{Deserialize, Serialize};

use crate::error::{IngestError, Result};

/// The fewest usable views (images for one camera, pairs for a stereo rig) accepted.
///
/// Zhang's planar method needs at least three views of the board in general position to pin
/// down all intrinsics without constraints; fewer gives an ill-posed or wildly uncertain
/// result, so it is refused rather than returned.
pub const MIN_VIEWS: usize = 3;

/// How `cornerSubPix` refines the corners `findChessboardCorners` found.
///
/// The default is OpenCV's calibration sample (`ws = 11`, `TermCriteria(EPS + COUNT, 30,
/// 0.1)`), which reproduces the reference calibration of the shared data. On those 640×480
/// images, whose squares are 20–40 px, a 23 px window reaches into neighbouring squares on the
/// most tilted views; a half-window of 5 px roughly halves the RMS (0.20 px instead of 0.39)
/// and moves fx by about 0.6 %: worth trying on real footage, but not the reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CornerRefinement {
    /// Half-size of the search window in pixels: the window is `2 · h + 1` px square.
    pub half_window_px: i32,
    /// Stop after this many iterations ...
    pub max_iterations: i32,
    /// ... or when a corner moves by less than this many pixels.
    pub epsilon_px: f64,
}

impl Default for CornerRefinement {
    fn default() -> Self {
        Self {
            half_window_px: 11,
            max_iterations: 30,
            epsilon_px: 0.1,
        }
    }
}

impl CornerRefinement {
    fn validate(&self) -> Result<()> {
        if self.half_window_px < 1
            || self.max_iterations < 1
            || !(self.epsilon_px.is_finite() && self.epsilon_px > 0.0)
        {
            return Err(IngestError::InvalidParams(format!(
                "corner refinement {self:?}: window, iterations and epsilon must be positive"
            )));
        }
        Ok(())
    }
}

/// Lens distortion in OpenCV's order `[k1, k2, p1, p2, k3]`: radial k1, k2, k3 and
/// tangential p1, p2, for normalised image coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    /// The coefficients in OpenCV's order `[k1, k2, p1, p2, k3]`.
    pub fn to_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// From coefficients in OpenCV's order `[k1, k2, p1, p2, k3]`.
    pub fn from_array(d: [f64; 5]) -> Self {
        let [k1, k2, p1, p2, k3] = d;
        Self { k1, k2, p1, p2, k3 }
    }
}

/// A pinhole camera with lens distortion, for images of one size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    pub image_width_px: u32,
    pub image_height_px: u32,
    /// Focal lengths in pixels.
    pub fx_px: f64,
    pub fy_px: f64,
    /// Principal point in pixels (origin at the centre of the top-left pixel).
    pub cx_px: f64,
    pub cy_px: f64,
    pub distortion: Distortion,
}

impl CameraIntrinsics {
    /// The camera matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, row by row.
    pub fn camera_matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx_px, 0.0, self.cx_px],
            [0.0, self.fy_px, self.cy_px],
            [0.0, 0.0, 1.0],
        ]
    }
}

/// One image that went into a calibration, with its reprojection error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UsedImage {
    pub path: PathBuf,
    /// RMS over the image's board corners of the distance between each detected corner and the
    /// board point projected (`projectPoints`) with the calibrated camera and this view's pose.
    pub rms_px: f64,
}

/// An image left out of a calibration, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedImage {
    pub path: PathBuf,
    pub reason: String,
}

/// The result of [`calibrate_intrinsics`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntrinsicsCalibration {
    pub camera: CameraIntrinsics,
    /// Inner corners of the board, across × down.
    pub pattern_cols: u32,
    pub pattern_rows: u32,
    /// Side of one board square in metres.
    pub square_m: f64,
    /// Whether fx/fy was held at 1 (`CALIB_FIX_ASPECT_RATIO`).
    pub fix_aspect_ratio: bool,
    /// How the corners were refined.
    pub corner_refinement: CornerRefinement,
    /// RMS reprojection error reported by `calibrateCamera`, over all corners of all images.
    pub rms_px: f64,
    /// RMS over all corners of all images recomputed with `projectPoints`: what OpenCV's
    /// calibration sample writes as `avg_reprojection_error` (it equals [`Self::rms_px`] up to
    /// rounding).
    pub reprojection_rms_px: f64,
    /// Arithmetic mean of the per-image RMS errors ([`UsedImage::rms_px`]).
    pub mean_image_rms_px: f64,
    /// The images used, in input order, each with its reprojection error.
    pub images: Vec<UsedImage>,
    /// The images in which the board was not found, in input order.
    pub skipped: Vec<SkippedImage>,
}

/// A left/right pair of images that went into a stereo calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StereoPair {
    pub left: PathBuf,
    pub right: PathBuf,
}

/// A left/right pair left out of a stereo calibration, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedPair {
    pub left: PathBuf,
    pub right: PathBuf,
    pub reason: String,
}

/// The result of [`calibrate_stereo`]: the pose of the right camera relative to the left.
///
/// A point `X_l` in the left camera's frame is `X_r = R · X_l + T` in the right camera's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StereoCalibration {
    /// RMS reprojection error reported by `stereoCalibrate`, over the corners of both images of
    /// all pairs.
    pub rms_px: f64,
    /// R, row by row.
    pub rotation: [[f64; 3]; 3],
    /// T in metres.
    pub translation_m: [f64; 3],
    /// ‖T‖ in metres: the distance between the two optical centres.
    pub baseline_m: f64,
    /// The essential matrix E = [T]ₓ R, row by row.
    pub essential: [[f64; 3]; 3],
    /// The fundamental matrix F, row by row (for pixel coordinates: `x_rᵀ F x_l = 0`).
    pub fundamental: [[f64; 3]; 3],
    /// The pairs used, in input order.
    pub pairs: Vec<StereoPair>,
    /// The pairs in which the board was not found in one image or both, in input order.
    pub skipped: Vec<SkippedPair>,
}

/// Calibrates one camera from images of a chessboard with `pattern = (cols, rows)` inner
/// corners and squares of `square_m` metres; see the module documentation for the exact
/// OpenCV calls and flags. `fix_aspect` holds fx = fy (`CALIB_FIX_ASPECT_RATIO`).
///
/// Errors: an invalid pattern or square size; an image that cannot be read, or whose size
/// differs from the first image's (naming it); fewer than [`MIN_VIEWS`] images showing the
/// board (naming the count and the files); an OpenCV failure or a non-finite result.
pub fn calibrate_intrinsics(
    images: &[PathBuf],
    pattern: (i32, i32),
    square_m: f64,
    fix_aspect: bool,
) -> Result<IntrinsicsCalibration> {
    calibrate_intrinsics_with(
        images,
        pattern,
        square_m,
        fix_aspect,
        &CornerRefinement::default(),
    )
}

/// [`calibrate_intrinsics`] with a chosen [`CornerRefinement`].
pub fn calibrate_intrinsics_with(
    images: &[PathBuf],
    pattern: (i32, i32),
    square_m: f64,
    fix_aspect: bool,
    refinement: &CornerRefinement,
) -> Result<IntrinsicsCalibration> {
    let board = Board::new(pattern, square_m, *refinement)?;

    let mut size: Option<(Size, &Path)> = None;
    let mut used: Vec<&PathBuf> = Vec::new();
    let mut skipped: Vec<SkippedImage> = Vec::new();
    let mut image_points: Vector<Vector<Point2f>> = Vector::new();
    for path in images {
        let (image_size, corners) = detect(path, &board)?;
        match size {
            None => size = Some((image_size, path)),
            Some((first, first_path)) => check_same_size(path, image_size, first, first_path)?,
        }
        match corners {
            Some(corners) => {
                used.push(path);
                image_points.push(corners);
            }
            None => skipped.push(SkippedImage {
                path: path.clone(),
                reason: board.not_found(),
            }),
        }
    }
    if used.len() < MIN_VIEWS {
        return Err(IngestError::Calibration(format!(
            "only {} of {} images show a {} chessboard, need at least {MIN_VIEWS}; used: [{}]; \
             board not found: [{}]",
            used.len(),
            images.len(),
            board.describe(),
            join_paths(used.iter().map(|p| p.as_path())),
            join_paths(skipped.iter().map(|s| s.path.as_path())),
        )));
    }
    let Some((image_size, _)) = size else {
        return Err(IngestError::Internal("no image size after images".into()));
    };

    let object_points = board.views(used.len());
    // fx/fy is taken from the initial matrix when CALIB_FIX_ASPECT_RATIO is set: identity → 1.
    let mut camera_matrix =
        Mat::from_slice_2d(&[[1.0_f64, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])?;
    let mut dist = Mat::from_slice_2d(&[[0.0_f64; 5]])?;
    let mut rvecs: Vector<Mat> = Vector::new();
    let mut tvecs: Vector<Mat> = Vector::new();
    let flags = if fix_aspect {
        calib3d::CALIB_FIX_ASPECT_RATIO
    } else {
        0
    };
    let rms_px = calib3d::calibrate_camera(
        &object_points,
        &image_points,
        image_size,
        &mut camera_matrix,
        &mut dist,
        &mut rvecs,
        &mut tvecs,
        flags,
        TermCriteria::new(
            core::TermCriteria_COUNT + core::TermCriteria_EPS,
            30,
            f64::EPSILON,
        )?,
    )
    .map_err(|e| IngestError::Calibration(format!("calibrateCamera failed: {e}")))?;

    let k = mat3(&camera_matrix)?;
    let d = vec5(&dist)?;

    // Per-image reprojection errors, as OpenCV's calibration sample computes them.
    let mut used_images = Vec::with_capacity(used.len());
    let (mut total_sq, mut total_n) = (0.0_f64, 0_usize);
    for (i, path) in used.iter().enumerate() {
        let mut projected: Vector<Point2f> = Vector::new();
        calib3d::project_points_def(
            &board.points,
            &rvecs.get(i)?,
            &tvecs.get(i)?,
            &camera_matrix,
            &dist,
            &mut projected,
        )?;
        let detected = image_points.get(i)?;
        let sq: f64 = detected
            .iter()
            .zip(projected.iter())
            .map(|(a, b)| {
                let (dx, dy) = (f64::from(a.x - b.x), f64::from(a.y - b.y));
                dx * dx + dy * dy
            })
            .sum();
        let n = detected.len();
        total_sq += sq;
        total_n += n;
        used_images.push(UsedImage {
            path: (*path).clone(),
            rms_px: (sq / n as f64).sqrt(),
        });
    }
    let reprojection_rms_px = (total_sq / total_n as f64).sqrt();
    let mean_image_rms_px =
        used_images.iter().map(|u| u.rms_px).sum::<f64>() / used_images.len() as f64;

    let camera = CameraIntrinsics {
        image_width_px: image_size.width as u32,
        image_height_px: image_size.height as u32,
        fx_px: k[0][0],
        fy_px: k[1][1],
        cx_px: k[0][2],
        cy_px: k[1][2],
        distortion: Distortion::from_array(d),
    };
    let finite = k.iter().flatten().chain(d.iter()).all(|v| v.is_finite())
        && rms_px.is_finite()
        && reprojection_rms_px.is_finite();
    if !finite || camera.fx_px <= 0.0 || camera.fy_px <= 0.0 {
        return Err(IngestError::Calibration(format!(
            "calibrateCamera gave a degenerate camera: {camera:?}, RMS {rms_px} px"
        )));
    }

    Ok(IntrinsicsCalibration {
        camera,
        pattern_cols: board.cols as u32,
        pattern_rows: board.rows as u32,
        square_m,
        fix_aspect_ratio: fix_aspect,
        corner_refinement: *refinement,
        rms_px,
        reprojection_rms_px,
        mean_image_rms_px,
        images: used_images,
        skipped,
    })
}

/// Calibrates a stereo pair's relative pose from chessboard images, with both cameras'
/// intrinsics held fixed (`CALIB_FIX_INTRINSIC`). `left[i]` and `right[i]` are taken at the
/// same moment; only pairs in which the board is found in both images are used.
///
/// Errors: lists of different lengths; an invalid pattern or square size; an image that
/// cannot be read or whose size differs from its camera's intrinsics (naming it); fewer than
/// [`MIN_VIEWS`] usable pairs (naming the count and the files); an OpenCV failure.
pub fn calibrate_stereo(
    left: &[PathBuf],
    right: &[PathBuf],
    pattern: (i32, i32),
    square_m: f64,
    left_intrinsics: &CameraIntrinsics,
    right_intrinsics: &CameraIntrinsics,
) -> Result<StereoCalibration> {
    calibrate_stereo_with(
        left,
        right,
        pattern,
        square_m,
        left_intrinsics,
        right_intrinsics,
        &CornerRefinement::default(),
    )
}

/// [`calibrate_stereo`] with a chosen [`CornerRefinement`] (use the one the intrinsics were
/// calibrated with).
pub fn calibrate_stereo_with(
    left: &[PathBuf],
    right: &[PathBuf],
    pattern: (i32, i32),
    square_m: f64,
    left_intrinsics: &CameraIntrinsics,
    right_intrinsics: &CameraIntrinsics,
    refinement: &CornerRefinement,
) -> Result<StereoCalibration> {
    if left.len() != right.len() {
        return Err(IngestError::Calibration(format!(
            "stereo: {} left images but {} right images; they are paired by position",
            left.len(),
            right.len()
        )));
    }
    let board = Board::new(pattern, square_m, *refinement)?;
    let left_size = intrinsics_size(left_intrinsics)?;
    let right_size = intrinsics_size(right_intrinsics)?;

    let mut pairs: Vec<StereoPair> = Vec::new();
    let mut skipped: Vec<SkippedPair> = Vec::new();
    let mut left_points: Vector<Vector<Point2f>> = Vector::new();
    let mut right_points: Vector<Vector<Point2f>> = Vector::new();
    for (l, r) in left.iter().zip(right) {
        let (l_size, l_corners) = detect(l, &board)?;
        check_intrinsics_size(l, l_size, left_size, "left")?;
        let (r_size, r_corners) = detect(r, &board)?;
        check_intrinsics_size(r, r_size, right_size, "right")?;
        match (l_corners, r_corners) {
            (Some(lc), Some(rc)) => {
                left_points.push(lc);
                right_points.push(rc);
                pairs.push(StereoPair {
                    left: l.clone(),
                    right: r.clone(),
                });
            }
            (lc, rc) => {
                let which = match (lc.is_some(), rc.is_some()) {
                    (false, false) => "either image",
                    (false, true) => "the left image",
                    _ => "the right image",
                };
                skipped.push(SkippedPair {
                    left: l.clone(),
                    right: r.clone(),
                    reason: format!("no {} chessboard found in {which}", board.describe()),
                });
            }
        }
    }
    if pairs.len() < MIN_VIEWS {
        return Err(IngestError::Calibration(format!(
            "stereo: only {} of {} pairs show a {} chessboard in both images, need at least \
             {MIN_VIEWS}; used: [{}]; skipped: [{}]",
            pairs.len(),
            left.len(),
            board.describe(),
            pairs
                .iter()
                .map(|p| format!("{} + {}", p.left.display(), p.right.display()))
                .collect::<Vec<_>>()
                .join(", "),
            skipped
                .iter()
                .map(|s| format!(
                    "{} + {} ({})",
                    s.left.display(),
                    s.right.display(),
                    s.reason
                ))
                .collect::<Vec<_>>()
                .join(", "),
        )));
    }

    let object_points = board.views(pairs.len());
    let mut k1 = Mat::from_slice_2d(&left_intrinsics.camera_matrix())?;
    let mut d1 = Mat::from_slice_2d(&[left_intrinsics.distortion.to_array()])?;
    let mut k2 = Mat::from_slice_2d(&right_intrinsics.camera_matrix())?;
    let mut d2 = Mat::from_slice_2d(&[right_intrinsics.distortion.to_array()])?;
    let (mut r, mut t, mut e, mut f) = (
        Mat::default(),
        Mat::default(),
        Mat::default(),
        Mat::default(),
    );
    let rms_px = calib3d::stereo_calibrate(
        &object_points,
        &left_points,
        &right_points,
        &mut k1,
        &mut d1,
        &mut k2,
        &mut d2,
        left_size,
        &mut r,
        &mut t,
        &mut e,
        &mut f,
        calib3d::CALIB_FIX_INTRINSIC,
        // OpenCV's default for stereoCalibrate.
        TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 30, 1e-6)?,
    )
    .map_err(|e| IngestError::Calibration(format!("stereoCalibrate failed: {e}")))?;

    let rotation = mat3(&r)?;
    let translation_m = vec3(&t)?;
    let essential = mat3(&e)?;
    let fundamental = mat3(&f)?;
    let baseline_m = translation_m.iter().map(|v| v * v).sum::<f64>().sqrt();
    let finite = rotation
        .iter()
        .chain(&essential)
        .chain(&fundamental)
        .flatten()
        .chain(&translation_m)
        .all(|v| v.is_finite())
        && rms_px.is_finite();
    if !finite {
        return Err(IngestError::Calibration(format!(
            "stereoCalibrate gave a non-finite result: R {rotation:?}, T {translation_m:?}, \
             RMS {rms_px} px"
        )));
    }
    Ok(StereoCalibration {
        rms_px,
        rotation,
        translation_m,
        baseline_m,
        essential,
        fundamental,
        pairs,
        skipped,
    })
}

/// A chessboard: its inner-corner grid and the corners' board coordinates in metres.
struct Board {
    cols: i32,
    rows: i32,
    points: Vector<Point3f>,
    refinement: CornerRefinement,
}

impl Board {
    fn new((cols, rows): (i32, i32), square_m: f64, refinement: CornerRefinement) -> Result<Self> {
        refinement.validate()?;
        if cols < 2 || rows < 2 {
            return Err(IngestError::InvalidParams(format!(
                "chessboard pattern {cols}×{rows}: need at least 2×2 inner corners"
            )));
        }
        if !(square_m.is_finite() && square_m > 0.0) {
            return Err(IngestError::InvalidParams(format!(
                "chessboard square size {square_m} m: must be positive and finite"
            )));
        }
        let mut points = Vector::with_capacity((cols * rows) as usize);
        for r in 0..rows {
            for c in 0..cols {
                points.push(Point3f::new(
                    (f64::from(c) * square_m) as f32,
                    (f64::from(r) * square_m) as f32,
                    0.0,
                ));
            }
        }
        Ok(Self {
            cols,
            rows,
            points,
            refinement,
        })
    }

    fn size(&self) -> Size {
        Size::new(self.cols, self.rows)
    }

    fn describe(&self) -> String {
        format!("{}×{}", self.cols, self.rows)
    }

    fn not_found(&self) -> String {
        format!("no {} chessboard found", self.describe())
    }

    /// The board's points once per view.
    fn views(&self, n: usize) -> Vector<Vector<Point3f>> {
        (0..n).map(|_| self.points.clone()).collect()
    }
}

/// Reads one image; returns its size and, when the board is found, its refined corners.
fn detect(path: &Path, board: &Board) -> Result<(Size, Option<Vector<Point2f>>)> {
    // imread says nothing about why it failed; a missing or unreadable file gets an io error.
    std::fs::metadata(path).map_err(|source| IngestError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let image_err = |reason: String| IngestError::Image {
        path: path.to_path_buf(),
        reason,
    };
    let image = imgcodecs::imread(path.as_os_str(), imgcodecs::IMREAD_COLOR)
        .map_err(|e| image_err(format!("cannot decode: {e}")))?;
    if image.empty() {
        return Err(image_err(
            "cannot decode (not an image OpenCV reads)".into(),
        ));
    }
    let size = image.size()?;
    let mut gray = Mat::default();
    imgproc::cvt_color_def(&image, &mut gray, imgproc::COLOR_BGR2GRAY)
        .map_err(|e| image_err(format!("grey conversion: {e}")))?;

    let mut corners: Vector<Point2f> = Vector::new();
    let found = calib3d::find_chessboard_corners(
        &gray,
        board.size(),
        &mut corners,
        calib3d::CALIB_CB_ADAPTIVE_THRESH
            | calib3d::CALIB_CB_NORMALIZE_IMAGE
            | calib3d::CALIB_CB_FAST_CHECK,
    )
    .map_err(|e| image_err(format!("findChessboardCorners: {e}")))?;
    if !found || corners.len() != (board.cols * board.rows) as usize {
        return Ok((size, None));
    }
    let refinement = &board.refinement;
    imgproc::corner_sub_pix(
        &gray,
        &mut corners,
        Size::new(refinement.half_window_px, refinement.half_window_px),
        Size::new(-1, -1),
        TermCriteria::new(
            core::TermCriteria_COUNT + core::TermCriteria_EPS,
            refinement.max_iterations,
            refinement.epsilon_px,
        )?,
    )
    .map_err(|e| image_err(format!("cornerSubPix: {e}")))?;
    Ok((size, Some(corners)))
}

fn check_same_size(path: &Path, size: Size, first: Size, first_path: &Path) -> Result<()> {
    if size == first {
        return Ok(());
    }
    Err(IngestError::Image {
        path: path.to_path_buf(),
        reason: format!(
            "is {}×{} px, but {} is {}×{} px; all calibration images must be the same size",
            size.width,
            size.height,
            first_path.display(),
            first.width,
            first.height
        ),
    })
}

fn intrinsics_size(camera: &CameraIntrinsics) -> Result<Size> {
    let w = i32::try_from(camera.image_width_px).ok().filter(|w| *w > 0);
    let h = i32::try_from(camera.image_height_px)
        .ok()
        .filter(|h| *h > 0);
    match (w, h) {
        (Some(w), Some(h)) => Ok(Size::new(w, h)),
        _ => Err(IngestError::InvalidParams(format!(
            "intrinsics for an image of {}×{} px",
            camera.image_width_px, camera.image_height_px
        ))),
    }
}

fn check_intrinsics_size(path: &Path, size: Size, expected: Size, side: &str) -> Result<()> {
    if size == expected {
        return Ok(());
    }
    Err(IngestError::Image {
        path: path.to_path_buf(),
        reason: format!(
            "is {}×{} px, but the {side} camera's intrinsics are for {}×{} px",
            size.width, size.height, expected.width, expected.height
        ),
    })
}

fn join_paths<'a>(paths: impl Iterator<Item = &'a Path>) -> String {
    paths
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A 3×3 `CV_64F` matrix, row by row.
fn mat3(m: &Mat) -> Result<[[f64; 3]; 3]> {
    let values = f64_values(m, 9)?;
    Ok([
        [values[0], values[1], values[2]],
        [values[3], values[4], values[5]],
        [values[6], values[7], values[8]],
    ])
}

fn vec3(m: &Mat) -> Result<[f64; 3]> {
    let v = f64_values(m, 3)?;
    Ok([v[0], v[1], v[2]])
}

fn vec5(m: &Mat) -> Result<[f64; 5]> {
    let v = f64_values(m, 5)?;
    Ok([v[0], v[1], v[2], v[3], v[4]])
}

/// The `n` values of a continuous single-channel `CV_64F` matrix, in memory order.
fn f64_values(m: &Mat, n: usize) -> Result<Vec<f64>> {
    if m.typ() != core::CV_64F || m.total() != n || !m.is_continuous() {
        return Err(IngestError::Internal(format!(
            "expected {n} continuous f64 values from OpenCV, got a {}×{} matrix of type {}",
            m.rows(),
            m.cols(),
            m.typ()
        )));
    }
    Ok(m.data_typed::<f64>()?.to_vec())
}
