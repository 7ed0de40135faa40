//! PETS 2009 S2.L1 View 001 (vtest.avi): the Tsai calibration against the shared ground
//! truth.

use std::collections::HashMap;

use crosswatch_geometry::{CameraFile, GroundMapper, TsaiModel, bottom_centre_px};

use crate::common::{distance2, median, read, shared_data, workspace_file};

/// frames per second of PETS 2009 (MOT15 seqinfo.ini).
const FPS: f64 = 7.0;

fn view001() -> TsaiModel {
    TsaiModel::from_xml_file(shared_data("pets2009/View_001.xml")).expect("View_001.xml")
}

/// `gt.txt` rows: (frame, id, bottom-centre pixel).
fn gt_boxes() -> Vec<(u32, u32, [f64; 2])> {
    let path = shared_data("pets2009/gt.txt");
    read(&path)
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            assert!(f.len() >= 6, "{}: bad line {line:?}", path.display());
            let n = |i: usize| -> f64 {
                f[i].trim()
                    .parse()
                    .unwrap_or_else(|_| panic!("bad number in {line:?}"))
            };
            (
                n(0) as u32,
                n(1) as u32,
                bottom_centre_px(n(2), n(3), n(4), n(5)),
            )
        })
        .collect()
}

#[test]
fn tsai_file_reads_in_metres() {
    let camera = view001();
    assert_eq!((camera.width_px, camera.height_px), (768, 576));
    assert!((camera.focal_m - 5.5549183034e-3).abs() < 1e-15);
    assert!((camera.translation_camera_from_world_m()[2] - 35.469298547).abs() < 1e-9);
    let centre = camera.centre_in_world();
    println!(
        "View 001 centre: ({:.3}, {:.3}, {:.3}) m",
        centre[0], centre[1], centre[2]
    );
    // An elevated camera over the junction.
    assert!(
        centre[2] > 5.0 && centre[2] < 50.0,
        "camera height {} m",
        centre[2]
    );
}

#[test]
fn pixel_to_ground_to_pixel_round_trips() {
    let camera = view001();
    let mut worst_px: f64 = 0.0;
    let mut worst_m: f64 = 0.0;
    let mut checked = 0;
    for v in (0..=576).step_by(8) {
        for u in (0..=768).step_by(8) {
            let pixel = [u as f64, v as f64];
            let ground = match camera.pixel_to_ground(pixel) {
                Ok(g) => g,
                Err(e) => panic!("pixel {pixel:?} of View 001 should see the ground: {e}"),
            };
            let back = camera.ground_to_pixel(ground).expect("ground to pixel");
            worst_px = worst_px.max(distance2(back, pixel));
            let again = camera.pixel_to_ground(back).expect("pixel to ground");
            worst_m = worst_m.max(distance2(again, ground));
            checked += 1;
        }
    }
    println!("PETS round trip over {checked} pixels: max {worst_px:.3e} px, {worst_m:.3e} m");
    assert!(
        worst_px < 1e-6,
        "max pixel round-trip error {worst_px:e} px"
    );
    assert!(worst_m < 1e-6, "max ground round-trip error {worst_m:e} m");
}

