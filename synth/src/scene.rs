//! Scene definitions: the ground layout, the cameras and the road users' paths.
//!
//! World frame: metres, x east, y north, z up, the ground plane at z = 0 (the frame of
//! the log's `x_m`, `y_m`). A road user's position is the centre of its footprint.

use crosswatch_geometry::{CameraModel, Distortion, Intrinsics};
use crosswatch_schema::RoadUserClass;
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::error::{Result, SynthError};

/// The scenes [`scene`] knows.
pub const SCENES: [&str; 3] = ["crossing", "intersection", "plaza"];

/// Frame size of every synthetic camera, pixels.
pub const FRAME_SIZE_PX: [u32; 2] = [640, 480];

/// A road user's solid: a box or an upright cylinder (drawn as a 10-sided prism).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Cuboid,
    Cylinder,
}

/// Size and shape of a road user, metres (length along its heading).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    pub shape: Shape,
    pub length_m: f64,
    pub width_m: f64,
    pub height_m: f64,
}

impl Body {
    /// The typical body of a class: pedestrian 0.5 × 0.5 × 1.7 m (cylinder), cyclist
    /// 1.8 × 0.6 × 1.7, vehicle 4.5 × 1.8 × 1.5, heavy vehicle 10 × 2.5 × 3.2.
    pub fn of(class: RoadUserClass) -> Body {
        let (shape, length_m, width_m, height_m) = match class {
            RoadUserClass::Pedestrian => (Shape::Cylinder, 0.5, 0.5, 1.7),
            RoadUserClass::Cyclist => (Shape::Cuboid, 1.8, 0.6, 1.7),
            RoadUserClass::Vehicle => (Shape::Cuboid, 4.5, 1.8, 1.5),
            RoadUserClass::HeavyVehicle => (Shape::Cuboid, 10.0, 2.5, 3.2),
        };
        Body {
            shape,
            length_m,
            width_m,
            height_m,
        }
    }
}

/// A path on the ground: a dense polyline travelled at constant speed from `start_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundPath {
    /// Vertices `[x_m, y_m]`.
    pub points_m: Vec<[f64; 2]>,
    /// Cumulative arc length at each vertex, metres.
    lengths_m: Vec<f64>,
    pub speed_mps: f64,
    pub start_s: f64,
}

/// Where a road user is at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    /// Direction of travel, radians from the x axis (counter-clockwise).
    pub heading_rad: f64,
}

impl GroundPath {
    /// A path through `points_m` (at least two, distinct consecutive vertices).
    pub fn new(points_m: Vec<[f64; 2]>, speed_mps: f64, start_s: f64) -> GroundPath {
        let mut lengths_m = Vec::with_capacity(points_m.len());
        let mut total = 0.0;
        for (i, p) in points_m.iter().enumerate() {
            if i > 0 {
                let q = points_m[i - 1];
                total += (p[0] - q[0]).hypot(p[1] - q[1]);
            }
            lengths_m.push(total);
        }
        GroundPath {
            points_m,
            lengths_m,
            speed_mps,
            start_s,
        }
    }

    /// A straight segment.
    pub fn line(from_m: [f64; 2], to_m: [f64; 2], speed_mps: f64, start_s: f64) -> GroundPath {
        GroundPath::new(vec![from_m, to_m], speed_mps, start_s)
    }

    /// Straight from `from_m` to the start of a circular turn, the turn (centre
    /// `centre_m`, radius from the entry point, `sweep_rad` counter-clockwise when
    /// positive), then straight on for `exit_length_m`.
    pub fn turn(
        from_m: [f64; 2],
        entry_m: [f64; 2],
        centre_m: [f64; 2],
        sweep_rad: f64,
        exit_length_m: f64,
        speed_mps: f64,
        start_s: f64,
    ) -> GroundPath {
        let mut points = vec![from_m];
        let radius = (entry_m[0] - centre_m[0]).hypot(entry_m[1] - centre_m[1]);
        let a0 = (entry_m[1] - centre_m[1]).atan2(entry_m[0] - centre_m[0]);
        let steps = 24;
        for i in 0..=steps {
            let a = a0 + sweep_rad * f64::from(i) / f64::from(steps);
            points.push([
                centre_m[0] + radius * a.cos(),
                centre_m[1] + radius * a.sin(),
            ]);
        }
        let a1 = a0 + sweep_rad;
        // Tangent at the end of a counter-clockwise (positive) sweep is +90° from the radius.
        let tangent = a1 + sweep_rad.signum() * std::f64::consts::FRAC_PI_2;
        let end = *points.last().expect("turn has points");
        points.push([
            end[0] + exit_length_m * tangent.cos(),
            end[1] + exit_length_m * tangent.sin(),
        ]);
        GroundPath::new(points, speed_mps, start_s)
    }

