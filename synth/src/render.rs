//! Rendering: the textured ground seen by each camera (computed once per camera, with
//! the lens distortion: every pixel's ray is intersected with the ground), and road
//! users drawn on it as shaded solids in painter's order (farthest first). The same
//! drawing fills a label image, from which each road user's visible share is counted.

use crosswatch_geometry::CameraModel;
use opencv::core::{
    self, CV_8UC1, CV_8UC3, Mat, MatTraitConst, MatTraitConstManual, MatTraitManual, Point,
    Point2f, Rect, Scalar, Size, Vector,
};
use opencv::imgproc;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::crops::Crop;
use crate::error::{Result, opencv_error as cv};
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

/// A road user as drawn in one camera: its faces' image polygons and colours, or a
/// billboard of a real person's image.
pub struct Projected {
    /// Index of the actor in the scene.
    pub actor: usize,
    /// Distance of the camera centre to the footprint centre, metres (painter's order).
    pub depth_m: f64,
    polygons: Vec<(Vector<Point>, Scalar)>,
    billboard: Option<Billboard>,
    /// Bounding box of all projected vertices, `[left, top, right, bottom]` px.
    pub bounds_px: [f64; 4],
}

/// A person's crop warped into the frame: the part of the frame it covers, with its colour
/// and opacity there.
struct Billboard {
    roi: Rect,
    bgr: Mat,
    alpha: Mat,
}

/// Opacity above which a billboard's pixel belongs to the person (labels, visibility).
const BILLBOARD_SOLID: u8 = 128;

/// A real person's image as one camera shows it.
pub struct PersonImage<'a> {
    pub crop: &'a Crop,
    /// The person's height, metres.
    pub height_m: f64,
    /// Flipped left to right (a person walking the other way across the image).
    pub mirrored: bool,
}

