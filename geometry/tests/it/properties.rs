//! Seeded property tests over many random cameras and point sets.

use crosswatch_geometry::{
    Distortion, GroundMapper, Homography, RansacOptions, epipolar_line, fundamental_matrix,
    point_line_distance_px, triangulate_dlt, triangulate_dlt_views,
};
use nalgebra::Vector3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::common::{
    HEIGHT_PX, WIDTH_PX, distance2, distance3, in_image, mild_distortion, random_camera,
    random_camera_looking_at,
};

const CAMERAS: usize = 300;
const POINTS_PER_CAMERA: usize = 40;

/// Projects random ground points around each camera's target and maps the pixels back to the
/// ground; returns (max ground error m, number of points checked).
fn ground_round_trip(seed: u64, distorted: bool) -> (f64, usize) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut worst_m: f64 = 0.0;
    let mut checked = 0;
    for _ in 0..CAMERAS {
        let (distortion, min_focal_px) = if distorted {
            (mild_distortion(&mut rng), 1000.0)
        } else {
            (Distortion::NONE, 400.0)
        };
        let (camera, target) = random_camera(&mut rng, min_focal_px, distortion);
        let height_m = camera.centre_in_world()[2];
        for _ in 0..POINTS_PER_CAMERA {
            let point = [
                target[0] + rng.random_range(-1.0..1.0) * height_m,
                target[1] + rng.random_range(-1.0..1.0) * height_m,
            ];
            let Some(pixel) = camera.project([point[0], point[1], 0.0]) else {
                continue;
            };
            if !in_image(pixel) {
                continue;
            }
            let back = camera
                .pixel_to_ground(pixel)
                .unwrap_or_else(|e| panic!("pixel {pixel:?} of ground point {point:?}: {e}"));
            worst_m = worst_m.max(distance2(back, point));
            checked += 1;
        }
    }
    (worst_m, checked)
}

#[test]
fn project_then_back_project_round_trips_without_distortion() {
    let (worst_m, checked) = ground_round_trip(1, false);
    println!("pinhole ground round trip: {checked} points, max error {worst_m:.3e} m");
    assert!(
        checked > CAMERAS * POINTS_PER_CAMERA / 4,
        "only {checked} visible points"
    );
    assert!(worst_m < 1e-9, "max round-trip error {worst_m:e} m");
}

/// With distortion the pixel is undistorted by Newton's method to 1e-14 normalised units
/// (≈ 1e-11 px); at ≤ 90 m range and ≥ 18° depression that is < 1e-11 m on the ground, so
/// the same 1e-9 m bound holds with two orders of magnitude to spare.
#[test]
fn project_then_back_project_round_trips_with_mild_distortion() {
    let (worst_m, checked) = ground_round_trip(2, true);
    println!("distorted ground round trip: {checked} points, max error {worst_m:.3e} m");
    assert!(
        checked > CAMERAS * POINTS_PER_CAMERA / 4,
        "only {checked} visible points"
    );
    assert!(worst_m < 1e-9, "max round-trip error {worst_m:e} m");
}

#[test]
fn undistort_inverts_distort_pixel() {
    let mut rng = StdRng::seed_from_u64(3);
    let mut worst_px: f64 = 0.0;
    for _ in 0..CAMERAS {
        let distortion = mild_distortion(&mut rng);
        let (camera, _) = random_camera(&mut rng, 1000.0, distortion);
        for _ in 0..POINTS_PER_CAMERA {
            let ideal = [
                rng.random_range(0.0..WIDTH_PX),
                rng.random_range(0.0..HEIGHT_PX),
            ];
            let back = camera
                .undistort_pixel(
                    camera
                        .distort_pixel(ideal)
                        .expect("an OpenCV lens distorts every point"),
                )
                .expect("undistort");
            worst_px = worst_px.max(distance2(back, ideal));
        }
    }
    println!("undistort ∘ distort: max error {worst_px:.3e} px");
    assert!(worst_px < 1e-9, "max error {worst_px:e} px");
}

