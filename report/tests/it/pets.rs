//! Real data: the PETS 2009 S2.L1 ground-truth trajectories, drawn top-down and over
//! the first frame of `vtest.avi` through a homography fitted to the View 001 Tsai
//! calibration. Also writes the Parquet export the notebooks read (two formula
//! versions) when samples are kept.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crosswatch_report::{
    Background, CameraView, ColourMap, HeatmapOptions, Projection, TrajectoryOptions, class_bgr,
    geojson, heatmap_png, summary, trajectories_png,
};
use crosswatch_schema::FormulaParams;
use opencv::core::{Mat, MatTraitConst, Point2f, Vector};

use crate::*;

/// 2009-03-31T12:00:00Z, the start the demo imports PETS with.
const PETS_START: f64 = 1_238_500_800.0;

fn shared(rel: &str) -> PathBuf {
    let p = Path::new(
        &std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
    .join("../../shared/data")
    .join(rel);
    assert!(
        p.is_file(),
        "{}: missing shared sample data (expected beside the repository)",
        p.display()
    );
    p
}

/// Parses the neutral trajectory CSV (`track_id,class,t,x,y`, any column order).
fn pets_tracks() -> Vec<ImportedTrack> {
    let path = shared("pets2009/s2l1_world_gt.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| h.trim() == name).unwrap();
    let (id, class, t, x, y) = (col("track_id"), col("class"), col("t"), col("x"), col("y"));
    let mut tracks: BTreeMap<String, ImportedTrack> = BTreeMap::new();
    for (n, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let num = |k: usize| -> f64 {
            f[k].trim()
                .parse()
                .unwrap_or_else(|_| panic!("{}:{}: bad number", path.display(), n + 2))
        };
        let track = tracks
            .entry(f[id].to_owned())
            .or_insert_with(|| ImportedTrack {
                source_track_id: f[id].to_owned(),
                class: f[class].parse().unwrap(),
                points: Vec::new(),
            });
        track.points.push(GroundSample {
            t_s: PETS_START + num(t),
            x_m: num(x),
            y_m: num(y),
        });
    }
    tracks.into_values().collect()
}

/// View 001's Tsai model, ground point (metres) → pixel, with the radial distortion
/// inverted by Newton's method (see `geometry/src/tsai.rs` for the convention).
fn tsai_project(x_m: f64, y_m: f64) -> Option<(f64, f64)> {
    // View_001.xml (mm, radians).
    let (dpx, dpy, f, k1, cx, cy, sx) = (
        5.1273271277e-03,
        4.65e-03,
        5.5549183034,
        5.1113043639e-03,
        324.22149053,
        282.56650051,
        1.0937855397,
    );
    let t = [8.2873214225e+02, -3.1754796051e+03, 3.5469298547e+04];
    let (rx, ry, rz) = (2.0405458695, -8.9337703748e-01, -4.3056124791e-01);
    let (sa, ca) = f64::sin_cos(rx);
    let (sb, cb) = f64::sin_cos(ry);
    let (sg, cg) = f64::sin_cos(rz);
    let rxm = [[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]];
    let rym = [[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]];
    let rzm = [[cg, -sg, 0.0], [sg, cg, 0.0], [0.0, 0.0, 1.0]];
    let mul = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| -> [[f64; 3]; 3] {
        std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
    };
    let r = mul(mul(rzm, rym), rxm);
    let w = [x_m * 1000.0, y_m * 1000.0, 0.0];
    let pc: [f64; 3] = std::array::from_fn(|i| (0..3).map(|k| r[i][k] * w[k]).sum::<f64>() + t[i]);
    if pc[2] <= 0.0 {
        return None;
    }
    let (xu, yu) = (f * pc[0] / pc[2], f * pc[1] / pc[2]);
    let ru = xu.hypot(yu);
    let mut rd = ru;
    for _ in 0..20 {
        rd -= (rd + k1 * rd * rd * rd - ru) / (1.0 + 3.0 * k1 * rd * rd);
    }
    let s = if ru > 0.0 { rd / ru } else { 1.0 };
    Some((xu * s * sx / dpx + cx, yu * s / dpy + cy))
}

/// An image → metres homography fitted (least squares) to the Tsai model over the
/// ground the trajectories cover.
fn pets_world_from_image() -> [[f64; 3]; 3] {
    let mut img_pts = Vector::<Point2f>::new();
    let mut world_pts = Vector::<Point2f>::new();
    for i in 0..=14 {
        for j in 0..=12 {
            let (x, y) = (-22.0 + 2.0 * f64::from(i), -18.0 + 2.0 * f64::from(j));
            if let Some((u, v)) = tsai_project(x, y)
                && (0.0..768.0).contains(&u)
                && (0.0..576.0).contains(&v)
            {
                img_pts.push(Point2f::new(u as f32, v as f32));
                world_pts.push(Point2f::new(x as f32, y as f32));
            }
        }
    }
    assert!(img_pts.len() >= 20, "enough ground points in view");
    let h: Mat =
        opencv::calib3d::find_homography(&img_pts, &world_pts, &mut Mat::default(), 0, 3.0)
            .unwrap();
    std::array::from_fn(|r| std::array::from_fn(|c| *h.at_2d::<f64>(r as i32, c as i32).unwrap()))
}

#[test]
fn pets_pictures_and_export() {
    let (_keep, dir) = samples_dir();
    let (_d, mut store) = store_with(&[("pets2009", pets_tracks()), ("crossroads", crossroads())]);
    let rt = rt();
    rt.block_on(crosswatch_query::derive(
        &mut store,
        &FormulaParams::default(),
        &mut |_| {},
    ))
    .unwrap();
    let session = rt.block_on(crosswatch_query::open(&store, None)).unwrap();

    // Top-down heat map: every busiest cell (ties included) has the top colour, and
    // nothing else in the plot does.
    let out = dir.join("pets_heatmap.png");
    let r = rt
        .block_on(heatmap_png(
            &session,
            "pets2009",
            None,
            None,
            &out,
            &HeatmapOptions {
                cell_px: 16,
                ..Default::default()
            },
        ))
        .unwrap();
    let img = read_png(&out);
    let b = sql(
        &session,
        "SELECT cell_x, cell_y, sum(users) AS u FROM occupancy_grid WHERE site = 'pets2009' \
         GROUP BY cell_x, cell_y",
    );
    let (cx, cy, u) = (i64s(&b, "cell_x"), i64s(&b, "cell_y"), i64s(&b, "u"));
    let max = u.iter().map(|v| v.unwrap()).max().unwrap();
    let busiest: Vec<(i64, i64)> = (0..u.len())
        .filter(|&k| u[k] == Some(max))
        .map(|k| (cx[k].unwrap(), cy[k].unwrap()))
        .collect();
    let Projection::TopDown(f) = r.projection else {
        panic!()
    };
    let top = ColourMap::Viridis.bgr(1.0);
    for &(x, y) in &busiest {
        assert_eq!(
            px_at(&img, f.pixel(x as f64 + 0.5, y as f64 + 0.5)),
            top,
            "busiest cell ({x}, {y})"
        );
    }
    let bar = r.colour_bar.unwrap();
    let in_plot = pixels_with(&img, top)
        .into_iter()
        .filter(|&(c, _)| c < bar.left_px - 5)
        .count();
    assert_eq!(in_plot, busiest.len() * 16 * 16);
    assert_eq!(bar.max, max as f64);

    // The homography agrees with the ground truth's boxes: the first frame's box
    // bottom centres (gt.txt, frame 1) are where the tracks' first points project.
    let world_from_image = pets_world_from_image();
    let world_from_image = crosswatch_geometry::Homography::from_rows(world_from_image).unwrap();
    let image_from_world = world_from_image.inverse().to_rows();
    let gt = std::fs::read_to_string(shared("pets2009/gt.txt")).unwrap();
    let tracks = pets_tracks();
    let mut errors = Vec::new();
    for l in gt.lines() {
        let v: Vec<f64> = l.split(',').map(|s| s.parse().unwrap()).collect();
        if v[0] != 1.0 {
            continue;
        }
        let id = format!("{}", v[1] as i64);
        let Some(t) = tracks.iter().find(|t| t.source_track_id == id) else {
            continue;
        };
        let p = t.points[0];
        if p.t_s != PETS_START {
            continue;
        }
        let h = image_from_world;
        let w = h[2][0] * p.x_m + h[2][1] * p.y_m + h[2][2];
        let (u, vv) = (
            (h[0][0] * p.x_m + h[0][1] * p.y_m + h[0][2]) / w,
            (h[1][0] * p.x_m + h[1][1] * p.y_m + h[1][2]) / w,
        );
        errors.push((u - (v[2] + v[4] / 2.0)).hypot(vv - (v[3] + v[5])));
    }
    errors.sort_by(f64::total_cmp);
    assert!(errors.len() >= 3);
    assert!(
        errors[errors.len() / 2] < 6.0,
        "median box error {errors:?} px"
    );

    let video = shared("video/vtest.avi");
    let out = dir.join("pets_heatmap_camera.png");
    let r = rt
        .block_on(heatmap_png(
            &session,
            "pets2009",
            None,
            None,
            &out,
            &HeatmapOptions {
                over: Some(CameraView {
                    background: Background::VideoFirstFrame(video.clone()),
                    world_from_image: world_from_image.clone(),
                }),
                ..Default::default()
            },
        ))
        .unwrap();
    assert!(r.items_drawn > 100);
    let img = read_png(&out);
    assert_eq!((img.cols(), img.rows()), (r.width_px, r.height_px));

    let out = dir.join("pets_trajectories.png");
    let r = rt
        .block_on(trajectories_png(
            &session,
            "pets2009",
            &out,
            &Default::default(),
        ))
        .unwrap();
    assert_eq!(r.items_drawn, 19);
    let img = read_png(&out);
    assert!(pixels_with(&img, class_bgr(Pedestrian)).len() > 1000);

    let out = dir.join("pets_trajectories_camera.png");
    let r = rt
        .block_on(trajectories_png(
            &session,
            "pets2009",
            &out,
            &TrajectoryOptions {
                over: Some(CameraView {
                    background: Background::VideoFirstFrame(video),
                    world_from_image,
                }),
                ..Default::default()
            },
        ))
        .unwrap();
    assert_eq!(r.items_drawn, 19);

    // Where pedestrians cross in the synthetic scene (for looking at).
    let out = dir.join("crossroads_heatmap_pedestrians.png");
    rt.block_on(heatmap_png(
        &session,
        "crossroads",
        Some(Pedestrian),
        None,
        &out,
        &HeatmapOptions {
            value: crosswatch_report::HeatValue::Observations,
            colour_map: ColourMap::Inferno,
            ..Default::default()
        },
    ))
    .unwrap();
    read_png(&out);

    let s = rt.block_on(summary(&session, "pets2009", 60.0)).unwrap();
    assert_eq!(s.totals.iter().map(|c| c.users).sum::<u64>(), 19);
    assert_eq!(s.dominant_class, Some(Pedestrian));
    assert_eq!(s.intervals.len(), 2, "113 s from 12:00:00");
    std::fs::write(dir.join("pets_summary.md"), s.to_markdown()).unwrap();
    let g = rt.block_on(geojson(&session, "pets2009", None)).unwrap();
    std::fs::write(dir.join("pets_cells.geojson"), g.to_string()).unwrap();

    // A before/after pair of formula versions for the notebooks.
    let mut p2 = FormulaParams::default();
    p2.set("risk.theta_s", "0.7").unwrap();
    p2.set("pet.distance_m", "1.5").unwrap();
    rt.block_on(crosswatch_query::derive(&mut store, &p2, &mut |_| {}))
        .unwrap();
    let export = dir.join("export");
    std::fs::create_dir_all(&export).unwrap();
    let written = rt
        .block_on(crosswatch_query::export::export_parquet(&store, &export))
        .unwrap();
    // positions, formula_sets and every formula view (no site views here).
    let formula_views =
        crosswatch_query::views::view_names(crosswatch_query::views::ViewKind::Formula);
    assert_eq!(written.len(), 2 + formula_views.len(), "{written:?}");
}

/// Pairs of the PETS scene walking together, measured on the default version: within
/// 2 m of each other for at least 5 s with a mean relative speed below 0.5 m/s.
/// Their instants side by side (within 2 m, relative speed below 0.5 m/s) by pair.
fn walking_together(session: &crosswatch_query::Session) -> BTreeMap<(i64, i64), Vec<i64>> {
    let b = sql(
        session,
        "WITH p AS ( \
           SELECT i.object_a, i.object_b, i.t_s, \
                  sqrt((a.vx_mps - b.vx_mps) * (a.vx_mps - b.vx_mps) + (a.vy_mps - b.vy_mps) * (a.vy_mps - b.vy_mps)) AS rel_mps \
           FROM interactions i \
           JOIN speeds a ON a.object_id = i.object_a AND round(a.t_s * 1000.0) = round(i.t_s * 1000.0) \
           JOIN speeds b ON b.object_id = i.object_b AND round(b.t_s * 1000.0) = round(i.t_s * 1000.0) \
           WHERE i.site = 'pets2009' AND i.distance_m <= 2 AND a.vx_mps IS NOT NULL AND b.vx_mps IS NOT NULL), \
         pairs AS (SELECT object_a, object_b FROM p GROUP BY object_a, object_b \
                   HAVING max(t_s) - min(t_s) >= 5 AND avg(rel_mps) < 0.5) \
         SELECT p.object_a, p.object_b, CAST(round(p.t_s * 1000.0) AS BIGINT) AS t_ms FROM p \
         JOIN pairs ON p.object_a = pairs.object_a AND p.object_b = pairs.object_b \
         WHERE p.rel_mps < 0.5",
    );
    let (a, bb, t) = (i64s(&b, "object_a"), i64s(&b, "object_b"), i64s(&b, "t_ms"));
    let mut out: BTreeMap<(i64, i64), Vec<i64>> = BTreeMap::new();
    for k in 0..a.len() {
        out.entry((a[k].unwrap(), bb[k].unwrap()))
            .or_default()
            .push(t[k].unwrap());
    }
    out
}

/// The observation, and its fix: by default the lowest-TTC table of the PETS
/// summary lists pedestrians walking together (TTC 0 because they walk within the
/// 1.5 m collision distance); with `ttc.approaching_only` it lists no instant of a
/// pair walking together, and the pair that walks side by side all along is gone.
#[test]
fn approaching_only_ttc_keeps_pairs_walking_together_out_of_the_pets_lowest_ttc_table() {
    let (_d, mut store, session) = derived(&[("pets2009", pets_tracks())]);
    let rt = rt();
    let together = walking_together(&session);
    assert!(together.len() >= 2, "{together:?}");
    let all_along = *together
        .iter()
        .max_by_key(|(_, instants)| instants.len())
        .unwrap()
        .0;
    let side_by_side = |e: &crosswatch_report::TtcEvent| {
        together
            .get(&(e.object_a, e.object_b))
            .is_some_and(|t| t.contains(&((e.t_s * 1000.0).round() as i64)))
    };
    let default = rt.block_on(summary(&session, "pets2009", 60.0)).unwrap();
    assert!(
        default.lowest_ttc.iter().any(side_by_side),
        "the default lists a pair walking together: {:?}",
        default.lowest_ttc
    );

    let mut p = FormulaParams::default();
    p.set("ttc.approaching_only", "true").unwrap();
    rt.block_on(crosswatch_query::derive(&mut store, &p, &mut |_| {}))
        .unwrap();
    let session = rt.block_on(crosswatch_query::open(&store, None)).unwrap();
    let approaching = rt.block_on(summary(&session, "pets2009", 60.0)).unwrap();
    assert_eq!(approaching.lowest_ttc.len(), 5, "approaches remain");
    for e in &approaching.lowest_ttc {
        assert!(!side_by_side(e), "walking together: {e:?}");
        assert_ne!((e.object_a, e.object_b), all_along, "{e:?}");
        let closing = e.closing_mps.unwrap();
        assert!(closing >= 0.5, "closing in: {e:?}");
    }
    let md = approaching.to_markdown();
    assert!(md.contains("| closing (m/s) |"), "{md}");
}