    /// Total length, metres.
    pub fn length_m(&self) -> f64 {
        self.lengths_m.last().copied().unwrap_or(0.0)
    }

    /// The pose at time `t_s`; `None` before the start or after the end.
    pub fn pose(&self, t_s: f64) -> Option<Pose> {
        let s = (t_s - self.start_s) * self.speed_mps;
        if s < 0.0 || s > self.length_m() || self.points_m.len() < 2 {
            return None;
        }
        let i = match self.lengths_m.partition_point(|&l| l <= s) {
            0 => 1,
            n if n >= self.points_m.len() => self.points_m.len() - 1,
            n => n,
        };
        let (a, b) = (self.points_m[i - 1], self.points_m[i]);
        let seg = (self.lengths_m[i] - self.lengths_m[i - 1]).max(1e-12);
        let f = ((s - self.lengths_m[i - 1]) / seg).clamp(0.0, 1.0);
        Some(Pose {
            x_m: a[0] + f * (b[0] - a[0]),
            y_m: a[1] + f * (b[1] - a[1]),
            heading_rad: (b[1] - a[1]).atan2(b[0] - a[0]),
        })
    }
}

/// One road user.
#[derive(Debug, Clone, PartialEq)]
pub struct Actor {
    /// Ground-truth id, from 1.
    pub id: u64,
    pub class: RoadUserClass,
    pub body: Body,
    /// Base colour, BGR.
    pub colour_bgr: [u8; 3],
    pub path: GroundPath,
}

/// A road along the x or y axis, `half_width_m` each side of the axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Road {
    AlongX { half_width_m: f64 },
    AlongY { half_width_m: f64 },
}

/// A zebra crossing: a rectangle `[min_x, min_y, max_x, max_y]` in metres with stripes
/// parallel to the road it crosses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crosswalk {
    pub rect_m: [f64; 4],
    /// Stripes run along y (a crossing of a road along x) when true.
    pub stripes_along_y: bool,
}

/// A calibrated synthetic camera.
#[derive(Debug, Clone)]
pub struct SynthCamera {
    pub id: String,
    pub model: CameraModel,
    /// The Rodrigues vector and translation of `camera_from_world` (the camera file's).
    pub rvec: [f64; 3],
    pub tvec_m: [f64; 3],
}

impl SynthCamera {
    /// A camera at `centre_m` looking at `target_m` (both in the world frame), with the
    /// synthetic lens (f = 560 px, barrel distortion k1 = −0.08, k2 = 0.02).
    pub fn look_at(id: &str, centre_m: [f64; 3], target_m: [f64; 3]) -> Result<SynthCamera> {
        let c = Vector3::from(centre_m);
        let forward = (Vector3::from(target_m) - c).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
        let rotation = Rotation3::from_matrix_unchecked(r);
        let rvec: [f64; 3] = rotation.scaled_axis().into();
        let tvec_m: [f64; 3] = (-(r * c)).into();
        let [w, h] = FRAME_SIZE_PX;
        let intrinsics = Intrinsics::new(560.0, 560.0, f64::from(w) / 2.0, f64::from(h) / 2.0);
        let distortion = Distortion {
            k1: -0.08,
            k2: 0.02,
            k3: 0.0,
            p1: 0.0,
            p2: 0.0,
        };
        let model = CameraModel::from_rodrigues(intrinsics, distortion, rvec, tvec_m).map_err(
            |source| SynthError::Geometry {
                camera: id.to_owned(),
                source,
            },
        )?;
        Ok(SynthCamera {
            id: id.to_owned(),
            model,
            rvec,
            tvec_m,
        })
    }
}

