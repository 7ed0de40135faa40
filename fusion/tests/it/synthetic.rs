//! Synthetic scenes: known ground points seen by three distorted cameras.

use crosswatch_fusion::{
    FusionError, FusionParams, Observation, Template, best_ncc_along, cameras_seeing_ground,
    epipolar_search_segment, fuse_frame,
};
use crosswatch_schema::RoadUserClass;

use crate::common::{
    box_of, cuboid_box_of, distance, gray, point_targets, render_ground, stereo_pair, three_cameras,
};

/// Road users ≥ 2 m apart inside the area every camera sees.
const PEOPLE_M: [[f64; 2]; 6] = [
    [0.0, 0.0],
    [2.5, 1.0],
    [-3.0, 2.0],
    [1.0, -3.5],
    [-2.0, -2.5],
    [4.0, 4.0],
];

/// Observations of every person in every camera that sees it; track ids differ per camera
/// (`100·camera + person`) so that nothing can match on ids.
fn observe(people_m: &[[f64; 2]]) -> (Vec<Observation>, Vec<usize>) {
    let cameras = three_cameras();
    let mut observations = Vec::new();
    let mut owner = Vec::new();
    // Interleave the cameras' orders so that the input order says nothing either.
    for (c, camera) in cameras.iter().enumerate() {
        let mut order: Vec<usize> = (0..people_m.len()).collect();
        order.rotate_left(c * 2 % people_m.len().max(1));
        for p in order {
            if let Some(o) = box_of(camera, c, 100 * c as u64 + p as u64, people_m[p], 1.7) {
                observations.push(o);
                owner.push(p);
            }
        }
    }
    (observations, owner)
}

#[test]
fn every_camera_sees_the_centre_and_none_sees_behind_itself() {
    let cameras = three_cameras();
    for &p in &PEOPLE_M {
        assert_eq!(
            cameras_seeing_ground(&cameras, p, 0.0),
            vec![0, 1, 2],
            "{p:?}"
        );
    }
    // Behind C1 (at (−14, −12)).
    assert!(!cameras_seeing_ground(&cameras, [-30.0, -26.0], 0.0).contains(&0));
    // Beside C3's mast: C3 looks away from it, C1 and C2 still see it.
    let seen = cameras_seeing_ground(&cameras, [2.0, 17.0], 0.0);
    assert!(!seen.contains(&2), "{seen:?}");
}

#[test]
fn noise_free_boxes_fuse_to_the_true_ground_points() {
    let cameras = three_cameras();
    let (observations, owner) = observe(&PEOPLE_M);
    assert_eq!(observations.len(), 3 * PEOPLE_M.len());
    let fused = fuse_frame(&cameras, &observations, None, &point_targets())
        .unwrap()
        .points;
    assert_eq!(fused.len(), PEOPLE_M.len(), "{fused:#?}");
    for point in &fused {
        let person = owner[point.observations[0]];
        assert!(
            point.observations.iter().all(|&i| owner[i] == person),
            "mixed people in {point:?}"
        );
        assert_eq!(point.members.len(), 3);
        assert_eq!(
            point.members,
            (0..3)
                .map(|c| (c, 100 * c as u64 + person as u64))
                .collect::<Vec<_>>()
        );
        assert_eq!(point.sigma, 1.0);
        assert_eq!(point.class, RoadUserClass::Pedestrian);
        let error_m = distance(point.ground_m, PEOPLE_M[person]);
        assert!(error_m < 1e-6, "person {person}: error {error_m} m");
        let t = point.triangulated_m.expect("three views triangulate");
        assert!(
            distance([t[0], t[1]], PEOPLE_M[person]) < 1e-6 && t[2].abs() < 1e-6,
            "{t:?}"
        );
        assert!(
            point.std_m > 0.0 && point.std_m < 0.5,
            "std {}",
            point.std_m
        );
    }
}

#[test]
fn close_neighbours_are_told_apart_by_the_epipolar_constraint() {
    // Two people 0.6 m apart (inside each other's ground gate): the ground distance alone
    // is ambiguous, the epipolar distances are not.
    let people = [[0.0, 0.0], [0.6, 0.0], [-4.0, 3.0]];
    let cameras = three_cameras();
    let (observations, owner) = observe(&people);
    let fused = fuse_frame(&cameras, &observations, None, &point_targets())
        .unwrap()
        .points;
    assert_eq!(fused.len(), 3);
    for point in &fused {
        let person = owner[point.observations[0]];
        assert!(point.observations.iter().all(|&i| owner[i] == person));
        assert!(distance(point.ground_m, people[person]) < 1e-6);
    }
}

