//! Rendering: the textured ground seen by each camera (computed once per camera, with
//! the lens distortion: every pixel's ray is intersected with the ground), and road
//! users drawn on it as shaded solids in painter's order (farthest first). The same
//! drawing fills a label image, from which each road user's visible share is counted.

use crosswatch_geometry::CameraModel;
use opencv::core::{
    CV_8UC1, CV_8UC3, Mat, MatTraitConstManual, MatTraitManual, Point, Scalar, Vector,
};
use opencv::imgproc;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::error::{Result, SynthError};
use crate::scene::{Actor, Pose, Road, Scene, Shape};

/// Ground texture resolution, metres per texel.
const TEXEL_M: f64 = 0.04;
/// Half the side of the textured square around the origin, metres.
const TEXTURE_HALF_M: f64 = 40.0;
/// Edges of a face are split into this many pieces before projection, so that the
/// drawn outline follows the lens distortion.
const EDGE_PIECES: usize = 6;
/// Sides of the prism that stands for a cylinder.
const CYLINDER_SIDES: usize = 10;

fn cv(path: &std::path::Path) -> impl Fn(opencv::Error) -> SynthError + '_ {
    move |source| SynthError::OpenCv {
        path: path.to_owned(),
        source,
    }
}

/// The top-down ground texture: asphalt with noise on the roads, lane and edge lines,
/// zebra stripes, textured pavement elsewhere. BGR, row-major, y up.
pub struct GroundTexture {
    side_px: usize,
    bgr: Vec<u8>,
}

impl GroundTexture {
    /// The texture of `scene`, its noise drawn from the scene's seed.
    pub fn new(scene: &Scene) -> GroundTexture {
        let side_px = (2.0 * TEXTURE_HALF_M / TEXEL_M).round() as usize;
        let mut rng = StdRng::seed_from_u64(scene.seed ^ 0x5eed_7e47);
        // Two octaves of value noise: 0.32 m cells and per-texel grain.
        let coarse_px = 8usize;
        let coarse_side = side_px / coarse_px + 2;
        let coarse: Vec<f64> = (0..coarse_side * coarse_side)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut bgr = vec![0u8; side_px * side_px * 3];
        for row in 0..side_px {
            let y_m = TEXTURE_HALF_M - (row as f64 + 0.5) * TEXEL_M;
            for col in 0..side_px {
                let x_m = -TEXTURE_HALF_M + (col as f64 + 0.5) * TEXEL_M;
                let (cx, cy) = (col as f64 / coarse_px as f64, row as f64 / coarse_px as f64);
                let (ix, iy) = (cx as usize, cy as usize);
                let (fx, fy) = (cx - ix as f64, cy - iy as f64);
                let at = |i: usize, j: usize| coarse[j * coarse_side + i];
                let smooth = at(ix, iy) * (1.0 - fx) * (1.0 - fy)
                    + at(ix + 1, iy) * fx * (1.0 - fy)
                    + at(ix, iy + 1) * (1.0 - fx) * fy
                    + at(ix + 1, iy + 1) * fx * fy;
                let grain: f64 = rng.random_range(-1.0..1.0);
                let colour = ground_colour(scene, x_m, y_m, smooth, grain);
                let i = (row * side_px + col) * 3;
                bgr[i..i + 3].copy_from_slice(&colour);
            }
        }
        GroundTexture { side_px, bgr }
    }

    /// Bilinear sample at a ground point; outside the textured square, plain pavement.
    fn sample(&self, x_m: f64, y_m: f64) -> [u8; 3] {
        let col = (x_m + TEXTURE_HALF_M) / TEXEL_M - 0.5;
        let row = (TEXTURE_HALF_M - y_m) / TEXEL_M - 0.5;
        let max = (self.side_px - 2) as f64;
        if !(0.0..max).contains(&col) || !(0.0..max).contains(&row) {
            return [118, 128, 124];
        }
        let (c0, r0) = (col as usize, row as usize);
        let (fc, fr) = (col - c0 as f64, row - r0 as f64);
        let px = |r: usize, c: usize, k: usize| f64::from(self.bgr[(r * self.side_px + c) * 3 + k]);
        let mut out = [0u8; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let v = px(r0, c0, k) * (1.0 - fc) * (1.0 - fr)
                + px(r0, c0 + 1, k) * fc * (1.0 - fr)
                + px(r0 + 1, c0, k) * (1.0 - fc) * fr
                + px(r0 + 1, c0 + 1, k) * fc * fr;
            *o = v.round().clamp(0.0, 255.0) as u8;
        }
        out
    }
}

