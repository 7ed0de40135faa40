//! Annotated video: the input video with each road user's box, id and class, the box
//! coloured by the user's risk-pyramid level at that instant (thesis Fig. 5.x style).
//!
//! Colours (BGR): none green, moderate yellow, high orange, fatal_injury red; a user
//! with no risk row at that instant (first sample, nothing derived) grey.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use crosswatch_query::Session;
use crosswatch_schema::RiskLevel;

use opencv::core::{Mat, MatTraitConst, Point, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::{
    VideoCaptureTrait, VideoCaptureTraitConst, VideoWriterTrait, VideoWriterTraitConst,
};
use opencv::videoio::{self, VideoWriter};

use crate::canvas::{encode_png, open_video, utf8_name};
use crate::{ReportError, Result, data};

/// One box to draw on one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AnnotatedBox {
    pub left_px: f64,
    pub top_px: f64,
    pub width_px: f64,
    pub height_px: f64,
    /// Drawn above the box, e.g. `12 pedestrian`.
    pub label: String,
    /// The user's risk level at the box's instant, if derived.
    pub level: Option<RiskLevel>,
    /// Drawn bold (the users a still is about); other boxes are drawn thin.
    pub highlight: bool,
}

/// BGR colour of a risk level (grey when unknown).
pub fn level_bgr(level: Option<RiskLevel>) -> [f64; 3] {
    match level {
        Some(RiskLevel::None) => [60.0, 180.0, 60.0],
        Some(RiskLevel::Moderate) => [0.0, 220.0, 255.0],
        Some(RiskLevel::High) => [0.0, 140.0, 255.0],
        Some(RiskLevel::FatalInjury) => [0.0, 0.0, 230.0],
        None => [160.0, 160.0, 160.0],
    }
}

/// The risk level of each of one run's road users at each instant (to the
/// millisecond), keyed by (the log's object id, t ms), from the session's `risk`
/// view; empty when nothing is derived. An object is `(run_key, object_id)`: only
/// `run_key`'s rows are read.
pub async fn risk_levels_of_run(
    session: &Session,
    site: &str,
    run_key: &str,
) -> Result<HashMap<(i64, i64), RiskLevel>> {
    if session.formula_version.is_none() {
        return Ok(HashMap::new());
    }
    let batches = data::sql(
        session,
        &format!(
            "SELECT object_id, t_s, level FROM risk \
             WHERE site = {} AND run_key = {} AND level IS NOT NULL",
            data::quote(site),
            data::quote(run_key)
        ),
    )
    .await?;
    let objects = data::i64s_nn(&batches, "object_id")?;
    let times = data::f64s_nn(&batches, "t_s")?;
    let levels = data::strs(&batches, "level")?;
    let mut out = HashMap::with_capacity(objects.len());
    for ((object_id, t_s), level) in objects.into_iter().zip(times).zip(levels) {
        let Some(level) = level else { continue };
        let level: RiskLevel = level
            .parse()
            .map_err(|e| ReportError::Internal(format!("risk.level: {e}")))?;
        out.insert((object_id, (t_s * 1000.0).round() as i64), level);
    }
    Ok(out)
}

/// What a render wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderStats {
    pub frames: u64,
    pub boxes: u64,
}

/// Box outline thickness, pixels (a highlighted box; others are 1 px).
pub const LINE_PX: i32 = 4;

/// Draws each box in its level's colour, with its label above it: highlighted
/// boxes [`LINE_PX`] wide, the others 1 px, the highlighted last (on top).
fn draw_boxes(frame: &mut Mat, boxes: &[AnnotatedBox]) -> Result<()> {
    let mut order: Vec<&AnnotatedBox> = boxes.iter().collect();
    order.sort_by_key(|b| b.highlight);
    for b in order {
        let [bl, g, r] = level_bgr(b.level);
        let colour = Scalar::new(bl, g, r, 0.0);
        let rect = Rect::new(
            b.left_px.round() as i32,
            b.top_px.round() as i32,
            b.width_px.round().max(1.0) as i32,
            b.height_px.round().max(1.0) as i32,
        );
        let line_px = if b.highlight { LINE_PX } else { 1 };
        imgproc::rectangle(frame, rect, colour, line_px, imgproc::LINE_8, 0)?;
        imgproc::put_text(
            frame,
            &b.label,
            Point::new(rect.x, (rect.y - 6).max(12)),
            imgproc::FONT_HERSHEY_SIMPLEX,
            if b.highlight { 0.5 } else { 0.4 },
            colour,
            1,
            imgproc::LINE_AA,
            false,
        )?;
    }
    Ok(())
}

