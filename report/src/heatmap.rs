//! The occupancy heat map: cells of the derived grid coloured by how many users (or
//! observations) they hold, top-down with metre axes, or warped onto a camera frame.

use std::path::Path;

use crosswatch_query::Session;
use crosswatch_schema::RoadUserClass;
use opencv::core::{self, Mat, MatTraitConst, Rect, Vector};
use opencv::imgproc;
use serde::{Deserialize, Serialize};

use crate::canvas::{
    self, Align, CameraView, Projection, TITLE_HEIGHT_PX, TopDown, X_AXIS_HEIGHT_PX,
};
use crate::colour::ColourMap;
use crate::data::{self, Grid};
use crate::{Rendered, ReportError, Result};

/// What a heat-map cell counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeatValue {
    /// Distinct road users that were in the cell (the grid's `users`).
    #[default]
    Users,
    /// Position samples in the cell (the grid's `observations`).
    Observations,
}

impl HeatValue {
    fn label(self) -> &'static str {
        match self {
            HeatValue::Users => "users",
            HeatValue::Observations => "observations",
        }
    }
}

/// A rectangle of the ground plane, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Extent {
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
}

impl Extent {
    pub(crate) fn check(&self) -> Result<()> {
        let v = [self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m];
        if v.iter().any(|v| !v.is_finite())
            || self.x_min_m >= self.x_max_m
            || self.y_min_m >= self.y_max_m
        {
            return Err(ReportError::invalid(
                "extent",
                format!("needs finite min < max on both axes, got {self:?}"),
            ));
        }
        Ok(())
    }
}

/// How the heat map looks.
#[derive(Debug)]
pub struct HeatmapOptions {
    /// Side of one grid cell in the top-down picture, px (default 12).
    pub cell_px: u32,
    pub value: HeatValue,
    pub colour_map: ColourMap,
    /// The part of the ground plane shown top-down (snapped outwards to whole cells);
    /// default: every non-empty cell plus one empty cell of margin.
    pub extent_m: Option<Extent>,
    /// Draw over a camera frame instead of top-down: each cell becomes the
    /// quadrilateral its corners project to, blended with the frame.
    pub over: Option<CameraView>,
    /// Opacity of the cells over a camera frame, in (0, 1] (default 0.6).
    pub alpha: f64,
    /// Replaces the generated title.
    pub title: Option<String>,
}

impl Default for HeatmapOptions {
    fn default() -> Self {
        HeatmapOptions {
            cell_px: 12,
            value: HeatValue::Users,
            colour_map: ColourMap::Viridis,
            extent_m: None,
            over: None,
            alpha: 0.6,
            title: None,
        }
    }
}

/// Labels may only hold ASCII (Hershey fonts).
pub(crate) fn ascii(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii() && !c.is_ascii_control() {
                c
            } else {
                '?'
            }
        })
        .collect()
}

/// "1 m", "0.5 m".
fn metres(v: f64) -> String {
    format!("{v} m")
}

/// Renders the occupancy grid of `site` as a PNG at `out`.
///
/// The cells are those of the derived `occupancy_grid` (its `cell_m`) of the
/// session's formula version; with `time_range_s = Some((start, end))` (Unix s,
/// half-open) they are recomputed from `positions` by the same SQL for that range.
/// `class = None` sums every class (an object has one class, so users add up).
/// Each cell's colour is the colour map at (v − min) / (max − min) over the
/// non-empty cells shown; empty cells stay background (white top-down, the frame
/// over a camera). When every cell has the same value, all get the top colour and
/// the colour bar spans 0 … max.
pub async fn heatmap_png(
    session: &Session,
    site: &str,
    class: Option<RoadUserClass>,
    time_range_s: Option<(f64, f64)>,
    out: &Path,
    options: &HeatmapOptions,
) -> Result<Rendered> {
    if options.cell_px == 0 || options.cell_px > 400 {
        return Err(ReportError::invalid(
            "cell_px",
            format!("must be 1…400, got {}", options.cell_px),
        ));
    }
    if !(options.alpha > 0.0 && options.alpha <= 1.0) {
        return Err(ReportError::invalid(
            "alpha",
            format!("must be in (0, 1], got {}", options.alpha),
        ));
    }
    if let Some(e) = &options.extent_m {
        e.check()?;
    }
    let version = data::derived_version(session)?;
    let grid = data::load_grid(session, site, class, time_range_s).await?;
    let values: Vec<((i64, i64), u64)> = grid
        .cells
        .iter()
        .map(|(&k, c)| {
            let v = match options.value {
                HeatValue::Users => c.users.iter().sum(),
                HeatValue::Observations => c.observations.iter().sum(),
            };
            (k, v)
        })
        .filter(|&(_, v)| v > 0)
        .collect();
    if values.is_empty() {
        let what = format!(
            "no occupancy cells{}{}",
            class.map(|c| format!(" for class {c}")).unwrap_or_default(),
            time_range_s
                .map(|(a, b)| format!(" in [{}, {})", data::utc(a), data::utc(b)))
                .unwrap_or_default()
        );
        return Err(data::no_data(session, site, &what).await);
    }

    let class_label = class.map_or("all classes".to_owned(), |c| c.to_string());
    let title = options.title.clone().unwrap_or_else(|| {
        format!(
            "Occupancy: {} per {} cell, {}",
            options.value.label(),
            metres(grid.cell_m),
            class_label
        )
    });
    let range_label = match time_range_s {
        Some((a, b)) => format!("{} to {}", data::utc(a), data::utc(b)),
        None => "all times".to_owned(),
    };
    let subtitle = format!("site {site}, formula v{version}, {range_label}");
    let (title, subtitle) = (ascii(&title), ascii(&subtitle));

    match &options.over {
        None => top_down(&grid, &values, out, options, &title, &subtitle),
        Some(view) => over_camera(&grid, &values, view, out, options, &title, &subtitle),
    }
}

