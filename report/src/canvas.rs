//! Drawing shared by the pictures: the top-down plot frame with metre axes, the
//! camera view through a homography, text, the colour bar, the legend, PNG output.
//!
//! Pixel convention: pixel (col, row) covers [col, col + 1) × [row, row + 1) of the
//! continuous image plane; [`Projection::pixel`] returns continuous coordinates.

use std::path::{Path, PathBuf};

use crosswatch_geometry::{CameraFile, GroundMapper, Homography};
use opencv::core::{CV_8U, CV_8UC3, Mat, MatTraitConst, Point, Rect, Scalar, Size, Vector};
use opencv::videoio::{self, VideoCapture, VideoCaptureTrait, VideoCaptureTraitConst};
use opencv::{imgcodecs, imgproc};
use serde::Serialize;

use crate::colour::ColourMap;
use crate::{ReportError, Result};

/// Hershey font of every label.
pub(crate) const FONT: i32 = imgproc::FONT_HERSHEY_SIMPLEX;
/// Font scales (Hershey simplex is ≈ 22 px tall at scale 1).
pub(crate) const TITLE_SCALE: f64 = 0.62;
pub(crate) const LABEL_SCALE: f64 = 0.45;
/// Largest picture the report draws, per side.
pub(crate) const MAX_SIDE_PX: i32 = 8000;

pub(crate) const WHITE: [u8; 3] = [255, 255, 255];
pub(crate) const INK: [u8; 3] = [40, 40, 40];
pub(crate) const FRAME: [u8; 3] = [90, 90, 90];
pub(crate) const GRID: [u8; 3] = [225, 225, 225];

/// An OpenCV colour from BGR bytes.
pub(crate) fn scalar(bgr: [u8; 3]) -> Scalar {
    Scalar::new(f64::from(bgr[0]), f64::from(bgr[1]), f64::from(bgr[2]), 0.0)
}

/// A white BGR canvas.
pub(crate) fn blank(width_px: i32, height_px: i32) -> Result<Mat> {
    check_size(width_px, height_px)?;
    Ok(Mat::new_rows_cols_with_default(
        height_px,
        width_px,
        CV_8UC3,
        scalar(WHITE),
    )?)
}

pub(crate) fn check_size(width_px: i32, height_px: i32) -> Result<()> {
    if width_px <= 0 || height_px <= 0 || width_px > MAX_SIDE_PX || height_px > MAX_SIDE_PX {
        return Err(ReportError::invalid(
            "picture size",
            format!(
                "{width_px}×{height_px} px is outside 1…{MAX_SIDE_PX} px per side; \
                 use fewer pixels per cell/metre or a smaller extent"
            ),
        ));
    }
    Ok(())
}

/// (width, height above the baseline) of a label.
pub(crate) fn text_size(text: &str, scale: f64) -> Result<(i32, i32)> {
    let mut baseline = 0;
    let s = imgproc::get_text_size(text, FONT, scale, 1, &mut baseline)?;
    Ok((s.width, s.height))
}

/// Draws a label with its baseline's left end at (x, y).
pub(crate) fn text(img: &mut Mat, s: &str, x: i32, y: i32, scale: f64, bgr: [u8; 3]) -> Result<()> {
    imgproc::put_text(
        img,
        s,
        Point::new(x, y),
        FONT,
        scale,
        scalar(bgr),
        1,
        imgproc::LINE_AA,
        false,
    )?;
    Ok(())
}

/// Where a label goes relative to its anchor.
#[derive(Clone, Copy)]
pub(crate) enum Align {
    Left,
    Centre,
    Right,
}

pub(crate) fn text_aligned(
    img: &mut Mat,
    s: &str,
    x: i32,
    y: i32,
    scale: f64,
    bgr: [u8; 3],
    align: Align,
) -> Result<()> {
    let (w, _) = text_size(s, scale)?;
    let x = match align {
        Align::Left => x,
        Align::Centre => x - w / 2,
        Align::Right => x - w,
    };
    text(img, s, x, y, scale, bgr)
}

pub(crate) fn line(img: &mut Mat, a: (i32, i32), b: (i32, i32), bgr: [u8; 3]) -> Result<()> {
    imgproc::line(
        img,
        Point::new(a.0, a.1),
        Point::new(b.0, b.1),
        scalar(bgr),
        1,
        imgproc::LINE_8,
        0,
    )?;
    Ok(())
}

