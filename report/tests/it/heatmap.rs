//! Heat maps read back: colours, positions and the colour bar against the grid in SQL.

use std::collections::BTreeMap;

use crosswatch_report::{
    Background, CameraView, ColourMap, HeatmapOptions, Projection, ReportError, heatmap_png,
};
use crosswatch_schema::RoadUserClass::*;

use crate::*;

const WHITE: [u8; 3] = [255, 255, 255];

/// Users per cell over all classes, from the derived grid.
fn grid_users(session: &Session, site: &str) -> BTreeMap<(i64, i64), i64> {
    let b = sql(
        session,
        &format!(
            "SELECT cell_x, cell_y, sum(users) AS users FROM occupancy_grid \
             WHERE site = '{site}' GROUP BY cell_x, cell_y"
        ),
    );
    let (x, y, u) = (i64s(&b, "cell_x"), i64s(&b, "cell_y"), i64s(&b, "users"));
    (0..x.len())
        .map(|k| ((x[k].unwrap(), y[k].unwrap()), u[k].unwrap()))
        .collect()
}

#[test]
fn hottest_cell_has_the_top_colour_and_empty_cells_are_background() {
    let (_d, _store, session) = derived(&[("star", star())]);
    let (_keep, dir) = samples_dir();
    let out = dir.join("star_heatmap.png");
    let options = HeatmapOptions {
        cell_px: 12,
        ..Default::default()
    };
    let r = rt()
        .block_on(heatmap_png(&session, "star", None, None, &out, &options))
        .unwrap();
    let img = read_png(&out);
    assert_eq!((img.cols(), img.rows()), (r.width_px, r.height_px));

    let grid = grid_users(&session, "star");
    let (&hot, &max) = grid.iter().max_by_key(|(_, u)| **u).unwrap();
    assert_eq!(
        (hot, max),
        ((5, 5), 8),
        "the scene's crossing point is busiest"
    );
    assert_eq!(grid.values().filter(|&&u| u == max).count(), 1);
    let min = *grid.values().min().unwrap();

    // Layout independent of the projection: the extent is the data's cells plus one
    // cell of margin, +y up.
    let Projection::TopDown(f) = r.projection else {
        panic!("top-down expected")
    };
    let min_cx = grid.keys().map(|k| k.0).min().unwrap() - 1;
    let max_cx = grid.keys().map(|k| k.0).max().unwrap() + 1;
    let min_cy = grid.keys().map(|k| k.1).min().unwrap() - 1;
    let max_cy = grid.keys().map(|k| k.1).max().unwrap() + 1;
    assert_eq!(f.width_px as i64, (max_cx - min_cx + 1) * 12);
    assert_eq!(f.height_px as i64, (max_cy - min_cy + 1) * 12);
    let cell_origin = |(cx, cy): (i64, i64)| {
        (
            f.left_px + ((cx - min_cx) * 12) as i32,
            f.top_px + ((max_cy - cy) * 12) as i32,
        )
    };

    // Exactly the hottest cell's 12×12 square has the top colour in the plot.
    let top = ColourMap::Viridis.bgr(1.0);
    assert_eq!(top, [37, 231, 253]);
    let bar = r.colour_bar.unwrap();
    let hot_px: Vec<(i32, i32)> = pixels_with(&img, top)
        .into_iter()
        .filter(|&(c, _)| c < bar.left_px - 5)
        .collect();
    let (c0, r0) = cell_origin(hot);
    let expected: Vec<(i32, i32)> = (r0..r0 + 12)
        .flat_map(|r| (c0..c0 + 12).map(move |c| (c, r)))
        .collect();
    let mut hot_sorted = hot_px.clone();
    hot_sorted.sort_by_key(|&(c, r)| (r, c));
    assert_eq!(hot_sorted, expected, "top colour exactly on cell (5, 5)");

    // Every cell of the extent: empty → background, else the colour of its count.
    let mut empty = 0;
    for cx in min_cx..=max_cx {
        for cy in min_cy..=max_cy {
            let (c, r) = cell_origin((cx, cy));
            let centre = px(&img, c + 6, r + 6);
            match grid.get(&(cx, cy)) {
                None => {
                    empty += 1;
                    assert_eq!(centre, WHITE, "empty cell ({cx}, {cy})");
                }
                Some(&u) => {
                    let t = (u - min) as f64 / (max - min) as f64;
                    assert_eq!(
                        centre,
                        ColourMap::Viridis.bgr(t),
                        "cell ({cx}, {cy}) of {u} users"
                    );
                }
            }
        }
    }
    assert!(empty > 20, "the star leaves empty cells in its extent");

    // The colour bar spans the grid's min … max, max at the top.
    assert_eq!((bar.min, bar.max), (min as f64, max as f64));
    assert_eq!(px(&img, bar.left_px + 9, bar.top_px), top);
    assert_eq!(
        px(&img, bar.left_px + 9, bar.top_px + bar.height_px - 1),
        ColourMap::Viridis.bgr(0.0)
    );
}