/// The inclusive cell index range shown: the extent snapped outwards, or the data's
/// plus one cell of margin.
fn cell_range(grid: &Grid, values: &[((i64, i64), u64)], extent: Option<&Extent>) -> [i64; 4] {
    match extent {
        Some(e) => {
            let c = grid.cell_m;
            [
                (e.x_min_m / c).floor() as i64,
                ((e.x_max_m / c).ceil() as i64 - 1).max((e.x_min_m / c).floor() as i64),
                (e.y_min_m / c).floor() as i64,
                ((e.y_max_m / c).ceil() as i64 - 1).max((e.y_min_m / c).floor() as i64),
            ]
        }
        None => {
            let xs = values.iter().map(|((x, _), _)| *x);
            let ys = values.iter().map(|((_, y), _)| *y);
            [
                xs.clone().min().unwrap_or(0) - 1,
                xs.max().unwrap_or(0) + 1,
                ys.clone().min().unwrap_or(0) - 1,
                ys.max().unwrap_or(0) + 1,
            ]
        }
    }
}

/// (min, max) of the values shown; min = 0 when they are all equal.
fn value_range(values: &[((i64, i64), u64)]) -> (f64, f64) {
    let lo = values.iter().map(|(_, v)| *v).min().unwrap_or(0) as f64;
    let hi = values.iter().map(|(_, v)| *v).max().unwrap_or(0) as f64;
    if lo == hi { (0.0, hi) } else { (lo, hi) }
}

fn top_down(
    grid: &Grid,
    all_values: &[((i64, i64), u64)],
    out: &Path,
    options: &HeatmapOptions,
    title: &str,
    subtitle: &str,
) -> Result<Rendered> {
    let [cx0, cx1, cy0, cy1] = cell_range(grid, all_values, options.extent_m.as_ref());
    let values: Vec<((i64, i64), u64)> = all_values
        .iter()
        .copied()
        .filter(|((x, y), _)| (cx0..=cx1).contains(x) && (cy0..=cy1).contains(y))
        .collect();
    let n = i64::from(options.cell_px);
    let (ncx, ncy) = (cx1 - cx0 + 1, cy1 - cy0 + 1);
    let too_big = |k: i64| k * n > i64::from(canvas::MAX_SIDE_PX);
    if too_big(ncx) || too_big(ncy) {
        return Err(ReportError::invalid(
            "heat map size",
            format!(
                "{ncx}×{ncy} cells at {n} px per cell exceed {} px per side; \
                 use a smaller cell_px or an extent",
                canvas::MAX_SIDE_PX
            ),
        ));
    }
    let (w, h) = ((ncx * n) as i32, (ncy * n) as i32);
    let c = grid.cell_m;
    let frame_proto = TopDown {
        x_min_m: cx0 as f64 * c,
        y_max_m: (cy1 + 1) as f64 * c,
        px_per_m: n as f64 / c,
        left_px: 0,
        top_px: TITLE_HEIGHT_PX,
        width_px: w,
        height_px: h,
    };
    let left = 16 + canvas::y_axis_width(frame_proto.y_min_m(), frame_proto.y_max_m, h)?;
    let frame = TopDown {
        left_px: left,
        ..frame_proto
    };
    let (min, max) = value_range(&values);
    let bar_h = h.max(160);
    let bar_left = left + w + 28;
    let width = (bar_left + canvas::colour_bar_width(max)?)
        .max(16 + canvas::title_width(title, subtitle)? + 28);
    let height = TITLE_HEIGHT_PX + bar_h + X_AXIS_HEIGHT_PX;
    let mut img = canvas::blank(width, height)?;

    for &((x, y), v) in &values {
        let (col, row) = frame.pixel(x as f64 * c, (y + 1) as f64 * c);
        canvas::fill_rect(
            &mut img,
            col.round() as i32,
            row.round() as i32,
            n as i32,
            n as i32,
            options.colour_map.bgr(canvas::scale_t(v as f64, min, max)),
        )?;
    }
    canvas::draw_axes(&mut img, &frame, false)?;
    let bar = canvas::draw_colour_bar(
        &mut img,
        bar_left,
        frame.top_px,
        bar_h,
        min,
        max,
        options.colour_map,
        options.value.label(),
    )?;
    canvas::draw_title(&mut img, 16, title, subtitle)?;
    canvas::write_png(out, &img)?;
    Ok(Rendered {
        path: out.to_owned(),
        width_px: width,
        height_px: height,
        projection: Projection::TopDown(frame),
        colour_bar: Some(bar),
        items_drawn: values.len(),
    })
}

