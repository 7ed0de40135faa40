//! A site geometry drawn over a camera frame: each zone filled and outlined in the
//! colour of its kind with its name, each count line as an arrow from `from` to
//! `to` with an `L` on its left side, and optionally the site's trajectories under
//! them — the picture that shows whether the zones sit on the scene's structure.

use std::path::Path;

use crosswatch_geometry::{SiteGeometry, ZoneKind};
use crosswatch_query::Session;
use opencv::core::{Mat, MatTraitConst, Point, Rect, Vector};
use opencv::imgproc;

use crate::canvas::{self, CameraView, Projection, TITLE_HEIGHT_PX};
use crate::heatmap::ascii;
use crate::trajectories::{TrajectoryOptions, draw_tracks, load_tracks};
use crate::{Rendered, ReportError, Result};

/// BGR colour of a zone kind.
pub fn zone_bgr(kind: ZoneKind) -> [u8; 3] {
    match kind {
        ZoneKind::Approach => [233, 180, 86],   // sky blue
        ZoneKind::Exit => [0, 159, 230],        // orange
        ZoneKind::Crosswalk => [66, 228, 240],  // yellow
        ZoneKind::ConflictArea => [0, 94, 213], // vermilion
    }
}

/// BGR colour of count lines (magenta).
pub const COUNT_LINE_BGR: [u8; 3] = [255, 0, 255];

fn kind_name(kind: ZoneKind) -> &'static str {
    match kind {
        ZoneKind::Approach => "approach",
        ZoneKind::Exit => "exit",
        ZoneKind::Crosswalk => "crosswalk",
        ZoneKind::ConflictArea => "conflict area",
    }
}

/// How the zone picture looks.
#[derive(Debug)]
pub struct ZonesOptions {
    /// Draw the site's trajectories (from the session's `positions`) under the zones.
    pub trajectories: bool,
    /// Opacity of the zone fill, 0–1 (default 0.3).
    pub fill_alpha: f64,
    /// Replaces the generated title.
    pub title: Option<String>,
}

impl Default for ZonesOptions {
    fn default() -> Self {
        ZonesOptions {
            trajectories: false,
            fill_alpha: 0.3,
            title: None,
        }
    }
}

/// Points along a ring (closed) or a segment, every edge cut into 32 pieces, so
/// that straight ground edges are drawn as the camera sees them.
fn densify(points: &[[f64; 2]], closed: bool) -> Vec<[f64; 2]> {
    let n = points.len();
    let edges = if closed { n } else { n.saturating_sub(1) };
    let mut out = Vec::new();
    for i in 0..edges {
        let (a, b) = (points[i], points[(i + 1) % n]);
        for k in 0..32 {
            let f = f64::from(k) / 32.0;
            out.push([a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]);
        }
    }
    if !closed && let Some(&last) = points.last() {
        out.push(last);
    }
    out
}