/// A site zone written into the site file (polygon in metres).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneZone {
    pub name: String,
    pub kind: &'static str,
    pub approach: Option<&'static str>,
    pub polygon_m: Vec<[f64; 2]>,
}

/// A complete scene.
#[derive(Debug, Clone)]
pub struct Scene {
    pub name: String,
    /// The site id written into the camera and site files.
    pub site: String,
    pub seed: u64,
    pub fps: f64,
    pub duration_s: f64,
    pub roads: Vec<Road>,
    pub crosswalks: Vec<Crosswalk>,
    pub zones: Vec<SceneZone>,
    pub cameras: Vec<SynthCamera>,
    /// The reference camera's index in `cameras`.
    pub reference_camera: usize,
    pub actors: Vec<Actor>,
}

impl Scene {
    /// Number of frames each camera records.
    pub fn frame_count(&self) -> u64 {
        (self.duration_s * self.fps).round() as u64
    }

    /// Time of frame `index`, seconds.
    pub fn frame_time_s(&self, index: u64) -> f64 {
        index as f64 / self.fps
    }
}

/// Distinct saturated colours (BGR), shuffled by the seed.
fn palette(rng: &mut StdRng, n: usize) -> Vec<[u8; 3]> {
    let base: [[u8; 3]; 12] = [
        [40, 40, 200],
        [200, 60, 30],
        [40, 170, 40],
        [30, 200, 220],
        [190, 40, 170],
        [220, 180, 40],
        [60, 110, 230],
        [140, 30, 90],
        [30, 120, 160],
        [170, 200, 60],
        [90, 30, 200],
        [220, 120, 160],
    ];
    let offset = rng.random_range(0..base.len());
    (0..n)
        .map(|i| {
            let c = base[(offset + i * 5) % base.len()];
            let jitter = |v: u8, r: &mut StdRng| {
                (i32::from(v) + r.random_range(-15..=15)).clamp(0, 255) as u8
            };
            [jitter(c[0], rng), jitter(c[1], rng), jitter(c[2], rng)]
        })
        .collect()
}

fn actor(id: u64, class: RoadUserClass, colour_bgr: [u8; 3], path: GroundPath) -> Actor {
    Actor {
        id,
        class,
        body: Body::of(class),
        colour_bgr,
        path,
    }
}

/// Builds a scene by name. `seed` varies the ground texture and the colours; the
/// choreography (who is where when, the occlusions) is fixed per scene. `seconds`
/// overrides the scene's duration.
pub fn scene(name: &str, seed: u64, seconds: Option<f64>) -> Result<Scene> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut scene = match name {
        "crossing" => crossing(&mut rng)?,
        "intersection" => intersection(&mut rng)?,
        "plaza" => plaza(&mut rng)?,
        _ => {
            return Err(SynthError::UnknownScene {
                name: name.to_owned(),
                known: SCENES.join(", "),
            });
        }
    };
    scene.seed = seed;
    if let Some(s) = seconds {
        if !(s.is_finite() && (1.0..=600.0).contains(&s)) {
            return Err(SynthError::InvalidParameter {
                name: "seconds".into(),
                problem: format!("must be between 1 and 600, got {s}"),
            });
        }
        scene.duration_s = s;
    }
    Ok(scene)
}