/// Two cameras 10–40 m apart looking at a common area; random 3-D points 0–2 m above the
/// ground there are projected (with distortion) into both and triangulated back.
#[test]
fn triangulation_recovers_random_points_from_two_random_cameras() {
    let mut rng = StdRng::seed_from_u64(4);
    let mut worst_m: f64 = 0.0;
    let mut worst_epipolar_px: f64 = 0.0;
    let mut checked = 0;
    for _ in 0..CAMERAS {
        let target = Vector3::new(
            rng.random_range(-10.0..10.0),
            rng.random_range(-10.0..10.0),
            0.0,
        );
        let camera_at = |rng: &mut StdRng| {
            let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
            let reach = rng.random_range(5.0..20.0);
            let centre = target
                + Vector3::new(
                    reach * azimuth.cos(),
                    reach * azimuth.sin(),
                    rng.random_range(4.0..15.0),
                );
            let distortion = mild_distortion(rng);
            random_camera_looking_at(rng, 1000.0, distortion, centre, target).0
        };
        let first = camera_at(&mut rng);
        let second = camera_at(&mut rng);
        let f = fundamental_matrix(&first, &second);
        for _ in 0..POINTS_PER_CAMERA {
            let point = [
                target[0] + rng.random_range(-4.0..4.0),
                target[1] + rng.random_range(-4.0..4.0),
                rng.random_range(0.0..2.0),
            ];
            let (Some(p1), Some(p2)) = (first.project(point), second.project(point)) else {
                continue;
            };
            if !(in_image(p1) && in_image(p2)) {
                continue;
            }
            let recovered = triangulate_dlt(&first, p1, &second, p2).expect("triangulate");
            worst_m = worst_m.max(distance3(recovered, point));
            let u1 = first.undistort_pixel(p1).expect("undistort");
            let u2 = second.undistort_pixel(p2).expect("undistort");
            let line = epipolar_line(&f, u1).expect("epipolar line");
            worst_epipolar_px = worst_epipolar_px.max(point_line_distance_px(line, u2));
            let line_back = epipolar_line(&f.transpose(), u2).expect("epipolar line");
            worst_epipolar_px = worst_epipolar_px.max(point_line_distance_px(line_back, u1));
            checked += 1;
        }
    }
    println!(
        "triangulation: {checked} points, max error {worst_m:.3e} m; max epipolar distance {worst_epipolar_px:.3e} px"
    );
    assert!(
        checked > CAMERAS * POINTS_PER_CAMERA / 4,
        "only {checked} points seen by both"
    );
    assert!(worst_m < 1e-7, "max triangulation error {worst_m:e} m");
    assert!(
        worst_epipolar_px < 1e-6,
        "max epipolar distance {worst_epipolar_px:e} px"
    );
}

#[test]
fn triangulation_from_many_views_and_noise() {
    let mut rng = StdRng::seed_from_u64(5);
    let target = Vector3::new(0.0, 0.0, 0.0);
    let cameras: Vec<_> = (0..4)
        .map(|i| {
            let azimuth = i as f64 * std::f64::consts::FRAC_PI_2 + 0.3;
            let centre = Vector3::new(15.0 * azimuth.cos(), 15.0 * azimuth.sin(), 8.0);
            random_camera_looking_at(&mut rng, 1200.0, Distortion::NONE, centre, target).0
        })
        .collect();
    let point = [0.7, -1.2, 0.9];
    // One pixel of noise per view at ~17 m range moves the point by about a centimetre.
    let views: Vec<_> = cameras
        .iter()
        .map(|c| {
            let p = c.project(point).expect("in front");
            (
                c,
                [
                    p[0] + rng.random_range(-1.0..1.0),
                    p[1] + rng.random_range(-1.0..1.0),
                ],
            )
        })
        .collect();
    let recovered = triangulate_dlt_views(&views).expect("triangulate");
    let error_m = distance3(recovered, point);
    println!("4-view triangulation with ±1 px noise: error {error_m:.4} m");
    assert!(error_m < 0.05, "error {error_m} m");
}