/// Renders `geometry` over the camera frame of `view` as a PNG at `out`. With
/// `options.trajectories`, `session` must be given: the site's trajectories are
/// drawn first, one pixel wide, in their class colours.
pub async fn zones_png(
    geometry: &SiteGeometry,
    view: &CameraView,
    session: Option<&Session>,
    out: &Path,
    options: &ZonesOptions,
) -> Result<Rendered> {
    if !(0.0..=1.0).contains(&options.fill_alpha) {
        return Err(ReportError::invalid(
            "fill_alpha",
            format!("must be in 0…1, got {}", options.fill_alpha),
        ));
    }
    let mut frame = canvas::load_background(&view.background)?;
    let (fw, fh) = (frame.cols(), frame.rows());
    let in_frame = canvas::camera_projection(view, fw, fh, (0, 0))?;
    let project = |p: [f64; 2]| {
        in_frame
            .pixel(p[0], p[1])
            .filter(|&q| canvas::drawable(q, fw, fh))
    };
    let mut tracks_drawn = 0;
    if options.trajectories {
        let session = session.ok_or_else(|| {
            ReportError::Internal("trajectories requested without a session".into())
        })?;
        let tracks = load_tracks(session, &geometry.site, &TrajectoryOptions::default()).await?;
        tracks_drawn = draw_tracks(&mut frame, &tracks, 1, &|x, y| project([x, y]))?;
    }

    // Fills on a copy, blended; outlines and labels on top.
    let mut overlay = frame.try_clone()?;
    let mut rings: Vec<(usize, Vector<Point>)> = Vec::new();
    for (i, zone) in geometry.zones.iter().enumerate() {
        let projected: Option<Vector<Point>> = densify(&zone.polygon, true)
            .into_iter()
            .map(|p| project(p).map(canvas::sub_px))
            .collect();
        let Some(ring) = projected else {
            continue; // part of the zone lies beyond the horizon: not drawn
        };
        let mut one: Vector<Vector<Point>> = Vector::new();
        one.push(ring.clone());
        imgproc::fill_poly(
            &mut overlay,
            &one,
            canvas::scalar(zone_bgr(zone.kind)),
            imgproc::LINE_AA,
            canvas::SHIFT,
            Point::new(0, 0),
        )?;
        rings.push((i, ring));
    }
    let mut blended = Mat::default();
    opencv::core::add_weighted(
        &overlay,
        options.fill_alpha,
        &frame,
        1.0 - options.fill_alpha,
        0.0,
        &mut blended,
        -1,
    )?;
    let mut frame = blended;
    for (i, ring) in &rings {
        let zone = &geometry.zones[*i];
        let mut one: Vector<Vector<Point>> = Vector::new();
        one.push(ring.clone());
        imgproc::polylines(
            &mut frame,
            &one,
            true,
            canvas::scalar(zone_bgr(zone.kind)),
            2,
            imgproc::LINE_AA,
            canvas::SHIFT,
        )?;
    }
    for (i, _) in &rings {
        let zone = &geometry.zones[*i];
        let n = zone.polygon.len() as f64;
        let c = zone
            .polygon
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
        if let Some(p) = project(c) {
            halo_text(&mut frame, &ascii(&zone.name), p, zone_bgr(zone.kind))?;
        }
    }
    for line in &geometry.count_lines {
        let (Some(a), Some(b)) = (project(line.from), project(line.to)) else {
            continue;
        };
        imgproc::arrowed_line(
            &mut frame,
            canvas::sub_px(a),
            canvas::sub_px(b),
            canvas::scalar(COUNT_LINE_BGR),
            2,
            imgproc::LINE_AA,
            canvas::SHIFT,
            0.15,
        )?;
        // `L` one metre to the line's left of its midpoint.
        let d = [line.to[0] - line.from[0], line.to[1] - line.from[1]];
        let l = d[0].hypot(d[1]);
        let mid = [
            (line.from[0] + line.to[0]) / 2.0,
            (line.from[1] + line.to[1]) / 2.0,
        ];
        if let Some(p) = project([mid[0] - d[1] / l, mid[1] + d[0] / l]) {
            halo_text(&mut frame, "L", p, COUNT_LINE_BGR)?;
        }
        if let Some(p) = project(mid) {
            halo_text(&mut frame, &ascii(&line.name), p, COUNT_LINE_BGR)?;
        }
    }

    let mut legend: Vec<([u8; 3], String)> = Vec::new();
    for kind in [
        ZoneKind::Approach,
        ZoneKind::Exit,
        ZoneKind::Crosswalk,
        ZoneKind::ConflictArea,
    ] {
        let n = geometry.zones.iter().filter(|z| z.kind == kind).count();
        if n > 0 {
            legend.push((zone_bgr(kind), format!("{} ({n})", kind_name(kind))));
        }
    }
    if !geometry.count_lines.is_empty() {
        legend.push((
            COUNT_LINE_BGR,
            format!("count line ({})", geometry.count_lines.len()),
        ));
    }
    let title = ascii(&options.title.clone().unwrap_or_else(|| {
        format!(
            "Site geometry: {} zones, {} count lines",
            geometry.zones.len(),
            geometry.count_lines.len()
        )
    }));
    let subtitle = ascii(&format!(
        "site {}{}; count lines point from `from` to `to`, L marks their left side",
        geometry.site,
        if options.trajectories {
            format!(", {tracks_drawn} trajectories")
        } else {
            String::new()
        }
    ));
    let (legend_size, _) = canvas::legend_size(&legend)?;
    let legend_left = fw + 20;
    let width = (legend_left + legend_size.width + 16)
        .max(16 + canvas::title_width(&title, &subtitle)? + 28);
    let height = TITLE_HEIGHT_PX + fh.max(legend_size.height);
    let mut img = canvas::blank(width, height)?;
    {
        let mut roi = Mat::roi_mut(&mut img, Rect::new(0, TITLE_HEIGHT_PX, fw, fh))?;
        frame.copy_to(&mut roi)?;
    }
    canvas::draw_legend(&mut img, legend_left, TITLE_HEIGHT_PX, &legend)?;
    canvas::draw_title(&mut img, 16, &title, &subtitle)?;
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
        items_drawn: rings.len(),
    })
}

/// A label centred on `p`, dark-outlined so that it reads on any background.
fn halo_text(img: &mut Mat, s: &str, p: (f64, f64), bgr: [u8; 3]) -> Result<()> {
    let (w, h) = canvas::text_size(s, canvas::LABEL_SCALE)?;
    let org = Point::new(p.0 as i32 - w / 2, p.1 as i32 + h / 2);
    for (colour, thickness) in [([20, 20, 20], 4), (bgr, 1)] {
        imgproc::put_text(
            img,
            s,
            org,
            canvas::FONT,
            canvas::LABEL_SCALE,
            canvas::scalar(colour),
            thickness,
            imgproc::LINE_AA,
            false,
        )?;
    }
    Ok(())
}