/// Our Tsai mapping of the GT boxes' bottom centres reproduces `s2l1_world_gt.csv`.
/// The CSV has 4 decimals (0.1 mm): rounding alone leaves up to √2·5e-5 = 7.1e-5 m, and the
/// measured maximum is 7.0e-5 m, so the mapping is exact up to the CSV's rounding; the
/// assertion allows 1e-4 m.
#[test]
fn ground_truth_world_csv_is_reproduced() {
    let camera = view001();
    let csv_path = shared_data("pets2009/s2l1_world_gt.csv");
    let text = read(&csv_path);
    let mut lines = text.lines();
    assert_eq!(
        lines.next().map(str::trim),
        Some("track_id,class,t,x,y"),
        "{} header",
        csv_path.display()
    );
    let mut expected: HashMap<(u32, u32), [f64; 2]> = HashMap::new();
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 5, "{}: bad line {line:?}", csv_path.display());
        let n = |i: usize| -> f64 {
            f[i].trim()
                .parse()
                .unwrap_or_else(|_| panic!("bad number in {line:?}"))
        };
        let frame = (n(2) * FPS).round() as u32 + 1;
        assert!(
            (f64::from(frame - 1) / FPS - n(2)).abs() < 1e-5,
            "t of {line:?} is not on a frame"
        );
        expected.insert((frame, n(0) as u32), [n(3), n(4)]);
    }
    let boxes = gt_boxes();
    assert_eq!(boxes.len(), 4650, "gt.txt boxes");
    let mut worst_m: f64 = 0.0;
    let mut errors = Vec::new();
    let mut matched = 0;
    for (frame, id, pixel) in &boxes {
        let Some(reference) = expected.get(&(*frame, *id)) else {
            continue;
        };
        let ground = camera
            .pixel_to_ground(*pixel)
            .expect("GT bottom centre maps to the ground");
        let error_m = distance2(ground, *reference);
        worst_m = worst_m.max(error_m);
        errors.push(error_m);
        matched += 1;
    }
    let median_m = median(&mut errors);
    println!(
        "PETS GT CSV: {matched} of {} rows matched, max error {worst_m:.3e} m, median {median_m:.3e} m",
        expected.len()
    );
    assert_eq!(matched, expected.len(), "every CSV row has its gt.txt box");
    assert!(worst_m < 1e-4, "max reproduction error {worst_m} m");
}

/// Ground-truth pedestrians walk at plausible speeds: the median speed between consecutive
/// frames (7 fps) is about 0.97 m/s (data README).
#[test]
fn ground_truth_pedestrians_walk_at_plausible_speeds() {
    let camera = view001();
    let mut tracks: HashMap<u32, Vec<(u32, [f64; 2])>> = HashMap::new();
    for (frame, id, pixel) in gt_boxes() {
        let ground = camera.pixel_to_ground(pixel).expect("ground");
        tracks.entry(id).or_default().push((frame, ground));
    }
    let mut speeds_mps = Vec::new();
    for track in tracks.values_mut() {
        track.sort_by_key(|(frame, _)| *frame);
        for pair in track.windows(2) {
            if pair[1].0 == pair[0].0 + 1 {
                speeds_mps.push(distance2(pair[1].1, pair[0].1) * FPS);
            }
        }
    }
    let steps = speeds_mps.len();
    let median_mps = median(&mut speeds_mps);
    println!(
        "PETS GT: {} tracks, {steps} steps, median step speed {median_mps:.3} m/s",
        tracks.len()
    );
    assert_eq!(tracks.len(), 19);
    assert!(
        (median_mps - 0.97).abs() < 0.03,
        "median step speed {median_mps} m/s"
    );
}

#[test]
fn example_camera_file_loads_the_tsai_model() {
    let file =
        CameraFile::load(workspace_file("examples/pets2009/view001.toml")).expect("view001.toml");
    assert_eq!(file.id, "view001");
    assert_eq!((file.width_px, file.height_px), (768, 576));
    assert_eq!(file.fps_override, Some(7.0));
    assert_eq!(file.mapper, GroundMapper::Tsai(view001()));
    let tsai = file.tsai_path.as_ref().expect("tsai path");
    assert!(
        tsai.ends_with("shared/data/pets2009/View_001.xml"),
        "{}",
        tsai.display()
    );
    let ground = file
        .mapper
        .box_to_ground(499.20, 157.69, 31.03, 75.17)
        .expect("box");
    // gt.txt frame 1, id 9 → s2l1_world_gt.csv (−4.2125, −7.4321).
    assert!(distance2(ground, [-4.2125, -7.4321]) < 1e-3, "{ground:?}");
    let pixel = file.mapper.ground_to_pixel(ground).expect("back");
    assert!(distance2(pixel, [499.20 + 31.03 / 2.0, 157.69 + 75.17]) < 1e-6);
}

