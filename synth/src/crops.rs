//! Real people for synthetic scenes: walking sequences of person crops cut from a video by
//! its MOTChallenge ground truth, each pixel's opacity from the difference to the video's
//! median background, so that a detector trained on photographs (YOLOX) detects the road
//! users of a synthetic scene like it detects real ones.
//!
//! A crop qualifies when its box lies inside the frame, is at least
//! [`CropOptions::min_height_px`] tall, touches no other annotated box (so no second person
//! is in it), and between 20 % and 85 % of its pixels differ from the background (a person
//! standing out, not a box of background or of a passing shadow). A sequence is the longest
//! run of consecutive qualifying frames of one ground-truth id, at most
//! [`CropOptions::max_frames`] long: one walking cycle or more, played back and forth.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use opencv::core::{CV_8UC1, Mat, MatTraitConst, MatTraitConstManual, Rect, Scalar, Size};
use opencv::prelude::*;
use opencv::videoio::{CAP_ANY, VideoCapture};
use opencv::{core, imgproc};

use crate::error::{Result, SynthError};

/// Which crops qualify.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropOptions {
    /// Shortest box kept, pixels.
    pub min_height_px: f64,
    /// Shortest sequence kept, frames.
    pub min_frames: usize,
    /// Longest sequence kept, frames (the rest of a run is not used).
    pub max_frames: usize,
    /// Frames sampled for the median background.
    pub background_frames: usize,
    /// A pixel belongs to the person when a channel differs from the background by more.
    pub foreground_threshold: f64,
}

impl Default for CropOptions {
    fn default() -> Self {
        CropOptions {
            min_height_px: 70.0,
            min_frames: 8,
            max_frames: 24,
            background_frames: 60,
            foreground_threshold: 28.0,
        }
    }
}

/// One person's image in one frame: colour and opacity of the same size.
pub struct Crop {
    /// BGR, CV_8UC3.
    pub bgr: Mat,
    /// Opacity 0–255, CV_8UC1.
    pub alpha: Mat,
}

/// One ground-truth id's consecutive crops.
pub struct CropSequence {
    /// The ground-truth id in the source.
    pub source_id: u64,
    /// The first frame (MOTChallenge numbering, from 1).
    pub first_frame: u64,
    pub crops: Vec<Crop>,
    /// The person walks to the right of the source image (box centres move right).
    pub walks_right: bool,
}

impl CropSequence {
    /// The crop shown at time `t_s` of a sequence played at `fps`, back and forth.
    pub fn at(&self, t_s: f64, fps: f64) -> &Crop {
        let n = self.crops.len();
        if n == 1 {
            return &self.crops[0];
        }
        let period = 2 * (n - 1);
        let step = ((t_s.max(0.0) * fps).floor() as usize) % period;
        let i = if step < n { step } else { period - step };
        &self.crops[i]
    }
}

/// Walking sequences of real people.
pub struct PersonCrops {
    pub sequences: Vec<CropSequence>,
    /// The source's frame rate (the sequences' playback rate).
    pub source_fps: f64,
    /// The video they were cut from.
    pub video: PathBuf,
}

#[derive(Debug, Clone, Copy)]
struct GtBox {
    frame: u64,
    id: u64,
    rect: [f64; 4],
}

fn parse_gt(path: &Path) -> Result<Vec<GtBox>> {
    let text = std::fs::read_to_string(path).map_err(|source| SynthError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut boxes = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |problem: &str| SynthError::InvalidInput {
            path: path.to_owned(),
            problem: format!("line {}: {problem}", n + 1),
        };
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() < 6 {
            return Err(bad(
                "expected MOTChallenge fields frame,id,left,top,width,height,…",
            ));
        }
        let num = |i: usize| {
            fields[i]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    bad(&format!(
                        "field {} ({:?}) is not a number",
                        i + 1,
                        fields[i]
                    ))
                })
        };
        let (frame, id) = (num(0)?, num(1)?);
        let rect = [num(2)?, num(3)?, num(4)?, num(5)?];
        if frame < 1.0 || id < 0.0 || rect[2] <= 0.0 || rect[3] <= 0.0 {
            return Err(bad(
                "frame from 1, id ≥ 0 and a box of positive size expected",
            ));
        }
        boxes.push(GtBox {
            frame: frame as u64,
            id: id as u64,
            rect,
        });
    }
    Ok(boxes)
}

