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
use opencv::videoio::{self, VideoCapture, VideoWriter};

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

/// Box outline thickness, pixels.
pub const LINE_PX: i32 = 4;

/// Reads `video`, draws `boxes_by_frame` (key: frame index from 0) and writes `out`
/// (MPEG-4 Part 2 in the container `out`'s extension names, at the input's size and
/// frame rate). At most `max_frames` frames when given.
pub fn render_video(
    video: &Path,
    boxes_by_frame: &BTreeMap<u64, Vec<AnnotatedBox>>,
    out: &Path,
    max_frames: Option<u64>,
) -> Result<RenderStats> {
    let name = |p: &Path| {
        p.to_str()
            .map(str::to_owned)
            .ok_or_else(|| ReportError::image(p, "path is not valid UTF-8 (OpenCV needs UTF-8)"))
    };
    if !video.is_file() {
        return Err(ReportError::image(video, "no such video file"));
    }
    let mut cap = VideoCapture::from_file(&name(video)?, videoio::CAP_FFMPEG)
        .map_err(|e| ReportError::image(video, format!("cannot open as video: {e}")))?;
    if !cap.is_opened()? {
        return Err(ReportError::image(video, "cannot open as video"));
    }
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
            let w = VideoWriter::new(&name(out)?, fourcc, fps, size, true)
                .map_err(|e| ReportError::image(out, format!("cannot create video: {e}")))?;
            if !w.is_opened()? {
                return Err(ReportError::image(
                    out,
                    "cannot create video (folder missing or container unknown?)",
                ));
            }
            writer = Some(w);
        }
        for b in boxes_by_frame.get(&index).into_iter().flatten() {
            let [bl, g, r] = level_bgr(b.level);
            let colour = Scalar::new(bl, g, r, 0.0);
            let rect = Rect::new(
                b.left_px.round() as i32,
                b.top_px.round() as i32,
                b.width_px.round().max(1.0) as i32,
                b.height_px.round().max(1.0) as i32,
            );
            imgproc::rectangle(&mut frame, rect, colour, LINE_PX, imgproc::LINE_8, 0)?;
            imgproc::put_text(
                &mut frame,
                &b.label,
                Point::new(rect.x, (rect.y - 6).max(12)),
                imgproc::FONT_HERSHEY_SIMPLEX,
                0.45,
                colour,
                1,
                imgproc::LINE_AA,
                false,
            )?;
            stats.boxes += 1;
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