fn on_road(scene: &Scene, x_m: f64, y_m: f64) -> Option<(Road, f64)> {
    scene.roads.iter().find_map(|&r| match r {
        Road::AlongX { half_width_m } if y_m.abs() <= half_width_m => Some((r, y_m)),
        Road::AlongY { half_width_m } if x_m.abs() <= half_width_m => Some((r, x_m)),
        _ => None,
    })
}

fn ground_colour(scene: &Scene, x_m: f64, y_m: f64, smooth: f64, grain: f64) -> [u8; 3] {
    let paint = |v: f64| [v as u8, v as u8, (v + 4.0).min(255.0) as u8];
    for cw in &scene.crosswalks {
        let [x0, y0, x1, y1] = cw.rect_m;
        if (x0..=x1).contains(&x_m) && (y0..=y1).contains(&y_m) {
            let along = if cw.stripes_along_y {
                x_m - x0
            } else {
                y_m - y0
            };
            if along.rem_euclid(1.0) < 0.5 {
                return paint(205.0 + 12.0 * smooth + 8.0 * grain);
            }
        }
    }
    if let Some((road, across_m)) = on_road(scene, x_m, y_m) {
        let (half, along_m) = match road {
            Road::AlongX { half_width_m } => (half_width_m, x_m),
            Road::AlongY { half_width_m } => (half_width_m, y_m),
        };
        // Inside the junction of two roads: no lane lines.
        let junction = scene.roads.len() > 1
            && scene.roads.iter().all(|r| match *r {
                Road::AlongX { half_width_m } => y_m.abs() <= half_width_m,
                Road::AlongY { half_width_m } => x_m.abs() <= half_width_m,
            });
        let centre_dash = across_m.abs() < 0.07 && along_m.rem_euclid(6.0) < 3.0;
        let edge = (half - across_m.abs()) < 0.2 && (half - across_m.abs()) > 0.05;
        if !junction && (centre_dash || edge) {
            return paint(215.0 + 10.0 * grain);
        }
        return paint(78.0 + 14.0 * smooth + 12.0 * grain);
    }
    // Pavement: light grey-brown slabs with joints every 1.2 m.
    let joint = x_m.rem_euclid(1.2) < 0.05 || y_m.rem_euclid(1.2) < 0.05;
    let v = if joint {
        95.0
    } else {
        140.0 + 16.0 * smooth + 10.0 * grain
    };
    [(v - 8.0) as u8, v as u8, (v + 6.0).min(255.0) as u8]
}

/// The empty scene as camera `model` sees it (`width_px` × `height_px`, BGR): every
/// pixel's viewing ray meets the ground; above the horizon, a plain sky.
pub fn background(
    texture: &GroundTexture,
    model: &CameraModel,
    width_px: u32,
    height_px: u32,
    path: &std::path::Path,
) -> Result<Mat> {
    let mut img = Mat::new_rows_cols_with_default(
        height_px as i32,
        width_px as i32,
        CV_8UC3,
        Scalar::all(0.0),
    )
    .map_err(cv(path))?;
    let data = img.data_bytes_mut().map_err(cv(path))?;
    let centre = model.centre_in_world();
    for v in 0..height_px as usize {
        for u in 0..width_px as usize {
            let pixel = [u as f64 + 0.5, v as f64 + 0.5];
            let colour = match model.ray_in_world(pixel) {
                Ok(ray) if ray.direction_in_world[2] < -1e-3 => {
                    let s = -centre[2] / ray.direction_in_world[2];
                    let x = centre[0] + s * ray.direction_in_world[0];
                    let y = centre[1] + s * ray.direction_in_world[1];
                    if s < 400.0 {
                        texture.sample(x, y)
                    } else {
                        [150, 160, 160]
                    }
                }
                _ => [215, 195, 170],
            };
            let i = (v * width_px as usize + u) * 3;
            data[i..i + 3].copy_from_slice(&colour);
        }
    }
    Ok(img)
}