/// Fills the pixels [x, x + w) × [y, y + h).
pub(crate) fn fill_rect(img: &mut Mat, x: i32, y: i32, w: i32, h: i32, bgr: [u8; 3]) -> Result<()> {
    if w > 0 && h > 0 {
        imgproc::rectangle(
            img,
            Rect::new(x, y, w, h),
            scalar(bgr),
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )?;
    }
    Ok(())
}

/// A one-pixel outline just outside the pixels [x, x + w) × [y, y + h).
pub(crate) fn outline(img: &mut Mat, x: i32, y: i32, w: i32, h: i32, bgr: [u8; 3]) -> Result<()> {
    imgproc::rectangle(
        img,
        Rect::new(x - 1, y - 1, w + 2, h + 2),
        scalar(bgr),
        1,
        imgproc::LINE_8,
        0,
    )?;
    Ok(())
}

/// Step of "nice" ticks (1, 2 or 5 × 10ᵏ) giving at most `max_ticks` over `range`.
pub(crate) fn nice_step(range: f64, max_ticks: usize) -> f64 {
    let max_ticks = max_ticks.max(1) as f64;
    if !(range.is_finite() && range > 0.0) {
        return 1.0;
    }
    let raw = range / max_ticks;
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * mag >= raw {
            return m * mag;
        }
    }
    10.0 * mag
}

/// Multiples of `step` in [lo, hi].
pub(crate) fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut k = (lo / step - 1e-9).ceil();
    while k * step <= hi + step * 1e-9 && out.len() < 1000 {
        out.push(k * step);
        k += 1.0;
    }
    out
}

/// A tick label with as many decimals as the step needs.
pub(crate) fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
    format!("{v:.decimals$}")
}

/// A north-up ("+y up") metric plot area inside a picture.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TopDown {
    /// World x at the plot's left edge, m.
    pub x_min_m: f64,
    /// World y at the plot's top edge, m.
    pub y_max_m: f64,
    pub px_per_m: f64,
    /// The plot's pixels are [left_px, left_px + width_px) × [top_px, top_px + height_px).
    pub left_px: i32,
    pub top_px: i32,
    pub width_px: i32,
    pub height_px: i32,
}

impl TopDown {
    /// Continuous picture coordinates (col, row) of a ground point.
    pub fn pixel(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        (
            f64::from(self.left_px) + (x_m - self.x_min_m) * self.px_per_m,
            f64::from(self.top_px) + (self.y_max_m - y_m) * self.px_per_m,
        )
    }

    pub fn x_max_m(&self) -> f64 {
        self.x_min_m + f64::from(self.width_px) / self.px_per_m
    }

    pub fn y_min_m(&self) -> f64 {
        self.y_max_m - f64::from(self.height_px) / self.px_per_m
    }
}

/// How ground points map to the picture.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Projection {
    /// A top-down metric plot, +y up.
    TopDown(TopDown),
    /// A camera frame: `image_from_world` (the inverse of the given homography,
    /// scaled so that ground points in view have w > 0), then shifted by the
    /// frame's offset in the picture.
    Camera {
        image_from_world: [[f64; 3]; 3],
        offset_px: (i32, i32),
        frame_width_px: i32,
        frame_height_px: i32,
    },
}

impl Projection {
    /// Continuous picture coordinates of a ground point; None for a point at or
    /// beyond the camera's horizon.
    pub fn pixel(&self, x_m: f64, y_m: f64) -> Option<(f64, f64)> {
        match self {
            Projection::TopDown(f) => Some(f.pixel(x_m, y_m)),
            Projection::Camera {
                image_from_world,
                offset_px,
                ..
            } => apply_homography(image_from_world, x_m, y_m)
                .map(|(u, v)| (u + f64::from(offset_px.0), v + f64::from(offset_px.1))),
        }
    }
}

/// The camera frame a picture can be drawn over.
#[derive(Debug)]
pub struct CameraView {
    pub background: Background,
    /// Image pixels (u right, v down, of the background) to the site's ground plane
    /// in metres: (x, y, w)ᵀ = H·(u, v, 1)ᵀ.
    pub world_from_image: Homography,
}

