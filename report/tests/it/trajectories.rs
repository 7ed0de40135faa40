//! Trajectory pictures read back: known straight tracks have their class colour,
//! north is up.

use crosswatch_report::{
    Background, CameraView, Projection, TrajectoryOptions, class_bgr, class_rgb, trajectories_png,
};
use crosswatch_schema::RoadUserClass;

use crate::*;

/// Straight lines of the crossroads scene and the class drawn on each, sampled
/// away from the crosswalks (x = 0 and x = 20) and from track ends.
const LINES: [(RoadUserClass, f64); 5] = [
    (Cyclist, 10.0),
    (Pedestrian, 5.0),
    (Cyclist, -7.0),
    (Vehicle, -10.0),
    (HeavyVehicle, -13.0),
];
const XS: [f64; 5] = [-15.0, -7.5, 8.0, 12.5, 27.0];

#[test]
fn class_colours_are_the_documented_ones() {
    assert_eq!(class_rgb(Pedestrian), [0x00, 0x72, 0xB2]);
    assert_eq!(class_rgb(Cyclist), [0x00, 0x9E, 0x73]);
    assert_eq!(class_rgb(Vehicle), [0xD5, 0x5E, 0x00]);
    assert_eq!(class_rgb(HeavyVehicle), [0xCC, 0x79, 0xA7]);
    assert_eq!(class_bgr(Vehicle), [0x00, 0x5E, 0xD5]);
}

#[test]
fn known_straight_tracks_have_their_class_colour_and_north_is_up() {
    let tracks = crossroads();
    let n_objects = tracks.len();
    let (_d, _store, session) = derived(&[("crossroads", tracks)]);
    let (_keep, dir) = samples_dir();
    let out = dir.join("crossroads_trajectories.png");
    let r = rt()
        .block_on(trajectories_png(
            &session,
            "crossroads",
            &out,
            &Default::default(),
        ))
        .unwrap();
    assert_eq!(r.items_drawn, n_objects);
    let img = read_png(&out);
    let Projection::TopDown(f) = r.projection else {
        panic!("top-down expected")
    };
    for (class, y) in LINES {
        for x in XS {
            assert_eq!(
                px_at(&img, f.pixel(x, y)),
                class_bgr(class),
                "{class} track at ({x}, {y})"
            );
        }
    }
    // Orientation from the picture alone: inside the plot, heavy vehicles (y = −13)
    // are drawn below the vehicles (y = −10), which are below the lone pedestrian's
    // line (y = 5).
    let in_plot = |&(c, r): &(i32, i32)| {
        c >= f.left_px && c < f.left_px + f.width_px && r >= f.top_px && r < f.top_px + f.height_px
    };
    let rows = |class| {
        let p: Vec<i32> = pixels_with(&img, class_bgr(class))
            .into_iter()
            .filter(in_plot)
            .map(|(_, r)| r)
            .collect();
        assert!(!p.is_empty(), "{class} drawn");
        (*p.iter().min().unwrap(), *p.iter().max().unwrap())
    };
    let (bus_top, _) = rows(HeavyVehicle);
    let (_, car_bottom) = rows(Vehicle);
    assert!(bus_top > car_bottom, "y = −13 below y = −10");
    let car_row = f.pixel(0.0, -10.0).1;
    let (car_top, car_bottom) = rows(Vehicle);
    assert!(
        (f64::from(car_top) - car_row).abs() < 6.0 && (f64::from(car_bottom) - car_row).abs() < 6.0
    );
    // x to the right: the plot's left edge is west of every track.
    assert!(f.x_min_m < -30.0 && f.x_max_m() > 40.0);
}

#[test]
fn one_class_only_and_over_a_camera_frame() {
    let (_d, _store, session) = derived(&[("crossroads", crossroads())]);
    let (_keep, dir) = samples_dir();
    let out = dir.join("crossroads_cyclists.png");
    let r = rt()
        .block_on(trajectories_png(
            &session,
            "crossroads",
            &out,
            &TrajectoryOptions {
                class: Some(Cyclist),
                px_per_m: Some(10.0),
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(r.items_drawn, 16);
    let img = read_png(&out);
    assert!(pixels_with(&img, class_bgr(Vehicle)).is_empty());
    assert!(!pixels_with(&img, class_bgr(Cyclist)).is_empty());
    let Projection::TopDown(f) = r.projection else {
        panic!()
    };
    assert_eq!(f.px_per_m, 10.0);

    // Over a camera: the crossroads seen by a made-up camera 40 m south.
    let image_from_world = [[12.0, 0.0, 420.0], [0.0, -9.0, 300.0], [0.0, 0.012, 1.0]];
    let grey = [90, 90, 90];
    let out = dir.join("crossroads_trajectories_camera.png");
    let r = rt()
        .block_on(trajectories_png(
            &session,
            "crossroads",
            &out,
            &TrajectoryOptions {
                over: Some(CameraView {
                    background: Background::Mat(uniform(960, 540, grey)),
                    world_from_image: crosswatch_geometry::Homography::from_rows(image_from_world)
                        .unwrap()
                        .inverse(),
                }),
                ..Default::default()
            },
        ))
        .unwrap();
    let img = read_png(&out);
    for (class, y) in LINES {
        for x in XS {
            let p = r.projection.pixel(x, y).unwrap();
            assert_eq!(
                px_at(&img, p),
                class_bgr(class),
                "{class} at ({x}, {y}) seen at {p:?}"
            );
        }
    }
    let Projection::Camera { offset_px, .. } = r.projection else {
        panic!()
    };
    assert_eq!(
        px(&img, 5, offset_px.1 + 5),
        grey,
        "frame untouched off the tracks"
    );
}
