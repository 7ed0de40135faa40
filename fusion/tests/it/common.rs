//! Synthetic cameras, scenes and images with known ground truth.

use crosswatch_fusion::{FusionCamera, FusionParams, GrayImage, Observation};
use crosswatch_geometry::{CameraModel, Distortion, Intrinsics};
use crosswatch_schema::RoadUserClass;
use nalgebra::{Matrix3, Vector3};

/// A camera at `centre_m` looking at `target_m` (x right, y down in the image), with the
/// given lens distortion.
pub fn look_at(
    centre_m: [f64; 3],
    target_m: [f64; 3],
    focal_px: f64,
    size_px: [u32; 2],
    distortion: Distortion,
) -> CameraModel {
    let centre = Vector3::from(centre_m);
    let z = (Vector3::from(target_m) - centre).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let rotation_camera_from_world =
        Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let translation_camera_from_world_m = -(rotation_camera_from_world * centre);
    CameraModel::new(
        Intrinsics::new(
            focal_px,
            focal_px,
            f64::from(size_px[0]) / 2.0,
            f64::from(size_px[1]) / 2.0,
        ),
        distortion,
        rotation_camera_from_world,
        translation_camera_from_world_m,
    )
    .expect("a valid synthetic camera")
}

pub const SIZE_PX: [u32; 2] = [1280, 720];

/// Three cameras with lens distortion on masts around a 20 m × 20 m intersection centred on
/// the origin.
pub fn three_cameras() -> Vec<FusionCamera> {
    let barrel = Distortion {
        k1: -0.25,
        k2: 0.08,
        k3: 0.0,
        p1: 5e-4,
        p2: -3e-4,
    };
    let mild = Distortion {
        k1: -0.1,
        k2: 0.01,
        k3: 0.0,
        p1: 0.0,
        p2: 2e-4,
    };
    [
        ("C1", [-14.0, -12.0, 8.0], barrel),
        ("C2", [15.0, -10.0, 7.0], mild),
        ("C3", [2.0, 16.0, 9.0], barrel),
    ]
    .into_iter()
    .map(|(name, centre, distortion)| FusionCamera {
        camera_id: name.to_string(),
        model: look_at(centre, [0.0, 0.0, 0.0], 700.0, SIZE_PX, distortion),
        image_size_px: SIZE_PX,
    })
    .collect()
}

/// Two distorted cameras 5 m apart looking at the same area from similar directions (a
/// template of the ground looks alike in both, as NCC needs).
pub fn stereo_pair() -> Vec<FusionCamera> {
    let barrel = Distortion {
        k1: -0.25,
        k2: 0.08,
        k3: 0.0,
        p1: 5e-4,
        p2: -3e-4,
    };
    [("C1", [-14.0, -12.0, 8.0]), ("C1b", [-10.0, -15.0, 8.5])]
        .into_iter()
        .map(|(name, centre)| FusionCamera {
            camera_id: name.to_string(),
            model: look_at(centre, [0.0, 0.0, 0.0], 700.0, SIZE_PX, barrel),
            image_size_px: SIZE_PX,
        })
        .collect()
}

/// The box of a standing road user in one camera: its bottom centre is exactly the
/// projection of `ground_m`, its height the projection of a point `height_m` above it and
/// its width `width_fraction` of the height. `None` when the camera does not see it.
pub fn box_of(
    camera: &FusionCamera,
    camera_index: usize,
    track_id: u64,
    ground_m: [f64; 2],
    height_m: f64,
) -> Option<Observation> {
    let foot = camera.model.project([ground_m[0], ground_m[1], 0.0])?;
    let head = camera.model.project([ground_m[0], ground_m[1], height_m])?;
    let [w, h] = [
        f64::from(camera.image_size_px[0]),
        f64::from(camera.image_size_px[1]),
    ];
    if !(foot[0] > 0.0 && foot[0] < w && foot[1] > 0.0 && foot[1] < h - 3.0) {
        return None;
    }
    let height_px = (foot[1] - head[1]).abs().max(4.0);
    let width_px = 0.4 * height_px;
    Some(Observation {
        camera: camera_index,
        track_id,
        class: RoadUserClass::Pedestrian,
        left_px: foot[0] - 0.5 * width_px,
        top_px: foot[1] - height_px,
        width_px,
        height_px,
        heading_rad: None,
    })
}