/// Height of one caption line of a still, pixels.
pub const CAPTION_LINE_PX: i32 = 20;

/// One frame of `video` (index from 0) with `boxes` drawn as [`render_video`] draws
/// them, and `caption` as lines of white text on a black band above the frame, as
/// PNG bytes: the annotated still of a moment (the dashboard's encounter stills).
///
/// The frame is found by seeking; when the container cannot seek to it exactly,
/// the frames before it are decoded in order instead.
pub fn annotated_frame_png(
    video: &Path,
    frame_index: u64,
    boxes: &[AnnotatedBox],
    caption: &[String],
) -> Result<Vec<u8>> {
    let mut frame = read_frame(video, frame_index)?;
    draw_boxes(&mut frame, boxes)?;
    let band_px = CAPTION_LINE_PX * caption.len() as i32 + if caption.is_empty() { 0 } else { 8 };
    let mut out = Mat::default();
    opencv::core::copy_make_border(
        &frame,
        &mut out,
        band_px,
        0,
        0,
        0,
        opencv::core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )?;
    for (i, line) in caption.iter().enumerate() {
        imgproc::put_text(
            &mut out,
            line,
            Point::new(6, CAPTION_LINE_PX * (i as i32 + 1)),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.5,
            Scalar::all(255.0),
            1,
            imgproc::LINE_AA,
            false,
        )?;
    }
    encode_png(&out)
}

/// Frame `frame_index` (from 0) of `video`, decoded.
fn read_frame(video: &Path, frame_index: u64) -> Result<Mat> {
    let missing = || {
        ReportError::image(
            video,
            format!("has no decodable frame {frame_index} (shorter than the run?)"),
        )
    };
    let mut frame = Mat::default();
    let mut cap = open_video(video)?;
    if frame_index > 0 && cap.set(videoio::CAP_PROP_POS_FRAMES, frame_index as f64)? {
        let landed = cap.get(videoio::CAP_PROP_POS_FRAMES)?;
        if landed == frame_index as f64 && cap.read(&mut frame)? && !frame.empty() {
            return Ok(frame);
        }
        cap = open_video(video)?;
    }
    for _ in 0..frame_index {
        if !cap.grab()? {
            return Err(missing());
        }
    }
    if cap.read(&mut frame)? && !frame.empty() {
        Ok(frame)
    } else {
        Err(missing())
    }
}

/// Reads `video`, draws `boxes_by_frame` (key: frame index from 0) and writes `out`
/// (MPEG-4 Part 2 in the container `out`'s extension names, at the input's size and
/// frame rate). At most `max_frames` frames when given.
pub fn render_video(
    video: &Path,
    boxes_by_frame: &BTreeMap<u64, Vec<AnnotatedBox>>,
    out: &Path,
    max_frames: Option<u64>,
) -> Result<RenderStats> {
    let mut cap = open_video(video)?;
    let fps = cap.get(videoio::CAP_PROP_FPS)?;
    let fps = if fps.is_finite() && fps > 0.0 {
        fps
    } else {
        25.0
    };
    let mut frame = Mat::default();
    let mut writer: Option<VideoWriter> = None;
    let mut stats = RenderStats {
        frames: 0,
        boxes: 0,
    };
    let mut index = 0u64;
    while max_frames.is_none_or(|m| index < m) && cap.read(&mut frame)? && !frame.empty() {
        if writer.is_none() {
            let size = Size::new(frame.cols(), frame.rows());
            let fourcc = VideoWriter::fourcc('m', 'p', '4', 'v')?;
            let w = VideoWriter::new(utf8_name(out)?, fourcc, fps, size, true)
                .map_err(|e| ReportError::image(out, format!("cannot create video: {e}")))?;
            if !w.is_opened()? {
                return Err(ReportError::image(
                    out,
                    "cannot create video (folder missing or container unknown?)",
                ));
            }
            writer = Some(w);
        }
        if let Some(boxes) = boxes_by_frame.get(&index) {
            draw_boxes(&mut frame, boxes)?;
            stats.boxes += boxes.len() as u64;
        }
        if let Some(w) = writer.as_mut() {
            w.write(&frame)?;
        }
        stats.frames += 1;
        index += 1;
    }
    if let Some(mut w) = writer {
        w.release()?;
    }
    if stats.frames == 0 {
        return Err(ReportError::image(video, "video has no decodable frame"));
    }
    Ok(stats)
}