impl CameraView {
    /// The view of the camera of `camera_file` over `background` (an image, or a video
    /// whose first frame is used): its homography, or, for a full camera model, one
    /// fitted to the model on a grid over the lower three quarters of the frame.
    pub fn of_camera_file(camera_file: &Path, background: &Path) -> Result<CameraView> {
        let file = CameraFile::load(camera_file)?;
        let world_from_image = match &file.mapper {
            GroundMapper::Homography(h) => h.clone(),
            mapper => {
                let (w, h) = (f64::from(file.width_px), f64::from(file.height_px));
                let (mut px, mut m) = (Vec::new(), Vec::new());
                for i in 0..=8 {
                    for j in 0..=6 {
                        let p = [
                            w * f64::from(i) / 8.0,
                            h * (0.25 + 0.75 * f64::from(j) / 6.0),
                        ];
                        if let Ok(g) = mapper.pixel_to_ground(p) {
                            px.push(p);
                            m.push(g);
                        }
                    }
                }
                Homography::fit_dlt(&px, &m).map_err(|e| {
                    ReportError::invalid(
                        camera_file.display().to_string(),
                        format!("cannot fit a ground homography: {e}"),
                    )
                })?
            }
        };
        let is_video = background.extension().is_some_and(|e| {
            ["avi", "mp4", "mkv", "mov"].contains(&e.to_string_lossy().to_lowercase().as_str())
        });
        let background = if is_video {
            Background::VideoFirstFrame(background.to_owned())
        } else {
            Background::Image(background.to_owned())
        };
        Ok(CameraView {
            background,
            world_from_image,
        })
    }
}

/// A background picture.
#[derive(Debug)]
pub enum Background {
    /// An image file OpenCV can read (PNG, JPEG …).
    Image(PathBuf),
    /// The first frame of a video file.
    VideoFirstFrame(PathBuf),
    /// A picture in memory: 8-bit, 1, 3 (BGR) or 4 (BGRA) channels.
    Mat(Mat),
}

/// `path` opened as a video (OpenCV's FFmpeg backend); errors name the file.
pub(crate) fn open_video(path: &Path) -> Result<VideoCapture> {
    if !path.is_file() {
        return Err(ReportError::image(path, "no such video file"));
    }
    let name = utf8_name(path)?;
    let cap = VideoCapture::from_file(name, videoio::CAP_FFMPEG)
        .map_err(|e| ReportError::image(path, format!("cannot open as video: {e}")))?;
    if !cap.is_opened()? {
        return Err(ReportError::image(path, "cannot open as video"));
    }
    Ok(cap)
}

/// A path as the UTF-8 text OpenCV takes.
pub(crate) fn utf8_name(path: &Path) -> Result<&str> {
    path.to_str()
        .ok_or_else(|| ReportError::image(path, "path is not valid UTF-8 (OpenCV needs UTF-8)"))
}

/// The first frame of a video, BGR.
pub fn first_video_frame(path: &Path) -> Result<Mat> {
    let mut cap = open_video(path)?;
    let mut frame = Mat::default();
    if !cap.read(&mut frame)? || frame.empty() {
        return Err(ReportError::image(path, "video has no decodable frame"));
    }
    Ok(frame)
}

/// The background as an 8-bit BGR picture.
pub(crate) fn load_background(b: &Background) -> Result<Mat> {
    let (mat, what) = match b {
        Background::Image(p) => {
            if !p.is_file() {
                return Err(ReportError::image(p, "no such image file"));
            }
            let m = imgcodecs::imread(p.as_os_str(), imgcodecs::IMREAD_COLOR)
                .map_err(|e| ReportError::image(p, format!("cannot read as an image: {e}")))?;
            if m.empty() {
                return Err(ReportError::image(p, "cannot read as an image"));
            }
            (m, p.display().to_string())
        }
        Background::VideoFirstFrame(p) => (first_video_frame(p)?, p.display().to_string()),
        Background::Mat(m) => (m.try_clone()?, "background picture".to_owned()),
    };
    if mat.empty() || mat.depth() != CV_8U {
        return Err(ReportError::image(
            what,
            "background must be a non-empty 8-bit picture",
        ));
    }
    let code = match mat.channels() {
        3 => return Ok(mat),
        1 => imgproc::COLOR_GRAY2BGR,
        4 => imgproc::COLOR_BGRA2BGR,
        n => {
            return Err(ReportError::image(
                what,
                format!("background has {n} channels (need 1, 3 or 4)"),
            ));
        }
    };
    let mut bgr = Mat::default();
    imgproc::cvt_color(&mat, &mut bgr, code, 0)?;
    Ok(bgr)
}

