//! MOTChallenge text files and boxes.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

use crate::error::{EvalError, Result};

/// One box of a MOTChallenge file: a ground-truth object or a tracker
/// prediction in one frame.
///
/// Coordinates are continuous image pixels: the box covers
/// `[left_px, left_px + width_px) × [top_px, top_px + height_px)`
/// (no "+1" pixel convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotBox {
    /// Frame number (MOTChallenge frames start at 1).
    pub frame: u32,
    /// Track id (GT object id, or predicted track id; `-1` in detection files).
    pub id: i64,
    /// Left edge, pixels.
    pub left_px: f64,
    /// Top edge, pixels.
    pub top_px: f64,
    /// Width, pixels (finite, ≥ 0).
    pub width_px: f64,
    /// Height, pixels (finite, ≥ 0).
    pub height_px: f64,
    /// Column 7: detection confidence for predictions; the "consider" flag
    /// (0 = ignore, 1 = evaluate) in MOT16+ ground truth. Defaults to 1.
    pub score: f64,
}

impl MotBox {
    /// Area in square pixels.
    pub fn area_px2(&self) -> f64 {
        self.width_px * self.height_px
    }

    /// Intersection over union with `other`; see [`iou`].
    pub fn iou(&self, other: &MotBox) -> f64 {
        iou(self, other)
    }

    /// Why this box is not a valid box, if it is not.
    fn invalid_reason(&self) -> Option<String> {
        let checks = [
            ("left", self.left_px),
            ("top", self.top_px),
            ("width", self.width_px),
            ("height", self.height_px),
            ("score", self.score),
        ];
        for (name, value) in checks {
            if !value.is_finite() {
                return Some(format!("{name} is {value}, expected a finite number"));
            }
        }
        if self.width_px < 0.0 {
            return Some(format!("negative width {}", self.width_px));
        }
        if self.height_px < 0.0 {
            return Some(format!("negative height {}", self.height_px));
        }
        None
    }
}

/// Intersection over union of two boxes in continuous pixel coordinates
/// (`right = left + width`, no "+1").
///
/// Areas are computed from the same rounded edges as the intersection, so
/// the result is always in `[0, 1]` and identical boxes give exactly 1.
/// Returns 0 for disjoint or merely touching boxes and when both boxes have
/// zero area.
pub fn iou(a: &MotBox, b: &MotBox) -> f64 {
    let (a_right_px, a_bottom_px) = (a.left_px + a.width_px, a.top_px + a.height_px);
    let (b_right_px, b_bottom_px) = (b.left_px + b.width_px, b.top_px + b.height_px);
    let inter_w_px = a_right_px.min(b_right_px) - a.left_px.max(b.left_px);
    let inter_h_px = a_bottom_px.min(b_bottom_px) - a.top_px.max(b.top_px);
    if !(inter_w_px > 0.0 && inter_h_px > 0.0) {
        return 0.0;
    }
    let inter_px2 = inter_w_px * inter_h_px;
    let a_px2 = (a_right_px - a.left_px) * (a_bottom_px - a.top_px);
    let b_px2 = (b_right_px - b.left_px) * (b_bottom_px - b.top_px);
    let union_px2 = a_px2 + b_px2 - inter_px2;
    if union_px2 > 0.0 {
        inter_px2 / union_px2
    } else {
        0.0
    }
}

/// Reads a MOTChallenge `gt.txt` / tracker result file.
///
/// Each non-blank line is `frame,id,left,top,width,height[,conf[,x,y,z…]]`.
/// The first six fields are required; the 7th (`conf`) is optional and
/// defaults to 1; further fields (world coordinates, or MOT16+ class and
/// visibility) are ignored. `frame` and `id` may be written as integers or
/// as integral floats (`"3.0"`). Surrounding whitespace, `\r\n` line ends and
/// a leading UTF-8 BOM are tolerated; blank lines are skipped (but still
/// counted for line numbers).
///
/// Ground-truth lines whose flag (column 7) is 0 — MOT16+'s "do not
/// consider" entries — are read like any other box, with `score == 0`.
/// [`crate::evaluate`] uses every box it is given, so filter them first if
/// wanted (`gt.retain(|b| b.score != 0.0)`). Note this simple filter does
/// not reproduce the devkit's removal of predictions matched to ignored
/// ground truth.
///
/// # Errors
///
/// [`EvalError::Open`] / [`EvalError::Read`] on I/O failure;
/// [`EvalError::Parse`] (with file and line) for a line with fewer than six
/// fields, a field that is not a number, a non-integral or out-of-range
/// frame / id, a NaN or infinite value, or a negative width or height.
pub fn read_mot(path: impl AsRef<Path>) -> Result<Vec<MotBox>> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|source| EvalError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let mut boxes = Vec::new();
    for (index, line) in BufReader::new(file).lines().enumerate() {
        let line_no = index + 1;
        let line = line.map_err(|source| EvalError::Read {
            path: path.to_path_buf(),
            line: line_no,
            source,
        })?;
        push_line(path, line_no, &line, &mut boxes)?;
    }
    Ok(boxes)
}

