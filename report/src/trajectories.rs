//! Every object's trajectory, coloured by class, top-down with metre axes or over a
//! camera frame.

use std::path::Path;

use crosswatch_query::Session;
use crosswatch_schema::{ObjectKey, RoadUserClass};
use opencv::core::{Mat, MatTraitConst, Point, Rect, ToInputOutputArray, Vector};
use opencv::imgproc;

use crate::canvas::{self, CameraView, Projection, TITLE_HEIGHT_PX, TopDown, X_AXIS_HEIGHT_PX};
use crate::colour::class_bgr;
use crate::data::{self, quote};
use crate::heatmap::{Extent, ascii};
use crate::{Rendered, ReportError, Result};

/// Consecutive samples of one object further apart in time than this are not joined.
pub const MAX_GAP_S: f64 = 5.0;

/// How the trajectory picture looks.
#[derive(Debug)]
pub struct TrajectoryOptions {
    /// Scale of the top-down picture; default: the larger side of the extent spans 900 px.
    pub px_per_m: Option<f64>,
    /// The ground shown top-down; default: every position plus a 1 m margin.
    pub extent_m: Option<Extent>,
    /// Only this class (default: all).
    pub class: Option<RoadUserClass>,
    /// Only positions in [start, end), Unix seconds.
    pub time_range_s: Option<(f64, f64)>,
    /// Draw over a camera frame instead of top-down.
    pub over: Option<CameraView>,
    /// Line width, px (default 2).
    pub line_px: i32,
    /// Replaces the generated title.
    pub title: Option<String>,
}

impl Default for TrajectoryOptions {
    fn default() -> Self {
        TrajectoryOptions {
            px_per_m: None,
            extent_m: None,
            class: None,
            time_range_s: None,
            over: None,
            line_px: 2,
            title: None,
        }
    }
}

pub(crate) struct Track {
    class: RoadUserClass,
    points: Vec<(f64, f64, f64)>,
}

/// Draw order: heavy vehicles first, pedestrians last (on top).
const DRAW_ORDER: [RoadUserClass; 4] = [
    RoadUserClass::HeavyVehicle,
    RoadUserClass::Vehicle,
    RoadUserClass::Cyclist,
    RoadUserClass::Pedestrian,
];

pub(crate) async fn load_tracks(
    session: &Session,
    site: &str,
    options: &TrajectoryOptions,
) -> Result<Vec<Track>> {
    let mut filter = format!("site = {}", quote(site));
    if let Some(c) = options.class {
        filter.push_str(&format!(" AND class = {}", quote(c.as_str())));
    }
    if let Some((a, b)) = options.time_range_s {
        if !(a.is_finite() && b.is_finite() && a < b) {
            return Err(ReportError::invalid(
                "time range",
                format!("needs finite start < end (Unix seconds), got [{a}, {b})"),
            ));
        }
        filter.push_str(&format!(
            " AND t_s >= {} AND t_s < {}",
            data::lit(a),
            data::lit(b)
        ));
    }
    let batches = data::sql(
        session,
        &format!(
            "SELECT object_id, coalesce(run_key, '') AS run_key, class, t_s, x_m, y_m \
             FROM positions WHERE {filter} ORDER BY run_key, object_id, t_s"
        ),
    )
    .await?;
    // An object is its run key and id (`ObjectKey`): each writer's log numbers its own.
    let ids = data::i64s_nn(&batches, "object_id")?;
    let runs: Vec<String> = data::strs(&batches, "run_key")?
        .into_iter()
        .map(Option::unwrap_or_default)
        .collect();
    let classes = data::classes(&batches, "class")?;
    let ts = data::f64s_nn(&batches, "t_s")?;
    let xs = data::f64s_nn(&batches, "x_m")?;
    let ys = data::f64s_nn(&batches, "y_m")?;
    let mut tracks: Vec<Track> = Vec::new();
    let mut last_id: Option<ObjectKey<'_>> = None;
    for i in 0..ids.len() {
        let id = ObjectKey {
            run_key: runs[i].as_str(),
            object_id: ids[i],
        };
        if last_id != Some(id) {
            tracks.push(Track {
                class: classes[i],
                points: Vec::new(),
            });
            last_id = Some(id);
        }
        if let Some(t) = tracks.last_mut() {
            t.points.push((ts[i], xs[i], ys[i]));
        }
    }
    Ok(tracks)
}