/// Pedestrians crossing a two-lane road along x on a zebra crossing at x ∈ [−2, 2]
/// while vehicles pass. Three cameras: `south` (reference), `east`, `north`. A bus
/// (heavy vehicle, 3.2 m tall) on the near lane hides pedestrian 2 from the `south`
/// camera for about 1.5 s around t = 6.7 s; the `east` and `north` cameras keep seeing it.
fn crossing(rng: &mut StdRng) -> Result<Scene> {
    use RoadUserClass::*;
    let colours = palette(rng, 8);
    let actors = vec![
        actor(
            1,
            Pedestrian,
            colours[0],
            GroundPath::line([-0.8, -6.0], [-0.8, 6.5], 1.3, 1.0),
        ),
        actor(
            2,
            Pedestrian,
            colours[1],
            GroundPath::line([1.0, 6.5], [1.0, -6.5], 1.2, 3.8),
        ),
        actor(
            3,
            HeavyVehicle,
            colours[2],
            GroundPath::line([-40.0, -1.75], [40.0, -1.75], 6.0, 0.0),
        ),
        actor(
            4,
            Vehicle,
            colours[3],
            GroundPath::line([40.0, 1.75], [-40.0, 1.75], 9.0, 0.0),
        ),
        actor(
            5,
            Pedestrian,
            colours[4],
            GroundPath::line([-12.0, 5.0], [12.0, 5.0], 1.4, 1.5),
        ),
        actor(
            6,
            Cyclist,
            colours[5],
            GroundPath::line([15.0, -4.6], [-15.0, -4.6], 4.0, 6.0),
        ),
        actor(
            7,
            Vehicle,
            colours[6],
            GroundPath::line([-40.0, -1.75], [40.0, -1.75], 8.0, 9.0),
        ),
    ];
    let zones = vec![
        SceneZone {
            name: "west leg".into(),
            kind: "approach",
            approach: Some("W"),
            polygon_m: vec![[-30.0, -3.5], [-2.0, -3.5], [-2.0, 3.5], [-30.0, 3.5]],
        },
        SceneZone {
            name: "east leg".into(),
            kind: "approach",
            approach: Some("E"),
            polygon_m: vec![[2.0, -3.5], [30.0, -3.5], [30.0, 3.5], [2.0, 3.5]],
        },
        SceneZone {
            name: "zebra".into(),
            kind: "crosswalk",
            approach: None,
            polygon_m: vec![[-2.0, -3.5], [2.0, -3.5], [2.0, 3.5], [-2.0, 3.5]],
        },
    ];
    Ok(Scene {
        name: "crossing".into(),
        site: "synth-crossing".into(),
        seed: 0,
        fps: 10.0,
        duration_s: 14.0,
        roads: vec![Road::AlongX { half_width_m: 3.5 }],
        crosswalks: vec![Crosswalk {
            rect_m: [-2.0, -3.5, 2.0, 3.5],
            stripes_along_y: true,
        }],
        zones,
        cameras: vec![
            SynthCamera::look_at("south", [-3.0, -18.0, 6.0], [0.0, 1.0, 0.0])?,
            SynthCamera::look_at("east", [20.0, 4.0, 7.0], [0.0, 0.5, 0.0])?,
            SynthCamera::look_at("north", [4.0, 18.0, 6.5], [0.0, 0.0, 0.0])?,
        ],
        reference_camera: 0,
        actors,
    })
}