#[test]
fn a_time_range_and_a_class_recompute_the_grid() {
    let mut tracks = star();
    tracks.push(line(
        "car",
        Vehicle,
        (-20.0, 5.2),
        (10.0, 0.0),
        T0,
        4.0,
        10.0,
    ));
    let (_d, _store, session) = derived(&[("star", tracks)]);
    let out = tempfile::tempdir().unwrap();
    let png = out.path().join("h.png");
    // The first four pedestrians start in [T0, T0 + 80).
    let r = rt()
        .block_on(heatmap_png(
            &session,
            "star",
            Some(Pedestrian),
            Some((T0, T0 + 79.0)),
            &png,
            &HeatmapOptions {
                colour_map: ColourMap::Inferno,
                ..Default::default()
            },
        ))
        .unwrap();
    let bar = r.colour_bar.unwrap();
    let b = sql(
        &session,
        &format!(
            "SELECT max(u) AS hi, min(u) AS lo FROM (SELECT count(DISTINCT object_id) AS u FROM positions \
             WHERE site = 'star' AND class = 'pedestrian' AND t_s >= {T0} AND t_s < {} \
             GROUP BY floor(x_m), floor(y_m))",
            T0 + 79.0
        ),
    );
    assert_eq!(bar.max, f64s(&b, "hi")[0].unwrap());
    assert_eq!(bar.max, 4.0);
    assert_eq!(bar.min, f64s(&b, "lo")[0].unwrap());
    let img = read_png(&png);
    let Projection::TopDown(f) = r.projection else {
        panic!()
    };
    let centre = f.pixel(5.5, 5.5);
    assert_eq!(px_at(&img, centre), ColourMap::Inferno.bgr(1.0));
    // The car (y = 5.2, x from −20) is not in a pedestrian map: the extent starts
    // at the pedestrians' westmost cell minus one.
    assert!(f.x_min_m >= -2.0, "{f:?}");

    // An extent shows whole cells [0, 6) × [0, 6); all classes, so the car counts.
    let r = rt()
        .block_on(heatmap_png(
            &session,
            "star",
            None,
            None,
            &png,
            &HeatmapOptions {
                cell_px: 10,
                extent_m: Some(crosswatch_report::Extent {
                    x_min_m: 0.2,
                    x_max_m: 5.5,
                    y_min_m: 0.0,
                    y_max_m: 6.0,
                }),
                ..Default::default()
            },
        ))
        .unwrap();
    let Projection::TopDown(f) = r.projection else {
        panic!()
    };
    assert_eq!(
        (f.x_min_m, f.x_max_m(), f.y_min_m(), f.y_max_m),
        (0.0, 6.0, 0.0, 6.0)
    );
    assert_eq!((f.width_px, f.height_px), (60, 60));
    let img = read_png(&png);
    assert_eq!(px_at(&img, f.pixel(5.5, 5.5)), ColourMap::Viridis.bgr(1.0));
    assert_eq!(r.colour_bar.unwrap().max, 9.0, "8 pedestrians and the car");

    let e = rt()
        .block_on(heatmap_png(
            &session,
            "star",
            Some(Cyclist),
            None,
            &png,
            &Default::default(),
        ))
        .unwrap_err();
    assert!(matches!(e, ReportError::NoData { .. }), "{e:?}");
    assert!(e.to_string().contains("cyclist"), "{e}");
}