fn touches(a: &[f64; 4], b: &[f64; 4], margin: f64) -> bool {
    a[0] - margin < b[0] + b[2]
        && b[0] < a[0] + a[2] + margin
        && a[1] - margin < b[1] + b[3]
        && b[1] < a[1] + a[3] + margin
}

impl PersonCrops {
    /// Cuts the walking sequences of `video` by its ground truth `gt` (MOTChallenge
    /// `gt.txt`, frames from 1 = the video's first frame) at the source rate `source_fps`.
    /// Errors name the file: unreadable, malformed, or too few qualifying crops.
    pub fn cut(video: &Path, gt: &Path, source_fps: f64, options: CropOptions) -> Result<Self> {
        if !(source_fps.is_finite() && source_fps > 0.0) {
            return Err(SynthError::InvalidParameter {
                name: "source_fps".into(),
                problem: format!("must be positive, got {source_fps}"),
            });
        }
        let boxes = parse_gt(gt)?;
        let cv = crate::error::opencv_error(video);
        let name = video.to_str().ok_or_else(|| SynthError::InvalidInput {
            path: video.to_owned(),
            problem: "not valid UTF-8".into(),
        })?;
        if !video.is_file() {
            return Err(SynthError::InvalidInput {
                path: video.to_owned(),
                problem: "no such file".into(),
            });
        }
        let mut capture = VideoCapture::from_file(name, CAP_ANY).map_err(&cv)?;
        if !capture.is_opened().map_err(&cv)? {
            return Err(SynthError::InvalidInput {
                path: video.to_owned(),
                problem: "OpenCV cannot open it as a video".into(),
            });
        }
        let frame_count = capture
            .get(opencv::videoio::CAP_PROP_FRAME_COUNT)
            .map_err(&cv)?
            .max(1.0) as u64;
        // Candidate boxes per frame, from the ground truth alone (size, frame, isolation).
        let mut by_frame: BTreeMap<u64, Vec<GtBox>> = BTreeMap::new();
        for b in &boxes {
            by_frame.entry(b.frame).or_default().push(*b);
        }
        // Decode once: keep the background samples and the candidate crops (with margin).
        let sample_every = (frame_count / options.background_frames.max(1) as u64).max(1);
        let mut samples: Vec<Mat> = Vec::new();
        let mut cut: BTreeMap<(u64, u64), (Mat, Rect)> = BTreeMap::new();
        let mut frame = Mat::default();
        let mut index = 0u64;
        while capture.read(&mut frame).map_err(&cv)? {
            index += 1;
            let size = frame.size().map_err(&cv)?;
            if (index - 1).is_multiple_of(sample_every) && samples.len() < options.background_frames
            {
                samples.push(frame.try_clone().map_err(&cv)?);
            }
            let Some(list) = by_frame.get(&index) else {
                continue;
            };
            for b in list {
                let [l, t, w, h] = b.rect;
                let inside = l >= 2.0
                    && t >= 2.0
                    && l + w <= f64::from(size.width) - 2.0
                    && t + h <= f64::from(size.height) - 2.0;
                let alone = list
                    .iter()
                    .all(|o| o.id == b.id || !touches(&b.rect, &o.rect, 4.0));
                if !(inside && alone && h >= options.min_height_px) {
                    continue;
                }
                let rect = Rect::new(
                    l.round() as i32,
                    t.round() as i32,
                    w.round() as i32,
                    h.round() as i32,
                );
                let roi = Mat::roi(&frame, rect)
                    .map_err(&cv)?
                    .try_clone()
                    .map_err(&cv)?;
                cut.insert((b.id, index), (roi, rect));
            }
        }
        if samples.len() < 5 {
            return Err(SynthError::InvalidInput {
                path: video.to_owned(),
                problem: format!(
                    "{} frames decoded; a median background needs at least 5",
                    index
                ),
            });
        }
        let background = median_frame(&samples, video)?;
        // Masks and quality; per id, the longest run of consecutive qualifying frames. `cut`
        // is ordered by id, then frame, so one run is open at a time.
        let mut best: BTreeMap<u64, Vec<(u64, Crop, f64)>> = BTreeMap::new();
        let keep_longer = |best: &mut BTreeMap<u64, Vec<(u64, Crop, f64)>>,
                           (id, run): (u64, Vec<(u64, Crop, f64)>)| {
            let kept = best.entry(id).or_default();
            if run.len() > kept.len() {
                *kept = run;
            }
        };
        let mut open: (u64, Vec<(u64, Crop, f64)>) = (0, Vec::new());
        for ((id, frame_no), (bgr, rect)) in cut {
            let bg = Mat::roi(&background, rect)
                .map_err(&cv)?
                .try_clone()
                .map_err(&cv)?;
            let alpha = opacity(&bgr, &bg, options.foreground_threshold, video)?;
            let total = f64::from(rect.width * rect.height);
            let fill = f64::from(core::count_non_zero(&alpha).map_err(&cv)?) / total;
            let qualifies = (0.2..=0.85).contains(&fill);
            let continues =
                open.0 == id && open.1.last().is_some_and(|(f, _, _)| *f + 1 == frame_no);
            if !continues || !qualifies {
                keep_longer(&mut best, std::mem::replace(&mut open, (id, Vec::new())));
            }
            if qualifies {
                let centre_px = f64::from(rect.x) + 0.5 * f64::from(rect.width);
                let alpha = soften(&alpha, video)?;
                open.1.push((frame_no, Crop { bgr, alpha }, centre_px));
            }
        }
        keep_longer(&mut best, open);
        let mut sequences: Vec<CropSequence> = best
            .into_iter()
            .filter(|(_, run)| run.len() >= options.min_frames)
            .map(|(id, mut run)| {
                run.truncate(options.max_frames);
                let first_frame = run[0].0;
                let walks_right = run[run.len() - 1].2 >= run[0].2;
                CropSequence {
                    source_id: id,
                    first_frame,
                    crops: run.into_iter().map(|(_, c, _)| c).collect(),
                    walks_right,
                }
            })
            .collect();
        sequences.sort_by_key(|s| s.source_id);
        if sequences.len() < 2 {
            return Err(SynthError::InvalidInput {
                path: gt.to_owned(),
                problem: format!(
                    "{} walking sequences of at least {} isolated frames with boxes ≥ {} px tall; at least 2 are needed",
                    sequences.len(),
                    options.min_frames,
                    options.min_height_px
                ),
            });
        }
        Ok(PersonCrops {
            sequences,
            source_fps,
            video: video.to_owned(),
        })
    }
}