/// A smooth pseudo-random grey texture on the ground plane (value noise on a 0.15 m grid,
/// bilinear), in [0, 255].
pub fn ground_texture(ground_m: [f64; 2]) -> f64 {
    const CELL_M: f64 = 0.15;
    let (gx, gy) = (ground_m[0] / CELL_M, ground_m[1] / CELL_M);
    let (ix, iy) = (gx.floor(), gy.floor());
    let (fx, fy) = (gx - ix, gy - iy);
    let value = |x: i64, y: i64| -> f64 {
        let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        h ^= h >> 31;
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 29;
        (h % 256) as f64
    };
    let (x0, y0) = (ix as i64, iy as i64);
    let top = value(x0, y0) * (1.0 - fx) + value(x0 + 1, y0) * fx;
    let bottom = value(x0, y0 + 1) * (1.0 - fx) + value(x0 + 1, y0 + 1) * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Renders the textured ground plane through a camera (sky = 0).
pub fn render_ground(camera: &FusionCamera) -> Vec<u8> {
    let [w, h] = [
        camera.image_size_px[0] as usize,
        camera.image_size_px[1] as usize,
    ];
    let mut data = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            if let Ok(g) = camera.model.pixel_to_ground([x as f64, y as f64]) {
                data[y * w + x] = ground_texture(g).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    data
}

pub fn gray<'a>(camera: &FusionCamera, data: &'a [u8]) -> GrayImage<'a> {
    GrayImage {
        width_px: camera.image_size_px[0] as usize,
        height_px: camera.image_size_px[1] as usize,
        data,
    }
}

pub fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Fusion parameters for the fixtures' road users ([`box_of`]): vertical segments without
/// depth, whose box's bottom centre is their position, so no footprint depth is added.
pub fn point_targets() -> FusionParams {
    FusionParams {
        footprint_half_depth_m: [0.0; 4],
        footprint_half_depth_std_m: [0.0; 4],
        ..FusionParams::default()
    }
}

/// The box of a cuboid road user (`length_m` along `heading_rad`, `width_m` across,
/// `height_m` tall) centred on `centre_m`: the bounding box of its eight projected corners.
/// `None` when a corner is behind the camera or the box leaves the image.
#[allow(clippy::too_many_arguments)]
pub fn cuboid_box_of(
    camera: &FusionCamera,
    camera_index: usize,
    track_id: u64,
    class: RoadUserClass,
    centre_m: [f64; 2],
    [length_m, width_m, height_m]: [f64; 3],
    heading_rad: f64,
) -> Option<Observation> {
    let (c, s) = (heading_rad.cos(), heading_rad.sin());
    let (mut min, mut max) = ([f64::MAX; 2], [f64::MIN; 2]);
    for along in [-0.5, 0.5] {
        for across in [-0.5, 0.5] {
            for z in [0.0, height_m] {
                let (a, b) = (along * length_m, across * width_m);
                let corner = [centre_m[0] + a * c - b * s, centre_m[1] + a * s + b * c, z];
                let p = camera.model.project(corner)?;
                for i in 0..2 {
                    min[i] = min[i].min(p[i]);
                    max[i] = max[i].max(p[i]);
                }
            }
        }
    }
    let [w, h] = [
        f64::from(camera.image_size_px[0]),
        f64::from(camera.image_size_px[1]),
    ];
    if !(min[0] > 0.0 && min[1] > 0.0 && max[0] < w && max[1] < h - 3.0) {
        return None;
    }
    Some(Observation {
        camera: camera_index,
        track_id,
        class,
        left_px: min[0],
        top_px: min[1],
        width_px: max[0] - min[0],
        height_px: max[1] - min[1],
        heading_rad: None,
    })
}