/// Tsai's image → ground mapping written out from the PETS convention (Tsai 1987), in the
/// file's millimetres: the reference the camera model is compared with. `None` above the
/// horizon and where the radial model folds (κ1 < 0 and 1 + 3κ1·r² ≤ 0: the pixel's
/// ideal radius no longer grows with its distorted one, so no projection reaches it).
fn tsai_reference_pixel_to_ground(xml: &str, pixel_px: [f64; 2]) -> Option<[f64; 2]> {
    let attribute = |name: &str| -> f64 {
        let start = xml.find(&format!(" {name}=\"")).expect(name) + name.len() + 3;
        let end = start + xml[start..].find('"').expect("closing quote");
        xml[start..end].parse().expect("number")
    };
    let (dpx, dpy, f, kappa) = (
        attribute("dpx"),
        attribute("dpy"),
        attribute("focal"),
        attribute("kappa1"),
    );
    let (cx, cy, sx) = (attribute("cx"), attribute("cy"), attribute("sx"));
    let t = nalgebra::Vector3::new(attribute("tx"), attribute("ty"), attribute("tz"));
    let rotation =
        nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), attribute("rz"))
            * nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::y_axis(), attribute("ry"))
            * nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::x_axis(), attribute("rx"));
    let xd = dpx * (pixel_px[0] - cx) / sx;
    let yd = dpy * (pixel_px[1] - cy);
    if 1.0 + 3.0 * kappa * (xd * xd + yd * yd) <= 0.0 {
        return None;
    }
    let factor = 1.0 + kappa * (xd * xd + yd * yd);
    let direction = rotation.inverse() * nalgebra::Vector3::new(xd * factor, yd * factor, f);
    let centre = -(rotation.inverse() * t);
    let s = -centre[2] / direction[2];
    (s > 0.0).then(|| {
        let p = centre + direction * s;
        [p[0] / 1000.0, p[1] / 1000.0]
    })
}

/// Every PETS view's Tsai calibration, as the camera model fusion takes
/// (`TsaiModel::camera_model`), maps pixels to the ground as Tsai's own formulas do, and
/// ground points back to their pixels; each file loads as a full model of a site.
#[test]
fn every_pets_view_is_a_full_camera_model_that_maps_as_tsai() {
    for view in 1..=8 {
        let path = shared_data(&format!("pets2009/View_{view:03}.xml"));
        let xml = read(&path);
        let tsai = TsaiModel::from_xml_file(&path).expect("Tsai XML");
        let model = tsai.camera_model();
        let mapper = GroundMapper::Tsai(tsai.clone());
        assert_eq!(mapper.camera_model(), Some(model));
        let (w, h) = (f64::from(tsai.width_px), f64::from(tsai.height_px));
        let (mut compared, mut worst_m, mut worst_px) = (0, 0.0f64, 0.0f64);
        for i in 0..=24 {
            for j in 0..=18 {
                let pixel = [w * f64::from(i) / 24.0, h * f64::from(j) / 18.0];
                let Some(reference) = tsai_reference_pixel_to_ground(&xml, pixel) else {
                    assert!(
                        model.pixel_to_ground(pixel).is_err(),
                        "View {view} {pixel:?}"
                    );
                    continue;
                };
                // Points beyond 200 m are on the horizon: millimetres there are noise.
                if reference[0].hypot(reference[1]) > 200.0 {
                    continue;
                }
                let ground = model.pixel_to_ground(pixel).expect("maps");
                worst_m = worst_m.max(distance2(ground, reference));
                let back = model.ground_to_pixel(ground).expect("projects");
                worst_px = worst_px.max(distance2(back, pixel));
                compared += 1;
            }
        }
        println!(
            "View_{view:03}: {compared} pixels, ground max {worst_m:.2e} m, round trip max {worst_px:.2e} px"
        );
        assert!(
            compared > 100,
            "View {view}: {compared} pixels see the ground"
        );
        assert!(worst_m < 1e-6, "View {view}: {worst_m} m");
        assert!(worst_px < 1e-6, "View {view}: {worst_px} px");
    }
}