/// One planar face of a solid: corners in the world frame and the outward normal.
struct Face {
    corners: Vec<[f64; 3]>,
    normal: [f64; 3],
    top: bool,
}

fn faces(actor: &Actor, pose: &Pose) -> Vec<Face> {
    let b = &actor.body;
    let (c, s) = (pose.heading_rad.cos(), pose.heading_rad.sin());
    let to_world = |fx: f64, fy: f64| [pose.x_m + c * fx - s * fy, pose.y_m + s * fx + c * fy];
    let footprint: Vec<[f64; 2]> = match b.shape {
        Shape::Cuboid => {
            let (l, w) = (b.length_m / 2.0, b.width_m / 2.0);
            vec![
                to_world(l, w),
                to_world(-l, w),
                to_world(-l, -w),
                to_world(l, -w),
            ]
        }
        Shape::Cylinder => (0..CYLINDER_SIDES)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / CYLINDER_SIDES as f64;
                to_world(b.length_m / 2.0 * a.cos(), b.width_m / 2.0 * a.sin())
            })
            .collect(),
    };
    let h = b.height_m;
    let n = footprint.len();
    let mut out = Vec::with_capacity(n + 1);
    for i in 0..n {
        let (p, q) = (footprint[i], footprint[(i + 1) % n]);
        // Counter-clockwise footprint: the outward normal is the edge turned clockwise.
        let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
        let len = ex.hypot(ey).max(1e-12);
        out.push(Face {
            corners: vec![
                [p[0], p[1], 0.0],
                [q[0], q[1], 0.0],
                [q[0], q[1], h],
                [p[0], p[1], h],
            ],
            normal: [ey / len, -ex / len, 0.0],
            top: false,
        });
    }
    out.push(Face {
        corners: footprint.iter().map(|p| [p[0], p[1], h]).collect(),
        normal: [0.0, 0.0, 1.0],
        top: true,
    });
    out
}

/// A road user as drawn in one camera: its faces' image polygons and colours.
pub struct Projected {
    /// Index of the actor in the scene.
    pub actor: usize,
    /// Distance of the camera centre to the footprint centre, metres (painter's order).
    pub depth_m: f64,
    polygons: Vec<(Vector<Point>, Scalar)>,
    /// Bounding box of all projected vertices, `[left, top, right, bottom]` px.
    pub bounds_px: [f64; 4],
}

