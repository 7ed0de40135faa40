//! Writing a scene: one MJPG video, one camera file and one MOTChallenge ground-truth
//! file per camera, the site file and the world trajectories.
//!
//! ```text
//! OUT/site.toml            cameras (video, calibration, time offset), reference camera, zones
//! OUT/cameras/ID.toml      the camera file (`[pinhole]` with distortion; geometry's format)
//! OUT/ID.avi               640×480 MJPG
//! OUT/gt/ID/gt.txt         MOT16 ground truth: frame,id,left,top,width,height,1,class,visibility
//! OUT/world.csv            track_id,class,t,x,y (the trajectory-import format)
//! ```
//!
//! Ground truth per camera: the projected box of every road user whose visible share
//! (pixels not hidden by nearer road users, over its pixels drawn alone, both clipped to
//! the frame) is above zero; the box is clipped to the frame. `class` is the MOT16 code
//! (1 pedestrian, 2 person on vehicle, 3 car, 6 heavy vehicle... see [`mot_class`]).
//! World ground truth: a road user's footprint centre at every frame time at which some
//! camera sees part of it.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crosswatch_schema::RoadUserClass;
use opencv::core::Size;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;

use crate::crops::PersonCrops;
use crate::error::opencv_error;
use crate::error::{Result, SynthError};
use crate::render::{self, GroundTexture, Projected};
use crate::scene::{FRAME_SIZE_PX, Scene};

/// What [`write_scene`] wrote.
#[derive(Debug, Clone)]
pub struct SceneFiles {
    pub site_file: PathBuf,
    pub world_csv: PathBuf,
    /// Per camera: id, video, camera file, ground truth.
    pub cameras: Vec<CameraFiles>,
    pub frames_per_camera: u64,
    /// Rows of `world.csv`.
    pub world_rows: u64,
}

/// One camera's files.
#[derive(Debug, Clone)]
pub struct CameraFiles {
    pub id: String,
    pub video: PathBuf,
    pub camera_file: PathBuf,
    pub gt: PathBuf,
    /// Ground-truth boxes written.
    pub gt_boxes: u64,
}

/// The MOT16 class code of a road-user class (1 pedestrian, 2 person on vehicle —
/// a cyclist, 3 car, 6 heavy vehicle... MOT16 has "non-motorized vehicle" 4 too).
pub fn mot_class(class: RoadUserClass) -> u32 {
    match class {
        RoadUserClass::Pedestrian => 1,
        RoadUserClass::Cyclist => 2,
        RoadUserClass::Vehicle => 3,
        RoadUserClass::HeavyVehicle => 6,
    }
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_owned(),
        source,
    }
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(io(path))
}

/// The camera file of camera `i` (TOML, `[pinhole]`).
pub fn camera_toml(scene: &Scene, i: usize) -> String {
    let c = &scene.cameras[i];
    let k = c.model.intrinsics();
    // Synthetic cameras have OpenCV lenses (scene.rs); an ideal lens otherwise.
    let d = c.model.distortion().copied().unwrap_or_default();
    let [w, h] = FRAME_SIZE_PX;
    format!(
        "# Synthetic camera of scene {:?} (crosswatch synth, seed {}).\n\
         id = {:?}\nsite = {:?}\nwidth_px = {w}\nheight_px = {h}\n\n\
         [pinhole]\nfx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}\n\
         k1 = {:?}\nk2 = {:?}\nk3 = {:?}\np1 = {:?}\np2 = {:?}\n\
         rvec = [{:?}, {:?}, {:?}]\ntvec_m = [{:?}, {:?}, {:?}]\n",
        scene.name,
        scene.seed,
        c.id,
        scene.site,
        k.fx_px,
        k.fy_px,
        k.cx_px,
        k.cy_px,
        d.k1,
        d.k2,
        d.k3,
        d.p1,
        d.p2,
        c.rvec[0],
        c.rvec[1],
        c.rvec[2],
        c.tvec_m[0],
        c.tvec_m[1],
        c.tvec_m[2],
    )
}