fn over_camera(
    grid: &Grid,
    values: &[((i64, i64), u64)],
    view: &CameraView,
    out: &Path,
    options: &HeatmapOptions,
    title: &str,
    subtitle: &str,
) -> Result<Rendered> {
    let background = canvas::load_background(&view.background)?;
    let (fw, fh) = (background.cols(), background.rows());
    let in_frame = canvas::camera_projection(view, fw, fh, (0, 0))?;
    let c = grid.cell_m;

    // Only cells whose four corners are in front of the camera and near the frame.
    let mut quads: Vec<(Vector<core::Point>, u64)> = Vec::new();
    for &((x, y), v) in values {
        let corners = [
            (x as f64 * c, y as f64 * c),
            ((x + 1) as f64 * c, y as f64 * c),
            ((x + 1) as f64 * c, (y + 1) as f64 * c),
            (x as f64 * c, (y + 1) as f64 * c),
        ];
        let projected: Option<Vec<(f64, f64)>> = corners
            .iter()
            .map(|&(x, y)| {
                in_frame
                    .pixel(x, y)
                    .filter(|&p| canvas::drawable(p, fw, fh))
            })
            .collect();
        if let Some(p) = projected {
            let inside = p
                .iter()
                .any(|&(u, v)| u >= 0.0 && v >= 0.0 && u < f64::from(fw) && v < f64::from(fh));
            if inside {
                quads.push((p.into_iter().map(canvas::sub_px).collect(), v));
            }
        }
    }
    if quads.is_empty() {
        return Err(ReportError::invalid(
            "camera view",
            "no occupancy cell projects into the background frame; check the homography \
             (it must map image pixels to the site's metres)",
        ));
    }
    let (min, max) = value_range(&quads.iter().map(|(_, v)| ((0, 0), *v)).collect::<Vec<_>>());
    let mut layer = background.try_clone()?;
    for (quad, v) in &quads {
        imgproc::fill_convex_poly(
            &mut layer,
            quad,
            canvas::scalar(options.colour_map.bgr(canvas::scale_t(*v as f64, min, max))),
            imgproc::LINE_8,
            canvas::SHIFT,
        )?;
    }
    let mut blended = Mat::default();
    core::add_weighted(
        &layer,
        options.alpha,
        &background,
        1.0 - options.alpha,
        0.0,
        &mut blended,
        -1,
    )?;

    let bar_h = (fh - 60).max(120);
    let bar_left = fw + 24;
    let opacity = format!("opacity {:.0}%", options.alpha * 100.0);
    let width = (bar_left + canvas::colour_bar_width(max)?)
        .max(bar_left + canvas::text_size(&opacity, canvas::LABEL_SCALE)?.0 + 12)
        .max(16 + canvas::title_width(title, subtitle)? + 28);
    let height = TITLE_HEIGHT_PX + fh.max(bar_h + 40);
    let mut img = canvas::blank(width, height)?;
    {
        let mut roi = Mat::roi_mut(&mut img, Rect::new(0, TITLE_HEIGHT_PX, fw, fh))?;
        blended.copy_to(&mut roi)?;
    }
    let bar = canvas::draw_colour_bar(
        &mut img,
        bar_left,
        TITLE_HEIGHT_PX + 30,
        bar_h,
        min,
        max,
        options.colour_map,
        options.value.label(),
    )?;
    canvas::draw_title(&mut img, 16, title, subtitle)?;
    canvas::text_aligned(
        &mut img,
        &opacity,
        bar_left,
        TITLE_HEIGHT_PX + 30 + bar_h + 24,
        canvas::LABEL_SCALE,
        canvas::INK,
        Align::Left,
    )?;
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
        colour_bar: Some(bar),
        items_drawn: quads.len(),
    })
}