/// The ground homography of a random camera gives exact correspondences; the estimate from
/// 4 or more of them reproduces it.
#[test]
fn homography_from_exact_correspondences_reproduces_the_true_one() {
    let mut rng = StdRng::seed_from_u64(6);
    let mut worst_m: f64 = 0.0;
    let mut worst_matrix: f64 = 0.0;
    for case in 0..CAMERAS {
        let (camera, _) = random_camera(&mut rng, 400.0, Distortion::NONE);
        let truth = Homography::from_camera_ground(&camera).expect("camera homography");
        let ground_pixels = |rng: &mut StdRng, n: usize| -> Vec<[f64; 2]> {
            let mut pixels = Vec::new();
            while pixels.len() < n {
                let p = [
                    rng.random_range(0.0..WIDTH_PX),
                    rng.random_range(0.0..HEIGHT_PX),
                ];
                // Only pixels of the ground in front of the camera.
                let below = [camera.centre_in_world()[0], camera.centre_in_world()[1]];
                if camera
                    .pixel_to_ground(p)
                    .is_ok_and(|g| distance2(g, below) < 200.0)
                {
                    pixels.push(p);
                }
            }
            pixels
        };
        let n = if case % 3 == 0 {
            4
        } else {
            rng.random_range(5..30)
        };
        let pixels = ground_pixels(&mut rng, n);
        let world: Vec<_> = pixels
            .iter()
            .map(|p| truth.apply(*p).expect("apply"))
            .collect();
        let fit =
            Homography::estimate(&pixels, &world, &RansacOptions::default()).expect("estimate");
        assert_eq!(
            fit.inlier_count(),
            n,
            "case {case}: exact correspondences are all inliers"
        );
        let h = fit.homography.world_from_image();
        let t = truth.world_from_image();
        worst_matrix = worst_matrix.max(((h / h.norm()) - (t / t.norm())).abs().max());
        for p in ground_pixels(&mut rng, 20) {
            let expected = camera.pixel_to_ground(p).expect("ground");
            worst_m = worst_m.max(distance2(fit.homography.apply(p).expect("apply"), expected));
        }
        for r in &fit.residuals {
            assert!(
                r.world_m < 1e-6 && r.image_px < 1e-6,
                "case {case}: residual {r:?}"
            );
        }
    }
    println!(
        "homography DLT: max matrix difference {worst_matrix:.3e}, max mapping error {worst_m:.3e} m"
    );
    assert!(worst_matrix < 1e-9, "matrix difference {worst_matrix:e}");
    assert!(worst_m < 1e-6, "mapping error {worst_m:e} m");
}