/// The site file: cameras (paths relative to the site file), reference camera, zones.
pub fn site_toml(scene: &Scene) -> String {
    let mut s = format!(
        "# Synthetic scene {:?} (crosswatch synth, seed {}).\nsite = {:?}\nreference_camera = {:?}\n",
        scene.name, scene.seed, scene.site, scene.cameras[scene.reference_camera].id
    );
    for c in &scene.cameras {
        let _ = write!(
            s,
            "\n[[cameras]]\nid = {:?}\nvideo = \"{}.avi\"\ncalibration = \"cameras/{}.toml\"\ntime_offset_s = 0.0\n# The scene is rendered through this calibration: it is exact to the pixel grid.\ncalibration_std_px = 1.0\n",
            c.id, c.id, c.id
        );
    }
    for z in &scene.zones {
        let _ = write!(s, "\n[[zones]]\nname = {:?}\nkind = {:?}\n", z.name, z.kind);
        if let Some(a) = z.approach {
            let _ = writeln!(s, "approach = {a:?}");
        }
        let pts: Vec<String> = z
            .polygon_m
            .iter()
            .map(|p| format!("[{:?}, {:?}]", p[0], p[1]))
            .collect();
        let _ = writeln!(s, "polygon = [{}]", pts.join(", "));
    }
    s
}