#[test]
fn a_user_seen_by_one_camera_stays_a_single_view_point() {
    // Everyone sees (6, 6) but only C2 detects the road user there (missed by the others).
    let cameras = three_cameras();
    let (mut observations, _) = observe(&PEOPLE_M[..2]);
    assert_eq!(
        cameras_seeing_ground(&cameras, [6.0, 6.0], 0.0),
        vec![0, 1, 2]
    );
    let lonely = box_of(&cameras[1], 1, 999, [6.0, 6.0], 1.7).expect("C2 sees it");
    observations.push(lonely);
    let fused = fuse_frame(&cameras, &observations, None, &point_targets())
        .unwrap()
        .points;
    assert_eq!(fused.len(), 3);
    let single: Vec<_> = fused
        .iter()
        .filter(|p| p.members == vec![(1, 999)])
        .collect();
    assert_eq!(single.len(), 1, "{fused:#?}");
    assert_eq!(single[0].sigma, 0.0);
    assert!(single[0].triangulated_m.is_none());
    assert!(distance(single[0].ground_m, [6.0, 6.0]) < 1e-6);
}

#[test]
fn three_perturbed_views_fuse_better_than_their_average_single_view() {
    // Perturb the decision point of each view by the same 4 px: the fused error is smaller
    // than the mean of the single-view errors.
    let cameras = three_cameras();
    let person = [5.0, -4.0];
    let mut observations: Vec<Observation> = (0..3)
        .map(|c| box_of(&cameras[c], c, c as u64, person, 1.7).unwrap())
        .collect();
    for o in &mut observations {
        o.top_px += 4.0;
    }
    let fused = fuse_frame(&cameras, &observations, None, &point_targets())
        .unwrap()
        .points;
    assert_eq!(fused.len(), 1);
    let single_errors: Vec<f64> = observations
        .iter()
        .map(|o| {
            let g = cameras[o.camera]
                .model
                .pixel_to_ground([o.left_px + 0.5 * o.width_px, o.top_px + o.height_px])
                .unwrap();
            distance(g, person)
        })
        .collect();
    let mean_single = single_errors.iter().sum::<f64>() / 3.0;
    let fused_error = distance(fused[0].ground_m, person);
    assert!(
        fused_error < mean_single,
        "fused {fused_error} m vs single views {single_errors:?}"
    );
}

#[test]
fn the_search_segment_contains_the_true_correspondence() {
    let cameras = three_cameras();
    let person = [1.0, 2.0];
    let o = box_of(&cameras[0], 0, 1, person, 1.7).unwrap();
    let x_px = [o.left_px + 0.5 * o.width_px, o.top_px + o.height_px];
    let segment = epipolar_search_segment(&cameras[0], &cameras[1], x_px, 5.0, 1.0)
        .unwrap()
        .expect("a segment");
    // One consistent calibration: x̂ lies on l̂, the radius is the floor.
    assert!(segment.d_m < 1e-6, "d = {}", segment.d_m);
    assert_eq!(segment.radius_m, 1.0);
    assert!(distance(segment.point_on_ground_m, person) < 1e-6);
    let truth_px = cameras[1].model.ground_to_pixel(person).unwrap();
    let nearest_px = segment
        .samples_px
        .iter()
        .map(|p| distance(*p, truth_px))
        .fold(f64::INFINITY, f64::min);
    assert!(
        nearest_px < 1.0,
        "nearest sample {nearest_px} px from the truth"
    );
    let length_m = distance(segment.ground_endpoints_m[0], segment.ground_endpoints_m[1]);
    assert!((length_m - 2.0).abs() < 1e-6, "{length_m}");
}

#[test]
fn ncc_finds_the_correspondence_along_the_epipolar_segment_in_rendered_images() {
    // A textured ground plane rendered through two distorted cameras: the template around
    // a ground point in C1 peaks, along the epipolar segment in C2, at that point's pixel.
    let cameras = stereo_pair();
    let images: Vec<Vec<u8>> = cameras.iter().map(render_ground).collect();
    let (first, second) = (gray(&cameras[0], &images[0]), gray(&cameras[1], &images[1]));
    for person in [[0.5, 0.5], [-2.0, 1.5], [3.0, -2.0]] {
        let x_px = cameras[0].model.ground_to_pixel(person).unwrap();
        let segment = epipolar_search_segment(&cameras[0], &cameras[1], x_px, 5.0, 1.5)
            .unwrap()
            .unwrap();
        let template = Template::cut(&first, x_px, 21).expect("textured");
        let (index, score) = best_ncc_along(&template, &second, &segment.samples_px).unwrap();
        let truth_px = cameras[1].model.ground_to_pixel(person).unwrap();
        let error_px = distance(segment.samples_px[index], truth_px);
        assert!(
            error_px < 5.0,
            "{person:?}: peak {error_px} px from the truth (score {score})"
        );
        assert!(score > 0.4, "{person:?}: score {score}");
    }
}