/// Renders every trajectory of `site` as a PNG at `out`: one polyline per object
/// through its positions in time order (broken where samples are more than
/// [`MAX_GAP_S`] apart or, over a camera, beyond the horizon), a dot at its last
/// position, coloured by class ([`crate::class_rgb`]); a legend counts objects per
/// class.
pub async fn trajectories_png(
    session: &Session,
    site: &str,
    out: &Path,
    options: &TrajectoryOptions,
) -> Result<Rendered> {
    if !(1..=20).contains(&options.line_px) {
        return Err(ReportError::invalid(
            "line_px",
            format!("must be 1…20, got {}", options.line_px),
        ));
    }
    if let Some(p) = options.px_per_m
        && !(p.is_finite() && p > 0.0)
    {
        return Err(ReportError::invalid(
            "px_per_m",
            format!("must be positive, got {p}"),
        ));
    }
    if let Some(e) = &options.extent_m {
        e.check()?;
    }
    let tracks = load_tracks(session, site, options).await?;
    if tracks.is_empty() {
        return Err(data::no_data(session, site, "no positions to draw").await);
    }
    let mut per_class = [0usize; 4];
    for t in &tracks {
        per_class[data::class_index(t.class)] += 1;
    }
    let legend: Vec<([u8; 3], String)> = RoadUserClass::ALL
        .iter()
        .filter(|&&c| per_class[data::class_index(c)] > 0)
        .map(|&c| {
            (
                class_bgr(c),
                format!("{c} ({})", per_class[data::class_index(c)]),
            )
        })
        .collect();
    let title = ascii(
        &options
            .title
            .clone()
            .unwrap_or_else(|| format!("Trajectories: {} objects", tracks.len())),
    );
    let range_label = match options.time_range_s {
        Some((a, b)) => format!("{} to {}", data::utc(a), data::utc(b)),
        None => "all times".to_owned(),
    };
    let subtitle = ascii(&format!(
        "site {site}, {range_label}; a dot marks each last position"
    ));
    match &options.over {
        None => top_down(&tracks, &legend, out, options, &title, &subtitle),
        Some(view) => over_camera(&tracks, &legend, view, out, options, &title, &subtitle),
    }
}

/// Draws the tracks through `project` (None: not drawable).
pub(crate) fn draw_tracks(
    img: &mut impl ToInputOutputArray,
    tracks: &[Track],
    line_px: i32,
    project: &dyn Fn(f64, f64) -> Option<(f64, f64)>,
) -> Result<usize> {
    let mut drawn = 0;
    for class in DRAW_ORDER {
        let colour = canvas::scalar(class_bgr(class));
        for t in tracks.iter().filter(|t| t.class == class) {
            let mut pieces: Vector<Vector<Point>> = Vector::new();
            let mut piece: Vector<Point> = Vector::new();
            let mut last_t = f64::NEG_INFINITY;
            for &(ts, x, y) in &t.points {
                let p = project(x, y);
                if p.is_none() || ts - last_t > MAX_GAP_S {
                    if piece.len() > 1 {
                        pieces.push(std::mem::take(&mut piece));
                    }
                    piece.clear();
                }
                if let Some(p) = p {
                    piece.push(canvas::sub_px(p));
                }
                last_t = ts;
            }
            if piece.len() > 1 {
                pieces.push(piece);
            }
            if !pieces.is_empty() {
                imgproc::polylines(
                    img,
                    &pieces,
                    false,
                    colour,
                    line_px,
                    imgproc::LINE_AA,
                    canvas::SHIFT,
                )?;
                drawn += 1;
            }
            if let Some(&(_, x, y)) = t.points.last()
                && let Some(p) = project(x, y)
            {
                imgproc::circle(
                    img,
                    canvas::sub_px(p),
                    (line_px + 2) << canvas::SHIFT,
                    colour,
                    imgproc::FILLED,
                    imgproc::LINE_AA,
                    canvas::SHIFT,
                )?;
            }
        }
    }
    Ok(drawn)
}