/// Renders and writes every file of `scene` into `out` (created if needed). With
/// `crops`, pedestrian `i` is a billboard of walking sequence `(i + seed) mod n` (see
/// [`render::project_billboard`]); without, a shaded cylinder.
/// `progress(done, total)` is called after each rendered frame of each camera.
pub fn write_scene(
    scene: &Scene,
    out: &Path,
    crops: Option<&PersonCrops>,
    mut progress: impl FnMut(u64, u64),
) -> Result<SceneFiles> {
    for dir in [out.to_path_buf(), out.join("cameras"), out.join("gt")] {
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    }
    let [w, h] = FRAME_SIZE_PX;
    let frames = scene.frame_count();
    let total = frames * scene.cameras.len() as u64;
    let texture = GroundTexture::new(scene);
    // seen[frame][actor]: some camera sees part of the actor.
    let mut seen = vec![vec![false; scene.actors.len()]; frames as usize];
    let mut cameras = Vec::new();
    let mut done = 0;
    for (ci, cam) in scene.cameras.iter().enumerate() {
        let video = out.join(format!("{}.avi", cam.id));
        let camera_file = out.join("cameras").join(format!("{}.toml", cam.id));
        write_text(&camera_file, &camera_toml(scene, ci))?;
        let gt_dir = out.join("gt").join(&cam.id);
        std::fs::create_dir_all(&gt_dir).map_err(io(&gt_dir))?;
        let gt = gt_dir.join("gt.txt");
        let cv = opencv_error(&video);
        let empty = render::background(&texture, &cam.model, w, h, &video)?;
        let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G').map_err(&cv)?;
        let name = video.to_str().ok_or_else(|| SynthError::InvalidParameter {
            name: "out".into(),
            problem: format!("{}: not valid UTF-8", video.display()),
        })?;
        let mut writer =
            VideoWriter::new(name, fourcc, scene.fps, Size::new(w as i32, h as i32), true)
                .map_err(&cv)?;
        if !writer.is_opened().map_err(&cv)? {
            return Err(SynthError::InvalidParameter {
                name: "out".into(),
                problem: format!(
                    "{}: OpenCV cannot write an MJPG video there",
                    video.display()
                ),
            });
        }
        let mut scratch = render::zero_mask(w, h, &video)?;
        let mut gt_text = String::new();
        let mut gt_boxes = 0;
        for f in 0..frames {
            let t_s = scene.frame_time_s(f);
            let mut items: Vec<Projected> = scene
                .actors
                .iter()
                .enumerate()
                .map(|(i, a)| {
                    let Some(pose) = a.path.pose(t_s) else {
                        return Ok(None);
                    };
                    match crops {
                        Some(crops) if a.class == RoadUserClass::Pedestrian => {
                            let n = crops.sequences.len();
                            let sequence = &crops.sequences[(i + scene.seed as usize) % n];
                            let ahead = [
                                pose.x_m + 0.3 * pose.heading_rad.cos(),
                                pose.y_m + 0.3 * pose.heading_rad.sin(),
                                0.0,
                            ];
                            let moves_right = match (
                                cam.model.project([pose.x_m, pose.y_m, 0.0]),
                                cam.model.project(ahead),
                            ) {
                                (Some(p), Some(q)) => q[0] >= p[0],
                                _ => sequence.walks_right,
                            };
                            let person = render::PersonImage {
                                crop: sequence.at(t_s - a.path.start_s, crops.source_fps),
                                height_m: a.body.height_m,
                                mirrored: moves_right != sequence.walks_right,
                            };
                            render::project_billboard(
                                &cam.model,
                                i,
                                &pose,
                                &person,
                                FRAME_SIZE_PX,
                                &video,
                            )
                        }
                        _ => Ok(render::project_actor(&cam.model, i, a, &pose)),
                    }
                })
                .filter_map(Result::transpose)
                .collect::<Result<Vec<Projected>>>()?
                .into_iter()
                .filter(|p| {
                    p.bounds_px[2] >= 0.0
                        && p.bounds_px[3] >= 0.0
                        && p.bounds_px[0] < f64::from(w)
                        && p.bounds_px[1] < f64::from(h)
                })
                .collect();
            let mut image = empty.try_clone().map_err(&cv)?;
            let mut labels = render::zero_mask(w, h, &video)?;
            render::draw(&mut items, &mut image, &mut labels, &video)?;
            let counts = render::label_counts(&labels, &video)?;
            for (i, item) in items.iter().enumerate() {
                let full = render::silhouette_px(item, &mut scratch, &video)?;
                let visible = counts[i + 1];
                if full == 0 || visible == 0 {
                    continue;
                }
                let [l, t, r, b] = item.bounds_px;
                let (l, t) = (l.max(0.0), t.max(0.0));
                let (r, b) = (r.min(f64::from(w)), b.min(f64::from(h)));
                if r - l < 1.0 || b - t < 1.0 {
                    continue;
                }
                let actor = &scene.actors[item.actor];
                seen[f as usize][item.actor] = true;
                let _ = writeln!(
                    gt_text,
                    "{},{},{:.2},{:.2},{:.2},{:.2},1,{},{:.4}",
                    f + 1,
                    actor.id,
                    l,
                    t,
                    r - l,
                    b - t,
                    mot_class(actor.class),
                    (visible as f64 / full as f64).min(1.0)
                );
                gt_boxes += 1;
            }
            writer.write(&image).map_err(&cv)?;
            done += 1;
            progress(done, total);
        }
        writer.release().map_err(&cv)?;
        write_text(&gt, &gt_text)?;
        cameras.push(CameraFiles {
            id: cam.id.clone(),
            video: video.clone(),
            camera_file,
            gt,
            gt_boxes,
        });
    }
    let world_csv = out.join("world.csv");
    let mut world = String::from("track_id,class,t,x,y\n");
    let mut world_rows = 0;
    for (i, a) in scene.actors.iter().enumerate() {
        for f in 0..frames {
            let t_s = scene.frame_time_s(f);
            if let (true, Some(p)) = (seen[f as usize][i], a.path.pose(t_s)) {
                let _ = writeln!(
                    world,
                    "{},{},{:?},{:.4},{:.4}",
                    a.id,
                    a.class.as_str(),
                    t_s,
                    p.x_m,
                    p.y_m
                );
                world_rows += 1;
            }
        }
    }
    write_text(&world_csv, &world)?;
    let site_file = out.join("site.toml");
    write_text(&site_file, &site_toml(scene))?;
    Ok(SceneFiles {
        site_file,
        world_csv,
        cameras,
        frames_per_camera: frames,
        world_rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::videoio::{CAP_ANY, VideoCapture};

    #[test]
    fn a_scene_is_written_decodable_deterministic_and_self_consistent() {
        let dir = tempfile::tempdir().unwrap();
        let scene = crate::scene("crossing", 3, Some(3.0)).unwrap();
        let files = write_scene(&scene, dir.path(), None, |_, _| {}).unwrap();
        assert_eq!(files.frames_per_camera, 30);
        for c in &files.cameras {
            let mut cap = VideoCapture::from_file(c.video.to_str().unwrap(), CAP_ANY).unwrap();
            let mut frame = Mat::default();
            let mut n = 0;
            while cap.read(&mut frame).unwrap() {
                assert_eq!((frame.cols(), frame.rows()), (640, 480));
                n += 1;
            }
            assert_eq!(n, 30, "{}", c.video.display());
            // The camera file reproduces the scene's camera.
            let loaded = crosswatch_geometry::CameraFile::load(&c.camera_file).unwrap();
            let crosswatch_geometry::GroundMapper::Camera(model) = &loaded.mapper else {
                panic!("a pinhole camera file");
            };
            let original = &scene.cameras.iter().find(|k| k.id == c.id).unwrap().model;
            for p in [[0.0, 0.0, 0.0], [3.0, -2.0, 1.5], [-6.0, 4.0, 0.0]] {
                let (a, b) = (model.project(p).unwrap(), original.project(p).unwrap());
                assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6);
            }
        }
        // Ground truth: boxes inside the frame, visibility in (0, 1].
        let gt = std::fs::read_to_string(&files.cameras[0].gt).unwrap();
        assert!(gt.lines().count() > 10);
        for line in gt.lines() {
            let f: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
            assert_eq!(f.len(), 9);
            assert!(
                f[2] >= 0.0
                    && f[3] >= 0.0
                    && f[2] + f[4] <= 640.0 + 1e-6
                    && f[3] + f[5] <= 480.0 + 1e-6,
                "{line}"
            );
            assert!(f[8] > 0.0 && f[8] <= 1.0, "{line}");
        }
        // The site file is accepted by both of its parsers.
        let cams = crosswatch_geometry::SiteCameras::load(&files.site_file).unwrap();
        assert_eq!(cams.cameras.len(), 3);
        assert_eq!(cams.cameras[cams.reference].id, "south");
        let text = std::fs::read_to_string(&files.site_file).unwrap();
        let geometry = crosswatch_geometry::SiteGeometry::from_toml(&text, "site.toml").unwrap();
        assert_eq!(geometry.zones.len(), 3);
        // Same seed, same ground truth and the same first frame; another seed, another texture.
        let again = tempfile::tempdir().unwrap();
        let files2 = write_scene(&scene, again.path(), None, |_, _| {}).unwrap();
        assert_eq!(gt, std::fs::read_to_string(&files2.cameras[0].gt).unwrap());
        assert_eq!(
            std::fs::read(&files.world_csv).unwrap(),
            std::fs::read(&files2.world_csv).unwrap()
        );
        let texture = |seed| {
            let s = crate::scene("crossing", seed, Some(1.0)).unwrap();
            let t = GroundTexture::new(&s);
            render::background(&t, &s.cameras[0].model, 640, 480, dir.path())
                .unwrap()
                .data_bytes()
                .unwrap()
                .to_vec()
        };
        assert_eq!(texture(3), texture(3));
        assert_ne!(texture(3), texture(4));
    }

    /// With person crops, the plaza's people are billboards of real people: upright boxes
    /// (taller than wide, as tall as 1.6–1.9 m people at their distance), the same for the
    /// same seed, other pixels than the solids'.
    #[test]
    fn plaza_people_are_real_people_s_crops() {
        let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
        let crops = crate::PersonCrops::cut(
            &data.join("video/vtest.avi"),
            &data.join("pets2009/gt.txt"),
            7.0,
            crate::CropOptions::default(),
        )
        .expect("the shared data folder beside the repository");
        let scene = crate::scene("plaza", 2, Some(2.0)).unwrap();
        let (a, b, solids) = (
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
        );
        let files = write_scene(&scene, a.path(), Some(&crops), |_, _| {}).unwrap();
        write_scene(&scene, b.path(), Some(&crops), |_, _| {}).unwrap();
        write_scene(&scene, solids.path(), None, |_, _| {}).unwrap();
        let gt = std::fs::read_to_string(&files.cameras[0].gt).unwrap();
        assert_eq!(
            gt,
            std::fs::read_to_string(b.path().join("gt/south/gt.txt")).unwrap()
        );
        let mut upright = 0;
        let mut boxes = 0;
        for line in gt.lines() {
            let f: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
            boxes += 1;
            if f[5] > 1.5 * f[4] && f[5] > 15.0 {
                upright += 1;
            }
        }
        assert!(
            boxes >= 30 && upright * 10 >= boxes * 9,
            "{upright} of {boxes} upright"
        );
        let first_frame = |dir: &std::path::Path| {
            let mut cap = opencv::videoio::VideoCapture::from_file(
                dir.join("south.avi").to_str().unwrap(),
                opencv::videoio::CAP_ANY,
            )
            .unwrap();
            let mut frame = Mat::default();
            assert!(cap.read(&mut frame).unwrap());
            frame.data_bytes().unwrap().to_vec()
        };
        assert_ne!(first_frame(a.path()), first_frame(solids.path()));
    }
}