#[test]
fn with_images_the_ncc_correspondence_corrects_a_badly_placed_box() {
    // C2's box of the person is 10 px too low (e.g. a shadow): geometry alone uses it, the
    // NCC correspondence of C1's decision point does not.
    let cameras = stereo_pair();
    let person = [-1.0, 1.0];
    let mut observations: Vec<Observation> = (0..2)
        .map(|c| box_of(&cameras[c], c, c as u64, person, 1.7).unwrap())
        .collect();
    observations[1].height_px += 10.0;
    let rendered: Vec<Vec<u8>> = cameras.iter().map(render_ground).collect();
    let images = [
        gray(&cameras[0], &rendered[0]),
        gray(&cameras[1], &rendered[1]),
    ];
    // The two views see the texture under different perspective: peaks score ≈ 0.5.
    let params = FusionParams {
        ncc_min: 0.4,
        ..point_targets()
    };
    let geometric = fuse_frame(&cameras, &observations, None, &params)
        .unwrap()
        .points;
    let with_images = fuse_frame(&cameras, &observations, Some(&images[..]), &params)
        .unwrap()
        .points;
    assert_eq!(geometric.len(), 1);
    assert_eq!(with_images.len(), 1);
    let (e_geometric, e_images) = (
        distance(geometric[0].ground_m, person),
        distance(with_images[0].ground_m, person),
    );
    assert!(
        e_images < 0.05,
        "with images {e_images} m (geometry only {e_geometric} m)"
    );
    assert!(e_images < 0.5 * e_geometric, "{e_images} vs {e_geometric}");
}

#[test]
fn bad_input_is_refused_with_the_camera_named() {
    let cameras = three_cameras();
    let params = FusionParams::default();
    let (mut observations, _) = observe(&PEOPLE_M[..1]);
    observations[0].camera = 7;
    let message = fuse_frame(&cameras, &observations, None, &params)
        .unwrap_err()
        .to_string();
    assert!(message.contains("unknown camera"), "{message}");

    let (mut observations, _) = observe(&PEOPLE_M[..1]);
    observations[0].width_px = f64::NAN;
    assert!(matches!(
        fuse_frame(&cameras, &observations, None, &params),
        Err(FusionError::InvalidInput { .. })
    ));

    // A decision point above the horizon of C1: left out and listed, the frame fused.
    let (mut observations, _) = observe(&PEOPLE_M[..1]);
    observations[0].top_px = -400.0;
    observations[0].height_px = 10.0;
    let fused = fuse_frame(&cameras, &observations, None, &params).unwrap();
    assert_eq!(fused.unmapped, vec![0], "{fused:#?}");
    // The person's other two views still fuse into one point.
    assert_eq!(observations.len(), 3);
    assert_eq!(fused.points.len(), 1, "{fused:#?}");
    assert_eq!(fused.points[0].observations, vec![1, 2], "{fused:#?}");

    let small = vec![0u8; 16];
    let images: Vec<_> = cameras
        .iter()
        .map(|_| crosswatch_fusion::GrayImage {
            width_px: 4,
            height_px: 4,
            data: &small,
        })
        .collect();
    let (observations, _) = observe(&PEOPLE_M[..1]);
    let message = fuse_frame(&cameras, &observations, Some(images.as_slice()), &params)
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("camera C1") && message.contains("1280"),
        "{message}"
    );

    let wrong = FusionParams {
        reference_camera: 3,
        ..point_targets()
    };
    let message = fuse_frame(&cameras, &observations, None, &wrong)
        .unwrap_err()
        .to_string();
    assert!(message.contains("reference_camera"), "{message}");
}