/// Projects `actor` at `pose` into `model`; `None` when any part is behind the camera.
pub fn project_actor(
    model: &CameraModel,
    index: usize,
    actor: &Actor,
    pose: &Pose,
) -> Option<Projected> {
    let centre = model.centre_in_world();
    let light = {
        let l = [0.35_f64, -0.45, 0.82];
        let n = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        [l[0] / n, l[1] / n, l[2] / n]
    };
    let mut polygons = Vec::new();
    let mut bounds = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for face in faces(actor, pose) {
        let k = face.corners.len() as f64;
        let mid = face.corners.iter().fold([0.0; 3], |a, p| {
            [a[0] + p[0] / k, a[1] + p[1] / k, a[2] + p[2] / k]
        });
        let to_cam = [centre[0] - mid[0], centre[1] - mid[1], centre[2] - mid[2]];
        let facing =
            face.normal[0] * to_cam[0] + face.normal[1] * to_cam[1] + face.normal[2] * to_cam[2];
        let mut outline = Vector::<Point>::new();
        for (i, &p) in face.corners.iter().enumerate() {
            let q = face.corners[(i + 1) % face.corners.len()];
            for piece in 0..EDGE_PIECES {
                let f = piece as f64 / EDGE_PIECES as f64;
                let w = [
                    p[0] + f * (q[0] - p[0]),
                    p[1] + f * (q[1] - p[1]),
                    p[2] + f * (q[2] - p[2]),
                ];
                let px = model.project(w)?;
                bounds = [
                    bounds[0].min(px[0]),
                    bounds[1].min(px[1]),
                    bounds[2].max(px[0]),
                    bounds[3].max(px[1]),
                ];
                outline.push(Point::new(px[0].round() as i32, px[1].round() as i32));
            }
        }
        if facing <= 0.0 {
            continue; // back face: hidden by the solid's front faces
        }
        let lambert =
            (face.normal[0] * light[0] + face.normal[1] * light[1] + face.normal[2] * light[2])
                .max(0.0);
        let shade = if face.top { 1.0 } else { 0.45 + 0.45 * lambert };
        let [b, g, r] = actor.colour_bgr;
        let colour = Scalar::new(
            f64::from(b) * shade,
            f64::from(g) * shade,
            f64::from(r) * shade,
            0.0,
        );
        polygons.push((outline, colour));
    }
    let depth_m = (centre[0] - pose.x_m).hypot(centre[1] - pose.y_m);
    Some(Projected {
        actor: index,
        depth_m,
        polygons,
        bounds_px: bounds,
    })
}

/// Draws `items` (any order; sorted here, farthest first) on `image` and, with label
/// `i + 1` for `items[i]`, on `labels` (CV_8UC1, zeroed by the caller).
pub fn draw(
    items: &mut [Projected],
    image: &mut Mat,
    labels: &mut Mat,
    path: &std::path::Path,
) -> Result<()> {
    items.sort_by(|a, b| b.depth_m.total_cmp(&a.depth_m));
    for (i, item) in items.iter().enumerate() {
        let label = Scalar::all((i + 1) as f64);
        for (outline, colour) in &item.polygons {
            let mut polys = Vector::<Vector<Point>>::new();
            polys.push(outline.clone());
            imgproc::fill_poly(image, &polys, *colour, imgproc::LINE_8, 0, Point::new(0, 0))
                .map_err(cv(path))?;
            imgproc::fill_poly(labels, &polys, label, imgproc::LINE_8, 0, Point::new(0, 0))
                .map_err(cv(path))?;
        }
    }
    Ok(())
}

/// Pixels of `item` when drawn alone (clipped to the frame), counted on `scratch`
/// (CV_8UC1 of the frame size; left zeroed).
pub fn silhouette_px(item: &Projected, scratch: &mut Mat, path: &std::path::Path) -> Result<u64> {
    for (outline, _) in &item.polygons {
        let mut polys = Vector::<Vector<Point>>::new();
        polys.push(outline.clone());
        imgproc::fill_poly(
            scratch,
            &polys,
            Scalar::all(1.0),
            imgproc::LINE_8,
            0,
            Point::new(0, 0),
        )
        .map_err(cv(path))?;
    }
    let data = scratch.data_bytes_mut().map_err(cv(path))?;
    let count = data.iter().filter(|&&v| v != 0).count() as u64;
    data.fill(0);
    Ok(count)
}

/// Pixel counts per label of a label image (index = label).
pub fn label_counts(labels: &Mat, path: &std::path::Path) -> Result<[u64; 256]> {
    let mut counts = [0u64; 256];
    for &v in labels.data_bytes().map_err(cv(path))? {
        counts[usize::from(v)] += 1;
    }
    Ok(counts)
}

/// A zeroed single-channel image of the frame size.
pub fn zero_mask(width_px: u32, height_px: u32, path: &std::path::Path) -> Result<Mat> {
    Mat::new_rows_cols_with_default(height_px as i32, width_px as i32, CV_8UC1, Scalar::all(0.0))
        .map_err(cv(path))
}

pub(crate) fn opencv_error(path: &std::path::Path) -> impl Fn(opencv::Error) -> SynthError + '_ {
    cv(path)
}
