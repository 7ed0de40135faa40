//! Shared helpers: data paths, random cameras, statistics.

use std::path::{Path, PathBuf};

use crosswatch_geometry::{CameraModel, Distortion, Intrinsics};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::Rng;

/// A file or folder under the shared data folder (`/work/shared/data`, beside the
/// repository root). Panics with a clear message when it is missing: tests never skip.
pub fn shared_data(relative: &str) -> PathBuf {
    let path = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../../shared/data")
    .join(relative);
    assert!(
        path.exists(),
        "missing shared data {}: these tests need the shared data folder beside the \
         repository (see shared/data/README.md); they do not skip",
        path.display()
    );
    path
}

/// A file of the workspace (relative to the workspace root).
pub fn workspace_file(relative: &str) -> PathBuf {
    let path = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("..")
    .join(relative);
    assert!(path.exists(), "missing workspace file {}", path.display());
    path
}

pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

pub fn median(values: &mut [f64]) -> f64 {
    assert!(!values.is_empty(), "median of nothing");
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

pub fn distance2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

pub fn distance3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Image size of the random cameras.
pub const WIDTH_PX: f64 = 1920.0;
pub const HEIGHT_PX: f64 = 1080.0;

pub fn in_image(pixel_px: [f64; 2]) -> bool {
    (0.0..WIDTH_PX).contains(&pixel_px[0]) && (0.0..HEIGHT_PX).contains(&pixel_px[1])
}

/// A random traffic-camera-like pinhole camera: centre 3–30 m above the ground, looking at a
/// ground target 0.3–3 heights away (depression 18°–73°), with a small roll. Returns the
/// camera and its ground target.
pub fn random_camera(
    rng: &mut impl Rng,
    min_focal_px: f64,
    distortion: Distortion,
) -> (CameraModel, [f64; 2]) {
    let height_m = rng.random_range(3.0..30.0);
    let centre = Vector3::new(
        rng.random_range(-20.0..20.0),
        rng.random_range(-20.0..20.0),
        height_m,
    );
    let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
    let reach_m = height_m * rng.random_range(0.3..3.0);
    let target = [
        centre[0] + reach_m * azimuth.cos(),
        centre[1] + reach_m * azimuth.sin(),
    ];
    random_camera_looking_at(
        rng,
        min_focal_px,
        distortion,
        centre,
        Vector3::new(target[0], target[1], 0.0),
    )
}

/// A random camera at `centre` looking at `target` (world, metres).
pub fn random_camera_looking_at(
    rng: &mut impl Rng,
    min_focal_px: f64,
    distortion: Distortion,
    centre: Vector3<f64>,
    target: Vector3<f64>,
) -> (CameraModel, [f64; 2]) {
    let z = (target - centre).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let look = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), rng.random_range(-0.1..0.1));
    let rotation = roll.matrix() * look;
    let translation = -(rotation * centre);
    let fx = rng.random_range(min_focal_px..2000.0);
    let intrinsics = Intrinsics {
        fx_px: fx,
        fy_px: fx * rng.random_range(0.98..1.02),
        cx_px: WIDTH_PX / 2.0 + rng.random_range(-20.0..20.0),
        cy_px: HEIGHT_PX / 2.0 + rng.random_range(-20.0..20.0),
        skew_px: rng.random_range(-0.5..0.5),
    };
    let camera = CameraModel::new(intrinsics, distortion, rotation, translation)
        .expect("valid random camera");
    (camera, [target[0], target[1]])
}

/// Mild lens distortion, monotonic over the image for focal lengths ≥ 1000 px on 1920×1080
/// (normalised radius ≤ 1.1, where d(r·radial)/dr ≥ 1 − 0.36 − 0.15 > 0).
pub fn mild_distortion(rng: &mut impl Rng) -> Distortion {
    Distortion {
        k1: rng.random_range(-0.1..0.1),
        k2: rng.random_range(-0.02..0.02),
        k3: rng.random_range(-0.002..0.002),
        p1: rng.random_range(-5e-4..5e-4),
        p2: rng.random_range(-5e-4..5e-4),
    }
}