/// Each camera's box bottom centre is the near edge of a car as that camera sees it; the
/// footprint depth moves every view to the same point, the car's centre.
#[test]
fn a_car_seen_from_three_sides_fuses_to_its_footprint_centre() {
    let cameras = three_cameras();
    let car_m = [1.0, -1.0];
    let size_m = [4.5, 1.8, 1.5];
    let observations: Vec<Observation> = (0..cameras.len())
        .filter_map(|c| {
            cuboid_box_of(
                &cameras[c],
                c,
                c as u64,
                RoadUserClass::Vehicle,
                car_m,
                size_m,
                0.5,
            )
        })
        .collect();
    assert_eq!(observations.len(), 3);
    let fused_error_m = |observations: &[Observation], params: &FusionParams| {
        let fused = fuse_frame(&cameras, observations, None, params)
            .unwrap()
            .points;
        assert_eq!(fused.len(), 1, "one car: {fused:#?}");
        distance(fused[0].ground_m, car_m)
    };
    // Wide enough gates for the near edges of three sides to meet at all.
    let without_depth = FusionParams {
        ground_gate_m: [8.0; 4],
        min_search_radius_m: [8.0; 4],
        ..point_targets()
    };
    let all_views_m = fused_error_m(&observations, &FusionParams::default());
    assert!(all_views_m < 0.5, "{all_views_m} m");
    // One view at a time: the near edge alone is metres off, the footprint centre is not;
    // with the heading known, the depth along each view is the car's own.
    let (mut sum_without_heading_m, mut sum_with_heading_m) = (0.0, 0.0);
    for o in &observations {
        let with_m = fused_error_m(std::slice::from_ref(o), &FusionParams::default());
        let without_m = fused_error_m(std::slice::from_ref(o), &without_depth);
        assert!(
            with_m < 0.5 * without_m && with_m < 1.0,
            "camera {}: {with_m} m vs {without_m} m",
            o.camera
        );
        let heading = Observation {
            heading_rad: Some(0.5),
            ..o.clone()
        };
        let with_heading_m = fused_error_m(&[heading], &FusionParams::default());
        assert!(
            with_heading_m < 0.35,
            "camera {}: {with_heading_m} m",
            o.camera
        );
        sum_without_heading_m += with_m;
        sum_with_heading_m += with_heading_m;
    }
    assert!(
        sum_with_heading_m < sum_without_heading_m,
        "mean error {} m with the heading vs {} m without",
        sum_with_heading_m / 3.0,
        sum_without_heading_m / 3.0
    );
}

/// Classes from metric size: a pedestrian, a car and a bus, whatever class the detector
/// said.
#[test]
fn classify_by_size_tells_pedestrians_vehicles_and_buses_apart() {
    let cameras = three_cameras();
    let params = FusionParams {
        classify_by_size: true,
        ..FusionParams::default()
    };
    let users: [([f64; 2], [f64; 3], RoadUserClass); 3] = [
        ([-3.0, 2.0], [0.5, 0.5, 1.7], RoadUserClass::Pedestrian),
        ([1.0, -1.0], [4.5, 1.8, 1.5], RoadUserClass::Vehicle),
        ([3.0, 5.0], [10.0, 2.5, 3.2], RoadUserClass::HeavyVehicle),
    ];
    for (c, camera) in cameras.iter().enumerate() {
        for (centre_m, size_m, class) in users {
            // The detector's class is wrong on purpose: size decides.
            let Some(o) =
                cuboid_box_of(camera, c, 1, RoadUserClass::Cyclist, centre_m, size_m, 0.3)
            else {
                continue;
            };
            let fused = fuse_frame(&cameras, &[o], None, &params).unwrap().points;
            assert_eq!(fused[0].class, class, "camera {c}, {size_m:?}");
        }
    }
}

/// A person only C1 reports, at a place C2 and C3 both see: a camera that reported boxes
/// elsewhere contradicts it; one with a nearer box covering the place (which may hide the
/// person), or with no box at all this frame (not working), does not.
#[test]
fn cameras_that_see_the_place_and_report_nothing_there_contradict_a_point() {
    let cameras = three_cameras();
    let params = point_targets();
    let person = [0.0, 0.0];
    let elsewhere = [4.0, 4.0];
    let c1 = box_of(&cameras[0], 0, 1, person, 1.7).unwrap();
    let contradicted = |observations: &[Observation]| {
        let fused = fuse_frame(&cameras, observations, None, &params).unwrap();
        let point = fused
            .points
            .iter()
            .find(|p| p.members == vec![(0, 1)])
            .unwrap_or_else(|| panic!("C1's point stays alone: {fused:?}"));
        point.contradicted_by
    };
    let away = |camera: usize| box_of(&cameras[camera], camera, 50, elsewhere, 1.7).unwrap();
    assert_eq!(contradicted(&[c1.clone(), away(1), away(2)]), 0b110);
    // C3 reports nothing this frame: it is not working, so it says nothing.
    assert_eq!(contradicted(&[c1.clone(), away(1)]), 0b010);
    // A nearer person stands in front of the place in C3 and may hide it.
    let [cx, cy, _] = cameras[2].model.centre_in_world();
    let towards = [cx - person[0], cy - person[1]];
    let norm = towards[0].hypot(towards[1]);
    let in_front = [2.0 * towards[0] / norm, 2.0 * towards[1] / norm];
    let hider = box_of(&cameras[2], 2, 60, in_front, 1.7).unwrap();
    let foot_px = cameras[2].model.project([0.0, 0.0, 0.0]).unwrap();
    assert!(
        hider.top_px <= foot_px[1] && hider.top_px + hider.height_px > foot_px[1],
        "the nearer box covers the place: {hider:?}, {foot_px:?}"
    );
    assert_eq!(contradicted(&[c1, away(1), hider]), 0b010);
}