/// The per-pixel, per-channel median of `frames` (all of one size, CV_8UC3).
fn median_frame(frames: &[Mat], path: &Path) -> Result<Mat> {
    let cv = crate::error::opencv_error(path);
    let data: Vec<&[u8]> = frames
        .iter()
        .map(|f| f.data_bytes().map_err(&cv))
        .collect::<Result<_>>()?;
    let mut out = frames[0].try_clone().map_err(&cv)?;
    let bytes = out.data_bytes_mut().map_err(&cv)?;
    let mut column = vec![0u8; data.len()];
    for (i, b) in bytes.iter_mut().enumerate() {
        for (c, d) in column.iter_mut().zip(&data) {
            *c = d[i];
        }
        let middle = column.len() / 2;
        *b = *column.select_nth_unstable(middle).1;
    }
    Ok(out)
}

/// 255 where some channel of `crop` differs from `background` by more than `threshold`,
/// closed and opened (small holes filled, specks removed).
fn opacity(crop: &Mat, background: &Mat, threshold: f64, path: &Path) -> Result<Mat> {
    let cv = crate::error::opencv_error(path);
    let mut diff = Mat::default();
    core::absdiff(crop, background, &mut diff).map_err(&cv)?;
    let mut channels = core::Vector::<Mat>::new();
    core::split(&diff, &mut channels).map_err(&cv)?;
    let mut most = channels.get(0).map_err(&cv)?;
    for k in 1..channels.len() {
        let mut m = Mat::default();
        core::max(&most, &channels.get(k).map_err(&cv)?, &mut m).map_err(&cv)?;
        most = m;
    }
    let mut mask = Mat::default();
    imgproc::threshold(&most, &mut mask, threshold, 255.0, imgproc::THRESH_BINARY).map_err(&cv)?;
    let kernel = |side: i32| {
        imgproc::get_structuring_element(
            imgproc::MORPH_ELLIPSE,
            Size::new(side, side),
            core::Point::new(-1, -1),
        )
    };
    let morph = |src: &Mat, operation: i32, side: i32| -> Result<Mat> {
        let mut out = Mat::default();
        imgproc::morphology_ex(
            src,
            &mut out,
            operation,
            &kernel(side).map_err(&cv)?,
            core::Point::new(-1, -1),
            1,
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .map_err(&cv)?;
        Ok(out)
    };
    let opened = morph(
        &morph(&mask, imgproc::MORPH_CLOSE, 5)?,
        imgproc::MORPH_OPEN,
        3,
    )?;
    debug_assert_eq!(opened.typ(), CV_8UC1);
    Ok(opened)
}

/// A soft edge (3 × 3 blur) for a binary opacity.
fn soften(alpha: &Mat, path: &Path) -> Result<Mat> {
    let mut out = Mat::default();
    imgproc::gaussian_blur_def(alpha, &mut out, Size::new(3, 3), 0.0)
        .map_err(crate::error::opencv_error(path))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared_data(relative: &str) -> PathBuf {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data")
            .join(relative);
        assert!(
            path.exists(),
            "missing shared data {}: these tests need the shared data folder beside the repository",
            path.display()
        );
        path
    }

    /// PETS 2009's View 001 gives walking sequences of isolated people whose opacity
    /// covers a plausible share of their box, and the back-and-forth playback stays in
    /// the sequence.
    #[test]
    fn walking_people_are_cut_from_a_video_by_its_ground_truth() {
        let crops = PersonCrops::cut(
            &shared_data("video/vtest.avi"),
            &shared_data("pets2009/gt.txt"),
            7.0,
            CropOptions::default(),
        )
        .unwrap();
        assert!(
            crops.sequences.len() >= 10,
            "{} sequences",
            crops.sequences.len()
        );
        let mut ids: Vec<u64> = crops.sequences.iter().map(|s| s.source_id).collect();
        ids.dedup();
        assert_eq!(ids.len(), crops.sequences.len(), "one sequence per person");
        for s in &crops.sequences {
            assert!(
                (8..=24).contains(&s.crops.len()),
                "{} frames",
                s.crops.len()
            );
            for c in &s.crops {
                let (w, h) = (c.bgr.cols(), c.bgr.rows());
                assert!(h >= 70 && w > 0, "{w} × {h}");
                assert_eq!((c.alpha.cols(), c.alpha.rows()), (w, h));
                let solid = c
                    .alpha
                    .data_bytes()
                    .unwrap()
                    .iter()
                    .filter(|&&a| a >= 128)
                    .count() as f64;
                let share = solid / f64::from(w * h);
                assert!((0.15..=0.9).contains(&share), "opaque share {share}");
            }
            let n = s.crops.len();
            let first = &s.crops[0] as *const Crop;
            let last = &s.crops[n - 1] as *const Crop;
            assert_eq!(s.at(0.0, 7.0) as *const Crop, first);
            assert_eq!(s.at((n - 1) as f64 / 7.0, 7.0) as *const Crop, last);
            assert_eq!(
                s.at(2.0 * (n - 1) as f64 / 7.0, 7.0) as *const Crop,
                first,
                "and back"
            );
        }
    }

    #[test]
    fn a_missing_video_or_a_malformed_ground_truth_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let gt = dir.path().join("gt.txt");
        std::fs::write(
            &gt,
            "1,1,10,10,20,60,1,-1,-1,-1\n2,1,ten,10,20,60,1,-1,-1,-1\n",
        )
        .unwrap();
        let video = shared_data("video/vtest.avi");
        let e = PersonCrops::cut(&video, &gt, 7.0, CropOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("gt.txt") && e.contains("line 2") && e.contains("ten"),
            "{e}"
        );
        let missing = dir.path().join("nothing.avi");
        let e = PersonCrops::cut(
            &missing,
            &shared_data("pets2009/gt.txt"),
            7.0,
            CropOptions::default(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(
            e.contains("nothing.avi") && e.contains("no such file"),
            "{e}"
        );
        // A ground truth with no isolated tall person gives too few sequences.
        std::fs::write(&gt, "1,1,10,10,20,30,1,-1,-1,-1\n").unwrap();
        let e = PersonCrops::cut(&video, &gt, 7.0, CropOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("at least 2 are needed"), "{e}");
    }
}