/// H·(x, y, 1) dehomogenised; None when w ≤ 1e-12 (at or beyond the horizon).
pub(crate) fn apply_homography(h: &[[f64; 3]; 3], x: f64, y: f64) -> Option<(f64, f64)> {
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    if w.is_nan() || w <= 1e-12 {
        return None;
    }
    let u = (h[0][0] * x + h[0][1] * y + h[0][2]) / w;
    let v = (h[1][0] * x + h[1][1] * y + h[1][2]) / w;
    (u.is_finite() && v.is_finite()).then_some((u, v))
}

/// The camera projection of a view over a `width`×`height` frame: the inverse of
/// `world_from_image`, signed so that the ground point seen at the frame's centre
/// has w > 0 (a homography is defined only up to scale, sign included).
pub(crate) fn camera_projection(
    view: &CameraView,
    frame_width_px: i32,
    frame_height_px: i32,
    offset_px: (i32, i32),
) -> Result<Projection> {
    let h = &view.world_from_image.to_rows();
    let mut inv = view.world_from_image.inverse().to_rows();
    let (cu, cv) = (
        f64::from(frame_width_px) / 2.0,
        f64::from(frame_height_px) / 2.0,
    );
    let w = h[2][0] * cu + h[2][1] * cv + h[2][2];
    if w.abs() < 1e-12 {
        return Err(ReportError::invalid(
            "world_from_image homography",
            "maps the frame's centre to infinity (it must look at the ground plane)",
        ));
    }
    let (x, y) = (
        (h[0][0] * cu + h[0][1] * cv + h[0][2]) / w,
        (h[1][0] * cu + h[1][1] * cv + h[1][2]) / w,
    );
    if inv[2][0] * x + inv[2][1] * y + inv[2][2] < 0.0 {
        for row in &mut inv {
            for v in row.iter_mut() {
                *v = -*v;
            }
        }
    }
    Ok(Projection::Camera {
        image_from_world: inv,
        offset_px,
        frame_width_px,
        frame_height_px,
    })
}

/// Whether a projected point is near enough to the picture to draw (OpenCV's
/// integer coordinates would overflow far beyond it).
pub(crate) fn drawable(p: (f64, f64), width_px: i32, height_px: i32) -> bool {
    let m = 4.0 * f64::from(width_px.max(height_px));
    p.0 > -m && p.1 > -m && p.0 < f64::from(width_px) + m && p.1 < f64::from(height_px) + m
}

/// Sub-pixel bits of polygon and polyline coordinates.
pub(crate) const SHIFT: i32 = 4;

/// A continuous picture coordinate as an OpenCV point with [`SHIFT`] fractional
/// bits (pixel centres are at +0.5).
pub(crate) fn sub_px(p: (f64, f64)) -> Point {
    let s = f64::from(1 << SHIFT);
    Point::new(
        ((p.0 - 0.5) * s).round() as i32,
        ((p.1 - 0.5) * s).round() as i32,
    )
}

/// Draws metre axes around a top-down plot: frame, ticks, labels, optional grid
/// lines (drawn first, under everything else in the plot).
pub(crate) fn draw_axes(img: &mut Mat, f: &TopDown, grid: bool) -> Result<()> {
    let (left, top, w, h) = (f.left_px, f.top_px, f.width_px, f.height_px);
    let x_step = nice_step(f.x_max_m() - f.x_min_m, (w / 70).max(2) as usize);
    let y_step = nice_step(f.y_max_m - f.y_min_m(), (h / 40).max(2) as usize);
    let xs = ticks(f.x_min_m, f.x_max_m(), x_step);
    let ys = ticks(f.y_min_m(), f.y_max_m, y_step);
    let (_, th) = text_size("0", LABEL_SCALE)?;
    if grid {
        for &x in &xs {
            let c = f.pixel(x, 0.0).0.round() as i32;
            if c > left && c < left + w {
                line(img, (c, top), (c, top + h - 1), GRID)?;
            }
        }
        for &y in &ys {
            let r = f.pixel(0.0, y).1.round() as i32;
            if r > top && r < top + h {
                line(img, (left, r), (left + w - 1, r), GRID)?;
            }
        }
    }
    outline(img, left, top, w, h, FRAME)?;
    for &x in &xs {
        let c = (f.pixel(x, 0.0).0.round() as i32).clamp(left - 1, left + w);
        line(img, (c, top + h), (c, top + h + 5), FRAME)?;
        text_aligned(
            img,
            &tick_label(x, x_step),
            c,
            top + h + 9 + th,
            LABEL_SCALE,
            INK,
            Align::Centre,
        )?;
    }
    for &y in &ys {
        let r = (f.pixel(0.0, y).1.round() as i32).clamp(top - 1, top + h);
        line(img, (left - 6, r), (left - 1, r), FRAME)?;
        text_aligned(
            img,
            &tick_label(y, y_step),
            left - 9,
            r + th / 2,
            LABEL_SCALE,
            INK,
            Align::Right,
        )?;
    }
    text_aligned(
        img,
        "x (m)",
        left + w / 2,
        top + h + 2 * th + 22,
        LABEL_SCALE,
        INK,
        Align::Centre,
    )?;
    text_aligned(
        img,
        "y (m)",
        left - 9,
        top - 8,
        LABEL_SCALE,
        INK,
        Align::Right,
    )?;
    Ok(())
}