fn top_down(
    tracks: &[Track],
    legend: &[([u8; 3], String)],
    out: &Path,
    options: &TrajectoryOptions,
    title: &str,
    subtitle: &str,
) -> Result<Rendered> {
    let extent = match options.extent_m {
        Some(e) => e,
        None => {
            let pts = tracks.iter().flat_map(|t| t.points.iter());
            let (mut x0, mut x1, mut y0, mut y1) = (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            );
            for &(_, x, y) in pts {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
            // At least 10 m across, whole metres, 1 m margin.
            let grow = |lo: f64, hi: f64| {
                let pad = ((10.0 - (hi - lo)) / 2.0).max(0.0) + 1.0;
                ((lo - pad).floor(), (hi + pad).ceil())
            };
            let (x0, x1) = grow(x0, x1);
            let (y0, y1) = grow(y0, y1);
            Extent {
                x_min_m: x0,
                x_max_m: x1,
                y_min_m: y0,
                y_max_m: y1,
            }
        }
    };
    let (wm, hm) = (
        extent.x_max_m - extent.x_min_m,
        extent.y_max_m - extent.y_min_m,
    );
    let ppm = options.px_per_m.unwrap_or(900.0 / wm.max(hm));
    let (w, h) = ((wm * ppm).round(), (hm * ppm).round());
    if w > f64::from(canvas::MAX_SIDE_PX) || h > f64::from(canvas::MAX_SIDE_PX) {
        return Err(ReportError::invalid(
            "trajectory picture size",
            format!(
                "{w}×{h} px exceeds {} px per side; use a smaller px_per_m or extent",
                canvas::MAX_SIDE_PX
            ),
        ));
    }
    let (w, h) = ((w as i32).max(1), (h as i32).max(1));
    let left = 16 + canvas::y_axis_width(extent.y_min_m, extent.y_max_m, h)?;
    let frame = TopDown {
        x_min_m: extent.x_min_m,
        y_max_m: extent.y_max_m,
        px_per_m: ppm,
        left_px: left,
        top_px: TITLE_HEIGHT_PX,
        width_px: w,
        height_px: h,
    };
    let (legend_size, _) = canvas::legend_size(legend)?;
    let legend_left = left + w + 20;
    let width =
        (legend_left + legend_size.width + 16).max(16 + canvas::title_width(title, subtitle)? + 28);
    let height = TITLE_HEIGHT_PX + h.max(legend_size.height) + X_AXIS_HEIGHT_PX;
    let mut img = canvas::blank(width, height)?;
    canvas::draw_axes(&mut img, &frame, true)?;
    let drawn = {
        // Clip drawing to the plot area.
        let mut plot = Mat::roi_mut(&mut img, Rect::new(left, TITLE_HEIGHT_PX, w, h))?;
        let shifted = TopDown {
            left_px: 0,
            top_px: 0,
            ..frame
        };
        draw_tracks(&mut plot, tracks, options.line_px, &|x, y| {
            Some(shifted.pixel(x, y))
        })?
    };
    canvas::draw_legend(&mut img, legend_left, TITLE_HEIGHT_PX, legend)?;
    canvas::draw_title(&mut img, 16, title, subtitle)?;
    canvas::write_png(out, &img)?;
    Ok(Rendered {
        path: out.to_owned(),
        width_px: width,
        height_px: height,
        projection: Projection::TopDown(frame),
        colour_bar: None,
        items_drawn: drawn,
    })
}

fn over_camera(
    tracks: &[Track],
    legend: &[([u8; 3], String)],
    view: &CameraView,
    out: &Path,
    options: &TrajectoryOptions,
    title: &str,
    subtitle: &str,
) -> Result<Rendered> {
    let mut frame_img = canvas::load_background(&view.background)?;
    let (fw, fh) = (frame_img.cols(), frame_img.rows());
    let in_frame = canvas::camera_projection(view, fw, fh, (0, 0))?;
    let drawn = draw_tracks(&mut frame_img, tracks, options.line_px, &|x, y| {
        in_frame
            .pixel(x, y)
            .filter(|&p| canvas::drawable(p, fw, fh))
    })?;
    let (legend_size, _) = canvas::legend_size(legend)?;
    let legend_left = fw + 20;
    let width =
        (legend_left + legend_size.width + 16).max(16 + canvas::title_width(title, subtitle)? + 28);
    let height = TITLE_HEIGHT_PX + fh.max(legend_size.height);
    let mut img = canvas::blank(width, height)?;
    {
        let mut roi = Mat::roi_mut(&mut img, Rect::new(0, TITLE_HEIGHT_PX, fw, fh))?;
        frame_img.copy_to(&mut roi)?;
    }
    canvas::draw_legend(&mut img, legend_left, TITLE_HEIGHT_PX, legend)?;
    canvas::draw_title(&mut img, 16, title, subtitle)?;
    canvas::write_png(out, &img)?;
    let Projection::Camera {
        image_from_world, ..
    } = in_frame
    else {
        return Err(ReportError::Internal("camera projection expected".into()));
    };
    Ok(Rendered {
        path: out.to_owned(),
        width_px: width,
        height_px: height,
        projection: Projection::Camera {
            image_from_world,
            offset_px: (0, TITLE_HEIGHT_PX),
            frame_width_px: fw,
            frame_height_px: fh,
        },
        colour_bar: None,
        items_drawn: drawn,
    })
}