/// 40 correspondences of which 30 % are gross outliers (moved 2–20 m): RANSAC finds exactly
/// the inliers and the refit reproduces the true homography; with 1 cm noise on the inliers
/// the mapping error stays at the centimetre level.
#[test]
fn ransac_with_outliers_still_finds_the_homography() {
    let mut rng = StdRng::seed_from_u64(7);
    let mut worst_exact_m: f64 = 0.0;
    let mut worst_noisy_m: f64 = 0.0;
    for case in 0..50 {
        let (camera, target) = random_camera(&mut rng, 400.0, Distortion::NONE);
        let truth = Homography::from_camera_ground(&camera).expect("camera homography");
        let height_m = camera.centre_in_world()[2];
        let mut pixels = Vec::new();
        let mut world = Vec::new();
        while pixels.len() < 40 {
            let g = [
                target[0] + rng.random_range(-1.0..1.0) * height_m,
                target[1] + rng.random_range(-1.0..1.0) * height_m,
            ];
            if let Some(p) = camera.project_undistorted([g[0], g[1], 0.0])
                && in_image(p)
            {
                pixels.push(p);
                world.push(g);
            }
        }
        let is_outlier: Vec<bool> = (0..40).map(|i| i % 10 < 3).collect();
        for (w, outlier) in world.iter_mut().zip(&is_outlier) {
            if *outlier {
                let angle = rng.random_range(0.0..std::f64::consts::TAU);
                let shift = rng.random_range(2.0..20.0);
                w[0] += shift * angle.cos();
                w[1] += shift * angle.sin();
            }
        }
        let options = RansacOptions {
            seed: case,
            ..RansacOptions::default()
        };
        let fit = Homography::estimate(&pixels, &world, &options).expect("ransac");
        let expected_inliers: Vec<bool> = is_outlier.iter().map(|o| !o).collect();
        assert_eq!(fit.inliers, expected_inliers, "case {case}: inlier set");
        let check = |h: &Homography| {
            pixels
                .iter()
                .map(|p| distance2(h.apply(*p).expect("apply"), truth.apply(*p).expect("apply")))
                .fold(0.0, f64::max)
        };
        worst_exact_m = worst_exact_m.max(check(&fit.homography));

        let noisy: Vec<[f64; 2]> = world
            .iter()
            .zip(&is_outlier)
            .map(|(w, outlier)| {
                if *outlier {
                    *w
                } else {
                    [
                        w[0] + rng.random_range(-0.01..0.01),
                        w[1] + rng.random_range(-0.01..0.01),
                    ]
                }
            })
            .collect();
        let fit = Homography::estimate(&pixels, &noisy, &options).expect("ransac");
        assert_eq!(
            fit.inliers, expected_inliers,
            "case {case}: inlier set with noise"
        );
        worst_noisy_m = worst_noisy_m.max(check(&fit.homography));
    }
    println!(
        "RANSAC: max error exact {worst_exact_m:.3e} m, with ±1 cm noise {worst_noisy_m:.4} m"
    );
    assert!(worst_exact_m < 1e-6, "exact: {worst_exact_m:e} m");
    assert!(worst_noisy_m < 0.03, "noisy: {worst_noisy_m} m");
}

#[test]
fn ransac_is_deterministic_for_a_seed() {
    let mut rng = StdRng::seed_from_u64(8);
    let (camera, _) = random_camera(&mut rng, 800.0, Distortion::NONE);
    let truth = Homography::from_camera_ground(&camera).expect("camera homography");
    let mut pixels = Vec::new();
    while pixels.len() < 30 {
        let p = [
            rng.random_range(0.0..WIDTH_PX),
            rng.random_range(0.0..HEIGHT_PX),
        ];
        if camera.pixel_to_ground(p).is_ok() {
            pixels.push(p);
        }
    }
    let mut world: Vec<_> = pixels
        .iter()
        .map(|p| truth.apply(*p).expect("apply"))
        .collect();
    for w in world.iter_mut().step_by(4) {
        w[0] += 0.3;
        w[1] -= 0.1;
    }
    let options = RansacOptions::default();
    let a = Homography::estimate(&pixels, &world, &options).expect("ransac");
    let b = Homography::estimate(&pixels, &world, &options).expect("ransac");
    assert_eq!(a, b);
}