/// Width a y-axis needs left of the plot for labels of values in [lo, hi].
pub(crate) fn y_axis_width(lo: f64, hi: f64, height_px: i32) -> Result<i32> {
    let step = nice_step(hi - lo, (height_px / 40).max(2) as usize);
    let mut w = text_size("y (m)", LABEL_SCALE)?.0;
    for v in ticks(lo, hi, step) {
        w = w.max(text_size(&tick_label(v, step), LABEL_SCALE)?.0);
    }
    Ok(w + 18)
}

/// Height an x-axis needs below the plot.
pub(crate) const X_AXIS_HEIGHT_PX: i32 = 52;

/// Where the colour bar is and what it spans: its top row has the colour of
/// `max`, its bottom row that of `min`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ColourBar {
    pub left_px: i32,
    pub top_px: i32,
    pub width_px: i32,
    pub height_px: i32,
    pub min: f64,
    pub max: f64,
    pub colour_map: ColourMap,
}

impl ColourBar {
    /// The scale position of a value: 0 at `min`, 1 at `max` (1 when min = max).
    pub fn t(&self, v: f64) -> f64 {
        scale_t(v, self.min, self.max)
    }
}

pub(crate) fn scale_t(v: f64, min: f64, max: f64) -> f64 {
    if max > min {
        ((v - min) / (max - min)).clamp(0.0, 1.0)
    } else {
        1.0
    }
}

/// Width the colour bar and its labels take (including the gap before it).
pub(crate) fn colour_bar_width(max: f64) -> Result<i32> {
    let w = text_size(&format!("{max:.0}"), LABEL_SCALE)?.0;
    Ok(24 + 18 + 8 + w.max(text_size("users", LABEL_SCALE)?.0 - 18) + 16)
}

/// Draws a vertical colour bar (max at the top) with integer count ticks; the
/// extremes are always labelled.
#[allow(clippy::too_many_arguments)]
pub(crate) fn draw_colour_bar(
    img: &mut Mat,
    left: i32,
    top: i32,
    height: i32,
    min: f64,
    max: f64,
    colour_map: ColourMap,
    label: &str,
) -> Result<ColourBar> {
    let width = 18;
    for r in 0..height {
        let t = if height > 1 {
            1.0 - f64::from(r) / f64::from(height - 1)
        } else {
            1.0
        };
        line(
            img,
            (left, top + r),
            (left + width - 1, top + r),
            colour_map.bgr(t),
        )?;
    }
    outline(img, left, top, width, height, FRAME)?;
    let (_, th) = text_size("0", LABEL_SCALE)?;
    let row_of =
        |v: f64| top + ((1.0 - scale_t(v, min, max)) * f64::from(height - 1)).round() as i32;
    let mut labelled = vec![(max, row_of(max))];
    if max > min {
        labelled.push((min, row_of(min)));
        let step = nice_step(max - min, (height / 30).max(2) as usize).max(1.0);
        for v in ticks(min, max, step) {
            let r = row_of(v);
            if labelled.iter().all(|&(_, lr)| (lr - r).abs() > th + 6) {
                labelled.push((v, r));
            }
        }
    }
    for (v, r) in labelled {
        line(img, (left + width, r), (left + width + 4, r), FRAME)?;
        text(
            img,
            &format!("{v:.0}"),
            left + width + 8,
            r + th / 2,
            LABEL_SCALE,
            INK,
        )?;
    }
    text(img, label, left, top - 8, LABEL_SCALE, INK)?;
    Ok(ColourBar {
        left_px: left,
        top_px: top,
        width_px: width,
        height_px: height,
        min,
        max,
        colour_map,
    })
}