/// Views 1.1 m apart on the ground that a calibration error put there: with no calibration
/// uncertainty they are two points; with the default (10 px) the gate holds them as one.
#[test]
fn the_calibration_uncertainty_widens_the_ground_gate_with_distance() {
    let cameras = three_cameras();
    let far = [8.0, 8.0];
    let off = [far[0] + 0.8, far[1] - 0.8];
    let observations = vec![
        box_of(&cameras[0], 0, 1, far, 1.7).unwrap(),
        box_of(&cameras[1], 1, 2, off, 1.7).unwrap(),
    ];
    let exact = FusionParams {
        calibration_std_px: 0.0,
        ground_gate_m: [0.5; 4],
        ..point_targets()
    };
    let fused = fuse_frame(&cameras, &observations, None, &exact).unwrap();
    assert_eq!(fused.points.len(), 2, "{fused:?}");
    let uncertain = FusionParams {
        ground_gate_m: [0.5; 4],
        ..point_targets()
    };
    assert_eq!(uncertain.calibration_std_px, 10.0);
    let fused = fuse_frame(&cameras, &observations, None, &uncertain).unwrap();
    assert_eq!(fused.points.len(), 1, "{fused:?}");
    assert_eq!(fused.points[0].members, vec![(0, 1), (1, 2)]);
}

/// A box whose bottom ends inside a nearer road user's box (its feet hidden) gets the
/// wider decision-point deviation of `hidden_bottom_std_factor`: same place, larger spread.
#[test]
fn a_box_whose_feet_a_nearer_box_hides_is_trusted_less() {
    let cameras = three_cameras();
    // Exact calibrations, so that the decision point's deviation is what shows.
    let exact = FusionParams {
        calibration_std_px: 0.0,
        ..point_targets()
    };
    let lonely = box_of(&cameras[1], 1, 999, [6.0, 6.0], 1.7).expect("C2 sees it");
    let alone = fuse_frame(&cameras, std::slice::from_ref(&lonely), None, &exact)
        .unwrap()
        .points;
    // A nearer road user's box over the lower half of it, reaching lower in the image.
    let nearer = Observation {
        track_id: 998,
        left_px: lonely.left_px - 10.0,
        top_px: lonely.top_px + 0.5 * lonely.height_px,
        width_px: lonely.width_px + 20.0,
        ..lonely.clone()
    };
    let behind = fuse_frame(&cameras, &[lonely, nearer.clone()], None, &exact)
        .unwrap()
        .points;
    let of_lonely = |points: &[crosswatch_fusion::FusedPoint]| {
        points
            .iter()
            .find(|p| p.members == vec![(1, 999)])
            .cloned()
            .expect("the lonely box's point")
    };
    let (a, b) = (of_lonely(&alone), of_lonely(&behind));
    assert!(distance(a.ground_m, b.ground_m) < 1e-9, "{a:?} vs {b:?}");
    let factor = FusionParams::default().hidden_bottom_std_factor;
    assert!(
        b.std_m > 1.5 * a.std_m && factor >= 1.5,
        "hidden feet: std {} m against {} m alone",
        b.std_m,
        a.std_m
    );
    // The nearer box's own feet are visible: its point is as certain as a lone box's.
    let n = behind
        .iter()
        .find(|p| p.members == vec![(1, 998)])
        .expect("the nearer box's point");
    let n_alone = fuse_frame(&cameras, &[nearer], None, &exact)
        .unwrap()
        .points;
    assert!((n.std_m - n_alone[0].std_m).abs() < 1e-12);
}