/// A four-way intersection of two roads (along x and y, 3.5 m each side), crossings on
/// every leg, four corner cameras: left- and right-turning vehicles, a bus going
/// straight, cyclists and pedestrians.
fn intersection(rng: &mut StdRng) -> Result<Scene> {
    use RoadUserClass::*;
    use std::f64::consts::FRAC_PI_2;
    let colours = palette(rng, 10);
    let actors = vec![
        // Northbound (x = +1.75) turning right into eastbound (y = −1.75).
        actor(
            1,
            Vehicle,
            colours[0],
            GroundPath::turn(
                [1.75, -35.0],
                [1.75, -7.0],
                [7.0, -7.0],
                -FRAC_PI_2,
                25.0,
                7.0,
                0.5,
            ),
        ),
        // Southbound (x = −1.75) turning left into eastbound (y = −1.75).
        actor(
            2,
            Vehicle,
            colours[1],
            GroundPath::turn(
                [-1.75, 35.0],
                [-1.75, 3.0],
                [3.0, 3.0],
                FRAC_PI_2,
                25.0,
                6.0,
                2.0,
            ),
        ),
        // A bus westbound straight through.
        actor(
            3,
            HeavyVehicle,
            colours[2],
            GroundPath::line([40.0, 1.75], [-40.0, 1.75], 6.5, 0.0),
        ),
        // Eastbound turning left into northbound.
        actor(
            4,
            Vehicle,
            colours[3],
            GroundPath::turn(
                [-35.0, -1.75],
                [-3.0, -1.75],
                [-3.0, 3.0],
                FRAC_PI_2,
                25.0,
                6.5,
                6.0,
            ),
        ),
        actor(
            5,
            Cyclist,
            colours[4],
            GroundPath::line([-30.0, -2.9], [30.0, -2.9], 4.5, 3.0),
        ),
        actor(
            6,
            Cyclist,
            colours[5],
            GroundPath::line([2.9, 30.0], [2.9, -30.0], 4.0, 5.0),
        ),
        actor(
            7,
            Pedestrian,
            colours[6],
            GroundPath::line([-5.5, -8.0], [-5.5, 8.0], 1.3, 1.0),
        ),
        actor(
            8,
            Pedestrian,
            colours[7],
            GroundPath::line([8.0, 5.5], [-8.0, 5.5], 1.2, 2.0),
        ),
        actor(
            9,
            Pedestrian,
            colours[8],
            GroundPath::line([5.5, 8.0], [5.5, -8.0], 1.4, 6.0),
        ),
        actor(
            10,
            Pedestrian,
            colours[9],
            GroundPath::line([-8.0, -5.5], [8.0, -5.5], 1.3, 8.0),
        ),
    ];
    let leg = |name: &str, approach: &'static str, polygon_m: Vec<[f64; 2]>| SceneZone {
        name: name.into(),
        kind: "approach",
        approach: Some(approach),
        polygon_m,
    };
    let zones = vec![
        leg(
            "north leg",
            "N",
            vec![[-3.5, 7.0], [3.5, 7.0], [3.5, 30.0], [-3.5, 30.0]],
        ),
        leg(
            "south leg",
            "S",
            vec![[-3.5, -30.0], [3.5, -30.0], [3.5, -7.0], [-3.5, -7.0]],
        ),
        leg(
            "east leg",
            "E",
            vec![[7.0, -3.5], [30.0, -3.5], [30.0, 3.5], [7.0, 3.5]],
        ),
        leg(
            "west leg",
            "W",
            vec![[-30.0, -3.5], [-7.0, -3.5], [-7.0, 3.5], [-30.0, 3.5]],
        ),
    ];
    let crosswalks = vec![
        Crosswalk {
            rect_m: [-3.5, 4.0, 3.5, 7.0],
            stripes_along_y: false,
        },
        Crosswalk {
            rect_m: [-3.5, -7.0, 3.5, -4.0],
            stripes_along_y: false,
        },
        Crosswalk {
            rect_m: [4.0, -3.5, 7.0, 3.5],
            stripes_along_y: true,
        },
        Crosswalk {
            rect_m: [-7.0, -3.5, -4.0, 3.5],
            stripes_along_y: true,
        },
    ];
    Ok(Scene {
        name: "intersection".into(),
        site: "synth-intersection".into(),
        seed: 0,
        fps: 10.0,
        duration_s: 16.0,
        roads: vec![
            Road::AlongX { half_width_m: 3.5 },
            Road::AlongY { half_width_m: 3.5 },
        ],
        crosswalks,
        zones,
        cameras: vec![
            SynthCamera::look_at("sw", [-16.0, -16.0, 8.0], [0.0, 0.0, 0.0])?,
            SynthCamera::look_at("se", [16.0, -16.0, 8.0], [0.0, 0.0, 0.0])?,
            SynthCamera::look_at("ne", [16.0, 16.0, 8.0], [0.0, 0.0, 0.0])?,
            SynthCamera::look_at("nw", [-16.0, 16.0, 8.0], [0.0, 0.0, 0.0])?,
        ],
        reference_camera: 0,
        actors,
    })
}