#[test]
fn over_a_camera_frame_cells_are_blended_quadrilaterals() {
    let (_d, _store, session) = derived(&[("star", star())]);
    let grey = [100, 120, 140];
    let (_keep, dir) = samples_dir();
    let out = dir.join("star_heatmap_camera.png");
    let alpha = 0.6;
    let options = HeatmapOptions {
        over: Some(CameraView {
            background: Background::Mat(uniform(640, 480, grey)),
            world_from_image: star_world_from_image(),
        }),
        alpha,
        ..Default::default()
    };
    let r = rt()
        .block_on(heatmap_png(&session, "star", None, None, &out, &options))
        .unwrap();
    let img = read_png(&out);
    let grid = grid_users(&session, "star");
    assert_eq!(r.items_drawn, grid.len(), "every cell is in view");
    let Projection::Camera { offset_px, .. } = r.projection else {
        panic!("camera projection expected")
    };
    // The hottest cell's centre: top colour blended over the frame.
    let p = r.projection.pixel(5.5, 5.5).unwrap();
    let (u, v) = crosswatch_report_project(5.5, 5.5);
    assert!((p.0 - u).abs() < 1e-9 && (p.1 - v - f64::from(offset_px.1)).abs() < 1e-9);
    let got = px_at(&img, p);
    let top = ColourMap::Viridis.bgr(1.0);
    for k in 0..3 {
        let want = alpha * f64::from(top[k]) + (1.0 - alpha) * f64::from(grey[k]);
        assert!(
            (f64::from(got[k]) - want).abs() <= 1.0,
            "{got:?} vs blend {want}"
        );
    }
    // Far from every cell the frame is untouched.
    assert_eq!(px(&img, 10, offset_px.1 + 10), grey);
    assert_eq!(px(&img, 630, offset_px.1 + 470), grey);
    // North (+y) is up in this camera.
    let south = r.projection.pixel(5.5, 0.5).unwrap();
    let north = r.projection.pixel(5.5, 10.5).unwrap();
    assert!(north.1 < south.1);
    let bar = r.colour_bar.unwrap();
    assert_eq!(px(&img, bar.left_px + 9, bar.top_px), top);
    assert_eq!(bar.max, 8.0);
}

/// STAR_CAMERA applied by hand.
fn crosswatch_report_project(x: f64, y: f64) -> (f64, f64) {
    let h = STAR_CAMERA;
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    (
        (h[0][0] * x + h[0][1] * y + h[0][2]) / w,
        (h[1][0] * x + h[1][1] * y + h[1][2]) / w,
    )
}

#[test]
fn bad_requests_name_what_is_wrong() {
    let (_d, _store, session) = derived(&[("star", star())]);
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no/such/folder/h.png");
    let e = rt()
        .block_on(heatmap_png(
            &session,
            "star",
            None,
            None,
            &missing,
            &Default::default(),
        ))
        .unwrap_err();
    assert!(matches!(e, ReportError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("no/such/folder"), "{e}");

    let e = rt()
        .block_on(heatmap_png(
            &session,
            "star",
            None,
            None,
            &dir.path().join("h.jpg"),
            &Default::default(),
        ))
        .unwrap_err();
    assert!(
        e.to_string().contains("h.jpg") && e.to_string().contains(".png"),
        "{e}"
    );

    let e = rt()
        .block_on(heatmap_png(
            &session,
            "nowhere",
            None,
            None,
            &dir.path().join("h.png"),
            &Default::default(),
        ))
        .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("nowhere") && msg.contains("star"), "{msg}");

    let e = rt()
        .block_on(heatmap_png(
            &session,
            "star",
            None,
            None,
            &dir.path().join("h.png"),
            &HeatmapOptions {
                over: Some(CameraView {
                    background: Background::Image(dir.path().join("missing.jpg")),
                    world_from_image: star_world_from_image(),
                }),
                ..Default::default()
            },
        ))
        .unwrap_err();
    assert!(e.to_string().contains("missing.jpg"), "{e}");
}