/// Parses the text of a MOTChallenge file, as [`read_mot`] does for a file on
/// disk; `name` is only used in error messages.
///
/// # Errors
///
/// [`EvalError::Parse`] (with `name` and line) for the malformed lines
/// [`read_mot`] rejects.
pub fn parse_mot(name: impl AsRef<Path>, text: &str) -> Result<Vec<MotBox>> {
    let path = name.as_ref();
    let mut boxes = Vec::new();
    for (index, line) in text.lines().enumerate() {
        push_line(path, index + 1, line, &mut boxes)?;
    }
    Ok(boxes)
}

/// Parses line `line_no` (1-based) of `path` and appends its box, if any.
fn push_line(path: &Path, line_no: usize, line: &str, boxes: &mut Vec<MotBox>) -> Result<()> {
    let text = if line_no == 1 {
        line.trim_start_matches('\u{feff}')
    } else {
        line
    };
    if text.trim().is_empty() {
        return Ok(());
    }
    let parsed = parse_line(text).map_err(|reason| EvalError::Parse {
        path: path.to_path_buf(),
        line: line_no,
        reason,
    })?;
    boxes.push(parsed);
    Ok(())
}

/// Parses one non-blank line; the error is a human-readable reason.
fn parse_line(text: &str) -> std::result::Result<MotBox, String> {
    let fields: Vec<&str> = text.split(',').map(str::trim).collect();
    if fields.len() < 6 {
        return Err(format!(
            "expected at least 6 comma-separated fields (frame,id,left,top,width,height), found {}",
            fields.len()
        ));
    }
    let frame_raw = parse_integral(fields[0], "frame")?;
    let frame = u32::try_from(frame_raw)
        .map_err(|_| format!("frame {frame_raw} is out of range (0..={})", u32::MAX))?;
    let id = parse_integral(fields[1], "id")?;
    let left_px = parse_float(fields[2], "left")?;
    let top_px = parse_float(fields[3], "top")?;
    let width_px = parse_float(fields[4], "width")?;
    let height_px = parse_float(fields[5], "height")?;
    let score = match fields.get(6) {
        Some(raw) => parse_float(raw, "conf")?,
        None => 1.0,
    };
    let parsed = MotBox {
        frame,
        id,
        left_px,
        top_px,
        width_px,
        height_px,
        score,
    };
    match parsed.invalid_reason() {
        Some(reason) => Err(reason),
        None => Ok(parsed),
    }
}

/// Parses a finite float field.
fn parse_float(raw: &str, name: &str) -> std::result::Result<f64, String> {
    if raw.is_empty() {
        return Err(format!("field {name} is empty"));
    }
    let value: f64 = raw
        .parse()
        .map_err(|_| format!("field {name} = {raw:?} is not a number"))?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(format!("field {name} = {raw:?} is not a finite number"))
    }
}

/// Parses an integer field, also accepting integral floats such as `"3.0"`.
fn parse_integral(raw: &str, name: &str) -> std::result::Result<i64, String> {
    if let Ok(value) = raw.parse::<i64>() {
        return Ok(value);
    }
    let value = parse_float(raw, name)?;
    // 2^63 is exactly representable; every integral f64 in (-2^63, 2^63) fits i64.
    const LIMIT: f64 = 9_223_372_036_854_775_808.0;
    if value.fract() == 0.0 && value > -LIMIT && value < LIMIT {
        // The value is integral and in range, so the cast is exact.
        Ok(value as i64)
    } else {
        Err(format!("field {name} = {raw:?} is not an integer"))
    }
}

/// Writes boxes as MOTChallenge lines `frame,id,left,top,width,height,score,-1,-1,-1`,
/// one per box, in the order given. Floats are written in Rust's shortest
/// round-trip form, so [`read_mot`] reads back exactly the same values.
///
/// # Errors
///
/// [`EvalError::InvalidBox`] (naming the line the box would occupy) if a box
/// has a NaN / infinite value or a negative size — checked before the file
/// is created; [`EvalError::Write`] on I/O failure.
pub fn write_mot(path: impl AsRef<Path>, boxes: &[MotBox]) -> Result<()> {
    let path = path.as_ref();
    for (index, b) in boxes.iter().enumerate() {
        if let Some(reason) = b.invalid_reason() {
            return Err(EvalError::InvalidBox {
                path: path.to_path_buf(),
                line: index + 1,
                reason,
            });
        }
    }
    let write_err = |source| EvalError::Write {
        path: path.to_path_buf(),
        source,
    };
    let file = File::create(path).map_err(write_err)?;
    let mut out = BufWriter::new(file);
    for b in boxes {
        writeln!(
            out,
            "{},{},{},{},{},{},{},-1,-1,-1",
            b.frame, b.id, b.left_px, b.top_px, b.width_px, b.height_px, b.score
        )
        .map_err(write_err)?;
    }
    out.flush().map_err(write_err)?;
    Ok(())
}