#[test]
fn camera_homography_matches_the_camera_on_undistorted_pixels() {
    let mut rng = StdRng::seed_from_u64(9);
    let mut worst_m: f64 = 0.0;
    for _ in 0..CAMERAS {
        let distortion = mild_distortion(&mut rng);
        let (camera, _) = random_camera(&mut rng, 1000.0, distortion);
        let h = Homography::from_camera_ground(&camera).expect("camera homography");
        for _ in 0..20 {
            let pixel = [
                rng.random_range(0.0..WIDTH_PX),
                rng.random_range(0.0..HEIGHT_PX),
            ];
            let Ok(ground) = camera.pixel_to_ground(pixel) else {
                continue;
            };
            let undistorted = camera.undistort_pixel(pixel).expect("undistort");
            let via_h = h.apply(undistorted).expect("apply");
            // Relative to range: far points carry more rounding.
            let range_m = distance2(
                ground,
                [camera.centre_in_world()[0], camera.centre_in_world()[1]],
            );
            worst_m = worst_m.max(distance2(via_h, ground) / range_m.max(1.0));
            let back = h.apply_inverse(ground).expect("inverse");
            assert!(
                distance2(back, undistorted) < 1e-6,
                "{back:?} vs {undistorted:?}"
            );
        }
    }
    println!("camera homography vs ray casting: max relative error {worst_m:.3e}");
    assert!(worst_m < 1e-9);
}

/// A road user's position is its footprint centre: the decision point's ground image moved
/// the half depth along the camera's view. With a camera model the move is exactly away
/// from the camera's foot; a homography (the same camera's ground homography) only knows
/// the image's upward column, which points nearly the same way.
#[test]
fn footprint_centres_lie_half_a_depth_beyond_the_decision_point_along_the_view() {
    let mut rng = StdRng::seed_from_u64(41);
    let half_depth_m = 2.0;
    let mut angles_deg = Vec::new();
    for _ in 0..CAMERAS {
        let (camera, _) = random_camera(&mut rng, 400.0, Distortion::NONE);
        let h = Homography::from_camera_ground(&camera).expect("camera homography");
        let [fx, fy, _] = camera.centre_in_world();
        // Below a steep camera's foot in its image, the image's upward column runs towards
        // the camera: a homography cannot tell, such a camera needs a full model.
        let foot_in_image = camera.project([fx, fy, 0.0]).is_some_and(in_image);
        let (by_model, by_homography) = (
            GroundMapper::Camera(camera.clone()),
            GroundMapper::Homography(h),
        );
        for _ in 0..POINTS_PER_CAMERA {
            let pixel = [
                rng.random_range(0.0..WIDTH_PX),
                rng.random_range(0.0..HEIGHT_PX),
            ];
            let Ok(near) = camera.pixel_to_ground(pixel) else {
                continue;
            };
            let centre = by_model
                .footprint_centre_m(pixel, half_depth_m)
                .expect("maps");
            let (from_foot_near, from_foot_centre) =
                (distance2(near, [fx, fy]), distance2(centre, [fx, fy]));
            assert!(
                (distance2(centre, near) - half_depth_m).abs() < 1e-9
                    && (from_foot_centre - from_foot_near - half_depth_m).abs() < 1e-9,
                "{centre:?} is not {half_depth_m} m beyond {near:?} seen from ({fx}, {fy})"
            );
            if foot_in_image {
                continue;
            }
            let Ok(centre_h) = by_homography.footprint_centre_m(pixel, half_depth_m) else {
                continue;
            };
            let u = [centre[0] - near[0], centre[1] - near[1]];
            let v = [centre_h[0] - near[0], centre_h[1] - near[1]];
            let cos = (u[0] * v[0] + u[1] * v[1]) / (half_depth_m * v[0].hypot(v[1]));
            angles_deg.push(cos.clamp(-1.0, 1.0).acos().to_degrees());
        }
    }
    angles_deg.sort_by(f64::total_cmp);
    let (median, p90, worst) = (
        angles_deg[angles_deg.len() / 2],
        angles_deg[angles_deg.len() * 9 / 10],
        angles_deg[angles_deg.len() - 1],
    );
    println!(
        "homography view direction vs the camera's, {} points: median {median:.1}°, p90 {p90:.1}°, max {worst:.1}°",
        angles_deg.len()
    );
    assert!(
        median < 10.0 && worst < 90.0,
        "median {median}°, max {worst}°"
    );
}
