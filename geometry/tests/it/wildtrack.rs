//! Wildtrack: project every annotated ground position into each camera and compare with the
//! bottom centre of that person's box.

use crosswatch_geometry::{
    CameraModel, WILDTRACK_CAMERAS, WildtrackIntrinsics, bottom_centre_px, epipolar_line,
    fundamental_matrix, load_wildtrack_cameras, point_line_distance_px, triangulate_dlt,
    wildtrack_position_to_ground,
};
use serde_json::Value;

use crate::common::{distance2, median, read, shared_data};

/// One annotated person: ground position (m) and per-view box bottom centre (px).
struct Annotation {
    ground_m: [f64; 2],
    bottoms_px: [Option<[f64; 2]>; 7],
}

fn annotations() -> Vec<Annotation> {
    let dir = shared_data("wildtrack/annotations_positions");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 400, "annotation files in {}", dir.display());
    let mut out = Vec::new();
    for path in files {
        let json: Value = serde_json::from_str(&read(&path))
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for person in json
            .as_array()
            .unwrap_or_else(|| panic!("{}: not an array", path.display()))
        {
            let position = person["positionID"]
                .as_u64()
                .unwrap_or_else(|| panic!("{}: positionID", path.display()));
            let mut bottoms_px = [None; 7];
            for view in person["views"].as_array().expect("views") {
                let n = |k: &str| {
                    view[k]
                        .as_f64()
                        .unwrap_or_else(|| panic!("{}: {k}", path.display()))
                };
                let index = n("viewNum") as usize;
                let (xmin, ymin, xmax, ymax) = (n("xmin"), n("ymin"), n("xmax"), n("ymax"));
                if xmin < 0.0 || xmax < 0.0 || ymax < 0.0 {
                    continue; // not visible in this view
                }
                bottoms_px[index] = Some(bottom_centre_px(xmin, ymin, xmax - xmin, ymax - ymin));
            }
            out.push(Annotation {
                ground_m: wildtrack_position_to_ground(position),
                bottoms_px,
            });
        }
    }
    out
}

fn medians_px(
    cameras: &[(String, CameraModel)],
    annotations: &[Annotation],
) -> Vec<(String, f64, usize)> {
    cameras
        .iter()
        .enumerate()
        .map(|(view, (name, camera))| {
            let mut errors: Vec<f64> = annotations
                .iter()
                .filter_map(|a| {
                    let bottom = a.bottoms_px[view]?;
                    let projected = camera.project([a.ground_m[0], a.ground_m[1], 0.0])?;
                    Some(distance2(projected, bottom))
                })
                .collect();
            let n = errors.len();
            (name.clone(), median(&mut errors), n)
        })
        .collect()
}

/// The annotations are on the undistorted images, so `intrinsic_zero` is the calibration to
/// use with them; `intrinsic_original` (lens distortion of the raw video) is printed for
/// comparison.
#[test]
fn annotated_ground_positions_project_onto_the_box_bottoms() {
    let calibrations = shared_data("wildtrack/calibrations");
    let annotations = annotations();
    let zero =
        load_wildtrack_cameras(&calibrations, WildtrackIntrinsics::Zero).expect("intrinsic_zero");
    let original = load_wildtrack_cameras(&calibrations, WildtrackIntrinsics::Original)
        .expect("intrinsic_original");
    let zero_medians = medians_px(&zero, &annotations);
    let original_medians = medians_px(&original, &annotations);
    println!("Wildtrack median |project(ground) − box bottom centre| per camera:");
    for ((name, z, n), (_, o, _)) in zero_medians.iter().zip(&original_medians) {
        println!(
            "  {name:7} {n:5} boxes: intrinsic_zero {z:6.2} px, intrinsic_original {o:6.2} px"
        );
    }
    for (name, median_px, n) in &zero_medians {
        assert!(*n > 500, "{name}: only {n} boxes");
        assert!(*median_px < 20.0, "{name}: median {median_px} px");
    }
    assert_eq!(zero.len(), WILDTRACK_CAMERAS.len());
}

/// Real multiview geometry: for every pair of views, the box bottom centres of one person
/// lie near each other's epipolar lines, and triangulate near the annotated ground position
/// and near z = 0. CVLab1 and CVLab4 share a mast (centres 9 cm apart): with no baseline
/// their pair cannot triangulate and is only checked for the epipolar constraint.
#[test]
fn box_bottoms_across_views_satisfy_the_epipolar_geometry() {
    let calibrations = shared_data("wildtrack/calibrations");
    let annotations = annotations();
    let cameras =
        load_wildtrack_cameras(&calibrations, WildtrackIntrinsics::Zero).expect("intrinsic_zero");
    let mut all_epipolar_px = Vec::new();
    let mut pairs_checked = 0;
    for i in 0..cameras.len() {
        for j in (i + 1)..cameras.len() {
            let ((first_name, first), (second_name, second)) = (&cameras[i], &cameras[j]);
            let f = fundamental_matrix(first, second);
            let (mut epipolar_px, mut ground_m, mut height_m) =
                (Vec::new(), Vec::new(), Vec::new());
            for a in &annotations {
                let (Some(p1), Some(p2)) = (a.bottoms_px[i], a.bottoms_px[j]) else {
                    continue;
                };
                let line = epipolar_line(&f, p1).expect("epipolar line");
                epipolar_px.push(point_line_distance_px(line, p2));
                let point = triangulate_dlt(first, p1, second, p2).expect("triangulate");
                ground_m.push(distance2([point[0], point[1]], a.ground_m));
                height_m.push(point[2].abs());
            }
            let n = epipolar_px.len();
            assert!(n > 300, "{first_name}–{second_name}: only {n} pairs");
            all_epipolar_px.extend_from_slice(&epipolar_px);
            let baseline_m =
                crate::common::distance3(first.centre_in_world(), second.centre_in_world());
            let (epi, ground, height) = (
                median(&mut epipolar_px),
                median(&mut ground_m),
                median(&mut height_m),
            );
            println!(
                "  {first_name:7}–{second_name:7} baseline {baseline_m:5.2} m, {n:5} pairs: epipolar {epi:5.2} px, \
                 triangulated ground error {ground:.3} m, |z| {height:.3} m"
            );
            if baseline_m > 1.0 {
                assert!(
                    ground < 0.3,
                    "{first_name}–{second_name}: median ground error {ground} m"
                );
                assert!(
                    height < 0.1,
                    "{first_name}–{second_name}: median |z| {height} m"
                );
                pairs_checked += 1;
            }
        }
    }
    let median_epipolar_px = median(&mut all_epipolar_px);
    println!("Wildtrack: median epipolar distance over all pairs {median_epipolar_px:.2} px");
    assert_eq!(
        pairs_checked, 20,
        "all pairs but CVLab1–CVLab4 have a baseline"
    );
    assert!(
        median_epipolar_px < 10.0,
        "median epipolar distance {median_epipolar_px} px"
    );
}