/// Draws a legend box with a colour swatch per entry; (x, y) is its top-left.
/// Returns its size.
pub(crate) fn draw_legend(
    img: &mut Mat,
    x: i32,
    y: i32,
    entries: &[([u8; 3], String)],
) -> Result<(i32, i32)> {
    let (size, row_h) = legend_size(entries)?;
    let (_, th) = text_size("0", LABEL_SCALE)?;
    fill_rect(img, x, y, size.width, size.height, WHITE)?;
    outline(img, x, y, size.width, size.height, FRAME)?;
    for (i, (bgr, label)) in entries.iter().enumerate() {
        let ry = y + 8 + i as i32 * row_h;
        imgproc::line(
            img,
            Point::new(x + 8, ry + row_h / 2 - 2),
            Point::new(x + 30, ry + row_h / 2 - 2),
            scalar(*bgr),
            3,
            imgproc::LINE_AA,
            0,
        )?;
        text(
            img,
            label,
            x + 38,
            ry + row_h / 2 - 2 + th / 2,
            LABEL_SCALE,
            INK,
        )?;
    }
    Ok((size.width, size.height))
}

pub(crate) fn legend_size(entries: &[([u8; 3], String)]) -> Result<(Size, i32)> {
    let row_h = 20;
    let mut w = 0;
    for (_, l) in entries {
        w = w.max(text_size(l, LABEL_SCALE)?.0);
    }
    Ok((
        Size::new(38 + w + 10, 16 + row_h * entries.len() as i32),
        row_h,
    ))
}

/// Title and subtitle at the top-left of a picture.
pub(crate) fn draw_title(img: &mut Mat, x: i32, title: &str, subtitle: &str) -> Result<()> {
    text(img, title, x, 24, TITLE_SCALE, INK)?;
    if !subtitle.is_empty() {
        text(img, subtitle, x, 46, LABEL_SCALE, [90, 90, 90])?;
    }
    Ok(())
}

/// Height of the title band.
pub(crate) const TITLE_HEIGHT_PX: i32 = 74;

/// The width the title and subtitle need.
pub(crate) fn title_width(title: &str, subtitle: &str) -> Result<i32> {
    Ok(text_size(title, TITLE_SCALE)?
        .0
        .max(text_size(subtitle, LABEL_SCALE)?.0))
}

/// A picture encoded as PNG, in memory.
pub(crate) fn encode_png(img: &Mat) -> Result<Vec<u8>> {
    let mut buf = Vector::<u8>::new();
    if !imgcodecs::imencode(".png", img, &mut buf, &Vector::new())? {
        return Err(ReportError::Internal(format!(
            "PNG encoding of a {}×{} picture of {} channels failed",
            img.cols(),
            img.rows(),
            img.channels()
        )));
    }
    Ok(buf.as_slice().to_vec())
}

/// Writes a picture as PNG: encoded in memory, written to a temporary file beside
/// `path`, renamed over it.
pub(crate) fn write_png(path: &Path, img: &Mat) -> Result<()> {
    let ext_ok = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !ext_ok {
        return Err(ReportError::image(
            path,
            "output file name must end in .png",
        ));
    }
    let png = encode_png(img)?;
    crosswatch_store::write_file_durably(path, &png).map_err(|e| match e {
        crosswatch_store::StoreError::Io { path, source } => ReportError::Io { path, source },
        other => ReportError::image(path, other.to_string()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks() {
        assert_eq!(nice_step(37.0, 8), 5.0);
        assert_eq!(nice_step(0.9, 5), 0.2);
        assert_eq!(ticks(-3.2, 7.1, 2.0), vec![-2.0, 0.0, 2.0, 4.0, 6.0]);
        assert_eq!(tick_label(0.4, 0.2), "0.4");
        assert_eq!(tick_label(-0.0, 5.0), "0");
    }
}