/// Pedestrians only, on a paved square of 20 × 14 m seen by four cameras 7.5–9 m up on
/// its sides (PETS 2009 and Wildtrack are such scenes): fourteen people on straight and
/// turning paths that cross near the centre, and two pairs walking side by side 0.6 m
/// apart (merged neighbours in the farther views). People are 1.6–1.9 m tall, by the seed.
/// With person crops ([`crate::PersonCrops`]) the people are real people's images, which a
/// detector trained on photographs detects.
fn plaza(rng: &mut StdRng) -> Result<Scene> {
    use RoadUserClass::Pedestrian;
    let colours = palette(rng, 14);
    let paths = [
        GroundPath::line([-9.0, -6.0], [9.0, 6.0], 1.3, 0.5),
        GroundPath::line([9.0, -6.0], [-9.0, 6.0], 1.2, 1.0),
        GroundPath::line([-10.0, 0.0], [10.0, 0.0], 1.4, 2.0),
        GroundPath::line([10.0, 1.0], [-10.0, 1.0], 1.1, 0.0),
        GroundPath::line([-8.0, -7.0], [-8.0, 7.0], 1.2, 3.0),
        GroundPath::line([-7.4, -7.0], [-7.4, 7.0], 1.2, 3.0),
        GroundPath::line([0.0, -7.0], [0.0, 7.0], 1.3, 4.0),
        GroundPath::line([6.0, 7.0], [6.0, -7.0], 1.0, 1.5),
        GroundPath::line([-10.0, 4.0], [10.0, -4.0], 1.3, 6.0),
        GroundPath::line([3.0, -7.0], [-3.0, 7.0], 1.25, 8.0),
        GroundPath::new(vec![[-9.0, 5.0], [0.0, 5.0], [0.0, -6.0]], 1.2, 5.0),
        GroundPath::line([9.0, -3.0], [-9.0, -3.0], 1.5, 9.0),
        GroundPath::line([10.0, 5.0], [-10.0, 5.0], 1.1, 7.0),
        GroundPath::line([10.0, 5.6], [-10.0, 5.6], 1.1, 7.0),
    ];
    let actors = paths
        .into_iter()
        .zip(colours)
        .enumerate()
        .map(|(i, (path, colour))| {
            let mut a = actor(i as u64 + 1, Pedestrian, colour, path);
            a.body.height_m = rng.random_range(1.6..1.9);
            a
        })
        .collect();
    Ok(Scene {
        name: "plaza".into(),
        site: "synth-plaza".into(),
        seed: 0,
        fps: 10.0,
        duration_s: 20.0,
        roads: Vec::new(),
        crosswalks: Vec::new(),
        zones: Vec::new(),
        cameras: vec![
            SynthCamera::look_at("south", [0.0, -20.0, 8.0], [0.0, 0.0, 0.0])?,
            SynthCamera::look_at("east", [22.0, -2.0, 9.0], [0.0, 0.0, 0.0])?,
            SynthCamera::look_at("north", [-3.0, 19.0, 7.5], [0.0, 1.0, 0.0])?,
            SynthCamera::look_at("west", [-21.0, 4.0, 8.5], [0.0, 0.0, 0.0])?,
        ],
        reference_camera: 0,
        actors,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_continuous_and_turns_turn() {
        let quarter = std::f64::consts::FRAC_PI_2;
        let p = GroundPath::turn(
            [1.75, -20.0],
            [1.75, -7.0],
            [7.0, -7.0],
            -quarter,
            10.0,
            5.0,
            0.0,
        );
        let a = p.pose(0.0).unwrap();
        assert!((a.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let end = p.pose(p.length_m() / 5.0 - 1e-6).unwrap();
        assert!(
            end.heading_rad.abs() < 1e-3,
            "ends heading east, got {}",
            end.heading_rad
        );
        assert!(p.pose(-0.1).is_none() && p.pose(p.length_m() / 5.0 + 0.1).is_none());
    }

    #[test]
    fn look_at_puts_the_target_at_the_principal_point() {
        let c = SynthCamera::look_at("c", [-3.0, -18.0, 6.0], [0.0, 1.0, 0.0]).unwrap();
        let p = c.model.project([0.0, 1.0, 0.0]).unwrap();
        assert!(
            (p[0] - 320.0).abs() < 1e-6 && (p[1] - 240.0).abs() < 1e-6,
            "{p:?}"
        );
        // Up in the world is up in the image.
        let q = c.model.project([0.0, 1.0, 2.0]).unwrap();
        assert!(q[1] < p[1]);
    }

    #[test]
    fn unknown_scene_is_refused_by_name() {
        let e = scene("roundabout", 1, None).unwrap_err().to_string();
        assert!(e.contains("roundabout") && e.contains("crossing"), "{e}");
    }
}