/// Projects a person standing at `pose` as a billboard: an upright rectangle through the
/// footprint centre, facing the camera, `person.height_m` tall and as wide as the crop's
/// aspect makes it, the crop's bottom on the ground. `None` when a corner is behind the
/// camera or the billboard misses the frame.
pub fn project_billboard(
    model: &CameraModel,
    index: usize,
    pose: &Pose,
    person: &PersonImage<'_>,
    frame_px: [u32; 2],
    path: &std::path::Path,
) -> Result<Option<Projected>> {
    let cv = cv(path);
    let PersonImage {
        crop,
        height_m,
        mirrored,
    } = *person;
    let centre = model.centre_in_world();
    let (dx, dy) = (pose.x_m - centre[0], pose.y_m - centre[1]);
    let depth_m = dx.hypot(dy);
    if depth_m < 1e-6 {
        return Ok(None);
    }
    let (crop_w, crop_h) = (crop.bgr.cols(), crop.bgr.rows());
    let half_width_m = 0.5 * height_m * f64::from(crop_w) / f64::from(crop_h);
    // Image right when looking along the view: view × up.
    let right = [dy / depth_m, -dx / depth_m];
    let corner = |side: f64, z: f64| {
        model.project([
            pose.x_m + side * half_width_m * right[0],
            pose.y_m + side * half_width_m * right[1],
            z,
        ])
    };
    let (Some(tl), Some(tr), Some(bl), Some(br)) = (
        corner(-1.0, height_m),
        corner(1.0, height_m),
        corner(-1.0, 0.0),
        corner(1.0, 0.0),
    ) else {
        return Ok(None);
    };
    let xs = [tl[0], tr[0], bl[0], br[0]];
    let ys = [tl[1], tr[1], bl[1], br[1]];
    let bounds = [
        xs.iter().copied().fold(f64::INFINITY, f64::min),
        ys.iter().copied().fold(f64::INFINITY, f64::min),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    ];
    let left = bounds[0].floor().max(0.0) as i32;
    let top = bounds[1].floor().max(0.0) as i32;
    let right_px = bounds[2].ceil().min(f64::from(frame_px[0])) as i32;
    let bottom_px = bounds[3].ceil().min(f64::from(frame_px[1])) as i32;
    if right_px - left < 1 || bottom_px - top < 1 {
        return Ok(None);
    }
    let roi = Rect::new(left, top, right_px - left, bottom_px - top);
    let (w, h) = (f64::from(crop_w) as f32, f64::from(crop_h) as f32);
    let source: [(f32, f32); 3] = if mirrored {
        [(w, 0.0), (0.0, 0.0), (w, h)]
    } else {
        [(0.0, 0.0), (w, 0.0), (0.0, h)]
    };
    let at = |p: [f64; 2]| {
        Point2f::new(
            (p[0] - f64::from(left)) as f32,
            (p[1] - f64::from(top)) as f32,
        )
    };
    let src = Vector::<Point2f>::from_iter(source.iter().map(|&(x, y)| Point2f::new(x, y)));
    let dst = Vector::<Point2f>::from_iter([at(tl), at(tr), at(bl)]);
    let affine = imgproc::get_affine_transform(&src, &dst).map_err(&cv)?;
    let warp = |image: &Mat, interpolation: i32| -> Result<Mat> {
        let mut out = Mat::default();
        imgproc::warp_affine(
            image,
            &mut out,
            &affine,
            Size::new(roi.width, roi.height),
            interpolation,
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .map_err(&cv)?;
        Ok(out)
    };
    let bgr = warp(&crop.bgr, imgproc::INTER_AREA)?;
    let alpha = warp(&crop.alpha, imgproc::INTER_LINEAR)?;
    // The person's box is that of its solid pixels, not of the crop's rectangle.
    let mut solid = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
    let opacity = alpha.data_bytes().map_err(&cv)?;
    for r in 0..roi.height {
        for c in 0..roi.width {
            if opacity[(r * roi.width + c) as usize] >= BILLBOARD_SOLID {
                solid = [
                    solid[0].min(c),
                    solid[1].min(r),
                    solid[2].max(c),
                    solid[3].max(r),
                ];
            }
        }
    }
    if solid[0] > solid[2] {
        return Ok(None);
    }
    let bounds_px = [
        f64::from(left + solid[0]),
        f64::from(top + solid[1]),
        f64::from(left + solid[2] + 1),
        f64::from(top + solid[3] + 1),
    ];
    Ok(Some(Projected {
        actor: index,
        depth_m,
        polygons: Vec::new(),
        billboard: Some(Billboard { roi, bgr, alpha }),
        bounds_px,
    }))
}

/// Blends a billboard into `image` (by its opacity) and writes `label` where it is solid.
fn draw_billboard(
    b: &Billboard,
    image: &mut Mat,
    labels: &mut Mat,
    label: u8,
    path: &std::path::Path,
) -> Result<()> {
    let cv = cv(path);
    let width = image.cols() as usize;
    let (bgr, alpha) = (
        b.bgr.data_bytes().map_err(&cv)?,
        b.alpha.data_bytes().map_err(&cv)?,
    );
    let (rw, rh) = (b.roi.width as usize, b.roi.height as usize);
    let (x0, y0) = (b.roi.x as usize, b.roi.y as usize);
    {
        let pixels = image.data_bytes_mut().map_err(&cv)?;
        for r in 0..rh {
            for c in 0..rw {
                let a = u32::from(alpha[r * rw + c]);
                if a == 0 {
                    continue;
                }
                let i = ((y0 + r) * width + x0 + c) * 3;
                let j = (r * rw + c) * 3;
                for k in 0..3 {
                    let v =
                        (u32::from(bgr[j + k]) * a + u32::from(pixels[i + k]) * (255 - a) + 127)
                            / 255;
                    pixels[i + k] = v as u8;
                }
            }
        }
    }
    let marks = labels.data_bytes_mut().map_err(&cv)?;
    for r in 0..rh {
        for c in 0..rw {
            if alpha[r * rw + c] >= BILLBOARD_SOLID {
                marks[(y0 + r) * width + x0 + c] = label;
            }
        }
    }
    Ok(())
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
        billboard: None,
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
        if let Some(b) = &item.billboard {
            draw_billboard(b, image, labels, (i + 1) as u8, path)?;
            continue;
        }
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
    if let Some(b) = &item.billboard {
        let alpha = b.alpha.data_bytes().map_err(cv(path))?;
        return Ok(alpha.iter().filter(|&&a| a >= BILLBOARD_SOLID).count() as u64);
    }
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
